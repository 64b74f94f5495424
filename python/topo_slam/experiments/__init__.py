"""Experiments: the one step loop and recording runner, the paper's two experiments,
parallel sweeps and the evidence study.

- ``runner``: :func:`track` (the step loop every command uses) and :func:`run_tracker`
  (per-step records with the truth followed independently of the engine).
- ``paper``: Experiments 1 and 2 of the paper (section VI) with replayed measurements.
- ``sweep``: seeds x noise x world sizes x tracker options on any executor (Dask too).
- ``evidence``: tracker configurations compared on GVG-like worlds (``docs/evidence.md``).

Records are ``topo_slam.io.Record``; tracker options ``topo_slam.options.TrackerOptions``.
"""

from topo_slam.experiments import evidence as _evidence
from topo_slam.experiments import paper as _paper
from topo_slam.experiments import runner as _runner
from topo_slam.experiments import sweep as _sweep
from topo_slam.experiments.evidence import *  # noqa: F403
from topo_slam.experiments.paper import *  # noqa: F403
from topo_slam.experiments.runner import *  # noqa: F403
from topo_slam.experiments.sweep import *  # noqa: F403
from topo_slam.io.records import COLUMNS, Record, load_record
from topo_slam.options import TrackerOptions
from topo_slam.simulation.truth import TruthTracker

__all__ = [
    *_evidence.__all__,
    *_paper.__all__,
    *_runner.__all__,
    *_sweep.__all__,
    "COLUMNS",
    "Record",
    "TrackerOptions",
    "TruthTracker",
    "add_cli",
    # The command-line parts, from topo_slam.cli (see __getattr__).
    "add_experiment_parser",  # noqa: F405
    "add_sweep_parser",  # noqa: F405
    "run_experiment",  # noqa: F405
    "run_sweep",  # noqa: F405
    "load_record",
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
