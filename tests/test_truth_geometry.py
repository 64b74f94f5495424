"""The runner's blame when the gate removes the truth on its odometry (docs/model.md 8.10;
``TruthTracker.d2_odometry`` against the reference's true leaf is in tests/test_drift.py)
or on its heading (8.13; ``TruthTracker.d2_heading`` in tests/test_heading.py)."""

from __future__ import annotations

import dataclasses

import numpy as np

from topo_slam.experiments import run_tracker
from topo_slam.simulation import default_placed_world, make_walk
from topo_slam.simulation.truth import TruthTracker

NOISE = dict(edge_noise=0.01, vertex_noise=0.01)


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


def test_the_runner_blames_the_gate_for_a_heading_off_by_a_radian():
    # One odometry heading turned by 1 rad at a true revisit (the position, distance and
    # junction angles as measured): with the heading on the gate removes the truth there
    # on d2_heading alone; without it the truth stays.
    placed = default_placed_world()
    drift, sd = (0.02, 0.005), 0.05
    walk = make_walk(
        placed,
        30,
        np.random.default_rng(1),
        drift=drift[0],
        heading_drift=drift[1],
        junction_sd=sd,
        policy="no_reversal",
    )
    visits = walk.true_vertices.tolist()
    k = next(i for i in range(1, len(visits)) if visits[i] in visits[1:i])
    odometry = walk.odometry.copy()
    odometry[k, 2] += 1.0
    walk = dataclasses.replace(walk, odometry=odometry)
    options = dict(gate=16.0, odometry_drift=drift, junction_sd=sd)
    plain, _ = run_tracker(placed.world, walk, **NOISE, options=options, steps=k)
    assert plain.meta["truth_lost_by"] is None and plain.meta["truth_rank_final"] > 0
    record, _ = run_tracker(placed.world, walk, **NOISE, options=dict(options, heading=True))
    meta = record.meta
    assert meta["truth_lost_by"] == "gate" and meta["truth_lost_step"] == k, meta
    truth = TruthTracker(
        placed.world, walk, **NOISE, odometry_drift=drift, junction_sd=sd, heading=True
    )
    for _ in range(k):
        truth.advance()
    assert truth.d2_heading > 16.0
    assert max(truth.d2_edge, truth.d2_vertex, truth.d2_odometry, truth.d2_junction) <= 16.0
