"""Tests of topo_slam.worlds: generators, measurement libraries and exploration walks."""

import importlib.util
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from topo_slam import worlds
from topo_slam.simulation import World, random_walk, true_hypothesis

needs_scipy = pytest.mark.skipif(
    importlib.util.find_spec("scipy") is None,
    reason="voronoi_world needs scipy (the experiments extra)",
)


# --------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------


def check_drawing(placed):
    """The rotation is the counter-clockwise order in which the polylines leave each
    vertex, the polylines join the right positions, and the world is sound."""
    w = placed.world
    assert w.is_planar() and w.is_connected()
    assert all(wv != x for x, row in enumerate(w.rotation) for wv, _ in row), "self-loop"
    assert placed.positions.shape == (w.num_vertices, 2)
    assert len(placed.polylines) == w.num_edges
    angle = {}
    for e, (x, s, y, t) in enumerate(w.edges()):
        pts = placed.polylines[e]
        assert np.allclose(pts[0], placed.positions[x])
        assert np.allclose(pts[-1], placed.positions[y])
        d0, d1 = pts[1] - pts[0], pts[-2] - pts[-1]
        angle[x, s] = math.atan2(d0[1], d0[0]) % (2 * math.pi)
        angle[y, t] = math.atan2(d1[1], d1[0]) % (2 * math.pi)
    for x in range(w.num_vertices):
        a = [angle[x, s] for s in range(w.degree(x))]
        # Slots in counter-clockwise order: one turn in total, starting anywhere.
        turns = sum((a[(i + 1) % len(a)] - a[i]) % (2 * math.pi) for i in range(len(a)))
        assert len(a) == 1 or abs(turns - 2 * math.pi) < 1e-9, f"vertex {x}"


def straight_line_world(placed):
    """The rotation a straight line between end points would give."""
    w = placed.world
    ends = [[] for _ in range(w.num_vertices)]
    for e, (x, _, y, _) in enumerate(w.edges()):
        for a, b, end in ((x, y, 0), (y, x, 1)):
            d = placed.positions[b] - placed.positions[a]
            ends[a].append((math.atan2(d[1], d[0]) % (2 * math.pi), e, end))
    slot = {}
    for x, lst in enumerate(ends):
        lst.sort()
        for s, (_, e, end) in enumerate(lst):
            slot[e, end] = (x, s)
    edges = [(*slot[e, 0], *slot[e, 1]) for e in range(w.num_edges)]
    return World.from_edges([len(lst) for lst in ends], edges, w.edge_features, w.vertex_features)


def same_placed(a, b):
    return (
        a.world == b.world
        and np.array_equal(a.positions, b.positions)
        and all(np.array_equal(p, q) for p, q in zip(a.polylines, b.polylines))
        and np.array_equal(a.vertex_source, b.vertex_source)
        and np.array_equal(a.edge_source, b.edge_source)
    )


# --------------------------------------------------------------------------------------
# GVG-like worlds
# --------------------------------------------------------------------------------------


@needs_scipy
def test_voronoi_world_degrees_planarity_features():
    fours = 0
    straight_wrong = 0
    for seed in range(12):
        p = worlds.voronoi_world(seed, 20)
        check_drawing(p)
        deg = p.world.degrees()
        assert set(deg.tolist()) <= {1, 3, 4}
        assert (deg == 3).sum() > (deg == 4).sum()
        fours += int((deg == 4).sum())
        # Edge feature: polyline length; vertex feature: distance to the nearest site.
        for e, pts in enumerate(p.polylines):
            length = np.sum(np.hypot(*np.diff(pts, axis=0).T))
            assert p.world.edge_features[e, 0] == pytest.approx(length)
        sites = np.asarray(p.params["site_points"])
        for x in range(p.num_vertices):
            clearance = np.min(np.hypot(*(sites - p.positions[x]).T))
            assert p.world.vertex_features[x, 0] == pytest.approx(clearance)
        if not straight_line_world(p).is_planar():
            straight_wrong += 1
    assert fours >= 3, "merging close meet points should give a few degree-4 vertices"
    # The reason the order comes from the polylines: straight lines get it wrong.
    assert straight_wrong >= 1


@needs_scipy
def test_voronoi_world_reproducible_and_seeded():
    a = worlds.voronoi_world(5, 18)
    b = worlds.voronoi_world(np.random.default_rng(5), 18)
    assert same_placed(a, b)
    c = worlds.voronoi_world(6, 18)
    assert not same_placed(a, c)


