"""Perception: from a demo to metric hand and object tracks in the simulator frame (DexMan §3.2,
App. A.1–A.4), with offline defaults for every model the paper uses.

Steps (each replaced by its sidecar when the demo has one, see :mod:`dexman.sources`; the
estimators are chosen by name, :mod:`dexman.perception.estimators`):

1. **Hands** — ``hands.npz``, or MediaPipe hand landmarks lifted to the camera frame by PnP of
   its metric world landmarks against the image landmarks with the intrinsics.
2. **Masks** — ``masks/``, or the first frame's mask (or ``box.json``'s, by GrabCut)
   propagated by the tracked points and refined by GrabCut, or by SAM2.
3. **Depth** — the recording's depth; overlapping depth chunks are aligned object-centrically
   (App. A.1: per chunk, an affine map fitted on the object and hand pixels of the overlap) and
   then rescaled globally by the hand's width (App. A.2); or a monocular estimator's, whose
   relative output takes its metric scale from the hands.
4. **Object pose** — pyramidal Lucas–Kanade point tracks (re-seeded as they are lost) lifted
   with depth; a RANSAC Kabsch between consecutive frames chains the pose (App. A.3); each
   pose is refined by point-to-plane ICP of the mesh against the observed object points; the
   first pose and the mesh scale come from a search over rotations and scales scored by the
   refined fit (the Any6D step). ``method="tracks"`` and ``"refine"`` run one half only.
   Without ``object.obj`` the mesh is reconstructed from the depth
   (:mod:`dexman.perception.reconstruct`).
5. **Scene alignment** (App. A.4) — table plane by RANSAC on the first frame's table points →
   gravity; hips (``body.npz``) → facing: the person's right becomes the simulator's −y, so
   the person faces +x as the robot does; pelvis → the robot's pelvis.

Frames: camera frame OpenCV (x right, y down, z forward), metres; poses 4×4 object-to-camera;
the simulator frame is z up with the robot at the origin facing +x.
"""

from __future__ import annotations

import inspect
import time

import numpy as np

from dexman import geom
from dexman import robot as robot_mod
from dexman.errors import DemoError
from dexman.perception import estimators
from dexman.perception.align import align_scene, facing, table_plane
from dexman.perception.depth import (
    HAND_SCALES,
    align_depth_chunks,
    depth_lag,
    disparity_to_depth,
    hand_depth_scale,
    place_hands_on_depth,
)
from dexman.perception.hands import detect_body, detect_hands
from dexman.perception.masks import box_mask, propagate_mask
from dexman.perception.person import PersonMasks
from dexman.perception.pose import initial_pose, track_poses
from dexman.perception.reconstruct import reconstruct_object
from dexman.perception.track import HandObjectTrack, PerceptionConfig
from dexman.sources import Demo, MocapDemo

__all__ = [
    "HandObjectTrack",
    "PerceptionConfig",
    "PersonMasks",
    "align_depth_chunks",
    "align_scene",
    "box_mask",
    "depth_lag",
    "detect_body",
    "detect_hands",
    "disparity_to_depth",
    "estimators",
    "hand_depth_scale",
    "perceive",
    "place_hands_on_depth",
    "propagate_mask",
    "reconstruct_object",
]


def _hands(demo, frames, cfg):
    """``(keypoints, valid, provenance)`` by ``cfg.hands``."""
    name = cfg.hands
    if name in ("auto", "sidecar"):
        sidecar = demo.hands()
        if sidecar is not None:
            return (*sidecar, "hands.npz")
        if name == "sidecar":
            raise DemoError(f"{demo.path}: hands=sidecar, but there is no hands.npz")
        name = "mediapipe"
    est = estimators.create("hands", name, device=cfg.device)
    kp, valid = est(frames, demo.K)
    return kp, valid, getattr(est, "source", name)


