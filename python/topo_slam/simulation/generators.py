"""World generators: seeded planar worlds drawn in the plane, like the paper's.

Three seeded generators each return a :class:`PlacedWorld`: a complete, planar, connected
rotation system (``World``) together with a drawing of it (vertex positions and one
polyline per edge) and, per element, the element it was copied from.

- :func:`voronoi_world` -- a GVG-like graph: the Voronoi diagram of random point
  obstacles in a rectangle, clipped to the rectangle, degree-2 vertices contracted,
  very short edges between two degree-3 vertices contracted into a degree-4 vertex.
  Edge feature: polyline length; vertex feature: clearance (distance to the nearest
  obstacle). The cyclic order at a vertex is the direction in which each edge leaves it
  along its own polyline.
- :func:`office_world` -- an office floor like the paper's Fig. 1: a lattice of corridors
  forming loops, rooms hung off the corridors as dead ends, a short spur into every
  corridor corner (as the GVG of a corner has). Positions lie on a metre grid, so edge
  lengths repeat; clearances come from a few values per kind of place.
- :func:`aliased_world` -- like the paper's Fig. 5: side-by-side copies of a base map
  joined by extra corridors, every element a copy of a base element, with exact knobs for
  how many distinct edge lengths and vertex features exist.

Only numpy is needed, except :func:`voronoi_world` (scipy, imported when called).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from topo_slam._arrays import readonly
from topo_slam.simulation.world import World, default_world, default_world_layout

__all__ = [
    "OFFICE_CLEARANCE",
    "PlacedWorld",
    "aliased_world",
    "as_rng",
    "default_placed_world",
    "office_world",
    "voronoi_world",
]


def as_rng(rng_or_seed) -> np.random.Generator:
    """``rng_or_seed`` if it is a ``numpy.random.Generator``, else a new one seeded by it."""
    if isinstance(rng_or_seed, np.random.Generator):
        return rng_or_seed
    return np.random.default_rng(rng_or_seed)


# --------------------------------------------------------------------------------------
# A placed world
# --------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class PlacedWorld:
    """A world with a drawing and the provenance of every element.

    ``positions[x]`` is vertex ``x``'s place in the plane (metres). ``polylines[e]`` is
    the path of world edge ``e`` (``world.edges()[e] = (x, s, w, t)``), an ``(m, 2)``
    array from ``positions[x]`` to ``positions[w]``; the rotation at every vertex is the
    counter-clockwise order of the directions in which the polylines leave it.
    ``vertex_source[x]`` / ``edge_source[e]`` name the base element an element was
    copied from (itself, for worlds that are not copies); :class:`MeasurementLibrary`
    gives elements with one source the same records. ``vertex_kind`` labels each vertex
    (e.g. ``"junction"``, ``"room"``) for drawing.
    """

    world: World
    positions: np.ndarray
    polylines: tuple[np.ndarray, ...]
    vertex_source: np.ndarray
    edge_source: np.ndarray
    vertex_kind: tuple[str, ...]
    name: str = "world"
    params: dict = field(default_factory=dict)

    @property
    def num_vertices(self) -> int:
        return self.world.num_vertices

    @property
    def num_edges(self) -> int:
        return self.world.num_edges

    def bounds(self) -> tuple[float, float, float, float]:
        """``(xmin, ymin, xmax, ymax)`` of the drawing."""
        pts = np.vstack([self.positions, *self.polylines])
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


def default_placed_world() -> PlacedWorld:
    """``default_world()`` (the demo's office floor) with its drawing: the positions of
    ``default_world_layout()`` and straight corridors between them."""
    world = default_world()
    pos = default_world_layout()
    rooms = set(range(7, world.num_vertices))  # vertices 7-13 are its rooms
    return PlacedWorld(
        world=world,
        positions=readonly(pos),
        polylines=tuple(readonly(pos[[x, w]]) for x, _, w, _ in world.edges()),
        vertex_source=readonly(np.arange(world.num_vertices)),
        edge_source=readonly(np.arange(world.num_edges)),
        vertex_kind=tuple("room" if x in rooms else "junction" for x in range(world.num_vertices)),
        name="default",
    )


# --------------------------------------------------------------------------------------
# Drawing -> World
# --------------------------------------------------------------------------------------


class _Drawing:
    """A plane graph drawn with polylines, edited in place, then turned into a World.

    Edges are ``[a, b, points]`` with ``points[0] == pos[a]`` and ``points[-1] ==
    pos[b]``; deleted edges and vertices are ``None`` / dead. The rotation is computed at
    the end from the direction of each polyline's first segment at each end, so every
    edit must keep the drawing free of crossings (contracting a degree-2 vertex does).
    """

    def __init__(self):
        self.pos: list[np.ndarray] = []
        self.kind: list[str] = []
        self.vsrc: list[int] = []
        self.alive: list[bool] = []
        self.edges: list[Any] = []  # [a, b, points] or None once deleted
        self.esrc: list[int] = []
        self.inc: list[list[int]] = []  # vertex -> incident edge ids (self-loops twice)

    # --- editing ----------------------------------------------------------------------

    def add_vertex(self, p, kind="vertex", src=-1) -> int:
        self.pos.append(np.asarray(p, dtype=np.float64))
        self.kind.append(kind)
        self.vsrc.append(src)
        self.alive.append(True)
        self.inc.append([])
        return len(self.pos) - 1

    def add_edge(self, a, b, points=None, src=-1) -> int:
        if points is None:
            points = [self.pos[a], self.pos[b]]
        pts = np.asarray(points, dtype=np.float64)
        self.edges.append([a, b, pts])
        self.esrc.append(src)
        e = len(self.edges) - 1
        self.inc[a].append(e)
        self.inc[b].append(e)
        return e

    def delete_edge(self, e):
        a, b, _ = self.edges[e]
        self.inc[a].remove(e)
        self.inc[b].remove(e)
        self.edges[e] = None

    def delete_vertex(self, v):
        for e in list(self.inc[v]):
            if self.edges[e] is not None:
                self.delete_edge(e)
        self.alive[v] = False

    def degree(self, v) -> int:
        return len(self.inc[v])

    def other(self, e, v) -> int:
        a, b, _ = self.edges[e]
        return b if a == v else a

    def points_from(self, e, v) -> np.ndarray:
        """Polyline of edge ``e`` starting at vertex ``v`` (not a self-loop)."""
        a, b, pts = self.edges[e]
        return pts if a == v else pts[::-1]

    def length(self, e) -> float:
        pts = self.edges[e][2]
        return float(np.sum(np.hypot(*np.diff(pts, axis=0).T)))

    def vertices(self) -> list[int]:
        return [v for v, ok in enumerate(self.alive) if ok]

    def live_edges(self) -> list[int]:
        return [e for e, ed in enumerate(self.edges) if ed is not None]

    def contract_degree_two(self):
        """Remove every degree-2 vertex: its two edges become one (polylines joined).

        A degree-2 vertex whose two edges lead to the same vertex would leave a self-loop;
        that little loop is deleted instead (the GVG of a small obstacle near a wall). The
        process repeats until no degree-2 vertex is left. Degree-0 vertices are deleted.
        """
        changed = True
        while changed:
            changed = False
            for v in self.vertices():
                d = self.degree(v)
                if d == 0:
                    self.alive[v] = False
                    changed = True
                elif d == 2:
                    e1, e2 = self.inc[v]
                    if e1 == e2:  # an isolated self-loop
                        self.delete_vertex(v)
                        changed = True
                        continue
                    a, b = self.other(e1, v), self.other(e2, v)
                    if a == b or a == v or b == v:
                        self.delete_vertex(v)
                    else:
                        p1 = self.points_from(e1, a)
                        p2 = self.points_from(e2, v)
                        src = self.esrc[e1]
                        self.delete_edge(e1)
                        self.delete_edge(e2)
                        self.alive[v] = False
                        self.add_edge(a, b, np.vstack([p1, p2[1:]]), src)
                    changed = True

    def keep_largest_component(self):
        verts = self.vertices()
        seen: dict[int, int] = {}
        comps = []
        for v in verts:
            if v in seen:
                continue
            comp = [v]
            seen[v] = len(comps)
            queue = deque([v])
            while queue:
                x = queue.popleft()
                for e in self.inc[x]:
                    y = self.other(e, x)
                    if y not in seen:
                        seen[y] = len(comps)
                        comp.append(y)
                        queue.append(y)
            comps.append(comp)
        if len(comps) <= 1:
            return
        keep = max(range(len(comps)), key=lambda i: (len(comps[i]), -min(comps[i])))
        for i, comp in enumerate(comps):
            if i != keep:
                for v in comp:
                    self.delete_vertex(v)

    # --- geometry ---------------------------------------------------------------------

    def departure_angle(self, e, v, at_start: bool) -> float:
        pts = self.edges[e][2]
        if at_start:
            d = pts[1] - pts[0]
        else:
            d = pts[-2] - pts[-1]
        if not np.any(d):
            raise ValueError(f"edge {e} has a zero-length first segment at vertex {v}")
        return math.atan2(d[1], d[0]) % (2 * math.pi)

    def ends(self, v) -> list[tuple[float, int, int]]:
        """``(angle, edge, end)`` of every edge end at ``v``, counter-clockwise from east;
        ``end`` is 0 for the polyline's start, 1 for its end."""
        out = []
        for e in sorted(set(self.inc[v])):
            a, b, _ = self.edges[e]
            if a == v:
                out.append((self.departure_angle(e, v, True), e, 0))
            if b == v:
                out.append((self.departure_angle(e, v, False), e, 1))
        out.sort()
        return out

    def segments(self):
        """All polyline segments as ``(edge, p, q)``."""
        for e in self.live_edges():
            pts = self.edges[e][2]
            for i in range(len(pts) - 1):
                yield e, pts[i], pts[i + 1]

    # --- finishing --------------------------------------------------------------------

    def to_placed(
        self,
        edge_features,
        vertex_features,
        *,
        name: str,
        params: dict,
        angle_tol: float = 1e-9,
    ) -> PlacedWorld:
        """Number the live vertices and edges, compute the rotation, build the World.

        ``edge_features(e)`` and ``vertex_features(v)`` give feature vectors of the
        drawing's edge ``e`` / vertex ``v``.
        """
        verts = self.vertices()
        new_id = {v: i for i, v in enumerate(verts)}
        slot_of: dict[tuple[int, int], tuple[int, int]] = {}
        degrees = []
        for v in verts:
            ends = self.ends(v)
            for i in range(len(ends)):
                gap = (ends[(i + 1) % len(ends)][0] - ends[i][0]) % (2 * math.pi)
                if len(ends) > 1 and gap < angle_tol:
                    raise ValueError(f"two edges leave vertex {v} in the same direction")
            for s, (_, e, end) in enumerate(ends):
                slot_of[e, end] = (new_id[v], s)
            degrees.append(len(ends))
        edges = self.live_edges()
        edge_list = [(*slot_of[e, 0], *slot_of[e, 1]) for e in edges]
        ef = [np.atleast_1d(np.asarray(edge_features(e), dtype=np.float64)) for e in edges]
        vf = [np.atleast_1d(np.asarray(vertex_features(v), dtype=np.float64)) for v in verts]
        world = World.from_edges(degrees, edge_list, np.array(ef), np.array(vf))
        polylines: list[np.ndarray | None] = [None] * world.num_edges
        esrc = np.empty(world.num_edges, dtype=np.int64)
        for e, (x, s, _, _) in zip(edges, edge_list):
            wid = world.edge_id(x, s)
            pts = self.edges[e][2]
            # The world's edge starts at its lexicographically smaller end.
            if world.edges()[wid][:2] != (x, s):
                pts = pts[::-1]
            polylines[wid] = readonly(pts)
            esrc[wid] = self.esrc[e]
        vsrc = np.array([self.vsrc[v] for v in verts], dtype=np.int64)
        placed = PlacedWorld(
            world=world,
            positions=readonly(np.array([self.pos[v] for v in verts])),
            polylines=tuple(p for p in polylines if p is not None),
            vertex_source=readonly(np.where(vsrc < 0, np.arange(len(verts)), vsrc)),
            edge_source=readonly(np.where(esrc < 0, np.arange(world.num_edges), esrc)),
            vertex_kind=tuple(self.kind[v] for v in verts),
            name=name,
            params=dict(params),
        )
        _check_world(placed.world)
        return placed


def _check_world(world: World):
    if not world.is_connected():
        raise AssertionError("generated world is not connected")
    if not world.is_planar():
        raise AssertionError("generated world is not planar with its cyclic order")
    for x, row in enumerate(world.rotation):
        for w, _ in row:
            if w == x:
                raise AssertionError("generated world has a self-loop")


def _quantise(value: float, quantum: float | None) -> float:
    if quantum is None or quantum <= 0:
        return float(value)
    return float(max(1, round(value / quantum)) * quantum)


def _cross(o, a, b) -> float:
    return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))


