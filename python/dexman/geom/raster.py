"""Rendering of meshes into pinhole cameras (``dexman_geom::raster``)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from dexman import _core
from dexman.geom._checks import _faces, _floats, _positive_int

__all__ = ["Rendering", "rasterize", "silhouette"]


@dataclass(frozen=True, eq=False)
class Rendering:
    """Result of :func:`rasterize`: ``(H, W)`` images, or ``(L, H, W)`` for ``L`` poses."""

    depth: np.ndarray
    """float64 camera-frame z, metres (perspective-correct); 0 where no triangle is drawn."""
    mask: np.ndarray
    """bool, where a triangle is drawn."""


def rasterize(vertices: Any, faces: Any, T: Any, K: Any, height: int, width: int) -> Rendering:
    """Z-buffer rendering of a mesh into a pinhole camera.

    Args:
        vertices: ``(V, 3)`` mesh vertices, object frame.
        faces: ``(F, 3)`` vertex indices. Both windings are drawn.
        T: ``(4, 4)`` object-to-camera pose ``T_cam_obj``, or ``(L, 4, 4)`` for ``L`` frames
            rendered in parallel.
        K: ``(3, 3)`` intrinsics.
        height, width: image size in pixels.

    Returns:
        :class:`Rendering` of ``(height, width)`` images, or ``(L, height, width)`` for a
        batch of poses. Triangles are clipped at ``z = 1 mm``.
    """
    v = _floats(vertices, "vertices", ("V", 3))
    t = np.asarray(T)
    t = _floats(t, "T", (4, 4)) if t.ndim == 2 else _floats(t, "T", ("L", 4, 4))
    return Rendering(
        *_core.rasterize(
            v,
            _faces(faces),
            t,
            _floats(K, "K", (3, 3)),
            _positive_int(height, "height"),
            _positive_int(width, "width"),
        )
    )


def silhouette(vertices: Any, T: Any, K: Any, height: int, width: int) -> np.ndarray:
    """Silhouette ``(height, width)`` bool by vertex projection: every vertex of ``vertices
    (V, 3)`` (object frame) in front of the camera marks its nearest pixel under ``T (4, 4)``
    (``T_cam_obj``) and ``K (3, 3)``, then a 1-pixel cross-shaped dilation (the failure-rate
    metric's rendering, DexMan App. B)."""
    return _core.silhouette(
        _floats(vertices, "vertices", ("V", 3)),
        _floats(T, "T", (4, 4)),
        _floats(K, "K", (3, 3)),
        _positive_int(height, "height"),
        _positive_int(width, "width"),
    )
