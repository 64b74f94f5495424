"""``plot_hypothesis`` / ``plot_top_hypotheses``: a hypothesis's map on its own (no world),
laid out by its own rotation system (matplotlib and networkx, imported when called)."""

from __future__ import annotations

import numpy as np

from topo_slam.plot.style import COLOURS, new_axes, new_figure

__all__ = ["plot_hypothesis", "plot_top_hypotheses"]


def _edge_paths(h):
    """Subdivided graph of ``h``: per edge the nodes from its ``(x, s)`` end to ``(w, t)``.

    Vertices are ``("v", x)``; an edge ``i`` gets one node ``("e", i, 0)`` in its middle, a
    self-loop two (``("e", i, 0)`` on the ``s`` side, ``("e", i, 1)`` on the ``t`` side), so
    the result is simple and parallel edges and self-loops are distinct paths.
    """
    import networkx as nx

    g = nx.Graph()
    g.add_nodes_from(("v", x) for x in range(len(h.slots)))
    paths = []
    for i, (x, _, w, _) in enumerate(h.edges):
        mids = [("e", i, 0)] + ([("e", i, 1)] if x == w else [])
        path = [("v", x), *mids, ("v", w)]
        nx.add_path(g, path)
        paths.append(path)
    return g, paths


def _rotation_embedding(h, g, paths):
    """The hypothesis's own rotation system as a ``PlanarEmbedding`` of ``g``, or None."""
    import networkx as nx

    first = {}  # (x, s) -> the node after x on that slot's edge
    for i, (x, s, w, t) in enumerate(h.edges):
        first[(x, s)] = paths[i][1]
        first[(w, t)] = paths[i][-2]
    data = {}
    for x, row in enumerate(h.slots):
        ccw = [first[(x, s)] for s, twin in enumerate(row) if twin is not None]
        data[("v", x)] = ccw[::-1]  # networkx wants clockwise
    for node in g.nodes:
        if node[0] == "e":
            data[node] = list(g.neighbors(node))
    emb = nx.PlanarEmbedding()
    emb.set_data(data)
    try:
        emb.check_structure()
    except nx.NetworkXException:
        return None
    return emb


def _slot_angles(h, pos, paths):
    """Per vertex, the direction (radians) of each explored slot's edge as drawn."""
    angles = [dict() for _ in h.slots]
    for i, (x, s, w, t) in enumerate(h.edges):
        for v, slot, nxt in ((x, s, paths[i][1]), (w, t, paths[i][-2])):
            d = np.asarray(pos[nxt]) - np.asarray(pos[("v", v)])
            angles[v][slot] = float(np.arctan2(d[1], d[0]))
    return angles


def _ccw_agreement(h, angles) -> int:
    """+1 per vertex whose drawn cyclic order is the slot order, -1 per mirrored one."""
    score = 0
    for row in angles:
        if len(row) < 3:
            continue
        slots = sorted(row)
        drawn = sorted(slots, key=lambda s: row[s] % (2 * np.pi))
        k = drawn.index(slots[0])
        drawn = drawn[k:] + drawn[:k]
        if drawn == slots:
            score += 1
        elif drawn[:1] + drawn[1:][::-1] == slots:
            score -= 1
    return score


def _segments_cross(p, q, r, s) -> bool:
    """Whether the closed segments pq and rs properly intersect (shared ends excluded)."""

    def orient(a, b, c):
        return float(np.sign((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])))

    return orient(p, q, r) * orient(p, q, s) < 0 and orient(r, s, p) * orient(r, s, q) < 0


