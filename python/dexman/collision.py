"""Collision shapes of objects from any mesh: a convex hull of bounded size, or convex parts
where the hull misrepresents a concave object.

The simulator's cost of an object grows with its collision shape's vertex count (a convex
polyhedron's support point is a scan over its vertices), and a scanned mesh's hull can have
tens of thousands of them. So:

1. **Hull.** The convex hull of the mesh, simplified to at most ``max_hull_vertices`` vertices
   as MuJoCo's ``maxhullvert`` does: qhull's incremental construction stopped after that many
   vertices (its ``TA`` option), which keeps the farthest points first. The result lies inside
   the full hull (an inner approximation); on a 4 cm sphere 64 vertices lose about 1.5 mm of
   radius.
2. **Concave objects.** When the hull's volume exceeds ``concavity`` times the mesh's own
   volume (a mug's hull fills its cavity and its handle; a box's is the box), the mesh is
   decomposed into convex parts by CoACD (Wei et al., SIGGRAPH 2022), run in a subprocess so
   that a fault of its native code or a slow mesh (``timeout``) cannot take the caller down.
   Each part is simplified as in 1. A decomposition that fails leaves the simplified hull,
   and the shape's ``note`` says why.
3. **Cache.** Shapes are kept under ``$DEXMAN_CACHE_DIR/collision`` (default
   ``~/.cache/dexman``), keyed by the SHA-256 of the mesh's vertices and faces and of the
   settings, so a mesh is decomposed once per machine.

Frames and units: object frame, metres. A mesh's volume is its enclosed volume when it is a
closed, consistently oriented surface, else an estimate from its filled voxelisation (an open
scan); the concavity test uses it.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import subprocess
import sys
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from dexman._cache import cache_dir
from dexman.errors import InvalidInputError

__all__ = [
    "CollisionConfig",
    "CollisionShape",
    "collision_shape",
    "mesh_volume",
    "object_args",
    "simplify_hull",
]

_VERSION = 1
"""Bumped when the construction changes, so that stale cache entries are not read."""


@dataclass(frozen=True)
class CollisionConfig:
    """How a mesh becomes a collision shape (see the module docstring)."""

    max_hull_vertices: int = 64
    """Most vertices of any convex piece (MuJoCo's ``maxhullvert``); at least 4."""
    decompose: str = "auto"
    """``"auto"``: decompose when the hull's volume exceeds ``concavity`` times the mesh's;
    ``"never"``: the simplified hull always; ``"always"``: decompose every mesh."""
    concavity: float = 1.5
    """Hull volume over mesh volume above which ``"auto"`` decomposes."""
    threshold: float = 0.05
    """CoACD's concavity threshold (its ``threshold``, relative to the object's size): lower
    gives more, tighter parts."""
    max_parts: int = 16
    """Most convex parts of a decomposition."""
    timeout: float = 900.0
    """Seconds a decomposition may take before the simplified hull is kept instead."""
    seed: int = 0

    def __post_init__(self) -> None:
        if not (
            isinstance(self.max_hull_vertices, int)
            and not isinstance(self.max_hull_vertices, bool)
            and 4 <= self.max_hull_vertices <= 100_000
        ):
            raise InvalidInputError(
                f"max_hull_vertices: an integer in [4, 100000], got {self.max_hull_vertices!r}"
            )
        if self.decompose not in ("auto", "never", "always"):
            raise InvalidInputError(
                f"decompose: 'auto', 'never' or 'always', got {self.decompose!r}"
            )
        if not (isinstance(self.concavity, int | float) and self.concavity >= 1.0):
            raise InvalidInputError(f"concavity: a ratio >= 1, got {self.concavity!r}")
        if not (isinstance(self.threshold, int | float) and 0.0 < self.threshold < 1.0):
            raise InvalidInputError(f"threshold: in (0, 1), got {self.threshold!r}")
        if not (isinstance(self.max_parts, int) and 1 <= self.max_parts <= 1024):
            raise InvalidInputError(f"max_parts: an integer in [1, 1024], got {self.max_parts!r}")
        if not (isinstance(self.timeout, int | float) and self.timeout > 0):
            raise InvalidInputError(f"timeout: seconds > 0, got {self.timeout!r}")
        if not (isinstance(self.seed, int) and self.seed >= 0):
            raise InvalidInputError(f"seed: an integer >= 0, got {self.seed!r}")


@dataclass(frozen=True)
class CollisionShape:
    """The collision shape of one mesh (object frame, metres)."""

    parts: tuple[np.ndarray, ...]
    """Each ``(K, 3)`` float64, ``K <= max_hull_vertices``: the vertices of one convex piece."""
    kind: str
    """``"hull"`` (the mesh's own hull, within the vertex bound), ``"simplified hull"`` or
    ``"decomposition"``."""
    hull_vertices: int
    """Vertices of the mesh's full convex hull."""
    hull_volume: float
    """m³, of the full hull."""
    mesh_volume: float | None
    """m³ (None where it was not needed: ``decompose="never"``)."""
    note: str
    """What was done, in words (for provenance)."""

    @property
    def vertices(self) -> np.ndarray:
        """``(sum K, 3)`` every part's vertices."""
        return np.concatenate(self.parts)

    @property
    def is_plain_hull(self) -> bool:
        """The shape is the mesh's own convex hull: simulating the mesh's vertices as they are
        gives the same body."""
        return self.kind == "hull"


def _check_mesh(vertices, faces) -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) < 4:
        raise InvalidInputError(f"vertices: expected (V >= 4, 3), got {v.shape}")
    if not np.isfinite(v).all():
        raise InvalidInputError("vertices: contain NaN or inf")
    f = np.asarray(faces if faces is not None else np.zeros((0, 3)), dtype=np.int64)
    if f.ndim != 2 or (f.size and f.shape[1] != 3):
        raise InvalidInputError(f"faces: expected (F, 3), got {f.shape}")
    if f.size and (f.min() < 0 or f.max() >= len(v)):
        raise InvalidInputError(f"faces: indices must lie in [0, {len(v)})")
    return v, f.reshape(-1, 3)


