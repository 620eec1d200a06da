"""Perception: from a demo to metric hand and object tracks in the simulator frame (DexMan §3.2,
App. A.1–A.4), with offline defaults for every model the paper uses.

Steps (each replaced by its sidecar when the demo has one, see :mod:`dexman.sources`):

1. **Hands** — ``hands.npz``, or MediaPipe hand landmarks lifted to the camera frame by PnP of
   its metric world landmarks against the image landmarks with the intrinsics.
2. **Depth** — the recording's depth; overlapping depth chunks are aligned object-centrically
   (App. A.1: per chunk, an affine map fitted on the object and hand pixels of the overlap) and
   then rescaled globally by the hand's width (App. A.2).
3. **Masks** — ``masks/``, or the first frame's mask propagated by the tracked points and
   refined by GrabCut.
4. **Object pose** — pyramidal Lucas–Kanade point tracks (re-seeded as they are lost) lifted
   with depth; a RANSAC Kabsch between consecutive frames chains the pose (App. A.3); each
   pose is refined by point-to-plane ICP of the mesh against the observed object points; the
   first pose and the mesh scale come from a search over rotations and scales scored by the
   refined fit (the Any6D step). ``method="tracks"`` and ``"refine"`` run one half only.
5. **Scene alignment** (App. A.4) — table plane by RANSAC on the first frame's table points →
   gravity; hips (``body.npz``) → facing: the person's right becomes the simulator's −y, so
   the person faces +x as the robot does; pelvis → the robot's pelvis.

Frames: camera frame OpenCV (x right, y down, z forward), metres; poses 4×4 object-to-camera;
the simulator frame is z up with the robot at the origin facing +x.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field

import numpy as np

from dexman import _artifacts, geom
from dexman.errors import ConvergenceError, DexmanError, InvalidInputError
from dexman.sources import Demo, DemoError, MocapDemo

__all__ = ["HandObjectTrack", "PerceptionConfig", "align_depth_chunks", "detect_hands", "perceive"]

FINGER_RADIUS = 0.009
"""Half a finger's thickness, metres: keypoints are joint centres, depth sees the skin."""
ROBOT_PELVIS = np.array([0.0, 0.0, 0.793])
"""The robot's pelvis in the simulator frame (robots/g1_shadow.xml)."""


@dataclass(frozen=True)
class PerceptionConfig:
    """Settings of :func:`perceive` (lengths in metres)."""

    method: str = "ours"
    """``"ours"`` (tracks then refinement), ``"tracks"`` (Kabsch chain only) or ``"refine"``
    (ICP from the previous pose, the FoundationPose-like baseline)."""
    max_points: int = 200
    """Point tracks kept on the object."""
    min_points: int = 40
    """Re-seed the tracks when fewer survive."""
    kabsch_threshold: float = 0.006
    icp_distance: float = 0.015
    icp_iterations: int = 30
    model_points: int = 1500
    """Surface samples of the mesh used for ICP."""
    scales: tuple[float, ...] = (0.8, 0.9, 1.0, 1.1, 1.25)
    """Mesh scale candidates (relative to the given mesh)."""
    min_fitness: float = 0.5
    """A refined pose counts as valid when this fraction of observed points fits the mesh."""
    min_object_pixels: int = 30
    table_threshold: float = 0.008
    rescale_by_hand: bool | None = None
    """Apply the App. A.2 hand-width rescale (default: when depth comes in chunks)."""
    seed: int = 0

    def __post_init__(self) -> None:
        if self.method not in ("ours", "tracks", "refine"):
            raise InvalidInputError(f"method: ours, tracks or refine, got {self.method!r}")
        if not (0 < self.kabsch_threshold < 1 and 0 < self.icp_distance < 1):
            raise InvalidInputError("kabsch_threshold and icp_distance: metres in (0, 1)")
        if not self.scales or min(self.scales) <= 0:
            raise InvalidInputError(f"scales: positive, got {self.scales}")


def _unpack_masks(z: dict, meta: dict) -> np.ndarray | None:
    if "masks_packed" not in z:
        return None
    shape = meta["mask_shape"]
    return np.unpackbits(z["masks_packed"], axis=-1, count=shape[-1]).astype(bool).reshape(shape)


