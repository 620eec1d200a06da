"""Hands and body from RGB frames: MediaPipe landmarks lifted to the camera frame by PnP."""

from __future__ import annotations

import numpy as np

from dexman.errors import DexmanError

__all__ = ["detect_body", "detect_hands"]


def detect_hands(frames, K: np.ndarray, *, mirrored: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """MediaPipe hand landmarks for each RGB frame ``(H, W, 3)`` uint8, lifted to the camera
    frame: ``(keypoints (T, 2, 21, 3) metres, valid (T, 2))``, hands (left, right).

    MediaPipe's world landmarks are metric but centred on the hand; solving PnP of them against
    the image landmarks with ``K`` places them in the camera frame. MediaPipe labels
    handedness as if the image were mirrored (a selfie view), so for ordinary footage its
    "Left" is the person's right hand; pass ``mirrored=True`` for selfie footage.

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

    out, valid = [], []
    with mp.solutions.hands.Hands(
        static_image_mode=False, max_num_hands=2, model_complexity=1, min_detection_confidence=0.5
    ) as hands:
        for img in frames:
            h, w = img.shape[:2]
            kp = np.full((2, 21, 3), np.nan)
            ok = np.zeros(2, bool)
            res = hands.process(np.ascontiguousarray(img))
            for lm2, lm3, hd in zip(
                res.multi_hand_landmarks or [],
                res.multi_hand_world_landmarks or [],
                res.multi_handedness or [],
                strict=False,
            ):
                label = hd.classification[0].label
                side = 0 if (label == "Left") == mirrored else 1
                uv = np.array([[p.x * w, p.y * h] for p in lm2.landmark])
                X = np.array([[p.x, p.y, p.z] for p in lm3.landmark])
                good, rvec, tvec = cv2.solvePnP(X, uv, K, None, flags=cv2.SOLVEPNP_SQPNP)
                if not good or tvec[2, 0] <= 0 or ok[side]:
                    continue
                R, _ = cv2.Rodrigues(rvec)
                kp[side] = X @ R.T + tvec[:, 0]
                ok[side] = True
            out.append(kp)
            valid.append(ok)
    return np.array(out), np.array(valid)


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

    found = []
    with mp.solutions.pose.Pose(static_image_mode=True, model_complexity=1) as pose:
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
