"""Experiments: a recording runner, the paper's two experiments, and parallel sweeps.

- :func:`run_tracker` drives a ``TopoSlam`` through a simulated walk and records, per
  step, the leaves, the children removed by each test, the rank and posterior of the
  true hypothesis, whether the most probable leaf is the truth, and the engine time. The
  truth is followed independently of the engine: its key is rebuilt step by step from
  the world and the walk (MODEL.md section 6), and its squared Mahalanobis distances from
  its own running means. When the truth disappears, the test that removed it is named:
  ``"gate"`` if one of its distances exceeded the gate (the gate is the only test that
  looks at them), else ``"posterior"`` (the degree and planarity tests never remove the
  truth), and the step's removal counts are checked to agree.
- :class:`Record` holds the per-step columns and a metadata dict; it saves to JSON or NPZ
  and loads back; ``Record.to_frame()`` gives a pandas DataFrame.
- :func:`run_paper_experiment` runs Experiment 1 (100 random traversals of an office
  floor the size of the paper's Fig. 1) or Experiment 2 (500 traversals of an enlarged,
  heavily aliased floor as in Fig. 5), with measurements replayed from a recorded
  library as in the paper's section VI.
- :func:`sweep` runs a list of :class:`RunSpec` (seeds x noise levels x world sizes x
  tracker options, built by :func:`sweep_specs`) on any ``concurrent.futures.Executor``
  (a process pool by default; ``distributed.Client(...).get_executor()`` runs them on a
  Dask cluster unchanged) and :func:`sweep_table` summarises them.
- :func:`evidence_sweep` compares tracker configurations (``EVIDENCE_CONFIGS``: the
  paper's tests, lower thresholds, revival, the predictive likelihood; each bounded by
  ``max_hypotheses``) on GVG-like worlds with two vertex features (``EVIDENCE_CASES``),
  leaving out configurations the installed engine refuses; :func:`evidence_table` and
  :func:`format_evidence_table` summarise it (``benches/evidence.py``,
  ``docs/evidence.md``).
- :func:`add_cli` adds ``topo-slam experiment {1,2}`` and ``topo-slam sweep``.

Measurement defaults (the paper does not give its noise): distance travelled along an
edge has sd 0.15 m (odometry over 1-25 m corridors), the range measured at a vertex
0.05 m (sonar); the library holds 10 recorded trials per element; the tracker is given
the library's pooled within-element variances, as one would estimate them from the
recorded data.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import warnings
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field, replace
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

import topo_slam
from topo_slam import argtypes, worlds
from topo_slam.argtypes import positive_float
from topo_slam.simulation import Walk, World

__all__ = [
    "EDGE_SD",
    "EVIDENCE_CASES",
    "EVIDENCE_CONFIGS",
    "EVIDENCE_LIMIT",
    "EVIDENCE_SD",
    "EXPERIMENTS",
    "VERTEX_SD",
    "EvidenceCase",
    "EvidenceSpec",
    "Record",
    "RunSpec",
    "TrackerOptions",
    "TruthTracker",
    "add_cli",
    "engine_refuses",
    "evidence_options",
    "evidence_specs",
    "evidence_sweep",
    "evidence_table",
    "evidence_walk",
    "evidence_world",
    "experiment_world",
    "format_evidence_table",
    "load_record",
    "run_experiment",
    "run_evidence",
    "run_paper_experiment",
    "run_spec",
    "run_sweep",
    "run_tracker",
    "spec_setup",
    "sweep",
    "sweep_specs",
    "sweep_table",
    "verify_loss",
]

EDGE_SD = 0.15  # m, distance travelled along an edge
VERTEX_SD = 0.05  # m, range measured at a vertex
TRIALS = 10  # recorded measurements per element

# The record's columns, in order, with the type of their values.
_COLUMN_TYPES = {
    "step": int,
    "leaves": int,
    "created": int,
    "pruned_degree": int,
    "pruned_gate": int,
    "pruned_planarity": int,
    "pruned_posterior": int,
    "truth_rank": int,
    "truth_posterior": float,
    "truth_log_posterior": float,
    "best_is_truth": bool,
    "best_posterior": float,
    "best_vertices": int,
    "truth_vertices": int,
    "truth_d2_edge": float,
    "truth_d2_vertex": float,
    "time": float,
}
COLUMNS = tuple(_COLUMN_TYPES)
_INT_COLUMNS = {c for c, t in _COLUMN_TYPES.items() if t is int}
_BOOL_COLUMNS = {c for c, t in _COLUMN_TYPES.items() if t is bool}


def _isatty() -> bool:
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):
        return False


def _bar(total, desc, progress, **kw):
    from tqdm import tqdm

    return tqdm(
        total=total,
        desc=desc,
        unit=kw.pop("unit", "step"),
        file=sys.stderr,
        disable=not (progress and _isatty()),
        leave=False,
        **kw,
    )


# --------------------------------------------------------------------------------------
# Tracker options
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TrackerOptions:
    """``TopoSlam`` options (defaults: the paper's).

    ``extra`` holds further ``TopoSlam`` keywords as ``(name, value)`` pairs, passed
    through unchecked (``max_hypotheses``, ``on_limit``, and options a newer engine may
    have, e.g. ``revival`` or ``likelihood``); :meth:`from_kwargs` builds it from a dict.
    """

    gate: float | None = 16.0
    posterior_threshold: float = 1e-6
    degree_test: bool = True
    allow_self_loops: bool = False
    planarity: bool = True
    extra: tuple[tuple[str, Any], ...] = ()

    @classmethod
    def from_kwargs(cls, kwargs: dict) -> TrackerOptions:
        """Named fields from ``kwargs``, every other keyword into ``extra`` (sorted)."""
        names = {f for f in cls.__dataclass_fields__ if f != "extra"}
        known = {k: v for k, v in kwargs.items() if k in names}
        extra = tuple(sorted((k, v) for k, v in kwargs.items() if k not in names))
        return cls(**known, extra=extra)

    def kwargs(self) -> dict:
        out = {k: getattr(self, k) for k in self.__dataclass_fields__ if k != "extra"}
        out.update(dict(self.extra))
        return out

    def get(self, name: str, default=None):
        """The value of a field or of an ``extra`` keyword."""
        if name in self.__dataclass_fields__ and name != "extra":
            return getattr(self, name)
        return dict(self.extra).get(name, default)

    def label(self) -> str:
        gate = "none" if self.gate is None else f"{self.gate:g}"
        s = f"gate={gate} tau={self.posterior_threshold:g}"
        if not self.planarity:
            s += " no-planarity"
        if not self.degree_test:
            s += " no-degree"
        if self.allow_self_loops:
            s += " self-loops"
        for k, v in self.extra:
            s += f" {k}={v}"
        return s


def _noise_matrix(noise, dim: int) -> np.ndarray:
    arr = np.asarray(noise, dtype=np.float64)
    if arr.ndim == 0:
        return np.eye(dim) * float(arr)
    if arr.ndim == 1:
        return np.diag(arr)
    return arr


# --------------------------------------------------------------------------------------
# Following the truth, independently of the engine
# --------------------------------------------------------------------------------------


class TruthTracker:
    """The true hypothesis of a walk, built step by step (MODEL.md section 6).

    ``key`` after each :meth:`advance` equals ``simulation.true_hypothesis(world, walk,
    k).key()``: the path actually driven, wrong turns (``walk.slips``) included;
    ``d2_edge``/``d2_vertex`` are the squared Mahalanobis distances the
    gate sees for the truth at that step (NaN for a new element), from the truth's own
    running means, with ``C = (1 + 1/M) R``.
    """

    def __init__(self, world: World, walk: Walk, edge_noise, vertex_noise):
        self.world, self.walk = world, walk
        d_e = walk.edge_measurements.shape[1]
        d_v = walk.initial_vertex_measurement.shape[0]
        self.r_e_inv = np.linalg.inv(_noise_matrix(edge_noise, d_e))
        self.r_v_inv = np.linalg.inv(_noise_matrix(vertex_noise, d_v))
        v0, a0 = int(walk.true_vertices[0]), int(walk.true_slots[0])
        self.hyp_of = {v0: 0}
        self.offset = [a0]
        self.slots: list[list] = [[None] * world.degree(v0)]
        self.e_sum: dict[int, np.ndarray] = {}
        self.e_n: dict[int, int] = {}
        self.v_sum = {v0: np.array(walk.initial_vertex_measurement, dtype=np.float64)}
        self.v_n = {v0: 1}
        self.k = 0
        self.state = (0, 0)
        self.d2_edge = math.nan
        self.d2_vertex = math.nan
        self._key = None

    @property
    def num_vertices(self) -> int:
        return len(self.slots)

    def key(self):
        if self._key is None:
            self._key = (tuple(tuple(r) for r in self.slots), *self.state)
        return self._key

    @staticmethod
    def _d2(z, total, n, r_inv):
        if n == 0:
            return math.nan
        diff = z - total / n
        return float(diff @ r_inv @ diff) / (1.0 + 1.0 / n)

    def advance(self):
        """Take step ``k + 1`` of the walk."""
        i = self.k
        w_, tv, ts = self.world, self.walk.true_vertices, self.walk.true_slots
        v, a = int(tv[i]), int(ts[i])
        w, t = int(tv[i + 1]), int(ts[i + 1])
        slips = getattr(self.walk, "slips", None)
        slip = 0 if slips is None else int(slips[i])  # the wrong turn taken, if any
        beta = (a + int(self.walk.us[i]) + slip) % w_.degree(v)
        ze = np.asarray(self.walk.edge_measurements[i], dtype=np.float64)
        zv = np.asarray(self.walk.vertex_measurements[i], dtype=np.float64)
        e = w_.edge_id(v, beta)
        self.d2_edge = self._d2(ze, self.e_sum.get(e, 0.0), self.e_n.get(e, 0), self.r_e_inv)
        self.d2_vertex = self._d2(zv, self.v_sum.get(w, 0.0), self.v_n.get(w, 0), self.r_v_inv)
        self.e_sum[e] = self.e_sum.get(e, 0.0) + ze
        self.e_n[e] = self.e_n.get(e, 0) + 1
        self.v_sum[w] = self.v_sum.get(w, 0.0) + zv
        self.v_n[w] = self.v_n.get(w, 0) + 1
        x = self.hyp_of[v]
        hb = (beta - self.offset[x]) % w_.degree(v)
        if w not in self.hyp_of:
            self.hyp_of[w] = len(self.slots)
            self.offset.append(t)
            self.slots.append([None] * w_.degree(w))
        y = self.hyp_of[w]
        ht = (t - self.offset[y]) % w_.degree(w)
        if self.slots[x][hb] is None:
            self.slots[x][hb] = (y, ht)
            self.slots[y][ht] = (x, hb)
        self.state = (y, ht)
        self.k += 1
        self._key = None


# --------------------------------------------------------------------------------------
# Records
# --------------------------------------------------------------------------------------


def _json_default(o):
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return _clean_float(float(o))
    if isinstance(o, np.ndarray):
        return [_json_default(v) for v in o.tolist()] if o.dtype.kind == "f" else o.tolist()
    if isinstance(o, (set, tuple)):
        return list(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _clean_float(v: float):
    return v if math.isfinite(v) else None


def _clean(obj):
    """Replace non-finite floats by None, recursively (strict JSON)."""
    if isinstance(obj, float):
        return _clean_float(obj)
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, (np.floating,)):
        return _clean_float(float(obj))
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


@dataclass
class Record:
    """Per-step columns (``COLUMNS``, one entry per completed step) and metadata.

    ``truth_rank`` is 1 for the most probable leaf and 0 when the truth is not a leaf;
    ``truth_posterior`` is 0 and ``truth_log_posterior`` NaN then; ``truth_d2_*`` are NaN
    for a new element. ``time`` is the engine's time for the step (seconds). ``meta``
    holds the set-up and the outcome (``summary()``).
    """

    columns: dict[str, np.ndarray]
    meta: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.columns["step"])

    def to_frame(self):
        """The columns as a ``pandas.DataFrame`` (pandas imported here)."""
        import pandas as pd

        return pd.DataFrame({k: self.columns[k] for k in COLUMNS})

    def summary(self) -> dict:
        """The outcome: one flat dict, as a sweep's row."""
        keys = (
            "steps",
            "steps_done",
            "peak_leaves",
            "final_leaves",
            "best_is_truth",
            "truth_survived",
            "truth_rank_final",
            "truth_posterior_final",
            "truth_lost_step",
            "truth_lost_by",
            "tracking_lost_step",
            "aborted_step",
            "limit_steps",
            "pruned_limit",
            "revivals",
            "replayed",
            "engine_time",
            "wall_time",
        )
        return {k: self.meta.get(k) for k in keys}

    # --- files ------------------------------------------------------------------------

    def save(self, path) -> Path:
        """Write to ``path``: ``.json`` (``{"meta": ..., "columns": {...}}``, strict JSON,
        NaN as null) or ``.npz`` (one array per column plus ``meta`` as a JSON string).

        Either loads into pandas: ``pd.DataFrame(json.load(f)["columns"])`` or
        ``pd.DataFrame({k: z[k] for k in z.files if k != "meta"})``; or use
        :func:`load_record` and ``to_frame()``.
        """
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.suffix == ".npz":
            arrays: dict[str, Any] = dict(self.columns)
            arrays["meta"] = np.array(json.dumps(_clean(self.meta)))
            np.savez_compressed(path, **arrays)
        elif path.suffix == ".json":
            doc = {"meta": _clean(self.meta), "columns": _clean(self.columns)}
            path.write_text(json.dumps(doc, allow_nan=False, default=_json_default))
        else:
            raise ValueError(f"unknown record format {path.suffix!r}; use .json or .npz")
        return path

    @classmethod
    def load(cls, path) -> Record:
        path = Path(path)
        if path.suffix == ".npz":
            with np.load(path) as z:
                meta = json.loads(str(z["meta"]))
                cols = {k: np.asarray(z[k]) for k in z.files if k != "meta"}
        elif path.suffix == ".json":
            doc = json.loads(path.read_text())
            meta, raw = doc["meta"], doc["columns"]
            cols = {}
            for k, v in raw.items():
                if k in _INT_COLUMNS:
                    cols[k] = np.asarray(v, dtype=np.int64)
                elif k in _BOOL_COLUMNS:
                    cols[k] = np.asarray(v, dtype=bool)
                else:
                    cols[k] = np.asarray([math.nan if x is None else x for x in v], dtype=float)
        else:
            raise ValueError(f"unknown record format {path.suffix!r}; use .json or .npz")
        return cls(_typed_columns(cols), meta)


def _typed_columns(cols: dict) -> dict[str, np.ndarray]:
    out = {}
    for k in COLUMNS:
        v = np.asarray(cols.get(k, []))
        if k in _INT_COLUMNS:
            out[k] = v.astype(np.int64)
        elif k in _BOOL_COLUMNS:
            out[k] = v.astype(bool)
        else:
            out[k] = v.astype(np.float64)
    return out


def load_record(path) -> Record:
    """Load a record saved by ``Record.save`` (JSON or NPZ)."""
    return Record.load(path)


# --------------------------------------------------------------------------------------
# The runner
# --------------------------------------------------------------------------------------


_TRUTH_TOP = 32  # leaves looked at first (the truth is usually near the top)
_TRUTH_GROWTH = 8  # then 8 times as many, and so on


def _find_truth(slam, key):
    """``(rank, hypothesis)`` of the leaf with ``key`` (rank 1 = most probable) or
    ``(0, None)``; also the most probable leaf. Materialises the first ``_TRUTH_TOP``
    leaves, then ``_TRUTH_GROWTH`` times as many, until the truth or the last leaf is
    found (``hypotheses(top=n)`` is the first ``n`` of ``hypotheses()``, so the rank is
    the same), so a truth near the top costs little however many leaves there are."""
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
    (``limit_steps``), the leaves cut (``pruned_limit``) and, where the engine reports
    them, revivals and replayed steps (``revivals``, ``replayed``).
    """
    if options is None:
        options = TrackerOptions()
    elif isinstance(options, dict):
        options = TrackerOptions.from_kwargs(options)
    if track_truth not in (True, False, "until_lost"):
        raise ValueError("track_truth must be True, False or 'until_lost'")
    n_steps = len(walk) if steps is None else min(int(steps), len(walk))
    slam = topo_slam.TopoSlam(
        walk.initial_degree,
        walk.initial_vertex_measurement,
        edge_noise=edge_noise,
        vertex_noise=vertex_noise,
        **options.kwargs(),
    )
    truth = TruthTracker(world, walk, edge_noise, vertex_noise)
    cols: dict[str, list] = {k: [] for k in COLUMNS}
    lost_step = lost_by = tracking_lost = aborted = None
    present = True
    truth_ll = 0.0  # the truth's log-likelihood at the last step it was seen (0 at the root)
    limit_steps = pruned_limit = revivals = replayed = 0
    engine_time = 0.0
    wall0 = time.perf_counter()
    bar = _bar(n_steps, desc, progress)
    try:
        for i in range(n_steps):
            u, degree = int(walk.us[i]), int(walk.degrees[i])
            z_e, z_v = walk.edge_measurements[i], walk.vertex_measurements[i]
            truth.advance()
            t0 = time.perf_counter()
            try:
                report = slam.step(u, degree, z_e, z_v)
            except topo_slam.TrackingLost:
                engine_time += time.perf_counter() - t0
                tracking_lost = i + 1
                if present and track_truth:
                    lost_step = i + 1
                    lost_by = _blame(truth, options, None)
                break
            dt = time.perf_counter() - t0
            engine_time += dt
            cut = int(getattr(report, "pruned_limit", 0))
            limit_steps += cut > 0
            pruned_limit += cut
            revivals += int(getattr(report, "revivals", 0))
            replayed += int(getattr(report, "replayed", 0))
            abort = max_leaves is not None and report.leaves > max_leaves
            look = track_truth is True or (track_truth == "until_lost" and present)
            if look or abort or i + 1 == n_steps:
                rank, th, best = _find_truth(slam, truth.key())
            else:
                rank, th, best = 0, None, slam.best()
            if track_truth and present and rank == 0:
                present = False
                lost_step = i + 1
                lost_by = _blame(truth, options, report, slam=slam, truth_ll=truth_ll, k=i + 1)
            if th is not None:
                truth_ll = th.log_likelihood
            row = {
                "step": i + 1,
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
                "time": dt,
            }
            for k, v in row.items():
                cols[k].append(v)
            bar.set_postfix(leaves=report.leaves, refresh=False)
            bar.update()
            if abort:
                aborted = i + 1
                break
    finally:
        bar.close()
    columns = _typed_columns(cols)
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
            "truth_lost_step": lost_step,
            "truth_lost_by": lost_by,
            "tracking_lost_step": tracking_lost,
            "aborted_step": aborted,
            "limit_steps": limit_steps,
            "pruned_limit": pruned_limit,
            "revivals": revivals,
            "replayed": replayed,
            "engine_time": engine_time,
            "wall_time": time.perf_counter() - wall0,
            "true_map_vertices": truth.num_vertices,
        }
    )
    return Record(columns, out), slam


def _blame(
    truth: TruthTracker, options: TrackerOptions, report, *, slam=None, truth_ll=None, k=None
) -> str:
    """Which test removed the truth this step (see the module docstring): ``"gate"``,
    ``"posterior"``, ``"limit"`` (cut by ``max_hypotheses``), ``"posterior|limit"``
    (one of the two; see :func:`_posterior_or_limit`) or ``"unknown"``."""
    d2 = [x for x in (truth.d2_edge, truth.d2_vertex) if not math.isnan(x)]
    tau = options.posterior_threshold
    # A step that revived a dropped branch reports the counts of its last pass; its first
    # pass, the one that lost the truth, left no leaf: every child failed tests 1-3 or
    # the posterior test removed them all.
    revived = report is not None and int(getattr(report, "revivals", 0)) > 0
    if options.gate is not None and d2 and max(d2) > options.gate:
        if report is not None and report.pruned_gate == 0 and not revived:
            return "unknown"
        return "gate"
    if report is None or revived:  # the posterior test removed every leaf
        return "posterior" if tau > 0 else "unknown"
    post = report.pruned_posterior if tau > 0 else 0
    cut = int(getattr(report, "pruned_limit", 0))
    if cut == 0:
        return "posterior" if post > 0 else "unknown"
    if post == 0:
        return "limit"
    return _posterior_or_limit(truth, options, report, slam, truth_ll, k)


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
    ll = truth_ll
    for d2 in (truth.d2_edge, truth.d2_vertex):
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


# --------------------------------------------------------------------------------------
# The paper's experiments
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ExperimentSpec:
    number: int
    title: str
    steps: int
    policy: str
    world_seed: int
    description: str


EXPERIMENTS = {
    1: ExperimentSpec(
        1,
        "Experiment 1: office floor (paper Fig. 1), 100 random traversals",
        100,
        "uniform",
        1,
        "office_world(1): a 3 x 2 lattice of corridors (two loops) 12 m x 8 m apart, with"
        " doors to rooms and spurs into the corners: 21 places, 22 corridors",
    ),
    2: ExperimentSpec(
        2,
        "Experiment 2: enlarged, heavily aliased floor (paper Fig. 5), 500 random traversals",
        500,
        "uniform",
        1,
        "aliased_world(1, office_world(1), copies=3, links=2): three copies of the"
        " Experiment 1 floor on a 2 x 2 grid (the two beside the original mirrored), joined"
        " by link corridors: 63 places, 70 corridors, every one a copy of one of the 21"
        " places / 22 corridors of Experiment 1, so copies share measurement records",
    ),
}


@lru_cache(maxsize=16)
def experiment_world(number: int, world_seed: int | None = None) -> worlds.PlacedWorld:
    """The world of Experiment ``number`` (1 or 2), fixed by ``world_seed`` (default 1)."""
    if number not in EXPERIMENTS:
        raise ValueError(f"no experiment {number}; choose 1 or 2")
    ws = EXPERIMENTS[number].world_seed if world_seed is None else int(world_seed)
    base = worlds.office_world(ws, cols=3, rows=2)
    if number == 1:
        return base
    return worlds.aliased_world(ws, base, copies=3, links=2)


@dataclass
class ExperimentRun:
    placed: worlds.PlacedWorld
    library: worlds.MeasurementLibrary | None
    walk: Walk
    record: Record
    slam: Any


def _streams(seed: int):
    ss = np.random.SeedSequence(int(seed))
    return [np.random.default_rng(s) for s in ss.spawn(3)]


def simulate(
    placed: worlds.PlacedWorld,
    seed: int,
    *,
    steps: int,
    policy: str = "uniform",
    edge_sd: float = EDGE_SD,
    vertex_sd: float = VERTEX_SD,
    trials: int | None = TRIALS,
    start: int | None = None,
):
    """The measurement set-up and walk of one seeded run.

    Three independent streams come from ``seed``: the library recording, the start
    place (uniform; its slot 0 is the reference), and the walk. ``trials=None`` draws
    fresh Gaussian noise per measurement instead of replaying a library. Returns
    ``(library or None, walk, edge_noise, vertex_noise)``; the noise given to the
    tracker is the library's pooled variance (or ``sd^2`` without a library).
    """
    r_lib, r_start, r_walk = _streams(seed)
    world = placed.world
    library = None
    if trials is not None:
        library = worlds.MeasurementLibrary.record(
            placed, r_lib, trials=trials, edge_sd=edge_sd, vertex_sd=vertex_sd
        )
    if start is None:
        start = int(r_start.integers(world.num_vertices))
    walk = worlds.make_walk(
        world,
        steps,
        r_walk,
        policy=policy,
        start=start,
        edge_sd=edge_sd,
        vertex_sd=vertex_sd,
        library=library,
    )
    if library is not None:
        edge_noise, vertex_noise = library.noise()
    else:
        edge_noise = np.full(world.edge_dim, edge_sd**2)
        vertex_noise = np.full(world.vertex_dim, vertex_sd**2)
    return library, walk, edge_noise, vertex_noise


def run_paper_experiment(
    number: int,
    seed: int = 0,
    *,
    steps: int | None = None,
    policy: str | None = None,
    edge_sd: float = EDGE_SD,
    vertex_sd: float = VERTEX_SD,
    trials: int | None = TRIALS,
    options: TrackerOptions | None = None,
    world_seed: int | None = None,
    progress: bool = False,
    track_truth: bool = True,
) -> ExperimentRun:
    """Run Experiment ``number`` (1 or 2) once; ``seed`` fixes library, start and walk."""
    spec = EXPERIMENTS[number]
    placed = experiment_world(number, world_seed)
    steps = spec.steps if steps is None else int(steps)
    policy = spec.policy if policy is None else policy
    library, walk, en, vn = simulate(
        placed,
        seed,
        steps=steps,
        policy=policy,
        edge_sd=edge_sd,
        vertex_sd=vertex_sd,
        trials=trials,
    )
    meta = {
        "title": f"{spec.title} (seed {seed})",
        "experiment": number,
        "seed": int(seed),
        "world": _world_meta(placed, world_seed if world_seed is not None else spec.world_seed),
        "walk": {
            "policy": policy,
            "start": int(walk.true_vertices[0]),
            "start_slot": int(walk.true_slots[0]),
            "visited": len(set(walk.true_vertices.tolist())),
        },
        "measurements": {
            "library_trials": trials,
            "edge_sd": edge_sd,
            "vertex_sd": vertex_sd,
        },
    }
    record, slam = run_tracker(
        placed.world,
        walk,
        edge_noise=en,
        vertex_noise=vn,
        options=options,
        progress=progress,
        desc=f"experiment {number}",
        meta=meta,
        track_truth=track_truth,
    )
    return ExperimentRun(placed, library, walk, record, slam)


def _world_meta(placed: worlds.PlacedWorld, world_seed) -> dict:
    w = placed.world
    return {
        "name": placed.name,
        "world_seed": world_seed,
        "vertices": w.num_vertices,
        "edges": w.num_edges,
        "degrees": {int(k): int(v) for k, v in zip(*np.unique(w.degrees(), return_counts=True))},
        "distinct_edge_features": int(len(np.unique(w.edge_features, axis=0))),
        "distinct_vertex_features": int(len(np.unique(w.vertex_features, axis=0))),
        "params": {k: v for k, v in placed.params.items() if k != "site_points"},
    }


# --------------------------------------------------------------------------------------
# Sweeps
# --------------------------------------------------------------------------------------

WORLD_KINDS = ("office", "voronoi", "aliased", "experiment1", "experiment2")


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep (picklable, so it can go to a process or a Dask worker).

    ``size`` is the world's size knob: office -> lattice columns (2 rows); voronoi ->
    sites; aliased -> copies of the Experiment 1 floor (4 lengths, 3 clearances);
    ignored for the experiment worlds. ``noise`` multiplies the default sds
    (``EDGE_SD``, ``VERTEX_SD``). ``world_seed`` fixes the world, ``seed`` the library,
    start and walk. ``record_path``: where the worker saves the full record, if set.
    ``max_leaves``: stop a run whose leaves exceed it (``aborted_step``).
    """

    world: str = "office"
    size: int | None = None
    world_seed: int = 0
    seed: int = 0
    steps: int = 100
    policy: str = "uniform"
    noise: float = 1.0
    trials: int | None = TRIALS
    options: TrackerOptions = TrackerOptions()
    record_path: str | None = None
    max_leaves: int | None = None

    def label(self) -> dict:
        return {
            "world": self.world,
            "size": self.size,
            "steps": self.steps,
            "policy": self.policy,
            "noise": self.noise,
            "gate": "none" if self.options.gate is None else self.options.gate,
            "tau": self.options.posterior_threshold,
            "planarity": self.options.planarity,
            "degree_test": self.options.degree_test,
        }


@lru_cache(maxsize=64)
def spec_world(kind: str, size: int | None, world_seed: int) -> worlds.PlacedWorld:
    """The world a RunSpec names (cached per process)."""
    if kind == "office":
        return worlds.office_world(world_seed, cols=3 if size is None else int(size), rows=2)
    if kind == "voronoi":
        return worlds.voronoi_world(world_seed, 16 if size is None else int(size))
    if kind == "aliased":
        base = worlds.office_world(world_seed, cols=3, rows=2)
        return worlds.aliased_world(
            world_seed,
            base,
            copies=3 if size is None else int(size),
            edge_values=4,
            vertex_values=3,
        )
    if kind == "experiment1":
        return experiment_world(1)
    if kind == "experiment2":
        return experiment_world(2)
    raise ValueError(f"unknown world kind {kind!r}; use one of {', '.join(WORLD_KINDS)}")


def spec_setup(spec: RunSpec):
    """``(placed, library, walk, edge_noise, vertex_noise)`` of a spec."""
    placed = spec_world(spec.world, spec.size, spec.world_seed)
    library, walk, en, vn = simulate(
        placed,
        spec.seed,
        steps=spec.steps,
        policy=spec.policy,
        edge_sd=EDGE_SD * spec.noise,
        vertex_sd=VERTEX_SD * spec.noise,
        trials=spec.trials,
    )
    return placed, library, walk, en, vn


def run_spec(spec: RunSpec) -> dict:
    """Run one spec; returns its label, the world's size and the outcome (one dict)."""
    placed, _, walk, en, vn = spec_setup(spec)
    record, _ = run_tracker(
        placed.world,
        walk,
        edge_noise=en,
        vertex_noise=vn,
        options=spec.options,
        meta={"spec": _clean(asdict(spec)), "world": _world_meta(placed, spec.world_seed)},
        max_leaves=spec.max_leaves,
    )
    if spec.record_path:
        record.save(spec.record_path)
    row = spec.label()
    row.update(
        {
            "seed": spec.seed,
            "world_seed": spec.world_seed,
            "vertices": placed.world.num_vertices,
            "edges": placed.world.num_edges,
            "visited": len(set(walk.true_vertices.tolist())),
        }
    )
    row.update(record.summary())
    return row


def verify_loss(spec: RunSpec, lost_step: int, lost_by: str, *, max_leaves=200_000) -> dict:
    """Re-run the first ``lost_step`` steps of ``spec`` with the blamed test switched off
    (``gate=None`` for ``"gate"``, ``posterior_threshold=0`` for ``"posterior"``).

    Returns ``{"confirmed": True}`` if the truth is then a leaf at ``lost_step`` (the
    blamed test did remove it), ``False`` if it is not, ``None`` if the re-run could not
    tell (tracking lost, more than ``max_leaves`` leaves, or an unknown test), with the
    re-run's peak leaves and engine time.
    """
    if lost_by == "gate":
        opts = replace(spec.options, gate=None)
    elif lost_by == "posterior":
        opts = replace(spec.options, posterior_threshold=0.0)
    else:
        return {"confirmed": None, "peak_leaves": None, "engine_time": 0.0}
    placed, _, walk, en, vn = spec_setup(spec)
    rec, _ = run_tracker(
        placed.world,
        walk,
        edge_noise=en,
        vertex_noise=vn,
        options=opts,
        steps=int(lost_step),
        track_truth=False,
        max_leaves=max_leaves,
    )
    m = rec.meta
    if m["aborted_step"] is not None or m["tracking_lost_step"] is not None:
        confirmed = None
    else:
        confirmed = bool(m["truth_rank_final"] > 0)
    return {
        "confirmed": confirmed,
        "peak_leaves": m["peak_leaves"],
        "engine_time": m["engine_time"],
    }


def sweep_specs(
    *,
    seeds: Iterable[int],
    noise_levels: Sequence[float] = (1.0,),
    sizes: Sequence[int | None] = (None,),
    options: Sequence[TrackerOptions] = (TrackerOptions(),),
    world: str = "office",
    steps: int = 100,
    policy: str = "uniform",
    trials: int | None = TRIALS,
    world_seed: int | None = None,
    record_dir=None,
    max_leaves: int | None = None,
) -> list[RunSpec]:
    """The grid seeds x noise levels x world sizes x tracker options.

    ``world_seed=None`` gives each seed its own world (``world_seed = seed``); the
    experiment worlds are fixed whatever it is. With ``record_dir`` every run saves its
    record there as ``run-<index>.npz``.
    """
    if world not in WORLD_KINDS:
        raise ValueError(f"unknown world kind {world!r}; use one of {', '.join(WORLD_KINDS)}")
    specs = []
    for size in sizes:
        for noise in noise_levels:
            for opt in options:
                for seed in seeds:
                    ws = int(seed) if world_seed is None else int(world_seed)
                    specs.append(
                        RunSpec(
                            world=world,
                            size=size,
                            world_seed=ws,
                            seed=int(seed),
                            steps=int(steps),
                            policy=policy,
                            noise=float(noise),
                            trials=trials,
                            options=opt,
                            max_leaves=max_leaves,
                        )
                    )
    if record_dir is not None:
        d = Path(record_dir)
        specs = [replace(s, record_path=str(d / f"run-{i:05d}.npz")) for i, s in enumerate(specs)]
    return specs


def sweep(
    specs: Sequence[Any],
    executor=None,
    *,
    max_workers: int | None = None,
    progress: bool = True,
    fn=run_spec,
) -> list[dict]:
    """Run ``specs`` on ``executor`` (any ``concurrent.futures.Executor``; default a
    ``ProcessPoolExecutor(max_workers)``, shut down afterwards). Returns one row per spec,
    in the order of ``specs``. A Dask cluster works unchanged:
    ``sweep(specs, distributed.Client(...).get_executor())``. ``fn`` runs one spec
    (:func:`run_spec` for a :class:`RunSpec`, :func:`run_evidence` for an
    :class:`EvidenceSpec`).
    """
    from concurrent.futures import ProcessPoolExecutor, as_completed

    specs = list(specs)
    own = executor is None
    if own:
        executor = ProcessPoolExecutor(max_workers=max_workers)
    rows: list[dict | None] = [None] * len(specs)
    bar = _bar(len(specs), "sweep", progress, unit="run")
    try:
        futures = {executor.submit(fn, s): i for i, s in enumerate(specs)}
        for fut in as_completed(futures):
            rows[futures[fut]] = fut.result()
            bar.update()
    finally:
        bar.close()
        if own:
            executor.shutdown()
    return rows  # type: ignore[return-value]


GROUP_KEYS = (
    "world",
    "size",
    "steps",
    "policy",
    "noise",
    "gate",
    "tau",
    "planarity",
    "degree_test",
)


def sweep_table(rows: Sequence[dict]):
    """One line per setting (``GROUP_KEYS``): runs, accuracy (the truth is the most
    probable leaf at the end), truth survived, tracking lost, runs stopped at
    ``max_leaves``, truth lost by gate / posterior / unknown, peak leaves (median, max),
    final leaves (median), engine time per run (mean, seconds). A ``pandas.DataFrame``."""
    import pandas as pd

    df = pd.DataFrame(list(rows))
    keys = [k for k in GROUP_KEYS if k in df.columns]
    df = df.copy()
    for k in keys:
        df[k] = df[k].astype(str)
    lost_by = df["truth_lost_by"].fillna("")
    df["lost_gate"] = lost_by == "gate"
    df["lost_posterior"] = lost_by == "posterior"
    df["lost_unknown"] = lost_by == "unknown"
    df["tracking_lost"] = df["tracking_lost_step"].notna()
    df["aborted"] = df["aborted_step"].notna() if "aborted_step" in df else False
    g = df.groupby(keys, sort=False)
    table = pd.DataFrame(
        {
            "runs": g.size(),
            "vertices": g["vertices"].median(),
            "accuracy": g["best_is_truth"].mean(),
            "truth_survived": g["truth_survived"].mean(),
            "tracking_lost": g["tracking_lost"].mean(),
            "aborted": g["aborted"].sum(),
            "lost_gate": g["lost_gate"].sum(),
            "lost_posterior": g["lost_posterior"].sum(),
            "lost_unknown": g["lost_unknown"].sum(),
            "peak_leaves_median": g["peak_leaves"].median(),
            "peak_leaves_max": g["peak_leaves"].max(),
            "final_leaves_median": g["final_leaves"].median(),
            "time_mean_s": g["engine_time"].mean(),
        }
    )
    return table.reset_index()


# --------------------------------------------------------------------------------------
# Evidence: tracker configurations compared on GVG-like worlds (issue 6)
# --------------------------------------------------------------------------------------

EVIDENCE_SD = 0.1  # sd of every measurement component (edge length, both vertex features)
EVIDENCE_LIMIT = 20_000  # max_hypotheses of every configuration (on_limit="keep_best")

# Tracker configurations: TopoSlam keywords over the paper's defaults (gate 16, tau 1e-6).
EVIDENCE_CONFIGS: dict[str, dict] = {
    "paper": {},
    "tau=1e-9": {"posterior_threshold": 1e-9},
    "tau=1e-12": {"posterior_threshold": 1e-12},
    "gate=25 tau=1e-9": {"gate": 25.0, "posterior_threshold": 1e-9},
    "revival": {"revival": 1000},
    "predictive": {"likelihood": "predictive"},
    "predictive+revival": {"likelihood": "predictive", "revival": 1000},
    "revival=10^4+collapse=4": {"revival": 10_000, "collapse": 4.0},
    "gate=25 tau=1e-9 revival=10^4+collapse=4": {
        "gate": 25.0,
        "posterior_threshold": 1e-9,
        "revival": 10_000,
        "collapse": 4.0,
    },
}


@dataclass(frozen=True)
class EvidenceCase:
    """A family of evidence runs: ``seeds`` worlds (seed ``s`` fixes world ``s``, its
    start and its walk) of ``sites`` Voronoi sites in a ``size`` rectangle (metres),
    corridor lengths rounded to ``edge_quantum``, ``features`` vertex features (2, or 1:
    the clearance alone; see :func:`evidence_world`), walks of ``steps`` steps without
    immediate reversal."""

    name: str
    sites: int
    steps: int
    seeds: int
    size: tuple[float, float] = (20.0, 15.0)
    edge_quantum: float = 1.0
    features: int = 2

    def describe(self) -> str:
        w, h = self.size
        f = "" if self.features == 2 else f", {self.features} vertex feature(s)"
        return f"{self.sites} sites in {w:g} m x {h:g} m{f}, {self.steps} steps, {self.seeds} seeds"


EVIDENCE_CASES: dict[str, EvidenceCase] = {
    c.name: c
    for c in (
        # The cases. In a 4 m x 3 m rectangle (sites 0.5-0.7 m apart) nearly every
        # corridor rounds to 1 m, so places are told apart by their degree and their two
        # features alone; this reproduces the figures for the paper's tests.
        EvidenceCase("a", 20, 150, 40, size=(4.0, 3.0)),
        EvidenceCase("b", 30, 300, 30, size=(4.0, 3.0)),
        EvidenceCase("c", 50, 400, 20, size=(4.0, 3.0)),
        # The same in voronoi_world's default 20 m x 15 m: corridors of 1-15 m, far less
        # aliasing.
        EvidenceCase("a-wide", 20, 150, 40),
        EvidenceCase("b-wide", 30, 300, 30),
        EvidenceCase("c-wide", 50, 400, 20),
    )
}


@lru_cache(maxsize=128)
def evidence_world(
    seed: int,
    sites: int,
    size: tuple[float, float] = (20.0, 15.0),
    edge_quantum: float = 1.0,
    features: int = 2,
) -> worlds.PlacedWorld:
    """``worlds.voronoi_world(seed, sites, size=size, edge_quantum=edge_quantum)`` with two
    vertex features: the clearance (distance to the nearest site) and the distance to the
    fourth-nearest site (the nearest obstacle beyond the three a meet point is equidistant
    from; the last site when there are fewer than four). ``features=1`` keeps the
    clearance alone (``voronoi_world``'s own feature). Edge feature: the corridor's length
    rounded to ``edge_quantum``."""
    if features not in (1, 2):
        raise ValueError("features must be 1 or 2")
    placed = worlds.voronoi_world(
        int(seed), int(sites), size=(float(size[0]), float(size[1])), edge_quantum=edge_quantum
    )
    if features == 1:
        return placed
    pts = np.asarray(placed.params["site_points"], dtype=np.float64)
    dist = np.sort(np.linalg.norm(placed.positions[:, None, :] - pts[None, :, :], axis=2), axis=1)
    vf = np.column_stack([dist[:, 0], dist[:, min(3, dist.shape[1] - 1)]])
    world = World(placed.world.rotation, placed.world.edge_features, vf)
    params = dict(placed.params, vertex_features=["clearance", "fourth-nearest site"])
    return replace(placed, world=world, name="voronoi-2f", params=params)


def evidence_walk(world: World, seed: int, steps: int) -> Walk:
    """The walk of run ``seed``: start place uniform, then ``steps`` steps of policy
    ``"no_reversal"``, Gaussian noise of sd ``EVIDENCE_SD`` on every component (two
    streams spawned from ``seed``, independent of the world's)."""
    r_start, r_walk = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
    start = int(r_start.integers(world.num_vertices))
    return worlds.make_walk(
        world,
        int(steps),
        r_walk,
        policy="no_reversal",
        start=start,
        edge_sd=EVIDENCE_SD,
        vertex_sd=EVIDENCE_SD,
    )


def evidence_options(config: str | dict, limit: int | None = EVIDENCE_LIMIT) -> TrackerOptions:
    """The ``TrackerOptions`` of a configuration (a name of ``EVIDENCE_CONFIGS`` or a dict
    of ``TopoSlam`` keywords), bounded by ``max_hypotheses=limit`` (keep best)."""
    kw = dict(EVIDENCE_CONFIGS[config] if isinstance(config, str) else config)
    if limit is not None:
        kw.setdefault("max_hypotheses", int(limit))
        kw.setdefault("on_limit", "keep_best")
    return TrackerOptions.from_kwargs(kw)


def engine_refuses(options: TrackerOptions) -> str | None:
    """Why the installed engine refuses ``options`` (``TypeError``/``ValueError`` at
    construction, e.g. an option it does not have yet), or ``None`` if it accepts them."""
    try:
        topo_slam.TopoSlam(
            3, np.ones(2), edge_noise=1.0, vertex_noise=np.ones(2), **options.kwargs()
        )
    except (TypeError, ValueError) as exc:
        return f"{type(exc).__name__}: {exc}"
    return None


@dataclass(frozen=True)
class EvidenceSpec:
    """One evidence run (picklable): configuration ``config`` (its ``options``) on world
    and walk ``seed`` of ``case``."""

    case: EvidenceCase
    config: str
    options: TrackerOptions
    seed: int


def run_evidence(spec: EvidenceSpec) -> dict:
    """Run one spec; one flat row: case, configuration, seed, the world's size and
    ``Record.summary()`` (the truth followed until it is first lost, and at the end),
    plus ``truth_returned`` (lost at some step, a leaf again at the end)."""
    case = spec.case
    placed = evidence_world(
        spec.seed, case.sites, tuple(case.size), case.edge_quantum, case.features
    )
    walk = evidence_walk(placed.world, spec.seed, case.steps)
    var = EVIDENCE_SD**2
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="max_hypotheses cut", category=RuntimeWarning)
        record, _ = run_tracker(
            placed.world,
            walk,
            edge_noise=var,
            vertex_noise=np.full(placed.world.vertex_dim, var),
            options=spec.options,
            track_truth="until_lost",
        )
    row = {
        "case": case.name,
        "config": spec.config,
        "seed": spec.seed,
        "vertices": placed.world.num_vertices,
        "edges": placed.world.num_edges,
        "visited": len(set(walk.true_vertices.tolist())),
    }
    row.update(record.summary())
    row["truth_returned"] = bool(row["truth_lost_step"] is not None and row["truth_survived"])
    return row


