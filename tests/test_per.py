import numpy as np
import pytest
import scipy.stats

from dpgcore.rl.per import PrioritizedSampler, SumTree, beta_schedule, importance_weights


def _oracle(leaves, u):
    return np.searchsorted(np.cumsum(leaves), u, side="right")


@pytest.mark.parametrize("capacity", [1, 2, 7, 64, 1000])
def test_find_equals_the_cumsum_searchsorted_oracle_exactly_on_integer_priorities(rng, capacity):
    tree = SumTree(capacity)
    leaves = rng.integers(0, 5, size=capacity).astype(float)
    leaves[rng.integers(capacity)] = 3.0  # at least one positive leaf
    tree.set(np.arange(capacity), leaves)
    # integer sums are exact in float64, so every boundary u = cumsum[i] is tested exactly, ties included
    u = np.concatenate([np.arange(int(leaves.sum())), rng.uniform(0, leaves.sum(), size=500)])
    np.testing.assert_array_equal(tree.find(u), _oracle(leaves, u))
    assert tree.total == leaves.sum()


def test_find_equals_the_oracle_on_random_float_priorities(rng):
    tree = SumTree(777)
    leaves = rng.exponential(size=777)
    tree.set(np.arange(777), leaves)
    u = rng.uniform(0, tree.total, size=20_000)
    np.testing.assert_array_equal(tree.find(u), _oracle(leaves, u))


def test_batched_set_recomputes_the_sums_exactly_after_many_overwrites(rng):
    tree = SumTree(100)
    leaves = np.zeros(100)
    for _ in range(200):
        idx = rng.integers(0, 100, size=17)
        idx = np.unique(idx)
        vals = rng.exponential(size=idx.shape)
        tree.set(idx, vals)
        leaves[idx] = vals
    np.testing.assert_array_equal(tree.leaves, leaves)
    # the root is recomputed from its children, not updated by differences: it matches a fresh tree bit for bit
    fresh = SumTree(100)
    fresh.set(np.arange(100), leaves)
    assert tree.total == fresh.total
    assert abs(tree.total - leaves.sum()) < 1e-12 * leaves.sum()


def test_zero_priority_leaves_are_never_found(rng):
    tree = SumTree(50)
    leaves = np.where(rng.random(50) < 0.5, 0.0, rng.exponential(size=50))
    tree.set(np.arange(50), leaves)
    found = tree.find(rng.uniform(0, tree.total, size=10_000))
    assert np.all(leaves[found] > 0)


def test_sampling_frequencies_pass_a_chi_square_test_against_priorities():
    rng = np.random.default_rng(12345)  # fixed seed: the test is deterministic
    n, draws = 40, 350_000
    priorities = rng.uniform(0.1, 3.0, size=n)
    tree = SumTree(n)
    tree.set(np.arange(n), priorities)
    idx = tree.find(rng.uniform(0, tree.total, size=draws))
    observed = np.bincount(idx, minlength=n)
    expected = draws * priorities / priorities.sum()
    _, p_value = scipy.stats.chisquare(observed, expected)
    # a right tree makes the p-value uniform, so the bar is the chance that a new numpy's stream fails the test:
    # 1e-6, the suite's 5-sigma bounds (the 1e-3 this replaces was 1 in 1000). 350 000 draws instead of 200 000
    # keep the detectable error: a leaf of average share off by ~8% relative fails half the time at either setting
    assert p_value > 1e-6


def test_stratified_sampler_frequencies_match_priorities_to_the_alpha():
    rng = np.random.default_rng(7)
    sampler = PrioritizedSampler(30, alpha=0.6, eps=1e-3)
    sampler.add(np.arange(30))
    td = rng.exponential(size=30)
    sampler.update(np.arange(30), td)
    counts = np.zeros(30)
    p = (td + 1e-3) ** 0.6
    share = p / p.sum()
    for _ in range(500):
        idx, w = sampler.sample(rng, (8, 32), beta=0.4)
        assert idx.shape == w.shape == (8, 32) and w.dtype == np.float32
        rows = np.array([np.bincount(row, minlength=30) for row in idx])
        # exact, for any random stream: one draw per stratum of width total/32, so an item of share q gets its full
        # strata plus at most the two it straddles: |count - 32 q| < 2 in every row (1.84 at most over 200 seeds)
        assert np.all(np.abs(rows - 32 * share) < 2), np.abs(rows - 32 * share).max()
        counts += rows.sum(0)
    expected = counts.sum() * share
    # stratification makes the counts less variable than multinomial, so the chi-square test is conservative:
    # over 200 seeds the smallest p-value was 0.81, so the bar of 0.001 does not fail by chance
    assert scipy.stats.chisquare(counts, expected)[1] > 0.001


