"""What every exercise check is made of.

A check looks at its own arguments first (:func:`exercise_check`, its door: the student's function, the
seed, the notebook's problem), computes its reference, then calls the student's function on
copies of the inputs (:func:`call_on_copies`), compares what comes back
(:func:`compare`), and either prints one line (:func:`passed`) or raises
``AssertionError`` with a message a student can act on: the exercise, the
quantity, where it is wrong, by how much, and the mistake it recognises
(:func:`diagnose` picks it from a list of typical wrong answers). The
failure is a :class:`CheckFailed` (an ``AssertionError``), which IPython shows
as its message alone, whatever ``%xmode`` is set: no line of this package's
source (a check's reference formula) reaches the student's screen.
"""

from __future__ import annotations

import copy
import functools
import inspect
import re
import traceback
from typing import Callable, Iterable

import numpy as np

from dpgcore import _validate
from dpgcore.gradcheck import relative_error

__all__ = [
    "CheckFailed",
    "as_array",
    "call",
    "call_on_copies",
    "compare",
    "diagnose",
    "exercise_check",
    "explain_error",
    "finite_numbers",
    "matches",
    "passed",
    "fail",
    "scalar_or_none",
    "RELATIVE_ERROR",
    "SEE_HINTS",
]

# What the number in every failure message means (dpgcore.gradcheck.relative_error).
RELATIVE_ERROR = ("Relative error: |yours - expected| / max(|yours|, |expected|, 1e-3 x the largest entry), "
                  "element by element.")
# The fallback when no typical mistake matched: it points to the hints, never to the solution.
SEE_HINTS = "No typical mistake matches; open the hints under the exercise and re-derive the step they point to."


class CheckFailed(AssertionError):
    """A check's verdict on a wrong answer: an ``AssertionError`` shown as its one message.

    IPython renders an exception with ``_render_traceback_`` through that method in every ``%xmode``
    (Minimal, Context, Verbose), so a failing check prints one line and never the frames of the check,
    whose source holds the reference and the typical mistakes' formulas.
    """

    def _render_traceback_(self) -> list[str]:
        return [f"\x1b[0;31m{type(self).__name__}\x1b[0m: {' '.join(str(self).split())}"]


def _label(label) -> str:
    """An exercise's label, the non-empty string a check's messages open with."""
    return _validate.string(label, "label", empty=False, what="the exercise's number, for example '1.2'")


def fail(label: str, message: str) -> None:
    """Raise the check's :class:`CheckFailed`, prefixed with the exercise label (no traceback chained)."""
    _label(label)
    _validate.string(message, "message")
    raise CheckFailed(f"Exercise {label} {message}") from None


def _optional_mdp(value, name: str):
    from dpgcore.tabular import FiniteMDP

    how = "the notebook's MDP, as tabular.random_mdp makes it, or None to check on fresh MDPs only"
    return value if value is None else _validate.instance(value, name, FiniteMDP, how)


def _optional_lqr(value, name: str):
    from dpgcore.lqr import LQR

    how = "the notebook's problem, as lqr.LQR or lqr.random_lqr makes it, or None to check on fresh problems only"
    return value if value is None else _validate.instance(value, name, LQR, how)


def _vae_params(value, name: str):
    from dpgcore.rl.vae import VAEParams

    return _validate.instance(value, name, VAEParams, "the notebook's trained VAE, as rl.vae.train_vae returns it")


# What an exercise check's arguments other than ``student_fn`` may be, by name: the door of every check
# (:func:`exercise_check`) looks each one up here, and a check with an argument missing here is refused when defined.
ARGUMENTS = {
    "seed": _validate.seed,
    "mdp": _optional_mdp,
    "prob": _optional_lqr,
    "vae_params": _vae_params,
}


