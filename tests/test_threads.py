"""Threads never change results: large steps (8192 leaves and more are split across the
thread pool) give the same reports and the same leaves, in the same order, bit for bit, as
one thread."""

import numpy as np
import pytest

import topo_slam
from topo_slam.simulation import random_walk, random_world


def exhaustive_case(seed, steps):
    rng = np.random.default_rng(seed)
    # Few feature values and no gate: aliasing keeps every loop closure alive.
    world = random_world(
        rng,
        9,
        14,
        edge_values=[np.array([1.0]), np.array([2.0])],
        vertex_values=[np.array([1.0])],
    )
    return random_walk(world, steps, rng, edge_sd=0.1, vertex_sd=0.1, policy="no_reversal")


def leaves(slam):
    return [
        (h.key(), h.log_likelihood, h.log_posterior, h.edges, h.edge_means.tobytes())
        for h in slam.hypotheses()
    ]


@pytest.mark.filterwarnings("ignore:max_hypotheses cut")
@pytest.mark.parametrize(
    "options",
    [
        dict(gate=None, posterior_threshold=0.0),
        dict(gate=None, posterior_threshold=1e-7, max_hypotheses=12_000),
        dict(gate=16.0, posterior_threshold=1e-9, revival=40, p_slip=0.05),
        dict(gate=None, posterior_threshold=1e-12, likelihood="predictive"),
    ],
    ids=["exhaustive", "limit", "revival-slips", "predictive"],
)
def test_threads_give_identical_results(options):
    walk = exhaustive_case(3, 40)
    trackers = [
        topo_slam.TopoSlam(
            walk.initial_degree,
            walk.initial_vertex_measurement,
            edge_noise=0.01,
            vertex_noise=0.01,
            threads=threads,
            **options,
        )
        for threads in (1, 2, 3)
    ]
    peak = 0
    for u, degree, z_e, z_v in walk.steps():
        reports = []
        for slam in trackers:
            try:
                reports.append(slam.step(u, degree, z_e, z_v))
            except topo_slam.TrackingLost:
                reports.append("lost")
        assert reports[1:] == reports[:-1]
        if reports[0] == "lost":
            break
        peak = max(peak, len(trackers[0]))
        if len(trackers[0]) > 20_000:
            break
    assert peak >= 8192, "the case never reached a parallel step"
    first = leaves(trackers[0])
    for slam in trackers[1:]:
        assert leaves(slam) == first
        assert slam.num_dormant == trackers[0].num_dormant
        assert slam.memory()["nodes"] == trackers[0].memory()["nodes"]
    assert [t.threads for t in trackers] == [1, 2, 3]


def test_threads_is_checked():
    for bad in (0, -1):
        with pytest.raises(ValueError, match="threads"):
            topo_slam.TopoSlam(2, 0.0, edge_noise=1.0, vertex_noise=1.0, threads=bad)
    with pytest.raises(TypeError, match="threads"):
        topo_slam.TopoSlam(2, 0.0, edge_noise=1.0, vertex_noise=1.0, threads=1.5)
    assert topo_slam.TopoSlam(2, 0.0, edge_noise=1.0, vertex_noise=1.0).threads is None
