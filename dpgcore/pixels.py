r"""Learning from pixels in miniature: a camera for the pendulum, and the Gaussian identities behind a VAE.

Kendall et al. (2018) trained DDPG on a real car from a camera image plus speed
and steering, much faster when a variational autoencoder (VAE) first
compressed the image. Here the "camera" is :func:`render`, a deterministic
numpy drawing of InvertedPendulum's cart and pole from its joint positions
``qpos = (cart x, pole angle)``; :func:`frames_to_inputs` turns frames into a
network's inputs. A VAE maps a frame to a Gaussian
:math:`q(z\mid x) = N(\mu(x), \mathrm{diag}\,\sigma^2(x))` and back, trained on the
evidence lower bound

.. math::
    \mathrm{ELBO}(x) = \mathbb{E}_{\epsilon\sim N(0, I)}\big[\log p(x \mid z = \mu + \sigma\odot\epsilon)\big]
    - \mathrm{KL}\big(N(\mu, \mathrm{diag}\,\sigma^2)\,\|\,N(0, I)\big).

This module holds the identities that bound rests on (the closed-form KL,
Gauss-Hermite expectations, the reparameterisation, the pathwise and
score-function gradient estimators and their exact variances); they compute
in whatever precision they are given: float64 for the checks. The VAE itself,
float32 learning code like the rest of ``dpgcore.rl``, is :mod:`dpgcore.rl.vae`.

References:
  Kendall, Hawke, Janz, Mazur, Reda, Allen, Lam, Bewley, Shah (2018), Learning to Drive in a Day. arXiv:1807.00412.
  Kingma, Welling (2014), Auto-Encoding Variational Bayes. ICLR.
  Mohamed, Rosca, Figurnov, Mnih (2020), Monte Carlo Gradient Estimation in Machine Learning. JMLR.
"""

from __future__ import annotations

import functools
from typing import Callable

import jax.numpy as jnp
import numpy as np

from dpgcore import (
    _float64,  # noqa: F401  (float64 theory: see dpgcore/_float64.py)
    _validate,
)

__all__ = [
    "HEIGHT",
    "WIDTH",
    "POLE_LENGTH",
    "PIXEL",
    "COLUMN_OFFSETS",
    "ROW_HEIGHTS",
    "render",
    "frames_to_inputs",
    "gaussian_kl",
    "reparameterize",
    "gaussian_log_likelihood",
    "gauss_hermite_expectation",
    "kl_by_quadrature",
    "pathwise_gradient_samples",
    "score_function_samples",
    "gradient_estimator_variances",
]

# ---------------------------------------------------------------------------------------------------------------
# The camera
# ---------------------------------------------------------------------------------------------------------------

HEIGHT, WIDTH = 24, 24
HALF_WIDTH = 0.4  # the camera rides on the cart and sees 0.4 m either side of it
PIXEL = 2 * HALF_WIDTH / WIDTH  # square pixels, 1/30 m
Z_BOTTOM = -0.1  # the lowest row sees 0.1 m below the rail; the top row 0.7 m above it
POLE_LENGTH = 0.6  # InvertedPendulum's pole: fromto 0 0 0 -> 0 0 0.6, capsule radius 0.049
POLE_RADIUS = 0.049
CART_HALF_LENGTH, CART_RADIUS = 0.1, 0.08
RAIL_HALF_LENGTH, RAIL_RADIUS = 1.0, 0.04  # the slider's range, [-1, 1]
RAIL_SHADES = (40.0, 140.0)  # the rail is painted from dark (x = -1) to bright (x = 1), like a ruler
INTENSITY = {"cart": 180.0, "pole": 255.0}

# pixel centres: each column's offset from the cart and each row's height above the rail (m), row 0 at the top
COLUMN_OFFSETS = -HALF_WIDTH + (np.arange(WIDTH) + 0.5) * PIXEL
ROW_HEIGHTS = Z_BOTTOM + HEIGHT * PIXEL - (np.arange(HEIGHT) + 0.5) * PIXEL
_XS, _ZS = COLUMN_OFFSETS, ROW_HEIGHTS


