"""Object pose (App. A.3): the first pose and the mesh scale by a search scored by ICP and the
first mask (the Any6D step), then point tracks lifted with depth chained by RANSAC Kabsch and
refined by ICP against the observed object points."""

from __future__ import annotations

import math

import numpy as np

from dexman import geom
from dexman.errors import ConvergenceError, DexmanError
from dexman.perception.hands import PALM

__all__ = ["fit_pose", "initial_pose", "thin", "track_poses"]


def _rotations() -> list[np.ndarray]:
    """The 24 rotations of the cube, then each turned by 45° about z: a coarse cover of SO(3)."""
    out = []
    axes = np.eye(3)
    for i in range(3):
        for si in (1, -1):
            for j in range(3):
                if j == i:
                    continue
                for sj in (1, -1):
                    x, y = si * axes[i], sj * axes[j]
                    out.append(np.stack([x, y, np.cross(x, y)], axis=1))
    c = math.sqrt(0.5)
    rz = np.array([[c, -c, 0], [c, c, 0], [0, 0, 1.0]])
    return out + [R @ rz for R in out]


def fit_pose(observed, model, T_cam_obj, cfg, iterations=None):
    """Refines ``T_cam_obj`` by ICP of the observed points (camera) onto the model points."""
    try:
        res = geom.icp(
            observed,
            model,
            np.linalg.inv(T_cam_obj),
            max_correspondence_distance=cfg.icp_distance,
            max_iterations=iterations or cfg.icp_iterations,
        )
    except ConvergenceError:
        return T_cam_obj, 0.0, np.inf
    T_obj_cam, fitness, rmse = res.T, res.fitness, res.rmse
    return np.linalg.inv(T_obj_cam), float(fitness), float(rmse)


def initial_pose(observed, vertices, faces, cfg, up=None, forward=None, mask=None, K=None):
    """Scale and first pose by search: every scale × rotation candidate, centred on the
    observation, refined by ICP; the best explains most points with the least error.

    With the first mask, the score also counts the overlap of the mesh rendered at the
    candidate with the mask, which is what decides the scale: from one view, a larger copy of
    a box fits the visible faces as well as the true one, but not the silhouette.

    Symmetric objects fit equally well in several poses; among those within 0.02 of the best
    score, the one whose object axes best match the scene's (z up, x forward: meshes are
    normally upright in their own frame) is kept, so the choice is stable and canonical."""
    centre = observed.mean(axis=0)
    found = []
    base = geom.sample_surface(vertices, faces, cfg.model_points, cfg.seed)
    sub = observed[np.random.default_rng(cfg.seed).permutation(len(observed))[:400]]
    for s in cfg.scales:
        model = base * s
        for R in _rotations():
            T = np.eye(4)
            T[:3, :3] = R
            # Centre the model's visible half on the observation: push it back by its radius.
            T[:3, 3] = centre + centre / np.linalg.norm(centre) * 0.3 * np.ptp(model, axis=0).mean()
            T, fitness, rmse = fit_pose(sub, model, T, cfg, iterations=20)
            score = fitness - 20.0 * min(rmse, 0.05)
            if mask is not None:
                rendered = geom.rasterize(vertices * s, faces, T, K, *mask.shape).mask
                score += geom.mask_iou(rendered, mask)
            found.append((score, T, s))
    top = max(f[0] for f in found)
    near = [f for f in found if f[0] >= top - 0.02]

    def canonical(f):
        R = f[1][:3, :3]
        return (0.0 if up is None else R[:, 2] @ up) + (
            0.0 if forward is None else 0.5 * (R[:, 0] @ forward)
        )

    _, T, s = max(near, key=canonical)
    T, _, _ = fit_pose(observed, base * s, T, cfg, iterations=50)
    return T, s, base * s


CONTACT = 0.03
"""A hand holds the object when one of its keypoints is this close to the object's posed
points, metres (a fingertip's keypoint sits a finger's half-width off the surface)."""


def hand_motion(hands, valid, i, posed) -> np.ndarray | None:
    """``(4, 4)`` the rigid motion from frame ``i − 1`` to ``i`` of the hand that holds the
    object (posed points ``posed (N, 3)`` at frame ``i − 1``, camera frame), by Kabsch of its
    palm keypoints, or None when no hand seen in both frames is within :data:`CONTACT`."""
    best, near = None, CONTACT
    for h in range(hands.shape[1]):
        if not (valid[i - 1, h] and valid[i, h]):
            continue
        a, b = hands[i - 1, h], hands[i, h]
        if not (np.isfinite(a).all() and np.isfinite(b).all()):
            continue
        d = float(geom.nearest_vertices(a, posed).distance.min())
        if d <= near:
            try:
                best, near = geom.kabsch(a[list(PALM)], b[list(PALM)]), d
            except DexmanError:
                continue
    return best


