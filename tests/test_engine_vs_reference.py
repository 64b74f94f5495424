"""The engine agrees with the pure-Python reference of MODEL.md (tests/reference.py).

Same leaf set (map, state and statistics), log-posteriors within 1e-9 and the same pruning
counts, on random worlds with parallel edges and self-loops and random walks, with every
combination of tests on and off, and of the options beyond the paper (wrong turns, the
predictive likelihood, revival, the map priors and bounded-mass pruning; docs/model.md
section 8).
"""

import math
import warnings

import numpy as np
import pytest
from hypothesis import event, example, given
from hypothesis import strategies as st

import topo_slam
from tests.reference import LimitExceeded, Reference
from tests.reference import TrackingLost as RefTrackingLost
from topo_slam import simulation
from topo_slam.simulation import random_walk, random_world

# Stop a case before the exhaustive tree gets too big for the slow reference.
MAX_LEAVES = 1500
COUNTS = (
    "created",
    "pruned_degree",
    "pruned_gate",
    "pruned_planarity",
    "pruned_posterior",
    "pruned_mass",
    "pruned_limit",
    "leaves",
    "revivals",
    "replayed",
)


def engine_leaves(slam):
    return {h.key(): h for h in slam.hypotheses()}


def identity(h):
    """Map, state and counts: with wrong turns, one map and state can be reached along
    several paths, with different statistics."""
    return (
        repr(h.key()),
        tuple(h.edges),
        tuple(h.vertex_counts),
        tuple(h.edge_counts),
        round(h.log_likelihood, 6),
    )


def assert_same_leaves(slam, ref):
    ours = sorted(slam.hypotheses(), key=identity)
    theirs = sorted(ref.leaves, key=identity)
    assert len(ours) == len(slam) == len(theirs)
    assert [h.key() for h in ours] == [h.key() for h in theirs]
    for h, r in zip(ours, theirs):
        assert h.log_posterior == pytest.approx(r.log_posterior, abs=1e-9)
        assert h.log_likelihood == pytest.approx(r.log_likelihood, abs=1e-9)
        assert h.log_prior == pytest.approx(ref.log_prior(r, ref.k), abs=1e-9)
        assert h.edges == tuple(r.edges)
        np.testing.assert_array_equal(h.vertex_counts, r.vertex_counts)
        np.testing.assert_array_equal(h.edge_counts, r.edge_counts)
        np.testing.assert_allclose(h.vertex_means, np.array(r.vertex_means), atol=1e-9)
        if r.edge_means:
            np.testing.assert_allclose(h.edge_means, np.array(r.edge_means), atol=1e-9)
    lp = [h.log_posterior for h in slam.hypotheses()]
    assert all(a >= b for a, b in zip(lp, lp[1:])), "hypotheses() is not sorted"
    assert math.fsum(math.exp(p) for p in lp) == pytest.approx(1.0, abs=1e-9)


def aliased_world(rng, num_vertices, extra_edges, d_e=1, d_v=1):
    """A connected random world whose edges and vertices take two values each, so that
    look-alikes (and revivals, ties, outliers) are common."""
    return random_world(
        rng,
        num_vertices,
        num_vertices - 1 + extra_edges,
        edge_values=[np.full(d_e, v) for v in (1.0, 2.0)],
        vertex_values=[np.full(d_v, v) for v in (1.0, 1.5)],
    )


def step_both(slam, ref, u, degree, z_e, z_v):
    """One step of the engine and the reference: the engine's report once the counts, the
    dormant set and the leaves agree, or None when both lost the track."""
    try:
        expected = ref.step(int(u), int(degree), z_e, z_v)
    except RefTrackingLost:
        with pytest.raises(topo_slam.TrackingLost):
            slam.step(int(u), int(degree), z_e, z_v)
        return None
    report = slam.step(int(u), int(degree), z_e, z_v)
    assert {c: getattr(report, c) for c in COUNTS} == {c: expected[c] for c in COUNTS}
    assert slam.num_dormant == len(ref.dormant)
    assert_same_leaves(slam, ref)
    return report