def exercise_check(check: Callable) -> Callable:
    """An exercise's check with its door: its arguments are looked at before it draws an input or computes anything.

    The exercise is the one the check's docstring opens with (``"Exercise 1.2: ..."``). Its first argument,
    ``student_fn``, must be callable; a value instead (the function's result, a typo) is the exercise's failure,
    :class:`CheckFailed`, saying to pass the function itself. Every other argument is checked by its name in
    :data:`ARGUMENTS` (a ValueError naming it) and handed on as checked (a seed as an int). What the student's
    function returns is not looked at here: a wrong answer gets the check's own named-mistake message.

    Raises:
      TypeError: when the check is defined, if its docstring names no exercise, its first argument is not
        ``student_fn`` or an argument has no entry in :data:`ARGUMENTS`.
    """
    found = re.match(r"\s*Exercise (\d+\.\d+)\b", check.__doc__ or "")
    signature = inspect.signature(check)
    names = list(signature.parameters)
    usage = f"{check.__name__}(" + ", ".join(
        name if p.default is p.empty else f"{name}={p.default!r}" for name, p in signature.parameters.items()) + ")"
    unknown = [name for name in names[1:] if name not in ARGUMENTS]
    if found is None or names[:1] != ["student_fn"] or unknown:
        raise TypeError(f"{check.__qualname__}: an exercise check opens its docstring with 'Exercise N.k', takes "
                        f"student_fn first, and only arguments listed in dpgcore.checks._base.ARGUMENTS "
                        f"({', '.join(ARGUMENTS)}); got {usage}")
    label = found.group(1)

    @functools.wraps(check)
    def door(*args, **kwargs):
        try:
            bound = signature.bind(*args, **kwargs)
        except TypeError as err:
            raise TypeError(f"{usage}: {err}") from None
        bound.apply_defaults()
        for name, value in bound.arguments.items():
            if name == "student_fn":
                if not callable(value):
                    fail(label, f"expects your function (student_fn), got {_validate.show(value)}; pass the function "
                                "itself, not its result: its name without parentheses")
            else:
                bound.arguments[name] = ARGUMENTS[name](value, name)
        return check(*bound.args, **bound.kwargs)

    return door


def _translate(err: Exception) -> str | None:
    """What to fix for the usual numpy mistakes inside a student's function, or None."""
    text = str(err).split("\n")[0]
    name = type(err).__name__
    if isinstance(err, TypeError) and ("integer scalar" in text or "axis" in text or "interpreted as an integer" in text):
        return (f"numpy raised TypeError ({text}). np.min, np.max and np.sum reduce one array along an axis, so a "
                "second array passed to them is read as the axis; element-wise comparison of two arrays needs the "
                "two-argument element-wise function.")
    if isinstance(err, ValueError) and ("matmul" in text or "aligned" in text or "core dimension" in text):
        return (f"numpy raised ValueError ({text}). A matrix product (or a linear solve) met shapes that do not fit: "
                "print the shape of each factor, compare with the shapes stated in the exercise, and check which "
                "factor needs a transpose or which comes first.")
    if isinstance(err, ValueError) and "broadcast" in text:
        return (f"numpy raised ValueError ({text}). Two arrays of incompatible shapes met element-wise: a vector "
                "that should weight the rows of a matrix needs an extra axis, v[:, None].")
    if isinstance(err, ValueError) and ("empty sequence" in text or "zero-size array" in text):
        return (f"your function raised ValueError ({text}): it took the minimum or maximum of an empty collection, so "
                "for this input none of your candidates survived the test you filtered them with; a candidate is "
                "missing or the test rejects a valid one.")
    if isinstance(err, ZeroDivisionError):
        return f"your function divided by zero ({text}): a normaliser or a step came out as 0 for this input."
    if name == "LinAlgError":
        return (f"numpy raised LinAlgError ({text}). The matrix you solved with is singular: check that it is the "
                "one the derivation gives (is a discount or an identity missing?).")
    if isinstance(err, IndexError):
        return (f"your function raised IndexError ({text}): an index ran past an array's end; check which axis "
                "counts states, which action components and which parameters.")
    if name in ("TracerArrayConversionError", "ConcretizationTypeError"):
        return (f"jax could not trace your function ({name}). Use jax.numpy (jnp) instead of numpy inside it.")
    return None


