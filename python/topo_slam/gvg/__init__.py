"""Occupancy grids of real buildings -> edge-ordered maps (the Generalized Voronoi Graph).

The paper's robot follows the Generalized Voronoi Graph (GVG) of the free space: it drives
along corridors midway between obstacles and stops where three or more corridors meet
(*meet points*) or where a corridor ends (*dead ends*). This module turns an occupancy grid
into such a graph, as a ``simulation.World`` (a complete rotation system with true edge and
vertex features) plus its geometry, so the simulator and the tracker can run on a user's
own building.

Pipeline (``extract_gvg``):

1. **Read** a ROS ``map_server`` YAML file (``read_map_yaml``) or a plain image
   (``read_image``) into an ``OccupancyGrid``: ROS occupancy values and a free mask.
   Unknown cells count as obstacles.
2. **Clean** the free space (``clean_free_space``): fill obstacle specks smaller than
   ``speck_area``; open the free space with a disk of ``robot_radius`` (removes laser-ray
   slivers and gaps the robot cannot pass); break diagonal-only pixel contacts (so that
   4- and 8-connectivity agree); keep the largest free component; fill small holes again.
3. **Skeletonize** it (scikit-image) and read the skeleton as a planar straight-line pixel
   graph (8-neighbours, minus diagonals that short-cut a 4-neighbour corner).
4. **Build the graph**: pixels of degree != 2 are vertices, chains of degree-2 pixels are
   edges; adjacent junction pixels are merged into one meet point (at the pixel of largest
   clearance); dead-end spurs shorter than ``min_spur`` are removed and degree-2 vertices
   contracted until nothing changes. Parallel edges and self-loops are kept.
5. **Order**: the cyclic order of the edges at each vertex is the embedding of the skeleton
   itself, carried exactly through every merge, deletion and contraction (so it is planar
   by construction). It is cross-checked against what a robot would see: the direction in
   which each edge leaves the vertex along its own polyline, taken where the polyline first
   reaches the vertex's clearance radius. Where the two disagree (a noisy junction) the
   skeleton's order is kept and the vertex is listed in ``GvgMap.repaired``. Slots are
   numbered counter-clockwise in the map frame (x right, y up), slot 0 the edge leaving
   closest to east. The result is checked with ``World.is_planar()``; a non-planar result
   raises ``ValueError`` and is never returned.

Features: edge feature = polyline length in metres (after a 5-pixel moving average that
removes the staircase bias of 8-connected chains); vertex feature = clearance in metres
(Euclidean distance transform of the cleaned free space at the vertex).

The world file (``topo_slam.io.save_world``/``load_world``) is JSON, documented in
``docs/world-format.md``. The command ``topo-slam gvg MAP.yaml --out DIR`` writes it with
a figure; ``topo-slam simulate --world FILE`` walks it.

Only numpy and the standard library are imported at module level; Pillow, PyYAML, SciPy
and scikit-image are imported when needed (``pip install "topo_slam[maps]"``).
"""

from topo_slam.gvg.extract import GvgMap, build_gvg, extract_gvg, world_stats
from topo_slam.gvg.grid import (
    DEFAULTS,
    MODES,
    OccupancyGrid,
    clean_free_space,
    load_map,
    read_image,
    read_map_yaml,
)

__all__ = [
    "DEFAULTS",
    "MODES",
    "GvgMap",
    "OccupancyGrid",
    "build_gvg",
    "clean_free_space",
    "extract_gvg",
    "load_map",
    "read_image",
    "read_map_yaml",
    "world_stats",
]
