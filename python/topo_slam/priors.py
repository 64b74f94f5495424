"""Priors for the predictive likelihood fitted to a world (``docs/model.md`` section 8.9).

``likelihood="predictive"`` scores the first measurement of a new place or corridor with a
density ``N(mu_0, Sigma_0)``. :func:`fit_priors` takes it from a world of the same building
or family: the mean of the world's features and their covariance (divided by the count)
plus the measurement noise, the distribution of a measurement of a feature drawn from it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from topo_slam.simulation.world import World

__all__ = ["fit_priors"]


def _noise(noise: Any, dim: int, name: str) -> np.ndarray:
    a = np.asarray(noise, dtype=np.float64)
    if a.ndim == 0:
        return float(a) * np.eye(dim)
    if a.ndim == 1 and a.shape == (dim,):
        return np.diag(a)
    if a.shape == (dim, dim):
        return a.copy()
    raise ValueError(
        f"{name} must be a variance, a diagonal of length {dim} or a {dim}x{dim} matrix, "
        f"got shape {a.shape}"
    )


def _fit(features: np.ndarray, noise: Any, name: str) -> tuple[np.ndarray, np.ndarray]:
    f = np.asarray(features, dtype=np.float64)
    if f.ndim == 1:
        f = f[:, None]
    if f.shape[0] == 0:
        raise ValueError(f"world: no {name.split('_')[0]} features to fit a prior to")
    mean = f.mean(axis=0)
    dev = f - mean
    return mean, dev.T @ dev / f.shape[0] + _noise(noise, f.shape[1], name)


def fit_priors(world: World | str | Path, edge_noise: Any, vertex_noise: Any) -> dict:
    """``{"edge_prior": (mean, cov), "vertex_prior": (mean, cov)}`` for ``TopoSlam``, from
    ``world`` (a :class:`~topo_slam.simulation.World` or a world file's path) and the
    measurement noises (a variance, a diagonal or a matrix, as ``TopoSlam`` takes them)."""
    if isinstance(world, (str, Path)):
        from topo_slam.io.world_file import load_world

        world = load_world(world).world
    if not isinstance(world, World):
        raise TypeError(f"world must be a World or a world file's path, got {type(world).__name__}")
    return {
        "edge_prior": _fit(world.edge_features, edge_noise, "edge_noise"),
        "vertex_prior": _fit(world.vertex_features, vertex_noise, "vertex_noise"),
    }
