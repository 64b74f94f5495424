"""The robot's route on the Voronoi graph: map matching by an HMM over the graph's edges.

The corrected trajectory is sampled every ``spacing`` metres. Each sample's hidden state is
the GVG edge the robot drives along; the emission is Gaussian in the distance from the
sample to the edge's polyline (sd ``sigma``), the transitions keep the edge (``1 -
switch``) or move to an edge sharing a vertex with it (``switch`` split evenly), never to
any other. Viterbi gives the most probable edge per sample.

The edge runs are then read as a walk: a run enters its edge by the end it shares with the
run before; the robot *reaches* an end when its projection on the polyline comes within
``reach`` metres of it (at least the vertex's clearance, at most 45 % of the edge), or when
the next run leaves from there. Reaching the far end is a traversal (a step); coming back
to the end it entered by without reaching the other is an *excursion*, folded away (the
robot is still at the place it left, arrived by the same slot). A dead end is reached by
its tolerance only, as the HMM has nowhere to switch to there.

Every visit has an arrival and a departure sample (the closest approach to the place
where the robot reached it and where it left it), which fix the odometry interval of each
step's corridor and the scans near the place.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from topo_slam.maps import GvgMap

__all__ = ["ROUTE_DEFAULTS", "Route", "Visit", "geometry", "match_route", "project"]

ROUTE_DEFAULTS = {
    "spacing": 0.1,  # m of corrected travel between samples
    "sigma": 0.5,  # m: emission sd of the distance to an edge
    "switch": 1e-3,  # probability of moving to an adjacent edge per sample
    "reach": 1.0,  # m: an end is reached within this (or the place's clearance)
}

# m: samples this much farther than the closest approach to a place still count as at it.
_TIE = 0.1
# Samples per chunk of the sample-to-segment distance table.
_CHUNK = 2048


@dataclass(frozen=True)
class Visit:
    """A stay at a place: world ``vertex``; ``arrive``/``depart`` sample indices (closest
    approaches where it came and where it left); ``slot``: the world slot it arrived by;
    ``excursions``: corridors entered and left again without reaching another place."""

    vertex: int
    arrive: int
    depart: int
    slot: int
    excursions: int = 0


@dataclass(frozen=True, eq=False)
class Route:
    """The matched route. ``readings[i]``: the odometry reading of sample ``i``;
    ``points`` ``(T, 2)`` its corrected position; ``edges`` ``(T,)`` its matched world edge;
    ``distance`` ``(T,)`` to that edge. ``visits`` (``K + 1``), ``departures`` (``K``: the
    world slot each step leaves by) and ``traversed`` (``K``: world edge ids)."""

    readings: np.ndarray
    points: np.ndarray
    edges: np.ndarray
    distance: np.ndarray
    visits: tuple[Visit, ...]
    departures: tuple[int, ...]
    traversed: tuple[int, ...]
    params: dict = field(default_factory=dict)

    def __len__(self) -> int:
        """Steps (traversals)."""
        return len(self.traversed)

    def stats(self) -> dict:
        """Places, steps, revisits (arrivals at a place seen before), excursions, and how
        far the samples were from their edge (median, 90th percentile, metres)."""
        seen: set[int] = set()
        revisits = 0
        for v in self.visits:
            revisits += v.vertex in seen
            seen.add(v.vertex)
        return {
            "places": len(seen),
            "steps": len(self),
            "revisits": revisits,
            "excursions": int(sum(v.excursions for v in self.visits)),
            "edges_driven": len(set(self.traversed)),
            "samples": len(self.readings),
            "offset_median": float(np.median(self.distance)),
            "offset_p90": float(np.percentile(self.distance, 90)),
        }


def geometry(gvg: GvgMap) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
    """``gvg``'s place positions and edge polylines; ValueError for a graph without them
    (a world file holds only the graph): a route needs where the places are."""
    if gvg.polylines is None or gvg.positions is None:
        raise ValueError("gvg has no geometry (polylines and positions): cannot match a route")
    return gvg.positions, gvg.polylines


def project(points: np.ndarray, polyline: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(s, d)``: arc length along ``polyline`` of each point's nearest point on it, and the
    distance to it."""
    a, seg = polyline[:-1], np.diff(polyline, axis=0)
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    cum = np.concatenate([[0.0], np.cumsum(seg_len)])
    rel = points[:, None, :] - a[None]
    t = np.einsum("psk,sk->ps", rel, seg) / np.maximum(seg_len**2, 1e-18)
    t = np.clip(t, 0.0, 1.0)
    gap = rel - t[..., None] * seg[None]
    d = np.hypot(gap[..., 0], gap[..., 1])
    k = np.argmin(d, axis=1)
    rows = np.arange(len(points))
    return cum[k] + t[rows, k] * seg_len[k], d[rows, k]


