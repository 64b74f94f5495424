"""Tests of topo_slam.simulation: worlds, walks and the true hypothesis."""

import dataclasses

import networkx as nx
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from topo_slam.simulation import (
    TrueHypothesis,
    Walk,
    World,
    default_world,
    default_world_layout,
    random_planar_world,
    random_walk,
    random_world,
    scripted_walk,
    true_hypothesis,
)

# --------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------


def nx_embedding(world):
    """The world, every edge subdivided twice, as an nx.PlanarEmbedding.

    Edge (x, s)-(w, t) becomes x - h(x, s) - h(w, t) - w, so parallel edges and
    self-loops become a simple graph; x keeps its cyclic order of slots (the h-vertices
    have degree 2, so their order is trivial). Subdivision changes neither the faces nor
    V - E + F.
    """
    g = nx.PlanarEmbedding()
    for x, row in enumerate(world.rotation):
        prev = None
        for s in range(len(row)):
            # cw=prev inserts the new half-edge counter-clockwise next to prev.
            if prev is None:
                g.add_half_edge(("v", x), ("h", x, s))
            else:
                g.add_half_edge(("v", x), ("h", x, s), cw=prev)
            prev = ("h", x, s)
    for x, row in enumerate(world.rotation):
        for s, (w, t) in enumerate(row):
            g.add_half_edge(("h", x, s), ("v", x))
            g.add_half_edge(("h", x, s), ("h", w, t), cw=("v", x))
    return g


def nx_is_planar_embedding(world):
    try:
        nx_embedding(world).check_structure()
    except nx.NetworkXException:
        return False
    return True


def nx_genus(world):
    """Genus from networkx's own face traversal of the subdivided embedding."""
    g = nx_embedding(world)
    marked = set()
    faces = 0
    for v in g:
        for w in g.neighbors_cw_order(v):
            if (v, w) not in marked:
                faces += 1
                g.traverse_face(v, w, marked)
    comps = nx.number_connected_components(nx.Graph(g))
    twice = 2 * comps - g.number_of_nodes() + g.number_of_edges() // 2 - faces
    assert twice % 2 == 0
    return twice // 2


def truncate(walk, k):
    return Walk(
        initial_degree=walk.initial_degree,
        initial_vertex_measurement=walk.initial_vertex_measurement,
        us=walk.us[:k],
        degrees=walk.degrees[:k],
        edge_measurements=walk.edge_measurements[:k],
        vertex_measurements=walk.vertex_measurements[:k],
        true_vertices=walk.true_vertices[: k + 1],
        true_slots=walk.true_slots[: k + 1],
        slips=walk.slips[:k],
    )


def check_hypothesis_invariants(world, walk, th, k):
    n = th.num_vertices
    assert len(th.world_vertex) == n == len(set(th.world_vertex))
    explored = 0
    for x, row in enumerate(th.slots):
        assert len(row) == world.degree(th.world_vertex[x])
        for s, twin in enumerate(row):
            if twin is not None:
                explored += 1
                y, t = twin
                assert th.slots[y][t] == (x, s)
                assert (y, t) != (x, s)
    assert explored == 2 * len(th.edges)
    assert th.edge_counts.sum() == k
    assert th.vertex_counts.sum() == k + 1
    assert np.all(th.edge_counts >= 1) and np.all(th.vertex_counts >= 1)
    for x, s, w, t in th.edges:
        assert th.slots[x][s] == (w, t)
    # Slot offsets s_x recomputed from the walk: slot j of x is world slot s_x + j.
    offset = {int(walk.true_vertices[0]): int(walk.true_slots[0])}
    for i in range(1, k + 1):
        offset.setdefault(int(walk.true_vertices[i]), int(walk.true_slots[i]))
    assert tuple(offset) == th.world_vertex  # numbered by first visit
    for x, row in enumerate(th.slots):
        wx = th.world_vertex[x]
        for j, twin in enumerate(row):
            if twin is None:
                continue
            y, i = twin
            wy = th.world_vertex[y]
            d = world.degree(wx)
            assert world.rotation[wx][(offset[wx] + j) % d] == (
                wy,
                (offset[wy] + i) % world.degree(wy),
            )
    wv, ws = int(walk.true_vertices[k]), int(walk.true_slots[k])
    assert th.world_vertex[th.vertex] == wv
    assert (offset[wv] + th.arrival_edge) % world.degree(wv) == ws
    # Means agree with the paper's running update mu += (z - mu) / (M + 1).
    mu_e, m_e = {}, {}
    mu_v = {int(walk.true_vertices[0]): walk.initial_vertex_measurement.copy()}
    m_v = {int(walk.true_vertices[0]): 1}
    for i in range(k):
        v, a = int(walk.true_vertices[i]), int(walk.true_slots[i])
        e = world.edge_id(v, (a + int(walk.us[i]) + int(walk.slips[i])) % world.degree(v))
        for mu, m, key, z in (
            (mu_e, m_e, e, walk.edge_measurements[i]),
            (mu_v, m_v, int(walk.true_vertices[i + 1]), walk.vertex_measurements[i]),
        ):
            if key in m:
                mu[key] = mu[key] + (z - mu[key]) / (m[key] + 1)
                m[key] += 1
            else:
                mu[key], m[key] = z.copy(), 1
    assert list(m_e.values()) == list(th.edge_counts)
    np.testing.assert_allclose(
        np.array(list(mu_e.values())).reshape(th.edge_means.shape),
        th.edge_means,
        rtol=1e-12,
        atol=1e-12,
    )
    assert [m_v[wx] for wx in th.world_vertex] == list(th.vertex_counts)
    np.testing.assert_allclose(
        np.array([mu_v[wx] for wx in th.world_vertex]),
        th.vertex_means,
        rtol=1e-12,
        atol=1e-12,
    )


