"""The truth of a walk: the map/state pair a correct tracker must hold (MODEL.md section 6).

One construction serves every use: :class:`TruthTracker` follows the true hypothesis step
by step (with the squared Mahalanobis distances the gate sees for it, when given the
noise), :func:`true_hypothesis` is its result after ``k`` steps, and
:func:`true_hypothesis_from_states` gets the same from the true states alone (a log
without its world): the true hypothesis depends only on the part of the world driven
through, which the states fix.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from dataclasses import dataclass
from typing import Any

import numpy as np

from topo_slam._arrays import fields_equal, readonly
from topo_slam.revisits import (
    heading_revisit,
    junction_d2,
    odometry_d2,
    odometry_residual,
    rotate_junction,
    slot_zero_direction,
    step_moments,
    wrap_angle,
)
from topo_slam.simulation.odometry import junction_angles_by_time
from topo_slam.simulation.walk import Walk
from topo_slam.simulation.world import World

__all__ = ["TrueHypothesis", "TruthTracker", "true_hypothesis", "true_hypothesis_from_states"]


@dataclass(frozen=True)
class TrueHypothesis:
    """The map/state pair a correct tracker holds after a walk (MODEL.md section 6).

    Hypothesis vertices are numbered by first visit; slot ``j`` of vertex ``x`` is world
    slot ``(s_x + j) mod deg`` where ``s_x`` is the slot ``x`` was first entered by (the
    start vertex: ``start_slot``). ``slots[x][j]`` is the twin ``(y, i)`` or None if not
    yet traversed. ``edges`` lists ``(x, s, w, t)`` in order of first traversal, ``(x, s)``
    the slot it was first departed by; ``edge_means``/``edge_counts`` follow that order.
    ``vertex_means``/``vertex_counts`` include ``z_v0`` for vertex 0.
    """

    slots: tuple[tuple[tuple[int, int] | None, ...], ...]
    vertex: int
    arrival_edge: int
    edges: tuple[tuple[int, int, int, int], ...]
    edge_means: np.ndarray
    edge_counts: np.ndarray
    vertex_means: np.ndarray
    vertex_counts: np.ndarray
    world_vertex: tuple[int, ...]

    def __eq__(self, other):
        return fields_equal(self, other)

    def __hash__(self):
        return hash(self.key())

    @property
    def num_vertices(self) -> int:
        return len(self.slots)

    @property
    def num_edges(self) -> int:
        return len(self.edges)

    def key(self) -> tuple:
        """``(slots, vertex, arrival_edge)``: the hashable identity of map and state."""
        return (self.slots, self.vertex, self.arrival_edge)


def noise_matrix(noise, dim: int) -> np.ndarray:
    """A tracker's noise argument as a matrix: a variance, a diagonal or the matrix."""
    arr = np.asarray(noise, dtype=np.float64)
    if arr.ndim == 0:
        return np.eye(dim) * float(arr)
    if arr.ndim == 1:
        return np.diag(arr)
    return arr


@dataclass
class _Headings:
    """The truth's heading of slot 0 per hypothesis vertex (docs/model.md 8.13): the heading
    drift's variance per metre, the junction sd, the odometry headings and distances of
    times ``0..K``, and per vertex ``(direction, variance)``."""

    drift: float
    sd: float
    theta: np.ndarray
    distance: np.ndarray
    states: list[tuple[float, float]]

    def visit(self, y: int, slot: int, count: int, k: int, angles, last: int) -> float:
        """``d2_heading`` of arriving at vertex ``y`` by its ``slot`` at time ``k`` with the
        junction ``angles``, ``count`` earlier visits (0: new), ``last`` the time of the
        last one; the state updated. NaN when there is nothing to compare."""
        theta = float(self.theta[k])
        if not count:
            self.states.append((wrap_angle(theta + math.pi), 0.0))
            return math.nan
        phi, v = slot_zero_direction(theta, angles, slot, self.sd)
        drift = self.drift * float(self.distance[k] - self.distance[last])
        d2, s, self.states[y] = heading_revisit(self.states[y], phi, v, drift)
        return d2 if math.isfinite(s) else math.nan


