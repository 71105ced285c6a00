"""Checks for notebook 01's Exercises 1.1 and 1.2, over :mod:`dpgcore.tabular.mdp`: grad_a Q and the discounted visitation.

Built like every check of :mod:`dpgcore.checks.tabular`; no message states the solution's formula.
"""

from __future__ import annotations

import numpy as np

from dpgcore import tabular
from dpgcore.checks._base import call_on_copies, compare, diagnose, exercise_check, passed
from dpgcore.checks.tabular import EXACT, NOTEBOOK_GAMMA, _problems, _resolvent, _state_component, _typed_gamma

__all__ = ["action_value_gradient", "state_visitation"]


def _dqda_parts(p, gamma, actions, V):
    """grad_a r and the dynamics term (with its discount) of grad_a Q, and the latter without the normaliser."""
    reward = -p["curvature"] * (actions - p["target"])
    dynamics = np.zeros_like(actions)
    no_normaliser = np.zeros_like(actions)
    for s in range(actions.shape[0]):
        z = p["W"][s] @ actions[s] + p["z"][s]
        e = np.exp(z - z.max())
        prob = e / e.sum()
        dynamics[s] = ((np.diag(prob) - np.outer(prob, prob)) @ p["W"][s]).T @ V
        no_normaliser[s] = (np.diag(prob) @ p["W"][s]).T @ V
    return reward, gamma * dynamics, gamma * no_normaliser


@exercise_check
def action_value_gradient(student_fn, mdp=None, seed: int = 1) -> None:
    """Exercise 1.1: ``student_fn(params, gamma, actions, V)`` is grad_a Q(s, a) at a = actions[s], ``(n, m)``."""
    label = "1.1"
    worst = 0.0
    for problem, actions in _problems(mdp, seed):
        if problem.params is None:
            continue
        p, gamma = problem.params, problem.gamma
        ev = tabular.exact_evaluation(problem, actions)
        V, expected = np.asarray(ev.V), np.asarray(ev.dqda)
        reward, dynamics, no_normaliser = _dqda_parts(p, gamma, actions, V)
        typed = _dqda_parts(p, NOTEBOOK_GAMMA, actions, V)
        yours = call_on_copies(label, student_fn, p, gamma, actions, V, names=["params", "gamma", "actions", "V"])
        hint = diagnose(yours, expected, [
            (reward, "You have only the reward's gradient: the action also steers the next state, whose value "
                     "is V (Hint 2)."),
            (dynamics, "You have only the dynamics term: add the reward's gradient."),
            (reward + dynamics / gamma, "The dynamics term is missing its discount."),
            (-reward + dynamics, "The reward's gradient has the wrong sign: r falls as a moves away from its target."),
            (reward + no_normaliser, "Your dP/da keeps only the j = k case of the softmax Jacobian (Exercise 0.3)."),
            (reward - dynamics, "The dynamics term has the wrong sign: moving probability towards a state with a high "
                                "V raises Q."),
            (reward / p["curvature"] + dynamics, "The reward's gradient lost its curvature factor."),
            (reward + dynamics * gamma, "The dynamics term is discounted twice: V is already the value from the next "
                                        "state on, so one gamma."),
            *([(typed[0] + typed[1], "You typed in the notebook's gamma = 0.9: use the gamma argument (the check "
                                     "uses other discounts).")] if _typed_gamma(problem) else []),
        ], EXACT, pointer="Differentiate the one-step Bellman expression with V held fixed (Hint 1). ")
        worst = max(worst, compare(label, f"grad_a Q on a {problem.n_states}-state MDP, gamma = {gamma}", yours,
                                   expected, EXACT, hint, describe=_state_component))
    passed(label, worst)


@exercise_check
def state_visitation(student_fn, mdp=None, seed: int = 2) -> None:
    """Exercise 1.2: ``student_fn(P, mu0, gamma)`` is the normalised discounted visitation ``(n,)``."""
    label = "1.2"
    worst = 0.0
    for problem, actions in _problems(mdp, seed):
        ev = tabular.exact_evaluation(problem, actions)
        P, mu0, gamma = np.asarray(ev.P), np.asarray(problem.mu0), problem.gamma
        expected = np.asarray(ev.d)
        yours = call_on_copies(label, student_fn, P, mu0, gamma, names=["P", "mu0", "gamma"])
        y_sum = float(np.sum(yours)) if np.shape(yours) == expected.shape else float("nan")
        hint = diagnose(yours, expected, [
            (expected / (1 - gamma), f"Yours sums to {y_sum:.4g} = 1/(1 - gamma): these are discounted state counts "
                                     "rho; normalise them to a distribution."),
            ((1 - gamma) * _resolvent(P, gamma, mu0), "You propagated mu0 against the arrows: P[s, s'] moves mass "
                                                      "from s to s', so a distribution is a row vector multiplied "
                                                      "from the left."),
            (mu0, "You returned mu0, the distribution at t = 0 only: d averages over all times, discounted."),
            (P.T @ mu0, "You moved mu0 one step: d averages over all times, discounted."),
            ((1 - gamma) * mu0 + gamma * P.T @ mu0, "You kept the first two terms of the series: d sums over all times."),
            (lambda: (1 - gamma) * _resolvent(P, gamma**2, mu0, transpose=True), "The discount of step t is gamma^t: you "
                                                                                "squared it."),
            *([((1 - NOTEBOOK_GAMMA) * _resolvent(P, NOTEBOOK_GAMMA, mu0, transpose=True),
                "You typed in the notebook's gamma = 0.9: use the gamma argument.")] if _typed_gamma(problem) else []),
        ], EXACT, pointer="Write d as a discounted sum over time and sum the geometric series (Hint 1). ")
        worst = max(worst, compare(label, f"visitation d on a {problem.n_states}-state MDP, gamma = {gamma}", yours,
                                   expected, EXACT, hint, describe=lambda i: f"state {i[0]}"))
    passed(label, worst)
