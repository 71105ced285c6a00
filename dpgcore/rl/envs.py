"""The course's environments: Gymnasium's MuJoCo pendulums and classic Pendulum.

Besides making an environment with a clear error for an unknown id or a
discrete action space, this module reads and writes the simulator state, so a
Monte Carlo rollout can start from a state stored in the replay buffer.

MuJoCo's Python bindings install a profiling timer (``mjcb_time``) that MuJoCo's C
library leaves unset: every stage of every step then reads the clock, which on this
machine made InvertedPendulum's step 17 us instead of 11 and InvertedDoublePendulum's
36 instead of 26. The timer only fills ``data.timer``, so :func:`make_env` puts
MuJoCo's own defaults back (``mujoco.mj_resetCallbacks``) once, unless a callback was
set from Python: the physics is bit for bit the same (a test), ``data.timer`` stays 0.
"""

from __future__ import annotations

import functools

import gymnasium as gym
import numpy as np

from dpgcore import _validate

__all__ = ["SUPPORTED_ENVS", "SOLVED_AT", "make_env", "sim_state", "set_sim_state", "observe"]

SUPPORTED_ENVS = ("InvertedPendulum-v5", "InvertedDoublePendulum-v5", "Pendulum-v1", "Reacher-v5", "ConstrainedReacher-v5")

from dpgcore.rl import constraints_env  # noqa: E402,F401  (registers ConstrainedReacher-v5: Reacher-v5, actions projected)

# The mean deterministic return at which a run counts as solved: InvertedPendulum's maximum (1000 steps
# balanced), Gymnasium's reward threshold for InvertedDoublePendulum, and for Pendulum (Gymnasium sets none)
# a swing-up that then stays upright.
SOLVED_AT = {"InvertedPendulum-v5": 1000.0, "InvertedDoublePendulum-v5": 9100.0, "Pendulum-v1": -200.0}


def make_env(env_id: str, **kwargs) -> gym.Env:
    """``gymnasium.make(env_id)`` for an environment with a continuous (Box) action space.

    Raises:
      ValueError: for an id Gymnasium does not know (naming the supported ones)
        or an environment whose actions are not a Box.
    """
    _validate.string(env_id, "env_id", empty=False, what="a Gymnasium environment id")
    if env_id not in gym.registry:
        raise ValueError(f"unknown environment {env_id!r}; the course supports {', '.join(SUPPORTED_ENVS)} "
                         "(env_id must be an id Gymnasium has registered)")
    env = gym.make(env_id, **kwargs)
    if hasattr(env.unwrapped, "model"):
        _drop_profiling_timer()
    if not isinstance(env.action_space, gym.spaces.Box):
        env.close()
        raise ValueError(
            f"{env_id} has a {type(env.action_space).__name__} action space; DPG methods need continuous (Box) actions, "
            f"for example {SUPPORTED_ENVS[0]}"
        )
    return env


@functools.cache
def _drop_profiling_timer() -> None:
    """Once per process: MuJoCo's default callbacks (no timer) in place of the bindings', if none was set from Python.

    ``functools.cache`` makes it once: the module's globals are never rebound after import (the grading guard
    reads a rebound ``dpgcore`` attribute as tampering; docs/architecture.md, "Library state").
    """
    import mujoco

    getters = [getattr(mujoco, name) for name in dir(mujoco) if name.startswith("get_mjcb_")]
    if all(get() is None for get in getters):  # resetting would also drop a callback someone set on purpose
        mujoco.mj_resetCallbacks()


def sim_state(env: gym.Env) -> np.ndarray | None:
    """The full simulator state (qpos, qvel for MuJoCo; (theta, theta_dot) for Pendulum), or None if unknown."""
    base = _env(env).unwrapped
    if hasattr(base, "data") and hasattr(base.data, "qpos"):
        return np.concatenate([base.data.qpos, base.data.qvel]).copy()
    if getattr(base, "state", None) is not None:
        return np.asarray(base.state, dtype=np.float64).copy()
    return None


def sim_state_dim(env: gym.Env) -> int:
    state = sim_state(env)
    return 0 if state is None else len(state)


def set_sim_state(env: gym.Env, state: np.ndarray) -> None:
    """Put the simulator in ``state`` (as returned by :func:`sim_state`).

    Raises:
      ValueError: ``env`` not a Gymnasium environment, or ``state`` not a finite array of the simulator's state size.
    """
    base = _env(env).unwrapped
    if hasattr(base, "data") and hasattr(base.data, "qpos"):
        nq, nv = base.model.nq, base.model.nv
        state = _validate.array(state, "state", shape=(nq + nv,), shape_text="(nq + nv,), qpos then qvel")
        base.set_state(state[:nq], state[nq:])
    elif hasattr(base, "state"):
        size = None if getattr(base, "state", None) is None else np.shape(base.state)
        state = _validate.array(state, "state", shape=size, ndim=1, shape_text="the state sim_state returns")
        base.state = state.copy()
    else:
        raise ValueError(f"{env.spec.id if env.spec else env}: cannot set the simulator state")


def observe(env: gym.Env) -> np.ndarray:
    """The observation of the current simulator state."""
    base = _env(env).unwrapped
    if not hasattr(base, "_get_obs"):
        raise ValueError(f"env must compute its observation from its simulator state (a MuJoCo or Pendulum environment), "
                         f"got {_validate.show(env)}")
    return np.asarray(base._get_obs(), dtype=np.float32)


def _env(env) -> gym.Env:
    return _validate.instance(env, "env", gym.Env, "from make_env")
