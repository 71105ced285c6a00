"""Training benchmark: steps to solve, wall seconds and env steps per second, per algorithm and environment.

    python benchmarks/bench.py                 # the issue's table: TD3 and DDPG, five seeds each
    python benchmarks/bench.py --quick         # one seed per row
    python benchmarks/bench.py --rows td3:InvertedPendulum-v5:25000:1000 --seeds 0 1 2

Each row runs its seeds in two worker processes (one per core). A run "solves" at the
first evaluation whose mean deterministic return over 10 episodes reaches the threshold.
Figures are printed, not asserted: this is a measurement, not a test.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import statistics
import sys
from pathlib import Path

ROWS = [
    # algo, env, steps, threshold
    ("td3", "InvertedPendulum-v5", 25_000, 1000.0),
    ("ddpg", "InvertedPendulum-v5", 30_000, 1000.0),
    ("td3", "InvertedDoublePendulum-v5", 30_000, 9100.0),
    ("td3", "Pendulum-v1", 15_000, -200.0),
]


def _run(job):
    algo, env_id, steps, seed, eval_every = job
    from dpgcore import rl

    agent = rl.td3_config() if algo == "td3" else rl.ddpg_config()
    record = rl.train(env_id, agent, rl.TrainConfig(total_steps=steps, eval_every=eval_every, progress=False), seed=seed, algo=algo).record
    return record


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--quick", action="store_true", help="one seed per row")
    parser.add_argument("--rows", nargs="+", help="algo:env:steps:threshold entries replacing the default table")
    parser.add_argument("--eval-every", type=int, default=1000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", default="build/bench.json")
    args = parser.parse_args(argv)
    rows = [(a, e, int(s), float(t)) for a, e, s, t in (r.split(":") for r in args.rows)] if args.rows else ROWS
    seeds = args.seeds[:1] if args.quick else args.seeds
    jobs = [(algo, env, steps, seed, args.eval_every) for algo, env, steps, _ in rows for seed in seeds]
    with mp.get_context("spawn").Pool(args.workers) as pool:
        records = pool.map(_run, jobs, chunksize=1)
    print(f"{'algo':5s} {'env':26s} {'solved':>7s} {'steps to solve (per seed)':>34s} {'median wall s':>14s} {'(of which training)':>20s} {'median env steps/s':>19s}")
    results = []
    for algo, env, steps, threshold in rows:
        runs = [r for r in records if r["algo"] == algo and r["env"] == env]
        solve = [next((s for s, ret in zip(r["steps"], r["eval_returns"]) if ret >= threshold), None) for r in runs]
        solved = sum(s is not None for s in solve)
        wall = statistics.median(r["wall_seconds"] for r in runs)
        train_s = statistics.median(r["train_seconds"] for r in runs)
        sps = statistics.median(r["env_steps_per_second"] for r in runs)
        shown = " ".join("-" if s is None else str(s) for s in solve)
        print(f"{algo:5s} {env:26s} {solved:>3d}/{len(runs):<3d} {shown:>34s} {wall:14.1f} {train_s:20.1f} {sps:19.0f}   (threshold {threshold:g} within {steps} steps)")
        results.append({"algo": algo, "env": env, "threshold": threshold, "steps": steps, "steps_to_solve": solve,
                        "median_wall_seconds": wall, "median_train_seconds": train_s, "median_env_steps_per_second": sps,
                        "final_returns": [r["eval_returns"][-1] for r in runs]})
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps({"rows": results, "runs": records}, indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