def triangle():
    # Edge list order differs from the world's own numbering on purpose.
    return World.from_edges(
        [2, 2, 2],
        [(0, 0, 1, 1), (1, 0, 2, 1), (2, 0, 0, 1)],
        [[1.0], [2.0], [3.0]],
        [[1.0], [1.0], [1.0]],
    )


def parallel_pair():
    return World.from_edges([2, 2], [(0, 0, 1, 1), (0, 1, 1, 0)], [[4.0], [6.0]], [[1.0], [1.5]])


def loop_and_pendant():
    # Vertex 0: slot 0 to the pendant vertex 1, slots 1 and 2 a self-loop.
    return World.from_edges([3, 1], [(0, 0, 1, 0), (0, 1, 0, 2)], [[2.0], [5.0]], [[1.0], [1.5]])


def nested(rows):
    return tuple(tuple(r) for r in rows)


# --------------------------------------------------------------------------------------
# World
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "rotation, match",
    [
        ((), "at least one vertex"),
        (((1, 0),), "pair"),
        ((((1, 0),), ()), "degree 0"),
        ((((0, 0), (0, 1)),), "own twin"),
        ((((0, 3),), ((0, 0),)), "out of range"),
        ((((1, 3),), ((0, 0),)), "slot out of range"),
        ((((5, 0),),), "vertex out of range"),
        ((((1, 0),), ((0, 0), (0, 0))), "not involutive"),
        ((((1, 0), (1, 0)), ((0, 0),)), "not involutive"),
        ((((1,),), ((0, 0),)), "pair"),
        ((((1.0, 0),), ((0, 0),)), "pair"),
    ],
)
def test_world_rejects_bad_rotation(rotation, match):
    with pytest.raises(ValueError, match=match):
        World(rotation, np.ones((1, 1)), np.ones((max(len(rotation), 1), 1)))


def test_world_rejects_bad_features():
    rot = (((1, 0),), ((0, 0),))
    World(rot, np.ones((1, 1)), np.ones((2, 1)))  # valid
    with pytest.raises(ValueError, match="edge_features"):
        World(rot, np.ones(1), np.ones((2, 1)))
    with pytest.raises(ValueError, match="edge_features"):
        World(rot, np.ones((2, 1)), np.ones((2, 1)))
    with pytest.raises(ValueError, match="edge_features"):
        World(rot, np.ones((1, 0)), np.ones((2, 1)))
    with pytest.raises(ValueError, match="vertex_features"):
        World(rot, np.ones((1, 1)), np.ones((3, 1)))
    with pytest.raises(ValueError, match="vertex_features.*non-finite"):
        World(rot, np.ones((1, 1)), [[1.0], [np.nan]])
    with pytest.raises(ValueError, match="edge_features.*non-finite"):
        World(rot, [[np.inf]], np.ones((2, 1)))


def test_from_edges_rejects_bad_edge_lists():
    with pytest.raises(ValueError, match="not covered"):
        World.from_edges([2, 1], [(0, 0, 1, 0)], [[1.0]], [[1.0], [1.0]])
    with pytest.raises(ValueError, match="used by"):
        World.from_edges([1, 1], [(0, 0, 1, 0), (1, 0, 0, 0)], [[1.0], [1.0]], [[1.0], [1.0]])
    with pytest.raises(ValueError, match="itself"):
        World.from_edges([1], [(0, 0, 0, 0)], [[1.0]], [[1.0]])
    with pytest.raises(ValueError, match="out of range"):
        World.from_edges([1, 1], [(0, 0, 1, 1)], [[1.0]], [[1.0], [1.0]])
    with pytest.raises(ValueError, match="degree"):
        World.from_edges([1, 1, 0], [(0, 0, 1, 0)], [[1.0]], [[1.0]] * 3)
    with pytest.raises(ValueError, match="edge_features"):
        World.from_edges([1, 1], [(0, 0, 1, 0)], [[1.0], [2.0]], [[1.0], [1.0]])


