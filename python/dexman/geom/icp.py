"""Point-to-plane ICP and point-cloud normals (``dexman_geom::icp``)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from dexman import _core
from dexman.geom._checks import _float, _floats, _int, _positive_int

__all__ = ["IcpResult", "estimate_normals", "icp"]


@dataclass(frozen=True, eq=False)
class IcpResult:
    """Result of :func:`icp`."""

    T: np.ndarray
    """``(4, 4)`` source-to-target transform: ``T @ [p_source, 1] ≈ [p_target, 1]``."""
    fitness: float
    """Fraction of source points with a target point within ``max_correspondence_distance``."""
    rmse: float
    """RMS point-to-point distance (metres) over those correspondences."""
    iterations: int
    """Iterations run."""
    converged: bool
    """Whether the last update fell below ``tolerance`` (rather than running out of
    iterations)."""

    def __repr__(self) -> str:
        return (
            f"IcpResult(fitness={self.fitness:.4f}, rmse={self.rmse:.3e}, "
            f"iterations={self.iterations}, converged={self.converged})"
        )


def icp(
    source: Any,
    target: Any,
    init: Any = None,
    *,
    max_correspondence_distance: float = 0.02,
    max_iterations: int = 50,
    tolerance: float = 1e-7,
    target_normals: Any = None,
    normal_neighbours: int = 16,
) -> IcpResult:
    """Point-to-plane ICP aligning ``source (N, 3)`` onto ``target (M, 3)``.

    Each iteration pairs every transformed source point with its nearest target point (pairs
    farther than ``max_correspondence_distance`` metres are dropped) and solves the linearised
    point-to-plane least squares for a rotation and translation update; it stops when an update
    is below ``tolerance`` (radians and metres) or after ``max_iterations``.

    Args:
        init: initial source-to-target ``(4, 4)`` transform (identity if ``None``).
        target_normals: optional ``(M, 3)`` target normals; otherwise estimated by PCA over
            each target point's ``normal_neighbours`` nearest neighbours.

    Returns:
        :class:`IcpResult`.

    Raises:
        ConvergenceError: no source point has a target point within the distance.
    """
    init = np.eye(4) if init is None else init
    s = _floats(source, "source", ("N", 3))
    t = _floats(target, "target", ("M", 3))
    n = None if target_normals is None else _floats(target_normals, "target_normals", t.shape)
    return IcpResult(
        *_core.icp(
            s,
            t,
            _floats(init, "init", (4, 4)),
            _float(max_correspondence_distance, "max_correspondence_distance"),
            _positive_int(max_iterations, "max_iterations"),
            _float(tolerance, "tolerance"),
            n,
            _positive_int(normal_neighbours, "normal_neighbours"),
        )
    )


def estimate_normals(points: Any, k: int = 16) -> np.ndarray:
    """Unit normals ``(N, 3)`` of a point cloud ``(N, 3)`` by PCA over each point's ``k >= 3``
    nearest neighbours (sign arbitrary); zero where the neighbourhood is a line or a point."""
    return _core.estimate_normals(_floats(points, "points", ("N", 3)), _int(k, "k", 3))
