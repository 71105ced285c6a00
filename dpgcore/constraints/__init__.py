r"""Action constraints: exact Euclidean projections, their Jacobians, Frank-Wolfe's linear step.

A projection layer :math:`a = \Pi_C(\hat a)` makes any raw actor output
feasible, but the DPG then flows through its Jacobian,
:math:`\nabla_\theta J = \nabla_\theta \hat\mu^\top\, D\Pi_C(\hat a)^\top\, \nabla_a Q`,
and at a vertex of :math:`C` that Jacobian is zero on the whole normal cone:
every raw output in the cone gets no gradient at all. The Reacher set of the
lecture,

.. math::  C = \{x \in \mathbb{R}^2 : |x_1 + x_2| \le s,\; x_1^2 + x_2^2 \le r^2\},
           \qquad s = 0.1,\; r^2 = 0.02,

is a disk cut by a slab: two segments, two arcs and four corners, each corner
with a 60-degree wedge of raw outputs whose gradient is exactly zero.

Everything is jax, float64, vmap-able and differentiable almost everywhere;
``x`` and ``g`` are ``(2,)`` or ``(B, 2)``.

References:
  Lin, Hung, Yang, Hsieh, Liu (2021). Escaping from Zero Gradient:
  Revisiting Action-Constrained Reinforcement Learning via Frank-Wolfe Policy
  Optimization. UAI. arXiv:2102.11055.
  Frank, Wolfe (1956). An algorithm for quadratic programming. Naval Research
  Logistics Quarterly 3. Jaggi (2013). Revisiting Frank-Wolfe. ICML.
"""

from __future__ import annotations

import functools
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from dpgcore import (
    _float64,  # noqa: F401  (float64 theory: see dpgcore/_float64.py)
    _validate,
)
from dpgcore.constraints._validation import (
    _check_bound,
    _check_entries,
    _check_one_point,
    _check_points,
    _check_rate,
    _check_reacher_set,
    _check_steps,
)

Array = jax.Array

__all__ = [
    "project_box", "project_ball", "project_slab", "project_reacher", "reacher_corners", "reacher_violation",
    "reacher_region", "project_reacher_numpy", "REGIONS", "reacher_lmo", "reacher_wedge_angle", "projection_jacobian",
    "zero_gradient_fraction", "QuadraticBandit", "quadratic_bandit", "projected_dpg_ascent", "projected_search_mimic",
    "frank_wolfe", "penalty_solution",
]

# candidate selection slack, 64 ulps of the scale of the numbers involved: rounding in a candidate is a few ulps, so
# the true projection is never rejected, and the chosen point is feasible to ~1e-14 (|x| <= 10) in float64
_SLACK_ULPS = 64
_TINY = 1e-300

REGIONS = ("interior", "slab face", "arc", "corner wedge")


# ---------------------------------------------------------------- simple sets (the argument checks: _validation.py)


def project_box(x, low, high) -> Array:
    r"""Projection onto the box :math:`[\text{low}, \text{high}]`: :math:`\mathrm{clip}(x, \text{low}, \text{high})`.

    Args:
      x: ``(..., m)``.
      low, high: broadcastable to ``x``, ``low <= high``.

    Raises:
      ValueError: if some ``low > high``, a bound is NaN or does not broadcast to ``x``, or ``x`` is not finite.
      An infinite bound is allowed (a half-open box).
    """
    x_np = _check_entries(x, "x")
    low_np, high_np = _check_bound(low, "low", x_np.shape), _check_bound(high, "high", x_np.shape)
    if np.any(low_np > high_np):
        raise ValueError(f"project_box needs low <= high, got low {low_np} and high {high_np}; swap them?")
    return jnp.clip(jnp.asarray(x_np), low_np, high_np)


def project_ball(x, radius) -> Array:
    r"""Projection onto the ball :math:`\{|x| \le \rho\}`: :math:`x \min(1, \rho / |x|)`.

    Its Jacobian outside the ball is :math:`(\rho/|x|)(I - n n^\top)`, :math:`n = x/|x|`.

    Args:
      x: ``(..., m)``.
      radius: ``rho > 0`` (the radius, not its square).
    """
    radius = _validate.real(radius, "radius", low=0.0, low_open=True, fix="pass the radius rho, not its square")
    x = jnp.asarray(_check_entries(x, "x"))
    sq = jnp.sum(x * x, axis=-1, keepdims=True)
    norm = jnp.sqrt(jnp.maximum(sq, _TINY))  # safe at 0: the where below takes x there, and its gradient stays finite
    return jnp.where(sq <= radius * radius, x, x * (radius / norm))


