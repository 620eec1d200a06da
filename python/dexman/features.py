"""The features of a skill episode as LeRobot declares them: 1-D, with a name per dimension,
and nothing constant by construction.

Poses are stored as position and quaternion, 7 values each: ``x, y, z`` (metres) then ``qw, qx,
qy, qz`` (scalar first, unit norm). Within an episode the quaternion stays on one hemisphere
(its sign follows the previous frame's, starting with ``qw >= 0``), so the values are
continuous; ``q`` and ``-q`` are the same rotation. A 4×4 matrix would carry four constant
dimensions per pose (its last row), whose zero std turns into NaN under normalisation.

=============================  ==========================================================
``observation.state``          joint positions (rad), named by joint
``observation.velocity``       joint velocities (rad/s)
``action``                     PD joint targets (rad)
``observation.object_pose``    each object's pose, world frame: ``object_<o>.<x..qz>``
``observation.wrist_pose``     each wrist's pose, world frame: ``<side>_wrist.<x..qz>``
``observation.keypoints``      the robot's keypoints, world frame: ``<site>.<x, y, z>``
``observation.environment_     what LeRobot's state policies read besides the robot's joints:
state``                        each object's pose and where the demo wants it at this frame,
                               ``object_<o>.<x..qz>`` then ``target_<o>.<x..qz>``
``reference.q``                the retargeted joint positions at the episode's frames
``reference.object_pose``      the reference object poses (as the observed ones)
``reference.human_keypoints``  the human keypoints: ``<side>.<keypoint>.<x, y, z>``
``reference.human_valid``      whether each hand was seen: ``left``, ``right``
``next.reward``, ``reward.*``  the step reward and each of its terms
``next.done``                  true at the episode's last frame
=============================  ==========================================================
"""

from __future__ import annotations

import numpy as np

from dexman import _rotations
from dexman.errors import InvalidInputError

__all__ = ["POSE_NAMES", "from_episode", "pose7", "poses4x4"]

POSE_NAMES = ("x", "y", "z", "qw", "qx", "qy", "qz")
XYZ = ("x", "y", "z")
SIDES = ("left", "right")


def pose7(T: np.ndarray) -> np.ndarray:
    """``(L, ..., 4, 4)`` poses over ``L`` frames → ``(L, ..., 7)``: position, then the
    quaternion ``(w, x, y, z)`` kept on one hemisphere along the frames."""
    T = np.asarray(T, float)
    if T.shape[-2:] != (4, 4) or T.ndim < 3:
        raise InvalidInputError(f"poses: expected (L, ..., 4, 4), got {T.shape}")
    lead = T.shape[:-2]
    flat = T.reshape(lead[0], -1, 4, 4)
    q = _rotations.quat_wxyz(flat[..., :3, :3])
    q[0] *= np.where(q[0, :, :1] < 0, -1.0, 1.0)
    for t in range(1, len(q)):  # sign continuity frame to frame
        q[t] *= np.where(np.sum(q[t] * q[t - 1], axis=-1, keepdims=True) < 0, -1.0, 1.0)
    return np.concatenate([flat[..., :3, 3], q], axis=-1).reshape(*lead, 7)


def poses4x4(p: np.ndarray) -> np.ndarray:
    """The inverse of :func:`pose7`: ``(..., 7)`` → ``(..., 4, 4)``."""
    p = np.asarray(p, float)
    if p.shape[-1] != 7:
        raise InvalidInputError(f"poses: expected (..., 7), got {p.shape}")
    flat = p.reshape(-1, 7)
    T = np.tile(np.eye(4), (len(flat), 1, 1))
    T[:, :3, :3] = _rotations.matrix_wxyz(flat[:, 3:])
    T[:, :3, 3] = flat[:, :3]
    return T.reshape(*p.shape[:-1], 4, 4)


def _pose_names(prefixes: list[str]) -> list[str]:
    return [f"{p}.{c}" for p in prefixes for c in POSE_NAMES]


def from_episode(
    columns: dict[str, np.ndarray],
    joint_names: list[str],
    keypoint_names: list[str] | None = None,
    human_keypoint_names: list[str] | None = None,
) -> tuple[dict[str, np.ndarray], dict[str, list[str]]]:
    """A rollout's columns (:class:`dexman.stages.evaluate.Evaluation` episodes: poses as
    ``(L, n, 4, 4)``, keypoints as ``(L, n, 3)``) → ``(frames, names)``: every feature
    ``(L, D)`` (or ``(L,)`` for a scalar) with its ``D`` names.

    Unknown columns are flattened per frame and named ``<feature>_<i>``."""
    out: dict[str, np.ndarray] = {}
    names: dict[str, list[str]] = {}
    for key, a in columns.items():
        a = np.asarray(a)
        L = len(a)
        if key in ("observation.state", "observation.velocity", "action", "reference.q"):
            if a.shape[1:] != (len(joint_names),):
                raise InvalidInputError(
                    f"{key}: expected (L, {len(joint_names)}) joint values, got {a.shape}"
                )
            out[key], names[key] = a, list(joint_names)
        elif key in ("observation.object_pose", "reference.object_pose"):
            out[key] = pose7(a).reshape(L, -1)
            names[key] = _pose_names([f"object_{o}" for o in range(a.shape[1])])
        elif key == "observation.wrist_pose":
            sides = list(SIDES) if a.shape[1] == 2 else [f"wrist_{k}" for k in range(a.shape[1])]
            out[key] = pose7(a).reshape(L, -1)
            names[key] = _pose_names([f"{s}_wrist" if s in SIDES else s for s in sides])
        elif key == "observation.keypoints":
            kn = keypoint_names or [f"keypoint_{j}" for j in range(a.shape[1])]
            out[key], names[key] = a.reshape(L, -1), [f"{k}.{c}" for k in kn for c in XYZ]
        elif key == "reference.human_keypoints":
            n = a.shape[2]
            hn = human_keypoint_names or [f"keypoint_{j}" for j in range(n)]
            out[key] = a.reshape(L, -1)
            names[key] = [f"{s}.{k}.{c}" for s in SIDES[: a.shape[1]] for k in hn for c in XYZ]
        elif key == "reference.human_valid":
            out[key], names[key] = a.astype(bool), list(SIDES[: a.shape[1]])
        elif a.ndim == 1:
            out[key], names[key] = a, [key.split(".", 1)[-1]]
        else:
            flat = a.reshape(L, -1)
            out[key], names[key] = flat, [f"{key}_{i}" for i in range(flat.shape[1])]
        if out[key].ndim == 2 and out[key].shape[1] != len(names[key]):
            raise InvalidInputError(f"{key}: {out[key].shape[1]} values, {len(names[key])} names")
    if "observation.object_pose" in out and "reference.object_pose" in out:
        # ACT and diffusion take a state input only beside an image or this key. The object
        # alone does not say where in the motion a frame is (a lift and a put-down pass the
        # same poses); the demo's target for the frame does, as the residual policy's
        # observation has it.
        key = "observation.environment_state"
        out[key] = np.concatenate([out["observation.object_pose"], out["reference.object_pose"]], 1)
        names[key] = names["observation.object_pose"] + [
            n.replace("object_", "target_", 1) for n in names["reference.object_pose"]
        ]
    return out, names
