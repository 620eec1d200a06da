"""Rasterisation, vertex-projection silhouettes and the depth tools of App. A (affine
alignment, unprojection, hand-width scale) against ray casting, numpy and hand-computed
values."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation
from trimesh.ray.ray_triangle import RayMeshIntersector

from dexman import DexmanError, geom
from dexman.errors import DegenerateGeometryError, InvalidInputError

from conftest import YCB_NAMES, pose, ref_silhouette
from conftest import random_rotation as rot
from conftest import transform as apply
from conftest import ycb_centered as load_ycb

ZNEAR = 1e-3


# --------------------------------------------------------------------------- helpers


def intrinsics(f, cx, cy, fy=None, skew=0.0) -> np.ndarray:
    return np.array([[f, skew, cx], [0.0, f if fy is None else fy, cy], [0.0, 0.0, 1.0]])


def ray_cast(verts, faces, T, K, height, width, znear=0.0):
    """Reference depth/mask: the camera-z of the nearest hit (with z ≥ znear) of the ray
    through each pixel centre, K⁻¹[u, v, 1], by trimesh's pure-numpy ray-triangle test."""
    mesh = trimesh.Trimesh(apply(T, verts), faces, process=False)
    v, u = np.mgrid[0:height, 0:width]
    pix = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], 1).astype(np.float64)
    dirs = pix @ np.linalg.inv(K).T
    loc, ray, _ = RayMeshIntersector(mesh).intersects_location(
        np.zeros_like(dirs), dirs, multiple_hits=True
    )
    keep = loc[:, 2] >= znear
    loc, ray = loc[keep], ray[keep]
    depth = np.full(height * width, np.inf)
    np.minimum.at(depth, ray, loc[:, 2])
    mask = np.isfinite(depth)
    return np.where(mask, depth, 0.0).reshape(height, width), mask.reshape(height, width)


def square(half=0.1):
    v = np.array([[-half, -half, 0.0], [half, -half, 0.0], [half, half, 0.0], [-half, half, 0.0]])
    return v, np.array([[0, 1, 2], [0, 2, 3]])


# --------------------------------------------------------------------------- rasterize


@pytest.mark.parametrize("name", YCB_NAMES)
def test_rasterize_matches_ray_casting_on_ycb(name):
    verts, faces = load_ycb(name)
    rng = np.random.default_rng(sum(map(ord, name)))
    height, width, z = 48, 64, 0.4
    extent = np.linalg.norm(verts.max(0) - verts.min(0))
    f = 1.1 * height * z / extent  # the object spans most of the image height
    K = intrinsics(f, 31.7, 23.4)
    T = pose(rot(rng), [0.005, -0.003, z])
    img = geom.rasterize(verts, faces, T, K, height, width)
    depth, mask = img.depth, img.mask
    assert depth.shape == mask.shape == (height, width)
    assert depth.dtype == np.float64 and mask.dtype == np.bool_
    ref_depth, ref_mask = ray_cast(verts, faces, T, K, height, width)
    n_obj = ref_mask.sum()
    assert n_obj > 0.15 * height * width
    assert (mask ^ ref_mask).sum() <= 0.02 * n_obj
    both = mask & ref_mask
    np.testing.assert_allclose(depth[both], ref_depth[both], rtol=0, atol=1e-6)
    assert np.all(depth[~mask] == 0.0)
    assert np.all(np.isfinite(depth))


def test_rasterize_batch_equals_single_calls():
    verts, faces = load_ycb("005_tomato_soup_can")
    rng = np.random.default_rng(20)
    K = intrinsics(300.0, 40.0, 30.0)
    Ts = np.stack([pose(rot(rng), [rng.normal(scale=0.02), 0.0, 0.4]) for _ in range(5)])
    img = geom.rasterize(verts, faces, Ts, K, 60, 80)
    depth, mask = img.depth, img.mask
    assert depth.shape == mask.shape == (5, 60, 80)
    for i, T in enumerate(Ts):
        img = geom.rasterize(verts, faces, T, K, 60, 80)
        d, m = img.depth, img.mask
        np.testing.assert_array_equal(depth[i], d)
        np.testing.assert_array_equal(mask[i], m)
    # The frames differ (the batch does not repeat one render).
    assert not np.array_equal(mask[0], mask[1])


NEAR_PLANE_CASES = [
    # The can beside the camera, half behind it; the bottle around the camera.
    ("005_tomato_soup_can", np.eye(3), [0.06, 0.0, 0.03]),
    ("006_mustard_bottle", Rotation.from_euler("x", 80, degrees=True).as_matrix(), [0.02, 0.01, 0]),
]


