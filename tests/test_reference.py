"""Tests of the pure-Python reference model itself (tests/reference.py).

Every expected value here is derived by hand from MODEL.md and written down with its
derivation, not copied from the reference's output.
"""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import multivariate_normal as mvn

from tests.reference import (
    DormantBranch,
    LimitExceeded,
    Reference,
    RefHypothesis,
    TrackingLost,
    noise_matrix,
)
from tests.reference_planarity import is_planar
from topo_slam.simulation import (
    random_planar_world,
    random_walk,
    random_world,
    true_hypothesis,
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
    assert c["leaves"] == c["created"] - pruned - c["pruned_limit"]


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


# --- beyond the paper: wrong turns (docs/beyond-the-paper.md) ------------------------


def test_slip_departures_and_their_log_probabilities():
    # Degree 3, p = 0.2: departures beta = 0 (0.8), 1 (0.1), 2 = beta - 1 (0.1). Step 1
    # has no other vertex: one new-vertex child per departure, in departure order; the
    # paper likelihood adds 0 for new elements, so log L = log P(departure).
    ref = open_ref(3, p_slip=0.2)
    c = ref.step(0, 3, 0.0, 0.0)
    assert c["created"] == 3 and c["leaves"] == 3
    check_counts(c)
    assert [h.slots[0] for h in ref.leaves] == [
        [(1, 0), None, None],
        [None, (1, 0), None],
        [None, None, (1, 0)],
    ]
    assert [h.log_likelihood for h in ref.leaves] == [math.log(0.8), math.log(0.1), math.log(0.1)]
    # All have N = 2: the posteriors are the departure probabilities.
    assert [h.posterior for h in ref.leaves] == pytest.approx([0.8, 0.1, 0.1], rel=1e-12)
    # Degree 2, u = 1: beta = 1 (0.8), then beta + 1 = 0 (0.2).
    ref = open_ref(2, p_slip=0.2)
    ref.step(1, 2, 0.0, 0.0)
    assert [h.slots[0] for h in ref.leaves] == [[None, (1, 0)], [(1, 0), None]]
    assert [h.log_likelihood for h in ref.leaves] == [math.log(0.8), math.log(0.2)]
    # Degree 1: the only departure, probability 1.
    ref = open_ref(1, p_slip=0.2)
    c = ref.step(0, 1, 0.0, 0.0)
    assert c["created"] == 1 and ref.leaves[0].log_likelihood == 0.0
    # p = 0: the paper, one departure.
    assert open_ref(3, p_slip=0.0).step(0, 3, 0.0, 0.0)["created"] == 1


def test_slip_departures_mix_moves_and_expansions():
    # Parallel edges (0,0)-(1,1) and (0,1)-(1,0), slot (0, 2) open; at (0, 0), u = 0,
    # p = 0.3: departure 0 (0.7) moves to (1, 1); departure 1 (0.15) moves to (1, 0);
    # departure 2 (0.15) is open: new vertex 2, then the closure onto (1, 2).
    # Every mean is 0 and every measurement 0, so every d^2 is 0.
    slots = [[(1, 1), (1, 0), None], [(0, 1), (0, 0), None]]
    ref = open_ref(3, p_slip=0.3)
    ref.leaves = [make_hyp(slots, 0, 0)]
    c = ref.step(0, 3, 0.0, 0.0)
    assert c["created"] == 4 and c["leaves"] == 4
    check_counts(c)
    assert states(ref) == [(1, 1), (1, 0), (2, 0), (1, 2)]
    assert [h.log_likelihood for h in ref.leaves] == pytest.approx(
        [math.log(0.7), math.log(0.15), math.log(0.15), math.log(0.15)], rel=1e-15
    )
    assert ref.leaves[3].slots == [
        [(1, 1), (1, 0), (1, 2)],
        [(0, 1), (0, 0), (0, 2)],
    ]
    # The degree test applies to every departure: arrival degree 2 drops both moves and
    # the closure (vertex 1 has degree 3); the new vertex, with 2 slots, passes.
    ref = open_ref(3, p_slip=0.3)
    ref.leaves = [make_hyp(slots, 0, 0)]
    c = ref.step(0, 2, 0.0, 0.0)
    assert c["created"] == 4 and c["pruned_degree"] == 3 and states(ref) == [(2, 0)]


def test_bad_options_are_refused():
    for kw in (
        {"p_slip": -0.1},
        {"p_slip": 1.0},
        {"likelihood": "bayes"},
        {"revival": 0},
        {"revival": True},
        {"revival": 1.5},
    ):
        with pytest.raises(ValueError):
            open_ref(3, **kw)


# --- beyond the paper: the predictive likelihood -----------------------------------


def test_predictive_with_given_priors_against_scipy():
    # The scalar walk of test_scalar_likelihood_and_means, R_e = 1, R_v = 4, with
    # priors N(4, 2) for edges and N(15, 9) for vertices.
    ref = Reference(
        1,
        10.0,
        edge_noise=1.0,
        vertex_noise=4.0,
        likelihood="predictive",
        edge_prior=(4.0, 2.0),
        vertex_prior=([15.0], [9.0]),
    )
    assert ref.leaves[0].log_likelihood == 0.0  # the root stays 0
    ref.step(0, 1, 5.0, 20.0)  # new vertex, new edge: both prior densities
    expect = mvn.logpdf(5.0, 4.0, 2.0) + mvn.logpdf(20.0, 15.0, 9.0)
    assert ref.leaves[0].log_likelihood == pytest.approx(expect, rel=1e-12)
    # Move back: edge mu 5, M 1 -> C = 2; vertex 0 mu 10, M 1 -> C = 8. The gate sees the
    # same d^2 as the paper's (2 and 1.125).
    c = ref.step(0, 1, 7.0, 13.0)
    assert c["pruned_gate"] == 0
    expect += mvn.logpdf(7.0, 5.0, 2.0) + mvn.logpdf(13.0, 10.0, 8.0)
    assert ref.leaves[0].log_likelihood == pytest.approx(expect, rel=1e-12)
    # Edge: mu 6, M 2 -> C = 1.5; vertex 1: mu 20, M 1 -> C = 8.
    ref.step(0, 1, 3.0, 22.0)
    expect += mvn.logpdf(3.0, 6.0, 1.5) + mvn.logpdf(22.0, 20.0, 8.0)
    assert ref.leaves[0].log_likelihood == pytest.approx(expect, rel=1e-12)


def test_predictive_with_fitted_priors_against_scipy():
    # 2-D, R_e = diag(1, 4), R_v full; priors fitted per step: mean and covariance
    # (divided by the count) of the measurements of the kind so far, plus R.
    r_e = np.diag([1.0, 4.0])
    r_v = np.array([[2.0, 1.0], [1.0, 2.0]])
    ref = Reference(
        1,
        [0.0, 0.0],
        edge_noise=[1.0, 4.0],
        vertex_noise=r_v,
        gate=None,
        likelihood="predictive",
    )
    ze = [np.array([1.0, 1.0]), np.array([3.0, 5.0])]
    zv = [np.array([0.0, 0.0]), np.array([5.0, 5.0]), np.array([1.0, 2.0])]

    def fitted(zs, r):
        z = np.array(zs)
        return z.mean(axis=0), np.cov(z.T, ddof=0).reshape(r.shape) + r

    ref.step(0, 1, ze[0], zv[1])  # new vertex, new edge
    expect = mvn.logpdf(ze[0], *fitted(ze[:1], r_e)) + mvn.logpdf(zv[1], *fitted(zv[:2], r_v))
    assert ref.leaves[0].log_likelihood == pytest.approx(expect, rel=1e-12)
    ref.step(0, 1, ze[1], zv[2])  # move back to vertex 0: both revisited
    expect += mvn.logpdf(ze[1], ze[0], 2 * r_e) + mvn.logpdf(zv[2], zv[0], 2 * r_v)
    assert ref.leaves[0].log_likelihood == pytest.approx(expect, rel=1e-12)


def test_predictive_loop_closure_and_posteriors_against_scipy():
    # Step 2 of the Fig.-3 walk: [new vertex, closure (0,1), closure (0,2)]. R = 1.
    # New vertex: new edge and new vertex (priors); closures: new edge (prior), vertex 0
    # revisited (mu z_v0, M 1, C = 2). Fitted priors of step 2: edges {z_e1, z_e2},
    # vertices {z_v0, z_v1, z_v2}.
    z_v0, z_e1, z_v1, z_e2, z_v2 = 0.5, 2.0, 1.0, 3.0, 0.0
    ref = Reference(3, z_v0, edge_noise=1.0, vertex_noise=1.0, gate=None, likelihood="predictive")
    ref.step(0, 3, z_e1, z_v1)
    c = ref.step(1, 3, z_e2, z_v2)
    assert c["leaves"] == 3

    def prior(zs):
        return np.mean(zs), np.var(zs) + 1.0  # np.var divides by the count

    step1 = mvn.logpdf(z_e1, *prior([z_e1])) + mvn.logpdf(z_v1, *prior([z_v0, z_v1]))
    edge2 = mvn.logpdf(z_e2, *prior([z_e1, z_e2]))
    new = step1 + edge2 + mvn.logpdf(z_v2, *prior([z_v0, z_v1, z_v2]))
    closure = step1 + edge2 + mvn.logpdf(z_v2, z_v0, 2.0)
    assert [h.log_likelihood for h in ref.leaves] == pytest.approx(
        [new, closure, closure], rel=1e-12
    )
    # The BIC prior still applies: -3 log 2 for the new vertex, -2 log 2 for closures.
    un = np.array([new - 3 * math.log(2), closure - 2 * math.log(2), closure - 2 * math.log(2)])
    post = np.exp(un - un.max()) / np.exp(un - un.max()).sum()
    assert [h.posterior for h in ref.leaves] == pytest.approx(post.tolist(), rel=1e-12)


# --- beyond the paper: revival -------------------------------------------------------


def snapshot(ref):
    """Everything a failed step must leave unchanged."""
    return (
        [
            (
                h.key(),
                h.log_likelihood,
                h.log_posterior,
                [m.tolist() for m in h.edge_means],
                list(h.edge_counts),
                [m.tolist() for m in h.vertex_means],
                list(h.vertex_counts),
            )
            for h in ref.leaves
        ],
        ref.k,
        [(d.score, d.serial, d.step, d.hypothesis.key()) for d in ref.dormant],
        len(ref.history),
        ref.next_serial,
    )


# Three ways to drop the closures of step 2 (below): the gate, the posterior test, the
# max_hypotheses cut. (options, z_v2, z_v4, final log L of the revived branch, its score).
# R = 1 everywhere; z_v0 = z_v1 = z_v3 = 0, every z_e = 0 (so every edge d^2 is 0).
# Step 2's closures revisit vertex 0 (mu 0, M 1, C = 2): d^2 = z_v2^2 / 2.
#  gate 4, z_v2 = 4: d^2 = 8 > 4, gated; log L = -4. The normaliser is the new vertex
#    alone (-3 log 2): score = -4 - 2 log 2 + 3 log 2 = log 2 - 4.
#  z_v2 = 5: d^2 = 12.5 <= 16 passes the default gate, log L = -6.25; with every child
#    normalised, p = (e^-6.25 / 4) / (1/8 + 2 e^-6.25 / 4) ~ 0.0038 < tau = 0.01, or cut
#    by max_hypotheses = 1. Score = -6.25 - 2 log 2 - log(1/8 + e^-6.25 / 2).
# Step 4 returns to vertex 0: the new-vertex branch has vertex 0 at (mu 0, M 1), C = 2;
# a closure branch at (mu z_v2 / 2, M 2), C = 1.5.
#  gate 4, z_v4 = 4: 16 / 2 = 8 > 4 gated; closure: (4 - 2)^2 / 1.5 = 8/3 passes.
#    Final log L = -4 - 4/3.
#  gate 16, z_v4 = 7: 49 / 2 = 24.5 > 16 gated; closure: (7 - 2.5)^2 / 1.5 = 13.5 passes.
#    Final log L = -6.25 - 6.75 = -13.
DROPS = {
    "gate": (
        dict(gate=4.0, posterior_threshold=0.0),
        4.0,
        4.0,
        -4.0 - 4.0 / 3.0,
        math.log(2) - 4.0,
    ),
    "posterior": (
        dict(posterior_threshold=0.01),
        5.0,
        7.0,
        -13.0,
        -6.25 - 2 * math.log(2) - math.log(0.125 + math.exp(-6.25) / 2),
    ),
    "limit": (
        dict(posterior_threshold=0.0, max_hypotheses=1),
        5.0,
        7.0,
        -13.0,
        -6.25 - 2 * math.log(2) - math.log(0.125 + math.exp(-6.25) / 2),
    ),
}


def lost_track_ref(drop, revival):
    """Steps 1-3 of a walk whose step 4 loses the track unless a step-2 closure is
    revived (derivations at DROPS).

    1. u 0: new vertex 1, at (1, 0).
    2. u 1: new vertex 2 at (2, 0) survives; closures onto (0, 1) and (0, 2) dropped.
    3. u 0: back to (1, 1) (d^2 = 0).
    Step 4 (u 2, not taken here): (1, 1) + 2 = slot 0, to (0, 0).
    """
    options, z_v2, _, _, _ = DROPS[drop]
    ref = Reference(3, 0.0, edge_noise=1.0, vertex_noise=1.0, revival=revival, **options)
    ref.step(0, 3, 0.0, 0.0)
    c = ref.step(1, 3, 0.0, z_v2)
    assert c["leaves"] == 1 and c[f"pruned_{drop}"] == 2
    ref.step(0, 3, 0.0, 0.0)
    return ref


@pytest.mark.parametrize("drop", sorted(DROPS))
def test_revival_revives_and_replays(drop):
    _, z_v2, z_v4, log_l, score = DROPS[drop]
    ref = lost_track_ref(drop, revival=2)
    # The two closures tie: serials in creation order, (0, 1) first.
    assert [(d.step, d.serial) for d in ref.dormant] == [(2, 0), (2, 1)]
    assert [d.score for d in ref.dormant] == pytest.approx([score, score], rel=1e-12)
    assert [(d.hypothesis.vertex, d.hypothesis.arrival_edge) for d in ref.dormant] == [
        (0, 1),
        (0, 2),
    ]
    assert len(ref.history) == 3 and ref.k == 3
    c = ref.step(2, 3, 0.0, z_v4)
    # The new-vertex branch fails; the closure onto (0, 1) is revived at step 2 and
    # steps 3 and 4 are replayed, each leaving the one move.
    assert c["revivals"] == 1 and c["replayed"] == 2
    assert c["created"] == 1 and c["leaves"] == 1 and c["pruned_gate"] == 0
    assert ref.k == 4 and len(ref.history) == 4
    (h,) = ref.leaves
    assert h.slots == [[(1, 0), (1, 1), None], [(0, 0), (0, 1), None]]
    assert (h.vertex, h.arrival_edge) == (0, 0)
    assert h.log_likelihood == pytest.approx(log_l, rel=1e-12)
    assert h.log_posterior == 0.0
    assert h.vertex_counts == [3, 2] and h.edge_counts == [2, 2]
    assert h.vertex_means[0].tolist() == pytest.approx([(z_v2 + z_v4) / 3])
    # The other closure is still dormant.
    assert [(d.step, d.serial) for d in ref.dormant] == [(2, 1)]


@pytest.mark.parametrize("drop", sorted(DROPS))
def test_without_revival_the_track_is_lost_and_nothing_changes(drop):
    z_v4 = DROPS[drop][2]
    ref = lost_track_ref(drop, revival=None)
    assert ref.dormant == []  # nothing is collected without revival
    before = snapshot(ref)
    with pytest.raises(TrackingLost, match="4"):
        ref.step(2, 3, 0.0, z_v4)
    assert snapshot(ref) == before


def test_revival_keeps_only_the_first_b():
    ref = lost_track_ref("gate", revival=1)
    assert [(d.step, d.serial) for d in ref.dormant] == [(2, 0)]
    c = ref.step(2, 3, 0.0, 4.0)
    assert c["revivals"] == 1 and c["replayed"] == 2 and ref.dormant == []
    assert states(ref) == [(0, 0)]


def test_revival_running_out_is_tracking_lost_and_nothing_changes():
    # z_v4 = 10: the new-vertex branch is gated (100 / 2 > 4), and so is each revived
    # closure at the replayed step 4 ((10 - 2)^2 / 1.5 > 4): both dormant branches are
    # tried, then the step fails with everything, dormant set included, as before.
    for revival in (1, 2, 5):
        ref = lost_track_ref("gate", revival=revival)
        before = snapshot(ref)
        with pytest.raises(TrackingLost, match="4"):
            ref.step(2, 3, 0.0, 10.0)
        assert snapshot(ref) == before
        # Still usable: a measurement the new-vertex branch explains passes, no revival.
        c = ref.step(2, 3, 0.0, 0.0)
        assert c["revivals"] == 0 and c["replayed"] == 0 and ref.k == 4


def test_gated_children_that_fail_planarity_are_not_kept():
    # test_planarity_pruning_in_step's walk with z_v = 100 at step 2: every child that
    # revisits a vertex is gated (every edge d^2 is 0). In creation order:
    #   L0 (N 2): closures onto (0,1), (0,2), (0,3), self-loops (1,1)-(1,2), (1,1)-(1,3),
    #     revisiting a vertex at (mu 0, M 1): C = 2, d^2 = 5000, log L = -2500;
    #   L1 (N 1): the self-loop 2-3, at (0, 3);
    #   L2 (N 1): the self-loop 3-1 (interleaved with 0-2: not planar), at (0, 1);
    #   L3 (N 1): the move to (0, 3);
    #     these revisit vertex 0 at (mu 0, M 2) (step 1 revisited it too): C = 1.5,
    #     d^2 = 20000 / 3, log L = -10000 / 3.
    # 8 gated; the survivors are the new vertices of L0 (N 3), L1 and L2 (N 2): the
    # normaliser is log(1/8 + 1/4 + 1/4) = log(5/8). Score = log L - N log 2 - log(5/8):
    # -2500 - log 2.5 for L0's, -10000/3 - log 1.25 for the others. Serials follow the
    # creation order of the candidates; the dormant set is ordered by score, then serial.
    for planarity in (True, False):
        ref = open_ref(4, allow_self_loops=True, planarity=planarity, gate=16.0, revival=20)
        ref.step(0, 4, 0.0, 0.0)
        c = ref.step(1, 4, 0.0, 100.0)
        assert c["created"] == 11 and c["pruned_gate"] == 8 and c["leaves"] == 3
        assert c["pruned_planarity"] == 0  # counted under the gate, the first failing test
        n2 = [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3)]
        n1 = [(0, 3), (0, 3)] if planarity else [(0, 3), (0, 1), (0, 3)]
        got = [(d.hypothesis.vertex, d.hypothesis.arrival_edge) for d in ref.dormant]
        assert got == n2 + n1
        kept = len(n2) + len(n1)
        assert [d.serial for d in ref.dormant] == list(range(kept))
        assert [d.score for d in ref.dormant] == pytest.approx(
            [-2500 - math.log(2.5)] * 5 + [-10000 / 3 - math.log(1.25)] * len(n1), rel=1e-12
        )
        assert all(d.step == 2 for d in ref.dormant) and ref.next_serial == kept
        nonplanar = [[(0, 2), (0, 3), (0, 0), (0, 1)]]
        assert any(d.hypothesis.slots == nonplanar for d in ref.dormant) == (not planarity)
        # With revival=3 only the first three stay.
        ref = open_ref(4, allow_self_loops=True, planarity=planarity, gate=16.0, revival=3)
        ref.step(0, 4, 0.0, 0.0)
        ref.step(1, 4, 0.0, 100.0)
        assert [d.serial for d in ref.dormant] == [0, 1, 2]


