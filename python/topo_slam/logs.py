"""The old home of the measurement logs: ``topo_slam.io`` (the files),
``topo_slam.simulation`` (the truth from a log's states) and ``topo_slam.cli.run`` /
``topo_slam.cli.simulate`` (the commands)."""

from topo_slam.cli.common import PROG
from topo_slam.cli.run import BEST_MAP_FORMAT, DEFAULT_NOISE, STEP_COLUMNS
from topo_slam.cli.run import add_parser as add_cli
from topo_slam.cli.run import run as run_log
from topo_slam.cli.simulate import add_parser as add_simulate_cli
from topo_slam.cli.simulate import run as run_simulate
from topo_slam.cli.simulate import simulate_log
from topo_slam.io import logs as _logs
from topo_slam.io.logs import *  # noqa: F403
from topo_slam.simulation.truth import true_hypothesis_from_states as true_hypothesis

__all__ = [
    *_logs.__all__,
    "BEST_MAP_FORMAT",
    "DEFAULT_NOISE",
    "PROG",
    "STEP_COLUMNS",
    "add_cli",
    "add_simulate_cli",
    "run_log",
    "run_simulate",
    "simulate_log",
    "true_hypothesis",
]