def explain_error(kinds, fix: str, words: tuple[str, ...] = ()) -> Callable[[Exception], str | None]:
    """An exercise's own reading of an error, the ``explain`` hook of :func:`call`.

    For an error of one of ``kinds`` whose first line holds one of ``words`` (any, if none are given): "your
    function raised NAME (its message): ``fix``"; for any other error None, and the usual translation applies.
    """
    def explain(err: Exception) -> str | None:
        text = str(err).splitlines()[0] if str(err) else ""
        if isinstance(err, kinds) and (not words or any(w in text for w in words)):
            return f"your function raised {type(err).__name__} ({text}): {fix}"
        return None

    return explain


def _student_line(err: Exception) -> str:
    """`` (in your code: `line`)`` for the last traceback frame outside dpgcore and installed packages."""
    frames = [f for f in traceback.extract_tb(err.__traceback__)
              if "dpgcore" not in f.filename and "site-packages" not in f.filename and "dist-packages" not in f.filename]
    if not frames or not frames[-1].line:
        return ""
    return f" (in your code: `{frames[-1].line.strip()}`)"


def call(label: str, fn: Callable, *args, explain: Callable[[Exception], str | None] | None = None, **kwargs):
    """Call the student's function; turn its exceptions into one-line check failures.

    ``NotImplementedError`` becomes "Exercise N.k is not done yet"; the usual
    numpy errors are translated into what to fix (``explain``, the exercise's own
    reading of an error, first); any other exception is reported with its type,
    its message and the student's line.
    """
    _label(label)
    _validate.callable_(fn, "fn", "(the student's function; a check's door, exercise_check, refuses any other value)")
    if explain is not None:
        _validate.callable_(explain, "explain", "explain(err) -> str | None, or None")
    try:
        return fn(*args, **kwargs)
    except NotImplementedError:
        message = (f"Exercise {label} is not done yet: write the function body (the hints under the exercise open "
                   "on a click), run its cell, then run this check again")
    except AssertionError:
        raise
    except Exception as err:  # the student's code crashed: say how, and what usually causes it
        fix = (explain(err) if explain is not None else None) or _translate(err)
        where = _student_line(err)
        if fix is None:
            fix = f"your function raised {type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}"
        message = f"Exercise {label}: {fix}{where}"
    raise CheckFailed(message) from None


def _leaves(tree) -> list:
    if isinstance(tree, dict):
        return [leaf for key in sorted(tree, key=str) for leaf in _leaves(tree[key])]
    if isinstance(tree, (list, tuple)):
        return [leaf for item in tree for leaf in _leaves(item)]
    return [tree]


def call_on_copies(label: str, fn: Callable, *args, names: Iterable[str] | None = None,
                   explain: Callable[[Exception], str | None] | None = None):
    """:func:`call` on deep copies of ``args``; fail if the function changed one of them in place.

    The check computes its reference from the originals (before this call), so
    a function that mutates its inputs cannot spoil the expected value.
    """
    _label(label)
    _validate.callable_(fn, "fn", "(the student's function; a check's door, exercise_check, refuses any other value)")
    given = names
    names = [f"argument {i + 1}" for i in range(len(args))] if names is None else (
        list(names) if isinstance(names, Iterable) and not isinstance(names, (str, bytes)) else None)
    if names is None or len(names) != len(args) or not all(isinstance(name, str) for name in names):
        raise ValueError(f"names must be one string per argument ({len(args)}), got {_validate.show(given)}")
    copies = tuple(copy.deepcopy(a) if not callable(a) else a for a in args)
    out = call(label, fn, *copies, explain=explain)
    for name, before, after in zip(names, args, copies):
        lb, la = _leaves(before), _leaves(after)
        changed = len(lb) != len(la) or any(
            isinstance(b, np.ndarray) and not (np.shape(a) == b.shape and np.array_equal(b, np.asarray(a), equal_nan=True))
            for b, a in zip(lb, la))
        if changed:
            fail(label, f": your function changed its input `{name}` in place (an `x += ...`, `x *= ...` or "
                        "`x[...] = ...` on an argument). Work on a copy (x = x.copy()) or build a new array: the "
                        "caller's arrays must stay as they were.")
    return out