@dataclass
class HandObjectTrack:
    """Perceived hands and object: camera frame, plus the camera-to-simulator transform.

    ``T`` frames; hands ordered (left, right), 21 MediaPipe keypoints.
    """

    fps: float
    K: np.ndarray
    hands_cam: np.ndarray
    """``(T, 2, 21, 3)`` metres, NaN where not detected."""
    hand_valid: np.ndarray
    """``(T, 2)`` bool."""
    vertices: np.ndarray
    """``(V, 3)`` object mesh (object frame, metres, the found scale applied)."""
    faces: np.ndarray
    T_cam_obj: np.ndarray
    """``(T, 4, 4)`` object-to-camera."""
    pose_valid: np.ndarray
    """``(T,)`` bool: the pose fits the observation (``confidence >= min_fitness``)."""
    confidence: np.ndarray
    """``(T,)`` fraction of the observed object points the posed mesh explains."""
    T_sim_cam: np.ndarray
    """``(4, 4)`` camera-to-simulator."""
    table_height: float
    scale: float = 1.0
    notes: list[str] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)
    masks: np.ndarray | None = None
    """``(T, height, width)`` bool object masks the poses were fitted to (None for mocap)."""

    @property
    def num_frames(self) -> int:
        return len(self.T_cam_obj)

    @property
    def hands(self) -> np.ndarray:
        """``(T, 2, 21, 3)`` simulator frame, NaN where not detected."""
        R, t = self.T_sim_cam[:3, :3], self.T_sim_cam[:3, 3]
        out = self.hands_cam @ R.T + t
        out[~self.hand_valid] = np.nan
        return out

    @property
    def object_poses(self) -> np.ndarray:
        """``(T, 4, 4)`` object-to-simulator."""
        return self.T_sim_cam @ self.T_cam_obj

    def save(self, directory: str | os.PathLike) -> None:
        meta = {
            "fps": self.fps,
            "table_height": self.table_height,
            "scale": self.scale,
            "notes": self.notes,
            "timings": self.timings,
        }
        arrays = {
            k: getattr(self, k)
            for k in (
                "K",
                "hands_cam",
                "hand_valid",
                "vertices",
                "faces",
                "T_cam_obj",
                "pose_valid",
                "confidence",
                "T_sim_cam",
            )
        }
        if self.masks is not None:
            meta["mask_shape"] = list(self.masks.shape)
            arrays["masks_packed"] = np.packbits(self.masks, axis=-1)
        _artifacts.save(directory, "track", meta, arrays)

    @classmethod
    def load(cls, directory: str | os.PathLike) -> HandObjectTrack:
        meta, z = _artifacts.load(directory, "track", "HandObjectTrack")
        try:
            return cls(
                meta["fps"],
                z["K"],
                z["hands_cam"],
                z["hand_valid"],
                z["vertices"],
                z["faces"],
                z["T_cam_obj"],
                z["pose_valid"],
                z["confidence"],
                z["T_sim_cam"],
                meta["table_height"],
                meta["scale"],
                meta["notes"],
                meta["timings"],
                _unpack_masks(z, meta),
            )
        except KeyError as exc:
            raise InvalidInputError(f"{directory}: not a saved HandObjectTrack (no {exc})") from exc

    @classmethod
    def from_mocap(cls, demo: MocapDemo) -> HandObjectTrack:
        """A track of a mocap demo: the simulator frame is the camera frame."""
        valid = np.isfinite(demo.hands).all(axis=(2, 3))
        th = demo.table_height
        if th is None:
            low = [
                (demo.vertices @ P[:3, :3].T + P[:3, 3])[:, 2].min() for P in demo.object_poses[:1]
            ]
            th = float(low[0])
        n = demo.num_frames
        return cls(
            demo.fps,
            np.eye(3),
            np.nan_to_num(demo.hands, nan=0.0),
            valid,
            demo.vertices,
            demo.faces,
            demo.object_poses,
            np.ones(n, bool),
            np.ones(n),
            np.eye(4),
            th,
            1.0,
            ["mocap: no perception"],
        )


# ------------------------------------------------------------------------------ hands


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


# ------------------------------------------------------------------------------ depth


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


# ------------------------------------------------------------------------------ masks


