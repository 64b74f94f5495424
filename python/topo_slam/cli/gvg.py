"""``topo-slam gvg MAP --out DIR``: an occupancy-grid map -> world file and figure."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from topo_slam import argtypes
from topo_slam.cli.common import PROG, command_parser, fail
from topo_slam.gvg import DEFAULTS, build_gvg
from topo_slam.io.world_file import save_world

__all__ = ["add_parser", "run"]


# The extraction's parameters (topo_slam.gvg.extract_gvg keywords): metavar, help.
_PARAMETERS = {
    "robot_radius": ("M", "opening radius: gaps narrower than twice this are closed"),
    "min_spur": ("M", "dead-end edges shorter than this are removed"),
    "speck_area": ("M2", "obstacle islands smaller than this (square metres) are filled"),
    "merge_distance": ("M", "merge junctions joined by an edge shorter than this (0: off)"),
}


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = command_parser(
        subparsers,
        "gvg",
        help="extract the Voronoi graph of an occupancy-grid map as a world file",
        description=(
            "Read a ROS map_server map (YAML beside a PGM/PNG image) or a plain image,"
            " clean its free space, extract its Generalized Voronoi Graph as an"
            " edge-ordered map (rotation system; edge feature: length in m, vertex"
            " feature: clearance in m) and write it as DIR/NAME.world.json"
            " (docs/world-format.md) with a figure DIR/NAME.gvg.png."
        ),
    )
    p.add_argument("map", metavar="MAP", help="map_server YAML file, or an image")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    for name, (metavar, text) in _PARAMETERS.items():
        p.add_argument(
            "--" + name.replace("_", "-"),
            type=argtypes.nonnegative_float,
            default=DEFAULTS[name],
            metavar=metavar,
            help=text,
        )
    p.add_argument(
        "--resolution",
        type=argtypes.positive_float,
        default=None,
        metavar="M",
        help="metres per pixel of a plain image (a YAML file gives its own)",
    )
    p.add_argument("--no-figure", action="store_true", help="write the world file only")
    p.set_defaults(run=run)
    return p


def _format_degrees(hist: dict) -> str:
    return " ".join(f"{d}:{n}" for d, n in sorted(hist.items()))


def run(args: argparse.Namespace) -> int:
    """Run ``topo-slam gvg``; returns the exit code (0 ok, 1 error)."""
    prog = f"{PROG} gvg"
    out = sys.stdout
    map_path = Path(args.map)
    try:
        gvg = build_gvg(
            map_path,
            resolution=args.resolution,
            **{name: getattr(args, name) for name in _PARAMETERS},
        )
    except (OSError, ValueError, ImportError) as exc:
        return fail(prog, exc)
    outdir = Path(args.out)
    try:
        outdir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return fail(prog, f"cannot create {outdir}: {exc}")
    stem = map_path.stem
    st = gvg.stats()
    assert gvg.free is not None  # an extracted map has its grid
    h, w = gvg.free.shape
    print(
        f"map: {map_path} ({w} x {h} px, {gvg.resolution:g} m/px,"
        f" {gvg.source.get('mode', 'trinary')})",
        file=out,
    )
    print(
        f"gvg: {st['vertices']} vertices, {st['edges']} edges, {st['loops']} loops,"
        f" {st['parallel_edges']} parallel edges, {st['self_loops']} self-loops"
        f" ({gvg.info.get('extraction_seconds', 0.0):.2f} s)",
        file=out,
    )
    print(f"degrees: {_format_degrees(st['degrees'])}", file=out)
    print(
        f"edge length: total {st['total_length']:.1f} m, mean {st['mean_length']:.2f} m;"
        f" mean clearance {st['mean_clearance']:.2f} m",
        file=out,
    )
    if gvg.repaired:
        print(
            f"order: {len(gvg.repaired)} junction(s) where the directions at the clearance"
            " radius disagreed with the skeleton; the skeleton's order was kept",
            file=out,
        )
    world_path = outdir / f"{stem}.world.json"
    try:
        save_world(world_path, gvg)
    except OSError as exc:
        return fail(prog, f"cannot write {world_path}: {exc}")
    print(f"wrote {world_path}", file=out)
    if not args.no_figure:
        fig_path = outdir / f"{stem}.gvg.png"
        try:
            from topo_slam.plot.gvg import plot_gvg

            ax = plot_gvg(
                gvg, title=f"{stem}: GVG ({st['vertices']} vertices, {st['loops']} loops)"
            )
            ax.figure.savefig(fig_path, dpi=150, bbox_inches="tight")
        except ImportError as exc:
            return fail(prog, f"no figure: {exc} (or pass --no-figure)")
        except OSError as exc:
            return fail(prog, f"cannot write {fig_path}: {exc}")
        print(f"wrote {fig_path}", file=out)
    return 0
