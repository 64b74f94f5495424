"""Tests of the pure-Python reference model itself (tests/reference.py).

Every expected value here is derived by hand from MODEL.md and written down with its
derivation, not copied from the reference's output.
"""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from reference import (
    Reference,
    RefHypothesis,
    TrackingLost,
    is_planar,
    noise_matrix,
)


def make_hyp(slots, vertex, arrival_edge, dim=1):
    """A hand-built hypothesis whose edges are read off `slots` (zero means, count 1)."""
    edges = []
    for x, row in enumerate(slots):
        for s, twin in enumerate(row):
            if twin is not None and (x, s) < twin:
                edges.append((x, s, twin[0], twin[1]))
    return RefHypothesis(
        slots=slots,
        vertex=vertex,
        arrival_edge=arrival_edge,
        vertex_means=[np.zeros(dim) for _ in slots],
        vertex_counts=[1 for _ in slots],
        edges=edges,
        edge_means=[np.zeros(dim) for _ in edges],
        edge_counts=[1 for _ in edges],
    )


def states(ref):
    return [(h.vertex, h.arrival_edge) for h in ref.leaves]


def check_counts(c):
    pruned = c["pruned_degree"] + c["pruned_gate"] + c["pruned_planarity"] + c["pruned_posterior"]
    assert c["leaves"] == c["created"] - pruned


def open_ref(degree, **kw):
    """No risky pruning: gate off, posterior test off."""
    kw.setdefault("gate", None)
    kw.setdefault("posterior_threshold", 0.0)
    return Reference(degree, 0.0, edge_noise=1.0, vertex_noise=1.0, **kw)


# --- noise matrices ----------------------------------------------------------------


def test_noise_matrix_forms():
    assert np.array_equal(noise_matrix(2.0, 3), 2.0 * np.eye(3))
    assert np.array_equal(noise_matrix([1.0, 4.0], 2), np.diag([1.0, 4.0]))
    full = [[2.0, 1.0], [1.0, 2.0]]
    assert np.array_equal(noise_matrix(full, 2), np.array(full))


# --- root and Algorithm-1 expansion counts -----------------------------------------


def test_root():
    ref = Reference(3, [1.0, 2.0], edge_noise=1.0, vertex_noise=1.0)
    assert ref.k == 0
    (root,) = ref.leaves
    assert root.slots == [[None, None, None]]
    assert root.degrees == [3]
    assert root.num_vertices == 1
    assert (root.vertex, root.arrival_edge) == (0, 0)
    assert root.vertex_counts == [1]
    assert np.array_equal(root.vertex_means[0], [1.0, 2.0])
    assert root.edges == [] and root.edge_means == [] and root.edge_counts == []
    assert root.log_likelihood == 0.0 and root.log_posterior == 0.0
    assert root.key() == (((None, None, None),), 0, 0)


def test_fig3_style_counts():
    ref = open_ref(3)
    # Step 1: only the new vertex (no other vertex to close a loop onto).
    c = ref.step(0, 3, 0.0, 0.0)
    assert c["created"] == 1 and c["leaves"] == 1
    check_counts(c)
    assert ref.k == 1
    (h,) = ref.leaves
    assert h.slots == [[(1, 0), None, None], [(0, 0), None, None]]
    assert h.edges == [(0, 0, 1, 0)]
    assert states(ref) == [(1, 0)]

    # Step 2, u=1 at (1, 0): beta = 1, unexplored. Children: new vertex 2, then
    # closures onto vertex 0's unexplored slots 1 and 2: 1 + 2 = 3.
    c = ref.step(1, 3, 0.0, 0.0)
    assert c["created"] == 3 and c["leaves"] == 3
    check_counts(c)
    assert states(ref) == [(2, 0), (0, 1), (0, 2)]
    a, b, cc = ref.leaves
    assert a.slots == [
        [(1, 0), None, None],
        [(0, 0), (2, 0), None],
        [(1, 1), None, None],
    ]
    assert b.slots == [[(1, 0), (1, 1), None], [(0, 0), (0, 1), None]]
    assert cc.slots == [[(1, 0), None, (1, 1)], [(0, 0), (0, 2), None]]
    assert b.edges == [(0, 0, 1, 0), (1, 1, 0, 1)]

    # Step 3, u=1:
    #  leaf a at (2, 0): beta 1 unexplored -> new vertex + closures onto (0,1), (0,2),
    #    (1,2) = 4 children;
    #  leaf b at (0, 1): beta 2 unexplored -> new vertex + closure onto (1,2) = 2;
    #  leaf c at (0, 2): beta 0 explored, twin (1, 0) -> 1 move.
    c = ref.step(1, 3, 0.0, 0.0)
    assert c["created"] == 7 and c["leaves"] == 7
    check_counts(c)
    assert states(ref) == [(3, 0), (0, 1), (0, 2), (1, 2), (2, 0), (1, 2), (1, 0)]


