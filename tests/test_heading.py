"""The heading of a place's slot 0 (docs/model.md 8.13): the reference's increments, filter
and gate against hand computations on hand-made walks, the truth's distances on simulated
walks against chi-square with 1 degree of freedom, and the true leaf's heading terms
against the truth's."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

import topo_slam
from tests.reference import Reference
from topo_slam.experiments.truth_score import truth_score
from topo_slam.simulation import (
    aliased_world,
    default_placed_world,
    junction_angles_at,
    office_world,
    random_walk,
    true_hypothesis,
    voronoi_world,
)
from topo_slam.simulation.truth import TruthTracker

PI = math.pi
TWO_PI = 2.0 * PI
NOISE = dict(edge_noise=0.01, vertex_noise=0.01)
SIGMA_THETA, SIGMA_J = 0.01, 0.02
GEO = dict(odometry_drift=(0.02, SIGMA_THETA), junction_sd=SIGMA_J)


def mixture(d2, w, s):
    """docs/model.md 8.12 in one dimension: log((1 - w) e^{-d^2/2} + w s^-1 e^{-d^2/(2 s^2)})."""
    if w == 0:
        return -0.5 * d2
    return math.log((1 - w) * math.exp(-d2 / 2) + w / s * math.exp(-d2 / (2 * s * s)))


def twins(kwargs):
    """The same walk tracked without and with ``heading``: the difference of a leaf's
    log-likelihoods is its heading terms (nothing else reads them)."""
    return [Reference(*kwargs["start"], **kwargs["options"], heading=h) for h in (False, True)]


def step_twins(refs, *args, **inputs):
    return [ref.step(*args, **inputs) for ref in refs]


def leaf_gain(refs, key):
    """The heading terms of the leaf ``key`` so far, and its heading states."""
    plain, ours = ([h for h in ref.leaves if h.key() == key] for ref in refs)
    ((p,), (h,)) = plain, ours
    return h.log_likelihood - p.log_likelihood, h.heading


# --------------------------------------------------------------------------------------
# Hand-made walks
# --------------------------------------------------------------------------------------

# A dead end A (the start, at the origin) and a T junction B 10 m east of it: slot 0 west
# (to A), slot 1 south (to the dead end C, 5 m away), slot 2 east, angles pi/2, pi/2, pi in
# B's frame. The odometry heading drifts by 0.01 rad per step. The walk: A -> B (found by
# its slot 0), B -> C (found), C -> B (a revisit by slot 1), B -> A (the start's first
# revisit), A -> B (by slot 0), B -> A (the start again, now known). One leaf throughout.
T_SHAPE = [PI / 2, PI / 2, PI]
T_WALK = [
    # (u, degree, odometry pose, distance, junction angles in the arrival frame)
    (0, 3, [10.0, 0.0, 0.01], 10.0, T_SHAPE),
    (1, 1, [10.0, -5.0, -PI / 2 + 0.02], 15.0, [TWO_PI]),
    (0, 3, [10.0, 0.0, PI / 2 + 0.03], 20.0, [PI / 2 + 0.01, PI - 0.02, PI / 2 + 0.01]),
    (2, 1, [0.0, 0.0, PI + 0.04], 30.0, [TWO_PI]),
    (0, 3, [10.0, 0.0, 0.05], 40.0, [PI / 2 - 0.01, PI / 2 + 0.01, PI]),
    (0, 1, [0.0, 0.0, PI + 0.06], 50.0, [TWO_PI]),
]


@pytest.mark.parametrize("outlier_rate", [0.0, 0.05])
@pytest.mark.parametrize("likelihood", ["paper", "predictive"])
def test_heading_increments_by_hand(likelihood, outlier_rate):
    predictive = likelihood == "predictive"
    priors = dict(edge_prior=(10.0, 4.0), vertex_prior=(1.0, 1.0)) if predictive else {}
    options = dict(
        **NOISE,
        **GEO,
        **priors,
        likelihood=likelihood,
        outlier_rate=outlier_rate,
        outlier_scale=5.0,
    )
    start = dict(initial_odometry=[0.0, 0.0, 0.0], initial_junction_angles=[TWO_PI])
    refs = twins(dict(start=(1, [1.0]), options=dict(options, **start)))
    uniform = -math.log(TWO_PI) if predictive else 0.0
    vs, var_j = SIGMA_THETA**2, 2 * SIGMA_J**2  # drift per metre, a slot's direction

    def revisit(h, s):  # a revisit's term at residual h, innovation variance s
        return mixture(h * h / s, outlier_rate, 5.0) - (
            0.5 * math.log(TWO_PI * s) if predictive else 0.0
        )

    # The start faces east towards its corridor: its slot 0 points at wrap(0 + pi), unknown.
    ((_, states),) = [(None, h.heading) for h in refs[1].leaves]
    assert states == [(-PI, math.inf)]
    # Step 3: B by slot 1, 10 m after its discovery at heading 0.01 (slot 0 at -pi + 0.01,
    # exactly). Slot 0 is two angles on from the corridor behind: pi/2 + 0.03 + pi +
    # (pi/2 + 0.01) + (pi - 0.02) = 3 pi + 0.02, so h = 0.01; S = 0 + 1e-4 * 10 + 8e-4.
    s3 = vs * 10 + var_j
    mh_b = -PI + 0.01 + (vs * 10 / s3) * 0.01
    p_b = vs * 10 * var_j / s3
    # Step 4: the start's first revisit: nothing to compare; now known at pi + 0.04 + pi.
    # Step 5: B by slot 0 (v = 0), 20 m after step 3: slot 0 at 0.05 + pi.
    h5 = 0.05 + PI - mh_b - TWO_PI
    s5 = p_b + vs * 20
    # Step 6: A by slot 0, 20 m after step 4: h = (pi + 0.06 + pi) - (0.04 + 2 pi) = 0.02.
    s6 = vs * 20
    expected = [
        uniform,  # B found
        uniform,  # C found
        revisit(0.01, s3),
        uniform,  # the start's first revisit: 0 or -log 2 pi, never the mixture
        revisit(h5, s5),
        revisit(0.02, s6),
    ]
    states = [
        [(-PI, math.inf), (-PI + 0.01, 0.0)],
        [(-PI, math.inf), (-PI + 0.01, 0.0), (PI / 2 + 0.02, 0.0)],
        [(-PI, math.inf), (mh_b, p_b), (PI / 2 + 0.02, 0.0)],
        [(0.04, 0.0), (mh_b, p_b), (PI / 2 + 0.02, 0.0)],
        [(0.04, 0.0), (-PI + 0.05, 0.0), (PI / 2 + 0.02, 0.0)],
        [(0.06, 0.0), (-PI + 0.05, 0.0), (PI / 2 + 0.02, 0.0)],
    ]
    total = 0.0
    for k, (u, degree, pose, distance, angles) in enumerate(T_WALK, start=1):
        reports = step_twins(
            refs, u, degree, [10.0], [1.0], odometry=pose, distance=distance, junction_angles=angles
        )
        assert reports[0] == reports[1]
        ((key,),) = [[h.key() for h in refs[1].leaves]]
        gain, state = leaf_gain(refs, key)
        total += expected[k - 1]
        assert gain == pytest.approx(total, rel=1e-9, abs=1e-12), k
        assert [m for m, _ in state] == pytest.approx([m for m, _ in states[k - 1]], abs=1e-12)
        assert [p for _, p in state] == pytest.approx([p for _, p in states[k - 1]], rel=1e-12)


# A symmetric cross X 10 m east of the start (a dead end): slot 0 west, 1 south, 2 east,
# 3 north, every angle pi/2. The robot leaves X south and drives a 10 m square loop
# counter-clockwise (corners Y, Z, W, all of degree 2) back into X from the east (its slot
# 2), heading west. The closures onto X's free slots 2 and 3 revisit the same place
# (the odometry cannot tell them apart) with the same shape (a cross fits any rotation):
# only the heading can, slot 3 being a quarter turn off.
CROSS = [PI / 2] * 4
CORNER = [3 * PI / 2, PI / 2]  # from the corridor behind, a left turn's worth to the other
LOOP = [
    (0, 4, [10.0, 0.0, 0.0], 10.0, CROSS),
    (1, 2, [10.0, -10.0, -PI / 2], 20.0, CORNER),
    (1, 2, [20.0, -10.0, 0.0], 30.0, CORNER),
    (1, 2, [20.0, 0.0, PI / 2], 40.0, CORNER),
    (1, 4, [10.1, 0.05, PI + 0.01], 50.0, CROSS),
]


def loop_twins(last=None, **options):
    """The loop tracked without and with the heading, its last step's arrival replaced by
    ``last`` = ``(degree, angles)`` if given; the references and last step's reports."""
    steps = list(LOOP)
    if last is not None:
        steps[-1] = (*steps[-1][:1], last[0], *steps[-1][2:4], last[1])
    kwargs = dict(
        start=(1, [1.0]),
        options=dict(
            **NOISE,
            **GEO,
            **options,
            initial_odometry=[0.0, 0.0, 0.0],
            initial_junction_angles=[TWO_PI],
        ),
    )
    refs = twins(kwargs)
    for u, degree, pose, distance, angles in steps:
        reports = step_twins(
            refs, u, degree, [10.0], [1.0], odometry=pose, distance=distance, junction_angles=angles
        )
    return refs, reports


