"""Occupancy grids: ROS ``map_server`` maps and plain images read by the map_server
rules, and the free space cleaned for the GVG (``topo_slam.gvg``, steps 1 and 2).

Only numpy and the standard library are imported at module level; Pillow, PyYAML and
SciPy are imported when needed (``pip install "topo_slam[maps]"``).
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = [
    "DEFAULTS",
    "MODES",
    "OccupancyGrid",
    "clean_free_space",
    "load_map",
    "read_image",
    "read_map_yaml",
]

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


def need(module: str, package: str):
    """Import ``module`` or raise ImportError naming the package to install."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise ImportError(f"topo_slam.gvg needs {package} ({_EXTRAS_HINT})") from exc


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
        return cell_to_map(rows, cols, self.shape[0], self.resolution, self.origin)


def cell_to_map(rows, cols, height, resolution, origin) -> np.ndarray:
    rows = np.asarray(rows, dtype=np.float64)
    cols = np.asarray(cols, dtype=np.float64)
    lx = (cols + 0.5) * resolution
    ly = (height - rows - 0.5) * resolution
    ox, oy, yaw = origin
    c, s = math.cos(yaw), math.sin(yaw)
    return np.stack([ox + c * lx - s * ly, oy + s * lx + c * ly], axis=-1)


def _load_pixels(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """Image -> (mean of the colour channels as float64 0..255, alpha uint8 or None)."""
    image_mod = need("PIL.Image", "Pillow")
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


def check_number(value, name: str, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{where}: {name} must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{where}: {name} must be finite, got {value!r}")
    return value


def _check_params(where, resolution, origin, negate, occupied_thresh, free_thresh, mode):
    resolution = check_number(resolution, "resolution", where)
    if resolution <= 0:
        raise ValueError(f"{where}: resolution must be > 0 (metres per pixel), got {resolution}")
    if isinstance(origin, (str, bytes)) or not hasattr(origin, "__len__"):
        raise ValueError(f"{where}: origin must be [x, y, yaw], got {origin!r}")
    if len(origin) not in (2, 3):
        raise ValueError(f"{where}: origin must be [x, y, yaw], got {origin!r}")
    origin = tuple(check_number(o, "origin", where) for o in origin)
    if len(origin) == 2:
        origin = (*origin, 0.0)
    if isinstance(negate, bool):
        negate = int(negate)
    if negate not in (0, 1):
        raise ValueError(f"{where}: negate must be 0 or 1, got {negate!r}")
    occupied_thresh = check_number(occupied_thresh, "occupied_thresh", where)
    free_thresh = check_number(free_thresh, "free_thresh", where)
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
    yaml = need("yaml", "PyYAML")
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
    ndimage = need("scipy.ndimage", "SciPy")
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
    ndimage = need("scipy.ndimage", "SciPy")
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
    ndimage = need("scipy.ndimage", "SciPy")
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
