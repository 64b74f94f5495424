"""``topo-slam sweep``: a grid of simulated runs (seeds x noise x world sizes x tracker
options) in parallel, and its table."""

from __future__ import annotations

import argparse
from pathlib import Path

from topo_slam import argtypes
from topo_slam.cli.common import (
    add_sensor_flags,
    add_tracker_flags,
    command_parser,
    seeds,
    sensor_options,
    tracker_option_sets,
)
from topo_slam.cli.experiment import add_measurement_flags
from topo_slam.experiments.sweep import WORLD_KINDS, SerialExecutor, sweep, sweep_specs, sweep_table
from topo_slam.simulation import POLICIES

__all__ = ["add_parser", "run"]


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = command_parser(
        subparsers,
        "sweep",
        help="seeds x noise x world sizes x tracker options, in parallel, with a table",
        description=(
            "Run a grid of simulated experiments in parallel (a process pool, or a Dask"
            " cluster with --dask ADDRESS) and print a table of accuracy (the truth is the"
            " most probable leaf at the end), truth survival, which test removed the truth,"
            " peak leaves and time. Size: office -> lattice columns (2 rows); voronoi ->"
            " sites; aliased -> copies of the Experiment 1 floor. The tracker options"
            " --gate, --threshold and --planarity take several values: every combination"
            " is run."
        ),
    )
    p.add_argument("--world", choices=WORLD_KINDS, default="office")
    p.add_argument("--seeds", type=seeds, default=list(range(10)), help="N, A-B or a,b,c")
    p.add_argument(
        "--noise",
        type=argtypes.positive_float,
        nargs="+",
        default=[1.0],
        help="multipliers of the default sds",
    )
    p.add_argument(
        "--sizes", type=argtypes.int_at_least(1), nargs="+", default=[None], help="world sizes"
    )
    p.add_argument(
        "--world-seed", type=int, default=None, help="one world for all seeds (default: seed)"
    )
    p.add_argument("--steps", type=argtypes.int_at_least(0), default=None, help="edge traversals")
    p.add_argument("--policy", choices=POLICIES, default=None, help="walk policy")
    p.add_argument(
        "--workers", type=argtypes.int_at_least(1), default=None, help="processes (default: CPUs)"
    )
    p.add_argument(
        "--executor",
        choices=("process", "thread", "serial"),
        default="process",
        help="where runs go (ignored with --dask)",
    )
    p.add_argument("--dask", metavar="ADDRESS", default=None, help="a Dask scheduler address")
    p.add_argument("--out", type=Path, default=None, help="write runs.csv, table.csv, records")
    p.add_argument(
        "--max-leaves",
        type=argtypes.int_at_least(1),
        default=None,
        help="stop a run whose leaves exceed this",
    )
    add_sensor_flags(p, modelled=True)
    add_measurement_flags(p)
    add_tracker_flags(p, grid=True)
    p.set_defaults(run=run)
    return p


def _executor_for(args):
    from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor

    if args.dask:
        from distributed import Client

        client = Client(args.dask)
        return client.get_executor(), client
    if args.executor == "thread":
        return ThreadPoolExecutor(args.workers), None
    if args.executor == "serial":
        return SerialExecutor(), None
    return ProcessPoolExecutor(args.workers), None


def run(args: argparse.Namespace) -> int:
    """``topo-slam sweep``: run the grid, print the table, optionally write CSVs."""
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)  # before the runs: a bad --out fails at once
    steps = args.steps
    if steps is None:
        steps = 500 if args.world == "experiment2" else 100
    specs = sweep_specs(
        seeds=args.seeds,
        noise_levels=args.noise,
        sizes=args.sizes,
        options=[sensor_options(o, args) for o in tracker_option_sets(args)],
        world=args.world,
        steps=steps,
        policy=args.policy or "uniform",
        trials=None if args.trials == 0 else args.trials,
        world_seed=args.world_seed,
        record_dir=(args.out / "records") if args.out else None,
        max_leaves=args.max_leaves,
        drift=args.drift,
        heading_drift=args.heading_drift,
        junction_sd=args.walk_junction_sd,
    )
    executor, client = _executor_for(args)
    try:
        rows = sweep(specs, executor, progress=not args.no_progress)
    finally:
        executor.shutdown()
        if client is not None:
            client.close()
    table = sweep_table(rows)
    import pandas as pd

    with pd.option_context("display.width", 200, "display.max_columns", 50):
        print(table.to_string(index=False))
    if args.out:
        pd.DataFrame(rows).to_csv(args.out / "runs.csv", index=False)
        table.to_csv(args.out / "table.csv", index=False)
        print(f"wrote {args.out / 'runs.csv'} and {args.out / 'table.csv'}")
    return 0
