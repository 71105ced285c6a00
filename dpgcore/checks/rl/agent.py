"""Checks for notebooks 06 and 07, over :mod:`dpgcore.rl.agent`: DDPG's and TD3's pieces (their whole updates, Exercises
6.4 and 7.5, are in :mod:`dpgcore.checks.rl.agent_update`).

Each check computes its reference with :mod:`dpgcore.rl.agent` (or a plain numpy line)
before the student's function runs, on copies; it varies what a student could type in
as a constant (gamma, tau, noise_clip, an asymmetric action box, one or two critics, the
pytree's structure) and names the usual mistakes without printing the solution.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from dpgcore.checks import _probes
from dpgcore.checks._base import call_on_copies, compare, diagnose, exercise_check, fail, passed
from dpgcore.rl import agent as agent_lib
from dpgcore.rl import networks
from dpgcore.rl.replay import Batch

__all__ = ["td_target", "actor_loss", "polyak_update", "clipped_double_q_target", "smoothed_target_action", "actor_update_steps", "td3_target"]

# float32 networks: agreement to ~1e-6 relative; 1e-4 leaves room for summation order
FLOAT32 = 1e-4
# float64 arithmetic on both sides, the same few operations: ~1e-16; 1e-12 for a different order
FLOAT64 = 1e-12


def _flags(rng, n):
    terminated = (rng.random(n) < 0.25).astype(float)
    truncated = ((rng.random(n) < 0.25) & (terminated == 0)).astype(float)
    terminated[0], truncated[0], terminated[1], truncated[1] = 1.0, 0.0, 0.0, 1.0  # both kinds always present
    return terminated, truncated


@exercise_check
def td_target(student_fn, seed: int = 31) -> None:
    """Exercise 6.1: ``student_fn(reward, terminated, truncated, q_next, gamma)`` is the critic's TD target."""
    label = "6.1"
    rng = np.random.default_rng([seed, 6, 1])
    worst = 0.0
    for gamma in (0.99, rng.uniform(0.5, 0.95)):
        n = int(rng.integers(40, 80))
        reward, q_next = rng.normal(size=n), rng.normal(size=n) * 10 + 5
        terminated, truncated = _flags(rng, n)
        expected = reward + gamma * (1 - terminated) * q_next
        yours = call_on_copies(label, student_fn, reward, terminated, truncated, q_next, gamma,
                               names=["reward", "terminated", "truncated", "q_next", "gamma"])
        done = np.maximum(terminated, truncated)
        hint = diagnose(yours, expected, [
            (reward + gamma * (1 - done) * q_next, "You stopped bootstrapping at truncations too. A time limit is not "
             "part of the task: the state after it still has a future, so only one of the two flags may stop the bootstrap."),
            (reward + gamma * (1 - truncated) * q_next, "You swapped the flags: a termination has no future, a truncation "
                                                        "(time limit) does."),
            (reward + gamma * q_next, "You bootstrap through terminations: a terminal state has no future value."),
            (reward + gamma * terminated * q_next, "Your mask is inverted: it keeps the future only at terminations; a "
                                                   "terminal state is the one without a future."),
            (reward - gamma * (1 - terminated) * q_next, "The bootstrap enters with a plus sign: the target is reward plus "
                                                         "the discounted future."),
            (reward + (1 - terminated) * q_next, "The discount is missing: the next state's value counts gamma times."),
            (gamma * (1 - terminated) * q_next, "The reward is missing: the target is this step's reward plus the "
                                                "discounted future."),
            (gamma * (reward + (1 - terminated) * q_next), "You discounted the reward too: only the future is discounted, "
                                                           "the reward of this step counts in full."),
            (reward + gamma * (1 - terminated) * (1 - truncated) * q_next, "You stopped bootstrapping at truncations too. A "
             "time limit is not part of the task: the state after it still has a future."),
            (reward + 0.99 * (1 - terminated) * q_next, "You typed in gamma = 0.99: use the argument gamma (this call passes "
                                                        "another value)."),
        ], FLOAT64)
        worst = max(worst, compare(label, f"TD target (gamma = {gamma:.3f})", yours, expected, FLOAT64, hint,
                                   describe=lambda i: f"transition {i[0]} (terminated={terminated[i[0]]:.0f}, truncated={truncated[i[0]]:.0f})"))
    passed(label, worst)


