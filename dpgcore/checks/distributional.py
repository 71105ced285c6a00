"""Checks for notebook 11 (the distributional critic), over :mod:`dpgcore.distributional`: the categorical projection,
the Cramér distance, the closed support and the grid's variance bound; and notebook 12's Exercise 12.3, D4PG's projected n-step target.
"""

from __future__ import annotations

import numpy as np

from dpgcore import distributional, tabular
from dpgcore.checks._base import (
    SEE_HINTS,
    as_array,
    call_on_copies,
    compare,
    diagnose,
    exercise_check,
    explain_error,
    fail,
    passed,
)

__all__ = ["categorical_projection", "cramer_distance", "closed_support", "variance_bound", "nstep_distribution_target"]

# float64 sums of a few dozen terms: rounding ~1e-15; 1e-10 leaves room for another summation order
FLOAT64 = 1e-10


def _projection_cases(rng):
    """(name, atoms, probs, support): the notebook's kinds of targets, on supports that vary."""
    cases = []
    z = np.asarray(distributional.categorical_support(0.0, 100.0, 51))
    cases.append(("terminal targets r = 0 on [0, 100]", np.zeros(4), np.full(4, 0.25), z))
    g = rng.uniform(0.9, 0.99)
    cases.append((f"r + gamma z on [0, 100], gamma = {g:.3f}", 1.0 + g * z, rng.dirichlet(np.ones(51)), z))
    lo, hi = rng.uniform(-20, -5), rng.uniform(5, 30)
    K = int(rng.integers(7, 31))
    z2 = np.asarray(distributional.categorical_support(lo, hi, K))
    cases.append((f"atoms exactly on the grid of [{lo:.2f}, {hi:.2f}], K = {K}", z2[rng.integers(0, K, 9)], rng.dirichlet(np.ones(9)), z2))
    cases.append((f"atoms outside [{lo:.2f}, {hi:.2f}]", np.array([lo - 3.0, hi + 7.0, 0.5 * (lo + hi)]), np.array([0.3, 0.5, 0.2]), z2))
    cases.append((f"random atoms in [{lo:.2f}, {hi:.2f}]", rng.uniform(lo, hi, 25), rng.dirichlet(np.ones(25)), z2))
    return cases


def _projection_variant(atoms, probs, support, clip=True, spacing=None, floor_ceil=False, swap=False, nearest=False,
                        lower_only=False):
    """A categorical projection as a student writes it, with a switch for each typical mistake (all off: right)."""
    K = len(support)
    dz = (support[-1] - support[0]) / (K - 1 if spacing is None else spacing)
    x = np.clip(atoms, support[0], support[-1]) if clip else atoms
    b = (x - support[0]) / dz
    out = np.zeros(K)
    for bj, pj in zip(b, probs):
        if not clip and (bj < -1e-12 or bj > K - 1 + 1e-12):
            continue  # an atom outside the support, dropped
        bj = min(max(bj, 0.0), K - 1)
        lo, up = int(np.floor(bj)), int(np.ceil(bj))
        if nearest:
            out[int(np.round(bj))] += pj
        elif lower_only:
            out[lo] += pj
        elif floor_ceil:  # C51's floor/ceil form: an atom on a grid point gets weight 0 twice
            out[lo] += pj * ((up - bj) if not swap else (bj - lo))
            out[up] += pj * ((bj - lo) if not swap else (up - bj))
        else:
            frac = bj - lo
            out[lo] += pj * ((1 - frac) if not swap else frac)
            if up != lo or swap:
                out[min(lo + 1, K - 1)] += pj * (frac if not swap else (1 - frac))
    return out


def _projection_pointer(yours, atoms, probs, support):
    """Which of the projection's two properties (mass kept; inside the support, mean kept) yours breaks."""
    mass = float(np.sum(yours)) if np.all(np.isfinite(yours)) else float("nan")
    if not abs(mass - 1.0) <= 1e-9:
        return f"Your projection's probabilities sum to {mass:.6g}; a projection must keep all the mass."
    mean = float(probs @ atoms)
    if np.all((atoms >= support[0]) & (atoms <= support[-1])) and abs(float(yours @ support) - mean) > 1e-9 * max(1.0, abs(mean)):
        return "The mass is right but the mean moved: each atom's mass is split so that the mean stays where it was."
    return "A projection keeps all the mass and, inside the support, the mean."


