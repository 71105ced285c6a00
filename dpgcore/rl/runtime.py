"""The one-time set-up of a process that trains: :func:`setup`, explicit, so importing :mod:`dpgcore.rl` changes nothing.

:func:`setup` points JAX's persistent compilation cache at ``DPGCORE_COMPILE_CACHE``
(:mod:`dpgcore.rl.compile_cache`), starts counting compilations for the training records, and starts XLA's
CPU backend with ``DPGCORE_XLA_THREADS`` compute threads (:mod:`dpgcore.rl.xla_threads`; that only works before
anything has computed with JAX, so a notebook calls it in its first cell). :func:`dpgcore.rl.train` calls it
first, so the train command, the sweep's workers, the benchmarks and the tests get it too. It runs once per
process (the first call's answer is kept), and none of it changes a number, only where compiled programs are
kept and how many threads compute them (tests in ``tests/test_rl.py``).

JAX's x64 switch is not set here: the theory modules turn it on when they are imported (``dpgcore._float64``),
and ``rl`` creates its arrays as float32 explicitly.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import NamedTuple

from dpgcore.rl import compile_cache, xla_threads

__all__ = ["Setup", "setup"]


class Setup(NamedTuple):
    compile_cache: Path | None  # the persistent cache's directory, None when DPGCORE_COMPILE_CACHE turns it off
    xla_threads: int | None  # the pool size set, None when left to JAX (DPGCORE_XLA_THREADS=all, or the backend had started)


@functools.cache
def setup() -> Setup:
    """Compilation cache, compilation counts and XLA's thread pool for this process; returns what was set.

    Raises:
      ValueError: ``DPGCORE_XLA_THREADS`` is neither a positive integer nor ``all``.
    """
    cache = compile_cache.enable()
    compile_cache.listen()
    return Setup(cache, xla_threads.limit())