def _relax(h, g, paths, pos, keep_rotation, seed):
    """A spring layout started from the planar one, kept only if it is still a plane
    drawing (no crossing segments) with the same cyclic order at every vertex."""
    import networkx as nx

    if g.number_of_nodes() < 3:
        return pos
    segs = list(g.edges)
    old_angles = _slot_angles(h, pos, paths)

    def acceptable(new):
        for i, (a, b) in enumerate(segs):
            for c, d in segs[i + 1 :]:
                if not {a, b} & {c, d} and _segments_cross(new[a], new[b], new[c], new[d]):
                    return False
        if keep_rotation:
            for ro, rn in zip(old_angles, _slot_angles(h, new, paths)):
                if len(ro) >= 3 and _cyclic(ro) != _cyclic(rn):
                    return False
        return True

    def candidates():
        # Kamada-Kawai spreads trees and sparse maps evenly; it needs scipy.
        try:
            yield nx.kamada_kawai_layout(g, pos=pos)
        except ImportError:
            pass
        for iterations in (80, 40, 20, 10, 5):
            yield nx.spring_layout(g, pos=pos, iterations=iterations, seed=seed)

    for new in candidates():
        new = {n: np.asarray(p, dtype=np.float64) for n, p in new.items()}
        if acceptable(new):
            return new
    return pos


def _cyclic(row):
    drawn = sorted(row, key=lambda s: row[s] % (2 * np.pi))
    k = drawn.index(min(drawn))
    return drawn[k:] + drawn[:k]


def _hypothesis_positions(h, layout, seed=0):
    """Positions of the subdivided graph's nodes, and the layout kind used."""
    import networkx as nx

    g, paths = _edge_paths(h)
    kind = "spring"
    pos = None
    if isinstance(layout, str) and layout not in ("planar", "spring"):
        raise ValueError(f"layout must be None, 'planar', 'spring' or a mapping, not {layout!r}")
    if layout is None or layout == "planar":
        emb = _rotation_embedding(h, g, paths)
        if emb is not None:
            kind = "rotation"
        else:
            planar, emb = nx.check_planarity(g)
            if planar:
                kind = "planar"
            elif layout == "planar":
                raise ValueError("the hypothesis's map is not planar")
        if emb is not None:
            pos = nx.combinatorial_embedding_to_pos(emb)
            pos = {n: np.asarray(p, dtype=np.float64) for n, p in pos.items()}
            if kind == "rotation" and _ccw_agreement(h, _slot_angles(h, pos, paths)) < 0:
                pos = {n: p * np.array([-1.0, 1.0]) for n, p in pos.items()}
            pos = _relax(h, g, paths, pos, kind == "rotation", seed)
    if pos is None:
        fixed = None
        init = None
        if layout is not None and not isinstance(layout, str):
            init = {("v", int(x)): np.asarray(p, dtype=np.float64) for x, p in layout.items()}
            fixed = list(init)
            kind = "given"
        if g.number_of_nodes() == 1:
            pos = init or {("v", 0): np.zeros(2)}
        else:
            pos = nx.spring_layout(g, pos=init, fixed=fixed, seed=seed)
    if kind != "given" and len(pos) > 1:
        pos = nx.rescale_layout_dict(pos)
    pos = {n: np.asarray(p, dtype=np.float64) for n, p in pos.items()}
    return pos, paths, kind


def _polyline_middle(p: np.ndarray) -> np.ndarray:
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    if seg.sum() <= 0:
        return p[0]
    at = 0.5 * seg.sum()
    k = int(np.searchsorted(np.cumsum(seg), at))
    k = min(k, len(seg) - 1)
    f = (at - seg[:k].sum()) / seg[k] if seg[k] > 0 else 0.0
    return p[k] + f * (p[k + 1] - p[k])


def _format_mean(v) -> str:
    v = np.atleast_1d(np.asarray(v, dtype=np.float64))
    if v.size == 1:
        return f"{v[0]:.2f}"
    return "(" + ", ".join(f"{a:.2f}" for a in v) + ")"


def _stub_angles(row, explored):
    """Directions for the unexplored slots of one vertex, in the gaps between explored ones.

    ``explored`` maps explored slot -> drawn angle. A run of unexplored slots between two
    cyclically consecutive explored slots is spread evenly through the counter-clockwise
    gap from the first to the second, so slots read 0, 1, 2, ... counter-clockwise.
    """
    deg = len(row)
    out = {}
    if not explored:
        for s in range(deg):
            out[s] = np.pi / 2 + 2 * np.pi * s / deg
        return out
    known = sorted(explored)
    for j, a in enumerate(known):
        b = known[(j + 1) % len(known)]
        run = [(a + k) % deg for k in range(1, (b - a) % deg or deg)]
        if not run:
            continue
        start = explored[a]
        gap = (explored[b] - start) % (2 * np.pi)
        if gap < 1e-9:
            gap = 2 * np.pi
        for k, s in enumerate(run, start=1):
            out[s] = start + gap * k / (len(run) + 1)
    return out