def _masks(demo, frames, cfg, depth, person=None):
    """``((T, H, W) bool masks, provenance)`` by ``cfg.masks``: a full ``masks/`` is used as it
    is unless an estimator is named; otherwise its first mask (or ``box.json`` by GrabCut)
    prompts the tracker, which is also given the recording's ``depth`` (or None) and the
    ``person`` (:class:`PersonMasks` or None) if it takes them; an estimator that does not
    take the person has it taken out of its masks afterwards."""
    given = demo.masks()
    if cfg.masks in ("auto", "sidecar") and given is not None and len(given) > 1:
        return given, "masks/"
    if cfg.masks == "sidecar":
        raise DemoError(f"{demo.path}: masks=sidecar, but masks/ does not hold every frame")
    if given is not None:
        first, prompt = given[0], "the first of masks/"
    elif demo.first_box() is not None:
        first, prompt = box_mask(frames[0], demo.first_box()), "box.json by GrabCut"
    else:
        raise DemoError(
            f"{demo.path}: no object mask (masks/ with at least the first frame, or box.json)"
        )
    name = "grabcut" if cfg.masks in ("auto", "sidecar") else cfg.masks
    est = estimators.create("masks", name, cfg.mask_model, cfg.device)
    params = inspect.signature(est).parameters
    kwargs = {}
    if depth is not None and "depth" in params:
        kwargs["depth"] = depth
    if person is not None and "person" in params:
        kwargs["person"] = person
    masks = np.asarray(est(frames, first, **kwargs), bool)
    if masks.shape != (demo.num_frames, demo.height, demo.width):
        raise DemoError(f"{demo.path}: the masks estimator {name} gave shape {masks.shape}")
    if person is not None and "person" not in kwargs:
        import cv2

        core = np.ones((5, 5), np.uint8)
        for t in range(len(masks)):
            masks[t] &= ~person(t, cv2.erode(masks[t].astype(np.uint8), core) > 0)
    return masks, f"{getattr(est, 'source', name)}: propagated from {prompt}"


def _depth(demo, frames, masks, hand_masks, cfg, sensor):
    """``(depth or disparity (T, H, W), provenance, kind)`` by ``cfg.depth``; ``sensor`` is the
    demo's single-stream depth already read (or None), ``kind`` one of ``"sensor"``,
    ``"chunks"``, ``"metric"`` (an estimator's metres) and ``"disparity"``."""
    if cfg.depth in ("auto", "sidecar"):
        if sensor is not None:
            return sensor, "depth.npz" if demo.has("depth.npz") else "depth/", "sensor"
        chunks = demo.depth_chunks()
        if chunks is not None:
            regions = masks | (hand_masks if hand_masks is not None else False)
            depth, _maps = align_depth_chunks(chunks, regions, demo.num_frames)
            return depth, f"depth/ chunks: {len(chunks)} chunks aligned (App. A.1)", "chunks"
        raise DemoError(
            f"{demo.path}: no depth (depth/ or depth.npz): needed to lift tracks; or name a "
            "depth estimator (--depth depth-anything, pip install 'dexman[estimators]')"
        )
    est = estimators.create("depth", cfg.depth, cfg.depth_model, cfg.device)
    out = est(frames)
    if out.values.shape != (demo.num_frames, demo.height, demo.width):
        raise DemoError(
            f"{demo.path}: the depth estimator {cfg.depth} gave shape {out.values.shape}"
        )
    return np.asarray(out.values, np.float64), out.source, out.kind


def _pair_depth(gray, sensor, cfg):
    """The recording's depth re-paired with the colour frames by the stream lag
    (``cfg.depth_lag``, else :func:`depth_lag`): ``(depth (T, H, W) with each colour frame's
    partner, zeros where it has none; the colour frames to keep (their indices) or None when
    every frame has its partner; a note or "")``."""
    if sensor is None:
        return sensor, None, ""
    n = len(sensor)
    lag = cfg.depth_lag
    if lag is None:
        lag, scores = depth_lag(gray, sensor)
    else:
        scores = {}
    if lag == 0:
        return sensor, None, ""
    if abs(lag) >= n - 1:
        raise DemoError(f"depth_lag: {lag} frames leaves no colour frame with its depth ({n})")
    paired = np.zeros_like(sensor)
    keep = np.arange(max(0, -lag), n - max(0, lag))
    paired[keep] = sensor[keep + lag]
    how = (
        f"edges fit {scores[lag]:.2f} against {scores[0]:.2f} unshifted" if scores
        else "as configured"
    )  # fmt: skip
    plural = "s" if abs(lag) > 1 else ""
    note = (
        f"the depth stream runs {abs(lag)} frame{plural} {'behind' if lag > 0 else 'ahead of'} "
        f"the colour ({how}): re-paired, colour frames {keep[0]}–{keep[-1]} of {n} kept"
    )
    return paired, keep, note