def test_degree_test_prunes_closures_not_new_vertex():
    ref = open_ref(3)
    ref.step(0, 3, 0.0, 0.0)
    # Arrival degree 4: closures onto vertex 0 (degree 3) fail, the new vertex passes.
    c = ref.step(1, 4, 0.0, 0.0)
    assert c["created"] == 3 and c["pruned_degree"] == 2 and c["leaves"] == 1
    check_counts(c)
    assert ref.leaves[0].degrees == [3, 3, 4]
    # Without the degree test all three stay.
    ref = open_ref(3, degree_test=False)
    ref.step(0, 3, 0.0, 0.0)
    c = ref.step(1, 4, 0.0, 0.0)
    assert c["created"] == 3 and c["pruned_degree"] == 0 and c["leaves"] == 3


def test_degree_test_applies_to_moves():
    ref = open_ref(1)
    ref.step(0, 1, 0.0, 0.0)  # 0 -- 1, both dead ends
    with pytest.raises(TrackingLost):
        ref.step(0, 2, 0.0, 0.0)  # the only child moves to vertex 0 (degree 1)
    # Step 3 of the Fig.-3 walk with arrival degree 4 (all old vertices have degree 3):
    #  leaf a: new vertex passes, 3 closures fail; leaf b: new vertex passes, 1 closure
    #  fails; leaf c: the move to vertex 1 fails. 7 created, 5 pruned, 2 left.
    ref = open_ref(3)
    ref.step(0, 3, 0.0, 0.0)
    ref.step(1, 3, 0.0, 0.0)
    c = ref.step(1, 4, 0.0, 0.0)
    assert c["created"] == 7 and c["pruned_degree"] == 5 and c["leaves"] == 2
    assert states(ref) == [(3, 0), (2, 0)]


def test_self_loop_expansion():
    # Start degree 4, step 1 with self-loops allowed: beta = 0; children are the new
    # vertex and self-loops (0,0)-(0,a) for a = 1, 2, 3.
    ref = open_ref(4, allow_self_loops=True)
    c = ref.step(0, 4, 0.0, 0.0)
    assert c["created"] == 4 and c["leaves"] == 4
    assert states(ref) == [(1, 0), (0, 1), (0, 2), (0, 3)]
    assert ref.leaves[2].slots == [[(0, 2), None, (0, 0), None]]
    assert ref.leaves[2].edges == [(0, 0, 0, 2)]
    # With arrival degree 3, the three self-loops (vertex 0 has degree 4) fail.
    ref = open_ref(4, allow_self_loops=True)
    c = ref.step(0, 3, 0.0, 0.0)
    assert c["created"] == 4 and c["pruned_degree"] == 3 and c["leaves"] == 1
    # Default: no self-loops.
    ref = open_ref(4)
    c = ref.step(0, 4, 0.0, 0.0)
    assert c["created"] == 1


def test_negative_and_large_u():
    ref = open_ref(3)
    ref.step(-1, 3, 0.0, 0.0)  # beta = (0 - 1) % 3 = 2
    assert ref.leaves[0].slots[0] == [None, None, (1, 0)]
    ref = open_ref(3)
    ref.step(7, 3, 0.0, 0.0)  # beta = 7 % 3 = 1
    assert ref.leaves[0].slots[0] == [None, (1, 0), None]


