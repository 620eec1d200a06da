"""Stable initial placement of objects on the table (DexMan §3.3, Tab. 4): candidates lowered
onto the table and simulated until they settle (rapier, in the compiled core).

World frame: z up (gravity −z), metres, radians; poses are 4×4 object-to-world transforms.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from dexman import _core
from dexman.collision import CollisionConfig, collision_shape
from dexman.errors import InvalidInputError
from dexman.geom import _float, _floats, _nonneg_int, _positive_int

__all__ = ["PlacementCandidate", "StablePose", "sample_stable_pose"]


@dataclass(frozen=True)
class PlacementCandidate:
    """One simulated candidate of :func:`sample_stable_pose`."""

    start: np.ndarray
    """``(4, 4)`` the perturbed pose, lowered onto the table."""
    end: np.ndarray
    """``(4, 4)`` the pose after the simulation."""
    perturbation_rad: float
    """Angle of the random rotation applied to the original orientation (0 for candidate 0)."""
    settle_angle_rad: float
    """Rotation between ``start`` and ``end``."""
    final_speed: float
    """Linear speed at the end, m/s."""
    final_angular_speed: float
    """Angular speed at the end, rad/s."""
    deviation_rad: float
    """Rotation between ``end`` and the original pose."""
    stable: bool
    """It settled: ``settle_angle_rad`` is within the stability threshold."""


@dataclass(frozen=True)
class StablePose:
    """Result of :func:`sample_stable_pose`."""

    T: np.ndarray
    """``(4, 4)`` the chosen settled object-to-world pose."""
    stable: bool
    """The chosen candidate settled and ended within ``stable_angle`` of the original pose (the
    paper's criterion). When no candidate settled, ``T`` is the least-turning one's end."""
    deviation_rad: float
    """Rotation between ``T`` and the original pose."""
    chosen: int
    """Index of the chosen candidate in ``candidates``."""
    candidates: list[PlacementCandidate]
    """Every simulated candidate; candidate 0 is the original pose."""


def _vertices(mesh: Any) -> np.ndarray:
    if isinstance(mesh, tuple | list) and len(mesh) == 2 and np.ndim(mesh[0]) == 2:
        mesh = mesh[0]
    v = _floats(getattr(mesh, "vertices", mesh), "mesh", ("V", 3))
    if len(v) < 4:
        raise InvalidInputError(f"mesh: {len(v)} vertices; a solid needs at least 4")
    return v


def sample_stable_pose(
    mesh: Any,
    T_init: Any,
    table_height: float,
    n_samples: int = 20,
    max_angle: float = math.pi / 4,
    steps: int = 20,
    seed: int = 0,
    *,
    stable_angle: float = 0.75,
    density: float = 500.0,
    max_hull_vertices: int = CollisionConfig.max_hull_vertices,
) -> StablePose:
    """A stable resting pose for an object near ``T_init``, by sampling (DexMan §3.3).

    The original pose and ``n_samples`` random rotations of it (about random axes through
    the object's origin, angles uniform in ``[-max_angle, max_angle]``) are each lowered onto
    the table (lowest point 1 mm above it) and simulated for ``steps`` control steps under
    gravity; a candidate settles when it turns by at most ``stable_angle`` radians on the way.
    The answer is the settled pose of the settling candidate with the least rotation from
    ``T_init``; it is stable when that rotation is at most ``stable_angle`` too (DexMan's
    criterion: the object settles within 0.75 rad of its estimated pose). ``n_samples=0``
    places the object as it is. Candidates run in parallel;
    the result depends only on the inputs and ``seed``.

    Args:
        mesh: the object: ``(V, 3)`` vertices in its frame (metres), a ``(vertices, faces)``
            pair, or anything with ``.vertices`` (a trimesh). Its convex hull is simulated,
            simplified to ``max_hull_vertices`` (:func:`dexman.collision.collision_shape`).
        T_init: ``(4, 4)`` original object-to-world pose (world z up).
        table_height: height of the table top, metres.
        density: kg/m³ (mass from the hull volume).
    """
    v = _vertices(mesh)
    if len(v) > max_hull_vertices:
        cfg = CollisionConfig(max_hull_vertices=max_hull_vertices, decompose="never")
        shape = collision_shape(v, None, cfg)
        v = v if shape.is_plain_hull else shape.parts[0]
    if not 0 <= _float(max_angle, "max_angle") <= math.pi:
        raise InvalidInputError(f"max_angle: must lie in [0, π], got {max_angle}")
    T, stable, deviation, chosen, starts, ends, figures, flags = _core.sample_stable_pose(
        v,
        _floats(T_init, "T_init", (4, 4)),
        _float(table_height, "table_height"),
        _nonneg_int(n_samples, "n_samples", 100_000),
        float(max_angle),
        _positive_int(steps, "steps", 100_000),
        _nonneg_int(seed, "seed", 2**64 - 1),
        _float(stable_angle, "stable_angle"),
        _float(density, "density"),
    )
    candidates = [
        PlacementCandidate(starts[k], ends[k], *map(float, figures[k]), bool(flags[k]))
        for k in range(len(flags))
    ]
    return StablePose(T, bool(stable), float(deviation), int(chosen), candidates)
