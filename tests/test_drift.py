"""Odometry with drift and junction shape (docs/model.md 8.10, 8.11): the simulation against
the drawing and against the model's hand-derived covariances, the reference's scoring
against hand computations, and the true revisits against their chi-square laws."""

from __future__ import annotations

import math
import types

import numpy as np
import pytest
from scipy import stats

from tests.reference import Reference
from tests.reference_geometry import (
    geometry_record,
    junction_d2,
    layout_term,
    odometry_d2,
    odometry_residual,
    rotate_junction,
)
from topo_slam.simulation import (
    MeasurementLibrary,
    Walk,
    World,
    aliased_world,
    default_placed_world,
    junction_angles_at,
    make_walk,
    office_world,
    random_walk,
    scripted_walk,
    true_hypothesis,
    voronoi_world,
)
from topo_slam.simulation.odometry import drawing_of, simulate_odometry
from topo_slam.simulation.truth import TruthTracker

TWO_PI = 2.0 * math.pi


def records(walk):
    """The reference's geometry record of every time 0..K of a walk."""
    out, previous = [], None
    for k in range(len(walk) + 1):
        degree = walk.initial_degree if k == 0 else int(walk.degrees[k - 1])
        odometry = None if walk.odometry is None else walk.odometry[k]
        distance = None if walk.distance is None else walk.distance[k]
        angles = None if walk.junction_angles is None else junction_angles_at(walk, k)
        previous = geometry_record(previous, degree, odometry, distance, angles)
        out.append(previous)
    return out


def rotation(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]])


def line_world(length):
    """Two dead ends joined by one straight corridor of ``length`` m, with its drawing."""
    world = World((((1, 0),), ((0, 0),)), [[length]], [[1.0], [1.0]])
    ends = np.array([[0.0, 0.0], [length, 0.0]])
    return world, types.SimpleNamespace(positions=ends, polylines=(ends,))


def square_world(side):
    """A square loop of four degree-2 places, side ``side`` m, counter-clockwise from
    (0, 0), with its drawing."""
    corners = np.array([[0.0, 0.0], [side, 0.0], [side, side], [0.0, side]])
    # Slot 0 of every corner leads to the next corner counter-clockwise... by angle: at
    # (0, 0) east is slot 0 and north slot 1; build from the drawing's angles.
    pairs = [(0, 1), (1, 2), (2, 3), (3, 0)]
    ends: list[list[tuple[float, int, int]]] = [[] for _ in range(4)]
    for e, (a, b) in enumerate(pairs):
        for p, q, end in ((a, b, 0), (b, a, 1)):
            d = corners[q] - corners[p]
            ends[p].append((math.atan2(d[1], d[0]) % TWO_PI, e, end))
    slot = {}
    for x, lst in enumerate(ends):
        for s, (_, e, end) in enumerate(sorted(lst)):
            slot[e, end] = (x, s)
    world = World.from_edges(
        [2] * 4, [(*slot[e, 0], *slot[e, 1]) for e in range(4)], [[side]] * 4, [[1.0]] * 4
    )
    polylines = tuple(corners[[x, w]] for x, _, w, _ in world.edges())
    return world, types.SimpleNamespace(positions=corners, polylines=polylines)


# --------------------------------------------------------------------------------------
# Simulation
# --------------------------------------------------------------------------------------


def test_sensors_change_nothing_else_and_are_off_by_default():
    placed = aliased_world(1, office_world(1), copies=3, links=2)
    library = MeasurementLibrary.record(placed, 3, trials=4)
    for policy, lib in (("uniform", None), ("no_reversal", library), ("explore", None)):
        plain = make_walk(placed, 60, np.random.default_rng(5), policy=policy, library=lib)
        assert plain.odometry is None and plain.distance is None
        assert plain.junction_angles is None
        sensed = make_walk(
            placed,
            60,
            np.random.default_rng(5),
            policy=policy,
            library=lib,
            drift=0.1,
            junction_sd=0.05,
        )
        for name in ("us", "degrees", "edge_measurements", "vertex_measurements"):
            assert np.array_equal(getattr(plain, name), getattr(sensed, name)), name
        assert np.array_equal(plain.true_vertices, sensed.true_vertices)
        assert np.array_equal(plain.true_slots, sensed.true_slots)
        assert sensed.odometry.shape == (61, 3) and sensed.distance.shape == (61,)
        assert np.all(np.diff(sensed.distance) > 0)
        assert plain != sensed and hash(plain) != hash(sensed)


