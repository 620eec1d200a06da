"""Nearest-vertex queries by a k-d tree (``dexman_geom::nearest``)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from dexman import _core
from dexman.geom._checks import _floats

__all__ = ["NearestVertices", "nearest_vertices"]


@dataclass(frozen=True, eq=False)
class NearestVertices:
    """Result of :func:`nearest_vertices`, one row per query point."""

    index: np.ndarray
    """``(N,)`` int64 index into ``vertices`` of the nearest vertex."""
    distance: np.ndarray
    """``(N,)`` float64 distance to it, in the units of the input (metres)."""


def nearest_vertices(points: Any, vertices: Any) -> NearestVertices:
    """Nearest vertex to each query point, by a k-d tree.

    Args:
        points: ``(N, 3)`` query points.
        vertices: ``(V, 3)`` points to search, ``V >= 1``, same frame as ``points``.

    Returns:
        :class:`NearestVertices`. Between equidistant vertices either may be returned.
    """
    return NearestVertices(
        *_core.nearest_vertices(
            _floats(points, "points", ("N", 3)), _floats(vertices, "vertices", ("V", 3))
        )
    )