# --- moves -------------------------------------------------------------------------


def test_move_along_parallel_edges_uses_twin_slot():
    # Two parallel edges, crossed in slot order: (0,0)-(1,1) and (0,1)-(1,0).
    # A neighbour-based rule ("slot e with L(1, e) = 0") could not tell them apart.
    slots = [[(1, 1), (1, 0), None], [(0, 1), (0, 0), None]]
    for u, expect in [(0, (1, 1)), (1, (1, 0))]:
        ref = open_ref(3)
        ref.leaves = [make_hyp(slots, 0, 0)]
        c = ref.step(u, 3, 0.0, 0.0)
        assert c["created"] == 1 and c["leaves"] == 1
        (h,) = ref.leaves
        assert (h.vertex, h.arrival_edge) == expect
        assert h.slots == slots  # graph unchanged
        # the revisited edge is the one holding slot (0, u)
        idx = h.edges.index((0, 0, 1, 1) if u == 0 else (0, 1, 1, 0))
        assert h.edge_counts[idx] == 2 and h.edge_counts[1 - idx] == 1
        assert h.vertex_counts == [1, 2]


def test_move_along_self_loop():
    # Vertex 0 (degree 4): slot 0 to vertex 1, self-loop (0,1)-(0,3), slot 2 open.
    slots = [[(1, 0), (0, 3), None, (0, 1)], [(0, 0), None, None]]
    for alpha, u, expect in [(0, 1, (0, 3)), (0, 3, (0, 1)), (3, 2, (0, 3))]:
        ref = open_ref(4)
        ref.leaves = [make_hyp(slots, 0, alpha)]
        c = ref.step(u, 4, 0.0, 0.0)
        assert c["created"] == 1 and c["leaves"] == 1
        (h,) = ref.leaves
        assert (h.vertex, h.arrival_edge) == expect
        # edge 1 is the self-loop (0,1,0,3); vertex 0 is revisited
        assert h.edges[1] == (0, 1, 0, 3)
        assert h.edge_counts == [1, 2]
        assert h.vertex_counts == [2, 1]


# --- likelihood, statistics, gate ----------------------------------------------------


def scalar_walk(gate=16.0):
    """Start at a dead end (degree 1) with z_v0 = 10; R_e = 1, R_v = 4."""
    ref = Reference(1, 10.0, edge_noise=1.0, vertex_noise=4.0, gate=gate)
    ref.step(0, 1, 5.0, 20.0)  # new vertex 1, new edge: mean 5, vertex 1 mean 20
    return ref


def test_scalar_likelihood_and_means():
    ref = scalar_walk()
    (h,) = ref.leaves
    assert h.log_likelihood == 0.0
    assert h.edge_counts == [1] and h.edge_means[0].tolist() == [5.0]
    assert [m.tolist() for m in h.vertex_means] == [[10.0], [20.0]]

    # Step 2: move back to vertex 0 along edge 0.
    # edge: r = 7 - 5 = 2, C = (1 + 1/1) * 1 = 2, d2 = 4 / 2 = 2
    # vertex 0: r = 13 - 10 = 3, C = 2 * 4 = 8, d2 = 9 / 8 = 1.125
    # log L = -(2 + 1.125) / 2 = -1.5625
    ref.step(0, 1, [7.0], [13.0])
    (h,) = ref.leaves
    assert (h.vertex, h.arrival_edge) == (0, 0)
    assert h.log_likelihood == pytest.approx(-1.5625, abs=1e-12)
    assert h.edge_means[0].tolist() == [6.0] and h.edge_counts == [2]
    assert h.vertex_means[0].tolist() == [11.5] and h.vertex_counts == [2, 1]
    assert h.log_posterior == 0.0

    # Step 3: to vertex 1 again (the edge driven the other way, same statistics).
    # edge: r = 3 - 6 = -3, C = (1 + 1/2) * 1 = 1.5, d2 = 9 / 1.5 = 6
    # vertex 1: r = 22 - 20 = 2, C = 2 * 4 = 8, d2 = 4 / 8 = 0.5
    # log L = -1.5625 - (6 + 0.5) / 2 = -4.8125
    ref.step(0, 1, 3.0, 22.0)
    (h,) = ref.leaves
    assert (h.vertex, h.arrival_edge) == (1, 0)
    assert h.log_likelihood == pytest.approx(-4.8125, abs=1e-12)
    assert h.edge_means[0].tolist() == pytest.approx([5.0])  # 6 + (3 - 6) / 3
    assert h.edge_counts == [3]
    assert h.vertex_means[1].tolist() == [21.0] and h.vertex_counts == [2, 2]
    assert ref.k == 3


