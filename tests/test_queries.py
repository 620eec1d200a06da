"""Nearest vertices, closest surface points and contact pairs against scipy/trimesh/numpy."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from dexman import geom

from conftest import random_pose, transform


def test_nearest_vertices_matches_ckdtree(rng):
    verts = rng.uniform(-1, 1, size=(5000, 3))
    pts = rng.uniform(-1.2, 1.2, size=(3000, 3))
    nn = geom.nearest_vertices(pts, verts)
    idx, d = nn.index, nn.distance
    d_ref, idx_ref = cKDTree(verts).query(pts)
    assert idx.dtype == np.int64 and d.dtype == np.float64
    np.testing.assert_allclose(d, d_ref, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(idx, idx_ref)


def test_nearest_vertices_on_real_mesh_with_duplicate_vertices(ycb_mesh, rng):
    verts = np.asarray(ycb_mesh.vertices)
    # OBJ texture seams duplicate vertices; the distances must still be exact.
    assert len(np.unique(verts, axis=0)) < len(verts)
    pts = verts[rng.integers(0, len(verts), 2000)] + rng.normal(scale=0.01, size=(2000, 3))
    nn = geom.nearest_vertices(pts, verts)
    idx, d = nn.index, nn.distance
    d_ref, _ = cKDTree(verts).query(pts)
    np.testing.assert_allclose(d, d_ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(verts[idx] - pts, axis=1), d, atol=1e-12)


def test_nearest_vertices_on_degenerate_point_sets():
    # All points on one plane and on one line, many repeated: must not fail or lose accuracy.
    grid = np.stack(np.meshgrid(np.arange(40), np.arange(40), [0.0]), -1).reshape(-1, 3) * 0.01
    line = np.zeros((500, 3))
    line[:, 0] = np.repeat(np.arange(50), 10) * 0.01
    for verts in (np.repeat(grid, 3, axis=0), line, np.zeros((100, 3))):
        pts = np.random.default_rng(0).uniform(-0.1, 0.5, size=(400, 3))
        d = geom.nearest_vertices(pts, verts).distance
        np.testing.assert_allclose(d, cKDTree(verts).query(pts)[0], atol=1e-12)


def test_nearest_vertices_accepts_lists_and_float32():
    nn = geom.nearest_vertices([[0.0, 0.0, 0.1]], np.eye(3, dtype=np.float32))
    idx, d = nn.index, nn.distance
    assert idx.tolist() == [2]
    assert d[0] == pytest.approx(0.9)


def exact_closest(mesh, pts):
    """Brute force over every triangle (trimesh's exact point-triangle projection)."""
    trimesh = pytest.importorskip("trimesh")
    out = []
    for p in pts:
        cp = trimesh.triangles.closest_point(mesh.triangles, np.repeat(p[None], len(mesh.faces), 0))
        out.append(np.linalg.norm(cp - p, axis=1).min())
    return np.array(out)


def test_closest_points_matches_exact_and_trimesh(ycb_mesh, rng):
    trimesh = pytest.importorskip("trimesh")
    verts, faces = np.asarray(ycb_mesh.vertices), np.asarray(ycb_mesh.faces)
    lo, hi = verts.min(0), verts.max(0)
    pts = rng.uniform(lo - 0.03, hi + 0.03, size=(800, 3))
    res = geom.closest_points_on_mesh(pts, verts, faces)
    # Exact against brute force over all triangles on a subset.
    np.testing.assert_allclose(res.distance[:60], exact_closest(ycb_mesh, pts[:60]), atol=1e-12)
    # trimesh.proximity prunes candidates by bounding boxes and is sometimes slightly off
    # (seen up to ~1e-5 m, always above the exact value); it must never beat ours.
    _, ref_d, _ = trimesh.proximity.closest_point(ycb_mesh, pts)
    assert np.all(res.distance <= ref_d + 1e-12)
    assert np.mean(np.abs(res.distance - ref_d) < 1e-9) > 0.95
    np.testing.assert_allclose(np.linalg.norm(res.points - pts, axis=1), res.distance, atol=1e-12)
    # The closest point lies on the reported triangle, whose normal is the face normal.
    tri = ycb_mesh.triangles[res.triangle]
    bary = trimesh.triangles.points_to_barycentric(tri, res.points)
    assert np.all(bary > -1e-6)
    cos = np.sum(res.normal * ycb_mesh.face_normals[res.triangle], 1)
    np.testing.assert_allclose(cos, 1.0, atol=1e-6)


def test_closest_points_on_a_box_hand_computed():
    trimesh = pytest.importorskip("trimesh")
    box = trimesh.creation.box(extents=(0.2, 0.1, 0.05))
    pts = np.array([[0.0, 0.0, 0.5], [0.3, 0.0, 0.0], [0.0, 0.0, 0.0], [0.2, 0.1, 0.0]])
    res = geom.closest_points_on_mesh(pts, box.vertices, box.faces)
    np.testing.assert_allclose(res.distance, [0.475, 0.2, 0.025, np.hypot(0.1, 0.05)], atol=1e-12)
    np.testing.assert_allclose(res.points[0], [0, 0, 0.025], atol=1e-12)
    np.testing.assert_allclose(res.normal[0], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(res.normal[1], [1, 0, 0], atol=1e-12)


def test_closest_points_skips_zero_area_faces_but_not_the_mesh():
    verts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0.0]])
    faces = np.array([[0, 1, 3], [0, 1, 2]])  # the first is a zero-area sliver
    res = geom.closest_points_on_mesh([[0.2, 0.2, 1.0]], verts, faces)
    assert res.triangle.tolist() == [1]
    assert res.distance[0] == pytest.approx(1.0)


