"""Measurement logs with odometry and junction angles (docs/log-format.md) and
``topo-slam simulate --drift`` (docs/model.md 8.10, 8.11)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from topo_slam.cli import main
from topo_slam.gvg.extract import GvgMap
from topo_slam.io import logs
from topo_slam.io.world_file import save_world
from topo_slam.simulation import (
    default_placed_world,
    junction_angles_at,
    make_walk,
    office_world,
    voronoi_world,
)

GEOMETRY = ("odometry", "distance", "junction_angles")


def same_bits(a, b) -> bool:
    if a != b:
        return False
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray) and (x.dtype != y.dtype or x.tobytes() != y.tobytes()):
            return False
    return True


def sensed_log(steps, seed, drift=0.05, junction_sd=0.05, placed=None):
    placed = default_placed_world() if placed is None else placed
    walk = make_walk(
        placed, steps, np.random.default_rng(seed), drift=drift, junction_sd=junction_sd
    )
    return logs.from_walk(walk, {"seed": seed}), walk


@pytest.mark.parametrize(
    "steps, drift, junction_sd",
    [(0, 0.02, 0.05), (1, 0.1, None), (25, None, 0.05), (40, 0.02, 0.05)],
)
@pytest.mark.parametrize("suffix", [".jsonl", ".npz"])
def test_round_trip_bit_for_bit(tmp_path, steps, drift, junction_sd, suffix):
    placed = voronoi_world(1, 20)
    log, walk = sensed_log(steps, 3, drift, junction_sd, placed)
    path = tmp_path / f"log{suffix}"
    logs.write_log(path, log)
    back = logs.read_log(path)
    assert same_bits(back, log)
    assert back.to_walk() == walk
    assert (back.odometry is None) == (drift is None)
    assert (back.junction_angles is None) == (junction_sd is None)


def test_logs_without_them_are_written_as_before(tmp_path):
    log, walk = sensed_log(20, 1)
    plain = dataclasses.replace(log, odometry=None, distance=None, junction_angles=None)
    logs.write_log(tmp_path / "a.jsonl", plain)
    logs.write_log(tmp_path / "a.npz", plain)
    for line in (tmp_path / "a.jsonl").read_text().splitlines():
        assert not set(json.loads(line)) & set(GEOMETRY)
    with np.load(tmp_path / "a.npz") as z:
        assert not set(z.files) & set(GEOMETRY)
    back = logs.read_log(tmp_path / "a.jsonl")
    assert back.odometry is None and back.distance is None and back.junction_angles is None
    # And with them, the records carry them per time, the start record first.
    logs.write_log(tmp_path / "b.jsonl", log)
    records = [json.loads(line) for line in (tmp_path / "b.jsonl").read_text().splitlines()]
    for k, rec in enumerate(records):
        assert rec["odometry"] == walk.odometry[k].tolist()
        assert rec["distance"] == walk.distance[k]
        assert rec["junction_angles"] == junction_angles_at(walk, k).tolist()


def write_lines(path, records):
    path.write_text("".join(json.dumps(r) + "\n" for r in records))


BAD_LINES = [
    (lambda r: r[2].pop("odometry"), 3, "has 'distance' but no 'odometry'"),
    (lambda r: [r[2].pop("odometry"), r[2].pop("distance")], 3, "lacks 'odometry', but the start"),
    (lambda r: [r[0].pop("odometry"), r[0].pop("distance")], 2, "has 'odometry', but the start"),
    (lambda r: r[1].pop("junction_angles"), 2, "lacks 'junction_angles'"),
    (lambda r: r[1].update(odometry=[1.0, 2.0]), 2, "must be a pose"),
    (lambda r: r[1].update(odometry=[1.0, True, 2.0]), 2, "'odometry'\\[1\\] must be a number"),
    (lambda r: r[2].update(distance=r[1]["distance"]), 3, "'distance' must increase strictly"),
    (lambda r: r[1].update(distance="3"), 2, "'distance' must be a number"),
    (lambda r: r[1].update(junction_angles=[1.0]), 2, "but the place has degree"),
    (lambda r: r[1]["junction_angles"].__setitem__(0, 9.0), 2, "sum to"),
]


@pytest.mark.parametrize("change, lineno, fragment", BAD_LINES)
def test_bad_jsonl_geometry_names_its_line(tmp_path, change, lineno, fragment):
    log, _ = sensed_log(5, 1)  # arrives at a junction of degree 3 first
    logs.write_log(tmp_path / "good.jsonl", log)
    records = [json.loads(line) for line in (tmp_path / "good.jsonl").read_text().splitlines()]
    assert len(records[1]["junction_angles"]) > 1  # line 2 is a junction (the sum test)
    change(records)
    write_lines(tmp_path / "bad.jsonl", records)
    with pytest.raises(ValueError, match=f":{lineno}: .*{fragment}"):
        logs.read_log(tmp_path / "bad.jsonl")


NPZ_CHANGES = [
    (lambda a: a.pop("distance"), "arrays 'odometry' and 'distance' must be present together"),
    (lambda a: a.update(odometry=a["odometry"][:, :2]), "array 'odometry': must have shape"),
    (lambda a: a.update(distance=a["distance"] * 0), "array 'distance': must increase strictly"),
    (lambda a: a.update(junction_angles=a["junction_angles"] + 1), "'junction_angles': of time 0"),
    (lambda a: a.update(distance=a["distance"] > 0), "array 'distance' must hold real numbers"),
]


@pytest.mark.parametrize("change, fragment", NPZ_CHANGES)
def test_bad_npz_geometry_names_the_array(tmp_path, change, fragment):
    log, _ = sensed_log(6, 2)
    logs.write_log(tmp_path / "good.npz", log)
    with np.load(tmp_path / "good.npz") as z:
        arrays = {name: z[name] for name in z.files}
    change(arrays)
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(ValueError, match=fragment):
        logs.read_log(tmp_path / "bad.npz")


# --------------------------------------------------------------------------------------
# topo-slam simulate --drift / --junction-sd
# --------------------------------------------------------------------------------------


def test_simulate_with_drift_and_junction_angles(tmp_path, capsys):
    out = tmp_path / "drive.jsonl"
    argv = ["simulate", "--steps", "30", "--seed", "4", "--drift", "0.02", "--junction-sd", "0.05"]
    assert main([*argv, "--out", str(out)]) == 0
    assert "odometry with drift 0.02 (heading 0.005), junction angles" in capsys.readouterr().out
    log = logs.read_log(out)
    assert log.meta["odometry_drift"] == [0.02, 0.005] and log.meta["junction_sd"] == 0.05
    placed = default_placed_world()
    walk = make_walk(
        placed,
        30,
        np.random.default_rng(4),
        policy="no_reversal",
        drift=0.02,
        junction_sd=0.05,
    )
    assert log.to_walk() == walk
    # Without the flags the log is the plain one, with the same walk.
    plain = tmp_path / "plain.jsonl"
    assert main(["simulate", "--steps", "30", "--seed", "4", "--out", str(plain)]) == 0
    plain_log = logs.read_log(plain)
    assert plain_log.odometry is None and "odometry_drift" not in plain_log.meta
    assert np.array_equal(plain_log.us, log.us)
    assert np.array_equal(plain_log.edge_measurements, log.edge_measurements)
    # A tracker without the options reads and tracks it as any log.
    assert main(["run", str(out), "--out", str(tmp_path / "run"), "--no-progress"]) == 0


def test_simulate_a_world_file_with_and_without_its_drawing(tmp_path, capsys):
    placed = office_world(3)
    drawn = save_world(
        tmp_path / "drawn.json",
        GvgMap(world=placed.world, positions=placed.positions, polylines=placed.polylines),
    )
    out = tmp_path / "w.npz"
    assert main(["simulate", "--world", str(drawn), "--drift", "0.1", "--out", str(out)]) == 0
    log = logs.read_log(out)
    assert log.odometry.shape == (201, 3) and log.meta["odometry_drift"] == [0.1, 0.025]
    bare = save_world(tmp_path / "bare.json", placed.world)
    capsys.readouterr()
    assert main(["simulate", "--world", str(bare), "--drift", "0.1", "--out", str(out)]) == 1
    assert "geometry must have positions and polylines" in capsys.readouterr().err
    assert main(["simulate", "--world", str(bare), "--out", str(out)]) == 0  # no drift: fine


@pytest.mark.parametrize(
    "argv",
    [
        ["--drift", "-0.1"],
        ["--drift", "nan"],
        ["--junction-sd", "x"],
        ["--heading-drift", "-1", "--drift", "0.1"],
    ],
)
def test_simulate_refuses_bad_sensor_flags(tmp_path, argv):
    with pytest.raises(SystemExit) as info:
        main(["simulate", *argv, "--out", str(tmp_path / "x.jsonl")])
    assert info.value.code == 2


def test_heading_drift_without_drift_is_an_error(tmp_path, capsys):
    argv = ["simulate", "--heading-drift", "0.1", "--out", str(tmp_path / "x.jsonl")]
    assert main(argv) == 1
    assert "heading_drift needs drift" in capsys.readouterr().err


def test_run_tracks_a_logs_odometry_and_junction_angles(tmp_path, capsys):
    """``topo-slam run --odometry-drift T,H --layout-radius R --junction-shape SD`` feeds
    the log's odometry, distances and junction angles to the tracker: its best map is the
    one ``TopoSlam`` driven by hand gives."""
    import topo_slam

    log, _ = sensed_log(20, 3, drift=0.05, junction_sd=0.05)
    path = tmp_path / "drive.jsonl"
    logs.write_log(path, log)
    out = tmp_path / "run"
    flags = ["--odometry-drift", "0.05,0.0125", "--layout-radius", "1", "--junction-shape", "0.05"]
    argv = ["run", str(path), "--out", str(out), "--no-progress", *flags]
    assert main([*argv, "--edge-noise", "0.01", "--vertex-noise", "0.01"]) == 0
    best = json.loads((out / "best_map.json").read_text())
    assert best["tracker"]["odometry_drift"] == [0.05, 0.0125]
    assert best["tracker"]["junction_sd"] == 0.05 and best["complete"]
    slam = topo_slam.TopoSlam(
        log.initial_degree,
        log.initial_vertex_measurement,
        edge_noise=0.01,
        vertex_noise=0.01,
        odometry_drift=(0.05, 0.0125),
        layout_radius=1.0,
        junction_sd=0.05,
        initial_odometry=log.odometry[0],
        initial_distance=log.distance[0],
        initial_junction_angles=junction_angles_at(log, 0),
    )
    slam.run(
        log.us,
        log.degrees,
        log.edge_measurements,
        log.vertex_measurements,
        odometry=log.odometry[1:],
        distance=log.distance[1:],
        junction_angles=log.junction_angles[log.initial_degree :],
    )
    assert best["log_posterior"] == pytest.approx(slam.best().log_posterior, abs=1e-12)
    assert best["leaves"] == len(slam)


@pytest.mark.parametrize(
    "flags, field",
    [
        (["--odometry-drift", "0.05,0.01"], "'odometry' and 'distance'"),
        (["--junction-shape", "0.05"], "'junction_angles'"),
    ],
)
def test_run_says_in_one_line_which_field_an_option_needs(tmp_path, capsys, flags, field):
    log, _ = sensed_log(5, 3)
    plain = dataclasses.replace(log, odometry=None, distance=None, junction_angles=None)
    path = tmp_path / "plain.jsonl"
    logs.write_log(path, plain)
    argv = ["run", str(path), "--out", str(tmp_path / "o"), "--no-progress", *flags]
    assert main(argv) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"needs the log's {field}" in err, err
