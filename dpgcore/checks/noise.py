"""Checks for notebook 05, over :mod:`dpgcore.noise`: Ornstein-Uhlenbeck noise.

Every check draws its parameters afresh (so DDPG's numbers typed in as constants fail),
computes the reference first, runs the student's function on copies, and names the
usual mistakes without printing the solution's formula.
"""

from __future__ import annotations

import numpy as np

from dpgcore import noise
from dpgcore.checks._base import call_on_copies, compare, diagnose, exercise_check, passed

__all__ = ["ou_exact_step", "ar1_stationary_variance", "euler_stationary_variance", "ou_variance_after_reset"]

# float64 closed forms evaluated two ways: agreement to ~1e-15; 1e-12 leaves room for exp/sqrt rounding
CLOSED_FORM = 1e-12


def _exact_coefficients(theta, sigma, dt):
    return noise.OrnsteinUhlenbeck(theta, sigma, dt).coefficients("exact")


@exercise_check
def ou_exact_step(student_fn, seed: int = 21) -> None:
    """Exercise 5.1: ``student_fn(x, xi, theta, sigma, dt, mu)`` is one exact OU step."""
    label = "5.1"
    rng = np.random.default_rng([seed, 5, 1])
    worst = 0.0
    cases = [(0.15, 0.2, 1e-2, 0.0)] + [
        (rng.uniform(0.3, 3.0), rng.uniform(0.2, 1.5), rng.uniform(0.05, 2.0), rng.uniform(-2, 2)) for _ in range(3)
    ]
    for theta, sigma, dt, mu in cases:
        x, xi = rng.normal(size=6) + mu, rng.normal(size=6)
        a, b = _exact_coefficients(theta, sigma, dt)
        expected = mu + a * (x - mu) + b * xi  # reference first, on the originals
        yours = call_on_copies(label, student_fn, x, xi, theta, sigma, dt, mu, names=["x", "xi", "theta", "sigma", "dt", "mu"])
        a0, b0 = _exact_coefficients(*cases[0][:3])
        hint = diagnose(yours, expected, [
            (x + theta * (mu - x) * dt + sigma * np.sqrt(dt) * xi, "This is the Euler-Maruyama step, exact only as dt -> 0. "
             "The exact step solves the SDE over the whole step (section 1): both the decay factor and the noise scale "
             "change. See Hint 2."),
            (mu + a * (x - mu) + sigma * np.sqrt(dt) * xi, "The decay is right, the noise scale is Euler's: over a step of "
             "length dt the early kicks have already decayed by its end. Redo the variance of the stochastic integral (Hint 2)."),
            (x + theta * (mu - x) * dt + b * xi, "The noise scale is right, the decay is Euler's 1 - theta dt: solve the "
                                                 "drift over the whole step, it decays exponentially."),
            (a * x + b * xi, "Right only when mu = 0: the process is pulled towards mu, so decay the distance to mu, not x itself."),
            (mu + a * (x - mu) + b * np.sqrt(2 * theta) * xi, "The noise scale is too large by the factor sqrt(2 theta): "
                                                              "recompute the integral of the squared kernel over one step."),
            (mu + a * (x - mu) + b**2 * xi, "You scaled the kick by its variance: scale by the standard deviation."),
            (mu + a * (x - mu) + sigma * np.sqrt((1 - a) / (2 * theta)) * xi, "The kick's variance decays with the SQUARE "
             "of the decay factor: the integral of the squared kernel has exp(-2 theta dt)."),
            (mu + a * (x - mu) - b * xi, "A sign is flipped: the distance to mu shrinks without changing sign, and the kick "
                                         "enters with +."),
            (mu - a * (x - mu) + b * xi, "A sign is flipped: the distance to mu shrinks without changing sign, and the kick "
                                         "enters with +."),
            (mu + np.exp(theta * dt) * (x - mu) + b * xi, "The decay factor exp(-theta dt) lost its minus: it must shrink the "
                                                          "distance to mu."),
            (mu + np.exp(-theta) * (x - mu) + sigma * np.sqrt((1 - np.exp(-2 * theta)) / (2 * theta)) * xi,
             "dt is missing: the step lasts dt, so the decay and the noise are over theta dt."),
            (mu + a0 * (x - mu) + b0 * xi, "You used DDPG's theta, sigma and dt instead of the arguments."),
            (a0 * x + b0 * xi, "You used DDPG's numbers (theta 0.15, sigma 0.2, dt 0.01, mu 0) instead of the arguments."),
        ], CLOSED_FORM)
        worst = max(worst, compare(label, f"exact OU step (theta={theta:.3g}, sigma={sigma:.3g}, dt={dt:.3g}, mu={mu:.3g})",
                                   yours, expected, CLOSED_FORM, hint,
                                   describe=lambda i: f"coordinate {i[0]}"))
    passed(label, worst)


