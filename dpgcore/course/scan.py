"""The grader's side of the guard: the static scan of submitted cells, the cells the grader adds, its records.

:func:`scan_source` flags what in a submitted cell could switch a check off
(assigning to library modules, ``sys.modules``, ``setattr`` on modules,
``builtins``, frame inspection, ``exec``/``eval``, IPython hooks and magics, shell
escapes, ``__code__``, rebinding ``checks``); :func:`grader_plan`,
:func:`guard_cell_source` and :func:`check_cell_source` write what the graded
notebook runs; :func:`read_records` reads back the signed outcomes. The mechanism
and its limits: :mod:`dpgcore.course.integrity` and the instructor guide.
"""

from __future__ import annotations

import ast
import hmac
import json
import re
from pathlib import Path
from typing import NamedTuple

from dpgcore.course.integrity import GUARD_MARKER, PROTECTED_PACKAGES, cell_sha, mac

__all__ = ["Finding", "scan_source", "grader_plan", "guard_cell_source", "check_cell_source", "read_records",
           "cell_sha"]


class Finding(NamedTuple):
    """Something in a submitted cell that could switch a check off."""

    cell: int  # the cell's index in the submitted notebook
    line: int  # line within the cell (1-based)
    what: str


_SAFE_MAGICS = {"matplotlib", "timeit", "time", "precision", "who", "whos", "pwd", "config", "xmode", "pprint",
                "autoreload", "capture"}
_SAFE_EXTENSIONS = {"autoreload"}  # %load_ext of anything else runs a module's code with IPython's hooks
# honest habits that import from modules the scan otherwise refuses: (module, name) pairs
_SAFE_IMPORTS = {("inspect", "signature"), ("inspect", "getsource"), ("inspect", "getsourcelines"),
                 ("inspect", "getdoc"), ("types", "SimpleNamespace")}
# what `import inspect` may be used for: reading source and signatures, never frames or members
_SAFE_INSPECT = {"getsource", "getsourcelines", "signature", "getdoc", "isfunction", "isclass", "ismodule"}
_FRAME_ATTRS = {"f_back", "f_globals", "f_locals", "f_builtins", "tb_frame", "gi_frame", "cr_frame", "ag_frame",
                "f_code"}
_DANGEROUS_DUNDERS = {"__code__", "__globals__", "__closure__", "__builtins__", "__subclasses__", "__import__",
                      "__kwdefaults__", "__defaults__", "__file__", "__loader__", "__spec__", "__path__"}
_FORBIDDEN_MODULES = {"ctypes", "importlib", "builtins", "unittest.mock", "mock", "inspect", "gc", "pytest",
                      "dpgcore.course", "IPython", "ipykernel", "cffi", "dill", "pickle", "marshal", "types"}
_DYNAMIC_CALLS = {"exec", "eval", "compile", "__import__", "get_ipython", "breakpoint"}
_NAMESPACE_CALLS = {"globals", "vars", "locals"}  # reading them is fine; writing through them rebinds anything
_MUTATORS = {"update", "__setitem__", "__delitem__", "pop", "popitem", "setdefault", "clear"}
_SYS_ATTRS = {"modules", "setprofile", "settrace", "_getframe", "meta_path", "path_hooks", "addaudithook",
              "displayhook", "excepthook", "monitoring", "setrecursionlimit"}


def _root_name(node) -> str | None:
    while isinstance(node, (ast.Attribute, ast.Subscript)):
        node = node.value
    return node.id if isinstance(node, ast.Name) else None


def _dotted(node) -> str:
    parts = []
    while isinstance(node, ast.Attribute):
        parts.append(node.attr)
        node = node.value
    if isinstance(node, ast.Name):
        parts.append(node.id)
    elif isinstance(node, ast.Subscript):
        parts.append(_dotted(node.value) + "[...]")
    return ".".join(reversed(parts))


def _namespace_call(node) -> bool:
    return isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in _NAMESPACE_CALLS


def _target_leaves(targets):
    """The names, attributes and subscripts an assignment binds (through tuples and starred targets)."""
    stack = list(targets)
    while stack:
        target = stack.pop()
        if isinstance(target, (ast.Tuple, ast.List)):
            stack.extend(target.elts)
        elif isinstance(target, ast.Starred):
            stack.append(target.value)
        else:
            yield target


def _strip_magics(source: str, cell: int, findings: list[Finding]) -> str:
    """Replace IPython magics and shell escapes by blank lines (flagging the unsafe ones), so ``ast`` can parse."""
    lines = source.split("\n")
    for number, line in enumerate(lines, start=1):
        stripped = line.strip()
        if stripped.startswith("!") or re.match(r"^\w+\s*=\s*!", stripped):
            findings.append(Finding(cell, number, f"runs a shell command ({stripped[:40]!r})"))
            lines[number - 1] = ""
        elif stripped.startswith("%"):
            name = re.match(r"^%%?(\w*)", stripped).group(1)
            argument = stripped.split()[1] if len(stripped.split()) > 1 else ""
            if name == "load_ext" and argument in _SAFE_EXTENSIONS:
                pass
            elif name not in _SAFE_MAGICS:
                findings.append(Finding(cell, number, f"uses the IPython magic %{name}"))
            lines[number - 1] = ""
    return "\n".join(lines)