# --- beyond the paper: properties on simulated worlds and walks ----------------------

NOISE = 0.04  # R_e = R_v = 0.04 I; the walks' noise sd is 0.2
MAX_TREE = 400  # stop a case before the slow reference's tree gets too big


def small_world(rng, n, planar):
    if planar:
        return random_planar_world(rng, n, extra_edges=int(rng.integers(0, 3)))
    return random_world(rng, n, max(n - 1, 1) + int(rng.integers(0, 3)))


def small_walk(rng, world, steps, p_slip=0.0):
    start = int(rng.integers(world.num_vertices))
    return random_walk(
        world,
        steps,
        rng,
        start=start,
        start_slot=int(rng.integers(world.degree(start))),
        edge_sd=0.2,
        vertex_sd=0.2,
        p_slip=p_slip,
    )


def independent_log_likelihood(world, walk, k, likelihood, edge_prior, vertex_prior, p_slip):
    """The true hypothesis's log-likelihood after k steps, from the world and the walk
    alone (docs/beyond-the-paper.md), with scipy's densities: each step adds, for the
    edge and the vertex driven to, -1/2 d^2 (paper) or log N(z; mean, (1 + 1/M) R)
    (predictive) if seen before, 0 (paper) or log N(z; mu_0, Sigma_0) (predictive) if
    not, and the log-probability of the slot actually left by."""
    tv, ts = walk.true_vertices, walk.true_slots
    seen = ({}, {int(tv[0]): [walk.initial_vertex_measurement]})  # edges, vertices
    pools = ([], [walk.initial_vertex_measurement])
    priors = (edge_prior, vertex_prior)
    total = 0.0
    for i in range(k):
        v, a, deg = int(tv[i]), int(ts[i]), world.degree(int(tv[i]))
        slip = int(walk.slips[i])
        beta = (a + int(walk.us[i]) + slip) % deg
        keys = (world.edge_id(v, beta), int(tv[i + 1]))
        zs = (walk.edge_measurements[i], walk.vertex_measurements[i])
        for kind in (0, 1):
            z = zs[kind]
            r = NOISE * np.eye(len(z))
            pools[kind].append(z)
            before = seen[kind].setdefault(keys[kind], [])
            if before:
                mean, cov = np.mean(before, axis=0), (1 + 1 / len(before)) * r
                if likelihood == "paper":
                    total += -0.5 * (z - mean) @ np.linalg.inv(cov) @ (z - mean)
                else:
                    total += mvn.logpdf(z, mean, cov)
            elif likelihood == "predictive":
                if priors[kind] is None:
                    pool = np.array(pools[kind])
                    mean = pool.mean(axis=0)
                    cov = np.cov(pool.T, ddof=0).reshape(r.shape) + r
                else:
                    mean, cov = priors[kind]
                total += mvn.logpdf(z, mean, cov)
            before.append(z)
        if p_slip > 0 and deg >= 2:
            if slip == 0:
                total += math.log(1 - p_slip)
            else:
                total += math.log(p_slip if deg == 2 else p_slip / 2)
    return total


