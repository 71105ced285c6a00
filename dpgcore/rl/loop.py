"""The training loop: one host loop for every learner (:mod:`dpgcore.rl.learner`), DDPG, TD3, D4PG and their switches.

Acting happens on the host (a numpy copy of the actor, refreshed after every
chunk of updates), in one environment or several in lockstep; learning happens in
chunks of ``chunk`` updates fused in one ``lax.scan``, with their batches sampled
at once by the learner. One gradient update per env step after the warm-up, as in
the TD3 paper. The sweep over runs and seeds is :mod:`dpgcore.rl.sweep`.
"""

from __future__ import annotations

import functools
import os
import time
from dataclasses import asdict, dataclass, fields, is_dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from dpgcore import _validate
from dpgcore.rl import compile_cache
from dpgcore.rl._doors import check_action_bounds, check_env_id
from dpgcore.rl._exploration import EXPLORATION, Exploration
from dpgcore.rl.envs import SOLVED_AT, make_env, sim_state, sim_state_dim
from dpgcore.rl.learner import Learner
from dpgcore.rl.networks import actor_apply_numpy, host_params
from dpgcore.rl.replay import ReplayBuffer, replay_add, replay_init
from dpgcore.rl.runtime import setup
from dpgcore.rl.values import value_estimates

__all__ = ["TrainConfig", "TrainResult", "train", "evaluate", "EXPLORATION"]

