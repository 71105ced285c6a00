"""Checks at the public doors: one line that names the argument, what was given, what is allowed, and the fix.

Every public function of the library checks its arguments here, once, before any work (and never inside a
jitted function or a training loop's step). Written as ``not (x > 0)`` rather than ``x <= 0`` wherever a NaN
could slip through. Two budgets price a request before it is computed:

* :data:`MEMORY_BUDGET_BYTES` (4 GiB): the largest single array a call may ask for (:func:`fits`);
* :data:`WORK_BUDGET_SECONDS` (60 s): the longest one call may be asked to compute (:func:`work`); past it the
  request is refused with the estimate. A caller who means it can raise it
  (``dpgcore._validate.WORK_BUDGET_SECONDS = 600``).

Plain Python at import time, so the course tools (which import no jax) use the same doors: numpy is imported
only when an array is checked, and jax is only looked up when a value may be a jax object (a jax value brings
its module with it).
"""

from __future__ import annotations

import math
import numbers
import os
import sys
from pathlib import Path

# The largest single array a theory function may ask for: a student's laptop kernel must survive a typo.
MEMORY_BUDGET_BYTES = 4 * 2**30
# The longest one call may be asked to compute before it is refused with the estimate.
WORK_BUDGET_SECONDS = 60.0


class _Any:
    """A shape entry that matches any size (``array(x, "x", shape=(ANY, 2))``)."""

    def __repr__(self) -> str:
        return "*"


ANY = _Any()


def _np():
    import numpy as np

    return np


def _is_tracer(value) -> bool:
    """A jax tracer (under ``jax.grad``/``jit``): its shape can be checked, its values cannot."""
    jax = sys.modules.get("jax")
    return jax is not None and isinstance(value, jax.core.Tracer)


def _is_array(value) -> bool:
    return hasattr(value, "shape") and hasattr(value, "dtype") and not isinstance(value, type)


def _real_dtype(value) -> bool:
    return getattr(getattr(value, "dtype", None), "kind", "") in ("i", "u", "f")


def real(value, name: str, *, low=None, high=None, low_open: bool = False, high_open: bool = False, what: str = "",
         fix: str = ""):
    """``value`` as a finite float, optionally in an interval; else a ValueError naming ``name``.

    ``what`` names the quantity ("standard deviation"), ``fix`` says what to do; both go into the message. A jax
    tracer (the argument of ``jax.grad``) is returned unchanged: its value is not known at the door.
    """
    if _is_tracer(value) and getattr(value, "shape", None) == ():
        return value
    if (isinstance(value, bool) or not (isinstance(value, numbers.Real) or (_is_array(value) and _real_dtype(value)))
            or _ndim(value) != 0):
        raise ValueError(f"{name} must be a real number{' (' + what + ')' if what else ''}, got {_show(value)}")
    x = float(value)
    ok = math.isfinite(x)
    ok = ok and (low is None or (x > low if low_open else x >= low))
    ok = ok and (high is None or (x < high if high_open else x <= high))
    if not ok:
        if low is not None and high is not None:
            need = f"lie in {'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
        elif low == 0:
            need = f"be {'a ' if what else ''}{'positive' if low_open else 'non-negative'}{' ' + what if what else ''}"
        elif low is not None or high is not None:
            need = f"be {'>' if low_open else '>='} {low:g}" if low is not None else f"be {'<' if high_open else '<='} {high:g}"
        else:
            need = f"be a finite {what or 'number'}"
        raise ValueError(f"{name} must {need}, got {x}{'; ' + fix if fix else ''}")
    return x


