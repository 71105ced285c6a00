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

import math

import numpy as np

from dpgcore import _validate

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
        self.capacity = _validate.count(capacity, "capacity", what="leaves of the tree")
        self._leaf0 = 1 << max(0, (self.capacity - 1).bit_length())  # first leaf's node index (a power of 2)
        _validate.fits(4.0 * self._leaf0, "capacity", capacity, "the tree's sums and minima (two arrays of 2 * capacity)")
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
        values = np.asarray(values, np.float64) if type(values) is np.ndarray and values.dtype.kind == "f" else \
            _validate.array(values, "values", what="priorities")
        values = np.broadcast_to(values, idx.shape) if values.ndim == 0 else values.reshape(-1)
        if values.shape != idx.shape:
            raise ValueError(f"values must have one entry per index of idx, got {values.shape[0]} values for "
                             f"{idx.shape[0]} indices")
        if not (values.min(initial=0.0) >= 0 and np.isfinite(values).all()):
            raise ValueError("values must be finite and >= 0 (priorities); got NaN, inf or a negative entry")
        if not math.isfinite(self.total + float(values.sum())):
            raise ValueError("values must keep the tree's total finite; these priorities sum past the largest float")
        nodes = self._leaf0 + idx
        self._nodes[nodes] = values
        self._mins[nodes] = values
        for _ in range(self._depth):  # one level at a time: each touched parent from its children
            nodes = np.unique(nodes >> 1)
            self._nodes[nodes] = self._nodes[2 * nodes] + self._nodes[2 * nodes + 1]
            self._mins[nodes] = np.minimum(self._mins[2 * nodes], self._mins[2 * nodes + 1])

    def find(self, u) -> np.ndarray:
        """Leaf indices for the points ``u`` (any shape) in ``[0, total)``."""
        u = _validate.array(u, "u", what="points in [0, total)")
        total = self.total
        if not total > 0:
            raise ValueError("find needs a tree with positive total, so that u can lie in [0, total); set some priorities first")
        if u.size and (u.min() < 0 or u.max() >= total):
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
        try:
            idx = np.asarray(idx)
        except (TypeError, ValueError):  # a ragged list
            raise ValueError(f"idx must be an array of integer leaf indices, got {_validate.show(idx)}") from None
        if not np.issubdtype(idx.dtype, np.integer):
            raise ValueError(f"idx must be integer leaf indices, got {_validate.show(idx)}")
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
    probs = _validate.array(probs, "probs", what="sampling probabilities")
    _validate.count(n_items, "n_items", what="items in the buffer")
    beta = _validate.probability(beta, "beta", what="the importance-sampling exponent")
    if probs.ndim == 0 or probs.size == 0:
        raise ValueError(f"probs must hold at least one probability, got shape {probs.shape}")
    if not (probs.min() > 0 and probs.max() <= 1):
        raise ValueError("probs must lie in (0, 1]: a sampled item has positive priority, and probabilities are at most 1")
    if min_prob is None:
        min_prob = np.min(probs, axis=-1, keepdims=True)
    else:
        min_prob = _validate.real(min_prob, "min_prob", what="the buffer's smallest probability")
        if not (0 < min_prob <= np.min(probs)):
            raise ValueError(f"min_prob must be the buffer's smallest probability, in (0, min(probs)], got {min_prob!r}")
    return (probs / min_prob) ** (-beta)


