r"""The deterministic policy gradient on finite MDPs, and why it seemed to need the model.

The DPG theorem computes :math:`\nabla_\theta J` from the visitation and
:math:`\nabla_a Q^\mu` alone; the likelihood-ratio route through the
dynamics, enumerated exactly over trajectories, shows what it avoids.

References:
  Silver et al. (2014), Deterministic Policy Gradient Algorithms, Theorem 1.
"""

from __future__ import annotations

import functools
import itertools
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from dpgcore import _validate
from dpgcore.tabular.mdp import (
    Array,
    FiniteMDP,
    _check_actions,
    _check_mdp,
    _exact_evaluation,
    _finite,
    _objective,
    _P_r,
    _sample_next,
    _sampler_arguments,
    exact_evaluation,
    objective,
)

__all__ = [
    "dpg_gradient", "tanh_linear_policy", "policy_objective", "policy_dpg_gradient", "finite_horizon_objective",
    "trajectory_likelihood_ratio_gradient", "sample_dpg_gradients", "gradient_ascent",
]


def dpg_gradient(mdp: FiniteMDP, actions) -> Array:
    r"""The deterministic policy gradient of a table policy, by the DPG theorem.

    .. math::
        \nabla_\theta J = \frac{1}{1 - \gamma}\, \mathbb{E}_{s \sim d^\mu}\!\left[
            \nabla_\theta \mu(s)\, \nabla_a Q^\mu(s, a)\big|_{a = \mu(s)} \right],
        \qquad
        \frac{\partial J}{\partial\, \text{actions}[s]} = \frac{d^\mu(s)}{1 - \gamma}\, \nabla_a Q^\mu(s, a)\big|_{a=\mu(s)}

    Computed from :math:`d^\mu` and :math:`\nabla_a Q^\mu`, never by
    differentiating :math:`J`.

    Returns:
      ``(n_states, action_dim)``.

    References:
      Silver et al. (2014), Theorem 1.
    """
    ev = exact_evaluation(mdp, actions)
    return ev.d[:, None] / (1.0 - mdp.gamma) * ev.dqda


def tanh_linear_policy(features, scale: float = 1.0) -> Callable:
    r"""A parametric policy :math:`\mu_\theta(s) = \text{scale} \cdot \tanh(\phi(s)^\top \theta)`.

    Args:
      features: ``(n_states, k)``, the features :math:`\phi(s)`.
      scale: the action bound.

    Returns:
      ``policy(theta) -> actions`` with ``theta`` of shape ``(k, m)``.
    """
    phi = jnp.asarray(_validate.array(features, "features", ndim=2, shape_text="(n_states, k)"))
    scale = _validate.real(scale, "scale", low=0.0, low_open=True, what="action bound")
    return lambda theta: scale * jnp.tanh(phi @ theta)


def _policy_actions(mdp: FiniteMDP, policy, theta):
    """``policy(theta)``, checked: the table of actions a parametric policy gives, named as the caller's."""
    _check_mdp(mdp)
    _validate.callable_(policy, "policy", "policy(theta) -> actions (n_states, action_dim)")
    theta = jnp.asarray(_validate.array(theta, "theta", what="the policy's parameters"), dtype=jnp.float64)
    try:
        actions = policy(theta)
    except (TypeError, ValueError) as err:
        first = (str(err).strip().splitlines() or [""])[0][:160]
        raise ValueError(f"policy(theta) failed for theta of shape {tuple(theta.shape)}: {type(err).__name__}: {first}") from None
    return theta, _check_actions(mdp, actions, "policy(theta)")


def policy_objective(mdp: FiniteMDP, policy: Callable, theta) -> Array:
    """``J(mu_theta)`` for ``policy(theta) -> actions``; differentiable in ``theta``."""
    _, actions = _policy_actions(mdp, policy, theta)
    return objective(mdp, actions)


def policy_dpg_gradient(mdp: FiniteMDP, policy: Callable, theta) -> Array:
    r"""The DPG theorem for a parametric policy ``policy(theta) -> actions``.

    .. math:: \nabla_\theta J = \sum_s \frac{d^\mu(s)}{1-\gamma}\, \nabla_\theta \mu_\theta(s)\, \nabla_a Q^\mu(s, a)|_{a=\mu_\theta(s)}

    The product with :math:`\nabla_\theta \mu_\theta` is a vector-Jacobian
    product through ``policy``; ``Q`` is never differentiated in ``theta``.

    Returns:
      an array shaped like ``theta``.
    """
    theta, _ = _policy_actions(mdp, policy, theta)
    actions, pullback = jax.vjp(policy, theta)
    ev = exact_evaluation(mdp, actions)
    (grad,) = pullback(ev.d[:, None] / (1.0 - mdp.gamma) * ev.dqda)
    return grad


