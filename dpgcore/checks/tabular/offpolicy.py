"""Checks for notebook 03's Exercises 3.1 and 3.3, over :mod:`dpgcore.tabular.offpolicy`: the dropped term and the off-policy DPG.

Built like every check of :mod:`dpgcore.checks.tabular`; no message states the solution's formula.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from dpgcore import tabular
from dpgcore.checks._base import call_on_copies, compare, diagnose, exercise_check, passed
from dpgcore.checks.tabular import EXACT, NOTEBOOK_GAMMA, _problems, _resolvent, _state_component, _typed_gamma

__all__ = ["dropped_term", "offpolicy_dpg"]


@exercise_check
def dropped_term(student_fn, mdp=None, seed: int = 6) -> None:
    """Exercise 3.1: ``student_fn(P, dqda, d_beta, gamma)`` is the term off-policy DPG drops, ``(n, m)``."""
    label = "3.1"
    rng = np.random.default_rng(seed)
    worst = 0.0
    for problem, actions in _problems(mdp, seed):
        ev = tabular.exact_evaluation(problem, actions)
        d_beta = rng.dirichlet(np.ones(problem.n_states))
        parts = tabular.offpolicy_gradients(problem, actions, d_beta)
        P, dqda, gamma = np.asarray(ev.P), np.asarray(ev.dqda), problem.gamma
        expected = np.asarray(parts.dropped)
        yours = call_on_copies(label, student_fn, P, dqda, d_beta, gamma, names=["P", "dqda", "d_beta", "gamma"])
        hint = diagnose(yours, expected, [
            (np.asarray(parts.true), "This is the whole gradient of J_beta: the dropped term holds the first "
                                     "action fixed, so the policy acts from the next step on."),
            (np.asarray(parts.approximation), "This is the off-policy DPG, the term that is kept."),
            (expected / gamma, "The discount of the first transition is missing."),
            (-expected, "The sign is flipped: the dropped term is the whole gradient minus the kept one."),
            ((1 - gamma) * expected, "You normalised by (1 - gamma): the dropped term is a plain discounted sum."),
            (gamma * expected, "One discount too many: the first transition is discounted once."),
            ((gamma * _resolvent(P, gamma, P @ d_beta))[:, None] * dqda,
             "You propagated d_beta against the arrows: it is a row vector, multiplied by P from the left."),
            *([((NOTEBOOK_GAMMA * _resolvent(P, NOTEBOOK_GAMMA, P.T @ d_beta, transpose=True))[:, None] * dqda,
                "You typed in the notebook's gamma = 0.9: use the gamma argument.")] if _typed_gamma(problem) else []),
        ], EXACT, pointer="Differentiate Q(s, a) in theta with a held fixed and reuse Exercise 1.4's recursion (Hints 1 "
                   "and 2). ")
        worst = max(worst, compare(label, f"dropped term on a {problem.n_states}-state MDP, gamma = {gamma}", yours,
                                   expected, EXACT, hint, describe=_state_component))
    passed(label, worst)


@exercise_check
def offpolicy_dpg(student_fn, mdp=None, seed: int = 10) -> None:
    """Exercise 3.3: ``student_fn(features, scale, theta, d_beta, dqda)`` is the off-policy DPG of a tanh-linear policy, ``(k, m)``."""
    label = "3.3"
    rng = np.random.default_rng(seed)
    worst = 0.0
    for problem, _ in _problems(mdp, seed):
        n, m = problem.n_states, problem.action_dim
        k, scale = int(rng.integers(2, 4)), float(rng.uniform(1.0, 3.0))
        features = rng.normal(size=(n, k))
        theta = 0.5 * rng.normal(size=(k, m))
        policy = tabular.tanh_linear_policy(features, scale=scale)
        ev = tabular.exact_evaluation(problem, policy(jnp.asarray(theta)))
        d_beta = rng.dirichlet(np.ones(n))
        dqda = np.asarray(ev.dqda)
        # reference: a vector-Jacobian product through the library's policy (not the hand-derived chain rule)
        _, pullback = jax.vjp(policy, jnp.asarray(theta))
        expected = np.asarray(pullback(jnp.asarray(d_beta[:, None] * dqda))[0])
        t = np.tanh(features @ theta)
        weighted = d_beta[:, None] * dqda
        yours = call_on_copies(label, student_fn, features, scale, theta, d_beta, dqda,
                               names=["features", "scale", "theta", "d_beta", "dqda"])
        hint = diagnose(yours, expected, [
            (features.T @ (scale * weighted), "The derivative of tanh is missing: the chain rule passes through it."),
            (features.T @ (scale * (1 - t) * weighted), "The derivative of tanh is 1 - tanh^2, not 1 - tanh."),
            (features.T @ ((1 - t**2) * weighted), "The action scale is missing from the chain rule."),
            (features.T @ (scale * (1 - t**2) * dqda), "You left out the behaviour's state weights d_beta."),
            (-expected, "The sign is flipped: the gradient ascends J_beta."),
            (expected.T, "You returned the transpose: the gradient has theta's shape, features x action components."),
            (expected / n, "You averaged over the states: d_beta already weights them, so sum."),
            (features.T @ (scale * t * weighted), "The derivative of tanh is 1 - tanh^2, not tanh."),
            (features.T @ (scale**2 * (1 - t**2) * weighted), "The action scale enters once: you multiplied by it twice."),
            (features.T @ (scale * (1 - np.tanh(scale * features @ theta) ** 2) * weighted), "tanh's argument is "
             "features @ theta: the scale multiplies tanh's output, not its input."),
        ], 1e-9, pointer="Write mu_theta(s)_i in terms of theta's column i and apply the chain rule (Hints 1 and 2). ")
        worst = max(worst, compare(label, f"off-policy DPG, {n} states, {k} features", yours, expected, 1e-9, hint,
                                   describe=lambda i: f"feature {i[0]}, action component {i[1]}"))
    passed(label, worst)
