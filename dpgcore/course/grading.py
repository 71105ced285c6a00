"""Grading: points per exercise, from submitted notebooks run under nbmake with the master's checks put back.

For each submitted notebook the grader

1. takes only its cells' sources (``sanitise``): metadata, outputs, attachments,
   tags and kernelspec are the grader's, so ``"execution": {"allow_errors": true}``
   or a negative timeout in a submission does nothing;
2. puts every check cell of the master back (``restore_checks``: by cell id, by
   the ``# Check Exercise N.k`` line, else after the master cell before it) and
   turns it into a call of the real check (``dpgcore.course.integrity``); a
   guard cell before any student code snapshots the library;
3. runs the notebooks under ``pytest --nbmake`` in parallel with errors allowed
   and a per-cell timeout, so every exercise after a failing one is still graded;
4. runs each check whose verdict is the grader's outside the kernel, in a
   verdict server per notebook that runs no student code: the kernel only answers
   the calls of the student's functions across a socket
   (:mod:`dpgcore.checks._replay`), and an exercise scores only if that check passes;
5. reads each check's signed outcome, one row per exercise: ``passed`` (its
   points), ``failed`` (with the check's message), ``tampered``, ``library``
   (answered by calling the library's implementation), ``timed out``,
   ``kernel died``, ``not reached``, ``unreadable`` or ``no master``: none of
   these score.

Outputs: :func:`write_csv` (a row per submission, notebook and exercise),
:func:`write_gradebook` (a row per student, a column per exercise, the total),
:func:`write_feedback` (a markdown page per student) and :func:`format_table`.
``dpgcore.course.cluster`` runs the same per-notebook task on a Dask cluster.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import nbformat

from dpgcore import _cluster, _files, _validate, settings
from dpgcore.course import paths
from dpgcore.course.execution import collect, grade_notebook, prepare, run_nbmake, verdict_channels
from dpgcore.course.reports import (
    check_outputs,
    feedback_page,
    format_table,
    gradebook,
    write_csv,
    write_feedback,
    write_gradebook,
)
from dpgcore.course.submission import (
    STATUSES,
    Exercise,
    GradeRow,
    check_jobs,
    check_timeout,
    find_master,
    find_submissions,
    label_key,
    master_exercises,
    restore_checks,
    sanitise,
)

__all__ = [
    "GradeRow", "Exercise", "STATUSES", "master_exercises", "sanitise", "restore_checks", "find_master",
    "find_submissions", "grade", "grade_notebook", "check_timeout", "check_outputs", "write_csv", "write_gradebook",
    "write_feedback", "feedback_page", "gradebook", "format_table",
]


def _tasks(submissions: Path, masters: Path):
    """``(who, name, path, master path or None)`` for every submitted notebook."""
    return [(who, path.name, path, find_master(path.name, masters)) for who, path in find_submissions(submissions)]


def grade(submissions, masters=None, jobs: int = 2, timeout: int = 300, workdir=None, scheduler=None,
          sandbox: bool = True) -> list[GradeRow]:
    """Grade every ``.ipynb`` under ``submissions``: one :class:`GradeRow` per submission, notebook and exercise.

    A submission is a sub-folder of notebooks (its name is the submission's name) or a notebook directly in
    ``submissions``. Submissions are read, never modified.

    Args:
      submissions: the folder of submissions.
      masters: the folder of master notebooks, whose checks are put back (default: the project's).
      jobs: notebooks graded at once when grading locally (one nbmake process each).
      timeout: seconds allowed per cell (> 0).
      workdir: where the graded notebooks (executed, ``--overwrite``) and nbmake's report go (a temp dir,
        removed after, if None).
      scheduler: a Dask scheduler address (``tcp://host:8786``): grade there, one task per notebook.
      sandbox: seal each notebook in its own bubblewrap sandbox (:mod:`dpgcore.course.sandbox`), here or on
        the workers; False only for a trusted class (the caller warns).

    Returns:
      rows sorted by submission, notebook and exercise.

    Raises:
      ValueError: a missing folder, no notebooks, a timeout <= 0, jobs < 1, a master with bad check metadata.
      SandboxUnavailable: ``sandbox`` and bubblewrap cannot seal a notebook here (the message names the fix).
    """
    submissions, masters = _validate.path(submissions, "submissions"), paths.masters_dir(masters, "masters")
    timeout, jobs = check_timeout(timeout), check_jobs(jobs)
    sandbox = _validate.boolean(sandbox, "sandbox")
    settings.grader_seed()  # a bad DPGCORE_GRADER_SEED is refused here, in one line, before any notebook runs
    if scheduler is not None:
        scheduler = _cluster.check_scheduler(scheduler)
    if workdir is not None:
        workdir = _files.writable_dir(_validate.path(workdir, "workdir"), "workdir")
    if not submissions.is_dir():
        raise ValueError(f"submissions must be a folder of notebooks, got {str(submissions)!r}")
    if not masters.is_dir():
        raise ValueError(f"masters must be the folder of master notebooks, got {str(masters)!r}")
    tasks = _tasks(submissions, masters)
    if not tasks:
        raise ValueError(f"no .ipynb files under {str(submissions)!r}")
    for master_path in sorted({m for *_, m in tasks if m is not None}):  # bad metadata: refuse before any work
        master_exercises(nbformat.read(master_path, as_version=4), master_path.name)
    rows: list[GradeRow] = [GradeRow(who, name, "-", 0, 0, "no master", f"no master notebook matches {name!r}", 0.0)
                            for who, name, _, m in tasks if m is None]
    tasks = [t for t in tasks if t[3] is not None]
    if scheduler is not None:
        from dpgcore.course import cluster

        rows += cluster.grade_on_cluster(tasks, scheduler, timeout, sandbox=sandbox)
        return _sorted(rows)
    if sandbox:
        from dpgcore.course import sandbox as sealed

        sealed.check_available()
    own = workdir is None
    work = Path(tempfile.mkdtemp(prefix="dpg-grade-") if own else workdir).resolve()
    work.mkdir(parents=True, exist_ok=True)
    prepared = {}
    try:
        masters_read = {}
        for number, (who, name, path, master_path) in enumerate(tasks):
            if master_path not in masters_read:
                masters_read[master_path] = nbformat.read(master_path, as_version=4)
            try:
                submitted = path.read_bytes()
            except OSError as err:
                submitted = b""  # sanitise reports it as unreadable
                rows.append(GradeRow(who, name, "-", 0, 0, "unreadable", f"cannot read {path}: {err.strerror}", 0.0))
                continue
            prep = prepare(who, name, submitted, masters_read[master_path], master_path.name,
                            work / f"s{number:04d}", timeout)
            if isinstance(prep, list):
                rows.extend(prep)
            else:
                prepared[f"s{number:04d}/{name}"] = prep
        if prepared:
            outcomes = run_nbmake(work, sorted(prepared), jobs, timeout, sandbox=sandbox, hide=[masters, submissions],
                                  channels=verdict_channels(prepared))
            for target, prep in prepared.items():
                rows.extend(collect(prep, *outcomes.get(target, (False, "nbmake did not report on this notebook", 0.0))))
    finally:
        if own:
            shutil.rmtree(work, ignore_errors=True)
        for prep in prepared.values():  # a verdict socket's folder, if its notebook never ran
            if prep.channel is not None:
                shutil.rmtree(prep.channel, ignore_errors=True)
    return _sorted(rows)


def _sorted(rows):
    return sorted(rows, key=lambda r: (r.submission, r.notebook, label_key(r.exercise)))
