"""The verdict outside the student's process: the grader runs the check, the kernel only answers its calls.

While a graded notebook runs, a verdict server (:func:`serve`, started by the grader as ``python -m
dpgcore.checks._replay --serve FD`` outside the sandbox and before the kernel; it runs no student code) listens on
a unix socket in a folder of the grader's that the sandbox sees read-only. For an exercise whose verdict is the
grader's, the restored check cell (:func:`dpgcore.course.integrity.run_check`) does not run the check in the
kernel: it sends the exercise's label and the notebook values the check reads (``mdp``, ``prob``), then answers
the server's requests (:func:`answer_grader`). The server runs the master's check with the real library: it
draws the inputs and computes the reference, and each call of the student's function becomes a request
``{"call": name, "args", "kwargs"}``; the kernel calls the function and sends back what it returned, or the
type, message and line of what it raised. The reference never exists in the kernel and the verdict never
reaches it, so reading a check's frames, tracebacks or objects from the notebook finds nothing to copy. Every
check draws its inputs from the grader's seed (drawn when the server starts, or ``DPGCORE_GRADER_SEED``), not
its default: a notebook that ran the public check itself and stored what it saw holds answers to other inputs.

What the kernel sends is plain data (:mod:`dpgcore.checks._plain`: numbers, strings, arrays as ``.npy`` bytes, the library's
named tuples and dataclasses; never a pickle), decoded by the server before the check looks at it; the server
never runs code that came from the kernel, and resolves a type it names only among the modules it has loaded.
Only the server's requests carry functions (a check's test function, the network functions of 9.1, optax's
optimizers): a library function travels by name, a function the check made as the code and closure of the
library's own lambda, rebuilt in the kernel (``encode(value, code=True)``). Messages are length-prefixed JSON of at
most :data:`MESSAGE_BYTES`; anything else (malformed, too long, a closed connection, a kernel that dies while its
check runs) leaves that exercise "not graded", never an error in the grader. A label is decided once: a second
request for it fails it.

A check that traces the student's function (``jax.grad`` over it) runs that step as a probe
(:mod:`dpgcore.checks._probes`): its request ``{"call": name, "probe": probe, "args", "kwargs"}`` names the
probe, and the kernel runs only a probe it finds by that plain name in ``_probes.PROBES``, with the student's
function, and sends back what it returned; any other name leaves the exercise "not graded". A check that
hands the function to a training loop cannot be served; its master check cell says ``"verdict": "kernel"`` in its
metadata, and the in-kernel guard (:mod:`dpgcore.course.integrity`) decides it. Which exercises those are is the
grader's (the master's) to say, never the kernel's. A served check that traces the function outside a probe
gets the ``TypeError`` a numpy function would give.
"""

from __future__ import annotations

import contextlib
import io
import json
import secrets
import select
import socket
import sys

import numpy as np

from dpgcore.checks._plain import Traced, Unreplayable, _named, decode, encode
from dpgcore.checks._probes import PROBES

__all__ = ["MESSAGE_BYTES", "ChannelError", "NotGraded", "Unreplayable", "encode", "decode", "send", "receive",
           "answer_grader", "serve_check", "serve"]

MESSAGE_BYTES = 64 << 20  # one message either way; notebook 13's VAE parameters, the largest input, are ~1 MB
_EXCEPTION_MODULES = ("builtins", "numpy", "dpgcore", "jax", "jaxlib", "scipy", "optax")
_STUDENT_FILE = "<the notebook's code>"


class ChannelError(Exception):
    """The other side closed the channel, or sent what is not a message (malformed, or over the size limit)."""


class NotGraded(BaseException):
    """The grader's check cannot finish for a reason that is not the student's answer.

    A ``BaseException``, so a check's own handling of the student's errors does not turn it into a message.
    """


# ----------------------------------------------------------------------------------------------------------
# The channel: length-prefixed JSON messages over a unix socket
# ----------------------------------------------------------------------------------------------------------


