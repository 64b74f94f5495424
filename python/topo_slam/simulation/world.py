"""Worlds for multi-hypothesis topological SLAM: the place graph a robot drives through.

A *world* is a complete rotation system (MODEL.md section 1): vertex ``x`` has
``deg(x) >= 1`` slots numbered counter-clockwise, and every slot ``(x, s)`` holds its
twin ``(w, t)``. Parallel edges and self-loops are allowed. Every undirected edge has a
true feature vector (e.g. its length) and every vertex one (e.g. its clearance).

:func:`default_world` is the demo's office floor; :func:`random_planar_world` and
:func:`random_world` draw random ones from a caller-supplied ``numpy.random.Generator``.
Only numpy and the standard library are used, so this module works without the engine.
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass, field

import numpy as np

from topo_slam._arrays import array_key, fields_equal, readonly

__all__ = [
    "World",
    "default_world",
    "default_world_layout",
    "random_planar_world",
    "random_world",
]

Slot = tuple[int, int]


def _float_matrix(a, rows: int | None, name: str) -> np.ndarray:
    """``a`` as a read-only (rows, d) float64 array with d >= 1 and finite entries."""
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim != 2:
        raise ValueError(f"{name} must be 2-D, got shape {arr.shape}")
    if rows is not None and arr.shape[0] != rows:
        raise ValueError(f"{name} must have {rows} rows, got shape {arr.shape}")
    if arr.shape[1] < 1:
        raise ValueError(f"{name} must have at least one column, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains non-finite values")
    return readonly(arr)


def _value_rows(values, name: str) -> np.ndarray:
    """A value set as rows of feature vectors: scalars become 1-vectors."""
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2 or arr.shape[0] < 1 or arr.shape[1] < 1:
        raise ValueError(f"{name} must be a non-empty sequence of scalars or vectors")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains non-finite values")
    return arr


# --------------------------------------------------------------------------------------
# World
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class World:
    """A complete rotation system with true edge and vertex features.

    ``rotation[x][s]`` is the twin ``(w, t)`` of slot ``(x, s)``; slots of a vertex are
    numbered counter-clockwise. ``edge_features[e]`` belongs to the undirected edge with
    id ``e`` (see ``edge_id``), ``vertex_features[x]`` to vertex ``x``.
    """

    rotation: tuple[tuple[tuple[int, int], ...], ...]
    edge_features: np.ndarray
    vertex_features: np.ndarray
    _edge_of: tuple[tuple[int, ...], ...] = field(init=False, repr=False, compare=False)
    _edges: tuple[tuple[int, int, int, int], ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        try:
            rot = [list(row) for row in self.rotation]
        except TypeError:
            raise ValueError(
                "rotation must be a sequence of per-vertex sequences of twins"
            ) from None
        n = len(rot)
        if n < 1:
            raise ValueError("a world needs at least one vertex")
        norm: list[tuple[Slot, ...]] = []
        for x, row in enumerate(rot):
            if len(row) < 1:
                raise ValueError(f"vertex {x} has degree 0; every degree must be >= 1")
            out = []
            for s, twin in enumerate(row):
                try:
                    w, t = twin
                    # operator.index accepts numpy integers but not floats.
                    w, t = operator.index(w), operator.index(t)
                except (TypeError, ValueError):
                    raise ValueError(
                        f"rotation[{x}][{s}] must be a pair (w, t), got {twin!r}"
                    ) from None
                out.append((w, t))
            norm.append(tuple(out))
        for x, row in enumerate(norm):
            for s, (w, t) in enumerate(row):
                if not 0 <= w < n:
                    raise ValueError(f"twin of slot ({x}, {s}) is ({w}, {t}): vertex out of range")
                if not 0 <= t < len(norm[w]):
                    raise ValueError(
                        f"twin of slot ({x}, {s}) is ({w}, {t}): slot out of range"
                        f" (vertex {w} has degree {len(norm[w])})"
                    )
                if (w, t) == (x, s):
                    raise ValueError(f"slot ({x}, {s}) is its own twin")
                if norm[w][t] != (x, s):
                    raise ValueError(
                        f"twin is not involutive: ({x}, {s}) -> ({w}, {t}) -> {norm[w][t]}"
                    )
        rotation = tuple(norm)
        object.__setattr__(self, "rotation", rotation)

        # Edge ids in order of first appearance, scanning slots lexicographically: the
        # first end met is therefore the lexicographically smaller one.
        edge_of = [[-1] * len(row) for row in rotation]
        edges = []
        for x, row in enumerate(rotation):
            for s, (w, t) in enumerate(row):
                if edge_of[x][s] < 0:
                    edge_of[x][s] = edge_of[w][t] = len(edges)
                    edges.append((x, s, w, t))
        object.__setattr__(self, "_edge_of", tuple(tuple(r) for r in edge_of))
        object.__setattr__(self, "_edges", tuple(edges))

        object.__setattr__(
            self,
            "edge_features",
            _float_matrix(self.edge_features, len(edges), "edge_features"),
        )
        object.__setattr__(
            self,
            "vertex_features",
            _float_matrix(self.vertex_features, n, "vertex_features"),
        )

    def __eq__(self, other):
        return fields_equal(self, other)

    def __hash__(self):
        return hash(
            (
                self.rotation,
                array_key(self.edge_features),
                array_key(self.vertex_features),
            )
        )

    # --- sizes ------------------------------------------------------------------------

    @property
    def num_vertices(self) -> int:
        return len(self.rotation)

    @property
    def num_edges(self) -> int:
        return len(self._edges)

    @property
    def edge_dim(self) -> int:
        return self.edge_features.shape[1]

    @property
    def vertex_dim(self) -> int:
        return self.vertex_features.shape[1]

    def degree(self, x: int) -> int:
        return len(self.rotation[x])

    def degrees(self) -> np.ndarray:
        """Degrees of all vertices, (N,) int64."""
        return np.array([len(r) for r in self.rotation], dtype=np.int64)

    def twin(self, x: int, s: int) -> Slot:
        return self.rotation[x][s]

    # --- edges ------------------------------------------------------------------------

    def edge_id(self, x: int, s: int) -> int:
        """Id of the undirected edge at slot ``(x, s)``."""
        return self._edge_of[x][s]

    def edges(self) -> list[tuple[int, int, int, int]]:
        """``(x, s, w, t)`` per edge id; ``(x, s)`` is the lexicographically smaller end."""
        return list(self._edges)

    # --- topology ---------------------------------------------------------------------

    def num_components(self) -> int:
        """How many connected components the world has."""
        parent = list(range(self.num_vertices))

        def find(a):
            while parent[a] != a:
                parent[a] = parent[parent[a]]
                a = parent[a]
            return a

        for x, _, w, _ in self._edges:
            rx, rw = find(x), find(w)
            if rx != rw:
                parent[rx] = rw
        return sum(1 for a in range(self.num_vertices) if find(a) == a)

    def face_lengths(self) -> list[int]:
        """The length (number of half-edges) of every face of the embedding the rotation
        system defines, in the order traced (from slot ``(0, 0)`` onwards). Its minimum is
        the face test's ``min_face`` for this world (docs/model.md 8.14)."""
        # Orbits of phi(x, s) = (w, (t + 1) mod deg w), (w, t) = twin(x, s): each orbit
        # walks once around one face of the embedding the rotation system defines.
        seen = [[False] * len(row) for row in self.rotation]
        lengths = []
        for x, row in enumerate(self.rotation):
            for s in range(len(row)):
                if seen[x][s]:
                    continue
                n, cx, cs = 0, x, s
                while not seen[cx][cs]:
                    seen[cx][cs] = True
                    n += 1
                    w, t = self.rotation[cx][cs]
                    cx, cs = w, (t + 1) % len(self.rotation[w])
                lengths.append(n)
        return lengths

    def _num_faces(self) -> int:
        return len(self.face_lengths())

    def is_connected(self) -> bool:
        return self.num_components() == 1

    def genus(self) -> int:
        """Genus of the rotation system: ``(2 C - V + E - F) / 2`` (C components)."""
        twice = 2 * self.num_components() - self.num_vertices + self.num_edges - self._num_faces()
        return twice // 2

    def is_planar(self) -> bool:
        """True iff ``V - E + F == 2 C``: planar with its given cyclic orders."""
        return self.genus() == 0

    # --- construction -----------------------------------------------------------------

    @classmethod
    def from_edges(cls, degrees, edge_list, edge_features, vertex_features) -> World:
        """Build a world from ``(x, s, w, t)`` edges covering every slot exactly once.

        ``edge_features[i]`` belongs to ``edge_list[i]``; the rows are reordered to the
        world's own edge numbering (see ``edge_id``).
        """
        degrees = [operator.index(d) for d in degrees]
        for x, d in enumerate(degrees):
            if d < 1:
                raise ValueError(f"vertex {x} has degree {d}; every degree must be >= 1")
        table: list[list[Slot | None]] = [[None] * d for d in degrees]
        owner: dict[Slot, int] = {}
        for i, edge in enumerate(edge_list):
            try:
                x, s, w, t = (operator.index(v) for v in edge)
            except (TypeError, ValueError):
                raise ValueError(f"edge_list[{i}] must be (x, s, w, t), got {edge!r}") from None
            for a, b in ((x, s), (w, t)):
                if not (0 <= a < len(degrees) and 0 <= b < degrees[a]):
                    raise ValueError(f"edge_list[{i}] names slot ({a}, {b}): out of range")
            if (x, s) == (w, t):
                raise ValueError(f"edge_list[{i}] joins slot ({x}, {s}) to itself")
            for a, b in ((x, s), (w, t)):
                if (a, b) in owner:
                    raise ValueError(
                        f"slot ({a}, {b}) is used by edge_list[{owner[a, b]}] and edge_list[{i}]"
                    )
                owner[a, b] = i
            table[x][s] = (w, t)
            table[w][t] = (x, s)
        for x, row in enumerate(table):
            for s, twin in enumerate(row):
                if twin is None:
                    raise ValueError(f"slot ({x}, {s}) is not covered by any edge")
        ef = np.asarray(edge_features, dtype=np.float64)
        if ef.ndim != 2 or ef.shape[0] != len(edge_list):
            raise ValueError(
                f"edge_features must have shape ({len(edge_list)}, d_e), got {ef.shape}"
            )
        rotation = tuple(tuple(twin for twin in row if twin is not None) for row in table)
        # Order of first appearance scanning (x, s) lexicographically, as in __post_init__.
        order = []
        done = set()
        for x, twins in enumerate(rotation):
            for s in range(len(twins)):
                i = owner[x, s]
                if i not in done:
                    done.add(i)
                    order.append(i)
        return cls(rotation, ef[order], vertex_features)


