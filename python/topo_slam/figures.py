"""The old home of the experiment figures; they are ``topo_slam.plot`` now."""

from topo_slam.plot.experiment import (
    figure6,
    plot_hypotheses,
    plot_map,
    plot_truth_posterior,
    plot_world,
    save_experiment_figures,
)
from topo_slam.simulation.replay import hypothesis_layout

__all__ = [
    "figure6",
    "hypothesis_layout",
    "plot_hypotheses",
    "plot_map",
    "plot_truth_posterior",
    "plot_world",
    "save_experiment_figures",
]