def _tiny_agent(seed, obs_dim, low, high, n_critics):
    config = agent_lib.AgentConfig(clipped_double_q=n_critics == 2)
    return agent_lib.agent_init(jax.random.key(seed), obs_dim, len(low), low, high, config)


@exercise_check
def actor_loss(student_fn, seed: int = 32) -> None:
    r"""Exercise 6.2: ``student_fn(actor, critic, obs, action_scale, action_offset)`` is :math:`-\mathbb{E}_s Q_1(s, \mu(s))`.

    Its gradient must equal the DPG chain rule :math:`-\mathbb{E}[\nabla_\theta\mu^\top\nabla_a Q]`, assembled here with a VJP.
    One critic and two (the loss uses the first), an asymmetric action box.
    """
    label = "6.2"
    rng = np.random.default_rng([seed, 6, 2])
    worst = 0.0
    for trial, (obs_dim, low, high, n_critics) in enumerate([(3, [-1.0, -2.0], [1.0, 2.0], 1), (4, [-1.0, 0.0], [3.0, 0.5], 2)]):
        state = _tiny_agent(seed + trial, obs_dim, low, high, n_critics)
        obs = jnp.asarray(rng.normal(size=(int(rng.integers(16, 40)), obs_dim)).astype(np.float32))
        args = (state.actor, state.critic, obs, state.action_scale, state.action_offset)
        expected = float(agent_lib.actor_loss(*args))
        mu = lambda p: networks.actor_apply(p, obs, state.action_scale, state.action_offset)
        actions, pullback = jax.vjp(mu, state.actor)
        dqda = jax.grad(lambda a: jnp.sum(networks.critic_apply(state.critic, obs, a)[0]))(actions)
        (chain,) = pullback(-dqda / obs.shape[0])
        q_all = np.asarray(networks.critic_apply(state.critic, obs, actions))
        q_unscaled = np.asarray(networks.critic_apply(state.critic, obs, networks.actor_apply(state.actor, obs, 1.0, 0.0))[0])

        value = call_on_copies(label, student_fn, *args, names=("actor", "critic", "obs", "action_scale", "action_offset"))
        box = lambda scale, offset: np.asarray(networks.critic_apply(  # noqa: E731
            state.critic, obs, networks.actor_apply(state.actor, obs, scale, offset)), np.float64)
        hint = diagnose(value, expected, [
            (-expected, "The sign is flipped: the actor maximises Q, and the optimiser minimises the loss."),
            (-q_all[0].sum(), "You summed over the batch: average instead, so the step size does not depend on the batch size."),
            (q_all[0].sum(), "The sign is flipped (the actor maximises Q, the optimiser minimises the loss), and you summed "
                             "over the batch: average instead."),
            (-q_all.mean(), "You averaged over both critics: critic_apply returns one row per critic, and the DPG follows the "
                            "first critic's slope only (TD3 does the same)."),
            (-q_all.sum(0).mean(), "You added both critics: critic_apply returns one row per critic, and the DPG follows the "
                                   "first critic's slope only."),
            (lambda: -q_all[1].mean(), "You used the second critic: the DPG follows the first critic's slope (row 0)."),
            (-q_unscaled.mean(), "You ignored action_scale and action_offset: the critic must see the action in the "
                                 "environment's box (this box is asymmetric)."),
            (lambda: -box(state.action_scale, 0.0)[0].mean(), "You ignored action_offset: the environment's box is not "
                                                              "centred at 0 (this one is asymmetric)."),
            (lambda: -box(1.0, state.action_offset)[0].mean(), "You ignored action_scale: the critic must see the action in "
                                                               "the environment's units."),
            (lambda: -box(state.action_offset, state.action_scale)[0].mean(), "You swapped action_scale and action_offset."),
        ], FLOAT32)
        worst = max(worst, compare(label, f"actor loss value ({n_critics} critic{'s' * (n_critics > 1)})", value, expected, FLOAT32,
                                   hint))
        try:
            grads = _probes.run(student_fn, _probes.actor_loss_gradient, *args)
        except Exception as err:  # not differentiable: numpy inside?
            fail(label, f"(actor loss gradient): jax.grad failed on your function ({type(err).__name__}). "
                        "Use jax.numpy and the dpgcore.rl.networks functions, not numpy, so jax can differentiate it.")
        leaves_g, leaves_c = jax.tree_util.tree_leaves(grads), jax.tree_util.tree_leaves(chain)
        if all(float(jnp.max(jnp.abs(g))) == 0.0 for g in leaves_g):
            fail(label, "(actor loss gradient): your loss has the right value but zero gradient in the actor's parameters: "
                        "did you stop the gradient (jax.lax.stop_gradient) or convert the actions to numpy? The DPG flows "
                        "through the action into the critic.")
        # float32 jax.grad of the loss against the float32 VJP chain: rounding alone reaches 2.4e-4 relative (10 of
        # seeds 0-39 exceed 1e-4, the library's own loss included); a loss whose gradient is wrong is off by O(1)
        for i, (g, c) in enumerate(zip(leaves_g, leaves_c)):
            worst = max(worst, compare(label, f"actor gradient, leaf {i} (layer {i // 2}, {'W' if i % 2 == 0 else 'b'})", g, c, 1e-3,
                                       "The value is right but not its gradient: does your loss depend on the actor only "
                                       "through mu(s)?"))
    passed(label, worst)