@pytest.mark.parametrize(("name", "R", "t"), NEAR_PLANE_CASES)
def test_rasterize_clips_at_the_near_plane(name, R, t):
    verts, faces = load_ycb(name)
    K = intrinsics(20.0, 15.5, 11.5)  # wide field of view
    T = pose(R, t)
    cam_z = apply(T, verts)[:, 2]
    assert cam_z.min() < -0.02 and cam_z.max() > 0.03
    img = geom.rasterize(verts, faces, T, K, 24, 32)
    depth, mask = img.depth, img.mask
    assert mask.sum() > 100
    assert np.all(np.isfinite(depth))
    assert np.all(depth[mask] >= ZNEAR)
    assert np.all(depth[~mask] == 0.0)
    # Ray casting restricted to hits in front of the near plane agrees.
    ref_depth, ref_mask = ray_cast(verts, faces, T, K, 24, 32, znear=ZNEAR)
    assert (mask ^ ref_mask).sum() <= 0.02 * ref_mask.sum()
    both = mask & ref_mask
    np.testing.assert_allclose(depth[both], ref_depth[both], rtol=0, atol=1e-6)


def test_rasterize_triangle_crossing_the_camera_plane():
    # A triangle from z = −1 to z = 1 straight ahead must not wrap around the image.
    v = np.array([[0.0, 0.0, -1.0], [0.05, 0.0, 1.0], [-0.05, 0.0, 1.0]])
    img = geom.rasterize(v, [[0, 1, 2]], np.eye(4), intrinsics(50.0, 16.0, 16.0), 32, 32)
    depth, mask = img.depth, img.mask
    assert np.all(np.isfinite(depth))
    assert np.all(depth[mask] >= ZNEAR)
    # A triangle entirely behind the camera draws nothing.
    img = geom.rasterize(
        -v - [0, 0, 1.5], [[0, 1, 2]], np.eye(4), intrinsics(50.0, 16.0, 16.0), 32, 32
    )
    depth, mask = img.depth, img.mask
    assert not mask.any() and not depth.any()


def test_rasterize_fronto_parallel_square_hand_computed():
    v, f = square(0.1)
    T = pose(np.eye(3), [0.0, 0.0, 1.0])
    # u, v = 100 · (±0.1) / 1 + 31.5 ∈ [21.5, 41.5]: pixel centres 22..41 in each direction.
    img = geom.rasterize(v, f, T, intrinsics(100.0, 31.5, 31.5), 64, 64)
    depth, mask = img.depth, img.mask
    expected = np.zeros((64, 64), bool)
    expected[22:42, 22:42] = True
    np.testing.assert_array_equal(mask, expected)
    np.testing.assert_allclose(depth[mask], 1.0, rtol=0, atol=1e-12)
    assert np.all(depth[~mask] == 0.0)


def test_rasterize_rectangle_anisotropic_focal_hand_computed():
    # x ∈ [0, 0.1], y ∈ [−0.05, 0.05] at z = 2 with fx = 200, fy = 100, cx = 10.25,
    # cy = 20.25: u ∈ [10.25, 20.25] → columns 11..20; v ∈ [17.75, 22.75] → rows 18..22.
    v = np.array([[0.0, -0.05, 0.0], [0.1, -0.05, 0.0], [0.1, 0.05, 0.0], [0.0, 0.05, 0.0]])
    f = np.array([[0, 2, 1], [0, 3, 2]])  # the other winding
    K = intrinsics(200.0, 10.25, 20.25, fy=100.0)
    img = geom.rasterize(v, f, pose(np.eye(3), [0, 0, 2.0]), K, 40, 30)
    depth, mask = img.depth, img.mask
    expected = np.zeros((40, 30), bool)
    expected[18:23, 11:21] = True
    np.testing.assert_array_equal(mask, expected)
    np.testing.assert_allclose(depth[mask], 2.0, rtol=0, atol=1e-12)


