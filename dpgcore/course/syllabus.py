"""The syllabus as data: its introduction and one row per notebook, read from ``course/syllabus.md``.

The course website (``site``) builds its index from these rows: each notebook's goals, exercises,
prerequisites and time, in the order the syllabus gives them.
"""

from __future__ import annotations

from typing import NamedTuple

from dpgcore import _validate

__all__ = ["SyllabusRow", "read_syllabus"]


class SyllabusRow(NamedTuple):
    """One row of the syllabus table; the cells are Markdown."""

    number: str  # "00", "01", ...; or what the first column says ("later")
    notebook: str  # the name without number and extension, e.g. "dpg-theorem"
    goals: str
    exercises: str
    prerequisites: str
    time: str


def _split_row(line: str) -> list[str]:
    """Cells of one Markdown table row; a ``|`` inside backticks or written ``\\|`` stays in its cell."""
    cells, current, in_code, i = [], [], False, 0
    body = line.strip()
    body = body[1:] if body.startswith("|") else body
    while i < len(body):
        ch = body[i]
        if ch == "\\" and i + 1 < len(body) and body[i + 1] == "|":
            current.append("|")
            i += 2
            continue
        if ch == "`":
            in_code = not in_code
        if ch == "|" and not in_code:
            cells.append("".join(current).strip())
            current = []
        else:
            current.append(ch)
        i += 1
    if "".join(current).strip():
        cells.append("".join(current).strip())
    return cells


def read_syllabus(path) -> tuple[str, list[SyllabusRow]]:
    """The syllabus's introduction (the prose before its table) and its rows.

    The table is the first one whose header has a ``notebook`` column; the
    other columns are found by their header words (``able`` for the goals,
    ``exercise``, ``prereq``, ``time``), so columns may be reordered. A
    missing syllabus gives ``("", [])`` (a site may be built without one); a value that is no path is refused.
    """
    path = _validate.path(path, "path")
    if not path.is_file():
        return "", []
    lines = path.read_text(encoding="utf-8").splitlines()
    intro, rows, header = [], [], None
    for line in lines:
        if header is None:
            if line.lstrip().startswith("|") and "notebook" in line.lower():
                header = [h.lower() for h in _split_row(line)]
                continue
            if not line.startswith("# "):  # the page's own title is not part of the introduction
                intro.append(line)
            continue
        if not line.lstrip().startswith("|"):
            break
        cells = _split_row(line)
        if all(set(c) <= set("-: ") for c in cells):  # the |---|---| line
            continue

        def column(*words: str) -> str:
            for index, name in enumerate(header):
                if any(w in name for w in words) and index < len(cells):
                    return cells[index]
            return ""

        rows.append(
            SyllabusRow(
                number=cells[0] if cells else "",
                notebook=column("notebook"),
                goals=column("able", "goal"),
                exercises=column("exercise"),
                prerequisites=column("prereq"),
                time=column("time"),
            )
        )
    return "\n".join(intro).strip(), rows
