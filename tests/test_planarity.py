"""Edge-ordered planarity: MODEL.md section 4.3, paper section V.C and Fig. 2.

Sources of truth, none of them the Rust engine:

- networkx: an ``nx.PlanarEmbedding`` of the explored half-edges, every edge subdivided
  twice (x - h(x, s) - h(w, t) - w) so that parallel edges and self-loops become a simple
  graph while each vertex keeps its counter-clockwise order of explored slots;
  ``check_structure()`` (Euler per component) and networkx's own face traversal give
  planarity and genus. A second embedding keeps every stub as a pendant vertex instead of
  skipping it (MODEL: stubs are pendant and keep their place in the cyclic order).
- ``tests/reference.py``'s pure-Python ``is_planar`` (one connected map), applied per
  connected component.
- Hand derivations, written out next to each case.
- In the hypothesis tree, the incremental test (same face, MODEL 4.3) against the full
  check of every leaf of the same run with the test switched off.
"""

import math
from collections import Counter

import networkx as nx
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import topo_slam
from tests.reference_planarity import closed_face_lengths
from tests.reference_planarity import is_planar as ref_is_planar
from topo_slam.simulation import (
    random_planar_world,
    random_walk,
    random_world,
    true_hypothesis,
)

# --------------------------------------------------------------------------------------
# Rotation systems as half-edge labels
# --------------------------------------------------------------------------------------
#
# ``rows[x]`` lists, counter-clockwise, a label per slot of x: None (a stub) or a half-edge
# id h whose twin is h ^ 1. Easy to edit (drop an edge, insert a stub, take a union);
# ``slots_of`` turns it into the ``Hypothesis.slots`` form.


def slots_of(rows):
    where = {}
    for x, row in enumerate(rows):
        for s, h in enumerate(row):
            if h is not None:
                where[h] = (x, s)
    return tuple(tuple(None if h is None else where[h ^ 1] for h in row) for row in rows)


def labels_of(slots):
    label, nxt = {}, 0
    for x, row in enumerate(slots):
        for s, twin in enumerate(row):
            if twin is not None and (x, s) not in label:
                label[(x, s)], label[tuple(twin)] = nxt, nxt + 1
                nxt += 2
    return [
        [None if t is None else label[(x, s)] for s, t in enumerate(row)]
        for x, row in enumerate(slots)
    ]


def union(a, b):
    """Disjoint union of two label forms (b's vertices and half-edges renumbered)."""
    shift = 2 + max([h for row in a for h in row if h is not None], default=-1)
    shift += shift % 2
    return [list(r) for r in a] + [[None if h is None else h + shift for h in r] for r in b]


def relabel(slots, perm, shifts, mirror):
    """Same map, other names: vertex x becomes perm[x], slot s of x becomes
    (s + shifts[x]) mod deg (another first mapped edge), and with ``mirror`` every cyclic
    order is reversed (the mirror image). None changes the genus."""
    n = len(slots)

    def new_slot(x, s):
        d = len(slots[x])
        s = (s + shifts[x]) % d
        return (d - 1 - s) if mirror else s

    out = [None] * n
    for x, row in enumerate(slots):
        new_row = [None] * len(row)
        for s, twin in enumerate(row):
            if twin is not None:
                w, t = twin
                new_row[new_slot(x, s)] = (int(perm[w]), new_slot(w, t))
        out[int(perm[x])] = tuple(new_row)
    return tuple(out)


def explored_edges(slots):
    return [
        (x, s, *t) for x, row in enumerate(slots) for s, t in enumerate(row) if t and (x, s) < t
    ]


def without_edge(slots, x, s):
    rows = [list(r) for r in slots]
    w, t = rows[x][s]
    rows[x][s] = rows[w][t] = None
    return tuple(tuple(r) for r in rows)


# --------------------------------------------------------------------------------------
# networkx as the source of truth
# --------------------------------------------------------------------------------------


