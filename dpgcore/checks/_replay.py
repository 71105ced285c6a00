"""The verdict outside the student's process: a check's answers recorded in the kernel, replayed by the grader.

While a graded notebook runs, each check calls the student's function on the
check's own inputs (in the kernel: the student sees the message at once). The
guard records, per call, a fingerprint of the inputs and what the function
returned, as plain data (numbers, strings, arrays written as ``.npy`` bytes;
never a pickle), and the notebook values the check reads (``mdp``, ``prob``).
After the notebook's sandbox is gone, a process that runs no student code
(:func:`replay_checks`, started as ``python -m dpgcore.checks._replay``) runs the
master's check again with the real library: the check draws the same inputs,
computes its reference, and each call of the student's function returns the
recorded answer, provided the inputs' fingerprint is the one recorded. That run's
outcome is the verdict. So what the kernel can change is only what the function
returned on the grader's inputs, which is what a student may change anyway:
rewriting a check, the guard, the records or the library inside the kernel earns
nothing.

An exercise whose check traces the student's function (``jax.grad`` or
``jax.jit`` over it) or hands it to a training loop cannot be replayed from
recorded answers; its master check cell says ``"verdict": "kernel"`` in its
metadata, and the in-kernel guard (:mod:`dpgcore.course.integrity`) decides it, as
before. Which exercises those are is the grader's (the master's) to say, never
the kernel's.
"""

from __future__ import annotations

import base64
import builtins
import contextlib
import dataclasses
import hashlib
import io
import json
import sys

import numpy as np

__all__ = ["Unreplayable", "Mismatch", "encode", "decode", "fingerprint", "recorder", "replay_checks"]

_TRUSTED_TYPES = ("dpgcore.", "optax.", "jax.")  # named tuples and dataclasses rebuilt on replay


class Unreplayable(Exception):
    """A value that cannot travel as plain data (a function, a traced array, an object of the notebook's)."""


class Mismatch(BaseException):
    """Replay asked for an answer the notebook did not record (other inputs, or more calls): not graded.

    A ``BaseException``, so a check's own handling of the student's errors does not turn it into a message.
    """


def _is_tracer(value) -> bool:
    kind = type(value)
    return any(k.__name__.endswith("Tracer") for k in kind.__mro__)


def _array_text(array: np.ndarray) -> str:
    buffer = io.BytesIO()
    np.save(buffer, array, allow_pickle=False)
    return base64.b64encode(buffer.getvalue()).decode("ascii")


def _type_name(kind: type) -> str:
    return f"{kind.__module__}.{kind.__qualname__}"


def encode(value, depth: int = 0):
    """``value`` as JSON-able plain data; raises :class:`Unreplayable` for what cannot be."""
    if depth > 20:
        raise Unreplayable("a value nested more than 20 levels deep")
    if value is None or isinstance(value, (bool, str)):
        return {"t": "py", "v": value}
    if isinstance(value, (int, float)) and type(value) in (int, float):
        return {"t": "py", "v": value}
    if _is_tracer(value):
        raise Unreplayable("a traced array (the check runs the function under jax)")
    kind = type(value)
    if isinstance(value, np.generic):
        return {"t": "npscalar", "v": _array_text(np.asarray(value))}
    if isinstance(value, np.ndarray):
        if value.dtype == object:
            raise Unreplayable("an array of Python objects")
        return {"t": "np", "v": _array_text(value)}
    if _type_name(kind).startswith("jax") and hasattr(value, "__array__") and hasattr(value, "dtype"):
        try:
            return {"t": "jax", "v": _array_text(np.asarray(value))}
        except (TypeError, ValueError):
            raise Unreplayable("a typed PRNG key") from None
    if _type_name(kind) == "dpgcore.tabular.mdp.FiniteMDP":  # its reward and transition travel as their arrays
        params = value.params
        if not (isinstance(params, dict) and set(params) == {"base", "target", "curvature", "W", "z"}):
            raise Unreplayable("an MDP that tabular.random_mdp did not make (its reward is a function)")
        return {"t": "mdp", "v": encode({**params, "mu0": value.mu0, "gamma": value.gamma}, depth + 1)}
    if isinstance(value, tuple) and hasattr(value, "_fields"):
        if not _type_name(kind).startswith(_TRUSTED_TYPES):
            raise Unreplayable(f"a named tuple of the notebook's ({kind.__name__})")
        return {"t": "namedtuple", "type": _type_name(kind), "v": [encode(v, depth + 1) for v in value]}
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        if not _type_name(kind).startswith(_TRUSTED_TYPES):
            raise Unreplayable(f"a dataclass of the notebook's ({kind.__name__})")
        fields = {f.name: encode(getattr(value, f.name), depth + 1) for f in dataclasses.fields(value)}
        return {"t": "dataclass", "type": _type_name(kind), "v": fields}
    if kind in (tuple, list):
        return {"t": kind.__name__, "v": [encode(v, depth + 1) for v in value]}
    if kind is dict:
        if not all(type(k) in (str, int) for k in value):
            raise Unreplayable("a dict whose keys are not strings or integers")
        return {"t": "dict", "v": [[k, encode(v, depth + 1)] for k, v in value.items()]}
    if callable(value):
        raise Unreplayable(f"a function ({getattr(value, '__name__', kind.__name__)})")
    raise Unreplayable(f"an object of type {kind.__name__}")


