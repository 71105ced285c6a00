r"""Gaussian policies on finite MDPs, exactly by quadrature, and the stochastic policy gradient.

:math:`a \sim N(\mu(s), \sigma^2 I)`: expectations over actions by a tensor
Gauss-Hermite rule, so :math:`J(\pi_\sigma)` and its gradient are exact to
quadrature and float64 rounding, and the limit :math:`\sigma \to 0` (the DPG)
can be measured. The likelihood-ratio sampler shows the price of the stochastic route.

References:
  Sutton, McAllester, Singh, Mansour (2000). Policy Gradient Methods for
  Reinforcement Learning with Function Approximation. NeurIPS.
  Silver et al. (2014), Theorem 2.
"""

from __future__ import annotations

import functools
import itertools

import jax
import jax.numpy as jnp
import numpy as np

from dpgcore import _validate
from dpgcore.tabular.mdp import (
    Array,
    FiniteMDP,
    _batch_step,
    _check_actions,
    _check_mdp,
    _check_sigma,
    _finite,
    _sample_next,
    _sampler_arguments,
    _solve,
)

__all__ = ["gauss_hermite", "gaussian_value", "gaussian_objective", "stochastic_pg", "sample_likelihood_ratio_gradients"]


def gauss_hermite(action_dim: int, n_points: int = 20):
    r"""Tensor Gauss-Hermite rule for :math:`\mathbb{E}_{x \sim N(0, I_m)} f(x) \approx \sum_k w_k f(x_k)`.

    Exact for polynomials of degree up to ``2 n_points - 1`` in each coordinate.

    Returns:
      ``(nodes, weights)`` of shapes ``(n_points**m, m)`` and ``(n_points**m,)``.
    """
    action_dim = _validate.count(action_dim, "action_dim")
    n_points = _validate.count(n_points, "n_points")
    _check_rule(action_dim, n_points)
    x, w = np.polynomial.hermite_e.hermegauss(n_points)
    w = w / np.sqrt(2 * np.pi)
    nodes = np.array(list(itertools.product(x, repeat=action_dim)))
    weights = np.prod(np.array(list(itertools.product(w, repeat=action_dim))), axis=1)
    return jnp.asarray(nodes), jnp.asarray(weights)


def _check_rule(action_dim: int, n_points: int, n_states: int = 1) -> None:
    """Price a tensor rule of ``n_points ** action_dim`` nodes (used at ``n_states`` states) before building it."""
    log_nodes = action_dim * np.log(n_points)
    nodes = float(np.exp(min(log_nodes, 700.0)))
    _validate.fits(nodes * (action_dim + 1) * max(n_states, 1), "n_points ** action_dim", f"{n_points} ** {action_dim}",
                   f"a tensor rule of {n_points} ** {action_dim} nodes at every state")
    # the rule's nodes are the eigenvalues of an n_points x n_points matrix, then one Python tuple per node
    _validate.work(n_points**3 * 1e-9 + nodes * action_dim * 3e-7, "n_points ** action_dim", f"{n_points} ** {action_dim}",
                   "the Gauss-Hermite rule")


def _check_quadrature(mdp: FiniteMDP, sigma, n_points) -> tuple:
    _check_mdp(mdp)
    sigma = _check_sigma(sigma)
    n_points = _validate.count(n_points, "n_points")
    _check_rule(mdp.action_dim, n_points, mdp.n_states * (mdp.n_states + 1))
    return sigma, n_points


def _gaussian_P_r(mdp: FiniteMDP, actions: Array, sigma, nodes, weights):
    states = jnp.arange(mdp.n_states)

    def per_state(s, mu):
        a = mu + sigma * nodes  # (K, m)
        rs = jax.vmap(lambda ak: mdp.reward(s, ak))(a)
        Ps = jax.vmap(lambda ak: mdp.transition(s, ak))(a)
        return weights @ Ps, weights @ rs

    return jax.vmap(per_state)(states, actions)


@functools.partial(jax.jit, static_argnums=(0, 3))
def _gaussian_core(mdp: FiniteMDP, actions: Array, sigma, n_points: int):
    nodes, weights = gauss_hermite(mdp.action_dim, n_points)
    P, r = _gaussian_P_r(mdp, actions, sigma, nodes, weights)
    V = _solve(P, mdp.gamma, r)
    rho = _solve(P, mdp.gamma, jnp.asarray(mdp.mu0), transpose=True)  # = d / (1 - gamma)
    return P, V, rho, nodes, weights


def gaussian_value(mdp: FiniteMDP, actions, sigma, n_points: int = 20) -> Array:
    r"""``(n,)``: :math:`V^{\pi_\sigma}` of :math:`a \sim N(\text{actions}[s], \sigma^2 I)`, by quadrature."""
    sigma, n_points = _check_quadrature(mdp, sigma, n_points)
    actions = _check_actions(mdp, actions)
    return _finite(_gaussian_core(mdp, actions, sigma, n_points)[1], "the Gaussian policy's value", actions)


def gaussian_objective(mdp: FiniteMDP, actions, sigma, n_points: int = 20) -> Array:
    r"""Scalar :math:`J(\pi_\sigma)` for :math:`a \sim N(\text{actions}[s], \sigma^2 I)`.

    Expectations over actions by a Gauss-Hermite rule with ``n_points`` per
    dimension; differentiable in ``actions`` (and ``sigma``).

    Raises:
      ValueError: if ``sigma <= 0`` or ``actions`` has the wrong shape.
    """
    sigma, n_points = _check_quadrature(mdp, sigma, n_points)
    actions = _check_actions(mdp, actions)
    return _finite(_gaussian_objective(mdp, actions, sigma, n_points), "the Gaussian policy's objective", actions)


