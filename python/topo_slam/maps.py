"""Occupancy grids of real buildings -> edge-ordered maps (the Generalized Voronoi Graph).

The paper's robot follows the Generalized Voronoi Graph (GVG) of the free space: it drives
along corridors midway between obstacles and stops where three or more corridors meet
(*meet points*) or where a corridor ends (*dead ends*). This module turns an occupancy grid
into such a graph, as a ``simulation.World`` (a complete rotation system with true edge and
vertex features) plus its geometry, so the simulator and the tracker can run on a user's
own building.

Pipeline (``extract_gvg``):

1. **Read** a ROS ``map_server`` YAML file (``read_map_yaml``) or a plain image
   (``read_image``) into an ``OccupancyGrid``: ROS occupancy values and a free mask.
   Unknown cells count as obstacles.
2. **Clean** the free space (``clean_free_space``): fill obstacle specks smaller than
   ``speck_area``; open the free space with a disk of ``robot_radius`` (removes laser-ray
   slivers and gaps the robot cannot pass); break diagonal-only pixel contacts (so that
   4- and 8-connectivity agree); keep the largest free component; fill small holes again.
3. **Skeletonize** it (scikit-image) and read the skeleton as a planar straight-line pixel
   graph (8-neighbours, minus diagonals that short-cut a 4-neighbour corner).
4. **Build the graph**: pixels of degree != 2 are vertices, chains of degree-2 pixels are
   edges; adjacent junction pixels are merged into one meet point (at the pixel of largest
   clearance); dead-end spurs shorter than ``min_spur`` are removed and degree-2 vertices
   contracted until nothing changes. Parallel edges and self-loops are kept.
5. **Order**: the cyclic order of the edges at each vertex is the embedding of the skeleton
   itself, carried exactly through every merge, deletion and contraction (so it is planar
   by construction). It is cross-checked against what a robot would see: the direction in
   which each edge leaves the vertex along its own polyline, taken where the polyline first
   reaches the vertex's clearance radius. Where the two disagree (a noisy junction) the
   skeleton's order is kept and the vertex is listed in ``GvgMap.repaired``. Slots are
   numbered counter-clockwise in the map frame (x right, y up), slot 0 the edge leaving
   closest to east. The result is checked with ``World.is_planar()``; a non-planar result
   raises ``ValueError`` and is never returned.

Features: edge feature = polyline length in metres (after a 5-pixel moving average that
removes the staircase bias of 8-connected chains); vertex feature = clearance in metres
(Euclidean distance transform of the cleaned free space at the vertex).

The world file (``save_world``/``load_world``) is JSON, documented in
``docs/world-format.md``. The command ``topo-slam gvg MAP.yaml --out DIR`` (``add_cli``,
``run_gvg``) writes it with a figure.

Only numpy and the standard library are imported at module level; Pillow, PyYAML, SciPy
and scikit-image are imported when needed (``pip install "topo_slam[maps]"``).
"""

from __future__ import annotations

import argparse
import base64
import hashlib
import json
import math
import sys
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from topo_slam import argtypes
from topo_slam.simulation import World

__all__ = [
    "DEFAULTS",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "GvgMap",
    "OccupancyGrid",
    "add_cli",
    "build_gvg",
    "clean_free_space",
    "extract_gvg",
    "hypothesis_correspondence",
    "hypothesis_slips",
    "load_map",
    "load_world",
    "read_image",
    "read_map_yaml",
    "run_gvg",
    "save_world",
    "world_stats",
]

FORMAT_NAME = "topo_slam-world"
FORMAT_VERSION = 1

MODES = ("trinary", "scale", "raw")

# ROS map_saver's defaults, used when a YAML file leaves a threshold or negate out.
_DEFAULT_OCCUPIED_THRESH = 0.65
_DEFAULT_FREE_THRESH = 0.196

DEFAULTS = {
    "robot_radius": 0.3,  # m: opening radius
    "min_spur": 2.0,  # m: dead-end edges shorter than this are removed
    "speck_area": 0.25,  # m^2: obstacle islands smaller than this are filled
    "merge_distance": 0.0,  # m: junctions joined by an edge shorter than this are merged
}

_EXTRAS_HINT = 'install the map extra: pip install "topo_slam[maps]"'


def _need(module: str, package: str):
    """Import ``module`` or raise ImportError naming the package to install."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise ImportError(f"topo_slam.maps needs {package} ({_EXTRAS_HINT})") from exc


# --------------------------------------------------------------------------------------
# Occupancy grids
# --------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class OccupancyGrid:
    """An occupancy grid as ``map_server`` would publish it, plus its free mask.

    ``occupancy`` is (H, W) int8 with ROS values (-1 unknown, 0 free, 100 occupied, 1..99
    in ``scale`` mode, the raw value in ``raw`` mode); ``free`` is (H, W) bool. Row 0 is the
    *top* row of the image, as in the file; the map frame has y up, so row ``r`` lies at
    ``y = origin_y + (H - r - 0.5) * resolution`` (see ``cell_to_map``). ``origin`` is
    ``(x, y, yaw)``: the pose of the lower-left corner of the lower-left cell.
    """

    occupancy: np.ndarray
    free: np.ndarray
    resolution: float
    origin: tuple[float, float, float]
    source: dict = field(default_factory=dict)

    @property
    def shape(self) -> tuple[int, int]:
        return self.free.shape

    def cell_to_map(self, rows, cols) -> np.ndarray:
        """Cell centres ``(rows, cols)`` -> map-frame points (..., 2) in metres."""
        return _cell_to_map(rows, cols, self.shape[0], self.resolution, self.origin)


def _cell_to_map(rows, cols, height, resolution, origin) -> np.ndarray:
    rows = np.asarray(rows, dtype=np.float64)
    cols = np.asarray(cols, dtype=np.float64)
    lx = (cols + 0.5) * resolution
    ly = (height - rows - 0.5) * resolution
    ox, oy, yaw = origin
    c, s = math.cos(yaw), math.sin(yaw)
    return np.stack([ox + c * lx - s * ly, oy + s * lx + c * ly], axis=-1)


def _load_pixels(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """Image -> (mean of the colour channels as float64 0..255, alpha uint8 or None)."""
    image_mod = _need("PIL.Image", "Pillow")
    try:
        with image_mod.open(path) as im:
            im.load()
            mode = im.mode
            if mode == "P":
                im = im.convert("RGBA" if "transparency" in im.info else "RGB")
            elif mode == "PA":
                im = im.convert("RGBA")
            elif mode == "1":
                im = im.convert("L")
            elif mode in ("CMYK", "YCbCr", "LAB", "HSV"):
                im = im.convert("RGB")
            mode = im.mode
            arr = np.asarray(im)
    except FileNotFoundError:
        raise
    except Exception as exc:  # Pillow raises several types for unreadable files
        raise ValueError(f"{path}: not a readable image ({exc})") from None
    if mode == "F":
        raise ValueError(f"{path}: floating-point images are not supported")
    if mode.startswith("I"):
        # 16-bit (or 32-bit integer) grey: scale 0..65535 to 0..255.
        values = np.clip(arr.astype(np.float64) / 257.0, 0.0, 255.0)
        return values, None
    arr = arr.astype(np.float64)
    if arr.ndim == 2:
        return arr, None
    has_alpha = mode in ("LA", "RGBA", "La", "RGBa")
    if has_alpha:
        return arr[..., :-1].mean(axis=-1), arr[..., -1].astype(np.uint8)
    return arr.mean(axis=-1), None


def _classify(values, alpha, *, negate, occupied_thresh, free_thresh, mode):
    """map_server's pixel rule -> (occupancy int8, free bool)."""
    v = 255.0 - values if negate else values
    if mode == "raw":
        raw = np.rint(v)
        occupancy = np.where(raw <= 100, raw, -1).astype(np.int8)
        free = (occupancy >= 0) & (occupancy.astype(np.float64) / 100.0 < free_thresh)
        return occupancy, free
    p = (255.0 - v) / 255.0
    occupied = p > occupied_thresh
    free = p < free_thresh
    occupancy = np.full(values.shape, -1, dtype=np.int8)
    occupancy[occupied] = 100
    occupancy[free] = 0
    if mode == "scale":
        mid = ~occupied & ~free
        ratio = (p[mid] - free_thresh) / (occupied_thresh - free_thresh)
        occupancy[mid] = np.clip(np.rint(1.0 + 98.0 * ratio), 1, 99).astype(np.int8)
        if alpha is not None:
            clear = alpha < 255
            occupancy[clear] = -1
            free = free & ~clear
    return occupancy, free