def _edge_distances(points: np.ndarray, polylines) -> np.ndarray:
    """``(T, E)``: distance from every sample to every polyline (chunked)."""
    a = np.concatenate([p[:-1] for p in polylines])
    seg = np.concatenate([np.diff(p, axis=0) for p in polylines])
    starts = np.cumsum([0] + [len(p) - 1 for p in polylines[:-1]])
    seg2 = np.maximum((seg**2).sum(axis=1), 1e-18)
    out = np.empty((len(points), len(polylines)))
    for i in range(0, len(points), _CHUNK):
        rel = points[i : i + _CHUNK, None, :] - a[None]
        t = np.clip((rel * seg[None]).sum(-1) / seg2, 0.0, 1.0)
        gap = rel - t[..., None] * seg[None]
        d = np.hypot(gap[..., 0], gap[..., 1])
        out[i : i + _CHUNK] = np.minimum.reduceat(d, starts, axis=1)
    return out


def _viterbi(log_emit, pred, log_trans, via, near_cost) -> np.ndarray:
    """Most probable state path. ``pred[j]``: the states that may precede ``j`` (``-1``
    pads), ``log_trans[j]`` their log-probabilities, ``via[j]`` the vertex the move passes
    (``-1``: staying); ``near_cost(t)`` the cost of passing each vertex at time ``t``."""
    t_len, n = log_emit.shape
    back = np.empty((t_len, n), dtype=np.int32)
    delta = log_emit[0] - math.log(n)
    safe = np.where(pred < 0, n, pred)
    via = np.where(via < 0, -1, via)  # -1 indexes the appended zero cost below
    cols = np.arange(n)
    for t in range(1, t_len):
        cost = np.append(near_cost(t), 0.0)
        cand = np.append(delta, -np.inf)[safe] + log_trans - cost[via]
        best = np.argmax(cand, axis=1)
        back[t] = safe[cols, best]
        delta = cand[cols, best] + log_emit[t]
        delta -= delta.max()  # keeps the numbers small; the path is unchanged
    path = np.empty(t_len, dtype=np.int64)
    path[-1] = int(np.argmax(delta))
    for t in range(t_len - 1, 0, -1):
        path[t - 1] = back[t, path[t]]
    return path


def _transitions(world, switch: float):
    """Predecessor table of the edge HMM: stay, or come from an edge sharing a vertex
    (``via`` that vertex; an edge sharing both ends is a predecessor twice)."""
    edges = world.edges()
    at: dict[int, list[int]] = {}
    for e, (x, _, w, _) in enumerate(edges):
        for v in {x, w}:
            at.setdefault(v, []).append(e)
    moves = [
        [(i, v) for v in sorted({x, w}) for i in at[v] if i != e]
        for e, (x, _, w, _) in enumerate(edges)
    ]
    width = 1 + max((len(m) for m in moves), default=0)
    pred = np.full((len(edges), width), -1, dtype=np.int64)
    via = np.full((len(edges), width), -1, dtype=np.int64)
    log_trans = np.full((len(edges), width), -np.inf)
    out = [0] * len(edges)  # moves leaving each edge
    for m in moves:
        for i, _ in m:
            out[i] += 1
    for j, m in enumerate(moves):
        pred[j, 0] = j
        log_trans[j, 0] = math.log1p(-switch) if out[j] else 0.0
        for k, (i, v) in enumerate(m, start=1):
            pred[j, k], via[j, k] = i, v
            log_trans[j, k] = math.log(switch / out[i])
    return pred, log_trans, via


def _samples(trajectory: np.ndarray, spacing: float) -> np.ndarray:
    """Reading indices, one per ``spacing`` metres of corrected travel (the first kept)."""
    step = np.hypot(*np.diff(trajectory[:, :2], axis=0).T)
    bins = np.floor(np.concatenate([[0.0], np.cumsum(step)]) / spacing).astype(np.int64)
    return np.flatnonzero(np.concatenate([[True], np.diff(bins) > 0]))