def matching_leaves(ref, th):
    """The leaves equal to the true hypothesis, field for field (with slips several
    leaves can share a map and state: different paths, different statistics)."""
    out = []
    for h in ref.leaves:
        if h.key() != th.key() or tuple(h.edges) != th.edges:
            continue
        if list(h.edge_counts) != th.edge_counts.tolist():
            continue
        if list(h.vertex_counts) != th.vertex_counts.tolist():
            continue
        em = np.array(h.edge_means).reshape(th.edge_means.shape)
        vm = np.array(h.vertex_means).reshape(th.vertex_means.shape)
        if np.allclose(em, th.edge_means, atol=1e-9) and np.allclose(
            vm, th.vertex_means, atol=1e-9
        ):
            out.append(h)
    return out


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 4),
    planar=st.booleans(),
    steps=st.integers(1, 5),
    walk_p=st.sampled_from([0.0, 0.3, 0.6]),
    ref_p=st.sampled_from([0.05, 0.3]),
    likelihood=st.sampled_from(["paper", "predictive"]),
    given_priors=st.booleans(),
    revival=st.sampled_from([None, 2]),
)
def test_true_hypothesis_survives_slips_exhaustive_tracking(
    seed, n, planar, steps, walk_p, ref_p, likelihood, given_priors, revival
):
    # MODEL §6 with wrong turns: with tests 2 and 4 off and p_slip > 0, the truth of a
    # slipping walk is among the leaves, with the log-likelihood computed independently.
    # No risky test drops anything, so revival never has a branch to keep.
    rng = np.random.default_rng(seed)
    world = small_world(rng, n, planar)
    walk = small_walk(rng, world, steps, p_slip=walk_p)
    priors = {}
    if likelihood == "predictive" and given_priors:
        priors = dict(edge_prior=(np.full(1, 2.0), 0.5), vertex_prior=([1.5], [[0.3]]))
    ref = Reference(
        walk.initial_degree,
        walk.initial_vertex_measurement,
        edge_noise=NOISE,
        vertex_noise=NOISE,
        gate=None,
        posterior_threshold=0.0,
        allow_self_loops=True,
        planarity=planar,
        p_slip=ref_p,
        likelihood=likelihood,
        revival=revival,
        **priors,
    )
    given_edge = (np.array([2.0]), np.array([[0.5]])) if priors else None
    given_vertex = (np.array([1.5]), np.array([[0.3]])) if priors else None
    for i, (u, degree, z_e, z_v) in enumerate(walk.steps()):
        c = ref.step(u, degree, z_e, z_v)
        check_counts(c)
        assert c["pruned_gate"] == c["pruned_posterior"] == c["revivals"] == c["replayed"] == 0
        assert ref.dormant == []
        th = true_hypothesis(world, walk, i + 1)
        found = matching_leaves(ref, th)
        assert found, "the true hypothesis is not among the leaves"
        expect = independent_log_likelihood(
            world, walk, i + 1, likelihood, given_edge, given_vertex, ref_p
        )
        assert any(h.log_likelihood == pytest.approx(expect, rel=1e-9, abs=1e-9) for h in found)
        assert math.fsum(h.posterior for h in ref.leaves) == pytest.approx(1.0)
        for h in ref.leaves:
            assert not planar or is_planar(h.slots)
        if len(ref.leaves) > MAX_TREE:
            break


