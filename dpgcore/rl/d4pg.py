r"""D4PG: DDPG with a categorical critic, n-step targets, prioritized replay and K lockstep actors.

The critic outputs ``n_atoms`` logits per (state, action): a distribution :math:`p_\phi(s, a)` on the fixed
support :math:`z_1 < \dots < z_K`. Its target is the n-step distributional Bellman target, projected:

.. math::
    Y = \Pi\Big(\textstyle\sum_{t<m}\gamma^t r_t + \text{discount}\cdot z,\ \ p_{\bar\phi}(s_m, \mu_{\bar\theta}(s_m))\Big),
    \qquad L(\phi) = \mathbb{E}_i\big[w_i\, \mathrm{CE}(Y_i,\ p_\phi(s_i, a_i))\big]

(``discount`` :math:`=\gamma^m(1 - \text{terminated})` per sample, :mod:`dpgcore.rl.nstep`; :math:`\Pi` the triangle-kernel
projection of :mod:`dpgcore.distributional`; :math:`w_i` the importance weights of :mod:`dpgcore.rl.per`, 1 for
uniform replay; no gradient flows into :math:`Y`). The actor ascends the critic's **mean**,
:math:`\nabla_\theta \mathbb{E}_s \sum_k z_k p_{\phi,k}(s, \mu_\theta(s))`: the DPG through the expected value.
Priorities are :math:`|\mathbb{E}Y_i - \mathbb{E}p_\phi(s_i, a_i)|`, the TD error of the means.

The support per environment (:data:`SUPPORTS`) contains every discounted return the task can produce, so the
Bellman operator stays inside it; ``clipped_mass`` reports the target mass that fell outside anyway.

K actors: ``n_actors`` environments stepped in lockstep with one batched actor call (one update per env step
still). On a 2-core CPU this buys throughput, not another algorithm: the paper's 32-64 actors generate
data in parallel on separate machines, here they only share the Python overhead of a step.

References:
  Barth-Maron, Hoffman, Budden, Dabney, Horgan, TB, Muldal, Heess, Lillicrap (2018). Distributed
  Distributional Deterministic Policy Gradients. ICLR.
  Bellemare, Dabney, Munos (2017). A Distributional Perspective on Reinforcement Learning. ICML.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace

import jax
import jax.numpy as jnp
import numpy as np
import optax

from dpgcore import _validate
from dpgcore.rl._doors import as_float32, check_action_bounds, check_capacity, check_dims, check_state
from dpgcore.rl.agent import AgentState, LearnerConfig, polyak_update
from dpgcore.rl.learner import Bound, Learner
from dpgcore.rl.networks import actor_apply, actor_init, mlp_apply, mlp_init
from dpgcore.rl.nstep import NStepBatch, nstep_batch
from dpgcore.rl.per import PrioritizedSampler, beta_schedule
from dpgcore.rl.replay import ReplayBuffer

__all__ = [
    "SUPPORTS", "D4PGConfig", "d4pg_config", "d4pg_init", "categorical_target", "d4pg_update", "d4pg_update_many",
    "critic_distribution", "policy_value", "project_to_support",
]

# (v_min, v_max) per environment at gamma = 0.99: InvertedPendulum pays 1 per step, so returns lie in [0, 100];
# InvertedDoublePendulum at most about 9.4 per step (10 alive bonus minus penalties), so about [-10, 950];
# Pendulum pays between -16.3 and 0 per step, so [-1650, 0].
SUPPORTS = {"InvertedPendulum-v5": (0.0, 100.0), "InvertedDoublePendulum-v5": (-10.0, 950.0), "Pendulum-v1": (-1650.0, 0.0)}
# lockstep actors at most: each is an environment stepped in this one process (the paper's 32-64 run on other machines)
MAX_ACTORS = 256


@dataclass(frozen=True)
class D4PGConfig(LearnerConfig):
    """D4PG's hyper-parameters: networks, Adam and targets as DDPG's (:class:`dpgcore.rl.agent.LearnerConfig`), then the
    support of the categorical critic, the n-step return, prioritized replay and the number of actors."""

    v_min: float = 0.0
    v_max: float = 100.0
    n_atoms: int = 51
    n_step: int = 3
    prioritized: bool = True
    alpha: float = 0.6
    beta0: float = 0.4
    priority_eps: float = 1e-3
    n_actors: int = 1

    def __post_init__(self):
        super().__post_init__()
        v_min = _validate.real(self.v_min, "v_min", what="the support's lowest return")
        v_max = _validate.real(self.v_max, "v_max", what="the support's highest return")
        if not v_max > v_min:
            raise ValueError(f"v_max must exceed v_min (the support needs finite v_min < v_max), got [{v_min}, {v_max}]")
        object.__setattr__(self, "n_atoms", _validate.integer(self.n_atoms, "n_atoms", 2))
        object.__setattr__(self, "n_step", _validate.count(self.n_step, "n_step", what="rewards summed per target"))
        object.__setattr__(self, "n_actors", _validate.integer(self.n_actors, "n_actors", 1, MAX_ACTORS))
        # one update holds a batch of projected targets (batch_size, n_atoms) and windows (batch_size, n_step)
        _validate.fits(3.0 * self.batch_size * self.n_atoms, "n_atoms", self.n_atoms,
                       f"the projected targets of one batch of {self.batch_size} (float32)", itemsize=4)
        _validate.fits(4.0 * self.batch_size * self.n_step, "n_step", self.n_step,
                       f"the n-step windows of one batch of {self.batch_size} (float32)", itemsize=4)
        object.__setattr__(self, "prioritized", _validate.boolean(self.prioritized, "prioritized"))
        _validate.probability(self.alpha, "alpha", what="the priority exponent; 0 is uniform sampling")
        _validate.probability(self.beta0, "beta0", what="the importance-weight exponent at the start")
        _validate.real(self.priority_eps, "priority_eps", low=0.0, low_open=True, what="priority offset",
                       fix="so no transition gets probability 0")

    @property
    def support(self) -> jax.Array:
        return jnp.linspace(self.v_min, self.v_max, self.n_atoms, dtype=jnp.float32)

    def learner(self, capacity: int) -> Learner:
        """D4PG as :func:`dpgcore.rl.train` runs it: ``n_actors`` environments in lockstep, a buffer of ``capacity``
        transitions rounded up to a multiple of them, n-step windows drawn by priority (or uniformly), the new
        priorities written back after each chunk (so sampling uses priorities one chunk stale), and the target
        mass clipped off the support recorded at each evaluation (``clipped_mass``)."""
        capacity = check_capacity(capacity)
        K = self.n_actors
        return Learner("d4pg", Bound(_d4pg_init, self), Bound(_learner_update_many, self), Bound(_sample, self),
                       Bound(_write_back, self), Bound(_sampler_init, self), K, K * math.ceil(capacity / K),
                       host_metrics=("priority", "clipped_mass"), record_metrics=("clipped_mass",),
                       policy_value=Bound(_policy_value, self))


def d4pg_config(env_id: str, **overrides) -> D4PGConfig:
    """D4PG with the support of ``env_id`` (:data:`SUPPORTS`); ``overrides`` replace any field.

    Raises:
      ValueError: for an environment without a known support (pass ``v_min`` and ``v_max`` then).
    """
    _validate.string(env_id, "env_id", empty=False, what="a Gymnasium environment id")
    if env_id not in SUPPORTS and not {"v_min", "v_max"} <= set(overrides):
        raise ValueError(f"no return support known for {env_id!r} (env_id); pass v_min and v_max, or use one of {', '.join(SUPPORTS)}")
    v_min, v_max = SUPPORTS.get(env_id, (overrides.get("v_min"), overrides.get("v_max")))
    return replace(D4PGConfig(v_min=v_min, v_max=v_max), **overrides)


@functools.partial(jax.jit, static_argnums=(1, 2, 5))
def _d4pg_init(key, obs_dim, action_dim, action_scale, action_offset, config: D4PGConfig) -> AgentState:
    k_actor, k_critic = jax.random.split(key)
    actor = actor_init(k_actor, obs_dim, action_dim, config.hidden)
    critic = mlp_init(k_critic, (obs_dim + action_dim, *config.hidden, config.n_atoms))
    actor_opt, critic_opt = config.optimizers()
    return AgentState(actor, critic, actor, critic, actor_opt.init(actor), critic_opt.init(critic), jnp.zeros((), jnp.int32),
                      action_scale.astype(jnp.float32), action_offset.astype(jnp.float32))


def d4pg_init(key, obs_dim: int, action_dim: int, action_low, action_high, config: D4PGConfig) -> AgentState:
    """Fresh float32 actor and categorical critic (``n_atoms`` logits), identical targets, Adam states.

    Raises:
      ValueError: naming the argument, as :func:`dpgcore.rl.agent.agent_init` does; ``config`` must be a :class:`D4PGConfig`.
    """
    key, obs_dim, action_dim = check_dims(key, obs_dim, action_dim, config, D4PGConfig, _HOW)
    low, high = check_action_bounds(action_low, action_high, action_dim)
    return _d4pg_init(key, obs_dim, action_dim, jnp.asarray((high - low) / 2), jnp.asarray((high + low) / 2), config)


def _logits(critic, obs, action):
    return mlp_apply(critic, jnp.concatenate([obs, action], axis=-1))


def critic_distribution(state: AgentState, obs, action, config: D4PGConfig) -> jax.Array:
    """The online critic's probabilities ``(N, n_atoms)`` on ``config.support``, for ``obs (N, obs_dim)`` and
    ``action (N, action_dim)``.

    Raises:
      ValueError: ``state`` not a D4PG agent's state for ``config``, or ``obs``, ``action`` not finite arrays of
      those shapes.
    """
    obs, action = _check_agent_inputs(state, config, obs, action, with_action=True)
    return _critic_distribution(state, obs, action, config)


_HOW = "rl.d4pg.d4pg_config(env_id)"


def _check_agent_inputs(state, config, obs, action=(), with_action: bool = False):
    """The doors of :func:`critic_distribution` and :func:`policy_value`: a D4PG state and config, finite inputs of
    the agent's shapes (known from its networks); the arrays as float32."""
    check_state(state)
    _validate.instance(config, "config", D4PGConfig, how=_HOW)
    W0 = state.critic[0][0] if state.critic and len(state.critic[0]) == 2 else None
    W_last = state.critic[-1][0] if W0 is not None else None
    if W0 is None or np.ndim(W0) != 2 or np.shape(W_last)[-1] != config.n_atoms:
        raise ValueError(f"state must be a D4PG agent's state with a categorical critic of {config.n_atoms} atoms "
                         "(from rl.d4pg.d4pg_init with this config, or a D4PG run's TrainResult)")
    action_dim = int(np.shape(state.actor[-1][0])[-1])
    obs_dim = int(np.shape(W0)[0]) - action_dim
    obs = as_float32(_validate.array(obs, "obs", shape=(_validate.ANY, obs_dim), shape_text="(N, obs_dim)"), "obs")
    if with_action:
        action = _validate.array(action, "action", shape=(obs.shape[0], action_dim), shape_text="(N, action_dim)")
        action = as_float32(action, "action")
    return obs, action


