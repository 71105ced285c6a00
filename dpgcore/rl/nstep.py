r"""n-step transitions, cut at episode ends and at the replay's write pointer.

From a sampled slot :math:`i` the window takes :math:`m \le n` consecutive steps of the same episode:

.. math::
    R_i = \sum_{t=0}^{m-1} \gamma^t r_{i+t}, \qquad
    \text{discount}_i = \gamma^m (1 - \text{terminated}_{i+m-1}), \qquad
    y_i = R_i + \text{discount}_i \, Q'(s_{i+m}, \mu'(s_{i+m}))

:math:`m` stops early at the first ``terminated`` (no bootstrap) or ``truncated`` (a time limit: it
bootstraps from the state it reached) and never crosses into slots not yet written after :math:`i`.
With ``K`` environments stepped in lockstep the buffer interleaves them, and step :math:`t + 1` of the
episode in slot :math:`i` sits in slot :math:`i + K` (``stride``). The batch carries the per-sample
``discount`` instead of one global :math:`\gamma`. The returns are uncorrected: off-policy, they are
biased towards the behaviour's values (:func:`dpgcore.distributional.nstep_fixed_point` computes how much, for an
older policy or for the policy's own Gaussian exploration noise). D4PG's categorical target on these windows is
:func:`dpgcore.distributional.nstep_categorical_targets` in float64 (``tests/test_d4pg.py`` checks the two agree).

References:
  Barth-Maron et al. (2018), D4PG, section 3; Hessel et al. (2018), Rainbow, section 3.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from dpgcore import _validate
from dpgcore.rl.replay import ReplayBuffer

__all__ = ["NStepBatch", "nstep_batch", "nstep_targets"]


class NStepBatch(NamedTuple):
    obs: np.ndarray  # (..., obs_dim)
    action: np.ndarray  # (..., action_dim)
    reward: np.ndarray  # (...,) the discounted sum of the m rewards of the window
    next_obs: np.ndarray  # (..., obs_dim) the state after the window's last step
    discount: np.ndarray  # (...,) gamma^m (1 - terminated at the last step): multiplies the bootstrap
    weight: np.ndarray  # (...,) importance weight of the sample (1 for uniform replay)


def nstep_batch(buf: ReplayBuffer, idx, n: int, gamma: float, stride: int = 1, weight=None) -> NStepBatch:
    """The n-step transitions starting at replay slots ``idx`` (any shape), float32.

    Args:
      buf: the replay buffer (its ``size`` and ``pointer`` say which slots are written).
      idx: slots in ``[0, buf.size)``.
      n: the largest number of rewards per window.
      gamma: the discount.
      stride: slots between consecutive steps of one episode (the number of lockstep environments).
      weight: importance weights of the samples (``idx``'s shape, non-negative), or None for ones.

    Raises:
      ValueError: an argument of the wrong type, shape or range (``idx`` outside the written slots, a stride that does
        not divide the capacity, a NaN weight).
    """
    if type(buf) is not ReplayBuffer:
        _validate.instance(buf, "buf", ReplayBuffer, "from replay_init")
    n = _validate.count(n, "n", what="the largest number of rewards per window")
    gamma = _validate.probability(gamma, "gamma", what="the discount")
    stride = _validate.count(stride, "stride", what="lockstep environments")
    capacity = len(buf.reward)
    if capacity % stride:
        raise ValueError(f"the buffer capacity {capacity} must be a multiple of stride {stride}, so each environment keeps its slots")
    if not (type(idx) is np.ndarray and idx.dtype.kind in "iu"):
        raw, idx = idx, _validate.array(idx, "idx", what="replay slots")
        if not np.array_equal(idx, np.round(idx)):
            raise ValueError(f"idx must be integer replay slots in [0, buf.size) = [0, {buf.size}), got {_validate.show(raw)}")
    idx = idx.astype(np.int64, copy=False)
    if idx.size and (idx.min() < 0 or idx.max() >= buf.size):
        raise ValueError(f"idx must be replay slots in [0, buf.size) = [0, {buf.size}), got {idx.min()}..{idx.max()}")
    if weight is not None:
        weight = _validate.array(weight, "weight", shape=idx.shape, shape_text="idx's shape", what="importance weights")
        if weight.size and not weight.min() >= 0:
            raise ValueError(f"weight must be non-negative importance weights, got a minimum of {weight.min()}")
    # a window never holds more steps than the buffer has slots per environment: later steps would all be skipped
    n = min(n, math.ceil(capacity / stride))
    written_after = (buf.pointer - idx - 1) % capacity  # slots written after idx (and before the pointer)
    reward = np.zeros(idx.shape, np.float64)
    alive = np.ones(idx.shape, bool)
    last = idx.copy()
    m = np.zeros(idx.shape, np.int64)
    for t in range(n):
        j = (idx + stride * t) % capacity
        step = alive & (stride * t <= written_after)
        reward += np.where(step, gamma**t * buf.reward[j], 0.0)
        last = np.where(step, j, last)
        m += step
        alive = step & (buf.terminated[j] == 0) & (buf.truncated[j] == 0)
    discount = gamma**m * (1.0 - buf.terminated[last])
    w = np.ones(idx.shape, np.float32) if weight is None else np.asarray(weight, np.float32)
    return NStepBatch(buf.obs[idx], buf.action[idx], reward.astype(np.float32), buf.next_obs[last],
                      discount.astype(np.float32), w)


def nstep_targets(rewards, terminated, truncated, next_values, gamma: float, n: int) -> np.ndarray:
    r"""n-step targets along one stream of transitions ``t = 0..T-1`` (float64, a reference for the exercise).

    ``next_values[t]`` is the target critic at the state after step ``t``; windows stop at the first
    termination or truncation and at the end of the stream.

    Returns:
      ``(T,)``: :math:`\sum_{k<m}\gamma^k r_{t+k} + \gamma^m (1 - d_{t+m-1})\, v_{t+m-1}`.

    Raises:
      ValueError: arrays that are not 1-D of one length ``T >= 1`` or hold NaN, flags other than 0/1, ``gamma``
        outside [0, 1], ``n`` not an integer >= 1, or a stream too long to walk within the work budget.
    """
    r = _validate.array(rewards, "rewards", ndim=1, shape_text="(T,)")
    T = len(r)
    if T == 0:
        raise ValueError("rewards must hold at least one transition, got an empty array")
    flags = []
    for name, value in (("terminated", terminated), ("truncated", truncated)):
        flag = _validate.array(value, name, shape=(T,), shape_text="(T,), like rewards")
        if not np.isin(flag, (0.0, 1.0)).all():
            raise ValueError(f"{name} must hold True/False (or 0/1) flags, got values {np.unique(flag)[:5].tolist()}")
        flags.append(flag.astype(bool))
    term, trunc = flags
    v = _validate.array(next_values, "next_values", shape=(T,), shape_text="(T,), like rewards")
    gamma = _validate.probability(gamma, "gamma", what="the discount")
    n = _validate.count(n, "n", what="the largest number of rewards per window")
    # one Python step per reward of every window: priced at a microsecond each
    _validate.work(T * min(n, T) * 1e-6, "rewards", f"(an array of {T} transitions)", f"n-step windows of up to {min(n, T)} steps",
                   "use a shorter stream or a smaller n")
    out = np.empty(T)
    for t in range(T):
        total, k = 0.0, 0
        while True:
            total += gamma**k * r[t + k]
            k += 1
            if term[t + k - 1] or trunc[t + k - 1] or k == n or t + k == T:
                break
        out[t] = total + gamma**k * (0.0 if term[t + k - 1] else v[t + k - 1])
    return out
