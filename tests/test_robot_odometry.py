"""The odometry calibration of robot logs (topo_slam.robot.odometry).

Independent source of truth: synthetic drives whose raw odometry is made from the true
motion with known systematic errors (a heading bias per metre, a rotation scale, a
distance scale), a slip in one scan interval, or a fault spread over metres: the
calibration must recover the three numbers, and the calibrated odometry the true motion
between scans.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from topo_slam.robot.odometry import calibrate_odometry
from topo_slam.robot.recording import Recording, between, integrate, wrap_angle

PER_M, TURN, SCALE = 0.05, -0.03, 0.97  # the corrected motion from the raw, as fitted


def _true_increments(n: int = 3000) -> np.ndarray:
    """0.1 m forward per reading, the turn rate varying (both ways), and spins on the spot."""
    t = np.arange(n)
    inc = np.zeros((n, 3))
    inc[:, 0] = 0.1
    inc[:, 2] = 0.04 * np.sin(t / 50.0) + 0.02 * np.sin(t / 13.0)
    spin = (t % 400) < 20
    inc[spin, 0] = 0.0
    inc[spin, 2] = 0.15
    return inc


def _raw_from_true(inc: np.ndarray) -> np.ndarray:
    """The raw increments whose calibration (PER_M, TURN, SCALE) gives ``inc``."""
    raw = inc.copy()
    raw[:, :2] = inc[:, :2] / SCALE
    raw[:, 2] = (inc[:, 2] - PER_M * raw[:, 0]) / (1.0 + TURN)
    return raw


def _recording(true_inc: np.ndarray, raw_inc: np.ndarray, every: int = 3) -> Recording:
    start = np.array([1.0, -2.0, 0.3])
    truth = np.vstack([start, integrate(true_inc, start)])
    frame = np.array([5.0, 7.0, -1.2])  # the odometry's own origin
    odometry = np.vstack([frame, integrate(raw_inc, frame)])
    scan_odom = np.arange(0, len(truth), every)
    return Recording(
        odom_times=np.arange(len(truth)) * 0.1,
        odometry=odometry,
        scan_times=scan_odom * 0.1,
        poses=truth[scan_odom],
        scan_odom=scan_odom,
        ranges=np.ones((len(scan_odom), 3)),
        angles=np.radians([-90.0, 0.0, 90.0]),
        max_range=80.0,
        source={"format": "synthetic"},
    )


def _motion_error(odometry: np.ndarray, rec: Recording) -> tuple[float, float]:
    """The largest heading and translation error of ``odometry``'s motion between
    consecutive scans against the corrected poses'."""
    o = odometry[rec.scan_odom]
    a, b = between(o[:-1], o[1:]), between(rec.poses[:-1], rec.poses[1:])
    heading = np.abs(wrap_angle(b[:, 2] - a[:, 2]))
    return float(heading.max()), float(np.hypot(*(b[:, :2] - a[:, :2]).T).max())


def test_systematic_errors_recovered():
    inc = _true_increments()
    rec = _recording(inc, _raw_from_true(inc))
    odometry, info = calibrate_odometry(rec)
    # The heading model is exact here (a linear fit of exact sums); the distance scale
    # comes from the windows' chords, which the raw heading error bends a little.
    assert info["heading_per_m"] == pytest.approx(PER_M, abs=1e-9)
    assert info["turn_scale"] == pytest.approx(TURN, abs=1e-9)
    assert info["distance_scale"] == pytest.approx(SCALE, abs=2e-3)
    assert info["windows_kept"] == info["windows"] > 50
    assert info["slips"] == 0 and info["faults"] == 0 and info["repaired_m"] == 0.0
    assert info["uncorrected"] is False
    heading, shift = _motion_error(odometry, rec)
    assert heading < 1e-9 and shift < 2e-3
    # Uncalibrated, the raw odometry is far off over the drive.
    raw_heading, _ = _motion_error(rec.odometry, rec)
    assert raw_heading > 100 * heading
    assert np.array_equal(odometry[0], rec.odometry[0])


