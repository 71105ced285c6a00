"""Checks for notebook 01's Exercises 1.3 and 1.4, over :mod:`dpgcore.tabular.gradient`: the DPG theorem for a table policy and
grad_theta V of a parametric one.

Built like every check of :mod:`dpgcore.checks.tabular`; no message states the solution's formula.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from dpgcore import tabular
from dpgcore.checks._base import call_on_copies, compare, diagnose, exercise_check, passed
from dpgcore.checks.tabular import EXACT, NOTEBOOK_GAMMA, _problems, _resolvent, _state_component, _typed_gamma

__all__ = ["assemble_dpg", "value_gradient"]


@exercise_check
def assemble_dpg(student_fn, mdp=None, seed: int = 3) -> None:
    """Exercise 1.3: ``student_fn(d, dqda, gamma)`` is the DPG of a table policy, ``(n, m)``."""
    label = "1.3"
    worst = 0.0
    for problem, actions in _problems(mdp, seed):
        ev = tabular.exact_evaluation(problem, actions)
        d, dqda, gamma = np.asarray(ev.d), np.asarray(ev.dqda), problem.gamma
        expected = np.asarray(tabular.dpg_gradient(problem, actions))
        yours = call_on_copies(label, student_fn, d, dqda, gamma, names=["d", "dqda", "gamma"])
        hint = diagnose(yours, expected, [
            (d[:, None] * dqda, "You used d as the state weights, but d is normalised: the theorem weights by the "
                                "discounted counts rho (notation box)."),
            ((1 - gamma) * d[:, None] * dqda, "You normalised twice: d is already a distribution, and the theorem "
                                              "needs the discounted counts rho."),
            (dqda / (1 - gamma), "You left out the state weights: states the policy rarely visits count less."),
            (d / (1 - gamma), "You returned the state weights alone, one number per state: weight each state's row of "
                              "dqda (d[:, None] broadcasts over the action components)."),
            (np.sum(d[:, None] * dqda / (1 - gamma), axis=1), "You summed over the action components: weight each "
                                                              "state's row of dqda, d[:, None], and keep its m entries."),
            (np.sum(d[:, None] * dqda / (1 - gamma), axis=0), "You summed over states: a table policy has one "
                                                              "parameter row per state, so the gradient is (n, m)."),
            *([(d[:, None] * dqda / (1 - NOTEBOOK_GAMMA), "You typed in the notebook's gamma = 0.9: use the gamma "
                                                          "argument.")] if _typed_gamma(problem) else []),
        ], EXACT, pointer="For a table policy the policy's Jacobian is the identity; weight each state (Hint 1). ")
        worst = max(worst, compare(label, f"DPG on a {problem.n_states}-state MDP, gamma = {gamma}", yours, expected,
                                   EXACT, hint, describe=_state_component))
    passed(label, worst)


def _traced_value(problem, actions):
    """V^mu by a jax linear solve (differentiable in the actions)."""
    states = jnp.arange(problem.n_states)
    P = jax.vmap(problem.transition)(states, actions)
    r = jax.vmap(problem.reward)(states, actions)
    return tabular.resolvent_solve(P, problem.gamma, r)


def _policy_problem(problem, rng, k_features=3):
    """A tanh-linear policy on random features, its parameters, its evaluation and its Jacobians ``(n, m, k m)``."""
    n, m = problem.n_states, problem.action_dim
    policy = tabular.tanh_linear_policy(rng.normal(size=(n, k_features)), scale=2.0)
    theta = rng.normal(size=(k_features, m))
    flat = lambda t: policy(t.reshape(k_features, m))  # noqa: E731
    jac = np.asarray(jax.jacobian(flat)(jnp.asarray(theta).reshape(-1)))
    ev = tabular.exact_evaluation(problem, flat(jnp.asarray(theta).reshape(-1)))
    return flat, theta.reshape(-1), jac, ev


@exercise_check
def value_gradient(student_fn, mdp=None, seed: int = 8) -> None:
    """Exercise 1.4: ``student_fn(P, dqda, jacobians, gamma)`` is grad_theta V^mu, ``(n, k)``, from its Bellman equation."""
    label = "1.4"
    rng = np.random.default_rng(seed)
    worst = 0.0
    for problem, _ in _problems(mdp, seed):
        flat, theta, jac, ev = _policy_problem(problem, rng)
        gamma = problem.gamma
        # the reference differentiates V itself, through its linear solve: not the student's route
        expected = np.asarray(jax.jit(jax.jacfwd(lambda t: _traced_value(problem, flat(t))))(jnp.asarray(theta)))
        P, dqda = np.asarray(ev.P), np.asarray(ev.dqda)
        g = np.einsum("smk,sm->sk", jac, dqda)
        yours = call_on_copies(label, student_fn, P, dqda, jac, gamma, names=["P", "dqda", "jacobians", "gamma"])
        hint = diagnose(yours, expected, [
            (g, "You have only the first step, the change of today's action: V(s) also moves because the policy "
                "changes the values of the states that follow (Hint 1)."),
            (_resolvent(P, gamma, g, transpose=True), "You propagated against the arrows: row s of the equation "
                                                      "collects the next states of s, through row s of P."),
            (gamma * _resolvent(P, gamma, P @ g), "You started the sum one step late: the first action's change "
                                                  "counts at t = 0 without discount."),
            (lambda: _resolvent(P, 1.0, g), "The discount is missing from the recursion."),
            (-_resolvent(P, gamma, g), "The sign is flipped: the recursion adds the discounted next values."),
            ((1 - gamma) * _resolvent(P, gamma, g), "You normalised the sum by (1 - gamma): grad_theta V is a plain "
                                                    "discounted sum over time."),
            (gamma * _resolvent(P, gamma, g), "The first step counts at t = 0 without discount."),
            (g + gamma * P @ g, "You kept the first two steps of the recursion: V's gradient sums over all times."),
            *([(_resolvent(P, NOTEBOOK_GAMMA, g), "You typed in the notebook's gamma = 0.9: use the gamma "
                                                  "argument.")] if _typed_gamma(problem) else []),
        ], 1e-8, pointer="Differentiate V(s) = Q(s, mu(s)) in theta and find the Bellman equation it satisfies "
                   "(Hints 1 and 2). ")
        worst = max(worst, compare(label, f"grad_theta V on a {problem.n_states}-state MDP, gamma = {gamma}", yours,
                                   expected, 1e-8, hint, describe=lambda i: f"state {i[0]}, parameter {i[1]}"))
    passed(label, worst)
