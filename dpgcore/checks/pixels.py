"""Checks for notebook 13's Exercises 13.1, 13.2 and 13.5, over :mod:`dpgcore.pixels`: the Gaussian KL, the reparameterised
sample and the variance of the score-function estimator with the baseline f(mu) (13.3, the ELBO, is checked in
:mod:`dpgcore.checks.rl.vae`; 13.4, the observation wrapper, in :mod:`dpgcore.checks.rl.pixel_envs`).
"""

from __future__ import annotations

import numpy as np

from dpgcore import pixels
from dpgcore.checks import _probes
from dpgcore.checks._base import call_on_copies, compare, diagnose, exercise_check, fail, passed, scalar_or_none

__all__ = ["gaussian_kl", "reparameterized_sample", "baselined_score_variance"]

# closed-form float64 sums of a few terms: agreement to ~1e-15; 1e-10 leaves room for summation order
FLOAT64 = 1e-10
# Exercise 13.5: a closed form against exact quadrature of polynomials, both float64. The reference's rounding is about
# 1e-16 / sigma relative (f(z) - f(mu) cancels f0): ~1e-14 at the smallest sigma, 0.0125; 1e-10 leaves room
EXACT_VARIANCE = 1e-10


@exercise_check
def gaussian_kl(student_fn, seed: int = 131) -> None:
    r"""Exercise 13.1: ``student_fn(mean, log_var)`` is KL(N(mean, diag exp(log_var)) || N(0, I)), summed over the last axis."""
    label = "13.1"
    rng = np.random.default_rng(seed)
    worst = 0.0
    for shape in [(3,), (6, 2), (4, 5, 7)]:
        mean = rng.normal(size=shape) * rng.uniform(0.5, 2.0)
        log_var = rng.normal(size=shape) * rng.uniform(0.5, 2.0)
        expected = np.asarray(pixels.gaussian_kl(mean.copy(), log_var.copy()))
        yours = call_on_copies(label, student_fn, mean, log_var, names=["mean", "log_var"])
        d = shape[-1]
        var = np.exp(log_var)
        if np.shape(yours) == shape:
            fail(label, f"(KL): shape {shape}, expected {expected.shape}: the KL of a diagonal Gaussian is one number per "
                        "distribution; sum the coordinates' KLs over the last axis (they are independent).")
        terms = var + mean**2 - 1.0 - log_var
        kl = lambda t: 0.5 * np.sum(t, axis=-1)  # noqa: E731
        hint = diagnose(yours, expected, [
            (np.sum(terms, axis=-1), "Yours is twice the KL: the log-densities carry a factor 1/2."),
            (0.25 * np.sum(terms, axis=-1), "Yours is half the KL: count the factor 1/2 once."),
            (0.5 * np.mean(terms, axis=-1), f"Yours is the KL divided by d = {d}: sum over the coordinates, do not average."),
            (kl(np.exp(0.5 * log_var) + mean**2 - 1.0 - log_var), "You used sigma where the variance sigma^2 = exp(log_var) belongs."),
            (kl(np.exp(2 * log_var) + mean**2 - 1.0 - 2 * log_var), "You treated log_var as log sigma: it is log sigma^2, "
                                                                    "the log of the variance."),
            (kl(var + mean**2 - 1.0 + log_var), "The sign of the log-variance term is flipped: E_q[log q] contributes -log sigma."),
            (kl(1.0 / var + mean**2 / var - 1.0 + log_var), "You computed KL(N(0, I) || q), the reverse KL; the ELBO needs "
                                                            "KL(q || N(0, I)), the expectation under q."),
            (kl(var - 1.0 - log_var), "The mean's term mu^2 is missing."),
            (kl(var + mean**2 - log_var), "The -1 is missing: it is the entropy's share, E_q[(z - mu)^2 / sigma^2] = 1 per "
                                          "coordinate, and makes the KL zero when q is the prior."),
            (kl(var + mean**2 + 1.0 - log_var), "The constant enters with a minus: -1 per coordinate, so that the KL is zero "
                                                "when q is the prior."),
            (kl(var + mean - 1.0 - log_var), "The mean enters squared: mu^2."),
            (kl(var + mean**2 - 1.0 - np.log(np.abs(log_var))), "log_var is already the log of the variance: use it as it is."),
            (-expected, "The sign is flipped: a KL is never negative."),
            (0.5 * np.sum(terms), "You summed over every axis: the batch axes stay, one KL per distribution, summed over "
                                  "the last axis only."),
        ], FLOAT64)
        worst = max(worst, compare(label, f"KL for inputs of shape {shape}", yours, expected, FLOAT64, hint,
                                   describe=lambda i: f"distribution {i}" if i else "the value"))
    at_prior = call_on_copies(label, student_fn, np.zeros(4), np.zeros(4), names=["mean", "log_var"])
    # exactly 0 in float64 for the closed form; 1e-12 absolute for another order of the same terms
    if not abs(float(np.sum(np.asarray(at_prior, np.float64)))) <= 1e-12:
        fail(label, "(KL): not zero for mean 0, log_var 0, where q is the standard normal itself.")
    passed(label, worst)


