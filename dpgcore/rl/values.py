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

import gymnasium as gym
import jax
import numpy as np

from dpgcore import _validate
from dpgcore.rl.agent import AgentState
from dpgcore.rl.envs import make_env, observe, set_sim_state, sim_state, sim_state_dim
from dpgcore.rl.networks import _check_box, _check_params, actor_apply, actor_apply_numpy, critic_apply, host_params
from dpgcore.rl.replay import ReplayBuffer

# What the rollouts are priced at (measured on the course's 2-core machine, with margin): making one environment, and
# one step of one environment with its share of the batched actor call.
_MAKE_ENV_SECONDS = 2e-3
_STEP_SECONDS = 3e-5

__all__ = ["value_estimates", "monte_carlo_returns", "start_states"]


def monte_carlo_returns(env_id: str, actor_np, action_scale, action_offset, sim_states: np.ndarray, gamma: float, horizon: int = 500,
                        envs=None) -> np.ndarray:
    """Discounted returns of the deterministic policy from each simulator state, ``(len(sim_states),)``.

    ``envs``: optional environments to reuse, at least one per state (each is reset before it is
    put in its state, so reuse changes no number); without it, new ones are made and closed.

    Raises:
      ValueError: an unknown ``env_id``, actor parameters or action box that do not fit, ``sim_states`` not
        ``(n, sim_state_dim)`` and finite, ``gamma`` outside [0, 1], ``horizon`` not an integer >= 1, ``envs`` not
        environments, or rollouts estimated past :data:`dpgcore._validate.WORK_BUDGET_SECONDS`.
    """
    sim_states, own = _check_rollouts(env_id, actor_np, action_scale, action_offset, sim_states, gamma, horizon, envs)
    envs = [make_env(env_id) for _ in sim_states] if own else list(envs)[: len(sim_states)]
    if len(envs) < len(sim_states):
        raise ValueError(f"envs must hold at least one environment per state ({len(sim_states)}), got {len(envs)}")
    obs = []
    for env, s in zip(envs, sim_states):
        env.reset(seed=0)
        if len(s) != sim_state_dim(env):
            raise ValueError(f"sim_states must have shape (n, sim_state_dim) = ({len(sim_states)}, {sim_state_dim(env)}) "
                             f"for {env_id}, got {sim_states.shape}")
        set_sim_state(env, s)
        obs.append(observe(env))
    obs = np.stack(obs)
    if not np.isfinite(obs).all():
        bad = int(np.flatnonzero(~np.isfinite(obs).all(axis=1))[0])
        raise ValueError(f"sim_states[{bad}] puts {env_id}'s simulator where its observation is not finite: not a state "
                         "the simulator can reach")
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
    _validate.string(env_id, "env_id", empty=False, what="a Gymnasium environment id")
    n_episodes = _validate.count(n_episodes, "n_episodes", what="start states")
    seed = _validate.seed(seed)
    _validate.integer(seed + n_episodes - 1, "seed + n_episodes - 1", 0, 2**63 - 1)
    _validate.work(_MAKE_ENV_SECONDS + n_episodes * 10 * _STEP_SECONDS, "n_episodes", n_episodes, "resetting the episodes")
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

    Raises:
      ValueError: an argument of the wrong type or range (see :func:`monte_carlo_returns`), a buffer that is empty or
        holds no simulator states, or rollouts estimated past :data:`dpgcore._validate.WORK_BUDGET_SECONDS`.
    """
    _validate.string(env_id, "env_id", empty=False, what="a Gymnasium environment id")
    for field in ("actor", "action_scale", "action_offset") + (("critic",) if policy_value is None else ()):
        if not hasattr(state, field):
            raise ValueError(f"state must be an agent's state (from agent_init or a learner's init) with {field}, got "
                             f"{_validate.show(state)}")
    _validate.instance(buffer, "buffer", ReplayBuffer, "from replay_init, or a TrainResult's buffer")
    n_states = _validate.count(n_states, "n_states", what="replay states to roll out from")
    gamma = _validate.probability(gamma, "gamma", what="the discount")
    _validate.instance(rng, "rng", np.random.Generator, "numpy.random.default_rng(seed)")
    horizon = _validate.count(horizon, "horizon", what="steps per rollout")
    if policy_value is not None:
        _validate.callable_(policy_value, "policy_value", "(state, obs) -> Q(s, mu(s))")
    _check_envs(envs, n_states)
    _validate.work(_rollout_seconds(n_states, horizon, envs is None), "n_states * horizon", f"{n_states} * {horizon}",
                   "the Monte Carlo rollouts", "use fewer states or a shorter horizon")
    if buffer.size == 0:
        raise ValueError("buffer is empty: value estimates start from replay states; add transitions first")
    if buffer.sim_state.shape[1] == 0:
        raise ValueError(f"{env_id}: the replay buffer holds no simulator states, so no Monte Carlo rollouts can start from them")
    width = _check_params(state.actor, "state.actor")[0]
    if buffer.obs.shape[1] != width:
        raise ValueError(f"buffer holds {buffer.obs.shape[1]}-d observations, but state's actor takes {width}-d ones: "
                         "pass the buffer and the state of one run")
    idx = rng.integers(0, buffer.size, n_states)
    if policy_value is None:
        q = np.asarray(_policy_q(state.actor, state.critic, buffer.obs[idx], state.action_scale, state.action_offset))
    else:
        q = np.asarray(_learner_q(policy_value, state, buffer.obs[idx]))
    mc = monte_carlo_returns(env_id, host_params(state.actor), np.asarray(state.action_scale), np.asarray(state.action_offset),
                             buffer.sim_state[idx], gamma, horizon, envs=envs)
    return q, mc


def _check_rollouts(env_id, actor_np, action_scale, action_offset, sim_states, gamma, horizon, envs):
    """:func:`monte_carlo_returns`' door: ``(sim_states as float64, whether it makes its own environments)``."""
    _validate.string(env_id, "env_id", empty=False, what="a Gymnasium environment id")
    sizes = _check_params(actor_np, "actor_np")
    _check_box(action_scale, action_offset, sizes[-1])
    sim_states = _validate.array(sim_states, "sim_states", ndim=2, shape_text="(n, sim_state_dim)")
    if not len(sim_states):
        raise ValueError("sim_states must hold at least one state to roll out from, got shape "
                         f"{sim_states.shape}")
    _validate.probability(gamma, "gamma", what="the discount")
    horizon = _validate.count(horizon, "horizon", what="steps per rollout")
    _check_envs(envs, len(sim_states))
    _validate.work(_rollout_seconds(len(sim_states), horizon, envs is None), "sim_states and horizon",
                   f"({len(sim_states)} states, {horizon} steps)", "the Monte Carlo rollouts",
                   "use fewer states or a shorter horizon")
    return sim_states, envs is None


def _check_envs(envs, n: int) -> None:
    if envs is None:
        return
    if not isinstance(envs, (list, tuple)) or not all(isinstance(e, gym.Env) for e in envs):
        raise ValueError(f"envs must be a list of environments (from make_env), at least one per state, or None, got "
                         f"{_validate.show(envs)}")


def _rollout_seconds(n: int, horizon: int, make: bool) -> float:
    return n * (_MAKE_ENV_SECONDS if make else 0.0) + float(n) * horizon * _STEP_SECONDS


@jax.jit
def _policy_q(actor, critic, obs, action_scale, action_offset):
    """The first critic's Q(s, mu(s)): one compiled call, not a compilation per operation."""
    return critic_apply(critic, obs, actor_apply(actor, obs, action_scale, action_offset))[0]


@functools.partial(jax.jit, static_argnums=0)
def _learner_q(policy_value, state, obs):
    return policy_value(state, obs)
