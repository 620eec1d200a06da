"""Object meshes for the generators: primitives, a mug with a graspable handle, an apple, any
mesh file, and densification to a scan's vertex count.

Every mesh is in metres, in its own object frame: centred on its bounding box (a mug on its
body's axis, at mid-height), z up.
"""

from __future__ import annotations

import math

import numpy as np

from dexman.errors import InvalidInputError

__all__ = ["DEFAULT_SIZES", "PRIMITIVES", "apple_mesh", "densify", "mug_mesh", "object_mesh"]

PRIMITIVES = ("box", "cylinder", "mug", "sphere", "apple")

DEFAULT_SIZES = {
    "box": (0.06, 0.06, 0.06),
    "cylinder": (0.065, 0.065, 0.12),
    "mug": (0.08, 0.08, 0.095),
    "sphere": (0.07, 0.07, 0.07),
    "apple": (0.078, 0.078, 0.072),
}
"""Extents (m) of each primitive when the spec gives none (a mug's: of its body)."""

MUG_HANDLE = dict(radius=0.028, tube=0.006, sink=0.002)
"""The mug's handle: a half torus (arc radius, tube radius, m) whose ends sink ``sink`` into
the wall; its opening between wall and tube is ``radius - tube - sink`` ≈ 2 cm, a finger's."""


def _trimesh(vertices, faces):
    import trimesh

    return trimesh.Trimesh(np.asarray(vertices, float), np.asarray(faces, np.int64), process=True)


def mug_mesh(diameter: float = 0.08, height: float = 0.095, wall: float = 0.005):
    """A mug: a hollow cylinder with a bottom (a revolved profile) and a half-torus handle on
    its +y side whose ends sink into the wall. Two closed, consistently wound shells (so the
    mesh is watertight, the handle's ends overlapping the wall by ``MUG_HANDLE["sink"]``).

    Returns ``(vertices (V, 3), faces (F, 3))``: the body's axis is z through the origin, the
    origin at mid-height.
    """
    import trimesh

    R, H = diameter / 2, height
    if not (0.01 < R and 2 * wall < R and 0.02 < H):
        raise InvalidInputError(f"size: a mug of diameter {diameter} m, height {height} m")
    profile = np.array([[0, 0], [R, 0], [R, H], [R - wall, H], [R - wall, 0.06 * H + wall],
                        [0, 0.06 * H + wall]])  # fmt: skip
    body = trimesh.creation.revolve(profile, sections=48)
    body.apply_translation([0, 0, -H / 2])
    a, r, sink = MUG_HANDLE["radius"], MUG_HANDLE["tube"], MUG_HANDLE["sink"]
    na, nc = 24, 12
    phi = np.linspace(-np.pi / 2, np.pi / 2, na + 1)
    psi = np.linspace(0, 2 * np.pi, nc, endpoint=False)
    c = R - sink
    centre = np.stack([np.zeros_like(phi), c + a * np.cos(phi), a * np.sin(phi)], -1)
    radial = np.stack([np.zeros_like(phi), np.cos(phi), np.sin(phi)], -1)
    ring = (np.cos(psi)[None, :, None] * np.array([1.0, 0, 0])
            + np.sin(psi)[None, :, None] * radial[:, None])  # fmt: skip
    v = (centre[:, None] + r * ring).reshape(-1, 3)
    f = []
    for i in range(na):
        for j in range(nc):
            p, q = i * nc + j, i * nc + (j + 1) % nc
            f += [[p, q, p + nc], [q, q + nc, p + nc]]
    caps = len(v)
    v = np.vstack([v, centre[0], centre[-1]])
    for j in range(nc):
        f += [[caps, (j + 1) % nc, j], [caps + 1, na * nc + j, na * nc + (j + 1) % nc]]
    handle = trimesh.Trimesh(v, np.array(f), process=True)
    for shell in (body, handle):
        trimesh.repair.fix_normals(shell)
    mesh = trimesh.util.concatenate([body, handle])
    return np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int64)


