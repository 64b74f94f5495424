"""Measurement logs: what a robot sensed, stored as JSON Lines or NPZ.

A *log* holds the tracker's inputs (MODEL.md section 2): the start place's degree and
measurement, then per step ``k = 1..K`` the motion input ``u``, the degree seen at the
arrival place and the edge and vertex measurements ``z_e``, ``z_v``. It may also carry
free-form metadata and, for simulated walks, the ground truth (the world vertex and the
world slot the robot arrived by at every time ``0..K``, and per step the wrong turn taken,
if any: ``slips``), and what a robot senses beyond the paper's measurements: its odometry
pose and distance counter and the junction angles at every place (docs/model.md 8.10,
8.11). ``docs/log-format.md`` specifies both file formats:

- ``.jsonl``: a start record on the first non-blank line, then one step record per line;
  easy to write from any robot stack, append-friendly, readable in a text editor.
- ``.npz``: the same content as numpy arrays (``numpy.savez_compressed``, no pickles);
  compact and fast for long logs.

``read_log`` / ``write_log`` pick the format by suffix. Readers check everything and raise
``ValueError`` naming the file and, for JSON Lines, the line number (for NPZ, the array);
missing or unreadable files raise ``OSError``. Writers replace the destination atomically.

The ground truth alone (no world) fixes the true map of the explored part, so
``simulation.true_hypothesis_from_states(log)`` gives exactly the hypothesis a correct
tracker must hold (MODEL.md section 6); ``topo-slam run`` says whether the most probable
map is the true one.
"""

from __future__ import annotations

import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from topo_slam._arrays import INT64_MAX, INT64_MIN
from topo_slam.io.files import atomic_write, one_line, show
from topo_slam.simulation.odometry import junction_offsets
from topo_slam.simulation.walk import Steps, Walk

__all__ = [
    "FORMAT_VERSION",
    "GEOMETRY_FIELDS",
    "NPZ_FORMAT",
    "SUFFIXES",
    "MeasurementLog",
    "from_walk",
    "log_format",
    "read_jsonl",
    "read_log",
    "read_npz",
    "write_jsonl",
    "write_log",
    "write_npz",
]

FORMAT_VERSION = 1
NPZ_FORMAT = "topo_slam-log"
SUFFIXES = (".jsonl", ".npz")
# The optional geometry inputs (docs/model.md 8.10, 8.11), in the order of the fields.
GEOMETRY_FIELDS = ("odometry", "distance", "junction_angles")

# --------------------------------------------------------------------------------------
# The log
# --------------------------------------------------------------------------------------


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
class MeasurementLog(Steps):
    """The tracker's inputs over ``K`` steps (``Steps``), with optional metadata and ground
    truth.

    ``meta`` is any JSON object (stored as a copy). ``true_vertices`` / ``true_slots``
    (both or neither, ``(K + 1,)``) are the world vertex and the world slot the robot
    arrived by at times ``0..K``, as in ``simulation.Walk``. ``slips`` ``(K,)`` belongs to
    the ground truth too: the offset (0, +1 or -1) of the slot the robot actually left by
    at each step relative to the intended ``(arrival + u) mod degree`` (``Walk.slips``,
    docs/beyond-the-paper.md). With the truth it is always an array (None or omitted: no
    wrong turns, all zeros); without the truth it is None (an all-zero array is accepted
    and dropped, anything else raises). A log with no steps has ``edge_measurements`` of
    shape ``(0, d_e)``; ``d_e`` is 0 when unknown. ``odometry``, ``distance`` and
    ``junction_angles`` are the optional geometry inputs, as in ``simulation.Walk``
    (``Steps._checked_geometry``); None without. Invalid content raises ``ValueError``.
    """

    meta: dict = field(default_factory=dict)
    true_vertices: np.ndarray | None = None
    true_slots: np.ndarray | None = None
    slips: np.ndarray | None = None
    odometry: np.ndarray | None = None
    distance: np.ndarray | None = None
    junction_angles: np.ndarray | None = None

    def __post_init__(self):
        super().__post_init__()
        meta = {} if self.meta is None else self.meta
        if not isinstance(meta, dict):
            raise ValueError(f"meta must be a dict (a JSON object), got {type(meta).__name__}")
        object.__setattr__(self, "meta", _json_copy(meta, "meta"))
        truth = self._checked_truth(self.true_vertices, self.true_slots, self.slips)
        for name, value in zip(("true_vertices", "true_slots", "slips"), truth):
            object.__setattr__(self, name, value)
        geometry = self._checked_geometry(self.odometry, self.distance, self.junction_angles)
        for name, value in zip(GEOMETRY_FIELDS, geometry):
            object.__setattr__(self, name, value)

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

    __hash__ = None  # type: ignore[assignment]

    def to_walk(self) -> Walk:
        """The log as a ``simulation.Walk``; needs the ground truth (``ValueError``
        otherwise). A log without steps and without ``d_e`` gets ``d_e = 1``."""
        tv, ts = self._truth()
        inputs = self.inputs()
        if not self.edge_dim:
            inputs["edge_measurements"] = np.zeros((0, 1))
        return Walk(
            **inputs,
            true_vertices=tv,
            true_slots=ts,
            slips=self._slips(),
            **{name: getattr(self, name) for name in GEOMETRY_FIELDS},
        )