def test_rasterize_tilted_plane_depth_is_perspective_correct():
    # The plane z = 1 + 0.5 x: the ray (x', y', 1)·s with x' = (u − cx)/fx hits it at
    # s = z = 1 / (1 − 0.5 x'). Linear interpolation of z in screen space would be wrong.
    half = 0.3
    v = np.array([[-half, -half, 0.0], [half, -half, 0.0], [half, half, 0.0], [-half, half, 0.0]])
    v[:, 2] = 0.5 * v[:, 0]
    f = np.array([[0, 1, 2], [0, 2, 3]])
    K = intrinsics(40.0, 20.3, 15.6)
    img = geom.rasterize(v, f, pose(np.eye(3), [0, 0, 1.0]), K, 32, 40)
    depth, mask = img.depth, img.mask
    assert mask.sum() > 200
    rows, cols = np.nonzero(mask)
    xn = (cols - K[0, 2]) / K[0, 0]
    np.testing.assert_allclose(depth[mask], 1.0 / (1.0 - 0.5 * xn), rtol=0, atol=1e-12)
    # Pixel coverage: the ray hits the plane with |x|, |y| ≤ 0.3.
    yn = (rows - K[1, 2]) / K[1, 1]
    z = 1.0 / (1.0 - 0.5 * xn)
    assert np.all(np.abs(xn * z) <= half + 1e-9) and np.all(np.abs(yn * z) <= half + 1e-9)


def test_rasterize_keeps_the_nearest_surface():
    # Two squares, the nearer one smaller: its depth wins where they overlap.
    v1, f1 = square(0.2)
    v2, f2 = square(0.05)
    v = np.concatenate([v1 + np.array([0, 0, 1.0]), v2 + np.array([0, 0, 0.5])])
    f = np.concatenate([f1, f2 + 4])
    K = intrinsics(50.0, 24.5, 24.5)
    img = geom.rasterize(v, f, np.eye(4), K, 50, 50)
    depth, mask = img.depth, img.mask
    # Near square: 50·0.05/0.5 = 5 px → u ∈ [19.5, 29.5], 10×10 pixels at depth 0.5.
    near = np.zeros((50, 50), bool)
    near[20:30, 20:30] = True
    np.testing.assert_allclose(depth[near], 0.5, atol=1e-12)
    # Far square: 50·0.2/1 = 10 px → u ∈ [14.5, 34.5], 20×20 pixels.
    far = np.zeros((50, 50), bool)
    far[15:35, 15:35] = True
    np.testing.assert_array_equal(mask, far)
    np.testing.assert_allclose(depth[far & ~near], 1.0, atol=1e-12)


# --------------------------------------------------------------------------- silhouette


def test_silhouette_matches_numpy_on_ycb():
    verts, _ = load_ycb("006_mustard_bottle")
    rng = np.random.default_rng(21)
    K = intrinsics(250.0, 39.7, 30.2, skew=3.0)
    for _ in range(4):
        # Poses near the image border so that some vertices fall outside it.
        T = pose(rot(rng), [rng.uniform(-0.12, 0.12), rng.uniform(-0.1, 0.1), 0.5])
        got = geom.silhouette(verts, T, K, 60, 80)
        assert got.shape == (60, 80) and got.dtype == np.bool_
        np.testing.assert_array_equal(got, ref_silhouette(verts, T, K, 60, 80))
        assert got.any()


def test_silhouette_random_points_with_some_behind_the_camera():
    rng = np.random.default_rng(22)
    K = intrinsics(30.0, 15.0, 10.0)
    pts = rng.uniform([-1, -1, -0.5], [1, 1, 2.0], size=(300, 3))
    got = geom.silhouette(pts, np.eye(4), K, 21, 31)
    np.testing.assert_array_equal(got, ref_silhouette(pts, np.eye(4), K, 21, 31))


def test_silhouette_hand_computed_cross():
    K = intrinsics(100.0, 0.0, 0.0)
    # One point projecting to (u, v) = (10.3, 5.6) → pixel (row 6, col 10), plus its 4-cross.
    got = geom.silhouette([[0.103, 0.056, 1.0]], np.eye(4), K, 12, 16)
    expected = np.zeros((12, 16), bool)
    expected[6, 9:12] = True
    expected[5:8, 10] = True
    np.testing.assert_array_equal(got, expected)
    # A corner pixel keeps only its in-image neighbours; a point behind the camera marks
    # nothing.
    got = geom.silhouette([[0.0, 0.0, 1.0], [0.05, 0.05, -1.0]], np.eye(4), K, 12, 16)
    expected = np.zeros((12, 16), bool)
    expected[0, 0] = expected[0, 1] = expected[1, 0] = True
    np.testing.assert_array_equal(got, expected)


# --------------------------------------------------------------------------- affine_align