@exercise_check
def reparameterized_sample(student_fn, seed: int = 132) -> None:
    r"""Exercise 13.2: ``student_fn(mean, log_var, eps)`` is a sample of N(mean, diag exp(log_var)), differentiable in jax."""
    label = "13.2"
    rng = np.random.default_rng(seed)
    worst = 0.0
    for shape in [(5,), (8, 3)]:
        mean, log_var, eps = rng.normal(size=shape) * 2, rng.normal(size=shape), rng.normal(size=shape)
        expected = np.asarray(pixels.reparameterize(mean, log_var, eps))
        yours = call_on_copies(label, student_fn, mean, log_var, eps, names=["mean", "log_var", "eps"])
        std = np.exp(0.5 * log_var)
        hint = diagnose(yours, expected, [
            (mean + np.exp(log_var) * eps, "You scaled eps by the variance exp(log_var); scale by the standard deviation."),
            (mean + log_var * eps, "log_var is the log of the variance, not a scale: turn it into a standard deviation first."),
            (mean + np.exp(2 * log_var) * eps, "log_var is log sigma^2, not log sigma."),
            (mean + np.sqrt(np.abs(log_var)) * eps, "log_var is the log of the variance: exponentiate it before the square root."),
            (mean * np.ones_like(eps), "You returned the mean: the sample must depend on eps."),
            (std * eps, "The mean is missing: the sample is centred at mean."),
            (mean - std * eps, "The eps term has the wrong sign (a minus happens to have the same law, but the check fixes "
                               "eps, so the sample must use it as given)."),
            (mean * std + eps, "You scaled the mean instead of eps: the standard deviation multiplies eps."),
            (mean + std + eps, "The standard deviation multiplies eps, it is not added."),
            (mean + np.exp(-0.5 * log_var) * eps, "The sign in the exponent is flipped: the standard deviation is "
                                                  "exp(+log_var / 2)."),
            (log_var + std * eps, "You centred the sample at log_var: it is centred at mean."),
        ], FLOAT64, pointer="Turn log_var into a scale first (Hint 1).")
        worst = max(worst, compare(label, f"sample for inputs of shape {shape}", yours, expected, FLOAT64, hint))
    mean, log_var, eps = rng.normal(size=4), rng.normal(size=4), rng.normal(size=4)
    try:
        g_mean, g_log_var = _probes.run(student_fn, _probes.reparameterized_gradient, mean, log_var, eps)
    except Exception as err:  # numpy inside: jax cannot trace it
        fail(label, f"(gradient): jax.grad failed on your function ({type(err).__name__}). The point of the reparameterisation "
                    "is that z is differentiable in mean and log_var: use jax.numpy (jnp.exp), not numpy.")
    expected_g = 0.5 * np.exp(0.5 * log_var) * eps
    worst = max(worst, compare(label, "d z / d mean", g_mean, np.ones(4), FLOAT64))
    worst = max(worst, compare(label, "d z / d log_var", g_log_var, expected_g, FLOAT64))
    passed(label, worst)


# Exercise 13.5's cubics (f0, f1, f2, f3, sigma) before the fresh ones: near notebook 13's f = sin 3z + z^2/2 at mu = 0.4
# at section 4's smallest sigma, and two others
_CUBICS = ((1.012, 1.487, -7.388, -9.784, 0.0125), (0.3, -0.8, 2.0, 1.2, 0.7), (-2.0, 0.5, -1.5, 3.0, 1.3))


def _cubic(f0, f1, f2, f3, mu):
    """The cubic with f(mu) = f0, f'(mu) = f1, f''(mu) = f2, f'''(mu) = f3, and its derivative (jax.numpy)."""
    f = lambda z: f0 + f1 * (z - mu) + f2 / 2 * (z - mu) ** 2 + f3 / 6 * (z - mu) ** 3  # noqa: E731
    df = lambda z: f1 + f2 * (z - mu) + f3 / 2 * (z - mu) ** 2  # noqa: E731
    return f, df


def _estimator_moments(f0, f1, f2, f3, sigma, mu=0.25):
    """Exact moments of both estimators for that cubic with the baseline b = f(mu): the library's
    ``gradient_estimator_variances``, 96-node Gauss-Hermite quadrature of polynomials of degree 8 in eps at most, so
    exact up to rounding."""
    f, df = _cubic(f0, f1, f2, f3, mu)
    v = pixels.gradient_estimator_variances(f, df, mu, sigma, baseline=f0)
    return {k: np.asarray(a, np.float64) for k, a in v.items()}


