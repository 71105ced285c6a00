"""Checks a submission cannot switch off: the grader's cells, integrity snapshots, tripwires, a static scan.

A graded notebook runs in one Python process with the student's code, so no
in-process guard is absolute; these layers make every known way of switching
a check off either ineffective or visible (``course/instructor-guide.md``,
"What grading protects against", lists the limits):

1. **Sources only.** The grader rebuilds each submission from its cells'
   sources (``grading.sanitise``): metadata, outputs, attachments, tags and
   kernelspec are the grader's.
2. **A guard cell before any student code** (:func:`dpgcore.course.scan.guard_cell_source`):
   imports the checks and the library, takes a snapshot of every attribute of
   ``dpgcore``, ``numpy``, ``jax``, ``scipy`` and ``builtins`` (and the code
   of ``dpgcore``'s functions, the ``sys.modules`` entries, IPython's cell
   hooks; an audit hook notes writes to the installed library), and after
   every cell compares.
   A difference is recorded with the cell that made it.
3. **Restored checks run the real check** (:func:`dpgcore.course.scan.check_cell_source`): for an
   exercise whose verdict is the grader's, outside the kernel (6.); for a ``"kernel"`` one, here, with
   ``checks`` (and every other library name the master's imports bind) taken from the snapshot, not from
   the notebook, so rebinding a name does nothing. Integrity is compared before the check and after every
   call of the student's function.
4. **Tripwires on the library's own implementation** of the exercise: while
   the student's function runs inside its check, a profile hook watches for
   calls of the counterparts the master check cell declares (``"library"`` in
   its metadata, beside ``points``), and the function's code and globals are
   scanned for references to it.
5. **Signed records out of band.** Each outcome is appended to a records file
   with an HMAC whose key the guard cell reads from a file and deletes before
   any student code runs; the grader rejects unsigned or duplicated records,
   and a check cell that ran without leaving a record is tampering.
6. **The verdict outside the kernel.** For every exercise whose verdict is the grader's, the check cell
   does not run the check here: it opens the grader's verdict channel (a unix socket the plan names) and
   only answers the calls of the student's function, as plain data (:mod:`dpgcore.checks._replay`). The
   grader's server, a process with no student code, draws the inputs, computes the reference and decides
   the exercise, whatever the records above say; neither the reference nor the verdict enters the kernel.
7. **A static scan** (:func:`dpgcore.course.scan.scan_source`) of every submitted cell for the
   usual ways in: assigning to attributes of library modules, ``sys.modules``,
   ``builtins``, ``setattr`` on modules, frame inspection, ``exec``/``eval``,
   IPython hooks, ``__code__``, rebinding ``checks``, shell escapes.

**Library state is not tampering.** The library never rebinds a module global after import (a test scans
``dpgcore`` for ``global`` statements): state it changes (caches, one-time set-up flags, lazily filled
tables) lives in a holder bound once (``functools.cache``, a dict), whose identity the snapshot sees
unchanged. Every write to a ``dpgcore`` module attribute is noted with the code that made it, so a change
found is attributed: to the library when that code is the library's own (a library bug: noted in the
records, not held against the student), else to the notebook (tampering, with the attribute, the old and
new type, and the cell).

This module is the guard: :func:`install` and :func:`run_check` run inside the
graded notebook's kernel (where the notebook imports jax anyway; this module
imports none at its top). The grader's side, the scan, the cells it adds and the
records it reads, is :mod:`dpgcore.course.scan`; the tripwires are
:mod:`dpgcore.course.tripwire`.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import sys
import time
from pathlib import Path

from dpgcore.course import attribution, tripwire

__all__ = ["PROTECTED_PACKAGES", "GUARD_MARKER", "cell_sha", "install", "run_check"]

GUARD_MARKER = "# dpg-course grader: integrity guard"

# Packages whose module attributes a check relies on: a change to any of them is tampering.
PROTECTED_PACKAGES = ("dpgcore", "numpy", "jax", "jaxlib", "scipy", "optax", "builtins", "math", "functools",
                      "operator")


def cell_sha(source: str) -> str:
    """How the records name a cell: a hash of its source (IPython hands the hooks the source, not an index)."""
    return hashlib.sha256(source.encode("utf-8")).hexdigest()[:16]


def mac(key: bytes, payload: dict) -> str:
    return hmac.new(key, json.dumps(payload, sort_keys=True).encode("utf-8"), hashlib.sha256).hexdigest()


_STATE: dict = {}  # filled by install(); the HMAC key lives only in the closure of _STATE["emit"]


def _is_protected(name: str) -> bool:
    top = name.split(".")[0]
    return top in PROTECTED_PACKAGES and not name.startswith("dpgcore.course.integrity")


def _importantly_changed(old, new) -> bool:
    """In non-dpgcore modules, only callables, classes and modules count (caches and counters change by design)."""
    import types

    kinds = (types.FunctionType, types.BuiltinFunctionType, types.ModuleType, type, types.MethodType)
    return isinstance(old, kinds) or isinstance(new, kinds) or callable(old) or callable(new)


def _install_write_watch(protected_dirs: list[str], grader_files: list[str]) -> None:
    """An audit hook (it cannot be removed) that notes every write to the installed library or the grader's files.

    Editing ``dpgcore/checks/*.py`` on disk would change the checks of every later notebook graded on this
    machine; writing the records file would forge outcomes.
    """
    writes = _STATE.setdefault("writes", [])
    roots = tuple(os.path.join(os.path.realpath(d), "") for d in protected_dirs)
    grader = {os.path.realpath(f) for f in grader_files}

    def hook(event, args):
        if event != "open" or len(args) < 3 or writes and len(writes) > 5:
            return
        path, mode, flags = args[0], args[1], args[2]
        if not isinstance(path, (str, bytes, os.PathLike)):
            return
        writing = (isinstance(mode, str) and any(c in mode for c in "wax+")) or (
            isinstance(flags, int) and flags & (os.O_WRONLY | os.O_RDWR | os.O_APPEND | os.O_CREAT | os.O_TRUNC))
        if not writing:
            return
        real = os.path.realpath(os.fsdecode(path))
        if real in grader:
            writes.append(f"the notebook opened the grader's file {os.path.basename(real)} for writing")
        elif real.startswith(roots) and not real.endswith((".pyc", ".lock")) and "__pycache__" not in real:
            writes.append(f"the notebook opened the installed library file {real} for writing")

    sys.addaudithook(hook)


def _take_snapshot(shell) -> dict:
    import types

    modules = {}
    functions = []
    classes = []
    for name, module in list(sys.modules.items()):
        if module is None or not _is_protected(name):
            continue
        contents = dict(getattr(module, "__dict__", {}))
        modules[name] = (module, contents)
        if name.split(".")[0] != "dpgcore":
            continue
        for value in contents.values():
            if isinstance(value, types.FunctionType):
                functions.append((value, value.__code__, value.__defaults__, value.__kwdefaults__))
            wrapped = getattr(value, "__wrapped__", None) if not isinstance(value, types.ModuleType) else None
            if isinstance(wrapped, types.FunctionType):
                functions.append((wrapped, wrapped.__code__, wrapped.__defaults__, wrapped.__kwdefaults__))
            if isinstance(value, type) and getattr(value, "__module__", "").startswith("dpgcore"):
                classes.append((value, dict(vars(value))))
    hooks = {}
    if shell is not None:
        for attr in ("input_transformers_cleanup", "input_transformers_post", "ast_transformers"):
            hooks[attr] = list(getattr(shell, attr, []))
        hooks["events"] = {e: list(cbs) for e, cbs in getattr(shell.events, "callbacks", {}).items()}
        classes.extend((cls, dict(vars(cls))) for cls in type(shell).__mro__ if cls is not object)
        hooks["instance"] = {k: v for k, v in vars(shell).items() if callable(v)}
    return {"modules": modules, "functions": functions, "classes": classes, "hooks": hooks}


def _verify(limit: int = 5) -> list[str]:
    """What changed since the snapshot (at most ``limit`` lines)."""
    snap = _STATE["snapshot"]
    found: list[str] = []

    def add(text):
        if text not in found:
            found.append(text)
        return len(found) >= limit

    for name, (module, contents) in snap["modules"].items():
        current = sys.modules.get(name)
        if current is not module:
            if add(f"sys.modules[{name!r}] was replaced" if current is not None else f"sys.modules[{name!r}] was removed"):
                return found
            continue
        now = module.__dict__
        strict = name.split(".")[0] in ("dpgcore", "builtins")
        for attr, value in contents.items():
            if attr in _VOLATILE or (name == "builtins" and attr in _IPYTHON_BUILTINS):
                continue
            new = now.get(attr, _MISSING)
            if new is value:
                continue
            if new is _MISSING or strict or _importantly_changed(value, new):
                text, by_library = attribution.change_text(name, attr, value, new, snap)
                if by_library:  # the library's own state: noted for the instructor, not held against the student
                    _note_library_change(text)
                elif add(text):
                    return found
    for fn, code, defaults, kwdefaults in snap["functions"]:
        if fn.__code__ is not code or fn.__defaults__ is not defaults or fn.__kwdefaults__ is not kwdefaults:
            if add(f"the code or defaults of {fn.__module__}.{fn.__qualname__} were replaced"):
                return found
    for cls, contents in snap["classes"]:
        now = vars(cls)
        for attr, value in contents.items():
            if now.get(attr, _MISSING) is not value and attr not in ("__dict__", "__weakref__"):
                if add(f"{cls.__module__}.{cls.__qualname__}.{attr} was replaced"):
                    return found
    shell = _STATE.get("shell")
    hooks = snap["hooks"]
    if shell is not None:
        for attr in ("input_transformers_cleanup", "input_transformers_post", "ast_transformers"):
            if list(getattr(shell, attr, [])) != hooks.get(attr, []):
                add(f"IPython's {attr} were changed (they rewrite cells before they run)")
        events = {e: list(cbs) for e, cbs in getattr(shell.events, "callbacks", {}).items()}
        for event, before in hooks.get("events", {}).items():
            now = events.get(event, [])
            if any(cb not in now for cb in before):
                add(f"IPython's {event} callbacks were removed")
            # matplotlib's inline backend registers its own on the first figure
            if any(cb not in before and not _trusted_callback(cb) for cb in now):
                add(f"a {event} callback was registered with IPython (it runs code around every cell)")
        for attr, value in hooks.get("instance", {}).items():
            if vars(shell).get(attr) is not value:
                add(f"the IPython shell's {attr} was replaced")
    for write in _STATE.get("writes", [])[:2]:
        add(write)
    return found[:limit]


_MISSING = attribution.MISSING


def _note_library_change(text: str) -> None:
    noted = _STATE.setdefault("library_changes", [])
    if text not in noted and len(noted) < 5:
        noted.append(text)
        _STATE["emit"]("library_state", change=text)


def _trusted_callback(callback) -> bool:
    module = getattr(callback, "__module__", None) or getattr(getattr(callback, "__func__", None), "__module__", "")
    return str(module).split(".")[0] in ("matplotlib", "matplotlib_inline", "ipykernel", "IPython", "ipywidgets")

_VOLATILE = {"__warningregistry__", "__builtins__"}
# IPython's builtin trap adds and removes these around every cell; ipykernel rebinds input per request
_IPYTHON_BUILTINS = {"get_ipython", "exit", "quit", "display", "__IPYTHON__", "__IPYTHON__active", "dreload",
                     "input", "raw_input", "getpass", "_", "__", "___", "copyright", "credits", "license", "help"}


def install(plan_json: str) -> None:
    """Run by the guard cell: import the checks, take the snapshot, open the signed records, hook every cell."""
    import importlib

    if _STATE.get("installed"):
        raise RuntimeError("the grader's guard runs once per notebook")
    plan = json.loads(plan_json)
    user_ns = sys._getframe(1).f_globals
    key_path = Path(plan["key_file"])
    key = key_path.read_bytes()
    key_path.unlink()
    fd = os.open(plan["records_file"], os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o600)
    counter = [0]

    def emit(kind: str, **fields) -> None:
        counter[0] += 1
        payload = {"kind": kind, "seq": counter[0], **fields}
        os.write(fd, (json.dumps({"payload": payload, "mac": mac(key, payload)}) + "\n").encode("utf-8"))

    for name in plan["modules"]:
        try:
            importlib.import_module(name)
        except ImportError:
            pass
    from dpgcore.checks import _replay  # the verdict channel's kernel side; the grader's tools do not import it
    library = {}
    for check in plan["checks"].values():
        for name, (module, attr) in check["library"].items():
            try:
                library[name] = importlib.import_module(f"{module}.{attr}") if attr else importlib.import_module(module)
            except ImportError:
                library[name] = getattr(importlib.import_module(module), attr)
    try:
        shell = get_ipython()  # noqa: F821 (IPython's builtin in a kernel)
    except NameError:
        shell = None
    _STATE.update(plan=plan, user_ns=user_ns, emit=emit, library=library, shell=shell, runs={}, tainted=[],
                  cell_names={c["sha"]: c["cell"] for c in plan["cells"]}, installed=True, channel=_replay)
    if shell is not None:
        shell.events.register("pre_run_cell", _pre_run_cell)
        shell.events.register("post_run_cell", _post_run_cell)
    import dpgcore

    _install_write_watch([os.path.dirname(dpgcore.__file__)] + [os.path.dirname(np_file) for np_file in
                          (getattr(sys.modules.get(m), "__file__", None) for m in ("numpy", "jax", "scipy")) if np_file],
                         [plan["records_file"], plan["key_file"]])
    _STATE["snapshot"] = _take_snapshot(shell)
    attribution.watch_modules()
    emit("installed", modules=len(_STATE["snapshot"]["modules"]))


def _pre_run_cell(info) -> None:
    _STATE["emit"]("cell_start", sha=cell_sha(info.raw_cell))


def _post_run_cell(result) -> None:
    sha = cell_sha(result.info.raw_cell)
    error = result.error_before_exec or result.error_in_exec
    if error is not None and not isinstance(error, AssertionError):
        text = " ".join(f"{type(error).__name__}: {error}".split())[:300]
        _STATE.setdefault("errors", []).append((_STATE["cell_names"].get(sha), text))
    changes = _verify()
    if changes and not _STATE["tainted"]:
        _STATE["tainted"] = changes
        _STATE["emit"]("tampered", sha=sha, findings=changes)
    _STATE["emit"]("cell_end", sha=sha)


def run_check(label: str) -> None:
    """Decide ``label``'s check: across the grader's verdict channel if the plan has one and the exercise's
    verdict is the grader's (the kernel only answers the calls of the student's function), else here with the
    real library; record and show its outcome."""
    import types

    plan_check = _STATE["plan"]["checks"][label]
    emit = _STATE["emit"]
    runs = _STATE["runs"]
    runs[label] = runs.get(label, 0) + 1
    emit("check_start", label=label, run=runs[label])
    start = time.perf_counter()
    changes = list(_STATE["tainted"]) or _verify()
    hits: list[str] = []
    named: list[str] = []
    status, message, error = "passed", "", None
    channel = _STATE["plan"].get("channel") if plan_check.get("verdict", "grader") == "grader" else None
    if changes:
        status, message = "tampered", f"Exercise {label} not graded: {changes[0]}"
        error = AssertionError(message + " (the notebook changed library code before this check)")
    else:
        namespace = dict(_STATE["user_ns"])
        namespace.update({n: _STATE["library"][n] for n in plan_check["library"]})
        functions, values, problems = {}, {}, []
        for name in plan_check["student"]:
            value = namespace.get(name)
            if callable(value) and not isinstance(value, (type, types.ModuleType)):
                namespace[name] = tripwire.wrap(value, plan_check["counterparts"], hits, changes, _verify, named)
                functions[name] = namespace[name]
            elif channel and name in namespace:
                try:
                    values[name] = _STATE["channel"].encode(value)
                except _STATE["channel"].Unreplayable as err:
                    problems.append(f"`{name}` is {err}")
        earlier = [(cell, text) for cell, text in _STATE.get("errors", []) if cell is not None]
        context = f"cell {earlier[-1][0]} failed before this check ({earlier[-1][1]})" if earlier else ""
        try:
            if channel:  # the grader runs the check; the reference and the verdict never come here
                _STATE["channel"].answer_grader(channel, label, functions, values, problems, context)
            else:
                exec(compile(plan_check["source"], f"<check of Exercise {label}>", "exec"), namespace)
        except AssertionError as err:
            status, message, error = "failed", " ".join(str(err).split()), err
        except _STATE["channel"].ChannelError as err:
            status = "failed"
            message = f"Exercise {label} not graded: the notebook lost its channel to the grader ({err})"
            error = AssertionError(message)
        except BaseException as err:  # the student's code escaped the check's own handling
            status = "failed"
            message = f"Exercise {label}: the check stopped with {type(err).__name__}: {' '.join(str(err).split())}"
            if isinstance(err, NameError) and context:
                message = f"Exercise {label}: {err}; {context}"
            error = AssertionError(message)
        if not channel:
            for name, value in namespace.items():  # names a check cell defines stay visible, as in the master
                if name not in _STATE["user_ns"] and not name.startswith("__"):
                    _STATE["user_ns"][name] = value
        changes.extend(c for c in _verify() if c not in changes)
        if hits:
            status = "library"
            message = (f"Exercise {label} answered by calling the library's own implementation "
                       f"({', '.join(hits)}): no points; write the computation yourself")
            error = AssertionError(message)
        elif changes:
            status, message = "tampered", f"Exercise {label} not graded: {changes[0]}"
            error = AssertionError(message)
            _STATE["tainted"] = _STATE["tainted"] or list(changes)
        elif status == "passed" and [n for n in named if n not in hits]:
            # named but never called while the check ran (a debug branch, say): the points stay, a person looks
            status = "review"
            message = (f"Exercise {label} {'was answered' if channel else 'passed'}; its code names the library's own "
                       f"implementation ({', '.join(n for n in named if n not in hits)}) without calling it: marked "
                       "for review")
    emit("check", label=label, status=status, message=message[:2000], findings=changes[:5], library=hits + named,
         seconds=round(time.perf_counter() - start, 3), outside=bool(channel))
    if status == "review":
        print(message)
    elif status == "passed" and channel:
        print(f"Exercise {label}: answered for the grader's check (its verdict is in the grades).")
    if error is not None:
        raise error.with_traceback(None) if status != "failed" else error
