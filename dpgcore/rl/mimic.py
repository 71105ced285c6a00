r"""The fourth switch: the actor learns by Search & Mimic or Frank-Wolfe instead of the DPG, optionally under a projection.

How the actor learns is one record on the config, :class:`ActorUpdate` (``config.actor_update``).
``ActorUpdate("mimic", eta, steps)``: search targets :math:`\bar a = \Pi(\Pi(\hat\mu(s)) + \eta\nabla_a Q_{\phi_1}(s, \cdot))`
(held fixed), then ``steps`` Adam steps on :math:`\frac{1}{|B|}\sum_s|\hat\mu_\theta(s) - \bar a_s|^2`, the
raw (pre-projection) output. With ``steps = 1`` this is DDPG with Adam's epsilon (``adam_eps``) divided by
:math:`2\eta` (notebook 09). ``ActorUpdate("fw", alpha, steps)`` (FWPO, Lin et al. 2021): the same regression onto the
state-wise Frank-Wolfe target :math:`\bar a = (1 - \alpha)\,\Pi(\hat\mu(s)) + \alpha\,\mathrm{LMO}(\nabla_a Q_{\phi_1}(s, \Pi(\hat\mu(s))))`,
``alpha`` = :math:`\alpha` (0.05 in the authors' code), a convex combination of two points of the set, so
always feasible; the LMO is ``config.code.lmo``, :func:`dpgcore.constraints.reacher_lmo` or the student's Exercise 10.2
(:func:`dpgcore.rl.agent.with_student_code`), applied to each state's gradient with ``jax.vmap``.
``action_set="reacher"`` (on the config, beside ``actor_update``: it is the policy's output layer, which the critic's
target and every kind of actor update see): the policy's action is :func:`dpgcore.constraints.project_reacher` of the actor's output
everywhere (critic target and DPG), as a projection layer; pair it with ``ConstrainedReacher-v5``, which projects
what the agent sends.

References:
  Lin, Hung, Yang, Hsieh, Liu (2021). Escaping from Zero Gradient: Revisiting Action-Constrained
  Reinforcement Learning via Frank-Wolfe Policy Optimization. UAI. arXiv:2102.11055.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import jax
import jax.numpy as jnp
import numpy as np
import optax

from dpgcore import _validate, constraints, searchmimic
from dpgcore.rl._doors import as_float32, check_state
from dpgcore.rl.networks import actor_apply, critic_apply

__all__ = ["ActorUpdate", "ACTOR_UPDATES", "ACTION_SETS", "REACHER_SET", "project_actions", "projected_actor_loss", "frank_wolfe_targets",
           "mimic_actor_step", "zero_gradient_fraction"]

ACTOR_UPDATES = ("dpg", "mimic", "fw")
ACTION_SETS = ("box", "reacher")
# action_set "reacher": the deck's set, (slab, radius2) = (0.1, 0.02), which ConstrainedReacher-v5 enforces
REACHER_SET = (0.1, 0.02)

# the fields each kind of update reads (adam_eps: every kind), for the message when one is set for nothing
_USES = {"dpg": ("adam_eps",), "mimic": ("eta", "steps", "adam_eps"), "fw": ("alpha", "steps", "adam_eps")}
# regression steps per actor update at most: each is one more pass of the actor over the batch on every update
MAX_STEPS = 1000


@dataclass(frozen=True)
class ActorUpdate:
    r"""How the actor learns (notebooks 09 and 10): the DPG, Search & Mimic or Frank-Wolfe, and the actor's Adam epsilon.

    ``AgentConfig.actor_update``; frozen and hashable, as the config is a static argument of the jitted update.

    Attributes:
      kind: ``"dpg"`` (DDPG's and TD3's step, the default), ``"mimic"`` (a search step in action space, then a
        regression onto its targets) or ``"fw"`` (FWPO: a regression onto Frank-Wolfe targets; needs the config's
        ``action_set="reacher"``, a set with a linear maximisation oracle).
      eta: ``"mimic"``: the search step size :math:`\eta` in action space, > 0.
      steps: ``"mimic"`` and ``"fw"``: optimiser steps on the regression per target, 1 to :data:`MAX_STEPS`.
      alpha: ``"fw"``: the Frank-Wolfe step :math:`\alpha` in (0, 1] (0.05 in the authors' code).
      adam_eps: the actor's Adam epsilon, >= 0 (every kind; notebook 09 matches DDPG and mimic with it).

    A field that ``kind`` does not read must keep its default (``ActorUpdate("dpg", steps=5)`` is refused):
    otherwise it would change nothing, in silence.

    Raises:
      ValueError: naming the field, what was given and what is allowed.
    """

    kind: str = "dpg"
    eta: float = 0.1
    steps: int = 1
    alpha: float = 0.05
    adam_eps: float = 1e-8

    def __post_init__(self):
        _validate.choice(self.kind, "ActorUpdate kind", ACTOR_UPDATES)
        # stored as plain Python numbers: equal records hash alike whatever numeric type was given
        object.__setattr__(self, "eta", _validate.real(self.eta, "ActorUpdate eta", low=0.0, low_open=True,
                                                       what="search step size"))
        object.__setattr__(self, "steps", _validate.integer(self.steps, "ActorUpdate steps", 1, MAX_STEPS))
        object.__setattr__(self, "alpha", _validate.probability(self.alpha, "ActorUpdate alpha", low_open=True,
                                                                what="the Frank-Wolfe step"))
        object.__setattr__(self, "adam_eps", _validate.real(self.adam_eps, "ActorUpdate adam_eps", low=0.0,
                                                            what="Adam epsilon"))
        unused = [f"{f.name}={getattr(self, f.name)!r}" for f in fields(self)
                  if f.name not in ("kind", *_USES[self.kind]) and getattr(self, f.name) != f.default]
        if unused:
            readers = "; ".join(f"{k!r} reads {', '.join(v)}" for k, v in _USES.items() if k != self.kind)
            raise ValueError(f"ActorUpdate kind {self.kind!r} does not use {', '.join(unused)}: leave it at its default "
                             f"({readers})")


def check_actor_update(value) -> ActorUpdate:
    """``value`` if it is an :class:`ActorUpdate` (whose fields were checked when it was made); else a ValueError."""
    if not isinstance(value, ActorUpdate):
        hint = f"; write actor_update=rl.ActorUpdate({value!r})" if isinstance(value, str) and value in ACTOR_UPDATES else ""
        raise ValueError(f"actor_update must be an rl.ActorUpdate, for example rl.ActorUpdate('mimic', eta=0.1), got "
                         f"{_validate.show(value)}{hint}")
    return value


def project_actions(actions, action_set: str):
    """The projection layer: identity for ``"box"`` (tanh already keeps the box), the Reacher set's projection otherwise."""
    if action_set == "box":
        return actions
    return constraints.project_reacher(actions, *REACHER_SET)


def projected_actor_loss(actor_params, critic_params, state, obs, action_set: str):
    r"""DDPG through the projection layer: :math:`-\mathbb{E}_s Q_{\phi_1}(s, \Pi(\hat\mu_\theta(s)))`."""
    action = project_actions(actor_apply(actor_params, obs, state.action_scale, state.action_offset), action_set)
    return -jnp.mean(critic_apply(critic_params, obs, action)[0])


def frank_wolfe_targets(state, obs, alpha: float, action_set: str = "reacher", lmo=constraints.reacher_lmo):
    r"""FWPO's targets :math:`(1 - \alpha)\,\Pi(\hat\mu(s)) + \alpha\,\mathrm{LMO}(\nabla_a Q_{\phi_1}(s, \Pi(\hat\mu(s))))`, held fixed.

    ``(B, 2)`` for ``obs`` of shape ``(B, obs_dim)``, in the actor's dtype. ``lmo(g, slab, radius2)`` is the linear
    step for one direction ``g (2,)`` (Exercise 10.2's signature), mapped over the batch with ``jax.vmap``.
    """
    if action_set != "reacher":
        raise ValueError(f"actor_update 'fw' needs a set with a linear maximisation oracle: action_set 'reacher', got {action_set!r}")
    act = project_actions(actor_apply(state.actor, obs, state.action_scale, state.action_offset), action_set)
    dqda = jax.grad(lambda a: jnp.sum(critic_apply(state.critic, obs, a)[0]))(act)
    corner = jax.vmap(lambda g: lmo(g, *REACHER_SET))(dqda).astype(act.dtype)
    return jax.lax.stop_gradient((1.0 - alpha) * act + alpha * corner)


def mimic_actor_step(state, obs, config, actor_opt):
    """Search once (or take the Frank-Wolfe target), then ``config.actor_update.steps`` optimiser steps on the mimic loss.

    Returns:
      ``(actor, actor_opt_state, loss)``, the loss at the first step (before any regression).
    """
    actor_fn = lambda p, o: actor_apply(p, o, state.action_scale, state.action_offset)
    critic_fn = lambda p, o, a: critic_apply(p, o, a)[0]
    project = None if config.action_set == "box" else (lambda a: project_actions(a, config.action_set))
    how = config.actor_update
    if how.kind == "fw":
        targets = frank_wolfe_targets(state, obs, how.alpha, config.action_set, config.code.lmo)
    else:
        targets = searchmimic.search_targets(state.actor, state.critic, obs, how.eta, actor_fn, critic_fn, project)

    def regression_step(carry, _):
        actor, opt_state = carry
        loss, grads = jax.value_and_grad(searchmimic.mimic_loss)(actor, obs, targets, actor_fn)
        updates, opt_state = actor_opt.update(grads, opt_state, actor)
        return (optax.apply_updates(actor, updates), opt_state), loss

    if how.steps == 1:  # no scan: the same program as one DDPG step, plus the search
        (actor, opt_state), loss = regression_step((state.actor, state.actor_opt), None)
        return actor, opt_state, loss
    (actor, opt_state), losses = jax.lax.scan(regression_step, (state.actor, state.actor_opt), None, length=how.steps)
    return actor, opt_state, losses[0]


def zero_gradient_fraction(state, obs, action_set: str = "reacher") -> float:
    r"""Fraction of states whose DPG through the projection layer is exactly zero, for the agent in ``state``.

    The actor's gradient in state ``s`` is :math:`\nabla_\theta\hat\mu^\top D\Pi(\hat a)^\top\nabla_a Q(s, \Pi(\hat a))`;
    this counts the states where :math:`D\Pi(\hat a)^\top\nabla_a Q = 0` exactly (in the corner wedges,
    whatever the critic says). Computed in float64 from the float32 networks.

    Args:
      state: an :class:`~dpgcore.rl.agent.AgentState` of DDPG or TD3 (its first critic is asked).
      obs: ``(N, obs_dim)`` states, for example ``buffer.obs[:buffer.size]``.
      action_set: ``"reacher"`` (two-dimensional actions) or ``"box"`` (no projection layer: the fraction is 0 unless
        the critic's gradient is).

    Raises:
      ValueError: naming the argument: not a DDPG/TD3 state, ``obs`` not a finite ``(N, obs_dim)`` array with N >= 1,
      an unknown ``action_set``, or ``"reacher"`` for an agent whose actions are not two-dimensional.
    """
    check_state(state)
    _validate.choice(action_set, "action_set", ACTION_SETS)
    W0 = state.critic[0][0] if state.critic and len(state.critic[0]) == 2 else None
    if W0 is None or np.ndim(W0) != 3:
        raise ValueError("state must be a DDPG or TD3 agent's state (critics stacked by rl.networks.critic_init), got one "
                         "whose critic is not; for D4PG use rl.d4pg.critic_distribution")
    action_dim = int(np.shape(state.actor[-1][0])[-1])
    obs_dim = int(np.shape(W0)[1]) - action_dim
    if action_set == "reacher" and action_dim != 2:
        raise ValueError(f"action_set 'reacher' needs two-dimensional actions (the Reacher set), but this agent's actions "
                         f"have {action_dim}")
    obs = _validate.array(obs, "obs", shape=(_validate.ANY, obs_dim), shape_text="(N, obs_dim)")
    if obs.shape[0] < 1:
        raise ValueError("obs must hold at least one state, got shape (0, obs_dim)")
    obs = jnp.asarray(as_float32(obs, "obs"))
    raw = actor_apply(state.actor, obs, state.action_scale, state.action_offset)
    act = project_actions(raw, action_set)
    dqda = jax.grad(lambda a: jnp.sum(critic_apply(state.critic, obs, a)[0]))(act)
    project = lambda v: project_actions(v, action_set)
    return constraints.zero_gradient_fraction(project, np.asarray(raw, np.float64), np.asarray(dqda, np.float64))
