"""The robot description and its kinematics against MuJoCo (loading the same MJCF), finite
differences and hand-computed cases; wrist IK on reachable and unreachable targets."""

from __future__ import annotations

import numpy as np
import pytest

from dexman import robot
from dexman.errors import InvalidInputError, RobotModelError

mujoco = pytest.importorskip("mujoco")


@pytest.fixture(scope="module")
def g1():
    return robot.load("g1_shadow")


@pytest.fixture(scope="module")
def mj(g1):
    m = mujoco.MjModel.from_xml_path(str(g1.mjcf_path))
    return m, mujoco.MjData(m)


def random_q(r, rng, n):
    return rng.uniform(r.limits[:, 0], r.limits[:, 1], size=(n, r.dof))


def test_description_is_the_generators_output(g1):
    import importlib.util
    from pathlib import Path

    gen = Path(__file__).resolve().parents[1] / "tools" / "gen_g1_shadow.py"
    spec = importlib.util.spec_from_file_location("gen_g1_shadow", gen)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert g1.mjcf_path.read_text() == mod.render(), "run: python tools/gen_g1_shadow.py"


def test_description_matches_what_mujoco_compiles(g1, mj):
    m, _ = mj
    assert g1.dof == m.nq == 58
    names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, i) for i in range(m.njnt)]
    assert g1.joint_names == names
    np.testing.assert_allclose(g1.limits, m.jnt_range, atol=0)
    assert g1.hands == ("left", "right")
    # Seven arm joints per side, 22 finger joints per Shadow hand.
    for side in g1.hands:
        arm = [g1.joint_names[j] for j in g1.arm_joints(side)]
        assert arm == [f"{side}_{j}_joint" for j in (
            "shoulder_pitch", "shoulder_roll", "shoulder_yaw", "elbow",
            "wrist_roll", "wrist_pitch", "wrist_yaw")]  # fmt: skip
        assert len(g1.finger_joints(side)) == 22
    # Masses come along: the whole upper body with hands weighs about 20 kg.
    assert 15 < m.body_mass.sum() < 25


def test_fk_equals_mujoco(g1, mj):
    m, d = mj
    rng = np.random.default_rng(0)
    Q = random_q(g1, rng, 50)
    poses = g1.fk(Q)
    sites = g1.site_poses(Q, g1.site_names)
    for q, P, S in zip(Q, poses, sites, strict=True):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        np.testing.assert_allclose(P[:, :3, 3], d.xpos[1:], atol=1e-9)
        np.testing.assert_allclose(P[:, :3, :3], d.xmat[1:].reshape(-1, 3, 3), atol=1e-9)
        np.testing.assert_allclose(S[:, :3, 3], d.site_xpos, atol=1e-9)
        np.testing.assert_allclose(S[:, :3, :3], d.site_xmat.reshape(-1, 3, 3), atol=1e-9)
    # Body order: ours has no world body; MuJoCo's body 0 is the world.
    assert g1.body_names == [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, i)
                             for i in range(1, m.nbody)]  # fmt: skip


def test_fk_equals_mujoco_on_the_reference_robots(tmp_path):
    """Other MJCF files (defaults, childclass, degrees): the menagerie Shadow hand and G1."""
    from conftest import YCB_DIR

    ref = YCB_DIR.parents[1] / "reference" / "robots" / "menagerie"
    files = [ref / "shadow_hand" / "right_hand.xml", ref / "unitree_g1" / "g1.xml"]
    if not all(f.is_file() for f in files):
        pytest.skip("../shared/reference not present")
    rng = np.random.default_rng(1)
    for f in files:
        # The reference files name meshes that are not shipped; MuJoCo needs them, we do not.
        text = f.read_text()
        import re

        text = re.sub(r"<mesh [^>]*/>", "", text)
        text = re.sub(r'<geom[^>]*mesh="[^"]*"[^>]*/>', "", text)
        tmp = tmp_path / f.name
        tmp.write_text(text)
        r = robot.load(tmp)
        m = mujoco.MjModel.from_xml_path(str(tmp))
        d = mujoco.MjData(m)
        hinge = [i for i in range(m.njnt) if m.jnt_type[i] == mujoco.mjtJoint.mjJNT_HINGE]
        assert r.dof == len(hinge)
        Q = random_q(r, rng, 10)
        P = r.fk(Q)
        for q, p in zip(Q, P, strict=True):
            d.qpos[:] = 0
            if m.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE:
                d.qpos[:7] = [*m.body_pos[1], *m.body_quat[1]]
            d.qpos[m.jnt_qposadr[hinge]] = q
            mujoco.mj_kinematics(m, d)
            np.testing.assert_allclose(p[:, :3, 3], d.xpos[1:], atol=1e-9)
            np.testing.assert_allclose(p[:, :3, :3], d.xmat[1:].reshape(-1, 3, 3), atol=1e-9)


