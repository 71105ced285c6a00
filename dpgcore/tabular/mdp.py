r"""Finite MDPs with continuous actions, and the exact evaluation of a deterministic table policy.

States are ``0..n-1``; actions live in :math:`\mathbb{R}^m`; the reward
:math:`r(s, a)` and the next-state distribution :math:`P(\cdot \mid s, a)` are
smooth in :math:`a`. A deterministic table policy is an array
``actions[s] = mu(s)`` of shape ``(n, m)``. Values come from one linear solve
with the resolvent :math:`(I - \gamma P_\mu)`, so every number is exact to
float64 rounding.

References:
  Silver, Lever, Heess, Degris, Wierstra, Riedmiller (2014). Deterministic
  Policy Gradient Algorithms. ICML.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from dpgcore import (
    _float64,  # noqa: F401  (float64 theory: see dpgcore/_float64.py)
    _validate,
)

Array = jax.Array

__all__ = [
    "FiniteMDP", "random_mdp", "quadratic_softmax_mdp", "Evaluation", "exact_evaluation", "transition_matrix", "value", "action_value",
    "action_value_gradient", "state_visitation", "objective", "resolvent_solve",
]


@dataclass(frozen=True, eq=False)
class FiniteMDP:
    """A finite-state MDP with actions in R^m.

    Attributes:
      n_states: number of states ``n``.
      action_dim: action dimension ``m``.
      gamma: discount in [0, 1).
      mu0: initial state distribution, ``(n,)``.
      reward: ``reward(s, a) -> scalar``, jax-differentiable in ``a`` (``s`` an int).
      transition: ``transition(s, a) -> (n,)`` next-state probabilities,
        jax-differentiable in ``a``.
      params: optional dict of the arrays behind ``reward`` and ``transition``
        (``random_mdp`` fills it, so a derivation can use the closed forms).

    Hashed by identity, so it can be a static argument of ``jax.jit``.
    """

    n_states: int
    action_dim: int
    gamma: float
    mu0: np.ndarray
    reward: Callable
    transition: Callable
    params: dict | None = None

    def __post_init__(self):
        object.__setattr__(self, "n_states", _validate.count(self.n_states, "n_states"))
        object.__setattr__(self, "action_dim", _validate.count(self.action_dim, "action_dim"))
        _validate.fits(float(self.n_states) * self.n_states * (self.action_dim + 1), "n_states * n_states * action_dim",
                       f"{self.n_states} * {self.n_states} * {self.action_dim}", "the transition matrix and its action gradients")
        gamma = _validate.real(self.gamma, "gamma", low=0.0, high=1.0, high_open=True, fix="the discounted objective needs gamma < 1")
        mu0 = np.array(_validate.array(self.mu0, "mu0", shape=(self.n_states,), shape_text="(n_states,)"))  # a copy
        if np.any(mu0 < 0) or not abs(mu0.sum() - 1.0) <= 1e-10:
            raise ValueError(
                f"mu0 must be a distribution (non-negative, sums to 1), got sum {mu0.sum():.6g} and min {mu0.min():.3g}; "
                "divide it by its sum"
            )
        object.__setattr__(self, "mu0", mu0)
        object.__setattr__(self, "gamma", gamma)
        _validate.callable_(self.reward, "reward", "reward(s, a) -> scalar")
        _validate.callable_(self.transition, "transition", "transition(s, a) -> (n_states,) probabilities")
        if self.params is not None:
            _validate.instance(self.params, "params", dict, "the arrays behind reward and transition, or None")
        try:
            P, r = (np.asarray(x) for x in _P_r_jit(self, jnp.zeros((self.n_states, self.action_dim))))
        except (TypeError, ValueError) as err:
            first = (str(err).strip().splitlines() or [""])[0][:200]
            raise ValueError(f"reward(s, a) and transition(s, a) must take a state index and an action of shape "
                             f"(action_dim,) = ({self.action_dim},); calling them at a = 0 failed: {type(err).__name__}: {first}") from None
        if P.shape != (self.n_states, self.n_states):
            raise ValueError(f"transition(s, a) must return n_states = {self.n_states} probabilities, got shape {P.shape[1:]}")
        if r.shape != (self.n_states,):
            raise ValueError(f"reward(s, a) must return a scalar, got shape {r.shape[1:]}")
        if not np.all(np.isfinite(r)):
            bad = int(np.argmax(~np.isfinite(r)))
            raise ValueError(f"reward(s, a) must be finite; at state {bad}, a = 0, it is {r[bad]}")
        _check_rows(P, "a = 0")


def random_mdp(seed: int = 0, n_states: int = 5, action_dim: int = 2, gamma: float = 0.9, coupling: float = 1.0) -> FiniteMDP:
    r"""A reproducible random MDP with concave quadratic rewards and softmax transitions.

    .. math::
        r(s, a) = b_s - \tfrac12 (a - c_s)^\top H_s (a - c_s), \qquad
        P(\cdot \mid s, a) = \operatorname{softmax}(W_s a + z_s)

    with ``H_s`` diagonal in [0.5, 2], ``c_s`` and ``z_s`` standard normal,
    ``W_s`` normal with standard deviation ``coupling`` (how strongly the action
    steers the next state), ``mu0`` drawn from a flat Dirichlet. ``mdp.params``
    holds ``base (n,)``, ``target (n, m)``, ``curvature (n, m)`` (the diagonal of
    ``H_s``), ``W (n, n, m)`` and ``z (n, n)`` as numpy arrays.

    Args:
      seed: numpy Generator seed; the same seed gives the same MDP.
      n_states, action_dim, gamma: the sizes and discount.
      coupling: scale of ``W_s``; 0 makes the dynamics ignore the action.
    """
    seed = _validate.seed(seed)
    n_states = _validate.count(n_states, "n_states")
    action_dim = _validate.count(action_dim, "action_dim")
    coupling = _validate.real(coupling, "coupling", low=0.0, what="standard deviation of W",
                              fix="0 makes the dynamics ignore the action")
    _validate.fits(n_states * n_states * action_dim, "n_states", n_states, "the weights W of shape (n_states, n_states, action_dim)")
    rng = np.random.default_rng(seed)
    base = jnp.asarray(rng.normal(size=n_states))
    target = jnp.asarray(rng.normal(size=(n_states, action_dim)))
    curvature = jnp.asarray(rng.uniform(0.5, 2.0, size=(n_states, action_dim)))
    W = jnp.asarray(coupling * rng.normal(size=(n_states, n_states, action_dim)))
    z = jnp.asarray(rng.normal(size=(n_states, n_states)))
    mu0 = rng.dirichlet(np.ones(n_states))
    return quadratic_softmax_mdp(base, target, curvature, W, z, mu0, gamma)


def quadratic_softmax_mdp(base, target, curvature, W, z, mu0, gamma: float) -> FiniteMDP:
    r"""The MDP of :func:`random_mdp`'s family from its arrays (``mdp.params``, ``mdp.mu0``, ``mdp.gamma``).

    .. math::
        r(s, a) = b_s - \tfrac12 \sum_i h_{s,i} (a_i - c_{s,i})^2, \qquad
        P(\cdot \mid s, a) = \operatorname{softmax}(W_s a + z_s)

    Args:
      base: ``b``, ``(n,)``. target: ``c``, ``(n, m)``. curvature: ``h`` (positive), ``(n, m)``.
      W: ``(n, n, m)``. z: ``(n, n)``. mu0: initial distribution ``(n,)``. gamma: discount in [0, 1).

    The grader rebuilds a notebook's MDP from these arrays to run a check outside the kernel
    (:mod:`dpgcore.checks._replay`); the same arrays give the same MDP.
    """
    target = _validate.array(target, "target", ndim=2, shape_text="(n_states, action_dim)")
    n_states, action_dim = target.shape
    shapes = {"base": ((n_states,), "(n_states,)"), "curvature": ((n_states, action_dim), "(n_states, action_dim)"),
              "W": ((n_states, n_states, action_dim), "(n_states, n_states, action_dim)"),
              "z": ((n_states, n_states), "(n_states, n_states)")}
    given = dict(base=base, curvature=curvature, W=W, z=z)
    checked = {name: _validate.array(given[name], name, shape=shape, shape_text=text,
                                     fix="n_states and action_dim are the shape of target")
               for name, (shape, text) in shapes.items()}
    if not np.all(checked["curvature"] > 0):
        raise ValueError(f"curvature must be positive (a concave reward), got min {checked['curvature'].min():.3g}")
    base, curvature, W, z = (jnp.asarray(checked[k]) for k in ("base", "curvature", "W", "z"))
    target = jnp.asarray(target)

    def reward(s, a):
        diff = a - target[s]
        return base[s] - 0.5 * jnp.sum(curvature[s] * diff**2)

    def transition(s, a):
        return jax.nn.softmax(W[s] @ a + z[s])

    if not np.all(np.isfinite(np.asarray(base - 0.5 * jnp.sum(curvature * target**2, axis=1)))):
        raise ValueError("target and curvature too large: the reward at a = 0, base - h c^2 / 2, overflows float64")
    params = {k: np.asarray(v) for k, v in dict(base=base, target=target, curvature=curvature, W=W, z=z).items()}
    return FiniteMDP(n_states, action_dim, gamma, mu0, reward, transition, params)


# ---------------------------------------------------------------- validation


def _check_mdp(mdp, name: str = "mdp") -> FiniteMDP:
    return _validate.instance(mdp, name, FiniteMDP, "from tabular.random_mdp or tabular.FiniteMDP")


def _check_actions(mdp: FiniteMDP, actions, name: str = "actions") -> Array:
    """``actions`` as a finite ``(n_states, action_dim)`` array (under jax.grad / jit a tracer: its shape only)."""
    _check_mdp(mdp)
    arr = _validate.array(actions, name, shape=(mdp.n_states, mdp.action_dim), shape_text="(n_states, action_dim)")
    return arr if isinstance(arr, jax.core.Tracer) else jnp.asarray(arr)


def _finite(value, what: str, actions, name: str = "actions"):
    """``value`` unless it holds NaN or inf (an overflow at large actions): then a ValueError that says so."""
    if isinstance(value, jax.core.Tracer) or np.all(np.isfinite(np.asarray(value))):
        return value
    size = "" if isinstance(actions, jax.core.Tracer) else f" (largest |entry| {float(np.abs(np.asarray(actions)).max()):.3g})"
    raise ValueError(f"{name} too large: {what} is not finite there{size}, the reward or the transition overflows "
                     "float64; keep the actions moderate")


def _check_sigma(sigma, name: str = "sigma") -> float:
    return _validate.real(sigma, name, low=0.0, low_open=True, what="standard deviation",
                          fix="the deterministic policy (sigma = 0) is objective / dpg_gradient")


def _check_rows(P, where: str) -> None:
    P = np.asarray(P)
    sums = P.sum(axis=1)
    bad = int(np.argmax(np.abs(sums - 1.0)))
    if not np.all(np.isfinite(P)):
        bad = int(np.argwhere(~np.isfinite(P))[0, 0])
    if not abs(sums[bad] - 1.0) <= 1e-8 or np.any(P < -1e-12):
        raise ValueError(
            f"transition(s, a) must return probabilities summing to 1; at state {bad}, {where}, they sum to "
            f"{sums[bad]:.6g} (min {P[bad].min():.3g}); normalise them, for example with jax.nn.softmax"
        )


def _check_distribution(mdp: FiniteMDP, d) -> Array:
    d = _validate.array(d, "d_behaviour", shape=(mdp.n_states,), shape_text="(n_states,)")
    if np.any(d < -1e-12) or not abs(d.sum() - 1) <= 1e-8:
        raise ValueError(f"d_behaviour must be a distribution over the {mdp.n_states} states, got shape {d.shape}, sum {d.sum():.6g}")
    return jnp.asarray(d)


# ---------------------------------------------------------------- exact evaluation


def resolvent_solve(P: Array, gamma: float, b: Array, transpose: bool = False) -> Array:
    r"""``x`` with :math:`(I - \gamma P) x = b` (or :math:`(I - \gamma P)^\top x = b`): values and visitations.

    Args:
      P: ``(n, n)``, a transition matrix. gamma: in [0, 1] (1 only for a substochastic P, whose
        undiscounted sums converge; a check's diagnosis also forms it for a stochastic P, where the
        solve is singular). b: ``(n,)`` or ``(n, k)``.

    Differentiable in ``P`` and ``b`` (traced values pass the checks with their shapes).
    """
    P = _validate.array(P, "P", ndim=2, what="a transition matrix")
    n = P.shape[0]
    if P.shape != (n, n) or n == 0:
        raise ValueError(f"P must be a square matrix (n, n), got shape {tuple(P.shape)}")
    gamma = _validate.probability(gamma, "gamma")
    b = _validate.array(b, "b", what="right-hand side (n,) or (n, k)")
    if b.ndim not in (1, 2) or b.shape[0] != n:
        raise ValueError(f"b must have shape (n,) or (n, k) with n = {n} (the size of P), got {tuple(b.shape)}")
    transpose = _validate.boolean(transpose, "transpose")
    x = _solve(jnp.asarray(P), gamma, jnp.asarray(b), transpose)
    if not any(isinstance(v, jax.core.Tracer) for v in (P, b, x)) and not np.all(np.isfinite(np.asarray(x))):
        raise ValueError("P is not a transition matrix for which I - gamma P can be solved: the solution is not finite; "
                         "pass a row-stochastic P")
    return x


def _solve(P: Array, gamma: float, b: Array, transpose: bool = False) -> Array:
    A = jnp.eye(P.shape[0]) - gamma * P
    return jnp.linalg.solve(A.T if transpose else A, b)


def _generator(key) -> np.random.Generator:
    """A numpy Generator seeded from a ``jax.random`` key, for samplers that step on the host."""
    key = _validate.key(key)
    data = jax.random.key_data(key) if jnp.issubdtype(key.dtype, jax.dtypes.prng_key) else key
    return np.random.default_rng(np.asarray(data, dtype=np.uint32).tolist())


def _sampler_arguments(mdp, key, n_episodes, horizon) -> tuple[np.random.Generator, int, int]:
    """The door of a Monte Carlo sampler: ``mdp`` checked, ``key``'s Generator, ``n_episodes`` and ``horizon`` >= 1."""
    _check_mdp(mdp)
    rng = _generator(key)
    return rng, _validate.count(n_episodes, "n_episodes"), _validate.count(horizon, "horizon")