# --------------------------------------------------------------------------------------
# Default world: a small office floor (paper Fig. 1)
# --------------------------------------------------------------------------------------

# Corridor junctions 0-6, rooms (dead ends) 7-13; coordinates in metres.
_DEFAULT_COORDS = (
    (0.0, 0.0),  # 0 west end of the south corridor
    (2.0, 0.0),  # 1 south corridor, closet door
    (6.0, 0.0),  # 2 south corridor crossing (degree 4)
    (10.0, 0.0),  # 3 south-east corner
    (0.0, 4.0),  # 4 north-west corner
    (6.0, 4.0),  # 5 north corridor crossing (degree 4)
    (10.0, 4.0),  # 6 north-east corner
    (-2.0, 0.0),  # 7 room off 0
    (2.0, -2.0),  # 8 closet off 1
    (6.0, -2.0),  # 9 room off 2
    (12.0, 0.0),  # 10 room off 3
    (0.0, 6.0),  # 11 closet off 4
    (6.0, 6.0),  # 12 room off 5
    (10.0, 6.0),  # 13 room off 6
)
_DEFAULT_EDGES = (
    (0, 1),
    (1, 2),
    (2, 3),
    (4, 5),
    (5, 6),
    (0, 4),
    (2, 5),
    (3, 6),
    (0, 7),
    (1, 8),
    (2, 9),
    (3, 10),
    (4, 11),
    (5, 12),
    (6, 13),
)
# Clearance: 1.0 in corridors and closets, 1.5 at the two wide crossings and in rooms.
_DEFAULT_CLEARANCE = (
    1.0,
    1.0,
    1.5,
    1.0,
    1.0,
    1.5,
    1.0,
    1.5,
    1.0,
    1.5,
    1.5,
    1.0,
    1.5,
    1.5,
)