def finite_horizon_objective(mdp: FiniteMDP, actions, horizon: int) -> Array:
    r""":math:`J_H = \mathbb{E}\sum_{t=0}^{H-1} \gamma^t r(s_t, \mu(s_t))`; differentiable in ``actions``.

    One matrix-vector product per step (a ``lax.scan``, compiled once per MDP): ``horizon`` is priced first.
    """
    actions = _check_actions(mdp, actions)
    horizon = _validate.count(horizon, "horizon")
    _validate.work(horizon * (mdp.n_states**2 * 2e-9 + 1e-7), "horizon", horizon, "the finite-horizon sum",
                   "use a smaller horizon; objective() is the infinite-horizon limit")
    discounts = jnp.asarray(mdp.gamma ** np.arange(horizon, dtype=np.float64))
    return _finite(_finite_horizon_objective(mdp, actions, discounts), "J_H", actions)


@functools.partial(jax.jit, static_argnums=0)
def _finite_horizon_objective(mdp: FiniteMDP, actions: Array, discounts: Array) -> Array:
    P, r = _P_r(mdp, actions)

    def step(dist, discount):
        return dist @ P, discount * (dist @ r)

    return jnp.sum(jax.lax.scan(step, jnp.asarray(mdp.mu0), discounts)[1])


@functools.partial(jax.jit, static_argnums=0)
def _model_scores(mdp: FiniteMDP, actions: Array):
    states = jnp.arange(mdp.n_states)
    P, r = _P_r(mdp, actions)
    # score[s, s'] = grad_a log P(s' | s, a) at a = mu(s): (n, n, m)
    score = jax.vmap(jax.jacobian(lambda s, a: jnp.log(mdp.transition(s, a)), argnums=1))(states, actions)
    dr = jax.vmap(jax.grad(mdp.reward, argnums=1))(states, actions)
    return P, r, score, dr


def trajectory_likelihood_ratio_gradient(mdp: FiniteMDP, actions, horizon: int) -> Array:
    r"""The gradient of :math:`J_H` as an exact sum over every trajectory of length ``horizon``.

    A deterministic policy's trajectory :math:`\tau = (s_0, \dots, s_{H-1})` has
    probability :math:`\mu_0(s_0)\prod_t P(s_{t+1} \mid s_t, \mu_\theta(s_t))`,
    so

    .. math::
        \nabla_\theta J_H = \sum_\tau p(\tau)\Big[ R(\tau) \sum_{t=0}^{H-2}
            \nabla_\theta \log P(s_{t+1} \mid s_t, \mu_\theta(s_t))
            + \sum_{t=0}^{H-1} \gamma^t \nabla_\theta r(s_t, \mu_\theta(s_t)) \Big].

    The score of the *dynamics* appears: this estimator needs the model. The
    DPG theorem removes it. Exact enumeration, so keep ``n_states ** horizon``
    at most 200 000.

    Returns:
      ``(n_states, action_dim)``.
    """
    actions = _check_actions(mdp, actions)
    n = mdp.n_states
    horizon = _validate.count(horizon, "horizon")
    if horizon * np.log(n) > np.log(200_000):
        raise ValueError(
            f"horizon must be >= 1 with n_states ** horizon <= 200000 trajectories, got {n} ** {horizon}; "
            "use a smaller horizon or MDP"
        )
    P, r, score, dr = (np.asarray(x) for x in _model_scores(mdp, actions))
    _finite(score, "the score of the dynamics", actions)
    _finite(dr, "grad_a r", actions)
    paths = np.array(list(itertools.product(range(n), repeat=horizon)))  # (N, H)
    prob = mdp.mu0[paths[:, 0]] * np.prod(P[paths[:, :-1], paths[:, 1:]], axis=1) if horizon > 1 else mdp.mu0[paths[:, 0]]
    discounts = mdp.gamma ** np.arange(horizon)
    returns = (r[paths] * discounts).sum(axis=1)
    grad = np.zeros((n, mdp.action_dim))
    for t in range(horizon):
        np.add.at(grad, paths[:, t], (prob * discounts[t])[:, None] * dr[paths[:, t]])
        if t < horizon - 1:
            np.add.at(grad, paths[:, t], (prob * returns)[:, None] * score[paths[:, t], paths[:, t + 1]])
    return _finite(jnp.asarray(grad), "the likelihood-ratio gradient", actions)


