"""The odometry, junction-shape and heading part of the pure-Python reference (docs/model.md
8.10, 8.11, 8.13), written from the model page: the options' checks, what a time's sensing
records, the revisit residual and its covariance, the layout term, the junction rotation
and distance, the heading of a place's slot 0 and its filter. ``Reference``
(tests/reference.py) scores with these; tests compare the engine against them."""

import math
import sys

import numpy as np


def as_vector(z):
    """A measurement (float or 1-D sequence) as a 1-D float array."""
    return np.atleast_1d(np.asarray(z, dtype=float)).astype(float).copy()


TWO_PI = 2.0 * math.pi


def check_geometry_options(odometry_drift, layout_radius, junction_sd, heading):
    """The geometry options (8.10, 8.11, 8.13) checked and normalised, or ValueError naming
    the option: ``(odometry_drift, layout_radius, junction_sd, heading)``."""
    if odometry_drift is not None:
        sigma_t, sigma_theta = (float(v) for v in odometry_drift)
        if not (math.isfinite(sigma_t) and sigma_t > 0):
            raise ValueError(f"odometry_drift translation must be > 0, got {sigma_t!r}")
        if not (math.isfinite(sigma_theta) and sigma_theta >= 0):
            raise ValueError(f"odometry_drift heading must be >= 0, got {sigma_theta!r}")
        odometry_drift = (sigma_t, sigma_theta)
    if layout_radius is not None:
        layout_radius = float(layout_radius)
        if not (math.isfinite(layout_radius) and layout_radius > 0):
            raise ValueError(f"layout_radius must be > 0, got {layout_radius!r}")
        if odometry_drift is None:
            raise ValueError("layout_radius needs odometry_drift")
    if junction_sd is not None:
        junction_sd = float(junction_sd)
        if not (math.isfinite(junction_sd) and junction_sd > 0):
            raise ValueError(f"junction_sd must be > 0, got {junction_sd!r}")
    heading = bool(heading)
    # 8.13: the filter's process noise is the heading drift, its measurement the shape.
    if heading and (
        odometry_drift is None
        or not odometry_drift[1] ** 2 >= sys.float_info.min
        or junction_sd is None
    ):
        raise ValueError(
            "heading needs odometry_drift with a heading drift > 0 and junction_sd: pass"
            " both, or heading=False"
        )
    return odometry_drift, layout_radius, junction_sd, heading


class StepInputs(tuple):
    """A history entry ``(u, degree, z_e, z_v)`` that also carries the step's geometry
    record (``geometry``; None for entries made by hand)."""

    geometry = None


class GeometryRecord:
    """What the robot sensed beyond the paper at one time (8.10, 8.11): its odometry
    position (2,) and heading, the distance counter, the path moments S1 (2,) and S2
    (2, 2) of the odometry path since time 0 (each step a straight chord), and the
    junction angles (deg,). Fields the robot did not report are None."""

    def __init__(self, position=None, heading=None, distance=None, s1=None, s2=None, gaps=None):
        self.position = position
        self.heading = heading
        self.distance = distance
        self.s1 = s1
        self.s2 = s2
        self.gaps = gaps


def geometry_record(previous, degree, odometry, distance, junction_angles):
    """The record of a time from its inputs and the previous time's record (None for the
    start). 8.10: the step's chord from a = previous position to b = this one, driven for
    l = distance - previous distance, adds l (a + b) / 2 to S1 and
    l ((a a^T + b b^T) / 3 + (a b^T + b a^T) / 6) to S2."""
    record = GeometryRecord()
    if odometry is not None:
        pose = as_vector(odometry)
        if pose.shape != (3,) or not np.all(np.isfinite(pose)):
            raise ValueError("odometry must be a finite pose (x, y, theta)")
        if distance is None:
            raise ValueError("distance must be given with odometry")
        s = float(distance)
        if not math.isfinite(s):
            raise ValueError("distance must be finite")
        record.position, record.heading, record.distance = pose[:2].copy(), float(pose[2]), s
        if previous is None:
            record.s1, record.s2 = np.zeros(2), np.zeros((2, 2))
        else:
            if previous.position is None:
                raise ValueError("odometry must be given from the start on")
            length = s - previous.distance
            if not length > 0:
                raise ValueError(f"distance must increase strictly, got {s!r}")
            a, b = previous.position, record.position
            record.s1 = previous.s1 + length * (a + b) / 2.0
            record.s2 = previous.s2 + length * (
                (np.outer(a, a) + np.outer(b, b)) / 3.0 + (np.outer(a, b) + np.outer(b, a)) / 6.0
            )
    if junction_angles is not None:
        gaps = as_vector(junction_angles)
        if len(gaps) != degree or not np.all(np.isfinite(gaps)):
            raise ValueError(f"junction_angles must be {degree} finite angles")
        if abs(float(gaps.sum()) - TWO_PI) > 1e-6:
            raise ValueError("junction_angles must sum to 2 pi")
        record.gaps = gaps
    return record


def copy_geometry(source, clone):
    """RefHypothesis.copy: the geometry statistics are owned copies too."""
    if source.last_visit is not None:
        clone.last_visit = list(source.last_visit)
    if source.junction_means is not None:
        clone.junction_means = [m.copy() for m in source.junction_means]
    if source.heading is not None:
        clone.heading = list(source.heading)  # (mh, P) tuples, immutable