def integer(value, name: str, minimum: int | None = None, maximum: int | None = None) -> int:
    """``value`` as an int (an integral float is accepted), optionally within bounds."""
    if (isinstance(value, bool) or not (isinstance(value, numbers.Real) or (_is_array(value) and _real_dtype(value)))
            or _ndim(value) != 0):
        raise ValueError(f"{name} must be an integer, got {_show(value)}")
    bound = "" if minimum is None else f" >= {minimum}" if maximum is None else f" between {minimum} and {maximum}"
    if maximum is not None and minimum is None:
        bound = f" <= {maximum}"
    if isinstance(value, numbers.Integral) or getattr(getattr(value, "dtype", None), "kind", "") in ("i", "u"):
        n = int(value)
    else:
        x = float(value)
        if not (math.isfinite(x) and x == int(x)):
            raise ValueError(f"{name} must be an integer{bound}, got {value}")
        n = int(x)
    if (minimum is not None and n < minimum) or (maximum is not None and n > maximum):
        raise ValueError(f"{name} must be an integer{bound}, got {n}")
    return n


def count(value, name: str, minimum: int = 1, what: str = "") -> int:
    """A number of things (steps, episodes, states, widths): an integer >= ``minimum`` (1: zero means nothing)."""
    try:
        return integer(value, name, minimum)
    except ValueError:
        if what:
            raise ValueError(f"{name} must be an integer >= {minimum} ({what}), got {_show(value)}") from None
        raise


def sizes(value, name: str, minimum: int = 1, what: str = "") -> tuple:
    """A shape: an integer or a non-empty sequence of integers, each >= ``minimum``, as a tuple (``4`` -> ``(4,)``)."""
    if isinstance(value, (numbers.Integral,)) and not isinstance(value, bool) or _is_array(value) and _ndim(value) == 0:
        return (count(value, name, minimum),)
    if isinstance(value, (str, bytes, dict, set)) or not hasattr(value, "__len__") or len(value) == 0:
        raise ValueError(f"{name} must be a shape, a tuple of integers >= {minimum}{' (' + what + ')' if what else ''}, "
                         f"for example (4,), got {_show(value)}")
    try:
        return tuple(integer(v, name, minimum) for v in value)
    except ValueError:
        raise ValueError(f"{name} must be a shape, a tuple of integers >= {minimum}{' (' + what + ')' if what else ''}, "
                         f"got {_show(value)}") from None


def probability(value, name: str, *, low_open: bool = False, high_open: bool = False, what: str = "", fix: str = ""):
    """A number in [0, 1] (ends open on request): a probability, a discount, a mixing weight."""
    return real(value, name, low=0.0, high=1.0, low_open=low_open, high_open=high_open, what=what, fix=fix)


def seed(value, name: str = "seed") -> int:
    """A seed for ``numpy.random.default_rng``: an integer in [0, 2**63)."""
    return integer(value, name, 0, 2**63 - 1)


def key(value, name: str = "key"):
    """A ``jax.random`` key (typed, or the raw ``uint32`` pair); an int gets told how to make one."""
    jax = sys.modules.get("jax")
    if jax is not None:
        import jax.numpy as jnp

        if isinstance(value, jax.Array) and jnp.issubdtype(value.dtype, jax.dtypes.prng_key) and value.shape == ():
            return value
        np = _np()
        if isinstance(value, (jax.Array, np.ndarray)) and value.shape == (2,) and value.dtype == np.uint32:
            return value
    hint = f"; for a seed, pass jax.random.key({value})" if isinstance(value, numbers.Integral) and not isinstance(value, bool) else ""
    raise ValueError(f"{name} must be a jax.random key, for example jax.random.key(0), got {_show(value)}{hint}")


def boolean(value, name: str) -> bool:
    """``True`` or ``False`` (a numpy bool too): a string such as ``"no"`` is truthy, so it is refused."""
    if isinstance(value, bool) or type(value).__name__ == "bool_":
        return bool(value)
    raise ValueError(f"{name} must be True or False, got {_show(value)}")