def _sample_next(rng: np.random.Generator, probs: np.ndarray) -> np.ndarray:
    cum = np.cumsum(probs, axis=1)
    u = rng.random(len(probs))[:, None] * cum[:, -1:]
    return np.minimum((u > cum).sum(axis=1), probs.shape[1] - 1)


@functools.partial(jax.jit, static_argnums=0)
def _batch_step(mdp: FiniteMDP, s, a):
    return jax.vmap(mdp.transition)(s, a), jax.vmap(mdp.reward)(s, a)


class Evaluation(NamedTuple):
    """Everything exact about a deterministic table policy (shapes for n states, m actions).

    Attributes:
      P: ``(n, n)`` transition matrix under the policy.
      r: ``(n,)`` reward under the policy.
      V: ``(n,)`` value, ``(I - gamma P)^{-1} r``.
      d: ``(n,)`` normalised discounted visitation from mu0.
      dqda: ``(n, m)`` grad_a Q(s, a) at a = mu(s).
      J: scalar objective mu0 . V.
    """

    P: Array
    r: Array
    V: Array
    d: Array
    dqda: Array
    J: Array


def _P_r(mdp: FiniteMDP, actions: Array):
    states = jnp.arange(mdp.n_states)
    P = jax.vmap(mdp.transition)(states, actions)
    r = jax.vmap(mdp.reward)(states, actions)
    return P, r


