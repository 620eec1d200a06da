"""Tracking a retargeted reference in its scene with residual actions (DexMan §3.4, App. A.5).

The VecEnv contract (shapes for ``N`` environments; torch float32 on the CPU):

* ``num_envs``, ``num_obs``, ``num_actions``, ``max_episode_length`` (control steps).
* ``reset() -> obs (N, num_obs)``: every environment back to frame 0.
* ``step(actions (N, num_actions)) -> (obs (N, num_obs), rewards (N,), dones (N,) bool,
  info)``: actions are clipped to [-1, 1]; environments that finish (the last frame, or the
  object more than ``terminate_distance`` from its target, 4 cm by default) are reset (to
  frame 0, or with ``TaskConfig.reference_init`` to a random reference frame) and their
  ``obs`` is the new episode's first. ``info`` holds ``reward/<term>`` (N,), and for the
  finished environments ``episode_success`` (bool), ``episode_pos_error`` and
  ``episode_rot_error`` (means over the episode), ``episode_length`` (steps) and
  ``episode_from_start`` (bool: the episode started at frame 0).

Observations (Tab. 6, plus the accumulated residuals, scaled by their bounds): joint
positions and velocities, the reference's finger joints at the next frame, the current and
reference wrist poses (position + 6-D rotation per hand), the object's pose and its target at
the next frame (position + 6-D rotation per object), with ``TaskConfig.lookahead`` the
reference's finger joints, wrists and object targets that many steps further, the reference phase
``t / (T - 1)`` for a reference of ``T`` frames (past 1 in the hold).

Actions per acting hand (:attr:`TrackingTask.acting`: every hand, or with
``TaskConfig.unseen_hands = "still"`` those the demo shows): ``Δx`` (3) and ``Δω`` (3) per
hand, then ``Δθ`` (the hands' finger joints, hand after hand), each scaled and
**accumulated** over the episode (clipped to ``max_residual_*``). The wrist target is the
reference wrist pose moved by ``Δx`` and turned by ``exp(Δω)``; arm joints follow by the
robot's IK (batched, warm-started from the current joints); finger targets are the
reference's plus ``Δθ``, clipped to the joint limits; all go to the PD servos.

Success (§4.2): every step of the episode within 0.03 m and 0.5 rad of the target object
pose.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from dexman import _rotations as rotations
from dexman import geom, sim
from dexman import robot as robot_mod
from dexman.errors import InvalidInputError
from dexman.retarget import Reference
from dexman.rl import rewards as R

TAU = np.array([0.03] * 5 + [0.05] * 4)
SUCCESS_POS, SUCCESS_ROT = 0.03, 0.5


@dataclass(frozen=True)
class TaskConfig:
    """Task settings (App. A.5); lengths in metres, angles in radians, per control step."""

    action_pos: float = 0.005
    action_rot: float = 0.03
    action_joint: float = 0.05
    max_residual_pos: float = 0.08
    max_residual_rot: float = 0.6
    max_residual_joint: float = 0.8
    ik_iterations: int = 10
    terminate_distance: float = 0.04
    """End an episode early when the object is this far (m) from its target; near the 3 cm
    success bound, so that training does not pay for following loosely (``docs/rl.md``)."""
    terminate_rotation: float = 0.6
    """End an episode early when the object is turned this far (rad) from its target; the
    rotational twin of ``terminate_distance``, near the 0.5 rad success bound."""
    hold_steps: int = 10
    """Training episodes go on this many control steps past the reference's last frame, the
    targets held there: the object must stay where it was put, so letting go cleanly pays
    (otherwise a failure in the last few frames costs the policy almost nothing).
    :func:`dexman.rl.runs.evaluate` scores the reference's frames only."""
    object_pos_noise: float = 0.005
    """Horizontal start perturbation of the object (std, m) at each reset; the same as
    :func:`dexman.rl.runs.evaluate` applies (``docs/rl.md``)."""
    object_yaw_noise: float = 0.05
    prior_spacing: float = 0.005
    """Longest mesh edge (m) when extracting the contact prior. ``P(t)`` pairs a keypoint with
    the nearest mesh *vertex* (§3.4), which stands for the nearest surface point only on a
    dense mesh such as a reconstruction; a coarse mesh is subdivided to this spacing first.
    On the 8 corners of a 6 cm box, fingertips on a face's middle are 4.2 cm from every
    vertex (beyond τ = 3 cm, so no pair) and the palm keypoints are pulled to corners."""
    reference_init: float = 0.0
    """Share of the resets after an episode's end that start at a random reference frame
    ``t0`` in ``[0, T - 2]`` instead of frame 0: the robot at the retargeted ``q(t0)`` (at
    rest), the object at its target pose at ``t0`` (perturbed as at frame 0), the residuals
    zero. The first reset and :meth:`TrackingTask.reset` always start at frame 0."""
    lookahead: int = 10
    """Control steps ahead of the next frame at which the observation also holds the
    reference's finger joints, wrist poses and object targets (clipped to the last frame);
    0: the next frame only. A long reference's motion can turn within a few frames; seeing it
    ahead lets the policy start a tilt, a lift or a release in time (accumulated residuals
    take steps to unwind; ``docs/rl.md``)."""
    unseen_hands: str = "still"
    """A hand the demo never shows (no frame detects it): ``"act"``, the policy moves it as
    any other; ``"still"``, it has no actions and follows its retargeted motion as it is.
    Residuals accumulate, so a hand no reward term holds drifts with the policy's noise to
    its residual bounds (``docs/rl.md``)."""
    curriculum: float = 0.0
    """Share of the training's updates over which the termination bounds tighten, linearly,
    from ``curriculum_scale`` times ``terminate_distance`` and ``terminate_rotation`` to
    them (0: the bounds from the start). Loose bounds early let a long episode run on past
    the first slip, so the later frames are seen at all."""
    curriculum_scale: float = 2.0
    """The termination bounds' multiple at the curriculum's start."""
    rewards: R.RewardConfig = field(default_factory=R.RewardConfig)

    def __post_init__(self) -> None:
        if self.unseen_hands not in ("act", "still"):
            raise InvalidInputError(f"unseen_hands: 'act' or 'still', got {self.unseen_hands!r}")
        if not (isinstance(self.curriculum, int | float) and 0 <= self.curriculum <= 1):
            raise InvalidInputError(f"curriculum: a share in [0, 1], got {self.curriculum!r}")
        if not (isinstance(self.curriculum_scale, int | float) and self.curriculum_scale >= 1):
            raise InvalidInputError(f"curriculum_scale: >= 1, got {self.curriculum_scale!r}")
        if not (isinstance(self.lookahead, int) and 0 <= self.lookahead <= 1000):
            raise InvalidInputError(f"lookahead: an integer in [0, 1000], got {self.lookahead!r}")
        if not (isinstance(self.reference_init, int | float) and 0 <= self.reference_init <= 1):
            raise InvalidInputError(
                f"reference_init: a share in [0, 1], got {self.reference_init!r}"
            )
        if not (isinstance(self.hold_steps, int) and self.hold_steps >= 0):
            raise InvalidInputError(f"hold_steps: an integer >= 0, got {self.hold_steps!r}")
        for k in (
            "action_pos",
            "action_rot",
            "action_joint",
            "terminate_distance",
            "terminate_rotation",
            "prior_spacing",
        ):
            v = getattr(self, k)
            if not (math.isfinite(v) and v > 0):
                raise InvalidInputError(f"{k}: must be positive, got {v}")


