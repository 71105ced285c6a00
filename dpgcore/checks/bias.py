"""Checks for notebook 08: overestimation."""

from __future__ import annotations

import numpy as np

from dpgcore import overestimation
from dpgcore.checks._base import call, compare, passed, scalar_or_none

__all__ = ["clipped_double_estimate", "expected_max_of_two", "bias_fixed_point"]


def clipped_double_estimate(student_fn, seed: int = 41) -> None:
    """Exercise 8.1: ``student_fn(A, B)`` is min(A[a*], B[a*]) per row, a* = argmax of the row of A."""
    label = "8.1"
    rng = np.random.default_rng(seed)
    A, B = rng.normal(size=(50, 4)), rng.normal(size=(50, 4))
    yours = call(label, student_fn, A, B)
    star = np.argmax(A, axis=1)
    rows = np.arange(50)
    expected = np.minimum(A[rows, star], B[rows, star])
    hint = "Pick a* = argmax of each row of A, then take the smaller of A[a*] and B[a*]."
    if np.shape(yours) == expected.shape:
        y = np.asarray(yours, float)
        if np.allclose(y, np.minimum(A.max(1), B.max(1))):
            hint = "You took each table's own maximum; both must be evaluated at the same action a* = argmax A."
        elif np.allclose(y, B[rows, star]):
            hint = "This is the double estimator B[argmax A]; the clipped one also takes the minimum with A[a*]."
        elif np.allclose(y, np.minimum(A, B).max(1)):
            hint = "You took the max over actions of min(A, B); TD3 picks the action with A first, then clips."
    passed(label, compare(label, "clipped double estimate", yours, expected, 1e-12, hint, describe=lambda i: f"row {i[0]}"))


def expected_max_of_two(student_fn, seed: int = 42) -> None:
    """Exercise 8.2: ``student_fn(mu1, mu2, sigma1, sigma2, rho)`` is E max(X1, X2) for correlated Gaussians."""
    label = "8.2"
    rng = np.random.default_rng(seed)
    worst = 0.0
    cases = [(0.0, 0.0, 1.0, 1.0, 0.0)] + [
        (rng.normal(), rng.normal(), rng.uniform(0.2, 2), rng.uniform(0.2, 2), rng.uniform(-0.9, 0.9)) for _ in range(4)
    ]
    for mu1, mu2, s1, s2, rho in cases:
        yours = call(label, student_fn, mu1, mu2, s1, s2, rho)
        expected = overestimation.clark_max(mu1, mu2, s1, s2, rho)
        hint = "With theta = sqrt(s1^2 + s2^2 - 2 rho s1 s2) and alpha = (mu1 - mu2)/theta: mu1 Phi(alpha) + mu2 Phi(-alpha) + theta phi(alpha)."
        y = scalar_or_none(yours)
        if y is not None:
            uncorrelated = overestimation.clark_max(mu1, mu2, s1, s2, 0.0)
            if rho != 0 and abs(y - uncorrelated) < 1e-9:
                hint = "You ignored the correlation: X1 - X2 has variance s1^2 + s2^2 - 2 rho s1 s2."
            elif abs(y - max(mu1, mu2)) < 1e-12 and not (s1 == s2 and rho == 1):
                hint = "max(mu1, mu2) is the maximum of the means; the mean of the maximum is larger (Jensen)."
        worst = max(worst, compare(label, f"E max for mu = ({mu1:.2f}, {mu2:.2f}), sigma = ({s1:.2f}, {s2:.2f}), rho = {rho:.2f}",
                                   yours, expected, 1e-10, hint))
    passed(label, worst)


def bias_fixed_point(student_fn, seed: int = 43) -> None:
    """Exercise 8.3: ``student_fn(gamma, c, sigma)`` is the fixed point of b <- gamma (c sigma + b)."""
    label = "8.3"
    rng = np.random.default_rng(seed)
    worst = 0.0
    for _ in range(4):
        gamma, c, sigma = rng.uniform(0.5, 0.995), rng.uniform(0.2, 2.5), rng.uniform(0.1, 3)
        yours = call(label, student_fn, gamma, c, sigma)
        expected = overestimation.bias_fixed_point(gamma, c, sigma)
        hint = "Set b = gamma (c sigma + b) and solve for b."
        y = scalar_or_none(yours)
        if y is not None and abs(y - c * sigma / (1 - gamma)) < 1e-9 * abs(expected):
            hint = "The first bootstrap is already discounted: b = gamma c sigma / (1 - gamma), not c sigma / (1 - gamma)."
        worst = max(worst, compare(label, f"bias fixed point (gamma = {gamma:.3f})", yours, expected, 1e-12, hint))
    passed(label, worst)