def exact_walk(placed, steps, seed, **kwargs):
    return make_walk(
        placed, steps, np.random.default_rng(seed), drift=0.0, junction_sd=0.0, **kwargs
    )


@pytest.mark.parametrize(
    "placed",
    [default_placed_world(), office_world(2), voronoi_world(4, 20)],
    ids=["default", "office", "voronoi"],
)
def test_exact_odometry_and_angles_follow_the_drawing(placed):
    world = placed.world
    walk = exact_walk(placed, 40, 1, p_slip=0.2)
    tv, ts = walk.true_vertices, walk.true_slots
    # Independently of the simulator: the leaving direction of every slot, from the
    # polylines' first and last segments.
    leave = {}
    length = np.zeros(world.num_edges)
    for e, (x, s, w, t) in enumerate(world.edges()):
        p = placed.polylines[e]
        leave[x, s] = math.atan2(*(p[1] - p[0])[::-1])
        leave[w, t] = math.atan2(*(p[-2] - p[-1])[::-1])
        length[e] = np.sum(np.hypot(*np.diff(p, axis=0).T))
    frame = leave[int(tv[0]), int(ts[0])] + math.pi  # facing away from the start slot
    back = rotation(-frame)
    for k in range(len(walk) + 1):
        want = back @ (placed.positions[tv[k]] - placed.positions[tv[0]])
        assert np.allclose(walk.odometry[k, :2], want, atol=1e-9)
        heading = leave[int(tv[k]), int(ts[k])] + math.pi - frame  # facing into the place
        assert abs(math.remainder(walk.odometry[k, 2] - heading, TWO_PI)) < 1e-9
        deg = world.degree(int(tv[k]))
        dirs = np.array([leave[int(tv[k]), (int(ts[k]) + i) % deg] for i in range(deg)])
        gaps = np.full(1, TWO_PI) if deg == 1 else (np.roll(dirs, -1) - dirs) % TWO_PI
        assert np.allclose(junction_angles_at(walk, k), gaps, atol=1e-12)
    driven = [
        length[world.edge_id(int(tv[i]), (int(ts[i]) + int(walk.us[i]) + int(walk.slips[i])) % d)]
        for i, d in enumerate(world.degrees()[tv[:-1]])
    ]
    assert np.allclose(walk.distance, np.concatenate([[0.0], np.cumsum(driven)]))


def test_default_floor_by_hand():
    # Vertex 0 of the demo floor is at (0, 0) with corridors east (slot 0), north and
    # west: facing away from slot 0, the odometry's x axis points west.
    walk = scripted_walk(
        default_placed_world().world,
        [2, 0],
        geometry=default_placed_world(),
        drift=0.0,
        junction_sd=0.0,
    )
    assert walk.true_vertices.tolist() == [0, 7, 0]  # the room 2 m west, and back
    assert np.allclose(walk.odometry, [[0, 0, 0], [2, 0, 0], [0, 0, -math.pi]], atol=1e-12)
    assert np.allclose(junction_angles_at(walk, 0), [math.pi / 2, math.pi / 2, math.pi])
    assert np.allclose(junction_angles_at(walk, 1), [TWO_PI])
    # Back at 0 by its west slot (2): west -> east is pi, east -> north pi/2, ...
    assert np.allclose(junction_angles_at(walk, 2), [math.pi, math.pi / 2, math.pi / 2])
    assert np.allclose(walk.distance, [0.0, 2.0, 4.0], rtol=1e-12)


