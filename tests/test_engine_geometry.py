"""The engine's odometry drift, layout term, junction shape and heading (docs/model.md 8.10,
8.11, 8.13) against the pure-Python reference (tests/reference.py), on simulated Voronoi worlds with
look-alike places and walks whose odometry drifts and whose junction angles are noisy:
the same leaves, order, log-posteriors, pruning counts and geometry state. Also the
inputs' checks, ``run`` against ``step``, and checkpoints of a tracker that uses them."""

import dataclasses
import math
import pickle

import numpy as np
import pytest
from hypothesis import event, given, settings
from hypothesis import strategies as st

import topo_slam
from tests.reference import Reference
from tests.reference import TrackingLost as RefTrackingLost
from tests.reference_geometry import geometry_record, odometry_d2
from tests.test_engine_vs_reference import COUNTS, MAX_LEAVES, assert_same_leaves, identity
from topo_slam import simulation
from topo_slam.simulation import junction_angles_at, random_walk, voronoi_world

TWO_PI = 2.0 * math.pi


def drifting_walk(seed, sites, steps, drift, junction_sd):
    """A walk over a Voronoi world whose corridor lengths and places take few values (so
    that look-alikes are common), with odometry drifting by ``drift`` and junction angles
    measured with ``junction_sd``."""
    rng = np.random.default_rng(seed)
    while True:  # a few draws give no corridor at all: draw again from the same stream
        try:
            placed = voronoi_world(rng, sites, edge_quantum=3.0, vertex_quantum=1.0)
            break
        except ValueError:
            continue
    return random_walk(
        placed.world,
        steps,
        rng,
        geometry=placed,
        edge_sd=0.2,
        vertex_sd=0.2,
        drift=drift[0],
        heading_drift=drift[1],
        junction_sd=junction_sd,
    )


def start_of(walk):
    return dict(
        initial_odometry=walk.odometry[0],
        initial_distance=walk.distance[0],
        initial_junction_angles=junction_angles_at(walk, 0),
    )


def sensed(walk, k):
    """The geometry inputs of step ``k`` (1-based)."""
    return dict(
        odometry=walk.odometry[k],
        distance=walk.distance[k],
        junction_angles=junction_angles_at(walk, k),
    )


def assert_same_geometry(slam, ref):
    """Every leaf's last visits, junction means and heading states are the reference's."""
    ours = sorted(slam.hypotheses(), key=identity)
    theirs = sorted(ref.leaves, key=identity)
    for h, r in zip(ours, theirs):
        if ref.odometry_drift is None:
            assert h.last_visits is None
        else:
            np.testing.assert_array_equal(h.last_visits, r.last_visit)
        if ref.junction_sd is None:
            assert h.junction_means is None
        else:
            assert len(h.junction_means) == len(r.junction_means)
            for a, b in zip(h.junction_means, r.junction_means):
                np.testing.assert_allclose(a, b, atol=1e-12)
        if not ref.heading:
            assert h.headings is None
        else:
            theirs = np.array(r.heading).reshape(-1, 2)
            assert h.headings.shape == theirs.shape
            # Directions on the circle: -pi and pi - 1e-16 are neighbours.
            turn = (h.headings[:, 0] - theirs[:, 0] + math.pi) % TWO_PI - math.pi
            np.testing.assert_allclose(turn, 0.0, atol=1e-9)
            np.testing.assert_allclose(h.headings[:, 1], theirs[:, 1], rtol=1e-9, atol=1e-15)


def step_both(slam, ref, walk, k):
    """Step ``k`` of the engine and the reference: True when both went on, False when both
    lost the track (the engine unchanged)."""
    args = (int(walk.us[k - 1]), int(walk.degrees[k - 1]))
    args += (walk.edge_measurements[k - 1], walk.vertex_measurements[k - 1])
    try:
        expected = ref.step(*args, **sensed(walk, k))
    except RefTrackingLost:
        before = [h.key() for h in slam.hypotheses()]
        with pytest.raises(topo_slam.TrackingLost):
            slam.step(*args, **sensed(walk, k))
        assert [h.key() for h in slam.hypotheses()] == before and slam.k == k - 1
        return False
    report = slam.step(*args, **sensed(walk, k))
    assert {c: getattr(report, c) for c in COUNTS} == {c: expected[c] for c in COUNTS}
    assert slam.num_dormant == len(ref.dormant)
    assert_same_leaves(slam, ref)
    assert_same_geometry(slam, ref)
    # The order, up to ties: rank by rank the reference's log-posterior.
    ranked = [h.log_posterior for h in ref.sorted_leaves()]
    assert [h.log_posterior for h in slam.hypotheses()] == pytest.approx(ranked, abs=1e-9)
    return True


