"""The scene stage (§3.3): a perceived track → :class:`PlacedScene`, the simulator scene with
the object at a stable pose and the rigid correction that moved it there.

The correction ``C`` is one world motion applied to the whole demonstration (object targets,
hands, camera); :class:`PlacedScene` is the one place it is applied. It is made of two:

1. The placement for reach (:mod:`dexman.reach`, with :class:`~dexman.reach.ReachConfig`): a
   yaw about the vertical through the object's first position and a shift in x, y, ``M``,
   where the robot's arms reach the most of the demo, the object's footprint kept on the
   table top and clear of the robot's trunk. A demo that the arms reach as well as they would
   anywhere else stays where it is (``M = I``).
2. The stable placement (§3.3): ``T_placed (M T_first)⁻¹``, from the moved first pose of the
   object to a stable resting pose nearby.

so ``C = T_placed (M T_first)⁻¹ M``. A used wrist that is still out of reach after placing,
over frames that matter for longer than ``reach.max_span``, refuses the demo here, before
retargeting: :class:`~dexman.errors.OutOfReachError` names the span.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dexman import _artifacts, sim
from dexman import reach as reach_mod
from dexman import robot as robot_mod
from dexman.collision import collision_shape
from dexman.errors import InvalidInputError
from dexman.perception.track import HandObjectTrack
from dexman.reach import ReachConfig

__all__ = ["PlacedScene", "place", "run"]


@dataclass
class PlacedScene:
    """A simulator scene built from a track, and the correction applied to the track.

    Frames: the scene's world is the track's simulator frame moved by ``correction``.
    """

    scene: sim.Scene
    correction: np.ndarray
    """``(4, 4)`` rigid ``C``: track simulator frame → placed scene frame."""
    reach: dict = field(default_factory=dict)
    """The placement for reach (empty when it was not run): ``shift`` ``[dx, dy]`` metres and
    ``yaw`` radians of ``M`` about ``pivot`` ``[x, y, z]`` (the object's first position),
    ``moved`` (False: ``M = I``), and ``reached_before`` / ``reached_after``, the weighted
    fraction of the used wrists' frames the arms reach as given and as placed
    (:meth:`dexman.reach.DemoReach.score`)."""
    collision: dict = field(default_factory=dict)
    """The object's collision shape as simulated (empty for scenes saved before it was
    recorded): ``kind`` (:attr:`dexman.collision.CollisionShape.kind`), ``parts``,
    ``vertices`` (over all parts), ``hull_vertices`` (of the mesh's full hull) and ``note``."""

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
        meta = {"reach": self.reach} if self.reach else {}
        if self.collision:
            meta["collision"] = self.collision
        _artifacts.save(directory, "placement", meta, {"correction": self.correction})

    @classmethod
    def load(cls, directory: str | os.PathLike) -> PlacedScene:
        scene = sim.Scene.load(directory)
        old = Path(directory) / "correction.npy"  # the layout before the placement file
        if not (Path(directory) / "placement.json").exists() and old.exists():
            return cls(scene, np.load(old))
        meta, arrays = _artifacts.load(directory, "placement", "PlacedScene")
        if arrays.get("correction", np.zeros(0)).shape != (4, 4):
            raise InvalidInputError(f"{directory}: not a saved PlacedScene (no 4x4 correction)")
        return cls(scene, arrays["correction"], dict(meta.get("reach", {})),
                   dict(meta.get("collision", {})))  # fmt: skip


def place(
    track: HandObjectTrack,
    *,
    density: float = 500.0,
    place: bool = True,
    seed: int = 0,
    robot: str = robot_mod.DEFAULT_ROBOT,
    reach: ReachConfig | None = None,
    where: str = "",
) -> PlacedScene:
    """The scene of a track: ``robot``, the table top at the track's table height, the object
    (``density`` kg/m³) at its first pose, replaced by a stable pose nearby when ``place``
    (§3.3: :func:`dexman.sim.sample_stable_pose` with ``seed``).

    With ``reach``, the whole demo is first placed where the arms reach the most of it
    (when ``reach.place``), and then refused when a used wrist stays out of reach (see the
    module docstring); ``where`` starts the refusal's message (the demo's path). Without it,
    neither.

    Raises:
        OutOfReachError: the placed demo stays out of reach; the message names the span.
    """
    T0 = track.object_poses[0]
    table = sim.Table(height=track.table_height)
    demo, M, info = None, np.eye(4), {}
    if reach is not None:
        demo = reach_mod.DemoReach(track.hands, track.object_poses, track.vertices,
                                   track.faces, track.fps, robot, reach)  # fmt: skip
        M, info = _place_for_reach(track, demo, table)
    # The identity is not multiplied in, so that a demo left in place gives the same bits.
    T_start = M @ T0 if info.get("moved") else T0
    T = T_start
    if place:
        res = sim.sample_stable_pose(
            (track.vertices, track.faces), T_start, track.table_height, seed=seed,
            density=density,
        )  # fmt: skip
        T = res.T
    C = T @ np.linalg.inv(T_start)
    if info.get("moved"):
        C = C @ M
    if demo is not None:
        after = demo.reach(C)
        info["reached_after"] = demo.score(after.reached)
        if info["moved"]:
            (dx, dy), yaw = info["shift"], info["yaw"]
            note = f"; placed for reach: shifted by ({dx:.3f}, {dy:.3f}) m, turned by {yaw:.3f} rad"
        else:
            note = "; as given: no placement for reach reaches more" if reach.place else ""
        demo.refuse(after, where, note, track.source_times)
    obj = sim.SceneObject("object", track.vertices, track.faces, T, density)
    scene = sim.Scene(table, [obj], robot=robot)
    # Built here (and cached) rather than when training first steps: a decomposition takes
    # a minute, and the placement records what is simulated.
    shape = collision_shape(track.vertices, track.faces)
    collision = {"kind": shape.kind, "parts": len(shape.parts),
                 "vertices": int(sum(len(p) for p in shape.parts)),
                 "hull_vertices": shape.hull_vertices, "note": shape.note}  # fmt: skip
    return PlacedScene(scene, C, info, collision)


def _place_for_reach(
    track: HandObjectTrack, demo: reach_mod.DemoReach, table: sim.Table
) -> tuple[np.ndarray, dict]:
    """``M (4, 4)`` and the placement's record (see :attr:`PlacedScene.reach`)."""
    cfg = demo.config
    T0 = track.object_poses[0]
    pivot = T0[:3, 3].copy()
    before = demo.reach()
    info = {"moved": False, "shift": [0.0, 0.0], "yaw": 0.0, "pivot": pivot.tolist(),
            "reached_before": demo.score(before.reached)}  # fmt: skip
    if not cfg.place or before.reached.all():
        return np.eye(4), info
    xy = (track.vertices @ T0[:3, :3].T)[:, :2]
    footprint = xy[_hull(xy)]
    centre, half = np.asarray(table.center), np.asarray(table.size) / 2 - cfg.margin
    lo, hi = reach_mod.trunk_footprint(demo.robot)
    lo, hi = lo - cfg.margin, hi + cfg.margin

    def allowed(p: np.ndarray) -> bool:
        on_table = bool((np.abs(p - centre) <= half).all())
        clear = bool((p.max(axis=0) < lo).any() or (p.min(axis=0) > hi).any())
        return on_table and clear

    dx, dy, yaw = demo.search(pivot, footprint, allowed, q_ref=before.q)
    if (dx, dy, yaw) == (0.0, 0.0, 0.0):
        return np.eye(4), info
    M = reach_mod.yaw_shift(pivot, dx, dy, yaw)
    if demo.score(demo.reach(M).reached) <= info["reached_before"] + 1e-9:
        return np.eye(4), info  # the search's few frames misjudged it: no better
    info.update(moved=True, shift=[dx, dy], yaw=yaw)
    return M, info


def _hull(xy: np.ndarray) -> np.ndarray:
    """Indices of the points ``(N, 2)`` on their convex hull (all of them when flat)."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        return ConvexHull(xy).vertices
    except (QhullError, ValueError):
        return np.arange(len(xy))


def run(ctx, track: HandObjectTrack) -> PlacedScene:
    """:func:`place` with the pipeline's ``place``, ``seed``, ``robot`` and ``reach``."""
    cfg = ctx.config
    where = f"{getattr(ctx.demo, 'path', '')}: " if getattr(ctx.demo, "path", None) else ""
    return place(track, place=cfg.place, seed=cfg.seed, robot=cfg.robot, reach=cfg.reach,
                 where=where)  # fmt: skip
