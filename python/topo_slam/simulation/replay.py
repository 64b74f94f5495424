"""A hypothesis's own path through its map, replayed from the walk.

Hypothesis vertices are numbered by first visit and the walk's motions fix the robot's
path through any hypothesis map, so a map can be paired with the world it was built in:
:func:`hypothesis_slips` finds the departures a leaf took (with wrong turns each leaf
follows a path of its own), :func:`hypothesis_correspondence` the world vertex and slot
offset of every map vertex, :func:`hypothesis_layout` every world vertex and edge each
map element stood for.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["hypothesis_correspondence", "hypothesis_layout", "hypothesis_slips"]


def _departure_offsets(deg: int) -> tuple[int, ...]:
    """Slot offsets a tracker with wrong turns tries at a vertex of degree ``deg``, in its
    order (docs/beyond-the-paper.md): ``beta``, ``beta + 1``, ``beta - 1``."""
    return (0,) if deg == 1 else (0, 1) if deg == 2 else (0, 1, -1)


# Departures the search of hypothesis_slips tries before it gives up (a few seconds).
_PATH_SEARCH_BUDGET = 200_000


def _measured(hypothesis, counts: str, means: str, rows: int, dim: int):
    """``(counts, means)`` of a hypothesis as lists, or ``(None, None)`` if it has none."""
    c, mu = getattr(hypothesis, counts, None), getattr(hypothesis, means, None)
    if c is None or mu is None:
        return None, None
    c = np.asarray(c, dtype=np.int64).reshape(-1)
    mu = np.asarray(mu, dtype=np.float64)
    if c.shape != (rows,) or mu.shape != (rows, dim):
        return None, None
    return c.tolist(), mu.tolist()


def _close(total: list[float], count: int, mean: list[float]) -> bool:
    """Whether ``total / count`` is ``mean`` up to rounding (a sum that overflowed passes)."""
    return all(
        not math.isfinite(t / count) or math.isclose(t / count, u, rel_tol=1e-9, abs_tol=1e-9)
        for t, u in zip(total, mean)
    )


def hypothesis_slips(hypothesis, walk, steps: int | None = None) -> np.ndarray:
    """The departure offsets ``hypothesis`` took in the first ``steps`` steps (default all).

    Step ``i`` of a leaf left its map vertex by slot ``(arrival + us[i] + d_i) mod deg``,
    ``d_i`` one of the departures a tracker with wrong turns tries (0; +1 at degree >= 2;
    -1 at degree >= 3; docs/beyond-the-paper.md). Every ``d_i`` is 0 for a tracker without
    wrong turns; with ``p_slip > 0`` each leaf follows a path of its own, which its map
    fixes: the path starts at ``(0, 0)``, leaves by explored slots only, meets the vertices
    and edges in the order they are numbered (each edge first departed by its ``(x, s)``
    end), ends in the hypothesis's state and, when the hypothesis has them (tracker leaves
    and ``simulation.TrueHypothesis`` do), gives every edge and vertex its measurement
    count and mean.

    Tried in turn: the walk's own slips (``walk.slips``, the wrong turns truly taken: the
    path of the true hypothesis), no wrong turns (the path of every leaf of a tracker
    without them), then a depth-first search over the departures (the walk's slip first,
    then table order), first among paths that arrive only at vertices of the degree the
    walk saw there (as the degree test keeps them), then among all. The first two take
    one pass, the third is fast in practice; the last may have to backtrack far and gives
    up (ValueError) after ``_PATH_SEARCH_BUDGET`` departures. Should two paths explain the
    map exactly (only with coinciding measurements), the first found is returned. Returns
    ``(steps,)`` int64, +1 (never -1) at degree 2; raises ValueError if no path explains
    the map.
    """
    slots = [list(row) for row in hypothesis.slots]
    edges = [tuple(int(x) for x in e) for e in hypothesis.edges]
    n, m = len(slots), len(edges)
    steps = len(walk) if steps is None else int(steps)
    if not 0 <= steps <= len(walk):
        raise ValueError(f"steps must be in 0..{len(walk)}, got {steps}")
    if n < 1:
        raise ValueError("the hypothesis has no vertex")
    us = [int(u) for u in walk.us[:steps]]
    degrees = [int(x) for x in walk.degrees[:steps]]
    true_slips = walk.slips
    prefer = [0] * steps if true_slips is None else [int(d) for d in true_slips[:steps]]
    edge_index: dict[tuple[int, int], int] = {}
    for e, (x, s, w, t) in enumerate(edges):
        edge_index[x, s] = e
        edge_index[w, t] = e
    ze = np.asarray(walk.edge_measurements, dtype=np.float64)[:steps].tolist()
    zv = np.asarray(walk.vertex_measurements, dtype=np.float64)[:steps].tolist()
    z0 = np.asarray(walk.initial_vertex_measurement, dtype=np.float64).tolist()
    d_e = len(ze[0]) if ze else 0
    e_want, e_mean = _measured(hypothesis, "edge_counts", "edge_means", m, d_e)
    v_want, v_mean = _measured(hypothesis, "vertex_counts", "vertex_means", n, len(z0))
    budget = [_PATH_SEARCH_BUDGET]

    def table(i: int, v: int) -> list[int]:
        """The departures at step ``i``: the walk's own slip first, then table order."""
        deg = len(slots[v])
        offsets = _departure_offsets(deg)
        first = [d for d in offsets if (d - prefer[i]) % deg == 0]
        return first + [d for d in offsets if d not in first]

    def search(choose, same_degree=False):
        """Depth-first search over ``choose(i, v)``'s departures: the offsets, or None.
        ``same_degree``: only arrivals at a vertex of the degree the walk saw there."""
        e_n, v_n = [0] * m, [1] + [0] * (n - 1)  # vertex 0 holds z_v0
        e_sum = [[0.0] * d_e for _ in range(m)]
        v_sum = [list(z0)] + [[0.0] * len(z0) for _ in range(n - 1)]

        def settled(want, have, total, means, x) -> bool:
            """The count not exceeded, and the mean right once the count is reached."""
            if want is None or have[x] < want[x]:
                return True
            return have[x] == want[x] and _close(total[x], have[x], means[x])

        # At map slot (v, a) having met n_seen vertices and m_seen edges; trail[i] is
        # (d, v, a, n_seen, m_seen, e, w, e's sum, w's sum) of step i as taken, before it;
        # tries[i] the departures left.
        v, a, n_seen, m_seen = 0, 0, 1, 0
        trail: list[tuple[int, ...]] = []
        tries = [choose(0, 0)[::-1]] if steps else []
        while True:
            i = len(trail)
            if i == steps:
                if (
                    (v, a) == (hypothesis.vertex, hypothesis.arrival_edge)
                    and (n_seen, m_seen) == (n, m)
                    and settled(v_want, v_n, v_sum, v_mean, 0)  # in case never arrived at
                    and (e_want is None or e_n == e_want)
                    and (v_want is None or v_n == v_want)
                ):
                    return np.array([step[0] for step in trail], dtype=np.int64)
            elif tries[i]:
                budget[0] -= 1
                if budget[0] < 0:
                    raise ValueError(
                        "could not find the hypothesis's path through its map: the search"
                        f" gave up after {_PATH_SEARCH_BUDGET} departures"
                    )
                d = tries[i].pop()
                beta = (a + us[i] + d) % len(slots[v])
                twin = slots[v][beta]
                if twin is None:
                    continue
                w, t = int(twin[0]), int(twin[1])
                e = edge_index.get((v, beta), m)
                new_edge = e == m_seen
                if e > m_seen or w > n_seen or (w == n_seen and not new_edge):
                    continue  # met out of order, or a new vertex by an old edge
                if new_edge and edges[e][:2] != (v, beta):
                    continue  # the edge was first departed by its other end
                if same_degree and len(slots[w]) != degrees[i]:
                    continue  # the degree test would have removed it
                trail.append((d, v, a, n_seen, m_seen, e, w, e_sum[e], v_sum[w]))
                e_n[e] += 1
                e_sum[e] = [x + y for x, y in zip(e_sum[e], ze[i])]
                v_n[w] += 1
                v_sum[w] = [x + y for x, y in zip(v_sum[w], zv[i])]
                v, a = w, t
                n_seen += w == n_seen
                m_seen += new_edge
                if settled(e_want, e_n, e_sum, e_mean, e) and settled(
                    v_want, v_n, v_sum, v_mean, w
                ):
                    if i + 1 < steps:
                        tries[i + 1 :] = [choose(i + 1, v)[::-1]]
                    continue
            # A dead end: undo the last step taken (the sums as they were, bit for bit).
            if not trail:
                return None
            _, v, a, n_seen, m_seen, e, w, e_sum[e], v_sum[w] = trail.pop()
            e_n[e] -= 1
            v_n[w] -= 1

    found = search(lambda i, v: table(i, v)[:1])  # the walk's own slips
    if found is None and any(prefer):
        found = search(lambda i, v: [0])  # no wrong turns
    if found is None:  # a leaf of a tracker with the degree test (the default)
        found = search(table, same_degree=True)
    if found is None:  # the degree test off
        found = search(table)
    if found is None:
        raise ValueError("the hypothesis's map does not explain the walk")
    return found