@exercise_check
def ar1_stationary_variance(student_fn, seed: int = 22) -> None:
    """Exercise 5.2: ``student_fn(a, b)`` is the stationary variance of x' = a x + b xi."""
    label = "5.2"
    rng = np.random.default_rng([seed, 5, 2])
    worst = 0.0
    # negative a too: a chain that flips sign each step has the same variance as one that does not
    for a, b in [(rng.uniform(0.1, 0.95), rng.uniform(0.1, 2.0)), (rng.uniform(-0.95, -0.1), rng.uniform(0.1, 2.0)),
                 (rng.uniform(-0.99, 0.99), rng.uniform(0.1, 2.0)), (rng.uniform(0.5, 0.99), rng.uniform(0.1, 2.0))]:
        expected = b**2 / (1 - a**2)
        yours = call_on_copies(label, student_fn, a, b, names=["a", "b"])
        squares = ("Variances scale with squares: Var(a x) is not a Var x. Write the variance of both sides of the "
                   "recursion and use that xi is independent of x.")
        hint = diagnose(yours, expected, [
            (b / (1 - a), squares),
            (b**2 / (1 - a), squares),
            (b / (1 - a**2), "The kick's variance is b^2: b is a standard deviation."),
            (b / np.sqrt(1 - a**2), "That is the stationary standard deviation; the exercise asks for the variance."),
            (b**2 / (1 + a**2), "A sign slipped when you solved for v: v must be positive and grow as |a| -> 1."),
            (b**2 / (a**2 - 1), "A sign slipped when you solved for v: v must be positive and grow as |a| -> 1."),
            (b**2 / (1 - abs(a)), squares),
            (b**2 * (1 - a**2), "You multiplied by (1 - a^2) where solving v = a^2 v + b^2 divides by it."),
            (b**2 / (1 - a) ** 2, "Var(a x) = a^2 Var x: the denominator is 1 - a^2, not the square of 1 - a."),
            (a**2 / (1 - b**2), "You swapped a and b: a is the decay, b the kick's scale."),
            (b**2, "That is the variance of one kick; the stationary variance adds up all the decayed kicks."),
        ], CLOSED_FORM)
        worst = max(worst, compare(label, f"stationary variance for a = {a:.3f}, b = {b:.3f}", yours, expected,
                                   CLOSED_FORM, hint))
    passed(label, worst)


@exercise_check
def euler_stationary_variance(student_fn, seed: int = 23) -> None:
    """Exercise 5.3: ``student_fn(theta, sigma, dt)`` is the Euler chain's stationary variance."""
    label = "5.3"
    rng = np.random.default_rng([seed, 5, 3])
    worst = 0.0
    for _ in range(4):
        theta, sigma, dt = rng.uniform(0.2, 3.0), rng.uniform(0.1, 1.0), rng.uniform(0.05, 0.6)
        expected = noise.OrnsteinUhlenbeck(theta, sigma, dt).euler_stationary_variance
        yours = call_on_copies(label, student_fn, theta, sigma, dt, names=["theta", "sigma", "dt"])
        hint = diagnose(yours, expected, [
            (sigma**2 / (2 * theta), "That is the true OU variance, the continuous-time answer; the Euler chain's differs and "
                                     "depends on dt. Read off the Euler chain's a and b first."),
            (sigma**2 / (theta * (2 + theta * dt)), "A sign slipped while simplifying 1 - a^2: expand the square and check the "
                                                    "sign of the dt^2 term."),
            (sigma**2 / (theta * dt * (2 - theta * dt)), "The Euler kick is sigma sqrt(dt) xi, not sigma xi: the variance of a "
                                                         "Brownian increment over dt is dt."),
            (sigma**2 * dt / (1 - (1 - theta) ** 2), "The Euler decay factor is 1 - theta dt: the drift acts for a time dt."),
            (sigma * np.sqrt(dt) / (1 - (1 - theta * dt) ** 2), "The kick's variance is sigma^2 dt: square its scale."),
            (sigma**2 * dt / (1 - (1 - theta * dt)), "Var(a x) = a^2 Var x: the denominator is 1 - a^2 with a = 1 - theta dt."),
            (sigma**2 / (2 * theta * (2 - theta * dt)), "A factor 2 slipped: 1 - (1 - theta dt)^2 = theta dt (2 - theta dt)."),
            (sigma**2 / (theta * (2 - theta * dt)) ** 0.5, "That is the Euler chain's stationary standard deviation; the "
                                                           "exercise asks for the variance."),
            (sigma**2 * dt / (1 - np.exp(-2 * theta * dt)), "That uses the exact decay exp(-theta dt) with Euler's kick: the "
                                                            "Euler chain decays by 1 - theta dt."),
        ], CLOSED_FORM)
        worst = max(worst, compare(label, f"Euler stationary variance (theta = {theta:.3f}, sigma = {sigma:.3f}, dt = {dt:.3f})",
                                   yours, expected, CLOSED_FORM, hint))
    passed(label, worst)


