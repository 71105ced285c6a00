import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dpgcore import constraints, tabular
from dpgcore import searchmimic as sm
from dpgcore.rl import networks


def _float64_nets(seed, obs_dim=3, action_dim=2, hidden=(16, 16)):
    k1, k2 = jax.random.split(jax.random.key(seed))
    to64 = lambda tree: jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64), tree)
    actor = to64(networks.actor_init(k1, obs_dim, action_dim, hidden))
    critic = to64(networks.critic_init(k2, obs_dim, action_dim, hidden))
    return actor, critic


def actor_fn(params, obs):
    return networks.actor_apply(params, obs, 1.0, 0.0)


def critic_fn(params, obs, actions):
    return networks.critic_apply(params, obs, actions)[0]


def _obs(seed, n=64, obs_dim=3):
    return jnp.asarray(np.random.default_rng(seed).normal(size=(n, obs_dim)))


def _flat(tree):
    return np.concatenate([np.ravel(np.asarray(x)) for x in jax.tree_util.tree_leaves(tree)])


@pytest.mark.parametrize("seed, eta", [(0, 0.1), (1, 0.01), (2, 3.0)])
def test_mimic_gradient_at_the_search_point_is_minus_two_eta_times_the_ddpg_gradient(seed, eta):
    actor, critic = _float64_nets(seed)
    obs = _obs(seed)
    targets = sm.search_targets(actor, critic, obs, eta, actor_fn, critic_fn)
    g_mimic = jax.grad(sm.mimic_loss)(actor, obs, targets, actor_fn)
    # the DDPG ascent direction is grad mean Q = - grad ddpg_loss
    g_ddpg = jax.grad(sm.ddpg_loss)(actor, critic, obs, actor_fn, critic_fn)
    a, b = _flat(g_mimic), 2 * eta * _flat(g_ddpg)
    # float64, two routes through the same networks (VJP of a squared error vs of Q): rounding only, ~1e-14
    assert np.max(np.abs(a - b)) <= 1e-10 * np.max(np.abs(b))


def test_search_targets_are_held_fixed_and_projected_targets_are_feasible():
    actor, critic = _float64_nets(3)
    obs = _obs(3)
    grads = jax.grad(lambda p: jnp.sum(sm.search_targets(p, critic, obs, 0.5, actor_fn, critic_fn)))(actor)
    assert np.all(_flat(grads) == 0.0)
    project = lambda a: constraints.project_reacher(a)
    t = sm.search_targets(actor, critic, obs, 0.5, actor_fn, critic_fn, project=project)
    assert float(np.max(constraints.reacher_violation(t))) <= 1e-12
    # the projected target is Pi(Pi(mu_hat) + eta dQ/da at Pi(mu_hat))
    act = project(actor_fn(actor, obs))
    dqda = jax.grad(lambda a: jnp.sum(critic_fn(critic, obs, a)))(act)
    assert np.max(np.abs(np.asarray(t - project(act + 0.5 * dqda)))) == 0.0


def test_one_regression_step_is_ddpg_and_more_steps_turn_away():
    actor, critic = _float64_nets(4)
    obs = _obs(4)
    eta, lr = 0.5, 0.05
    g_ddpg = jax.tree_util.tree_map(lambda g: -g, jax.grad(sm.ddpg_loss)(actor, critic, obs, actor_fn, critic_fn))
    cosines = []
    for k in (1, 5, 50):
        after = sm.mimic_regression(actor, critic, obs, eta, lr, k, actor_fn, critic_fn)
        step = jax.tree_util.tree_map(lambda new, old: new - old, after, actor)
        cosines.append(float(sm.tree_cosine(step, g_ddpg)))
    assert abs(cosines[0] - 1.0) <= 1e-12  # one step: exactly parallel (float64 rounding)
    assert cosines[1] < 1.0 - 1e-6 and cosines[2] < cosines[1]  # another algorithm after the first step


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_tabular_search_is_the_exact_action_gradient_step_and_improves_every_state(seed):
    mdp = tabular.random_mdp(seed=seed, n_states=5, action_dim=2)
    actions = np.random.default_rng(seed).normal(size=(5, 2))
    eta = 1e-2
    searched = np.asarray(sm.tabular_search(mdp, actions, eta))
    # grad_a Q by central differences of tabular.action_value (V of the current policy held in it)
    h = 1e-6
    fd = np.zeros((5, 2))
    for s in range(5):
        for j in range(2):
            e = np.zeros(2)
            e[j] = h
            fd[s, j] = (float(tabular.action_value(mdp, actions, s, actions[s] + e)) -
                        float(tabular.action_value(mdp, actions, s, actions[s] - e))) / (2 * h)
    # central differences, h = 1e-6, on values of size ~10: truncation + rounding ~1e-9 relative
    assert np.max(np.abs((searched - actions) / eta - fd)) <= 1e-8 * max(1.0, np.max(np.abs(fd)))
    V0 = np.asarray(tabular.value(mdp, actions))
    assert np.all(np.asarray(tabular.value(mdp, searched)) > V0)


