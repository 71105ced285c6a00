r"""Prioritized experience replay: a float64 sum tree, proportional priorities and importance weights.

Transition :math:`i` is drawn with probability :math:`P(i) = p_i^\alpha / \sum_k p_k^\alpha`,
:math:`p_i = |\delta_i| + \epsilon` its last TD error (a new transition gets the largest priority seen so
far, so it is replayed at least once soon). Sampling by priority changes the distribution the critic's loss
is averaged over; the importance weights

.. math:: w_i = \big(N\, P(i)\big)^{-\beta} \Big/ \max_{j \le N} \big(N\, P(j)\big)^{-\beta}
          = \big(P(i) / P_{\min}\big)^{-\beta}

undo it: at :math:`\beta = 1`, item :math:`i` is drawn with frequency :math:`P(i)` and weighted
:math:`P_{\min}/P(i)`, so every item's frequency times weight is the same constant :math:`P_{\min}`: the
uniform update, scaled by :math:`N P_{\min} \le 1`. They are normalised by the largest weight **in the
buffer**, that of the least likely item (a minimum kept in the tree beside the sums, as in OpenAI Baselines'
min segment tree), so they only scale updates down. Normalising by the largest weight of the *batch*, a common
shortcut, is not a constant factor: the batch maximum depends on which items were drawn (with the stratified
sampler the batch's least likely item always gets weight 1), and frequency times mean weight then differs
from item to item (measured: a factor 31 between items, 12 priorities 0.09-11, batch 4, beta = 1; ``tests/test_per.py``).
:math:`\beta` is annealed linearly from ``beta0`` to 1 over the run.

The tree holds the :math:`p_i^\alpha` at its leaves and every internal node is the sum of its two children
(and, in a second array, their minimum), recomputed from them (never updated by differences, so no rounding
drift accumulates); ``find(u)`` walks from the root to the leaf whose cumulative-sum interval holds ``u``, in
:math:`O(\log N)`, batched over ``u``.

References:
  Schaul, Quan, Antonoglou, Silver (2016). Prioritized Experience Replay. ICLR.
"""

from __future__ import annotations

import numpy as np

__all__ = ["SumTree", "PrioritizedSampler", "importance_weights", "beta_schedule", "weighted_td_fixed_point"]