def send(conn: socket.socket, message: dict) -> None:
    """Write one message; :class:`ChannelError` if it is over :data:`MESSAGE_BYTES` or the other side is gone."""
    body = json.dumps(message).encode("utf-8")
    if len(body) > MESSAGE_BYTES:
        raise ChannelError(f"a message of {len(body)} bytes, over the limit of {MESSAGE_BYTES}")
    try:
        conn.sendall(len(body).to_bytes(8, "big") + body)
    except OSError as err:
        raise ChannelError(f"the other side closed the channel ({type(err).__name__})") from None


def _read(conn: socket.socket, n: int, stop) -> bytes:
    chunks, got = [], 0
    while got < n:
        if stop is not None:
            ready, _, _ = select.select([conn, stop], [], [])
            if conn not in ready:
                raise ChannelError("grading ended while the check waited for the notebook")
        try:
            chunk = conn.recv(min(n - got, 1 << 20))
        except OSError as err:
            raise ChannelError(f"the channel failed ({type(err).__name__})") from None
        if not chunk:
            raise ChannelError("the notebook closed the channel (its kernel stopped or died)" if stop is not None
                               else "the grader closed the channel")
        chunks.append(chunk)
        got += len(chunk)
    return b"".join(chunks)


def receive(conn: socket.socket, stop=None) -> dict:
    """Read one message (a JSON object); :class:`ChannelError` for anything else, or when ``stop`` becomes readable."""
    size = int.from_bytes(_read(conn, 8, stop), "big")
    if size > MESSAGE_BYTES:
        raise ChannelError(f"a message of {size} bytes, over the limit of {MESSAGE_BYTES}")
    body = _read(conn, size, stop)
    try:
        message = json.loads(body.decode("utf-8"))
    except (ValueError, RecursionError):
        raise ChannelError("a message that is not JSON") from None
    if not isinstance(message, dict):
        raise ChannelError("a message that is not a JSON object")
    return message


# ----------------------------------------------------------------------------------------------------------
# The kernel's side
# ----------------------------------------------------------------------------------------------------------


def _array_leaves(value, out: list) -> list:
    """The writable numpy arrays in ``value`` (through lists, tuples and dicts), in one order on both sides."""
    if isinstance(value, np.ndarray):
        out.append(value)
    elif isinstance(value, (list, tuple)):
        for item in value:
            _array_leaves(item, out)
    elif isinstance(value, dict):
        for item in value.values():
            _array_leaves(item, out)
    return out


def _where(err: BaseException) -> str:
    """The line of the student's code the error came from (the last frame outside the library), or ""."""
    import traceback

    frames = [f for f in traceback.extract_tb(err.__traceback__)
              if "dpgcore" not in f.filename and "site-packages" not in f.filename and "dist-packages" not in f.filename]
    return (frames[-1].line or "").strip()[:300] if frames else ""


def _reply(fn, request: dict) -> dict:
    """The kernel's answer to one call: what ``fn`` returned, or what it raised."""
    try:
        args = [decode(a, code=True) for a in request.get("args", [])]
        kwargs = {str(k): decode(v, code=True) for k, v in request.get("kwargs", {}).items()}
    except Exception as err:
        return {"unsendable": f"inputs the notebook could not rebuild ({type(err).__name__}: {err})"}
    arrays = _array_leaves((args, kwargs), [])
    before = [a.copy() for a in arrays]
    try:
        result = fn(*args, **kwargs)
    except Exception as err:
        kind = type(err)
        return {"raised": [f"{kind.__module__}.{kind.__qualname__}", str(err)[:2000], _where(err)]}
    try:
        reply = {"answer": encode(result)}
    except Unreplayable as err:
        return {"unsendable": f"it returned {err}"}
    changed = [[i, encode(a)] for i, (a, b) in enumerate(zip(arrays, before))
               if a.shape != b.shape or not np.array_equal(a, b, equal_nan=True)]
    if changed:  # the check fails a function that changes its inputs in place: it sees the change on its side
        reply["mutated"] = changed
    return reply