@functools.partial(jax.jit, static_argnums=(0, 3))
def _gaussian_objective(mdp: FiniteMDP, actions: Array, sigma, n_points: int) -> Array:
    nodes, weights = gauss_hermite(mdp.action_dim, n_points)
    P, r = _gaussian_P_r(mdp, actions, sigma, nodes, weights)
    return jnp.asarray(mdp.mu0) @ _solve(P, mdp.gamma, r)


@functools.partial(jax.jit, static_argnums=(0, 3))
def _stochastic_pg(mdp, actions, sigma, n_points):
    P, V, rho, nodes, weights = _gaussian_core(mdp, actions, sigma, n_points)

    def per_state(s, mu):
        a = mu + sigma * nodes
        q = jax.vmap(lambda ak: mdp.reward(s, ak) + mdp.gamma * mdp.transition(s, ak) @ V)(a)
        score = nodes / sigma  # grad_mu log N(a; mu, sigma^2 I) = (a - mu) / sigma^2
        return (weights * (q - V[s])) @ score

    return rho[:, None] * jax.vmap(per_state)(jnp.arange(mdp.n_states), actions)


def stochastic_pg(mdp: FiniteMDP, actions, sigma, n_points: int = 20) -> Array:
    r"""The exact gradient of :func:`gaussian_objective` by the stochastic policy gradient theorem.

    .. math::
        \frac{\partial J}{\partial\, \text{actions}[s]} = \rho^\pi(s)\,
        \mathbb{E}_{a \sim N(\mu(s), \sigma^2 I)}\!\left[ \frac{a - \mu(s)}{\sigma^2}
        \big(Q^\pi(s, a) - V^\pi(s)\big) \right], \qquad \rho^\pi = \frac{d^\pi}{1-\gamma}

    with the value :math:`V^\pi(s)` as baseline; the expectation by quadrature.

    Returns:
      ``(n_states, action_dim)``.

    References:
      Sutton et al. (2000), Theorem 1; Silver et al. (2014), Theorem 2 (the
      limit sigma -> 0 is the DPG).
    """
    sigma, n_points = _check_quadrature(mdp, sigma, n_points)
    actions = _check_actions(mdp, actions)
    return _finite(_stochastic_pg(mdp, actions, sigma, n_points), "the stochastic policy gradient", actions)


def sample_likelihood_ratio_gradients(mdp: FiniteMDP, actions, sigma, key, n_episodes: int, horizon: int = 200) -> Array:
    r"""Per-episode likelihood-ratio (REINFORCE) estimates of the Gaussian policy's gradient.

    .. math:: \hat g = \sum_{t<H} \gamma^t\, \frac{a_t - \mu(s_t)}{\sigma^2} \big(G_t - V^\pi(s_t)\big) \otimes e_{s_t},
              \qquad G_t = \sum_{k \ge t} \gamma^{k-t} r_k

    with Monte Carlo returns :math:`G_t` and the exact value as baseline.
    Its mean is :func:`stochastic_pg` (up to the truncation at ``horizon``);
    its variance grows like :math:`1/\sigma^2` as the policy becomes deterministic.

    Args:
      key: a ``jax.random`` key; the same key gives the same samples.

    Returns:
      ``(n_episodes, n_states, action_dim)``.
    """
    rng, n_episodes, horizon = _sampler_arguments(mdp, key, n_episodes, horizon)
    sigma = _check_sigma(sigma)
    _validate.fits(float(n_episodes) * (mdp.n_states * mdp.action_dim + 4 * horizon), "n_episodes * horizon",
                   f"{n_episodes} * {horizon}", "the per-episode gradients and the episodes' states, scores and rewards")
    _validate.work(horizon * (n_episodes * (mdp.n_states + mdp.action_dim) * 3e-8 + 1e-4), "n_episodes * horizon",
                   f"{n_episodes} * {horizon}", "the sampled episodes, one host step each")
    actions = np.asarray(_check_actions(mdp, actions))
    V = np.asarray(gaussian_value(mdp, actions, sigma))
    s = _sample_next(rng, np.tile(mdp.mu0, (n_episodes, 1)))
    S, scores, R = [], [], []
    for _ in range(horizon):
        noise = rng.normal(size=(n_episodes, mdp.action_dim))
        a = actions[s] + sigma * noise
        probs, rew = (np.asarray(x) for x in _batch_step(mdp, jnp.asarray(s), jnp.asarray(a)))
        S.append(s), scores.append(noise / sigma), R.append(rew)
        s = _sample_next(rng, probs)
    R = np.array(R)  # (H, B)
    disc = mdp.gamma ** np.arange(horizon)
    G = np.flip(np.cumsum(np.flip(R * disc[:, None], 0), 0), 0) / disc[:, None]  # returns-to-go
    grads = np.zeros((n_episodes, mdp.n_states, mdp.action_dim))
    rows = np.arange(n_episodes)
    for t in range(horizon):
        adv = G[t] - V[S[t]]
        np.add.at(grads, (rows, S[t]), disc[t] * adv[:, None] * scores[t])
    return _finite(jnp.asarray(grads), "the likelihood-ratio estimates", actions)
