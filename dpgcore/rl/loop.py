"""The training loop: plumbing around the pure update of :mod:`dpgcore.rl.agent`.

Acting happens on the host (a numpy copy of the actor, refreshed after every
chunk of updates); learning happens in chunks of ``chunk`` updates fused in one
``lax.scan``, with their batches sampled at once. One gradient update per env
step after the warm-up, as in the TD3 paper.
"""

from __future__ import annotations

import functools
import os
import time
from dataclasses import asdict, dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from dpgcore import noise, settings
from dpgcore import _validate
from dpgcore.rl import compile_cache
from dpgcore.rl.agent import AgentConfig, AgentState, _agent_init, check_action_bounds, update_many
from dpgcore.rl.envs import SOLVED_AT, make_env, sim_state, sim_state_dim
from dpgcore.rl.networks import actor_apply_numpy, host_params
from dpgcore.rl.replay import ReplayBuffer, replay_add, replay_init, replay_sample

__all__ = ["TrainConfig", "TrainResult", "train", "train_many", "map_in_processes", "records_by_name", "evaluate", "EXPLORATION"]

EXPLORATION = ("gaussian", "ou", "param")


@dataclass(frozen=True)
class TrainConfig:
    """Settings of one run (the agent's own are in :class:`AgentConfig`).

    Attributes:
      total_steps: environment steps.
      warmup_steps: uniformly random actions before learning starts.
      chunk: updates fused per call (and env steps between calls).
      eval_every: env steps between evaluations (each of ``eval_episodes`` deterministic episodes).
      exploration: ``"gaussian"`` (i.i.d.), ``"ou"`` (Ornstein-Uhlenbeck, theta 0.15, dt 1e-2) or
        ``"param"`` (parameter-space noise, adapted to an action distance of ``exploration_sigma``).
      exploration_sigma: the noise scale in units of the action half-range (for OU: its stationary std).
      buffer_size: replay capacity; None keeps every transition of the run.
      value_states: if > 0, at each evaluation also compare the critic with Monte Carlo
        returns from this many replay states (see :func:`dpgcore.rl.values.value_estimates`).
        These diagnostics draw from their own random stream, so they do not change the learning curve.
      solve_threshold: the mean evaluation return that counts as solved; None takes the
        environment's from :data:`dpgcore.rl.envs.SOLVED_AT` (no threshold for other environments).
      stop_at_threshold: end the run at the first evaluation that reaches the threshold.
      progress: show a tqdm progress bar.
    """

    total_steps: int = 25_000
    warmup_steps: int = 1_000
    chunk: int = 50
    eval_every: int = 2_500
    eval_episodes: int = 10
    exploration: str = "gaussian"
    exploration_sigma: float = 0.1
    buffer_size: int | None = None
    value_states: int = 0
    value_horizon: int = 500
    solve_threshold: float | None = None
    stop_at_threshold: bool = False
    progress: bool = True

    def __post_init__(self):
        if self.exploration not in EXPLORATION:
            raise ValueError(f"exploration must be one of {EXPLORATION}, got {self.exploration!r}")
        for name in ("total_steps", "chunk", "eval_every", "eval_episodes"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.warmup_steps < 0:
            raise ValueError(f"warmup_steps must be >= 0, got {self.warmup_steps}")
        _validate.real(self.exploration_sigma, "exploration_sigma", low=0.0)
        if self.solve_threshold is not None and not np.isfinite(self.solve_threshold):
            raise ValueError(f"solve_threshold must be a finite return or None, got {self.solve_threshold}")


class TrainResult(NamedTuple):
    record: dict  # JSON-ready: algo, env, seed, steps, eval_returns, wall_seconds, env_steps_per_second, ...
    state: AgentState
    buffer: ReplayBuffer


def evaluate(env_id: str, actor, action_scale, action_offset, n_episodes: int = 10, seed: int = 0, envs=None) -> np.ndarray:
    """Returns of ``n_episodes`` deterministic episodes, run in lockstep with one batched actor call per step.

    Args:
      actor: numpy actor parameters (:func:`host_params`).
      envs: optional list of ``n_episodes`` environments to reuse.
    """
    envs = envs or [make_env(env_id) for _ in range(n_episodes)]
    obs = np.stack([np.asarray(env.reset(seed=seed + i)[0], np.float32) for i, env in enumerate(envs)])
    returns = np.zeros(n_episodes)
    alive = np.ones(n_episodes, bool)
    while alive.any():
        actions = actor_apply_numpy(actor, obs, action_scale, action_offset)
        for i in np.flatnonzero(alive):
            o, r, terminated, truncated, _ = envs[i].step(actions[i])
            returns[i] += r
            obs[i] = o
            alive[i] = not (terminated or truncated)
    return returns


@jax.jit
def _perturb_next(actor_params, key, scale):
    """Once per episode: the next key and the perturbed actor, in one compiled call (not a dispatch per leaf)."""
    key, k = jax.random.split(key)
    return noise.perturb_params(actor_params, k, scale), key



class _Exploration:
    """Host-side exploration noise; reset at every episode start."""

    def __init__(self, kind: str, sigma: float, action_dim: int, rng: np.random.Generator, key):
        self.kind, self.sigma, self.rng, self.key = kind, sigma, rng, key
        self.action_dim = action_dim
        if kind == "ou":
            # DDPG's process, rescaled so its stationary std is sigma
            self.ou = noise.OrnsteinUhlenbeck(theta=0.15, sigma=sigma * np.sqrt(2 * 0.15), dt=1e-2)
            self.a, self.b = self.ou.coefficients("exact")
        if kind == "param":
            self.param_state = noise.ParamNoiseState(np.float32(0.05))
        self.x = np.zeros(action_dim, np.float32)
        self.perturbed = None

    def reset(self, actor_params):
        self.x[:] = 0.0
        if self.kind == "param":
            perturbed, self.key = _perturb_next(actor_params, self.key, self.param_state.scale)
            self.perturbed = host_params(perturbed)

    def act(self, actor_np, obs, scale, offset) -> np.ndarray:
        if self.kind == "param":
            return actor_apply_numpy(self.perturbed, obs, scale, offset)
        if self.kind == "gaussian":
            self.x = self.sigma * self.rng.standard_normal(self.action_dim).astype(np.float32)
        else:
            self.x = (self.a * self.x + self.b * self.rng.standard_normal(self.action_dim)).astype(np.float32)
        return actor_apply_numpy(actor_np, obs, scale, offset) + scale * self.x

    def adapt(self, actor_np, buffer: ReplayBuffer, scale, offset):
        if self.kind != "param" or self.perturbed is None or buffer.size == 0:
            return
        obs = buffer.obs[self.rng.integers(0, buffer.size, 256)]
        distance = noise.action_distance(
            actor_apply_numpy(self.perturbed, obs, scale, offset) / scale, actor_apply_numpy(actor_np, obs, scale, offset) / scale
        )
        # eager on purpose: compiling distance and adaptation together changes the mean's last bits, and the curve
        self.param_state = noise.adapt_param_noise(self.param_state, distance, target=self.sigma)


def train(env_id: str, agent_config: AgentConfig, config: TrainConfig = TrainConfig(), seed: int = 0, algo: str = "",
          obs_wrapper=None) -> TrainResult:
    """Train one agent; returns the run's record, the final agent state and the replay buffer.

    The record holds ``algo, env, seed, steps, eval_returns, eval_return_std,
    wall_seconds, train_seconds, env_steps_per_second, n_updates`` and the configs;
    the time to solve: ``solve_threshold``, ``steps_to_solve``, ``seconds_to_solve``
    (from the start of this call), ``process_seconds_to_solve`` (from the start of the
    process) and ``process_cpu_seconds_to_solve`` (CPU time of the process by then), each
    None when no evaluation reached the threshold; the compilation
    figures ``n_compilations``, ``n_cache_hits``, ``compile_seconds`` (see
    :mod:`dpgcore.rl.compile_cache`); and, with ``config.value_states``, ``q_estimates``
    and ``mc_returns``; ``obs`` names the observation ("state", or ``str(obs_wrapper)``).
    ``obs_wrapper``, if given, maps each new environment to a wrapped one (the agent then sees its
    observations), for example :class:`dpgcore.rl.pixel_envs.ObservationSpec`.

    Raises:
      ValueError: an unknown environment or a discrete action space.
      FloatingPointError: a loss became NaN or infinite (the message names the step and the loss).
    """
    start = time.perf_counter()
    process_age = _process_age()
    compiled = compile_cache.compile_stats()
    env = make_env(env_id)
    eval_envs = [make_env(env_id) for _ in range(config.eval_episodes)]
    if obs_wrapper is not None:  # env -> wrapped env, e.g. dpgcore.rl.pixel_envs.ObservationSpec: pixels or their encoding
        if config.value_states:
            raise ValueError("value_states needs the state observation; set it to 0 when training with obs_wrapper")
        env, eval_envs = obs_wrapper(env), [obs_wrapper(e) for e in eval_envs]
    value_envs = [make_env(env_id) for _ in range(config.value_states)]  # Monte Carlo rollouts: made once, not per evaluation
    obs_dim, action_dim = env.observation_space.shape[0], env.action_space.shape[0]
    low, high = env.action_space.low.astype(np.float32), env.action_space.high.astype(np.float32)
    check_action_bounds(low, high, action_dim)
    scale, offset = (high - low) / 2, (high + low) / 2  # float32, as the agent holds them
    state, key, k_noise = _start(int(seed), obs_dim, action_dim, scale, offset, agent_config)
    buffer = replay_init(config.buffer_size or config.total_steps, obs_dim, action_dim, sim_state_dim(env))
    rng = np.random.default_rng(seed)
    # diagnostics (Monte Carlo value estimates) draw from a stream of their own: switching them on
    # or off leaves the training stream, and so the learning curve, unchanged
    diagnostics_rng = np.random.default_rng([seed, 1])
    explore = _Exploration(config.exploration, config.exploration_sigma, action_dim, rng, k_noise)
    actor_np = jax.device_get(state.actor)
    threshold = SOLVED_AT.get(env_id) if config.solve_threshold is None else float(config.solve_threshold)

    record = {"algo": algo or ("td3" if agent_config.clipped_double_q else "ddpg"), "env": env_id, "seed": seed,
              "steps": [], "eval_returns": [], "eval_return_std": [],
              "solve_threshold": threshold, "steps_to_solve": None, "seconds_to_solve": None, "process_seconds_to_solve": None,
              "process_cpu_seconds_to_solve": None,
              "agent_config": asdict(agent_config), "train_config": asdict(config)}
    record["obs"] = "state" if obs_wrapper is None else str(obs_wrapper)
    if config.value_states:
        from dpgcore.rl.values import value_estimates

        record["q_estimates"], record["mc_returns"] = [], []
    eval_seconds, n_updates, pending, step = 0.0, 0, None, 0
    obs, _ = env.reset(seed=seed)
    explore.reset(state.actor)
    bar = tqdm(total=config.total_steps, disable=not config.progress, desc=f"{record['algo']} {env_id} seed {seed}", leave=False)
    for step in range(1, config.total_steps + 1):
        if step <= config.warmup_steps:
            action = rng.uniform(low, high).astype(np.float32)
        else:
            action = np.clip(explore.act(actor_np, np.asarray(obs, np.float32), scale, offset), low, high)
        here = sim_state(env)
        next_obs, reward, terminated, truncated, _ = env.step(action)
        buffer = replay_add(buffer, obs, action, reward, next_obs, terminated, truncated, here)
        obs = next_obs
        if terminated or truncated:
            obs, _ = env.reset()
            explore.reset(state.actor)

        if step > config.warmup_steps and (step - config.warmup_steps) % config.chunk == 0:
            # Dispatch this chunk, then collect the previous one: XLA computes on one core while the next `chunk`
            # env steps run here, acting with parameters one chunk old, and finds the next chunk queued when it
            # finishes one. Parameter noise adapts to the newest actor first (it also draws from `rng`).
            if pending is not None and explore.kind == "param":
                actor_np, pending = _collect(pending), None
                explore.adapt(actor_np, buffer, scale, offset)
            batches = replay_sample(buffer, rng, (config.chunk, agent_config.batch_size))
            # numpy batches go to the device inside the call: no eager conversion to compile or dispatch
            state, metrics, key, finite = _learn_chunk(state, batches, key, agent_config)
            if pending is not None:
                actor_np = _collect(pending)
            pending = (state, metrics, finite, step)
            n_updates += config.chunk
            bar.update(config.chunk)

        if step % config.eval_every == 0 or step == config.total_steps:
            if pending is not None:
                actor_np, pending = _collect(pending), None
            t0 = time.perf_counter()
            returns = evaluate(env_id, actor_np, scale, offset, config.eval_episodes, seed=10_000 * (seed + 1) + step, envs=eval_envs)
            record["steps"].append(step)
            record["eval_returns"].append(float(returns.mean()))
            record["eval_return_std"].append(float(returns.std()))
            if config.value_states:
                q_hat, mc = value_estimates(env_id, state, buffer, config.value_states, agent_config.gamma, diagnostics_rng,
                                            horizon=config.value_horizon, envs=value_envs)
                record["q_estimates"].append(float(np.mean(q_hat)))
                record["mc_returns"].append(float(np.mean(mc)))
            now = time.perf_counter()
            eval_seconds += now - t0
            bar.set_postfix(eval_return=f"{returns.mean():.1f}")
            if threshold is not None and record["steps_to_solve"] is None and returns.mean() >= threshold:
                record["steps_to_solve"] = step
                record["seconds_to_solve"] = now - start
                record["process_seconds_to_solve"] = None if process_age is None else process_age + now - start
                # CPU seconds of every thread of this process since it started: on a loaded machine, a bound
                # on the wall time an idle one would need (the two threads overlap, so usually a loose one)
                record["process_cpu_seconds_to_solve"] = time.process_time()
                if config.stop_at_threshold:
                    break
    bar.close()
    wall = time.perf_counter() - start
    record["wall_seconds"] = wall
    record["train_seconds"] = wall - eval_seconds
    record["env_steps_per_second"] = step / record["train_seconds"]
    record["n_updates"] = n_updates
    done = compile_cache.compile_stats()
    record.update({name: done[name] - compiled[name] for name in done})
    env.close()
    for e in eval_envs + value_envs:
        e.close()
    return TrainResult(record, state, buffer)


@functools.partial(jax.jit, static_argnums=(1, 2, 5))
def _start(seed, obs_dim: int, action_dim: int, action_scale, action_offset, config: AgentConfig):
    """The run's key, the agent and the exploration key, in one compiled call."""
    key = jax.random.key(seed)
    key, k_init, k_noise = jax.random.split(key, 3)
    return _agent_init(k_init, obs_dim, action_dim, action_scale, action_offset, config), key, k_noise


@functools.partial(jax.jit, static_argnums=3)
def _learn_chunk(state: AgentState, batches, key, config: AgentConfig):
    """Split the run's key and make ``len(batches.reward)`` updates; also says whether both losses stayed finite."""
    key, k = jax.random.split(key)
    state, metrics = update_many(state, batches, k, config)
    finite = jnp.stack([jnp.all(jnp.isfinite(metrics["critic_loss"])), jnp.all(jnp.isfinite(metrics["actor_loss"]))])
    return state, metrics, key, finite


def _process_age() -> float | None:
    """Seconds since this process started (Linux ``/proc``), or None where that is unknown."""
    try:
        with open("/proc/self/stat") as f:
            start_ticks = float(f.read().rsplit(")", 1)[1].split()[19])
        with open("/proc/uptime") as f:
            uptime = float(f.read().split()[0])
        return max(0.0, uptime - start_ticks / os.sysconf("SC_CLK_TCK"))
    except (OSError, ValueError, IndexError):
        return None


def _collect(pending) -> list:
    """Wait for a dispatched chunk of updates; check its losses; return the actor for the host (one transfer)."""
    state, metrics, finite, step = pending
    actor, finite = jax.device_get((state.actor, finite))
    if not finite.all():
        _check_finite(jax.device_get(metrics), step)
    return actor


def _check_finite(metrics: dict, step: int) -> None:
    for name in ("critic_loss", "actor_loss"):
        values = np.asarray(metrics[name])
        if not np.all(np.isfinite(values)):
            raise FloatingPointError(
                f"{name.replace('_', ' ')} became {values[~np.isfinite(values)][0]} at env step {step}; "
                "lower the learning rate, or check the rewards and observations for NaN"
            )


def _train_job(indexed_job):
    index, (env_id, agent_config, config, seed, name) = indexed_job
    return index, name, train(env_id, agent_config, config, seed=seed, algo=name).record


def map_in_processes(fn, jobs: list, workers: int | None = None) -> list:
    """``[fn(job) for job in jobs]``, ``workers`` at a time in fresh (spawned) processes, in the order of ``jobs``.

    ``fn`` must be a module-level function (it is pickled); ``workers <= 1`` runs here, one job after another;
    None takes :func:`dpgcore.settings.workers` (``DPGCORE_WORKERS``, or one per CPU).
    """
    workers = settings.workers() if workers is None else workers
    if workers <= 1:
        return [fn(job) for job in jobs]
    import multiprocessing as mp

    with mp.get_context("spawn").Pool(workers) as pool:
        return pool.map(fn, jobs, chunksize=1)


def records_by_name(results, names) -> dict:
    """``(name, record)`` pairs grouped as name -> list of records, names in the given order."""
    runs = {name: [] for name in names}
    for name, record in results:
        runs[name].append(record)
    return runs


def train_many(env_id: str, agents: dict, config: TrainConfig, seeds, workers: int | None = None, progress: bool = True) -> dict:
    """Train every agent of ``agents`` on every seed, ``workers`` runs at a time.

    ``agents`` maps a name to an :class:`AgentConfig`, or to an ``(AgentConfig, TrainConfig)``
    pair that replaces ``config`` for that entry (to compare exploration schemes, say).

    Runs go to fresh processes, ``workers`` of them (None: :func:`dpgcore.settings.workers`, one
    per CPU unless ``DPGCORE_WORKERS`` says otherwise), so two seeds train at once on a 2-core
    laptop; ``workers=1`` trains here, one run after another, with the same numbers. With
    ``progress``, prints a line as each run finishes (its final mean return and seconds), which
    JupyterLab and nbmake's logs show alike.
    Returns name -> list of records, in the order of ``seeds``.
    """
    import multiprocessing as mp
    from dataclasses import replace as _replace

    config = _replace(config, progress=False)
    jobs = []
    for name, agent in agents.items():
        agent, run_config = agent if isinstance(agent, tuple) else (agent, config)
        jobs += [(env_id, agent, _replace(run_config, progress=False), int(seed), name) for seed in seeds]
    results = [None] * len(jobs)
    started = time.perf_counter()
    workers = settings.workers() if workers is None else workers

    def report(done: int, item):
        index, name, record = item
        results[index] = (name, record)
        if progress:
            print(f"[{done}/{len(jobs)}] {name}, seed {record['seed']}: final mean return {record['eval_returns'][-1]:.1f} "
                  f"({record['wall_seconds']:.1f} s; {time.perf_counter() - started:.0f} s since the start)", flush=True)

    if workers <= 1:
        for done, job in enumerate(enumerate(jobs), 1):
            report(done, _train_job(job))
    else:
        with mp.get_context("spawn").Pool(workers) as pool:
            for done, item in enumerate(pool.imap_unordered(_train_job, enumerate(jobs), chunksize=1), 1):
                report(done, item)
    return records_by_name(results, agents)
