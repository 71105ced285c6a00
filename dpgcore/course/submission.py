"""A submitted notebook as the grader sees it: its cells' sources, the master's checks put back, its rows.

``sanitise`` keeps nothing of a submission but the sources of its code and
markdown cells (metadata, outputs, attachments, tags, kernelspec are the
grader's); ``restore_checks`` puts every check cell of the master back;
``master_exercises`` reads the exercises and their points from the master's
check cells. A :class:`GradeRow` is one exercise of one submitted notebook.
"""

from __future__ import annotations

import copy
import json
import re
from pathlib import Path
from typing import NamedTuple

import nbformat

from dpgcore import _validate
from dpgcore.course.release import check_cell_exercise, check_notebook_node

__all__ = ["STATUSES", "SCORING", "GradeRow", "Exercise", "master_exercises", "is_check", "sanitise", "restore_checks",
           "find_master", "find_submissions", "check_timeout", "check_jobs", "label_key"]


STATUSES = ("passed", "review", "failed", "tampered", "library", "timed out", "kernel died", "not reached",
            "unreadable", "no master", "error")
SCORING = ("passed", "review")  # the statuses that earn the exercise's points
VERDICTS = ("grader", "kernel")  # where an exercise's verdict is decided (dpgcore.checks._replay)


_CHECK_FIRST_LINE = re.compile(r"^\s*#\s*Check Exercise (\d+\.\d+)\b")


_VALID_ID = re.compile(r"^[a-zA-Z0-9_-]{1,64}$")


class GradeRow(NamedTuple):
    """One exercise of one submitted notebook."""

    submission: str
    notebook: str
    exercise: str  # "0.2"; "-" when the notebook has no exercise to grade (no master)
    points: int
    max_points: int
    status: str  # one of STATUSES
    message: str  # one line: the check's message, what tampering was found, why it was not graded; "" if passed
    seconds: float  # the notebook's run time under nbmake

    @property
    def passed(self) -> bool:
        return self.status in SCORING


class Exercise(NamedTuple):
    """A check cell of a master: the exercise it grades and what it is worth."""

    label: str
    points: int
    source: str  # the master's check code
    library: tuple  # counterparts: the library's own implementation of the exercise
    cell_id: str
    verdict: str = "grader"  # "grader": decided by the grader's verdict server outside the kernel; "kernel"


def master_exercises(master: nbformat.NotebookNode, name: str = "master") -> list[Exercise]:
    """The graded exercises of a master, in order, from its check cells (``points`` in metadata, default 1).

    Raises:
      ValueError: a check cell without ``Exercise N.k`` in its first line, a repeated label, or points that are
        not an integer >= 1.
    """
    check_notebook_node(master, "master")
    _validate.string(name, "name", what="the master's name, for messages")
    found, seen = [], set()
    for index, cell in enumerate(master.cells):
        if not is_check(cell):
            continue
        label = check_cell_exercise(cell.source.split("\n", 1)[0]) or check_cell_exercise(cell.source)
        if label is None:
            raise ValueError(f"{name}, cell {index}: a check cell must start with '# Check Exercise N.k'")
        if label in seen:
            raise ValueError(f"{name}, cell {index}: Exercise {label} has two check cells; give each its own label")
        points = cell.metadata.get("points", 1)
        if isinstance(points, bool) or not isinstance(points, int) or points < 1:
            raise ValueError(
                f"{name}, cell {index} (Exercise {label}): points must be an integer >= 1, got {points!r}; "
                "fix the cell's metadata"
            )
        library = cell.metadata.get("library", [])
        if not isinstance(library, list) or not all(isinstance(n, str) and re.fullmatch(r"\w+(\.\w+)+", n) for n in library):
            raise ValueError(
                f"{name}, cell {index} (Exercise {label}): library must be a list of dotted names of the library's own "
                f"implementation (\"dpgcore.module.function\"), got {library!r}; fix the cell's metadata"
            )
        library = tuple(library)
        verdict = cell.metadata.get("verdict", "grader")
        if verdict not in VERDICTS:
            raise ValueError(
                f"{name}, cell {index} (Exercise {label}): verdict must be \"grader\" (the check run by the grader "
                f"outside the kernel, the default) or \"kernel\" (its check traces the function), got {verdict!r}; fix the "
                "cell's metadata"
            )
        seen.add(label)
        found.append(Exercise(label, points, cell.source, library, cell.get("id", f"cell-{index}"), verdict))
    return found


