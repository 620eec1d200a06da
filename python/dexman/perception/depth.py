"""Depth: object-centric alignment of depth chunks (App. A.1) and the global scale from the
metric hand (App. A.2)."""

from __future__ import annotations

import numpy as np

from dexman import geom
from dexman.errors import InvalidInputError

__all__ = [
    "FINGER_RADIUS",
    "align_depth_chunks",
    "depth_lag",
    "disparity_to_depth",
    "hand_depth_scale",
    "place_hands_on_depth",
]

FINGER_RADIUS = 0.009
"""Half a finger's thickness, metres: keypoints are joint centres, depth sees the skin."""


MIN_LAG_GAIN = 0.05
"""How much better (in the share of depth edges on colour edges) a lag must fit than none
before the depth is re-paired: a still or synchronised recording scores alike at every lag."""


def depth_lag(
    gray: np.ndarray, depth: np.ndarray, max_lag: int = 3, min_edges: int = 2000
) -> tuple[int, dict[int, float]]:
    """The frames by which a recording's depth stream lags its colour stream: depth image
    ``k + lag`` shows the scene of colour frame ``k``.

    RGB-D cameras stream colour and depth separately, and a recorder that pairs them by
    arrival can pair a depth image with a colour frame taken a frame or two earlier or later;
    while the hand moves, its depth is then where it was, not where it is seen. Each lag is
    scored by how well the depth's discontinuities (a jump of more than 5 cm between
    neighbouring pixels) fall on the colour frame's edges (Canny, within 2 pixels), over the
    pixels that move (where colour frames ``k − 1`` and ``k + 1`` differ): the static scene
    agrees at every lag and would drown the moving part.

    Args:
        gray: ``(T, H, W)`` uint8 colour frames in grey.
        depth: ``(T, H, W)`` metres, 0 where missing.
        max_lag: the largest lag tried either way, frames.
        min_edges: moving depth-edge pixels (summed over frames) needed to judge; below it
            (a still recording) the lag is 0.

    Returns:
        ``(lag, scores)``: the lag, 0 unless it fits by :data:`MIN_LAG_GAIN` better than none
        and by half that better than the lags either side of it (a peak inside the range),
        and each lag's share of moving depth edges on colour edges.
    """
    import cv2

    T = len(gray)
    if T < 3 or depth.shape[0] != T:
        return 0, {}
    k3, k5 = np.ones((3, 3), np.uint8), np.ones((5, 5), np.uint8)
    edges = []
    for d in depth:
        d32 = d.astype(np.float32)
        ok = cv2.erode((d > 0).astype(np.uint8), k3) > 0
        edges.append((cv2.dilate(d32, k3) - cv2.erode(d32, k3) > 0.05) & ok)
    hits = {L: 0 for L in range(-max_lag, max_lag + 1)}
    totals = dict.fromkeys(hits, 0)
    for k in range(1, T - 1):
        moving = cv2.absdiff(gray[k - 1], gray[k + 1]) > 25
        if moving.sum() < 50:
            continue
        moving = cv2.dilate(moving.astype(np.uint8), np.ones((15, 15), np.uint8)) > 0
        near = cv2.dilate((cv2.Canny(gray[k], 50, 150) > 0).astype(np.uint8), k5) > 0
        for L in hits:
            if not 0 <= k + L < T:
                continue
            e = edges[k + L] & moving
            hits[L] += int(near[e].sum())
            totals[L] += int(e.sum())
    scores = {L: hits[L] / totals[L] for L in hits if totals[L] >= min_edges}
    if 0 not in scores:
        return 0, scores
    best = max(scores, key=scores.get)
    # A true lag is a peak: the lags beside it fit worse, as 0 does. A score that only grows
    # towards the ends of the range (noisy depth, a small moving part) is no evidence.
    beside = [scores.get(best - 1), scores.get(best + 1)]
    peak = all(b is not None and scores[best] >= b + MIN_LAG_GAIN / 2 for b in beside)
    return (best if peak and scores[best] >= scores[0] + MIN_LAG_GAIN else 0), scores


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


