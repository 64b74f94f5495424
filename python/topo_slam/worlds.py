"""The old home of the world generators, measurement libraries and exploring walks; they
live in ``topo_slam.simulation`` now (``generators`` and ``library``)."""

from topo_slam.simulation.generators import (
    OFFICE_CLEARANCE,
    PlacedWorld,
    aliased_world,
    office_world,
    voronoi_world,
)
from topo_slam.simulation.library import POLICIES, MeasurementLibrary, explore_walk, make_walk

__all__ = [
    "MeasurementLibrary",
    "OFFICE_CLEARANCE",
    "PlacedWorld",
    "aliased_world",
    "explore_walk",
    "make_walk",
    "office_world",
    "voronoi_world",
    "POLICIES",
]