@needs_scipy
def test_voronoi_world_knobs():
    p = worlds.voronoi_world(3, 24, dead_end_prob=0.0, merge_distance=0.0)
    assert set(p.world.degrees().tolist()) <= {1, 3}
    q = worlds.voronoi_world(3, 24, edge_quantum=1.0, vertex_quantum=0.5)
    assert np.all(np.mod(q.world.edge_features, 1.0) == 0)
    assert np.all(np.isclose(np.mod(q.world.vertex_features * 2, 1.0), 0))
    with pytest.raises(ValueError):
        worlds.voronoi_world(0, 1)


# --------------------------------------------------------------------------------------
# Office floors
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed,cols,rows", [(0, 3, 2), (1, 3, 2), (2, 4, 3), (3, 2, 2)])
def test_office_world(seed, cols, rows):
    p = worlds.office_world(seed, cols, rows)
    check_drawing(p)
    w = p.world
    deg = w.degrees()
    assert set(deg.tolist()) <= {1, 3, 4} and 1 in deg and 3 in deg
    # Every lattice cell is a loop (all corridors kept by default).
    assert w.num_edges - w.num_vertices + 1 == (cols - 1) * (rows - 1)
    # Rooms and spurs are dead ends.
    for x, kind in enumerate(p.vertex_kind):
        if kind in ("room", "spur"):
            assert w.degree(x) == 1
    # Lengths repeat (whole metres but for spurs); clearances come from the table.
    lengths = w.edge_features[:, 0]
    assert len(np.unique(lengths)) < w.num_edges
    spur = np.isclose(lengths, math.sqrt(2))
    assert np.allclose(lengths[~spur], np.round(lengths[~spur]))
    allowed = {v for vals in worlds.OFFICE_CLEARANCE.values() for v in vals}
    assert set(w.vertex_features[:, 0].tolist()) <= allowed
    assert same_placed(p, worlds.office_world(seed, cols, rows))


def test_office_world_dropped_corridors_stay_connected():
    for seed in range(6):
        p = worlds.office_world(seed, 4, 3, corridor_prob=0.3)
        check_drawing(p)
        assert p.world.num_edges - p.world.num_vertices + 1 <= 6


# --------------------------------------------------------------------------------------
# Aliased worlds
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("ev,vv", [(2, 2), (4, 3), (7, 5)])
def test_aliased_world_exact_distinct_counts(ev, vv):
    base = worlds.office_world(1)
    p = worlds.aliased_world(0, base, copies=3, edge_values=ev, vertex_values=vv)
    check_drawing(p)
    w = p.world
    assert len(np.unique(w.edge_features, axis=0)) == ev
    assert len(np.unique(w.vertex_features, axis=0)) == vv
    assert set(w.degrees().tolist()) <= {1, 3, 4}


def test_aliased_world_copies_share_features_with_their_source():
    base = worlds.office_world(1)
    p = worlds.aliased_world(2, base, copies=4, links=2)
    check_drawing(p)
    w = p.world
    assert w.num_vertices == 4 * base.num_vertices
    assert w.num_edges > 4 * base.num_edges  # the links
    assert p.params["links_made"] >= 4  # at least one per grid neighbour pair
    for x in range(w.num_vertices):
        src = p.vertex_source[x]
        assert np.array_equal(w.vertex_features[x], base.world.vertex_features[src])
    for e in range(w.num_edges):
        src = p.edge_source[e]
        assert np.array_equal(w.edge_features[e], base.world.edge_features[src])
    # Without the knobs, exactly the base's values occur.
    assert len(np.unique(w.edge_features)) == len(np.unique(base.world.edge_features))
    # Every base vertex has four copies.
    assert np.all(np.bincount(p.vertex_source) == 4)
    assert same_placed(p, worlds.aliased_world(2, base, copies=4, links=2))


def test_aliased_world_onto_a_target():
    base = worlds.office_world(1)
    target = worlds.office_world(7, 4, 3)
    p = worlds.aliased_world(0, base, target=target, edge_values=3, vertex_values=2)
    check_drawing(p)
    assert p.world.rotation == target.world.rotation
    assert len(np.unique(p.world.edge_features)) <= 3
    assert len(np.unique(p.world.vertex_features)) <= 2
    for x, kind in enumerate(p.vertex_kind):
        assert base.vertex_kind[p.vertex_source[x]] == kind


def test_aliased_world_rejects_too_many_values():
    base = worlds.office_world(1)
    with pytest.raises(ValueError, match="distinct"):
        worlds.aliased_world(0, base, edge_values=1000)


@needs_scipy
def test_aliased_voronoi_base():
    base = worlds.voronoi_world(4, 14)
    p = worlds.aliased_world(0, base, copies=2, links=2, edge_values=3, vertex_values=3)
    check_drawing(p)
    assert len(np.unique(p.world.edge_features)) == 3


# --------------------------------------------------------------------------------------
# Measurement library
# --------------------------------------------------------------------------------------