def _segments_touch(p1, p2, q1, q2, eps=1e-9) -> bool:
    """Whether closed segments p1p2 and q1q2 share a point."""
    d1, d2 = _cross(q1, q2, p1), _cross(q1, q2, p2)
    d3, d4 = _cross(p1, p2, q1), _cross(p1, p2, q2)
    if ((d1 > eps and d2 < -eps) or (d1 < -eps and d2 > eps)) and (
        (d3 > eps and d4 < -eps) or (d3 < -eps and d4 > eps)
    ):
        return True

    def on(a, b, c):  # c on segment ab (collinear and within the box)
        return (
            abs(_cross(a, b, c)) <= eps
            and min(a[0], b[0]) - eps <= c[0] <= max(a[0], b[0]) + eps
            and min(a[1], b[1]) - eps <= c[1] <= max(a[1], b[1]) + eps
        )

    return on(q1, q2, p1) or on(q1, q2, p2) or on(p1, p2, q1) or on(p1, p2, q2)


# --------------------------------------------------------------------------------------
# GVG-like: Voronoi diagram of random point obstacles
# --------------------------------------------------------------------------------------


def voronoi_world(
    rng,
    sites: int = 16,
    *,
    size: tuple[float, float] = (20.0, 15.0),
    dead_end_prob: float = 0.5,
    merge_distance: float | None = None,
    max_degree: int = 4,
    edge_quantum: float | None = None,
    vertex_quantum: float | None = None,
) -> PlacedWorld:
    """A GVG-like world: the Voronoi diagram of ``sites`` random points in a rectangle.

    ``rng`` is a ``numpy.random.Generator`` or a seed. Sites are uniform in
    ``[0, W] x [0, H]`` (``size``); the diagram is clipped to the rectangle exactly (by
    mirroring the sites across its sides), so an edge that runs into a wall ends at a
    dead end on the wall. Each such dead end is kept with probability ``dead_end_prob``;
    then degree-2 vertices are contracted (their polylines joined), small loops that would
    become self-loops are removed, and the largest connected piece is kept. Edges shorter
    than ``merge_distance`` (default: 0.15 times the mean site spacing,
    ``sqrt(W * H / sites)``) between two
    degree-3 vertices are contracted into one degree-4 vertex at their midpoint when the
    directions of the remaining edges still give the combinatorial order (up to
    ``max_degree``), as near-degenerate meet points merge in a real GVG.

    Vertex feature: clearance (distance to the nearest site); edge feature: polyline
    length. ``edge_quantum``/``vertex_quantum`` round them to multiples (more aliasing).
    The cyclic order at each vertex comes from the direction each edge leaves it along
    its own polyline (not the straight line to the far end, which is wrong once degree-2
    vertices are contracted).
    """
    from scipy.spatial import Voronoi

    rng = as_rng(rng)
    sites = int(sites)
    if sites < 2:
        raise ValueError("sites must be >= 2")
    if not 0.0 <= dead_end_prob <= 1.0:
        raise ValueError("dead_end_prob must be in [0, 1]")
    W, H = (float(v) for v in size)
    if W <= 0 or H <= 0:
        raise ValueError("size must be positive")
    spacing = math.sqrt(W * H / sites)
    if merge_distance is None:
        merge_distance = 0.15 * spacing
    pts = rng.uniform((0.0, 0.0), (W, H), size=(sites, 2))
    mirrored = [pts]
    for axis, wall in ((0, 0.0), (0, W), (1, 0.0), (1, H)):
        m = pts.copy()
        m[:, axis] = 2 * wall - m[:, axis]
        mirrored.append(m)
    vor = Voronoi(np.vstack(mirrored))
    tol = 1e-7 * max(W, H)

    d = _Drawing()
    vid: dict[int, int] = {}

    def vertex(i):
        if i not in vid:
            p = vor.vertices[i].copy()
            p = np.clip(p, (0.0, 0.0), (W, H))
            on_wall = p[0] < tol or p[0] > W - tol or p[1] < tol or p[1] > H - tol
            vid[i] = d.add_vertex(p, "wall" if on_wall else "meet")
        return vid[i]

    for (s1, s2), rv in zip(vor.ridge_points, vor.ridge_vertices):
        if s1 >= sites or s2 >= sites:
            continue  # a ridge with a mirror image lies on a wall
        if -1 in rv:
            raise AssertionError("unbounded ridge between two inner sites")
        a, b = vertex(rv[0]), vertex(rv[1])
        if a != b:
            d.add_edge(a, b)
    # Dead ends on the walls: kept with probability dead_end_prob, in a fixed order.
    for v in d.vertices():
        if d.kind[v] == "wall":
            keep = rng.random() < dead_end_prob
            if not keep:
                d.delete_vertex(v)
    d.contract_degree_two()
    d.keep_largest_component()
    _merge_short_edges(d, merge_distance, max_degree)
    d.contract_degree_two()
    for v in d.vertices():
        if d.degree(v) == 1:
            d.kind[v] = "dead_end"

    def clearance(v):
        return _quantise(float(np.min(np.hypot(*(pts - d.pos[v]).T))), vertex_quantum)

    def length(e):
        return _quantise(d.length(e), edge_quantum)

    params = {
        "sites": sites,
        "size": [W, H],
        "dead_end_prob": dead_end_prob,
        "merge_distance": merge_distance,
        "max_degree": max_degree,
        "edge_quantum": edge_quantum,
        "vertex_quantum": vertex_quantum,
    }
    placed = d.to_placed(length, clearance, name="voronoi", params=params)
    return _with_sites(placed, pts)


