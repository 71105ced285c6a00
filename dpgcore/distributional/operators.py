r"""The distributional Bellman operator of a deterministic table policy on a finite MDP, and its exact fixed point.

:math:`(T^\mu\eta)(s) = \mathrm{Law}\big(r_\mu(s) + \gamma Z(S')\big)`, :math:`S' \sim P_\mu(\cdot\mid s)`,
:math:`Z(s') \sim \eta(s')`. Because :math:`\Pi T^\mu` is linear in the probabilities, its fixed point is one
linear solve: every number here is exact to float64 rounding. Also the exact moments of the return, Monte Carlo
returns to compare with, and the DPG through a categorical critic.

References:
  Bellemare, Dabney, Munos (2017). A Distributional Perspective on Reinforcement Learning. ICML.
  Rowland, Bellemare, Dabney, Munos, Teh (2018). An Analysis of Categorical Distributional Reinforcement
  Learning. AISTATS (the sqrt(gamma) contraction, Pythagoras, the mean).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from dpgcore import _validate, tabular
from dpgcore.distributional._validation import Array, _check_probs_entries, _check_support, _is_tracer
from dpgcore.distributional.projection import _project

__all__ = [
    "closed_support_bounds",
    "distributional_bellman",
    "categorical_bellman",
    "categorical_evaluation",
    "categorical_action_value",
    "categorical_dpg_gradient",
    "return_moments",
    "sample_returns",
    "variance_excess_bound",
]


def closed_support_bounds(rewards, gamma) -> tuple[float, float]:
    r"""The smallest interval closed under every Bellman map :math:`x \mapsto r + \gamma x`.

    .. math:: [v_{\min}, v_{\max}] = \Big[\min_s \frac{r(s)}{1 - \gamma},\ \max_s \frac{r(s)}{1 - \gamma}\Big]

    On a support that contains this interval no target atom :math:`r + \gamma z_k` is ever clipped.

    Args:
      rewards: the rewards ``r(s)`` (any shape, at least one, finite).
      gamma: in [0, 1).
    """
    r = _validate.array(rewards, "rewards", what="the rewards r(s)")
    if r.size == 0:
        raise ValueError("rewards must hold at least one reward, got an empty array")
    gamma = _check_gamma(gamma)
    lo, hi = float(r.min() / (1 - gamma)), float(r.max() / (1 - gamma))
    if not (np.isfinite(lo) and np.isfinite(hi)):
        raise ValueError(f"rewards up to {float(np.max(np.abs(r))):.3g} in magnitude, divided by 1 - gamma = {1 - gamma:.3g}, "
                         "overflow float64; rescale the rewards")
    return lo, hi


def _check_gamma(gamma) -> float:
    return _validate.real(gamma, "gamma", low=0.0, high=1.0, high_open=True, what="discount")


def distributional_bellman(mdp: tabular.FiniteMDP, actions, support, probs):
    r"""The unprojected :math:`T^\mu\eta` of a categorical :math:`\eta` on ``support``.

    :math:`(T^\mu\eta)(s)` has atoms :math:`r_\mu(s) + \gamma z_k` with probabilities :math:`P_\mu(s, s')\,\eta(s')_k`,
    one per pair :math:`(s', k)`.

    Args:
      probs: ``(n_states, K)``, each row a distribution on ``support``.

    Returns:
      ``(atoms, probs)``, both ``(n_states, n_states * K)``.
    """
    support = _check_support(support)
    P, r = _policy_P_r(mdp, actions)
    probs = _check_probs(mdp, probs, support)
    n, K = mdp.n_states, support.shape[0]
    atoms = jnp.broadcast_to((r[:, None] + mdp.gamma * support[None, :])[:, None, :], (n, n, K)).reshape(n, n * K)
    weights = (P[:, :, None] * probs[None, :, :]).reshape(n, n * K)
    return atoms, weights


def _policy_P_r(mdp, actions):
    ev = tabular.exact_evaluation(mdp, actions)  # validates actions
    return ev.P, ev.r


def _check_probs(mdp, probs, support):
    expected = (mdp.n_states, support.shape[0])
    p = _validate.array(probs, "probs", shape=expected, shape_text="(n_states, n_atoms)",
                        what="a distribution on the support per state")
    if not _is_tracer(p):
        _check_probs_entries(p, "probs")
    return jnp.asarray(p, dtype=jnp.float64)


def _check_mdp(mdp) -> None:
    _validate.instance(mdp, "mdp", tabular.FiniteMDP, "from tabular.random_mdp or tabular.FiniteMDP")


def _projection_matrices(r: Array, gamma: float, support: Array) -> Array:
    # M[s, k, l]: how much of target atom r[s] + gamma z_k lands on z_l
    atoms = r[:, None] + gamma * support[None, :]
    return jax.vmap(lambda x: _project(x[:, None], jnp.ones((x.shape[0], 1)), support))(atoms)


def _pi_t(P: Array, M: Array, probs: Array) -> Array:
    # (Pi T eta)(s) = sum_s' P[s, s'] eta(s') M[s]: linear in eta
    return jnp.einsum("st,tk,skl->sl", P, probs, M)


def categorical_bellman(mdp: tabular.FiniteMDP, actions, support, probs) -> Array:
    r""":math:`\Pi T^\mu\eta`, ``(n_states, K)``: the distributional Bellman operator, then the projection."""
    support = _check_support(support)
    P, r = _policy_P_r(mdp, actions)
    probs = _check_probs(mdp, probs, support)
    return _categorical_bellman(P, r, mdp.gamma, support, probs)


@jax.jit
def _categorical_bellman(P, r, gamma, support, probs):
    return _pi_t(P, _projection_matrices(r, gamma, support), probs)


@jax.jit
def _categorical_fixed_point(P: Array, r: Array, gamma, support: Array) -> Array:
    M = _projection_matrices(r, gamma, support)
    n, K = P.shape[0], support.shape[0]

    # Work with the CDFs F[s, k], k < K - 1 (F[s, K-1] = 1): Pi T is then an affine map F -> A F + b and a
    # contraction, so its unique fixed point is one linear solve.
    def cdf_map(F_free):
        F = jnp.concatenate([F_free.reshape(n, K - 1), jnp.ones((n, 1))], axis=1)
        eta = jnp.diff(F, axis=1, prepend=0.0)
        return jnp.cumsum(_pi_t(P, M, eta), axis=1)[:, :-1].reshape(-1)

    zero = jnp.zeros(n * (K - 1))
    b = cdf_map(zero)
    A = jax.jacfwd(cdf_map)(zero)
    F_free = jnp.linalg.solve(jnp.eye(n * (K - 1)) - A, b)
    F = jnp.concatenate([F_free.reshape(n, K - 1), jnp.ones((n, 1))], axis=1)
    return jnp.diff(F, axis=1, prepend=0.0)


def categorical_evaluation(mdp: tabular.FiniteMDP, actions, support) -> Array:
    r"""The fixed point :math:`\eta_C = \Pi T^\mu \eta_C` on ``support``, shape ``(n_states, K)``.

    Solved exactly in CDF form (``F = A F + b``, ``A`` a :math:`\sqrt\gamma`-contraction in the Cramér
    distance). Its mean is :math:`V^\mu` exactly when the support contains :func:`closed_support_bounds`;
    on a narrower support clipping biases it.

    References:
      Rowland et al. (2018), Propositions 2 and 3.
    """
    support = _check_support(support)
    return _categorical_fixed_point(*_policy_P_r(mdp, actions), mdp.gamma, support)


def categorical_action_value(mdp: tabular.FiniteMDP, actions, support, s: int, a) -> Array:
    r"""``(K,)``: :math:`\Pi\,\mathrm{Law}\big(r(s, a) + \gamma Z(S')\big)`, :math:`S' \sim P(\cdot\mid s, a)`, :math:`Z \sim \eta_C`.

    The categorical return distribution of taking ``a`` in ``s`` and following ``actions`` after;
    differentiable in ``a`` (its mean is :math:`Q^\mu(s, a)` on a closed support).
    """
    _check_mdp(mdp)
    support = _check_support(support)
    s = _validate.integer(s, "s", 0, mdp.n_states - 1)
    a = _validate.array(a, "a", shape=(mdp.action_dim,), shape_text="(action_dim,)", what="an action")
    eta = categorical_evaluation(mdp, actions, support)
    out = _categorical_action_value(mdp, eta, support, s, jnp.asarray(a, dtype=jnp.float64))
    if not (_is_tracer(out) or np.all(np.isfinite(np.asarray(out)))):
        raise ValueError(f"a = {np.asarray(a)} is too large: the reward or the transition at it is not finite in float64; "
                         "keep the action moderate")
    return out



def _categorical_action_value(mdp, eta, support, s, a):
    atoms = mdp.reward(s, a) + mdp.gamma * support
    return _project(atoms, mdp.transition(s, a) @ eta, support)


def categorical_dpg_gradient(mdp: tabular.FiniteMDP, actions, support) -> Array:
    r"""The DPG through a categorical critic: the actor sees only the critic's mean.

    .. math::
        \frac{\partial J}{\partial\,\text{actions}[s]} = \frac{d^\mu(s)}{1-\gamma}\,
        \nabla_a \sum_k z_k\, p_k(s, a)\Big|_{a=\mu(s)}

    with :math:`p(s, a)` from :func:`categorical_action_value`. On a closed support the mean is
    :math:`Q^\mu(s, a)` for every ``a``, so this equals :func:`dpgcore.tabular.dpg_gradient` to rounding.

    Returns:
      ``(n_states, action_dim)``.
    """
    support = _check_support(support)
    ev = tabular.exact_evaluation(mdp, actions)
    eta = _categorical_fixed_point(ev.P, ev.r, mdp.gamma, support)
    actions = jnp.asarray(actions, dtype=jnp.float64)
    mean_q = lambda a, s: _categorical_action_value(mdp, eta, support, s, a) @ support  # noqa: E731
    grads = jax.vmap(jax.grad(mean_q))(actions, jnp.arange(mdp.n_states))
    d = ev.d
    return d[:, None] / (1.0 - mdp.gamma) * grads


def return_moments(mdp: tabular.FiniteMDP, actions):
    r"""Exact mean and variance of the return :math:`Z^\mu(s)`, ``(n_states,)`` each.

    .. math::
        V = r + \gamma P V, \qquad M_2 = r^2 + 2\gamma\, r \odot (P V) + \gamma^2 P M_2, \qquad
        \mathrm{Var} = M_2 - V^2
    """
    ev = tabular.exact_evaluation(mdp, actions)
    I = jnp.eye(mdp.n_states)
    g = mdp.gamma
    M2 = jnp.linalg.solve(I - g**2 * ev.P, ev.r**2 + 2 * g * ev.r * (ev.P @ ev.V))
    return ev.V, M2 - ev.V**2


def variance_excess_bound(spacing, gamma) -> float:
    r"""How much wider than the return the categorical fixed point can be: :math:`\Delta z^2 / (4(1 - \gamma^2))`.

    On a support closed under the Bellman maps the means are exact, and the excess
    :math:`e(s) = \mathrm{Var}\,\eta_C(s) - \mathrm{Var}\,Z^\mu(s)` solves :math:`e = \gamma^2 P_\mu e + a`, where
    :math:`a(s) \ge 0` is the variance the projection adds at :math:`s` (an atom at :math:`x` split between
    :math:`z_k \le x \le z_{k+1}` adds :math:`(x - z_k)(z_{k+1} - x) \le \Delta z^2/4`). Hence
    :math:`0 \le e(s) \le \frac{\Delta z^2}{4(1-\gamma^2)}` in every state (notebook 11, Exercise 11.4).

    Raises:
      ValueError: unless ``spacing > 0`` and ``0 <= gamma < 1``.
    """
    spacing = _validate.real(spacing, "spacing", low=0.0, low_open=True, what="atom spacing")
    gamma = _check_gamma(gamma)
    bound = spacing**2 / (4.0 * (1.0 - gamma**2))
    if not np.isfinite(bound):
        raise ValueError(f"spacing = {spacing:g} squared overflows float64; rescale the support")
    return bound


def sample_returns(mdp: tabular.FiniteMDP, actions, state: int, n_episodes: int, seed, horizon: int | None = None) -> np.ndarray:
    r"""Monte Carlo draws of the discounted return :math:`\sum_{t<H} \gamma^t r_t` from ``state``, ``(n_episodes,)``.

    ``horizon`` defaults to the first :math:`H` with :math:`\gamma^H < 10^{-12}` (the tail is then below
    :math:`10^{-12} \max|r| / (1 - \gamma)`). ``seed``: an int or a numpy Generator.

    Raises:
      ValueError: a state outside ``[0, n_states)``, ``n_episodes`` or ``horizon`` below 1, a seed that is neither an
      integer in [0, 2**63) nor a Generator, or a request priced above the work budget (``n_episodes * horizon``).
    """
    _check_mdp(mdp)
    if isinstance(state, bool) or not isinstance(state, (int, np.integer)) or not 0 <= state < mdp.n_states:
        raise ValueError(f"state must be an integer in [0, n_states) = [0, {mdp.n_states}), got {_validate.show(state)}")
    n_episodes = _validate.count(n_episodes, "n_episodes", what="returns to draw")
    if not isinstance(seed, np.random.Generator):
        seed = _validate.seed(seed)
    if horizon is None:
        horizon = int(np.ceil(np.log(1e-12) / np.log(mdp.gamma))) if mdp.gamma > 0 else 1
    else:
        horizon = _validate.count(horizon, "horizon", what="steps per episode")
    _validate.fits(n_episodes * mdp.n_states, "n_episodes", n_episodes, "one step's next-state draws")
    steps = float(n_episodes) * horizon
    _validate.work(horizon * 2e-5 + steps * mdp.n_states * 2e-8, "n_episodes * horizon", f"{n_episodes} * {horizon}",
                   "the Monte Carlo returns", "use fewer episodes or a shorter horizon")
    ev = tabular.exact_evaluation(mdp, actions)
    P, r = np.asarray(ev.P), np.asarray(ev.r)
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    cdf = np.cumsum(P, axis=1)
    s = np.full(n_episodes, state)
    G = np.zeros(n_episodes)
    for t in range(horizon):
        G += mdp.gamma**t * r[s]
        s = np.minimum((cdf[s] < rng.random(n_episodes)[:, None]).sum(1), mdp.n_states - 1)
    return G
