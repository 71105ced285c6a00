"""Checks for notebooks 06 and 07: DDPG's and TD3's pieces."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from dpgcore.checks._base import call, compare, fail, passed, scalar_or_none
from dpgcore.rl import agent as agent_lib
from dpgcore.rl import networks

__all__ = ["td_target", "actor_loss", "polyak_update", "clipped_double_q_target", "smoothed_target_action", "actor_update_steps"]

# float32 networks: agreement to ~1e-6 relative; 1e-4 leaves room for summation order
FLOAT32 = 1e-4


def _rng(seed):
    return np.random.default_rng(seed)


def td_target(student_fn, seed: int = 31) -> None:
    """Exercise 6.1: ``student_fn(reward, terminated, truncated, q_next, gamma)`` is the critic's TD target."""
    label = "6.1"
    rng = _rng(seed)
    n = 64
    reward, q_next = rng.normal(size=n), rng.normal(size=n) * 10
    terminated = (rng.random(n) < 0.2).astype(float)
    truncated = ((rng.random(n) < 0.2) & (terminated == 0)).astype(float)
    yours = call(label, student_fn, reward, terminated, truncated, q_next, 0.99)
    expected = reward + 0.99 * (1 - terminated) * q_next
    hint = "y = r + gamma (1 - terminated) Q'(s', mu'(s')): only a termination stops the bootstrap."
    if np.shape(yours) == expected.shape:
        y = np.asarray(yours, float)
        done = np.maximum(terminated, truncated)
        if np.allclose(y, reward + 0.99 * (1 - done) * q_next):
            hint = ("You stopped bootstrapping at truncations too. A time limit is not part of the task: the state after it "
                    "still has a future, so bootstrap through truncated transitions and stop only at terminated ones.")
        elif np.allclose(y, reward + 0.99 * q_next):
            hint = "You bootstrap through terminations: a terminal state has no future, multiply the bootstrap by (1 - terminated)."
    err = compare(label, "TD target", yours, expected, 1e-12, hint, describe=lambda i: f"transition {i[0]} (terminated={terminated[i[0]]:.0f}, truncated={truncated[i[0]]:.0f})")
    passed(label, err)


def _tiny_agent(seed, obs_dim=3, action_dim=2, n_critics=1):
    config = agent_lib.AgentConfig(clipped_double_q=n_critics == 2)
    return agent_lib.agent_init(jax.random.key(seed), obs_dim, action_dim, [-1.0, -2.0][:action_dim], [1.0, 2.0][:action_dim], config)


def actor_loss(student_fn, seed: int = 32) -> None:
    r"""Exercise 6.2: ``student_fn(actor, critic, obs, action_scale, action_offset)`` is :math:`-\mathbb{E}_s Q(s, \mu(s))`.

    Its gradient must equal the DPG chain rule :math:`-\mathbb{E}[\nabla_\theta\mu^\top\nabla_a Q]`, assembled here with a VJP.
    """
    label = "6.2"
    rng = _rng(seed)
    worst = 0.0
    for trial in range(2):
        state = _tiny_agent(seed + trial)
        obs = jnp.asarray(rng.normal(size=(32, 3)).astype(np.float32))
        args = (state.actor, state.critic, obs, state.action_scale, state.action_offset)
        value = call(label, student_fn, *args)
        expected = float(agent_lib.actor_loss(state.actor, state.critic, state, obs))
        hint = "Return -mean over the batch of critic_apply(critic, obs, actor_apply(actor, obs, scale, offset))[0]."
        y = scalar_or_none(value)
        if y is not None and abs(y + expected) < 1e-5 * max(1.0, abs(expected)):
            hint = "The sign is flipped: the actor maximises Q, so its loss is minus the mean Q."
        worst = max(worst, compare(label, "actor loss value", value, expected, FLOAT32, hint))
        try:
            grads = jax.grad(lambda p: student_fn(p, *args[1:]))(state.actor)
        except Exception as err:  # not differentiable: numpy inside?
            fail(label, f"(actor loss gradient): jax.grad failed on your function ({type(err).__name__}: {err}). "
                        "Use jax.numpy and the dpgcore.rl.networks functions, not numpy, so jax can differentiate it.")
        mu = lambda p: networks.actor_apply(p, obs, state.action_scale, state.action_offset)
        actions, pullback = jax.vjp(mu, state.actor)
        dqda = jax.grad(lambda a: jnp.sum(networks.critic_apply(state.critic, obs, a)[0]))(actions)
        (chain,) = pullback(-dqda / obs.shape[0])
        for i, (g, c) in enumerate(zip(jax.tree_util.tree_leaves(grads), jax.tree_util.tree_leaves(chain))):
            worst = max(worst, compare(label, f"actor gradient, leaf {i} (layer {i // 2}, {'W' if i % 2 == 0 else 'b'})", g, c, FLOAT32,
                                       "Its gradient should be -mean grad_theta mu^T grad_a Q: did you stop a gradient, or use the target networks?"))
    passed(label, worst)


