"""Depth: object-centric alignment of depth chunks (App. A.1) and the global scale from the
metric hand (App. A.2)."""

from __future__ import annotations

import numpy as np

from dexman import geom
from dexman.errors import InvalidInputError

__all__ = ["FINGER_RADIUS", "align_depth_chunks", "hand_depth_scale"]

FINGER_RADIUS = 0.009
"""Half a finger's thickness, metres: keypoints are joint centres, depth sees the skin."""


def align_depth_chunks(
    chunks: list[tuple[int, np.ndarray]], regions: np.ndarray, num_frames: int
) -> tuple[np.ndarray, list[tuple[float, float]]]:
    """Object-centric temporal alignment of overlapping depth chunks (App. A.1).

    Chunk ``k`` is mapped by ``α_k d + β_k`` fitted (least squares) on the pixels of
    ``regions`` (object and hands) in the frames it shares with the already aligned chunk
    ``k − 1``; the maps compose along the chunks. Frames in several chunks take the later one.

    Args:
        chunks: ``[(start, depth (L, H, W) metres), ...]`` in order of start.
        regions: ``(T, H, W)`` bool pixels to fit on.

    Returns:
        ``depth (T, H, W)`` and the ``(α, β)`` of each chunk.
    """
    if not chunks:
        raise InvalidInputError("chunks: at least one depth chunk is needed")
    H, W = chunks[0][1].shape[1:]
    out = np.zeros((num_frames, H, W))
    maps = []
    prev: tuple[int, np.ndarray] | None = None
    for start, d in chunks:
        a, b = 1.0, 0.0
        if prev is not None:
            p_start, p_aligned = prev
            lo, hi = start, min(p_start + len(p_aligned), start + len(d))
            if hi <= lo:
                raise InvalidInputError(
                    f"chunks: the chunk at {start} shares no frame with the one before"
                )
            src = d[lo - start : hi - start]
            dst = p_aligned[lo - p_start : hi - p_start]
            m = regions[lo:hi] & (src > 0) & (dst > 0)
            if m.sum() < 20:
                m = (src > 0) & (dst > 0)
            fit = geom.affine_align(src, dst, m) if m.any() else geom.AffineDepth(1.0, 0.0)
            a, b = fit.alpha, fit.beta
        aligned = np.where(d > 0, a * d + b, 0.0)
        out[start : start + len(d)] = aligned
        maps.append((float(a), float(b)))
        prev = (start, aligned)
    return out, maps


def hand_depth_scale(hands, valid, depth, hand_masks, K, max_frames: int = 15) -> float | None:
    """Global depth scale from the metric hand (the purpose of App. A.2): the ratio of the
    hand's metric distance to its distance in the depth maps, over the first ``max_frames``
    frames where a hand is seen.

    The paper compares horizontal extents of a MANO mesh and of the hand's depth points;
    extents of 21 noisy keypoints are biased by their noise (the max and min of jittered
    points spread out), so medians of distances are compared instead: the median keypoint
    depth less a finger's half-thickness (keypoints are joint centres, depth sees the skin)
    over the median depth of the hand's pixels. ``None`` when no frame qualifies."""
    ratios = []
    for i in np.flatnonzero(valid.any(axis=1))[:max_frames]:
        pts = geom.unproject_depth(depth[i], K, hand_masks[i])
        kp = hands[i][valid[i]].reshape(-1, 3)
        if len(pts) > 50 and len(kp):
            ratios.append((np.median(kp[:, 2]) - FINGER_RADIUS) / np.median(pts[:, 2]))
    return float(np.median(ratios)) if ratios else None
