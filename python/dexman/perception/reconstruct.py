"""The object's mesh from an RGB-D recording, for demos without one: track the object against
the points seen so far, fuse its masked depth into a TSDF along the tracked poses, close the
sides the camera never saw, and extract a watertight triangle mesh by marching cubes.

Closing the unseen sides. From one camera the object's far side and underside are never seen;
a voxel there is neither observed by the TSDF nor carved as free space. The far side is taken
to be the near side mirrored about the vertical plane through the silhouette's rim (household
objects are mostly symmetric so; the mirror is dropped where the camera saw through it, and
given up when much of it contradicts what was seen). A voxel that was neither observed nor
carved is solid when it lies inside the convex hull of the seen and mirrored surface together
with that surface's projection onto the table plane (the table supports the object, so it
reaches down to the table wherever it was seen from above), and below the table everything is
empty. Concavities that the camera saw stay open; hidden concavities are filled.

Frames: the object frame has its z axis along the table's normal (up), its x axis along the
scene's forward direction, and its origin at the mesh's centroid; metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dexman import geom
from dexman.errors import DemoError
from dexman.perception.pose import thin, track_poses

__all__ = ["Reconstruction", "ReconstructionConfig", "reconstruct_object"]


@dataclass(frozen=True)
class ReconstructionConfig:
    """Settings of :func:`reconstruct_object` (lengths in metres)."""

    voxel: float | None = None
    """Voxel edge; default the object's seen extent over ``voxels_across``, within
    ``[min_voxel, max_voxel]``."""
    voxels_across: int = 40
    min_voxel: float = 0.0015
    max_voxel: float = 0.005
    trunc_voxels: float = 3.0
    """TSDF truncation in voxels."""
    model_spacing: float = 0.003
    """Spacing of the seen points the tracker refines against."""
    margin: float = 0.03
    """How far past the seen points the volume reaches."""
    mask_ring: int = 1
    """Pixels of each mask's border left out of the fusion (see :func:`_labels`)."""
    hole_ring: int = 4
    """Pixels without depth this close to a mask carve nothing (see :func:`_labels`)."""
    max_noise: float = 0.2
    """Refuse a reconstruction whose depth scatter about the mesh (robust σ) exceeds this
    fraction of the mesh's smallest extent; above half of it the mesh is kept and called
    coarse in a note."""
    symmetry: bool = True
    """Close the hidden far side by mirroring the near side about the vertical plane through
    the silhouette's rim (see :func:`_mirrored`); off: by the convex hull of the seen surface
    alone."""
    symmetry_conflict: float = 0.25
    """Give up the mirror when more than this share of the mirrored points fall where the
    camera saw free space (the object is not symmetric that way)."""
    max_spread: float = 1.3
    """Leave a frame out of the fusion when its masked points spread this many times wider
    than in the median frame (see :func:`_unbled`)."""
    passes: int = 2
    """1: poses from frame-to-model tracking only; 2: then tracked again against the first
    mesh and fused once more."""


@dataclass
class Reconstruction:
    """A reconstructed object."""

    vertices: np.ndarray
    """``(V, 3)`` object frame, metres."""
    faces: np.ndarray
    """``(F, 3)`` int64, outward-facing."""
    T_cam_obj: np.ndarray
    """``(T, 4, 4)`` object-to-camera of every frame."""
    confidence: np.ndarray
    """``(T,)`` fraction of the observed object points the pose explains."""
    voxel: float
    notes: list[str]


def _frame_axes(up: np.ndarray, forward: np.ndarray | None) -> np.ndarray:
    """``(3, 3)`` object axes in the camera frame as columns: x forward, z up."""
    if forward is None or abs(forward @ up) > 0.99:
        forward = np.array([0.0, 0.0, 1.0])
    x = forward - (forward @ up) * up
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(up, x), up], axis=1)


def _inlier_points(points: np.ndarray) -> np.ndarray:
    """Drops points far from the rest (mask bleed onto the table or the background): beyond
    three robust spreads of the median distance to the median point."""
    centre = np.median(points, axis=0)
    r = np.linalg.norm(points - centre, axis=1)
    med = np.median(r)
    mad = np.median(np.abs(r - med)) + 1e-9
    return points[r <= med + 3.0 * 1.4826 * mad + 0.005]