def _place_hands(hands, valid, depth, K, prov, notes):
    """An RGB hand estimator's hands sized and placed on the metric ``depth``
    (:func:`place_hands_on_depth`): ``(hands, per-frame corrections (T, 2))``, the provenance
    and the notes told."""
    hands, shift, sizes = place_hands_on_depth(hands, valid, depth, K)
    moved = np.isfinite(shift)
    if moved.any():
        lo, hi = HAND_SCALES
        sized = ", ".join(
            (f"the {side} ×{sizes[h]:.3f}" if lo <= sizes[h] <= hi
             else f"the {side} not sized (its depth says ×{sizes[h]:.2f}, outside {lo}–{hi})"
             if np.isfinite(sizes[h]) else f"the {side} not sized (too few detections)")
            for h, side in enumerate(("left", "right")) if moved[:, h].any()
        )  # fmt: skip
        corr = np.abs(shift[moved]) * 100
        prov["hands"] += (
            f", sized and placed on the depth: hands {sized} MediaPipe's; per-frame "
            f"correction after it median {np.median(corr):.1f} cm, 90th percentile "
            f"{np.percentile(corr, 90):.1f} cm (track: hand_correction)"
        )
        notes.append(
            f"hands: sized and placed on the depth in {moved.sum()} of {valid.sum()} "
            f"detections ({sized}; median correction {np.median(corr):.1f} cm)"
        )
    return hands, shift


MAX_REACH = 1.2
"""Farthest a person's pelvis can be from the object they handle, metres (an arm's reach and
a lean); a body detection farther away is a false one."""