def test_sensor_arguments_are_checked():
    placed = default_placed_world()
    world = placed.world
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="geometry must have positions"):
        random_walk(world, 3, rng, drift=0.02)
    with pytest.raises(ValueError, match="heading_drift needs drift"):
        random_walk(world, 3, rng, geometry=placed, heading_drift=0.01)
    for bad in (-0.1, float("nan"), "x"):
        with pytest.raises(ValueError, match="drift must be a finite number"):
            random_walk(world, 3, rng, geometry=placed, drift=bad)
        with pytest.raises(ValueError, match="junction_sd must be a finite number"):
            random_walk(world, 3, rng, geometry=placed, junction_sd=bad)
    short = types.SimpleNamespace(positions=placed.positions, polylines=placed.polylines[:-1])
    with pytest.raises(ValueError, match="one polyline per edge"):
        random_walk(world, 3, rng, geometry=short, drift=0.02)
    moved = types.SimpleNamespace(positions=placed.positions + 1.0, polylines=placed.polylines)
    with pytest.raises(ValueError, match="must run from the position of vertex"):
        random_walk(world, 3, rng, geometry=moved, drift=0.02)
    # Mirrored drawing: the corridors leave every junction clockwise.
    mirror = np.array([1.0, -1.0])
    flipped = types.SimpleNamespace(
        positions=placed.positions * mirror, polylines=tuple(p * mirror for p in placed.polylines)
    )
    random_walk(world, 3, rng, geometry=flipped, drift=0.02)  # odometry needs no order
    with pytest.raises(ValueError, match="another order than its slots"):
        random_walk(world, 30, rng, geometry=flipped, junction_sd=0.05)


def test_walk_checks_the_geometry_fields():
    ok = dict(
        initial_degree=1,
        initial_vertex_measurement=[1.0],
        us=[0, 0],
        degrees=[1, 1],
        edge_measurements=[[2.0], [2.0]],
        vertex_measurements=[[1.0], [1.0]],
        true_vertices=[0, 1, 0],
        true_slots=[0, 0, 0],
    )
    pose = [[0, 0, 0], [2, 0, 0], [0, 0, 3]]
    walk = Walk(**ok, odometry=pose, distance=[0, 2, 4], junction_angles=[TWO_PI] * 3)
    assert walk.odometry.dtype == np.float64 and not walk.odometry.flags.writeable
    bad = [
        (dict(odometry=pose), "given together"),
        (dict(odometry=[[0, 0, 0]] * 2, distance=[0, 1]), "odometry must have shape"),
        (dict(odometry=pose, distance=[0, 2, 2]), "distance must increase strictly"),
        (dict(odometry=pose, distance=[0, 2, float("inf")]), "distance holds a non-finite"),
        (dict(junction_angles=[TWO_PI] * 2), "junction_angles must have shape"),
        (dict(junction_angles=[TWO_PI, TWO_PI, 6.0]), "junction_angles of time 2 sum to"),
    ]
    for extra, fragment in bad:
        with pytest.raises(ValueError, match=fragment):
            Walk(**ok, **extra)


# --------------------------------------------------------------------------------------
# The drift model against hand derivations (docs/model.md 8.10)
# --------------------------------------------------------------------------------------


def test_out_and_back_covariance_by_hand():
    # Out L metres along u and back: M = (2/3) L^3 u u^T, so the residual varies by
    # sigma_t^2 2L along the corridor and sigma_t^2 2L + sigma_theta^2 (2/3) L^3 across it.
    length, sigma_t, sigma_theta = 10.0, 0.03, 0.01
    world, drawing = line_world(length)
    walk = scripted_walk(world, [0, 0], geometry=drawing, drift=0.0)
    rec = records(walk)
    residual, cov = odometry_residual(rec[0], rec[2], (sigma_t, sigma_theta))
    u = walk.odometry[1, :2] / length  # the corridor's direction in the odometry frame
    n = np.array([-u[1], u[0]])
    want = sigma_t**2 * 2 * length * np.eye(2) + sigma_theta**2 * 2 / 3 * length**3 * np.outer(n, n)
    assert np.allclose(residual, 0.0, atol=1e-12)
    assert np.allclose(cov, want, rtol=1e-12, atol=1e-15)


