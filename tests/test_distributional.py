import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats

from dpgcore import distributional as D
from dpgcore import tabular


def _mdp_and_actions(rng, n, m, gamma, seed=0):
    mdp = tabular.random_mdp(seed=seed, n_states=n, action_dim=m, gamma=gamma)
    return mdp, rng.normal(size=(n, m))


def _closed_support(mdp, actions, n_atoms, margin=0.5):
    lo, hi = D.closed_support_bounds(tabular.exact_evaluation(mdp, actions).r, mdp.gamma)
    return D.categorical_support(lo - margin, hi + margin, n_atoms)


# ---------------------------------------------------------------- the projection


@pytest.mark.parametrize("n_atoms", [2, 11, 51])
def test_projection_keeps_mass_and_mean_inside_the_support_including_atoms_on_the_grid(rng, n_atoms):
    z = D.categorical_support(-3.0, 7.0, n_atoms)
    inside = rng.uniform(-3.0, 7.0, size=(4, 6, 20))
    on_grid = np.asarray(z)[rng.integers(0, n_atoms, size=(4, 6, 10))]  # targets exactly on atoms
    atoms = np.concatenate([inside, on_grid, np.full((4, 6, 1), -3.0), np.full((4, 6, 1), 7.0)], axis=-1)
    probs = rng.dirichlet(np.ones(atoms.shape[-1]), size=(4, 6))
    out = D.categorical_projection(atoms, probs, z)
    assert out.shape == (4, 6, n_atoms) and np.all(np.asarray(out) >= 0)
    # one weighted sum per atom in float64: rounding only, ~1e-15
    np.testing.assert_allclose(out.sum(-1), 1.0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(out @ z, np.sum(atoms * probs, -1), rtol=0, atol=1e-12 * 7.0)


def test_terminal_zero_targets_on_zero_to_hundred_keep_their_mass():
    # every terminal InvertedPendulum target is r = 0 on [0, 100]: the floor/ceil form drops all of it
    z = D.categorical_support(0.0, 100.0, 51)
    out = D.categorical_projection(jnp.zeros((8, 1)), jnp.ones((8, 1)), z)
    np.testing.assert_allclose(out[:, 0], 1.0, atol=1e-15)
    np.testing.assert_allclose(out.sum(-1), 1.0, atol=1e-15)
    # and r + gamma z for gamma = 1 lands on every atom: still mass 1 and the shifted mean
    atoms = 2.0 + z[None, :]
    probs = jnp.full((1, 51), 1 / 51)
    shifted = D.categorical_projection(atoms, probs, z)
    assert abs(float(shifted.sum()) - 1.0) < 1e-12


def test_projection_clips_targets_outside_the_support_to_the_end_atoms(rng):
    z = D.categorical_support(0.0, 10.0, 11)
    out = D.categorical_projection(np.array([-5.0, 25.0]), np.array([0.3, 0.7]), z)
    np.testing.assert_allclose(out[0], 0.3, atol=1e-15)
    np.testing.assert_allclose(out[-1], 0.7, atol=1e-15)
    assert abs(float(out.sum()) - 1.0) < 1e-15


def test_projection_is_idempotent(rng):
    z = D.categorical_support(-1.0, 2.0, 17)
    p = rng.dirichlet(np.ones(17), size=5)
    once = D.categorical_projection(jnp.broadcast_to(z, p.shape), p, z)
    np.testing.assert_allclose(once, p, atol=1e-14)  # a distribution already on the support is left alone


def test_projection_satisfies_pythagoras_in_cramer_distance(rng):
    # Rowland et al. (2018), Lemma 1: Pi is the l2-orthogonal projection onto distributions on the support
    z = D.categorical_support(-2.0, 3.0, 21)
    for _ in range(20):
        atoms = rng.uniform(-2.0, 3.0, size=15)
        p = rng.dirichlet(np.ones(15))
        q = rng.dirichlet(np.ones(21))
        proj = D.categorical_projection(atoms, p, z)
        lhs = D.cramer_distance(atoms, p, z, q) ** 2
        rhs = D.cramer_distance(atoms, p, z, proj) ** 2 + D.cramer_distance(z, proj, z, q) ** 2
        assert abs(float(lhs - rhs)) < 1e-12 * max(1.0, float(lhs))
        assert float(D.cramer_distance(atoms, p, z, proj)) <= float(D.cramer_distance(atoms, p, z, q)) + 1e-15


# ---------------------------------------------------------------- distances


def test_distances_match_scipy(rng):
    for _ in range(10):
        xp, xq = rng.normal(size=7), rng.normal(size=4) * 2
        pp, pq = rng.dirichlet(np.ones(7)), rng.dirichlet(np.ones(4))
        w1 = scipy.stats.wasserstein_distance(xp, xq, pp, pq)
        # scipy's energy distance is sqrt(2) times the l2 (Cramer) distance between the CDFs
        l2 = scipy.stats.energy_distance(xp, xq, pp, pq) / np.sqrt(2)
        # two exact finite sums: rounding only
        assert abs(float(D.wasserstein1(xp, pp, xq, pq)) - w1) < 1e-12
        assert abs(float(D.cramer_distance(xp, pp, xq, pq)) - l2) < 1e-12


def test_distances_batch_over_leading_axes(rng):
    z = D.categorical_support(0.0, 1.0, 5)
    p, q = rng.dirichlet(np.ones(5), size=(3, 2)), rng.dirichlet(np.ones(5), size=(3, 2))
    batched = D.cramer_distance(z, p, z, q)
    assert batched.shape == (3, 2)
    assert abs(float(batched[2, 1]) - float(D.cramer_distance(z, p[2, 1], z, q[2, 1]))) < 1e-15
    assert float(D.wasserstein1(z, p[0, 0], z, p[0, 0])) == 0.0


# ---------------------------------------------------------------- fixed points on finite MDPs


@pytest.mark.parametrize("n, m, gamma, n_atoms", [(1, 1, 0.5, 11), (5, 2, 0.9, 51), (12, 2, 0.95, 41)])
def test_categorical_fixed_point_mean_equals_value_on_a_closed_support(rng, n, m, gamma, n_atoms):
    mdp, actions = _mdp_and_actions(rng, n, m, gamma, seed=n)
    z = _closed_support(mdp, actions, n_atoms)
    eta = D.categorical_evaluation(mdp, actions, z)
    assert eta.shape == (n, n_atoms) and float(eta.min()) > -1e-12
    np.testing.assert_allclose(eta.sum(1), 1.0, atol=1e-12)
    V = tabular.value(mdp, actions)
    # a linear solve of size n (K - 1) in float64 vs one of size n: rounding, ~1e-13 on |V| ~ 10
    assert float(jnp.max(jnp.abs(D.categorical_mean(z, eta) - V))) < 1e-10
    # it is the fixed point, and iterating Pi T from anywhere reaches it
    np.testing.assert_allclose(D.categorical_bellman(mdp, actions, z, eta), eta, atol=1e-12)
    it = jnp.full((n, n_atoms), 1.0 / n_atoms)
    start = max(float(D.cramer_distance(z, it[s], z, eta[s])) for s in range(n))
    for _ in range(400):
        it = D.categorical_bellman(mdp, actions, z, it)
    # Pi T is a sqrt(gamma)-contraction in the sup-Cramer distance: after 400 steps at most sqrt(gamma)^400 of the
    # start (3.5e-5 at gamma = 0.95; the 1e-8 the old comment claimed does not follow). Deterministic: no sampling
    assert max(float(D.cramer_distance(z, it[s], z, eta[s])) for s in range(n)) <= np.sqrt(gamma) ** 400 * start + 1e-12
    assert float(jnp.max(jnp.abs(it - eta))) < 1e-6


def test_categorical_fixed_point_mean_is_biased_on_a_too_narrow_support(rng):
    mdp, actions = _mdp_and_actions(rng, 5, 2, 0.9)
    lo, hi = D.closed_support_bounds(tabular.exact_evaluation(mdp, actions).r, mdp.gamma)
    narrow = D.categorical_support(lo + 0.5 * (hi - lo), hi, 51)
    bias = D.categorical_mean(narrow, D.categorical_evaluation(mdp, actions, narrow)) - tabular.value(mdp, actions)
    assert float(jnp.max(jnp.abs(bias))) > 1e-2


def _sup(dist, eta1, eta2):
    return max(float(dist(a1, p1, a2, p2)) for a1, p1, a2, p2 in zip(*eta1, *eta2))


def _contraction(rng, n_states, n_atoms, gamma, seed, operator, distance):
    """The largest ratio sup-distance(T p, T q) / sup-distance(p, q) over 10 random pairs of distributions."""
    mdp, actions = _mdp_and_actions(rng, n_states, 2, gamma, seed=seed)
    z = _closed_support(mdp, actions, n_atoms)
    zs = jnp.broadcast_to(z, (n_states, n_atoms))
    worst = 0.0
    for _ in range(10):
        p, q = rng.dirichlet(np.ones(n_atoms), size=n_states), rng.dirichlet(np.ones(n_atoms), size=n_states)
        before = _sup(distance, (zs, p), (zs, q))
        after = _sup(distance, operator(mdp, actions, z, p, zs), operator(mdp, actions, z, q, zs))
        worst = max(worst, after / before)
    return worst, mdp.gamma


def test_projected_operator_contracts_by_sqrt_gamma_in_sup_cramer_and_no_better_bound_is_violated(rng):
    def projected(mdp, actions, z, p, zs):
        return zs, D.categorical_bellman(mdp, actions, z, p)

    worst, gamma = _contraction(rng, 6, 31, 0.8, 3, projected, D.cramer_distance)
    assert worst <= np.sqrt(gamma) * (1 + 1e-12)


def test_distributional_operator_contracts_by_gamma_in_sup_wasserstein(rng):
    def unprojected(mdp, actions, z, p, zs):
        return D.distributional_bellman(mdp, actions, z, p)

    worst, gamma = _contraction(rng, 5, 21, 0.7, 4, unprojected, D.wasserstein1)
    assert worst <= gamma * (1 + 1e-12)


def test_categorical_dpg_gradient_equals_tabular_dpg_gradient(rng):
    mdp, actions = _mdp_and_actions(rng, 5, 2, 0.9, seed=5)
    z = _closed_support(mdp, actions, 51, margin=3.0)
    # the critic's mean is Q exactly on a closed support, so both gradients are one number up to rounding
    g = D.categorical_dpg_gradient(mdp, actions, z)
    ref = tabular.dpg_gradient(mdp, actions)
    assert float(jnp.max(jnp.abs(g - ref) / jnp.maximum(jnp.abs(ref), 1e-3))) < 1e-9


def test_categorical_action_value_mean_matches_tabular_action_value(rng):
    mdp, actions = _mdp_and_actions(rng, 4, 2, 0.9, seed=6)
    z = _closed_support(mdp, actions, 41, margin=5.0)
    for s in range(4):
        a = actions[s] + 0.3 * rng.normal(size=2)
        p = D.categorical_action_value(mdp, actions, z, s, a)
        assert abs(float(p @ z) - float(tabular.action_value(mdp, actions, s, a))) < 1e-10


def test_fixed_point_variance_exceeds_the_true_variance_and_the_excess_shrinks_with_the_spacing(rng):
    mdp, actions = _mdp_and_actions(rng, 4, 1, 0.8, seed=7)
    _, var = D.return_moments(mdp, actions)
    excess = []
    for n_atoms in (11, 41, 161):
        z = _closed_support(mdp, actions, n_atoms)
        eta = D.categorical_evaluation(mdp, actions, z)
        excess.append(float(jnp.max((z**2) @ eta.T - (z @ eta.T) ** 2 - var)))
    assert excess[0] > excess[1] > excess[2] > 0  # the projection only ever spreads mass


def test_return_moments_match_monte_carlo(rng):
    mdp, actions = _mdp_and_actions(rng, 3, 1, 0.5, seed=8)
    V, var = D.return_moments(mdp, actions)
    ev = tabular.exact_evaluation(mdp, actions)
    P, r = np.asarray(ev.P), np.asarray(ev.r)
    n_ep, horizon = 40_000, 40  # 0.5^40 ~ 1e-12: truncation negligible
    s = np.zeros(n_ep, int)
    G = np.zeros(n_ep)
    for t in range(horizon):
        G += 0.5**t * r[s]
        u = rng.random(n_ep)
        s = (np.cumsum(P[s], axis=1) < u[:, None]).sum(1)
    # standard error of the mean sqrt(var / n) ~ 2.5e-3; 5 standard errors
    assert abs(G.mean() - float(V[0])) < 5 * np.sqrt(float(var[0]) / n_ep)
    # the sample variance within 5 of its standard errors, sqrt((m4 - m2^2) / n) from the sample: 0.5% of the
    # variance here (the 5% this replaces was 10 of them)
    centred = G - G.mean()
    m2, m4 = np.mean(centred**2), np.mean(centred**4)
    assert abs(m2 - float(var[0])) < 5 * np.sqrt((m4 - m2**2) / n_ep), (m2, float(var[0]))


# ---------------------------------------------------------------- n-step


def test_nstep_fixed_point_is_the_value_for_one_step_or_on_policy(rng):
    mdp, actions = _mdp_and_actions(rng, 6, 2, 0.9, seed=9)
    V = tabular.value(mdp, actions)
    behaviour = actions + rng.normal(size=actions.shape)
    assert float(jnp.max(jnp.abs(D.nstep_fixed_point(mdp, actions, behaviour, 1) - V))) < 1e-10
    for n in (2, 5):
        assert float(jnp.max(jnp.abs(D.nstep_fixed_point(mdp, actions, actions, n) - V))) < 1e-10


@pytest.mark.parametrize("n", [2, 3, 7])
def test_nstep_fixed_point_solves_the_nstep_operator_and_is_biased_off_policy(rng, n):
    mdp, actions = _mdp_and_actions(rng, 6, 2, 0.9, seed=10)
    behaviour = actions + rng.normal(size=actions.shape)
    Vn = D.nstep_fixed_point(mdp, actions, behaviour, n)
    # two routes (power sums and a solve vs Horner's rule): rounding only
    assert float(jnp.max(jnp.abs(D.nstep_value(mdp, actions, behaviour, n, Vn) - Vn))) < 1e-10
    assert float(jnp.max(jnp.abs(Vn - tabular.value(mdp, actions)))) > 1e-3


def _window_samples(mdp, target, behaviour, sigma, n, V, n_samples, key):
    """Monte Carlo n-step returns from every state: a = target[s] first, then n - 1 actions N(behaviour[s_t], sigma^2),
    then gamma^n V(s_n); ``(n_states, n_samples)``."""
    n_states, m = target.shape
    s = jnp.repeat(jnp.arange(n_states), n_samples)
    total, discount = jnp.zeros(s.shape), 1.0
    reward = jax.vmap(mdp.reward)
    transition = jax.vmap(mdp.transition)
    for t in range(n):
        key, k_noise, k_next = jax.random.split(key, 3)
        a = jnp.asarray(target)[s] if t == 0 else jnp.asarray(behaviour)[s] + sigma * jax.random.normal(k_noise, (s.shape[0], m))
        total = total + discount * reward(s, a)
        s = jax.random.categorical(k_next, jnp.log(transition(s, a)))
        discount *= mdp.gamma
    return np.asarray(total + discount * jnp.asarray(V)[s]).reshape(n_states, n_samples)


@pytest.mark.parametrize("n", [1, 3])
def test_nstep_value_with_a_gaussian_behaviour_matches_monte_carlo_windows(rng, n):
    mdp, actions = _mdp_and_actions(rng, 5, 2, 0.9, seed=12)
    V = rng.normal(size=5) * 3
    sigma = 0.6
    exact = np.asarray(D.nstep_value(mdp, actions, actions, n, V, behaviour_sigma=sigma))
    G = _window_samples(mdp, actions, actions, sigma, n, V, 100_000, jax.random.key(3))
    # the sample mean of 1e5 windows per state: within 5 standard errors of the exact (quadrature) expectation
    stderr = G.std(axis=1) / np.sqrt(G.shape[1])
    assert np.all(np.abs(G.mean(axis=1) - exact) < 5 * stderr), (G.mean(axis=1) - exact, stderr)


def test_gaussian_behaviour_model_is_converged_and_tends_to_the_deterministic_one(rng):
    mdp, actions = _mdp_and_actions(rng, 6, 2, 0.9, seed=13)
    P20, r20 = D.behaviour_model(mdp, actions, 0.3)
    P40, r40 = D.behaviour_model(mdp, actions, 0.3, n_points=40)
    # quadrature: quadratic rewards exact at any rule, softmax transitions converged at 20 nodes for sigma = 0.3
    # (measured 2e-15; at sigma = 0.5 it is 1e-10 and 40 nodes are needed): rounding only
    assert float(jnp.max(jnp.abs(P20 - P40))) < 1e-13 and float(jnp.max(jnp.abs(r20 - r40))) < 1e-13
    P60, P120 = (D.behaviour_model(mdp, actions, 0.5, n_points=k)[0] for k in (60, 120))
    assert float(jnp.max(jnp.abs(P60 - P120))) < 1e-13
    np.testing.assert_allclose(P20.sum(axis=1), 1.0, rtol=0, atol=1e-13)
    ev = tabular.exact_evaluation(mdp, actions)
    P0, r0 = D.behaviour_model(mdp, actions, 1e-5)
    # the expectation differs from the point value at second order in sigma: ~1e-10 here
    assert float(jnp.max(jnp.abs(P0 - ev.P))) < 1e-8 and float(jnp.max(jnp.abs(r0 - ev.r))) < 1e-8


def test_gaussian_noise_around_the_target_biases_nstep_values_at_second_order_and_tends_to_the_mixed_value(rng):
    mdp, actions = _mdp_and_actions(rng, 6, 1, 0.9, seed=3)
    J = float(mdp.mu0 @ tabular.value(mdp, actions))
    bias = lambda n, sigma: float(mdp.mu0 @ D.nstep_fixed_point(mdp, actions, actions, n, behaviour_sigma=sigma)) - J  # noqa: E731
    assert abs(bias(1, 0.5)) < 1e-12  # one step: the target's own action, no bias at any sigma
    # zero-mean noise: no first-order term, so bias / sigma^2 settles as sigma -> 0 (changes by O(sigma^2))
    c1, c2 = bias(5, 0.01) / 0.01**2, bias(5, 0.02) / 0.02**2
    assert abs(c1) > 1e-3 and abs(c2 - c1) < 1e-2 * abs(c1), (c1, c2)
    assert abs(bias(5, 0.4)) > abs(bias(2, 0.4)) > 0  # grows with n
    # n -> infinity: act by mu once, then by the behaviour, r_mu + gamma P_mu V^beta (gamma^400: 1e-18)
    ev = tabular.exact_evaluation(mdp, actions)
    mixed = ev.r + mdp.gamma * ev.P @ tabular.gaussian_value(mdp, actions, 0.4)
    assert float(jnp.max(jnp.abs(D.nstep_fixed_point(mdp, actions, actions, 400, behaviour_sigma=0.4) - mixed))) < 1e-10


def _stream(rng, T, K):
    term = rng.random(T) < 0.1
    trunc = (rng.random(T) < 0.1) & ~term
    return rng.uniform(0.0, 1.0, T), term, trunc, rng.dirichlet(np.ones(K), size=T)


@pytest.mark.parametrize("n", [1, 3, 6])
def test_nstep_categorical_targets_have_the_scalar_nstep_targets_as_means(rng, n):
    from dpgcore.rl import nstep as rl_nstep

    z = D.categorical_support(0.0, 60.0, 31)  # rewards in [0, 1], gamma 0.95: every target atom stays inside
    r, term, trunc, p = _stream(rng, 80, 31)
    Y = np.asarray(D.nstep_categorical_targets(r, term, trunc, p, z, 0.95, n))
    assert Y.shape == (80, 31) and np.all(Y >= 0)
    np.testing.assert_allclose(Y.sum(axis=1), 1.0, rtol=0, atol=1e-12)
    # the projection keeps the mean inside the support: E Y_t is the scalar n-step target with next values E Z'
    # (rl.nstep.nstep_targets, an independent implementation); float64 sums of ~30 terms of size 60: 1e-11
    expected = rl_nstep.nstep_targets(r, term, trunc, p @ np.asarray(z), 0.95, n)
    np.testing.assert_allclose(Y @ np.asarray(z), expected, rtol=0, atol=1e-11)
    # a window that ends in a termination is the projection of a point mass at its discounted rewards
    t = int(np.flatnonzero(term)[0])
    np.testing.assert_allclose(Y[t], np.asarray(D.categorical_projection(np.array([r[t]]), np.ones(1), z)), rtol=0, atol=1e-15)


def test_nstep_categorical_targets_match_monte_carlo_returns_projected(rng):
    z = D.categorical_support(-1.0, 8.0, 19)  # narrow: some target atoms are clipped at 8
    r, term, trunc, p = _stream(rng, 12, 19)
    Y = np.asarray(D.nstep_categorical_targets(r, term, trunc, p, z, 0.9, 4))
    # the projection is linear in the law: Y_t = E[Pi delta_G], G = R_t + discount_t Z', Z' ~ next_probs at the window's end
    n_samples, zz = 40_000, np.asarray(z)
    for t in (0, 5, 11):
        R, m, last = 0.0, 0, t
        while True:
            R += 0.9**m * r[t + m]
            m += 1
            last = t + m - 1
            if term[last] or trunc[last] or m == 4 or t + m == 12:
                break
        G = R + (0.0 if term[last] else 0.9**m) * zz[rng.choice(19, size=n_samples, p=p[last])]
        single = np.asarray(D.categorical_projection(G[:, None], np.ones((n_samples, 1)), z))
        stderr = single.std(axis=0) / np.sqrt(n_samples)
        assert np.all(np.abs(single.mean(axis=0) - Y[t]) <= 5 * stderr + 1e-12), t


# ---------------------------------------------------------------- errors


def test_bad_inputs_raise_one_line_value_errors():
    z = D.categorical_support(0.0, 1.0, 5)
    with pytest.raises(ValueError, match="v_min < v_max"):
        D.categorical_support(1.0, 0.0, 5)
    with pytest.raises(ValueError, match="v_min must be a finite number, got nan"):
        D.categorical_support(float("nan"), 1.0, 5)
    with pytest.raises(ValueError, match="n_atoms"):
        D.categorical_support(0.0, 1.0, 1)
    with pytest.raises(ValueError, match="uniformly spaced"):
        D.categorical_projection(np.zeros(1), np.ones(1), np.array([0.0, 0.1, 1.0]))
    with pytest.raises(ValueError, match="same last axis"):
        D.categorical_projection(np.zeros(3), np.ones(2), z)
    with pytest.raises(ValueError, match="finite"):
        D.categorical_projection(np.array([np.nan]), np.ones(1), z)
    with pytest.raises(ValueError, match="n must be an integer"):
        mdp = tabular.random_mdp()
        D.nstep_fixed_point(mdp, np.zeros((5, 2)), np.zeros((5, 2)), 0)


def test_projection_is_differentiable_under_jit():
    z = D.categorical_support(0.0, 10.0, 11)
    mean = jax.jit(lambda x: D.categorical_projection(x, jnp.ones(1), z) @ z)
    assert abs(float(jax.grad(lambda x: mean(x))(jnp.array([3.3]))[0]) - 1.0) < 1e-12


# ---------------------------------------------------------------- the grid's blur, exactly (notebook 11, Exercise 11.4)


def _added_variance(mdp, actions, support, eta):
    """a(s): the variance Pi adds at s, second moment after the projection minus before (the means agree inside)."""
    ev = tabular.exact_evaluation(mdp, actions)
    z = np.asarray(support)
    added = []
    for s in range(mdp.n_states):
        atoms, mass = float(ev.r[s]) + mdp.gamma * z, np.asarray(ev.P[s] @ eta)  # the target r + gamma Z(S'), before Pi
        projected = np.asarray(D.categorical_projection(atoms, mass, support))
        added.append(projected @ z**2 - mass @ atoms**2)
    return np.asarray(added)


@pytest.mark.parametrize("n, m, gamma, n_atoms", [(4, 1, 0.9, 11), (6, 2, 0.95, 31), (3, 1, 0.5, 7)])
def test_fixed_point_variance_excess_solves_its_own_bellman_equation_and_stays_under_the_bound(rng, n, m, gamma, n_atoms):
    mdp, actions = _mdp_and_actions(rng, n, m, gamma, seed=n_atoms)
    z = _closed_support(mdp, actions, n_atoms)
    eta = np.asarray(D.categorical_evaluation(mdp, actions, z))
    _, var = D.return_moments(mdp, actions)
    zz = np.asarray(z)
    excess = eta @ zz**2 - (eta @ zz) ** 2 - np.asarray(var)
    a = _added_variance(mdp, actions, z, eta)
    P = np.asarray(tabular.exact_evaluation(mdp, actions).P)
    # e = gamma^2 P e + a: two float64 linear solves of a few states, rounding ~1e-13 of the variances
    assert np.max(np.abs(excess - np.linalg.solve(np.eye(n) - gamma**2 * P, a))) <= 1e-10 * max(1.0, np.max(np.abs(var)))
    dz = float(zz[1] - zz[0])
    assert np.all(a >= -1e-12) and np.all(a <= dz**2 / 4 + 1e-12)  # each split adds (x - z_k)(z_{k+1} - x) <= dz^2/4
    assert np.all(excess >= -1e-10) and np.all(excess <= D.variance_excess_bound(dz, gamma))
    assert D.variance_excess_bound(dz, gamma) == pytest.approx(dz**2 / (4 * (1 - gamma**2)), rel=1e-15)


def test_variance_excess_bound_refuses_a_bad_spacing_or_discount():
    with pytest.raises(ValueError, match="spacing"):
        D.variance_excess_bound(0.0, 0.9)
    with pytest.raises(ValueError, match="gamma"):
        D.variance_excess_bound(0.1, 1.0)
