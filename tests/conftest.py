"""Shared fixtures: seeded generators, random rigid transforms and the shared YCB meshes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

YCB_DIR = Path(__file__).resolve().parents[2] / "shared" / "assets" / "ycb"
CLIP = Path(__file__).resolve().parents[2] / "shared" / "assets" / "hand_video" / "test_video.mp4"
REAL_RGBD = Path(__file__).resolve().parents[2] / "shared" / "assets" / "real_rgbd" / "task_3"
"""A real clip of a person's open hand (MediaPipe's test media)."""


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random rotation matrix (QR of a Gaussian matrix, sign-fixed)."""
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def random_pose(rng: np.random.Generator, scale: float = 1.0) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = random_rotation(rng)
    T[:3, 3] = rng.normal(scale=scale, size=3)
    return T


def transform(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    return p @ T[:3, :3].T + T[:3, 3]


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


def pose(R: np.ndarray, t) -> np.ndarray:
    """The 4×4 transform ``[[R, t], [0, 1]]``."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def load_ycb(name: str):
    """A YCB mesh (trimesh, unprocessed so duplicate seam vertices stay); skips when ../shared
    is absent."""
    trimesh = pytest.importorskip("trimesh")
    path = YCB_DIR / f"{name}_textured.obj"
    if not path.is_file():
        pytest.skip(f"YCB mesh {path} not present")
    return trimesh.load(path, force="mesh", process=False)


def ycb_centered(name: str = "005_tomato_soup_can") -> tuple[np.ndarray, np.ndarray]:
    """Vertices (centred on their bounding box) and int64 faces of a YCB mesh."""
    mesh = load_ycb(name)
    v = np.asarray(mesh.vertices, dtype=np.float64)
    return v - 0.5 * (v.min(0) + v.max(0)), np.asarray(mesh.faces, dtype=np.int64)


def ref_silhouette(verts, T, K, height, width) -> np.ndarray:
    """Vertex-projection silhouette with a 1-pixel cross dilation, in numpy."""
    c = transform(T, verts)
    c = c[c[:, 2] > 0]
    q = c @ K.T
    uv = q[:, :2] / q[:, 2:]
    uv = np.sign(uv) * np.floor(np.abs(uv) + 0.5)  # round half away from zero
    ok = (uv[:, 0] >= 0) & (uv[:, 0] < width) & (uv[:, 1] >= 0) & (uv[:, 1] < height)
    hit = np.zeros((height, width), bool)
    hit[uv[ok, 1].astype(int), uv[ok, 0].astype(int)] = True
    out = hit.copy()
    out[:, :-1] |= hit[:, 1:]
    out[:, 1:] |= hit[:, :-1]
    out[:-1, :] |= hit[1:, :]
    out[1:, :] |= hit[:-1, :]
    return out


YCB_NAMES = ("003_cracker_box", "005_tomato_soup_can", "006_mustard_bottle")


@pytest.fixture(params=YCB_NAMES)
def ycb_mesh(request):
    """Each real YCB mesh in turn (see ``load_ycb``)."""
    return load_ycb(request.param)
