"""The paper's two experiments (section VI): worlds, measurement set-up and one run.

:func:`run_paper_experiment` runs Experiment 1 (100 random traversals of an office floor
the size of the paper's Fig. 1) or Experiment 2 (500 traversals of an enlarged, heavily
aliased floor as in Fig. 5), with measurements replayed from a recorded library as in the
paper's section VI.

Measurement defaults (the paper does not give its noise): distance travelled along an
edge has sd 0.15 m (odometry over 1-25 m corridors), the range measured at a vertex
0.05 m (sonar); the library holds 10 recorded trials per element; the tracker is given
the library's pooled within-element variances, as one would estimate them from the
recorded data.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np

from topo_slam.experiments.runner import run_tracker
from topo_slam.io.records import Record
from topo_slam.options import TrackerOptions
from topo_slam.simulation.generators import PlacedWorld, aliased_world, office_world
from topo_slam.simulation.library import MeasurementLibrary, make_walk
from topo_slam.simulation.walk import Walk

__all__ = [
    "EDGE_SD",
    "EXPERIMENTS",
    "TRIALS",
    "VERTEX_SD",
    "ExperimentRun",
    "ExperimentSpec",
    "experiment_world",
    "run_paper_experiment",
    "simulate",
    "world_meta",
]

EDGE_SD = 0.15  # m, distance travelled along an edge
VERTEX_SD = 0.05  # m, range measured at a vertex
TRIALS = 10  # recorded measurements per element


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
def experiment_world(number: int, world_seed: int | None = None) -> PlacedWorld:
    """The world of Experiment ``number`` (1 or 2), fixed by ``world_seed`` (default 1)."""
    if number not in EXPERIMENTS:
        raise ValueError(f"no experiment {number}; choose 1 or 2")
    ws = EXPERIMENTS[number].world_seed if world_seed is None else int(world_seed)
    base = office_world(ws, cols=3, rows=2)
    if number == 1:
        return base
    return aliased_world(ws, base, copies=3, links=2)


@dataclass
class ExperimentRun:
    placed: PlacedWorld
    library: MeasurementLibrary | None
    walk: Walk
    record: Record
    slam: Any


def _streams(seed: int):
    ss = np.random.SeedSequence(int(seed))
    return [np.random.default_rng(s) for s in ss.spawn(3)]


def simulate(
    placed: PlacedWorld,
    seed: int,
    *,
    steps: int,
    policy: str = "uniform",
    edge_sd: float = EDGE_SD,
    vertex_sd: float = VERTEX_SD,
    trials: int | None = TRIALS,
    start: int | None = None,
    drift: float | None = None,
    heading_drift: float | None = None,
    junction_sd: float | None = None,
):
    """The measurement set-up and walk of one seeded run.

    Three independent streams come from ``seed``: the library recording, the start
    place (uniform; its slot 0 is the reference), and the walk. ``trials=None`` draws
    fresh Gaussian noise per measurement instead of replaying a library. ``drift``,
    ``heading_drift`` and ``junction_sd`` add odometry and junction angles along the
    floor's drawing (``simulation.random_walk``); the rest of the walk is the same with
    and without them. Returns
    ``(library or None, walk, edge_noise, vertex_noise)``; the noise given to the
    tracker is the library's pooled variance (or ``sd^2`` without a library).
    """
    r_lib, r_start, r_walk = _streams(seed)
    world = placed.world
    library = None
    if trials is not None:
        library = MeasurementLibrary.record(
            placed, r_lib, trials=trials, edge_sd=edge_sd, vertex_sd=vertex_sd
        )
    if start is None:
        start = int(r_start.integers(world.num_vertices))
    walk = make_walk(
        placed,
        steps,
        r_walk,
        policy=policy,
        start=start,
        edge_sd=edge_sd,
        vertex_sd=vertex_sd,
        library=library,
        drift=drift,
        heading_drift=heading_drift,
        junction_sd=junction_sd,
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
    drift: float | None = None,
    heading_drift: float | None = None,
    junction_sd: float | None = None,
) -> ExperimentRun:
    """Run Experiment ``number`` (1 or 2) once; ``seed`` fixes library, start and walk.
    ``drift``, ``heading_drift``, ``junction_sd``: the walk's odometry and junction angles
    (see :func:`simulate`); the tracker uses them as far as ``options`` model them."""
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
        drift=drift,
        heading_drift=heading_drift,
        junction_sd=junction_sd,
    )
    meta = {
        "title": f"{spec.title} (seed {seed})",
        "experiment": number,
        "seed": int(seed),
        "world": world_meta(placed, world_seed if world_seed is not None else spec.world_seed),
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
            "drift": drift,
            "heading_drift": heading_drift,
            "junction_sd": junction_sd,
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


def world_meta(placed: PlacedWorld, world_seed) -> dict:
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
