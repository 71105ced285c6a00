"""Checks for notebook 12's Exercise 12.2, over :mod:`dpgcore.rl.per`: prioritized replay's importance weights."""

from __future__ import annotations

import numpy as np

from dpgcore.checks._base import as_array, call_on_copies, compare, diagnose, exercise_check, passed
from dpgcore.rl import per

__all__ = ["priority_weights"]

# float64 sums of a few dozen terms: rounding ~1e-15; 1e-10 leaves room for another summation order
FLOAT64 = 1e-10


@exercise_check
def priority_weights(student_fn, seed: int = 122) -> None:
    """Exercise 12.2: ``student_fn(priorities, alpha, beta)`` is the normalised importance weights, ``(N,)``."""
    label = "12.2"
    rng = np.random.default_rng(seed)
    worst = 0.0
    for N, alpha, beta in ((20, 0.6, 0.4), (50, float(rng.uniform(0.2, 1)), 1.0), (7, float(rng.uniform(0.2, 1)), float(rng.uniform(0.1, 0.9)))):
        p = rng.exponential(size=N) + 1e-3
        P = p**alpha / np.sum(p**alpha)
        expected = per.importance_weights(P, N, beta)
        yours = as_array(label, f"weights, N = {N}", call_on_copies(label, student_fn, p, alpha, beta,
                                                                       names=["priorities", "alpha", "beta"]), (N,))
        w_raw = (N * P) ** (-beta)
        P1 = p / p.sum()
        hint = diagnose(yours, expected, [
            (w_raw, "Normalise so that the largest weight is 1: the weights should only ever shrink an update."),
            (w_raw / w_raw.sum(), "Normalise by the largest weight, not by the sum."),
            (w_raw / w_raw.min(), "You normalised by the smallest weight, so the weights grow an update: divide by the "
                                  "largest, so that every weight is at most 1."),
            (w_raw / w_raw.mean(), "Normalise by the largest weight, not by the mean."),
            # the raw priorities normalised or not: one mistake, since the weights are normalised by their largest
            (per.importance_weights(P1, N, beta), "You used the raw priorities where the sampling probabilities belong: "
                                                  "they use the priorities raised to alpha."),
            ((N * P) ** beta / np.max((N * P) ** beta), "Frequently drawn transitions must count less, not more: check the "
                                                        "sign of the exponent."),
            ((N * P) ** -alpha / np.max((N * P) ** -alpha), "The weights' exponent is beta; alpha shapes the sampling "
                                                            "probabilities."),
            (1 / (N * P) / np.max(1 / (N * P)), "The exponent beta is missing: the correction is (N P)^(-beta), "
                                                "annealed towards 1."),
            (P ** (-beta), "Normalise so that the largest weight is 1 (and the weights use N P, not P)."),
        ], FLOAT64)
        worst = max(worst, compare(label, f"importance weights, N = {N}, alpha = {alpha:.2f}, beta = {beta:.2f}", yours, expected,
                                   FLOAT64, hint, describe=lambda i: f"transition {i[0]}"))
    passed(label, worst)
