"""The one step loop, and the recording runner of the experiments.

- :func:`track` feeds a sequence of steps to a ``TopoSlam``: a progress bar, the engine's
  time, a callback after each step, and the exceptions that end tracking early turned
  into a result. Every command and experiment that tracks uses it.
- :func:`run_tracker` drives a tracker through a simulated walk and records, per step,
  the leaves, the children removed by each test, the rank and posterior of the true
  hypothesis, whether the most probable leaf is the truth, and the engine time. The
  truth is followed independently of the engine (``simulation.TruthTracker``: its key
  rebuilt step by step from the world and the walk, its squared Mahalanobis distances
  from its own running means). When the truth disappears, the test that removed it is
  named: ``"gate"`` if one of its distances exceeded the gate (the gate is the only test
  that looks at them), else ``"posterior"`` (the degree and planarity tests never remove
  the truth), and the step's removal counts are checked to agree.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import sys
import time
import warnings
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

import topo_slam
from topo_slam.io.records import COLUMNS, Record, typed_columns
from topo_slam.options import TrackerOptions
from topo_slam.simulation.odometry import geometry_inputs
from topo_slam.simulation.truth import TruthTracker
from topo_slam.simulation.walk import Walk
from topo_slam.simulation.world import World

__all__ = ["Tracked", "find_truth", "progress_bar", "run_tracker", "track"]


def _isatty() -> bool:
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):
        return False


def progress_bar(total: int, desc: str, progress: bool, unit: str = "step"):
    """A tqdm bar on stderr, shown only with ``progress`` and a terminal there."""
    from tqdm import tqdm

    return tqdm(
        total=total,
        desc=desc,
        unit=unit,
        file=sys.stderr,
        disable=not (progress and _isatty()),
        leave=False,
    )


@dataclass
class Tracked:
    """What :func:`track` did: ``done`` steps completed, the exception that stopped it
    early (or None), and the engine's time in seconds."""

    done: int
    stopped: BaseException | None
    engine_time: float


def track(
    slam,
    steps: Iterable,
    *,
    total: int,
    observe: Callable[..., bool | None] | None = None,
    before: Callable[[int], None] | None = None,
    stop_on: tuple[type[BaseException], ...] = (topo_slam.TrackingLost,),
    quiet_limit: bool = False,
    progress: bool = False,
    desc: str = "tracking",
    geometry: list[dict] | None = None,
) -> Tracked:
    """Feed ``steps`` (``(u, degree, z_e, z_v)`` each) to ``slam.step``, one at a time,
    with the keywords ``geometry[k - 1]`` at step ``k`` (odometry and junction angles:
    ``simulation.odometry.geometry_inputs``) when given.

    ``before(k)`` runs before step ``k`` (from 1); ``observe(k, report, seconds, write)``
    after it, where ``write(text)`` prints a line to stdout past the progress bar; a true
    result stops the loop. An exception of ``stop_on`` from a step stops it too (the
    tracker is left at its previous step) and is returned, not raised. ``quiet_limit``
    silences the ``max_hypotheses`` cut's warning, which keep_best gives at every cutting
    step (the caller reports a total instead).
    """
    done, stopped, engine = 0, None, 0.0
    bar = progress_bar(total, desc, progress)

    def write(text: str) -> None:
        bar.write(text, file=sys.stdout)

    quiet = warnings.catch_warnings() if quiet_limit else contextlib.nullcontext()
    try:
        with quiet:
            if quiet_limit:
                warnings.filterwarnings(
                    "ignore", message="max_hypotheses cut", category=RuntimeWarning
                )
            for k, (u, degree, z_e, z_v) in enumerate(steps, start=1):
                if before is not None:
                    before(k)
                sensed = geometry[k - 1] if geometry is not None else {}
                t0 = time.perf_counter()
                try:
                    report = slam.step(u, degree, z_e, z_v, **sensed)
                except stop_on as exc:
                    engine += time.perf_counter() - t0
                    stopped = exc
                    break
                dt = time.perf_counter() - t0
                engine += dt
                done = k
                bar.set_postfix(leaves=report.leaves, refresh=False)
                bar.update()
                if observe is not None and observe(k, report, dt, write):
                    break
    finally:
        bar.close()
    return Tracked(done, stopped, engine)