def test_world_arrays_read_only_and_normalised():
    w = World([[[1, 0]], [np.array([0, 0])]], [[1.0]], [[1.0], [2.0]])
    assert w.rotation == (((1, 0),), ((0, 0),))
    assert all(type(v) is int for v in w.rotation[1][0])
    with pytest.raises(ValueError):
        w.edge_features[0, 0] = 5.0
    with pytest.raises(ValueError):
        w.vertex_features[0, 0] = 5.0
    assert w.edge_features.dtype == np.float64
    assert w == World((((1, 0),), ((0, 0),)), [[1.0]], [[1.0], [2.0]])
    assert hash(w) == hash(World((((1, 0),), ((0, 0),)), [[1.0]], [[1.0], [2.0]]))
    assert w != World((((1, 0),), ((0, 0),)), [[2.0]], [[1.0], [2.0]])


def test_edge_numbering_and_from_edges_reorders_features():
    w = triangle()
    assert w.rotation == (
        ((1, 1), (2, 0)),
        ((2, 1), (0, 0)),
        ((0, 1), (1, 0)),
    )
    assert w.edges() == [(0, 0, 1, 1), (0, 1, 2, 0), (1, 0, 2, 1)]
    # edge (2,0)-(0,1) was third in the list but is met second scanning (x, s).
    np.testing.assert_array_equal(w.edge_features, [[1.0], [3.0], [2.0]])
    assert [w.edge_id(x, s) for x in range(3) for s in range(2)] == [0, 1, 2, 0, 1, 2]
    assert (w.num_vertices, w.num_edges) == (3, 3)
    assert [w.degree(x) for x in range(3)] == [2, 2, 2]
    for e, (x, s, v, t) in enumerate(w.edges()):
        assert (x, s) < (v, t)
        assert w.edge_id(x, s) == w.edge_id(v, t) == e


@pytest.mark.parametrize(
    "world, genus",
    [
        (triangle(), 0),
        (parallel_pair(), 0),
        (loop_and_pendant(), 0),
        # One vertex, two nested self-loops: planar; interleaved: a torus.
        (World(nested([[(0, 1), (0, 0), (0, 3), (0, 2)]]), np.ones((2, 1)), [[1]]), 0),
        (World(nested([[(0, 2), (0, 3), (0, 0), (0, 1)]]), np.ones((2, 1)), [[1]]), 1),
        # Three parallel edges: reversed order at the far end is planar, same order not.
        (
            World.from_edges(
                [3, 3],
                [(0, 0, 1, 0), (0, 1, 1, 2), (0, 2, 1, 1)],
                np.ones((3, 1)),
                np.ones((2, 1)),
            ),
            0,
        ),
        (
            World.from_edges(
                [3, 3],
                [(0, 0, 1, 0), (0, 1, 1, 1), (0, 2, 1, 2)],
                np.ones((3, 1)),
                np.ones((2, 1)),
            ),
            1,
        ),
    ],
)
def test_genus_hand_examples(world, genus):
    assert world.genus() == genus
    assert world.is_planar() == (genus == 0)
    assert nx_genus(world) == genus
    assert nx_is_planar_embedding(world) == (genus == 0)


def test_nx_embedding_keeps_counter_clockwise_order():
    w = default_world()
    g = nx_embedding(w)
    for x in range(w.num_vertices):
        cw = [h[2] for h in g.neighbors_cw_order(("v", x))]
        d = w.degree(x)
        start = cw[0]
        assert cw == [(start - i) % d for i in range(d)]


def test_disconnected_world_counts_components():
    # Two separate two-vertex edges: V - E + F = 4 - 2 + 2 = 2 * 2 components.
    w = World.from_edges(
        [1, 1, 1, 1], [(0, 0, 1, 0), (2, 0, 3, 0)], np.ones((2, 1)), np.ones((4, 1))
    )
    assert not w.is_connected()
    assert w.is_planar() and w.genus() == 0


def test_random_world_planarity_matches_networkx():
    rng = np.random.default_rng(12345)
    outcomes = set()
    for _ in range(150):
        n = int(rng.integers(1, 9))
        m = max(n - 1, 1) + int(rng.integers(0, 6))
        loops = n == 1 or bool(rng.integers(2))
        w = random_world(rng, n, m, allow_self_loops=loops)
        assert w.is_connected()
        assert (w.num_vertices, w.num_edges) == (n, m)
        planar = w.is_planar()
        outcomes.add(planar)
        assert nx_is_planar_embedding(w) == planar
        assert nx_genus(w) == w.genus() >= 0
        if planar:
            # A planar rotation system has a planar underlying graph.
            assert nx.check_planarity(nx.Graph(nx_embedding(w)))[0]
        if m == n - 1:
            assert planar  # trees embed in the plane whatever the order
    assert outcomes == {True, False}


def test_random_world_without_self_loops():
    rng = np.random.default_rng(7)
    for _ in range(30):
        w = random_world(rng, 4, 12, allow_self_loops=False)
        assert all(x != v for x, _, v, _ in w.edges())
    with pytest.raises(ValueError):
        random_world(rng, 1, 1, allow_self_loops=False)
    with pytest.raises(ValueError):
        random_world(rng, 5, 3)