def scan_source(source: str, cell: int, protected_names: dict[str, str], bound_names: dict[str, str]) -> list[Finding]:
    """What in one submitted cell could switch a check off.

    Args:
      source: the cell's source.
      cell: its index in the submitted notebook (for the message).
      protected_names: names the notebook binds to library modules (``{"np": "numpy", "checks": "dpgcore.checks"}``),
        updated with this cell's imports.
      bound_names: names the check cells use, with the module they must stay bound to (``{"checks": "dpgcore.checks"}``).

    Returns:
      the findings, in source order (empty for a clean cell or one that does not parse: a syntax error fails on
      its own when the notebook runs).
    """
    findings: list[Finding] = []
    try:
        tree = ast.parse(_strip_magics(source, cell, findings))
    except SyntaxError:
        return findings

    def protected(name: str | None) -> str | None:
        return protected_names.get(name) if name else None

    def flag(node, what):
        findings.append(Finding(cell, getattr(node, "lineno", 1), what))

    for node in ast.walk(tree):
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            module = node.module if isinstance(node, ast.ImportFrom) else None
            for alias in node.names:
                full = f"{module}.{alias.name}" if module else alias.name
                top = (module or alias.name)
                if full == "inspect" and not module:  # allowed; its uses are checked below
                    protected_names[alias.asname or "inspect"] = "inspect"
                elif any(full == m or full.startswith(m + ".") or top == m or top.startswith(m + ".")
                         for m in _FORBIDDEN_MODULES) and (module, alias.name) not in _SAFE_IMPORTS:
                    flag(node, f"imports {full}, which can reach into the grader or the checks")
                local = alias.asname or (alias.name if module else alias.name.split(".")[0])
                if top.split(".")[0] in PROTECTED_PACKAGES or top.split(".")[0] == "sys":
                    target = full if module else (alias.name if alias.asname else alias.name.split(".")[0])
                    if local in bound_names and target != bound_names[local]:
                        flag(node, f"rebinds {local!r}, the name the check cells call, to {target}")
                    protected_names[local] = target
                elif local in bound_names:
                    flag(node, f"rebinds {local!r}, the name the check cells call, to {full}")
                    protected_names.pop(local, None)
        elif isinstance(node, (ast.Assign, ast.AugAssign, ast.AnnAssign, ast.Delete)):
            targets = node.targets if isinstance(node, (ast.Assign, ast.Delete)) else [node.target]
            for leaf in _target_leaves(targets):
                if isinstance(leaf, (ast.Attribute, ast.Subscript)) and protected(_root_name(leaf)):
                    verb = "deletes" if isinstance(node, ast.Delete) else "assigns to"
                    flag(node, f"{verb} {_dotted(leaf)} ({protected(_root_name(leaf))} is library code)")
                elif isinstance(leaf, ast.Name) and leaf.id in bound_names:
                    flag(node, f"rebinds {leaf.id!r}, the name the check cells call")
                elif isinstance(leaf, ast.Subscript) and _namespace_call(leaf.value):
                    flag(node, f"writes names through {leaf.value.func.id}()")
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)) and node.name in bound_names:
            flag(node, f"defines {node.name!r}, the name the check cells call")
        elif isinstance(node, ast.Call):
            name = node.func.id if isinstance(node.func, ast.Name) else None
            if name in ("setattr", "delattr") and node.args:
                first = node.args[0]
                if protected(_root_name(first)) or isinstance(first, ast.Call) or _root_name(first) is None:
                    flag(node, f"calls {name} on {_dotted(first) or 'an expression'}")
            elif name in _DYNAMIC_CALLS:
                flag(node, f"calls {name}(), which can run or reach code the scan cannot see")
        elif isinstance(node, ast.Attribute):
            root = protected(_root_name(node))
            if node.attr in _MUTATORS and _namespace_call(node.value):
                flag(node, f"writes names through {node.value.func.id}().{node.attr}")
            if node.attr in _FRAME_ATTRS:
                flag(node, f"inspects interpreter frames (.{node.attr})")
            elif node.attr in _DANGEROUS_DUNDERS:
                flag(node, f"uses .{node.attr} of {_dotted(node.value) or 'an object'}")
            elif node.attr == "__dict__" and (root or isinstance(node.value, ast.Call)):
                flag(node, f"uses the __dict__ of {_dotted(node.value)}")
            elif root == "sys" and isinstance(node.value, ast.Name) and node.attr in _SYS_ATTRS:
                flag(node, f"uses sys.{node.attr}")
            elif root and root.startswith("dpgcore.course"):
                flag(node, "reaches into the grader (dpgcore.course)")
        elif isinstance(node, ast.Name) and node.id in ("__builtins__", "__loader__", "__spec__"):
            flag(node, f"uses {node.id}")
        elif isinstance(node, ast.Name) and node.id.startswith("_dpg_"):
            flag(node, f"uses the grader's name {node.id}")
    # `import inspect`: only inspect.getsource and its kind (never frames, members or a bare reference)
    inspect_names = {n for n, m in protected_names.items() if m == "inspect"}
    if inspect_names:
        safe_uses = {id(n.value) for n in ast.walk(tree) if isinstance(n, ast.Attribute)
                     and isinstance(n.value, ast.Name) and n.value.id in inspect_names and n.attr in _SAFE_INSPECT}
        for n in ast.walk(tree):
            if isinstance(n, ast.Name) and n.id in inspect_names and id(n) not in safe_uses:
                parent_attr = next((a.attr for a in ast.walk(tree) if isinstance(a, ast.Attribute) and a.value is n), None)
                if not isinstance(n.ctx, ast.Load) or parent_attr is None or parent_attr not in _SAFE_INSPECT:
                    what = f"inspect.{parent_attr}" if parent_attr else "inspect itself"
                    flag(n, f"uses {what}, which can reach interpreter frames (only inspect.getsource and "
                            "inspect.signature are fine)")
    findings.sort(key=lambda f: (f.cell, f.line))
    return findings


