"""Every released notebook fails at its exercises, each check on its own.

The masters themselves are graded as a student's submission (tests/test_grading_masters.py), which proves
every cell runs and every check passes on the solutions; that test also grades the released notebooks of
``RELEASED_GRADED`` (0 points, each check failing by its own assertion), so this one runs the others.
"""

import nbformat
import pytest
from nbclient import NotebookClient

from dpgcore.course import release

from conftest import NOTEBOOKS, RELEASED_GRADED

STUDENT_NOTEBOOKS = sorted(p for p in NOTEBOOKS.glob("*.ipynb") if p.stem not in RELEASED_GRADED)


def _errors(nb):
    """(cell, error output) for every code cell that raised."""
    found = []
    for cell in nb.cells:
        if cell.cell_type == "code":
            for out in cell.get("outputs", []):
                if out.get("output_type") == "error":
                    found.append((cell, out))
    return found


@pytest.mark.parametrize("path", STUDENT_NOTEBOOKS, ids=lambda p: p.name)
def test_released_notebook_fails_at_its_exercises_and_every_check_fails(path, monkeypatch):
    # The labs' training budgets do not affect whether a check fails; a tenth of them keeps the suite short.
    # (The masters run at the default scale, graded in tests/test_grading_masters.py.)
    monkeypatch.setenv("DPGCORE_SCALE", "0.1")
    nb = nbformat.read(path, as_version=4)
    NotebookClient(nb, timeout=300, kernel_name="python3", allow_errors=True,
                   resources={"metadata": {"path": str(path.parent)}}).execute()
    errors = _errors(nb)
    assert errors, f"{path.name}: the unsolved notebook ran without an error"
    first_cell, first = errors[0]
    assert first["ename"] in ("NotImplementedError", "CheckFailed") and "Exercise" in first["evalue"], (
        f"{path.name}: the first error is {first['ename']}: {first['evalue']} in cell {first_cell.id}, not at an exercise"
    )
    # the summary cell (the last) ran every check again without stopping: none passes
    n = sum("check" in c.metadata.get("tags", []) for c in nb.cells)
    shown = "".join(o.get("text", "") for o in nb.cells[-1].get("outputs", []) if o.get("output_type") == "stream")
    assert shown.strip().splitlines()[-1].startswith(f"0 of {n} exercises pass, 0 of "), f"{path.name}: {shown}"
    failed_checks = {c.id: out for c, out in errors if "check" in c.metadata.get("tags", [])}
    for cell in nb.cells:
        if "check" not in cell.metadata.get("tags", []):
            continue
        label = release.check_cell_exercise(cell.source)
        assert cell.id in failed_checks, f"{path.name}: the check of Exercise {label} passed on the unsolved notebook"
        out = failed_checks[cell.id]
        assert out["ename"] == "CheckFailed" and f"Exercise {label}" in out["evalue"], (
            f"{path.name}: the check of Exercise {label} failed with {out['ename']}: {out['evalue']}"
        )
