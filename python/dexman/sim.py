"""Simulation: scenes and batched rollouts of the robot in rapier worlds; the stable initial
placement of objects on the table (DexMan §3.3, Tab. 4) is :mod:`dexman.stable`'s, re-exported.

World frame: z up (gravity −z), metres, radians; poses are 4×4 object-to-world transforms.
Physics is rapier (in the compiled core), stepped at the control period 1/30 s with 4
substeps; friction 1.0 for objects and 0.25 for the table, as in the paper's setup.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from dexman import _artifacts, _core
from dexman.collision import CollisionConfig, object_args
from dexman.errors import InvalidInputError
from dexman.geom import _faces, _floats, _nonneg_int, _positive_int
from dexman.robot import DEFAULT_ROBOT
from dexman.stable import PlacementCandidate, StablePose, sample_stable_pose

__all__ = [
    "CollisionConfig",
    "PlacementCandidate",
    "Scene",
    "SceneObject",
    "SimConfig",
    "SimState",
    "StablePose",
    "Table",
    "VecEnv",
    "sample_stable_pose",
]

OBJECT_FRICTION = 1.0
TABLE_FRICTION = 0.25
HAND_FRICTION = 4.0


# --------------------------------------------------------------------------- scenes


@dataclass
class Table:
    """A box table: its top at ``height``, centred at ``center`` (x, y), ``size`` (x, y) metres."""

    height: float = 0.75
    center: tuple[float, float] = (0.45, 0.0)
    size: tuple[float, float] = (0.8, 1.2)
    thickness: float = 0.04

    def __post_init__(self) -> None:
        vals = [self.height, *self.center, *self.size, self.thickness]
        if not all(np.isfinite(vals)) or min(*self.size, self.thickness) <= 0:
            raise InvalidInputError(f"table: finite values and positive sizes needed, got {self}")


@dataclass
class SceneObject:
    """A rigid object: a triangle mesh in its own frame (metres) and its pose in the scene."""

    name: str
    vertices: np.ndarray
    """``(V, 3)``."""
    faces: np.ndarray
    """``(F, 3)`` int64."""
    pose: np.ndarray
    """``(4, 4)`` object-to-world."""
    density: float = 500.0

    def __post_init__(self) -> None:
        self.vertices = _floats(self.vertices, "vertices", ("V", 3))
        self.faces = _faces(self.faces)
        self.pose = _floats(self.pose, "pose", (4, 4))
        if not self.name or not self.name.replace("_", "").isalnum():
            raise InvalidInputError(f"name: letters, digits and _ only, got {self.name!r}")
        if len(self.vertices) < 4 or self.faces.max(initial=-1) >= len(self.vertices):
            raise InvalidInputError(f"{self.name}: the mesh needs 4+ vertices and valid faces")
        if not self.density > 0:
            raise InvalidInputError(f"density: must be positive, got {self.density}")


@dataclass
class Scene:
    """What the simulator builds: the robot at its base pose, the table and the objects.

    World frame: z up, the robot facing +x. ``robot`` is a built-in name or an MJCF path.
    """

    table: Table = field(default_factory=Table)
    objects: list[SceneObject] = field(default_factory=list)
    robot: str = DEFAULT_ROBOT
    robot_base: np.ndarray = field(default_factory=lambda: np.eye(4))
    """``(4, 4)`` pose of the robot description's world frame in the scene."""

    def __post_init__(self) -> None:
        self.robot_base = _floats(self.robot_base, "robot_base", (4, 4))
        names = [o.name for o in self.objects]
        if len(set(names)) != len(names):
            raise InvalidInputError(f"objects: names must be unique, got {names}")

    def simulate_objects(self, steps: int, collision: CollisionConfig | None = None) -> np.ndarray:
        """Object poses ``(steps + 1, O, 4, 4)`` at each control step (1/30 s, 4 substeps) of
        the table and objects left to themselves under gravity (the robot is not simulated
        here). Shapes by ``collision`` (:mod:`dexman.collision`)."""
        t = self.table
        table = [t.height, *t.center, *t.size, t.thickness]
        objs = object_args(self.objects, collision)
        return _core.rollout_objects(table, objs, _nonneg_int(steps, "steps", 10**7))

    def save(self, directory: str | os.PathLike) -> None:
        """Writes ``scene.npz`` and ``scene.json`` into ``directory``, atomically."""
        meta = {
            "table": {k: getattr(self.table, k) for k in ("height", "center", "size", "thickness")},
            "robot": self.robot,
            "objects": [{"name": o.name, "density": o.density} for o in self.objects],
        }
        arrays = {"robot_base": self.robot_base}
        for o in self.objects:
            arrays[f"{o.name}.vertices"] = o.vertices
            arrays[f"{o.name}.faces"] = o.faces
            arrays[f"{o.name}.pose"] = o.pose
        _artifacts.save(directory, "scene", meta, arrays)

    @classmethod
    def load(cls, directory: str | os.PathLike) -> Scene:
        meta, z = _artifacts.load(directory, "scene", "Scene")
        try:
            objects = []
            for o in meta["objects"]:
                n = o["name"]
                arrays = z[f"{n}.vertices"], z[f"{n}.faces"], z[f"{n}.pose"]
                objects.append(SceneObject(n, *arrays, o["density"]))
            t = meta["table"]
            table = Table(t["height"], tuple(t["center"]), tuple(t["size"]), t["thickness"])
            return cls(table, objects, meta["robot"], z["robot_base"])
        except KeyError as exc:
            raise InvalidInputError(f"{directory}: not a saved Scene (no {exc})") from exc

    def to_mjcf(
        self,
        path: str | os.PathLike,
        *,
        gravity_compensation: bool = True,
        collision: CollisionConfig | None = None,
    ) -> Path:
        """Writes the scene as one MJCF file MuJoCo loads: the robot description inlined
        under a body at ``robot_base``, the table, and each object as a free body with its
        collision shape (one mesh geom per convex part, :mod:`dexman.collision`). Friction:
        robot hand geoms 4.0 (as described), objects 1.0, table 0.25. With
        ``gravity_compensation`` every robot body gets ``gravcomp="1"``, as
        :class:`SimConfig`'s default cancels gravity on the robot."""
        from dexman._scene_mjcf import write_scene_mjcf

        return write_scene_mjcf(self, path, gravity_compensation, collision,
                                (TABLE_FRICTION, OBJECT_FRICTION))  # fmt: skip