def departure_degrees(h, us):
    """Degrees of the vertices a leaf's own map departs from along the inputs (the map
    fixes the path when no slip happened: start (0, 0), slot (arrival + u) mod deg)."""
    v, a = 0, 0
    out = []
    for u in us:
        deg = len(h.slots[v])
        out.append(deg)
        v, a = h.slots[v][(a + u) % deg]
    return out


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 4),
    planar=st.booleans(),
    steps=st.integers(1, 5),
    p_slip=st.sampled_from([0.1, 0.5]),
    degree_test=st.booleans(),
)
def test_slips_only_add_hypotheses(seed, n, planar, steps, p_slip, degree_test):
    # With tests 2 and 4 off, every leaf of the paper's tree (p_slip = 0) is also a leaf
    # with p_slip > 0 (the same departures, no slip), with the same statistics and
    # log-likelihood + log(1 - p) for each departure from a vertex of degree >= 2.
    rng = np.random.default_rng(seed)
    world = small_world(rng, n, planar)
    walk = small_walk(rng, world, steps)
    kw = dict(
        edge_noise=NOISE,
        vertex_noise=NOISE,
        gate=None,
        posterior_threshold=0.0,
        allow_self_loops=True,
        planarity=planar,
        degree_test=degree_test,
    )
    paper = Reference(walk.initial_degree, walk.initial_vertex_measurement, **kw)
    slipping = Reference(walk.initial_degree, walk.initial_vertex_measurement, p_slip=p_slip, **kw)
    us = []
    for u, degree, z_e, z_v in walk.steps():
        paper.step(u, degree, z_e, z_v)
        slipping.step(u, degree, z_e, z_v)
        us.append(u)
        by_key = {}
        for h in slipping.leaves:
            by_key.setdefault(h.key(), []).append(h)
        for h in paper.leaves:
            same = [
                g
                for g in by_key.get(h.key(), [])
                if g.edges == h.edges
                and g.edge_counts == h.edge_counts
                and g.vertex_counts == h.vertex_counts
                and all(np.array_equal(x, y) for x, y in zip(g.edge_means, h.edge_means))
                and all(np.array_equal(x, y) for x, y in zip(g.vertex_means, h.vertex_means))
            ]
            assert same
            shift = sum(math.log(1 - p_slip) for d in departure_degrees(h, us) if d >= 2)
            assert any(
                g.log_likelihood == pytest.approx(h.log_likelihood + shift, abs=1e-9) for g in same
            )
        if len(slipping.leaves) > MAX_TREE:
            break


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 5),
    steps=st.integers(1, 8),
    gate=st.sampled_from([None, 16.0, 2.0]),
    p_slip=st.sampled_from([0.0, 0.2]),
)
def test_predictive_changes_scores_not_the_tests(seed, n, steps, gate, p_slip):
    # The gate and tests 1 and 3 see the same d^2 and maps under either likelihood, so
    # with the posterior test off the leaves (in order) and the counts are the same.
    rng = np.random.default_rng(seed)
    world = small_world(rng, n, planar=False)
    walk = small_walk(rng, world, steps, p_slip=p_slip)
    kw = dict(
        edge_noise=NOISE,
        vertex_noise=NOISE,
        gate=gate,
        posterior_threshold=0.0,
        allow_self_loops=True,
        p_slip=p_slip,
    )
    z0 = walk.initial_vertex_measurement
    paper = Reference(walk.initial_degree, z0, likelihood="paper", **kw)
    predictive = Reference(walk.initial_degree, z0, likelihood="predictive", **kw)
    for step in walk.steps():
        try:
            expected = paper.step(*step)
        except TrackingLost:
            with pytest.raises(TrackingLost):
                predictive.step(*step)
            break
        assert predictive.step(*step) == expected
        assert [h.key() for h in predictive.leaves] == [h.key() for h in paper.leaves]
        if len(paper.leaves) > MAX_TREE:
            break


