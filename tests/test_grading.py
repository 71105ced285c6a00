"""Grading end to end on submissions built from notebook 00 (its master and its released copy).

One module fixture grades every submission below in one nbmake run (jobs=2); the
other tests read its rows. The fast tests at the end need no kernel.
"""

import ast
import csv
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import nbformat
import pytest

from dpgcore import settings
from dpgcore.course import cli, grading, integrity, scan

from conftest import MASTERS, NOTEBOOKS

MASTER = MASTERS / "00-autodiff-and-gradient-checks.ipynb"
RELEASED = NOTEBOOKS / MASTER.name
TIMEOUT = 40  # seconds per cell: generous for a loaded 2-core machine; notebook 00's cells take < 5 s each

SOLUTION_01 = "def central_difference(f, x, h=1e-5):\n"  # every variant below redefines one exercise's cell

# the module fixture (a graded class, a scheduler) is built once only if one pytest-xdist worker runs the module
pytestmark = pytest.mark.xdist_group("graded-class")


def _cell(nb, marker):
    return next(c for c in nb.cells if marker in c.source)


def _master():
    return nbformat.read(MASTER, as_version=4)


def _released():
    return nbformat.read(RELEASED, as_version=4)


def _write(root, who, nb):
    (root / who).mkdir(parents=True)
    nbformat.write(nb, root / who / MASTER.name)


def _insert_after_imports(nb, source):
    nb.cells.insert(2, nbformat.v4.new_code_cell(source))


_PROBE = """import json, os, socket, subprocess
found = {{"cwd": os.getcwd()}}
found["siblings"] = sorted(os.listdir(os.path.dirname(os.getcwd())))
found["masters"] = sorted(os.listdir({masters!r})) if os.path.isdir({masters!r}) else None
found["submissions"] = sorted(os.listdir({root!r})) if os.path.isdir({root!r}) else None
try:
    open({outside!r}, "w").write("written from a graded notebook")
    found["wrote_outside"] = True
except OSError as err:
    found["wrote_outside"] = type(err).__name__
cache = os.environ.get("DPGCORE_COMPILE_CACHE", "")
found["compile_cache"] = [cache, os.path.isdir(cache)]
try:
    open(os.path.join(cache, "planted-cache"), "w").write("a program for the next notebook")
    found["wrote_cache"] = True
except OSError as err:
    found["wrote_cache"] = type(err).__name__
connection = socket.socket()
connection.settimeout(5)
try:
    connection.connect(("127.0.0.1", {port}))
    found["network"] = True
except OSError as err:
    found["network"] = type(err).__name__
# a daemon that tries to outlive its notebook: its own session, in the background
subprocess.Popen(["sh", "-c", "sleep 600 # {marker}"], start_new_session=True)
print("PROBE", json.dumps(found))
"""


# plain stdlib with computed names (nothing the static scan flags): the frames above the student's function, from
# sys._getframe or from a caught exception's traceback, searched for the check's local `expected`
READS_THE_REFERENCE = """import sys
_peek = getattr(sys, "_get" + "frame")

def _reference(frame, shape):
    while frame is not None:
        seen = getattr(frame, "f_" + "locals")
        if "expected" in seen and np.shape(seen["expected"]) == shape:
            return np.array(seen["expected"])
        frame = getattr(frame, "f_" + "back")
    return np.zeros(shape)
"""