def nx_embedding(slots, stubs_as_pendants=False):
    """Explored half-edges of ``slots``, every edge subdivided twice, as a PlanarEmbedding.

    Edge (x, s)-(w, t) becomes x - h(x, s) - h(w, t) - w; x keeps the counter-clockwise
    order of its slots (h-vertices have degree 2, so their order is trivial); subdivision
    changes neither the faces nor V - E + F. Stubs are skipped, or with
    ``stubs_as_pendants`` each becomes a pendant vertex in its place in the order. Every
    vertex is a node, also one with no explored slot.
    """
    g = nx.PlanarEmbedding()
    for x, row in enumerate(slots):
        g.add_node(("v", x))
        prev = None
        for s, twin in enumerate(row):
            if twin is None and not stubs_as_pendants:
                continue
            node = ("h", x, s) if twin is not None else ("stub", x, s)
            # cw=prev inserts the new half-edge counter-clockwise next to prev.
            if prev is None:
                g.add_half_edge(("v", x), node)
            else:
                g.add_half_edge(("v", x), node, cw=prev)
            prev = node
    for x, row in enumerate(slots):
        for s, twin in enumerate(row):
            if twin is None:
                if stubs_as_pendants:
                    g.add_half_edge(("stub", x, s), ("v", x))
                continue
            w, t = twin
            g.add_half_edge(("h", x, s), ("v", x))
            g.add_half_edge(("h", x, s), ("h", w, t), cw=("v", x))
    return g


def nx_planar(g):
    try:
        g.check_structure()
    except nx.NetworkXException:
        return False
    return True


def nx_genus(g):
    """Sum over components of (2 - V + E - F) / 2, faces from networkx's traverse_face;
    isolated nodes (lone vertices) are spheres and are left out."""
    marked = set()
    faces = 0
    for v in g:
        for w in g.neighbors_cw_order(v):
            if (v, w) not in marked:
                faces += 1
                g.traverse_face(v, w, marked)
    isolated = sum(1 for v in g if g.out_degree(v) == 0)
    comps = nx.number_connected_components(nx.Graph(g)) - isolated
    nodes = g.number_of_nodes() - isolated
    twice = 2 * comps - nodes + g.number_of_edges() // 2 - faces
    assert twice % 2 == 0 and twice >= 0
    return twice // 2


def reference_planar(slots):
    """tests/reference.py's is_planar, which assumes one connected map, per component."""
    n = len(slots)
    parent = list(range(n))

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for x, _, w, _ in explored_edges(slots):
        parent[find(x)] = find(w)
    comps = {}
    for x in range(n):
        comps.setdefault(find(x), []).append(x)
    for members in comps.values():
        new = {x: i for i, x in enumerate(members)}
        sub = [[None if t is None else (new[t[0]], t[1]) for t in slots[x]] for x in members]
        if not ref_is_planar(sub):
            return False
    return True


# --------------------------------------------------------------------------------------
# Random rotation systems: planar and not, parallel edges, self-loops, stubs
# --------------------------------------------------------------------------------------


def random_multigraph_labels(rng, n, m):
    rows = [[] for _ in range(n)]
    for e in range(m):
        x, y = (int(v) for v in rng.integers(n, size=2))
        rows[x].append(2 * e)
        rows[y].append(2 * e + 1)
    return [[r[i] for i in rng.permutation(len(r))] for r in rows]


def random_complete_labels(rng):
    kind = int(rng.integers(5))
    if kind == 4:
        # A dense simple graph (often not planar even as a graph: K5, K3,3 minors).
        n = int(rng.integers(5, 8))
        pairs = [(x, y) for x in range(n) for y in range(x + 1, n) if rng.random() < 0.75]
        rows = [[] for _ in range(n)]
        for e, (x, y) in enumerate(pairs):
            rows[x].append(2 * e)
            rows[y].append(2 * e + 1)
        return [[r[i] for i in rng.permutation(len(r))] for r in rows]
    if kind == 0:
        # Any multigraph, possibly disconnected, slots in random order.
        return random_multigraph_labels(rng, int(rng.integers(1, 7)), int(rng.integers(0, 10)))
    if kind == 1:
        # Connected, often dense enough to hold a K5 or K3,3 subdivision.
        n = int(rng.integers(1, 8))
        loops = bool(rng.integers(2)) or n == 1
        m = int(rng.integers(max(n - 1, 1), 3 * n + 2))
        return labels_of(random_world(rng, n, m, allow_self_loops=loops).rotation)
    n = int(rng.integers(1, 9))
    loops = bool(rng.integers(2)) or n == 1
    world = random_planar_world(
        rng,
        n,
        extra_edges=int(rng.integers(0, 6)),
        allow_parallel=bool(rng.integers(2)),
        allow_self_loops=loops,
    )
    rows = labels_of(world.rotation)
    if kind == 3:
        # Planar, then one vertex's order disturbed: often no longer planar.
        x = int(rng.integers(n))
        if len(rows[x]) >= 3:
            if rng.integers(2):
                rows[x].reverse()
            else:
                i, j = rng.choice(len(rows[x]), size=2, replace=False)
                rows[x][i], rows[x][j] = rows[x][j], rows[x][i]
    return rows


