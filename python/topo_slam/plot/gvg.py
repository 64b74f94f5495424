"""``plot_gvg``: an occupancy map with its Voronoi graph, and optionally a hypothesis's map
overlaid on it (matplotlib, imported when called)."""

from __future__ import annotations

import numpy as np

from topo_slam.plot.style import COLOURS, new_axes
from topo_slam.simulation.replay import hypothesis_correspondence

__all__ = ["plot_gvg"]


def _gvg_image(gvg) -> np.ndarray | None:
    """(H, W, 3) RGB picture of the grid: free, cleaned-away free, unknown, occupied."""
    occ, free = gvg.occupancy, gvg.free
    if occ is None and free is None:
        return None
    shape = (occ if occ is not None else free).shape
    img = np.empty(shape + (3,), dtype=np.float64)
    img[:] = COLOURS["unknown"]
    if occ is not None:
        occ = np.asarray(occ)
        known = occ > 0
        shade = 1.0 - 0.85 * np.clip(occ.astype(np.float64), 0, 100) / 100.0
        img[known] = shade[known, None]
        img[occ == 0] = COLOURS["cleaned"] if free is not None else COLOURS["free"]
    if free is not None:
        img[np.asarray(free)] = COLOURS["free"]
    return img


def plot_gvg(
    gvg,
    ax=None,
    hypothesis=None,
    *,
    walk=None,
    world_vertex=None,
    labels: bool = False,
    title: str | None = None,
    figsize=(8.0, 8.0),
    edge_width: float = 1.2,
):
    """Draw ``gvg`` (a ``topo_slam.gvg.GvgMap``) on its occupancy map; return the Axes.

    The map: free space white, free cells removed by the cleaning pale blue, unknown grey,
    occupied dark. The GVG: edges along their polylines, meet points as dots, dead ends as
    squares, vertices whose order was repaired in orange; ``labels`` writes vertex ids.

    ``hypothesis`` (a tracker leaf or ``simulation.TrueHypothesis``) is overlaid through
    the world vertex each of its vertices stands for: ``world_vertex`` if given, else the
    hypothesis's own ``world_vertex`` attribute, else replayed from ``walk`` (see
    ``topo_slam.simulation.hypothesis_correspondence``; exact, slot for slot). A hypothesis edge
    that matches a world edge is drawn along that edge's polyline (orange); one that does
    not (a wrong loop closure) as a dashed red line between the two places.

    Without ``ax`` a new figure (Agg canvas) is made; save it with ``ax.figure.savefig``.
    """
    from matplotlib.transforms import Affine2D

    ax = new_axes(ax, figsize)
    world = gvg.world
    positions = gvg.positions
    if positions is None:
        raise ValueError("plot_gvg needs vertex positions (a world saved without geometry)")
    positions = np.asarray(positions, dtype=np.float64)

    img = _gvg_image(gvg)
    if img is not None and gvg.extent() is not None:
        ox, oy, yaw = gvg.origin
        im = ax.imshow(img, extent=gvg.extent(), origin="upper", interpolation="nearest")
        if yaw:
            im.set_transform(Affine2D().rotate_around(ox, oy, yaw) + ax.transData)

    degrees = world.degrees()
    if gvg.polylines is not None:
        for pl in gvg.polylines:
            pl = np.asarray(pl)
            ax.plot(pl[:, 0], pl[:, 1], color=COLOURS["gvg_edge"], lw=edge_width, zorder=2)
    else:
        for x, _, w, _ in world.edges():
            p = positions[[x, w]]
            ax.plot(p[:, 0], p[:, 1], color=COLOURS["gvg_edge"], lw=edge_width, zorder=2)
    dead = degrees == 1
    ax.scatter(*positions[~dead].T, s=14, color=COLOURS["meet"], zorder=3, label="meet point")
    ax.scatter(
        *positions[dead].T,
        s=12,
        marker="s",
        color=COLOURS["dead_end"],
        zorder=3,
        label="dead end",
    )
    if gvg.repaired:
        rep = positions[list(gvg.repaired)]
        ax.scatter(
            *rep.T,
            s=60,
            facecolors="none",
            edgecolors=COLOURS["repaired"],
            lw=1.5,
            zorder=4,
            label="order repaired",
        )
    if labels:
        for x, (px, py) in enumerate(positions):
            ax.annotate(str(x), (px, py), fontsize=6, xytext=(2, 2), textcoords="offset points")

    if hypothesis is not None:
        _overlay_hypothesis(ax, gvg, hypothesis, walk, world_vertex)

    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    st = gvg.stats()
    ax.set_title(
        title
        if title is not None
        else f"GVG: {st['vertices']} vertices, {st['edges']} edges, {st['loops']} loops"
    )
    ax.legend(loc="upper right", fontsize=7, framealpha=0.8)
    return ax


def _overlay_hypothesis(ax, gvg, hyp, walk, world_vertex):
    world = gvg.world
    positions = np.asarray(gvg.positions, dtype=np.float64)
    offsets = None
    if world_vertex is None and walk is not None:
        world_vertex, offsets = hypothesis_correspondence(hyp, walk)
    if world_vertex is None:
        world_vertex = getattr(hyp, "world_vertex", None)
    if world_vertex is None:
        raise ValueError("overlaying a hypothesis needs world_vertex, or the walk to replay")
    wv = [int(v) for v in world_vertex]
    hyp_deg = [len(row) for row in hyp.slots]
    for x, v in enumerate(wv):
        if not 0 <= v < world.num_vertices or world.degree(v) != hyp_deg[x]:
            raise ValueError(f"hypothesis vertex {x} does not match world vertex {v}")

    # World edges between each pair of places, for matching without slot offsets.
    free_edges: dict[tuple[int, int], list[int]] = {}
    for e, (x, _, w, _) in enumerate(world.edges()):
        free_edges.setdefault((min(x, w), max(x, w)), []).append(e)

    ok_label = wrong_label = True
    for x, s, w, t in hyp.edges:
        X, W = wv[x], wv[w]
        e = None
        if offsets is not None:
            ws = (offsets[x] + s) % world.degree(X)
            if world.rotation[X][ws] == (W, (offsets[w] + t) % world.degree(W)):
                e = world.edge_id(X, ws)
        else:
            cands = free_edges.get((min(X, W), max(X, W)), [])
            if cands:
                e = cands.pop(0)
        if e is not None and gvg.polylines is not None:
            pl = np.asarray(gvg.polylines[e])
            ax.plot(
                pl[:, 0],
                pl[:, 1],
                color=COLOURS["hyp_edge"],
                lw=3.5,
                alpha=0.55,
                zorder=1.5,
                label="hypothesis edge" if ok_label else None,
            )
            ok_label = False
        else:
            p = positions[[X, W]]
            ax.plot(
                p[:, 0],
                p[:, 1],
                color=COLOURS["wrong_closure"],
                lw=1.5,
                ls="--",
                zorder=4,
                label="wrong closure" if wrong_label else None,
            )
            wrong_label = False
    ax.scatter(
        *positions[wv].T,
        s=40,
        facecolors="none",
        edgecolors=COLOURS["hyp_edge"],
        lw=1.2,
        zorder=4,
        label="hypothesis vertex",
    )
    here = positions[wv[int(hyp.vertex)]]
    ax.scatter(
        [here[0]],
        [here[1]],
        s=160,
        marker="*",
        color=COLOURS["wrong_closure"],
        zorder=5,
        label="robot",
    )
