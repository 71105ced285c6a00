"""Checks for the whole updates of notebooks 06 and 07, over :func:`dpgcore.rl.agent.update`: DDPG's (Exercise 6.4) and
TD3's (Exercise 7.5). Their pieces are checked in :mod:`dpgcore.checks.rl.agent`; the whole update is its own module
(together they would pass the layout's line limit).

The reference is :func:`dpgcore.rl.agent.update` itself, run before the student's function on random agents
whose target networks differ from the online ones and whose Adam moments are not fresh (so a step through
the wrong critic, or a reset optimizer, changes the numbers), on random batches, random gamma, tau and
learning rates and an asymmetric action box; TD3's also varies ``policy_delay`` and the step counter. The
agents are cast to float64 (the update runs in any float dtype), so a right answer agrees to rounding and
a wrong one is far off. Every leaf of the returned :class:`~dpgcore.rl.agent.AgentState` is compared, the
pytree's structure too, and the message names the part that is wrong (critic, actor, targets, optimizer
state, step) and the typical mistake it matches.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import optax

from dpgcore.checks._base import call_on_copies, compare, diagnose, exercise_check, fail, passed
from dpgcore.rl import agent as agent_lib
from dpgcore.rl import networks
from dpgcore.rl.replay import Batch

__all__ = ["ddpg_update", "td3_update"]

# float64 on both sides, the same operations in another order (jit vs eager): parameter changes agree to ~1e-13
# relative; 1e-8 leaves room for Adam's division, and every typical mistake below is off by 1e-3 or more
FLOAT64 = 1e-8
# the parts of the state, in the order a mistake propagates: the critic first, the targets last
PARTS = [("critic", "critic parameters"), ("critic_opt", "critic's optimizer state"), ("step", "step counter"),
         ("actor", "actor parameters"), ("actor_opt", "actor's optimizer state"), ("critic_target", "target critic"),
         ("actor_target", "target actor"), ("action_scale", "action_scale"), ("action_offset", "action_offset")]


def _float64(tree):
    return jax.tree_util.tree_map(lambda x: x.astype(jnp.float64) if jnp.issubdtype(x.dtype, jnp.floating) else x, tree)


def _warm_adam(opt_state, rng):
    """Adam moments as after some training (a fresh Adam's first step is nearly sign(g), which hides many mistakes)."""
    adam, rest = opt_state[0], opt_state[1:]
    mu = jax.tree_util.tree_map(lambda x: jnp.asarray(rng.normal(size=x.shape) * 0.05), adam.mu)
    nu = jax.tree_util.tree_map(lambda x: jnp.asarray(rng.normal(size=x.shape) ** 2 * 2.5e-3 + 1e-4), adam.nu)
    return (adam._replace(count=jnp.asarray(int(rng.integers(3, 40)), jnp.int32), mu=mu, nu=nu), *rest)


def _random_agent(rng, seed, config, obs_dim, low, high, step):
    """A float64 agent: targets shaken away from the online networks, Adam moments warm, the step counter at ``step``."""
    # jitted: one compilation instead of one per operation (eagerly, the initialisation compiled ~100 small programs)
    init = jax.jit(lambda key: _float64(agent_lib.agent_init(key, obs_dim, len(low), low, high, config)))
    state = init(jax.random.key(seed))
    shake = lambda tree: jax.tree_util.tree_map(lambda x: x + jnp.asarray(rng.normal(size=x.shape) * 0.2), tree)
    return state._replace(actor_target=shake(state.actor), critic_target=shake(state.critic),
                          actor_opt=_warm_adam(state.actor_opt, rng), critic_opt=_warm_adam(state.critic_opt, rng),
                          step=jnp.asarray(step, jnp.int32))


def _random_batch(rng, obs_dim, low, high, n):
    terminated = (rng.random(n) < 0.25).astype(float)
    terminated[:2] = [1.0, 0.0]
    return Batch(rng.normal(size=(n, obs_dim)), rng.uniform(low, high, size=(n, len(low))), rng.normal(size=n),
                 rng.normal(size=(n, obs_dim)), terminated)


def _variant(state, batch, gamma, tau, actor_opt, critic_opt, eps=None, noise_clip=None, policy_delay=1, *,
             actor_through="updated", actor_row=0, polyak="after", online_target=False, target_gradient=False,
             keep_opt=False, fresh_opt=False, reduce="min", clip_noise=True, smooth=True, delay_from_old_step=False,
             count_step=True, batch_sum=False, polyak_swap=False, actor_sign=-1.0, mask=True, target_obs="next_obs"):
    """One update written out, with a switch for each typical mistake (all off: the right update)."""
    scale, offset = state.action_scale, state.action_offset

    def target_of(critic_params):
        actor, critic = (state.actor, critic_params) if online_target else (state.actor_target, state.critic_target)
        o = getattr(batch, target_obs)
        a = networks.actor_apply(actor, o, scale, offset)
        if eps is not None and smooth:
            a = jnp.clip(a + (jnp.clip(eps, -noise_clip, noise_clip) if clip_noise else eps), offset - scale, offset + scale)
        q = networks.critic_apply(critic, o, a)
        q_next = {"min": lambda: jnp.min(q, axis=0), "mean": lambda: jnp.mean(q, axis=0), "first": lambda: q[0]}[reduce]()
        y = batch.reward + gamma * ((1.0 - batch.terminated) if mask else 1.0) * q_next
        return y if target_gradient else jax.lax.stop_gradient(y)

    def critic_loss(critic_params):
        q = networks.critic_apply(critic_params, batch.obs, batch.action)
        squared = (q - target_of(critic_params)[None]) ** 2
        return jnp.sum(squared) if batch_sum else jnp.sum(jnp.mean(squared, axis=1))

    c_opt_in = critic_opt.init(state.critic) if fresh_opt else state.critic_opt
    updates, c_opt = critic_opt.update(jax.grad(critic_loss)(state.critic), c_opt_in, state.critic)
    critic = optax.apply_updates(state.critic, updates)
    actor, a_opt, actor_target, critic_target = state.actor, state.actor_opt, state.actor_target, state.critic_target
    do_actor = int((state.step if delay_from_old_step else state.step + 1) % policy_delay) == 0
    if polyak == "before" and do_actor:
        actor_target, critic_target = agent_lib.polyak_update(actor_target, state.actor, tau), agent_lib.polyak_update(critic_target, state.critic, tau)
    if do_actor:
        judge = critic if actor_through == "updated" else state.critic

        def actor_loss(p):
            q = networks.critic_apply(judge, batch.obs, networks.actor_apply(p, batch.obs, scale, offset))
            return actor_sign * jnp.mean(q if actor_row == "mean" else q[actor_row])

        a_opt_in = actor_opt.init(state.actor) if fresh_opt else state.actor_opt
        updates, a_opt = actor_opt.update(jax.grad(actor_loss)(state.actor), a_opt_in, state.actor)
        actor = optax.apply_updates(state.actor, updates)
    if ((polyak == "after" and do_actor) or polyak == "every_step") and polyak_swap:
        actor_target, critic_target = agent_lib.polyak_update(actor, actor_target, tau), agent_lib.polyak_update(critic, critic_target, tau)
    elif (polyak == "after" and do_actor) or polyak == "every_step":
        actor_target, critic_target = agent_lib.polyak_update(actor_target, actor, tau), agent_lib.polyak_update(critic_target, critic, tau)
    elif polyak == "hard" and do_actor:
        actor_target, critic_target = actor, critic
    if keep_opt:
        a_opt, c_opt = state.actor_opt, state.critic_opt
    return state._replace(actor=actor, critic=critic, actor_target=actor_target, critic_target=critic_target,
                          actor_opt=a_opt, critic_opt=c_opt, step=state.step + 1 if count_step else state.step)


def _leaf_names(tree) -> list[str]:
    return [jax.tree_util.keystr(path) for path, _ in jax.tree_util.tree_flatten_with_path(tree)[0]]


def _compare_states(label, what, yours, expected, before, candidates) -> float:
    """Every leaf of ``yours`` against ``expected``, part by part; the changes from ``before`` are what is compared."""
    if isinstance(yours, tuple) and len(yours) == 2 and isinstance(yours[0], agent_lib.AgentState):
        fail(label, f"({what}): you returned a pair (state, something); return the new AgentState alone.")
    if jax.tree_util.tree_structure(yours) != jax.tree_util.tree_structure(expected):
        kind = type(yours).__name__
        fail(label, f"({what}): you returned a {kind} whose pytree structure differs from the AgentState that came in "
                    f"({len(jax.tree_util.tree_leaves(yours))} leaves, expected {len(jax.tree_util.tree_leaves(expected))}). "
                    "Return an AgentState with every field (state._replace(...) keeps the ones you do not change), and each "
                    "optimizer state as optax returned it.")
    # each candidate is a whole update, formed only when yours is not the right one
    hint = diagnose(yours, expected, [(make_wrong, text) for text, make_wrong in candidates], FLOAT64)
    worst = 0.0
    for field, name in PARTS:
        y_part, e_part, b_part = getattr(yours, field), getattr(expected, field), getattr(before, field)
        paths = _leaf_names(e_part)
        for path, y, e, b in zip(paths, jax.tree_util.tree_leaves(y_part), jax.tree_util.tree_leaves(e_part),
                                 jax.tree_util.tree_leaves(b_part)):
            where = f"{name}{path}"
            if not jnp.issubdtype(jnp.asarray(e).dtype, jnp.floating):  # step and Adam's count: integers
                compare(label, f"{what}, {where}", np.asarray(y), np.asarray(e), 0.0, hint)  # counts: exactly
                continue
            change_y = np.asarray(y, np.float64) - np.asarray(b, np.float64) if np.shape(y) == np.shape(b) else np.asarray(y)
            worst = max(worst, compare(label, f"{what}, {where}, its change in this update", change_y,
                                       np.asarray(e, np.float64) - np.asarray(b, np.float64), FLOAT64, hint))
    return worst


DDPG_MISTAKES = [
    ("The actor stepped through the critic as it was before this update: the actor's step follows the critic that was "
     "just updated (DDPG's order: critic step, then actor step, then targets).", dict(actor_through="old")),
    ("The targets moved before the optimizer steps: Polyak-average towards the networks as they are after this update.",
     dict(polyak="before")),
    ("You copied the online networks into the targets: a hard copy is DQN's target network; DDPG moves them a "
     "fraction tau of the way.", dict(polyak="hard")),
    ("Your TD target comes from the online networks: it is computed with the target actor and the target critic.",
     dict(online_target=True)),
    ("Your TD target comes from the online networks and the critic's gradient flows into it: the target is computed "
     "with the target networks and is a constant for the critic's loss (no gradient through it).",
     dict(online_target=True, target_gradient=True)),
    ("The optimizer states are the ones that came in: return the states optax's update gave you, or Adam forgets its "
     "moments at every step.", dict(keep_opt=True)),
    ("You started each optimizer afresh (init inside the update): update the optimizer states that come in the agent "
     "state, so Adam keeps its moments.", dict(fresh_opt=True)),
    ("The step counter did not move: one critic update adds one to state.step.", dict(count_step=False)),
    ("Your critic loss sums the squared TD errors over the batch: average them (Adam's moments carry the gradient's scale "
     "from one step to the next, so the scale is not harmless).", dict(batch_sum=True)),
    ("You swapped target and online in the Polyak update: the targets move a fraction tau towards the online networks, "
     "not the online networks' values towards the targets'.", dict(polyak_swap=True)),
    ("Your actor follows +Q into the optimizer: the optimizer minimises, so the actor's loss is -Q, or it walks downhill "
     "on the critic.", dict(actor_sign=1.0)),
    ("You bootstrap through terminations: a terminal state has no future value.", dict(mask=False)),
    ("Your TD target evaluates the target networks at the current states: it looks one step ahead, at next_obs.",
     dict(target_obs="obs")),
]


@exercise_check
def ddpg_update(student_fn, seed: int = 38) -> None:
    """Exercise 6.4: ``student_fn(state, batch, gamma, tau, actor_optimizer, critic_optimizer)`` is DDPG's whole update.

    Compared with :func:`dpgcore.rl.agent.update` (``ddpg_config``) on two random agents, batches and configs:
    gamma, tau and both learning rates drawn afresh, two action boxes (one asymmetric), two network sizes.
    """
    label = "6.4"
    rng = np.random.default_rng([seed, 6, 4])
    worst = 0.0
    for trial, (obs_dim, low, high, hidden) in enumerate([(3, [-1.0, -3.0], [2.0, 0.5], (16, 16)), (5, [0.0], [4.0], (12, 8))]):
        config = agent_lib.ddpg_config(hidden=hidden, gamma=float(rng.uniform(0.8, 0.98)), tau=float(rng.uniform(0.05, 0.3)),
                                       actor_lr=float(rng.uniform(0.005, 0.03)), critic_lr=float(rng.uniform(0.005, 0.03)))
        state = _random_agent(rng, seed + trial, config, obs_dim, low, high, int(rng.integers(0, 500)))
        batch = _random_batch(rng, obs_dim, low, high, int(rng.integers(24, 40)))
        expected, _ = agent_lib.update(state, batch, jax.random.key(seed), config)
        actor_opt, critic_opt = config.optimizers()
        args = (state, batch, config.gamma, config.tau, actor_opt, critic_opt)
        candidates = [(text, functools.partial(_variant, *args, **switches)) for text, switches in DDPG_MISTAKES]
        candidates += [("You typed in gamma = 0.99: use the argument gamma (this call passes another value).",
                        functools.partial(_variant, state, batch, 0.99, config.tau, actor_opt, critic_opt))]
        candidates += [(f"You typed in tau = {t}: use the argument tau (this call passes another value).",
                        functools.partial(_variant, state, batch, config.gamma, t, actor_opt, critic_opt)) for t in (0.005, 0.001, 0.01)]
        yours = call_on_copies(label, student_fn, *args,
                               names=("state", "batch", "gamma", "tau", "actor_optimizer", "critic_optimizer"))
        worst = max(worst, _compare_states(label, f"DDPG update (gamma = {config.gamma:.3f}, tau = {config.tau:.3f})",
                                           yours, expected, state, candidates))
    passed(label, worst)


TD3_MISTAKES = [
    ("The delay is off by one: the actor and the targets update when the step counter, after this critic update, is a "
     "multiple of policy_delay.", dict(delay_from_old_step=True)),
    ("The actor followed the second critic: the DPG goes through the first critic only.", dict(actor_row=1)),
    ("You averaged the two target critics: TD3's target keeps the more pessimistic one.", dict(reduce="mean")),
    ("The smoothing noise was not clipped: clip it to [-noise_clip, noise_clip] before adding it.", dict(clip_noise=False)),
    ("You left out target policy smoothing: perturb the target action with the clipped noise first.", dict(smooth=False)),
    ("The targets moved at every critic update: they are delayed with the actor.", dict(polyak="every_step")),
    ("The actor updated at every critic update: it waits for policy_delay critic updates.", dict(policy_delay=1)),
    ("The actor stepped through the critic as it was before this update: it follows the critic just updated.",
     dict(actor_through="old")),
    ("Your TD target comes from the online networks: it is computed with the target actor and the target critics.",
     dict(online_target=True)),
    ("The optimizer states are the ones that came in: return the states optax's update gave you.", dict(keep_opt=True)),
    ("The step counter did not move: one critic update adds one to state.step.", dict(count_step=False)),
    ("The actor averaged both critics: the DPG goes through the first critic only.", dict(actor_row="mean")),
    ("You used only the first target critic: TD3's target keeps the smaller of the two.", dict(reduce="first")),
    ("You swapped target and online in the Polyak update: the targets move a fraction tau towards the online networks.",
     dict(polyak_swap=True)),
    ("Your actor follows +Q into the optimizer: the optimizer minimises, so the actor's loss is -Q.", dict(actor_sign=1.0)),
    ("You bootstrap through terminations: a terminal state has no future value.", dict(mask=False)),
    ("The actor stepped through the critic as it was before this update, and updated at every critic update.",
     dict(actor_through="old", policy_delay=1)),
    ("Your critic loss sums the squared TD errors over the batch: average them.", dict(batch_sum=True)),
    ("You started each optimizer afresh (init inside the update): update the optimizer states that come in the agent "
     "state, so Adam keeps its moments.", dict(fresh_opt=True)),
    ("The targets moved before the optimizer steps: Polyak-average towards the networks as they are after this update.",
     dict(polyak="before")),
]


@exercise_check
def td3_update(student_fn, seed: int = 39) -> None:
    """Exercise 7.5: ``student_fn(state, batch, eps, gamma, tau, noise_clip, policy_delay, actor_optimizer, critic_optimizer)``.

    TD3's whole update, compared with :func:`dpgcore.rl.agent.update` (``td3_config``): ``eps`` is the smoothing noise
    the library draws from its key (environment units), ``noise_clip`` one per action dimension (environment units).
    Two configs (policy_delay 3 and 2, gamma, tau, learning rates, noise and its clip drawn afresh), each at a step
    counter where the actor updates and at one where it does not.
    """
    label = "7.5"
    rng = np.random.default_rng([seed, 7, 5])
    worst = 0.0
    for trial, (obs_dim, low, high, delay) in enumerate([(3, [-1.0, -3.0], [2.0, 0.5], 3), (4, [0.0], [4.0], 2)]):
        config = agent_lib.td3_config(hidden=(16, 16), policy_delay=delay, gamma=float(rng.uniform(0.8, 0.98)),
                                      tau=float(rng.uniform(0.05, 0.3)), actor_lr=float(rng.uniform(0.005, 0.03)),
                                      critic_lr=float(rng.uniform(0.005, 0.03)), target_noise=float(rng.uniform(0.3, 0.5)),
                                      target_noise_clip=float(rng.uniform(0.15, 0.3)))  # many draws beyond the clip
        k = int(rng.integers(5, 100))
        # the actor updates after the first step and waits after the second; with delay 3 the second also tells an
        # off-by-one delay (waits there too) from no delay (updates)
        for step in (k * delay - 1, k * delay + delay - 2):
            state = _random_agent(rng, seed + trial, config, obs_dim, low, high, step)
            batch = _random_batch(rng, obs_dim, low, high, int(rng.integers(24, 40)))
            key = jax.random.key(int(rng.integers(0, 2**31)))
            expected, _ = agent_lib.update(state, batch, key, config)
            # the library's own draw (agent.batch_td_target), in environment units, and the clip in the same units
            eps = (config.target_noise * state.action_scale) * jax.random.normal(key, batch.action.shape, jnp.float32)
            noise_clip = config.target_noise_clip * state.action_scale
            actor_opt, critic_opt = config.optimizers()
            common = (state, batch, config.gamma, config.tau, actor_opt, critic_opt, eps, noise_clip, delay)
            candidates = [(text, functools.partial(_variant, *common[:8], switches.pop("policy_delay", delay), **switches))
                          for text, switches in ((t, dict(s)) for t, s in TD3_MISTAKES)]
            args = (state, batch, eps, config.gamma, config.tau, noise_clip, delay, actor_opt, critic_opt)
            yours = call_on_copies(label, student_fn, *args, names=("state", "batch", "eps", "gamma", "tau", "noise_clip",
                                                                    "policy_delay", "actor_optimizer", "critic_optimizer"))
            actor_turn = (step + 1) % delay == 0
            worst = max(worst, _compare_states(
                label, f"TD3 update (policy_delay = {delay}, state.step = {step}: the actor {'updates' if actor_turn else 'waits'})",
                yours, expected, state, candidates))
    passed(label, worst)