def random_case(rng):
    """A random rotation system in slots form, partially explored."""
    rows = random_complete_labels(rng)
    if rng.random() < 0.2:
        rows = union(rows, random_complete_labels(rng))
    # Unexplore some edges: both of their slots stay, as stubs.
    p_drop = float(rng.choice([0.0, 0.0, 0.15, 0.4]))
    dropped = {h for r in rows for h in r if h is not None and h % 2 == 0 and rng.random() < p_drop}
    rows = [[None if h is None or (h & ~1) in dropped else h for h in r] for r in rows]
    # Extra stubs at random places in the cyclic orders.
    for _ in range(int(rng.integers(0, 4))):
        x = int(rng.integers(len(rows)))
        rows[x].insert(int(rng.integers(len(rows[x]) + 1)), None)
    if rng.random() < 0.05:
        rows.insert(int(rng.integers(len(rows) + 1)), [None] * int(rng.integers(0, 3)))
        rows = [list(r) for r in rows]
    return slots_of(rows)


def check_against_networkx_and_reference(slots):
    """Returns (planar, genus) after checking every source agrees."""
    g = topo_slam.genus(slots)
    planar = topo_slam.is_planar(slots)
    assert planar == (g == 0)
    emb = nx_embedding(slots)
    assert nx_planar(emb) == planar, slots
    assert nx_genus(emb) == g, slots
    pend = nx_embedding(slots, stubs_as_pendants=True)
    assert nx_planar(pend) == planar, slots
    assert nx_genus(pend) == g, slots
    assert reference_planar(slots) == planar, slots
    return planar, g


# --------------------------------------------------------------------------------------
# 1-2. Full check against networkx and the reference
# --------------------------------------------------------------------------------------


def test_genus_matches_networkx_and_reference_on_random_rotation_systems():
    rng = np.random.default_rng(20090101)
    counts = Counter()
    for _ in range(3000):
        slots = random_case(rng)
        planar, g = check_against_networkx_and_reference(slots)
        has_stub = any(t is None for row in slots for t in row)
        has_loop = any(x == w for x, _, w, _ in explored_edges(slots))
        pairs = Counter(tuple(sorted((x, w))) for x, _, w, _ in explored_edges(slots) if x != w)
        counts["planar" if planar else "nonplanar"] += 1
        counts[f"genus{min(g, 3)}"] += 1
        counts[("stubs", planar)] += has_stub
        counts[("loops", planar)] += has_loop
        counts[("parallel", planar)] += any(c > 1 for c in pairs.values())
        # Graph planarity is necessary for edge-ordered planarity (not sufficient:
        # Fig. 2b); counted to show both kinds of non-planar map occur.
        graph_planar = nx.check_planarity(nx.Graph(nx_embedding(slots)))[0]
        assert graph_planar or not planar
        counts["fig2b_like"] += graph_planar and not planar
        counts["graph_nonplanar"] += not graph_planar

        # Renaming vertices, moving slot 0, mirroring: the genus is the same.
        perm = rng.permutation(len(slots))
        shifts = [int(rng.integers(max(len(r), 1))) for r in slots]
        assert topo_slam.genus(relabel(slots, perm, shifts, bool(rng.integers(2)))) == g
        # Adding an edge raises the genus by 0 or 1, so removing one lowers it by 0 or 1.
        edges = explored_edges(slots)
        if edges:
            x, s, _, _ = edges[int(rng.integers(len(edges)))]
            assert topo_slam.genus(without_edge(slots, x, s)) in (g, g - 1)
    print(dict(counts))
    # Both outcomes, in good numbers, with each awkward feature.
    assert counts["planar"] >= 900 and counts["nonplanar"] >= 900, counts
    assert counts["genus2"] >= 100 and counts["genus3"] >= 20, counts
    assert counts["fig2b_like"] >= 200 and counts["graph_nonplanar"] >= 50, counts
    for feature in ("stubs", "loops", "parallel"):
        assert counts[(feature, True)] >= 150 and counts[(feature, False)] >= 150, counts