@settings(max_examples=80, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 40),
    extra=st.integers(0, 25),
    allow_parallel=st.booleans(),
    allow_self_loops=st.booleans(),
)
def test_random_planar_world_is_planar(seed, n, extra, allow_parallel, allow_self_loops):
    assume(n > 1 or allow_self_loops)
    rng = np.random.default_rng(seed)
    w = random_planar_world(
        rng,
        n,
        extra_edges=extra,
        allow_parallel=allow_parallel,
        allow_self_loops=allow_self_loops,
    )
    assert w.num_vertices == n
    assert w.is_connected()
    assert all(w.degree(x) >= 1 for x in range(n))
    assert w.is_planar() and w.genus() == 0
    assert nx_is_planar_embedding(w)
    assert w.num_edges <= max(n - 1 + extra, 1)
    if allow_parallel and allow_self_loops:
        assert w.num_edges == max(n - 1 + extra, 1)
    ends = [(min(x, v), max(x, v)) for x, _, v, _ in w.edges()]
    if not allow_self_loops:
        assert all(a != b for a, b in ends)
    if not allow_parallel:
        assert len(set(ends)) == len(ends)
    assert set(w.edge_features[:, 0]) <= {1.0, 2.0, 3.0}
    assert set(w.vertex_features[:, 0]) <= {1.0, 2.0}


def test_random_planar_world_makes_parallel_edges_and_self_loops():
    rng = np.random.default_rng(3)
    parallel = loops = 0
    for _ in range(20):
        w = random_planar_world(rng, 10, extra_edges=8)
        ends = [(min(x, v), max(x, v)) for x, _, v, _ in w.edges()]
        loops += sum(a == b for a, b in ends)
        parallel += len(ends) - len(set(ends))
    assert parallel > 0 and loops > 0


def test_random_planar_world_reproducible_and_vector_features():
    a = random_planar_world(np.random.default_rng(9), 12, extra_edges=4)
    b = random_planar_world(np.random.default_rng(9), 12, extra_edges=4)
    assert a == b
    w = random_planar_world(
        np.random.default_rng(1),
        8,
        edge_values=[[1.0, 0.0], [2.0, 1.0]],
        vertex_values=[[1.0, 2.0, 3.0]],
    )
    assert w.edge_features.shape == (w.num_edges, 2)
    assert w.vertex_features.shape == (8, 3)
    with pytest.raises(ValueError):
        random_planar_world(np.random.default_rng(0), 1, allow_self_loops=False)


def test_default_world():
    w = default_world()
    assert 12 <= w.num_vertices <= 16
    assert w.is_planar() and w.is_connected()
    assert nx_is_planar_embedding(w)
    degrees = sorted(w.degree(x) for x in range(w.num_vertices))
    assert set(degrees) == {1, 3, 4}
    assert w.num_edges - w.num_vertices + 1 == 2  # two corridor loops
    lengths = set(w.edge_features[:, 0])
    assert lengths == {2.0, 4.0, 6.0}
    assert set(w.vertex_features[:, 0]) == {1.0, 1.5}
    # Perceptual aliasing: places look alike by degree and clearance.
    signatures = [(w.degree(x), w.vertex_features[x, 0]) for x in range(w.num_vertices)]
    counts = {s: signatures.count(s) for s in set(signatures)}
    assert max(counts.values()) >= 4 and len(counts) <= 5
    # Built from the layout: lengths are distances, slots counter-clockwise by angle.
    xy = default_world_layout()
    assert xy.shape == (w.num_vertices, 2)
    for e, (x, _, v, _) in enumerate(w.edges()):
        assert w.edge_features[e, 0] == pytest.approx(np.linalg.norm(xy[x] - xy[v]))
    for x in range(w.num_vertices):
        angles = [np.arctan2(*(xy[v] - xy[x])[::-1]) % (2 * np.pi) for v, _ in w.rotation[x]]
        assert angles == sorted(angles)


# --------------------------------------------------------------------------------------
# Walks
# --------------------------------------------------------------------------------------


def test_random_walk_follows_rotation():
    rng = np.random.default_rng(0)
    w = random_planar_world(rng, 20, extra_edges=6)
    walk = random_walk(w, 300, rng, start=3, start_slot=w.degree(3) - 1)
    assert len(walk) == 300
    assert walk.initial_degree == w.degree(3)
    assert walk.true_vertices[0] == 3 and walk.true_slots[0] == w.degree(3) - 1
    for i in range(len(walk)):
        v, a = walk.true_vertices[i], walk.true_slots[i]
        d = w.degree(v)
        assert 0 <= walk.us[i] < d
        assert w.rotation[v][(a + walk.us[i]) % d] == (
            walk.true_vertices[i + 1],
            walk.true_slots[i + 1],
        )
        assert walk.degrees[i] == w.degree(walk.true_vertices[i + 1])
    assert walk.edge_measurements.shape == (300, 1)
    assert walk.vertex_measurements.shape == (300, 1)
    assert walk.initial_vertex_measurement.shape == (1,)
    with pytest.raises(ValueError):
        walk.us[0] = 1
    steps = list(walk.steps())
    assert len(steps) == 300 and steps[0][0] == walk.us[0]


