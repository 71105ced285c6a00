"""Running graded notebooks under nbmake and reading each exercise's outcome.

``prepare`` writes the graded notebook (the grader's guard cell, the student's sources, the real checks), its
one-time key and its verdict channel's folder; ``run_nbmake`` runs notebooks with errors allowed and a per-cell
timeout (``--overwrite`` keeps what ran), each beside its verdict server (:mod:`dpgcore.checks._replay`, started
outside the sandbox before the kernel: it runs the checks whose verdict is the grader's, the kernel only answers
the calls of the student's functions); ``collect`` turns the signed records, nbmake's outcome and the server's
verdicts into one row per exercise. ``grade_notebook`` does all three for one notebook given as bytes: the task
a Dask worker runs, so its server runs on the worker too.
"""

from __future__ import annotations

import json
import os
import re
import secrets
import shutil
import socket
import subprocess
import sys
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import NamedTuple

import nbformat

from dpgcore import settings
from dpgcore.course import scan
from dpgcore.course.release import check_cell_exercise
from dpgcore.course.submission import (
    SCORING,
    STATUSES,
    GradeRow,
    check_timeout,
    is_check,
    master_exercises,
    restore_checks,
    sanitise,
)

__all__ = ["prepare", "run_nbmake", "verdict_channels", "collect", "grade_notebook", "SOCKET"]

SOCKET = "verdicts.sock"  # the verdict server's socket, alone in a folder of the grader's each sandbox sees read-only
# one XLA thread per process unless the caller says otherwise: notebooks and their verdict servers share the cores
XLA_FLAGS = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"


_ANSI = re.compile(r"(?:\x1b|#x1B)\[[0-9;]*[A-Za-z]")


_EXCEPTION_LINE = re.compile(r"^([A-Za-z_][\w.]*(?:Error|Exception|Exit|Interrupt|NotDone)): ?(.*)$")


class _Prepared(NamedTuple):
    who: str
    name: str
    folder: Path
    notebook: Path
    key: bytes
    exercises: list  # [Exercise]
    check_shas: dict  # label -> sha of the restored check cell's source
    origins: dict  # sha -> submitted cell index
    sources: dict  # submitted cell index -> first line
    findings: list  # static scan.Finding
    check_positions: dict  # label -> index of the check cell in the graded notebook
    finding_positions: list  # graded index of each finding's cell
    outside: dict  # label -> the plan's check, for the exercises whose verdict is the grader's (its server's)
    channel: Path | None  # the folder of the verdict server's socket; None when no exercise's verdict is the grader's