def test_exact_odometry_comes_back_unchanged():
    inc = _true_increments()
    rec = _recording(inc, inc)  # the raw odometry a rigid motion of the truth
    odometry, info = calibrate_odometry(rec)
    assert abs(info["heading_per_m"]) < 1e-12 and abs(info["turn_scale"]) < 1e-12
    assert info["distance_scale"] == pytest.approx(1.0, abs=1e-12)
    assert info["slips"] == 0 and info["faults"] == 0
    assert info["uncorrected"] is True  # nothing the corrected poses add
    np.testing.assert_allclose(odometry, rec.odometry, atol=1e-9)


def _noisy(inc: np.ndarray, seed: int = 0) -> np.ndarray:
    """``inc`` with heading noise per reading (sd 2 mrad), so the spreads are not zero."""
    rng = np.random.default_rng(seed)
    out = inc.copy()
    out[:, 2] += rng.normal(0.0, 0.002, len(inc))
    return out


def test_a_slip_is_repaired():
    inc = _true_increments()
    raw = _raw_from_true(_noisy(inc))
    slipped = 1000  # reading 1000: the wheels turned 0.3 rad the robot did not
    raw[slipped, 2] += 0.3
    rec = _recording(inc, raw)
    interval = int(np.searchsorted(rec.scan_odom, slipped + 1)) - 1
    odometry, info = calibrate_odometry(rec)
    assert 1 <= info["slips"] <= 3 and info["faults"] == 0
    assert 0 < info["repaired_m"] < 1.0
    o = odometry[rec.scan_odom]
    got = between(o[interval], o[interval + 1])
    want = between(rec.poses[interval], rec.poses[interval + 1])
    np.testing.assert_allclose(got, want, atol=1e-9)  # the laser's motion there
    # Elsewhere the wheels' (calibrated) motion, within their noise; the slip otherwise
    # stays in every later pose.
    heading, _ = _motion_error(odometry, rec)
    assert heading < 0.02
    kept, info = calibrate_odometry(rec, slip=None)
    assert info["slips"] == 0 and info["faults"] == 0
    assert _motion_error(kept, rec)[0] > 0.25


def test_a_fault_over_metres_is_repaired():
    inc = _true_increments()
    raw = _raw_from_true(_noisy(inc, seed=1))
    # 8 m of wheels losing 4 mrad per reading: each interval within the noise (12 mrad
    # over three readings against a spread of 3.5), 0.32 rad in all.
    raw[1500:1580, 2] += 0.004
    rec = _recording(inc, raw)
    odometry, info = calibrate_odometry(rec)
    # Found at every scale from 0.625 m to 5 m, within the 8 m and the windows about it.
    assert info["slips"] == 0 and info["faults"] >= 1 and info["repaired_m"] < 15.0
    o = odometry[rec.scan_odom]
    a, b = 1500 // 3, 1580 // 3 + 1  # the scans around the fault
    err = wrap_angle(between(rec.poses[a], rec.poses[b])[2] - between(o[a], o[b])[2])
    assert abs(err) < 0.05
    unrepaired, _ = calibrate_odometry(rec, slip=None)
    u = unrepaired[rec.scan_odom]
    err = wrap_angle(between(rec.poses[a], rec.poses[b])[2] - between(u[a], u[b])[2])
    assert abs(err) > 0.25