def render(qpos) -> np.ndarray:
    r"""A grayscale frame of the pole, seen by a camera riding on the cart, from the joint positions alone.

    The camera moves with the cart (as the paper's camera rides on the car) and
    sees 0.4 m either side of it: the cart in the middle, the pole from the cart
    to :math:`(L\sin\theta,\; L\cos\theta)` relative to it (``L = 0.6``), and the
    world-fixed rail moving past (x from -1 to 1), painted with a shade that
    grows linearly along it, from dark at x = -1 to bright at x = 1 (as a lane's
    markings tell a driver where the car is). So the image shows the angle
    directly and the cart's position through the rail's shade and ends. Each
    part is drawn with one pixel of anti-aliasing (coverage
    :math:`\mathrm{clip}(1/2 - d/h, 0, 1)` of its signed distance ``d``, ``h`` the
    pixel size) so the image varies continuously with ``qpos``; overlapping parts
    take the larger intensity. Pure numpy, no randomness: the same ``qpos`` gives
    the same bytes.

    Args:
      qpos: ``(2,)`` or ``(N, 2)``: cart position (m) and pole angle (rad, 0 upright).

    Returns:
      ``(HEIGHT, WIDTH)`` = ``(24, 24)`` or ``(N, 24, 24)``, uint8.

    Raises:
      ValueError: if ``qpos`` is not ``(..., 2)`` or not finite.
    """
    q = _validate.array(qpos, "qpos", finite=False, what="cart x and pole angle")
    if q.ndim not in (1, 2) or q.shape[-1] != 2:
        raise ValueError(
            f"qpos must have shape (2,) or (N, 2) = (cart x, pole angle), got {q.shape}; pass env.unwrapped.data.qpos"
        )
    if not np.all(np.isfinite(q)):
        raise ValueError(f"qpos must be finite, got {q[~np.isfinite(q)][0]}")
    single = q.ndim == 1
    q = q.reshape(-1, 2)
    x, theta = q[:, 0, None, None], q[:, 1, None, None]  # (N, 1, 1) against the (H, W) pixel grid
    px, pz = _XS[None, None, :], _ZS[None, :, None]  # camera coordinates: the cart is at px = 0
    # the cart and pole do not move in the camera's frame
    cart = _coverage(_segment_distance(px, pz, -CART_HALF_LENGTH, 0.0, CART_HALF_LENGTH, 0.0) - CART_RADIUS)
    pole = _coverage(_segment_distance(px, pz, 0.0, 0.0, POLE_LENGTH * np.sin(theta), POLE_LENGTH * np.cos(theta)) - POLE_RADIUS)
    # the rail does: world x = px + x
    wx = px + x
    rail = _coverage(_segment_distance(wx, pz, -RAIL_HALF_LENGTH, 0.0, RAIL_HALF_LENGTH, 0.0) - RAIL_RADIUS)
    dark, bright = RAIL_SHADES
    shade = dark + (bright - dark) * (np.clip(wx, -RAIL_HALF_LENGTH, RAIL_HALF_LENGTH) + RAIL_HALF_LENGTH) / (2 * RAIL_HALF_LENGTH)
    image = np.maximum(np.maximum(INTENSITY["pole"] * pole, INTENSITY["cart"] * cart), shade * rail)
    image = np.rint(image).astype(np.uint8)
    return image[0] if single else image


def _segment_distance(px, pz, ax, az, bx, bz):
    """Euclidean distance from points (px, pz) to the segment from (ax, az) to (bx, bz), broadcast."""
    dx, dz = bx - ax, bz - az
    length2 = np.maximum(dx * dx + dz * dz, 1e-300)
    t = np.clip(((px - ax) * dx + (pz - az) * dz) / length2, 0.0, 1.0)
    return np.hypot(px - (ax + t * dx), pz - (az + t * dz))


def _coverage(signed_distance):
    return np.clip(0.5 - signed_distance / PIXEL, 0.0, 1.0)


def frames_to_inputs(frames) -> np.ndarray:
    """uint8 frames ``(..., H, W)`` as float32 VAE inputs ``(..., H*W)`` in [0, 1]."""
    if frames is None or isinstance(frames, (str, bytes)):
        raise ValueError(f"frames must be uint8 images (from pixels.render), got {_validate.show(frames)}")
    f = np.asarray(frames)
    if f.ndim < 2:
        raise ValueError(f"frames must have shape (..., height, width), got {f.shape}")
    if f.dtype != np.uint8:
        raise ValueError(f"frames must be uint8 images (from pixels.render), got dtype {f.dtype}")
    return (f.reshape(*f.shape[:-2], -1) / 255.0).astype(np.float32)