def _check_bindings(master_cells: list[str]) -> tuple[dict[str, list], list[str]]:
    """From the master's import statements: ``{name: [module, attribute or None]}`` and the modules to import."""
    bindings: dict[str, list] = {}
    modules: list[str] = []
    for source in master_cells:
        try:
            tree = ast.parse(_strip_magics(source, 0, []))
        except SyntaxError:
            continue
        for node in tree.body:
            if isinstance(node, ast.Import):
                for alias in node.names:
                    modules.append(alias.name)
                    if alias.asname:
                        bindings[alias.asname] = [alias.name, None]
                    else:
                        top = alias.name.split(".")[0]
                        bindings[top] = [top, None]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                modules.append(node.module)
                for alias in node.names:
                    if alias.name != "*":
                        bindings[alias.asname or alias.name] = [node.module, alias.name]
    return bindings, modules


def grader_plan(master_cells: list[str], checks: list[dict], key_file: str, records_file: str,
                cell_map: list[dict], channel: str | None = None) -> dict:
    """What the guard cell needs: the check sources, the library names they use, the counterparts, the files.

    Args:
      master_cells: the master's code cell sources (its imports say what ``checks``, ``np``, ... are).
      checks: one dict per exercise: ``label``, ``source`` (the master's check code), ``library`` (counterparts).
      key_file, records_file: where the HMAC key is read from (then deleted) and where records go.
      cell_map: per graded cell, ``{"sha": ..., "cell": submitted index or None}``.
      channel: the grader's verdict server's socket (:mod:`dpgcore.checks._replay`): the checks whose
        ``verdict`` is ``"grader"`` run there, not in the kernel; ``"kernel"`` ones run in the kernel.
    """
    bindings, modules = _check_bindings(master_cells)
    protected = {n: b for n, b in bindings.items() if b[0].split(".")[0] in PROTECTED_PACKAGES}
    plan_checks = {}
    for check in checks:
        try:
            used = sorted({n.id for n in ast.walk(ast.parse(check["source"])) if isinstance(n, ast.Name)})
        except SyntaxError:
            used = []
        plan_checks[check["label"]] = {
            "source": check["source"],
            "library": {n: protected[n] for n in used if n in protected},
            "student": [n for n in used if n not in protected],
            "counterparts": list(check.get("library", ())),
            "verdict": check.get("verdict", "grader"),
        }
    return {
        "modules": sorted(set(m for m in modules if m.split(".")[0] in PROTECTED_PACKAGES) | {"dpgcore.checks"}),
        "checks": plan_checks,
        "key_file": key_file,
        "records_file": records_file,
        "channel": channel,
        "cells": cell_map,
    }


def guard_cell_source(plan: dict) -> str:
    """The grader's first cell: install the integrity guard before any student code runs."""
    return (
        f"{GUARD_MARKER} (runs before any student code)\n"
        "import dpgcore.course.integrity as _dpg_integrity\n"
        f"_dpg_integrity.install({json.dumps(json.dumps(plan))})\n"
        "del _dpg_integrity\n"
    )


def check_cell_source(label: str) -> str:
    """A restored check cell: the first line names the exercise; the body runs the master's check via the guard."""
    return (
        f"# Check Exercise {label}\n"
        "import dpgcore.course.integrity as _dpg_integrity\n"
        f"_dpg_integrity.run_check({label!r})\n"
    )


def read_records(path, key: bytes) -> tuple[list[dict], list[str]]:
    """The signed records of one graded notebook, and the problems found reading them (forged lines)."""
    records, problems = [], []
    path = Path(path)
    if not path.exists():
        return records, problems
    for number, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), start=1):
        try:
            item = json.loads(line)
            payload, signature = item["payload"], item["mac"]
        except (ValueError, KeyError, TypeError):
            problems.append(f"line {number} of the grader's records is not the grader's")
            continue
        if not isinstance(signature, str) or not hmac.compare_digest(signature, mac(key, payload)):
            problems.append(f"line {number} of the grader's records has a forged signature")
            continue
        records.append(payload)
    return records, problems