def _critic_distribution(state: AgentState, obs, action, config: D4PGConfig) -> jax.Array:
    return jax.nn.softmax(_logits(state.critic, jnp.asarray(obs, jnp.float32), jnp.asarray(action, jnp.float32)), axis=-1)


def project_to_support(atoms, probs, support):
    r""":func:`dpgcore.distributional.categorical_projection` for ``(B, J)`` atoms, written as a scatter.

    Each atom's position :math:`b = (\mathrm{clip}(x) - z_1)/\Delta z` gives its lower neighbour
    :math:`l = \min(\lfloor b\rfloor, K - 2)` the mass :math:`(l + 1 - b)p` and :math:`l + 1` the mass :math:`(b - l)p`: the
    triangle kernel's two non-zero weights, so an atom on a grid point keeps all its mass (:math:`b = l`), unlike
    floor/ceil. Two scatters of ``B J`` entries instead of a dense ``(B, J, K)`` kernel: about 5 times faster on a CPU.

    Raises:
      ValueError: ``atoms`` and ``probs`` not finite arrays of one shape ``(B, J)``, or ``support`` not a finite,
      increasing, evenly spaced ``(K,)`` with K >= 2 (concrete arrays only: under ``jax.jit`` nothing is checked).
    """
    if any(_validate._is_tracer(x) for x in (atoms, probs, support)):  # under jax.jit: traced as it stands
        return _project_to_support(atoms, probs, support)
    shape = _validate.array(atoms, "atoms", ndim=2, shape_text="(B, J)").shape
    _validate.array(probs, "probs", shape=shape, shape_text="(B, J), the shape of atoms")
    z = _validate.array(support, "support", ndim=1, shape_text="(K,)")
    gaps = np.diff(z)
    if z.shape[0] < 2 or not np.all(gaps > 0) or not np.allclose(gaps, gaps[0], rtol=1e-4):
        span = f" from {z.min():.6g} to {z.max():.6g}" if z.size else ""
        raise ValueError(f"support must be an increasing, evenly spaced grid of K >= 2 atoms, got {z.size} atoms{span} "
                         f"that are not")
    return _project_to_support(jnp.asarray(atoms), jnp.asarray(probs), jnp.asarray(support))  # in the dtypes given