# ---------------------------------------------------------------------------------------------------------------
# Gaussian identities (any precision; float64 in the checks)
# ---------------------------------------------------------------------------------------------------------------
# Each checks its arguments once, where they are concrete; under jax.grad or jit (the VAE's training step) a traced
# argument only has its shape checked, and the result is not inspected.


def _arg(x, name: str, what: str = "", ndim: int | None = None):
    """``x`` checked (real, finite, at least one dimension) and returned in its own precision."""
    checked = _validate.array(x, name, what=what, ndim=ndim)
    if _validate._is_tracer(x):
        return x
    if checked.ndim == 0:
        raise ValueError(f"{name} must be an array of at least one dimension (..., d), got a scalar {float(checked)}")
    return x if _validate._is_array(x) else jnp.asarray(checked)


def _same_shape(**arrays) -> None:
    """The arguments broadcast together (leading axes may broadcast; the last, the dimension d, too)."""
    shapes = {name: tuple(np.shape(a)) for name, a in arrays.items()}
    try:
        np.broadcast_shapes(*shapes.values())
    except ValueError:
        shown = ", ".join(f"{name} {shape}" for name, shape in shapes.items())
        raise ValueError(f"{' and '.join(shapes)} must have shapes that broadcast together, got {shown}") from None


def _finite_result(out, what: str, **args):
    """``out``, unless it is concrete and holds a NaN or inf: then which inputs are too large for float64."""
    values = (out,) if not isinstance(out, dict) else tuple(out.values())
    if any(_validate._is_tracer(v) for v in values) or all(np.all(np.isfinite(np.asarray(v))) for v in values):
        return out
    sizes = ", ".join(f"{name} up to {float(np.max(np.abs(np.asarray(v, np.float64)))):.3g} in magnitude"
                      for name, v in args.items() if not _validate._is_tracer(v))
    raise ValueError(f"{what} overflows float64 at these inputs ({sizes}); rescale them")


def _check_nodes(n_nodes) -> int:
    """A Gauss-Hermite order, priced: the nodes come from an eigenvalue problem of size n_nodes."""
    n_nodes = _validate.count(n_nodes, "n_nodes", what="quadrature nodes")
    _validate.fits(float(n_nodes) ** 2, "n_nodes", n_nodes, "the Gauss-Hermite eigenvalue problem")
    _validate.work(float(n_nodes) ** 3 * 1e-9, "n_nodes", n_nodes, "the Gauss-Hermite nodes")
    return n_nodes


def _scalar(x, name: str, positive: bool = False):
    return _validate.real(x, name, low=0.0 if positive else None, low_open=positive,
                          what="standard deviation" if positive else "")


def gaussian_kl(mean, log_var):
    r"""KL divergence of a diagonal Gaussian from the standard normal, in closed form.

    .. math::
        \mathrm{KL}\big(N(\mu, \mathrm{diag}\,\sigma^2)\,\|\,N(0, I)\big)
        = \tfrac12 \sum_{j}\big(\sigma_j^2 + \mu_j^2 - 1 - \log\sigma_j^2\big)

    Args:
      mean: ``(..., d)``.
      log_var: ``(..., d)``, :math:`\log\sigma^2`.

    Returns:
      ``(...)``, non-negative, zero only at ``mean = 0, log_var = 0``.

    Raises:
      ValueError: an argument not a finite real array, shapes that do not broadcast, or inputs so large the KL
      overflows float64.
    """
    mean, log_var = _arg(mean, "mean"), _arg(log_var, "log_var")
    _same_shape(mean=mean, log_var=log_var)
    out = 0.5 * jnp.sum(jnp.exp(log_var) + mean**2 - 1.0 - log_var, axis=-1)
    return _finite_result(out, "the KL", mean=mean, log_var=log_var)


