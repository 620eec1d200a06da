"""Procedural demonstrations with ground truth: one or two hands reach an object on a table,
grasp it (fingertips on its surface), lift, move and turn it, put it down and let go, seen by
a static third-person camera from above.

``generate(spec, out_dir, seed)`` writes a demo folder that :func:`dexman.sources.load_demo`
reads: ``frames/`` (RGB PNGs), ``depth/`` (16-bit PNGs, millimetres; or overlapping chunks in
``depth/chunk_KKK/`` with ``depth/chunks.json``), ``masks/`` (object), ``hand_masks/``,
``intrinsics.json``, ``object.obj``, ``hands.npz`` (camera-frame keypoints with estimator-like
noise), ``body.npz`` (hips and pelvis) and, with ``pose_sidecar``, ``poses.npz``. The truth is
``truth.npz``, the spec ``spec.json`` and the task in words ``task.txt``. With ``video``, the
RGB frames are ``video.mp4`` instead.

Long motion-capture takes (mocap ``.npz`` files) are :func:`generate_mocap`'s (``.mocap``).

Frames: the generator works in the simulator frame (z up, the person where the robot stands,
facing +x; see :mod:`dexman.sim`) and renders through ``T_sim_cam``; every sidecar is in the
camera frame (OpenCV: x right, y down, z forward), as an estimator's output would be.
Images are rendered with the geometry core's rasteriser; surfaces carry a procedural texture
fixed to them, so that point trackers have something to follow.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dexman import _rotations as rotations
from dexman import geom
from dexman.errors import InvalidInputError
from dexman.sources.synthetic.hand import OPEN_LIFT, grasp, hand_mesh, hand_template
from dexman.sources.synthetic.mocap import MocapSpec, generate_mocap
from dexman.sources.synthetic.sensor import write_depth

__all__ = ["HUMAN_PELVIS", "SIDECARS", "SynthSpec", "generate", "hand_template"]
__all__ += ["MocapSpec", "generate_mocap"]

SIDECARS = ("masks", "hand_masks", "object.obj", "hands.npz", "body.npz")
"""The optional sidecars :func:`generate` writes by default; ``"box.json"`` may be asked for."""

HUMAN_PELVIS = np.array([0.0, 0.0, 0.793])
"""Where the synthetic person's pelvis is in the simulator frame: the robot's pelvis."""
_HIP = np.array([0.0, 0.09, 0.0])
"""Half the hip width, along +y (the person's left), metres."""


@dataclass
class SynthSpec:
    """What to generate. Lengths in metres, angles in radians, times in frames."""

    object: str = "box"
    """``"box"``, ``"cylinder"`` or the path of a mesh file trimesh reads."""
    size: tuple[float, float, float] = (0.06, 0.06, 0.06)
    """Box extents, or (diameter, diameter, height) of a cylinder; a mesh is scaled to fit."""
    hands: int = 1
    """1 (the right hand) or 2 (both hands, one at each end of the object)."""
    object_xy: tuple[float, float] = (0.33, -0.15)
    """Start position on the table, simulator frame (the robot's workspace)."""
    table_height: float = 0.75
    frames: int = 90
    fps: float = 30.0
    lift: float = 0.10
    move: tuple[float, float] = (0.03, 0.03)
    turn: float = 0.3
    """Rotation about the vertical while lifted."""
    image_size: tuple[int, int] = (240, 320)
    """(height, width) pixels."""
    fov: float = 0.85
    """Horizontal field of view."""
    camera_position: tuple[float, float, float] = (0.72, -0.62, 1.16)
    camera_target: tuple[float, float, float] = (0.31, -0.10, 0.80)
    hand_jitter: float = 0.004
    """Standard deviation of the noise on every sidecar hand keypoint."""
    hand_drift: float = 0.0
    """Standard deviation (m) of an error that moves each whole sidecar hand, as a monocular
    estimator's is: along the camera's viewing axis ``hand_drift``, across it a third of that,
    varying smoothly over about ``hand_drift_frames``. 0 for none."""
    hand_drift_frames: float = 15.0
    hand_depth_bias: float = 0.0
    """A constant error (m) of every sidecar hand along the camera's viewing axis, positive away
    from the camera: a monocular estimator that fixes a hand's depth from its apparent size
    places it consistently too far or too near, whereas the object's depth comes from another
    source (§3.2), so hand and object disagree by a steady offset. 0 for none."""
    hand_grip_error: float = 0.0
    """Fraction (0 to 1) of the grip that the sidecar hands miss: while a hand grasps, its
    fingers are put this fraction of the way back from the closed grasp to the open hand, the
    wrist and palm unchanged, as a monocular estimator regresses the fingers that the object
    hides towards an open mean pose. The rendered hand grasps fully. 0 for none."""
    depth_noise: float = 0.001
    """Standard deviation (m) of the depth noise at any range."""
    depth_noise_range: float = 0.0
    """Depth noise that grows with range, as a structured-light or time-of-flight sensor's
    does: the standard deviation is ``depth_noise + depth_noise_range · z²`` (z in metres)."""
    depth_holes: float = 0.0
    """Fraction (0 to 1) of the pixels that lose their depth (0 in the maps) in blobs, as on
    dark, shiny or grazing surfaces; with any holes, pixels at depth edges (a jump of over
    2 cm to a neighbour) lose theirs too, as a real sensor's do. 0 for none."""
    frame_format: str = "png"
    """``"png"`` or ``"jpeg"`` (quality 90, as cameras save them) for ``frames/``."""
    sidecars: tuple[str, ...] = SIDECARS
    """Which optional files to write, of :data:`SIDECARS`; ``"box.json"`` writes the object's
    first-frame box (its mask's bounds grown by 4 px) instead of ``masks/``. The truth, the
    spec, the task text, ``intrinsics.json`` and the depth are always written."""
    depth_chunks: tuple[int, int] | None = None
    """``(length, overlap)``: write depth as overlapping chunks, each with its own affine error."""
    chunk_scale_std: float = 0.05
    chunk_offset_std: float = 0.02
    pose_sidecar: bool = False
    pose_jitter: tuple[float, float] = (0.01, 0.005)
    """(rotation rad, translation m) noise of the ``poses.npz`` sidecar."""
    masks: bool = True
    """Write object masks for every frame (else only the first)."""
    occluder: bool = True
    """Render the hands (they hide parts of the object)."""
    video: bool = False
    """Write the RGB frames as ``video.mp4`` (lossy, small) instead of ``frames/`` PNGs."""
    dense_truth: bool = True
    """Keep the true depth and masks of every frame in ``truth.npz`` (large)."""
    name: str = "synthetic"
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.size = tuple(float(s) for s in self.size)
        if len(self.size) != 3 or not all(0.005 < s < 1.0 for s in self.size):
            raise InvalidInputError(f"size: three extents in (0.005, 1) m, got {self.size}")
        if self.hands not in (1, 2):
            raise InvalidInputError(f"hands: 1 or 2, got {self.hands!r}")
        if not (isinstance(self.frames, int) and 20 <= self.frames <= 100_000):
            raise InvalidInputError(f"frames: an integer >= 20, got {self.frames!r}")
        if not self.fps > 0:
            raise InvalidInputError(f"fps: must be positive, got {self.fps}")
        h, w = self.image_size
        if not (16 <= h <= 4096 and 16 <= w <= 4096):
            raise InvalidInputError(f"image_size: (height, width) in [16, 4096], got {h, w}")
        if not (self.hand_drift >= 0 and self.hand_drift_frames > 0):
            raise InvalidInputError(
                f"hand_drift >= 0 and hand_drift_frames > 0, got "
                f"{self.hand_drift}, {self.hand_drift_frames}"
            )
        if not (math.isfinite(self.hand_depth_bias) and abs(self.hand_depth_bias) < 0.5):
            raise InvalidInputError(f"hand_depth_bias: within ±0.5 m, got {self.hand_depth_bias}")
        if not 0.0 <= self.hand_grip_error <= 1.0:
            raise InvalidInputError(f"hand_grip_error: within [0, 1], got {self.hand_grip_error}")
        if self.frame_format not in ("png", "jpeg"):
            raise InvalidInputError(f"frame_format: png or jpeg, got {self.frame_format!r}")
        if not (0.0 <= self.depth_holes < 1.0 and self.depth_noise_range >= 0):
            raise InvalidInputError(
                f"depth_holes in [0, 1) and depth_noise_range >= 0, got "
                f"{self.depth_holes}, {self.depth_noise_range}"
            )
        self.sidecars = tuple(self.sidecars)
        unknown = set(self.sidecars) - set(SIDECARS) - {"box.json"}
        if unknown:
            raise InvalidInputError(
                f"sidecars: of {(*SIDECARS, 'box.json')}, got {sorted(unknown)}"
            )
        if self.depth_chunks is not None:
            length, overlap = self.depth_chunks
            if not 0 < overlap < length:
                raise InvalidInputError(
                    f"depth_chunks: 0 < overlap < length, got {self.depth_chunks}"
                )

    @classmethod
    def from_json(cls, path: str | os.PathLike) -> SynthSpec:
        try:
            data = json.loads(Path(path).read_text())
        except (OSError, ValueError) as exc:
            raise InvalidInputError(f"{path}: not a readable JSON spec ({exc})") from exc
        if not isinstance(data, dict):
            raise InvalidInputError(f"{path}: a JSON object of spec fields, got {type(data)}")
        data.pop("seed", None)  # the seed a demo was written with (``spec.json``), not a field
        obj = data.get("object")
        if isinstance(obj, str) and obj not in ("box", "cylinder"):
            data["object"] = str(Path(path).parent / obj)  # a relative path: beside the spec
        for k in (
            "size",
            "object_xy",
            "move",
            "image_size",
            "camera_position",
            "camera_target",
            "pose_jitter",
            "depth_chunks",
            "sidecars",
        ):
            if isinstance(data.get(k), list):
                data[k] = tuple(data[k])
        try:
            return cls(**data)
        except TypeError as exc:
            raise InvalidInputError(f"{path}: {exc}") from exc


# ------------------------------------------------------------------------------ geometry


def _object_mesh(spec: SynthSpec):
    import trimesh

    sx, sy, sz = spec.size
    if spec.object == "box":
        mesh = trimesh.creation.box(extents=spec.size)
    elif spec.object == "cylinder":
        mesh = trimesh.creation.cylinder(radius=sx / 2, height=sz, sections=24)
        mesh.apply_scale([1.0, sy / sx, 1.0])
    else:
        try:
            mesh = trimesh.load(spec.object, force="mesh")
        except Exception as exc:
            raise InvalidInputError(f"object: cannot read mesh {spec.object!r}: {exc}") from exc
        mesh.apply_translation(-mesh.bounds.mean(axis=0))
        mesh.apply_scale(np.min(np.array(spec.size) / np.ptp(mesh.bounds, axis=0)))
    return np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int64)


