"""Simulated odometry and junction shape along a world's drawing (docs/model.md 8.10, 8.11).

A walk through a world with a drawing (vertex positions and one polyline per edge: a
``PlacedWorld``, a ``GvgMap`` or anything with ``positions`` and ``polylines``) can carry
what a real robot senses beyond the paper's measurements:

- **odometry**: the robot's pose ``(x, y, theta)`` on arrival at every place, in its own
  odometry frame (the start pose is ``(0, 0, 0)``), integrated along the corridors'
  polylines with the drift model of docs/model.md section 8.10: per metre driven, an
  independent translation error of sd ``drift`` (m per sqrt(m), along and across the
  track) and heading error of sd ``heading_drift`` (rad per sqrt(m)); and the
  **distance** counter, the length of the odometry path driven so far;
- **junction angles** (section 8.11): at every place, per slot counter-clockwise from the
  slot arrived by, the angle to the next slot, each corridor direction measured with
  independent ``N(0, junction_sd^2)`` noise.

Only numpy is needed. All randomness comes from the caller's ``numpy.random.Generator``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from topo_slam._arrays import readonly
from topo_slam.simulation.world import World

__all__ = [
    "HEADING_PER_DRIFT",
    "INTEGRATION_STEP",
    "Drawing",
    "check_drift",
    "drawing_of",
    "geometry_inputs",
    "junction_angles_at",
    "junction_angles_by_time",
    "junction_offsets",
    "simulate_junction_angles",
    "simulate_odometry",
]

TWO_PI = 2.0 * math.pi
# Metres per integration sub-step of the simulated odometry: the discrete random walk
# approaches the continuous model of docs/model.md 8.10 as it shrinks (an O(h / D) effect
# on the heading term of a loop of D metres).
INTEGRATION_STEP = 0.1
# The default heading drift (rad per sqrt(m)) per unit of translation drift (m per
# sqrt(m)): a gyro-aided odometry's, for which the model's linearisation holds (docs/model.md
# 8.10, "Accuracy": with heading drift as large as the translation drift the tails of the
# revisit distances grow heavy).
HEADING_PER_DRIFT = 0.25
# How far (m) a polyline may start or end from its vertex's position.
_END_TOLERANCE = 1e-6


def _nonnegative(value, name: str) -> float:
    if isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}") from None
    if not (math.isfinite(v) and v >= 0.0):
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    return v


def check_drift(drift, heading_drift, junction_sd):
    """``(drift, heading_drift, junction_sd)`` checked: each None (off) or a finite number
    ``>= 0``; ``heading_drift`` needs ``drift`` and defaults to ``drift * HEADING_PER_DRIFT``."""
    if drift is None:
        if heading_drift is not None:
            raise ValueError("heading_drift needs drift (the odometry is off without it)")
    else:
        drift = _nonnegative(drift, "drift")
        if heading_drift is None:
            heading_drift = drift * HEADING_PER_DRIFT
        else:
            heading_drift = _nonnegative(heading_drift, "heading_drift")
    if junction_sd is not None:
        junction_sd = _nonnegative(junction_sd, "junction_sd")
    return drift, heading_drift, junction_sd


@dataclass(frozen=True, eq=False)
class Drawing:
    """A world's drawing, checked against it: ``polylines[e]`` runs from ``positions[x]``
    to ``positions[w]`` of ``world.edges()[e] = (x, s, w, t)``; ``directions[x][s]`` is
    the direction (rad) in which slot ``(x, s)``'s polyline leaves ``x`` (its first segment
    of non-zero length)."""

    world: World
    positions: np.ndarray
    polylines: tuple[np.ndarray, ...]
    directions: tuple[tuple[float, ...], ...]

    def gaps(self, x: int) -> np.ndarray:
        """The true junction shape of vertex ``x`` in the frame of its slot 0: per slot
        ``s``, the counter-clockwise angle from slot ``s`` to slot ``s + 1`` (``[2 pi]`` at
        a dead end). Raises ValueError if the polylines leave ``x`` in another order than
        its slots (the gaps would not sum to ``2 pi``)."""
        d = np.array(self.directions[x])
        if len(d) == 1:
            return np.array([TWO_PI])
        g = (np.roll(d, -1) - d) % TWO_PI
        if abs(float(g.sum()) - TWO_PI) > 1e-6:
            raise ValueError(
                f"the polylines leave vertex {x} in another order than its slots: its"
                " junction angles are undefined"
            )
        return g


def drawing_of(geometry, world: World) -> Drawing:
    """The drawing of ``world`` held by ``geometry`` (anything with ``positions`` (N, 2)
    and ``polylines``, one (m, 2) array per edge: ``PlacedWorld``, ``GvgMap``). Raises
    ValueError naming what does not fit the world."""
    positions = getattr(geometry, "positions", None)
    polylines = getattr(geometry, "polylines", None)
    if positions is None or polylines is None:
        raise ValueError(
            "geometry must have positions and polylines (a PlacedWorld or a GvgMap with"
            " its drawing) to simulate odometry or junction angles"
        )
    pos = np.asarray(positions, dtype=np.float64)
    if pos.shape != (world.num_vertices, 2) or not np.all(np.isfinite(pos)):
        raise ValueError(
            f"geometry.positions must be a finite ({world.num_vertices}, 2) array, got shape"
            f" {pos.shape}"
        )
    if len(polylines) != world.num_edges:
        raise ValueError(
            f"geometry.polylines must hold one polyline per edge ({world.num_edges}), got"
            f" {len(polylines)}"
        )
    lines = []
    directions: list[list[float]] = [[0.0] * world.degree(x) for x in range(world.num_vertices)]
    for e, (x, s, w, t) in enumerate(world.edges()):
        pts = np.asarray(polylines[e], dtype=np.float64)
        if pts.ndim != 2 or pts.shape[0] < 2 or pts.shape[1] != 2 or not np.all(np.isfinite(pts)):
            raise ValueError(f"geometry.polylines[{e}] must be a finite (m, 2) array, m >= 2")
        if np.hypot(*(pts[0] - pos[x])) > _END_TOLERANCE or np.hypot(*(pts[-1] - pos[w])) > (
            _END_TOLERANCE
        ):
            raise ValueError(
                f"geometry.polylines[{e}] must run from the position of vertex {x} to that of"
                f" vertex {w}"
            )
        seg = np.diff(pts, axis=0)
        moving = np.flatnonzero(np.hypot(seg[:, 0], seg[:, 1]) > 0.0)
        if not moving.size:
            raise ValueError(f"geometry.polylines[{e}] has length 0")
        first, last = seg[moving[0]], -seg[moving[-1]]
        directions[x][s] = math.atan2(first[1], first[0])
        directions[w][t] = math.atan2(last[1], last[0])
        lines.append(readonly(pts))
    return Drawing(
        world=world,
        positions=readonly(pos),
        polylines=tuple(lines),
        directions=tuple(tuple(row) for row in directions),
    )


def _path(drawing: Drawing, vertices, departures, step: float):
    """The true path of a walk as sub-steps: ``(heading, length)`` per sub-step (every
    polyline segment cut into pieces of at most ``step`` m) and, per walk step, the index
    one past its last sub-step."""
    world = drawing.world
    headings, lengths, ends = [], [], []
    total = 0
    for v, b in zip(vertices[:-1], departures):
        e = world.edge_id(int(v), int(b))
        x, s, _, _ = world.edges()[e]
        pts = drawing.polylines[e]
        if (x, s) != (int(v), int(b)):
            pts = pts[::-1]
        seg = np.diff(pts, axis=0)
        length = np.hypot(seg[:, 0], seg[:, 1])
        keep = length > 0.0
        seg, length = seg[keep], length[keep]
        pieces = np.maximum(1, np.ceil(length / step)).astype(np.int64)
        headings.append(np.repeat(np.arctan2(seg[:, 1], seg[:, 0]), pieces))
        lengths.append(np.repeat(length / pieces, pieces))
        total += int(pieces.sum())
        ends.append(total)
    if not headings:
        return np.zeros(0), np.zeros(0), np.zeros(0, dtype=np.int64)
    return np.concatenate(headings), np.concatenate(lengths), np.array(ends, dtype=np.int64)


def simulate_odometry(
    drawing: Drawing,
    vertices,
    start_slot: int,
    departures,
    rng: np.random.Generator,
    drift: float,
    heading_drift: float,
    *,
    step: float = INTEGRATION_STEP,
) -> tuple[np.ndarray, np.ndarray]:
    """Odometry poses ``(K + 1, 3)`` and distance counter ``(K + 1,)`` of a walk.

    ``vertices`` ``(K + 1,)`` are the world vertices at times ``0..K`` and ``departures``
    ``(K,)`` the world slots left by (wrong turns included): step ``k`` drives the polyline
    of slot ``(vertices[k - 1], departures[k - 1])``. The robot starts at ``vertices[0]``
    facing away from the corridor of ``start_slot`` (as if it had arrived by it): that
    pose is the odometry frame, so the pose at time 0 is ``(0, 0, 0)``. Per sub-step of
    length ``ds`` (at most ``step`` m) it turns by the true change of direction and then
    measures its motion with noise: translation ``(ds + n_par, n_perp)`` in its own frame,
    each ``N(0, drift^2 ds)``, and heading ``N(0, heading_drift^2 ds)``, the translation
    taken at the heading of the middle of the sub-step. The pose on arrival is the one
    before the robot turns at the place, its heading wrapped to ``[-pi, pi)``; the
    distance counter adds the length of every measured translation (so it increases
    strictly), from 0 at the start.

    Draws one ``(S, 3)`` block of standard normals (``S`` sub-steps; per sub-step along,
    across, heading) from ``rng``.
    """
    heading, ds, ends = _path(drawing, vertices, departures, float(step))
    noise = rng.standard_normal((len(ds), 3)) * np.sqrt(ds)[:, None]
    along = ds + drift * noise[:, 0]
    across = drift * noise[:, 1]
    turn_noise = heading_drift * noise[:, 2]
    error = np.cumsum(turn_noise)  # the heading error after each sub-step
    mid = heading + error - turn_noise / 2.0
    v0 = int(vertices[0])
    frame = drawing.directions[v0][int(start_slot)] + math.pi  # the start heading
    # World-frame displacements rotated into the odometry frame (by -frame).
    c, s = math.cos(frame), math.sin(frame)
    wx = np.cos(mid) * along - np.sin(mid) * across
    wy = np.sin(mid) * along + np.cos(mid) * across
    x = np.cumsum(c * wx + s * wy)
    y = np.cumsum(-s * wx + c * wy)
    travelled = np.cumsum(np.hypot(along, across))
    k = len(ends)
    poses = np.zeros((k + 1, 3))
    distance = np.zeros(k + 1)
    if k:
        last = ends - 1
        poses[1:, 0], poses[1:, 1] = x[last], y[last]
        poses[1:, 2] = (heading[last] + error[last] - frame + math.pi) % TWO_PI - math.pi
        distance[1:] = travelled[last]
    return poses, distance


def junction_offsets(initial_degree: int, degrees) -> np.ndarray:
    """Where each time's junction angles start in a flat ``junction_angles`` array:
    ``(K + 2,)`` offsets, time ``k``'s angles are ``[offsets[k], offsets[k + 1])``."""
    sizes = np.concatenate([[int(initial_degree)], np.asarray(degrees, dtype=np.int64)])
    return np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)