def test_jacobians_match_mujoco_and_finite_differences(g1, mj):
    m, d = mj
    rng = np.random.default_rng(2)
    q = random_q(g1, rng, 1)[0]
    for site in ("left_wrist", "rh_index_tip", "rh_thumb_tip"):
        J = g1.jacobian(q, site)
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, d, jacp, jacr, mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, site))
        np.testing.assert_allclose(J[:3], jacp, atol=1e-9)
        np.testing.assert_allclose(J[3:], jacr, atol=1e-9)
        h = 1e-6
        T0 = g1.site_poses(q, site)[0]
        for j in rng.choice(g1.dof, 12, replace=False):
            dq = np.zeros(g1.dof)
            dq[j] = h
            T1 = g1.site_poses(q + dq, site)[0]
            np.testing.assert_allclose((T1[:3, 3] - T0[:3, 3]) / h, J[:3, j], atol=1e-5)
            dR = T1[:3, :3] @ T0[:3, :3].T
            w = np.array([dR[2, 1] - dR[1, 2], dR[0, 2] - dR[2, 0], dR[1, 0] - dR[0, 1]]) / (2 * h)
            np.testing.assert_allclose(w, J[3:, j], atol=1e-5)


def test_keypoints_are_on_the_palm_side(g1):
    q = g1.neutral()
    kp = g1.keypoints(q)
    assert kp.positions.shape == (2, 9, 3) and kp.normals.shape == (2, 9, 3)
    np.testing.assert_allclose(np.linalg.norm(kp.normals, axis=-1), 1.0, atol=1e-12)
    wrists = g1.wrist_poses(q)
    for h in range(2):
        # Palm side is the wrist frame's -y; the palm keypoint normals point that way.
        palm_out = -wrists[h, :3, 1]
        assert np.all(kp.normals[h, 5:] @ palm_out > 0.99)
        assert np.all(kp.normals[h, 1:5] @ palm_out > 0.9)
    # The hands mirror each other through the sagittal plane (y -> -y).
    # (to 10 µm: the reference places the right shoulder 10 µm nearer the midline)
    np.testing.assert_allclose(kp.positions[0] * [1, -1, 1], kp.positions[1], atol=2e-5)
    # Curling the index finger brings its tip towards the palm.
    closed = q.copy()
    closed[g1.joint_index(["rh_FFJ3", "rh_FFJ2", "rh_FFJ1"])] = [1.4, 1.4, 1.2]
    tip0, tip1 = kp.positions[1, 1], g1.keypoints(closed).positions[1, 1]
    palm = wrists[1, :3, 3] + 0.05 * wrists[1, :3, 2]
    assert np.linalg.norm(tip1 - palm) < np.linalg.norm(tip0 - palm) - 0.03


# Arm joints whose axes are x or z turn the other way on the mirrored (right) arm.
MIRROR_SIGN = {"pitch": 1, "roll": -1, "yaw": -1, "elbow": 1}