_P_r_jit = jax.jit(_P_r, static_argnums=0)


def _q_gradient(mdp: FiniteMDP, actions: Array, V: Array) -> Array:
    # grad_a [r(s, a) + gamma P(.|s, a) . V] with V held fixed: the Bellman equation differentiated in a
    def q(s, a):
        return mdp.reward(s, a) + mdp.gamma * mdp.transition(s, a) @ V

    return jax.vmap(jax.grad(q, argnums=1))(jnp.arange(mdp.n_states), actions)


@functools.partial(jax.jit, static_argnums=0)
def _exact_evaluation(mdp: FiniteMDP, actions: Array) -> Evaluation:
    P, r = _P_r(mdp, actions)
    V = _solve(P, mdp.gamma, r)
    d = (1.0 - mdp.gamma) * _solve(P, mdp.gamma, jnp.asarray(mdp.mu0), transpose=True)
    dqda = _q_gradient(mdp, actions, V)
    return Evaluation(P, r, V, d, dqda, jnp.asarray(mdp.mu0) @ V)


def exact_evaluation(mdp: FiniteMDP, actions) -> Evaluation:
    """Exact evaluation of the table policy ``actions`` (see :class:`Evaluation`).

    Raises:
      ValueError: if ``actions`` is not ``(n_states, action_dim)`` or the
        transition rows do not sum to 1.
    """
    return _evaluate(mdp, actions)