def test_square_loop_covariance_by_hand_and_by_monte_carlo():
    side, sigma_t, sigma_theta = 10.0, 0.02, 0.005
    world, drawing = square_world(side)
    # Start at corner 0 arrived from the north (slot 1), then turn left at every corner:
    # one counter-clockwise lap.
    start_slot = 1
    us = [1, 1, 1, 1]
    walk = scripted_walk(world, us, start_slot=start_slot, geometry=drawing, drift=0.0)
    assert walk.true_vertices.tolist() == [0, 1, 2, 3, 0]
    rec = records(walk)
    _, cov = odometry_residual(rec[0], rec[4], (sigma_t, sigma_theta))
    # By hand, in the world frame: M = a^3 [[5/3, 1], [1, 5/3]], tr M = 10 a^3 / 3.
    m = side**3 * np.array([[5 / 3, 1.0], [1.0, 5 / 3]])
    world_cov = sigma_t**2 * 4 * side * np.eye(2) + sigma_theta**2 * (np.trace(m) * np.eye(2) - m)
    turn = rotation(-(math.pi / 2 + math.pi))  # the odometry frame faces south
    want = turn @ world_cov @ turn.T
    assert np.allclose(cov, want, rtol=1e-12)
    # The simulator's laps scatter as the formula says: 3000 laps, the sample covariance
    # of the residual within 12 % (Frobenius; its relative sd is about 3 %).
    d = drawing_of(drawing, world)
    left = (walk.true_slots[:-1] + walk.us) % 2  # the slots the lap leaves by
    rng = np.random.default_rng(7)
    laps = np.array(
        [
            simulate_odometry(d, walk.true_vertices, start_slot, left, rng, sigma_t, sigma_theta)[
                0
            ][4, :2]
            for _ in range(3000)
        ]
    )
    sample = np.cov(laps.T)
    assert np.linalg.norm(sample - want) < 0.12 * np.linalg.norm(want)
    assert np.allclose(laps.mean(axis=0), 0.0, atol=4 * math.sqrt(np.trace(want) / 3000))


def test_layout_term_by_hand():
    # Without heading drift the drift is isotropic, Sigma = sigma_t^2 D I, and the term is
    # log(1 - rho^2 / (s + rho^2) exp(-|r|^2 / 2 (s + rho^2))), s = sigma_t^2 D.
    sigma_t, rho = 0.1, 1.0
    then = geometry_record(None, 1, [0, 0, 0], 0.0, None)
    for far in (0.0, 0.5, 2.0, 30.0):
        now = geometry_record(then, 1, [far, 0, 0], 25.0, None)
        s = sigma_t**2 * 25.0
        want = math.log(1 - rho**2 / (s + rho**2) * math.exp(-(far**2) / 2 / (s + rho**2)))
        got = layout_term(then, now, (sigma_t, 0.0), rho)
        assert got == pytest.approx(want, rel=1e-12)
    assert layout_term(then, geometry_record(then, 1, [30, 0, 0], 25.0, None), (0.1, 0), 1) > -1e-12
    # Little drift right on the known place: nearly impossible; much drift: no opinion.
    close = geometry_record(then, 1, [0, 0, 0], 1e-6, None)
    assert layout_term(then, close, (1e-3, 0.0), rho) < -25
    vague = geometry_record(then, 1, [0, 0, 0], 1e6, None)
    assert layout_term(then, vague, (0.1, 0.0), rho) > -1e-3


def test_junction_distance_by_hand():
    # A T-junction seen from slot 0: pi/2, pi/2, pi. Arriving by slot 1, the angles in the
    # arrival frame are those of slots 1, 2, 0; perturb one direction by 0.1.
    mean = np.array([math.pi / 2, math.pi / 2, math.pi])
    measured = np.array([math.pi / 2 + 0.1, math.pi - 0.1, math.pi / 2])
    rotated = rotate_junction(measured, 1)
    assert np.allclose(rotated, [math.pi / 2, math.pi / 2 + 0.1, math.pi - 0.1])
    count, sd = 3, 0.05
    # Independently: the relative directions of slots 1 and 2 from slot 0 have errors of
    # covariance (1 + 1/M) sd^2 (I + 1 1^T).
    psi = np.cumsum(rotated - mean)[:-1]
    cov = (1 + 1 / count) * sd**2 * (np.eye(2) + np.ones((2, 2)))
    want = float(psi @ np.linalg.solve(cov, psi))
    assert junction_d2(rotated, mean, count, sd) == pytest.approx(want, rel=1e-12)
    assert want == pytest.approx((0.01 - 0.01 / 3) / ((1 + 1 / 3) * sd**2))
    # A dead end has nothing to compare.
    assert junction_d2(np.array([TWO_PI]), np.array([TWO_PI]), 1, sd) == 0.0


