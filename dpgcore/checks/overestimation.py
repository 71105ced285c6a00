"""Checks for notebook 08, over :mod:`dpgcore.overestimation`: the bias of maxima of noisy estimates.

References first, on copies; shapes, gamma and the number of actions drawn afresh; the
usual mistakes named, the solution's formula never printed.
"""

from __future__ import annotations

import numpy as np
from scipy.special import ndtr

from dpgcore import overestimation
from dpgcore.checks._base import call_on_copies, compare, diagnose, exercise_check, explain_error, passed

__all__ = ["clipped_double_estimate", "expected_max_of_two", "bias_fixed_point", "clipped_double_bias", "first_order_overestimate"]

# float64, the same few operations on both sides: ~1e-16; 1e-12 for another order of operations
FLOAT64 = 1e-12
# expected_max is quadrature to ~1e-12 (its docstring says 1e-10 at worst)
QUADRATURE = 1e-9


# an IndexError inside Exercise 8.1: most often the tables indexed [action, row]
_table_index_error = explain_error(IndexError, "the tables are (rows, actions), and an action index was used as a row or a row "
                                   "index as an action. Pair each row with its own a*: A[np.arange(n), a_star], not "
                                   "A[a_star, ...].")


@exercise_check
def clipped_double_estimate(student_fn, seed: int = 41) -> None:
    """Exercise 8.1: ``student_fn(A, B)`` is min(A[a*], B[a*]) per row, a* = argmax of the row of A."""
    label = "8.1"
    rng = np.random.default_rng([seed, 8, 1])
    worst = 0.0
    for n, K in [(50, 4), (int(rng.integers(6, 12)), int(rng.integers(13, 20)))]:  # n != K: an axis mix-up shows
        A, B = rng.normal(size=(n, K)), rng.normal(size=(n, K))
        star, rows = np.argmax(A, axis=1), np.arange(n)
        expected = np.minimum(A[rows, star], B[rows, star])
        yours = call_on_copies(label, student_fn, A, B, names=["A", "B"], explain=_table_index_error)
        b_star = np.argmax(B, axis=1)
        hint = diagnose(yours, expected, [
            (np.minimum(A.max(1), B.max(1)), "You took each table's own maximum; both tables must be evaluated at the same "
                                             "action, the one A picks."),
            (B[rows, star], "That is the double estimator (van Hasselt's); the clipped one is more pessimistic still."),
            (np.minimum(A, B).max(1), "You maximised the element-wise minimum; TD3 lets A choose the action first, then "
                                      "clips the value there."),
            (A.max(1), "That is the single estimator max A, which overestimates; B must enter too."),
            (np.minimum(A[rows, b_star], B[rows, b_star]), "You let B choose the action; in this exercise A chooses (TD3: "
                                                           "the actor follows the first critic)."),
            (np.maximum(A[rows, star], B[rows, star]), "You took the larger of the two values at a*: the clipped estimate "
                                                       "keeps the smaller."),
            (np.minimum(A, B).min(1), "You minimised over the actions too: A picks the action by its maximum, the "
                                      "minimum is only between the two tables there."),
            (lambda: np.minimum(A.max(0), B.max(0)), "Your result has one entry per action: reduce along the actions axis "
                                                     "(axis 1), one result per row."),
            (lambda: np.minimum(A[star, rows], B[star, rows]), "You indexed [a*, row]: the tables are (rows, actions), so "
                                                               "index [row, a*]."),
            (lambda: np.minimum(A[:, star], B[:, star]), "You indexed every row with every a* (A[:, a_star] is n x n): "
                                                         "pair each row with its own a*, A[np.arange(n), a_star]."),
            ((A[rows, star] + B[rows, star]) / 2, "You averaged A and B at a*: the clipped estimate keeps the smaller."),
        ], FLOAT64)
        worst = max(worst, compare(label, f"clipped double estimate ({n} rows, {K} actions)", yours, expected, FLOAT64,
                                   hint, describe=lambda i: f"row {i[0]}"))
    passed(label, worst)