def _resolve_type(dotted: str) -> type:
    import importlib

    if not dotted.startswith(_TRUSTED_TYPES):
        raise ValueError(f"untrusted type {dotted!r}")
    module, _, qualname = dotted.rpartition(".")
    parts = dotted.split(".")
    for i in range(len(parts) - 1, 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        for attr in parts[i:]:
            obj = getattr(obj, attr)
        if not isinstance(obj, type):
            raise ValueError(f"{dotted!r} is not a type")
        return obj
    raise ValueError(f"cannot import {module!r} for {qualname!r}")


def _array(text: str) -> np.ndarray:
    return np.load(io.BytesIO(base64.b64decode(text.encode("ascii"))), allow_pickle=False)


def decode(data):
    """The value :func:`encode` wrote (arrays come back with their dtype; jax arrays as jax arrays)."""
    kind, value = data["t"], data["v"]
    if kind == "py":
        return value
    if kind == "np":
        return _array(value)
    if kind == "npscalar":
        return _array(value)[()]
    if kind == "jax":
        import jax.numpy as jnp

        return jnp.asarray(_array(value))
    if kind in ("tuple", "list"):
        items = [decode(v) for v in value]
        return tuple(items) if kind == "tuple" else items
    if kind == "dict":
        return {k: decode(v) for k, v in value}
    if kind == "mdp":
        from dpgcore import tabular

        return tabular.quadratic_softmax_mdp(**decode(value))
    if kind == "namedtuple":
        return _resolve_type(data["type"])(*[decode(v) for v in value])
    if kind == "dataclass":
        return _resolve_type(data["type"])(**{k: decode(v) for k, v in value.items()})
    raise ValueError(f"unknown kind {kind!r}")


def _canonical(value, out: list, depth: int = 0) -> None:
    """Bytes naming ``value``: arrays by dtype, shape and contents; functions and objects by their type only."""
    if depth > 20:
        out.append(b"deep")
        return
    if _is_tracer(value):
        raise Unreplayable("a traced array (the check runs the function under jax)")
    if value is None or isinstance(value, (bool, int, float, str, complex)) and type(value) in (bool, int, float, str, complex):
        out.append(f"{type(value).__name__}:{value!r};".encode())
        return
    if isinstance(value, (np.ndarray, np.generic)) or (_type_name(type(value)).startswith("jax")
                                                        and hasattr(value, "__array__") and hasattr(value, "dtype")):
        try:
            array = np.asarray(value)
        except (TypeError, ValueError):  # a typed PRNG key: its raw data names it
            import jax

            array = np.asarray(jax.random.key_data(value))
        if array.dtype != object:
            out.append(f"array:{array.dtype.str}:{array.shape};".encode())
            out.append(np.ascontiguousarray(array).tobytes())
            return
    if isinstance(value, (tuple, list)):
        out.append(f"{_type_name(type(value))}[{len(value)}];".encode())
        for item in value:
            _canonical(item, out, depth + 1)
        return
    if isinstance(value, dict):
        out.append(f"dict[{len(value)}];".encode())
        for key in sorted(value, key=repr):
            _canonical(key, out, depth + 1)
            _canonical(value[key], out, depth + 1)
        return
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        out.append(f"{_type_name(type(value))};".encode())
        for field in dataclasses.fields(value):
            _canonical(getattr(value, field.name), out, depth + 1)
        return
    out.append(f"object:{_type_name(type(value))};".encode())  # a function, a network spec: its type only


def fingerprint(args: tuple, kwargs: dict) -> str:
    """A hash of a call's inputs, the same in the kernel and in the replay for the same inputs."""
    out: list[bytes] = []
    _canonical(tuple(args), out)
    _canonical(dict(kwargs), out)
    return hashlib.sha256(b"".join(out)).hexdigest()


def recorder(fn, calls: list, problems: list):
    """``fn`` wrapped for the kernel: each call's fingerprint and answer (or exception) appended to ``calls``.

    What cannot be recorded goes to ``problems`` (the exercise is then not graded outside the kernel).
    """
    import functools

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            entry = {"inputs": fingerprint(args, kwargs)}
        except Unreplayable as err:
            problems.append(f"its inputs are {err}")
            entry = {"inputs": None}
        try:
            result = fn(*args, **kwargs)
        except Exception as err:
            entry["raised"] = [type(err).__name__, str(err)[:2000]]
            calls.append(entry)
            raise
        try:
            entry["answer"] = encode(result)
        except Unreplayable as err:
            problems.append(f"it returned {err}")
        calls.append(entry)
        return result

    return wrapper


def _stub(name: str, calls: list):
    """The student's function as the replay sees it: the recorded answers, in order, for the same inputs."""
    position = [0]

    def replayed(*args, **kwargs):
        if position[0] >= len(calls):
            raise Mismatch(f"the check called `{name}` more often than the notebook recorded")
        entry = calls[position[0]]
        position[0] += 1
        if entry.get("inputs") != fingerprint(args, kwargs):
            raise Mismatch(f"call {position[0]} of `{name}` was recorded for other inputs than the check's")
        if "raised" in entry:
            kind, message = entry["raised"]
            error = getattr(builtins, kind, None)
            if not (isinstance(error, type) and issubclass(error, Exception)):
                error = RuntimeError
            raise error(message)
        if "answer" not in entry:
            raise Mismatch(f"call {position[0]} of `{name}` has no recorded answer")
        return decode(entry["answer"])

    replayed.__name__ = name
    return replayed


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


def replay_check(check: dict, answers: dict) -> tuple[str, str]:
    """Run one master check (``check``: its ``source``, ``library`` bindings, ``student`` names) on recorded answers.

    Returns ``(status, message)``: ``passed`` with no message, or ``failed`` with the check's message.
    """
    label = answers.get("label", "?")
    if answers.get("problems"):
        return "failed", (f"Exercise {label} not graded: {answers['problems'][0]}, which the grader cannot check "
                          "outside the notebook; return arrays, numbers or the library's named tuples")
    namespace = {"__name__": "__dpg_replay__"}
    namespace.update(_library(check["library"]))
    try:
        values = {name: decode(data) for name, data in answers.get("values", {}).items()}
    except (ValueError, KeyError, TypeError, AttributeError, ImportError) as err:
        return "failed", f"Exercise {label} not graded: the recorded values cannot be read ({err})"
    for name in check["student"]:
        if name in answers.get("calls", {}):
            namespace[name] = _stub(name, answers["calls"][name])
        elif name in values:
            namespace[name] = values[name]
        else:
            return "failed", f"Exercise {label} not graded: nothing was recorded for `{name}`"
    try:
        with contextlib.redirect_stdout(io.StringIO()):  # the check's "passed" line; stdout carries the verdicts
            exec(compile(check["source"], f"<replayed check of Exercise {label}>", "exec"), namespace)
    except Mismatch as err:
        return "failed", f"Exercise {label} not graded: {err}"
    except AssertionError as err:
        return "failed", " ".join(str(err).split())
    except Exception as err:
        return "failed", f"Exercise {label}: the check stopped with {type(err).__name__}: {' '.join(str(err).split())}"
    return "passed", ""


def replay_checks(checks: dict, lines: list[str]) -> dict:
    """``{label: [status, message]}`` for every check in ``checks``, from the answers file's ``lines``.

    A label with no answers, or answers recorded more than once, is ``failed``.
    """
    recorded: dict[str, list] = {}
    for line in lines:
        try:
            entry = json.loads(line)
        except ValueError:
            continue
        if isinstance(entry, dict) and isinstance(entry.get("label"), str):
            recorded.setdefault(entry["label"], []).append(entry)
    verdicts = {}
    for label, check in checks.items():
        found = recorded.get(label, [])
        if not found:
            verdicts[label] = ["failed", f"Exercise {label} not graded: the notebook recorded no answers for its check"]
        elif len(found) > 1:
            verdicts[label] = ["failed", f"Exercise {label} not graded: answers were recorded {len(found)} times"]
        else:
            try:
                verdicts[label] = list(replay_check(check, found[0]))
            except Exception as err:  # malformed answers: never the student's points
                verdicts[label] = ["failed", f"Exercise {label} not graded: the recorded answers cannot be read "
                                             f"({type(err).__name__})"]
    return verdicts


def main() -> int:
    """``python -m dpgcore.checks._replay``: the plan's checks on stdin (JSON ``{"checks", "answers_file"}``),
    the verdicts on stdout (JSON)."""
    request = json.loads(sys.stdin.read())
    try:
        with open(request["answers_file"], encoding="utf-8", errors="replace") as handle:
            lines = handle.read().splitlines()
    except OSError:
        lines = []
    from dpgcore import rl

    rl.setup()
    print(json.dumps(replay_checks(request["checks"], lines)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