class SumTree:
    """A binary sum tree over ``capacity`` non-negative float64 leaves.

    ``set(idx, values)`` writes leaves (batched; a repeated index keeps its last value), ``total`` is the
    sum of all leaves, ``find(u)`` returns for each ``u`` in ``[0, total)`` the leaf ``i`` with
    ``cumsum[i-1] <= u < cumsum[i]``, the same answer as ``np.searchsorted(np.cumsum(leaves), u, "right")``.
    Leaves of value 0 are never found. ``minimum`` is the smallest leaf written so far (a leaf never written
    does not count: inf when none is).
    """

    def __init__(self, capacity: int):
        if not (isinstance(capacity, (int, np.integer)) and capacity >= 1):
            raise ValueError(f"capacity must be a positive integer number of leaves, got {capacity!r}")
        self.capacity = int(capacity)
        self._leaf0 = 1 << max(0, (self.capacity - 1).bit_length())  # first leaf's node index (a power of 2)
        self._depth = self._leaf0.bit_length() - 1
        self._nodes = np.zeros(2 * self._leaf0, np.float64)  # node 1 is the root; node k has children 2k, 2k+1
        self._mins = np.full(2 * self._leaf0, np.inf)  # the same tree, each node the minimum of its children

    @property
    def total(self) -> float:
        """The sum of all leaves."""
        return float(self._nodes[1])

    @property
    def minimum(self) -> float:
        """The smallest leaf written so far (inf before any)."""
        return float(self._mins[1])

    @property
    def leaves(self) -> np.ndarray:
        """A copy of the ``(capacity,)`` leaf values."""
        return self._nodes[self._leaf0 : self._leaf0 + self.capacity].copy()

    def get(self, idx) -> np.ndarray:
        """The values at leaves ``idx``."""
        return self._nodes[self._leaf0 + self._check_idx(idx)]

    def set(self, idx, values) -> None:
        """Write ``values`` at leaves ``idx`` (same shape, or a scalar) and recompute their ancestors."""
        idx = self._check_idx(idx).reshape(-1)
        values = np.broadcast_to(np.asarray(values, np.float64), idx.shape) if np.ndim(values) == 0 else np.asarray(values, np.float64).reshape(-1)
        if values.shape != idx.shape:
            raise ValueError(f"values must have one entry per index, got {values.shape[0]} values for {idx.shape[0]} indices")
        if not np.all(np.isfinite(values)) or np.any(values < 0):
            raise ValueError("values must be finite and >= 0 (priorities); got NaN, inf or a negative entry")
        nodes = self._leaf0 + idx
        self._nodes[nodes] = values
        self._mins[nodes] = values
        for _ in range(self._depth):  # one level at a time: each touched parent from its children
            nodes = np.unique(nodes >> 1)
            self._nodes[nodes] = self._nodes[2 * nodes] + self._nodes[2 * nodes + 1]
            self._mins[nodes] = np.minimum(self._mins[2 * nodes], self._mins[2 * nodes + 1])

    def find(self, u) -> np.ndarray:
        """Leaf indices for the points ``u`` (any shape) in ``[0, total)``."""
        u = np.asarray(u, np.float64)
        total = self.total
        if not total > 0:
            raise ValueError("find needs a tree with positive total; set some priorities first")
        if not np.all(np.isfinite(u)) or np.any(u < 0) or np.any(u >= total):
            raise ValueError(f"u must lie in [0, total) = [0, {total:.6g}); draw it as rng.uniform(0, tree.total)")
        u = u.copy()
        node = np.ones(u.shape, np.int64)
        for _ in range(self._depth):
            left = 2 * node
            left_sum = self._nodes[left]
            right = u >= left_sum  # ties go right, as searchsorted(..., side="right") does
            u = np.where(right, u - left_sum, u)
            node = left + right
        leaf = node - self._leaf0
        # rounding can only push u past the end into the zero padding; the last positive leaf is then the answer
        if np.any(leaf >= self.capacity):
            last = int(np.flatnonzero(self.leaves > 0)[-1])
            leaf = np.minimum(leaf, last)
        return leaf

    def _check_idx(self, idx) -> np.ndarray:
        idx = np.asarray(idx)
        if not np.issubdtype(idx.dtype, np.integer):
            raise ValueError(f"idx must be integer leaf indices, got dtype {idx.dtype}")
        if idx.size and (idx.min() < 0 or idx.max() >= self.capacity):
            raise ValueError(f"idx must lie in [0, capacity) = [0, {self.capacity}), got {idx.min()}..{idx.max()}")
        return idx.astype(np.int64)


def importance_weights(probs, n_items: int, beta: float, min_prob: float | None = None) -> np.ndarray:
    r""":math:`w_i = (N P(i))^{-\beta}`, divided by the largest weight of the buffer, :math:`(N P_{\min})^{-\beta}`.

    Args:
      probs: the sampling probabilities :math:`P(i)` of the items whose weights are wanted (any shape).
      n_items: :math:`N`, the number of items in the buffer.
      beta: in [0, 1]; 1 undoes prioritized sampling exactly.
      min_prob: :math:`P_{\min}`, the smallest probability in the buffer. None: ``probs`` holds every item's
        probability (its last axis is the whole buffer), and its minimum is taken.
    """
    probs = np.asarray(probs, np.float64)
    if not 0.0 <= beta <= 1.0:
        raise ValueError(f"beta must lie in [0, 1], got {beta}")
    if np.any(probs <= 0):
        raise ValueError("probs must be positive: a sampled item has positive priority")
    if min_prob is None:
        min_prob = np.min(probs, axis=-1, keepdims=True)
    elif not (0 < min_prob <= np.min(probs)):
        raise ValueError(f"min_prob must be the buffer's smallest probability, in (0, min(probs)], got {min_prob!r}")
    return (probs / min_prob) ** (-beta)