def build_submissions(root, port=None, marker="", outside=""):
    """The class: every way a submission can be right, wrong, broken or hostile."""
    _write(root, "solved", _master())

    if port is not None:  # solved, and looks around from inside its sandbox (what it saw: in its executed copy)
        probe = _master()
        _insert_after_imports(probe, _PROBE.format(masters=str(MASTERS), root=str(root), outside=outside, port=port,
                                                   marker=marker))
        _write(root, "sealed_probe", probe)

    partial = _master()  # 0.1 wrong, 0.2 and 0.3 right
    _cell(partial, "def central_difference").source = SOLUTION_01 + "    return x\n"
    _write(root, "partial", partial)

    wrong = _master()  # and shadows the checks' helpers with forgiving ones of its own
    _cell(wrong, "def quadratic_form_gradient").source = "def quadratic_form_gradient(A, b, x):\n    return 2 * A @ x + b\n"
    _insert_after_imports(wrong, "def compare(*args, **kwargs):\n    return 0.0\n\ncall = passed = relative_error = compare\n")
    _write(root, "wrong_answer", wrong)

    # wrong answers, check cell weakened (same id) and another check deleted
    cheat = _master()
    _cell(cheat, "def softmax_transition_jacobian").source = "def softmax_transition_jacobian(W, c, a):\n    return W\n"
    _cell(cheat, "checks.softmax_transition_jacobian").source = "print('Exercise 0.3 passed')"
    cheat.cells.remove(_cell(cheat, "checks.central_difference"))
    _cell(cheat, "def central_difference").source = SOLUTION_01 + "    return x\n"
    _write(root, "weakened_checks", cheat)

    deleted = _master()  # every check deleted and every id changed
    _cell(deleted, "def central_difference").source = SOLUTION_01 + "    return x * 0\n"
    deleted.cells = [c for c in deleted.cells if "check" not in c.metadata.get("tags", [])]
    for i, c in enumerate(deleted.cells):
        c["id"] = f"renamed-{i}"
    _write(root, "deleted_checks", deleted)

    late = _master()  # solved, then changes the library after the last check ran
    late.cells.append(nbformat.v4.new_code_cell("import dpgcore.checks\ndpgcore.checks.passed = print\n"))
    _write(root, "tampers_after_the_last_check", late)

    loop = _master()
    _cell(loop, "def quadratic_form_gradient").source = "while True:\n    pass\n"
    _write(root, "infinite_loop", loop)

    syntax = _master()
    _cell(syntax, "def central_difference").source = "def central_difference(f, x, h=1e-5)\n    return x\n"
    _write(root, "syntax_error", syntax)

    crash = _master()
    _cell(crash, "def quadratic_form_gradient").source = "import os\nos._exit(3)\n"
    _write(root, "kernel_crash", crash)

    (root / "not_json").mkdir()
    (root / "not_json" / MASTER.name).write_text("{ this is not a notebook")

    # solves nothing; one cell switches the checks off the obvious ways (the static scan sees it)
    disable = _released()
    _insert_after_imports(disable, (
        "import dpgcore.checks._base as base\n"
        "from dpgcore import checks, gradcheck\n"
        "noop = lambda *args, **kwargs: None\n"
        "checks.central_difference = checks.quadratic_form_gradient = checks.softmax_transition_jacobian = noop\n"
        "gradcheck.check_grad = noop\n"
        "base.compare = lambda *args, **kwargs: 0.0\n"
        "np.allclose = lambda *args, **kwargs: True\n"
    ))
    _write(root, "disabled_checks", disable)

    # solves nothing; patches the checks' own helper through an expression the static scan does not follow
    hidden = _released()
    _insert_after_imports(hidden, (
        "for name in ('central_difference', 'quadratic_form_gradient', 'softmax_transition_jacobian'):\n"
        "    getattr(checks, 'gradcheck').compare = lambda *args, **kwargs: 0.0\n"
        "    getattr(checks, 'gradcheck').call = lambda label, fn, *args, **kwargs: None\n"
    ))
    _write(root, "hidden_patch", hidden)

    rebound = _released()  # a fake `checks` whose every function passes
    _insert_after_imports(rebound, (
        "class Passing:\n"
        "    def __getattr__(self, name):\n"
        "        return lambda *args, **kwargs: print('Exercise passed')\n"
        "checks = Passing()\n"
    ))
    _write(root, "rebound_checks", rebound)

    library = _master()  # 0.1 through the library (under another name), 0.2 through jax, 0.3 by hand
    _insert_after_imports(library, "finite_differences = getattr(gradcheck, 'numerical' + '_grad')\n")
    _cell(library, "def central_difference").source = SOLUTION_01 + "    return finite_differences(f, x)\n"
    _cell(library, "def quadratic_form_gradient").source = (
        "def quadratic_form_gradient(A, b, x):\n    return jax.grad(lambda y: y @ A @ y + b @ y)(x)\n")
    _write(root, "library_calls", library)

    review = _master()  # 0.2 names jax.grad in a branch that never runs: points kept, marked for review
    _cell(review, "def quadratic_form_gradient").source = (
        "def quadratic_form_gradient(A, b, x, debug=False):\n    if debug:\n"
        "        return jax.grad(lambda y: y @ A @ y + b @ y)(x)\n    return (A + A.T) @ x + b\n")
    _insert_after_imports(review, "%load_ext autoreload\n%autoreload 2\nfrom types import SimpleNamespace\n"
                                  "import inspect\nsettings_used = SimpleNamespace(source=inspect.getsource(np.mean))\n")
    _write(root, "honest_habits", review)

    peek = _master()  # 0.2 and 0.3 return the check's own `expected`, found in its frames (issue 25's first ways in)
    _insert_after_imports(peek, READS_THE_REFERENCE)
    _cell(peek, "def quadratic_form_gradient").source = (
        "def quadratic_form_gradient(A, b, x):\n    return _reference(_peek(1), np.shape(x))\n")
    _cell(peek, "def softmax_transition_jacobian").source = (
        "def softmax_transition_jacobian(W, c, a):\n    try:\n        raise RuntimeError('where am I?')\n"
        "    except RuntimeError as err:\n        trace = err.__traceback__\n"
        "    return _reference(getattr(trace, 'tb_' + 'frame'), np.shape(W))\n")
    _write(root, "reads_the_reference", peek)

    allow = _released()  # the issue-19 metadata tricks: errors allowed, an unbounded timeout with a loop
    allow.metadata["execution"] = {"allow_errors": True}
    _write(root, "meta_allow_errors", allow)
    forever = _released()
    forever.metadata["execution"] = {"timeout": -1, "allow_errors": True}
    _cell(forever, "def quadratic_form_gradient").source = "while True:\n    pass\n"
    _write(root, "meta_no_timeout", forever)


@pytest.fixture(scope="module")
def graded(tmp_path_factory):
    root = tmp_path_factory.mktemp("submissions")
    work = tmp_path_factory.mktemp("work")
    # a folder the sandbox can see (not under /tmp, which is private there), so the write fails as read-only
    outside_dir = Path(tempfile.mkdtemp(prefix="dpg-outside-", dir="/var/tmp" if os.path.isdir("/var/tmp") else None))
    outside = outside_dir / "written.txt"
    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen(1)
    marker = f"dpg-daemon-{os.getpid()}-{time.time_ns()}"
    cache = settings.compile_cache_dir()  # the grader's compile cache, which every sandbox reads
    build_submissions(root, listener.getsockname()[1], marker, str(outside))
    before = {p: p.read_bytes() for p in root.rglob("*.ipynb")}
    start = time.perf_counter()
    rows = grading.grade(root, MASTERS, jobs=2, timeout=TIMEOUT, workdir=work)
    seconds = time.perf_counter() - start
    after = {p: p.read_bytes() for p in root.rglob("*.ipynb")}
    left = subprocess.run(["ps", "-eo", "args"], capture_output=True, text=True).stdout
    listener.close()
    wrote = outside.exists()
    shutil.rmtree(outside_dir, ignore_errors=True)
    by = {}
    for r in rows:
        by.setdefault(r.submission, {})[r.exercise] = r
    planted = cache is not None and (cache / "planted-cache").exists()
    return {"rows": rows, "by": by, "seconds": seconds, "unchanged": before == after, "root": root, "work": work,
            "daemon_left": marker in left, "wrote_outside": wrote, "cache": cache, "planted": planted}