@exercise_check
def expected_max_of_two(student_fn, seed: int = 42) -> None:
    """Exercise 8.2: ``student_fn(mu1, mu2, sigma1, sigma2, rho)`` is E max(X1, X2) for correlated Gaussians."""
    label = "8.2"
    rng = np.random.default_rng([seed, 8, 2])
    worst = 0.0
    cases = [(0.0, 0.0, 1.0, 1.0, 0.0)] + [
        (rng.normal(), rng.normal(), rng.uniform(0.2, 2), rng.uniform(0.2, 2), rng.uniform(-0.9, 0.9)) for _ in range(4)
    ]
    for mu1, mu2, s1, s2, rho in cases:
        expected = overestimation.clark_max(mu1, mu2, s1, s2, rho)
        yours = call_on_copies(label, student_fn, mu1, mu2, s1, s2, rho, names=["mu1", "mu2", "sigma1", "sigma2", "rho"])
        theta2 = s1**2 + s2**2 - 2 * rho * s1 * s2
        alpha = (mu1 - mu2) / np.sqrt(theta2)
        phi = np.exp(-alpha**2 / 2) / np.sqrt(2 * np.pi)
        hint = diagnose(yours, expected, [
            (overestimation.clark_max(mu1, mu2, s1, s2, 0.0), "You ignored the correlation: it changes the spread of X1 - X2."),
            (overestimation.clark_max(mu1, mu2, s1, s2, -rho), "The correlation enters the variance of the DIFFERENCE X1 - X2 "
                                                              "with a minus sign: positive correlation shrinks it."),
            (lambda: overestimation.clark_max(mu1, mu2, s1, s2, rho / 2), "The cross term of Var(X1 - X2) is 2 rho sigma1 "
                                                                          "sigma2: you kept half of it."),
            (max(mu1, mu2), "max(mu1, mu2) is the maximum of the means; the mean of the maximum is larger (Jensen)."),
            (mu2 + (mu1 - mu2) * ndtr(alpha) + theta2 * phi, "You used the variance of X1 - X2 where its standard deviation "
                                                              "belongs."),
            (mu2 + (mu1 - mu2) * ndtr(alpha) + np.sqrt(theta2) * phi * np.sqrt(2 * np.pi), "The standard normal density has a "
                                                                                           "normalising constant: check phi(0)."),
            (mu2 + (mu1 - mu2) * ndtr(alpha) - np.sqrt(theta2) * phi, "The density term enters with a plus: the maximum lies "
                                                                      "above both branches."),
            (mu1 + (mu1 - mu2) * ndtr(alpha) + np.sqrt(theta2) * phi, "The base is the mean of the other variable: with "
                                                                      "Phi(alpha) weighting mu1 - mu2, it is mu2."),
            (lambda: mu2 + (mu1 - mu2) * ndtr((mu1 - mu2) / theta2) + np.sqrt(theta2) * np.exp(-((mu1 - mu2) / theta2) ** 2 / 2)
             / np.sqrt(2 * np.pi), "Standardise by the standard deviation of X1 - X2, not its variance."),
            (lambda: mu2 + (mu1 - mu2) * ndtr(-alpha) + np.sqrt(theta2) * phi, "The sign of alpha is flipped in Phi: X1 wins "
                                                                               "more often when mu1 - mu2 is larger."),
            (lambda: mu2 + (mu1 - mu2) * ndtr(alpha) + np.sqrt(s1**2 + s2**2 + 2 * rho * s1 * s2) * np.exp(
                -((mu1 - mu2) ** 2 / (s1**2 + s2**2 + 2 * rho * s1 * s2)) / 2) / np.sqrt(2 * np.pi),
             "The correlation enters the variance of the DIFFERENCE X1 - X2 with a minus sign: positive correlation shrinks it."),
        ], 1e-10)
        worst = max(worst, compare(label, f"E max for mu = ({mu1:.2f}, {mu2:.2f}), sigma = ({s1:.2f}, {s2:.2f}), rho = {rho:.2f}",
                                   yours, expected, 1e-10, hint))
    passed(label, worst)


