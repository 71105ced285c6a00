"""The "k of n exercises pass" table, printed by a notebook's last cell and by ``dpg-course check``.

Plain Python, no numpy or jax: the course tools (which never import jax) and the checks share it, so the
two print the same lines for the same verdicts.
"""

from __future__ import annotations

from typing import Iterable, NamedTuple

__all__ = ["ExerciseResult", "format_summary", "totals_line"]

STATUSES = ("passed", "failed", "not run", "missing", "changed")


class ExerciseResult(NamedTuple):
    """One exercise's verdict: ``status`` is one of ``STATUSES``, ``message`` what to do ('' when passed)."""

    label: str
    points: int
    max_points: int
    status: str
    message: str


def totals_line(results: Iterable[ExerciseResult]) -> str:
    """``"k of n exercises pass, p of P points"``."""
    results = list(results)
    passed = sum(r.status == "passed" for r in results)
    return (f"{passed} of {len(results)} exercises pass, {sum(r.points for r in results)} of "
            f"{sum(r.max_points for r in results)} points")


def format_summary(results: Iterable[ExerciseResult]) -> str:
    """One line per exercise (label, points, status, message), then :func:`totals_line`."""
    results = list(results)
    lines = [f"{r.label:>5}  {r.points}/{r.max_points}  {r.status:<7}  {r.message}".rstrip() for r in results]
    return "\n".join(lines + [totals_line(results)])