class TruthTracker:
    """The true hypothesis of a walk, built step by step (MODEL.md section 6).

    After ``k`` calls of :meth:`advance`, :meth:`key` is the key of the true hypothesis
    after ``k`` steps and :meth:`hypothesis` the whole of it: the path actually driven,
    wrong turns (``walk.slips``) included. Hypothesis vertices are numbered by first
    visit; slot ``j`` of vertex ``x`` is world slot ``(s_x + j) mod deg``, ``s_x`` the slot
    ``x`` was first entered by. With ``edge_noise`` and ``vertex_noise``, ``d2_edge`` /
    ``d2_vertex`` are the squared Mahalanobis distances the gate sees for the truth at the
    last step (NaN for a new element, or without the noise), from the truth's own running
    means, with ``C = (1 + 1/M) R``. With ``odometry_drift`` and ``junction_sd`` (the
    tracker's options, docs/model.md 8.10, 8.11) ``d2_odometry`` / ``d2_junction`` are the
    revisit distances of the truth's odometry and junction shape at the last step (NaN
    for a new vertex, or with the option off), from the walk's odometry and junction
    angles; with ``heading`` too (8.13) ``d2_heading`` is the distance of its slot 0's
    heading (NaN for a new vertex, with the option off, and at the first revisit of the
    start's place, whose heading was unknown: the tracker's 0 there, which no gate
    exceeds). Raises ValueError if the walk is not a walk in ``world``, or lacks the
    inputs an option needs.
    """

    def __init__(
        self,
        world: World,
        walk: Walk,
        edge_noise=None,
        vertex_noise=None,
        *,
        odometry_drift=None,
        junction_sd=None,
        heading=False,
    ):
        tv, ts = walk.true_vertices, walk.true_slots
        v0, a0 = int(tv[0]), int(ts[0])
        if not (0 <= v0 < world.num_vertices and 0 <= a0 < world.degree(v0)):
            raise ValueError("walk start is not a slot of the world")
        if walk.initial_degree != world.degree(v0):
            raise ValueError("initial_degree does not match the world")
        self.world, self.walk = world, walk
        self._slips = np.zeros(len(walk), np.int64) if walk.slips is None else walk.slips
        z0 = np.asarray(walk.initial_vertex_measurement, dtype=np.float64)
        self._r_inv = None
        if edge_noise is not None and vertex_noise is not None:
            d_e = walk.edge_measurements.shape[1]
            self._r_inv = (
                np.linalg.inv(noise_matrix(edge_noise, d_e)),
                np.linalg.inv(noise_matrix(vertex_noise, z0.shape[0])),
            )
        self._hyp_of = {v0: 0}  # world vertex -> hypothesis vertex
        self._world_of = [v0]
        self._offset = [a0]  # s_x per hypothesis vertex
        self.slots: list[list[Any]] = [[None] * world.degree(v0)]
        self._edge_index: dict[int, int] = {}  # world edge id -> hypothesis edge
        self._edges: list[tuple[int, int, int, int]] = []
        self._edge_z: list[list[np.ndarray]] = []
        self._vertex_z: list[list[np.ndarray]] = [[walk.initial_vertex_measurement]]
        # Running sums for the gate's statistic (plain means are taken at the end).
        self._e_sum: list[Any] = []
        self._v_sum: list[Any] = [z0.copy()]
        self.k = 0
        self.state = (0, 0)
        self.d2_edge = math.nan
        self.d2_vertex = math.nan
        self.d2_odometry = math.nan
        self.d2_junction = math.nan
        self.d2_heading = math.nan
        self._key: tuple | None = None
        self._odometry = None
        if odometry_drift is not None:
            if walk.odometry is None:
                raise ValueError("odometry_drift needs the walk's odometry and distance")
            drift = tuple(float(v) for v in odometry_drift)
            self._odometry = (drift, step_moments(walk.odometry, walk.distance))
            self._last_visit = [0]  # per hypothesis vertex: the time of its last visit
        self._junction_sd = None if junction_sd is None else float(junction_sd)
        if self._junction_sd is not None:
            if walk.junction_angles is None:
                raise ValueError("junction_sd needs the walk's junction angles")
            self._angles = junction_angles_by_time(walk)
            # Per hypothesis vertex: mean angles in the frame of its slot 0 (8.11).
            self._junction_mean = [np.asarray(self._angles[0], dtype=np.float64)]
        self._heading: _Headings | None = None
        if heading:
            process = None if self._odometry is None else self._odometry[0][1] ** 2
            if process is None or not process >= sys.float_info.min or junction_sd is None:
                raise ValueError(
                    "heading needs odometry_drift with a heading drift > 0 and junction_sd"
                )
            poses = np.asarray(walk.odometry, dtype=np.float64)
            self._heading = _Headings(
                process,
                float(junction_sd),
                poses[:, 2],
                np.asarray(walk.distance, dtype=np.float64),
                # The start's slot 0 direction is unknown (8.13).
                [(wrap_angle(float(poses[0, 2]) + math.pi), math.inf)],
            )

    @property
    def num_vertices(self) -> int:
        return len(self.slots)

    def key(self) -> tuple:
        """``(slots, vertex, arrival_edge)`` after the steps taken so far."""
        if self._key is None:
            self._key = (tuple(tuple(r) for r in self.slots), *self.state)
        return self._key

    def _d2(self, z, total, n: int, which: int) -> float:
        if n == 0 or self._r_inv is None:
            return math.nan
        diff = z - total / n
        return float(diff @ self._r_inv[which] @ diff) / (1.0 + 1.0 / n)

    def advance(self) -> None:
        """Take step ``k + 1`` of the walk."""
        i = self.k
        world, walk = self.world, self.walk
        if i >= len(walk):
            raise ValueError(f"the walk has only {len(walk)} steps")
        tv, ts = walk.true_vertices, walk.true_slots
        v, a = int(tv[i]), int(ts[i])
        w, t = int(tv[i + 1]), int(ts[i + 1])
        deg = world.degree(v)
        beta = (a + int(walk.us[i]) + int(self._slips[i])) % deg  # the slot actually left by
        if world.rotation[v][beta] != (w, t):
            raise ValueError(f"step {i + 1}: true states do not follow the rotation")
        if int(walk.degrees[i]) != world.degree(w):
            raise ValueError(f"step {i + 1}: degree does not match the world")
        x = self._hyp_of[v]
        hb = (beta - self._offset[x]) % deg
        if w not in self._hyp_of:
            self._hyp_of[w] = len(self._world_of)
            self._world_of.append(w)
            self._offset.append(t)
            self.slots.append([None] * world.degree(w))
            self._vertex_z.append([])
            self._v_sum.append(0.0)
        y = self._hyp_of[w]
        ht = (t - self._offset[y]) % world.degree(w)
        e = world.edge_id(v, beta)
        if e not in self._edge_index:
            self._edge_index[e] = len(self._edges)
            self._edges.append((x, hb, y, ht))
            self._edge_z.append([])
            self._e_sum.append(0.0)
            self.slots[x][hb] = (y, ht)
            self.slots[y][ht] = (x, hb)
        j = self._edge_index[e]
        ze = np.asarray(walk.edge_measurements[i], dtype=np.float64)
        zv = np.asarray(walk.vertex_measurements[i], dtype=np.float64)
        self.d2_edge = self._d2(ze, self._e_sum[j], len(self._edge_z[j]), 0)
        self.d2_vertex = self._d2(zv, self._v_sum[y], len(self._vertex_z[y]), 1)
        self._geometry(y, ht, len(self._vertex_z[y]), i + 1)
        self._e_sum[j] = self._e_sum[j] + ze
        self._v_sum[y] = self._v_sum[y] + zv
        self._edge_z[j].append(walk.edge_measurements[i])
        self._vertex_z[y].append(walk.vertex_measurements[i])
        self.state = (y, ht)
        self.k += 1
        self._key = None

    def _geometry(self, y: int, slot: int, count: int, k: int) -> None:
        """``d2_odometry``, ``d2_junction``, ``d2_heading`` of arriving at hypothesis vertex
        ``y`` by its ``slot`` at time ``k`` (``count`` earlier measurements of ``y``: 0 for
        a new vertex), and the vertex's geometry state after it."""
        if self._heading is not None:  # before the last visit moves on
            self.d2_heading = self._heading.visit(
                y, slot, count, k, self._angles[k], self._last_visit[y] if count else k
            )
        if self._odometry is not None:
            drift, moments = self._odometry
            walk = self.walk
            if count:
                j = self._last_visit[y]
                residual = odometry_residual(walk.odometry, walk.distance, moments, j, k)
                self.d2_odometry = odometry_d2(residual, drift)
                self._last_visit[y] = k
            else:
                self.d2_odometry = math.nan
                self._last_visit.append(k)
        if self._junction_sd is not None:
            rotated = rotate_junction(self._angles[k], slot)
            if count:
                mean = self._junction_mean[y]
                self.d2_junction = junction_d2(rotated, mean, count, self._junction_sd)
                self._junction_mean[y] = mean + (rotated - mean) / (count + 1)
            else:
                self.d2_junction = math.nan
                self._junction_mean.append(rotated)

    def hypothesis(self) -> TrueHypothesis:
        """The true hypothesis after the steps taken so far."""
        d_e = self.walk.edge_measurements.shape[1]
        d_v = self.walk.initial_vertex_measurement.shape[0]
        # Plain averages of the assigned measurements, independent of any running update.
        edge_means = np.array([np.mean(z, axis=0) for z in self._edge_z])
        vertex_means = np.array([np.mean(z, axis=0) for z in self._vertex_z])
        return TrueHypothesis(
            slots=self.key()[0],
            vertex=self.state[0],
            arrival_edge=self.state[1],
            edges=tuple(self._edges),
            edge_means=readonly(edge_means.reshape(len(self._edges), d_e)),
            edge_counts=readonly(np.array([len(z) for z in self._edge_z], dtype=np.int64)),
            vertex_means=readonly(vertex_means.reshape(len(self._world_of), d_v)),
            vertex_counts=readonly(np.array([len(z) for z in self._vertex_z], dtype=np.int64)),
            world_vertex=tuple(self._world_of),
        )


