"""Figures for the experiments (matplotlib, imported when a function is called).

- :func:`plot_world` draws a placed world (``simulation.PlacedWorld``): polylines, places by
  kind, optionally vertex/edge numbers or, for aliased maps, the base element each
  element copies (as the paper's Fig. 5 labels them).
- :func:`plot_map` draws a hypothesis (e.g. ``slam.best()``) in the world's frame: each
  map vertex sits where the robot really was when the hypothesis first visited it, and
  vertices and edges are coloured by whether they match the world
  (``simulation.hypothesis_layout``).
- :func:`plot_hypotheses` and :func:`plot_truth_posterior` are the two panels of the
  paper's Fig. 6: the number of hypotheses per step (log axis) and the posterior of the
  true hypothesis per step, for one record or many (one line each, plus the median).
- :func:`figure6`, :func:`save_experiment_figures` put them together as PNG files.

Records are ``topo_slam.io.Record`` objects (anything with ``.columns`` and ``.meta``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from topo_slam.plot.style import COLOURS, KIND_STYLE, new_axes, new_figure
from topo_slam.simulation.replay import hypothesis_layout

__all__ = [
    "figure6",
    "plot_hypotheses",
    "plot_map",
    "plot_truth_posterior",
    "plot_world",
    "save_experiment_figures",
]


def plot_world(
    placed,
    ax=None,
    *,
    labels: str | None = "source",
    path=None,
    title: str | None = None,
    show_sites: bool = True,
):
    """Draw a ``simulation.PlacedWorld``.

    ``labels``: ``"source"`` (the base element each vertex/edge copies; for a world that
    is not a copy, its own numbers), ``"id"`` (world numbers), ``"features"`` (the true
    clearance / length) or None. ``path`` (the walk's true vertices) is overlaid as a
    faint line when given. Returns the axes.
    """
    ax = new_axes(ax, (9, 6))
    world = placed.world
    for pts in placed.polylines:
        ax.plot(pts[:, 0], pts[:, 1], "-", color=COLOURS["world_edge"], lw=1.6, zorder=1)
    if show_sites and "site_points" in placed.params:
        sites = np.asarray(placed.params["site_points"])
        ax.plot(sites[:, 0], sites[:, 1], "x", color=COLOURS["site"], ms=5, zorder=0)
    kinds = np.array(placed.vertex_kind)
    for kind in sorted(set(placed.vertex_kind)):
        marker, size, colour = KIND_STYLE.get(kind, KIND_STYLE["junction"])
        idx = np.flatnonzero(kinds == kind)
        ax.scatter(
            placed.positions[idx, 0],
            placed.positions[idx, 1],
            s=size,
            marker=marker,
            color=colour,
            edgecolor=COLOURS["ink"],
            linewidth=0.5,
            zorder=3,
            label=kind,
        )
    if labels:

        def label(i, source, features, digits):
            if labels == "source":
                return str(int(source[i]))
            return str(i) if labels == "id" else f"{features[i, 0]:.{digits}g}"

        for x in range(world.num_vertices):
            ax.annotate(
                label(x, placed.vertex_source, world.vertex_features, 2),
                placed.positions[x],
                xytext=(3, 3),
                textcoords="offset points",
                fontsize=6.5,
                color=COLOURS["ink"],
                zorder=4,
            )
        for e, pts in enumerate(placed.polylines):
            ax.annotate(
                label(e, placed.edge_source, world.edge_features, 3),
                _polyline_midpoint(pts),
                fontsize=5.5,
                color=COLOURS["label"],
                ha="center",
                va="center",
                zorder=4,
                bbox={"boxstyle": "round,pad=0.1", "fc": "white", "ec": "none", "alpha": 0.7},
            )
    if path is not None:
        p = placed.positions[np.asarray(path, dtype=int)]
        ax.plot(p[:, 0], p[:, 1], "-", color=COLOURS["curve"], alpha=0.15, lw=3, zorder=0)
    ax.set_aspect("equal")
    ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=7, frameon=False)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    if title is None:
        title = (
            f"{placed.name}: {world.num_vertices} places, {world.num_edges} corridors,"
            f" {len(np.unique(world.edge_features, axis=0))} distinct lengths,"
            f" {len(np.unique(world.vertex_features, axis=0))} distinct clearances"
        )
    ax.set_title(title, fontsize=9)
    return ax


def _polyline_midpoint(pts: np.ndarray) -> np.ndarray:
    seg = np.hypot(*np.diff(pts, axis=0).T)
    total = seg.sum()
    if total == 0:
        return pts[0]
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    i = int(np.searchsorted(cum, total / 2, side="right") - 1)
    i = min(i, len(seg) - 1)
    t = (total / 2 - cum[i]) / seg[i] if seg[i] else 0.0
    return pts[i] + t * (pts[i + 1] - pts[i])


def plot_map(
    hypothesis, placed, walk, ax=None, *, steps=None, title: str | None = None, truth_key=None
):
    """Draw ``hypothesis`` in the frame of the world it was built in.

    Each map vertex is drawn at the position of the world vertex where the robot was when
    the hypothesis first visited it (:func:`hypothesis_layout`); map edges are straight.
    Green: a vertex that always stood for one world vertex, no other map vertex standing
    for it too; red: a wrong merge (several world vertices) or a duplicate (one world
    vertex split into several map vertices, drawn slightly offset). Edges: green when they
    stand for one world corridor and join two right places, orange dashed when the
    corridor is right but an end is a wrong place, red when they stand for several world
    corridors or share one with another map edge. The world is drawn faintly underneath.
    Returns the axes.
    """
    ax = new_axes(ax, (9, 6))
    world = placed.world
    for pts in placed.polylines:
        ax.plot(pts[:, 0], pts[:, 1], "-", color=COLOURS["world_faint"], lw=4, zorder=0)
    first, visits, edge_world = hypothesis_layout(hypothesis, world, walk, steps)
    owners: dict[int, list[int]] = {}
    for x, wv in enumerate(first):
        owners.setdefault(wv, []).append(x)
    pos = np.zeros((len(first), 2))
    scale = 0.02 * max(1.0, np.ptp(placed.positions[:, 0]), np.ptp(placed.positions[:, 1]))
    for wv, xs in owners.items():
        for j, x in enumerate(xs):
            angle = 2 * np.pi * j / max(1, len(xs))
            offset = 0 if len(xs) == 1 else scale * np.array([np.cos(angle), np.sin(angle)])
            pos[x] = placed.positions[wv] + offset
    good_v = [len(visits[x]) == 1 and len(owners[first[x]]) == 1 for x in range(len(first))]
    edge_owners: dict[int, int] = {}
    for ws in edge_world:
        for we in ws:
            edge_owners[we] = edge_owners.get(we, 0) + 1
    bad_edges = 0
    for i, (x, _, w, _) in enumerate(hypothesis.edges):
        ok = len(edge_world[i]) == 1 and all(edge_owners[we] == 1 for we in edge_world[i])
        ends_ok = good_v[x] and good_v[w]
        bad_edges += not ok
        colour, style = (COLOURS["right"], "-") if ok and ends_ok else (COLOURS["doubtful"], "--")
        if not ok:
            colour, style = COLOURS["wrong"], "-"
        ax.plot(
            [pos[x, 0], pos[w, 0]],
            [pos[x, 1], pos[w, 1]],
            style,
            color=colour,
            lw=1.4,
            zorder=1,
        )
    colours = [COLOURS["right"] if g else COLOURS["wrong"] for g in good_v]
    ax.scatter(
        pos[:, 0], pos[:, 1], s=28, c=colours, edgecolor=COLOURS["ink"], linewidth=0.5, zorder=3
    )
    for x in range(len(first)):
        ax.annotate(str(x), pos[x], xytext=(3, 3), textcoords="offset points", fontsize=6)
    # The robot.
    ax.scatter(
        [pos[hypothesis.vertex, 0]],
        [pos[hypothesis.vertex, 1]],
        s=160,
        facecolor="none",
        edgecolor=COLOURS["curve"],
        linewidth=2,
        zorder=4,
    )
    from matplotlib.lines import Line2D

    handles = [
        Line2D(
            [],
            [],
            color=COLOURS["right"],
            marker="o",
            mec=COLOURS["ink"],
            label="right place / corridor",
        ),
        Line2D(
            [],
            [],
            color=COLOURS["wrong"],
            marker="o",
            mec=COLOURS["ink"],
            label="wrong place / corridor",
        ),
        Line2D([], [], color=COLOURS["doubtful"], ls="--", label="right corridor, wrong end"),
        Line2D(
            [], [], ls="", marker="o", mfc="none", mec=COLOURS["curve"], mew=2, ms=10, label="robot"
        ),
    ]
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=7)
    ax.set_aspect("equal")
    if title is None:
        is_truth = truth_key is not None and hypothesis.key() == truth_key
        verdict = "" if truth_key is None else (" (the true map)" if is_truth else " (wrong)")
        title = (
            f"most probable map{verdict}: {hypothesis.num_vertices} places,"
            f" {hypothesis.num_edges} corridors, posterior {hypothesis.posterior:.3g};"
            f" {sum(not g for g in good_v)} wrong places, {bad_edges} wrong corridors"
        )
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    return ax


def _as_list(records):
    if hasattr(records, "columns") and hasattr(records, "meta"):
        return [records]
    return list(records)


def _curves(ax, records, column, floor=None):
    """One line of ``column`` per record, and the median of the records when there are
    several (``floor``: the least value drawn). Returns the records."""
    recs = _as_list(records)
    many = len(recs) > 1
    for r in recs:
        values = r.columns[column] if floor is None else np.maximum(r.columns[column], floor)
        ax.plot(
            r.columns["step"],
            values,
            "-",
            lw=0.8 if many else 1.4,
            alpha=0.35 if many else 1.0,
            color=COLOURS["curve"],
        )
    if many:
        steps, med = _median_curve(recs, column)
        med = med if floor is None else np.maximum(med, floor)
        ax.plot(steps, med, "-", color=COLOURS["median"], lw=1.6, label="median")
        ax.legend(fontsize=8)
    ax.set_xlabel("step (edge traversals)")
    return recs


def plot_hypotheses(records, ax=None, *, title: str | None = None):
    """Fig. 6(a): hypotheses (leaves) per step on a log axis; one line per record, and
    the median over records when there are several. Returns the axes."""
    ax = new_axes(ax, (6, 4))
    _curves(ax, records, "leaves", floor=1)
    ax.set_yscale("log")
    ax.set_ylabel("number of hypotheses")
    ax.grid(True, which="both", alpha=0.3)
    ax.set_title(title or "(a) hypotheses per step", fontsize=9)
    return ax


def plot_truth_posterior(records, ax=None, *, title: str | None = None):
    """Fig. 6(b): posterior of the true hypothesis per step (0 once it is gone); one line
    per record, plus the median when there are several. Loss steps are marked x."""
    ax = new_axes(ax, (6, 4))
    for r in _curves(ax, records, "truth_posterior"):
        lost = r.meta.get("truth_lost_step")
        if lost:
            ax.plot([lost], [0.0], "x", color=COLOURS["loss"], ms=7, mew=2)
    ax.set_ylim(-0.03, 1.03)
    ax.set_ylabel("posterior of the true hypothesis")
    ax.grid(True, alpha=0.3)
    ax.set_title(title or "(b) posterior of the true hypothesis", fontsize=9)
    return ax


def _median_curve(records, column):
    n = max(len(r.columns["step"]) for r in records)
    table = np.full((len(records), n), np.nan)
    for i, r in enumerate(records):
        v = np.asarray(r.columns[column], dtype=np.float64)
        table[i, : len(v)] = v
        if column == "truth_posterior":
            table[i, len(v) :] = 0.0  # a run that stopped has lost the truth
    return np.arange(1, n + 1), np.nanmedian(table, axis=0)


def figure6(records, path=None, *, suptitle: str | None = None):
    """Both panels of Fig. 6 side by side; saved to ``path`` (PNG) when given.
    Returns the figure."""
    fig = new_figure((11, 4))
    a, b = fig.subplots(1, 2)
    plot_hypotheses(records, a)
    plot_truth_posterior(records, b)
    if suptitle:
        fig.suptitle(suptitle, fontsize=10)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=130)
    return fig


def save_experiment_figures(
    out_dir, record, placed, walk, best, *, steps=None, truth_key=None, prefix=""
):
    """Write ``fig6.png``, ``world.png`` and ``map.png`` (the most probable map ``best``
    after ``steps`` steps) into ``out_dir``; returns the paths by name."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {}
    paths["fig6"] = out / f"{prefix}fig6.png"
    figure6(record, paths["fig6"], suptitle=record.meta.get("title"))
    ax = new_figure((11, 6.5)).subplots()
    plot_world(placed, ax, path=walk.true_vertices)
    ax.figure.tight_layout()
    paths["world"] = out / f"{prefix}world.png"
    ax.figure.savefig(paths["world"], dpi=130)
    if best is not None:
        ax = new_figure((11, 6.5)).subplots()
        plot_map(best, placed, walk, ax, steps=steps, truth_key=truth_key)
        ax.figure.tight_layout()
        paths["map"] = out / f"{prefix}map.png"
        ax.figure.savefig(paths["map"], dpi=130)
    return paths