def plot_hypothesis(
    h,
    ax=None,
    *,
    layout=None,
    title: str | None = None,
    figsize=(6.0, 6.0),
    slot_labels: bool = True,
    seed: int = 0,
):
    """Draw the map of one hypothesis (a tracker leaf) on its own, with its edge order.

    Layout (``layout=None``): the hypothesis's own rotation system when it is a planar
    embedding (so slots read counter-clockwise as in MODEL.md section 1), else any planar
    embedding of the map with every edge subdivided (``networkx.check_planarity``; parallel
    edges and self-loops become distinct paths), else a spring layout. ``"planar"`` insists
    on a planar drawing (``ValueError`` if there is none), ``"spring"`` forces the spring
    layout, and a mapping ``{vertex: (x, y)}`` fixes the vertices' places.

    Every edge end carries its slot number a short way along the edge; unexplored slots are
    short dashed stubs placed in the gaps between explored ones, in slot order. Vertices are
    labelled ``index`` over ``mean measurement``, edges with their mean measurement (the
    length). The robot's vertex is ringed in red and its arrival slot drawn red and bold.

    Text artists carry gids: ``"slot:x:s"``, ``"vertex:x"``, ``"edge:i"``. Without ``ax`` a
    new figure (Agg canvas) is made; save it with ``ax.figure.savefig``. Returns the Axes.
    """
    ax = new_axes(ax, figsize)
    pos, paths, kind = _hypothesis_positions(h, layout, seed=seed)
    slots = h.slots
    vpos = np.array([pos[("v", x)] for x in range(len(slots))]).reshape(-1, 2)
    span = np.ptp(np.array(list(pos.values())), axis=0).max() if len(pos) > 1 else 1.0
    span = span if span > 0 else 1.0
    reach = 0.11 * span  # slot labels and stubs: this far from the vertex
    here, arrived = int(h.vertex), int(h.arrival_edge)
    edge_means = np.asarray(h.edge_means)
    vertex_means = np.asarray(h.vertex_means)

    def slot_text(x, s, angle, dist):
        robot = (x, s) == (here, arrived)
        p = vpos[x] + dist * np.array([np.cos(angle), np.sin(angle)])
        ax.text(
            p[0],
            p[1],
            str(s),
            fontsize=7,
            ha="center",
            va="center",
            color=COLOURS["robot"] if robot else COLOURS["slot"],
            fontweight="bold" if robot else "normal",
            zorder=6,
            gid=f"slot:{x}:{s}",
            bbox=dict(boxstyle="round,pad=0.1", fc="white", ec="none", alpha=0.8),
        )

    # Edges: polylines through the subdivision nodes; labels at the middle.
    for i, path in enumerate(paths):
        p = np.array([pos[n] for n in path])
        ax.plot(p[:, 0], p[:, 1], "-", color=COLOURS["map_edge"], lw=1.4, zorder=2)
        mid = _polyline_middle(p)
        if i < len(edge_means):
            ax.text(
                mid[0],
                mid[1],
                _format_mean(edge_means[i]),
                fontsize=7,
                ha="center",
                va="center",
                color="0.2",
                style="italic",
                zorder=5,
                gid=f"edge:{i}",
                bbox=dict(boxstyle="round,pad=0.15", fc="#fff6d5", ec="0.7", lw=0.5),
            )

    # Slot labels (explored) and stubs (unexplored).
    angles = _slot_angles(h, pos, paths)
    for x, row in enumerate(slots):
        explored = angles[x]
        for i, (ex, es, ew, et) in enumerate(h.edges):
            for v, s, nxt in ((ex, es, paths[i][1]), (ew, et, paths[i][-2])):
                if v != x:
                    continue
                seg = float(np.linalg.norm(pos[nxt] - vpos[x]))
                if (x, s) == (here, arrived):
                    q = vpos[x] + min(0.5 * seg, 2.2 * reach) * (pos[nxt] - vpos[x]) / seg
                    ax.plot(*np.c_[vpos[x], q], color=COLOURS["robot"], lw=3.2, zorder=3)
                if slot_labels:
                    slot_text(x, s, explored[s], min(reach * 1.3, 0.45 * seg))
        for s, a in _stub_angles(row, explored).items():
            robot = (x, s) == (here, arrived)
            q = vpos[x] + reach * np.array([np.cos(a), np.sin(a)])
            ax.plot(
                *np.c_[vpos[x], q],
                ls="-" if robot else "--",
                color=COLOURS["robot"] if robot else COLOURS["stub"],
                lw=2.5 if robot else 1.1,
                zorder=2,
            )
            if slot_labels:
                slot_text(x, s, a, reach * 1.45)

    # Vertices.
    ax.scatter(
        vpos[:, 0],
        vpos[:, 1],
        s=520,
        color=COLOURS["vertex"],
        edgecolors=COLOURS["vertex_edge"],
        lw=1.0,
        zorder=4,
    )
    ax.scatter(
        [vpos[here, 0]],
        [vpos[here, 1]],
        s=820,
        facecolors="none",
        edgecolors=COLOURS["robot"],
        lw=2.2,
        zorder=4.5,
    )
    for x, (px, py) in enumerate(vpos):
        mean = _format_mean(vertex_means[x]) if x < len(vertex_means) else ""
        ax.text(
            px,
            py,
            f"{x}\n{mean}",
            fontsize=6.5,
            ha="center",
            va="center",
            zorder=7,
            gid=f"vertex:{x}",
            fontweight="bold" if x == here else "normal",
        )

    ax.set_aspect("equal")
    ax.margins(0.12)
    ax.set_xticks([])
    ax.set_yticks([])
    if title is None:
        title = (
            f"p = {h.posterior:.3g}: {len(slots)} vertices, {len(h.edges)} edges"
            f"\nrobot at {here} (arrived by slot {arrived}); {kind} layout"
        )
    ax.set_title(title, fontsize=9)
    return ax


