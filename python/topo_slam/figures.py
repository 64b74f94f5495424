"""The old home of the experiment figures; they are ``topo_slam.plot`` now."""

from topo_slam.plot.experiment import *  # noqa: F403
from topo_slam.simulation.replay import hypothesis_layout as hypothesis_layout
