"""Learning curves with the spread over seeds."""

from __future__ import annotations

import numpy as np

__all__ = ["curve_band", "plot_learning_curves"]


def curve_band(records: list[dict], key: str = "eval_returns"):
    """``(steps, mean, low, high)`` over seeds (min and max as the band); the runs must share their steps."""
    steps = np.asarray(records[0]["steps"])
    for r in records:
        if list(r["steps"]) != list(steps):
            raise ValueError("all records must share their evaluation steps to be averaged; use the same TrainConfig")
    values = np.array([r[key] for r in records], dtype=np.float64)
    return steps, values.mean(0), values.min(0), values.max(0)


def plot_learning_curves(ax, runs: dict, key: str = "eval_returns", ylabel: str = "mean return over 10 episodes"):
    """One line (mean over seeds) and one shaded band (min to max) per entry of ``runs`` (name -> records)."""
    for name, records in runs.items():
        steps, mean, low, high = curve_band(records, key)
        line = ax.plot(steps, mean, label=f"{name} ({len(records)} seeds)")[0]
        ax.fill_between(steps, low, high, color=line.get_color(), alpha=0.2)
    ax.set_xlabel("environment steps")
    ax.set_ylabel(ylabel)
    ax.legend()
    return ax
