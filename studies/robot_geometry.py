"""The geometry inputs of the real robot logs (docs/model.md 8.10, 8.11; issues 13, 14).

For each CARMEN log in LOGS (default ../shared/logs): ``topo_slam.robot.process_log`` into
OUT/NAME (no figure), then the estimates its meta records under ``geometry``: the odometry
calibration (``robot.odometry``), the drift ``(sigma_t, sigma_theta)`` and the junction sd
fitted on the true revisits, the shares of true revisits beyond the gates at those
estimates, and the laser's corridor directions against the Voronoi graph's. Prints the
three markdown tables of docs/robot-logs.md, "Odometry and junction shape".

With ``--engine``, also the engine (``topo_slam.robot.track.track_truth``) over each log
with the meta's tracker options, without and with the geometry terms at the meta's
estimates (the odometry, the junction shape, both, both with a layout radius of 1 m), and
with the uncalibrated odometry at the drift fitted on it, following the true map; the
table of docs/robot-logs.md, *The engine with the geometry terms* (about 2 minutes).

With ``--reference``, also a further table: the pure-Python reference (``tests/reference.py``,
which has the 8.10/8.11 terms the engine does not have yet) over each log with the meta's
tracker options and at most ``--cap`` leaves, without and with the geometry terms at the
meta's estimates, following the true map; each run stops after ``--budget`` seconds
(the reference is slow: a sanity check of the true map's increments, not a benchmark).
Run from the repository's root (it imports ``tests.reference``).

    python studies/robot_geometry.py [--logs DIR] [--out DIR] [--engine]
        [--reference [--cap N] [--budget S]]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

from topo_slam import logs, maps
from topo_slam.logs import true_hypothesis
from topo_slam.robot import process_log
from topo_slam.robot.geometry import arrival_odometry, estimate_geometry
from topo_slam.robot.pipeline import read_recording
from topo_slam.robot.route import match_route
from topo_slam.robot.track import track_truth
from topo_slam.simulation import junction_angles_at

NAMES = ("intel", "freiburg-079", "freiburg-101")


def _pm(value, se, digits: int) -> str:
    if se is None:
        return f"{value:.{digits}f}"
    return f"{value:.{digits}f} ± {se:.{digits}f}"


def reference_track(log, geometry: dict, cap: int, budget: float) -> dict:
    """The reference over ``log`` with ``meta.tracker``'s options, ``cap`` leaves at most
    and the geometry terms named in ``geometry`` (``odometry_drift``, ``junction_sd``):
    steps done, the first step without the true map, its final rank, peak leaves, why it
    stopped, seconds."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from tests.reference import LimitExceeded, Reference, TrackingLost

    tracker = log.meta["tracker"]
    kw = {
        k: tracker[k]
        for k in (
            "edge_noise",
            "vertex_noise",
            "gate",
            "posterior_threshold",
            "allow_self_loops",
            "outlier_rate",
            "outlier_scale",
        )
    }
    kw.update(max_hypotheses=cap, on_limit="keep_best", **geometry)
    odometry, junction = "odometry_drift" in geometry, "junction_sd" in geometry
    if odometry:
        kw.update(initial_odometry=log.odometry[0], initial_distance=float(log.distance[0]))
    if junction:
        kw.update(initial_junction_angles=junction_angles_at(log, 0))
    ref = Reference(log.initial_degree, log.initial_vertex_measurement, **kw)
    t0 = time.perf_counter()
    lost, rank, peak, stopped = None, 1, 1, None
    for k, (u, degree, z_e, z_v) in enumerate(log.steps(), start=1):
        inputs = {}
        if odometry:
            inputs.update(odometry=log.odometry[k], distance=float(log.distance[k]))
        if junction:
            inputs.update(junction_angles=junction_angles_at(log, k))
        try:
            ref.step(u, degree, z_e, z_v, **inputs)
        except (TrackingLost, LimitExceeded) as exc:
            stopped = f"step {k}: {type(exc).__name__}"
            break
        peak = max(peak, len(ref.leaves))
        key = true_hypothesis(log, k).key()
        rank = next((r for r, h in enumerate(ref.sorted_leaves(), 1) if h.key() == key), None)
        if rank is None and lost is None:
            lost = k
        if time.perf_counter() - t0 > budget:
            stopped = f"step {k}: time budget"
            break
    return {
        "steps": ref.k,
        "lost_at": lost,
        "rank": rank,
        "peak": peak,
        "stopped": stopped,
        "seconds": time.perf_counter() - t0,
    }


def uncalibrated(path: Path, summary: dict, log):
    """``log`` with the arrival odometry of the raw, uncalibrated odometry (as before
    ``robot.odometry``), and the drift fitted on it."""
    recording = read_recording(path)
    graph = maps.load_world(summary["files"]["world"])
    matched = match_route(graph, recording.trajectory())
    assert [v.vertex for v in matched.visits] == log.true_vertices.tolist()
    odometry, distance = arrival_odometry(recording, graph, matched)
    raw = dataclasses.replace(log, odometry=odometry, distance=distance)
    return raw, estimate_geometry(raw)["odometry_drift"]


