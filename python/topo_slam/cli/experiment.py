"""``topo-slam experiment {1,2} --out DIR``: the paper's Experiment 1 or 2, with its record,
Fig. 6 and drawings of the world and of the most probable map."""

from __future__ import annotations

import argparse
from pathlib import Path

from topo_slam import argtypes
from topo_slam.cli.common import (
    add_sensor_flags,
    add_tracker_flags,
    add_walk_flags,
    command_parser,
    sensor_options,
    tracker_option_sets,
)
from topo_slam.experiments.paper import EDGE_SD, TRIALS, VERTEX_SD, run_paper_experiment
from topo_slam.simulation import POLICIES, true_hypothesis

__all__ = ["add_measurement_flags", "add_parser", "run"]


def add_measurement_flags(p: argparse.ArgumentParser) -> None:
    """``--trials`` and ``--no-progress``, shared with ``topo-slam sweep``."""
    p.add_argument(
        "--trials",
        type=argtypes.int_at_least(0),
        default=TRIALS,
        help="recorded measurements per element in the library (0: fresh Gaussian noise)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = command_parser(
        subparsers,
        "experiment",
        help="reproduce the paper's Experiment 1 or 2 (records, Fig. 6, world and map)",
        description=(
            "Run the paper's Experiment 1 (100 random traversals of an office floor the"
            " size of Fig. 1) or Experiment 2 (500 traversals of an enlarged, heavily"
            " aliased floor as in Fig. 5) with measurements replayed from a recorded"
            " library, and write the per-step record, the two panels of Fig. 6, and"
            " drawings of the world and of the most probable map into --out."
        ),
    )
    p.add_argument("number", type=int, choices=(1, 2), help="which experiment")
    p.add_argument(
        "--seed",
        type=argtypes.int_at_least(0),
        default=0,
        help="seed of the library, start and walk",
    )
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--world-seed", type=int, default=None, help="another world (default: 1)")
    p.add_argument("--format", choices=("json", "npz"), default="json", help="record format")
    add_walk_flags(
        p,
        steps=None,
        policies=POLICIES,
        policy=None,
        edge_sd=EDGE_SD,
        vertex_sd=VERTEX_SD,
        sd_help="sd of the {} records (m)",
    )
    add_sensor_flags(p, modelled=True)
    add_measurement_flags(p)
    add_tracker_flags(p)
    p.set_defaults(run=run)
    return p


def _fmt_outcome(meta: dict) -> str:
    if meta["best_is_truth"]:
        fate = "the most probable leaf IS the truth"
    elif meta["truth_survived"]:
        fate = f"the truth survived at rank {meta['truth_rank_final']}"
    else:
        fate = (
            f"the truth was lost at step {meta['truth_lost_step']}"
            f" by the {meta['truth_lost_by']} test"
        )
    lost = meta.get("tracking_lost_step")
    extra = f"; tracking lost (no leaf left) at step {lost}" if lost else ""
    return (
        f"steps {meta['steps_done']}/{meta['steps']}, peak leaves {meta['peak_leaves']},"
        f" final leaves {meta['final_leaves']}: {fate}{extra}"
    )


def run(args: argparse.Namespace) -> int:
    """``topo-slam experiment {1,2}``: run, save record and figures, print a summary."""
    from topo_slam.plot.experiment import save_experiment_figures

    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)  # before the run: a bad --out fails at once
    (options,) = tracker_option_sets(args)
    options = sensor_options(options, args)
    run = run_paper_experiment(
        args.number,
        args.seed,
        steps=args.steps,
        policy=args.policy,
        edge_sd=args.edge_sd,
        vertex_sd=args.vertex_sd,
        trials=None if args.trials == 0 else args.trials,
        options=options,
        world_seed=args.world_seed,
        progress=not args.no_progress,
        drift=args.drift,
        heading_drift=args.heading_drift,
        junction_sd=args.walk_junction_sd,
    )
    rec_path = run.record.save(out / f"record.{args.format}")
    if run.library is not None:
        run.library.save(out / "library.npz")
    steps_done = run.record.meta["steps_done"]
    paths = save_experiment_figures(
        out,
        run.record,
        run.placed,
        run.walk,
        run.slam.best(),
        steps=steps_done,
        truth_key=true_hypothesis(run.placed.world, run.walk, steps_done).key(),
    )
    w = run.record.meta["world"]
    print(run.record.meta["title"])
    print(
        f"world: {w['name']}, {w['vertices']} places, {w['edges']} corridors,"
        f" {w['distinct_edge_features']} distinct lengths,"
        f" {w['distinct_vertex_features']} distinct clearances"
    )
    print(_fmt_outcome(run.record.meta))
    print(f"record: {rec_path}")
    for name, p in paths.items():
        print(f"{name}: {p}")
    return 0
