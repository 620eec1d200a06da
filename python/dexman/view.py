"""A skill episode (of a dataset) or a rollout (of a training run) as a 3-D recording for
rerun (``dexman view``): the robot's shapes posed by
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

import dataclasses
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dexman import _rotations, cameras, geom
from dexman import robot as robot_mod
from dexman.errors import DexmanError

__all__ = ["Skill", "from_dataset", "from_run", "serve", "write_recording"]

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


@dataclass
class Skill:
    """One rollout to record, simulator frame, ``L`` frames: ``q (L, dof)`` joints,
    ``object_poses`` and ``reference (L, 4, 4)`` the object where it is and where the demo wants
    it, ``human (L, 2, 9, 3)`` the human's keypoints (NaN where not seen), ``robot_keypoints
    (L, 2, 9, 3)``, ``scalars`` the reward terms ``(L,)`` by name (``total`` among them), the
    object mesh ``vertices``/``faces`` (object frame), the robot's name, its ``base`` (4×4),
    the ``table`` (``dataclasses.asdict`` of a :class:`~dexman.sim.Table`, or None), ``fps``."""

    q: np.ndarray
    object_poses: np.ndarray
    reference: np.ndarray
    human: np.ndarray
    robot_keypoints: np.ndarray
    scalars: dict[str, np.ndarray]
    vertices: np.ndarray
    faces: np.ndarray
    robot: str
    base: np.ndarray | None
    table: dict | None
    fps: float
    name: str


def from_dataset(dataset, episode: int) -> Skill:
    """Episode ``episode`` of a :class:`~dexman.datasets.SkillDataset`.

    Raises:
        InvalidInputError: no such episode, or its object mesh is outside the dataset.
    """
    from dexman.features import poses4x4

    ep = dataset.episode(episode)
    meta = ep["meta"]
    vertices, faces = dataset.object_mesh(meta)
    q = np.asarray(ep["observation.state"], float)
    L = len(q)
    human = np.asarray(ep["reference.human_keypoints"], float).reshape(L, 2, -1, 3)
    seen = np.asarray(ep["reference.human_valid"], bool).reshape(L, 2)
    scalars = {k.split(".", 1)[1]: np.asarray(ep[k], float) for k in ep if k.startswith("reward.")}
    scalars["total"] = np.asarray(ep["next.reward"], float)
    base = meta.get("robot_base")
    return Skill(
        q=q,
        object_poses=poses4x4(np.asarray(ep["observation.object_pose"]).reshape(L, -1, 7))[:, 0],
        reference=poses4x4(np.asarray(ep["reference.object_pose"]).reshape(L, -1, 7))[:, 0],
        human=np.where(seen[..., None, None], human, np.nan),
        robot_keypoints=np.asarray(ep["observation.keypoints"], float).reshape(L, 2, -1, 3),
        scalars=scalars,
        vertices=vertices,
        faces=faces,
        robot=dataset.info.get("robot_type", robot_mod.DEFAULT_ROBOT),
        base=None if base is None else np.asarray(base, float),
        table=meta.get("table"),
        fps=float(dataset.info["fps"]),
        name=f"{dataset.root.name}/episode_{episode}",
    )


def from_run(run: str | os.PathLike, seed: int = 0) -> Skill:
    """One deterministic rollout of a training run's policy (the one its budget kept) from the
    first evaluation start of ``seed`` (:func:`dexman.rl.runs.evaluate`)."""
    from dexman.rl import runs

    run = Path(run)
    data = runs.load_task(run)
    _, (e, *_) = runs.evaluate(run, 1, seed=seed, record=True)
    fr = e["frame"]
    obj = data.scene.objects[0]
    scalars = {k.split(".", 1)[1]: np.asarray(e[k], float) for k in e if k.startswith("reward.")}
    scalars["total"] = np.asarray(e["next.reward"], float)
    return Skill(
        q=np.asarray(e["observation.state"], float),
        object_poses=np.asarray(e["observation.object_pose"], float)[:, 0],
        reference=np.asarray(data.targets, float)[fr, 0],
        human=np.asarray(data.human_keypoints, float)[fr],
        robot_keypoints=np.asarray(e["observation.keypoints"], float),
        scalars=scalars,
        vertices=np.asarray(obj.vertices, float),
        faces=np.asarray(obj.faces, np.int64),
        robot=data.scene.robot,
        base=np.asarray(data.scene.robot_base, float),
        table=dataclasses.asdict(data.scene.table),
        fps=float(data.reference.fps),
        name=f"{run.name}/rollout",
    )


def write_recording(skill: Skill, out: str | os.PathLike) -> Path:
    """Writes ``skill`` to the rerun recording ``out`` (``.rrd``; entities in the module
    docstring) and returns its path.

    Raises:
        DexmanError: rerun is not installed.
    """
    from dexman.rl.task import TAU, TaskConfig

    rr = _rr()
    robot = robot_mod.load(skill.robot)
    q, poses, ref, L = skill.q, skill.object_poses, skill.reference, len(skill.q)
    ov, of = skill.vertices, skill.faces
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream("dexman", recording_id=skill.name)
    rec.save(out)
    rec.send_blueprint(_blueprint(poses[0, :3, 3]))
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    table = skill.table
    if table:
        centre = [*table["center"], table["height"] - table["thickness"] / 2]
        half = [table["size"][0] / 2, table["size"][1] / 2, table["thickness"] / 2]
        rec.log(
            "world/table",
            rr.Boxes3D(centers=[centre], half_sizes=[half], colors=[_rgb8(cameras.TABLE_RGB)],
                       fill_mode="solid"),
            static=True,
        )  # fmt: skip
    # The robot: each body's primitives once, in the body's frame; its pose per frame.
    rm = cameras.RobotMesh(robot)
    bodies = np.unique(rm.body)
    hands = set(cameras.hand_bodies(robot))
    for b in bodies:
        keep = rm.body == b
        index = np.full(len(keep), -1)
        index[keep] = np.arange(keep.sum())
        faces = index[rm.faces[keep[rm.faces].all(axis=1)]]
        rgb = cameras.HAND_RGB if b in hands else cameras.ROBOT_RGB
        mesh = rr.Mesh3D(vertex_positions=rm.local[keep], triangle_indices=faces,
                         albedo_factor=_rgb8(rgb))  # fmt: skip
        rec.log(f"world/robot/{robot.body_names[b]}", mesh, static=True)
    for path, colour in (("world/object", cameras.OBJECT_RGB), ("world/reference/object",
                                                                 REFERENCE_RGBA)):  # fmt: skip
        mesh = rr.Mesh3D(vertex_positions=ov, triangle_indices=of, albedo_factor=_rgb8(colour))
        rec.log(path, mesh, static=True)
    # The contact prior as the task builds it: human keypoints within τ of the object's
    # vertices at its reference pose.
    kp = np.where(np.isfinite(skill.human), skill.human, 1e6).reshape(L, -1, 3)
    dense = geom.dense_vertices(ov, of, TaskConfig().prior_spacing)
    pairs = geom.contact_pairs(kp, [dense], ref[:, None], np.tile(TAU, skill.human.shape[1]))
    pos_err = np.linalg.norm(poses[:, :3, 3] - ref[:, :3, 3], axis=-1)
    rot_err = _rotations.angle(np.swapaxes(poses[:, :3, :3], -1, -2) @ ref[:, :3, :3])
    for t in range(L):
        rec.set_time("frame", sequence=t)
        rec.set_time("time", duration=t / skill.fps)
        B = robot.fk(q[t])
        if skill.base is not None:
            B = skill.base @ B
        for b in bodies:
            pose = rr.Transform3D(translation=B[b, :3, 3], mat3x3=B[b, :3, :3])
            rec.log(f"world/robot/{robot.body_names[b]}", pose)
        for path, T in (("world/object", poses[t]), ("world/reference/object", ref[t])):
            rec.log(path, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
        rec.log(
            "world/robot_keypoints",
            rr.Points3D(skill.robot_keypoints[t].reshape(-1, 3), radii=0.004,
                        colors=_rgb8(cameras.HAND_RGB)),
        )  # fmt: skip
        for h in range(skill.human.shape[1]):
            side = ("left", "right")[h] if skill.human.shape[1] == 2 else f"hand_{h}"
            pts = skill.human[t, h]
            pts = pts if np.isfinite(pts).all() else np.zeros((0, 3))
            colour = HUMAN_RGB.get(side, HUMAN_RGB["left"])
            rec.log(f"world/human/{side}", rr.Points3D(pts, radii=0.005, colors=_rgb8(colour)))
        sel = pairs.frame == t
        v = dense[pairs.vertex[sel]] @ ref[t, :3, :3].T + ref[t, :3, 3]
        strips = np.stack([kp[t, pairs.keypoint[sel]], v], axis=1)
        rec.log("world/contacts",
                rr.LineStrips3D(strips, radii=0.0015, colors=_rgb8(CONTACT_RGB)))  # fmt: skip
        for k, v in skill.scalars.items():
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
