"""Batched rollouts of the robot, table and objects (rapier multibodies with PD servos)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from dexman import geom, sim
from dexman import robot as robot_mod
from dexman.errors import DexmanError, InvalidInputError

trimesh = pytest.importorskip("trimesh")

H = 0.03  # half size of the test box
BOX_AT = np.array([0.32, -0.15, 0.75 + H])
# Right wrist frame for a top-down grasp: palm normal down, fingers along +x, thumb to +y.
PALM_DOWN = np.array([[0, 0, 1], [1, 0, 0], [0, 1, 0]], float)


@pytest.fixture(scope="module")
def robot():
    return robot_mod.load("g1_shadow")


def box_scene(center=BOX_AT, half=H, base=None):
    box = trimesh.creation.box(extents=(2 * half,) * 3)
    T = np.eye(4)
    T[:3, 3] = center
    return sim.Scene(
        sim.Table(),
        [sim.SceneObject("box", box.vertices, box.faces, T)],
        robot_base=np.eye(4) if base is None else base,
    )


def test_the_state_has_the_documented_shapes_and_matches_the_kinematics(robot):
    base = np.eye(4)
    base[:3, :3] = Rotation.from_rotvec([0, 0, 0.3]).as_matrix()
    base[:3, 3] = [-0.05, 0.02, 0.0]
    q0 = np.random.default_rng(0).uniform(*robot.limits.T) * 0.5
    env = sim.VecEnv(box_scene(base=base), robot, num_envs=3, q0=q0)
    s = env.reset()
    n, dof = 3, robot.dof
    assert s.q.shape == s.qd.shape == (n, dof)
    assert s.wrist_poses.shape == (n, 2, 4, 4)
    assert s.keypoints.shape == s.keypoint_normals.shape == (n, 2, 9, 3)
    assert s.object_poses.shape == (n, 1, 4, 4) and s.object_velocities.shape == (n, 1, 6)
    assert s.contact_forces.shape == s.contacts.shape == (n, 2, 9, 1)
    np.testing.assert_allclose(s.q, np.broadcast_to(q0, (n, dof)), atol=1e-12)
    want = base @ robot.wrist_poses(q0)
    np.testing.assert_allclose(s.wrist_poses[0], want, atol=1e-9)
    kp = robot.keypoints(q0)
    np.testing.assert_allclose(s.keypoints[1], kp.positions @ base[:3, :3].T + base[:3, 3],
                               atol=1e-9)  # fmt: skip
    np.testing.assert_allclose(s.keypoint_normals[2], kp.normals @ base[:3, :3].T, atol=1e-9)
    s = env.step(np.broadcast_to(q0, (n, dof)))
    assert all(np.isfinite(a).all() for a in s)


def test_a_pd_joint_tracks_a_step_target_as_mujoco_does(robot):
    """An arm joint and a finger joint stepped to new targets follow MuJoCo's response of
    the same description (gravity compensated here, gravity off there)."""
    mujoco = pytest.importorskip("mujoco")
    far = sim.Scene(sim.Table(center=(3.0, 0.0)))  # nothing to touch
    env = sim.VecEnv(far, robot)
    targets = np.zeros((1, robot.dof))
    elbow, finger = robot.joint_index(["left_elbow_joint", "lh_FFJ3"])
    targets[0, elbow], targets[0, finger] = 0.6, 1.0
    ours = np.array([env.step(targets).q[0, [elbow, finger]] for _ in range(60)])

    m = mujoco.MjModel.from_xml_path(str(robot.mjcf_path))
    m.opt.gravity[:] = 0
    d = mujoco.MjData(m)
    d.ctrl[m.actuator("left_elbow_joint").id] = 0.6
    d.ctrl[m.actuator("lh_A_FFJ3").id] = 1.0
    adr = [m.joint(n).qposadr[0] for n in ("left_elbow_joint", "lh_FFJ3")]
    ref = []
    for _ in range(60):
        mujoco.mj_step(m, d, nstep=4)
        ref.append(d.qpos[adr].copy())
    np.testing.assert_allclose(ours, ref, atol=0.08)
    assert abs(ours[-1, 0] - 0.6) < 2e-3 and abs(ours[-1, 1] - 1.0) < 0.02, ours[-1]
    assert np.ptp(ours[-10:, 0]) < 1e-3  # settled, not oscillating


def test_an_object_at_rest_beside_the_robot_drifts_less_than_a_millimetre_in_10_s(robot):
    env = sim.VecEnv(box_scene(center=[0.5, 0.2, 0.75 + H]), robot)
    start = env.reset().object_poses[0, 0]
    hold = np.zeros((1, robot.dof))
    for _ in range(300):
        s = env.step(hold)
    assert np.linalg.norm(s.object_poses[0, 0, :3, 3] - start[:3, 3]) < 1e-3
    assert not s.contacts.any()


def _ik(robot, T, q):
    targets = robot.wrist_poses(q)[None].copy()
    targets[0, robot.hands.index("right")] = T
    res = robot.ik(targets, q[None])
    assert res.success[0]
    return res.q[0]


def _wrist_over_box(lift=0.0):
    T = np.eye(4)
    T[:3, :3] = PALM_DOWN
    # The palm 2.3 cm above the box top, 9 cm of palm behind its centre.
    T[:3, 3] = BOX_AT + [0, 0, H + lift] + PALM_DOWN @ [0.0, 0.023, -0.09]
    return T


def _hand_shape(robot, q, inset):
    """Finger joints putting the thumb tip on the box's near face and the four fingertips on
    its far face, ``inset`` metres inside the faces (negative: outside)."""
    q = q.copy()
    right = robot.hands.index("right")
    lo, hi = robot.limits.T
    groups = [(robot.joint_index([f"rh_THJ{i}" for i in (5, 4, 3, 2, 1)]), 0, [-H + inset, 0.02])]
    for i, f in enumerate(("FF", "MF", "RF", "LF")):
        idx = robot.joint_index([f"rh_{f}J{j}" for j in (3, 2, 1)])
        groups.append((idx, 1 + i, [H - inset, (0.033, 0.011, -0.011, -0.033)[i]]))
    for idx, k, (x, y) in groups:

        def residual(v, idx=idx, k=k, x=x, y=y):
            qq = q.copy()
            qq[idx] = v
            return robot.keypoints(qq).positions[right, k] - BOX_AT - [x, y, 0.0]

        v0 = np.clip(np.full(len(idx), 0.3), lo[idx], hi[idx])
        q[idx] = least_squares(residual, v0, bounds=(lo[idx], hi[idx])).x
    return q


def test_the_hand_closing_on_a_box_lifts_it_and_holds_it_for_3_s(robot):
    right = robot.hands.index("right")
    q_grasp = _ik(robot, _wrist_over_box(), np.zeros(robot.dof))
    q_open = _hand_shape(robot, q_grasp, -0.012)
    q_close = _hand_shape(robot, q_grasp, 0.006)
    q_above = _ik(robot, _wrist_over_box(0.05), q_open)
    q_lift = _ik(robot, _wrist_over_box(0.10), q_close)
    env = sim.VecEnv(box_scene(), robot, q0=q_above)
    s = env.reset()

    def move(a, b, n):
        nonlocal s
        for k in range(n):
            s = env.step((a + (k + 1) / n * (b - a))[None])

    move(q_above, q_above, 5)
    move(q_above, q_open, 20)  # descend around the box
    move(q_open, q_close, 20)  # close
    move(q_close, q_close, 10)  # let the fingers squeeze
    assert s.contacts[0, right, 0, 0] and s.contacts[0, right, 1:5, 0].any()
    move(q_close, q_lift, 30)  # lift the wrist 10 cm in 1 s
    z_lifted = s.object_poses[0, 0, 2, 3] - BOX_AT[2]
    in_hand = np.linalg.inv(s.wrist_poses[0, right]) @ s.object_poses[0, 0]
    move(q_lift, q_lift, 90)  # hold 3 s
    in_hand_after = np.linalg.inv(s.wrist_poses[0, right]) @ s.object_poses[0, 0]
    assert z_lifted > 0.03, f"the box rose only {z_lifted:.3f} m"
    assert s.object_poses[0, 0, 2, 3] - BOX_AT[2] > 0.03
    assert np.linalg.norm(in_hand_after[:3, 3] - in_hand[:3, 3]) < 5e-3
    assert s.contacts[0, right, 0, 0] and s.contact_forces[0, right, :, 0].sum() > 1.0


def test_results_do_not_depend_on_the_thread_count_and_resets_replay_exactly(robot):
    config = sim.SimConfig(object_pos_noise=0.01, object_yaw_noise=0.2)
    rng = np.random.default_rng(1)
    actions = rng.uniform(-0.3, 0.3, (20, 4, robot.dof))

    def run(threads):
        geom.set_num_threads(threads)
        try:
            env = sim.VecEnv(box_scene(), robot, num_envs=4, seed=7, config=config)
            first = env.reset().object_poses
            out = [env.step(a).q for a in actions]
            env.reset([1, 3])
            replay = [env.step(a) for a in actions]
            return first, np.array(out), replay
        finally:
            geom.set_num_threads(None)

    f1, q1, r1 = run(1)
    f2, q2, r2 = run(2)
    np.testing.assert_array_equal(f1, f2)
    np.testing.assert_array_equal(q1, q2)
    for a, b in zip(r1, r2, strict=True):
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(x, y)
    # Worlds differ from each other (their own perturbations) ...
    assert np.abs(f1[0] - f1[1]).max() > 1e-4
    # ... each reset draws anew, and an env built with the same seed replays the draws.
    env = sim.VecEnv(box_scene(), robot, num_envs=4, seed=7, config=config)
    assert not np.array_equal(env.observe().object_poses, f1)
    np.testing.assert_array_equal(env.reset().object_poses, f1)


def _same(a, b):
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)


def test_a_saved_state_is_loaded_bit_for_bit_and_goes_on_as_the_original(robot):
    config = sim.SimConfig(object_pos_noise=0.01, object_yaw_noise=0.2)
    rng = np.random.default_rng(3)
    q0 = robot.neutral()
    env = sim.VecEnv(box_scene(), robot, num_envs=4, seed=5, q0=q0, config=config)
    moved = box_scene().objects[0].pose[None, None].copy()
    moved[..., 0, 3] += 0.02
    for k in range(30):  # worlds reset at different steps, some at given poses
        env.step(q0 + rng.uniform(-0.3, 0.3, (4, robot.dof)))
        if k == 7:
            env.reset([1, 2])
        if k == 19:
            env.reset([2], q=q0[None] + 0.1, object_poses=moved)
    saved = env.state_dict()
    other = sim.VecEnv(box_scene(), robot, num_envs=4, seed=5, q0=q0, config=config)
    _same(other.load_state_dict(saved), env.observe())
    for k in range(15):  # the same future, resets and their perturbations included
        a = q0 + rng.uniform(-0.3, 0.3, (4, robot.dof))
        _same(other.step(a), env.step(a))
        if k == 4:
            _same(other.reset([0, 3]), env.reset([0, 3]))
    # The journal is kept only as far back as the oldest episode's start: world 1's, reset
    # after the 8th of the first 30 steps.
    assert len(env._steps) == 30 - 8 + 15
    with pytest.raises(InvalidInputError, match="saved for 4 worlds"):
        sim.VecEnv(box_scene(), robot, num_envs=2, seed=5, q0=q0).load_state_dict(saved)


def test_stepping_some_worlds_leaves_the_others_and_matches_stepping_all(robot):
    rng = np.random.default_rng(4)
    q0 = robot.neutral()
    a = sim.VecEnv(box_scene(), robot, num_envs=3, q0=q0)
    b = sim.VecEnv(box_scene(), robot, num_envs=3, q0=q0)
    targets = q0 + rng.uniform(-0.3, 0.3, (3, robot.dof))
    before = b.observe()
    a.step(targets)
    b._core.step_some([2, 0], targets[[2, 0]])
    after = b.observe()
    np.testing.assert_array_equal(after.q[[0, 2]], a.observe().q[[0, 2]])
    np.testing.assert_array_equal(after.q[1], before.q[1])
    for bad in ([0, 0], [3]):
        with pytest.raises(InvalidInputError, match="env_ids"):
            b._core.step_some(bad, targets[: len(bad)])


def test_a_reset_world_is_the_same_as_a_new_one(robot):
    env = sim.VecEnv(box_scene(), robot, num_envs=2)
    a = np.full((2, robot.dof), 0.2)
    for _ in range(10):
        env.step(a)
    env.reset([0])
    s0 = [env.step(a) for _ in range(5)]
    fresh = sim.VecEnv(box_scene(), robot, num_envs=2)
    s1 = [fresh.step(a) for _ in range(5)]
    for x, y in zip(s0, s1, strict=True):
        np.testing.assert_array_equal(x.q[0], y.q[0])
        np.testing.assert_array_equal(x.object_poses[0], y.object_poses[0])
    assert not np.array_equal(s0[-1].q[1], s1[-1].q[1])  # env 1 kept its history


def test_reset_puts_the_robot_and_objects_where_asked(robot):
    env = sim.VecEnv(box_scene(), robot, num_envs=2)
    q = np.zeros((1, robot.dof))
    q[0, robot.joint_index("right_elbow_joint")] = 0.7
    T = np.eye(4)
    T[:3, 3] = [0.5, 0.1, 0.75 + H]
    s = env.reset([1], q=q, object_poses=T[None, None])
    np.testing.assert_allclose(s.q[1], q[0], atol=1e-12)
    np.testing.assert_allclose(s.object_poses[1, 0], T, atol=1e-12)
    np.testing.assert_allclose(s.object_poses[0, 0, :3, 3], BOX_AT, atol=1e-12)


@pytest.mark.parametrize(
    "call",
    [
        lambda env, dof: env.step(np.zeros((3, dof))),
        lambda env, dof: env.step(np.full((2, dof), np.nan)),
        lambda env, dof: env.step(np.zeros((2, dof + 1))),
        lambda env, dof: env.reset([2]),
        lambda env, dof: env.reset([0, 0]),
        lambda env, dof: env.reset([-1]),
        lambda env, dof: env.reset([0], q=np.zeros((2, dof))),
        lambda env, dof: env.reset([0], object_poses=np.zeros((1, 1, 4, 4))),
        lambda env, dof: env.reset(np.array([True])),
    ],
)
def test_bad_calls_raise_clear_errors(robot, call):
    env = sim.VecEnv(box_scene(), robot, num_envs=2)
    with pytest.raises(DexmanError):
        call(env, robot.dof)
    env.step(np.zeros((2, robot.dof)))  # still usable


@pytest.mark.parametrize(
    "kwargs",
    [{"num_envs": 0}, {"seed": -1}, {"q0": np.zeros(3)}, {"config": None, "scene": "x"}],
)
def test_bad_construction_raises_clear_errors(robot, kwargs):
    scene = kwargs.pop("scene", box_scene())
    with pytest.raises(InvalidInputError):
        sim.VecEnv(scene, robot, **{k: v for k, v in kwargs.items() if k != "config"})


@pytest.mark.parametrize(
    "kwargs",
    [
        {"dt": 0.0},
        {"substeps": 0},
        {"pgs_iterations": 1.5},
        {"object_pos_noise": -1},
        {"contact_prediction": 0.0},
        {"contact_prediction": float("nan")},
    ],
)
def test_bad_sim_config_is_refused(kwargs):
    with pytest.raises(InvalidInputError):
        sim.SimConfig(**kwargs)