def closures(ref):
    """The leaves that closed the loop onto X (vertex 1), by their arrival slot."""
    return {h.arrival_edge: h for h in ref.leaves if h.num_vertices == 5 and h.vertex == 1}


def test_heading_gates_a_closure_by_the_wrong_slot_of_a_symmetric_junction():
    (plain, ours), (r_plain, r_ours) = loop_twins(gate=16.0)
    # Without the heading both closures stay, with the same score to the last bit.
    a = closures(plain)
    assert sorted(a) == [2, 3] and a[2].log_likelihood == a[3].log_likelihood
    assert r_plain["pruned_gate"] == 0
    # With it the wrong slot is gated: slot 3 lies a quarter turn from where the robot's
    # heading puts X's slot 0 (pi + 0.01 + pi + pi/2, against X's -pi): h = -pi/2 + 0.01,
    # d^2 = h^2 / S, S = 1e-4 * 40 + 8e-4; the true slot 2 has h = 0.01.
    s = SIGMA_THETA**2 * 40 + 2 * SIGMA_J**2
    assert (-PI / 2 + 0.01) ** 2 / s > 500
    b = closures(ours)
    assert sorted(b) == [2] and r_ours["pruned_gate"] == 1
    assert r_ours["leaves"] == r_plain["leaves"] - 1
    assert b[2].log_likelihood - a[2].log_likelihood == pytest.approx(-0.5 * 0.01**2 / s, rel=1e-9)
    # X's filtered slot-0 direction moved by K h, its variance to Q v / S.
    q = SIGMA_THETA**2 * 40
    assert b[2].heading[1][0] == pytest.approx(-PI + q / s * 0.01, abs=1e-12)
    assert b[2].heading[1][1] == pytest.approx(q * 2 * SIGMA_J**2 / s, rel=1e-12)


