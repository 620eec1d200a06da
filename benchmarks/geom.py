"""Geometry kernels side by side with the scipy / numpy / trimesh way of doing the same work.

Both sides get the same inputs in the same run; times are the best of several repeats, and
every pair of results is compared (``max_abs_diff``). The scipy peers are timed twice: as they
are usually called (``cKDTree.query`` with its default single worker, e.g. the BOP toolkit's
ADD-S), which gives the ``*_speedup`` keys, and with ``workers`` equal to our thread count,
which gives the ``*_speedup_same_threads`` keys.

    python benchmarks/geom.py --quick --json
"""

from __future__ import annotations

import os
import platform
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from dexman import geom

from _common import best_of, main

YCB = Path(__file__).resolve().parents[2] / "shared" / "assets" / "ycb"


def versus_scipy(res, name, ours, peer, threads, repeats, peer_repeats=None):
    """Times ``ours()`` and ``peer(workers)`` with scipy's default single worker and with
    ``threads`` workers; records ``<name>_s``, ``scipy_<name>_s``,
    ``scipy_<name>_same_threads_s``, ``<name>_speedup`` and ``<name>_speedup_same_threads``.
    Returns our result and both peer results."""
    peer_repeats = peer_repeats or repeats
    t_ours, out = best_of(ours, repeats)
    t_ref, ref = best_of(lambda: peer(1), peer_repeats)
    t_ref_mt, ref_mt = best_of(lambda: peer(threads), peer_repeats)
    res.update(
        {
            f"{name}_s": t_ours,
            f"scipy_{name}_s": t_ref,
            f"scipy_{name}_same_threads_s": t_ref_mt,
            f"{name}_speedup": t_ref / t_ours,
            f"{name}_speedup_same_threads": t_ref_mt / t_ours,
        }
    )
    return out, ref, ref_mt


def random_poses(rng, n, trans_scale=0.1):
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = Rotation.random(n, random_state=rng.integers(2**31)).as_matrix()
    T[:, :3, 3] = rng.normal(scale=trans_scale, size=(n, 3))
    return T


def perturb(rng, T, rot=0.05, trans=0.01):
    D = np.tile(np.eye(4), (len(T), 1, 1))
    D[:, :3, :3] = Rotation.from_rotvec(rng.normal(scale=rot, size=(len(T), 3))).as_matrix()
    D[:, :3, 3] = rng.normal(scale=trans, size=(len(T), 3))
    return T @ D


def model_points(rng, n):
    """``n`` points on the surface of an ellipsoid-like object, metres."""
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return d * [0.08, 0.05, 0.03]


# ---------------------------------------------------------------- the scipy / numpy ways


def scipy_add_s(T_pred, T_gt, pts, workers):
    """ADD-S as the BOP toolkit computes it: per frame, a k-d tree on the model under the true
    pose queried with the model under the predicted pose (after the first-frame alignment)."""
    dR = T_gt[0, :3, :3] @ T_pred[0, :3, :3].T
    dt = T_gt[0, :3, 3] - dR @ T_pred[0, :3, 3]
    out = np.empty(len(T_pred))
    for i in range(len(T_pred)):
        R, t = dR @ T_pred[i, :3, :3], dR @ T_pred[i, :3, 3] + dt
        est = pts @ R.T + t
        gt = pts @ T_gt[i, :3, :3].T + T_gt[i, :3, 3]
        out[i] = cKDTree(gt).query(est, k=1, workers=workers)[0].mean()
    return out


def scipy_contact_pairs(keypoints, objects, poses, thresholds, workers):
    """One k-d tree per object in its own frame; keypoints moved into each object's frame."""
    T, J, _ = keypoints.shape
    rows = []
    for o, verts in enumerate(objects):
        tree = cKDTree(verts)
        R, t = poses[:, o, :3, :3], poses[:, o, :3, 3]
        local = np.einsum("tji,tkj->tki", R, keypoints - t[:, None, :])  # Rᵀ (p − t)
        d, v = tree.query(local.reshape(-1, 3), k=1, workers=workers)
        keep = d <= np.tile(thresholds, T)
        frame, kp = np.divmod(np.nonzero(keep)[0], J)
        rows.append((frame, kp, np.full(len(frame), o), v[keep], d[keep]))
    cols = [np.concatenate(c) for c in zip(*rows, strict=True)]
    order = np.lexsort((cols[2], cols[1], cols[0]))
    return [c[order] for c in cols]


def numpy_kabsch_batch(P, Q):
    """Batched Kabsch with numpy's stacked SVD."""
    cp, cq = P.mean(1, keepdims=True), Q.mean(1, keepdims=True)
    H = np.einsum("bni,bnj->bij", P - cp, Q - cq)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.transpose(0, 2, 1) @ U.transpose(0, 2, 1)))
    D = np.tile(np.eye(3), (len(P), 1, 1))
    D[:, 2, 2] = d
    R = Vt.transpose(0, 2, 1) @ D @ U.transpose(0, 2, 1)
    T = np.tile(np.eye(4), (len(P), 1, 1))
    T[:, :3, :3] = R
    T[:, :3, 3] = cq[:, 0] - np.einsum("bij,bj->bi", R, cp[:, 0])
    return T


