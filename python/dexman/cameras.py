"""Camera views of skill episodes: the simulated robot, object and table drawn by the geometry
core's rasteriser, shaded so that a visuomotor policy can tell them apart, and encoded to mp4.

Two cameras per episode (:func:`episode_cameras`):

* ``third_person``: the demo's own camera (``T_world_cam`` and its intrinsics, scaled to the
  image size), so the view matches the human video;
* ``head``: egocentric, on the robot's head (the ``torso_link`` body, or the first body),
  looking forward and down at the workspace.

Frames are ``(H, W, 3)`` uint8 RGB. Camera frames follow OpenCV (x right, y down, z forward).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dexman import geom
from dexman.errors import InvalidInputError

__all__ = [
    "CAMERAS",
    "Camera",
    "Scene",
    "draw",
    "encode_mp4",
    "episode_cameras",
    "head_camera",
    "read_mp4",
    "render",
]

CAMERAS = ("third_person", "head")
"""The views :func:`episode_cameras` gives."""

ROBOT_RGB = np.array([0.72, 0.74, 0.78])
HAND_RGB = np.array([0.45, 0.62, 0.85])
TABLE_RGB = np.array([0.55, 0.42, 0.30])
OBJECT_RGB = np.array([0.95, 0.55, 0.15])
BACKGROUND_RGB = np.array([0.97, 0.97, 0.97])
HEAD_OFFSET = np.array([0.09, 0.0, 0.44])
"""The head camera in the ``torso_link`` frame, metres: at the front of the head."""
HEAD_PITCH = np.radians(55.0)
"""How far below the horizon the head camera looks."""
HEAD_FOV = np.radians(87.0)
"""The head camera's horizontal field of view (a RealSense D435's colour camera)."""


@dataclass
class Camera:
    """A pinhole camera: ``K (3, 3)`` pixels, ``T_world_cam (4, 4)``, ``height`` × ``width``."""

    K: np.ndarray
    T_world_cam: np.ndarray
    height: int
    width: int


def _look(eye: np.ndarray, forward: np.ndarray, up_hint=(0.0, 0.0, 1.0)) -> np.ndarray:
    z = forward / np.linalg.norm(forward)
    x = np.cross(z, up_hint)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


def head_camera(robot, base: np.ndarray | None, height: int, width: int) -> Camera:
    """The egocentric camera of ``robot`` placed at ``base (4, 4)`` (robot-to-world; None:
    identity). The robot faces +x of its frame; the torso does not move with the arms."""
    names = robot.body_names
    body = names.index("torso_link") if "torso_link" in names else 0
    T_torso = robot.fk(robot.neutral())[body]
    B = np.eye(4) if base is None else np.asarray(base, float)
    eye = (B @ T_torso @ np.append(HEAD_OFFSET, 1.0))[:3]
    fwd = B[:3, :3] @ T_torso[:3, :3] @ np.array([np.cos(HEAD_PITCH), 0, -np.sin(HEAD_PITCH)])
    f = 0.5 * width / np.tan(0.5 * HEAD_FOV)
    K = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])
    return Camera(K, _look(eye, fwd), height, width)


def episode_cameras(meta: dict, robot, height: int, width: int) -> dict[str, Camera]:
    """The cameras of an episode from its metadata (``camera``: the demo's ``K``,
    ``T_world_cam``, ``height``, ``width``; ``robot_base``), at ``height`` × ``width``.

    The demo camera's intrinsics are scaled to the new size (per axis: a different aspect
    ratio stretches the view rather than cropping it). Without a demo camera (a mocap demo)
    the third-person view looks at the workspace from the front and side."""
    base = meta.get("robot_base")
    base = None if base is None else np.asarray(base, float)
    cam = meta.get("camera")
    if cam:
        K0 = np.array(cam["K"], float)
        sx, sy = width / cam["width"], height / cam["height"]
        K = np.diag([sx, sy, 1.0]) @ K0
        # Pixel centres: (c + 0.5) * s - 0.5 keeps the principal point on the same ray.
        K[:2, 2] = (K0[:2, 2] + 0.5) * [sx, sy] - 0.5
        third = Camera(K, np.array(cam["T_world_cam"], float), height, width)
    else:
        from dexman.render import default_camera

        target = (base[:3, 3] if base is not None else np.zeros(3)) + np.array([0.35, 0, 0.8])
        K, T = default_camera(target, height, width)
        third = Camera(K, T, height, width)
    return {"third_person": third, "head": head_camera(robot, base, height, width)}


class Scene:
    """What the cameras see of an episode: the robot's primitives (posed by its joints), the
    object mesh (posed per frame) and the table box (static)."""

    def __init__(self, robot, vertices, faces, table: dict | None, base=None) -> None:
        import trimesh

        from dexman.render import RobotMesh

        self.robot_mesh = rm = RobotMesh(robot)
        hand_bodies = [k for k, n in enumerate(robot.body_names) if n.startswith(("lh_", "rh_"))]
        on_hand = np.isin(rm.body[rm.faces[:, 0]], hand_bodies)
        # Hands and arms as two meshes over the same vertices, so each gets its colour.
        self.robot_parts = [(rm.faces[~on_hand], ROBOT_RGB), (rm.faces[on_hand], HAND_RGB)]
        self.object = (np.asarray(vertices, float), np.asarray(faces, np.int64))
        self.base = None if base is None else np.asarray(base, float)
        self.table = None
        if table:
            box = trimesh.creation.box(extents=[*table["size"], table["thickness"]])
            T = np.eye(4)
            T[:3, 3] = [*table["center"], table["height"] - table["thickness"] / 2]
            self.table = (np.asarray(box.vertices), np.asarray(box.faces), T)


def draw(scene: Scene, cam: Camera, q: np.ndarray, object_poses: np.ndarray) -> np.ndarray:
    """One ``(H, W, 3)`` uint8 RGB frame: the robot at joints ``q (dof,)`` (arms grey, hands
    blue), the object at each pose of ``object_poses (O, 4, 4)`` (orange) and the table
    (brown), Lambert-shaded from the camera, on a light background."""
    from dexman.render import shade

    H, W, K = cam.height, cam.width, cam.K
    T_cam_world = np.linalg.inv(cam.T_world_cam)
    depth = np.zeros((H, W))
    color = np.tile(BACKGROUND_RGB, (H, W, 1))
    rv = scene.robot_mesh.vertices(q, scene.base)
    layers = [(rv, faces, np.eye(4), rgb) for faces, rgb in scene.robot_parts if len(faces)]
    v, f = scene.object
    layers += [(v, f, T, OBJECT_RGB) for T in object_poses]
    if scene.table is not None:
        tv, tf, Tt = scene.table
        layers.append((tv, tf, Tt, TABLE_RGB))
    for verts, faces, T, rgb in layers:
        r = geom.rasterize(verts, faces, T_cam_world @ T, K, H, W)
        closer = r.mask & ((depth == 0) | (r.depth < depth))
        depth[closer] = r.depth[closer]
        color[closer] = rgb
    lam = shade(np.where(depth > 0, depth, 1.0), K)[..., None]
    img = np.where(depth[..., None] > 0, color * lam, color)
    return (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)


def render(scene: Scene, cam: Camera, q: np.ndarray, object_poses: np.ndarray) -> np.ndarray:
    """An episode's view: :func:`draw` at every frame of ``q (L, dof)`` and ``object_poses
    (L, O, 4, 4)`` → ``(L, H, W, 3)`` uint8 RGB."""
    return np.stack([draw(scene, cam, q[t], object_poses[t]) for t in range(len(q))])


def encode_mp4(frames: np.ndarray, path: str | os.PathLike, fps: float, crf: int = 23) -> dict:
    """Encodes ``frames (N, H, W, 3)`` uint8 RGB to an H.264 (yuv420p) mp4 at ``fps`` with
    PyAV; returns the stream's ``video.*`` info as LeRobot records it."""
    import fractions

    import av

    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise InvalidInputError(f"frames: expected (N, H, W, 3) uint8, got {frames.shape}")
    H, W = frames.shape[1:3]
    if H % 2 or W % 2:
        raise InvalidInputError(f"frames: yuv420p needs an even height and width, got {H}×{W}")
    rate = fractions.Fraction(fps).limit_denominator(1001)
    with av.open(str(path), "w", format="mp4") as out:
        stream = out.add_stream("libx264", rate=rate)
        stream.width, stream.height, stream.pix_fmt = W, H, "yuv420p"
        stream.options = {"crf": str(crf), "g": "2", "preset": "veryfast"}
        for img in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)
    return {
        "video.height": H,
        "video.width": W,
        "video.codec": "h264",
        "video.pix_fmt": "yuv420p",
        "video.is_depth_map": False,
        "video.fps": float(fps),
        "video.channels": 3,
        "has_audio": False,
    }


def read_mp4(path: str | os.PathLike) -> np.ndarray:
    """Every frame of an mp4 as ``(N, H, W, 3)`` uint8 RGB (PyAV)."""
    import av

    try:
        with av.open(str(Path(path))) as f:
            return np.stack([fr.to_ndarray(format="rgb24") for fr in f.decode(video=0)])
    except (OSError, av.FFmpegError) as exc:
        raise InvalidInputError(f"{path}: not a readable video ({exc})") from exc
