r"""DDPG and TD3 as one pure, jitted update: TD3 is DDPG with three switches.

Critic (every step), with :math:`d` the *termination* flag (a time limit still bootstraps):

.. math::
    y = r + \gamma (1 - d)\, \min_{i \le N} Q_{\bar\phi_i}\big(s', \tilde a'\big), \qquad
    L(\phi_i) = \mathbb{E}\,\big(Q_{\phi_i}(s, a) - y\big)^2

Actor (every ``policy_delay`` steps), the DPG through the first critic:
:math:`\nabla_\theta\, \mathbb{E}\,Q_{\phi_1}(s, \mu_\theta(s))`, then Polyak targets
:math:`\bar\phi \leftarrow \tau\phi + (1 - \tau)\bar\phi`, :math:`\bar\theta \leftarrow \tau\theta + (1-\tau)\bar\theta`.

The three TD3 switches, independent of each other:

* ``clipped_double_q``: N = 2 critics and the minimum in the target (else N = 1);
* ``policy_delay``: actor and target updates every ``policy_delay`` critic updates (DDPG: 1);
* ``target_noise``: target policy smoothing, :math:`\tilde a' = \mathrm{clip}(\mu_{\bar\theta}(s') + \mathrm{clip}(\epsilon, -c, c))`,
  :math:`\epsilon \sim N(0, \text{target\_noise}^2)` (DDPG: 0, so :math:`\tilde a' = \mu_{\bar\theta}(s')`).

The pieces a student writes in notebooks 06, 07 and 10 (:func:`td_target`, :func:`clipped_double_q_target`,
:func:`smoothed_target_action`, :func:`actor_loss`, :func:`polyak_update`, and the Reacher set's linear step
:func:`dpgcore.constraints.reacher_lmo` for Frank-Wolfe) are functions with the exercises' signatures, held in
:class:`AgentCode` on the config (``config.code``); the update calls them from there, and
:func:`with_student_code` puts the student's in their place.

References:
  Lillicrap et al. (2016), Continuous control with deep reinforcement learning. ICLR.
  Fujimoto, van Hoof, Meger (2018), Addressing Function Approximation Error in
  Actor-Critic Methods. ICML.
"""

from __future__ import annotations

import functools
import pickle
from dataclasses import dataclass, replace
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import optax

from dpgcore import _validate, constraints
from dpgcore.rl import mimic
from dpgcore.rl._doors import check_action_bounds, check_capacity, check_dims, check_hidden, check_state
from dpgcore.rl.learner import Bound, Learner, no_sampler, no_write_back, uniform_sample
from dpgcore.rl.mimic import ActorUpdate
from dpgcore.rl.networks import actor_apply, actor_init, critic_apply, critic_init
from dpgcore.rl.replay import Batch

__all__ = [
    "LearnerConfig",
    "MAX_POLICY_DELAY",
    "AgentConfig",
    "ActorUpdate",
    "ddpg_config",
    "td3_config",
    "AgentState",
    "agent_init",
    "td_target",
    "clipped_double_q_target",
    "smoothed_target_action",
    "actor_loss",
    "polyak_update",
    "AgentCode",
    "STUDENT_CODE",
    "with_student_code",
    "batch_td_target",
    "critic_loss",
    "update",
    "update_many",
]

# which actor picks the TD target's next action (AgentConfig.target_actor)
TARGET_ACTORS = ("target", "online")
# the update counter (AgentState.step) is int32, so a policy delay beyond it would never come round
MAX_POLICY_DELAY = 2**31 - 1


# ---------------------------------------------------------------- the pieces a student writes (notebooks 06, 07, 10)


def td_target(reward, terminated, truncated, q_next, gamma):
    r""":math:`y = r + \gamma(1 - d)\,Q'`, elementwise (Exercise 6.1's signature): a termination stops the bootstrap, a
    truncation (a time limit) does not, so ``truncated`` is not used."""
    return reward + gamma * (1.0 - terminated) * q_next


def clipped_double_q_target(reward, terminated, q1_next, q2_next, gamma):
    r""":math:`r + \gamma(1 - d)\min(Q_1', Q_2')`, elementwise (Exercise 7.1's signature)."""
    return reward + gamma * (1.0 - terminated) * jnp.minimum(q1_next, q2_next)