def junction_angles_at(steps, k: int) -> np.ndarray:
    """The junction angles sensed at time ``k`` (``0..K``) of a ``Walk`` or
    ``MeasurementLog`` that has them: per slot counter-clockwise from the slot arrived by,
    the angle to the next slot (docs/model.md 8.11)."""
    if steps.junction_angles is None:
        raise ValueError("these steps have no junction angles")
    k = int(k)
    if not 0 <= k <= len(steps):
        raise ValueError(f"k must be in 0..{len(steps)}, got {k}")
    offsets = junction_offsets(steps.initial_degree, steps.degrees)
    return steps.junction_angles[offsets[k] : offsets[k + 1]]


def simulate_junction_angles(
    drawing: Drawing, vertices, arrival_slots, rng: np.random.Generator, junction_sd: float
) -> np.ndarray:
    """The junction angles of a walk, flat (docs/model.md 8.11): at time ``k`` the robot is
    at world vertex ``vertices[k]``, arrived by world slot ``arrival_slots[k]`` = ``a``,
    and measures the direction of the corridor of every slot ``a + i`` (``i = 0..deg-1``)
    with independent ``N(0, junction_sd^2)`` noise ``n_i``; angle ``i`` is the true gap
    from slot ``a + i`` to slot ``a + i + 1`` plus ``n_{i+1} - n_i``, so the angles of a
    time sum to ``2 pi`` (a dead end has the one angle ``2 pi``). Draws one block of
    ``sum(deg)`` standard normals from ``rng``."""
    gaps = {}
    parts = []
    degrees = [drawing.world.degree(int(v)) for v in vertices]
    noise = rng.standard_normal(int(sum(degrees))) * junction_sd
    at = 0
    for v, a, d in zip(vertices, arrival_slots, degrees):
        v = int(v)
        if v not in gaps:
            gaps[v] = drawing.gaps(v)
        n = noise[at : at + d]
        at += d
        parts.append(np.roll(gaps[v], -int(a)) + np.roll(n, -1) - n)
    return np.concatenate(parts) if parts else np.zeros(0)