def prepare(who: str, name: str, submitted, master: nbformat.NotebookNode, master_name: str, folder: Path,
             timeout: int) -> _Prepared | list[GradeRow]:
    """Write the graded notebook (guard, sources, real checks) and its key into ``folder``; rows if it cannot run."""
    exercises = master_exercises(master, master_name)
    try:
        clean = sanitise(submitted)
    except ValueError as err:
        message = str(err)
        return [GradeRow(who, name, e.label, 0, e.points, "unreadable", message, 0.0) for e in exercises] or [
            GradeRow(who, name, "-", 0, 0, "unreadable", message, 0.0)]
    graded = restore_checks(clean, master)
    by_label = {e.label: e for e in exercises}
    first_lines = {c.metadata.get("dpg_origin"): (c.source.strip().split("\n", 1)[0][:60])
                   for c in graded.cells if c.metadata.get("dpg_origin") is not None}
    # the static scan, on the student's code cells in order
    bound = {"checks": "dpgcore.checks"}
    protected: dict[str, str] = {}
    findings, finding_positions = [], []
    check_positions, check_shas = {}, {}
    for position, cell in enumerate(graded.cells):
        if cell.cell_type != "code":
            continue
        if is_check(cell):
            label = check_cell_exercise(cell.source)
            cell.source = scan.check_cell_source(label)
            check_positions[label] = position + 1  # the guard cell goes first
            check_shas[label] = scan.cell_sha(cell.source)
            continue
        for finding in scan.scan_source(cell.source, cell.metadata.get("dpg_origin", -1), protected, bound):
            findings.append(finding)
            finding_positions.append(position + 1)
    origins = {scan.cell_sha(c.source): c.metadata.get("dpg_origin") for c in graded.cells
               if c.cell_type == "code" and c.metadata.get("dpg_origin") is not None and not is_check(c)}
    folder.mkdir(parents=True, exist_ok=True)
    key = secrets.token_bytes(32)
    key_file, records = folder / ".dpg-grader-key", folder / ".dpg-grader-records.jsonl"
    key_file.write_bytes(key)
    records.unlink(missing_ok=True)
    channel = _channel_folder() if any(e.verdict == "grader" for e in exercises) else None
    master_code = [c.source for c in master.cells if c.cell_type == "code" and not is_check(c)]
    plan = scan.grader_plan(master_code,
        [{"label": e.label, "source": e.source, "library": e.library, "verdict": e.verdict} for e in exercises],
        str(key_file.resolve()), str(records.resolve()),
        [{"sha": sha, "cell": origin} for sha, origin in origins.items()],
        channel=str(channel / SOCKET) if channel is not None else None,
    )
    guard = nbformat.v4.new_code_cell(scan.guard_cell_source(plan))
    guard["id"] = "dpg-grader-guard"
    graded.cells.insert(0, guard)
    for cell in graded.cells:
        cell.metadata = {"tags": ["check"]} if is_check(cell) else {}
    graded.metadata = nbformat.from_dict({
        "kernelspec": {"name": "python3", "display_name": "Python 3", "language": "python"},
        "language_info": {"name": "python"},
        # the grader's: run past failures; a check's outcome comes from its record, not from nbmake
        "execution": {"allow_errors": True, "timeout": int(timeout)},
    })
    target = folder / name
    nbformat.write(graded, target)
    outside = {label: check for label, check in plan["checks"].items() if check["verdict"] == "grader"}
    return _Prepared(who, name, folder, target, key, [by_label[l] for l in by_label], check_shas, origins,
                     first_lines, findings, check_positions, finding_positions, outside, channel)


def _channel_folder() -> Path:
    """A new folder for one notebook's verdict socket, on a short path (a unix socket's is at most 107 bytes)."""
    base = "/tmp" if os.path.isdir("/tmp") and os.access("/tmp", os.W_OK) else None
    return Path(tempfile.mkdtemp(prefix="dpgv-", dir=base))


def verdict_channels(prepared: dict) -> dict:
    """``{target: (channel folder, checks)}`` for :func:`run_nbmake`, from ``{target: prepare(...)}``."""
    return {target: (prep.channel, prep.outside) for target, prep in prepared.items() if prep.channel is not None}


def _start_server(folder: Path, checks: dict, death):
    """The verdict server of one notebook (``python -m dpgcore.checks._replay --serve``), its socket listening
    before the kernel starts; the grader's process and environment, no student code, its own process group."""
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        listener.bind(str(folder / SOCKET))
        listener.listen(16)
        environment = {"XLA_FLAGS": XLA_FLAGS, **os.environ}
        process = subprocess.Popen(
            [sys.executable, "-m", "dpgcore.checks._replay", "--serve", str(listener.fileno())],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=environment,
            pass_fds=(listener.fileno(),), start_new_session=True, preexec_fn=death)
    finally:
        listener.close()  # the server holds it now; none is left here for a kernel to queue on
    try:
        process.stdin.write((json.dumps({"checks": checks}) + "\n").encode("utf-8"))
        process.stdin.flush()
    except OSError:
        pass  # the server died at start: its notebook's exercises have no verdict, and say so
    return process


def _server_verdicts(process, seconds: float) -> dict:
    """``{label: (status, message)}``: tell the server the notebook is gone (its stdin closes), read what it
    decided; killed after ``seconds`` (what it decided by then stands)."""
    try:
        out, _ = process.communicate(timeout=seconds)
    except subprocess.TimeoutExpired:
        _kill_group(process)
        out, _ = process.communicate()
    verdicts = {}
    for line in (out or b"").decode("utf-8", "replace").splitlines():
        try:
            item = json.loads(line)
        except ValueError:
            continue
        verdict = item.get("verdict") if isinstance(item, dict) else None
        if isinstance(item, dict) and isinstance(item.get("label"), str) and isinstance(verdict, list) and len(verdict) == 2:
            verdicts[item["label"]] = (str(verdict[0]), str(verdict[1]))
    return verdicts