def beta_schedule(step: int, total_steps: int, beta0: float) -> float:
    r""":math:`\beta` annealed linearly from ``beta0`` at step 0 to 1 at ``total_steps``."""
    step = _validate.count(step, "step", minimum=0)
    total_steps = _validate.count(total_steps, "total_steps")
    beta0 = _validate.probability(beta0, "beta0", what="the importance-sampling exponent at step 0")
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
        alpha = _validate.probability(alpha, "alpha", what="0 is uniform sampling")
        eps = _validate.real(eps, "eps", low=0.0, low_open=True, fix="so no transition gets probability 0")
        self.tree = SumTree(capacity)
        self.alpha, self.eps = float(alpha), float(eps)
        self.max_priority = 1.0  # of p^alpha
        self.size = 0

    def add(self, idx) -> None:
        """Give slots ``idx`` (integers in ``[0, capacity)``, any shape) the largest priority so far."""
        idx = self.tree._check_idx(idx).reshape(-1)
        if not idx.size:
            return
        self.tree.set(idx, self.max_priority)
        self.size = min(self.tree.capacity, max(self.size, int(idx.max()) + 1))

    def sample(self, rng: np.random.Generator, shape, beta: float):
        """``(idx, weights)``, both of ``shape``; the weights are normalised by the buffer's largest one."""
        if type(rng) is not np.random.Generator:
            _validate.instance(rng, "rng", np.random.Generator, "numpy.random.default_rng(seed)")
        shape = _validate.sizes(shape, "shape", what="the batch's leading dims")
        beta = _validate.probability(beta, "beta", what="the importance-sampling exponent")
        _validate.fits(3.0 * float(np.prod(shape, dtype=np.float64)), "shape", shape, "the sampled indices and weights")
        total = self.tree.total
        if not total > 0:
            raise ValueError("cannot sample before any slot was added (sampler.add(idx) first): the tree's total is 0")
        b = shape[-1]
        u = (np.arange(b) + rng.random(shape)) * (total / b)  # stratified
        u = np.minimum(u, np.nextafter(total, 0.0))
        idx = self.tree.find(u)
        probs = self.tree.get(idx) / total
        min_prob = min(self.tree.minimum / total, float(probs.min()))  # equal up to rounding
        return idx, importance_weights(probs, self.size, beta, min_prob).astype(np.float32)

    def update(self, idx, td_errors) -> None:
        """Write back the priorities ``(|td_errors| + eps)^alpha`` of slots ``idx`` (same number of entries)."""
        idx = self.tree._check_idx(idx).reshape(-1)
        td_errors = _validate.array(td_errors, "td_errors", what="the sampled transitions' TD errors")
        if td_errors.size != idx.size:
            raise ValueError(f"td_errors must have one entry per index of idx, got {td_errors.size} for {idx.size} indices")
        if not idx.size:
            return
        priority = (np.abs(td_errors).reshape(-1) + self.eps) ** self.alpha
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
    Phi = _validate.array(features, "features", ndim=2, shape_text="(n_states, n_features)")
    n = Phi.shape[0]
    if n == 0 or Phi.shape[1] == 0:
        raise ValueError(f"features must have at least one state and one feature, got shape {Phi.shape}")
    P = _validate.array(P, "P", shape=(n, n), shape_text="(n_states, n_states)")
    if not (P.min() >= 0 and np.allclose(P.sum(axis=1), 1.0, rtol=0.0, atol=1e-9)):
        raise ValueError("P must be a transition matrix: non-negative entries, each row summing to 1")
    r = _validate.array(rewards, "rewards", shape=(n,), shape_text="(n_states,)")
    gamma = _validate.probability(gamma, "gamma", high_open=True, what="the discount")
    rho = _validate.array(sample_weights, "sample_weights", shape=(n,), shape_text="(n_states,)")
    if not (rho.min() >= 0 and rho.max() > 0):
        raise ValueError("sample_weights must be non-negative with at least one positive entry (sampling probability "
                         "times importance weight)")
    D = np.diag(rho)
    with np.errstate(over="ignore", invalid="ignore"):
        A = Phi.T @ D @ (Phi - gamma * P @ Phi)
        b = Phi.T @ D @ r
    if not (np.isfinite(A).all() and np.isfinite(b).all()):
        raise ValueError("features, rewards and sample_weights overflow float64 in the TD system; rescale them")
    try:
        w = np.linalg.solve(A, b)
    except np.linalg.LinAlgError:
        raise ValueError("the TD system Phi^T D (Phi - gamma P Phi) is singular: features are linearly dependent on the "
                         "states sample_weights gives weight") from None
    if not np.isfinite(w).all():
        raise ValueError("the TD fixed point overflows float64: features, rewards or sample_weights too large or too small")
    return w