def default_world_layout() -> np.ndarray:
    """Vertex coordinates (metres) of ``default_world()``, (N, 2), for plotting."""
    return np.array(_DEFAULT_COORDS, dtype=np.float64)


def _world_from_layout(coords, edge_pairs, vertex_features) -> World:
    """Straight-line drawing -> rotation system, slots counter-clockwise by angle
    starting from east, edge feature = Euclidean length."""
    coords = np.asarray(coords, dtype=np.float64)
    ends: list[list[tuple[float, int, int]]] = [[] for _ in range(len(coords))]
    for e, (a, b) in enumerate(edge_pairs):
        for p, q, end in ((a, b, 0), (b, a, 1)):
            dx, dy = coords[q] - coords[p]
            ends[p].append((math.atan2(dy, dx) % (2 * math.pi), e, end))
    slot_of = {}
    for x, lst in enumerate(ends):
        lst.sort()
        for s, (_, e, end) in enumerate(lst):
            slot_of[e, end] = (x, s)
    edge_list = [(*slot_of[e, 0], *slot_of[e, 1]) for e in range(len(edge_pairs))]
    lengths = [[float(np.hypot(*(coords[b] - coords[a])))] for a, b in edge_pairs]
    return World.from_edges([len(lst) for lst in ends], edge_list, lengths, vertex_features)