@exercise_check
def bias_fixed_point(student_fn, seed: int = 43) -> None:
    """Exercise 8.3: ``student_fn(gamma, c, sigma)`` is the fixed point of b <- gamma (c sigma + b)."""
    label = "8.3"
    rng = np.random.default_rng([seed, 8, 3])
    worst = 0.0
    for _ in range(4):
        gamma, c, sigma = rng.uniform(0.5, 0.995), rng.uniform(0.2, 2.5), rng.uniform(0.1, 3)
        expected = overestimation.bias_fixed_point(gamma, c, sigma)
        yours = call_on_copies(label, student_fn, gamma, c, sigma, names=["gamma", "c", "sigma"])
        hint = diagnose(yours, expected, [
            (c * sigma / (1 - gamma), "The first bootstrap is already discounted: the bias added at each step enters the "
                                      "target times gamma."),
            (gamma * c * sigma, "That is the bias after ONE bootstrap from an unbiased start; the fixed point keeps iterating."),
            (gamma * c * sigma / (1 + gamma), "A sign slipped while collecting the b terms on one side."),
            (-gamma * c * sigma / (1 - gamma), "A sign slipped while collecting the b terms on one side."),
            (gamma * c * sigma / (gamma - 1), "A sign slipped while collecting the b terms on one side."),
            (gamma * c * sigma * (1 - gamma), "You multiplied by (1 - gamma) where the fixed point divides by it."),
            (gamma * c / (1 - gamma), "sigma is missing: the bias added per step is c sigma."),
            (gamma * sigma / (1 - gamma), "c is missing: the bias added per step is c sigma."),
            (gamma * c * sigma / (1 - gamma) ** 2, "You divided by (1 - gamma) twice: the geometric series is summed once."),
            (gamma * c * sigma**2 / (1 - gamma), "The bias per step is c sigma, linear in sigma, not in its square."),
            (0.9 * c * sigma / (1 - 0.9), "You typed in a gamma from the notebook: use the argument gamma."),
            (0.99 * c * sigma / (1 - 0.99), "You typed in a gamma from the notebook: use the argument gamma."),
        ], FLOAT64)
        worst = max(worst, compare(label, f"bias fixed point (gamma = {gamma:.3f}, c = {c:.3f}, sigma = {sigma:.3f})",
                                   yours, expected, FLOAT64, hint))
    passed(label, worst)


@exercise_check
def clipped_double_bias(student_fn, seed: int = 44) -> None:
    """Exercise 8.4: ``student_fn(K, sigma)`` is the bias of min(A[a*], B[a*]) for K equal true values, i.i.d. N(0, sigma^2) errors.

    The reference is the closed form sigma (e_K - e_{K+1}) from :func:`dpgcore.overestimation.estimator_biases`.
    """
    label = "8.4"
    rng = np.random.default_rng([seed, 8, 4])
    worst = 0.0
    for K, sigma in [(3, 1.0),  # K = 2 would make e_{K-1} = e_1 = 0 look like the single estimator
                      (int(rng.integers(3, 9)), float(rng.uniform(0.3, 3.0))), (int(rng.integers(10, 40)), float(rng.uniform(0.3, 3.0)))]:
        expected = overestimation.estimator_biases(K, sigma).clipped_double
        e = {k: overestimation.expected_max(k) for k in (K - 1, K, K + 1, 2 * K)}
        yours = call_on_copies(label, student_fn, K, sigma, names=["K", "sigma"])
        e[K + 2] = overestimation.expected_max(K + 2)
        hint = diagnose(yours, expected, [
            (-expected, "The sign is flipped: a minimum of two estimates errs low, so the bias is negative."),
            (sigma * e[K], "That is the single estimator's bias, max A; the minimum with the independent B[a*] changes it."),
            (-sigma * e[K], "That is (up to sign) the single estimator's bias, max A; the minimum with the independent B[a*] "
                            "changes it."),
            (0.0, "Zero is the double estimator's bias (B[a*] alone); the minimum with A[a*] is lower."),
            (e[K] - e[K + 1], "You dropped sigma: the errors are N(0, sigma^2), and every maximum scales with sigma."),
            (sigma**2 * (e[K] - e[K + 1]), "Every maximum scales with sigma, the standard deviation, not the variance."),
            (sigma * (e[K] - e[2 * K]), "Count the variables again: A[a*] is a maximum of K, and B[a*] is one more, "
                                        "independent of them."),
            (lambda: sigma * (e[K - 1] - e[K]), "Count the variables again: A[a*] is a maximum of K, and B[a*] is one more, "
                                                "independent of them."),
            (sigma * (e[K + 1] - e[K + 2]), "Count the variables again: A[a*] is a maximum of K, and B[a*] is one more, "
                                            "independent of them."),
            (-sigma * e[K + 1], "You took minus the maximum of K + 1: the bias of the minimum is e_K minus that maximum, "
                                "not its negative."),
            (sigma * (e[K] - e[K + 1]) / 2, "Off by a factor 2: the identity min(a, b) = a + b - max(a, b) has no 1/2."),
        ], QUADRATURE)
        worst = max(worst, compare(label, f"clipped double bias (K = {K}, sigma = {sigma:.3f})", yours, expected, QUADRATURE,
                                   hint))
    passed(label, worst)