def test_heading_of_a_closure_onto_another_degree_is_impossible_and_changes_nothing():
    # The loop's last place sensed with three corridors: without the degree test the
    # closures onto the cross X (degree 4) are scored, and their junction and heading
    # terms are -inf; X's heading state is left as its discovery set it.
    (plain, ours), _ = loop_twins(
        last=(3, [TWO_PI / 3] * 3), gate=None, degree_test=False, posterior_threshold=0.0
    )
    a, b = closures(plain), closures(ours)
    assert sorted(a) == sorted(b) == [2, 3]
    for h in b.values():
        assert h.log_likelihood == -math.inf
        assert h.heading[1] == (-PI, 0.0)  # wrap(0 + pi): X found heading east
    # The new place of degree 3 is scored as ever.
    (new,) = [h for h in ours.leaves if h.num_vertices == 6]
    assert new.heading[5] == pytest.approx((0.01, 0.0), abs=1e-12)  # heading west: east


def test_reference_heading_needs_its_inputs():
    start = dict(initial_odometry=[0, 0, 0], initial_junction_angles=[TWO_PI])
    for options in (
        dict(odometry_drift=(0.02, 0.01)),
        dict(junction_sd=0.05),
        dict(odometry_drift=(0.02, 0.0), junction_sd=0.05),
        {},
    ):
        with pytest.raises(ValueError, match="^heading needs odometry_drift with a heading drift"):
            Reference(1, [1.0], **NOISE, **options, **start, heading=True)
    Reference(1, [1.0], **NOISE, **GEO, **start, heading=True)
    assert Reference(1, [1.0], **NOISE, **GEO, **start).leaves[0].heading is None


