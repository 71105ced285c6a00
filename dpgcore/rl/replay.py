"""A replay buffer on the host, sized to the run, float32.

It stores ``terminated`` and ``truncated`` apart: a transition that ended by a
time limit still bootstraps from its next state; only a termination does not.
The arrays are written in place (a copy per transition would cost more than
the update); the counters come back in a new NamedTuple from every ``add``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from dpgcore import _validate

__all__ = ["Batch", "ReplayBuffer", "replay_init", "replay_add", "replay_sample"]


class Batch(NamedTuple):
    obs: np.ndarray  # (..., obs_dim)
    action: np.ndarray  # (..., action_dim)
    reward: np.ndarray  # (...,)
    next_obs: np.ndarray  # (..., obs_dim)
    terminated: np.ndarray  # (...,) 1.0 where the episode ended in a terminal state: no bootstrap


class ReplayBuffer(NamedTuple):
    obs: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    next_obs: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    sim_state: np.ndarray  # (capacity, k): the simulator state at obs, for Monte Carlo value estimates
    size: int
    pointer: int


def replay_init(capacity: int, obs_dim: int, action_dim: int, sim_state_dim: int = 0) -> ReplayBuffer:
    """An empty buffer of ``capacity`` transitions of ``(obs_dim,)`` observations and ``(action_dim,)`` actions, float32.

    ``sim_state_dim``: the size of the simulator state kept beside each observation (0: none kept).

    Raises:
      ValueError: a size that is not a positive integer (``sim_state_dim``: non-negative), or a buffer larger than
        :data:`dpgcore._validate.MEMORY_BUDGET_BYTES`.
    """
    capacity = _validate.count(capacity, "capacity", what="transitions the buffer holds")
    obs_dim = _validate.count(obs_dim, "obs_dim")
    action_dim = _validate.count(action_dim, "action_dim")
    sim_state_dim = _validate.count(sim_state_dim, "sim_state_dim", minimum=0)
    # refuse a buffer that cannot fit before numpy tries: TrainConfig's buffer_size (or total_steps) sets it
    sizes = {"capacity": capacity, "obs_dim": obs_dim, "action_dim": action_dim, "sim_state_dim": sim_state_dim}
    largest = max(sizes, key=sizes.get)
    what = ("the replay buffer (buffer_size, or total_steps when it is None)" if largest == "capacity"
            else f"a replay buffer of {capacity} transitions")
    _validate.fits(float(capacity) * (2 * obs_dim + action_dim + 3 + 2 * sim_state_dim), largest, sizes[largest], what,
                   itemsize=4)
    f32 = np.float32
    return ReplayBuffer(
        np.zeros((capacity, obs_dim), f32), np.zeros((capacity, action_dim), f32), np.zeros(capacity, f32),
        np.zeros((capacity, obs_dim), f32), np.zeros(capacity, f32), np.zeros(capacity, f32),
        np.zeros((capacity, sim_state_dim), np.float64), 0, 0,
    )


def replay_add(buf: ReplayBuffer, obs, action, reward, next_obs, terminated, truncated, sim_state=None) -> ReplayBuffer:
    """Write one transition at the pointer (overwriting the oldest when full); returns the new counters.

    Args:
      buf: the buffer (:func:`replay_init`).
      obs, next_obs: ``(obs_dim,)``; action: ``(action_dim,)``; reward: a number; all finite in float32.
      terminated, truncated: True or False.
      sim_state: ``(sim_state_dim,)``, the simulator state at ``obs``; None when the buffer keeps none.

    Raises:
      ValueError: an argument of the wrong type or shape, or holding NaN or inf; nothing is written then.
    """
    # Once per environment step: the usual call (ndarrays of the right shapes, a real reward, bool flags) is checked
    # by attribute comparisons and one sum of squares: NaN or inf anywhere makes it NaN or inf, and below float32's
    # largest number every entry fits far inside float32. Anything else takes the full checks, which name the argument.
    if type(buf) is not ReplayBuffer:
        _validate.instance(buf, "buf", ReplayBuffer, "from replay_init")
    obs_shape = buf.obs.shape[1:]
    try:
        fast = (type(obs) is np.ndarray and type(next_obs) is np.ndarray and type(action) is np.ndarray
                and obs.shape == obs_shape and next_obs.shape == obs_shape and action.shape == buf.action.shape[1:]
                and isinstance(reward, _REALS) and type(reward) is not bool
                and (terminated is False or terminated is True) and (truncated is False or truncated is True))
        if fast:
            squares = obs.dot(obs) + next_obs.dot(next_obs) + action.dot(action) + reward * reward
            if sim_state is not None:
                fast = (type(sim_state) is np.ndarray and sim_state.shape == buf.sim_state.shape[1:]
                        and buf.sim_state.shape[1] > 0)
                squares = squares + sim_state.dot(sim_state) if fast else squares
            fast = fast and squares < _F32_MAX
    except (TypeError, ValueError, OverflowError):  # strings, objects, huge integers: the full checks name them
        fast = False
    if not fast:
        obs, action, reward, next_obs, terminated, truncated, sim_state = _check_transition(
            buf, obs, action, reward, next_obs, terminated, truncated, sim_state)
    i = buf.pointer
    buf.obs[i] = obs
    buf.action[i] = action
    buf.reward[i] = reward
    buf.next_obs[i] = next_obs
    buf.terminated[i] = terminated
    buf.truncated[i] = truncated
    if sim_state is not None:
        buf.sim_state[i] = sim_state
    capacity = len(buf.reward)
    # the NamedTuple built directly: ``_replace`` costs more than the rest of this function's bookkeeping
    return tuple.__new__(ReplayBuffer, (*buf[:7], min(buf.size + 1, capacity), (i + 1) % capacity))


def replay_sample(buf: ReplayBuffer, rng: np.random.Generator, shape) -> Batch:
    """Uniform samples with replacement, ``shape`` leading dims (``(n_updates, batch)`` for a fused chunk).

    Raises:
      ValueError: ``buf`` empty or not a buffer, ``rng`` not a numpy Generator, ``shape`` not a tuple of sizes >= 1,
        or a batch larger than :data:`dpgcore._validate.MEMORY_BUDGET_BYTES`.
    """
    if type(buf) is not ReplayBuffer:
        _validate.instance(buf, "buf", ReplayBuffer, "from replay_init")
    if type(rng) is not np.random.Generator:
        _validate.instance(rng, "rng", np.random.Generator, "numpy.random.default_rng(seed)")
    shape = _validate.sizes(shape, "shape", what="the batch's leading dims")
    if buf.size == 0:
        raise ValueError("cannot sample from an empty replay buffer (buf.size is 0); add transitions first")
    _validate.fits(float(np.prod(shape, dtype=np.float64)) * (2 * buf.obs.shape[1] + buf.action.shape[1] + 2), "shape",
                   shape, "the sampled batch", itemsize=4)
    idx = rng.integers(0, buf.size, size=shape)
    return Batch(buf.obs[idx], buf.action[idx], buf.reward[idx], buf.next_obs[idx], buf.terminated[idx])


_REALS = (float, int, np.floating, np.integer)
_F32_MAX = float(np.finfo(np.float32).max)


def _check_transition(buf, obs, action, reward, next_obs, terminated, truncated, sim_state):
    """The full checks of :func:`replay_add`'s arguments, each named; returns them as the buffer stores them."""
    obs_dim, action_dim, k = buf.obs.shape[1], buf.action.shape[1], buf.sim_state.shape[1]
    out = []
    for name, value, dim, text in (("obs", obs, obs_dim, "(obs_dim,)"), ("action", action, action_dim, "(action_dim,)"),
                                   ("next_obs", next_obs, obs_dim, "(obs_dim,)")):
        out.append(_float32_row(_validate.array(value, name, shape=(dim,), shape_text=text), name))
    obs, action, next_obs = out
    reward = _validate.real(reward, "reward", what="the transition's reward")
    if not abs(reward) <= _F32_MAX:
        raise ValueError(f"reward must fit in float32 (|reward| <= {_F32_MAX:.3g}), got {reward}")
    terminated = _validate.boolean(terminated, "terminated")
    truncated = _validate.boolean(truncated, "truncated")
    if k == 0:
        if sim_state is not None:
            raise ValueError(f"sim_state must be None: this buffer keeps no simulator state (sim_state_dim=0), "
                             f"got {_validate.show(sim_state)}")
    elif sim_state is not None:
        sim_state = _validate.array(sim_state, "sim_state", shape=(k,), shape_text="(sim_state_dim,)")
    return obs, action, reward, next_obs, terminated, truncated, sim_state


def _float32_row(x: np.ndarray, name: str) -> np.ndarray:
    if x.size and not np.abs(x).max() <= _F32_MAX:
        raise ValueError(f"{name} must fit in float32, the buffer's dtype (|entries| <= {_F32_MAX:.3g}), "
                         f"got an entry of {np.abs(x).max():.3g}")
    return x