@exercise_check
def ou_variance_after_reset(student_fn, seed: int = 24) -> None:
    """Exercise 5.4: ``student_fn(theta, sigma, dt, k)`` is Var x_k of the exact OU chain started at x_0 = 0."""
    label = "5.4"
    rng = np.random.default_rng([seed, 5, 4])
    worst = 0.0
    cases = []
    for _ in range(4):
        theta, dt = rng.uniform(0.1, 2.0), rng.uniform(1e-3, 0.5)
        # k >= 3 where the variance still grows (2 theta k dt in 0.2..3): a step more or less shows, and k = 2,
        # where the mean's rate at k equals the variance's at k - 1, is avoided
        cases.append((theta, rng.uniform(0.1, 1.0), dt, max(3, int(rng.uniform(0.2, 3.0) / (2 * theta * dt)))))
    cases.append((rng.uniform(0.1, 2.0), rng.uniform(0.1, 1.0), rng.uniform(1e-3, 0.5), 1))  # one step: one kick
    for theta, sigma, dt, k in cases:
        a, b = _exact_coefficients(theta, sigma, dt)
        expected = b**2 * (1 - a ** (2 * k)) / (1 - a**2)  # geometric sum of k decayed kicks
        yours = call_on_copies(label, student_fn, theta, sigma, dt, k, names=["theta", "sigma", "dt", "k"])
        stationary = sigma**2 / (2 * theta)
        off_by_one = "Off by one step: x_1 already holds one kick, so after k steps there are k of them."
        euler_a = 1 - theta * dt
        hint = diagnose(yours, expected, [
            (stationary, "That is the stationary variance, reached only as k -> infinity; after a reset the variance starts at 0."),
            (stationary * (1 - np.exp(-2 * theta * (k - 1) * dt)), off_by_one),
            (stationary * (1 - np.exp(-2 * theta * (k + 1) * dt)), off_by_one),
            (stationary * (1 - np.exp(-theta * k * dt)), "The variance decays with the SQUARE of the decay factor; the rate "
                                                         "you used is the mean's."),
            (sigma**2 * dt * (1 - euler_a ** (2 * k)) / (1 - euler_a**2), "That is the Euler chain's variance; the exercise is "
                                                                          "about the exact chain of Exercise 5.1."),
            (stationary * np.exp(-2 * theta * k * dt), "You kept the decayed part: the variance after a reset is what the "
                                                       "kicks have built up, the stationary variance minus it."),
            (stationary * (1 + np.exp(-2 * theta * k * dt)), "A sign slipped: the variance starts at 0 and grows towards the "
                                                             "stationary value."),
            (stationary * (1 - np.exp(-2 * theta * k)), "dt is missing: k steps last k dt."),
            (sigma**2 * (1 - np.exp(-2 * theta * k * dt)), "The stationary variance is sigma^2 / (2 theta): the factor "
                                                           "1/(2 theta) is missing."),
            (k * b**2, "You added k kicks without decaying the earlier ones: kick j has decayed by a^(k - j) at step k."),
            (np.sqrt(stationary * (1 - np.exp(-2 * theta * k * dt))), "That is the standard deviation; the exercise asks "
                                                                      "for the variance."),
        ], CLOSED_FORM)
        worst = max(worst, compare(label, f"variance {k} steps after a reset (theta = {theta:.3f}, sigma = {sigma:.3f}, dt = {dt:.3g})",
                                   yours, expected, CLOSED_FORM, hint))
    passed(label, worst)