def answer_grader(path: str, label: str, functions: dict, values: dict, problems: list, context: str = "") -> None:
    """In the kernel: ask the grader's verdict server at ``path`` to run ``label``'s check, and answer its calls.

    Args:
      path: the server's socket.
      label: the exercise.
      functions: ``{name: the student's function}`` (wrapped by the guard's tripwire).
      values: ``{name: encode(value)}``, the notebook's other values the check reads.
      problems: what could not be encoded (the server fails the exercise, naming it).
      context: what the notebook's earlier failure was, for the check's message if a name is missing.

    Returns when the server says it is done; learns nothing of the reference or the verdict. Raises
    :class:`ChannelError` if there is no server or the channel fails.
    """
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as conn:
        try:
            conn.connect(path)
        except OSError as err:
            raise ChannelError(f"no verdict server answers at {path} ({type(err).__name__})") from None
        send(conn, {"label": label, "values": values, "functions": sorted(functions), "problems": problems[:5],
                    "context": context[:500]})
        while True:
            request = receive(conn)
            if request.get("done") is True or not isinstance(request.get("call"), str):
                return
            fn = functions.get(request["call"])
            if fn is not None and "probe" in request:  # only a probe of dpgcore.checks._probes, by its plain name
                probe = PROBES.get(request["probe"]) if type(request["probe"]) is str else None
                fn = None if probe is None else (lambda *a, _p=probe, _f=fn, **k: _p(_f, *a, **k))
                missing = f"no probe `{str(request['probe'])[:100]}` in dpgcore.checks._probes"
            else:
                missing = f"no function `{request['call']}`"
            reply = _reply(fn, request) if fn is not None else {"unsendable": missing}
            try:
                send(conn, reply)
            except ChannelError as err:
                if "over the limit" not in str(err):
                    raise
                send(conn, {"unsendable": f"an answer over the channel's limit of {MESSAGE_BYTES} bytes"})


# ----------------------------------------------------------------------------------------------------------
# The grader's side: the verdict server (no student code runs here)
# ----------------------------------------------------------------------------------------------------------


def _exception(kind, message, line) -> Exception:
    """The student's exception, rebuilt as a library or builtin type (else ``RuntimeError``), raised from ``line``."""
    import linecache

    module, _, name = str(kind).rpartition(".")
    found = _named(module, name) if module.split(".")[0] in _EXCEPTION_MODULES else None
    try:
        error = found(str(message)) if isinstance(found, type) and issubclass(found, Exception) else None
    except Exception:
        error = None
    error = error if error is not None else RuntimeError(str(message))
    if not (isinstance(line, str) and line):
        return error
    # the check names the student's line from the traceback's last frame outside the library: give it one
    linecache.cache[_STUDENT_FILE] = (len(line) + 1, None, [line + "\n"], _STUDENT_FILE)
    try:
        exec(compile("raise error", _STUDENT_FILE, "exec"), {"error": error})
    except Exception as raised:
        return raised
    return error