def evidence_specs(
    cases: Iterable[EvidenceCase | str] = ("a", "b"),
    configs: Iterable[str | tuple[str, dict]] = tuple(EVIDENCE_CONFIGS),
    *,
    seeds: int | None = None,
    limit: int | None = EVIDENCE_LIMIT,
) -> tuple[list[EvidenceSpec], dict[str, str]]:
    """The runs of ``cases`` x ``configs`` (names of ``EVIDENCE_CASES`` /
    ``EVIDENCE_CONFIGS``, or an ``EvidenceCase`` / a ``(name, kwargs)`` pair), seeds
    ``0 .. case.seeds - 1`` (or ``0 .. seeds - 1``). A configuration the installed engine
    refuses is left out: returns ``(specs, {config: reason})``."""
    families = [EVIDENCE_CASES[c] if isinstance(c, str) else c for c in cases]
    chosen = []
    skipped: dict[str, str] = {}
    for c in configs:
        name, kw = (c, EVIDENCE_CONFIGS[c]) if isinstance(c, str) else c
        opts = evidence_options(kw, limit)
        reason = engine_refuses(opts)
        if reason is None:
            chosen.append((name, opts))
        else:
            skipped[name] = reason
    specs = [
        EvidenceSpec(case, name, opts, s)
        for case in families
        for name, opts in chosen
        for s in range(case.seeds if seeds is None else int(seeds))
    ]
    return specs, skipped


