"""How many threads XLA's CPU backend computes with: one by default, for the labs' small networks.

JAX sizes the CPU backend's thread pool by the CPUs the process may run on when the
backend starts (its affinity mask), and "setting the task affinity map is the correct
way to limit JAX's CPU usage" (P. Hawkins, jax-ml/jax#1539). With the labs' 64-64
networks a second pool thread has almost nothing to do in parallel: it spins and
steals work. On this course's 2-core machine a 20k-step DDPG run took 7.5 CPU seconds
with the default pool and 6.4 with one thread, and its wall time fell too (5.0 to
4.6 s), with the same returns. ``make course`` runs two notebooks at once, each
training in two processes, so there every CPU second counts.

:func:`limit` starts the backend with the mask narrowed to ``n`` CPUs, then gives every
thread of the process its whole mask back: the pool keeps ``n`` threads, and the
threads still run on any CPU. The one setting, the environment variable
``DPGCORE_XLA_THREADS``:

* unset or ``1``: one pool thread (the default);
* an integer ``n >= 1``: ``n`` pool threads;
* ``all``: JAX's own choice, one per CPU.

Threads change how long a computation takes, not what it computes: a test trains the
same seed with one pool thread and with one per CPU and compares the records.
"""

from __future__ import annotations

import os

import jax

from dpgcore import settings

__all__ = ["ENV_VAR", "requested_threads", "limit"]

ENV_VAR = settings.XLA_THREADS_VAR


def requested_threads() -> int | None:
    """The pool size ``DPGCORE_XLA_THREADS`` asks for, or None for JAX's own choice (:func:`dpgcore.settings.xla_threads`)."""
    return settings.xla_threads()


def limit() -> int | None:
    """Start JAX's CPU backend with :func:`requested_threads` pool threads; returns the number, or None when left alone.

    Left alone: ``all``, a platform without affinity masks, a mask no larger than the
    request, or a backend that has started already (the pool is made once per process,
    so this must run before anything computes with JAX).
    """
    n = requested_threads()
    if n is None or not hasattr(os, "sched_setaffinity"):
        return None
    from jax._src import xla_bridge

    if xla_bridge.backends_are_initialized():
        return None
    mask = os.sched_getaffinity(0)
    if len(mask) <= n:
        return None
    os.sched_setaffinity(0, set(sorted(mask)[:n]))
    try:
        jax.devices("cpu")  # makes the CPU client and its pool; threads made now inherit the narrow mask
    finally:
        for task in os.listdir("/proc/self/task"):  # Linux masks are per thread: give each one the whole mask back
            try:
                os.sched_setaffinity(int(task), mask)
            except OSError:  # a thread that has ended since the listing
                pass
    return n