def test_2d_full_covariance_likelihood():
    # d_e = d_v = 2. R_e = diag(1, 4) given as a 1-D sequence, R_v full.
    r_v = [[2.0, 1.0], [1.0, 2.0]]
    ref = Reference(1, [0.0, 0.0], edge_noise=[1.0, 4.0], vertex_noise=r_v, gate=None)
    ref.step(0, 1, [1.0, 1.0], [5.0, 5.0])  # new vertex, new edge
    ref.step(0, 1, [3.0, 5.0], [1.0, 2.0])  # move back to vertex 0
    (h,) = ref.leaves
    # edge: r = (2, 4), C = 2 diag(1, 4) = diag(2, 8), d2 = 4/2 + 16/8 = 4
    # vertex 0: r = (1, 2), C = 2 R_v = [[4, 2], [2, 4]],
    #   C^-1 = (1/12) [[4, -2], [-2, 4]], C^-1 r = (0, 1/2), d2 = 1
    # log L = -(4 + 1) / 2 = -2.5
    assert h.log_likelihood == pytest.approx(-2.5, abs=1e-12)
    assert h.edge_means[0].tolist() == pytest.approx([2.0, 3.0])
    assert h.vertex_means[0].tolist() == pytest.approx([0.5, 1.0])
    assert h.edge_counts == [2] and h.vertex_counts == [2, 1]


def test_gate_boundary_equal_passes():
    # The edge d2 of step 2 in test_scalar_likelihood_and_means is exactly 2
    # (the vertex d2 is 1.125).
    ref = scalar_walk(gate=2.0)
    c = ref.step(0, 1, 7.0, 13.0)
    assert c["pruned_gate"] == 0 and c["leaves"] == 1


def test_gate_just_below_prunes_and_tracking_lost_keeps_state():
    ref = scalar_walk(gate=1.999)
    before = [
        (
            h.key(),
            h.log_likelihood,
            h.log_posterior,
            [m.tolist() for m in h.edge_means],
            list(h.edge_counts),
            [m.tolist() for m in h.vertex_means],
            list(h.vertex_counts),
            list(h.edges),
        )
        for h in ref.leaves
    ]
    with pytest.raises(TrackingLost, match="2"):
        ref.step(0, 1, 7.0, 13.0)
    after = [
        (
            h.key(),
            h.log_likelihood,
            h.log_posterior,
            [m.tolist() for m in h.edge_means],
            list(h.edge_counts),
            [m.tolist() for m in h.vertex_means],
            list(h.vertex_counts),
            list(h.edges),
        )
        for h in ref.leaves
    ]
    assert after == before
    assert ref.k == 1
    # Still usable: the same step with a measurement inside the gate succeeds.
    c = ref.step(0, 1, 5.0, 10.0)
    assert c["leaves"] == 1 and ref.k == 2