def test_the_hands_are_mirror_images_for_any_configuration(g1):
    rng = np.random.default_rng(8)
    q = random_q(g1, rng, 20)
    for ja, jb in zip(g1.arm_joints("left"), g1.arm_joints("right"), strict=True):
        kind = g1.joint_names[ja].split("_")[-2]
        q[:, ja] = MIRROR_SIGN[kind] * q[:, jb]
    q[:, g1.finger_joints("left")] = q[:, g1.finger_joints("right")]
    inside = (q >= g1.limits[:, 0]) & (q <= g1.limits[:, 1])
    q = q[inside.all(axis=1)]
    assert len(q) >= 5
    kp = g1.keypoints(q)
    flip = np.array([1.0, -1.0, 1.0])
    # To 20 µm: the reference puts the right shoulder 10 µm nearer the midline.
    np.testing.assert_allclose(kp.positions[:, 0] * flip, kp.positions[:, 1], atol=2e-5)
    np.testing.assert_allclose(kp.normals[:, 0] * flip, kp.normals[:, 1], atol=1e-4)


def test_left_hand_fingers_match_the_reference_left_hand(g1, tmp_path):
    """Finger kinematics relative to the palm equal the Menagerie left hand's."""
    import re

    from conftest import YCB_DIR

    ref = YCB_DIR.parents[1] / "reference" / "robots" / "menagerie" / "shadow_hand"
    if not ref.is_dir():
        pytest.skip("../shared/reference not present")
    rng = np.random.default_rng(9)
    for side, p in (("left", "lh"), ("right", "rh")):
        text = (ref / f"{side}_hand.xml").read_text()
        text = re.sub(r"<mesh [^>]*/>", "", text)
        text = re.sub(r'<geom[^>]*mesh="[^"]*"[^>]*/>', "", text)
        path = tmp_path / f"{side}.xml"
        path.write_text(text)
        hand = robot.load(path)
        ours = g1.finger_joints(side)
        names = [g1.joint_names[j] for j in ours]
        idx = hand.joint_index(names)
        for _ in range(5):
            qh = np.zeros(hand.dof)
            qh[idx] = rng.uniform(hand.limits[idx, 0], hand.limits[idx, 1])
            q = g1.neutral()
            q[ours] = qh[idx]
            # Body poses relative to each model's palm.
            P_h = hand.fk(qh)
            P_g = g1.fk(q)
            palm_h = P_h[hand.body_names.index(f"{p}_palm")]
            palm_g = P_g[g1.body_names.index(f"{p}_palm")]
            for b in ("ffdistal", "mfdistal", "rfdistal", "lfdistal", "thdistal"):
                rel_h = np.linalg.inv(palm_h) @ P_h[hand.body_names.index(f"{p}_{b}")]
                rel_g = np.linalg.inv(palm_g) @ P_g[g1.body_names.index(f"{p}_{b}")]
                np.testing.assert_allclose(rel_g, rel_h, atol=1e-9, err_msg=f"{side} {b}")


def test_ik_sees_a_half_turn(g1):
    q0 = g1.neutral()
    T = g1.wrist_poses(q0)
    T[:, :3, :3] = T[:, :3, :3] @ np.diag([1.0, -1.0, -1.0])  # palms flipped exactly
    res = g1.ik(T, q0, restarts=2)
    assert not res.success and not res.hand_success.any()
    # The reported error is the real one, not the 0 a matrix log gives at exactly π.
    W = g1.wrist_poses(res.q)
    rel = np.einsum("hji,hjk->hik", T[:, :3, :3], W[:, :3, :3])
    real = np.arccos(np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1))
    np.testing.assert_allclose(res.rot_error, real, atol=1e-6)
    assert np.all(res.rot_error > 1e-3)


def test_batched_and_single_forms_agree(g1):
    rng = np.random.default_rng(3)
    Q = random_q(g1, rng, 7)
    P = g1.fk(Q)
    assert P.shape == (7, len(g1.body_names), 4, 4)
    np.testing.assert_array_equal(P[4], g1.fk(Q[4]))
    assert g1.keypoints(Q).positions.shape == (7, 2, 9, 3)


