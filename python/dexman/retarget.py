"""Human-to-robot motion retargeting (DexMan §3.3): wrists by IK, fingers by neural IK.

Input: human hand keypoints in the simulator frame, ``(T, 2, 21, 3)`` metres, hands ordered
``(left, right)``, joints in the 21-point MediaPipe/MANO order (wrist 0, MCPs 5/9/13/17, tips
4/8/12/16/20); NaN marks a frame where a hand was not detected.

1. Gaps are filled by linear interpolation in time (held constant before the first and after
   the last detection).
2. The human wrist frame: origin at the wrist, z from the wrist to the middle MCP (the fingers),
   x across the knuckles (ring MCP to index MCP: the little finger's metacarpal moves, these
   do not) towards the index side for the right hand and towards the little side for the left
   (the robot's palm frames are mirror images), y = z × x (the back of the hand);
   the palm side is -y, as on the robot. The same construction on the robot's own wrist and MCP
   keypoints differs from its wrist frame by a fixed rotation (about 10° on the G1-Shadow);
   that offset, measured once at the neutral pose, is removed from the human frames, which then
   are the IK targets of the robot wrists, after a Gaussian filter in time
   (``target_smoothing`` frames; rotations projected back onto SO(3)). The filter matters: a
   frame built from knuckles 2 cm apart turns by up to 0.5 rad between frames under 4 mm
   keypoint noise, and a 7-DoF arm that follows it swings its redundant joints by up to 4 rad
   in a frame (0.17 rad once filtered with 2 frames).
3. Human fingertips are expressed in the human wrist frame and rescaled to the robot hand's
   size by ``s = L_robot / L_human``, the wrist-to-middle-MCP length of the robot hand over the
   median of the human's over the sequence; the neural IK maps them to finger joints.
   The robot hand is not the human's: from the human's wrist frame, the Shadow thumb cannot
   reach where a human thumb opposes the fingers across an 8 cm box (its tip stops 4–6 cm short
   of the near side). So the wrist frame is then refitted to the hand as a whole: damped
   Gauss–Newton over a rigid correction of the wrist frame and the hand's finger joints
   together (from the neural IK's answer) matches the robot's keypoints (tips with weight 1;
   wrist and MCPs, the palm, with ``palm_weight``) to the human's rescaled ones
   (``wrist_fit_iterations`` steps, 0 for none). The fingers are solved exactly here, so only a
   tip they cannot reach moves the wrist (a fit that chased the network's few-millimetre error
   drifted by centimetres), and the palm points keep the wrist near the human's where the
   fingers alone would leave it free. The
   correction is filtered in time like the targets and stored as ``Reference.wrist_fit``; the
   corrected frames are the IK targets, the fingertip targets stay the human's.
4. Arm joints by damped-least-squares IK along the trajectory, each frame warm-started from the
   last frame (random restarts only for the first frame: a restart mid-sequence jumps to
   another elbow branch and back). An arm's joints in frames where its IK failed (an unreachable
   target) are interpolated from the converged frames around them, so the failure does not
   leak into its neighbours; then every joint is smoothed in time with a Gaussian filter
   (``smoothing`` frames, 0 for none) and clipped to its limits.
5. Forward kinematics of the result gives the per-frame errors stored in the reference.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import numpy as np

from dexman import _artifacts
from dexman import _rotations as rotations
from dexman import robot as robot_mod
from dexman.errors import InvalidInputError
from dexman.neural_ik import NeuralIK, NeuralIKConfig

__all__ = ["Reference", "human_wrist_frames", "retarget", "wrist_targets"]

WRIST, INDEX_MCP, MIDDLE_MCP, RING_MCP = 0, 5, 9, 13
TIPS = (4, 8, 12, 16, 20)


@dataclass
class Reference:
    """A retargeted motion: the robot's reference trajectory and how well it follows the human.

    Arrays are per frame ``T``; hands ``H`` in ``hands`` order; frames are the simulator's.
    """

    robot: str
    fps: float
    joint_names: list[str]
    hands: tuple[str, ...]
    q: np.ndarray
    """``(T, dof)`` joint positions (radians)."""
    wrist_targets: np.ndarray
    """``(T, H, 4, 4)`` the IK targets of the robot wrists: the human wrist frames refitted to
    the robot hand, ``human @ wrist_fit``."""
    tip_targets: np.ndarray
    """``(T, H, 5, 3)`` human fingertips rescaled to the robot hand, placed on the targets."""
    wrist_poses: np.ndarray
    """``(T, H, 4, 4)`` robot wrist frames reached by ``q``."""
    tip_positions: np.ndarray
    """``(T, H, 5, 3)`` robot fingertips reached by ``q``."""
    wrist_pos_error: np.ndarray
    """``(T, H)`` metres."""
    wrist_rot_error: np.ndarray
    """``(T, H)`` radians."""
    tip_error: np.ndarray
    """``(T, H, 5)`` metres, robot fingertip to its target."""
    ik_success: np.ndarray
    """``(T, H)`` bool: that hand's wrist IK met its tolerance (before smoothing)."""
    hand_scale: np.ndarray
    """``(H,)`` robot/human hand length ratio applied to the fingertips."""
    detected: np.ndarray
    """``(T, H)`` bool: the hand was detected in that frame (others were interpolated)."""
    wrist_fit: np.ndarray
    """``(T, H, 4, 4)`` the refit of each human wrist frame, in that frame (identity where the
    wrist was not refitted): how far the robot wrist sits from the human's to reach its tips."""

    _ARRAYS = (
        "q", "wrist_targets", "tip_targets", "wrist_poses", "tip_positions", "wrist_pos_error",
        "wrist_rot_error", "tip_error", "ik_success", "hand_scale", "detected", "wrist_fit",
    )  # fmt: skip

    def __len__(self) -> int:
        return len(self.q)

    def save(self, directory: str | os.PathLike) -> None:
        """Writes ``reference.npz`` and ``reference.json`` into ``directory``, atomically."""
        meta = {
            "robot": self.robot,
            "fps": self.fps,
            "joint_names": self.joint_names,
            "hands": list(self.hands),
        }
        _artifacts.save(directory, "reference", meta, {k: getattr(self, k) for k in self._ARRAYS})

    @classmethod
    def load(cls, directory: str | os.PathLike) -> Reference:
        meta, arrays = _artifacts.load(directory, "reference", "Reference")
        if "wrist_fit" not in arrays and "q" in arrays:
            # Saved before the wrist refit existed: its targets are the human frames as they are.
            arrays["wrist_fit"] = np.tile(np.eye(4), (len(arrays["q"]), len(meta["hands"]), 1, 1))
        missing = [k for k in cls._ARRAYS if k not in arrays]
        if missing:
            raise InvalidInputError(f"{directory}: not a saved Reference (no {missing})")
        return cls(
            robot=meta["robot"],
            fps=meta["fps"],
            joint_names=meta["joint_names"],
            hands=tuple(meta["hands"]),
            **{k: arrays[k] for k in cls._ARRAYS},
        )


