"""Meshes from RGB-D recordings without one: TSDF fusion, the closed mesh, and the synthetic
generator's real-camera options, measured against the generator's truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dexman import geom, perception
from dexman.errors import DemoError, InvalidInputError
from dexman.sources import load_demo, synthetic
from tests.conftest import YCB_DIR

cv2 = pytest.importorskip("cv2")
pytest.importorskip("skimage")
SMALL = dict(frames=30, image_size=(180, 240))


def posed(v, T):
    return v @ T[:3, :3].T + T[:3, 3]


def reconstructed(path):
    """Perceives the demo at ``path`` and measures its mesh and poses against the truth."""
    t = dict(np.load(Path(path) / "truth.npz"))
    tr = perception.perceive(load_demo(path))
    ch = geom.chamfer(
        posed(tr.vertices, tr.T_cam_obj[0]),
        tr.faces,
        posed(t["vertices"], t["T_cam_obj"][0]),
        t["faces"],
    )
    err = geom.add_s(tr.T_cam_obj, t["T_cam_obj"], t["vertices"], align=True)
    return tr, ch, float(geom.auc(err, 0.10))


def volumes(tr, path):
    """The reconstructed mesh's volume and the true object's, m³."""
    import trimesh

    t = np.load(Path(path) / "truth.npz")
    true = trimesh.Trimesh(t["vertices"], t["faces"]).volume
    return trimesh.Trimesh(tr.vertices, tr.faces).volume, true


def test_fusion_carves_free_space_and_names_bad_input():
    K = np.array([[100.0, 0, 31.5], [0, 100.0, 23.5], [0, 0, 1]])
    depth = np.full((1, 48, 64), 0.5)
    labels = np.zeros((1, 48, 64), np.uint8)
    labels[0, 20:28, 28:36] = geom.OBJECT
    T = np.eye(4)[None]
    fz = geom.fuse_tsdf(depth, labels, T, K, [-0.02, -0.02, 0.46], 0.004, (11, 11, 21), 0.01)
    assert fz.tsdf.shape == fz.weight.shape == fz.free.shape == (11, 11, 21)
    ij = (5, 5)  # on the optical axis, inside the object's pixels
    z = fz.centres([[*ij, k] for k in range(21)])[:, 2]
    seen = fz.weight[ij] > 0
    # In front of the surface at 0.5 m the distance is positive, behind it negative.
    assert (fz.tsdf[ij][seen & (z < 0.495)] > 0).all() and (
        fz.tsdf[ij][seen & (z > 0.505)] < 0
    ).all()
    # Off the object's pixels, in front of the background: free.
    assert fz.free[0, 0, 0] == 1 and fz.weight[0, 0, 0] == 0
    with pytest.raises(InvalidInputError, match="labels"):
        geom.fuse_tsdf(depth, labels + 3, T, K, [0, 0, 0], 0.004, (4, 4, 4), 0.01)
    with pytest.raises(InvalidInputError, match="T_cam_vol"):
        geom.fuse_tsdf(
            depth, labels, np.eye(4)[None].repeat(2, 0), K, [0, 0, 0], 0.004, (4,) * 3, 0.01
        )
    with pytest.raises(InvalidInputError, match="dims"):
        geom.fuse_tsdf(depth, labels, T, K, [0, 0, 0], 0.004, (0, 4, 4), 0.01)


def test_chamfer_measures_surface_distance():
    import trimesh

    box = trimesh.creation.box(extents=(0.06, 0.06, 0.06))
    v, f = np.asarray(box.vertices), np.asarray(box.faces, np.int64)
    assert geom.chamfer(v, f, v, f).symmetric < 1e-9
    # A copy 2 mm along x: the two x faces are 2 mm off, the other faces' points are not.
    ch = geom.chamfer(v + np.array([0.002, 0, 0]), f, v, f, n=20_000)
    assert 0.0005 < ch.a_to_b < 0.001 and ch.b_to_a == pytest.approx(ch.a_to_b, rel=0.1)


@pytest.mark.parametrize(
    "spec",
    [
        dict(object="box"),
        dict(object="cylinder", size=(0.06, 0.06, 0.1)),
        dict(hands=2, size=(0.2, 0.06, 0.06)),
    ],
    ids=["box", "cylinder", "two_hands"],
)
def test_a_demo_without_a_mesh_gets_a_closed_one_from_its_depth(spec, tmp_path):
    sidecars = tuple(s for s in synthetic.SIDECARS if s != "object.obj")
    p = synthetic.generate(synthetic.SynthSpec(**SMALL, **spec, sidecars=sidecars), tmp_path / "d")
    tr, ch, auc = reconstructed(p)
    assert any("reconstructed from depth" in n for n in tr.notes)
    assert ch.symmetric < 0.005, ch
    assert auc > 0.95
    import trimesh

    mesh = trimesh.Trimesh(tr.vertices, tr.faces)
    assert mesh.is_watertight and mesh.volume > 0
    # Its volume is the object's within a fifth (the unseen sides are closed, not inflated).
    volume, true_volume = volumes(tr, p)
    assert volume == pytest.approx(true_volume, rel=0.2)


@pytest.mark.skipif(not YCB_DIR.is_dir(), reason="needs ../shared/assets/ycb")
def test_a_ycb_object_is_reconstructed_within_5_mm(tmp_path):
    spec = synthetic.SynthSpec(
        **SMALL,
        object=str(YCB_DIR / "006_mustard_bottle_textured.obj"),
        size=(0.06, 0.06, 0.12),
        sidecars=("masks", "hand_masks", "hands.npz", "body.npz"),
    )
    p = synthetic.generate(spec, tmp_path / "d")
    tr, ch, auc = reconstructed(p)
    assert ch.symmetric < 0.005, ch
    assert auc > 0.95
    # The bottle's back is never seen: mirrored from its front, the volume is the bottle's
    # (the convex hull of the front alone left it a third short).
    volume, true_volume = volumes(tr, p)
    assert volume == pytest.approx(true_volume, rel=0.15)


def _camera_at(c):
    """``(1, 4, 4)`` object-to-camera pose of a camera at ``c`` (object frame)."""
    T = np.eye(4)
    T[:3, 3] = -np.asarray(c, float)
    return T[None]


def test_the_hidden_side_is_the_seen_side_mirrored_about_the_rim():
    from dexman.perception.reconstruct import ReconstructionConfig, _mirrored

    # The near half of an upright cylinder (radius 3 cm, axis at x = 0.01) seen from +x.
    th, z = np.meshgrid(np.linspace(-np.pi / 2, np.pi / 2, 60), np.linspace(0, 0.1, 20))
    near = np.stack([0.01 + 0.03 * np.cos(th), 0.03 * np.sin(th), z], -1).reshape(-1, 3)
    shape, voxel, origin = (40, 40, 40), 0.003, np.array([-0.05, -0.06, -0.01])
    carved = np.zeros(shape, bool)
    fz = geom.Fusion(carved.astype(np.float32), carved.astype(np.float32),
                     carved.astype(np.uint32), origin, voxel)  # fmt: skip
    cfg = ReconstructionConfig()
    far = _mirrored(near, carved, fz, _camera_at([1.0, 0.0, 0.4]), cfg)
    assert len(far) > 0.9 * len(near)
    r = np.hypot(far[:, 0] - 0.01, far[:, 1])
    assert np.abs(r - 0.03).max() < 0.004 and (far[:, 0] <= 0.01 + 0.004).all()
    # Where the camera saw through the mirrored side, the mirror is given up.
    seen_through = np.ones(shape, bool)
    assert len(_mirrored(near, seen_through, fz, _camera_at([1.0, 0.0, 0.4]), cfg)) == 0
    # Views from both sides: nothing was hidden behind, nothing is mirrored.
    around = np.concatenate([_camera_at([1.0, 0, 0.4]), _camera_at([-1.0, 0, 0.4])])
    assert len(_mirrored(near, carved, fz, around, cfg)) == 0


def test_the_generator_writes_what_a_real_camera_gives(tmp_path):
    spec = synthetic.SynthSpec(
        **SMALL,
        frame_format="jpeg",
        depth_holes=0.05,
        depth_noise_range=0.003,
        sidecars=("hands.npz", "box.json"),
    )
    p = synthetic.generate(spec, tmp_path / "d")
    names = {q.name for q in p.iterdir()}
    assert {"frames", "depth", "intrinsics.json", "box.json", "hands.npz"} <= names
    assert not names & {"masks", "hand_masks", "object.obj", "body.npz"}
    assert all(f.suffix == ".jpg" for f in (p / "frames").iterdir())
    d = load_demo(p)
    assert d.first_box() is not None and d.mesh() is None and d.masks() is None
    depth = d.depth()
    t = np.load(p / "truth.npz")
    true = t["depth"]
    covered = true > 0
    lost = ((depth == 0) & covered).sum() / covered.sum()
    assert 0.05 <= lost < 0.2  # the blobs, plus the depth edges
    # The noise grows with range: farther pixels scatter more about the truth.
    ok = covered & (depth > 0)
    err, z = (depth - true)[ok], true[ok]
    near, far = z < np.quantile(z, 0.2), z > np.quantile(z, 0.8)
    assert err[far].std() > 1.2 * err[near].std()


def test_depth_lost_at_the_objects_edges_carves_nothing(tmp_path):
    """JPEG frames, depth holes and edge loss, masks grown from a box: holes beside a mask a
    few pixels short of the object would carve tunnels through it (a third of its volume)."""
    spec = synthetic.SynthSpec(
        **SMALL, frame_format="jpeg", depth_holes=0.05, depth_noise_range=0.003,
        sidecars=("hands.npz", "box.json"),
    )  # fmt: skip
    p = synthetic.generate(spec, tmp_path / "d")
    tr, ch, _ = reconstructed(p)
    assert ch.symmetric < 0.005, ch
    volume, true_volume = volumes(tr, p)
    assert volume == pytest.approx(true_volume, rel=0.2)


def test_bad_real_camera_options_are_refused():
    for bad in [
        dict(frame_format="tiff"),
        dict(depth_holes=1.0),
        dict(depth_noise_range=-1.0),
        dict(sidecars=("object.obj", "poses")),
    ]:
        with pytest.raises(InvalidInputError):
            synthetic.SynthSpec(**bad)


def test_a_false_body_far_from_the_object_is_ignored(tmp_path, monkeypatch):
    src = synthetic.generate(synthetic.SynthSpec(**SMALL), tmp_path / "d")
    (src / "body.npz").unlink()
    hips = np.array([[0.1, 0.0, 4.0], [-0.1, 0.0, 4.0]])
    monkeypatch.setattr(perception, "detect_body", lambda frames, K: (hips, hips.mean(axis=0)))
    tr = perception.perceive(load_demo(src))
    assert any("beyond reach" in n for n in tr.notes)
    assert any("no pelvis" in n for n in tr.notes)


def test_a_demo_whose_object_is_never_seen_with_depth_names_it(tmp_path):
    sidecars = tuple(s for s in synthetic.SIDECARS if s != "object.obj")
    p = synthetic.generate(synthetic.SynthSpec(**SMALL, sidecars=sidecars), tmp_path / "d")
    for f in (p / "depth").iterdir():
        d = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
        m = cv2.imread(str(p / "masks" / f.name), cv2.IMREAD_GRAYSCALE) > 0
        d[m] = 0
        cv2.imwrite(str(f), d)
    with pytest.raises(DemoError, match="no object mesh"):
        perception.perceive(load_demo(p))


def test_perception_from_a_box_is_the_same_on_every_run(tmp_path):
    """GrabCut draws its colour models from OpenCV's global RNG; seeded, the masks, the mesh
    and the poses repeat exactly (stage caches and reruns rely on it)."""
    sidecars = ("hands.npz", "box.json", "body.npz")
    p = synthetic.generate(synthetic.SynthSpec(**SMALL, sidecars=sidecars), tmp_path / "d")
    a = perception.perceive(load_demo(p))
    b = perception.perceive(load_demo(p))
    assert np.array_equal(a.masks, b.masks) and np.array_equal(a.T_cam_obj, b.T_cam_obj)
    assert np.array_equal(a.vertices, b.vertices)