def reparameterize(mean, log_var, eps):
    r""":math:`z = \mu + \sigma\odot\epsilon`, :math:`\sigma = \exp(\tfrac12\log\sigma^2)`: a sample of
    :math:`N(\mu, \mathrm{diag}\,\sigma^2)` that is a differentiable function of :math:`(\mu, \log\sigma^2)`
    when :math:`\epsilon \sim N(0, I)` is drawn outside. Shapes broadcast."""
    mean, log_var, eps = _arg(mean, "mean"), _arg(log_var, "log_var"), _arg(eps, "eps")
    _same_shape(mean=mean, log_var=log_var, eps=eps)
    out = mean + jnp.exp(0.5 * log_var) * eps
    return _finite_result(out, "the sample", mean=mean, log_var=log_var, eps=eps)


def gaussian_log_likelihood(x, mean, sigma):
    r""":math:`\log N(x; \text{mean}, \sigma^2 I) = -\tfrac12\sum_i (x_i - m_i)^2/\sigma^2 - D\log(\sigma\sqrt{2\pi})`, over the last axis.

    ``x`` and ``mean`` are ``(..., D)`` and broadcast; ``sigma > 0`` is a number.
    """
    x, mean = _arg(x, "x"), _arg(mean, "mean")
    sigma = _validate.real(sigma, "sigma", low=0.0, low_open=True, what="standard deviation")
    _same_shape(x=x, mean=mean)
    d = x.shape[-1]
    out = -0.5 * jnp.sum(((x - mean) / sigma) ** 2, axis=-1) - d * jnp.log(sigma * jnp.sqrt(2.0 * jnp.pi))
    return _finite_result(out, "the log-likelihood", x=x, mean=mean)


@functools.lru_cache(maxsize=16)
def _hermite_nodes(n_nodes: int):
    nodes, weights = np.polynomial.hermite_e.hermegauss(n_nodes)  # weight exp(-x^2 / 2)
    return nodes, weights / np.sqrt(2.0 * np.pi)


def gauss_hermite_expectation(f: Callable, mean, std, n_nodes: int = 64):
    r""":math:`\mathbb{E}_{\epsilon\sim N(0,1)} f(\mu + \sigma\epsilon) \approx \sum_k w_k f(\mu + \sigma x_k)`.

    Gauss-Hermite quadrature with ``n_nodes`` nodes is exact for polynomials of
    degree below ``2 n_nodes`` and converges geometrically for smooth ``f``;
    it is a jax function of ``mean`` and ``std``, so ``jax.grad`` of it is the
    exact derivative of the quadrature expectation.

    Args:
      f: a scalar function, vectorised over an array of nodes (jax.numpy).
      mean, std: scalars (std > 0).
      n_nodes: at least 1.
    """
    _validate.callable_(f, "f", "mapping an array of nodes to values")
    mean, std = _scalar(mean, "mean"), _scalar(std, "std", positive=True)
    nodes, weights = _hermite_nodes(_check_nodes(n_nodes))
    out = jnp.sum(jnp.asarray(weights) * f(mean + std * jnp.asarray(nodes)))
    return _finite_result(out, "the expectation of f", mean=mean, std=std)


def kl_by_quadrature(mean, log_var, n_nodes: int = 64):
    r"""The same KL as :func:`gaussian_kl`, as :math:`\sum_j \mathbb{E}_{q_j}[\log q_j(z) - \log N(z; 0, 1)]` by
    Gauss-Hermite quadrature per coordinate (an independent computation: no closed form used). Inputs ``(d,)``."""
    mean = _validate.array(mean, "mean", ndim=1, shape_text="(d,)")
    log_var = _validate.array(log_var, "log_var", shape=mean.shape, shape_text="(d,), the shape of mean")
    n_nodes = _check_nodes(n_nodes)
    _validate.work(mean.size * 2e-3, "mean", f"of size {mean.size}", "one quadrature per coordinate")
    _finite_result(np.exp(0.5 * log_var), "exp(log_var / 2), the standard deviation,", log_var=log_var)
    if np.any(np.exp(0.5 * log_var) == 0):
        raise ValueError(f"log_var down to {float(log_var.min()):.3g} gives a standard deviation that underflows to 0 in "
                         "float64; the KL is then infinite")
    total = 0.0
    for m, lv in zip(mean.ravel(), log_var.ravel()):
        s = np.exp(0.5 * lv)

        def log_ratio(z, m=m, s=s):
            return (-0.5 * ((z - m) / s) ** 2 - jnp.log(s)) - (-0.5 * z**2)

        total += float(gauss_hermite_expectation(log_ratio, m, s, n_nodes))
    return _finite_result(total, "the KL", mean=mean, log_var=log_var)


