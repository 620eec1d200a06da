"""Stable placement (DexMan §3.3): rapier simulation of perturbed candidates on the table."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dexman import sim
from dexman.errors import InvalidInputError

trimesh = pytest.importorskip("trimesh")


def pose(rotvec, t):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = t
    return T


def angle(Ra, Rb):
    return np.linalg.norm(Rotation.from_matrix(Ra @ Rb.T).as_rotvec())


def test_a_resting_box_stays_put_on_the_table():
    box = trimesh.creation.box(extents=(0.2, 0.1, 0.04))
    res = sim.sample_stable_pose(box, pose([0, 0, 0.3], [0.4, -0.1, 0.9]), 0.75)
    assert res.stable and res.chosen == 0 and res.deviation_rad < 0.02
    assert len(res.candidates) == 21
    low = (box.vertices @ res.T[:3, :3].T + res.T[:3, 3])[:, 2].min()
    assert low == pytest.approx(0.75, abs=3e-3)  # resting on the table top
    np.testing.assert_allclose(res.T[:2, 3], [0.4, -0.1], atol=5e-3)  # not sliding away
    assert res.candidates[0].final_speed < 0.05


def test_a_toppling_object_is_replaced_by_a_stable_nearby_pose():
    tall = trimesh.creation.box(extents=(0.04, 0.04, 0.2))
    T = pose([0.3, 0, 0], [0.3, 0, 0.9])  # tilted past its tipping angle (~0.2 rad)
    asis = sim.sample_stable_pose(tall, T, 0.75, n_samples=0)
    assert len(asis.candidates) == 1 and not asis.stable
    assert asis.candidates[0].settle_angle_rad > 0.75
    res = sim.sample_stable_pose(tall, T, 0.75, seed=0)
    assert res.stable and res.chosen > 0 and res.deviation_rad <= 0.75
    best = min(c.deviation_rad for c in res.candidates if c.stable)
    assert res.deviation_rad == best
    np.testing.assert_allclose(angle(res.T[:3, :3], T[:3, :3]), res.deviation_rad, atol=1e-9)
    for c in res.candidates[1:]:
        assert c.perturbation_rad <= np.pi / 4 + 1e-12
        assert c.stable == (c.settle_angle_rad <= 0.75)


def test_results_depend_on_the_seed_only():
    tall = trimesh.creation.box(extents=(0.04, 0.04, 0.2))
    T = pose([0.5, 0, 0], [0.3, 0, 0.9])
    a = sim.sample_stable_pose(tall, T, 0.75, seed=5)
    b = sim.sample_stable_pose(tall, T, 0.75, seed=5)
    c = sim.sample_stable_pose(tall, T, 0.75, seed=6)
    np.testing.assert_array_equal(a.T, b.T)
    assert a.chosen == b.chosen
    assert not np.array_equal(
        np.stack([x.start for x in a.candidates]), np.stack([x.start for x in c.candidates])
    )


def test_real_meshes_standing_upright_are_stable(ycb_mesh):
    res = sim.sample_stable_pose(ycb_mesh, pose([0, 0, 0], [0.3, 0.0, 1.0]), 0.75)
    assert res.stable and res.deviation_rad < 0.1


def test_bad_input():
    box = trimesh.creation.box()
    with pytest.raises(InvalidInputError, match="T_init"):
        sim.sample_stable_pose(box, np.eye(4) * 2, 0.75)
    with pytest.raises(InvalidInputError, match="mesh"):
        sim.sample_stable_pose(np.zeros((0, 3)), np.eye(4), 0.75)
    with pytest.raises(InvalidInputError, match="hull"):
        flat = np.c_[np.random.default_rng(0).random((10, 2)), np.zeros(10)]
        sim.sample_stable_pose(flat, np.eye(4), 0.75)
    with pytest.raises(InvalidInputError, match="max_angle"):
        sim.sample_stable_pose(box, np.eye(4), 0.75, max_angle=4.0)
    with pytest.raises(InvalidInputError, match="table_height"):
        sim.sample_stable_pose(box, np.eye(4), float("nan"))


def test_scene_round_trips_and_loads_in_mujoco(tmp_path):
    mujoco = pytest.importorskip("mujoco")
    box = trimesh.creation.box(extents=(0.1, 0.06, 0.04))
    can = trimesh.creation.cylinder(radius=0.03, height=0.1, sections=16)
    scene = sim.Scene(
        table=sim.Table(height=0.7, center=(0.45, 0.0), size=(0.8, 1.0)),
        objects=[
            sim.SceneObject("box", box.vertices, box.faces, pose([0, 0, 0.3], [0.4, 0.1, 0.721])),
            sim.SceneObject("can", can.vertices, can.faces, pose([0, 0, 0], [0.5, -0.1, 0.751])),
        ],
        robot_base=pose([0, 0, 0], [0.0, 0.0, -0.05]),
    )
    scene.save(tmp_path / "s")
    back = sim.Scene.load(tmp_path / "s")
    assert back.table == scene.table and back.robot == "g1_shadow"
    for a, b in zip(back.objects, scene.objects, strict=True):
        np.testing.assert_array_equal(a.vertices, b.vertices)
        np.testing.assert_array_equal(a.pose, b.pose)
    np.testing.assert_array_equal(back.robot_base, scene.robot_base)

    path = scene.to_mjcf(tmp_path / "scene.xml")
    m = mujoco.MjModel.from_xml_path(str(path))
    d = mujoco.MjData(m)
    assert m.nq == 58 + 2 * 7  # the robot's joints and a free joint per object
    mujoco.mj_forward(m, d)
    body = {n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n) for n in ("box", "can", "pelvis")}
    np.testing.assert_allclose(d.xpos[body["box"]], [0.4, 0.1, 0.721], atol=1e-9)
    np.testing.assert_allclose(d.xpos[body["pelvis"]], [0, 0, 0.793 - 0.05], atol=1e-9)
    table = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "table")
    assert d.geom_xpos[table][2] + m.geom_size[table][2] == pytest.approx(0.7)
    assert m.geom_friction[table][0] == pytest.approx(0.25)
    for _ in range(240):  # 2 s: the objects come to rest on the table
        mujoco.mj_step(m, d)
    assert d.xpos[body["box"]][2] == pytest.approx(0.72, abs=2e-3)
    assert d.xpos[body["can"]][2] == pytest.approx(0.75, abs=2e-3)


def test_scene_rejects_bad_objects():
    box = trimesh.creation.box()
    with pytest.raises(InvalidInputError, match="name"):
        sim.SceneObject("a b", box.vertices, box.faces, np.eye(4))
    with pytest.raises(InvalidInputError, match="pose"):
        sim.SceneObject("a", box.vertices, box.faces, np.eye(3))
    with pytest.raises(InvalidInputError, match="unique"):
        obj = sim.SceneObject("a", box.vertices, box.faces, np.eye(4))
        sim.Scene(objects=[obj, obj])
    with pytest.raises(InvalidInputError, match="table"):
        sim.Table(size=(0.0, 1.0))


def test_objects_at_rest_stay_put_and_dropped_ones_land(ycb_mesh):
    can = trimesh.creation.cylinder(radius=0.03, height=0.1, sections=16)
    v = np.asarray(ycb_mesh.vertices)
    low = v[:, 2].min()
    scene = sim.Scene(objects=[
        sim.SceneObject("can", can.vertices, can.faces, pose([0, 0, 0], [0.3, -0.2, 0.8])),
        sim.SceneObject("ycb", v, ycb_mesh.faces, pose([0, 0, 0], [0.5, 0.2, 0.75 - low + 0.05])),
    ])  # fmt: skip
    traj = scene.simulate_objects(300)  # 10 s
    assert traj.shape == (301, 2, 4, 4)
    np.testing.assert_allclose(traj[0], [o.pose for o in scene.objects], atol=1e-9)
    assert np.linalg.norm(traj[-1, 0, :3, 3] - traj[0, 0, :3, 3]) < 1e-3  # at rest: < 1 mm
    z_end = traj[-1, 1, 2, 3]
    assert z_end == pytest.approx(0.75 - low, abs=5e-3)  # the dropped mesh lands on the table
    coarse = scene.simulate_objects(30, sim.CollisionConfig(max_hull_vertices=16))
    assert np.isfinite(coarse).all()
