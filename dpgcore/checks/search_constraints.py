"""Checks for notebooks 09 (Search & Mimic) and 10 (action constraints)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from dpgcore import constraints, searchmimic
from dpgcore.checks._base import call_on_copies, compare, diagnose, fail, passed
from dpgcore.rl import networks

__all__ = ["search_target", "mimic_loss", "project_reacher", "reacher_lmo"]

# float64 throughout: the references and the student's code differ by rounding only
EXACT = 1e-10

# the deck's set and two others, so hard-coded 0.1 and 0.02 do not pass (each needs slab^2 < 2 radius2)
_SETS = ((0.1, 0.02), (0.2, 0.05), (0.05, 0.004))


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


_WHERE = dict(zip(constraints.REGIONS, ("inside the set", "beyond a slab face", "beyond an arc", "in a corner's wedge")))


def reacher_points(rng, slab, radius2, n=60, beyond=(0.01, 0.3), arc_beyond=(0.05, 2.0), spread=0.95) -> dict:
    """``n`` points ``(n, 2)`` whose projections land on each region of the Reacher set, keyed by ``constraints.REGIONS``.

    ``beyond``: the range of distances past a face or a corner; ``arc_beyond``: of the relative radius past an arc;
    ``spread``: how far along a face or an arc the points reach (1 = to its ends). Also the regions of
    tests/test_constraints.py.
    """
    R = np.sqrt(radius2)
    n_line = np.array([1.0, 1.0]) / np.sqrt(2)
    tangent = np.array([1.0, -1.0]) / np.sqrt(2)
    half = np.sqrt(radius2 - slab * slab / 2)
    corners = np.asarray(constraints.reacher_corners(slab, radius2))
    box = rng.uniform(-R, R, (40 * n, 2))
    inside = box[np.asarray(constraints.reacher_violation(box, slab, radius2)) == 0][:n]
    sign = rng.choice([-1.0, 1.0], (n, 1))
    face = sign * slab / np.sqrt(2) * n_line + rng.uniform(-spread, spread, (n, 1)) * half * tangent + sign * rng.uniform(*beyond, (n, 1)) * n_line
    limit = np.arcsin(slab / np.sqrt(2) / R)  # directions whose radial point lies strictly inside the slab
    theta = -np.pi / 4 + rng.uniform(-spread, spread, n) * limit + rng.choice([0.0, np.pi], n)
    arc = R * (1 + rng.uniform(*arc_beyond, (n, 1))) * np.stack([np.cos(theta), np.sin(theta)], 1)
    k = rng.integers(0, 4, n)
    normal = np.where((k < 2)[:, None], n_line, -n_line)
    wedge = corners[k] + rng.uniform(*beyond, (n, 1)) * normal + rng.uniform(*beyond, (n, 1)) * corners[k] / R
    return dict(zip(constraints.REGIONS, (inside, face, arc, wedge)))  # interior, slab face, arc, corner wedge


def _nearest(x, cands, slab, radius2, feasible_only=True):
    """The nearest of ``cands`` to ``x`` (the feasible ones only, if asked); raises when none is feasible."""
    cands = [np.asarray(c, np.float64) for c in cands]
    if feasible_only:
        cands = [c for c in cands if float(constraints.reacher_violation(c, slab, radius2)) <= 1e-12]
    return min(cands, key=lambda c: float(np.sum((c - x) ** 2)))


def _ball(v, r):
    n = np.linalg.norm(v)
    return v if n <= r else v * (r / n)


def _slab(v, slab):
    u = v[0] + v[1]
    return v - (u - np.clip(u, -slab, slab)) / 2.0


def _reacher_mistakes(points, slab, radius2):
    """Exercise 10.1's typical wrong answers, each a function of the inputs formed lazily on every point ``(N, 2)``.

    A mistake is named only if it explains all the answers the student gave for this set, the right ones too.
    """
    R = np.sqrt(radius2)
    corners = list(np.asarray(constraints.reacher_corners(slab, radius2)))

    def faces(x):
        u = x[0] + x[1]
        return [x - (u - slab) / 2.0, x - (u + slab) / 2.0]

    def on_all(one):
        return lambda: np.stack([one(np.asarray(x, np.float64)) for x in points])

    return [
        (on_all(lambda x: _nearest(x, [x, R * x / np.linalg.norm(x), *faces(x)], slab, radius2, feasible_only=False)
                if float(constraints.reacher_violation(x, slab, radius2)) > 0 else x),
         "Your point is the nearest of x, the radial point and the slab faces, feasible or not: a candidate only counts "
         "if it is allowed, and near the corners neither the radial point nor a face's point is; did you forget the corners?"),
        (on_all(lambda x: _slab(_ball(x, R), slab)), "You projected onto the disk and then onto the slab. That point may be "
                                                     "allowed, but it is not the nearest allowed point: projecting in turn "
                                                     "is not the projection onto the intersection (compare the distances)."),
        (on_all(lambda x: _ball(_slab(x, slab), R)), "You projected onto the slab and then onto the disk. That point may be "
                                                     "allowed, but it is not the nearest allowed point: projecting in turn "
                                                     "is not the projection onto the intersection (compare the distances)."),
        (on_all(lambda x: constraints.project_reacher_numpy(x)), "Your answer is the projection for slab 0.1 and radius2 "
                                                                 "0.02: use the arguments slab and radius2."),
        (on_all(lambda x: R * x / np.linalg.norm(x) if float(constraints.reacher_violation(x, slab, radius2)) > 0 else x),
         "You returned the radial point; here it violates the slab: is x in a corner's wedge?"),
        (on_all(lambda x: _ball(x, R)), "You projected onto the disk only: the slab constrains the point too."),
        (on_all(lambda x: _slab(x, slab)), "You projected onto the slab only: the disk constrains the point too."),
        (on_all(lambda x: constraints.project_reacher_numpy(x, slab, radius2**2) if slab**2 < 2 * radius2**2 else None),
         "radius2 is the squared radius: the disk's boundary is at distance sqrt(radius2)."),
        (on_all(lambda x: _nearest(x, [x, R * x / np.linalg.norm(x), *[x - (x.sum() - slab), x - (x.sum() + slab)],
                                       *corners], slab, radius2)),
         "Your slab-face point moved x by the whole excess along (1, 1): projecting onto x1 + x2 = s moves each coordinate "
         "by half of it."),
        (on_all(lambda x: _nearest(x, [x, R * x / np.linalg.norm(x), *faces(x), *corners[:2]], slab, radius2)),
         "You kept only the corners on one line: the set has four, two on each face."),
        (on_all(lambda x: x if float(constraints.reacher_violation(x, slab, radius2)) == 0 else
                min(corners, key=lambda c: float(np.sum((c - x) ** 2)))),
         "You returned the nearest corner for every point outside: the nearest allowed point is a corner only when x lies "
         "in a corner's wedge."),
    ]


def _reacher_error(err):
    """What an empty ``min()`` inside a Reacher projection most likely means."""
    text = str(err).splitlines()[0] if str(err) else ""
    if isinstance(err, ValueError) and ("empty" in text or "zero-size" in text):
        return (f"your function raised ValueError ({text}): none of your candidates was allowed for this x. Near a corner "
                "neither the radial point nor a slab face's point is inside the set: did you forget the corners?")
    return None


def project_reacher(student_fn, seed: int = 101) -> None:
    """Exercise 10.1: ``student_fn(x, slab, radius2)`` is the Euclidean projection of one point ``x (2,)`` onto the Reacher set."""
    label = "10.1"
    rng = np.random.default_rng(seed)
    worst = 0.0
    for slab, radius2 in _SETS:
        seen_x, seen_y, seen_e = [], [], []  # every point of this set so far: a named mistake must explain them all
        for region, pts in reacher_points(rng, slab, radius2, 30).items():
            expected = np.asarray(constraints.project_reacher(pts, slab, radius2))
            yours = []
            for x in pts:
                out = call_on_copies(label, student_fn, np.array(x), slab, radius2, names=["x", "slab", "radius2"],
                                     explain=_reacher_error)
                try:
                    yours.append(np.asarray(out, np.float64).reshape(np.shape(out)))
                except (TypeError, ValueError):
                    fail(label, f"(projection): expected an array of 2 numbers, got {type(out).__name__}")
            shapes = {np.shape(v) for v in yours}
            if shapes != {(2,)}:
                fail(label, f"(projection of one point): returned shape {sorted(shapes)[0]}, expected (2,)")
            yours = np.stack(yours)
            seen_x.append(pts), seen_y.append(yours), seen_e.append(expected)
            where = f"for slab = {slab}, radius2 = {radius2}, a point {_WHERE[region]}"
            violation = np.asarray(constraints.reacher_violation(yours, slab, radius2))
            err = np.max(np.abs(yours - expected), axis=1)
            bad = int(np.argmax(err))
            if err[bad] <= EXACT * np.sqrt(radius2):
                worst = max(worst, float(err[bad] / np.sqrt(radius2)))
                continue
            x, y, e = pts[bad], yours[bad], expected[bad]
            pointer = (f"Your point is outside the set (violation {violation[bad]:.2e}): the nearest candidate is not the "
                       "answer unless it is allowed; did you forget the corners?" if violation[bad] > 1e-12 else
                       "Your point is allowed but not the nearest one: among the allowed candidates, pick the nearest to x.")
            hint = diagnose(np.concatenate(seen_y), np.concatenate(seen_e),
                            _reacher_mistakes(np.concatenate(seen_x), slab, radius2), EXACT, pointer=pointer)
            fail(label, f"(projection {where}): x = {np.array2string(x, precision=4)}: yours {np.array2string(y, precision=6)}, "
                        f"expected {np.array2string(e, precision=6)} (distance {err[bad]:.1e}). {hint}")
    passed(label, worst)


def _lmo_mistakes(g_all, expected_all, slab, radius2):
    """Exercise 10.2's typical wrong answers on every ``g`` of a set ``(N, 2)``, each formed lazily."""
    R = np.sqrt(radius2)
    corners = np.asarray(constraints.reacher_corners(slab, radius2))
    unit = g_all / np.linalg.norm(g_all, axis=1, keepdims=True)
    each = lambda one: (lambda: np.stack([np.asarray(one(g), np.float64) for g in g_all]))  # noqa: E731
    return [
        (R * unit, "You returned the disk's maximiser, which the slab cuts off for some g: a linear function over this "
                   "set peaks at an extreme point; which extreme points does the set have besides the arcs?"),
        (-expected_all, "You found the minimiser of <g, c>: Frank-Wolfe's linear step maximises it (the critic's gradient "
                        "points uphill)."),
        (lambda: np.asarray(constraints.reacher_lmo(-g_all, slab, radius2)), "You found the minimiser of <g, c>: "
         "Frank-Wolfe's linear step maximises it (the critic's gradient points uphill)."),
        (radius2 * unit, "radius2 is the squared radius: the disk's boundary is at distance sqrt(radius2)."),
        (np.sqrt(R) * unit, "radius2 is the squared radius: the disk's boundary is at distance sqrt(radius2)."),
        (lambda: np.where((np.abs((radius2 * unit).sum(1)) <= slab)[:, None], radius2 * unit, expected_all),
         "radius2 is the squared radius: the disk's boundary is at distance sqrt(radius2)."),
        (corners[np.argmax(g_all @ corners.T, axis=1)], "You returned a corner for every g, but where the disk's maximiser "
                                                        "lies inside the slab it gives a larger <g, c>."),
        (unit, "You returned the unit vector along g: the set's boundary is at distance sqrt(radius2)."),
        (g_all, "You returned g itself: the linear step returns a point of the set, the one that maximises <g, c>."),
        (lambda: np.asarray(constraints.project_reacher(g_all, slab, radius2)), "You projected g onto the set: the linear "
         "step maximises <g, c> over the set, which puts it on the boundary, not at the nearest point to g."),
        (lambda: np.asarray(constraints.reacher_lmo(g_all)), "Your answer is the linear step for slab 0.1 and radius2 0.02: "
                                                              "use the arguments slab and radius2."),
        (each(lambda g: R * g / np.linalg.norm(g) if abs(R * (g[0] + g[1]) / np.linalg.norm(g)) <= slab
              else corners[:2][np.argmax(corners[:2] @ g)]), "You kept only the corners on one line: the set has four, "
                                                             "two on each face."),
        (each(lambda g: R * g / np.linalg.norm(g) if abs(R * (g[0] + g[1]) / np.linalg.norm(g)) <= slab
              else corners[np.argmin(corners @ g)]), "Where the slab cuts the disk's maximiser off, you took the corner "
                                                     "with the smallest <g, c>: take the largest."),
    ]