def test_gate_counts_only_first_failing_test():
    # Closures onto vertex 0 of degree 3 with arrival degree 4 AND a huge vertex
    # residual: counted under degree only.
    ref = Reference(3, 0.0, edge_noise=1.0, vertex_noise=1.0, gate=16.0)
    ref.step(0, 3, 0.0, 0.0)
    c = ref.step(1, 4, 0.0, 100.0)
    assert c["pruned_degree"] == 2 and c["pruned_gate"] == 0 and c["leaves"] == 1
    # Same degree: the two closures revisit vertex 0: d2 = 100^2 / 2 > 16 -> gate.
    ref = Reference(3, 0.0, edge_noise=1.0, vertex_noise=1.0, gate=16.0)
    ref.step(0, 3, 0.0, 0.0)
    c = ref.step(1, 3, 0.0, 100.0)
    assert c["pruned_degree"] == 0 and c["pruned_gate"] == 2 and c["leaves"] == 1


# --- prior, normalisation, posterior threshold --------------------------------------


def three_leaf_ref(z_v2, tau):
    """Step 2 of the Fig.-3 walk: leaves [new vertex (N=3), closure (0,1), closure (0,2)].

    z_v0 = 0, R_v = 1. The closures revisit vertex 0 (mu 0, M 1): d2 = z_v2^2 / 2.
    The new-vertex leaf has log L = 0. K = 2.
    """
    ref = Reference(
        3,
        0.0,
        edge_noise=1.0,
        vertex_noise=1.0,
        gate=None,
        posterior_threshold=tau,
    )
    ref.step(0, 3, 0.0, 100.0)
    c = ref.step(1, 3, 0.0, z_v2)
    return ref, c


def test_bic_prior_and_normalisation():
    ref, c = three_leaf_ref(1.0, 0.0)
    assert c["leaves"] == 3
    # unnormalised posterior: new: 0 - 3 log 2 -> 1/8; closures: -1/4 - 2 log 2
    p_new = 1.0 / 8.0
    p_cl = math.exp(-0.25) / 4.0
    z = p_new + 2 * p_cl
    expect = [p_new / z, p_cl / z, p_cl / z]
    got = [h.posterior for h in ref.leaves]
    assert got == pytest.approx(expect, rel=1e-12)
    assert [h.log_posterior for h in ref.leaves] == pytest.approx(
        [math.log(p) for p in expect], rel=1e-12
    )
    assert sum(got) == pytest.approx(1.0, abs=1e-12)
    assert [h.log_likelihood for h in ref.leaves] == pytest.approx([0.0, -0.25, -0.25])
    # sorted: closures (tied, Algorithm-1 order kept) before the new vertex
    assert [(h.vertex, h.arrival_edge) for h in ref.sorted_leaves()] == [
        (0, 1),
        (0, 2),
        (2, 0),
    ]


def test_posterior_threshold_removes_and_renormalises():
    # z_v2 = 6: closures have log L = -9; p_cl = 2 e^-9 / (1 + 4 e^-9) ~ 2.47e-4.
    p_cl = 2 * math.exp(-9) / (1 + 4 * math.exp(-9))
    ref, c = three_leaf_ref(6.0, 1e-6)
    assert c["pruned_posterior"] == 0 and c["leaves"] == 3
    assert ref.leaves[1].posterior == pytest.approx(p_cl, rel=1e-12)
    ref, c = three_leaf_ref(6.0, 1e-3)
    assert c["pruned_posterior"] == 2 and c["leaves"] == 1
    check_counts(c)
    (h,) = ref.leaves
    assert (h.vertex, h.arrival_edge) == (2, 0)
    assert h.log_posterior == pytest.approx(0.0, abs=1e-15)

    # z_v2 = 1: p_new ~ 0.243, p_cl ~ 0.379 each. tau = 0.3 removes the new vertex;
    # the two closures renormalise to 1/2 each.
    ref, c = three_leaf_ref(1.0, 0.3)
    assert c["pruned_posterior"] == 1 and c["leaves"] == 2
    assert states(ref) == [(0, 1), (0, 2)]
    assert [h.posterior for h in ref.leaves] == pytest.approx([0.5, 0.5], rel=1e-12)