# an IndexError inside a categorical projection
_projection_error = explain_error(IndexError, "an atom's index ran past the support's ends. An atom at v_max (or moved there) "
                                  "has no upper neighbour: give it all its mass, or cap the upper index at K - 1. Otherwise "
                                  "the atom spacing is off (K atoms are K - 1 gaps apart) or an atom outside [v_min, v_max] "
                                  "was not moved to the nearest end first.")


@exercise_check
def categorical_projection(student_fn, seed: int = 111) -> None:
    """Exercise 11.1: ``student_fn(atoms, probs, support)`` projects a categorical onto the support, ``(K,)``."""
    label = "11.1"
    rng = np.random.default_rng(seed)
    worst = 0.0
    for name, atoms, probs, support in _projection_cases(rng):
        expected = np.asarray(distributional.categorical_projection(atoms, probs, support))
        yours = as_array(label, f"projection, {name}", call_on_copies(label, student_fn, atoms, probs, support,
                                                                          names=["atoms", "probs", "support"],
                                                                          explain=_projection_error), support.shape)
        K = len(support)
        v = lambda **switches: (lambda: _projection_variant(atoms, probs, support, **switches))  # noqa: E731
        hat = lambda x, p, dz: p @ np.maximum(0.0, 1.0 - np.abs(x[:, None] - support[None, :]) / dz)  # noqa: E731
        width = support[-1] - support[0]
        hint = diagnose(yours, expected, [
            (lambda: hat(atoms, probs, width / (K - 1)), "Your projection loses the mass of atoms outside the support: move "
                                                         "them to the nearest end first."),
            (lambda: hat(np.clip(atoms, support[0], support[-1]), probs, width / K),
             f"You divided the support's width by K = {K}: K atoms are K - 1 gaps apart."),
            (lambda: hat(np.clip(atoms, support[0], support[-1]), np.ones_like(probs), width / (K - 1)),
             "You gave every atom the mass 1: weight each atom by its probability probs[j]."),
            (v(floor_ceil=True), "Your projection loses exactly the mass of the atoms that land on a support point: with a "
                                 "lower and an upper neighbour found by floor and ceil, both get weight 0 when they coincide."),
            (v(clip=False), "Your projection loses the mass of atoms outside the support: move them to the nearest end first."),
            (v(nearest=True), "The mass is right but the mean moved: rounding each atom to its nearest support point does "
                              "that. Split each atom between its two neighbours so that the mean stays where it was."),
            (v(lower_only=True), "You gave each atom's whole mass to its lower neighbour: split it between the two neighbours "
                                 "so that the mean stays where it was."),
            (v(swap=True), "The two neighbours' shares are swapped: the nearer support point gets the larger share."),
            (v(swap=True, floor_ceil=True), "The two neighbours' shares are swapped: the nearer support point gets the "
                                            "larger share."),
            (v(spacing=K), f"You divided the support's width by K = {K}: K atoms are K - 1 gaps apart."),
            (v(spacing=K, floor_ceil=True), f"You divided the support's width by K = {K}: K atoms are K - 1 gaps apart "
                                            "(and floor/ceil drops atoms that land on a support point)."),
        ], FLOAT64, pointer=_projection_pointer(yours, atoms, probs, support))
        worst = max(worst, compare(label, f"projection, {name}", yours, expected, FLOAT64, hint,
                                   describe=lambda i, s=support: f"support atom {i[0]} (z = {s[i[0]]:.4g})"))
    passed(label, worst)


