"""Voronoi graphs of real buildings, and random walks through them with realistic noise.

For each map (default: intel and willow-full from ``../shared/maps``, or
``$TOPO_SLAM_MAPS``): extract the GVG (``topo_slam.gvg``), print its size (vertices,
edges, independent loops E - V + 1, degree histogram, parallel edges, self-loops,
extraction time), then run random walks (policy ``no_reversal``) over several seeds and
track each with the engine, printing per seed: peak leaves, wall time of the tracking,
whether the true map/state is the most probable leaf at the end (and the truth's rank),
the first step at which the truth was no longer a leaf, and the step at which tracking was
lost (``TrackingLost``) if it was.

Noise: edge length sd = ``--edge-frac`` (default 3 %) of the map's mean edge length,
clearance sd = ``--vertex-sd`` (default 0.03 m); the tracker uses the same variances, the
paper's gate 16 and posterior threshold 1e-6.

    python studies/gvg_walks.py                 # 5 seeds x 300 steps on intel, willow-full
    python studies/gvg_walks.py --seeds 10 --steps 500 --maps intel
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

import topo_slam
from topo_slam import simulation
from topo_slam.gvg import DEFAULTS, build_gvg


def maps_dir() -> Path:
    env = os.environ.get("TOPO_SLAM_MAPS")
    if env:
        return Path(env)
    return Path(__file__).resolve().parent.parent.parent / "shared" / "maps"


def run_walk(world, seed, steps, edge_sd, vertex_sd, gate, threshold):
    rng = np.random.default_rng(seed)
    walk = simulation.random_walk(
        world, steps, rng, edge_sd=edge_sd, vertex_sd=vertex_sd, policy="no_reversal"
    )
    slam = topo_slam.TopoSlam(
        walk.initial_degree,
        walk.initial_vertex_measurement,
        edge_noise=edge_sd**2,
        vertex_noise=vertex_sd**2,
        gate=gate,
        posterior_threshold=threshold,
    )
    peak = 1
    lost_at = None
    truth_dropped_at = None
    elapsed = 0.0
    for k, (u, degree, z_e, z_v) in enumerate(walk.steps(), start=1):
        t0 = time.perf_counter()
        try:
            report = slam.step(u, degree, z_e, z_v)
        except topo_slam.TrackingLost:
            elapsed += time.perf_counter() - t0
            lost_at = k
            break
        elapsed += time.perf_counter() - t0
        peak = max(peak, report.leaves)
        if truth_dropped_at is None:
            key = simulation.true_hypothesis(world, walk, k).key()
            if all(h.key() != key for h in slam.hypotheses()):
                truth_dropped_at = k
    result = {
        "seed": seed,
        "peak_leaves": peak,
        "seconds": elapsed,
        "lost_at": lost_at,
        "truth_dropped_at": truth_dropped_at,
        "best_is_truth": False,
        "truth_rank": None,
        "final_leaves": None,
        "visited": len(set(walk.true_vertices.tolist())),
    }
    if lost_at is None:
        key = simulation.true_hypothesis(world, walk).key()
        leaves = slam.hypotheses()
        result["final_leaves"] = len(leaves)
        result["best_is_truth"] = slam.best().key() == key
        for rank, h in enumerate(leaves, start=1):
            if h.key() == key:
                result["truth_rank"] = rank
                break
    return result


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--maps", nargs="+", default=["intel", "willow-full"])
    ap.add_argument("--maps-dir", type=Path, default=None)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--edge-frac", type=float, default=0.03)
    ap.add_argument("--vertex-sd", type=float, default=0.03)
    ap.add_argument("--gate", type=float, default=16.0)
    ap.add_argument("--threshold", type=float, default=1e-6)
    ap.add_argument("--robot-radius", type=float, default=DEFAULTS["robot_radius"])
    ap.add_argument("--min-spur", type=float, default=DEFAULTS["min_spur"])
    ap.add_argument("--speck-area", type=float, default=DEFAULTS["speck_area"])
    args = ap.parse_args(argv)
    folder = args.maps_dir or maps_dir()
    if not folder.is_dir():
        print(f"maps folder {folder} not found (set TOPO_SLAM_MAPS)", file=sys.stderr)
        return 1
    print(
        f"extraction: robot_radius {args.robot_radius} m, min_spur {args.min_spur} m,"
        f" speck_area {args.speck_area} m^2"
    )
    print(
        f"walks: {args.seeds} seeds x {args.steps} steps, policy no_reversal; noise sd: edge"
        f" {100 * args.edge_frac:g} % of the mean edge length, clearance {args.vertex_sd} m;"
        f" gate {args.gate:g}, threshold {args.threshold:g}"
    )
    for name in args.maps:
        t0 = time.perf_counter()
        gvg = build_gvg(
            folder / f"{name}.yaml",
            robot_radius=args.robot_radius,
            min_spur=args.min_spur,
            speck_area=args.speck_area,
        )
        t_extract = time.perf_counter() - t0
        st = gvg.stats()
        world = gvg.world
        print()
        print(
            f"== {name}: {st['vertices']} vertices, {st['edges']} edges, {st['loops']} loops,"
            f" degrees {st['degrees']}, {st['parallel_edges']} parallel edges,"
            f" {st['self_loops']} self-loops, planar {st['planar']},"
            f" repaired orders {len(gvg.repaired)}; extraction {t_extract:.2f} s"
            f" (load + clean + skeleton + graph)"
        )
        print(
            f"   edge length mean {st['mean_length']:.2f} m (min"
            f" {world.edge_features.min():.2f}, max {world.edge_features.max():.2f}),"
            f" clearance mean {st['mean_clearance']:.2f} m"
        )
        edge_sd = args.edge_frac * st["mean_length"]
        print(f"   edge sd {edge_sd:.3f} m, clearance sd {args.vertex_sd} m")
        print(
            f"   {'seed':>4} {'peak':>6} {'final':>6} {'time s':>7} {'best=truth':>10}"
            f" {'rank':>5} {'dropped@':>8} {'lost@':>6} {'visited':>7}"
        )
        for seed in range(args.seeds):
            r = run_walk(
                world, seed, args.steps, edge_sd, args.vertex_sd, args.gate, args.threshold
            )
            print(
                f"   {r['seed']:>4} {r['peak_leaves']:>6} {r['final_leaves'] or '-':>6}"
                f" {r['seconds']:>7.3f} {str(r['best_is_truth']):>10}"
                f" {r['truth_rank'] or '-':>5} {r['truth_dropped_at'] or '-':>8}"
                f" {r['lost_at'] or '-':>6} {r['visited']:>7}"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