def test_new_items_get_the_maximum_priority():
    sampler = PrioritizedSampler(10, alpha=1.0, eps=0.0 + 1e-6)
    sampler.add(np.arange(3))
    sampler.update(np.array([0, 1, 2]), np.array([0.5, 4.0, 1.0]))
    sampler.add(np.array([3]))
    assert sampler.tree.get(np.array([3]))[0] == max(sampler.tree.get(np.arange(3)))
    assert sampler.size == 4


def test_importance_weights_restore_the_uniform_mean_in_expectation(rng):
    # E_{i ~ P}[w_i g_i] with unnormalised w_i = 1/(N P(i)) is the uniform mean of g: an exact identity
    n = 25
    p = rng.exponential(size=n)
    P = p / p.sum()
    g = rng.normal(size=n)
    w = importance_weights(P, n, beta=1.0) * np.max(1.0 / (n * P))  # undo the normalisation by the largest
    assert abs(np.sum(P * w * g) - g.mean()) < 1e-14
    w_normalised = importance_weights(P, n, beta=0.5)
    assert w_normalised.max() == 1.0 and np.all(w_normalised > 0)
    assert np.allclose(importance_weights(P, n, beta=0.0), 1.0)
    # a few of the buffer's items, normalised by the buffer's smallest probability: the same weights
    assert np.array_equal(importance_weights(P[:5], n, beta=0.7, min_prob=P.min()), importance_weights(P, n, beta=0.7)[:5])
    with pytest.raises(ValueError, match="min_prob"):
        importance_weights(P, n, beta=0.7, min_prob=2 * P.min())


def test_the_tree_keeps_the_minimum_of_the_written_leaves_through_overwrites(rng):
    tree = SumTree(13)
    assert tree.minimum == np.inf
    values = np.zeros(13)
    for _ in range(200):
        idx = rng.integers(0, 13, size=rng.integers(1, 6))
        new = rng.exponential(size=idx.size) + 1e-3
        tree.set(idx, new)
        for i, v in zip(idx, new):  # a repeated index keeps its last value
            values[i] = v
        written = values[values > 0]
        assert tree.minimum == written.min()


def test_at_beta_one_every_item_has_the_same_frequency_times_weight():
    # stratified draws of batches of 4 from 12 priorities spread 0.09-11 (alpha = 1): item i is drawn with
    # frequency P(i) and weighted P_min / P(i), so frequency x mean weight is P_min for every item. 10^7
    # draws: the least likely item is hit ~1.2e5 times, a relative standard error of 0.3%, so a 2% spread
    # needs deviations of over 4 of them (measured 0.75%). The batch-max normalisation the library used
    # before, tried on the same draws, is far from constant (measured max/min 31): it fails this test.
    priorities = np.geomspace(0.09, 11, 12)
    sampler = PrioritizedSampler(12, alpha=1.0, eps=1e-6)
    sampler.add(np.arange(12))
    sampler.update(np.arange(12), priorities - sampler.eps)
    rng = np.random.default_rng(2026)
    weighted, batch_max = np.zeros(12), np.zeros(12)
    P = sampler.tree.leaves / sampler.tree.total
    for _ in range(10):
        idx, w = sampler.sample(rng, (250_000, 4), beta=1.0)
        weighted += np.bincount(idx.ravel(), weights=w.ravel().astype(np.float64), minlength=12)
        raw = 1.0 / (12 * P[idx])
        batch_max += np.bincount(idx.ravel(), weights=(raw / raw.max(axis=1, keepdims=True)).ravel(), minlength=12)
    spread = weighted.max() / weighted.min() - 1
    assert spread <= 0.02, f"frequency x mean weight differs by {spread:.1%} across items at beta = 1"
    assert batch_max.max() / batch_max.min() > 1.2  # the same measurement tells the batch-max normalisation apart
    assert np.isclose(weighted.mean() / 1e7, P.min(), rtol=0.02)  # the constant is P_min (per draw)


def test_beta_is_annealed_linearly_to_one():
    assert beta_schedule(0, 100, 0.4) == 0.4
    assert abs(beta_schedule(50, 100, 0.4) - 0.7) < 1e-15
    assert beta_schedule(100, 100, 0.4) == 1.0 == beta_schedule(500, 100, 0.4)


def test_bad_inputs_raise_value_errors():
    tree = SumTree(4)
    with pytest.raises(ValueError, match="capacity"):
        SumTree(0)
    with pytest.raises(ValueError, match="idx must lie"):
        tree.set(np.array([4]), np.array([1.0]))
    with pytest.raises(ValueError, match=">= 0"):
        tree.set(np.array([0]), np.array([np.nan]))
    with pytest.raises(ValueError, match="positive total"):
        tree.find(np.array([0.0]))
    tree.set(np.arange(4), np.ones(4))
    with pytest.raises(ValueError, match=r"\[0, total\)"):
        tree.find(np.array([4.0]))
    with pytest.raises(ValueError, match="alpha"):
        PrioritizedSampler(4, alpha=1.5)
