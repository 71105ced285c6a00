"""Checks for notebook 10 (action constraints), over :mod:`dpgcore.constraints`: the projection onto the Reacher set,
Frank-Wolfe's linear step and the opening angle of a corner's zero-gradient wedge.

Each point is drawn so that its answer lands in a chosen region of the set (inside, beyond a slab face, beyond an arc,
in a corner's wedge), for the deck's set and two others; a mistake is named only if it explains every answer the
student gave for that set (:func:`dpgcore.checks._base.diagnose`).
"""

from __future__ import annotations

import numpy as np

from dpgcore import constraints
from dpgcore.checks._base import (
    call_on_copies,
    compare,
    diagnose,
    exercise_check,
    explain_error,
    fail,
    passed,
    scalar_or_none,
)

__all__ = ["project_reacher", "reacher_lmo", "wedge_angle"]

# float64 throughout: the references and the student's code differ by rounding only
EXACT = 1e-10

# the deck's set and two others, so hard-coded 0.1 and 0.02 do not pass (each needs slab^2 < 2 radius2)
_SETS = ((0.1, 0.02), (0.2, 0.05), (0.05, 0.004))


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


def _nearest(x, cands, slab, radius2, feasible_only=True, or_any=False):
    """The nearest of ``cands`` to ``x`` (the feasible ones only, if asked, or all of them when none is and ``or_any``);
    raises when none is feasible otherwise."""
    cands = [np.asarray(c, np.float64) for c in cands]
    if feasible_only:
        allowed = [c for c in cands if float(constraints.reacher_violation(c, slab, radius2)) <= 1e-12]
        cands = allowed or (cands if or_any else [])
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

    def outside(one):  # ``one(x)`` for the points outside the set, x itself inside
        return on_all(lambda x: one(x) if float(constraints.reacher_violation(x, slab, radius2)) > 0 else x)

    forgot = "did you forget the corners? Near a corner neither the radial point nor a slab face's point is allowed."
    return [
        (outside(lambda x: _nearest(x, [R * x / np.linalg.norm(x), *faces(x)], slab, radius2, feasible_only=False)),
         "Your point is the nearest of the radial point and the slab faces' points, allowed or not: a candidate only "
         f"counts if it is allowed; {forgot}"),
        (outside(lambda x: _nearest(x, [R * x / np.linalg.norm(x), *faces(x)], slab, radius2, or_any=True)),
         f"Your candidates are the radial point and the slab faces' points only, and where none is allowed you took the "
         f"nearest anyway; {forgot}"),
        (on_all(lambda x: x), "You returned x itself for points outside the set: the projection moves them onto it."),
        (on_all(lambda x: _slab(_ball(x, R), slab)), "You projected onto the disk and then onto the slab. That point may be "
                                                     "allowed, but it is not the nearest allowed point: projecting in turn "
                                                     "is not the projection onto the intersection (compare the distances)."),
        (on_all(lambda x: _ball(_slab(x, slab), R)), "You projected onto the slab and then onto the disk. That point may be "
                                                     "allowed, but it is not the nearest allowed point: projecting in turn "
                                                     "is not the projection onto the intersection (compare the distances)."),
        (on_all(lambda x: constraints.project_reacher_numpy(x)), "Your answer is the projection for slab 0.1 and radius2 "
                                                                 "0.02: use the arguments slab and radius2."),
        (outside(lambda x: R * x / np.linalg.norm(x)),
         "You returned the radial point; here it violates the slab: is x in a corner's wedge?"),
        (on_all(lambda x: _ball(x, R)), "You projected onto the disk only: the slab constrains the point too."),
        (on_all(lambda x: _slab(x, slab)), "You projected onto the slab only: the disk constrains the point too."),
        (on_all(lambda x: constraints.project_reacher_numpy(x, slab, radius2**2) if slab**2 < 2 * radius2**2
                else _ball(x, radius2)),  # then the disk of radius radius2 lies inside the slab, which cuts nothing
         "radius2 is the squared radius: the disk's boundary is at distance sqrt(radius2)."),
        (on_all(lambda x: _nearest(x, [x, R * x / np.linalg.norm(x), *[x - (x.sum() - slab), x - (x.sum() + slab)],
                                       *corners], slab, radius2)),
         "Your slab-face point moved x by the whole excess along (1, 1): projecting onto x1 + x2 = s moves each coordinate "
         "by half of it."),
        (on_all(lambda x: _nearest(x, [x, R * x / np.linalg.norm(x), *faces(x), *corners[:2]], slab, radius2)),
         "You kept only the corners on one line: the set has four, two on each face."),
        (outside(lambda x: min(corners, key=lambda c: float(np.sum((c - x) ** 2)))),
         "You returned the nearest corner for every point outside: the nearest allowed point is a corner only when x lies "
         "in a corner's wedge."),
    ]


# an empty min() inside a Reacher projection (or the linear step): no candidate survived the feasibility test
_reacher_error = explain_error(ValueError, "none of your candidates was allowed for this x. Near a corner neither the radial "
                               "point nor a slab face's point is inside the set: did you forget the corners?",
                               ("empty", "zero-size"))


@exercise_check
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
            if not np.all(np.isfinite(yours)):
                fail(label, f"(projection of one point): returned a non-finite value (NaN or inf) for slab = {slab}, "
                            f"radius2 = {radius2}: the projection of a finite point is a finite point of the set")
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