_TRUTH_TOP = 32  # leaves looked at first (the truth is usually near the top)
_TRUTH_GROWTH = 8  # then 8 times as many, and so on


def find_truth(slam, key):
    """``(rank, hypothesis, best)``: the rank of the leaf with ``key`` (1 = most probable,
    0 if none has it), that leaf (or None) and the most probable leaf.

    Materialises the first ``_TRUTH_TOP`` leaves, then ``_TRUTH_GROWTH`` times as many,
    until the truth or the last leaf is found (``hypotheses(top=n)`` is the first ``n`` of
    ``hypotheses()``, so the rank is the same), so a truth near the top costs little
    however many leaves there are."""
    n = len(slam)
    best = None
    start, top = 0, _TRUTH_TOP
    while True:
        leaves = slam.hypotheses(top=top if top < n else None)
        if best is None:
            best = leaves[0]
        for rank in range(start, len(leaves)):
            if leaves[rank].key() == key:
                return rank + 1, leaves[rank], best
        if len(leaves) >= n:
            return 0, None, best
        start, top = len(leaves), top * _TRUTH_GROWTH


def _row(k, report, rank, th, best, truth: TruthTracker, dt: float) -> dict:
    """The record's columns (``COLUMNS``) after step ``k``."""
    return {
        "step": k,
        "leaves": report.leaves,
        "created": report.created,
        "pruned_degree": report.pruned_degree,
        "pruned_gate": report.pruned_gate,
        "pruned_planarity": report.pruned_planarity,
        "pruned_posterior": report.pruned_posterior,
        "truth_rank": rank,
        "truth_posterior": th.posterior if th is not None else 0.0,
        "truth_log_posterior": th.log_posterior if th is not None else math.nan,
        "best_is_truth": rank == 1,
        "best_posterior": best.posterior,
        "best_vertices": best.num_vertices,
        "truth_vertices": truth.num_vertices,
        "truth_d2_edge": truth.d2_edge,
        "truth_d2_vertex": truth.d2_vertex,
        "truth_d2_odometry": truth.d2_odometry,
        "truth_d2_junction": truth.d2_junction,
        "time": dt,
    }


