"""Track a measurement log with ground truth and follow the true map step by step."""

from __future__ import annotations

import time
import warnings

import topo_slam
from topo_slam.experiments.runner import progress_bar
from topo_slam.logs import MeasurementLog, true_hypothesis
from topo_slam.simulation.odometry import geometry_inputs

__all__ = ["PAPER_OPTIONS", "track_truth"]

# The paper's settings (MODEL.md defaults); the noise comes from the log.
PAPER_OPTIONS = {"gate": 16.0, "posterior_threshold": 1e-6}


def track_truth(log: MeasurementLog, *, progress: bool = False, **options) -> dict:
    """Run ``topo_slam.TopoSlam(**options)`` over ``log`` (noise defaults: the log's
    ``meta.edge_noise`` / ``meta.vertex_noise``) and check after every step whether the true
    hypothesis (``logs.true_hypothesis``) is among the leaves, until it is lost (without
    revival it cannot come back; with it, every step is checked).

    Returns ``steps`` (completed), ``log_steps``, ``stopped`` (why tracking stopped, or
    None), ``survived`` (the truth is a leaf after the last completed step), ``lost_at``
    (first step without it, or None), ``rank`` (its place among the final leaves, 1 = most
    probable, None if absent), ``is_true`` (rank 1), ``peak_leaves``, ``final_leaves``,
    ``pruned_limit`` (leaves cut by ``max_hypotheses`` in all), ``seconds`` (tracking
    and checking). With ``odometry_drift`` or ``junction_sd`` among the options the log's
    odometry or junction angles go to the tracker (docs/model.md 8.10, 8.11); a
    ValueError names the field the log lacks.
    """
    if not log.has_truth:
        raise ValueError("track_truth needs a log with ground truth")
    opts = dict(options)
    opts.setdefault("edge_noise", log.meta.get("edge_noise", 0.01))
    opts.setdefault("vertex_noise", log.meta.get("vertex_noise", 0.01))
    revival = opts.get("revival") is not None
    initial, sensed = geometry_inputs(log, opts)
    t0 = time.perf_counter()
    slam = topo_slam.TopoSlam(log.initial_degree, log.initial_vertex_measurement, **opts, **initial)
    peak = len(slam)
    lost_at = None
    stopped = None
    rank: int | None = 1
    cut = 0
    bar = progress_bar(len(log), "tracking", progress)
    for k, (u, degree, z_e, z_v) in enumerate(log.steps(), start=1):
        try:
            with warnings.catch_warnings():
                # keep_best warns at every cutting step; the total is in the result.
                warnings.filterwarnings("ignore", "max_hypotheses cut", RuntimeWarning)
                kw = sensed[k - 1] if sensed is not None else {}
                cut += slam.step(u, degree, z_e, z_v, **kw).pruned_limit
        except (topo_slam.TrackingLost, topo_slam.HypothesisLimitExceeded) as exc:
            stopped = f"step {k}: {type(exc).__name__}: {exc}"
            break
        bar.update()
        peak = max(peak, len(slam))
        if lost_at is None or revival:
            rank = _rank(slam, true_hypothesis(log, k).key())
            if rank is None and lost_at is None:
                lost_at = k
    bar.close()
    if lost_at is not None and not revival:
        rank = None
    return {
        "steps": slam.k,
        "log_steps": len(log),
        "stopped": stopped,
        "survived": rank is not None,
        "lost_at": lost_at,
        "rank": rank,
        "is_true": rank == 1,
        "peak_leaves": peak,
        "final_leaves": len(slam),
        "pruned_limit": cut,
        "seconds": time.perf_counter() - t0,
    }


def _rank(slam, key) -> int | None:
    if slam.best().key() == key:
        return 1
    for r, h in enumerate(slam.hypotheses(), start=1):
        if h.key() == key:
            return r
    return None
