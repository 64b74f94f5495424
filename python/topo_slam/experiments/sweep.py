"""Sweeps: many seeded runs (seeds x noise levels x world sizes x tracker options) on any
``concurrent.futures.Executor``, and their summary table.

:func:`sweep` runs a list of :class:`RunSpec` (built by :func:`sweep_specs`) on a process
pool by default; ``distributed.Client(...).get_executor()`` runs them on a Dask cluster
unchanged; :func:`sweep_table` summarises them (pandas).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, replace
from functools import lru_cache
from pathlib import Path
from typing import Any

from topo_slam.experiments.paper import (
    EDGE_SD,
    TRIALS,
    VERTEX_SD,
    experiment_world,
    simulate,
    world_meta,
)
from topo_slam.experiments.runner import progress_bar, run_tracker
from topo_slam.io.records import jsonable
from topo_slam.options import TrackerOptions
from topo_slam.simulation.generators import PlacedWorld, aliased_world, office_world, voronoi_world

__all__ = [
    "GROUP_KEYS",
    "WORLD_KINDS",
    "RunSpec",
    "SerialExecutor",
    "run_spec",
    "spec_setup",
    "spec_world",
    "sweep",
    "sweep_specs",
    "sweep_table",
    "verify_loss",
]

WORLD_KINDS = ("office", "voronoi", "aliased", "experiment1", "experiment2")


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep (picklable, so it can go to a process or a Dask worker).

    ``size`` is the world's size knob: office -> lattice columns (2 rows); voronoi ->
    sites; aliased -> copies of the Experiment 1 floor (4 lengths, 3 clearances);
    ignored for the experiment worlds. ``noise`` multiplies the default sds
    (``EDGE_SD``, ``VERTEX_SD``). ``world_seed`` fixes the world, ``seed`` the library,
    start and walk. ``record_path``: where the worker saves the full record, if set.
    ``max_leaves``: stop a run whose leaves exceed it (``aborted_step``). ``drift``,
    ``heading_drift``, ``junction_sd``: the walk's odometry and junction angles
    (``paper.simulate``); the tracker uses them as far as ``options`` model them.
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
    drift: float | None = None
    heading_drift: float | None = None
    junction_sd: float | None = None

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
            "drift": "none" if self.drift is None else self.drift,
            "junction_sd": "none" if self.junction_sd is None else self.junction_sd,
            "options": self.options.label(),
        }


@lru_cache(maxsize=64)
def spec_world(kind: str, size: int | None, world_seed: int) -> PlacedWorld:
    """The world a RunSpec names (cached per process)."""
    if kind == "office":
        return office_world(world_seed, cols=3 if size is None else int(size), rows=2)
    if kind == "voronoi":
        return voronoi_world(world_seed, 16 if size is None else int(size))
    if kind == "aliased":
        base = office_world(world_seed, cols=3, rows=2)
        return aliased_world(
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
        drift=spec.drift,
        heading_drift=spec.heading_drift,
        junction_sd=spec.junction_sd,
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
        meta={"spec": jsonable(asdict(spec)), "world": world_meta(placed, spec.world_seed)},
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
    drift: float | None = None,
    heading_drift: float | None = None,
    junction_sd: float | None = None,
) -> list[RunSpec]:
    """The grid seeds x noise levels x world sizes x tracker options, every walk with
    the odometry and junction angles of ``drift``, ``heading_drift``, ``junction_sd``.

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
                            drift=drift,
                            heading_drift=heading_drift,
                            junction_sd=junction_sd,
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
    bar = progress_bar(len(specs), "sweep", progress, unit="run")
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


class SerialExecutor:
    """A minimal in-process ``Executor``: runs each call when it is submitted."""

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
    "drift",
    "junction_sd",
    "options",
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
        df[k] = df[k].map(str)  # "None" for an unset size (astype(str) may give NaN)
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