@settings(deadline=None, max_examples=200)
@given(
    seed=st.integers(0, 2**32 - 1),
    sites=st.integers(4, 9),
    steps=st.integers(1, 12),
    drift=st.sampled_from([(0.02, 0.005), (0.1, 0.025), (0.3, 0.1)]),
    odometry=st.booleans(),
    layout=st.sampled_from([None, 0.5, 3.0]),
    junction_sd=st.sampled_from([None, 0.05, 0.3]),
    heading=st.booleans(),
    gate=st.sampled_from([None, 16.0, 4.0]),
    tau=st.sampled_from([0.0, 1e-6, 0.02]),
    likelihood=st.sampled_from(["paper", "predictive"]),
    degree_test=st.booleans(),
    revival=st.sampled_from([None, None, 3]),
    outlier_rate=st.sampled_from([0.0, 0.0, 0.05, 0.3]),
    outlier_scale=st.sampled_from([3.0, 10.0]),
)
def test_geometry_agrees_with_reference(
    seed,
    sites,
    steps,
    drift,
    odometry,
    layout,
    junction_sd,
    heading,
    gate,
    tau,
    likelihood,
    degree_test,
    revival,
    outlier_rate,
    outlier_scale,
):
    if heading:  # 8.13 reads both (every drift here has a heading drift > 0)
        odometry, junction_sd = True, junction_sd or 0.05
    walk = drifting_walk(seed, sites, steps, drift, junction_sd or 0.05)
    options = dict(
        edge_noise=0.04,
        vertex_noise=0.04,
        gate=gate,
        posterior_threshold=tau,
        degree_test=degree_test,
        planarity=True,
        likelihood=likelihood,
        revival=revival,
        outlier_rate=outlier_rate,
        outlier_scale=outlier_scale,
        odometry_drift=drift if odometry else None,
        layout_radius=layout if odometry else None,
        junction_sd=junction_sd,
        heading=heading,
    )
    start = start_of(walk)
    slam = topo_slam.TopoSlam(
        walk.initial_degree, walk.initial_vertex_measurement, **options, **start
    )
    ref = Reference(walk.initial_degree, walk.initial_vertex_measurement, **options, **start)
    assert_same_geometry(slam, ref)
    for k in range(1, steps + 1):
        if not step_both(slam, ref, walk, k):
            event("lost")
            break
        if len(ref.leaves) > MAX_LEAVES:
            break
    event(
        f"odometry {odometry}, junction {junction_sd is not None}, heading"
        f" {options['heading']}, outliers {outlier_rate}"
    )


def mixture_increment(d2, d, w, s):
    """docs/model.md 8.12: log((1 - w) e^{-d^2/2} + w s^-d e^{-d^2/(2 s^2)})."""
    return float(
        np.logaddexp(math.log1p(-w) - d2 / 2, math.log(w) - d * math.log(s) - d2 / (2 * s * s))
    )


