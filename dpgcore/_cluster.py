"""Connecting to an existing Dask distributed cluster, for grading (``course``) and seed sweeps (``rl``).

Plain Python; ``distributed`` is imported only when a client is asked for, so neither room pays for it
unless ``--scheduler`` is given.
"""

from __future__ import annotations

import re

from dpgcore import _validate

__all__ = ["check_scheduler", "connect", "run_tasks"]

_ADDRESS = re.compile(r"^(tcp|tls|inproc|ucx|ws|wss)://[^\s/:]+(:\d{1,5})?$")


def check_scheduler(address) -> str:
    """``address`` if it looks like a Dask scheduler address (``tcp://host:8786``)."""
    if not isinstance(address, str) or not _ADDRESS.match(address.strip()):
        raise ValueError(f"scheduler must be a Dask address such as tcp://127.0.0.1:8786, got {address!r}")
    return address.strip()


def connect(address: str, seconds: float = 20.0):
    """A ``distributed.Client`` on ``address``; a one-line ValueError when nothing answers in ``seconds``."""
    address = check_scheduler(address)
    _validate.real(seconds, "seconds", low=0.0, low_open=True, what="timeout")
    try:
        from distributed import Client
    except ImportError:
        raise ValueError("a Dask cluster needs the cluster group: pip install 'dpg-course[cluster]' (make installs it)") from None
    try:
        return Client(address, timeout=f"{seconds}s")
    except (OSError, TimeoutError) as err:
        raise ValueError(
            f"no Dask scheduler answers at {address} within {seconds:.0f} s ({type(err).__name__}); "
            "start one with 'dask scheduler' and check the address"
        ) from None


def run_tasks(address: str, tasks):
    """Run ``(tag, function, args)`` tasks on the cluster at ``address``; yield ``(tag, future)`` as each finishes.

    Use it as ``with contextlib.closing(run_tasks(...)) as finished:``: leaving early (an error, Ctrl-C)
    cancels the tasks still queued or running, and the client closes either way.
    """
    client = connect(address)
    futures = {}
    try:
        from distributed import as_completed

        for tag, function, args in tasks:
            futures[client.submit(function, *args, pure=False)] = tag
        for future in as_completed(list(futures)):
            yield futures[future], future
    finally:
        for future in futures:  # a finished future is only released
            future.cancel()
        client.close()