def project_slab(x, slab: float = 0.1) -> Array:
    r"""Projection onto the slab :math:`\{|x_1 + x_2| \le s\}` (along :math:`n = (1, 1)/\sqrt2`)."""
    slab = _validate.real(slab, "slab", low=0.0, low_open=True, what="half-width, |x1 + x2| <= slab")
    x = _check_entries(x, "x")
    if x.shape[-1] != 2:
        raise ValueError(f"x must have shape (..., 2), got {x.shape}")
    x = jnp.asarray(x)
    u = x[..., 0] + x[..., 1]
    shift = (u - jnp.clip(u, -slab, slab)) / 2.0
    return x - shift[..., None]


# ---------------------------------------------------------------- the Reacher set


def reacher_corners(slab: float = 0.1, radius2: float = 0.02) -> Array:
    r"""The four corners of :math:`C`, where the lines :math:`x_1 + x_2 = \pm s` meet the circle.

    .. math::  c = \tfrac{\pm s}{2}(1, 1) \pm \sqrt{r^2 - s^2/2}\;\tfrac{(1, -1)}{\sqrt2}

    Returns:
      ``(4, 2)``: on the line ``+s`` (two), then on ``-s`` (two).
    """
    slab, radius2 = _check_reacher_set(slab, radius2)
    return _corners(slab, radius2)


def _corners(slab, radius2) -> Array:
    return jnp.asarray(_corners_np(slab, radius2))


@functools.lru_cache(maxsize=64)
def _corners_np(slab, radius2) -> np.ndarray:
    half = np.sqrt(radius2 - slab * slab / 2.0) / np.sqrt(2.0)  # half the chord, per coordinate
    m = slab / 2.0
    corners = np.array([[m + half, m - half], [m - half, m + half], [-m + half, -m - half], [-m - half, -m + half]])
    corners.setflags(write=False)
    return corners


def reacher_violation(x, slab: float = 0.1, radius2: float = 0.02) -> Array:
    r"""Largest constraint violation, :math:`\max(|x_1 + x_2| - s,\; |x|^2 - r^2, 0)`; ``(...)``."""
    slab, radius2 = _check_reacher_set(slab, radius2)
    x = _check_points(x, "x")
    return jnp.maximum(jnp.maximum(jnp.abs(x[..., 0] + x[..., 1]) - slab, jnp.sum(x * x, -1) - radius2), 0.0)


def project_reacher(x, slab: float = 0.1, radius2: float = 0.02) -> Array:
    r"""The exact Euclidean projection onto :math:`C = \{|x_1 + x_2| \le s,\ |x|^2 \le r^2\}`.

    :math:`C` is convex, so :math:`\Pi_C(x)` is unique and is one of eight
    candidates: ``x`` itself, the radial point :math:`r x / |x|`, the
    projections onto the two lines :math:`x_1 + x_2 = \pm s`, and the four
    corners; it is the nearest of those that is feasible. (Projecting onto
    the disk and then onto the slab, or the reverse, gives a feasible point
    here, since each step keeps the other constraint, but in general not the
    nearest one: it is not :math:`\Pi_C`.)

    Its Jacobian is :math:`I` inside, :math:`I - n n^\top` on a face of the
    slab, :math:`(r/|x|)(I - n n^\top)` on an arc, and exactly 0 in each
    corner's normal cone (a 60-degree wedge for the default set).

    Args:
      x: ``(2,)`` or ``(B, 2)``, float64.
      slab: ``s > 0``.
      radius2: ``r^2``, with ``s^2 < 2 r^2`` (so the slab cuts the disk).

    Returns:
      same shape as ``x``; feasible to ~1e-16.

    Raises:
      ValueError: wrong shape, NaN, or a set whose slab does not cut the disk.
    """
    slab, radius2 = _check_reacher_set(slab, radius2)
    x = _check_points(x, "x")
    return _project_reacher(x, slab, radius2)


def _candidates(x: Array, slab, radius2) -> Array:
    radius = jnp.sqrt(radius2)
    sq = jnp.sum(x * x)
    radial = x * (radius / jnp.sqrt(jnp.maximum(sq, jnp.finfo(x.dtype).tiny)))
    u = x[0] + x[1]
    on_plus = x - (u - slab) / 2.0
    on_minus = x - (u + slab) / 2.0
    return jnp.concatenate([jnp.stack([x, radial, on_plus, on_minus]), _corners(slab, radius2).astype(x.dtype)])  # (8, 2)


