"""Robot logs (topo_slam.robot): the CARMEN reader, the grid, the route, the measurements.

Independent sources of truth:

- CARMEN files written here from a known raw odometry and known corrections: the reader
  must return that raw odometry exactly (re-basing lines are corrections, not motion).
- A T-shaped corridor drawn here as wall segments, a robot driven through it on a known
  route with a laser simulated by exact ray-segment intersection: the grid must show the
  walls, its Voronoi graph the junction and the three dead ends, the route the places in
  the order driven (with an excursion folded), the measurements the distances driven and
  the corridor's half width, and the tracker the true map.
- The real Freiburg 101 log (../shared/logs, or $TOPO_SLAM_LOGS; skipped when absent):
  record counts by a plain line count, the logged odometry where no scan re-anchors it,
  and the whole pipeline's outputs read back by the project's own readers.
"""

from __future__ import annotations

import gzip
import json
import math
import os
import warnings
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("scipy")
pytest.importorskip("skimage")
pytest.importorskip("yaml")

import topo_slam  # noqa: E402
from topo_slam import logs, maps  # noqa: E402
from topo_slam.robot import carmen, grid, measure, pipeline, route, track  # noqa: E402
from topo_slam.robot.recording import Recording, between, compose  # noqa: E402

LOGS = Path(
    os.environ.get("TOPO_SLAM_LOGS") or Path(__file__).resolve().parents[2] / "shared" / "logs"
)
FR101 = LOGS / "freiburg-101-corrected.log.gz"
needs_logs = pytest.mark.skipif(not FR101.exists(), reason=f"{LOGS} not present")


# --------------------------------------------------------------------------------------
# CARMEN files with a known raw odometry
# --------------------------------------------------------------------------------------


def _fmt(values) -> str:
    return " ".join(repr(float(v)) for v in values)


def carmen_text(raw, scans, corrections, ranges=None, *, params=(), rebase=True) -> str:
    """A corrected CARMEN log: raw odometry readings ``raw`` (n, 3); after the reading
    ``scans[k]`` a FLASER line with the corrected pose ``corrections[k]`` and, with
    ``rebase``, an ODOM line of timestamp 0 re-basing on it. The ODOM lines carry the raw
    increments applied to the last re-basing pose, as a corrected log does."""
    lines = ["# message formats defined: PARAM SYNC ODOM FLASER", "# PARAM param_name value"]
    lines += [f"PARAM {k} {v} nohost 0" for k, v in params]
    base_raw, base_logged = raw[0], raw[0]
    k = 0
    for i, p in enumerate(raw):
        logged = compose(base_logged, between(base_raw, p))
        lines.append(f"ODOM {_fmt(logged)} 0 0 0 {1.0 + i} host {1.0 + i}")
        while k < len(scans) and scans[k] == i:
            r = np.full(8, 3.5) if ranges is None else ranges[k]
            c = corrections[k]
            lines.append(f"FLASER {len(r)} {_fmt(r)} {_fmt(c)} {_fmt(c)} {1.0 + i} host {1.0 + i}")
            lines.append("NEFF 10")
            if rebase:
                lines.append(f"ODOM {_fmt(c)} 0 0 0 0 host 0")
                base_raw, base_logged = p, c
            k += 1
    return "\n".join(lines) + "\n"


def _walk(n, rng):
    inc = np.column_stack([rng.uniform(0.0, 0.3, n), rng.normal(0, 0.02, n), rng.normal(0, 0.1, n)])
    inc[0] = 0
    out = [np.array([2.0, -1.0, 0.3])]
    for d in inc[1:]:
        out.append(compose(out[-1], d))
    return np.array(out)


