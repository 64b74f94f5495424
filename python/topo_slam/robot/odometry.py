"""The raw odometry calibrated against the drive's corrected poses, for the drift term.

docs/model.md 8.10 scores the odometry as a zero-mean random walk per metre. A wheeled
robot's odometry also has *systematic* errors (docs/robot-logs.md, *Odometry
calibration*): a heading bias per metre driven (wheels of unequal size: 0.054 rad/m on the
Intel log, 27 rad over its 500 m), a scale on the rotation and one on the distance. Left
in, they make the revisits' residuals grow with the loop, the fitted drift absorbs them
(sigma_theta 0.2 rad/sqrt(m) on Intel) and the drift term then cannot tell places 20 m
apart. And the wheels sometimes slip: a few scan intervals where they and the laser
disagree far beyond the noise, an error that every revisit spanning it carries.

``calibrate_odometry`` fits the three systematic terms from the log itself, as any robot's
odometry calibration does: per scan interval the raw increment and the corrected one (the
SLAM's poses, which the grid and the route use too), summed over windows of ``window``
metres of motion (distance plus one metre per radian turned: a single interval is too
short, its raw rotation's own noise biases the fit), the heading discrepancy regressed on
the forward distance and the rotation, the distance scale from the windows' chords, with
windows beyond 5 robust sd left out (three rounds).

A *slip* is a scan interval whose heading or translation discrepancy, after the
calibration, exceeds ``slip`` robust sd (MAD) of the intervals with motion; a *fault* a
stretch whose discrepancy exceeds 5 robust sd of all stretches of its length (the fit's own
cut: the wheels off for metres or through a corner, each interval within the noise), at
every length from ``window`` down to ``finest``, halving while a window holds at least
three scan intervals, in two sets of windows half a window apart. Their readings take the
corrected trajectory's increments (the laser's motion where the wheels failed). Three
numbers for the whole drive and the repaired stretches (0 to 5.2 % of the distance on
the three logs, 0 to 8.6 % of the rotation) are all the corrected poses give the odometry;
everything else is the wheels'.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from topo_slam.robot.recording import Recording, between, integrate, wrap_angle

__all__ = ["CALIBRATION_DEFAULTS", "calibrate_odometry"]

CALIBRATION_DEFAULTS = {
    "window": 5.0,  # m of motion (distance + 1 m per radian) per window of the fit
    "slip": 6.0,  # robust sd beyond which a scan interval is a slip; None: no repairs
    "finest": 0.5,  # m of motion: no fault window shorter; None: the fit's window only
}

_MAD = 1.4826
_ROUNDS = 3
_KEEP = 5.0  # robust sd: windows beyond are faults, not calibration
# Below any odometry's resolution (rad, m): a spread this small is rounding, as when the
# corrected poses are the raw odometry itself.
_FLOOR = 1e-6
# A scan interval with less motion than this (m forward, rad turned) is the robot standing
# still: left out of the slips' noise scale.
_STILL_M, _STILL_RAD = 1e-3, 1e-3
# A fault window holds at least this many scan intervals at the median: a shorter one is
# a single interval's, the slips' test.
_MIN_INTERVALS = 3
# Rotations per scan interval that agree to this (rad) are one and the same measurement.
_SAME_RAD = 1e-9
# Repairs beyond this share of the distance driven are warned about (5.2 % on Freiburg
# 079, the most of the three logs): the odometry would then be mostly the corrected
# trajectory's.
_REPAIRED_WARN = 0.10


def _check(params: dict) -> dict:
    unknown = set(params) - set(CALIBRATION_DEFAULTS)
    if unknown:
        raise TypeError(f"calibrate_odometry got unknown parameters {sorted(unknown)}")
    p = {**CALIBRATION_DEFAULTS, **params}

    def positive(v) -> bool:
        ok = isinstance(v, (int, float)) and not isinstance(v, bool)
        return ok and math.isfinite(v) and v > 0

    if not positive(p["window"]):
        raise ValueError(f"window must be a finite number > 0, got {p['window']!r}")
    if p["finest"] is not None and not positive(p["finest"]):
        raise ValueError(f"finest must be a finite number > 0 or None, got {p['finest']!r}")
    if p["slip"] is not None and not positive(p["slip"]):
        raise ValueError(f"slip must be a finite number > 0 or None, got {p['slip']!r}")
    return p


def _motion(raw: np.ndarray) -> np.ndarray:
    """Per scan interval, its motion: distance plus one metre per radian turned."""
    return np.hypot(raw[:, 0], raw[:, 1]) + np.abs(raw[:, 2])


def _windows(raw: np.ndarray, window: float, shift: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """``(first, last)``: window ``i`` holds the scan intervals ``first[i] .. last[i] - 1``
    (poses ``first[i] .. last[i]``), ``window`` metres of motion each, their boundaries
    ``shift`` metres on from the start's."""
    group = ((np.cumsum(_motion(raw)) + shift) // window).astype(np.int64)
    starts = np.unique(group)
    first = np.searchsorted(group, starts, side="left")
    last = np.searchsorted(group, starts, side="right")
    return first, last


def _fault_widths(window: float, finest: float | None, interval: float) -> list[float]:
    """The fault windows' lengths, longest first: ``window`` halved while it stays at least
    ``finest`` and ``_MIN_INTERVALS`` scan intervals of median motion ``interval``
    (``window`` alone when ``finest`` is None or larger)."""
    widths = [window]
    least = max(finest, _MIN_INTERVALS * interval) if finest is not None else math.inf
    while widths[-1] / 2 >= least:
        widths.append(widths[-1] / 2)
    return widths


def _fit(raw, corrected, odo, poses, first, last):
    """``(heading_per_m, turn_scale, distance_scale, kept)`` from the scan intervals' raw
    (summed over their readings) and corrected increments, summed over the windows
    ``first``/``last``, and the raw and corrected poses per scan ``odo``, ``poses`` (see
    the module docstring)."""
    e = wrap_angle(corrected[:, 2] - raw[:, 2])
    sums = np.cumsum(np.vstack([np.zeros((1, 3)), np.stack([e, raw[:, 0], raw[:, 2]], 1)]), 0)
    heading, forward, turn = (sums[last] - sums[first]).T
    a = np.stack([forward, turn], axis=1)
    keep = np.ones(len(first), dtype=bool)
    coef = np.zeros(2)
    for _ in range(_ROUNDS):
        if keep.sum() < 3:
            return 0.0, 0.0, 1.0, int(keep.sum())
        coef = np.linalg.lstsq(a[keep], heading[keep], rcond=None)[0]
        res = np.abs(heading - a @ coef)
        keep = res <= _KEEP * max(_MAD * float(np.median(res[keep])), _FLOOR)
    # Chords: the windows' displacements, whose lengths do not depend on either frame.
    d_raw = np.hypot(*between(odo[first], odo[last])[:, :2].T)[keep]
    d_cor = np.hypot(*between(poses[first], poses[last])[:, :2].T)[keep]
    scale = float(np.sum(d_cor * d_raw) / np.sum(d_raw**2)) if np.any(d_raw > 0) else 1.0
    return float(coef[0]), float(coef[1]), scale, int(keep.sum())


def _beyond(err: np.ndarray, k: float, among: np.ndarray | None = None) -> np.ndarray:
    """``err > k`` robust sd (MAD about 0) of ``err[among]`` (all of it by default, or
    when ``among`` selects nothing)."""
    sample = err[among] if among is not None and among.any() else err
    return err > k * max(_MAD * float(np.median(sample)), _FLOOR)


def _errors(odo: np.ndarray, poses: np.ndarray, first, last) -> tuple[np.ndarray, np.ndarray]:
    """The heading and translation discrepancies of the odometry poses ``odo`` against the
    corrected ``poses`` (one per scan) from ``first`` to ``last``."""
    a, b = between(odo[first], odo[last]), between(poses[first], poses[last])
    return np.abs(wrap_angle(b[:, 2] - a[:, 2])), np.hypot(*(b[:, :2] - a[:, :2]).T)


def calibrate_odometry(recording: Recording, **params) -> tuple[np.ndarray, dict]:
    """``(odometry (M, 3), info)``: ``recording``'s raw odometry with the systematic errors
    fitted on its scan intervals removed and its slips and faults repaired (module
    docstring), and what was done: ``heading_per_m`` (rad per metre forward),
    ``turn_scale`` (the corrected rotation is ``1 + turn_scale`` times the raw one),
    ``distance_scale``, ``windows`` / ``windows_kept`` (by the fit), ``slips`` (intervals
    repaired) of ``intervals``, ``faults`` (windows repaired, of every length; per length
    ``faults_by_width``, of ``fault_widths``), the distance driven and the rotation turned
    in the repaired stretches (``repaired_m`` of ``driven_m``, ``repaired_rad`` of
    ``turned_rad``), ``uncorrected`` (every interval's rotation the same in the raw and the
    corrected poses: the corrected poses are the odometry itself), and the parameters.
    Such a recording (a bag without a map frame) comes back unchanged, to rounding."""
    p = _check(params)
    poses = recording.poses
    inc = between(recording.odometry[:-1], recording.odometry[1:])
    # Per scan interval: the raw forward distance and rotation summed over its readings
    # (as the calibration applies), and the corrected increment.
    sums = np.vstack([np.zeros((1, 3)), np.cumsum(inc, axis=0)])[recording.scan_odom]
    raw = np.diff(sums, axis=0)
    corrected = between(poses[:-1], poses[1:])
    info = {
        "heading_per_m": 0.0,
        "turn_scale": 0.0,
        "distance_scale": 1.0,
        "windows": 0,
        "windows_kept": 0,
        "intervals": len(raw),
        "slips": 0,
        "faults": 0,
        "fault_widths": [],
        "faults_by_width": [],
        "repaired_m": 0.0,
        "driven_m": float(np.abs(raw[:, 0]).sum()),
        "repaired_rad": 0.0,
        "turned_rad": float(np.abs(raw[:, 2]).sum()),
        # Every interval's rotation the same in both: the corrected poses are the
        # odometry's own (a bag without a map frame), no SLAM run corrected them.
        "uncorrected": bool(np.all(np.abs(wrap_angle(corrected[:, 2] - raw[:, 2])) <= _SAME_RAD)),
        **p,
    }
    if len(raw) == 0:
        return recording.odometry.copy(), info
    first, last = _windows(raw, p["window"])
    odo = recording.odometry[recording.scan_odom]
    per_m, turn, scale, kept = _fit(raw, corrected, odo, poses, first, last)
    info.update(
        heading_per_m=per_m,
        turn_scale=turn,
        distance_scale=scale,
        windows=len(first),
        windows_kept=kept,
    )
    fixed = np.stack(
        [scale * inc[:, 0], scale * inc[:, 1], (1.0 + turn) * inc[:, 2] + per_m * inc[:, 0]],
        axis=1,
    )

    def chain() -> np.ndarray:
        return np.vstack([recording.odometry[:1], integrate(fixed, recording.odometry[0])])

    if p["slip"] is None:
        return chain(), info
    # The corrected trajectory's increments: the raw ones between scans, and at each
    # scan's reading the step onto its corrected pose.
    trajectory = recording.trajectory()
    laser = between(trajectory[:-1], trajectory[1:])
    repaired = np.zeros(len(raw), dtype=bool)  # per scan interval

    def repair(lo_scan: np.ndarray, hi_scan: np.ndarray) -> None:
        for a, b in zip(lo_scan.tolist(), hi_scan.tolist()):
            fixed[recording.scan_odom[a] : recording.scan_odom[b]] = laser[
                recording.scan_odom[a] : recording.scan_odom[b]
            ]
            repaired[a:b] = True

    steps = np.arange(len(raw))
    heading, shift = _errors(chain()[recording.scan_odom], poses, steps, steps + 1)
    # The noise's scale from the intervals with motion: a robot standing still half the
    # time has a median discrepancy of 0, which would make every moving interval a slip.
    moving = (np.abs(raw[:, 0]) > _STILL_M) | (np.abs(raw[:, 2]) > _STILL_RAD)
    slips = _beyond(heading, p["slip"], moving) | _beyond(shift, p["slip"], moving)
    repair(steps[slips], steps[slips] + 1)
    # A fault spread over a stretch (the wheels off for metres or through a corner, each
    # interval within the noise): the stretches beyond 5 robust sd of those of their own
    # length, the fit's cut, at every length from ``window`` down to ``finest`` (halving,
    # while a window holds a few intervals), each in two sets of windows half a window
    # apart (a fault across one set's boundary lies inside the other's). One length
    # dilutes a short fault in its window's noise (docs/robot-logs.md); the longest goes
    # first, as pieces of a long fault repaired first would leave the rest below the cut.
    # The noise scale is that of the windows not yet repaired (a repaired one's error is 0).
    interval = float(np.median(_motion(raw)[moving])) if moving.any() else math.inf
    widths = _fault_widths(p["window"], p["finest"], interval)
    by_width = []
    for width in widths:
        found = 0
        for offset in (0.0, width / 2):
            lo, hi = _windows(raw, width, offset)
            done = np.concatenate([[0], np.cumsum(repaired)])
            clean = done[hi] == done[lo]
            heading, shift = _errors(chain()[recording.scan_odom], poses, lo, hi)
            bad = _beyond(heading, _KEEP, clean) | _beyond(shift, _KEEP, clean)
            repair(lo[bad], hi[bad])
            found += int(bad.sum())
        by_width.append(found)
    info.update(
        slips=int(slips.sum()),
        faults=sum(by_width),
        fault_widths=widths,
        faults_by_width=by_width,
        repaired_m=float(np.abs(raw[repaired, 0]).sum()),
        repaired_rad=float(np.abs(raw[repaired, 2]).sum()),
    )
    if info["repaired_m"] > _REPAIRED_WARN * info["driven_m"]:
        warnings.warn(
            f"odometry calibration repaired {info['repaired_m']:.1f} m of "
            f"{info['driven_m']:.1f} m driven from the corrected poses: the odometry is "
            "then largely the corrected trajectory (pass slip=None to keep the wheels')",
            RuntimeWarning,
            stacklevel=2,
        )
    return chain(), info
