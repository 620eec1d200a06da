"""The robot: its description, batched forward kinematics, keypoints, Jacobians and wrist IK.

``load("g1_shadow")`` gives the paper's robot: a Unitree G1 upper body (pelvis fixed, waist
locked) with a Shadow hand on each wrist, described in ``robots/g1_shadow.xml`` (MJCF; MuJoCo
loads the same file). Any other MJCF file works too, and URDF through MuJoCo's converter when
``mujoco`` is installed.

Frames and conventions: poses are 4×4 ``[[R, t], [0, 1]]`` in the robot's world frame (the
frame of the MJCF ``<worldbody>``), metres and radians. Hands are ordered ``("left", "right")``.
A robot's hands are found by their sites: ``<side>_wrist`` (the wrist frame, the IK target) and
nine keypoints per hand named ``<p>_<keypoint>`` with ``p`` = ``lh`` / ``rh`` and ``keypoint``
in :data:`KEYPOINTS`; each keypoint site's z-axis is its outward normal on the palm side. The
arm joints of a hand are those that move its wrist site; its finger joints are those that move
its keypoints and not its wrist.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from dexman import _core
from dexman.errors import InvalidInputError, RobotModelError

__all__ = [
    "BUILTIN_ROBOTS",
    "DEFAULT_ROBOT",
    "HANDS",
    "HUMAN_KEYPOINT_INDEX",
    "KEYPOINTS",
    "IkResult",
    "Keypoints",
    "Robot",
    "RobotGeom",
    "load",
]

HANDS = ("left", "right")
_PREFIX = {"left": "lh", "right": "rh"}
KEYPOINTS = (
    "thumb_tip",
    "index_tip",
    "middle_tip",
    "ring_tip",
    "little_tip",
    "index_mcp",
    "middle_mcp",
    "ring_mcp",
    "little_mcp",
)
"""The nine hand keypoints of the paper: five fingertips, then the MCP joints of the index,
middle, ring and little fingers (the palm keypoints)."""

HUMAN_KEYPOINT_INDEX = (4, 8, 12, 16, 20, 5, 9, 13, 17)
"""Index of each of :data:`KEYPOINTS` in the 21-joint MediaPipe/MANO hand (wrist is 0)."""

DEFAULT_ROBOT = "g1_shadow"
"""The paper's robot, and the default of every stage that takes a robot."""
BUILTIN_ROBOTS = (DEFAULT_ROBOT,)


class Keypoints(NamedTuple):
    """Hand keypoints in the world frame."""

    positions: np.ndarray
    """``(N, H, 9, 3)`` metres; ``H`` hands in :data:`HANDS` order, keypoints in
    :data:`KEYPOINTS` order."""
    normals: np.ndarray
    """``(N, H, 9, 3)`` unit outward normals (palm side)."""


class RobotGeom(NamedTuple):
    """A collision/visual primitive of a body (see :meth:`Robot.geoms`)."""

    body: int
    """Index into ``body_names``."""
    kind: str
    """``"sphere"``, ``"capsule"``, ``"cylinder"`` or ``"box"``."""
    size: np.ndarray
    """``(3,)`` metres: radius; radius and half-length along z; or box half extents."""
    pose: np.ndarray
    """``(4, 4)`` geom-to-body."""


class IkResult(NamedTuple):
    """Result of :meth:`Robot.ik`."""

    q: np.ndarray
    """``(N, dof)`` joint values; joints the solve may not move keep their initial values."""
    pos_error: np.ndarray
    """``(N, H)`` wrist position error after the solve, metres."""
    rot_error: np.ndarray
    """``(N, H)`` wrist rotation error, radians."""
    success: np.ndarray
    """``(N,)`` bool: every wrist within ``pos_tolerance`` and ``rot_tolerance``."""
    hand_success: np.ndarray
    """``(N, H)`` bool: that hand's wrist within the tolerances."""


def _builtin_path(name: str) -> Path:
    return Path(str(resources.files("dexman") / "robots" / f"{name}.xml"))


def _urdf_to_mjcf(path: Path) -> str:
    try:
        import mujoco
    except ImportError as exc:
        raise RobotModelError(
            f"{path}: reading URDF needs the 'mujoco' package (pip install mujoco)"
        ) from exc
    try:
        model = mujoco.MjModel.from_xml_path(str(path))
    except Exception as exc:
        raise RobotModelError(f"{path}: MuJoCo could not read this URDF: {exc}") from exc
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "robot.xml")
        mujoco.mj_saveLastXML(out, model)
        return Path(out).read_text()


@dataclass(frozen=True)
class _Hand:
    side: str
    wrist_site: int
    keypoint_sites: tuple[int, ...]
    arm_joints: tuple[int, ...]
    finger_joints: tuple[int, ...]


