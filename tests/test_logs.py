"""Measurement logs: round trips, robustness, atomic writes, ``topo-slam run``/``simulate``."""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import os
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import topo_slam
from topo_slam import logs, simulation
from topo_slam.io import logs as io_logs
from topo_slam.logs import MeasurementLog

# --------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------


def parser() -> argparse.ArgumentParser:
    """The two subcommands under a parser of their own (topo_slam.cli does the real wiring)."""
    p = argparse.ArgumentParser(prog="topo-slam")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", required=True)
    logs.add_cli(sub)
    logs.add_simulate_cli(sub)
    return p


def cli(*argv) -> int:
    args = parser().parse_args([str(a) for a in argv])
    return args.run(args)


def exit_code_of(*argv) -> int:
    with pytest.raises(SystemExit) as info:
        cli(*argv)
    return info.value.code


def same_bits(a: MeasurementLog, b: MeasurementLog) -> bool:
    """Equal, and every array equal bit for bit (so -0.0 != 0.0), dtype and shape too."""
    if a != b:
        return False
    for f in dataclasses.fields(MeasurementLog):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            if x.dtype != y.dtype or x.shape != y.shape or x.tobytes() != y.tobytes():
                return False
    return True


def round_trips(log: MeasurementLog) -> None:
    with tempfile.TemporaryDirectory() as d:
        for name in ("log.jsonl", "log.npz"):
            path = Path(d) / name
            logs.write_log(path, log)
            back = logs.read_log(path)
            assert same_bits(back, log), name
            assert sorted(os.listdir(d)) == sorted({name, "log.jsonl"}), "temp file left"


def small_walk(steps=20, seed=0, d_e=1, d_v=1):
    rng = np.random.default_rng(seed)
    ev = [[1.0, 5.0], [2.0, 6.0]] if d_e == 2 else [1.0, 2.0, 3.0]
    vv = [[1.0, 3.0], [2.0, 4.0]] if d_v == 2 else [1.0, 2.0]
    world = simulation.random_planar_world(rng, 6, edge_values=ev, vertex_values=vv)
    return world, simulation.random_walk(world, steps, rng, edge_sd=0.1, vertex_sd=0.1)


START = (
    '{"type": "start", "version": 1, "initial_degree": 3,'
    ' "initial_vertex_measurement": [1.0], "meta": {}}'
)
STEP = '{"type": "step", "u": 1, "degree": 3, "z_e": [2.0], "z_v": [1.0]}'
TSTART = START[:-1] + ', "true_vertex": 0, "true_slot": 0}'
TSTEP = STEP[:-1] + ', "true_vertex": 1, "true_slot": 0}'


def write_lines(tmp_path: Path, lines, name="bad.jsonl") -> Path:
    path = tmp_path / name
    data = b"\n".join(x if isinstance(x, bytes) else x.encode() for x in lines) + b"\n"
    path.write_bytes(data)
    return path


# --------------------------------------------------------------------------------------
# Round trips
# --------------------------------------------------------------------------------------

json_leaf = (
    st.none()
    | st.booleans()
    | st.integers(-(2**70), 2**70)
    | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=6)
)
json_value = st.recursive(
    json_leaf,
    lambda c: st.lists(c, max_size=3) | st.dictionaries(st.text(max_size=4), c, max_size=3),
    max_leaves=8,
)
metas = st.dictionaries(st.text(max_size=6), json_value, max_size=4)