def evidence_sweep(
    cases: Iterable[EvidenceCase | str] = ("a", "b"),
    configs: Iterable[str | tuple[str, dict]] = tuple(EVIDENCE_CONFIGS),
    *,
    seeds: int | None = None,
    limit: int | None = EVIDENCE_LIMIT,
    executor=None,
    max_workers: int | None = None,
    progress: bool = True,
) -> tuple[list[dict], dict[str, str]]:
    """Run :func:`evidence_specs` with :func:`sweep` (a process pool of ``max_workers``
    by default, or any ``executor``); returns ``(rows, skipped)``."""
    specs, skipped = evidence_specs(cases, configs, seeds=seeds, limit=limit)
    rows = sweep(specs, executor, max_workers=max_workers, progress=progress, fn=run_evidence)
    return rows, skipped


_LOST_KINDS = ("gate", "posterior", "limit")


def evidence_table(rows: Sequence[dict]) -> list[dict]:
    """One line per (case, configuration), in order of first appearance:

    ``runs``; ``best`` / ``survived``: runs whose truth is the most probable leaf / a leaf
    at the end; ``lost_gate`` / ``lost_posterior`` / ``lost_limit`` / ``lost_other``:
    runs whose truth was first removed by that test (``lost_other``: ``"posterior|limit"``
    or ``"unknown"``), ``returned`` of them a leaf again at the end; ``tracking_lost``:
    runs that ended with no leaf; ``limit_runs``: runs in which ``max_hypotheses`` cut
    leaves at least once; peak leaves (median, max); wall and engine time per run
    (seconds: mean, max; mean).
    """
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        groups.setdefault((r["case"], r["config"]), []).append(r)
    out = []
    for (case, config), rs in groups.items():
        peaks = [int(r["peak_leaves"]) for r in rs]
        walls = [float(r["wall_time"]) for r in rs]
        lost = [r["truth_lost_by"] for r in rs if r["truth_lost_by"] is not None]
        out.append(
            {
                "case": case,
                "config": config,
                "runs": len(rs),
                "best": sum(bool(r["best_is_truth"]) for r in rs),
                "survived": sum(bool(r["truth_survived"]) for r in rs),
                "lost_gate": lost.count("gate"),
                "lost_posterior": lost.count("posterior"),
                "lost_limit": lost.count("limit"),
                "lost_other": sum(k not in _LOST_KINDS for k in lost),
                "returned": sum(bool(r["truth_returned"]) for r in rs),
                "tracking_lost": sum(r["tracking_lost_step"] is not None for r in rs),
                "limit_runs": sum(int(r["limit_steps"] or 0) > 0 for r in rs),
                "peak_median": float(np.median(peaks)),
                "peak_max": max(peaks),
                "wall_mean": float(np.mean(walls)),
                "wall_max": max(walls),
                "engine_mean": float(np.mean([float(r["engine_time"]) for r in rs])),
            }
        )
    return out


