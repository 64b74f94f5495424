"""``TopoSlam.options`` and ``TopoSlam.default_options()``: every constructor keyword, back.

The sources of truth are the constructor's signature, the paper's defaults (MODEL.md
section 4: gate 16, posterior threshold 1e-6, degree and planarity tests on) and, for
random valid option sets, what was passed: ``options`` must give each keyword back in the
form the constructor takes (a noise as its variance or its covariance matrix, a prior as
``(mean, covariance)``), and a tracker rebuilt from it must behave as the original, bit
for bit, over a random walk.
"""

from __future__ import annotations

import inspect
import pickle
import warnings
from typing import NamedTuple

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from topo_slam import HypothesisLimitExceeded, TopoSlam
from topo_slam.simulation import random_planar_world, random_walk

# The paper's configuration (MODEL.md), written out here rather than read from the binding.
PAPER = {
    "gate": 16.0,
    "posterior_threshold": 1e-6,
    "degree_test": True,
    "allow_self_loops": False,
    "planarity": True,
    "min_face": None,
    "max_hypotheses": None,
    "on_limit": "keep_best",
    "p_slip": 0.0,
    "likelihood": "paper",
    "edge_prior": None,
    "vertex_prior": None,
    "revival": None,
    "collapse": None,
    "prior": "bic",
    "new_place": (1.0, 1.0),
    "prune_mass": 0.0,
    "outlier_rate": 0.0,
    "outlier_scale": 10.0,
    "threads": None,
    "odometry_drift": None,
    "layout_radius": None,
    "junction_sd": None,
    "heading": False,
    "initial_odometry": None,
    "initial_distance": None,
    "initial_junction_angles": None,
}
KEYWORDS = ["edge_noise", "vertex_noise", *PAPER]


