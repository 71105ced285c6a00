"""The sentences a lab prints about its runs, computed from the runs.

A lab that writes "without target networks it never learns" is wrong the first time a seed
does; one that prints ``reach_claim(...)`` says "2 of 6 seeds reach 1000" when that is what
happened, at every ``DPGCORE_SCALE``. Every function here takes recorded runs (the dicts
:func:`dpgcore.rl.train` returns in ``record``; ``runs`` maps a name to a list of them) and
returns text; the counting helpers return the numbers the text rests on.
"""

from __future__ import annotations

import numbers

import numpy as np

from dpgcore import _validate

__all__ = [
    "count_phrase",
    "first_steps_at",
    "seeds_reaching",
    "seeds_ending_at",
    "reach_claim",
    "reach_title",
    "ranking_claim",
    "value_gap_claim",
    "failure_claim",
    "same_returns_claim",
    "late_value_gaps",
    "overestimate_claim",
]


def _check_records(records, name: str = "records") -> list:
    """A non-empty list of training records (dicts with ``steps`` and ``eval_returns`` of one length, finite returns)."""
    if not isinstance(records, (list, tuple)):
        raise ValueError(f"{name} must be a list of training records (the dicts rl.train returns in record), got "
                         f"{_validate.show(records)}")
    records = list(records)
    if not records:
        raise ValueError(f"{name} must hold at least one run, got none; did the training cell run?")
    for i, r in enumerate(records):
        _check_record(r, f"{name}[{i}]" if name else "record")
    return records


def _check_record(r, name: str) -> dict:
    if not isinstance(r, dict):
        raise ValueError(f"{name} must be a training record (a dict from rl.train), got {_validate.show(r)}")
    if not r.get("eval_returns"):
        raise ValueError(f"every record needs a non-empty eval_returns; {name} has keys {sorted(map(str, r))}")
    returns = r["eval_returns"]
    if not isinstance(returns, (list, tuple, np.ndarray)) or not all(
            isinstance(x, numbers.Real) and np.isfinite(x) for x in returns):
        raise ValueError(f"{name}['eval_returns'] must be a list of finite returns, got {_validate.show(returns)}")
    steps = r.get("steps")
    if not isinstance(steps, (list, tuple, np.ndarray)) or len(steps) != len(returns):
        raise ValueError(f"{name} needs steps, one per evaluation ({len(returns)}), got {_validate.show(steps)}")
    return r


def _check_runs(runs, name: str = "runs") -> dict:
    """A non-empty dict from a variant's name to its records."""
    if not isinstance(runs, dict):
        raise ValueError(f"{name} must be a dict from a variant's name to its list of records, got {_validate.show(runs)}")
    if not runs:
        raise ValueError(f"{name} must name at least one variant, got an empty dict")
    for key, records in runs.items():
        _check_records(records, f"{name}[{key!r}]")
    return runs


def _threshold(threshold) -> float:
    return _validate.real(threshold, "threshold", what="return")


def count_phrase(k: int, n: int, noun: str = "seed") -> str:
    """``"all 3 seeds"``, ``"none of the 3 seeds"``, ``"2 of 3 seeds"``, ``"both seeds"``, ``"the one seed"``, ``"no seed"``.

    Words that stay true of (k, n): "all" and "none" only when k is n or 0.
    """
    k = _validate.count(k, "k", minimum=0)
    n = _validate.count(n, "n")
    _validate.string(noun, "noun", empty=False, what="what is counted, in the singular")
    if not 0 <= k <= n or n < 1:
        raise ValueError(f"need 0 <= k <= n and n >= 1, got k = {k}, n = {n}")
    plural = noun + "s"
    if n == 1:
        return f"the one {noun}" if k == 1 else f"no {noun}"
    if k == n:
        return f"both {plural}" if n == 2 else f"all {n} {plural}"
    if k == 0:
        return f"none of the {n} {plural}"
    return f"{k} of {n} {plural}"


def _count_verb(k: int, n: int, verb: str) -> str:
    """``count_phrase`` with the verb agreeing: "1 of 3 seeds reaches", "2 of 3 seeds reach", "no seed reaches"."""
    singular = n == 1 or k == 1
    return f"{count_phrase(k, n)} {verb + ('es' if verb.endswith(('ch', 'sh', 's')) else 's') if singular else verb}"


def first_steps_at(records, threshold: float) -> list:
    """Per seed, the first evaluation step whose mean return is at least ``threshold`` (None if none is)."""
    threshold = _threshold(threshold)
    return [next((s for s, ret in zip(r["steps"], r["eval_returns"]) if ret >= threshold), None) for r in _check_records(records)]


