"""Evidence for issue 12: the map priors, the predictive likelihood with priors fitted to
the world, and bounded-mass pruning, against the paper's settings on the same seeds.

Every run: a world of ``topo_slam.experiments.evidence_world`` in the dense 4 m x 3 m
rectangle (corridor lengths rounded to 1 m, so nearly every corridor reads 1 m; two vertex
features: clearance and the distance to the fourth-nearest site), a walk without
immediate reversal, noise sd 0.1 on every component (the tracker is given the true
variances). Seed ``s`` fixes world ``s``, its start and its walk, for every configuration.

Per case and configuration it prints how often the truth is the most probable map at the
end, how often it survived, and how each failed run failed:

- **search error**: the truth was pruned (or tracking was lost), yet the model scores it
  above the best map found (``truth_score`` against the best leaf's
  ``log_likelihood + log_prior``): a better search would have found it;
- **model error**: a map found scores at least as high as the truth: the model itself
  prefers a wrong map.

    python studies/calibrated.py                 # every case and configuration but 10^6 leaves
    python studies/calibrated.py --cases p28 --configs paper recommended --seeds 10
    python studies/calibrated.py --csv runs.csv          # also every run's row
    python studies/calibrated.py --cases p56 --configs recommended --first-seed 40  # held out
    python studies/calibrated.py --cases p56 --configs recommended --only 4 7   # two seeds
"""

from __future__ import annotations

import argparse
import os
import warnings
from dataclasses import dataclass

import numpy as np
from _runs import RECOMMENDED_1E9, outcome_cells, run_study

from topo_slam import presets
from topo_slam.experiments import evidence_walk, evidence_world, run_tracker
from topo_slam.experiments.truth_score import truth_score
from topo_slam.priors import fit_priors

SD = 0.1
LIMIT = 20_000


@dataclass(frozen=True)
class Case:
    name: str
    sites: int
    steps: int
    seeds: int


# Sites chosen so that the median world has 14, 28 and 56 places (seeds 0-39).
CASES = {
    c.name: c
    for c in (Case("p14", 13, 500, 40), Case("p28", 24, 300, 40), Case("p56", 43, 500, 40))
}

# TopoSlam keywords over the paper's defaults; "world priors" marks configurations whose
# predictive priors are fitted to the run's own world (topo_slam.priors.fit_priors).
CONFIGS: dict[str, dict] = {
    "paper": {},
    "gate=25 tau=1e-9": {"gate": 25.0, "posterior_threshold": 1e-9},
    "gate=25 tau=1e-9 revival=10^4+collapse=4": {
        "gate": 25.0,
        "posterior_threshold": 1e-9,
        "revival": 10_000,
        "collapse": 4.0,
    },
    "prior=arrival": {"gate": 25.0, "posterior_threshold": 1e-9, "prior": "arrival"},
    "predictive, world priors": {
        "gate": 25.0,
        "posterior_threshold": 1e-9,
        "likelihood": "predictive",
        "world priors": True,
    },
    "predictive, world priors, prior=none": {
        "gate": 25.0,
        "posterior_threshold": 1e-9,
        "likelihood": "predictive",
        "prior": "none",
        "world priors": True,
    },
    "predictive, world priors, prior=arrival": {
        "gate": 25.0,
        "posterior_threshold": 1e-9,
        "likelihood": "predictive",
        "prior": "arrival",
        "world priors": True,
    },
    "predictive, fitted priors, prior=none": {
        "gate": 25.0,
        "posterior_threshold": 1e-9,
        "likelihood": "predictive",
        "prior": "none",
    },
    "prune_mass=1e-6 tau=1e-12": {"gate": 25.0, "posterior_threshold": 1e-12, "prune_mass": 1e-6},
    # The predictive likelihood without a map prior, searched as the recommended preset.
    "predictive, world priors, prior=none, tau=1e-20 limit=10^5": {
        "gate": 25.0,
        "posterior_threshold": 1e-20,
        "max_hypotheses": 100_000,
        "likelihood": "predictive",
        "prior": "none",
        "world priors": True,
    },
    "predictive, fitted priors, prior=none, tau=1e-20 limit=10^5": {
        "gate": 25.0,
        "posterior_threshold": 1e-20,
        "max_hypotheses": 100_000,
        "likelihood": "predictive",
        "prior": "none",
    },
    "gate=25 tau=1e-9 limit=10^5": RECOMMENDED_1E9,
    "recommended": dict(presets["recommended"]),
    # The face test with the shortest face of the run's own world (docs/model.md 8.14).
    "recommended, world min_face": {**presets["recommended"], "world faces": True},
    # The same with ten times the leaves (studies/rank_bound.py: the failures above need
    # more). The truth is looked for at the end only: finding it among 10^6 leaves at every
    # step would build most of their maps.
    "recommended, world min_face, limit=10^6": {
        **presets["recommended"],
        "max_hypotheses": 1_000_000,
        "world faces": True,
        "track truth": False,
    },
}


