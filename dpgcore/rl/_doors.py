"""What the rl package's doors check beyond :mod:`dpgcore._validate`: an agent's sizes and action bounds, layer widths,
a replay capacity priced in memory, float32 range, the course's environment ids.

Used once at each public door (the configs, ``agent_init``, ``d4pg_init``, ``train``, ``train_many``), never inside a
jitted function or a training step.
"""

from __future__ import annotations

import numpy as np

from dpgcore import _validate
from dpgcore.rl.envs import SUPPORTED_ENVS

# the largest float32: action bounds and observations beyond it become inf on the device
_F32_MAX = float(np.finfo(np.float32).max)


def check_hidden(hidden) -> tuple:
    """``hidden`` as a tuple of layer widths, each an integer >= 1; ValueError naming ``hidden`` otherwise."""
    if isinstance(hidden, (str, bytes)) or not hasattr(hidden, "__iter__") or _validate._is_array(hidden):
        raise ValueError(f"hidden must be a sequence of layer widths, for example (64, 64), got {_validate.show(hidden)}")
    widths = tuple(hidden)
    try:
        widths = tuple(_validate.integer(w, "hidden", 1) for w in widths)
    except ValueError:
        raise ValueError(f"hidden must hold layer widths, integers >= 1, for example (64, 64), got {widths!r}") from None
    # the largest weight matrix between two hidden layers must fit (the input and output layers are priced at init)
    _validate.fits(max([a * b for a, b in zip(widths, widths[1:])], default=0), "hidden", widths,
                   "one weight matrix of float32", itemsize=4)
    return widths


def check_capacity(capacity) -> int:
    """A replay capacity: an integer >= 1 whose buffer (at least 6 float32 per transition) fits the memory budget."""
    capacity = _validate.count(capacity, "capacity", what="transitions the replay buffer holds")
    _validate.fits(6.0 * capacity, "capacity", capacity, "the replay buffer (at least 6 float32 per transition)", itemsize=4)
    return capacity


def check_dims(key, obs_dim, action_dim, config, cls, how: str):
    """The doors of an agent's init: ``(key, obs_dim, action_dim)`` checked, ``config`` an instance of ``cls``, and the
    networks' first layers within the memory budget."""
    key = _validate.key(key)
    obs_dim = _validate.count(obs_dim, "obs_dim", what="the observation's size")
    action_dim = _validate.count(action_dim, "action_dim", what="the action's size")
    _validate.instance(config, "config", cls, how=how)
    width = config.hidden[0] if config.hidden else action_dim
    name, value = ("obs_dim", obs_dim) if obs_dim >= action_dim else ("action_dim", action_dim)
    _validate.fits(float(obs_dim + action_dim) * width, name, value, "the networks' first layer of float32", itemsize=4)
    return key, obs_dim, action_dim


def as_float32(arr: np.ndarray, name: str) -> np.ndarray:
    """A checked float64 array as float32; ValueError naming ``name`` if an entry would overflow to inf."""
    if arr.size and not np.max(np.abs(arr)) <= _F32_MAX:
        raise ValueError(f"{name} must fit in float32 (|entries| <= {_F32_MAX:.3g}), got a largest |entry| of "
                         f"{np.max(np.abs(arr)):.3g}")
    return arr.astype(np.float32)


def check_state(state) -> None:
    """``state`` an agent's state (:class:`dpgcore.rl.agent.AgentState`: its networks, targets, optimiser states and
    action scale), from ``agent_init``, ``d4pg_init`` or a run's ``TrainResult``; else a ValueError naming ``state``."""
    if not (isinstance(state, tuple) and all(hasattr(state, f) for f in ("actor", "critic", "actor_target", "action_scale"))):
        raise ValueError(f"state must be an agent's state (rl.agent.AgentState, from rl.agent_init or a TrainResult), "
                         f"got {_validate.show(state)}")


def check_action_bounds(action_low, action_high, action_dim: int):
    """``(low, high)`` as float32 arrays; ValueError naming the bound unless both are finite float32 numbers, of shape
    ``(action_dim,)``, with ``action_high > action_low``."""
    low, high = (as_float32(_validate.array(value, name, shape=(action_dim,), shape_text="(action_dim,)"), name)
                 for name, value in (("action_low", action_low), ("action_high", action_high)))
    if not np.all(high > low):
        raise ValueError(f"action_high must exceed action_low in every dimension, got action_low {low} and action_high {high}")
    return low, high


def check_env_id(env_id) -> str:
    """An environment id Gymnasium has registered, checked before anything is made (any one with Box actions
    trains; the course's own are :data:`dpgcore.rl.envs.SUPPORTED_ENVS`)."""
    import gymnasium as gym

    _validate.string(env_id, "env_id", empty=False, what="a Gymnasium environment id")
    if env_id not in gym.registry:
        raise ValueError(f"env_id must be an environment Gymnasium has registered, for example one of the course's "
                         f"{', '.join(SUPPORTED_ENVS)}: unknown environment {env_id!r}")
    return env_id
