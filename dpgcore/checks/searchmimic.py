"""Checks for notebook 09 (Search & Mimic), over :mod:`dpgcore.searchmimic`: the fixed search target, the mimic loss,
and the displacement after k regression steps in closed form.

Each reference comes from the library before the student's function runs (on copies of fresh float64 networks,
several step sizes, with and without the Reacher projection); the typical mistakes are named through
:func:`dpgcore.checks._base.diagnose`; no message states the solution's formula.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from dpgcore import constraints, searchmimic
from dpgcore.checks import _probes
from dpgcore.checks._base import (
    as_array,
    call_on_copies,
    compare,
    diagnose,
    exercise_check,
    explain_error,
    fail,
    passed,
)
from dpgcore.rl import networks

__all__ = ["search_target", "mimic_loss", "mimic_displacement"]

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


@exercise_check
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
            grads = _probes.run(student_fn, _probes.search_target_gradient, actor_fn, actor, q_fn, obs, eta, project)
        except Exception:  # numpy inside: nothing flows back, which is what a fixed target needs
            pass
        if grads is not None and any(np.any(np.asarray(g) != 0) for g in jax.tree_util.tree_leaves(grads)):
            fail(label, "(search target): a gradient flows from your target back into the actor's parameters. The target is "
                        "data for the regression: wrap it in jax.lax.stop_gradient.")
    passed(label, worst)


@exercise_check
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
            grads = _probes.run(student_fn, _probes.mimic_loss_gradient, actor_fn, actor, obs, targets)
        except Exception as err:
            fail(label, f"(mimic loss gradient): jax.grad failed on your loss ({type(err).__name__}: {err}). Write it with jax.numpy "
                        "so jax can differentiate it.")
        leaves = zip(jax.tree_util.tree_leaves(grads), jax.tree_util.tree_leaves(expected_grad))
        for i, (g, e) in enumerate(leaves):
            worst = max(worst, compare(label, f"gradient at the search point against -2 eta times the DDPG gradient, leaf {i}", g, e, EXACT,
                                       "The values agree but the gradient does not: does your loss use actor_fn(obs) itself, not a "
                                       "detached or projected copy?"))
    passed(label, worst)


# 9.3: a loop over k steps cannot reach k = 10^9; the closed form is one eigen- or singular-value decomposition
_singular = explain_error(np.linalg.LinAlgError, "J^T J is singular for this batch (fewer action rows B m than parameters "
                          "p, as for the course's networks), so it has no inverse. Gradient descent never moves along "
                          "a direction J^T J sends to zero: find what the series gives there without inverting.")


def _displacement_cases(rng):
    """(name, jacobians, dqda, eta, lr, k): full rank and singular J^T J, steps that overshoot, k up to 10^9."""
    cases = []
    for name, (B, m, p), overshoot, k in [
        ("one step", (7, 2, 5), 0.4, 1),
        ("a few steps", (9, 1, 4), 0.7, 6),
        ("k = 10^9", (6, 2, 6), 0.5, 10**9),
        ("an overshooting step", (8, 2, 3), 1.6, 25),
        ("J^T J singular (B m < p)", (3, 2, 9), 0.6, 40),
    ]:
        J, g = rng.normal(size=(B, m, p)), rng.normal(size=(B, m))
        if k == 10**9:
            # eigenvalues of J^T J spread over 1e-5..1: the slowest direction needs ~10^7 steps, so no loop gets there,
            # and float64 still resolves it (eigh's relative error on the smallest eigenvalue ~1e-11)
            u, _, vt = np.linalg.svd(J.reshape(-1, p), full_matrices=False)
            J = (u * np.logspace(0, -2.5, p)) @ vt
            J = J.reshape(B, m, p)
        lam_max = 2 * np.linalg.eigvalsh(np.einsum("bmp,bmq->pq", J, J))[-1] / B
        eta = float(rng.uniform(0.05, 2.0))
        cases.append((f"{name}: B = {B}, m = {m}, p = {p}, k = {k}", J, g, eta, overshoot / lam_max, k))
    return cases


def _displacement_variant(J, g, eta, lr, k, gain=2.0, per_state=True, per_component=False, steps=None):
    """k gradient steps with one slip: the square's factor (``gain``), the batch sum or the mean over components,
    the number of steps (all defaults: right)."""
    B, m, _ = J.shape
    scale = gain / (B if per_state else 1) / (m if per_component else 1)
    A, b = np.einsum("bmp,bmq->pq", J, J), np.einsum("bmp,bm->p", J, g)
    lam, V = np.linalg.eigh(A)
    k = k if steps is None else steps
    lam_h = scale * lam
    c = V.T @ (scale * eta * b)
    keep = lam > 1e-12 * lam[-1]
    series = np.zeros_like(lam)
    with np.errstate(over="ignore", invalid="ignore"):  # a slip that lengthens the step can diverge: no match then
        series[keep] = (1.0 - (1.0 - lr * lam_h[keep]) ** k) / lam_h[keep]
    return V @ (series * c)


@exercise_check
def mimic_displacement(student_fn, seed: int = 93) -> None:
    r"""Exercise 9.3: ``student_fn(jacobians, dqda, eta, lr, k)`` is :math:`\theta_k - \bar\theta` after k plain gradient
    steps on the mimic loss of a policy linear in theta, ``(p,)``.

    Checked on fresh batches: full-rank and singular :math:`J^\top J`, a step that overshoots the stiffest direction
    (:math:`1 - \alpha\lambda < 0`), and k from 1 to 10^9, against :func:`dpgcore.searchmimic.regression_displacement`.
    """
    label = "9.3"
    rng = np.random.default_rng(seed)
    worst = 0.0
    for name, J, g, eta, lr, k in _displacement_cases(rng):
        expected = np.asarray(searchmimic.regression_displacement(J, g, eta, lr, k))
        p = J.shape[2]
        yours = as_array(label, f"displacement, {name}", call_on_copies(label, student_fn, J, g, eta, lr, k,
                                                                            names=["jacobians", "dqda", "eta", "lr", "k"],
                                                                            explain=_singular), (p,))
        B, m = J.shape[:2]
        v = lambda **slip: (lambda: _displacement_variant(J, g, eta, lr, k, **slip))  # noqa: E731
        first = 2.0 * eta * lr * np.einsum("bmp,bm->p", J, g) / B
        limit = eta * np.linalg.lstsq(J.reshape(-1, p), g.reshape(-1), rcond=None)[0]
        mistakes = [
            (v(gain=1.0), "Your steps are half as long as the mimic loss's: the gradient of a squared distance "
                          "|J delta - eta g|^2 carries a factor 2 from the chain rule."),
            (v(per_state=False), f"Your steps are B = {B} times too long: you summed the loss over the batch; the mimic "
                                 "loss averages over the states."),
            (v(per_component=True), f"Your steps are m = {m} times too short: you averaged over the action components "
                                    "too; the loss sums each state's squared distance over its components."),
            (v(steps=k - 1), "You took k - 1 steps: delta_0 = 0 is where the regression starts, and k steps later "
                             "comes delta_k."),
            (v(steps=k + 1), "You took k + 1 steps: delta_0 = 0 is where the regression starts, and k steps later "
                             "comes delta_k."),
            (lambda: expected / eta, "Your displacement lacks the factor eta: the targets sit eta g_s away from the "
                                     "policy's actions, and the whole regression scales with that distance."),
            (lambda: -expected, "The sign is flipped: the regression moves the policy towards its targets, which lie "
                                "uphill along g."),
            (lambda: k * first, "You added k copies of the first step. After the first step the outputs have moved, "
                                "so the residual J delta - eta g, and with it the gradient, shrinks from step to step."),
            (lambda: first, "You returned one regression step (DDPG's) whatever k is: the displacement depends on k."),
            (lambda: limit, "You returned the regression solved exactly, the limit k -> infinity: after finitely many "
                            "steps the regression has not got there yet."),
        ]
        pointer = ("Write one gradient step as an affine map of delta, unroll it from delta_0 = 0 and sum the series "
                   "(Hints 1 and 2).")
        if k == 10**9:
            pointer = ("Right for the small k before but not here? No loop takes 10^9 steps, and stopping one early "
                       "leaves the slowest directions short: sum the series in closed form (Hint 2).")
        if "singular" in name:
            pointer = ("Right when J^T J is invertible? Here it is singular: along its null space the steps never "
                       "move, and the vector the series acts on has no component there (Hint 3).")
        # at k = 10^9 two exact closed forms (eigh, svd) differ by up to 3.6e-9 relative (worst of seeds 0-299:
        # the smallest eigenvalue carries H's conditioning, 1e5); a loop stopped early is off by far more
        rtol = 1e-7 if k == 10**9 else EXACT
        hint = diagnose(yours, expected, mistakes, rtol, pointer=pointer)
        worst = max(worst, compare(label, f"displacement, {name}", yours, expected, rtol, hint,
                                   describe=lambda i: f"parameter {i[0]}"))
    passed(label, worst)