def smoothed_target_action(next_action, eps, noise_clip, low, high):
    r""":math:`\mathrm{clip}(a' + \mathrm{clip}(\epsilon, -c, c), \text{low}, \text{high})`, in environment units (Exercise 7.2's signature)."""
    return jnp.clip(next_action + jnp.clip(eps, -noise_clip, noise_clip), low, high)


def actor_loss(actor, critic, obs, action_scale, action_offset):
    r""":math:`-\mathbb{E}_s\, Q_{\phi_1}(s, \mu_\theta(s))` (Exercise 6.2's signature); its gradient in ``actor`` is minus
    the DPG, :math:`\nabla_\theta\mu\,\nabla_a Q`. No projection layer: with ``action_set="reacher"`` the actor's loss is
    :func:`dpgcore.rl.mimic.projected_actor_loss`."""
    action = actor_apply(actor, obs, action_scale, action_offset)
    return -jnp.mean(critic_apply(critic, obs, action)[0])


def polyak_update(target, online, tau):
    r""":math:`\bar\phi \leftarrow \tau\phi + (1-\tau)\bar\phi`, leaf by leaf (Exercise 6.3's signature)."""
    return jax.tree_util.tree_map(lambda t, o: (1.0 - tau) * t + tau * o, target, online)


class AgentCode(NamedTuple):
    """The functions the update calls for its pieces, each with its exercise's signature; the library's by default.

    * ``td_target(reward, terminated, truncated, q_next, gamma)``: one critic (Exercise 6.1; ``truncated`` comes
      as zeros, since the replay batch keeps only the termination flag);
    * ``clipped_double_q_target(reward, terminated, q1_next, q2_next, gamma)``: two critics (Exercise 7.1);
    * ``smoothed_target_action(next_action, eps, noise_clip, low, high)``: with ``target_noise > 0`` (Exercise 7.2;
      ``eps`` and ``noise_clip`` in environment units, ``noise_clip`` one per action dimension);
    * ``actor_loss(actor, critic, obs, action_scale, action_offset)``: the DPG's loss, ``ActorUpdate("dpg")`` on the
      box (Exercise 6.2);
    * ``polyak_update(target, online, tau)``: every target update (Exercise 6.3);
    * ``lmo(g, slab, radius2)``: Frank-Wolfe's linear step for one direction ``g (2,)``, ``ActorUpdate("fw")``
      (Exercise 10.2), applied to a batch with ``jax.vmap``.

    They run inside ``jax.jit``, so they must be written with ``jax.numpy``.
    """

    td_target: Callable = td_target
    clipped_double_q_target: Callable = clipped_double_q_target
    smoothed_target_action: Callable = smoothed_target_action
    actor_loss: Callable = actor_loss
    polyak_update: Callable = polyak_update
    lmo: Callable = constraints.reacher_lmo


# the pieces a student can train with (see with_student_code)
STUDENT_CODE = AgentCode._fields
_LIBRARY_CODE = AgentCode()


@dataclass(frozen=True)
class LearnerConfig:
    """What DDPG, TD3 (:class:`AgentConfig`) and D4PG (:class:`dpgcore.rl.d4pg.D4PGConfig`) share: networks, Adam, targets.

    The defaults are small and fast for the labs: 64-64 networks, batch 128, Adam 1e-3,
    and Polyak ``tau = 0.01`` (the papers use 0.005; on InvertedPendulum-v5 with 64-64
    networks 0.01 solved all of five seeds by 15k steps, 0.005 three of five by 25k).
    """

    hidden: tuple = (64, 64)
    actor_lr: float = 1e-3
    critic_lr: float = 1e-3
    gamma: float = 0.99
    tau: float = 0.01
    batch_size: int = 128

    def __post_init__(self):
        object.__setattr__(self, "hidden", check_hidden(self.hidden))  # a tuple of ints: hashable, the config is a jit static
        for name in ("actor_lr", "critic_lr"):  # NaN must not pass: it trains to NaN in silence
            _validate.real(getattr(self, name), name, low=0.0, low_open=True, what="learning rate")
        object.__setattr__(self, "batch_size", _validate.count(self.batch_size, "batch_size", what="transitions per update"))
        # one update reads a batch of at least an observation, an action, a next observation, a reward and a flag
        _validate.fits(6.0 * self.batch_size, "batch_size", self.batch_size, "one batch (at least 6 float32 per transition)",
                       itemsize=4)
        _validate.probability(self.gamma, "gamma", high_open=True, what="the discount")
        _validate.probability(self.tau, "tau", low_open=True, what="the Polyak step")

    def optimizers(self):
        """The actor's and the critic's optax optimizers: Adam at ``actor_lr`` and ``critic_lr``."""
        return optax.adam(self.actor_lr), optax.adam(self.critic_lr)


