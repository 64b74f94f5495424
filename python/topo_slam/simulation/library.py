"""Recorded measurements and exploring walks (the paper's section VI set-up).

:class:`MeasurementLibrary` is the paper's measurement set-up: a few recorded
measurements per edge and per vertex (recorded here from a noise model, or given by the
user), replayed in any walk order: the ``j``-th visit of an element always gets the same
record, whatever walk led there. Copies of one base element share its records.

:func:`make_walk` simulates a walk with the policies ``"uniform"`` and ``"no_reversal"``
(``random_walk``) or ``"explore"`` (:func:`explore_walk`: prefer untraversed corridors),
with Gaussian noise or replayed library measurements.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from topo_slam._arrays import readonly
from topo_slam.simulation.generators import PlacedWorld, as_rng
from topo_slam.simulation.walk import Walk, random_walk, scripted_walk, slip_probability
from topo_slam.simulation.world import World

__all__ = ["POLICIES", "MeasurementLibrary", "explore_walk", "make_walk"]

POLICIES = ("uniform", "no_reversal", "explore")


# --------------------------------------------------------------------------------------
# Measurement library (paper section VI)
# --------------------------------------------------------------------------------------


def _records_tuple(records, what) -> tuple[np.ndarray, ...]:
    out = []
    for i, r in enumerate(records):
        arr = np.asarray(r, dtype=np.float64)
        if arr.ndim == 1:
            arr = arr[:, None]
        if arr.ndim != 2 or arr.shape[0] < 1 or arr.shape[1] < 1:
            raise ValueError(f"{what}[{i}] must be a non-empty (n, d) array of records")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{what}[{i}] has non-finite values")
        out.append(readonly(arr))
    if not out:
        raise ValueError(f"{what} is empty")
    dims = {a.shape[1] for a in out}
    if len(dims) != 1:
        raise ValueError(f"{what}: all records must have one dimension, got {sorted(dims)}")
    return tuple(out)


@dataclass(frozen=True, eq=False)
class MeasurementLibrary:
    """Recorded measurements per edge and per vertex, replayed in any walk order.

    ``edge_records[c]`` is an ``(n_c, d_e)`` array of recorded measurements of edge
    class ``c``; world edge ``e`` is in class ``edge_class[e]`` (likewise for vertices).
    The ``j``-th visit (``j = 0, 1, ...``) of world edge ``e`` gets record
    ``perm(e, j // n)[j % n]``, with ``perm(e, cycle)`` a permutation of the class's
    records drawn from a generator seeded by ``(seed, kind, e, cycle)``: every record is
    used once per cycle, and the measurement depends only on the element and its visit
    number, never on the walk that led there. The start vertex's first measurement
    (``initial_vertex_measurement``) is its visit 0.
    """

    edge_records: tuple[np.ndarray, ...]
    vertex_records: tuple[np.ndarray, ...]
    edge_class: np.ndarray
    vertex_class: np.ndarray
    seed: int = 0
    _perms: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self):
        object.__setattr__(self, "edge_records", _records_tuple(self.edge_records, "edge_records"))
        object.__setattr__(
            self, "vertex_records", _records_tuple(self.vertex_records, "vertex_records")
        )
        for name, recs in (
            ("edge_class", self.edge_records),
            ("vertex_class", self.vertex_records),
        ):
            cls = np.asarray(getattr(self, name), dtype=np.int64).reshape(-1)
            if cls.size and (cls.min() < 0 or cls.max() >= len(recs)):
                raise ValueError(f"{name} refers to a class outside 0..{len(recs) - 1}")
            object.__setattr__(self, name, readonly(cls))
        object.__setattr__(self, "seed", int(self.seed))

    # --- construction -----------------------------------------------------------------

    @classmethod
    def record(
        cls,
        world: World | PlacedWorld,
        rng,
        *,
        trials: int = 10,
        edge_sd=0.15,
        vertex_sd=0.05,
        edge_class=None,
        vertex_class=None,
        seed: int | None = None,
    ) -> MeasurementLibrary:
        """Record ``trials`` measurements of every element class from a noise model.

        A record is the class's true feature plus ``N(0, sd^2)`` noise per component
        (``edge_sd``/``vertex_sd`` scalars or per component). Classes default to the
        placed world's sources (copies share their source's records) or to one class per
        element for a bare World. ``seed`` (default: drawn from ``rng``) seeds replay.
        """
        rng = as_rng(rng)
        placed = world if isinstance(world, PlacedWorld) else None
        w: World = world.world if isinstance(world, PlacedWorld) else world
        trials = int(trials)
        if trials < 1:
            raise ValueError("trials must be >= 1")
        if edge_class is None:
            edge_class = placed.edge_source if placed else np.arange(w.num_edges)
        if vertex_class is None:
            vertex_class = placed.vertex_source if placed else np.arange(w.num_vertices)
        ec = _dense_classes(edge_class, w.num_edges, "edge_class")
        vc = _dense_classes(vertex_class, w.num_vertices, "vertex_class")
        esd = _sd(edge_sd, w.edge_dim, "edge_sd")
        vsd = _sd(vertex_sd, w.vertex_dim, "vertex_sd")
        erec = _class_records(rng, ec, w.edge_features, trials, esd, "edge")
        vrec = _class_records(rng, vc, w.vertex_features, trials, vsd, "vertex")
        if seed is None:
            seed = int(rng.integers(2**31))
        return cls(erec, vrec, ec, vc, seed)

    @classmethod
    def from_records(
        cls, edge_records, vertex_records, edge_class=None, vertex_class=None, seed: int = 0
    ) -> MeasurementLibrary:
        """A library of user-given records (e.g. real data): class ``c``'s records are
        ``edge_records[c]``; classes default to one per element."""
        if edge_class is None:
            edge_class = np.arange(len(edge_records))
        if vertex_class is None:
            vertex_class = np.arange(len(vertex_records))
        return cls(tuple(edge_records), tuple(vertex_records), edge_class, vertex_class, seed)

    # --- replay -----------------------------------------------------------------------

    def _record(self, kind: int, element: int, visit: int) -> np.ndarray:
        classes = self.edge_class if kind == 0 else self.vertex_class
        recs = (self.edge_records if kind == 0 else self.vertex_records)[int(classes[element])]
        n = recs.shape[0]
        cycle, r = divmod(int(visit), n)
        key = (kind, int(element), cycle)
        perm = self._perms.get(key)
        if perm is None:
            perm = np.random.default_rng((self.seed, kind, int(element), cycle)).permutation(n)
            self._perms[key] = perm
        return recs[perm[r]]

    def edge_measurement(self, edge: int, visit: int) -> np.ndarray:
        """The measurement of world edge ``edge`` at its ``visit``-th traversal (from 0)."""
        return self._record(0, edge, visit)

    def vertex_measurement(self, vertex: int, visit: int) -> np.ndarray:
        """The measurement of world vertex ``vertex`` at its ``visit``-th visit (from 0)."""
        return self._record(1, vertex, visit)

    def replay(self, world: World, walk: Walk) -> Walk:
        """``walk`` with its measurements replaced by library records (motions, odometry and
        junction angles kept).

        The records follow the path actually driven: step ``i`` traverses the world edge
        at slot ``(true_slots[i] + us[i] + slips[i]) mod deg`` (``Walk.slips``, wrong
        turns included), and the walk's slips are kept."""
        if len(self.edge_class) != world.num_edges or len(self.vertex_class) != (
            world.num_vertices
        ):
            raise ValueError("the library was recorded for a world of another size")
        tv, ts = walk.true_vertices, walk.true_slots
        ev: dict[int, int] = {}
        vv: dict[int, int] = {}

        def visit(counter, key):
            j = counter.get(key, 0)
            counter[key] = j + 1
            return j

        z0 = self.vertex_measurement(int(tv[0]), visit(vv, int(tv[0])))
        ze, zv = [], []
        slips = np.zeros(len(walk), np.int64) if walk.slips is None else walk.slips
        for i in range(len(walk)):
            v, a = int(tv[i]), int(ts[i])
            beta = (a + int(walk.us[i]) + int(slips[i])) % world.degree(v)
            e = world.edge_id(v, beta)
            ze.append(self.edge_measurement(e, visit(ev, e)))
            w = int(tv[i + 1])
            zv.append(self.vertex_measurement(w, visit(vv, w)))
        d_e = self.edge_records[0].shape[1]
        d_v = self.vertex_records[0].shape[1]
        return Walk(
            initial_degree=walk.initial_degree,
            initial_vertex_measurement=z0,
            us=walk.us,
            degrees=walk.degrees,
            edge_measurements=np.array(ze).reshape(len(walk), d_e),
            vertex_measurements=np.array(zv).reshape(len(walk), d_v),
            true_vertices=walk.true_vertices,
            true_slots=walk.true_slots,
            slips=slips,
            odometry=walk.odometry,
            distance=walk.distance,
            junction_angles=walk.junction_angles,
        )

    # --- statistics -------------------------------------------------------------------

    def noise(self) -> tuple[np.ndarray, np.ndarray]:
        """Pooled within-class variance per component: ``(edge_var, vertex_var)``.

        What one would give the tracker as ``edge_noise``/``vertex_noise`` (diagonal)
        after recording the library. Classes with one record contribute nothing; if no
        class has two records the result is NaN.
        """
        return _pooled_var(self.edge_records), _pooled_var(self.vertex_records)

    # --- files ------------------------------------------------------------------------

    def save(self, path) -> Path:
        """Write the library as an ``.npz`` file."""
        path = Path(path)
        arrays = {"edge_class": self.edge_class, "vertex_class": self.vertex_class}
        arrays["seed"] = np.array(self.seed)
        for i, r in enumerate(self.edge_records):
            arrays[f"edge_{i}"] = r
        for i, r in enumerate(self.vertex_records):
            arrays[f"vertex_{i}"] = r
        np.savez(path, **arrays)  # type: ignore[arg-type]
        return path if path.suffix == ".npz" else path.with_name(path.name + ".npz")

    @classmethod
    def load(cls, path) -> MeasurementLibrary:
        with np.load(path) as z:
            ne = sum(1 for k in z.files if k.startswith("edge_") and k != "edge_class")
            nv = sum(1 for k in z.files if k.startswith("vertex_") and k != "vertex_class")
            return cls(
                tuple(z[f"edge_{i}"] for i in range(ne)),
                tuple(z[f"vertex_{i}"] for i in range(nv)),
                z["edge_class"],
                z["vertex_class"],
                int(z["seed"]),
            )