def _hull(points: np.ndarray, options: str = ""):
    from scipy.spatial import ConvexHull, QhullError

    try:
        return ConvexHull(points, qhull_options=options or None)
    except (QhullError, ValueError) as exc:
        why = str(exc).strip().splitlines()[:1] or [type(exc).__name__]
        raise InvalidInputError(
            f"vertices: the mesh spans no volume (flat, a line or a point): {why[0]}"
        ) from exc


def simplify_hull(points, max_vertices: int = 64) -> np.ndarray:
    """The vertices ``(K, 3)``, ``K <= max_vertices``, of the convex hull of ``points (N, 3)``
    simplified as MuJoCo's ``maxhullvert`` does (qhull stopped after ``max_vertices``
    vertices; the kept hull lies inside the full one). The hull's own vertices when there
    are few enough.

    Raises:
        InvalidInputError: fewer than 4 points, non-finite ones, or no volume spanned.
    """
    p, _ = _check_mesh(points, None)
    p = np.unique(p, axis=0)
    return _simplified(p, _hull(p), max_vertices)


def _simplified(p: np.ndarray, full, max_vertices: int) -> np.ndarray:
    """:func:`simplify_hull` of unique points ``p`` whose full hull ``full`` is known."""
    if len(full.vertices) <= max_vertices:
        return p[np.sort(full.vertices)]
    small = _hull(p, f"TA{max(max_vertices - 4, 1)}")
    return p[np.sort(small.vertices)]


def mesh_volume(vertices, faces) -> float:
    """The volume (m³) a mesh encloses: exact for a closed, consistently oriented surface;
    otherwise the volume of its voxelisation at 1/64 of its largest extent, filled (an open
    scan's cavity that is open to the outside stays empty)."""
    import trimesh

    v, f = _check_mesh(vertices, faces)
    if len(f) == 0:
        raise InvalidInputError("faces: a mesh volume needs faces")
    mesh = trimesh.Trimesh(v, f, process=True)
    if mesh.is_volume:
        return float(abs(mesh.volume))
    pitch = float(mesh.extents.max()) / 64
    return float(mesh.voxelized(pitch).fill().volume)


