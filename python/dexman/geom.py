"""Geometry tools: nearest neighbours, closest points on meshes, contact priors, rigid
registration, plane fitting, ICP, rasterisation, pose metrics and depth alignment.

Every function takes array-likes, checks their shapes and dtypes here (raising
:class:`~dexman.errors.InvalidInputError`, a ``ValueError``, that names the argument), converts
them to C-contiguous float64 (int64 for face indices, bool for masks) and calls the compiled
core with the GIL released. Non-finite values, degenerate geometry and out-of-range indices are
caught in the core and raise :class:`~dexman.errors.DexmanError` subclasses.

Conventions:

* Units are metres and radians.
* A pose ``T`` is a 4×4 homogeneous matrix ``[[R, t], [0, 1]]`` mapping points of its source
  frame into its target frame, e.g. ``T_world_obj @ [p_obj, 1] = [p_world, 1]``. Poses are
  checked to be rigid (``RᵀR = I`` and ``det R = 1`` to 1e-6).
* Cameras follow OpenCV: x right, y down, z forward; ``K = [[fx, s, cx], [0, fy, cy], [0, 0,
  1]]``; pixel ``(row v, column u)`` samples image coordinates ``(u, v)`` at its centre.
* Depth images hold camera-frame z in metres, 0 where there is no depth.

The number of worker threads is ``DEXMAN_NUM_THREADS`` (default: all cores), or
:func:`set_num_threads`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from dexman import _core
from dexman.errors import DegenerateGeometryError, InvalidInputError

__all__ = [
    "ClosestPoints",
    "ContactPairs",
    "FailureRate",
    "IcpResult",
    "TemporalStability",
    "add",
    "add_s",
    "affine_align",
    "align_first_frame",
    "auc",
    "closest_points_on_mesh",
    "contact_pairs",
    "estimate_normals",
    "failure_rate",
    "fit_plane",
    "fit_plane_ransac",
    "get_num_threads",
    "hand_width_scale",
    "icp",
    "kabsch",
    "kabsch_batch",
    "kabsch_ransac",
    "mask_iou",
    "nearest_vertices",
    "rasterize",
    "set_num_threads",
    "silhouette",
    "temporal_stability",
    "umeyama",
    "umeyama_batch",
    "unproject_depth",
    "vsd",
]

Shape = tuple[int | str, ...]


def _fmt(shape: Shape) -> str:
    return "(" + ", ".join(str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"


def _array(x: Any, name: str, shape: Shape, kinds: str, dtype: Any) -> np.ndarray:
    """``x`` as a C-contiguous array of ``dtype``; ``shape`` has ints for fixed sizes and
    names for free ones; ``kinds`` are the accepted numpy dtype kinds."""
    try:
        a = np.asarray(x)
    except Exception as exc:  # ragged lists, objects that are not arrays
        raise InvalidInputError(f"{name}: cannot be read as an array ({exc})") from exc
    if a.dtype.kind not in kinds:
        raise InvalidInputError(f"{name}: unsupported dtype {a.dtype}")
    if a.ndim != len(shape) or any(
        isinstance(s, int) and s != d for s, d in zip(shape, a.shape, strict=False)
    ):
        raise InvalidInputError(f"{name}: expected shape {_fmt(shape)}, got {a.shape}")
    return np.ascontiguousarray(a, dtype=dtype)


def _floats(x: Any, name: str, shape: Shape) -> np.ndarray:
    return _array(x, name, shape, "fiu", np.float64)


def _faces(x: Any, name: str = "faces") -> np.ndarray:
    return _array(x, name, ("F", 3), "iu", np.int64)


def _masks(x: Any, name: str, shape: Shape) -> np.ndarray:
    a = _array(x, name, shape, "biu", None)
    return np.ascontiguousarray(a != 0) if a.dtype != np.bool_ else a


_INT_MAX = 2**63 - 1


def _positive_int(x: Any, name: str, upper: int = _INT_MAX) -> int:
    if isinstance(x, bool) or not isinstance(x, int | np.integer) or not 0 < x <= upper:
        raise InvalidInputError(f"{name}: expected an integer in [1, {upper}], got {x!r}")
    return int(x)


def _nonneg_int(x: Any, name: str, upper: int = _INT_MAX) -> int:
    if isinstance(x, bool) or not isinstance(x, int | np.integer) or not 0 <= x <= upper:
        raise InvalidInputError(f"{name}: expected an integer in [0, {upper}], got {x!r}")
    return int(x)


def _float(x: Any, name: str) -> float:
    """A finite real number; range checks are the kernel's."""
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise InvalidInputError(f"{name}: expected a real number, got {x!r}") from None
    if not np.isfinite(v):
        raise InvalidInputError(f"{name}: must be finite, got {v}")
    return v


