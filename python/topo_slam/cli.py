"""The ``topo-slam`` command line.

Each subcommand is one function that adds its parser (registered with ``@subcommand``) and
one function that runs it, taking the parsed arguments and returning the exit code. New
subcommands only need a new pair; ``main`` picks them up from the registry.

``topo-slam demo`` maps the embedded office floor (``simulation.default_world()``) from a
simulated random walk and says whether the most probable map is the true one. The model
itself lives in the engine and in ``topo_slam.simulation``; this module only wires them
together and prints.
"""

from __future__ import annotations

import argparse
import sys
from typing import Callable

import numpy as np

import topo_slam
from topo_slam import argtypes, experiments, logs, maps, simulation

__all__ = ["main"]

PROG = "topo-slam"

# name -> function adding the subcommand's parser to the subparsers action. The parser
# must set ``run`` (args -> exit code) with ``set_defaults``.
_SUBCOMMANDS: dict[str, Callable[[argparse._SubParsersAction], None]] = {}


def subcommand(name: str):
    """Register ``fn(subparsers)`` as the parser builder of subcommand ``name``."""

    def register(fn):
        if name in _SUBCOMMANDS:
            raise ValueError(f"subcommand {name!r} registered twice")
        _SUBCOMMANDS[name] = fn
        return fn

    return register


# --------------------------------------------------------------------------------------
# Argument types (a bad value makes argparse exit with code 2)
# --------------------------------------------------------------------------------------


# --------------------------------------------------------------------------------------
# Formatting helpers
# --------------------------------------------------------------------------------------


def _fmt_vec(v) -> str:
    """A measurement vector: a bare number in one dimension, else ``[a, b, ...]``."""
    v = np.asarray(v, dtype=np.float64).ravel()
    if v.size == 1:
        return f"{v[0]:.3f}"
    return "[" + ", ".join(f"{x:.3f}" for x in v) + "]"


def _fmt_gate(gate: float | None) -> str:
    return "none" if gate is None else f"{gate:g}"


def _fmt_planarity(planarity: bool | None) -> str:
    """The planarity option, if this engine has one."""
    return "" if planarity is None else f", planarity test {'on' if planarity else 'off'}"


def _fmt_slot(twin) -> str:
    return "-" if twin is None else f"{twin[0]}.{twin[1]}"


def _truth_in(slam: topo_slam.TopoSlam, key) -> tuple[int, topo_slam.Hypothesis] | None:
    """``(rank, leaf)`` of the leaf whose key is ``key`` (rank 1 = most probable)."""
    for rank, h in enumerate(slam.hypotheses(), start=1):
        if h.key() == key:
            return rank, h
    return None


class _Table:
    """The hypothesis-count table: fixed-width columns, one row per report interval."""

    def __init__(self, with_planarity: bool):
        cols = [("step", 6), ("leaves", 7), ("created", 8), ("-degree", 8), ("-gate", 7)]
        if with_planarity:
            cols.append(("-planar", 8))
        cols += [("-post", 7), ("P(truth)", 10), ("rank", 6)]
        self.cols = cols

    def header(self) -> str:
        return " ".join(name.rjust(width) for name, width in self.cols)

    def rule(self) -> str:
        return " ".join("-" * width for _, width in self.cols)

    def row(self, values) -> str:
        return " ".join(str(v).rjust(width) for v, (_, width) in zip(values, self.cols))


# --------------------------------------------------------------------------------------
# demo
# --------------------------------------------------------------------------------------

DEMO_DEFAULTS = {
    "steps": 200,
    "seed": 0,
    "edge_sd": 0.1,
    "vertex_sd": 0.1,
    "gate": 16.0,
    "threshold": 1e-6,
    "policy": "no_reversal",
    "every": 20,
}