def _proxy(name: str, conn: socket.socket, stop):
    """The student's function as the grader's check sees it: each call asks the kernel across the channel, and
    so does each probe of it (``__dpg_probe__(probe, *args, **kwargs)``, :func:`dpgcore.checks._probes.run`)."""

    def ask(probe, args, kwargs):
        what = f"`{name}`" if probe is None else f"the probe `{probe}` of `{name}`"
        try:
            request = {"call": name, "args": [encode(a, code=True) for a in args],
                       "kwargs": {k: encode(v, code=True) for k, v in kwargs.items()}}
        except Traced:  # the check differentiates or jits through the function: what a numpy function would give
            raise TypeError(f"jax cannot trace `{name}` across the grader's channel (a check whose verdict rests on "
                            "tracing the student's function runs that part as a probe, dpgcore.checks._probes)") from None
        except Unreplayable as err:
            raise NotGraded(f"the check calls {what} with {err}, which cannot travel to the notebook") from None
        if probe is not None:
            request["probe"] = probe
        try:
            send(conn, request)
            reply = receive(conn, stop)
        except ChannelError as err:
            raise NotGraded(f"{err}, while its check waited for {what}") from None
        if isinstance(reply.get("raised"), list) and len(reply["raised"]) == 3:
            raise _exception(*reply["raised"])
        if "unsendable" in reply:
            raise NotGraded(f"{what}: {str(reply['unsendable'])[:300]}, which the grader cannot check outside the "
                            "notebook; return arrays, numbers or the library's named tuples")
        if "answer" not in reply:
            raise NotGraded(f"the notebook's reply to a call of {what} is not an answer")
        try:
            answer = decode(reply["answer"])
            mutated = reply.get("mutated") or []
            leaves = _array_leaves((args, kwargs), [])
            for index, data in mutated:  # what the function changed in place, so the check sees it
                new = decode(data)
                if type(index) is int and 0 <= index < len(leaves) and np.shape(new) == leaves[index].shape:
                    np.copyto(leaves[index], new, casting="unsafe")
        except Exception as err:
            raise NotGraded(f"the answer of {what} cannot be read ({type(err).__name__})") from None
        return answer

    def student(*args, **kwargs):
        return ask(None, args, kwargs)

    student.__name__ = student.__qualname__ = name
    student.__dpg_proxy__ = True
    student.__dpg_probe__ = lambda probe, *args, **kwargs: ask(str(probe), args, kwargs)
    return student


def _library(bindings: dict) -> dict:
    import importlib

    found = {}
    for name, (module, attr) in bindings.items():
        if attr is None:
            found[name] = importlib.import_module(module)
            continue
        try:
            found[name] = importlib.import_module(f"{module}.{attr}")
        except ImportError:
            found[name] = getattr(importlib.import_module(module), attr)
    return found


class _SeededChecks:
    """``dpgcore.checks`` (or one of its modules) as the grader's run of a check sees it: every check called
    through it draws its inputs from the grader's ``seed`` unless the call names one.

    The seed is the grader's, drawn when its server starts, so a notebook that ran the public check itself
    (its default seed) and stored what its function saw holds answers to other inputs.
    """

    def __init__(self, module, seed: int):
        self._module, self._seed = module, seed

    def __getattr__(self, name):
        return _seeded(getattr(self._module, name), self._seed)


def _seeded(value, seed: int | None):
    """``value`` (a library binding of a check cell) with the grader's ``seed`` in each check it holds."""
    import functools
    import inspect
    import types

    if seed is None:
        return value
    if isinstance(value, types.ModuleType) and value.__name__.startswith("dpgcore.checks"):
        return _SeededChecks(value, seed)
    if (callable(value) and getattr(value, "__module__", "").startswith("dpgcore.checks")
            and "seed" in inspect.signature(value).parameters):
        return functools.partial(value, seed=seed)
    return value


def serve_check(check: dict, hello: dict, conn: socket.socket, stop=None, seed: int | None = None) -> tuple[str, str]:
    """Run one master check (``check``: its ``source``, ``library`` bindings, ``student`` names) for the kernel
    whose first message is ``hello``, calling its functions across ``conn``.

    With ``seed``, every check the cell calls draws its inputs from it (:class:`_SeededChecks`), and a failure's
    message names it, so the student can run the same check again (``seed=...``) once grading is over.

    Returns ``(status, message)``: ``passed`` with no message, or ``failed`` with the check's message or why the
    exercise is not graded.
    """
    label = str(hello.get("label", "?"))
    problems, values, functions = hello.get("problems") or [], hello.get("values") or {}, hello.get("functions") or []
    if not (isinstance(problems, list) and isinstance(values, dict) and isinstance(functions, list)):
        return "failed", f"Exercise {label} not graded: the notebook's request is malformed"
    if problems:
        return "failed", (f"Exercise {label} not graded: {str(problems[0])[:300]}, which the grader cannot check "
                          "outside the notebook; return arrays, numbers or the library's named tuples")
    namespace = {"__name__": "__dpg_verdict__"}
    namespace.update({name: _seeded(value, seed) for name, value in _library(check["library"]).items()})
    drawn = "" if seed is None else f" (the grader's inputs: seed={seed})"
    try:
        decoded = {str(name): decode(data) for name, data in values.items()}
    except Exception as err:
        return "failed", f"Exercise {label} not graded: the notebook's values cannot be read ({type(err).__name__})"
    for name in check["student"]:
        if name in functions:
            namespace[name] = _proxy(name, conn, stop)
        elif name in decoded:
            namespace[name] = decoded[name]
    try:
        with contextlib.redirect_stdout(io.StringIO()):  # the check's "passed" line; stdout carries the verdicts
            exec(compile(check["source"], f"<the grader's check of Exercise {label}>", "exec"), namespace)
    except NotGraded as err:
        return "failed", f"Exercise {label} not graded: {err}"
    except AssertionError as err:
        return "failed", " ".join(str(err).split()) + drawn
    except Exception as err:
        message = f"Exercise {label}: the check stopped with {type(err).__name__}: {' '.join(str(err).split())}{drawn}"
        context = hello.get("context")
        if isinstance(err, NameError) and isinstance(context, str) and context:
            message = f"Exercise {label}: {err}; {context}"
        return "failed", message
    return "passed", ""