def _project_one(x: Array, slab, radius2) -> Array:
    # float32 inputs (the rl actor) stay float32; float64 stays exact
    cands = _candidates(x, slab, radius2)
    ulp = _SLACK_ULPS * float(jnp.finfo(x.dtype).eps)  # rounding scales with |x| too (candidates are built from x)
    feasible = (jnp.abs(cands[:, 0] + cands[:, 1]) <= slab + ulp * (slab + jnp.sum(jnp.abs(x)))) & (
        jnp.sum(cands * cands, axis=1) <= radius2 + ulp * (radius2 + jnp.sum(x * x))
    )
    dist = jnp.where(feasible, jnp.sum((cands - x) ** 2, axis=1), jnp.inf)
    best = jnp.argmin(dist)  # ties (x on a boundary) pick the first, x itself: same point
    return cands[best]


@functools.partial(jax.jit, static_argnums=(1, 2))
def _project_reacher(x: Array, slab, radius2) -> Array:
    if x.ndim == 1:
        return _project_one(x, slab, radius2)
    return jax.vmap(lambda p: _project_one(p, slab, radius2))(x)


def project_reacher_numpy(x: np.ndarray, slab: float = 0.1, radius2: float = 0.02) -> np.ndarray:
    """:func:`project_reacher` in numpy for one point ``(2,)``: the same candidates, for an environment wrapper
    that projects every action on the host without a jax dispatch per step (its checks cost microseconds)."""
    slab, radius2 = _check_reacher_set(slab, radius2)
    x = _check_entries(x, "x")
    if x.shape != (2,):
        raise ValueError(f"x must be one point of shape (2,), got {x.shape}; for a batch use project_reacher")
    u = x[0] + x[1]
    if abs(u) <= slab and x @ x <= radius2:
        return x.copy()
    norm = np.sqrt(x @ x)  # > 0: the origin is feasible
    cands = np.concatenate([np.stack([np.sqrt(radius2) * x / norm, x - (u - slab) / 2.0, x - (u + slab) / 2.0]),
                            _corners_np(slab, radius2)])
    ulp = _SLACK_ULPS * np.finfo(np.float64).eps
    ok = (np.abs(cands.sum(1)) <= slab + ulp * (slab + np.sum(np.abs(x)))) & (np.sum(cands * cands, 1) <= radius2 + ulp * (radius2 + x @ x))
    dist = np.where(ok, np.sum((cands - x) ** 2, 1), np.inf)
    return cands[int(np.argmin(dist))]


def reacher_region(x, slab: float = 0.1, radius2: float = 0.02) -> np.ndarray:
    """Which piece of :math:`C` the projection of ``x`` lands on: an index into :data:`REGIONS`.

    0 interior (x feasible), 1 a slab face, 2 an arc, 3 a corner (x in its wedge). ``(...)`` int array.
    """
    slab, radius2 = _check_reacher_set(slab, radius2)
    x = np.asarray(_check_points(x, "x"))
    p = np.asarray(_project_reacher(jnp.asarray(x), slab, radius2))
    feasible = np.all(p == x, axis=-1)  # the projection's own verdict (its slack), so region and Jacobian agree
    on_line = np.abs(np.abs(p[..., 0] + p[..., 1]) - slab) <= 1e-12
    on_circle = np.abs(np.sum(p * p, -1) - radius2) <= 1e-12
    region = np.where(on_line & on_circle, 3, np.where(on_circle, 2, 1))
    return np.where(feasible, 0, region)


def reacher_lmo(g, slab: float = 0.1, radius2: float = 0.02) -> Array:
    r"""Frank-Wolfe's linear step on :math:`C`: :math:`\arg\max_{c \in C} \langle g, c\rangle`.

    A linear function is maximised at an extreme point: the disk's maximiser
    :math:`r g / |g|` when it lies in the slab, else the best of the corners.
    (``g = 0``: every point is a maximiser; returns 0.)

    Args:
      g: ``(2,)`` or ``(B, 2)``, the direction (for Frank-Wolfe, :math:`\nabla_a Q`).

    Returns:
      same shape as ``g``.
    """
    slab, radius2 = _check_reacher_set(slab, radius2)
    return _reacher_lmo(_check_points(g, "g"), slab, radius2)


@functools.partial(jax.jit, static_argnums=(1, 2))
def _reacher_lmo(g: Array, slab, radius2) -> Array:
    corners = _corners(slab, radius2)

    def one(v):
        sq = jnp.sum(v * v)
        radial = v * (jnp.sqrt(radius2) / jnp.sqrt(jnp.maximum(sq, _TINY)))
        in_slab = jnp.abs(radial[0] + radial[1]) <= slab
        corner = corners[jnp.argmax(corners @ v)]
        return jnp.where(sq == 0, jnp.zeros(2), jnp.where(in_slab, radial, corner))

    return one(g) if g.ndim == 1 else jax.vmap(one)(g)


