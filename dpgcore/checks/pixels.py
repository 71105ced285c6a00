"""Checks for notebook 13's Exercises 13.1-13.3, over :mod:`dpgcore.pixels`: the Gaussian KL, the reparameterised sample
and the ELBO (13.4, the observation wrapper, is checked in :mod:`dpgcore.checks.rl.pixel_envs`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from dpgcore import pixels
from dpgcore.checks._base import call_on_copies, compare, diagnose, explain_error, fail, passed

__all__ = ["gaussian_kl", "reparameterized_sample", "elbo"]

# closed-form float64 sums of a few terms: agreement to ~1e-15; 1e-10 leaves room for summation order
FLOAT64 = 1e-10
# float32 networks: ~1e-6 relative; 1e-4 leaves room for summation order
FLOAT32 = 1e-4


def gaussian_kl(student_fn, seed: int = 131) -> None:
    r"""Exercise 13.1: ``student_fn(mean, log_var)`` is KL(N(mean, diag exp(log_var)) || N(0, I)), summed over the last axis."""
    label = "13.1"
    rng = np.random.default_rng(seed)
    worst = 0.0
    for shape in [(3,), (6, 2), (4, 5, 7)]:
        mean = rng.normal(size=shape) * rng.uniform(0.5, 2.0)
        log_var = rng.normal(size=shape) * rng.uniform(0.5, 2.0)
        expected = np.asarray(pixels.gaussian_kl(mean.copy(), log_var.copy()))
        yours = call_on_copies(label, student_fn, mean, log_var, names=["mean", "log_var"])
        d = shape[-1]
        var = np.exp(log_var)
        if np.shape(yours) == shape:
            fail(label, f"(KL): shape {shape}, expected {expected.shape}: the KL of a diagonal Gaussian is one number per "
                        "distribution; sum the coordinates' KLs over the last axis (they are independent).")
        terms = var + mean**2 - 1.0 - log_var
        kl = lambda t: 0.5 * np.sum(t, axis=-1)  # noqa: E731
        hint = diagnose(yours, expected, [
            (np.sum(terms, axis=-1), "Yours is twice the KL: the log-densities carry a factor 1/2."),
            (0.25 * np.sum(terms, axis=-1), "Yours is half the KL: count the factor 1/2 once."),
            (0.5 * np.mean(terms, axis=-1), f"Yours is the KL divided by d = {d}: sum over the coordinates, do not average."),
            (kl(np.exp(0.5 * log_var) + mean**2 - 1.0 - log_var), "You used sigma where the variance sigma^2 = exp(log_var) belongs."),
            (kl(np.exp(2 * log_var) + mean**2 - 1.0 - 2 * log_var), "You treated log_var as log sigma: it is log sigma^2, "
                                                                    "the log of the variance."),
            (kl(var + mean**2 - 1.0 + log_var), "The sign of the log-variance term is flipped: E_q[log q] contributes -log sigma."),
            (kl(1.0 / var + mean**2 / var - 1.0 + log_var), "You computed KL(N(0, I) || q), the reverse KL; the ELBO needs "
                                                            "KL(q || N(0, I)), the expectation under q."),
            (kl(var - 1.0 - log_var), "The mean's term mu^2 is missing."),
            (kl(var + mean**2 - log_var), "The -1 is missing: it is the entropy's share, E_q[(z - mu)^2 / sigma^2] = 1 per "
                                          "coordinate, and makes the KL zero when q is the prior."),
            (kl(var + mean**2 + 1.0 - log_var), "The constant enters with a minus: -1 per coordinate, so that the KL is zero "
                                                "when q is the prior."),
            (kl(var + mean - 1.0 - log_var), "The mean enters squared: mu^2."),
            (kl(var + mean**2 - 1.0 - np.log(np.abs(log_var))), "log_var is already the log of the variance: use it as it is."),
            (-expected, "The sign is flipped: a KL is never negative."),
            (0.5 * np.sum(terms), "You summed over every axis: the batch axes stay, one KL per distribution, summed over "
                                  "the last axis only."),
        ], FLOAT64)
        worst = max(worst, compare(label, f"KL for inputs of shape {shape}", yours, expected, FLOAT64, hint,
                                   describe=lambda i: f"distribution {i}" if i else "the value"))
    at_prior = call_on_copies(label, student_fn, np.zeros(4), np.zeros(4), names=["mean", "log_var"])
    # exactly 0 in float64 for the closed form; 1e-12 absolute for another order of the same terms
    if not abs(float(np.sum(np.asarray(at_prior, np.float64)))) <= 1e-12:
        fail(label, "(KL): not zero for mean 0, log_var 0, where q is the standard normal itself.")
    passed(label, worst)


def reparameterized_sample(student_fn, seed: int = 132) -> None:
    r"""Exercise 13.2: ``student_fn(mean, log_var, eps)`` is a sample of N(mean, diag exp(log_var)), differentiable in jax."""
    label = "13.2"
    rng = np.random.default_rng(seed)
    worst = 0.0
    for shape in [(5,), (8, 3)]:
        mean, log_var, eps = rng.normal(size=shape) * 2, rng.normal(size=shape), rng.normal(size=shape)
        expected = np.asarray(pixels.reparameterize(mean, log_var, eps))
        yours = call_on_copies(label, student_fn, mean, log_var, eps, names=["mean", "log_var", "eps"])
        std = np.exp(0.5 * log_var)
        hint = diagnose(yours, expected, [
            (mean + np.exp(log_var) * eps, "You scaled eps by the variance exp(log_var); scale by the standard deviation."),
            (mean + log_var * eps, "log_var is the log of the variance, not a scale: turn it into a standard deviation first."),
            (mean + np.exp(2 * log_var) * eps, "log_var is log sigma^2, not log sigma."),
            (mean + np.sqrt(np.abs(log_var)) * eps, "log_var is the log of the variance: exponentiate it before the square root."),
            (mean * np.ones_like(eps), "You returned the mean: the sample must depend on eps."),
            (std * eps, "The mean is missing: the sample is centred at mean."),
            (mean - std * eps, "The eps term has the wrong sign (a minus happens to have the same law, but the check fixes "
                               "eps, so the sample must use it as given)."),
            (mean * std + eps, "You scaled the mean instead of eps: the standard deviation multiplies eps."),
            (mean + std + eps, "The standard deviation multiplies eps, it is not added."),
            (mean + np.exp(-0.5 * log_var) * eps, "The sign in the exponent is flipped: the standard deviation is "
                                                  "exp(+log_var / 2)."),
            (log_var + std * eps, "You centred the sample at log_var: it is centred at mean."),
        ], FLOAT64, pointer="Turn log_var into a scale first (Hint 1).")
        worst = max(worst, compare(label, f"sample for inputs of shape {shape}", yours, expected, FLOAT64, hint))
    mean, log_var, eps = rng.normal(size=4), rng.normal(size=4), rng.normal(size=4)
    try:
        g_mean, g_log_var = jax.grad(lambda m, lv: jnp.sum(student_fn(m, lv, eps)), argnums=(0, 1))(jnp.asarray(mean), jnp.asarray(log_var))
    except Exception as err:  # numpy inside: jax cannot trace it
        fail(label, f"(gradient): jax.grad failed on your function ({type(err).__name__}). The point of the reparameterisation "
                    "is that z is differentiable in mean and log_var: use jax.numpy (jnp.exp), not numpy.")
    expected_g = 0.5 * np.exp(0.5 * log_var) * eps
    worst = max(worst, compare(label, "d z / d mean", g_mean, np.ones(4), FLOAT64))
    worst = max(worst, compare(label, "d z / d log_var", g_log_var, expected_g, FLOAT64))
    passed(label, worst)


def _small_vae(seed: int, image_size: int, latent_dim: int):
    return pixels.vae_init(jax.random.key(seed), image_size, latent_dim, hidden=16)


# a shape error inside Exercise 13.3: most often a sum left out, so a term per pixel or per latent meets one per image
_elbo_shape_error = explain_error((ValueError, TypeError), "a term with one entry per image met one with an entry per latent "
                                  "coordinate or per pixel. The ELBO is one number per image: sum the KL over the latent "
                                  "axis and the log-likelihood over the pixels (axis=-1) before combining them.",
                                  ("broadcast", "shapes"))


def elbo(student_fn, seed: int = 133) -> None:
    r"""Exercise 13.3: ``student_fn(params, x, eps, obs_sigma)`` is the one-sample ELBO of each image (nats)."""
    label = "13.3"
    rng = np.random.default_rng(seed)
    worst = 0.0
    for trial, (n, image_size, latent_dim, obs_sigma) in enumerate([(6, 20, 3, 0.3), (4, 12, 2, float(rng.uniform(0.1, 0.5)))]):
        params = _small_vae(seed + trial, image_size, latent_dim)
        x = rng.uniform(size=(n, image_size)).astype(np.float32)
        eps = rng.normal(size=(n, latent_dim)).astype(np.float32)
        expected = np.asarray(pixels.elbo(params, x.copy(), eps.copy(), obs_sigma), np.float64)
        yours = call_on_copies(label, student_fn, params, x, eps, obs_sigma, names=["params", "x", "eps", "obs_sigma"],
                               explain=_elbo_shape_error)
        # the candidates, in float64 from the same pieces
        mean, log_var = (np.asarray(a, np.float64) for a in pixels.encode(params, x))
        z = mean + np.exp(0.5 * log_var) * eps
        decode = lambda zz: np.asarray(pixels.decode(params, jnp.asarray(zz, jnp.float32)), np.float64)  # noqa: E731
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