def _reason(text: str) -> tuple[str, str]:
    """(kind, one-line reason) from nbmake's failure text; kind is "timed out", "kernel died" or "error"."""
    text = _ANSI.sub("", text)
    if "Kernel died" in text or "DeadKernelError" in text:
        return "kernel died", "the kernel died (crash, out of memory, or os._exit) while running the notebook"
    timed_out = re.search(r"A cell timed out while it was being executed, after (\d+) seconds", text)
    if timed_out:
        preview = re.search(r"cell contents:\s*\n-+\n(.*?)\n", text)
        first_line = preview.group(1).strip() if preview else ""
        return "timed out", f"timed out after {timed_out.group(1)} s (an infinite loop?) in the cell starting {first_line!r}"
    lines = [l.strip() for l in text.splitlines() if l.strip()]
    for i in range(len(lines) - 1, -1, -1):
        if _EXCEPTION_LINE.match(lines[i]):
            return "error", lines[i]
    return "error", (lines[-1] if lines else "nbmake failed")


def collect(prep: _Prepared, ok: bool, text: str, seconds: float, verdicts: dict | None = None) -> list[GradeRow]:
    """The rows of one run notebook, from its signed records, nbmake's outcome and its verdict server's verdicts.

    ``verdicts`` (``{label: (status, message)}``, from :func:`run_nbmake`) decide every exercise whose verdict is
    the grader's: such an exercise scores only if the grader's check passed, whatever the kernel recorded; one
    without a verdict scores nothing.
    """
    verdicts = verdicts or {}
    records, forged = scan.read_records(prep.folder / ".dpg-grader-records.jsonl", prep.key)
    seconds = round(float(seconds), 1)
    kind, reason = ("", "") if ok else _reason(text)
    installed = any(r.get("kind") == "installed" for r in records)

    def where(sha):
        origin = prep.origins.get(sha)
        if origin is None:
            return "a grader cell"
        return f"cell {origin} ({prep.sources.get(origin, '')!r})"

    # dynamic tampering found after a cell, by the graded position of that cell
    tamper_events = [r for r in records if r.get("kind") == "tampered"]
    started = {r.get("sha") for r in records if r.get("kind") == "cell_start"}
    ended = {r.get("sha") for r in records if r.get("kind") == "cell_end"}
    interrupted = [sha for sha in started if sha not in ended]
    stop_cell = where(interrupted[0]) if interrupted else None
    results = {}
    for r in records:
        if r.get("kind") == "check":
            results.setdefault(r.get("label"), []).append(r)
    check_started = {r.get("label") for r in records if r.get("kind") == "check_start"}
    # tampering found after the last check ran still marks the notebook: nothing it changes can be trusted
    last_check = max((i for i, r in enumerate(records) if r.get("kind") == "check"), default=None)
    late = [r for i, r in enumerate(records) if r.get("kind") == "tampered" and last_check is not None and i > last_check]
    # the library changed its own state (a dpgcore bug): graded as usual, and said on every row
    library_notes = [str(r.get("change", "")) for r in records if r.get("kind") == "library_state"][:1]

    rows, stop_named = [], False
    for exercise in prep.exercises:
        label, top = exercise.label, exercise.points
        position = prep.check_positions.get(label, 10**9)
        static = [f for f, p in zip(prep.findings, prep.finding_positions) if p < position]
        got = results.get(label, [])
        if forged:
            status, message = "tampered", f"Exercise {label} not graded: {forged[0]} (something wrote to them)"
        elif static:
            f = static[0]
            status, message = "tampered", (
                f"Exercise {label} not graded: cell {f.cell}, line {f.line} ({prep.sources.get(f.cell, '')!r}) "
                f"{f.what}"
            )
        elif not installed:
            status = kind if kind in ("timed out", "kernel died") else "error"
            message = f"Exercise {label} not graded: the grader's guard cell did not run ({reason or 'no record'})"
        elif len(got) > 1:
            status, message = "tampered", (
                f"Exercise {label} not graded: its check ran {len(got)} times (a cell other than its check cell "
                "called the grader)"
            )
        elif got:
            status, message = got[0].get("status", "error"), got[0].get("message", "")
            if status == "tampered" and tamper_events:
                event = tamper_events[0]
                message = f"Exercise {label} not graded: {event['findings'][0]} in {where(event.get('sha'))}"
            if status not in STATUSES:
                status, message = "tampered", f"Exercise {label} not graded: an unknown outcome was recorded"
        elif label in check_started:  # the check was running when the notebook stopped
            status = kind if kind in ("timed out", "kernel died") else "not reached"
            message = f"Exercise {label}: {reason or 'the check did not finish'} (while its check ran)"
            stop_named = True
        elif prep.check_shas.get(label) in started:
            status, message = "tampered", (
                f"Exercise {label} not graded: its check cell ran but never reached the grader's check "
                "(something in the notebook intercepted it)"
            )
        elif kind in ("timed out", "kernel died") and not stop_named:
            status, message = kind, f"Exercise {label}: {reason}" + (f" ({stop_cell})" if stop_cell else "")
            stop_named = True
        elif kind in ("timed out", "kernel died"):
            status, message = "not reached", f"Exercise {label} not reached: the notebook stopped earlier ({reason})"
        else:
            status, message = "not reached", f"Exercise {label} not reached: its check cell never ran ({reason or 'no record'})"
        if late and status in SCORING:
            status, message = "tampered", (f"Exercise {label} not graded: {late[0]['findings'][0]} in "
                                           f"{where(late[0].get('sha'))}, after the last check ran")
        if status in SCORING and label in prep.outside:
            verdict, why = verdicts.get(label, ("failed", f"Exercise {label} not graded: its check never reached "
                                                          "the grader's verdict server"))
            if verdict != "passed":
                status, message = "failed", why
        points = top if status in SCORING else 0
        if library_notes:
            note = f"note: {library_notes[0]} (dpgcore changed its own state: a library bug to report, not the student's)"
            message = f"{message} ({note})" if message else note
        rows.append(GradeRow(prep.who, prep.name, label, points, top, status, " ".join(message.split()), seconds))
    if not prep.exercises:
        rows.append(GradeRow(prep.who, prep.name, "-", 0, 0, "passed" if ok else "error", reason, seconds))
    return rows


