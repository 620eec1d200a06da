"""A skill episode as a 3-D recording for rerun (``dexman view``): the robot's shapes posed by
its joints, the object and its reference, the human keypoints the skill follows, the contact
prior's pairs, and the reward terms and tracking errors as time series.

Entities (simulator frame, z up, metres): ``world/table``; ``world/robot/<body>`` (each body's
primitives, posed per frame); ``world/object`` and ``world/reference/object`` (the object where
the skill moved it and where the demo wants it); ``world/robot_keypoints`` and
``world/human/<side>`` (nine per hand: five fingertips, four knuckles); ``world/contacts``
(the prior's pairs: a human keypoint to the object vertex it is near, ``dexman.rl.task``'s
τ); ``reward/<term>``, ``reward/total`` and ``error/position`` (m), ``error/rotation`` (rad).
Timelines: ``frame`` (the step) and ``time`` (seconds).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from dexman import _rotations, cameras, geom
from dexman import robot as robot_mod
from dexman.errors import DexmanError, InvalidInputError

__all__ = ["serve", "write_recording"]

HUMAN_RGB = {"left": (0.85, 0.25, 0.35), "right": (0.25, 0.55, 0.30)}
REFERENCE_RGBA = (0.30, 0.75, 0.40, 0.35)
CONTACT_RGB = (0.9, 0.1, 0.6)


def _rr():
    try:
        import rerun as rr
    except ImportError as exc:
        raise DexmanError("dexman view: needs rerun (pip install 'dexman[view]')") from exc
    return rr


def _rgb8(c) -> list[int]:
    return [round(255 * float(x)) for x in c]


def write_recording(dataset, episode: int, out: str | os.PathLike) -> Path:
    """Writes ``episode`` of a :class:`~dexman.datasets.SkillDataset` to the rerun recording
    ``out`` (``.rrd``; entities in the module docstring) and returns its path.

    Raises:
        DexmanError: rerun is not installed.
        InvalidInputError: no such episode, or its object mesh is outside the dataset.
    """
    import trimesh

    from dexman.features import poses4x4
    from dexman.rl.task import TAU, TaskConfig

    rr = _rr()
    ep = dataset.episode(episode)
    meta = ep["meta"]
    robot = robot_mod.load(dataset.info.get("robot_type", robot_mod.DEFAULT_ROBOT))
    mesh_path = dataset.root / meta["object_mesh"]
    if not mesh_path.resolve().is_relative_to(dataset.root.resolve()):
        raise InvalidInputError(
            f"{meta['object_mesh']}: the episode's object mesh is outside the dataset "
            f"{dataset.root}; assets are read only from inside it"
        )
    obj = trimesh.load(mesh_path, force="mesh", process=False)
    ov, of = np.asarray(obj.vertices, float), np.asarray(obj.faces, np.int64)
    q = np.asarray(ep["observation.state"], float)
    L, fps = len(q), float(dataset.info["fps"])
    poses = poses4x4(np.asarray(ep["observation.object_pose"]).reshape(L, -1, 7))
    ref = poses4x4(np.asarray(ep["reference.object_pose"]).reshape(L, -1, 7))
    base = np.asarray(meta["robot_base"], float) if meta.get("robot_base") is not None else None
    human = np.asarray(ep["reference.human_keypoints"], float).reshape(L, 2, -1, 3)
    human_ok = np.asarray(ep["reference.human_valid"], bool).reshape(L, 2)
    robot_kp = np.asarray(ep["observation.keypoints"], float).reshape(L, -1, 3)

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream("dexman", recording_id=f"{dataset.root.name}/episode_{episode}")
    rec.save(out)
    rec.send_blueprint(_blueprint(poses[0, 0, :3, 3]))
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    table = meta.get("table")
    if table:
        centre = [*table["center"], table["height"] - table["thickness"] / 2]
        half = [table["size"][0] / 2, table["size"][1] / 2, table["thickness"] / 2]
        rec.log(
            "world/table",
            rr.Boxes3D(
                centers=[centre],
                half_sizes=[half],
                colors=[_rgb8(cameras.TABLE_RGB)],
                fill_mode="solid",
            ),
            static=True,
        )
    # The robot: each body's primitives once, in the body's frame; its pose per frame.
    rm = cameras.RobotMesh(robot)
    bodies = np.unique(rm.body)
    hands = set(cameras.hand_bodies(robot))
    for b in bodies:
        keep = rm.body == b
        index = np.full(len(keep), -1)
        index[keep] = np.arange(keep.sum())
        faces = index[rm.faces[keep[rm.faces].all(axis=1)]]
        name = robot.body_names[b]
        rgb = cameras.HAND_RGB if b in hands else cameras.ROBOT_RGB
        rec.log(
            f"world/robot/{name}",
            rr.Mesh3D(
                vertex_positions=rm.local[keep], triangle_indices=faces, albedo_factor=_rgb8(rgb)
            ),
            static=True,
        )
    rec.log(
        "world/object",
        rr.Mesh3D(
            vertex_positions=ov, triangle_indices=of, albedo_factor=_rgb8(cameras.OBJECT_RGB)
        ),
        static=True,
    )
    rec.log(
        "world/reference/object",
        rr.Mesh3D(vertex_positions=ov, triangle_indices=of, albedo_factor=_rgb8(REFERENCE_RGBA)),
        static=True,
    )
    # The contact prior as the task builds it: human keypoints within τ of the object's
    # vertices at its reference pose.
    T_kp = np.where(np.isfinite(human), human, 1e6).reshape(L, -1, 3)
    dense = geom.dense_vertices(ov, of, TaskConfig().prior_spacing)
    pairs = geom.contact_pairs(T_kp, [dense], ref[:, :1], np.tile(TAU, 2))
    scalars = {k.split(".", 1)[1]: np.asarray(ep[k], float) for k in ep if k.startswith("reward.")}
    scalars["total"] = np.asarray(ep["next.reward"], float)
    pos_err = np.linalg.norm(poses[:, 0, :3, 3] - ref[:, 0, :3, 3], axis=-1)
    rot_err = _rotations.angle(np.swapaxes(poses[:, 0, :3, :3], -1, -2) @ ref[:, 0, :3, :3])
    for t in range(L):
        rec.set_time("frame", sequence=t)
        rec.set_time("time", duration=t / fps)
        B = robot.fk(q[t])
        if base is not None:
            B = base @ B
        for b in bodies:
            rec.log(
                f"world/robot/{robot.body_names[b]}",
                rr.Transform3D(translation=B[b, :3, 3], mat3x3=B[b, :3, :3]),
            )
        rec.log(
            "world/object",
            rr.Transform3D(translation=poses[t, 0, :3, 3], mat3x3=poses[t, 0, :3, :3]),
        )
        rec.log(
            "world/reference/object",
            rr.Transform3D(translation=ref[t, 0, :3, 3], mat3x3=ref[t, 0, :3, :3]),
        )
        rec.log(
            "world/robot_keypoints",
            rr.Points3D(robot_kp[t], radii=0.004, colors=_rgb8(cameras.HAND_RGB)),
        )
        for h, side in enumerate(("left", "right")):
            pts = human[t, h] if human_ok[t, h] else np.zeros((0, 3))
            rec.log(
                f"world/human/{side}", rr.Points3D(pts, radii=0.005, colors=_rgb8(HUMAN_RGB[side]))
            )
        sel = pairs.frame == t
        v = dense[pairs.vertex[sel]] @ ref[t, 0, :3, :3].T + ref[t, 0, :3, 3]
        strips = np.stack([T_kp[t, pairs.keypoint[sel]], v], axis=1)
        rec.log("world/contacts", rr.LineStrips3D(strips, radii=0.0015, colors=_rgb8(CONTACT_RGB)))
        for k, v in scalars.items():
            rec.log(f"reward/{k}", rr.Scalars(float(v[t])))
        rec.log("error/position", rr.Scalars(float(pos_err[t])))
        rec.log("error/rotation", rr.Scalars(float(rot_err[t])))
    rec.flush()
    rec.disconnect()
    return out


def _blueprint(target: np.ndarray):
    """The layout: the scene large, looked at from the front and above like the demo's default
    camera (:func:`dexman.cameras.default_camera`), the rewards and the errors below it."""
    import rerun.blueprint as rrb

    eye = np.asarray(target, float) + np.array([0.75, -0.55, 0.45])
    scene = rrb.Spatial3DView(
        origin="world",
        name="scene",
        eye_controls=rrb.EyeControls3D(position=eye, look_target=target, eye_up=[0, 0, 1]),
    )
    plots = rrb.Horizontal(
        rrb.TimeSeriesView(origin="reward", name="rewards"),
        rrb.TimeSeriesView(origin="error", name="object errors"),
    )
    return rrb.Blueprint(rrb.Vertical(scene, plots, row_shares=[3, 1]), collapse_panels=True)


def serve(path: str | os.PathLike, web_port: int = 9090, grpc_port: int = 9876, log=print):
    """Serves the recording ``path`` to rerun's web viewer on ``web_port`` (the page) and
    ``grpc_port`` (the data), until interrupted."""
    import time
    import urllib.parse

    rr = _rr()
    rec = rr.RecordingStream("dexman")
    uri = rec.serve_grpc(grpc_port=grpc_port)
    rec.log_file_from_path(path)
    rr.serve_web_viewer(web_port=web_port, open_browser=False, connect_to=uri)
    page = f"http://localhost:{web_port}/?url={urllib.parse.quote(uri, safe='')}"
    log(f"rerun's web viewer: {page} (Ctrl-C stops)")
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
