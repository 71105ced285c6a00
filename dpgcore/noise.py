r"""Exploration noise: Ornstein-Uhlenbeck, i.i.d. Gaussian, parameter-space noise.

The Ornstein-Uhlenbeck process :math:`dx = \theta(\mu - x)\,dt + \sigma\,dW` is
the temporally correlated noise of DDPG; i.i.d. Gaussian action noise is what
TD3 and most later work use. Both are given as whole-path samplers and as a
pure ``init`` / ``step`` pair (state in, state out) for training loops.

References:
  Uhlenbeck & Ornstein (1930), On the theory of the Brownian motion. Phys. Rev.
  Lillicrap et al. (2016), Continuous control with deep reinforcement learning. ICLR.
  Plappert et al. (2018), Parameter Space Noise for Exploration. ICLR.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from dpgcore import _float64  # noqa: F401  (float64 theory: see dpgcore/_float64.py)
from dpgcore import _validate

Array = jax.Array

__all__ = [
    "NoiseState",
    "OrnsteinUhlenbeck",
    "GaussianNoise",
    "autocorrelation",
    "displacement",
    "displacement_variance",
    "ParamNoiseState",
    "perturb_params",
    "action_distance",
    "adapt_param_noise",
]

_METHODS = ("exact", "euler")


class NoiseState(NamedTuple):
    """The state of a noise process: its current value ``x``."""

    x: Array


def _positive(value, name: str, allow_zero: bool = False) -> float:
    return _validate.real(value, name, low=0.0, low_open=not allow_zero)


def _check_path(key, n_steps, shape) -> tuple:
    """Validate a path request; ``shape`` as a tuple of sizes."""
    _validate.key(key)
    n_steps = _validate.integer(n_steps, "n_steps", 0)
    shape = tuple(_validate.integer(s, "shape", 0) for s in np.atleast_1d(shape)) if shape != () else ()
    _validate.fits(float(n_steps) * float(np.prod(shape, dtype=np.float64)), "n_steps", n_steps, f"a path of shape ({n_steps}, *{shape})")
    return n_steps, shape


@dataclass(frozen=True)
class OrnsteinUhlenbeck:
    r"""The Ornstein-Uhlenbeck process :math:`dx = \theta(\mu - x)\,dt + \sigma\,dW`, sampled every ``dt``.

    Exact discretisation (the SDE's solution over one step):

    .. math:: x_{t+1} = \mu + (x_t - \mu)e^{-\theta\,dt} + \sigma\sqrt{\frac{1 - e^{-2\theta\,dt}}{2\theta}}\;\xi_t

    Euler-Maruyama: :math:`x_{t+1} = x_t + \theta(\mu - x_t)dt + \sigma\sqrt{dt}\,\xi_t`, whose stationary
    variance :math:`\sigma^2 / (\theta(2 - \theta\,dt))` exceeds the true :math:`\sigma^2/(2\theta)` and which
    diverges for :math:`\theta\,dt \ge 2`.

    Args:
      theta: mean-reversion rate, > 0 (DDPG: 0.15).
      sigma: diffusion scale, >= 0 (DDPG: 0.2).
      dt: time step, > 0 (DDPG: 1e-2).
      mu: long-run mean.
      method: ``"exact"`` or ``"euler"`` for ``init``/``step``.
    """

    theta: float = 0.15
    sigma: float = 0.2
    dt: float = 1e-2
    mu: float = 0.0
    method: str = "exact"

    def __post_init__(self):
        _positive(self.theta, "theta")
        _positive(self.sigma, "sigma", allow_zero=True)
        _positive(self.dt, "dt")
        _validate.real(self.mu, "mu")
        _check_method(self.method)

    @property
    def stationary_std(self) -> float:
        r""":math:`\sigma / \sqrt{2\theta}`, the standard deviation of the stationary law."""
        return self.sigma / np.sqrt(2 * self.theta)

    @property
    def euler_stationary_variance(self) -> float:
        r""":math:`\sigma^2 / (\theta(2 - \theta\,dt))`, the Euler scheme's own stationary variance (requires :math:`\theta dt < 2`)."""
        if self.theta * self.dt >= 2:
            raise ValueError(f"the Euler scheme has no stationary law for theta * dt >= 2, got {self.theta * self.dt}")
        return self.sigma**2 / (self.theta * (2 - self.theta * self.dt))

    def coefficients(self, method: str | None = None) -> tuple[float, float]:
        r"""``(a, b)`` of the one-step map :math:`x' - \mu = a (x - \mu) + b\,\xi`."""
        method = _check_method(self.method if method is None else method)
        if method == "exact":
            a = np.exp(-self.theta * self.dt)
            return float(a), float(self.sigma * np.sqrt(-np.expm1(-2 * self.theta * self.dt) / (2 * self.theta)))
        if self.theta * self.dt >= 2:
            raise ValueError(
                f"the Euler scheme diverges for theta * dt >= 2 (got {self.theta * self.dt:g}); use method='exact' or a smaller dt"
            )
        return 1.0 - self.theta * self.dt, float(self.sigma * np.sqrt(self.dt))

    def moments_after(self, k: int, method: str | None = None) -> tuple[float, float]:
        r"""After ``k`` steps from a fixed :math:`x_0`: ``(c, v)`` with :math:`\mathbb{E}x_k - \mu = c(x_0 - \mu)`, :math:`\mathrm{Var}\,x_k = v`."""
        a, b = self.coefficients(method)
        return a**k, b**2 * (1 - a ** (2 * k)) / (1 - a**2)

    def autocorrelation(self, lags) -> np.ndarray:
        r"""Stationary autocorrelation :math:`e^{-\theta\,k\,dt}` at integer lags ``k``."""
        return np.exp(-self.theta * self.dt * np.abs(np.asarray(lags, dtype=np.float64)))

    def autocovariance(self, lags, method: str | None = None) -> np.ndarray:
        """Stationary autocovariance at integer lags, of the exact or the Euler chain."""
        a, b = self.coefficients(method)
        return b**2 / (1 - a**2) * a ** np.abs(np.asarray(lags, dtype=np.float64))

    def sample(self, key: Array, n_steps: int, shape=(), method: str | None = None, x0=None) -> Array:
        """A path ``(n_steps, *shape)``: the values after each of ``n_steps`` steps from ``x0`` (default ``mu``).

        Vectorised over ``shape`` (independent coordinates); the same key gives the same path.
        """
        n_steps, shape = _check_path(key, n_steps, shape)
        a, b = self.coefficients(method)
        x0 = jnp.full(shape, self.mu) if x0 is None else jnp.broadcast_to(jnp.asarray(x0, dtype=jnp.float64), shape)
        xi = jax.random.normal(key, (n_steps,) + shape)

        def step(x, e):
            nxt = self.mu + a * (x - self.mu) + b * e
            return nxt, nxt

        return jax.lax.scan(step, x0, xi)[1]

    def init(self, shape=(), x0=None) -> NoiseState:
        """The state at an episode's start: ``x0`` (default ``mu``). Call again to reset."""
        return NoiseState(jnp.full(shape, self.mu) if x0 is None else jnp.broadcast_to(jnp.asarray(x0), shape))

    def step(self, state: NoiseState, key: Array) -> tuple[Array, NoiseState]:
        """One step of ``self.method``: returns ``(noise, new_state)`` with ``noise`` the new value."""
        a, b = self.coefficients()
        x = self.mu + a * (state.x - self.mu) + b * jax.random.normal(key, jnp.shape(state.x))
        return x, NoiseState(x)


@dataclass(frozen=True)
class GaussianNoise:
    """I.i.d. Gaussian action noise, ``N(mu, sigma^2)`` every step, with the interface of :class:`OrnsteinUhlenbeck`."""

    sigma: float = 0.1
    mu: float = 0.0

    def __post_init__(self):
        _positive(self.sigma, "sigma", allow_zero=True)
        _validate.real(self.mu, "mu")

    @property
    def stationary_std(self) -> float:
        return self.sigma

    def autocorrelation(self, lags) -> np.ndarray:
        return (np.asarray(lags) == 0).astype(np.float64)

    def autocovariance(self, lags, method=None) -> np.ndarray:
        return self.sigma**2 * self.autocorrelation(lags)

    def sample(self, key: Array, n_steps: int, shape=(), method=None, x0=None) -> Array:
        n_steps, shape = _check_path(key, n_steps, shape)
        return self.mu + self.sigma * jax.random.normal(key, (n_steps,) + shape)

    def init(self, shape=(), x0=None) -> NoiseState:
        """The state before the first step: ``x0`` if given (broadcast to ``shape``), else the mean.

        I.i.d. noise has no memory, so the state only records the last draw; ``x0`` is kept for the same
        interface as :meth:`OrnsteinUhlenbeck.init`.
        """
        x = jnp.full(shape, self.mu) if x0 is None else jnp.broadcast_to(jnp.asarray(x0, dtype=jnp.float64), shape)
        return NoiseState(x)

    def step(self, state: NoiseState, key: Array) -> tuple[Array, NoiseState]:
        x = self.mu + self.sigma * jax.random.normal(key, jnp.shape(state.x))
        return x, NoiseState(x)


def _check_method(method: str) -> str:
    if method not in _METHODS:
        raise ValueError(f"method must be one of {_METHODS}, got {method!r}")
    return method


# ---------------------------------------------------------------- statistics


def autocorrelation(x, max_lag: int) -> np.ndarray:
    """Empirical autocorrelation of a path ``(T,)`` or paths ``(T, ...)`` at lags ``0..max_lag`` (pooled over paths)."""
    x = np.asarray(x, dtype=np.float64)
    x = x.reshape(x.shape[0], -1) - x.mean(axis=0).reshape(1, -1)
    if not 0 <= max_lag < x.shape[0]:
        raise ValueError(f"max_lag must lie in [0, {x.shape[0] - 1}], got {max_lag}")
    var = np.mean(x * x)
    return np.array([np.mean(x[: x.shape[0] - k] * x[k:]) / var for k in range(max_lag + 1)])


def displacement(noise_path, dt: float, order: int = 1) -> Array:
    r"""Where a system driven by the noise is after each step, from rest at 0.

    ``order=1``: an integrator, :math:`y_{t+1} = y_t + x_t\,dt` (noise as velocity).
    ``order=2``: a point mass, :math:`v_{t+1} = v_t + x_t\,dt`, :math:`y_{t+1} = y_t + v_{t+1}\,dt` (noise as force).

    Returns:
      an array shaped like ``noise_path`` (time first).
    """
    if order not in (1, 2):
        raise ValueError(f"order must be 1 (integrator) or 2 (point mass), got {order}")
    y = jnp.cumsum(jnp.asarray(noise_path) * dt, axis=0)
    return y if order == 1 else jnp.cumsum(y * dt, axis=0)


def displacement_variance(process, n_steps: int, dt: float, order: int = 1, method: str | None = None) -> float:
    r"""Closed-form variance of :func:`displacement` after ``n_steps`` of size ``dt``, the noise starting stationary.

    The position is a weighted sum :math:`y_T = \sum_t w_t x_t` (:math:`w_t = dt` for
    the integrator, :math:`w_t = (T - t)\,dt^2` for the point mass), so
    :math:`\mathrm{Var}\,y_T = \sum_{s,t} w_s w_t\,c(|s - t|)` with the process's stationary
    autocovariance ``c`` (``method`` picks the exact or Euler chain of an OU process).
    """
    if order not in (1, 2):
        raise ValueError(f"order must be 1 (integrator) or 2 (point mass), got {order}")
    dt = _positive(dt, "dt")
    T = int(n_steps)
    cov = process.autocovariance(np.arange(T), method)
    overlap = _weight_overlap(T, dt, order)
    return float(cov[0] * overlap[0] + 2 * np.sum(cov[1:] * overlap[1:]))


def _weight_overlap(T: int, dt: float, order: int) -> np.ndarray:
    r""":math:`\sum_i w_i w_{i+k}` for ``k = 0 .. T-1``, from sums of integers (O(T), not a correlation's O(T^2)).

    Integrator: :math:`dt^2 (T - k)`. Point mass, with :math:`u = T - i`:
    :math:`dt^4 \sum_{u=k+1}^{T} u (u - k) = dt^4 \big[\sum u^2 - k \sum u\big]`; the sums are exact in int64
    while :math:`T(T+1)(2T+1) < 2^{63}` (T up to about 1.6 million).
    """
    k = np.arange(T, dtype=np.int64)
    if order == 1:
        return (T - k) * dt**2
    if T >= 1_600_000:
        raise ValueError(f"n_steps must be below 1,600,000 for the point mass (exact int64 sums), got {T}")
    sum_u = (T * (T + 1) - k * (k + 1)) // 2
    sum_u2 = (T * (T + 1) * (2 * T + 1) - k * (k + 1) * (2 * k + 1)) // 6
    return (sum_u2 - k * sum_u) * dt**4


# ---------------------------------------------------------------- parameter-space noise


class ParamNoiseState(NamedTuple):
    """The adaptive scale of parameter-space noise."""

    scale: Array


def perturb_params(params, key: Array, scale) -> object:
    r"""The parameters plus independent :math:`N(0, \text{scale}^2)` noise on every leaf (same pytree, same dtypes)."""
    key = _validate.key(key)
    leaves, treedef = jax.tree_util.tree_flatten(params)
    keys = jax.random.split(key, len(leaves))
    noisy = [leaf + (scale * jax.random.normal(k, jnp.shape(leaf))).astype(jnp.asarray(leaf).dtype) for leaf, k in zip(leaves, keys)]
    return jax.tree_util.tree_unflatten(treedef, noisy)


def action_distance(perturbed_actions, actions) -> Array:
    r""":math:`\sqrt{\mathbb{E}\,\|\tilde\mu(s) - \mu(s)\|^2 / m}` over a batch ``(B, m)``: Plappert et al.'s distance."""
    return jnp.sqrt(jnp.mean((jnp.asarray(perturbed_actions) - jnp.asarray(actions)) ** 2))


def adapt_param_noise(state: ParamNoiseState, distance, target: float, factor: float = 1.01) -> ParamNoiseState:
    """Shrink the scale by ``factor`` when the action distance exceeds ``target``, grow it otherwise (Plappert et al. 2018)."""
    scale = jnp.where(distance > target, state.scale / factor, state.scale * factor)
    return ParamNoiseState(scale)
