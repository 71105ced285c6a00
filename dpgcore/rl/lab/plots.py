"""Learning curves and value errors, one line per seed, as the style guide asks.

Every seed is drawn (a thin line, a line style per seed) over the mean of its variant
(a thick line, a colour per variant), so a seed that fails is seen, not averaged away;
legends sit outside the axes, where they hide no data; axes are linear. Value plots show
the critic's estimate minus the Monte Carlo truth, so zero is "right" and the sign says
over- or underestimation.
"""

from __future__ import annotations

import numpy as np

from dpgcore import _validate
from dpgcore.rl.lab.claims import _check_records, _check_runs

__all__ = ["curve_band", "plot_learning_curves", "plot_value_error", "SEED_STYLES"]

SEED_STYLES = ("-", "--", ":", "-.", (0, (5, 1, 1, 1)), (0, (1, 3)), (0, (7, 2)), (0, (3, 1, 1, 1, 1, 1)))


def curve_band(records: list[dict], key: str = "eval_returns"):
    """``(steps, mean, low, high)`` over seeds (min and max as the band); the runs must share their steps."""
    records = _check_records(records)
    _check_key(records, key)
    steps = np.asarray(records[0]["steps"])
    for r in records:
        if list(r["steps"]) != list(steps):
            raise ValueError("all records must share their evaluation steps to be averaged; use the same TrainConfig")
    values = np.array([r[key] for r in records], dtype=np.float64)
    return steps, values.mean(0), values.min(0), values.max(0)


def _check_key(records: list, key) -> None:
    """``key`` names a list of finite numbers, one per evaluation, in every record."""
    _validate.string(key, "key", empty=False, what="a record's field, such as 'eval_returns'")
    for i, r in enumerate(records):
        values = r.get(key)
        try:
            ok = values is not None and np.shape(values) == (len(r["steps"]),) and np.isfinite(np.asarray(values, float)).all()
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise ValueError(f"key {key!r} must name a field of finite numbers, one per evaluation, in every record; "
                             f"records[{i}] has {_validate.show(values)}")


def _check_plot(ax, runs, legend) -> dict:
    if not (hasattr(ax, "plot") and hasattr(ax, "set_xlabel")):
        raise ValueError(f"ax must be a matplotlib Axes (fig, ax = plt.subplots()), got {_validate.show(ax)}")
    if legend is not None:
        _validate.choice(legend, "legend", ("right", "below"))
    return _check_runs(runs)


def _legend(ax, handles, where: str | None):
    if where is None:
        return
    if where == "right":
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, fontsize=8)
    elif where == "below":
        ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.18), borderaxespad=0.0, fontsize=8, ncol=2)
    else:
        raise ValueError(f"legend must be 'right', 'below' or None, got {where!r}")


def _seed_handles(runs: dict) -> list:
    """A legend entry per line style: ``seed S`` when every variant's i-th run has the same seed, else ``run i``."""
    from matplotlib.lines import Line2D  # here, not at import: training processes need no matplotlib

    n_seeds = max(len(records) for records in runs.values())
    labels = []
    for i in range(n_seeds):
        seeds = {r.get("seed") for records in runs.values() if i < len(records) for r in [records[i]]}
        labels.append(f"seed {seeds.pop()}" if len(seeds) == 1 and None not in seeds else f"run {i + 1}")
    return [Line2D([], [], color="gray", lw=1, ls=SEED_STYLES[i % len(SEED_STYLES)], label=label)
            for i, label in enumerate(labels)]


def _per_seed(ax, runs: dict, values_of, legend: str | None, mean_label: str):
    handles = []
    for name, records in runs.items():
        if not records:
            raise ValueError(f"{name!r} has no records; did its runs train?")
        steps = [np.asarray(r["steps"]) for r in records]
        values = [np.asarray(values_of(r), dtype=np.float64) for r in records]
        # runs that stop at a threshold end at different steps: the mean is drawn while every seed still runs
        n = min(len(s) for s in steps)
        while n and not all(np.array_equal(s[:n], steps[0][:n]) for s in steps):
            n -= 1
        ragged = any(len(s) != n for s in steps)
        label = f"{name}: {mean_label} of {len(records)} seeds" + (" (while all run)" if ragged else "")
        line = ax.plot(steps[0][:n], np.mean([v[:n] for v in values], axis=0) if n else [], lw=2.5, label=label)[0]
        for i, (s, v) in enumerate(zip(steps, values)):
            ax.plot(s, v, lw=1, alpha=0.7, color=line.get_color(), ls=SEED_STYLES[i % len(SEED_STYLES)])
        handles.append(line)
    ax.set_xlabel("environment steps")
    _legend(ax, handles + _seed_handles(runs), legend)
    return ax


def plot_learning_curves(ax, runs: dict, key: str = "eval_returns", ylabel: str = "mean return over 10 episodes",
                         legend: str | None = "right"):
    """Per variant of ``runs`` (name -> records): a thick mean line and a thin line per seed (its own line style).

    Seeds that stopped early (``stop_at_threshold``) are drawn to their last evaluation; the mean then covers
    the evaluations every seed made, and its label says so.

    Args:
      legend: ``"right"`` (outside the axes, to the right), ``"below"`` (outside, underneath) or None.
    """
    runs = _check_plot(ax, runs, legend)
    for records in runs.values():
        _check_key(records, key)
    _validate.string(ylabel, "ylabel", what="the y axis' label")
    _per_seed(ax, runs, lambda r: r[key], legend, "mean")
    ax.set_ylabel(ylabel)
    return ax


def plot_value_error(ax, runs: dict, legend: str | None = "right"):
    """Per variant: the critic's estimate minus the Monte Carlo value at the same replay states, per seed, and its mean.

    Needs records trained with ``TrainConfig(value_states > 0)`` (``q_estimates`` and ``mc_returns``).
    """
    runs = _check_plot(ax, runs, legend)
    for records in runs.values():
        for r in records:
            if "q_estimates" not in r or "mc_returns" not in r:
                raise ValueError("plot_value_error needs q_estimates and mc_returns: train with TrainConfig(value_states > 0)")
    gap = lambda r: np.asarray(r["q_estimates"], float) - np.asarray(r["mc_returns"], float)
    _per_seed(ax, runs, gap, legend, "mean")
    ax.axhline(0.0, color="k", lw=1)
    ax.set_ylabel("critic estimate - Monte Carlo value")
    # one diverged critic would flatten every other line on a linear axis: keep the axis linear, cut the frame
    # at a robust range and say which values leave it
    values = np.concatenate([gap(r) for records in runs.values() for r in records])
    lo, hi = np.quantile(values, [0.1, 0.9])
    pad = max(hi - lo, 1.0)
    lo, hi = min(lo - pad, 0.0), max(hi + pad, 0.0)
    if values.min() < lo or values.max() > hi:
        ax.set_ylim(lo, hi)
        ax.text(0.01, 0.98, f"frame cut: values reach {values.min():+.3g} to {values.max():+.3g}", transform=ax.transAxes,
                va="top", fontsize=8)
    return ax