@settings(max_examples=150, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 5),
    steps=st.integers(1, 10),
    gate=st.sampled_from([0.5, 2.0, 6.0]),
    tau=st.sampled_from([0.0, 0.05, 0.3]),
    limit=st.sampled_from([None, 2]),
    revival=st.sampled_from([1, 2, 4]),
    p_slip=st.sampled_from([0.0, 0.1]),
)
def test_revival_properties(seed, n, steps, gate, tau, limit, revival, p_slip):
    # Strict tests lose the track often. Run the tracker with and without revival side
    # by side: until the first revival they agree bit for bit; a revival happens exactly
    # where the plain tracker loses the track; a failed step changes nothing; the
    # dormant set stays ordered and within its bound.
    rng = np.random.default_rng(seed)
    world = small_world(rng, n, planar=False)
    walk = small_walk(rng, world, steps, p_slip=p_slip)
    kw = dict(
        edge_noise=NOISE,
        vertex_noise=NOISE,
        gate=gate,
        posterior_threshold=tau,
        allow_self_loops=True,
        max_hypotheses=limit,
        p_slip=p_slip,
    )
    z0 = walk.initial_vertex_measurement
    plain = Reference(walk.initial_degree, z0, **kw)
    ref = Reference(walk.initial_degree, z0, revival=revival, **kw)
    together = True  # no revival yet: both trackers hold the same leaves
    for step in walk.steps():
        plain_lost = False
        if together:
            try:
                expected = plain.step(*step)
            except TrackingLost:
                plain_lost = True
        before = snapshot(ref)
        try:
            c = ref.step(*step)
        except TrackingLost:
            assert not together or plain_lost
            assert snapshot(ref) == before
            break
        assert 0 <= c["revivals"] <= revival
        assert c["replayed"] >= c["revivals"] and (c["replayed"] > 0) == (c["revivals"] > 0)
        if together:
            assert (c["revivals"] > 0) == plain_lost
            if plain_lost:
                assert before[2], "revived without a dormant branch"
                together = False
            else:
                assert {key: c[key] for key in expected} == expected
                assert snapshot(ref)[0] == snapshot(plain)[0]
        check_counts(c)
        assert ref.k == len(ref.history) and ref.leaves
        assert math.fsum(h.posterior for h in ref.leaves) == pytest.approx(1.0)
        assert len(ref.dormant) <= revival
        keys = [d.sort_key() for d in ref.dormant]
        assert keys == sorted(keys)
        serials = [d.serial for d in ref.dormant]
        assert len(set(serials)) == len(serials) and all(s < ref.next_serial for s in serials)
        assert all(1 <= d.step <= ref.k for d in ref.dormant)
        if len(ref.leaves) > MAX_TREE:
            break


