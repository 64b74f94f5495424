"""The geometry inputs of docs/model.md 8.10 and 8.11 from a robot's own sensors.

- **Odometry** (8.10): the *raw* odometry pose ``(x, y, theta)`` and the raw-odometry
  distance counter at the moment of every arrival, the route's arrival sample (the first
  closest approach to the place's vertex on the corrected trajectory where the robot
  reached it), the pose moved by the vertex's position relative to the robot then (a
  local offset, from the corrected pose). The raw odometry is the chain of the log's
  increments (``Recording``), never re-based on the corrections, so it drifts as the
  robot's own does.
- **Junction angles** (8.11), from the laser scans of the visit, not from the map's
  graph: the scans taken within ``near`` metres of the place (the ``least`` closest ones
  if fewer are) give a free-space profile around the place's position (``free_profile``:
  per bearing, how far the ray stays in the area some scan saw free, up to ``reach``;
  with the grid, cut where it leaves the cells near the drive). An *opening* is a run of
  bearings whose free distance exceeds a level; its direction is the run's middle. The
  robot's own motion identifies two of the corridors: the one it arrived by (the bearing
  of the point of the corrected trajectory ``approach`` metres farther from the place
  than its closest approach) and, unless it turned back, the one it left by; each takes
  the direction of the opening within ``match`` radians of it, or its own bearing if the
  laser saw none there (a front laser does not see behind the robot). The other ``degree
  - anchors`` corridors are the strongest openings (largest free distance) at the
  highest level, among ``levels`` times the place's clearance, that yields the right
  number of them; if none does, the level closest in number, the weakest dropped, or a
  missing corridor put in the middle of the widest gap (a *fallback*, counted). The
  directions, counter-clockwise from the arrival corridor, give the angles: angle 0
  starts at the corridor behind the robot, the route's slot order, as the world file.
  Failure cases: a corridor hidden from every scan of the visit (behind the robot, behind
  a person or door) or two corridors seen as one wide opening, a doorway or bay seen as an
  opening the graph has no corridor for, a hall whose vertex the robot passes metres
  away, and a route whose slot order at the place differs from the corridors'
  (``order_mismatches``: the departure corridor did not come out at the route's offset
  ``u``).

``estimate_geometry`` measures their noise against the route's ground truth: the drift
``(sigma_t, sigma_theta)`` by maximum likelihood over the true revisits' odometry
residuals (8.10's covariance), the junction sd over their junction distances (8.11), each
with a wide outlier component (a contaminated normal: weight ``w`` up to
``MAX_OUTLIER_WEIGHT``, ``OUTLIER_SCALE`` times the sd) so that a few wrong readings do not
inflate the estimates. ``geometry_summary`` is what ``process_log`` records in
``meta["geometry"]``; ``junction_errors`` compares the angles with the graph's own
directions (``graph_directions``), the check, never the input.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from topo_slam.logs import MeasurementLog
from topo_slam.maps import GvgMap
from topo_slam.revisits import (
    junction_d2,
    odometry_d2,
    odometry_residual,
    rotate_junction,
    step_moments,
)
from topo_slam.robot.grid import LogOddsGrid
from topo_slam.robot.measure import MAX_OUTLIER_WEIGHT, OUTLIER_SCALE, _visit_scans
from topo_slam.robot.recording import Recording, between, compose
from topo_slam.robot.route import Route, geometry
from topo_slam.simulation.odometry import junction_angles_by_time

__all__ = [
    "GEOMETRY_DEFAULTS",
    "MAX_OUTLIER_WEIGHT",
    "OUTLIER_SCALE",
    "arrival_odometry",
    "estimate_geometry",
    "fit_drift",
    "free_profile",
    "geometry_summary",
    "graph_directions",
    "junction_angles",
    "junction_errors",
    "true_revisits",
]

TWO_PI = 2.0 * math.pi

GEOMETRY_DEFAULTS = {
    "near": 2.0,  # m: scans taken this close to the place see its corridors
    "least": 5,  # ... or at least this many of the closest scans of the visit
    "bins": 180,  # bearing sectors of the free-space profile
    "levels": (1.25, 1.5, 2.0, 2.5, 3.0, 4.0),  # opening levels, times the clearance
    "reach": 3.0,  # m: free space is looked for up to here (farther: the neighbours' corridors)
    "approach": 1.5,  # m: the drive's bearings are taken this much beyond its closest approach
    "match": math.radians(45.0),  # rad: an opening this close to a drive bearing is its
}


def arrival_odometry(
    recording: Recording, gvg: GvgMap, route: Route
) -> tuple[np.ndarray, np.ndarray]:
    """``(odometry (K + 1, 3), distance (K + 1,))`` of every arrival (see the module
    docstring): the raw odometry pose at the arrival moment moved by the place's position
    relative to the robot there (the corrected pose's, a local offset of at most a few
    metres), and the raw distance counter at that moment. ValueError if the odometry stops
    moving before the last arrival."""
    total = recording.odometry_distance()
    reading = route.readings[[v.arrive for v in route.visits]].copy()
    for k in range(1, len(reading)):
        # Two places reached at one sample (a corridor shorter than the sampling, or a hop
        # of the route): the later arrival is the next reading at which the robot moved.
        if total[reading[k]] <= total[reading[k - 1]]:
            moved = np.flatnonzero(total > total[reading[k - 1]])
            if not moved.size:
                raise ValueError(
                    f"the raw odometry does not move after arrival {k - 1} of the route: no"
                    " odometry input can be made"
                )
            reading[k] = moved[0]
    corrected = recording.trajectory()[reading]
    place = geometry(gvg)[0][[v.vertex for v in route.visits]]
    offset = np.zeros_like(corrected)
    offset[:, :2] = place
    offset[:, 2] = corrected[:, 2]
    odometry = compose(recording.odometry[reading], between(corrected, offset))
    distance = total[reading]
    return odometry, distance


def _check(params: dict) -> dict:
    unknown = set(params) - set(GEOMETRY_DEFAULTS)
    if unknown:
        raise TypeError(f"junction_angles got unknown parameters {sorted(unknown)}")
    p = {**GEOMETRY_DEFAULTS, **params}
    for name, least in (("bins", 4), ("least", 1)):
        if not (isinstance(p[name], int) and not isinstance(p[name], bool) and p[name] >= least):
            raise ValueError(f"{name} must be an integer >= {least}, got {p[name]!r}")
    for name in ("near", "reach", "approach", "match"):
        if not (math.isfinite(p[name]) and p[name] > 0):
            raise ValueError(f"{name} must be a finite number > 0, got {p[name]!r}")
    levels = tuple(float(x) for x in p["levels"])
    if not levels or not all(math.isfinite(x) and x > 0 for x in levels):
        raise ValueError(f"levels must be finite numbers > 0, got {p['levels']!r}")
    p["levels"] = levels
    return p


def free_profile(recording: Recording, scans, point, bins: int, reach: float) -> np.ndarray:
    """``(bins,)`` free distance from ``point`` along the bearing of each sector's middle
    (sector ``i`` covers ``[-pi + 2 pi i / bins, ...)``), at most ``reach``: per scan, how
    far the ray stays inside the area the scan saw free (the polygon of the laser's
    position and its beams' end points, a beam without return ending at ``reach``; 0 if
    ``point`` is outside it), the largest over the scans. Behind a front laser the
    polygon closes by the laser's position, so what no scan saw counts as not free."""
    theta = -math.pi + TWO_PI * (np.arange(bins) + 0.5) / bins
    ray = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    point = np.asarray(point, dtype=np.float64)
    valid = recording.valid()
    out = np.zeros(bins)
    for i in np.asarray(scans, dtype=np.int64):
        pose = recording.poses[i]
        r = np.where(valid[i], np.minimum(recording.ranges[i], reach), reach)
        bearing = pose[2] + recording.angles
        ends = pose[:2] + r[:, None] * np.stack([np.cos(bearing), np.sin(bearing)], axis=1)
        ring = np.concatenate([pose[None, :2], ends]) - point
        a, b = ring, np.roll(ring, -1, axis=0)
        edge = b - a
        # point + t ray = a + u edge: t and u by Cramer's rule, per ray and edge.
        den = ray[:, None, 0] * edge[None, :, 1] - ray[:, None, 1] * edge[None, :, 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (a[None, :, 0] * edge[None, :, 1] - a[None, :, 1] * edge[None, :, 0]) / den
            u = (a[None, :, 0] * ray[:, None, 1] - a[None, :, 1] * ray[:, None, 0]) / den
        cross = (np.abs(den) > 1e-12) & (t > 0) & (u >= 0) & (u < 1)
        inside = np.count_nonzero(cross, axis=1) % 2 == 1
        first = np.where(cross, t, np.inf).min(axis=1)
        out = np.maximum(out, np.where(inside, np.minimum(first, reach), 0.0))
    return out


def _explored_cap(profile: np.ndarray, point, explored: LogOddsGrid) -> np.ndarray:
    """``profile`` cut where each ray first leaves the cells ``explored`` marks as near
    the drive (``LogOddsGrid.near``): the laser sees corridors the robot never drove into,
    which the graph, made from the same cells, cannot have."""
    bins = len(profile)
    theta = -math.pi + TWO_PI * (np.arange(bins) + 0.5) / bins
    res = explored.resolution
    t = np.arange(0.0, float(profile.max()) + res, res)
    x = point[0] + np.cos(theta)[:, None] * t[None, :]
    y = point[1] + np.sin(theta)[:, None] * t[None, :]
    height, width = explored.near.shape
    col = np.floor((x - explored.origin[0]) / res).astype(np.int64)
    row = np.floor((y - explored.origin[1]) / res).astype(np.int64)
    inside = (col >= 0) & (col < width) & (row >= 0) & (row < height)
    near = np.zeros_like(inside)
    near[inside] = explored.near[row[inside], col[inside]]
    out_at = np.where(near.all(axis=1), np.inf, t[np.argmin(near, axis=1)])
    return np.minimum(profile, out_at)


def _openings(profile: np.ndarray, level: float) -> list[tuple[float, float]]:
    """``(direction, strength)`` of every circular run of sectors above ``level``: the run's
    middle bearing and its largest free distance."""
    bins = len(profile)
    above = profile > level
    if above.all():
        return []  # open all round: no corridor can be told
    start = int(np.argmin(above))  # a closed sector: runs do not wrap past it
    order = (start + np.arange(bins)) % bins
    out = []
    i = 0
    while i < bins:
        if not above[order[i]]:
            i += 1
            continue
        j = i
        while j + 1 < bins and above[order[j + 1]]:
            j += 1
        middle = start + (i + j) / 2.0 + 0.5  # in sectors, may exceed bins (wraps)
        direction = -math.pi + TWO_PI * (middle % bins) / bins
        out.append((direction, float(profile[order[i : j + 1]].max())))
        i = j + 1
    return out


def _gap(a: float, b: float) -> float:
    """The absolute angle between bearings ``a`` and ``b``."""
    return abs((a - b + math.pi) % TWO_PI - math.pi)


def _corridors(profile, clearance, anchors, degree, p) -> tuple[list[float], bool]:
    """``degree`` corridor directions, ``anchors`` (the drive's bearings, the arrival first)
    first; whether a fallback was needed."""
    need = degree - len(anchors)
    best = None
    # The highest level with the right number of openings: its wedges are the narrowest
    # about the corridors' axes; lower levels merge corridors round a corner.
    for level in sorted(p["levels"], reverse=True):
        found = _openings(profile, level * clearance)
        chosen = []
        for a in anchors:
            near = [o for o in found if _gap(o[0], a) <= p["match"]]
            pick = min(near, key=lambda o: _gap(o[0], a)) if near else None
            if pick is not None:
                found.remove(pick)
            chosen.append(a if pick is None else pick[0])
        miss = abs(len(found) - need)
        if best is None or miss < best[0]:
            best = (miss, chosen, found)
        if miss == 0:
            break
    assert best is not None  # levels is not empty (_check)
    miss, chosen, found = best
    others = sorted(found, key=lambda o: -o[1])[: max(need, 0)]
    directions = chosen[:degree] + [o[0] for o in others]
    while len(directions) < degree:  # a corridor unseen: the middle of the widest gap
        ring = sorted(d % TWO_PI for d in directions)
        gaps = [(ring[(i + 1) % len(ring)] - ring[i]) % TWO_PI or TWO_PI for i in range(len(ring))]
        i = int(np.argmax(gaps))
        directions.append(ring[i] + gaps[i] / 2.0)
    return directions, miss != 0


def _ccw_angles(directions) -> np.ndarray:
    """The counter-clockwise angles between consecutive ``directions``, starting at the
    first: they sum to ``2 pi``."""
    rel = np.sort((np.asarray(directions[1:]) - directions[0]) % TWO_PI)
    cuts = np.concatenate([[0.0], rel, [TWO_PI]])
    return np.diff(cuts)


def _drive_bearing(route: Route, span: np.ndarray, point, radius: float) -> float:
    """The bearing from ``point`` of the first sample of ``span`` (ordered outwards from
    the place, starting at the closest approach) ``radius`` farther from it than the
    first, or of the farthest if none is: a robot that passes a hall's vertex metres away
    still heads along the corridor."""
    rel = route.points[span] - point
    d = np.hypot(rel[:, 0], rel[:, 1])
    far = np.flatnonzero(d >= d[0] + radius)
    k = int(far[0]) if far.size else int(np.argmax(d))
    return math.atan2(rel[k, 1], rel[k, 0])


def junction_angles(
    recording: Recording,
    gvg: GvgMap,
    route: Route,
    clearances,
    explored: LogOddsGrid | None = None,
    **params,
) -> tuple[np.ndarray, dict]:
    """The junction angles of every time of ``route`` (flat, as ``MeasurementLog``),
    measured from ``recording``'s scans as the module docstring says; ``clearances``
    ``(K + 1,)`` the laser clearance of each visit (``z_v``), the scale of its openings;
    ``explored`` the grid the graph was made from, whose cells near the drive bound the
    free space (None: no bound). Returns the angles and a dict of counts: ``fallbacks``
    (times without the right number of openings) and ``order_mismatches`` (the departure
    corridor not at the route's offset)."""
    p = _check(params)
    clearances = np.asarray(clearances, dtype=np.float64)
    if clearances.shape != (len(route) + 1,) or not np.all(np.isfinite(clearances)):
        raise ValueError(
            f"clearances must be {len(route) + 1} finite numbers (one per visit), got shape"
            f" {clearances.shape}"
        )
    world = gvg.world
    positions = geometry(gvg)[0]
    visits = route.visits
    last = len(route.points) - 1
    parts, fallbacks, mismatches = [], 0, 0
    for i, v in enumerate(visits):
        degree = world.degree(v.vertex)
        if degree == 1:
            parts.append(np.array([TWO_PI]))
            continue
        point = positions[v.vertex]
        before = visits[i - 1].depart if i else 0
        after = visits[i + 1].arrive if i + 1 < len(visits) else last
        lo, hi = route.readings[before], route.readings[after]
        scans = _visit_scans(recording, lo, hi, point, p["near"], p["least"])
        profile = free_profile(recording, scans, point, p["bins"], p["reach"])
        if explored is not None:
            profile = _explored_cap(profile, point, explored)
        arrival = np.arange(v.arrive, before - 1, -1)
        anchors = [_drive_bearing(route, arrival, point, p["approach"])]
        u = (route.departures[i] - v.slot) % degree if i < len(route) else 0
        if u:
            departure = np.arange(v.depart, after + 1)
            anchors.append(_drive_bearing(route, departure, point, p["approach"]))
        # A floor on the scale: a place squeezed by clutter still has corridors.
        directions, fell = _corridors(profile, max(clearances[i], 0.1), anchors, degree, p)
        fallbacks += fell
        angles = _ccw_angles(directions)
        if u:
            at = float(np.sum(angles[:u]))
            if _gap(directions[0] + at, directions[1]) > 1e-9:
                mismatches += 1
        parts.append(angles)
    flat = np.concatenate(parts) if parts else np.zeros(0)
    return flat, {"fallbacks": fallbacks, "order_mismatches": mismatches}


# --------------------------------------------------------------------------------------
# Noise against the ground truth
# --------------------------------------------------------------------------------------


def true_revisits(log: MeasurementLog) -> list[tuple[int, int]]:
    """``(j, k)`` for every arrival at time ``k`` at a true place last visited at ``j``."""
    if log.true_vertices is None:
        raise ValueError("the log has no ground truth (true_vertices)")
    last: dict[int, int] = {}
    out = []
    for k, v in enumerate(log.true_vertices.tolist()):
        if v in last:
            out.append((last[v], k))
        last[v] = k
    return out


def _mixture_loglik(log_core: np.ndarray, log_wide: np.ndarray, w: float) -> float:
    """``sum log((1 - w) exp(log_core) + w exp(log_wide))``."""
    if w <= 0.0:
        return float(np.sum(log_core))
    return float(np.sum(np.logaddexp(math.log1p(-w) + log_core, math.log(w) + log_wide)))


def _fit(negloglik, starts) -> np.ndarray:
    """The best Nelder-Mead minimum of ``negloglik`` from ``starts``."""
    from scipy.optimize import minimize

    best = None
    for x0 in starts:
        res = minimize(
            negloglik,
            np.asarray(x0, float),
            method="Nelder-Mead",
            options={"xatol": 1e-6, "fatol": 1e-9, "maxiter": 4000},
        )
        if best is None or res.fun < best.fun:
            best = res
    assert best is not None  # starts is not empty
    return best.x


def _weight(z: float) -> float:
    """The outlier weight in ``[0, MAX_OUTLIER_WEIGHT]`` of an unbounded parameter."""
    return MAX_OUTLIER_WEIGHT / (1.0 + math.exp(-z))


def _drift_terms(residuals):
    r = np.array([x[0] for x in residuals])
    d = np.array([x[1][0, 0] for x in residuals])
    t = np.array([x[2] for x in residuals])
    return r, d, t


def _drift_logs(terms, st: float, sh: float):
    """Per revisit: the log-density of the residual under the model and under the wide
    component, and ``d2_o``."""
    r, d, t = terms
    a = st**2 * d + sh**2 * t[:, 0, 0]
    b = sh**2 * t[:, 0, 1]
    c = st**2 * d + sh**2 * t[:, 1, 1]
    det = a * c - b * b
    d2 = (c * r[:, 0] ** 2 - 2 * b * r[:, 0] * r[:, 1] + a * r[:, 1] ** 2) / det
    k2 = OUTLIER_SCALE**2
    core = -math.log(TWO_PI) - 0.5 * np.log(det) - 0.5 * d2
    wide = core - math.log(k2) + 0.5 * d2 - 0.5 * d2 / k2
    return core, wide, d2


def _junction_logs(q: np.ndarray, nu: np.ndarray, sd: float):
    from scipy.stats import chi2

    core = chi2.logpdf(q / sd**2, nu) - 2 * math.log(sd)
    s2 = (OUTLIER_SCALE * sd) ** 2
    wide = chi2.logpdf(q / s2, nu) - math.log(s2)
    return core, wide


def estimate_geometry(log: MeasurementLog) -> dict:
    """The noise of ``log``'s geometry inputs against its ground truth (see the
    module docstring). Returns a JSON-ready dict: ``odometry_drift`` ``[sigma_t,
    sigma_theta]`` and ``junction_sd`` (None without the input or without revisits to fit
    on), with the outlier weights, the number of revisits, the standard errors (from the
    curvature of the log-likelihood: revisits of different places share drift, so these are
    optimistic for the odometry) and, at the estimates, the share of true revisits with
    ``d2_o > 16`` and ``d2_J`` beyond the chi-square ``1 - 1e-4`` quantile of its degrees of
    freedom."""
    revisits = true_revisits(log)
    out: dict = {"odometry_drift": None, "junction_sd": None}
    if log.odometry is not None and log.distance is not None:
        moments = step_moments(log.odometry, log.distance)
        residuals = [
            odometry_residual(log.odometry, log.distance, moments, j, k) for j, k in revisits
        ]
        out["odometry"] = fit_drift(residuals)
        out["odometry_drift"] = out["odometry"]["drift"]
    if log.junction_angles is not None:
        out["junction"] = _fit_junction(log)
        out["junction_sd"] = out["junction"]["sd"]
    return out


def fit_drift(residuals) -> dict:
    """The drift ``[sigma_t, sigma_theta]`` of 8.10 that maximises the contaminated-normal
    likelihood of ``residuals`` (``revisits.odometry_residual``'s), with the outlier weight,
    standard errors and, at the estimate, the mean and median ``d2_o`` and the share beyond
    16; the values None with fewer than 3 residuals."""
    n = len(residuals)
    fit: dict[str, Any] = {
        "revisits": n,
        "drift": None,
        "outlier_weight": None,
        "se": None,
        "beyond_16": None,
        "mean_d2": None,
        "median_d2": None,
    }
    if n < 3:
        return fit
    terms = _drift_terms(residuals)

    def nll(x):
        st, sh, w = math.exp(x[0]), math.exp(x[1]), _weight(x[2])
        core, wide, _ = _drift_logs(terms, st, sh)
        return -_mixture_loglik(core, wide, w)

    # Start from the best points of a coarse grid (the likelihood has a second, poor
    # optimum with half the revisits taken as outliers).
    grid = [
        (math.log(st), math.log(sh), -3.0)
        for st in np.geomspace(1e-3, 1.0, 13)
        for sh in np.geomspace(1e-4, 1.0, 17)
    ]
    starts = sorted(grid, key=nll)[:3]
    x = _fit(nll, starts)
    st, sh, w = math.exp(x[0]), math.exp(x[1]), _weight(x[2])
    d2 = np.array([odometry_d2(res, (st, sh)) for res in residuals])
    fit.update(
        drift=[st, sh],
        outlier_weight=w,
        se=_standard_errors(nll, x, 2),
        beyond_16=float(np.mean(d2 > 16.0)),
        mean_d2=float(np.mean(d2)),
        median_d2=float(np.median(d2)),
    )
    return fit


def _standard_errors(nll, x, n: int) -> list[float | None]:
    """The sd of ``exp(x[i])``, ``i < n``, from the numerical Hessian of ``nll`` in ``x``
    (the log-parameters), the other parameters held; None where the curvature is not
    positive (a parameter the data do not determine)."""
    h = 1e-3
    x = np.asarray(x, dtype=np.float64)
    step = np.eye(len(x))[:n] * h
    hess = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            hess[i, j] = (
                nll(x + step[i] + step[j])
                - nll(x + step[i] - step[j])
                - nll(x - step[i] + step[j])
                + nll(x - step[i] - step[j])
            ) / (4 * h * h)
    try:
        cov = np.linalg.inv(hess)
    except np.linalg.LinAlgError:
        return [None] * n
    return [
        float(math.exp(x[i]) * math.sqrt(cov[i, i])) if cov[i, i] > 0 else None for i in range(n)
    ]


def _fit_junction(log: MeasurementLog) -> dict:
    from scipy.stats import chi2

    tv, ts, angles = log.true_vertices, log.true_slots, log.junction_angles
    if tv is None or ts is None or angles is None:
        raise ValueError("the log needs ground truth and junction angles")
    by_time = junction_angles_by_time(log)
    mean: dict[int, np.ndarray] = {}
    count: dict[int, int] = {}
    draws: list[float] = []
    dofs: list[int] = []
    for k, (v, a) in enumerate(zip(tv.tolist(), ts.tolist())):
        rotated = rotate_junction(by_time[k], a)
        if v in mean:
            if len(rotated) > 1:
                draws.append(junction_d2(rotated, mean[v], count[v], 1.0))
                dofs.append(len(rotated) - 1)
            mean[v] = mean[v] + (rotated - mean[v]) / (count[v] + 1)
            count[v] += 1
        else:
            mean[v], count[v] = rotated, 1
    q, nu = np.array(draws), np.array(dofs, dtype=np.float64)
    fit: dict[str, Any] = {
        "revisits": len(q),
        "sd": None,
        "outlier_weight": None,
        "se": None,
        "beyond_1e-4": None,
        "mean_d2_per_dof": None,
    }
    if len(q) < 3:
        return fit
    sd0 = math.sqrt(max(float(np.median(q / nu)), 1e-12))

    def nll(x):
        core, wide = _junction_logs(q, nu, math.exp(x[0]))
        return -_mixture_loglik(core, wide, _weight(x[1]))

    x = _fit(nll, [(math.log(sd0 * f), -3.0) for f in (0.7, 1.0, 1.5)])
    sd = math.exp(x[0])
    fit.update(
        sd=sd,
        outlier_weight=_weight(x[1]),
        se=_standard_errors(nll, x, 1)[0],
        **{"beyond_1e-4": float(np.mean(q / sd**2 > chi2.isf(1e-4, nu)))},
        mean_d2_per_dof=float(np.mean(q / sd**2 / nu)),
    )
    return fit


def graph_directions(gvg: GvgMap, x: int, look: float) -> np.ndarray:
    """The direction of each of vertex ``x``'s slots in the graph: the bearing from ``x`` to
    the point of the slot's polyline ``look`` metres along it (at most half-way). Not the
    first segment: the skeleton's polylines leave a vertex in pixel steps."""
    world = gvg.world
    positions, polylines = geometry(gvg)
    out = np.empty(world.degree(x))
    for s in range(len(out)):
        e = world.edge_id(x, s)
        x0, s0, _, _ = world.edges()[e]
        pts = polylines[e] if (x0, s0) == (x, s) else polylines[e][::-1]
        cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
        at = min(look, cum[-1] / 2.0)
        px = np.interp(at, cum, pts[:, 0])
        py = np.interp(at, cum, pts[:, 1])
        out[s] = math.atan2(py - positions[x][1], px - positions[x][0])
    return out


def junction_errors(log: MeasurementLog, gvg: GvgMap, look: float) -> np.ndarray:
    """The measured corridor directions against the graph's (``graph_directions``): per
    time the ``degree - 1`` directions relative to the arrival corridor (``psi`` of
    docs/model.md 8.11) less the graph's, wrapped to ``[-pi, pi)``, flat."""
    tv, ts, angles = log.true_vertices, log.true_slots, log.junction_angles
    if tv is None or ts is None or angles is None:
        raise ValueError("the log needs ground truth and junction angles")
    out = []
    for v, a, measured in zip(tv.tolist(), ts.tolist(), junction_angles_by_time(log)):
        d = np.roll(graph_directions(gvg, v, look), -a)
        diff = np.cumsum(measured)[:-1] - (d[1:] - d[0]) % TWO_PI
        out.append((diff + math.pi) % TWO_PI - math.pi)
    return np.concatenate(out) if out else np.zeros(0)


def geometry_summary(log: MeasurementLog, gvg: GvgMap, route: Route, counts: dict, params) -> dict:
    """``meta["geometry"]`` of a processed log: how the inputs were made, the estimates of
    ``estimate_geometry`` (``odometry_drift``, ``junction_sd`` at the top), how far the
    arrival moments were from the places' vertices and the measured corridor directions
    from the graph's (``junction_errors``: median and 90th percentile of the absolute
    error, its robust sd)."""
    positions = geometry(gvg)[0]
    arrive = np.array([v.arrive for v in route.visits])
    vertex = np.array([v.vertex for v in route.visits])
    offset = np.hypot(*(route.points[arrive] - positions[vertex]).T)
    errors = np.abs(junction_errors(log, gvg, params["approach"]))
    fit = estimate_geometry(log)
    return {
        "odometry_drift": fit["odometry_drift"],
        "junction_sd": fit["junction_sd"],
        "odometry": "raw odometry pose, calibrated (odometry_calibration), moved to the"
        " place's vertex, and its distance counter at"
        " the first closest approach to the place on arrival",
        "junction_angles": "laser free-space openings at the place, counter-clockwise from"
        " the corridor arrived by",
        "arrival_offset_median": float(np.median(offset)),
        "arrival_offset_p90": float(np.percentile(offset, 90)),
        "junction_vs_map": {
            "directions": int(errors.size),
            "median_abs": float(np.median(errors)) if errors.size else None,
            "p90_abs": float(np.percentile(errors, 90)) if errors.size else None,
            "robust_sd": float(1.4826 * np.median(errors)) if errors.size else None,
        },
        "junction_fallbacks": counts["fallbacks"],
        "junction_order_mismatches": counts["order_mismatches"],
        "junction_params": {k: (list(v) if isinstance(v, tuple) else v) for k, v in params.items()},
        "fit": {k: fit[k] for k in ("odometry", "junction") if k in fit},
    }