@pytest.mark.parametrize("gz", [False, True])
def test_carmen_raw_odometry_skips_the_corrections(tmp_path, gz):
    rng = np.random.default_rng(1)
    raw = _walk(40, rng)
    scans = np.array([3, 9, 10, 22, 39])
    corrections = compose(raw[scans], rng.normal(0, 0.4, (len(scans), 3)))
    text = carmen_text(raw, scans, corrections)
    path = tmp_path / ("drive.log.gz" if gz else "drive.log")
    path.write_bytes(gzip.compress(text.encode()) if gz else text.encode())
    rec = carmen.read_carmen(path)
    np.testing.assert_allclose(rec.odometry[:, :2], raw[:, :2], atol=1e-9)
    np.testing.assert_allclose(np.cos(rec.odometry[:, 2] - raw[:, 2]), 1.0, atol=1e-12)
    np.testing.assert_array_equal(rec.scan_odom, scans)
    np.testing.assert_allclose(rec.poses, corrections, atol=1e-12)
    steps = np.hypot(*np.diff(raw[:, :2], axis=0).T)
    assert rec.odometry_distance()[-1] == pytest.approx(steps.sum(), abs=1e-9)
    # The corrected trajectory at a scan's reading is that scan's pose.
    np.testing.assert_allclose(rec.trajectory()[scans], corrections, atol=1e-9)
    assert rec.source["rebasings"] == len(scans)
    assert rec.source["skipped"] == {"NEFF": len(scans)}
    # 8 beams over the front 180 degrees, counter-clockwise from -90.
    np.testing.assert_allclose(rec.angles, np.radians(-90 + 22.5 * np.arange(8)))


def test_carmen_without_rebasing_and_resolution_param(tmp_path):
    rng = np.random.default_rng(2)
    raw = _walk(12, rng)
    scans = np.array([4, 8])
    text = carmen_text(
        raw, scans, raw[scans], params=[("laser_front_laser_resolution", "0.5")], rebase=False
    )
    path = tmp_path / "plain.log"
    path.write_text(text)
    # 8 beams 0.5 degrees apart is no front laser's layout: read as given, with a warning.
    with pytest.warns(RuntimeWarning, match="spreads the 8 beams"):
        rec = carmen.read_carmen(path)
    np.testing.assert_allclose(rec.odometry[:, :2], raw[:, :2], atol=1e-9)
    np.testing.assert_allclose(rec.angles, np.radians(-90 + 0.5 * np.arange(8)))
    assert rec.source["rebasings"] == 0


def _robotlaser1(ranges, max_range: float, remissions=(7, 8)) -> str:
    """A ROBOTLASER1 line: 3 beams from -1.5 rad, 0.5 apart; laser pose (1, 2, 0.5), robot
    (odometry) pose (0.9, 1.9, 0.5), time 12.5."""
    return (
        f"ROBOTLASER1 0 -1.5 3.0 0.5 {max_range} 0.01 0 {len(ranges)} "
        + _fmt(ranges)
        + f" {len(remissions)} "
        + "".join(f"{e} " for e in remissions)
        + "1.0 2.0 0.5 0.9 1.9 0.5 0 0 0 0 0 12.5 host 12.5"
    )


def test_carmen_robotlaser1_and_no_odom(tmp_path):
    line = _robotlaser1([1.0, 2.0, 90.0], 50.0)
    path = tmp_path / "robot.log"
    path.write_text("# comment\n" + line + "\n" + line.replace("12.5", "13.5") + "\n")
    rec = carmen.read_carmen(path)
    np.testing.assert_allclose(rec.angles, [-1.5, -1.0, -0.5])
    np.testing.assert_allclose(rec.poses, [[1.0, 2.0, 0.5]] * 2)
    np.testing.assert_allclose(rec.odometry, [[0.9, 1.9, 0.5]] * 2)  # the lines' own
    assert rec.max_range == 50.0
    assert rec.valid().tolist() == [[True, True, False]] * 2
    assert rec.source["odometry"] == "ROBOTLASER1 odometry fields"


def _good_lines():
    return carmen_text(_walk(4, np.random.default_rng(3)), np.array([1, 3]), np.zeros((2, 3)))


@pytest.mark.parametrize(
    "bad, message",
    [
        ("ODOM 1 2 x 0 0 0 5 host 5", r":7: ODOM .* 'x' is not a number"),
        ("ODOM 1 2 3", r":7: ODOM needs at least 8 fields, got 4"),
        ("FLASER 3 1 2 3 0 0 0 0 0 0", r":7: FLASER with 3 beams needs at least 12 fields"),
        ("FLASER two 1 2", r":7: FLASER's beam count must be an integer, got 'two'"),
        ("FLASER 2 1 1 0 0 nan 0 0 0 9 h 9", r":7: FLASER pose, odometry and timestamp"),
        ("FLASER 2 1 1 0 0 0 0 0 0 9 h 9", r":7: FLASER has 2 beams, the first had 8"),
    ],
)
def test_carmen_bad_line_is_named(tmp_path, bad, message):
    lines = _good_lines().splitlines()
    lines.insert(6, bad)  # line 7
    path = tmp_path / "bad.log"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=message):
        carmen.read_carmen(path)


