"""What a lab measures on a run's final agent and buffer, beside the learning curve: ``measure`` for :func:`dpgcore.rl.train_many`.

Each function takes a :class:`~dpgcore.rl.loop.TrainResult` and returns a dict of JSON-ready fields for the
run's record. They run in the process that trained the run, so the agent and the buffer never travel.
"""

from __future__ import annotations

import numpy as np

from dpgcore import _validate, constraints
from dpgcore.rl import d4pg, mimic
from dpgcore.rl.constraints_env import RADIUS2, SLAB
from dpgcore.rl.loop import TrainResult
from dpgcore.rl.networks import actor_apply, actor_apply_numpy, host_params
from dpgcore.rl.values import _rollout_seconds, monte_carlo_returns, start_states

__all__ = ["zero_gradient", "return_distribution"]


def zero_gradient(result, n_states: int = 2000) -> dict:
    """Notebook 10: for the final agent on ``n_states`` replay states (drawn with the run's seed),
    ``zero_gradient_fraction`` (the DPG through the projection layer is exactly zero,
    :func:`dpgcore.rl.mimic.zero_gradient_fraction`) and ``raw_outside_fraction`` (the raw actor output lies
    outside the Reacher set, so the projection is active)."""
    _check_result(result, ("seed", "agent_config"))
    n_states = _validate.count(n_states, "n_states", what="replay states to measure at")
    _validate.fits(float(min(n_states, result.buffer.size)) * result.buffer.obs.shape[1] * 4, "n_states", n_states,
                   "the sampled observations")
    if result.buffer.size == 0:
        raise ValueError("result's buffer is empty: the run stored no transitions to measure at")
    if result.buffer.action.shape[1] != 2:
        raise ValueError(f"result must be a run on Reacher's 2-d actions (ConstrainedReacher-v5): zero_gradient measures "
                         f"the Reacher set, got {result.buffer.action.shape[1]}-d actions")
    state, buffer = result.state, result.buffer
    rng = np.random.default_rng(result.record["seed"])
    obs = buffer.obs[rng.integers(0, buffer.size, min(n_states, buffer.size))]
    action_set = result.record["agent_config"]["action_set"]
    raw = np.asarray(actor_apply(state.actor, obs, state.action_scale, state.action_offset), np.float64)
    return {"zero_gradient_fraction": mimic.zero_gradient_fraction(state, obs, action_set),
            "raw_outside_fraction": float(np.mean(np.asarray(constraints.reacher_violation(raw, SLAB, RADIUS2)) > 0))}


def return_distribution(result, n_episodes: int = 10, seed: int = 123, horizon: int = 1000) -> dict:
    """Notebook 12: a D4PG agent's return distribution at the start states of ``n_episodes`` episodes (reset with
    seeds ``seed, seed + 1, ...``), beside the discounted returns its deterministic policy obtains from them.

    Returns the fields ``start_mc_returns`` (Monte Carlo, ``horizon`` steps: InvertedPendulum's time limit),
    ``start_critic_mean``, ``start_critic_std`` (per start state), ``start_critic_probs`` (the distribution averaged
    over the start states) and ``support``.
    """
    _check_result(result, ("env", "agent_config"))
    n_episodes = _validate.count(n_episodes, "n_episodes", what="start states")
    seed = _validate.seed(seed)
    horizon = _validate.count(horizon, "horizon", what="steps per Monte Carlo rollout")
    _validate.work(_rollout_seconds(n_episodes, horizon, True), "n_episodes * horizon", f"{n_episodes} * {horizon}",
                   "the Monte Carlo rollouts", "use fewer episodes or a shorter horizon")
    record, state = result.record, result.state
    config = d4pg.D4PGConfig(**record["agent_config"])
    first_obs, sims = start_states(record["env"], n_episodes, seed)
    actor_np = host_params(state.actor)
    scale, offset = np.asarray(state.action_scale), np.asarray(state.action_offset)
    mc = monte_carlo_returns(record["env"], actor_np, scale, offset, sims, config.gamma, horizon)
    probs = np.asarray(d4pg.critic_distribution(state, first_obs, actor_apply_numpy(actor_np, first_obs, scale, offset), config),
                       np.float64)
    z = np.asarray(config.support, np.float64)
    mean = probs @ z
    return {"start_mc_returns": mc.tolist(), "start_critic_mean": mean.tolist(),
            "start_critic_std": np.sqrt(np.maximum(probs @ z**2 - mean**2, 0.0)).tolist(),
            "start_critic_probs": probs.mean(0).tolist(), "support": z.tolist()}


def _check_result(result, fields: tuple) -> None:
    """A :class:`~dpgcore.rl.loop.TrainResult` whose record holds ``fields``."""
    _validate.instance(result, "result", TrainResult, "what rl.train returns; train_many passes it to a measure")
    missing = [f for f in fields if not isinstance(result.record, dict) or f not in result.record]
    if missing:
        raise ValueError(f"result.record must hold {', '.join(fields)} (a record from rl.train), missing {', '.join(missing)}")
