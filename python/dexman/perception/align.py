"""Scene alignment (App. A.4): the camera frame turned into the simulator's, gravity from the
table plane, facing from the hips, the person's pelvis onto the robot's."""

from __future__ import annotations

import math

import numpy as np

from dexman import geom
from dexman.errors import DemoError

__all__ = ["align_scene", "facing", "table_plane", "table_points"]


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    v, c = np.cross(a, b), float(a @ b)
    if c < -1 + 1e-12:
        axis = np.cross(a, [1.0, 0, 0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0, 1.0, 0])
        axis /= np.linalg.norm(axis)
        return 2 * np.outer(axis, axis) - np.eye(3)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1 + c)


def align_scene(
    plane, hips_cam, pelvis_cam, object_centre_cam, cfg, notes, robot_pelvis
) -> tuple[np.ndarray, float]:
    """``T_sim_cam (4, 4)`` and the table height (m, simulator frame), App. A.4.

    Args:
        plane: the table's :class:`~dexman.geom.Plane` (camera frame, normal towards the
            camera) from :func:`table_plane`.
        hips_cam: ``(2, 3)`` left/right hip, or None (the person is then taken to face away
            from the camera).
        pelvis_cam: ``(3,)`` or None (the object is then put at a default workspace point).
        object_centre_cam: ``(3,)`` the object's first centre.
        cfg: the :class:`~dexman.perception.PerceptionConfig`.
        notes: list the assumptions made are appended to.
        robot_pelvis: ``(3,)`` the robot's pelvis, simulator frame: the person's goes there.
    """
    n, d = plane.normal, plane.offset
    R1 = _rotation_between(n, np.array([0.0, 0.0, 1.0]))
    if hips_cam is not None:
        right = R1 @ (hips_cam[1] - hips_cam[0])
        heading = right[:2]
        target = np.array([0.0, -1.0])
    else:
        notes.append("no hips: assumed the person faces away from the camera")
        heading = (R1 @ np.array([0.0, 0.0, 1.0]))[:2]
        target = np.array([1.0, 0.0])
    if np.linalg.norm(heading) < 1e-6:
        raise DemoError("scene: the hip vector is vertical; cannot find the facing direction")
    a = math.atan2(target[1], target[0]) - math.atan2(heading[1], heading[0])
    R2 = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1.0]])
    R = R2 @ R1
    if pelvis_cam is not None:
        t = np.asarray(robot_pelvis, float) - R @ pelvis_cam
    else:
        notes.append("no pelvis: the object placed at the robot's default workspace point")
        t = np.array([0.33, -0.15, 0.0]) - R @ object_centre_cam
        t[2] = 0.75 - (R @ (-d * n))[2]  # the table top at 0.75 m
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    obj = R @ object_centre_cam + t
    if abs(obj[1]) > 0.35:
        shift = obj[1] - math.copysign(0.3, obj[1])
        T[1, 3] -= shift
        notes.append(f"moved the scene {-shift:+.2f} m along y into the robot's workspace")
    plane_point = -d * n
    table_height = float((R @ plane_point + T[:3, 3])[2])
    return T, table_height


def table_points(depth0, mask0, hand_masks, K):
    """``(P, 3)`` camera-frame points of the first frame's depth ``(H, W)`` (m) off the object
    and the hands (their masks grown by 4 px)."""
    import cv2

    not_table = mask0 | (hand_masks[0] if hand_masks is not None else False)
    grown = cv2.dilate(not_table.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
    return geom.unproject_depth(depth0, K, ~grown)


MAX_PLANES = 4
"""Planes tried for the table, largest first: in a room the wall behind a table or the floor
can hold more of the depth than the table itself."""


def table_plane(depth0, mask0, hand_masks, K, cfg, notes=None):
    """The plane the object stands on (:class:`~dexman.geom.RansacPlane`, camera frame, its
    normal towards the camera), or ``None`` with fewer than 50 :func:`table_points`.

    Up to :data:`MAX_PLANES` planes are fitted by RANSAC, each on the points the ones before
    left. The table is the one that has the object's points of the first frame (``mask0``)
    above it and nearest: a wall behind the object has them in front of it by the depth
    between them, a floor far above it, a surface in front of the object (a torso) behind
    it. The object's lowest points (the 2nd percentile of their height above a plane) are
    within a few centimetres of its table when it rests there. When no plane has the object
    above it (no object points), the largest plane is taken and ``notes`` says so."""
    pts = table_points(depth0, mask0, hand_masks, K)
    if len(pts) < 50:
        return None
    obj = geom.unproject_depth(depth0, K, mask0)
    planes, rest = [], pts
    for k in range(MAX_PLANES):
        if len(rest) < 50:
            break
        plane = geom.fit_plane_ransac(rest, cfg.table_threshold, seed=cfg.seed + k)
        if plane.inliers.sum() < max(50, 0.02 * len(pts)):
            break
        planes.append(plane)
        rest = rest[~plane.inliers]
    best, best_low = None, np.inf
    for plane in planes if len(obj) >= 10 else []:
        height = obj @ plane.normal + plane.offset
        above = (height > -2 * cfg.table_threshold).mean()
        low = float(np.percentile(height, 2))
        if above >= 0.9 and low < best_low:
            best, best_low = plane, low
    if best is None:
        if notes is not None:
            notes.append("table: no plane found under the object; the largest one taken")
        return planes[0]
    if best is not planes[0] and notes is not None:
        notes.append(
            f"table: the plane under the object, the {_ordinal(planes.index(best))} largest "
            f"(the largest has the object {_object_offset(obj, planes[0]):.2f} m from it)"
        )
    return best


def _ordinal(i: int) -> str:
    return ("2nd", "3rd")[i - 1] if i <= 2 else f"{i + 1}th"


def _object_offset(obj, plane) -> float:
    return float(np.median(obj @ plane.normal + plane.offset))


def facing(up, demo):
    """The person's forward ``(3,)`` on the table (normal ``up``), camera frame: square to the
    hips of ``body.npz``, else the camera's viewing direction; ``None`` if undetermined."""
    body = demo.body()
    if body is not None:
        hips = np.nanmedian(body[0], axis=0)
        forward = np.cross(up, hips[1] - hips[0])
    else:
        forward = np.array([0.0, 0.0, 1.0]) - up * up[2]
    norm = np.linalg.norm(forward)
    return forward / norm if norm > 1e-9 else None


# ------------------------------------------------------------------------------ perceive