def run_tracker(
    world: World,
    walk: Walk,
    *,
    edge_noise,
    vertex_noise,
    options: TrackerOptions | dict | None = None,
    steps: int | None = None,
    track_truth: bool | str = True,
    progress: bool = False,
    desc: str = "tracking",
    meta: dict | None = None,
    max_leaves: int | None = None,
):
    """Run a tracker through ``walk`` (the first ``steps`` steps) and record every step.

    Returns ``(record, slam)``; ``slam`` is left at the last completed step (the step
    before a ``TrackingLost``). With ``track_truth=False`` the truth's rank and posterior
    are only computed at the end (faster with very many leaves; the per-step truth
    columns are then 0/NaN and the loss step and test are not known); with
    ``track_truth="until_lost"`` they are computed until the truth is first lost (its
    step and test are known) and at the end, and are 0/NaN in between (an option such as
    revival may bring the truth back: the end says so). With ``max_leaves``, the run
    stops after the first step that leaves more (``meta["aborted_step"]``); the outcome
    is then that step's. ``options`` may be a dict of ``TopoSlam`` keywords.

    ``meta`` also counts the steps at which ``max_hypotheses`` cut leaves
    (``limit_steps``), the leaves cut (``pruned_limit``), revivals and replayed steps.
    """
    if options is None:
        options = TrackerOptions()
    elif isinstance(options, dict):
        options = TrackerOptions.from_kwargs(options)
    if track_truth not in (True, False, "until_lost"):
        raise ValueError("track_truth must be True, False or 'until_lost'")
    n_steps = len(walk) if steps is None else min(int(steps), len(walk))
    initial, sensed = geometry_inputs(walk, options.kwargs())
    slam = topo_slam.TopoSlam(
        walk.initial_degree,
        walk.initial_vertex_measurement,
        edge_noise=edge_noise,
        vertex_noise=vertex_noise,
        **options.kwargs(),
        **initial,
    )
    truth = TruthTracker(
        world,
        walk,
        edge_noise,
        vertex_noise,
        odometry_drift=options.get("odometry_drift"),
        junction_sd=options.get("junction_sd"),
        heading=options.get("heading", False),
    )
    cols: dict[str, list] = {k: [] for k in COLUMNS}
    state: dict[str, Any] = {"present": True, "lost_step": None, "lost_by": None, "aborted": None}
    totals = {"limit_steps": 0, "pruned_limit": 0, "revivals": 0, "replayed": 0}
    truth_ll = [0.0]  # the truth's log-likelihood at the last step it was seen (0 at the root)
    wall0 = time.perf_counter()

    def observe(k, report, dt, _write):
        cut = report.pruned_limit
        totals["limit_steps"] += cut > 0
        totals["pruned_limit"] += cut
        totals["revivals"] += report.revivals
        totals["replayed"] += report.replayed
        abort = max_leaves is not None and report.leaves > max_leaves
        look = track_truth is True or (track_truth == "until_lost" and state["present"])
        if look or abort or k == n_steps:
            rank, th, best = find_truth(slam, truth.key())
        else:
            rank, th, best = 0, None, slam.best()
        if track_truth and state["present"] and rank == 0:
            state["present"] = False
            state["lost_step"] = k
            state["lost_by"] = _blame(truth, options, report, slam=slam, truth_ll=truth_ll[0], k=k)
        if th is not None:
            truth_ll[0] = th.log_likelihood
        row = _row(k, report, rank, th, best, truth, dt)
        for name, v in row.items():
            cols[name].append(v)
        if abort:
            state["aborted"] = k
        return abort

    tracked = track(
        slam,
        itertools.islice(walk.steps(), n_steps),
        total=n_steps,
        observe=observe,
        before=lambda _k: truth.advance(),
        progress=progress,
        desc=desc,
        geometry=sensed,
    )
    tracking_lost = None
    if tracked.stopped is not None:
        tracking_lost = tracked.done + 1
        if state["present"] and track_truth:
            state["lost_step"] = tracking_lost
            state["lost_by"] = _blame(truth, options, None)
    columns = typed_columns(cols)
    done = len(columns["step"])
    final_rank = int(columns["truth_rank"][-1]) if done else 1
    out = dict(meta or {})
    out.update(
        {
            "options": options.kwargs(),
            "edge_noise": np.asarray(edge_noise, dtype=float).tolist(),
            "vertex_noise": np.asarray(vertex_noise, dtype=float).tolist(),
            "steps": n_steps,
            "steps_done": done,
            "track_truth": track_truth,
            "peak_leaves": int(columns["leaves"].max()) if done else 1,
            "final_leaves": int(columns["leaves"][-1]) if done else 1,
            "best_is_truth": bool(tracking_lost is None and final_rank == 1),
            "truth_survived": bool(tracking_lost is None and final_rank > 0),
            "truth_rank_final": final_rank if tracking_lost is None else 0,
            "truth_posterior_final": float(columns["truth_posterior"][-1])
            if done and tracking_lost is None
            else 0.0,
            "truth_lost_step": state["lost_step"],
            "truth_lost_by": state["lost_by"],
            "tracking_lost_step": tracking_lost,
            "aborted_step": state["aborted"],
            **totals,
            "engine_time": tracked.engine_time,
            "wall_time": time.perf_counter() - wall0,
            "true_map_vertices": truth.num_vertices,
        }
    )
    return Record(columns, out), slam


def _truth_d2s(truth: TruthTracker) -> tuple[float, ...]:
    """The truth's distances the gate saw this step (NaN: nothing revisited)."""
    return (
        truth.d2_edge,
        truth.d2_vertex,
        truth.d2_odometry,
        truth.d2_junction,
        truth.d2_heading,
    )


