"""The old home of the world generators, measurement libraries and exploring walks; they
live in ``topo_slam.simulation`` now (``generators`` and ``library``)."""

from topo_slam.simulation.generators import *  # noqa: F403
from topo_slam.simulation.library import *  # noqa: F403