# --- beyond the paper: revival when the fit collapses ----------------------------------

# collapse_ref is lost_track_ref's "posterior" walk (derivations at DROPS): after step 3
# the one leaf is the new-vertex branch at (1, 1), log L 0, and the dormant set holds the
# two step-2 closures onto (0, 1) and (0, 2) (serials 0, 1; log L -6.25 each; N 2).
# Step 4 (u 2) returns to vertex 0 along edge 0 (every edge d^2 is 0):
#  the new-vertex branch (N 3): vertex 0 at (mu 0, M 1), C = 2: d^2 = z^2 / 2, gain
#    -z^2 / 4 (gate 16: passes for |z| <= 4 sqrt 2);
#  a closure replayed from step 2: step 3 moves it back to (1, 1) along its closure edge
#    (vertex 1 at (0, 1): d^2 0, so log L stays -6.25, p 1/2 each among the two); step 4
#    reaches vertex 0 at (mu 2.5, M 2), C = 1.5: d^2 = (z - 2.5)^2 / 1.5.
# z = 5: gain -6.25; the closures get d^2 = 25 / 6, log L = -6.25 - 25 / 12.
#  Unnormalised log-posteriors at step 4 (BIC log 4): -6.25 - 3 log 4 (own), then
#  -6.25 - 25 / 12 - 2 log 4 twice (replayed).
Z4 = 5.0
OWN = -6.25 - 3 * math.log(4)
REPLAYED = -6.25 - 25 / 12 - 2 * math.log(4)


def collapse_ref(collapse, **kw):
    kw.setdefault("posterior_threshold", 0.01)
    ref = Reference(3, 0.0, edge_noise=1.0, vertex_noise=1.0, revival=2, collapse=collapse, **kw)
    ref.step(0, 3, 0.0, 0.0)
    ref.step(1, 3, 0.0, 5.0)
    ref.step(0, 3, 0.0, 0.0)
    assert [(d.step, d.serial) for d in ref.dormant] == [(2, 0), (2, 1)] and len(ref.leaves) == 1
    return ref


def posteriors(unnormalised):
    p = np.exp(np.array(unnormalised) - max(unnormalised))
    return (p / p.sum()).tolist()


def test_collapse_revives_the_whole_dormant_set():
    plain = collapse_ref(None)
    expected = plain.step(2, 3, 0.0, Z4)
    assert expected["revivals"] == 0 and expected["leaves"] == 1
    assert plain.leaves[0].log_likelihood == -6.25 and len(plain.dormant) == 2

    ref = collapse_ref(5.0)
    c = ref.step(2, 3, 0.0, Z4)
    # Gain -6.25 < -5: both closures revived at step 2, steps 3 and 4 replayed (2 passes).
    assert c == {**expected, "revivals": 2, "replayed": 2, "leaves": 3}
    assert ref.k == 4 and len(ref.history) == 4
    own, r1, r2 = ref.leaves  # the step's own leaf first, then the replayed in D's order
    assert own.slots == [[(1, 0), None, None], [(0, 0), (2, 0), None], [(1, 1), None, None]]
    assert r1.slots == [[(1, 0), (1, 1), None], [(0, 0), (0, 1), None]]
    assert r2.slots == [[(1, 0), None, (1, 1)], [(0, 0), (0, 2), None]]
    assert states(ref) == [(0, 0)] * 3
    assert own.log_likelihood == -6.25
    for h in (r1, r2):
        # Steps 3 and 4 scored with their own measurements: vertex 0 saw z_v0, z_v2, z_v4;
        # vertex 1 z_v1, z_v3; edge 0 steps 1 and 4; the closure edge steps 2 and 3.
        assert h.log_likelihood == pytest.approx(-6.25 - 25 / 12, rel=1e-12)
        assert h.vertex_counts == [3, 2] and h.edge_counts == [2, 2]
        assert h.vertex_means[0].tolist() == pytest.approx([10 / 3])
    # Normalised over all three (BIC log 4); no posterior test (tau 0.01 is below them).
    expect = posteriors([OWN, REPLAYED, REPLAYED])
    assert [h.posterior for h in ref.leaves] == pytest.approx(expect, rel=1e-12)
    assert math.fsum(h.posterior for h in ref.leaves) == pytest.approx(1.0, abs=1e-12)
    # The dormant set was taken out whole; the replay passes dropped nothing.
    assert ref.dormant == [] and ref.next_serial == 2


