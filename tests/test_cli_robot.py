"""``topo-slam carmen`` (alias ``robot``) and ``topo-slam run`` on its measurement logs.

Independent sources of truth: the real Freiburg 101 log read by a plain line count (its
FLASER records), the files written read back by the project's readers,
``topo_slam.robot.track.track_truth`` (its own step loop and truth check) for what ``run``
must report with the log's recommended options and with flags over them, and ROS bags
written here with the rosbags library.
"""

from __future__ import annotations

import contextlib
import dataclasses
import gzip
import io
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("scipy")
pytest.importorskip("skimage")
pytest.importorskip("yaml")

from topo_slam import logs, maps  # noqa: E402
from topo_slam.cli import build_parser, main  # noqa: E402
from topo_slam.cli.common import given_tracker_flags, tracker_options  # noqa: E402
from topo_slam.options import DEFAULTS, OPTIONS  # noqa: E402
from topo_slam.robot import carmen  # noqa: E402
from topo_slam.robot.track import track_truth  # noqa: E402

LOGS = Path(
    os.environ.get("TOPO_SLAM_LOGS") or Path(__file__).resolve().parents[2] / "shared" / "logs"
)
FR101 = LOGS / "freiburg-101-corrected.log.gz"
NAME = "freiburg-101-corrected"
needs_logs = pytest.mark.skipif(
    not FR101.exists(), reason=f"{LOGS} not present (set TOPO_SLAM_LOGS)"
)