@pytest.mark.parametrize(
    "content, message",
    [
        (b"", "empty: no CARMEN record"),
        (b"# only a comment\n\n", "empty: no CARMEN record"),
        (b'{"type": "start", "version": 1}\n', "not a CARMEN laser log: no FLASER or ROBOTLASER1"),
        (b"ODOM 0 0 0 0 0 0 1 h 1\n", "not a CARMEN laser log"),
        (b"\x89PNG\r\n\x1a\n\x00\xff\xfe", "not a CARMEN log: not text"),
        (b"\x1f\x8b\x08\x00garbage", "damaged gzip data"),
    ],
)
def test_carmen_empty_or_foreign_file(tmp_path, content, message):
    path = tmp_path / "x.log"
    path.write_bytes(content)
    with pytest.raises(ValueError, match=message) as info:
        carmen.read_carmen(path)
    assert str(path) in str(info.value)
    assert info.value.__cause__ is None


def test_carmen_latin1_text_and_a_cut_off_last_line(tmp_path):
    text = _good_lines()
    want = carmen.read_carmen(_write(tmp_path / "good.log", text.encode()))
    # An older log's comment in Latin-1 (not UTF-8): the records are read all the same.
    latin = ("# recorded by Dirk H\u00e4hnel\n" + text).encode("latin-1")
    with pytest.raises(UnicodeDecodeError):
        latin.decode("utf-8")
    got = carmen.read_carmen(_write(tmp_path / "latin.log", latin))
    np.testing.assert_array_equal(got.poses, want.poses)
    np.testing.assert_array_equal(got.odometry, want.odometry)
    # A recording stopped while writing its last line: the line is dropped, with a warning.
    cut = text + "FLASER 8 3.5 3.5 3.5"
    with pytest.warns(RuntimeWarning, match=r":\d+: the last line is cut off"):
        got = carmen.read_carmen(_write(tmp_path / "cut.log", cut.encode()))
    np.testing.assert_array_equal(got.poses, want.poses)
    assert len(got) == len(want)
    # The same line ended by a newline is malformed, not cut off.
    with pytest.raises(ValueError, match="FLASER with 8 beams needs at least"):
        carmen.read_carmen(_write(tmp_path / "bad.log", (cut + "\n").encode()))


def test_carmen_robotlaser1_no_return_and_flaser_resolution(tmp_path):
    # A ROBOTLASER1 maximum of 81.9 m would count SICK's no-return readings (81.83 ..
    # 81.91 m) as returns: they stay no return.
    line = _robotlaser1([1.0, 81.83, 81.9], 81.9, remissions=())
    rec = carmen.read_carmen(_write(tmp_path / "rl.log", (line + "\n").encode()))
    assert rec.max_range == carmen.DEFAULT_MAX_RANGE
    assert rec.valid().tolist() == [[True, False, False]]
    # A front laser's resolution that does not spread its beams over 180 degrees is
    # warned about (the beams are read as given).
    text = _good_lines()  # 8 beams
    for res, warned in ((180 / 7, False), (180 / 8, False), (10.0, True)):
        path = _write(tmp_path / "res.log", f"PARAM laser_front_laser_resolution {res}\n{text}")
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            if warned:
                with pytest.warns(RuntimeWarning, match="spreads the 8 beams"):
                    carmen.read_carmen(path)
            else:
                carmen.read_carmen(path)


def _write(path: Path, content) -> Path:
    if isinstance(content, str):
        path.write_text(content)
    else:
        path.write_bytes(content)
    return path


def test_carmen_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError):
        carmen.read_carmen(tmp_path / "none.log")