def measurements_by_element(world, walk):
    """Per (kind, element): the measurements in visit order."""
    out = {}
    tv, ts = walk.true_vertices, walk.true_slots
    out.setdefault(("v", int(tv[0])), []).append(walk.initial_vertex_measurement)
    for i in range(len(walk)):
        v = int(tv[i])
        e = world.edge_id(v, (int(ts[i]) + int(walk.us[i])) % world.degree(v))
        out.setdefault(("e", e), []).append(walk.edge_measurements[i])
        out.setdefault(("v", int(tv[i + 1])), []).append(walk.vertex_measurements[i])
    return out


def test_library_replays_the_same_measurement_per_element_and_visit():
    placed = worlds.office_world(1)
    w = placed.world
    lib = worlds.MeasurementLibrary.record(placed, 0, trials=4, edge_sd=0.2, vertex_sd=0.1)
    walks = [
        worlds.make_walk(w, 150, np.random.default_rng(s), policy=pol, start=st, library=lib)
        for s, pol, st in ((1, "uniform", 0), (2, "no_reversal", 5), (3, "explore", 9))
    ]
    seen = [measurements_by_element(w, walk) for walk in walks]
    common = 0
    for key in set(seen[0]) & set(seen[1]) & set(seen[2]):
        n = min(len(s[key]) for s in seen)
        for j in range(n):
            assert np.array_equal(seen[0][key][j], seen[1][key][j])
            assert np.array_equal(seen[0][key][j], seen[2][key][j])
            common += 1
        # Every replayed value is one of the element's records.
        kind, x = key
        recs = lib.edge_records[lib.edge_class[x]] if kind == "e" else None
        if recs is not None:
            for z in seen[0][key]:
                assert any(np.array_equal(z, r) for r in recs)
    assert common > 100
    # Each cycle uses every record once.
    zs = [lib.edge_measurement(3, j)[0] for j in range(8)]
    assert sorted(zs[:4]) == sorted(zs[4:]) == sorted(lib.edge_records[lib.edge_class[3]][:, 0])


def test_library_copies_share_records_and_noise_estimate():
    base = worlds.office_world(1)
    p = worlds.aliased_world(0, base, copies=2)
    lib = worlds.MeasurementLibrary.record(p, 1, trials=50, edge_sd=0.2, vertex_sd=0.1)
    assert len(lib.vertex_records) == base.num_vertices
    x0, x1 = np.flatnonzero(p.vertex_source == 0)[:2]
    r0 = {lib.vertex_measurement(x0, j)[0] for j in range(50)}
    r1 = {lib.vertex_measurement(x1, j)[0] for j in range(50)}
    assert r0 == r1  # the same records ...
    assert [lib.vertex_measurement(x0, j)[0] for j in range(5)] != [
        lib.vertex_measurement(x1, j)[0] for j in range(5)
    ]  # ... in their own orders
    ev, vv = lib.noise()
    assert ev[0] == pytest.approx(0.04, rel=0.15)
    assert vv[0] == pytest.approx(0.01, rel=0.15)


def test_library_save_load_and_from_records(tmp_path):
    placed = worlds.office_world(2)
    lib = worlds.MeasurementLibrary.record(placed, 3, trials=3)
    path = lib.save(tmp_path / "lib.npz")
    back = worlds.MeasurementLibrary.load(path)
    for j in range(7):
        assert np.array_equal(back.edge_measurement(4, j), lib.edge_measurement(4, j))
        assert np.array_equal(back.vertex_measurement(2, j), lib.vertex_measurement(2, j))
    user = worlds.MeasurementLibrary.from_records([[1.0, 1.1], [2.0]], [[0.5]], seed=4)
    assert user.edge_measurement(1, 5)[0] == 2.0
    assert user.vertex_measurement(0, 0)[0] == 0.5
    with pytest.raises(ValueError):
        worlds.MeasurementLibrary.from_records([[1.0], [[1.0, 2.0]]], [[0.5]])


def test_library_rejects_a_world_of_another_size():
    lib = worlds.MeasurementLibrary.record(worlds.office_world(1), 0)
    other = worlds.office_world(0)
    walk = worlds.make_walk(other, 5, 0)
    with pytest.raises(ValueError, match="another size"):
        lib.replay(other.world, walk)


# --------------------------------------------------------------------------------------
# Walks
# --------------------------------------------------------------------------------------


