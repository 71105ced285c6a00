"""Checks for notebook 13's Exercise 13.3, over :mod:`dpgcore.rl.vae`: the one-sample ELBO of a VAE.

Exercises 13.1-13.2 (the Gaussian identities) are checked in :mod:`dpgcore.checks.pixels`, 13.4 (the observation
wrapper) in :mod:`dpgcore.checks.rl.pixel_envs`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from dpgcore.checks._base import call_on_copies, compare, diagnose, exercise_check, explain_error, passed
from dpgcore.rl import vae

__all__ = ["elbo"]

# float32 networks: ~1e-6 relative; 1e-4 leaves room for summation order
FLOAT32 = 1e-4


def _small_vae(seed: int, image_size: int, latent_dim: int):
    return vae.vae_init(jax.random.key(seed), image_size, latent_dim, hidden=16)


# a shape error inside Exercise 13.3: most often a sum left out, so a term per pixel or per latent meets one per image
_elbo_shape_error = explain_error((ValueError, TypeError), "a term with one entry per image met one with an entry per latent "
                                  "coordinate or per pixel. The ELBO is one number per image: sum the KL over the latent "
                                  "axis and the log-likelihood over the pixels (axis=-1) before combining them.",
                                  ("broadcast", "shapes"))


@exercise_check
def elbo(student_fn, seed: int = 133) -> None:
    r"""Exercise 13.3: ``student_fn(params, x, eps, obs_sigma)`` is the one-sample ELBO of each image (nats)."""
    label = "13.3"
    rng = np.random.default_rng(seed)
    worst = 0.0
    for trial, (n, image_size, latent_dim, obs_sigma) in enumerate([(6, 20, 3, 0.3), (4, 12, 2, float(rng.uniform(0.1, 0.5)))]):
        params = _small_vae(seed + trial, image_size, latent_dim)
        x = rng.uniform(size=(n, image_size)).astype(np.float32)
        eps = rng.normal(size=(n, latent_dim)).astype(np.float32)
        expected = np.asarray(vae.elbo(params, x.copy(), eps.copy(), obs_sigma), np.float64)
        yours = call_on_copies(label, student_fn, params, x, eps, obs_sigma, names=["params", "x", "eps", "obs_sigma"],
                               explain=_elbo_shape_error)
        # the candidates, in float64 from the same pieces
        mean, log_var = (np.asarray(a, np.float64) for a in vae.encode(params, x))
        z = mean + np.exp(0.5 * log_var) * eps
        decode = lambda zz: np.asarray(vae.decode(params, jnp.asarray(zz, jnp.float32)), np.float64)  # noqa: E731
        recon = decode(z)
        sq = np.sum((x - recon) ** 2, axis=-1)
        const = image_size * np.log(obs_sigma * np.sqrt(2 * np.pi))
        kl = 0.5 * np.sum(np.exp(log_var) + mean**2 - 1 - log_var, axis=-1)
        loglik = -0.5 * sq / obs_sigma**2 - const
        hint = diagnose(yours, expected, [
            (loglik + kl, "You added the KL: the ELBO subtracts it."),
            (-0.5 * sq / obs_sigma**2 - kl, "The Gaussian's normalising constant, summed over the D pixels, is missing."),
            (lambda: -0.5 * np.sum((x - decode(mean)) ** 2, axis=-1) / obs_sigma**2 - const - kl,
             "You decoded the mean, not a sample: draw z from the encoder's Gaussian with the eps given."),
            (lambda: -0.5 * np.sum((x - decode(mean + np.exp(log_var) * eps)) ** 2, axis=-1) / obs_sigma**2 - const - kl,
             "Your sample scales eps by the variance: scale by the standard deviation (Exercise 13.2)."),
            (-0.5 * sq / obs_sigma - const - kl, "Divide the squared error by the variance obs_sigma^2, not by obs_sigma."),
            (-sq / obs_sigma**2 - const - kl, "The squared error carries a factor 1/2 in the Gaussian's log-density."),
            (loglik, "The KL term is missing."),
            (-loglik + kl, "The sign is flipped: the ELBO is a log-likelihood minus a KL, the negative of the loss."),
            (-0.5 * np.mean((x - recon) ** 2, axis=-1) / obs_sigma**2 - np.log(obs_sigma * np.sqrt(2 * np.pi)) - kl,
             "You averaged over the pixels: the log-likelihood of an image is the sum over its pixels."),
            (-0.5 * sq / obs_sigma**2 + const - kl, "The normalising constant enters with a minus: it is the log of a "
                                                    "density's 1 / (sigma sqrt(2 pi)) per pixel."),
            (-0.5 * sq / obs_sigma**2 - np.log(obs_sigma * np.sqrt(2 * np.pi)) - kl, "The normalising constant counts once "
                                                                                      "per pixel: D times."),
            (-0.5 * sq / obs_sigma**2 - const - 2 * kl, "The KL is twice too large: its closed form carries a factor 1/2 "
                                                        "(Exercise 13.1)."),
            (np.full(n, np.mean(loglik - kl)), "You averaged over the batch: return one ELBO per image."),
            (np.mean(loglik - kl), "You averaged over the batch: return one ELBO per image."),
        ], FLOAT32, pointer="Split the ELBO into the reconstruction term and the KL, and check each against its definition.")
        worst = max(worst, compare(label, f"ELBO ({n} images of {image_size} pixels, obs_sigma {obs_sigma:.3g})", yours,
                                   expected, FLOAT32, hint, describe=lambda i: f"image {i[0]}"))
    passed(label, worst)
