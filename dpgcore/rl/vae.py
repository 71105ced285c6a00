r"""A small variational autoencoder of the pendulum's camera frames, in float32, on :mod:`dpgcore.rl.networks`' MLPs.

Kendall et al. (2018) trained DDPG on a real car much faster when a VAE first compressed the camera image.
Here the encoder maps a frame of :func:`dpgcore.pixels.render` to a Gaussian
:math:`q(z\mid x) = N(\mu(x), \mathrm{diag}\,\sigma^2(x))` and the decoder maps :math:`z` back to pixel means;
:func:`train_vae` fits both by Adam on minus the evidence lower bound

.. math::
    \mathrm{ELBO}(x) = \mathbb{E}_{\epsilon\sim N(0, I)}\big[\log p(x \mid z = \mu + \sigma\odot\epsilon)\big]
    - \mathrm{KL}\big(N(\mu, \mathrm{diag}\,\sigma^2)\,\|\,N(0, I)\big),

built from the Gaussian identities of :mod:`dpgcore.pixels` (closed-form KL, reparameterisation, the Gaussian
log-likelihood). A frozen encoder's mean is an observation for DDPG (:mod:`dpgcore.rl.pixel_envs`);
:func:`linear_probe` measures what such features hold.

References:
  Kendall, Hawke, Janz, Mazur, Reda, Allen, Lam, Bewley, Shah (2018), Learning to Drive in a Day. arXiv:1807.00412.
  Kingma, Welling (2014), Auto-Encoding Variational Bayes. ICLR.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from dpgcore import _validate
from dpgcore.pixels import frames_to_inputs, gaussian_kl, gaussian_log_likelihood, reparameterize
from dpgcore.rl.networks import DTYPE, _check_input, _check_params, _mlp_apply, _mlp_apply_numpy, _mlp_init, host_params

# Training is priced at this many seconds per multiply-add (forward and backward through both MLPs): a lower bound, a
# tenth of what the course's 2-core machine takes, so that only requests of hours are refused, never a scaled-up lab.
_SECONDS_PER_MAC = 1e-11

__all__ = ["VAEParams", "vae_init", "encode", "decode", "elbo", "VAETrainResult", "train_vae", "host_vae", "encode_numpy",
           "linear_probe"]


class VAEParams(NamedTuple):
    """Encoder: image -> hidden (ReLU) -> (mean, log_var); decoder: z -> hidden (ReLU) -> pixel means (sigmoid).
    Each is an MLP of :mod:`dpgcore.rl.networks`, a list of ``(W, b)`` pairs."""

    encoder: list
    decoder: list


def vae_init(key, image_size: int, latent_dim: int, hidden: int = 128) -> VAEParams:
    """Fresh VAE parameters (float32), for flattened images of ``image_size`` pixels.

    Raises:
      ValueError: ``key`` not a jax.random key, a size that is not an integer >= 1, or parameters larger than
        :data:`dpgcore._validate.MEMORY_BUDGET_BYTES`.
    """
    key = _validate.key(key)
    image_size, latent_dim, hidden = _sizes(image_size, latent_dim, hidden)
    k_enc, k_dec = jax.random.split(key)
    return VAEParams(_mlp_init(k_enc, (image_size, hidden, 2 * latent_dim)), _mlp_init(k_dec, (latent_dim, hidden, image_size)))


def _sizes(image_size, latent_dim, hidden) -> tuple[int, int, int]:
    sizes = {"image_size": _validate.count(image_size, "image_size", what="pixels per flattened image"),
             "latent_dim": _validate.count(latent_dim, "latent_dim", what="size of z"),
             "hidden": _validate.count(hidden, "hidden", what="width of the hidden layers")}
    name = max(sizes, key=sizes.get)
    _validate.fits(3.0 * sizes["hidden"] * (sizes["image_size"] + sizes["latent_dim"]) + sizes["image_size"], name,
                   sizes[name], "the VAE's float32 parameters", itemsize=4)
    return sizes["image_size"], sizes["latent_dim"], sizes["hidden"]


def _price_training(steps: int, batch_size: int, hidden: int, image_size: int, latent_dim: int,
                    names: dict | None = None) -> None:
    """Refuse a training run over the memory or work budget, naming the largest of its sizes."""
    names = names or {"steps": "steps", "batch_size": "batch_size", "hidden": "hidden"}
    _validate.fits(float(batch_size) * (2 * image_size + 2 * hidden + 3 * latent_dim), names["batch_size"], batch_size,
                   "one batch's activations", itemsize=4)
    macs = 3.0 * steps * batch_size * hidden * (2 * image_size + 3 * latent_dim)  # forward and backward, both MLPs
    sizes = {"steps": steps, "batch_size": batch_size, "hidden": hidden}
    name = max(sizes, key=sizes.get)
    _validate.work(macs * _SECONDS_PER_MAC, names[name], sizes[name], f"{steps} Adam steps on batches of {batch_size}",
                   f"use a smaller {names[name]}")


def _check_vae(params, name: str = "params") -> tuple[int, int]:
    """A :class:`VAEParams` whose encoder and decoder fit together; returns ``(image_size, latent_dim)``."""
    if not isinstance(params, VAEParams):
        raise ValueError(f"{name} must be VAEParams (from vae_init or train_vae), got {_validate.show(params)}")
    enc, dec = _check_params(params.encoder, f"{name}.encoder"), _check_params(params.decoder, f"{name}.decoder")
    if enc[-1] != 2 * dec[0] or dec[-1] != enc[0]:
        raise ValueError(f"{name} must have an encoder D -> 2 latent_dim and a decoder latent_dim -> D, got widths "
                         f"{enc} and {dec}")
    return enc[0], dec[0]


def encode(params: VAEParams, x):
    """``x`` ``(..., D)`` in [0, 1] -> ``(mean, log_var)``, each ``(..., latent_dim)``."""
    image_size, _ = _check_vae(params)
    _check_input(x, "x", image_size, "(..., D), D the image's pixels")
    out = _mlp_apply(params.encoder, x)
    mean, log_var = jnp.split(out, 2, axis=-1)
    return mean, log_var


def decode(params: VAEParams, z):
    """``z`` ``(..., latent_dim)`` -> pixel means ``(..., D)`` in (0, 1)."""
    _, latent_dim = _check_vae(params)
    _check_input(z, "z", latent_dim, "(..., latent_dim)")
    return jax.nn.sigmoid(_mlp_apply(params.decoder, z))


def elbo(params: VAEParams, x, eps, obs_sigma: float):
    r"""The one-sample ELBO of each image, with the noise ``eps`` given (so it is a pure function).

    .. math::
        \log N\big(x;\, \mathrm{decode}(\mu + \sigma\odot\epsilon),\, s^2 I\big)
        - \mathrm{KL}\big(N(\mu, \mathrm{diag}\,\sigma^2)\,\|\,N(0, I)\big), \quad (\mu, \log\sigma^2) = \mathrm{encode}(x)

    Args:
      x: ``(..., D)`` images in [0, 1].
      eps: ``(..., latent_dim)`` standard normal draws.
      obs_sigma: the decoder's pixel noise ``s`` (> 0).

    Returns:
      ``(...)``: an unbiased estimate of each image's ELBO (in nats), a lower bound on :math:`\log p(x)` in expectation.

    Checked once when traced under ``jax.jit`` (concrete inputs also for NaN and inf).
    """
    image_size, latent_dim = _check_vae(params)
    _check_input(x, "x", image_size, "(..., D), D the image's pixels")
    _check_input(eps, "eps", latent_dim, "(..., latent_dim)")
    if tuple(x.shape[:-1]) != tuple(eps.shape[:-1]):
        raise ValueError(f"eps must have x's leading dims, one draw per image: x {tuple(x.shape)}, eps {tuple(eps.shape)}")
    if not _validate._is_tracer(obs_sigma):
        _validate.real(obs_sigma, "obs_sigma", low=0.0, low_open=True, what="pixel noise of the decoder")
    return _elbo(params, x, eps, obs_sigma)


def _elbo(params: VAEParams, x, eps, obs_sigma):
    mean, log_var = jnp.split(_mlp_apply(params.encoder, x), 2, axis=-1)
    recon = jax.nn.sigmoid(_mlp_apply(params.decoder, reparameterize(mean, log_var, eps)))
    return gaussian_log_likelihood(x, recon, obs_sigma) - gaussian_kl(mean, log_var)


class VAETrainResult(NamedTuple):
    params: VAEParams
    elbo_history: np.ndarray  # (steps,): the mean one-sample ELBO of each training batch, nats per image


def train_vae(frames, latent_dim: int, steps: int, seed: int, *, hidden: int = 128, batch_size: int = 128,
              learning_rate: float = 2e-3, obs_sigma: float = 0.05) -> VAETrainResult:
    r"""Fit a VAE to ``frames`` by Adam on minus the one-sample ELBO (Kingma and Welling, 2014).

    Args:
      frames: ``(N, H, W)`` uint8 images (from :func:`dpgcore.pixels.render`).
      latent_dim: size of z (>= 1).
      steps: Adam steps (>= 1), each on a batch drawn uniformly with replacement.
      seed: everything random (initialisation, batches, eps) comes from ``jax.random.key(seed)``.
      obs_sigma: the decoder's pixel noise; smaller values weigh reconstruction more against the KL.

    Returns:
      the trained parameters and the ELBO of every batch.

    Raises:
      ValueError: frames not ``(N, H, W)`` uint8, or a non-positive size.
    """
    if not _validate._is_array(frames):
        raise ValueError(f"frames must be a non-empty (N, height, width) uint8 array from pixels.render, got "
                         f"{_validate.show(frames)}")
    f = np.asarray(frames)
    if f.ndim != 3 or f.dtype != np.uint8 or len(f) == 0 or f.shape[1] * f.shape[2] == 0:
        raise ValueError(f"frames must be a non-empty (N, height, width) uint8 array from pixels.render, got {f.dtype} {f.shape}")
    image_size, latent_dim, hidden = _sizes(f.shape[1] * f.shape[2], latent_dim, hidden)
    steps = _validate.count(steps, "steps", what="Adam steps")
    batch_size = _validate.count(batch_size, "batch_size", what="frames per Adam step")
    seed = _validate.seed(seed)
    learning_rate = _validate.real(learning_rate, "learning_rate", low=0.0, low_open=True, what="Adam step size")
    obs_sigma = _validate.real(obs_sigma, "obs_sigma", low=0.0, low_open=True, what="pixel noise of the decoder")
    _price_training(steps, batch_size, hidden, image_size, latent_dim)
    data = jnp.asarray(frames_to_inputs(f))
    key = jax.random.key(seed)
    key, k_init = jax.random.split(key)
    params = vae_init(k_init, data.shape[1], latent_dim, hidden)
    optimizer = optax.adam(learning_rate)
    params, history = _train_vae_scan(params, optimizer.init(params), data, key, optimizer, int(steps), int(batch_size),
                                      float(obs_sigma))
    return VAETrainResult(params, np.asarray(history))


@functools.partial(jax.jit, static_argnums=(4, 5, 6, 7))
def _train_vae_scan(params, opt_state, data, key, optimizer, steps, batch_size, obs_sigma):
    latent_dim = params.decoder[0][0].shape[0]

    def loss(p, x, eps):
        return -jnp.mean(_elbo(p, x, eps, obs_sigma))

    def step(carry, k):
        p, s = carry
        k_idx, k_eps = jax.random.split(k)
        x = data[jax.random.randint(k_idx, (batch_size,), 0, data.shape[0])]
        eps = jax.random.normal(k_eps, (batch_size, latent_dim), DTYPE)
        value, grads = jax.value_and_grad(loss)(p, x, eps)
        updates, s = optimizer.update(grads, s, p)
        return (optax.apply_updates(p, updates), s), -value

    (params, _), history = jax.lax.scan(step, (params, opt_state), jax.random.split(key, steps))
    return params, history


def host_vae(params: VAEParams) -> VAEParams:
    """A numpy copy of the parameters, for :func:`encode_numpy` on the host (one env step at a time)."""
    _check_vae(params)
    return host_params(params)


def encode_numpy(params: VAEParams, x: np.ndarray) -> np.ndarray:
    """The encoder's mean :math:`\\mu(x)` in numpy float32 (the frozen, deterministic encoding); ``x`` ``(..., D)``.

    Called once per environment step with pixel observations: it checks what comes out (finite, ``latent_dim``
    wide), and only when that fails every argument, so the message names the one at fault.
    """
    try:
        x32 = np.asarray(x, np.float32)
        out = _mlp_apply_numpy(params.encoder, x32)
        mean = out[..., : out.shape[-1] // 2]
        ok = (isinstance(params, VAEParams) and mean.shape[-1] == params.decoder[0][0].shape[-2]
              and np.isfinite(x32).all() and np.isfinite(mean).all())  # ReLU can hide an inf input: both are checked
    except Exception:  # noqa: BLE001 - whatever it was, the full checks below name the argument
        ok = False
    if ok:
        return mean
    image_size, _ = _check_vae(params)
    _check_input(x, "x", image_size, "(..., D), D the image's pixels", float32=True)
    raise ValueError("encode_numpy's encoding is not finite although params and x are: are the parameters finite?")


# ---------------------------------------------------------------------------------------------------------------
# What a representation holds
# ---------------------------------------------------------------------------------------------------------------


def linear_probe(train_features, train_targets, test_features, test_targets) -> np.ndarray:
    r"""Held-out :math:`R^2` of the least-squares affine map from features to each target.

    .. math:: R^2_k = 1 - \frac{\sum_i (y_{ik} - \hat y_{ik})^2}{\sum_i (y_{ik} - \bar y_k)^2}

    with :math:`\hat y = [f, 1] W`, ``W`` fitted on the training rows only, :math:`\bar y` the test mean.

    Args:
      train_features: ``(n, p)``; train_targets: ``(n, k)``; test_*: ``(m, p)``, ``(m, k)``.

    Returns:
      ``(k,)``: 1 is a perfect linear read-out, 0 no better than the mean, negative worse.
    """
    names = ("train_features", "train_targets", "test_features", "test_targets")
    xs = [_validate.array(a, name, ndim=2, shape_text="(rows, columns)")
          for name, a in zip(names, (train_features, train_targets, test_features, test_targets))]
    f_tr, y_tr, f_te, y_te = xs
    if len(f_tr) != len(y_tr) or len(f_te) != len(y_te):
        raise ValueError(f"features and targets need the same number of rows, got train_features/train_targets "
                         f"{len(f_tr)}/{len(y_tr)} and test_features/test_targets {len(f_te)}/{len(y_te)}")
    if f_tr.shape[1] != f_te.shape[1] or y_tr.shape[1] != y_te.shape[1]:
        raise ValueError(f"train and test need the same columns, got train_features {f_tr.shape} and test_features "
                         f"{f_te.shape}, train_targets {y_tr.shape} and test_targets {y_te.shape}")
    if len(f_tr) == 0 or len(y_te) < 2 or not np.all(np.ptp(y_te, axis=0) > 0):
        raise ValueError("train_features needs at least one row, and test_targets at least two rows in which every column "
                         "varies (R^2 divides by the test targets' variance)")
    try:
        with np.errstate(over="ignore", invalid="ignore"):
            design = np.column_stack([f_tr, np.ones(len(f_tr))])
            W, *_ = np.linalg.lstsq(design, y_tr, rcond=None)
            pred = np.column_stack([f_te, np.ones(len(f_te))]) @ W
            r2 = 1.0 - np.sum((y_te - pred) ** 2, axis=0) / np.sum((y_te - y_te.mean(axis=0)) ** 2, axis=0)
    except np.linalg.LinAlgError:  # the least squares did not converge: overflow in the design
        r2 = np.full(y_te.shape[1], np.nan)
    if not np.isfinite(r2).all():
        raise ValueError("the probe overflows float64: train_features, train_targets, test_features or test_targets "
                         "too large; rescale them")
    return r2
