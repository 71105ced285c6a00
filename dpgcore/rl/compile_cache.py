"""The persistent JAX compilation cache for everything that trains, and a count of compilations.

A TD3 run on InvertedPendulum-v5 spends seconds compiling its update; without a
persistent cache every process pays again (each ``train_many`` worker, each
notebook kernel, each test). :func:`dpgcore.rl.setup` (which :func:`dpgcore.rl.train`
calls first) calls :func:`enable`, so the train command, ``train_many`` workers,
notebooks, tests and ``make bench`` share one cache; importing the package changes nothing.

The one setting, the environment variable ``DPGCORE_COMPILE_CACHE``:

* unset: the cache lives in ``$XDG_CACHE_HOME/dpg-course/jax`` (``~/.cache/dpg-course/jax``);
* ``off`` (or ``0``, ``false``, ``no``, empty): no persistent cache, every process compiles;
* any other value: the directory to use.

A directory this process cannot write is used read-only: programs found there are read, and nothing
new is written (JAX's minimum compile time for writing is set to infinity). That is how a graded
notebook's sandbox uses the grader's cache (:mod:`dpgcore.course.sandbox`): every notebook reads what
the instructor's own runs compiled, and no notebook can leave anything there for another.

The cache changes how long a run takes, not what it computes: a test trains the
same seed with the cache off, cold and warm and compares the records.

:func:`compile_stats` counts what was compiled in this process (from JAX's
monitoring events), so the training record can report compilations and seconds.

References:
  JAX documentation, "Persistent compilation cache".
"""

from __future__ import annotations

import functools
import math
import os
import threading
from pathlib import Path

import jax
from jax import monitoring

from dpgcore import settings

__all__ = ["ENV_VAR", "cache_dir", "enable", "listen", "compile_stats"]

ENV_VAR = settings.COMPILE_CACHE_VAR


def cache_dir() -> Path | None:
    """The directory ``DPGCORE_COMPILE_CACHE`` selects, or None when it turns the cache off (:func:`dpgcore.settings.compile_cache_dir`)."""
    return settings.compile_cache_dir()


def enable() -> Path | None:
    """Point JAX's persistent compilation cache at :func:`cache_dir` (or turn it off); returns the directory.

    Every compiled program is cached (minimum compile time 0: the many small ones add up), unless the
    directory is not writable here: then it is only read (minimum compile time infinity, so JAX never writes).
    Safe to call again; effective even if something was compiled before it ran.
    """
    from jax.experimental.compilation_cache import compilation_cache

    path = cache_dir()
    current = jax.config.jax_compilation_cache_dir
    wanted = None if path is None else str(path)
    if path is not None:
        path.mkdir(parents=True, exist_ok=True)  # an existing read-only directory raises nothing here
    read_only = path is not None and not os.access(path, os.W_OK)
    if current != wanted:
        jax.config.update("jax_compilation_cache_dir", wanted)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", math.inf if read_only else 0.0)
        # JAX decides once per process, at the first compilation, whether to use the cache; start that over
        compilation_cache.reset_cache()
    return path


_lock = threading.Lock()
_counts = {"n_compilations": 0, "n_cache_hits": 0, "compile_seconds": 0.0}

_COMPILE_EVENTS = (
    "/jax/core/compile/jaxpr_trace_duration",
    "/jax/core/compile/jaxpr_to_mlir_module_duration",
    "/jax/core/compile/backend_compile_duration",
)


def _on_duration(event: str, duration: float, **kwargs) -> None:
    if event in _COMPILE_EVENTS:  # the backend event also covers reading the persistent cache on a hit
        with _lock:
            _counts["compile_seconds"] += duration
            if event == "/jax/core/compile/backend_compile_duration":
                _counts["n_compilations"] += 1


def _on_event(event: str, **kwargs) -> None:
    if event == "/jax/compilation_cache/cache_hits":
        with _lock:
            _counts["n_cache_hits"] += 1


@functools.cache
def listen() -> None:
    """Start counting compilations (JAX's monitoring events); once per process, the first time it is called."""
    monitoring.register_event_duration_secs_listener(_on_duration)
    monitoring.register_event_listener(_on_event)


def compile_stats() -> dict:
    """Counts so far in this process, since :func:`listen` (:func:`dpgcore.rl.setup`): ``n_compilations`` (distinct programs prepared for XLA),
    ``n_cache_hits`` (how many of them were read from the persistent cache instead of compiled) and
    ``compile_seconds`` (tracing, lowering, and compiling or reading the cache).
    Subtract two snapshots to count what happened in between."""
    with _lock:
        return dict(_counts)