@needs_logs
def test_real_log_counts_and_logged_odometry():
    rec = carmen.read_carmen(FR101)
    lines = [line.split() for line in gzip.open(FR101, "rt")]
    flaser = [t for t in lines if t and t[0] == "FLASER"]
    odom = [t for t in lines if t and t[0] == "ODOM"]
    moving = [t for t in odom if float(t[7]) != 0.0]
    assert len(rec) == len(flaser) == 292
    assert len(rec.odometry) == len(moving)
    assert rec.source["rebasings"] == len(odom) - len(moving)
    np.testing.assert_allclose(rec.poses, [[float(x) for x in t[362:365]] for t in flaser])
    assert rec.angles[1] - rec.angles[0] == pytest.approx(math.radians(0.5))  # PARAM
    assert rec.max_range == 80.99  # PARAM robot_front_laser_max
    # After a scan that is followed by a re-basing, the logged ODOM poses are the corrected
    # trajectory (that scan's pose moved on by the raw increments) up to the next scan.
    logged = np.array([[float(x) for x in t[1:4]] for t in moving])
    anchors = set(rec.scan_odom.tolist())
    follows = []
    rebased = False  # whether the last scan so far was re-based on
    for t in lines:
        if t and t[0] == "FLASER":
            rebased = False
        elif t and t[0] == "ODOM":
            if float(t[7]) == 0.0:
                rebased = True
            else:
                follows.append(rebased and len(follows) not in anchors)
    follows = np.array(follows)
    assert follows.sum() > 3000
    np.testing.assert_allclose(rec.trajectory()[follows, :2], logged[follows, :2], atol=1e-9)


# --------------------------------------------------------------------------------------
# A T-shaped corridor, a known drive, a simulated laser
# --------------------------------------------------------------------------------------

# Corridors 2 m wide: west-east along y = 0 (x 0..12), north from the middle (x = 6, y 1..7).
WALLS = np.array(
    [
        [0, -1, 12, -1],
        [0, -1, 0, 1],
        [12, -1, 12, 1],
        [0, 1, 5, 1],
        [7, 1, 12, 1],
        [5, 1, 5, 7],
        [7, 1, 7, 7],
        [5, 7, 7, 7],
    ],
    dtype=np.float64,
)
WEST, JUNCTION, EAST, NORTH = (1.0, 0.0), (6.0, 0.0), (11.0, 0.0), (6.0, 6.0)


def _cast(pose, angles):
    """Exact ranges from ``pose`` to the walls."""
    d = np.stack([np.cos(pose[2] + angles), np.sin(pose[2] + angles)], -1)
    a, b = WALLS[:, :2], WALLS[:, 2:] - WALLS[:, :2]
    o = pose[:2]
    den = d[:, None, 0] * b[None, :, 1] - d[:, None, 1] * b[None, :, 0]
    rel = a[None] - o
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (rel[..., 0] * b[None, :, 1] - rel[..., 1] * b[None, :, 0]) / den
        u = (rel[..., 0] * d[:, None, 1] - rel[..., 1] * d[:, None, 0]) / den
    hit = (np.abs(den) > 1e-12) & (t > 0) & (u >= 0) & (u <= 1)
    return np.where(hit, t, np.inf).min(axis=1)


def _wall_distance(point) -> float:
    a, b = WALLS[:, :2], WALLS[:, 2:] - WALLS[:, :2]
    t = np.clip(((point - a) * b).sum(1) / (b * b).sum(1), 0, 1)
    return float(np.hypot(*(a + t[:, None] * b - point).T).min())


def _drive(waypoints, step=0.05):
    """Poses along straight legs (heading along the leg), turning on the spot between."""
    poses = []
    for p, q in zip(waypoints[:-1], waypoints[1:]):
        p, q = np.asarray(p, float), np.asarray(q, float)
        heading = math.atan2(q[1] - p[1], q[0] - p[0])
        if poses:
            h0 = poses[-1][2]
            turn = (heading - h0 + math.pi) % (2 * math.pi) - math.pi
            for f in np.linspace(0, 1, 12)[1:]:
                poses.append([p[0], p[1], h0 + f * turn])
        n = int(round(np.hypot(*(q - p)) / step))
        for f in np.arange(n) / n:
            poses.append([*(p + f * (q - p)), heading])
    poses.append([*waypoints[-1], poses[-1][2]])
    return np.array(poses)