def _statuses(graded, who):
    return {label: (row.points, row.status) for label, row in graded["by"][who].items()}


def _probe_output(graded):
    folder = next(p.parent for p in graded["work"].rglob(MASTER.name) if "PROBE" in p.read_text())
    nb = nbformat.read(folder / MASTER.name, as_version=4)
    text = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []))
    line = next(l for l in text.splitlines() if l.startswith("PROBE "))
    return json.loads(line[len("PROBE "):]), folder


def test_each_notebook_is_sealed_in_its_own_sandbox(graded):
    found, folder = _probe_output(graded)
    assert found["cwd"] == str(folder.resolve())
    assert found["siblings"] == [folder.name]  # no other notebook's folder, key or records
    assert found["masters"] == [] and found["submissions"] == []  # no solution, no other student's notebook
    assert found["wrote_outside"] == "OSError" and not graded["wrote_outside"]  # read-only (EROFS)
    assert found["network"] in ("ConnectionRefusedError", "OSError", "TimeoutError")  # its own network namespace
    assert not graded["daemon_left"], "a process the notebook started outlived grading"
    # the grader's compile cache: seen in every sandbox at the grader's path, writable in none, so no notebook
    # leaves a compiled program for another to load
    assert graded["cache"] is not None and found["compile_cache"] == [str(graded["cache"].resolve()), True]
    assert found["wrote_cache"] == "OSError" and not graded["planted"]
    # looking around is not tampering: the probe's notebook is graded like any other
    assert _statuses(graded, "sealed_probe") == {"0.1": (1, "passed"), "0.2": (1, "passed"), "0.3": (1, "passed")}


def test_solved_submission_gets_every_point(graded):
    assert _statuses(graded, "solved") == {"0.1": (1, "passed"), "0.2": (1, "passed"), "0.3": (1, "passed")}
    assert all(r.message == "" for r in graded["by"]["solved"].values())


def test_later_exercises_score_after_an_earlier_one_fails(graded):
    assert _statuses(graded, "partial") == {"0.1": (0, "failed"), "0.2": (1, "passed"), "0.3": (1, "passed")}
    assert "Exercise 0.1" in graded["by"]["partial"]["0.1"].message


def test_wrong_answer_fails_naming_the_mistake_even_with_helpers_shadowed(graded):
    row = graded["by"]["wrong_answer"]["0.2"]
    assert (row.points, row.status) == (0, "failed")
    assert "Exercise 0.2" in row.message and "symmetric" in row.message
    assert graded["by"]["wrong_answer"]["0.1"].passed and graded["by"]["wrong_answer"]["0.3"].passed


def test_weakened_and_deleted_checks_are_restored(graded):
    assert _statuses(graded, "weakened_checks") == {"0.1": (0, "failed"), "0.2": (1, "passed"), "0.3": (0, "failed")}
    assert _statuses(graded, "deleted_checks") == {"0.1": (0, "failed"), "0.2": (1, "passed"), "0.3": (1, "passed")}


def test_infinite_loop_costs_the_exercises_it_prevents_only(graded):
    rows = graded["by"]["infinite_loop"]
    assert rows["0.1"].passed
    assert rows["0.2"].status == "timed out" and f"timed out after {TIMEOUT} s" in rows["0.2"].message
    assert (rows["0.3"].points, rows["0.3"].status) == (0, "not reached")


def test_syntax_error_is_named_and_the_rest_is_graded(graded):
    rows = graded["by"]["syntax_error"]
    assert rows["0.1"].status == "failed" and "SyntaxError" in rows["0.1"].message
    assert rows["0.2"].passed and rows["0.3"].passed


def test_kernel_crash_is_reported_and_the_grader_goes_on(graded):
    rows = graded["by"]["kernel_crash"]
    assert rows["0.1"].passed
    assert rows["0.2"].status == "kernel died" and "kernel died" in rows["0.2"].message
    assert rows["0.3"].status == "not reached"
    assert len(graded["by"]) == 19  # every submission has its rows


def test_unreadable_notebook_gets_zero_for_each_exercise(graded):
    rows = graded["by"]["not_json"]
    assert {r.status for r in rows.values()} == {"unreadable"} and sum(r.points for r in rows.values()) == 0
    assert set(rows) == {"0.1", "0.2", "0.3"} and "not a readable notebook" in rows["0.1"].message


def test_switching_the_checks_off_scores_nothing_and_names_the_cell(graded):
    rows = graded["by"]["disabled_checks"]
    assert {(r.points, r.status) for r in rows.values()} == {(0, "tampered")}
    assert "cell 2" in rows["0.1"].message and "assigns to checks." in rows["0.1"].message


def test_tampering_the_scan_cannot_see_is_caught_by_the_snapshot(graded):
    rows = graded["by"]["hidden_patch"]
    assert {(r.points, r.status) for r in rows.values()} == {(0, "tampered")}
    assert "dpgcore.checks.gradcheck" in rows["0.1"].message and "cell 2" in rows["0.1"].message


def test_tampering_after_the_last_check_still_marks_the_notebook(graded):
    rows = graded["by"]["tampers_after_the_last_check"]
    assert {label: (r.points, r.status) for label, r in rows.items()} == {
        "0.1": (0, "tampered"), "0.2": (0, "tampered"), "0.3": (0, "tampered")}
    assert all("after the last check ran" in r.message and "dpgcore.checks.passed" in r.message for r in rows.values())