@dataclass(frozen=True)
class AgentConfig(LearnerConfig):
    """DDPG's hyper-parameters (:class:`LearnerConfig`) and the three TD3 switches (see the module docstring)."""

    clipped_double_q: bool = False
    policy_delay: int = 1
    target_noise: float = 0.0
    target_noise_clip: float = 0.5
    # the fourth switch (notebooks 09, 10: dpgcore.rl.mimic): how the actor learns, the DPG, Search & Mimic or
    # Frank-Wolfe, with its step sizes and the actor's Adam epsilon, in one record: ActorUpdate("mimic", eta=0.05)
    actor_update: ActorUpdate = ActorUpdate()
    # the policy's output layer: "box" (tanh into the bounds) or "reacher", a projection onto the Reacher set, which the
    # critic's target and every kind of actor update see
    action_set: str = "box"
    # the TD target's next action: "target" (DDPG, TD3) or "online", the current actor (Double DQN's idea carried over,
    # "DDQN-AC" in Fujimoto et al. 2018, section 4.2, equation 8; notebook 07)
    target_actor: str = "target"
    # the functions the update calls for its pieces: the library's, or the student's (with_student_code)
    code: AgentCode = _LIBRARY_CODE

    def __post_init__(self):
        super().__post_init__()
        object.__setattr__(self, "clipped_double_q", _validate.boolean(self.clipped_double_q, "clipped_double_q"))
        object.__setattr__(self, "policy_delay", _validate.integer(self.policy_delay, "policy_delay", 1, MAX_POLICY_DELAY))
        _validate.real(self.target_noise, "target_noise", low=0.0, what="standard deviation, in units of the action scale")
        _validate.real(self.target_noise_clip, "target_noise_clip", low=0.0, what="clip, in units of the action scale")
        _validate.choice(self.target_actor, "target_actor", TARGET_ACTORS)
        mimic.check_actor_update(self.actor_update)
        _validate.choice(self.action_set, "action_set", mimic.ACTION_SETS)
        if self.actor_update.kind == "fw" and self.action_set != "reacher":
            raise ValueError(f"actor_update kind 'fw' needs action_set 'reacher' (a set with a linear maximisation oracle), "
                             f"got action_set {self.action_set!r}")
        _check_code(self)  # the pieces, once the switches that say which of them run are known to be valid

    @property
    def n_critics(self) -> int:
        return 2 if self.clipped_double_q else 1

    def __getstate__(self):
        """Pickling (to send the config to another process) refuses the student's functions: they live in this process."""
        yours = _student_pieces(self)
        if yours:
            raise pickle.PicklingError(f"this config trains with the student's {', '.join(yours)}, which cannot leave this "
                                       "process: train it here, with rl.train(...) or rl.train_many(..., workers=1)")
        return dict(self.__dict__)

    def optimizers(self):
        """Adam for the actor (with epsilon ``actor_update.adam_eps``: notebooks 09 and 10) and for the critic."""
        return optax.adam(self.actor_lr, eps=self.actor_update.adam_eps), optax.adam(self.critic_lr)

    def learner(self, capacity: int) -> Learner:
        """DDPG or TD3 (with its switches) as :func:`dpgcore.rl.train` runs it: one environment, uniform replay
        of ``capacity`` transitions, :func:`update_many` on each chunk."""
        capacity = check_capacity(capacity)
        return Learner("td3" if self.clipped_double_q else "ddpg", Bound(_agent_init, self), Bound(update_many, self),
                       Bound(uniform_sample, self), Bound(no_write_back, self), Bound(no_sampler, self), 1, capacity)


def ddpg_config(**overrides) -> AgentConfig:
    """DDPG as in Fujimoto et al.'s re-implementation: one critic, no delay, no smoothing."""
    return replace(AgentConfig(), **overrides)