def junction_angles_by_time(steps) -> list[np.ndarray]:
    """The junction angles of a ``Walk`` or ``MeasurementLog`` split by time ``0..K``
    (``junction_angles_at`` of every time at once)."""
    if steps.junction_angles is None:
        raise ValueError("these steps have no junction angles")
    offsets = junction_offsets(steps.initial_degree, steps.degrees)
    return [steps.junction_angles[a:b] for a, b in zip(offsets[:-1], offsets[1:])]


def geometry_inputs(steps, options) -> tuple[dict, list[dict] | None]:
    """The geometry keywords a tracker with ``options`` (``TopoSlam`` keywords) needs from a
    ``Walk`` or ``MeasurementLog``: those of ``TopoSlam`` (``initial_odometry``,
    ``initial_distance``, ``initial_junction_angles``) and of each step (``odometry``,
    ``distance``, ``junction_angles``; None when the options read neither), the odometry
    ones with ``odometry_drift`` (docs/model.md 8.10), the junction ones with
    ``junction_sd`` (8.11). Raises ``ValueError`` naming the option and the fields the
    steps lack."""
    odometry = options.get("odometry_drift") is not None
    junctions = options.get("junction_sd") is not None
    for on, field, needs in (
        (odometry, steps.odometry, "odometry_drift needs the log's 'odometry' and 'distance'"),
        (junctions, steps.junction_angles, "junction_sd needs the log's 'junction_angles'"),
    ):
        if on and field is None:
            raise ValueError(f"{needs} (docs/log-format.md), which these steps lack")
    if not (odometry or junctions):
        return {}, None
    initial: dict = {}
    per_step: list[dict] = [{} for _ in range(len(steps))]
    if odometry:
        initial["initial_odometry"] = steps.odometry[0]
        initial["initial_distance"] = float(steps.distance[0])
        for k, kw in enumerate(per_step, start=1):
            kw["odometry"] = steps.odometry[k]
            kw["distance"] = float(steps.distance[k])
    if junctions:
        angles = junction_angles_by_time(steps)
        initial["initial_junction_angles"] = angles[0]
        for kw, g in zip(per_step, angles[1:]):
            kw["junction_angles"] = g
    return initial, per_step