@exercise_check
def first_order_overestimate(student_fn, seed: int = 45) -> None:
    """Exercise 8.5: ``student_fn(alpha, amplitude, frequencies, d)`` is the first-order value overestimate of one step.

    The reference is ``alpha`` times the d-weighted mean over states of E|grad_a eps|^2 over uniform phases
    (:func:`dpgcore.overestimation.expected_squared_field_gradient`); sizes, alpha, the amplitude and d are drawn afresh,
    with the numbers of states, features and action components all different so that an axis mix-up shows.
    """
    label = "8.5"
    rng = np.random.default_rng([seed, 8, 5])
    worst = 0.0
    # fresh sizes first, where every typical mistake gives a different multiple (F/2, F/m, F and 2 differ);
    # the notebook's sizes (5 states, 3 features, 2 action components) last
    sizes = [(int(rng.integers(6, 9)), 5, 3), (int(rng.integers(8, 11)), 3, 7), (5, 3, 2)]
    for n, F, m in sizes:
        alpha, amplitude = float(rng.uniform(1e-3, 0.5)), float(rng.uniform(1.3, 3.0) if n != 5 else rng.uniform(0.2, 0.8))
        frequencies, d = rng.normal(size=(n, F, m)) / rng.uniform(0.5, 2.0), rng.dirichlet(np.ones(n))
        per_state = np.asarray(overestimation.expected_squared_field_gradient(amplitude, frequencies))
        expected = alpha * float(d @ per_state)
        yours = call_on_copies(label, student_fn, alpha, amplitude, frequencies, d, names=("alpha", "amplitude", "frequencies", "d"))
        squared = (frequencies**2).sum(2)  # (n, F): |omega_{s,f}|^2
        A2 = amplitude**2
        mistakes = [
            (-expected, "The sign is flipped: following the error's slope raises the critic's estimate, so the overestimate is positive."),
            (2 * expected, "Yours is twice the answer: over a uniform phase a squared sine does not average to 1."),
            (F * expected, "Yours is F times the answer: the field carries a normalisation over its F features, and the squared sine averages below 1."),
            (F / 2 * expected, "Yours is F/2 times the answer: you left out the field's normalisation over its F features."),
            (alpha * amplitude * float(d @ squared.mean(1)), "The amplitude enters squared: the overestimate is quadratic in the error's size."),
            (alpha * A2 * float(d @ np.sqrt(squared).mean(1)), "You averaged the length of each frequency; the slope enters squared, so its squared length does."),
            (alpha * A2 / F * float(d @ (frequencies.sum(1) ** 2).sum(1)), "You kept the products of different features: with independent phases they average to zero."),
            (alpha * A2 * float(d @ (frequencies**2).sum(1).mean(1)), "Axis mix-up: sum the squares over the action components (last axis) and average over the features (axis 1)."),
            (alpha * float(per_state.mean()), "You averaged the states uniformly; the states enter with the visitation weights d."),
            (alpha * float(per_state.sum()), "You summed the states without weights; the states enter with the visitation weights d."),
            (expected / alpha, "Multiply by the step size: the overestimate is first order in alpha."),
            (alpha * expected, "The overestimate is first order in alpha, not second."),
        ]
        mistakes += [
            (alpha * A2 * d * squared.mean(1) / 2, "Yours has one entry per state: the overestimate is one number, the "
                                                   "states weighted by d and summed."),
            (alpha * d * per_state, "Yours has one entry per state: the overestimate is one number, the states weighted by "
                                    "d and summed."),
            (alpha * A2 * d * squared.mean(1), "Yours has one entry per state: the overestimate is one number, the states "
                                               "weighted by d and summed."),
        ]
        hint = diagnose(yours, expected, mistakes, FLOAT64)
        worst = max(worst, compare(label, f"first-order overestimate ({n} states, {F} features, {m} action components, "
                                          f"alpha = {alpha:.3g}, amplitude = {amplitude:.3g})", yours, expected, FLOAT64, hint))
    passed(label, worst)