def _nbmake_command(folder: Path, target: str, timeout: int, report: Path) -> list[str]:
    return [
        sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "--rootdir", str(folder), "-c", os.devnull,
        "--nbmake", f"--nbmake-timeout={int(timeout)}", "--overwrite", "-q", f"--junitxml={report}", target,
    ]


def run_nbmake(work: Path, targets: list[str], jobs: int, timeout: int, sandbox: bool = True,
               hide=(), channels=None) -> dict[str, tuple[bool, str, float, dict]]:
    """Run each of ``targets`` (``"sNNNN/name.ipynb"`` under ``work``) in its own nbmake process, ``jobs`` at once.

    With ``sandbox`` each process is sealed (:mod:`dpgcore.course.sandbox`): writable only in its own folder,
    with ``work`` and the folders in ``hide`` out of sight. ``channels`` (:func:`verdict_channels`) gives a
    target its verdict server, started before its kernel, its socket's folder shown read-only in the sandbox
    (nothing else of the grader's is), ended once the sandbox is gone. Returns ``{target: (ok, failure text,
    seconds, verdicts)}`` once every process has ended.
    """
    from concurrent.futures import ThreadPoolExecutor

    environment = {"XLA_FLAGS": XLA_FLAGS, **os.environ}
    environment.pop(settings.GRADER_SEED_VAR, None)  # the grader's inputs are its own (dpgcore.checks._replay)
    # notebooks side by side share the cores: each trains cpus // parallel runs at once (DPGCORE_WORKERS)
    parallel = min(jobs, len(targets)) if jobs > 1 else 1
    environment.setdefault(settings.WORKERS_VAR, str(settings.workers_per_job(parallel)))
    shown = []
    if sandbox:
        from dpgcore.course import sandbox as sealed

        environment = sealed.environment(environment)
        # the grader's compile cache, read-only in every sandbox: what the instructor's runs compiled is read,
        # nothing a notebook compiles is kept (so no notebook leaves a program for another to run)
        cache = settings.compile_cache_dir()
        if cache is not None:
            cache.mkdir(parents=True, exist_ok=True)
            environment[settings.COMPILE_CACHE_VAR] = str(cache.resolve())
            shown.append(cache)
    processes: list = []
    stopping = []
    death = _death_signal()
    limits = sealed.set_limits if sandbox else None

    def preexec():  # in the child, before exec: only calls prepared in the parent (threads are running)
        if limits is not None:
            limits()
        if death is not None:
            death()

    def run(target: str):
        folder = (Path(work) / target).parent.resolve()
        report = folder / ".nbmake-report.xml"
        report.unlink(missing_ok=True)
        command = _nbmake_command(folder, Path(target).name, timeout, report)
        served = (channels or {}).get(target)
        if sandbox:
            command = sealed.command(command, folder, hide=[work, *hide], show=shown + ([served[0]] if served else []))
        if stopping:
            return target, (False, "grading was interrupted", 0.0, {})
        server = _start_server(*served, death) if served else None
        if server is not None:
            processes.append(server)
        verdicts = {}
        try:
            process = subprocess.Popen(command, cwd=folder, env=environment, stdout=subprocess.DEVNULL,
                                       stderr=subprocess.DEVNULL, start_new_session=True, preexec_fn=preexec)
            processes.append(process)
            process.wait()
        finally:
            if server is not None:  # the sandbox is gone: what the server decided is the grader's verdict
                verdicts = _server_verdicts(server, 1.0 if stopping else timeout + 30.0)
                shutil.rmtree(served[0], ignore_errors=True)
        return target, (*_read_report(report), verdicts)

    pool = ThreadPoolExecutor(max_workers=max(1, min(jobs, len(targets))))
    try:
        results = dict(pool.map(run, targets))
    except BaseException:  # Ctrl-C or an error: take every nbmake process group (kernels too) down
        stopping.append(True)
        for process in list(processes):
            _kill_group(process)
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    pool.shutdown(wait=True)
    return results


