"""truth_score: the true hypothesis's log-likelihood and log-prior from the world and the
walk alone, against the engine's leaf for the truth on exhaustive runs (gate and threshold
off, so the truth is always a leaf: docs/model.md section 7.3), with and without the
geometry of sections 8.10, 8.11 and 8.13."""

import warnings

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import topo_slam
from topo_slam.experiments.truth_score import leaves_above, truth_score
from topo_slam.simulation import (
    default_placed_world,
    make_walk,
    random_walk,
    random_world,
    true_hypothesis,
)
from topo_slam.simulation.odometry import geometry_inputs


def aliased_world(rng, num_vertices, extra_edges):
    """A random world of two edge and two vertex values: places look alike."""
    return random_world(
        rng,
        num_vertices,
        num_vertices - 1 + extra_edges,
        allow_self_loops=False,
        edge_values=[np.array([v]) for v in (1.0, 2.0)],
        vertex_values=[np.array([v, 2 * v]) for v in (1.0, 1.5)],
    )


@given(
    seed=st.integers(0, 2**32 - 1),
    num_vertices=st.integers(2, 5),
    extra_edges=st.integers(0, 3),
    steps=st.integers(0, 7),
    prior=st.sampled_from(["bic", "none", "arrival", "arrival 0.3"]),
    likelihood=st.sampled_from(["paper", "predictive", "predictive given"]),
    p_slip=st.sampled_from([0.0, 0.3]),
    degree_test=st.booleans(),
)
def test_truth_score_is_the_engines_score_of_the_truth(
    seed, num_vertices, extra_edges, steps, prior, likelihood, p_slip, degree_test
):
    rng = np.random.default_rng(seed)
    world = aliased_world(rng, num_vertices, extra_edges)
    walk = random_walk(world, steps, rng, edge_sd=0.2, vertex_sd=0.2, p_slip=p_slip)
    options = dict(
        gate=None,
        posterior_threshold=0.0,
        planarity=False,
        degree_test=degree_test,
        p_slip=p_slip,
        prior=prior.split()[0],
        likelihood=likelihood.split()[0],
    )
    if prior == "arrival 0.3":
        options["new_place"] = 0.3
    if likelihood == "predictive given":
        options.update(edge_prior=([1.5], 0.5), vertex_prior=([1.2, 2.4], [0.3, 0.6]))
    noise = dict(edge_noise=0.04, vertex_noise=[0.04, 0.09])
    slam = topo_slam.TopoSlam(
        walk.initial_degree, walk.initial_vertex_measurement, **noise, **options
    )
    slam.run(walk.us, walk.degrees, walk.edge_measurements, walk.vertex_measurements)
    key = true_hypothesis(world, walk).key()
    # With wrong turns one map and state may be reached along several paths: the truth's
    # is the one whose statistics count what the truth saw.
    truth = true_hypothesis(world, walk)
    leaves = [
        h
        for h in slam.hypotheses()
        if h.key() == key
        and tuple(h.vertex_counts) == tuple(truth.vertex_counts)
        and tuple(h.edge_counts) == tuple(truth.edge_counts)
    ]
    assert leaves, "the truth is a leaf of an exhaustive run"
    log_lik, log_prior = truth_score(world, walk, options, **noise)
    assert any(
        h.log_likelihood == pytest.approx(log_lik, rel=1e-9, abs=1e-9)
        and h.log_prior == pytest.approx(log_prior, rel=1e-9, abs=1e-9)
        for h in leaves
    ), (log_lik, log_prior, [(h.log_likelihood, h.log_prior) for h in leaves])


