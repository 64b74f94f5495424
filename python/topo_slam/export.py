"""Hypotheses as other libraries' objects."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import networkx as nx

    from topo_slam._core import Hypothesis


def to_networkx(h: Hypothesis) -> nx.MultiGraph:
    """The map of ``h`` as a ``networkx.MultiGraph``.

    Nodes are the map's vertices, with ``degree`` (slots, explored or not), ``mean`` and
    ``count`` of the vertex measurements, and ``rotation``: per slot counter-clockwise, the
    twin ``(vertex, slot)`` or ``None``. Edges are keyed by their creation index, with
    ``slots`` ``((x, s), (w, t))``, ``mean`` and ``count``. The graph attribute ``state`` is
    ``(vertex, arrival_edge)``.
    """
    import networkx as nx

    g = nx.MultiGraph(state=(h.vertex, h.arrival_edge), log_posterior=h.log_posterior)
    slots, means, counts = h.slots, h.vertex_means, h.vertex_counts
    for x, row in enumerate(slots):
        g.add_node(x, degree=len(row), rotation=row, mean=means[x].copy(), count=int(counts[x]))
    edge_means, edge_counts = h.edge_means, h.edge_counts
    for e, (x, s, w, t) in enumerate(h.edges):
        g.add_edge(
            x,
            w,
            key=e,
            slots=((x, s), (w, t)),
            mean=edge_means[e].copy(),
            count=int(edge_counts[e]),
        )
    return g