def _key(v: np.ndarray, f: np.ndarray, cfg: CollisionConfig) -> str:
    h = hashlib.sha256()
    h.update(f"dexman-collision-{_VERSION}".encode())
    h.update(np.ascontiguousarray(v, "<f8").tobytes())
    h.update(np.ascontiguousarray(f, "<i8").tobytes())
    settings = {k: val for k, val in asdict(cfg).items() if k != "timeout"}
    h.update(json.dumps(settings, sort_keys=True).encode())
    return h.hexdigest()


def _load_cached(path: Path) -> CollisionShape | None:
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            parts = tuple(np.asarray(z[f"part_{i}"], np.float64) for i in range(meta["parts"]))
        return CollisionShape(parts, meta["kind"], meta["hull_vertices"], meta["hull_volume"],
                              meta["mesh_volume"], meta["note"])  # fmt: skip
    except Exception:  # a truncated or foreign file: build it again
        return None


def _save_cached(path: Path, shape: CollisionShape) -> None:
    meta = {
        "parts": len(shape.parts), "kind": shape.kind, "hull_vertices": shape.hull_vertices,
        "hull_volume": shape.hull_volume, "mesh_volume": shape.mesh_volume, "note": shape.note,
    }  # fmt: skip
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".npz.tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            arrays = {f"part_{i}": p for i, p in enumerate(shape.parts)}
            np.savez(fh, meta=np.array(json.dumps(meta)), **arrays)
        os.replace(tmp, path)
    except OSError:  # a read-only or full cache only costs the next call the work again
        Path(tmp).unlink(missing_ok=True)


def collision_shape(vertices, faces, config: CollisionConfig | None = None) -> CollisionShape:
    """The collision shape of a mesh ``vertices (V, 3)``, ``faces (F, 3)`` (object frame,
    metres) by ``config`` (see the module docstring); cached per mesh content and settings.

    Raises:
        InvalidInputError: a mesh with fewer than 4 vertices, non-finite values, faces out of
            range, or no volume.
    """
    cfg = config or CollisionConfig()
    v, f = _check_mesh(vertices, faces)
    path = cache_dir() / "collision" / f"{_key(v, f, cfg)}.npz"
    if path.is_file():
        cached = _load_cached(path)
        if cached is not None:
            return cached
    shape = _build(v, f, cfg)
    _save_cached(path, shape)
    return shape


def _build(v: np.ndarray, f: np.ndarray, cfg: CollisionConfig) -> CollisionShape:
    p = np.unique(v, axis=0)
    full = _hull(p)
    n_hull, hull_vol = len(full.vertices), float(full.volume)
    n = cfg.max_hull_vertices
    hull = _simplified(p, full, n)  # the full hull once: a scan's takes a fifth of a second
    kind = "hull" if n_hull <= n else "simplified hull"
    note = (f"convex hull, {n_hull} vertices" if kind == "hull"
            else f"convex hull simplified from {n_hull} to {len(hull)} vertices")  # fmt: skip
    if cfg.decompose == "never":
        return CollisionShape((hull,), kind, n_hull, hull_vol, None, note)
    if len(f) == 0:
        if cfg.decompose == "always":
            raise InvalidInputError("faces: a decomposition needs the mesh's faces")
        return CollisionShape((hull,), kind, n_hull, hull_vol, None, note + " (no faces)")
    vol = mesh_volume(v, f)
    ratio = hull_vol / vol if vol > 0 else math.inf
    if cfg.decompose == "auto" and ratio <= cfg.concavity:
        return CollisionShape((hull,), kind, n_hull, hull_vol, vol,
                              f"{note}; hull/mesh volume {ratio:.2f}")  # fmt: skip
    try:
        parts = _decompose(v, f, cfg)
    except _DecompositionFailed as exc:
        return CollisionShape((hull,), kind, n_hull, hull_vol, vol,
                              f"{note}; hull/mesh volume {ratio:.2f}, decomposition failed "
                              f"({exc}), the hull kept")  # fmt: skip
    simplified = []
    for part in parts:
        try:
            simplified.append(simplify_hull(part, n))
        except InvalidInputError:  # a sliver part with no volume adds nothing to the shape
            continue
    if not simplified:
        return CollisionShape((hull,), kind, n_hull, hull_vol, vol,
                              f"{note}; hull/mesh volume {ratio:.2f}, the decomposition had no "
                              "solid part, the hull kept")  # fmt: skip
    parts_vol = sum(float(_hull(s).volume) for s in simplified)
    return CollisionShape(
        tuple(simplified), "decomposition", n_hull, hull_vol, vol,
        f"hull/mesh volume {ratio:.2f}: CoACD decomposition into {len(simplified)} convex parts "
        f"of at most {n} vertices (volume {parts_vol / vol:.2f} of the mesh's)",
    )  # fmt: skip


