"""Course-wide settings read from the environment: every ``DPGCORE_*`` variable is parsed here.

``DPGCORE_SCALE`` (default 1) multiplies the labs' budgets (steps, seeds), so a
student with time to spare can run the full curves with the same notebook.
``DPGCORE_WORKERS`` (default: one per CPU this process may use) is how many
training runs go at once in fresh processes (``rl.train_many`` and the labs built
on it); ``1`` trains one run after another in the calling process. ``make course``
sets it for each notebook it runs, so two notebooks at once do not start four
trainers on two cores.
``DPGCORE_COMPILE_CACHE`` (default ``$XDG_CACHE_HOME/dpg-course/jax``; ``off`` for none,
or a directory) is where JAX's persistent compilation cache lives, and
``DPGCORE_XLA_THREADS`` (default 1; ``all`` for one per CPU) how many compute threads
XLA's CPU backend starts with: :func:`dpgcore.rl.setup` applies both, once per process.
``DPGCORE_GRADER_SEED`` (default: a fresh random one for each graded notebook) is the seed the grader's checks
draw their inputs from (:mod:`dpgcore.checks._replay`); set it to grade again with the inputs a verdict names.
The grader keeps it from the notebooks it runs.
"""

import math
import os
from pathlib import Path

from dpgcore import _validate

__all__ = ["scale", "scaled", "workers", "workers_per_job", "compile_cache_dir", "xla_threads", "WORKERS_VAR",
           "COMPILE_CACHE_VAR", "XLA_THREADS_VAR", "grader_seed", "GRADER_SEED_VAR"]

WORKERS_VAR = "DPGCORE_WORKERS"
COMPILE_CACHE_VAR = "DPGCORE_COMPILE_CACHE"
XLA_THREADS_VAR = "DPGCORE_XLA_THREADS"
GRADER_SEED_VAR = "DPGCORE_GRADER_SEED"
_OFF = {"", "0", "off", "false", "no", "none"}


def scale() -> float:
    """The value of ``DPGCORE_SCALE``: a positive finite number, 1 when unset."""
    raw = os.environ.get("DPGCORE_SCALE", "1")
    try:
        value = float(raw)
    except ValueError:
        value = float("nan")
    if not (value > 0 and math.isfinite(value)):
        raise ValueError(f"DPGCORE_SCALE must be a positive finite number, got {raw!r}; unset it for the default 1")
    return value


def scaled(budget: int, minimum: int = 1) -> int:
    """``budget`` times :func:`scale`, rounded, at least ``minimum`` (both integers >= 0)."""
    budget = _validate.integer(budget, "budget", 0)
    minimum = _validate.integer(minimum, "minimum", 0)
    return max(minimum, int(round(budget * scale())))


def _cpus() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def workers_per_job(jobs: int) -> int:
    """Training runs at once for each of ``jobs`` notebooks run side by side: the CPUs shared out, at least 1."""
    return max(1, _cpus() // _validate.count(jobs, "jobs", what="notebooks run side by side"))


def _positive_int(var: str, raw: str, allowed: str, fix: str) -> int:
    """``raw`` (the text of ``var``) as an integer >= 1, or a one-line error saying what ``var`` allows."""
    try:
        value = int(raw)
    except ValueError:
        value = 0
    if value < 1:
        raise ValueError(f"{var} must be {allowed}, got {raw!r}; {fix}")
    return value


def workers() -> int:
    """The value of ``DPGCORE_WORKERS``: a positive integer; when unset, the CPUs this process may run on."""
    raw = os.environ.get(WORKERS_VAR)
    if raw is None:
        return _cpus()
    return _positive_int(WORKERS_VAR, raw, "a positive integer (training runs at once)", "unset it for one per CPU")


def compile_cache_dir() -> Path | None:
    """The directory ``DPGCORE_COMPILE_CACHE`` selects (unset: ``$XDG_CACHE_HOME/dpg-course/jax``, or
    ``~/.cache/dpg-course/jax``), or None when it turns the cache off (``off``, ``0``, ``false``, ``no``, empty)."""
    raw = os.environ.get(COMPILE_CACHE_VAR)
    if raw is None:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        return Path(base) / "dpg-course" / "jax"
    if raw.strip().lower() in _OFF:
        return None
    return Path(raw).expanduser()


def xla_threads() -> int | None:
    """The XLA CPU pool size ``DPGCORE_XLA_THREADS`` asks for (unset: 1), or None for JAX's own choice (``all``)."""
    raw = os.environ.get(XLA_THREADS_VAR, "1")
    if raw.strip().lower() == "all":
        return None
    return _positive_int(XLA_THREADS_VAR, raw.strip(), "an integer >= 1 or 'all'", "unset it for one thread")


def grader_seed() -> int | None:
    """The seed ``DPGCORE_GRADER_SEED`` gives the grader's checks (an integer in [0, 2**63)), or None when unset."""
    raw = os.environ.get(GRADER_SEED_VAR)
    if raw is None:
        return None
    try:
        value = int(raw.strip())
    except ValueError:
        value = -1
    if not 0 <= value < 2**63:
        raise ValueError(f"{GRADER_SEED_VAR} must be an integer in [0, 2**63), got {raw!r}; unset it for a fresh "
                         "random seed per graded notebook")
    return value