def string(value, name: str, *, empty: bool = True, what: str = "") -> str:
    """A ``str`` (not bytes, not None); ``empty=False`` refuses ``""``."""
    if not isinstance(value, str):
        raise ValueError(f"{name} must be a string{' (' + what + ')' if what else ''}, got {_show(value)}")
    if not empty and not value.strip():
        raise ValueError(f"{name} must be a non-empty string{' (' + what + ')' if what else ''}, got {value!r}")
    return value


def choice(value, name: str, options) -> str:
    """One of ``options``, else a message listing them."""
    options = tuple(options)
    try:
        if value in options and not isinstance(value, bool):
            return value
    except TypeError:  # an unhashable value
        pass
    raise ValueError(f"{name} must be one of {', '.join(repr(o) for o in options)}, got {_show(value)}")


def callable_(value, name: str, what: str = ""):
    """A callable (``what`` says which, for example ``"f(x) -> scalar"``)."""
    if not callable(value):
        raise ValueError(f"{name} must be a callable{' ' + what if what else ''}, got {_show(value)}")
    return value


def instance(value, name: str, cls, how: str = ""):
    """An instance of ``cls`` (a class or a tuple of classes); ``how`` says where one comes from."""
    if not isinstance(value, cls):
        names = " or ".join(c.__name__ for c in (cls if isinstance(cls, tuple) else (cls,)))
        raise ValueError(f"{name} must be a {names}{' (' + how + ')' if how else ''}, got {_show(value)}")
    return value


def path(value, name: str) -> Path:
    """A file-system path (a ``str`` or ``os.PathLike``, not empty) as a :class:`~pathlib.Path`."""
    if isinstance(value, bool) or not isinstance(value, (str, os.PathLike)) or not str(value).strip():
        raise ValueError(f"{name} must be a path (a str or pathlib.Path), got {_show(value)}")
    if "\x00" in str(value):
        raise ValueError(f"{name} must be a path without NUL characters, got {_show(value)}")
    return Path(value)


def optional_path(value, name: str) -> Path | None:
    """None, or :func:`path`."""
    return None if value is None else path(value, name)


def existing_path(value, name: str, kind: str = "folder") -> Path:
    """:func:`path` to something that exists and is a ``kind`` (``"folder"`` or ``"file"``)."""
    found = path(value, name)
    if not (found.is_dir() if kind == "folder" else found.is_file()):
        state = "does not exist" if not found.exists() else f"is a {'file' if kind == 'folder' else 'folder'}"
        raise ValueError(f"{name} must be an existing {kind}, but {str(found)!r} {state}")
    return found


def creatable_dir(value, name: str) -> Path:
    """:func:`path` to a folder that exists or could be created, checked without creating anything."""
    found = path(value, name)
    if found.exists() and not found.is_dir():
        raise ValueError(f"{name} must be a folder, but {str(found)!r} is a file; choose another path")
    base = found.resolve()
    while not base.exists() and base != base.parent:
        base = base.parent
    if not base.is_dir():
        raise ValueError(f"{name} {str(found)!r} cannot be created ({str(base)!r} is a file, not a folder); choose another path")
    return found