def object_args(objects, config: CollisionConfig | None = None) -> list[tuple]:
    """The compiled core's object tuples ``(vertices, faces, pose, density, decompose, parts)``
    of :class:`dexman.sim.SceneObject` s: ``parts`` is None where the shape is the mesh's own
    hull (the mesh's vertices give the same body), else the convex parts by ``config``."""
    out = []
    for o in objects:
        shape = collision_shape(o.vertices, o.faces, config)
        parts = None if shape.is_plain_hull else list(shape.parts)
        out.append((o.vertices, o.faces, o.pose, float(o.density), False, parts))
    return out


class _DecompositionFailed(Exception):
    pass


def _decompose(v: np.ndarray, f: np.ndarray, cfg: CollisionConfig) -> list[np.ndarray]:
    """CoACD's convex parts ``[(K, 3), ...]`` of the mesh, computed in a subprocess."""
    try:
        import coacd  # noqa: F401  (installed with dexman; checked here for a clear message)
    except ImportError as exc:
        raise _DecompositionFailed("the coacd package is not installed") from exc
    with tempfile.TemporaryDirectory(prefix="dexman-coacd-") as tmp:
        src, out = Path(tmp) / "mesh.npz", Path(tmp) / "parts.npz"
        np.savez(src, vertices=v, faces=f)
        settings = json.dumps({
            "threshold": cfg.threshold, "max_convex_hull": cfg.max_parts,
            "max_ch_vertex": cfg.max_hull_vertices, "seed": cfg.seed,
        })  # fmt: skip
        env = dict(os.environ)
        if "DEXMAN_NUM_THREADS" in os.environ:
            env["OMP_NUM_THREADS"] = os.environ["DEXMAN_NUM_THREADS"]
        try:
            run = subprocess.run(
                [sys.executable, "-m", "dexman.collision", str(src), str(out), settings],
                capture_output=True, text=True, timeout=cfg.timeout, env=env,
            )  # fmt: skip
        except subprocess.TimeoutExpired as exc:
            raise _DecompositionFailed(f"over the {cfg.timeout:g} s timeout") from exc
        if run.returncode != 0 or not out.is_file():
            tail = (run.stderr or run.stdout).strip().splitlines()[-1:] or ["no message"]
            raise _DecompositionFailed(f"CoACD exited with {run.returncode}: {tail[0]}")
        with np.load(out) as z:
            return [np.asarray(z[k], np.float64) for k in sorted(z.files, key=lambda k: int(k))]


def _decompose_main(args: list[str]) -> int:
    """``python -m dexman.collision MESH.npz OUT.npz SETTINGS_JSON``: CoACD's parts into OUT."""
    import coacd

    src, out, settings = args
    s = json.loads(settings)
    with np.load(src) as z:
        mesh = coacd.Mesh(z["vertices"], z["faces"].astype(np.int32))
    coacd.set_log_level("error")
    # Fewer tree-search nodes and iterations and coarser sampling than CoACD's defaults: a
    # mug in about a minute on one core instead of three, its handle's opening kept.
    parts = coacd.run_coacd(
        mesh, threshold=s["threshold"], max_convex_hull=s["max_convex_hull"], decimate=True,
        max_ch_vertex=s["max_ch_vertex"], seed=s["seed"], preprocess_resolution=40,
        resolution=1000, mcts_nodes=15, mcts_iterations=60,
    )  # fmt: skip
    np.savez(out, **{str(i): np.asarray(pv, np.float64) for i, (pv, _) in enumerate(parts)})
    return 0


if __name__ == "__main__":
    sys.exit(_decompose_main(sys.argv[1:]))
