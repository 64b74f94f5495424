"""CARMEN log files (the Radish data sets) -> ``Recording``.

One record a line, fields separated by white space; gzip-compressed or plain text (told by
the content, not the name). Read:

- ``ODOM x y theta tv rv accel timestamp ...``: an odometry reading. A *corrected* log
  (grid-based SLAM re-run over the raw data) re-bases the odometry on the corrected pose
  after most scans, by an ``ODOM`` line with timestamp 0: the increment that ends on such a
  line is a correction, not motion. The raw odometry is the chain of the other increments,
  each taken in the frame of the line before it.
- ``FLASER n r_1 .. r_n x y theta odom_x odom_y odom_theta timestamp ...``: a front laser
  scan with the laser's (corrected) pose; ``n`` beams counter-clockwise from -90 degrees,
  spaced by ``PARAM laser_front_laser_resolution`` (degrees) if the log gives it, else 180
  degrees over ``n`` beams (``n - 1`` gaps for odd ``n``, the 181- and 361-beam layouts).
- ``ROBOTLASER1 type start fov resolution max_range accuracy remission_mode n r_1 .. r_n
  m e_1 .. e_m laser_x laser_y laser_theta robot_x robot_y robot_theta tv rv
  forward_safety side_safety turn_axis timestamp ...``: the same, with its own layout;
  used when a log has no ``FLASER`` line (where both exist they describe one laser).
- Comments (``#``), ``PARAM``, ``NEFF``, ``SYNC`` and every other record are skipped.

A log without ``ODOM`` lines takes the odometry fields of its laser lines instead.
A malformed line raises ``ValueError("PATH:LINE: ...")``, except a last line cut off
(the file ends within it, as when a recording stops), which is dropped with a warning; an
empty file, or one with no laser record, raises one ``ValueError`` saying so. Text that is
not UTF-8 is read as Latin-1 (older logs' comments and host names), unless it holds NUL
bytes (a binary file).
"""

from __future__ import annotations

import gzip
import math
import warnings
import zlib
from pathlib import Path

import numpy as np

from topo_slam.robot.recording import Recording, between, integrate

__all__ = ["DEFAULT_MAX_RANGE", "read_carmen"]

# SICK LMS lasers report "no return" as 81.83 .. 81.91 m; anything from here on is none.
DEFAULT_MAX_RANGE = 80.0


class _Bad(ValueError):
    """A malformed line; the reader adds the file and line number."""


def _floats(tokens, what: str, finite: bool = True) -> np.ndarray:
    try:
        arr = np.array(tokens, dtype=np.float64)
    except ValueError:
        bad = next(t for t in tokens if not _is_number(t))
        raise _Bad(f"{what}: {bad!r} is not a number") from None
    if finite and not np.all(np.isfinite(arr)):
        raise _Bad(f"{what}: must be finite")
    return arr


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _count(token: str, what: str) -> int:
    try:
        n = int(token)
    except ValueError:
        raise _Bad(f"{what} must be an integer, got {token!r}") from None
    if n < 1:
        raise _Bad(f"{what} must be >= 1, got {n}")
    return n


def _need(tokens, n: int, kind: str) -> None:
    if len(tokens) < n:
        raise _Bad(f"{kind} needs at least {n} fields, got {len(tokens)}")


def _parse_odom(tokens):
    _need(tokens, 8, "ODOM")
    v = _floats(tokens[1:8], "ODOM x y theta tv rv accel timestamp")
    return v[:3], v[6]


def _parse_flaser(tokens):
    _need(tokens, 2, "FLASER")
    n = _count(tokens[1], "FLASER's beam count")
    _need(tokens, 2 + n + 7, f"FLASER with {n} beams")
    ranges = _floats(tokens[2 : 2 + n], "FLASER ranges", finite=False)
    rest = _floats(tokens[2 + n : 2 + n + 7], "FLASER pose, odometry and timestamp")
    return {"n": n, "ranges": ranges, "pose": rest[:3], "odom": rest[3:6], "time": rest[6]}


