"""Checks for notebook 12's Exercise 12.1, over :mod:`dpgcore.rl.nstep`: n-step targets that stop at episode ends."""

from __future__ import annotations

import numpy as np

from dpgcore.checks._base import as_array, call_on_copies, compare, diagnose, exercise_check, explain_error, passed
from dpgcore.rl import nstep

__all__ = ["nstep_target"]

# float64 sums of a few dozen terms: rounding ~1e-15; 1e-10 leaves room for another summation order
FLOAT64 = 1e-10


def _stream(rng, T):
    term = rng.random(T) < 0.08
    trunc = (rng.random(T) < 0.08) & ~term
    return rng.normal(size=T), term, trunc, rng.normal(size=T) * 5


# an IndexError inside an n-step target
_window_error = explain_error(IndexError, "a window ran past the end of the stream. The windows that start in the last n - 1 "
                              "steps are cut short at the last transition; they bootstrap from the value after it.")


@exercise_check
def nstep_target(student_fn, seed: int = 121) -> None:
    """Exercise 12.1: ``student_fn(rewards, terminated, truncated, next_values, gamma, n)`` is the n-step target, ``(T,)``."""
    label = "12.1"
    rng = np.random.default_rng(seed)
    worst = 0.0
    for T, n in ((40, 3), (60, 5), (25, 1), (30, 8)):
        r, term, trunc, v = _stream(rng, T)
        gamma = float(rng.uniform(0.8, 0.99))
        expected = nstep.nstep_targets(r, term, trunc, v, gamma, n)
        yours = as_array(label, f"n-step targets, n = {n}", call_on_copies(
            label, student_fn, r, term, trunc, v, gamma, n,
            names=["rewards", "terminated", "truncated", "next_values", "gamma", "n"], explain=_window_error), (T,))
        w = lambda **switches: (lambda: _nstep_variant(r, term, trunc, v, gamma, n, **switches))  # noqa: E731
        hint = diagnose(yours, expected, [
            (w(stop_at_trunc=False), "Your windows run past a truncation into the next episode; a window must stop at any "
                                     "episode end."),
            (w(bootstrap_trunc=False), "You stop bootstrapping at truncations: a time limit ends the window, but the state it "
                                       "reached still has a value."),
            (w(bootstrap_term=True), "You bootstrap after a termination: a terminal state has no future value."),
            (w(stop_at_term=False, stop_at_trunc=False), "Your windows run past episode ends into the next episode; a window "
                                                         "must stop at any episode end."),
            (w(gamma_n=True), "A window cut short after m < n steps bootstraps with the discount of the m steps it took."),
            (w(extra=1), "Your windows hold n + 1 rewards: an n-step target sums n rewards, then bootstraps."),
            (w(extra=-1), "Your windows hold n - 1 rewards: an n-step target sums n rewards, then bootstraps."),
            (w(reward_discount=False), "The rewards inside the window are discounted too: reward k counts gamma^k times."),
            (w(boot_power=-1), "The bootstrap is discounted once less than it should be: after m rewards it counts gamma^m times."),
            (w(boot_power=1), "The bootstrap is discounted once more than it should be: after m rewards it counts gamma^m times."),
            (w(value_index=1), "You bootstrapped from the value one step past the window's end: next_values[t] is already "
                               "the value of the state after step t."),
            (lambda: _nstep_variant(r, term, trunc, v, 0.99, n), "You typed in gamma = 0.99: use the gamma argument."),
            (lambda: nstep.nstep_targets(r, np.zeros_like(term), np.zeros_like(trunc), v, gamma, n),
             "You ignored terminated and truncated: a window stops at any episode end, and a terminal state has no "
             "future value."),
        ], FLOAT64)
        worst = max(worst, compare(label, f"n-step targets, n = {n}, gamma = {gamma:.3f}", yours, expected, FLOAT64, hint,
                                   describe=lambda i, a=term, b=trunc: f"t = {i[0]} (terminated {int(a[i[0]])}, truncated {int(b[i[0]])})"))
    passed(label, worst)


def _nstep_variant(r, term, trunc, v, gamma, n, stop_at_term=True, stop_at_trunc=True, bootstrap_trunc=True,
                   bootstrap_term=False, gamma_n=False, extra=0, reward_discount=True, boot_power=0, value_index=0):
    """n-step targets as a student writes them, with a switch for each typical mistake (all off: right)."""
    T = len(r)
    out = np.empty(T)
    length = max(n + extra, 1)
    for t in range(T):
        total, k = 0.0, 0
        while True:
            total += (gamma**k if reward_discount else 1.0) * r[t + k]
            k += 1
            last = t + k - 1
            if (stop_at_term and term[last]) or (stop_at_trunc and trunc[last]) or k == length or t + k == T:
                break
        stop = term[last] or (trunc[last] and not bootstrap_trunc)
        value = 0.0 if stop and not (bootstrap_term and term[last]) else v[min(last + value_index, T - 1)]
        out[t] = total + gamma ** ((length if gamma_n else k) + boot_power) * value
    return out


