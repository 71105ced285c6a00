"""The training loop's exploration on the host: i.i.d. Gaussian, Ornstein-Uhlenbeck or parameter-space noise.

A private helper of :mod:`dpgcore.rl.loop` (its ``TrainConfig.exploration``); the noise itself is :mod:`dpgcore.noise`.
"""

from __future__ import annotations

import jax
import numpy as np

from dpgcore import noise
from dpgcore.rl.networks import actor_apply_numpy, host_params
from dpgcore.rl.replay import ReplayBuffer

EXPLORATION = ("gaussian", "ou", "param")


@jax.jit
def _perturb_next(actor_params, key, scale):
    """Once per episode: the next key and the perturbed actor, in one compiled call (not a dispatch per leaf)."""
    key, k = jax.random.split(key)
    return noise.perturb_params(actor_params, k, scale), key



class Exploration:
    """Host-side exploration noise for ``n_envs`` environments in lockstep; reset at every episode start.

    With one environment observations and actions are vectors (as the loop has always stepped them, so the
    same seed gives the same numbers); with several they are ``(n_envs, ...)`` arrays, one row each.
    """

    def __init__(self, kind: str, sigma: float, action_dim: int, rng: np.random.Generator, key, n_envs: int = 1):
        if kind == "param" and n_envs > 1:
            raise ValueError(f"exploration 'param' perturbs one actor per episode, so it needs one environment; got {n_envs}: "
                             "use 'gaussian' or 'ou', or n_actors=1")
        self.kind, self.sigma, self.rng, self.key = kind, sigma, rng, key
        self.shape = (action_dim,) if n_envs == 1 else (n_envs, action_dim)
        if kind == "ou":
            # DDPG's process, rescaled so its stationary std is sigma
            self.ou = noise.OrnsteinUhlenbeck(theta=0.15, sigma=sigma * np.sqrt(2 * 0.15), dt=1e-2)
            self.a, self.b = self.ou.coefficients("exact")
        if kind == "param":
            self.param_state = noise.ParamNoiseState(np.float32(0.05))
        self.x = np.zeros(self.shape, np.float32)
        self.perturbed = None

    def reset(self, actor_params, k: int = 0):
        if len(self.shape) == 1:
            self.x[:] = 0.0
        else:
            self.x[k] = 0.0
        if self.kind == "param":
            perturbed, self.key = _perturb_next(actor_params, self.key, self.param_state.scale)
            self.perturbed = host_params(perturbed)

    def act(self, actor_np, obs, scale, offset) -> np.ndarray:
        if self.kind == "param":
            return actor_apply_numpy(self.perturbed, obs, scale, offset)
        if self.kind == "gaussian":
            self.x = self.sigma * self.rng.standard_normal(self.shape).astype(np.float32)
        else:
            self.x = (self.a * self.x + self.b * self.rng.standard_normal(self.shape)).astype(np.float32)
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