def test_random_walk_reproducible_and_policies():
    w = default_world()
    a = random_walk(w, 50, np.random.default_rng(5))
    b = random_walk(w, 50, np.random.default_rng(5))
    assert a == b
    nr = random_walk(w, 500, np.random.default_rng(6), policy="no_reversal")
    deg_at = np.array([w.degree(v) for v in nr.true_vertices[:-1]])
    assert np.all(nr.us[deg_at > 1] != 0)
    assert np.all(nr.us[deg_at == 1] == 0)
    un = random_walk(w, 500, np.random.default_rng(6))
    assert np.any(un.us[np.array([w.degree(v) for v in un.true_vertices[:-1]]) > 1] == 0)
    with pytest.raises(ValueError, match="policy"):
        random_walk(w, 5, np.random.default_rng(0), policy="greedy")
    with pytest.raises(ValueError):
        random_walk(w, 5, np.random.default_rng(0), start=99)
    with pytest.raises(ValueError):
        random_walk(w, 5, np.random.default_rng(0), start_slot=3)
    with pytest.raises(ValueError):
        random_walk(w, 5, np.random.default_rng(0), edge_sd=[0.1, 0.2])
    with pytest.raises(ValueError):
        random_walk(w, 5, np.random.default_rng(0), vertex_sd=-1.0)


def test_random_walk_noise_statistics():
    w = default_world()
    k = 20000
    walk = random_walk(w, k, np.random.default_rng(11), edge_sd=0.2, vertex_sd=0.05)
    edge_ids = [
        w.edge_id(v, (a + u) % w.degree(v))
        for v, a, u in zip(walk.true_vertices[:-1], walk.true_slots[:-1], walk.us)
    ]
    err_e = walk.edge_measurements - w.edge_features[edge_ids]
    err_v = walk.vertex_measurements - w.vertex_features[walk.true_vertices[1:]]
    assert abs(err_e.mean()) < 5 * 0.2 / np.sqrt(k)
    assert abs(err_v.mean()) < 5 * 0.05 / np.sqrt(k)
    assert err_e.std() == pytest.approx(0.2, rel=0.05)
    assert err_v.std() == pytest.approx(0.05, rel=0.05)
    # Per-component standard deviations.
    w2 = random_planar_world(
        np.random.default_rng(2),
        10,
        edge_values=[[1.0, 5.0]],
        vertex_values=[[1.0, 2.0], [3.0, 4.0]],
    )
    walk2 = random_walk(w2, k, np.random.default_rng(3), edge_sd=[0.1, 0.0], vertex_sd=[0.3, 0.01])
    err = walk2.edge_measurements - np.array([1.0, 5.0])
    assert err[:, 0].std() == pytest.approx(0.1, rel=0.05)
    assert np.all(err[:, 1] == 0.0)
    errv = walk2.vertex_measurements - w2.vertex_features[walk2.true_vertices[1:]]
    np.testing.assert_allclose(errv.std(axis=0), [0.3, 0.01], rtol=0.05)
    z0_err = walk2.initial_vertex_measurement - w2.vertex_features[0]
    assert np.all(np.abs(z0_err) < 5 * np.array([0.3, 0.01]))


def test_noise_free_walk_measures_true_features():
    w = default_world()
    walk = random_walk(w, 100, np.random.default_rng(1), edge_sd=0.0, vertex_sd=0.0)
    np.testing.assert_array_equal(
        walk.vertex_measurements, w.vertex_features[walk.true_vertices[1:]]
    )
    np.testing.assert_array_equal(walk.initial_vertex_measurement, w.vertex_features[0])


# The fields of a small valid walk, for tests that vary one of them.
VALID_WALK = {
    "initial_degree": 2,
    "initial_vertex_measurement": [1.0],
    "us": [0, 1],
    "degrees": [2, 2],
    "edge_measurements": [[1.0], [1.0]],
    "vertex_measurements": [[1.0], [1.0]],
    "true_vertices": [0, 1, 0],
    "true_slots": [0, 0, 0],
}


def test_walk_validation():
    ok = dict(VALID_WALK)
    assert len(Walk(**ok)) == 2
    for field, bad in [
        ("initial_degree", 0),
        ("us", [0.5, 1.0]),
        ("degrees", [2]),
        ("degrees", [2, 0]),
        ("edge_measurements", [1.0, 1.0]),
        ("vertex_measurements", [[1.0, 2.0], [1.0, 2.0]]),
        ("true_vertices", [0, 1]),
        ("true_slots", [0, 0, 0, 0]),
    ]:
        with pytest.raises(ValueError):
            Walk(**{**ok, field: bad})