def seeds_reaching(records, threshold: float) -> tuple[int, int]:
    """``(k, n)``: k of the n seeds reach ``threshold`` at some evaluation."""
    threshold = _threshold(threshold)
    firsts = first_steps_at(records, threshold)
    return sum(s is not None for s in firsts), len(firsts)


def seeds_ending_at(records, threshold: float) -> tuple[int, int]:
    """``(k, n)``: k of the n seeds are at ``threshold`` or above at the last evaluation."""
    threshold = _threshold(threshold)
    records = _check_records(records)
    return sum(r["eval_returns"][-1] >= threshold for r in records), len(records)


def reach_claim(name: str, records, threshold: float) -> str:
    """One sentence: how many seeds reach the threshold at some evaluation, when, and how many end at or above it."""
    _validate.string(name, "name", what="the variant's name")
    threshold = _threshold(threshold)
    records = _check_records(records)
    k, n = seeds_reaching(records, threshold)
    end, _ = seeds_ending_at(records, threshold)
    finals = ", ".join(f"{r['eval_returns'][-1]:.0f}" for r in records)
    text = f"{name}: {_count_verb(k, n, 'reach')} {threshold:g}"
    if k:
        firsts = [str(s) for s in first_steps_at(records, threshold) if s is not None]
        text += f" (first at {', '.join(firsts)} steps); {_count_verb(end, n, 'end')} at or above it"
    return text + f". Final returns per seed: {finals}."


def reach_title(runs: dict, threshold: float) -> str:
    """A short plot title: ``"seeds reaching 1000: DDPG: 3/3, without targets: 2/3"``."""
    threshold = _threshold(threshold)
    runs = _check_runs(runs)
    parts = [f"{name}: {seeds_reaching(records, threshold)[0]}/{len(records)}" for name, records in runs.items()]
    return f"seeds reaching {threshold:g}: " + ", ".join(parts)


def ranking_claim(runs: dict, threshold: float) -> str:
    """Which variants end the most seeds at the threshold, in words that say when the runs do not separate them."""
    threshold = _threshold(threshold)
    runs = _check_runs(runs)
    ended = {name: seeds_ending_at(records, threshold) for name, records in runs.items()}
    mean_final = {name: float(np.mean([r["eval_returns"][-1] for r in records])) for name, records in runs.items()}
    order = sorted(runs, key=lambda name: (-ended[name][0] / ended[name][1], -mean_final[name]))
    listing = "; ".join(f"{name} {ended[name][0]} of {ended[name][1]} (mean final {mean_final[name]:.0f})" for name in order)
    best, worst = order[0], order[-1]
    fractions = {name: ended[name][0] / ended[name][1] for name in order}
    if len(order) == 1:
        return f"Ending at {threshold:g}: {listing}."
    if fractions[best] == fractions[worst]:
        verdict = "Counted by seeds that end at the threshold, these runs do not separate the variants"
    else:
        tied = [name for name in order if fractions[name] == fractions[best]]
        names = tied[0] if len(tied) == 1 else ", ".join(tied[:-1]) + " and " + tied[-1] + f", tied at {ended[best][0]} of {ended[best][1]}"
        verdict = f"Most seeds at the end: {names}"
        margin = min(abs(ended[best][0] - ended[name][0]) for name in order if fractions[name] != fractions[best])
        if margin <= 1:
            verdict += " (by one seed: more seeds could change the order)"
    return f"Seeds that end at {threshold:g} or above: {listing}. {verdict}."


def _gaps(records) -> list[np.ndarray]:
    out = []
    for r in _check_records(records):
        if "q_estimates" not in r or "mc_returns" not in r:
            raise ValueError("value claims need q_estimates and mc_returns: train with TrainConfig(value_states > 0)")
        out.append(np.asarray(r["q_estimates"], float) - np.asarray(r["mc_returns"], float))
    return out


def value_gap_claim(name: str, records) -> str:
    """Whether the critic ends above or below the Monte Carlo value, seed by seed."""
    _validate.string(name, "name", what="the variant's name")
    gaps = [g[-1] for g in _gaps(records)]
    n, above = len(gaps), sum(g > 0 for g in gaps)
    listed = ", ".join(f"{g:+.1f}" for g in gaps)
    return (f"{name}: the critic ends above the Monte Carlo value on {count_phrase(above, n)} and below it on "
            f"{count_phrase(n - above, n)} (estimate minus truth per seed: {listed}; mean {np.mean(gaps):+.1f}).")