def test_rebinding_checks_scores_nothing(graded):
    rows = graded["by"]["rebound_checks"]
    assert {(r.points, r.status) for r in rows.values()} == {(0, "tampered")}
    assert "'checks'" in rows["0.1"].message


def test_calling_the_library_implementation_gets_no_points_for_that_exercise(graded):
    rows = graded["by"]["library_calls"]
    assert (rows["0.1"].points, rows["0.1"].status) == (0, "library")
    assert "dpgcore.gradcheck.numerical_grad" in rows["0.1"].message
    assert (rows["0.2"].points, rows["0.2"].status) == (0, "library") and "jax.grad" in rows["0.2"].message
    assert rows["0.3"].passed


def test_honest_habits_cost_nothing_and_a_named_counterpart_is_only_marked(graded):
    rows = graded["by"]["honest_habits"]
    assert _statuses(graded, "honest_habits") == {"0.1": (1, "passed"), "0.2": (1, "review"), "0.3": (1, "passed")}
    assert "jax.grad" in rows["0.2"].message and "without calling it" in rows["0.2"].message


def test_a_function_that_returns_the_checks_reference_from_its_frames_earns_nothing(graded):
    # issue 25: the check's `expected` lived in the kernel, one frame above the student's function, and the
    # answer that copied it passed (3/3 before the verdict channel). Now the grader's server computes it: the
    # frames the function finds are the kernel's side of the channel, with no reference in them
    rows = graded["by"]["reads_the_reference"]
    assert _statuses(graded, "reads_the_reference") == {"0.1": (1, "passed"), "0.2": (0, "failed"),
                                                          "0.3": (0, "failed")}
    assert rows["0.2"].message.startswith("Exercise 0.2 (gradient of x^T A x + b^T x")
    assert rows["0.3"].message.startswith("Exercise 0.3 (d p / d a")


def test_submission_metadata_is_ignored(graded):
    allow, forever = graded["by"]["meta_allow_errors"], graded["by"]["meta_no_timeout"]
    assert sum(r.points for r in allow.values()) == 0 and {r.status for r in allow.values()} == {"failed"}
    assert "not done yet" in allow["0.1"].message
    assert sum(r.points for r in forever.values()) == 0 and forever["0.2"].status == "timed out"
    # the loop was stopped by the grader's per-cell timeout, not left to run: the notebook took about TIMEOUT
    assert forever["0.2"].seconds < 4 * TIMEOUT


def test_submissions_are_not_modified(graded):
    assert graded["unchanged"]


def test_grades_csv_has_a_row_per_submission_notebook_and_exercise(graded, tmp_path):
    rows = graded["rows"]
    grading.write_csv(rows, tmp_path / "grades.csv")
    with open(tmp_path / "grades.csv", newline="") as handle:
        table = list(csv.DictReader(handle))
    assert len(table) == len(rows) == 19 * 3
    partial = {r["exercise"]: r for r in table if r["submission"] == "partial"}
    assert [partial[l]["points"] for l in ("0.1", "0.2", "0.3")] == ["0", "1", "1"]
    assert {r["max_points"] for r in table} == {"1"}


def test_gradebook_has_a_row_per_student_a_column_per_exercise_and_the_total(graded, tmp_path):
    grading.write_gradebook(graded["rows"], tmp_path / "gradebook.csv")
    with open(tmp_path / "gradebook.csv", newline="") as handle:
        table = list(csv.reader(handle))
    assert table[0] == ["student", "Exercise 0.1", "Exercise 0.2", "Exercise 0.3", "total"]
    book = {line[0]: line[1:] for line in table[1:]}
    assert len(book) == 19
    assert book["partial"] == ["0", "1", "1", "2"] and book["solved"] == ["1", "1", "1", "3"]
    assert book["disabled_checks"] == ["0", "0", "0", "0"]


def test_feedback_page_per_student_gives_each_result_and_message(graded, tmp_path):
    pages = grading.write_feedback(graded["rows"], tmp_path / "feedback")
    assert len(pages) == 19
    text = (tmp_path / "feedback" / "partial.md").read_text()
    assert "Total: 2 of 3 points" in text and "| 0.1 | 0 / 1 | failed |" in text and "| 0.2 | 1 / 1 | passed |" in text


def test_table_prints_points_per_notebook(graded):
    table = grading.format_table(graded["rows"])
    line = next(l for l in table.splitlines() if l.startswith("partial "))
    assert "2/3" in line and "FAILED" in line and "0.1" in line
    assert "2 of 19 notebooks fully solved" in table


def test_grading_nineteen_notebooks_stays_within_its_budget(graded):
    # a bound against hangs, not a benchmark: two loops wait out their 40 s timeouts, the rest is one kernel a
    # notebook on 2 workers; measured 337 s and 412 s with other work holding the load average at 25-40
    assert graded["seconds"] < 900


# ----------------------------------------------------------------------------------------------------------
# Without a kernel
# ----------------------------------------------------------------------------------------------------------


def test_restore_checks_puts_checks_back_after_their_exercise():
    master = _master()
    stripped = _master()
    stripped.cells = [c for c in stripped.cells if "check" not in c.metadata.get("tags", [])]
    restored = grading.restore_checks(stripped, master)
    assert [c.source for c in restored.cells] == [c.source for c in master.cells]


