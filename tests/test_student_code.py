"""The student-code switch of notebooks 06, 07 and 10: the student's functions train the agent in place of the library's."""

import dataclasses
import json
import pickle

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dpgcore import constraints, rl
from dpgcore.rl import agent as agent_lib
from dpgcore.rl import networks
from dpgcore.rl.replay import Batch


def td_target(reward, terminated, truncated, q_next, gamma):
    return reward + gamma * (1.0 - terminated) * q_next


def clipped_double_q_target(reward, terminated, q1_next, q2_next, gamma):
    return reward + gamma * (1.0 - terminated) * jnp.minimum(q1_next, q2_next)


def smoothed_target_action(next_action, eps, noise_clip, low, high):
    return jnp.clip(next_action + jnp.clip(eps, -noise_clip, noise_clip), low, high)


def actor_loss(actor, critic, obs, action_scale, action_offset):
    return -jnp.mean(networks.critic_apply(critic, obs, networks.actor_apply(actor, obs, action_scale, action_offset))[0])


def polyak_update(target, online, tau):
    return jax.tree_util.tree_map(lambda t, o: (1 - tau) * t + tau * o, target, online)


def reacher_lmo(g, slab, radius2):
    # Exercise 10.2 as a student writes it for the agent: one direction, jax.numpy, the choice by jnp.where
    disk = jnp.sqrt(radius2) * g / jnp.linalg.norm(g)
    corners = constraints.reacher_corners(slab, radius2)
    return jnp.where(jnp.abs(disk[0] + disk[1]) <= slab, disk, corners[jnp.argmax(corners @ g)])


def _batches(rng, n, obs_dim, action_dim, batch=16):
    f = np.float32
    return Batch(rng.normal(size=(n, batch, obs_dim)).astype(f), rng.uniform(-1, 1, size=(n, batch, action_dim)).astype(f),
                 rng.normal(size=(n, batch)).astype(f), rng.normal(size=(n, batch, obs_dim)).astype(f),
                 (rng.random((n, batch)) < 0.2).astype(f))


@pytest.mark.parametrize("base,functions", [
    (rl.ddpg_config(batch_size=16), dict(td_target=td_target, actor_loss=actor_loss, polyak_update=polyak_update)),
    (rl.td3_config(batch_size=16), dict(clipped_double_q_target=clipped_double_q_target, actor_loss=actor_loss, polyak_update=polyak_update)),
    (rl.td3_config(batch_size=16), dict(clipped_double_q_target=clipped_double_q_target, smoothed_target_action=smoothed_target_action,
                                        actor_loss=actor_loss, polyak_update=polyak_update)),
])
def test_the_library_formulas_as_student_code_give_the_same_updates(base, functions):
    rng = np.random.default_rng(0)
    low, high = [-1.0, -3.0], [2.0, 0.5]  # asymmetric: the smoothing's environment units are exercised
    state = agent_lib.agent_init(jax.random.key(1), 3, 2, low, high, base)
    batches = _batches(rng, 6, 3, 2)
    theirs, _ = agent_lib.update_many(state, batches, jax.random.key(2), base)
    yours, _ = agent_lib.update_many(state, batches, jax.random.key(2), rl.with_student_code(base, **functions))
    # the same formulas in the same order compile to the same code: bit for bit, DDPG and TD3 alike
    for a, b in zip(jax.tree_util.tree_leaves(theirs), jax.tree_util.tree_leaves(yours)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_student_code_is_used_in_the_update():
    # a deliberately wrong target (no bootstrap) must change the critic: the hook is not ignored
    base = rl.ddpg_config(batch_size=16)
    state = agent_lib.agent_init(jax.random.key(1), 3, 1, [-1.0], [1.0], base)
    batches = _batches(np.random.default_rng(0), 3, 3, 1)
    theirs, _ = agent_lib.update_many(state, batches, jax.random.key(2), base)
    reward_only = rl.with_student_code(base, td_target=lambda r, te, tr, q, g: r)
    yours, _ = agent_lib.update_many(state, batches, jax.random.key(2), reward_only)
    assert not np.array_equal(np.asarray(theirs.critic[0][0]), np.asarray(yours.critic[0][0]))


def _leaves_equal(a, b) -> bool:
    return all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)))


def _fw_updates(config, seed=3):
    base = rl.ddpg_config(batch_size=16, actor_update=rl.ActorUpdate("fw"), action_set="reacher")
    state = agent_lib.agent_init(jax.random.key(seed), 4, 2, [-1.0, -1.0], [1.0, 1.0], base)
    batches = _batches(np.random.default_rng(seed), 5, 4, 2)
    return agent_lib.update_many(state, batches, jax.random.key(seed + 1), config(base))[0]


def test_the_library_lmo_as_student_code_gives_the_same_frank_wolfe_update():
    theirs = _fw_updates(lambda base: base)
    # the library's LMO behind a function of the exercise's signature: a different config (the hook is taken), the
    # same program, so the same update bit for bit
    wrapped = _fw_updates(lambda base: rl.with_student_code(base, lmo=lambda g, slab, radius2: constraints.reacher_lmo(g, slab, radius2)))
    assert _leaves_equal(theirs, wrapped)
    # a student's version (another formula for the disk's maximiser): the same update up to float32 rounding
    yours = _fw_updates(lambda base: rl.with_student_code(base, lmo=reacher_lmo))
    for a, b in zip(jax.tree_util.tree_leaves(theirs), jax.tree_util.tree_leaves(yours)):
        np.testing.assert_allclose(np.asarray(a, np.float64), np.asarray(b, np.float64), rtol=1e-5, atol=1e-6)  # float32 networks


