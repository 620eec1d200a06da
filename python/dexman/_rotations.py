"""The rotation helpers of the numpy code: rotation vectors, angles, quaternions ``(w, x, y,
z)`` and slerp, in one place."""

from __future__ import annotations

import numpy as np


def skew(v: np.ndarray) -> np.ndarray:
    """``(..., 3)`` → ``(..., 3, 3)`` with ``skew(v) @ u = v × u``."""
    v = np.asarray(v, dtype=np.float64)
    out = np.zeros((*v.shape, 3))
    out[..., 0, 1], out[..., 0, 2], out[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    return out - np.swapaxes(out, -1, -2)


def exp(w: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` of rotation vectors ``(..., 3)`` (radians, Rodrigues);
    the identity for a zero vector."""
    w = np.asarray(w, dtype=np.float64)
    th = np.linalg.norm(w, axis=-1, keepdims=True)
    K = skew(w / np.maximum(th, 1e-12))
    s, c = np.sin(th)[..., None], np.cos(th)[..., None]
    return np.eye(3) + s * K + (1 - c) * K @ K


def log(R: np.ndarray) -> np.ndarray:
    """Rotation vectors ``(..., 3)`` (radians) of rotation matrices ``(..., 3, 3)``; the
    inverse of :func:`exp`."""
    from scipy.spatial.transform import Rotation

    R = np.asarray(R, dtype=np.float64)
    return Rotation.from_matrix(R.reshape(-1, 3, 3)).as_rotvec().reshape(*R.shape[:-2], 3)


def angle(R: np.ndarray) -> np.ndarray:
    """The angles ``(...)`` (radians, in ``[0, π]``) of rotation matrices ``(..., 3, 3)``."""
    tr = np.trace(np.asarray(R, dtype=np.float64), axis1=-2, axis2=-1)
    return np.arccos(np.clip((tr - 1) / 2, -1, 1))


def quat_wxyz(R: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(..., 4)`` as ``(w, x, y, z)`` of rotation matrices ``(..., 3, 3)``
    (either sign; see :func:`dexman.features.pose7` for one hemisphere along frames)."""
    from scipy.spatial.transform import Rotation

    R = np.asarray(R, dtype=np.float64)
    xyzw = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_quat()
    return np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=1).reshape(*R.shape[:-2], 4)


def matrix_wxyz(q: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` of quaternions ``(..., 4)`` as ``(w, x, y, z)`` (not
    necessarily of unit norm: they are normalised)."""
    from scipy.spatial.transform import Rotation

    q = np.asarray(q, dtype=np.float64)
    flat = q.reshape(-1, 4)
    return Rotation.from_quat(flat[:, [1, 2, 3, 0]]).as_matrix().reshape(*q.shape[:-1], 3, 3)


def slerp(R0: np.ndarray, R1: np.ndarray, a: np.ndarray) -> np.ndarray:
    """``(N, 3, 3)`` rotations a fraction ``a (N,)`` of the way from ``R0`` to ``R1`` along
    the shorter arc: ``R0 exp(a log(R0ᵀ R1))``, the slerp of their quaternions."""
    if len(a) == 0:
        return np.array(R0, dtype=np.float64, copy=True)
    rel = log(np.swapaxes(R0, -1, -2) @ R1)
    return R0 @ exp(rel * np.asarray(a)[:, None])
