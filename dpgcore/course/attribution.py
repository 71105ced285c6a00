"""Who changed a library module's attribute: the guard's attribution of a change it finds.

While a notebook is graded, every loaded ``dpgcore`` module gets the class
:class:`WatchedModule`, which notes the code that first sets or deletes each of its
attributes. A change the snapshot finds is then the library's own when that code
is a library function's (or a library function rebinds the name with ``global``),
and the notebook's otherwise: assigned by its code, or written through the
module's namespace (``vars(module)``), which only a notebook does. Part of the
guard in :mod:`dpgcore.course.integrity`; runs in the graded notebook's kernel.
"""

from __future__ import annotations

import dis
import sys
import types

__all__ = ["MISSING", "WRITERS", "WatchedModule", "watch_modules", "library_rebinders", "change_text"]

MISSING = object()  # an attribute the module no longer has
WRITERS: dict = {}  # (module name, attribute) -> [(code that set or deleted it, the value)], the last 8
_CODES: dict = {}  # the library's code objects, gathered once from the snapshot


class WatchedModule(types.ModuleType):
    """A ``dpgcore`` module's class while a notebook is graded: notes who sets or deletes its attributes.

    ``module.x = v`` and ``setattr(module, "x", v)`` come here with the writer's frame one up; a library
    function's own ``global x`` statement would not (it writes the dict directly), so the comparison also
    looks for one in the library's code (:func:`library_rebinders`).
    """

    def __setattr__(self, name, value):
        _note_write(self, name, value)
        super().__setattr__(name, value)

    def __delattr__(self, name):
        _note_write(self, name, MISSING)
        super().__delattr__(name)


def _note_write(module, name, value) -> None:
    # the writer and the value it wrote: a change is the library's only if the value there now is one the
    # library's own code wrote (a later write through vars(module) leaves no note, so it reads as the notebook's)
    notes = WRITERS.setdefault((module.__name__, name), [])
    notes.append((sys._getframe(2).f_code, value))
    del notes[:-8]


def watch_modules() -> None:
    """Give every loaded ``dpgcore`` module the class :class:`WatchedModule` (once the snapshot is taken)."""
    for name, module in list(sys.modules.items()):
        if module is not None and name.split(".")[0] == "dpgcore" and type(module) is types.ModuleType:
            module.__class__ = WatchedModule


def _library_codes(snapshot: dict) -> set:
    """Every code object of the library's functions (nested ones too), as the snapshot found them."""
    if "library_codes" not in _CODES:
        codes, stack = set(), [code for _, code, _, _ in snapshot["functions"]]
        for cls, contents in snapshot["classes"]:
            if getattr(cls, "__module__", "").startswith("dpgcore"):
                for value in contents.values():
                    value = getattr(value, "__func__", getattr(value, "fget", value))
                    if isinstance(value, types.FunctionType):
                        stack.append(value.__code__)
        while stack:
            code = stack.pop()
            if code not in codes:
                codes.add(code)
                stack.extend(c for c in code.co_consts if isinstance(c, types.CodeType))
        _CODES["library_codes"] = codes
    return _CODES["library_codes"]


def library_rebinders(module_name: str, attr: str, snapshot: dict) -> list[str]:
    """The library functions of ``module_name`` whose own code rebinds or deletes its global ``attr``."""
    found = []
    for fn, code, _, _ in snapshot["functions"]:
        if getattr(fn, "__module__", None) != module_name:
            continue
        stack = [code]
        while stack:
            current = stack.pop()
            stack.extend(c for c in current.co_consts if hasattr(c, "co_code"))
            if attr in current.co_names and any(
                    i.opname in ("STORE_GLOBAL", "DELETE_GLOBAL") and i.argval == attr for i in dis.get_instructions(current)):
                found.append(f"{module_name}.{fn.__qualname__}")
                break
    return found


def _kind(value) -> str:
    return "missing" if value is MISSING else type(value).__name__


def change_text(module_name: str, attr: str, old, new, snapshot: dict) -> tuple[str, bool]:
    """What changed and who changed it: ``(text, made by the library's own code)``.

    ``new`` is :data:`MISSING` for a deleted attribute; ``snapshot`` is the guard's.
    """
    what = "was deleted" if new is MISSING else "was replaced"
    kinds = f"{_kind(old)} -> {_kind(new)}"
    if module_name.split(".")[0] != "dpgcore":
        return f"{module_name}.{attr} {what} ({kinds})", False
    writer = next((code for code, value in reversed(WRITERS.get((module_name, attr), [])) if value is new), None)
    if writer is not None:
        if writer in _library_codes(snapshot):
            return (f"{module_name}.{attr} {what} ({kinds}) by the library's own {writer.co_qualname} inside a call "
                    "the cell made"), True
        return f"{module_name}.{attr} {what} ({kinds}) by the notebook's code ({writer.co_qualname})", False
    rebinders = library_rebinders(module_name, attr, snapshot)
    if rebinders:
        return (f"{module_name}.{attr} {what} ({kinds}) by the library's own {rebinders[0]} (a `global` statement) "
                "inside a call the cell made"), True
    return f"{module_name}.{attr} {what} ({kinds}) through the module's namespace, by the notebook's code", False
