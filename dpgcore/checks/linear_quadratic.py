"""Checks for notebook 04: the LQR gradient as a DPG."""

from __future__ import annotations

import numpy as np

from dpgcore import lqr
from dpgcore.checks._base import call, compare, passed

__all__ = ["lyapunov_fixed_point", "lqr_gradient", "natural_gradient_step"]


def _problems(prob, seed):
    rng = np.random.default_rng(seed)
    problems = [] if prob is None else [prob]
    problems += [lqr.random_lqr(seed=int(rng.integers(1 << 30)), n=n, m=m, gamma=g) for n, m, g in [(2, 1, 0.9), (5, 3, 0.97)]]
    out = []
    for p in problems:
        K_star = np.asarray(lqr.optimal_gain(p))
        direction = rng.normal(size=K_star.shape)
        scale = 0.3
        while lqr.spectral_radius(p, K_star + scale * direction) >= 0.9:
            scale /= 2
        out.append((p, K_star + scale * direction))
    return out


def _entry(index):
    return f"entry {index}"


def lyapunov_fixed_point(student_fn, prob=None, seed: int = 11) -> None:
    """Exercise 4.1: ``student_fn(F, M, gamma, n_iter)`` iterates X <- M + gamma F X F^T from X = M."""
    label = "4.1"
    worst = 0.0
    for p, K in _problems(prob, seed):
        F = p.A - p.B @ K
        M = p.Q + K.T @ p.R @ K
        yours = call(label, student_fn, F.T, M, p.gamma, 2000)
        expected = np.asarray(lqr.value_matrix(p, K))
        hint = "Iterate X <- M + gamma F X F^T (F is the first argument), starting from X = M, n_iter times."
        if np.shape(yours) == expected.shape:
            y = np.asarray(yours, float)
            if np.allclose(y, np.asarray(lqr.lyapunov(F, M, p.gamma))):
                hint = "You iterated with F^T X F instead of F X F^T: mind which side the transpose sits on."
            elif np.allclose(y, np.asarray(lqr.lyapunov(F.T, M, 1.0 if p.gamma < 1 else p.gamma)), rtol=1e-6):
                hint = "The discount is missing: X <- M + gamma F X F^T."
        # the contraction has rate rho(sqrt(gamma) F)^2 <= 0.81: 2000 iterations reach float64 rounding
        worst = max(worst, compare(label, f"Lyapunov solution, n = {p.n}", yours, expected, 1e-9, hint, describe=_entry))
    passed(label, worst)


def lqr_gradient(student_fn, prob=None, seed: int = 12) -> None:
    """Exercise 4.2: ``student_fn(A, B, R, gamma, K, P, Sigma)`` is grad_K C, ``(m, n)``."""
    label = "4.2"
    worst = 0.0
    for p, K in _problems(prob, seed):
        P = np.asarray(lqr.value_matrix(p, K))
        S = np.asarray(lqr.state_second_moment(p, K))
        yours = call(label, student_fn, p.A, p.B, p.R, p.gamma, K, P, S)
        expected = np.asarray(lqr.cost_gradient(p, K))
        E = (p.R + p.gamma * p.B.T @ P @ p.B) @ K - p.gamma * p.B.T @ P @ p.A
        hint = "grad_K C = 2 ((R + gamma B^T P B) K - gamma B^T P A) Sigma_K."
        if np.shape(yours) == expected.shape:
            y = np.asarray(yours, float)
            if np.allclose(y, E @ S):
                hint = "Off by a factor 2: both grad_u Q = 2 R u + 2 gamma B^T P (Ax + Bu) terms carry a 2."
            elif np.allclose(y, 2 * E):
                hint = "This is the natural gradient; multiply by Sigma_K = E_rho[x x^T] on the right."
            elif np.allclose(y, -2 * E @ S):
                hint = "The sign is flipped: grad_K mu = -x^T and grad_u Q = -2 E_K x give +2 E_K Sigma_K."
            elif np.allclose(y, 2 * ((p.R + p.B.T @ P @ p.B) @ K - p.B.T @ P @ p.A) @ S):
                hint = "The discount is missing: gamma multiplies both B^T P B and B^T P A."
        worst = max(worst, compare(label, f"LQR gradient, n = {p.n}, m = {p.m}", yours, expected, 1e-9, hint, describe=_entry))
    passed(label, worst)


def natural_gradient_step(student_fn, prob=None, seed: int = 13) -> None:
    """Exercise 4.3: ``student_fn(A, B, R, gamma, K, P, step)`` is K - step * grad C Sigma_K^{-1}."""
    label = "4.3"
    worst = 0.0
    for p, K in _problems(prob, seed):
        P = np.asarray(lqr.value_matrix(p, K))
        yours = call(label, student_fn, p.A, p.B, p.R, p.gamma, K, P, 0.05)
        expected = K - 0.05 * np.asarray(lqr.natural_gradient(p, K))
        hint = "The natural gradient is grad C Sigma_K^{-1} = 2 ((R + gamma B^T P B) K - gamma B^T P A): no Sigma_K needed."
        if np.shape(yours) == expected.shape and np.allclose(np.asarray(yours, float), K + 0.05 * np.asarray(lqr.natural_gradient(p, K))):
            hint = "You stepped uphill: the cost is minimised, so subtract the step."
        worst = max(worst, compare(label, f"natural-gradient step, n = {p.n}", yours, expected, 1e-9, hint, describe=_entry))
    passed(label, worst)