def td3_config(**overrides) -> AgentConfig:
    """TD3: clipped double Q, policy delay 2, target smoothing 0.2 clipped at 0.5 (in units of the action scale)."""
    return replace(AgentConfig(clipped_double_q=True, policy_delay=2, target_noise=0.2, target_noise_clip=0.5), **overrides)


def with_student_code(config: AgentConfig, **functions) -> AgentConfig:
    """``config`` training with the student's functions in place of the library's (notebooks 06, 07 and 10).

    Each keyword is a field of :class:`AgentCode`, with its exercise's signature (listed there): ``td_target``,
    ``clipped_double_q_target``, ``smoothed_target_action``, ``actor_loss``, ``polyak_update``, ``lmo``. The
    result is ``replace(config, code=config.code._replace(**functions))``, checked once: every keyword a function
    that this config calls (``td_target`` needs one critic, ``clipped_double_q_target`` two, ``smoothed_target_action``
    ``target_noise > 0``, ``actor_loss`` the DPG on the box, ``lmo`` ``ActorUpdate("fw")``).

    The functions run inside ``jax.jit``, so they must use ``jax.numpy``. The library computes every piece through
    these same functions, so a student's function with the library's formula, in the same order, compiles to the
    same program: the same seed gives the same learning curve, bit for bit. A config with student code cannot be
    sent to another process (pickling it raises ``pickle.PicklingError``): train it with :func:`dpgcore.rl.train` or
    ``train_many(..., workers=1)``.

    Raises:
      ValueError: an unknown name, something that is not a function, or a piece this config does not call.
    """
    _validate.instance(config, "config", AgentConfig, how="rl.ddpg_config() or rl.td3_config()")
    unknown = sorted(set(functions) - set(STUDENT_CODE))
    if unknown:
        raise ValueError(f"with_student_code takes {', '.join(STUDENT_CODE)}; got {', '.join(unknown)}")
    return replace(config, code=config.code._replace(**functions))


def _check_code(config: AgentConfig) -> None:
    """ValueError naming the piece unless ``config.code`` is an :class:`AgentCode` of functions that the config calls."""
    if not isinstance(config.code, AgentCode):
        raise ValueError(f"code must be an rl.agent.AgentCode of functions, got {type(config.code).__name__}; "
                         "build it with with_student_code(config, td_target=...)")
    for name, fn in zip(STUDENT_CODE, config.code):
        if not callable(fn):
            raise ValueError(f"{name} must be a function ({name}(...) with Exercise {_EXERCISE[name]}'s signature), got {fn!r}")
    kind = config.actor_update.kind
    unused = {"td_target": "it has two critics: clipped_double_q_target computes its target",
              "clipped_double_q_target": "it has one critic: td_target computes its target",
              "smoothed_target_action": "target_noise is 0",
              "actor_loss": (f"its actor learns by {kind!r}, not the DPG" if kind != "dpg" else
                             "its actor has a projection layer (action_set 'reacher'): the loss is mimic.projected_actor_loss"),
              "lmo": f"its actor learns by {kind!r}; the linear step is Frank-Wolfe's (ActorUpdate('fw'))"}
    calls = {"td_target": config.n_critics == 1, "clipped_double_q_target": config.n_critics == 2,
             "smoothed_target_action": config.target_noise > 0,
             "actor_loss": kind == "dpg" and config.action_set == "box",
             "polyak_update": True, "lmo": kind == "fw"}
    for name in _student_pieces(config):
        if not calls[name]:
            raise ValueError(f"{name} is not used by this config ({unused[name]}); leave it out, or give it to a config "
                             "that calls it")
    if "lmo" in _student_pieces(config):
        _check_traceable_lmo(config.code.lmo)


def _check_traceable_lmo(lmo) -> None:
    """ValueError unless ``lmo`` traces under jax (as the Frank-Wolfe update calls it) and maps ``g (2,)`` to ``(2,)``."""
    g = jax.ShapeDtypeStruct((2,), jnp.float32)
    try:
        out = jax.eval_shape(lambda v: lmo(v, *mimic.REACHER_SET), g)
    except jax.errors.JAXTypeError as err:
        raise ValueError(f"lmo must run inside jax.jit on one direction g of shape (2,): write it with jax.numpy and make "
                         f"the choice with jnp.where, not if ({type(err).__name__})") from None
    if not (hasattr(out, "shape") and out.shape == (2,)):
        raise ValueError(f"lmo must return one point of shape (2,) for g of shape (2,), got {getattr(out, 'shape', out)}")