def format_evidence_table(table: Sequence[dict]) -> str:
    """:func:`evidence_table` as a Markdown table (counts out of the runs)."""
    head = (
        "| case | configuration | truth most probable | truth survived |"
        " lost by gate / posterior / limit / other | came back | tracking lost |"
        " limit hit (runs) | peak leaves median / max | wall s/run mean / max |"
        " engine s/run mean |"
    )
    lines = [head, "|" + "---|" * 11]
    for t in table:
        n = t["runs"]
        lines.append(
            f"| {t['case']} | {t['config']} | {t['best']}/{n} | {t['survived']}/{n} |"
            f" {t['lost_gate']} / {t['lost_posterior']} / {t['lost_limit']} /"
            f" {t['lost_other']} | {t['returned']} | {t['tracking_lost']} |"
            f" {t['limit_runs']} | {t['peak_median']:g} / {t['peak_max']} |"
            f" {t['wall_mean']:.3f} / {t['wall_max']:.3f} | {t['engine_mean']:.3f} |"
        )
    return "\n".join(lines)


# --------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------


def _onoff(text: str) -> bool:
    t = text.strip().lower()
    if t in ("on", "true", "1", "yes"):
        return True
    if t in ("off", "false", "0", "no"):
        return False
    raise argparse.ArgumentTypeError(f"expected on/off, got {text!r}")