# --------------------------------------------------------------------------------------
# True revisits against their laws
# --------------------------------------------------------------------------------------


def one_true_revisit_per_walk(placed, walks, steps, drift, heading, seed):
    """d^2_o of one true revisit per walk, chosen by a stream independent of the noise, so
    the values are independent draws."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(walks):
        start = int(rng.integers(placed.world.num_vertices))
        walk = make_walk(
            placed,
            steps,
            rng,
            policy="no_reversal",
            start=start,
            drift=drift,
            heading_drift=heading,
        )
        rec = records(walk)
        last, d2 = {}, []
        for k, v in enumerate(walk.true_vertices.tolist()):
            if v in last:
                d2.append(odometry_d2(rec[last[v]], rec[k], (drift, heading)))
            last[v] = k
        if d2:
            out.append(d2[int(rng.integers(len(d2)))])
    return np.array(out)


@pytest.mark.parametrize(
    "name, drift",
    [("experiment 1", 0.02), ("experiment 1", 0.10), ("experiment 2", 0.02)],
)
def test_true_revisit_distances_are_chi_square(name, drift):
    # One revisit per walk (independent draws); Kolmogorov-Smirnov against chi^2_2 at
    # level 1e-3: an exact model would fail it with probability 1e-3 per case. The model
    # is linearised (docs/model.md 8.10, "Accuracy") and, on these short walks, slightly
    # conservative (mean d^2 1.7-2.2); over seeds 0-9 the p-values were 0.016-0.80
    # (Experiment 1, 2 %), 0.003-0.70 (10 %) and 0.03-0.93 (Experiment 2, 2 %) when this
    # test was written; seed 0 is used.
    placed = office_world(1) if name == "experiment 1" else aliased_world(1, office_world(1))
    d2 = one_true_revisit_per_walk(placed, 300, 40, drift, drift / 4, seed=0)
    assert len(d2) > 250
    p = stats.kstest(d2, stats.chi2(2).cdf).pvalue
    assert p > 1e-3, p
    assert abs(d2.mean() - 2.0) < 4 * 2.0 / math.sqrt(len(d2))  # sd of chi^2_2 is 2


def test_true_junction_distances_are_chi_square():
    # The junction model is linear and Gaussian: exact. Probability transform of each true
    # revisit's d^2_J by its chi^2_{deg - 1}, one per walk, Kolmogorov-Smirnov at 1e-3.
    placed = voronoi_world(2, 25)
    sd = 0.05
    rng = np.random.default_rng(11)
    u = []
    for _ in range(300):
        start = int(rng.integers(placed.world.num_vertices))
        walk = make_walk(placed, 40, rng, policy="no_reversal", start=start, junction_sd=sd)
        first, mean, count, draws = {}, {}, {}, []
        for k, v in enumerate(walk.true_vertices.tolist()):
            angles = junction_angles_at(walk, k)
            slot = int(walk.true_slots[k])
            if v not in first:
                first[v], mean[v], count[v] = slot, angles.copy(), 1
                continue
            # The true hypothesis numbers x's slots from the world slot it was found by.
            rotated = rotate_junction(angles, (slot - first[v]) % len(angles))
            if len(angles) > 1:
                d2 = junction_d2(rotated, mean[v], count[v], sd)
                draws.append(stats.chi2(len(angles) - 1).cdf(d2))
            mean[v] = mean[v] + (rotated - mean[v]) / (count[v] + 1)
            count[v] += 1
        if draws:
            u.append(draws[int(rng.integers(len(draws)))])
    assert len(u) > 250
    assert stats.kstest(u, "uniform").pvalue > 1e-3


# --------------------------------------------------------------------------------------
# The reference's scoring (docs/model.md 8.10, 8.11)
# --------------------------------------------------------------------------------------

NOISE = dict(edge_noise=0.01, vertex_noise=0.01)


def test_reference_options_are_checked():
    start = dict(initial_odometry=[0, 0, 0])
    for kwargs, fragment in [
        (dict(odometry_drift=(0.0, 0.01), **start), "translation must be > 0"),
        (dict(odometry_drift=(0.02, -1), **start), "heading must be >= 0"),
        (dict(layout_radius=1.0), "layout_radius needs odometry_drift"),
        (dict(odometry_drift=(0.02, 0.0), layout_radius=0, **start), "layout_radius must be > 0"),
        (dict(junction_sd=0.0, initial_junction_angles=[TWO_PI]), "junction_sd must be > 0"),
        (dict(odometry_drift=(0.02, 0.0)), "needs the odometry and distance of the start"),
        (dict(junction_sd=0.1), "needs the junction angles of the start"),
        (dict(junction_sd=0.1, initial_junction_angles=[1, 2]), "must be 1 finite angles"),
    ]:
        with pytest.raises(ValueError, match=fragment):
            Reference(1, [1.0], **NOISE, **kwargs)
    ref = Reference(1, [1.0], **NOISE, odometry_drift=(0.02, 0.0), **start)
    with pytest.raises(ValueError, match="needs the odometry and distance of step 1"):
        ref.step(0, 1, [2.0], [1.0])
    with pytest.raises(ValueError, match="distance must increase strictly"):
        ref.step(0, 1, [2.0], [1.0], odometry=[2, 0, 0], distance=0.0)
    assert ref.k == 0 and len(ref.leaves) == 1  # nothing changed


def chord_moment(points, distances, centre):
    """int (r - c)(r - c)^T ds along straight chords, by a midpoint rule (independent of
    the reference's prefix sums)."""
    total = np.zeros((2, 2))
    for a, b, length in zip(points[:-1], points[1:], np.diff(distances)):
        t = (np.arange(20000) + 0.5) / 20000
        rho = a + t[:, None] * (b - a) - centre
        total += rho.T @ rho * (length / len(t))
    return total


@pytest.mark.parametrize("likelihood", ["paper", "predictive"])
def test_reference_scores_a_revisit_by_hand(likelihood):
    # Out to a dead end and back (a move along the known corridor): the move's odometry
    # increment is -1/2 d^2 (+ the Gaussian constant), the discovery's 0 (or -log pi l^2).
    sigma = (0.05, 0.02)
    poses = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.3, -0.4, math.pi]])
    dist = np.array([0.0, 10.0, 20.0])
    priors = {}
    if likelihood == "predictive":
        priors = dict(edge_prior=(10.0, 4.0), vertex_prior=(1.0, 1.0))
    base = Reference(1, [1.0], **NOISE, likelihood=likelihood, **priors)
    ref = Reference(
        1,
        [1.0],
        **NOISE,
        likelihood=likelihood,
        **priors,
        odometry_drift=sigma,
        initial_odometry=poses[0],
        initial_distance=0.0,
    )
    want = 0.0  # the odometry terms so far
    for k in (1, 2):
        base.step(0, 1, [10.0], [1.0])
        ref.step(0, 1, [10.0], [1.0], odometry=poses[k], distance=dist[k])
        (h,), (h0,) = ref.leaves, base.leaves
        extra = h.log_likelihood - h0.log_likelihood
        if k == 1:  # a new place
            want += -math.log(math.pi * 10.0**2) if likelihood == "predictive" else 0.0
        else:
            m = chord_moment(poses[:, :2], dist, poses[0, :2])
            cov = sigma[0] ** 2 * 20.0 * np.eye(2) + sigma[1] ** 2 * (np.trace(m) * np.eye(2) - m)
            r = poses[2, :2]
            want += -0.5 * float(r @ np.linalg.solve(cov, r))
            if likelihood == "predictive":
                want -= 0.5 * math.log(np.linalg.det(2 * math.pi * cov))
        assert extra == pytest.approx(want, rel=1e-6, abs=1e-12)
    assert h.last_visit == [2, 1]