noises = st.sampled_from(
    [
        ("scalar", 0.04, 0.04),
        ("diag", [0.04, 0.09], [0.01]),
        ("full", [[0.05, 0.02], [0.02, 0.04]], [[0.02, -0.01], [-0.01, 0.03]]),
    ]
)


@given(
    seed=st.integers(0, 2**32 - 1),
    num_vertices=st.integers(1, 7),
    extra_edges=st.integers(0, 3),
    steps=st.integers(1, 12),
    noise=noises,
    degree_test=st.booleans(),
    gate=st.sampled_from([None, 16.0, 2.0]),
    tau=st.sampled_from([0.0, 1e-6, 0.02]),
    allow_self_loops=st.booleans(),
    planarity=st.booleans(),
    limit=st.sampled_from(
        [None, (1, "keep_best"), (4, "keep_best"), (20, "keep_best"), (6, "raise")]
    ),
    p_slip=st.sampled_from([0.0, 0.0, 0.1, 0.4]),
    likelihood=st.sampled_from(["paper", "paper", "predictive", "predictive given"]),
    revival=st.sampled_from([None, None, 1, 6]),
    prior=st.sampled_from(["bic", "bic", "none", "arrival", "arrival 0.3"]),
    prune_mass=st.sampled_from([0.0, 0.0, 0.01, 0.2]),
)
def test_engine_agrees_with_reference(
    seed,
    num_vertices,
    extra_edges,
    steps,
    noise,
    degree_test,
    gate,
    tau,
    allow_self_loops,
    planarity,
    limit,
    p_slip,
    likelihood,
    revival,
    prior,
    prune_mass,
):
    rng = np.random.default_rng(seed)
    _, edge_noise, vertex_noise = noise
    d_e = np.ndim(edge_noise) and len(edge_noise)
    d_v = np.ndim(vertex_noise) and len(vertex_noise)
    world = random_world(
        rng,
        num_vertices,
        num_vertices - 1 + extra_edges + (num_vertices == 1),
        allow_self_loops=True,
        edge_values=[np.full(max(d_e, 1), v) for v in (1.0, 2.0)],
        vertex_values=[np.full(max(d_v, 1), v) for v in (1.0, 1.5)],
    )
    walk = random_walk(world, steps, rng, edge_sd=0.2, vertex_sd=0.2, p_slip=p_slip)
    options = dict(
        p_slip=p_slip,
        likelihood=likelihood.split()[0],
        revival=revival,
        edge_noise=edge_noise,
        vertex_noise=vertex_noise,
        gate=gate,
        posterior_threshold=tau,
        degree_test=degree_test,
        allow_self_loops=allow_self_loops,
        planarity=planarity,
        prior=prior.split()[0],
    )
    if prior == "arrival 0.3":
        options.update(new_place=0.3)
    # The limit breaks ties in tree order; with slips (two mirror-image wrong turns) or the
    # predictive densities, mathematically tied scores differ in the last bit between the
    # two implementations, so the cut may differ legitimately: no limit then.
    if p_slip == 0.0 and likelihood == "paper":
        # Bounded-mass pruning breaks ties in tree order too.
        options.update(prune_mass=prune_mass)
        if limit is not None:
            options.update(max_hypotheses=limit[0], on_limit=limit[1])
    if likelihood == "predictive given":
        options.update(
            edge_prior=(np.full(max(d_e, 1), 1.5), 0.5),
            vertex_prior=(np.full(max(d_v, 1), 1.2), [0.3] * max(d_v, 1)),
        )
    slam = topo_slam.TopoSlam(walk.initial_degree, walk.initial_vertex_measurement, **options)
    ref = Reference(walk.initial_degree, walk.initial_vertex_measurement, **options)
    assert_same_leaves(slam, ref)
    for u, degree, z_e, z_v in walk.steps():
        try:
            expected = ref.step(int(u), int(degree), z_e, z_v)
        except (RefTrackingLost, LimitExceeded) as lost:
            before = engine_leaves(slam).keys()
            expected_error = (
                topo_slam.TrackingLost
                if isinstance(lost, RefTrackingLost)
                else topo_slam.HypothesisLimitExceeded
            )
            with pytest.raises(expected_error):
                slam.step(int(u), int(degree), z_e, z_v)
            assert slam.k == ref.k and engine_leaves(slam).keys() == before
            assert slam.num_dormant == len(ref.dormant)
            break
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            report = slam.step(int(u), int(degree), z_e, z_v)
        assert bool(caught) == (expected["pruned_limit"] > 0), "a cut must warn, only a cut"
        assert {c: getattr(report, c) for c in COUNTS} == {c: expected[c] for c in COUNTS}
        assert report.step == slam.k == ref.k
        assert slam.num_dormant == len(ref.dormant)
        if report.revivals:
            event("revived")
        if report.pruned_mass:
            event("mass pruned")
        assert_same_leaves(slam, ref)
        if len(ref.leaves) > MAX_LEAVES:
            break