def disparity_to_depth(
    disparity: np.ndarray,
    hands: np.ndarray,
    valid: np.ndarray,
    K: np.ndarray,
    hand_masks: np.ndarray | None = None,
    tolerance: float = 0.01,
) -> tuple[np.ndarray, tuple[float, float]]:
    """Metric depth from a relative inverse depth (a monocular estimator's disparity, known up
    to scale and shift), its metric scale taken from the metric hands as App. A.2 intends.

    At each detected hand keypoint's pixel, ``1 / (z − FINGER_RADIUS) ≈ a · D + b`` (the
    keypoint is a joint centre, the depth map sees the skin), fitted over all frames by RANSAC
    on pairs of samples and then least squares on the samples whose depth it explains within
    ``tolerance`` metres: keypoints hidden behind the object or by the hand itself sample a
    nearer surface and are left out.

    Args:
        disparity: ``(T, H, W)`` relative inverse depth, larger nearer.
        hands: ``(T, 2, 21, 3)`` camera-frame keypoints, metres; ``valid (T, 2)``.
        K: ``(3, 3)`` intrinsics.
        hand_masks: ``(T, H, W)`` bool, optional: only keypoints whose pixel shows the hand
            are used. Without them, fingers hidden behind the object (a grasp's far side)
            sample the object's nearer depth and bias the fit.

    Returns:
        ``depth (T, H, W)`` metres (0 where the fit gives no positive depth) and ``(a, b)``.

    Raises:
        DemoError: too few hand keypoints fall inside the frames, or the fit is not a depth.
    """
    from dexman.errors import DemoError

    _, H, W = disparity.shape
    t, h = np.nonzero(valid)
    kp = hands[t, h].reshape(-1, 3)
    frame = np.repeat(t, 21)
    z = kp[:, 2] - FINGER_RADIUS
    uvw = kp @ np.asarray(K).T
    ok = (z > 0.05) & np.isfinite(uvw).all(axis=1)
    u = np.round(uvw[ok, 0] / uvw[ok, 2]).astype(int)
    v = np.round(uvw[ok, 1] / uvw[ok, 2]).astype(int)
    inside = (u >= 0) & (u < W) & (v >= 0) & (v < H)
    f, u, v, y = frame[ok][inside], u[inside], v[inside], 1.0 / z[ok][inside]
    if hand_masks is not None:
        seen = hand_masks[f, v, u]
        f, u, v, y = f[seen], u[seen], v[seen], y[seen]
    d = disparity[f, v, u]
    if len(d) < 20:
        raise DemoError(
            f"depth: a relative depth estimator takes its scale from the hands, and only "
            f"{len(d)} hand keypoints fall inside the frames (20 needed)"
        )
    A = np.c_[d, np.ones_like(d)]
    z_obs = 1.0 / y

    def inliers(c):
        inv = A @ c
        return (inv > 0) & (np.abs(1.0 / np.where(inv > 0, inv, 1.0) - z_obs) <= tolerance)

    # RANSAC over pairs of samples, then least squares on the largest consensus: a quarter of
    # the keypoints can show another part of the hand in front (the thumb over the palm).
    rng = np.random.default_rng(0)
    best = np.ones(len(d), bool)
    best_count = -1
    for _ in range(300):
        i, j = rng.choice(len(d), 2, replace=False)
        if abs(d[i] - d[j]) < 1e-12:
            continue
        a_ = (y[i] - y[j]) / (d[i] - d[j])
        keep = inliers(np.array([a_, y[i] - a_ * d[i]]))
        if keep.sum() > best_count:
            best, best_count = keep, int(keep.sum())
    keep = best if best_count >= 10 else np.ones(len(d), bool)
    for _ in range(3):
        coef = np.linalg.lstsq(A[keep], y[keep], rcond=None)[0]
        new = inliers(coef)
        if new.sum() < 10 or (new == keep).all():
            break
        keep = new
    a, b = float(coef[0]), float(coef[1])
    if not a > 0:
        raise DemoError(
            f"depth: the estimator's disparity does not grow towards the hands (1/z = {a:.3g} d "
            f"+ {b:.3g}); is it a depth rather than a disparity?"
        )
    inv = a * disparity + b
    depth = np.where(inv > 1e-3, 1.0 / np.maximum(inv, 1e-3), 0.0)
    return depth, (a, b)


