"""Walks: what the robot senses on its way through a world (MODEL.md section 2).

:class:`Steps` holds the tracker's inputs over ``K`` steps and checks them once, for both
kinds that carry them: a simulated :class:`Walk` (with its true states, always) and a
recorded ``topo_slam.io.MeasurementLog`` (with metadata, and true states when known).
Both may also carry the optional odometry and junction angles (docs/model.md 8.10,
8.11), checked by ``Steps._checked_geometry``.
:func:`random_walk` and :func:`scripted_walk` drive a robot through a ``World``; with a
drawing of it (``geometry``) they can simulate odometry with drift and junction angles
(``topo_slam.simulation.odometry``).

All randomness comes from a caller-supplied ``numpy.random.Generator``.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from topo_slam._arrays import array_key, fields_equal, float_array, int_array, scalar_int
from topo_slam.simulation.odometry import (
    check_drift,
    drawing_of,
    junction_offsets,
    simulate_junction_angles,
    simulate_odometry,
)
from topo_slam.simulation.world import World

__all__ = ["Steps", "Walk", "random_walk", "scripted_walk"]


@dataclass(frozen=True, eq=False)
class Steps:
    """The tracker's inputs over ``K`` steps (MODEL.md section 2).

    Step ``k = 1..K`` uses row ``k - 1`` of ``us``, ``degrees``, ``edge_measurements``
    ``(K, d_e)`` and ``vertex_measurements`` ``(K, d_v)``; ``d_v`` is the length of
    ``initial_vertex_measurement``. Without steps ``edge_measurements`` may be ``(0, 0)``
    (``d_e`` unknown). Arrays are stored read-only; invalid content raises ``ValueError``
    naming the field.
    """

    initial_degree: int
    initial_vertex_measurement: np.ndarray
    us: np.ndarray
    degrees: np.ndarray
    edge_measurements: np.ndarray
    vertex_measurements: np.ndarray

    def __post_init__(self):
        put = object.__setattr__
        put(self, "initial_degree", scalar_int(self.initial_degree, "initial_degree", 1))
        z0 = float_array(self.initial_vertex_measurement, "initial_vertex_measurement", (None,))
        if z0.size < 1:
            raise ValueError("initial_vertex_measurement must have at least one component")
        put(self, "initial_vertex_measurement", z0)
        us = int_array(self.us, "us", None, None)
        k = len(us)
        put(self, "us", us)
        put(self, "degrees", int_array(self.degrees, "degrees", k, 1))
        ze = float_array(self.edge_measurements, "edge_measurements", (k, None))
        if k and ze.shape[1] < 1:
            raise ValueError(f"edge_measurements must have shape ({k}, d_e) with d_e >= 1")
        put(self, "edge_measurements", ze)
        put(
            self,
            "vertex_measurements",
            float_array(self.vertex_measurements, "vertex_measurements", (k, z0.size)),
        )

    def _checked_truth(self, true_vertices, true_slots, slips):
        """``(true_vertices, true_slots, slips)`` checked against ``K``: both states or
        neither, ``(K + 1,)`` each; ``slips`` ``(K,)`` of 0, +1 or -1, zeros when omitted
        with the states, None without them (an all-zero array is accepted and dropped)."""
        k = len(self.us)
        if (true_vertices is None) != (true_slots is None):
            raise ValueError("true_vertices and true_slots must be given together")
        if true_vertices is not None:
            true_vertices = int_array(true_vertices, "true_vertices", k + 1, 0)
            true_slots = int_array(true_slots, "true_slots", k + 1, 0)
        if slips is None and true_vertices is None:
            return None, None, None
        slips = int_array(np.zeros(k, np.int64) if slips is None else slips, "slips", k, -1)
        if slips.size and int(slips.max()) > 1:
            i = int(np.argmax(slips))
            raise ValueError(f"slips must be 0, +1 or -1, got {int(slips[i])} at index {i}")
        if true_vertices is None:
            if np.any(slips):
                raise ValueError(
                    "slips belong to the ground truth: give true_vertices and true_slots"
                )
            slips = None
        return true_vertices, true_slots, slips

    def _checked_geometry(self, odometry, distance, junction_angles):
        """The optional geometry inputs (docs/model.md 8.10, 8.11) checked against ``K``:
        ``odometry`` ``(K + 1, 3)`` poses ``(x, y, theta)`` on arrival at times ``0..K``
        and ``distance`` ``(K + 1,)``, the odometer at those times, strictly increasing,
        both or neither; ``junction_angles`` the angles of times ``0..K`` one after the
        other, ``initial_degree`` then ``degrees[k - 1]`` of them per time, each time's
        summing to ``2 pi`` (within 1e-6). None (absent) stays None."""
        k = len(self.us)
        if (odometry is None) != (distance is None):
            raise ValueError("odometry and distance must be given together")
        if odometry is not None:
            odometry = float_array(odometry, "odometry", (k + 1, 3))
            distance = float_array(distance, "distance", (k + 1,))
            steps = np.diff(distance)
            if steps.size and not np.all(steps > 0):
                i = int(np.argmin(steps > 0))
                raise ValueError(
                    f"distance must increase strictly (every step drives a corridor), got"
                    f" {distance[i + 1]!r} after {distance[i]!r} at index {i + 1}"
                )
        if junction_angles is not None:
            offsets = junction_offsets(self.initial_degree, self.degrees)
            junction_angles = float_array(junction_angles, "junction_angles", (int(offsets[-1]),))
            sums = np.add.reduceat(junction_angles, offsets[:-1])
            bad = np.flatnonzero(np.abs(sums - 2.0 * np.pi) > 1e-6)
            if bad.size:
                raise ValueError(
                    f"junction_angles of time {int(bad[0])} sum to {float(sums[bad[0]])!r},"
                    " not 2 pi"
                )
        return odometry, distance, junction_angles

    def inputs(self) -> dict:
        """The six tracker inputs by field name (to build another kind from them)."""
        return {f.name: getattr(self, f.name) for f in fields(Steps)}

    def __len__(self) -> int:
        return len(self.us)

    @property
    def edge_dim(self) -> int:
        """``d_e`` (0 for inputs without steps that do not know it)."""
        return int(self.edge_measurements.shape[1])

    @property
    def vertex_dim(self) -> int:
        return int(self.initial_vertex_measurement.shape[0])

    def steps(self):
        """Yield ``(u, degree, z_e, z_v)`` per step, as ``TopoSlam.step`` takes them."""
        for i in range(len(self)):
            yield (
                int(self.us[i]),
                int(self.degrees[i]),
                self.edge_measurements[i],
                self.vertex_measurements[i],
            )

    def __eq__(self, other):
        return fields_equal(self, other)


@dataclass(frozen=True, eq=False)
class Walk(Steps):
    """Inputs the robot senses on a walk (MODEL.md section 2) plus its true states.

    ``true_vertices[k]`` / ``true_slots[k]`` are the world vertex and the world slot it
    arrived by at time ``k`` (time 0: the start vertex and ``start_slot``).
    ``slips[k - 1]`` is the offset (0, +1 or -1) of the slot the robot actually left by at
    step ``k`` relative to the intended ``(arrival slot + u) mod deg``
    (docs/beyond-the-paper.md); None (the default) means no slip at any step.

    ``odometry``, ``distance`` and ``junction_angles`` are the optional geometry inputs
    (``Steps._checked_geometry``, docs/model.md 8.10, 8.11); None (the default) without.
    """

    true_vertices: np.ndarray
    true_slots: np.ndarray
    slips: np.ndarray | None = None
    odometry: np.ndarray | None = None
    distance: np.ndarray | None = None
    junction_angles: np.ndarray | None = None

    def __post_init__(self):
        super().__post_init__()
        if self.true_vertices is None or self.true_slots is None:
            raise ValueError("a walk needs true_vertices and true_slots")
        truth = self._checked_truth(self.true_vertices, self.true_slots, self.slips)
        for name, value in zip(("true_vertices", "true_slots", "slips"), truth):
            object.__setattr__(self, name, value)
        geometry = self._checked_geometry(self.odometry, self.distance, self.junction_angles)
        for name, value in zip(("odometry", "distance", "junction_angles"), geometry):
            object.__setattr__(self, name, value)

    def __hash__(self):
        values = (getattr(self, f.name) for f in fields(self) if f.name != "initial_degree")
        return hash(
            (self.initial_degree,) + tuple(v if v is None else array_key(v) for v in values)
        )


def _noise_sd(sd, dim: int, name: str) -> np.ndarray:
    arr = np.asarray(sd, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.full(dim, float(arr))
    if arr.shape != (dim,):
        raise ValueError(f"{name} must be a scalar or have shape ({dim},)")
    if not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ValueError(f"{name} must be finite and >= 0")
    return arr


def slip_probability(p_slip) -> float:
    try:
        p = float(p_slip)
    except (TypeError, ValueError):
        raise ValueError(f"p_slip must be a number in [0, 1), got {p_slip!r}") from None
    if not 0.0 <= p < 1.0:  # also refuses NaN
        raise ValueError(f"p_slip must be in [0, 1), got {p_slip!r}")
    return p


def _drive(
    world: World,
    us_source,
    steps,
    rng,
    start,
    start_slot,
    edge_sd,
    vertex_sd,
    p_slip=0.0,
    sensors=(None, None, None, None),
):
    """Shared walk simulation: ``us_source(i, deg)`` gives each motion input.

    With ``p_slip > 0`` every step draws one uniform ``r`` after its ``u``: the robot
    leaves by ``beta + 1`` if ``r < p_slip / 2`` and by ``beta - 1`` if
    ``p_slip / 2 <= r < p_slip`` (degree >= 3), by ``beta + 1`` if ``r < p_slip``
    (degree 2), never slips at degree 1. With ``p_slip == 0`` nothing extra is drawn.

    ``sensors`` is ``(geometry, drift, heading_drift, junction_sd)`` (``random_walk``):
    the odometry and then the junction angles are drawn after every other random number,
    so the motions and measurements are the same with and without them.
    """
    start, start_slot, steps = int(start), int(start_slot), int(steps)
    p = slip_probability(p_slip)
    geometry, drift, heading_drift, junction_sd = sensors
    drift, heading_drift, junction_sd = check_drift(drift, heading_drift, junction_sd)
    drawing = None
    if drift is not None or junction_sd is not None:
        drawing = drawing_of(geometry, world)
    if steps < 0:
        raise ValueError("steps must be >= 0")
    if not 0 <= start < world.num_vertices:
        raise ValueError(f"start vertex {start} out of range")
    if not 0 <= start_slot < world.degree(start):
        raise ValueError(f"start_slot {start_slot} out of range at vertex {start}")
    esd = _noise_sd(edge_sd, world.edge_dim, "edge_sd")
    vsd = _noise_sd(vertex_sd, world.vertex_dim, "vertex_sd")
    vertices = np.empty(steps + 1, dtype=np.int64)
    slots = np.empty(steps + 1, dtype=np.int64)
    us = np.empty(steps, dtype=np.int64)
    slips = np.zeros(steps, dtype=np.int64)
    edges = np.empty(steps, dtype=np.int64)
    departures = np.empty(steps, dtype=np.int64)
    v, a = start, start_slot
    vertices[0], slots[0] = v, a
    for i in range(steps):
        deg = world.degree(v)
        u = us_source(i, deg)
        slip = 0
        if p > 0.0:
            r = float(rng.random())
            if deg == 2 and r < p:
                slip = 1
            elif deg >= 3 and r < p:
                slip = 1 if r < p / 2.0 else -1
        beta = (a + u + slip) % deg
        edges[i], departures[i] = world.edge_id(v, beta), beta
        v, a = world.rotation[v][beta]
        us[i], slips[i], vertices[i + 1], slots[i + 1] = u, slip, v, a
    # Noise drawn after the motions, in one block per kind: z_v0 and the vertex noise
    # first, then the edge noise.
    vnoise = rng.standard_normal((steps + 1, world.vertex_dim)) * vsd
    enoise = rng.standard_normal((steps, world.edge_dim)) * esd
    zv = world.vertex_features[vertices] + vnoise
    ze = world.edge_features[edges] + enoise
    odometry = distance = junction_angles = None
    if drawing is not None and drift is not None:
        assert heading_drift is not None  # check_drift gives it a default
        odometry, distance = simulate_odometry(
            drawing, vertices, start_slot, departures, rng, drift, heading_drift
        )
    if drawing is not None and junction_sd is not None:
        junction_angles = simulate_junction_angles(drawing, vertices, slots, rng, junction_sd)
    return Walk(
        initial_degree=world.degree(start),
        initial_vertex_measurement=zv[0],
        us=us,
        degrees=world.degrees()[vertices[1:]],
        edge_measurements=ze,
        vertex_measurements=zv[1:],
        true_vertices=vertices,
        true_slots=slots,
        slips=slips,
        odometry=odometry,
        distance=distance,
        junction_angles=junction_angles,
    )


def random_walk(
    world: World,
    steps: int,
    rng: np.random.Generator,
    *,
    start: int = 0,
    start_slot: int = 0,
    edge_sd=0.1,
    vertex_sd=0.1,
    policy: str = "uniform",
    p_slip: float = 0.0,
    geometry=None,
    drift: float | None = None,
    heading_drift: float | None = None,
    junction_sd: float | None = None,
) -> Walk:
    """Simulate ``steps`` edge traversals from ``(start, start_slot)``.

    Each step picks ``u`` (``"uniform"``: uniform in ``0..deg-1``; ``"no_reversal"``:
    uniform in ``1..deg-1`` when ``deg > 1``, else 0), departs by world slot
    ``(arrival_slot + u) mod deg`` and arrives at its twin. Measurements are the true
    features plus independent ``N(0, sd^2)`` noise per component; ``edge_sd`` and
    ``vertex_sd`` are scalars or per-component arrays. The start vertex is measured too
    (``initial_vertex_measurement``).

    ``p_slip`` in ``[0, 1)`` (docs/beyond-the-paper.md, "Wrong turns"): with this
    probability per step the robot leaves by a neighbouring slot instead (``+1`` or
    ``-1`` with equal probability at degree >= 3, the other slot at degree 2, never at
    degree 1). ``us`` keeps the intended inputs, ``slips`` the offsets taken, and the
    true states follow the path actually driven. With ``p_slip == 0`` (the default) no
    extra random numbers are drawn, so walks are as without the option.

    Odometry and junction angles (docs/model.md 8.10, 8.11) need ``geometry``, a drawing
    of the world (a ``PlacedWorld``, a ``GvgMap``: ``positions`` and ``polylines``):
    ``drift`` (m per sqrt(m); e.g. 0.02 for a good odometry, 0.10 for a poor one: the sd
    of the error of a 1 m drive, per axis, as a fraction of it) and ``heading_drift``
    (rad per sqrt(m), default ``drift / 4``) fill ``Walk.odometry`` and ``Walk.distance``
    (``simulation.odometry.simulate_odometry``), ``junction_sd`` (rad) fills
    ``Walk.junction_angles`` (``simulate_junction_angles``). Each is off with None (the
    default); 0 gives exact values. Their random numbers are drawn after all others, so
    the rest of the walk is the same with and without them.
    """
    if policy == "uniform":

        def pick(_, deg):
            return int(rng.integers(deg))

    elif policy == "no_reversal":

        def pick(_, deg):
            return 1 + int(rng.integers(deg - 1)) if deg > 1 else 0

    else:
        raise ValueError(f"unknown policy {policy!r}; use 'uniform' or 'no_reversal'")
    sensors = (geometry, drift, heading_drift, junction_sd)
    return _drive(world, pick, steps, rng, start, start_slot, edge_sd, vertex_sd, p_slip, sensors)


def scripted_walk(
    world: World,
    us,
    rng: np.random.Generator | None = None,
    *,
    start: int = 0,
    start_slot: int = 0,
    edge_sd=0.0,
    vertex_sd=0.0,
    geometry=None,
    drift: float | None = None,
    heading_drift: float | None = None,
    junction_sd: float | None = None,
) -> Walk:
    """A walk with the given motion inputs ``us``; noise-free unless sds are given.

    ``us`` are stored reduced modulo the degree at which each is applied. ``geometry``,
    ``drift``, ``heading_drift``, ``junction_sd``: odometry and junction angles, as in
    ``random_walk``.
    """
    us = [int(u) for u in us]
    if rng is None:
        rng = np.random.default_rng(0)
    return _drive(
        world,
        lambda i, deg: us[i] % deg,
        len(us),
        rng,
        start,
        start_slot,
        edge_sd,
        vertex_sd,
        sensors=(geometry, drift, heading_drift, junction_sd),
    )
