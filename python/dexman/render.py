"""A skill episode as a video: the simulated robot and object drawn by the renderer
(:func:`dexman.cameras.draw`) in the demo's camera, beside the demo's own frames (``dexman
render``)."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from dexman import cameras
from dexman import robot as robot_mod
from dexman.errors import InvalidInputError

__all__ = ["recording_frame", "render_episode"]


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
    demo's frames with the simulated object's outline; right, the simulated robot (arms grey,
    hands blue), object (orange) and table drawn from the demo's camera. Without the demo (a
    mocap source, or moved files) only the simulation is drawn, from
    :func:`~dexman.cameras.default_camera`."""
    import cv2

    ep = dataset.episode(episode)
    meta = ep["meta"]
    robot = robot_mod.load(dataset.info.get("robot_type", robot_mod.DEFAULT_ROBOT))
    vertices, faces = dataset.object_mesh(meta)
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
        K, T_world_cam = cameras.default_camera(poses[0, 0, :3, 3])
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
    base = np.asarray(meta.get("robot_base")) if meta.get("robot_base") is not None else None
    scene = cameras.Scene(robot, vertices, faces, meta.get("table"), base)
    view = cameras.Camera(K, T_world_cam, H, W)
    width = 2 * W if frames is not None else W
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fps = float(dataset.info["fps"])
    writer = cv2.VideoWriter(str(out), cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, H))
    if not writer.isOpened():
        raise InvalidInputError(f"{out}: cannot write a video here")
    try:
        for t in range(len(q)):
            rgb, omask_all = cameras.draw(scene, view, q[t], poses[t], object_mask=True)
            sim_bgr = np.ascontiguousarray(rgb[..., ::-1])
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
