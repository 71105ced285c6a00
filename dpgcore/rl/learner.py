"""What the training loop asks of an algorithm: a :class:`Learner`, a small record of functions built from its config.

optax's idea applied to the loop. An algorithm is a frozen config with a ``learner(capacity)`` method
(``rl.ddpg_config()``, ``rl.td3_config()``, ``rl.d4pg.d4pg_config(env)``); the :class:`Learner` it returns says

* how to make the agent (``init``) and how to learn from a chunk of batches (``update_many``), both pure and
  traced under the loop's ``jax.jit``;
* how to draw those batches from the replay buffer (``sample``: uniform, or prioritized n-step windows) and
  what to do with the chunk's results on the host (``write_back``: new priorities), with the sampler's own
  state passed in and returned (``sampler_init`` makes it);
* how many environments act in lockstep (``n_envs``), how large the buffer is (``capacity``, a multiple of
  ``n_envs``), which metrics the loop brings to the host after each chunk (``host_metrics``) and records at
  each evaluation (``record_metrics``, their chunk mean), and the critic's value of the policy's action
  (``policy_value``, for the Monte Carlo comparison; None means the first critic of :mod:`dpgcore.rl.agent`).

:func:`dpgcore.rl.train` runs any learner; nothing here imports the loop. Two learners built from equal
configs are equal (their functions are :class:`Bound` to the config), so the loop's compiled programs are
reused from one run to the next.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, NamedTuple

import numpy as np

from dpgcore import _validate
from dpgcore.rl.replay import ReplayBuffer, replay_sample

__all__ = ["Learner", "Bound", "uniform_sample", "no_sampler", "no_write_back"]


@dataclass(frozen=True)
class Bound:
    """``fn`` with its config as the last argument: ``Bound(fn, config)(*args) == fn(*args, config)``.

    Equal (and hashing alike) when ``fn`` is the same function and the configs are equal, so a learner can be a
    ``jax.jit`` static argument that does not compile again for an equal config.
    """

    fn: Callable
    config: Any

    def __post_init__(self):
        _validate.callable_(self.fn, "fn", "fn(*args, config), one of the learner's functions")

    def __call__(self, *args):
        return self.fn(*args, self.config)

    def __repr__(self) -> str:
        return f"Bound({getattr(self.fn, '__name__', self.fn)}, {type(self.config).__name__})"


class Learner(NamedTuple):
    """An algorithm as the loop sees it (see the module docstring for each field)."""

    name: str  # the record's default "algo"
    init: Callable  # (key, obs_dim, action_dim, action_scale, action_offset) -> state     traced
    update_many: Callable  # (state, batches, key) -> (state, metrics), batches stacked on a leading axis     traced
    sample: Callable  # (sampler, buffer, rng, n_updates, step, total_steps) -> (sampler, batches, ticket)     host
    write_back: Callable  # (sampler, ticket, host_metrics) -> sampler     host
    sampler_init: Callable  # (capacity) -> sampler state (None for uniform replay)
    n_envs: int = 1
    capacity: int = 1
    host_metrics: tuple = ()
    record_metrics: tuple = ()
    policy_value: Callable | None = None  # (state, obs) -> Q(s, mu(s)), shape (N,)     traced


def uniform_sample(sampler, buffer: ReplayBuffer, rng: np.random.Generator, n_updates: int, step: int, total_steps: int, config):
    """``n_updates`` uniform batches of ``config.batch_size`` (:func:`dpgcore.rl.replay.replay_sample`); no ticket."""
    return sampler, replay_sample(buffer, rng, (n_updates, config.batch_size)), None


def no_sampler(capacity, config):
    """Uniform replay keeps no sampler state."""
    return None


def no_write_back(sampler, ticket, host_metrics, config):
    """Uniform replay has nothing to write back."""
    return sampler
