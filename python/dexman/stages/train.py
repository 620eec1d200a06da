"""The train stage (§3.4): residual PPO with contact priors on the task of a placed track and its
reference → :class:`TrainedRun`, the run folder (:mod:`dexman.rl.runs`)."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from dexman import _artifacts
from dexman import robot as robot_mod
from dexman.errors import InvalidInputError
from dexman.perception.track import HandObjectTrack
from dexman.retarget import Reference
from dexman.stages.scene import PlacedScene, place

__all__ = ["TrainedRun", "human_keypoints", "run", "task_data"]


@dataclass
class TrainedRun:
    """A trained run: its folder (``config.json``, ``checkpoint.pt``, ``log.jsonl``, the task)
    and the last line of its log."""

    path: Path
    last: dict

    def save(self, directory: str | os.PathLike) -> None:
        """Writes ``trained.json`` into ``directory``, which must be the run folder itself."""
        if Path(directory).resolve() != self.path.resolve():
            raise InvalidInputError(f"{directory}: a TrainedRun is saved in its run folder")
        _artifacts.save(directory, "trained", {"last": self.last}, {})

    @classmethod
    def load(cls, directory: str | os.PathLike) -> TrainedRun:
        meta, _ = _artifacts.load(directory, "trained", "TrainedRun")
        if not (Path(directory) / "checkpoint.pt").exists():
            raise InvalidInputError(f"{directory}: a TrainedRun without checkpoint.pt")
        return cls(Path(directory), meta.get("last", {}))


def human_keypoints(hands):
    """``(T, 2, 21, 3)`` human hands → ``(T, 2, 9, 3)`` at the robot's keypoints
    (:data:`dexman.robot.HUMAN_KEYPOINT_INDEX`: fingertips, then MCPs)."""
    return hands[:, :, list(robot_mod.HUMAN_KEYPOINT_INDEX)]


def task_data(
    track: HandObjectTrack,
    *,
    placed: PlacedScene | None = None,
    reference: Reference | None = None,
    robot: str = robot_mod.DEFAULT_ROBOT,
    place_object: bool = True,
    log=None,
):
    """The :class:`dexman.rl.task.TaskData` of a track: scene, reference and object targets.

    ``placed`` defaults to :func:`~dexman.stages.scene.place` of the track (with
    ``place_object`` and ``robot``); the hands are retargeted after the placement correction
    unless a ``reference`` is given. Object targets are the placed track poses ``(T, 1, 4, 4)``.
    """
    from dexman.retarget import retarget
    from dexman.rl.task import TaskData

    if placed is None:
        placed = place(track, place=place_object, robot=robot)
    hands = placed.hands(track)
    if reference is None:
        reference = retarget(hands, fps=track.fps, robot=placed.scene.robot, log=log)
    if len(reference) != track.num_frames:
        raise InvalidInputError(
            f"reference: {len(reference)} frames for a {track.num_frames}-frame track"
        )
    targets = placed.object_poses(track)[:, None]
    return TaskData(reference, placed.scene, targets, human_keypoints(hands))


def run(ctx, track: HandObjectTrack, placed: PlacedScene, reference: Reference) -> TrainedRun:
    """Trains (or resumes, from a checkpoint in ``ctx.directory``) with ``ctx.config.train``."""
    from dexman.rl import runs

    data = task_data(track, placed=placed, reference=reference)
    last = runs.train(data, ctx.directory, ctx.config.train, resume=True, log=lambda m: None,
                      progress=ctx.progress)  # fmt: skip
    return TrainedRun(Path(ctx.directory), last)