def box_mask(rgb: np.ndarray, box: tuple[int, int, int, int]) -> np.ndarray:
    """The object's mask ``(H, W)`` inside a pixel box ``(x0, y0, x1, y1)``, by GrabCut."""
    import cv2

    x0, y0, x1, y1 = box
    gc = np.zeros(rgb.shape[:2], np.uint8)
    bgd, fgd = np.zeros((1, 65)), np.zeros((1, 65))
    bgr = np.ascontiguousarray(rgb[..., ::-1])
    cv2.grabCut(bgr, gc, (x0, y0, x1 - x0, y1 - y0), bgd, fgd, 5, cv2.GC_INIT_WITH_RECT)
    return (gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)


def propagate_mask(
    frames_gray: np.ndarray, first: np.ndarray, frames_rgb: np.ndarray
) -> np.ndarray:
    """Object masks ``(T, H, W)`` from the first frame's: each mask is the previous one moved
    by the similarity transform of LK-tracked points inside it, then refined by GrabCut."""
    import cv2

    T = len(frames_gray)
    masks = np.zeros((T, *first.shape), bool)
    masks[0] = first
    kernel = np.ones((5, 5), np.uint8)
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
        gc[grown] = cv2.GC_PR_BGD
        gc[warped] = cv2.GC_PR_FGD
        gc[core] = cv2.GC_FGD
        if core.sum() > 10 and (~grown).sum() > 10:
            bgd, fgd = np.zeros((1, 65)), np.zeros((1, 65))
            bgr = np.ascontiguousarray(frames_rgb[i][..., ::-1])
            cv2.grabCut(bgr, gc, None, bgd, fgd, 2, cv2.GC_INIT_WITH_MASK)
            masks[i] = (gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)
        else:
            masks[i] = warped
    return masks


# ------------------------------------------------------------------------------ object pose


def sample_surface(vertices, faces, n, seed=0) -> np.ndarray:
    """``(≈n, 3)`` points spread evenly over a mesh's surface (its frame), for a seed."""
    import trimesh

    mesh = trimesh.Trimesh(vertices, faces, process=False)
    pts, _ = trimesh.sample.sample_surface_even(mesh, n, seed=seed)
    if len(pts) < n // 2:
        pts, _ = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return np.asarray(pts, np.float64)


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


def _fit(observed, model, T_cam_obj, cfg, iterations=None):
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


def _initial_pose(observed, vertices, faces, cfg, up=None, forward=None, mask=None, K=None):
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
    base = sample_surface(vertices, faces, cfg.model_points, cfg.seed)
    sub = observed[np.random.default_rng(cfg.seed).permutation(len(observed))[:400]]
    for s in cfg.scales:
        model = base * s
        for R in _rotations():
            T = np.eye(4)
            T[:3, :3] = R
            # Centre the model's visible half on the observation: push it back by its radius.
            T[:3, 3] = centre + centre / np.linalg.norm(centre) * 0.3 * np.ptp(model, axis=0).mean()
            T, fitness, rmse = _fit(sub, model, T, cfg, iterations=20)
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
    T, _, _ = _fit(observed, base * s, T, cfg, iterations=50)
    return T, s, base * s


def _track_poses(gray, depth, masks, K, T0, model, cfg):
    """Poses ``(T, 4, 4)``, confidence ``(T,)`` by the configured method from ``T0``."""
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
        _, conf[0], _ = _fit(obs0, model, T0, cfg, iterations=1)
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
        obs = observed(i)
        if len(obs) < cfg.min_object_pixels:
            poses[i], conf[i] = pred, 0.0
            continue
        if cfg.method == "tracks":
            _, conf[i], _ = _fit(obs, model, pred, cfg, iterations=1)
            poses[i] = pred
        else:
            poses[i], conf[i], _ = _fit(obs, model, pred, cfg)
    return poses, conf


# ------------------------------------------------------------------------------ scene


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    v, c = np.cross(a, b), float(a @ b)
    if c < -1 + 1e-12:
        axis = np.cross(a, [1.0, 0, 0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0, 1.0, 0])
        axis /= np.linalg.norm(axis)
        return 2 * np.outer(axis, axis) - np.eye(3)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1 + c)


