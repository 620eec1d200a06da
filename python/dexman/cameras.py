"""The renderer: camera views of skill episodes, the simulated robot, object and table drawn by
the geometry core's rasteriser, shaded so that a visuomotor policy can tell them apart (the
dataset's camera features and ``dexman render`` both draw with :func:`draw`).

Two cameras per episode (:func:`episode_cameras`):

* ``third_person``: the demo's own camera (``T_world_cam`` and its intrinsics, scaled to the
  image size), so the view matches the human video;
* ``head``: egocentric, on the robot's head (the ``torso_link`` body, or the first body),
  looking forward and down at the workspace.

Frames are ``(H, W, 3)`` uint8 RGB. Camera frames follow OpenCV (x right, y down, z forward).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dexman import geom
from dexman import robot as robot_mod
from dexman.errors import InvalidInputError

__all__ = [
    "CAMERAS",
    "Camera",
    "RobotMesh",
    "Scene",
    "default_camera",
    "draw",
    "episode_cameras",
    "head_camera",
    "render",
    "shade",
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


def _primitive(kind: str, size: np.ndarray):
    import trimesh

    if kind == "sphere":
        return trimesh.creation.icosphere(subdivisions=1, radius=size[0])
    if kind == "capsule":
        return trimesh.creation.capsule(height=2 * size[1], radius=size[0], count=[8, 4])
    if kind == "cylinder":
        return trimesh.creation.cylinder(radius=size[0], height=2 * size[1], sections=10)
    return trimesh.creation.box(extents=2 * size)


class RobotMesh:
    """The robot's primitives as one triangle mesh, posed by forward kinematics."""

    def __init__(self, robot: robot_mod.Robot) -> None:
        verts, faces, body = [], [], []
        n = 0
        for g in robot.geoms():
            m = _primitive(g.kind, g.size)
            v = m.vertices @ g.pose[:3, :3].T + g.pose[:3, 3]
            verts.append(v)
            faces.append(m.faces + n)
            body.append(np.full(len(v), g.body))
            n += len(v)
        if not verts:
            raise InvalidInputError(f"robot {robot.name}: no geometry to draw")
        self.robot = robot
        self.local = np.concatenate(verts)
        self.faces = np.concatenate(faces).astype(np.int64)
        self.body = np.concatenate(body)

    def vertices(self, q: np.ndarray, base: np.ndarray | None = None) -> np.ndarray:
        """``(V, 3)`` world vertices at joints ``q (dof,)``; ``base`` the robot-to-world pose."""
        B = self.robot.fk(q)[self.body]  # (V, 4, 4)
        v = np.einsum("vij,vj->vi", B[:, :3, :3], self.local) + B[:, :3, 3]
        if base is not None:
            v = v @ base[:3, :3].T + base[:3, 3]
        return v


def default_camera(target: np.ndarray, height: int = 360, width: int = 480):
    """``(K (3, 3), T_world_cam (4, 4))``: a camera in front of and above the robot (which
    faces +x), looking at ``target (3,)``; OpenCV axes (x right, y down, z forward)."""
    eye = np.asarray(target) + np.array([0.75, -0.55, 0.45])
    z = np.asarray(target) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    f = 0.5 * width / np.tan(0.5 * np.radians(55))
    K = np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1.0]])
    return K, T


def shade(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """``(H, W)`` Lambert factor in [0.35, 1] from a depth map's normals (head light)."""
    H, W = depth.shape
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    P = np.stack([(u - K[0, 2]) * depth / K[0, 0], (v - K[1, 2]) * depth / K[1, 1], depth], -1)
    n = np.cross(np.gradient(P, axis=1), np.gradient(P, axis=0))
    n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
    view = -P / np.maximum(np.linalg.norm(P, axis=-1, keepdims=True), 1e-12)
    return 0.35 + 0.65 * np.abs(np.sum(n * view, axis=-1))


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
        target = (base[:3, 3] if base is not None else np.zeros(3)) + np.array([0.35, 0, 0.8])
        K, T = default_camera(target, height, width)
        third = Camera(K, T, height, width)
    return {"third_person": third, "head": head_camera(robot, base, height, width)}


def hand_bodies(robot) -> list[int]:
    """The indices of the robot's hand bodies (drawn blue): those named ``lh_*`` / ``rh_*``."""
    return [k for k, n in enumerate(robot.body_names) if n.startswith(("lh_", "rh_"))]


class Scene:
    """What the cameras see of an episode: the robot's primitives (posed by its joints), the
    object mesh (posed per frame) and the table box (static)."""

    def __init__(self, robot, vertices, faces, table: dict | None, base=None) -> None:
        import trimesh

        self.robot_mesh = rm = RobotMesh(robot)
        on_hand = np.isin(rm.body[rm.faces[:, 0]], hand_bodies(robot))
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


def draw(scene: Scene, cam: Camera, q: np.ndarray, object_poses: np.ndarray, *, object_mask=False):
    """One ``(H, W, 3)`` uint8 RGB frame: the robot at joints ``q (dof,)`` (arms grey, hands
    blue), the object at each pose of ``object_poses (O, 4, 4)`` (orange) and the table
    (brown), Lambert-shaded from the camera, on a light background. With ``object_mask``,
    ``(frame, (H, W) bool)``: also the pixels where the objects are, seen or hidden."""
    H, W, K = cam.height, cam.width, cam.K
    T_cam_world = np.linalg.inv(cam.T_world_cam)
    depth = np.zeros((H, W))
    color = np.tile(BACKGROUND_RGB, (H, W, 1))
    rv = scene.robot_mesh.vertices(q, scene.base)
    layers = [(rv, faces, np.eye(4), rgb) for faces, rgb in scene.robot_parts if len(faces)]
    v, f = scene.object
    n_robot = len(layers)
    layers += [(v, f, T, OBJECT_RGB) for T in object_poses]
    objects = np.zeros((H, W), bool)
    if scene.table is not None:
        tv, tf, Tt = scene.table
        layers.append((tv, tf, Tt, TABLE_RGB))
    for k, (verts, faces, T, rgb) in enumerate(layers):
        r = geom.rasterize(verts, faces, T_cam_world @ T, K, H, W)
        if n_robot <= k < n_robot + len(object_poses):
            objects |= r.mask
        closer = r.mask & ((depth == 0) | (r.depth < depth))
        depth[closer] = r.depth[closer]
        color[closer] = rgb
    lam = shade(np.where(depth > 0, depth, 1.0), K)[..., None]
    img = np.where(depth[..., None] > 0, color * lam, color)
    frame = (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)
    return (frame, objects) if object_mask else frame


def render(scene: Scene, cam: Camera, q: np.ndarray, object_poses: np.ndarray) -> np.ndarray:
    """An episode's view: :func:`draw` at every frame of ``q (L, dof)`` and ``object_poses
    (L, O, 4, 4)`` → ``(L, H, W, 3)`` uint8 RGB."""
    return np.stack([draw(scene, cam, q[t], object_poses[t]) for t in range(len(q))])