def default_world() -> World:
    """The demo world: a small office floor like paper Fig. 1.

    14 vertices, 15 edges: two corridor loops (7 junctions, degrees 3 and 4) with seven
    rooms as dead ends. Edge lengths take only the values 2, 4 and 6 m and clearances
    only 1.0 and 1.5 m, so many places look alike (perceptual aliasing). Vertex 0 is the
    west end of the south corridor. Planar with its cyclic order.
    """
    world = _world_from_layout(
        _DEFAULT_COORDS,
        _DEFAULT_EDGES,
        np.array(_DEFAULT_CLEARANCE, dtype=np.float64)[:, None],
    )
    assert world.is_planar() and world.is_connected()
    return world


# --------------------------------------------------------------------------------------
# Random worlds
# --------------------------------------------------------------------------------------


def _finish_world(
    rng: np.random.Generator,
    rot: list[list[int]],
    edge_values,
    vertex_values,
) -> World:
    """Mutable half-edge form -> World with random labels and features.

    ``rot[x]`` lists half-edge ids counter-clockwise; the twin of half-edge ``h`` is
    ``h ^ 1``. Vertices are relabelled at random and each cyclic order gets a random
    slot 0, so that neither vertex 0 nor slot 0 is special.
    """
    n = len(rot)
    perm = rng.permutation(n)  # old vertex -> new vertex
    new_rot: list[list[int]] = [[] for _ in range(n)]
    for x, lst in enumerate(rot):
        shift = int(rng.integers(len(lst)))
        new_rot[perm[x]] = lst[shift:] + lst[:shift]
    where: dict[int, Slot] = {}
    for x, lst in enumerate(new_rot):
        for s, h in enumerate(lst):
            where[h] = (x, s)
    rotation = tuple(tuple(where[h ^ 1] for h in lst) for lst in new_rot)
    num_edges = sum(len(lst) for lst in rot) // 2
    ev = _value_rows(edge_values, "edge_values")
    vv = _value_rows(vertex_values, "vertex_values")
    edge_features = ev[rng.integers(len(ev), size=num_edges)]
    vertex_features = vv[rng.integers(len(vv), size=n)]
    return World(rotation, edge_features, vertex_features)