def same(a, b) -> bool:
    """Equal values of the same types; arrays equal in dtype, shape and every bit."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (
            type(a) is type(b)
            and a.dtype == b.dtype
            and a.shape == b.shape
            and a.tobytes() == b.tobytes()
        )
    if isinstance(a, tuple):
        return type(b) is tuple and len(a) == len(b) and all(map(same, a, b))
    return type(a) is type(b) and a == b


def assert_same_options(a: dict, b: dict) -> None:
    assert list(a) == list(b)
    for k in a:
        assert same(a[k], b[k]), (k, a[k], b[k])


# --------------------------------------------------------------------------------------
# Defaults and keys
# --------------------------------------------------------------------------------------


def test_default_options_are_the_papers():
    assert_same_options(TopoSlam.default_options(), PAPER)


def test_default_options_are_the_constructors_defaults():
    params = inspect.signature(TopoSlam).parameters
    defaults = {n: p.default for n, p in params.items() if p.default is not p.empty}
    assert_same_options(TopoSlam.default_options(), defaults)


def test_options_name_every_keyword_in_signature_order():
    params = inspect.signature(TopoSlam).parameters
    keyword_only = [n for n, p in params.items() if p.kind == p.KEYWORD_ONLY]
    assert keyword_only == KEYWORDS
    slam = TopoSlam(2, 1.0, edge_noise=1.0, vertex_noise=1.0)
    assert list(slam.options) == KEYWORDS


def test_a_tracker_left_at_the_defaults():
    slam = TopoSlam(3, [1.0, 2.0], edge_noise=0.25, vertex_noise=[0.5, 2.0])
    expected = {"edge_noise": 0.25, "vertex_noise": np.diag([0.5, 2.0]), **PAPER}
    assert_same_options(slam.options, expected)


def test_each_call_gives_a_new_dict():
    slam = TopoSlam(2, [1.0], edge_noise=[[2.0]], vertex_noise=1.0)
    first = slam.options
    first["gate"] = None
    first["edge_noise"][0, 0] = 99.0
    assert slam.options["gate"] == 16.0 and slam.options["edge_noise"][0, 0] == 2.0
    defaults = TopoSlam.default_options()
    defaults["gate"] = 1.0
    assert TopoSlam.default_options()["gate"] == 16.0


def test_options_agree_with_the_single_option_properties():
    slam = TopoSlam(
        2,
        1.0,
        edge_noise=1.0,
        vertex_noise=1.0,
        gate=None,
        max_hypotheses=7,
        on_limit="raise",
        p_slip=0.1,
        likelihood="predictive",
        revival=2,
        collapse=3.0,
        threads=2,
    )
    for name, value in slam.options.items():
        if name not in ("edge_noise", "vertex_noise", "edge_prior", "vertex_prior"):
            assert same(getattr(slam, name), value), name


def test_checkpoints_keep_the_options_but_threads(tmp_path):
    slam = TopoSlam(
        3,
        [1.0, 2.0],
        edge_noise=[[0.2, 0.05], [0.05, 0.1]],
        vertex_noise=0.3,
        likelihood="predictive",
        edge_prior=([1.0, 2.0], 4.0),
        revival=3,
        threads=2,
    )
    path = tmp_path / "slam.topo"
    slam.save(path)
    for restored, threads in [
        (TopoSlam.load(path), None),
        (TopoSlam.load(path, threads=1), 1),
        (pickle.loads(pickle.dumps(slam)), None),
    ]:
        assert_same_options(restored.options, {**slam.options, "threads": threads})


# --------------------------------------------------------------------------------------
# Random valid option sets
# --------------------------------------------------------------------------------------

finite = {"allow_nan": False, "allow_infinity": False}


@st.composite
def covariances(draw, dim: int) -> np.ndarray:
    """A symmetric positive definite ``dim x dim`` matrix, well conditioned."""
    a = np.array(
        draw(st.lists(st.floats(-1.0, 1.0, **finite), min_size=dim * dim, max_size=dim * dim))
    ).reshape(dim, dim)
    return a @ a.T + draw(st.floats(0.05, 2.0)) * np.eye(dim)


def noises(dim: int):
    """A noise in each form the constructor takes: variance, diagonal or matrix."""
    return st.one_of(
        st.floats(0.01, 2.0),
        st.lists(st.floats(0.01, 2.0), min_size=dim, max_size=dim),
        covariances(dim),
    )


def canonical_noise(noise):
    """What ``options`` gives back for a noise: a float variance or the covariance."""
    arr = np.asarray(noise, dtype=np.float64)
    if arr.ndim == 0:
        return float(arr)
    if arr.ndim == 1:
        return np.diag(arr)
    return 0.5 * arr + 0.5 * arr.T


def priors(dim: int):
    mean = st.lists(st.floats(-5.0, 5.0, **finite), min_size=dim, max_size=dim)
    return st.one_of(st.none(), st.tuples(mean, noises(dim)))


@st.composite
def option_sets(draw, d_e: int, d_v: int) -> dict:
    """A valid keyword set: the noises, and any subset of the other keywords."""
    revival = draw(st.one_of(st.none(), st.integers(1, 5)))
    predictive = draw(st.booleans())
    prior = draw(st.sampled_from(["bic", "none", "arrival"]))
    candidates = {
        "gate": st.one_of(st.none(), st.floats(0.0, 50.0)),
        "posterior_threshold": st.one_of(st.just(0.0), st.floats(1e-9, 0.05)),
        "degree_test": st.booleans(),
        "allow_self_loops": st.booleans(),
        "planarity": st.booleans(),
        "min_face": st.one_of(st.none(), st.integers(1, 6)),
        "max_hypotheses": st.one_of(st.none(), st.integers(1, 40)),
        "on_limit": st.sampled_from(["keep_best", "raise"]),
        "p_slip": st.one_of(st.just(0.0), st.floats(0.0, 0.3)),
        "likelihood": st.just("predictive" if predictive else "paper"),
        "revival": st.just(revival),
        "collapse": st.one_of(st.none(), st.floats(0.1, 10.0)) if revival else st.none(),
        "prior": st.just(prior),
        "new_place": st.one_of(
            st.floats(0.01, 0.99), st.tuples(st.floats(0.1, 5.0), st.floats(0.1, 5.0))
        )
        if prior == "arrival"
        else st.just((1.0, 1.0)),
        "prune_mass": st.one_of(st.just(0.0), st.floats(0.0, 0.3)),
        "outlier_rate": st.one_of(st.just(0.0), st.floats(0.0, 0.5)),
        "outlier_scale": st.floats(1.01, 30.0),
        "threads": st.one_of(st.none(), st.integers(1, 2)),
    }
    if predictive:
        candidates["edge_prior"] = priors(d_e)
        candidates["vertex_prior"] = priors(d_v)
    chosen = draw(st.sets(st.sampled_from(sorted(candidates))))
    if predictive:
        chosen.add("likelihood")  # the priors need it
    if "collapse" in chosen:
        chosen.add("revival")  # and collapse needs revival
    if "new_place" in chosen:
        chosen.add("prior")  # a new_place other than the default needs the arrival prior
    options = {k: draw(candidates[k]) for k in sorted(chosen)}
    if options.get("min_face") is not None:
        options["planarity"] = True  # the face test needs planarity
    return {"edge_noise": draw(noises(d_e)), "vertex_noise": draw(noises(d_v)), **options}


def expected_options(passed: dict) -> dict:
    """``options`` of a tracker built with ``passed``, worked out from ``passed`` alone."""
    out = {"edge_noise": None, "vertex_noise": None, **PAPER}
    for k, v in passed.items():
        if k in ("edge_noise", "vertex_noise"):
            v = canonical_noise(v)
        elif k in ("edge_prior", "vertex_prior") and v is not None:
            v = (np.asarray(v[0], dtype=np.float64), canonical_noise(v[1]))
        elif k in (
            "gate",
            "posterior_threshold",
            "p_slip",
            "collapse",
            "prune_mass",
            "outlier_rate",
            "outlier_scale",
        ):
            v = None if v is None else float(v)
        elif k == "new_place":
            v = float(v) if isinstance(v, float) else tuple(float(x) for x in v)
        out[k] = v
    return out


class Outcome(NamedTuple):
    reports: list
    error: tuple | None
    leaves: list
    warnings: list
    k: int
    num_dormant: int


def outcome(slam: TopoSlam, walk) -> Outcome:
    """Everything observable after running ``walk``: reports, the error if any, leaves."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            reports, error = (
                slam.run(walk.us, walk.degrees, walk.edge_measurements, walk.vertex_measurements),
                None,
            )
        except RuntimeError as e:  # TrackingLost, HypothesisLimitExceeded
            reports, error = e.reports, (type(e), str(e))
    leaves = [
        (
            h.key(),
            h.log_likelihood,
            h.log_posterior,
            h.vertex_means.tobytes(),
            h.vertex_counts.tobytes(),
            h.edge_means.tobytes(),
            h.edge_counts.tobytes(),
        )
        for h in slam.hypotheses()
    ]
    messages = [str(w.message) for w in caught]
    return Outcome(reports, error, leaves, messages, slam.k, slam.num_dormant)