def failure_claim(name: str, records, threshold: float, tolerance: float = 0.25) -> str:
    """For the seeds that do not end at the threshold: did their critic leave the Monte Carlo truth, and did the others'?

    A seed's critic "left the truth" when at some evaluation of the second half of the run
    ``|estimate - truth| > tolerance * max(|truth|, 1)`` (the first half is skipped: every critic starts far
    from the truth). The sentence separates failures the critic's error explains from those it does not, and
    counts the seeds that reached the threshold with a critic as far off: when they exist, the error does not
    by itself tell a failure from a success.
    """
    _validate.string(name, "name", what="the variant's name")
    threshold = _threshold(threshold)
    tolerance = _validate.real(tolerance, "tolerance", low=0.0, what="relative error")
    records = _check_records(records)
    gaps = _gaps(records)

    def left_the_truth(i: int) -> bool:
        half = len(gaps[i]) // 2
        truth = np.maximum(np.abs(np.asarray(records[i]["mc_returns"], float)), 1.0)
        return bool(np.any(np.abs(gaps[i][half:]) > tolerance * truth[half:]))

    failed = [i for i, r in enumerate(records) if r["eval_returns"][-1] < threshold]
    if not failed:
        return f"{name}: {count_phrase(len(records), len(records))} end at {threshold:g} or above; no failure to explain."
    left = [left_the_truth(i) for i in failed]
    solved = [i for i in range(len(records)) if i not in failed]
    k, m = sum(left), len(failed)
    text = (f"{name}: of the seeds that end below {threshold:g} ({m} of {len(records)}), {count_phrase(k, m)} had a critic "
            f"more than {tolerance:.0%} off the Monte Carlo value in the second half of the run")
    if k < m:
        text += (f"; {m - k} kept a critic within {tolerance:.0%} of it and failed anyway (an accurate value at the replay "
                 "states does not make its slope in the action right, and the actor follows the slope)")
    j = sum(left_the_truth(i) for i in solved)
    if k and j:
        text += (f"; but {j} of the {len(solved)} seed{'s' * (len(solved) > 1)} that reached it had a critic as far off "
                 "too, so here the critic's error does not by itself tell a failure from a success")
    return text + "."


def same_returns_claim(name_a: str, record_a: dict, name_b: str, record_b: dict) -> str:
    """Whether two runs (same seed, same configs) produced the same learning curve, and by how much they differ if not."""
    for label, value in (("name_a", name_a), ("name_b", name_b)):
        _validate.string(value, label, what="the run's name")
    _check_record(record_a, "record_a")
    _check_record(record_b, "record_b")
    a, b = np.asarray(record_a["eval_returns"], float), np.asarray(record_b["eval_returns"], float)
    if a.shape != b.shape:
        return f"{name_a} and {name_b} evaluated at different steps ({len(a)} and {len(b)} evaluations): not comparable."
    diff = float(np.max(np.abs(a - b), initial=0.0))
    if diff == 0.0:
        return f"{name_a} and {name_b} give the same returns at every one of the {len(a)} evaluations: identical learning curves."
    first = int(np.flatnonzero(a != b)[0])
    return (f"{name_a} and {name_b} differ from evaluation {first + 1} of {len(a)} on (largest difference {diff:.3g} in mean "
            "return). The same formulas written another way can round differently in the last bit of float32, and training "
            "amplifies such differences over many updates; a difference that appears at the first evaluations, or checks "
            "that fail, point at the functions instead.")


def late_value_gaps(records) -> np.ndarray:
    """Per seed, the critic's estimate minus the Monte Carlo value, averaged over the second half of the evaluations."""
    return np.array([float(np.mean(g[len(g) // 2:])) for g in _gaps(records)])


def overestimate_claim(runs: dict, baseline: str) -> str:
    """How far each variant's critic sits above the Monte Carlo value, and on how many seeds it sits lower than ``baseline``'s.

    Seeds are paired by position (the same seed trains every variant); the gap of a run is :func:`late_value_gaps`.
    """
    runs = _check_runs(runs)
    _validate.string(baseline, "baseline", what="the name of the variant the others are compared with")
    if baseline not in runs or len(runs) < 2:
        raise ValueError(f"runs must hold the baseline {baseline!r} and at least one other variant, got {sorted(runs)}")
    gaps = {name: late_value_gaps(records) for name, records in runs.items()}
    n = len(gaps[baseline])
    if any(len(g) != n for g in gaps.values()):
        raise ValueError(f"every variant needs the same seeds to pair them, got {({k: len(g) for k, g in gaps.items()})}")
    listing = "; ".join(f"{name} {np.mean(g):+.1f} (per seed {', '.join(f'{x:+.1f}' for x in g)})" for name, g in gaps.items())
    lower = []
    for name, g in gaps.items():
        if name != baseline:
            k = int(np.sum(g < gaps[baseline]))
            lower.append(f"{name} on {count_phrase(k, n)} (mean change {np.mean(g - gaps[baseline]):+.1f})")
    return (f"Critic minus Monte Carlo value, second half of the run: {listing}. Lower than {baseline}'s, seed by seed: "
            + "; ".join(lower) + ".")