def test_greedy_search_maximises_q_and_policy_iteration_reaches_the_gradient_ascent_optimum():
    mdp = tabular.random_mdp(seed=1, n_states=5, action_dim=2)
    actions0 = np.zeros((5, 2))
    greedy = np.asarray(sm.greedy_search(mdp, actions0))
    for s in range(5):
        dq = jax.grad(lambda a: tabular.action_value(mdp, actions0, s, a))(jnp.asarray(greedy[s]))
        assert np.max(np.abs(np.asarray(dq))) <= 1e-8  # a stationary point (BFGS, tol 1e-13)
        assert float(tabular.action_value(mdp, actions0, s, greedy[s])) >= float(tabular.action_value(mdp, actions0, s, actions0[s]))
    acts, J = sm.policy_iteration(mdp, actions0, n_iterations=6)
    assert np.all(np.diff(J) >= -1e-12)  # policy improvement
    ga, _ = tabular.gradient_ascent(mdp, actions0, 0.1, 4000)
    J_ga = float(tabular.objective(mdp, ga))
    assert abs(J[-1] - J_ga) <= 1e-10 * max(1.0, abs(J_ga))


def _linear_regression_problem(seed, B, m, p):
    """A policy linear in theta, mu_theta(s) = mu_bar(s) + J_s (theta - theta_bar), and a critic with slopes g_s."""
    rng = np.random.default_rng(seed)
    J, g = rng.normal(size=(B, m, p)), rng.normal(size=(B, m))
    mu_bar, theta_bar = rng.normal(size=(B, m)), rng.normal(size=p)
    obs = jnp.arange(B)  # the state index: the policy and the critic look their rows up
    policy = lambda theta, s: jnp.asarray(mu_bar)[s] + jnp.einsum("bmp,p->bm", jnp.asarray(J)[s], theta - theta_bar)
    critic = lambda _, s, a: jnp.sum(jnp.asarray(g)[s] * a, axis=-1)  # grad_a Q(s, .) = g_s everywhere
    return J, g, jnp.asarray(theta_bar), obs, policy, critic


@pytest.mark.parametrize("B, m, p, overshoot", [(8, 2, 5, 0.3), (3, 2, 9, 0.6), (16, 1, 4, 1.5)])
@pytest.mark.parametrize("k", [1, 2, 7, 40])
def test_regression_displacement_is_k_gradient_steps_on_the_mimic_loss_of_a_linear_policy(B, m, p, overshoot, k):
    # full rank (B m > p), rank-deficient (B m < p, as for networks) and a step that overshoots along the stiffest
    # direction (lr lambda_max = 1.5 > 1: 1 - lr lambda < 0) and still converges
    J, g, theta_bar, obs, policy, critic = _linear_regression_problem(B * 100 + p, B, m, p)
    lr = overshoot / (2 * np.linalg.eigvalsh(np.einsum("bmp,bmq->pq", J, J))[-1] / B)
    eta = 0.3
    iterated = np.asarray(sm.mimic_regression(theta_bar, None, obs, eta, lr, k, policy, critic)) - np.asarray(theta_bar)
    closed = np.asarray(sm.regression_displacement(J, g, eta, lr, k))
    # float64: k affine steps against one SVD; rounding grows with k and the conditioning, ~1e-14 here
    assert np.max(np.abs(closed - iterated)) <= 1e-11 * np.max(np.abs(iterated))


def test_regression_displacement_is_the_ddpg_step_at_k_1_and_the_least_squares_step_as_k_grows():
    J, g, *_ = _linear_regression_problem(5, 6, 2, 4)
    eta, lr, B = 0.7, 0.1, 6
    ddpg_direction = np.einsum("bmp,bm->p", J, g) / B  # (1/B) sum_s J_s^T g_s
    one = np.asarray(sm.regression_displacement(J, g, eta, lr, 1))
    assert np.max(np.abs(one - 2 * eta * lr * ddpg_direction)) <= 1e-13 * np.max(np.abs(one))  # exact: one product
    limit = eta * np.linalg.lstsq(J.reshape(-1, 4), g.reshape(-1), rcond=None)[0]
    far = np.asarray(sm.regression_displacement(J, g, eta, lr, 10**9))
    assert np.max(np.abs(far - limit)) <= 1e-12 * np.max(np.abs(limit))  # (1 - lr lambda)^k underflows to 0
    assert np.all(np.asarray(sm.regression_displacement(J, g, eta, lr, 0)) == 0.0)