def odometry_residual(then, now, drift):
    """8.10: the residual r = p_k - p_j of a revisit at time k (``now``) of a place last
    visited at time j (``then``) and its covariance
    Sigma = sigma_t^2 D I + sigma_theta^2 (tr(M) I - M), D the distance driven between,
    M = dS2 - dS1 c^T - c dS1^T + D c c^T the second moment of the path about c = p_j."""
    sigma_t, sigma_theta = drift
    d = now.distance - then.distance
    c = then.position
    ds1 = now.s1 - then.s1
    m = now.s2 - then.s2 - np.outer(ds1, c) - np.outer(c, ds1) + d * np.outer(c, c)
    cov = sigma_t**2 * d * np.eye(2) + sigma_theta**2 * (np.trace(m) * np.eye(2) - m)
    return now.position - then.position, cov


def odometry_d2(then, now, drift):
    """8.10: the squared Mahalanobis distance r^T Sigma^-1 r of a revisit (chi^2_2)."""
    r, cov = odometry_residual(then, now, drift)
    return float(r @ np.linalg.solve(cov, r))


def layout_term(then, now, drift, radius, outliers=None):
    """8.10, layout: log(1 - h(1)), h(c) = rho^2 / sqrt(det S) exp(-1/2 r^T S^-1 r),
    S = c Sigma + rho^2 I, for a new place at ``now`` and a known place last visited at
    ``then``. With outliers ``(w, s)`` (8.12) the drift is the mixture, and the hole is
    (1 - w) h(1) + w h(s^2)."""
    r, cov = odometry_residual(then, now, drift)

    def hole(scale):
        s = scale * cov + radius**2 * np.eye(2)
        q = float(r @ np.linalg.solve(s, r))
        return radius**2 / math.sqrt(np.linalg.det(s)) * math.exp(-0.5 * q)

    if outliers is None:
        return math.log1p(-hole(1.0))
    w, scale = outliers
    return math.log1p(-((1.0 - w) * hole(1.0) + w * hole(scale**2)))


def new_place_log_density(previous, now):
    """8.10, predictive: a new place lies uniformly in the disc the step's corridor can
    reach, log(1 / (pi l^2)), l the distance driven in the step."""
    length = now.distance - previous.distance
    return -math.log(math.pi * length**2)


def rotate_junction(gaps, slot):
    """8.11: angles measured on arrival by slot a, in the frame of slot 0: entry
    (a + i) mod deg is measured angle i."""
    return np.roll(gaps, slot)


def junction_d2(rotated, mean, count, sd):
    """8.11: d^2 = sum_i (e_i - mean(e))^2 / ((1 + 1/M) sd^2), e_i the cumulative sum of
    the residual angles before slot i (e_0 = 0): chi^2 with deg - 1 degrees of freedom."""
    r = rotated - mean
    e = np.concatenate([[0.0], np.cumsum(r)[:-1]])
    return float(np.sum((e - e.mean()) ** 2) / ((1.0 + 1.0 / count) * sd**2))


def junction_log_det(deg, count, sd):
    """8.11, predictive: log det(2 pi C) of the deg - 1 relative directions,
    C = (1 + 1/M) sd^2 (I + 1 1^T), det(I + 1 1^T) = deg."""
    return (deg - 1) * math.log(TWO_PI * (1.0 + 1.0 / count) * sd**2) + math.log(deg)


def junction_new_log_density(deg):
    """8.11, predictive: the deg - 1 ordered relative directions of a new place uniform on
    their simplex: log((deg - 1)!) - (deg - 1) log(2 pi)."""
    return math.lgamma(deg) - (deg - 1) * math.log(TWO_PI)


def wrap(x):
    """8.13: an angle in [-pi, pi), ((x + pi) mod 2 pi) - pi."""
    return (x + math.pi) % math.tau - math.pi


def slot_zero_direction(heading, gaps, slot):
    """8.13: phi = theta + pi + g_0 + ... + g_{m-1}, m = (deg - a) mod deg: the measured
    direction of the place's slot 0 in the odometry frame on arrival by slot a (the
    corridor behind the robot points at theta + pi), summed in that order, not wrapped."""
    deg = len(gaps)
    phi = heading + math.pi
    for i in range((deg - slot) % deg):
        phi += float(gaps[i])
    return phi


def heading_measurement_variance(slot, sd):
    """8.13: v(a) = 0 by slot 0 (the corridor behind the robot is its heading's), else
    2 sd^2 (the difference of two measured corridor directions)."""
    return 0.0 if slot == 0 else 2.0 * sd**2


def heading_filter(state, phi, variance, drift_variance):
    """8.13: a revisit of a vertex of heading state ``(mh, P)`` (P finite) measuring its
    slot 0 at ``phi`` with ``variance``, the heading having drifted by ``drift_variance``
    (sigma_theta^2 D) since the last visit: ``(d2, S, (mh', P'))`` with Q = P + sigma_theta^2 D,
    S = Q + v, h = wrap(phi - mh), d2 = h^2 / S, K = Q / S, mh' = wrap(mh + K h),
    P' = Q v / S."""
    mean, var = state
    q = var + drift_variance
    s = q + variance
    h = wrap(phi - mean)
    d2 = h * h / s
    return d2, s, (wrap(mean + q / s * h), q * variance / s)