@exercise_check
def polyak_update(student_fn, seed: int = 33) -> None:
    """Exercise 6.3: ``student_fn(target, online, tau)`` moves every target leaf a fraction tau towards online.

    Two pytree structures (a list of ``(W, b)`` tuples and a dict of them), three values of tau.
    """
    label = "6.3"
    rng = np.random.default_rng([seed, 6, 3])

    def layers(sizes):
        return [(rng.normal(size=(m, n)), rng.normal(size=n)) for m, n in zip(sizes[:-1], sizes[1:])]

    worst = 0.0
    trees = [layers([3, 4, 1]), {"actor": layers([2, 5, 2]), "critic": layers([4, 3, 1])}]
    for target, tau in [(trees[0], 0.005), (trees[1], float(rng.uniform(0.05, 0.5))), (trees[0], float(rng.uniform(0.05, 0.5)))]:
        online = jax.tree_util.tree_map(lambda x: x + rng.normal(size=x.shape), target)
        expected = jax.tree_util.tree_map(lambda t, o: (1.0 - tau) * t + tau * o, target, online)
        mix = lambda f: (lambda: jax.tree_util.tree_map(f, target, online))  # noqa: E731  a candidate, formed lazily
        yours = call_on_copies(label, student_fn, target, online, tau, names=["target", "online", "tau"])
        leaves_y, leaves_e = jax.tree_util.tree_leaves(yours), jax.tree_util.tree_leaves(expected)
        if jax.tree_util.tree_structure(yours) != jax.tree_util.tree_structure(expected):
            fail(label, f"(Polyak update): you returned {len(leaves_y)} arrays in the wrong pytree structure, "
                        f"{jax.tree_util.tree_structure(yours)}; expected the same nesting "
                        f"as target, {jax.tree_util.tree_structure(expected)}. Map over the two pytrees leaf by leaf "
                        "(jax.tree_util has a function for this) instead of collecting the leaves in a list.")
        hint = diagnose(yours, expected, [
            (mix(lambda t, o: tau * t + (1.0 - tau) * o), "You swapped the roles (or the arguments target and online): the "
                                                          "target moves a small step tau towards the online network, not the reverse."),
            (mix(lambda t, o: 0.995 * t + 0.005 * o), "You typed in tau = 0.005: use the argument tau (this call passes another value)."),
            (mix(lambda t, o: tau * o), "You dropped the target's own share: the new target is a weighted average of the old "
                                        "target and the online network."),
            (mix(lambda t, o: t + tau * o), "You added tau times the online network without taking the same share off the "
                                            "target: the weights of an average sum to 1."),
            (mix(lambda t, o: t + tau * (t - o)), "The step goes the wrong way: the target moves towards the online network, "
                                                  "not away from it."),
            (mix(lambda t, o: o), "You copied the online network (a hard update): the target moves only a fraction tau of the way."),
            (mix(lambda t, o: t), "The target did not move: it moves a fraction tau towards the online network."),
            (mix(lambda t, o: (1.0 - tau) * o + tau * o), "Both shares are of the online network: the new target averages the "
                                                          "old target and the online network."),
        ], FLOAT64)
        for i, (y, e) in enumerate(zip(leaves_y, leaves_e)):
            worst = max(worst, compare(label, f"Polyak update with tau = {tau:.3f}, leaf {i}", y, e, FLOAT64, hint))
    passed(label, worst)