@pytest.mark.parametrize("likelihood", ["paper", "predictive"])
def test_one_gross_odometry_outlier_keeps_the_truth_only_with_the_mixture(likelihood):
    """Twice round the default floor's loop of five places with noise-free corridors and
    clearances and a 2 % odometry; step 7's odometry pose is 2 m off (a gross reading).
    Step 7 revisits the place of step 2 at d^2_o = 363, far above the gate of 16: without
    the mixture the gate removes the truth; with w = 0.05, s = 10 the odometry is
    gated at 16 s^2 like the edges and vertices (docs/model.md 8.12), the truth stays, the
    engine agrees with the reference step by step, and (paper) the truth's log-likelihood is
    the sum of the mixture's increments: eleven noise-free revisits of corridors and places
    at d^2 = 0 and six odometry revisits at their d^2_o, computed from the true visits."""
    placed = simulation.default_placed_world()
    world = placed.world
    drift = (0.02, 0.005)
    walk = simulation.scripted_walk(
        world,
        [1] * 10,
        np.random.default_rng(4),
        geometry=placed,
        drift=drift[0],
        heading_drift=drift[1],
        junction_sd=0.05,  # read by step_both, ignored without junction_sd
    )
    assert walk.true_vertices.tolist() == [0, 4, 5, 2, 1, 0, 4, 5, 2, 1, 0]
    odometry = walk.odometry.copy()
    odometry[7, 0] += 2.0
    walk = dataclasses.replace(walk, odometry=odometry)
    w, s = 0.05, 10.0
    start = (walk.initial_degree, walk.initial_vertex_measurement)
    plain = dict(edge_noise=0.04, vertex_noise=0.04, likelihood=likelihood, odometry_drift=drift)
    robust = dict(plain, outlier_rate=w, outlier_scale=s)
    first = dict(initial_odometry=walk.odometry[0], initial_distance=walk.distance[0])
    paper = topo_slam.TopoSlam(*start, **plain, **first)
    slam = topo_slam.TopoSlam(*start, **robust, **first)
    ref = Reference(*start, **robust, **first, planarity=True)
    records = [geometry_record(None, 0, walk.odometry[0], walk.distance[0], None)]
    for k, (u, degree, z_e, z_v) in enumerate(walk.steps(), 1):
        step = dict(odometry=walk.odometry[k], distance=walk.distance[k])
        records.append(geometry_record(records[-1], 0, walk.odometry[k], walk.distance[k], None))
        step_truth = simulation.true_hypothesis(world, walk, k).key()
        try:
            paper.step(int(u), int(degree), z_e, z_v, **step)
            assert (step_truth in {h.key() for h in paper.hypotheses()}) == (k < 7), k
        except topo_slam.TrackingLost:
            assert k == 7
        assert step_both(slam, ref, walk, k)
        assert step_truth in {h.key() for h in slam.hypotheses()}, k
    truth = simulation.true_hypothesis(world, walk)
    (found,) = [h for h in slam.hypotheses() if h.key() == truth.key()]
    visits = walk.true_vertices.tolist()
    d2s = []
    for k in range(1, len(visits)):
        if visits[k] in visits[:k]:
            j = max(i for i in range(k) if visits[i] == visits[k])
            d2s.append(odometry_d2(records[j], records[k], drift))
    assert len(d2s) == 6 and d2s[2] > 16 * 10 and max(d2s[:2] + d2s[3:]) < 16
    if likelihood == "paper":
        expected = 11 * mixture_increment(0.0, 1, w, s)
        expected += sum(mixture_increment(d2, 2, w, s) for d2 in d2s)
        assert found.log_likelihood == pytest.approx(expected, abs=1e-9)


@pytest.mark.parametrize("likelihood", ["paper", "predictive"])
def test_geometry_prunes_look_alikes_the_plain_model_keeps(likelihood):
    """On walks over worlds with look-alike places the odometry and the junction shape gate
    closures onto look-alikes: the engine keeps the reference's leaves (checked leaf by
    leaf), and on at least one walk fewer than the plain model keeps, or this test would
    measure nothing."""
    fewer = 0
    for seed in range(6):
        walk = drifting_walk(seed, 8, 12, (0.02, 0.005), 0.05)
        plain = dict(edge_noise=0.04, vertex_noise=0.04, likelihood=likelihood)
        geo = dict(plain, odometry_drift=(0.02, 0.005), layout_radius=0.5, junction_sd=0.05)
        a = topo_slam.TopoSlam(walk.initial_degree, walk.initial_vertex_measurement, **plain)
        b = topo_slam.TopoSlam(
            walk.initial_degree, walk.initial_vertex_measurement, **geo, **start_of(walk)
        )
        ref = Reference(
            walk.initial_degree, walk.initial_vertex_measurement, **geo, **start_of(walk)
        )
        for k in range(1, len(walk) + 1):
            a.step(
                int(walk.us[k - 1]),
                int(walk.degrees[k - 1]),
                walk.edge_measurements[k - 1],
                walk.vertex_measurements[k - 1],
            )
            if not step_both(b, ref, walk, k):
                break
        fewer += len(b) < len(a)
    assert fewer > 0


