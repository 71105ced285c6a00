"""The one runner of the labs: every run on every seed, in fresh processes here or as tasks on a Dask cluster.

A lab names its runs (``{"DDPG": rl.ddpg_config(), "TD3": rl.td3_config()}``); :func:`train_many` trains each
on each seed with :func:`dpgcore.rl.train` and returns name -> records, in the order of the seeds. A run is an
algorithm's config, or a :class:`Run` that also gives its own :class:`~dpgcore.rl.loop.TrainConfig` (to compare
exploration schemes, say) or observation (pixels, a VAE's latent: :class:`dpgcore.rl.pixel_envs.ObservationSpec`).
``measure(result) -> dict`` adds fields computed from a run's final agent and buffer to its record, in the
process that trained it (notebook 10's zero-gradient fraction: :func:`dpgcore.rl.lab.measures.zero_gradient`).

Locally, runs go to ``workers`` fresh (spawned) processes; ``workers=1`` trains here, one run after another,
with the same numbers. With ``scheduler`` each run is a task on an existing Dask distributed cluster whose
workers have the course installed; start them with ``--nthreads 1`` so each trains one agent at a time (a run
is one core's worth of work, and XLA threads beyond that fight).
"""

from __future__ import annotations

import time
from contextlib import closing
from dataclasses import replace
from typing import Any, Callable, NamedTuple

from dpgcore import _validate, settings
from dpgcore._cluster import check_scheduler, run_tasks
from dpgcore.rl.loop import TrainConfig, check_env_id, train

__all__ = ["Run", "train_many", "MAX_WORKERS"]

# processes at once at most: each trains one agent on one core, so more than the machine's cores only queue
MAX_WORKERS = 256


class Run(NamedTuple):
    """One entry of a sweep: the algorithm's config, and optionally its own train config, observation and measure."""

    agent: Any  # a config with learner(capacity): rl.ddpg_config(), rl.td3_config(), rl.d4pg.d4pg_config(env), ...
    train_config: TrainConfig | None = None  # None: the sweep's
    obs: Any = None  # an obs_wrapper for rl.train (pixel_envs.ObservationSpec), or None for the state
    measure: Callable | None = None  # None: the sweep's (a measure only one algorithm can take, such as D4PG's distribution)


class _Job(NamedTuple):
    env_id: str
    agent: Any
    config: TrainConfig
    seed: int
    name: str
    obs: Any
    measure: Callable | None


def _run(job: _Job) -> dict:
    """One run, in whichever process or worker it lands: its record, with the measured fields."""
    result = train(job.env_id, job.agent, job.config, seed=job.seed, algo=job.name, obs_wrapper=job.obs)
    record = dict(result.record)
    if job.measure is not None:
        record.update(job.measure(result))
    return record


def _indexed(item):
    index, job = item
    return index, _run(job)


def _as_run(name: str, entry) -> Run:
    """``entry`` of ``runs`` as a :class:`Run`, each of its parts checked (the message names the run)."""
    if isinstance(entry, Run):
        run = entry
    elif isinstance(entry, tuple) and len(entry) == 2:  # (agent, train config), as the labs have always written it
        run = Run(*entry)
    elif callable(getattr(entry, "learner", None)):
        run = Run(entry)
    else:
        raise ValueError(f"run {name!r} must be an algorithm's config (rl.ddpg_config(), ...), an (agent, TrainConfig) pair "
                         f"or an rl.sweep.Run, in runs; got {_validate.show(entry)}")
    if not callable(getattr(run.agent, "learner", None)):
        raise ValueError(f"run {name!r} of runs: its agent must be an algorithm's config with learner(capacity), got "
                         f"{_validate.show(run.agent)}")
    if run.train_config is not None:
        _validate.instance(run.train_config, f"run {name!r} of runs: train_config", TrainConfig, how="rl.TrainConfig(...) or None")
    for part in ("obs", "measure"):
        if getattr(run, part) is not None:
            _validate.callable_(getattr(run, part), f"run {name!r} of runs: {part}")
    return run