def pathwise_gradient_samples(df: Callable, mean, std, eps):
    r"""Per-sample reparameterisation (pathwise) estimates of :math:`\nabla_{(\mu,\sigma)}\mathbb{E}f(\mu+\sigma\epsilon)`.

    .. math:: \hat g = f'(\mu + \sigma\epsilon)\,(1, \epsilon)

    Args:
      df: the derivative :math:`f'` (vectorised).
      eps: ``(n,)`` standard normal draws.

    Returns:
      ``(n, 2)``: columns d/d mean, d/d std.
    """
    _validate.callable_(df, "df", "the derivative f'")
    mean, std = _scalar(mean, "mean"), _scalar(std, "std", positive=True)
    eps = jnp.asarray(_arg(eps, "eps", "standard normal draws", ndim=1))
    slope = df(mean + std * eps)
    out = jnp.stack([slope, slope * eps], axis=-1)
    return _finite_result(out, "the pathwise estimates", mean=mean, std=std, eps=eps)


def score_function_samples(f: Callable, mean, std, eps, baseline=0.0):
    r"""Per-sample score-function (likelihood-ratio, REINFORCE) estimates of the same gradient.

    .. math:: \hat g = \big(f(z) - b\big)\,\nabla_{(\mu,\sigma)}\log N(z; \mu, \sigma^2)
        = \big(f(z) - b\big)\,\big(\epsilon/\sigma,\; (\epsilon^2 - 1)/\sigma\big), \quad z = \mu + \sigma\epsilon

    A constant baseline :math:`b` keeps it unbiased (the score has mean 0) and changes its variance: with
    :math:`b = f(\mu)`, :math:`f(z) - b \approx \sigma\epsilon f'(\mu)` cancels the :math:`1/\sigma` of the score.

    Returns:
      ``(n, 2)``: columns d/d mean, d/d std.
    """
    _validate.callable_(f, "f", "the function whose expectation is differentiated")
    mean, std = _scalar(mean, "mean"), _scalar(std, "std", positive=True)
    baseline = _scalar(baseline, "baseline")
    eps = jnp.asarray(_arg(eps, "eps", "standard normal draws", ndim=1))
    value = f(mean + std * eps) - baseline
    out = jnp.stack([value * eps / std, value * (eps**2 - 1.0) / std], axis=-1)
    return _finite_result(out, "the score-function estimates", mean=mean, std=std, eps=eps, baseline=baseline)


def gradient_estimator_variances(f: Callable, df: Callable, mean, std, n_nodes: int = 96, baseline=0.0) -> dict:
    r"""Exact means and per-sample variances of both estimators, by Gauss-Hermite quadrature.

    ``baseline`` is the score-function estimator's constant :math:`b` (:func:`score_function_samples`).

    Returns:
      ``{"gradient": (2,), "pathwise_variance": (2,), "score_variance": (2,)}``, components (d/d mean, d/d std).
      Both estimators are unbiased, so their means are the same ``gradient``.
    """
    _validate.callable_(f, "f", "the function whose expectation is differentiated")
    _validate.callable_(df, "df", "the derivative f'")
    mean, std = _scalar(mean, "mean"), _scalar(std, "std", positive=True)
    baseline = _scalar(baseline, "baseline")
    n_nodes = _check_nodes(n_nodes)

    def moments(sample_fn):
        first = [gauss_hermite_expectation(lambda e: sample_fn(e)[..., k], 0.0, 1.0, n_nodes) for k in range(2)]
        second = [gauss_hermite_expectation(lambda e: sample_fn(e)[..., k] ** 2, 0.0, 1.0, n_nodes) for k in range(2)]
        return jnp.stack(first), jnp.stack(second)

    p1, p2 = moments(lambda e: pathwise_gradient_samples(df, mean, std, e))
    s1, s2 = moments(lambda e: score_function_samples(f, mean, std, e, baseline))
    return {"gradient": p1, "pathwise_variance": p2 - p1**2, "score_mean": s1, "score_variance": s2 - s1**2}