def from_walk(walk: Walk, meta: dict | None = None) -> MeasurementLog:
    """A log of a simulated walk, with its ground truth (wrong turns included) and its
    odometry and junction angles, if it has them."""
    return MeasurementLog(
        **walk.inputs(),
        meta={} if meta is None else meta,
        true_vertices=walk.true_vertices,
        true_slots=walk.true_slots,
        slips=walk.slips,
        **{name: getattr(walk, name) for name in GEOMETRY_FIELDS},
    )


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
    geometry = _geometry_per_time(log)
    start.update(geometry[0])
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
        rec.update(geometry[i + 1])
        yield _dumps(rec)


def _geometry_per_time(log: MeasurementLog) -> list[dict]:
    """The keys ``odometry``, ``distance`` and ``junction_angles`` of each record (times
    ``0..K``), only those the log has (so a log without them is written as before)."""
    out: list[dict] = [{} for _ in range(len(log) + 1)]
    if log.odometry is not None and log.distance is not None:
        for rec, pose, s in zip(out, log.odometry.tolist(), log.distance.tolist()):
            rec["odometry"], rec["distance"] = pose, s
    if log.junction_angles is not None:
        angles = log.junction_angles.tolist()
        offsets = junction_offsets(log.initial_degree, log.degrees).tolist()
        for k, rec in enumerate(out):
            rec["junction_angles"] = angles[offsets[k] : offsets[k + 1]]
    return out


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

    atomic_write(path, write)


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


def _get(rec: dict, key: str, what: str):
    if key not in rec:
        raise _LineError(f"{what} has no {key!r}")
    return rec[key]


def _json_int(value, key: str, lo: int = INT64_MIN, hi: int = INT64_MAX) -> int:
    # JSON true/false arrive as bool, a subclass of int; 2.0 arrives as a float.
    if isinstance(value, bool) or not isinstance(value, int):
        raise _LineError(f"{key!r} must be an integer, got {show(value)}")
    if not lo <= value <= hi:
        raise _LineError(f"{key!r} must be in {lo}..{hi}, got {value}")
    return value


def _json_vector(value, key: str) -> list[float]:
    if not isinstance(value, list):
        raise _LineError(f"{key!r} must be an array of numbers, got {show(value)}")
    if not value:
        raise _LineError(f"{key!r} must have at least one component")
    out = []
    for i, x in enumerate(value):
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            raise _LineError(f"{key!r}[{i}] must be a number, got {show(x)}")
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


