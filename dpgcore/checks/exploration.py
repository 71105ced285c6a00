"""Checks for notebook 05: Ornstein-Uhlenbeck noise."""

from __future__ import annotations

import numpy as np

from dpgcore import noise
from dpgcore.checks._base import call, compare, passed, scalar_or_none

__all__ = ["ou_exact_step", "ar1_stationary_variance", "euler_stationary_variance"]


def ou_exact_step(student_fn, seed: int = 21) -> None:
    """Exercise 5.1: ``student_fn(x, xi, theta, sigma, dt, mu)`` is one exact OU step."""
    label = "5.1"
    rng = np.random.default_rng(seed)
    worst = 0.0
    for theta, sigma, dt, mu in [(0.15, 0.2, 1e-2, 0.0), (2.0, 0.7, 0.3, 1.5), (0.5, 1.0, 3.0, -0.4)]:
        x, xi = rng.normal(size=5), rng.normal(size=5)
        yours = call(label, student_fn, x, xi, theta, sigma, dt, mu)
        a, b = noise.OrnsteinUhlenbeck(theta, sigma, dt, mu).coefficients("exact")
        expected = mu + a * (x - mu) + b * xi
        hint = "x' = mu + (x - mu) exp(-theta dt) + sigma sqrt((1 - exp(-2 theta dt)) / (2 theta)) xi."
        if np.shape(yours) == expected.shape:
            y = np.asarray(yours, float)
            if np.allclose(y, x + theta * (mu - x) * dt + sigma * np.sqrt(dt) * xi):
                hint = "This is the Euler-Maruyama step; the exact one decays by exp(-theta dt) and has variance sigma^2 (1 - exp(-2 theta dt)) / (2 theta)."
            elif np.allclose(y, a * x + b * xi):
                hint = "Decay the distance to the mean, (x - mu), and add mu back."
            elif np.allclose(y, mu + a * (x - mu) + sigma * np.sqrt(1 - a**2) * xi):
                hint = "The noise variance is sigma^2 (1 - exp(-2 theta dt)) / (2 theta): you dropped the 1/(2 theta)."
        worst = max(worst, compare(label, f"exact OU step (theta={theta}, dt={dt})", yours, expected, 1e-12, hint,
                                   describe=lambda i: f"coordinate {i[0]}"))
    passed(label, worst)


def ar1_stationary_variance(student_fn, seed: int = 22) -> None:
    """Exercise 5.2: ``student_fn(a, b)`` is the stationary variance of x' = a x + b xi."""
    label = "5.2"
    rng = np.random.default_rng(seed)
    worst = 0.0
    for _ in range(4):
        a, b = rng.uniform(-0.99, 0.99), rng.uniform(0.1, 2.0)
        yours = call(label, student_fn, a, b)
        expected = b**2 / (1 - a**2)
        hint = "At stationarity Var x' = Var x = v, and Var(a x + b xi) = a^2 v + b^2: solve for v."
        y = scalar_or_none(yours)
        if y is not None and (abs(y - b / (1 - a)) < 1e-9 * abs(b / (1 - a)) or abs(y - b**2 / (1 - a)) < 1e-9 * b**2):
            hint = "Variances scale with squares: Var(a x) = a^2 Var x, so v = b^2 / (1 - a^2)."
        worst = max(worst, compare(label, f"stationary variance for a = {a:.3f}, b = {b:.3f}", yours, expected, 1e-12, hint))
    passed(label, worst)


def euler_stationary_variance(student_fn, seed: int = 23) -> None:
    """Exercise 5.3: ``student_fn(theta, sigma, dt)`` is the Euler chain's stationary variance."""
    label = "5.3"
    rng = np.random.default_rng(seed)
    worst = 0.0
    for _ in range(4):
        theta, sigma, dt = rng.uniform(0.1, 3.0), rng.uniform(0.1, 1.0), rng.uniform(1e-3, 0.5)
        yours = call(label, student_fn, theta, sigma, dt)
        expected = noise.OrnsteinUhlenbeck(theta, sigma, dt).euler_stationary_variance
        hint = "Euler is x' = (1 - theta dt) x + sigma sqrt(dt) xi: use Exercise 5.2 with a = 1 - theta dt, b = sigma sqrt(dt), and simplify."
        y = scalar_or_none(yours)
        if y is not None and abs(y - sigma**2 / (2 * theta)) < 1e-12:
            hint = "That is the true OU variance sigma^2 / (2 theta); the Euler chain's differs by the factor 2 / (2 - theta dt)."
        worst = max(worst, compare(label, f"Euler stationary variance (theta dt = {theta * dt:.3f})", yours, expected, 1e-12, hint))
    passed(label, worst)