def cli(*argv) -> tuple[int, str]:
    """``main(argv)`` with stdout captured."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = main([str(a) for a in argv])
    return code, out.getvalue()


def one_line(capsys) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


def line(out: str, start: str) -> str:
    (found,) = [x for x in out.splitlines() if x.startswith(start)]
    return found


# --------------------------------------------------------------------------------------
# The tracker flags over a log's options (cli.common)
# --------------------------------------------------------------------------------------


def test_flags_given_override_defaults_even_at_the_tables_value():
    parse = build_parser().parse_args
    recommended = {"gate": 25.0, "posterior_threshold": 1e-9, "allow_self_loops": True}
    recommended["edge_prior"] = [1.0, 0.5]  # an option without a flag: taken as it is
    args = parse(["run", "x.jsonl", "--out", "o", "--gate", "16", "--no-self-loops"])
    assert given_tracker_flags(args) == {"gate", "allow_self_loops"}
    got = tracker_options(args, recommended)
    assert got["gate"] == 16.0 and got["allow_self_loops"] is False
    assert got["posterior_threshold"] == 1e-9 and got["edge_prior"] == [1.0, 0.5]
    others = {o.keyword for o in OPTIONS if o.flag} - {"gate", "allow_self_loops"}
    assert {k: got[k] for k in others - set(recommended)} == {
        k: DEFAULTS[k] for k in others - set(recommended)
    }
    # Without a log's options, the flags read as they always have: the table's defaults.
    plain = parse(["run", "x.jsonl", "--out", "o"])
    assert given_tracker_flags(plain) == frozenset()
    assert tracker_options(plain) == {o.keyword: o.default for o in OPTIONS if o.flag}
    assert tracker_options(parse(["demo", "--self-loops"]))["allow_self_loops"] is True


# --------------------------------------------------------------------------------------
# topo-slam carmen on the real Freiburg 101 log, then topo-slam run on its output
# --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def fr101(tmp_path_factory):
    if not FR101.exists():
        pytest.skip(f"{LOGS} not present (set TOPO_SLAM_LOGS)")
    out = tmp_path_factory.mktemp("fr101")
    code, text = cli("carmen", FR101, "--out", out, "--no-progress")
    assert code == 0
    return out, text


@needs_logs
def test_carmen_writes_the_files_and_prints_the_summary(fr101):
    out, text = fr101
    summary = json.loads((out / f"{NAME}.summary.json").read_text())
    with gzip.open(FR101, "rt") as f:
        flaser = sum(1 for row in f if row.startswith("FLASER "))
    assert summary["scans"] == flaser == 292
    assert line(text, "log: ").startswith(f"log: {FR101}: CARMEN, {flaser} FLASER scans,")
    world = maps.load_world(out / f"{NAME}.world.json").world
    assert maps.build_gvg(out / f"{NAME}.yaml").world == world  # the map as written
    assert line(text, "gvg: ") == (
        f"gvg: {world.num_vertices} places, {world.num_edges} corridors,"
        f" {summary['gvg']['loops']} loops -> {out / f'{NAME}.world.json'}"
    )
    log = logs.read_log(out / f"{NAME}.jsonl")
    st = summary["route"]
    assert len(log) == st["steps"] and log.has_truth
    assert st["places"] == len(set(log.true_vertices.tolist()))
    assert line(text, "route: ") == (
        f"route: {st['places']} places visited, {len(log)} steps, {st['revisits']} revisits,"
        f" {st['excursions']} excursions folded"
    )
    tracker = log.meta["tracker"]
    assert tracker == summary["tracker"]
    assert line(text, "recommended: ").startswith(
        f"recommended: edge_noise {tracker['edge_noise']:.4g}, vertex_noise"
        f" {tracker['vertex_noise']:.4g}, gate 25,"
    )
    assert (out / f"{NAME}.route.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert text.splitlines()[-1] == f"next: topo-slam run {out / f'{NAME}.jsonl'} --out RESULTS"


@needs_logs
def test_run_tracks_with_the_logs_recommended_options(fr101, tmp_path):
    out, _ = fr101
    log_path = out / f"{NAME}.jsonl"
    log = logs.read_log(log_path)
    recommended = log.meta["tracker"]
    assert recommended["allow_self_loops"] is True  # the drive loops onto one place

    code, text = cli("run", log_path, "--out", tmp_path, "--no-progress")
    assert code == 0
    doc = json.loads((tmp_path / "best_map.json").read_text())
    assert {k: doc["tracker"][k] for k in recommended} == recommended
    assert line(text, "tracker options from the log's meta.tracker: ") == (
        "tracker options from the log's meta.tracker: gate, posterior_threshold,"
        " allow_self_loops, max_hypotheses, on_limit, outlier_rate, outlier_scale,"
        " odometry_drift"
    )
    expected = track_truth(log, **recommended)
    assert expected["survived"] and expected["steps"] == len(log)  # freiburg-101 keeps it
    # The recommended odometry term is worth it: without it the truth ends far lower
    # (ranks 1 and 100 when measured, docs/robot-logs.md) among more leaves.
    plain = track_truth(log, **{k: v for k, v in recommended.items() if k != "odometry_drift"})
    assert plain["survived"] and expected["rank"] < plain["rank"] / 10
    assert expected["peak_leaves"] < plain["peak_leaves"] / 2
    assert doc["complete"] and doc["steps"] == len(log)
    assert doc["truth"]["rank"] == expected["rank"]
    assert doc["truth"]["is_true"] == expected["is_true"]
    assert doc["leaves"] == expected["final_leaves"]


@needs_logs
def test_flags_override_the_logs_options(fr101, tmp_path):
    out, _ = fr101
    log_path = out / f"{NAME}.jsonl"
    log = logs.read_log(log_path)
    recommended = log.meta["tracker"]
    # The paper's gate and threshold (the table's defaults, given) and no self-loops.
    argv = ["run", log_path, "--out", tmp_path, "--no-progress", "--gate", "16"]
    argv += ["--threshold", "1e-6", "--no-self-loops", "--edge-noise", "0.5"]
    code, text = cli(*argv)
    assert code == 0
    doc = json.loads((tmp_path / "best_map.json").read_text())
    used = {**recommended, "gate": 16.0, "posterior_threshold": 1e-6}
    used.update(allow_self_loops=False, edge_noise=0.5)
    assert {k: doc["tracker"][k] for k in used} == used
    assert "edge_noise 0.5 (option), vertex_noise" in text
    expected = track_truth(log, **used)
    assert not expected["survived"]  # the true map has a self-loop: it cannot be a leaf
    assert doc["truth"]["rank"] is None and doc["truth"]["is_true"] is False
    assert doc["leaves"] == expected["final_leaves"]


@pytest.fixture
def small_log(tmp_path):
    path = tmp_path / "walk.jsonl"
    assert main(["simulate", "--steps", "5", "--out", str(path)]) == 0
    return path


@pytest.mark.parametrize(
    "tracker, fragment",
    [
        ("wide", "meta.tracker must be an object of TopoSlam options"),
        ({"gaet": 25.0}, "meta.tracker has 'gaet', not TopoSlam option(s)"),
        ({"edge_noise": -1}, "meta.tracker.edge_noise must be a variance > 0"),
        ({"gate": -1.0}, "(meta.tracker gave gate)"),
        ({"on_limit": "drop"}, "(meta.tracker gave on_limit)"),
    ],
)
def test_bad_meta_tracker_is_one_line(small_log, tmp_path, capsys, tracker, fragment):
    log = logs.read_log(small_log)
    logs.write_log(small_log, dataclasses.replace(log, meta={**log.meta, "tracker": tracker}))
    capsys.readouterr()
    assert main(["run", str(small_log), "--out", str(tmp_path / "r")]) == 1
    message = one_line(capsys)
    assert message.startswith(f"topo-slam run: {small_log}: ") and fragment in message
    assert not (tmp_path / "r").exists()


def test_meta_tracker_noise_comes_before_meta_noise(small_log, tmp_path):
    log = logs.read_log(small_log)
    meta = {**log.meta, "edge_noise": 0.04, "tracker": {"edge_noise": 0.09}}
    logs.write_log(small_log, dataclasses.replace(log, meta=meta))
    code, text = cli("run", small_log, "--out", tmp_path / "r", "--no-progress")
    assert code == 0
    doc = json.loads((tmp_path / "r" / "best_map.json").read_text())
    assert doc["tracker"]["edge_noise"] == 0.09
    assert doc["tracker"]["vertex_noise"] == log.meta["vertex_noise"]
    assert "tracker options from" not in text  # only the noise came from meta.tracker


# --------------------------------------------------------------------------------------
# Bad input: one line, exit status 1; bad arguments: usage, exit status 2
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "content, fragment",
    [
        (None, "No such file or directory"),
        (b"", "empty: no CARMEN record"),
        (b"hello world\n", "not a CARMEN laser log"),
        (b"# comment\nODOM 1 2 x 0 0 0 1 h 1\n", "log.txt:2: ODOM"),
        (gzip.compress(b"PARAM a b\n"), "no FLASER or ROBOTLASER1 record"),
    ],
)
def test_carmen_bad_file_is_one_line(tmp_path, capsys, content, fragment):
    path = tmp_path / "log.txt"
    if content is not None:
        path.write_bytes(content)
    out = tmp_path / "out"
    assert main(["carmen", str(path), "--out", str(out), "--no-progress"]) == 1
    message = one_line(capsys)
    assert message.startswith("topo-slam carmen: ") and fragment in message
    assert not out.exists()  # nothing made before the log was read


@needs_logs
def test_carmen_unwritable_out_is_one_line(tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    argv = ["carmen", str(FR101), "--out", str(tmp_path / "file" / "sub"), "--no-progress"]
    assert main(argv) == 1
    assert one_line(capsys).startswith(f"topo-slam carmen: cannot create {tmp_path}/file/sub")


@pytest.mark.parametrize(
    "argv, fragment",
    [
        (["carmen"], "required: LOG, --out"),
        (["carmen", "x.log"], "required: --out"),
        (["carmen", "x.log", "--out", "o", "--scan-topic", "/scan"], "for ROS bags only"),
        (["robot", "x.log", "--out", "o", "--map-frame", "world"], "--map-frame: for ROS"),
        (["carmen", "x.log", "--out", "o", "--gate", "16"], "unrecognized arguments"),
    ],
)
def test_carmen_bad_arguments_exit_2(capsys, argv, fragment):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "usage: topo-slam" in err and fragment in err


# --------------------------------------------------------------------------------------
# ROS bags through the same command; progress bars only on a terminal
# --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    pytest.importorskip("rosbags")
    if not FR101.exists():
        pytest.skip(f"{LOGS} not present (set TOPO_SLAM_LOGS)")
    from tests.test_robot_rosbag import write_bag

    path = tmp_path_factory.mktemp("bag") / "drive"
    write_bag(carmen.read_carmen(FR101).crop(40), path, 2)
    return path


def _command(*argv) -> list[str]:
    return [sys.executable, "-m", "topo_slam.cli", *map(str, argv)]


def _env() -> dict:
    return {**os.environ, "PYTHONWARNINGS": "error"}


def test_a_ros_bag_through_the_robot_alias(bag, tmp_path, capsys):
    # stderr is a pipe here, not a terminal: no progress bar without --no-progress.
    out = tmp_path / "out"
    proc = subprocess.run(
        _command("robot", bag, "--out", out, "--no-figure"),
        capture_output=True,
        text=True,
        timeout=120,
        env=_env(),
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    summary = json.loads((out / "drive.summary.json").read_text())
    rec = summary["recording"]
    assert rec["format"] == "rosbag" and rec["scans"] == 40 and rec["scan_topic"] == "/scan"
    assert f"log: {bag}: ROS bag, 40 scans on /scan," in proc.stdout
    assert len(logs.read_log(out / "drive.jsonl")) == summary["route"]["steps"]
    assert not (out / "drive.route.png").exists()

    argv = ["robot", str(bag), "--out", str(tmp_path / "o"), "--scan-topic", "/laser"]
    assert main(argv) == 1
    assert "no laser scan (sensor_msgs/msg/LaserScan) on '/laser'" in one_line(capsys)


def test_progress_bars_on_a_terminal(bag, tmp_path):
    pty = pytest.importorskip("pty")
    import fcntl
    import struct
    import termios

    master, slave = pty.openpty()
    # A terminal of 24 x 100: tqdm draws nothing on one of no columns.
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))
    proc = subprocess.Popen(
        _command("carmen", bag, "--out", tmp_path, "--no-figure"),
        stdout=subprocess.DEVNULL,
        stderr=slave,
        env=_env(),
    )
    os.close(slave)
    seen = b""
    while True:
        try:
            chunk = os.read(master, 4096)
        except OSError:  # the terminal closed: the process is done
            break
        if not chunk:
            break
        seen += chunk
    os.close(master)
    assert proc.wait(timeout=120) == 0
    text = seen.decode("utf-8", "replace")
    assert "drive:" in text and "stage" in text  # the stages' bar, named by the log
    assert "grid:" in text and "chunk" in text  # the ray casting's
