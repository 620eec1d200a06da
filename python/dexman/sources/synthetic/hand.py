"""The synthetic hand: a 21-keypoint human hand model (MediaPipe/MANO order), top-down grasps
of an object, and a triangle mesh of the hand for rendering."""

from __future__ import annotations

import math

import numpy as np

from dexman import geom

__all__ = ["OPEN_LIFT", "grasp", "hand_mesh", "hand_template", "thumb_to"]

# 21-keypoint hand (MediaPipe/MANO order) of a right hand in its wrist frame, fingers along
# +x, palm facing -z, thumb towards +y: MCP bases and phalanx lengths (metres).
_MCP = np.array(
    [[0.085, 0.025, 0.0], [0.090, 0.004, 0.0], [0.085, -0.015, 0.0], [0.076, -0.032, 0.0]]
)
_PHALANX = np.array(
    [[0.040, 0.024, 0.020], [0.045, 0.027, 0.021], [0.042, 0.025, 0.021], [0.033, 0.019, 0.018]]
)
_THUMB = np.array(
    [[0.025, 0.022, -0.010], [0.048, 0.042, -0.016], [0.070, 0.056, -0.020], [0.090, 0.066, -0.024]]
)
_BONES = [
    (0, 1),
    (1, 2),
    (2, 3),
    (3, 4),
    (0, 5),
    (5, 6),
    (6, 7),
    (7, 8),
    (0, 9),
    (9, 10),
    (10, 11),
    (11, 12),
    (0, 13),
    (13, 14),
    (14, 15),
    (15, 16),
    (0, 17),
    (17, 18),
    (18, 19),
    (19, 20),
    (5, 9),
    (9, 13),
    (13, 17),
]


def hand_template(curl: float = 0.0, side: str = "right") -> np.ndarray:
    """``(21, 3)`` keypoints of a hand in its wrist frame (fingers +x, palm -z; thumb +y for
    the right hand, -y for the left) with every finger flexed by ``curl`` radians per joint."""
    kp = np.zeros((21, 3))
    kp[1:5] = _THUMB
    for f in range(4):
        p, ang = _MCP[f].copy(), 0.0
        kp[5 + 4 * f] = p
        for k, length in enumerate(_PHALANX[f]):
            ang += curl * (1.0, 1.1, 0.8)[k]
            p = p + length * np.array([math.cos(ang), 0.0, -math.sin(ang)])
            kp[6 + 4 * f + k] = p
    if side == "left":
        kp[:, 1] *= -1
    return kp


OPEN_LIFT = np.array([0.0, 0.0, 0.015])
"""How much higher the open hand is than the closed grasp, metres (object frame)."""


def grasp(vertices, faces, side: str, y_centre: float) -> tuple[np.ndarray, np.ndarray]:
    """Open and closed keypoints ``(21, 3)`` of a top-down grasp in the object frame: palm
    above, fingers along +x wrapping the far side, thumb on the near side, tips on the
    surface.

    The open hand's thumb is already spread to the near side, above the top, as a reaching
    hand shapes its grip: the closing (a straight blend of the two) then brings it down the
    near side instead of through the object.
    """
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    R = np.diag([1.0, 1.0, 1.0])
    wrist = np.array([hi[0] - 0.085, y_centre, hi[2] + 0.018])
    best, best_err = 0.0, np.inf
    for curl in np.linspace(0.1, 1.4, 27):
        kp = hand_template(curl, side) @ R.T + wrist
        err = abs(np.mean(kp[[8, 12, 16], 0]) - hi[0]) + abs(np.mean(kp[[8, 12, 16], 2]))
        if err < best_err:
            best, best_err = curl, err
    sgn = 1.0 if side == "right" else -1.0
    closed = hand_template(best, side) @ R.T + wrist
    # The thumb opposes the fingers on the near side.
    thumb_to(closed, np.array([lo[0], y_centre + sgn * 0.015, 0.3 * hi[2]]))
    tips = closed[[4, 8, 12, 16, 20]]
    on = geom.closest_points_on_mesh(tips, vertices, faces).points
    closed[[4, 8, 12, 16, 20]] = on
    opened = hand_template(0.15, side) @ R.T + wrist
    thumb_to(opened, np.array([lo[0] - 0.015, y_centre + sgn * 0.015, hi[2] + 0.01]))
    return opened + OPEN_LIFT, closed


def thumb_to(kp: np.ndarray, tip: np.ndarray) -> None:
    """Bends the thumb of hand ``kp (21, 3)`` in place from its base to end at ``tip``, its
    middle joints bowed out towards -x (away from the object's near side)."""
    base = kp[1]
    for k, frac in zip((2, 3, 4), (0.4, 0.75, 1.0), strict=True):
        mid = base + frac * (tip - base)
        mid[0] -= 0.012 * math.sin(math.pi * frac)
        kp[k] = mid


def _segments(kp: np.ndarray) -> np.ndarray:
    """``(23, 2, 3)`` the hand's bones as keypoint pairs."""
    return np.array([[kp[a], kp[b]] for a, b in _BONES])


def hand_mesh(kp_cam: np.ndarray, radius: float = 0.009):
    """A triangle mesh of capsule-like bones (8-sided prisms) through the keypoints."""
    n_side = 8
    ang = np.linspace(0, 2 * np.pi, n_side, endpoint=False)
    verts, faces = [], []
    for a, b in _segments(kp_cam):
        d = b - a
        length = np.linalg.norm(d)
        if length < 1e-6:
            continue
        d = d / length
        u = np.cross(d, [1.0, 0, 0])
        if np.linalg.norm(u) < 1e-3:
            u = np.cross(d, [0, 1.0, 0])
        u /= np.linalg.norm(u)
        v = np.cross(d, u)
        ring = radius * (np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * v)
        a2, b2 = a - d * radius * 0.7, b + d * radius * 0.7
        start = sum(len(x) for x in verts)
        verts.append(np.vstack([a2 + ring, b2 + ring, a2[None], b2[None]]))
        for i in range(n_side):
            j = (i + 1) % n_side
            faces += [
                [start + i, start + j, start + n_side + i],
                [start + j, start + n_side + j, start + n_side + i],
                [start + 2 * n_side, start + j, start + i],
                [start + 2 * n_side + 1, start + n_side + i, start + n_side + j],
            ]
    return np.vstack(verts), np.array(faces, np.int64)