def test_run_is_the_steps():
    """``run`` with ``(K, 3)`` odometry, ``(K,)`` distances and the steps' junction angles
    one after another gives what stepping gives, bit for bit."""
    walk = drifting_walk(3, 7, 15, (0.1, 0.025), 0.1)
    options = dict(
        edge_noise=0.04,
        vertex_noise=0.04,
        likelihood="predictive",
        odometry_drift=(0.1, 0.025),
        layout_radius=1.0,
        junction_sd=0.1,
    )
    start = start_of(walk)
    a = topo_slam.TopoSlam(walk.initial_degree, walk.initial_vertex_measurement, **options, **start)
    b = topo_slam.TopoSlam(walk.initial_degree, walk.initial_vertex_measurement, **options, **start)
    for k in range(1, len(walk) + 1):
        a.step(
            int(walk.us[k - 1]),
            int(walk.degrees[k - 1]),
            walk.edge_measurements[k - 1],
            walk.vertex_measurements[k - 1],
            **sensed(walk, k),
        )
    angles = walk.junction_angles[walk.initial_degree :]
    reports = b.run(
        walk.us,
        walk.degrees,
        walk.edge_measurements,
        walk.vertex_measurements,
        odometry=walk.odometry[1:],
        distance=walk.distance[1:],
        junction_angles=angles,
    )
    assert len(reports) == len(walk) and a.k == b.k
    assert [(h.key(), h.log_posterior) for h in a.hypotheses()] == [
        (h.key(), h.log_posterior) for h in b.hypotheses()
    ]


def test_without_the_options_the_inputs_are_ignored():
    """Geometry inputs given to a tracker without the options change nothing."""
    walk = drifting_walk(5, 6, 8, (0.1, 0.025), 0.1)
    a = topo_slam.TopoSlam(
        walk.initial_degree, walk.initial_vertex_measurement, edge_noise=0.04, vertex_noise=0.04
    )
    b = topo_slam.TopoSlam(
        walk.initial_degree,
        walk.initial_vertex_measurement,
        edge_noise=0.04,
        vertex_noise=0.04,
        **start_of(walk),
    )
    for k in range(1, len(walk) + 1):
        args = (
            int(walk.us[k - 1]),
            int(walk.degrees[k - 1]),
            walk.edge_measurements[k - 1],
            walk.vertex_measurements[k - 1],
        )
        a.step(*args)
        b.step(*args, **sensed(walk, k))
    assert pickle.dumps(a) == pickle.dumps(b)
    assert b.options["initial_odometry"] is None and b.best().last_visits is None
    # run ignores them as step does, whatever their values and lengths.
    c = topo_slam.TopoSlam(
        walk.initial_degree, walk.initial_vertex_measurement, edge_noise=0.04, vertex_noise=0.04
    )
    k = len(walk)
    c.run(
        walk.us,
        walk.degrees,
        walk.edge_measurements,
        walk.vertex_measurements,
        odometry=np.full((k + 1, 3), np.nan),
        distance=np.zeros(2),
        junction_angles=[1.0],
    )
    assert pickle.dumps(c) == pickle.dumps(a)


# --------------------------------------------------------------------------------------
# Bad input: a ValueError or TypeError naming the argument; nothing changes
# --------------------------------------------------------------------------------------

GEO = dict(edge_noise=0.04, vertex_noise=0.04, odometry_drift=(0.1, 0.02), junction_sd=0.1)
START = dict(initial_odometry=[0.0, 0.0, 0.0], initial_junction_angles=[1.0, 2.0, TWO_PI - 3.0])


