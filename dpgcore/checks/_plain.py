"""Plain data: what crosses the grader's verdict channel (:mod:`dpgcore.checks._replay`), never a pickle.

:func:`encode` writes numbers, strings, arrays (as ``.npy`` bytes), jax arrays and keys, the library's named
tuples and dataclasses, and an MDP of ``tabular.random_mdp`` (as its arrays) as JSON-able data; :func:`decode`
reads it back with the same types. The kernel's messages are decoded with ``code=False``: no function is
rebuilt and no module is imported, a type is looked up among the modules the grader has loaded. Only the
grader's requests may carry functions (``encode(value, code=True)``): a module's function by name, a function of
the library's (or optax's, jax's) as its code and closure, rebuilt in the kernel.
"""

from __future__ import annotations

import base64
import dataclasses
import io
import sys

import numpy as np

__all__ = ["Unreplayable", "Traced", "encode", "decode"]

_TRUSTED_TYPES = ("dpgcore.", "optax.", "jax.")  # named tuples, dataclasses and functions rebuilt on the other side
_DEPTH = 60  # nesting allowed in one value (optax's chained optimizers nest functions ~15 deep)
_EMPTY = object()


class Unreplayable(Exception):
    """A value that cannot travel as plain data (a function, a traced array, an object of the notebook's)."""


class Traced(Unreplayable):
    """A jax tracer: the check traces the student's function, which cannot be done across the channel."""


def _is_tracer(value) -> bool:
    kind = type(value)
    return any(k.__name__.endswith("Tracer") for k in kind.__mro__)


def _array_text(array: np.ndarray) -> str:
    buffer = io.BytesIO()
    np.save(buffer, array, allow_pickle=False)
    return base64.b64encode(buffer.getvalue()).decode("ascii")


def _type_name(kind: type) -> str:
    return f"{kind.__module__}.{kind.__qualname__}"


def _named(module: str, qualname: str):
    """The object ``module.qualname`` names among the modules loaded here, or None (nothing is imported, not even
    a package's lazily loaded submodule)."""
    import types

    obj = sys.modules.get(module)
    for attr in qualname.split("."):
        if isinstance(obj, types.ModuleType):
            obj = vars(obj).get(attr)
        elif obj is not None:
            obj = getattr(obj, attr, None)
    return obj


def encode(value, depth: int = 0, code: bool = False):
    """``value`` as JSON-able plain data; raises :class:`Unreplayable` for what cannot be.

    With ``code`` (the grader's requests only), functions travel too: by name when they are a module's, else
    as the code and closure of a function of the library's (or optax's, jax's).
    """
    if depth > _DEPTH:
        raise Unreplayable(f"a value nested more than {_DEPTH} levels deep")
    if value is None or isinstance(value, (bool, str)):
        return {"t": "py", "v": value}
    if isinstance(value, (int, float)) and type(value) in (int, float):
        return {"t": "py", "v": value}
    if _is_tracer(value):
        raise Traced("a traced array (the check runs the function under jax)")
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
            import jax

            impl = str(jax.random.key_impl(value))
            return {"t": "key", "impl": impl, "v": _array_text(np.asarray(jax.random.key_data(value)))}
    if _type_name(kind) == "dpgcore.tabular.mdp.FiniteMDP":  # its reward and transition travel as their arrays
        params = value.params
        if not (isinstance(params, dict) and set(params) == {"base", "target", "curvature", "W", "z"}):
            raise Unreplayable("an MDP that tabular.random_mdp did not make (its reward is a function)")
        return {"t": "mdp", "v": encode({**params, "mu0": value.mu0, "gamma": value.gamma}, depth + 1)}
    if isinstance(value, tuple) and hasattr(value, "_fields"):
        if not _type_name(kind).startswith(_TRUSTED_TYPES):
            raise Unreplayable(f"a named tuple of the notebook's ({kind.__name__})")
        return {"t": "namedtuple", "type": _type_name(kind), "v": [encode(v, depth + 1, code) for v in value]}
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        if not _type_name(kind).startswith(_TRUSTED_TYPES):
            raise Unreplayable(f"a dataclass of the notebook's ({kind.__name__})")
        fields = {f.name: encode(getattr(value, f.name), depth + 1, code) for f in dataclasses.fields(value)}
        return {"t": "dataclass", "type": _type_name(kind), "v": fields}
    if kind in (tuple, list):
        return {"t": kind.__name__, "v": [encode(v, depth + 1, code) for v in value]}
    if kind is dict:
        if not all(type(k) in (str, int) for k in value):
            raise Unreplayable("a dict whose keys are not strings or integers")
        return {"t": "dict", "v": [[k, encode(v, depth + 1, code)] for k, v in value.items()]}
    if callable(value):
        if code:
            return _encode_function(value, depth)
        raise Unreplayable(f"a function ({getattr(value, '__name__', kind.__name__)})")
    raise Unreplayable(f"an object of type {kind.__name__}")


