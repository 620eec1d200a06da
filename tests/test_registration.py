"""Kabsch/Umeyama/RANSAC, plane fitting and ICP against scipy/numpy and known transforms."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from dexman import geom
from dexman.errors import ConvergenceError, DegenerateGeometryError, InvalidInputError

from conftest import random_pose, random_rotation, transform


def test_kabsch_matches_scipy_align_vectors(rng):
    P = rng.normal(size=(200, 3))
    Q = transform(random_pose(rng), P) + rng.normal(scale=0.05, size=P.shape)
    w = rng.uniform(0.1, 2.0, size=200)
    T = geom.kabsch(P, Q, w)
    # Weighted Wahba on the weighted-centred points is the same problem.
    cp, cq = np.average(P, 0, w), np.average(Q, 0, w)
    rot, _ = Rotation.align_vectors(Q - cq, P - cp, weights=w)
    np.testing.assert_allclose(T[:3, :3], rot.as_matrix(), atol=1e-9)
    np.testing.assert_allclose(T[:3, 3], cq - rot.as_matrix() @ cp, atol=1e-9)
    np.testing.assert_array_equal(T[3], [0, 0, 0, 1])


def test_kabsch_never_returns_a_reflection(rng):
    P = rng.normal(size=(50, 3))
    Q = P * np.array([1, 1, -1])  # a mirror image: the best proper rotation is still a rotation
    T = geom.kabsch(P, Q)
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(3, 300), scale=st.floats(0.01, 10.0))
def test_random_rigid_transforms_are_recovered(seed, n, scale):
    rng = np.random.default_rng(seed)
    P = rng.normal(scale=scale, size=(n, 3))
    if np.linalg.svd(P - P.mean(0), compute_uv=False)[1] < 1e-3 * scale:
        return  # too close to collinear for a 1e-9 recovery to be meaningful
    T = random_pose(rng, scale)
    est = geom.kabsch(P, transform(T, P))
    np.testing.assert_allclose(est, T, atol=1e-9 * max(1.0, scale))
    sim = geom.umeyama(P, 0.5 * transform(T, P))
    S, s = sim.T, sim.scale
    assert s == pytest.approx(0.5, abs=1e-9)
    np.testing.assert_allclose(S[:3, :3], 0.5 * T[:3, :3], atol=1e-9)


def test_umeyama_recovers_similarity_and_is_least_squares(rng):
    P = rng.normal(size=(100, 3))
    R = random_rotation(rng)
    Q = 2.5 * P @ R.T + [1.0, 2.0, 3.0]
    sim = geom.umeyama(P, Q)
    S, s = sim.T, sim.scale
    assert s == pytest.approx(2.5, abs=1e-12)
    np.testing.assert_allclose(S[:3, :3], 2.5 * R, atol=1e-12)
    np.testing.assert_allclose(S[:3, 3], [1, 2, 3], atol=1e-12)
    # With noise, no small perturbation of the answer does better.
    Qn = Q + rng.normal(scale=0.1, size=Q.shape)
    sim = geom.umeyama(P, Qn)
    S, s = sim.T, sim.scale

    def cost(M):
        return np.sum((P @ M[:3, :3].T + M[:3, 3] - Qn) ** 2)

    for _ in range(20):
        D = np.eye(4)
        D[:3, :3] = Rotation.from_rotvec(rng.normal(scale=1e-3, size=3)).as_matrix() * (
            1 + rng.normal(scale=1e-3)
        )
        D[:3, 3] = rng.normal(scale=1e-3, size=3)
        assert cost(S) <= cost(D @ S) + 1e-12


def test_kabsch_ransac_survives_outliers_and_is_deterministic(rng):
    P = rng.uniform(-0.1, 0.1, size=(300, 3))
    T = random_pose(rng, 0.2)
    Q = transform(T, P) + rng.normal(scale=5e-4, size=P.shape)
    bad = rng.random(300) < 0.4
    Q[bad] += rng.uniform(-0.2, 0.2, size=(bad.sum(), 3))
    fit = geom.kabsch_ransac(P, Q, threshold=3e-3, seed=7)
    est, inliers = fit.T, fit.inliers
    assert np.abs(est - T).max() < 2e-3
    assert (inliers == ~bad).mean() > 0.97
    plain = geom.kabsch(P, Q)
    assert np.abs(plain - T).max() > 10 * np.abs(est - T).max()  # the robust variant matters
    fit = geom.kabsch_ransac(P, Q, threshold=3e-3, seed=7)
    est2, inliers2 = fit.T, fit.inliers
    np.testing.assert_array_equal(est, est2)
    np.testing.assert_array_equal(inliers, inliers2)


def test_batched_forms_equal_single_calls_and_report_bad_frames(rng):
    B, N = 40, 30
    P = rng.normal(size=(B, N, 3))
    Ts = [random_pose(rng) for _ in range(B)]
    Q = np.stack([transform(T, p) for T, p in zip(Ts, P, strict=True)]) + rng.normal(
        scale=0.01, size=P.shape
    )
    Tb = geom.kabsch_batch(P, Q)
    for b in range(B):
        np.testing.assert_allclose(Tb[b], geom.kabsch(P[b], Q[b]), atol=1e-14)
    sim = geom.umeyama_batch(P, Q)
    Sb, sb = sim.T, sim.scale
    assert Sb.shape == (B, 4, 4) and sb.shape == (B,)
    np.testing.assert_allclose(Sb[3], geom.umeyama(P[3], Q[3]).T, atol=1e-14)
    P[5] = 0.0  # a frame whose points coincide
    with pytest.raises(DegenerateGeometryError, match=r"P\[5\]"):
        geom.kabsch_batch(P, Q)
    Tn = geom.kabsch_batch(P, Q, on_degenerate="nan")
    assert np.isnan(Tn[5]).all() and np.isfinite(np.delete(Tn, 5, 0)).all()


def test_fit_plane_matches_numpy_svd(rng):
    n = np.array([0.1, -0.3, 0.95])
    n /= np.linalg.norm(n)
    basis = np.linalg.svd(n[None])[2][1:]
    pts = (
        rng.uniform(-1, 1, size=(500, 2)) @ basis + 1.2 * n + rng.normal(scale=1e-3, size=(500, 3))
    )
    plane = geom.fit_plane(pts)
    normal, d = plane.normal, plane.offset
    c = pts.mean(0)
    ref = np.linalg.svd(pts - c)[2][-1]
    ref = ref if -ref @ c >= 0 else -ref
    np.testing.assert_allclose(normal, ref, atol=1e-12)
    assert d == pytest.approx(-ref @ c, abs=1e-12) and d >= 0
    assert normal @ n < -0.999  # the plane is at +1.2 n, so towards the origin is -n
    with pytest.raises(DegenerateGeometryError):
        geom.fit_plane(np.outer(np.arange(10.0), [1, 2, 3]))


def test_fit_plane_ransac_ignores_clutter(rng):
    table = np.c_[rng.uniform(-0.5, 0.5, (800, 2)), np.full(800, 0.7)]
    table += rng.normal(scale=2e-3, size=table.shape)
    clutter = rng.uniform([-0.2, -0.2, 0.3], [0.2, 0.2, 0.69], size=(400, 3))
    pts = rng.permutation(np.r_[table, clutter])
    plane = geom.fit_plane_ransac(pts, 0.01, seed=3)
    normal, d, inliers = plane.normal, plane.offset, plane.inliers
    assert abs(normal @ [0, 0, -1]) > 1 - 1e-4 and d == pytest.approx(0.7, abs=1e-3)
    assert inliers.sum() >= 795 and inliers.sum() < 830
    n_ls = geom.fit_plane(pts).normal
    assert abs(n_ls @ [0, 0, 1]) < abs(normal @ [0, 0, 1])  # least squares is pulled off
    plane = geom.fit_plane(pts, ransac_threshold=0.01, seed=3)
    n2, d2 = plane.normal, plane.offset
    np.testing.assert_array_equal(n2, normal)
    assert d2 == d


def test_icp_point_to_plane_on_real_mesh(ycb_mesh, rng):
    target = ycb_mesh.sample(4000, seed=1) if hasattr(ycb_mesh, "sample") else None
    target = np.asarray(target)
    source_obj = np.asarray(ycb_mesh.sample(2000, seed=2))
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rng.normal(size=3) * 0.05).as_matrix()
    T[:3, 3] = rng.normal(scale=0.005, size=3)
    # The source is the object seen at the pose inverse to T; ICP must find T from identity.
    source = transform(np.linalg.inv(T), source_obj)
    res = geom.icp(source, target, max_correspondence_distance=0.03, max_iterations=60)
    T_est, fitness, rmse = res.T, res.fitness, res.rmse
    assert np.abs(T_est[:3, 3] - T[:3, 3]).max() < 2e-3
    ang = np.linalg.norm(Rotation.from_matrix(T_est[:3, :3] @ T[:3, :3].T).as_rotvec())
    assert ang < 0.02
    assert fitness > 0.99 and rmse < 0.005
    # Given the surface normals, the same problem converges too.
    normals = ycb_mesh.face_normals[ycb_mesh.nearest.on_surface(target)[2]]
    res2 = geom.icp(source, target, max_correspondence_distance=0.03, target_normals=normals)
    assert np.abs(res2.T[:3, 3] - T[:3, 3]).max() < 2e-3


def test_icp_exact_recovery_and_failure(rng):
    target = rng.normal(size=(3000, 3)) * [0.1, 0.06, 0.03]
    T = random_pose(np.random.default_rng(4), 0.0)
    T[:3, :3] = Rotation.from_rotvec([0.05, -0.03, 0.04]).as_matrix()
    T[:3, 3] = [0.004, -0.002, 0.003]
    res = geom.icp(
        transform(np.linalg.inv(T), target),
        target,
        max_correspondence_distance=0.05,
        max_iterations=100,
        tolerance=1e-12,
    )
    np.testing.assert_allclose(res.T, T, atol=1e-6)
    assert res.converged and res.rmse < 1e-6
    with pytest.raises(ConvergenceError, match="max_correspondence_distance"):
        geom.icp(target + 5.0, target)
    with pytest.raises(InvalidInputError, match="init"):
        geom.icp(target, target, init=np.eye(4) * 2)


def test_estimate_normals_on_a_plane(rng):
    pts = np.c_[rng.uniform(-1, 1, (500, 2)), np.zeros(500)]
    n = geom.estimate_normals(pts, 12)
    np.testing.assert_allclose(np.abs(n[:, 2]), 1.0, atol=1e-9)


def test_kabsch_ransac_on_a_large_cloud_with_half_outliers():
    # Inlier ratios cubed fall below 1e-16 on the first sample here; the iteration count must
    # not collapse to zero.
    rng = np.random.default_rng(0)
    n = 300_000
    P = rng.uniform(-1, 1, (n, 3))
    R = Rotation.random(random_state=3).as_matrix()
    Q = P @ R.T + [0.1, 0.2, 0.3]
    out = rng.random(n) < 0.5
    Q[out] = rng.uniform(-1, 1, (out.sum(), 3))
    fit = geom.kabsch_ransac(P, Q, threshold=0.01)
    T, inliers = fit.T, fit.inliers
    assert np.abs(T[:3, :3] - R).max() < 1e-9
    assert inliers.sum() >= (~out).sum()


def test_kabsch_ransac_without_agreement_raises(rng):
    with pytest.raises(DegenerateGeometryError, match="threshold"):
        geom.kabsch_ransac(rng.normal(size=(30, 3)), rng.normal(size=(30, 3)) * 100, 1e-3)


def test_icp_far_from_the_origin(rng):
    target = rng.normal(size=(2000, 3)) * [0.1, 0.06, 0.03]
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec([0.05, -0.03, 0.04]).as_matrix()
    T[:3, 3] = [0.004, -0.002, 0.003]
    for offset in (0.0, 100.0, 1000.0):
        shift = np.eye(4)
        shift[:3, 3] = offset
        # The same problem moved away from the origin: T conjugated by the shift.
        Ts = shift @ T @ np.linalg.inv(shift)
        tgt = target + offset
        res = geom.icp(
            transform(np.linalg.inv(Ts), tgt),
            tgt,
            max_correspondence_distance=0.05,
            tolerance=1e-12,
            max_iterations=100,
        )
        assert res.converged, offset
        np.testing.assert_allclose(res.T[:3, :3], Ts[:3, :3], atol=1e-6)
        np.testing.assert_allclose(res.T[:3, 3], Ts[:3, 3], atol=1e-6 * max(1.0, offset))


def test_icp_without_usable_normals_raises(rng):
    src = rng.normal(size=(100, 3)) * 0.05
    with pytest.raises(ConvergenceError, match="normal"):
        geom.icp(src, src + np.array([0.01, 0, 0]), target_normals=np.zeros((100, 3)))