@exercise_check
def clipped_double_q_target(student_fn, seed: int = 34) -> None:
    """Exercise 7.1: ``student_fn(reward, terminated, q1_next, q2_next, gamma)`` is TD3's clipped double-Q target."""
    label = "7.1"
    rng = np.random.default_rng([seed, 7, 1])
    worst = 0.0
    for gamma in (0.99, rng.uniform(0.5, 0.95)):
        n = int(rng.integers(40, 80))
        reward, q1, q2 = rng.normal(size=n), rng.normal(size=n) * 5, rng.normal(size=n) * 5
        terminated, _ = _flags(rng, n)
        expected = reward + gamma * (1 - terminated) * np.minimum(q1, q2)
        yours = call_on_copies(label, student_fn, reward, terminated, q1, q2, gamma, names=["reward", "terminated", "q1_next", "q2_next", "gamma"])
        alive = gamma * (1 - terminated)
        low = np.minimum(q1, q2)
        hint = diagnose(yours, expected, [
            (reward + alive * np.maximum(q1, q2), "You took the larger of the two critics: that makes overestimation worse. "
                                                  "TD3 keeps the more pessimistic one."),
            (reward + alive * (q1 + q2) / 2, "You averaged the two critics: an average of two noisy estimates is still "
                                             "maximised by the actor. TD3 is pessimistic."),
            (reward + alive * min(q1.min(), q2.min()), "You reduced over the whole batch: compare the two critics transition "
                                                       "by transition."),
            (lambda: reward + alive * np.minimum(q1.min(), q2), "You reduced over the whole batch: compare the two critics "
                                                               "transition by transition."),
            (reward + gamma * low, "You bootstrap through terminations: a terminal state has no future value."),
            (reward + gamma * terminated * low, "Your mask is inverted: a terminal state is the one without a future."),
            (reward + alive * q1, "You used only the first critic: the target takes both into account."),
            (reward + alive * q2, "You used only the second critic: the target takes both into account."),
            (reward - alive * low, "The bootstrap enters with a plus sign: the target is reward plus the discounted future."),
            (reward + (1 - terminated) * low, "The discount is missing: the next state's value counts gamma times."),
            (gamma * (reward + (1 - terminated) * low), "You discounted the reward too: only the future is discounted."),
            (np.minimum(reward + alive * q1, q2), "You took the minimum with the bare second critic: both critics' values are "
                                                  "the next state's, so compare them before adding the reward."),
            (reward + 0.99 * (1 - terminated) * low, "You typed in gamma = 0.99: use the argument gamma (this call passes "
                                                     "another value)."),
        ], FLOAT64)
        worst = max(worst, compare(label, f"clipped double-Q target (gamma = {gamma:.3f})", yours, expected, FLOAT64,
                                   hint, describe=lambda i: f"transition {i[0]}"))
    passed(label, worst)


