"""The promise grading starts from: every master, handed in as a student's submission, earns full points.

All 14 masters are graded as one student's folder with ``dpg-course grade --jobs 2`` (the command an
instructor runs); every exercise must pass with no message and no cell of the graded notebooks may raise.
The labs train at a tenth of their budgets (``DPGCORE_SCALE=0.1``, as tests/test_sections.py and
tests/test_notebooks.py run them): whether a check passes does not depend on how long an agent trained (the
checks call the student's functions on their own inputs), and at the default scale this run alone took over
ten minutes of the suite's twenty. The masters at their default budgets are timed by ``make bench``
(benchmarks/bench_masters.py, against the 120 s each may take). This run also stands in for running the
masters under nbmake (it runs every master cell, plus the grader's guard and restored checks). Then one
released notebook per room of the library the course teaches is graded: 0 points, ``failed``, never
``tampered``.
"""

import contextlib
import csv
import io
import time

import nbformat
import pytest

from dpgcore.course import cli, grading

from conftest import MASTERS, NOTEBOOKS, RELEASED_GRADED

MASTER_PATHS = sorted(MASTERS.glob("*.ipynb"))
RELEASED = RELEASED_GRADED  # one per room of the library (conftest)


def _cell_errors(folder):
    """(notebook, first line of the cell, error) for every cell of the executed graded notebooks that raised."""
    found = []
    for path in sorted(folder.rglob("*.ipynb")):
        for cell in nbformat.read(path, as_version=4).cells:
            for out in cell.get("outputs", []) if cell.cell_type == "code" else []:
                if out.get("output_type") == "error":
                    found.append((path.name, cell.source.split("\n", 1)[0][:60], f"{out['ename']}: {out['evalue']}"[:300]))
    return found


@pytest.fixture(scope="module")
def masters_graded(tmp_path_factory, monkeypatch_module):
    monkeypatch_module.setenv("DPGCORE_SCALE", "0.1")  # a tenth of the labs' budgets (see above)
    root = tmp_path_factory.mktemp("class")
    (root / "instructor").mkdir()
    for path in MASTER_PATHS:
        (root / "instructor" / path.name).write_bytes(path.read_bytes())
    work, out = tmp_path_factory.mktemp("work"), tmp_path_factory.mktemp("out")
    printed = io.StringIO()
    start = time.perf_counter()
    with contextlib.redirect_stdout(printed):
        code = cli.main(["grade", str(root), "--jobs", "2", "--workdir", str(work), "--csv", str(out / "grades.csv"),
                         "--gradebook", str(out / "gradebook.csv"), "--feedback", str(out / "feedback")])
    seconds = time.perf_counter() - start
    monkeypatch_module.delenv("DPGCORE_SCALE", raising=False)
    print(printed.getvalue())  # shown with -rA or on failure: each master's points and the wall time
    print(f"graded 14 masters in {seconds:.1f} s")
    with open(out / "grades.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    return {"code": code, "rows": rows, "seconds": seconds, "work": work, "printed": printed.getvalue()}


@pytest.fixture(scope="module")
def monkeypatch_module():
    with pytest.MonkeyPatch.context() as patch:
        yield patch


@pytest.mark.xdist_group("graded-masters")  # one worker grades them once (module fixture)
def test_every_master_graded_as_a_submission_earns_every_point(masters_graded):
    rows = masters_graded["rows"]
    assert masters_graded["code"] == 0
    assert {r["notebook"] for r in rows} == {p.name for p in MASTER_PATHS}
    exercises = {(r["notebook"], r["exercise"]) for r in rows}
    expected = {(p.name, e.label) for p in MASTER_PATHS
                for e in grading.master_exercises(nbformat.read(p, as_version=4), p.name)}
    assert exercises == expected and len(rows) == len(expected)
    wrong = [f"{r['notebook']} {r['exercise']}: {r['points']}/{r['max_points']} {r['status']} {r['message']}"
             for r in rows if r["status"] != "passed" or r["points"] != r["max_points"] or r["message"]]
    assert not wrong, "\n".join(wrong)


@pytest.mark.xdist_group("graded-masters")  # one worker grades them once (module fixture)
def test_no_cell_of_a_graded_master_raises(masters_graded):
    # what running the masters under nbmake proved: every cell runs, not only the checks
    errors = _cell_errors(masters_graded["work"])
    assert not errors, errors


def summary_line(nb) -> str:
    """The totals line the notebook's last cell (``checks.summary``) printed."""
    cell = next(c for c in nb.cells if c.cell_type == "code" and "checks.summary([" in c.source)
    return "".join(o.get("text", "") for o in cell.get("outputs", []) if o.get("output_type") == "stream").strip().splitlines()[-1]


@pytest.mark.xdist_group("graded-masters")  # one worker grades them once (module fixture)
def test_each_graded_master_summary_cell_counts_every_exercise(masters_graded):
    # the student's own "k of n" (tests/test_selfcheck.py) says n of n on every solved notebook
    executed = sorted(masters_graded["work"].rglob("*.ipynb"))
    assert len(executed) == len(MASTER_PATHS)
    for path in executed:
        nb = nbformat.read(path, as_version=4)
        n = sum("check" in c.metadata.get("tags", []) for c in nbformat.read(MASTERS / path.name, as_version=4).cells)
        points = sum(c.metadata["points"] for c in nbformat.read(MASTERS / path.name, as_version=4).cells
                     if "check" in c.metadata.get("tags", []))
        assert summary_line(nb) == f"{n} of {n} exercises pass, {points} of {points} points", path.name


@pytest.mark.xdist_group("graded-masters")  # one worker grades them once (module fixture)
def test_the_grade_command_prints_a_full_line_per_master(masters_graded):
    table = masters_graded["printed"].splitlines()
    lines = [l for l in table if l.startswith("instructor ")]
    assert len(lines) == len(MASTER_PATHS) == 14
    for line in lines:
        got, top = line.split()[2].split("/")
        assert got == top and " passed" in line, line
    assert any(l.startswith("14 of 14 notebooks fully solved") for l in table), table


@pytest.fixture(scope="module")
def released_graded(tmp_path_factory, monkeypatch_module):
    # whether a check fails does not depend on the labs' budgets; a tenth of them keeps this short
    monkeypatch_module.setenv("DPGCORE_SCALE", "0.1")
    root = tmp_path_factory.mktemp("released")
    (root / "student").mkdir()
    for stem in RELEASED:
        (root / "student" / f"{stem}.ipynb").write_bytes((NOTEBOOKS / f"{stem}.ipynb").read_bytes())
    rows = grading.grade(root, MASTERS, jobs=2, timeout=300)
    monkeypatch_module.delenv("DPGCORE_SCALE", raising=False)
    return rows


@pytest.mark.xdist_group("graded-released")  # the other worker, at the same time
def test_released_notebooks_score_nothing_and_are_never_called_tampered(released_graded):
    rows = released_graded
    assert {r.notebook for r in rows} == {f"{s}.ipynb" for s in RELEASED}
    assert sum(r.points for r in rows) == 0
    odd = [f"{r.notebook} {r.exercise}: {r.status} {r.message}" for r in rows if r.status != "failed"]
    assert not odd, "\n".join(odd)
    assert all(f"Exercise {r.exercise}" in r.message for r in rows)
    # each check failed by its own assertion, not by an error that escaped it (a NameError, a crash): what
    # tests/test_notebooks.py checks for the released notebooks not graded here
    escaped = [f"{r.notebook} {r.exercise}: {r.message}" for r in rows if "the check stopped with" in r.message]
    assert not escaped, "\n".join(escaped)
