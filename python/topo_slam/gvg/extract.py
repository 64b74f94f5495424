"""The GVG of a cleaned occupancy grid as a ``World`` with its geometry (``topo_slam.gvg``,
steps 3 to 5): skeleton, pixel graph, simplification, edge orders."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from topo_slam.gvg.grid import (
    DEFAULTS,
    OccupancyGrid,
    cell_to_map,
    clean_free_space,
    load_map,
    need,
)
from topo_slam.simulation.world import World

__all__ = ["GvgMap", "build_gvg", "extract_gvg", "world_stats"]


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
    for p in np.flatnonzero(node):
        u = int(p)
        g.pix[u] = u
        g.rot[u] = [half[u, v] for v in neighbours[u]]
        for h in g.rot[u]:
            g.hv[h] = u
    # Isolated skeleton pixels (degree 0) have an empty rotation: drop them.
    for lone in [v for v, r in g.rot.items() if not r]:
        del g.rot[lone], g.pix[lone]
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
    components = world.num_components()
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
    positions = cell_to_map(pix[:, 0], pix[:, 1], grid_h, resolution, origin)
    polylines: list[np.ndarray | None] = [None] * world.num_edges
    world_edges = world.edges()
    for e in edges:
        x, s = slot_of[2 * e]
        wid = world.edge_id(x, s)
        ex, es, _, _ = world_edges[wid]
        path = g.path[e] if (ex, es) == (x, s) else g.path[e][::-1]
        pts = _simplify_polyline(g.coords[path].astype(np.float64), 0.5)
        polylines[wid] = cell_to_map(pts[:, 0], pts[:, 1], grid_h, resolution, origin)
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
    ndimage = need("scipy.ndimage", "SciPy")
    morphology = need("skimage.morphology", "scikit-image")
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