@subcommand("demo")
def _demo_parser(subparsers: argparse._SubParsersAction) -> None:
    d = DEMO_DEFAULTS
    p = subparsers.add_parser(
        "demo",
        help="map the embedded office floor from a simulated random walk",
        description=(
            "Simulate a random walk through the embedded office floor (14 places, 15"
            " corridors; lengths 2/4/6 m and clearances 1.0/1.5 m, so many places look"
            " alike), track it step by step, print the hypothesis count over time and the"
            " most probable map, and say whether that map is the true one (exact"
            " comparison of map and robot state)."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument(
        "--steps", type=argtypes.int_at_least(1), default=d["steps"], help="edges to traverse"
    )
    p.add_argument(
        "--seed",
        type=argtypes.int_at_least(0),
        default=d["seed"],
        help="seed of numpy.random.default_rng for the walk and its noise",
    )
    p.add_argument(
        "--edge-sd",
        type=argtypes.positive_float,
        default=d["edge_sd"],
        help="noise sd of the edge-length measurements (m); the tracker uses sd^2",
    )
    p.add_argument(
        "--vertex-sd",
        type=argtypes.positive_float,
        default=d["vertex_sd"],
        help="noise sd of the clearance measurements (m); the tracker uses sd^2",
    )
    p.add_argument(
        "--gate",
        type=argtypes.gate,
        default=d["gate"],
        metavar="G|none",
        help="gate on the squared Mahalanobis distance (16 = 4 sigma), 'none' disables",
    )
    p.add_argument(
        "--threshold",
        type=argtypes.threshold,
        default=d["threshold"],
        help="drop leaves with posterior below this (0 disables)",
    )
    p.add_argument(
        "--policy",
        choices=("uniform", "no_reversal"),
        default=d["policy"],
        help="how the simulated robot picks its next corridor",
    )
    p.add_argument(
        "--every",
        type=argtypes.int_at_least(1),
        default=d["every"],
        metavar="K",
        help="print a table row every K steps",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.set_defaults(run=run_demo)


def run_demo(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    out = sys.stdout
    world = simulation.default_world()
    rng = np.random.default_rng(args.seed)
    walk = simulation.random_walk(
        world,
        args.steps,
        rng,
        edge_sd=args.edge_sd,
        vertex_sd=args.vertex_sd,
        policy=args.policy,
    )
    slam = topo_slam.TopoSlam(
        walk.initial_degree,
        walk.initial_vertex_measurement,
        edge_noise=args.edge_sd**2,
        vertex_noise=args.vertex_sd**2,
        gate=args.gate,
        posterior_threshold=args.threshold,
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
        f"gate {_fmt_gate(args.gate)}, posterior threshold {args.threshold:g}"
        + _fmt_planarity(getattr(slam, "planarity", None)),
        file=out,
    )
    print(file=out)

    table: _Table | None = None
    totals = {}
    bar = tqdm(
        total=args.steps,
        desc="tracking",
        unit="step",
        file=sys.stderr,
        disable=args.no_progress or not sys.stderr.isatty(),
        leave=False,
    )
    try:
        for k, (u, degree, z_e, z_v) in enumerate(walk.steps(), start=1):
            try:
                report = slam.step(u, degree, z_e, z_v)
            except topo_slam.TrackingLost as exc:
                bar.close()
                print(
                    f"{PROG} demo: {exc}\n"
                    f"{PROG} demo: no hypothesis survived; try a larger --gate (or"
                    " --gate none) or a smaller --threshold",
                    file=sys.stderr,
                )
                return 1
            planar = getattr(report, "pruned_planarity", None)
            if table is None:
                table = _Table(with_planarity=planar is not None)
                # Through the bar, which clears itself first when it is shown.
                bar.write(
                    "hypotheses over time (created and pruned: totals since the previous"
                    " row;\n  P(truth) and rank: the true map and state among the leaves)",
                    file=out,
                )
                bar.write(table.header(), file=out)
                bar.write(table.rule(), file=out)
            counts = {
                "created": report.created,
                "degree": report.pruned_degree,
                "gate": report.pruned_gate,
                "planar": planar or 0,
                "posterior": report.pruned_posterior,
            }
            for name, n in counts.items():
                totals[name] = totals.get(name, 0) + n
            bar.set_postfix(leaves=report.leaves, refresh=False)
            bar.update()
            if k % args.every == 0 or k == args.steps:
                truth = _truth_in(slam, simulation.true_hypothesis(world, walk, k).key())
                row = [k, report.leaves, totals["created"], totals["degree"], totals["gate"]]
                if planar is not None:
                    row.append(totals["planar"])
                row.append(totals["posterior"])
                row += ["lost", "-"] if truth is None else [f"{truth[1].posterior:.4g}", truth[0]]
                bar.write(table.row(row), file=out)
                totals = {}
    finally:
        bar.close()

    best = slam.best()
    true_key = simulation.true_hypothesis(world, walk).key()
    print(file=out)
    print(
        f"most probable map: {best.num_vertices} vertices, {best.num_edges} edges, robot at"
        f" vertex {best.vertex} (arrived by slot {best.arrival_edge}); leaves: {len(slam)}",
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
    if best.key() == true_key:
        print(
            "verdict: the most probable map IS the true map (map and state match exactly)", file=out
        )
    else:
        truth = _truth_in(slam, true_key)
        where = "lost: not among the leaves" if truth is None else f"rank {truth[0]}"
        print(f"verdict: the most probable map is NOT the true map (truth {where})", file=out)
    return 0


# --------------------------------------------------------------------------------------
# Entry point
# --------------------------------------------------------------------------------------


# Subcommands defined beside what they drive.
subcommand("gvg")(maps.add_cli)
subcommand("experiment")(experiments.add_experiment_parser)
subcommand("sweep")(experiments.add_sweep_parser)
subcommand("run")(logs.add_cli)
subcommand("simulate")(logs.add_simulate_cli)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Multi-hypothesis topological SLAM on edge-ordered graphs"
        " (Tully, Kantor, Choset, Werner, IROS 2009).",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {topo_slam.__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for add_parser in _SUBCOMMANDS.values():
        add_parser(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit code (argparse exits with 2 on bad usage)."""
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