HAND_SCALES = (0.7, 1.4)
"""The range of a person's hand size relative to MediaPipe's metric hand (an adult's is within
it); a fit outside it says more of the intrinsics or the depth than of the hand."""


def place_hands_on_depth(
    hands: np.ndarray,
    valid: np.ndarray,
    depth: np.ndarray,
    K: np.ndarray,
    agree: float = 0.015,
    min_keypoints: int = 5,
    min_detections: int = 3,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Puts each detected hand on the metric depth: first its size, then its distance.

    An RGB hand estimator's hand is metric in shape but of a canonical size (MediaPipe's world
    landmarks are an average hand's), and PnP places it at the distance where that size has
    the seen size: a person's hand 10 % larger than the canonical one comes out 10 % nearer
    than it is, ~10 cm at a metre. An RGB-D recording measures the distance, and a person's
    hand keeps its size, so:

    1. Per detection, each keypoint's ratio ``(depth(pixel) + FINGER_RADIUS) / z`` at its
       pixel; the median of the ratios within ``agree`` metres (in depth) of the median
       (keypoints hidden by the object or by the hand itself see a nearer surface) when at
       least ``min_keypoints`` agree. The hand's scale is the median of its detections'
       ratios (with at least ``min_detections`` of them); within :data:`HAND_SCALES` the hand
       is scaled by it about the camera centre, which leaves its image unchanged; outside, it
       is left unscaled (no person's hand is that size: the intrinsics or the depth are off, or
       the detection is not of the hand the depth sees).
    2. Per detection, the remaining offset ``depth + FINGER_RADIUS − z`` (median of the
       agreeing keypoints, as above) moves the hand along the ray through its centroid: this
       per-frame correction is what the detection and the depth still disagree by.

    Args:
        hands: ``(T, 2, 21, 3)`` camera frame, metres; ``valid (T, 2)``.
        depth: ``(T, H, W)`` metres, 0 where missing; ``K (3, 3)``.

    Returns:
        The placed hands ``(T, 2, 21, 3)``, the per-frame corrections ``(T, 2)`` along camera
        z after the scale (metres; NaN where a hand was not moved) and the fitted scales
        ``(2,)`` (left, right; NaN without enough detections; applied only within
        :data:`HAND_SCALES`).
    """
    out = np.array(hands, np.float64, copy=True)
    shift = np.full(valid.shape, np.nan)
    scales = np.full(2, np.nan)
    _, H, W = depth.shape

    def agreeing(kp, t):
        """``(depth + radius, z)`` of the keypoints that agree, or None."""
        uvw = kp @ np.asarray(K).T
        if not (np.isfinite(uvw).all() and (uvw[:, 2] > 0).all()):
            return None
        u = np.round(uvw[:, 0] / uvw[:, 2]).astype(int)
        v = np.round(uvw[:, 1] / uvw[:, 2]).astype(int)
        inside = (u >= 0) & (u < W) & (v >= 0) & (v < H)
        d = np.zeros(len(kp))
        d[inside] = depth[t, v[inside], u[inside]]
        seen = d > 0
        if seen.sum() < min_keypoints:
            return None
        off = d[seen] + FINGER_RADIUS - kp[seen, 2]
        near = np.abs(off - np.median(off)) <= agree
        if near.sum() < min_keypoints:
            return None
        return d[seen][near] + FINGER_RADIUS, kp[seen, 2][near]

    for h in range(2):
        ratios = []
        for t in np.flatnonzero(valid[:, h]):
            got = agreeing(out[t, h], t)
            if got is not None:
                ratios.append(float(np.median(got[0] / got[1])))
        if len(ratios) >= min_detections:
            scales[h] = float(np.median(ratios))
            if HAND_SCALES[0] <= scales[h] <= HAND_SCALES[1]:
                out[:, h] *= scales[h]
    for t, h in zip(*np.nonzero(valid), strict=True):
        got = agreeing(out[t, h], t)
        if got is None:
            continue
        dz = float(np.median(got[0] - got[1]))
        c = out[t, h].mean(axis=0)
        out[t, h] = out[t, h] + dz * c / c[2]
        shift[t, h] = dz
    return out, shift, scales