@st.composite
def scenarios(draw):
    d_e, d_v = draw(st.integers(1, 2)), draw(st.integers(1, 2))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    world = random_planar_world(
        rng,
        draw(st.integers(2, 6)),
        extra_edges=draw(st.integers(0, 3)),
        edge_values=rng.uniform(1.0, 3.0, size=(3, d_e)),
        vertex_values=rng.uniform(1.0, 3.0, size=(2, d_v)),
    )
    p_slip = draw(st.sampled_from([0.0, 0.2]))
    walk = random_walk(world, draw(st.integers(0, 9)), rng, p_slip=p_slip)
    return walk, draw(option_sets(d_e, d_v))


@given(scenarios())
def test_options_give_back_what_was_passed(scenario):
    walk, passed = scenario
    slam = TopoSlam(walk.initial_degree, walk.initial_vertex_measurement, **passed)
    assert_same_options(slam.options, expected_options(passed))


@given(scenarios())
def test_a_tracker_rebuilt_from_its_options_is_the_same_tracker(scenario):
    walk, passed = scenario
    start = (walk.initial_degree, walk.initial_vertex_measurement)
    original = TopoSlam(*start, **passed)
    rebuilt = TopoSlam(*start, **original.options)
    assert_same_options(rebuilt.options, original.options)
    assert outcome(rebuilt, walk) == outcome(original, walk)
    # Stepping does not change the options.
    assert_same_options(rebuilt.options, original.options)


# Hand-picked option sets whose walks reach the branches a random set rarely does, each
# with a witness that it did: the comparison of outcomes covers them too.
WITNESSED = {
    "limit raises": (
        dict(gate=None, posterior_threshold=0.0, max_hypotheses=2, on_limit="raise"),
        lambda o: o.error is not None and o.error[0] is HypothesisLimitExceeded,
    ),
    "limit cuts": (
        dict(gate=None, posterior_threshold=0.0, max_hypotheses=3),
        lambda o: o.error is None and any(r.pruned_limit for r in o.reports) and o.warnings,
    ),
    "collapse revives": (
        dict(posterior_threshold=0.05, revival=30, collapse=1.0),
        lambda o: sum(r.revivals for r in o.reports) > 0 and o.num_dormant > 0,
    ),
    "priors": (
        dict(
            likelihood="predictive",
            edge_prior=([1.5], 0.5),
            vertex_prior=([1.2], [[0.3]]),
            revival=2,
            gate=4.0,
        ),
        lambda o: o.k >= 3,
    ),
    "tests off, wrong turns": (
        dict(degree_test=False, planarity=False, allow_self_loops=True, p_slip=0.2),
        lambda o: o.error is None and len(o.leaves) > 1,
    ),
}


@pytest.mark.parametrize("case", sorted(WITNESSED))
def test_rebuilt_trackers_in_the_rare_branches(case):
    options, witness = WITNESSED[case]
    rng = np.random.default_rng(1)
    world = random_planar_world(rng, 8, extra_edges=4)
    walk = random_walk(world, 25, rng, edge_sd=0.2, vertex_sd=0.2, p_slip=options.get("p_slip", 0))
    start = (walk.initial_degree, walk.initial_vertex_measurement)
    original = TopoSlam(*start, edge_noise=0.04, vertex_noise=0.04, **options)
    rebuilt = TopoSlam(*start, **original.options)
    assert_same_options(rebuilt.options, original.options)
    expected = outcome(original, walk)
    assert witness(expected), case
    assert outcome(rebuilt, walk) == expected


@pytest.mark.parametrize("key", ["edge_noise", "vertex_noise"])
def test_a_covariance_comes_back_symmetrised(key):
    m = np.array([[1.0, 0.3], [0.3 + 1e-14, 2.0]])
    slam = TopoSlam(2, [1.0, 2.0], **{"edge_noise": 1.0, "vertex_noise": 1.0, key: m})
    back = slam.options[key]
    assert back.dtype == np.float64 and back.shape == (2, 2)
    assert np.array_equal(back, 0.5 * m + 0.5 * m.T) and np.array_equal(back, back.T)