def _seeds_arg(text: str) -> list[int]:
    """``N`` (seeds 0..N-1), ``A-B`` (inclusive) or ``a,b,c``."""
    try:
        if "," in text:
            return [int(v) for v in text.split(",") if v.strip()]
        if "-" in text.strip()[1:]:
            a, b = text.split("-", 1)
            return list(range(int(a), int(b) + 1))
        return list(range(int(text)))
    except ValueError:
        raise argparse.ArgumentTypeError(f"seeds: N, A-B or a,b,c; got {text!r}") from None


def _add_tracker_args(p, multi: bool):
    nargs = "+" if multi else None
    p.add_argument(
        "--gate" + ("s" if multi else ""),
        dest="gate",
        type=argtypes.gate,
        nargs=nargs,
        default=[16.0] if multi else 16.0,
        metavar="G|none",
        help="gate on squared Mahalanobis distances (16 = 4 sigma; 'none' disables)",
    )
    p.add_argument(
        "--threshold" + ("s" if multi else ""),
        dest="threshold",
        type=argtypes.threshold,
        nargs=nargs,
        default=[1e-6] if multi else 1e-6,
        metavar="TAU",
        help="posterior threshold (0 disables)",
    )
    p.add_argument(
        "--planarity",
        type=_onoff,
        nargs=nargs,
        default=[True] if multi else True,
        metavar="on|off",
        help="edge-ordered planarity test",
    )
    p.add_argument("--degree-test", type=_onoff, default=True, metavar="on|off", help="degree test")
    p.add_argument(
        "--self-loops",
        action="store_true",
        help="also propose loop closures onto the vertex itself",
    )


