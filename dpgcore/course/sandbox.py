"""Each graded notebook sealed in its own bubblewrap sandbox.

A graded notebook's pytest, its kernel and everything they start run under
``bwrap`` (Debian's ``bubblewrap``): new PID, network, IPC and UTS namespaces and
a new session; every capability dropped; the whole file system read-only, a
private ``/tmp`` (``HOME``, caches and Jupyter's runtime files live there) and one
writable folder, the notebook's own; the grader's work folder, the masters and
the submissions hidden behind empty ``tmpfs`` mounts (so no notebook reads
another's key, records or source, nor a solution); the grader's JAX compile cache
shown read-only (``show``: every notebook reads the programs the instructor's own
runs compiled, none can write one for another; :mod:`dpgcore.rl.compile_cache`); limits on address space, CPU
time and file size. The notebook's pytest is PID 1 of its namespace: when it
ends, the kernel ends every process left in it, so nothing a submission starts
outlives its notebook (``--die-with-parent`` does the same if the grader dies).
Grades are written by the grader's own process after every sandbox is gone.

Limits, honestly: the process count (``RLIMIT_NPROC``) is not enforced for root,
and the kernel's memory is bounded per process (address space), not per sandbox.
"""

from __future__ import annotations

import resource
import shutil
import subprocess
import sys
from pathlib import Path

__all__ = ["SandboxUnavailable", "MEMORY_BYTES", "CPU_SECONDS", "FILE_BYTES", "PROCESSES", "check_available",
           "command", "environment", "set_limits"]

MEMORY_BYTES = 8 << 30  # address space per process: a lab kernel maps ~2 GiB; two notebooks side by side fit 24 GiB
CPU_SECONDS = 3600  # per process; the per-cell timeout stops a loop long before this
FILE_BYTES = 1 << 30  # largest file a notebook may write
PROCESSES = 512  # per user; not enforced for root (the kernel exempts uid 0)

_FIX = "install bubblewrap (apt-get install bubblewrap) on a machine that allows namespaces, or pass --no-sandbox"


class SandboxUnavailable(RuntimeError):
    """bubblewrap is missing or cannot make namespaces here."""


def _bwrap() -> str:
    found = shutil.which("bwrap")
    if found is None:
        raise SandboxUnavailable(f"bubblewrap (bwrap) is not installed, so notebooks cannot be sealed; {_FIX}")
    return found


def check_available() -> None:
    """Raise :class:`SandboxUnavailable`, naming the fix, unless a sealed process can start here."""
    probe = command([sys.executable, "-c", "pass"], Path("/"), hide=(), private=False)
    try:
        done = subprocess.run(probe, capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired) as err:
        raise SandboxUnavailable(f"bubblewrap could not start ({err}); {_FIX}") from None
    if done.returncode != 0:
        reason = " ".join((done.stderr or "no message").split())[:200]
        raise SandboxUnavailable(f"bubblewrap cannot make a sandbox here ({reason}); {_FIX}")


def _contains(folder: Path, path: Path) -> bool:
    return path == folder or folder in path.parents


def command(argv: list[str], folder: Path, hide=(), private: bool = True, show=()) -> list[str]:
    """``argv`` run sealed, writable only in ``folder`` (its working directory), with ``hide`` made empty.

    Args:
      argv: the command (an absolute interpreter path).
      folder: the notebook's own folder, bound read-write.
      hide: folders to cover with an empty tmpfs (the work folder, the masters, the submissions); one that
        holds the interpreter or the library is left visible (read-only), since nothing could run without it.
      private: bind ``folder`` read-write (False for the availability probe).
      show: folders bound read-only at their own paths, even under ``/tmp`` or a hidden folder (the grader's
        compile cache, which every notebook reads and none can write).
    """
    needed = [Path(sys.prefix).resolve(), Path(sys.base_prefix).resolve(), Path(__file__).resolve().parents[2]]
    args = [_bwrap(), "--unshare-pid", "--unshare-net", "--unshare-ipc", "--unshare-uts", "--new-session",
            "--die-with-parent", "--cap-drop", "ALL", "--ro-bind", "/", "/", "--dev", "/dev", "--proc", "/proc",
            "--tmpfs", "/tmp"]
    # an interpreter or a checkout under /tmp (a fresh clone in mktemp -d) is shown again, read-only, over the
    # private /tmp: the interpreter and the library only, not the whole checkout (its masters stay unseen)
    shown = [Path(sys.prefix).resolve(), Path(sys.base_prefix).resolve(), Path(__file__).resolve().parents[1]]
    for path in dict.fromkeys(shown):
        if _contains(Path("/tmp").resolve(), path) and path.is_dir():
            args += ["--ro-bind", str(path), str(path)]
    for path in hide:
        path = Path(path).resolve()
        if path.is_dir() and path != Path("/") and not any(_contains(path, n) for n in needed):
            args += ["--tmpfs", str(path)]
    for path in show:
        path = Path(path).resolve()
        if path.is_dir():
            args += ["--ro-bind", str(path), str(path)]
    folder = Path(folder).resolve()
    if private:
        args += ["--bind", str(folder), str(folder)]
    return args + ["--chdir", str(folder), "--"] + list(argv)


def environment(base: dict) -> dict:
    """``base`` with home, caches and Jupyter's and matplotlib's folders in the sandbox's private ``/tmp``."""
    env = dict(base)
    home = "/tmp/home"
    env.update(HOME=home, XDG_CACHE_HOME=f"{home}/.cache", XDG_CONFIG_HOME=f"{home}/.config",
               XDG_DATA_HOME=f"{home}/.local/share", JUPYTER_RUNTIME_DIR=f"{home}/jupyter-runtime",
               IPYTHONDIR=f"{home}/.ipython", MPLCONFIGDIR=f"{home}/.matplotlib", TMPDIR="/tmp")
    for name in ("JUPYTER_CONFIG_DIR", "JUPYTER_DATA_DIR", "JUPYTER_PATH", "PYTHONSTARTUP"):
        env.pop(name, None)
    return env


def set_limits() -> None:
    """In the child before ``exec``: the limits every process of the sandbox inherits (no import here)."""
    for limit, value in ((resource.RLIMIT_AS, MEMORY_BYTES), (resource.RLIMIT_CPU, CPU_SECONDS),
                         (resource.RLIMIT_FSIZE, FILE_BYTES), (resource.RLIMIT_NPROC, PROCESSES),
                         (resource.RLIMIT_CORE, 0)):
        soft, hard = resource.getrlimit(limit)
        cap = value if hard == resource.RLIM_INFINITY else min(value, hard)
        resource.setrlimit(limit, (cap, cap))