def _look_at(eye, target) -> np.ndarray:
    """``T_sim_cam`` of an OpenCV camera at ``eye`` looking at ``target`` (z up)."""
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = eye
    return T


def _smooth(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3 - 2 * u)


def _rotz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _texture(points: np.ndarray, phases: np.ndarray, scale: float) -> np.ndarray:
    """A smooth random texture ``(N,)`` in [0, 1] of 3-D points: a sum of plane waves."""
    w = phases[:, :3] * scale
    s = np.sin(points @ w.T + phases[:, 3]).mean(axis=1)
    return 0.5 + 0.9 * s


# ------------------------------------------------------------------------------ the demo


def _trajectory(spec: SynthSpec, T0: np.ndarray):
    """Object poses ``(T, 4, 4)`` (sim frame) and per frame the hand phase: 0 approach →
    1 grasped → back to 0 after release, and a 0..1 closing amount."""
    n = spec.frames
    t = np.arange(n) / (n - 1)
    k = np.array([0.0, 0.22, 0.30, 0.48, 0.68, 0.82, 0.90, 1.0])
    # approach | close | lift | move+turn | lower | open | retreat
    lift = _smooth((t - k[2]) / (k[3] - k[2])) - _smooth((t - k[4]) / (k[5] - k[4]))
    move = _smooth((t - k[3]) / (k[4] - k[3]))
    poses = np.repeat(T0[None], n, axis=0)
    poses[:, 2, 3] += spec.lift * lift
    poses[:, 0, 3] += spec.move[0] * move
    poses[:, 1, 3] += spec.move[1] * move
    for i in range(n):
        poses[i, :3, :3] = _rotz(spec.turn * move[i]) @ T0[:3, :3]
    approach = _smooth(t / k[1]) * (1 - _smooth((t - k[6]) / (k[7] - k[6])))
    close = _smooth((t - k[1]) / (k[2] - k[1])) * (1 - _smooth((t - k[5]) / (k[6] - k[5])))
    return poses, approach, close


