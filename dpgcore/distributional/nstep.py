r"""n-step returns: the uncorrected n-step operator on a finite MDP, its fixed point (the off-policy bias D4PG accepts),
and D4PG's projected n-step target distributions along a stream of transitions.

The behaviour that filled the replay is a table policy, deterministic (an older policy) or Gaussian around it
(``behaviour_sigma``: :math:`a \sim N(\beta(s), \sigma^2 I)`, the exploration noise of the policy that acted). For the
Gaussian one, the expected reward and next-state distribution are Gauss-Hermite quadratures
(:func:`dpgcore.tabular.gauss_hermite`): exact for the quadratic rewards of :func:`dpgcore.tabular.random_mdp`; for
its softmax transitions the error grows with sigma (1-D, seed 3: rounding at sigma <= 0.2 with the default 20 nodes,
7e-9 at sigma = 0.5, where 60 nodes give rounding again), so wide noise needs a larger ``n_points``.

References:
  Barth-Maron et al. (2018). Distributed Distributional Deterministic Policy Gradients. ICLR, section 3.
  Hessel et al. (2018). Rainbow: Combining Improvements in Deep Reinforcement Learning. AAAI, section 3.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from dpgcore import _validate, tabular
from dpgcore.distributional._validation import Array, _check_probs_entries, _check_support
from dpgcore.distributional.projection import categorical_projection

__all__ = ["nstep_value", "nstep_fixed_point", "behaviour_model", "nstep_categorical_targets"]


def behaviour_model(mdp: tabular.FiniteMDP, behaviour_actions, behaviour_sigma=None, n_points: int = 20):
    r"""``(P_beta, r_beta)``: the behaviour's next-state matrix ``(n, n)`` and expected reward ``(n,)``.

    Deterministic (``behaviour_sigma`` None): :math:`P(s' \mid s, \beta(s))` and :math:`r(s, \beta(s))`. Gaussian:
    :math:`\mathbb{E}_{a \sim N(\beta(s), \sigma^2 I)} P(s' \mid s, a)` and :math:`\mathbb{E}\, r(s, a)`, by a tensor
    Gauss-Hermite rule of ``n_points`` nodes per action dimension.

    Raises:
      ValueError: a table of the wrong shape, ``behaviour_sigma <= 0``, ``n_points < 1``.
    """
    _check_mdp(mdp)
    n_points = _validate.integer(n_points, "n_points", 1, 200)
    b = _check_table(mdp, behaviour_actions, "behaviour_actions")
    if behaviour_sigma is None:
        ev = _evaluation(mdp, b, "behaviour_actions")
        return ev.P, ev.r
    sigma = _validate.real(behaviour_sigma, "behaviour_sigma", low=0.0, low_open=True, what="standard deviation",
                           fix="pass None for a deterministic behaviour")
    nodes, weights = tabular.gauss_hermite(mdp.action_dim, n_points)
    return _gaussian_model(mdp, b, sigma, nodes, weights)


@functools.partial(jax.jit, static_argnums=0)
def _gaussian_model(mdp, b, sigma, nodes, weights):
    def per_state(s, centre):
        a = centre + sigma * nodes  # (n_nodes, m)
        return weights @ jax.vmap(lambda ak: mdp.transition(s, ak))(a), weights @ jax.vmap(lambda ak: mdp.reward(s, ak))(a)

    return jax.vmap(per_state)(jnp.arange(mdp.n_states), b)


def _check_mdp(mdp) -> None:
    _validate.instance(mdp, "mdp", tabular.FiniteMDP, "from tabular.random_mdp or tabular.FiniteMDP")


def _check_table(mdp, actions, name: str) -> Array:
    """A table policy ``(n_states, action_dim)`` of finite reals, or a ValueError naming ``name``."""
    raw = np.asarray(actions) if actions is not None else None
    if raw is None or not (np.issubdtype(raw.dtype, np.number) or raw.dtype == bool):
        raise ValueError(f"{name} must be an array of real numbers, got {type(actions).__name__}")
    arr = raw.astype(np.float64)
    if arr.shape != (mdp.n_states, mdp.action_dim):
        raise ValueError(f"{name} must have shape (n_states, action_dim) = {(mdp.n_states, mdp.action_dim)}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite; it holds NaN or inf")
    return jnp.asarray(arr)


def _real_array(x, name: str) -> np.ndarray:
    """``x`` as a finite float64 array, or a ValueError naming ``name``."""
    return _validate.array(x, name)


def _evaluation(mdp, actions, name: str):
    """:func:`dpgcore.tabular.exact_evaluation`, its refusals naming the argument ``name``."""
    try:
        return tabular.exact_evaluation(mdp, actions)
    except ValueError as err:
        raise ValueError(f"{name}: {err}") from None


def nstep_value(mdp: tabular.FiniteMDP, target_actions, behaviour_actions, n: int, V, behaviour_sigma=None,
                n_points: int = 20) -> Array:
    r"""One application of the uncorrected n-step operator to a value table ``V``, ``(n_states,)``.

    The first action is the target policy's (the critic is asked about :math:`Q(s, \mu(s))`), the next
    :math:`n - 1` come from the behaviour that filled the replay (:func:`behaviour_model`: deterministic, or Gaussian
    around ``behaviour_actions`` with ``behaviour_sigma``), then it bootstraps from ``V``:

    .. math::
        (T_n V)(s) = r_\mu(s) + \gamma P_\mu \Big[\sum_{t=0}^{n-2} \gamma^t P_\beta^t r_\beta
            + \gamma^{n-1} P_\beta^{n-1} V\Big](s)
    """
    _check_mdp(mdp)
    n = _check_n(n)
    mu = _evaluation(mdp, _check_table(mdp, target_actions, "target_actions"), "target_actions")
    P_b, r_b = behaviour_model(mdp, behaviour_actions, behaviour_sigma, n_points)
    V = _real_array(V, "V")
    if V.shape != (mdp.n_states,):
        raise ValueError(f"V must be a value table of shape (n_states,) = ({mdp.n_states},), got {V.shape}")
    return _nstep_affine(mu.P, mu.r, P_b, r_b, mdp.gamma, n, jnp.asarray(V))


MAX_N = 10_000  # a window of more rewards than this is a typo (gamma^n is below rounding long before)


def _check_n(n) -> int:
    if not (isinstance(n, (int, np.integer)) and not isinstance(n, bool) and 1 <= n <= MAX_N):
        raise ValueError(f"n must be an integer from 1 to {MAX_N} (the number of rewards before bootstrapping), got {n!r}")
    return int(n)


def _nstep_affine(P_mu, r_mu, P_b, r_b, gamma, n, V):
    inner = V
    for _ in range(n - 1):  # Horner: r_b + gamma P_b (r_b + gamma P_b (... + gamma P_b V))
        inner = r_b + gamma * P_b @ inner
    return r_mu + gamma * P_mu @ inner


def nstep_fixed_point(mdp: tabular.FiniteMDP, target_actions, behaviour_actions, n: int, behaviour_sigma=None,
                      n_points: int = 20) -> Array:
    r"""The fixed point :math:`V_n = T_n V_n` of the uncorrected n-step operator (see :func:`nstep_value`).

    .. math::
        \big(I - \gamma^n P_\mu P_\beta^{n-1}\big) V_n = r_\mu + \gamma P_\mu \sum_{t=0}^{n-2} \gamma^t P_\beta^t r_\beta

    For ``n = 1``, or a deterministic behaviour equal to the target, it is :math:`V^\mu`; otherwise it mixes in the
    behaviour's rewards: the off-policy bias of n-step returns without importance corrections (D4PG uses them
    uncorrected). A Gaussian behaviour centred on the target itself (``behaviour_actions = target_actions``,
    ``behaviour_sigma > 0``) is the exploration noise of the policy being learned; as :math:`n \to \infty` the fixed
    point tends to :math:`r_\mu + \gamma P_\mu V^{\beta}`, act by :math:`\mu` once and then by the behaviour.

    Returns:
      ``(n_states,)``.

    References:
      Barth-Maron et al. (2018), section 3; Hessel et al. (2018), Rainbow, section 3.
    """
    _check_mdp(mdp)
    n = _check_n(n)
    mu = _evaluation(mdp, _check_table(mdp, target_actions, "target_actions"), "target_actions")
    P_b, r_b = behaviour_model(mdp, behaviour_actions, behaviour_sigma, n_points)
    g, I = mdp.gamma, jnp.eye(mdp.n_states)
    partial, power = jnp.zeros(mdp.n_states), I  # sum_{t<n-1} gamma^t P_b^t r_b and P_b^{n-1}
    for t in range(n - 1):
        partial = partial + g**t * power @ r_b
        power = power @ P_b
    return jnp.linalg.solve(I - g**n * mu.P @ power, mu.r + g * mu.P @ partial)


def nstep_categorical_targets(rewards, terminated, truncated, next_probs, support, gamma: float, n: int) -> Array:
    r"""D4PG's projected n-step target distributions along one stream of transitions ``t = 0..T-1`` (float64).

    ``next_probs[t]`` is the target critic's distribution at the state after step ``t``. The window from ``t`` takes
    :math:`m \le n` rewards, stopping after the first step that ended an episode (either flag) or at the stream's
    end; its return is :math:`R_t + \gamma^m (1 - d)\, Z'`, :math:`d` the termination flag of its last step and
    :math:`Z'` distributed as ``next_probs`` at that step, projected onto ``support``
    (:func:`~dpgcore.distributional.categorical_projection`).

    Args:
      rewards, terminated, truncated: ``(T,)``.
      next_probs: ``(T, K)``, rows on ``support``.
      support: ``(K,)`` uniform.
      gamma: in [0, 1).
      n: the largest number of rewards per window, >= 1.

    Returns:
      ``(T, K)``: each row a distribution on ``support``.
    """
    support = _check_support(_real_array(support, "support"))
    n = _check_n(n)
    gamma = _validate.real(gamma, "gamma", low=0.0, high=1.0, high_open=True)
    r, p = _real_array(rewards, "rewards"), _real_array(next_probs, "next_probs")
    term, trunc = _real_array(terminated, "terminated") != 0, _real_array(truncated, "truncated") != 0
    T, K = r.shape[0] if r.ndim == 1 else -1, support.shape[0]
    if r.ndim != 1 or T < 1 or term.shape != (T,) or trunc.shape != (T,):
        raise ValueError(f"rewards, terminated and truncated must be (T,) arrays of one length T >= 1, got shapes {r.shape}, "
                         f"{term.shape} and {trunc.shape}")
    if p.shape != (T, K):
        raise ValueError(f"next_probs must have shape (T, K) = ({T}, {K}), one distribution on the support per step, got {p.shape}")
    _check_probs_entries(p, "next_probs")
    _validate.work(T * min(n, T) * 1e-6, "T * n", f"{T} * {n}", "the n-step windows", "use a shorter stream or a smaller n")
    returns, discount, last = np.zeros(T), np.zeros(T), np.zeros(T, np.int64)
    for t in range(T):
        total, m = 0.0, 0
        while True:
            total += gamma**m * r[t + m]
            m += 1
            if term[t + m - 1] or trunc[t + m - 1] or m == n or t + m == T:
                break
        returns[t], last[t] = total, t + m - 1
        discount[t] = 0.0 if term[t + m - 1] else gamma**m
    atoms = returns[:, None] + discount[:, None] * np.asarray(support)[None, :]
    return categorical_projection(atoms, p[last], support)