def array(value, name: str, *, shape=None, ndim=None, finite: bool = True, shape_text: str = "", what: str = "",
          fix: str = ""):
    """``value`` as a float64 numpy array, checked: numbers only, the shape, finite entries.

    Args:
      shape: the expected shape, a tuple whose entries are sizes or :data:`ANY`.
      ndim: the expected number of dimensions, when the sizes are free.
      finite: refuse NaN and inf entries.
      shape_text: how the shape reads in words, ``"(n_states, action_dim)"``, shown before the numbers.
      what, fix: what the array is and what to do, for the message.

    A jax tracer (the argument of ``jax.grad``) has its shape checked and is returned unchanged.
    """
    tail = f"; {fix}" if fix else ""
    kind = f" ({what})" if what else ""
    if value is None or isinstance(value, (str, bytes, dict, set)) or callable(value) and not _is_array(value):
        raise ValueError(f"{name} must be an array of real numbers{kind}, got {_show(value)}{tail}")
    if _is_tracer(value):
        _check_shape(tuple(value.shape), name, shape, ndim, shape_text, tail)
        return value
    np = _np()
    if _is_array(value) and getattr(value.dtype, "kind", "") not in ("i", "u", "f", "b"):
        raise ValueError(f"{name} must be an array of real numbers{kind}, got an array of dtype {value.dtype}{tail}")
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"{name} must be an array of real numbers{kind}, got {_show(value)}{tail}") from None
    _check_shape(arr.shape, name, shape, ndim, shape_text, tail)
    if finite and arr.size and not np.isfinite(arr).all():
        bad = ~np.isfinite(arr)
        first = tuple(int(i) for i in np.argwhere(bad)[0])
        where = f" (first at index {first}: {arr[first]})" if arr.ndim else ""
        raise ValueError(f"{name} must be finite; it holds {int(bad.sum())} NaN or inf entries{where}{tail}")
    return arr


def _check_shape(got: tuple, name: str, shape, ndim, shape_text: str, tail: str) -> None:
    if shape is not None:
        shape = tuple(shape)
        ok = len(got) == len(shape) and all(s is ANY or g == s for g, s in zip(got, shape))
        if not ok:
            shown = "(" + ", ".join("*" if s is ANY else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
            words = f"{shape_text} = {shown}" if shape_text else shown
            flipped = len(got) == 2 and len(shape) == 2 and all(s is ANY or g == s for g, s in zip(got[::-1], shape))
            hint = f"; did you pass {name}.T?" if flipped and got[0] != got[1] else ""
            raise ValueError(f"{name} must have shape {words}, got {got}{hint}{tail}")
    if ndim is not None and len(got) != ndim:
        raise ValueError(f"{name} must have {ndim} dimension{'s' if ndim != 1 else ''}{' ' + shape_text if shape_text else ''}, "
                         f"got shape {got}{tail}")


def fits(n_elements: float, name: str, value, what: str, itemsize: int = 8) -> None:
    """Refuse a request whose array of ``n_elements`` would not fit in :data:`MEMORY_BUDGET_BYTES`."""
    need = float(n_elements) * itemsize
    if need > MEMORY_BUDGET_BYTES:
        raise ValueError(
            f"{name}={value} needs {need / 2**30:.3g} GiB for {what}, more than the {MEMORY_BUDGET_BYTES / 2**30:g} GiB "
            f"this library allows one array; use a smaller {name}"
        )


def work(seconds: float, name: str, value, what: str, fix: str = "") -> None:
    """Refuse a request estimated to take more than :data:`WORK_BUDGET_SECONDS`, with the estimate."""
    if not seconds <= WORK_BUDGET_SECONDS:
        raise ValueError(
            f"{name}={value} needs about {_duration(seconds)} for {what}, more than the {WORK_BUDGET_SECONDS:g} s one call "
            f"may take; {fix or f'use a smaller {name}'}"
        )


def _duration(seconds: float) -> str:
    if not math.isfinite(seconds) or seconds > 3.15e9:
        return "more than a century"
    for unit, size in (("days", 86400), ("h", 3600), ("min", 60)):
        if seconds >= 2 * size:
            return f"{seconds / size:.3g} {unit}"
    return f"{seconds:.3g} s"


def _ndim(value) -> int:
    shape = getattr(value, "shape", ())
    return len(shape) if isinstance(shape, tuple) else 0


def show(value) -> str:
    """How a message shows what was given: its type and a short repr (an array: its shape and dtype)."""
    return _show(value)


def _show(value) -> str:
    if _is_array(value) and not isinstance(value, numbers.Number):
        return f"{type(value).__name__} of shape {tuple(value.shape)} and dtype {value.dtype}"
    text = repr(value).replace("\n", " ")
    return f"{type(value).__name__} {text[:60] + '...' if len(text) > 60 else text}"
