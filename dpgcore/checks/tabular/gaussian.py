"""Checks for notebook 02, over :mod:`dpgcore.tabular.gaussian`: the stochastic policy gradient's Gaussian pieces and
its limit as sigma -> 0.

Built like every check (:mod:`dpgcore.checks._base`): the reference first, by a route the student's
derivation does not take (autodiff, a quadrature of another kind), then the student's function on copies,
then the typical mistake named; no message states the solution's formula.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from dpgcore.checks._base import call_on_copies, compare, diagnose, exercise_check, passed

__all__ = ["gaussian_score", "gaussian_expectation", "cubic_gap_constant"]

# Closed forms against closed forms in float64: only rounding, ~1e-13 (1e-9 leaves room for other orders).
EXACT = 1e-9


@exercise_check
def gaussian_score(student_fn, seed: int = 4) -> None:
    """Exercise 2.1: ``student_fn(a, mu, sigma)`` is grad_mu log N(a; mu, sigma^2 I), shaped like ``a``."""
    label = "2.1"
    rng = np.random.default_rng(seed)
    worst = 0.0

    def log_density(mu, a, sigma):
        return jnp.sum(-0.5 * ((a - mu) / sigma) ** 2 - jnp.log(sigma) - 0.5 * jnp.log(2 * jnp.pi))

    for m, sigma in [(1, 0.3), (2, 0.05), (3, 1.7)]:
        mu = rng.normal(size=m)
        a = mu + sigma * rng.normal(size=m)
        expected = np.asarray(jax.grad(log_density)(jnp.asarray(mu), jnp.asarray(a), sigma))
        yours = call_on_copies(label, student_fn, a, mu, sigma, names=["a", "mu", "sigma"])
        hint = diagnose(yours, expected, [
            (expected * sigma, "Yours is off by a factor sigma: the exponent divides by the variance, not the "
                               "standard deviation."),
            (-expected, "The sign is flipped: you differentiated in a, or wrote mu - a; raising mu towards a "
                        "raises the density."),
            (expected * sigma**2, "You forgot to divide by the variance."),
            (expected / 2, "Off by a factor 1/2: the square's derivative brings down a 2 that cancels the 1/2."),
            (expected / sigma, "Off by a factor 1/sigma: you divided by sigma^3 instead of the variance."),
            (expected * sigma / 2, "You divided by 2 sigma: the square's derivative cancels the 1/2, and the exponent "
                                   "divides by the variance."),
            (np.sum(expected), "You summed over the components: the score has one entry per component of mu."),
            (expected - 1 / sigma, "You mixed in the derivative in sigma: the normaliser does not depend on mu."),
        ], EXACT, pointer="Differentiate the log-density in mu (Hint 1). ")
        worst = max(worst, compare(label, f"score with sigma = {sigma}", yours, expected, EXACT, hint,
                                   describe=lambda i: f"component {i[0]}"))
    passed(label, worst)


def _quadrature(f, mu, sigma, n_points, kind="e", node_scale=None):
    if kind == "e":
        x, w = np.polynomial.hermite_e.hermegauss(n_points)
        return float(np.sum(w * f(mu + (sigma if node_scale is None else node_scale) * x)))
    x, w = np.polynomial.hermite.hermgauss(n_points)
    return float(np.sum(w * f(mu + sigma * x)))


@exercise_check
def gaussian_expectation(student_fn, seed: int = 5) -> None:
    """Exercise 2.2: ``student_fn(f, mu, sigma, n_points)`` is E f(a), a ~ N(mu, sigma^2), by Gauss-Hermite."""
    label = "2.2"
    rng = np.random.default_rng(seed)
    worst = 0.0
    root = np.sqrt(2 * np.pi)
    cases = [(lambda a: np.ones_like(a), "f(a) = 1"), (lambda a: a**2, "f(a) = a^2"),
             (lambda a: a**8, "f(a) = a^8"), (np.cos, "f(a) = cos(a)")]
    # few nodes on purpose: the K-point rule is exact only to degree 2K - 1, so a fixed number of nodes shows
    for n_points in [3, 6, 20]:
        mu, sigma = rng.normal(), rng.uniform(0.3, 1.5)
        for f, name in cases:
            expected = _quadrature(f, mu, sigma, n_points) / root  # the K-point rule itself, as asked
            yours = call_on_copies(label, student_fn, f, mu, sigma, n_points, names=["f", "mu", "sigma", "n_points"])
            hint = diagnose(yours, expected, [
                (expected * root, "Your weights sum to sqrt(2 pi): normalise so that E[1] = 1."),
                (_quadrature(f, mu, sigma, n_points, kind="h"), "These are hermgauss (physicists') nodes and "
                                                                "weights, for the weight exp(-x^2): the exercise's "
                                                                "rule is for exp(-x^2 / 2)."),
                (_quadrature(f, mu, sigma, n_points, kind="h") / np.sqrt(np.pi), "These are hermgauss nodes, for "
                                                                                 "exp(-x^2): rescale the nodes too, "
                                                                                 "not only the weights."),
                (_quadrature(f, mu, sigma, n_points, node_scale=np.sqrt(sigma)) / root,
                 "You scaled the nodes by sqrt(sigma): sigma is already the standard deviation."),
                (_quadrature(f, mu, sigma, n_points, node_scale=sigma**2) / root,
                 "You scaled the nodes by the variance: scale by the standard deviation."),
                *[(_quadrature(f, mu, sigma, k) / root, f"You used {k} nodes: use the n_points argument (the check "
                                                        "passes several).") for k in (20, 10, 5) if k != n_points],
            ], 1e-9, pointer="Change variables so the Gaussian becomes the rule's weight, then normalise (Hint 2). ")
            # the same quadrature rule summed in another order: rounding only, ~1e-15
            worst = max(worst, compare(label, f"E[{name}] for mu = {mu:.3f}, sigma = {sigma:.3f}, n_points = {n_points}",
                                       yours, expected, 1e-9, hint))
    passed(label, worst)


def _random_cubic(rng, m):
    """Random ``b (m,)``, symmetric positive definite ``H (m, m)``, symmetric ``T (m, m, m)``."""
    L = rng.normal(size=(m, m))
    T = rng.normal(size=(m, m, m))
    T = sum(np.transpose(T, p) for p in [(0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0)]) / 6
    return rng.normal(size=m), L @ L.T / m + np.eye(m), T


def _cubic_gradient(b, H, T, a):
    """grad_a r for r(a) = b.a - a.H.a / 2 + T[a, a, a] (T not assumed symmetric)."""
    return b - 0.5 * (H + H.T) @ a + (np.einsum("ljk,j,k->l", T, a, a) + np.einsum("jlk,j,k->l", T, a, a)
                                      + np.einsum("jkl,j,k->l", T, a, a))


def _cubic_mean_gradient(b, H, T, mu):
    """E[grad r(mu + x)], x ~ N(0, I), by a product Gauss-Hermite rule (exact: the integrand is quadratic)."""
    x, w = np.polynomial.hermite_e.hermegauss(3)
    w = w / np.sqrt(2 * np.pi)
    m = len(mu)
    total = np.zeros(m)
    for idx in np.ndindex(*(3,) * m):
        total += np.prod(w[list(idx)]) * _cubic_gradient(b, H, T, mu + x[list(idx)])
    return total


@exercise_check
def cubic_gap_constant(student_fn, seed: int = 9) -> None:
    """Exercise 2.3: ``student_fn(b, H, T, mu)`` is C with SPG - DPG = sigma^2 C (gamma = 0, cubic reward), ``(m,)``."""
    label = "2.3"
    rng = np.random.default_rng(seed)
    worst = 0.0
    for m in [1, 2, 3]:
        b, H, T = _random_cubic(rng, m)
        mu = rng.normal(size=m)
        # reference by quadrature (not the student's Taylor route): E[grad r(mu + x)] - grad r(mu) at sigma = 1,
        # exact for a cubic reward with a 3-point Gauss-Hermite rule per dimension
        expected = _cubic_mean_gradient(b, H, T, mu) - _cubic_gradient(b, H, T, mu)
        diag = np.array([3 * T[i, i, i] for i in range(m)])
        yours = call_on_copies(label, student_fn, b, H, T, mu, names=["b", "H", "T", "mu"])
        hint = diagnose(yours, expected, [
            (2 * expected, "Twice the constant: the Taylor term of order sigma^2 carries a 1/2."),
            (expected / 3, "A third of the constant: each of the three places where a appears in the cubic term "
                           "contributes (T is symmetric)."),
            (diag, "You kept only the diagonal entries T_iii: the mixed terms T_ijj also survive the expectation."),
            (-expected, "The sign is flipped: the gap is the stochastic gradient minus the deterministic one."),
            (expected / 2, "Half the constant: the three places where a appears in the cubic term each bring one "
                           "second derivative."),
            (np.zeros(m), "Zero: that holds for a quadratic reward (Stein), but the third derivative of a cubic "
                          "does not vanish."),
            (expected - 0.5 * np.trace(H) * np.ones(m), "The quadratic part contributes nothing to the gap: its "
                                                        "gradient is linear, and a linear function's mean is its "
                                                        "value at the mean."),
        ], 1e-9, pointer="Expand E[grad r(mu + sigma x)] in sigma and keep the sigma^2 term (Hints 1 and 2). ")
        worst = max(worst, compare(label, f"gap constant C for a {m}-d cubic reward", yours, expected, 1e-9, hint,
                                   describe=lambda i: f"component {i[0]}"))
    passed(label, worst)
