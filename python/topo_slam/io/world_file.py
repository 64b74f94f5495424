"""World files: a ``World`` with its geometry and map as JSON (``docs/world-format.md``).

``topo-slam gvg`` writes them, ``topo-slam simulate --world`` reads them.
"""

from __future__ import annotations

import base64
import json
import zlib
from pathlib import Path
from typing import Any, cast

import numpy as np

from topo_slam.gvg.extract import GvgMap, world_stats
from topo_slam.gvg.grid import check_number
from topo_slam.simulation.world import World

__all__ = ["FORMAT_NAME", "FORMAT_VERSION", "load_world", "save_world"]

FORMAT_NAME = "topo_slam-world"
FORMAT_VERSION = 1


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
            cast(Any, rotation),  # checked and normalised by World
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
                x, _, y, _ = world.edges()[e]
                tol = 1e-3 + 1e-9 * float(np.abs(positions).max(initial=0.0))
                if (
                    np.abs(arr[0] - positions[x]).max() > tol
                    or np.abs(arr[-1] - positions[y]).max() > tol
                ):
                    raise ValueError(
                        f"{where}: polylines[{e}] must run from vertex {x} to vertex {y}"
                    )
            arr.setflags(write=False)
            out.append(arr)
        polylines = tuple(out)

    resolution = origin = free = occupancy = None
    m = doc.get("map")
    if m is not None:
        if not isinstance(m, dict):
            raise ValueError(f"{where}: map must be an object or null")
        resolution = check_number(_require(m, "resolution", f"{where}: map"), "resolution", where)
        if resolution <= 0:
            raise ValueError(f"{where}: map.resolution must be > 0")
        org = _require(m, "origin", f"{where}: map")
        if not isinstance(org, list) or len(org) != 3:
            raise ValueError(f"{where}: map.origin must be [x, y, yaw]")
        ox, oy, yaw = (check_number(o, "map.origin", where) for o in org)
        origin = (ox, oy, yaw)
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