def _add_measurement_args(p):
    p.add_argument(
        "--trials",
        type=int,
        default=TRIALS,
        help="recorded measurements per element in the library (0: fresh Gaussian noise)",
    )
    p.add_argument("--policy", choices=worlds.POLICIES, default=None, help="walk policy")
    p.add_argument("--steps", type=int, default=None, help="edge traversals")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def add_experiment_parser(subparsers) -> argparse.ArgumentParser:
    """Add ``experiment {1,2}`` to an argparse subparsers action."""
    p = subparsers.add_parser(
        "experiment",
        help="reproduce the paper's Experiment 1 or 2 (records, Fig. 6, world and map)",
        description=(
            "Run the paper's Experiment 1 (100 random traversals of an office floor the"
            " size of Fig. 1) or Experiment 2 (500 traversals of an enlarged, heavily"
            " aliased floor as in Fig. 5) with measurements replayed from a recorded"
            " library, and write the per-step record, the two panels of Fig. 6, and"
            " drawings of the world and of the most probable map into --out."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("number", type=int, choices=(1, 2), help="which experiment")
    p.add_argument("--seed", type=int, default=0, help="seed of the library, start and walk")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--world-seed", type=int, default=None, help="another world (default: 1)")
    p.add_argument(
        "--edge-sd", type=positive_float, default=EDGE_SD, help="sd of edge-length records (m)"
    )
    p.add_argument(
        "--vertex-sd", type=positive_float, default=VERTEX_SD, help="sd of clearance records (m)"
    )
    p.add_argument("--format", choices=("json", "npz"), default="json", help="record format")
    _add_measurement_args(p)
    _add_tracker_args(p, multi=False)
    p.set_defaults(run=run_experiment)
    return p


def add_sweep_parser(subparsers) -> argparse.ArgumentParser:
    """Add ``sweep`` to an argparse subparsers action."""
    p = subparsers.add_parser(
        "sweep",
        help="seeds x noise x world sizes x tracker options, in parallel, with a table",
        description=(
            "Run a grid of simulated experiments in parallel (a process pool, or a Dask"
            " cluster with --dask ADDRESS) and print a table of accuracy (the truth is the"
            " most probable leaf at the end), truth survival, which test removed the truth,"
            " peak leaves and time. Size: office -> lattice columns (2 rows); voronoi ->"
            " sites; aliased -> copies of the Experiment 1 floor."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--world", choices=WORLD_KINDS, default="office")
    p.add_argument("--seeds", type=_seeds_arg, default=list(range(10)), help="N, A-B or a,b,c")
    p.add_argument(
        "--noise",
        type=positive_float,
        nargs="+",
        default=[1.0],
        help="multipliers of the default sds",
    )
    p.add_argument("--sizes", type=int, nargs="+", default=[None], help="world sizes")
    p.add_argument(
        "--world-seed", type=int, default=None, help="one world for all seeds (default: seed)"
    )
    p.add_argument("--workers", type=int, default=None, help="processes (default: CPUs)")
    p.add_argument(
        "--executor",
        choices=("process", "thread", "serial"),
        default="process",
        help="where runs go (ignored with --dask)",
    )
    p.add_argument("--dask", metavar="ADDRESS", default=None, help="a Dask scheduler address")
    p.add_argument("--out", type=Path, default=None, help="write runs.csv, table.csv, records")
    p.add_argument(
        "--max-leaves", type=int, default=None, help="stop a run whose leaves exceed this"
    )
    _add_measurement_args(p)
    _add_tracker_args(p, multi=True)
    p.set_defaults(run=run_sweep)
    return p


def add_cli(subparsers) -> None:
    """Add ``experiment`` and ``sweep`` to an argparse subparsers action."""
    add_experiment_parser(subparsers)
    add_sweep_parser(subparsers)


def _fmt_outcome(meta: dict) -> str:
    if meta["best_is_truth"]:
        fate = "the most probable leaf IS the truth"
    elif meta["truth_survived"]:
        fate = f"the truth survived at rank {meta['truth_rank_final']}"
    else:
        fate = (
            f"the truth was lost at step {meta['truth_lost_step']}"
            f" by the {meta['truth_lost_by']} test"
        )
    lost = meta.get("tracking_lost_step")
    extra = f"; tracking lost (no leaf left) at step {lost}" if lost else ""
    return (
        f"steps {meta['steps_done']}/{meta['steps']}, peak leaves {meta['peak_leaves']},"
        f" final leaves {meta['final_leaves']}: {fate}{extra}"
    )


def run_experiment(args: argparse.Namespace) -> int:
    """``topo-slam experiment {1,2}``: run, save record and figures, print a summary."""
    from topo_slam import figures

    options = TrackerOptions(
        gate=args.gate,
        posterior_threshold=args.threshold,
        degree_test=args.degree_test,
        allow_self_loops=args.self_loops,
        planarity=args.planarity,
    )
    trials = None if args.trials == 0 else args.trials
    run = run_paper_experiment(
        args.number,
        args.seed,
        steps=args.steps,
        policy=args.policy,
        edge_sd=args.edge_sd,
        vertex_sd=args.vertex_sd,
        trials=trials,
        options=options,
        world_seed=args.world_seed,
        progress=not args.no_progress,
    )
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    rec_path = run.record.save(out / f"record.{args.format}")
    if run.library is not None:
        run.library.save(out / "library.npz")
    steps_done = run.record.meta["steps_done"]
    truth = TruthTracker(run.placed.world, run.walk, 1.0, 1.0)
    for _ in range(steps_done):
        truth.advance()
    paths = figures.save_experiment_figures(
        out,
        run.record,
        run.placed,
        run.walk,
        run.slam.best(),
        steps=steps_done,
        truth_key=truth.key(),
    )
    w = run.record.meta["world"]
    print(run.record.meta["title"])
    print(
        f"world: {w['name']}, {w['vertices']} places, {w['edges']} corridors,"
        f" {w['distinct_edge_features']} distinct lengths,"
        f" {w['distinct_vertex_features']} distinct clearances"
    )
    print(_fmt_outcome(run.record.meta))
    print(f"record: {rec_path}")
    for name, p in paths.items():
        print(f"{name}: {p}")
    return 0


def _executor_for(args):
    from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor

    if args.dask:
        from distributed import Client

        client = Client(args.dask)
        return client.get_executor(), client
    if args.executor == "thread":
        return ThreadPoolExecutor(args.workers), None
    if args.executor == "serial":
        return _SerialExecutor(), None
    return ProcessPoolExecutor(args.workers), None


class _SerialExecutor:
    """A minimal in-process ``Executor`` (runs each call at submit)."""

    def submit(self, fn, *args, **kwargs):
        from concurrent.futures import Future

        fut: Future = Future()
        try:
            fut.set_result(fn(*args, **kwargs))
        except BaseException as exc:  # noqa: BLE001 - delivered through the future
            fut.set_exception(exc)
        return fut

    def shutdown(self, wait=True):
        pass


def run_sweep(args: argparse.Namespace) -> int:
    """``topo-slam sweep``: run the grid, print the table, optionally write CSVs."""
    options = [
        TrackerOptions(
            gate=g,
            posterior_threshold=t,
            degree_test=args.degree_test,
            allow_self_loops=args.self_loops,
            planarity=pl,
        )
        for g in args.gate
        for t in args.threshold
        for pl in args.planarity
    ]
    steps = args.steps
    if steps is None:
        steps = 500 if args.world == "experiment2" else 100
    specs = sweep_specs(
        seeds=args.seeds,
        noise_levels=args.noise,
        sizes=args.sizes,
        options=options,
        world=args.world,
        steps=steps,
        policy=args.policy or "uniform",
        trials=None if args.trials == 0 else args.trials,
        world_seed=args.world_seed,
        record_dir=(args.out / "records") if args.out else None,
        max_leaves=args.max_leaves,
    )
    executor, client = _executor_for(args)
    try:
        rows = sweep(specs, executor, progress=not args.no_progress)
    finally:
        executor.shutdown()
        if client is not None:
            client.close()
    table = sweep_table(rows)
    import pandas as pd

    with pd.option_context("display.width", 200, "display.max_columns", 50):
        print(table.to_string(index=False))
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        pd.DataFrame(rows).to_csv(args.out / "runs.csv", index=False)
        table.to_csv(args.out / "table.csv", index=False)
        print(f"wrote {args.out / 'runs.csv'} and {args.out / 'table.csv'}")
    return 0
