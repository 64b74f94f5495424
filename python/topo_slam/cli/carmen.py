"""``topo-slam carmen LOG --out DIR``: a robot's log -> grid, world, measurement log.

``topo_slam.robot.process_log`` behind a command line (docs/robot-logs.md). The command
is named ``carmen`` as issue 14 names it, and reads ROS 1/2 bags too (told by the path, as
``robot.read_recording`` does); ``robot`` is an alias, which reads better for a bag.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from topo_slam.cli.common import PROG, command_parser, describe_options
from topo_slam.robot.pipeline import BAG_SUFFIXES, process_log

__all__ = ["add_parser", "run"]

# The ROS bag reader's options (topo_slam.robot.rosbag.read_bag keywords): metavar, help.
_BAG_OPTIONS = {
    "scan_topic": ("TOPIC", "the sensor_msgs/LaserScan topic; without it, the bag's only one"),
    "odom_topic": ("TOPIC", "the nav_msgs/Odometry topic; without it, the bag's only one"),
    "map_frame": ("FRAME", "the tf frame of the corrected poses; without it, 'map'"),
}


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = command_parser(
        subparsers,
        "carmen",
        aliases=["robot"],
        help="a robot's laser log (CARMEN or ROS bag) -> grid, world and measurement log",
        description=(
            "Read a robot's log of raw odometry and laser scans with the poses a SLAM run"
            " corrected: a CARMEN log (plain or .gz) or a ROS 1/2 bag (a .bag, .db3 or"
            " .mcap file, or a ROS 2 bag folder). Write, for a log NAME: the occupancy grid"
            " by ray casting (DIR/NAME.yaml + NAME.pgm, a map_server map), its Voronoi graph"
            " (DIR/NAME.world.json), the route driven on it as a measurement log with its"
            " ground truth and the tracker options recommended for it (DIR/NAME.jsonl, which"
            " `topo-slam run` tracks with those options), a figure of the route"
            " (DIR/NAME.route.png) and the summary printed (DIR/NAME.summary.json)."
            " docs/robot-logs.md. Exit status: 0 done, 1 unreadable or unusable log or"
            " unwritable DIR, 2 bad arguments."
        ),
    )
    p.add_argument("log", metavar="LOG", help="CARMEN log or ROS bag")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    p.add_argument("--no-figure", action="store_true", help="no DIR/NAME.route.png")
    p.add_argument("--no-progress", action="store_true", help="no progress bars on stderr")
    bag = p.add_argument_group("ROS bags")
    for name, (metavar, text) in _BAG_OPTIONS.items():
        bag.add_argument("--" + name.replace("_", "-"), metavar=metavar, help=text)
    p.set_defaults(run=run, usage_error=p.error)
    return p


def is_bag(path: Path) -> bool:
    """A ROS bag (a folder, or a bag file's suffix), as ``robot.read_recording`` reads it."""
    return path.is_dir() or path.suffix.lower() in BAG_SUFFIXES


def _read_line(rec: dict, distance: float) -> str:
    if rec["format"] == "rosbag":
        what = (
            f"ROS bag, {rec['scans']} scans on {rec['scan_topic']}, {rec['odometry_readings']}"
            f" odometry readings on {rec['odom_topic']}, corrected by {rec['corrected']}"
        )
    else:
        what = (
            f"CARMEN, {rec['scans']} {rec['laser']} scans, {rec['odometry_readings']}"
            f" odometry readings ({rec['odometry']}, {rec['rebasings']} re-basings)"
        )
    return f"{what}, {distance:.1f} m driven"


def _noise_line(kind: str, n: dict) -> str:
    short = f", {n['short_readings']} short" if "short_readings" in n else ""
    if not n["revisits"]:  # nothing to estimate from: the recommended variance is a guess
        return f"{kind} no revisit{short}"
    return (
        f"{kind} sd {n['sd']:.3g} m over {n['revisits']} revisits (robust {n['robust_sd']:.3g},"
        f" outliers {n['outlier_rate']:.0%}{short}; mixture {n['mixture_sd']:.3g}, weight"
        f" {n['mixture_weight']:.2f}; bias vs the graph {n['bias_vs_map']:+.3g})"
    )


def run(args: argparse.Namespace) -> int:
    """Run ``topo-slam carmen``; returns the exit code. Errors (``OSError`` for a missing
    file or an unwritable DIR, ``ValueError`` for a bad log, ``ImportError`` without
    rosbags) reach the command line's one error printer."""
    out = sys.stdout
    path = Path(args.log)
    reader = {k: getattr(args, k) for k in _BAG_OPTIONS if getattr(args, k) is not None}
    if reader and not is_bag(path):
        flags = ", ".join("--" + k.replace("_", "-") for k in reader)
        args.usage_error(f"{flags}: for ROS bags only; {path} is read as a CARMEN log")
    summary = process_log(
        path,
        Path(args.out),
        progress=not args.no_progress,
        reader=reader,
        figure=not args.no_figure,
    )
    files, st, g = summary["files"], summary["route"], summary["gvg"]
    grid = summary["grid"]
    print(f"log: {path}: {_read_line(summary['recording'], summary['distance_m'])}", file=out)
    print(
        f"grid: {grid['width']} x {grid['height']} cells of {grid['resolution']:g} m"
        f" -> {files['map']}",
        file=out,
    )
    print(
        f"gvg: {g['vertices']} places, {g['edges']} corridors, {g['loops']} loops"
        f" -> {files['world']}",
        file=out,
    )
    print(
        f"route: {st['places']} places visited, {st['steps']} steps, {st['revisits']}"
        f" revisits, {st['excursions']} excursions folded",
        file=out,
    )
    print(f"noise: {_noise_line('z_e', summary['noise']['edge'])}", file=out)
    print(f"noise: {_noise_line('z_v', summary['noise']['vertex'])}", file=out)
    tracker = summary["tracker"]
    print(
        f"recommended: edge_noise {tracker['edge_noise']:.4g}, vertex_noise"
        f" {tracker['vertex_noise']:.4g}, {describe_options(tracker)}",
        file=out,
    )
    print(f"wrote {files['log']} ({st['steps']} steps with ground truth)", file=out)
    if files["figure"] is not None:
        print(f"wrote {files['figure']}", file=out)
    summary_path = Path(args.out) / f"{summary['name']}.summary.json"
    print(f"wrote {summary_path} ({summary['seconds']['total']:.1f} s)", file=out)
    print(f"next: {PROG} run {files['log']} --out RESULTS", file=out)
    return 0