def random_planar_world(
    rng: np.random.Generator,
    num_vertices: int,
    *,
    extra_edges: int | None = None,
    allow_parallel: bool = True,
    allow_self_loops: bool = True,
    edge_values=(1.0, 2.0, 3.0),
    vertex_values=(1.0, 2.0),
) -> World:
    """A random connected rotation system that is planar with its cyclic order.

    Grown from one edge between two vertices (a single vertex with a self-loop when
    ``num_vertices == 1``) by, in random interleaving, ``num_vertices - 2`` pendant
    attachments (a new degree-1 vertex inserted at a random corner) and ``extra_edges``
    chords (a new edge between two corners of the same face, which keeps the map planar;
    it may be a parallel edge or a self-loop when allowed). A chord with no admissible
    pair of corners left is dropped, so ``num_edges <= num_vertices - 1 + extra_edges``
    (equality unless parallel edges or self-loops are forbidden and the map is dense).
    For one vertex the starting self-loop counts as one of the extra edges.

    ``extra_edges`` defaults to ``num_vertices // 4``. Features are drawn uniformly from
    the small value sets (scalars give dimension 1; rows give vectors), so places alias.
    """
    num_vertices = int(num_vertices)
    if num_vertices < 1:
        raise ValueError("num_vertices must be >= 1")
    if extra_edges is None:
        extra_edges = num_vertices // 4
    extra_edges = int(extra_edges)
    if extra_edges < 0:
        raise ValueError("extra_edges must be >= 0")

    owner: list[int] = []  # half-edge -> vertex
    rot: list[list[int]] = []  # vertex -> half-edges, counter-clockwise
    pairs: set[tuple[int, int]] = set()  # vertex pairs already joined (parallel test)

    def new_edge(x, y):
        h = len(owner)
        owner.extend((x, y))
        pairs.add((min(x, y), max(x, y)))
        return h, h + 1

    if num_vertices == 1:
        if not allow_self_loops:
            raise ValueError("a one-vertex world needs a self-loop")
        rot.append(list(new_edge(0, 0)))
        chords = max(extra_edges - 1, 0)
    else:
        a, b = new_edge(0, 1)
        rot.extend(([a], [b]))
        chords = extra_edges

    def insert_before(h_new, k):
        lst = rot[owner[k]]
        lst.insert(lst.index(k), h_new)

    def face_of(k):
        # Orbit of k under phi(h) = succ(twin(h)). The corner just before each member
        # (between its counter-clockwise predecessor and it) lies on this face.
        orbit = [k]
        h = k
        while True:
            g = h ^ 1
            lst = rot[owner[g]]
            h = lst[(lst.index(g) + 1) % len(lst)]
            if h == k:
                return orbit
            orbit.append(h)

    def admissible(k1, k2):
        x1, x2 = owner[k1], owner[k2]
        if x1 == x2 and not allow_self_loops:
            return False
        return allow_parallel or (min(x1, x2), max(x1, x2)) not in pairs

    def add_chord():
        k1 = k2 = None
        # Rejection sampling first (cheap); exhaustive search only when it keeps failing.
        for _ in range(32):
            c1 = int(rng.integers(len(owner)))
            orbit = face_of(c1)
            c2 = orbit[int(rng.integers(len(orbit)))]
            if admissible(c1, c2):
                k1, k2 = c1, c2
                break
        else:
            candidates = []
            seen = set()
            for c in range(len(owner)):
                if c in seen:
                    continue
                orbit = face_of(c)
                seen.update(orbit)
                for i, c1 in enumerate(orbit):
                    for c2 in orbit[i:]:
                        if admissible(c1, c2):
                            candidates.append((c1, c2))
            if not candidates:
                return False
            k1, k2 = candidates[int(rng.integers(len(candidates)))]
        n1, n2 = new_edge(owner[k1], owner[k2])
        # Splitting the face at the corners before k1 and before k2 (also when they are
        # the same corner) raises F by one with E: V - E + F is unchanged.
        insert_before(n1, k1)
        insert_before(n2, k2)
        return True

    def add_pendant():
        k = int(rng.integers(len(owner)))
        y = len(rot)
        h, g = new_edge(owner[k], y)
        insert_before(h, k)
        rot.append([g])

    ops = np.array([0] * (num_vertices - len(rot)) + [1] * chords, dtype=np.int8)
    rng.shuffle(ops)
    deferred = 0
    for op in ops:
        if op == 0:
            add_pendant()
        elif not add_chord():
            deferred += 1  # a later, larger map may have room for it
    for _ in range(deferred):
        if not add_chord():
            break
    return _finish_world(rng, rot, edge_values, vertex_values)


def random_world(
    rng: np.random.Generator,
    num_vertices: int,
    num_edges: int,
    *,
    allow_self_loops: bool = True,
    edge_values=(1.0, 2.0, 3.0),
    vertex_values=(1.0, 2.0),
) -> World:
    """A random connected rotation system, planar or not; parallel edges allowed.

    A random recursive spanning tree plus ``num_edges - num_vertices + 1`` edges between
    uniform random endpoints, with the slots at every vertex in random order.
    """
    num_vertices, num_edges = int(num_vertices), int(num_edges)
    if num_vertices < 1:
        raise ValueError("num_vertices must be >= 1")
    if num_edges < num_vertices - 1:
        raise ValueError("num_edges must be >= num_vertices - 1 (connected)")
    if num_vertices == 1 and (num_edges < 1 or not allow_self_loops):
        raise ValueError("a one-vertex world needs at least one self-loop")
    pairs = [(int(rng.integers(i)), i) for i in range(1, num_vertices)]
    while len(pairs) < num_edges:
        x, y = (int(v) for v in rng.integers(num_vertices, size=2))
        if x != y or allow_self_loops:
            pairs.append((x, y))
    rot: list[list[int]] = [[] for _ in range(num_vertices)]
    for e, (x, y) in enumerate(pairs):
        rot[x].append(2 * e)
        rot[y].append(2 * e + 1)
    rot = [[lst[i] for i in rng.permutation(len(lst))] for lst in rot]
    return _finish_world(rng, rot, edge_values, vertex_values)