def _with_sites(placed: PlacedWorld, sites: np.ndarray) -> PlacedWorld:
    params = dict(placed.params)
    params["site_points"] = np.asarray(sites).tolist()
    object.__setattr__(placed, "params", params)
    return placed


def _merge_short_edges(d: _Drawing, merge_distance: float, max_degree: int):
    """Contract short edges between two degree-3 vertices (see voronoi_world)."""
    if merge_distance <= 0:
        return
    candidates = sorted((d.length(e), e) for e in d.live_edges())
    for length, e in candidates:
        if length >= merge_distance:
            break
        if d.edges[e] is None:
            continue
        a, b, _ = d.edges[e]
        if a == b or d.degree(a) != 3 or d.degree(b) != 3:
            continue
        if d.degree(a) + d.degree(b) - 2 > max_degree:
            continue
        if sum(1 for f in d.inc[a] if d.other(f, a) == b) != 1:
            continue  # a parallel edge would become a self-loop
        # Combinatorial order at the merged vertex: a's other edges after e, then b's.
        order = []
        for v in (a, b):
            ends = d.ends(v)
            i = [k for k, (_, f, _) in enumerate(ends) if f == e][0]
            order += [f for _, f, _ in ends[i + 1 :] + ends[:i]]
        mid = (d.pos[a] + d.pos[b]) / 2
        saved = {f: d.edges[f][2].copy() for f in order}
        for f in order:
            fa, fb, pts = d.edges[f]
            pts = pts.copy()
            if fa in (a, b):
                pts[0] = mid
            if fb in (a, b):
                pts[-1] = mid
            d.edges[f][2] = pts
        ok = True
        angles = []
        for f in order:
            fa, fb, pts = d.edges[f]
            seg = pts[1] - pts[0] if fa in (a, b) else pts[-2] - pts[-1]
            if np.hypot(*seg) < 1e-9:
                ok = False
                break
            angles.append(math.atan2(seg[1], seg[0]) % (2 * math.pi))
        if ok:
            # The directions must run counter-clockwise in the combinatorial order.
            turns = sum(
                (angles[(i + 1) % len(angles)] - angles[i]) % (2 * math.pi)
                for i in range(len(angles))
            )
            ok = abs(turns - 2 * math.pi) < 1e-6 and len(set(np.round(angles, 12))) == len(angles)
        if not ok:
            for f, pts in saved.items():
                d.edges[f][2] = pts
            continue
        m = d.add_vertex(mid, "meet")
        d.delete_edge(e)
        for f in order:
            fa, fb, pts = d.edges[f]
            d.inc[fa].remove(f)
            if fb != fa:
                d.inc[fb].remove(f)
            fa = m if fa in (a, b) else fa
            fb = m if fb in (a, b) else fb
            d.edges[f] = [fa, fb, pts]
            d.inc[fa].append(f)
            if fb != fa:
                d.inc[fb].append(f)
        d.alive[a] = d.alive[b] = False


