"""Pose metrics of DexMan App. B (ADD-S, ADD, first-frame alignment, AUC, VSD, mask IoU,
failure rate, temporal stability) against brute-force numpy/scipy references and
hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist
from scipy.spatial.transform import Rotation

from dexman import DexmanError, geom
from dexman.errors import InvalidInputError

from conftest import load_ycb, pose, ycb_centered
from conftest import random_rotation as rot
from conftest import ref_silhouette as conftest_silhouette
from conftest import transform as apply

# Camera of the image-based metrics: 160×120, fx = fy = 500, principal point at the centre.
H, W = 120, 160
K = np.array([[500.0, 0.0, 79.5], [0.0, 500.0, 59.5], [0.0, 0.0, 1.0]])


# --------------------------------------------------------------------------- helpers


def random_poses(rng: np.random.Generator, n: int, scale: float = 0.3) -> np.ndarray:
    return np.stack([pose(rot(rng), rng.normal(scale=scale, size=3)) for _ in range(n)])


def small_rot(rng: np.random.Generator, angle: float) -> np.ndarray:
    axis = rng.normal(size=3)
    return Rotation.from_rotvec(axis / np.linalg.norm(axis) * angle).as_matrix()


def ref_align(T_pred: np.ndarray, T_gt: np.ndarray) -> np.ndarray:
    dR = T_gt[0, :3, :3] @ T_pred[0, :3, :3].T
    dt = T_gt[0, :3, 3] - dR @ T_pred[0, :3, 3]
    out = np.tile(np.eye(4), (len(T_pred), 1, 1))
    out[:, :3, :3] = dR @ T_pred[:, :3, :3]
    out[:, :3, 3] = T_pred[:, :3, 3] @ dR.T + dt
    return out


def ref_add_s(T_pred, T_gt, x, align):
    Tp = ref_align(T_pred, T_gt) if align else T_pred
    return np.array(
        [cdist(apply(p, x), apply(g, x)).min(1).mean() for p, g in zip(Tp, T_gt, strict=True)]
    )


def ref_add(T_pred, T_gt, x, align):
    Tp = ref_align(T_pred, T_gt) if align else T_pred
    return np.array(
        [
            np.linalg.norm(apply(p, x) - apply(g, x), axis=1).mean()
            for p, g in zip(Tp, T_gt, strict=True)
        ]
    )


def ref_auc_dense(values, hi, lo=0.0, higher_is_better=False, n=100001):
    tau = np.linspace(lo, hi, n)
    v = np.asarray(values)[:, None]
    success = (v >= tau) if higher_is_better else (v <= tau)
    return success.mean()


def ref_vsd(T_pred, T_gt, verts, faces, depth, masks, delta, align):
    Tp = ref_align(T_pred, T_gt) if align else T_pred
    out = []
    for f in range(len(Tp)):
        img = geom.rasterize(verts, faces, Tp[f], K, H, W)
        rd, rm = img.depth, img.mask
        sel = rm & masks[f] & (depth[f] > 0)
        n = sel.sum()
        out.append(0.0 if n == 0 else np.mean(np.abs(rd[sel] - depth[f][sel]) < delta))
    return np.array(out)


def ref_temporal(T_pred, T_gt):
    scores = []
    for i in range(len(T_pred) - 1):
        dp = np.linalg.inv(T_pred[i]) @ T_pred[i + 1]
        dg = np.linalg.inv(T_gt[i]) @ T_gt[i + 1]
        e_t = np.linalg.norm(dp[:3, 3] - dg[:3, 3])
        e_r = Rotation.from_matrix(dp[:3, :3] @ dg[:3, :3].T).magnitude()
        scores.append(0.5 * np.exp(-e_t / 0.01) + 0.5 * np.exp(-e_r / 0.1))
    s = np.array(scores)
    return s.mean(), s.std(ddof=0), s


def ref_silhouette(verts, T, height=H, width=W):
    return conftest_silhouette(verts, T, K, height, width)


def ref_iou(a, b):
    union = np.logical_or(a, b).sum()
    return 1.0 if union == 0 else np.logical_and(a, b).sum() / union


def camera_trajectory(rng: np.random.Generator, n: int, z: float = 0.5) -> np.ndarray:
    """Object-to-camera poses of an object wobbling in front of the camera."""
    R0 = rot(rng)
    return np.stack(
        [
            pose(small_rot(rng, 0.3) @ R0, [rng.normal(scale=0.01), rng.normal(scale=0.01), z])
            for _ in range(n)
        ]
    )


# --------------------------------------------------------------------------- alignment, ADD(-S)


def test_align_first_frame_matches_formula():
    rng = np.random.default_rng(0)
    T_pred, T_gt = random_poses(rng, 7), random_poses(rng, 7)
    out = geom.align_first_frame(T_pred, T_gt)
    assert out.shape == (7, 4, 4)
    np.testing.assert_allclose(out, ref_align(T_pred, T_gt), rtol=0, atol=1e-12)
    # Frame 0 coincides with the truth, and relative motions are unchanged.
    np.testing.assert_allclose(out[0], T_gt[0], atol=1e-12)
    for i in range(6):
        np.testing.assert_allclose(
            np.linalg.inv(out[i]) @ out[i + 1],
            np.linalg.inv(T_pred[i]) @ T_pred[i + 1],
            atol=1e-12,
        )


def test_align_first_frame_hand_computed():
    # Prediction: pure translation (1, 0, 0) at frame 0, (1, 1, 0) at frame 1; truth at frame
    # 0 is a 90° rotation about z with translation (0, 0, 2). ΔR = Rz(90°), Δt = (0, 0, 2) −
    # Rz(90°)(1, 0, 0) = (0, −1, 2), so frame 1 becomes [Rz | Rz(1, 1, 0) + Δt] = (−1, 0, 2).
    Rz = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    T_pred = np.stack([pose(np.eye(3), [1, 0, 0]), pose(np.eye(3), [1, 1, 0])])
    T_gt = np.stack([pose(Rz, [0, 0, 2]), pose(np.eye(3), [5, 5, 5])])
    out = geom.align_first_frame(T_pred, T_gt)
    np.testing.assert_allclose(out[0], T_gt[0], atol=1e-15)
    np.testing.assert_allclose(out[1], pose(Rz, [-1, 0, 2]), atol=1e-15)


@pytest.mark.parametrize("align", [True, False])
def test_add_s_matches_brute_force_on_random_points(align):
    rng = np.random.default_rng(1)
    x = rng.normal(scale=0.05, size=(700, 3))
    T_gt = random_poses(rng, 6)
    # Predictions near and far from the truth.
    T_pred = np.stack(
        [pose(small_rot(rng, 0.2 * i) @ g[:3, :3], g[:3, 3] + 0.02 * i) for i, g in enumerate(T_gt)]
    )
    T_pred[-1] = random_poses(rng, 1)[0]
    got = geom.add_s(T_pred, T_gt, x, align=align)
    assert got.shape == (6,) and got.dtype == np.float64
    np.testing.assert_allclose(got, ref_add_s(T_pred, T_gt, x, align), rtol=0, atol=1e-9)


@pytest.mark.parametrize("align", [True, False])
def test_add_s_matches_brute_force_on_ycb_vertices(align):
    rng = np.random.default_rng(2)
    verts = np.asarray(load_ycb("006_mustard_bottle").vertices)
    x = verts[rng.choice(len(verts), 2000, replace=False)]
    T_gt = camera_trajectory(rng, 5)
    T_pred = np.stack(
        [
            pose(small_rot(rng, 0.1) @ g[:3, :3], g[:3, 3] + rng.normal(scale=0.01, size=3))
            for g in T_gt
        ]
    )
    got = geom.add_s(T_pred, T_gt, x, align=align)
    np.testing.assert_allclose(got, ref_add_s(T_pred, T_gt, x, align), rtol=0, atol=1e-9)
    # ADD-S is never above ADD (the closest point is at most the corresponding one).
    assert np.all(got <= geom.add(T_pred, T_gt, x, align=align) + 1e-12)


def test_add_s_single_long_frame_matches_ckdtree():
    # One frame: the kernel parallelises over points instead of frames.
    rng = np.random.default_rng(3)
    x = rng.uniform(-0.1, 0.1, size=(20000, 3))
    T_gt, T_pred = random_poses(rng, 1), random_poses(rng, 1, scale=0.05)
    got = geom.add_s(T_pred, T_gt, x, align=False)
    d, _ = cKDTree(apply(T_gt[0], x)).query(apply(T_pred[0], x))
    np.testing.assert_allclose(got, [d.mean()], rtol=0, atol=1e-9)


def test_add_s_many_frames_matches_brute_force():
    # Many short frames: the kernel parallelises over frames.
    rng = np.random.default_rng(4)
    x = rng.normal(scale=0.05, size=(60, 3))
    T_gt, T_pred = random_poses(rng, 64), random_poses(rng, 64)
    for align in (True, False):
        np.testing.assert_allclose(
            geom.add_s(T_pred, T_gt, x, align=align),
            ref_add_s(T_pred, T_gt, x, align),
            rtol=0,
            atol=1e-9,
        )


def test_add_s_hand_computed():
    # Two model points 0.2 apart on x; the prediction is shifted by 0.05 along x: each point
    # is 0.05 from its own image, which is also the closest one → ADD-S = ADD = 0.05. Shifted
    # by 0.2 instead, one point lands on the other's image: ADD-S = (0 + 0.2) / 2, ADD = 0.2.
    x = np.array([[-0.1, 0.0, 0.0], [0.1, 0.0, 0.0]])
    T_gt = np.eye(4)[None]
    for shift, add_s_ref, add_ref in [(0.05, 0.05, 0.05), (0.2, 0.1, 0.2)]:
        T_pred = pose(np.eye(3), [shift, 0, 0])[None]
        assert geom.add_s(T_pred, T_gt, x, align=False)[0] == pytest.approx(add_s_ref, abs=1e-15)
        assert geom.add(T_pred, T_gt, x, align=False)[0] == pytest.approx(add_ref, abs=1e-15)
    # A symmetric object (square in the xy plane) rotated by 90° about z: ADD-S 0, ADD > 0.
    sq = np.array([[1.0, 0, 0], [0, 1.0, 0], [-1.0, 0, 0], [0, -1.0, 0]]) * 0.05
    Rz = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    T_pred = pose(Rz, [0, 0, 0])[None]
    assert geom.add_s(T_pred, T_gt, sq, align=False)[0] == pytest.approx(0.0, abs=1e-15)
    assert geom.add(T_pred, T_gt, sq, align=False)[0] == pytest.approx(0.05 * np.sqrt(2))


@pytest.mark.parametrize("align", [True, False])
def test_add_matches_numpy(align):
    rng = np.random.default_rng(5)
    x = rng.normal(scale=0.05, size=(500, 3))
    T_gt, T_pred = random_poses(rng, 9), random_poses(rng, 9)
    got = geom.add(T_pred, T_gt, x, align=align)
    np.testing.assert_allclose(got, ref_add(T_pred, T_gt, x, align), rtol=0, atol=1e-12)
    if align:
        assert got[0] < 1e-12


def test_alignment_changes_the_result():
    # The same prediction with and without alignment: only the aligned one sees that the
    # trajectory is the truth seen from another world frame.
    rng = np.random.default_rng(6)
    x = rng.normal(scale=0.05, size=(200, 3))
    T_gt = random_poses(rng, 4)
    A = pose(np.eye(3), [0.3, -0.4, 0.0])  # a 0.5 m world offset
    T_pred = A @ T_gt
    assert np.all(geom.add_s(T_pred, T_gt, x, align=True) < 1e-9)
    assert np.all(geom.add(T_pred, T_gt, x, align=True) < 1e-9)
    # Unaligned, every point is 0.5 m from its counterpart, and ≥ 0.5 − diameter from any.
    diameter = cdist(x, x).max()
    np.testing.assert_allclose(geom.add(T_pred, T_gt, x, align=False), 0.5, atol=1e-12)
    assert np.all(geom.add_s(T_pred, T_gt, x, align=False) >= 0.5 - diameter)


# --------------------------------------------------------------------------- hypothesis properties

angles = st.floats(-np.pi, np.pi, allow_nan=False)
coords = st.floats(-1.0, 1.0, allow_nan=False)
rotvecs = st.tuples(angles, angles, angles).map(
    lambda r: Rotation.from_rotvec(np.array(r)).as_matrix()
)
rigid = st.builds(lambda R, t: pose(R, t), rotvecs, st.tuples(coords, coords, coords))
seeds = st.integers(0, 2**32 - 1)
PROPS = settings(max_examples=40, deadline=None, derandomize=True)


def trajectories(seed: int, n: int = 6):
    rng = np.random.default_rng(seed)
    return random_poses(rng, n), random_poses(rng, n), rng.normal(scale=0.05, size=(80, 3))


@PROPS
@given(seed=seeds, A=rigid)
def test_add_s_invariant_to_common_world_change(seed, A):
    T_pred, T_gt, x = trajectories(seed)
    base = geom.add_s(T_pred, T_gt, x, align=True)
    moved = geom.add_s(A @ T_pred, A @ T_gt, x, align=True)
    np.testing.assert_allclose(moved, base, rtol=0, atol=1e-9)
    np.testing.assert_allclose(base, ref_add_s(T_pred, T_gt, x, True), rtol=0, atol=1e-9)


@PROPS
@given(seed=seeds, A=rigid)
def test_prediction_offset_by_constant_world_transform_scores_zero(seed, A):
    _, T_gt, x = trajectories(seed)
    T_pred = A @ T_gt
    assert np.all(geom.add_s(T_pred, T_gt, x, align=True) < 1e-9)
    assert np.all(geom.add(T_pred, T_gt, x, align=True) < 1e-9)
    ts = geom.temporal_stability(T_pred, T_gt, align=True)
    assert ts.mean == pytest.approx(1.0, abs=1e-6)
    assert ts.std < 1e-6


@PROPS
@given(seed=seeds, A=rigid, B=rigid)
def test_temporal_stability_invariant_to_world_changes(seed, A, B):
    T_pred, T_gt, _ = trajectories(seed)
    base = geom.temporal_stability(T_pred, T_gt, align=True)
    common = geom.temporal_stability(A @ T_pred, A @ T_gt, align=True)
    # Relative motions T_i⁻¹ T_{i+1} do not see a change of world frame, even a different
    # one for the prediction and the truth.
    separate = geom.temporal_stability(A @ T_pred, B @ T_gt, align=True)
    unaligned = geom.temporal_stability(T_pred, T_gt, align=False)
    for other in (common, separate, unaligned):
        np.testing.assert_allclose(other.scores, base.scores, rtol=0, atol=1e-9)
        assert other.mean == pytest.approx(base.mean, abs=1e-9)
        assert other.std == pytest.approx(base.std, abs=1e-9)


# --------------------------------------------------------------------------- AUC


def test_auc_hand_computed():
    # (0.1 + 0.05 + 0) / (3 · 0.1)
    assert geom.auc([0.0, 0.05, 0.2], 0.1) == pytest.approx(0.5, abs=1e-12)
    assert geom.auc([0.0, 0.0, 0.0]) == 1.0
    assert geom.auc([0.1, 0.3]) == pytest.approx(0.0, abs=1e-12)
    assert geom.auc([0.025]) == pytest.approx(0.75, abs=1e-12)
    # inf never succeeds.
    assert geom.auc([np.inf, 0.0], 0.1) == pytest.approx(0.5, abs=1e-12)
    assert geom.auc([np.inf] * 3) == pytest.approx(0.0, abs=1e-12)
    # Non-zero lower threshold: over [0.04, 0.1], 0.02 always succeeds, 0.06 two thirds of
    # the time.
    assert geom.auc([0.02, 0.06], 0.1, 0.04) == pytest.approx(5 / 6, abs=1e-12)
    # Scores: 0.3 over [0.1, 0.5] succeeds for τ ≤ 0.3 (half), 1.0 always → 0.75.
    assert geom.auc([0.3, 1.0], 0.5, 0.1, higher_is_better=True) == pytest.approx(0.75)
    assert geom.auc([0.05], 0.5, 0.1, higher_is_better=True) == pytest.approx(0.0, abs=1e-12)
    assert geom.auc([0.5, 0.2], 0.5, 0.1, higher_is_better=True) == pytest.approx(0.625)
    assert geom.auc([0.0, 0.2, 0.3], max_threshold=0.4, higher_is_better=True) == pytest.approx(
        (0.0 + 0.5 + 0.75) / 3
    )


def test_auc_matches_dense_threshold_sampling():
    rng = np.random.default_rng(7)
    errors = np.concatenate([rng.uniform(0, 0.15, 200), [np.inf] * 5, [0.0] * 3])
    for lo, hi in [(0.0, 0.1), (0.02, 0.05)]:
        assert geom.auc(errors, hi, lo) == pytest.approx(ref_auc_dense(errors, hi, lo), abs=1e-4)
    scores = rng.uniform(0, 1, 300)
    assert geom.auc(scores, 0.5, 0.1, higher_is_better=True) == pytest.approx(
        ref_auc_dense(scores, 0.5, 0.1, higher_is_better=True), abs=1e-4
    )


def test_auc_of_add_s_summary():
    # The README's round trip: identity poses give errors of exactly 0 and an AUC of 1.
    rng = np.random.default_rng(8)
    x = rng.uniform(-0.05, 0.05, size=(300, 3))
    eye = np.tile(np.eye(4), (4, 1, 1))
    errors = geom.add_s(eye, eye, x)
    np.testing.assert_array_equal(errors, np.zeros(4))
    assert geom.auc(errors, 0.1) == 1.0
    # General poses leave rounding-level errors (~1e-16 m): AUC 1 to rounding.
    T = random_poses(rng, 5)
    errors = geom.add_s(T, T, x)
    assert np.all(errors < 1e-12)
    assert geom.auc(errors, 0.1) == pytest.approx(1.0, abs=1e-12)


# --------------------------------------------------------------------------- VSD


def box_mesh(extents=(0.1, 0.08, 0.06)) -> tuple[np.ndarray, np.ndarray]:
    box = trimesh.creation.box(extents=extents)
    return np.asarray(box.vertices, dtype=np.float64), np.asarray(box.faces, dtype=np.int64)


def test_vsd_box_true_pose_and_depth_shifts():
    verts, faces = box_mesh()
    T = pose(np.eye(3), [0.0, 0.0, 0.5])  # only the front face is visible
    img = geom.rasterize(verts, faces, T, K, H, W)
    d_obs, m_obs = img.depth, img.mask
    assert m_obs.sum() > 1000
    T_gt = np.stack([T] * 4)
    T_pred = T_gt.copy()
    T_pred[1, 2, 3] += 0.05  # 5 cm farther: all visible depths off by 5 cm
    T_pred[2, 2, 3] += 0.01  # 1 cm farther: within δ
    T_pred[3, 2, 3] -= 0.03  # 3 cm nearer: outside δ
    depth, masks = np.stack([d_obs] * 4), np.stack([m_obs] * 4)
    got = geom.vsd(T_pred, T_gt, verts, faces, depth, masks, K, delta=0.02)
    np.testing.assert_array_equal(got, [1.0, 0.0, 1.0, 0.0])
    # With a looser δ the 3 cm shift passes.
    got = geom.vsd(T_pred, T_gt, verts, faces, depth, masks, K, delta=0.04)
    np.testing.assert_array_equal(got, [1.0, 0.0, 1.0, 1.0])


def test_vsd_ycb_true_and_shifted_poses():
    verts, faces = ycb_centered("005_tomato_soup_can")
    rng = np.random.default_rng(9)
    T_gt = camera_trajectory(rng, 3)
    rendered = [geom.rasterize(verts, faces, T, K, H, W) for T in T_gt]
    depth = np.stack([r.depth for r in rendered])
    masks = np.stack([r.mask for r in rendered])
    assert masks.sum(axis=(1, 2)).min() > 500
    T_pred = T_gt.copy()
    T_pred[1, 2, 3] += 0.05
    T_pred[2, 2, 3] += 0.01
    got = geom.vsd(T_pred, T_gt, verts, faces, depth, masks, K, delta=0.02)
    assert got[0] == 1.0
    assert got[1] < 0.05
    assert got[2] > 0.98
    np.testing.assert_allclose(
        got, ref_vsd(T_pred, T_gt, verts, faces, depth, masks, 0.02, True), atol=1e-12
    )
    # The single-frame true pose.
    one = geom.vsd(T_gt[:1], T_gt[:1], verts, faces, depth[:1], masks[:1], K, align=False)
    np.testing.assert_array_equal(one, [1.0])


@pytest.mark.parametrize("align", [True, False])
def test_vsd_matches_numpy_on_noisy_observations(align):
    verts, faces = ycb_centered("006_mustard_bottle")
    rng = np.random.default_rng(10)
    L = 4
    T_gt = camera_trajectory(rng, L, z=0.6)
    depth = np.zeros((L, H, W))
    masks = np.zeros((L, H, W), bool)
    for f in range(L):
        img = geom.rasterize(verts, faces, T_gt[f], K, H, W)
        d, m = img.depth, img.mask
        # Noisy depth, holes (0 = missing) and a mask that misses some pixels and has some
        # spurious ones.
        d = np.where(m, d + rng.normal(scale=0.015, size=d.shape), 0.0)
        d[rng.uniform(size=d.shape) < 0.1] = 0.0
        depth[f] = d
        masks[f] = (m & (rng.uniform(size=m.shape) > 0.1)) | (rng.uniform(size=m.shape) < 0.02)
    T_pred = np.stack(
        [
            pose(small_rot(rng, 0.05) @ g[:3, :3], g[:3, 3] + rng.normal(scale=0.01, size=3))
            for g in T_gt
        ]
    )
    # One frame that does not overlap the observation at all: score 0.
    T_pred[-1, 0, 3] += 1.0
    for delta in (0.01, 0.02, 0.05):
        got = geom.vsd(T_pred, T_gt, verts, faces, depth, masks, K, delta=delta, align=align)
        ref = ref_vsd(T_pred, T_gt, verts, faces, depth, masks, delta, align)
        assert got.shape == (L,)
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)
        assert got[-1] == 0.0
        assert 0.0 < got[1] < 1.0


def test_vsd_zero_without_qualifying_pixels():
    verts, faces = box_mesh()
    T = pose(np.eye(3), [0.0, 0.0, 0.5])[None]
    img = geom.rasterize(verts, faces, T, K, H, W)
    d, m = img.depth, img.mask
    # Observed depth all missing, or observed mask empty: no pixel qualifies.
    assert geom.vsd(T, T, verts, faces, np.zeros_like(d), m, K)[0] == 0.0
    assert geom.vsd(T, T, verts, faces, d, np.zeros_like(m), K)[0] == 0.0


# --------------------------------------------------------------------------- mask IoU


def test_mask_iou_matches_numpy():
    rng = np.random.default_rng(11)
    a = rng.uniform(size=(5, 30, 40)) < 0.3
    b = rng.uniform(size=(5, 30, 40)) < 0.5
    b[2] = a[2]  # identical
    b[3] = ~a[3]  # disjoint
    a[4] = False
    b[4] = False  # both empty
    got = geom.mask_iou(a, b)
    ref = np.array([ref_iou(x, y) for x, y in zip(a, b, strict=True)])
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(got[2:], [1.0, 0.0, 1.0])
    single = geom.mask_iou(a[0], b[0])
    assert isinstance(single, float)
    assert single == pytest.approx(ref[0], abs=1e-15)
    # Integer masks are read as "non-zero".
    assert geom.mask_iou(a[1].astype(np.uint8) * 7, b[1].astype(int)) == pytest.approx(ref[1])


def test_mask_iou_hand_computed():
    a = np.zeros((4, 4), bool)
    b = np.zeros((4, 4), bool)
    a[0, :] = True  # 4 pixels
    b[0, :2] = True
    b[1, :2] = True  # 4 pixels, 2 shared → 2 / 6
    assert geom.mask_iou(a, b) == pytest.approx(1 / 3)


# --------------------------------------------------------------------------- failure rate


def observed_silhouettes(verts, T_gt):
    return np.stack([geom.silhouette(verts, T, K, H, W) for T in T_gt])


def test_failure_rate_true_poses_never_fail():
    verts, _ = ycb_centered("003_cracker_box")
    rng = np.random.default_rng(12)
    T_gt = camera_trajectory(rng, 5, z=0.7)
    masks = observed_silhouettes(verts, T_gt)
    np.testing.assert_array_equal(masks[0], ref_silhouette(verts, T_gt[0]))
    res = geom.failure_rate(T_gt, T_gt, verts, masks, K)
    assert res.rate == 0.0
    np.testing.assert_array_equal(res.iou, np.ones(5))
    np.testing.assert_array_equal(res.failed, np.zeros(5, bool))


def test_failure_rate_detects_failures():
    verts, _ = ycb_centered("003_cracker_box")
    rng = np.random.default_rng(13)
    L = 6
    T_gt = camera_trajectory(rng, L, z=0.7)
    masks = observed_silhouettes(verts, T_gt)
    T_pred = T_gt.copy()
    T_pred[1, :3, 3] += [0.01, 0.0, 0.0]  # slightly off: overlaps, passes
    T_pred[2, :3, 3] += [5.0, 0.0, 0.0]  # far out of view: IoU 0
    T_pred[3, :3, 3] += [0.0, 0.0, -10.0]  # behind the camera: IoU 0
    masks[4] = False  # nothing observed: invalid
    valid = np.ones(L, bool)
    valid[5] = False
    res = geom.failure_rate(T_pred, T_gt, verts, masks, K, valid=valid)
    np.testing.assert_array_equal(res.failed, [False, False, True, True, True, True])
    assert res.rate == pytest.approx(4 / 6)
    assert np.isnan(res.iou[4]) and np.isnan(res.iou[5])
    assert res.iou[2] == 0.0 and res.iou[3] == 0.0
    ref1 = ref_iou(ref_silhouette(verts, T_pred[1]), masks[1])
    assert 0.1 < ref1 < 1.0
    assert res.iou[1] == pytest.approx(ref1, abs=1e-15)
    # Without `valid`, frame 5 is judged on its IoU (1: the pose is right).
    res = geom.failure_rate(T_pred, T_gt, verts, masks, K)
    assert res.rate == pytest.approx(3 / 6)
    assert res.iou[5] == 1.0


@pytest.mark.parametrize("align", [True, False])
def test_failure_rate_iou_matches_numpy(align):
    verts, _ = ycb_centered("006_mustard_bottle")
    rng = np.random.default_rng(14)
    L = 6
    T_gt = camera_trajectory(rng, L, z=0.6)
    masks = observed_silhouettes(verts, T_gt)
    T_pred = np.stack(
        [
            pose(small_rot(rng, 0.1 * i) @ g[:3, :3], g[:3, 3] + [0.015 * i, 0.0, 0.0])
            for i, g in enumerate(T_gt)
        ]
    )
    thr = 0.5
    res = geom.failure_rate(T_pred, T_gt, verts, masks, K, iou_threshold=thr, align=align)
    Tp = ref_align(T_pred, T_gt) if align else T_pred
    ref = np.array([ref_iou(ref_silhouette(verts, p), m) for p, m in zip(Tp, masks, strict=True)])
    np.testing.assert_allclose(res.iou, ref, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(res.failed, ref < thr)
    assert 0 < res.failed.sum() < L  # the threshold splits the frames
    assert res.rate == pytest.approx(np.mean(ref < thr))


# --------------------------------------------------------------------------- temporal stability


@pytest.mark.parametrize("align", [True, False])
def test_temporal_stability_matches_numpy(align):
    rng = np.random.default_rng(15)
    L = 12
    T_gt = camera_trajectory(rng, L)
    T_pred = np.stack(
        [
            pose(small_rot(rng, 0.05) @ g[:3, :3], g[:3, 3] + rng.normal(scale=0.005, size=3))
            for g in T_gt
        ]
    )
    res = geom.temporal_stability(T_pred, T_gt, align=align)
    mean, std, scores = ref_temporal(T_pred, T_gt)
    assert res.scores.shape == (L - 1,)
    np.testing.assert_allclose(res.scores, scores, rtol=0, atol=1e-9)
    assert res.mean == pytest.approx(mean, abs=1e-9)
    assert res.std == pytest.approx(std, abs=1e-9)
    assert std > 1e-3  # the per-step scores differ, so ddof matters
    assert res.std != pytest.approx(scores.std(ddof=1), abs=1e-6)


def test_temporal_stability_hand_computed():
    T_gt = np.tile(np.eye(4), (4, 1, 1))
    # Translating 1 cm per step: e_t = 0.01 → ½e⁻¹ + ½.
    T_pred = np.stack([pose(np.eye(3), [0.01 * i, 0, 0]) for i in range(4)])
    res = geom.temporal_stability(T_pred, T_gt)
    np.testing.assert_allclose(res.scores, 0.5 * np.exp(-1) + 0.5, atol=1e-12)
    assert res.std == pytest.approx(0.0, abs=1e-12)
    # Rotating 0.1 rad per step about z: e_r = 0.1 → ½ + ½e⁻¹; the second step 0.2 rad.
    Rz = [Rotation.from_euler("z", a).as_matrix() for a in (0.0, 0.1, 0.3)]
    T_pred = np.stack([pose(R, [0, 0, 0]) for R in Rz])
    res = geom.temporal_stability(T_pred, T_gt[:3])
    expected = [0.5 + 0.5 * np.exp(-1), 0.5 + 0.5 * np.exp(-2)]
    np.testing.assert_allclose(res.scores, expected, atol=1e-12)
    assert res.mean == pytest.approx(np.mean(expected), abs=1e-12)
    assert res.std == pytest.approx(np.std(expected), abs=1e-12)


# --------------------------------------------------------------------------- bad input


def _traj(L=3):
    rng = np.random.default_rng(16)
    return random_poses(rng, L), random_poses(rng, L), rng.normal(scale=0.05, size=(20, 3))


def _raises(match, fn, *args, **kwargs):
    with pytest.raises(DexmanError, match=match) as info:
        fn(*args, **kwargs)
    assert isinstance(info.value, InvalidInputError)
    assert isinstance(info.value, ValueError)


POSE_METRICS = [
    lambda p, g, x: geom.add_s(p, g, x),
    lambda p, g, x: geom.add(p, g, x),
    lambda p, g, x: geom.align_first_frame(p, g),
    lambda p, g, x: geom.temporal_stability(p, g),
    lambda p, g, x: geom.add_s(p, g, x, align=False),
]


@pytest.mark.parametrize("metric", POSE_METRICS)
def test_bad_poses_name_the_argument(metric):
    T_pred, T_gt, x = _traj()
    nan = T_pred.copy()
    nan[1, 0, 3] = np.nan
    _raises(r"^T_pred", metric, nan, T_gt, x)
    inf = T_gt.copy()
    inf[2, 1, 1] = np.inf
    _raises(r"^T_gt", metric, T_pred, inf, x)
    scaled = T_pred.copy()
    scaled[0, :3, :3] *= 1.1
    _raises(r"^T_pred", metric, scaled, T_gt, x)
    reflected = T_gt.copy()
    reflected[1, :3, 0] *= -1
    _raises(r"^T_gt", metric, T_pred, reflected, x)
    bottom = T_pred.copy()
    bottom[2, 3, 0] = 0.5
    _raises(r"^T_pred", metric, bottom, T_gt, x)
    _raises(r"^T_pred", metric, T_pred[:, :3, :], T_gt, x)
    _raises(r"^T_gt", metric, T_pred, T_gt[:, :3, :], x)
    _raises(r"^T_pred", metric, T_pred[0], T_gt, x)
    _raises(r"^T_gt", metric, T_pred, np.concatenate([T_gt, T_gt[:1]]), x)
    _raises(r"^T_pred", metric, T_pred[:0], T_gt[:0], x)


def test_bad_model_points_name_the_argument():
    T_pred, T_gt, x = _traj()
    bad = x.copy()
    bad[3, 1] = np.nan
    for fn in (geom.add_s, geom.add):
        _raises(r"^model_points", fn, T_pred, T_gt, bad)
        _raises(r"^model_points", fn, T_pred, T_gt, x[:0])
        _raises(r"^model_points", fn, T_pred, T_gt, x[:, :2])


def test_temporal_stability_needs_two_frames():
    T_pred, T_gt, _ = _traj(1)
    _raises(r"^T_pred", geom.temporal_stability, T_pred, T_gt)


def test_auc_bad_input():
    _raises(r"^errors", geom.auc, [0.01, np.nan, 0.02])
    _raises(r"^errors", geom.auc, [])
    _raises(r"^errors", geom.auc, [[0.01, 0.02]])
    _raises(r"threshold", geom.auc, [0.01], 0.0)
    _raises(r"threshold", geom.auc, [0.01], 0.1, 0.2)
    _raises(r"threshold", geom.auc, [0.01], np.inf)


def test_image_metrics_bad_input():
    verts, faces = box_mesh()
    T = np.stack([pose(np.eye(3), [0.0, 0.0, 0.5])] * 2)
    img = geom.rasterize(verts, faces, T, K, H, W)
    d, m = img.depth, img.mask
    _raises(r"^delta", geom.vsd, T, T, verts, faces, d, m, K, delta=0.0)
    _raises(r"^delta", geom.vsd, T, T, verts, faces, d, m, K, delta=np.nan)
    neg = d.copy()
    neg[0, 0, 0] = -1.0
    _raises(r"^depth", geom.vsd, T, T, verts, faces, neg, m, K)
    nan = d.copy()
    nan[1, 5, 5] = np.nan
    _raises(r"^depth", geom.vsd, T, T, verts, faces, nan, m, K)
    _raises(r"^depth", geom.vsd, T, T, verts, faces, d[:1], m[:1], K)
    _raises(r"^masks", geom.vsd, T, T, verts, faces, d, m[:, :-1], K)
    _raises(r"^faces", geom.vsd, T, T, verts, faces + len(verts), d, m, K)
    bad_v = verts.copy()
    bad_v[0, 0] = np.nan
    _raises(r"^vertices", geom.vsd, T, T, bad_v, faces, d, m, K)
    bad_T = T.copy()
    bad_T[1, :3, :3] *= 2.0
    _raises(r"^T_pred", geom.vsd, bad_T, T, verts, faces, d, m, K)
    _raises(r"^T_gt", geom.vsd, T, T[:1], verts, faces, d, m, K)
    K_bad = K.copy()
    K_bad[0, 0] = -500.0
    _raises(r"^K", geom.vsd, T, T, verts, faces, d, m, K_bad)

    _raises(r"^masks", geom.failure_rate, T, T, verts, m[:1], K)
    _raises(r"^valid", geom.failure_rate, T, T, verts, m, K, valid=[True])
    _raises(r"^vertices", geom.failure_rate, T, T, bad_v, m, K)
    _raises(r"^T_pred", geom.failure_rate, bad_T, T, verts, m, K)
    _raises(r"^K", geom.failure_rate, T, T, verts, m, K_bad)

    _raises(r"^mask_gt", geom.mask_iou, m, m[:, :-1])
    _raises(r"^mask_gt", geom.mask_iou, m[0], m)
    _raises(r"^mask_pred", geom.mask_iou, m[0, 0], m[0, 0])