def _labels(masks, hand_masks, depth, ring: int, hole_ring: int) -> np.ndarray:
    """Per-pixel fusion labels: the object's masks less a ``ring``-pixel border, which is
    unknown (a mask that bleeds onto the table or a hand there would otherwise fuse that
    surface into the object's), the hands occluders, the rest background. Pixels without depth
    within ``hole_ring`` pixels of a mask are unknown too: sensors lose depth at the object's
    edges, and a mask a few pixels short of the object would otherwise carve the object's own
    border as seen-through space."""
    import cv2

    lab = np.zeros(depth.shape, np.uint8)
    if hand_masks is not None:
        lab[hand_masks] = geom.OCCLUDER
    kernel = np.ones((2 * ring + 1, 2 * ring + 1), np.uint8)
    near = np.ones((2 * hole_ring + 1, 2 * hole_ring + 1), np.uint8)
    for i, m in enumerate(masks):
        m8 = m.astype(np.uint8)
        if hole_ring:
            lab[i][(cv2.dilate(m8, near) > 0) & (depth[i] == 0)] = geom.OCCLUDER
        core = cv2.erode(m8, kernel) > 0 if ring else m
        lab[i][m & ~core] = geom.OCCLUDER
        lab[i][core] = geom.OBJECT
    return lab


def _inside_hull(points: np.ndarray, query: np.ndarray, tol: float) -> np.ndarray:
    from scipy.spatial import ConvexHull, QhullError

    try:
        hull = ConvexHull(points)
    except QhullError:
        return np.zeros(len(query), bool)
    A, b = hull.equations[:, :3], hull.equations[:, 3]
    out = np.ones(len(query), bool)
    for lo in range(0, len(query), 200_000):  # bounded memory on large grids
        q = query[lo : lo + 200_000]
        out[lo : lo + 200_000] = (q @ A.T + b <= tol).all(axis=1)
    return out


def _mesh(
    depth, labels, T_cam_obj, valid, K, seen, table_z, cfg, voxel
) -> tuple[np.ndarray, np.ndarray]:
    """Fuses the frames with ``valid`` poses and extracts the closed mesh (object frame)."""
    from skimage.measure import marching_cubes

    lo = seen.min(axis=0) - cfg.margin
    hi = seen.max(axis=0) + cfg.margin
    lo[2] = max(lo[2], table_z - 2 * voxel)
    dims = tuple(int(n) for n in np.ceil((hi - lo) / voxel).astype(int) + 1)
    trunc = cfg.trunc_voxels * voxel
    fz = geom.fuse_tsdf(depth[valid], labels[valid], T_cam_obj[valid], K, lo, voxel, dims, trunc)
    field = fz.tsdf.astype(np.float64)
    unknown = fz.weight == 0
    carved = fz.free > fz.weight
    field[carved] = 1.0
    centres = fz.centres(np.stack(np.meshgrid(*map(np.arange, dims), indexing="ij"), -1))
    # The seen surface (within half the band of the zero crossing) and its foot on the table.
    near = (fz.weight > 0) & (np.abs(fz.tsdf) < 0.5) & ~carved
    surface = centres[near]
    if len(surface) < 20:
        raise DemoError("object reconstruction: too little of the object's surface was seen")
    if cfg.symmetry:
        surface = np.vstack([surface, _mirrored(surface, carved, fz, T_cam_obj[valid], cfg)])
    foot = surface.copy()
    foot[:, 2] = table_z
    closed = unknown & (fz.free == 0)
    inside = _inside_hull(np.vstack([surface, foot]), centres[closed], 0.5 * voxel)
    fill = np.ones(closed.sum())
    fill[inside] = -1.0
    field[closed] = fill
    field[centres[..., 2] < table_z] = 1.0
    # A border of empty voxels, so that the surface is closed inside the volume.
    field = np.pad(field, 1, constant_values=1.0)
    if not (field < 0).any():
        raise DemoError("object reconstruction: no voxel was found inside the object")
    verts, faces, _, _ = marching_cubes(field, level=0.0, spacing=(voxel,) * 3)
    verts = verts + (lo - voxel)
    return _largest_component(verts, faces.astype(np.int64))