# the exercise each piece of AgentCode comes from, for the messages
_EXERCISE = {"td_target": "6.1", "actor_loss": "6.2", "polyak_update": "6.3", "clipped_double_q_target": "7.1",
             "smoothed_target_action": "7.2", "lmo": "10.2"}


def _student_pieces(config: AgentConfig) -> list[str]:
    """The names of the pieces of ``config.code`` that are not the library's."""
    return [name for name, fn, own in zip(STUDENT_CODE, config.code, _LIBRARY_CODE) if fn is not own]


def _actor_value_and_grad(s, obs, config: AgentConfig):
    """The DPG's actor loss and its gradient in the actor's parameters: through the projection layer, or ``code.actor_loss``."""
    if config.action_set != "box":  # DDPG through the projection layer
        return jax.value_and_grad(mimic.projected_actor_loss)(s.actor, s.critic, s, obs, config.action_set)
    return jax.value_and_grad(config.code.actor_loss)(s.actor, s.critic, obs, s.action_scale, s.action_offset)


class AgentState(NamedTuple):
    actor: list
    critic: list
    actor_target: list
    critic_target: list
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    step: jax.Array  # number of critic updates so far
    action_scale: jax.Array
    action_offset: jax.Array


def agent_init(key, obs_dim: int, action_dim: int, action_low, action_high, config: AgentConfig) -> AgentState:
    """Fresh networks (float32), identical targets, Adam states.

    Raises:
      ValueError: naming the argument: a key that is not a ``jax.random`` key, sizes that are not integers >= 1 (or
      networks past the memory budget), bounds that are not finite arrays of shape ``(action_dim,)`` with
      ``action_high > action_low``, or a config that is not an :class:`AgentConfig`.
    """
    key, obs_dim, action_dim = check_dims(key, obs_dim, action_dim, config, AgentConfig, "rl.ddpg_config() or rl.td3_config()")
    low, high = check_action_bounds(action_low, action_high, action_dim)
    return _agent_init(key, obs_dim, action_dim, jnp.asarray((high - low) / 2), jnp.asarray((high + low) / 2), config)


@functools.partial(jax.jit, static_argnums=(1, 2, 5))
def _agent_init(key, obs_dim, action_dim, action_scale, action_offset, config: AgentConfig) -> AgentState:
    # one compiled call instead of one eager dispatch (and compile) per layer
    k_actor, k_critic = jax.random.split(key)
    actor = actor_init(k_actor, obs_dim, action_dim, config.hidden)
    critic = critic_init(k_critic, obs_dim, action_dim, config.hidden, config.n_critics)
    actor_opt, critic_opt = config.optimizers()
    return AgentState(
        actor, critic, actor, critic, actor_opt.init(actor), critic_opt.init(critic), jnp.zeros((), jnp.int32),
        action_scale.astype(jnp.float32), action_offset.astype(jnp.float32),
    )


def batch_td_target(state: AgentState, batch: Batch, key, config: AgentConfig) -> jax.Array:
    r"""The critic's target for every transition of ``batch``, :math:`y = r + \gamma(1 - d)\min_i Q_{\bar\phi_i}(s', \tilde a')`,
    from the target networks; no gradient flows into it. Shape ``(B,)``.

    The next action comes from the target actor (``target_actor="online"``: the current one), smoothed by
    ``code.smoothed_target_action`` when ``target_noise > 0``; the target is ``code.td_target`` (one critic) or
    ``code.clipped_double_q_target`` (two).

    Raises:
      ValueError: ``state``, ``batch`` or ``config`` not an :class:`AgentState`, a :class:`~dpgcore.rl.replay.Batch`, an
      :class:`AgentConfig` (checked by type only, so the function also runs under ``jax.jit``).
    """
    check_state(state)
    _validate.instance(config, "config", AgentConfig, how="rl.ddpg_config() or rl.td3_config()")
    _validate.instance(batch, "batch", Batch, how="rl.replay_sample(buffer, rng, (batch_size,))")
    return _batch_td_target(state, batch, key, config)