def _check(params: dict) -> dict:
    unknown = set(params) - set(ROUTE_DEFAULTS)
    if unknown:
        raise TypeError(f"match_route got unknown parameters {sorted(unknown)}")
    p = {**ROUTE_DEFAULTS, **params}
    for name, value in p.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise TypeError(f"{name} must be a number, got {type(value).__name__}")
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    if not p["switch"] < 1:
        raise ValueError(f"switch must be < 1, got {p['switch']!r}")
    return {k: float(v) for k, v in p.items()}


def match_route(gvg: GvgMap, trajectory, **params) -> Route:
    """Match a corrected trajectory ``(M, 2 or 3)`` (one row per odometry reading,
    ``Recording.trajectory()``) to ``gvg``'s edges; ``ROUTE_DEFAULTS`` names the
    parameters. Raises ValueError if the map has no polylines or the robot never reaches
    a place."""
    p = _check(params)
    positions, polylines = geometry(gvg)
    trajectory = np.asarray(trajectory, dtype=np.float64)
    if trajectory.ndim != 2 or trajectory.shape[1] < 2 or len(trajectory) < 2:
        raise ValueError(f"trajectory must have shape (M >= 2, 2 or 3), got {trajectory.shape}")
    world = gvg.world
    readings = _samples(trajectory, p["spacing"])
    points = trajectory[readings, :2]
    dist = _edge_distances(points, polylines)
    pred, log_trans, via = _transitions(world, p["switch"])
    # Moving to the next edge passes the vertex they share: the robot must be near it (on
    # the scale of half the place's clearance), so the route rarely hops over a corridor.
    scale = np.maximum(p["sigma"], 0.5 * world.vertex_features[:, 0])

    def near_cost(t: int) -> np.ndarray:
        return 0.5 * (np.hypot(*(positions - points[t]).T) / scale) ** 2

    path = _viterbi(-0.5 * (dist / p["sigma"]) ** 2, pred, log_trans, via, near_cost)
    visits, departures, traversed = _walk(gvg, points, path, p["reach"])
    if not visits:
        raise ValueError("the robot never reaches a place of the graph")
    return Route(
        readings=readings,
        points=points,
        edges=path,
        distance=dist[np.arange(len(path)), path],
        visits=tuple(visits),
        departures=tuple(departures),
        traversed=tuple(traversed),
        params=p,
    )


# --------------------------------------------------------------------------------------
# Runs of one edge -> a walk
# --------------------------------------------------------------------------------------


class _Walker:
    """Builds visits and steps from the places reached, folding excursions."""

    def __init__(self, gvg: GvgMap, points: np.ndarray):
        self.edges = gvg.world.edges()
        self.positions = geometry(gvg)[0]
        self.points = points
        self.visits: list[Visit] = []
        self.departures: list[int] = []
        self.traversed: list[int] = []

    def closest(self, vertex: int, idx) -> tuple[int, int]:
        """The first and the last sample of ``idx`` within ``_TIE`` of the closest approach
        to the place ``vertex``: where the robot arrived and where it left (a robot that
        drives past a dead end's vertex and turns comes back by it)."""
        idx = np.asarray(idx, dtype=np.int64)
        d = np.hypot(*(self.points[idx] - self.positions[vertex]).T)
        close = idx[d <= d.min() + _TIE]
        return int(close.min()), int(close.max())

    def end(self, e: int, end: int) -> tuple[int, int]:
        """(vertex, world slot) of edge ``e`` at its end 0 (polyline start) or 1."""
        x, s, w, t = self.edges[e]
        return (x, s) if end == 0 else (w, t)

    def arrive(self, e: int, end: int, window) -> None:
        """The robot reaches end ``end`` of edge ``e`` (closest within ``window``): a new
        visit, and a step from the current one if there is one."""
        vertex, slot = self.end(e, end)
        if self.visits:
            self.departures.append(self.end(e, 1 - end)[1])
            self.traversed.append(e)
        first, last = self.closest(vertex, window)
        self.visits.append(Visit(vertex, first, last, slot))

    def stay(self, window, excursion: bool) -> None:
        """The robot is back at (or still at) the current place, closest within ``window``."""
        v = self.visits[-1]
        at = max(self.closest(v.vertex, window)[1], v.depart)
        self.visits[-1] = Visit(v.vertex, v.arrive, at, v.slot, v.excursions + excursion)


@dataclass
class _Run:
    """Samples ``a .. b-1`` matched to edge ``e``: their arc length ``s`` along it, and
    whether they are near its end 0 / end 1, and away from it."""

    a: int
    b: int
    e: int
    s: np.ndarray
    length: float
    near: tuple[np.ndarray, np.ndarray]
    away: tuple[np.ndarray, np.ndarray]


