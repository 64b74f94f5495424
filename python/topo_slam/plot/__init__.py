"""Figures, in one style (``style``): matplotlib on the Agg canvas, imported when a
function is called.

- ``gvg``: an occupancy map with its GVG and a hypothesis overlaid (``plot_gvg``).
- ``hypothesis``: a hypothesis's map on its own (``plot_hypothesis``,
  ``plot_top_hypotheses``).
- ``experiment``: placed worlds, a map in its world's frame and the paper's Fig. 6.
"""

from topo_slam.plot.experiment import (
    figure6,
    plot_hypotheses,
    plot_map,
    plot_truth_posterior,
    plot_world,
    save_experiment_figures,
)
from topo_slam.plot.gvg import plot_gvg
from topo_slam.plot.hypothesis import plot_hypothesis, plot_top_hypotheses

__all__ = [
    "figure6",
    "plot_gvg",
    "plot_hypotheses",
    "plot_hypothesis",
    "plot_map",
    "plot_top_hypotheses",
    "plot_truth_posterior",
    "plot_world",
    "save_experiment_figures",
]