def _parse_robotlaser(tokens):
    _need(tokens, 9, "ROBOTLASER1")
    head = _floats(tokens[2:6], "ROBOTLASER1 start_angle fov resolution max_range")
    n = _count(tokens[8], "ROBOTLASER1's beam count")
    _need(tokens, 9 + n + 1, f"ROBOTLASER1 with {n} beams")
    ranges = _floats(tokens[9 : 9 + n], "ROBOTLASER1 ranges", finite=False)
    try:
        m = int(tokens[9 + n])
    except ValueError:
        raise _Bad(
            f"ROBOTLASER1's remission count must be an integer, got {tokens[9 + n]!r}"
        ) from None
    if m < 0:
        raise _Bad(f"ROBOTLASER1's remission count must be >= 0, got {m}")
    at = 10 + n + m
    _need(tokens, at + 12, f"ROBOTLASER1 with {n} beams and {m} remissions")
    poses = _floats(tokens[at : at + 6], "ROBOTLASER1 laser and robot poses")
    time = _floats(tokens[at + 11 : at + 12], "ROBOTLASER1 timestamp")[0]
    layout = (head[0], head[2], n)
    return {
        "n": n,
        "ranges": ranges,
        "pose": poses[:3],
        "odom": poses[3:6],
        "time": time,
        "layout": layout,
        "max_range": head[3],
    }


def _read_text(path: Path) -> str:
    data = path.read_bytes()
    if data[:2] == b"\x1f\x8b":
        try:
            data = gzip.decompress(data)
        except (OSError, EOFError, zlib.error) as exc:
            raise ValueError(f"{path}: damaged gzip data ({exc})") from None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        # Every record is ASCII; an older log's comment or host name may be Latin-1.
        if b"\x00" in data:
            raise ValueError(
                f"{path}: not a CARMEN log: not text (byte {exc.start} is not UTF-8)"
            ) from None
        return data.decode("latin-1")