def polyak_update(student_fn, seed: int = 33) -> None:
    """Exercise 6.3: ``student_fn(target, online, tau)`` moves every target leaf a fraction tau towards online."""
    label = "6.3"
    rng = _rng(seed)
    target = [(rng.normal(size=(3, 4)), rng.normal(size=4)), (rng.normal(size=(4, 1)), rng.normal(size=1))]
    online = jax.tree_util.tree_map(lambda x: x + rng.normal(size=x.shape), target)
    for tau in (0.005, 0.3):
        yours = call(label, student_fn, target, online, tau)
        expected = agent_lib.polyak_update(target, online, tau)
        leaves_y, leaves_e = jax.tree_util.tree_leaves(yours), jax.tree_util.tree_leaves(expected)
        if len(leaves_y) != len(leaves_e):
            fail(label, f"(Polyak update): got {len(leaves_y)} arrays, expected {len(leaves_e)}: return the same pytree structure "
                        "as target (jax.tree_util.tree_map does this)")
        swapped = jax.tree_util.tree_leaves(agent_lib.polyak_update(online, target, tau))
        worst = 0.0
        for i, (y, e) in enumerate(zip(leaves_y, leaves_e)):
            hint = "target <- (1 - tau) target + tau online, leaf by leaf."
            if np.shape(y) == np.shape(e) and np.allclose(y, swapped[i]):
                hint = "You swapped the roles: the target moves a small step tau towards the online network, not the reverse."
            worst = max(worst, compare(label, f"Polyak update with tau = {tau}, leaf {i}", y, e, 1e-12, hint))
    passed(label, worst)


def clipped_double_q_target(student_fn, seed: int = 34) -> None:
    """Exercise 7.1: ``student_fn(reward, terminated, q1_next, q2_next, gamma)`` is TD3's clipped double-Q target."""
    label = "7.1"
    rng = _rng(seed)
    n = 64
    reward, q1, q2 = rng.normal(size=n), rng.normal(size=n) * 5, rng.normal(size=n) * 5
    terminated = (rng.random(n) < 0.2).astype(float)
    yours = call(label, student_fn, reward, terminated, q1, q2, 0.99)
    expected = reward + 0.99 * (1 - terminated) * np.minimum(q1, q2)
    hint = "y = r + gamma (1 - terminated) min(Q1'(s', a'), Q2'(s', a')), the minimum per transition."
    if np.shape(yours) == expected.shape:
        y = np.asarray(yours, float)
        if np.allclose(y, reward + 0.99 * (1 - terminated) * np.maximum(q1, q2)):
            hint = "You took the maximum; clipped double Q takes the minimum of the two target critics to counter overestimation."
        elif np.allclose(y, reward + 0.99 * (1 - terminated) * (q1 + q2) / 2):
            hint = "You averaged the two critics; TD3 takes their minimum."
        elif np.allclose(y, reward + 0.99 * (1 - terminated) * min(q1.min(), q2.min())):
            hint = "Take the minimum per transition (np.minimum(q1, q2)), not over the whole batch."
    passed(label, compare(label, "clipped double-Q target", yours, expected, 1e-12, hint, describe=lambda i: f"transition {i[0]}"))


def smoothed_target_action(student_fn, seed: int = 35) -> None:
    """Exercise 7.2: ``student_fn(next_action, eps, noise_clip, low, high)`` is clip(mu'(s') + clip(eps, -c, c), low, high)."""
    label = "7.2"
    rng = _rng(seed)
    low, high = np.array([-1.0, -3.0]), np.array([1.0, 3.0])
    next_action = rng.uniform(low, high, size=(64, 2))
    eps = rng.normal(size=(64, 2)) * 0.6
    yours = call(label, student_fn, next_action, eps, 0.5, low, high)
    expected = np.clip(next_action + np.clip(eps, -0.5, 0.5), low, high)
    hint = "Clip the noise to [-noise_clip, noise_clip] first, add it to the target action, then clip to the action bounds."
    if np.shape(yours) == expected.shape:
        y = np.asarray(yours, float)
        if np.allclose(y, np.clip(next_action + eps, low, high)):
            hint = "You did not clip the noise itself: large draws would smooth over far-away actions."
        elif np.allclose(y, next_action + np.clip(eps, -0.5, 0.5)):
            hint = "Clip the smoothed action to the action bounds, low and high."
    passed(label, compare(label, "smoothed target action", yours, expected, 1e-12, hint, describe=lambda i: f"sample {i[0]}, component {i[1]}"))


def actor_update_steps(student_fn, seed: int = 36) -> None:
    """Exercise 7.3: ``student_fn(n_critic_updates, policy_delay)`` lists (1-based) the critic updates followed by an actor update.

    Compared with what ``dpgcore.rl.update_many`` actually does.
    """
    label = "7.3"
    rng = _rng(seed)
    for delay in (1, 2, 3):
        n = 7
        yours = call(label, student_fn, n, delay)
        config = agent_lib.AgentConfig(clipped_double_q=True, policy_delay=delay)
        state = agent_lib.agent_init(jax.random.key(0), 3, 1, [-1.0], [1.0], config)
        batch = jax.tree_util.tree_map(
            jnp.asarray,
            (rng.normal(size=(n, 8, 3)).astype(np.float32), rng.normal(size=(n, 8, 1)).astype(np.float32),
             rng.normal(size=(n, 8)).astype(np.float32), rng.normal(size=(n, 8, 3)).astype(np.float32), np.zeros((n, 8), np.float32)),
        )
        from dpgcore.rl.replay import Batch

        _, metrics = agent_lib.update_many(state, Batch(*batch), jax.random.key(1), config)
        expected = (np.flatnonzero(np.asarray(metrics["actor_updated"])) + 1).tolist()
        try:
            mine = [int(i) for i in yours]
        except (TypeError, ValueError):
            fail(label, f"(actor update steps): expected a list of integers, got {type(yours).__name__}")
        if mine != expected:
            hint = "The actor (and the targets) update after every policy_delay-th critic update: updates delay, 2 delay, ..."
            if mine == [i for i in range(n) if i % delay == 0]:
                hint = "Count critic updates from 1: the first actor update comes after the first policy_delay critic updates."
            fail(label, f"(actor update steps, policy_delay = {delay}, {n} critic updates): yours {mine}, expected {expected}. {hint}")
    passed(label)