@exercise_check
def smoothed_target_action(student_fn, seed: int = 35) -> None:
    """Exercise 7.2: ``student_fn(next_action, eps, noise_clip, low, high)`` is TD3's smoothed target action.

    An asymmetric action box (so ``low != -high``), noise_clip drawn afresh, as a scalar and one per dimension.
    """
    label = "7.2"
    rng = np.random.default_rng([seed, 7, 2])
    low, high = np.array([-1.0, -3.0, 0.0]), np.array([2.0, 0.5, 4.0])
    worst = 0.0
    for noise_clip in (float(rng.uniform(0.2, 0.45)), rng.uniform(0.2, 0.8, size=3)):
        n = int(rng.integers(40, 80))
        next_action = rng.uniform(low, high, size=(n, 3))
        next_action[:4] = [low, high, low + 0.01, high - 0.01]  # on and near the bounds
        eps = rng.normal(size=(n, 3)) * 0.6
        expected = np.clip(next_action + np.clip(eps, -noise_clip, noise_clip), low, high)
        yours = call_on_copies(label, student_fn, next_action, eps, noise_clip, low, high, names=["next_action", "eps", "noise_clip", "low", "high"])
        noise = np.clip(eps, -noise_clip, noise_clip)
        hint = diagnose(yours, expected, [
            (np.clip(next_action + eps, low, high), "You did not clip the noise itself: a large draw would evaluate the "
                                                    "target far from the target policy's action."),
            (next_action + noise, "The smoothed action can leave the action box: bring it back inside [low, high]."),
            (np.clip(next_action, low, high) + noise, "You clipped before adding the noise, so the smoothed action can leave "
                                                      "the action box: bring it back inside [low, high] after adding it."),
            (np.clip(next_action + noise, -high, high), "You clipped to [-high, high]: this box is asymmetric, its lower "
                                                        "bound is low, not -high."),
            (np.clip(next_action + noise, -1.0, 1.0), "You clipped to [-1, 1]: clip to this box's bounds low and high."),
            (np.clip(next_action + noise, high, low), "You swapped low and high in the clip."),
            (np.clip(next_action + np.clip(eps, -0.5, 0.5), low, high), "You typed in noise_clip = 0.5: use the argument "
                                                                       "noise_clip (this call passes another value)."),
            (np.clip(next_action + np.clip(eps, low, high), low, high), "The noise is clipped to [-noise_clip, noise_clip], "
                                                                       "a small interval around 0, not to the action box."),
            (np.clip(next_action + np.clip(eps, 0.0, noise_clip), low, high), "You clipped the noise to [0, noise_clip]: "
                                                                             "negative draws are kept, down to -noise_clip."),
            (np.clip(next_action - noise, low, high), "The noise is added to the action, not subtracted."),
            (np.clip(next_action + noise_clip * eps, low, high), "You scaled the noise by noise_clip: clip it to "
                                                                "[-noise_clip, noise_clip] instead (eps is already scaled)."),
            (np.clip(np.clip(next_action + eps, low, high), -noise_clip, noise_clip), "The two clips are swapped: the noise "
             "goes to [-noise_clip, noise_clip], the smoothed action to [low, high]."),
        ], FLOAT64)
        worst = max(worst, compare(label, "smoothed target action" + (" (noise_clip per dimension)" if np.ndim(noise_clip) else ""),
                                   yours, expected, FLOAT64, hint,
                                   describe=lambda i: f"sample {i[0]}, component {i[1]}"))
    passed(label, worst)


