"""One call from a robot log to a tracked-map input: ``process_log(LOG, OUT_DIR)``.

Writes, for a log named ``NAME`` (the file name without ``.gz`` and ``.log``/``.bag``):

- ``NAME.yaml`` + ``NAME.pgm``: the occupancy grid (``grid.build_grid``), a ROS map;
- ``NAME.world.json``: its Voronoi graph (``topo_slam.maps.build_gvg`` on that YAML),
  docs/world-format.md;
- ``NAME.jsonl``: the measurement log with its ground truth (docs/log-format.md), the
  meta recording the source, the route's figures, the estimated noise and the
  recommended tracker options (docs/robot-logs.md);
- ``NAME.route.png``: the route over the map;
- ``NAME.summary.json``: what ``process_log`` returns.

``topo-slam carmen LOG --out DIR`` is this function behind a command line.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from topo_slam import logs, maps
from topo_slam.experiments.runner import progress_bar
from topo_slam.robot.geometry import (
    GEOMETRY_DEFAULTS,
    arrival_odometry,
    geometry_summary,
    junction_angles,
)
from topo_slam.robot.grid import GRID_DEFAULTS, build_grid, write_map
from topo_slam.robot.measure import MEASURE_DEFAULTS, estimate_noise, measurement_log
from topo_slam.robot.odometry import CALIBRATION_DEFAULTS, calibrate_odometry
from topo_slam.robot.recording import Recording
from topo_slam.robot.route import ROUTE_DEFAULTS, match_route

__all__ = ["BAG_SUFFIXES", "log_name", "process_log", "read_recording", "recommend"]

BAG_SUFFIXES = (".bag", ".db3", ".mcap")

CREDIT = (
    "Radish (the Robotics Data Set Repository): the Intel Research Lab log by Dirk Haehnel,"
    " the Freiburg logs by the University of Freiburg's autonomous intelligent systems lab"
)


def read_recording(path, **options) -> Recording:
    """A ROS bag (a folder, or ``.bag``/``.db3``/``.mcap``) by ``rosbag.read_bag``, anything
    else as a CARMEN log by ``carmen.read_carmen``; ``options`` go to the reader."""
    path = Path(path)
    if path.is_dir() or path.suffix.lower() in BAG_SUFFIXES:
        from topo_slam.robot.rosbag import read_bag

        return read_bag(path, **options)
    from topo_slam.robot.carmen import read_carmen

    return read_carmen(path, **options)


def log_name(path) -> str:
    """``intel-corrected.log.gz`` -> ``intel-corrected``."""
    name = Path(path).name
    for suffix in (".gz", ".log", ".txt", *BAG_SUFFIXES):
        if name.lower().endswith(suffix) and len(name) > len(suffix):
            name = name[: -len(suffix)]
    return name


def recommend(noise: dict, self_loops: bool, geometry: dict | None = None) -> dict:
    """The tracker options recommended for a log with the estimated ``noise``: the outlier
    mixture (docs/model.md 8.12) fitted to the revisits' innovations
    (``measure.fit_mixture``): its sd squared the variances, ``outlier_rate`` its weights
    averaged over both kinds by their revisits, clipped to [0.01, 0.2]; ``outlier_scale``
    10, or wide enough that the largest innovation seen passes the gate (``|innovation| <=
    5 s sd``); a 5-sigma gate, a low posterior threshold with a cap of 10^5 leaves (at
    2 * 10^4 the cut lost the truth of Intel's log rotated 5 degrees, docs/robot-logs.md,
    *Limits*), loop
    closures onto the current place when the route drove a self-loop (without them its
    true map cannot be represented). With the ``geometry`` estimates (``meta["geometry"]``),
    the odometry drift term at the fitted ``odometry_drift`` (docs/model.md 8.10, under the
    same mixture). Not the junction shape: at the laser's 0.35-0.6 rad it adds little beside
    the odometry and loses Intel's truth (docs/robot-logs.md, *The engine with the geometry
    terms*)."""

    def variance(kind: str) -> float:
        sd = noise[kind]["mixture_sd"]
        return float(sd) ** 2 if sd else 0.01

    gate = 25.0
    revisits = sum(noise[k]["revisits"] for k in ("edge", "vertex"))
    outliers = sum(
        noise[k]["revisits"] * (noise[k]["mixture_weight"] or 0.0) for k in ("edge", "vertex")
    )
    rate = outliers / revisits if revisits else 0.0
    scale = 10.0
    for kind in ("edge", "vertex"):
        if noise[kind]["mixture_sd"]:
            widest = noise[kind]["max_abs_innovation"] / noise[kind]["mixture_sd"]
            scale = max(scale, math.ceil(widest / math.sqrt(gate)))
    return {
        "edge_noise": variance("edge"),
        "vertex_noise": variance("vertex"),
        "gate": gate,
        "posterior_threshold": 1e-9,
        "max_hypotheses": 100000,
        "on_limit": "keep_best",
        "allow_self_loops": bool(self_loops),
        "outlier_rate": round(min(max(rate, 0.01), 0.2), 4),
        "outlier_scale": float(scale),
        **_drift(geometry),
    }


def _drift(geometry: dict | None) -> dict:
    """``odometry_drift`` from the geometry estimates, when the log gave one."""
    drift = None if geometry is None else geometry.get("odometry_drift")
    return {} if drift is None else {"odometry_drift": [float(v) for v in drift]}


def _params(given: dict | None, defaults: dict, what: str) -> dict:
    given = dict(given or {})
    unknown = set(given) - set(defaults)
    if unknown:
        raise TypeError(f"{what} got unknown parameters {sorted(unknown)}")
    return {**defaults, **given}


def process_log(
    path,
    out_dir,
    progress: bool = True,
    *,
    name: str | None = None,
    reader: dict | None = None,
    grid: dict | None = None,
    gvg: dict | None = None,
    route: dict | None = None,
    measure: dict | None = None,
    junction: dict | None = None,
    odometry: dict | None = None,
    figure: bool = True,
) -> dict:
    """Process the robot log ``path`` into ``out_dir`` (created) as the module docstring
    says; return the summary (also written as ``NAME.summary.json``).

    ``reader`` (options of the reader), ``grid`` (``GRID_DEFAULTS``), ``gvg``
    (``topo_slam.maps.DEFAULTS``), ``route`` (``ROUTE_DEFAULTS``) and ``measure``
    (``MEASURE_DEFAULTS``), ``junction`` (``GEOMETRY_DEFAULTS``) and ``odometry``
    (``odometry.CALIBRATION_DEFAULTS``) override the defaults of each stage; ``progress`` shows tqdm
    bars on stderr (the stages, the grid's chunks) when it is a terminal. Raises
    ``ValueError`` for an unreadable log or one whose drive yields no graph or no place,
    ``OSError`` if ``out_dir`` cannot be written.
    """
    t0 = time.perf_counter()
    seconds = {}
    grid_p = _params(grid, GRID_DEFAULTS, "grid")
    gvg_p = _params(gvg, maps.DEFAULTS, "gvg")
    route_p = _params(route, ROUTE_DEFAULTS, "route")
    measure_p = _params(measure, MEASURE_DEFAULTS, "measure")
    junction_p = _params(junction, GEOMETRY_DEFAULTS, "junction")
    odometry_p = _params(odometry, CALIBRATION_DEFAULTS, "odometry")
    path = Path(path)
    name = log_name(path) if name is None else name
    out = Path(out_dir)

    with progress_bar(5 + bool(figure), name, progress, unit="stage") as stages:

        def lap(stage: str, start: float) -> float:
            now = time.perf_counter()
            seconds[stage] = round(now - start, 3)
            stages.update()
            stages.set_postfix_str(f"{stage} done")
            return now

        t = time.perf_counter()
        recording = read_recording(path, **(reader or {}))
        try:  # after reading: a bad log leaves no empty folder behind
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OSError(f"cannot create {out}: {exc.strerror or exc}") from None
        t = lap("read", t)
        log_odds = build_grid(recording, progress=progress, **grid_p)
        yaml_path = write_map(out / f"{name}.yaml", log_odds)
        t = lap("grid", t)
        graph = maps.build_gvg(yaml_path, **gvg_p)
        world_path = maps.save_world(out / f"{name}.world.json", graph)
        t = lap("gvg", t)
        trajectory = recording.trajectory()
        matched = match_route(graph, trajectory, **route_p)
        if len(matched.visits) < 2:
            raise ValueError(
                f"{path}: the robot reaches one place of the graph (vertex"
                f" {matched.visits[0].vertex}) and drives no corridor to another: no step"
                " to track (a longer drive is needed)"
            )
        t = lap("route", t)
        log = measurement_log(recording, graph, matched, **measure_p)
        noise = estimate_noise(log, graph.world)
        # The drift term's odometry: the raw one less its systematic errors and slips.
        calibrated, calibration = calibrate_odometry(recording, **odometry_p)
        arrivals, distance = arrival_odometry(
            dataclasses.replace(recording, odometry=calibrated), graph, matched
        )
        clearances = np.concatenate([log.initial_vertex_measurement, log.vertex_measurements[:, 0]])
        angles, junction_counts = junction_angles(
            recording, graph, matched, clearances, log_odds, **junction_p
        )
        edges = graph.world.edges()
        self_loops = any(edges[e][0] == edges[e][2] for e in matched.traversed)
        tracker = recommend(noise, self_loops)  # the geometry's part once it is estimated
        meta = {
            **log.meta,
            "source": "topo_slam.robot.process_log",
            "log": str(path),
            "recording": recording.source,
            "map": yaml_path.name,
            "world": world_path.name,
            "route": {**matched.stats(), **matched.params},
            "edge_noise": tracker["edge_noise"],
            "vertex_noise": tracker["vertex_noise"],
            "noise": noise,
            "tracker": tracker,
            "credit": CREDIT if recording.source.get("format") == "carmen" else None,
        }
        log = logs.MeasurementLog(
            initial_degree=log.initial_degree,
            initial_vertex_measurement=log.initial_vertex_measurement,
            us=log.us,
            degrees=log.degrees,
            edge_measurements=log.edge_measurements,
            vertex_measurements=log.vertex_measurements,
            meta=meta,
            true_vertices=log.true_vertices,
            true_slots=log.true_slots,
            odometry=arrivals,
            distance=distance,
            junction_angles=angles,
        )
        geo = geometry_summary(log, graph, matched, junction_counts, junction_p)
        geo["odometry_calibration"] = calibration
        if calibration["uncorrected"]:
            # The places were found on this odometry: its revisits close by construction,
            # and a drift term would score the map against itself.
            geo["odometry_drift"] = None
            geo["odometry_uncorrected"] = True
        tracker = recommend(noise, self_loops, geo)
        log = dataclasses.replace(log, meta={**log.meta, "tracker": tracker, "geometry": geo})
        log_path = out / f"{name}.jsonl"
        logs.write_log(log_path, log)
        t = lap("measurements", t)
        figure_path = None
        if figure:
            from topo_slam.robot.figure import plot_route

            st = matched.stats()
            ax = plot_route(
                graph,
                matched,
                trajectory,
                title=f"{name}: {st['places']} places, {st['steps']} steps,"
                f" {st['excursions']} excursions folded",
            )
            figure_path = out / f"{name}.route.png"
            ax.figure.savefig(figure_path, dpi=150, bbox_inches="tight")
            lap("figure", t)
    summary: dict[str, Any] = {
        "log": str(path),
        "name": name,
        "recording": recording.source,
        "scans": len(recording),
        "odometry_readings": int(len(recording.odometry)),
        "distance_m": round(float(recording.odometry_distance()[-1]), 3),
        "grid": {
            "width": int(log_odds.log_odds.shape[1]),
            "height": int(log_odds.log_odds.shape[0]),
            **grid_p,
        },
        "gvg": graph.stats(),
        "route": matched.stats(),
        "noise": noise,
        "tracker": tracker,
        "geometry": geo,
        "files": {
            "map": str(yaml_path),
            "world": str(world_path),
            "log": str(log_path),
            "figure": None if figure_path is None else str(figure_path),
        },
        "seconds": {**seconds, "total": round(time.perf_counter() - t0, 3)},
    }
    summary["gvg"]["degrees"] = {str(k): v for k, v in summary["gvg"]["degrees"].items()}
    text = json.dumps(summary, indent=1, allow_nan=False)
    (out / f"{name}.summary.json").write_text(text + "\n", encoding="utf-8")
    return summary