class Robot:
    """A robot's kinematic model (see the module docstring for frames and naming).

    Attributes:
        name: the built-in name or the file stem.
        mjcf_path: the description file.
        dof: number of joint values.
        joint_names: ``dof`` names, in ``q`` order.
        limits: ``(dof, 2)`` lower/upper joint limits (radians; ±inf when unlimited).
        body_names, site_names: the description's bodies (in :meth:`fk` order) and sites.
        hands: the sides whose wrist site exists, in :data:`HANDS` order.
    """

    def __init__(self, core: Any, name: str, mjcf_path: Path | None) -> None:
        self._core = core
        self.name = name
        self.mjcf_path = mjcf_path
        self.dof: int = core.dof
        self.joint_names: list[str] = core.joint_names
        self.body_names: list[str] = core.body_names
        self.site_names: list[str] = core.site_names
        self.limits: np.ndarray = core.limits
        self.limits.setflags(write=False)
        sites = {n: i for i, n in enumerate(self.site_names)}
        hands = []
        for side in HANDS:
            wrist = sites.get(f"{side}_wrist")
            if wrist is None:
                continue
            names = [f"{_PREFIX[side]}_{k}" for k in KEYPOINTS]
            missing = [n for n in names if n not in sites]
            if missing:
                raise RobotModelError(
                    f"{mjcf_path or name}: the {side} hand has a wrist site but no keypoint "
                    f"sites {missing}"
                )
            kp = tuple(sites[n] for n in names)
            arm = tuple(core.site_joints(wrist))
            fingers = sorted({j for s in kp for j in core.site_joints(s)} - set(arm))
            hands.append(_Hand(side, wrist, kp, arm, tuple(fingers)))
        self._hands = tuple(hands)
        self.hands = tuple(h.side for h in hands)

    def __repr__(self) -> str:
        return f"Robot({self.name!r}, dof={self.dof}, hands={self.hands})"

    # ------------------------------------------------------------------ indices

    def joint_index(self, names: str | list[str]) -> np.ndarray:
        """Indices into ``q`` of the named joints."""
        lookup = {n: i for i, n in enumerate(self.joint_names)}
        names = [names] if isinstance(names, str) else list(names)
        try:
            return np.array([lookup[n] for n in names], dtype=np.int64)
        except KeyError as exc:
            raise InvalidInputError(f"joint: no joint named {exc.args[0]!r}") from None

    def arm_joints(self, side: str) -> np.ndarray:
        """Indices into ``q`` of the joints that move the ``side`` wrist."""
        return np.array(self._hand(side).arm_joints, dtype=np.int64)

    def finger_joints(self, side: str) -> np.ndarray:
        """Indices into ``q`` of the ``side`` hand's finger joints."""
        return np.array(self._hand(side).finger_joints, dtype=np.int64)

    def _hand(self, side: str) -> _Hand:
        for h in self._hands:
            if h.side == side:
                return h
        raise InvalidInputError(f"side: {side!r} is not one of this robot's hands {self.hands}")

    def _need_hands(self) -> tuple[_Hand, ...]:
        if not self._hands:
            raise RobotModelError(f"{self.name}: no <side>_wrist site, so no hands to act on")
        return self._hands

    # ------------------------------------------------------------------ kinematics

    def _q(self, q: Any, name: str = "q") -> tuple[np.ndarray, bool]:
        a = np.asarray(q)
        if a.dtype.kind not in "fiu":
            raise InvalidInputError(f"{name}: unsupported dtype {a.dtype}")
        single = a.ndim == 1
        a = a[None] if single else a
        if a.ndim != 2 or a.shape[1] != self.dof:
            raise InvalidInputError(
                f"{name}: expected shape (N, {self.dof}) or ({self.dof},), got {np.shape(q)}"
            )
        return np.ascontiguousarray(a, dtype=np.float64), single

    def neutral(self) -> np.ndarray:
        """``(dof,)``: zero, moved inside the limits where zero is outside them."""
        return np.clip(np.zeros(self.dof), self.limits[:, 0], self.limits[:, 1])

    def pelvis(self) -> np.ndarray:
        """``(3,)`` metres, robot world frame: the body named ``pelvis`` at :meth:`neutral`, else
        the first body. Scene alignment puts the demonstrator's pelvis there."""
        poses = self.fk(self.neutral())
        names = self.body_names
        return poses[names.index("pelvis") if "pelvis" in names else 0][:3, 3].copy()

    def fk(self, q: Any) -> np.ndarray:
        """World poses of every body: ``q (N, dof)`` → ``(N, B, 4, 4)`` in ``body_names`` order
        (``(dof,)`` → ``(B, 4, 4)``)."""
        qq, single = self._q(q)
        out = self._core.fk(qq)
        return out[0] if single else out

    def geoms(self) -> list[RobotGeom]:
        """The robot's primitives in their bodies' frames (pose them with :meth:`fk`)."""
        out = []
        for body, kind, size, pos, (w, x, y, z) in self._core.geoms():
            T = np.eye(4)
            T[:3, :3] = [
                [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
            ]
            T[:3, 3] = pos
            out.append(RobotGeom(body, kind, np.array(size), T))
        return out

    def site_poses(self, q: Any, sites: str | list[str]) -> np.ndarray:
        """World poses ``(N, S, 4, 4)`` of the named sites."""
        qq, single = self._q(q)
        out = self._core.site_poses(qq, self._site_ids(sites))
        return out[0] if single else out

    def _site_ids(self, sites: str | list[str]) -> list[int]:
        lookup = {n: i for i, n in enumerate(self.site_names)}
        names = [sites] if isinstance(sites, str) else list(sites)
        try:
            return [lookup[n] for n in names]
        except KeyError as exc:
            raise InvalidInputError(f"sites: no site named {exc.args[0]!r}") from None

    def wrist_poses(self, q: Any) -> np.ndarray:
        """World poses of the wrist frames: ``(N, H, 4, 4)``."""
        qq, single = self._q(q)
        out = self._core.site_poses(qq, [h.wrist_site for h in self._need_hands()])
        return out[0] if single else out

    def keypoints(self, q: Any) -> Keypoints:
        """Keypoint positions and outward normals: ``(N, H, 9, 3)`` each."""
        qq, single = self._q(q)
        hands = self._need_hands()
        ids = [s for h in hands for s in h.keypoint_sites]
        T = self._core.site_poses(qq, ids).reshape(len(qq), len(hands), len(KEYPOINTS), 4, 4)
        pos, nrm = T[..., :3, 3], T[..., :3, 2]
        return Keypoints(pos[0], nrm[0]) if single else Keypoints(pos, nrm)

    def keypoint_jacobians(self, q: Any) -> np.ndarray:
        """Geometric Jacobians of the keypoints: ``(N, H, 9, 6, dof)``, as :meth:`jacobian`
        (world frame, linear rows then angular), hands and keypoints as in :meth:`keypoints`."""
        qq, single = self._q(q)
        hands = self._need_hands()
        ids = [s for h in hands for s in h.keypoint_sites]
        out = self._core.site_jacobians(qq, ids).reshape(
            len(qq), len(hands), len(KEYPOINTS), 6, self.dof
        )
        return out[0] if single else out

    def jacobian(self, q: Any, site: str) -> np.ndarray:
        """Geometric Jacobian of a site: ``(N, 6, dof)``, rows linear then angular velocity in
        the world frame (MuJoCo's ``jacp`` over ``jacr``)."""
        qq, single = self._q(q)
        out = self._core.site_jacobians(qq, self._site_ids(site))[:, 0]
        return out[0] if single else out

    # ------------------------------------------------------------------ inverse kinematics

    def ik(
        self,
        targets: Any,
        q_init: Any = None,
        *,
        trajectory: bool = False,
        pos_tolerance: float = 1e-4,
        rot_tolerance: float = 1e-3,
        max_iterations: int = 200,
        restarts: int = 32,
        seed: int = 0,
    ) -> IkResult:
        """Arm joints that put the wrists at ``targets``, other joints unchanged.

        Damped least squares over both arms' joints with joint limits enforced; a solve that
        stalls is restarted from random configurations within the limits (``restarts``,
        deterministic for ``seed``).

        Args:
            targets: ``(N, H, 4, 4)`` world poses of the wrist frames, hands in :attr:`hands`
                order (``(H, 4, 4)`` for one).
            q_init: ``(dof,)`` or ``(N, dof)`` start (default :meth:`neutral`). With
                ``trajectory=True`` the ``N`` targets are consecutive frames: each solve starts
                from the previous frame's solution, and ``q_init`` must be ``(dof,)``.
            pos_tolerance, rot_tolerance: metres and radians for ``success``.

        Returns:
            :class:`IkResult`; failed solves (unreachable targets) hold the best configuration
            found and ``success`` False, never NaN.
        """
        hands = self._need_hands()
        for name, val in (("pos_tolerance", pos_tolerance), ("rot_tolerance", rot_tolerance)):
            if not (isinstance(val, int | float | np.floating) and np.isfinite(val) and val > 0):
                raise InvalidInputError(f"{name}: must be a positive number, got {val!r}")
        for name, val, lo in (("max_iterations", max_iterations, 1), ("restarts", restarts, 0),
                              ("seed", seed, 0)):  # fmt: skip
            integer = isinstance(val, int | np.integer) and not isinstance(val, bool)
            if not integer or not lo <= val < 2**63:
                raise InvalidInputError(f"{name}: expected an integer ≥ {lo}, got {val!r}")
        t = np.asarray(targets)
        if t.dtype.kind not in "fiu":
            raise InvalidInputError(f"targets: unsupported dtype {t.dtype}")
        single = t.ndim == 3
        t = t[None] if single else t
        if t.ndim != 4 or t.shape[1:] != (len(hands), 4, 4):
            raise InvalidInputError(
                f"targets: expected shape (N, {len(hands)}, 4, 4), got {np.shape(targets)}"
            )
        t = np.ascontiguousarray(t, dtype=np.float64)
        q0 = self.neutral() if q_init is None else q_init
        q0, _ = self._q(q0, "q_init")
        if trajectory and len(q0) != 1:
            raise InvalidInputError("q_init: a trajectory starts from one configuration (dof,)")
        # Arms that share no joint are solved one at a time: a restart for a stuck arm then
        # leaves a solved one alone. Arms sharing joints (a waist) are solved together.
        arm_sets = [set(h.arm_joints) for h in hands]
        shared = any(a & b for i, a in enumerate(arm_sets) for b in arm_sets[i + 1 :])
        groups = [list(range(len(hands)))] if shared else [[i] for i in range(len(hands))]
        q = np.repeat(q0, len(t), axis=0) if len(q0) == 1 else q0.copy()
        pe = np.zeros(t.shape[:2])
        re = np.zeros(t.shape[:2])
        hand_ok = np.ones(t.shape[:2], dtype=bool)
        for group in groups:
            joints = sorted({j for i in group for j in hands[i].arm_joints})
            q_g, pe_g, re_g, _ = self._core.ik(
                np.ascontiguousarray(t[:, group]), [hands[i].wrist_site for i in group], joints,
                q0 if trajectory else q, bool(trajectory), float(pos_tolerance),
                float(rot_tolerance), int(max_iterations), int(restarts), int(seed),
            )  # fmt: skip
            q[:, joints] = q_g[:, joints]
            pe[:, group], re[:, group] = pe_g, re_g
            hand_ok[:, group] = (pe_g <= pos_tolerance) & (re_g <= rot_tolerance)
        ok = hand_ok.all(axis=1)
        if single:
            return IkResult(q[0], pe[0], re[0], ok[0], hand_ok[0])
        return IkResult(q, pe, re, ok, hand_ok)


ROBOT_ENTRY_POINTS = "dexman.robots"
"""The entry-point group of robot plugins: an installed package names a robot and points at a
function that returns its description's path (MJCF or URDF), e.g.
``"my_g1" = "my_package.robots:my_g1_path"``. Found in every process (curate's workers too)."""


def _plugin_path(name: str) -> Path | None:
    """The description path of the robot plugin ``name``, or None when there is none."""
    from importlib.metadata import entry_points

    eps = [ep for ep in entry_points(group=ROBOT_ENTRY_POINTS) if ep.name == name]
    if not eps:
        return None
    try:
        target = eps[0].load()
        path = Path(target() if callable(target) else target)
    except Exception as exc:  # the plugin's own failure: name the plugin
        raise RobotModelError(
            f"robot {name!r}: its plugin {eps[0].value} ({ROBOT_ENTRY_POINTS}) does not give a "
            f"description: {type(exc).__name__}: {exc}"
        ) from exc
    if not path.is_file():
        raise RobotModelError(f"robot {name!r}: its plugin {eps[0].value} gives {path}, no file")
    return path


def load(name_or_path: str | os.PathLike) -> Robot:
    """Loads a robot: a built-in name (:data:`BUILTIN_ROBOTS`, e.g. ``"g1_shadow"``), a plugin's
    name (:data:`ROBOT_ENTRY_POINTS`), or the path of an MJCF (``.xml``) or URDF (``.urdf``)
    file.

    Raises:
        RobotModelError: the file is missing or cannot be read; the message says why.
    """
    if str(name_or_path) in BUILTIN_ROBOTS:
        path = _builtin_path(str(name_or_path))
        return Robot(_core.RobotModel.from_file(str(path)), str(name_or_path), path)
    path = Path(name_or_path)
    if not path.is_file():
        plugin = _plugin_path(str(name_or_path))
        if plugin is None:
            raise RobotModelError(
                f"{path}: no such file, and not a built-in robot (one of {BUILTIN_ROBOTS}) or a "
                f"plugin's ({ROBOT_ENTRY_POINTS})"
            )
        robot = load(plugin)
        robot.name = str(name_or_path)
        return robot
    if path.suffix.lower() == ".urdf":
        core = _core.RobotModel.from_string(_urdf_to_mjcf(path), str(path))
    else:
        core = _core.RobotModel.from_file(str(path))
    return Robot(core, path.stem, path)
