"""How many notebooks a minute the grader gets through: locally with 1 and 2 jobs, and through Dask.

    python benchmarks/bench_grading.py --copies 6 [--jobs 1 2] [--scheduler tcp://HOST:8786] [--sandbox-cost]

grades ``copies`` solved copies of a master (notebook 00 by default) locally with each ``--jobs`` value,
and, with ``--scheduler``, on that cluster; it prints one row per setting (notebooks, seconds, notebooks
per minute) and the estimate for a class (``--students 300 --notebooks 14``), assuming the class's
notebooks take as long as the one measured (notebook 00 is one of the cheap ones; see the instructor
guide for the per-notebook times of the labs). With ``--sandbox-cost`` each ``--jobs`` value is also graded
with ``--no-sandbox``, and the sandbox's cost is printed as a share of that time. Printed, not asserted: a
measurement, not a test.
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

from dpgcore.course import grading, paths


def measure(copies: int = 6, jobs=(1, 2), scheduler=None, master=None, timeout: int = 300, report=None,
            sandbox_cost: bool = False) -> list[dict]:
    """Grade ``copies`` solved copies of ``master``; one row per setting: ``setting, notebooks, seconds, per_minute``.

    ``report``, if given, is called with each row as soon as it is measured.
    """
    masters = paths.masters_dir()
    master = Path(master) if master else sorted(masters.glob("00-*.ipynb"))[0]
    root = Path(tempfile.mkdtemp(prefix="dpg-throughput-"))
    rows = []
    try:
        for i in range(copies):
            (root / f"student{i:03d}").mkdir()
            shutil.copy(master, root / f"student{i:03d}" / master.name)
        settings = []
        for j in jobs:
            settings.append((f"local, --jobs {j}", {"jobs": j}))
            if sandbox_cost:
                settings.append((f"local, --jobs {j}, --no-sandbox", {"jobs": j, "sandbox": False}))
        if scheduler:
            settings.append((f"Dask at {scheduler}", {"scheduler": scheduler}))
        for name, options in settings:
            start = time.perf_counter()
            graded = grading.grade(root, masters, timeout=timeout, **options)
            seconds = time.perf_counter() - start
            solved = sum(r.points for r in graded) == sum(r.max_points for r in graded)
            rows.append({"setting": name, "notebooks": copies, "seconds": round(seconds, 1),
                         "per_minute": round(60 * copies / seconds, 2), "all_points": solved})
            if report is not None:
                report(rows[-1])
    finally:
        shutil.rmtree(root, ignore_errors=True)
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--copies", type=int, default=6)
    parser.add_argument("--jobs", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--scheduler", default=None)
    parser.add_argument("--master", default=None, help="the notebook to grade (default: master 00)")
    parser.add_argument("--students", type=int, default=300)
    parser.add_argument("--notebooks", type=int, default=14)
    parser.add_argument("--sandbox-cost", action="store_true", help="also grade each --jobs value without the sandbox")
    args = parser.parse_args(argv)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"{os.cpu_count()} cores, load average {load:.1f} before the run")
    total = args.students * args.notebooks
    print(f"{'setting':40s} {'notebooks':>9s} {'seconds':>8s} {'per min':>8s}  {total} notebooks take", flush=True)

    def show(r):
        hours = total / r["per_minute"] / 60
        print(f"{r['setting']:40s} {r['notebooks']:9d} {r['seconds']:8.1f} {r['per_minute']:8.2f}  {hours:.1f} h"
              + ("" if r["all_points"] else "  (NOT every point: check the grader)"), flush=True)

    rows = measure(args.copies, args.jobs, args.scheduler, args.master, report=show, sandbox_cost=args.sandbox_cost)
    seconds = {r["setting"]: r["seconds"] for r in rows}
    for j in args.jobs if args.sandbox_cost else ():
        sealed, open_ = seconds[f"local, --jobs {j}"], seconds[f"local, --jobs {j}, --no-sandbox"]
        print(f"the sandbox at --jobs {j}: {sealed:.1f} s against {open_:.1f} s without, "
              f"{100 * (sealed - open_) / open_:+.1f}%")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"load average {load:.1f} after the run")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