def loop_back(ref_kwargs, back, drift=(0.1, 0.0)):
    """Start at a degree-2 place, drive 10 m to another, then by its other corridor to
    ``back`` (10 m more): step 2's children are the new place and the closure onto the
    start's free slot. Returns the reference after step 2 and step 2's report."""
    ref = Reference(
        2, [1.0], **NOISE, odometry_drift=drift, initial_odometry=[0, 0, 0], **ref_kwargs
    )
    ref.step(1, 2, [10.0], [2.0], odometry=[10, 0, 0], distance=10.0)
    return ref, ref.step(1, 2, [10.0], [1.0], odometry=[*back, 0.0], distance=20.0)


def test_layout_term_in_the_reference():
    sigma_t, rho = 0.1, 1.0
    ref, report = loop_back(dict(layout_radius=rho, gate=None, posterior_threshold=0), (0.0, 0.0))
    assert report["created"] == 2
    new, closure = sorted(ref.leaves, key=lambda h: h.num_vertices, reverse=True)
    # By hand (no heading drift: Sigma = sigma_t^2 D I): vertex 0 last seen 20 m ago at
    # the same spot, vertex 1 10 m ago 10 m away.
    s0, s1 = sigma_t**2 * 20 + rho**2, sigma_t**2 * 10 + rho**2
    want = math.log(1 - rho**2 / s0) + math.log(1 - rho**2 / s1 * math.exp(-100 / 2 / s1))
    assert new.num_vertices == 3
    assert new.log_likelihood == pytest.approx(want, rel=1e-12)
    # The closure revisits vertex 0 where it was: d^2_o = 0, and the vertex measurement 1.0
    # equals vertex 0's.
    assert closure.log_likelihood == pytest.approx(0.0, abs=1e-12)
    assert closure.last_visit == [2, 1] and new.last_visit == [0, 1, 2]


