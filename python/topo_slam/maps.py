"""The old home of the occupancy-grid maps: ``topo_slam.gvg`` (extraction),
``topo_slam.io`` (world files), ``topo_slam.simulation`` (a hypothesis's path) and
``topo_slam.cli.gvg`` (the command)."""

from topo_slam.cli.gvg import add_parser as add_cli
from topo_slam.cli.gvg import run as run_gvg
from topo_slam.gvg import (
    DEFAULTS,
    MODES,
    GvgMap,
    OccupancyGrid,
    build_gvg,
    clean_free_space,
    extract_gvg,
    load_map,
    read_image,
    read_map_yaml,
    world_stats,
)
from topo_slam.io.world_file import FORMAT_NAME, FORMAT_VERSION, load_world, save_world
from topo_slam.simulation.replay import hypothesis_correspondence, hypothesis_slips

__all__ = [
    "DEFAULTS",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "MODES",
    "GvgMap",
    "OccupancyGrid",
    "add_cli",
    "build_gvg",
    "clean_free_space",
    "extract_gvg",
    "hypothesis_correspondence",
    "hypothesis_slips",
    "load_map",
    "load_world",
    "read_image",
    "read_map_yaml",
    "run_gvg",
    "save_world",
    "world_stats",
]