def test_a_short_fault_is_found_at_its_own_scale():
    inc = _true_increments()
    # 36 mrad over 6 readings (two scan intervals of 18 mrad: under the slip threshold of
    # 6 robust sd, about 21 mrad), as at a corner where the wheels skid: within the noise
    # of a 5 m window (5 robust sd, about 60 mrad), beyond that of a window of a metre or
    # less. Placed at 14 points along the drive: where it fills one scan interval it is a
    # slip, and near a window boundary of every set it may escape, so the test counts.
    repaired = {"all lengths": 0, "5 m only": 0}
    for start in range(2200, 2240, 3):
        raw = _raw_from_true(_noisy(inc, seed=2))
        raw[start : start + 6, 2] += 0.006
        rec = _recording(inc, raw)
        a, b = start // 3 - 1, (start + 6) // 3 + 1  # the scans around the fault

        def error(odometry, rec=rec, a=a, b=b):
            o = odometry[rec.scan_odom]
            want, got = between(rec.poses[a], rec.poses[b]), between(o[a], o[b])
            return abs(wrap_angle(want[2] - got[2]))

        scales, info = calibrate_odometry(rec)
        one_scale, one = calibrate_odometry(rec, finest=None)
        assert one["fault_widths"] == [5.0] and info["fault_widths"][0] == 5.0
        assert len(info["fault_widths"]) >= 3 and info["repaired_m"] < 4.0
        assert error(scales) <= error(one_scale) + 1e-12  # never worse
        for key, (odometry, got) in {
            "all lengths": (scales, info),
            "5 m only": (one_scale, one),
        }.items():
            if got["faults"] and error(odometry) < 0.012:  # a third of it left at most
                repaired[key] += 1
    assert repaired["all lengths"] >= 7 and repaired["5 m only"] <= 2, repaired


def test_a_robot_that_never_moves():
    inc = np.zeros((300, 3))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no numpy warning on the empty noise scales
        odometry, info = calibrate_odometry(_recording(inc, inc))
    assert info["fault_widths"] == [5.0] and info["slips"] == info["faults"] == 0
    np.testing.assert_allclose(odometry, _recording(inc, inc).odometry, atol=1e-12)


def test_bad_parameters():
    inc = _true_increments(300)
    rec = _recording(inc, inc)
    with pytest.raises(TypeError, match="unknown parameters"):
        calibrate_odometry(rec, windows=3.0)
    with pytest.raises(ValueError, match="window"):
        calibrate_odometry(rec, window=0.0)
    with pytest.raises(ValueError, match="window"):
        calibrate_odometry(rec, window=math.inf)
    with pytest.raises(ValueError, match="window"):
        calibrate_odometry(rec, window=True)
    with pytest.raises(ValueError, match="finest"):
        calibrate_odometry(rec, finest=-1.0)
    with pytest.raises(ValueError, match="slip"):
        calibrate_odometry(rec, slip=-1.0)
    with pytest.raises(ValueError, match="slip"):
        calibrate_odometry(rec, slip="6")


def test_one_scan_is_no_calibration():
    inc = _true_increments(10)
    rec = _recording(inc, _raw_from_true(inc), every=100)  # one scan
    odometry, info = calibrate_odometry(rec)
    assert info["intervals"] == 0 and info["distance_scale"] == 1.0
    np.testing.assert_array_equal(odometry, rec.odometry)


def test_a_robot_standing_still_half_the_time_is_not_all_slips():
    # Found in review: with most scan intervals at rest the median discrepancy is 0, and
    # every moving interval became a slip, so the "calibrated" odometry was the corrected
    # trajectory. The noise scale now comes from the intervals with motion.
    rng = np.random.default_rng(4)
    inc = _true_increments()
    inc[np.arange(len(inc)) % 10 >= 3] = 0.0  # moving 30 % of the time
    raw = _raw_from_true(inc)
    moving = np.abs(inc).sum(axis=1) > 0
    raw[moving, :2] *= 1.0 + 0.01 * rng.standard_normal((moving.sum(), 1))
    odometry, info = calibrate_odometry(_recording(inc, raw))
    assert info["slips"] < 0.01 * info["intervals"]
    assert info["repaired_m"] < 0.05 * info["driven_m"]
    # Still the wheels': their noise is left in, not replaced by the corrected motion.
    assert _motion_error(odometry, _recording(inc, raw))[1] > 1e-4


def test_repairing_much_of_the_drive_is_warned_about():
    rng = np.random.default_rng(5)
    inc = _true_increments()
    raw = _raw_from_true(inc)
    slipped = rng.random(len(raw)) < 0.08  # a slip, either way, in 8 % of the readings
    raw[slipped, 2] += rng.choice([-0.3, 0.3], slipped.sum())
    with pytest.warns(RuntimeWarning, match="repaired"):
        _, info = calibrate_odometry(_recording(inc, raw))
    assert info["repaired_m"] > 0.10 * info["driven_m"]  # the warning threshold