def lstsq_affine(src, dst, sel):
    A = np.stack([src[sel], np.ones(sel.sum())], 1)
    (alpha, beta), *_ = np.linalg.lstsq(A, dst[sel], rcond=None)
    return alpha, beta


def test_affine_align_matches_lstsq():
    rng = np.random.default_rng(23)
    src = rng.uniform(0.4, 2.0, size=(48, 64))
    dst = 1.3 * src + 0.12 + rng.normal(scale=0.02, size=src.shape)
    # Missing and invalid depths in either map.
    src[rng.uniform(size=src.shape) < 0.1] = 0.0
    dst[rng.uniform(size=src.shape) < 0.1] = 0.0
    src[0, :5] = [-1.0, np.nan, np.inf, -np.inf, -0.0]
    dst[1, :3] = [-0.5, np.nan, np.inf]
    mask = rng.uniform(size=src.shape) < 0.6
    usable = (src > 0) & (dst > 0) & np.isfinite(src) & np.isfinite(dst)
    fit = geom.affine_align(src, dst, mask)
    alpha, beta = fit.alpha, fit.beta
    ref = lstsq_affine(src, dst, mask & usable)
    np.testing.assert_allclose([alpha, beta], ref, rtol=1e-9, atol=1e-12)
    assert abs(alpha - 1.3) < 0.02 and abs(beta - 0.12) < 0.03
    # Without a mask every usable pixel counts; the mask changes the answer.
    fit = geom.affine_align(src, dst)
    got = (fit.alpha, fit.beta)
    np.testing.assert_allclose(got, lstsq_affine(src, dst, usable), rtol=1e-9, atol=1e-12)
    assert got != (alpha, beta)
    # 1-D depth lists work too.
    fit = geom.affine_align(src.ravel(), dst.ravel(), mask.ravel())
    np.testing.assert_allclose((fit.alpha, fit.beta), (alpha, beta), rtol=1e-12)


def test_affine_align_exact_map_and_masked_outliers():
    rng = np.random.default_rng(24)
    src = rng.uniform(0.5, 1.5, size=(20, 30))
    dst = 0.8 * src - 0.05
    mask = np.ones(src.shape, bool)
    dst[:3] = 10.0  # outliers outside the mask
    mask[:3] = False
    fit = geom.affine_align(src, dst, mask)
    alpha, beta = fit.alpha, fit.beta
    assert alpha == pytest.approx(0.8, abs=1e-12) and beta == pytest.approx(-0.05, abs=1e-12)
    # Two pixels are enough: (1, 2) → (3, 5) gives α = 2, β = 1.
    fit = geom.affine_align([1.0, 2.0], [3.0, 5.0])
    assert (fit.alpha, fit.beta) == pytest.approx((2.0, 1.0))


def test_affine_align_degenerate():
    src = np.full((10, 10), 1.5)
    with pytest.raises(DegenerateGeometryError, match=r"^d_src"):
        geom.affine_align(src, np.linspace(1, 2, 100).reshape(10, 10))
    # Fewer than two usable pixels: one valid, or all masked out, or all missing.
    src = np.linspace(1, 2, 100).reshape(10, 10)
    one = np.zeros_like(src)
    one[3, 4] = 1.0
    with pytest.raises(DegenerateGeometryError, match=r"^mask"):
        geom.affine_align(src, one)
    with pytest.raises(DegenerateGeometryError):
        geom.affine_align(src, src, np.zeros(src.shape, bool))
    with pytest.raises(DegenerateGeometryError):
        geom.affine_align(np.zeros((4, 4)), np.ones((4, 4)))
    # Constant over the mask although not over the image.
    mask = np.zeros(src.shape, bool)
    mask[0, 0] = mask[9, 9] = True
    src2 = src.copy()
    src2[9, 9] = src2[0, 0]
    with pytest.raises(DegenerateGeometryError):
        geom.affine_align(src2, src, mask)


# --------------------------------------------------------------------------- unproject_depth