def setup(case: Case, config: str, seed: int):
    """``(world, walk, noise, options, track_truth)`` of one run: the configuration's
    markers ("world priors", "world faces", "track truth") turned into options."""
    world = evidence_world(seed, case.sites, (4.0, 3.0), 1.0, 2).world
    walk = evidence_walk(world, seed, case.steps)
    var = SD**2
    noise = {"edge_noise": var, "vertex_noise": np.full(world.vertex_dim, var)}
    options = dict(CONFIGS[config])
    if options.pop("world priors", False):
        options.update(fit_priors(world, **noise))
    if options.pop("world faces", False):
        options["min_face"] = min(world.face_lengths())
    track_truth = "until_lost" if options.pop("track truth", True) else False
    options.setdefault("max_hypotheses", LIMIT)
    return world, walk, noise, options, track_truth


def run_one(job: tuple[Case, str, int]) -> dict:
    case, config, seed = job
    world, walk, noise, options, track_truth = setup(case, config, seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        record, slam = run_tracker(world, walk, **noise, options=options, track_truth=track_truth)
    s = record.summary()
    row = {"case": case.name, "config": config, "seed": seed, "places": world.num_vertices}
    row.update(
        {
            k: s[k]
            for k in (
                "best_is_truth",
                "truth_survived",
                "truth_lost_step",
                "truth_lost_by",
                "peak_leaves",
                "wall_time",
            )
        }
    )
    row["failure"] = ""
    if not s["best_is_truth"]:
        done = s["steps_done"]
        t_ll, t_lp = truth_score(world, walk, options, steps=done, **noise)
        best = slam.best()
        found = best.log_likelihood + best.log_prior
        lost = not s["truth_survived"]
        row["failure"] = "search" if lost and t_ll + t_lp > found else "model"
    return row


def table(rows: list[dict]) -> str:
    keys = sorted(
        {(r["case"], r["config"]) for r in rows}, key=lambda k: (k[0], list(CONFIGS).index(k[1]))
    )
    out = [
        "| case | configuration | truth most probable | truth survived | search errors"
        " | model errors | peak leaves (median / max) | time per run (median, s) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for case, config in keys:
        rs = [r for r in rows if r["case"] == case and r["config"] == config]
        c = outcome_cells(rs, "wall_time")
        out.append(
            f"| {case} | {config} | {c['best']} | {c['survived']} | {c['search']} | {c['model']}"
            f" | {c['peaks']} | {c['seconds']} |"
        )
    return "\n".join(out)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    # The 10^6-leaf configuration takes minutes a run: only when asked for.
    default = [c for c in CONFIGS if not c.endswith("limit=10^6")]
    p.add_argument(
        "--configs",
        nargs="+",
        default=default,
        choices=list(CONFIGS),
        help="(default: all but the 10^6-leaf one)",
    )
    p.add_argument("--seeds", type=int, help="seeds per case (default: the case's)")
    p.add_argument("--first-seed", type=int, default=0, help="the first seed (default 0)")
    p.add_argument("--only", type=int, nargs="+", help="only these seeds (of every case)")
    p.add_argument("--workers", type=int, default=os.cpu_count())
    p.add_argument("--csv", help="also write every run's row here")
    args = p.parse_args()

    def seeds(case: Case) -> list[int]:
        if args.only:
            return args.only
        return list(range(args.first_seed, args.first_seed + (args.seeds or case.seeds)))

    jobs = [
        (CASES[c], config, seed)
        for c in args.cases
        for config in args.configs
        for seed in seeds(CASES[c])
    ]
    run_study(run_one, jobs, workers=args.workers, csv_path=args.csv, table=table)


if __name__ == "__main__":
    main()
