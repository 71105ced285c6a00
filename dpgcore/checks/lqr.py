"""Checks for notebook 04, over :mod:`dpgcore.lqr`: the LQR gradient as a DPG, with and without exploration noise.

Every check computes its reference first, calls the student's function on
copies of the notebook's problem and of fresh random ones (other sizes,
discounts, steps and iteration counts), and names the typical mistake it
recognises; no message states the solution's formula.
"""

from __future__ import annotations

import numpy as np

from dpgcore import lqr
from dpgcore.checks._base import call_on_copies, compare, diagnose, exercise_check, explain_error, passed

__all__ = ["lyapunov_fixed_point", "lqr_gradient", "natural_gradient_step", "noisy_lqr_gradient"]


def _problems(prob, seed):
    """The notebook's problem (if given) and two fresh ones, each with a stabilising gain near its optimum."""
    rng = np.random.default_rng(seed)
    problems = [] if prob is None else [prob]
    problems += [lqr.random_lqr(seed=int(rng.integers(1 << 30)), n=n, m=m, gamma=g) for n, m, g in [(2, 1, 0.9), (5, 3, 0.97)]]
    out = []
    for p in problems:
        K_star = np.asarray(lqr.optimal_gain(p))
        direction = rng.normal(size=K_star.shape)
        # radius below 0.9, or halfway from the optimum's to 1 where the optimum's is already past 0.9 (some seeds
        # draw such a problem): the optimal gain stabilises, so the halving ends
        bound, scale = max(0.9, (1.0 + lqr.spectral_radius(p, K_star)) / 2), 0.3
        while lqr.spectral_radius(p, K_star + scale * direction) >= bound:
            scale /= 2
        out.append((p, K_star + scale * direction))
    return out


def _entry(index):
    return f"entry {index}"


def _iterate(F, M, gamma, n_iter, X0=None, left_transpose=False):
    X = M.copy() if X0 is None else X0.copy()
    for _ in range(n_iter):
        X = M + gamma * (F.T @ X @ F if left_transpose else F @ X @ F.T)
    return X


@exercise_check
def lyapunov_fixed_point(student_fn, prob=None, seed: int = 11) -> None:
    """Exercise 4.1: ``student_fn(F, M, gamma, n_iter)`` iterates X <- M + gamma F X F^T from X = M, ``n_iter`` times."""
    label = "4.1"
    worst = 0.0
    for p, K in _problems(prob, seed):
        F = p.A - p.B @ K
        M = p.Q + K.T @ p.R @ K
        # a few iterations (the map itself is compared) and many (the fixed point P_K)
        for n_iter in (3, 2000):
            expected = _iterate(F.T, M, p.gamma, n_iter)
            yours = call_on_copies(label, student_fn, F.T, M, p.gamma, n_iter, names=["F", "M", "gamma", "n_iter"])
            hint = diagnose(yours, expected, [
                (_iterate(F.T, M, p.gamma, n_iter, left_transpose=True), "The transpose sits on the wrong side of X: "
                                                                         "F is the first argument as given."),
                (lambda: _iterate(F.T, M, 1.0, n_iter), "The discount is missing from the map."),
                (_iterate(F.T, M, p.gamma, n_iter, X0=np.zeros_like(M)), "Off by one iteration: one step too few "
                                                                          "(starting from X = 0 instead of X = M "
                                                                          "does the same)."),
                (_iterate(F.T, M, p.gamma, n_iter + 1), "Off by one iteration: one step too many."),
                *([(_iterate(F.T, M, p.gamma, 2000), "You ignored n_iter: the check also asks for 3 iterations.")]
                  if n_iter != 2000 else []),
            ], 1e-9, pointer="Apply the map exactly n_iter times from X = M (Hint 1). ")
            # the contraction has rate rho(sqrt(gamma) F)^2 <= 0.81: 2000 iterations reach float64 rounding
            worst = max(worst, compare(label, f"Lyapunov iterate, n = {p.n}, n_iter = {n_iter}", yours, expected,
                                       1e-9, hint, describe=_entry))
    passed(label, worst)


def _E(p, K, P, gamma=None):
    g = p.gamma if gamma is None else gamma
    return (p.R + g * p.B.T @ P @ p.B) @ K - g * p.B.T @ P @ p.A