@exercise_check
def cramer_distance(student_fn, seed: int = 112) -> None:
    """Exercise 11.2: ``student_fn(support, p, q)`` is the Cramér (l2) distance of two distributions on ``support``."""
    label = "11.2"
    rng = np.random.default_rng(seed)
    worst = 0.0
    for trial in range(4):
        lo = rng.uniform(-10, 0)
        K = int(rng.integers(5, 40))
        z = np.asarray(distributional.categorical_support(lo, lo + rng.uniform(1, 50), K))
        p, q = rng.dirichlet(np.ones(K)), rng.dirichlet(np.ones(K))
        if trial == 0:
            q = p.copy()
        expected = float(distributional.cramer_distance(z, p, z, q))
        yours = call_on_copies(label, student_fn, z, p, q, names=["support", "p", "q"])
        try:
            y = float(np.asarray(yours, dtype=np.float64))
        except (TypeError, ValueError):
            fail(label, f"(Cramér distance): expected one number, got {type(yours).__name__} of shape {np.shape(yours)}")
        dz = z[1] - z[0]
        gap = np.cumsum(p) - np.cumsum(q)
        compare_probs = "You compared the probabilities; the Cramér distance compares the cumulative distribution functions."
        hint = diagnose(y, expected, [
            (expected**2, "You returned the square of the distance: take the square root of the integral."),
            (expected / np.sqrt(dz), "The integral runs over x: each constant piece of the CDF gap is as wide as the atom spacing."),
            (np.sqrt(dz * np.sum((p - q) ** 2)), compare_probs),
            (np.sqrt(np.sum((p - q) ** 2)), compare_probs),
            (dz * np.sum(np.abs(gap)), "That is the Wasserstein-1 distance (absolute CDF gap); the Cramér distance squares the gap."),
            (dz * np.sqrt(np.sum(gap**2)), "The atom spacing belongs inside the square root: it is the width of each piece "
                                           "of the integral of the squared gap."),
            (np.sqrt(np.mean(gap**2)), "You averaged the squared gap over the atoms: integrate it over x, each piece as "
                                       "wide as the atom spacing."),
            (np.sqrt(np.sum(gap**2) * (z[-1] - z[0]) / len(z)), f"You took the atom spacing as the width over K = {len(z)}: "
                                                               "K atoms are K - 1 gaps apart."),
            (dz * np.sum(gap**2), "You returned the square of the distance: take the square root of the integral."),
            (np.sqrt(dz * np.sum((np.cumsum(p) - q) ** 2)), "Accumulate both distributions: the gap is between the two CDFs."),
        ], FLOAT64)
        worst = max(worst, compare(label, f"Cramér distance on [{z[0]:.2f}, {z[-1]:.2f}] with K = {K}", y, expected, FLOAT64, hint))
    passed(label, worst)


@exercise_check
def closed_support(student_fn, seed: int = 113) -> None:
    """Exercise 11.3: ``student_fn(rewards, gamma)`` is the smallest interval closed under every x -> r + gamma x."""
    label = "11.3"
    rng = np.random.default_rng(seed)
    worst = 0.0
    for trial in range(4):
        r = rng.normal(size=int(rng.integers(3, 10))) * rng.uniform(0.5, 3) + rng.normal()
        # rewards of one sign too (a task that pays for staying alive, one that only costs): there 0 is no end
        r = {1: np.abs(r) + 0.1, 2: -np.abs(r) - 0.1}.get(trial, r)
        gamma = float(rng.uniform(0.5, 0.99))
        expected = np.asarray(distributional.closed_support_bounds(r, gamma))
        yours = as_array(label, "(v_min, v_max)", call_on_copies(label, student_fn, r, gamma, names=["rewards", "gamma"]), (2,))
        lo, hi = r.min(), r.max()
        hint = diagnose(yours, expected, [
            (np.array([lo, hi]), "[min r, max r] holds one reward; a return adds up discounted rewards. Which x does "
                                 "x -> r + gamma x leave fixed?"),
            (np.array([lo, hi]) * gamma / (1 - gamma), "Count the first reward too: the return starts with r_0, undiscounted."),
            (np.array([hi, lo]) / (1 - gamma), "You returned (v_max, v_min): the lower end first."),
            (np.array([lo, hi]) * (1 - gamma), "You multiplied by (1 - gamma): the fixed point of x -> r + gamma x divides by it."),
            (np.array([lo, hi]) / (1 + gamma), "A sign slipped: the fixed point of x -> r + gamma x solves x (1 - gamma) = r."),
            (np.array([lo, hi]) / (1 - gamma**2), "The fixed point of x -> r + gamma x solves x (1 - gamma) = r: no square."),
            (np.array([r.mean(), r.mean()]) / (1 - gamma), "You used the mean reward: the interval must hold every return, "
                                                           "so its ends come from the smallest and the largest reward."),
            (np.array([min(lo, 0.0), max(hi, 0.0)]) / (1 - gamma), "You included 0 in the interval: it is the smallest "
                                                                   "interval closed under the maps, and 0 need not be in it."),
            (np.array([lo, hi]) / (1 - 0.99), "You typed in gamma = 0.99: use the gamma argument."),
            (np.array([lo, hi]) / (1 - 0.9), "You typed in gamma = 0.9: use the gamma argument."),
            (np.array([-1, 1]) * np.abs(r).max() / (1 - gamma), "You made the interval symmetric with the largest |r|: the "
                                                                "smallest closed interval has the smallest reward's fixed "
                                                                "point at its lower end."),
        ], FLOAT64)
        worst = max(worst, compare(label, f"(v_min, v_max) at gamma = {gamma:.3f}", yours, expected, FLOAT64, hint,
                                   describe=lambda i: "v_min" if i[0] == 0 else "v_max"))
    passed(label, worst)