def hypothesis_correspondence(hypothesis, walk):
    """Replay ``walk``'s motions in ``hypothesis``'s map.

    Returns ``(world_vertex, slot_offset)``: per hypothesis vertex, the world vertex the
    robot truly was at when it first reached it, and the offset ``o`` such that hypothesis
    slot ``j`` was then world slot ``(o + j) mod deg``. Works for any leaf of a tracker
    that consumed the whole walk (the map fixes the path: start ``(0, 0)``, departure slot
    ``(arrival + u) mod deg``), and with wrong turns for the true hypothesis and the leaves
    whose own departures ``(arrival + u + d) mod deg`` :func:`hypothesis_slips` finds; the
    world side is the path truly driven (``walk.true_vertices``/``true_slots``, which
    include the walk's slips). Raises ValueError if the map does not explain the walk.
    """
    slots = hypothesis.slots
    tv, ts = walk.true_vertices, walk.true_slots
    offsets = hypothesis_slips(hypothesis, walk)
    v, a = 0, 0
    world_vertex = {0: int(tv[0])}
    offset = {0: int(ts[0])}
    for i, (u, d) in enumerate(zip(walk.us, offsets)):
        deg = len(slots[v])
        twin = slots[v][(a + int(u) + int(d)) % deg]
        if twin is None:
            raise ValueError(f"step {i + 1}: the hypothesis has no edge where the walk went")
        v, a = twin
        if v not in world_vertex:
            world_vertex[v] = int(tv[i + 1])
            offset[v] = (int(ts[i + 1]) - a) % len(slots[v])
    if (v, a) != (hypothesis.vertex, hypothesis.arrival_edge):
        raise ValueError("the replayed walk does not end in the hypothesis's state")
    n = len(slots)
    return (
        tuple(world_vertex.get(x, -1) for x in range(n)),
        tuple(offset.get(x, 0) for x in range(n)),
    )