def _mirrored(surface, carved, fz, T_cam_obj, cfg) -> np.ndarray:
    """The seen surface ``(N, 3)`` mirrored about the object's vertical plane facing the
    camera, less the points the camera saw through; ``(0, 3)`` when the views surround the
    object or the mirror contradicts what was seen.

    The plane's normal is the mean horizontal direction from the object to the camera. Its
    offset is where the silhouette's rim lies: for an object symmetric about that plane
    (bottles, cans, boxes face on) the rim, where the view rays graze the surface, lies in the
    plane, so the far side is the near side mirrored. The offset is the median depth of the
    rim points: in each height slice of two voxels, the seen points farthest to either side."""
    none = np.zeros((0, 3))
    cams = -np.einsum("nji,nj->ni", T_cam_obj[:, :3, :3], T_cam_obj[:, :3, 3])
    toward = cams[:, :2] - surface[:, :2].mean(axis=0)
    toward /= np.linalg.norm(toward, axis=1, keepdims=True) + 1e-12
    mean = toward.mean(axis=0)
    if np.linalg.norm(mean) < 0.5:  # seen from around: nothing is hidden behind
        return none
    n = np.array([*mean / np.linalg.norm(mean), 0.0])
    lateral = np.array([-n[1], n[0], 0.0])
    h, u, s = surface[:, 2], surface @ lateral, surface @ n
    rim = []
    v = fz.voxel
    slab = np.floor(h / (2 * v))
    for z in np.unique(slab):
        sl = slab == z
        if sl.sum() < 4:
            continue
        us, ss = u[sl], s[sl]
        rim += [ss[np.argmin(us)], ss[np.argmax(us)]]
    if not rim:
        return none
    d = float(np.median(rim))
    mirror = surface - (2 * (s - d))[:, None] * n
    mirror = mirror[s > d]  # the near side's image; the far side seen already is kept as is
    idx = np.rint((mirror - fz.origin) / v).astype(np.int64)
    dims = np.array(carved.shape)
    ok = ((idx >= 0) & (idx < dims)).all(axis=1)
    seen_free = np.ones(len(mirror), bool)
    seen_free[ok] = carved[tuple(idx[ok].T)]
    if seen_free.mean() > cfg.symmetry_conflict:
        return none
    return mirror[~seen_free]


def _largest_component(verts, faces):
    import trimesh

    mesh = trimesh.Trimesh(verts, faces, process=True)
    parts = mesh.split(only_watertight=False)
    if len(parts) > 1:
        # Debris from mask bleed: keep the part enclosing most volume (an open part has none).
        with np.errstate(invalid="ignore", divide="ignore"):
            mesh = max(parts, key=lambda m: abs(m.volume) if m.is_watertight else 0.0)
    trimesh.repair.fix_normals(mesh)
    return np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)