@pytest.mark.parametrize("skew", [0.0, 2.5])
def test_unproject_depth_reprojects_to_pixel_centres(skew):
    rng = np.random.default_rng(25)
    H, W = 30, 40
    K = intrinsics(120.0, 19.3, 14.8, fy=110.0, skew=skew)
    depth = rng.uniform(0.3, 2.0, size=(H, W))
    depth[rng.uniform(size=depth.shape) < 0.2] = 0.0
    depth[0, :3] = [-1.0, np.nan, np.inf]
    mask = rng.uniform(size=depth.shape) < 0.7
    for m in (mask, None):
        pts = geom.unproject_depth(depth, K, m)
        sel = (depth > 0) & np.isfinite(depth) & (True if m is None else m)
        rows, cols = np.nonzero(sel)  # row-major order
        assert pts.shape == (sel.sum(), 3)
        q = pts @ K.T
        np.testing.assert_allclose(q[:, 0] / q[:, 2], cols, rtol=0, atol=1e-9)
        np.testing.assert_allclose(q[:, 1] / q[:, 2], rows, rtol=0, atol=1e-9)
        np.testing.assert_allclose(pts[:, 2], depth[sel], rtol=0, atol=0)


def test_unproject_rendered_depth_lies_on_the_surface():
    # Rasterised depth unprojected lands on the mesh (a plane here: z = 1 + 0.5 x).
    v, f = square(0.3)
    v[:, 2] = 0.5 * v[:, 0]
    K = intrinsics(40.0, 20.3, 15.6)
    img = geom.rasterize(v, f, pose(np.eye(3), [0, 0, 1.0]), K, 32, 40)
    depth, mask = img.depth, img.mask
    pts = geom.unproject_depth(depth, K, mask)
    assert len(pts) == mask.sum()
    np.testing.assert_allclose(pts[:, 2], 1.0 + 0.5 * pts[:, 0], atol=1e-12)


def test_unproject_depth_hand_computed():
    K = intrinsics(100.0, 1.0, 0.5)
    depth = np.array([[2.0, 0.0, 1.0], [0.0, 0.5, 0.0]])
    pts = geom.unproject_depth(depth, K)
    # (row 0, col 0): x = (0 − 1)/100 · 2, y = (0 − 0.5)/100 · 2; and so on.
    expected = [[-0.02, -0.01, 2.0], [0.01, -0.005, 1.0], [0.0, 0.0025, 0.5]]
    np.testing.assert_allclose(pts, expected, atol=1e-15)
    assert geom.unproject_depth(np.zeros((3, 3)), K).shape == (0, 3)


# --------------------------------------------------------------------------- hand_width_scale


def test_hand_width_scale_synthetic():
    rng = np.random.default_rng(26)
    hand = rng.normal(scale=0.04, size=(778, 3)) + np.array([0.05, 0.0, 0.6])
    for s in (0.5, 1.0, 1.7):
        # The depth points are the hand seen with depth too small by 1/s: every coordinate of
        # an unprojected point scales with its depth.
        assert geom.hand_width_scale(hand, hand / s) == pytest.approx(s, rel=1e-12)
    # Hand-computed: widths 0.2 and 0.1 along x (y and z do not matter).
    assert geom.hand_width_scale(
        [[0.0, 0, 0], [0.2, 5, 5]], [[1.0, 0, 0], [1.1, 0, 9], [1.05, 3, 0]]
    ) == pytest.approx(2.0)


def test_hand_width_scale_from_rescaled_depth():
    # A box "hand" rendered into depth, then the depth divided by s: unprojecting both and
    # comparing the widths gives back s.
    box = trimesh.creation.box(extents=(0.09, 0.02, 0.1))
    v, f = np.asarray(box.vertices), np.asarray(box.faces)
    K = intrinsics(300.0, 39.5, 29.5)
    img = geom.rasterize(v, f, pose(np.eye(3), [0.01, 0.0, 0.5]), K, 60, 80)
    depth, mask = img.depth, img.mask
    metric = geom.unproject_depth(depth, K, mask)
    s = 1.35
    scaled = geom.unproject_depth(depth / s, K, mask)
    assert geom.hand_width_scale(metric, scaled) == pytest.approx(s, rel=1e-12)


def test_hand_width_scale_degenerate():
    with pytest.raises(DegenerateGeometryError, match=r"^hand_points"):
        geom.hand_width_scale([[0.1, 0, 0], [0.1, 1, 1]], [[0.0, 0, 0], [1.0, 0, 0]])
    with pytest.raises(DegenerateGeometryError, match=r"^depth_points"):
        geom.hand_width_scale([[0.0, 0, 0], [1.0, 0, 0]], [[0.3, 0, 0]])
    with pytest.raises(InvalidInputError, match=r"^depth_points"):
        geom.hand_width_scale([[0.0, 0, 0], [1.0, 0, 0]], np.zeros((0, 3)))
    with pytest.raises(InvalidInputError, match=r"^hand_points"):
        geom.hand_width_scale([[np.nan, 0, 0], [1.0, 0, 0]], [[0.0, 0, 0], [1.0, 0, 0]])