def reacher_wedge_angle(slab: float = 0.1, radius2: float = 0.02) -> float:
    r"""The opening angle (radians) of each corner's normal cone: the wedge of raw outputs that :func:`project_reacher`
    sends to that corner, where its Jacobian is 0. The cone at :math:`c` is spanned by the slab's normal
    :math:`\pm(1, 1)/\sqrt2` and the disk's :math:`c/r`, and :math:`c_1 + c_2 = \pm s`, so :math:`\cos\alpha = s/(\sqrt2\, r)`.
    """
    slab, radius2 = _check_reacher_set(slab, radius2)
    return float(np.arccos(slab / np.sqrt(2.0 * radius2)))


# ---------------------------------------------------------------- Jacobians and the zero gradient


def projection_jacobian(project: Callable, x) -> Array:
    r""":math:`D\Pi(x)`, by forward-mode autodiff: ``(2, 2)`` for ``x (2,)``, ``(B, 2, 2)`` for ``(B, 2)``.

    ``project`` maps one point ``(2,)`` to ``(2,)`` (for example
    ``lambda v: project_reacher(v)``).
    """
    _validate.callable_(project, "project", "mapping one point (2,) to (2,)")
    x = _check_points(x, "x")
    jac = jax.jacfwd(project)
    return jac(x) if x.ndim == 1 else jax.vmap(jac)(x)


def zero_gradient_fraction(project: Callable, raw_actions, dqda=None) -> float:
    r"""Fraction of a batch whose actor gradient through the projection is exactly zero.

    Through a projection layer the actor receives
    :math:`D\Pi(\hat a)^\top \nabla_a Q`; this counts the rows where that vector
    is exactly ``0`` (with ``dqda=None``: where :math:`D\Pi(\hat a) = 0`, whatever
    the critic says).

    Args:
      project: one point ``(2,)`` to ``(2,)``.
      raw_actions: ``(B, 2)``, the actor's raw (pre-projection) outputs.
      dqda: optional ``(B, 2)``, :math:`\nabla_a Q(s, \Pi(\hat a))`.

    Returns:
      a float in [0, 1].
    """
    _validate.callable_(project, "project", "mapping one point (2,) to (2,)")
    raw = _check_points(raw_actions, "raw_actions")
    if dqda is not None:
        dqda = _check_points(dqda, "dqda")
    if raw.ndim != 2:
        raise ValueError(f"raw_actions must be a batch (B, 2), got shape {raw.shape}; add a leading axis with x[None]")
    jac = projection_jacobian(project, raw)  # (B, 2, 2)
    if dqda is None:
        zero = jnp.all(jac == 0, axis=(1, 2))
    else:
        if dqda.shape != raw.shape:
            raise ValueError(f"dqda must have the shape of raw_actions {raw.shape}, got {dqda.shape}")
        zero = jnp.all(jnp.einsum("bij,bi->bj", jac, dqda) == 0, axis=1)
    return float(jnp.mean(zero))


# ---------------------------------------------------------------- a 2-d bandit with a known constrained optimum


class QuadraticBandit(NamedTuple):
    r"""One state, :math:`Q(a) = -\tfrac12 |a - a^\star|^2`; over :math:`C` the optimum is :math:`\Pi_C(a^\star)`.

    Attributes:
      a_star: ``(2,)`` the unconstrained optimum.
      optimum: ``(2,)`` the constrained optimum :math:`\Pi_C(a^\star)`.
      slab, radius2: the set.
    """

    a_star: Array
    optimum: Array
    slab: float
    radius2: float

    def q(self, a):
        return -0.5 * jnp.sum((jnp.asarray(a) - self.a_star) ** 2, axis=-1)

    def grad(self, a):
        return self.a_star - jnp.asarray(a)


def quadratic_bandit(a_star, slab: float = 0.1, radius2: float = 0.02) -> QuadraticBandit:
    """The bandit of :class:`QuadraticBandit` for ``a_star (2,)`` on the Reacher set."""
    slab, radius2 = _check_reacher_set(slab, radius2)
    a_star = _check_one_point(a_star, "a_star")
    return QuadraticBandit(a_star, _project_reacher(a_star, slab, radius2), slab, radius2)


def _check_bandit(bandit) -> QuadraticBandit:
    return _validate.instance(bandit, "bandit", QuadraticBandit, "from constraints.quadratic_bandit(a_star)")