def test_ik_reaches_random_reachable_wrist_targets(g1):
    rng = np.random.default_rng(4)
    Q = random_q(g1, rng, 400)
    T = g1.wrist_poses(Q)
    res = g1.ik(T)
    ok = (res.pos_error < 1e-3) & (res.rot_error < np.deg2rad(1.0))
    assert ok.all(axis=1).mean() >= 0.99
    assert res.success.mean() >= 0.99
    assert np.all(res.q >= g1.limits[:, 0]) and np.all(res.q <= g1.limits[:, 1])
    # Only arm joints move; the fingers keep their initial values.
    fingers = np.r_[g1.finger_joints("left"), g1.finger_joints("right")]
    np.testing.assert_array_equal(
        res.q[:, fingers], np.broadcast_to(g1.neutral()[fingers], (400, len(fingers)))
    )
    # The reported errors are the real ones.
    got = g1.wrist_poses(res.q)
    np.testing.assert_allclose(
        np.linalg.norm(got[..., :3, 3] - T[..., :3, 3], axis=-1), res.pos_error, atol=1e-9
    )


def test_ik_along_a_trajectory_is_smooth_and_warm_started(g1):
    # A smooth joint-space path; its wrist poses as targets.
    s = np.linspace(0, 1, 60)[:, None]
    q0, q1 = g1.neutral(), g1.neutral()
    arm = np.r_[g1.arm_joints("left"), g1.arm_joints("right")]
    q0[arm], q1[arm] = 0.2, np.tile([-0.6, 0.4, 0.3, 1.0, 0.2, -0.3, 0.1], 2)
    Q = q0 + s * (q1 - q0)
    res = g1.ik(g1.wrist_poses(Q), q0, trajectory=True)
    assert res.success.all()
    assert np.abs(np.diff(res.q[:, arm], axis=0)).max() < 0.1  # no jumps between frames


def test_ik_flags_unreachable_targets_and_rejects_bad_ones(g1):
    T = g1.wrist_poses(g1.neutral())
    far = T.copy()
    far[0, :3, 3] += [2.0, 0, 0]
    res = g1.ik(far)
    assert not res.success
    assert res.hand_success.tolist() == [False, True]
    assert res.pos_error[0] > 1.0 and res.pos_error[1] < 1e-4
    assert np.isfinite(res.q).all()
    bad = T.copy()
    bad[1, 0, 3] = np.nan
    with pytest.raises(InvalidInputError, match="targets"):
        g1.ik(bad)
    with pytest.raises(InvalidInputError, match="targets"):
        g1.ik(T[:1])
    with pytest.raises(InvalidInputError, match="q"):
        g1.fk(np.zeros(3))
    with pytest.raises(InvalidInputError, match="q"):
        g1.fk(np.full(g1.dof, np.nan))
    with pytest.raises(InvalidInputError, match="sites"):
        g1.site_poses(g1.neutral(), "nope")


def test_loading_bad_descriptions_fails_clearly(tmp_path):
    with pytest.raises(RobotModelError, match="no such file"):
        robot.load(tmp_path / "missing.xml")
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco><worldbody><body><joint type='ball'/></body></worldbody></mujoco>")
    with pytest.raises(RobotModelError, match="ball"):
        robot.load(bad)
    bad.write_text("<mujoco><worldbody><body>")
    with pytest.raises(RobotModelError, match="XML"):
        robot.load(bad)
    half = tmp_path / "half.xml"
    half.write_text(
        "<mujoco><worldbody><body><joint/><site name='left_wrist'/></body></worldbody></mujoco>"
    )
    with pytest.raises(RobotModelError, match="keypoint"):
        robot.load(half)


def test_urdf_through_mujoco(tmp_path):
    urdf = tmp_path / "arm.urdf"
    urdf.write_text("""<robot name="arm">
      <link name="base"/>
      <link name="l1"><inertial><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01"
        ixy="0" ixz="0" iyz="0"/></inertial></link>
      <link name="l2"><inertial><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01"
        ixy="0" ixz="0" iyz="0"/></inertial></link>
      <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/>
        <origin xyz="0 0 0.1" rpy="0 0 0"/><axis xyz="0 0 1"/>
        <limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
      <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/>
        <origin xyz="0.3 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
        <limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
    </robot>""")
    r = robot.load(urdf)
    assert r.joint_names == ["j1", "j2"]
    np.testing.assert_allclose(r.limits, [[-1, 1], [-2, 2]])
    P = r.fk([np.pi / 2, 0.0])
    np.testing.assert_allclose(P[-1, :3, 3], [0.0, 0.3, 0.1], atol=1e-12)
