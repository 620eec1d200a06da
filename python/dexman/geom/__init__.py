"""Geometry tools: nearest neighbours, closest points on meshes, contact priors, rigid
registration, plane fitting, ICP, rasterisation, pose metrics and depth alignment.

The modules mirror those of the Rust crate ``dexman-geom`` and of its bindings in
``crates/dexman-py/src/geom/``: :mod:`~dexman.geom.nearest`, :mod:`~dexman.geom.mesh`,
:mod:`~dexman.geom.contact`, :mod:`~dexman.geom.register`, :mod:`~dexman.geom.plane`,
:mod:`~dexman.geom.icp`, :mod:`~dexman.geom.raster`, :mod:`~dexman.geom.metrics`,
:mod:`~dexman.geom.depth`, :mod:`~dexman.geom.fusion` and :mod:`~dexman.geom.parallel`; every
public name is also here.

Where arguments are checked:

* This Python façade is the one layer that validates arguments: shapes, dtypes, the types of
  scalars and the integer ranges the core's ``usize``/``u64`` parameters need. It can name the
  argument in the message, let numpy coerce dtypes (lists, float32, int indices) and state the
  expected shape with its symbols; a bad argument raises
  :class:`~dexman.errors.InvalidInputError` (a ``ValueError``) whose message starts with the
  argument's name. It then passes C-contiguous float64 (int64 face indices, bool masks) arrays.
* The bindings (``dexman._core``) only convert: they borrow those arrays as Rust slices and
  refuse only what would make a slice mean something else (a buffer that is not C-contiguous,
  a trailing axis that is not the row length).
* The Rust kernels keep the checks that belong to the algorithms, since they are a Rust API of
  their own: non-finite values, out-of-range face indices, thresholds and confidences out of
  range, degenerate geometry, no convergence. They raise
  :class:`~dexman.errors.DexmanError` subclasses naming the argument, mapped in
  ``crates/dexman-py/src/error.rs``.

Results of more than one value are frozen dataclasses (:class:`NearestVertices`,
:class:`ClosestPoints`, :class:`ContactPairs`, :class:`Similarity`, :class:`RansacTransform`,
:class:`Plane`, :class:`RansacPlane`, :class:`IcpResult`, :class:`Rendering`,
:class:`FailureRate`, :class:`TemporalStability`, :class:`AffineDepth`, :class:`Fusion`,
:class:`Chamfer`), read by attribute.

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

# The argument checks are shared with dexman.sim, which imports them from here.
from dexman.geom._checks import (  # noqa: F401
    _faces,
    _float,
    _floats,
    _nonneg_int,
    _positive_int,
)
from dexman.geom.contact import ContactPairs, contact_pairs, dense_vertices
from dexman.geom.depth import AffineDepth, affine_align, hand_width_scale, unproject_depth
from dexman.geom.fusion import BACKGROUND, OBJECT, OCCLUDER, Fusion, fuse_tsdf
from dexman.geom.icp import IcpResult, estimate_normals, icp
from dexman.geom.mesh import ClosestPoints, closest_points_on_mesh, sample_surface
from dexman.geom.metrics import (
    Chamfer,
    FailureRate,
    TemporalStability,
    add,
    add_s,
    align_first_frame,
    auc,
    chamfer,
    failure_rate,
    mask_iou,
    temporal_stability,
    vsd,
)
from dexman.geom.nearest import NearestVertices, nearest_vertices
from dexman.geom.parallel import get_num_threads, set_num_threads
from dexman.geom.plane import Plane, RansacPlane, fit_plane, fit_plane_ransac
from dexman.geom.raster import Rendering, rasterize, silhouette
from dexman.geom.register import (
    RansacTransform,
    Similarity,
    kabsch,
    kabsch_batch,
    kabsch_ransac,
    umeyama,
    umeyama_batch,
)

__all__ = [
    "BACKGROUND",
    "OBJECT",
    "OCCLUDER",
    "AffineDepth",
    "Chamfer",
    "ClosestPoints",
    "ContactPairs",
    "FailureRate",
    "Fusion",
    "IcpResult",
    "NearestVertices",
    "Plane",
    "RansacPlane",
    "RansacTransform",
    "Rendering",
    "Similarity",
    "TemporalStability",
    "add",
    "add_s",
    "affine_align",
    "align_first_frame",
    "auc",
    "chamfer",
    "closest_points_on_mesh",
    "contact_pairs",
    "dense_vertices",
    "estimate_normals",
    "failure_rate",
    "fit_plane",
    "fit_plane_ransac",
    "fuse_tsdf",
    "get_num_threads",
    "hand_width_scale",
    "icp",
    "kabsch",
    "kabsch_batch",
    "kabsch_ransac",
    "mask_iou",
    "nearest_vertices",
    "rasterize",
    "sample_surface",
    "set_num_threads",
    "silhouette",
    "temporal_stability",
    "umeyama",
    "umeyama_batch",
    "unproject_depth",
    "vsd",
]