def _dense_classes(classes, n, name) -> np.ndarray:
    arr = np.asarray(classes).reshape(-1)
    if arr.shape[0] != n:
        raise ValueError(f"{name} must have length {n}, got {arr.shape[0]}")
    _, dense = np.unique(arr, return_inverse=True)
    return np.asarray(dense, dtype=np.int64).reshape(-1)


def _sd(sd, dim, name) -> np.ndarray:
    arr = np.asarray(sd, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.full(dim, float(arr))
    if arr.shape != (dim,) or not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ValueError(f"{name} must be a finite scalar or ({dim},) array, >= 0")
    return arr


def _class_records(rng, classes, features, trials, sd, what) -> tuple[np.ndarray, ...]:
    out = []
    for c in range(int(classes.max()) + 1 if classes.size else 0):
        members = np.flatnonzero(classes == c)
        truth = features[members[0]]
        if not np.all(features[members] == truth):
            raise ValueError(f"{what} class {c} mixes elements with different true features")
        out.append(truth + rng.standard_normal((trials, features.shape[1])) * sd)
    return tuple(out)


def _pooled_var(records) -> np.ndarray:
    ss = sum(((r - r.mean(axis=0)) ** 2).sum(axis=0) for r in records)
    dof = sum(r.shape[0] - 1 for r in records)
    if dof == 0:
        return np.full(records[0].shape[1], np.nan)
    return np.asarray(ss / dof, dtype=np.float64)


# --------------------------------------------------------------------------------------
# Walks
# --------------------------------------------------------------------------------------


def _explore_us(world: World, steps: int, rng, start: int, start_slot: int) -> list[int]:
    """Motion inputs of an exploring robot (see explore_walk)."""
    traversed = np.zeros(world.num_edges, dtype=bool)
    v, a = start, start_slot
    us = []
    for _ in range(steps):
        deg = world.degree(v)
        fresh = [s for s in range(deg) if not traversed[world.edge_id(v, s)]]
        if fresh:
            beta = int(fresh[int(rng.integers(len(fresh)))])
        else:
            toward = _toward_unexplored(world, v, traversed, rng)
            if toward is None:  # everything explored: random, no immediate reversal
                options = [s for s in range(deg) if s != a] or [a]
                toward = int(options[int(rng.integers(len(options)))])
            beta = toward
        us.append((beta - a) % deg)
        traversed[world.edge_id(v, beta)] = True
        v, a = world.rotation[v][beta]
    return us


def _toward_unexplored(world: World, v: int, traversed, rng) -> int | None:
    """First departure slot of a shortest path from ``v`` to a vertex with an
    untraversed edge (ties broken at random), or None."""
    first: dict[int, int] = {v: -1}
    queue = deque([v])
    while queue:
        x = queue.popleft()
        if x != v and any(not traversed[world.edge_id(x, s)] for s in range(world.degree(x))):
            return first[x]
        for s in rng.permutation(world.degree(x)):
            w, _ = world.rotation[x][int(s)]
            if w not in first:
                first[w] = int(s) if x == v else first[x]
                queue.append(w)
    return None


def explore_walk(
    world: World,
    steps: int,
    rng,
    *,
    start: int = 0,
    start_slot: int = 0,
    edge_sd=0.1,
    vertex_sd=0.1,
    library: MeasurementLibrary | None = None,
    geometry=None,
    drift: float | None = None,
    heading_drift: float | None = None,
    junction_sd: float | None = None,
) -> Walk:
    """A walk that prefers unexplored corridors.

    At each place the robot leaves by a corridor it has never traversed (in either
    direction), chosen uniformly, if there is one; otherwise it heads along a shortest
    path to the nearest place with an untraversed corridor; once everything is
    traversed it walks at random without immediate reversal. It knows the world, as a
    simulation may; the tracker does not. Measurements: Gaussian noise as in
    ``simulation.random_walk`` or, with ``library``, replayed records. ``geometry``,
    ``drift``, ``heading_drift``, ``junction_sd``: odometry and junction angles, as in
    ``simulation.random_walk``.
    """
    rng = as_rng(rng)
    steps, start, start_slot = int(steps), int(start), int(start_slot)
    if steps < 0:
        raise ValueError("steps must be >= 0")
    if not 0 <= start < world.num_vertices or not 0 <= start_slot < world.degree(start):
        raise ValueError("start/start_slot out of range")
    us = _explore_us(world, steps, rng, start, start_slot)
    walk = scripted_walk(
        world,
        us,
        rng,
        start=start,
        start_slot=start_slot,
        edge_sd=edge_sd,
        vertex_sd=vertex_sd,
        geometry=geometry,
        drift=drift,
        heading_drift=heading_drift,
        junction_sd=junction_sd,
    )
    return library.replay(world, walk) if library is not None else walk


def make_walk(
    world: World | PlacedWorld,
    steps: int,
    rng,
    *,
    policy: str = "uniform",
    start: int = 0,
    start_slot: int = 0,
    edge_sd=0.1,
    vertex_sd=0.1,
    library: MeasurementLibrary | None = None,
    p_slip: float = 0.0,
    geometry=None,
    drift: float | None = None,
    heading_drift: float | None = None,
    junction_sd: float | None = None,
) -> Walk:
    """A walk with any of ``POLICIES``; measurements from noise or from ``library``.

    ``"uniform"`` and ``"no_reversal"`` are ``simulation.random_walk``'s; ``"explore"``
    is :func:`explore_walk`. With a library, the walk's noise is replaced by replayed
    records (``MeasurementLibrary.replay``, which follows the path actually driven).
    ``p_slip``: wrong turns as in ``simulation.random_walk`` (``"uniform"`` and
    ``"no_reversal"`` only; ``"explore"`` plans every turn and refuses ``p_slip > 0``).
    ``drift``, ``heading_drift``, ``junction_sd``: odometry and junction angles along the
    drawing ``geometry`` (default: ``world`` itself when it is a ``PlacedWorld``), as in
    ``simulation.random_walk``; the walk is otherwise the same as without them.
    """
    rng = as_rng(rng)
    w = world.world if isinstance(world, PlacedWorld) else world
    if geometry is None and isinstance(world, PlacedWorld):
        geometry = world
    kwargs = dict(
        start=start,
        start_slot=start_slot,
        edge_sd=edge_sd,
        vertex_sd=vertex_sd,
        geometry=geometry,
        drift=drift,
        heading_drift=heading_drift,
        junction_sd=junction_sd,
    )
    if policy == "explore":
        if slip_probability(p_slip) > 0.0:
            raise ValueError("policy 'explore' does not simulate wrong turns; use p_slip=0")
        return explore_walk(w, steps, rng, library=library, **kwargs)
    if policy not in POLICIES:
        raise ValueError(f"unknown policy {policy!r}; use one of {', '.join(POLICIES)}")
    walk = random_walk(w, steps, rng, policy=policy, p_slip=p_slip, **kwargs)
    return library.replay(w, walk) if library is not None else walk
