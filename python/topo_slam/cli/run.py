"""``topo-slam run LOG --out DIR``: track a measurement log and write its results.

Writes ``DIR/steps.csv`` (one row per step) and ``DIR/best_map.json`` (the most probable
map; with ground truth, whether it is the true one), as ``docs/log-format.md`` describes.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import sys
from pathlib import Path

import numpy as np

import topo_slam
from topo_slam import argtypes
from topo_slam.cli.common import (
    PROG,
    add_tracker_flags,
    command_parser,
    describe_options,
    fail,
    given_tracker_flags,
    tracker_options,
)
from topo_slam.experiments.runner import find_truth, track
from topo_slam.io.files import one_line, show, write_text
from topo_slam.io.logs import read_log
from topo_slam.options import DEFAULTS, NOISE_KEYWORDS, by_keyword
from topo_slam.simulation.odometry import geometry_inputs
from topo_slam.simulation.truth import TrueHypothesis, true_hypothesis_from_states

__all__ = ["BEST_MAP_FORMAT", "DEFAULT_NOISE", "STEP_COLUMNS", "add_parser", "run"]

BEST_MAP_FORMAT = "topo_slam-best-map"
DEFAULT_NOISE = 0.01  # variance (sd 0.1), when neither the option nor the log gives one

STEP_COLUMNS = (
    "step",
    "u",
    "degree",
    "created",
    "pruned_degree",
    "pruned_gate",
    "pruned_planarity",
    "pruned_posterior",
    "pruned_limit",
    "leaves",
    "best_posterior",
    "best_log_posterior",
    "best_log_likelihood",
    "best_vertices",
    "best_edges",
)


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = command_parser(
        subparsers,
        "run",
        help="run the tracker on a measurement log and write its results",
        description=(
            "Read a measurement log (LOG.jsonl or LOG.npz, docs/log-format.md), track it"
            " step by step and write DIR/steps.csv (one row per step: the step report,"
            " leaves and the most probable hypothesis' posterior and size) and"
            " DIR/best_map.json (the most probable map: slots, edges, means, counts,"
            " posterior, state). When the log carries ground truth, also say whether the"
            " most probable map is the true one (exact comparison of map and state)."
            " A log whose meta has 'tracker' (the options recommended for it, as"
            " `topo-slam carmen` writes them) is tracked with those options where no flag"
            " is given; the defaults shown are for a log without them."
            " Exit status: 0 done, 1 bad or unreadable log, unwritable output or tracking"
            " lost (what was tracked up to then is still written), 2 bad arguments."
        ),
    )
    p.add_argument("log", metavar="LOG", help="measurement log, .jsonl or .npz")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    for kind in ("edge", "vertex"):
        p.add_argument(
            f"--{kind}-noise",
            type=argtypes.positive_float,
            default=None,
            metavar="V",
            help=f"variance of the {kind} measurements (default: the log's"
            f" meta.tracker.{kind}_noise, else meta.{kind}_noise, else {DEFAULT_NOISE:g})",
        )
    p.add_argument(
        "--checkpoint",
        action="store_true",
        help="also save the whole tracker to DIR/tracker.ckpt (TopoSlam.load reads it)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    add_tracker_flags(p)
    p.set_defaults(run=run)
    return p


def _noise_from_meta(value, where: str, key: str):
    """A variance from the log's meta (``where``: its name there) as the tracker takes it:
    a number or a list (diagonal)."""
    if isinstance(value, list) and value:
        ok = all(
            not isinstance(x, bool) and isinstance(x, (int, float)) and math.isfinite(x) and x > 0
            for x in value
        )
        if ok:
            return [float(x) for x in value]
    elif not isinstance(value, bool) and isinstance(value, (int, float)):
        if math.isfinite(value) and value > 0:
            return float(value)
    raise ValueError(
        f"{where} must be a variance > 0 or a list of them, got {show(value)}"
        f" (or pass --{key.replace('_', '-')})"
    )


def _recommended(meta: dict) -> dict:
    """The log's ``meta.tracker``: the ``TopoSlam`` keywords recommended for it (empty if
    absent). An unknown keyword is an error, not ignored: the log was made for another
    tracker, and tracking it without that option would not be what it recommends."""
    value = meta.get("tracker")
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise ValueError(f"meta.tracker must be an object of TopoSlam options, got {show(value)}")
    unknown = sorted(set(value) - set(NOISE_KEYWORDS) - set(DEFAULTS))
    if unknown:
        raise ValueError(
            f"meta.tracker has {', '.join(map(repr, unknown))}, not TopoSlam option(s)"
        )
    return value


def _fmt_noise(value) -> str:
    if isinstance(value, list):
        return "[" + ", ".join(f"{x:g}" for x in value) + "]"
    return f"{value:g}"


def _matrix(a) -> list:
    return [[float(x) for x in row] for row in np.asarray(a, dtype=np.float64)]


def _hypothesis_json(h) -> dict:
    return {
        "posterior": float(h.posterior),
        "log_posterior": float(h.log_posterior),
        "log_likelihood": float(h.log_likelihood),
        "state": {"vertex": int(h.vertex), "arrival_edge": int(h.arrival_edge)},
        "num_vertices": int(h.num_vertices),
        "num_edges": int(h.num_edges),
        "degrees": [int(d) for d in h.degrees],
        "slots": [
            [None if twin is None else [int(twin[0]), int(twin[1])] for twin in row]
            for row in h.slots
        ],
        "edges": [[int(v) for v in e] for e in h.edges],
        "edge_means": _matrix(h.edge_means),
        "edge_counts": [int(c) for c in h.edge_counts],
        "vertex_means": _matrix(h.vertex_means),
        "vertex_counts": [int(c) for c in h.vertex_counts],
    }


def _json_object_text(doc: dict) -> str:
    """One key per line, each value compact: readable and still small."""
    items = (f" {json.dumps(k)}: {json.dumps(v, allow_nan=False)}" for k, v in doc.items())
    return "{\n" + ",\n".join(items) + "\n}\n"


def _csv_text(rows: list[list]) -> str:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(STEP_COLUMNS)
    writer.writerows(rows)
    return buf.getvalue()


def _truth_json(slam, truth: TrueHypothesis) -> dict:
    rank, leaf, _ = find_truth(slam, truth.key())
    return {
        "is_true": rank == 1,
        "rank": rank or None,
        "posterior": None if leaf is None else float(leaf.posterior),
        "state": {"vertex": truth.vertex, "arrival_edge": truth.arrival_edge},
        "num_vertices": truth.num_vertices,
        "num_edges": truth.num_edges,
        "slots": [[None if t is None else list(t) for t in row] for row in truth.slots],
        "edges": [list(e) for e in truth.edges],
        "world_vertex": list(truth.world_vertex),
    }


def _step_row(report, u: int, degree: int, best) -> list:
    """A row of steps.csv (``STEP_COLUMNS``); floats in round-trip form."""
    return [
        report.step,
        u,
        degree,
        report.created,
        report.pruned_degree,
        report.pruned_gate,
        report.pruned_planarity,
        report.pruned_posterior,
        report.pruned_limit,
        report.leaves,
        repr(float(best.posterior)),
        repr(float(best.log_posterior)),
        repr(float(best.log_likelihood)),
        best.num_vertices,
        best.num_edges,
    ]


def _why_stopped(tracked) -> str | None:
    """Why tracking stopped before the end of the log, or None."""
    if tracked.stopped is None:
        return None
    if isinstance(tracked.stopped, (topo_slam.TrackingLost, topo_slam.HypothesisLimitExceeded)):
        return one_line(tracked.stopped)
    return f"step {tracked.done + 1}: the tracker rejects it: {one_line(tracked.stopped)}"


def _noise(args, meta: dict, recommended: dict) -> tuple[dict, dict]:
    """The noise variances and where each came from: the option, the log (its
    ``meta.tracker``, else ``meta``) or the default."""
    noise, source = {}, {}
    for key in NOISE_KEYWORDS:
        given = getattr(args, key)
        if given is not None:
            noise[key], source[key] = given, "option"
            continue
        if key in recommended:
            where, value = f"meta.tracker.{key}", recommended[key]
        elif key in meta:
            where, value = f"meta.{key}", meta[key]
        else:
            noise[key], source[key] = DEFAULT_NOISE, "default"
            continue
        noise[key], source[key] = _noise_from_meta(value, where, key), "log"
    return noise, source


def run(args: argparse.Namespace) -> int:
    """Run ``topo-slam run``; returns the exit code (0 ok, 1 error)."""
    prog = f"{PROG} run"
    out = sys.stdout
    try:
        log = read_log(args.log)
    except (OSError, ValueError) as exc:
        return fail(prog, exc)
    try:
        recommended = _recommended(log.meta)
        noise, source = _noise(args, log.meta, recommended)
    except ValueError as exc:
        return fail(prog, f"{args.log}: {exc}")
    try:  # before tracking, so that a contradictory truth fails at once
        truth = true_hypothesis_from_states(log) if log.has_truth else None
    except ValueError as exc:
        return fail(prog, f"{args.log}: {exc}")
    options = tracker_options(args, recommended)
    from_log = [k for k in options if k in recommended and k not in given_tracker_flags(args)]
    try:
        start, sensed = geometry_inputs(log, options)
    except ValueError as exc:
        return fail(prog, f"{args.log}: {exc}")
    try:
        slam = topo_slam.TopoSlam(
            log.initial_degree, log.initial_vertex_measurement, **noise, **options, **start
        )
    except (TypeError, ValueError) as exc:
        blame = f" (meta.tracker gave {', '.join(from_log)})" if from_log else ""
        return fail(prog, f"{args.log}: {exc}{blame}")

    outdir = Path(args.out)
    try:
        outdir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return fail(prog, f"cannot create {outdir}: {exc}")

    slipped = f" ({log.num_slips} wrong turns)" if log.num_slips else ""
    print(
        f"log: {args.log}: {len(log)} steps, edge dim {log.edge_dim}, vertex dim"
        f" {log.vertex_dim}, ground truth {'yes' if log.has_truth else 'no'}{slipped}",
        file=out,
    )
    print(
        f"tracker: edge_noise {_fmt_noise(noise['edge_noise'])} ({source['edge_noise']}),"
        f" vertex_noise {_fmt_noise(noise['vertex_noise'])} ({source['vertex_noise']}),"
        f" {describe_options(options)}",
        file=out,
    )
    if from_log:
        print(f"tracker options from the log's meta.tracker: {', '.join(from_log)}", file=out)

    rows: list[list] = []

    def observe(k, report, _dt, _write):
        rows.append(_step_row(report, int(log.us[k - 1]), int(log.degrees[k - 1]), slam.best()))

    tracked = track(
        slam,
        log.steps(),
        geometry=sensed,
        total=len(log),
        observe=observe,
        stop_on=(
            topo_slam.TrackingLost,
            topo_slam.HypothesisLimitExceeded,
            TypeError,
            ValueError,
            OverflowError,
        ),
        quiet_limit=True,
        progress=not args.no_progress,
    )
    stopped = _why_stopped(tracked)
    cut = sum(row[STEP_COLUMNS.index("pruned_limit")] for row in rows)

    done = slam.k
    best = slam.best()
    steps_path = outdir / "steps.csv"
    map_path = outdir / "best_map.json"
    doc = {
        "format": BEST_MAP_FORMAT,
        "version": 1,
        "log": str(args.log),
        "steps": done,
        "log_steps": len(log),
        "complete": stopped is None,
        "stopped": stopped,
        "leaves": len(slam),
        **_hypothesis_json(best),
        "tracker": {
            **noise,
            **{k: v for k, v in options.items() if by_keyword(k).affects_results},
        },
        "truth": None,
    }
    if truth is not None:
        if done < len(log):
            truth = true_hypothesis_from_states(log, done)
        doc["truth"] = _truth_json(slam, truth)
    try:
        write_text(steps_path, _csv_text(rows))
        print(f"wrote {steps_path} ({len(rows)} steps)", file=out)
        write_text(map_path, _json_object_text(doc))
        print(f"wrote {map_path}", file=out)
        if args.checkpoint:
            ckpt = outdir / "tracker.ckpt"
            slam.save(ckpt)
            print(f"wrote {ckpt} (tracker after step {done})", file=out)
    except (OSError, ValueError) as exc:
        return fail(prog, f"cannot write to {outdir}: {exc}")

    print(
        f"most probable map after {done} steps: {best.num_vertices} vertices,"
        f" {best.num_edges} edges, robot at vertex {best.vertex} (arrived by slot"
        f" {best.arrival_edge}); posterior {best.posterior:.6g}; leaves {len(slam)}",
        file=out,
    )
    if cut:
        print(f"max hypotheses: {cut} hypotheses cut in all (pruned_limit)", file=out)
    if truth is not None:
        t = doc["truth"]
        if t["is_true"]:
            print("verdict: the most probable map IS the true map (map and state match)", file=out)
        else:
            where = "lost: not among the leaves" if t["rank"] is None else f"rank {t['rank']}"
            print(f"verdict: the most probable map is NOT the true map (truth {where})", file=out)
    if stopped is not None:
        return fail(prog, f"stopped after step {done} of {len(log)}: {stopped}")
    return 0