def hypothesis_layout(hypothesis, world, walk, steps=None):
    """Where each vertex of ``hypothesis`` is in the world, by replaying the walk on it.

    Hypothesis vertices are numbered by first visit and the walk's motions determine the
    robot's path through any hypothesis map, so each map vertex can be paired with the
    world vertices the robot truly occupied whenever the hypothesis put it there. Returns
    ``(first, visits)``: ``first[x]`` the world vertex at the first visit of map vertex
    ``x`` (or -1 if the replay does not reach it), ``visits[x]`` the set of all of them.
    Also returns per map edge the set of world edges it stood for, as a third value.
    ``steps``: how many steps of the walk the hypothesis has seen (default: all).
    With wrong turns the map side follows the hypothesis's own departures
    (:func:`hypothesis_slips`) and the world side the path truly driven
    (``walk.slips``). Raises ValueError if the walk cannot be replayed on the map.
    """
    slots = hypothesis.slots
    n = len(slots)
    first = [-1] * n
    visits: list[set[int]] = [set() for _ in range(n)]
    edge_index = {}
    for i, (x, s, w, t) in enumerate(hypothesis.edges):
        edge_index[x, s] = i
        edge_index[w, t] = i
    edge_world: list[set[int]] = [set() for _ in hypothesis.edges]
    v, a = 0, 0
    tv, ts = walk.true_vertices, walk.true_slots
    first[0] = int(tv[0])
    visits[0].add(int(tv[0]))
    steps = len(walk) if steps is None else int(steps)
    offsets = hypothesis_slips(hypothesis, walk, steps)  # the map's departures
    true_slips = walk.slips  # the world's departures
    if true_slips is None:
        true_slips = np.zeros(steps, dtype=np.int64)
    for i in range(steps):
        deg = len(slots[v])
        beta = (a + int(walk.us[i]) + int(offsets[i])) % deg
        twin = slots[v][beta]
        if twin is None:
            raise ValueError(f"step {i + 1} leaves map vertex {v} by unexplored slot {beta}")
        wv = int(tv[i])
        wbeta = (int(ts[i]) + int(walk.us[i]) + int(true_slips[i])) % world.degree(wv)
        edge_world[edge_index[v, beta]].add(world.edge_id(wv, wbeta))
        v, a = twin
        if first[v] < 0:
            first[v] = int(tv[i + 1])
        visits[v].add(int(tv[i + 1]))
    return first, visits, edge_world
