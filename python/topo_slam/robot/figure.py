"""The route over the map (matplotlib, Agg canvas, no pyplot state)."""

from __future__ import annotations

import numpy as np

from topo_slam.maps import GvgMap
from topo_slam.robot.route import Route, geometry

__all__ = ["plot_route"]


def plot_route(gvg: GvgMap, route: Route, trajectory=None, *, title=None, ax=None):
    """The map and its GVG (``topo_slam.plots.plot_gvg``), the corrected trajectory (thin
    grey), the corridors driven (red, width by how often) and the places visited (red
    rings, size by visits; the start as a star). Returns the Axes."""
    from topo_slam.plots import plot_gvg

    positions, polylines = geometry(gvg)
    ax = plot_gvg(gvg, ax=ax, title=title, edge_width=0.8)
    if trajectory is not None:
        t = np.asarray(trajectory)
        ax.plot(t[:, 0], t[:, 1], color="0.45", lw=0.4, zorder=2.5, label="trajectory")
    counts = np.bincount(np.asarray(route.traversed, dtype=np.int64), minlength=gvg.world.num_edges)
    for e in np.flatnonzero(counts):
        p = polylines[e]
        ax.plot(
            p[:, 0],
            p[:, 1],
            color="#d62728",
            lw=1.0 + 0.6 * min(counts[e], 6),
            alpha=0.75,
            zorder=3.5,
            solid_capstyle="round",
        )
    visits = np.bincount([v.vertex for v in route.visits], minlength=gvg.world.num_vertices)
    seen = np.flatnonzero(visits)
    ax.scatter(
        *positions[seen].T,
        s=18 + 10 * np.minimum(visits[seen], 8),
        facecolors="none",
        edgecolors="#d62728",
        lw=1.2,
        zorder=4,
        label="place visited",
    )
    start = positions[route.visits[0].vertex]
    ax.scatter(
        *start, s=140, marker="*", color="#ffbf00", edgecolors="k", lw=0.6, zorder=5, label="start"
    )
    ax.legend(loc="upper right", fontsize=7, framealpha=0.8)
    return ax