# --------------------------------------------------------------------------------------
# Office floor (paper Fig. 1)
# --------------------------------------------------------------------------------------

# Clearance (m) per kind of place: a few values each, so places alias.
OFFICE_CLEARANCE = {
    "crossing": (1.6,),
    "junction": (1.2,),
    "corner": (1.4,),
    "door": (0.9, 1.0),
    "room": (1.8, 2.3, 2.8),
    "spur": (0.6,),
}


def office_world(
    rng,
    cols: int = 3,
    rows: int = 2,
    *,
    spacing: tuple[float, float] = (12.0, 8.0),
    corridor_prob: float = 1.0,
    doors_per_corridor: tuple[int, int] = (0, 2),
    room_depths: tuple[float, ...] = (1.0, 2.0),
    corner_spurs: bool = True,
    clearances: dict | None = None,
) -> PlacedWorld:
    """An office floor like the paper's Fig. 1: corridors in loops, rooms as dead ends.

    Corridors run along a ``cols x rows`` lattice of junctions ``spacing`` metres apart;
    every lattice corridor is kept, except that with ``corridor_prob < 1`` each corridor
    off a random spanning tree is dropped with probability ``1 - corridor_prob``. Each
    corridor gets a random number of doors in ``doors_per_corridor`` (inclusive), at
    distinct whole-metre positions in its middle half, each leading to a room (a dead
    end) on a random side, ``room_depths`` metres deep; two doors facing each other make
    a four-way crossing. A corridor corner (a junction where the corridor turns) gets a
    1.4 m diagonal spur into the corner, as a corner's GVG has; straight degree-2
    junctions are contracted. Edge feature: length (m), so lengths repeat; vertex
    feature: clearance from ``clearances`` (default ``OFFICE_CLEARANCE``), one value per
    kind of place, chosen at random where a kind has several.
    """
    rng = as_rng(rng)
    cols, rows = int(cols), int(rows)
    if cols < 1 or rows < 1 or cols * rows < 2:
        raise ValueError("the lattice needs cols, rows >= 1 and at least two junctions")
    sx, sy = (float(v) for v in spacing)
    if sx < 4 or sy < 4:
        raise ValueError("spacing must be at least 4 m")
    depth_max = min(sx, sy) / 4
    room_depths = tuple(float(r) for r in room_depths)
    if not room_depths or min(room_depths) <= 0 or max(room_depths) > depth_max:
        raise ValueError(f"room_depths must be in (0, {depth_max:g}] (a quarter of spacing)")
    lo_doors, hi_doors = (int(v) for v in doors_per_corridor)
    if not 0 <= lo_doors <= hi_doors:
        raise ValueError("doors_per_corridor must be (lo, hi) with 0 <= lo <= hi")
    clear = dict(OFFICE_CLEARANCE)
    clear.update(clearances or {})

    # Lattice corridors; a random spanning tree keeps the floor connected.
    def jid(c, r):
        return r * cols + c

    lattice = []
    for r in range(rows):
        for c in range(cols):
            if c + 1 < cols:
                lattice.append((jid(c, r), jid(c + 1, r)))
            if r + 1 < rows:
                lattice.append((jid(c, r), jid(c, r + 1)))
    order = rng.permutation(len(lattice))
    parent = list(range(cols * rows))

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    keep = [False] * len(lattice)
    for i in order:
        a, b = lattice[i]
        if find(a) != find(b):
            parent[find(a)] = find(b)
            keep[i] = True
    for i in range(len(lattice)):
        if not keep[i]:
            keep[i] = bool(rng.random() < corridor_prob)
    corridors = [lattice[i] for i in range(len(lattice)) if keep[i]]

    d = _Drawing()
    for r in range(rows):
        for c in range(cols):
            d.add_vertex((c * sx, r * sy), "junction")
    for a, b in corridors:
        pa, pb = d.pos[a], d.pos[b]
        span = float(np.hypot(*(pb - pa)))
        unit = (pb - pa) / span
        normal = np.array([-unit[1], unit[0]])
        positions = np.arange(math.ceil(span / 4), math.floor(3 * span / 4) + 1)
        n_doors = int(rng.integers(lo_doors, hi_doors + 1))
        n_doors = min(n_doors, len(positions))
        chosen = sorted(rng.choice(positions, size=n_doors, replace=False)) if n_doors else []
        prev = a
        for t in chosen:
            p = pa + unit * float(t)
            door = d.add_vertex(p, "door")
            d.add_edge(prev, door)
            sides = [1.0, -1.0] if rng.random() < 0.15 else [1.0 if rng.random() < 0.5 else -1.0]
            for side in sides:
                depth = float(room_depths[int(rng.integers(len(room_depths)))])
                room = d.add_vertex(p + side * depth * normal, "room")
                d.add_edge(door, room)
            if len(sides) == 2:
                d.kind[door] = "crossing"
            prev = door
        d.add_edge(prev, b)
    # Corners get a spur; degree-3/4 lattice junctions are named by degree.
    for v in range(cols * rows):
        deg = d.degree(v)
        if deg == 2:
            dirs = [d.points_from(e, v)[1] - d.pos[v] for e in d.inc[v]]
            dirs = [u / np.hypot(*u) for u in dirs]
            if abs(float(np.dot(dirs[0], dirs[1]))) < 0.5:  # a turn, not straight on
                out = -(dirs[0] + dirs[1])
                out = out / np.hypot(*out)
                if corner_spurs:
                    tip = d.add_vertex(d.pos[v] + out * 1.0 * math.sqrt(2), "spur")
                    d.add_edge(v, tip)
                    d.kind[v] = "corner"
        elif deg == 4:
            d.kind[v] = "crossing"
        elif deg == 1:
            d.kind[v] = "room"
    d.contract_degree_two()
    vfeat = {}
    for v in d.vertices():
        values = clear[d.kind[v]]
        vfeat[v] = float(values[int(rng.integers(len(values)))])
    params = {
        "cols": cols,
        "rows": rows,
        "spacing": [sx, sy],
        "corridor_prob": corridor_prob,
        "doors_per_corridor": [lo_doors, hi_doors],
        "room_depths": list(room_depths),
        "corner_spurs": corner_spurs,
    }
    return d.to_placed(
        lambda e: round(d.length(e), 9),
        lambda v: vfeat[v],
        name="office",
        params=params,
    )