def is_check(cell) -> bool:
    """Is ``cell`` (a notebook cell, a dict) a check cell: code, tagged ``check``?"""
    _validate.instance(cell, "cell", dict, "a notebook cell")
    return cell.get("cell_type") == "code" and "check" in cell.get("metadata", {}).get("tags", [])


def sanitise(raw) -> nbformat.NotebookNode:
    """A notebook made of nothing but the code and markdown sources of ``raw`` (JSON text, bytes or a dict).

    Cell ids are kept when valid (they place restored checks); every cell records its index in the submission
    under ``metadata.dpg_origin``.

    Raises:
      ValueError: ``raw`` is not a notebook (not JSON, no list of cells).
    """
    if isinstance(raw, (bytes, str)):
        try:
            raw = json.loads(raw)
        except (ValueError, UnicodeDecodeError) as err:
            raise ValueError(f"raw is not a readable notebook: {err}".splitlines()[0]) from None
    if isinstance(raw, dict) and isinstance(raw.get("worksheets"), list) and "cells" not in raw:
        raw = _from_nbformat3(raw)
    if not isinstance(raw, dict) or not isinstance(raw.get("cells"), list):
        raise ValueError(f"raw is not a readable notebook: no list of cells (got {_validate.show(raw)})")
    nb = nbformat.v4.new_notebook()
    for index, cell in enumerate(raw["cells"]):
        if not isinstance(cell, dict):
            continue
        source = cell.get("source", "")
        if isinstance(source, list):
            source = "".join(s for s in source if isinstance(s, str))
        if not isinstance(source, str):
            source = ""
        kind = cell.get("cell_type")
        if kind == "code":
            new = nbformat.v4.new_code_cell(source)
        elif kind == "markdown":
            new = nbformat.v4.new_markdown_cell(source)
        else:  # raw and unknown cells do not run
            continue
        cid = cell.get("id")
        new["id"] = cid if isinstance(cid, str) and _VALID_ID.match(cid) else f"sub-{index}"
        new.metadata["dpg_origin"] = index
        nb.cells.append(new)
    return nb


def _from_nbformat3(raw: dict) -> dict:
    """An nbformat-3 notebook's cells in version 4's shape: worksheets flattened, ``input`` as ``source``,
    heading cells as markdown. Only sources are kept anyway, so nothing else is converted."""
    cells = []
    for sheet in raw["worksheets"]:
        for cell in (sheet.get("cells", []) if isinstance(sheet, dict) else []):
            if not isinstance(cell, dict):
                continue
            kind = cell.get("cell_type")
            if kind == "code":
                cells.append({"cell_type": "code", "source": cell.get("input", "")})
            elif kind == "heading":
                text = cell.get("source", "")
                text = "".join(text) if isinstance(text, list) else text
                level = cell.get("level", 1)
                level = level if isinstance(level, int) and 1 <= level <= 6 else 1
                cells.append({"cell_type": "markdown", "source": "#" * level + " " + (text if isinstance(text, str) else "")})
            elif kind == "markdown":
                cells.append({"cell_type": "markdown", "source": cell.get("source", "")})
    return {"cells": cells}