def beta_schedule(step: int, total_steps: int, beta0: float) -> float:
    r""":math:`\beta` annealed linearly from ``beta0`` at step 0 to 1 at ``total_steps``."""
    frac = min(1.0, max(0.0, step / max(1, total_steps)))
    return beta0 + frac * (1.0 - beta0)


class PrioritizedSampler:
    """Proportional prioritized sampling over the slots of a replay buffer of ``capacity`` transitions.

    ``add(idx)`` gives new slots the maximum priority so far; ``sample(rng, shape, beta)`` draws stratified
    indices (one uniform per equal slice of ``[0, total)``, as Schaul et al. do) and returns them with
    their importance weights, normalised by the buffer's largest weight; ``update(idx, td_errors)`` writes back
    :math:`(|\\delta| + \\epsilon)^\\alpha`.
    """

    def __init__(self, capacity: int, alpha: float = 0.6, eps: float = 1e-3):
        if not 0.0 <= alpha <= 1.0:
            raise ValueError(f"alpha must lie in [0, 1] (0 is uniform sampling), got {alpha}")
        if not eps > 0:
            raise ValueError(f"eps must be > 0 so no transition gets probability 0, got {eps}")
        self.tree = SumTree(capacity)
        self.alpha, self.eps = float(alpha), float(eps)
        self.max_priority = 1.0  # of p^alpha
        self.size = 0

    def add(self, idx) -> None:
        idx = np.asarray(idx, np.int64).reshape(-1)
        self.tree.set(idx, self.max_priority)
        self.size = min(self.tree.capacity, max(self.size, int(idx.max()) + 1))

    def sample(self, rng: np.random.Generator, shape, beta: float):
        """``(idx, weights)``, both of ``shape``; the weights are normalised by the buffer's largest one."""
        shape = tuple(np.atleast_1d(shape))
        total = self.tree.total
        b = shape[-1]
        u = (np.arange(b) + rng.random(shape)) * (total / b)  # stratified
        u = np.minimum(u, np.nextafter(total, 0.0))
        idx = self.tree.find(u)
        probs = self.tree.get(idx) / total
        min_prob = min(self.tree.minimum / total, float(probs.min()))  # equal up to rounding
        return idx, importance_weights(probs, self.size, beta, min_prob).astype(np.float32)

    def update(self, idx, td_errors) -> None:
        priority = (np.abs(np.asarray(td_errors, np.float64)).reshape(-1) + self.eps) ** self.alpha
        idx = np.asarray(idx, np.int64).reshape(-1)
        self.tree.set(idx, priority)
        self.max_priority = max(self.max_priority, float(priority.max()))


def weighted_td_fixed_point(features, P, rewards, gamma: float, sample_weights) -> np.ndarray:
    r"""The fixed point of linear TD(0) when state :math:`s` is updated with total weight :math:`\rho(s)`.

    Expected TD(0) with :math:`V_w = \Phi w` is stationary where
    :math:`\Phi^\top D_\rho (r + \gamma P \Phi w - \Phi w) = 0`, :math:`D_\rho = \mathrm{diag}(\rho)`; ``sample_weights``
    :math:`\rho` is the sampling probability times the importance weight (uniform replay: constant). Sampling
    by priority changes :math:`\rho` and so moves the fixed point; importance weights with :math:`\beta = 1`
    restore :math:`\rho \propto` uniform and the uniform fixed point.

    Args:
      features: ``(n_states, n_features)``; P: ``(n_states, n_states)``; rewards: ``(n_states,)``.

    Returns:
      ``(n_features,)``, float64.
    """
    Phi, P, r = (np.asarray(x, np.float64) for x in (features, P, rewards))
    D = np.diag(np.asarray(sample_weights, np.float64))
    A = Phi.T @ D @ (Phi - gamma * P @ Phi)
    return np.linalg.solve(A, Phi.T @ D @ r)