def load_mesh():
    import trimesh

    path = YCB / "006_mustard_bottle_textured.obj"
    if path.is_file():
        return trimesh.load(path, force="mesh", process=False), path.name
    return trimesh.creation.icosphere(subdivisions=5, radius=0.05), "icosphere(5)"


# ---------------------------------------------------------------- workloads


def run(quick: bool) -> dict:
    rng = np.random.default_rng(0)
    threads = geom.get_num_threads()
    repeats = 2 if quick else 5
    res: dict = {
        "threads": threads,
        "quick": quick,
        "cpu_count": os.cpu_count(),
        "machine": platform.machine(),
    }
    diffs = {}

    # ADD-S: 20k-vertex model, 300 frames.
    frames, nv = 300, 20_000
    pts = model_points(rng, nv)
    T_gt = random_poses(rng, frames)
    T_pred = perturb(rng, T_gt)
    ours, ref, ref_mt = versus_scipy(
        res,
        "add_s",
        lambda: geom.add_s(T_pred, T_gt, pts),
        lambda workers: scipy_add_s(T_pred, T_gt, pts, workers),
        threads,
        repeats,
        peer_repeats=1,
    )
    res["add_s_mean_error_m"] = float(ours.mean())
    diffs["add_s"] = float(max(np.abs(ours - ref).max(), np.abs(ours - ref_mt).max()))

    # Contact pairs: 300 frames, 18 keypoints, 2 objects of 20k vertices.
    objects = [model_points(rng, nv), model_points(rng, nv) * 1.5]
    poses = np.stack([random_poses(rng, frames, 0.2) for _ in objects], axis=1)
    anchors = rng.integers(0, nv, size=(frames, 18))
    keypoints = np.empty((frames, 18, 3))
    for j in range(18):
        o = j % 2
        local = objects[o][anchors[:, j]]
        keypoints[:, j] = np.einsum("tij,tj->ti", poses[:, o, :3, :3], local) + poses[:, o, :3, 3]
    keypoints += rng.normal(scale=0.03, size=keypoints.shape)
    thresholds = np.array([0.03] * 5 + [0.05] * 4 + [0.03] * 5 + [0.05] * 4)
    cp, ref, _ = versus_scipy(
        res,
        "contact_pairs",
        lambda: geom.contact_pairs(keypoints, objects, poses, thresholds),
        lambda workers: scipy_contact_pairs(keypoints, objects, poses, thresholds, workers),
        threads,
        repeats,
    )
    res["contact_pairs_found"] = len(cp)
    keys = [cp.frame, cp.keypoint, cp.object]
    same = len(cp) == len(ref[0]) and all(
        np.array_equal(a, b) for a, b in zip(keys, ref[:3], strict=True)
    )
    diffs["contact_pairs"] = float(np.abs(cp.distance - ref[4]).max()) if same else float("inf")

    # Nearest vertices: 100k queries against 20k vertices (tree build included on both sides).
    queries = rng.uniform(-0.1, 0.1, size=(100_000, 3))
    nn, (d_r, i_r), _ = versus_scipy(
        res,
        "nearest",
        lambda: geom.nearest_vertices(queries, pts),
        lambda workers: cKDTree(pts).query(queries, k=1, workers=workers),
        threads,
        repeats,
    )
    diffs["nearest"] = float(np.abs(nn.distance - d_r).max())
    res["nearest_index_mismatches"] = int(np.sum(nn.index != i_r))

    # Closest surface points on a real mesh against trimesh.proximity.
    import trimesh

    mesh, mesh_name = load_mesh()
    n_cp = 2000 if quick else 10_000
    v = np.asarray(mesh.vertices)
    q = rng.uniform(v.min(0) - 0.02, v.max(0) + 0.02, size=(n_cp, 3))
    verts, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    t_ours, cpm = best_of(lambda: geom.closest_points_on_mesh(q, verts, faces), repeats)
    t_ref, (_, d_ref, _) = best_of(lambda: trimesh.proximity.closest_point(mesh, q), 1)
    res.update(
        closest_points_s=t_ours,
        trimesh_closest_points_s=t_ref,
        closest_points_speedup=t_ref / t_ours,
        closest_points_mesh=mesh_name,
        closest_points_queries=n_cp,
    )
    # trimesh prunes candidate triangles and is sometimes off by ~1e-5 m; report it apart.
    res["closest_points_max_abs_diff_vs_trimesh"] = float(np.abs(cpm.distance - d_ref).max())

    # Batched Kabsch: 20k frames of 50 points.
    B, N = 20_000, 50
    P = rng.normal(size=(B, N, 3))
    Tk = random_poses(rng, B)
    Q = np.einsum("bij,bnj->bni", Tk[:, :3, :3], P) + Tk[:, None, :3, 3]
    Q += rng.normal(scale=0.01, size=Q.shape)
    t_ours, k_o = best_of(lambda: geom.kabsch_batch(P, Q), repeats)
    t_ref, k_r = best_of(lambda: numpy_kabsch_batch(P, Q), repeats)
    res.update(kabsch_batch_s=t_ours, numpy_kabsch_batch_s=t_ref, kabsch_speedup=t_ref / t_ours)
    diffs["kabsch_batch"] = float(np.abs(k_o - k_r).max())

    res["max_abs_diff_by_kernel"] = diffs
    res["max_abs_diff"] = max(diffs.values())
    return res


if __name__ == "__main__":
    main(run, __doc__)