def test_explore_walk_prefers_unexplored_edges():
    placed = worlds.office_world(2, 4, 3)
    w = placed.world
    walk = worlds.explore_walk(w, 400, np.random.default_rng(0), edge_sd=0.0, vertex_sd=0.0)
    true_hypothesis(w, walk)  # a valid walk in the world
    traversed = set()
    done_at = None
    for i in range(len(walk)):
        v, a = int(walk.true_vertices[i]), int(walk.true_slots[i])
        fresh = [s for s in range(w.degree(v)) if w.edge_id(v, s) not in traversed]
        beta = (a + int(walk.us[i])) % w.degree(v)
        if fresh:
            assert beta in fresh, f"step {i + 1} skipped an unexplored corridor"
        traversed.add(w.edge_id(v, beta))
        if done_at is None and len(traversed) == w.num_edges:
            done_at = i + 1
    assert done_at is not None
    # A covering walk needs each edge at least once; exploring stays close to that.
    assert done_at < 2.5 * w.num_edges
    # A uniform random walk takes far longer.
    rnd = worlds.make_walk(w, 400, np.random.default_rng(0), policy="uniform")
    seen = set()
    for i in range(len(rnd)):
        v = int(rnd.true_vertices[i])
        seen.add(w.edge_id(v, (int(rnd.true_slots[i]) + int(rnd.us[i])) % w.degree(v)))
        if len(seen) == w.num_edges:
            assert i + 1 > done_at
            break


def test_make_walk_policies_and_reproducibility():
    placed = worlds.office_world(1)
    for policy in worlds.POLICIES:
        a = worlds.make_walk(placed, 50, 7, policy=policy)
        b = worlds.make_walk(placed, 50, np.random.default_rng(7), policy=policy)
        assert a == b
        true_hypothesis(placed.world, a)
    nr = worlds.make_walk(placed, 200, 1, policy="no_reversal")
    for i in range(len(nr)):
        if placed.world.degree(int(nr.true_vertices[i])) > 1:
            assert nr.us[i] != 0
    with pytest.raises(ValueError, match="policy"):
        worlds.make_walk(placed, 5, 0, policy="teleport")


# --------------------------------------------------------------------------------------
# Wrong turns
# --------------------------------------------------------------------------------------

SLIP_PLACED = worlds.office_world(1)
SLIP_LIBRARY = worlds.MeasurementLibrary.record(SLIP_PLACED, 0, trials=3)


@given(
    seed=st.integers(0, 2**32 - 1),
    p_slip=st.sampled_from([0.0, 0.3, 0.9]),
    policy=st.sampled_from(["uniform", "no_reversal"]),
)
def test_replay_follows_the_path_actually_driven(seed, p_slip, policy):
    w, lib = SLIP_PLACED.world, SLIP_LIBRARY
    walk = worlds.make_walk(w, 40, seed, policy=policy, p_slip=p_slip)
    assert walk == random_walk(w, 40, np.random.default_rng(seed), policy=policy, p_slip=p_slip)
    replayed = lib.replay(w, walk)
    assert np.array_equal(replayed.slips, walk.slips) and np.array_equal(replayed.us, walk.us)
    assert np.array_equal(replayed.true_vertices, walk.true_vertices)
    assert np.array_equal(replayed.true_slots, walk.true_slots)
    # The edge traversed is the one the robot arrived by, whatever it meant to take.
    tv, ts = walk.true_vertices, walk.true_slots
    edge_visits: dict[int, int] = {}
    vertex_visits = {int(tv[0]): 1}
    assert np.array_equal(replayed.initial_vertex_measurement, lib.vertex_measurement(tv[0], 0))
    for i in range(len(walk)):
        e, x = w.edge_id(int(tv[i + 1]), int(ts[i + 1])), int(tv[i + 1])
        j, edge_visits[e] = edge_visits.get(e, 0), edge_visits.get(e, 0) + 1
        assert np.array_equal(replayed.edge_measurements[i], lib.edge_measurement(e, j))
        j, vertex_visits[x] = vertex_visits.get(x, 0), vertex_visits.get(x, 0) + 1
        assert np.array_equal(replayed.vertex_measurements[i], lib.vertex_measurement(x, j))
    assert true_hypothesis(w, replayed).key() == true_hypothesis(w, walk).key()
    # make_walk with the library is the same replay.
    assert worlds.make_walk(w, 40, seed, policy=policy, p_slip=p_slip, library=lib) == replayed


def test_make_walk_with_wrong_turns():
    w = SLIP_PLACED.world
    walk = worlds.make_walk(w, 200, 3, p_slip=0.2)
    assert np.count_nonzero(walk.slips) > 10
    assert worlds.make_walk(w, 50, 3, p_slip=0.0) == worlds.make_walk(w, 50, 3)
    assert worlds.make_walk(w, 50, 3, policy="explore", p_slip=0.0) == worlds.make_walk(
        w, 50, 3, policy="explore"
    )
    with pytest.raises(ValueError, match="explore"):
        worlds.make_walk(w, 50, 3, policy="explore", p_slip=0.1)
    with pytest.raises(ValueError, match="p_slip"):
        worlds.make_walk(w, 50, 3, p_slip=1.0)