@pytest.mark.parametrize("outlier_rate", [0.0, 0.05])
@pytest.mark.parametrize("likelihood", ["paper", "predictive"])
@pytest.mark.parametrize("walk", ["T", "loop"])
def test_the_engine_scores_the_hand_made_walks_as_the_reference(walk, likelihood, outlier_rate):
    # The start's first revisit (P = inf), revisits by slot 0 and by others, directions
    # next to the wrap at +-pi, the wrong slot gated: leaf by leaf the reference's scores
    # and heading states.
    steps = T_WALK if walk == "T" else LOOP
    options = dict(
        **NOISE,
        **GEO,
        heading=True,
        likelihood=likelihood,
        outlier_rate=outlier_rate,
        outlier_scale=5.0,
        initial_odometry=[0.0, 0.0, 0.0],
        initial_junction_angles=[TWO_PI],
    )
    if likelihood == "predictive":
        options.update(edge_prior=(10.0, 4.0), vertex_prior=(1.0, 1.0))
    slam = topo_slam.TopoSlam(1, [1.0], **options)  # both start at a dead end
    ref = Reference(1, [1.0], **options)
    for u, degree, pose, distance, angles in steps:
        inputs = dict(odometry=pose, distance=distance, junction_angles=angles)
        report = slam.step(u, degree, [10.0], [1.0], **inputs)
        expected = ref.step(u, degree, [10.0], [1.0], **inputs)
        assert (report.created, report.pruned_gate, report.leaves) == (
            expected["created"],
            expected["pruned_gate"],
            expected["leaves"],
        )
        ours = {h.key(): h for h in slam.hypotheses()}
        theirs = {h.key(): h for h in ref.leaves}
        assert ours.keys() == theirs.keys()
        for key, h in ours.items():
            r = theirs[key]
            assert h.log_likelihood == pytest.approx(r.log_likelihood, abs=1e-12)
            np.testing.assert_allclose(h.headings, np.array(r.heading), rtol=1e-12, atol=1e-15)
    # The T walk comes back to the start (its variance now finite); the loop gates a leaf.
    if walk == "T":
        assert slam.best().headings[0, 1] < math.inf
    else:
        assert report.pruned_gate == 1


def test_the_truth_needs_the_headings_inputs():
    placed = default_placed_world()
    walk = random_walk(placed.world, 3, np.random.default_rng(0), geometry=placed, drift=0.02)
    sensed = random_walk(
        placed.world, 3, np.random.default_rng(0), geometry=placed, drift=0.02, junction_sd=0.05
    )
    for w, options in (
        (walk, dict(odometry_drift=(0.02, 0.005))),  # no junction angles to read
        (sensed, dict(odometry_drift=(0.02, 0.0), junction_sd=0.05)),
        (sensed, dict(junction_sd=0.05)),
    ):
        with pytest.raises(ValueError, match="^heading needs odometry_drift with a heading"):
            TruthTracker(placed.world, w, **options, heading=True)
        with pytest.raises(ValueError, match="^heading needs odometry_drift with a heading"):
            truth_score(placed.world, w, dict(options, heading=True), **NOISE)


# --------------------------------------------------------------------------------------
# True revisits against chi^2_1
# --------------------------------------------------------------------------------------


