"""Hands and body from RGB frames: MediaPipe landmarks lifted to the camera frame by PnP."""

from __future__ import annotations

import numpy as np

from dexman.errors import DexmanError

__all__ = ["BONES", "PALM", "detect_body", "detect_hands", "skeleton_length"]


BONES = tuple((0 if j % 4 == 1 else j - 1, j) for j in range(1, 21))
"""The 20 bones of MediaPipe's 21-keypoint hand: each finger from the wrist (0) out."""


PALM = (0, 1, 5, 9, 13, 17)
"""The hand's keypoints that move as one body: the wrist, the thumb's base, the knuckles."""


def skeleton_length(X: np.ndarray) -> np.ndarray:
    """The summed bone lengths of hands ``(..., 21, 3)``: ``(...)``, in their units."""
    a, b = np.array(BONES).T
    return np.linalg.norm(X[..., b, :] - X[..., a, :], axis=-1).sum(axis=-1)


def detect_hands(frames, K: np.ndarray, *, mirrored: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """MediaPipe hand landmarks for each RGB frame ``(H, W, 3)`` uint8, lifted to the camera
    frame: ``(keypoints (T, 2, 21, 3) metres, valid (T, 2))``, hands (left, right).

    MediaPipe's world landmarks are metric but centred on the hand; solving PnP of them against
    the image landmarks with ``K`` places them in the camera frame. Their size is its estimate
    per frame, and it wanders: a hand seen from its back while it grasps comes out up to a fifth
    smaller, and PnP then puts it a fifth nearer. A person's hand keeps its size, so each
    frame's world hand is first scaled to the median :func:`skeleton_length` of that hand over
    the clip (the person's true size is the depth's to tell:
    :func:`~dexman.perception.depth.place_hands_on_depth`). MediaPipe labels handedness as if
    the image were mirrored (a selfie view), so for ordinary footage its "Left" is the
    person's right hand; pass ``mirrored=True`` for selfie footage.

    Raises:
        DexmanError: MediaPipe is not installed (``pip install dexman[mediapipe]``).
    """
    try:
        import mediapipe as mp
    except ImportError as exc:
        raise DexmanError(
            "hands: MediaPipe is not installed (pip install 'dexman[mediapipe]'), and the demo "
            "has no hands.npz sidecar"
        ) from exc
    import cv2

    from dexman._quiet import native_stderr_to_log

    T = len(frames)
    found: list[tuple[int, int, np.ndarray, np.ndarray]] = []  # frame, side, image, world
    with (
        native_stderr_to_log("MediaPipe Hands"),
        mp.solutions.hands.Hands(
            static_image_mode=False,
            max_num_hands=2,
            model_complexity=1,
            min_detection_confidence=0.5,
        ) as hands,
    ):
        for t, img in enumerate(frames):
            h, w = img.shape[:2]
            res = hands.process(np.ascontiguousarray(img))
            sides = set()
            for lm2, lm3, hd in zip(
                res.multi_hand_landmarks or [],
                res.multi_hand_world_landmarks or [],
                res.multi_handedness or [],
                strict=False,
            ):
                side = 0 if (hd.classification[0].label == "Left") == mirrored else 1
                if side in sides:
                    continue
                sides.add(side)
                uv = np.array([[p.x * w, p.y * h] for p in lm2.landmark])
                X = np.array([[p.x, p.y, p.z] for p in lm3.landmark])
                found.append((t, side, uv, X))
    size = {
        side: float(np.median([skeleton_length(X) for _, s, _, X in found if s == side]))
        for side in {f[1] for f in found}
    }
    kp = np.full((T, 2, 21, 3), np.nan)
    valid = np.zeros((T, 2), bool)
    for t, side, uv, X in found:
        X = X * (size[side] / max(float(skeleton_length(X)), 1e-9))
        good, rvec, tvec = cv2.solvePnP(X, uv, K, None, flags=cv2.SOLVEPNP_SQPNP)
        if not good or tvec[2, 0] <= 0:
            continue
        R, _ = cv2.Rodrigues(rvec)
        kp[t, side] = X @ R.T + tvec[:, 0]
        valid[t, side] = True
    return kp, valid


def detect_body(frames, K: np.ndarray, max_frames: int = 15):
    """Hips and pelvis in the camera frame from MediaPipe Pose (its bundled full model) over
    the first ``max_frames`` frames where a person is found: ``(hips (2, 3) left/right,
    pelvis (3,))``, or ``None`` when no person (or no MediaPipe) is there.

    The world landmarks are metric and centred on the hips; PnP against the image landmarks
    places them in the camera frame, as for the hands."""
    try:
        import mediapipe as mp
    except ImportError:
        return None
    import cv2

    from dexman._quiet import native_stderr_to_log

    found = []
    with (
        native_stderr_to_log("MediaPipe Pose"),
        mp.solutions.pose.Pose(static_image_mode=True, model_complexity=1) as pose,
    ):
        for img in frames:
            res = pose.process(np.ascontiguousarray(img))
            if res.pose_landmarks is None or res.pose_world_landmarks is None:
                continue
            h, w = img.shape[:2]
            uv = np.array([[p.x * w, p.y * h] for p in res.pose_landmarks.landmark])
            X = np.array([[p.x, p.y, p.z] for p in res.pose_world_landmarks.landmark])
            vis = np.array([p.visibility for p in res.pose_landmarks.landmark]) > 0.5
            if vis.sum() < 6:
                continue
            ok, rvec, tvec = cv2.solvePnP(X[vis], uv[vis], K, None, flags=cv2.SOLVEPNP_SQPNP)
            if not ok or tvec[2, 0] <= 0:
                continue
            R, _ = cv2.Rodrigues(rvec)
            found.append(X[[23, 24]] @ R.T + tvec[:, 0])
            if len(found) >= max_frames:
                break
    if not found:
        return None
    hips = np.median(np.array(found), axis=0)
    return hips, hips.mean(axis=0)