def _check_number(value, name: str, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{where}: {name} must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{where}: {name} must be finite, got {value!r}")
    return value


def _check_params(where, resolution, origin, negate, occupied_thresh, free_thresh, mode):
    resolution = _check_number(resolution, "resolution", where)
    if resolution <= 0:
        raise ValueError(f"{where}: resolution must be > 0 (metres per pixel), got {resolution}")
    if isinstance(origin, (str, bytes)) or not hasattr(origin, "__len__"):
        raise ValueError(f"{where}: origin must be [x, y, yaw], got {origin!r}")
    if len(origin) not in (2, 3):
        raise ValueError(f"{where}: origin must be [x, y, yaw], got {origin!r}")
    origin = tuple(_check_number(o, "origin", where) for o in origin)
    if len(origin) == 2:
        origin = (*origin, 0.0)
    if isinstance(negate, bool):
        negate = int(negate)
    if negate not in (0, 1):
        raise ValueError(f"{where}: negate must be 0 or 1, got {negate!r}")
    occupied_thresh = _check_number(occupied_thresh, "occupied_thresh", where)
    free_thresh = _check_number(free_thresh, "free_thresh", where)
    if not 0.0 <= free_thresh < occupied_thresh <= 1.0:
        raise ValueError(
            f"{where}: thresholds must satisfy 0 <= free_thresh < occupied_thresh <= 1,"
            f" got free_thresh={free_thresh}, occupied_thresh={occupied_thresh}"
        )
    if not isinstance(mode, str) or mode.lower() not in MODES:
        raise ValueError(f"{where}: mode must be one of {', '.join(MODES)}, got {mode!r}")
    return resolution, origin, bool(negate), occupied_thresh, free_thresh, mode.lower()


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def read_image(
    path,
    resolution: float,
    *,
    origin=(0.0, 0.0, 0.0),
    negate: bool = False,
    occupied_thresh: float = _DEFAULT_OCCUPIED_THRESH,
    free_thresh: float = _DEFAULT_FREE_THRESH,
    mode: str = "trinary",
    _yaml: Path | None = None,
) -> OccupancyGrid:
    """A plain image (PGM, PNG, ...) as an occupancy grid, by the ``map_server`` rules.

    Colour channels are averaged (alpha excluded); with ``negate`` the value ``v`` becomes
    ``255 - v``; then ``p = (255 - v) / 255`` and a cell is occupied when
    ``p > occupied_thresh``, free when ``p < free_thresh``, unknown otherwise
    (``trinary``). ``scale`` keeps intermediate cells as 1..99 and makes non-opaque pixels
    unknown; ``raw`` takes ``v`` itself as the occupancy (values above 100 are unknown) and
    counts a cell free when ``v / 100 < free_thresh``. 16-bit images are scaled to 0..255.
    """
    path = Path(path)
    where = str(_yaml if _yaml is not None else path)
    resolution, origin, negate, occupied_thresh, free_thresh, mode = _check_params(
        where, resolution, origin, negate, occupied_thresh, free_thresh, mode
    )
    if not path.is_file():
        what = f"image {path}" if _yaml is None else f"image {path} (named by {_yaml})"
        raise FileNotFoundError(f"{what} not found")
    values, alpha = _load_pixels(path)
    occupancy, free = _classify(
        values,
        alpha,
        negate=negate,
        occupied_thresh=occupied_thresh,
        free_thresh=free_thresh,
        mode=mode,
    )
    source = {
        "yaml": None if _yaml is None else str(_yaml),
        "image": str(path),
        "image_sha256": _sha256(path),
        "mode": mode,
        "negate": int(negate),
        "occupied_thresh": occupied_thresh,
        "free_thresh": free_thresh,
        "width": int(free.shape[1]),
        "height": int(free.shape[0]),
    }
    occupancy.setflags(write=False)
    free.setflags(write=False)
    return OccupancyGrid(occupancy, free, resolution, origin, source)


def read_map_yaml(path) -> OccupancyGrid:
    """A ROS ``map_server`` map: the YAML file and the image it names.

    Keys: ``image`` (relative to the YAML file's folder, or absolute), ``resolution``
    (m/pixel), ``origin`` ``[x, y, yaw]`` are required; ``negate`` (default 0),
    ``occupied_thresh`` (0.65), ``free_thresh`` (0.196) and ``mode`` (``trinary``,
    ``scale`` or ``raw``; default ``trinary``) are optional. Other keys are ignored.
    Raises ValueError naming the file and key on bad content, FileNotFoundError if a file
    is missing.
    """
    yaml = _need("yaml", "PyYAML")
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not a text (YAML) file") from None
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ValueError(f"{path}: not valid YAML ({exc})") from None
    if not isinstance(doc, dict):
        raise ValueError(f"{path}: expected a YAML mapping with image, resolution and origin")
    for key in ("image", "resolution", "origin"):
        if key not in doc:
            raise ValueError(f"{path}: missing required key {key!r}")
    image = doc["image"]
    if not isinstance(image, str) or not image:
        raise ValueError(f"{path}: image must be a file name, got {image!r}")
    image_path = Path(image)
    if not image_path.is_absolute():
        image_path = path.parent / image_path
    return read_image(
        image_path,
        doc["resolution"],
        origin=doc["origin"],
        negate=doc.get("negate", 0),
        occupied_thresh=doc.get("occupied_thresh", _DEFAULT_OCCUPIED_THRESH),
        free_thresh=doc.get("free_thresh", _DEFAULT_FREE_THRESH),
        mode=doc.get("mode", "trinary"),
        _yaml=path,
    )


def load_map(path, *, resolution: float | None = None, origin=None) -> OccupancyGrid:
    """``read_map_yaml`` for ``.yaml``/``.yml``, else ``read_image`` (needs ``resolution``)."""
    path = Path(path)
    if path.suffix.lower() in (".yaml", ".yml"):
        if resolution is not None or origin is not None:
            raise ValueError(f"{path}: resolution and origin come from the YAML file")
        return read_map_yaml(path)
    if resolution is None:
        raise ValueError(
            f"{path}: a plain image carries no scale; give its resolution (metres per pixel)"
        )
    return read_image(path, resolution, origin=(0.0, 0.0, 0.0) if origin is None else origin)


# --------------------------------------------------------------------------------------
# Cleaning
# --------------------------------------------------------------------------------------


def _fill_small_holes(free: np.ndarray, max_pixels: float) -> np.ndarray:
    """Obstacle components (8-connected) not touching the border, smaller than max_pixels,
    become free."""
    if max_pixels <= 0:
        return free
    ndimage = _need("scipy.ndimage", "SciPy")
    labels, n = ndimage.label(~free, structure=np.ones((3, 3), dtype=bool))
    if n == 0:
        return free
    sizes = np.bincount(labels.ravel(), minlength=n + 1)
    small = sizes < max_pixels
    small[0] = False
    border = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
    small[border] = False
    return free | small[labels]


def _break_diagonal_contacts(free: np.ndarray) -> np.ndarray:
    """Remove free pixels until no 2x2 window has free cells only on one diagonal."""
    free = free.copy()
    while True:
        a, b = free[:-1, :-1], free[:-1, 1:]
        c, d = free[1:, :-1], free[1:, 1:]
        m1 = a & d & ~b & ~c
        m2 = b & c & ~a & ~d
        if not (m1.any() or m2.any()):
            return free
        a[m1] = False
        b[m2] = False


def _largest_component(free: np.ndarray) -> np.ndarray:
    ndimage = _need("scipy.ndimage", "SciPy")
    labels, n = ndimage.label(free)  # 4-connected
    if n == 0:
        raise ValueError("the map has no free space left after cleaning")
    sizes = np.bincount(labels.ravel(), minlength=n + 1)
    sizes[0] = 0
    return labels == int(np.argmax(sizes))


def clean_free_space(
    free,
    resolution: float,
    *,
    robot_radius: float = DEFAULTS["robot_radius"],
    speck_area: float = DEFAULTS["speck_area"],
) -> np.ndarray:
    """The free space the GVG is drawn in (a new (H, W) bool array).

    Fills obstacle islands under ``speck_area`` m^2; opens the free space with a disk of
    ``robot_radius`` m, keeping only what the robot can reach: the disks centred in the
    largest connected part of the eroded free space (cells a robot of that radius cannot
    cover, and places behind gaps it cannot pass, are dropped); breaks diagonal-only
    contacts, keeps the largest 4-connected free component and fills small holes once
    more. Raises ValueError if nothing is left.
    """
    ndimage = _need("scipy.ndimage", "SciPy")
    free = np.array(free, dtype=bool)
    if free.ndim != 2:
        raise ValueError(f"free must be 2-D, got shape {free.shape}")
    if not (resolution > 0 and robot_radius >= 0 and speck_area >= 0):
        raise ValueError("resolution must be > 0, robot_radius and speck_area >= 0")
    if not free.any():
        raise ValueError("the map has no free cell")
    max_pixels = speck_area / resolution**2
    free = _fill_small_holes(free, max_pixels)
    radius = robot_radius / resolution
    if radius > 0:
        # Pad so that the image border acts as an obstacle.
        padded = np.pad(free, 1, constant_values=False)
        core = ndimage.distance_transform_edt(padded) > radius
        if not core.any():
            raise ValueError(
                f"no free space is wider than the robot (robot_radius {robot_radius} m)"
            )
        # Where the robot's centre can go: the largest 8-connected part of the eroded free
        # space. Its dilation is the space the robot's body sweeps; a gap narrower than the
        # robot separates the eroded set, so what lies behind it is dropped even where the
        # disks from both sides overlap.
        labels, n = ndimage.label(core, structure=np.ones((3, 3), dtype=bool))
        sizes = np.bincount(labels.ravel(), minlength=n + 1)
        sizes[0] = 0
        core = labels == int(np.argmax(sizes))
        opened = ndimage.distance_transform_edt(~core) <= radius
        free = opened[1:-1, 1:-1] & free
    free = _break_diagonal_contacts(free)
    free = _largest_component(free)
    free = _fill_small_holes(free, max_pixels)
    return free


# --------------------------------------------------------------------------------------
# Skeleton -> pixel graph
# --------------------------------------------------------------------------------------

# Neighbour offsets (drow, dcol) counter-clockwise in the map frame (y up = row up),
# starting east: angles 0, 45, ..., 315 degrees.
_OFFSETS_CCW = ((0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1), (1, 0), (1, 1))


def _pixel_graph(skel: np.ndarray):
    """Skeleton -> (coords (n, 2) int rows/cols, neighbours: list of id lists, CCW).

    8-adjacency minus every diagonal whose two shared 4-neighbours are not both absent:
    the result is a planar straight-line drawing (no two segments cross).
    """
    p = np.pad(skel.astype(bool), 1)
    coords = np.argwhere(skel)
    ids = np.full(p.shape, -1, dtype=np.int64)
    ids[coords[:, 0] + 1, coords[:, 1] + 1] = np.arange(len(coords))
    r, c = coords[:, 0] + 1, coords[:, 1] + 1
    table = np.full((len(coords), 8), -1, dtype=np.int64)
    for k, (dr, dc) in enumerate(_OFFSETS_CCW):
        present = p[r + dr, c + dc]
        if dr != 0 and dc != 0:
            present &= ~p[r + dr, c] & ~p[r, c + dc]
        table[present, k] = ids[r + dr, c + dc][present]
    neighbours = [[int(q) for q in row if q >= 0] for row in table]
    return coords, neighbours


class _Graph:
    """A multigraph with a rotation (CCW list of half-edges) per vertex.

    Half-edge ``2e`` is edge ``e`` at the first pixel of ``path[e]``, ``2e + 1`` at the
    last. Vertex ``v`` sits at pixel ``pix[v]``, the first or last pixel of the path of
    every half-edge at it. All operations (contract, delete) preserve planarity of the
    embedding.
    """

    def __init__(self, coords, clearance_px):
        self.coords = coords
        self.clear = clearance_px  # per pixel id
        self.pix: dict[int, int] = {}
        self.rot: dict[int, list[int]] = {}
        self.path: dict[int, list[int]] = {}
        self.hv: dict[int, int] = {}
        self._length: dict[int, float] = {}

    # --- queries ----------------------------------------------------------------------

    def degree(self, v):
        return len(self.rot[v])

    def other_end(self, h):
        return self.hv[h ^ 1]

    def oriented_path(self, h):
        """Pixel ids of the half-edge's path, starting at its own vertex."""
        path = self.path[h >> 1]
        return path if h % 2 == 0 else path[::-1]

    def length(self, e) -> float:
        """Length in pixels of edge ``e`` (smoothed polyline)."""
        if e not in self._length:
            self._length[e] = _polyline_length(self.coords[self.path[e]].astype(np.float64))
        return self._length[e]

    def vertex_clearance(self, v) -> float:
        return float(self.clear[self.pix[v]])

    # --- edits ------------------------------------------------------------------------

    def delete_edge(self, e):
        for h in (2 * e, 2 * e + 1):
            v = self.hv.pop(h)
            self.rot[v].remove(h)
            if not self.rot[v]:
                del self.rot[v], self.pix[v]
        del self.path[e]
        self._length.pop(e, None)

    def contract(self, e, keep):
        """Contract non-loop edge ``e`` into its end ``keep``; the other end disappears."""
        h_keep = 2 * e if self.hv[2 * e] == keep else 2 * e + 1
        a, b = keep, self.hv[h_keep ^ 1]
        assert a != b and self.hv[h_keep] == a
        pe = self.oriented_path(h_keep)  # a -> b
        rot_a, rot_b = self.rot[a], self.rot[b]
        i, j = rot_a.index(h_keep), rot_b.index(h_keep ^ 1)
        moved = rot_b[j + 1 :] + rot_b[:j]
        self.rot[a] = rot_a[:i] + moved + rot_a[i + 1 :]
        for h in moved:
            f = h >> 1
            if h % 2 == 0:
                self.path[f] = pe + self.path[f][1:]
            else:
                self.path[f] = self.path[f][:-1] + pe[::-1]
            self._length.pop(f, None)
            self.hv[h] = a
        del self.rot[b], self.pix[b], self.path[e]
        del self.hv[2 * e], self.hv[2 * e + 1]
        self._length.pop(e, None)

    def keep_of(self, e):
        """The end of ``e`` to keep when contracting it: larger clearance, then smaller pixel."""
        a, b = self.hv[2 * e], self.hv[2 * e + 1]
        ka = (-self.clear[self.pix[a]], self.pix[a])
        kb = (-self.clear[self.pix[b]], self.pix[b])
        return a if ka <= kb else b

    def smooth(self) -> bool:
        """Contract every degree-2 vertex that is not a lone self-loop."""
        changed = False
        for v in sorted(self.rot):
            if v not in self.rot or len(self.rot[v]) != 2:
                continue
            h1, h2 = self.rot[v]
            if h1 >> 1 == h2 >> 1:
                continue  # a lone cycle: keep its one vertex
            u = self.hv[h1 ^ 1]
            self.contract(h1 >> 1, keep=u)
            changed = True
        return changed


def _polyline_length(pts: np.ndarray, window: int = 5) -> float:
    """Length of a pixel chain after a moving average (ends pinned)."""
    if len(pts) < 2:
        return 0.0
    if len(pts) > window:
        k = window // 2
        padded = np.concatenate([np.repeat(pts[:1], k, 0), pts, np.repeat(pts[-1:], k, 0)])
        kernel = np.ones(window) / window
        sm = np.stack([np.convolve(padded[:, i], kernel, mode="valid") for i in range(2)], 1)
        sm[0], sm[-1] = pts[0], pts[-1]
        pts = sm
    return float(np.hypot(*np.diff(pts, axis=0).T).sum())


def _shoelace(pts: np.ndarray) -> float:
    """Signed area of the closed polygon through ``pts`` (rows, cols) in the map frame."""
    x, y = pts[:, 1].astype(np.float64), -pts[:, 0].astype(np.float64)
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def _trace(coords, neighbours):
    """Pixel graph -> (paths, half-edge of each (pixel, first step), node mask): vertices at
    pixels of degree != 2, edges along chains of degree-2 pixels."""
    n = len(coords)
    deg = np.array([len(nb) for nb in neighbours], dtype=np.int64)
    node = deg != 2
    on_path = np.zeros(n, dtype=bool)
    half: dict[tuple[int, int], int] = {}  # (pixel, first step pixel) -> half-edge
    paths: list[list[int]] = []

    def trace_from(u):
        for v in neighbours[u]:
            if (u, v) in half:
                continue
            path = [u, v]
            prev, cur = u, v
            while not node[cur]:
                a, b = neighbours[cur]
                nxt = b if a == prev else a
                path.append(nxt)
                prev, cur = cur, nxt
            e = len(paths)
            paths.append(path)
            half[u, path[1]] = 2 * e
            half[cur, prev] = 2 * e + 1
            on_path[path] = True

    for u in np.flatnonzero(node):
        trace_from(int(u))
    # Cycles without any node pixel: make their first pixel a vertex.
    for u in range(n):
        if not on_path[u] and not node[u]:
            node[u] = True
            trace_from(u)
    return paths, half, node


def _build_graph(coords, neighbours, clearance_px) -> _Graph:
    paths, half, node = _trace(coords, neighbours)
    g = _Graph(coords, clearance_px)
    for e, path in enumerate(paths):
        g.path[e] = path
    for u in np.flatnonzero(node):
        u = int(u)
        g.pix[u] = u
        g.rot[u] = [half[u, v] for v in neighbours[u]]
        for h in g.rot[u]:
            g.hv[h] = u
    # Isolated skeleton pixels (degree 0) have an empty rotation: drop them.
    for u in [u for u, r in g.rot.items() if not r]:
        del g.rot[u], g.pix[u]
    return g


# --------------------------------------------------------------------------------------
# Graph simplification
# --------------------------------------------------------------------------------------


def _merge_junction_clusters(g: _Graph) -> bool:
    """Contract edges joining two adjacent junction pixels (one meet point, several px)."""
    changed = False
    while True:
        link = [
            e
            for e, path in g.path.items()
            if len(path) == 2
            and g.hv[2 * e] != g.hv[2 * e + 1]
            and g.degree(g.hv[2 * e]) >= 3
            and g.degree(g.hv[2 * e + 1]) >= 3
        ]
        if not link:
            return changed
        for e in sorted(link):
            if e in g.path and g.hv[2 * e] != g.hv[2 * e + 1]:
                g.contract(e, g.keep_of(e))
                changed = True


def _remove_tiny_cycles(g: _Graph, max_area_px: float) -> bool:
    """Delete self-loops, and one edge of parallel pairs, enclosing less than max_area_px.

    Every hole left in the cleaned free space has at least the speck area, so such a cycle
    encloses no obstacle: it is a skeleton artefact.
    """
    changed = False
    for e in sorted(g.path):
        if e in g.path and g.hv[2 * e] == g.hv[2 * e + 1]:
            if abs(_shoelace(g.coords[g.path[e]])) < max_area_px:
                g.delete_edge(e)
                changed = True
    # Parallel pairs.
    by_pair: dict[tuple[int, int], list[int]] = {}
    for e in sorted(g.path):
        a, b = g.hv[2 * e], g.hv[2 * e + 1]
        if a != b:
            by_pair.setdefault((min(a, b), max(a, b)), []).append(e)
    for (a, _), lst in by_pair.items():
        alive = list(lst)
        for i in range(len(alive)):
            for j in range(i + 1, len(alive)):
                e, f = alive[i], alive[j]
                if e not in g.path or f not in g.path:
                    continue
                pe = g.oriented_path(2 * e if g.hv[2 * e] == a else 2 * e + 1)
                pf = g.oriented_path(2 * f if g.hv[2 * f] == a else 2 * f + 1)
                ring = np.array(pe + pf[::-1][1:-1])
                if abs(_shoelace(g.coords[ring])) < max_area_px:
                    g.delete_edge(e if g.length(e) >= g.length(f) else f)
                    changed = True
    return changed


def _prune_spurs(g: _Graph, min_spur_px: float) -> bool:
    """One pass: delete dead-end edges shorter than min_spur_px hanging off a junction.

    At a junction whose every edge is such a spur, the longest is kept.
    """
    if min_spur_px <= 0:
        return False
    by_junction: dict[int, list[int]] = {}
    for v, rot in g.rot.items():
        if len(rot) != 1:
            continue
        h = rot[0]
        u = g.other_end(h)
        if u != v and g.degree(u) >= 3 and g.length(h >> 1) < min_spur_px:
            by_junction.setdefault(u, []).append(h >> 1)
    changed = False
    for u, spurs in sorted(by_junction.items()):
        if len(spurs) == g.degree(u):
            spurs = sorted(spurs, key=lambda e: (-g.length(e), e))[1:]
        for e in spurs:
            g.delete_edge(e)
            changed = True
    return changed


def _merge_close_junctions(g: _Graph, merge_px: float) -> bool:
    """Contract the shortest edge joining two junctions if shorter than merge_px."""
    if merge_px <= 0:
        return False
    best = None
    for e in g.path:
        a, b = g.hv[2 * e], g.hv[2 * e + 1]
        if a != b and g.degree(a) >= 3 and g.degree(b) >= 3:
            length = g.length(e)
            if length < merge_px and (best is None or (length, e) < best):
                best = (length, e)
    if best is None:
        return False
    e = best[1]
    g.contract(e, g.keep_of(e))
    return True


def _simplify(g: _Graph, *, min_spur_px, speck_px, merge_px):
    _merge_junction_clusters(g)
    _remove_tiny_cycles(g, speck_px)
    g.smooth()
    while True:
        changed = _prune_spurs(g, min_spur_px)
        changed |= _merge_close_junctions(g, merge_px)
        changed |= _remove_tiny_cycles(g, speck_px)
        changed |= g.smooth()
        if not changed:
            return


# --------------------------------------------------------------------------------------
# Orders and the World
# --------------------------------------------------------------------------------------


def _leaving_angle(g: _Graph, h: int) -> float:
    """Direction (radians CCW from east, map frame) in which half-edge h leaves its vertex:
    towards the first point of its path at the vertex's clearance radius or beyond."""
    path = g.oriented_path(h)
    pts = g.coords[path].astype(np.float64)
    d = pts - pts[0]
    dist = np.hypot(d[:, 0], d[:, 1])
    rho = max(g.vertex_clearance(g.hv[h]), 2.0)
    far = np.flatnonzero(dist >= rho)
    k = int(far[0]) if far.size else len(pts) - 1
    return math.atan2(-d[k, 0], d[k, 1]) % (2 * math.pi)


def _cyclic_equal(a: list, b: list) -> bool:
    if len(a) != len(b):
        return False
    if not a:
        return True
    i = b.index(a[0]) if a[0] in b else -1
    return i >= 0 and b[i:] + b[:i] == a


def _simplify_polyline(pts: np.ndarray, tol: float) -> np.ndarray:
    """Douglas-Peucker, ends kept."""
    if len(pts) <= 2:
        return pts
    keep = np.zeros(len(pts), dtype=bool)
    keep[0] = keep[-1] = True
    stack = [(0, len(pts) - 1)]
    while stack:
        i, j = stack.pop()
        if j <= i + 1:
            continue
        seg = pts[j] - pts[i]
        rel = pts[i + 1 : j] - pts[i]
        norm = math.hypot(seg[0], seg[1])
        if norm == 0:
            dist = np.hypot(rel[:, 0], rel[:, 1])
        else:
            dist = np.abs(seg[0] * rel[:, 1] - seg[1] * rel[:, 0]) / norm
        k = int(np.argmax(dist))
        if dist[k] > tol:
            m = i + 1 + k
            keep[m] = True
            stack.append((i, m))
            stack.append((m, j))
    return pts[keep]


@dataclass(frozen=True, eq=False)
class GvgMap:
    """A world extracted from (or saved with) a map, with its geometry.

    ``world``: the ``simulation.World`` (edge feature: length in m; vertex feature:
    clearance in m). ``positions`` (N, 2): vertex positions in the map frame (m).
    ``polylines[e]`` (K, 2): the path of world edge ``e`` (``world.edges()[e] ==
    (x, s, w, t)``) from vertex ``x``, leaving by slot ``s``, to vertex ``w``, entering by
    slot ``t``. ``free``: the cleaned free space (H, W) bool, row 0 the image's top row;
    ``occupancy``: the map's (H, W) int8 ROS values. ``repaired``: vertices whose order
    seen at the clearance radius disagreed with the skeleton's (the skeleton's was kept).
    Geometry fields are None for a world saved without them.
    """

    world: World
    positions: np.ndarray | None = None
    polylines: tuple[np.ndarray, ...] | None = None
    resolution: float | None = None
    origin: tuple[float, float, float] | None = None
    free: np.ndarray | None = None
    occupancy: np.ndarray | None = None
    source: dict = field(default_factory=dict)
    parameters: dict = field(default_factory=dict)
    repaired: tuple[int, ...] = ()
    info: dict = field(default_factory=dict)

    @property
    def shape(self) -> tuple[int, int] | None:
        grid = self.free if self.free is not None else self.occupancy
        return None if grid is None else grid.shape

    def extent(self) -> tuple[float, float, float, float] | None:
        """``(left, right, bottom, top)`` of the grid in map coordinates (yaw ignored)."""
        if self.shape is None or self.resolution is None or self.origin is None:
            return None
        h, w = self.shape
        ox, oy, _ = self.origin
        return (ox, ox + w * self.resolution, oy, oy + h * self.resolution)

    def stats(self) -> dict:
        """Sizes of the graph: vertices, edges, loops (E - V + C), degrees, parallel edges,
        self-loops, total and mean edge length, mean clearance."""
        return world_stats(self.world)


def world_stats(world: World) -> dict:
    """``GvgMap.stats`` for a bare world."""
    degrees = world.degrees()
    hist = {int(d): int(n) for d, n in zip(*np.unique(degrees, return_counts=True))}
    pairs: dict[tuple[int, int], int] = {}
    self_loops = 0
    for x, _, w, _ in world.edges():
        if x == w:
            self_loops += 1
        else:
            key = (min(x, w), max(x, w))
            pairs[key] = pairs.get(key, 0) + 1
    lengths = world.edge_features[:, 0]
    components = _components(world)
    return {
        "vertices": world.num_vertices,
        "edges": world.num_edges,
        "loops": world.num_edges - world.num_vertices + components,
        "components": components,
        "degrees": hist,
        "parallel_edges": int(sum(n - 1 for n in pairs.values() if n > 1)),
        "self_loops": self_loops,
        "planar": bool(world.is_planar()),
        "total_length": float(lengths.sum()),
        "mean_length": float(lengths.mean()) if len(lengths) else 0.0,
        "mean_clearance": float(world.vertex_features[:, 0].mean()),
    }


def _components(world: World) -> int:
    parent = list(range(world.num_vertices))

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for x, _, w, _ in world.edges():
        parent[find(x)] = find(w)
    return sum(1 for a in range(world.num_vertices) if find(a) == a)


def _to_world(g: _Graph, grid_h, resolution, origin):
    """_Graph -> (World, positions, polylines, repaired vertex ids, geometric planarity)."""
    verts = sorted(g.rot, key=lambda v: g.pix[v])  # raster order of the vertex pixels
    vid = {v: i for i, v in enumerate(verts)}
    slot_of: dict[int, tuple[int, int]] = {}
    geo_slot_of: dict[int, tuple[int, int]] = {}
    repaired = []
    for v in verts:
        rot = g.rot[v]
        angles = {h: _leaving_angle(g, h) for h in rot}
        geometric = sorted(rot, key=lambda h: (angles[h], h))
        if not _cyclic_equal(geometric, rot):
            repaired.append(vid[v])
        start = rot.index(geometric[0])
        for s, h in enumerate(rot[start:] + rot[:start]):
            slot_of[h] = (vid[v], s)
        for s, h in enumerate(geometric):
            geo_slot_of[h] = (vid[v], s)
    edges = sorted(g.path)
    degrees = [len(g.rot[v]) for v in verts]
    lengths = [[g.length(e) * resolution] for e in edges]
    clearance = [[g.vertex_clearance(v) * resolution] for v in verts]
    world = World.from_edges(
        degrees, [(*slot_of[2 * e], *slot_of[2 * e + 1]) for e in edges], lengths, clearance
    )
    geo_world = World.from_edges(
        degrees,
        [(*geo_slot_of[2 * e], *geo_slot_of[2 * e + 1]) for e in edges],
        lengths,
        clearance,
    )
    pix = np.array([g.coords[g.pix[v]] for v in verts])
    positions = _cell_to_map(pix[:, 0], pix[:, 1], grid_h, resolution, origin)
    polylines: list[np.ndarray | None] = [None] * world.num_edges
    world_edges = world.edges()
    for e in edges:
        x, s = slot_of[2 * e]
        wid = world.edge_id(x, s)
        ex, es, _, _ = world_edges[wid]
        path = g.path[e] if (ex, es) == (x, s) else g.path[e][::-1]
        pts = _simplify_polyline(g.coords[path].astype(np.float64), 0.5)
        polylines[wid] = _cell_to_map(pts[:, 0], pts[:, 1], grid_h, resolution, origin)
    return world, positions, tuple(polylines), tuple(repaired), geo_world.is_planar()


def extract_gvg(
    grid: OccupancyGrid,
    *,
    robot_radius: float = DEFAULTS["robot_radius"],
    min_spur: float = DEFAULTS["min_spur"],
    speck_area: float = DEFAULTS["speck_area"],
    merge_distance: float = DEFAULTS["merge_distance"],
) -> GvgMap:
    """The GVG of an occupancy grid as a ``GvgMap`` (see the module docstring).

    ``robot_radius`` (m): opening radius; ``min_spur`` (m): dead-end edges shorter than
    this are removed; ``speck_area`` (m^2): obstacle islands smaller than this are filled;
    ``merge_distance`` (m, default 0 = off): junctions joined by a shorter edge are merged
    into one vertex. Raises ValueError if the free space is empty or has no edge, or if the
    extracted order were not planar.
    """
    ndimage = _need("scipy.ndimage", "SciPy")
    morphology = _need("skimage.morphology", "scikit-image")
    for name, value in (
        ("robot_radius", robot_radius),
        ("min_spur", min_spur),
        ("speck_area", speck_area),
        ("merge_distance", merge_distance),
    ):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
            raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    t0 = time.perf_counter()
    res = grid.resolution
    free = clean_free_space(grid.free, res, robot_radius=robot_radius, speck_area=speck_area)
    clearance = ndimage.distance_transform_edt(np.pad(free, 1))[1:-1, 1:-1]
    skel = morphology.skeletonize(free)
    coords, neighbours = _pixel_graph(skel)
    g = _build_graph(coords, neighbours, clearance[coords[:, 0], coords[:, 1]])
    _simplify(
        g,
        min_spur_px=min_spur / res,
        speck_px=max(speck_area / res**2, 2.0),
        merge_px=merge_distance / res,
    )
    if not g.path:
        raise ValueError(
            "the cleaned free space has no corridor: its GVG has no edge"
            " (try a smaller robot_radius or min_spur)"
        )
    world, positions, polylines, repaired, geo_planar = _to_world(
        g, free.shape[0], res, grid.origin
    )
    if not world.is_planar() or not world.is_connected():
        raise ValueError(
            f"the extracted rotation system is not a connected planar map (genus"
            f" {world.genus()}): refusing to return a wrong edge order; please report this map"
        )
    free.setflags(write=False)
    positions.setflags(write=False)
    for p in polylines:
        p.setflags(write=False)
    return GvgMap(
        world=world,
        positions=positions,
        polylines=polylines,
        resolution=res,
        origin=grid.origin,
        free=free,
        occupancy=grid.occupancy,
        source=dict(grid.source),
        parameters={
            "robot_radius": float(robot_radius),
            "min_spur": float(min_spur),
            "speck_area": float(speck_area),
            "merge_distance": float(merge_distance),
        },
        repaired=repaired,
        info={
            "extraction_seconds": time.perf_counter() - t0,
            "skeleton_pixels": int(len(coords)),
            "geometric_order_planar": bool(geo_planar),
        },
    )


def build_gvg(path, *, resolution: float | None = None, origin=None, **params) -> GvgMap:
    """``extract_gvg(load_map(path, ...), **params)``."""
    return extract_gvg(load_map(path, resolution=resolution, origin=origin), **params)


# --------------------------------------------------------------------------------------
# Hypotheses on a map
# --------------------------------------------------------------------------------------


def _departure_offsets(deg: int) -> tuple[int, ...]:
    """Slot offsets a tracker with wrong turns tries at a vertex of degree ``deg``, in its
    order (docs/beyond-the-paper.md): ``beta``, ``beta + 1``, ``beta - 1``."""
    return (0,) if deg == 1 else (0, 1) if deg == 2 else (0, 1, -1)


# Departures the search of hypothesis_slips tries before it gives up (a few seconds).
_PATH_SEARCH_BUDGET = 200_000


def _measured(hypothesis, counts: str, means: str, rows: int, dim: int):
    """``(counts, means)`` of a hypothesis as lists, or ``(None, None)`` if it has none."""
    c, mu = getattr(hypothesis, counts, None), getattr(hypothesis, means, None)
    if c is None or mu is None:
        return None, None
    c = np.asarray(c, dtype=np.int64).reshape(-1)
    mu = np.asarray(mu, dtype=np.float64)
    if c.shape != (rows,) or mu.shape != (rows, dim):
        return None, None
    return c.tolist(), mu.tolist()


def _close(total: list[float], count: int, mean: list[float]) -> bool:
    """Whether ``total / count`` is ``mean`` up to rounding (a sum that overflowed passes)."""
    return all(
        not math.isfinite(t / count) or math.isclose(t / count, u, rel_tol=1e-9, abs_tol=1e-9)
        for t, u in zip(total, mean)
    )


def hypothesis_slips(hypothesis, walk, steps: int | None = None) -> np.ndarray:
    """The departure offsets ``hypothesis`` took in the first ``steps`` steps (default all).

    Step ``i`` of a leaf left its map vertex by slot ``(arrival + us[i] + d_i) mod deg``,
    ``d_i`` one of the departures a tracker with wrong turns tries (0; +1 at degree >= 2;
    -1 at degree >= 3; docs/beyond-the-paper.md). Every ``d_i`` is 0 for a tracker without
    wrong turns; with ``p_slip > 0`` each leaf follows a path of its own, which its map
    fixes: the path starts at ``(0, 0)``, leaves by explored slots only, meets the vertices
    and edges in the order they are numbered (each edge first departed by its ``(x, s)``
    end), ends in the hypothesis's state and, when the hypothesis has them (tracker leaves
    and ``simulation.TrueHypothesis`` do), gives every edge and vertex its measurement
    count and mean.

    Tried in turn: the walk's own slips (``walk.slips``, the wrong turns truly taken: the
    path of the true hypothesis), no wrong turns (the path of every leaf of a tracker
    without them), then a depth-first search over the departures (the walk's slip first,
    then table order), first among paths that arrive only at vertices of the degree the
    walk saw there (as the degree test keeps them), then among all. The first two take
    one pass, the third is fast in practice; the last may have to backtrack far and gives
    up (ValueError) after ``_PATH_SEARCH_BUDGET`` departures. Should two paths explain the
    map exactly (only with coinciding measurements), the first found is returned. Returns
    ``(steps,)`` int64, +1 (never -1) at degree 2; raises ValueError if no path explains
    the map.
    """
    slots = [list(row) for row in hypothesis.slots]
    edges = [tuple(int(x) for x in e) for e in hypothesis.edges]
    n, m = len(slots), len(edges)
    steps = len(walk) if steps is None else int(steps)
    if not 0 <= steps <= len(walk):
        raise ValueError(f"steps must be in 0..{len(walk)}, got {steps}")
    if n < 1:
        raise ValueError("the hypothesis has no vertex")
    us = [int(u) for u in walk.us[:steps]]
    degrees = [int(x) for x in walk.degrees[:steps]]
    true_slips = getattr(walk, "slips", None)
    prefer = [0] * steps if true_slips is None else [int(d) for d in true_slips[:steps]]
    edge_index: dict[tuple[int, int], int] = {}
    for e, (x, s, w, t) in enumerate(edges):
        edge_index[x, s] = e
        edge_index[w, t] = e
    ze = np.asarray(walk.edge_measurements, dtype=np.float64)[:steps].tolist()
    zv = np.asarray(walk.vertex_measurements, dtype=np.float64)[:steps].tolist()
    z0 = np.asarray(walk.initial_vertex_measurement, dtype=np.float64).tolist()
    d_e = len(ze[0]) if ze else 0
    e_want, e_mean = _measured(hypothesis, "edge_counts", "edge_means", m, d_e)
    v_want, v_mean = _measured(hypothesis, "vertex_counts", "vertex_means", n, len(z0))
    budget = [_PATH_SEARCH_BUDGET]

    def table(i: int, v: int) -> list[int]:
        """The departures at step ``i``: the walk's own slip first, then table order."""
        deg = len(slots[v])
        offsets = _departure_offsets(deg)
        first = [d for d in offsets if (d - prefer[i]) % deg == 0]
        return first + [d for d in offsets if d not in first]

    def search(choose, same_degree=False):
        """Depth-first search over ``choose(i, v)``'s departures: the offsets, or None.
        ``same_degree``: only arrivals at a vertex of the degree the walk saw there."""
        e_n, v_n = [0] * m, [1] + [0] * (n - 1)  # vertex 0 holds z_v0
        e_sum = [[0.0] * d_e for _ in range(m)]
        v_sum = [list(z0)] + [[0.0] * len(z0) for _ in range(n - 1)]

        def settled(want, have, total, means, x) -> bool:
            """The count not exceeded, and the mean right once the count is reached."""
            if want is None or have[x] < want[x]:
                return True
            return have[x] == want[x] and _close(total[x], have[x], means[x])

        # At map slot (v, a) having met n_seen vertices and m_seen edges; trail[i] is
        # (d, v, a, n_seen, m_seen, e, w, e's sum, w's sum) of step i as taken, before it;
        # tries[i] the departures left.
        v, a, n_seen, m_seen = 0, 0, 1, 0
        trail: list[tuple[int, ...]] = []
        tries = [choose(0, 0)[::-1]] if steps else []
        while True:
            i = len(trail)
            if i == steps:
                if (
                    (v, a) == (hypothesis.vertex, hypothesis.arrival_edge)
                    and (n_seen, m_seen) == (n, m)
                    and settled(v_want, v_n, v_sum, v_mean, 0)  # in case never arrived at
                    and (e_want is None or e_n == e_want)
                    and (v_want is None or v_n == v_want)
                ):
                    return np.array([step[0] for step in trail], dtype=np.int64)
            elif tries[i]:
                budget[0] -= 1
                if budget[0] < 0:
                    raise ValueError(
                        "could not find the hypothesis's path through its map: the search"
                        f" gave up after {_PATH_SEARCH_BUDGET} departures"
                    )
                d = tries[i].pop()
                beta = (a + us[i] + d) % len(slots[v])
                twin = slots[v][beta]
                if twin is None:
                    continue
                w, t = int(twin[0]), int(twin[1])
                e = edge_index.get((v, beta), m)
                new_edge = e == m_seen
                if e > m_seen or w > n_seen or (w == n_seen and not new_edge):
                    continue  # met out of order, or a new vertex by an old edge
                if new_edge and edges[e][:2] != (v, beta):
                    continue  # the edge was first departed by its other end
                if same_degree and len(slots[w]) != degrees[i]:
                    continue  # the degree test would have removed it
                trail.append((d, v, a, n_seen, m_seen, e, w, e_sum[e], v_sum[w]))
                e_n[e] += 1
                e_sum[e] = [x + y for x, y in zip(e_sum[e], ze[i])]
                v_n[w] += 1
                v_sum[w] = [x + y for x, y in zip(v_sum[w], zv[i])]
                v, a = w, t
                n_seen += w == n_seen
                m_seen += new_edge
                if settled(e_want, e_n, e_sum, e_mean, e) and settled(
                    v_want, v_n, v_sum, v_mean, w
                ):
                    if i + 1 < steps:
                        tries[i + 1 :] = [choose(i + 1, v)[::-1]]
                    continue
            # A dead end: undo the last step taken (the sums as they were, bit for bit).
            if not trail:
                return None
            _, v, a, n_seen, m_seen, e, w, e_sum[e], v_sum[w] = trail.pop()
            e_n[e] -= 1
            v_n[w] -= 1

    found = search(lambda i, v: table(i, v)[:1])  # the walk's own slips
    if found is None and any(prefer):
        found = search(lambda i, v: [0])  # no wrong turns
    if found is None:  # a leaf of a tracker with the degree test (the default)
        found = search(table, same_degree=True)
    if found is None:  # the degree test off
        found = search(table)
    if found is None:
        raise ValueError("the hypothesis's map does not explain the walk")
    return found


def hypothesis_correspondence(hypothesis, walk):
    """Replay ``walk``'s motions in ``hypothesis``'s map.

    Returns ``(world_vertex, slot_offset)``: per hypothesis vertex, the world vertex the
    robot truly was at when it first reached it, and the offset ``o`` such that hypothesis
    slot ``j`` was then world slot ``(o + j) mod deg``. Works for any leaf of a tracker
    that consumed the whole walk (the map fixes the path: start ``(0, 0)``, departure slot
    ``(arrival + u) mod deg``), and with wrong turns for the true hypothesis and the leaves
    whose own departures ``(arrival + u + d) mod deg`` :func:`hypothesis_slips` finds; the
    world side is the path truly driven (``walk.true_vertices``/``true_slots``, which
    include the walk's slips). Raises ValueError if the map does not explain the walk.
    """
    slots = hypothesis.slots
    tv, ts = walk.true_vertices, walk.true_slots
    offsets = hypothesis_slips(hypothesis, walk)
    v, a = 0, 0
    world_vertex = {0: int(tv[0])}
    offset = {0: int(ts[0])}
    for i, (u, d) in enumerate(zip(walk.us, offsets)):
        deg = len(slots[v])
        twin = slots[v][(a + int(u) + int(d)) % deg]
        if twin is None:
            raise ValueError(f"step {i + 1}: the hypothesis has no edge where the walk went")
        v, a = twin
        if v not in world_vertex:
            world_vertex[v] = int(tv[i + 1])
            offset[v] = (int(ts[i + 1]) - a) % len(slots[v])
    if (v, a) != (hypothesis.vertex, hypothesis.arrival_edge):
        raise ValueError("the replayed walk does not end in the hypothesis's state")
    n = len(slots)
    return (
        tuple(world_vertex.get(x, -1) for x in range(n)),
        tuple(offset.get(x, 0) for x in range(n)),
    )


# --------------------------------------------------------------------------------------
# World file
# --------------------------------------------------------------------------------------


def _encode_array(a: np.ndarray) -> str:
    if a.dtype == bool:
        raw = np.packbits(a, axis=None).tobytes()
    else:
        raw = a.astype(np.int8).tobytes()
    return base64.b64encode(zlib.compress(raw, 9)).decode("ascii")


def _decode_array(text, shape, kind: str, where: str) -> np.ndarray:
    if not isinstance(text, str):
        raise ValueError(f"{where}: must be a base64 string")
    try:
        raw = zlib.decompress(base64.b64decode(text.encode("ascii"), validate=True))
    except Exception:
        raise ValueError(f"{where}: not base64 of zlib data") from None
    count = shape[0] * shape[1]
    if kind == "bool":
        bits = np.unpackbits(np.frombuffer(raw, dtype=np.uint8))
        if len(raw) != (count + 7) // 8:
            raise ValueError(f"{where}: holds {len(raw)} bytes, shape needs {(count + 7) // 8}")
        return bits[:count].reshape(shape).astype(bool)
    arr = np.frombuffer(raw, dtype=np.int8)
    if arr.size != count:
        raise ValueError(f"{where}: holds {arr.size} cells, shape {shape} needs {count}")
    return arr.reshape(shape).copy()


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.floating,)):
        return float(obj)
    return obj