# --------------------------------------------------------------------------- batched rollouts


@dataclass(frozen=True)
class SimConfig:
    """Physics settings of a :class:`VecEnv` (defaults: the paper's, App. A.5).

    A control period ``dt`` is ``substeps`` physics steps (as MuJoCo's 4 steps of 1/120 s),
    each solved in ``solver_iterations`` rapier sub-steps of ``pgs_iterations`` constraint
    sweeps. Four sweeps are what a fingertip grasp needs for its friction to hold (with one,
    a lifted box slides out of the hand).
    """

    dt: float = 1.0 / 30.0
    substeps: int = 4
    solver_iterations: int = 1
    pgs_iterations: int = 4
    contact_prediction: float = 0.005
    """Gap (m) under which a pair's contact points go to the solver. The solver keeps a gap
    from closing faster than ``gap / step``, so only bodies approaching faster than this per
    physics step (0.6 m/s at 5 mm and 1/120 s) can overlap, for one step, before the contact
    pushes them apart. Every point under it costs three solver rows, touching or not."""
    gravity_compensation: bool = True
    """Cancel gravity on the robot's links, so the PD servos hold a pose without sagging."""
    object_pos_noise: float = 0.0
    """Standard deviation (m) of a horizontal offset drawn for each object at each reset."""
    object_yaw_noise: float = 0.0
    """Largest rotation (rad) about the vertical drawn for each object at each reset."""
    collision: CollisionConfig = field(default_factory=CollisionConfig)
    """How object meshes become collision shapes (:mod:`dexman.collision`)."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise InvalidInputError(f"dt: must be positive, got {self.dt}")
        for name in ("substeps", "solver_iterations", "pgs_iterations"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or not 1 <= v <= 1000:
                raise InvalidInputError(f"{name}: an integer in [1, 1000], got {v!r}")
        for name in ("object_pos_noise", "object_yaw_noise"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise InvalidInputError(f"{name}: must be finite and >= 0, got {v}")
        if not (math.isfinite(self.contact_prediction) and self.contact_prediction > 0):
            raise InvalidInputError(
                f"contact_prediction: must be finite and > 0 (m), got {self.contact_prediction}"
            )


class SimState(NamedTuple):
    """What :class:`VecEnv` reports after a reset or a step; world frame, float64.

    ``N`` worlds, ``H`` hands (the robot's, in ``dexman.robot.HANDS`` order), ``K = 9``
    keypoints per hand (``dexman.robot.KEYPOINTS``), ``O`` objects (scene order).
    """

    q: np.ndarray
    """``(N, dof)`` joint values, radians (metres for slides)."""
    qd: np.ndarray
    """``(N, dof)`` joint velocities."""
    wrist_poses: np.ndarray
    """``(N, H, 4, 4)`` wrist frames."""
    keypoints: np.ndarray
    """``(N, H, K, 3)`` keypoint positions, metres."""
    keypoint_normals: np.ndarray
    """``(N, H, K, 3)`` unit outward normals (palm side)."""
    object_poses: np.ndarray
    """``(N, O, 4, 4)`` object-to-world poses."""
    object_velocities: np.ndarray
    """``(N, O, 6)`` linear (m/s) then angular (rad/s) velocity."""
    contact_forces: np.ndarray
    """``(N, H, K, O)`` mean normal force (N) over the last control period that each object
    exerts on each keypoint (a contact point counts for the nearest keypoint on its link)."""
    contacts: np.ndarray
    """``(N, H, K, O)`` bool: ``contact_forces > 0``."""


class VecEnv:
    """``num_envs`` independent simulated copies of a scene with its robot.

    The worlds are stepped together in one compiled call, without the GIL, in parallel over
    worlds. The contract:

    * ``step(joint_targets (N, dof))`` sets every actuated joint's PD target (clamped to its
      range; joints no actuator drives ignore theirs) and advances one control period ``dt``.
      It returns a :class:`SimState`.
    * ``reset(env_ids=None, q=None, object_poses=None)`` puts the listed worlds (all when
      ``None``) back to the scene's start — robot at ``q (M, dof)`` (default: the ``q0``
      given here) with zero velocity and targets ``q``, objects at ``object_poses (M, O, 4, 4)``
      (default: the scene's), then perturbed by ``config.object_*_noise``. It returns the
      state of all worlds.
    * Results depend only on ``seed`` and the calls made, never on the thread count: world
      ``i``'s perturbation at its ``k``-th reset is drawn from ``(seed, i, k)``.

    Args:
        scene: the :class:`Scene` (its ``robot`` names the description, ``robot_base`` places
            it).
        robot: a loaded ``dexman.robot.Robot``; default ``dexman.robot.load(scene.robot)``.
        num_envs: number of worlds.
        seed: seed of the reset perturbations.
        q0: ``(dof,)`` the robot's initial joint values; zeros by default.
        config: physics settings.
    """

    def __init__(
        self,
        scene: Scene,
        robot: Any = None,
        num_envs: int = 1,
        seed: int = 0,
        *,
        q0: Any = None,
        config: SimConfig | None = None,
    ) -> None:
        from dexman import robot as robot_mod

        if not isinstance(scene, Scene):
            raise InvalidInputError(f"scene: expected a dexman.sim.Scene, got {type(scene)}")
        self.scene = scene
        self.robot = robot_mod.load(scene.robot) if robot is None else robot
        self.config = config or SimConfig()
        self.num_envs = _positive_int(num_envs, "num_envs", 1_000_000)
        r = self.robot
        self.dof = r.dof
        q0 = np.zeros(r.dof) if q0 is None else _floats(q0, "q0", (r.dof,))
        self.q0 = q0
        hands = r._need_hands()
        self.hands = tuple(h.side for h in hands)
        sites = [s for h in hands for s in (h.wrist_site, *h.keypoint_sites)]
        contact_sites = [s for h in hands for s in h.keypoint_sites]
        t = scene.table
        c = self.config
        objs = object_args(scene.objects, c.collision)
        self._core = _core.VecEnvCore(
            r._core, scene.robot_base, q0, sites, contact_sites, c.gravity_compensation,
            [t.height, *t.center, *t.size, t.thickness], objs, self.num_envs,
            _nonneg_int(seed, "seed", 2**64 - 1), c.object_pos_noise, c.object_yaw_noise,
            c.dt, c.substeps, c.solver_iterations, c.pgs_iterations, c.contact_prediction,
        )  # fmt: skip
        self.num_objects = len(scene.objects)
        # The journal a saved state replays (state_dict): per world, its last reset (the
        # counter it drew its perturbation with, q, the object poses given) and the first of
        # the steps since, which are kept as long as a world needs them.
        self._last_reset: list[tuple[int, np.ndarray, np.ndarray | None]] = [
            (0, q0.copy(), None) for _ in range(self.num_envs)
        ]
        self._steps: list[np.ndarray] = []
        self._since = np.zeros(self.num_envs, np.int64)

    def __repr__(self) -> str:
        return (f"VecEnv(num_envs={self.num_envs}, robot={self.robot.name!r}, "
                f"objects={[o.name for o in self.scene.objects]})")  # fmt: skip

    def _ids(self, env_ids: Any) -> list[int]:
        if env_ids is None:
            return list(range(self.num_envs))
        ids = np.asarray(env_ids)
        if ids.dtype == bool:
            if ids.shape != (self.num_envs,):
                raise InvalidInputError(f"env_ids: a mask needs shape ({self.num_envs},)")
            ids = np.flatnonzero(ids)
        if ids.ndim != 1 or (ids.size and ids.dtype.kind not in "iu"):
            raise InvalidInputError(f"env_ids: a 1-D list of integers, got {env_ids!r}")
        out = [int(i) for i in ids]
        if any(not 0 <= i < self.num_envs for i in out) or len(set(out)) != len(out):
            raise InvalidInputError(
                f"env_ids: distinct indices in [0, {self.num_envs}) needed, got {out}"
            )
        return out

    def reset(self, env_ids: Any = None, q: Any = None, object_poses: Any = None) -> SimState:
        """Resets worlds (see the class docstring); returns the state of all worlds."""
        ids = self._ids(env_ids)
        if q is None:
            q = np.broadcast_to(self.q0, (len(ids), self.dof))
        qq = _floats(q, "q", (len(ids), self.dof))
        poses = None
        if object_poses is not None:
            poses = _floats(object_poses, "object_poses", (len(ids), self.num_objects, 4, 4))
        counts = self._core.reset_counts()
        self._core.reset(ids, qq, poses)
        for r, i in enumerate(ids):
            self._last_reset[i] = (
                counts[i],
                qq[r].copy(),
                None if poses is None else poses[r].copy(),
            )
            self._since[i] = len(self._steps)
        drop = int(self._since.min())
        if drop:
            del self._steps[:drop]
            self._since -= drop
        return self.observe()

    def step(self, joint_targets: Any) -> SimState:
        """Sets the PD targets ``(N, dof)`` and advances one control period."""
        targets = _floats(joint_targets, "joint_targets", (self.num_envs, self.dof))
        self._core.step(targets)
        self._steps.append(np.array(targets, np.float64))
        return self.observe()

    def state_dict(self) -> dict:
        """What :meth:`load_state_dict` needs to put a VecEnv of the same scene, robot, size,
        seed and config in exactly this state: per world its last reset and the PD targets
        ``(L, dof)`` of the ``L`` steps since (numpy arrays and ints only)."""
        steps = [self._steps[k:] for k in self._since]
        return {
            "num_envs": self.num_envs,
            "counts": list(self._core.reset_counts()),
            "resets": [(k, q.copy(), p if p is None else p.copy()) for k, q, p in self._last_reset],
            "targets": [
                np.array([row[i] for row in mine]).reshape(len(mine), self.dof)
                for i, mine in enumerate(steps)
            ],
        }

    def load_state_dict(self, state: dict) -> SimState:
        """Puts every world in the state :meth:`state_dict` saved, bit for bit: it makes
        each world's last reset again and replays its steps since (each world is stepped on
        its own, so one replayed alone ends as it did). Returns the state."""
        n = self.num_envs
        if state.get("num_envs") != n or len(state["resets"]) != n:
            raise InvalidInputError(f"state: saved for {state.get('num_envs')} worlds, not {n}")
        targets = [_floats(t, "targets", (len(t), self.dof)) for t in state["targets"]]
        for i, (k, q, poses) in enumerate(state["resets"]):
            self._core.set_reset_counts([i], [int(k)])
            self._core.reset([i], q[None], None if poses is None else poses[None])
        longest = max((len(t) for t in targets), default=0)
        for j in range(longest):
            ids = [i for i in range(n) if len(targets[i]) > j]
            self._core.step_some(ids, np.stack([targets[i][j] for i in ids]))
        self._core.set_reset_counts(list(range(n)), [int(c) for c in state["counts"]])
        self._last_reset = [(int(k), np.array(q), None if p is None else np.array(p))
                            for k, q, p in state["resets"]]  # fmt: skip
        journal = np.zeros((longest, n, self.dof))  # aligned at its end, as it was
        for i, t in enumerate(targets):
            journal[longest - len(t) :, i] = t
        self._steps = list(journal)
        self._since = np.array([longest - len(t) for t in targets], np.int64)
        return self.observe()

    def observe(self) -> SimState:
        """The current state of every world."""
        q, qd, sites, objects, vels, forces = self._core.observe()
        n, h, k = self.num_envs, len(self.hands), 9
        sites = sites.reshape(n, h, 1 + k, 4, 4)
        kp = sites[:, :, 1:]
        forces = forces.reshape(n, h, k, self.num_objects)
        return SimState(
            q, qd, sites[:, :, 0], kp[..., :3, 3], kp[..., :3, 2], objects, vels, forces,
            forces > 0,
        )  # fmt: skip
