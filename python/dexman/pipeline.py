"""The stages between perception and learning: a perceived track becomes a simulator scene with
a stable object placement (§3.3), a retargeted reference, and the data a tracking task needs.
"""

from __future__ import annotations

import numpy as np

from dexman import robot as robot_mod
from dexman import sim
from dexman.errors import InvalidInputError
from dexman.perception import HandObjectTrack
from dexman.retarget import Reference, retarget

__all__ = ["human_keypoints", "scene_from_track", "task_data"]


def scene_from_track(
    track: HandObjectTrack, *, density: float = 500.0, place: bool = True, seed: int = 0
) -> tuple[sim.Scene, np.ndarray]:
    """The scene of a track and the rigid correction ``C (4, 4)`` applied to the track.

    The table top is at the track's table height; the object starts at the track's first
    pose, replaced by a stable pose nearby when ``place`` (§3.3: ``sample_stable_pose``). The
    same world motion ``C = T_placed T_first⁻¹`` is then applied to the whole demonstration
    (object targets and hands), so that it starts from where the object rests.
    """
    T0 = track.object_poses[0]
    T = T0
    if place:
        res = sim.sample_stable_pose(
            (track.vertices, track.faces), T0, track.table_height, seed=seed, density=density
        )
        T = res.T
    C = T @ np.linalg.inv(T0)
    obj = sim.SceneObject("object", track.vertices, track.faces, T, density)
    return sim.Scene(sim.Table(height=track.table_height), [obj]), C


def human_keypoints(hands: np.ndarray) -> np.ndarray:
    """``(T, 2, 21, 3)`` human hands → ``(T, 2, 9, 3)`` at the robot's keypoints
    (``dexman.robot.HUMAN_KEYPOINT_INDEX``: fingertips, then MCPs)."""
    return hands[:, :, list(robot_mod.HUMAN_KEYPOINT_INDEX)]


def task_data(
    track: HandObjectTrack,
    *,
    robot: str = "g1_shadow",
    place: bool = True,
    reference: Reference | None = None,
    scene: tuple[sim.Scene, np.ndarray] | None = None,
    log=None,
):
    """The :class:`dexman.rl.task.TaskData` of a track: scene, reference and object targets.

    The hands are retargeted after the placement correction (unless a ``reference`` is
    given); object targets are the corrected track poses. ``scene`` is a result of
    :func:`scene_from_track` to reuse.
    """
    from dexman.rl.task import TaskData

    scene, C = scene if scene is not None else scene_from_track(track, place=place)
    hands = track.hands @ C[:3, :3].T + C[:3, 3]
    if reference is None:
        reference = retarget(hands, fps=track.fps, robot=robot, log=log)
    if len(reference) != track.num_frames:
        raise InvalidInputError(
            f"reference: {len(reference)} frames for a {track.num_frames}-frame track"
        )
    targets = (C @ track.object_poses)[:, None]
    return TaskData(reference, scene, targets, human_keypoints(hands))
