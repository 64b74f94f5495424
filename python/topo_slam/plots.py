"""The old home of the map figures; they are ``topo_slam.plot`` now."""

from topo_slam.plot.gvg import *  # noqa: F403
from topo_slam.plot.hypothesis import *  # noqa: F403