def test_dormant_ties_go_to_the_first_dropped_whatever_the_rounding():
    # Shrunk from test_revival_agrees_with_reference (seed 13, two vertices, two edges).
    # Step 4 drops seven children whose scores are equal in exact arithmetic (the same
    # terms, a slip taken at another step); the reference's sums put the first two an ulp
    # below the others, the engine's put them all level. The dormant set keeps one branch
    # and the step's fit collapses, so the step's leaves show which one was kept: the first
    # dropped (docs/beyond-the-paper.md, scores compared on a 2^-30 grid).
    options = dict(
        edge_noise=0.04,
        vertex_noise=0.04,
        gate=1.0,
        posterior_threshold=0.013,
        planarity=False,
        revival=1,
        collapse=1.5,
        p_slip=0.2,
        likelihood="predictive",
    )
    slam = topo_slam.TopoSlam(3, 1.211294798158598, **options)
    ref = Reference(3, 1.211294798158598, **options)
    steps = [
        (2, 3, 1.1252396781421559, 0.8518197309294459),
        (2, 3, 1.5831888323874748, 0.8896858827940011),
        (0, 3, 1.461132992838449, 0.4579628831240403),
        (2, 1, 1.0954895318058713, 2.003762240246541),
    ]
    for u, degree, z_e, z_v in steps:
        expected = ref.step(u, degree, z_e, z_v)
        report = slam.step(u, degree, z_e, z_v)
        assert {c: getattr(report, c) for c in COUNTS} == {c: expected[c] for c in COUNTS}
        assert slam.num_dormant == len(ref.dormant)
        assert_same_leaves(slam, ref)
    assert report.revivals == 1  # the collapse revived the kept branch of the tie


def test_leaves_of_zero_likelihood_are_kept_when_the_posterior_test_is_off():
    # Found in review: with every score so far -inf, `score - best` is NaN, and an early
    # "certain to fail the posterior test" check once dropped children although tau = 0.
    options = dict(
        edge_noise=1.0,
        vertex_noise=1.0,
        gate=None,
        posterior_threshold=0.0,
        degree_test=False,
        allow_self_loops=True,
        planarity=False,
    )
    slam = topo_slam.TopoSlam(3, 1e200, **options)
    ref = Reference(3, 1e200, **options)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the reference's overflow
        for u, degree, z_e, z_v in [(0, 1, 1e200, 1e200), (2, 3, 0.0, 1e200)]:
            expected = ref.step(u, degree, z_e, z_v)
            report = slam.step(u, degree, z_e, z_v)
            assert {c: getattr(report, c) for c in COUNTS} == {c: expected[c] for c in COUNTS}
    assert {h.key() for h in slam.hypotheses()} == {h.key() for h in ref.leaves}