def align_scene(
    table_points_cam, hips_cam, pelvis_cam, object_centre_cam, cfg, notes
) -> tuple[np.ndarray, float]:
    """``T_sim_cam`` and the table height (App. A.4)."""
    if len(table_points_cam) < 50:
        raise DemoError("scene: fewer than 50 table points in the first frame: cannot find gravity")
    plane = geom.fit_plane_ransac(table_points_cam, cfg.table_threshold, seed=cfg.seed)
    n, d = plane.normal, plane.offset
    R1 = _rotation_between(n, np.array([0.0, 0.0, 1.0]))
    if hips_cam is not None:
        right = R1 @ (hips_cam[1] - hips_cam[0])
        heading = right[:2]
        target = np.array([0.0, -1.0])
    else:
        notes.append("no hips: assumed the person faces away from the camera")
        heading = (R1 @ np.array([0.0, 0.0, 1.0]))[:2]
        target = np.array([1.0, 0.0])
    if np.linalg.norm(heading) < 1e-6:
        raise DemoError("scene: the hip vector is vertical; cannot find the facing direction")
    a = math.atan2(target[1], target[0]) - math.atan2(heading[1], heading[0])
    R2 = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1.0]])
    R = R2 @ R1
    if pelvis_cam is not None:
        t = ROBOT_PELVIS - R @ pelvis_cam
    else:
        notes.append("no pelvis: the object placed at the robot's default workspace point")
        t = np.array([0.33, -0.15, 0.0]) - R @ object_centre_cam
        t[2] = 0.75 - (R @ (-d * n))[2]  # the table top at 0.75 m
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    obj = R @ object_centre_cam + t
    if abs(obj[1]) > 0.35:
        shift = obj[1] - math.copysign(0.3, obj[1])
        T[1, 3] -= shift
        notes.append(f"moved the scene {-shift:+.2f} m along y into the robot's workspace")
    plane_point = -d * n
    table_height = float((R @ plane_point + T[:3, 3])[2])
    return T, table_height