def read_carmen(path, *, max_range: float | None = None) -> Recording:
    """Read a CARMEN log (plain or gzip) into a ``Recording`` (see the module docstring).

    ``max_range``: readings at or beyond it are no return; default ``PARAM
    robot_front_laser_max`` (FLASER) or the line's own maximum (ROBOTLASER1), at most
    ``DEFAULT_MAX_RANGE`` for ROBOTLASER1 (a field of 81.9 m would count SICK's no-return
    readings as returns). ``Recording.source`` counts the records read and skipped.
    """
    path = Path(path)
    text = _read_text(path)
    lines_in = text.splitlines()
    # A last line the file ends within, as when the recording was stopped while writing.
    cut = len(lines_in) if lines_in and not text.endswith(("\n", "\r")) else None
    params: dict[str, str] = {}
    odom_poses, odom_times, odom_rebase = [], [], []
    odom_before: dict[str, list[int]] = {"FLASER": [], "ROBOTLASER1": []}  # ODOMs before each scan
    scans: dict[str, list[dict]] = {"FLASER": [], "ROBOTLASER1": []}
    skipped: dict[str, int] = {}
    first_record: tuple[int, str] | None = None
    for lineno, line in enumerate(lines_in, start=1):
        tokens = line.split()
        if not tokens or tokens[0].startswith("#"):
            continue
        kind = tokens[0]
        if first_record is None:
            first_record = (lineno, line.strip()[:40])
        try:
            if kind == "ODOM":
                pose, stamp = _parse_odom(tokens)
                odom_poses.append(pose)
                odom_times.append(stamp)
                odom_rebase.append(stamp == 0.0)
            elif kind in scans:
                scan = (_parse_flaser if kind == "FLASER" else _parse_robotlaser)(tokens)
                scan["line"] = lineno
                scans[kind].append(scan)
                odom_before[kind].append(len(odom_poses))
            else:
                if kind == "PARAM" and len(tokens) >= 3:
                    params[tokens[1]] = tokens[2]
                skipped[kind] = skipped.get(kind, 0) + 1
        except _Bad as exc:
            if lineno == cut:
                warnings.warn(
                    f"{path}:{lineno}: the last line is cut off ({exc}); it is dropped",
                    RuntimeWarning,
                    stacklevel=2,
                )
                continue
            raise ValueError(f"{path}:{lineno}: {exc}") from None
    if first_record is None:
        raise ValueError(f"{path}: empty: no CARMEN record")
    kind = "FLASER" if scans["FLASER"] else "ROBOTLASER1"
    lines = scans[kind]
    if not lines:
        lineno, start = first_record
        raise ValueError(
            f"{path}: not a CARMEN laser log: no FLASER or ROBOTLASER1 record"
            f" (first record, line {lineno}: {start!r})"
        )
    if kind == "FLASER" and scans["ROBOTLASER1"]:
        skipped["ROBOTLASER1"] = len(scans["ROBOTLASER1"])

    n = lines[0]["n"]
    if kind == "FLASER":
        res = _param_float(params, "laser_front_laser_resolution", path)
        step = math.radians(res) if res else math.pi / (n - 1 if n % 2 and n > 1 else n)
        if res and min(abs(res * (n - 1) - 180.0), abs(res * n - 180.0)) > res:
            warnings.warn(
                f"{path}: PARAM laser_front_laser_resolution {res:g} deg spreads the"
                f" {n} beams of a FLASER over {res * (n - 1):g} deg, not the 180 of a front"
                " laser: is the parameter the log's? (the beams are read from -90 deg)",
                RuntimeWarning,
                stacklevel=2,
            )
        angles = -math.pi / 2 + step * np.arange(n)
        default_max = _param_float(params, "robot_front_laser_max", path) or DEFAULT_MAX_RANGE
        for scan in lines:
            if scan["n"] != n:
                raise ValueError(
                    f"{path}:{scan['line']}: FLASER has {scan['n']} beams, the first had {n}"
                )
    else:
        start, step, _ = lines[0]["layout"]
        angles = start + step * np.arange(n)
        field = lines[0]["max_range"]
        default_max = min(field, DEFAULT_MAX_RANGE) if field > 0 else DEFAULT_MAX_RANGE
        for scan in lines:
            if scan["layout"] != lines[0]["layout"]:
                raise ValueError(
                    f"{path}:{scan['line']}: ROBOTLASER1 beam layout (start, resolution,"
                    f" count) {scan['layout']} differs from the first line's"
                    f" {lines[0]['layout']}"
                )

    if odom_poses:
        odometry, times, before = _raw_odometry(
            np.array(odom_poses), np.array(odom_times), np.array(odom_rebase, dtype=bool)
        )
        # The last reading before each scan, in file order (timestamps jitter).
        idx = before[np.array(odom_before[kind], dtype=np.int64)] - 1
        scan_odom = np.clip(idx, 0, len(odometry) - 1)
        odometry_from = "ODOM"
    else:
        odometry = np.array([s["odom"] for s in lines])
        times = np.array([s["time"] for s in lines])
        scan_odom = np.arange(len(lines))
        odometry_from = f"{kind} odometry fields"
    return Recording(
        odom_times=times,
        odometry=odometry,
        scan_times=np.array([s["time"] for s in lines]),
        poses=np.array([s["pose"] for s in lines]),
        scan_odom=scan_odom,
        ranges=np.array([s["ranges"] for s in lines]),
        angles=angles,
        max_range=default_max if max_range is None else max_range,
        source={
            "format": "carmen",
            "path": str(path),
            "laser": kind,
            "scans": len(lines),
            "odometry": odometry_from,
            "odometry_readings": int(len(odometry)),
            "rebasings": int(np.count_nonzero(odom_rebase)),
            "skipped": dict(sorted(skipped.items())),
        },
    )


def _param_float(params: dict, key: str, path: Path) -> float | None:
    if key not in params:
        return None
    try:
        value = float(params[key])
    except ValueError:
        raise ValueError(f"{path}: PARAM {key} must be a number, got {params[key]!r}") from None
    return value if math.isfinite(value) and value > 0 else None


def _raw_odometry(poses: np.ndarray, times: np.ndarray, rebase: np.ndarray):
    """ODOM lines -> (raw poses, times, readings before each line).

    Every line but a re-basing one is a reading; its increment is the motion from the line
    before it (any line: after a re-basing, the odometry continues from the corrected
    pose). The first line is the start of the chain.
    """
    inc = np.zeros_like(poses)
    inc[1:] = between(poses[:-1], poses[1:])
    keep = ~rebase
    if not keep.any():
        keep[0] = True
    readings = integrate(inc[keep], start=poses[0])
    before = np.concatenate([[0], np.cumsum(keep)])
    return readings, times[keep], before