def test_a_wrong_lmo_changes_the_frank_wolfe_update():
    # the minimiser of <g, c> instead of the maximiser: the hook is not ignored
    theirs = _fw_updates(lambda base: base)
    wrong = _fw_updates(lambda base: rl.with_student_code(base, lmo=lambda g, slab, radius2: constraints.reacher_lmo(-g, slab, radius2)))
    assert not np.array_equal(np.asarray(theirs.actor[0][0]), np.asarray(wrong.actor[0][0]))


def test_with_student_code_rejects_unknown_names_and_non_functions():
    with pytest.raises(ValueError, match="td_target"):
        rl.with_student_code(rl.ddpg_config(), critic_loss=td_target)
    with pytest.raises(ValueError, match="td_target must be a function"):
        rl.with_student_code(rl.ddpg_config(), td_target=3)
    with pytest.raises(ValueError, match="code must be an rl.agent.AgentCode"):
        rl.AgentConfig(code=(td_target,))


@pytest.mark.parametrize("config,name", [
    (rl.td3_config(), "td_target"),  # two critics: the clipped target runs
    (rl.ddpg_config(), "clipped_double_q_target"),
    (rl.ddpg_config(), "smoothed_target_action"),  # target_noise 0
    (rl.ddpg_config(action_set="reacher"), "actor_loss"),  # the projected loss runs
    (rl.ddpg_config(actor_update=rl.ActorUpdate("mimic")), "actor_loss"),
    (rl.ddpg_config(), "lmo"),  # only Frank-Wolfe takes the linear step
])
def test_a_piece_the_config_does_not_call_is_refused_with_its_name(config, name):
    with pytest.raises(ValueError, match=f"{name} is not used by this config"):
        rl.with_student_code(config, **{name: globals().get(name, reacher_lmo)})


def test_a_config_with_student_code_cannot_be_pickled_and_says_where_to_train_it():
    config = rl.with_student_code(rl.ddpg_config(), td_target=td_target, polyak_update=polyak_update)
    with pytest.raises(pickle.PicklingError, match=r"td_target, polyak_update.*rl\.train\(\.\.\.\) or rl\.train_many\(\.\.\., workers=1\)"):
        pickle.dumps(config)
    assert pickle.loads(pickle.dumps(rl.td3_config())) == rl.td3_config()  # the library's code travels


def test_the_record_names_the_code_that_trained():
    from dpgcore.rl.loop import _config_record

    record = _config_record(rl.with_student_code(rl.ddpg_config(), td_target=td_target))
    assert record["code"]["td_target"] == f"{__name__}.td_target"
    assert record["code"]["polyak_update"] == "dpgcore.rl.agent.polyak_update"
    assert record["action_set"] == "box" and record["hidden"] == (64, 64)
    assert record["actor_update"] == dataclasses.asdict(rl.ActorUpdate())  # the record inside the config, by its fields
    json.dumps(record)  # JSON-ready


def test_default_config_trains_with_the_library_code():
    for config in (rl.ddpg_config(), rl.td3_config()):
        assert config.code == agent_lib.AgentCode()
        assert config.code.td_target is agent_lib.td_target and config.code.actor_loss is agent_lib.actor_loss
        assert config.code.lmo is constraints.reacher_lmo


def _numpy_lmo(g, slab, radius2):  # Exercise 10.2 in numpy with an if: right on one direction, but jax cannot trace it
    g = np.asarray(g, dtype=np.float64)
    disk = np.sqrt(radius2) * g / np.linalg.norm(g)
    if abs(disk[0] + disk[1]) <= slab:
        return disk
    corners = np.asarray(constraints.reacher_corners(slab, radius2))
    return corners[np.argmax(corners @ g)]


def _if_lmo(g, slab, radius2):  # jax.numpy, but the choice by a Python if
    disk = jnp.sqrt(radius2) * g / jnp.linalg.norm(g)
    return disk if jnp.abs(disk[0] + disk[1]) <= slab else constraints.reacher_corners(slab, radius2)[0]


@pytest.mark.parametrize("lmo,match", [
    (_numpy_lmo, r"lmo must run inside jax.jit .* jnp.where, not if \(TracerArrayConversionError\)"),
    (_if_lmo, r"lmo must run inside jax.jit .* jnp.where, not if \(TracerBoolConversionError\)"),
    (lambda g, slab, radius2: jnp.zeros(3), r"lmo must return one point of shape \(2,\) for g of shape \(2,\), got \(3,\)"),
])
def test_an_lmo_the_agent_cannot_call_is_refused_once_with_the_reason(lmo, match):
    with pytest.raises(ValueError, match=match):
        rl.with_student_code(rl.ddpg_config(actor_update=rl.ActorUpdate("fw"), action_set="reacher"), lmo=lmo)