def _blur_cases(rng):
    """(arrays, gamma, support): a fresh finite MDP's arrays (tabular.quadratic_softmax_mdp's; the policy plays each
    state's reward peak, so its rewards are ``base``) and a closed support of K atoms for it, hence a spacing. The MDP
    itself is built only to measure (building one compiles)."""
    cases = []
    for gamma, K in [(0.9, 11), (float(rng.uniform(0.5, 0.8)), 7), (float(rng.uniform(0.9, 0.98)), 21), (0.0, 6),
                     (float(rng.uniform(0.3, 0.97)), int(rng.integers(8, 30)))]:
        n = 4
        arrays = {"base": rng.normal(size=n) * rng.uniform(0.5, 3.0), "target": rng.normal(size=(n, 1)),
                  "curvature": rng.uniform(0.5, 2.0, size=(n, 1)), "W": rng.normal(size=(n, n, 1)), "z": rng.normal(size=(n, n)),
                  "mu0": rng.dirichlet(np.ones(n))}
        lo, hi = distributional.closed_support_bounds(arrays["base"], gamma)
        cases.append((arrays, gamma, distributional.categorical_support(lo, hi, K)))
    return cases


def _measured_excess(arrays, gamma, support) -> float:
    """max_s of the categorical fixed point's variance minus the return's, exact (section 5 of notebook 11)."""
    mdp = tabular.quadratic_softmax_mdp(arrays["base"], arrays["target"], arrays["curvature"], arrays["W"], arrays["z"],
                                        arrays["mu0"], gamma)
    actions = arrays["target"]
    eta = np.asarray(distributional.categorical_evaluation(mdp, actions, support))
    z = np.asarray(support)
    return float(np.max(eta @ z**2 - (eta @ z) ** 2 - np.asarray(distributional.return_moments(mdp, actions)[1])))