def _arrays(value):
    """``value``'s leaves as float64 arrays (a pytree: dicts, lists, tuples, NamedTuples), or None if one is not numeric."""
    try:
        return [np.asarray(leaf, dtype=np.float64) for leaf in _leaves(value)]
    except (TypeError, ValueError):
        return None


def finite_numbers(value) -> bool:
    """True when ``value`` (an array, a number or a pytree of them) holds numbers only, all of them finite."""
    leaves = _arrays(value)
    return leaves is not None and all(np.all(np.isfinite(leaf)) for leaf in leaves)


def _tolerance(rtol) -> float:
    """A check's tolerance: a finite number >= 0 (0 compares exactly, as for integer counters)."""
    return _validate.real(rtol, "rtol", low=0.0, what="relative tolerance")


def matches(yours, candidate, rtol: float = 1e-7) -> bool:
    """True when ``yours`` has ``candidate``'s structure and shapes and agrees with it to ``rtol``, leaf by leaf.

    Each leaf is compared relative to its largest entry (so a value near zero in a large array does not fail).
    """
    ys, cs = _arrays(yours), _arrays(candidate)
    if ys is None or cs is None or len(ys) != len(cs):
        return False
    for y, c in zip(ys, cs):
        if y.shape != c.shape or not np.all(np.isfinite(y)) or not np.all(np.isfinite(c)):
            return False
        scale = max(float(np.max(np.abs(c), initial=0.0)), 1e-300)
        if not np.all(np.abs(y - c) <= rtol * scale):
            return False
    return True


def diagnose(yours, expected, mistakes, rtol: float = 1e-7, pointer: str = "") -> str:
    """The one way every check names a mistake: the typical wrong answers ``yours`` equals, else the fallback.

    Args:
      yours: the student's value (an array, a number or a pytree of them).
      expected: the reference on the same inputs. When ``yours`` matches it, no candidate is formed; a candidate that equals the reference on these inputs (the mistake makes no difference
        here) is never named.
      mistakes: the exercise's table, ``(candidate, message)`` pairs: ``candidate`` is what that mistake
        returns on these inputs, or a callable computing it lazily (one that raises does not apply here).
      rtol: the check's tolerance (a candidate is matched as the reference would be).
      pointer: where in the hints to start, added to the one fallback text :data:`SEE_HINTS`.

    Returns:
      the matching mistake's message; when several candidates give the same answer here, all of them
      (the student's answer cannot tell them apart); else the fallback.
    """
    if not finite_numbers(expected):
        raise ValueError(f"expected must be the check's reference, finite numbers (an array, a number or a pytree of "
                         f"them), got {_validate.show(expected)}")
    if isinstance(mistakes, (str, bytes)) or not isinstance(mistakes, Iterable):
        raise ValueError(f"mistakes must be a list of (candidate, message) pairs, got {_validate.show(mistakes)}")
    mistakes = list(mistakes)
    for entry in mistakes:
        if not (isinstance(entry, (tuple, list)) and len(entry) == 2 and isinstance(entry[1], str)):
            raise ValueError(f"mistakes must be (candidate, message) pairs with a string message, got an entry "
                             f"{_validate.show(entry)}")
    rtol = _tolerance(rtol)
    _validate.string(pointer, "pointer")
    fallback = f"{SEE_HINTS} {pointer}".strip()
    if matches(yours, expected, rtol):
        return fallback
    named = []
    for candidate, message in mistakes:
        if callable(candidate):
            try:
                candidate = candidate()
            except Exception:  # a candidate that cannot be formed for this input does not apply
                continue
        if matches(yours, candidate, rtol) and not matches(candidate, expected, rtol) and message not in named:
            named.append(message)
    if len(named) == 1:
        return named[0]
    if named:
        return "Your answer fits more than one typical mistake here: " + " Or: ".join(named)
    return fallback


