"""Simulated worlds and walks for multi-hypothesis topological SLAM.

- ``world``: ``World`` (a complete rotation system with true features, MODEL.md
  section 1), ``default_world()`` and random worlds.
- ``walk``: ``Walk`` (what the robot senses, with its true states, MODEL.md section 2),
  ``random_walk``, ``scripted_walk``; ``Steps``, the tracker's inputs shared with
  ``topo_slam.io.MeasurementLog``.
- ``generators``: placed worlds drawn in the plane (Voronoi, office floors, aliased copies,
  the default world with its drawing).
- ``odometry``: odometry with drift and junction angles simulated along a drawing
  (docs/model.md 8.10, 8.11).
- ``library``: recorded measurement libraries and exploring walks (paper section VI).
- ``truth``: the true hypothesis of a walk (MODEL.md section 6), all at once or step by
  step, with or without the world.
- ``replay``: a hypothesis's own path through its map, paired with the world.

Only numpy and the standard library are needed (scipy for ``voronoi_world``); all
randomness comes from a caller-supplied ``numpy.random.Generator`` or seed.
"""

from topo_slam.simulation.generators import (
    OFFICE_CLEARANCE,
    PlacedWorld,
    aliased_world,
    default_placed_world,
    office_world,
    voronoi_world,
)
from topo_slam.simulation.library import POLICIES, MeasurementLibrary, explore_walk, make_walk
from topo_slam.simulation.odometry import junction_angles_at
from topo_slam.simulation.replay import (
    hypothesis_correspondence,
    hypothesis_layout,
    hypothesis_slips,
)
from topo_slam.simulation.truth import (
    TrueHypothesis,
    TruthTracker,
    true_hypothesis,
    true_hypothesis_from_states,
)
from topo_slam.simulation.walk import Steps, Walk, random_walk, scripted_walk
from topo_slam.simulation.world import (
    World,
    default_world,
    default_world_layout,
    random_planar_world,
    random_world,
)

__all__ = [
    "OFFICE_CLEARANCE",
    "POLICIES",
    "MeasurementLibrary",
    "PlacedWorld",
    "Steps",
    "TrueHypothesis",
    "TruthTracker",
    "Walk",
    "World",
    "aliased_world",
    "default_placed_world",
    "default_world",
    "default_world_layout",
    "explore_walk",
    "hypothesis_correspondence",
    "hypothesis_layout",
    "hypothesis_slips",
    "junction_angles_at",
    "make_walk",
    "office_world",
    "random_planar_world",
    "random_walk",
    "random_world",
    "scripted_walk",
    "true_hypothesis",
    "true_hypothesis_from_states",
    "voronoi_world",
]