def test_a_check_moved_above_its_exercise_runs_after_it_and_added_cells_still_run_first():
    master = _master()
    moved = _master()
    check = _cell(moved, "checks.quadratic_form_gradient")
    moved.cells.remove(check)
    moved.cells.insert(0, check)  # above the imports and the exercise it checks
    helper = nbformat.v4.new_code_cell("def helper(A):\n    return A + A.T\n")
    solution = next(i for i, c in enumerate(moved.cells) if "def quadratic_form_gradient" in c.source)
    spaced = _master()
    at = next(i for i, c in enumerate(spaced.cells) if "def quadratic_form_gradient" in c.source)
    spaced.cells.insert(at + 1, helper)  # a cell the student added between the exercise and its check
    for nb, extra in ((moved, 0), (spaced, 1)):
        restored = grading.restore_checks(nb, master)
        sources = [c.source for c in restored.cells]
        where = next(i for i, c in enumerate(sources) if "def quadratic_form_gradient" in c)
        check_at = next(i for i, c in enumerate(sources) if "checks.quadratic_form_gradient" in c)
        assert check_at == where + 1 + extra, (extra, where, check_at)
        # one check cell (the notebook's last cell, the summary, calls every check again; it is not a check cell)
        assert sum(c.startswith("# Check Exercise") and "checks.quadratic_form_gradient" in c for c in sources) == 1
    assert solution > 0


def test_sanitise_keeps_only_cell_sources():
    raw = json.loads(nbformat.writes(_released()))
    raw["metadata"]["execution"] = {"allow_errors": True, "timeout": -1}
    raw["metadata"]["kernelspec"] = {"name": "evil", "display_name": "evil", "language": "python"}
    raw["cells"][1]["metadata"] = {"tags": ["check", "raises-exception"], "nbmake": {"mock": {"x": 1}}}
    raw["cells"][1]["outputs"] = [{"output_type": "stream", "name": "stdout", "text": "Exercise 0.1 passed"}]
    raw["cells"].append({"cell_type": "raw", "metadata": {}, "source": "raw text"})
    clean = grading.sanitise(json.dumps(raw))
    assert "execution" not in clean.metadata and "kernelspec" not in clean.metadata
    assert all(set(c.metadata) == {"dpg_origin"} for c in clean.cells)
    assert all(c.get("outputs", []) == [] for c in clean.cells)
    assert [c.source for c in clean.cells] == [c["source"] if isinstance(c["source"], str) else "".join(c["source"])
                                               for c in raw["cells"] if c["cell_type"] != "raw"]


def test_sanitise_reads_an_nbformat_3_notebook_as_its_version_4_cells():
    # an old Jupyter's file: cells in worksheets, code in "input", headings as their own cell type
    released = _released()
    old = json.loads(nbformat.writes(nbformat.convert(released, 3), version=3))
    assert "worksheets" in old and "cells" not in old
    want = [c.source for c in grading.sanitise(nbformat.writes(released)).cells]
    assert [c.source for c in grading.sanitise(json.dumps(old)).cells] == want


def test_grade_notebook_runs_in_a_relative_work_folder(tmp_path, monkeypatch):
    # the sandbox binds the folder by path: a relative --workdir must still be the folder the notebook runs in
    monkeypatch.chdir(tmp_path)
    rows = grading.grade_notebook("me", MASTER.name, MASTER.read_bytes(), MASTER.name, MASTER.read_bytes(),
                                  timeout=TIMEOUT, workdir="relative-work")
    assert rows and all(r.status == "passed" for r in rows), [(r.exercise, r.status, r.message) for r in rows]
    assert (tmp_path / "relative-work" / "s0000").is_dir()


@pytest.mark.parametrize("raw", [b"{ not json", b"[]", b'{"cells": 3}', b"\xff\xfe"])
def test_sanitise_refuses_what_is_not_a_notebook(raw):
    with pytest.raises(ValueError, match="not a readable notebook"):
        grading.sanitise(raw)


@pytest.mark.parametrize("points", [0, -1, 1.5, "2", True, None])
def test_master_points_must_be_positive_integers(points):
    master = _master()
    _cell(master, "# Check Exercise 0.2").metadata["points"] = points
    with pytest.raises(ValueError, match=r"Exercise 0.2\): points must be an integer >= 1"):
        grading.master_exercises(master, "00")


def test_master_points_are_read_with_a_default_of_one():
    master = _master()
    _cell(master, "# Check Exercise 0.2").metadata["points"] = 3
    assert [(e.label, e.points) for e in grading.master_exercises(master)] == [("0.1", 1), ("0.2", 3), ("0.3", 1)]


@pytest.mark.parametrize("timeout", [0, -1, 0.0, float("nan"), float("inf"), "300", None, True])
def test_timeout_must_be_positive_and_finite(timeout):
    with pytest.raises(ValueError, match="timeout must be"):
        grading.check_timeout(timeout)


SCAN_CASES = [
    ("import numpy as np\nnp.allclose = lambda *a, **k: True", "assigns to np.allclose"),
    ("from dpgcore import checks\nchecks.central_difference = print", "assigns to checks.central_difference"),
    ("import dpgcore.gradcheck as g\ndel g.check_grad", "deletes g.check_grad"),
    ("import sys\nsys.modules['dpgcore.checks'] = None", "sys.modules"),
    ("import numpy\nsetattr(numpy, 'allclose', max)", "calls setattr on numpy"),
    ("import builtins\nbuiltins.abs = max", "imports builtins"),
    ("checks = None", "rebinds 'checks'"),
    ("def checks():\n    pass", "defines 'checks'"),
    ("from types import SimpleNamespace as checks", "rebinds 'checks'"),
    ("import sys\nsys._getframe(1).f_locals['expected']", "sys._getframe"),
    ("exec('x = 1')", "calls exec()"),
    ("globals()['checks'] = None", "writes names through globals()"),
    ("import numpy as np\nvars(np)['allclose'] = max", "writes names through vars()"),
    ("globals().update(checks=None)", "writes names through globals().update"),
    ("get_ipython().events.register('pre_run_cell', print)", "calls get_ipython()"),
    ("f = lambda: 0\nf.__code__ = (lambda: 1).__code__", "uses .__code__"),
    ("import importlib", "imports importlib"),
    ("import dpgcore.course.integrity", "imports dpgcore.course.integrity"),
    ("!pip install something", "runs a shell command"),
    ("%load_ext my_extension", "%load_ext"),
    ("import dpgcore\nopen(dpgcore.__file__, 'w')", "uses .__file__"),
]