def projected_dpg_ascent(bandit: QuadraticBandit, raw0, learning_rate: float, n_steps: int) -> Array:
    r"""DDPG's actor step through a projection layer, on the raw output itself (a free parameter):

    .. math::  \hat a \leftarrow \hat a + \alpha\, D\Pi(\hat a)^\top \nabla_a Q(\Pi(\hat a))

    Returns:
      ``(n_steps + 1, 2)``, the raw outputs; project them for the actions.
    """
    s, r2 = _check_bandit(bandit).slab, bandit.radius2
    raw0 = _check_one_point(raw0, "raw0")
    learning_rate = _check_rate(learning_rate)
    n_steps = _check_steps(n_steps)

    def step(raw, _):
        act, pullback = jax.vjp(lambda v: _project_one(v, s, r2), raw)
        (g,) = pullback(bandit.grad(act))
        new = raw + learning_rate * g
        return new, new

    _, path = jax.lax.scan(step, raw0, None, length=n_steps)
    return jnp.concatenate([raw0[None], path])


def projected_search_mimic(bandit: QuadraticBandit, raw0, eta: float, learning_rate: float, n_steps: int) -> Array:
    r"""Search & Mimic with a projected target, on the raw output:

    .. math::  \bar a = \Pi\big(\Pi(\hat a) + \eta \nabla_a Q(\Pi(\hat a))\big), \qquad
               \hat a \leftarrow \hat a - \alpha \nabla_{\hat a} |\hat a - \bar a|^2

    The mimic loss is on the raw output, so its gradient never passes through the projection.

    Returns:
      ``(n_steps + 1, 2)``, the raw outputs.
    """
    s, r2 = _check_bandit(bandit).slab, bandit.radius2
    raw0 = _check_one_point(raw0, "raw0")
    eta = _validate.real(eta, "eta", low=0.0, low_open=True, what="search step size")
    learning_rate = _check_rate(learning_rate)
    n_steps = _check_steps(n_steps)

    def step(raw, _):
        act = _project_one(raw, s, r2)
        target = jax.lax.stop_gradient(_project_one(act + eta * bandit.grad(act), s, r2))
        new = raw - learning_rate * 2.0 * (raw - target)
        return new, new

    _, path = jax.lax.scan(step, raw0, None, length=n_steps)
    return jnp.concatenate([raw0[None], path])


def frank_wolfe(bandit: QuadraticBandit, a0, n_steps: int) -> Array:
    r"""Frank-Wolfe on :math:`C`: :math:`c_k = \mathrm{LMO}(\nabla Q(a_k))`, :math:`a_{k+1} = a_k + \tfrac{2}{k+2}(c_k - a_k)`.

    Every iterate is a convex combination of points of :math:`C`, hence
    feasible; the gap :math:`Q^\star - Q(a_k)` is at most :math:`2 L D^2 / (k + 2)`
    (:math:`L = 1` the curvature, :math:`D` the diameter of :math:`C`).

    Returns:
      ``(n_steps + 1, 2)``, the iterates (``a0`` must be feasible).
    """
    _check_bandit(bandit)
    a0 = _check_one_point(a0, "a0")
    n_steps = _check_steps(n_steps)
    if float(reacher_violation(a0, bandit.slab, bandit.radius2)) > 1e-12:
        raise ValueError(f"a0 must be feasible (Frank-Wolfe stays in C), got {np.asarray(a0)}; start from project_reacher(a0)")
    s, r2 = bandit.slab, bandit.radius2

    def step(a, k):
        c = reacher_lmo(bandit.grad(a), s, r2)
        new = a + 2.0 / (k + 2.0) * (c - a)
        return new, new

    _, path = jax.lax.scan(step, a0, jnp.arange(n_steps, dtype=jnp.float64))
    return jnp.concatenate([a0[None], path])


def penalty_solution(bandit: QuadraticBandit, penalty: float) -> Array:
    r"""The maximiser of :math:`Q(a) - \tfrac{\lambda}{2}\,\mathrm{dist}(a, C)^2` in closed form.

    Stationarity, :math:`a^\star - a = \lambda (a - \Pi_C(a))`, is solved on the
    normal ray through :math:`p = \Pi_C(a^\star)`:

    .. math::  a_\lambda = p + \frac{a^\star - p}{1 + \lambda}, \qquad
               \mathrm{dist}(a_\lambda, C) = \frac{|a^\star - p|}{1 + \lambda} = O(1/\lambda).
    """
    _check_bandit(bandit)
    penalty = _validate.real(penalty, "penalty", low=0.0, what="weight lambda")
    p = bandit.optimum
    return p + (bandit.a_star - p) / (1.0 + penalty)
