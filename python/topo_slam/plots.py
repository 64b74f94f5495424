"""The old home of the map figures; they are ``topo_slam.plot`` now."""

from topo_slam.plot.gvg import plot_gvg
from topo_slam.plot.hypothesis import plot_hypothesis, plot_top_hypotheses

__all__ = ["plot_gvg", "plot_hypothesis", "plot_top_hypotheses"]