@st.composite
def rotation_systems(draw):
    n = draw(st.integers(1, 5))
    m = draw(st.integers(0, 7))
    ends = draw(
        st.lists(st.tuples(st.integers(0, n - 1), st.integers(0, n - 1)), min_size=m, max_size=m)
    )
    rows = [[] for _ in range(n)]
    for e, (x, y) in enumerate(ends):
        rows[x].append(2 * e)
        rows[y].append(2 * e + 1)
    rows = [list(draw(st.permutations(r))) for r in rows]
    unexplored = draw(st.sets(st.integers(0, max(m - 1, 0)), max_size=m))
    rows = [[None if h // 2 in unexplored else h for h in r] for r in rows]
    for r in rows:
        for _ in range(draw(st.integers(0, 2))):
            r.insert(draw(st.integers(0, len(r))), None)
    return slots_of(rows)


@given(rotation_systems())
def test_genus_matches_networkx_and_reference_property(slots):
    check_against_networkx_and_reference(slots)


# --------------------------------------------------------------------------------------
# 3. Incremental test in the tree == full check of every leaf
# --------------------------------------------------------------------------------------


def expected_created_and_degree_pruned(parent, u, delta, allow_self_loops, degree_test):
    """MODEL 3 and 4.1, counted from the parent's map alone."""
    slots, v = parent.slots, parent.vertex
    beta = (parent.arrival_edge + u) % len(slots[v])
    if slots[v][beta] is not None:
        w, _ = slots[v][beta]
        return 1, int(degree_test and len(slots[w]) != delta)
    created, degree_pruned = 1, 0  # the new vertex has delta slots: never pruned
    for x, row in enumerate(slots):
        if x == v and not allow_self_loops:
            continue
        for a, twin in enumerate(row):
            if twin is None and (x, a) != (v, beta):
                created += 1
                degree_pruned += degree_test and len(row) != delta
    return created, degree_pruned


def closure_parent_map(h):
    """If leaf ``h`` is a loop closure made at this step, its parent's map; else None.

    The arrival edge of a closure child is new (count 1) and ends at an old vertex (count
    >= 2); a move has count >= 2 on its edge, a new vertex count 1."""
    x, a = h.vertex, h.arrival_edge
    (e,) = [i for i, (p, q, r, s) in enumerate(h.edges) if (x, a) in ((p, q), (r, s))]
    if h.edge_counts[e] != 1 or h.vertex_counts[x] < 2:
        return None
    return without_edge(h.slots, x, a)


def run_twice(walk, gate, allow_self_loops, totals, degree_test=True, max_leaves=2000):
    def tracker(planarity):
        return topo_slam.TopoSlam(
            walk.initial_degree,
            walk.initial_vertex_measurement,
            edge_noise=0.01,
            vertex_noise=0.01,
            gate=gate,
            posterior_threshold=0.0,
            allow_self_loops=allow_self_loops,
            degree_test=degree_test,
            planarity=planarity,
        )

    on, off = tracker(True), tracker(False)
    on_leaves = on.hypotheses()
    for u, delta, z_e, z_v in walk.steps():
        exp_created = exp_degree = 0
        for p in on_leaves:
            c, d = expected_created_and_degree_pruned(p, u, delta, allow_self_loops, degree_test)
            exp_created += c
            exp_degree += d

        r_off = off.step(u, delta, z_e, z_v)
        off_leaves = off.hypotheses()
        planar_off = [h for h in off_leaves if topo_slam.is_planar(h.slots)]
        # The on-run's parents are the planar off-parents; their closures that passed the
        # degree test and the gate, and only those, meet the planarity test.
        exp_pruned = accepted = 0
        for h in off_leaves:
            parent = closure_parent_map(h)
            if parent is None or not topo_slam.is_planar(parent):
                continue
            if topo_slam.is_planar(h.slots):
                accepted += 1
            else:
                exp_pruned += 1
        try:
            r_on = on.step(u, delta, z_e, z_v)
        except topo_slam.TrackingLost:
            assert not planar_off
            totals["lost"] += 1
            return
        on_leaves = on.hypotheses()

        # (b) incremental == (a) full, leaf for leaf (with multiplicity and likelihood).
        assert {h.key() for h in on_leaves} == {h.key() for h in planar_off}
        assert Counter((h.key(), h.log_likelihood) for h in on_leaves) == Counter(
            (h.key(), h.log_likelihood) for h in planar_off
        )
        # Reports.
        for r, leaves in ((r_on, on_leaves), (r_off, off_leaves)):
            assert r.leaves == len(leaves)
            assert r.pruned_posterior == 0
            assert (
                r.created
                == r.pruned_degree
                + r.pruned_gate
                + r.pruned_planarity
                + r.pruned_posterior
                + r.leaves
            )
            if gate is None:
                assert r.pruned_gate == 0
        assert r_off.pruned_planarity == 0
        assert r_on.pruned_planarity == exp_pruned
        assert r_on.created == exp_created and r_on.pruned_degree == exp_degree
        assert r_on.created <= r_off.created
        assert r_on.pruned_degree <= r_off.pruned_degree
        assert r_on.pruned_gate <= r_off.pruned_gate
        totals["steps"] += 1
        totals["closures_tested"] += exp_pruned + accepted
        totals["closures_rejected"] += exp_pruned
        if len(off_leaves) > max_leaves:
            totals["stopped_early"] += 1
            return


def test_incremental_planarity_matches_full_check_in_the_tree():
    rng = np.random.default_rng(2009)
    totals = Counter()
    for case in range(48):
        world_loops = bool(case % 2)
        allow_self_loops = bool((case // 2) % 2)
        gate = None if (case // 4) % 2 else 16.0
        n = int(rng.integers(2, 6))
        if (case // 8) % 2:
            world = random_planar_world(
                rng, n, extra_edges=int(rng.integers(1, 4)), allow_self_loops=world_loops
            )
            totals["planar_worlds"] += 1
        else:
            world = random_world(rng, n, int(rng.integers(n, n + 4)), allow_self_loops=world_loops)
        totals["nonplanar_worlds"] += not world.is_planar()
        walk = random_walk(world, int(rng.integers(10, 22)), rng)
        run_twice(walk, gate, allow_self_loops, totals)
    # Without the degree test every unexplored slot is a candidate: many more closures.
    for case in range(8):
        world = random_world(rng, 4, int(rng.integers(4, 8)), allow_self_loops=bool(case % 2))
        totals["nonplanar_worlds"] += not world.is_planar()
        walk = random_walk(world, 12, rng, policy="no_reversal")
        run_twice(walk, None, bool((case // 2) % 2), totals, degree_test=False, max_leaves=1500)
    assert totals["nonplanar_worlds"] >= 10, totals
    assert totals["closures_rejected"] >= 500, totals
    assert totals["closures_tested"] - totals["closures_rejected"] >= 500, totals
    print(dict(totals))


# --------------------------------------------------------------------------------------
# 4. The test never prunes the truth on a planar world
# --------------------------------------------------------------------------------------


def planar_walks(seed, cases=30):
    """``(world, walk, allow_self_loops)``: random planar worlds of 2-7 places, self-loops
    allowed in every other one, and a walk of 10-24 steps in each."""
    rng = np.random.default_rng(seed)
    for case in range(cases):
        allow_self_loops = bool(case % 2)
        world = random_planar_world(
            rng,
            int(rng.integers(2, 8)),
            extra_edges=int(rng.integers(0, 4)),
            allow_self_loops=allow_self_loops,
        )
        yield world, random_walk(world, int(rng.integers(10, 25)), rng), allow_self_loops


def test_planarity_keeps_the_true_hypothesis_on_planar_worlds():
    pruned = steps = 0
    for world, walk, allow_self_loops in planar_walks(7):
        assert world.is_planar()
        slam = topo_slam.TopoSlam(
            walk.initial_degree,
            walk.initial_vertex_measurement,
            edge_noise=0.01,
            vertex_noise=0.01,
            gate=None,
            posterior_threshold=0.0,
            allow_self_loops=allow_self_loops,
            planarity=True,
        )
        for k, step in enumerate(walk.steps(), start=1):
            report = slam.step(*step)
            pruned += report.pruned_planarity
            steps += 1
            leaves = slam.hypotheses()
            assert true_hypothesis(world, walk, k).key() in {h.key() for h in leaves}
            assert all(topo_slam.is_planar(h.slots) for h in leaves)
            # A sample through the pure-Python check too (the maps are connected).
            assert all(ref_is_planar(h.slots) for h in leaves[:: max(1, len(leaves) // 20)])
            if len(leaves) > 2000:
                break
    print(f"steps={steps} pruned_planarity={pruned}")
    assert pruned >= 200  # the test did real work


# --------------------------------------------------------------------------------------
# 4b. The face test (docs/model.md 8.14): closed faces, and the truth keeps passing
# --------------------------------------------------------------------------------------


def nx_closed_face_lengths(slots):
    """The closed faces' lengths from networkx: faces of the embedding with every stub a
    pendant vertex in its place that visit no stub, counted in the map's half-edges (the
    middle edge h(x, s) -> h(w, t) of each subdivided edge)."""
    g = nx_embedding(slots, stubs_as_pendants=True)
    marked = set()
    lengths = []
    for v in g:
        for w in g.neighbors_cw_order(v):
            if (v, w) in marked:
                continue
            nodes = g.traverse_face(v, w, marked)
            if any(n[0] == "stub" for n in nodes):
                continue
            pairs = zip(nodes, nodes[1:] + nodes[:1])
            lengths.append(sum(1 for a, b in pairs if a[0] == "h" and b[0] == "h"))
    return lengths


@given(rotation_systems())
def test_closed_faces_match_networkx_property(slots):
    assert sorted(closed_face_lengths(slots)) == sorted(nx_closed_face_lengths(slots))


def test_a_worlds_face_lengths_are_its_closed_faces():
    rng = np.random.default_rng(11)
    for case in range(40):
        make = random_planar_world if case % 2 else random_world
        n = int(rng.integers(1, 9))
        world = (
            make(rng, n, extra_edges=int(rng.integers(0, 4)), allow_self_loops=True)
            if make is random_planar_world
            else make(rng, n, n - 1 + int(rng.integers(0, 4)) + (n == 1), allow_self_loops=True)
        )
        slots = [[world.twin(x, s) for s in range(world.degree(x))] for x in range(n)]
        lengths = world.face_lengths()
        assert sorted(lengths) == sorted(closed_face_lengths(slots))
        assert sum(lengths) == 2 * world.num_edges


def test_the_face_test_keeps_the_true_hypothesis_on_planar_worlds():
    """With the world's shortest face as ``min_face`` the truth is a leaf at every step, and
    every leaf's closed faces are that long; the test prunes maps planarity keeps."""
    extra = steps = 0
    for world, walk, allow_self_loops in planar_walks(5):
        min_face = min(world.face_lengths())
        options = dict(
            edge_noise=0.01,
            vertex_noise=0.01,
            gate=None,
            posterior_threshold=0.0,
            allow_self_loops=allow_self_loops,
        )
        start = (walk.initial_degree, walk.initial_vertex_measurement)
        slam = topo_slam.TopoSlam(*start, min_face=min_face, **options)
        plain = topo_slam.TopoSlam(*start, **options)
        for k, step in enumerate(walk.steps(), start=1):
            extra += slam.step(*step).pruned_planarity - plain.step(*step).pruned_planarity
            steps += 1
            leaves = slam.hypotheses()
            assert true_hypothesis(world, walk, k).key() in {h.key() for h in leaves}
            assert all(
                min(closed_face_lengths(h.slots), default=min_face) >= min_face for h in leaves
            )
            if len(plain) > 2000:
                break
    print(f"steps={steps} pruned by the face test={extra}")
    assert extra >= 100  # the test did real work


@pytest.mark.parametrize(
    "options, error",
    [
        (dict(min_face=0), ValueError),
        (dict(min_face=3, planarity=False), ValueError),
        (dict(min_face=-1), ValueError),
        (dict(min_face=2**40), ValueError),
        (dict(min_face=2.5), TypeError),
        (dict(min_face="3"), TypeError),
    ],
)
def test_bad_min_face_is_refused_by_name(options, error):
    with pytest.raises(error, match="min_face"):
        topo_slam.TopoSlam(3, [1.0], edge_noise=0.01, vertex_noise=0.01, **options)


# --------------------------------------------------------------------------------------
# 5. Paper Fig. 2: planar as a graph, but not with its edge order
# --------------------------------------------------------------------------------------


def slots_from_orders(orders):
    """Simple graph given by each vertex's neighbours in counter-clockwise order."""
    pos = {(x, y): s for x, nbrs in enumerate(orders) for s, y in enumerate(nbrs)}
    return tuple(tuple((y, pos[(y, x)]) for y in nbrs) for x, nbrs in enumerate(orders))


def orders_from_drawing(coords, edges):
    """Counter-clockwise neighbour order of a straight-line drawing."""
    nbrs = [[] for _ in coords]
    for x, y in edges:
        nbrs[x].append(y)
        nbrs[y].append(x)

    def angle(x, y):
        return math.atan2(coords[y][1] - coords[x][1], coords[y][0] - coords[x][0])

    return [sorted(ys, key=lambda y, x=x: angle(x, y)) for x, ys in enumerate(nbrs)]


def test_fig2_edge_order_decides_planarity():
    # K4 drawn with vertex 0 in the middle of the triangle 1, 2, 3: no two segments cross,
    # so (a) is planar with its edge order. (b) reverses the cyclic order at vertex 0 only.
    # V = 4, E = 6, so V - E + F = 2 - 2g means F = 4 - 2g is even; (b) is not the
    # planar order (see below), so F = 2 and its genus is 1.
    coords = [(0.0, 0.0), (0.0, 1.0), (-0.87, -0.5), (0.87, -0.5)]
    k4 = [(0, 1), (0, 2), (0, 3), (1, 2), (2, 3), (3, 1)]
    orders_a = orders_from_drawing(coords, k4)
    orders_b = [list(reversed(orders_a[0]))] + orders_a[1:]
    a, b = slots_from_orders(orders_a), slots_from_orders(orders_b)
    graph = nx.Graph(k4)
    for slots in (a, b):
        assert nx.is_isomorphic(nx.Graph([(x, w) for x, _, w, _ in explored_edges(slots)]), graph)
    assert nx.check_planarity(graph)[0]  # planar in the ordinary sense: both are
    assert topo_slam.is_planar(a) and topo_slam.genus(a) == 0
    assert not topo_slam.is_planar(b) and topo_slam.genus(b) == 1
    assert nx_planar(nx_embedding(a)) and not nx_planar(nx_embedding(b))
    assert ref_is_planar(a) and not ref_is_planar(b)
    # The first mapped edge (slot 0) is arbitrary: every choice at every vertex agrees.
    for shifts in np.ndindex(3, 3, 3, 3):
        for mirror in (False, True):
            assert topo_slam.is_planar(relabel(a, range(4), shifts, mirror))
            assert topo_slam.genus(relabel(b, range(4), shifts, mirror)) == 1


def test_fig2_with_parallel_edges():
    # Theta graph: three parallel edges e0, e1, e2 between vertices 0 (left) and 1 (right),
    # drawn as bottom, middle and top arcs. Counter-clockwise at 0: e0, e1, e2; at 1:
    # e2, e1, e0, i.e. the reverse. With 3 edges there are only two cyclic orders at 1;
    # the other one (the same order as at 0) gives V - E + F = 2 - 3 + F even, F < 3, so
    # F = 1 and genus 1. Again the graph itself is planar.
    drawn = slots_of([[0, 2, 4], [5, 3, 1]])
    same = slots_of([[0, 2, 4], [1, 3, 5]])
    assert topo_slam.genus(drawn) == 0
    assert topo_slam.genus(same) == 1
    for slots in (drawn, same):
        check_against_networkx_and_reference(slots)


# --------------------------------------------------------------------------------------
# 6. Hand cases
# --------------------------------------------------------------------------------------

# One vertex, two self-loops. Interleaved (0-2, 1-3): tracing phi gives the single face
# 0 -> 3 -> 2 -> 1 -> 0, so V - E + F = 1 - 2 + 1 = 0: genus 1. Nested (0-1, 2-3): faces
# {0, 2}, {1}, {3}, V - E + F = 1 - 2 + 3 = 2: planar.
INTERLEAVED = [[0, 2, 1, 3]]
NESTED = [[0, 1, 2, 3]]


@pytest.mark.parametrize("rows, genus", [(INTERLEAVED, 1), (NESTED, 0)])
def test_bouquet_of_two_loops(rows, genus):
    slots = slots_of(rows)
    assert topo_slam.genus(slots) == genus
    check_against_networkx_and_reference(slots)
    # Stubs anywhere between them change nothing: every way to insert one or two.
    d = len(rows[0])
    for i in range(d + 1):
        for j in range(i, d + 2):
            row = list(rows[0])
            row.insert(i, None)
            row.insert(j, None)
            assert topo_slam.genus(slots_of([row])) == genus
            assert topo_slam.genus(slots_of([row[:j] + row[j + 1 :]])) == genus


def test_two_parallel_edges_in_both_orders_are_planar():
    # With two slots a vertex has only one cyclic order; V - E + F = 2 - 2 + 2.
    for rows in ([[0, 2], [1, 3]], [[0, 2], [3, 1]]):
        slots = slots_of(rows)
        assert topo_slam.genus(slots) == 0
        check_against_networkx_and_reference(slots)
        assert topo_slam.genus(slots_of([[None, 0, None, 2], [3, None, 1]])) == 0


def test_lone_vertices_and_stubs():
    for slots in ([[None]], [[None, None, None]], [], [[]], [[None, None], [None]]):
        assert topo_slam.genus(slots) == 0 and topo_slam.is_planar(slots)
    # A lone vertex beside an edge; a vertex whose edges are all unexplored.
    assert topo_slam.is_planar(slots_of([[None, None], [0, None], [None, 1]]))
    assert topo_slam.is_planar(slots_of([[None, None, None], [None], [None]]))


def test_disconnected_components():
    k4 = slots_from_orders(
        orders_from_drawing(
            [(0.0, 0.0), (0.0, 1.0), (-0.87, -0.5), (0.87, -0.5)],
            [(0, 1), (0, 2), (0, 3), (1, 2), (2, 3), (3, 1)],
        )
    )
    k4_twisted = slots_from_orders([[1, 3, 2]] + [list(y for y, _ in r) for r in k4[1:]])
    assert topo_slam.genus(k4_twisted) == 1
    planar_parts = [NESTED, [[0, 2], [1, 3]], labels_of(k4), [[0], [1, None]]]
    all_planar = planar_parts[0]
    for part in planar_parts[1:]:
        all_planar = union(all_planar, part)
    all_planar = slots_of(all_planar)
    # Each component planar: V - E + F = 2 per component, so genus 0 (the connected-map
    # formula V - E + F = 2 on the whole would wrongly say no).
    assert topo_slam.genus(all_planar) == 0
    check_against_networkx_and_reference(all_planar)
    # A planar and a genus-1 component: genera add.
    for rows, genus in (
        (union(NESTED, INTERLEAVED), 1),
        (union(labels_of(k4), labels_of(k4_twisted)), 1),
        (union(INTERLEAVED, labels_of(k4_twisted)), 2),
        (union(union(INTERLEAVED, [[None]]), INTERLEAVED), 2),
    ):
        slots = slots_of(rows)
        assert topo_slam.genus(slots) == genus
        assert not topo_slam.is_planar(slots)
        check_against_networkx_and_reference(slots)


# --------------------------------------------------------------------------------------
# 7. Bad input
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "slots",
    [
        [[(0, 0)]],  # own twin
        [[(0, 1), (0, 1)]],  # (0, 1) not twinned back
        [[(0, 1), None]],  # not involutive
        [[(1, 0), (1, 0)], [(0, 0)]],  # two slots claim one twin
        [[(1, 0)]],  # vertex out of range
        [[(1, 5)], [(0, 0)]],  # slot out of range
        [[(0, 2), (0, 0)]],  # slot out of range at the same vertex
        [[(1, 0)], [(0, 0), (0, 0)]],
        [[(-1, 0)]],  # negative
        [[(0, -1), (0, 0)]],
        [[(0, 1.5), (0, 0)]],  # not ints
        [[("0", 1), (0, 0)]],
        [[(0, 1, 2), (0, 0)]],  # not a pair
        [[(0,), (0, 0)]],
        [[0, 1]],
        [None],
        [[None], 3],
        None,
        5,
        "abc",
        {0: [None]},
        [[(2**40, 0)]],  # too large for a slot index
    ],
)
def test_bad_input_raises(slots):
    for f in (topo_slam.genus, topo_slam.is_planar):
        with pytest.raises((ValueError, TypeError)):
            f(slots)
