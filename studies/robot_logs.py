"""The real robot logs (issue 14): log -> grid -> GVG -> route -> measurement log -> tracker.

For each CARMEN log in LOGS (default ../shared/logs): ``topo_slam.robot.process_log`` into
OUT/NAME, then the tracker over the measurement log with the paper's settings, with loose
options, and with the options the log's meta recommends (the outlier mixture on),
following the true map step by step (``topo_slam.robot.track.track_truth``). Prints two
markdown tables (the route and noise figures; the tracking) as docs/robot-logs.md shows
them. With ``--calibration``, instead: each odometry calibration parameter changed on its
own (``CALIBRATION_VARIANTS``), the pipeline rerun and the meta's options tracked, one
table of the truth's fate (docs/robot-logs.md, *How firm it is*). With ``--frames``: each
log moved as a whole (poses and odometry, ``FRAMES``) before the pipeline, the same table
(docs/robot-logs.md, *Limits*: the grid's cells are aligned with the map frame).

    python studies/robot_logs.py [--logs DIR] [--out DIR] [--calibration | --frames]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from pathlib import Path

import numpy as np

from topo_slam import logs
from topo_slam.robot import pipeline, process_log
from topo_slam.robot.recording import compose
from topo_slam.robot.track import PAPER_OPTIONS, track_truth

NAMES = ("intel", "freiburg-079", "freiburg-101")

# Each a change of robot.odometry.CALIBRATION_DEFAULTS, with its label in the table.
CALIBRATION_VARIANTS = {
    "defaults (`window` 5 m, `slip` 6, `finest` 0.5 m)": {},
    "`slip` 5": {"slip": 5.0},
    "`slip` 7": {"slip": 7.0},
    "`window` 3 m": {"window": 3.0},
    "`window` 10 m": {"window": 10.0},
    "`finest` 1 m": {"finest": 1.0},
    "`finest` 0.25 m": {"finest": 0.25},
    "`finest` None (5 m only, as before)": {"finest": None},
    "no repairs (`slip` None)": {"slip": None},
}

# Rigid motions (x, y, theta) of a whole log, the map frame's choice.
FRAMES = {
    "as recorded": (0.0, 0.0, 0.0),
    "shifted 1 cm": (0.01, 0.0, 0.0),
    "rotated 5 degrees": (0.0, 0.0, math.radians(5)),
    "rotated 30 degrees": (0.0, 0.0, math.radians(30)),
    "rotated 90 degrees": (0.0, 0.0, math.radians(90)),
}


def _rms_noise(meta: dict) -> dict:
    """The noise recommended before the mixture was fitted: the innovations' root mean
    square, and the share of revisits beyond 4 robust sd as the outlier rate."""
    noise = meta["noise"]
    kinds = [noise[k] for k in ("edge", "vertex")]
    revisits = sum(n["revisits"] for n in kinds)
    rate = sum(n["revisits"] * (n["outlier_rate"] or 0.0) for n in kinds) / max(revisits, 1)
    return {
        "edge_noise": noise["edge"]["sd"] ** 2,
        "vertex_noise": noise["vertex"]["sd"] ** 2,
        "outlier_rate": round(min(max(rate, 0.01), 0.2), 4),
    }


def configs(meta: dict) -> dict:
    loops = {"allow_self_loops": meta["tracker"]["allow_self_loops"]}
    # The meta's recommendation less the odometry term (docs/robot-logs.md, the geometry).
    robust = {k: v for k, v in meta["tracker"].items() if k != "odometry_drift"}
    return {
        "paper": {**PAPER_OPTIONS, **loops},
        "loose": {"gate": 25.0, "posterior_threshold": 1e-9, "max_hypotheses": 20000, **loops},
        "loose + revival": {
            "gate": 25.0,
            "posterior_threshold": 1e-9,
            "max_hypotheses": 20000,
            "revival": 256,
            **loops,
        },
        # Loose with the outlier mixture (docs/model.md 8.12) fitted to the revisits.
        "robust": robust,
        # The meta's recommendation: robust with the odometry drift term (8.10) at the
        # drift fitted on the log's calibrated odometry.
        "robust + odometry (meta)": dict(meta["tracker"]),
        # The same with the noise of the root mean square (the recommendation before
        # measure.fit_mixture).
        "robust + odometry, RMS noise": {**meta["tracker"], **_rms_noise(meta)},
    }


def main(argv=None) -> int:
    here = Path(__file__).resolve().parents[1]
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--logs", type=Path, default=here.parent / "shared" / "logs")
    ap.add_argument("--out", type=Path, default=Path("robot-logs-out"))
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("--calibration", action="store_true", help="the calibration variants")
    ap.add_argument("--frames", action="store_true", help="the logs moved as a whole")
    args = ap.parse_args(argv)
    if args.calibration:
        return variants(args, {k: {"odometry": v} for k, v in CALIBRATION_VARIANTS.items()})
    if args.frames:
        return variants(args, {k: {"frame": v} for k, v in FRAMES.items()})

    routes, tracks = [], []
    for name in NAMES:
        path = args.logs / f"{name}-corrected.log.gz"
        summary = process_log(path, args.out / name, progress=not args.no_progress)
        log = logs.read_log(summary["files"]["log"])
        st, ne, nv = summary["route"], summary["noise"]["edge"], summary["noise"]["vertex"]
        routes.append(
            f"| {name} | {summary['scans']} | {summary['distance_m']:.0f} |"
            f" {summary['gvg']['vertices']} | {st['places']} | {st['steps']} |"
            f" {st['revisits']} | {st['excursions']} |"
            f" {ne['sd']:.2f} / {ne['robust_sd']:.2f} / {ne['mixture_sd']:.2f} |"
            f" {ne['outlier_rate']:.0%} / {ne['mixture_weight']:.2f} | {ne['short_readings']} |"
            f" {nv['sd']:.3f} / {nv['robust_sd']:.3f} / {nv['mixture_sd']:.3f} |"
            f" {nv['outlier_rate']:.0%} / {nv['mixture_weight']:.2f} | {nv['bias_vs_map']:+.2f} |"
            f" {summary['seconds']['total']:.0f} s |"
        )
        for label, opts in configs(log.meta).items():
            res = track_truth(log, progress=not args.no_progress, **opts)
            lost = "-" if res["lost_at"] is None else str(res["lost_at"])
            rank = "-" if res["rank"] is None else str(res["rank"])
            tracks.append(
                f"| {name} | {label} | {res['steps']} of {len(log)} |"
                f" {'yes' if res['survived'] else 'no'} | {lost} | {rank} |"
                f" {res['peak_leaves']} | {res['seconds']:.1f} s |"
            )
            print(f"{name} {label}: {res}", file=sys.stderr)
    print(
        "| log | scans | driven (m) | GVG places | places visited | steps | revisits |"
        " excursions | z_e sd / robust / mixture (m) | z_e outliers / mixture weight |"
        " z_e short | z_v sd / robust / mixture (m) | z_v outliers / mixture weight |"
        " z_v bias (m) | time |"
    )
    print("|---" * 15 + "|")
    print("\n".join(routes))
    print()
    print(
        "| log | options | steps tracked | truth a leaf at the end | truth lost at step |"
        " final rank | peak leaves | time |"
    )
    print("|---" * 8 + "|")
    print("\n".join(tracks))
    return 0


def _fate(res: dict) -> str:
    return f"rank {res['rank']}" if res["survived"] else f"lost at {res['lost_at']}"


def _moved(frame):
    """``pipeline.read_recording`` with every pose and odometry reading moved by ``frame``."""
    read = pipeline.read_recording

    def reader(path, **options):
        rec = read(path, **options)
        t = np.asarray(frame, dtype=np.float64)
        moved = {"poses": compose(t, rec.poses), "odometry": compose(t, rec.odometry)}
        return dataclasses.replace(rec, **moved)

    return reader


def variants(args, changes: dict) -> int:
    """Per variant (``odometry``: calibration parameters; ``frame``: the log moved) and
    log, the rank at the end or the step the truth was lost at, and the meta's fitted
    ``sigma_theta``, as one table; for a frame also the fate with the root-mean-square
    noise."""
    rows = []
    read = pipeline.read_recording
    for i, (label, change) in enumerate(changes.items()):
        cells = []
        for name in NAMES:
            path = args.logs / f"{name}-corrected.log.gz"
            out = args.out / "variants" / f"{i}" / name
            if "frame" in change:
                pipeline.read_recording = _moved(change["frame"])
            try:
                summary = process_log(
                    path, out, progress=not args.no_progress, odometry=change.get("odometry")
                )
            finally:
                pipeline.read_recording = read
            log = logs.read_log(summary["files"]["log"])
            res = track_truth(log, **log.meta["tracker"])
            drift = log.meta["tracker"].get("odometry_drift")
            cell = f"{_fate(res)} ({drift[1]:.3f})" if drift else f"{_fate(res)} (no drift)"
            if "frame" in change:  # and with the root-mean-square noise
                rms = track_truth(log, **{**log.meta["tracker"], **_rms_noise(log.meta)})
                cell += f"; RMS noise: {_fate(rms)}"
            cells.append(cell)
            print(f"{label} {name}: {res}", file=sys.stderr)
        rows.append(f"| {label} | " + " | ".join(cells) + " |")
    print("| change | " + " | ".join(NAMES) + " |")
    print("|---" * (len(NAMES) + 1) + "|")
    print("\n".join(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