@pytest.mark.parametrize(
    "options, error, match",
    [
        (dict(odometry_drift=(0.1,)), ValueError, "odometry_drift must be"),
        (dict(odometry_drift=(0.0, 0.1)), ValueError, "^odometry_drift: "),
        (dict(odometry_drift=(0.1, -0.1)), ValueError, "^odometry_drift: "),
        (dict(odometry_drift="fast"), TypeError, "^odometry_drift must"),
        (dict(layout_radius=1.0, odometry_drift=None), ValueError, "^layout_radius: .*without"),
        (dict(layout_radius=-1.0), ValueError, "^layout_radius: "),
        (dict(junction_sd=0.0), ValueError, "^junction_sd: "),
        (dict(junction_sd=math.inf), ValueError, "^junction_sd: "),
        (dict(initial_odometry=None), ValueError, "^initial_odometry: is needed"),
        (dict(initial_odometry=[0.0, 1.0]), ValueError, "^initial_odometry must be a pose"),
        (dict(initial_odometry=[0.0, 1.0, math.nan]), ValueError, "^initial_odometry: "),
        (dict(initial_distance="0"), TypeError, "^initial_distance must"),
        (dict(initial_junction_angles=None), ValueError, "^initial_junction_angles: is needed"),
        (
            dict(initial_junction_angles=[1.0, 2.0, 3.0]),
            ValueError,
            "^initial_junction_angles: must sum",
        ),
        (dict(initial_junction_angles=[TWO_PI]), ValueError, "^initial_junction_angles: has 1"),
        # 8.13: the heading filter's drift and measurements.
        (dict(heading=True, junction_sd=None), ValueError, "^heading: needs odometry_drift"),
        (dict(heading=True, odometry_drift=None), ValueError, "^heading: needs odometry_drift"),
        (
            dict(heading=True, odometry_drift=(0.1, 0.0)),
            ValueError,
            "^heading: needs odometry_drift with a heading drift > 0",
        ),
    ],
)
def test_bad_options_and_start_name_the_argument(options, error, match):
    with pytest.raises(error, match=match):
        topo_slam.TopoSlam(3, [0.0], **{**GEO, **START, **options})


def test_a_place_of_too_many_corridors_is_refused_with_junction_shape():
    nine = [TWO_PI / 9] * 9
    with pytest.raises(ValueError, match="^initial_degree: with junction_sd a place has at most 8"):
        topo_slam.TopoSlam(
            9, [0.0], **GEO, initial_odometry=[0, 0, 0], initial_junction_angles=nine
        )
    topo_slam.TopoSlam(9, [0.0], edge_noise=1.0, vertex_noise=1.0)  # fine without it
    slam = topo_slam.TopoSlam(3, [0.0], **GEO, **START)
    with pytest.raises(ValueError, match="^degree: with junction_sd"):
        slam.step(0, 9, [1.0], [0.0], odometry=[1, 0, 0], distance=1.0, junction_angles=nine)
    assert slam.k == 0


@pytest.mark.parametrize(
    "change, error, match",
    [
        (dict(odometry=None), ValueError, "^odometry: is needed with odometry_drift"),
        (dict(odometry=[1.0, 0.0]), ValueError, "^odometry must be a pose"),
        (dict(odometry="east"), TypeError, "^odometry must"),
        (dict(odometry=[1.0, math.inf, 0.0]), ValueError, "^odometry: must be a finite pose"),
        (dict(distance=None), ValueError, "^distance: must be given with odometry"),
        (dict(distance=2.0), ValueError, "^distance: must increase strictly"),
        (dict(distance=True), TypeError, "^distance must"),
        (dict(junction_angles=None), ValueError, "^junction_angles: is needed with junction_sd"),
        (
            dict(junction_angles=[TWO_PI]),
            ValueError,
            "^junction_angles: has 1 angles but the place has degree 2",
        ),
        (dict(junction_angles=[1.0, 1.0]), ValueError, "^junction_angles: must sum to 2 pi"),
        (dict(junction_angles=[math.nan, 1.0]), ValueError, "^junction_angles: must be finite"),
    ],
)
def test_bad_step_inputs_name_the_argument_and_change_nothing(change, error, match):
    slam = topo_slam.TopoSlam(3, [0.0], **GEO, **START)
    slam.step(
        0,
        2,
        [1.0],
        [0.0],
        odometry=[2.0, 0.0, 0.0],
        distance=2.0,
        junction_angles=[1.0, TWO_PI - 1.0],
    )
    before = pickle.dumps(slam)
    good = dict(odometry=[3.0, 0.0, 0.0], distance=3.0, junction_angles=[2.0, TWO_PI - 2.0])
    with pytest.raises(error, match=match):
        slam.step(1, 2, [1.0], [0.0], **{**good, **change})
    assert pickle.dumps(slam) == before
    slam.step(1, 2, [1.0], [0.0], **good)  # the same step, well formed, goes on
    assert slam.k == 2