def _runs(gvg: GvgMap, points: np.ndarray, path: np.ndarray, reach: float) -> list[_Run]:
    edges = gvg.world.edges()
    clearance = gvg.world.vertex_features[:, 0]
    polylines = geometry(gvg)[1]
    cut = np.flatnonzero(np.diff(path)) + 1
    runs = []
    for a, b in zip([0, *cut.tolist()], [*cut.tolist(), len(path)]):
        e = int(path[a])
        x, _, w, _ = edges[e]
        poly = polylines[e]
        s, _ = project(points[a:b], poly)
        length = float(np.hypot(*np.diff(poly, axis=0).T).sum())
        tol0, tol1 = (min(max(reach, float(clearance[v])), 0.45 * length) for v in (x, w))
        # Away from an end: a reach beyond its tolerance (at most half-way), so that a robot
        # lingering at the tolerance's border makes no excursions.
        far0, far1 = min(tol0 + reach, length / 2), min(tol1 + reach, length / 2)
        near = (s <= tol0, s >= length - tol1)
        away = (s > far0, s < length - far1)
        runs.append(_Run(a, b, e, s, length, near, away))
    return runs


def _walk(gvg: GvgMap, points: np.ndarray, path: np.ndarray, reach: float):
    walker = _Walker(gvg, points)
    edges = walker.edges
    runs = _runs(gvg, points, path, reach)
    end = None  # the end of the current run's edge the robot is at (None: no place yet)
    for r, run in enumerate(runs):
        if end is not None:
            end = _entry_end(edges[run.e], walker.visits[-1].vertex, run.s[0], run.length)
        left = passed = False  # away from that end since; past the edge's middle
        for i in range(len(run.s)):
            if end is None:
                if run.near[0][i] or run.near[1][i]:
                    end = 0 if run.near[0][i] else 1
                    walker.arrive(run.e, end, _block(run.near[end], i) + run.a)
                continue
            far = 1 - end
            left |= bool(run.away[end][i])
            passed |= run.s[i] > run.length / 2 if end == 0 else run.s[i] < run.length / 2
            if run.near[far][i] and left and passed:
                walker.arrive(run.e, far, _block(run.near[far], i) + run.a)
                end, left, passed = far, False, False
            elif run.near[end][i] and left:
                # Back where it entered without reaching the other end: an excursion.
                walker.stay(_block(run.near[end], i) + run.a, True)
                left = passed = False
        if r + 1 == len(runs):
            break  # the drive ends on this corridor: no place reached after the last
        nxt = runs[r + 1]
        out = _exit_end(edges[run.e], edges[nxt.e], run.s[-1], run.length)
        vertex = walker.end(run.e, out)[0]
        into = _entry_end(edges[nxt.e], vertex, nxt.s[0], nxt.length)
        window = np.concatenate(
            [_block(run.near[out], len(run.s) - 1) + run.a, _block(nxt.near[into], 0) + nxt.a]
        )
        if end is None or out != end:
            walker.arrive(run.e, out, window)
        else:
            walker.stay(window, left)
        end = out
    return walker.visits, walker.departures, walker.traversed


def _block(mask: np.ndarray, i: int) -> np.ndarray:
    """Indices of the run of True in ``mask`` that contains ``i`` (``i`` itself if False)."""
    if not mask[i]:
        return np.array([i])
    lo = i
    while lo > 0 and mask[lo - 1]:
        lo -= 1
    hi = i
    while hi + 1 < len(mask) and mask[hi + 1]:
        hi += 1
    return np.arange(lo, hi + 1)


def _entry_end(edge, vertex: int, s0: float, length: float) -> int:
    """The end of ``edge`` at which a run begins when the robot was last at ``vertex``."""
    x, _, w, _ = edge
    if x == w or vertex not in (x, w):
        return 0 if s0 <= length / 2 else 1
    return 0 if vertex == x else 1


def _exit_end(edge, nxt, s_last: float, length: float) -> int:
    """The end of ``edge`` by which a run leaves into the next run's edge ``nxt``."""
    x, _, w, _ = edge
    shared = [k for k, v in enumerate((x, w)) if v in (nxt[0], nxt[2])]
    if len(shared) == 1 and x != w:
        return shared[0]
    return 0 if s_last <= length / 2 else 1
