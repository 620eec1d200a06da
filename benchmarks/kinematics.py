"""Robot kinematics side by side with MuJoCo (batched FK) and mink (wrist IK), plus the
neural finger IK's accuracy.

Same model file (robots/g1_shadow.xml), same configurations and targets, same thread count:
MuJoCo's ``mj_kinematics`` runs in a pool of ``threads`` workers, one ``MjData`` each; mink
solves each target from the same start with its QP (daqp) until the same tolerance. The
neural IK figures are the held-out fingertip errors of the default network (trained once and
cached, see dexman.neural_ik).

    python benchmarks/kinematics.py --quick --json
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np

from dexman import robot
from dexman.geom import get_num_threads

from _common import best_of, main


def mujoco_fk(m, datas, Q, rotations):
    """Body positions (and with ``rotations`` the rotation matrices too, as ours returns) for
    each configuration, by ``mj_kinematics`` in a pool of one thread per ``MjData``."""
    import mujoco

    out = np.empty((len(Q), m.nbody - 1, 12 if rotations else 3))
    chunks = np.array_split(np.arange(len(Q)), len(datas))

    def run(k):
        d = datas[k]
        for i in chunks[k]:
            d.qpos[:] = Q[i]
            mujoco.mj_kinematics(m, d)
            out[i, :, :3] = d.xpos[1:]
            if rotations:
                out[i, :, 3:] = d.xmat[1:]

    with ThreadPoolExecutor(len(datas)) as pool:
        list(pool.map(run, range(len(datas))))
    return out


def mink_ik(m, r, targets, q0, pos_tol, rot_tol, max_steps=300):
    """Solves each target from q0 with mink; returns (q, success) per target."""
    import mink

    sites = ["left_wrist", "right_wrist"]
    q_out = np.empty((len(targets), m.nq))
    ok = np.zeros(len(targets), bool)
    limits = [mink.ConfigurationLimit(m)]
    for n, T in enumerate(targets):
        cfg = mink.Configuration(m, q0.copy())
        tasks = []
        for s, Ts in zip(sites, T, strict=True):
            task = mink.FrameTask(s, "site", position_cost=1.0, orientation_cost=0.2,
                                  lm_damping=1e-6)  # fmt: skip
            task.set_target(mink.SE3.from_matrix(Ts))
            tasks.append(task)
        for _ in range(max_steps):
            vel = mink.solve_ik(cfg, tasks, 1.0, "daqp", damping=1e-9, limits=limits)
            cfg.integrate_inplace(vel, 1.0)
            W = r.wrist_poses(cfg.q)
            pe = np.linalg.norm(W[:, :3, 3] - T[:, :3, 3], axis=-1)
            rel = np.einsum("hji,hjk->hik", T[:, :3, :3], W[:, :3, :3])
            re = np.arccos(np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1))
            if (pe < pos_tol).all() and (re < rot_tol).all():
                ok[n] = True
                break
        q_out[n] = cfg.q
    return q_out, ok


def run(quick: bool) -> dict:
    import mujoco

    from dexman.neural_ik import NeuralIK

    r = robot.load("g1_shadow")
    m = mujoco.MjModel.from_xml_path(str(r.mjcf_path))
    threads = get_num_threads()
    rng = np.random.default_rng(0)
    res: dict = {"threads": threads, "quick": quick, "dof": r.dof, "bodies": len(r.body_names)}
    repeats = 2 if quick else 5

    n_fk = 20_000 if quick else 100_000
    Q = rng.uniform(r.limits[:, 0], r.limits[:, 1], size=(n_fk, r.dof))
    datas = [mujoco.MjData(m) for _ in range(threads)]
    t_ours, ours = best_of(lambda: r.fk(Q), repeats)
    # Conservative: MuJoCo copies out positions only; with rotations too it does our work.
    t_mj, _ = best_of(lambda: mujoco_fk(m, datas, Q, False), repeats)
    t_mj_full, theirs = best_of(lambda: mujoco_fk(m, datas, Q, True), repeats)
    res.update(
        fk_configs=n_fk,
        fk_s=t_ours,
        mujoco_fk_s=t_mj,
        mujoco_fk_full_poses_s=t_mj_full,
        fk_speedup_vs_mujoco=t_mj / t_ours,
        fk_speedup_vs_mujoco_full_poses=t_mj_full / t_ours,
        fk_max_abs_diff_m=float(np.abs(ours[:, :, :3, 3] - theirs[..., :3]).max()),
        fk_max_abs_diff_rot=float(
            np.abs(ours[:, :, :3, :3].reshape(*ours.shape[:2], 9) - theirs[..., 3:]).max()
        ),
    )

    n_ik = 30 if quick else 200
    Qt = rng.uniform(r.limits[:, 0], r.limits[:, 1], size=(n_ik, r.dof))
    targets = r.wrist_poses(Qt)
    q0 = r.neutral()
    pos_tol, rot_tol = 1e-4, 1e-3
    t_ours, ik = best_of(lambda: r.ik(targets, q0, pos_tolerance=pos_tol,
                                      rot_tolerance=rot_tol), repeats)  # fmt: skip
    t_mink, (_, mink_ok) = best_of(lambda: mink_ik(m, r, targets, q0, pos_tol, rot_tol), 1)
    res.update(
        ik_targets=n_ik,
        ik_s=t_ours,
        mink_ik_s=t_mink,
        ik_speedup_vs_mink=t_mink / t_ours,
        ik_success_rate=float(ik.success.mean()),
        mink_ik_success_rate=float(mink_ok.mean()),
        ik_success_rate_1mm_1deg=float(
            ((ik.pos_error < 1e-3) & (ik.rot_error < np.deg2rad(1))).all(1).mean()
        ),
    )

    reports = {s: NeuralIK.load_or_train(r, s).report for s in r.hands}
    res.update(
        neural_ik_tip_error_mm_mean=float(
            np.mean([x["tip_error_mm_mean"] for x in reports.values()])
        ),
        neural_ik_tip_error_mm_p95=float(np.max([x["tip_error_mm_p95"] for x in reports.values()])),
        neural_ik_train_seconds={s: x["train_seconds"] for s, x in reports.items()},
    )
    return res


if __name__ == "__main__":
    main(run, __doc__)
