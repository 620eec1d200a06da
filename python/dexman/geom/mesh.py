"""Triangle meshes: closest points on the surface (``dexman_geom::mesh``) and surface samples."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from dexman import _core
from dexman.geom._checks import _faces, _floats, _nonneg_int, _positive_int

__all__ = ["ClosestPoints", "closest_points_on_mesh", "sample_surface"]


@dataclass(frozen=True, eq=False)
class ClosestPoints:
    """Closest surface points of :func:`closest_points_on_mesh`, one row per query."""

    points: np.ndarray
    """``(N, 3)`` closest points on the surface, mesh frame."""
    distance: np.ndarray
    """``(N,)`` distance from the query to its closest point (also from inside the mesh)."""
    triangle: np.ndarray
    """``(N,)`` int64 index of the face the closest point lies on."""
    normal: np.ndarray
    """``(N, 3)`` unit normal of that face, by its winding (right-hand rule)."""


def closest_points_on_mesh(points: Any, vertices: Any, faces: Any) -> ClosestPoints:
    """Closest point on a triangle mesh's surface to each query point (parry's BVH projection).

    Args:
        points: ``(N, 3)`` query points, mesh frame.
        vertices: ``(V, 3)`` mesh vertices.
        faces: ``(F, 3)`` integer vertex indices, ``F >= 1``. Zero-area faces are skipped: on
            a mesh their closest points lie on edges that neighbouring faces share, but a query
            nearest to an isolated zero-area face gets the closest proper face instead. A mesh
            with only zero-area faces raises :class:`DegenerateGeometryError`.

    Returns:
        :class:`ClosestPoints`.
    """
    return ClosestPoints(
        *_core.closest_points_on_mesh(
            _floats(points, "points", ("N", 3)),
            _floats(vertices, "vertices", ("V", 3)),
            _faces(faces),
        )
    )


def sample_surface(vertices: Any, faces: Any, n: int, seed: int = 0) -> np.ndarray:
    """About ``n`` points spread evenly over a mesh's surface, for a seed (trimesh's
    Poisson-disk-like even sampling; plain area-weighted sampling when that yields fewer than
    ``n // 2``).

    Args:
        vertices: ``(V, 3)`` mesh vertices, any frame.
        faces: ``(F, 3)`` integer vertex indices.
        n: the number of points wanted.
        seed: the sampler's seed; the same seed gives the same points.

    Returns:
        ``(≈n, 3)`` float64 points on the surface, in the frame of ``vertices``.
    """
    import trimesh

    from dexman._quiet import quiet_trimesh_sampling

    quiet_trimesh_sampling()  # a short even sample is handled below, not the user's business
    v = _floats(vertices, "vertices", ("V", 3))
    f = _faces(faces)
    n = _positive_int(n, "n")
    seed = _nonneg_int(seed, "seed")
    mesh = trimesh.Trimesh(v, f, process=False)
    pts, _ = trimesh.sample.sample_surface_even(mesh, n, seed=seed)
    if len(pts) < n // 2:
        pts, _ = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return np.asarray(pts, np.float64)
