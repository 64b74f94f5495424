"""``topo-slam demo``: map the embedded office floor from a simulated random walk.

Tracks the walk step by step, prints the hypothesis count over time and the most probable
map, and says whether that map is the true one (exact comparison of map and state).
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

import numpy as np

import topo_slam
from topo_slam import argtypes
from topo_slam.cli.common import (
    PROG,
    add_tracker_flags,
    add_walk_flags,
    command_parser,
    describe_options,
    tracker_options,
)
from topo_slam.experiments.runner import find_truth, track
from topo_slam.io.files import one_line
from topo_slam.simulation import default_world, random_walk, true_hypothesis

__all__ = ["DEMO_DEFAULTS", "add_parser", "run"]

DEMO_DEFAULTS: dict[str, Any] = {
    "steps": 200,
    "seed": 0,
    "edge_sd": 0.1,
    "vertex_sd": 0.1,
    "policy": "no_reversal",
    "every": 20,
}

# The hypothesis-count table: (header, width) per column, one row per report interval.
_COLUMNS = (
    ("step", 6),
    ("leaves", 7),
    ("created", 8),
    ("-degree", 8),
    ("-gate", 7),
    ("-planar", 8),
    ("-post", 7),
    ("P(truth)", 10),
    ("rank", 6),
)


def _table_line(values) -> str:
    return " ".join(str(v).rjust(width) for v, (_, width) in zip(values, _COLUMNS))


def _fmt_vec(v) -> str:
    """A measurement vector: a bare number in one dimension, else ``[a, b, ...]``."""
    v = np.asarray(v, dtype=np.float64).ravel()
    if v.size == 1:
        return f"{v[0]:.3f}"
    return "[" + ", ".join(f"{x:.3f}" for x in v) + "]"


def _fmt_slot(twin) -> str:
    return "-" if twin is None else f"{twin[0]}.{twin[1]}"


def _print_map(best, leaves: int, out) -> None:
    """The most probable map: sizes, then per vertex and per edge, then its posterior."""
    print(
        f"most probable map: {best.num_vertices} vertices, {best.num_edges} edges, robot at"
        f" vertex {best.vertex} (arrived by slot {best.arrival_edge}); leaves: {leaves}",
        file=out,
    )
    print(
        "  vertices (rotation: twin vertex.slot per slot counter-clockwise, - = unexplored)",
        file=out,
    )
    print(f"  {'v':>3} {'deg':>3} {'clearance':>9} {'n':>4}  rotation", file=out)
    for x, row in enumerate(best.slots):
        rotation = "  ".join(f"{s}:{_fmt_slot(twin)}" for s, twin in enumerate(row))
        print(
            f"  {x:>3} {best.degrees[x]:>3} {_fmt_vec(best.vertex_means[x]):>9}"
            f" {best.vertex_counts[x]:>4}  {rotation}",
            file=out,
        )
    print("  edges (x.s -- w.t: first departed by slot s of x)", file=out)
    print(f"  {'e':>3}  {'ends':<12} {'length':>8} {'n':>4}", file=out)
    for e, (x, s, w, t) in enumerate(best.edges):
        ends = f"{x}.{s} -- {w}.{t}"
        print(
            f"  {e:>3}  {ends:<12} {_fmt_vec(best.edge_means[e]):>8} {best.edge_counts[e]:>4}",
            file=out,
        )
    print(
        f"posterior of the most probable map: {best.posterior:.6g} (log {best.log_posterior:.6g})",
        file=out,
    )


def add_parser(subparsers) -> argparse.ArgumentParser:
    d = DEMO_DEFAULTS
    p = command_parser(
        subparsers,
        "demo",
        help="map the embedded office floor from a simulated random walk",
        description=(
            "Simulate a random walk through the embedded office floor (14 places, 15"
            " corridors; lengths 2/4/6 m and clearances 1.0/1.5 m, so many places look"
            " alike), track it step by step, print the hypothesis count over time and the"
            " most probable map, and say whether that map is the true one (exact"
            " comparison of map and robot state)."
        ),
    )
    add_walk_flags(
        p,
        steps=d["steps"],
        min_steps=1,
        policy=d["policy"],
        edge_sd=d["edge_sd"],
        vertex_sd=d["vertex_sd"],
        sd_help="noise sd of the {} (m); the tracker uses sd^2",
    )
    p.add_argument(
        "--seed",
        type=argtypes.int_at_least(0),
        default=d["seed"],
        help="seed of numpy.random.default_rng for the walk and its noise",
    )
    p.add_argument(
        "--every",
        type=argtypes.int_at_least(1),
        default=d["every"],
        metavar="K",
        help="print a table row every K steps",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    add_tracker_flags(p)
    p.set_defaults(run=run)
    return p


def run(args: argparse.Namespace) -> int:
    """Run ``topo-slam demo``; returns the exit code (0 ok, 1 tracking stopped)."""
    out = sys.stdout
    world = default_world()
    rng = np.random.default_rng(args.seed)
    walk = random_walk(
        world,
        args.steps,
        rng,
        edge_sd=args.edge_sd,
        vertex_sd=args.vertex_sd,
        policy=args.policy,
    )
    options = tracker_options(args)
    slam = topo_slam.TopoSlam(
        walk.initial_degree,
        walk.initial_vertex_measurement,
        edge_noise=args.edge_sd**2,
        vertex_noise=args.vertex_sd**2,
        **options,
    )

    print(
        f"world: default office floor, {world.num_vertices} vertices, {world.num_edges} edges",
        file=out,
    )
    print(
        f"walk: {args.steps} steps, policy {args.policy}, seed {args.seed}, "
        f"noise sd: edge {args.edge_sd:g} m, vertex {args.vertex_sd:g} m",
        file=out,
    )
    print(
        f"tracker: edge_noise {args.edge_sd**2:g}, vertex_noise {args.vertex_sd**2:g}, "
        + describe_options(options),
        file=out,
    )
    print(file=out)

    totals: dict[str, int] = {}

    def observe(k, report, _dt, write):
        if k == 1:
            write(
                "hypotheses over time (created and pruned: totals since the previous"
                " row;\n  P(truth) and rank: the true map and state among the leaves)"
            )
            write(" ".join(name.rjust(width) for name, width in _COLUMNS))
            write(" ".join("-" * width for _, width in _COLUMNS))
        counts = {
            "created": report.created,
            "degree": report.pruned_degree,
            "gate": report.pruned_gate,
            "planar": report.pruned_planarity,
            "posterior": report.pruned_posterior,
        }
        for name, n in counts.items():
            totals[name] = totals.get(name, 0) + n
        if k % args.every == 0 or k == args.steps:
            rank, truth, _ = find_truth(slam, true_hypothesis(world, walk, k).key())
            row = [k, report.leaves, *(totals[name] for name in counts)]
            row += ["lost", "-"] if truth is None else [f"{truth.posterior:.4g}", rank]
            write(_table_line(row))
            totals.clear()

    tracked = track(
        slam,
        walk.steps(),
        total=args.steps,
        observe=observe,
        stop_on=(topo_slam.TrackingLost, topo_slam.HypothesisLimitExceeded),
        quiet_limit=True,
        progress=not args.no_progress,
    )
    if tracked.stopped is not None:
        hint = (
            "no hypothesis survived; try a larger --gate (or --gate none) or a smaller --threshold"
            if isinstance(tracked.stopped, topo_slam.TrackingLost)
            else "try a larger --max-hypotheses or --on-limit keep_best"
        )
        print(f"{PROG} demo: {one_line(tracked.stopped)}\n{PROG} demo: {hint}", file=sys.stderr)
        return 1

    best = slam.best()
    print(file=out)
    _print_map(best, len(slam), out)
    rank, _, _ = find_truth(slam, true_hypothesis(world, walk).key())
    if rank == 1:
        print(
            "verdict: the most probable map IS the true map (map and state match exactly)", file=out
        )
    else:
        where = "lost: not among the leaves" if rank == 0 else f"rank {rank}"
        print(f"verdict: the most probable map is NOT the true map (truth {where})", file=out)
    return 0