def true_hypothesis(world: World, walk: Walk, k: int | None = None) -> TrueHypothesis:
    """The true hypothesis after the first ``k`` steps of ``walk`` (default: all).

    The path is the one actually driven: step ``i`` leaves by world slot
    ``(arrival slot + us[i] + slips[i]) mod deg``. Raises ValueError if the walk is not a
    walk in ``world``.
    """
    steps = len(walk) if k is None else int(k)
    if not 0 <= steps <= len(walk):
        raise ValueError(f"k must be in 0..{len(walk)}, got {k}")
    truth = TruthTracker(world, walk)
    for _ in range(steps):
        truth.advance()
    return truth.hypothesis()


# The completion world below has a slot for every corridor at every visited place.
_MAX_TRUTH_SLOTS = 10_000_000


def _completion(log):
    """A world that explains the true states of ``log``, and ``log`` as a walk in it.

    The visited world vertices (relabelled ``0..n-1`` in order of first visit) with the
    degrees the log saw, joined where the robot went; every slot never traversed gets a
    fresh degree-1 vertex. The true hypothesis depends only on the traversed part, so
    ``true_hypothesis`` on this world is the true hypothesis of the real one.
    Returns ``(world, walk, labels)``; ``labels[i]`` is the log's id of vertex ``i``.
    """
    tv = [int(v) for v in log.true_vertices]
    ts = [int(s) for s in log.true_slots]
    seen_deg = [log.initial_degree] + [int(d) for d in log.degrees]
    index: dict[int, int] = {}
    labels: list[int] = []
    deg: list[int] = []
    first: list[int] = []
    for k, (v, d) in enumerate(zip(tv, seen_deg)):
        if v not in index:
            index[v] = len(labels)
            labels.append(v)
            deg.append(d)
            first.append(k)
        elif deg[index[v]] != d:
            raise ValueError(
                f"ground truth: true vertex {v} has degree {deg[index[v]]} at time"
                f" {first[index[v]]} but {d} at time {k}"
            )
        if not ts[k] < d:
            raise ValueError(
                f"ground truth: time {k}: true slot {ts[k]} is out of range at true vertex"
                f" {v} (degree {d})"
            )
    if sum(deg) > _MAX_TRUTH_SLOTS:
        raise ValueError("ground truth: the visited places have too many corridors to check")
    rows: list[list[Any]] = [[None] * d for d in deg]  # (vertex, slot) twins once joined
    slips = np.zeros(len(log), np.int64) if log.slips is None else log.slips
    for i, (u, slip) in enumerate(zip(log.us.tolist(), slips.tolist())):
        x, a = index[tv[i]], ts[i]
        beta = (a + u + slip) % deg[x]  # the slot actually left by
        y, t = index[tv[i + 1]], ts[i + 1]
        if (x, beta) == (y, t):
            raise ValueError(
                f"ground truth: step {i + 1} leaves true vertex {tv[i]} by slot {beta} and"
                " arrives by the same slot"
            )
        for (p, q), (r, s) in (((x, beta), (y, t)), ((y, t), (x, beta))):
            if rows[p][q] is not None and rows[p][q] != (r, s):
                w, z = rows[p][q]
                raise ValueError(
                    f"ground truth: step {i + 1}: slot {q} of true vertex {labels[p]} leads to"
                    f" slot {s} of true vertex {labels[r]}, but earlier to slot {z} of true"
                    f" vertex {labels[w]}"
                )
            rows[p][q] = (r, s)
    n = len(rows)
    for x in range(n):
        for s, twin in enumerate(rows[x]):
            if twin is None:
                rows[x][s] = (len(rows), 0)
                rows.append([(x, s)])
    num_edges = sum(len(r) for r in rows) // 2
    world = World(
        tuple(tuple(r) for r in rows),
        np.zeros((num_edges, max(log.edge_dim, 1))),
        np.zeros((len(rows), log.vertex_dim)),
    )
    inputs = log.inputs()
    if not log.edge_dim:  # no steps: give the true hypothesis a d_e as to_walk does
        inputs["edge_measurements"] = np.zeros((0, 1))
    walk = Walk(
        **inputs,
        true_vertices=np.array([index[v] for v in tv], dtype=np.int64),
        true_slots=np.array(ts, dtype=np.int64),
        slips=slips,
    )
    return world, walk, labels


def true_hypothesis_from_states(log, k: int | None = None) -> TrueHypothesis:
    """The true hypothesis after the first ``k`` steps (default all), from the true states
    alone: ``log`` is a ``Walk`` or a ``MeasurementLog`` with ground truth.

    Equal, field for field, to ``true_hypothesis(world, walk, k)`` for the world the walk
    was made in (``world_vertex`` holds the log's true vertex ids). Raises ``ValueError``
    if there are no true states or they contradict each other (a place seen with two
    degrees, a slot leading to two places, a slot out of range).
    """
    if log.true_vertices is None or log.true_slots is None:
        raise ValueError("the log has no ground truth (true_vertices / true_slots)")
    world, walk, labels = _completion(log)
    th = true_hypothesis(world, walk, k)
    return dataclasses.replace(th, world_vertex=tuple(labels[v] for v in th.world_vertex))