def _project_to_support(atoms, probs, support):
    K = support.shape[0]
    v_min, v_max = support[0], support[-1]
    b = (jnp.clip(atoms, v_min, v_max) - v_min) / ((v_max - v_min) / (K - 1))
    lower = jnp.clip(jnp.floor(b), 0, K - 2)
    upper_share = b - lower
    lower = lower.astype(jnp.int32)
    rows = jnp.broadcast_to(jnp.arange(atoms.shape[0])[:, None], lower.shape)
    out = jnp.zeros((atoms.shape[0], K), probs.dtype).at[rows, lower].add(probs * (1 - upper_share))
    return out.at[rows, lower + 1].add(probs * upper_share)


def categorical_target(state: AgentState, batch: NStepBatch, config: D4PGConfig):
    """The projected n-step target ``(B, n_atoms)`` (no gradient) and the target mass clipped off the support ``(B,)``.

    Raises:
      ValueError: ``state``, ``batch`` or ``config`` not an agent state, a :class:`~dpgcore.rl.nstep.NStepBatch`
      (:func:`dpgcore.rl.nstep.nstep_batch`), a :class:`D4PGConfig` (checked by type only: it also runs under ``jax.jit``).
    """
    check_state(state)
    _validate.instance(config, "config", D4PGConfig, how=_HOW)
    _validate.instance(batch, "batch", NStepBatch, how="rl.nstep.nstep_batch(buffer, idx, n_step, gamma)")
    return _categorical_target(state, batch, config)