def test_collapse_limit_cuts_the_least_probable_in_order():
    # max_hypotheses 2: the normal passes never exceed it; the final three do. The
    # replayed closures tie: the first in order is kept. Renormalised over the two kept.
    ref = collapse_ref(5.0, max_hypotheses=2)
    c = ref.step(2, 3, 0.0, Z4)
    assert c["revivals"] == 2 and c["replayed"] == 2
    assert c["leaves"] == 2 and c["pruned_limit"] == 1
    assert ref.leaves[1].slots == [[(1, 0), (1, 1), None], [(0, 0), (0, 1), None]]
    expect = posteriors([OWN, REPLAYED])
    assert [h.posterior for h in ref.leaves] == pytest.approx(expect, rel=1e-12)
    assert ref.dormant == []  # the cut leaf is dropped, not made dormant

    # max_hypotheses 1: the replay pass of step 3 has two leaves (p 1/2 each) and cuts
    # the second, which becomes dormant as dropped at step 3 (score log 1/2, the next
    # serial). The final two: the own leaf (1/64 > e^(-25/12) / 16) is kept.
    ref = collapse_ref(5.0, max_hypotheses=1)
    c = ref.step(2, 3, 0.0, Z4)
    assert c["revivals"] == 2 and c["replayed"] == 2
    assert c["leaves"] == 1 and c["pruned_limit"] == 1
    (h,) = ref.leaves
    assert h.num_vertices == 3 and h.log_posterior == 0.0
    assert [(d.step, d.serial) for d in ref.dormant] == [(3, 2)] and ref.next_serial == 3
    assert ref.dormant[0].score == pytest.approx(-math.log(2), rel=1e-12)
    (d,) = ref.dormant
    assert d.hypothesis.slots == [[(1, 0), None, (1, 1)], [(0, 0), (0, 2), None]]
    assert (d.hypothesis.vertex, d.hypothesis.arrival_edge) == (1, 1)


def test_collapse_failed_replay_pass_empties_the_replayed_leaves():
    # z = -3: the own leaf passes (d^2 4.5), gain -2.25 < -1. The replayed closures are
    # gated at step 4 ((-5.5)^2 / 1.5 > 16): that pass fails, adds nothing to the
    # dormant set, and no branch is left to replay. Only the own leaf remains.
    ref = collapse_ref(1.0)
    c = ref.step(2, 3, 0.0, -3.0)
    assert c["revivals"] == 2 and c["replayed"] == 2 and c["leaves"] == 1
    assert c["pruned_gate"] == 0  # the report's counts are of the step's own pass
    (h,) = ref.leaves
    assert h.num_vertices == 3 and h.log_posterior == 0.0 and h.log_likelihood == -2.25
    assert ref.dormant == [] and ref.next_serial == 2


def test_collapse_does_not_fire_unless_best_gain_below_minus_c():
    # Gain -6.25 exactly: c = 6.25 does not fire (strictly below), nor does a huge c;
    # the next float below 6.25 does.
    plain = collapse_ref(None)
    expected = plain.step(2, 3, 0.0, Z4)
    for c in (6.25, 1e300):
        ref = collapse_ref(c)
        assert ref.step(2, 3, 0.0, Z4) == expected
        assert snapshot(ref) == snapshot(plain)
    ref = collapse_ref(math.nextafter(6.25, 0.0))
    assert ref.step(2, 3, 0.0, Z4)["revivals"] == 2
    # Gain 0 (z = 0, the own leaf fits perfectly): no collapse whatever c.
    plain = collapse_ref(None)
    expected = plain.step(2, 3, 0.0, 0.0)
    ref = collapse_ref(1e-300)
    assert ref.step(2, 3, 0.0, 0.0) == expected
    assert snapshot(ref) == snapshot(plain)


def test_collapse_needs_a_dormant_branch_and_no_revival_this_step():
    # An empty dormant set: nothing happens (revival 1 keeps one closure; after
    # reviving it in a collapse the set is empty and a second bad step changes nothing).
    ref = Reference(3, 0.0, edge_noise=1.0, vertex_noise=1.0, revival=1, collapse=1e-9)
    ref.step(0, 3, 0.0, 0.0)
    assert ref.dormant == []
    plain = Reference(3, 0.0, edge_noise=1.0, vertex_noise=1.0, revival=1)
    plain.step(0, 3, 0.0, 0.0)
    # u 0 returns along edge 0 to vertex 0 with z_v 1: gain -1/4, but nothing dormant.
    assert ref.step(0, 3, 0.0, 1.0) == plain.step(0, 3, 0.0, 1.0)
    assert snapshot(ref) == snapshot(plain)
    # A step that revived (lost_track_ref's step 4) does not also collapse: the revived
    # closure's gain this step is -4/3 < -1e-9 and the other closure is still dormant.
    ref = lost_track_ref("gate", revival=2)
    ref.collapse = 1e-9
    plain = lost_track_ref("gate", revival=2)
    c = ref.step(2, 3, 0.0, 4.0)
    assert c == plain.step(2, 3, 0.0, 4.0) and c["revivals"] == 1
    assert snapshot(ref) == snapshot(plain) and len(ref.dormant) == 1


def test_collapse_appends_branches_of_step_k_last():
    # Hand-built step 1: two dead ends 0 -- 1, the robot at (0, 0). Leaves P (vertex 1 at
    # mean 0) and Q (mean 10); a dormant branch R (mean 3, log L 0, score -1, serial 0,
    # dropped at step 1). Step 2, u 0, z_v 3, R = 1, gate 16: P moves to (1, 0),
    # d^2 9/2, log L -2.25, gain -2.25 < -1; Q's child is gated (49 / 2 > 16), log L
    # -12.25, score -12.25 - (-2.25) = -10 (N 2 both), serial 1. D = [R, Q']: R is
    # replayed through step 2 (d^2 0, log L 0), Q' appended last. Final [P', R', Q'],
    # all N 2: posteriors ~ e^-2.25, 1, e^-12.25; Q' (~4.5e-6 < tau 1e-3) stays.
    slots = [[(1, 0)], [(0, 0)]]
    p, q, r = (make_hyp(slots, 0, 0) for _ in range(3))
    q.vertex_means[1] = np.array([10.0])
    r.vertex_means[1] = np.array([3.0])
    p.log_posterior = q.log_posterior = math.log(0.5)
    kw = dict(edge_noise=1.0, vertex_noise=1.0, posterior_threshold=1e-3, revival=3)
    ref = Reference(1, 0.0, collapse=1.0, **kw)
    ref.leaves = [p, q]
    ref.k = 1
    ref.history = [(0, 1, np.zeros(1), np.zeros(1))]
    ref.dormant = [DormantBranch(-1.0, 0, 1, r)]
    ref.next_serial = 1
    c = ref.step(0, 1, 0.0, 3.0)
    assert c["created"] == 2 and c["pruned_gate"] == 1 and c["pruned_limit"] == 0
    assert c["revivals"] == 2 and c["replayed"] == 1 and c["leaves"] == 3
    assert [h.vertex_means[1].tolist() for h in ref.leaves] == [[1.5], [3.0], [6.5]]
    assert [h.log_likelihood for h in ref.leaves] == [-2.25, 0.0, -12.25]
    expect = posteriors([-2.25, 0.0, -12.25])
    assert [h.posterior for h in ref.leaves] == pytest.approx(expect, rel=1e-12)
    assert ref.dormant == [] and ref.next_serial == 2
    assert r.vertex_counts == [1, 1]  # the dormant branch itself is not touched