def _encode_function(value, depth: int):
    import functools
    import marshal
    import types

    module, qualname = getattr(value, "__module__", None), getattr(value, "__qualname__", None)
    if getattr(value, "__dpg_proxy__", False):
        raise Unreplayable("the student's own function")
    if isinstance(module, str) and isinstance(qualname, str) and "<" not in qualname and _named(module, qualname) is value:
        return {"t": "ref", "module": module, "name": qualname}
    if isinstance(value, functools.partial):
        return {"t": "partial", "func": encode(value.func, depth + 1, True), "args": encode(value.args, depth + 1, True),
                "keywords": encode(dict(value.keywords), depth + 1, True)}
    if isinstance(value, types.FunctionType) and isinstance(module, str) and module.startswith(_TRUSTED_TYPES):
        cells = [{"t": "empty"} if _empty(c) else encode(c.cell_contents, depth + 1, True) for c in value.__closure__ or ()]
        return {"t": "fn", "module": module, "name": value.__name__, "qualname": value.__qualname__,
                "code": base64.b64encode(marshal.dumps(value.__code__)).decode("ascii"),
                "defaults": encode(value.__defaults__, depth + 1, True),
                "kwdefaults": encode(value.__kwdefaults__, depth + 1, True), "closure": cells}
    raise Unreplayable(f"a function the notebook cannot rebuild ({getattr(value, '__name__', type(value).__name__)})")


def _empty(cell) -> bool:
    try:
        return cell.cell_contents is _EMPTY  # never: reading it raises for an empty cell
    except ValueError:
        return True


def _resolve_type(dotted: str, load: bool, shape: str) -> type:
    """The named tuple or dataclass type ``dotted`` names (``shape``); among the modules loaded here unless
    ``load`` (the kernel reading the grader's requests)."""
    import importlib

    if not dotted.startswith(_TRUSTED_TYPES):
        raise ValueError(f"untrusted type {dotted!r}")
    parts = dotted.split(".")
    for i in range(len(parts) - 1, 0, -1):
        module = ".".join(parts[:i])
        if load:
            try:
                importlib.import_module(module)
            except ImportError:
                continue
        elif module not in sys.modules:
            continue  # the grader's side imports nothing a message names
        obj = _named(module, ".".join(parts[i:]))
        right = dataclasses.is_dataclass(obj) if shape == "dataclass" else hasattr(obj, "_fields")
        if not (isinstance(obj, type) and right):
            raise ValueError(f"{dotted!r} is not a {shape} type")
        return obj
    raise ValueError(f"no loaded module holds {dotted!r}")


def _array(text: str) -> np.ndarray:
    return np.load(io.BytesIO(base64.b64decode(text.encode("ascii"), validate=True)), allow_pickle=False)


def decode(data, code: bool = False, depth: int = 0):
    """The value :func:`encode` wrote (arrays come back with their dtype; jax arrays as jax arrays).

    Without ``code`` (the grader reading the kernel's messages) no function is rebuilt and no module imported.
    """
    if depth > _DEPTH:
        raise ValueError(f"a value nested more than {_DEPTH} levels deep")
    kind, value = data["t"], data.get("v")
    if kind == "py":
        if value is not None and type(value) not in (bool, int, float, str):
            raise ValueError("a plain value that is not a number or a string")
        return value
    if kind == "np":
        return _array(value)
    if kind == "npscalar":
        return _array(value)[()]
    if kind == "jax":
        import jax.numpy as jnp

        return jnp.asarray(_array(value))
    if kind == "key":
        import jax

        return jax.random.wrap_key_data(_array(value), impl=str(data["impl"]))
    if kind in ("tuple", "list"):
        items = [decode(v, code, depth + 1) for v in value]
        return tuple(items) if kind == "tuple" else items
    if kind == "dict":
        out = {}
        for key, item in value:
            if type(key) not in (str, int):
                raise ValueError("a dict key that is not a string or an integer")
            out[key] = decode(item, code, depth + 1)
        return out
    if kind == "mdp":
        from dpgcore import tabular

        return tabular.quadratic_softmax_mdp(**decode(value, code, depth + 1))
    if kind == "namedtuple":
        return _resolve_type(str(data["type"]), code, "namedtuple")(*[decode(v, code, depth + 1) for v in value])
    if kind == "dataclass":
        return _resolve_type(str(data["type"]), code, "dataclass")(**{k: decode(v, code, depth + 1) for k, v in value.items()})
    if code and kind in ("ref", "fn", "partial"):
        return _decode_function(data, depth)
    raise ValueError(f"unknown kind {kind!r}")


def _decode_function(data, depth: int):
    """A function the grader's request carries, rebuilt in the kernel (the grader never decodes one)."""
    import functools
    import importlib
    import marshal
    import types

    kind = data["t"]
    if kind == "partial":
        return functools.partial(decode(data["func"], True, depth + 1), *decode(data["args"], True, depth + 1),
                                 **decode(data["keywords"], True, depth + 1))
    module = importlib.import_module(data["module"])
    if kind == "ref":
        obj = module
        for attr in data["name"].split("."):
            obj = getattr(obj, attr)
        return obj
    cells = tuple(types.CellType() if c.get("t") == "empty" else types.CellType(decode(c, True, depth + 1))
                  for c in data["closure"])
    fn = types.FunctionType(marshal.loads(base64.b64decode(data["code"])), vars(module), data["name"],
                            decode(data["defaults"], True, depth + 1), cells or None)
    fn.__qualname__ = data["qualname"]
    fn.__kwdefaults__ = decode(data["kwdefaults"], True, depth + 1)
    return fn