def _evaluate(mdp: FiniteMDP, actions, name: str = "actions") -> Evaluation:
    actions = _check_actions(mdp, actions, name)
    ev = _exact_evaluation(mdp, actions)
    if not isinstance(ev.P, jax.core.Tracer):
        _finite(ev.P, "the transition matrix", actions, name)
        _check_rows(ev.P, f"the given {name}")
        _finite(ev.J, "the objective J", actions, name)
        _finite(ev.dqda, "grad_a Q", actions, name)
    return ev


def transition_matrix(mdp: FiniteMDP, actions) -> Array:
    """``(n, n)``: ``P[s, s'] = P(s' | s, actions[s])``."""
    actions = _check_actions(mdp, actions)
    return _finite(_P_r_jit(mdp, actions)[0], "the transition matrix", actions)


def value(mdp: FiniteMDP, actions) -> Array:
    r"""``(n,)``: :math:`V^\mu = (I - \gamma P_\mu)^{-1} r_\mu`."""
    return exact_evaluation(mdp, actions).V


def action_value(mdp: FiniteMDP, actions, s: int, a) -> Array:
    r"""Scalar :math:`Q^\mu(s, a) = r(s, a) + \gamma \sum_{s'} P(s' \mid s, a) V^\mu(s')` for any ``a``.

    Differentiable in ``a`` (and in ``actions`` through :math:`V^\mu`).

    Args:
      s: a state index in ``[0, n_states)``. a: ``(action_dim,)``, any action.
    """
    actions = _check_actions(mdp, actions)
    s = _validate.integer(s, "s", 0, mdp.n_states - 1)
    a = _validate.array(a, "a", shape=(mdp.action_dim,), shape_text="(action_dim,)", what="an action")
    q = _action_value(mdp, actions, s, jnp.asarray(a, dtype=jnp.float64))
    return _finite(q, "Q(s, a)", a, "a")


