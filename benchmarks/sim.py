"""Batched rollouts side by side with MuJoCo: the robot, the table and a box, N worlds.

Same scene (written for MuJoCo by ``Scene.to_mjcf``, the robot gravity-compensated in both),
same joint-target sequence, same number of worlds and threads, 30 Hz control with 4 physics
steps of 1/120 s per control step. MuJoCo runs twice: like for like, with robot
self-collision filtered out as ours does (robot geoms touch the table and objects only; the
``ratio``), and with the scene as ``to_mjcf`` writes it, self-collision on
(``ratio_mujoco_self_collision``). The targets open and close the right hand around a box
under the palm while the arm sways, so fingers touch the box for part of every cycle. Ours
is ``dexman.sim.VecEnv.step`` (state read back every control step); MuJoCo's is
``mujoco.rollout.rollout`` with one ``MjData`` per thread. A joint target becomes MuJoCo's
control through the description's actuators (a tendon actuator gets ``Σ coef·target``).

A dense scan: the same motion with the box replaced by an apple of its size as a 30k-vertex
scan (a 25k-vertex convex hull) and as a 500-vertex mesh, both through the default collision
shapes (:mod:`dexman.collision`): ``scan_ratio`` is the scan's rate over the mesh's (the goal
is at least 0.8). ``scan_full_hull_ratio`` is the scan's rate with its full convex hull
(``max_hull_vertices`` unbounded), the cost the bound removes.

    python benchmarks/sim.py --quick --json
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import tempfile
import time

import numpy as np
import trimesh

from dexman import robot as robot_mod
from dexman import sim
from dexman.geom import get_num_threads

from _common import best_of, main

H = 0.03
BOX_AT = np.array([0.32, -0.15, 0.75 + H])
PALM_DOWN = np.array([[0, 0, 1], [1, 0, 0], [0, 1, 0]], float)


def scenario(robot, steps, mesh=None):
    """The scene, the start configuration and ``(steps, dof)`` joint targets; the object is
    a box, or ``mesh`` ``(vertices, faces)`` of the box's size."""
    box = trimesh.creation.box(extents=(2 * H,) * 3)
    v, f = mesh if mesh is not None else (box.vertices, box.faces)
    T = np.eye(4)
    T[:3, 3] = BOX_AT
    scene = sim.Scene(sim.Table(), [sim.SceneObject("box", v, f, T)])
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


def ours(scene, robot, q0, actions, n, config=None):
    before = rss_mb()
    env = sim.VecEnv(scene, robot, n, q0=q0, config=config)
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


def filter_self_collision(m) -> None:
    """Robot geoms touch only non-robot geoms: robot ``contype 1, conaffinity 2``, the table and
    objects ``3, 3`` (MuJoCo collides a pair when ``contype_a & conaffinity_b`` or the converse
    is non-zero). Visual geoms (``0, 0``) stay visual."""
    robot_root = m.body("robot_base").id
    for g in range(m.ngeom):
        if m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0:
            continue
        body = m.geom_bodyid[g]
        while body != 0 and body != robot_root:
            body = m.body_parentid[body]
        if body == robot_root:
            m.geom_contype[g], m.geom_conaffinity[g] = 1, 2
        else:
            m.geom_contype[g], m.geom_conaffinity[g] = 3, 3


def theirs(scene, robot, q0, actions, n, threads, self_collision):
    import mujoco
    from mujoco import rollout

    with tempfile.TemporaryDirectory() as tmp:
        m = mujoco.MjModel.from_xml_path(str(scene.to_mjcf(os.path.join(tmp, "scene.xml"))))
    if not self_collision:
        filter_self_collision(m)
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


# Where our time goes, by the symbols perf samples in (first match wins).
PROFILE_BINS = [
    ("multibody_dynamics", r"multibody|TreeMass"),
    ("collision_detection",
     r"narrow_phase|NarrowPhase|broad_phase|BroadPhase|parry|Bvh|contact_manifold|collision"),
    ("constraint_solver", r"solver|[Cc]onstraint|island"),
    ("dexman", r"dexman"),
]  # fmt: skip


