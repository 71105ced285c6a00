"""Every section of every master runs on its own after a kernel restart.

A section is the cells from one markdown ``## `` heading to the next. Each
section runs in a fresh kernel after the notebook's first code cell (its
imports and problem set-up) and nothing else, so a student who restarts the
kernel and jumps to an exercise finds its check cell working. Every section
of every notebook runs, the labs' training sections too (a section that uses
another's runs must train its own when they are missing), at
``DPGCORE_SCALE=0.1``.

A second test runs each released notebook's first section with a check the
same way, under ``%xmode Verbose`` (the most a student can ask IPython to
show), and checks that a failing check shows one short message: no frame and
no source line of the check, whose code holds the reference.
"""

from __future__ import annotations

import re

import nbformat
import pytest
from nbclient import NotebookClient

from conftest import MASTERS, NOTEBOOKS

HEADING = re.compile(r"^## ", re.MULTILINE)
ANSI = re.compile(r"\x1b\[[0-9;]*m")


def sections(nb):
    """``(title, cells)`` for every ``## `` section that has code, after the first code cell."""
    found, current, title = [], None, None
    for cell in nb.cells:
        if cell.cell_type == "markdown" and HEADING.search(cell.source):
            if current:
                found.append((title, current))
            title = HEADING.split(cell.source)[-1].splitlines()[0].strip()
            current = [cell]
        elif current is not None:
            current.append(cell)
    if current:
        found.append((title, current))
    return [(t, cells) for t, cells in found if any(c.cell_type == "code" for c in cells)]


def _first_code(nb):
    return next(c for c in nb.cells if c.cell_type == "code")


def _cases():
    cases = []
    for path in sorted(MASTERS.glob("*.ipynb")):
        nb = nbformat.read(path, as_version=4)
        for index, (title, cells) in enumerate(sections(nb)):
            if title == "Before you hand in":  # the summary of the checks: its cell alone is tests/test_selfcheck.py's
                continue
            cases.append(pytest.param(path, index, id=f"{path.stem[:2]}-s{index + 1}-{title[:30]}"))
    return cases


def _run_alone(path, cells, allow_errors=False, before=()):
    nb = nbformat.read(path, as_version=4)
    alone = nbformat.v4.new_notebook(metadata=nb.metadata)
    alone.cells = [_first_code(nb)] + [nbformat.v4.new_code_cell(source) for source in before] + cells
    NotebookClient(alone, timeout=600, kernel_name="python3", allow_errors=allow_errors,
                   resources={"metadata": {"path": str(path.parent)}}).execute()
    return alone


@pytest.mark.parametrize("path,index", _cases())
def test_section_runs_alone_after_the_imports_cell(path, index, monkeypatch):
    monkeypatch.setenv("DPGCORE_SCALE", "0.1")
    nb = nbformat.read(path, as_version=4)
    title, cells = sections(nb)[index]
    # raises CellExecutionError naming the cell and the missing name if the section needs another section
    _run_alone(path, cells)


RELEASED = sorted(NOTEBOOKS.glob("*.ipynb"))


@pytest.mark.parametrize("path", RELEASED, ids=lambda p: p.name[:2])
def test_failing_check_shows_one_message_without_traceback(path, monkeypatch):
    monkeypatch.setenv("DPGCORE_SCALE", "0.1")
    nb = nbformat.read(path, as_version=4)
    title, cells = next((t, cs) for t, cs in sections(nb) if any("check" in c.metadata.get("tags", []) for c in cs))
    ran = _run_alone(path, cells, allow_errors=True, before=["%xmode Verbose"])
    outputs = [out for c in ran.cells if "check" in c.metadata.get("tags", []) for out in c.get("outputs", [])
               if out.get("output_type") == "error"]
    assert outputs, f"{path.name}: no check failed in section '{title}'"
    for out in outputs:
        shown = ANSI.sub("", "\n".join(out["traceback"]))
        assert "dpgcore" not in shown and "site-packages" not in shown and "File " not in shown, shown
        assert len(shown.strip().splitlines()) <= 3, f"{path.name}: the failure shows more than the message:\n{shown}"
        assert out["ename"] == "CheckFailed" and shown.startswith("CheckFailed: Exercise"), shown