# --------------------------------------------------------------------------------------
# Aliased world (paper Fig. 5)
# --------------------------------------------------------------------------------------


def _value_classes(values: np.ndarray, k: int | None, what: str) -> np.ndarray:
    """Collapse feature rows to exactly ``k`` distinct rows (None: keep them).

    The distinct rows, sorted lexicographically, are split into ``k`` contiguous runs of
    near-equal size; each row becomes the mean of its run's distinct rows.
    """
    values = np.asarray(values, dtype=np.float64)
    if k is None:
        return values.copy()
    k = int(k)
    uniq, inverse = np.unique(values, axis=0, return_inverse=True)
    inverse = np.asarray(inverse).reshape(-1)
    if not 1 <= k <= len(uniq):
        raise ValueError(f"{what}: asked for {k} distinct values, the base map has {len(uniq)}")
    runs = np.array_split(np.arange(len(uniq)), k)
    rep = np.empty_like(uniq)
    for run in runs:
        rep[run] = uniq[run].mean(axis=0)
    return rep[inverse]


def aliased_world(
    rng,
    base: PlacedWorld | None = None,
    *,
    copies: int = 3,
    links: int = 2,
    columns: int | None = None,
    mirror: bool = True,
    edge_values: int | None = None,
    vertex_values: int | None = None,
    gap: float | None = None,
    target: PlacedWorld | None = None,
) -> PlacedWorld:
    """A larger, heavily aliased map made of copies of ``base`` (paper Fig. 5).

    ``copies`` copies of the base map (default: ``office_world(rng)``) are laid out on a
    grid of ``columns`` columns (default: ``ceil(sqrt(copies))``), ``gap`` metres apart
    (default: a fifth of the base's smaller side, at least 4 m); with ``mirror`` every
    other copy is the base's mirror image (the same places and corridors, the reverse
    cyclic order). Every pair of grid neighbours is joined by up to ``links`` extra
    corridors: the shortest straight segments between two degree-3 vertices that cross
    nothing (those vertices become degree 4). Every vertex and edge is a copy of a base
    element (``vertex_source``/``edge_source``) with its source's true features; a link
    corridor copies a random base edge. So places share measurement distributions, as
    the copied library measurements of the paper do.

    ``edge_values``/``vertex_values``: if given, the base's distinct edge (vertex) features
    are first collapsed into exactly that many distinct values (``_value_classes``), so
    the result has exactly that many distinct edge lengths (vertex features).

    With ``target`` (a larger placed world, e.g. ``office_world(seed, cols=5, rows=3)``)
    no copies are laid out: the target keeps its own structure and every one of its
    elements copies a base element instead -- a vertex a random base vertex of the same
    kind (else of the same degree, else any), an edge the base edge nearest in length
    (ties at random). The structure is then not repeated, only the measurements are.
    """
    rng = as_rng(rng)
    if base is None:
        base = office_world(rng)
    if target is not None:
        return _alias_onto(rng, base, target, edge_values, vertex_values)
    copies, links = int(copies), int(links)
    if copies < 1:
        raise ValueError("copies must be >= 1")
    if links < 1 and copies > 1:
        raise ValueError("links must be >= 1 to join the copies")
    if columns is None:
        columns = math.ceil(math.sqrt(copies))
    columns = max(1, min(int(columns), copies))
    bw = base.world
    efeat = _value_classes(bw.edge_features, edge_values, "edge_values")
    vfeat = _value_classes(bw.vertex_features, vertex_values, "vertex_values")
    xmin, ymin, xmax, ymax = base.bounds()
    width, height = xmax - xmin, ymax - ymin
    if gap is None:
        gap = max(4.0, min(width, height) / 5)
    d = _Drawing()
    edge_feature: dict[int, np.ndarray] = {}
    vids: dict[tuple[int, int], list[int]] = {}
    for c in range(copies):
        i, j = c % columns, c // columns
        flip = mirror and (i + j) % 2 == 1

        def place(p, i=i, j=j, flip=flip):
            p = np.array(p, dtype=np.float64)
            if flip:
                p[..., 0] = xmin + xmax - p[..., 0]
            p[..., 0] += i * (width + gap)
            p[..., 1] += j * (height + gap)
            return p

        ids = [
            d.add_vertex(place(base.positions[x]), base.vertex_kind[x], src=x)
            for x in range(bw.num_vertices)
        ]
        vids[i, j] = ids
        for e, (x, _, w, _) in enumerate(bw.edges()):
            f = d.add_edge(ids[x], ids[w], place(base.polylines[e]), src=e)
            edge_feature[f] = efeat[e]
    made = 0
    for (i, j), ids in sorted(vids.items()):
        for nb in ((i + 1, j), (i, j + 1)):
            if nb not in vids:
                continue
            joined = _link_copies(d, ids, vids[nb], links, rng, bw.num_edges, edge_feature, efeat)
            if joined == 0:
                raise ValueError(f"could not join copies {(i, j)} and {nb} without a crossing")
            made += joined
    params = {
        "base": base.name,
        "base_params": base.params,
        "copies": copies,
        "links": links,
        "columns": columns,
        "mirror": mirror,
        "links_made": made,
        "edge_values": edge_values,
        "vertex_values": vertex_values,
        "gap": gap,
    }
    return d.to_placed(
        lambda e: edge_feature[e],
        lambda v: vfeat[d.vsrc[v]],
        name="aliased",
        params=params,
    )