def _poses(x: Any, name: str) -> np.ndarray:
    return _floats(x, name, ("L", 4, 4))


# --------------------------------------------------------------------------- threads


def set_num_threads(n: int | None) -> None:
    """Sets the number of worker threads of the geometry kernels (``None``: back to
    ``DEXMAN_NUM_THREADS`` or all cores)."""
    _core.set_num_threads(None if n is None else _positive_int(n, "n", 4096))


def get_num_threads() -> int:
    """Number of worker threads the geometry kernels use."""
    return _core.get_num_threads()


# --------------------------------------------------------------------------- queries


def nearest_vertices(points: Any, vertices: Any) -> tuple[np.ndarray, np.ndarray]:
    """Nearest vertex to each query point, by a k-d tree.

    Args:
        points: ``(N, 3)`` query points.
        vertices: ``(V, 3)`` points to search, ``V >= 1``, same frame as ``points``.

    Returns:
        ``index (N,)`` int64 into ``vertices`` and ``distance (N,)`` float64 in the units of
        the input (metres). Between equidistant vertices either may be returned.
    """
    return _core.nearest_vertices(
        _floats(points, "points", ("N", 3)), _floats(vertices, "vertices", ("V", 3))
    )


class ClosestPoints(NamedTuple):
    """Closest surface points of :func:`closest_points_on_mesh`, one row per query."""

    points: np.ndarray
    """``(N, 3)`` closest points on the surface, mesh frame."""
    distance: np.ndarray
    """``(N,)`` distance from the query to its closest point (also from inside the mesh)."""
    triangle: np.ndarray
    """``(N,)`` int64 index of the face the closest point lies on."""
    normal: np.ndarray
    """``(N, 3)`` unit normal of that face, by its winding (right-hand rule)."""


def closest_points_on_mesh(points: Any, vertices: Any, faces: Any) -> ClosestPoints:
    """Closest point on a triangle mesh's surface to each query point (parry's BVH projection).

    Args:
        points: ``(N, 3)`` query points, mesh frame.
        vertices: ``(V, 3)`` mesh vertices.
        faces: ``(F, 3)`` integer vertex indices, ``F >= 1``. Zero-area faces are skipped: on
            a mesh their closest points lie on edges that neighbouring faces share, but a query
            nearest to an isolated zero-area face gets the closest proper face instead. A mesh
            with only zero-area faces raises :class:`DegenerateGeometryError`.

    Returns:
        :class:`ClosestPoints` ``(points, distance, triangle, normal)``.
    """
    return ClosestPoints(
        *_core.closest_points_on_mesh(
            _floats(points, "points", ("N", 3)),
            _floats(vertices, "vertices", ("V", 3)),
            _faces(faces),
        )
    )


@dataclass(frozen=True)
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
    if isinstance(objects, np.ndarray) and objects.dtype != object:
        objects = [objects] if objects.ndim == 2 else list(objects)
    try:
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


# --------------------------------------------------------------------------- registration


def kabsch(P: Any, Q: Any, weights: Any = None) -> np.ndarray:
    """Rigid transform ``T`` minimising ``Σ w_i |T p_i − q_i|²`` (Kabsch/Arun, reflection-safe).

    Args:
        P: ``(N, 3)`` source points, ``N >= 3``, not all on a line.
        Q: ``(N, 3)`` corresponding target points.
        weights: optional ``(N,)`` non-negative weights (not all zero).

    Returns:
        ``(4, 4)`` transform with ``T @ [p, 1] ≈ [q, 1]``.

    Raises:
        DegenerateGeometryError: fewer than 3 points, or collinear/coincident points.
    """
    p = _floats(P, "P", ("N", 3))
    w = None if weights is None else _floats(weights, "weights", (p.shape[0],))
    return _core.kabsch(p, _floats(Q, "Q", (p.shape[0], 3)), w)