@exercise_check
def variance_bound(student_fn, seed: int = 114) -> None:
    r"""Exercise 11.4: ``student_fn(spacing, gamma)`` is the bound on the categorical fixed point's variance excess that
    the worst case of one projection, carried through the excess's own Bellman equation, gives.

    Checked at the spacing and discount of fresh MDPs' closed supports (:math:`\gamma = 0` among them); a number that
    matches no typical mistake is compared with the excess measured on that MDP.
    """
    label = "11.4"
    rng = np.random.default_rng(seed)
    worst = 0.0
    for arrays, gamma, support in _blur_cases(rng):
        dz = float(support[1] - support[0])
        expected = distributional.variance_excess_bound(dz, gamma)
        yours = call_on_copies(label, student_fn, dz, gamma, names=["spacing", "gamma"])
        try:
            y = float(np.asarray(yours, dtype=np.float64))
        except (TypeError, ValueError):
            fail(label, f"(variance bound): expected one number, got {type(yours).__name__} of shape {np.shape(yours)}")
        split = "The largest variance one split can add is off: maximise (x - z_k)(z_{k+1} - x) over the cell."
        series = 1.0 / (1.0 - gamma**2)
        hint = diagnose(y, expected, [
            (dz**2 / (4 * (1 - gamma)), "You discounted the excess by gamma per step: the next state's spread enters scaled "
                                        "by gamma, so its variance by gamma^2."),
            (dz**2 / (4 * (1 - gamma) ** 2), "You added up the spreads' standard deviations (dz/2 discounted by gamma per "
                                             "step) and squared the sum: the excess obeys a linear equation in variances."),
            (dz / (2 * (1 - gamma)), "That bounds a standard deviation: the exercise asks for the variance excess."),
            (dz**2 * series, split),
            (dz**2 / 2 * series, split),
            (dz**2 / 8 * series, split),
            (dz**2 / 6 * series, "dz^2/6 is what a split adds on average when atoms land uniformly in a cell; the bound "
                                 "needs the worst case."),
            (dz**2 / 12 * series, "dz^2/12 is the variance of a uniform rounding error; a split moves mass to the two "
                                  "neighbours, which adds more."),
            (dz**2 / 4, "That is what one projection can add: every application of Pi T adds again, and the fixed point "
                        "carries all of them."),
            (gamma**2 * dz**2 / 4 * series, "You left out the projection at s itself: the variance added there is not "
                                            "discounted."),
            (dz**2 / (4 * (1 + gamma**2)), "A sign slipped in the geometric series: all its terms are positive."),
            (dz**2 / (4 * (1 - 0.9**2)), "You typed in gamma = 0.9: use the gamma argument."),
            (dz**2 / (4 * (1 - 0.99**2)), "You typed in gamma = 0.99: use the gamma argument."),
        ], FLOAT64)
        if SEE_HINTS in hint and np.isfinite(y) and abs(y - expected) > FLOAT64 * abs(expected):
            measured = _measured_excess(arrays, gamma, support)
            if y < measured:  # a computed diagnosis: the number fails to bound what the check measures
                hint = (f"Yours is not an upper bound: on this check's MDP (gamma = {gamma:.3f}, spacing {dz:.4g}) the "
                        f"fixed point's variance exceeds the return's by {measured:.6g}. Bound the variance one split adds "
                        "by its worst case (Hint 1).")
            else:
                hint += (f" Yours stays above the excess measured on this check's MDP ({measured:.6g}), but it is not the "
                         "bound the two facts of the hints give.")
        worst = max(worst, compare(label, f"variance bound at spacing {dz:.4g}, gamma = {gamma:.3f}", y, expected, FLOAT64, hint))
    passed(label, worst)


def _nstep_stream(rng, T, K, lo, hi):
    """A stream of T transitions with terminations and truncations, and next-state distributions on K atoms."""
    term = rng.random(T) < 0.12
    trunc = (rng.random(T) < 0.12) & ~term
    term[-1] = False  # the stream's end cuts the last windows; episode ends inside the stream do the rest
    return rng.uniform(lo, hi, T), term, trunc, rng.dirichlet(np.ones(K) * 0.7, size=T)


def _nstep_distribution_variant(r, term, trunc, p, z, gamma, n, stop_at_term=True, stop_at_trunc=True, mask="last",
                                power="m", first_power=0, extra=0, probs_at="last", mask_rewards=False, output="projected"):
    """The n-step target distributions as a student writes them, with a switch for each typical mistake (defaults: right)."""
    T = len(r)
    length = max(n + extra, 1)
    atoms, probs = np.zeros((T, len(z))), np.zeros((T, len(z)))
    for t in range(T):
        total, m = 0.0, 0
        while True:
            total += gamma ** (m + first_power) * r[t + m]
            m += 1
            last = t + m - 1
            if (stop_at_term and term[last]) or (stop_at_trunc and trunc[last]) or m == length or t + m == T:
                break
        ended = {"last": term[last], "late": term[min(last + 1, T - 1)] if last + 1 < T else False,
                 "none": False, "truncation": term[last] or trunc[last]}[mask]
        discount = 0.0 if ended else gamma ** (length if power == "n" else m)
        reward = 0.0 if (mask_rewards and ended) else total
        probs[t] = p[last if probs_at == "last" else t]
        atoms[t] = reward + discount * z
    if output == "atoms":
        return atoms
    return np.asarray(distributional.categorical_projection(atoms, probs, z)) if output == "projected" else probs


# an IndexError inside an n-step window
_window_error = explain_error(IndexError, "a window ran past the end of the stream. The windows that start in the last n - 1 "
                              "steps are cut short at the last transition; they bootstrap from the distribution after it.")