def _categorical_target(state: AgentState, batch: NStepBatch, config: D4PGConfig):
    support = config.support
    next_action = actor_apply(state.actor_target, batch.next_obs, state.action_scale, state.action_offset)
    p_next = jax.nn.softmax(_logits(state.critic_target, batch.next_obs, next_action), axis=-1)
    atoms = batch.reward[..., None] + batch.discount[..., None] * support
    target = _project_to_support(atoms, p_next, support)
    clipped = jnp.sum(p_next * ((atoms < config.v_min) | (atoms > config.v_max)), axis=-1)
    return jax.lax.stop_gradient(target), clipped


def _cross_entropy_loss(critic, batch: NStepBatch, target):
    """The critic's loss: the importance-weighted mean cross-entropy of its distribution to the projected target."""
    log_p = jax.nn.log_softmax(_logits(critic, batch.obs, batch.action), axis=-1)
    cross_entropy = -jnp.sum(target * log_p, axis=-1)
    return jnp.mean(batch.weight * cross_entropy), jnp.exp(log_p)


def _mean_value_loss(actor, critic, state: AgentState, obs, support):
    """The actor's loss: minus the critic's mean return at the actor's actions (the DPG through the expected value)."""
    action = actor_apply(actor, obs, state.action_scale, state.action_offset)
    return -jnp.mean(jax.nn.softmax(_logits(critic, obs, action), axis=-1) @ support)


