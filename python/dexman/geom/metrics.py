"""Pose metrics of DexMan Appendix B (``dexman_geom::metrics``): ADD(-S), VSD, failure rate,
temporal stability, all after aligning the first frame unless ``align=False``."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from dexman import _core
from dexman.geom._checks import Shape, _faces, _float, _floats, _masks, _poses

__all__ = [
    "Chamfer",
    "FailureRate",
    "TemporalStability",
    "add",
    "add_s",
    "align_first_frame",
    "auc",
    "chamfer",
    "failure_rate",
    "mask_iou",
    "temporal_stability",
    "vsd",
]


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
    ``(L,)`` (success is ``e <= τ``; ``inf`` marks an invalid frame and never succeeds). For
    scores (``higher_is_better=True``, success is ``s >= τ``) use e.g. the VSD range:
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

    The mesh is rendered (:func:`~dexman.geom.rasterize`) under each aligned predicted pose;
    among pixels where it is visible, the observed mask is set and the observed depth is valid
    (> 0), the score is the fraction whose rendered depth is within ``delta`` metres of the
    observed depth (0 when no pixel qualifies).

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


@dataclass(frozen=True, eq=False)
class FailureRate:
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
    when the IoU between :func:`~dexman.geom.silhouette` under the aligned prediction and the
    observed mask is below ``iou_threshold``.

    Args:
        T_pred, T_gt: ``(L, 4, 4)`` object-to-camera poses.
        vertices: ``(V, 3)`` model vertices, object frame.
        masks: ``(L, H, W)`` observed masks.
        K: ``(3, 3)`` intrinsics.
        valid: optional ``(L,)`` bool, false for frames with invalid depth or no estimate.

    Returns:
        :class:`FailureRate`.
    """
    tp = _poses(T_pred, "T_pred")
    m = _masks(masks, "masks", (tp.shape[0], "H", "W"))
    v = None if valid is None else _masks(valid, "valid", (tp.shape[0],))
    return FailureRate(
        *_core.failure_rate(
            tp,
            _poses(T_gt, "T_gt"),
            _floats(vertices, "vertices", ("V", 3)),
            m,
            _floats(K, "K", (3, 3)),
            v,
            _float(iou_threshold, "iou_threshold"),
            bool(align),
        )
    )


@dataclass(frozen=True, eq=False)
class TemporalStability:
    """Result of :func:`temporal_stability`."""

    mean: float
    """Mean of the per-step scores."""
    std: float
    """Their standard deviation (population, ``ddof=0``)."""
    scores: np.ndarray
    """``(L − 1,)`` per-step scores in ``[0, 1]``."""


def temporal_stability(T_pred: Any, T_gt: Any, *, align: bool = True) -> TemporalStability:
    """RPE-based temporal stability (App. B): per step ``i``,
    ``½ exp(−e_trans / 0.01 m) + ½ exp(−e_rot / 0.1 rad)`` where ``e_trans``, ``e_rot`` compare
    the predicted and true relative motions ``T_i⁻¹ T_{i+1}`` of the ``(L, 4, 4)`` poses.
    Needs ``L >= 2``. Invariant to the first-frame alignment (relative motions do not change
    under it)."""
    return TemporalStability(
        *_core.temporal_stability(_poses(T_pred, "T_pred"), _poses(T_gt, "T_gt"), bool(align))
    )


@dataclass(frozen=True, eq=False)
class Chamfer:
    """Result of :func:`chamfer`: mean surface-to-surface distances, metres."""

    a_to_b: float
    """Mean distance from points sampled on mesh A to the surface of mesh B."""
    b_to_a: float
    """Mean distance from points sampled on mesh B to the surface of mesh A."""

    @property
    def symmetric(self) -> float:
        """The mean of the two directions."""
        return 0.5 * (self.a_to_b + self.b_to_a)


def chamfer(
    vertices_a: Any, faces_a: Any, vertices_b: Any, faces_b: Any, n: int = 10_000, seed: int = 0
) -> Chamfer:
    """Chamfer distance between two triangle meshes in one frame (metres): ``n`` points sampled
    uniformly by area on each surface, each measured to the other surface's closest point (not
    to its nearest sample, so the result does not depend on the other's sampling density).

    Args:
        vertices_a, vertices_b: ``(V, 3)``; faces_a, faces_b: ``(F, 3)`` indices.
    """
    from dexman.geom.mesh import closest_points_on_mesh, sample_surface

    va, fa = _floats(vertices_a, "vertices_a", ("V", 3)), _faces(faces_a, "faces_a")
    vb, fb = _floats(vertices_b, "vertices_b", ("V", 3)), _faces(faces_b, "faces_b")
    pa = sample_surface(va, fa, n, seed)
    pb = sample_surface(vb, fb, n, seed + 1)
    return Chamfer(
        float(closest_points_on_mesh(pa, vb, fb).distance.mean()),
        float(closest_points_on_mesh(pb, va, fa).distance.mean()),
    )