def _done(conn: socket.socket) -> None:
    with contextlib.suppress(ChannelError):
        send(conn, {"done": True})


def serve(listener: socket.socket, checks: dict, stop, report, seed: int | None = None) -> dict:
    """Serve one notebook's checks on ``listener`` until ``stop`` (a readable file or descriptor: the grader
    closes it once the notebook's sandbox is gone) becomes readable.

    ``report(label, [status, message])`` is called whenever a label's verdict is decided or changes; returns
    ``{label: [status, message]}``. A second request for a label fails it; a request for a label not in
    ``checks`` (a "kernel" exercise) is told it is done. ``seed``: the grader's inputs (:func:`serve_check`).
    """
    verdicts: dict[str, list] = {}
    asked: dict[str, int] = {}
    while True:
        ready, _, _ = select.select([listener, stop], [], [])
        if listener not in ready:
            return verdicts
        try:
            conn, _ = listener.accept()
        except OSError:
            continue
        with conn:
            try:
                hello = receive(conn, stop)
            except ChannelError:
                continue
            label = hello.get("label")
            if not isinstance(label, str) or label not in checks:
                _done(conn)
                continue
            asked[label] = asked.get(label, 0) + 1
            if asked[label] > 1:
                verdict = ["failed", f"Exercise {label} not graded: its check asked the grader {asked[label]} times "
                                     "(a cell other than its check cell ran it)"]
            else:
                try:
                    verdict = list(serve_check(checks[label], hello, conn, stop, seed))
                except Exception as err:  # the grader's own failure: never the student's points, never a crash
                    verdict = ["failed", f"Exercise {label} not graded: the grader's check stopped "
                                         f"({type(err).__name__})"]
            _done(conn)
        if verdicts.get(label) != verdict:
            verdicts[label] = verdict
            report(label, verdict)


def main(argv: list[str] | None = None) -> int:
    """``python -m dpgcore.checks._replay --serve FD``: serve the checks on stdin's first line (JSON ``{"checks"}``)
    on the listening socket ``FD`` until stdin closes; one JSON line ``{"label", "verdict"}`` on stdout per verdict."""
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2 or argv[0] != "--serve" or not argv[1].isdigit():
        print("usage: python -m dpgcore.checks._replay --serve FD (a listening unix socket)", file=sys.stderr)
        return 2
    listener = socket.socket(fileno=int(argv[1]))
    checks = json.loads(sys.stdin.buffer.readline())["checks"]
    from dpgcore import rl

    rl.setup()

    def report(label, verdict):
        print(json.dumps({"label": label, "verdict": verdict}), flush=True)

    from dpgcore import settings

    # the inputs every check draws: the grader's, unknown to the notebook (checks' seeds are integers in [0, 2**63))
    seed = settings.grader_seed()
    serve(listener, checks, sys.stdin.fileno(), report, seed=secrets.randbelow(2**63) if seed is None else seed)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