def t_recording(waypoints) -> Recording:
    """The drive as a recording: a scan every 4th reading, 181 beams over 180 degrees; the
    odometry frame a rigid motion away from the map frame."""
    truth = _drive(waypoints)
    frame = np.array([-3.0, 4.0, 1.1])
    odometry = compose(frame, truth)
    scan_odom = np.arange(0, len(truth), 4)
    angles = np.radians(np.linspace(-90, 90, 181))
    ranges = np.array([_cast(truth[i], angles) for i in scan_odom])
    return Recording(
        odom_times=np.arange(len(truth)) * 0.1,
        odometry=odometry,
        scan_times=scan_odom * 0.1,
        poses=truth[scan_odom],
        scan_odom=scan_odom,
        ranges=np.where(np.isfinite(ranges), ranges, 81.9),
        angles=angles,
        max_range=80.0,
        source={"format": "synthetic"},
    )


# West dead end, east, back to the junction, 2 m up the north corridor and back (an
# excursion), north to its end, back, west.
DRIVE = [
    (0.6, 0.0),
    (11.4, 0.0),
    (6.0, 0.0),
    (6.0, 2.5),
    (6.0, 0.0),
    (6.0, 6.6),
    (6.0, 0.0),
    (0.6, 0.0),
]


@pytest.fixture(scope="module")
def t_world(tmp_path_factory):
    rec = t_recording(DRIVE)
    out = tmp_path_factory.mktemp("t")
    lo = grid.build_grid(rec, resolution=0.1)
    path = grid.write_map(out / "t.yaml", lo)
    return rec, lo, path, maps.build_gvg(path)


def _vertex_at(gvg, point, tol=1.2):
    d = np.hypot(*(gvg.positions - np.asarray(point)).T)
    assert d.min() < tol, f"no vertex within {tol} m of {point}"
    return int(np.argmin(d))


def test_grid_shows_the_walls(t_world):
    rec, lo, path, _ = t_world
    occ = maps.read_map_yaml(path)  # the files, as map_server (and topo-slam gvg) reads them
    assert occ.resolution == 0.1
    np.testing.assert_array_equal(occ.occupancy, lo.occupancy_grid().occupancy)

    def cell(x, y):
        rows, cols = occ.shape
        c = int((x - occ.origin[0]) / occ.resolution)
        r = rows - 1 - int((y - occ.origin[1]) / occ.resolution)
        return occ.occupancy[r, c]

    for x in (2.0, 4.0, 9.0):  # the long walls
        assert cell(x, -1.0) == 100 and cell(x, 1.0) == 100
    for y in (2.0, 4.0):
        assert cell(5.0, y) == 100 and cell(7.0, y) == 100
    for x, y in ((2.0, 0.0), (9.0, 0.5), (6.0, 3.0), (6.0, 0.0)):  # inside: free
        assert cell(x, y) == 0
    assert cell(3.0, 4.0) == -1  # behind the walls: never seen
    # Free cells beyond unknown_beyond from the trajectory are unknown.
    far = grid.build_grid(rec, resolution=0.1, unknown_beyond=0.3).occupancy_grid()
    assert (far.free.sum() < 0.5 * occ.free.sum()) and far.free.sum() > 0


def test_grid_rejects_bad_parameters(t_world):
    rec = t_world[0]
    with pytest.raises(ValueError, match="resolution"):
        grid.build_grid(rec, resolution=0.0)
    with pytest.raises(TypeError, match="unknown parameters"):
        grid.build_grid(rec, resoluton=0.1)
    with pytest.raises(ValueError, match="p_hit"):
        grid.build_grid(rec, p_hit=0.4)


def test_gvg_of_the_grid_is_the_t(t_world):
    gvg = t_world[3]
    st = gvg.stats()
    assert st["vertices"] == 4 and st["edges"] == 3
    j = _vertex_at(gvg, JUNCTION)
    assert gvg.world.degree(j) == 3
    ends = {_vertex_at(gvg, p, tol=1.5) for p in (WEST, EAST, NORTH)}
    assert len(ends) == 3 and all(gvg.world.degree(v) == 1 for v in ends)


def test_route_follows_the_drive_and_folds_the_excursion(t_world):
    rec, _, _, gvg = t_world
    r = route.match_route(gvg, rec.trajectory())
    w, j, e, n = (_vertex_at(gvg, p, tol=1.5) for p in (WEST, JUNCTION, EAST, NORTH))
    assert [v.vertex for v in r.visits] == [w, j, e, j, n, j, w]
    st = r.stats()
    assert st["excursions"] == 1 and st["places"] == 4 and st["steps"] == 6
    assert r.visits[3].excursions == 1  # at the junction, between east and north
    # Slots: arriving at the junction from the west, east is the next slot counter-clockwise
    # away... the slots the route records are the world's, so the walk follows the rotation.
    world = gvg.world
    for k, (here, there) in enumerate(zip(r.visits[:-1], r.visits[1:])):
        assert world.rotation[here.vertex][r.departures[k]] == (there.vertex, there.slot)