@exercise_check
def lqr_gradient(student_fn, prob=None, seed: int = 12) -> None:
    """Exercise 4.2: ``student_fn(A, B, R, gamma, K, P, Sigma)`` is grad_K C, ``(m, n)``."""
    label = "4.2"
    worst = 0.0
    for p, K in _problems(prob, seed):
        P = np.asarray(lqr.value_matrix(p, K))
        S = np.asarray(lqr.state_second_moment(p, K))
        expected = np.asarray(lqr.cost_gradient(p, K))  # read off the critic's slope by autodiff
        E = _E(p, K, P)
        yours = call_on_copies(label, student_fn, p.A, p.B, p.R, p.gamma, K, P, S,
                               names=["A", "B", "R", "gamma", "K", "P", "Sigma"])
        hint = diagnose(yours, expected, [
            (E @ S, "Off by a factor 2: both terms of grad_u Q come from differentiating quadratic forms."),
            (2 * E, "The state distribution is missing: average the per-state gradient over rho_K, whose second "
                    "moment is Sigma."),
            (-2 * E @ S, "The sign is flipped: the policy is u = -Kx, so its Jacobian carries a minus, and so does "
                         "grad_u Q at u = -Kx."),
            (2 * _E(p, K, P, gamma=1.0) @ S, "The discount is missing: the next state's value is discounted."),
            (2 * ((p.R + p.gamma * p.B.T @ S @ p.B) @ K - p.gamma * p.B.T @ S @ p.A) @ P,
             "You swapped P and Sigma: the critic's slope uses the value matrix, the average uses the state moment."),
            (lambda: 2 * S @ E.T, "You returned the transpose: the gradient has K's shape, m x n."),
            (2 * (p.R @ K - p.gamma * p.B.T @ P @ p.A) @ S, "The term gamma B^T P B K is missing: the next state depends "
                                                            "on u through B, and u = -Kx."),
            (2 * (p.R + p.gamma * p.B.T @ P @ p.B) @ K @ S, "The term with A is missing: the next state is A x + B u, and "
                                                             "both parts enter the critic's slope."),
            (2 * ((p.R + p.gamma * p.B.T @ P @ p.B) @ K + p.gamma * p.B.T @ P @ p.A) @ S,
             "The sign of the A term is flipped: with u = -Kx the next state is (A - BK) x."),
        ], 1e-9, pointer="Differentiate Q_K(x, u) in u, set u = -Kx, multiply by the policy's Jacobian and average over "
                   "rho_K (Hints 1 and 2). ")
        worst = max(worst, compare(label, f"LQR gradient, n = {p.n}, m = {p.m}", yours, expected, 1e-9, hint, describe=_entry))
    passed(label, worst)


@exercise_check
def natural_gradient_step(student_fn, prob=None, seed: int = 13) -> None:
    """Exercise 4.3: ``student_fn(A, B, R, gamma, K, P, step)`` is K - step * grad C Sigma_K^{-1}."""
    label = "4.3"
    rng = np.random.default_rng(seed)
    worst = 0.0
    for p, K in _problems(prob, seed):
        P = np.asarray(lqr.value_matrix(p, K))
        step = float(rng.uniform(0.01, 0.1))
        natural = np.asarray(lqr.natural_gradient(p, K))
        expected = K - step * natural
        E = _E(p, K, P)
        yours = call_on_copies(label, student_fn, p.A, p.B, p.R, p.gamma, K, P, step,
                               names=["A", "B", "R", "gamma", "K", "P", "step"])
        hint = diagnose(yours, expected, [
            (K + step * natural, "You stepped uphill: the cost is minimised."),
            (K - step * E, "Off by a factor 2 in the direction (the one of Exercise 4.2)."),
            (-step * natural, "You returned the change of K, not the new gain."),
            (K - step * 2 * _E(p, K, P, gamma=1.0), "The discount is missing."),
            (K - 0.05 * natural, "You typed in a step of 0.05: use the step argument (the check passes others)."),
            (lambda: K - step * np.asarray(lqr.cost_gradient(p, K)), "That is a plain gradient step: the natural "
             "gradient multiplies by the inverse state moment, which cancels Sigma_K."),
            (K - step * 4 * E, "Off by a factor 2 in the direction (the one of Exercise 4.2)."),
            (K - step * 2 * ((p.R @ K) - p.gamma * p.B.T @ P @ p.A), "The term gamma B^T P B K is missing from the "
                                                                     "direction."),
            (K - 2 * E, "The step size is missing: scale the direction by step."),
        ], 1e-9, pointer="Multiply Exercise 4.2's gradient by the inverse state moment and simplify (Hint 1). ")
        worst = max(worst, compare(label, f"natural-gradient step, n = {p.n}, step = {step:.3f}", yours, expected,
                                   1e-9, hint, describe=_entry))
    passed(label, worst)


