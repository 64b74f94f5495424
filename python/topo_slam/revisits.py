"""The odometry, junction-shape and heading distances of a revisit (docs/model.md 8.10,
8.11, 8.13).

The formulas the tracker's geometry terms are built on, for code that scores or fits
them outside the tracker (the noise estimates of ``topo_slam.robot``); the pure-Python
reference (``tests/reference.py``) implements the same formulas for the tracker and its
tests check that the two agree.

- ``step_moments``: the prefix sums ``S1``, ``S2`` of 8.10 over a walk's odometry, each
  step a straight chord;
- ``odometry_residual``: a revisit's residual ``r`` with the two parts of its covariance,
  ``D I`` and ``tr(M) I - M``, so that ``Sigma = sigma_t^2 D I + sigma_theta^2 (tr(M) I -
  M)`` is cheap for many drift values; ``odometry_d2`` the distance ``r^T Sigma^-1 r``;
- ``rotate_junction`` and ``junction_d2``: 8.11's rotation into the frame of slot 0 and
  the distance of measured angles from a vertex's mean;
- ``wrap_angle``, ``slot_zero_direction`` and ``heading_revisit``: 8.13's measured
  direction of a place's slot 0 in the odometry frame and the per-vertex filter of it.

Only numpy is needed.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "heading_revisit",
    "junction_d2",
    "odometry_d2",
    "odometry_residual",
    "rotate_junction",
    "slot_zero_direction",
    "step_moments",
    "wrap_angle",
]


def step_moments(odometry, distance) -> tuple[np.ndarray, np.ndarray]:
    """``(S1, S2)`` of 8.10 at times ``0..K``: ``(K + 1, 2)`` and ``(K + 1, 2, 2)``, zero at
    time 0; step ``k`` is the chord from ``a = odometry[k - 1, :2]`` to ``b = odometry[k,
    :2]`` driven over ``l = distance[k] - distance[k - 1]`` and adds ``l (a + b) / 2`` and
    ``l ((a a^T + b b^T) / 3 + (a b^T + b a^T) / 6)``. ValueError if the shapes differ from
    ``(K + 1, 3)``/``(K + 1,)`` or the distance does not increase strictly."""
    pose = np.asarray(odometry, dtype=np.float64)
    s = np.asarray(distance, dtype=np.float64)
    if pose.ndim != 2 or pose.shape[1] != 3 or s.shape != (len(pose),) or len(pose) < 1:
        raise ValueError(
            f"odometry must be (K + 1, 3) and distance (K + 1,), got {pose.shape} and {s.shape}"
        )
    length = np.diff(s)
    if not np.all(length > 0):
        raise ValueError("distance must increase strictly (every step drives a corridor)")
    a, b = pose[:-1, :2], pose[1:, :2]
    s1 = np.zeros((len(pose), 2))
    s2 = np.zeros((len(pose), 2, 2))
    s1[1:] = np.cumsum(length[:, None] * (a + b) / 2.0, axis=0)
    aa = np.einsum("ki,kj->kij", a, a)
    bb = np.einsum("ki,kj->kij", b, b)
    ab = np.einsum("ki,kj->kij", a, b)
    chord = (aa + bb) / 3.0 + (ab + np.swapaxes(ab, 1, 2)) / 6.0
    s2[1:] = np.cumsum(length[:, None, None] * chord, axis=0)
    return s1, s2


def odometry_residual(odometry, distance, moments, j: int, k: int):
    """8.10's revisit at time ``k`` of a place last visited at time ``j < k``: ``(r, DI,
    T)`` with ``r = p_k - p_j`` (2,), ``DI = D I`` and ``T = tr(M) I - M`` (2, 2), ``D`` the
    distance driven between, ``M`` the second moment of the path about ``c = p_j``; the
    covariance is ``sigma_t^2 DI + sigma_theta^2 T``. ``moments`` is ``step_moments``'s."""
    s1, s2 = moments
    c = np.asarray(odometry[j, :2], dtype=np.float64)
    d = float(distance[k] - distance[j])
    ds1 = s1[k] - s1[j]
    m = s2[k] - s2[j] - np.outer(ds1, c) - np.outer(c, ds1) + d * np.outer(c, c)
    eye = np.eye(2)
    return odometry[k, :2] - c, d * eye, np.trace(m) * eye - m