def test_measurements_from_the_sensors(t_world):
    rec, _, _, gvg = t_world
    r = route.match_route(gvg, rec.trajectory())
    log = measure.measurement_log(rec, gvg, r)
    assert len(log) == 6 and log.has_truth
    th = logs.true_hypothesis(log)  # the ground truth is consistent
    assert th.num_vertices == 4 and th.num_edges == 3
    # Dead end -> junction and back: the distance driven between the closest approaches.
    driven = rec.odometry_distance()
    lengths = log.edge_measurements[:, 0]
    for k, (here, there) in enumerate(zip(r.visits[:-1], r.visits[1:])):
        a, b = r.readings[here.depart], r.readings[there.arrive]
        assert lengths[k] == pytest.approx(driven[b] - driven[a])
    # Driving straight between places: within 0.35 m of the straight-line distance.
    pos = gvg.positions
    for k, (here, there) in enumerate(zip(r.visits[:-1], r.visits[1:])):
        straight = np.hypot(*(pos[there.vertex] - pos[here.vertex]))
        assert abs(lengths[k] - straight) < 0.35, (k, lengths[k], straight)
    # The excursion's 5 m are not in the corridor east -> junction -> north.
    assert lengths[2] < 6.0 and lengths[3] < 6.5
    # Clearance: the laser's view of the distance from the place to the nearest wall.
    z_v = np.concatenate([log.initial_vertex_measurement, log.vertex_measurements[:, 0]])
    exact = [_wall_distance(pos[v.vertex]) for v in r.visits]
    np.testing.assert_allclose(z_v, exact, atol=0.06)
    assert 0.8 < min(exact) and max(exact) < 1.1  # 2 m corridors
    assert log.us.tolist() == [
        (r.departures[k] - r.visits[k].slot) % gvg.world.degree(r.visits[k].vertex)
        for k in range(6)
    ]


def test_a_place_passed_in_few_scans_gets_the_least_scans(t_world):
    rec = t_world[0]
    # A visit span with no scan (two places reached at one reading) and one with a single
    # scan: both widened to the 5 scans nearest in time, not one position's view.
    for lo in (int(rec.scan_odom[10]) + 1, int(rec.scan_odom[10])):
        got = measure._visit_scans(rec, lo, lo, rec.poses[10, :2], 2.0, 5)
        assert got.tolist() == [8, 9, 10, 11, 12]
    # A span with enough scans keeps its own.
    lo, hi = int(rec.scan_odom[10]), int(rec.scan_odom[16])
    got = measure._visit_scans(rec, lo, hi, rec.poses[13, :2], 2.0, 5)
    assert set(got.tolist()) <= set(range(10, 17)) and len(got) >= 5


def test_noise_estimate_by_hand():
    # Two places and one corridor driven four times: innovations by hand.
    world_log = logs.MeasurementLog(
        initial_degree=1,
        initial_vertex_measurement=[1.0],
        us=[0, 0, 0, 0],
        degrees=[1, 1, 1, 1],
        edge_measurements=[[5.0], [5.2], [4.9], [9.0]],
        vertex_measurements=[[2.0], [1.1], [2.0], [0.9]],
        true_vertices=[0, 1, 0, 1, 0],
        true_slots=[0, 0, 0, 0, 0],
    )
    from topo_slam.simulation import World

    world = World([[(1, 0)], [(0, 0)]], [[5.0]], [[1.0], [2.0]])
    n = measure.estimate_noise(world_log, world)
    e = n["edge"]
    innov = [
        (5.2 - 5.0) / math.sqrt(2),
        (4.9 - 5.1) / math.sqrt(1.5),
        (9.0 - 15.1 / 3) / math.sqrt(4 / 3),
    ]
    assert e["revisits"] == 3 and e["readings"] == 4 and e["elements"] == 1
    assert e["sd"] == pytest.approx(math.sqrt(np.mean(np.square(innov))))
    assert e["robust_sd"] == pytest.approx(1.4826 * np.median(np.abs(innov)))
    assert e["outlier_rate"] == pytest.approx(1 / 3)  # the 9.0
    assert e["bias_vs_map"] == pytest.approx((0.0 + 0.2 - 0.1 + 4.0) / 4)
    v = n["vertex"]  # place 0 read 1.0, 1.1, 0.9; place 1 read 2.0, 2.0
    assert v["revisits"] == 3 and v["readings"] == 5 and v["elements"] == 2