def _index_text(index: tuple, describe: Callable | None) -> str:
    if describe is not None:
        return describe(index)
    if index == ():
        return "the value"
    return f"index {index}"


def compare(
    label: str,
    quantity: str,
    yours,
    expected,
    rtol: float,
    hint: str = "",
    describe: Callable[[tuple], str] | None = None,
) -> float:
    """Compare the student's array with the reference; raise on disagreement.

    Args:
      label: the exercise number, ``"1.2"``.
      quantity: what is compared, ``"grad_a Q"``.
      yours: the student's value.
      expected: the reference value.
      rtol: the largest element-wise relative error accepted
        (:func:`dpgcore.gradcheck.relative_error`).
      hint: the likeliest cause, appended to the failure message (also when
        the student's value is not finite).
      describe: turns an index tuple into words (``"state 3, component 1"``).

    Returns:
      the largest relative error, for :func:`passed`.

    Raises:
      CheckFailed: when ``yours`` is not an array of ``expected``'s shape, is not finite or is off by more than ``rtol``.
      ValueError: for the check's own arguments (a reference that is not finite numbers, a negative ``rtol``).
    """
    _label(label)
    _validate.string(quantity, "quantity")
    expected = _validate.array(expected, "expected", what="the check's reference")
    rtol = _tolerance(rtol)
    _validate.string(hint, "hint")
    if describe is not None:
        _validate.callable_(describe, "describe", "describe(index) -> str, or None")
    try:
        yours = np.asarray(yours, dtype=np.float64)
    except (TypeError, ValueError):
        fail(label, f"({quantity}): expected an array of numbers, got {type(yours).__name__}")
    tail = (" " + hint) if hint else ""
    if yours.shape != expected.shape:
        fix = "; did you return the transpose?" if yours.shape == expected.shape[::-1] and yours.ndim == 2 else ""
        fail(label, f"({quantity}): shape {yours.shape}, expected {expected.shape}{fix}.{tail}")
    if not np.all(np.isfinite(yours)):
        bad = tuple(int(i) for i in np.argwhere(~np.isfinite(yours))[0])
        fail(label, f"({quantity}): not finite at {_index_text(bad, describe)}: {yours[bad]} (an overflow, a division "
                    f"by zero or a diverging iteration).{tail}")
    errors = relative_error(yours, expected)
    worst_err = float(np.max(errors, initial=0.0))
    if not worst_err <= rtol:
        worst = tuple(int(i) for i in np.unravel_index(int(np.argmax(errors)), errors.shape))
        message = (
            f"({quantity}): wrong at {_index_text(worst, describe)}: yours {yours[worst]:.6g}, "
            f"expected {expected[worst]:.6g} (relative error {worst_err:.1e}, tolerance {rtol:.0e}).{tail} "
            f"{RELATIVE_ERROR}"
        )
        fail(label, message)
    return worst_err


def as_array(label: str, quantity: str, value, shape: tuple):
    """``value`` as a float64 array of ``shape``, or the check's failure saying what came instead."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        fail(label, f"({quantity}): expected an array of numbers, got {type(value).__name__}")
    if arr.shape != shape:
        fail(label, f"({quantity}): shape {arr.shape}, expected {shape}")
    return arr


def scalar_or_none(value) -> float | None:
    """``value`` as a float, or None when it is not one number (so a hint test can skip it)."""
    try:
        return float(np.asarray(value, dtype=np.float64))
    except (TypeError, ValueError):
        return None


def passed(label: str, max_error: float | None = None) -> None:
    """Print the one-line success message."""
    _label(label)
    if max_error is not None:
        max_error = _validate.real(max_error, "max_error", low=0.0, what="largest relative error")
    if max_error is None:
        print(f"Exercise {label} passed.")
    else:
        print(f"Exercise {label} passed (max relative error {max_error:.1e}).")