@exercise_check
def actor_update_steps(student_fn, seed: int = 36) -> None:
    """Exercise 7.3: ``student_fn(n_critic_updates, policy_delay)`` lists (1-based) the critic updates followed by an actor update.

    Compared with what ``dpgcore.rl.update_many`` actually does.
    """
    label = "7.3"
    rng = np.random.default_rng([seed, 7, 3])
    for delay in (1, 2, 3):
        n = int(rng.integers(7, 12))
        config = agent_lib.AgentConfig(clipped_double_q=True, policy_delay=delay)
        state = agent_lib.agent_init(jax.random.key(0), 3, 1, [-1.0], [1.0], config)
        batch = Batch(rng.normal(size=(n, 8, 3)).astype(np.float32), rng.normal(size=(n, 8, 1)).astype(np.float32),
                      rng.normal(size=(n, 8)).astype(np.float32), rng.normal(size=(n, 8, 3)).astype(np.float32), np.zeros((n, 8), np.float32))
        _, metrics = agent_lib.update_many(state, batch, jax.random.key(1), config)
        expected = (np.flatnonzero(np.asarray(metrics["actor_updated"])) + 1).tolist()
        yours = call_on_copies(label, student_fn, n, delay, names=["n_critic_updates", "policy_delay"])
        try:
            mine = [int(i) for i in yours]
        except (TypeError, ValueError):
            fail(label, f"(actor update steps): expected a list of integers, got {type(yours).__name__}")
        if mine != expected:
            hint = diagnose(mine, expected, [
                ([i for i in range(n) if i % delay == 0], "Count critic updates from 1: the first actor update comes after "
                                                          "the first policy_delay critic updates."),
                (list(range(1, n + 1)), "That is every critic update (DDPG): the actor waits for policy_delay critic "
                                        "updates each time."),
                ([i for i in range(1, n + 1) if i % delay == 1 % delay], "Off by one: the actor updates after the critic has "
                                                                         "been updated policy_delay times, not at the first one."),
                ([i for i in range(1, n) if i % delay == 0], "You dropped the last critic update: range(a, b) stops before b."),
                ([i - 1 for i in expected], "Your steps are 0-based: the exercise counts critic updates from 1."),
                ([i for i in range(1, n + 1) if i % delay != 0], "Inverted: those are the critic updates the actor waits "
                                                                 "through; it updates at the others."),
                ([i for i in range(1, n + 2) if i % delay == 0], "One update past the end: there are only n_critic_updates "
                                                                 "critic updates, range(a, b) stops before b."),
                ([i for i in range(delay, n + 1, delay + 1)], "You waited policy_delay updates between actor updates: the "
                                                              "actor updates every policy_delay-th critic update."),
                ([i for i in range(1, n + 1) if i % 2 == 0], "You typed in policy_delay = 2: use the argument (this call "
                                                             "passes others)."),
            ], 0.0)
            fail(label, f"(actor update steps, policy_delay = {delay}, {n} critic updates): yours {mine}, expected {expected}. {hint}")
    passed(label)



def _random_td3_problem(rng, seed, obs_dim, low, high, n):
    """A TD3 agent whose target networks differ from its online ones, and a batch: so using the wrong network shows."""
    config = agent_lib.td3_config(gamma=float(rng.uniform(0.8, 0.995)), target_noise=0.2,
                                  target_noise_clip=float(rng.uniform(0.2, 0.6)))
    state = agent_lib.agent_init(jax.random.key(seed), obs_dim, len(low), low, high, config)
    shake = lambda tree: jax.tree_util.tree_map(lambda x: x + jnp.asarray(rng.normal(size=x.shape) * 0.3, jnp.float32), tree)
    state = state._replace(actor_target=shake(state.actor), critic_target=shake(state.critic))
    f = np.float32
    batch = Batch(rng.normal(size=(n, obs_dim)).astype(f), rng.uniform(low, high, size=(n, len(low))).astype(f),
                  rng.normal(size=n).astype(f), rng.normal(size=(n, obs_dim)).astype(f), (rng.random(n) < 0.25).astype(f))
    return config, state, batch