REPLAY_ACTIONS = ("executed", "sent")
# Environments a run keeps open from start to end: each evaluation episode and each Monte Carlo value state is one
# (a MuJoCo environment holds its model and data), so their numbers are limits, not only work
MAX_ENVS = 1000
# steps of one Monte Carlo rollout at most (the course's environments end theirs by 1000)
MAX_VALUE_HORIZON = 100_000
# float32 numbers a transition holds in the replay buffer at the least: observation, action, next observation, reward
# and the two flags (obs_dim, action_dim >= 1)
_MIN_FLOATS = 6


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
      replay_action: what replay stores as the action: ``"executed"``, the action the environment carried out
        (an environment that changes the agent's action, as ``ConstrainedReacher-v5``'s projection does, reports it
        in ``info["executed_action"]``; FWPO's authors store the projected action), or ``"sent"``, what the agent
        sent. Other environments execute what was sent, so the two are the same there.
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
    replay_action: str = "executed"

    def __post_init__(self):
        _validate.choice(self.replay_action, "replay_action", REPLAY_ACTIONS)
        _validate.choice(self.exploration, "exploration", EXPLORATION)
        counts = {"total_steps": "environment steps", "chunk": "updates fused per call", "eval_every": "env steps between evaluations"}
        for name, what in counts.items():
            object.__setattr__(self, name, _validate.count(getattr(self, name), name, what=what))
        object.__setattr__(self, "eval_episodes", _validate.integer(self.eval_episodes, "eval_episodes", 1, MAX_ENVS))
        object.__setattr__(self, "warmup_steps", _validate.count(self.warmup_steps, "warmup_steps", 0, what="random actions first"))
        object.__setattr__(self, "value_states", _validate.integer(self.value_states, "value_states", 0, MAX_ENVS))
        object.__setattr__(self, "value_horizon", _validate.integer(self.value_horizon, "value_horizon", 1, MAX_VALUE_HORIZON))
        if self.buffer_size is not None:
            object.__setattr__(self, "buffer_size", _validate.count(self.buffer_size, "buffer_size", what="replay capacity"))
        # priced before anything is made (exactly, with the environment's sizes, in train): the replay buffer, which
        # holds every transition when buffer_size is None, and one chunk's batches
        name = "total_steps" if self.buffer_size is None else "buffer_size"
        _validate.fits(_MIN_FLOATS * float(self.buffer_size or self.total_steps), name, getattr(self, name),
                       f"the replay buffer (at least {_MIN_FLOATS} float32 per transition)", itemsize=4)
        _validate.fits(_MIN_FLOATS * float(self.chunk), "chunk", self.chunk,
                       f"one chunk's batches (at least {_MIN_FLOATS} float32 per update)", itemsize=4)
        _validate.real(self.exploration_sigma, "exploration_sigma", low=0.0, what="noise scale")
        if self.solve_threshold is not None:
            _validate.real(self.solve_threshold, "solve_threshold", what="return or None")
        object.__setattr__(self, "stop_at_threshold", _validate.boolean(self.stop_at_threshold, "stop_at_threshold"))
        object.__setattr__(self, "progress", _validate.boolean(self.progress, "progress"))


class TrainResult(NamedTuple):
    record: dict  # JSON-ready: algo, env, seed, steps, eval_returns, wall_seconds, env_steps_per_second, ...
    state: object  # the learner's agent state (an AgentState for DDPG, TD3 and D4PG)
    buffer: ReplayBuffer


def evaluate(env_id: str, actor, action_scale, action_offset, n_episodes: int = 10, seed: int = 0, envs=None) -> np.ndarray:
    """Returns of ``n_episodes`` deterministic episodes, run in lockstep with one batched actor call per step.

    Args:
      actor: numpy actor parameters (:func:`host_params`).
      envs: optional list of ``n_episodes`` environments to reuse.

    Raises:
      ValueError: naming the argument: an unknown environment, an actor whose sizes are not the environment's,
      scales that are not finite ``(action_dim,)`` arrays (``action_scale > 0``), ``n_episodes`` not in 1 to
      :data:`MAX_ENVS`, a bad seed, or ``envs`` not a list of ``n_episodes`` environments.
    """
    check_env_id(env_id)
    n_episodes = _validate.integer(n_episodes, "n_episodes", 1, MAX_ENVS)
    _validate.seed(seed, "seed")
    if not (isinstance(actor, (list, tuple)) and actor and all(isinstance(layer, (list, tuple)) and len(layer) == 2
                                                                for layer in actor)):
        raise ValueError(f"actor must be an actor's parameters [(W, b), ...], for example "
                         f"rl.networks.host_params(state.actor), got {_validate.show(actor)}")
    actor = host_params(actor)
    obs_dim, action_dim = int(np.shape(actor[0][0])[0]), int(np.shape(actor[-1][0])[-1])
    action_scale = _validate.array(action_scale, "action_scale", shape=(action_dim,), shape_text="(action_dim,)")
    action_offset = _validate.array(action_offset, "action_offset", shape=(action_dim,), shape_text="(action_dim,)")
    if not np.all(action_scale > 0):
        raise ValueError(f"action_scale must be positive (half the action range), got {action_scale}")
    action_scale, action_offset = action_scale.astype(np.float32), action_offset.astype(np.float32)
    if envs is not None and (not isinstance(envs, (list, tuple)) or len(envs) != n_episodes):
        raise ValueError(f"envs must be a list of n_episodes = {n_episodes} environments, got {_validate.show(envs)}")
    envs = envs or [make_env(env_id) for _ in range(n_episodes)]
    space = envs[0].observation_space.shape, envs[0].action_space.shape
    if space != ((obs_dim,), (action_dim,)):
        raise ValueError(f"actor maps {obs_dim}-d observations to {action_dim}-d actions, but {env_id} has observations of "
                         f"shape {space[0]} and actions of shape {space[1]}")
    return _evaluate(envs, actor, action_scale, action_offset, n_episodes, seed)


def _evaluate(envs, actor, action_scale, action_offset, n_episodes: int, seed: int) -> np.ndarray:
    """:func:`evaluate` without the door: the loop's evaluations, with its own environments."""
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


def train(env_id: str, agent_config, config: TrainConfig = TrainConfig(), seed: int = 0, algo: str = "",
          obs_wrapper=None) -> TrainResult:
    """Train one agent of any algorithm; returns the run's record, the final agent state and the replay buffer.

    ``agent_config`` is a config with a ``learner(capacity)`` method (:func:`dpgcore.rl.ddpg_config`,
    :func:`dpgcore.rl.td3_config`, :func:`dpgcore.rl.d4pg.d4pg_config`, ...): the
    :class:`dpgcore.rl.learner.Learner` it builds says how to initialise, update and sample; this loop acts,
    stores, evaluates and records, the same for every algorithm. ``config.total_steps`` counts env steps over
    all of the learner's lockstep environments; one gradient update per env step after ``warmup_steps``, in
    fused chunks of ``chunk`` updates.

    The record holds ``algo, env, seed, steps, eval_returns, eval_return_std,
    wall_seconds, train_seconds, env_steps_per_second, n_updates, n_actors`` and the configs;
    the time to solve: ``solve_threshold``, ``steps_to_solve``, ``seconds_to_solve``
    (from the start of this call), ``process_seconds_to_solve`` (from the start of the
    process) and ``process_cpu_seconds_to_solve`` (CPU time of the process by then), each
    None when no evaluation reached the threshold; the compilation
    figures ``n_compilations``, ``n_cache_hits``, ``compile_seconds`` (see
    :mod:`dpgcore.rl.compile_cache`); with ``config.value_states``, ``q_estimates``
    and ``mc_returns``; the learner's recorded metrics (D4PG: ``clipped_mass``); and ``obs``, the
    observation's name ("state", or ``str(obs_wrapper)``).
    ``obs_wrapper``, if given, maps each new environment to a wrapped one (the agent then sees its
    observations), for example :class:`dpgcore.rl.pixel_envs.ObservationSpec`.

    Raises:
      ValueError: naming the argument, before anything is made: an environment the course does not know, a config
        without ``learner``, ``config`` not a :class:`TrainConfig`, a bad seed, ``algo`` not a string, ``obs_wrapper``
        not callable, or a replay buffer or chunk past the memory budget (priced with the environment's sizes).
      FloatingPointError: a loss became NaN or infinite (the message names the step and the loss).
    """
    start = time.perf_counter()
    check_env_id(env_id)
    if not callable(getattr(agent_config, "learner", None)):
        raise ValueError(f"agent_config must be an algorithm's config with a learner(capacity) method, such as rl.ddpg_config(); "
                         f"got {_validate.show(agent_config)}")
    _validate.instance(config, "config", TrainConfig, how="rl.TrainConfig(total_steps=...)")
    seed = _validate.seed(seed, "seed")
    _validate.string(algo, "algo", what="the record's name of the algorithm; empty: the learner's")
    if obs_wrapper is not None:
        _validate.callable_(obs_wrapper, "obs_wrapper", "env -> wrapped env, such as rl.pixel_envs.ObservationSpec")
        if config.value_states:
            raise ValueError("value_states needs the state observation; set it to 0 when training with obs_wrapper")
    setup()  # once per process: the compilation cache and its counts, XLA's threads (dpgcore.rl.runtime)
    process_age = _process_age()
    compiled = compile_cache.compile_stats()
    learner = agent_config.learner(config.buffer_size or config.total_steps)
    K = learner.n_envs
    envs = [make_env(env_id) for _ in range(K)]
    eval_envs = [make_env(env_id) for _ in range(config.eval_episodes)]
    if obs_wrapper is not None:  # env -> wrapped env, e.g. dpgcore.rl.pixel_envs.ObservationSpec: pixels or their encoding
        envs, eval_envs = [obs_wrapper(e) for e in envs], [obs_wrapper(e) for e in eval_envs]
    value_envs = [make_env(env_id) for _ in range(config.value_states)]  # Monte Carlo rollouts: made once, not per evaluation
    env = envs[0]
    obs_dim, action_dim = env.observation_space.shape[0], env.action_space.shape[0]
    low, high = env.action_space.low.astype(np.float32), env.action_space.high.astype(np.float32)
    check_action_bounds(low, high, action_dim)
    scale, offset = (high - low) / 2, (high + low) / 2  # float32, as the agent holds them
    if K == 1:  # reset first: a simulator's state (Pendulum's) exists only once the environment has been reset
        obs, _ = env.reset(seed=seed)
    else:
        obs = np.stack([np.asarray(e.reset(seed=seed + 1000 * k)[0], np.float32) for k, e in enumerate(envs)])
    # the replay buffer and a chunk's batches, priced with the environment's sizes before either is made
    per_transition = 2 * obs_dim + action_dim + 3 + 2 * sim_state_dim(env)
    _validate.fits(float(learner.capacity) * per_transition, "total_steps" if config.buffer_size is None else "buffer_size",
                   learner.capacity, f"the replay buffer ({per_transition} float32 per transition of {env_id})", itemsize=4)
    batch_size = getattr(agent_config, "batch_size", 1)
    _validate.fits(float(config.chunk) * batch_size * per_transition, "chunk", config.chunk,
                   f"one chunk's batches ({config.chunk} updates of {batch_size} transitions)", itemsize=4)
    state, key, k_noise = _start(seed, obs_dim, action_dim, scale, offset, learner)
    buffer = replay_init(learner.capacity, obs_dim, action_dim, sim_state_dim(env))
    sampler = learner.sampler_init(learner.capacity)
    rng = np.random.default_rng(seed)
    # diagnostics (Monte Carlo value estimates) draw from a stream of their own: switching them on
    # or off leaves the training stream, and so the learning curve, unchanged
    diagnostics_rng = np.random.default_rng([seed, 1])
    explore = Exploration(config.exploration, config.exploration_sigma, action_dim, rng, k_noise, K)
    actor_np = jax.device_get(state.actor)
    threshold = SOLVED_AT.get(env_id) if config.solve_threshold is None else float(config.solve_threshold)

    record = {"algo": algo or learner.name, "env": env_id, "seed": seed,
              "steps": [], "eval_returns": [], "eval_return_std": [],
              "solve_threshold": threshold, "steps_to_solve": None, "seconds_to_solve": None, "process_seconds_to_solve": None,
              "process_cpu_seconds_to_solve": None, "n_actors": K,
              "agent_config": _config_record(agent_config), "train_config": asdict(config)}
    record["obs"] = "state" if obs_wrapper is None else str(obs_wrapper)
    record.update({name: [] for name in learner.record_metrics})
    chunk_means = {name: float("nan") for name in learner.record_metrics}  # of the last chunk brought to the host
    if config.value_states:
        record["q_estimates"], record["mc_returns"] = [], []
    # bring a chunk's results to the host before the next is sampled when they change the sampling (priorities) or
    # the exploration (parameter noise adapts to the newest actor); otherwise after, so XLA computes while the host acts
    collect_first = bool(learner.host_metrics) or explore.kind == "param"

    def collect(pending):
        nonlocal sampler
        actor, host = _collect(pending)
        sampler = learner.write_back(sampler, pending.ticket, host)
        chunk_means.update({name: float(np.mean(host[name])) for name in learner.record_metrics})
        return actor

    eval_seconds, n_updates, pending, step = 0.0, 0, None, 0
    next_update, next_eval = config.warmup_steps + config.chunk, config.eval_every
    explore.reset(state.actor)
    executed = config.replay_action == "executed"
    bar = tqdm(total=config.total_steps, disable=not config.progress, desc=f"{record['algo']} {env_id} seed {seed}", leave=False)
    while step < config.total_steps:
        if step < config.warmup_steps:
            action = rng.uniform(low, high, size=None if K == 1 else (K, action_dim)).astype(np.float32)
        else:
            action = np.clip(explore.act(actor_np, np.asarray(obs, np.float32), scale, offset), low, high)
        if K == 1:
            here = sim_state(env)
            next_obs, reward, terminated, truncated, info = env.step(action)
            stored = info.get("executed_action", action) if executed else action
            buffer = replay_add(buffer, obs, stored, reward, next_obs, terminated, truncated, here)
            obs = next_obs
            if terminated or truncated:
                obs, _ = env.reset()
                explore.reset(state.actor)
        else:
            for k, e in enumerate(envs):
                here = sim_state(e)
                next_obs, reward, terminated, truncated, info = e.step(action[k])
                stored = info.get("executed_action", action[k]) if executed else action[k]
                buffer = replay_add(buffer, obs[k], stored, reward, next_obs, terminated, truncated, here)
                obs[k] = next_obs
                if terminated or truncated:
                    obs[k] = e.reset()[0]
                    explore.reset(state.actor, k)
        step += K

        if step >= next_update:
            # Dispatch this chunk, then collect the previous one: XLA computes on one core while the next `chunk`
            # env steps run here, acting with parameters one chunk old, and finds the next chunk queued when it
            # finishes one. Parameter noise adapts to the newest actor first (it also draws from `rng`).
            next_update += config.chunk
            if pending is not None and collect_first:
                actor_np, pending = collect(pending), None
                explore.adapt(actor_np, buffer, scale, offset)
            sampler, batches, ticket = learner.sample(sampler, buffer, rng, config.chunk, step, config.total_steps)
            # numpy batches go to the device inside the call: no eager conversion to compile or dispatch
            state, metrics, key, finite = _learn_chunk(state, batches, key, learner)
            if pending is not None:
                actor_np = collect(pending)
            pending = _Pending(state, metrics, finite, step, ticket, learner.host_metrics)
            n_updates += config.chunk
            bar.update(config.chunk)

        if step >= next_eval or step >= config.total_steps:
            while next_eval <= step:
                next_eval += config.eval_every
            if pending is not None:
                actor_np, pending = collect(pending), None
            t0 = time.perf_counter()
            returns = _evaluate(eval_envs, actor_np, scale, offset, config.eval_episodes, 10_000 * (seed + 1) + step)
            record["steps"].append(step)
            record["eval_returns"].append(float(returns.mean()))
            record["eval_return_std"].append(float(returns.std()))
            for name in learner.record_metrics:
                record[name].append(chunk_means[name])
            if config.value_states:
                q_hat, mc = value_estimates(env_id, state, buffer, config.value_states, agent_config.gamma, diagnostics_rng,
                                            horizon=config.value_horizon, envs=value_envs, policy_value=learner.policy_value)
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
    for e in envs + eval_envs + value_envs:
        e.close()
    return TrainResult(record, state, buffer)


class _Pending(NamedTuple):
    """A dispatched chunk of updates, not yet brought to the host."""

    state: object
    metrics: dict
    finite: jax.Array
    step: int
    ticket: object  # what the learner's sample returned for write_back (the sampled slots), or None
    host_metrics: tuple


@functools.partial(jax.jit, static_argnums=(1, 2, 5))
def _start(seed, obs_dim: int, action_dim: int, action_scale, action_offset, learner: Learner):
    """The run's key, the agent and the exploration key, in one compiled call."""
    key = jax.random.key(seed)
    key, k_init, k_noise = jax.random.split(key, 3)
    return learner.init(k_init, obs_dim, action_dim, action_scale, action_offset), key, k_noise


@functools.partial(jax.jit, static_argnums=3)
def _learn_chunk(state, batches, key, learner: Learner):
    """Split the run's key and make ``len(batches.reward)`` updates; also says whether both losses stayed finite."""
    key, k = jax.random.split(key)
    state, metrics = learner.update_many(state, batches, k)
    finite = jnp.stack([jnp.all(jnp.isfinite(metrics["critic_loss"])), jnp.all(jnp.isfinite(metrics["actor_loss"]))])
    return state, metrics, key, finite


def _config_record(agent_config) -> dict:
    """An algorithm's config as the record keeps it, JSON-ready: its fields by name (a record inside it, such as
    :class:`dpgcore.rl.mimic.ActorUpdate`, as a dict of its own), and a function (a piece of
    :class:`dpgcore.rl.agent.AgentCode`) as its module and qualified name, so the record says whose code trained."""

    def plain(value):
        if isinstance(value, tuple) and hasattr(value, "_fields"):  # a NamedTuple: AgentCode
            return {name: plain(v) for name, v in zip(value._fields, value)}
        if is_dataclass(value) and not isinstance(value, type):  # a frozen record: ActorUpdate
            return {f.name: plain(getattr(value, f.name)) for f in fields(value)}
        if isinstance(value, tuple):
            return tuple(plain(v) for v in value)
        if callable(value):
            return f"{getattr(value, '__module__', None)}.{getattr(value, '__qualname__', type(value).__name__)}"
        return value

    return {f.name: plain(getattr(agent_config, f.name)) for f in fields(agent_config)}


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


def _collect(pending: _Pending):
    """Wait for a dispatched chunk of updates; check its losses; return the actor and the learner's host metrics
    (one transfer)."""
    actor, finite, host = jax.device_get((pending.state.actor, pending.finite, {m: pending.metrics[m] for m in pending.host_metrics}))
    if not finite.all():
        _check_finite(jax.device_get(pending.metrics), pending.step)
    return actor, host


def _check_finite(metrics: dict, step: int) -> None:
    for name in ("critic_loss", "actor_loss"):
        values = np.asarray(metrics[name])
        if not np.all(np.isfinite(values)):
            raise FloatingPointError(
                f"{name.replace('_', ' ')} became {values[~np.isfinite(values)][0]} at env step {step}; "
                "lower the learning rate, or check the rewards and observations for NaN"
            )