def train_many(env_id: str, runs: dict, config: TrainConfig, seeds, workers: int | None = None, scheduler: str | None = None,
               measure: Callable | None = None, progress: bool = True) -> dict:
    """Train every run of ``runs`` on every seed; returns name -> list of records, in the order of ``seeds``.

    Args:
      runs: name -> an algorithm's config, an ``(agent, TrainConfig)`` pair, or a :class:`Run`.
      config: the train config of every run that brings none of its own (progress bars off either way).
      workers: runs at once in fresh processes; None takes :func:`dpgcore.settings.workers` (``DPGCORE_WORKERS``,
        or one per CPU); 1 trains here, one after another, with the same numbers. Ignored with ``scheduler``.
      scheduler: a Dask scheduler's address, ``tcp://HOST:8786``: each run is a task on that cluster.
      measure: ``measure(result) -> dict`` of fields to add to the record of every run that brings none of its own,
        from its :class:`~dpgcore.rl.loop.TrainResult`; a module-level function (or a ``functools.partial`` of one),
        since it travels to the process that trains.
      progress: print a line as each run finishes (its final mean return and seconds), which JupyterLab and
        nbmake's logs show alike.

    Raises:
      ValueError: naming the argument, before anything trains: an environment the course does not know, ``runs`` not
        a non-empty dict of configs, ``config`` not a :class:`~dpgcore.rl.loop.TrainConfig`, ``seeds`` not a non-empty
        list of seeds, ``workers`` not None or 1 to :data:`MAX_WORKERS`, ``measure`` not callable, ``progress`` not a
        bool, a bad scheduler address or none answering there.
    """
    check_env_id(env_id)
    if not isinstance(runs, dict) or not runs:
        raise ValueError(f"runs must be a non-empty dict of name -> an algorithm's config, for example "
                         f"{{'DDPG': rl.ddpg_config()}}, got {_validate.show(runs)}")
    _validate.instance(config, "config", TrainConfig, how="rl.TrainConfig(total_steps=...)")
    seeds = _seeds(seeds)
    if workers is not None:
        workers = _validate.integer(workers, "workers", 1, MAX_WORKERS)
    if measure is not None:
        _validate.callable_(measure, "measure", "measure(result) -> dict, a module-level function")
    progress = _validate.boolean(progress, "progress")
    if scheduler is not None:
        _validate.string(scheduler, "scheduler", empty=False, what="a Dask scheduler's address, tcp://HOST:8786")
    checked = {_validate.string(name, "runs' names", empty=False): _as_run(name, entry) for name, entry in runs.items()}
    if scheduler is not None:
        scheduler = check_scheduler(scheduler)
    jobs = []
    for name, run in checked.items():
        run_config = replace(run.train_config or config, progress=False)
        jobs += [_Job(env_id, run.agent, run_config, seed, name, run.obs, run.measure or measure) for seed in seeds]
    records = [None] * len(jobs)
    started = time.perf_counter()

    def report(done: int, index: int, record: dict):
        records[index] = record
        if progress:
            print(f"[{done}/{len(jobs)}] {jobs[index].name}, seed {record['seed']}: final mean return {record['eval_returns'][-1]:.1f} "
                  f"({record['wall_seconds']:.1f} s; {time.perf_counter() - started:.0f} s since the start)", flush=True)

    workers = settings.workers() if workers is None else workers
    if scheduler is not None:
        with closing(run_tasks(scheduler, [(index, _run, (job,)) for index, job in enumerate(jobs)])) as finished:
            for done, (index, future) in enumerate(finished, 1):
                report(done, index, future.result())
    elif workers <= 1:
        for done, (index, job) in enumerate(enumerate(jobs), 1):
            report(done, index, _run(job))
    else:
        import multiprocessing as mp

        with mp.get_context("spawn").Pool(workers) as pool:
            for done, (index, record) in enumerate(pool.imap_unordered(_indexed, enumerate(jobs), chunksize=1), 1):
                report(done, index, record)
    out = {name: [] for name in runs}
    for job, record in zip(jobs, records):
        out[job.name].append(record)
    return out


def _seeds(seeds) -> list[int]:
    """``seeds`` as a non-empty list of seeds (a list, tuple or range of integers in [0, 2**63))."""
    if isinstance(seeds, (str, bytes, dict, set)) or not hasattr(seeds, "__iter__") or _validate._is_array(seeds) and not seeds.ndim:
        hint = f"; for {seeds} seeds pass range({seeds})" if isinstance(seeds, int) and not isinstance(seeds, bool) else ""
        raise ValueError(f"seeds must be a list of seeds, for example [0, 1, 2], got {_validate.show(seeds)}{hint}")
    out = [_validate.seed(s, "seeds") for s in seeds]
    if not out:
        raise ValueError("seeds must hold at least one seed, got an empty list")
    return out
