"""Checks for notebook 09 (Search & Mimic), over :mod:`dpgcore.searchmimic`: the fixed search target and the mimic loss.

Each reference comes from the library before the student's function runs (on copies of fresh float64 networks,
several step sizes, with and without the Reacher projection); the typical mistakes are named through
:func:`dpgcore.checks._base.diagnose`; no message states the solution's formula.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from dpgcore import constraints, searchmimic
from dpgcore.checks._base import call_on_copies, compare, diagnose, fail, passed
from dpgcore.rl import networks

__all__ = ["search_target", "mimic_loss"]

# float64 throughout: the references and the student's code differ by rounding only
EXACT = 1e-10


def _nets(seed, obs_dim, action_dim, hidden=(16, 16)):
    k1, k2 = jax.random.split(jax.random.key(seed))
    to64 = lambda tree: jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64), tree)
    actor = to64(networks.actor_init(k1, obs_dim, action_dim, hidden))
    critic = to64(networks.critic_init(k2, obs_dim, action_dim, hidden))
    # raw outputs spread over +-0.4 reach every region of the Reacher sets above
    actor_fn = lambda p, o: 0.4 * jnp.tanh(4.0 * networks.mlp_apply(p, o))
    critic_fn = lambda p, o, a: networks.critic_apply(p, o, a)[0]
    return actor, critic, actor_fn, critic_fn


def _rows(i):
    return f"state {i[0]}, component {i[1]}"


def search_target(student_fn, seed: int = 91) -> None:
    """Exercise 9.1: ``student_fn(actor_fn, critic_fn, obs, eta, project=None)`` is the fixed search target ``(B, m)``.

    ``actor_fn(obs) -> (B, m)`` raw outputs, ``critic_fn(obs, actions) -> (B,)``; with ``project``, the
    action is the projected raw output and the target is projected too. Checked on fresh float64
    networks, for several ``eta``, without and with the Reacher projection, and for the stop-gradient.
    """
    label = "9.1"
    rng = np.random.default_rng(seed)
    worst = 0.0
    cases = [(None, 0.3, 3, 2), (None, 0.05, 4, 1), (lambda a: constraints.project_reacher(a), 0.4, 3, 2)]
    for trial, (project, eta, obs_dim, action_dim) in enumerate(cases):
        actor, critic, actor_fn, critic_fn = _nets(seed + trial, obs_dim, action_dim)
        obs = jnp.asarray(rng.normal(size=(48, obs_dim)))
        a_fn = lambda o, p=actor: actor_fn(p, o)
        q_fn = lambda o, a: critic_fn(critic, o, a)
        expected = np.asarray(searchmimic.search_targets(actor, critic, obs, eta, actor_fn, critic_fn, project))
        yours = call_on_copies(label, student_fn, a_fn, q_fn, obs, eta, project,
                               names=["actor_fn", "critic_fn", "obs", "eta", "project"])
        where = "with the Reacher projection" if project else f"without projection, eta = {eta}, action_dim = {action_dim}"
        raw = np.asarray(a_fn(obs))
        proj = (lambda a: a) if project is None else (lambda a: np.asarray(project(a)))  # noqa: E731
        act = proj(raw)
        slope = lambda a: np.asarray(jax.grad(lambda b: jnp.sum(q_fn(obs, b)))(jnp.asarray(a)))  # noqa: E731
        dqda = slope(act)
        B = obs.shape[0]
        hint = diagnose(yours, expected, [
            (lambda: proj(act - eta * dqda), "You stepped against the gradient: the search climbs Q, it does not descend it."),
            (lambda: proj(act + dqda), "The step has no eta: scale the action gradient by the step size eta."),
            (act, "Your target is the policy's own action: add the search step along grad_a Q."),
            (lambda: proj(act + eta * dqda / B), f"Your step is {B} times too small: you differentiated the batch MEAN of Q, "
                                                 "which divides each state's slope by the batch size; differentiate the sum."),
            (lambda: proj(act + 2 * eta * dqda), "Your step is twice eta: the search step is eta times the action gradient."),
            (lambda: proj(act + eta**2 * dqda), "The step is eta times the action gradient, not eta^2."),
            (lambda: act + eta * dqda, "Your target leaves the allowed set: project it back (project(...)) after the search step."),
            (lambda: proj(raw + eta * dqda), "Start the step from the projected action project(actor_fn(obs)), the action "
                                             "the critic judged."),
            (lambda: proj(act + eta * slope(raw)), "Evaluate grad_a Q at the projected action, not at the raw output."),
            (lambda: raw + eta * slope(raw), "You searched from the raw output and did not project: start from the projected "
                                             "action, the one the critic judged, and project the result."),
        ], EXACT, pointer="Start from the policy's action, take one search step along grad_a Q there, and keep the result "
                          "fixed (Hint 1).")
        worst = max(worst, compare(label, f"search target {where}", yours, expected, EXACT, hint, describe=_rows))
        grads = None
        try:
            grads = jax.grad(lambda p: jnp.sum(jnp.asarray(student_fn(lambda o: actor_fn(p, o), q_fn, obs, eta, project))))(actor)
        except Exception:  # numpy inside: nothing flows back, which is what a fixed target needs
            pass
        if grads is not None and any(np.any(np.asarray(g) != 0) for g in jax.tree_util.tree_leaves(grads)):
            fail(label, "(search target): a gradient flows from your target back into the actor's parameters. The target is "
                        "data for the regression: wrap it in jax.lax.stop_gradient.")
    passed(label, worst)


def mimic_loss(student_fn, seed: int = 92) -> None:
    r"""Exercise 9.2: ``student_fn(actor_fn, obs, targets)`` is the mimic loss (a scalar).

    Also checks, on fresh float64 networks, the identity
    :math:`\nabla_\theta L(\bar\theta) = -2\eta\,\nabla_\theta \frac{1}{|B|}\sum_s Q(s, \mu_\theta(s))` to 1e-10.
    """
    label = "9.2"
    rng = np.random.default_rng(seed)
    worst = 0.0
    for trial, (eta, obs_dim, action_dim, batch) in enumerate(((0.2, 3, 3, 40), (1.5, 5, 2, 17))):
        actor, critic, actor_fn, critic_fn = _nets(seed + trial, obs_dim, action_dim)
        obs = jnp.asarray(rng.normal(size=(batch, obs_dim)))
        targets = searchmimic.search_targets(actor, critic, obs, eta, actor_fn, critic_fn)
        expected = float(searchmimic.mimic_loss(actor, obs, targets, actor_fn))
        ddpg = jax.grad(searchmimic.ddpg_loss)(actor, critic, obs, actor_fn, critic_fn)
        expected_grad = jax.tree_util.tree_map(lambda g: 2 * eta * g, ddpg)
        value = call_on_copies(label, student_fn, lambda o, p=actor: actor_fn(p, o), obs, targets,
                               names=["actor_fn", "obs", "targets"])
        diff = np.asarray(actor_fn(actor, obs)) - np.asarray(targets)
        sq = np.sum(diff**2, axis=1)
        hint = diagnose(value, expected, [
            (expected / action_dim, "You averaged over the action dimensions too: sum the squared error over the action's "
                                    "components, then average over states."),
            (expected / 2, "Your loss is half the mimic loss (the 1/2 of rlax's dpg_loss): drop it, so the gradient is "
                           "-2 eta times DDPG's."),
            (expected * batch, "You summed over the batch: average over the states instead."),
            (np.mean(np.sqrt(sq)), "You averaged the distances, not the squared distances: the loss squares the error."),
            (np.sqrt(np.mean(sq)), "You took the square root: the mimic loss is the mean squared distance."),
            (np.mean(np.sum(np.abs(diff), axis=1)), "You used the absolute error: the mimic loss squares it."),
            (float(np.sum(np.mean(diff, axis=0) ** 2)), "You averaged the errors before squaring: square each state's "
                                                        "error first, then average."),
            (-expected, "The sign is flipped: a loss to minimise is the squared distance itself."),
            (np.mean(np.sum((np.asarray(actor_fn(actor, obs)) ** 2 - np.asarray(targets) ** 2), axis=1)),
             "You subtracted the squares: square the difference between output and target."),
        ], EXACT, pointer="The loss is a squared distance between the raw output and its target per state, averaged over "
                          "the batch.")
        worst = max(worst, compare(label, f"mimic loss, batch {batch}, action_dim {action_dim}", value, expected, EXACT, hint))
        try:
            grads = jax.grad(lambda p: jnp.asarray(student_fn(lambda o: actor_fn(p, o), obs, targets)))(actor)
        except Exception as err:
            fail(label, f"(mimic loss gradient): jax.grad failed on your loss ({type(err).__name__}: {err}). Write it with jax.numpy "
                        "so jax can differentiate it.")
        leaves = zip(jax.tree_util.tree_leaves(grads), jax.tree_util.tree_leaves(expected_grad))
        for i, (g, e) in enumerate(leaves):
            worst = max(worst, compare(label, f"gradient at the search point against -2 eta times the DDPG gradient, leaf {i}", g, e, EXACT,
                                       "The values agree but the gradient does not: does your loss use actor_fn(obs) itself, not a "
                                       "detached or projected copy?"))
    passed(label, worst)
