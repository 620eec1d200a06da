"""Drawing a skill episode: the simulated robot and object (geometry-core rasteriser) in the
demo's camera, beside the demo's own frames (``dexman render``)."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from dexman import geom
from dexman import robot as robot_mod
from dexman.errors import InvalidInputError

__all__ = ["RobotMesh", "default_camera", "recording_frame", "render_episode", "shade"]

ROBOT_RGB = np.array([0.72, 0.74, 0.78])
TABLE_RGB = np.array([0.55, 0.42, 0.30])
OBJECT_RGB = np.array([0.95, 0.55, 0.15])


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


def recording_frame(step: int, times, fps: float, frames: int) -> int:
    """The demo recording's frame (of ``frames``, at ``fps`` Hz) an episode's ``step`` follows:
    the one at ``times[step]`` seconds (the episode meta's ``source_time``), since a windowed
    or resampled demo's step ``k`` is not the recording's frame ``k``; ``step`` itself without
    the times (episodes written before they were recorded). Clipped to the recording."""
    f = step
    if times is not None and step < len(times) and math.isfinite(fps) and fps > 0:
        f = round(float(times[step]) * fps)
    return min(max(f, 0), frames - 1)


def render_episode(
    dataset,
    episode: int,
    out: str | os.PathLike,
    *,
    demo_frames: bool = True,
    log=print,
) -> Path:
    """Writes an mp4 of ``episode`` of a :class:`~dexman.datasets.SkillDataset`: left, the
    demo's frames with the simulated object's outline; right, the simulated robot (grey) and
    object (orange) drawn from the demo's camera. Without the demo (a mocap source, or moved
    files) only the simulation is drawn, from :func:`default_camera`."""
    import cv2
    import trimesh

    ep = dataset.episode(episode)
    meta = ep["meta"]
    robot = robot_mod.load(dataset.info.get("robot_type", robot_mod.DEFAULT_ROBOT))
    mesh_path = dataset.root / meta["object_mesh"]
    if not mesh_path.resolve().is_relative_to(dataset.root.resolve()):
        raise InvalidInputError(
            f"{meta['object_mesh']}: the episode's object mesh is outside the dataset "
            f"{dataset.root}; assets are read only from inside it"
        )
    try:
        obj = trimesh.load(mesh_path, force="mesh", process=False)
    except (OSError, ValueError) as exc:
        raise InvalidInputError(f"{mesh_path}: the episode's object mesh is unreadable") from exc
    cam = meta.get("camera")
    q = ep["observation.state"]
    poses = ep["observation.object_pose"]
    if poses.ndim == 2:  # position + quaternion per object (dexman.features)
        from dexman.features import poses4x4

        poses = poses4x4(poses.reshape(len(poses), -1, 7))
    if cam:
        K, T_world_cam = np.array(cam["K"]), np.array(cam["T_world_cam"])
        H, W = cam["height"], cam["width"]
    else:
        K, T_world_cam = default_camera(poses[0, 0, :3, 3])
        H, W = 360, 480
    frames = demo = None
    if demo_frames and cam and meta.get("source"):
        from dexman.sources import DemoError, load_demo

        try:
            demo = load_demo(meta["source"])
            frames = demo.read_frames()
        except (DemoError, OSError) as exc:
            log(f"the demo's frames are not available ({exc}); drawing the simulation only")
    times, rate = (
        meta.get("source_time"),
        float(getattr(demo, "fps", 0)) if frames is not None else 0.0,
    )
    T_cam_world = np.linalg.inv(T_world_cam)
    base = np.asarray(meta.get("robot_base")) if meta.get("robot_base") is not None else None
    rm = RobotMesh(robot)
    ov, of = np.asarray(obj.vertices), np.asarray(obj.faces)
    table = meta.get("table")
    td = tmask = None
    if table:  # static: drawn once
        box = trimesh.creation.box(extents=[*table["size"], table["thickness"]])
        Tt = np.eye(4)
        Tt[:3, 3] = [*table["center"], table["height"] - table["thickness"] / 2]
        rendering = geom.rasterize(box.vertices, box.faces, T_cam_world @ Tt, K, H, W)
        td, tmask = rendering.depth, rendering.mask
    width = 2 * W if frames is not None else W
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fps = float(dataset.info["fps"])
    writer = cv2.VideoWriter(str(out), cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, H))
    if not writer.isOpened():
        raise InvalidInputError(f"{out}: cannot write a video here")
    try:
        for t in range(len(q)):
            rendering = geom.rasterize(rm.vertices(q[t], base), rm.faces, T_cam_world, K, H, W)
            rd, rmask = rendering.depth, rendering.mask
            img = np.full((H, W, 3), 0.97)
            od_all = np.zeros((H, W))
            omask_all = np.zeros((H, W), bool)
            for o in range(poses.shape[1]):
                rendering = geom.rasterize(ov, of, T_cam_world @ poses[t, o], K, H, W)
                od, om = rendering.depth, rendering.mask
                closer = om & (~omask_all | (od < od_all))
                od_all[closer] = od[closer]
                omask_all |= om
            robot_front = rmask & (~omask_all | (rd < od_all))
            obj_front = omask_all & ~robot_front
            depth = np.where(robot_front, rd, od_all)
            lam = shade(np.where(depth > 0, depth, 1.0), K)[..., None]
            if tmask is not None:
                table_front = tmask & ((depth == 0) | (td < depth))
                img[table_front] = TABLE_RGB * shade(np.where(tmask, td, 1.0), K)[table_front, None]
                robot_front &= ~table_front
                obj_front &= ~table_front
            img[robot_front] = (ROBOT_RGB * lam)[robot_front]
            img[obj_front] = (OBJECT_RGB * lam)[obj_front]
            sim_bgr = (img[..., ::-1] * 255).astype(np.uint8)
            if frames is not None:
                f = recording_frame(t, times, rate, len(frames))
                demo_bgr = cv2.cvtColor(frames[f], cv2.COLOR_RGB2BGR)
                demo_bgr = cv2.resize(demo_bgr, (W, H))
                contours, _ = cv2.findContours(
                    omask_all.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE
                )
                cv2.drawContours(demo_bgr, contours, -1, (0, 140, 255), 1)
                sim_bgr = np.concatenate([demo_bgr, sim_bgr], axis=1)
            cv2.putText(
                sim_bgr,
                f"episode {episode}  t={t / fps:.2f}s",
                (8, 18),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.45,
                (40, 40, 40),
                1,
            )
            writer.write(sim_bgr)
    finally:
        writer.release()
    return out