@dataclass
class TaskData:
    """What a task tracks: the reference, the scene and the object targets.

    ``targets (T, O, 4, 4)`` are object-to-world poses per reference frame; ``human_keypoints
    (T, H, 9, 3)`` the human's keypoints (``dexman.robot.HUMAN_KEYPOINT_INDEX``) that the
    contact priors come from.
    """

    reference: Reference
    scene: sim.Scene
    targets: np.ndarray
    human_keypoints: np.ndarray

    def __post_init__(self) -> None:
        T, n_obj = len(self.reference), len(self.scene.objects)
        if n_obj == 0:
            raise InvalidInputError("scene: a tracking task needs an object")
        if self.targets.shape != (T, n_obj, 4, 4):
            raise InvalidInputError(
                f"targets: expected ({T}, {n_obj}, 4, 4), got {self.targets.shape}"
            )
        if self.human_keypoints.shape[0] != T or self.human_keypoints.shape[2:] != (9, 3):
            raise InvalidInputError(f"human_keypoints: expected ({T}, H, 9, 3)")
        if T < 2:
            raise InvalidInputError("reference: needs at least 2 frames")


def _six_d(Rm: torch.Tensor) -> torch.Tensor:
    """First two columns of rotation matrices, flattened: ``(..., 6)``."""
    return Rm[..., :, :2].transpose(-1, -2).reshape(*Rm.shape[:-2], 6)


