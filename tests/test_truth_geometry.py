"""The runner's blame when the gate removes the truth on its odometry (docs/model.md 8.10;
``TruthTracker.d2_odometry`` against the reference's true leaf is in tests/test_drift.py)."""

from __future__ import annotations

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
