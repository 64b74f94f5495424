"""The truth's odometry and junction-shape distances (``TruthTracker.d2_odometry``,
``d2_junction``) against the reference's scoring of the true leaf, and the runner's blame
when the gate removes the truth on them (docs/model.md 8.10, 8.11)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.reference import Reference
from topo_slam.experiments import run_tracker
from topo_slam.simulation import default_placed_world, make_walk, true_hypothesis
from topo_slam.simulation.odometry import junction_angles_at
from topo_slam.simulation.truth import TruthTracker

NOISE = dict(edge_noise=0.01, vertex_noise=0.01)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_truth_distances_are_the_reference_true_leafs_increments(seed):
    # With the risky tests off the truth is a leaf of the reference at every step; per
    # step its log-likelihood with geometry minus without gains -(d2_o + d2_J) / 2.
    placed = default_placed_world()
    drift, sd = (0.05, 0.02), 0.05
    walk = make_walk(
        placed,
        9,
        np.random.default_rng(seed),
        drift=drift[0],
        heading_drift=drift[1],
        junction_sd=sd,
    )
    kw = dict(planarity=True, gate=None, posterior_threshold=0.0)
    plain = Reference(walk.initial_degree, walk.initial_vertex_measurement, **NOISE, **kw)
    ref = Reference(
        walk.initial_degree,
        walk.initial_vertex_measurement,
        **NOISE,
        **kw,
        odometry_drift=drift,
        junction_sd=sd,
        initial_odometry=walk.odometry[0],
        initial_distance=walk.distance[0],
        initial_junction_angles=junction_angles_at(walk, 0),
    )
    truth = TruthTracker(placed.world, walk, **NOISE, odometry_drift=drift, junction_sd=sd)
    gain, revisits = 0.0, 0
    for k, (u, deg, ze, zv) in enumerate(walk.steps(), start=1):
        plain.step(u, deg, ze, zv)
        ref.step(
            u,
            deg,
            ze,
            zv,
            odometry=walk.odometry[k],
            distance=walk.distance[k],
            junction_angles=junction_angles_at(walk, k),
        )
        truth.advance()
        key = true_hypothesis(placed.world, walk, k).key()
        (with_geometry,) = [h for h in ref.leaves if h.key() == key]
        (without,) = [h for h in plain.leaves if h.key() == key]
        step_gain = with_geometry.log_likelihood - without.log_likelihood - gain
        gain += step_gain
        if math.isnan(truth.d2_odometry):
            assert math.isnan(truth.d2_junction)
            assert step_gain == 0.0  # a new place costs nothing in the paper's style
        else:
            revisits += 1
            expected = -0.5 * (truth.d2_odometry + truth.d2_junction)
            assert step_gain == pytest.approx(expected, rel=1e-9, abs=1e-12)
    assert revisits > 0


def test_the_runner_blames_the_gate_for_an_odometry_the_tracker_trusts_too_much():
    # The walk drifts 10 % and the tracker is told 0.5 %: the first long true revisit is
    # far outside the gate, so the gate removes the truth on its odometry alone.
    placed = default_placed_world()
    walk = make_walk(placed, 60, np.random.default_rng(3), drift=0.10, policy="no_reversal")
    options = dict(gate=16.0, odometry_drift=(0.005, 0.00125))
    record, _ = run_tracker(placed.world, walk, **NOISE, options=options)
    meta = record.meta
    assert meta["truth_lost_by"] == "gate", meta
    truth = TruthTracker(placed.world, walk, **NOISE, odometry_drift=options["odometry_drift"])
    for _ in range(meta["truth_lost_step"]):
        truth.advance()
    assert truth.d2_odometry > 16.0
    assert not (truth.d2_edge > 16.0 or truth.d2_vertex > 16.0)
