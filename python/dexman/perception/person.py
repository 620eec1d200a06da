"""The person in an RGB-D recording: a mask per frame of the hands, the arms and the body, to
keep out of the object's mask, the fusion and the tracker.

A recording without hand masks shows the person's hand on the object while it is moved, and
a mask propagated from the object's first mask by colour takes in the hand and the forearm
once they touch it (the fused mesh then grows an arm). The person is found without a model's
weights, from what the recording measures:

* **the hands**, from the hand estimator's keypoints: each bone a capsule of a finger's width,
  the palm filled, where the depth agrees with the part drawn there (:func:`hand_mask`);
* **the arms and the body**, by depth: the pixels nearer than the static scene behind them
  (the farthest depth seen at the pixel over the recording, less :data:`FOREGROUND_MARGIN`)
  form the moving foreground, the person and any object they moved. Less the hands, its
  connected parts that hold a forearm's seed (the pixels beyond the wrist, away from the
  fingers) or reach the image's border (where a person standing close leaves the frame) are
  the person; an object held in the hand is cut from the arm by the hand itself.
"""

from __future__ import annotations

import numpy as np

from dexman.perception.depth import FINGER_RADIUS
from dexman.perception.hands import BONES, PALM

__all__ = [
    "FOREGROUND_MARGIN",
    "HAND_DEPTH_TOLERANCE",
    "PersonMasks",
    "background_depth",
    "hand_mask",
]

FOREGROUND_MARGIN = 0.04
"""How much nearer than the static scene a pixel must be to be foreground, metres: above the
depth's noise at a metre or two, below a forearm's thickness."""


def background_depth(depth: np.ndarray, min_seen: int = 3) -> np.ndarray:
    """``(H, W)`` the static scene's depth: per pixel the second farthest valid depth over the
    frames (a person passes in front of the scene, never behind it; a person standing in one
    place for most of the recording still leaves it once; the second, not the farthest, so
    that one wild reading does not count); 0 where fewer than ``min_seen`` frames measured
    it."""
    d = np.where(depth > 0, depth, -np.inf)
    seen = (depth > 0).sum(axis=0)
    second = np.sort(d, axis=0)[-2] if len(d) >= 2 else d[0]
    return np.where(seen >= min_seen, second, 0.0)


HAND_DEPTH_TOLERANCE = 0.025
"""How far a pixel's depth may be from the depth of the hand drawn there to show the hand,
metres: a finger's thickness and the sensor's noise at a metre or two."""


def hand_mask(
    uv: np.ndarray,
    radius_px: float,
    shape: tuple[int, int],
    z: np.ndarray | None = None,
    depth: np.ndarray | None = None,
) -> np.ndarray:
    """``(H, W)`` bool: a hand's 21 image keypoints ``uv (21, 2)`` (pixels) drawn as capsules
    of ``radius_px`` along its bones, the palm polygon filled.

    With the keypoints' camera depths ``z (21,)`` and the frame's ``depth (H, W)`` (metres, 0
    where missing), a drawn pixel is kept only where its depth is missing or within
    :data:`HAND_DEPTH_TOLERANCE` of the part drawn there (the nearest part where parts
    overlap): a nearer depth is something in front of the hand (the object it holds from
    behind), a farther one is seen past it (between the fingers, beside the palm)."""
    import cv2

    H, W = shape
    p = np.round(uv).astype(np.int32)
    r = max(round(float(radius_px)), 1)
    zbuf = np.full(shape, np.inf, np.float32)
    out = np.zeros(shape, bool)
    lo = np.maximum(p.min(axis=0) - r - 1, 0)
    hi = np.minimum(p.max(axis=0) + r + 2, [W, H])
    if (hi <= lo).any():
        return out
    sub = np.zeros((hi[1] - lo[1], hi[0] - lo[0]), np.uint8)
    q = p - lo
    for part in [None, *BONES]:  # the palm, then each bone
        sub[:] = 0
        if part is None:
            cv2.fillConvexPoly(sub, cv2.convexHull(q[list(PALM)]), 1)
            zk = float(np.mean(z[list(PALM)])) if z is not None else 0.0
        else:
            a, b = part
            cv2.line(sub, (int(q[a][0]), int(q[a][1])), (int(q[b][0]), int(q[b][1])), 1, 2 * r)
            cv2.circle(sub, (int(q[a][0]), int(q[a][1])), r, 1, -1)
            cv2.circle(sub, (int(q[b][0]), int(q[b][1])), r, 1, -1)
            zk = float(0.5 * (z[a] + z[b])) if z is not None else 0.0
        on = sub > 0
        view = zbuf[lo[1] : hi[1], lo[0] : hi[0]]
        view[on] = np.minimum(view[on], zk)
        out[lo[1] : hi[1], lo[0] : hi[0]] |= on
    if z is not None and depth is not None:
        d = depth
        out &= (d == 0) | (np.abs(d - zbuf) <= HAND_DEPTH_TOLERANCE)
    return out


