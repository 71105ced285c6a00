"""Every check of a notebook again, without stopping at the first that fails: "k of n exercises pass".

The last cell of each notebook calls :func:`summary` with one ``(label, points, check)`` entry per
exercise, ``check`` a function of no argument that runs the exercise's own check cell (the same call,
so the same checks as grading). A check that raises is a failed exercise, never an error of the
cell, so the table always reaches the last exercise. ``dpg-course check`` reads the same verdicts
from the check cells of an executed notebook.
"""

from __future__ import annotations

import contextlib
import io
from typing import Callable, Iterable

from dpgcore._summary import ExerciseResult, format_summary
from dpgcore._validate import show

__all__ = ["summary"]


def _run(label: str, points: int, check: Callable[[], object]) -> ExerciseResult:
    try:
        with contextlib.redirect_stdout(io.StringIO()):  # the check's own "passed" line: the table says it
            check()
    except NameError as err:  # the exercise's cell, or the notebook's first cell, has not run in this kernel
        return ExerciseResult(label, 0, points, "not run", f"{err}: run the cells above, from the first, then this one")
    except AssertionError as err:  # the check's verdict (CheckFailed)
        return ExerciseResult(label, 0, points, "failed", " ".join(str(err).split()))
    except Exception as err:  # noqa: BLE001 - a crash in the student's code the check did not translate
        return ExerciseResult(label, 0, points, "failed",
                              f"Exercise {label}: the check stopped with {type(err).__name__}: {' '.join(str(err).split())}")
    return ExerciseResult(label, points, points, "passed", "")


def summary(entries: Iterable[tuple[str, int, Callable[[], object]]]) -> list[ExerciseResult]:
    """Run each exercise's check, print the table and the totals, and return the results.

    Args:
      entries: ``(label, points, check)`` per exercise, in the notebook's order; ``points`` is the
        exercise's weight in grading (its check cell's metadata), ``check`` runs its check cell's call.
    """
    if isinstance(entries, (str, bytes)) or not isinstance(entries, Iterable):
        raise ValueError(f"entries must be a list of (label, points, check) triples, got {show(entries)}")
    entries = list(entries)
    if not entries:
        raise ValueError("entries must hold at least one (label, points, check) triple; pass the notebook's exercises")
    for entry in entries:
        if not (isinstance(entry, (tuple, list)) and len(entry) == 3 and isinstance(entry[0], str)
                and isinstance(entry[1], int) and not isinstance(entry[1], bool) and entry[1] >= 0 and callable(entry[2])):
            raise ValueError(f"entries must be (label, points, check) triples: a string label, integer points >= 0 and "
                             f"a check to call; got an entry {show(entry)}")
    results = [_run(*entry) for entry in entries]
    print(format_summary(results))
    return results