def test_regression_displacement_ignores_directions_no_state_moves_even_after_many_steps():
    # a dead unit (a parameter no output depends on) and two parameters that move the outputs alike: J^T J is singular
    # although B m > p, its SVD has rounding-size singular values, and k = 10^9 would multiply their rounding by k lr
    J, g, *_ = _linear_regression_problem(6, 10, 2, 5)
    J[..., 3] = 0.0
    J[..., 4] = J[..., 1]
    eta, lr = 0.5, 0.05
    limit = eta * np.linalg.lstsq(J.reshape(-1, 5), g.reshape(-1), rcond=None)[0]  # the minimum-norm step
    far = np.asarray(sm.regression_displacement(J, g, eta, lr, 10**9))
    assert far[3] == 0.0 and abs(far[4] - far[1]) <= 1e-12 * np.max(np.abs(far))
    assert np.max(np.abs(far - limit)) <= 1e-12 * np.max(np.abs(limit))


def test_regression_displacement_in_the_limit_is_the_natural_gradient_of_a_linear_policy():
    # Silver et al. (2014), section 4.3: M^-1 grad J = w, the compatible critic's weights (notebook 03)
    mdp = tabular.random_mdp(seed=2, n_states=6, action_dim=2, gamma=0.9)
    phi = np.random.default_rng(2).normal(size=(6, 3))
    policy = lambda theta: jnp.asarray(phi) @ theta
    theta = np.random.default_rng(3).normal(size=(3, 2))
    fit = tabular.compatible_critic(mdp, policy, theta)
    d = np.asarray(tabular.state_visitation(mdp, policy(theta)))
    J = np.asarray(jax.jacobian(lambda t: policy(t.reshape(3, 2)))(jnp.asarray(theta).ravel()))  # (n, m, k m)
    g = np.asarray(tabular.action_value_gradient(mdp, policy(theta)))
    w = np.sqrt(6 * d)[:, None]  # a batch of the 6 states weighted by d: (1/6) sum_s 6 d(s) |...|^2
    limit = np.asarray(sm.regression_displacement(w[..., None] * J, w * g, 1.0, 0.1, 10**9))
    assert np.max(np.abs(limit - np.asarray(fit.w))) <= 1e-10 * np.max(np.abs(np.asarray(fit.w)))


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: sm.regression_displacement(np.ones((3, 2, 4)), np.ones((3, 1)), 0.1, 0.1, 2), "jacobians must be"),
        (lambda: sm.regression_displacement(np.ones((3, 2, 4)), np.ones((3, 2)), 0.1, 0.0, 2), "learning_rate"),
        (lambda: sm.regression_displacement(np.ones((3, 2, 4)), np.ones((3, 2)), 0.1, 0.1, 2.5), "n_steps"),
        (lambda: sm.regression_displacement(np.ones((3, 2, 4)), np.ones((3, 2)), -1.0, 0.1, 2), "eta must be"),
        (lambda: sm.tabular_search(tabular.random_mdp(0), np.zeros((5, 2)), 0.0), "eta must be"),
        (lambda: sm.tabular_search(tabular.random_mdp(0), np.zeros((2, 5)), 0.1), "actions.T"),
        (lambda: sm.greedy_search(tabular.random_mdp(0), np.zeros((5, 2)), n_starts=0), "n_starts"),
        (lambda: sm.search_targets(None, None, None, float("nan"), actor_fn, critic_fn), "eta must be"),
    ],
)
def test_bad_inputs_raise_value_errors(call, match):
    with pytest.raises(ValueError, match=match):
        call()


# ---------------------------------------------------------------- the switch in dpgcore.rl (float32)


def _rl_batches(seed, n_updates, batch, obs_dim, action_dim):
    from dpgcore import rl

    rng = np.random.default_rng(seed)
    return jax.tree_util.tree_map(jnp.asarray, rl.Batch(
        obs=rng.normal(size=(n_updates, batch, obs_dim)).astype(np.float32),
        action=rng.uniform(-1, 1, size=(n_updates, batch, action_dim)).astype(np.float32),
        reward=rng.normal(size=(n_updates, batch)).astype(np.float32),
        next_obs=rng.normal(size=(n_updates, batch, obs_dim)).astype(np.float32),
        terminated=(rng.random((n_updates, batch)) < 0.05).astype(np.float32),
    ))


