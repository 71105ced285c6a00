"""Reacher under the lecture's action constraints: every action is projected onto the set before ``step``.

``ConstrainedReacher-v5`` is Gymnasium's ``Reacher-v5`` (10-d observation, 2-d torque in [-1, 1]^2, 50-step
episodes) behind :class:`ProjectActions`, which replaces the agent's action by its Euclidean projection onto
``{|u1 + u2| <= 0.1, u1^2 + u2^2 <= 0.02}`` (:func:`dpgcore.constraints.project_reacher`). Importing this
module registers the id, so ``dpgcore.rl.make_env("ConstrainedReacher-v5")`` works in any process.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np

from dpgcore import _validate, constraints

__all__ = ["ProjectActions", "make_constrained_reacher", "CONSTRAINED_REACHER", "SLAB", "RADIUS2"]

CONSTRAINED_REACHER = "ConstrainedReacher-v5"
SLAB, RADIUS2 = 0.1, 0.02  # the deck's set (the paper's released code differs, see notebook 10)


class ProjectActions(gym.ActionWrapper):
    """Project every action onto the Reacher set; ``info["raw_action"]`` keeps what the agent sent and
    ``info["executed_action"]`` what was carried out (the projection), which the training loop stores in replay."""

    def __init__(self, env: gym.Env, slab: float = SLAB, radius2: float = RADIUS2):
        _validate.instance(env, "env", gym.Env, 'gymnasium.make("Reacher-v5")')
        slab, radius2 = _check_set(slab, radius2)
        if getattr(env.action_space, "shape", None) != (2,):
            raise ValueError(f"env must have a 2-d action space (Reacher-v5) for ProjectActions, got shape "
                             f"{getattr(env.action_space, 'shape', None)}")
        super().__init__(env)
        constraints.reacher_corners(slab, radius2)  # the set is not empty
        self.slab, self.radius2 = slab, radius2

    def action(self, action):
        """The projection of ``action`` (``(2,)``, finite) onto the set, float32."""
        # once per environment step: a (2,) ndarray with a finite sum of squares skips the full check
        if not (type(action) is np.ndarray and action.shape == (2,) and action.dtype.kind == "f"
                and math.isfinite(action.dot(action))):
            action = _validate.array(action, "action", shape=(2,), shape_text="(2,), Reacher's torques")
            if not np.abs(action).max() <= 1e150:  # where the projection's squared norm would overflow
                raise ValueError(f"action must have entries below 1e150 in magnitude, got {np.abs(action).max():.3g}")
        return constraints.project_reacher_numpy(np.asarray(action, np.float64), self.slab, self.radius2).astype(np.float32)

    def step(self, action):
        executed = self.action(action)
        obs, reward, terminated, truncated, info = self.env.step(executed)
        info["raw_action"], info["executed_action"] = np.asarray(action), executed
        return obs, reward, terminated, truncated, info


def make_constrained_reacher(slab: float = SLAB, radius2: float = RADIUS2, **kwargs) -> gym.Env:
    """``Reacher-v5`` with its actions projected onto the set (the entry point of ``ConstrainedReacher-v5``)."""
    _check_set(slab, radius2)
    return ProjectActions(gym.make("Reacher-v5", **kwargs), slab, radius2)


def _check_set(slab, radius2) -> tuple[float, float]:
    return (_validate.real(slab, "slab", low=0.0, low_open=True, what="half-width of the slab |u1 + u2| <= slab"),
            _validate.real(radius2, "radius2", low=0.0, low_open=True, what="squared radius of the disc"))


if CONSTRAINED_REACHER not in gym.registry:
    gym.register(CONSTRAINED_REACHER, entry_point=make_constrained_reacher, max_episode_steps=None)