def test_walk_without_slips_is_unchanged():
    # Recorded with the simulator before p_slip existed: the same seed gives the same
    # walk, and p_slip=0 draws no extra random numbers (the generator ends in the same
    # state).
    w = default_world()
    for kwargs in ({}, {"p_slip": 0.0}):
        rng = np.random.default_rng(5)
        walk = random_walk(w, 12, rng, policy="no_reversal", **kwargs)
        assert walk.us.tolist() == [2, 0, 2, 1, 3, 0, 2, 2, 0, 2, 1, 2]
        assert walk.true_vertices.tolist() == [0, 7, 0, 4, 5, 12, 5, 2, 9, 2, 5, 6, 13]
        assert walk.true_slots.tolist() == [0, 0, 2, 2, 2, 0, 1, 1, 0, 3, 3, 1, 0]
        assert walk.edge_measurements[:3, 0].tolist() == [
            1.9370711905938445,
            1.9511994176723142,
            3.9286686628367757,
        ]
        assert walk.vertex_measurements[-1, 0] == 1.3836774026555252
        assert walk.initial_vertex_measurement[0] == 1.0109706399321807
        assert rng.random() == 0.7074955673371773
        assert walk.slips.tolist() == [0] * 12
        assert walk.slips.dtype == np.int64
        with pytest.raises(ValueError):
            walk.slips[0] = 1


def test_walk_slips_field():
    ok = dict(VALID_WALK)
    plain = Walk(**ok)
    assert plain.slips.tolist() == [0, 0]
    zeros = Walk(**ok, slips=[0, 0])
    assert zeros == plain and hash(zeros) == hash(plain)
    slipped = Walk(**ok, slips=[1, -1])
    assert slipped != plain and slipped.slips.tolist() == [1, -1]
    assert truncate(slipped, 1).slips.tolist() == [1]
    for bad in ([0], [0, 2], [-2, 0], [0.0, 1.0], [[0, 0]]):
        with pytest.raises(ValueError, match="slips"):
            Walk(**ok, slips=bad)
    empty = scripted_walk(triangle(), [])
    assert empty.slips.shape == (0,) and empty.slips.dtype == np.int64


@pytest.mark.parametrize("bad", [-0.1, 1.0, 1.5, float("nan"), "often", None])
def test_random_walk_rejects_bad_p_slip(bad):
    with pytest.raises(ValueError, match="p_slip"):
        random_walk(default_world(), 5, np.random.default_rng(0), p_slip=bad)