@given(
    seed=st.integers(0, 2**32 - 1),
    num_vertices=st.integers(2, 6),
    extra_edges=st.integers(0, 3),
    steps=st.integers(4, 14),
    gate=st.sampled_from([1.0, 4.0, 9.0]),
    tau=st.sampled_from([0.013, 0.07, 0.27]),  # never a slip probability exactly
    revival=st.sampled_from([1, 3, 20]),
    p_slip=st.sampled_from([0.0, 0.2]),
    likelihood=st.sampled_from(["paper", "predictive"]),
    collapse=st.sampled_from([None, 1.5, 6.0]),
)
# Found by this test: dormant scores equal in exact arithmetic but not in their last bits.
@example(722722, 5, 2, 8, 1.0, 0.013, 1, 0.2, "predictive", 1.5)
@example(722722, 5, 2, 9, 1.0, 0.013, 20, 0.2, "predictive", 1.5)
def test_revival_agrees_with_reference(
    seed, num_vertices, extra_edges, steps, gate, tau, revival, p_slip, likelihood, collapse
):
    """Strict gates lose the track often, so revivals and replays happen; bad fits make
    `collapse` revive the whole dormant set."""
    rng = np.random.default_rng(seed)
    world = aliased_world(rng, num_vertices, extra_edges)
    walk = random_walk(world, steps, rng, edge_sd=0.3, vertex_sd=0.3, p_slip=p_slip)
    options = dict(
        edge_noise=0.04,
        vertex_noise=0.04,
        gate=gate,
        posterior_threshold=tau,
        planarity=True,
        revival=revival,
        collapse=collapse,
        p_slip=p_slip,
        likelihood=likelihood,
    )
    slam = topo_slam.TopoSlam(walk.initial_degree, walk.initial_vertex_measurement, **options)
    ref = Reference(walk.initial_degree, walk.initial_vertex_measurement, **options)
    for u, degree, z_e, z_v in walk.steps():
        try:
            expected = ref.step(int(u), int(degree), z_e, z_v)
        except RefTrackingLost:
            before = [h.key() for h in slam.hypotheses()]
            # The loss is of the step asked for, even when a replay failed last.
            with pytest.raises(topo_slam.TrackingLost, match=rf"at step {ref.k + 1}:"):
                slam.step(int(u), int(degree), z_e, z_v)
            assert [h.key() for h in slam.hypotheses()] == before
            assert slam.k == ref.k and slam.num_dormant == len(ref.dormant)
            event("lost with revival")
            break
        report = slam.step(int(u), int(degree), z_e, z_v)
        assert {c: getattr(report, c) for c in COUNTS} == {c: expected[c] for c in COUNTS}
        assert slam.k == ref.k and slam.num_dormant == len(ref.dormant)
        assert_same_leaves(slam, ref)
        if report.revivals:
            event("revived" if collapse is None else "revived, collapse on")
        if len(ref.leaves) > MAX_LEAVES:
            break


@given(
    seed=st.integers(0, 2**32 - 1),
    num_vertices=st.integers(2, 7),
    extra_edges=st.integers(0, 3),
    steps=st.integers(3, 14),
    gate=st.sampled_from([None, 16.0]),
    tau=st.sampled_from([0.0, 1e-6]),
    prior=st.sampled_from(["bic", "none", "arrival", "arrival 0.3", "arrival 2,5"]),
    prune_mass=st.sampled_from([0.0, 0.01, 0.1, 0.4]),
    likelihood=st.sampled_from(["paper", "predictive"]),
    revival=st.sampled_from([None, 5]),
)
def test_priors_and_mass_pruning_agree_with_reference(
    seed, num_vertices, extra_edges, steps, gate, tau, prior, prune_mass, likelihood, revival
):
    """The map priors and bounded-mass pruning (docs/model.md 8.7, 8.8), often enough that
    both act: the leaves' log-priors, what mass pruning drops, and its dropped leaves as
    revival candidates."""
    rng = np.random.default_rng(seed)
    world = aliased_world(rng, num_vertices, extra_edges)
    walk = random_walk(world, steps, rng, edge_sd=0.2, vertex_sd=0.2)
    name, *place = prior.split()
    options = dict(
        edge_noise=0.04,
        vertex_noise=0.04,
        gate=gate,
        posterior_threshold=tau,
        planarity=True,
        prior=name,
        prune_mass=prune_mass,
        likelihood=likelihood,
        revival=revival,
    )
    if place:
        values = [float(x) for x in place[0].split(",")]
        options.update(new_place=values[0] if len(values) == 1 else tuple(values))
    slam = topo_slam.TopoSlam(walk.initial_degree, walk.initial_vertex_measurement, **options)
    ref = Reference(walk.initial_degree, walk.initial_vertex_measurement, **options)
    for u, degree, z_e, z_v in walk.steps():
        report = step_both(slam, ref, u, degree, z_e, z_v)
        if report is None:
            break
        if report.pruned_mass:
            event("mass pruned")
        if len(ref.leaves) > MAX_LEAVES:
            break


