"""Measurement logs: what a robot sensed, stored as JSON Lines or NPZ, and run from a file.

A *log* holds the tracker's inputs (MODEL.md section 2): the start place's degree and
measurement, then per step ``k = 1..K`` the motion input ``u``, the degree seen at the
arrival place and the edge and vertex measurements ``z_e``, ``z_v``. It may also carry
free-form metadata and, for simulated walks, the ground truth (the world vertex and the
world slot the robot arrived by at every time ``0..K``, and per step the wrong turn taken,
if any: ``slips``). ``docs/log-format.md`` specifies both file formats:

- ``.jsonl``: a start record on the first non-blank line, then one step record per line;
  easy to write from any robot stack, append-friendly, readable in a text editor.
- ``.npz``: the same content as numpy arrays (``numpy.savez_compressed``, no pickles);
  compact and fast for long logs.

``read_log`` / ``write_log`` pick the format by suffix. Readers check everything and raise
``ValueError`` naming the file and, for JSON Lines, the line number (for NPZ, the array);
missing or unreadable files raise ``OSError``. Writers replace the destination atomically.

The ground truth alone (no world) fixes the true map of the explored part, so
``true_hypothesis(log)`` gives exactly the hypothesis a correct tracker must hold (MODEL.md
section 6), and ``topo-slam run`` says whether the most probable map is the true one.

Command line (``add_cli`` adds ``run``, ``add_simulate_cli`` adds ``simulate``)::

    topo-slam simulate --steps 200 --seed 0 --out walk.jsonl
    topo-slam run walk.jsonl --out results/
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import io
import json
import math
import operator
import os
import secrets
import sys
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import topo_slam
from topo_slam import argtypes, simulation

__all__ = [
    "FORMAT_VERSION",
    "MeasurementLog",
    "add_cli",
    "add_simulate_cli",
    "from_walk",
    "read_jsonl",
    "read_log",
    "read_npz",
    "run_log",
    "run_simulate",
    "true_hypothesis",
    "write_jsonl",
    "write_log",
    "write_npz",
]

FORMAT_VERSION = 1
NPZ_FORMAT = "topo_slam-log"
BEST_MAP_FORMAT = "topo_slam-best-map"
SUFFIXES = (".jsonl", ".npz")

_INT64_MIN = -(2**63)
_INT64_MAX = 2**63 - 1

# --------------------------------------------------------------------------------------
# The log
# --------------------------------------------------------------------------------------


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, copy=True)
    a.setflags(write=False)
    return a


def _scalar_int(value, name: str, lo: int) -> int:
    if isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    if isinstance(value, np.ndarray) and value.ndim == 0:
        value = value[()]
    try:
        value = operator.index(value)
    except TypeError:
        raise ValueError(f"{name} must be an integer, got {value!r}") from None
    if not lo <= value <= _INT64_MAX:
        raise ValueError(f"{name} must be in {lo}..{_INT64_MAX}, got {value}")
    return int(value)


def _int_array(value, name: str, length: int | None, lo: int | None) -> np.ndarray:
    """``value`` as a read-only 1-D int64 array (of ``length``), entries ``>= lo``."""
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ValueError(f"{name} must be a 1-D array of integers ({exc})") from None
    if arr.ndim != 1:
        raise ValueError(f"{name} must be 1-D, got shape {arr.shape}")
    if arr.size == 0:
        arr = arr.astype(np.int64)
    elif arr.dtype.kind not in "iu":
        raise ValueError(f"{name} must hold integers, got dtype {arr.dtype}")
    if arr.dtype.kind == "u" and arr.size and int(arr.max()) > _INT64_MAX:
        raise ValueError(f"{name} must hold 64-bit signed integers, got {int(arr.max())}")
    arr = arr.astype(np.int64)
    if length is not None and arr.shape[0] != length:
        raise ValueError(f"{name} must have length {length}, got {arr.shape[0]}")
    if lo is not None and arr.size and int(arr.min()) < lo:
        i = int(np.argmin(arr))
        raise ValueError(f"{name} must be >= {lo}, got {int(arr[i])} at index {i}")
    return _readonly(arr)


def _float_array(value, name: str, shape: tuple) -> np.ndarray:
    """``value`` as a read-only float64 array; ``shape`` entries may be None (any)."""
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ValueError(f"{name} must be an array of numbers ({exc})") from None
    if arr.size == 0:
        # An empty input takes the wanted shape when that is empty too (a log of 0 steps).
        own = arr.shape if arr.ndim == len(shape) else (0,) * len(shape)
        target = tuple(o if s is None else s for s, o in zip(shape, own))
        if math.prod(target) == 0:
            arr = arr.reshape(target)
    if arr.size and arr.dtype.kind not in "fiu":
        raise ValueError(f"{name} must hold real numbers, got dtype {arr.dtype}")
    try:
        arr = arr.astype(np.float64)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ValueError(f"{name} must hold real numbers ({exc})") from None
    want = "(" + ", ".join("n" if s is None else str(s) for s in shape) + ")"
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape)):
        raise ValueError(f"{name} must have shape {want}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        where = tuple(int(i) for i in np.argwhere(~np.isfinite(arr))[0])
        raise ValueError(f"{name} holds a non-finite value at index {where}")
    return _readonly(arr)


def _json_copy(value, name: str):
    try:
        text = json.dumps(value, allow_nan=False, ensure_ascii=False)
        text.encode("utf-8")  # lone surrogates cannot be written as UTF-8
        return json.loads(text)
    except (TypeError, ValueError, RecursionError) as exc:
        raise ValueError(
            f"{name} must be JSON-serialisable without NaN or infinity ({exc})"
        ) from None


@dataclass(frozen=True, eq=False)
class MeasurementLog:
    """The tracker's inputs over ``K`` steps, with optional metadata and ground truth.

    Step ``k = 1..K`` uses row ``k - 1`` of ``us``, ``degrees``, ``edge_measurements``
    ``(K, d_e)`` and ``vertex_measurements`` ``(K, d_v)``; ``d_v`` is the length of
    ``initial_vertex_measurement``. ``meta`` is any JSON object (stored as a copy).
    ``true_vertices`` / ``true_slots`` (both or neither, ``(K + 1,)``) are the world vertex
    and the world slot the robot arrived by at times ``0..K``, as in ``simulation.Walk``.
    ``slips`` ``(K,)`` belongs to the ground truth too: the offset (0, +1 or -1) of the slot
    the robot actually left by at each step relative to the intended ``(arrival + u) mod
    degree`` (``Walk.slips``, docs/beyond-the-paper.md). With the truth it is always an
    array (None or omitted: no wrong turns, all zeros); without the truth it is None (an
    all-zero array is accepted and dropped, anything else raises).
    A log with no steps has ``edge_measurements`` of shape ``(0, d_e)``; ``d_e`` is 0 when
    unknown. Arrays are stored read-only; invalid content raises ``ValueError``.
    """

    initial_degree: int
    initial_vertex_measurement: np.ndarray
    us: np.ndarray
    degrees: np.ndarray
    edge_measurements: np.ndarray
    vertex_measurements: np.ndarray
    meta: dict = field(default_factory=dict)
    true_vertices: np.ndarray | None = None
    true_slots: np.ndarray | None = None
    slips: np.ndarray | None = None

    def __post_init__(self):
        put = object.__setattr__
        put(self, "initial_degree", _scalar_int(self.initial_degree, "initial_degree", 1))
        z0 = _float_array(self.initial_vertex_measurement, "initial_vertex_measurement", (None,))
        if z0.size < 1:
            raise ValueError("initial_vertex_measurement must have at least one component")
        put(self, "initial_vertex_measurement", z0)
        us = _int_array(self.us, "us", None, None)
        k = len(us)
        put(self, "us", us)
        put(self, "degrees", _int_array(self.degrees, "degrees", k, 1))
        ze = _float_array(self.edge_measurements, "edge_measurements", (k, None))
        if k and ze.shape[1] < 1:
            raise ValueError(f"edge_measurements must have shape ({k}, d_e) with d_e >= 1")
        put(self, "edge_measurements", ze)
        put(
            self,
            "vertex_measurements",
            _float_array(self.vertex_measurements, "vertex_measurements", (k, z0.size)),
        )
        meta = {} if self.meta is None else self.meta
        if not isinstance(meta, dict):
            raise ValueError(f"meta must be a dict (a JSON object), got {type(meta).__name__}")
        put(self, "meta", _json_copy(meta, "meta"))
        if (self.true_vertices is None) != (self.true_slots is None):
            raise ValueError("true_vertices and true_slots must be given together")
        if self.true_vertices is not None:
            put(self, "true_vertices", _int_array(self.true_vertices, "true_vertices", k + 1, 0))
            put(self, "true_slots", _int_array(self.true_slots, "true_slots", k + 1, 0))
        if self.slips is not None or self.true_vertices is not None:
            slips = np.zeros(k, np.int64) if self.slips is None else self.slips
            slips = _int_array(slips, "slips", k, -1)
            if slips.size and int(slips.max()) > 1:
                i = int(np.argmax(slips))
                raise ValueError(f"slips must be 0, +1 or -1, got {int(slips[i])} at index {i}")
            if self.true_vertices is None:
                if np.any(slips):
                    raise ValueError(
                        "slips belong to the ground truth: give true_vertices and true_slots"
                    )
                slips = None
            put(self, "slips", slips)

    # --- sizes ------------------------------------------------------------------------

    def __len__(self) -> int:
        return len(self.us)

    @property
    def edge_dim(self) -> int:
        """``d_e`` (0 for a log without steps that does not know it)."""
        return int(self.edge_measurements.shape[1])

    @property
    def vertex_dim(self) -> int:
        return int(self.initial_vertex_measurement.shape[0])

    @property
    def has_truth(self) -> bool:
        return self.true_vertices is not None

    def _truth(self) -> tuple[np.ndarray, np.ndarray]:
        if self.true_vertices is None or self.true_slots is None:
            raise ValueError("the log has no ground truth (true_vertices / true_slots)")
        return self.true_vertices, self.true_slots

    def _slips(self) -> np.ndarray:
        """The slips of a log with ground truth (zeros if it has no wrong turns)."""
        if self.slips is None:  # only without the truth; __post_init__ fills it otherwise
            return np.zeros(len(self), dtype=np.int64)
        return self.slips

    @property
    def num_slips(self) -> int:
        """How many steps of the ground truth are wrong turns (0 without the truth)."""
        return 0 if self.slips is None else int(np.count_nonzero(self.slips))

    def steps(self):
        """Yield ``(u, degree, z_e, z_v)`` per step, as ``TopoSlam.step`` takes them."""
        for i in range(len(self)):
            yield (
                int(self.us[i]),
                int(self.degrees[i]),
                self.edge_measurements[i],
                self.vertex_measurements[i],
            )

    # --- comparison -------------------------------------------------------------------

    def __eq__(self, other):
        # The simulator's field-by-field equality: arrays compare by shape and value.
        return simulation._fields_equal(self, other)

    __hash__ = None  # type: ignore[assignment]

    def to_walk(self) -> simulation.Walk:
        """The log as a ``simulation.Walk``; needs the ground truth (``ValueError``
        otherwise). A log without steps and without ``d_e`` gets ``d_e = 1``."""
        tv, ts = self._truth()
        return simulation.Walk(
            initial_degree=self.initial_degree,
            initial_vertex_measurement=self.initial_vertex_measurement,
            us=self.us,
            degrees=self.degrees,
            edge_measurements=self._edge_rows(),
            vertex_measurements=self.vertex_measurements,
            true_vertices=tv,
            true_slots=ts,
            slips=self._slips(),
        )

    def _edge_rows(self) -> np.ndarray:
        if self.edge_dim:
            return self.edge_measurements
        return np.zeros((0, 1))


def from_walk(walk: simulation.Walk, meta: dict | None = None) -> MeasurementLog:
    """A log of a simulated walk, with its ground truth (wrong turns included)."""
    return MeasurementLog(
        initial_degree=walk.initial_degree,
        initial_vertex_measurement=walk.initial_vertex_measurement,
        us=walk.us,
        degrees=walk.degrees,
        edge_measurements=walk.edge_measurements,
        vertex_measurements=walk.vertex_measurements,
        meta={} if meta is None else meta,
        true_vertices=walk.true_vertices,
        true_slots=walk.true_slots,
        slips=walk.slips,
    )


# --------------------------------------------------------------------------------------
# Ground truth without a world
# --------------------------------------------------------------------------------------

# The completion world below has a slot for every corridor at every visited place.
_MAX_TRUTH_SLOTS = 10_000_000


def _completion(log: MeasurementLog):
    """A world that explains the log's true states, and the log as a walk in it.

    The visited world vertices (relabelled ``0..n-1`` in order of first visit) with the
    degrees the log saw, joined where the robot went; every slot never traversed gets a
    fresh degree-1 vertex. The true hypothesis depends only on the traversed part, so
    ``simulation.true_hypothesis`` on this world is the true hypothesis of the real one.
    Returns ``(world, walk, labels)``; ``labels[i]`` is the log's id of vertex ``i``.
    """
    true_vertices, true_slots = log._truth()
    tv = [int(v) for v in true_vertices]
    ts = [int(s) for s in true_slots]
    seen_deg = [log.initial_degree] + [int(d) for d in log.degrees]
    index: dict[int, int] = {}
    labels: list[int] = []
    deg: list[int] = []
    first: list[int] = []
    for k, (v, d) in enumerate(zip(tv, seen_deg)):
        if v not in index:
            index[v] = len(labels)
            labels.append(v)
            deg.append(d)
            first.append(k)
        elif deg[index[v]] != d:
            raise ValueError(
                f"ground truth: true vertex {v} has degree {deg[index[v]]} at time"
                f" {first[index[v]]} but {d} at time {k}"
            )
        if not ts[k] < d:
            raise ValueError(
                f"ground truth: time {k}: true slot {ts[k]} is out of range at true vertex"
                f" {v} (degree {d})"
            )
    if sum(deg) > _MAX_TRUTH_SLOTS:
        raise ValueError("ground truth: the visited places have too many corridors to check")
    rows: list[list[Any]] = [[None] * d for d in deg]  # (vertex, slot) twins once joined
    slips = log._slips()
    for i, (u, slip) in enumerate(zip(log.us.tolist(), slips.tolist())):
        x, a = index[tv[i]], ts[i]
        beta = (a + u + slip) % deg[x]  # the slot actually left by
        y, t = index[tv[i + 1]], ts[i + 1]
        if (x, beta) == (y, t):
            raise ValueError(
                f"ground truth: step {i + 1} leaves true vertex {tv[i]} by slot {beta} and"
                " arrives by the same slot"
            )
        for (p, q), (r, s) in (((x, beta), (y, t)), ((y, t), (x, beta))):
            if rows[p][q] is not None and rows[p][q] != (r, s):
                w, z = rows[p][q]
                raise ValueError(
                    f"ground truth: step {i + 1}: slot {q} of true vertex {labels[p]} leads to"
                    f" slot {s} of true vertex {labels[r]}, but earlier to slot {z} of true"
                    f" vertex {labels[w]}"
                )
            rows[p][q] = (r, s)
    n = len(rows)
    for x in range(n):
        for s, twin in enumerate(rows[x]):
            if twin is None:
                rows[x][s] = (len(rows), 0)
                rows.append([(x, s)])
    num_edges = sum(len(r) for r in rows) // 2
    world = simulation.World(
        tuple(tuple(r) for r in rows),
        np.zeros((num_edges, max(log.edge_dim, 1))),
        np.zeros((len(rows), log.vertex_dim)),
    )
    walk = simulation.Walk(
        initial_degree=log.initial_degree,
        initial_vertex_measurement=log.initial_vertex_measurement,
        us=log.us,
        degrees=log.degrees,
        edge_measurements=log._edge_rows(),
        vertex_measurements=log.vertex_measurements,
        true_vertices=np.array([index[v] for v in tv], dtype=np.int64),
        true_slots=np.array(ts, dtype=np.int64),
        slips=slips,
    )
    return world, walk, labels


def true_hypothesis(log: MeasurementLog, k: int | None = None) -> simulation.TrueHypothesis:
    """The true hypothesis after the first ``k`` steps (default all), from the log alone.

    Equal, field for field, to ``simulation.true_hypothesis(world, walk, k)`` for the world
    the log was recorded in (``world_vertex`` holds the log's true vertex ids). Raises
    ``ValueError`` if the log has no ground truth or its true states contradict each other
    (a place seen with two degrees, a slot leading to two places, a slot out of range).
    """
    if not log.has_truth:
        raise ValueError("the log has no ground truth (true_vertices / true_slots)")
    world, walk, labels = _completion(log)
    th = simulation.true_hypothesis(world, walk, k)
    return dataclasses.replace(th, world_vertex=tuple(labels[v] for v in th.world_vertex))


# --------------------------------------------------------------------------------------
# Atomic writes
# --------------------------------------------------------------------------------------


def _atomic_write(path, write) -> None:
    """Call ``write(binary_file)`` on a temporary file beside ``path``, then rename it
    over ``path``. On any failure the temporary file is removed and ``path`` untouched."""
    path = Path(path)
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
    while True:
        tmp = path.with_name(f".{path.name}.{secrets.token_hex(6)}.tmp")
        try:
            # Mode 0o666 minus the umask, as for any new file (not mkstemp's 0o600).
            fd = os.open(tmp, flags, 0o666)
            break
        except FileExistsError:
            continue
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    if hasattr(os, "O_DIRECTORY"):
        try:
            dfd = os.open(path.parent, os.O_RDONLY | os.O_DIRECTORY)
        except OSError:
            return
        try:
            os.fsync(dfd)
        except OSError:
            pass
        finally:
            os.close(dfd)


def _write_text(path, text: str) -> None:
    _atomic_write(path, lambda f: f.write(text.encode("utf-8")))


# --------------------------------------------------------------------------------------
# JSON Lines
# --------------------------------------------------------------------------------------


def _dumps(obj) -> str:
    return json.dumps(obj, allow_nan=False, ensure_ascii=False)


def _jsonl_lines(log: MeasurementLog):
    start = {
        "type": "start",
        "version": FORMAT_VERSION,
        "initial_degree": log.initial_degree,
        "initial_vertex_measurement": [float(x) for x in log.initial_vertex_measurement],
    }
    if log.edge_dim:
        start["edge_dim"] = log.edge_dim
    truth = log._truth() if log.has_truth else None
    if truth is not None:
        start["true_vertex"] = int(truth[0][0])
        start["true_slot"] = int(truth[1][0])
    start["meta"] = log.meta
    yield _dumps(start)
    us, degrees = log.us.tolist(), log.degrees.tolist()
    ze, zv = log.edge_measurements.tolist(), log.vertex_measurements.tolist()
    tv, ts = (truth[0].tolist(), truth[1].tolist()) if truth is not None else ([], [])
    slips = log._slips().tolist()
    for i in range(len(log)):
        rec = {"type": "step", "u": us[i], "degree": degrees[i], "z_e": ze[i], "z_v": zv[i]}
        if truth is not None:
            rec["true_vertex"] = tv[i + 1]
            rec["true_slot"] = ts[i + 1]
            if slips[i]:  # written only for a wrong turn; absent means 0
                rec["slip"] = slips[i]
        yield _dumps(rec)


def write_jsonl(path, log: MeasurementLog) -> None:
    """Write ``log`` as JSON Lines (UTF-8, ``\\n`` line ends), replacing ``path``
    atomically. Floats are written in shortest round-trip form: they read back bit for
    bit."""

    def write(f):
        buf = io.TextIOWrapper(f, encoding="utf-8", newline="\n", write_through=True)
        for line in _jsonl_lines(log):
            buf.write(line)
            buf.write("\n")
        buf.flush()
        buf.detach()

    _atomic_write(path, write)


class _LineError(ValueError):
    """Bad content on one line; the reader adds the file name and line number."""


def _reject_constant(name: str):
    raise _LineError(f"{name} is not allowed (numbers must be finite)")


def _parse_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise _LineError(f"number {text} is out of range (numbers must be finite)")
    return value


def _no_duplicates(pairs):
    obj = {}
    for key, value in pairs:
        if key in obj:
            raise _LineError(f"duplicate key {key!r}")
        obj[key] = value
    return obj


def _show(value) -> str:
    try:
        text = json.dumps(value)
    except (TypeError, ValueError):
        text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _get(rec: dict, key: str, what: str):
    if key not in rec:
        raise _LineError(f"{what} has no {key!r}")
    return rec[key]


def _json_int(value, key: str, lo: int = _INT64_MIN, hi: int = _INT64_MAX) -> int:
    # JSON true/false arrive as bool, a subclass of int; 2.0 arrives as a float.
    if isinstance(value, bool) or not isinstance(value, int):
        raise _LineError(f"{key!r} must be an integer, got {_show(value)}")
    if not lo <= value <= hi:
        raise _LineError(f"{key!r} must be in {lo}..{hi}, got {value}")
    return value


def _json_vector(value, key: str) -> list[float]:
    if not isinstance(value, list):
        raise _LineError(f"{key!r} must be an array of numbers, got {_show(value)}")
    if not value:
        raise _LineError(f"{key!r} must have at least one component")
    out = []
    for i, x in enumerate(value):
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            raise _LineError(f"{key!r}[{i}] must be a number, got {_show(x)}")
        try:
            x = float(x)
        except OverflowError:
            x = math.inf
        if not math.isfinite(x):
            raise _LineError(f"{key!r}[{i}] must be a finite number")
        out.append(x)
    return out


def _truth_pair(rec: dict, what: str, expected: bool | None):
    """``(true_vertex, true_slot)`` or None; both or neither, as the start record says."""
    has_v, has_s = "true_vertex" in rec, "true_slot" in rec
    if has_v != has_s:
        given, missing = ("true_vertex", "true_slot") if has_v else ("true_slot", "true_vertex")
        raise _LineError(f"{what} has {given!r} but no {missing!r}")
    if expected is not None and has_v != expected:
        if expected:
            raise _LineError(
                f"{what} has no 'true_vertex'/'true_slot', but the start record does"
                " (ground truth must be on every line or on none)"
            )
        raise _LineError(
            f"{what} has 'true_vertex'/'true_slot', but the start record does not"
            " (ground truth must be on every line or on none)"
        )
    if not has_v:
        return None
    return _json_int(rec["true_vertex"], "true_vertex", 0), _json_int(
        rec["true_slot"], "true_slot", 0
    )


def read_jsonl(path) -> MeasurementLog:
    """Read a JSON Lines log (``docs/log-format.md``).

    Raises ``ValueError`` ``"PATH:LINE: what is wrong"`` for bad content (not UTF-8, not
    JSON, NaN/Infinity, duplicate keys, a missing key, a wrong type such as ``true`` or
    ``2.0`` where an integer belongs, a non-finite or out-of-range number, dimensions that
    differ from earlier lines, a step before the start record, a second start record, an
    unknown record type, a newer version, a ``slip`` other than -1, 0 or 1 or in a log
    without ground truth), ``OSError`` if the file cannot be read.
    """
    path = Path(path)
    data = path.read_bytes()
    start_line = None
    d0 = 0
    z0: list[float] = []
    meta: dict = {}
    truth0 = None
    d_e = None
    d_e_line = None
    us: list[int] = []
    degrees: list[int] = []
    ze: list[list[float]] = []
    zv: list[list[float]] = []
    tv: list[int] = []
    ts: list[int] = []
    slips: list[int] = []
    for lineno, raw in enumerate(data.split(b"\n"), start=1):
        if not raw.strip():
            continue
        try:
            try:
                text = raw.decode("utf-8-sig" if lineno == 1 else "utf-8")
            except UnicodeDecodeError as exc:
                raise _LineError(f"not UTF-8 text (bad byte at column {exc.start + 1})") from None
            try:
                rec = json.loads(
                    text,
                    parse_constant=_reject_constant,
                    parse_float=_parse_float,
                    object_pairs_hook=_no_duplicates,
                )
            except _LineError:
                raise
            except json.JSONDecodeError as exc:
                raise _LineError(f"not valid JSON: {exc.msg} (column {exc.colno})") from None
            except (ValueError, RecursionError) as exc:
                raise _LineError(f"not valid JSON: {exc}") from None
            if not isinstance(rec, dict):
                raise _LineError(f"a record must be a JSON object, got {_show(rec)}")
            kind = rec.get("type")
            if "type" not in rec:
                raise _LineError("record has no 'type' (expected 'start' or 'step')")
            if kind == "start":
                if start_line is not None:
                    raise _LineError(
                        f"a second start record (the start record is line {start_line});"
                        " a file holds one log"
                    )
                version = _json_int(_get(rec, "version", "the start record"), "version", 1)
                if version > FORMAT_VERSION:
                    raise _LineError(
                        f"log version {version} is newer than this reader supports"
                        f" ({FORMAT_VERSION}); upgrade topo_slam"
                    )
                d0 = _json_int(_get(rec, "initial_degree", "the start record"), "initial_degree", 1)
                z0 = _json_vector(
                    _get(rec, "initial_vertex_measurement", "the start record"),
                    "initial_vertex_measurement",
                )
                if "edge_dim" in rec:
                    d_e = _json_int(rec["edge_dim"], "edge_dim", 1)
                    d_e_line = lineno
                meta = rec.get("meta", {})
                if not isinstance(meta, dict):
                    raise _LineError(f"'meta' must be a JSON object, got {_show(meta)}")
                truth0 = _truth_pair(rec, "the start record", None)
                if truth0 is not None:
                    tv.append(truth0[0])
                    ts.append(truth0[1])
                start_line = lineno
            elif kind == "step":
                if start_line is None:
                    raise _LineError(
                        "a step record before the start record (the first record must"
                        ' have "type": "start")'
                    )
                what = "step record"
                u = _json_int(_get(rec, "u", what), "u")
                degree = _json_int(_get(rec, "degree", what), "degree", 1)
                z_e = _json_vector(_get(rec, "z_e", what), "z_e")
                z_v = _json_vector(_get(rec, "z_v", what), "z_v")
                if d_e is None:
                    d_e, d_e_line = len(z_e), lineno
                elif len(z_e) != d_e:
                    raise _LineError(
                        f"'z_e' has {len(z_e)} components, but line {d_e_line} fixed the"
                        f" edge dimension at {d_e}"
                    )
                if len(z_v) != len(z0):
                    raise _LineError(
                        f"'z_v' has {len(z_v)} components, but the start record's"
                        f" initial_vertex_measurement (line {start_line}) has {len(z0)}"
                    )
                truth = _truth_pair(rec, what, truth0 is not None)
                slip = 0
                if "slip" in rec:
                    if truth is None:
                        raise _LineError(
                            "step record has 'slip' but no ground truth ('slip' belongs to"
                            " the ground truth: 'true_vertex'/'true_slot')"
                        )
                    slip = _json_int(rec["slip"], "slip", -1, 1)
                us.append(u)
                degrees.append(degree)
                ze.append(z_e)
                zv.append(z_v)
                if truth is not None:
                    tv.append(truth[0])
                    ts.append(truth[1])
                    slips.append(slip)
            elif isinstance(kind, str):
                raise _LineError(f"unknown record type {kind!r} (expected 'start' or 'step')")
            else:
                raise _LineError(f"'type' must be a string, got {_show(kind)}")
        except _LineError as exc:
            raise ValueError(f"{path}:{lineno}: {exc}") from None
    if start_line is None:
        raise ValueError(f"{path}: no start record (the file is empty or blank)")
    k = len(us)
    try:
        return MeasurementLog(
            initial_degree=d0,
            initial_vertex_measurement=np.array(z0, dtype=np.float64),
            us=np.array(us, dtype=np.int64),
            degrees=np.array(degrees, dtype=np.int64),
            edge_measurements=np.array(ze, dtype=np.float64).reshape(k, d_e or 0),
            vertex_measurements=np.array(zv, dtype=np.float64).reshape(k, len(z0)),
            meta=meta,
            true_vertices=None if truth0 is None else np.array(tv, dtype=np.int64),
            true_slots=None if truth0 is None else np.array(ts, dtype=np.int64),
            slips=None if truth0 is None else np.array(slips, dtype=np.int64),
        )
    except ValueError as exc:  # every field was checked line by line; kept as a guard
        raise ValueError(f"{path}: {exc}") from None


# --------------------------------------------------------------------------------------
# NPZ
# --------------------------------------------------------------------------------------

_NPZ_REQUIRED = (
    "format",
    "version",
    "initial_degree",
    "initial_vertex_measurement",
    "us",
    "degrees",
    "edge_measurements",
    "vertex_measurements",
)


_NPZ_OPTIONAL = ("meta", "true_vertices", "true_slots", "slips")
_NPZ_FIELDS = frozenset(_NPZ_REQUIRED) | frozenset(_NPZ_OPTIONAL)


def write_npz(path, log: MeasurementLog) -> None:
    """Write ``log`` as a compressed NPZ archive (no pickles), replacing ``path``
    atomically."""
    arrays: dict[str, Any] = {
        "format": np.array(NPZ_FORMAT),
        "version": np.array(FORMAT_VERSION, dtype=np.int64),
        "initial_degree": np.array(log.initial_degree, dtype=np.int64),
        "initial_vertex_measurement": log.initial_vertex_measurement,
        "us": log.us,
        "degrees": log.degrees,
        "edge_measurements": log.edge_measurements,
        "vertex_measurements": log.vertex_measurements,
        "meta": np.array(_dumps(log.meta)),
    }
    if log.has_truth:
        arrays["true_vertices"], arrays["true_slots"] = log._truth()
        if log.num_slips:  # written only when there is a wrong turn; absent means zeros
            arrays["slips"] = log._slips()
    _atomic_write(path, lambda f: np.savez_compressed(f, **arrays))


def _npz_text(arr: np.ndarray, name: str) -> str:
    if arr.ndim != 0 or arr.dtype.kind != "U":
        raise ValueError(f"array {name!r} must be a 0-d string, got dtype {arr.dtype}")
    return str(arr[()])


def _npz_scalar_int(arr: np.ndarray, name: str) -> int:
    if arr.ndim != 0 or arr.dtype.kind not in "iu":
        raise ValueError(
            f"array {name!r} must be a 0-d integer, got shape {arr.shape} dtype {arr.dtype}"
        )
    return int(arr[()])


def read_npz(path) -> MeasurementLog:
    """Read an NPZ log (``docs/log-format.md``).

    Raises ``ValueError`` ``"PATH: ..."`` naming the array for bad content (not an NPZ
    archive, truncated or damaged, a missing array, a wrong dtype or shape, non-finite
    values, a newer version), ``OSError`` if the file cannot be opened.
    """
    path = Path(path)
    with open(path, "rb") as f:
        arrays: dict[str, np.ndarray] = {}
        try:
            npz = np.load(f, allow_pickle=False)
        except Exception as exc:  # numpy/zipfile raise many kinds; none may escape raw
            raise ValueError(f"{path}: not an NPZ log archive ({_one_line(exc)})") from None
        if not isinstance(npz, np.lib.npyio.NpzFile):
            raise ValueError(f"{path}: not an NPZ log archive (a single .npy array)")
        with npz:
            names = set(npz.files)
            for name in _NPZ_REQUIRED:
                if name not in names:
                    raise ValueError(f"{path}: missing array {name!r}")
            wanted = list(_NPZ_REQUIRED) + [n for n in _NPZ_OPTIONAL if n in names]
            for name in wanted:
                try:
                    arrays[name] = npz[name]
                except Exception as exc:
                    raise ValueError(
                        f"{path}: array {name!r} cannot be read; the file is truncated or"
                        f" damaged ({_one_line(exc)})"
                    ) from None
    try:
        fmt = _npz_text(arrays["format"], "format")
        if fmt != NPZ_FORMAT:
            raise ValueError(f"array 'format' is {fmt!r}, expected {NPZ_FORMAT!r}")
        version = _npz_scalar_int(arrays["version"], "version")
        if version < 1:
            raise ValueError(f"array 'version' must be >= 1, got {version}")
        if version > FORMAT_VERSION:
            raise ValueError(
                f"log version {version} is newer than this reader supports ({FORMAT_VERSION});"
                " upgrade topo_slam"
            )
        meta = {}
        if "meta" in arrays:
            try:
                meta = json.loads(
                    _npz_text(arrays["meta"], "meta"),
                    parse_constant=_reject_constant,
                    object_pairs_hook=_no_duplicates,
                )
            except (ValueError, RecursionError) as exc:
                raise ValueError(f"array 'meta' is not valid JSON ({_one_line(exc)})") from None
            if not isinstance(meta, dict):
                raise ValueError("array 'meta' must hold a JSON object")
        if ("true_vertices" in arrays) != ("true_slots" in arrays):
            raise ValueError("arrays 'true_vertices' and 'true_slots' must be present together")
        if "slips" in arrays and "true_vertices" not in arrays:
            raise ValueError(
                "array 'slips' belongs to the ground truth: 'true_vertices' and 'true_slots'"
                " are missing"
            )
        for name in ("us", "degrees", "true_vertices", "true_slots", "slips"):
            if name in arrays and arrays[name].dtype.kind == "b":
                raise ValueError(f"array {name!r} must hold integers, got dtype bool")
        for name in ("initial_vertex_measurement", "edge_measurements", "vertex_measurements"):
            if arrays[name].dtype.kind not in "fiu":
                raise ValueError(f"array {name!r} must hold real numbers, got {arrays[name].dtype}")
        return MeasurementLog(
            initial_degree=_npz_scalar_int(arrays["initial_degree"], "initial_degree"),
            initial_vertex_measurement=arrays["initial_vertex_measurement"],
            us=arrays["us"],
            degrees=arrays["degrees"],
            edge_measurements=arrays["edge_measurements"],
            vertex_measurements=arrays["vertex_measurements"],
            meta=meta,
            true_vertices=arrays.get("true_vertices"),
            true_slots=arrays.get("true_slots"),
            slips=arrays.get("slips"),
        )
    except ValueError as exc:
        msg = str(exc)
        name, _, rest = msg.partition(" ")
        if name in _NPZ_FIELDS:  # MeasurementLog's messages start with the field name
            msg = f"array {name!r}: {rest}"
        raise ValueError(f"{path}: {msg}") from None


# --------------------------------------------------------------------------------------
# By suffix
# --------------------------------------------------------------------------------------


def _format_of(path) -> str:
    suffix = Path(path).suffix.lower()
    if suffix not in SUFFIXES:
        raise ValueError(
            f"{path}: unknown log format {suffix or '(no suffix)'!r}; use a .jsonl or .npz file"
        )
    return suffix


def read_log(path) -> MeasurementLog:
    """``read_jsonl`` or ``read_npz`` by the suffix (``.jsonl`` / ``.npz``)."""
    return read_jsonl(path) if _format_of(path) == ".jsonl" else read_npz(path)


def write_log(path, log: MeasurementLog) -> None:
    """``write_jsonl`` or ``write_npz`` by the suffix (``.jsonl`` / ``.npz``)."""
    if _format_of(path) == ".jsonl":
        write_jsonl(path, log)
    else:
        write_npz(path, log)


# --------------------------------------------------------------------------------------
# Command line: argument types (a bad value makes argparse exit with code 2)
# --------------------------------------------------------------------------------------

PROG = "topo-slam"
DEFAULT_NOISE = 0.01  # variance (sd 0.1), when neither the option nor the log gives one


def _log_path(text: str) -> str:
    if Path(text).suffix.lower() not in SUFFIXES:
        raise argparse.ArgumentTypeError(f"must end in .jsonl or .npz, got {text!r}")
    return text


def _one_line(exc) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def _fail(prog: str, message) -> int:
    print(f"{prog}: {_one_line(message)}", file=sys.stderr)
    return 1


# --------------------------------------------------------------------------------------
# topo-slam run
# --------------------------------------------------------------------------------------

STEP_COLUMNS = (
    "step",
    "u",
    "degree",
    "created",
    "pruned_degree",
    "pruned_gate",
    "pruned_planarity",
    "pruned_posterior",
    "pruned_limit",
    "leaves",
    "best_posterior",
    "best_log_posterior",
    "best_log_likelihood",
    "best_vertices",
    "best_edges",
)


def add_cli(subparsers) -> None:
    """Add ``run`` to an argparse subparsers action (sets ``run=run_log``)."""
    p = subparsers.add_parser(
        "run",
        help="run the tracker on a measurement log and write its results",
        description=(
            "Read a measurement log (LOG.jsonl or LOG.npz, docs/log-format.md), track it"
            " step by step and write DIR/steps.csv (one row per step: the step report,"
            " leaves and the most probable hypothesis' posterior and size) and"
            " DIR/best_map.json (the most probable map: slots, edges, means, counts,"
            " posterior, state). When the log carries ground truth, also say whether the"
            " most probable map is the true one (exact comparison of map and state)."
            " Exit status: 0 done, 1 bad or unreadable log, unwritable output or tracking"
            " lost (what was tracked up to then is still written), 2 bad arguments."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("log", metavar="LOG", help="measurement log, .jsonl or .npz")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    p.add_argument(
        "--edge-noise",
        type=argtypes.positive_float,
        default=None,
        metavar="V",
        help="variance of the edge measurements (default: the log's meta.edge_noise,"
        f" else {DEFAULT_NOISE:g})",
    )
    p.add_argument(
        "--vertex-noise",
        type=argtypes.positive_float,
        default=None,
        metavar="V",
        help="variance of the vertex measurements (default: the log's meta.vertex_noise,"
        f" else {DEFAULT_NOISE:g})",
    )
    p.add_argument(
        "--gate",
        type=argtypes.gate,
        default=16.0,
        metavar="G|none",
        help="gate on the squared Mahalanobis distance (16 = 4 sigma), 'none' disables",
    )
    p.add_argument(
        "--threshold",
        type=argtypes.threshold,
        default=1e-6,
        metavar="T",
        help="drop leaves with posterior below this (0 disables)",
    )
    p.add_argument(
        "--no-planarity", action="store_true", help="switch the edge-ordered planarity test off"
    )
    p.add_argument(
        "--max-hypotheses",
        type=argtypes.int_at_least(1),
        default=None,
        metavar="N",
        help="keep at most N leaves after each step (default: no limit)",
    )
    p.add_argument(
        "--on-limit",
        choices=("keep_best", "raise"),
        default="keep_best",
        help="with --max-hypotheses: keep the N most probable, or stop with exit status 1",
    )
    p.add_argument(
        "--p-slip",
        type=argtypes.probability,
        default=0.0,
        metavar="P",
        help="probability of a wrong turn (leaving by a neighbouring slot) the tracker models",
    )
    p.add_argument(
        "--likelihood",
        choices=("paper", "predictive"),
        default="paper",
        help="the paper's likelihood, or full Gaussian densities with fitted priors",
    )
    p.add_argument(
        "--revival",
        type=argtypes.int_at_least(1),
        default=None,
        metavar="B",
        help="keep B dropped branches and revive the best when no leaf survives",
    )
    p.add_argument(
        "--collapse",
        type=argtypes.positive_float,
        default=None,
        metavar="C",
        help="with --revival: also revive when the best leaf loses more than C in a step",
    )
    p.add_argument(
        "--threads",
        type=argtypes.int_at_least(1),
        default=None,
        metavar="N",
        help="threads for large steps (default: one per core; results do not depend on it)",
    )
    p.add_argument(
        "--checkpoint",
        action="store_true",
        help="also save the whole tracker to DIR/tracker.ckpt (TopoSlam.load reads it)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.set_defaults(run=run_log)


def _noise_from_meta(meta: dict, key: str):
    """``meta[key]`` as the tracker takes it: a variance or a list (diagonal)."""
    value = meta[key]
    if isinstance(value, list) and value:
        ok = all(
            not isinstance(x, bool) and isinstance(x, (int, float)) and math.isfinite(x) and x > 0
            for x in value
        )
        if ok:
            return [float(x) for x in value]
    elif not isinstance(value, bool) and isinstance(value, (int, float)):
        if math.isfinite(value) and value > 0:
            return float(value)
    raise ValueError(
        f"meta.{key} must be a variance > 0 or a list of them, got {_show(value)}"
        f" (or pass --{key.replace('_', '-')})"
    )


def _fmt_noise(value) -> str:
    if isinstance(value, list):
        return "[" + ", ".join(f"{x:g}" for x in value) + "]"
    return f"{value:g}"


def _matrix(a) -> list:
    return [[float(x) for x in row] for row in np.asarray(a, dtype=np.float64)]


def _hypothesis_json(h) -> dict:
    return {
        "posterior": float(h.posterior),
        "log_posterior": float(h.log_posterior),
        "log_likelihood": float(h.log_likelihood),
        "state": {"vertex": int(h.vertex), "arrival_edge": int(h.arrival_edge)},
        "num_vertices": int(h.num_vertices),
        "num_edges": int(h.num_edges),
        "degrees": [int(d) for d in h.degrees],
        "slots": [
            [None if twin is None else [int(twin[0]), int(twin[1])] for twin in row]
            for row in h.slots
        ],
        "edges": [[int(v) for v in e] for e in h.edges],
        "edge_means": _matrix(h.edge_means),
        "edge_counts": [int(c) for c in h.edge_counts],
        "vertex_means": _matrix(h.vertex_means),
        "vertex_counts": [int(c) for c in h.vertex_counts],
    }


def _truth_json(slam, best, truth: simulation.TrueHypothesis) -> dict:
    key = truth.key()
    rank = posterior = None
    if best.key() == key:
        rank, posterior = 1, float(best.posterior)
    else:
        for r, h in enumerate(slam.hypotheses(), start=1):
            if h.key() == key:
                rank, posterior = r, float(h.posterior)
                break
    return {
        "is_true": rank == 1,
        "rank": rank,
        "posterior": posterior,
        "state": {"vertex": truth.vertex, "arrival_edge": truth.arrival_edge},
        "num_vertices": truth.num_vertices,
        "num_edges": truth.num_edges,
        "slots": [[None if t is None else list(t) for t in row] for row in truth.slots],
        "edges": [list(e) for e in truth.edges],
        "world_vertex": list(truth.world_vertex),
    }


def _json_object_text(doc: dict) -> str:
    """One key per line, each value compact: readable and still small."""
    items = (f" {json.dumps(k)}: {json.dumps(v, allow_nan=False)}" for k, v in doc.items())
    return "{\n" + ",\n".join(items) + "\n}\n"


def _csv_text(rows: list[list]) -> str:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(STEP_COLUMNS)
    writer.writerows(rows)
    return buf.getvalue()


def run_log(args: argparse.Namespace) -> int:
    """Run ``topo-slam run``; returns the exit code (0 ok, 1 error)."""
    prog = f"{PROG} run"
    out = sys.stdout
    try:
        log = read_log(args.log)
    except (OSError, ValueError) as exc:
        return _fail(prog, exc)

    noise = {}
    source = {}
    for key in ("edge_noise", "vertex_noise"):
        given = getattr(args, key)
        if given is not None:
            noise[key], source[key] = given, "option"
        elif key in log.meta:
            try:
                noise[key], source[key] = _noise_from_meta(log.meta, key), "log"
            except ValueError as exc:
                return _fail(prog, f"{args.log}: {exc}")
        else:
            noise[key], source[key] = DEFAULT_NOISE, "default"

    truth = None
    if log.has_truth:
        try:  # before tracking, so that a contradictory truth fails at once
            truth = true_hypothesis(log)
        except ValueError as exc:
            return _fail(prog, f"{args.log}: {exc}")

    try:
        slam = topo_slam.TopoSlam(
            log.initial_degree,
            log.initial_vertex_measurement,
            edge_noise=noise["edge_noise"],
            vertex_noise=noise["vertex_noise"],
            gate=args.gate,
            posterior_threshold=args.threshold,
            planarity=not args.no_planarity,
            max_hypotheses=args.max_hypotheses,
            on_limit=args.on_limit,
            p_slip=args.p_slip,
            likelihood=args.likelihood,
            revival=args.revival,
            collapse=args.collapse,
            threads=args.threads,
        )
    except (TypeError, ValueError) as exc:
        return _fail(prog, f"{args.log}: {exc}")

    outdir = Path(args.out)
    try:
        outdir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return _fail(prog, f"cannot create {outdir}: {exc}")

    slipped = f" ({log.num_slips} wrong turns)" if log.num_slips else ""
    print(
        f"log: {args.log}: {len(log)} steps, edge dim {log.edge_dim}, vertex dim"
        f" {log.vertex_dim}, ground truth {'yes' if log.has_truth else 'no'}{slipped}",
        file=out,
    )
    print(
        f"tracker: edge_noise {_fmt_noise(noise['edge_noise'])} ({source['edge_noise']}),"
        f" vertex_noise {_fmt_noise(noise['vertex_noise'])} ({source['vertex_noise']}),"
        f" gate {'none' if args.gate is None else f'{args.gate:g}'}, posterior threshold"
        f" {args.threshold:g}, planarity test {'off' if args.no_planarity else 'on'},"
        f" max hypotheses {args.max_hypotheses or 'none'}",
        file=out,
    )

    from tqdm import tqdm

    rows: list[list] = []
    stopped = None
    cut = 0
    bar = tqdm(
        total=len(log),
        desc="tracking",
        unit="step",
        file=sys.stderr,
        disable=args.no_progress or not sys.stderr.isatty(),
        leave=False,
    )
    try:
        with warnings.catch_warnings():
            # keep_best warns at every cutting step; the total is reported once below.
            warnings.filterwarnings("ignore", message="max_hypotheses cut", category=RuntimeWarning)
            for k, (u, degree, z_e, z_v) in enumerate(log.steps(), start=1):
                try:
                    report = slam.step(u, degree, z_e, z_v)
                except (topo_slam.TrackingLost, topo_slam.HypothesisLimitExceeded) as exc:
                    stopped = _one_line(exc)
                    break
                except (TypeError, ValueError, OverflowError) as exc:
                    stopped = f"step {k}: the tracker rejects it: {_one_line(exc)}"
                    break
                best = slam.best()
                cut += report.pruned_limit
                rows.append(
                    [
                        report.step,
                        u,
                        degree,
                        report.created,
                        report.pruned_degree,
                        report.pruned_gate,
                        report.pruned_planarity,
                        report.pruned_posterior,
                        report.pruned_limit,
                        report.leaves,
                        repr(float(best.posterior)),
                        repr(float(best.log_posterior)),
                        repr(float(best.log_likelihood)),
                        best.num_vertices,
                        best.num_edges,
                    ]
                )
                bar.update()
    finally:
        bar.close()

    done = slam.k
    best = slam.best()
    steps_path = outdir / "steps.csv"
    map_path = outdir / "best_map.json"
    doc = {
        "format": BEST_MAP_FORMAT,
        "version": 1,
        "log": str(args.log),
        "steps": done,
        "log_steps": len(log),
        "complete": stopped is None,
        "stopped": stopped,
        "leaves": len(slam),
        **_hypothesis_json(best),
        "tracker": {
            "edge_noise": noise["edge_noise"],
            "vertex_noise": noise["vertex_noise"],
            "gate": args.gate,
            "posterior_threshold": args.threshold,
            "planarity": not args.no_planarity,
            "max_hypotheses": args.max_hypotheses,
            "on_limit": args.on_limit,
            "p_slip": args.p_slip,
            "likelihood": args.likelihood,
            "revival": args.revival,
            "collapse": args.collapse,
        },
        "truth": None,
    }
    if truth is not None:
        if done < len(log):
            truth = true_hypothesis(log, done)
        doc["truth"] = _truth_json(slam, best, truth)
    try:
        _write_text(steps_path, _csv_text(rows))
        print(f"wrote {steps_path} ({len(rows)} steps)", file=out)
        _write_text(map_path, _json_object_text(doc))
        print(f"wrote {map_path}", file=out)
        if args.checkpoint:
            ckpt = outdir / "tracker.ckpt"
            slam.save(ckpt)
            print(f"wrote {ckpt} (tracker after step {done})", file=out)
    except (OSError, ValueError) as exc:
        return _fail(prog, f"cannot write to {outdir}: {exc}")

    print(
        f"most probable map after {done} steps: {best.num_vertices} vertices,"
        f" {best.num_edges} edges, robot at vertex {best.vertex} (arrived by slot"
        f" {best.arrival_edge}); posterior {best.posterior:.6g}; leaves {len(slam)}",
        file=out,
    )
    if cut:
        print(f"max hypotheses: {cut} hypotheses cut in all (pruned_limit)", file=out)
    if truth is not None:
        t = doc["truth"]
        if t["is_true"]:
            print("verdict: the most probable map IS the true map (map and state match)", file=out)
        else:
            where = "lost: not among the leaves" if t["rank"] is None else f"rank {t['rank']}"
            print(f"verdict: the most probable map is NOT the true map (truth {where})", file=out)
    if stopped is not None:
        return _fail(prog, f"stopped after step {done} of {len(log)}: {stopped}")
    return 0


# --------------------------------------------------------------------------------------
# topo-slam simulate
# --------------------------------------------------------------------------------------


def add_simulate_cli(subparsers) -> None:
    """Add ``simulate`` to an argparse subparsers action (sets ``run=run_simulate``)."""
    p = subparsers.add_parser(
        "simulate",
        help="write a simulated measurement log of the built-in office floor",
        description=(
            "Simulate a random walk through the built-in office floor"
            " (simulation.default_world()) and write it as a measurement log with ground"
            " truth (.jsonl or .npz by the suffix of LOG, docs/log-format.md). The log's"
            " meta records the noise variances, which `topo-slam run` then uses by"
            " default. With --p-slip the robot sometimes takes a wrong turn; the ground"
            " truth records it (per step 'slip'). Exit status: 0 done, 1 cannot write,"
            " 2 bad arguments."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--steps", type=argtypes.int_at_least(0), default=200, help="edges to traverse")
    p.add_argument(
        "--seed", type=argtypes.int_at_least(0), default=0, help="seed of numpy.random.default_rng"
    )
    p.add_argument(
        "--out", required=True, type=_log_path, metavar="LOG", help="log file, .jsonl or .npz"
    )
    p.add_argument(
        "--edge-sd",
        type=argtypes.positive_float,
        default=0.1,
        help="noise sd of the edge lengths (m)",
    )
    p.add_argument(
        "--vertex-sd",
        type=argtypes.positive_float,
        default=0.1,
        help="noise sd of the clearances (m)",
    )
    p.add_argument(
        "--policy",
        choices=("uniform", "no_reversal"),
        default="no_reversal",
        help="how the simulated robot picks its next corridor",
    )
    p.add_argument(
        "--p-slip",
        type=argtypes.probability,
        default=0.0,
        metavar="P",
        help="probability of a wrong turn per step, in [0, 1): the robot reports the"
        " intended u but leaves by a neighbouring corridor (recorded in the ground truth)",
    )
    p.set_defaults(run=run_simulate)


def simulate_log(
    steps: int, seed: int, *, edge_sd=0.1, vertex_sd=0.1, policy="no_reversal", p_slip=0.0
):
    """The log ``topo-slam simulate`` writes: a walk in the default world, with truth.

    ``p_slip > 0`` simulates wrong turns (``simulation.random_walk``) and records it in
    ``meta.p_slip``; with ``p_slip == 0`` the log is as without the option."""
    world = simulation.default_world()
    walk = simulation.random_walk(
        world,
        steps,
        np.random.default_rng(seed),
        edge_sd=edge_sd,
        vertex_sd=vertex_sd,
        policy=policy,
        p_slip=p_slip,
    )
    meta = {
        "source": "topo-slam simulate",
        "world": "default",
        "steps": steps,
        "seed": seed,
        "policy": policy,
        "edge_sd": edge_sd,
        "vertex_sd": vertex_sd,
        "edge_noise": edge_sd**2,
        "vertex_noise": vertex_sd**2,
    }
    if p_slip:
        meta["p_slip"] = p_slip
    return from_walk(walk, meta)


def run_simulate(args: argparse.Namespace) -> int:
    """Run ``topo-slam simulate``; returns the exit code (0 ok, 1 error)."""
    prog = f"{PROG} simulate"
    p_slip = getattr(args, "p_slip", 0.0)
    log = simulate_log(
        args.steps,
        args.seed,
        edge_sd=args.edge_sd,
        vertex_sd=args.vertex_sd,
        policy=args.policy,
        p_slip=p_slip,
    )
    try:
        write_log(args.out, log)
    except (OSError, ValueError) as exc:
        return _fail(prog, f"cannot write {args.out}: {exc}")
    slipped = f", p_slip {p_slip:g}: {log.num_slips} wrong turns" if p_slip else ""
    print(
        f"wrote {args.out}: {len(log)} steps in the default world (seed {args.seed}, policy"
        f" {args.policy}{slipped}), with ground truth",
        file=sys.stdout,
    )
    return 0
