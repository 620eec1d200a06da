"""Rigid and similarity registration of corresponding points (``dexman_geom::register``)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from dexman import _core
from dexman.errors import InvalidInputError
from dexman.geom._checks import _float, _floats, _nonneg_int, _positive_int

__all__ = [
    "RansacTransform",
    "Similarity",
    "kabsch",
    "kabsch_batch",
    "kabsch_ransac",
    "umeyama",
    "umeyama_batch",
]


@dataclass(frozen=True, eq=False)
class Similarity:
    """Result of :func:`umeyama` (one frame) and :func:`umeyama_batch` (``B`` frames)."""

    T: np.ndarray
    """``(4, 4)`` (or ``(B, 4, 4)``) ``[[s R, t], [0, 1]]`` mapping source points onto the
    targets; NaN for a batch frame that failed with ``on_degenerate="nan"``."""
    scale: float | np.ndarray
    """The scale ``s`` (unitless), or ``(B,)`` for a batch."""


@dataclass(frozen=True, eq=False)
class RansacTransform:
    """Result of :func:`kabsch_ransac`."""

    T: np.ndarray
    """``(4, 4)`` rigid transform with ``T @ [p, 1] ≈ [q, 1]``, refit on the inliers."""
    inliers: np.ndarray
    """``(N,)`` bool, the correspondences within ``threshold`` metres under ``T``."""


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


def umeyama(P: Any, Q: Any, weights: Any = None) -> Similarity:
    """Similarity ``x ↦ s R x + t`` minimising ``Σ w_i |s R p_i + t − q_i|²`` (Umeyama 1991).

    Arguments as :func:`kabsch`.

    Returns:
        :class:`Similarity` with ``T (4, 4)`` and the scale ``s``.
    """
    p = _floats(P, "P", ("N", 3))
    w = None if weights is None else _floats(weights, "weights", (p.shape[0],))
    return Similarity(*_core.umeyama(p, _floats(Q, "Q", (p.shape[0], 3)), w))


def kabsch_ransac(
    P: Any,
    Q: Any,
    threshold: float = 0.01,
    *,
    max_iterations: int = 1000,
    confidence: float = 0.999,
    seed: int = 0,
) -> RansacTransform:
    """Kabsch robust to wrong correspondences (e.g. point tracks that jumped).

    RANSAC over minimal 3-point samples scored by the number of inliers (``|T p − q| <=
    threshold``, metres), stopping once a sample is outlier-free with probability
    ``confidence``; then Kabsch refits on the inliers until they stop changing. Deterministic
    for a ``seed``.

    Args:
        P, Q: ``(N, 3)`` corresponding source and target points.

    Returns:
        :class:`RansacTransform`.
    """
    p = _floats(P, "P", ("N", 3))
    return RansacTransform(
        *_core.kabsch_ransac(
            p,
            _floats(Q, "Q", (p.shape[0], 3)),
            _float(threshold, "threshold"),
            _positive_int(max_iterations, "max_iterations"),
            _float(confidence, "confidence"),
            _nonneg_int(seed, "seed"),
        )
    )


def _register_batch(P, Q, weights, with_scale, on_degenerate):
    if on_degenerate not in ("raise", "nan"):
        raise InvalidInputError(f"on_degenerate: expected 'raise' or 'nan', got {on_degenerate!r}")
    p = _floats(P, "P", ("B", "N", 3))
    q = _floats(Q, "Q", p.shape)
    w = None if weights is None else _floats(weights, "weights", p.shape[:2])
    T, scale, errors = _core.register_batch(p, q, w, with_scale)
    if on_degenerate == "raise":
        for error in errors:
            if error is not None:
                raise error
    return Similarity(T, scale)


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
    return _register_batch(P, Q, weights, False, on_degenerate).T


def umeyama_batch(
    P: Any, Q: Any, weights: Any = None, *, on_degenerate: str = "raise"
) -> Similarity:
    """:func:`umeyama` for each of ``B`` frames, arguments as :func:`kabsch_batch`:
    :class:`Similarity` with ``T (B, 4, 4)`` and ``scale (B,)``."""
    return _register_batch(P, Q, weights, True, on_degenerate)