def has_revisit(h):
    """Whether some element of ``h`` was measured more than once (the root's vertex counts
    its initial measurement)."""
    return sum(h.vertex_counts) > len(h.vertex_counts) or sum(h.edge_counts) > len(h.edge_counts)


@given(
    seed=st.integers(0, 2**32 - 1),
    num_vertices=st.integers(2, 7),
    extra_edges=st.integers(0, 3),
    steps=st.integers(3, 12),
    noise=noises,
    gate=st.sampled_from([None, 16.0, 2.0]),
    tau=st.sampled_from([0.0, 1e-6]),
    likelihood=st.sampled_from(["paper", "predictive"]),
    outlier_rate=st.sampled_from([0.01, 0.1, 0.5]),
    outlier_scale=st.sampled_from([1.5, 3.0, 10.0]),
    revival=st.sampled_from([None, 4]),
)
def test_outliers_agree_with_reference(
    seed,
    num_vertices,
    extra_edges,
    steps,
    noise,
    gate,
    tau,
    likelihood,
    outlier_rate,
    outlier_scale,
    revival,
):
    """The outlier mixture (docs/model.md 8.12) on walks with gross errors: the engine's
    leaves, scores and counts are the reference's, and a leaf that revisited something
    scores differently from the same leaf without the mixture."""
    rng = np.random.default_rng(seed)
    _, edge_noise, vertex_noise = noise
    d_e = max(np.ndim(edge_noise) and len(edge_noise), 1)
    d_v = max(np.ndim(vertex_noise) and len(vertex_noise), 1)
    world = aliased_world(rng, num_vertices, extra_edges, d_e, d_v)
    walk = random_walk(world, steps, rng, edge_sd=0.2, vertex_sd=0.2)
    options = dict(
        edge_noise=edge_noise,
        vertex_noise=vertex_noise,
        gate=gate,
        posterior_threshold=tau,
        planarity=True,
        likelihood=likelihood,
        revival=revival,
    )
    robust = dict(options, outlier_rate=outlier_rate, outlier_scale=outlier_scale)
    start = (walk.initial_degree, walk.initial_vertex_measurement)
    slam = topo_slam.TopoSlam(*start, **robust)
    ref = Reference(*start, **robust)
    plain = topo_slam.TopoSlam(*start, **options)
    for u, degree, z_e, z_v in walk.steps():
        # A gross error on one corridor in five.
        if rng.random() < 0.2:
            z_e = z_e + 3.0
        report = step_both(slam, ref, u, degree, z_e, z_v)
        if report is None:
            break
        if plain is not None:
            try:
                plain.step(int(u), int(degree), z_e, z_v)
            except topo_slam.TrackingLost:
                plain = None
                event("lost without the mixture")
        if len(ref.leaves) > MAX_LEAVES:
            break
    if plain is not None:
        without = {h.key(): h.log_likelihood for h in plain.hypotheses()}
        for h in slam.hypotheses():
            if h.key() in without and has_revisit(h):
                event("a revisiting leaf in both")
                assert abs(h.log_likelihood - without[h.key()]) > 1e-12