def _alias_onto(rng, base, target, edge_values, vertex_values) -> PlacedWorld:
    bw, tw = base.world, target.world
    efeat = _value_classes(bw.edge_features, edge_values, "edge_values")
    vfeat = _value_classes(bw.vertex_features, vertex_values, "vertex_values")
    bdeg = bw.degrees()
    vsrc = np.empty(tw.num_vertices, dtype=np.int64)
    for x in range(tw.num_vertices):
        pool = [y for y in range(bw.num_vertices) if base.vertex_kind[y] == target.vertex_kind[x]]
        if not pool:
            pool = [y for y in range(bw.num_vertices) if bdeg[y] == tw.degree(x)]
        if not pool:
            pool = list(range(bw.num_vertices))
        vsrc[x] = pool[int(rng.integers(len(pool)))]
    blen = np.linalg.norm(bw.edge_features, axis=1)
    esrc = np.empty(tw.num_edges, dtype=np.int64)
    for e in range(tw.num_edges):
        gap = np.abs(blen - np.linalg.norm(tw.edge_features[e]))
        near = np.flatnonzero(gap <= gap.min() + 1e-9)
        esrc[e] = near[int(rng.integers(len(near)))]
    world = World(tw.rotation, efeat[esrc], vfeat[vsrc])
    _check_world(world)
    return PlacedWorld(
        world=world,
        positions=target.positions,
        polylines=target.polylines,
        vertex_source=readonly(vsrc),
        edge_source=readonly(esrc),
        vertex_kind=target.vertex_kind,
        name="aliased",
        params={
            "base": base.name,
            "base_params": base.params,
            "target": target.name,
            "target_params": target.params,
            "edge_values": edge_values,
            "vertex_values": vertex_values,
        },
    )


