"""Each master under nbmake at its default budgets, one at a time: seconds against the 120 s each may take.

    python benchmarks/bench_masters.py [NN ...]     # all 14, or the masters whose names start with NN

``make test`` runs the masters at a tenth of the labs' budgets (graded as a submission in
tests/test_grading_masters.py); this is where the default settings are timed. Take the figures on a quiet
machine: the load average printed first should be under 2.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BUDGET = 120.0  # seconds per master, on this project's 2-core reference machine


def main(prefixes: list[str]) -> int:
    masters = sorted(p for p in (ROOT / "course" / "masters").glob("*.ipynb") if not prefixes or p.name[:2] in prefixes)
    if not masters:
        print(f"no master starts with {prefixes}", file=sys.stderr)
        return 2
    env = {k: v for k, v in os.environ.items() if k != "DPGCORE_SCALE"}  # the default budgets
    print(f"load average {os.getloadavg()[0]:.2f} (take the figures under 2)")
    over = []
    for path in masters:
        start = time.perf_counter()
        run = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "--nbmake",
                              "--nbmake-timeout=600", str(path)], cwd=ROOT, env=env, capture_output=True, text=True)
        seconds = time.perf_counter() - start
        status = "ok" if run.returncode == 0 else "FAILED"
        if seconds > BUDGET:
            over.append(path.name)
        print(f"{path.name:45s} {seconds:7.1f} s  {status}{'  over the 120 s budget' if seconds > BUDGET else ''}", flush=True)
    print(f"{len(masters) - len(over)} of {len(masters)} masters within {BUDGET:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