def test_posterior_threshold_removing_all_is_tracking_lost():
    ref = Reference(3, 0.0, edge_noise=1.0, vertex_noise=1.0, posterior_threshold=0.9)
    ref.step(0, 3, 0.0, 100.0)
    keys = [h.key() for h in ref.leaves]
    with pytest.raises(TrackingLost):
        ref.step(1, 3, 0.0, 1.0)  # all three posteriors < 0.9
    assert [h.key() for h in ref.leaves] == keys and ref.k == 1


# --- planarity ------------------------------------------------------------------


def test_planarity_triangle():
    slots = [[(1, 0), (2, 1)], [(0, 0), (2, 0)], [(1, 1), (0, 1)]]
    assert is_planar(slots)  # V 3, E 3, F 2


def test_planarity_empty_and_stubs():
    assert is_planar([[None, None, None]])
    assert is_planar([[(1, 0), None, None], [(0, 0), None]])  # one edge: F = 1


# K4 drawn with 0 in the centre and 1, 2, 3 counter-clockwise around it:
# rotation at 0: (1, 2, 3); at outer i: (0, prev(i), next(i)). Faces (hand-traced):
# {(0,0),(1,1),(3,0)}, {(0,1),(2,1),(1,0)}, {(0,2),(3,1),(2,0)}, {(1,2),(2,2),(3,2)}:
# F = 4, V - E + F = 4 - 6 + 4 = 2.
K4_PLANAR = [
    [(1, 0), (2, 0), (3, 0)],
    [(0, 0), (3, 2), (2, 1)],
    [(0, 1), (1, 2), (3, 1)],
    [(0, 2), (2, 2), (1, 1)],
]

# Paper Fig. 2(b) idea: the same graph K4 (planar as a graph) with the rotation at
# vertex 0 reversed to (1, 3, 2). Hand-traced faces: one of length 9 and
# {(1,2),(2,2),(3,2)}: F = 2, V - E + F = 0 (genus 1), not planar with this order.
K4_GENUS1 = [
    [(1, 0), (3, 0), (2, 0)],
    [(0, 0), (3, 2), (2, 1)],
    [(0, 2), (1, 2), (3, 1)],
    [(0, 1), (2, 2), (1, 1)],
]


def test_planarity_k4():
    assert is_planar(K4_PLANAR)
    assert not is_planar(K4_GENUS1)


def test_planarity_bouquets():
    # interleaved loops 0-2, 1-3: a single face, 1 - 2 + 1 = 0
    assert not is_planar([[(0, 2), (0, 3), (0, 0), (0, 1)]])
    # nested loops 0-1, 2-3: faces {(0,0),(0,2)}, {(0,1)}, {(0,3)}: 1 - 2 + 3 = 2
    assert is_planar([[(0, 1), (0, 0), (0, 3), (0, 2)]])
    # unexplored stubs keep their place: explored slots 0, 1, 3, 4 with loops 0-3
    # and 1-4 are still interleaved; loops 0-4 and 1-3 are nested.
    assert not is_planar([[(0, 3), (0, 4), None, (0, 0), (0, 1), None]])
    assert is_planar([[(0, 4), (0, 3), None, (0, 1), (0, 0), None]])


def test_planarity_parallel_edges():
    assert is_planar([[(1, 0), (1, 1)], [(0, 0), (0, 1)]])
    assert is_planar([[(1, 1), (1, 0)], [(0, 1), (0, 0)]])
    # parallel edges with a stub between them on one side
    assert is_planar([[(1, 0), None, (1, 1)], [(0, 0), (0, 2), None]])