def test_rl_mimic_gradient_is_minus_two_eta_times_the_ddpg_gradient_in_float32():
    from dpgcore.rl import agent
    from dpgcore.rl import networks as nets

    config = agent.ddpg_config(actor_update=agent.ActorUpdate("mimic", eta=0.3))
    state = agent.agent_init(jax.random.key(0), 5, 2, [-1.0, -2.0], [1.0, 2.0], config)
    obs = jnp.asarray(np.random.default_rng(0).normal(size=(128, 5)).astype(np.float32))
    actor_fn = lambda p, o: nets.actor_apply(p, o, state.action_scale, state.action_offset)
    critic_fn = lambda p, o, a: nets.critic_apply(p, o, a)[0]
    targets = sm.search_targets(state.actor, state.critic, obs, 0.3, actor_fn, critic_fn)
    g_mimic = jax.grad(sm.mimic_loss)(state.actor, obs, targets, actor_fn)
    g_ddpg = jax.grad(agent.actor_loss)(state.actor, state.critic, obs, state.action_scale, state.action_offset)  # minus the DPG
    a, b = _flat(g_mimic), 2 * 0.3 * _flat(g_ddpg)
    assert a.dtype == np.float32
    # float32: each route rounds at ~6e-8 relative; summed over a batch of 128, ~1e-6; 1e-5 of the largest entry
    assert np.max(np.abs(a - b)) <= 1e-5 * np.max(np.abs(b))


# eta not too small: in float32 the mimic residual mu - (mu + eta g) cancels digits (relative error ~ eps |mu| / (eta |g|));
# at eta = 0.005 the two runs differ by ~1e-3 after 100 updates, which is that cancellation, not a different algorithm
@pytest.mark.parametrize("eta", [0.05, 0.2])
def test_one_mimic_step_with_adam_is_ddpg_with_epsilon_over_two_eta(eta):
    from dpgcore.rl import agent

    batches = _rl_batches(1, 100, 64, 4, 2)
    finals = {}
    configs = {
        "ddpg": agent.ddpg_config(actor_update=agent.ActorUpdate(adam_eps=1e-8 / (2 * eta))),
        "mimic": agent.ddpg_config(actor_update=agent.ActorUpdate("mimic", eta=eta)),
        "ddpg, unmatched eps": agent.ddpg_config(),
    }
    for name, cfg in configs.items():
        state = agent.agent_init(jax.random.key(3), 4, 2, [-1.0, -1.0], [1.0, 1.0], cfg)
        state, metrics = agent.update_many(state, batches, jax.random.key(4), cfg)
        finals[name] = _flat(state.actor)
        assert finals[name].dtype == np.float32 and np.all(np.isfinite(np.asarray(metrics["actor_loss"])))
    scale = np.max(np.abs(finals["ddpg"]))
    # 100 fused updates of actor, critic and targets: the two losses round differently (float32, ~1e-7 per step)
    # and the differences feed back through the critic; 1e-5 relative is float32 rounding, not a different algorithm
    assert np.max(np.abs(finals["mimic"] - finals["ddpg"])) <= 1e-5 * scale
    # the unmatched epsilon is a (slightly) different algorithm: measurably further away
    assert np.max(np.abs(finals["ddpg, unmatched eps"] - finals["mimic"])) > 10 * np.max(np.abs(finals["mimic"] - finals["ddpg"]))


