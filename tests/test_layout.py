"""The house rules of dpgcore: each kind of code in its room, rooms import only what is below them.

Rooms, bottom up: theory modules -> rl -> checks -> course tools. The course tools import no jax
(``dpg-course release`` and ``grade`` stay fast and leave the x64 switch alone), and work from any directory.
"""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import ROOT

PACKAGE = ROOT / "dpgcore"
THEORY = {"gradcheck", "tabular", "lqr", "noise", "overestimation", "constraints", "searchmimic", "distributional",
          "pixels", "_float64"}
MAX_MODULE_LINES = 460  # "about 450": one idea per module


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> set[str]:
    """The dpgcore modules ``path`` imports, at any depth of the file (lazy imports count too)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.startswith("dpgcore")}
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("dpgcore"):
            for alias in node.names:  # "from dpgcore import tabular" imports the submodule dpgcore.tabular
                candidate = f"{node.module}.{alias.name}"
                is_module = (ROOT / Path(*candidate.split("."))).with_suffix(".py").exists() or (ROOT / Path(*candidate.split("."))).is_dir()
                found.add(candidate if is_module else node.module)
    return found - {"dpgcore"}


def _room(module: str) -> str:
    top = module.split(".")[1] if "." in module else ""
    if top in ("", "__main__"):
        return "package"
    # atomic writes, Dask connections, settings read from the environment, the exercises' summary table, the
    # argument checks at every door: plain Python, the floor every room stands on
    if top in ("_files", "_cluster", "settings", "_summary", "_validate"):
        return "base"
    return "theory" if top in THEORY else top


MODULES = {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py")) if "__pycache__" not in p.parts}
GRAPH = {m: {i for i in _imports(p) if i in MODULES or any(k.startswith(i + ".") for k in MODULES)} for m, p in MODULES.items()}


def test_rooms_import_only_what_is_below_them():
    allowed = {"base": {"base"}, "theory": {"base", "theory"}, "rl": {"base", "theory", "rl"},
               "checks": {"base", "theory", "rl", "checks"}, "course": {"base", "course"},
               "package": {"course"}}  # package: dpgcore/__main__.py is `dpg-course`
    lazy_exceptions = {("dpgcore.course.cli", "dpgcore.rl.command"),  # `dpg-course train`, imported when asked for
                       # the guard, in the graded kernel (where the library is loaded), answers the verdict server
                       ("dpgcore.course.integrity", "dpgcore.checks._replay")}
    wrong = [(m, i) for m, deps in GRAPH.items() for i in deps
             if _room(i) not in allowed.get(_room(m), {_room(m)}) and (m, i) not in lazy_exceptions]
    assert not wrong, f"imports across rooms: {wrong}"


def test_import_graph_has_no_cycle():
    state: dict[str, int] = {}

    def visit(m, path):
        state[m] = 1
        for d in GRAPH.get(m, ()):
            d = d if d in GRAPH else next((k for k in GRAPH if k == d + ".__init__"), d)
            if state.get(d) == 1:
                pytest.fail(f"import cycle: {' -> '.join(path + [d])}")
            if d in GRAPH and state.get(d) is None:
                visit(d, path + [d])
        state[m] = 2

    for module in GRAPH:
        if state.get(module) is None:
            visit(module, [module])


def test_course_tools_import_no_jax_module():
    for path in sorted((PACKAGE / "course").glob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        top_level = [n for n in tree.body if isinstance(n, (ast.Import, ast.ImportFrom))]
        names = [a.name for n in top_level if isinstance(n, ast.Import) for a in n.names]
        names += [n.module or "" for n in top_level if isinstance(n, ast.ImportFrom)]
        assert not [n for n in names if n.split(".")[0] in ("jax", "jaxlib", "optax", "scipy")], f"{path.name}: {names}"


@pytest.mark.parametrize("where", ["root", "elsewhere"])
def test_release_check_imports_no_jax_and_works_from_any_directory(where, tmp_path):
    cwd = ROOT if where == "root" else tmp_path
    run = subprocess.run([sys.executable, "-X", "importtime", "-m", "dpgcore", "release", "--check"],
                         capture_output=True, text=True, cwd=cwd)
    assert run.returncode == 0, run.stderr[-2000:]
    assert "is what" in run.stdout and str(ROOT / "course" / "masters") in run.stdout
    imported = [line.rsplit("|", 1)[-1].strip() for line in run.stderr.splitlines() if line.startswith("import time:")]
    assert imported and not [m for m in imported if m.split(".")[0] in ("jax", "jaxlib")], "release --check imported jax"


def test_import_dpgcore_loads_no_submodule_until_asked():
    code = ("import sys, dpgcore; assert 'jax' not in sys.modules, 'jax'; "
            "from dpgcore import tabular; assert 'jax' in sys.modules; import jax; assert jax.config.jax_enable_x64")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert run.returncode == 0, run.stderr[-2000:]


def test_no_module_is_longer_than_one_idea():
    long = {m: n for m, p in MODULES.items() if (n := len(p.read_text(encoding="utf-8").splitlines())) > MAX_MODULE_LINES}
    assert not long, f"modules over {MAX_MODULE_LINES} lines; split them by idea: {long}"


def test_no_library_function_rebinds_a_module_global():
    # The grading guard compares every dpgcore module attribute with its snapshot: a one-time flag or cache
    # kept as a rebound global reads as a student's tampering and costs an honest notebook every point (issue
    # 24). State the library changes lives in a holder bound once at import (functools.cache, a dict).
    found = []
    for module, path in MODULES.items():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Global):
                found.append(f"{module}:{node.lineno} global {', '.join(node.names)}")
            if isinstance(node, (ast.Assign, ast.AugAssign, ast.Delete)):
                targets = node.targets if isinstance(node, (ast.Assign, ast.Delete)) else [node.target]
                for target in targets:
                    if (isinstance(target, ast.Subscript) and isinstance(target.value, ast.Call)
                            and isinstance(target.value.func, ast.Name) and target.value.func.id == "globals"):
                        found.append(f"{module}:{node.lineno} globals()[...] assigned")
    assert not found, "module globals rebound at run time (use a holder bound once): " + "; ".join(found)


def test_no_algorithm_module_imports_the_loop_that_runs_it():
    # an algorithm is a config with .learner() (dpgcore.rl.learner); the loop and the sweep run any of them
    algorithms = ["dpgcore.rl.agent", "dpgcore.rl.d4pg", "dpgcore.rl.mimic", "dpgcore.rl.learner"]
    runners = {"dpgcore.rl.loop", "dpgcore.rl.sweep"}

    def reached(module, seen):
        for d in GRAPH.get(module, ()):
            if d not in seen:
                seen.add(d)
                reached(d, seen)
        return seen

    for module in algorithms:
        assert module in GRAPH, f"{module} is gone: update this test's list of algorithm modules"
        assert not reached(module, set()) & runners, f"{module} imports the training loop that runs it"


def test_training_code_never_imports_the_labs_helpers():
    # dpgcore.rl.lab (claims, plots, measures) serves the notebooks' labs; the learners, the loop and the sweep
    # run without it (a measure reaches the sweep as an argument). rl/__init__ re-exports the plots.
    lab = {m for m in MODULES if m.startswith("dpgcore.rl.lab")}
    assert {"dpgcore.rl.lab.claims", "dpgcore.rl.lab.plots", "dpgcore.rl.lab.measures"} <= lab, sorted(lab)
    wrong = [(m, i) for m, deps in GRAPH.items() if m.startswith("dpgcore.rl") and m not in lab | {"dpgcore.rl"}
             for i in deps if i in lab or i == "dpgcore.rl.lab"]
    assert not wrong, f"training code importing the labs' helpers: {wrong}"


def test_measurements_are_benchmarks_not_library_modules():
    # a timing that prints (grading throughput, steps to solve) is a script in benchmarks/, run by hand or by
    # `make bench`; the library runs as a script only where the grader starts it
    scripts = {"dpgcore.checks._replay"}  # python -m dpgcore.checks._replay --serve: the verdict server, no student code
    found = set()
    for module, path in MODULES.items():
        for node in ast.parse(path.read_text(encoding="utf-8")).body:
            if (isinstance(node, ast.If) and isinstance(node.test, ast.Compare) and isinstance(node.test.left, ast.Name)
                    and node.test.left.id == "__name__"):
                found.add(module)
    assert found <= scripts, f"library modules that run as scripts (move them to benchmarks/): {sorted(found - scripts)}"
    assert (ROOT / "benchmarks" / "bench_grading.py").exists()