@functools.partial(jax.jit, static_argnums=0)
def _action_value(mdp: FiniteMDP, actions: Array, s, a: Array) -> Array:
    P, r = _P_r(mdp, actions)
    V = _solve(P, mdp.gamma, r)
    return mdp.reward(s, a) + mdp.gamma * mdp.transition(s, a) @ V


def action_value_gradient(mdp: FiniteMDP, actions) -> Array:
    r"""``(n, m)``: :math:`\nabla_a Q^\mu(s, a)|_{a = \mu(s)} = \nabla_a r(s, a) + \gamma\, \partial_a P(\cdot|s,a)^\top V^\mu`."""
    return exact_evaluation(mdp, actions).dqda


def state_visitation(mdp: FiniteMDP, actions) -> Array:
    r"""Normalised discounted state visitation of a deterministic policy.

    .. math::  d^\top = (1 - \gamma)\, \mu_0^\top (I - \gamma P_\mu)^{-1}

    Args:
      mdp: the finite MDP.
      actions: ``(n_states, action_dim)``, the policy's action in each state.

    Returns:
      ``(n_states,)``, non-negative, sums to 1.

    Raises:
      ValueError: if ``actions`` does not have shape ``(n_states, action_dim)``.

    References:
      Silver et al. (2014), Deterministic Policy Gradient Algorithms, section 3.
    """
    return exact_evaluation(mdp, actions).d


def objective(mdp: FiniteMDP, actions) -> Array:
    r"""Scalar :math:`J(\mu) = \sum_s \mu_0(s) V^\mu(s) = \mathbb{E}\sum_t \gamma^t r_t`; differentiable in ``actions``."""
    actions = _check_actions(mdp, actions)
    return _finite(_objective(mdp, actions), "the objective J", actions)


@functools.partial(jax.jit, static_argnums=0)
def _objective(mdp: FiniteMDP, actions: Array) -> Array:
    P, r = _P_r(mdp, actions)
    return jnp.asarray(mdp.mu0) @ _solve(P, mdp.gamma, r)