# a shape error inside Exercise 4.4: most often the noise's covariance written as B^T B (m x m)
_noise_shape_error = explain_error(ValueError, "an m x m matrix met an n x n one. The likeliest cause: the noise's covariance "
                                   "in the state written as B^T B; the noise enters through B, so it is B B^T, n x n.",
                                   ("broadcast", "matmul", "aligned", "core dimension"))


@exercise_check
def noisy_lqr_gradient(student_fn, prob=None, seed: int = 14) -> None:
    """Exercise 4.4: ``student_fn(A, B, R, gamma, K, P, Sigma0, sigma)`` is grad_K C_sigma under u = -Kx + sigma eps."""
    label = "4.4"
    rng = np.random.default_rng(seed)
    worst = 0.0
    for p, K in _problems(prob, seed):
        sigma = float(rng.uniform(0.3, 1.5))
        expected = np.asarray(lqr.gaussian_cost_gradient(p, K, sigma))
        P = np.asarray(lqr.value_matrix(p, K))
        F = p.A - p.B @ K
        g = p.gamma
        E = _E(p, K, P)
        moment = lambda M: np.asarray(lqr.lyapunov(F, M, g))  # noqa: E731
        S, S_bb, S_eye = moment(p.Sigma0), moment(p.B @ p.B.T), moment(np.eye(p.n))
        yours = call_on_copies(label, student_fn, p.A, p.B, p.R, g, K, P, p.Sigma0, sigma,
                               names=["A", "B", "R", "gamma", "K", "P", "Sigma0", "sigma"], explain=_noise_shape_error)
        hint = diagnose(yours, expected, [
            (2 * E @ S, "This is the noiseless gradient: the noise's cost depends on K through P_K."),
            (2 * E @ (S + sigma**2 / (1 - g) * S_bb), "The factor gamma is missing: the noise of step t reaches the "
                                                      "state at step t + 1, one discount later."),
            (2 * E @ (S + g * sigma**2 * S_bb), "The factor 1/(1 - gamma) is missing: the noise is injected at "
                                                "every step, so its cost is a discounted sum."),
            (2 * E @ (S + g * sigma / (1 - g) * S_bb), "The noise enters through its variance sigma^2, not sigma."),
            (2 * E @ (S + g * sigma**2 / (1 - g) * S_eye), "The noise enters the state through B: its covariance "
                                                           "there is not sigma^2 I."),
            (lambda: 2 * E @ moment(p.Sigma0 + g * sigma**2 / (1 - g) * p.B.T @ p.B), "You wrote B^T B for the noise's "
             "covariance in the state: the noise enters through B, so it is B B^T (n x n)."),
            (2 * E @ (S + g * sigma**2 / (1 - g) ** 2 * S_bb), "The factor 1/(1 - gamma) enters once: the noise's moment "
                                                               "is propagated by the same Lyapunov equation."),
            (2 * E @ (S + g**2 * sigma**2 / (1 - g) * S_bb), "One gamma too many: the noise of step t reaches the state "
                                                             "at step t + 1, one discount later, once."),
            (2 * E @ (S + (1 - g) * g * sigma**2 * S_bb), "You multiplied by (1 - gamma): the discounted sum over steps "
                                                          "divides by it."),
            (2 * E @ (S - g * sigma**2 / (1 - g) * S_bb), "The noise adds to the state moment: it cannot shrink it."),
        ], 1e-9, pointer="Write the noise's cost as a trace against P_K, then reuse Exercise 4.2 with a different "
                   "initial moment (Hints 1 and 2). ")
        worst = max(worst, compare(label, f"noisy LQR gradient, n = {p.n}, sigma = {sigma:.2f}", yours, expected,
                                   1e-9, hint, describe=_entry))
    passed(label, worst)