def plot_top_hypotheses(
    slam_or_hypotheses,
    top: int = 4,
    *,
    ncols: int | None = None,
    panel_size: float = 4.5,
    layout=None,
    suptitle: str | None = None,
    path=None,
):
    """The ``top`` most probable hypotheses side by side, posteriors in the titles.

    ``slam_or_hypotheses``: a ``TopoSlam`` (its ``hypotheses(top)``) or a sequence of
    leaves (sorted by posterior here). ``ncols`` defaults to all in one row up to 4.
    ``layout`` is passed to :func:`plot_hypothesis` for every panel. ``path``: also save
    the figure there (PNG). Returns the Figure (Agg canvas).
    """
    if hasattr(slam_or_hypotheses, "hypotheses"):
        hyps = list(slam_or_hypotheses.hypotheses(top))
    else:
        hyps = sorted(slam_or_hypotheses, key=lambda h: -h.posterior)[:top]
    if not hyps:
        raise ValueError("no hypotheses to plot")
    n = len(hyps)
    ncols = min(n, 4) if ncols is None else max(1, min(int(ncols), n))
    nrows = -(-n // ncols)
    fig = new_figure((panel_size * ncols, panel_size * nrows + 0.4))
    axes = np.atleast_1d(fig.subplots(nrows, ncols, squeeze=False)).ravel()
    for rank, (h, ax) in enumerate(zip(hyps, axes), start=1):
        plot_hypothesis(
            h,
            ax,
            layout=layout,
            title=(
                f"#{rank}: p = {h.posterior:.3g}\n"
                f"{h.num_vertices} vertices, {len(h.edges)} edges, robot at "
                f"{h.vertex}/{h.arrival_edge}"
            ),
        )
    for ax in axes[n:]:
        ax.set_axis_off()
    if suptitle is not None:
        fig.suptitle(suptitle)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=120)
    return fig
