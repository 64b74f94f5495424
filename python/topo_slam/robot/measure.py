"""Measurements from the sensors along the matched route, and their noise.

- ``z_e``: the raw-odometry distance driven from the departure from a place (the closest
  approach where the robot left it) to the arrival at the next (the closest approach
  there). Excursions in between are part of the stay at a place, not of the corridor;
  detours off the corridor (farther from it than the smaller clearance of its ends plus
  ``detour``) are not counted either.
- ``z_v``: the clearance at the place seen by the laser: the end points of the scans taken
  within ``near`` metres of the place during the visit (in the map frame, by the corrected
  poses), their distance from the place binned by bearing (``bins`` sectors); per sector
  the minimum of each scan, then the median over the scans that see the sector (people
  walking by are in few of them); ``z_v`` is the ``quantile`` of those sector distances (a
  few sectors, not one stray return, make the nearest obstacle).

The place's position and the slots come from the graph, the numbers from the odometry and
the laser: the degrees, the offsets ``u`` and the ground truth are the route's.

``estimate_noise`` measures the noise the way the tracker sees it: every revisit of an edge
or a place gives an innovation ``z - mean of the earlier readings`` with variance
``(1 + 1/M) R``; their root mean square, their robust spread (MAD), the share beyond 4
robust sd, and the sd and weight of the outlier mixture the tracker scores with
(docs/model.md 8.12: a contaminated normal, the wide part ``OUTLIER_SCALE`` times the sd)
fitted by maximum likelihood: the variance to give a tracker that has the mixture on.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from topo_slam.logs import MeasurementLog
from topo_slam.maps import GvgMap
from topo_slam.robot.recording import Recording
from topo_slam.robot.route import Route, geometry, project

__all__ = [
    "MAX_OUTLIER_WEIGHT",
    "MEASURE_DEFAULTS",
    "OUTLIER_SCALE",
    "estimate_noise",
    "fit_mixture",
    "measurement_log",
    "place_clearance",
]

MEASURE_DEFAULTS = {
    "near": 2.0,  # m: scans taken this close to the place measure its clearance
    "least": 5,  # ... or at least this many of the closest scans of the visit
    "bins": 72,  # bearing sectors around the place
    "quantile": 0.05,  # of the sector distances
    "detour": 0.5,  # m beyond a corridor's clearance: motion there is a detour, not counted
}

# Normal-consistent MAD factor.
_MAD = 1.4826
# The outlier component's sd, in units of the model's sd (docs/model.md 8.12's default).
OUTLIER_SCALE = 10.0
# Outliers are a minority: without a cap the wide component can take half the revisits and
# the model's sd fits only the best few (docs/robot-logs.md, "Odometry and junction shape").
MAX_OUTLIER_WEIGHT = 0.2


def place_clearance(recording: Recording, scans, point, *, bins: int = 72, quantile=0.05):
    """The clearance at ``point`` (map frame) seen by ``scans`` (indices), as described in
    the module docstring; ``nan`` if they have no return."""
    scans = np.asarray(scans, dtype=np.int64)
    valid = recording.valid()[scans]
    poses = recording.poses[scans]
    bearing = poses[:, 2:3] + recording.angles[None, :]
    r = np.where(valid, recording.ranges[scans], 0.0)
    dx = poses[:, 0:1] + r * np.cos(bearing) - point[0]
    dy = poses[:, 1:2] + r * np.sin(bearing) - point[1]
    d = np.hypot(dx, dy)[valid]
    if d.size == 0:
        return math.nan
    sector = ((np.arctan2(dy, dx)[valid] + math.pi) / (2 * math.pi) * bins).astype(np.int64)
    sector = np.minimum(sector, bins - 1)
    row = np.broadcast_to(np.arange(len(scans))[:, None], valid.shape)[valid]
    table = np.full((len(scans), bins), np.inf)
    np.minimum.at(table, (row, sector), d)
    table[np.isinf(table)] = np.nan
    seen = ~np.all(np.isnan(table), axis=0)
    profile = np.nanmedian(table[:, seen], axis=0)
    return float(np.quantile(profile, quantile))


def _check(params: dict) -> dict:
    unknown = set(params) - set(MEASURE_DEFAULTS)
    if unknown:
        raise TypeError(f"measurement_log got unknown parameters {sorted(unknown)}")
    p = {**MEASURE_DEFAULTS, **params}
    for name in ("bins", "least"):
        if not (isinstance(p[name], int) and not isinstance(p[name], bool) and p[name] >= 1):
            raise ValueError(f"{name} must be an integer >= 1, got {p[name]!r}")
    if not (math.isfinite(p["near"]) and p["near"] > 0):
        raise ValueError(f"near must be a finite number > 0, got {p['near']!r}")
    if not (math.isfinite(p["detour"]) and p["detour"] >= 0):
        raise ValueError(f"detour must be a finite number >= 0, got {p['detour']!r}")
    if not 0 <= p["quantile"] <= 1:
        raise ValueError(f"quantile must be in [0, 1], got {p['quantile']!r}")
    return p


def _visit_scans(recording: Recording, lo: int, hi: int, point, near: float, least: int):
    """Scans between readings ``lo`` and ``hi`` within ``near`` of ``point``, or the
    ``least`` closest ones if fewer are; a span of fewer than ``least`` scans is widened
    by the scans just before and after it (the scan closest in time if it has none)."""
    a = int(np.searchsorted(recording.scan_odom, lo, side="left"))
    b = int(np.searchsorted(recording.scan_odom, hi, side="right"))
    if b <= a:
        a = int(np.argmin(np.abs(recording.scan_odom - (lo + hi) // 2)))
        b = a + 1
    # A place passed in a few scans (two places reached at one sample): one position's
    # view of it is no clearance (Freiburg 079, docs/robot-logs.md).
    while b - a < least and (a > 0 or b < len(recording)):
        a, b = max(a - 1, 0), min(b + 1, len(recording))
    idx = np.arange(a, b)
    d = np.hypot(*(recording.poses[idx, :2] - point).T)
    close = idx[d <= near]
    if len(close) >= least:
        return close
    return np.sort(idx[np.argsort(d, kind="stable")[:least]])


def _corridor_length(route: Route, gvg: GvgMap, step: np.ndarray, k: int, detour: float):
    """The raw-odometry distance of step ``k`` (``step``: per reading), without the motion
    while the robot is farther from the corridor driven than its clearance (the smaller
    of its ends') plus ``detour``: a detour off the graph (into an alcove, round a person)
    that a robot following the corridor would not drive."""
    a, b = route.visits[k].depart, route.visits[k + 1].arrive
    if b <= a:
        return 0.0
    e = route.traversed[k]
    x, _, w, _ = gvg.world.edges()[e]
    clearance = gvg.world.vertex_features[:, 0]
    _, d = project(route.points[a : b + 1], geometry(gvg)[1][e])
    # Sample i stands for the readings from its own to the next sample's.
    on = d[:-1] <= min(clearance[x], clearance[w]) + detour
    cum = np.concatenate([[0.0], np.cumsum(step)])
    reading = route.readings[a : b + 1]
    return float(np.sum((cum[reading[1:]] - cum[reading[:-1]])[on]))


def measurement_log(
    recording: Recording, gvg: GvgMap, route: Route, *, meta=None, **params
) -> MeasurementLog:
    """The measurement log of ``route`` (docs/log-format.md), with its ground truth: per
    step ``u``, the arrival place's degree, ``z_e = [distance driven]`` and ``z_v =
    [clearance]``; ``true_vertices``/``true_slots`` the route's places and arrival slots.
    ``meta`` is stored as given plus ``measurements`` (how many ``z_v`` fell back to the
    map's clearance, for places where no scan had a return)."""
    p = _check(params)
    world = gvg.world
    positions = geometry(gvg)[0]
    visits = route.visits
    reading = route.readings
    step = np.hypot(*np.diff(recording.odometry[:, :2], axis=0).T)
    k = len(route)
    z_e = np.empty((k, 1))
    us = np.empty(k, dtype=np.int64)
    for i in range(k):
        here = visits[i]
        z_e[i, 0] = _corridor_length(route, gvg, step, i, p["detour"])
        us[i] = (route.departures[i] - here.slot) % world.degree(here.vertex)
    z_v = np.empty((k + 1, 1))
    fallback = 0
    last = len(recording.odometry) - 1
    for i, v in enumerate(visits):
        lo = reading[visits[i - 1].depart] if i else 0
        hi = reading[visits[i + 1].arrive] if i < k else last
        point = positions[v.vertex]
        scans = _visit_scans(recording, lo, hi, point, p["near"], p["least"])
        z = place_clearance(recording, scans, point, bins=p["bins"], quantile=p["quantile"])
        if not math.isfinite(z):
            z, fallback = float(world.vertex_features[v.vertex, 0]), fallback + 1
        z_v[i, 0] = z
    meta = dict(meta or {})
    meta["measurements"] = {
        "z_e": "raw odometry distance between the places (m)",
        "z_v": "laser clearance at the place (m)",
        **{k: p[k] for k in MEASURE_DEFAULTS},
        "z_v_from_map": fallback,
    }
    return MeasurementLog(
        initial_degree=world.degree(visits[0].vertex),
        initial_vertex_measurement=z_v[0],
        us=us,
        degrees=np.array([world.degree(v.vertex) for v in visits[1:]], dtype=np.int64),
        edge_measurements=z_e,
        vertex_measurements=z_v[1:],
        meta=meta,
        true_vertices=np.array([v.vertex for v in visits], dtype=np.int64),
        true_slots=np.array([v.slot for v in visits], dtype=np.int64),
    )


def _innovations(groups: dict) -> np.ndarray:
    """Per revisit: ``(z - mean of the earlier readings) / sqrt(1 + 1/M)``."""
    out = []
    for values in groups.values():
        z = np.asarray(values, dtype=np.float64)
        if len(z) < 2:
            continue
        m = np.arange(1, len(z))
        mean = np.cumsum(z)[:-1] / m
        out.append((z[1:] - mean) / np.sqrt(1.0 + 1.0 / m))
    return np.concatenate(out) if out else np.zeros(0)


def fit_mixture(innovations) -> tuple[float | None, float | None]:
    """``(sd, weight)`` maximising ``sum log((1 - w) N(x; 0, sd) + w N(x; 0, OUTLIER_SCALE
    sd))`` over ``innovations``, ``w`` in ``[0, MAX_OUTLIER_WEIGHT]``: the outlier mixture
    of docs/model.md 8.12 fitted to them. With fewer than 3, their root mean square and no
    outliers; ``(None, None)`` without any."""
    x = np.asarray(innovations, dtype=np.float64)
    if x.size == 0:
        return None, None
    rms = float(np.sqrt(np.mean(x**2)))
    if x.size < 3 or rms == 0.0:
        return rms, 0.0
    from scipy.optimize import minimize

    # Innovations nearly all equal would let the sd shrink without end.
    floor = 1e-3 * rms
    lw = math.log(OUTLIER_SCALE)

    def params(p):
        return max(math.exp(p[0]), floor), MAX_OUTLIER_WEIGHT / (1.0 + math.exp(-p[1]))

    def nll(p):
        sd, w = params(p)
        core = -0.5 * (x / sd) ** 2 - math.log(sd)
        wide = -0.5 * (x / (OUTLIER_SCALE * sd)) ** 2 - math.log(sd) - lw
        return -float(np.sum(np.logaddexp(math.log1p(-w) + core, math.log(w) + wide)))

    robust = max(_MAD * float(np.median(np.abs(x))), floor)
    starts = [(math.log(s), z) for s in (rms, robust) for z in (-3.0, 0.0)]
    fits = [minimize(nll, np.array(x0), method="Nelder-Mead") for x0 in starts]
    best = min(fits, key=lambda r: r.fun)
    sd, w = params(best.x)
    return float(sd), float(w)


def _spread(groups: dict, truth: dict) -> dict:
    innov = _innovations(groups)
    n = len(innov)
    values = np.concatenate([np.asarray(v, dtype=np.float64) for v in groups.values()])
    bias = np.concatenate([np.asarray(v) - truth[g] for g, v in groups.items()])
    robust = float(_MAD * np.median(np.abs(innov))) if n else None
    out: dict[str, Any] = {
        "elements": len(groups),
        "readings": int(len(values)),
        "revisits": n,
        "sd": float(np.sqrt(np.mean(innov**2))) if n else None,
        "robust_sd": robust,
        "bias_vs_map": float(np.mean(bias)),
        "sd_vs_map": float(np.std(bias)),
    }
    if robust:  # revisits, not all alike
        out["outlier_rate"] = float(np.mean(np.abs(innov) > 4.0 * robust))
    else:
        out["outlier_rate"] = 0.0 if n else None
    out["max_abs_innovation"] = float(np.max(np.abs(innov))) if n else None
    out["mixture_sd"], out["mixture_weight"] = fit_mixture(innov)
    return out


def estimate_noise(log: MeasurementLog, world) -> dict:
    """The noise of ``log``'s measurements against its own ground truth in ``world`` (the
    world the route was matched on): per kind (``edge``, ``vertex``) the elements and
    readings, the revisits, the innovation sd (root mean square) and its robust version
    (MAD), the outlier rate (innovations beyond 4 robust sd), the outlier mixture's
    ``mixture_sd`` and ``mixture_weight`` (``fit_mixture``), and the mean and sd of the
    readings against the map's own features (length, clearance); for edges also
    ``short_readings``, corridors driven in under half their length less 0.5 m."""
    if log.true_vertices is None or log.true_slots is None:
        raise ValueError("estimate_noise needs a log with ground truth")
    tv, ts = log.true_vertices, log.true_slots
    edges: dict[int, list[float]] = {}
    for i, (u, z) in enumerate(zip(log.us.tolist(), log.edge_measurements[:, 0].tolist())):
        v = int(tv[i])
        e = world.edge_id(v, (int(ts[i]) + u) % world.degree(v))
        edges.setdefault(e, []).append(z)
    places: dict[int, list[float]] = {int(tv[0]): [float(log.initial_vertex_measurement[0])]}
    for v, z in zip(tv[1:].tolist(), log.vertex_measurements[:, 0].tolist()):
        places.setdefault(int(v), []).append(z)
    lengths = {e: float(world.edge_features[e, 0]) for e in edges}
    out = {
        "edge": _spread(edges, lengths),
        "vertex": _spread(places, {v: world.vertex_features[v, 0] for v in places}),
    }
    # Corridors driven in well under half their length: the route hopped over them (the
    # robot crossed a hall off the graph), a source of outliers of its own.
    out["edge"]["short_readings"] = sum(
        int(z < 0.5 * lengths[e] - 0.5) for e, zs in edges.items() for z in zs
    )
    return out