@exercise_check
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
        if not np.all(np.isfinite(ys)):
            fail(label, f"(linear step): returned a non-finite value (NaN or inf) for slab = {slab}, radius2 = {radius2}: "
                        "the maximiser over a bounded set is a finite point of it")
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


def _wedge_mistakes(slab, radius2):
    """Exercise 10.3's typical wrong answers for the sets ``slab, radius2`` (arrays, one entry per set)."""
    r = np.sqrt(radius2)
    alpha = np.arccos(slab / (np.sqrt(2.0) * r))
    normals = "the wedge is the cone of the two normals at the corner, the slab's (1, 1)/sqrt(2) and the disk's c/r"
    return [
        (np.degrees(alpha), "Your angle is in degrees: return it in radians (np.arccos gives radians)."),
        (np.arccos(slab / r), "The slab's lines lie at distance slab/sqrt(2) from the origin, not slab: x1 + x2 = slab "
                              "reads <(1, 1)/sqrt(2), x> = slab/sqrt(2) with the unit normal."),
        (np.arccos(slab / (2.0 * r)), "You used slab/2, one coordinate of the corner's component along (1, 1): its length "
                                      "along the unit normal (1, 1)/sqrt(2) is slab/sqrt(2)."),
        (np.pi - alpha, f"That is the set's own angle at the corner, between its two boundary curves: {normals}, "
                        "whose angle is the supplement of that one."),
        (np.pi / 2 - alpha, f"You found the complement of the wedge (an arcsin where an arccos belongs, or the tangent "
                            f"(1, -1)/sqrt(2) in place of a normal): {normals}."),
        (np.pi - 2.0 * alpha, "That is the angle the chord between the two corners on one line subtends at the centre: "
                              f"{normals}."),
        (alpha / 2.0, f"Half the wedge: {normals}, and the wedge runs from one to the other."),
        (2.0 * alpha, f"Twice the wedge: {normals}, and the wedge runs from one to the other (one corner's wedge, not two)."),
        (np.arccos(slab**2 / (2.0 * radius2)), "You took the arccos of cos^2: slab^2 / (2 radius2) is the square of the "
                                               "cosine; radius2 is r^2, so the cosine has sqrt(radius2) in it."),
        (lambda: np.arccos(slab / (np.sqrt(2.0) * radius2)), "radius2 is the squared radius: the disk's boundary is at "
                                                             "distance sqrt(radius2)."),
    ]


@exercise_check
def wedge_angle(student_fn, seed: int = 103) -> None:
    """Exercise 10.3: ``student_fn(slab, radius2)`` is the opening angle, in radians, of each corner's wedge of the set
    ``{|x1 + x2| <= slab, x1^2 + x2^2 <= radius2}``, for the deck's set, two others and four fresh ones."""
    label = "10.3"
    rng = np.random.default_rng(seed)
    radius2 = np.concatenate([[r2 for _, r2 in _SETS], rng.uniform(0.004, 0.2, 4)])
    # fresh sets: the slab cuts the disk (slab^2 < 2 radius2) at a random depth, so no constant fits them all
    slab = np.concatenate([[s for s, _ in _SETS], np.sqrt(2.0 * radius2[len(_SETS):]) * rng.uniform(0.05, 0.97, 4)])
    expected = np.array([constraints.reacher_wedge_angle(s, r2) for s, r2 in zip(slab, radius2)])
    yours = []
    for s, r2 in zip(slab, radius2):
        out = call_on_copies(label, student_fn, float(s), float(r2), names=["slab", "radius2"])
        value = scalar_or_none(out)
        if value is None or np.ndim(out) > 0:
            fail(label, f"(wedge angle for slab = {s:.4g}, radius2 = {r2:.4g}): expected one number, the angle in radians; "
                        f"got {type(out).__name__} of shape {np.shape(out)}")
        yours.append(value)
    yours = np.array(yours)
    # a mistake is named only if it explains the answers for every set, the right ones too (a NaN where it gives one)
    pointer = "Start from the two normals at a corner: which are they, and what is their inner product?"
    with np.errstate(invalid="ignore"):
        mistakes = [(np.asarray(c() if callable(c) else c, np.float64), m) for c, m in _wedge_mistakes(slab, radius2)]
    if np.all(np.isfinite(yours)):
        hint = diagnose(yours, expected, [(c, m) for c, m in mistakes if np.all(np.isfinite(c))], EXACT, pointer=pointer)
    else:
        same_nan = [m for c, m in mistakes if np.array_equal(np.isfinite(c), np.isfinite(yours))
                    and np.allclose(c[np.isfinite(c)], yours[np.isfinite(yours)], rtol=EXACT, atol=0.0)]
        hint = same_nan[0] if same_nan else ("Your angle is not a number for some sets: an arccos (or a square root) met "
                                             "an argument out of its range. The cosine of the wedge is below 1 for every "
                                             f"set whose slab cuts the disk. {pointer}")
    worst = compare(label, "wedge angle (radians)", yours, expected, EXACT, hint,
                    describe=lambda i: f"slab = {slab[i[0]]:.4g}, radius2 = {radius2[i[0]]:.4g}")
    passed(label, worst)
