"""Volumetric fusion of masked depth maps (``dexman_geom::fusion``)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from dexman import _core
from dexman.errors import InvalidInputError
from dexman.geom._checks import _float, _floats, _poses, _positive_int

__all__ = ["BACKGROUND", "OBJECT", "OCCLUDER", "Fusion", "fuse_tsdf"]

BACKGROUND, OBJECT, OCCLUDER = 0, 1, 2
"""Pixel labels of :func:`fuse_tsdf`: seen and not the object; the object; something in front
that may hide the object (a hand)."""


@dataclass(frozen=True, eq=False)
class Fusion:
    """Result of :func:`fuse_tsdf`, each array of the grid's shape ``(nx, ny, nz)``."""

    tsdf: np.ndarray
    """float32 weighted mean truncated distance in ``[-1, 1]`` (units of ``trunc``, positive
    in front of the surface, towards the camera); 1 where ``weight`` is 0."""
    weight: np.ndarray
    """float32 number of frames that saw the voxel within ``trunc`` behind the object's
    surface or in front of it."""
    free: np.ndarray
    """uint32 number of frames that saw through the voxel: it lies in front of the background
    or an occluder there, or projects off the object's silhouette onto a pixel without depth."""
    origin: np.ndarray
    """``(3,)`` centre of voxel ``(0, 0, 0)``, volume frame, metres."""
    voxel: float
    """Voxel edge, metres."""

    def centres(self, index: Any) -> np.ndarray:
        """Volume-frame centres ``(..., 3)`` of voxel indices ``(..., 3)``."""
        return self.origin + self.voxel * np.asarray(index, np.float64)


def fuse_tsdf(
    depth: Any,
    labels: Any,
    T_cam_vol: Any,
    K: Any,
    origin: Any,
    voxel: float,
    dims: tuple[int, int, int],
    trunc: float,
) -> Fusion:
    """Fuses masked depth maps into a truncated signed distance field with free-space counts
    (Curless and Levoy's TSDF; per-voxel rules in ``crates/dexman-geom/src/fusion.rs``).

    Args:
        depth: ``(N, H, W)`` metres, 0 where missing.
        labels: ``(N, H, W)`` integers: :data:`BACKGROUND`, :data:`OBJECT` or :data:`OCCLUDER`.
        T_cam_vol: ``(N, 4, 4)`` volume-to-camera pose of each frame (e.g. ``T_cam_obj``).
        K: ``(3, 3)`` intrinsics.
        origin: ``(3,)`` volume-frame centre of the first voxel, metres.
        voxel: voxel edge, metres.
        dims: voxels along the volume's x, y and z (at most 2^28 in all).
        trunc: truncation distance, metres (a few voxels).

    Returns:
        :class:`Fusion`. Voxels are computed in parallel; the result does not depend on the
        number of threads.
    """
    d = _floats(depth, "depth", ("N", "H", "W"))
    lab = np.asarray(labels)
    if lab.shape != d.shape:
        raise InvalidInputError(
            f"labels: expected the depth maps' shape {d.shape}, got {lab.shape}"
        )
    if lab.dtype.kind not in "iub" or (lab.size and (lab.min() < 0 or lab.max() > OCCLUDER)):
        raise InvalidInputError("labels: integers 0 (background), 1 (object) or 2 (occluder)")
    T = _poses(T_cam_vol, "T_cam_vol")
    if len(T) != len(d):
        raise InvalidInputError(f"T_cam_vol: {len(T)} poses for {len(d)} depth maps")
    o = _floats(origin, "origin", (3,))
    nx, ny, nz = (_positive_int(n, f"dims[{i}]") for i, n in enumerate(dims))
    return Fusion(
        *_core.fuse_tsdf(
            d,
            np.ascontiguousarray(lab, np.uint8),
            T,
            _floats(K, "K", (3, 3)),
            [float(x) for x in o],
            _float(voxel, "voxel"),
            [nx, ny, nz],
            _float(trunc, "trunc"),
        ),
        origin=o,
        voxel=float(voxel),
    )