def _update(state: AgentState, batch: NStepBatch, config: D4PGConfig):
    actor_opt, critic_opt = config.optimizers()
    support = config.support
    target, clipped = categorical_target(state, batch, config)
    (c_loss, p), c_grads = jax.value_and_grad(_cross_entropy_loss, has_aux=True)(state.critic, batch, target)
    c_updates, critic_opt_state = critic_opt.update(c_grads, state.critic_opt, state.critic)
    critic = optax.apply_updates(state.critic, c_updates)
    a_loss, a_grads = jax.value_and_grad(_mean_value_loss)(state.actor, critic, state, batch.obs, support)
    a_updates, actor_opt_state = actor_opt.update(a_grads, state.actor_opt, state.actor)
    actor = optax.apply_updates(state.actor, a_updates)
    state = state._replace(
        actor=actor, critic=critic, actor_opt=actor_opt_state, critic_opt=critic_opt_state, step=state.step + 1,
        actor_target=polyak_update(state.actor_target, actor, config.tau),
        critic_target=polyak_update(state.critic_target, critic, config.tau),
    )
    q = p @ support
    metrics = {"critic_loss": c_loss, "actor_loss": a_loss, "q_mean": jnp.mean(q), "clipped_mass": jnp.mean(clipped),
               "priority": jnp.abs(target @ support - q)}
    return state, metrics


@functools.partial(jax.jit, static_argnums=2)
def d4pg_update(state: AgentState, batch: NStepBatch, config: D4PGConfig):
    """One critic and one actor update; metrics ``critic_loss, actor_loss, q_mean, clipped_mass, priority (B,)``."""
    return _update(state, batch, config)


@functools.partial(jax.jit, static_argnums=2)
def d4pg_update_many(state: AgentState, batches: NStepBatch, config: D4PGConfig):
    """``len(batches.reward)`` updates fused in one ``lax.scan``; metrics stacked over the updates."""
    return jax.lax.scan(lambda s, b: _update(s, b, config), state, batches)


def policy_value(state: AgentState, obs, config: D4PGConfig) -> jax.Array:
    """The critic's mean return at ``(obs, mu(obs))``, ``(N,)``: what the Monte Carlo returns estimate.

    Raises:
      ValueError: as :func:`critic_distribution`.
    """
    obs, _ = _check_agent_inputs(state, config, obs)
    return _policy_value(state, jnp.asarray(obs), config)


def _policy_value(state: AgentState, obs, config: D4PGConfig) -> jax.Array:
    """:func:`policy_value` without the door: the learner's ``policy_value``, traced by the loop's value estimates."""
    action = actor_apply(state.actor, obs, state.action_scale, state.action_offset)
    return _critic_distribution(state, obs, action, config) @ config.support


def _learner_update_many(state: AgentState, batches: NStepBatch, key, config: D4PGConfig):
    return d4pg_update_many(state, batches, config)  # no randomness in the update: the key is not needed


def _sampler_init(capacity: int, config: D4PGConfig):
    """``(sampler, transitions it has seen)``; None for uniform replay."""
    return (PrioritizedSampler(capacity, config.alpha, config.priority_eps), 0) if config.prioritized else None


def _sample(sampler, buffer: ReplayBuffer, rng: np.random.Generator, n_updates: int, step: int, total_steps: int,
            config: D4PGConfig):
    """``n_updates`` batches of n-step windows; the slots written since the last call enter the tree at the maximum priority."""
    shape = (n_updates, config.batch_size)
    if sampler is None:
        idx, weight = rng.integers(0, buffer.size, size=shape), None
    else:
        per_sampler, seen = sampler
        capacity = len(buffer.reward)
        new = min(step - seen, capacity)  # step: transitions written so far, one per env step
        if new > 0:
            per_sampler.add((buffer.pointer - new + np.arange(new)) % capacity)
        idx, weight = per_sampler.sample(rng, shape, beta_schedule(step, total_steps, config.beta0))
        sampler = (per_sampler, step)
    return sampler, nstep_batch(buffer, idx, config.n_step, config.gamma, stride=config.n_actors, weight=weight), idx


def _write_back(sampler, idx, host_metrics: dict, config: D4PGConfig):
    """The chunk's priorities, ``|E Y - E Z|`` per sample, into the sum tree."""
    if sampler is not None:
        sampler[0].update(idx, host_metrics["priority"])
    return sampler