def engine_rows(name: str, log, raw=None) -> list[str]:
    """The engine over ``log`` with its meta's tracker options, without and with the
    geometry terms at the meta's estimates, and, given ``raw`` (``uncalibrated``'s), with
    the uncalibrated odometry at its own fitted drift: one table row per variant."""
    tracker = {k: v for k, v in log.meta["tracker"].items() if k != "odometry_drift"}
    g = log.meta["geometry"]
    drift = {"odometry_drift": tuple(g["odometry_drift"])}
    shape = {"junction_sd": g["junction_sd"]}
    variants = [
        ("none", log, {}),
        ("odometry (meta)", log, drift),
        ("junction", log, shape),
        ("both", log, {**drift, **shape}),
        ("both, layout 1 m", log, {**drift, **shape, "layout_radius": 1.0}),
    ]
    if raw is not None:
        variants.append(("odometry uncalibrated", raw[0], {"odometry_drift": tuple(raw[1])}))
    rows = []
    for label, which, terms in variants:
        res = track_truth(which, **tracker, **terms)
        lost = "-" if res["lost_at"] is None else str(res["lost_at"])
        rank = "-" if res["rank"] is None else str(res["rank"])
        rows.append(
            f"| {name} | {label} | {res['steps']} of {len(log)} |"
            f" {'yes' if res['survived'] else 'no'} | {lost} | {rank} | {res['peak_leaves']} |"
            f" {res['pruned_limit']} | {res['seconds']:.1f} s |"
        )
        print(f"{name} {label}: {res}", file=sys.stderr)
    return rows


def _table(header: str, rows: list[str]) -> None:
    """A markdown table: ``header``, its rule, ``rows``; a blank line before it."""
    print()
    print(header)
    print("|---" * (header.count("|") - 1) + "|")
    print("\n".join(rows))


def main(argv=None) -> int:
    here = Path(__file__).resolve().parents[1]
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--logs", type=Path, default=here.parent / "shared" / "logs")
    ap.add_argument("--out", type=Path, default=Path("robot-geometry-out"))
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("--engine", action="store_true")
    ap.add_argument("--reference", action="store_true")
    ap.add_argument("--cap", type=int, default=2000)
    ap.add_argument("--budget", type=float, default=120.0)
    args = ap.parse_args(argv)

    fits, checks, engine, tracks, calibrations = [], [], [], [], []
    for name in NAMES:
        path = args.logs / f"{name}-corrected.log.gz"
        summary = process_log(path, args.out / name, progress=not args.no_progress, figure=False)
        g = summary["geometry"]
        o, j = g["fit"]["odometry"], g["fit"]["junction"]
        (st, sh), (se_t, se_h) = o["drift"], o["se"]
        fits.append(
            f"| {name} | {o['revisits']} | {_pm(st, se_t, 3)} | {_pm(sh, se_h, 3)} |"
            f" {o['outlier_weight']:.2f} | {o['median_d2']:.2f} | {o['beyond_16']:.1%} |"
            f" {j['revisits']} | {_pm(j['sd'], j['se'], 3)} | {j['outlier_weight']:.2f} |"
            f" {j['mean_d2_per_dof']:.2f} | {j['beyond_1e-4']:.1%} |"
        )
        c = g["odometry_calibration"]
        calibrations.append(
            f"| {name} | {c['heading_per_m']:.4f} | {c['turn_scale']:+.4f} |"
            f" {c['distance_scale']:.4f} | {c['windows_kept']} of {c['windows']} |"
            f" {c['slips']} of {c['intervals']} | {c['faults']} |"
            f" {c['repaired_m']:.1f} of {c['driven_m']:.0f} |"
        )
        vs = g["junction_vs_map"]
        expected = 0.674 * math.sqrt(2) * j["sd"]
        checks.append(
            f"| {name} | {summary['route']['steps'] + 1} | {vs['directions']} |"
            f" {vs['median_abs']:.2f} | {vs['p90_abs']:.2f} | {expected:.2f} |"
            f" {vs['median_abs'] / expected:.2f} | {g['junction_fallbacks']} |"
            f" {g['junction_order_mismatches']} | {g['arrival_offset_median']:.2f} |"
            f" {summary['seconds']['total']:.0f} s |"
        )
        if not (args.engine or args.reference):
            continue
        log = logs.read_log(summary["files"]["log"])
        if args.engine:
            engine += engine_rows(name, log, uncalibrated(path, summary, log))
        if not args.reference:
            continue
        drift = {"odometry_drift": tuple(g["odometry_drift"])}
        shape = {"junction_sd": g["junction_sd"]}
        for label, terms in (
            ("none", {}),
            ("odometry", drift),
            ("junction", shape),
            ("both", {**drift, **shape}),
        ):
            res = reference_track(log, terms, args.cap, args.budget)
            lost = "-" if res["lost_at"] is None else str(res["lost_at"])
            rank = "-" if res["rank"] is None else str(res["rank"])
            tracks.append(
                f"| {name} | {label} | {res['steps']} of {len(log)} | {lost} | {rank} |"
                f" {res['peak']} | {res['stopped'] or '-'} | {res['seconds']:.0f} s |"
            )
            print(f"{name} {label}: {res}", file=sys.stderr)
    _table(
        "| log | heading bias (rad/m) | turn scale | distance scale | windows kept |"
        " slips (intervals) | faults (windows) | repaired (m of m driven) |",
        calibrations,
    )
    _table(
        "| log | odometry revisits | sigma_t (m/sqrt(m)) | sigma_theta (rad/sqrt(m)) |"
        " outlier weight | median d2_o | d2_o > 16 | junction revisits | sigma_J (rad) |"
        " outlier weight | mean d2_J / dof | d2_J > chi2 1e-4 |",
        fits,
    )
    _table(
        "| log | times | directions | median error vs graph (rad) | 90th percentile |"
        " expected median, 0.674 sqrt(2) sigma_J | ratio | fallbacks | order mismatches |"
        " arrival offset median (m) | time |",
        checks,
    )
    if engine:
        _table(
            "| log | geometry terms | steps tracked | truth a leaf at the end |"
            " truth lost at step | final rank | peak leaves | cut by the limit | time |",
            engine,
        )
    if tracks:
        _table(
            "| log | geometry terms | steps | truth lost at step | final rank | peak leaves |"
            " stopped | time |",
            tracks,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