def test_fit_mixture_recovers_a_contaminated_normal():
    rng = np.random.default_rng(5)
    n, sd, w = 4000, 0.3, 0.1
    wide = rng.random(n) < w
    x = rng.normal(0.0, np.where(wide, measure.OUTLIER_SCALE * sd, sd))
    got_sd, got_w = measure.fit_mixture(x)
    # Maximum likelihood on 4000 draws: a few per cent (measured 0.3 % and 0.004 when
    # written).
    assert got_sd == pytest.approx(sd, rel=0.05) and got_w == pytest.approx(w, abs=0.02)
    # Without outliers the weight goes to 0 and the sd to the root mean square.
    clean = rng.normal(0.0, sd, n)
    got_sd, got_w = measure.fit_mixture(clean)
    assert got_w < 0.01 and got_sd == pytest.approx(np.sqrt(np.mean(clean**2)), rel=0.01)
    assert measure.fit_mixture([0.3, -0.4]) == (pytest.approx(math.sqrt(0.125)), 0.0)
    assert measure.fit_mixture([]) == (None, None)


def test_recommend_turns_the_outlier_mixture_on():
    def noise(revisits, weight, sd, widest):
        return {
            "revisits": revisits,
            "mixture_weight": weight,
            "mixture_sd": sd,
            "max_abs_innovation": widest,
        }

    # Mixture weights 0.03 over 100 corridor revisits and 0.2 over 50 place revisits: 13 / 150.
    # The widest innovation, 30 sd, passes the gate 25 s^2 from s = 30 / 5 = 6 up: 10 stays.
    got = pipeline.recommend(
        {"edge": noise(100, 0.03, 0.5, 15.0), "vertex": noise(50, 0.2, 0.1, 1.0)}, False
    )
    assert got["outlier_rate"] == round(13 / 150, 4) and got["outlier_scale"] == 10.0
    assert got["edge_noise"] == 0.25 and got["gate"] == 25.0
    # 80 sd needs s >= 16; a rate of 0 is clipped up to 0.01, and 0.5 down to 0.2.
    wide = pipeline.recommend(
        {"edge": noise(10, 0.0, 0.5, 40.0), "vertex": noise(0, None, None, None)}, True
    )
    assert (wide["outlier_rate"], wide["outlier_scale"]) == (0.01, 16.0)
    many = pipeline.recommend(
        {"edge": noise(10, 0.5, 1.0, 2.0), "vertex": noise(10, 0.5, 1.0, 2.0)}, True
    )
    assert many["outlier_rate"] == 0.2
    topo_slam.TopoSlam(1, [1.0], **wide)  # the engine takes them
    assert "odometry_drift" not in got  # no geometry estimates given


def test_recommend_takes_the_fitted_drift_not_the_junction_sd():
    noise = {"revisits": 10, "mixture_weight": 0.0, "mixture_sd": 0.5, "max_abs_innovation": 1.0}
    kinds = {"edge": noise, "vertex": noise}
    fitted = {"odometry_drift": (0.09, 0.2), "junction_sd": 0.35}
    got = pipeline.recommend(kinds, False, fitted)
    assert got["odometry_drift"] == [0.09, 0.2] and "junction_sd" not in got
    assert {k: v for k, v in got.items() if k != "odometry_drift"} == pipeline.recommend(
        kinds, False
    )
    none = {"odometry_drift": None, "junction_sd": None}  # too few revisits to fit
    assert "odometry_drift" not in pipeline.recommend(kinds, False, none)
    start = dict(initial_odometry=[0.0, 0.0, 0.0], initial_distance=0.0)
    slam = topo_slam.TopoSlam(1, [1.0], **got, **start)  # the engine takes it
    assert slam.odometry_drift == (0.09, 0.2)


