"""Object masks: the first from a pixel box by GrabCut, the rest propagated by tracked points."""

from __future__ import annotations

import numpy as np

__all__ = ["box_mask", "propagate_mask"]


def box_mask(rgb: np.ndarray, box: tuple[int, int, int, int]) -> np.ndarray:
    """The object's mask ``(H, W)`` inside a pixel box ``(x0, y0, x1, y1)``, by GrabCut."""
    import cv2

    x0, y0, x1, y1 = box
    gc = np.zeros(rgb.shape[:2], np.uint8)
    bgd, fgd = np.zeros((1, 65)), np.zeros((1, 65))
    bgr = np.ascontiguousarray(rgb[..., ::-1])
    cv2.setRNGSeed(0)  # GrabCut seeds its colour models by k-means on OpenCV's global RNG
    cv2.grabCut(bgr, gc, (x0, y0, x1 - x0, y1 - y0), bgd, fgd, 5, cv2.GC_INIT_WITH_RECT)
    return (gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)


OCCLUDER_MARGIN = 0.015
"""How far in front of the object's previous nearest depth a pixel must be to be taken for an
occluder (a hand over the object) and kept out of its mask, metres."""


def propagate_mask(
    frames_gray: np.ndarray,
    first: np.ndarray,
    frames_rgb: np.ndarray,
    depth: np.ndarray | None = None,
    person=None,
) -> np.ndarray:
    """Object masks ``(T, H, W)`` from the first frame's: each mask is the previous one moved
    by the similarity transform of LK-tracked points inside it, then refined by GrabCut.

    With ``person`` (a :class:`~dexman.perception.person.PersonMasks`), each frame's person is
    found with the moved mask kept out of it (all but the hand drawn from its keypoints) and is
    background for GrabCut, certain away from the object and on the hand drawn where the depth
    agrees, probable beside the object (its newly seen side joins the arm in depth: colour
    decides there): the
    person's hand on the object has the object's depth where they touch,
    and its colour joins the object's colour model once a mask holds it.

    With ``depth (T, H, W)`` metres, pixels nearer than the previous mask's 5th-percentile
    depth less :data:`OCCLUDER_MARGIN` are background for GrabCut: a hand over the object
    differs from it in depth more than in colour, and joining it to the mask would drag the
    mask (and the pose fitted to it) along with the hand."""
    import cv2

    T = len(frames_gray)
    masks = np.zeros((T, *first.shape), bool)
    kernel = np.ones((5, 5), np.uint8)
    masks[0] = first
    if person is not None:
        masks[0] &= ~person(0, first)
    for i in range(1, T):
        prev = masks[i - 1]
        pts = cv2.goodFeaturesToTrack(frames_gray[i - 1], 200, 0.01, 3, mask=prev.astype(np.uint8))
        warped = prev
        if pts is not None and len(pts) >= 6:
            nxt, st, _ = cv2.calcOpticalFlowPyrLK(frames_gray[i - 1], frames_gray[i], pts, None)
            good = st[:, 0] == 1
            if good.sum() >= 6:
                M, _ = cv2.estimateAffinePartial2D(pts[good], nxt[good], method=cv2.RANSAC)
                if M is not None:
                    h, w = prev.shape
                    warped = cv2.warpAffine(prev.astype(np.uint8), M, (w, h)) > 0
        gc = np.full(prev.shape, cv2.GC_BGD, np.uint8)
        grown = cv2.dilate(warped.astype(np.uint8), kernel, iterations=3) > 0
        core = cv2.erode(warped.astype(np.uint8), kernel, iterations=1) > 0
        front = np.zeros(prev.shape, bool)
        if depth is not None:
            seen = depth[i - 1][prev]
            seen = seen[seen > 0]
            if len(seen) >= 10:
                d = depth[i]
                front = (d > 0) & (d < np.percentile(seen, 5) - OCCLUDER_MARGIN)
        gc[grown] = cv2.GC_PR_BGD
        gc[warped] = cv2.GC_PR_FGD
        gc[core] = cv2.GC_FGD
        gc[front & grown] = cv2.GC_BGD
        core &= ~front
        warped = warped & ~front
        who = hard = np.zeros(prev.shape, bool)
        if person is not None:
            # The person is background for certain away from the object and on the hand drawn
            # from its keypoints where the depth agrees; beside the object (its newly seen
            # side joins the arm in depth) it is probable background, and colour decides.
            who = person(i, warped)
            beside = cv2.dilate(warped.astype(np.uint8), kernel, iterations=3) > 0
            hard = who & (~beside | person.hands_drawn[i])
            gc[who] = cv2.GC_PR_BGD
            gc[hard] = cv2.GC_BGD
            core &= ~who
            warped &= ~hard
        if core.sum() > 10 and (~grown).sum() > 10:
            bgd, fgd = np.zeros((1, 65)), np.zeros((1, 65))
            bgr = np.ascontiguousarray(frames_rgb[i][..., ::-1])
            cv2.setRNGSeed(i)  # the same masks on every run (see box_mask)
            cv2.grabCut(bgr, gc, None, bgd, fgd, 2, cv2.GC_INIT_WITH_MASK)
            masks[i] = ((gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)) & ~hard
        else:
            masks[i] = warped
        if person is not None:
            person.masks[i] &= ~masks[i]
    return masks


# ------------------------------------------------------------------------------ object pose
