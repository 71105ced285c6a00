"""Training benchmark: time to solve, steps to solve, env steps per second, compilations.

    python benchmarks/bench.py                 # all three parts below, five seeds
    python benchmarks/bench.py --quick         # one seed per row, two seeds for the time to solve
    python benchmarks/bench.py --parts solve   # only the time to solve (also: throughput, table)
    python benchmarks/bench.py --rows td3:InvertedPendulum-v5:25000:1000 --seeds 0 1 2

1. **Time to solve** (``solve``): TD3 on InvertedPendulum-v5, one process per seed, run one at
   a time, stopping at the first evaluation (10 deterministic episodes, every 1000 steps) whose
   mean return reaches 1000. Wall seconds from process start to that evaluation, with a cold
   compilation cache (an empty directory per run) and a warm one (filled by an earlier run).
2. **Throughput account** (``throughput``): TD3 on InvertedPendulum-v5 with one update per env
   step, and the two halves alone: the env loop with acting and replay but no learning, and the
   fused updates alone. The pipelined loop runs them side by side, so its ceiling is the slower.
3. **The table** (``table``): every row's seeds, one process per run, ``--workers`` at a time:
   how many solved, steps to solve, median seconds to solve from process start, wall seconds,
   env steps per second, programs compiled and compile seconds.

Figures are printed, not asserted: this is a measurement, not a test. Everything goes to --out.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROWS = [
    # algo, env, steps, threshold
    ("td3", "InvertedPendulum-v5", 25_000, 1000.0),
    ("ddpg", "InvertedPendulum-v5", 30_000, 1000.0),
    ("td3", "InvertedDoublePendulum-v5", 30_000, 9100.0),
    ("td3", "Pendulum-v1", 15_000, -200.0),
]
CACHE_VAR = "DPGCORE_COMPILE_CACHE"  # the one setting, see dpgcore/rl/compile_cache.py


def _child(spec: str, out: str) -> int:
    """One run in this (fresh) process: ``algo:env:steps:threshold:seed:eval_every:stop``; record to ``out``."""
    algo, env_id, steps, threshold, seed, eval_every, stop = spec.split(":")
    from dpgcore import rl

    agent = rl.td3_config() if algo == "td3" else rl.ddpg_config()
    config = rl.TrainConfig(total_steps=int(steps), eval_every=int(eval_every), solve_threshold=float(threshold),
                            stop_at_threshold=stop == "stop", progress=False)
    record = rl.train(env_id, agent, config, seed=int(seed), algo=algo).record
    Path(out).write_text(json.dumps(record))
    return 0


def _run_processes(specs: list[str], workers: int, cache: str | None = None) -> list[dict]:
    """Each spec in a fresh Python process, ``workers`` at a time; records in the order of ``specs``.

    Adds ``process_wall_seconds`` (launch to exit, measured here) to each record.
    """
    env = dict(os.environ)
    if cache is not None:
        env[CACHE_VAR] = cache
    with tempfile.TemporaryDirectory() as tmp:
        outs = [str(Path(tmp) / f"{i}.json") for i in range(len(specs))]
        queue, running, walls = list(range(len(specs))), {}, {}
        while queue or running:
            while queue and len(running) < workers:
                i = queue.pop(0)
                proc = subprocess.Popen([sys.executable, __file__, "--child", specs[i], outs[i]], env=env)
                running[i] = (proc, time.perf_counter())
            for i, (proc, t0) in list(running.items()):
                if proc.poll() is not None:
                    walls[i] = time.perf_counter() - t0
                    del running[i]
                    if proc.returncode != 0:
                        raise RuntimeError(f"run {specs[i]} failed with exit code {proc.returncode}")
            time.sleep(0.02)
        records = []
        for i, out in enumerate(outs):
            record = json.loads(Path(out).read_text())
            record["process_wall_seconds"] = walls[i]
            records.append(record)
    return records


def _median(values):
    values = [v for v in values if v is not None]
    return statistics.median(values) if values else None


def _fmt(value, spec=".1f"):
    return "-" if value is None else format(value, spec)


def time_to_solve(seeds, steps: int = 25_000) -> dict:
    """TD3 on InvertedPendulum-v5 stopping at return 1000: cold and warm cache, one process at a time."""
    print(f"\nTime to solve: TD3 on InvertedPendulum-v5 (mean return 1000 over 10 episodes, evaluated every 1000 steps), "
          f"one process at a time, {len(seeds)} seeds")
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        warm_cache = str(Path(tmp) / "warm")
        _run_processes([f"td3:InvertedPendulum-v5:2000:1000:{seeds[0]}:1000:stop"], 1, cache=warm_cache)  # fill it
        cold = []
        for seed in seeds:  # an empty cache for every cold run
            cold += _run_processes([f"td3:InvertedPendulum-v5:{steps}:1000:{seed}:1000:stop"], 1, cache=str(Path(tmp) / f"cold{seed}"))
        warm = _run_processes([f"td3:InvertedPendulum-v5:{steps}:1000:{seed}:1000:stop" for seed in seeds], 1, cache=warm_cache)
    print(f"{'cache':6s} {'seed':>4s} {'steps to solve':>15s} {'s from process start':>21s} {'(CPU s)':>8s} {'s in train()':>13s} "
          f"{'process wall s':>15s} {'programs (cache hits)':>22s} {'compile s':>10s} {'env steps/s':>12s}")
    for name, records in (("cold", cold), ("warm", warm)):
        for r in records:
            print(f"{name:6s} {r['seed']:4d} {_fmt(r['steps_to_solve'], 'd'):>15s} {_fmt(r['process_seconds_to_solve']):>21s} "
                  f"{_fmt(r['process_cpu_seconds_to_solve']):>8s} {_fmt(r['seconds_to_solve']):>13s} {r['process_wall_seconds']:15.1f} "
                  f"{r['n_compilations']:>14d} ({r['n_cache_hits']})    {r['compile_seconds']:10.2f} {r['env_steps_per_second']:12.0f}")
        med = _median([r["process_seconds_to_solve"] for r in records])
        cpu = _median([r["process_cpu_seconds_to_solve"] for r in records])
        solved = sum(r["steps_to_solve"] is not None for r in records)
        print(f"{name:6s} median seconds from process start to solved: {_fmt(med)} (CPU seconds {_fmt(cpu)}; {solved}/{len(records)} solved; "
              f"median steps {_fmt(_median([r['steps_to_solve'] for r in records]), '.0f')}, "
              f"median compile s {_median([r['compile_seconds'] for r in records]):.2f})")
        rows[name] = {"median_process_seconds_to_solve": med, "median_process_cpu_seconds_to_solve": cpu, "solved": solved, "runs": records}
    return rows


def throughput(seed: int = 0, steps: int = 12_000) -> dict:
    """Where the time of one update per env step goes, for TD3 on InvertedPendulum-v5 (in this process)."""
    import jax
    import numpy as np

    from dpgcore import rl
    from dpgcore.rl import _exploration, loop

    agent = rl.td3_config()
    config = rl.TrainConfig(total_steps=steps, eval_every=steps, eval_episodes=1, progress=False)
    rl.train("InvertedPendulum-v5", agent, rl.TrainConfig(total_steps=1100, warmup_steps=1000, eval_episodes=1, progress=False))  # compile
    full = rl.train("InvertedPendulum-v5", agent, config, seed=seed)
    record = full.record

    # the env half: acting, exploration noise, stepping and replay, as the loop does them, no learning
    env = rl.make_env("InvertedPendulum-v5")
    buffer = rl.replay_init(steps, 4, 1, 4)
    actor = jax.device_get(full.state.actor)
    scale, offset = np.ones(1, np.float32) * 3, np.zeros(1, np.float32)
    rng = np.random.default_rng(seed)
    explore = _exploration.Exploration("gaussian", 0.1, 1, rng, jax.random.key(0))
    obs, _ = env.reset(seed=seed)
    t0 = time.perf_counter()
    for _ in range(steps):
        action = np.clip(explore.act(actor, np.asarray(obs, np.float32), scale, offset), -3, 3)
        here = rl.envs.sim_state(env)
        next_obs, reward, terminated, truncated, _ = env.step(action)
        buffer = rl.replay_add(buffer, obs, action, reward, next_obs, terminated, truncated, here)
        obs = next_obs
        if terminated or truncated:
            obs, _ = env.reset()
    env_rate = steps / (time.perf_counter() - t0)

    # the learning half: chunks of fused updates back to back, batches sampled as the loop does
    state, key = full.state, jax.random.key(1)
    n_chunks = 60
    chunk = config.chunk
    state, _, key, done = loop._learn_chunk(state, rl.replay_sample(buffer, rng, (chunk, agent.batch_size)), key, agent)
    jax.block_until_ready(done)
    t0 = time.perf_counter()
    for _ in range(n_chunks):
        batches = rl.replay_sample(buffer, rng, (chunk, agent.batch_size))
        state, _, key, done = loop._learn_chunk(state, batches, key, agent)
    jax.block_until_ready((state, done))
    update_rate = n_chunks * chunk / (time.perf_counter() - t0)

    print(f"\nThroughput, TD3 on InvertedPendulum-v5, one update per env step ({steps} steps, 64-64 networks, batch 128):")
    print(f"  the training loop:                          {record['env_steps_per_second']:8.0f} env steps/s")
    print(f"  the env half alone (act, step, replay):     {env_rate:8.0f} env steps/s")
    print(f"  the updates alone (fused chunks of {chunk}):    {update_rate:8.0f} updates/s")
    print(f"  ceiling of the pipelined loop: min of the two = {min(env_rate, update_rate):.0f}; "
          f"serial (no overlap): {1 / (1 / env_rate + 1 / update_rate):.0f}")
    return {"loop_env_steps_per_second": record["env_steps_per_second"], "env_half_steps_per_second": env_rate,
            "updates_per_second": update_rate}


def table(rows, seeds, workers: int, eval_every: int) -> list[dict]:
    specs = [f"{algo}:{env}:{steps}:{threshold}:{seed}:{eval_every}:full" for algo, env, steps, threshold in rows for seed in seeds]
    records = _run_processes(specs, workers)
    print(f"\nThe table: {len(seeds)} seeds per row, {workers} runs at a time (each its own process), the default compilation cache")
    print(f"{'algo':5s} {'env':26s} {'solved':>7s} {'steps to solve (per seed)':>34s} {'median s to solve':>18s} "
          f"{'median wall s':>14s} {'median env steps/s':>19s} {'programs':>9s} {'compile s':>10s}")
    results = []
    for algo, env, steps, threshold in rows:
        runs = [r for r in records if r["algo"] == algo and r["env"] == env]
        solve = [r["steps_to_solve"] for r in runs]
        solved = sum(s is not None for s in solve)
        to_solve = _median([r["process_seconds_to_solve"] for r in runs])
        wall = statistics.median(r["wall_seconds"] for r in runs)
        sps = statistics.median(r["env_steps_per_second"] for r in runs)
        programs = statistics.median(r["n_compilations"] for r in runs)
        compile_s = statistics.median(r["compile_seconds"] for r in runs)
        shown = " ".join("-" if s is None else str(s) for s in solve)
        print(f"{algo:5s} {env:26s} {solved:>3d}/{len(runs):<3d} {shown:>34s} {_fmt(to_solve):>18s} {wall:14.1f} {sps:19.0f} "
              f"{programs:9.0f} {compile_s:10.2f}   (threshold {threshold:g} within {steps} steps)")
        results.append({"algo": algo, "env": env, "threshold": threshold, "steps": steps, "steps_to_solve": solve,
                        "median_process_seconds_to_solve": to_solve, "median_wall_seconds": wall,
                        "median_env_steps_per_second": sps, "median_compilations": programs,
                        "median_compile_seconds": compile_s, "final_returns": [r["eval_returns"][-1] for r in runs]})
    return results, records


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--quick", action="store_true", help="one seed per table row, two for the time to solve")
    parser.add_argument("--parts", nargs="+", choices=["solve", "throughput", "table"], default=["solve", "throughput", "table"])
    parser.add_argument("--rows", nargs="+", help="algo:env:steps:threshold entries replacing the default table")
    parser.add_argument("--eval-every", type=int, default=1000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", default="build/bench.json")
    parser.add_argument("--child", nargs=2, metavar=("SPEC", "OUT"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        return _child(*args.child)
    rows = [(a, e, int(s), float(t)) for a, e, s, t in (r.split(":") for r in args.rows)] if args.rows else ROWS
    result = {}
    if "solve" in args.parts:
        result["time_to_solve"] = time_to_solve(args.seeds[:2] if args.quick else args.seeds)
    if "throughput" in args.parts:
        result["throughput"] = throughput()
    if "table" in args.parts:
        result["rows"], result["runs"] = table(rows, args.seeds[:1] if args.quick else args.seeds, args.workers, args.eval_every)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
