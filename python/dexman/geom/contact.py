"""Contact priors between human hand keypoints and object vertices (``dexman_geom::contact``,
DexMan §3.4)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from dexman import _core
from dexman.errors import InvalidInputError
from dexman.geom._checks import _faces, _floats

__all__ = ["ContactPairs", "contact_pairs", "dense_vertices"]


@dataclass(frozen=True, eq=False)
class ContactPairs:
    """Human keypoint–object vertex pairs within threshold (DexMan §3.4), as columns of equal
    length sorted by ``(frame, keypoint, object)``."""

    frame: np.ndarray
    """``(P,)`` int64 frame index ``t``."""
    keypoint: np.ndarray
    """``(P,)`` int64 keypoint index ``j``."""
    object: np.ndarray
    """``(P,)`` int64 object index ``o``."""
    vertex: np.ndarray
    """``(P,)`` int64 index of the closest vertex of object ``o`` (object frame)."""
    distance: np.ndarray
    """``(P,)`` keypoint–vertex distance, metres."""

    def __len__(self) -> int:
        return len(self.frame)

    def to_dict(self) -> dict[str, np.ndarray]:
        """The columns by name (e.g. for a pyarrow table or ``np.savez``)."""
        return {k: getattr(self, k) for k in ("frame", "keypoint", "object", "vertex", "distance")}


def dense_vertices(vertices: Any, faces: Any, spacing: float) -> np.ndarray:
    """The mesh's vertices after subdividing every edge longer than ``spacing`` (metres), for
    :func:`contact_pairs` on a coarse mesh.

    Args:
        vertices: ``(V, 3)`` mesh vertices, any frame.
        faces: ``(F, 3)`` integer vertex indices.
        spacing: the longest edge wanted, metres.

    Returns:
        ``(V', 3)`` in the same frame, the original vertices first; a mesh already that fine
        is returned as it is.
    """
    import trimesh.remesh

    v = _floats(vertices, "vertices", ("V", 3))
    f = _faces(faces)
    if f.size and (f.min() < 0 or f.max() >= len(v)):
        raise InvalidInputError(
            f"faces: indices must lie in [0, {len(v)}), got {f.min()}..{f.max()}"
        )
    if not (np.isfinite(spacing) and spacing > 0):
        raise InvalidInputError(f"spacing: must be positive, got {spacing}")
    edges = np.linalg.norm(v[f] - v[np.roll(f, 1, axis=1)], axis=-1)
    if edges.size == 0 or edges.max() <= spacing:
        return v
    iters = int(np.ceil(np.log2(edges.max() / spacing))) + 1
    dense, _ = trimesh.remesh.subdivide_to_size(v, f, spacing, max_iter=iters)
    return np.asarray(dense, float)


def contact_pairs(keypoints: Any, objects: Any, poses: Any, thresholds: Any) -> ContactPairs:
    """Offline contact-prior extraction (DexMan §3.4).

    For every keypoint ``j`` at frame ``t`` and every object ``o``, finds the vertex of ``o``
    closest to the keypoint, and keeps the pair when their distance is at most ``τ_j``.

    Args:
        keypoints: ``(T, J, 3)`` human hand keypoints, world frame, metres.
        objects: sequence of ``O`` arrays ``(V_o, 3)``, each object's vertices in its own frame.
            The nearest vertex stands for the nearest surface point only when the vertices
            are dense: subdivide a coarse mesh first (:func:`dense_vertices`; the
            8 corners of a box leave a fingertip on a face's middle with no vertex near it).
        poses: ``(T, O, 4, 4)`` object-to-world poses ``T_world_obj``.
        thresholds: ``(J,)`` per-keypoint thresholds ``τ_j`` in metres (e.g. 0.03 for
            fingertips, 0.05 for palm keypoints), or one scalar for all.

    Returns:
        :class:`ContactPairs`.
    """
    kp = _floats(keypoints, "keypoints", ("T", "J", 3))
    try:
        if isinstance(objects, np.ndarray) and objects.dtype != object:
            objects = [objects] if objects.ndim == 2 else list(objects)
        objs = [_floats(o, f"objects[{i}]", ("V", 3)) for i, o in enumerate(objects)]
    except TypeError as exc:
        raise InvalidInputError(f"objects: expected a sequence of (V, 3) arrays ({exc})") from exc
    if not objs:
        raise InvalidInputError("objects: is empty; at least one object is needed")
    pz = _floats(poses, "poses", (kp.shape[0], len(objs), 4, 4))
    th = np.asarray(thresholds)
    if th.ndim == 0:
        th = np.broadcast_to(th, (kp.shape[1],))
    th = _floats(th, "thresholds", (kp.shape[1],))
    return ContactPairs(*_core.contact_pairs(kp, objs, pz, th))