def one_true_heading_per_walk(placed, walks, steps, drift, seed, sd=0.05):
    """d^2_h (TruthTracker's) of one true revisit per walk, chosen by a stream
    independent of the noise, so the values are independent draws; the start's first
    revisit has none."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(walks):
        start = int(rng.integers(placed.world.num_vertices))
        walk = random_walk(
            placed.world,
            steps,
            rng,
            geometry=placed,
            policy="no_reversal",
            start=start,
            drift=drift[0],
            heading_drift=drift[1],
            junction_sd=sd,
        )
        truth = TruthTracker(placed.world, walk, odometry_drift=drift, junction_sd=sd, heading=True)
        d2 = []
        for _ in range(steps):
            truth.advance()
            if not math.isnan(truth.d2_heading):
                d2.append(truth.d2_heading)
        if d2:
            out.append(d2[int(rng.integers(len(d2)))])
    return np.array(out)


@pytest.mark.parametrize(
    "name, drift",
    [
        ("experiment 1", (0.02, 0.005)),
        ("experiment 2", (0.10, 0.025)),
        ("voronoi", (0.02, 0.005)),
        ("voronoi", (0.10, 0.10)),
    ],
)
def test_true_heading_distances_are_chi_square(name, drift):
    # Linear and Gaussian but for the wrap (a random walk of the heading error, filtered
    # per place): d^2_h ~ chi^2_1 exactly. One revisit per walk, Kolmogorov-Smirnov at
    # level 1e-3. Over seeds 0-9 the p-values were 0.09-0.97 (Experiment 1, 2 %),
    # 0.05-0.88 (Experiment 2, 10 %), 0.002-0.92 (Voronoi, 2 %) and 0.05-0.95 (Voronoi,
    # heading drift 0.1) and the means 0.75-1.14 when this test was written; seed 1 is used.
    placed = {
        "experiment 1": office_world(1),
        "experiment 2": aliased_world(1, office_world(1)),
        "voronoi": voronoi_world(2, 25),
    }[name]
    d2 = one_true_heading_per_walk(placed, 300, 40, drift, seed=1)
    assert len(d2) > 250
    p = stats.kstest(d2, stats.chi2(1).cdf).pvalue
    assert p > 1e-3, p
    assert abs(d2.mean() - 1.0) < 4 * math.sqrt(2.0 / len(d2))  # sd of chi^2_1 is sqrt 2


@pytest.mark.parametrize("seed", [0, 4, 5])  # walks that come back to the start
def test_true_leaf_heading_terms_are_the_truths(seed):
    # With the risky tests off the truth is a leaf; per step its heading term is what
    # TruthTracker's d2_heading says (two implementations of 8.13): -d2/2 on a revisit,
    # 0 for a new place and at the start's first revisit.
    placed = default_placed_world()
    drift, sd = (0.05, 0.02), 0.05
    walk = random_walk(
        placed.world,
        14,
        np.random.default_rng(seed),
        geometry=placed,
        drift=drift[0],
        heading_drift=drift[1],
        junction_sd=sd,
    )
    options = dict(
        **NOISE,
        planarity=True,
        gate=None,
        posterior_threshold=0.0,
        odometry_drift=drift,
        junction_sd=sd,
        initial_odometry=walk.odometry[0],
        initial_junction_angles=junction_angles_at(walk, 0),
    )
    refs = twins(
        dict(start=(walk.initial_degree, walk.initial_vertex_measurement), options=options)
    )
    truth = TruthTracker(placed.world, walk, odometry_drift=drift, junction_sd=sd, heading=True)
    gain, revisits, first_root = 0.0, 0, False
    for k, (u, deg, ze, zv) in enumerate(walk.steps(), start=1):
        inputs = dict(
            odometry=walk.odometry[k],
            distance=walk.distance[k],
            junction_angles=junction_angles_at(walk, k),
        )
        step_twins(refs, u, deg, ze, zv, **inputs)
        truth.advance()
        now, _ = leaf_gain(refs, true_hypothesis(placed.world, walk, k).key())
        step_gain, gain = now - gain, now
        d2 = truth.d2_heading
        if math.isnan(d2):  # a new place, or the start's first revisit
            first_root |= truth.state[0] == 0
            assert step_gain == 0.0
        else:
            revisits += 1
            assert step_gain == pytest.approx(-0.5 * d2, rel=1e-9, abs=1e-12)
    assert revisits >= 3 and first_root