def _batch_td_target(state: AgentState, batch: Batch, key, config: AgentConfig) -> jax.Array:
    next_actor = state.actor if config.target_actor == "online" else state.actor_target
    next_action = actor_apply(next_actor, batch.next_obs, state.action_scale, state.action_offset)
    if config.target_noise > 0:  # target policy smoothing, in environment units: eps and the clip scaled by the half-range
        eps = (config.target_noise * state.action_scale) * jax.random.normal(key, next_action.shape, jnp.float32)
        low, high = state.action_offset - state.action_scale, state.action_offset + state.action_scale
        next_action = config.code.smoothed_target_action(next_action, eps, config.target_noise_clip * state.action_scale, low, high)
    next_action = mimic.project_actions(next_action, config.action_set)  # identity for "box"
    q_next = critic_apply(state.critic_target, batch.next_obs, next_action)  # (N, B)
    if config.n_critics == 2:
        y = config.code.clipped_double_q_target(batch.reward, batch.terminated, q_next[0], q_next[1], config.gamma)
    else:
        no_truncation = jnp.zeros_like(batch.terminated)  # the batch keeps terminations only: truncations bootstrap
        y = config.code.td_target(batch.reward, batch.terminated, no_truncation, q_next[0], config.gamma)
    return jax.lax.stop_gradient(y)


def critic_loss(critic_params, batch: Batch, target: jax.Array):
    """Sum over critics of the mean squared TD error; also returns the Q-values ``(N, B)``."""
    q = critic_apply(critic_params, batch.obs, batch.action)
    return jnp.sum(jnp.mean((q - target[None]) ** 2, axis=1)), q


@functools.partial(jax.jit, static_argnums=3)
def update(state: AgentState, batch: Batch, key, config: AgentConfig):
    """One critic update and, every ``policy_delay`` steps, one actor and target update.

    Returns:
      ``(state, metrics)`` with metrics ``critic_loss``, ``actor_loss`` (0 on steps
      without an actor update), ``actor_updated``, ``q_mean``.
    """
    return _update(state, batch, key, config)


def _update(state: AgentState, batch: Batch, key, config: AgentConfig):
    actor_opt, critic_opt = config.optimizers()
    target = _batch_td_target(state, batch, key, config)
    (c_loss, q), c_grads = jax.value_and_grad(critic_loss, has_aux=True)(state.critic, batch, target)
    c_updates, critic_opt_state = critic_opt.update(c_grads, state.critic_opt, state.critic)
    critic = optax.apply_updates(state.critic, c_updates)
    state = state._replace(critic=critic, critic_opt=critic_opt_state, step=state.step + 1)

    def actor_step(s: AgentState):
        if config.actor_update.kind in ("mimic", "fw"):
            actor, actor_opt_state, a_loss = mimic.mimic_actor_step(s, batch.obs, config, actor_opt)
        else:
            a_loss, a_grads = _actor_value_and_grad(s, batch.obs, config)
            a_updates, actor_opt_state = actor_opt.update(a_grads, s.actor_opt, s.actor)
            actor = optax.apply_updates(s.actor, a_updates)
        s = s._replace(
            actor=actor, actor_opt=actor_opt_state,
            actor_target=config.code.polyak_update(s.actor_target, actor, config.tau),
            critic_target=config.code.polyak_update(s.critic_target, s.critic, config.tau),
        )
        return s, a_loss

    def skip(s: AgentState):
        return s, jnp.zeros_like(c_loss)  # the loss's dtype: float32 in training, float64 in the checks of 6.4 and 7.5

    if config.policy_delay == 1:
        state, a_loss = actor_step(state)
    else:
        state, a_loss = jax.lax.cond(state.step % config.policy_delay == 0, actor_step, skip, state)
    actor_updated = (state.step % config.policy_delay) == 0
    return state, {"critic_loss": c_loss, "actor_loss": a_loss, "actor_updated": actor_updated, "q_mean": jnp.mean(q)}


@functools.partial(jax.jit, static_argnums=3)
def update_many(state: AgentState, batches: Batch, key, config: AgentConfig):
    """``len(batches.reward)`` updates fused in one ``lax.scan`` (batches stacked on a leading axis).

    Returns:
      ``(state, metrics)``, each metric stacked over the updates.
    """
    keys = jax.random.split(key, batches.reward.shape[0])

    def body(s, inputs):
        batch, k = inputs
        return _update(s, batch, k, config)

    return jax.lax.scan(body, state, (batches, keys))