def _json_real(value, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _LineError(f"{key!r} must be a number, got {show(value)}")
    try:
        x = float(value)
    except OverflowError:
        x = math.inf
    if not math.isfinite(x):
        raise _LineError(f"{key!r} must be a finite number")
    return x


class _GeometryLines:
    """The optional keys ``odometry``/``distance`` and ``junction_angles`` of a JSON Lines
    log, read line by line: the start record decides which a log has, every step must
    then have the same."""

    def __init__(self):
        self.has = {"odometry": False, "junction_angles": False}
        self.poses: list[list[float]] = []
        self.distances: list[float] = []
        self.angles: list[float] = []

    def read(self, rec: dict, what: str, degree: int, start: bool) -> None:
        if ("odometry" in rec) != ("distance" in rec):
            given, missing = (
                ("odometry", "distance") if "odometry" in rec else ("distance", "odometry")
            )
            raise _LineError(f"{what} has {given!r} but no {missing!r}")
        for key in self.has:
            if start:
                self.has[key] = key in rec
            elif (key in rec) != self.has[key]:
                where = "does" if self.has[key] else "does not"
                raise _LineError(
                    f"{what} {'lacks' if self.has[key] else 'has'} {key!r}, but the start record"
                    f" {where} ({key!r} must be on every line or on none)"
                )
        if self.has["odometry"]:
            pose = _json_vector(rec["odometry"], "odometry")
            if len(pose) != 3:
                raise _LineError(
                    f"'odometry' must be a pose [x, y, theta], got {len(pose)} numbers"
                )
            s = _json_real(rec["distance"], "distance")
            if self.distances and not s > self.distances[-1]:
                raise _LineError(
                    f"'distance' must increase strictly (every step drives a corridor), got {s!r}"
                    f" after {self.distances[-1]!r}"
                )
            self.poses.append(pose)
            self.distances.append(s)
        if self.has["junction_angles"]:
            angles = _json_vector(rec["junction_angles"], "junction_angles")
            if len(angles) != degree:
                raise _LineError(
                    f"'junction_angles' has {len(angles)} angles, but the place has degree {degree}"
                )
            if abs(math.fsum(angles) - 2.0 * math.pi) > 1e-6:
                raise _LineError(f"'junction_angles' sum to {math.fsum(angles)!r}, not 2 pi")
            self.angles.extend(angles)

    def fields(self) -> dict:
        """The MeasurementLog fields (None for what the log does not have)."""
        odometry = self.has["odometry"]
        return {
            "odometry": np.array(self.poses, dtype=np.float64) if odometry else None,
            "distance": np.array(self.distances, dtype=np.float64) if odometry else None,
            "junction_angles": (
                np.array(self.angles, dtype=np.float64) if self.has["junction_angles"] else None
            ),
        }


def read_jsonl(path) -> MeasurementLog:
    """Read a JSON Lines log (``docs/log-format.md``).

    Raises ``ValueError`` ``"PATH:LINE: what is wrong"`` for bad content (not UTF-8, not
    JSON, NaN/Infinity, duplicate keys, a missing key, a wrong type such as ``true`` or
    ``2.0`` where an integer belongs, a non-finite or out-of-range number, dimensions that
    differ from earlier lines, a step before the start record, a second start record, an
    unknown record type, a newer version, a ``slip`` other than -1, 0 or 1 or in a log
    without ground truth, ``odometry``/``distance``/``junction_angles`` on some lines but
    not on others or not as docs/log-format.md says), ``OSError`` if the file cannot be
    read.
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
    geometry = _GeometryLines()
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
                raise _LineError(f"a record must be a JSON object, got {show(rec)}")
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
                    raise _LineError(f"'meta' must be a JSON object, got {show(meta)}")
                truth0 = _truth_pair(rec, "the start record", None)
                geometry.read(rec, "the start record", d0, start=True)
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
                geometry.read(rec, what, degree, start=False)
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
                raise _LineError(f"'type' must be a string, got {show(kind)}")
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
            **geometry.fields(),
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


_NPZ_OPTIONAL = ("meta", "true_vertices", "true_slots", "slips") + GEOMETRY_FIELDS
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
    for name in GEOMETRY_FIELDS:  # written only when the log has them
        if getattr(log, name) is not None:
            arrays[name] = getattr(log, name)
    atomic_write(path, lambda f: np.savez_compressed(f, **arrays))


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
    values, a newer version, only one of ``odometry``/``distance``), ``OSError`` if the
    file cannot be opened.
    """
    path = Path(path)
    with open(path, "rb") as f:
        arrays: dict[str, np.ndarray] = {}
        try:
            npz = np.load(f, allow_pickle=False)
        except Exception as exc:  # numpy/zipfile raise many kinds; none may escape raw
            raise ValueError(f"{path}: not an NPZ log archive ({one_line(exc)})") from None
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
                        f" damaged ({one_line(exc)})"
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
                raise ValueError(f"array 'meta' is not valid JSON ({one_line(exc)})") from None
            if not isinstance(meta, dict):
                raise ValueError("array 'meta' must hold a JSON object")
        if ("true_vertices" in arrays) != ("true_slots" in arrays):
            raise ValueError("arrays 'true_vertices' and 'true_slots' must be present together")
        if "slips" in arrays and "true_vertices" not in arrays:
            raise ValueError(
                "array 'slips' belongs to the ground truth: 'true_vertices' and 'true_slots'"
                " are missing"
            )
        if ("odometry" in arrays) != ("distance" in arrays):
            raise ValueError("arrays 'odometry' and 'distance' must be present together")
        for name in ("us", "degrees", "true_vertices", "true_slots", "slips"):
            if name in arrays and arrays[name].dtype.kind == "b":
                raise ValueError(f"array {name!r} must hold integers, got dtype bool")
        for name in (
            "initial_vertex_measurement",
            "edge_measurements",
            "vertex_measurements",
        ) + GEOMETRY_FIELDS:
            if name in arrays and arrays[name].dtype.kind not in "fiu":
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
            **{name: arrays.get(name) for name in GEOMETRY_FIELDS},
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


def log_format(path) -> str:
    """The suffix of a log file name (``.jsonl`` or ``.npz``); ValueError for another."""
    suffix = Path(path).suffix.lower()
    if suffix not in SUFFIXES:
        raise ValueError(
            f"{path}: unknown log format {suffix or '(no suffix)'!r}; use a .jsonl or .npz file"
        )
    return suffix


def read_log(path) -> MeasurementLog:
    """``read_jsonl`` or ``read_npz`` by the suffix (``.jsonl`` / ``.npz``)."""
    return read_jsonl(path) if log_format(path) == ".jsonl" else read_npz(path)


def write_log(path, log: MeasurementLog) -> None:
    """``write_jsonl`` or ``write_npz`` by the suffix (``.jsonl`` / ``.npz``)."""
    if log_format(path) == ".jsonl":
        write_jsonl(path, log)
    else:
        write_npz(path, log)
