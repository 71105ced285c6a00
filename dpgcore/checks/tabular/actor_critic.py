"""Checks for notebook 03's Exercise 3.2, over :mod:`dpgcore.tabular.actor_critic`: the compatible critic's weights.

Built like every check of :mod:`dpgcore.checks.tabular`; no message states the solution's formula.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from dpgcore import tabular
from dpgcore.checks._base import call_on_copies, compare, diagnose, exercise_check, passed
from dpgcore.checks.tabular import _problems

__all__ = ["compatible_weights"]


@exercise_check
def compatible_weights(student_fn, mdp=None, seed: int = 7) -> None:
    """Exercise 3.2: ``student_fn(jacobians, d, dqda)`` is the compatible critic's least-squares ``w``, ``(k,)``."""
    label = "3.2"
    rng = np.random.default_rng(seed)
    worst = 0.0
    for problem, _ in _problems(mdp, seed):
        n, m = problem.n_states, problem.action_dim
        k = 3
        policy = tabular.tanh_linear_policy(rng.normal(size=(n, k)), scale=2.0)
        theta = rng.normal(size=(k, m))
        critic = tabular.compatible_critic(problem, policy, theta)
        ev = tabular.exact_evaluation(problem, policy(jnp.asarray(theta)))
        jac = np.asarray(jax.jacobian(lambda t: policy(t.reshape(k, m)))(jnp.asarray(theta).reshape(-1)))
        d, dqda = np.asarray(ev.d), np.asarray(ev.dqda)
        expected = np.asarray(critic.w)
        X, y = jac.reshape(n * m, -1), dqda.reshape(-1)
        rows = np.repeat(d, m)
        yours = call_on_copies(label, student_fn, jac, d, dqda, names=["jacobians", "d", "dqda"])
        hint = diagnose(yours, expected, [
            (np.linalg.lstsq(X, y, rcond=None)[0], "You solved the unweighted least squares: weight each state's "
                                                   "equations by how often it is visited."),
            (np.linalg.lstsq(rows[:, None] * X, rows * y, rcond=None)[0],
             "You scaled each state's rows by d(s) inside a least-squares solve, which weights the squared error by "
             "d(s)^2: scale by the square root, or solve the normal equations."),
            (np.einsum("s,smk,sm->k", d, jac, dqda), "This is the right-hand side of the normal equations: "
                                                     "solve with the matrix on the left."),
            (-expected, "The sign is flipped: the critic fits +grad_a Q."),
            (lambda: np.linalg.solve(np.einsum("smk,sml->kl", jac, jac), np.einsum("s,smk,sm->k", d, jac, dqda)),
             "Only the right-hand side is weighted by d: the matrix of the normal equations carries the same weights."),
            (lambda: np.linalg.solve(np.einsum("s,smk,sml->kl", d, jac, jac), np.einsum("smk,sm->k", jac, dqda)),
             "Only the matrix is weighted by d: the right-hand side of the normal equations carries the same weights."),
        ], 1e-8, pointer="Set the derivative of the weighted squared error in w to zero (Hint 1). ")
        worst = max(worst, compare(label, f"compatible weights w on a {n}-state MDP", yours, expected, 1e-8, hint,
                                   describe=lambda i: f"component {i[0]} of w"))
    passed(label, worst)