class PersonMasks:
    """The person's mask of each frame of a recording (module docstring), made on demand and
    kept: ``finder(t, keep_out)`` returns frame ``t``'s ``(H, W)`` bool mask, ``keep_out``
    ``(H, W)`` bool the pixels known to be the object's (its mask carried from the frame
    before), which are never the person's and cut a held object off the arm; ``masks``
    holds every frame's mask made so far (``(T, H, W)``, False where none was made).

    Args:
        depth: ``(T, H, W)`` metres, 0 where missing.
        hands: ``(T, 2, 21, 3)`` camera-frame keypoints, metres; ``valid (T, 2)``.
        K: ``(3, 3)`` intrinsics.
        margin: metres added to a finger's half-width when drawing the hands.
        reach: a frame without a detected hand borrows the nearest detection within this many
            frames (a hand missed for a frame is still there).
    """

    def __init__(self, depth, hands, valid, K, margin: float = 0.004, reach: int = 2) -> None:
        self.depth, self.hands, self.valid = depth, hands, np.asarray(valid, bool)
        self.K = np.asarray(K, np.float64)
        self.margin, self.reach = margin, reach
        self.background = background_depth(depth)
        T, H, W = depth.shape
        self.masks = np.zeros((T, H, W), bool)
        self.hands_drawn = np.zeros((T, H, W), bool)
        """The hands drawn from their keypoints in each frame made so far (part of masks)."""
        self._border = np.zeros((H, W), bool)
        self._border[0, :] = self._border[-1, :] = self._border[:, 0] = self._border[:, -1] = True

    def _hands(self, t: int) -> tuple[np.ndarray, np.ndarray]:
        """Frame ``t``'s hands drawn and their forearms' seeds, ``(H, W)`` bool each."""
        import cv2

        T, H, W = self.depth.shape
        have = self.valid.any(axis=1)
        near = [s for s in range(max(0, t - self.reach), min(T, t + self.reach + 1)) if have[s]]
        hand = np.zeros((H, W), bool)
        seeds = np.zeros((H, W), np.uint8)
        if not near:
            return hand, seeds > 0
        src = min(near, key=lambda s: abs(s - t))
        for h in np.flatnonzero(self.valid[src]):
            kp = self.hands[src, h]
            uvw = kp @ self.K.T
            if not (np.isfinite(uvw).all() and (uvw[:, 2] > 0).all()):
                continue
            uv = uvw[:, :2] / uvw[:, 2:]
            r = (FINGER_RADIUS + self.margin) * self.K[0, 0] / float(np.median(kp[:, 2]))
            hand |= hand_mask(uv, r, (H, W), kp[:, 2], self.depth[t])
            axis = uv[0] - uv[9]  # from the middle knuckle to the wrist: up the forearm
            for f in (0.6, 0.9, 1.2):
                q = np.round(uv[0] + f * axis).astype(int)
                if 0 <= q[0] < W and 0 <= q[1] < H:
                    cv2.circle(seeds, (int(q[0]), int(q[1])), max(int(r), 1), 1, -1)
        return hand, seeds > 0

    def __call__(self, t: int, keep_out: np.ndarray | None = None) -> np.ndarray:
        import cv2

        d, bg = self.depth[t], self.background
        fg = (d > 0) & (bg > 0) & (d < bg - FOREGROUND_MARGIN)
        hand, seeds = self._hands(t)  # the hand wins over keep_out: it is seen in front
        self.hands_drawn[t] = hand
        rest = fg & ~hand
        if keep_out is not None:
            rest &= ~keep_out
        n, lab = cv2.connectedComponents(rest.astype(np.uint8), connectivity=8)
        keep = np.zeros(n, bool)
        keep[np.unique(lab[(seeds | self._border) & rest])] = True
        keep[0] = False
        self.masks[t] = hand | keep[lab]
        return self.masks[t]