def test_collapse_runs_no_pass_from_no_leaf():
    # Hand-built step 2: the same two dead ends; the leaf P at (1, 0), vertex 0 at mean
    # 0; a dormant branch R dropped at step 1, at (0, 0), vertex 1 at mean 3. Step 3
    # (u 0, z_v 3): P returns to vertex 0, d^2 9/2, gain -2.25 < -1. D = [R]: the replay
    # pass of step 2 (recorded z_v 100: R's move is gated, 97^2 / 2 > 16) leaves nothing,
    # and no branch of D was dropped at step 2, so step 3 has no replay pass: 1 counted.
    slots = [[(1, 0)], [(0, 0)]]
    p, r = make_hyp(slots, 1, 0), make_hyp(slots, 0, 0)
    r.vertex_means[1] = np.array([3.0])
    ref = Reference(1, 0.0, edge_noise=1.0, vertex_noise=1.0, revival=3, collapse=1.0)
    ref.leaves = [p]
    ref.k = 2
    ref.history = [(0, 1, np.zeros(1), np.zeros(1)), (0, 1, np.zeros(1), np.full(1, 100.0))]
    ref.dormant = [DormantBranch(-1.0, 0, 1, r)]
    ref.next_serial = 1
    c = ref.step(0, 1, 0.0, 3.0)
    assert c["revivals"] == 1 and c["replayed"] == 1 and c["leaves"] == 1
    assert [h.log_likelihood for h in ref.leaves] == [-2.25]
    assert ref.leaves[0].log_posterior == 0.0
    assert ref.dormant == [] and ref.next_serial == 1


def test_collapse_abandoned_when_a_replay_pass_would_raise():
    # max_hypotheses 1, on_limit "raise": the normal passes keep one leaf, but the replay
    # pass of step 3 would keep two. The collapse revival is abandoned: everything, the
    # dormant set and serials included, is as with collapse off.
    kw = dict(max_hypotheses=1, on_limit="raise")
    plain = collapse_ref(None, **kw)
    expected = plain.step(2, 3, 0.0, Z4)
    ref = collapse_ref(5.0, **kw)
    assert ref.step(2, 3, 0.0, Z4) == expected
    assert snapshot(ref) == snapshot(plain)
    assert [(d.step, d.serial) for d in ref.dormant] == [(2, 0), (2, 1)]
    # Still usable.
    assert ref.step(0, 3, 0.0, 0.0) == plain.step(0, 3, 0.0, 0.0)


def test_collapse_option_is_validated():
    for bad in (0, 0.0, -1.0, math.nan, math.inf, -math.inf, True, False, "1", [1.0]):
        with pytest.raises(ValueError, match="collapse"):
            open_ref(3, revival=2, collapse=bad)
    for value in (1.0, 2, 1e-300):  # also without revival: needs revival
        with pytest.raises(ValueError, match="collapse"):
            open_ref(3, collapse=value)
    assert open_ref(3, revival=2, collapse=2).collapse == 2.0
    assert open_ref(3, revival=2).collapse is None


@settings(max_examples=80, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 5),
    steps=st.integers(1, 8),
    gate=st.sampled_from([2.0, 6.0]),
    tau=st.sampled_from([0.05, 0.3]),
    limit=st.sampled_from([None, 3]),
    on_limit=st.sampled_from(["keep_best", "raise"]),
    revival=st.sampled_from([1, 3]),
    collapse=st.sampled_from([0.5, 2.0]),
)
def test_collapse_properties(seed, n, steps, gate, tau, limit, on_limit, revival, collapse):
    # Side by side with collapse off: until the first collapse both agree bit for bit;
    # a collapse happens exactly when the step did not revive, something is dormant and
    # the best gain is below -c; it revives the whole dormant set, counts k - j0 passes
    # and keeps the step's own leaves first.
    rng = np.random.default_rng(seed)
    world = small_world(rng, n, planar=False)
    walk = small_walk(rng, world, steps)
    kw = dict(
        edge_noise=NOISE,
        vertex_noise=NOISE,
        gate=gate,
        posterior_threshold=tau,
        allow_self_loops=True,
        max_hypotheses=limit,
        on_limit=on_limit,
        revival=revival,
    )
    z0 = walk.initial_vertex_measurement
    plain = Reference(walk.initial_degree, z0, **kw)
    ref = Reference(walk.initial_degree, z0, collapse=collapse, **kw)
    for step in walk.steps():
        before = snapshot(ref)
        try:
            expected = plain.step(*step)
        except (TrackingLost, LimitExceeded) as error:
            with pytest.raises(type(error)):
                ref.step(*step)
            assert snapshot(ref) == before
            break
        c = ref.step(*step)
        gain = max(h.log_likelihood - h.parent_log_likelihood for h in plain.leaves)
        fires = expected["revivals"] == 0 and plain.dormant and gain < -collapse
        if c == expected and snapshot(ref) == snapshot(plain):
            # Not fired, or abandoned (only a replay pass raising can abandon it).
            assert not fires or on_limit == "raise"
            continue
        assert fires
        assert c["revivals"] == len(plain.dormant)
        # One pass per step from j0 to k - 1, but none while a failed pass left nothing.
        assert 0 <= c["replayed"] <= ref.k - min(d.step for d in plain.dormant)
        others = ("created", "pruned_degree", "pruned_gate", "pruned_planarity")
        assert all(c[key] == expected[key] for key in others + ("pruned_posterior",))
        assert c["leaves"] == len(ref.leaves) >= 1
        assert c["pruned_limit"] >= expected["pruned_limit"]
        if limit is not None:
            assert len(ref.leaves) <= limit
        else:
            assert c["pruned_limit"] == expected["pruned_limit"]
            assert [h.key() for h in ref.leaves[: len(plain.leaves)]] == [
                h.key() for h in plain.leaves
            ]
        assert math.fsum(h.posterior for h in ref.leaves) == pytest.approx(1.0)
        assert len(ref.dormant) <= revival
        keys = [d.sort_key() for d in ref.dormant]
        assert keys == sorted(keys)
        assert all(plain.next_serial <= d.serial < ref.next_serial for d in ref.dormant)
        break  # the trackers differ from here on
