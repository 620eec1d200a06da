"""Depth alignment of DexMan Appendix A.1–A.2 (``dexman_geom::depth``)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from dexman import _core
from dexman.geom._checks import _floats, _masks

__all__ = ["AffineDepth", "affine_align", "hand_width_scale", "unproject_depth"]


@dataclass(frozen=True, eq=False)
class AffineDepth:
    """Result of :func:`affine_align`: ``alpha * d_src + beta ≈ d_dst``."""

    alpha: float
    """Scale (unitless)."""
    beta: float
    """Offset, metres."""


def affine_align(d_src: Any, d_dst: Any, mask: Any = None) -> AffineDepth:
    """Affine depth alignment of App. A.1: ``(α, β) = argmin Σ (α d_src + β − d_dst)²``.

    Args:
        d_src, d_dst: depth maps of the same shape (``(H, W)``, or ``(L, H, W)`` for several
            overlapping frames at once), the same frames seen in two chunks.
        mask: optional bool array of that shape (the object's region); pixels where either
            depth is 0, negative or non-finite are left out.

    Returns:
        :class:`AffineDepth`; apply as ``alpha * d_src + beta``.
    """
    a = np.asarray(d_src)
    a = _floats(a, "d_src", tuple(f"D{i}" for i in range(max(a.ndim, 1))))
    b = _floats(d_dst, "d_dst", a.shape)
    m = None if mask is None else _masks(mask, "mask", a.shape)
    return AffineDepth(*_core.affine_align(a, b, m))


def unproject_depth(depth: Any, K: Any, mask: Any = None) -> np.ndarray:
    """Camera-frame points ``(M, 3)`` of the pixels of ``depth (H, W)`` (metres) with positive,
    finite depth and ``mask (H, W)`` set, in row-major pixel order; ``K (3, 3)``."""
    d = _floats(depth, "depth", ("H", "W"))
    m = None if mask is None else _masks(mask, "mask", d.shape)
    return _core.unproject_depth(d, _floats(K, "K", (3, 3)), m)


def hand_width_scale(hand_points: Any, depth_points: Any) -> float:
    """Global depth scale of App. A.2: ``(x_max − x_min)`` of the metric hand over that of the
    hand's depth points, along camera x.

    Args:
        hand_points: ``(N, 3)`` metric hand points (e.g. MANO/HaMeR vertices), camera frame.
        depth_points: ``(M, 3)`` the hand's pixels unprojected with the depth to be rescaled
            (:func:`unproject_depth` with the hand mask).

    Returns:
        The factor by which to multiply the depth maps.
    """
    return _core.hand_width_scale(
        _floats(hand_points, "hand_points", ("N", 3)),
        _floats(depth_points, "depth_points", ("M", 3)),
    )