# --------------------------------------------------------------------------- bad input


def _raises(match, fn, *args, **kwargs):
    with pytest.raises(DexmanError, match=match) as info:
        fn(*args, **kwargs)
    assert isinstance(info.value, InvalidInputError)
    assert isinstance(info.value, ValueError)


def test_rasterize_and_silhouette_bad_input():
    v, f = square(0.1)
    T = pose(np.eye(3), [0, 0, 1.0])
    K = intrinsics(100.0, 31.5, 31.5)
    bad_fx, bad_fy, bad_row, nan_K = K.copy(), K.copy(), K.copy(), K.copy()
    bad_fx[0, 0] = 0.0
    bad_fy[1, 1] = -100.0
    bad_row[2] = [0.0, 0.0, 2.0]
    nan_K[0, 2] = np.nan
    bad_v = v.copy()
    bad_v[1, 2] = np.nan
    scaled = T.copy()
    scaled[:3, :3] *= 1.01
    nan_T = T.copy()
    nan_T[0, 3] = np.nan

    def render(vv=v, ff=f, TT=T, KK=K, h=64, w=64):
        return geom.rasterize(vv, ff, TT, KK, h, w)

    for Kb in (bad_fx, bad_fy, bad_row, nan_K, K[:2]):
        _raises(r"^K", render, KK=Kb)
        _raises(r"^K", geom.silhouette, v, T, Kb, 64, 64)
    _raises(r"^vertices", render, vv=bad_v)
    _raises(r"^vertices", render, vv=v[:, :2])
    _raises(r"^vertices", geom.silhouette, bad_v, T, K, 64, 64)
    _raises(r"^faces", render, ff=[[0, 1, 4]])
    _raises(r"^faces", render, ff=[[0, -1, 2]])
    _raises(r"^faces", render, ff=f.astype(np.float64))
    _raises(r"^faces", render, ff=f[:, :2])
    _raises(r"^faces", render, ff=np.zeros((0, 3), np.int64))
    _raises(r"^height", render, h=0)
    _raises(r"^width", render, w=0)
    _raises(r"^height", render, h=2.5)
    _raises(r"^height", geom.silhouette, v, T, K, 0, 64)
    for Tb in (T[:3], np.eye(3), np.stack([T[:3]] * 2), np.zeros((2, 2, 4, 4))):
        _raises(r"^T", render, TT=Tb)
    _raises(r"^T", geom.silhouette, v, T[:3], K, 64, 64)
    _raises(r"^T", render, TT=scaled)
    _raises(r"^T", render, TT=nan_T)
    _raises(r"^T\[1\]", render, TT=np.stack([T, scaled]))
    _raises(r"^T", geom.silhouette, v, scaled, K, 64, 64)


def test_depth_tools_bad_input():
    K = intrinsics(100.0, 10.0, 10.0)
    depth = np.ones((20, 20))
    bad_K = K.copy()
    bad_K[2, 0] = 0.1
    _raises(r"^K", geom.unproject_depth, depth, bad_K)
    _raises(r"^K", geom.unproject_depth, depth, intrinsics(-1.0, 10.0, 10.0))
    _raises(r"^mask", geom.unproject_depth, depth, K, np.ones((20, 19), bool))
    _raises(r"^depth", geom.unproject_depth, np.ones((2, 20, 20)), K)
    _raises(r"^d_dst", geom.affine_align, depth, depth[:, :-1])
    _raises(r"^mask", geom.affine_align, depth, depth, np.ones((20, 19), bool))
    _raises(r"^d_src", geom.affine_align, "not a depth", depth)
    _raises(r"^hand_points", geom.hand_width_scale, np.ones((5, 2)), np.ones((5, 3)))


def test_affine_align_far_from_zero_and_on_stacks():
    rng = np.random.default_rng(0)
    for base, spread in ((1e4, 1e-3), (1e5, 1e-2)):
        s = base + rng.uniform(0.5, 1.5, (48, 64)) * spread
        fit = geom.affine_align(s, 2 * s + 1)
        a, b = fit.alpha, fit.beta
        assert a == pytest.approx(2, rel=1e-4)
    stack = rng.uniform(0.5, 1.5, (3, 8, 8))
    fit = geom.affine_align(stack, 0.5 * stack + 0.25)
    a, b = fit.alpha, fit.beta
    assert (a, b) == (pytest.approx(0.5), pytest.approx(0.25))