class TrackingTask:
    """Residual tracking of a :class:`TaskData` over ``num_envs`` simulated worlds (see the
    module docstring for the contract)."""

    def __init__(
        self,
        data: TaskData,
        num_envs: int = 64,
        seed: int = 0,
        config: TaskConfig | None = None,
        robot=None,
    ) -> None:
        self.data = data
        self.cfg = cfg = config or TaskConfig()
        self.robot = robot or robot_mod.load(data.scene.robot)
        ref = data.reference
        self.num_envs = int(num_envs)
        self.max_episode_length = len(ref) - 1 + cfg.hold_steps
        self.hands = self.robot.hands
        self.fingers = [self.robot.finger_joints(h) for h in self.hands]
        self.finger_all = np.concatenate(self.fingers)
        self.lo, self.hi = self.robot.limits[:, 0], self.robot.limits[:, 1]
        sim_cfg = sim.SimConfig(
            object_pos_noise=cfg.object_pos_noise, object_yaw_noise=cfg.object_yaw_noise
        )
        self.env = sim.VecEnv(
            data.scene, self.robot, self.num_envs, seed, q0=ref.q[0], config=sim_cfg
        )
        self.base_inv = np.linalg.inv(data.scene.robot_base)
        self.H = len(self.hands)
        seen = np.asarray(ref.detected, bool).any(axis=0)
        acting = [h for h in range(self.H) if cfg.unseen_hands == "act" or seen[h]]
        self.acting = acting or list(range(self.H))
        """The hands with actions, in the action layout's order."""
        offsets = np.cumsum([0, *(len(f) for f in self.fingers)])
        self._acting_fingers = np.concatenate(
            [np.arange(offsets[h], offsets[h + 1]) for h in self.acting]
        )  # their finger joints' places in ``finger_all``
        self.num_actions = sum(6 + len(self.fingers[h]) for h in self.acting)
        self.O = len(data.scene.objects)
        self._priors()
        self.t = np.zeros(self.num_envs, np.int64)
        self.t_start = np.zeros(self.num_envs, np.int64)
        self._init_rng = np.random.default_rng([seed, 7])
        self.res_pos = np.zeros((self.num_envs, self.H, 3))
        self.res_rot = np.zeros((self.num_envs, self.H, 3))
        self.res_jnt = np.zeros((self.num_envs, len(self.finger_all)))
        self.ok = np.ones(self.num_envs, bool)
        self.err_pos = np.zeros(self.num_envs)
        self.err_rot = np.zeros(self.num_envs)
        self.timers = {"sim": 0.0, "ik": 0.0, "reward": 0.0}
        self.bound_scale = 1.0
        """The termination bounds' current multiple (:meth:`set_progress`)."""
        self.state = self.env.reset()
        self.start_z = torch.tensor(self.state.object_poses[:, :, 2, 3], dtype=torch.float32)
        self.ref_start_z = torch.tensor(data.targets[0, :, 2, 3], dtype=torch.float32)  # (O,)
        self.num_obs = self._obs().shape[1]

    # ------------------------------------------------------------------ contact priors

    def _priors(self) -> None:
        """``P(t)``: human keypoint → nearest object vertex pairs within τ_j (§3.4), kept as
        dense ``(T, H, 9, O)`` masks and object-frame vertices."""
        d = self.data
        T, H = len(d.reference), d.human_keypoints.shape[1]
        kp = d.human_keypoints.reshape(T, H * 9, 3)
        kp = np.where(np.isfinite(kp), kp, 1e6)  # undetected: never within τ
        verts = [
            geom.dense_vertices(o.vertices, o.faces, self.cfg.prior_spacing)
            for o in d.scene.objects
        ]
        pairs = geom.contact_pairs(kp, verts, d.targets, np.tile(TAU, H))
        self.prior = np.zeros((T, H, 9, self.O), bool)
        self.prior_v = np.zeros((T, H, 9, self.O, 3))
        for f, j, o, v in zip(pairs.frame, pairs.keypoint, pairs.object, pairs.vertex, strict=True):
            self.prior[f, j // 9, j % 9, o] = True
            self.prior_v[f, j // 9, j % 9, o] = verts[o][v]
        self.surface = [
            torch.tensor(geom.sample_surface(o.vertices, o.faces, 256), dtype=torch.float32)
            for o in d.scene.objects
        ]

    # ------------------------------------------------------------------ the contract

    def reset(self) -> torch.Tensor:
        self._reset(np.arange(self.num_envs), from_start=True)
        return self._obs()

    def _reset(self, ids: np.ndarray, from_start: bool = False) -> None:
        if len(ids) == 0:
            return
        ref, share = self.data.reference, self.cfg.reference_init
        t0 = np.zeros(len(ids), np.int64)
        if share > 0 and not from_start:
            mid = self._init_rng.random(len(ids)) < share
            t0[mid] = self._init_rng.integers(0, len(ref) - 1, size=int(mid.sum()))
        first = t0 == 0
        if first.any():
            a = ids[first]
            self.state = self.env.reset(a, q=np.broadcast_to(ref.q[0], (len(a), ref.q.shape[1])))
            # The lift indicator compares with where the object came to rest at the start.
            self.start_z[a] = torch.tensor(self.state.object_poses[a, :, 2, 3], dtype=torch.float32)
        if not first.all():
            b, tb = ids[~first], t0[~first]
            self.state = self.env.reset(b, q=ref.q[tb], object_poses=self.data.targets[tb])
            self.start_z[b] = self.ref_start_z
        self.t[ids] = self.t_start[ids] = t0
        self.res_pos[ids] = self.res_rot[ids] = 0.0
        self.res_jnt[ids] = 0.0
        self.ok[ids] = True
        self.err_pos[ids] = self.err_rot[ids] = 0.0

    def joint_targets(self, actions: np.ndarray) -> np.ndarray:
        """PD targets ``(N, dof)`` for ``actions (N, num_actions)`` (accumulating them)."""
        c, ref = self.cfg, self.data.reference
        a = np.clip(actions, -1.0, 1.0)
        nxt = np.minimum(self.t + 1, len(ref) - 1)
        k = 0
        for h in self.acting:
            self.res_pos[:, h] += c.action_pos * a[:, k : k + 3]
            self.res_rot[:, h] += c.action_rot * a[:, k + 3 : k + 6]
            k += 6
        self.res_pos = np.clip(self.res_pos, -c.max_residual_pos, c.max_residual_pos)
        norm = np.linalg.norm(self.res_rot, axis=-1, keepdims=True)
        self.res_rot *= np.minimum(1.0, c.max_residual_rot / np.maximum(norm, 1e-12))
        fa = self._acting_fingers
        self.res_jnt[:, fa] = np.clip(
            self.res_jnt[:, fa] + c.action_joint * a[:, k:],
            -c.max_residual_joint,
            c.max_residual_joint,
        )
        W = ref.wrist_poses[nxt].copy()  # (N, H, 4, 4)
        W[..., :3, 3] += self.res_pos
        W[..., :3, :3] = rotations.exp(self.res_rot) @ W[..., :3, :3]
        W = self.base_inv @ W
        q = self.state.q
        t0 = time.perf_counter()
        sol = self.robot.ik(W, q, max_iterations=c.ik_iterations, restarts=0)
        self.timers["ik"] += time.perf_counter() - t0
        targets = sol.q
        fj = self.finger_all
        targets[:, fj] = np.clip(ref.q[nxt][:, fj] + self.res_jnt, self.lo[fj], self.hi[fj])
        return targets

    def step(self, actions: torch.Tensor):
        a = actions.detach().cpu().numpy().astype(np.float64)
        if a.shape != (self.num_envs, self.num_actions) or not np.isfinite(a).all():
            raise InvalidInputError(f"actions: finite ({self.num_envs}, {self.num_actions}) needed")
        targets = self.joint_targets(a)
        t0 = time.perf_counter()
        self.state = self.env.step(targets)
        t1 = time.perf_counter()
        self.last_targets = targets  # what this step applied (for recording)
        self.t += 1
        rew, terms, pos_err, rot_err = self._reward()
        self.timers["sim"] += t1 - t0
        self.timers["reward"] += time.perf_counter() - t1
        self.err_pos += pos_err
        self.err_rot += rot_err
        self.ok &= (pos_err < SUCCESS_POS) & (rot_err < SUCCESS_ROT)
        done = (
            (self.t >= self.max_episode_length)
            | (pos_err > self.cfg.terminate_distance * self.bound_scale)
            | (rot_err > self.cfg.terminate_rotation * self.bound_scale)
        )
        info = {f"reward/{k}": torch.tensor(v, dtype=torch.float32) for k, v in terms.items()}
        ids = np.flatnonzero(done)
        if len(ids):
            steps = self.t[ids] - self.t_start[ids]
            info["episode_success"] = torch.tensor(
                self.ok[ids] & (self.t[ids] >= self.max_episode_length)
            )
            info["episode_pos_error"] = torch.tensor(self.err_pos[ids] / steps)
            info["episode_rot_error"] = torch.tensor(self.err_rot[ids] / steps)
            info["episode_length"] = torch.tensor(steps)
            info["episode_from_start"] = torch.tensor(self.t_start[ids] == 0)
            self._reset(ids)
        return self._obs(), torch.tensor(rew, dtype=torch.float32), torch.tensor(done), info

    _STATE = ("t", "t_start", "res_pos", "res_rot", "res_jnt", "ok", "err_pos", "err_rot")

    def state_dict(self) -> dict:
        """Everything a task of the same data, size, seed and config needs to continue
        exactly from here (:meth:`load_state_dict`): the simulator's worlds
        (:meth:`dexman.sim.VecEnv.state_dict`), the episodes' frames, residuals and errors,
        the start heights and the reset generator's state."""
        return {
            "env": self.env.state_dict(),
            "arrays": {k: getattr(self, k).copy() for k in self._STATE},
            "start_z": self.start_z.clone(),
            "init_rng": self._init_rng.bit_generator.state,
            "bound_scale": self.bound_scale,
        }

    def load_state_dict(self, state: dict) -> torch.Tensor:
        """Continues from a :meth:`state_dict`; returns the observation ``(N, num_obs)``."""
        self.state = self.env.load_state_dict(state["env"])
        for k in self._STATE:
            setattr(self, k, np.array(state["arrays"][k]))
        self.start_z = state["start_z"].clone()
        self._init_rng.bit_generator.state = state["init_rng"]
        self.bound_scale = float(state["bound_scale"])
        return self._obs()

    def set_progress(self, done: float) -> None:
        """Tells the task the share ``done`` in ``[0, 1]`` of the training's updates behind
        it, which sets the termination bounds of :attr:`TaskConfig.curriculum`. Evaluation
        never calls it: its bounds are the configured ones."""
        c = self.cfg
        if c.curriculum <= 0:
            return
        f = min(max(float(done) / c.curriculum, 0.0), 1.0)
        self.bound_scale = c.curriculum_scale + (1.0 - c.curriculum_scale) * f

    # ------------------------------------------------------------------ observations, rewards

    def _obs(self) -> torch.Tensor:
        s, ref, d, c = self.state, self.data.reference, self.data, self.cfg
        nxt = np.minimum(self.t + 1, len(ref) - 1)
        tt = lambda x: torch.tensor(x, dtype=torch.float32)  # noqa: E731
        wr, wref = tt(s.wrist_poses), tt(ref.wrist_poses[nxt])
        ob, tgt = tt(s.object_poses), tt(d.targets[nxt])
        parts = [
            tt(s.q),
            tt(s.qd) * 0.1,
            tt(ref.q[nxt][:, self.finger_all]),
            wr[..., :3, 3].flatten(1),
            _six_d(wr[..., :3, :3]).flatten(1),
            wref[..., :3, 3].flatten(1),
            _six_d(wref[..., :3, :3]).flatten(1),
            ob[..., :3, 3].flatten(1),
            _six_d(ob[..., :3, :3]).flatten(1),
            tgt[..., :3, 3].flatten(1),
            _six_d(tgt[..., :3, :3]).flatten(1),
            *self._ahead(nxt, tt),
            # The reference's phase, not the episode's: evaluation runs without the training
            # hold, and a policy must see the same phase at the same frame in both.
            tt(self.t / (len(ref) - 1))[:, None],
            # The accumulated residuals are part of the state: without them the policy cannot
            # tell how far it has moved off the reference, nor undo it (e.g. at a release).
            tt(self.res_pos).flatten(1) / c.max_residual_pos,
            tt(self.res_rot).flatten(1) / c.max_residual_rot,
            tt(self.res_jnt) / c.max_residual_joint,
        ]
        return torch.cat(parts, dim=1)

    def _ahead(self, nxt: np.ndarray, tt) -> list[torch.Tensor]:
        """The reference's finger joints, wrists and object targets ``lookahead`` steps after
        ``nxt``."""
        if self.cfg.lookahead == 0:
            return []
        ref, d = self.data.reference, self.data
        k = np.minimum(nxt + self.cfg.lookahead, len(ref) - 1)
        w, o = tt(ref.wrist_poses[k]), tt(d.targets[k])
        return [tt(ref.q[k][:, self.finger_all]),
                w[..., :3, 3].flatten(1), _six_d(w[..., :3, :3]).flatten(1),
                o[..., :3, 3].flatten(1), _six_d(o[..., :3, :3]).flatten(1)]  # fmt: skip

    def _reward(self):
        s, ref, d, c = self.state, self.data.reference, self.data, self.cfg.rewards
        t = np.minimum(self.t, len(ref) - 1)
        tt = lambda x: torch.tensor(x, dtype=torch.float32)  # noqa: E731
        ob = tt(s.object_poses)
        tgt = tt(d.targets[t])
        pos_err = (ob[..., :3, 3] - tgt[..., :3, 3]).norm(dim=-1)  # (N, O)
        rot_err = R.rotation_error(ob[..., :3, :3], tgt[..., :3, :3])
        lift = R.lift_indicator(ob[..., :3, 3], self.start_z, tgt[..., :3, 3], self.ref_start_z, c)
        lift_factor_c = c.w_c1 + c.w_c2 * lift
        nrm = tt(s.keypoint_normals)
        kp = c.contact_points(tt(s.keypoints), nrm)
        w = c.keypoint_weights()
        terms: dict[str, np.ndarray] = {}
        if c.contact == "dexman":
            v = tt(self.prior_v[t])  # (N, H, K, O, 3) object frame
            v = torch.einsum("noij,nhkoj->nhkoi", ob[..., :3, :3], v) + ob[:, None, None, :, :3, 3]
            att = R.contact_attraction(kp, nrm, v, tt(self.prior[t]), w, c.gamma, c.lambda_c)
            terms["contact"] = (att * lift_factor_c).mean(-1)
        elif c.contact == "maniptrans":
            surf = torch.stack(
                [
                    torch.einsum("nij,sj->nsi", ob[:, o, :3, :3], self.surface[o])
                    + ob[:, o, None, :3, 3]
                    for o in range(self.O)
                ],
                dim=1,
            )
            terms["contact"] = (R.nearest_surface(kp, surf, w, c.lambda_c) * lift_factor_c).mean(-1)
        elif c.contact == "dexmachina":
            v = tt(self.prior_v[t])
            v = (
                torch.einsum("noij,nhkoj->nhkoi", tgt[..., :3, :3], v)
                + tgt[:, None, None, :, :3, 3]
            )
            att = R.contact_attraction(kp, nrm, v, tt(self.prior[t]), w, 0.0, c.lambda_c)
            terms["contact"] = (att * lift_factor_c).mean(-1)
        if c.task:
            fo = R.scaled("object", R.object_terms(pos_err, rot_err, c), c)
            fo = fo * (c.w_o1 + c.w_o2 * lift)
            terms["object"] = fo.mean(-1)
        if c.imitation:
            wr, wref = tt(s.wrist_poses), tt(ref.wrist_poses[t])
            wp = (wr[..., :3, 3] - wref[..., :3, 3]).norm(dim=-1)
            wrot = R.rotation_error(wr[..., :3, :3], wref[..., :3, :3])
            jerr = (tt(s.q[:, self.finger_all]) - tt(ref.q[t][:, self.finger_all])).abs()
            terms["imitation"] = R.scaled("imitation", R.imitation_terms(wp, wrot, jerr, c), c)
        total = sum(terms.values()) if terms else torch.zeros(self.num_envs)
        out = {k: v.numpy() for k, v in terms.items()}
        return total.numpy(), out, pos_err.max(-1).values.numpy(), rot_err.max(-1).values.numpy()
