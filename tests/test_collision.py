"""Collision shapes from any mesh: bounded hulls, the concavity test, CoACD parts, the cache,
and what they change in the simulator (a mug hung by its handle)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull, Delaunay

from dexman import collision, robot, sim
from dexman.errors import InvalidInputError
from dexman.sources.synthetic.shapes import MUG_HANDLE, mug_mesh


@pytest.fixture(autouse=True)
def _own_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("DEXMAN_CACHE_DIR", str(tmp_path / "cache"))


def dense_sphere(radius=0.04, subdivisions=6):
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return np.asarray(m.vertices), np.asarray(m.faces, np.int64)


def test_a_simplified_hull_is_bounded_and_inside_the_full_hull():
    v, _ = dense_sphere()  # 40 962 vertices, all on the hull
    full = ConvexHull(v)
    for n in (16, 64, 128):
        s = collision.simplify_hull(v, n)
        assert 4 <= len(s) <= n
        # Its vertices are points of the input, so the simplified hull lies inside the full one.
        assert (s @ full.equations[:, :3].T + full.equations[:, 3] <= 1e-12).all()
        assert np.isin(s.view([("", s.dtype)] * 3), v.view([("", v.dtype)] * 3)).all()
    # Farthest points first: 64 vertices keep most of a sphere (a 4 cm radius loses ~1.5 mm).
    assert ConvexHull(collision.simplify_hull(v, 64)).volume / full.volume > 0.85


def test_a_small_hull_is_kept_as_it_is():
    box = trimesh.creation.box(extents=(0.06, 0.04, 0.02))
    s = collision.collision_shape(box.vertices, box.faces)
    assert s.kind == "hull" and s.is_plain_hull and s.hull_vertices == 8
    np.testing.assert_array_equal(np.sort(s.parts[0], axis=0), np.sort(box.vertices, axis=0))
    assert s.mesh_volume == pytest.approx(0.06 * 0.04 * 0.02)
    # The compiled core gets the mesh itself, as before shapes were simplified.
    scene_obj = sim.SceneObject("box", box.vertices, box.faces, np.eye(4))
    assert collision.object_args([scene_obj])[0][5] is None


def test_a_dense_convex_mesh_becomes_one_bounded_hull():
    v, f = dense_sphere()
    s = collision.collision_shape(v, f)
    assert s.kind == "simplified hull" and len(s.parts) == 1 and len(s.parts[0]) <= 64
    assert s.hull_vertices == len(v)
    assert "simplified from 40962 to" in s.note
    s32 = collision.collision_shape(v, f, collision.CollisionConfig(max_hull_vertices=32))
    assert len(s32.parts[0]) <= 32


def test_mesh_volume_of_closed_and_open_meshes():
    box = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    assert collision.mesh_volume(box.vertices, box.faces) == pytest.approx(1e-3)
    # An open box (no top): its voxelisation's filled volume is its walls', not the hull's.
    keep = box.face_normals[:, 2] < 0.5
    vol = collision.mesh_volume(box.vertices, box.faces[keep])
    assert 0 < vol < 0.5e-3


def test_the_shape_is_cached_by_content(monkeypatch, tmp_path):
    v, f = dense_sphere(subdivisions=4)
    a = collision.collision_shape(v, f)
    assert len(list((tmp_path / "cache" / "collision").glob("*.npz"))) == 1

    def fail(*args):
        raise AssertionError("built again")

    monkeypatch.setattr(collision, "_build", fail)
    b = collision.collision_shape(v, f)
    np.testing.assert_array_equal(a.parts[0], b.parts[0])
    assert (a.kind, a.note) == (b.kind, b.note)
    with pytest.raises(AssertionError, match="built again"):  # other content, other entry
        collision.collision_shape(v * 1.01, f)
    with pytest.raises(AssertionError, match="built again"):  # other settings too
        collision.collision_shape(v, f, collision.CollisionConfig(max_hull_vertices=32))


def test_a_damaged_cache_entry_is_built_again(tmp_path):
    v, f = dense_sphere(subdivisions=3)
    collision.collision_shape(v, f)
    (entry,) = (tmp_path / "cache" / "collision").glob("*.npz")
    entry.write_bytes(b"not an npz")
    s = collision.collision_shape(v, f)
    assert len(s.parts[0]) <= 64


def test_bad_meshes_and_settings_are_named():
    with pytest.raises(InvalidInputError, match="vertices"):
        collision.collision_shape(np.zeros((3, 3)), np.zeros((1, 3), np.int64))
    with pytest.raises(InvalidInputError, match="NaN"):
        collision.collision_shape(np.full((8, 3), np.nan), np.zeros((1, 3), np.int64))
    flat = np.c_[np.random.default_rng(0).normal(size=(20, 2)), np.zeros(20)]
    with pytest.raises(InvalidInputError, match="spans no volume"):
        collision.collision_shape(flat, np.zeros((0, 3), np.int64))
    box = trimesh.creation.box()
    with pytest.raises(InvalidInputError, match="faces"):
        collision.collision_shape(box.vertices, box.faces + 100)
    for bad in (dict(max_hull_vertices=3), dict(decompose="yes"), dict(concavity=0.5),
                dict(threshold=0.0), dict(max_parts=0), dict(timeout=0)):  # fmt: skip
        with pytest.raises(InvalidInputError, match=next(iter(bad))):
            collision.CollisionConfig(**bad)


def test_a_dense_scan_simulates_like_its_simplified_mesh():
    """A 40k-vertex sphere resting on the table stays put, as a coarse one does."""
    v, f = dense_sphere(radius=0.035)
    T = np.eye(4)
    T[:3, 3] = [0.35, -0.15, 0.75 + 0.035]
    traj = sim.Scene(objects=[sim.SceneObject("ball", v, f, T)]).simulate_objects(30)
    # The simplified hull lies inside the sphere, so it settles by at most a few mm and rolls
    # on its facets little.
    assert abs(traj[-1, 0, 2, 3] - T[2, 3]) < 5e-3
    assert np.linalg.norm(traj[-1, 0, :2, 3] - T[:2, 3]) < 0.02


def test_the_mjcf_has_one_mesh_per_part(tmp_path):
    mujoco = pytest.importorskip("mujoco")
    v, f = dense_sphere(subdivisions=5)
    T = np.eye(4)
    T[:3, 3] = [0.35, -0.15, 0.79]
    scene = sim.Scene(objects=[sim.SceneObject("ball", v, f, T)])
    m = mujoco.MjModel.from_xml_path(str(scene.to_mjcf(tmp_path / "scene.xml")))
    ball = m.body("ball").id
    geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == ball]
    assert len(geoms) == 1
    assert m.mesh_vertnum[m.geom_dataid[geoms[0]]] <= 64


# ----------------------------------------------------------------------------- concave objects


def hanging_mug_setup():
    """The robot's right hand palm down, fingers forward, 30 cm above the table, and a mug
    whose handle's opening is threaded on the little finger's middle phalanx."""
    r = robot.load("g1_shadow")
    right = r.hands.index("right")
    W = r.wrist_poses(r.neutral())[None].copy()
    W[0, right, :3, :3] = [[0, 0, 1], [1, 0, 0], [0, 1, 0]]  # fingers along +x, palm down
    W[0, right, :3, 3] = [0.30, -0.20, 1.05]
    q0 = r.ik(W, r.neutral()[None]).q[0]
    body = r.body_names.index("rh_lfmiddle")
    (capsule,) = [g for g in r.geoms() if g.body == body]
    finger = r.fk(q0)[body] @ capsule.pose  # its z: the finger's axis
    v, f = mug_mesh()
    R = 0.04
    opening = (R + R - MUG_HANDLE["sink"] + MUG_HANDLE["radius"] - MUG_HANDLE["tube"]) / 2
    x = finger[:3, 2] / np.linalg.norm(finger[:3, 2])  # the handle's ring axis is the mug's x
    z = np.array([0.0, 0.0, 1.0]) - x[2] * x
    z /= np.linalg.norm(z)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    T[:3, 3] = finger[:3, 3] - T[:3, :3] @ [0.0, opening, 0.0]
    return r, W, q0, sim.SceneObject("mug", v, f, T)


def hang_and_lift(r, W, q0, mug, decompose):
    """Mug heights below the hand's wrist: at the start, after 2 s hanging, and 1 s after the
    hand rose 10 cm (in 1 s); and the mug's height at the end."""
    cfg = sim.SimConfig(collision=sim.CollisionConfig(decompose=decompose))
    env = sim.VecEnv(sim.Scene(objects=[mug]), r, 1, q0=q0, config=cfg)
    right = r.hands.index("right")
    s = env.reset()

    def below(s):
        return s.wrist_poses[0, right, 2, 3] - s.object_poses[0, 0, 2, 3]

    z = [below(s)]
    for _ in range(60):
        s = env.step(q0[None])
    z.append(below(s))
    target = W.copy()
    for k in range(30):
        target[0, right, 2, 3] = W[0, right, 2, 3] + 0.1 * (k + 1) / 30
        q = r.ik(target, s.q).q
        s = env.step(q)
    for _ in range(30):
        s = env.step(q)
    return [*z, below(s), s.object_poses[0, 0, 2, 3]]


