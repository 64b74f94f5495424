"""An occupancy grid from a drive: log-odds by ray casting from the corrected poses.

Every beam that returns marks its end cell occupied and the cells before it free; a beam
longer than ``max_range`` (or with no return) clears only up to ``max_range`` and marks
nothing. The beams are sampled once per cell length, all at once in chunks (numpy, no loop
per beam or per cell); each cell sums ``log_odds_hit`` per end point and ``log_odds_miss``
per free sample. Free cells farther than ``unknown_beyond`` from the trajectory are set
unknown, so that the Voronoi graph stays where the robot drove (rays through doors and
windows otherwise open up rooms it never entered).

``write_map`` stores the grid as a ROS ``map_server`` map (YAML + binary PGM, trinary), which
``topo_slam.maps.read_map_yaml`` / ``topo-slam gvg`` read as any other map.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from topo_slam.experiments.runner import progress_bar
from topo_slam.maps import OccupancyGrid
from topo_slam.robot.recording import Recording

__all__ = ["GRID_DEFAULTS", "LogOddsGrid", "build_grid", "write_map"]

GRID_DEFAULTS = {
    "resolution": 0.05,  # m per cell
    "max_range": 20.0,  # m: beams are used up to here
    "unknown_beyond": 4.0,  # m: free cells farther from the trajectory are unknown
    "p_hit": 0.7,  # occupancy probability an end point votes for
    "p_miss": 0.4,  # ... a beam passing through
    "margin": 1.0,  # m around everything seen
}

# map_server's trinary values and thresholds (the YAML written says the same).
_PGM_OCCUPIED, _PGM_FREE, _PGM_UNKNOWN = 0, 254, 205
_OCCUPIED_THRESH, _FREE_THRESH = 0.65, 0.196
# Beam samples per numpy chunk: bounds the memory to some 100 MB.
_CHUNK_SAMPLES = 4_000_000


@dataclass(frozen=True, eq=False)
class LogOddsGrid:
    """The summed log-odds ``(H, W)`` (row 0 the *bottom* row, at ``origin`` y) and the mask
    of cells within ``unknown_beyond`` of the trajectory."""

    log_odds: np.ndarray
    near: np.ndarray
    resolution: float
    origin: tuple[float, float, float]

    def occupancy_grid(self) -> OccupancyGrid:
        """The grid as ``topo_slam.maps`` reads it (image order: row 0 the top row)."""
        occupied = self.log_odds > _logit(_OCCUPIED_THRESH)
        free = (self.log_odds < _logit(_FREE_THRESH)) & self.near
        occupancy = np.full(self.log_odds.shape, -1, dtype=np.int8)
        occupancy[occupied] = 100
        occupancy[free] = 0
        occupancy = occupancy[::-1].copy()
        free = free[::-1].copy()
        occupancy.setflags(write=False)
        free.setflags(write=False)
        return OccupancyGrid(occupancy, free, self.resolution, self.origin, {"mode": "trinary"})


def _logit(p: float) -> float:
    return math.log(p / (1.0 - p))


def _check(name: str, value, lo: float = 0.0, hi: float = math.inf) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TypeError(f"{name} must be a number, got {type(value).__name__}")
    if not (math.isfinite(value) and lo < value < hi):
        raise ValueError(f"{name} must be in ({lo:g}, {hi:g}), got {value!r}")
    return float(value)


def build_grid(recording: Recording, *, progress: bool = False, **params) -> LogOddsGrid:
    """Ray-cast every scan of ``recording`` from its corrected pose (``GRID_DEFAULTS``
    names the parameters). ``progress`` shows a tqdm bar over the chunks on a terminal."""
    unknown = set(params) - set(GRID_DEFAULTS)
    if unknown:
        raise TypeError(f"build_grid got unknown parameters {sorted(unknown)}")
    p = {**GRID_DEFAULTS, **params}
    res = _check("resolution", p["resolution"])
    max_range = _check("max_range", p["max_range"])
    beyond = _check("unknown_beyond", p["unknown_beyond"])
    margin = _check("margin", p["margin"], lo=-1e-12)
    hit = _check("p_hit", p["p_hit"], 0.5, 1.0)
    miss = _check("p_miss", p["p_miss"], 0.0, 0.5)

    valid = recording.valid()
    ranges = np.where(valid, recording.ranges, np.inf)
    returns = valid & (ranges <= max_range)
    length = np.minimum(ranges, max_range)  # no-return beams: nothing, not even free
    length[~valid] = 0.0
    poses = recording.poses
    bearing = poses[:, 2:3] + recording.angles[None, :]
    ends = np.stack(
        [poses[:, 0:1] + length * np.cos(bearing), poses[:, 1:2] + length * np.sin(bearing)], -1
    )
    track = _densify(recording.trajectory()[:, :2], res)
    seen = np.concatenate([ends[returns], track, poses[:, :2]])
    lo = np.floor((seen.min(axis=0) - margin) / res) * res
    hi = seen.max(axis=0) + margin
    width, height = (np.ceil((hi - lo) / res).astype(np.int64) + 1).tolist()
    if width * height > 400_000_000:
        raise ValueError(
            f"the grid would have {width} x {height} cells: the poses span too much"
            " (coarser resolution, or a smaller max_range)"
        )

    hits = np.zeros(width * height, dtype=np.int64)
    frees = np.zeros(width * height, dtype=np.int64)
    cells_of = _cell_indexer(lo, res, width, height)
    hits += np.bincount(cells_of(ends[returns]), minlength=width * height)

    # Free samples at the cell centres' spacing up to one cell before the end point.
    origin_xy = np.repeat(poses[:, None, :2], len(recording.angles), axis=1)[valid]
    direction = np.stack([np.cos(bearing), np.sin(bearing)], -1)[valid]
    counts = np.maximum(np.floor((length[valid] - res) / res).astype(np.int64), 0)
    bounds = _chunks(counts, _CHUNK_SAMPLES)
    bar = progress_bar(len(bounds), "grid", progress, unit="chunk")
    for a, b in bounds:
        n = counts[a:b]
        beam = np.repeat(np.arange(a, b), n)
        first = np.repeat(np.cumsum(n) - n, n)
        t = (np.arange(int(n.sum())) - first + 0.5) * res
        pts = origin_xy[beam] + direction[beam] * t[:, None]
        frees += np.bincount(cells_of(pts), minlength=width * height)
        bar.update()
    bar.close()

    log_odds = hits * _logit(hit) + frees * _logit(miss)
    near = _near(track, lo, res, width, height, beyond)
    return LogOddsGrid(
        log_odds=log_odds.reshape(height, width),
        near=near,
        resolution=res,
        origin=(float(lo[0]), float(lo[1]), 0.0),
    )


def _chunks(counts: np.ndarray, size: int) -> list[tuple[int, int]]:
    """Consecutive index ranges whose counts sum to about ``size`` each."""
    total = np.cumsum(counts)
    bounds, a = [], 0
    while a < len(counts):
        base = total[a - 1] if a else 0
        b = int(np.searchsorted(total, base + size, side="right"))
        b = max(b, a + 1)
        bounds.append((a, b))
        a = b
    return bounds


def _cell_indexer(lo, res, width, height):
    def cells(pts: np.ndarray) -> np.ndarray:
        col = np.clip(np.floor((pts[:, 0] - lo[0]) / res).astype(np.int64), 0, width - 1)
        row = np.clip(np.floor((pts[:, 1] - lo[1]) / res).astype(np.int64), 0, height - 1)
        return row * width + col

    return cells


def _densify(points: np.ndarray, spacing: float) -> np.ndarray:
    """The polyline through ``points`` sampled at least every ``spacing``."""
    if len(points) < 2:
        return points
    seg = np.diff(points, axis=0)
    n = np.maximum(np.ceil(np.hypot(*seg.T) / spacing).astype(np.int64), 1)
    start = np.repeat(points[:-1], n, axis=0)
    frac = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
    frac = frac / np.repeat(n, n)
    return np.concatenate([start + np.repeat(seg, n, axis=0) * frac[:, None], points[-1:]])


def _near(track, lo, res, width, height, beyond) -> np.ndarray:
    """Cells within ``beyond`` metres of the trajectory (row 0 at the bottom)."""
    from scipy import ndimage

    on = np.zeros(width * height, dtype=bool)
    on[_cell_indexer(lo, res, width, height)(track)] = True
    dist = ndimage.distance_transform_edt(~on.reshape(height, width)) * res
    return dist <= beyond


def write_map(path, grid) -> Path:
    """Write ``grid`` (a ``LogOddsGrid`` or a ``maps.OccupancyGrid``) as ``path`` (YAML) and
    the binary PGM beside it (same stem); returns the YAML path."""
    if isinstance(grid, LogOddsGrid):
        grid = grid.occupancy_grid()
    if not isinstance(grid, OccupancyGrid):
        raise TypeError(f"grid must be a LogOddsGrid or an OccupancyGrid, got {type(grid)}")
    path = Path(path)
    if path.suffix.lower() not in (".yaml", ".yml"):
        raise ValueError(f"path must end in .yaml or .yml, got {path.name!r}")
    image = path.with_suffix(".pgm")
    pixels = np.full(grid.shape, _PGM_UNKNOWN, dtype=np.uint8)
    pixels[grid.occupancy == 100] = _PGM_OCCUPIED
    pixels[grid.free] = _PGM_FREE
    height, width = grid.shape
    image.write_bytes(f"P5\n{width} {height}\n255\n".encode("ascii") + pixels.tobytes())
    ox, oy, yaw = grid.origin
    path.write_text(
        f"image: {image.name}\n"
        f"resolution: {grid.resolution!r}\n"
        f"origin: [{float(ox)!r}, {float(oy)!r}, {float(yaw)!r}]\n"
        "negate: 0\n"
        f"occupied_thresh: {_OCCUPIED_THRESH}\n"
        f"free_thresh: {_FREE_THRESH}\n"
        "mode: trinary\n",
        encoding="utf-8",
    )
    return path