def _link_copies(d: _Drawing, left, right, links, rng, num_base_edges, edge_feature, efeat):
    """Join two copies by up to ``links`` crossing-free straight corridors between
    degree-3 vertices, shortest first (random order among equal lengths)."""
    pairs = [(a, b) for a in left if d.degree(a) == 3 for b in right if d.degree(b) == 3]
    keys = rng.random(len(pairs))

    def rank(i):
        a, b = pairs[i]
        return round(float(np.hypot(*(d.pos[b] - d.pos[a]))), 6), keys[i]

    joined = 0
    for i in sorted(range(len(pairs)), key=rank):
        if joined >= links:
            break
        a, b = pairs[i]
        if d.degree(a) != 3 or d.degree(b) != 3:
            continue
        if _link_blocked(d, d.pos[a], d.pos[b], a, b):
            continue
        f = d.add_edge(a, b, src=int(rng.integers(num_base_edges)))
        edge_feature[f] = efeat[d.esrc[f]]
        joined += 1
    return joined


def _link_blocked(d: _Drawing, p, q, a, b) -> bool:
    """Whether segment pq (from vertex a to b) touches the drawing anywhere but a and b,
    or leaves a or b in the direction of an existing edge."""
    for v, (s, t) in ((a, (p, q)), (b, (q, p))):
        ang = math.atan2(t[1] - s[1], t[0] - s[0]) % (2 * math.pi)
        for other, _, _ in d.ends(v):
            diff = abs((other - ang + math.pi) % (2 * math.pi) - math.pi)
            if diff < math.radians(10):
                return True
    for e, s1, s2 in d.segments():
        ea, eb, _ = d.edges[e]
        if not _segments_touch(p, q, s1, s2):
            continue
        # Touching only at a shared end point is fine.
        shared = [v for v in (a, b) if v in (ea, eb)]
        if shared:
            ok = True
            for v in shared:
                pv = d.pos[v]
                if not (np.allclose(s1, pv) or np.allclose(s2, pv)):
                    ok = False
            if ok:
                continue
        return True
    for v in d.vertices():
        if v in (a, b):
            continue
        if _point_near_segment(d.pos[v], p, q, 0.5):
            return True
    return False


def _point_near_segment(c, p, q, r) -> bool:
    pq = q - p
    t = float(np.clip(np.dot(c - p, pq) / np.dot(pq, pq), 0.0, 1.0))
    return float(np.hypot(*(p + t * pq - c))) < r