@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 7),
    steps=st.integers(0, 25),
    d_e=st.sampled_from([1, 2]),
    d_v=st.sampled_from([1, 2]),
    with_truth=st.booleans(),
    meta=metas,
)
def test_round_trip_of_random_walks(seed, n, steps, d_e, d_v, with_truth, meta):
    rng = np.random.default_rng(seed)
    ev = [[1.0, 5.0], [2.0, 6.0]] if d_e == 2 else [1.0, 2.0, 3.0]
    vv = [[1.0, 3.0], [2.0, 4.0]] if d_v == 2 else [1.0, 2.0]
    world = simulation.random_planar_world(rng, n, edge_values=ev, vertex_values=vv)
    walk = simulation.random_walk(world, steps, rng, edge_sd=0.1, vertex_sd=0.1)
    log = logs.from_walk(walk, meta)
    if not with_truth:
        log = dataclasses.replace(log, true_vertices=None, true_slots=None)
    assert len(log) == steps and log.vertex_dim == d_v and log.edge_dim == d_e
    round_trips(log)
    if with_truth:
        # The truth in the log alone gives the true hypothesis of the real world.
        assert log.to_walk() == walk
        for k in {0, steps // 2, steps}:
            assert logs.true_hypothesis(log, k) == simulation.true_hypothesis(world, walk, k)


finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@given(
    d0=st.integers(1, 2**63 - 1),
    z0=st.lists(finite, min_size=1, max_size=3),
    rows=st.lists(
        st.tuples(st.integers(-(2**63), 2**63 - 1), st.integers(1, 2**63 - 1)), max_size=6
    ),
    d_e=st.integers(1, 3),
    data=st.data(),
)
def test_round_trip_is_bit_exact_for_extreme_values(d0, z0, rows, d_e, data):
    k = len(rows)
    ze = data.draw(st.lists(st.lists(finite, min_size=d_e, max_size=d_e), min_size=k, max_size=k))
    zv = data.draw(
        st.lists(st.lists(finite, min_size=len(z0), max_size=len(z0)), min_size=k, max_size=k)
    )
    log = MeasurementLog(
        d0,
        z0,
        [r[0] for r in rows],
        [r[1] for r in rows],
        np.array(ze, dtype=np.float64).reshape(k, d_e),
        np.array(zv, dtype=np.float64).reshape(k, len(z0)),
        meta={"note": "ünïcode ✓", "x": [1, 2.5, None]},
    )
    round_trips(log)


def test_edge_cases_round_trip():
    # -0.0, subnormals, the largest float, the int64 ends; an empty log with and without d_e.
    log = MeasurementLog(
        1,
        [-0.0, 5e-324],
        [-(2**63), 2**63 - 1],
        [1, 2**63 - 1],
        [[1.7976931348623157e308], [-2.2250738585072014e-308]],
        [[0.0, -0.0], [1e-300, 3.0]],
    )
    round_trips(log)
    for d_e in (0, 2):
        empty = MeasurementLog(2, [1.0], [], [], np.zeros((0, d_e)), np.zeros((0, 1)))
        assert len(empty) == 0 and empty.edge_dim == d_e
        round_trips(empty)
    truth = MeasurementLog(
        2, [1.0], [], [], np.zeros((0, 1)), np.zeros((0, 1)), true_vertices=[4], true_slots=[1]
    )
    round_trips(truth)
    th = logs.true_hypothesis(truth)
    assert th.slots == ((None, None),) and th.world_vertex == (4,)


def test_measurement_log_validates():
    good = dict(
        initial_degree=2,
        initial_vertex_measurement=[1.0],
        us=[0],
        degrees=[2],
        edge_measurements=[[1.0]],
        vertex_measurements=[[1.0]],
    )
    MeasurementLog(**good)
    bad = [
        ({"initial_degree": True}, "initial_degree"),
        ({"initial_degree": 0}, "initial_degree"),
        ({"initial_degree": 2.0}, "initial_degree"),
        ({"us": [0.5]}, "us"),
        ({"us": [True]}, "us"),
        ({"degrees": [0]}, "degrees"),
        ({"degrees": [2, 2]}, "degrees"),
        ({"edge_measurements": [[np.nan]]}, "edge_measurements"),
        ({"edge_measurements": [[]]}, "edge_measurements"),
        ({"vertex_measurements": [[1.0, 2.0]]}, "vertex_measurements"),
        ({"initial_vertex_measurement": []}, "initial_vertex_measurement"),
        ({"meta": {"x": float("inf")}}, "meta"),
        ({"meta": {"x": object()}}, "meta"),
        ({"meta": {"x": "\ud800"}}, "meta"),
        ({"meta": [1]}, "meta"),
        ({"true_vertices": [0, 1]}, "together"),
        ({"true_vertices": [0, 1], "true_slots": [0]}, "true_slots"),
        ({"true_vertices": [0, -1], "true_slots": [0, 0]}, "true_vertices"),
    ]
    for change, fragment in bad:
        with pytest.raises(ValueError, match=fragment):
            MeasurementLog(**{**good, **change})
    log = MeasurementLog(**good, meta={"a": (1, 2)})
    assert log.meta == {"a": [1, 2]}  # stored as its JSON copy
    assert not log.us.flags.writeable


# --------------------------------------------------------------------------------------
# JSON Lines: every kind of bad line names its line number
# --------------------------------------------------------------------------------------

BAD_LINES = [
    # (lines, line number, message fragment)
    ([START, STEP, '{"type": "step", "u": 1,'], 3, "not valid JSON"),
    ([START, "[1, 2]"], 2, "must be a JSON object"),
    ([START, '"step"'], 2, "must be a JSON object"),
    ([START, STEP.replace('"u": 1, ', "")], 2, "no 'u'"),
    ([START, STEP.replace('"degree": 3, ', "")], 2, "no 'degree'"),
    ([START, STEP.replace('"z_e": [2.0], ', "")], 2, "no 'z_e'"),
    ([START, STEP.replace(', "z_v": [1.0]', "")], 2, "no 'z_v'"),
    ([START.replace('"initial_degree": 3, ', ""), STEP], 1, "no 'initial_degree'"),
    ([START.replace('"version": 1, ', ""), STEP], 1, "no 'version'"),
    ([START, STEP.replace('"u": 1', '"u": true')], 2, "'u' must be an integer, got true"),
    ([START, STEP.replace('"degree": 3', '"degree": false')], 2, "'degree' must be an integer"),
    ([START.replace('"initial_degree": 3', '"initial_degree": true')], 1, "initial_degree"),
    ([START, STEP.replace('"u": 1', '"u": 1.0')], 2, "'u' must be an integer, got 1.0"),
    ([START, STEP.replace('"u": 1', '"u": "1"')], 2, "'u' must be an integer"),
    ([START, STEP.replace('"u": 1', f'"u": {2**63}')], 2, "'u' must be in"),
    ([START, STEP.replace('"degree": 3', '"degree": 0')], 2, "'degree' must be in 1.."),
    ([START, STEP, STEP.replace("[2.0]", "[NaN]")], 3, "NaN is not allowed"),
    ([START, STEP.replace("[2.0]", "[Infinity]")], 2, "Infinity is not allowed"),
    ([START, STEP.replace("[1.0]}", "[-Infinity]}")], 2, "-Infinity is not allowed"),
    ([START, STEP.replace("[2.0]", "[1e999]")], 2, "out of range"),
    ([START, STEP.replace("[2.0]", "[" + "9" * 400 + "]")], 2, "'z_e'[0] must be a finite"),
    ([START, STEP.replace("[2.0]", "[]")], 2, "at least one component"),
    ([START, STEP.replace("[2.0]", "2.0")], 2, "'z_e' must be an array of numbers"),
    ([START, STEP.replace("[2.0]", "[true]")], 2, "'z_e'[0] must be a number"),
    ([START, STEP.replace("[2.0]", '["2"]')], 2, "'z_e'[0] must be a number"),
    ([START, STEP, STEP.replace("[2.0]", "[2.0, 1.0]")], 3, "fixed the edge dimension at 1"),
    ([START, STEP.replace("[1.0]}", "[1.0, 2.0]}")], 2, "'z_v' has 2 components"),
    ([START[:-1] + ', "edge_dim": 2}', STEP], 2, "line 1 fixed the edge dimension at 2"),
    ([STEP, START], 1, "before the start record"),
    ([START, STEP, START], 3, "second start record (the start record is line 1)"),
    ([START, STEP.replace('"step"', '"stop"')], 2, "unknown record type 'stop'"),
    ([START, STEP.replace('"type": "step", ', "")], 2, "no 'type'"),
    ([START, STEP.replace('"step"', "5")], 2, "'type' must be a string"),
    ([START.replace('"version": 1', '"version": 2')], 1, "version 2 is newer"),
    ([START.replace('"version": 1', '"version": 0')], 1, "'version' must be in 1.."),
    ([START.replace('"version": 1', '"version": 1.5')], 1, "'version' must be an integer"),
    ([START.replace('"meta": {}', '"meta": []')], 1, "'meta' must be a JSON object"),
    ([START, STEP.replace('"u": 1', '"u": 1, "u": 2')], 2, "duplicate key 'u'"),
    ([START, b'{"type": "step", "u": 1, "x": "\xff"}'], 2, "not UTF-8"),
    ([TSTART, STEP], 2, "ground truth must be on every line or on none"),
    ([START, TSTEP], 2, "ground truth must be on every line or on none"),
    ([TSTART, TSTEP.replace(', "true_slot": 0', "")], 2, "'true_vertex' but no 'true_slot'"),
    ([TSTART, TSTEP.replace('"true_slot": 0', '"true_slot": -1')], 2, "'true_slot' must be"),
    ([TSTART.replace('"true_slot": 0', '"true_slot": 0.0')], 1, "'true_slot' must be"),
    (["", "  ", START, "", STEP, "", "{"], 7, "not valid JSON"),  # blank lines count
    ([START, STEP, '{"type": "step", "z_e": ' + "[" * 100_000], 3, "not valid JSON"),
]


@pytest.mark.parametrize("lines, lineno, fragment", BAD_LINES)
def test_bad_jsonl_line_names_its_number(tmp_path, lines, lineno, fragment):
    path = write_lines(tmp_path, lines)
    with pytest.raises(ValueError) as info:
        logs.read_jsonl(path)
    msg = str(info.value)
    assert msg.startswith(f"{path}:{lineno}: "), msg
    assert fragment in msg, msg
    assert "\n" not in msg
    # Our own error, not json's or numpy's with a chained traceback.
    assert type(info.value) is ValueError and info.value.__cause__ is None
    assert info.value.__suppress_context__


def test_jsonl_whole_file_errors(tmp_path):
    for content in (b"", b"\n\n  \n"):
        path = tmp_path / "empty.jsonl"
        path.write_bytes(content)
        with pytest.raises(ValueError, match="no start record"):
            logs.read_jsonl(path)
    with pytest.raises(FileNotFoundError):
        logs.read_jsonl(tmp_path / "missing.jsonl")
    with pytest.raises(ValueError, match="unknown log format '.txt'"):
        logs.read_log(tmp_path / "log.txt")
    with pytest.raises(ValueError, match="no suffix"):
        logs.write_log(tmp_path / "log", logs.from_walk(small_walk(2)[1]))


def test_jsonl_tolerates_crlf_bom_blank_lines_and_unknown_keys(tmp_path):
    lines = [START[:-1] + ', "future_key": 1}', "", STEP[:-1] + ', "extra": [1]}', STEP]
    path = tmp_path / "ok.jsonl"
    path.write_bytes(b"\xef\xbb\xbf" + "\r\n".join(lines).encode() + b"\r\n\r\n")
    log = logs.read_jsonl(path)
    assert len(log) == 2 and log.initial_degree == 3
    assert log.us.tolist() == [1, 1] and log.edge_measurements.tolist() == [[2.0], [2.0]]
    assert log.meta == {} and not log.has_truth
    # Integers are fine where numbers belong.
    path = write_lines(tmp_path, [START, STEP.replace("[2.0]", "[2]")])
    assert logs.read_jsonl(path).edge_measurements.dtype == np.float64


@given(data=st.data())
def test_damaged_jsonl_raises_only_value_error(data):
    log = logs.from_walk(small_walk(6, seed=1)[1], {"k": [1, "two"]})
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "log.jsonl"
        logs.write_jsonl(path, log)
        raw = bytearray(path.read_bytes())
        for _ in range(data.draw(st.integers(1, 4))):
            i = data.draw(st.integers(0, len(raw) - 1))
            op = data.draw(st.sampled_from(["flip", "delete", "insert"]))
            if op == "flip":
                raw[i] = data.draw(st.integers(0, 255))
            elif op == "delete":
                del raw[i]
            else:
                raw.insert(i, data.draw(st.sampled_from(b'{}[]",:0-e.\n\xff')))
        path.write_bytes(bytes(raw))
        try:
            back = logs.read_jsonl(path)
        except ValueError as exc:
            assert str(exc).startswith(str(path)) and "\n" not in str(exc)
        else:
            assert isinstance(back, MeasurementLog)


# --------------------------------------------------------------------------------------
# NPZ
# --------------------------------------------------------------------------------------


def npz_arrays(log: MeasurementLog) -> dict:
    out = {
        "format": np.array("topo_slam-log"),
        "version": np.array(1),
        "initial_degree": np.array(log.initial_degree),
        "initial_vertex_measurement": log.initial_vertex_measurement,
        "us": log.us,
        "degrees": log.degrees,
        "edge_measurements": log.edge_measurements,
        "vertex_measurements": log.vertex_measurements,
        "meta": np.array(json.dumps(log.meta)),
    }
    if log.has_truth:
        out["true_vertices"] = log.true_vertices
        out["true_slots"] = log.true_slots
    return out


def test_npz_layout_matches_the_docs(tmp_path):
    log = logs.from_walk(small_walk(5)[1], {"a": 1})
    path = tmp_path / "log.npz"
    logs.write_npz(path, log)
    with np.load(path, allow_pickle=False) as z:
        got = {name: z[name] for name in z.files}
    want = npz_arrays(log)
    assert sorted(got) == sorted(want)
    for name, arr in want.items():
        assert got[name].shape == arr.shape and np.array_equal(got[name], arr), name
    assert got["us"].dtype == np.int64 and got["edge_measurements"].dtype == np.float64


def test_truncated_npz(tmp_path):
    log = logs.from_walk(small_walk(30)[1])
    path = tmp_path / "log.npz"
    logs.write_npz(path, log)
    raw = path.read_bytes()
    cut_path = tmp_path / "cut.npz"
    for cut in sorted(set(range(0, len(raw), max(1, len(raw) // 40))) | {len(raw) - 1}):
        cut_path.write_bytes(raw[:cut])
        with pytest.raises(ValueError) as info:
            logs.read_npz(cut_path)
        assert str(info.value).startswith(f"{cut_path}: "), cut
        assert "\n" not in str(info.value)


@given(data=st.data())
def test_damaged_npz_raises_only_value_error(data):
    log = logs.from_walk(small_walk(10, seed=2)[1])
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "log.npz"
        logs.write_npz(path, log)
        raw = bytearray(path.read_bytes())
        for _ in range(data.draw(st.integers(1, 3))):
            raw[data.draw(st.integers(0, len(raw) - 1))] = data.draw(st.integers(0, 255))
        path.write_bytes(bytes(raw))
        try:
            back = logs.read_npz(path)
        except ValueError as exc:
            assert str(exc).startswith(str(path)) and "\n" not in str(exc)
        else:
            assert isinstance(back, MeasurementLog)


@pytest.mark.parametrize("name", io_logs._NPZ_REQUIRED)
def test_npz_missing_array(tmp_path, name):
    arrays = npz_arrays(logs.from_walk(small_walk(4)[1]))
    del arrays[name]
    path = tmp_path / "log.npz"
    np.savez(path, **arrays)
    with pytest.raises(ValueError, match=f"{path}: missing array '{name}'"):
        logs.read_npz(path)


NPZ_BAD = [
    # (change, message fragment); every message names the array
    ({"us": np.array([0.5, 1, 2, 0])}, "array 'us': must hold integers"),
    ({"us": np.array([True, False, True, True])}, "array 'us' must hold integers"),
    ({"us": np.array([1, 2])}, "array 'degrees': must have length 2"),
    ({"degrees": np.array([1, 0, 2, 1])}, "array 'degrees': must be >= 1"),
    ({"degrees": np.array([[1, 2, 3, 1]])}, "array 'degrees': must be 1-D"),
    ({"edge_measurements": np.ones((3, 1))}, "array 'edge_measurements': must have shape (4, n)"),
    ({"edge_measurements": np.array([["a"]] * 4)}, "array 'edge_measurements' must hold real"),
    ({"vertex_measurements": np.full((4, 1), np.inf)}, "array 'vertex_measurements': holds a non"),
    ({"vertex_measurements": np.ones((4, 2))}, "array 'vertex_measurements': must have shape"),
    ({"initial_degree": np.array([3])}, "array 'initial_degree' must be a 0-d integer"),
    ({"initial_degree": np.array(0)}, "array 'initial_degree': must be in 1.."),
    ({"initial_vertex_measurement": np.array(1.0)}, "array 'initial_vertex_measurement'"),
    ({"version": np.array(2)}, "log version 2 is newer"),
    ({"version": np.array(1.0)}, "array 'version' must be a 0-d integer"),
    ({"format": np.array("other")}, "array 'format' is 'other'"),
    ({"format": np.array(1)}, "array 'format' must be a 0-d string"),
    ({"meta": np.array("{nope")}, "array 'meta' is not valid JSON"),
    ({"meta": np.array("[1]")}, "array 'meta' must hold a JSON object"),
    ({"true_slots": None}, "'true_vertices' and 'true_slots' must be present together"),
    ({"true_slots": np.array([0, 0, 0])}, "array 'true_slots': must have length 5"),
    ({"true_vertices": np.array([0, -1, 0, 0, 0])}, "array 'true_vertices': must be >= 0"),
    ({"us": np.array([2**64 - 1, 0, 0, 0], dtype=np.uint64)}, "array 'us': must hold 64-bit"),
]


# Wrong turns belong to the ground truth and are one of -1, 0, +1 per step.
NPZ_BAD_SLIPS = [
    ({"slips": np.array([0, 2, 0, 0])}, "array 'slips': must be 0, +1 or -1"),
    ({"slips": np.array([0, 0, 0])}, "array 'slips': must have length 4"),
    ({"slips": np.array([0.0, 1.0, 0.0, 0.0])}, "array 'slips': must hold integers"),
    ({"slips": np.array([True, False, False, False])}, "array 'slips' must hold integers"),
    (
        {"slips": np.array([0, 1, 0, 0]), "true_vertices": None, "true_slots": None},
        "array 'slips' belongs to the ground truth",
    ),
]


@pytest.mark.parametrize("change, fragment", NPZ_BAD + NPZ_BAD_SLIPS)
def test_npz_bad_content_names_the_array(tmp_path, change, fragment):
    arrays = npz_arrays(logs.from_walk(small_walk(4)[1]))
    for name, value in change.items():
        if value is None:
            del arrays[name]
        else:
            arrays[name] = value
    path = tmp_path / "log.npz"
    np.savez(path, **arrays)
    with pytest.raises(ValueError) as info:
        logs.read_npz(path)
    msg = str(info.value)
    assert msg.startswith(f"{path}: ") and fragment in msg, msg
    assert info.value.__cause__ is None


def test_npz_not_an_archive(tmp_path):
    text = tmp_path / "text.npz"
    text.write_text("hello\n")
    npy = tmp_path / "array.npz"
    with open(npy, "wb") as f:
        np.save(f, np.arange(3))
    pickled = tmp_path / "pickled.npz"
    arrays = npz_arrays(logs.from_walk(small_walk(4)[1]))
    arrays["us"] = np.array([1, "x", None, 2], dtype=object)
    np.savez(pickled, **arrays)
    for path, fragment in (
        (text, "not an NPZ log archive"),
        (npy, "a single .npy array"),
        (pickled, "array 'us' cannot be read"),
    ):
        with pytest.raises(ValueError) as info:
            logs.read_npz(path)
        assert str(info.value).startswith(f"{path}: ") and fragment in str(info.value)
    with pytest.raises(FileNotFoundError):
        logs.read_npz(tmp_path / "missing.npz")


# --------------------------------------------------------------------------------------
# Atomic writes
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["log.jsonl", "log.npz"])
def test_atomic_write(tmp_path, monkeypatch, name):
    path = tmp_path / name
    old = logs.from_walk(small_walk(5, seed=1)[1])
    new = logs.from_walk(small_walk(9, seed=2)[1])
    previous = os.umask(0o022)
    try:
        logs.write_log(path, old)
    finally:
        os.umask(previous)
    assert os.listdir(tmp_path) == [name]
    assert (path.stat().st_mode & 0o777) == 0o644  # the umask's mode, not mkstemp's 0600
    before = path.read_bytes()

    def fail(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", fail)
    with pytest.raises(OSError, match="disk full"):
        logs.write_log(path, new)
    monkeypatch.undo()
    assert os.listdir(tmp_path) == [name] and path.read_bytes() == before

    def half(f, **arrays):
        f.write(b"PK half a file")
        raise KeyboardInterrupt

    monkeypatch.setattr(np, "savez_compressed", half)
    monkeypatch.setattr(io_logs, "_jsonl_lines", lambda log: iter(["{", 1]))  # TypeError midway
    with pytest.raises((KeyboardInterrupt, TypeError)):
        logs.write_log(path, new)
    monkeypatch.undo()
    assert os.listdir(tmp_path) == [name] and path.read_bytes() == before
    logs.write_log(path, new)
    assert os.listdir(tmp_path) == [name] and logs.read_log(path) == new


# --------------------------------------------------------------------------------------
# Ground truth from the log
# --------------------------------------------------------------------------------------


def test_contradictory_ground_truth(tmp_path):
    world, walk = small_walk(12, seed=4)
    log = logs.from_walk(walk)
    tv = log.true_vertices.copy()
    tv[3] = tv[3] + 100  # a new place, degree fine, but the slot now leads elsewhere
    degrees = log.degrees.copy()
    degrees[0] += 1
    ts = log.true_slots.copy()
    ts[-1] = 99
    for change, fragment in (
        ({"true_vertices": tv}, "ground truth"),
        ({"degrees": degrees}, "degree"),
        ({"true_slots": ts}, "out of range"),
    ):
        bad = dataclasses.replace(log, **change)
        with pytest.raises(ValueError, match=fragment):
            logs.true_hypothesis(bad)
    looped = MeasurementLog(
        2, [1.0], [0], [2], [[1.0]], [[1.0]], true_vertices=[0, 0], true_slots=[0, 0]
    )
    with pytest.raises(ValueError, match="arrives by the same slot"):
        logs.true_hypothesis(looped)
    no_truth = dataclasses.replace(log, true_vertices=None, true_slots=None)
    with pytest.raises(ValueError, match="no ground truth"):
        logs.true_hypothesis(no_truth)
    # `run` refuses before tracking.
    path = tmp_path / "bad.jsonl"
    logs.write_jsonl(path, dataclasses.replace(log, true_vertices=tv))
    assert cli("run", path, "--out", tmp_path / "out") == 1
    assert not (tmp_path / "out").exists()


# --------------------------------------------------------------------------------------
# topo-slam simulate / run
# --------------------------------------------------------------------------------------


def independent(steps, seed, sd=0.1, **options):
    """What `simulate` + `run` should give, computed without either."""
    world = simulation.default_world()
    walk = simulation.random_walk(
        world, steps, np.random.default_rng(seed), edge_sd=sd, vertex_sd=sd, policy="no_reversal"
    )
    noise = {"edge_noise": sd**2, "vertex_noise": sd**2}
    noise.update({k: options.pop(k) for k in list(options) if k.endswith("_noise")})
    args = (walk.initial_degree, walk.initial_vertex_measurement)
    slam = topo_slam.TopoSlam(*args, **noise, **options)
    reports = slam.run(walk.us, walk.degrees, walk.edge_measurements, walk.vertex_measurements)
    stepped = topo_slam.TopoSlam(*args, **noise, **options)
    best_per_step = []
    for s in walk.steps():
        stepped.step(*s)
        best_per_step.append(stepped.best())
    return world, walk, slam, reports, best_per_step


def read_steps(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    assert rows == [] or list(rows[0]) == list(logs.STEP_COLUMNS)
    return rows


def check_outputs(outdir: Path, slam, reports, best_per_step, walk, truth_key):
    rows = read_steps(outdir / "steps.csv")
    assert len(rows) == len(reports)
    fields = [f for f in logs.STEP_COLUMNS if f.startswith(("created", "pruned", "leaves"))]
    for i, (row, rep, best) in enumerate(zip(rows, reports, best_per_step)):
        assert int(row["step"]) == rep.step == i + 1
        assert int(row["u"]) == walk.us[i] and int(row["degree"]) == walk.degrees[i]
        for f in fields:
            assert int(row[f]) == getattr(rep, f), (i, f)
        assert float(row["best_posterior"]) == best.posterior
        assert float(row["best_log_likelihood"]) == best.log_likelihood
        assert int(row["best_vertices"]) == best.num_vertices
    doc = json.loads((outdir / "best_map.json").read_text())
    best = slam.best()
    assert doc["format"] == "topo_slam-best-map" and doc["version"] == 1
    assert doc["complete"] is True and doc["steps"] == len(walk) and doc["leaves"] == len(slam)
    assert [[None if t is None else tuple(t) for t in row] for row in doc["slots"]] == [
        list(row) for row in best.slots
    ]
    assert [tuple(e) for e in doc["edges"]] == list(best.edges)
    assert np.array_equal(np.array(doc["edge_means"]), best.edge_means)
    assert np.array_equal(np.array(doc["vertex_means"]), best.vertex_means)
    assert doc["edge_counts"] == best.edge_counts.tolist()
    assert doc["vertex_counts"] == best.vertex_counts.tolist()
    assert doc["state"] == {"vertex": best.vertex, "arrival_edge": best.arrival_edge}
    assert doc["posterior"] == best.posterior and doc["log_likelihood"] == best.log_likelihood
    keys = [h.key() for h in slam.hypotheses()]
    truth = doc["truth"]
    assert truth["is_true"] == (best.key() == truth_key)
    assert truth["rank"] == (keys.index(truth_key) + 1 if truth_key in keys else None)
    return doc


@pytest.mark.parametrize("steps, seed, suffix", [(150, 3, ".jsonl"), (15, 2, ".npz")])
def test_simulate_then_run_matches_an_independent_tracker(tmp_path, capsys, steps, seed, suffix):
    log_path = tmp_path / f"walk{suffix}"
    assert cli("simulate", "--steps", steps, "--seed", seed, "--out", log_path) == 0
    world, walk, slam, reports, best_per_step = independent(steps, seed)
    log = logs.read_log(log_path)
    assert log.to_walk() == walk and log.meta["edge_noise"] == 0.1**2
    outdir = tmp_path / "out" / "nested"
    assert cli("run", log_path, "--out", outdir, "--checkpoint") == 0
    truth_key = simulation.true_hypothesis(world, walk).key()
    doc = check_outputs(outdir, slam, reports, best_per_step, walk, truth_key)
    assert doc["tracker"]["edge_noise"] == 0.1**2 and doc["tracker"]["gate"] == 16.0
    out = capsys.readouterr().out
    verdict = "IS the true map" if doc["truth"]["is_true"] else "is NOT the true map"
    assert f"verdict: the most probable map {verdict}" in out
    loaded = topo_slam.TopoSlam.load(outdir / "tracker.ckpt")
    assert loaded.k == steps and loaded.best().key() == slam.best().key()
    assert sorted(os.listdir(outdir)) == ["best_map.json", "steps.csv", "tracker.ckpt"]
    if steps == 150:
        assert doc["truth"]["is_true"]  # a long walk in the office floor closes its loops
    else:
        assert doc["truth"]["rank"] == 4 and doc["leaves"] == 12  # still ambiguous


@pytest.mark.filterwarnings("ignore:max_hypotheses cut:RuntimeWarning")
def test_run_options_reach_the_tracker(tmp_path):
    log_path = tmp_path / "walk.npz"
    assert cli("simulate", "--steps", 40, "--seed", 5, "--out", log_path) == 0
    options = dict(
        edge_noise=0.02,
        vertex_noise=0.03,
        gate=None,
        posterior_threshold=0.0,
        planarity=False,
        max_hypotheses=7,
        p_slip=0.05,
        revival=20,
        collapse=3.0,
    )
    world, walk, slam, reports, best_per_step = independent(40, 5, **options)
    outdir = tmp_path / "out"
    argv = ["run", log_path, "--out", outdir, "--edge-noise", "0.02", "--vertex-noise", "0.03"]
    argv += ["--gate", "none", "--threshold", "0", "--no-planarity", "--max-hypotheses", "7"]
    argv += ["--p-slip", "0.05", "--revival", "20", "--collapse", "3", "--threads", "2"]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert cli(*argv) == 0
    assert caught == []  # one summary line on stdout instead of a warning per step
    truth_key = simulation.true_hypothesis(world, walk).key()
    doc = check_outputs(outdir, slam, reports, best_per_step, walk, truth_key)
    assert doc["tracker"] == {
        "edge_noise": 0.02,
        "vertex_noise": 0.03,
        "gate": None,
        "posterior_threshold": 0.0,
        "degree_test": True,
        "allow_self_loops": False,
        "planarity": False,
        "min_face": None,
        "max_hypotheses": 7,
        "on_limit": "keep_best",
        "p_slip": 0.05,
        "likelihood": "paper",
        "revival": 20,
        "collapse": 3.0,
        "prior": "bic",
        "new_place": [1.0, 1.0],
        "prune_mass": 0.0,
        "outlier_rate": 0.0,
        "outlier_scale": 10.0,
        "odometry_drift": None,
        "layout_radius": None,
        "junction_sd": None,
        "heading": False,
    }
    assert sum(r.pruned_limit for r in reports) > 0


def test_run_without_truth_and_with_no_steps(tmp_path, capsys):
    walk = simulation.random_walk(
        simulation.default_world(), 30, np.random.default_rng(1), policy="no_reversal"
    )
    log = dataclasses.replace(logs.from_walk(walk), true_vertices=None, true_slots=None)
    logs.write_jsonl(tmp_path / "plain.jsonl", log)
    assert cli("run", tmp_path / "plain.jsonl", "--out", tmp_path / "a") == 0
    out = capsys.readouterr().out
    assert "verdict" not in out and "edge_noise 0.01 (default)" in out
    doc = json.loads((tmp_path / "a" / "best_map.json").read_text())
    assert doc["truth"] is None and doc["steps"] == 30
    slam = topo_slam.TopoSlam(3, log.initial_vertex_measurement, edge_noise=0.01, vertex_noise=0.01)
    slam.run(log.us, log.degrees, log.edge_measurements, log.vertex_measurements)
    assert doc["log_likelihood"] == slam.best().log_likelihood

    empty = MeasurementLog(2, [1.5], [], [], np.zeros((0, 0)), np.zeros((0, 1)))
    logs.write_npz(tmp_path / "empty.npz", empty)
    assert cli("run", tmp_path / "empty.npz", "--out", tmp_path / "b") == 0
    doc = json.loads((tmp_path / "b" / "best_map.json").read_text())
    assert doc["slots"] == [[None, None]] and doc["vertex_means"] == [[1.5]]
    assert read_steps(tmp_path / "b" / "steps.csv") == []


def one_line_error(capsys) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


def test_run_stops_cleanly_when_tracking_is_lost(tmp_path, capsys):
    # Degree 1 at the start, then back along the only corridor to a place seen as degree 2.
    log = MeasurementLog(1, [1.0], [0, 0], [1, 2], [[1.0], [1.0]], [[1.0], [1.0]])
    logs.write_jsonl(tmp_path / "lost.jsonl", log)
    assert cli("run", tmp_path / "lost.jsonl", "--out", tmp_path / "o") == 1
    err = one_line_error(capsys)
    assert "stopped after step 1 of 2" in err and "tracking lost at step 2" in err
    assert len(read_steps(tmp_path / "o" / "steps.csv")) == 1
    doc = json.loads((tmp_path / "o" / "best_map.json").read_text())
    assert doc["complete"] is False and doc["steps"] == 1 and "tracking lost" in doc["stopped"]

    log_path = tmp_path / "walk.npz"
    assert cli("simulate", "--steps", 30, "--out", log_path) == 0
    argv = ["run", log_path, "--out", tmp_path / "p", "--max-hypotheses", "1"]
    assert cli(*argv, "--on-limit", "raise") == 1
    assert "max_hypotheses" in one_line_error(capsys)


@pytest.mark.parametrize(
    "setup, fragment",
    [
        (lambda d: d / "missing.jsonl", "missing.jsonl"),
        (lambda d: write_lines(d, [START, STEP, "{"]), "bad.jsonl:3: not valid JSON"),
        (lambda d: write_lines(d, [START], name="log.csv"), "unknown log format '.csv'"),
        (lambda d: (d / "x.npz").write_bytes(b"PK\x03\x04junk") and d / "x.npz", "x.npz: not an"),
        (lambda d: (d / "dir.jsonl").mkdir() or d / "dir.jsonl", "Is a directory"),
        (
            lambda d: write_lines(d, [START.replace("{}", '{"edge_noise": -1}'), STEP]),
            "meta.edge_noise must be a variance > 0",
        ),
        (
            lambda d: write_lines(d, [START.replace("{}", '{"edge_noise": [0.1, 0.2]}'), STEP]),
            "edge",
        ),
    ],
)
def test_bad_files_exit_1_with_one_line(tmp_path, capsys, setup, fragment):
    path = setup(tmp_path)
    assert cli("run", path, "--out", tmp_path / "out") == 1
    assert fragment in one_line_error(capsys)


def test_unwritable_output_exits_1(tmp_path, capsys):
    log_path = tmp_path / "walk.jsonl"
    assert cli("simulate", "--steps", 3, "--out", log_path) == 0
    (tmp_path / "file").write_text("x")
    assert cli("run", log_path, "--out", tmp_path / "file") == 1
    assert "cannot create" in one_line_error(capsys)
    assert cli("simulate", "--out", tmp_path / "no" / "such" / "dir.jsonl") == 1
    assert "cannot write" in one_line_error(capsys)


@pytest.mark.parametrize(
    "argv",
    [
        ["run"],
        ["run", "log.jsonl"],
        ["run", "log.jsonl", "--out", "o", "--gate", "-1"],
        ["run", "log.jsonl", "--out", "o", "--gate", "abc"],
        ["run", "log.jsonl", "--out", "o", "--threshold", "1"],
        ["run", "log.jsonl", "--out", "o", "--edge-noise", "0"],
        ["run", "log.jsonl", "--out", "o", "--vertex-noise", "nan"],
        ["run", "log.jsonl", "--out", "o", "--max-hypotheses", "0"],
        ["run", "log.jsonl", "--out", "o", "--on-limit", "drop"],
        ["run", "log.jsonl", "--out", "o", "--bogus"],
        ["simulate"],
        ["simulate", "--out", "log.txt"],
        ["simulate", "--out", "log.jsonl", "--steps", "-1"],
        ["simulate", "--out", "log.jsonl", "--policy", "random"],
        ["simulate", "--out", "log.jsonl", "--edge-sd", "0"],
    ],
)
def test_bad_arguments_exit_2(tmp_path, capsys, argv):
    assert exit_code_of(*argv) == 2
    assert "usage:" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("command", ["run", "simulate"])
def test_help(capsys, command):
    assert exit_code_of(command, "--help") == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: topo-slam {command}")
    for option in ("--out", "--help"):
        assert option in out
    if command == "run":
        for option in ("--edge-noise", "--gate", "--threshold", "--no-planarity"):
            assert option in out
        assert "--max-hypotheses" in out and "--checkpoint" in out


# --------------------------------------------------------------------------------------
# Wrong turns: the per-step slip of the ground truth
# --------------------------------------------------------------------------------------


def slipping_walk(seed, n=6, steps=20, p_slip=0.5):
    rng = np.random.default_rng(seed)
    world = simulation.random_planar_world(rng, n, edge_values=[1.0, 2.0, 3.0])
    return world, simulation.random_walk(world, steps, rng, p_slip=p_slip)


@settings(max_examples=50)  # file writes sync to disk: keep this one short
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 7),
    steps=st.integers(0, 25),
    p_slip=st.sampled_from([0.3, 0.6, 0.95]),
)
def test_slipping_walks_round_trip_and_give_the_true_hypothesis(seed, n, steps, p_slip):
    world, walk = slipping_walk(seed, n, steps, p_slip)
    log = logs.from_walk(walk)
    assert np.array_equal(log.slips, walk.slips) and log.num_slips == np.count_nonzero(walk.slips)
    round_trips(log)
    assert log.to_walk() == walk
    for k in {0, steps // 2, steps}:
        assert logs.true_hypothesis(log, k) == simulation.true_hypothesis(world, walk, k)


def test_the_truth_needs_the_slips():
    # A walk that slips at a place it comes back to: ignoring the slips, the truth
    # contradicts itself; with them it is the simulator's.
    for seed in range(100):
        world, walk = slipping_walk(seed, n=4, steps=30)
        log = logs.from_walk(walk)
        if not log.num_slips:
            continue
        try:
            wrong = logs.true_hypothesis(dataclasses.replace(log, slips=None))
        except ValueError as exc:
            assert "ground truth" in str(exc)
            break
        assert wrong != simulation.true_hypothesis(world, walk)
    else:
        pytest.fail("ignoring the slips never contradicted the truth")
    assert logs.true_hypothesis(log) == simulation.true_hypothesis(world, walk)


def test_slips_are_written_only_for_wrong_turns(tmp_path):
    _, walk = slipping_walk(3, steps=40)
    log = logs.from_walk(walk)
    assert 0 < log.num_slips < len(log)
    logs.write_jsonl(tmp_path / "log.jsonl", log)
    records = [json.loads(line) for line in (tmp_path / "log.jsonl").read_text().splitlines()]
    assert "slip" not in records[0]
    assert [r.get("slip", 0) for r in records[1:]] == walk.slips.tolist()
    assert all(r["slip"] != 0 for r in records[1:] if "slip" in r)
    logs.write_npz(tmp_path / "log.npz", log)
    with np.load(tmp_path / "log.npz", allow_pickle=False) as z:
        assert z["slips"].dtype == np.int64 and z["slips"].tolist() == walk.slips.tolist()
    # Without a wrong turn the files are as before slips existed: no key, no array.
    plain = logs.from_walk(small_walk(8)[1])
    assert plain.num_slips == 0 and plain.slips.tolist() == [0] * 8
    logs.write_jsonl(tmp_path / "plain.jsonl", plain)
    assert "slip" not in (tmp_path / "plain.jsonl").read_text()
    logs.write_npz(tmp_path / "plain.npz", plain)
    with np.load(tmp_path / "plain.npz", allow_pickle=False) as z:
        assert sorted(z.files) == sorted(npz_arrays(plain))


def test_old_logs_read_as_without_wrong_turns(tmp_path):
    # Version-1 files written before slips existed: no 'slip' key, no 'slips' array.
    path = write_lines(
        tmp_path,
        [TSTART, TSTEP, TSTEP.replace('"true_vertex": 1', '"true_vertex": 0')],
        "old.jsonl",
    )
    log = logs.read_jsonl(path)
    assert log.slips.dtype == np.int64 and log.slips.tolist() == [0, 0] and log.num_slips == 0
    assert logs.true_hypothesis(log).num_vertices == 2
    plain = logs.read_jsonl(write_lines(tmp_path, [START, STEP], "plain.jsonl"))
    assert plain.slips is None and plain.num_slips == 0
    world, walk = small_walk(6)
    arrays = npz_arrays(logs.from_walk(walk))
    assert "slips" not in arrays
    np.savez(tmp_path / "old.npz", **arrays)
    back = logs.read_npz(tmp_path / "old.npz")
    assert back.slips.tolist() == [0] * 6 and back.to_walk() == walk
    assert logs.true_hypothesis(back) == simulation.true_hypothesis(world, walk)


def test_measurement_log_validates_slips():
    good = dict(
        initial_degree=3,
        initial_vertex_measurement=[1.0],
        us=[0, 1],
        degrees=[3, 3],
        edge_measurements=[[1.0], [1.0]],
        vertex_measurements=[[1.0], [1.0]],
        true_vertices=[0, 1, 0],
        true_slots=[0, 0, 1],
    )
    assert MeasurementLog(**good, slips=[1, -1]).slips.tolist() == [1, -1]
    assert MeasurementLog(**good).slips.tolist() == [0, 0]  # None: no wrong turns
    bad = [
        ([2, 0], "slips must be 0, \\+1 or -1, got 2 at index 0"),
        ([0, -2], "slips must be >= -1"),
        ([0], "slips must have length 2"),
        ([0.0, 1.0], "slips must hold integers"),
        ([True, False], "slips must hold integers"),
    ]
    for slips, fragment in bad:
        with pytest.raises(ValueError, match=fragment):
            MeasurementLog(**{**good, "slips": slips})
    no_truth = {**good, "true_vertices": None, "true_slots": None}
    assert MeasurementLog(**no_truth).slips is None
    assert MeasurementLog(**no_truth, slips=[0, 0]).slips is None  # zeros are dropped
    with pytest.raises(ValueError, match="slips belong to the ground truth"):
        MeasurementLog(**no_truth, slips=[0, 1])


@pytest.mark.parametrize(
    "lines, lineno, fragment",
    [
        ([TSTART, TSTEP[:-1] + ', "slip": 2}'], 2, "'slip' must be in -1..1, got 2"),
        ([TSTART, TSTEP[:-1] + ', "slip": -2}'], 2, "'slip' must be in -1..1, got -2"),
        ([TSTART, TSTEP[:-1] + ', "slip": true}'], 2, "'slip' must be an integer, got true"),
        ([TSTART, TSTEP[:-1] + ', "slip": 1.0}'], 2, "'slip' must be an integer, got 1.0"),
        ([START, STEP[:-1] + ', "slip": 1}'], 2, "'slip' but no ground truth"),
        ([START, STEP[:-1] + ', "slip": 0}'], 2, "'slip' but no ground truth"),
    ],
)
def test_bad_slip_names_its_line(tmp_path, lines, lineno, fragment):
    path = write_lines(tmp_path, lines)
    with pytest.raises(ValueError) as info:
        logs.read_jsonl(path)
    msg = str(info.value)
    assert msg.startswith(f"{path}:{lineno}: ") and fragment in msg, msg
    assert info.value.__cause__ is None


def test_simulate_with_wrong_turns(tmp_path, capsys):
    path = tmp_path / "walk.npz"
    assert cli("simulate", "--steps", 60, "--seed", 4, "--p-slip", "0.25", "--out", path) == 0
    world = simulation.default_world()
    walk = simulation.random_walk(
        world, 60, np.random.default_rng(4), policy="no_reversal", p_slip=0.25
    )
    log = logs.read_log(path)
    assert log.to_walk() == walk and log.num_slips > 0 and log.meta["p_slip"] == 0.25
    assert logs.true_hypothesis(log) == simulation.true_hypothesis(world, walk)
    assert f"p_slip 0.25: {log.num_slips} wrong turns" in capsys.readouterr().out
    # `run` says how many wrong turns the truth holds (its tracker does not model them).
    cli("run", path, "--out", tmp_path / "out", "--no-progress")
    assert f"ground truth yes ({log.num_slips} wrong turns)" in capsys.readouterr().out
    # --p-slip 0 writes exactly what no option writes: no slips, no meta key.
    for name, extra in (("a.jsonl", []), ("b.jsonl", ["--p-slip", "0"])):
        assert cli("simulate", "--steps", 30, "--out", tmp_path / name, *extra) == 0
    assert (tmp_path / "a.jsonl").read_bytes() == (tmp_path / "b.jsonl").read_bytes()
    assert "p_slip" not in logs.read_log(tmp_path / "a.jsonl").meta
    assert "slip" not in (tmp_path / "a.jsonl").read_text()


@pytest.mark.parametrize("value", ["1", "1.5", "-0.1", "nan", "inf", "often"])
def test_simulate_refuses_a_bad_p_slip(tmp_path, capsys, value):
    assert exit_code_of("simulate", "--out", tmp_path / "w.jsonl", "--p-slip", value) == 2
    assert "--p-slip" in capsys.readouterr().err
    assert not (tmp_path / "w.jsonl").exists()


def test_run_takes_a_preset_and_flags_override_it(tmp_path):
    log_path = tmp_path / "walk.jsonl"
    assert cli("simulate", "--steps", 20, "--seed", 3, "--out", log_path) == 0
    recommended = topo_slam.presets["recommended"]
    assert cli("run", log_path, "--out", tmp_path / "a", "--preset", "recommended") == 0
    doc = json.loads((tmp_path / "a" / "best_map.json").read_text())
    for keyword in ("gate", "posterior_threshold", "max_hypotheses"):
        assert doc["tracker"][keyword] == recommended[keyword], keyword
    argv = ["run", log_path, "--out", tmp_path / "b", "--preset", "recommended", "--gate", "16"]
    assert cli(*argv) == 0
    doc = json.loads((tmp_path / "b" / "best_map.json").read_text())
    assert doc["tracker"]["gate"] == 16.0
    assert doc["tracker"]["max_hypotheses"] == recommended["max_hypotheses"]
    with pytest.raises(SystemExit) as bad:
        cli("run", log_path, "--out", tmp_path / "c", "--preset", "best")
    assert bad.value.code == 2
