"""The geometry inputs of robot logs (topo_slam.robot.geometry, docs/model.md 8.10, 8.11).

Independent sources of truth:

- The pure-Python reference (tests/reference.py): the package's 8.10/8.11 formulas
  (topo_slam.revisits) must give its distances on simulated walks.
- Simulated walks with a known drift and junction noise (the simulator's model is the
  model's): the estimates must recover them. The junction sd's tolerance is exact (its
  distances are chi-square, the fit's sd the root of their pooled mean); the drift's is
  four standard errors of the likelihood on independent revisits (one per walk), and a
  wider band on one long walk, whose revisits share drift (see the test).
- The T-shaped corridor of tests/test_robot_logs.py, drawn as walls and driven with an
  exact laser and an exact odometry: the corridors' directions are known (east, north,
  west), two visits of one place have one odometry position.
- The real logs (skipped when absent): the laser's corridor directions against the
  Voronoi graph's, within the noise the revisits estimate.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

pytest.importorskip("scipy")
pytest.importorskip("skimage")
pytest.importorskip("yaml")

from scipy import stats  # noqa: E402

from tests.reference_geometry import geometry_record  # noqa: E402
from tests.reference_geometry import junction_d2 as ref_junction_d2  # noqa: E402
from tests.reference_geometry import odometry_d2 as ref_odometry_d2  # noqa: E402
from tests.test_robot_logs import DRIVE, FR101, LOGS, needs_logs, t_recording  # noqa: E402
from topo_slam import logs, maps, revisits  # noqa: E402
from topo_slam.robot import geometry as geo  # noqa: E402
from topo_slam.robot import grid, measure, pipeline, route  # noqa: E402
from topo_slam.simulation import junction_angles_at, make_walk, voronoi_world  # noqa: E402

TWO_PI = 2.0 * math.pi
PLACED = voronoi_world(2, 25)


def _walk(seed, steps, **noise):
    rng = np.random.default_rng(seed)
    start = int(rng.integers(PLACED.world.num_vertices))
    return make_walk(PLACED, steps, rng, policy="no_reversal", start=start, **noise), rng


# --------------------------------------------------------------------------------------
# The formulas against the reference
# --------------------------------------------------------------------------------------


def test_revisit_distances_agree_with_the_reference():
    walk, _ = _walk(3, 120, drift=0.05, heading_drift=0.02, junction_sd=0.1)
    log = logs.from_walk(walk)
    records, previous = [], None
    for k in range(len(walk) + 1):
        degree = walk.initial_degree if k == 0 else int(walk.degrees[k - 1])
        previous = geometry_record(
            previous, degree, walk.odometry[k], walk.distance[k], junction_angles_at(walk, k)
        )
        records.append(previous)
    s1, s2 = revisits.step_moments(walk.odometry, walk.distance)
    assert np.allclose(s1, [r.s1 for r in records], rtol=1e-12, atol=1e-9)
    assert np.allclose(s2, [r.s2 for r in records], rtol=1e-12, atol=1e-9)
    pairs = geo.true_revisits(log)
    assert len(pairs) > 50
    drift = (0.05, 0.02)
    for j, k in pairs:
        res = revisits.odometry_residual(walk.odometry, walk.distance, (s1, s2), j, k)
        want = ref_odometry_d2(records[j], records[k], drift)
        assert revisits.odometry_d2(res, drift) == pytest.approx(want, rel=1e-9)
    # Junction: the same rotated angles and means give the same distance.
    mean, count, checked = {}, {}, 0
    for k, (v, a) in enumerate(zip(walk.true_vertices.tolist(), walk.true_slots.tolist())):
        measured = junction_angles_at(walk, k)
        rotated = revisits.rotate_junction(measured, a)
        # 8.11: entry (a + i) mod deg of the rotated angles is measured angle i.
        deg = len(measured)
        assert all(rotated[(a + i) % deg] == measured[i] for i in range(deg))
        if v in mean and len(rotated) > 1:
            want = ref_junction_d2(rotated, mean[v], count[v], 0.1)
            assert revisits.junction_d2(rotated, mean[v], count[v], 0.1) == pytest.approx(want)
            checked += 1
        if v in mean:
            mean[v] = mean[v] + (rotated - mean[v]) / (count[v] + 1)
            count[v] += 1
        else:
            mean[v], count[v] = rotated, 1
    assert checked > 50


def test_step_moments_reject_bad_input():
    with pytest.raises(ValueError, match="distance must increase"):
        revisits.step_moments(np.zeros((3, 3)), [0.0, 1.0, 1.0])
    with pytest.raises(ValueError, match="odometry must be"):
        revisits.step_moments(np.zeros((3, 2)), [0.0, 1.0, 2.0])


# --------------------------------------------------------------------------------------
# Known noise recovered
# --------------------------------------------------------------------------------------


def test_drift_recovered_from_independent_revisits():
    # One true revisit per walk (chosen by a stream independent of the noise): the
    # residuals are independent, so the likelihood's curvature gives the estimate's sd and
    # four of them bound the error (the linearised model's own bias, docs/model.md 8.10
    # "Accuracy", is a few per cent of the sd at this heading drift). Measured when
    # written: seeds 0-3 within 1.5 standard errors.
    truth = (0.05, 0.0125)
    rng = np.random.default_rng(7)
    residuals = []
    while len(residuals) < 300:
        start = int(rng.integers(PLACED.world.num_vertices))
        walk = make_walk(
            PLACED, 40, rng, policy="no_reversal", start=start, drift=0.05, heading_drift=0.0125
        )
        pairs = geo.true_revisits(logs.from_walk(walk))
        if pairs:
            j, k = pairs[int(rng.integers(len(pairs)))]
            moments = revisits.step_moments(walk.odometry, walk.distance)
            residuals.append(
                revisits.odometry_residual(walk.odometry, walk.distance, moments, j, k)
            )
    fit = geo.fit_drift(residuals)
    assert fit["revisits"] == 300
    for est, se, want in zip(fit["drift"], fit["se"], truth):
        assert se < 0.15 * want  # the test can tell a wrong drift
        assert abs(est - want) < 4 * se, (est, se, want)
    assert fit["outlier_weight"] < 0.02
    assert fit["beyond_16"] < 0.01


def _exact_band(sd, dof, p=1e-4):
    """The two-sided ``p`` band of the pooled estimate ``sd * sqrt(chi2_dof / dof)``."""
    return (
        sd * math.sqrt(stats.chi2.ppf(p / 2, dof) / dof),
        sd * math.sqrt(stats.chi2.isf(p / 2, dof) / dof),
    )


def _dof(log):
    dof = 0
    degrees = [log.initial_degree, *log.degrees.tolist()]
    for _, k in geo.true_revisits(log):
        dof += degrees[k] - 1
    return dof


def test_drift_and_junction_sd_recovered_from_one_walk():
    walk, _ = _walk(101, 400, drift=0.05, heading_drift=0.0125, junction_sd=0.1)
    log = logs.from_walk(walk)
    est = geo.estimate_geometry(log)
    # Junction: the distances of true revisits are exactly chi-square (the model is linear
    # and Gaussian), the innovations independent; without outliers the fit is the root of
    # their pooled mean, inside the exact 1e-4 band of that estimate.
    lo, hi = _exact_band(0.1, _dof(log))
    assert lo < est["junction_sd"] < hi, (lo, est["junction_sd"], hi)
    assert est["junction"]["beyond_1e-4"] < 0.01
    # Drift: revisits of different places share the drift in between, so the curvature's
    # standard error is optimistic; over seeds 100-107 of this walk sigma_t was within 13 %
    # (sd 6 %) and sigma_theta within 44 % (sd 24 %): bands of 3 sd.
    st, sh = est["odometry_drift"]
    assert abs(st / 0.05 - 1) < 0.2
    assert abs(sh / 0.0125 - 1) < 0.75
    assert est["odometry"]["revisits"] > 300


def test_junction_sd_survives_outliers():
    # 5 % of the times sense random corridors: the wide component takes them, the sd stays
    # within 15 % of the clean log's (its own 1e-4 band is about +-10 %).
    walk, rng = _walk(5, 400, junction_sd=0.1)
    log = logs.from_walk(walk)
    clean = geo.estimate_geometry(log)["junction_sd"]
    offsets = np.concatenate([[0], np.cumsum([log.initial_degree, *log.degrees.tolist()])])
    angles = log.junction_angles.copy()
    bad = rng.random(len(offsets) - 1) < 0.05
    for k in np.flatnonzero(bad):
        n = offsets[k + 1] - offsets[k]
        if n > 1:
            cuts = np.sort(rng.uniform(0, TWO_PI, n - 1))
            angles[offsets[k] : offsets[k + 1]] = np.diff(np.concatenate([[0], cuts, [TWO_PI]]))
    dirty = geo.estimate_geometry(dataclasses.replace(log, junction_angles=angles))
    assert bad.sum() > 10
    assert abs(dirty["junction_sd"] / clean - 1) < 0.15
    assert 0.01 < dirty["junction"]["outlier_weight"] < 0.2


def test_logs_without_geometry_still_read_and_estimate_nothing(tmp_path):
    walk, _ = _walk(2, 30)
    log = logs.from_walk(walk)
    path = tmp_path / "plain.jsonl"
    logs.write_log(path, log)
    back = logs.read_log(path)
    assert back.odometry is None and back.distance is None and back.junction_angles is None
    assert geo.estimate_geometry(back) == {"odometry_drift": None, "junction_sd": None}


# --------------------------------------------------------------------------------------
# The T-shaped corridor: a known drive, an exact laser
# --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def t_drive(tmp_path_factory):
    rec = t_recording(DRIVE)
    out = tmp_path_factory.mktemp("t")
    lo = grid.build_grid(rec, resolution=0.1)
    gvg = maps.build_gvg(grid.write_map(out / "t.yaml", lo))
    matched = route.match_route(gvg, rec.trajectory())
    log = measure.measurement_log(rec, gvg, matched)
    return rec, lo, gvg, matched, log


def test_arrival_odometry_of_the_t(t_drive):
    rec, _, gvg, matched, log = t_drive
    odometry, distance = geo.arrival_odometry(rec, gvg, matched)
    assert odometry.shape == (len(matched) + 1, 3)
    reading = matched.readings[[v.arrive for v in matched.visits]]
    assert np.array_equal(distance, rec.odometry_distance()[reading])
    # The odometry is exact (a rigid motion of the true drive): moved to the place, the
    # visits of one place coincide, whatever the robot's offset from the vertex.
    pairs = geo.true_revisits(log)
    assert len(pairs) >= 3
    for j, k in pairs:
        assert np.hypot(*(odometry[k, :2] - odometry[j, :2])) < 1e-9
    # ... and the places lie where the map has them, in the odometry frame.
    frame = np.array([-3.0, 4.0, 1.1])  # t_recording's odometry frame
    c, s = math.cos(frame[2]), math.sin(frame[2])
    for v, pose in zip(matched.visits, odometry):
        x, y = gvg.positions[v.vertex]
        assert np.allclose(pose[:2], frame[:2] + [c * x - s * y, s * x + c * y], atol=1e-9)


def test_junction_angles_of_the_t(t_drive):
    rec, lo, gvg, matched, log = t_drive
    clearances = np.concatenate([log.initial_vertex_measurement, log.vertex_measurements[:, 0]])
    angles, counts = geo.junction_angles(rec, gvg, matched, clearances, lo)
    assert counts == {"fallbacks": 0, "order_mismatches": 0}
    log = dataclasses.replace(log, junction_angles=angles)
    junction = int(np.argmax([gvg.world.degree(v) for v in range(gvg.world.num_vertices)]))
    assert gvg.world.degree(junction) == 3
    # The corridors of the junction leave east, north and west; the slots are
    # counter-clockwise, so the angles from the one arrived by are known.
    east, north, west = 0.0, math.pi / 2, math.pi
    seen = 0
    for k, v in enumerate(log.true_vertices.tolist()):
        got = junction_angles_at(log, k)
        assert got.sum() == pytest.approx(TWO_PI, abs=1e-9)
        if v != junction:
            assert got.tolist() == [TWO_PI]  # a dead end
            continue
        directions = geo.graph_directions(gvg, v, 1.5)
        arrival = directions[int(log.true_slots[k])]
        # Which corridor the robot came by: the world's slot directions say.
        start = min((east, north, west), key=lambda d: geo._gap(d, arrival))
        order = [east, north, west]
        i = order.index(start)
        want = [(order[(i + n + 1) % 3] - order[(i + n) % 3]) % TWO_PI for n in range(3)]
        # The method's error on this exact laser: the openings' middles and the drive's
        # bearings; measured 4, 4 and 17 degrees when written.
        assert np.max(np.abs(got - want)) < math.radians(20), (np.degrees(got), want)
        seen += 1
    assert seen == 3


def test_junction_angles_reject_bad_parameters(t_drive):
    rec, _, gvg, matched, log = t_drive
    clearances = np.ones(len(matched) + 1)
    with pytest.raises(TypeError, match="unknown parameters"):
        geo.junction_angles(rec, gvg, matched, clearances, bogus=1)
    with pytest.raises(ValueError, match="reach"):
        geo.junction_angles(rec, gvg, matched, clearances, reach=-1.0)
    with pytest.raises(ValueError, match="levels"):
        geo.junction_angles(rec, gvg, matched, clearances, levels=())
    with pytest.raises(ValueError, match="clearances"):
        geo.junction_angles(rec, gvg, matched, clearances[:-1])
    with pytest.raises(ValueError, match="clearances"):
        geo.junction_angles(rec, gvg, matched, np.full(len(matched) + 1, np.nan))


# --------------------------------------------------------------------------------------
# Real logs
# --------------------------------------------------------------------------------------


INTEL = LOGS / "intel-corrected.log.gz"


@needs_logs
@pytest.mark.parametrize("path", [INTEL, FR101], ids=["intel", "freiburg-101"])
def test_real_log_geometry(tmp_path, path):
    summary = pipeline.process_log(path, tmp_path, progress=False, figure=False)
    log = logs.read_log(summary["files"]["log"])
    assert log.odometry.shape == (len(log) + 1, 3) and np.all(np.diff(log.distance) > 0)
    assert len(log.junction_angles) == log.initial_degree + int(log.degrees.sum())
    meta = log.meta["geometry"]
    assert meta == summary["geometry"]
    # The fitted drift is recommended to the tracker (docs/robot-logs.md), the junction sd
    # is not.
    assert log.meta["tracker"]["odometry_drift"] == meta["odometry_drift"]
    assert "junction_sd" not in log.meta["tracker"]
    # The odometry calibration (topo_slam.robot.odometry): a wheeled robot's heading bias
    # of a few hundredths of a radian per metre (measured 0.054 on Intel, 0.018 on
    # Freiburg 101), scales within a few per cent, a small share of the drive repaired.
    cal = meta["odometry_calibration"]
    assert 0.005 < cal["heading_per_m"] < 0.1
    assert abs(cal["turn_scale"]) < 0.05 and abs(cal["distance_scale"] - 1.0) < 0.05
    assert cal["windows_kept"] >= 0.95 * cal["windows"] > 50
    assert cal["repaired_m"] < 0.02 * cal["driven_m"]
    st, sh = meta["odometry_drift"]
    sj = meta["junction_sd"]
    # A wheeled robot's odometry: a few per cent to tens of per cent of the distance.
    assert 0.01 < st < 0.5 and 0 <= sh < 0.5
    # The laser's directions scatter round the graph's about as much as the revisits say
    # they scatter round each other: a relative direction's error is the difference of two
    # corridors' (sd sqrt(2) sigma_J), of median 0.674 sqrt(2) sigma_J. Not exactly: a place
    # can be seen with a bias of its own, which revisits do not show (measured when
    # written: 0.93 times on Intel, 1.39 on Freiburg 101, docs/robot-logs.md). And far
    # better than chance (a median of pi / 2 for directions at random).
    median = meta["junction_vs_map"]["median_abs"]
    assert median < 1.6 * 0.674 * math.sqrt(2) * sj, (median, sj)
    assert median < 0.85
    g = geo.estimate_geometry(log)
    assert g["odometry_drift"] == pytest.approx(meta["odometry_drift"])
    assert g["junction_sd"] == pytest.approx(sj)