@exercise_check
def nstep_distribution_target(student_fn, seed: int = 123) -> None:
    """Exercise 12.3: ``student_fn(rewards, terminated, truncated, next_probs, support, gamma, n)`` is D4PG's projected
    n-step target distribution for every window start of the stream, ``(T, K)``."""
    label = "12.3"
    rng = np.random.default_rng(seed)
    worst = 0.0
    # (T, n, K, support, rewards' range): InvertedPendulum's [0, 100] with its rewards of 1, then supports that vary,
    # the last one narrow enough that some target atoms fall outside it
    cases = [(40, 5, 51, (0.0, 100.0), (1.0, 1.0)), (50, 3, 21, (-30.0, 40.0), (-1.0, 2.0)), (30, 1, 11, (-5.0, 25.0), (0.0, 2.0)),
             (45, 7, 31, (-4.0, 12.0), (-1.0, 3.0))]
    for T, n, K, (lo, hi), (r_lo, r_hi) in cases:
        z = np.asarray(distributional.categorical_support(lo + rng.uniform(-1, 0), hi + rng.uniform(0, 1), K))
        r, term, trunc, p = _nstep_stream(rng, T, K, r_lo, r_hi)
        gamma = float(rng.uniform(0.8, 0.99))
        expected = np.asarray(distributional.nstep_categorical_targets(r, term, trunc, p, z, gamma, n))
        yours = as_array(label, f"target distributions, n = {n}", call_on_copies(
            label, student_fn, r, term, trunc, p, z, gamma, n,
            names=["rewards", "terminated", "truncated", "next_probs", "support", "gamma", "n"], explain=_window_error), (T, K))
        w = lambda **switches: (lambda: _nstep_distribution_variant(r, term, trunc, p, z, gamma, n, **switches))  # noqa: E731
        hint = diagnose(yours, expected, [
            (w(mask="late"), "Your termination mask reads the flag of the step after the window's last one: whether the "
                             "window ended in a terminal state is decided by its own last step."),
            (w(stop_at_term=False), "Your windows run past a termination into the next episode: a window stops after the "
                                    "step that ended its episode."),
            (w(stop_at_trunc=False), "Your windows run past a truncation into the next episode; a window must stop at any "
                                     "episode end."),
            (w(mask="none"), "You bootstrap after a termination: a terminal state has no future return, so the next-state "
                             "atoms must not enter a terminal window's target."),
            (w(mask="none", power="n"), "You bootstrap after a termination, and discount by gamma^n: a terminal state has "
                                        "no future return, and a window cut short discounts by the steps it took."),
            (w(power="n"), "A window cut short after m < n rewards discounts the next-state atoms by the m steps it took, "
                           "not by n."),
            (w(mask="truncation"), "You treat a truncation as a termination: a time limit ends the window, but the state it "
                                   "reached still has a return to bootstrap from."),
            (w(first_power=1), "Your rewards are discounted once too often: the window's first reward counts fully, "
                               "reward k of the window gamma^k times."),
            (w(mask_rewards=True), "At a termination you dropped the rewards too: the rewards the window collected stay; "
                                   "only the bootstrap goes."),
            (w(output="next"), "You returned the next state's probabilities unchanged: the atoms move under the target's "
                               "shift and scaling, and their probabilities must be projected back onto the support."),
            (w(output="atoms"), "You returned the target atoms' positions: return their probabilities on the support, "
                                "after projecting."),
            (lambda: p, "You returned next_probs itself: the target moves its atoms and projects them back onto the support."),
            (w(probs_at="first"), "You bootstrapped from the distribution after the window's first step: use the one at the "
                                  "state the window ended in."),
            (w(extra=1), "Your windows hold n + 1 rewards: an n-step target sums at most n rewards, then bootstraps."),
            (w(extra=-1), "Your windows hold n - 1 rewards: an n-step target sums at most n rewards, then bootstraps."),
            (lambda: np.asarray(distributional.nstep_categorical_targets(r, term, trunc, p, z, 0.99, n)),
             "You typed in gamma = 0.99: use the gamma argument."),
        ], FLOAT64)
        worst = max(worst, compare(label, f"target distributions, n = {n}, gamma = {gamma:.3f}, support [{z[0]:.2f}, {z[-1]:.2f}]",
                                   yours, expected, FLOAT64, hint,
                                   describe=lambda i, a=term, b=trunc: f"window start t = {i[0]} (terminated {int(a[i[0]])}, "
                                                                       f"truncated {int(b[i[0]])}), support atom {i[1]}"))
    passed(label, worst)
