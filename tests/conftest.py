import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MASTERS = ROOT / "course" / "masters"
NOTEBOOKS = ROOT / "notebooks"
# released notebooks graded as a submission in tests/test_grading_masters.py (one per room of dpgcore the
# exercises are about: gradcheck, tabular, lqr, noise, rl, overestimation, searchmimic/constraints,
# distributional, pixels); tests/test_notebooks.py runs the others
RELEASED_GRADED = ["00-autodiff-and-gradient-checks", "01-dpg-theorem", "04-lqr", "05-exploration-noise",
                   "06-ddpg-inverted-pendulum", "08-overestimation", "10-action-constraints", "11-distributional-critic",
                   "13-learning-from-pixels"]

# Notebooks executed by tests must not fight over the two cores with BLAS threads.
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")
# The grader's checks draw their inputs from a seed no notebook knows (unset: a fresh one per graded notebook).
# The suite fixes one that is no check's default: every grade here is the same on each run, and the masters graded
# as submissions show that right answers pass on inputs other than the defaults.
os.environ.setdefault("DPGCORE_GRADER_SEED", "20261222")

# Each test worker is a process that trains and checks: the one-time set-up rl.train would do at the first
# training test, done first, so every compiled program (the checks' many small eager ones too) goes to the
# persistent compilation cache that the other worker and the notebooks' kernels read (rl.setup in their first
# cell). Measured warm against cold at load 5-6: the 6.2 check 6 s instead of 32, the 6.4 check 12 s instead
# of 57. The cache changes no number (tests/test_rl.py).
from dpgcore import rl  # noqa: E402

rl.setup()


# The modules that grade whole classes in sandboxes go last. A sandbox reads the compile cache but never writes
# it (dpgcore/course/sandbox.py), so on a fresh machine it compiles everything unless trusted runs filled the
# cache first; by the end, tests/test_notebooks.py has run the released notebooks not graded here (the labs
# included), tests/test_sections.py every section of the others and the check tests every check, as `make course`
# would for an instructor. pytest-xdist hands out work in collection order.
GRADING_GROUPS = ("graded-masters", "graded-released", "graded-class", "cluster")


def pytest_collection_modifyitems(items):
    def grades_a_class(item):
        return any(mark.args and mark.args[0] in GRADING_GROUPS for mark in item.iter_markers("xdist_group"))

    items[:] = [i for i in items if not grades_a_class(i)] + [i for i in items if grades_a_class(i)]


@pytest.fixture
def rng():
    return __import__("numpy").random.default_rng(20261213)


def pytest_terminal_summary(terminalreporter):
    """Per exercise, how many of the wrong answers that ran had a message naming their mistake (tests/_wrong_answers.py)."""
    rows = [tuple(value.split("|")) for reports in terminalreporter.stats.values() for report in reports
            if getattr(report, "when", None) == "call" for key, value in report.user_properties if key == "wrong_answer"]
    if rows:
        from _wrong_answers import tally

        text, _, _ = tally((label, outcome == "named") for label, outcome in rows)
        terminalreporter.write_sep("-", "wrong answers named by their check's message, measured in this run")
        terminalreporter.write_line(text)