def _blame(
    truth: TruthTracker, options: TrackerOptions, report, *, slam=None, truth_ll=None, k=None
) -> str:
    """Which test removed the truth this step (see the module docstring): ``"gate"``,
    ``"posterior"``, ``"mass"`` (bounded-mass pruning), ``"limit"`` (cut by
    ``max_hypotheses``), ``"posterior|limit"`` (one of the two; see
    :func:`_posterior_or_limit`), another ``|``-joined set of the tests that removed
    leaves this step, or ``"unknown"``."""
    d2 = [x for x in _truth_d2s(truth) if not math.isnan(x)]
    tau = options.posterior_threshold
    gate = options.gate
    if gate is not None and options.get("outlier_rate", 0.0) > 0:
        gate *= options.get("outlier_scale", 10.0) ** 2  # docs/model.md 8.12
    # A step that revived a dropped branch reports the counts of its last pass; its first
    # pass, the one that lost the truth, left no leaf: every child failed tests 1-3 or
    # the posterior test removed them all.
    revived = report is not None and report.revivals > 0
    if gate is not None and d2 and max(d2) > gate:
        if report is not None and report.pruned_gate == 0 and not revived:
            return "unknown"
        return "gate"
    if report is None or revived:  # the posterior test removed every leaf
        return "posterior" if tau > 0 else "unknown"
    post = report.pruned_posterior if tau > 0 else 0
    removed = [
        name
        for name, n in (
            ("posterior", post),
            ("mass", report.pruned_mass),
            ("limit", report.pruned_limit),
        )
        if n > 0
    ]
    if not removed:
        return "unknown"
    if removed == ["posterior", "limit"]:
        return _posterior_or_limit(truth, options, report, slam, truth_ll, k)
    return "|".join(removed)


def _posterior_or_limit(truth, options, report, slam, truth_ll, k) -> str:
    """Tell the posterior test from the ``max_hypotheses`` cut when a step did both.

    The posterior test drops children with ``log p < log tau``, ``p`` normalised over
    every child that passed tests 1-3 (``log Z``); the cut then drops the least probable
    of the rest. With the paper's likelihood the truth's score ``s = log L - N log k`` is
    known (its last log-likelihood plus ``-d^2/2`` per revisited element), and so are the
    survivors' scores ``s_i``. ``log Z >= LSE(s_i, s)`` bounds ``log p`` from above: below
    ``log tau`` means the posterior test. Every cut leaf had ``p`` at most the smallest
    survivor's and every child under the threshold less than ``tau``, so
    ``log Z <= log(sum e^s_i + C e^min s_i) - log(1 - P tau)`` bounds ``log p`` from
    below: at least ``log tau`` means the cut. Otherwise (or with another likelihood)
    ``"posterior|limit"``.
    """
    if slam is None or truth_ll is None or k is None:
        return "posterior|limit"
    if options.get("likelihood", "paper") != "paper":
        return "posterior|limit"
    # Only the BIC prior's score is rebuilt here: not the other priors (docs/model.md
    # 8.7), the layout term of a new place (8.10) or the outlier mixture (8.12).
    if (
        options.get("prior", "bic") != "bic"
        or options.get("layout_radius") is not None
        or options.get("outlier_rate", 0.0) > 0
    ):
        return "posterior|limit"
    ll = truth_ll
    for d2 in _truth_d2s(truth):
        if not math.isnan(d2):
            ll -= 0.5 * d2
    lk = math.log(k)
    s_t = ll - truth.num_vertices * lk
    s = np.array([h.log_likelihood - h.num_vertices * lk for h in slam.hypotheses()])
    ln_tau = math.log(options.posterior_threshold)
    top = float(s.max())
    lse = top + math.log(float(np.exp(s - top).sum()))
    if s_t - np.logaddexp(lse, s_t) < ln_tau:
        return "posterior"
    p_tau = report.pruned_posterior * options.posterior_threshold
    if p_tau < 1.0:
        z_max = np.logaddexp(lse, math.log(report.pruned_limit) + float(s.min()))
        if s_t - (z_max - math.log1p(-p_tau)) >= ln_tau:
            return "limit"
    return "posterior|limit"
