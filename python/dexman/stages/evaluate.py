"""The evaluate stage (§4.2–4.3): rollouts of a trained run → :class:`Evaluation`, the metrics
and the successful rollouts as skill episodes, with everything a dataset needs to write them.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field

import numpy as np

from dexman import _artifacts
from dexman.errors import InvalidInputError
from dexman.perception.track import HandObjectTrack
from dexman.retarget import Reference
from dexman.stages.scene import PlacedScene
from dexman.stages.train import TrainedRun, human_keypoints

__all__ = ["Evaluation", "mask_iou", "run", "task_text"]


@dataclass
class Evaluation:
    """A run's evaluation: metrics, and per successful rollout its per-frame columns.

    ``episodes[k]`` maps a feature name to an ``(L, ...)`` array: the rollout's
    ``observation.*``, ``action``, ``next.*`` and ``reward.*`` (see
    :func:`dexman.rl.runs.evaluate`) and the reference at the same frames —
    ``reference.q (L, dof)``, ``reference.object_pose (L, 1, 4, 4)``,
    ``reference.human_keypoints (L, H, 9, 3)`` (0 where not detected) and
    ``reference.human_valid (L, H)``. Simulator (placed) frame, metres, radians.
    """

    metrics: dict
    """``success_rate``, ``E_r`` (rad), ``E_t`` (m), ``baseline_*`` (the replay), ``updates``,
    ``mask_iou`` (of the kept episodes), ``mask_iou_perception``, ``episodes``."""
    episodes: list[dict[str, np.ndarray]] = field(default_factory=list)
    episode_meta: list[dict] = field(default_factory=list)
    """Per episode: ``success``, ``E_t`` (m), ``E_r`` (rad), ``mask_iou`` (None without masks)."""
    info: dict = field(default_factory=dict)
    """``task`` (text), ``fps``, ``robot``, ``robot_base`` (4×4), ``table``, ``joint_names``
    and ``camera`` (``K``, ``T_world_cam``, ``height``, ``width``; None without masks)."""
    vertices: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    """``(V, 3)`` the object mesh, object frame, metres."""
    faces: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.int64))

    def save(self, directory: str | os.PathLike) -> None:
        """Writes ``evaluation.{json,npz}`` into ``directory``."""
        arrays = {"vertices": self.vertices, "faces": self.faces}
        columns = []
        for k, e in enumerate(self.episodes):
            columns.append(list(e))
            arrays |= {f"{k}/{name}": a for name, a in e.items()}
        meta = {
            "metrics": self.metrics,
            "episode_meta": self.episode_meta,
            "columns": columns,
            "info": self.info,
        }
        _artifacts.save(directory, "evaluation", meta, arrays)

    @classmethod
    def load(cls, directory: str | os.PathLike) -> Evaluation:
        meta, z = _artifacts.load(directory, "evaluation", "Evaluation")
        try:
            episodes = [{n: z[f"{k}/{n}"] for n in cols} for k, cols in enumerate(meta["columns"])]
            return cls(meta["metrics"], episodes, meta["episode_meta"], meta["info"],
                       z["vertices"], z["faces"])  # fmt: skip
        except KeyError as exc:
            raise InvalidInputError(f"{directory}: not a saved Evaluation (no {exc})") from exc


def task_text(demo, track: HandObjectTrack) -> str:
    """The episode's task string: ``task.txt`` of the demo (or a mocap file's ``task``) when
    there is one, else what the track shows (which hands, which object)."""
    f = getattr(demo, "sidecars", {}).get("task.txt")
    if f is not None:
        from dexman.sources import inside

        text = inside(demo.path, f).read_text().strip()
        if text:
            return text
    if getattr(demo, "task", None):
        return demo.task
    used = track.hand_valid.any(axis=0)
    hands = "both hands" if used.all() else ("the left hand" if used[0] else "the right hand")
    obj = getattr(demo, "mesh_name", None) or "object"
    return f"manipulate the {obj} with {hands} as demonstrated"


def mask_iou(track: HandObjectTrack, placed: PlacedScene, object_poses, frames):
    """Mean IoU (§4.3) of the simulated object rendered into the demo camera against the
    demo's masks, over the frames whose mask is not empty; None without masks.

    ``object_poses (L, 4, 4)`` placed-world poses at reference ``frames (L,)``.
    """
    from dexman import geom

    if track.masks is None:
        return None
    H, W = track.masks.shape[1:]
    T_cam_world = np.linalg.inv(placed.camera(track))
    rendered = geom.rasterize(
        track.vertices, track.faces, T_cam_world @ object_poses, track.K, H, W
    ).mask
    demo = track.masks[frames]
    keep = demo.reshape(len(demo), -1).any(axis=1)
    if not keep.any():
        return None
    return float(np.mean(geom.mask_iou(rendered[keep], demo[keep])))


def _columns(e: dict, reference, targets, human) -> dict[str, np.ndarray]:
    """A rollout's columns (``frame`` and ``meta`` dropped) and the reference at its frames."""
    fr = e["frame"]
    out = {k: v for k, v in e.items() if k not in ("meta", "frame")}
    out["reference.q"] = reference.q[fr]
    out["reference.object_pose"] = targets[fr][:, None]
    h = human[fr]
    out["reference.human_valid"] = np.isfinite(h).all(axis=(2, 3))
    out["reference.human_keypoints"] = np.nan_to_num(h)  # 0 where not detected
    return out


def run(
    ctx, track: HandObjectTrack, placed: PlacedScene, reference: Reference, trained: TrainedRun
) -> Evaluation:
    """``ctx.config.rollouts`` rollouts with ``ctx.config.seed``; keeps the successful ones."""
    from dexman.rl import runs

    cfg = ctx.config
    metrics, rollouts = runs.evaluate(trained.path, cfg.rollouts, seed=cfg.seed, record=True)
    kept = [e for e in rollouts if e["meta"]["success"]]
    for e in kept:
        # The recording's seconds each step follows: a windowed or resampled track's frame k
        # is not the recording's frame k (dexman render shows the demo's frame at that time).
        e["meta"]["source_time"] = [round(float(x), 6) for x in track.times[e["frame"]]]
        poses = e["observation.object_pose"][:, 0]
        e["meta"]["mask_iou"] = mask_iou(track, placed, poses, e["frame"])
    ious = [e["meta"]["mask_iou"] for e in kept]
    ious = [v for v in ious if v is not None]
    metrics["mask_iou"] = float(np.mean(ious)) if ious else None
    metrics["episodes"] = len(kept)
    metrics["provenance"] = dict(track.provenance)
    metrics["placement"] = {"reach": placed.reach, "collision": placed.collision}
    metrics["mask_iou_perception"] = mask_iou(
        track, placed, placed.object_poses(track), np.arange(track.num_frames)
    )
    targets = placed.object_poses(track)
    human = human_keypoints(placed.hands(track))
    camera = None
    if track.masks is not None:
        H, W = track.masks.shape[1:]
        camera = {"K": track.K.tolist(), "T_world_cam": placed.camera(track).tolist(),
                  "height": int(H), "width": int(W)}  # fmt: skip
    info = {
        "task": task_text(ctx.demo, track),
        "fps": track.fps,
        "robot": placed.scene.robot,
        "robot_base": placed.scene.robot_base.tolist(),
        "table": dataclasses.asdict(placed.scene.table),
        "joint_names": list(reference.joint_names),
        "camera": camera,
    }
    return Evaluation(
        metrics,
        [_columns(e, reference, targets, human) for e in kept],
        [e["meta"] for e in kept],
        info,
        track.vertices,
        track.faces,
    )