def sample_dpg_gradients(mdp: FiniteMDP, actions, key, n_episodes: int, horizon: int = 200) -> Array:
    r"""Per-episode DPG estimates with the exact critic, along the deterministic policy's trajectories.

    .. math:: \hat g = \sum_{t<H} \gamma^t\, \nabla_a Q^\mu(s_t, a)|_{a=\mu(s_t)} \otimes e_{s_t}

    Its mean is :func:`dpg_gradient` (up to the truncation); its only noise is
    which states are visited.

    Args:
      key: a ``jax.random`` key; the same key gives the same samples.

    Returns:
      ``(n_episodes, n_states, action_dim)``.
    """
    rng, n_episodes, horizon = _sampler_arguments(mdp, key, n_episodes, horizon)
    _validate.fits(float(n_episodes) * mdp.n_states * mdp.action_dim, "n_episodes", n_episodes, "the per-episode gradients")
    _validate.work(horizon * (n_episodes * (mdp.n_states + mdp.action_dim) * 2e-8 + 2e-5), "n_episodes * horizon",
                   f"{n_episodes} * {horizon}", "the sampled episodes, one host step each")
    ev = exact_evaluation(mdp, actions)
    P, dqda = np.asarray(ev.P), np.asarray(ev.dqda)
    s = _sample_next(rng, np.tile(mdp.mu0, (n_episodes, 1)))
    grads = np.zeros((n_episodes, mdp.n_states, mdp.action_dim))
    rows = np.arange(n_episodes)
    for t in range(horizon):
        np.add.at(grads, (rows, s), mdp.gamma**t * dqda[s])
        s = _sample_next(rng, P[s])
    return jnp.asarray(grads)


def gradient_ascent(mdp: FiniteMDP, actions0, learning_rate: float = 0.1, n_steps: int = 2000):
    """Exact DPG ascent on the table policy: ``actions += lr * dpg_gradient``.

    Returns:
      ``(actions, objectives)``: the final actions and ``J`` before each step, ``(n_steps,)``.
    """
    actions0 = _check_actions(mdp, actions0, "actions0")
    learning_rate = _validate.real(learning_rate, "learning_rate", low=0.0, low_open=True)
    n_steps = _validate.count(n_steps, "n_steps")
    _validate.fits(n_steps, "n_steps", n_steps, "the objective at every step")
    # each step is one exact evaluation: a few n x n solves and the action gradients, a few microseconds here
    _validate.work(n_steps * (mdp.n_states**3 * 1e-8 + mdp.n_states * mdp.action_dim * 1e-7 + 5e-6), "n_steps", n_steps,
                   "exact gradient ascent")
    _finite(_objective(mdp, actions0), "the objective J", actions0, "actions0")  # before any step
    actions, objectives = _gradient_ascent(mdp, actions0, learning_rate, n_steps)
    if not (np.all(np.isfinite(np.asarray(objectives))) and np.all(np.isfinite(np.asarray(actions)))):
        bad = int(np.argmin(np.isfinite(np.asarray(objectives)))) if not np.all(np.isfinite(np.asarray(objectives))) else n_steps
        raise ValueError(f"gradient ascent diverged: J is not finite from step {bad} of {n_steps}; use a smaller "
                         f"learning_rate than {learning_rate:g}")
    return actions, objectives


@functools.partial(jax.jit, static_argnums=(0, 3))  # compiled once per (mdp, n_steps), not per call
def _gradient_ascent(mdp: FiniteMDP, actions: Array, learning_rate, n_steps: int):
    def step(acts, _):
        ev = _exact_evaluation(mdp, acts)
        grad = ev.d[:, None] / (1.0 - mdp.gamma) * ev.dqda
        return acts + learning_rate * grad, ev.J

    return jax.lax.scan(step, actions, None, length=n_steps)