def _neutral_human_hand(r: robot_mod.Robot, side: str) -> np.ndarray:
    """``(21, 3)`` keypoints at the robot hand's neutral wrist, MCPs and tips (the other joints
    between them), so the construction of the wrist frame applies to it."""
    q = r.neutral()
    h = r.hands.index(side)
    w = r.wrist_poses(q)[h, :3, 3]
    k = r.keypoints(q).positions[h]
    out = np.repeat(w[None], 21, axis=0)
    out[list(TIPS)] = k[:5]
    for mcp, name in ((INDEX_MCP, "index_mcp"), (MIDDLE_MCP, "middle_mcp"), (RING_MCP, "ring_mcp"),
                      (17, "little_mcp")):  # fmt: skip
        out[mcp] = k[robot_mod.KEYPOINTS.index(name)]
    for f, mcp in enumerate((INDEX_MCP, MIDDLE_MCP, RING_MCP, 17)):
        tip = TIPS[f + 1]
        for i, a in enumerate((1 / 3, 2 / 3), start=1):
            out[mcp + i] = out[mcp] + a * (out[tip] - out[mcp])
    out[1:4] = w + np.linspace(0.25, 0.75, 3)[:, None] * (out[4] - w)
    return out


def _fill_gaps(kp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Linear interpolation over frames where a hand is NaN; ``(filled, detected (T, H))``.
    A hand never detected stays NaN (it is idle); no hand at all is an error."""
    detected = np.isfinite(kp).all(axis=(2, 3))
    if not detected.any():
        raise InvalidInputError("hands: no hand is detected in any frame (all NaN)")
    out = kp.copy()
    t = np.arange(len(kp))
    for h in range(kp.shape[1]):
        ok = detected[:, h]
        if ok.all() or not ok.any():
            continue
        flat = kp[ok, h].reshape(ok.sum(), -1)
        out[:, h] = np.stack(
            [np.interp(t, t[ok], flat[:, c]) for c in range(flat.shape[1])], axis=1
        ).reshape(len(kp), 21, 3)
    return out, detected


def human_wrist_frames(keypoints: np.ndarray, sides: tuple[str, ...]) -> np.ndarray:
    """Wrist frames ``(T, H, 4, 4)`` of human hands ``(T, H, 21, 3)`` (see the module docstring
    for the axes). Raises when a hand is degenerate (wrist, knuckles on one point or line)."""
    z = keypoints[:, :, MIDDLE_MCP] - keypoints[:, :, WRIST]
    across = keypoints[:, :, INDEX_MCP] - keypoints[:, :, RING_MCP]
    sign = np.array([1.0 if s == "right" else -1.0 for s in sides])[None, :, None]
    across = across * sign
    zn = np.linalg.norm(z, axis=-1, keepdims=True)
    if (zn < 1e-6).any():
        raise InvalidInputError("hands: a wrist coincides with its middle MCP")
    z = z / zn
    x = across - np.sum(across * z, axis=-1, keepdims=True) * z
    xn = np.linalg.norm(x, axis=-1, keepdims=True)
    if (xn < 1e-6).any():
        raise InvalidInputError("hands: knuckles in line with the wrist; no palm orientation")
    x = x / xn
    y = np.cross(z, x)
    T = np.zeros((*keypoints.shape[:2], 4, 4))
    T[..., :3, 0], T[..., :3, 1], T[..., :3, 2] = x, y, z
    T[..., :3, 3] = keypoints[:, :, WRIST]
    T[..., 3, 3] = 1.0
    return T


def _smooth_frames(T: np.ndarray, sigma: float, outlier: float = 0.05) -> np.ndarray:
    """Rigid frames ``(T, H, 4, 4)`` filtered in time (``sigma`` frames): positions and rotation
    matrices averaged with Gaussian weights, the rotations projected back onto SO(3).

    A frame whose position is more than ``outlier`` metres from the median of the 7 frames
    around it (a detection glitch) gets no weight, so it does not leak into its neighbours;
    it is replaced by their average.
    """
    if sigma <= 0 or len(T) < 2:
        return T
    n, h = T.shape[:2]
    pos = T[..., :3, 3]
    idx = np.clip(np.arange(n)[:, None] + np.arange(-3, 4)[None], 0, n - 1)
    med = np.median(pos[idx], axis=1)  # (n, H, 3)
    w = (np.linalg.norm(pos - med, axis=-1) <= outlier).astype(float)  # (n, H)
    flat = T[..., :3, :].reshape(n, h, 12)
    num = _gaussian_smooth((flat * w[..., None]).reshape(n, -1), sigma).reshape(n, h, 12)
    den = _gaussian_smooth(w, sigma)[..., None]
    avg = np.where(den > 1e-9, num / np.maximum(den, 1e-9), flat).reshape(n, h, 3, 4)
    U, _, Vt = np.linalg.svd(avg[..., :3])
    D = np.ones((n, h, 3))
    D[..., 2] = np.sign(np.linalg.det(U @ Vt))
    out = T.copy()
    out[..., :3, :3] = (U * D[..., None, :]) @ Vt
    out[..., :3, 3] = avg[..., 3]
    return out


def _gaussian_smooth(x: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian filter along axis 0 with edge values repeated (``sigma`` in frames)."""
    if sigma <= 0 or len(x) < 2:
        return x
    r = int(np.ceil(3 * sigma))
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    k /= k.sum()
    pad = np.concatenate([np.repeat(x[:1], r, 0), x, np.repeat(x[-1:], r, 0)])
    return np.stack([np.convolve(pad[:, c], k, mode="valid") for c in range(x.shape[1])], axis=1)


def wrist_targets(
    keypoints: Any, robot: str | robot_mod.Robot, target_smoothing: float = 2.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The robot wrists' IK targets before their refit to the hand (steps 1–2 of the module
    docstring): human keypoints ``(T, 2, 21, 3)`` (simulator frame, NaN where not detected) →
    ``(targets (T, H, 4, 4), keypoints (T, H, 21, 3), detected (T, H))``, the keypoints with
    their gaps filled. A hand never detected is idle: its target is the neutral wrist and its
    keypoints a stand-in hand of the robot's size, so that the steps after run unchanged."""
    r = robot if isinstance(robot, robot_mod.Robot) else robot_mod.load(robot)
    kp = np.asarray(keypoints, dtype=np.float64)
    if kp.ndim != 4 or kp.shape[1:] != (2, 21, 3) or len(kp) == 0:
        raise InvalidInputError(f"hands: expected shape (T, 2, 21, 3), got {kp.shape}")
    if np.isinf(kp).any():
        raise InvalidInputError("hands: contains inf (use NaN for frames without a detection)")
    if r.hands != robot_mod.HANDS:
        raise InvalidInputError(f"robot: needs both hands {robot_mod.HANDS}, has {r.hands}")
    kp, detected = _fill_gaps(kp)
    idle = ~detected.any(axis=0)
    sides = r.hands
    q_neutral = r.neutral()
    wrist0 = r.wrist_poses(q_neutral)
    for h in np.flatnonzero(idle):
        kp[:, h] = _neutral_human_hand(r, sides[h])
    targets = human_wrist_frames(kp, sides)

    # The wrist frame the keypoint construction gives on the robot itself, relative to its
    # wrist site: a fixed rotation to take off the human frames.
    kp0 = r.keypoints(q_neutral).positions
    own = np.repeat(wrist0[:, None, :3, 3], 21, axis=1)
    for name, idx in (("index_mcp", INDEX_MCP), ("middle_mcp", MIDDLE_MCP),
                      ("ring_mcp", RING_MCP)):  # fmt: skip
        own[:, idx] = kp0[:, robot_mod.KEYPOINTS.index(name)]
    offset = np.linalg.inv(wrist0) @ human_wrist_frames(own[None], sides)[0]  # (H, 4, 4)
    targets = _smooth_frames(targets @ np.linalg.inv(offset)[None], target_smoothing)
    targets[:, idle] = wrist0[idle]
    return targets, kp, detected


def retarget(
    track: Any,
    *,
    fps: float | None = None,
    robot: str | robot_mod.Robot = robot_mod.DEFAULT_ROBOT,
    smoothing: float = 1.0,
    target_smoothing: float = 2.0,
    wrist_fit_iterations: int = 10,
    palm_weight: float = 0.2,
    neural_ik: dict[str, NeuralIK] | None = None,
    neural_ik_config: NeuralIKConfig | None = None,
    log=None,
) -> Reference:
    """Retargets human hand motion to the robot (see the module docstring for each step).

    Args:
        track: ``(T, 2, 21, 3)`` human keypoints in the simulator frame, or an object with
            such an attribute ``hands`` (and ``fps``), e.g. a perceived hand–object track.
        fps: frame rate (default: ``track.fps``, else 30).
        robot: a :class:`~dexman.robot.Robot` or a name/path for :func:`~dexman.robot.load`.
        smoothing: Gaussian filter width in frames applied to the joint trajectory.
        target_smoothing: Gaussian filter width in frames applied to the human wrist frames.
        wrist_fit_iterations: rounds of the wrist refit to the whole hand (0: the IK targets are
            the human wrist frames as they are).
        palm_weight: weight of each palm point (wrist, four MCPs) in the refit, against 1 for
            each fingertip; larger keeps the wrist nearer the human's at the cost of the tips.
        neural_ik: trained networks by side; by default the cached ones
            (:meth:`NeuralIK.load_or_train`, trained on first use).
    """
    r = robot if isinstance(robot, robot_mod.Robot) else robot_mod.load(robot)
    kp = getattr(track, "hands", track)
    fps = float(fps if fps is not None else getattr(track, "fps", 30.0))
    kp = np.asarray(kp, dtype=np.float64)
    if kp.ndim != 4 or kp.shape[1:] != (2, 21, 3) or len(kp) == 0:
        raise InvalidInputError(f"hands: expected shape (T, 2, 21, 3), got {kp.shape}")
    if not fps > 0:
        raise InvalidInputError(f"fps: must be positive, got {fps}")
    if not (isinstance(wrist_fit_iterations, int | np.integer) and wrist_fit_iterations >= 0):
        raise InvalidInputError(
            f"wrist_fit_iterations: expected an integer ≥ 0, got {wrist_fit_iterations!r}"
        )
    if not (isinstance(palm_weight, int | float | np.floating) and np.isfinite(palm_weight)
            and palm_weight > 0):  # fmt: skip
        raise InvalidInputError(f"palm_weight: must be positive, got {palm_weight!r}")
    if np.isinf(kp).any():
        raise InvalidInputError("hands: contains inf (use NaN for frames without a detection)")
    if r.hands != robot_mod.HANDS:
        raise InvalidInputError(f"robot: needs both hands {robot_mod.HANDS}, has {r.hands}")
    targets, kp, detected = wrist_targets(kp, r, target_smoothing)
    idle = ~detected.any(axis=0)
    sides = r.hands
    q_neutral = r.neutral()
    wrist0 = r.wrist_poses(q_neutral)
    kp0 = r.keypoints(q_neutral).positions

    # Fingers: human tips in the wrist frame, rescaled, through the neural IK; the wrist frame
    # refitted to the whole hand.
    mcp0 = kp0[:, robot_mod.KEYPOINTS.index("middle_mcp")]
    robot_len = np.linalg.norm(mcp0 - wrist0[:, :3, 3], axis=-1)
    human_len = np.median(np.linalg.norm(kp[:, :, MIDDLE_MCP] - kp[:, :, WRIST], axis=-1), 0)
    scale = robot_len / human_len
    points = [*robot_mod.HUMAN_KEYPOINT_INDEX, WRIST]  # the robot's keypoints, then its wrist
    human_local = (
        np.einsum("thji,thkj->thki", targets[..., :3, :3], kp[:, :, points] - kp[:, :, None, WRIST])
        * scale[None, :, None, None]
    )  # (T, H, 10, 3)
    tip_targets = (
        np.einsum("thij,thkj->thki", targets[..., :3, :3], human_local[:, :, :5])
        + targets[..., None, :3, 3]
    )
    nets = neural_ik or {s: NeuralIK.load_or_train(r, s, neural_ik_config, log=log) for s in sides}
    q = np.tile(q_neutral, (len(kp), 1))
    fit = np.tile(np.eye(4), (*targets.shape[:2], 1, 1))
    weights = np.r_[np.ones(5), np.full(5, float(palm_weight))]
    for h, s in enumerate(sides):
        if idle[h]:
            continue
        q[:, nets[s].joints] = nets[s](human_local[:, h, :5])
        fit[:, h] = _fit_wrist(r, h, nets[s].layout, q, human_local[:, h], weights,
                               wrist_fit_iterations)  # fmt: skip
    if wrist_fit_iterations:
        fit = _smooth_frames(fit, target_smoothing)
        targets = targets @ fit
    tips_local = _apply(np.linalg.inv(targets), tip_targets)
    for h, s in enumerate(sides):
        if not idle[h]:
            q[:, nets[s].joints] = nets[s](tips_local[:, h])

    # Arms: IK along the trajectory; failed frames of an arm are bridged from its good ones.
    first = r.ik(targets[:1], q[0])
    ik = r.ik(targets, first.q[0], trajectory=True, restarts=0)
    frames = np.arange(len(q))
    for h, s in enumerate(sides):
        arm = r.arm_joints(s)
        q[:, arm] = ik.q[:, arm]
        ok = ik.hand_success[:, h]
        if ok.any() and not ok.all():
            for j in arm:
                q[~ok, j] = np.interp(frames[~ok], frames[ok], q[ok, j])
    q = np.clip(_gaussian_smooth(q, smoothing), r.limits[:, 0], r.limits[:, 1])

    wrist_poses = r.wrist_poses(q)
    tips = r.keypoints(q).positions[:, :, :5]
    rel = np.einsum("thji,thjk->thik", targets[..., :3, :3], wrist_poses[..., :3, :3])
    return Reference(
        robot=r.name,
        fps=fps,
        joint_names=list(r.joint_names),
        hands=sides,
        q=q,
        wrist_targets=targets,
        tip_targets=tip_targets,
        wrist_poses=wrist_poses,
        tip_positions=tips,
        wrist_pos_error=np.linalg.norm(wrist_poses[..., :3, 3] - targets[..., :3, 3], axis=-1),
        wrist_rot_error=rotations.angle(rel),
        tip_error=np.linalg.norm(tips - tip_targets, axis=-1),
        ik_success=ik.hand_success,
        hand_scale=scale,
        detected=detected,
        wrist_fit=fit,
    )


def _apply(T: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Rigid transforms ``(..., 4, 4)`` applied to points ``(..., K, 3)``."""
    return np.einsum("...ij,...kj->...ki", T[..., :3, :3], x) + T[..., None, :3, 3]


def _fit_wrist(r: robot_mod.Robot, h: int, layout, q: np.ndarray, target: np.ndarray,
               weights: np.ndarray, iterations: int) -> np.ndarray:  # fmt: skip
    """The rigid refit ``(T, 4, 4)`` of hand ``h``'s wrist frame that, with its finger joints
    solved along, best matches its keypoints and wrist to ``target (T, 10, 3)`` (human points
    in the human wrist frame, see :func:`_robot_hand_points`) under ``weights (10,)``.

    Damped Gauss–Newton over the refit and the hand's free finger joints together, from the
    identity and the finger joints in ``q (T, dof)``. Solving the fingers exactly (not by the
    network, whose few-millimetre error the wrist would otherwise chase) means only a tip the
    fingers cannot reach moves the wrist, against the palm points holding it in place.
    """
    n = len(q)
    q = q.copy()
    joints = layout.joints
    lim = r.limits[joints]
    lo, hi = lim[layout.free, 0], lim[layout.free, 1]
    R = np.tile(np.eye(3), (n, 1, 1))
    t = np.zeros((n, 3))
    sw = np.sqrt(weights)[None, :, None]
    nv = 6 + len(layout.free)
    for _ in range(iterations):
        W4 = r.wrist_poses(q)[:, h]
        a = _robot_hand_points(r, h, q, W4)  # (T, 10, 3)
        W = W4[:, :3, :3]
        Jw = r.keypoint_jacobians(q)[:, h, :, :3][..., joints]  # (T, 9, 3, 22) world
        Jl = np.einsum("tji,tkjn->tkin", W, Jw)  # in the wrist frame
        for j1, j2 in layout.tied:  # a follower joint moves with its leader
            Jl[..., j2] += Jl[..., j1]
        Jl = np.concatenate([Jl[..., layout.free], np.zeros((n, 1, 3, len(layout.free)))], 1)
        p = np.einsum("tij,tkj->tki", R, a) + t[:, None]
        res = (p - target) * sw
        J = np.zeros((n, 10, 3, nv))
        J[..., :3] = np.eye(3)
        J[..., 3:6] = -rotations.skew(p)
        J[..., 6:] = np.einsum("tij,tkjn->tkin", R, Jl)
        J = (J * sw[..., None]).reshape(n, 30, nv)
        res = res.reshape(n, 30)
        dx = _damped_step(J, res)
        # A joint at its limit that the step pushes further is held there, so the step is
        # taken by the wrist and the other joints instead of being lost to the clip.
        theta = q[:, joints[layout.free]]
        stuck = ((theta + dx[:, 6:] < lo) | (theta + dx[:, 6:] > hi)) & (
            (theta <= lo + 1e-6) | (theta >= hi - 1e-6)
        )
        if stuck.any():
            J[..., 6:] *= ~stuck[:, None, :]
            dx = _damped_step(J, res)
        dR = rotations.exp(dx[:, 3:6])
        R = dR @ R
        t = np.einsum("tij,tj->ti", dR, t) + dx[:, :3]
        free = q[:, joints[layout.free]] + dx[:, 6:]
        q[:, joints] = np.clip(layout.expand(free), lim[:, 0], lim[:, 1])
    out = np.tile(np.eye(4), (n, 1, 1))
    out[:, :3, :3], out[:, :3, 3] = R, t
    return out


def _damped_step(J: np.ndarray, res: np.ndarray) -> np.ndarray:
    """Per frame, the damped least-squares step ``(T, V)`` for Jacobians ``(T, K, V)`` and
    residuals ``(T, K)``."""
    A = np.einsum("tki,tkj->tij", J, J) + 1e-5 * np.eye(J.shape[-1])
    return -np.linalg.solve(A, np.einsum("tki,tk->ti", J, res)[..., None])[..., 0]


def _robot_hand_points(r: robot_mod.Robot, h: int, q: np.ndarray, W: np.ndarray) -> np.ndarray:
    """``(N, 10, 3)``: hand ``h``'s keypoints, then its wrist, in its own wrist frame ``W
    (N, 4, 4)`` (its world pose at ``q``)."""
    pts = np.concatenate([r.keypoints(q).positions[:, h], W[:, None, :3, 3]], axis=1)
    return _apply(np.linalg.inv(W), pts)
