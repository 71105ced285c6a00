"""The Reacher lab of notebook 10: train agents on ``ConstrainedReacher-v5`` and measure their zero gradient.

Kept apart from :mod:`dpgcore.rl.constraints_env` (which :mod:`dpgcore.rl.envs` imports to register the
environment) so that the environments do not import the training loop.
"""

from __future__ import annotations

import numpy as np

from dpgcore import constraints
from dpgcore.rl.constraints_env import RADIUS2, SLAB

__all__ = ["train_with_zero_gradient"]


def _constrained_job(job):
    from dpgcore.rl import mimic
    from dpgcore.rl.loop import train

    env_id, agent_config, config, seed, name, n_states = job
    result = train(env_id, agent_config, config, seed=seed, algo=name)
    buffer = result.buffer
    rng = np.random.default_rng(seed)
    obs = buffer.obs[rng.integers(0, buffer.size, min(n_states, buffer.size))]
    record = dict(result.record)
    record["zero_gradient_fraction"] = mimic.zero_gradient_fraction(result.state, obs, agent_config.action_set)
    from dpgcore.rl.networks import actor_apply

    raw = np.asarray(actor_apply(result.state.actor, obs, result.state.action_scale, result.state.action_offset), np.float64)
    record["raw_outside_fraction"] = float(np.mean(np.asarray(constraints.reacher_violation(raw, SLAB, RADIUS2)) > 0))
    return name, record


def train_with_zero_gradient(env_id: str, agents: dict, config, seeds, workers: int | None = None, n_states: int = 2000) -> dict:
    """Like :func:`dpgcore.rl.train_many`, and each record also holds, for its final agent on ``n_states``
    replay states: ``zero_gradient_fraction`` (the DPG through the projection layer is exactly zero) and
    ``raw_outside_fraction`` (the raw actor output is outside the set, so the projection is active).
    """
    from dataclasses import replace as _replace

    from dpgcore.rl.loop import map_in_processes, records_by_name

    jobs = [(env_id, agent, _replace(config, progress=False), int(seed), name, n_states) for name, agent in agents.items() for seed in seeds]
    return records_by_name(map_in_processes(_constrained_job, jobs, workers), agents)