def test_odometry_gates_a_wrong_closure():
    # Back where the start should be by the map, but 30 m away by the odometry.
    _, off = loop_back(dict(gate=16.0), (30.0, 0.0))
    assert off["pruned_gate"] == 1 and off["leaves"] == 1
    _, near = loop_back(dict(gate=16.0), (0.5, 0.0))
    assert near["pruned_gate"] == 0 and near["leaves"] == 2


def test_shape_gates_a_closure_by_the_wrong_slot():
    # A junction of angles 0.5, 1.5, 2 pi - 2 (start, frame of slot 0). The robot leaves by
    # slot 1 to a place of degree 3 and comes back into the start by its slot 2: of the
    # closures onto slots 0 and 2 of the start, only slot 2's shape fits.
    shape = np.array([0.5, 1.5, TWO_PI - 2.0])
    other = np.array([2.0, 2.0, TWO_PI - 4.0])
    for sd, gated in ((None, 0), (0.05, 1)):
        kwargs = {} if sd is None else dict(junction_sd=sd, initial_junction_angles=shape)
        ref = Reference(3, [1.0], **NOISE, planarity=True, **kwargs)
        ref.step(1, 3, [5.0], [2.0], junction_angles=other)
        report = ref.step(1, 3, [5.0], [1.0], junction_angles=np.roll(shape, -2))
        closures = [h for h in ref.leaves if h.num_vertices == 2]
        assert report["pruned_gate"] == gated
        assert sorted(h.arrival_edge for h in closures) == ([2] if gated else [0, 2])
    (closure,) = closures
    assert closure.junction_means[0] == pytest.approx(shape)
    assert closure.log_likelihood == pytest.approx(0.0, abs=1e-9)


