"""Experiments: the one step loop and recording runner, the paper's two experiments,
parallel sweeps and the evidence study.

- ``runner``: :func:`track` (the step loop every command uses) and :func:`run_tracker`
  (per-step records with the truth followed independently of the engine).
- ``paper``: Experiments 1 and 2 of the paper (section VI) with replayed measurements.
- ``sweep``: seeds x noise x world sizes x tracker options on any executor (Dask too).
- ``evidence``: tracker configurations compared on GVG-like worlds (``docs/evidence.md``).

Records are ``topo_slam.io.Record``; tracker options ``topo_slam.options.TrackerOptions``.
"""

from topo_slam.experiments.evidence import (
    EVIDENCE_CASES,
    EVIDENCE_CONFIGS,
    EVIDENCE_LIMIT,
    EVIDENCE_SD,
    EvidenceCase,
    EvidenceSpec,
    engine_refuses,
    evidence_options,
    evidence_specs,
    evidence_sweep,
    evidence_table,
    evidence_walk,
    evidence_world,
    format_evidence_table,
    run_evidence,
)
from topo_slam.experiments.paper import (
    EDGE_SD,
    EXPERIMENTS,
    TRIALS,
    VERTEX_SD,
    ExperimentRun,
    ExperimentSpec,
    experiment_world,
    run_paper_experiment,
    simulate,
)
from topo_slam.experiments.runner import Tracked, find_truth, run_tracker, track
from topo_slam.experiments.sweep import (
    GROUP_KEYS,
    WORLD_KINDS,
    RunSpec,
    SerialExecutor,
    run_spec,
    spec_setup,
    spec_world,
    sweep,
    sweep_specs,
    sweep_table,
    verify_loss,
)
from topo_slam.io.records import COLUMNS, Record, load_record
from topo_slam.options import TrackerOptions
from topo_slam.simulation.truth import TruthTracker

__all__ = [
    "COLUMNS",
    "EDGE_SD",
    "EVIDENCE_CASES",
    "EVIDENCE_CONFIGS",
    "EVIDENCE_LIMIT",
    "EVIDENCE_SD",
    "EXPERIMENTS",
    "GROUP_KEYS",
    "TRIALS",
    "VERTEX_SD",
    "WORLD_KINDS",
    "EvidenceCase",
    "EvidenceSpec",
    "ExperimentRun",
    "ExperimentSpec",
    "Record",
    "RunSpec",
    "SerialExecutor",
    "TrackerOptions",
    "Tracked",
    "TruthTracker",
    "add_cli",
    "add_experiment_parser",
    "add_sweep_parser",
    "engine_refuses",
    "evidence_options",
    "evidence_specs",
    "evidence_sweep",
    "evidence_table",
    "evidence_walk",
    "evidence_world",
    "experiment_world",
    "find_truth",
    "format_evidence_table",
    "load_record",
    "run_evidence",
    "run_experiment",
    "run_paper_experiment",
    "run_spec",
    "run_sweep",
    "run_tracker",
    "simulate",
    "spec_setup",
    "spec_world",
    "sweep",
    "sweep_specs",
    "sweep_table",
    "track",
    "verify_loss",
]


def add_cli(subparsers) -> None:
    """Add ``experiment`` and ``sweep`` to an argparse subparsers action (their old home;
    they are ``topo_slam.cli.experiment`` and ``topo_slam.cli.sweep`` now)."""
    from topo_slam.cli import experiment, sweep

    experiment.add_parser(subparsers)
    sweep.add_parser(subparsers)


def __getattr__(name: str):
    # The other command-line names, from topo_slam.cli on first use: the command line
    # imports this package, so importing it here at once would be circular.
    from topo_slam.cli import experiment, sweep

    old = {
        "add_experiment_parser": experiment.add_parser,
        "add_sweep_parser": sweep.add_parser,
        "run_experiment": experiment.run,
        "run_sweep": sweep.run,
    }
    if name in old:
        return old[name]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
