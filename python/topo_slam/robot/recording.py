"""The internal form of a robot's drive: raw odometry, corrected poses, laser scans.

Both readers (``carmen.read_carmen``, ``rosbag.read_bag``) return a ``Recording``, so the
grid, the route and the measurements work on either. Poses are ``(x, y, theta)`` rows in
metres and radians, ``theta`` counter-clockwise from the x axis.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Recording", "between", "compose", "integrate", "wrap_angle"]


def wrap_angle(a):
    """Angles in ``[-pi, pi)``."""
    return (np.asarray(a, dtype=np.float64) + np.pi) % (2.0 * np.pi) - np.pi


def compose(a, b) -> np.ndarray:
    """``a (+) b``: pose ``b`` given in the frame of pose ``a``, in ``a``'s parent frame.

    Rows broadcast: ``(..., 3)`` with ``(..., 3)``."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = a[..., 0] + c * b[..., 0] - s * b[..., 1]
    y = a[..., 1] + s * b[..., 0] + c * b[..., 1]
    return np.stack([x, y, wrap_angle(a[..., 2] + b[..., 2])], axis=-1)


def between(a, b) -> np.ndarray:
    """``a^-1 (+) b``: pose ``b`` in the frame of pose ``a`` (the motion from ``a`` to ``b``)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    dx, dy = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, wrap_angle(b[..., 2] - a[..., 2])], -1)


def integrate(increments, start=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Poses ``start (+) inc_0 (+) ... (+) inc_i`` for every ``i`` (``(M, 3)``), vectorised:
    the headings are a cumulative sum, each translation is turned by the heading before it."""
    inc = np.asarray(increments, dtype=np.float64).reshape(-1, 3)
    start = np.asarray(start, dtype=np.float64)
    heading = start[2] + np.cumsum(inc[:, 2])
    before = np.concatenate([[start[2]], heading[:-1]])
    c, s = np.cos(before), np.sin(before)
    x = start[0] + np.cumsum(c * inc[:, 0] - s * inc[:, 1])
    y = start[1] + np.cumsum(s * inc[:, 0] + c * inc[:, 1])
    return np.stack([x, y, wrap_angle(heading)], axis=-1)


def _array(value, name: str, shape: tuple, dtype) -> np.ndarray:
    arr = np.array(value, dtype=dtype)
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape)):
        want = "(" + ", ".join("n" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{name} must have shape {want}, got {arr.shape}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Recording:
    """A drive: raw odometry readings and laser scans with their corrected poses.

    - ``odom_times`` ``(M,)``, ``odometry`` ``(M, 3)``: the raw odometry, as the wheels
      report it (one continuous chain of increments, never re-based on a correction).
    - ``scan_times`` ``(S,)``, ``poses`` ``(S, 3)``: per scan, the corrected pose of the
      laser in the map frame (from a SLAM run).
    - ``scan_odom`` ``(S,)``: index of the last odometry reading at or before each scan
      (non-decreasing), which ties the two streams together.
    - ``ranges`` ``(S, n)`` metres, ``angles`` ``(n,)`` the beam bearings in the laser frame
      (radians, counter-clockwise); a reading that is not finite, ``<= 0`` or
      ``>= max_range`` is no return.
    - ``source``: where it came from (reader, file, record counts), informative.
    """

    odom_times: np.ndarray
    odometry: np.ndarray
    scan_times: np.ndarray
    poses: np.ndarray
    scan_odom: np.ndarray
    ranges: np.ndarray
    angles: np.ndarray
    max_range: float
    source: dict = field(default_factory=dict)

    def __post_init__(self):
        put = object.__setattr__
        odometry = _array(self.odometry, "odometry", (None, 3), np.float64)
        m = len(odometry)
        if m < 1:
            raise ValueError("a recording needs at least one odometry reading")
        put(self, "odometry", odometry)
        put(self, "odom_times", _array(self.odom_times, "odom_times", (m,), np.float64))
        poses = _array(self.poses, "poses", (None, 3), np.float64)
        s = len(poses)
        if s < 1:
            raise ValueError("a recording needs at least one laser scan")
        put(self, "poses", poses)
        put(self, "scan_times", _array(self.scan_times, "scan_times", (s,), np.float64))
        angles = _array(self.angles, "angles", (None,), np.float64)
        if len(angles) < 1:
            raise ValueError("a scan needs at least one beam")
        put(self, "angles", angles)
        put(self, "ranges", _array(self.ranges, "ranges", (s, len(angles)), np.float64))
        idx = _array(self.scan_odom, "scan_odom", (s,), np.int64)
        if idx.min() < 0 or idx.max() >= m or np.any(np.diff(idx) < 0):
            raise ValueError(f"scan_odom must be non-decreasing indices in 0..{m - 1}")
        put(self, "scan_odom", idx)
        for name in ("odometry", "poses", "angles", "odom_times", "scan_times"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise ValueError(f"{name} holds a non-finite value")
        if not (np.isfinite(self.max_range) and self.max_range > 0):
            raise ValueError(f"max_range must be a finite number > 0, got {self.max_range!r}")
        put(self, "max_range", float(self.max_range))
        put(self, "source", dict(self.source))

    def __len__(self) -> int:
        """Number of scans."""
        return len(self.poses)

    def valid(self) -> np.ndarray:
        """``(S, n)`` bool: the readings that are returns."""
        r = self.ranges
        with np.errstate(invalid="ignore"):
            return np.isfinite(r) & (r > 0) & (r < self.max_range)

    def trajectory(self) -> np.ndarray:
        """The corrected pose at every odometry reading ``(M, 3)``: the last scan's corrected
        pose moved on by the raw odometry since that scan (before the first scan, the first
        scan's pose moved back)."""
        k = np.searchsorted(self.scan_odom, np.arange(len(self.odometry)), side="right") - 1
        k = np.clip(k, 0, len(self.poses) - 1)
        anchor = self.odometry[self.scan_odom[k]]
        return compose(self.poses[k], between(anchor, self.odometry))

    def odometry_distance(self) -> np.ndarray:
        """``(M,)`` cumulative raw-odometry distance driven (metres), 0 at the first reading."""
        step = np.hypot(*np.diff(self.odometry[:, :2], axis=0).T)
        return np.concatenate([[0.0], np.cumsum(step)])

    def crop(self, scans: int) -> Recording:
        """The first ``scans`` scans and the odometry up to the last of them."""
        if not 1 <= scans <= len(self):
            raise ValueError(f"scans must be in 1..{len(self)}, got {scans}")
        m = int(self.scan_odom[scans - 1]) + 1
        return Recording(
            odom_times=self.odom_times[:m],
            odometry=self.odometry[:m],
            scan_times=self.scan_times[:scans],
            poses=self.poses[:scans],
            scan_odom=self.scan_odom[:scans],
            ranges=self.ranges[:scans],
            angles=self.angles,
            max_range=self.max_range,
            source={**self.source, "cropped_to_scans": scans},
        )