def odometry_d2(residual, drift) -> float:
    """``r^T Sigma^-1 r`` of an ``odometry_residual`` for ``drift = (sigma_t,
    sigma_theta)`` (chi-square with 2 degrees of freedom under the model)."""
    r, di, t = residual
    cov = drift[0] ** 2 * di + drift[1] ** 2 * t
    return float(r @ np.linalg.solve(cov, r))


def rotate_junction(angles, slot: int) -> np.ndarray:
    """8.11: angles measured on arrival by slot ``a`` in the frame of slot 0 (entry ``(a +
    i) mod deg`` is measured angle ``i``)."""
    return np.roll(np.asarray(angles, dtype=np.float64), int(slot))


def junction_d2(rotated, mean, count: int, sd: float) -> float:
    """8.11: ``sum_i (e_i - mean(e))^2 / ((1 + 1/M) sd^2)``, ``e_i`` the cumulative sum of
    the residual angles before slot ``i`` (``e_0 = 0``), ``M`` the vertex's count before
    the step: chi-square with ``deg - 1`` degrees of freedom under the model."""
    r = np.asarray(rotated, dtype=np.float64) - np.asarray(mean, dtype=np.float64)
    e = np.concatenate([[0.0], np.cumsum(r)[:-1]])
    return float(np.sum((e - e.mean()) ** 2) / ((1.0 + 1.0 / count) * sd**2))


def wrap_angle(x: float) -> float:
    """8.13: ``x`` in ``[-pi, pi)``, ``((x + pi) mod 2 pi) - pi``."""
    return (x + math.pi) % math.tau - math.pi


def slot_zero_direction(heading: float, angles, slot: int, sd: float) -> tuple[float, float]:
    """8.13: ``(phi, v)``, the direction of a place's slot 0 in the odometry frame measured
    on arrival by its slot ``a`` at odometry ``heading`` with the junction ``angles`` (in
    the arrival frame), ``phi = heading + pi + g_0 + ... + g_{m-1}``, ``m = (deg - a) mod
    deg`` (summed in that order, not wrapped), and its variance ``v``: 0 by slot 0 (the
    corridor behind the robot), else ``2 sd^2`` (two measured corridor directions)."""
    deg = len(angles)
    phi = float(heading) + math.pi
    for i in range((deg - int(slot)) % deg):
        phi += float(angles[i])
    return phi, 0.0 if slot == 0 else 2.0 * sd**2


def heading_revisit(state, phi: float, v: float, drift: float):
    """8.13: a revisit of a place whose heading state is ``(mh, P)``, measured at ``(phi,
    v)`` (``slot_zero_direction``), the heading having drifted by ``drift = sigma_theta^2
    D`` since the last visit: ``(d2, S, (mh', P'))`` with ``Q = P + drift``, ``S = Q + v``,
    ``h = wrap(phi - mh)``, ``d2 = h^2 / S`` (chi-square with 1 degree of freedom under the
    model), ``mh' = wrap(mh + (Q / S) h)``, ``P' = Q v / S``. ``P = inf`` (the start's place
    before its first revisit) gives ``(0, inf, (wrap(phi), v))``: nothing to compare."""
    mean, var = state
    if var == math.inf:
        return 0.0, math.inf, (wrap_angle(phi), v)
    q = var + drift
    s = q + v
    h = wrap_angle(phi - mean)
    return h * h / s, s, (wrap_angle(mean + q / s * h), q * v / s)
