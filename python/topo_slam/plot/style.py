"""The one style of every figure: a colour table, the markers of places by kind, and new
figures on the Agg canvas (matplotlib imported when a figure is made, no pyplot state)."""

from __future__ import annotations

from typing import Any

__all__ = ["COLOURS", "KIND_STYLE", "new_axes", "new_figure"]

COLOURS: dict[str, Any] = {
    # Occupancy grids.
    "free": (1.0, 1.0, 1.0),
    "cleaned": (0.86, 0.90, 0.97),  # free in the map, dropped by the cleaning
    "unknown": (0.80, 0.80, 0.80),
    "occupied": (0.15, 0.15, 0.15),
    # Worlds and their GVG.
    "gvg_edge": "#1f5fbf",
    "meet": "#1f5fbf",
    "dead_end": "#2a9d3c",
    "repaired": "#e07b00",
    "world_edge": "0.35",
    "world_faint": "0.85",
    "site": "0.6",
    "label": "tab:red",
    # A hypothesis's map.
    "vertex": "#cfe0f5",
    "vertex_edge": "#1f5fbf",
    "map_edge": "0.3",
    "stub": "0.55",
    "slot": "#7a3e9d",
    "robot": "#d62728",
    # A hypothesis against the world.
    "hyp_edge": "#ff9f1c",
    "wrong_closure": "#d62728",
    "right": "tab:green",
    "wrong": "tab:red",
    "doubtful": "tab:orange",
    # Curves over steps.
    "curve": "tab:blue",
    "median": "k",
    "loss": "tab:red",
    "ink": "k",
}

# Places by kind: (marker, size, colour).
KIND_STYLE = {
    "junction": ("o", 40, "tab:blue"),
    "crossing": ("s", 44, "tab:purple"),
    "corner": ("o", 30, "tab:cyan"),
    "door": ("o", 22, "tab:green"),
    "room": ("D", 30, "tab:orange"),
    "spur": ("v", 20, "tab:gray"),
    "meet": ("o", 30, "tab:blue"),
    "dead_end": ("D", 26, "tab:orange"),
}


def new_figure(figsize):
    """A new figure on the Agg canvas, not registered with pyplot (no GUI needed)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig


def new_axes(ax, figsize):
    """``ax``, or the axes of a new figure of ``figsize``."""
    if ax is None:
        ax = new_figure(figsize).add_subplot(1, 1, 1)
    return ax