@pytest.mark.parametrize(
    "change, match",
    [
        (dict(odometry=np.zeros((3, 2))), "^odometry must have shape \\(K, 3\\)"),
        (dict(odometry=np.zeros((2, 3))), "^odometry: must have one row per step \\(3 rows"),
        (dict(distance=[1.0, 2.0]), "^distance: must have one row per step \\(3 rows"),
        (dict(distance=[1.0, 3.0, 2.0]), "^distance: row 2 must increase strictly"),
        (dict(junction_angles=[TWO_PI] * 5), "^junction_angles: must hold every step's angles"),
        (dict(junction_angles=None), "^junction_angles: row 0 is needed"),
    ],
)
def test_a_bad_row_of_run_is_refused_before_the_first_step(change, match):
    slam = topo_slam.TopoSlam(3, [0.0], **GEO, **START)
    before = pickle.dumps(slam)
    rows = dict(
        odometry=[[1.0, 0.0, 0.0], [2.0, 0.0, 0.0], [3.0, 0.0, 0.0]],
        distance=[1.0, 2.0, 3.0],
        junction_angles=[1.0, TWO_PI - 1.0] * 3,
    )
    with pytest.raises(ValueError, match=match):
        slam.run([0, 1, 1], [2, 2, 2], [1.0, 1.0, 1.0], [0.0, 0.0, 0.0], **{**rows, **change})
    assert pickle.dumps(slam) == before
    slam.run([0, 1, 1], [2, 2, 2], [1.0, 1.0, 1.0], [0.0, 0.0, 0.0], **rows)
    assert slam.k == 3


# --------------------------------------------------------------------------------------
# Checkpoints (docs/checkpoint-format.md, version 4)
# --------------------------------------------------------------------------------------


def test_checkpoints_carry_the_geometry(tmp_path):
    """Saved mid-walk with every option on, loaded, and stepped on: exactly what never
    stopping gives; the file is version 4, a tracker without the options still writes
    version 3."""
    walk = drifting_walk(11, 7, 14, (0.1, 0.025), 0.1)
    options = dict(
        edge_noise=0.04,
        vertex_noise=0.04,
        odometry_drift=(0.1, 0.025),
        layout_radius=1.0,
        junction_sd=0.1,
        revival=4,
        likelihood="predictive",
    )
    a = topo_slam.TopoSlam(
        walk.initial_degree, walk.initial_vertex_measurement, **options, **start_of(walk)
    )
    for k in range(1, 8):
        a.step(
            int(walk.us[k - 1]),
            int(walk.degrees[k - 1]),
            walk.edge_measurements[k - 1],
            walk.vertex_measurements[k - 1],
            **sensed(walk, k),
        )
    a.save(tmp_path / "geo.ckpt")
    data = (tmp_path / "geo.ckpt").read_bytes()
    assert int.from_bytes(data[8:12], "little") == 4
    b = topo_slam.TopoSlam.load(tmp_path / "geo.ckpt")
    c = pickle.loads(pickle.dumps(a))
    for t in (b, c):
        assert t.odometry_drift == (0.1, 0.025) and t.layout_radius == 1.0 and t.junction_sd == 0.1
        np.testing.assert_array_equal(t.initial_odometry, walk.odometry[0])
        np.testing.assert_array_equal(t.initial_junction_angles, junction_angles_at(walk, 0))
    for k in range(8, len(walk) + 1):
        for t in (a, b, c):
            t.step(
                int(walk.us[k - 1]),
                int(walk.degrees[k - 1]),
                walk.edge_measurements[k - 1],
                walk.vertex_measurements[k - 1],
                **sensed(walk, k),
            )
    leaves = [
        [(h.key(), h.log_posterior, tuple(h.last_visits)) for h in t.hypotheses()]
        for t in (a, b, c)
    ]
    assert leaves[0] == leaves[1] == leaves[2]
    plain = topo_slam.TopoSlam(2, [0.0], edge_noise=1.0, vertex_noise=1.0)
    plain.save(tmp_path / "plain.ckpt")
    assert int.from_bytes((tmp_path / "plain.ckpt").read_bytes()[8:12], "little") == 3


def test_a_tracker_rebuilt_from_its_options_starts_the_same():
    walk = drifting_walk(2, 5, 3, (0.1, 0.025), 0.1)
    a = topo_slam.TopoSlam(
        walk.initial_degree, walk.initial_vertex_measurement, **GEO, **start_of(walk)
    )
    b = topo_slam.TopoSlam(walk.initial_degree, walk.initial_vertex_measurement, **a.options)
    assert pickle.dumps(a) == pickle.dumps(b)
    assert a.options["initial_distance"] == walk.distance[0]
