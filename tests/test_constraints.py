import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import optimize

from dpgcore import constraints as C
from dpgcore.checks.constraints import reacher_points

SETS = [(0.1, 0.02), (0.2, 0.05), (0.05, 0.01)]  # the deck's Reacher set and two others


def _region_samples(rng, slab, radius2, n_per_region=2000):
    """Points in every region (the check's regions, reaching closer and further), and a wide box."""
    out = reacher_points(rng, slab, radius2, n_per_region, beyond=(1e-6, 0.5), arc_beyond=(1e-6, 3.0), spread=0.999)
    out["wide box"] = rng.uniform(-1.0, 1.0, (n_per_region, 2)) * rng.choice([0.2, 1.0, 10.0], (n_per_region, 1))
    return out


def _boundary_reference(x, slab, radius2):
    """Nearest point of C by a different route: the closest point on each of the four boundary pieces.

    Segments: clip the foot of the perpendicular to the chord; arcs: the radial point if it lies on that arc,
    else the nearer end. Points inside are their own projection.
    """
    R = np.sqrt(radius2)
    corners = np.asarray(C.reacher_corners(slab, radius2))
    cands = []
    for a, b in ((corners[0], corners[1]), (corners[2], corners[3])):  # the chords
        t = np.clip((x - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
        cands.append(a + t[:, None] * (b - a))
    radial = R * x / np.linalg.norm(x, axis=1, keepdims=True)
    for a, b in ((corners[0], corners[2]), (corners[1], corners[3])):  # the arcs (ends: one corner per line)
        on_this_arc = (np.abs(radial.sum(1)) <= slab) & (radial @ (a + b) > 0)
        cands.append(np.where(on_this_arc[:, None], radial, a))
        cands.append(np.where(on_this_arc[:, None], radial, b))
    cands = np.stack(cands, 1)  # (B, 6, 2)
    nearest = cands[np.arange(len(x)), np.argmin(np.sum((cands - x[:, None]) ** 2, 2), 1)]
    inside = (np.abs(x.sum(1)) <= slab) & (np.sum(x * x, 1) <= radius2)
    return np.where(inside[:, None], x, nearest)


@pytest.mark.parametrize("slab, radius2", SETS)
def test_project_reacher_matches_the_boundary_search_and_is_feasible_in_every_region(slab, radius2):
    rng = np.random.default_rng(12)
    samples = _region_samples(rng, slab, radius2)
    x = np.concatenate(list(samples.values()))
    assert len(x) >= 10_000
    p = np.asarray(C.project_reacher(x, slab, radius2))
    ref = _boundary_reference(x, slab, radius2)
    # two exact float64 constructions of the same point: they differ by rounding only (~1e-17 absolute at
    # radius 0.14); 1e-10 relative to the set's size is the bar
    scale = np.sqrt(radius2)
    assert np.max(np.abs(p - ref)) <= 1e-10 * scale
    assert float(np.max(C.reacher_violation(p, slab, radius2))) <= 1e-12
    # the samples really hit every region
    regions = C.reacher_region(x, slab, radius2)
    for name, pts in samples.items():
        if name != "wide box":
            assert np.all(C.reacher_region(pts, slab, radius2) == C.REGIONS.index(name)), name
    assert set(np.unique(regions)) == {0, 1, 2, 3}


@pytest.mark.parametrize("slab, radius2", SETS)
def test_project_reacher_satisfies_the_kkt_conditions(slab, radius2):
    # x - p must lie in the normal cone at p: x - p = l1 * sign(p1 + p2) (1, 1) + l2 * 2 p with l1, l2 >= 0
    # on the active constraints only; multipliers from a least-squares solve
    rng = np.random.default_rng(3)
    x = np.concatenate(list(_region_samples(rng, slab, radius2, 400).values()))
    p = np.asarray(C.project_reacher(x, slab, radius2))
    for xi, pi in zip(x, p):
        cols = []
        if abs(abs(pi.sum()) - slab) <= 1e-12:
            cols.append(np.sign(pi.sum()) * np.ones(2))
        if abs(pi @ pi - radius2) <= 1e-12:
            cols.append(2 * pi)
        residual = xi - pi
        if not cols:
            assert np.max(np.abs(residual)) == 0.0
            continue
        A = np.stack(cols, 1)
        lam, *_ = np.linalg.lstsq(A, residual, rcond=None)
        assert np.all(lam >= -1e-12), lam
        assert np.max(np.abs(A @ lam - residual)) <= 1e-12 * max(1.0, np.linalg.norm(xi))


def _kkt_reference(x, slab, radius2):
    """The projection by the KKT conditions alone, for one point: no nearest-feasible rule, no library code.

    min |y - x|^2 s.t. g1 = y1 + y2 - s <= 0, g2 = -(y1 + y2) - s <= 0, g3 = |y|^2 - r^2 <= 0 is convex with
    linearly independent active gradients, so its unique KKT point is the projection. For each of the six
    possible active sets ({}, {g1}, {g2}, {g3}, {g1, g3}, {g2, g3}) solve stationarity
    x - y = sum_i lambda_i grad g_i(y) with the active g_i = 0, and keep the candidate that is feasible with
    every multiplier >= 0. Returns (y, number of candidates that passed): exactly one must pass.
    """
    tol = 1e-12
    ones = np.ones(2)
    found = []

    def accept(y, multipliers):
        feasible = abs(y.sum()) <= slab * (1 + tol) and y @ y <= radius2 * (1 + tol)
        if feasible and all(m >= -tol for m in multipliers):
            found.append(y)

    accept(x, [])
    for sign in (1.0, -1.0):  # on a line y1 + y2 = sign * s: y = x - lambda * sign * (1, 1)
        lam = sign * (x.sum() - sign * slab) / 2.0
        accept(x - lam * sign * ones, [lam])
    norm = np.sqrt(x @ x)  # on the circle: x - y = 2 mu y, so y = x / (1 + 2 mu), |y| = r
    if norm > 0:
        accept(np.sqrt(radius2) * x / norm, [(norm / np.sqrt(radius2) - 1.0) / 2.0])
    for sign in (1.0, -1.0):  # on a line and the circle: y = (sign s / 2)(1, 1) + t (1, -1), |y|^2 = r^2
        t_abs = np.sqrt((radius2 - slab * slab / 2.0) / 2.0)
        for t in (t_abs, -t_abs):
            y = sign * slab / 2.0 * ones + t * np.array([1.0, -1.0])
            # x - y = lambda sign (1, 1) + mu 2 y: two equations, two multipliers
            lam, mu = np.linalg.solve(np.stack([sign * ones, 2.0 * y], 1), x - y)
            accept(y, [lam, mu])
    distinct = [y for i, y in enumerate(found) if all(np.max(np.abs(y - z)) > 1e-12 for z in found[:i])]
    return (distinct[0] if distinct else None), len(distinct)


def _qp_points():
    rng = np.random.default_rng(5)
    return np.concatenate([v[:25] for v in _region_samples(rng, 0.1, 0.02, 100).values()])


@pytest.mark.parametrize("slab, radius2", SETS)
def test_project_reacher_is_the_unique_kkt_point(slab, radius2):
    # an exact reference by another route (multiplier signs, not distances); both are closed forms in float64,
    # so they agree to rounding: 1e-12 of the set's size
    rng = np.random.default_rng(11)
    x = np.concatenate(list(_region_samples(rng, slab, radius2, 300).values()))
    p = np.asarray(C.project_reacher(x, slab, radius2))
    for xi, pi in zip(x, p):
        ref, n_kkt = _kkt_reference(xi, slab, radius2)
        assert n_kkt == 1, (xi, n_kkt)
        assert np.max(np.abs(pi - ref)) <= 1e-12 * np.sqrt(radius2), (xi, pi, ref)


def test_project_reacher_agrees_with_a_general_qp_solver_where_it_converges():
    # scipy's SLSQP on min |y - x|^2 s.t. the three smooth constraints, compared only where it reports
    # success (an iterative solver may stop short: scipy 1.17.1 at ftol 1e-16 stops 1.4e-7 from a corner with
    # status 8). At ftol 1e-14 it converges on 102 of these 125 points, to 1.8e-8 at worst, so 1e-7; it must
    # converge on most (a majority) of them, and the points it gives up on are checked by the exact KKT reference.
    x = _qp_points()
    p = np.asarray(C.project_reacher(x))
    cons = [
        {"type": "ineq", "fun": lambda y: 0.1 - (y[0] + y[1]), "jac": lambda y: -np.ones(2)},
        {"type": "ineq", "fun": lambda y: 0.1 + (y[0] + y[1]), "jac": lambda y: np.ones(2)},
        {"type": "ineq", "fun": lambda y: 0.02 - y @ y, "jac": lambda y: -2 * y},
    ]
    converged = 0
    for xi, pi in zip(x, p):
        res = optimize.minimize(lambda y: (y - xi) @ (y - xi), np.zeros(2), jac=lambda y: 2 * (y - xi),
                                constraints=cons, method="SLSQP", options={"ftol": 1e-14, "maxiter": 500})
        if res.success:
            converged += 1
            assert np.linalg.norm(res.x - pi) <= 1e-7, (xi, pi, res.x)
        else:
            ref, n_kkt = _kkt_reference(xi, 0.1, 0.02)
            assert n_kkt == 1 and np.max(np.abs(pi - ref)) <= 1e-12 * np.sqrt(0.02), (xi, pi, ref, res.message)
    assert converged > len(x) / 2, f"SLSQP converged on {converged} of {len(x)} points only"


def test_projection_jacobian_is_exactly_zero_in_the_wedges_and_rank_one_on_the_faces():
    rng = np.random.default_rng(7)
    samples = _region_samples(rng, 0.1, 0.02, 500)
    project = lambda v: C.project_reacher(v)
    J = np.asarray(C.projection_jacobian(project, samples["corner wedge"]))
    assert np.all(J == 0.0)  # exactly: the corner is a constant
    assert C.zero_gradient_fraction(project, samples["corner wedge"]) == 1.0
    n = np.array([1.0, 1.0]) / np.sqrt(2)
    J_face = np.asarray(C.projection_jacobian(project, samples["slab face"]))
    assert np.max(np.abs(J_face - (np.eye(2) - np.outer(n, n)))) <= 1e-15
    # on an arc: (r / |x|)(I - n n^T), n = x / |x|
    xa = samples["arc"]
    J_arc = np.asarray(C.projection_jacobian(project, xa))
    norm = np.linalg.norm(xa, axis=1)
    nn = xa / norm[:, None]
    expected = (np.sqrt(0.02) / norm)[:, None, None] * (np.eye(2)[None] - nn[:, :, None] * nn[:, None, :])
    assert np.max(np.abs(J_arc - expected)) <= 1e-14  # float64, entries <= 1
    J_in = np.asarray(C.projection_jacobian(project, samples["interior"]))
    assert np.all(J_in == np.eye(2)[None])
    assert C.zero_gradient_fraction(project, samples["interior"]) == 0.0


def test_each_corner_wedge_spans_sixty_degrees_for_the_deck_set():
    corners = np.asarray(C.reacher_corners())
    for k, c in enumerate(corners):
        line_normal = (1 if k < 2 else -1) * np.ones(2) / np.sqrt(2)
        cos = line_normal @ c / np.linalg.norm(c)
        assert abs(np.degrees(np.arccos(cos)) - 60.0) < 1e-10
    # corner 0's cone runs from the circle normal (-15 degrees) to the line normal (45 degrees): just inside it
    # the Jacobian is exactly 0, just outside either edge (1e-3 rad) it is not
    c = corners[0]
    project = lambda v: C.project_reacher(v)
    unit = lambda deg: np.array([np.cos(np.radians(deg)), np.sin(np.radians(deg))])
    assert abs(np.degrees(np.arctan2(c[1], c[0])) + 15.0) < 1e-10
    for deg, zero in ((15.0, True), (-15.0 + 0.1, True), (45.0 - 0.1, True), (-15.0 - 0.06, False), (45.0 + 0.06, False)):
        J = np.asarray(C.projection_jacobian(project, c + 0.05 * unit(deg)))
        assert np.all(J == 0) == zero, deg


@pytest.mark.parametrize("slab, radius2", [*SETS, (0.01, 0.02), (0.19, 0.02)])
def test_wedge_angle_is_the_share_of_directions_around_a_corner_that_project_onto_it(slab, radius2):
    # measured from the projection alone: of 36000 directions on a small circle around each corner, the share that
    # project back onto the corner (the normal cone, a true cone: any radius gives the same share) times 360 degrees;
    # the grid's step is 0.01 degrees (offset by half a step, off the deck's cone edges), so the two agree to it
    theta = (np.arange(36_000) + 0.5) * (2 * np.pi / 36_000)
    ring = 1e-3 * np.sqrt(radius2) * np.stack([np.cos(theta), np.sin(theta)], 1)
    alpha = np.degrees(C.reacher_wedge_angle(slab, radius2))
    for c in np.asarray(C.reacher_corners(slab, radius2)):
        lands = np.all(np.asarray(C.project_reacher(c + ring, slab, radius2)) == c, axis=1)
        assert abs(360.0 * lands.mean() - alpha) <= 0.011, (c, 360.0 * lands.mean(), alpha)
    # and the angle between the two normals, from the corners' coordinates: float64 rounding (1e-12)
    c = np.asarray(C.reacher_corners(slab, radius2))[0]
    assert abs(np.arccos(np.ones(2) / np.sqrt(2) @ c / np.sqrt(radius2)) - np.radians(alpha)) < 1e-12


@pytest.mark.parametrize("slab, radius2", SETS)
def test_reacher_lmo_beats_every_point_of_a_dense_boundary_sample(slab, radius2):
    rng = np.random.default_rng(11)
    g = rng.normal(size=(400, 2)) * rng.choice([1e-3, 1.0, 1e3], (400, 1))
    c = np.asarray(C.reacher_lmo(g, slab, radius2))
    assert float(np.max(C.reacher_violation(c, slab, radius2))) <= 1e-12
    theta = np.linspace(0, 2 * np.pi, 20_001)
    circle = np.sqrt(radius2) * np.stack([np.cos(theta), np.sin(theta)], 1)
    # the boundary of C, densely (the corners are hit only approximately, so add them)
    boundary = np.concatenate([np.asarray(C.project_reacher(circle, slab, radius2)), np.asarray(C.reacher_corners(slab, radius2))])
    best = np.max(g @ boundary.T, axis=1)
    ours = np.sum(g * c, 1)
    # dense sampling can only undershoot the true maximum, by at most |g| r (dtheta)^2 / 2 ~ 5e-8 |g| r
    assert np.all(ours >= best - 1e-12 * np.linalg.norm(g, axis=1))
    assert np.all(ours <= best + 1e-7 * np.linalg.norm(g, axis=1) * np.sqrt(radius2))


def test_simple_projections_are_projections():
    rng = np.random.default_rng(2)
    x = rng.normal(size=(500, 2))
    ball = np.asarray(C.project_ball(x, 0.5))
    assert np.all(np.linalg.norm(ball, axis=1) <= 0.5 + 1e-15)
    outside = np.linalg.norm(x, axis=1) > 0.5
    assert np.allclose(ball[~outside], x[~outside], rtol=0, atol=0)
    assert np.allclose(ball[outside] / np.linalg.norm(ball[outside], axis=1, keepdims=True),
                       x[outside] / np.linalg.norm(x[outside], axis=1, keepdims=True), atol=1e-15)
    box = np.asarray(C.project_box(x, [-0.2, -1.0], [0.3, 0.1]))
    assert np.all(box >= [-0.2, -1.0]) and np.all(box <= [0.3, 0.1])
    slab = np.asarray(C.project_slab(x, 0.1))
    assert np.all(np.abs(slab.sum(1)) <= 0.1 + 1e-15)
    # the gradient of the ball projection at the origin is finite (the safe norm)
    assert np.all(np.isfinite(np.asarray(jax.jacfwd(lambda v: C.project_ball(v, 0.5))(jnp.zeros(2)))))


def test_disk_then_slab_is_feasible_but_not_the_projection_onto_the_intersection():
    x = np.array([0.3, 0.05])  # in a wedge
    p = np.asarray(C.project_reacher(x))
    for seq in (C.project_slab(C.project_ball(x, np.sqrt(0.02)), 0.1), C.project_ball(C.project_slab(x, 0.1), np.sqrt(0.02))):
        seq = np.asarray(seq)
        assert float(C.reacher_violation(seq)) <= 1e-15  # each step keeps the other constraint...
        assert np.linalg.norm(x - seq) > np.linalg.norm(x - p) + 1e-3  # ...but the point is not the nearest


def test_projected_dpg_is_stuck_in_a_wedge_and_the_fixes_reach_the_optimum():
    bandit = C.quadratic_bandit([0.2, -0.25])
    assert abs(float(bandit.optimum.sum())) < 0.1  # the optimum sits on an arc, away from every corner
    raw0 = np.asarray(C.reacher_corners()[1]) + 0.05 * np.array([-0.2, 1.0])  # in the wedge of the far corner
    assert C.reacher_region(raw0) == 3
    path = C.projected_dpg_ascent(bandit, raw0, 0.5, 200)
    assert np.all(np.asarray(path) == raw0)  # exactly: zero gradient, no motion
    raw = C.projected_search_mimic(bandit, raw0, eta=0.5, learning_rate=0.25, n_steps=200)
    assert np.max(np.abs(np.asarray(C.project_reacher(raw[-1])) - np.asarray(bandit.optimum))) < 1e-10
    fw = np.asarray(C.frank_wolfe(bandit, np.zeros(2), 2000))
    gaps = float(bandit.q(bandit.optimum)) - np.asarray(bandit.q(fw))
    assert np.max(np.asarray(C.reacher_violation(fw))) <= 1e-12
    k = np.arange(1, len(gaps))
    diameter = 2 * np.sqrt(0.02)
    assert np.all(gaps[1:] <= 2 * diameter**2 / (k + 2) + 1e-15)  # Jaggi's bound, curvature 1
    for lam in (1.0, 10.0, 100.0, 1000.0):
        a = C.penalty_solution(bandit, lam)
        # it maximises Q - lam/2 dist^2: the gradient of that objective vanishes
        grad = jax.grad(lambda v: bandit.q(v) - lam / 2 * jnp.sum((v - C.project_reacher(v)) ** 2))(a)
        assert np.max(np.abs(np.asarray(grad))) < 1e-12
        dist = np.linalg.norm(np.asarray(a - C.project_reacher(a)))
        assert abs(dist * (1 + lam) - np.linalg.norm(np.asarray(bandit.a_star - bandit.optimum))) < 1e-12


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: C.project_reacher(np.zeros(3)), "x must have shape"),
        (lambda: C.project_reacher(np.array([np.nan, 0.0])), "finite"),
        (lambda: C.project_reacher(np.zeros(2), slab=float("nan")), "slab must be"),
        (lambda: C.project_reacher(np.zeros(2), slab=0.5, radius2=0.02), "does not cut the disk"),
        (lambda: C.reacher_lmo(np.zeros((2, 5))), "did you pass g.T"),
        (lambda: C.project_box(np.zeros(2), 1.0, -1.0), "low <= high"),
        (lambda: C.project_ball(np.zeros(2), -1.0), "radius must be positive"),
        (lambda: C.penalty_solution(C.quadratic_bandit([1.0, 0.0]), float("nan")), "penalty must be"),
    ],
)
def test_bad_inputs_raise_one_line_value_errors(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_numpy_and_float32_versions_agree_with_the_float64_projection():
    rng = np.random.default_rng(21)
    x = np.concatenate([v[:100] for v in _region_samples(rng, 0.1, 0.02, 200).values()])
    p64 = np.asarray(C.project_reacher(x))
    p_np = np.stack([C.project_reacher_numpy(xi) for xi in x])
    assert np.max(np.abs(p_np - p64)) <= 1e-15  # the same float64 candidates, numpy instead of XLA
    p32 = C.project_reacher(jnp.asarray(x, jnp.float32))
    assert p32.dtype == jnp.float32  # the rl actor stays float32
    # float32 rounding: ~1e-8 absolute at radius 0.14
    assert np.max(np.abs(np.asarray(p32, np.float64) - p64)) <= 1e-6
    assert float(np.max(C.reacher_violation(np.asarray(p32, np.float64)))) <= 1e-6
    J = jax.vmap(jax.jacfwd(lambda v: C.project_reacher(v)))(jnp.asarray(x, jnp.float32))
    assert np.all(np.isfinite(np.asarray(J)))


def test_constrained_reacher_sends_the_projected_action_to_the_simulator():
    from dpgcore import rl

    env = rl.make_env("ConstrainedReacher-v5")
    env.reset(seed=0)
    rng = np.random.default_rng(4)
    for raw in rng.uniform(-1, 1, (20, 2)).astype(np.float32):
        _, _, _, _, info = env.step(raw)
        sent = np.asarray(env.unwrapped.data.ctrl, np.float64)
        # float32 action, so 1e-7; the projection itself is exact in float64
        assert np.max(np.abs(sent - C.project_reacher_numpy(raw.astype(np.float64)))) <= 1e-7
        assert float(C.reacher_violation(sent)) <= 1e-7
        assert np.array_equal(info["raw_action"], raw)
        assert np.array_equal(np.asarray(info["executed_action"], np.float64), sent)
    assert env.observation_space.shape == (10,) and env.spec.max_episode_steps in (None, 50)
    env.close()


@pytest.mark.parametrize("replay_action", ["executed", "sent"])
def test_replay_stores_the_executed_projected_action_unless_asked_for_what_was_sent(replay_action):
    # FWPO's authors store the projected action; the raw one stays available as a comparison (notebook 10)
    from dpgcore import rl

    config = rl.TrainConfig(total_steps=300, warmup_steps=100, chunk=50, eval_every=300, eval_episodes=1, progress=False,
                            replay_action=replay_action)
    result = rl.train("ConstrainedReacher-v5", rl.ddpg_config(action_set="reacher"), config, seed=0)
    actions = np.asarray(result.buffer.action[:result.buffer.size], np.float64)
    violation = np.asarray(C.reacher_violation(actions))
    if replay_action == "executed":
        assert np.max(violation) <= 1e-7  # float32 storage of exact projections
    else:
        assert np.mean(violation > 1e-6) > 0.5  # most of what an exploring agent sends lies outside the small set
    with pytest.raises(ValueError, match="replay_action must be one of"):
        rl.TrainConfig(replay_action="raw")
