"""D4PG benchmark: steps to solve over five seeds, and throughput with K = 1, 2, 4 lockstep actors.

    python benchmarks/bench_d4pg.py                  # the issue's rows: InvertedPendulum-v5 (30k) and Pendulum-v1 (15k)
    python benchmarks/bench_d4pg.py --quick          # one seed per row
    python benchmarks/bench_d4pg.py --skip-actors    # without the K = 1, 2, 4 throughput rows

A run "solves" at the first evaluation (every 1000 env steps, 10 deterministic episodes) whose mean return
reaches the threshold; runs stop there. Throughput is env steps per second of training wall time with one
gradient update per env step after warm-up, and, because wall time on a shared machine measures the other
processes too, also per second of this process's CPU time. Figures are printed, not asserted.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import statistics
import sys
import time
from pathlib import Path

ROWS = [("InvertedPendulum-v5", 30_000, 1000.0), ("Pendulum-v1", 15_000, -200.0)]


def _run(job):
    env_id, steps, threshold, seed, n_actors, stop = job
    from dpgcore import rl
    from dpgcore.rl import d4pg

    config = d4pg.d4pg_config(env_id, n_actors=n_actors)
    tc = rl.TrainConfig(total_steps=steps, eval_every=1000, solve_threshold=threshold, stop_at_threshold=stop, progress=False)
    cpu0 = time.process_time()
    record = rl.train(env_id, config, tc, seed=seed).record  # the one loop, with D4PG's learner
    record["cpu_seconds"] = time.process_time() - cpu0
    return record


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--quick", action="store_true", help="one seed per row")
    parser.add_argument("--skip-actors", action="store_true", help="leave out the K = 1, 2, 4 throughput rows")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", default="build/bench_d4pg.json")
    args = parser.parse_args(argv)
    seeds = args.seeds[:1] if args.quick else args.seeds
    jobs = [(env, steps, thr, seed, 1, True) for env, steps, thr in ROWS for seed in seeds]
    with mp.get_context("spawn").Pool(args.workers) as pool:
        records = pool.map(_run, jobs, chunksize=1)
    print(f"{'algo':5s} {'env':22s} {'solved':>7s} {'steps to solve (per seed)':>34s} {'median wall s':>14s} {'median env steps/s':>19s}")
    rows = []
    for env, steps, threshold in ROWS:
        runs = [r for r in records if r["env"] == env]
        solve = [r["steps_to_solve"] for r in runs]
        shown = " ".join("-" if s is None else str(s) for s in solve)
        wall = statistics.median(r["wall_seconds"] for r in runs)
        sps = statistics.median(r["env_steps_per_second"] for r in runs)
        print(f"d4pg  {env:22s} {sum(s is not None for s in solve):>3d}/{len(runs):<3d} {shown:>34s} {wall:14.1f} {sps:19.0f}"
              f"   (threshold {threshold:g} within {steps} steps)")
        rows.append({"env": env, "threshold": threshold, "steps": steps, "steps_to_solve": solve, "median_wall_seconds": wall,
                     "median_env_steps_per_second": sps})
    actor_rows = []
    if not args.skip_actors:
        # one at a time, so the runs do not share the two cores with each other
        print(f"\n{'actors K':>8s} {'env steps/s (wall)':>19s} {'env steps/s (CPU)':>18s}   InvertedPendulum-v5, 6000 steps, one update per step")
        for K in (1, 2, 4):
            with mp.get_context("spawn").Pool(1) as pool:
                r = pool.map(_run, [("InvertedPendulum-v5", 6_000, None, 0, K, False)])[0]
            cpu_rate = r["train_config"]["total_steps"] / r["cpu_seconds"]
            print(f"{K:8d} {r['env_steps_per_second']:19.0f} {cpu_rate:18.0f}")
            actor_rows.append({"n_actors": K, "env_steps_per_second": r["env_steps_per_second"], "cpu_env_steps_per_second": cpu_rate})
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps({"rows": rows, "actors": actor_rows, "runs": records}, indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