def reconstruct_object(
    gray: np.ndarray,
    depth: np.ndarray,
    masks: np.ndarray,
    hand_masks: np.ndarray | None,
    K: np.ndarray,
    up: np.ndarray,
    table_offset: float,
    forward: np.ndarray | None,
    perception_cfg,
    cfg: ReconstructionConfig | None = None,
    hands: np.ndarray | None = None,
    hand_valid: np.ndarray | None = None,
) -> Reconstruction:
    """Reconstructs the object of an RGB-D recording and tracks it (module docstring).

    Args:
        gray: ``(T, H, W)`` uint8 frames.
        depth: ``(T, H, W)`` metres, 0 where missing (metric: its scale is the mesh's).
        masks: ``(T, H, W)`` bool object masks; ``hand_masks`` likewise or None.
        K: ``(3, 3)`` intrinsics.
        up: ``(3,)`` the table's unit normal towards the camera; ``table_offset`` its plane's
            ``up · x + offset = 0`` offset (camera frame, metres).
        forward: ``(3,)`` the scene's forward direction or None.
        perception_cfg: the :class:`~dexman.perception.PerceptionConfig` of the tracker.
        hands: ``(T, 2, 21, 3)`` camera-frame hand keypoints and ``hand_valid (T, 2)``, or
            None: a hand holding the object predicts its motion
            (:func:`~dexman.perception.pose.track_poses`).

    Raises:
        DemoError: the object is never seen well enough to reconstruct.
    """
    cfg = cfg or ReconstructionConfig()
    pc = perception_cfg
    n = len(depth)
    first = next((i for i in range(n) if masks[i].sum() >= pc.min_object_pixels), None)
    if first is None:
        raise DemoError("object reconstruction: the object is never visible in its masks")
    obs0 = geom.unproject_depth(depth[first], K, masks[first])
    if len(obs0) < pc.min_object_pixels:
        raise DemoError(
            f"object reconstruction: {len(obs0)} object pixels with depth in frame {first}"
        )
    obs0 = _inlier_points(obs0)
    R = _frame_axes(up, forward)
    T0 = np.eye(4)
    T0[:3, :3] = R
    T0[:3, 3] = obs0.mean(axis=0)
    Ti = np.linalg.inv(T0)
    seen0 = thin(obs0 @ Ti[:3, :3].T + Ti[:3, 3], cfg.model_spacing)
    # The table in the object frame: up · (R p + t) + offset = 0, and R's z column is up.
    table_z = -(up @ T0[:3, 3] + table_offset)
    held = {} if hands is None else {"hands": hands[first:], "hand_valid": hand_valid[first:]}
    poses, conf = track_poses(
        gray[first:], depth[first:], masks[first:], K, T0, seen0, pc, grow=cfg.model_spacing,
        **held,
    )  # fmt: skip
    T_cam_obj = np.concatenate([np.repeat(poses[:1], first, axis=0), poses])
    conf = np.concatenate([np.zeros(first), conf])
    notes = []
    extent = float(np.ptp(seen0, axis=0).max())
    voxel = cfg.voxel or float(np.clip(extent / cfg.voxels_across, cfg.min_voxel, cfg.max_voxel))
    labels = _labels(masks, hand_masks, depth, cfg.mask_ring, cfg.hole_ring)
    for p in range(cfg.passes):
        valid = conf >= pc.min_fitness
        if valid.sum() < 1:
            raise DemoError("object reconstruction: no frame has a pose that fits the depth")
        valid, bled = _unbled(depth, masks, K, T_cam_obj, valid, cfg.max_spread)
        seen = _seen_points(depth, masks, K, T_cam_obj, valid)
        verts, faces = _mesh(depth, labels, T_cam_obj, valid, K, seen, table_z, cfg, voxel)
        if p + 1 < cfg.passes:
            model = geom.sample_surface(verts, faces, pc.model_points, pc.seed)
            poses, c = track_poses(
                gray[first:], depth[first:], masks[first:], K, T_cam_obj[first], model, pc,
                **held,
            )  # fmt: skip
            T_cam_obj = np.concatenate([np.repeat(poses[:1], first, axis=0), poses])
            conf = np.concatenate([np.zeros(first), c])
    # The depth's scatter about the mesh: robust σ from the median distance (0.6745 σ for
    # normal noise), so that the points of a hand in a mask weigh little.
    dist = geom.closest_points_on_mesh(seen[::4], verts, faces).distance
    sigma = float(np.median(dist) / 0.6745)
    smallest = float(np.ptp(verts, axis=0).min())
    if sigma > cfg.max_noise * smallest:
        raise DemoError(
            f"object reconstruction: the depth scatters {sigma * 1000:.1f} mm (robust σ) about "
            f"an object {smallest * 1000:.0f} mm across at its thinnest, too noisy for a mesh "
            "(a camera this far, or a noisy sensor); give object.obj"
        )
    if sigma > 0.5 * cfg.max_noise * smallest:
        notes.append(
            f"object mesh: coarse: the depth scatters {sigma * 1000:.1f} mm about an object "
            f"{smallest * 1000:.0f} mm across"
        )
    # The origin at the mesh's centroid.
    c = verts.mean(axis=0)
    verts = verts - c
    T_cam_obj = T_cam_obj.copy()
    T_cam_obj[:, :3, 3] += T_cam_obj[:, :3, :3] @ c
    if bled:
        notes.append(
            f"object mesh: {bled} frames left out of the fusion, their masks larger than the "
            f"object's in the other frames by more than {cfg.max_spread - 1:.0%}"
        )
    notes.append(
        f"object mesh: reconstructed from depth ({int(valid.sum())} frames fused, "
        f"{voxel * 1000:.1f} mm voxels, {cfg.passes} passes)"
    )
    return Reconstruction(verts, faces, T_cam_obj, conf, voxel, notes)


def _unbled(depth, masks, K, T_cam_obj, valid, max_spread):
    """``(valid frames whose masked points spread no more than max_spread times the valid
    frames' median spread, how many were left out)``. The spread is the largest extent,
    object frame, of the points between their 2nd and 98th percentiles: a mask that bleeds
    onto what the object touches (a bin it is put into, a hand) makes the object look larger
    in those frames than in the others, and fused, the mesh grows by it."""
    spread = np.full(len(valid), np.nan)
    for i in np.flatnonzero(valid):
        p = geom.unproject_depth(depth[i], K, masks[i])
        if len(p) < 10:
            continue
        Ti = np.linalg.inv(T_cam_obj[i])
        q = p @ Ti[:3, :3].T + Ti[:3, 3]
        spread[i] = float(np.ptp(np.percentile(q, [2, 98], axis=0), axis=0).max())
    if np.isfinite(spread).sum() < 3:
        return valid, 0
    wide = np.isfinite(spread) & (spread > max_spread * np.nanmedian(spread))
    return valid & ~wide, int(wide.sum())


def _seen_points(depth, masks, K, T_cam_obj, valid, per_frame: int = 400) -> np.ndarray:
    """Object-frame points of the masked depth of the valid frames (a sample of each)."""
    rng = np.random.default_rng(0)
    out = []
    for i in np.flatnonzero(valid):
        p = geom.unproject_depth(depth[i], K, masks[i])
        if len(p) < 10:
            continue
        p = _inlier_points(p)
        p = p[rng.permutation(len(p))[:per_frame]]
        Ti = np.linalg.inv(T_cam_obj[i])
        out.append(p @ Ti[:3, :3].T + Ti[:3, 3])
    return np.vstack(out)
