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

import time

import numpy as np

from dexman import geom
from dexman import robot as robot_mod
from dexman.errors import DemoError
from dexman.perception.align import align_scene, scene_axes, table_points
from dexman.perception.depth import align_depth_chunks, hand_depth_scale
from dexman.perception.hands import detect_body, detect_hands
from dexman.perception.masks import box_mask, propagate_mask
from dexman.perception.pose import initial_pose, track_poses
from dexman.perception.track import HandObjectTrack, PerceptionConfig
from dexman.sources import Demo, MocapDemo

__all__ = [
    "HandObjectTrack",
    "PerceptionConfig",
    "align_depth_chunks",
    "align_scene",
    "box_mask",
    "detect_body",
    "detect_hands",
    "hand_depth_scale",
    "perceive",
    "propagate_mask",
]


def perceive(
    demo: Demo | MocapDemo,
    config: PerceptionConfig | None = None,
    log=None,
    *,
    robot: str | robot_mod.Robot = robot_mod.DEFAULT_ROBOT,
) -> HandObjectTrack:
    """Runs the perception steps (module docstring) on ``demo``; the scene is aligned to
    ``robot`` (a name or path for :func:`dexman.robot.load`, or a loaded robot): the person's
    pelvis goes to the robot's.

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
        model = geom.sample_surface(vertices, faces, cfg.model_points, cfg.seed)
        conf = np.ones(len(T_cam_obj))
        notes.append("object poses: sidecar")
    else:
        first = next(
            (i for i in range(demo.num_frames) if masks[i].sum() >= cfg.min_object_pixels), None
        )
        if first is None:
            raise DemoError(f"{demo.path}: the object is never visible in its masks")
        obs0 = geom.unproject_depth(depth[first], demo.K, masks[first])
        up, forward = scene_axes(depth[0], masks[0], hand_masks, demo, cfg)
        T0, scale, model = initial_pose(
            obs0, vertices, faces, cfg, up, forward, masks[first], demo.K
        )
        poses, conf = track_poses(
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
    table_pts = table_points(depth[0], masks[0], hand_masks, demo.K)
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
    r = robot if isinstance(robot, robot_mod.Robot) else robot_mod.load(robot)
    T_sim_cam, table_height = align_scene(table_pts, hips, pelvis, centre, cfg, notes, r.pelvis())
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