def _table_points(depth0, mask0, hand_masks, K):
    import cv2

    not_table = mask0 | (hand_masks[0] if hand_masks is not None else False)
    grown = cv2.dilate(not_table.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
    return geom.unproject_depth(depth0, K, ~grown)


def _scene_axes(depth0, mask0, hand_masks, demo, cfg):
    """Up (the table normal) and the person's forward, camera frame; ``None`` if unknown."""
    pts = _table_points(depth0, mask0, hand_masks, demo.K)
    if len(pts) < 50:
        return None, None
    up = geom.fit_plane_ransac(pts, cfg.table_threshold, seed=cfg.seed).normal
    body = demo.body()
    if body is not None:
        hips = np.nanmedian(body[0], axis=0)
        forward = np.cross(up, hips[1] - hips[0])
    else:
        forward = np.array([0.0, 0.0, 1.0]) - up * up[2]
    norm = np.linalg.norm(forward)
    return up, (forward / norm if norm > 1e-9 else None)


# ------------------------------------------------------------------------------ perceive


def perceive(
    demo: Demo | MocapDemo, config: PerceptionConfig | None = None, log=None
) -> HandObjectTrack:
    """Runs the perception steps (module docstring) on ``demo``.

    Raises:
        DemoError: the demo lacks what a step needs (no depth, no mesh, no table), naming it.
    """
    import cv2

    cfg = config or PerceptionConfig()
    if isinstance(demo, MocapDemo):
        return HandObjectTrack.from_mocap(demo)
    say = log or (lambda msg: None)
    notes: list[str] = []
    timings: dict[str, float] = {}
    if not demo.intrinsics_given:
        notes.append("no intrinsics.json: assumed a 60° horizontal field of view")
    t0 = time.perf_counter()
    frames = demo.read_frames()
    gray = np.stack([cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in frames])
    timings["read"] = time.perf_counter() - t0
    # Hands.
    t0 = time.perf_counter()
    sidecar = demo.hands()
    if sidecar is not None:
        hands, hand_valid = sidecar
    else:
        hands, hand_valid = detect_hands(frames, demo.K)
        notes.append("hands: MediaPipe")
    if not hand_valid.any():
        raise DemoError(f"{demo.path}: no hand found in any frame")
    timings["hands"] = time.perf_counter() - t0
    say(f"hands: {hand_valid.any(axis=1).mean():.0%} of frames")
    # Masks.
    t0 = time.perf_counter()
    masks = demo.masks()
    if masks is None and demo.first_box() is not None:
        masks = box_mask(frames[0], demo.first_box())[None]
        notes.append("masks: the first from box.json by GrabCut")
    if masks is None:
        raise DemoError(
            f"{demo.path}: no object mask (masks/ with at least the first frame, or box.json)"
        )
    if len(masks) == 1:
        masks = propagate_mask(gray, masks[0], frames)
        notes.append("masks: propagated from the first frame")
    hand_masks = demo.masks("hand_masks")
    if hand_masks is not None and len(hand_masks) != demo.num_frames:
        hand_masks = None
    timings["masks"] = time.perf_counter() - t0
    # Depth.
    t0 = time.perf_counter()
    depth = demo.depth()
    chunked = False
    if depth is None:
        chunks = demo.depth_chunks()
        if chunks is None:
            raise DemoError(f"{demo.path}: no depth (depth/ or depth.npz): needed to lift tracks")
        regions = masks | (hand_masks if hand_masks is not None else False)
        depth, _maps = align_depth_chunks(chunks, regions, demo.num_frames)
        chunked = True
        notes.append(f"depth: {len(chunks)} chunks aligned")
    rescale = cfg.rescale_by_hand if cfg.rescale_by_hand is not None else chunked
    if rescale and hand_masks is not None:
        scale = hand_depth_scale(hands, hand_valid, depth, hand_masks, demo.K)
        if scale is not None:
            depth = depth * scale
            notes.append(f"depth: rescaled by the hand x{scale:.3f}")
    timings["depth"] = time.perf_counter() - t0
    # Object.
    t0 = time.perf_counter()
    mesh = demo.mesh()
    if mesh is None:
        raise DemoError(f"{demo.path}: no object mesh (object.obj)")
    vertices, faces = mesh
    poses_sidecar = demo.poses()
    scale = 1.0
    if poses_sidecar is not None:
        T_cam_obj = poses_sidecar
        model = sample_surface(vertices, faces, cfg.model_points, cfg.seed)
        conf = np.ones(len(T_cam_obj))
        notes.append("object poses: sidecar")
    else:
        first = next(
            (i for i in range(demo.num_frames) if masks[i].sum() >= cfg.min_object_pixels), None
        )
        if first is None:
            raise DemoError(f"{demo.path}: the object is never visible in its masks")
        obs0 = geom.unproject_depth(depth[first], demo.K, masks[first])
        up, forward = _scene_axes(depth[0], masks[0], hand_masks, demo, cfg)
        T0, scale, model = _initial_pose(
            obs0, vertices, faces, cfg, up, forward, masks[first], demo.K
        )
        poses, conf = _track_poses(
            gray[first:], depth[first:], masks[first:], demo.K, T0, model, cfg
        )
        T_cam_obj = np.concatenate([np.repeat(poses[:1], first, axis=0), poses])
        conf = np.concatenate([np.zeros(first), conf])
    valid = conf >= cfg.min_fitness
    lost = int((~valid).sum())
    if lost:
        notes.append(f"object: {lost} of {len(valid)} frames with a poor fit (marked invalid)")
    timings["object"] = time.perf_counter() - t0
    say(f"object: scale {scale:.2f}, {valid.mean():.0%} valid frames")
    # Scene.
    t0 = time.perf_counter()
    table_pts = _table_points(depth[0], masks[0], hand_masks, demo.K)
    body = demo.body()
    hips = pelvis = None
    if body is not None:
        hips, pelvis = np.nanmedian(body[0], axis=0), np.nanmedian(body[1], axis=0)
    else:
        found = detect_body(frames, demo.K)
        if found is not None:
            hips, pelvis = found
            notes.append("hips and pelvis: MediaPipe Pose")
    centre = (T_cam_obj[0] @ np.r_[vertices.mean(axis=0) * scale, 1.0])[:3]
    T_sim_cam, table_height = align_scene(table_pts, hips, pelvis, centre, cfg, notes)
    timings["scene"] = time.perf_counter() - t0
    hands_out = np.where(hand_valid[..., None, None], hands, np.nan)
    return HandObjectTrack(
        demo.fps,
        demo.K,
        hands_out,
        hand_valid,
        vertices * scale,
        faces,
        T_cam_obj,
        valid,
        conf,
        T_sim_cam,
        table_height,
        float(scale),
        notes,
        timings,
        masks.astype(bool),
    )