def profile(fn) -> dict | None:
    """Fractions of the samples of one ``fn()`` call in each of ``PROFILE_BINS``, the rest of
    our extension (``other_native``: rapier's pipeline, nalgebra, the allocator) and the
    rest of the process (``python``). ``None`` when ``perf`` is unavailable."""
    if shutil.which("perf") is None:
        return None
    with tempfile.TemporaryDirectory() as tmp:
        data = os.path.join(tmp, "perf.data")
        rec = subprocess.Popen(
            ["perf", "record", "-q", "-F", "999", "-p", str(os.getpid()), "-o", data],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        try:
            time.sleep(0.5)  # perf attaches
            fn()
        finally:
            rec.send_signal(signal.SIGINT)
            rec.wait()
        out = subprocess.run(
            ["perf", "report", "-i", data, "--stdio", "--no-children", "-F", "overhead,dso,sym",
             "-t", "|"],
            capture_output=True, text=True, check=False,
        ).stdout  # fmt: skip
    bins = dict.fromkeys([b for b, _ in PROFILE_BINS] + ["other_native", "python"], 0.0)
    for line in out.splitlines():
        parts = line.split("|")
        if line.startswith("#") or len(parts) < 3:
            continue
        try:
            share = float(parts[0].strip().rstrip("%")) / 100.0
        except ValueError:
            continue
        dso, sym = parts[1].strip(), parts[2]
        name = next((b for b, pat in PROFILE_BINS if re.search(pat, sym)), None)
        if name is None:
            name = "other_native" if "_core" in dso else "python"
        bins[name] += share
    total = sum(bins.values())
    return {k: v / total for k, v in bins.items()} if total > 0 else None


def apples():
    """An apple of the box's size as a scan (about 30k vertices on its curved surface, about
    25k of them on its convex hull, as a scanned apple's) and as a 482-vertex mesh."""
    from dexman.sources.synthetic.shapes import apple_mesh

    size = (2 * H,) * 3
    return apple_mesh(size, resolution=88), apple_mesh(size, resolution=12)


def scan_rates(robot, n, steps, repeats) -> dict:
    """Control steps per second with the apple as a scan (default shapes and full hull) and as
    a 500-vertex mesh, interleaved."""
    from dexman.collision import CollisionConfig, collision_shape

    scan, mesh = apples()
    full = sim.SimConfig(collision=CollisionConfig(max_hull_vertices=100_000, decompose="never"))
    runs = {}
    for name, m, cfg in (("scan", scan, None), ("mesh", mesh, None), ("scan_full", scan, full)):
        scene, q0, actions = scenario(robot, steps, m)
        runs[name] = ours(scene, robot, q0, actions, n, cfg)[1]
    best = dict.fromkeys(runs, float("inf"))
    for _ in range(repeats):
        for name, fn in runs.items():
            best[name] = min(best[name], best_of(fn, 1)[0])
    rate = {k: n * steps / t for k, t in best.items()}
    return {
        "scan_vertices": len(scan[0]),
        "scan_hull_vertices": collision_shape(*scan).hull_vertices,
        "mesh_vertices": len(mesh[0]),
        "scan_control_steps_per_s": rate["scan"],
        "mesh_control_steps_per_s": rate["mesh"],
        "scan_ratio": rate["scan"] / rate["mesh"],
        "scan_full_hull_ratio": rate["scan_full"] / rate["mesh"],
    }


def run(quick: bool) -> dict:
    robot = robot_mod.load("g1_shadow")
    n, steps, repeats = (8, 60, 2) if quick else (32, 150, 3)
    threads = get_num_threads()
    scene, q0, actions = scenario(robot, steps)
    env, ours_run, rss, contact = ours(scene, robot, q0, actions, n)
    mj = theirs(scene, robot, q0, actions, n, threads, self_collision=False)
    mj_self = theirs(scene, robot, q0, actions, n, threads, self_collision=True)
    # Interleaved, so that load from other processes falls on all three alike.
    t_ours = t_mj = t_mj_self = float("inf")
    for _ in range(repeats):
        t, s = best_of(ours_run, 1)
        t_ours = min(t_ours, t)
        t_mj = min(t_mj, best_of(mj, 1)[0])
        t_mj_self = min(t_mj_self, best_of(mj_self, 1)[0])
    ours_rate, mj_rate, mj_self_rate = n * steps / t_ours, n * steps / t_mj, n * steps / t_mj_self
    return {
        "control_steps_per_s": ours_rate,
        "mujoco_control_steps_per_s": mj_rate,
        "ratio": ours_rate / mj_rate,
        "mujoco_self_collision_control_steps_per_s": mj_self_rate,
        "ratio_mujoco_self_collision": ours_rate / mj_self_rate,
        "threads": threads,
        "num_envs": n,
        "control_steps": steps,
        "rss_mb_per_env": rss,
        "right_hand_contact_fraction": float(np.mean(contact)),
        # MuJoCo's geoms have margin 0: only touching pairs make contacts there.
        "contact_prediction_m": env.config.contact_prediction,
        "box_lifted_m": float(s.object_poses[:, 0, 2, 3].max() - BOX_AT[2]),
        "profile": profile(ours_run),
    } | scan_rates(robot, n, steps, repeats)


if __name__ == "__main__":
    main(run, __doc__)