def restore_checks(submission: nbformat.NotebookNode, master: nbformat.NotebookNode) -> nbformat.NotebookNode:
    """A copy of ``submission`` with every check cell of ``master`` put back.

    The student's check cells of an exercise (found by the master's cell id, or by a first line
    ``# Check Exercise N.k``) are dropped, and the master's check goes where the student's was, but never
    above the submission's copy of the nearest master cell before it (found by cell id): a check moved above
    its exercise runs after it, and cells a student added between an exercise and its check still run first.
    Without either, the check goes at the end.
    """
    check_notebook_node(submission, "submission")
    check_notebook_node(master, "master")
    graded = copy.deepcopy(submission)
    cells = graded.cells

    def label_of(cell):
        if cell.get("cell_type") != "code":
            return None
        first = _CHECK_FIRST_LINE.match(cell.source)
        if first:
            return first.group(1)
        return check_cell_exercise(cell.source) if is_check(cell) else None

    for position, master_cell in enumerate(master.cells):
        if not is_check(master_cell):
            continue
        restored = copy.deepcopy(master_cell)
        restored.outputs, restored.execution_count = [], None
        label = check_cell_exercise(master_cell.source)
        theirs = [i for i, c in enumerate(cells)
                  if c.get("id") == master_cell.get("id") or (label and label_of(c) == label)]
        if theirs:
            restored.metadata["dpg_origin"] = cells[theirs[0]].metadata.get("dpg_origin")
            for i in reversed(theirs):
                del cells[i]
        anchor = None
        for previous in reversed(master.cells[:position]):
            found = [i for i, c in enumerate(cells) if c.get("id") == previous.get("id")]
            if found:
                anchor = found[0] + 1
                break
        # never above the master's preceding cell; lower where the student put it (cells they added between)
        if theirs:
            anchor = theirs[0] if anchor is None else max(anchor, theirs[0])
        cells.insert(len(cells) if anchor is None else anchor, restored)
    ids = [c.get("id") for c in cells]
    if len(set(ids)) != len(ids):  # a restored check may reuse an id the student gave another cell
        for index, cell in enumerate(cells):
            cell["id"] = f"graded-{index}"
    return graded


def find_master(name: str, masters: Path) -> Path | None:
    """The master for a submitted file name: the same name, else the same ``NN-`` prefix."""
    name = _validate.string(name, "name", empty=False, what="a submitted notebook's file name")
    masters = _existing_dir(masters, "masters")
    exact = masters / name
    if exact.exists():
        return exact
    prefix = re.match(r"^(\d+)", name)
    if prefix:
        same = sorted(masters.glob(f"{prefix.group(1)}-*.ipynb"))
        if len(same) == 1:
            return same[0]
    return None


def find_submissions(root) -> list[tuple[str, Path]]:
    """``(submission, path)`` for every notebook under ``root``: a sub-folder per student, or loose notebooks."""
    root = _existing_dir(root, "root")
    found = []
    for path in sorted(root.rglob("*.ipynb")):
        if ".ipynb_checkpoints" in path.relative_to(root).parts:
            continue
        parent = path.parent.relative_to(root)
        found.append((str(parent) if str(parent) != "." else path.stem, path))
    return found


def _existing_dir(value, name: str) -> Path:
    path = _validate.path(value, name)
    if not path.is_dir():
        raise ValueError(f"{name} must be an existing folder, got {str(path)!r}")
    return path


def check_timeout(timeout) -> int:
    """``timeout`` as whole seconds per cell; refuses 0, negatives, NaN and non-numbers."""
    if isinstance(timeout, bool) or not isinstance(timeout, (int, float)) or not timeout > 0 or timeout != timeout:
        raise ValueError(f"timeout must be a positive number of seconds per cell, got {timeout!r}; try --timeout 300")
    if timeout == float("inf"):
        raise ValueError("timeout must be finite (an infinite loop would hang grading), got inf; try --timeout 300")
    return max(1, int(round(timeout)))


def check_jobs(jobs) -> int:
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ValueError(f"jobs must be an integer >= 1 (parallel notebooks), got {jobs!r}; try --jobs 2")
    return jobs


def label_key(label: str):
    """How exercise labels sort: ``"2.10"`` after ``"2.9"``; anything else last."""
    _validate.string(label, "label", what="an exercise label such as '1.2'")
    return tuple(int(p) for p in label.split(".")) if re.match(r"^\d+\.\d+$", label) else (10**9,)