def test_planarity_pruning_in_step():
    # Step 1 (degree 4, self-loops on) gives
    #   L0 new vertex at (1,0); L1 loop 0-1 at (0,1); L2 loop 0-2 at (0,2);
    #   L3 loop 0-3 at (0,3).
    # Step 2, u = 1, degree 4:
    #   L0: beta 1 open -> new vertex, closures onto (0,1), (0,2), (0,3), and
    #       self-loops (1,1)-(1,2), (1,1)-(1,3): 6, all planar.
    #   L1: beta 2 open -> new vertex, self-loop 2-3 (nested with 0-1): 2, planar.
    #   L2: beta 3 open -> new vertex, self-loop 3-1 interleaved with 0-2: 1 pruned.
    #   L3: beta 0 explored -> move to (0, 3): 1.
    for planarity, pruned in [(True, 1), (False, 0)]:
        ref = open_ref(4, allow_self_loops=True, planarity=planarity)
        ref.step(0, 4, 0.0, 0.0)
        c = ref.step(1, 4, 0.0, 0.0)
        assert c["created"] == 11
        assert c["pruned_planarity"] == pruned
        assert c["leaves"] == 11 - pruned
        check_counts(c)
        nonplanar = [[(0, 2), (0, 3), (0, 0), (0, 1)]]
        assert (nonplanar in [h.slots for h in ref.leaves]) == (not planarity)


# --- exhaustiveness on simulated walks (MODEL section 6) ---------------------------

# Two vertices: vertex 0 (degree 4) with a self-loop between adjacent slots 1-2 and
# two parallel edges to vertex 1 (degree 2). Faces: {(0,0),(1,1)}, {(0,1),(0,3),(1,0)},
# {(0,2)}: 2 - 3 + 3 = 2, planar.
LOOPY_WORLD = [[(1, 0), (0, 2), (0, 1), (1, 1)], [(0, 0), (0, 3)]]


def test_worlds_are_planar():
    assert is_planar(K4_PLANAR)
    assert is_planar(LOOPY_WORLD)


def true_key(world, start, a0, us):
    """MODEL section 6: vertices numbered by first visit; slot j of x is true slot
    (s_x + j) mod deg(x), s_x the slot by which x was first entered (a0 at the start)."""
    number = {start: 0}
    offset = {start: a0}
    explored = set()
    v, a = start, a0
    for u in us:
        s = (a + u) % len(world[v])
        w, t = world[v][s]
        explored.add((v, s))
        explored.add((w, t))
        if w not in number:
            number[w] = len(number)
            offset[w] = t
        v, a = w, t
    by_number = sorted(number, key=number.get)
    rows = []
    for x in by_number:
        d = len(world[x])
        row = []
        for j in range(d):
            s = (offset[x] + j) % d
            if (x, s) in explored:
                w, t = world[x][s]
                row.append((number[w], (t - offset[w]) % len(world[w])))
            else:
                row.append(None)
        rows.append(tuple(row))
    return (tuple(rows), number[v], (a - offset[v]) % len(world[v]))


def arrival_degree(world, start, a0, us):
    v, a = start, a0
    for u in us:
        v, a = world[v][(a + u) % len(world[v])]
    return len(world[v])


@settings(max_examples=40, deadline=None)
@given(
    world_index=st.sampled_from([0, 1]),
    start=st.integers(0, 3),
    a0=st.integers(0, 3),
    us=st.lists(st.integers(-3, 3), min_size=1, max_size=8),
)
def test_true_hypothesis_survives_exhaustive_tracking(world_index, start, a0, us):
    world = [K4_PLANAR, LOOPY_WORLD][world_index]
    start %= len(world)
    a0 %= len(world[start])
    ref = Reference(
        len(world[start]),
        0.0,
        edge_noise=1.0,
        vertex_noise=1.0,
        gate=None,
        posterior_threshold=0.0,
        allow_self_loops=world_index == 1,
        planarity=True,
    )
    for i in range(len(us)):
        c = ref.step(us[i], arrival_degree(world, start, a0, us[: i + 1]), 0.5, 0.5)
        check_counts(c)
        assert c["pruned_gate"] == 0 and c["pruned_posterior"] == 0
        keys = [h.key() for h in ref.leaves]
        assert true_key(world, start, a0, us[: i + 1]) in keys
        assert len(set(keys)) == len(keys)
        assert sum(h.posterior for h in ref.leaves) == pytest.approx(1.0)
        for h in ref.leaves:
            assert is_planar(h.slots)
            assert len(h.edges) == len(h.edge_means) == len(h.edge_counts)
            assert len(h.vertex_means) == len(h.vertex_counts) == h.num_vertices