def test_options_off_ignore_the_inputs():
    placed = default_placed_world()
    walk = make_walk(placed, 12, np.random.default_rng(2), drift=0.05, junction_sd=0.05)
    a = Reference(walk.initial_degree, walk.initial_vertex_measurement, **NOISE, planarity=True)
    b = Reference(
        walk.initial_degree,
        walk.initial_vertex_measurement,
        **NOISE,
        planarity=True,
        initial_odometry=walk.odometry[0],
        initial_junction_angles=junction_angles_at(walk, 0),
    )
    for k, (u, deg, ze, zv) in enumerate(walk.steps(), start=1):
        ra = a.step(u, deg, ze, zv)
        rb = b.step(
            u,
            deg,
            ze,
            zv,
            odometry=walk.odometry[k],
            distance=walk.distance[k],
            junction_angles=junction_angles_at(walk, k),
        )
        assert ra == rb
        assert [(h.key(), h.log_likelihood, h.log_posterior) for h in a.leaves] == [
            (h.key(), h.log_likelihood, h.log_posterior) for h in b.leaves
        ]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_true_leaf_scores_odometry_and_shape_along_the_true_states(seed):
    # With the risky tests off the truth is a leaf; its odometry and junction terms are
    # the sums over its true revisits, computed here from the true states alone, and
    # step by step what TruthTracker's distances say.
    placed = default_placed_world()
    drift, sd = (0.05, 0.02), 0.05
    walk = make_walk(
        placed,
        9,
        np.random.default_rng(seed),
        drift=drift[0],
        heading_drift=drift[1],
        junction_sd=sd,
    )
    kw = dict(planarity=True, gate=None, posterior_threshold=0.0)
    plain = Reference(walk.initial_degree, walk.initial_vertex_measurement, **NOISE, **kw)
    ref = Reference(
        walk.initial_degree,
        walk.initial_vertex_measurement,
        **NOISE,
        **kw,
        odometry_drift=drift,
        junction_sd=sd,
        initial_odometry=walk.odometry[0],
        initial_junction_angles=junction_angles_at(walk, 0),
    )
    # The truth's distances as the experiments' runner follows them (TruthTracker): per
    # step the true leaf gains -(d2_o + d2_J) / 2 on a revisit, nothing on a new place.
    follower = TruthTracker(placed.world, walk, **NOISE, odometry_drift=drift, junction_sd=sd)
    gain = 0.0
    for k, (u, deg, ze, zv) in enumerate(walk.steps(), start=1):
        plain.step(u, deg, ze, zv)
        ref.step(
            u,
            deg,
            ze,
            zv,
            odometry=walk.odometry[k],
            distance=walk.distance[k],
            junction_angles=junction_angles_at(walk, k),
        )
        follower.advance()
        key = true_hypothesis(placed.world, walk, k).key()
        (now,) = [h.log_likelihood for h in ref.leaves if h.key() == key]
        (now0,) = [h.log_likelihood for h in plain.leaves if h.key() == key]
        step_gain, gain = now - now0 - gain, now - now0
        if math.isnan(follower.d2_odometry):
            assert math.isnan(follower.d2_junction) and step_gain == 0.0
        else:
            want = -0.5 * (follower.d2_odometry + follower.d2_junction)
            assert step_gain == pytest.approx(want, rel=1e-9, abs=1e-12)
    th = true_hypothesis(placed.world, walk)
    (truth,) = [h for h in ref.leaves if h.key() == th.key()]
    (truth0,) = [h for h in plain.leaves if h.key() == th.key()]
    rec = records(walk)
    expected = 0.0
    last, first, mean, count = {}, {}, {}, {}
    for k, v in enumerate(walk.true_vertices.tolist()):
        angles = rec[k].gaps
        slot = int(walk.true_slots[k])
        if v in last:
            expected += -0.5 * odometry_d2(rec[last[v]], rec[k], drift)
            rotated = rotate_junction(angles, (slot - first[v]) % len(angles))
            expected += -0.5 * junction_d2(rotated, mean[v], count[v], sd)
            mean[v] = mean[v] + (rotated - mean[v]) / (count[v] + 1)
            count[v] += 1
        else:
            first[v], mean[v], count[v] = slot, angles.copy(), 1
        last[v] = k
    assert truth.log_likelihood - truth0.log_likelihood == pytest.approx(expected, rel=1e-9)
    order = {v: i for i, v in enumerate(th.world_vertex)}
    assert truth.last_visit == [last[v] for v in sorted(last, key=order.get)]
