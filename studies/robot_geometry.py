"""The geometry inputs of the real robot logs (docs/model.md 8.10, 8.11; issues 13, 14).

For each CARMEN log in LOGS (default ../shared/logs): ``topo_slam.robot.process_log`` into
OUT/NAME (no figure), then the estimates its meta records under ``geometry``: the drift
``(sigma_t, sigma_theta)`` and the junction sd fitted on the true revisits, the shares of
true revisits beyond the gates at those estimates, and the laser's corridor directions
against the Voronoi graph's. Prints the two markdown tables of docs/robot-logs.md,
"Odometry and junction shape".

    python studies/robot_geometry.py [--logs DIR] [--out DIR]
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from topo_slam.robot import process_log

NAMES = ("intel", "freiburg-079", "freiburg-101")


def _pm(value, se, digits: int) -> str:
    if se is None:
        return f"{value:.{digits}f}"
    return f"{value:.{digits}f} ± {se:.{digits}f}"


def main(argv=None) -> int:
    here = Path(__file__).resolve().parents[1]
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--logs", type=Path, default=here.parent / "shared" / "logs")
    ap.add_argument("--out", type=Path, default=Path("robot-geometry-out"))
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)

    fits, checks = [], []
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
        vs = g["junction_vs_map"]
        expected = 0.674 * math.sqrt(2) * j["sd"]
        checks.append(
            f"| {name} | {summary['route']['steps'] + 1} | {vs['directions']} |"
            f" {vs['median_abs']:.2f} | {vs['p90_abs']:.2f} | {expected:.2f} |"
            f" {vs['median_abs'] / expected:.2f} | {g['junction_fallbacks']} |"
            f" {g['junction_order_mismatches']} | {g['arrival_offset_median']:.2f} |"
            f" {summary['seconds']['total']:.0f} s |"
        )
    print(
        "| log | odometry revisits | sigma_t (m/sqrt(m)) | sigma_theta (rad/sqrt(m)) |"
        " outlier weight | median d2_o | d2_o > 16 | junction revisits | sigma_J (rad) |"
        " outlier weight | mean d2_J / dof | d2_J > chi2 1e-4 |"
    )
    print("|---" * 12 + "|")
    print("\n".join(fits))
    print()
    print(
        "| log | times | directions | median error vs graph (rad) | 90th percentile |"
        " expected median, 0.674 sqrt(2) sigma_J | ratio | fallbacks | order mismatches |"
        " arrival offset median (m) | time |"
    )
    print("|---" * 11 + "|")
    print("\n".join(checks))
    return 0


if __name__ == "__main__":
    sys.exit(main())