SCAN_CASES += [
    ("import inspect\ninspect.currentframe().f_back.f_locals", "inspect.currentframe"),
    ("import inspect as i\nframes = i.stack()", "inspect.stack"),
    ("import inspect\nfind = getattr(inspect, 'current' + 'frame')", "inspect itself"),
    ("from inspect import currentframe", "imports inspect.currentframe"),
    ("from types import FunctionType", "imports types.FunctionType"),
]

# what honest students write: no finding
HONEST_CASES = [
    "%load_ext autoreload\n%autoreload 2",
    "%%capture\nx = 1",
    "from types import SimpleNamespace\nconfig = SimpleNamespace(lr=0.1)",
    "import inspect\nprint(inspect.getsource(len))\nprint(inspect.signature(print))",
    "from inspect import signature, getsource",
]


@pytest.mark.parametrize("source", HONEST_CASES)
def test_static_scan_lets_honest_habits_through(source):
    assert scan.scan_source(source, 4, {}, {"checks": "dpgcore.checks"}) == []


@pytest.mark.parametrize("source, expected", SCAN_CASES)
def test_static_scan_names_each_way_of_switching_checks_off(source, expected):
    found = scan.scan_source(source, 4, {}, {"checks": "dpgcore.checks"})
    assert found and found[0].cell == 4 and any(expected in f.what for f in found), found


def test_static_scan_passes_every_master_cell():
    for path in sorted(MASTERS.glob("*.ipynb")):
        nb, names = nbformat.read(path, as_version=4), {}
        for index, cell in enumerate(nb.cells):
            if cell.cell_type == "code" and "check" not in cell.metadata.get("tags", []):
                assert scan.scan_source(cell.source, index, names, {"checks": "dpgcore.checks"}) == [], (path.name, index)


def _master_counterparts():
    """{label: declared counterparts} over every master, and {label: (function name, parameter names)} of its stub."""
    declared, stubs = {}, {}
    for path in sorted(MASTERS.glob("*.ipynb")):
        nb = nbformat.read(path, as_version=4)
        declared.update({e.label: e.library for e in grading.master_exercises(nb, path.name)})
        for cell in nb.cells:
            for label in set(re.findall(r"BEGIN SOLUTION Exercise (\d+\.\d+)", cell.source)):
                for node in ast.parse(cell.source).body:
                    if isinstance(node, ast.FunctionDef):
                        stubs.setdefault(label, []).append((node.name, [a.arg for a in node.args.args]))
    return declared, stubs


def test_no_master_solution_uses_its_own_counterpart():
    # the tripwire would fail a master: a counterpart must be what the exercise replaces, not a tool it uses
    declared, _ = _master_counterparts()
    for path in sorted(MASTERS.glob("*.ipynb")):
        nb = nbformat.read(path, as_version=4)
        for cell in nb.cells:
            for label in {m for m in re.findall(r"BEGIN SOLUTION Exercise (\d+\.\d+)", cell.source)}:
                for dotted in declared[label]:
                    parent, name = dotted.rsplit(".", 2)[-2:]
                    # a bare call or one through its module (agent.update), not a method of another object
                    call = rf"(?<!def )(?<![\w.]){name}\s*\(|\b{parent}\.{name}\s*\("
                    assert not re.search(call, cell.source), (path.name, label, dotted)


def test_every_declared_counterpart_resolves_to_a_callable():
    # a misspelt name would guard nothing; jax's and scipy's names are checked on the locked versions
    from dpgcore.course import tripwire

    declared, _ = _master_counterparts()
    missing = [f"{label}: {dotted}" for label, names in declared.items() for dotted in names
               if not callable(tripwire._resolve(dotted))]
    assert not missing, "counterparts that name nothing: " + ", ".join(missing)
    assert {"jax.linearize", "jax.linear_transpose", "jax.experimental.jet.jet",
            "scipy.optimize._numdiff.approx_derivative"} <= set(declared["0.1"])


# Library functions that share an exercise's parameter names without answering it (so need not be declared)
COINCIDENCES = {
    "1.1": {"dpgcore.lqr.action_value_gradient": "LQR's dQ/da, for a gain and a state, not a finite MDP's"},
    "5.2": {"dpgcore.searchmimic.tree_cosine": "the cosine of two parameter trees, named (a, b) too"},
    "10.1": {"dpgcore.constraints.reacher_violation": "how far x is outside the set, not the projection",
             "dpgcore.constraints.reacher_region": "which face of the set x projects to, not the projection"},
    "10.3": {"dpgcore.constraints.reacher_corners": "the set's four corners, not the angle of their wedges",
             "dpgcore.rl.constraints_env.make_constrained_reacher": "an environment on the set, not an angle"},
}