def task_text(spec: SynthSpec) -> str:
    """What the demo shows, in words (the dataset's task string)."""
    hands = "both hands" if spec.hands == 2 else "the right hand"
    verb = "lift" if spec.lift > 0 else "grasp"
    obj = spec.object if spec.object in ("box", "cylinder") else "object"
    return f"{verb} the {obj} with {hands}"


def generate(spec: SynthSpec, out_dir: str | os.PathLike, seed: int = 0) -> Path:
    """Writes one synthetic demo into ``out_dir`` (created; existing files are replaced) and
    returns its path. The same ``spec`` and ``seed`` give the same files."""
    import cv2

    rng = np.random.default_rng(seed)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    vertices, faces = _object_mesh(spec)
    T0 = np.eye(4)
    T0[:3, 3] = [*spec.object_xy, spec.table_height - vertices[:, 2].min()]
    poses, approach, close = _trajectory(spec, T0)
    sides = ["right"] if spec.hands == 1 else ["left", "right"]
    ext = vertices.max(axis=0)
    grasps = {}
    for side in sides:
        yc = 0.0 if spec.hands == 1 else (1 if side == "left" else -1) * 0.55 * ext[1]
        grasps[side] = grasp(vertices, faces, side, yc)
    n = spec.frames
    hands_sim = np.full((n, 2, 21, 3), np.nan)
    seen_sim = np.full((n, 2, 21, 3), np.nan)  # the estimator's hands, before its noise
    lift_off = np.array([-0.05, 0.0, 0.14])
    for i in range(n):
        for side in sides:
            opened, closed = grasps[side]
            kp_obj = opened + close[i] * (closed - opened)
            # The open shape on the closed grasp's wrist: opening the fingers moves no palm point.
            missed = spec.hand_grip_error * close[i] * (opened - OPEN_LIFT - closed)
            h = ("left", "right").index(side)
            for arr, k in ((hands_sim, kp_obj), (seen_sim, kp_obj + missed)):
                kp = k @ poses[i, :3, :3].T + poses[i, :3, 3]
                arr[i, h] = kp + (1 - approach[i]) * lift_off
    # Camera.
    H, W = spec.image_size
    f = W / 2 / math.tan(spec.fov / 2)
    K = np.array([[f, 0, W / 2 - 0.5], [0, f, H / 2 - 0.5], [0, 0, 1.0]])
    T_sim_cam = _look_at(spec.camera_position, spec.camera_target)
    T_cam_sim = np.linalg.inv(T_sim_cam)
    T_cam_obj = T_cam_sim @ poses
    hands_cam = hands_sim @ T_cam_sim[:3, :3].T + T_cam_sim[:3, 3]
    # Table: a box whose top is the table plane.
    import trimesh

    table = trimesh.creation.box(extents=(1.2, 1.6, 0.04))
    T_table = np.eye(4)
    T_table[:3, 3] = [0.45, 0.0, spec.table_height - 0.02]
    tv, tf = np.asarray(table.vertices), np.asarray(table.faces, np.int64)
    rendering = geom.rasterize(tv, tf, T_cam_sim @ T_table, K, H, W)
    d_table, m_table = rendering.depth, rendering.mask
    rendering = geom.rasterize(vertices, faces, T_cam_obj, K, H, W)
    d_obj, m_obj = rendering.depth, rendering.mask
    phases_obj = np.c_[rng.normal(size=(6, 3)), rng.uniform(0, 2 * np.pi, 6)]
    phases_tab = np.c_[rng.normal(size=(6, 3)), rng.uniform(0, 2 * np.pi, 6)]
    colour = rng.uniform(0.3, 1.0, 3)
    v, u = np.mgrid[0:H, 0:W]
    rays = np.stack([(u - K[0, 2]) / f, (v - K[1, 2]) / f, np.ones_like(u, float)], -1)
    want = set(spec.sidecars)
    subs = ["depth"] + [m for m in ("masks", "hand_masks") if m in want]
    for sub in subs if spec.video else ["frames", *subs]:
        (out / sub).mkdir(exist_ok=True)
    video = None
    truth_masks = np.zeros((n, H, W), bool)
    depth_true = np.zeros((n, H, W))
    for i in range(n):
        big = 1e9
        dt = np.where(m_table, d_table, big)
        do = np.where(m_obj[i], d_obj[i], big)
        dh = np.full((H, W), big)
        if spec.occluder:
            for s in range(2):
                if not np.isnan(hands_cam[i, s]).any():
                    hv, hf = hand_mesh(hands_cam[i, s])
                    rendering = geom.rasterize(hv, hf, np.eye(4), K, H, W)
                    d, m = rendering.depth, rendering.mask
                    dh = np.minimum(dh, np.where(m, d, big))
        depth = np.minimum(np.minimum(dt, do), dh)
        which = np.argmin(np.stack([dt, do, dh]), axis=0)
        which[depth >= big] = 3
        depth[depth >= big] = 0.0
        img = np.full((H, W, 3), 0.15)
        pts = rays * depth[..., None]
        sel = which == 0
        p_sim = pts[sel] @ T_sim_cam[:3, :3].T + T_sim_cam[:3, 3]
        img[sel] = (0.55 + 0.35 * _texture(p_sim, phases_tab, 25.0))[:, None] * [0.8, 0.62, 0.45]
        sel = which == 1
        Ti = np.linalg.inv(T_cam_obj[i])
        p_obj = pts[sel] @ Ti[:3, :3].T + Ti[:3, 3]
        img[sel] = _texture(p_obj, phases_obj, 90.0)[:, None] * colour
        sel = which == 2
        img[sel] = [0.85, 0.65, 0.55]
        img = np.clip(img + rng.normal(0, 0.01, img.shape), 0, 1)
        mask = which == 1
        truth_masks[i] = mask
        depth_true[i] = depth
        bgr = (img[..., ::-1] * 255).astype(np.uint8)
        if spec.video:
            if video is None:
                fourcc = cv2.VideoWriter_fourcc(*"mp4v")
                video = cv2.VideoWriter(str(out / "video.mp4"), fourcc, spec.fps, (W, H))
            video.write(bgr)
        elif spec.frame_format == "jpeg":
            cv2.imwrite(str(out / "frames" / f"{i:06d}.jpg"), bgr, [cv2.IMWRITE_JPEG_QUALITY, 90])
        else:
            cv2.imwrite(str(out / "frames" / f"{i:06d}.png"), bgr)
        if "masks" in want and (spec.masks or i == 0):
            cv2.imwrite(str(out / "masks" / f"{i:06d}.png"), mask.astype(np.uint8) * 255)
        if "hand_masks" in want:
            hand = (which == 2).astype(np.uint8) * 255
            cv2.imwrite(str(out / "hand_masks" / f"{i:06d}.png"), hand)
    if "box.json" in want:
        ys, xs = np.nonzero(truth_masks[0])
        if len(xs) == 0:
            raise InvalidInputError("sidecars: box.json, but the object is not seen in frame 0")
        box = [max(int(xs.min()) - 4, 0), max(int(ys.min()) - 4, 0)]
        box += [min(int(xs.max()) + 5, W), min(int(ys.max()) + 5, H)]
        (out / "box.json").write_text(json.dumps({"box": box}))
    if video is not None:
        video.release()
    write_depth(out, spec, depth_true, rng)
    (out / "task.txt").write_text(task_text(spec) + "\n")
    # Sidecars in the camera frame.
    seen_cam = seen_sim @ T_cam_sim[:3, :3].T + T_cam_sim[:3, 3]
    noisy = seen_cam + rng.normal(0, spec.hand_jitter, hands_cam.shape)
    if spec.hand_drift > 0:
        noisy += _drift(rng, n, spec.hand_drift, spec.hand_drift_frames)[:, :, None]
    noisy[..., 2] += spec.hand_depth_bias  # camera z is the viewing axis
    valid = ~np.isnan(hands_cam).any(axis=-1).any(axis=-1)
    if "hands.npz" in want:
        np.savez(out / "hands.npz", keypoints=np.nan_to_num(noisy), valid=valid)
    hips_sim = np.array([HUMAN_PELVIS + _HIP, HUMAN_PELVIS - _HIP])
    hips_cam = hips_sim @ T_cam_sim[:3, :3].T + T_cam_sim[:3, 3]
    pelvis_cam = HUMAN_PELVIS @ T_cam_sim[:3, :3].T + T_cam_sim[:3, 3]
    if "body.npz" in want:
        np.savez(
            out / "body.npz",
            hips=np.repeat(hips_cam[None], n, 0),
            pelvis=np.repeat(pelvis_cam[None], n, 0),
        )
    if spec.pose_sidecar:
        rot, trans = spec.pose_jitter
        P = T_cam_obj.copy()
        for i in range(n):
            w = rng.normal(0, rot / math.sqrt(3), 3)
            P[i, :3, :3] = rotations.exp(w) @ P[i, :3, :3]
            P[i, :3, 3] += rng.normal(0, trans / math.sqrt(3), 3)
        np.savez(out / "poses.npz", poses=P)
    (out / "intrinsics.json").write_text(
        json.dumps({"K": K.tolist(), "height": H, "width": W, "fps": spec.fps})
    )
    if "object.obj" in want:
        _write_obj(out / "object.obj", vertices, faces)
    np.savez(
        out / "truth.npz",
        hands_sim=hands_sim,
        hands_cam=hands_cam,
        T_cam_obj=T_cam_obj,
        T_sim_obj=poses,
        T_sim_cam=T_sim_cam,
        K=K,
        vertices=vertices,
        faces=faces,
        table_height=spec.table_height,
        hips_sim=hips_sim,
        pelvis_sim=HUMAN_PELVIS,
        **(
            dict(masks=np.packbits(truth_masks, axis=-1), depth=depth_true.astype(np.float32))
            if spec.dense_truth
            else {}
        ),
    )
    spec_dict = asdict(spec)
    spec_dict["seed"] = seed
    (out / "spec.json").write_text(json.dumps(spec_dict, indent=1))
    return out


def _drift(rng, n: int, sigma: float, frames: float) -> np.ndarray:
    """``(n, 2, 3)`` camera-frame offsets per hand: white noise smoothed by a Gaussian of
    ``frames / 2`` frames and scaled back to std ``(σ/3, σ/3, σ)``."""
    s = frames / 2
    r = math.ceil(3 * s)
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / s) ** 2)
    k /= np.sqrt((k * k).sum())  # unit-variance output from unit-variance input
    w = rng.normal(size=(n + 2 * r, 2, 3))
    d = np.stack(
        [np.convolve(w[:, h, a], k, mode="valid") for h in range(2) for a in range(3)], -1
    ).reshape(n, 2, 3)
    return d * (sigma * np.array([1 / 3, 1 / 3, 1.0]))


def _write_obj(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")
