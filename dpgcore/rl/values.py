r"""Monte Carlo estimates of the true value, beside the critic's estimate.

From states drawn from the replay buffer, run the current deterministic policy
and sum discounted rewards for ``horizon`` steps (or until termination),
ignoring the training time limit: the critic bootstraps through truncation,
so it estimates this infinite-horizon discounted value. The tail left out
weighs at most :math:`\gamma^H r_{\max} / (1 - \gamma)`.

References:
  Fujimoto et al. (2018), section 4.1 and Figure 1 (the same measurement).
"""

from __future__ import annotations

import functools

import jax
import numpy as np

from dpgcore.rl.agent import AgentState
from dpgcore.rl.envs import make_env, observe, set_sim_state, sim_state
from dpgcore.rl.networks import actor_apply, actor_apply_numpy, critic_apply, host_params
from dpgcore.rl.replay import ReplayBuffer

__all__ = ["value_estimates", "monte_carlo_returns", "start_states"]


def monte_carlo_returns(env_id: str, actor_np, action_scale, action_offset, sim_states: np.ndarray, gamma: float, horizon: int = 500,
                        envs=None) -> np.ndarray:
    """Discounted returns of the deterministic policy from each simulator state, ``(len(sim_states),)``.

    ``envs``: optional environments to reuse, at least one per state (each is reset before it is
    put in its state, so reuse changes no number); without it, new ones are made and closed.
    """
    own = envs is None
    envs = [make_env(env_id) for _ in sim_states] if own else list(envs)[: len(sim_states)]
    if len(envs) < len(sim_states):
        raise ValueError(f"envs must hold at least one environment per state ({len(sim_states)}), got {len(envs)}")
    obs = []
    for env, s in zip(envs, sim_states):
        env.reset(seed=0)
        set_sim_state(env, s)
        obs.append(observe(env))
    obs = np.stack(obs)
    returns = np.zeros(len(envs))
    alive = np.ones(len(envs), bool)
    discount = 1.0
    for _ in range(horizon):
        actions = actor_apply_numpy(actor_np, obs, action_scale, action_offset)
        for i in np.flatnonzero(alive):
            o, r, terminated, _, _ = envs[i].unwrapped.step(actions[i])
            returns[i] += discount * r
            obs[i] = o
            alive[i] = not terminated
        discount *= gamma
        if not alive.any():
            break
    if own:
        for env in envs:
            env.close()
    return returns


def start_states(env_id: str, n_episodes: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``(first_obs (n, obs_dim) float32, sim_states (n, k))`` of episodes reset with seeds ``seed, seed + 1, ...``: the
    start states :func:`dpgcore.rl.evaluate` would use, for :func:`monte_carlo_returns` and the critic to be compared at."""
    env = make_env(env_id)
    obs, states = [], []
    for i in range(n_episodes):
        o, _ = env.reset(seed=seed + i)
        obs.append(np.asarray(o, np.float32))
        states.append(sim_state(env))
    env.close()
    return np.stack(obs), np.stack(states)


def value_estimates(env_id: str, state: AgentState, buffer: ReplayBuffer, n_states: int, gamma: float,
                    rng: np.random.Generator, horizon: int = 500, envs=None, policy_value=None) -> tuple[np.ndarray, np.ndarray]:
    """``(critic, monte_carlo)``: the critic's Q(s, mu(s)) and the Monte Carlo value at ``n_states`` replay states.

    ``envs``: optional ``n_states`` environments for the rollouts to reuse (see :func:`monte_carlo_returns`).
    ``policy_value``: ``(state, obs) -> Q(s, mu(s))`` (a learner's, such as D4PG's critic mean); None takes the first
    critic of a DDPG or TD3 agent.
    """
    if buffer.sim_state.shape[1] == 0:
        raise ValueError(f"{env_id}: the replay buffer holds no simulator states, so no Monte Carlo rollouts can start from them")
    idx = rng.integers(0, buffer.size, n_states)
    if policy_value is None:
        q = np.asarray(_policy_q(state.actor, state.critic, buffer.obs[idx], state.action_scale, state.action_offset))
    else:
        q = np.asarray(_learner_q(policy_value, state, buffer.obs[idx]))
    mc = monte_carlo_returns(env_id, host_params(state.actor), np.asarray(state.action_scale), np.asarray(state.action_offset),
                             buffer.sim_state[idx], gamma, horizon, envs=envs)
    return q, mc


@jax.jit
def _policy_q(actor, critic, obs, action_scale, action_offset):
    """The first critic's Q(s, mu(s)): one compiled call, not a compilation per operation."""
    return critic_apply(critic, obs, actor_apply(actor, obs, action_scale, action_offset))[0]


@functools.partial(jax.jit, static_argnums=0)
def _learner_q(policy_value, state, obs):
    return policy_value(state, obs)