def _world_document(gvg: GvgMap, include_grid: bool) -> dict:
    world = gvg.world
    doc = {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "num_vertices": world.num_vertices,
        "num_edges": world.num_edges,
        "rotation": [[list(t) for t in row] for row in world.rotation],
        "edge_features": world.edge_features.tolist(),
        "vertex_features": world.vertex_features.tolist(),
        "feature_names": {"edge": ["length_m"], "vertex": ["clearance_m"]},
        "positions": None if gvg.positions is None else np.round(gvg.positions, 6).tolist(),
        "polylines": None
        if gvg.polylines is None
        else [np.round(p, 6).tolist() for p in gvg.polylines],
        "repaired_vertices": list(gvg.repaired),
        "map": None,
        "source": _jsonable(gvg.source),
        "parameters": _jsonable(gvg.parameters),
        "stats": _jsonable(world_stats(world)),
    }
    if gvg.resolution is not None and gvg.origin is not None:
        m = {
            "resolution": float(gvg.resolution),
            "origin": [float(o) for o in gvg.origin],
            "height": None,
            "width": None,
            "free": None,
            "occupancy": None,
        }
        if gvg.shape is not None:
            m["height"], m["width"] = int(gvg.shape[0]), int(gvg.shape[1])
            if include_grid:
                if gvg.free is not None:
                    m["free"] = _encode_array(np.asarray(gvg.free, dtype=bool))
                if gvg.occupancy is not None:
                    m["occupancy"] = _encode_array(np.asarray(gvg.occupancy))
        doc["map"] = m
    return doc


