"""The old home of the occupancy-grid maps: ``topo_slam.gvg`` (extraction),
``topo_slam.io`` (world files), ``topo_slam.simulation`` (a hypothesis's path) and
``topo_slam.cli.gvg`` (the command)."""

from topo_slam import gvg as _gvg
from topo_slam.cli.gvg import add_parser as add_cli
from topo_slam.cli.gvg import run as run_gvg
from topo_slam.gvg import *  # noqa: F403
from topo_slam.io import world_file as _world_file
from topo_slam.io.world_file import *  # noqa: F403
from topo_slam.simulation.replay import hypothesis_correspondence, hypothesis_slips

__all__ = [
    *_gvg.__all__,
    *_world_file.__all__,
    "add_cli",
    "hypothesis_correspondence",
    "hypothesis_slips",
    "run_gvg",
]