@given(
    seed=st.integers(0, 2**32 - 1),
    num_vertices=st.integers(2, 5),
    extra_edges=st.integers(0, 3),
    steps=st.integers(1, 8),
    prior=st.sampled_from(["bic", "none", "arrival"]),
    likelihood=st.sampled_from(["paper", "predictive"]),
    bound=st.integers(1, 6),
)
def test_leaves_above_the_truth_bound_its_rank_whatever_the_search_kept(
    seed, num_vertices, extra_edges, steps, prior, likelihood, bound
):
    # studies/rank_bound.py: a leaf's score does not depend on what else the search kept, so
    # the leaves of a pruned run that score above the truth are maps that score above it
    # in the exhaustive run too, where the count places the truth among all the leaves.
    rng = np.random.default_rng(seed)
    world = aliased_world(rng, num_vertices, extra_edges)
    walk = random_walk(world, steps, rng, edge_sd=0.2, vertex_sd=0.2)
    noise = dict(edge_noise=0.04, vertex_noise=[0.04, 0.09])
    model = dict(planarity=False, prior=prior, likelihood=likelihood)
    exhaustive = dict(model, gate=None, posterior_threshold=0.0)
    pruned = dict(model, gate=4.0, posterior_threshold=1e-3, max_hypotheses=bound)
    truth = sum(truth_score(world, walk, exhaustive, **noise))
    key = true_hypothesis(world, walk).key()
    above = {}
    for name, options in [("exhaustive", exhaustive), ("pruned", pruned)]:
        slam = topo_slam.TopoSlam(
            walk.initial_degree, walk.initial_vertex_measurement, **noise, **options
        )
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            try:
                slam.run(walk.us, walk.degrees, walk.edge_measurements, walk.vertex_measurements)
            except topo_slam.TrackingLost:
                continue
        above[name] = leaves_above(slam, truth)
        if name == "exhaustive":
            rank = next(i for i, h in enumerate(slam.hypotheses(), start=1) if h.key() == key)
            ties = leaves_above(slam, truth, margin=-1e-6) - above[name]
            assert above[name] + 1 <= rank <= above[name] + ties
    assert above.get("pruned", 0) <= above["exhaustive"]


def test_truth_score_refuses_steps_beyond_the_walk():
    rng = np.random.default_rng(0)
    world = random_world(rng, 3, 3, allow_self_loops=False)
    walk = random_walk(world, 4, rng)
    with pytest.raises(ValueError, match="steps"):
        truth_score(world, walk, {}, edge_noise=1.0, vertex_noise=1.0, steps=5)


@given(
    seed=st.integers(0, 2**32 - 1),
    steps=st.integers(0, 8),
    likelihood=st.sampled_from(["paper", "predictive"]),
    prior=st.sampled_from(["bic", "none"]),
    geometry=st.sampled_from(["odometry", "layout", "junction", "all", "heading"]),
)
def test_truth_score_follows_the_geometry(seed, steps, likelihood, prior, geometry):
    # docs/model.md 8.10, 8.11, 8.13: odometry revisits, the layout of new places, junction
    # shape, the heading of slot 0 (with the two it reads).
    rng = np.random.default_rng(seed)
    placed = default_placed_world()
    walk = make_walk(
        placed, steps, rng, drift=0.05, heading_drift=0.02, junction_sd=0.05, edge_sd=0.2
    )
    options = dict(
        gate=None, posterior_threshold=0.0, planarity=False, prior=prior, likelihood=likelihood
    )
    if geometry in ("odometry", "layout", "all", "heading"):
        options["odometry_drift"] = (0.05, 0.02)
    if geometry in ("layout", "all"):
        options["layout_radius"] = 0.5
    if geometry in ("junction", "all", "heading"):
        options["junction_sd"] = 0.05
    options["heading"] = geometry == "heading"
    noise = dict(edge_noise=0.04, vertex_noise=0.04)
    initial, sensed = geometry_inputs(walk, options)
    slam = topo_slam.TopoSlam(
        walk.initial_degree, walk.initial_vertex_measurement, **noise, **options, **initial
    )
    assert sensed is not None
    for (u, degree, z_e, z_v), kw in zip(walk.steps(), sensed):
        slam.step(u, degree, z_e, z_v, **kw)
    key = true_hypothesis(placed.world, walk).key()
    (leaf,) = [h for h in slam.hypotheses() if h.key() == key]
    log_lik, log_prior = truth_score(placed.world, walk, options, **noise)
    assert leaf.log_likelihood == pytest.approx(log_lik, rel=1e-9, abs=1e-9)
    assert leaf.log_prior == pytest.approx(log_prior, rel=1e-9, abs=1e-9)