def save_world(path, gvg, *, include_grid: bool = True) -> Path:
    """Write ``gvg`` (a ``GvgMap``, or a bare ``World``) as a world file (JSON, format
    ``topo_slam-world`` version 1; see docs/world-format.md). Returns the path."""
    if isinstance(gvg, World):
        gvg = GvgMap(world=gvg)
    if not isinstance(gvg, GvgMap):
        raise TypeError(f"save_world needs a GvgMap or a World, got {type(gvg).__name__}")
    doc = _world_document(gvg, include_grid)
    path = Path(path)
    text = json.dumps(doc, allow_nan=False, separators=(",", ":"))
    path.write_text(text + "\n", encoding="utf-8")
    return path


def _require(doc: dict, key: str, where: str):
    if key not in doc:
        raise ValueError(f"{where}: missing key {key!r}")
    return doc[key]


def _float_array(value, shape_tail, where: str) -> np.ndarray:
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: must be an array of numbers") from None
    if arr.ndim != 1 + len(shape_tail) or any(
        t is not None and arr.shape[i + 1] != t for i, t in enumerate(shape_tail)
    ):
        raise ValueError(f"{where}: has shape {arr.shape}, expected (n, {shape_tail})")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{where}: contains non-finite values")
    return arr


def load_world(path) -> GvgMap:
    """Read a world file written by ``save_world`` -> ``GvgMap`` (geometry fields None if
    the file has none). Raises ValueError, naming the file and the field, for anything
    that is not a valid world file of a version this reader knows."""
    path = Path(path)
    where = str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ValueError(f"{where}: not a text (JSON) file") from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{where}: not valid JSON ({exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT_NAME:
        raise ValueError(f"{where}: not a topo_slam world file (format must be {FORMAT_NAME!r})")
    version = _require(doc, "version", where)
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise ValueError(f"{where}: version must be a positive integer, got {version!r}")
    if version > FORMAT_VERSION:
        raise ValueError(
            f"{where}: world file version {version} is newer than this topo_slam reads"
            f" (up to {FORMAT_VERSION}); upgrade topo_slam"
        )
    rotation = _require(doc, "rotation", where)
    if not isinstance(rotation, list):
        raise ValueError(f"{where}: rotation must be a list of per-vertex lists")
    try:
        world = World(
            rotation,
            _float_array(_require(doc, "edge_features", where), (None,), f"{where}: edge_features"),
            _float_array(
                _require(doc, "vertex_features", where), (None,), f"{where}: vertex_features"
            ),
        )
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None
    for key, expect in (("num_vertices", world.num_vertices), ("num_edges", world.num_edges)):
        if key in doc and doc[key] != expect:
            raise ValueError(f"{where}: {key} is {doc[key]!r} but the rotation has {expect}")

    positions = doc.get("positions")
    if positions is not None:
        positions = _float_array(positions, (2,), f"{where}: positions")
        if positions.shape[0] != world.num_vertices:
            raise ValueError(
                f"{where}: positions has {positions.shape[0]} rows for"
                f" {world.num_vertices} vertices"
            )
        positions.setflags(write=False)
    polylines = doc.get("polylines")
    if polylines is not None:
        if not isinstance(polylines, list) or len(polylines) != world.num_edges:
            raise ValueError(f"{where}: polylines must be a list of {world.num_edges} polylines")
        out = []
        for e, pl in enumerate(polylines):
            arr = _float_array(pl, (2,), f"{where}: polylines[{e}]")
            if arr.shape[0] < 2:
                raise ValueError(f"{where}: polylines[{e}] needs at least 2 points")
            if positions is not None:
                x, _, w, _ = world.edges()[e]
                tol = 1e-3 + 1e-9 * float(np.abs(positions).max(initial=0.0))
                if (
                    np.abs(arr[0] - positions[x]).max() > tol
                    or np.abs(arr[-1] - positions[w]).max() > tol
                ):
                    raise ValueError(
                        f"{where}: polylines[{e}] must run from vertex {x} to vertex {w}"
                    )
            arr.setflags(write=False)
            out.append(arr)
        polylines = tuple(out)

    resolution = origin = free = occupancy = None
    m = doc.get("map")
    if m is not None:
        if not isinstance(m, dict):
            raise ValueError(f"{where}: map must be an object or null")
        resolution = _check_number(_require(m, "resolution", f"{where}: map"), "resolution", where)
        if resolution <= 0:
            raise ValueError(f"{where}: map.resolution must be > 0")
        org = _require(m, "origin", f"{where}: map")
        if not isinstance(org, list) or len(org) != 3:
            raise ValueError(f"{where}: map.origin must be [x, y, yaw]")
        origin = tuple(_check_number(o, "map.origin", where) for o in org)
        h, w = m.get("height"), m.get("width")
        if m.get("free") is not None or m.get("occupancy") is not None:
            if not all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in (h, w)):
                raise ValueError(f"{where}: map.height and map.width must be positive integers")
            if m.get("free") is not None:
                free = _decode_array(m["free"], (h, w), "bool", f"{where}: map.free")
                free.setflags(write=False)
            if m.get("occupancy") is not None:
                occupancy = _decode_array(m["occupancy"], (h, w), "int8", f"{where}: map.occupancy")
                occupancy.setflags(write=False)
    repaired = doc.get("repaired_vertices", [])
    if not isinstance(repaired, list) or not all(
        isinstance(v, int) and 0 <= v < world.num_vertices for v in repaired
    ):
        raise ValueError(f"{where}: repaired_vertices must be a list of vertex ids")
    source = doc.get("source") or {}
    parameters = doc.get("parameters") or {}
    if not isinstance(source, dict) or not isinstance(parameters, dict):
        raise ValueError(f"{where}: source and parameters must be objects")
    return GvgMap(
        world=world,
        positions=positions,
        polylines=polylines,
        resolution=resolution,
        origin=origin,
        free=free,
        occupancy=occupancy,
        source=source,
        parameters=parameters,
        repaired=tuple(repaired),
    )


# --------------------------------------------------------------------------------------
# Command line: topo-slam gvg
# --------------------------------------------------------------------------------------


def add_cli(subparsers) -> None:
    """Add ``gvg`` to an argparse subparsers action (sets ``run=run_gvg``)."""
    d = DEFAULTS
    p = subparsers.add_parser(
        "gvg",
        help="extract the Voronoi graph of an occupancy-grid map as a world file",
        description=(
            "Read a ROS map_server map (YAML beside a PGM/PNG image) or a plain image,"
            " clean its free space, extract its Generalized Voronoi Graph as an"
            " edge-ordered map (rotation system; edge feature: length in m, vertex"
            " feature: clearance in m) and write it as DIR/NAME.world.json"
            " (docs/world-format.md) with a figure DIR/NAME.gvg.png."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("map", metavar="MAP", help="map_server YAML file, or an image")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    p.add_argument(
        "--robot-radius",
        type=argtypes.nonnegative_float,
        default=d["robot_radius"],
        metavar="M",
        help="opening radius: gaps narrower than twice this are closed",
    )
    p.add_argument(
        "--min-spur",
        type=argtypes.nonnegative_float,
        default=d["min_spur"],
        metavar="M",
        help="dead-end edges shorter than this are removed",
    )
    p.add_argument(
        "--speck-area",
        type=argtypes.nonnegative_float,
        default=d["speck_area"],
        metavar="M2",
        help="obstacle islands smaller than this (square metres) are filled",
    )
    p.add_argument(
        "--merge-distance",
        type=argtypes.nonnegative_float,
        default=d["merge_distance"],
        metavar="M",
        help="merge junctions joined by an edge shorter than this (0: off)",
    )
    p.add_argument(
        "--resolution",
        type=argtypes.positive_float,
        default=None,
        metavar="M",
        help="metres per pixel of a plain image (a YAML file gives its own)",
    )
    p.add_argument("--no-figure", action="store_true", help="write the world file only")
    p.set_defaults(run=run_gvg)


def _format_degrees(hist: dict) -> str:
    return " ".join(f"{d}:{n}" for d, n in sorted(hist.items()))


def run_gvg(args: argparse.Namespace) -> int:
    """Run ``topo-slam gvg``; returns the exit code (0 ok, 1 error)."""
    prog = "topo-slam gvg"
    out = sys.stdout
    map_path = Path(args.map)
    try:
        gvg = build_gvg(
            map_path,
            resolution=args.resolution,
            robot_radius=args.robot_radius,
            min_spur=args.min_spur,
            speck_area=args.speck_area,
            merge_distance=args.merge_distance,
        )
    except (OSError, ValueError, ImportError) as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 1
    outdir = Path(args.out)
    try:
        outdir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f"{prog}: cannot create {outdir}: {exc}", file=sys.stderr)
        return 1
    stem = map_path.stem
    st = gvg.stats()
    h, w = gvg.shape
    print(
        f"map: {map_path} ({w} x {h} px, {gvg.resolution:g} m/px,"
        f" {gvg.source.get('mode', 'trinary')})",
        file=out,
    )
    print(
        f"gvg: {st['vertices']} vertices, {st['edges']} edges, {st['loops']} loops,"
        f" {st['parallel_edges']} parallel edges, {st['self_loops']} self-loops"
        f" ({gvg.info.get('extraction_seconds', 0.0):.2f} s)",
        file=out,
    )
    print(f"degrees: {_format_degrees(st['degrees'])}", file=out)
    print(
        f"edge length: total {st['total_length']:.1f} m, mean {st['mean_length']:.2f} m;"
        f" mean clearance {st['mean_clearance']:.2f} m",
        file=out,
    )
    if gvg.repaired:
        print(
            f"order: {len(gvg.repaired)} junction(s) where the directions at the clearance"
            " radius disagreed with the skeleton; the skeleton's order was kept",
            file=out,
        )
    world_path = outdir / f"{stem}.world.json"
    try:
        save_world(world_path, gvg)
    except OSError as exc:
        print(f"{prog}: cannot write {world_path}: {exc}", file=sys.stderr)
        return 1
    print(f"wrote {world_path}", file=out)
    if not args.no_figure:
        fig_path = outdir / f"{stem}.gvg.png"
        try:
            from topo_slam.plots import plot_gvg

            ax = plot_gvg(
                gvg, title=f"{stem}: GVG ({st['vertices']} vertices, {st['loops']} loops)"
            )
            ax.figure.savefig(fig_path, dpi=150, bbox_inches="tight")
        except ImportError as exc:
            print(f"{prog}: no figure: {exc} (or pass --no-figure)", file=sys.stderr)
            return 1
        except OSError as exc:
            print(f"{prog}: cannot write {fig_path}: {exc}", file=sys.stderr)
            return 1
        print(f"wrote {fig_path}", file=out)
    return 0