@pytest.fixture
def mug_cache(tmp_path_factory, monkeypatch):
    """One cache for the mug's tests, so that CoACD (about a minute) runs once for them."""
    monkeypatch.setenv("DEXMAN_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "mug-cache"))


@pytest.mark.slow
def test_a_mug_is_decomposed_and_keeps_its_handle_open(mug_cache):
    v, f = mug_mesh()
    s = collision.collision_shape(v, f)
    assert s.kind == "decomposition" and 2 <= len(s.parts) <= 16
    assert s.hull_volume / s.mesh_volume > 2  # the hull fills the cavity and the handle
    assert all(len(p) <= 64 for p in s.parts)
    R = 0.04
    opening = (R + R - MUG_HANDLE["sink"] + MUG_HANDLE["radius"] - MUG_HANDLE["tube"]) / 2
    for point in ([0.0, opening, 0.0], [0.0, 0.0, 0.02]):  # the handle's opening, the cavity
        assert not any(Delaunay(p).find_simplex(point) >= 0 for p in s.parts)
    assert any(Delaunay(p).find_simplex([0.0, 0.0, -0.046]) >= 0 for p in s.parts)  # the bottom


@pytest.mark.slow
def test_a_mug_hangs_on_a_finger_through_its_handle_and_is_lifted(mug_cache):
    r, W, q0, mug = hanging_mug_setup()
    wrist_z = W[0, r.hands.index("right"), 2, 3]
    start, hung, lifted, z = hang_and_lift(r, W, q0, mug, "auto")
    # It swings onto the finger through its handle (its centre under the finger) ...
    assert hung < start + 0.08
    # ... and is carried up with the hand (it slides a little along the finger as it rises).
    assert lifted < 0.15 and z > wrist_z - hung + 0.03
    # As its convex hull, the handle's opening is filled: the finger cannot be in it, the
    # mug is pushed off and falls to the table.
    start, hung, lifted, z = hang_and_lift(r, W, q0, mug, "never")
    assert z < 0.75 + 0.08