def brute_contact_pairs(keypoints, objects, poses, thresholds):
    rows = []
    for t in range(keypoints.shape[0]):
        for j in range(keypoints.shape[1]):
            for o, verts in enumerate(objects):
                world = transform(poses[t, o], verts)
                d = np.linalg.norm(world - keypoints[t, j], axis=1)
                v = int(np.argmin(d))
                if d[v] <= thresholds[j]:
                    rows.append((t, j, o, d[v]))
    return rows


def test_contact_pairs_matches_brute_force(rng):
    objects = [rng.uniform(-0.05, 0.05, size=(700, 3)), rng.uniform(-0.1, 0.1, size=(400, 3))]
    T, J = 12, 18
    poses = np.stack([[random_pose(rng, 0.05) for _ in objects] for _ in range(T)])
    # Keypoints near object surfaces, some far away.
    keypoints = np.empty((T, J, 3))
    for t in range(T):
        for j in range(J):
            o = j % 2
            v = objects[o][rng.integers(len(objects[o]))]
            keypoints[t, j] = transform(poses[t, o], v[None])[0] + rng.normal(scale=0.02, size=3)
    keypoints[:, 0] += 1.0
    thresholds = np.where(np.arange(J) % 9 < 5, 0.03, 0.05)
    cp = geom.contact_pairs(keypoints, objects, poses, thresholds)
    ref = brute_contact_pairs(keypoints, objects, poses, thresholds)
    assert len(cp) == len(ref) > 50
    got = np.stack([cp.frame, cp.keypoint, cp.object], 1)
    np.testing.assert_array_equal(got, np.array([r[:3] for r in ref]))
    np.testing.assert_allclose(cp.distance, [r[3] for r in ref], atol=1e-12)
    # The vertex is in the object's own frame and at the reported distance.
    for k in range(len(cp)):
        world = transform(
            poses[cp.frame[k], cp.object[k]], objects[cp.object[k]][cp.vertex[k]][None]
        )
        d = np.linalg.norm(world[0] - keypoints[cp.frame[k], cp.keypoint[k]])
        assert d == pytest.approx(cp.distance[k], abs=1e-12)
    assert 0 not in set(cp.keypoint.tolist())  # keypoint 0 was moved 1 m away
    assert set(cp.to_dict()) == {"frame", "keypoint", "object", "vertex", "distance"}


def test_contact_pairs_scalar_threshold_and_single_array_object(rng):
    verts = rng.uniform(-0.05, 0.05, size=(300, 3))
    kp = verts[None, :4] + 0.001
    poses = np.tile(np.eye(4), (1, 1, 1, 1))
    cp = geom.contact_pairs(kp, verts, poses, 0.01)
    assert len(cp) == 4 and cp.keypoint.tolist() == [0, 1, 2, 3]


def test_contact_pairs_on_real_mesh(ycb_mesh, rng):
    verts = np.asarray(ycb_mesh.vertices)
    pose = random_pose(rng, 0.3)
    surface = transform(pose, verts[rng.integers(0, len(verts), 36)])
    kp = (surface + rng.normal(scale=0.01, size=surface.shape)).reshape(2, 18, 3)
    poses = np.tile(pose, (2, 1, 1, 1))
    th = np.full(18, 0.03)
    cp = geom.contact_pairs(kp, [verts], poses, th)
    ref = brute_contact_pairs(kp, [verts], poses, th)
    assert len(cp) == len(ref)
    np.testing.assert_allclose(cp.distance, [r[3] for r in ref], atol=1e-12)


def test_contact_pairs_keep_pairs_exactly_at_the_threshold():
    q = np.array([0.027, 0.011, 0.018])
    tau = float(np.linalg.norm(q))
    cp = geom.contact_pairs(q[None, None], [np.zeros((1, 3))], np.eye(4)[None, None], tau)
    assert len(cp) == 1 and cp.distance[0] == tau
    cp = geom.contact_pairs(
        q[None, None], [np.zeros((1, 3))], np.eye(4)[None, None], np.nextafter(tau, 0)
    )
    assert len(cp) == 0