def test_one_gross_outlier_keeps_the_truth_only_with_the_mixture():
    """Five steps round the default world's loop of five places, then round again: step 7
    revisits a corridor measured once before, 2 m off. Its d^2 is 2^2 / ((1 + 1) 0.04) =
    50 > 16, so without the mixture the gate removes the truth; with w = 0.05, s = 10 the
    gate is at 16 s^2 = 1600 and the truth stays, its log-likelihood the sum of the
    mixture's increments: ten noise-free revisits at d^2 = 0 and the outlier at 50."""
    world = simulation.default_world()
    walk = simulation.scripted_walk(world, [1] * 10)
    truth = simulation.true_hypothesis(world, walk)
    assert walk.true_vertices.tolist() == [0, 4, 5, 2, 1, 0, 4, 5, 2, 1, 0]
    assert truth.edge_counts.tolist() == [2] * 5
    assert truth.vertex_counts.tolist() == [3, 2, 2, 2, 2]
    start = (walk.initial_degree, walk.initial_vertex_measurement)
    noise = dict(edge_noise=0.04, vertex_noise=0.04)
    w, s = 0.05, 10.0
    paper = topo_slam.TopoSlam(*start, **noise)
    robust = topo_slam.TopoSlam(*start, **noise, outlier_rate=w, outlier_scale=s)
    for k, (u, degree, z_e, z_v) in enumerate(walk.steps(), 1):
        if k == 7:
            z_e = z_e + 2.0
        paper.step(int(u), int(degree), z_e, z_v)
        robust.step(int(u), int(degree), z_e, z_v)
        step_truth = simulation.true_hypothesis(world, walk, k).key()
        assert (step_truth in {h.key() for h in paper.hypotheses()}) == (k < 7), k
        assert step_truth in {h.key() for h in robust.hypotheses()}, k
    (found,) = [h for h in robust.hypotheses() if h.key() == truth.key()]

    def increment(d2):
        return float(np.logaddexp(math.log(1 - w) - d2 / 2, math.log(w / s) - d2 / (2 * s * s)))

    assert found.log_likelihood == pytest.approx(10 * increment(0.0) + increment(50.0), abs=1e-9)


@given(
    seed=st.integers(0, 2**32 - 1),
    num_vertices=st.integers(1, 7),
    extra_edges=st.integers(0, 4),
    steps=st.integers(1, 14),
    min_face=st.integers(1, 6),
    allow_self_loops=st.booleans(),
    degree_test=st.booleans(),
    p_slip=st.sampled_from([0.0, 0.0, 0.2]),
    revival=st.sampled_from([None, None, 4]),
)
def test_face_test_agrees_with_reference(
    seed, num_vertices, extra_edges, steps, min_face, allow_self_loops, degree_test, p_slip, revival
):
    """The engine's incremental face test (the faces one step changes) against the
    reference's full trace of every child's closed faces (docs/model.md 8.14)."""
    rng = np.random.default_rng(seed)
    world = random_world(
        rng,
        num_vertices,
        num_vertices - 1 + extra_edges + (num_vertices == 1),
        allow_self_loops=True,
        edge_values=[np.array([1.0])],
        vertex_values=[np.array([1.0])],
    )
    walk = random_walk(world, steps, rng, edge_sd=0.2, vertex_sd=0.2, p_slip=p_slip)
    options = dict(
        edge_noise=0.04,
        vertex_noise=0.04,
        gate=16.0,
        posterior_threshold=0.0,
        degree_test=degree_test,
        allow_self_loops=allow_self_loops,
        planarity=True,
        min_face=min_face,
        p_slip=p_slip,
        revival=revival,
    )
    slam = topo_slam.TopoSlam(walk.initial_degree, walk.initial_vertex_measurement, **options)
    ref = Reference(walk.initial_degree, walk.initial_vertex_measurement, **options)
    # The engine without the test, only to tell when the test pruned.
    plain = topo_slam.TopoSlam(
        walk.initial_degree, walk.initial_vertex_measurement, **{**options, "min_face": None}
    )
    for u, degree, z_e, z_v in walk.steps():
        report = step_both(slam, ref, u, degree, z_e, z_v)
        if report is None:
            break
        if plain.step(int(u), int(degree), z_e, z_v).pruned_planarity < report.pruned_planarity:
            event("the face test pruned")
        # The reference traces every child's faces in full: a smaller tree than above.
        if len(ref.leaves) > MAX_LEAVES // 3:
            break
