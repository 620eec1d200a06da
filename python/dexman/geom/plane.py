"""Plane fits, least squares and RANSAC (``dexman_geom::plane``)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from dexman import _core
from dexman.geom._checks import _float, _floats, _nonneg_int, _positive_int

__all__ = ["Plane", "RansacPlane", "fit_plane", "fit_plane_ransac"]


@dataclass(frozen=True, eq=False)
class Plane:
    """The plane ``normal · x + offset = 0`` of :func:`fit_plane`, in the points' frame."""

    normal: np.ndarray
    """``(3,)`` unit normal, oriented so that the origin is on its positive side."""
    offset: float
    """``d >= 0``, metres: the origin's distance from the plane."""


@dataclass(frozen=True, eq=False)
class RansacPlane(Plane):
    """Result of :func:`fit_plane_ransac`: the :class:`Plane` refit on its inliers."""

    inliers: np.ndarray
    """``(N,)`` bool, the points within ``threshold`` metres of the refit plane."""


def fit_plane(
    points: Any,
    *,
    ransac_threshold: float | None = None,
    max_iterations: int = 1000,
    confidence: float = 0.999,
    seed: int = 0,
) -> Plane:
    """Plane ``n · x + d = 0`` through ``points (N, 3)`` by SVD of the centred points.

    The normal is oriented so that the origin is on the positive side (``d >= 0``): for table
    points in a camera frame it points towards the camera, i.e. up. With ``ransac_threshold``
    (metres) the fit uses :func:`fit_plane_ransac` and ignores outliers.

    Returns:
        :class:`Plane`.
    """
    if ransac_threshold is not None:
        r = fit_plane_ransac(
            points,
            ransac_threshold,
            max_iterations=max_iterations,
            confidence=confidence,
            seed=seed,
        )
        return Plane(r.normal, r.offset)
    return Plane(*_core.fit_plane(_floats(points, "points", ("N", 3))))


def fit_plane_ransac(
    points: Any,
    threshold: float = 0.01,
    *,
    max_iterations: int = 1000,
    confidence: float = 0.999,
    seed: int = 0,
) -> RansacPlane:
    """RANSAC plane (3-point hypotheses, inlier count), refit by SVD on the inliers.

    Args:
        points: ``(N, 3)`` points, metres.
        threshold: the inlier distance, metres.
        max_iterations, confidence: RANSAC stops after ``max_iterations`` hypotheses or once
            an outlier-free sample has been drawn with probability ``confidence``.
        seed: deterministic for a seed.

    Returns:
        :class:`RansacPlane`.
    """
    return RansacPlane(
        *_core.fit_plane_ransac(
            _floats(points, "points", ("N", 3)),
            _float(threshold, "threshold"),
            _positive_int(max_iterations, "max_iterations"),
            _float(confidence, "confidence"),
            _nonneg_int(seed, "seed"),
        )
    )
