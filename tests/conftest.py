"""Shared fixtures: seeded generators, random rigid transforms and the shared YCB meshes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

YCB_DIR = Path(__file__).resolve().parents[2] / "shared" / "assets" / "ycb"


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


def ycb_paths() -> list[Path]:
    return sorted(YCB_DIR.glob("*.obj")) if YCB_DIR.is_dir() else []


@pytest.fixture(params=["003_cracker_box", "005_tomato_soup_can", "006_mustard_bottle"])
def ycb_mesh(request):
    """A real YCB mesh (trimesh, unprocessed so duplicate seam vertices stay); skipped when
    ../shared is absent."""
    trimesh = pytest.importorskip("trimesh")
    path = YCB_DIR / f"{request.param}_textured.obj"
    if not path.is_file():
        pytest.skip(f"{path} not present")
    return trimesh.load(path, force="mesh", process=False)