def umeyama(P: Any, Q: Any, weights: Any = None) -> tuple[np.ndarray, float]:
    """Similarity ``x ↦ s R x + t`` minimising ``Σ w_i |s R p_i + t − q_i|²`` (Umeyama 1991).

    Returns:
        ``T (4, 4)`` = ``[[s R, t], [0, 1]]`` and the scale ``s``.
    """
    p = _floats(P, "P", ("N", 3))
    w = None if weights is None else _floats(weights, "weights", (p.shape[0],))
    return _core.umeyama(p, _floats(Q, "Q", (p.shape[0], 3)), w)


def kabsch_ransac(
    P: Any,
    Q: Any,
    threshold: float = 0.01,
    *,
    max_iterations: int = 1000,
    confidence: float = 0.999,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """Kabsch robust to wrong correspondences (e.g. point tracks that jumped).

    RANSAC over minimal 3-point samples scored by the number of inliers (``|T p − q| <=
    threshold``), stopping once a sample is outlier-free with probability ``confidence``; then
    Kabsch refits on the inliers until they stop changing. Deterministic for a ``seed``.

    Returns:
        ``T (4, 4)`` and ``inliers (N,)`` bool.
    """
    p = _floats(P, "P", ("N", 3))
    return _core.kabsch_ransac(
        p,
        _floats(Q, "Q", (p.shape[0], 3)),
        _float(threshold, "threshold"),
        _positive_int(max_iterations, "max_iterations"),
        _float(confidence, "confidence"),
        _nonneg_int(seed, "seed"),
    )


def _register_batch(P, Q, weights, with_scale, on_degenerate):
    if on_degenerate not in ("raise", "nan"):
        raise InvalidInputError(f"on_degenerate: expected 'raise' or 'nan', got {on_degenerate!r}")
    p = _floats(P, "P", ("B", "N", 3))
    q = _floats(Q, "Q", p.shape)
    w = None if weights is None else _floats(weights, "weights", p.shape[:2])
    T, scale, errors = _core.register_batch(p, q, w, with_scale)
    if on_degenerate == "raise":
        for msg in errors:
            if msg is not None:
                cls = DegenerateGeometryError if "degenerate" in msg else InvalidInputError
                raise cls(msg)
    return T, scale


def kabsch_batch(
    P: Any, Q: Any, weights: Any = None, *, on_degenerate: str = "raise"
) -> np.ndarray:
    """:func:`kabsch` for each of ``B`` frames, in parallel.

    Args:
        P, Q: ``(B, N, 3)`` corresponding points per frame.
        weights: optional ``(B, N)``.
        on_degenerate: ``"raise"`` to raise for the first bad frame (the message names it), or
            ``"nan"`` to return NaN transforms for bad frames and go on.

    Returns:
        ``(B, 4, 4)`` transforms.
    """
    return _register_batch(P, Q, weights, False, on_degenerate)[0]


def umeyama_batch(
    P: Any, Q: Any, weights: Any = None, *, on_degenerate: str = "raise"
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`umeyama` for each of ``B`` frames: ``T (B, 4, 4)`` and ``scale (B,)``."""
    return _register_batch(P, Q, weights, True, on_degenerate)


# --------------------------------------------------------------------------- planes


def fit_plane(
    points: Any,
    *,
    ransac_threshold: float | None = None,
    max_iterations: int = 1000,
    confidence: float = 0.999,
    seed: int = 0,
) -> tuple[np.ndarray, float]:
    """Plane ``n · x + d = 0`` through ``points (N, 3)`` by SVD of the centred points.

    The normal is oriented so that the origin is on the positive side (``d >= 0``): for table
    points in a camera frame it points towards the camera, i.e. up. With ``ransac_threshold``
    (metres) the fit uses :func:`fit_plane_ransac` and ignores outliers.

    Returns:
        ``normal (3,)`` unit vector and ``offset`` ``d`` (metres).
    """
    if ransac_threshold is not None:
        n, d, _ = fit_plane_ransac(
            points,
            ransac_threshold,
            max_iterations=max_iterations,
            confidence=confidence,
            seed=seed,
        )
        return n, d
    return _core.fit_plane(_floats(points, "points", ("N", 3)))


def fit_plane_ransac(
    points: Any,
    threshold: float = 0.01,
    *,
    max_iterations: int = 1000,
    confidence: float = 0.999,
    seed: int = 0,
) -> tuple[np.ndarray, float, np.ndarray]:
    """RANSAC plane (3-point hypotheses, inlier count), refit by SVD on the inliers.

    Returns:
        ``normal (3,)``, ``offset`` (as :func:`fit_plane`) and ``inliers (N,)`` bool, the points
        within ``threshold`` metres of the refit plane.
    """
    return _core.fit_plane_ransac(
        _floats(points, "points", ("N", 3)),
        _float(threshold, "threshold"),
        _positive_int(max_iterations, "max_iterations"),
        _float(confidence, "confidence"),
        _nonneg_int(seed, "seed"),
    )


# --------------------------------------------------------------------------- ICP


class IcpResult(tuple):
    """``(T, fitness, rmse)`` from :func:`icp`, with ``iterations`` and ``converged``.

    ``T (4, 4)`` maps source points onto the target; ``fitness`` is the fraction of source
    points with a target point within ``max_correspondence_distance``; ``rmse`` the RMS
    point-to-point distance (metres) over those correspondences.
    """

    iterations: int
    converged: bool

    def __new__(cls, T, fitness, rmse, iterations, converged):
        self = super().__new__(cls, (T, fitness, rmse))
        self.iterations = iterations
        self.converged = converged
        return self

    @property
    def T(self) -> np.ndarray:
        return self[0]

    @property
    def fitness(self) -> float:
        return self[1]

    @property
    def rmse(self) -> float:
        return self[2]

    def __repr__(self) -> str:
        return (
            f"IcpResult(fitness={self.fitness:.4f}, rmse={self.rmse:.3e}, "
            f"iterations={self.iterations}, converged={self.converged})"
        )


def icp(
    source: Any,
    target: Any,
    init: Any = None,
    *,
    max_correspondence_distance: float = 0.02,
    max_iterations: int = 50,
    tolerance: float = 1e-7,
    target_normals: Any = None,
    normal_neighbours: int = 16,
) -> IcpResult:
    """Point-to-plane ICP aligning ``source (N, 3)`` onto ``target (M, 3)``.

    Each iteration pairs every transformed source point with its nearest target point (pairs
    farther than ``max_correspondence_distance`` metres are dropped) and solves the linearised
    point-to-plane least squares for a rotation and translation update; it stops when an update
    is below ``tolerance`` (radians and metres) or after ``max_iterations``.

    Args:
        init: initial source-to-target ``(4, 4)`` transform (identity if ``None``).
        target_normals: optional ``(M, 3)`` target normals; otherwise estimated by PCA over
            each target point's ``normal_neighbours`` nearest neighbours.

    Raises:
        ConvergenceError: no source point has a target point within the distance.
    """
    init = np.eye(4) if init is None else init
    s = _floats(source, "source", ("N", 3))
    t = _floats(target, "target", ("M", 3))
    n = None if target_normals is None else _floats(target_normals, "target_normals", t.shape)
    return IcpResult(
        *_core.icp(
            s,
            t,
            _floats(init, "init", (4, 4)),
            _float(max_correspondence_distance, "max_correspondence_distance"),
            _positive_int(max_iterations, "max_iterations"),
            _float(tolerance, "tolerance"),
            n,
            _positive_int(normal_neighbours, "normal_neighbours"),
        )
    )


def estimate_normals(points: Any, k: int = 16) -> np.ndarray:
    """Unit normals ``(N, 3)`` of a point cloud by PCA over each point's ``k`` nearest
    neighbours (sign arbitrary); zero where the neighbourhood is a line or a point."""
    return _core.estimate_normals(_floats(points, "points", ("N", 3)), _positive_int(k, "k"))


# --------------------------------------------------------------------------- rendering


def rasterize(
    vertices: Any, faces: Any, T: Any, K: Any, height: int, width: int
) -> tuple[np.ndarray, np.ndarray]:
    """Z-buffer rendering of a mesh into a pinhole camera.

    Args:
        vertices: ``(V, 3)`` mesh vertices, object frame.
        faces: ``(F, 3)`` vertex indices. Both windings are drawn.
        T: ``(4, 4)`` object-to-camera pose ``T_cam_obj``, or ``(L, 4, 4)`` for ``L`` frames
            rendered in parallel.
        K: ``(3, 3)`` intrinsics.
        height, width: image size in pixels.

    Returns:
        ``depth`` float64 (camera z, metres, perspective-correct; 0 where empty) and ``mask``
        bool, each ``(height, width)``, or ``(L, height, width)`` for a batch of poses.
        Triangles are clipped at ``z = 1 mm``.
    """
    v = _floats(vertices, "vertices", ("V", 3))
    t = np.asarray(T)
    t = _floats(t, "T", (4, 4)) if t.ndim == 2 else _floats(t, "T", ("L", 4, 4))
    return _core.rasterize(
        v,
        _faces(faces),
        t,
        _floats(K, "K", (3, 3)),
        _positive_int(height, "height"),
        _positive_int(width, "width"),
    )


def silhouette(vertices: Any, T: Any, K: Any, height: int, width: int) -> np.ndarray:
    """Silhouette ``(height, width)`` bool by vertex projection: every vertex in front of the
    camera marks its nearest pixel, then a 1-pixel cross-shaped dilation (the failure-rate
    metric's rendering, DexMan App. B)."""
    return _core.silhouette(
        _floats(vertices, "vertices", ("V", 3)),
        _floats(T, "T", (4, 4)),
        _floats(K, "K", (3, 3)),
        _positive_int(height, "height"),
        _positive_int(width, "width"),
    )


# --------------------------------------------------------------------------- metrics


def align_first_frame(T_pred: Any, T_gt: Any) -> np.ndarray:
    """The prediction moved rigidly so that its first frame equals the truth's (App. B):
    ``ΔR = R*_1 R_1ᵀ``, ``Δt = t*_1 − ΔR t_1``, ``T̃_i = [ΔR R_i | ΔR t_i + Δt]``.

    Args:
        T_pred, T_gt: ``(L, 4, 4)`` object poses.

    Returns:
        ``(L, 4, 4)`` aligned predicted poses.
    """
    return _core.align_first_frame(_poses(T_pred, "T_pred"), _poses(T_gt, "T_gt"))


def add_s(T_pred: Any, T_gt: Any, model_points: Any, *, align: bool = True) -> np.ndarray:
    """Per-frame ADD-S (App. B): ``1/N Σ_i min_j |(R̃ x_i + t̃) − (R* x_j + t*)|``.

    Args:
        T_pred, T_gt: ``(L, 4, 4)`` predicted and true object poses (same world frame).
        model_points: ``(N, 3)`` model vertices, object frame, metres.
        align: first align the prediction to the truth at frame 0 (:func:`align_first_frame`),
            as the paper's evaluation does.

    Returns:
        ``(L,)`` errors in metres. Summarise with ``auc(errors, 0.10)``.
    """
    return _core.add_s(
        _poses(T_pred, "T_pred"),
        _poses(T_gt, "T_gt"),
        _floats(model_points, "model_points", ("N", 3)),
        bool(align),
    )


def add(T_pred: Any, T_gt: Any, model_points: Any, *, align: bool = True) -> np.ndarray:
    """Per-frame ADD: mean distance between corresponding model points under the two poses,
    ``1/N Σ_i |(R̃ x_i + t̃) − (R* x_i + t*)|``, metres; arguments as :func:`add_s`."""
    return _core.add(
        _poses(T_pred, "T_pred"),
        _poses(T_gt, "T_gt"),
        _floats(model_points, "model_points", ("N", 3)),
        bool(align),
    )


def auc(
    errors: Any,
    max_threshold: float = 0.10,
    min_threshold: float = 0.0,
    *,
    higher_is_better: bool = False,
) -> float:
    """Normalised area under the success-rate curve over thresholds in
    ``[min_threshold, max_threshold]``, in ``[0, 1]``.

    Computed exactly, as the integral of the step function (the limit of sampling the
    thresholds uniformly): ``mean_i (max − clip(e_i, min, max)) / (max − min)`` for errors
    (success is ``e <= τ``; ``inf`` marks an invalid frame and never succeeds). For scores
    (``higher_is_better=True``, success is ``s >= τ``) use e.g. the VSD range:
    ``auc(vsd_scores, 0.5, 0.1, higher_is_better=True)``.
    """
    e = _floats(errors, "errors", ("L",))
    lo, hi = _float(min_threshold, "min_threshold"), _float(max_threshold, "max_threshold")
    return _core.auc(e, lo, hi, bool(higher_is_better))


def vsd(
    T_pred: Any,
    T_gt: Any,
    vertices: Any,
    faces: Any,
    depth: Any,
    masks: Any,
    K: Any,
    *,
    delta: float = 0.02,
    align: bool = True,
) -> np.ndarray:
    """Per-frame visible-surface consistency score (App. B).

    The mesh is rendered (:func:`rasterize`) under each aligned predicted pose; among pixels
    where it is visible, the observed mask is set and the observed depth is valid (> 0), the
    score is the fraction whose rendered depth is within ``delta`` metres of the observed
    depth (0 when no pixel qualifies).

    Args:
        T_pred, T_gt: ``(L, 4, 4)`` object-to-camera poses.
        vertices, faces: the object mesh, object frame.
        depth: ``(L, H, W)`` observed depth, metres, 0 = missing.
        masks: ``(L, H, W)`` observed object masks.
        K: ``(3, 3)`` intrinsics.

    Returns:
        ``(L,)`` scores in ``[0, 1]``; summarise with ``auc(s, 0.5, 0.1,
        higher_is_better=True)``.
    """
    tp = _poses(T_pred, "T_pred")
    d = _floats(depth, "depth", (tp.shape[0], "H", "W"))
    return _core.vsd(
        tp,
        _poses(T_gt, "T_gt"),
        _floats(vertices, "vertices", ("V", 3)),
        _faces(faces),
        d,
        _masks(masks, "masks", d.shape),
        _floats(K, "K", (3, 3)),
        _float(delta, "delta"),
        bool(align),
    )


def mask_iou(mask_pred: Any, mask_gt: Any) -> np.ndarray | float:
    """Intersection over union of masks: ``(H, W)`` pairs give a float, ``(L, H, W)`` stacks an
    ``(L,)`` array. Two empty masks have IoU 1 (they agree)."""
    a = np.asarray(mask_pred)
    single = a.ndim == 2
    shape: Shape = ("H", "W") if single else ("L", "H", "W")
    p = _masks(a, "mask_pred", shape)
    g = _masks(mask_gt, "mask_gt", p.shape)
    if single:
        return float(_core.mask_iou(p[None], g[None])[0])
    return _core.mask_iou(p, g)


class FailureRate(NamedTuple):
    """Result of :func:`failure_rate`."""

    rate: float
    """Fraction of frames that failed."""
    iou: np.ndarray
    """``(L,)`` silhouette IoU per frame (NaN for invalid frames)."""
    failed: np.ndarray
    """``(L,)`` bool, whether each frame failed."""


def failure_rate(
    T_pred: Any,
    T_gt: Any,
    vertices: Any,
    masks: Any,
    K: Any,
    *,
    valid: Any = None,
    iou_threshold: float = 0.1,
    align: bool = True,
) -> FailureRate:
    """VOTS-style failure rate (App. B).

    A frame fails when it is invalid (``valid[i]`` false, or its observed mask is empty) or
    when the IoU between :func:`silhouette` under the aligned prediction and the observed mask
    is below ``iou_threshold``.

    Args:
        T_pred, T_gt: ``(L, 4, 4)`` object-to-camera poses.
        vertices: ``(V, 3)`` model vertices, object frame.
        masks: ``(L, H, W)`` observed masks.
        K: ``(3, 3)`` intrinsics.
        valid: optional ``(L,)`` bool, false for frames with invalid depth or no estimate.
    """
    tp = _poses(T_pred, "T_pred")
    m = _masks(masks, "masks", (tp.shape[0], "H", "W"))
    v = None if valid is None else _masks(valid, "valid", (tp.shape[0],))
    rate, ious, failed = _core.failure_rate(
        tp,
        _poses(T_gt, "T_gt"),
        _floats(vertices, "vertices", ("V", 3)),
        m,
        _floats(K, "K", (3, 3)),
        v,
        _float(iou_threshold, "iou_threshold"),
        bool(align),
    )
    return FailureRate(rate, ious, failed)


class TemporalStability(NamedTuple):
    """Result of :func:`temporal_stability`."""

    mean: float
    std: float
    scores: np.ndarray
    """``(L − 1,)`` per-step scores in ``[0, 1]``."""


def temporal_stability(T_pred: Any, T_gt: Any, *, align: bool = True) -> TemporalStability:
    """RPE-based temporal stability (App. B): per step ``i``,
    ``½ exp(−e_trans / 0.01 m) + ½ exp(−e_rot / 0.1 rad)`` where ``e_trans``, ``e_rot`` compare
    the predicted and true relative motions ``T_i⁻¹ T_{i+1}``. Needs ``L >= 2``.
    Invariant to the first-frame alignment (relative motions do not change under it)."""
    return TemporalStability(
        *_core.temporal_stability(_poses(T_pred, "T_pred"), _poses(T_gt, "T_gt"), bool(align))
    )


# --------------------------------------------------------------------------- depth


def affine_align(d_src: Any, d_dst: Any, mask: Any = None) -> tuple[float, float]:
    """Affine depth alignment of App. A.1: ``(α, β) = argmin Σ (α d_src + β − d_dst)²``.

    Args:
        d_src, d_dst: depth maps of the same shape (``(H, W)``, or ``(L, H, W)`` for several
            overlapping frames at once), the same frames seen in two chunks.
        mask: optional bool array of that shape (the object's region); pixels where either
            depth is 0, negative or non-finite are left out.

    Returns:
        ``(alpha, beta)``; apply as ``alpha * d_src + beta``.
    """
    a = np.asarray(d_src)
    a = _floats(a, "d_src", tuple(f"D{i}" for i in range(max(a.ndim, 1))))
    b = _floats(d_dst, "d_dst", a.shape)
    m = None if mask is None else _masks(mask, "mask", a.shape)
    return _core.affine_align(a, b, m)


def unproject_depth(depth: Any, K: Any, mask: Any = None) -> np.ndarray:
    """Camera-frame points ``(M, 3)`` of the pixels of ``depth (H, W)`` (metres) with positive,
    finite depth and ``mask`` set, in row-major pixel order."""
    d = _floats(depth, "depth", ("H", "W"))
    m = None if mask is None else _masks(mask, "mask", d.shape)
    return _core.unproject_depth(d, _floats(K, "K", (3, 3)), m)


def hand_width_scale(hand_points: Any, depth_points: Any) -> float:
    """Global depth scale of App. A.2: ``(x_max − x_min)`` of the metric hand over that of the
    hand's depth points, along camera x.

    Args:
        hand_points: ``(N, 3)`` metric hand points (e.g. MANO/HaMeR vertices), camera frame.
        depth_points: ``(M, 3)`` the hand's pixels unprojected with the depth to be rescaled
            (:func:`unproject_depth` with the hand mask).

    Returns:
        The factor by which to multiply the depth maps.
    """
    return _core.hand_width_scale(
        _floats(hand_points, "hand_points", ("N", 3)),
        _floats(depth_points, "depth_points", ("M", 3)),
    )