def _score_variance_mistakes(sets, expected):
    """Exercise 13.5's typical wrong answers on ``sets`` (rows f0, f1, f2, f3, sigma), one entry per set."""
    f0, f1, f2, f3, sigma = sets.T
    moments = [_estimator_moments(*row) for row in sets]
    mean = np.array([m["score_mean"][0] for m in moments])
    return [
        (expected + mean**2, "You returned E[g^2], the second moment: the variance subtracts the square of the mean E g."),
        (expected + mean**2 - f1**2, "You subtracted f'(mu)^2 as the squared mean, which is E g only as sigma -> 0: for "
                                     "a cubic E g (it is d/dmu E f) has a sigma^2 term as well; square all of it."),
        (lambda: np.array([_estimator_moments(a, b, 2 * c, 6 * d, s)["score_variance"][0] for a, b, c, d, s in sets]),
         "The Taylor coefficients of the cubic are f'(mu), f''(mu)/2 and f'''(mu)/6: a factorial is missing."),
        (np.array([m["score_variance"][1] for m in moments]), "That is the variance of the d/dsigma estimate, whose "
                                                              "score is (eps^2 - 1)/sigma: the score of mu is eps/sigma."),
        (expected / sigma**2, "Your estimate carries 1/sigma^2: the score of mu is (z - mu)/sigma^2 and z - mu = sigma eps, "
                              "so one power of sigma cancels and the score is eps/sigma."),
        (expected * sigma**2, "The 1/sigma of the score eps/sigma is missing: your estimate is sigma times too small."),
        (lambda: np.array([_estimator_moments(a, b, 0.0, 0.0, s)["score_variance"][0] for a, b, _, _, s in sets]),
         "That is only the limit sigma -> 0, the linear part of f: f'' and f''' add terms in sigma^2 and sigma^4, and "
         "the exercise asks for the exact variance of the cubic."),
        (expected - 8.0 / 3.0 * f3**2 * sigma**4, "Your answer stops at sigma^2: for a cubic the variance is exact only "
                                                  "with its sigma^4 term (from f''' in E[g^2] and in (E g)^2)."),
        (expected + f3**2 * sigma**4 / 4, "The sigma^4 part of (E g)^2 is missing: square E g whole."),
        (expected - 2.5 * f1 * f3 * sigma**2, "The cross term of f'(mu) and f'''(mu) in E[g^2] counts twice (the 2ab of "
                                              "(a + b)^2)."),
    ]


@exercise_check
def baselined_score_variance(student_fn, seed: int = 135) -> None:
    r"""Exercise 13.5: ``student_fn(f0, f1, f2, f3, sigma)`` is the exact per-sample variance of the score-function
    estimate ``(f(z) - f(mu)) eps / sigma`` of d/dmu E f(mu + sigma eps), for the cubic f with f^(k)(mu) = fk."""
    label = "13.5"
    rng = np.random.default_rng(seed)
    # fresh cubics: every coefficient of either sign and of size 0.5 to 3, sigma from 0.02 to 1.5, so no constant fits
    fresh = np.column_stack([rng.uniform(-3.0, 3.0, 4),
                             *(rng.choice([-1.0, 1.0], 4) * rng.uniform(0.5, 3.0, 4) for _ in range(3)),
                             np.exp(rng.uniform(np.log(0.02), np.log(1.5), 4))])
    sets = np.concatenate([np.array(_CUBICS), fresh])
    expected = np.array([_estimator_moments(*row)["score_variance"][0] for row in sets])

    def yours_at(row):
        out = call_on_copies(label, student_fn, *(float(v) for v in row), names=["f0", "f1", "f2", "f3", "sigma"])
        value = scalar_or_none(out)
        if value is None or np.ndim(out) > 0:
            fail(label, f"(variance at f0, f1, f2, f3, sigma = {', '.join(f'{v:.4g}' for v in row)}): expected one number, "
                        f"the variance of the d/dmu estimate; got {type(out).__name__} of shape {np.shape(out)}")
        return value

    yours = np.array([yours_at(row) for row in sets])
    # the baseline takes f(mu) out of every sample: an answer that moves with f0 alone has lost it
    first = len(_CUBICS)
    shifted = sets[first].copy()
    shifted[0] += 2.5
    moved = yours_at(shifted)
    scale = max(abs(moved), abs(yours[first]), 1e-300)
    if np.isfinite(moved) and np.isfinite(yours[first]) and not abs(moved - yours[first]) <= EXACT_VARIANCE * scale:
        fail(label, f"(variance): yours changes with f0 = f(mu) alone ({yours[first]:.6g} at f0 = {sets[first][0]:.4g}, "
                    f"{moved:.6g} at f0 = {shifted[0]:.4g}, the rest unchanged). With the baseline b = f(mu) each sample is "
                    "(f(z) - f(mu)) eps / sigma, in which f(mu) cancels; a variance that grows with f(mu) (like "
                    "f(mu)^2 / sigma^2) is the estimator without the baseline, or with the baseline subtracted after "
                    "averaging, which leaves each sample's spread as it was.")
    hint = diagnose(yours, expected, _score_variance_mistakes(sets, expected), EXACT_VARIANCE,
                    pointer="Write g as a polynomial in eps first (Hint 1), then take E[g^2] and E g with the moments of "
                            "Hint 2.")
    worst = compare(label, "variance of the d/dmu estimate with b = f(mu)", yours, expected, EXACT_VARIANCE, hint,
                    describe=lambda i: "f0, f1, f2, f3, sigma = " + ", ".join(f"{v:.4g}" for v in sets[i[0]]))
    passed(label, worst)