def apple_mesh(size=(0.078, 0.078, 0.072), resolution: int = 24):
    """An apple: a sphere dimpled at the stem (top) and a little at the base, wider above its
    middle, scaled to the bounding box ``size`` (m). ``(vertices, faces)``."""
    import trimesh

    s = trimesh.creation.uv_sphere(radius=1.0, count=[resolution, 2 * resolution])
    v = np.asarray(s.vertices, float)
    theta = np.arccos(np.clip(v[:, 2], -1, 1))  # from the top
    r = (1 - 0.22 * np.exp(-((theta / 0.32) ** 2)) - 0.1 * np.exp(-(((np.pi - theta) / 0.4) ** 2))
         + 0.05 * np.cos(theta))  # fmt: skip
    v = v * r[:, None]
    mesh = _trimesh(v, s.faces)
    return _fit(mesh, size)


def _fit(mesh, size):
    mesh.apply_translation(-mesh.bounds.mean(axis=0))
    mesh.apply_scale(np.array(size) / np.ptp(mesh.bounds, axis=0))
    return np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int64)


def densify(vertices, faces, target: int, tries: int = 14) -> tuple[np.ndarray, np.ndarray]:
    """The mesh split by midpoint subdivision of its longest edges until it has about
    ``target`` vertices (the nearest count an edge-length bound reaches, found by bisection;
    within a few percent on irregular meshes, coarser steps on regular ones). The surface is
    unchanged; a mesh with ``target`` or more vertices is returned as it is."""
    import trimesh

    mesh = _trimesh(vertices, faces)
    if len(mesh.vertices) >= target:
        return np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int64)
    # The edge of equilateral triangles tiling the area with 2 * target faces brackets the bound.
    edge = math.sqrt(4 * mesh.area / (math.sqrt(3) * 2 * target))
    lo, hi = math.log(edge / 3), math.log(max(edge * 3, float(mesh.edges_unique_length.max())))
    best = (abs(len(mesh.vertices) - target), mesh.vertices, mesh.faces)
    for _ in range(tries):
        mid = 0.5 * (lo + hi)
        v, f = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, math.exp(mid), 32)
        if abs(len(v) - target) < best[0]:  # subdivide_to_size shares the new midpoints
            best = (abs(len(v) - target), v, f)
        if abs(len(v) - target) <= 0.02 * target:
            break
        lo, hi = (mid, hi) if len(v) > target else (lo, mid)
    return np.asarray(best[1], float), np.asarray(best[2], np.int64)


def object_mesh(obj: str, size, vertices: int | None, scan_noise: float, rng):
    """The mesh ``(vertices (V, 3), faces (F, 3))`` of a primitive of :data:`PRIMITIVES` or a
    mesh file (scaled to fit ``size`` if given; duplicate seam vertices welded), densified to
    about ``vertices`` with normal noise of standard deviation ``scan_noise`` (m) when asked."""
    import trimesh

    ext = tuple(size) if size is not None else DEFAULT_SIZES.get(obj)
    if obj == "box":
        v, f = _fit(trimesh.creation.box(extents=(1.0, 1.0, 1.0)), ext)
    elif obj == "cylinder":
        v, f = _fit(trimesh.creation.cylinder(radius=0.5, height=1.0, sections=32), ext)
    elif obj == "sphere":
        v, f = _fit(trimesh.creation.icosphere(subdivisions=3), ext)
    elif obj == "apple":
        v, f = apple_mesh(ext)
    elif obj == "mug":
        if abs(ext[0] - ext[1]) > 1e-9:
            raise InvalidInputError(f"size: a mug's body is round (two equal diameters), got {ext}")
        v, f = mug_mesh(ext[0], ext[2])
    else:
        try:
            mesh = trimesh.load(obj, force="mesh")
        except Exception as exc:
            raise InvalidInputError(f"object: cannot read mesh {obj!r} ({exc})") from exc
        if not hasattr(mesh, "vertices") or len(mesh.vertices) < 4 or len(mesh.faces) == 0:
            raise InvalidInputError(f"object: {obj!r} has no triangles")
        mesh.merge_vertices(merge_tex=True, merge_norm=True)
        mesh.apply_translation(-mesh.bounds.mean(axis=0))
        if size is not None:
            mesh.apply_scale(np.min(np.array(size) / np.ptp(mesh.bounds, axis=0)))
        v, f = np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int64)
    if vertices is not None and len(v) < vertices:
        v, f = densify(v, f, vertices)
        if scan_noise > 0:
            normals = np.asarray(trimesh.Trimesh(v, f, process=False).vertex_normals)
            v = v + normals * rng.normal(0, scan_noise, (len(v), 1))
    return v, f