def test_tracker_finds_the_true_map_of_the_t(t_world):
    rec, _, _, gvg = t_world
    log = measure.measurement_log(rec, gvg, route.match_route(gvg, rec.trajectory()))
    res = track.track_truth(log, edge_noise=0.1, vertex_noise=0.01)
    assert res["survived"] and res["is_true"] and res["rank"] == 1 and res["lost_at"] is None
    assert res["steps"] == 6 and res["stopped"] is None


# --------------------------------------------------------------------------------------
# The pipeline on a real log
# --------------------------------------------------------------------------------------


@needs_logs
def test_pipeline_on_freiburg_101(tmp_path):
    summary = pipeline.process_log(FR101, tmp_path, progress=False, grid={"resolution": 0.1})
    name = "freiburg-101-corrected"
    assert summary["name"] == name and summary["scans"] == 292
    for key in ("map", "world", "log", "figure"):
        assert Path(summary["files"][key]).is_file()
    assert json.loads((tmp_path / f"{name}.summary.json").read_text()) == summary
    # The GVG extraction, run again on the map files as written, gives the world file.
    world = maps.load_world(tmp_path / f"{name}.world.json").world
    assert maps.build_gvg(tmp_path / f"{name}.yaml").world == world
    log = logs.read_log(tmp_path / f"{name}.jsonl")
    assert len(log) == summary["route"]["steps"] > 20
    tv = log.true_vertices
    assert log.initial_degree == world.degree(int(tv[0]))
    assert log.degrees.tolist() == [world.degree(int(v)) for v in tv[1:]]
    for k in range(len(log)):  # every step follows the world's rotation
        v, a = int(tv[k]), int(log.true_slots[k])
        beta = (a + int(log.us[k])) % world.degree(v)
        assert world.rotation[v][beta] == (int(tv[k + 1]), int(log.true_slots[k + 1]))
    logs.true_hypothesis(log)
    meta = log.meta
    edge = meta["noise"]["edge"]
    assert meta["edge_noise"] == meta["tracker"]["edge_noise"] == edge["mixture_sd"] ** 2
    # The mixture's inlier sd lies between the robust and the root-mean-square spreads.
    assert edge["robust_sd"] * 0.8 < edge["mixture_sd"] <= edge["sd"] * (1 + 1e-6)
    assert meta["route"]["places"] == summary["route"]["places"] == len(set(tv.tolist()))
    assert meta["tracker"]["allow_self_loops"] in (True, False)
    # Corridors are disjoint stretches of the drive: their lengths add up to less than it.
    assert np.all(log.edge_measurements >= 0) and np.all(log.vertex_measurements > 0)
    assert log.edge_measurements.sum() < summary["distance_m"]
    assert summary["distance_m"] == pytest.approx(
        carmen.read_carmen(FR101).odometry_distance()[-1], abs=1e-3
    )


@pytest.mark.parametrize("name", ["intel", "freiburg-079", "freiburg-101"])
def test_the_true_map_survives_on_every_real_log(tmp_path, name):
    """Issue 14's goal on data nobody here made: through `process_log` and the tracker
    options its meta recommends, the true map (the route's, from the log's corrected
    poses) is a leaf after every step, and on Intel the most probable at the end."""
    path = LOGS / f"{name}-corrected.log.gz"
    if not path.exists():
        pytest.skip(f"{path} not present")
    pipeline.process_log(path, tmp_path, progress=False, figure=False)
    log = logs.read_log(tmp_path / f"{name}-corrected.jsonl")
    assert "odometry_drift" in log.meta["tracker"]
    res = track.track_truth(log, **log.meta["tracker"])
    assert res["stopped"] is None and res["steps"] == len(log)
    assert res["survived"] and res["lost_at"] is None
    if name == "intel":
        assert res["is_true"]


@needs_logs
def test_a_drive_that_reaches_one_place_is_refused_clearly(tmp_path):
    # Freiburg 101's first 10 scans: the route reaches its first place and no other.
    lines, scans = [], 0
    for line in gzip.open(FR101, "rt"):
        scans += line.startswith("FLASER")
        if scans > 10:
            break
        lines.append(line)
    path = _write(tmp_path / "short.log", "".join(lines))
    with pytest.raises(ValueError, match=r"short.log: the robot reaches one place of the graph"):
        pipeline.process_log(path, tmp_path / "out", progress=False, figure=False)