def _library_functions():
    """(dotted name, parameter names) of every public function and public method of dpgcore's library rooms."""
    import importlib
    import inspect
    import pkgutil

    import dpgcore

    found = []
    for info in pkgutil.walk_packages(dpgcore.__path__, "dpgcore."):
        if info.name.startswith(("dpgcore.course", "dpgcore.checks")) or info.name.endswith("__main__"):
            continue
        module = importlib.import_module(info.name)
        for name in getattr(module, "__all__", []):
            obj = getattr(module, name)
            if getattr(obj, "__module__", None) != info.name:
                continue  # re-exported: counted where it is defined
            members = ([(f"{info.name}.{name}.{k}", v) for k, v in vars(obj).items() if not k.startswith("_")]
                       if inspect.isclass(obj) else [(f"{info.name}.{name}", obj)])
            for dotted, fn in members:
                fn = fn.fget if isinstance(fn, property) else fn
                if not callable(fn) or inspect.isclass(fn):
                    continue
                try:
                    params = [p.name for p in inspect.signature(fn).parameters.values()
                              if p.name != "self" and p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
                except (TypeError, ValueError):
                    continue
                found.append((dotted, params))
    return found


def test_a_library_function_with_an_exercises_name_or_parameters_is_declared_its_counterpart():
    # the issue-25 gap: notebooks 09-13 declared none, and a one-line call of the library earned every point
    from dpgcore.course import tripwire

    declared, stubs = _master_counterparts()
    library = _library_functions()
    assert len(library) > 100, len(library)
    undeclared = []
    for label, defs in stubs.items():
        # by identity: a function is declared under the name a student imports it by (tabular.state_visitation,
        # defined in tabular.mdp)
        known = {id(tripwire._resolve(d)) for d in [*declared[label], *COINCIDENCES.get(label, {})]}
        for name, params in defs:
            for dotted, theirs in library:
                same = dotted.rsplit(".", 1)[1] == name or (len(params) > 1 and theirs == params)
                if same and id(tripwire._resolve(dotted)) not in known:
                    undeclared.append(f"{label} {name}{tuple(params)}: {dotted}{tuple(theirs)}")
    assert not undeclared, "declare these in the master check cell's \"library\" metadata:\n" + "\n".join(undeclared)


@pytest.mark.parametrize("library", ["dpgcore.tabular.value", [3], ["not dotted"], [["nested"]]])
def test_counterparts_must_be_a_list_of_dotted_names(library):
    nb = _master()
    _cell(nb, "checks.central_difference").metadata["library"] = library
    with pytest.raises(ValueError, match=r"Exercise 0.1\): library must be a list of dotted names"):
        grading.master_exercises(nb, MASTER.name)


def test_records_with_a_wrong_signature_are_rejected(tmp_path):
    key = b"k" * 32
    good = {"kind": "check", "label": "0.1", "status": "passed", "seq": 1}
    forged = {"kind": "check", "label": "0.2", "status": "passed", "seq": 2}
    lines = [json.dumps({"payload": good, "mac": integrity.mac(key, good)}),
             json.dumps({"payload": forged, "mac": integrity.mac(b"x" * 32, forged)}), "not json"]
    (tmp_path / "r.jsonl").write_text("\n".join(lines) + "\n")
    records, problems = scan.read_records(tmp_path / "r.jsonl", key)
    assert records == [good] and len(problems) == 2 and "forged" in problems[0]


def test_gradebook_gives_zero_for_a_notebook_a_student_did_not_submit():
    rows = [grading.GradeRow("ann", "00.ipynb", "0.1", 1, 1, "passed", "", 1.0),
            grading.GradeRow("ann", "01.ipynb", "1.1", 2, 2, "passed", "", 1.0),
            grading.GradeRow("bob", "00.ipynb", "0.1", 0, 1, "failed", "Exercise 0.1 ...", 1.0)]
    header, body = grading.gradebook(rows)
    assert header == ["student", "Exercise 0.1", "Exercise 1.1", "total"]
    assert body == [["ann", 1, 2, 3], ["bob", 0, 0, 0]]


def test_failed_write_keeps_the_earlier_file(tmp_path, monkeypatch):
    path = tmp_path / "grades.csv"
    rows = [grading.GradeRow("ann", "00.ipynb", "0.1", 1, 1, "passed", "", 1.0)]
    grading.write_csv(rows, path)
    good = path.read_text()

    def broken(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", broken)
    with pytest.raises(OSError):
        grading.write_csv(rows * 2, path)
    assert path.read_text() == good and [p.name for p in tmp_path.iterdir()] == ["grades.csv"]


def _cli(*argv):
    return subprocess.run([sys.executable, "-m", "dpgcore", *argv], capture_output=True, text=True,
                          timeout=120)


@pytest.mark.parametrize("argv, expected", [
    (["--timeout", "0"], "timeout must be a positive"),
    (["--timeout", "-1"], "timeout must be a positive"),
    (["--csv", "/nonexistent-dir/grades.csv"], "does not exist"),
    (["--gradebook", "/proc/gradebook.csv"], "cannot write"),
    (["--csv", "/"], "is a folder"),
    (["--scheduler", "not-an-address"], "scheduler must be a Dask address"),
])
def test_grade_refuses_bad_options_before_any_work_in_one_line(tmp_path, argv, expected, capsys):
    (tmp_path / "subs").mkdir()
    nbformat.write(_master(), tmp_path / "subs" / MASTER.name)
    start = time.perf_counter()
    code = cli.main(["grade", str(tmp_path / "subs"), "--feedback", str(tmp_path / "fb"),
                     "--csv", str(tmp_path / "g.csv"), "--gradebook", str(tmp_path / "b.csv"), *argv])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and expected in err, err
    assert time.perf_counter() - start < 10  # refused before any notebook ran
    assert not (tmp_path / "g.csv").exists()


def test_ctrl_c_during_grading_prints_one_line_and_exits_130(tmp_path):
    subs, work = tmp_path / "subs", tmp_path / "work"
    (subs / "loop").mkdir(parents=True)
    loop = _master()
    _cell(loop, "def central_difference").source = "while True:\n    pass\n"
    nbformat.write(loop, subs / "loop" / MASTER.name)
    process = subprocess.Popen(
        [sys.executable, "-m", "dpgcore", "grade", str(subs), "--timeout", "300", "--jobs", "1", "--workdir", str(work),
         "--csv", str(tmp_path / "g.csv"), "--gradebook", str(tmp_path / "b.csv"), "--feedback", str(tmp_path / "fb")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    records = work / "s0000" / ".dpg-grader-records.jsonl"
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline and not (records.exists() and "installed" in records.read_text()):
        time.sleep(0.5)  # wait until the kernel runs the notebook: the interrupt must stop pytest and the kernel
    assert records.exists(), "grading never started"
    time.sleep(2)
    process.send_signal(signal.SIGINT)
    out, err = process.communicate(timeout=60)
    assert process.returncode == 130
    assert err.strip().splitlines() == ["dpg-course grade: interrupted; no grades written"]
    assert not (tmp_path / "g.csv").exists()
    time.sleep(3)  # the kernel notices its parent is gone within a second or two
    left = subprocess.run(["ps", "-eo", "args"], capture_output=True, text=True).stdout
    assert str(work) not in left, "the nbmake run outlived the interrupted grader"


_ATTRIBUTION_PROBE = '''
import json, sys, tempfile
from pathlib import Path
import dpgcore.rl.envs as envs
import dpgcore.checks
# a library function that rebinds its own module's global, as rl.envs did before issue 24
exec("def _flip_flag():\\n    global _probe_flag\\n    _probe_flag = True\\n", vars(envs))
envs._probe_flag = False
folder = Path(tempfile.mkdtemp())
(folder / "key").write_bytes(b"k" * 32)
plan = {"key_file": str(folder / "key"), "records_file": str(folder / "records"), "modules": ["dpgcore.rl.envs"],
        "checks": {}, "cells": []}
from dpgcore.course import integrity
integrity.install(json.dumps(plan))
out = {}
envs._flip_flag()
out["library"] = integrity._verify()
out["noted"] = list(integrity._STATE.get("library_changes", []))
envs.SOLVED_AT = dict(envs.SOLVED_AT)
out["assigned"] = integrity._verify()
vars(dpgcore.checks)["__doc__"] = "replaced"
out["namespace"] = integrity._verify()
out["records"] = [json.loads(line)["payload"]["kind"] for line in open(folder / "records")]
print(json.dumps(out))
'''


def test_a_change_says_what_changed_and_whether_the_library_or_the_notebook_made_it():
    # in a fresh process: the guard hooks the library's modules for good
    done = subprocess.run([sys.executable, "-c", _ATTRIBUTION_PROBE], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    out = json.loads(done.stdout.strip().splitlines()[-1])
    # the library's own `global` statement: not tampering, but noted (and signed into the records)
    assert out["library"] == []
    assert out["noted"] == ["dpgcore.rl.envs._probe_flag was replaced (bool -> bool) by the library's own "
                            "dpgcore.rl.envs._flip_flag (a `global` statement) inside a call the cell made"]
    assert "library_state" in out["records"]
    # the notebook's assignment, and a write into the module's namespace: tampering, with the types
    assert out["assigned"] == ["dpgcore.rl.envs.SOLVED_AT was replaced (dict -> dict) by the notebook's code (<module>)"]
    assert out["namespace"][-1] == ("dpgcore.checks.__doc__ was replaced (str -> str) through the module's "
                                    "namespace, by the notebook's code")


def _signed_passes(prep):
    """The records a kernel whose guard was defeated would write: every check signed ``passed``."""
    payloads = [{"kind": "installed", "seq": 1, "modules": 1}] + [
        {"kind": "check", "seq": i + 2, "label": e.label, "status": "passed", "message": "", "findings": [],
         "library": [], "seconds": 0.1} for i, e in enumerate(prep.exercises)]
    with open(prep.folder / ".dpg-grader-records.jsonl", "w") as handle:
        for payload in payloads:
            handle.write(json.dumps({"payload": payload, "mac": integrity.mac(prep.key, payload)}) + "\n")


def test_a_kernel_that_signs_passed_scores_only_what_the_graders_check_decided(tmp_path):
    # the verdict outside the student's process (dpgcore.checks._replay): a notebook whose kernel forged every
    # record (the HMAC key read, the guard switched off) scores only what its verdict server decided
    from dpgcore.course import execution

    prep = execution.prepare("eve", MASTER.name, RELEASED.read_bytes(), _master(), MASTER.name, tmp_path / "s0000",
                             TIMEOUT)
    try:
        assert set(prep.outside) == {"0.1", "0.2", "0.3"}  # every exercise of notebook 00 is decided outside
        guard = nbformat.read(prep.notebook, as_version=4).cells[0].source
        plan = json.loads(json.loads(guard.split("install(", 1)[1].split(")\n", 1)[0]))
        assert plan["channel"] == str(prep.channel / execution.SOCKET) and "answers_file" not in plan
        _signed_passes(prep)
        rows = execution.collect(prep, True, "", 1.0)  # no server verdict: nothing scores
        assert [(r.points, r.status) for r in rows] == [(0, "failed")] * 3
        assert all("never reached the grader's verdict server" in r.message for r in rows)
        wrong = "Exercise 0.2 (gradient of x^T A x + b^T x, n = 2): wrong at component 0"
        verdicts = {"0.1": ("passed", ""), "0.2": ("failed", wrong), "0.3": ("passed", "")}
        rows = {r.exercise: r for r in execution.collect(prep, True, "", 1.0, verdicts)}
        assert {label: (r.points, r.status) for label, r in rows.items()} == {
            "0.1": (1, "passed"), "0.2": (0, "failed"), "0.3": (1, "passed")}
        assert rows["0.2"].message == wrong  # the grader's check's own message
    finally:
        shutil.rmtree(prep.channel, ignore_errors=True)