def reacher_lmo(student_fn, seed: int = 102) -> None:
    """Exercise 10.2: ``student_fn(g, slab, radius2)`` is argmax over the Reacher set of <g, c> for one ``g (2,)``."""
    label = "10.2"
    rng = np.random.default_rng(seed)
    worst = 0.0
    for slab, radius2 in _SETS:
        g_all = rng.normal(size=(60, 2)) * rng.choice([0.01, 1.0, 100.0], (60, 1))
        # directions whose disk maximiser lies inside the slab (an arc) and ones where it is cut off (a corner)
        R = np.sqrt(radius2)
        expected_all = np.asarray(constraints.reacher_lmo(g_all, slab, radius2))
        ys = []
        for g in g_all:
            y = call_on_copies(label, student_fn, np.array(g), slab, radius2, names=["g", "slab", "radius2"],
                               explain=_reacher_error)
            try:
                y = np.asarray(y, np.float64)
            except (TypeError, ValueError):
                fail(label, f"(linear step): expected an array of 2 numbers, got {type(y).__name__}")
            if y.shape != (2,):
                fail(label, f"(linear step for one g): returned shape {y.shape}, expected (2,)")
            ys.append(y)
        ys = np.stack(ys)
        for g, e, y in zip(g_all, expected_all, ys):
            gap = float(g @ e - g @ y)
            viol = float(constraints.reacher_violation(y, slab, radius2))
            scale = np.linalg.norm(g) * R
            if viol <= 1e-12 and abs(gap) <= EXACT * scale:
                worst = max(worst, abs(gap) / scale)
                continue
            pointer = (f"Your point is outside the set (violation {viol:.2e}): every candidate must be allowed." if viol > 1e-12
                       else "Your point is allowed, but another allowed point has a larger <g, c>.")
            # a mistake is named only if it explains the answers for every g of this set
            hint = diagnose(ys, expected_all, _lmo_mistakes(g_all, expected_all, slab, radius2), EXACT, pointer=pointer)
            fail(label, f"(linear step for slab = {slab}, radius2 = {radius2}): g = {np.array2string(g, precision=4)}: yours "
                        f"{np.array2string(y, precision=6)}, expected {np.array2string(e, precision=6)} (<g, c> short by {gap:.2e}). {hint}")
    passed(label, worst)