def track_poses(
    gray, depth, masks, K, T0, model, cfg, grow: float | None = None, hands=None, hand_valid=None
):
    """Poses ``(T, 4, 4)``, confidence ``(T,)`` by the configured method from ``T0``.

    With ``grow`` (metres), ``model`` is the object's points seen so far rather than a mesh's:
    each frame's observed points that the refined pose explains are added to it in the object
    frame, thinned to one per ``grow``-sized cell, so that later frames are refined against
    every side seen before (frame-to-model tracking).

    With the camera-frame ``hands (T, 2, 21, 3)`` and ``hand_valid (T, 2)``, a hand that holds
    the object (:func:`hand_motion`) also predicts its motion, as the contact prior has it: the
    hand hides much of what it holds, and the few points left may not pin the pose. The
    refinement starts from both predictions and keeps the better fit; a frame with too few
    object points keeps the hand's prediction."""
    import cv2

    n = len(gray)
    poses = np.repeat(T0[None], n, axis=0)
    conf = np.zeros(n)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    H, W = depth.shape[1:]

    def lift(uv, d):
        u = np.clip(np.round(uv[:, 0]).astype(int), 0, W - 1)
        v = np.clip(np.round(uv[:, 1]).astype(int), 0, H - 1)
        z = d[v, u]
        return np.c_[(uv[:, 0] - cx) * z / fx, (uv[:, 1] - cy) * z / fy, z], z > 0

    def observed(i):
        return geom.unproject_depth(depth[i], K, masks[i]) if masks[i].sum() else np.zeros((0, 3))

    obs0 = observed(0)
    if len(obs0):
        _, conf[0], _ = fit_pose(obs0, model, T0, cfg, iterations=1)
    pts = None
    for i in range(1, n):
        prev = poses[i - 1]
        pred = prev
        if cfg.method in ("ours", "tracks"):
            if pts is None or len(pts) < cfg.min_points:
                m = cv2.erode(masks[i - 1].astype(np.uint8), np.ones((3, 3), np.uint8))
                pts = cv2.goodFeaturesToTrack(gray[i - 1], cfg.max_points, 0.005, 3, mask=m)
            if pts is not None and len(pts) >= 4:
                nxt, st, _ = cv2.calcOpticalFlowPyrLK(
                    gray[i - 1], gray[i], pts, None, winSize=(15, 15), maxLevel=3
                )
                back, st2, _ = cv2.calcOpticalFlowPyrLK(
                    gray[i], gray[i - 1], nxt, None, winSize=(15, 15), maxLevel=3
                )
                fb = np.linalg.norm((back - pts)[:, 0], axis=1)
                ok = (st[:, 0] == 1) & (st2[:, 0] == 1) & (fb < 1.0)
                a, b = pts[ok, 0], nxt[ok, 0]
                if len(b):
                    ub = np.clip(np.round(b).astype(int), 0, [W - 1, H - 1])
                    inside = masks[i][ub[:, 1], ub[:, 0]]
                    a, b = a[inside], b[inside]
                Pa, va = lift(a, depth[i - 1])
                Pb, vb = lift(b, depth[i])
                v = va & vb
                if v.sum() >= 6:
                    try:
                        fit = geom.kabsch_ransac(
                            Pa[v], Pb[v], cfg.kabsch_threshold, seed=cfg.seed + i
                        )
                        dT, inl = fit.T, fit.inliers
                        if inl.sum() >= 4:
                            pred = dT @ prev
                    except DexmanError:
                        pass
                pts = b[:, None, :].astype(np.float32) if len(b) else None
        held = None
        if hands is not None and cfg.method == "ours":
            posed = model[:: max(1, len(model) // 300)] @ prev[:3, :3].T + prev[:3, 3]
            motion = hand_motion(hands, hand_valid, i, posed)
            held = None if motion is None else motion @ prev
        obs = observed(i)
        if len(obs) < cfg.min_object_pixels:
            poses[i], conf[i] = (held if held is not None else pred), 0.0
            continue
        if cfg.method == "tracks":
            _, conf[i], _ = fit_pose(obs, model, pred, cfg, iterations=1)
            poses[i] = pred
        else:
            poses[i], conf[i], rmse = fit_pose(obs, model, pred, cfg)
            if held is not None:
                T_h, c_h, r_h = fit_pose(obs, model, held, cfg)
                if c_h - 20.0 * min(r_h, 0.05) > conf[i] - 20.0 * min(rmse, 0.05):
                    poses[i], conf[i] = T_h, c_h
        if grow and conf[i] >= cfg.min_fitness:
            Ti = np.linalg.inv(poses[i])
            model = thin(np.vstack([model, obs @ Ti[:3, :3].T + Ti[:3, 3]]), grow)
    return poses, conf


def thin(points: np.ndarray, cell: float) -> np.ndarray:
    """``points (N, 3)`` with one kept per ``cell``-sized cube (the first in order), so that
    earlier points win and the count stays bounded by the surface area."""
    keys = np.floor(points / cell).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return points[np.sort(first)]


# ------------------------------------------------------------------------------ scene
