"""Evidence for issue 6: tracker configurations compared on GVG-like Voronoi worlds.

Every run: a world of ``topo_slam.experiments.evidence_world`` (Voronoi sites in a
rectangle, corridor lengths rounded to 1 m, two vertex features: clearance and the
distance to the fourth-nearest site), a walk without immediate reversal, noise sd 0.1 on
every component (the tracker is given the true variances). Per case and configuration it
prints how often the truth is the most probable map at the end, how often it survived,
which test first removed it, how often the ``max_hypotheses`` bound cut leaves, peak
leaves and wall time per run, as the Markdown table of ``docs/evidence.md``.

Configurations whose options the installed engine does not accept yet (``revival``,
``likelihood``) are left out with the engine's message, so the same command gives the
whole table once they exist.

    python studies/evidence.py                      # cases a, b, c, b-dense, c-dense
    python studies/evidence.py --cases a --configs paper tau=1e-9 --seeds 5
    python studies/evidence.py --csv runs.csv       # also every run's row
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import os
import platform
import sys
import time
from dataclasses import replace

import topo_slam
from topo_slam import experiments as ex


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    mem = ""
    try:
        pages = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        mem = f", {pages / 2**30:.0f} GiB"
    except (ValueError, OSError, AttributeError):
        pass
    return (
        f"{platform.system()} {platform.machine()}, {cpu}, {os.cpu_count()} cores{mem};"
        f" Python {platform.python_version()}, topo_slam {topo_slam.__version__}"
    )


def engine_build() -> str:
    """The engine module's file and the start of its SHA-256 (which build ran)."""
    from topo_slam import _core

    with open(_core.__file__, "rb") as f:
        digest = hashlib.sha256(f.read()).hexdigest()[:12]
    return f"{os.path.basename(_core.__file__)} sha256 {digest}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    ap.add_argument(
        "--cases",
        nargs="+",
        default=list(ex.EVIDENCE_CASES),
        choices=list(ex.EVIDENCE_CASES),
        help="which cases",
    )
    ap.add_argument(
        "--configs",
        nargs="+",
        default=list(ex.EVIDENCE_CONFIGS),
        choices=list(ex.EVIDENCE_CONFIGS),
        help="which tracker configurations",
    )
    ap.add_argument("--seeds", type=int, default=None, help="seeds per case (default: the case's)")
    ap.add_argument(
        "--size",
        type=float,
        nargs=2,
        metavar=("W", "H"),
        default=None,
        help="another rectangle (m) for every chosen case",
    )
    ap.add_argument(
        "--features",
        type=int,
        choices=(1, 2),
        default=None,
        help="vertex features for every chosen case (1: the clearance alone)",
    )
    ap.add_argument(
        "--limit", type=int, default=ex.EVIDENCE_LIMIT, help="max_hypotheses (keep best)"
    )
    ap.add_argument("--workers", type=int, default=2, help="processes")
    ap.add_argument("--csv", default=None, help="write every run's row to this CSV file")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)
    if args.limit <= 0:
        ap.error("--limit must be positive")
    if args.seeds is not None and args.seeds <= 0:
        ap.error("--seeds must be positive")
    if args.size is not None and min(args.size) <= 0:
        ap.error("--size must be positive")
    cases = []
    for name in args.cases:
        case = ex.EVIDENCE_CASES[name]
        if args.size is not None:
            case = replace(case, size=tuple(args.size))
        if args.features is not None:
            case = replace(case, features=args.features)
        if case != ex.EVIDENCE_CASES[name]:  # say so in the table
            w, h = case.size
            case = replace(case, name=f"{name} [{w:g} x {h:g} m, {case.features}f]")
        if args.seeds is not None:
            case = replace(case, seeds=args.seeds)
        cases.append(case)

    print(f"machine: {machine()}")
    print(f"engine: {engine_build()}")
    print(f"command: python studies/evidence.py {' '.join(sys.argv[1:] if argv is None else argv)}")
    print()
    print("cases:")
    for case in cases:
        print(f"- {case.name}: {case.describe()}")
    print(f"bound: max_hypotheses={args.limit}, on_limit=keep_best, for every configuration")
    _, skipped = ex.evidence_specs(cases[:1], args.configs, seeds=1, limit=args.limit)
    for config, reason in skipped.items():
        print(
            f"skipped {config}: the installed engine refuses {ex.EVIDENCE_CONFIGS[config]}"
            f" ({reason})"
        )
    rows: list[dict] = []
    case_time = {}
    for case in cases:  # one case at a time, so each case's wall time is its own
        t0 = time.perf_counter()
        r, _ = ex.evidence_sweep(
            [case],
            args.configs,
            limit=args.limit,
            max_workers=args.workers,
            progress=not args.no_progress,
        )
        case_time[case.name] = time.perf_counter() - t0
        rows.extend(r)
    print()
    print(ex.format_evidence_table(ex.evidence_table(rows)))
    print()
    print(
        "elapsed per case ("
        + f"{args.workers} worker processes): "
        + ", ".join(f"{k} {v:.1f} s" for k, v in case_time.items())
    )
    if args.csv:
        keys = list(dict.fromkeys(k for r in rows for k in r))
        with open(args.csv, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=keys)
            w.writeheader()
            w.writerows(rows)
        print(f"wrote {args.csv}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
