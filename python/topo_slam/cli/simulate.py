"""``topo-slam simulate --out LOG``: write a simulated measurement log with ground truth.

The walk goes through the built-in office floor, or through any world file with
``--world FILE`` (what ``topo-slam gvg`` writes, ``docs/world-format.md``), so that a real
building's graph can be walked and then tracked with ``topo-slam run``. With ``--drift`` and
``--junction-sd`` the log also carries odometry and junction angles, simulated along the
world's drawing (docs/model.md 8.10, 8.11).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from topo_slam import argtypes
from topo_slam.cli.common import (
    PROG,
    add_sensor_flags,
    add_walk_flags,
    command_parser,
    fail,
    log_path,
)
from topo_slam.io.logs import MeasurementLog, from_walk, write_log
from topo_slam.io.world_file import load_world
from topo_slam.simulation import POLICIES, World, default_placed_world, make_walk
from topo_slam.simulation.odometry import check_drift

__all__ = ["add_parser", "run", "simulate_log"]


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = command_parser(
        subparsers,
        "simulate",
        help="write a simulated measurement log of the built-in office floor or a world file",
        description=(
            "Simulate a random walk through the built-in office floor"
            " (simulation.default_world()), or through the world of a world file with"
            " --world (what `topo-slam gvg` writes, docs/world-format.md), and write it as"
            " a measurement log with ground truth (.jsonl or .npz by the suffix of LOG,"
            " docs/log-format.md). The log's meta records the noise variances, which"
            " `topo-slam run` then uses by default. With --p-slip the robot sometimes"
            " takes a wrong turn; the ground truth records it (per step 'slip'). With"
            " --drift the log carries the robot's odometry (pose and distance counter on"
            " arrival at every place) integrated along the corridors with that drift, with"
            " --junction-sd the angles between the corridors at every place (the world file"
            " must have its drawing). Exit status: 0 done, 1 unreadable world file, a world"
            " without a drawing for --drift/--junction-sd, or cannot write, 2 bad arguments."
        ),
    )
    add_walk_flags(p, steps=200, policies=POLICIES)
    add_sensor_flags(p, modelled=False)
    p.add_argument(
        "--seed", type=argtypes.int_at_least(0), default=0, help="seed of numpy.random.default_rng"
    )
    p.add_argument(
        "--out", required=True, type=log_path, metavar="LOG", help="log file, .jsonl or .npz"
    )
    p.add_argument(
        "--world",
        metavar="FILE",
        default=None,
        help="walk the world of this world file instead of the built-in office floor",
    )
    p.add_argument(
        "--start", type=argtypes.int_at_least(0), default=0, help="the vertex the walk starts at"
    )
    p.add_argument(
        "--p-slip",
        type=argtypes.probability,
        default=0.0,
        metavar="P",
        help="probability of a wrong turn per step, in [0, 1): the robot reports the"
        " intended u but leaves by a neighbouring corridor (recorded in the ground truth)",
    )
    p.set_defaults(run=run)
    return p


def simulate_log(
    steps: int,
    seed: int,
    *,
    edge_sd=0.1,
    vertex_sd=0.1,
    policy="no_reversal",
    p_slip=0.0,
    world: World | None = None,
    world_name: str = "default",
    start: int = 0,
    geometry=None,
    drift: float | None = None,
    heading_drift: float | None = None,
    junction_sd: float | None = None,
) -> MeasurementLog:
    """The log ``topo-slam simulate`` writes: a walk (``simulation.make_walk``) in
    ``world`` (default: the built-in office floor, with its drawing) from vertex ``start``,
    with its truth.

    ``p_slip > 0`` simulates wrong turns and records it in ``meta.p_slip``; with
    ``p_slip == 0`` the log is as without the option. ``drift`` / ``heading_drift`` and
    ``junction_sd`` add odometry and junction angles along ``geometry`` (the world's
    drawing, as ``simulation.random_walk`` takes it), recorded in ``meta.odometry_drift``
    ``[drift, heading_drift]`` and ``meta.junction_sd``; without them the log is as
    before."""
    if world is None:
        placed = default_placed_world()
        world, geometry = placed.world, placed if geometry is None else geometry
    walk = make_walk(
        world,
        steps,
        np.random.default_rng(seed),
        policy=policy,
        start=start,
        edge_sd=edge_sd,
        vertex_sd=vertex_sd,
        p_slip=p_slip,
        geometry=geometry,
        drift=drift,
        heading_drift=heading_drift,
        junction_sd=junction_sd,
    )
    meta = {
        "source": "topo-slam simulate",
        "world": world_name,
        "steps": steps,
        "seed": seed,
        "policy": policy,
        "edge_sd": edge_sd,
        "vertex_sd": vertex_sd,
        "edge_noise": edge_sd**2,
        "vertex_noise": vertex_sd**2,
    }
    if start:
        meta["start"] = start
    if p_slip:
        meta["p_slip"] = p_slip
    if drift is not None:
        meta["odometry_drift"] = list(check_drift(drift, heading_drift, None)[:2])
    if junction_sd is not None:
        meta["junction_sd"] = junction_sd
    return from_walk(walk, meta)


def run(args: argparse.Namespace) -> int:
    """Run ``topo-slam simulate``; returns the exit code (0 ok, 1 error)."""
    prog = f"{PROG} simulate"
    world, geometry, where = None, None, "the default world"
    try:
        if args.world is not None:
            geometry = load_world(args.world)
            world = geometry.world
            where = f"{args.world} ({world.num_vertices} places, {world.num_edges} corridors)"
        log = simulate_log(
            args.steps,
            args.seed,
            edge_sd=args.edge_sd,
            vertex_sd=args.vertex_sd,
            policy=args.policy,
            p_slip=args.p_slip,
            world=world,
            world_name="default" if args.world is None else str(args.world),
            start=args.start,
            geometry=geometry,
            drift=args.drift,
            heading_drift=args.heading_drift,
            junction_sd=args.walk_junction_sd,
        )
    except (OSError, ValueError) as exc:
        return fail(prog, exc)
    try:
        write_log(args.out, log)
    except (OSError, ValueError) as exc:
        return fail(prog, f"cannot write {args.out}: {exc}")
    slipped = f", p_slip {args.p_slip:g}: {log.num_slips} wrong turns" if args.p_slip else ""
    sensed = ""
    if "odometry_drift" in log.meta:
        t, h = log.meta["odometry_drift"]
        sensed += f", odometry with drift {t:g} (heading {h:g})"
    if args.walk_junction_sd is not None:
        sensed += f", junction angles (sd {args.walk_junction_sd:g})"
    print(
        f"wrote {args.out}: {len(log)} steps in {where} (seed {args.seed}, policy"
        f" {args.policy}{slipped}{sensed}), with ground truth",
        file=sys.stdout,
    )
    return 0