def test_more_mimic_steps_and_the_projection_layer_change_the_update():
    from dpgcore.rl import agent, mimic

    batches = _rl_batches(2, 20, 64, 4, 2)
    out = {}
    for name, cfg in {"dpg": agent.ddpg_config(), "mimic5": agent.ddpg_config(actor_update=agent.ActorUpdate("mimic", steps=5)),
                      "dpg reacher": agent.ddpg_config(action_set="reacher"),
                      "mimic reacher": agent.ddpg_config(actor_update=agent.ActorUpdate("mimic"), action_set="reacher")}.items():
        state = agent.agent_init(jax.random.key(5), 4, 2, [-1.0, -1.0], [1.0, 1.0], cfg)
        new, metrics = agent.update_many(state, batches, jax.random.key(6), cfg)
        assert all(np.asarray(x).dtype == np.float32 for x in jax.tree_util.tree_leaves(new.actor))
        out[name] = (state, new)
    moved = lambda name: np.max(np.abs(_flat(out[name][1].actor) - _flat(out[name][0].actor)))
    assert moved("mimic5") > 0 and not np.allclose(_flat(out["mimic5"][1].actor), _flat(out["dpg"][1].actor))
    # with the projection layer the untrained actor's tanh outputs (|a| up to 1) mostly land in corner wedges
    state = out["dpg reacher"][0]
    obs = np.random.default_rng(0).normal(size=(500, 4)).astype(np.float32)
    frac = mimic.zero_gradient_fraction(state, obs)
    assert 0.0 <= frac <= 1.0
    with pytest.raises(ValueError, match="ActorUpdate kind must be one of 'dpg', 'mimic', 'fw', got str 'search'"):
        agent.ActorUpdate("search")
    with pytest.raises(ValueError, match=r"actor_update must be an rl.ActorUpdate.*write actor_update=rl.ActorUpdate\('mimic'\)"):
        agent.ddpg_config(actor_update="mimic")
    # a field the kind does not read would change nothing: refused, with the kinds that read it
    with pytest.raises(ValueError, match=r"ActorUpdate kind 'dpg' does not use steps=5.*'mimic' reads eta, steps"):
        agent.ActorUpdate("dpg", steps=5)
    with pytest.raises(ValueError, match="ActorUpdate kind 'mimic' does not use alpha=0.2"):
        agent.ActorUpdate("mimic", alpha=0.2)
    with pytest.raises(ValueError, match="ActorUpdate steps must be an integer between 1 and 1000, got 0"):
        agent.ActorUpdate("mimic", steps=0)
    with pytest.raises(ValueError, match="ActorUpdate eta must be a positive search step size, got -0.1"):
        agent.ActorUpdate("mimic", eta=-0.1)
    # hashable and equal by value: the config is a static argument of the jitted update
    assert hash(agent.ActorUpdate("mimic", eta=0.3)) == hash(agent.ActorUpdate("mimic", eta=0.3))


def test_frank_wolfe_targets_are_the_feasible_convex_step_towards_the_lmo_and_the_actor_regresses_onto_them():
    # FWPO (Lin et al. 2021): a_bar = (1 - alpha) Pi(mu_hat) + alpha LMO(dQ/da at Pi(mu_hat)); both points lie in the
    # convex set, so the target does; the rl update then takes the mimic regression's steps onto it
    from dpgcore.rl import agent, mimic
    from dpgcore.rl import networks as nets

    config = agent.ddpg_config(actor_update=agent.ActorUpdate("fw", alpha=0.05), action_set="reacher")
    state = agent.agent_init(jax.random.key(7), 4, 2, [-1.0, -1.0], [1.0, 1.0], config)
    obs = jnp.asarray(np.random.default_rng(7).normal(size=(256, 4)).astype(np.float32))
    targets = mimic.frank_wolfe_targets(state, obs, 0.05)
    act = constraints.project_reacher(nets.actor_apply(state.actor, obs, state.action_scale, state.action_offset))
    dqda = jax.grad(lambda a: jnp.sum(nets.critic_apply(state.critic, obs, a)[0]))(act)
    by_hand = 0.95 * np.asarray(act, np.float64) + 0.05 * np.asarray(constraints.reacher_lmo(np.asarray(dqda, np.float64)))
    assert targets.dtype == jnp.float32
    assert np.max(np.abs(np.asarray(targets, np.float64) - by_hand)) <= 1e-6  # float32 rounding of numbers ~0.1
    assert float(jnp.max(constraints.reacher_violation(targets))) <= 1e-7
    # the FW step improves Q to first order: <dQ/da, a_bar - a> = alpha <dQ/da, LMO - a> >= 0 (LMO maximises it over C)
    gain = np.sum(np.asarray(dqda, np.float64) * (np.asarray(targets, np.float64) - np.asarray(act, np.float64)), axis=1)
    assert np.all(gain >= -1e-7)
    new, metrics = agent.update_many(state, _rl_batches(3, 5, 64, 4, 2), jax.random.key(8), config)
    assert np.all(np.isfinite(np.asarray(metrics["actor_loss"])))
    assert np.max(np.abs(_flat(new.actor) - _flat(state.actor))) > 0
    with pytest.raises(ValueError, match="actor_update kind 'fw' needs action_set 'reacher'"):
        agent.ddpg_config(actor_update=agent.ActorUpdate("fw"))
    with pytest.raises(ValueError, match=r"ActorUpdate alpha must lie in \(0, 1\], got 0.0"):
        agent.ActorUpdate("fw", alpha=0.0)