def _read_report(report: Path) -> tuple[bool, str, float]:
    if not report.exists():
        return False, "nbmake did not report on this notebook", 0.0
    try:
        cases = list(ET.parse(report).getroot().iter("testcase"))
    except ET.ParseError:
        return False, "nbmake's report of this notebook is not readable", 0.0
    if not cases:
        return False, "nbmake did not report on this notebook", 0.0
    case = cases[0]
    failure = next((c for c in case if c.tag in ("failure", "error")), None)
    text = "" if failure is None else (failure.attrib.get("message", "") + "\n" + (failure.text or ""))
    return failure is None, text, float(case.attrib.get("time", 0.0))


def _death_signal():
    """A function for the nbmake child (Linux): die when the grader dies, however it dies (kernels follow)."""
    try:
        import ctypes
        import signal

        prctl = ctypes.CDLL(None, use_errno=True).prctl  # looked up here: the child must not import after fork
    except (OSError, AttributeError):
        return None
    return lambda: prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


def _kill_group(process) -> None:
    import signal

    try:
        os.killpg(process.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass
    process.wait()


def grade_notebook(who: str, name: str, submitted: bytes, master_name: str, master: bytes, timeout: int = 300,
                   workdir=None, sandbox: bool = True) -> list[GradeRow]:
    """Grade one notebook given as bytes: the task a Dask worker runs (``dpgcore.course.cluster``).

    Args:
      who, name: the submission and the file name, copied into the rows.
      submitted: the submitted notebook's bytes.
      master_name, master: the master's file name and bytes.
      timeout: seconds per cell.
      workdir: where the graded notebook is run (a temp dir, removed after, if None).
      sandbox: seal the notebook (:mod:`dpgcore.course.sandbox`); raises ``SandboxUnavailable`` where it cannot.
    """
    timeout = check_timeout(timeout)
    if sandbox:
        from dpgcore.course import sandbox as sealed

        sealed.check_available()
    master_nb = nbformat.reads(master.decode("utf-8"), as_version=4)
    own = workdir is None
    work = Path(tempfile.mkdtemp(prefix="dpg-grade-") if own else workdir).resolve()
    prep = None
    try:
        prep = prepare(who, name, submitted, master_nb, master_name, work / "s0000", timeout)
        if isinstance(prep, list):
            return prep
        target = f"s0000/{name}"
        outcome = run_nbmake(work, [target], 1, timeout, sandbox=sandbox, channels=verdict_channels({target: prep}))
        return collect(prep, *outcome.get(target, (False, "nbmake did not report on this notebook", 0.0)))
    finally:
        if own:
            shutil.rmtree(work, ignore_errors=True)
        if isinstance(prep, _Prepared) and prep.channel is not None:
            shutil.rmtree(prep.channel, ignore_errors=True)
