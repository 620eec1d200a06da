"""Batched rollouts side by side with MuJoCo: the robot, the table and a box, N worlds.

Same scene (written for MuJoCo by ``Scene.to_mjcf``, the robot gravity-compensated in both),
same joint-target sequence, same number of worlds and threads, 30 Hz control with 4 physics
steps of 1/120 s per control step. The targets open and close the right hand around a box
under the palm while the arm sways, so fingers touch the box for part of every cycle. Ours
is ``dexman.sim.VecEnv.step`` (state read back every control step); MuJoCo's is
``mujoco.rollout.rollout`` with one ``MjData`` per thread. A joint target becomes MuJoCo's
control through the description's actuators (a tendon actuator gets ``Σ coef·target``).

    python benchmarks/sim.py --quick --json
"""

from __future__ import annotations

import os
import tempfile

import numpy as np
import trimesh

from dexman import robot as robot_mod
from dexman import sim
from dexman.geom import get_num_threads

from _common import best_of, main

H = 0.03
BOX_AT = np.array([0.32, -0.15, 0.75 + H])
PALM_DOWN = np.array([[0, 0, 1], [1, 0, 0], [0, 1, 0]], float)


def scenario(robot, steps):
    """The scene, the start configuration and ``(steps, dof)`` joint targets."""
    box = trimesh.creation.box(extents=(2 * H,) * 3)
    T = np.eye(4)
    T[:3, 3] = BOX_AT
    scene = sim.Scene(sim.Table(), [sim.SceneObject("box", box.vertices, box.faces, T)])
    W = np.eye(4)
    W[:3, :3] = PALM_DOWN
    W[:3, 3] = BOX_AT + [0, 0, H] + PALM_DOWN @ [0.0, 0.023, -0.09]
    right = robot.hands.index("right")
    targets = robot.wrist_poses(np.zeros(robot.dof))[None].copy()
    targets[0, right] = W
    q0 = robot.ik(targets, np.zeros((1, robot.dof))).q[0]
    fingers = robot.finger_joints("right")
    closed = q0.copy()
    closed[fingers] = np.clip(0.9, *robot.limits[fingers].T)
    arm = robot.arm_joints("right")
    t = np.arange(steps) / 30.0
    grip = 0.5 * (1 - np.cos(2 * np.pi * t))[:, None]  # one close/open cycle per second
    actions = q0 + grip * (closed - q0)
    actions[:, arm] += 0.05 * np.sin(2 * np.pi * 0.5 * t)[:, None]
    return scene, q0, actions


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def ours(scene, robot, q0, actions, n):
    before = rss_mb()
    env = sim.VecEnv(scene, robot, n, q0=q0)
    rss = (rss_mb() - before) / n
    contact = []

    def run():
        env.reset()
        contact.clear()
        for a in actions:
            s = env.step(np.broadcast_to(a, (n, len(a))))
            contact.append(s.contacts.any(axis=(2, 3))[:, 1].mean())
        return s

    return env, run, rss, contact


def mujoco_controls(m, robot, actions):
    """MuJoCo controls ``(T, nu)`` for joint targets ``(T, dof)``."""
    import mujoco

    ctrl = np.zeros((len(actions), m.nu))
    col = {n: i for i, n in enumerate(robot.joint_names)}
    for a in range(m.nu):
        kind, obj = m.actuator_trntype[a], m.actuator_trnid[a, 0]
        if kind == mujoco.mjtTrn.mjTRN_JOINT:
            ctrl[:, a] = actions[:, col[m.joint(obj).name]]
        elif kind == mujoco.mjtTrn.mjTRN_TENDON:
            adr, num = m.tendon_adr[obj], m.tendon_num[obj]
            for w in range(adr, adr + num):
                ctrl[:, a] += m.wrap_prm[w] * actions[:, col[m.joint(m.wrap_objid[w]).name]]
    return ctrl


def theirs(scene, robot, q0, actions, n, threads):
    import mujoco
    from mujoco import rollout

    with tempfile.TemporaryDirectory() as tmp:
        m = mujoco.MjModel.from_xml_path(str(scene.to_mjcf(os.path.join(tmp, "scene.xml"))))
    m.opt.timestep = 1.0 / 120.0
    d = mujoco.MjData(m)
    d.qpos[: robot.dof] = q0
    d.ctrl[:] = mujoco_controls(m, robot, q0[None])[0]
    mujoco.mj_forward(m, d)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state = np.empty(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(m, d, state, spec)
    control = np.repeat(mujoco_controls(m, robot, actions), 4, axis=0)
    datas = [mujoco.MjData(m) for _ in range(threads)]
    init = np.tile(state, (n, 1))
    ctrl = np.broadcast_to(control, (n, *control.shape)).copy()

    def run():
        return rollout.rollout(m, datas, init, ctrl, persistent_pool=True)

    return run


def run(quick: bool) -> dict:
    robot = robot_mod.load("g1_shadow")
    n, steps, repeats = (8, 60, 2) if quick else (32, 150, 3)
    threads = get_num_threads()
    scene, q0, actions = scenario(robot, steps)
    _env, ours_run, rss, contact = ours(scene, robot, q0, actions, n)
    t_ours, s = best_of(ours_run, repeats)
    t_mj, _ = best_of(theirs(scene, robot, q0, actions, n, threads), repeats)
    ours_rate, mj_rate = n * steps / t_ours, n * steps / t_mj
    return {
        "control_steps_per_s": ours_rate,
        "mujoco_control_steps_per_s": mj_rate,
        "ratio": ours_rate / mj_rate,
        "threads": threads,
        "num_envs": n,
        "control_steps": steps,
        "rss_mb_per_env": rss,
        "right_hand_contact_fraction": float(np.mean(contact)),
        "box_lifted_m": float(s.object_poses[:, 0, 2, 3].max() - BOX_AT[2]),
    }


if __name__ == "__main__":
    main(run, __doc__)
