"""The student's side of grading: ``dpg-course check`` and the notebooks' summary cell agree, exercise by exercise.

Notebook 00 (three exercises, seconds to run) stands for all: released (0 of 3), a master with one exercise
put back to its stub (2 of 3, exit code 1), the master (3 of 3, exit code 0), and a released copy whose check
cells were edited or deleted (``changed``, ``missing``). The summary cell's table must be the same text as the
command's. The masters' and released notebooks' summary lines are checked where they are already executed
(tests/test_grading_masters.py, tests/test_notebooks.py).
"""

from __future__ import annotations

import contextlib
import io

import nbformat
import pytest

from dpgcore._summary import format_summary
from dpgcore.course import cli, release, selfcheck

from conftest import MASTERS, NOTEBOOKS

NAME = "00-autodiff-and-gradient-checks.ipynb"


def _summary_output(nb) -> str:
    cell = next(c for c in nb.cells if c.get("id") == "summary")
    return "".join(o.get("text", "") for o in cell.outputs if o.get("output_type") == "stream").rstrip("\n")


def _partly_solved(tmp_path):
    """The master with Exercise 0.2's cell back to its released stub."""
    master, released = (nbformat.read(d / NAME, as_version=4) for d in (MASTERS, NOTEBOOKS))
    stub = {c.id: c for c in released.cells}
    for cell in master.cells:
        if cell.cell_type == "code" and "raise NotImplementedError(\"Exercise 0.2\")" in stub[cell.id].source:
            cell.source = stub[cell.id].source
            break
    else:
        raise AssertionError("no stub of Exercise 0.2 in the released notebook")
    path = tmp_path / NAME
    nbformat.write(master, path)
    return path


def _check(*argv):
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        code = cli.main(["check", *map(str, argv)])
    return code, printed.getvalue()


@pytest.mark.parametrize("which,passing", [("released", 0), ("partly solved", 2), ("master", 3)])
def test_check_command_and_summary_cell_print_the_same_table(which, passing, tmp_path, monkeypatch):
    path = {"released": NOTEBOOKS / NAME, "master": MASTERS / NAME}.get(which) or _partly_solved(tmp_path)
    before = path.read_bytes()
    executed = []
    run = selfcheck.execute
    monkeypatch.setattr(selfcheck, "execute", lambda *a, **k: executed.append(run(*a, **k)) or executed[-1])
    code, printed = _check(path)  # the command, which executes the notebook once
    nb, stopped, _ = executed[0]
    results = selfcheck.verdicts(nb, nbformat.read(NOTEBOOKS / NAME, as_version=4), stopped)
    assert [r.label for r in results] == ["0.1", "0.2", "0.3"] and not stopped
    assert sum(r.status == "passed" for r in results) == passing
    assert format_summary(results).endswith(f"{passing} of 3 exercises pass, {passing} of 3 points")
    assert _summary_output(nb) == format_summary(results)  # the notebook's last cell says the same, line for line
    if which == "partly solved":
        assert [r.status for r in results] == ["passed", "failed", "passed"]
        assert "Exercise 0.2 is not done yet" in results[1].message
    assert code == (0 if passing == 3 else 1)
    assert printed.splitlines()[0].startswith(f"{path} (executed in ") and format_summary(results) in printed
    assert path.read_bytes() == before  # the student's file is read, never written


def test_edited_and_deleted_check_cells_are_named(tmp_path):
    nb = nbformat.read(NOTEBOOKS / NAME, as_version=4)
    checks = [c for c in nb.cells if "check" in c.metadata.get("tags", [])]
    checks[0].source = checks[0].source.splitlines()[0] + "\npass  # the check, switched off"
    nb.cells.remove(checks[1])
    path = tmp_path / NAME
    nbformat.write(nb, path)
    code, printed = _check(path)
    assert code == 1
    rows = {line.split()[0]: line for line in printed.splitlines()[1:4]}
    assert "0/1  changed" in rows["0.1"] and "restore it as released" in rows["0.1"], printed
    assert "0/1  missing" in rows["0.2"] and "copy it back" in rows["0.2"], printed
    assert "0/1  failed" in rows["0.3"] and "Exercise 0.3 is not done yet" in rows["0.3"], printed
    assert "0 of 3 exercises pass, 0 of 3 points" in printed


@pytest.mark.parametrize("argv,phrase", [
    (["missing.ipynb"], "does not exist"),
    (["notes.txt"], "is not an .ipynb file"),
    (["empty-folder"], "holds no .ipynb notebook"),
    (["broken.ipynb"], "cannot be read as a notebook"),
    ([NAME, "--timeout", "0"], "--timeout must be"),
])
def test_bad_input_is_refused_in_one_line(argv, phrase, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "notes.txt").write_text("not a notebook")
    (tmp_path / "empty-folder").mkdir()
    (tmp_path / "broken.ipynb").write_text("{ not json")
    (tmp_path / NAME).write_bytes((NOTEBOOKS / NAME).read_bytes())
    assert cli.main(["check", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("dpg-course check: ") and phrase in err and len(err.splitlines()) == 1, err


def test_every_notebook_ends_with_a_summary_of_all_its_checks():
    # the summary cell runs each check cell's own call, with the check cell's points, in the notebook's order
    for path in sorted(MASTERS.glob("*.ipynb")):
        nb = nbformat.read(path, as_version=4)
        entries = [(release.check_cell_exercise(c.source), c.metadata["points"], c.source.strip().splitlines()[-1].strip())
                   for c in nb.cells if "check" in c.metadata.get("tags", [])]
        summary = nb.cells[-1]
        assert summary.get("id") == "summary" and summary.source.lstrip("# \n").count("checks.summary([") == 1, path.name
        for label, points, call in entries:
            assert f'("{label}", {points}, lambda: {call}),' in summary.source, f"{path.name}: {label} not in the summary"
        assert summary.source.count("lambda:") == len(entries), path.name


def test_the_summary_cell_run_alone_says_not_run_and_raises_nothing():
    # a student who restarts the kernel and runs only the first and the last cell
    from nbclient import NotebookClient

    nb = nbformat.read(NOTEBOOKS / NAME, as_version=4)
    alone = nbformat.v4.new_notebook(metadata=nb.metadata)
    alone.cells = [next(c for c in nb.cells if c.cell_type == "code"), nb.cells[-1]]
    NotebookClient(alone, timeout=120, kernel_name="python3", resources={"metadata": {"path": str(NOTEBOOKS)}}).execute()
    rows = _summary_output(alone).splitlines()
    assert rows[-1] == "0 of 3 exercises pass, 0 of 3 points"
    assert all("not run" in row and "run the cells above" in row for row in rows[:-1]), rows