@exercise_check
def td3_target(student_fn, seed: int = 37) -> None:
    """Exercise 7.4: ``student_fn(state, batch, eps, gamma, noise_clip)`` is TD3's whole critic target, from the networks.

    Compared with :func:`dpgcore.rl.agent.batch_td_target` on random agents (targets != online networks), random
    batches, an asymmetric action box, random gamma and noise clip; ``eps`` are the library's own draws in
    environment units, ``noise_clip`` one per action dimension (environment units).
    """
    label = "7.4"
    rng = np.random.default_rng([seed, 7, 4])
    worst = 0.0
    for trial, (obs_dim, low, high) in enumerate([(3, [-1.0, -3.0], [2.0, 0.5]), (5, [0.0], [4.0])]):
        config, state, batch = _random_td3_problem(rng, seed + trial, obs_dim, low, high, int(rng.integers(24, 48)))
        key = jax.random.key(seed + 10 * trial)
        expected = np.asarray(agent_lib.batch_td_target(state, batch, key, config), np.float64)
        eps = config.target_noise * jax.random.normal(key, batch.action.shape, jnp.float32) * state.action_scale
        noise_clip = config.target_noise_clip * state.action_scale
        gamma = config.gamma

        def target_with(actor="actor_target", critic="critic_target", obs="next_obs", smooth=True, box=None,
                        reduce=lambda q: jnp.min(q, axis=0), bootstrap=True, g=gamma, clip_noise=True):
            """What the target is with one switch flipped (all at their defaults: the right target)."""
            def form():
                o = getattr(batch, obs)
                a = networks.actor_apply(getattr(state, actor), o, state.action_scale, state.action_offset)
                lo, hi = (state.action_offset - state.action_scale, state.action_offset + state.action_scale) if box is None else box
                if smooth:
                    a = jnp.clip(a + (jnp.clip(eps, -noise_clip, noise_clip) if clip_noise else eps), lo, hi)
                q = reduce(networks.critic_apply(getattr(state, critic), o, a))
                return np.asarray(batch.reward + g * ((1.0 - batch.terminated) if bootstrap else 1.0) * q, np.float64)
            return form

        yours = call_on_copies(label, student_fn, state, batch, eps, gamma, noise_clip, names=["state", "batch", "eps", "gamma", "noise_clip"])
        hint = diagnose(yours, expected, [
            (target_with(actor="actor"), "You used the online actor: the target's action comes from the target actor, the "
                                         "slowly moving copy."),
            (target_with(critic="critic"), "You used the online critics: the target evaluates with the target critics, the "
                                           "slowly moving copies."),
            (target_with(actor="actor", critic="critic"), "You used the online networks: the target comes from the target "
                                                          "actor and the target critics, the slowly moving copies."),
            (target_with(obs="obs"), "You evaluated at the current states: the target looks one step ahead, at next_obs."),
            (target_with(smooth=False), "You left out target policy smoothing: perturb the target action with the clipped "
                                        "noise first."),
            (target_with(clip_noise=False), "The smoothing noise was not clipped: clip it to [-noise_clip, noise_clip] before "
                                            "adding it."),
            (target_with(box=(-1.0, 1.0)), "You clipped to [-1, 1]: the action box here is the environment's, from "
                                           "action_offset and action_scale."),
            (target_with(box=(-state.action_scale, state.action_scale)), "You clipped to [-action_scale, action_scale]: "
             "the box is centred at action_offset."),
            (target_with(box=(-jnp.inf, jnp.inf)), "The smoothed action can leave the action box: bring it back inside the "
                                                   "environment's bounds."),
            (target_with(reduce=lambda q: jnp.mean(q, axis=0)), "You averaged the two target critics: TD3 keeps the more "
                                                                "pessimistic one."),
            (target_with(reduce=lambda q: jnp.max(q, axis=0)), "You took the larger of the two target critics: TD3 keeps "
                                                               "the more pessimistic one."),
            (target_with(reduce=lambda q: q[0]), "You used only the first target critic: the target takes both into account."),
            (target_with(reduce=lambda q: q[1]), "You used only the second target critic: the target takes both into account."),
            (target_with(bootstrap=False), "You bootstrap through terminations: a terminal state has no future value."),
            (target_with(g=0.99), "You typed in gamma = 0.99: use the argument gamma (this call passes another value)."),
            (target_with(g=1.0), "The discount is missing: the next state's value counts gamma times."),
        ], FLOAT32)
        worst = max(worst, compare(label, f"TD3 target (gamma = {gamma:.3f}, {len(low)}-d actions)", yours, expected, FLOAT32, hint,
                                   describe=lambda i: f"transition {i[0]}"))
    passed(label, worst)
