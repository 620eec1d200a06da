"""The scene stage (§3.3): a perceived track → :class:`PlacedScene`, the simulator scene with
the object at a stable pose and the rigid correction that moved it there.

The correction ``C = T_placed T_first⁻¹`` is one world motion applied to the whole
demonstration (object targets, hands, camera) so that it starts from where the object rests;
:class:`PlacedScene` is the one place it is applied.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dexman import _artifacts, sim
from dexman import robot as robot_mod
from dexman.errors import InvalidInputError
from dexman.perception.track import HandObjectTrack

__all__ = ["PlacedScene", "place", "run"]


@dataclass
class PlacedScene:
    """A simulator scene built from a track, and the correction applied to the track.

    Frames: the scene's world is the track's simulator frame moved by ``correction``.
    """

    scene: sim.Scene
    correction: np.ndarray
    """``(4, 4)`` rigid ``C``: track simulator frame → placed scene frame."""

    def points(self, p: np.ndarray) -> np.ndarray:
        """Points ``(..., 3)`` of the track's simulator frame in the placed frame."""
        C = self.correction
        return p @ C[:3, :3].T + C[:3, 3]

    def poses(self, T: np.ndarray) -> np.ndarray:
        """Poses ``(..., 4, 4)`` into the track's simulator frame, into the placed frame."""
        return self.correction @ T

    def hands(self, track: HandObjectTrack) -> np.ndarray:
        """``(T, 2, 21, 3)`` the track's hands in the placed frame, NaN where not detected."""
        return self.points(track.hands)

    def object_poses(self, track: HandObjectTrack) -> np.ndarray:
        """``(T, 4, 4)`` the track's object-to-world poses in the placed frame."""
        return self.poses(track.object_poses)

    def camera(self, track: HandObjectTrack) -> np.ndarray:
        """``(4, 4)`` the demo camera's camera-to-world pose in the placed frame."""
        return self.poses(track.T_sim_cam)

    def save(self, directory: str | os.PathLike) -> None:
        """Writes ``scene.{json,npz}`` and ``placement.{json,npz}`` into ``directory``."""
        self.scene.save(directory)
        _artifacts.save(directory, "placement", {}, {"correction": self.correction})

    @classmethod
    def load(cls, directory: str | os.PathLike) -> PlacedScene:
        scene = sim.Scene.load(directory)
        old = Path(directory) / "correction.npy"  # the layout before the placement file
        if not (Path(directory) / "placement.json").exists() and old.exists():
            return cls(scene, np.load(old))
        _, arrays = _artifacts.load(directory, "placement", "PlacedScene")
        if arrays.get("correction", np.zeros(0)).shape != (4, 4):
            raise InvalidInputError(f"{directory}: not a saved PlacedScene (no 4x4 correction)")
        return cls(scene, arrays["correction"])


def place(
    track: HandObjectTrack,
    *,
    density: float = 500.0,
    place: bool = True,
    seed: int = 0,
    robot: str = robot_mod.DEFAULT_ROBOT,
) -> PlacedScene:
    """The scene of a track: ``robot``, the table top at the track's table height, the object
    (``density`` kg/m³) at its first pose, replaced by a stable pose nearby when ``place``
    (§3.3: :func:`dexman.sim.sample_stable_pose` with ``seed``)."""
    T0 = track.object_poses[0]
    T = T0
    if place:
        res = sim.sample_stable_pose(
            (track.vertices, track.faces), T0, track.table_height, seed=seed, density=density
        )
        T = res.T
    C = T @ np.linalg.inv(T0)
    obj = sim.SceneObject("object", track.vertices, track.faces, T, density)
    return PlacedScene(sim.Scene(sim.Table(height=track.table_height), [obj], robot=robot), C)


def run(ctx, track: HandObjectTrack) -> PlacedScene:
    """:func:`place` with the pipeline's ``place``, ``seed`` and ``robot``."""
    cfg = ctx.config
    return place(track, place=cfg.place, seed=cfg.seed, robot=cfg.robot)