def test_slips_follow_the_degree_rule_and_their_rates():
    # docs/beyond-the-paper.md: with probability p the robot leaves by a neighbouring
    # slot, +1 or -1 with equal probability at degree >= 3, the other slot (+1) at
    # degree 2, never at degree 1.
    k, p = 20000, 0.3
    w = default_world()  # degrees 1, 3 and 4
    walk = random_walk(w, k, np.random.default_rng(12), p_slip=p)
    deg = np.array([w.degree(v) for v in walk.true_vertices[:-1]])
    assert np.all(walk.slips[deg == 1] == 0)
    big = walk.slips[deg >= 3]
    n = len(big)
    assert n > 5000
    sd = np.sqrt(p * (1 - p) / n)
    assert abs(np.mean(big != 0) - p) < 5 * sd
    assert abs(np.mean(big == 1) - np.mean(big == -1)) < 5 * np.sqrt(p / n)
    ring = triangle()  # every degree 2
    walk2 = random_walk(ring, k, np.random.default_rng(13), p_slip=p)
    assert set(walk2.slips.tolist()) == {0, 1}
    assert abs(np.mean(walk2.slips) - p) < 5 * np.sqrt(p * (1 - p) / k)


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 10),
    planar=st.booleans(),
    steps=st.integers(0, 40),
    p_slip=st.floats(0.05, 0.95),
)
def test_slipping_walk_follows_the_path_driven(seed, n, planar, steps, p_slip):
    rng = np.random.default_rng(seed)
    if planar:
        w = random_planar_world(rng, n, extra_edges=int(rng.integers(0, 5)))
    else:
        w = random_world(rng, n, max(n - 1, 1) + int(rng.integers(0, 5)))
    start = int(rng.integers(n))
    walk = random_walk(
        w,
        steps,
        rng,
        start=start,
        start_slot=int(rng.integers(w.degree(start))),
        edge_sd=0.0,
        vertex_sd=0.0,
        p_slip=p_slip,
    )
    assert walk.slips.shape == (steps,)
    for i in range(steps):
        v, a = int(walk.true_vertices[i]), int(walk.true_slots[i])
        d = w.degree(v)
        slip = int(walk.slips[i])
        assert 0 <= walk.us[i] < d  # the intended input
        assert slip in ({0} if d == 1 else {0, 1} if d == 2 else {-1, 0, 1})
        beta = (a + int(walk.us[i]) + slip) % d
        assert w.rotation[v][beta] == (walk.true_vertices[i + 1], walk.true_slots[i + 1])
        assert walk.degrees[i] == w.degree(walk.true_vertices[i + 1])
        assert walk.edge_measurements[i].tolist() == w.edge_features[w.edge_id(v, beta)].tolist()
    th = true_hypothesis(w, walk)
    check_hypothesis_invariants(w, walk, th, steps)
    # The truth depends on the slots driven only: the same walk with the slips folded
    # into the inputs has the same true hypothesis.
    folded = dataclasses.replace(walk, us=walk.us + walk.slips, slips=None)
    assert true_hypothesis(w, folded) == th
    if np.any(walk.slips != 0):
        with pytest.raises(ValueError, match="rotation"):
            true_hypothesis(w, dataclasses.replace(walk, slips=None))
    for k in (0, steps // 2):
        assert true_hypothesis(w, walk, k) == true_hypothesis(w, truncate(walk, k))


# --------------------------------------------------------------------------------------
# True hypothesis
# --------------------------------------------------------------------------------------


def assert_hypothesis(th, *, slots, vertex, arrival_edge, edges, edge_means,
                      edge_counts, vertex_means, vertex_counts, world_vertex):  # fmt: skip
    assert th.slots == slots
    assert (th.vertex, th.arrival_edge) == (vertex, arrival_edge)
    assert th.edges == edges
    np.testing.assert_allclose(th.edge_means, edge_means, rtol=0, atol=1e-12)
    assert th.edge_counts.tolist() == edge_counts
    np.testing.assert_allclose(th.vertex_means, vertex_means, rtol=0, atol=1e-12)
    assert th.vertex_counts.tolist() == vertex_counts
    assert th.world_vertex == world_vertex
    assert th.key() == (slots, vertex, arrival_edge)


def test_true_hypothesis_triangle_by_hand():
    w = triangle()
    # Start at 0 having arrived by slot 1; u = 1 four times goes round 0-1-2-0-1.
    walk = Walk(
        initial_degree=2,
        initial_vertex_measurement=[10.0],
        us=[1, 1, 1, 1],
        degrees=[2, 2, 2, 2],
        edge_measurements=[[1.1], [2.1], [3.1], [0.9]],
        vertex_measurements=[[11.0], [12.0], [13.0], [14.0]],
        true_vertices=[0, 1, 2, 0, 1],
        true_slots=[1, 1, 1, 1, 1],
    )
    assert scripted_walk(w, [1, 1, 1, 1], start=0, start_slot=1).true_slots.tolist() == [1] * 5
    assert_hypothesis(
        true_hypothesis(w, walk),
        slots=(((2, 1), (1, 0)), ((0, 1), (2, 0)), ((1, 1), (0, 0))),
        vertex=1,
        arrival_edge=0,
        edges=((0, 1, 1, 0), (1, 1, 2, 0), (2, 1, 0, 0)),
        edge_means=[[1.0], [2.1], [3.1]],
        edge_counts=[2, 1, 1],
        vertex_means=[[11.5], [12.5], [12.0]],
        vertex_counts=[2, 2, 1],
        world_vertex=(0, 1, 2),
    )
    assert_hypothesis(
        true_hypothesis(w, walk, 2),
        slots=((None, (1, 0)), ((0, 1), (2, 0)), ((1, 1), None)),
        vertex=2,
        arrival_edge=0,
        edges=((0, 1, 1, 0), (1, 1, 2, 0)),
        edge_means=[[1.1], [2.1]],
        edge_counts=[1, 1],
        vertex_means=[[10.0], [11.0], [12.0]],
        vertex_counts=[1, 1, 1],
        world_vertex=(0, 1, 2),
    )
    th0 = true_hypothesis(w, walk, 0)
    assert_hypothesis(
        th0,
        slots=((None, None),),
        vertex=0,
        arrival_edge=0,
        edges=(),
        edge_means=np.zeros((0, 1)),
        edge_counts=[],
        vertex_means=[[10.0]],
        vertex_counts=[1],
        world_vertex=(0,),
    )
    assert th0.edge_means.shape == (0, 1)


def test_true_hypothesis_parallel_edges_by_hand():
    w = parallel_pair()
    walk = scripted_walk(w, [0, 1, 1], start=0, start_slot=0)
    assert walk.true_vertices.tolist() == [0, 1, 0, 1]
    assert walk.true_slots.tolist() == [0, 1, 1, 1]
    assert_hypothesis(
        true_hypothesis(w, walk),
        slots=(((1, 0), (1, 1)), ((0, 0), (0, 1))),
        vertex=1,
        arrival_edge=0,
        edges=((0, 0, 1, 0), (1, 1, 0, 1)),
        edge_means=[[4.0], [6.0]],
        edge_counts=[2, 1],
        vertex_means=[[1.0], [1.5]],
        vertex_counts=[2, 2],
        world_vertex=(0, 1),
    )


def test_true_hypothesis_self_loop_by_hand():
    w = loop_and_pendant()
    # From the pendant: in, round the loop twice the same way, back out.
    walk = scripted_walk(w, [0, 1, 2, 1], start=1, start_slot=0)
    assert walk.true_vertices.tolist() == [1, 0, 0, 0, 1]
    assert walk.true_slots.tolist() == [0, 0, 2, 2, 0]
    assert_hypothesis(
        true_hypothesis(w, walk),
        slots=(((1, 0),), ((0, 0), (1, 2), (1, 1))),
        vertex=0,
        arrival_edge=0,
        edges=((0, 0, 1, 0), (1, 1, 1, 2)),
        edge_means=[[2.0], [5.0]],
        edge_counts=[2, 2],
        vertex_means=[[1.5], [1.0]],
        vertex_counts=[2, 3],
        world_vertex=(1, 0),
    )
    # From the loop vertex, having arrived by world slot 2: hypothesis slot j is world
    # slot (2 + j) mod 3.
    walk = scripted_walk(w, [1, 0, 1], start=0, start_slot=2)
    assert walk.true_vertices.tolist() == [0, 1, 0, 0]
    assert walk.true_slots.tolist() == [2, 0, 0, 2]
    assert_hypothesis(
        true_hypothesis(w, walk),
        slots=(((0, 2), (1, 0), (0, 0)), ((0, 1),)),
        vertex=0,
        arrival_edge=0,
        edges=((0, 1, 1, 0), (0, 2, 0, 0)),
        edge_means=[[2.0], [5.0]],
        edge_counts=[2, 1],
        vertex_means=[[1.0], [1.5]],
        vertex_counts=[3, 1],
        world_vertex=(0, 1),
    )


def test_true_hypothesis_rejects_foreign_walk():
    w = triangle()
    walk = scripted_walk(w, [1, 1], start=0, start_slot=1)
    bad = Walk(
        initial_degree=2,
        initial_vertex_measurement=walk.initial_vertex_measurement,
        us=[0, 1],  # departs by slot 1, which does not lead to (1, 1)
        degrees=walk.degrees,
        edge_measurements=walk.edge_measurements,
        vertex_measurements=walk.vertex_measurements,
        true_vertices=walk.true_vertices,
        true_slots=walk.true_slots,
    )
    with pytest.raises(ValueError, match="rotation"):
        true_hypothesis(w, bad)
    with pytest.raises(ValueError):
        true_hypothesis(parallel_pair(), walk)
    with pytest.raises(ValueError):
        true_hypothesis(w, walk, 3)


def test_true_hypothesis_of_a_slip_by_hand():
    w = triangle()
    # At vertex 0 having arrived by slot 1, u = 1 means slot 0 (to (1, 1)); the robot
    # slips to slot 1 instead and arrives at vertex 2 by slot 0.
    walk = Walk(
        initial_degree=2,
        initial_vertex_measurement=[10.0],
        us=[1],
        degrees=[2],
        edge_measurements=[[3.0]],
        vertex_measurements=[[12.0]],
        true_vertices=[0, 2],
        true_slots=[1, 0],
        slips=[1],
    )
    # Vertex 0 is entered by world slot 1 (s_0 = 1): world slot 1 is hypothesis slot 0.
    assert_hypothesis(
        true_hypothesis(w, walk),
        slots=(((1, 0), None), ((0, 0), None)),
        vertex=1,
        arrival_edge=0,
        edges=((0, 0, 1, 0),),
        edge_means=[[3.0]],
        edge_counts=[1],
        vertex_means=[[10.0], [12.0]],
        vertex_counts=[1, 1],
        world_vertex=(0, 2),
    )
    with pytest.raises(ValueError, match="rotation"):
        true_hypothesis(w, dataclasses.replace(walk, slips=[0]))


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 12),
    planar=st.booleans(),
    steps=st.integers(0, 60),
)
def test_true_hypothesis_invariants(seed, n, planar, steps):
    rng = np.random.default_rng(seed)
    if planar:
        w = random_planar_world(rng, n, extra_edges=int(rng.integers(0, 5)))
    else:
        w = random_world(rng, n, max(n - 1, 1) + int(rng.integers(0, 5)))
    start = int(rng.integers(n))
    walk = random_walk(w, steps, rng, start=start, start_slot=int(rng.integers(w.degree(start))))
    th = true_hypothesis(w, walk)
    check_hypothesis_invariants(w, walk, th, steps)
    assert isinstance(th, TrueHypothesis)
    for k in (0, steps // 2):
        prefix = true_hypothesis(w, walk, k)
        check_hypothesis_invariants(w, walk, prefix, k)
        assert prefix == true_hypothesis(w, truncate(walk, k))
        assert prefix.key() == true_hypothesis(w, truncate(walk, k)).key()


def test_true_hypothesis_of_covering_walk_is_the_world():
    rng = np.random.default_rng(4)
    for planar in (True, False):
        for _ in range(5):
            w = random_planar_world(rng, 8, extra_edges=3) if planar else random_world(rng, 6, 10)
            walk = random_walk(w, 3000, rng)
            th = true_hypothesis(w, walk)
            assert all(t is not None for row in th.slots for t in row)
            assert (th.num_vertices, th.num_edges) == (w.num_vertices, w.num_edges)
            # A re-based copy of the world: same degrees, same genus.
            copy = World(th.slots, np.ones((th.num_edges, 1)), th.vertex_means)
            assert sorted(copy.degrees()) == sorted(w.degrees())
            assert copy.genus() == w.genus()