def _reconstruct(demo, gray, depth, masks, hand_masks, cfg, hands, hand_valid, plane):
    """The object's mesh and poses from the depth, for a demo without a mesh, on the table's
    ``plane`` (None: too little table seen)."""
    if plane is None:
        raise DemoError(
            f"{demo.path}: no object mesh (object.obj), and too little table in the first "
            "frame's depth to reconstruct one on"
        )
    forward = facing(plane.normal, demo)
    try:
        return reconstruct_object(
            gray, depth, masks, hand_masks, demo.K, plane.normal, plane.offset, forward, cfg,
            hands=hands, hand_valid=hand_valid,
        )  # fmt: skip
    except DemoError as exc:
        raise DemoError(f"{demo.path}: no object mesh (object.obj), and {exc}") from exc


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
    prov: dict[str, str] = {}
    if not demo.intrinsics_given:
        notes.append("no intrinsics.json: assumed a 60° horizontal field of view")
    prov["intrinsics"] = (
        "intrinsics.json" if demo.intrinsics_given else "assumed: 60° horizontal field of view"
    )
    t0 = time.perf_counter()
    frames = demo.read_frames()
    gray = np.stack([cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in frames])
    hand_correction = None
    sensor = demo.depth() if cfg.depth in ("auto", "sidecar") else None
    sensor, keep, lag_note = _pair_depth(gray, sensor, cfg)
    if lag_note:
        notes.append(f"depth: {lag_note}")
    timings["read"] = time.perf_counter() - t0
    # Hands.
    t0 = time.perf_counter()
    hands, hand_valid, prov["hands"] = _hands(demo, frames, cfg)
    if prov["hands"] != "hands.npz":
        notes.append(f"hands: {prov['hands']}")
    if not hand_valid.any():
        raise DemoError(f"{demo.path}: no hand found in any frame (hands: {prov['hands']})")
    timings["hands"] = time.perf_counter() - t0
    say(f"hands: {hand_valid.any(axis=1).mean():.0%} of frames")
    # Masks.
    t0 = time.perf_counter()
    hand_masks = demo.masks("hand_masks")
    if hand_masks is not None and len(hand_masks) != demo.num_frames:
        hand_masks = None
    prov["hand_masks"] = "hand_masks/" if hand_masks is not None else "none"
    if prov["hands"] != "hands.npz" and sensor is not None:
        # On the recording's depth now, so that the person's hands are drawn where they are.
        hands, hand_correction = _place_hands(hands, hand_valid, sensor, demo.K, prov, notes)
    person = None
    if cfg.person == "auto" and hand_masks is None and sensor is not None:
        person = PersonMasks(sensor, hands, hand_valid, demo.K)
    masks, prov["masks"] = _masks(demo, frames, cfg, sensor, person)
    if prov["masks"] != "masks/":
        notes.append(f"masks: {prov['masks']}")
    else:
        person = None
    prov["person"] = "none"
    if person is not None:
        # The person is what the object's mask, the fusion and the table leave out.
        hand_masks = person.masks
        prov["person"] = (
            "the hands' keypoints and the depth's foreground joined to the forearms or the "
            "image border, taken out of the object's masks"
        )
        share = person.masks.any(axis=(1, 2)).mean()
        notes.append(f"person: found in {share:.0%} of frames and kept out of the object's masks")
    if keep is not None:  # frames without a depth partner go now that the masks are made
        frames, gray, hands, hand_valid, masks = (
            a[keep] for a in (frames, gray, hands, hand_valid, masks)
        )
        sensor = sensor[keep]
        hand_masks = None if hand_masks is None else hand_masks[keep]
        hand_correction = None if hand_correction is None else hand_correction[keep]
    timings["masks"] = time.perf_counter() - t0
    # Depth.
    t0 = time.perf_counter()
    depth, prov["depth"], kind = _depth(demo, frames, masks, hand_masks, cfg, sensor)
    if lag_note:
        prov["depth"] += f" ({lag_note})"
    relative = kind == "disparity"
    if relative:
        depth, (a, b) = disparity_to_depth(depth, hands, hand_valid, demo.K, hand_masks)
        prov["depth"] += " (relative; metric by the hands, App. A.2)"
        notes.append(f"depth: {prov['depth']}, 1/z = {a:.4g} d + {b:.4g}")
    elif kind != "sensor":
        notes.append(f"depth: {prov['depth']}")
    if prov["hands"] != "hands.npz" and not relative and hand_correction is None:
        hands, hand_correction = _place_hands(hands, hand_valid, depth, demo.K, prov, notes)
    rescale = cfg.rescale_by_hand if cfg.rescale_by_hand is not None else kind == "chunks"
    if rescale and hand_masks is not None:
        scale = hand_depth_scale(hands, hand_valid, depth, hand_masks, demo.K)
        if scale is not None:
            depth = depth * scale
            notes.append(f"depth: rescaled by the hand x{scale:.3f}")
            prov["depth"] += f", rescaled by the hand x{scale:.3f}"
    timings["depth"] = time.perf_counter() - t0
    # Object, on the table found once for the object's frame and the scene's gravity.
    t0 = time.perf_counter()
    plane = table_plane(depth[0], masks[0], hand_masks, demo.K, cfg, notes)
    mesh = demo.mesh()
    poses_sidecar = demo.poses()
    scale = 1.0
    prov["mesh"] = "object.obj" if mesh is not None else "reconstructed from the depth (TSDF)"
    prov["object_poses"] = (
        "poses.npz" if mesh is not None and poses_sidecar is not None
        else f"tracked ({cfg.method}: point tracks, RANSAC Kabsch, ICP)"
    )  # fmt: skip
    if mesh is None:
        rec = _reconstruct(demo, gray, depth, masks, hand_masks, cfg, hands, hand_valid, plane)
        vertices, faces, T_cam_obj, conf = rec.vertices, rec.faces, rec.T_cam_obj, rec.confidence
        notes.extend(rec.notes)
    elif poses_sidecar is not None:
        vertices, faces = mesh
        T_cam_obj = poses_sidecar
        model = geom.sample_surface(vertices, faces, cfg.model_points, cfg.seed)
        conf = np.ones(len(T_cam_obj))
        notes.append("object poses: sidecar")
    else:
        vertices, faces = mesh
        first = next(
            (i for i in range(len(masks)) if masks[i].sum() >= cfg.min_object_pixels), None
        )
        if first is None:
            raise DemoError(f"{demo.path}: the object is never visible in its masks")
        obs0 = geom.unproject_depth(depth[first], demo.K, masks[first])
        up, forward = (None, None) if plane is None else (plane.normal, facing(plane.normal, demo))
        T0, scale, model = initial_pose(
            obs0, vertices, faces, cfg, up, forward, masks[first], demo.K
        )
        poses, conf = track_poses(
            gray[first:], depth[first:], masks[first:], demo.K, T0, model, cfg,
            hands=hands[first:], hand_valid=hand_valid[first:],
        )  # fmt: skip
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
    if plane is None:
        raise DemoError(
            f"{demo.path}: fewer than 50 table points in the first frame: cannot find gravity"
        )
    body = demo.body()
    hips = pelvis = None
    centre = (T_cam_obj[0] @ np.r_[vertices.mean(axis=0) * scale, 1.0])[:3]
    prov["body"] = "none"
    if body is not None:
        hips, pelvis = np.nanmedian(body[0], axis=0), np.nanmedian(body[1], axis=0)
        prov["body"] = "body.npz"
    else:
        found = detect_body(frames, demo.K)
        if found is not None:
            far = float(np.linalg.norm(found[1] - centre))
            if far <= MAX_REACH:
                hips, pelvis = found
                notes.append("hips and pelvis: MediaPipe Pose")
                prov["body"] = "mediapipe pose"
            else:
                notes.append(
                    f"hips and pelvis: MediaPipe Pose found a person {far:.2f} m from the "
                    f"object, beyond reach ({MAX_REACH} m); ignored"
                )
    r = robot if isinstance(robot, robot_mod.Robot) else robot_mod.load(robot)
    T_sim_cam, table_height = align_scene(plane, hips, pelvis, centre, cfg, notes, r.pelvis())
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
        prov,
        None if keep is None or keep[0] == 0 else keep / demo.fps,
        hand_correction,
    )
