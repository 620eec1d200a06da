"""Residual RL: reward terms against hand-computed values, the tracking task's contract, PPO on
a toy problem, and training runs (checkpoint, resume, evaluate, the command line)."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
import torch

from dexman import cli, geom, perception
from dexman.errors import InvalidInputError
from dexman.rl import rewards as R
from dexman.rl import runs
from dexman.rl.budget import BudgetConfig, Schedule
from dexman.rl.ppo import PPO, PPOConfig
from dexman.rl.runs import TrainConfig, evaluate, train
from dexman.rl.task import TaskConfig, TrackingTask
from dexman.sources import MocapDemo, synthetic
from dexman.stages.train import task_data

TINY_PPO = PPOConfig(hidden=(32, 32), horizon=8, minibatch=32, epochs=2)
FIXED = BudgetConfig(eval_every=0)  # exactly ``updates``


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """Task data of a short synthetic one-hand lift, from its ground truth (no perception)."""
    root = tmp_path_factory.mktemp("rl")
    p = synthetic.generate(synthetic.SynthSpec(frames=24, image_size=(60, 80)), root / "d")
    t = np.load(p / "truth.npz")
    demo = MocapDemo(p, "d", t["hands_sim"], t["vertices"], t["faces"], t["T_sim_obj"], 30.0,
                     0.75)  # fmt: skip
    return task_data(perception.perceive(demo), place_object=False)


# ------------------------------------------------------------------------------ rewards


def test_contact_attraction_matches_eq_1_by_hand():
    kp = torch.zeros(1, 1, 9, 3)
    nrm = torch.zeros(1, 1, 9, 3)
    nrm[..., 2] = 1.0
    v = torch.zeros(1, 1, 9, 1, 3)
    v[0, 0, 0, 0] = torch.tensor([0.0, 0.0, 0.02])  # tip 0: 2 cm straight along its normal
    v[0, 0, 5, 0] = torch.tensor([0.03, 0.0, 0.0])  # palm 5: 3 cm sideways
    prior = torch.zeros(1, 1, 9, 1, dtype=torch.bool)
    prior[0, 0, [0, 5], 0] = True
    cfg = R.RewardConfig()
    got = R.contact_attraction(kp, nrm, v, prior, cfg.keypoint_weights(), 1.0, 400.0)
    want = 0.5 * 2 * math.exp(-400 * 0.02**2) + 2.0 * 1 * math.exp(-400 * 0.03**2)
    assert float(got) == pytest.approx(want, rel=1e-6)
    prior[0, 0, 5, 0] = False
    got = R.contact_attraction(kp, nrm, v, prior, cfg.keypoint_weights(), 1.0, 400.0)
    assert float(got) == pytest.approx(0.5 * 2 * math.exp(-400 * 0.02**2), rel=1e-6)


@pytest.mark.parametrize("keypoint", [0, 5])  # a fingertip, a palm keypoint
def test_contact_points_inside_the_hand_make_touching_the_vertex_pay_most(keypoint):
    """A keypoint site on the skin, its normal facing a vertex on a face. Measured at the site
    (the default), the Eq. 1 term pays more for a hand hovering 0.5-2 cm off than for the skin
    on the vertex (or 2.5 mm beside it, half the prior's vertex spacing); measured at the
    finger's centreline or the MCP joint's depth, it is the other way."""
    nrm = torch.zeros(1, 1, 9, 3)
    nrm[..., 2] = 1.0
    v = torch.zeros(1, 1, 9, 1, 3)  # the face is z = 0, its vertex at the origin
    prior = torch.zeros(1, 1, 9, 1, dtype=torch.bool)
    prior[0, 0, keypoint, 0] = True

    def paid(cfg, side, gap):
        kp = torch.zeros(1, 1, 9, 3)
        kp[..., 0], kp[..., 2] = side, -gap  # the site, `gap` m in front of the face
        p = cfg.contact_points(kp, nrm)
        return float(R.contact_attraction(p, nrm, v, prior, cfg.keypoint_weights(), 1.0, 400.0))

    inside = R.RewardConfig(depth_tip=0.0065, depth_palm=0.011)
    for cfg, touching_wins in ((R.RewardConfig(), False), (inside, True)):
        for side in (0.0, 0.0025):
            touch = paid(cfg, side, 0.0)
            hover = max(paid(cfg, side, g) for g in (0.005, 0.01, 0.015, 0.02))
            assert (touch > hover) == touching_wins, (cfg, side, touch, hover)


def test_object_following_imitation_and_errors_by_hand():
    cfg = R.RewardConfig()
    parts = R.object_terms(torch.tensor([[0.01]]), torch.tensor([[0.1]]), cfg)
    assert float(parts["position"]) == pytest.approx(math.exp(-0.8), rel=1e-6)  # unscaled
    got = R.scaled("object", parts, cfg)
    assert float(got) == pytest.approx(5 * math.exp(-0.8) + math.exp(-0.3), rel=1e-6)
    errs = torch.tensor([[0.1, 0.1]]), torch.tensor([[0.05, 0.05]]), torch.tensor([[0.0, 0.1]])
    got = R.scaled("imitation", R.imitation_terms(*errs, cfg), cfg)
    wrists = 0.5 * math.exp(-0.2) + 0.5 * math.exp(-1.0)
    assert float(got) == pytest.approx(wrists + 0.5 * (1 + math.exp(-2.0)), rel=1e-6)  # Eq. 3
    mean = R.RewardConfig(finger_term="mean")
    got = R.scaled("imitation", R.imitation_terms(*errs, mean), mean)
    assert float(got) == pytest.approx(wrists + 0.5 * (1 + math.exp(-2.0)) / 2, rel=1e-6)
    assert set(cfg.scales) == {"object.position", "object.rotation", "imitation.wrist_position",
                               "imitation.wrist_rotation", "imitation.fingers"}  # fmt: skip
    with pytest.raises(InvalidInputError, match="finger_term"):
        R.RewardConfig(finger_term="max")
    a = 0.3
    Rz = torch.tensor([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
    assert float(R.rotation_error(Rz, torch.eye(3))) == pytest.approx(a, abs=1e-4)
    surf = torch.tensor([[[[0.0, 0.0, 0.01], [1.0, 1.0, 1.0]]]])
    kp = torch.zeros(1, 1, 9, 3)
    got = R.nearest_surface(kp, surf, cfg.keypoint_weights(), 400.0)
    assert float(got) == pytest.approx((0.5 * 5 + 2.0 * 4) * math.exp(-400 * 1e-4), rel=1e-5)
    lift = R.lifted(torch.tensor([[[0, 0, 0.80]]]), torch.tensor([[0.78]]), 0.01)
    assert float(lift) == 1.0
    # Held 2 cm up where the reference has set the object down: no lift bonus, unless the
    # paper's indicator is read literally.
    up, z0 = torch.tensor([[[0, 0, 0.80]]]), torch.tensor([[0.78]])
    down, raised = torch.tensor([[[0, 0, 0.78]]]), torch.tensor([[[0, 0, 0.85]]])
    literal = R.RewardConfig(lifted_with_reference=False)
    assert float(R.lift_indicator(up, z0, down, torch.tensor([0.78]), cfg)) == 0.0
    assert float(R.lift_indicator(up, z0, down, torch.tensor([0.78]), literal)) == 1.0
    assert float(R.lift_indicator(up, z0, raised, torch.tensor([0.78]), cfg)) == 1.0


@pytest.mark.parametrize(
    "bad",
    [{"contact": "magic"}, {"lambda_c": -1.0}, {"w_o2": float("nan")},
     {"lifted_with_reference": "yes"}],
)  # fmt: skip
def test_bad_reward_configs_are_refused(bad):
    with pytest.raises(InvalidInputError):
        R.RewardConfig(**bad)


# ------------------------------------------------------------------------------ the task


@pytest.mark.parametrize("contact", ["dexman", "none", "maniptrans", "dexmachina"])
def test_the_task_honours_its_contract(data, contact):
    cfg = TaskConfig(rewards=R.RewardConfig(contact=contact))
    task = TrackingTask(data, num_envs=3, config=cfg)
    obs = task.reset()
    assert obs.shape == (3, task.num_obs) and obs.dtype == torch.float32
    # The reference's 23 steps, then the hold at its last frame.
    # The right hand's (the demo shows no left hand; it follows its retargeted motion).
    assert task.num_actions == 6 + 22 and task.max_episode_length == 23 + cfg.hold_steps
    total = 0
    for _ in range(task.max_episode_length):
        obs, rew, done, info = task.step(torch.zeros(3, task.num_actions))
        assert torch.isfinite(obs).all() and torch.isfinite(rew).all()
        assert ("reward/contact" in info) == (contact != "none")
        total += int(done.sum())
        if "episode_success" in info:
            assert info["episode_length"].max() <= task.max_episode_length
    assert total >= 3  # every episode ended once
    with pytest.raises(InvalidInputError):
        task.step(torch.zeros(2, task.num_actions))


def test_the_hold_keeps_the_last_targets(data):
    task = TrackingTask(data, num_envs=1, config=TaskConfig(hold_steps=4))
    assert TrackingTask(data, num_envs=1, config=TaskConfig(hold_steps=0)).max_episode_length == 23
    task.reset()
    task.t[:] = task.max_episode_length - 1  # inside the hold
    last = data.targets[-1, 0, :3, 3]
    obs = task._obs().numpy()[0]
    assert any(np.allclose(obs[i : i + 3], last, atol=1e-6) for i in range(len(obs) - 2))
    with pytest.raises(InvalidInputError):
        TaskConfig(hold_steps=-1)


def test_resets_to_reference_states_start_where_the_reference_is(data):
    cfg = TaskConfig(reference_init=1.0, object_pos_noise=0.0, object_yaw_noise=0.0)
    task = TrackingTask(data, num_envs=8, seed=3, config=cfg)
    task.reset()
    assert (task.t == 0).all()  # reset() always starts at frame 0
    ref, T = data.reference, len(data.reference)
    # End every episode at once: each restarts at a random frame of the reference.
    task.t[:] = task.max_episode_length - 1
    _, _, done, info = task.step(torch.zeros(8, task.num_actions))
    assert done.all() and info["episode_from_start"].all()
    t0 = task.t.copy()
    assert (t0 == task.t_start).all() and (t0 >= 0).all() and (t0 <= T - 2).all()
    assert len(set(t0.tolist())) > 1
    s = task.state
    np.testing.assert_allclose(s.q, ref.q[t0], atol=1e-9)
    np.testing.assert_allclose(s.object_poses, data.targets[t0], atol=1e-9)
    assert (np.abs(s.qd) < 1e-9).all() and (task.res_jnt == 0).all()
    # Those episodes report their own length and that they did not start at frame 0.
    steps = 0
    while True:
        _, _, done, info = task.step(torch.zeros(8, task.num_actions))
        steps += 1
        if "episode_from_start" in info:
            k = int(np.flatnonzero(done.numpy())[0])
            assert bool(info["episode_from_start"][0]) == (t0[k] == 0)
            assert int(info["episode_length"][0]) == steps
            break
    with pytest.raises(InvalidInputError, match="reference_init"):
        TaskConfig(reference_init=1.5)


def test_lookahead_adds_the_reference_that_many_steps_ahead(data):
    base = TrackingTask(data, num_envs=2, config=TaskConfig(lookahead=0))
    ahead = TrackingTask(data, num_envs=2, config=TaskConfig(lookahead=5))
    hands, objects = len(data.reference.wrist_poses[0]), data.targets.shape[1]
    fingers = len(ahead.finger_all)
    assert ahead.num_obs == base.num_obs + fingers + 9 * (hands + objects)
    ahead.reset()
    T = len(data.reference)
    for t, k in ((0, 6), (T - 4, T - 1)):  # next frame + 5, clipped to the last frame
        ahead.t[:] = t
        obs = ahead._obs().numpy()[0]
        want = data.targets[k, 0, :3, 3]
        assert any(np.allclose(obs[i : i + 3], want, atol=1e-6) for i in range(len(obs) - 2))
    with pytest.raises(InvalidInputError, match="lookahead"):
        TaskConfig(lookahead=-1)


def test_the_termination_curriculum_tightens_the_bounds_with_progress(data):
    cfg = TaskConfig(curriculum=0.5, curriculum_scale=3.0, object_pos_noise=0.0,
                     object_yaw_noise=0.0)  # fmt: skip
    task = TrackingTask(data, num_envs=1, config=cfg)
    scales = []
    for done in (0.0, 0.25, 0.5, 0.9):
        task.set_progress(done)
        scales.append(task.bound_scale)
    assert scales == pytest.approx([3.0, 2.0, 1.0, 1.0])
    # The bounds apply: an object 6 cm off its target ends the episode at the end only.
    for done_share, ends in ((0.0, False), (1.0, True)):
        task.reset()
        task.set_progress(done_share)
        off = (_shift(0.06) @ data.targets[1])[None]  # 6 cm off the next frame's target
        task.env.reset([0], q=data.reference.q[:1], object_poses=off)
        _, _, done, _ = task.step(torch.zeros(1, task.num_actions))
        assert bool(done[0]) == ends
    assert TrackingTask(data, num_envs=1).bound_scale == 1.0  # no curriculum: as configured
    for bad in ({"curriculum": 1.5}, {"curriculum_scale": 0.5}):
        with pytest.raises(InvalidInputError, match=next(iter(bad))):
            TaskConfig(**bad)


def _shift(dx):
    T = np.eye(4)
    T[0, 3] = dx
    return T


def test_the_observation_does_not_depend_on_the_hold(data):
    """Evaluation runs without the training hold: a policy must see the same observation at
    the same frame (a phase over the episode ran 33/23 as fast in evaluation)."""
    obs = []
    for hold in (0, 10):
        task = TrackingTask(data, num_envs=1, config=TaskConfig(hold_steps=hold))
        task.reset()
        task.t[:] = 12
        obs.append(task._obs())
    assert torch.equal(obs[0], obs[1])


def test_the_contact_prior_pairs_fingertips_with_the_surface_not_the_corners(data):
    """The generator's box is 8 corners: without subdividing, a fingertip on a face's middle
    is farther than τ from every vertex and gets no pair."""
    assert len(data.scene.objects[0].vertices) == 8
    task = TrackingTask(data, num_envs=1)
    f, j = np.nonzero(task.prior[:, :, :5, 0].any(1))  # frames and fingertips with a pair
    assert len(f) > 0
    h = np.nonzero(task.prior[f, :, j, 0])[1]
    human = data.human_keypoints[f, h, j]
    target = np.einsum("nij,nj->ni", data.targets[f, 0, :3, :3], task.prior_v[f, h, j, 0])
    target += data.targets[f, 0, :3, 3]
    gap = np.linalg.norm(human - target, axis=-1)
    exact = geom.closest_points_on_mesh(
        np.einsum("nji,nj->ni", data.targets[f, 0, :3, :3], human - data.targets[f, 0, :3, 3]),
        data.scene.objects[0].vertices,
        data.scene.objects[0].faces,
    ).distance
    # Each pair's vertex is within the spacing of the nearest surface point.
    assert np.all(gap <= exact + 0.005) and np.all(gap <= 0.03)
    coarse = TrackingTask(data, num_envs=1, config=TaskConfig(prior_spacing=1.0))
    assert coarse.prior[:, :, :5].sum() < task.prior[:, :, :5].sum()
    with pytest.raises(InvalidInputError):
        TaskConfig(prior_spacing=0.0)


def test_zero_actions_follow_the_reference(data):
    task = TrackingTask(data, num_envs=2)
    task.reset()
    q = task.joint_targets(np.zeros((2, task.num_actions)))
    ref = data.reference.q[1]
    np.testing.assert_allclose(q[:, task.finger_all], np.broadcast_to(ref[task.finger_all],
                               (2, len(task.finger_all))), atol=1e-9)  # fmt: skip
    arm = task.robot.arm_joints("right")
    assert np.abs(q[:, arm] - ref[arm]).max() < 0.05
    # Actions accumulate: the same push twice moves the wrist target twice as far.
    a = np.zeros((2, task.num_actions))
    a[:, 0] = 1.0  # right hand Δx (the only acting hand)
    task.joint_targets(a)
    task.joint_targets(a)
    assert task.res_pos[0, 1, 0] == pytest.approx(2 * task.cfg.action_pos)


def test_a_hand_the_demo_never_shows_can_be_kept_still(data):
    seen = data.reference.detected.any(axis=0)
    assert seen.tolist() == [False, True]  # the fixture's lift: the right hand only
    task = TrackingTask(data, num_envs=2, config=TaskConfig(unseen_hands="still"))
    right = task.robot.finger_joints("right")
    assert task.acting == [1] and task.num_actions == 6 + len(right)
    task.reset()
    a = np.ones((2, task.num_actions))
    for _ in range(3):
        q = task.joint_targets(a)
    # The left hand keeps its retargeted motion; the right one moves with the actions.
    assert (task.res_pos[:, 0] == 0).all() and (task.res_rot[:, 0] == 0).all()
    assert task.res_pos[0, 1] == pytest.approx([3 * task.cfg.action_pos] * 3)
    left = task.robot.finger_joints("left")
    np.testing.assert_allclose(
        q[:, left], np.broadcast_to(data.reference.q[1][left], q[:, left].shape)
    )
    assert (q[:, right] != data.reference.q[1][right]).any()
    every = TrackingTask(data, num_envs=1, config=TaskConfig(unseen_hands="act"))
    assert every.acting == [0, 1] and every.num_actions == 2 * 6 + 44
    with pytest.raises(InvalidInputError, match="unseen_hands"):
        TaskConfig(unseen_hands="none")


# ------------------------------------------------------------------------------ PPO


class _Toy:
    """Reward −|a − 0.5|² for a constant observation: PPO should move its mean to 0.5."""

    num_envs, num_obs, num_actions, max_episode_length = 64, 3, 2, 10

    def __init__(self):
        self.t = torch.zeros(64)

    def reset(self):
        return torch.ones(64, 3)

    def step(self, a):
        self.t += 1
        done = self.t >= 10
        self.t[done] = 0
        r = -((a.clamp(-1, 1) - 0.5) ** 2).sum(-1)
        return torch.ones(64, 3), r, done, {"reward/toy": r}


def test_ppo_learns_a_toy_problem():
    ppo = PPO(_Toy(), PPOConfig(hidden=(32, 32), horizon=16, minibatch=256, lr=3e-3,
                                warmup_updates=0), seed=0)  # fmt: skip
    for _ in range(40):
        batch, _, _ = ppo.rollout()
        ppo.update(batch)
    mu = ppo.model.act(torch.ones(1, 3), deterministic=True)
    np.testing.assert_allclose(mu.numpy(), [[0.5, 0.5]], atol=0.1)


# ------------------------------------------------------------------------------ runs


def test_a_run_checkpoints_resumes_and_evaluates(data, tmp_path):
    cfg = TrainConfig(num_envs=4, updates=2, ppo=TINY_PPO, checkpoint_every=1, budget=FIXED)
    run = tmp_path / "run"
    train(data, run, cfg, resume=False, log=lambda m: None)
    lines = (run / "log.jsonl").read_text().splitlines()
    assert len(lines) == 2 and (run / "checkpoint.pt").exists() and (run / "curve.png").exists()
    row = json.loads(lines[-1])
    keys = ["reward/total", "reward/contact", "reward/object", "reward/imitation"]
    keys += ["env_steps_per_s", "loss/policy", "time/sim", "time/ik", "time/policy"]
    for key in keys:
        assert key in row, key
    train(None, run, TrainConfig(updates=3), log=lambda m: None)
    assert len((run / "log.jsonl").read_text().splitlines()) == 3
    res = evaluate(run, rollouts=3)
    assert set(res) >= {"success_rate", "E_r", "E_t", "baseline_success_rate"}
    assert res["updates"] == 3 and 0 <= res["success_rate"] <= 1
    # The policy's mean by default, the sampled actions beside it; and the other way round.
    assert res["mode"] == "deterministic" and 0 <= res["stochastic_success_rate"] <= 1
    again = evaluate(run, rollouts=3)
    assert again == res  # deterministic for a seed
    sto = evaluate(run, rollouts=3, stochastic=True)
    assert sto["mode"] == "stochastic" and sto["success_rate"] == res["stochastic_success_rate"]
    assert sto["deterministic_success_rate"] == res["success_rate"]
    with pytest.raises(InvalidInputError):
        train(None, tmp_path / "empty", None)
    # A run saved before the lookahead and unseen_hands settings ran without them, and is
    # evaluated so (its policy's input and output sizes are those of lookahead 0, every hand).
    saved = json.loads((run / "config.json").read_text())
    assert saved["task"]["lookahead"] == 10 and saved["task"]["unseen_hands"] == "still"
    old = dict(saved, task={k: v for k, v in saved["task"].items()
                            if k not in ("lookahead", "unseen_hands")})  # fmt: skip
    assert runs._saved_config_from(old).task.lookahead == 0
    assert runs._saved_config_from(old).task.unseen_hands == "act"
    # A run trained on an older observation layout is refused, not run on the wrong inputs.
    del saved["observation_layout"]
    (run / "config.json").write_text(json.dumps(saved))
    for again in (lambda: evaluate(run, rollouts=1), lambda: train(None, run, TrainConfig())):
        with pytest.raises(InvalidInputError, match="observation layout 1"):
            again()


def _schedule(updates=300, **budget):
    return Schedule(BudgetConfig(**budget), updates)


def _seen(s, update, success, tracked=0.5):
    s.record({"update": update, "success_rate": success, "tracked": tracked})


def test_the_budget_stops_a_learnt_run_gives_up_a_flat_one_and_extends_an_improving_one():
    s = _schedule()
    _seen(s, 0, 0.25)
    _seen(s, 10, 1.0)
    assert s.decide(10, True) is None  # one evaluation at the bar is not yet two in a row
    assert s.decide(15, False) is None  # between evaluations nothing is decided
    _seen(s, 20, 0.9375)  # 15 of 16: the streak starts again
    _seen(s, 30, 1.0)
    assert s.decide(30, True) is None
    _seen(s, 40, 1.0)
    assert s.decide(40, True) == "learnt"
    # A demo that never succeeds and is tracked no further is given up ...
    s = _schedule(patience=100)
    _seen(s, 0, 0.0)
    for u in range(10, 100, 10):
        _seen(s, u, 0.0, tracked=0.51)  # within min_delta of the start: no progress
        assert s.decide(u, True) is None
    _seen(s, 100, 0.0)
    assert s.decide(100, True) == "not progressing" and s.best["update"] == 0
    # ... one tracked further a little at a time is not (the long two-hand carry's
    # evaluations: success 0, the tracked share creeping from 0.04 to 0.32) ...
    s = _schedule(patience=100)
    for u, tracked in ((0, 0.04), (10, 0.11), (20, 0.27), (30, 0.28), (40, 0.28), (50, 0.287),
                       (60, 0.30), (70, 0.30), (80, 0.29), (90, 0.30), (100, 0.31), (110, 0.31),
                       (120, 0.318)):  # fmt: skip
        _seen(s, u, 0.0, tracked)
        assert s.decide(u, True) is None
    assert s.progressed() == 60
    _seen(s, 160, 0.0, 0.31)
    assert s.decide(160, True) == "not progressing"
    # ... nor one that succeeds at times, however it swings (the long lift's: 0.69 at 50,
    # then 0-0.56 for 100 updates).
    s = _schedule(patience=100)
    for u, success in ((0, 0.375), (40, 0.125), (50, 0.6875), (60, 0.06), (100, 0.0),
                       (120, 0.5625), (150, 0.375)):  # fmt: skip
        _seen(s, u, success, 0.9)
    assert s.progressed() == 50 and s.decide(150, True) is None
    # At the default budget: a best found 20 updates ago goes on, up to half the budget more.
    s = _schedule(updates=300)
    _seen(s, 0, 0.0)
    _seen(s, 280, 0.5)
    _seen(s, 300, 0.5)
    assert s.decide(300, True) is None and s.cap == 450
    _seen(s, 330, 0.5)
    assert s.decide(330, True) is None
    _seen(s, 340, 0.5)
    assert s.decide(340, True) == "budget"  # 60 updates since the best
    s = _schedule(updates=300, patience=1000)
    _seen(s, 0, 0.5)  # the start is the best: nothing improves, the budget ends
    assert s.decide(300, True) == "budget"
    s = _schedule(updates=300, patience=1000)
    for u in range(0, 460, 10):
        _seen(s, u, u / 1000)
    assert s.decide(440, True) is None and s.decide(450, True) == "budget"  # the cap
    assert _schedule(eval_every=0).decide(300, False) == "budget"
    assert _schedule(eval_every=0).cap == 300


BAD_BUDGETS = [{"eval_every": -1}, {"eval_rollouts": 0}, {"learnt": 1.5}, {"keep": "worst"},
               {"extend": 2.0}, {"patience": 1.5}]  # fmt: skip


@pytest.mark.parametrize("bad", BAD_BUDGETS)
def test_bad_budgets_are_refused(bad):
    with pytest.raises(InvalidInputError, match="budget." + next(iter(bad))):
        BudgetConfig(**bad)


def test_evaluations_change_no_update_and_the_best_policy_is_the_one_evaluated(data, tmp_path):
    fixed = TrainConfig(num_envs=4, updates=6, ppo=TINY_PPO, budget=FIXED)
    train(data, tmp_path / "fixed", fixed, resume=False, log=lambda m: None)
    budget = BudgetConfig(eval_every=2, eval_rollouts=2, learnt=1.0, patience=4)
    cfg = TrainConfig(num_envs=4, updates=6, ppo=TINY_PPO, budget=budget)
    train(data, tmp_path / "eval", cfg, resume=False, log=lambda m: None)

    def rows(run):
        lines = (tmp_path / run / "log.jsonl").read_text().splitlines()
        drop = ("time/", "eval/", "env_steps_per_s")
        return [{k: v for k, v in json.loads(x).items() if not k.startswith(drop)} for x in lines]

    a, b = rows("fixed"), rows("eval")
    assert len(a) == 6 and 2 <= len(b) <= 6
    assert a[: len(b)] == b  # the same updates, bit for bit, as far as the budget ran
    summary = json.loads((tmp_path / "eval" / "budget.json").read_text())
    assert summary["stop"] in ("learnt", "not progressing", "budget")
    assert [e["update"] for e in summary["evaluations"]] == list(
        range(0, 2 * len(summary["evaluations"]), 2)
    )
    second = json.loads((tmp_path / "eval" / "log.jsonl").read_text().splitlines()[1])
    assert second["eval/tracked"] > 0  # evaluated after update 2
    res = evaluate(tmp_path / "eval", rollouts=2)
    assert res["training"]["stop"] == summary["stop"]
    assert res["training"]["policy_update"] == summary["best"]["update"]
    assert res["training"]["updates"] == len(b)
    # A stopped run is not trained on when resumed, unless by a larger budget after "budget".
    train(None, tmp_path / "eval", log=lambda m: None)
    assert rows("eval") == b
    # The kept policy is the best evaluation's: evaluating on the budget's own starts gives
    # its success again.
    data2, tc, _, ppo, _ = runs._policy_task(tmp_path / "eval", 2, 0, 0.005, 0.05)
    again = runs._episodes(TrackingTask(data2, 2, cfg.seed + 2000, tc), ppo.model, True)
    assert again["success_rate"] == summary["best"]["success_rate"]
    assert again["tracked"] == pytest.approx(summary["best"]["tracked"])


def test_the_command_line_trains_and_evaluates(data, tmp_path, capsys):
    src = tmp_path / "d"
    synthetic.generate(synthetic.SynthSpec(frames=24, image_size=(90, 120)), src)
    cfg = tmp_path / "cfg.json"
    cfg.write_text(json.dumps(TrainConfig(num_envs=4, updates=1, ppo=TINY_PPO).to_dict()))
    run = tmp_path / "run"
    assert cli.main(["train", str(src), "--out", str(run), "--config", str(cfg)]) == 0
    assert cli.main(["evaluate", str(run), "--rollouts", "2", "--json"]) == 0
    out = capsys.readouterr().out
    assert '"success_rate"' in out and "baseline_success_rate" in out
    assert cli.main(["evaluate", str(tmp_path / "nothing")]) == 2


class _Killed(Exception):
    """Stands for a kill: the run's process state is lost, only its files remain."""


def _artifacts(run):
    """What a run leaves, less the wall-clock figures (which differ between any two runs)."""
    clock = ("time/", "env_steps_per_s", "eval/seconds")
    log = [{k: v for k, v in json.loads(x).items() if not k.startswith(clock)}
           for x in (run / "log.jsonl").read_text().splitlines()]  # fmt: skip
    state = torch.load(run / "checkpoint.pt", weights_only=False)
    return log, state, json.loads((run / "budget.json").read_text())


def _same_tensors(a, b, where=""):
    if isinstance(a, torch.Tensor):
        assert torch.equal(a, b), where
    elif isinstance(a, np.ndarray):
        np.testing.assert_array_equal(a, b, err_msg=where)
    elif isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            _same_tensors(a[k], b[k], f"{where}/{k}")
    elif isinstance(a, list | tuple):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _same_tensors(x, y, f"{where}[{i}]")
    else:
        assert a == b, where


def test_a_run_killed_anywhere_resumes_exactly(data, tmp_path):
    budget = BudgetConfig(eval_every=2, eval_rollouts=2, learnt_evaluations=100,
                          patience=1000, extend=0.0)  # fmt: skip
    ppo = dataclasses.replace(TINY_PPO, horizon=16)  # episodes span updates
    cfg = TrainConfig(num_envs=4, updates=8, ppo=ppo, checkpoint_every=3, budget=budget)
    train(data, tmp_path / "whole", cfg, resume=False, log=lambda m: None)
    whole = _artifacts(tmp_path / "whole")
    kills = sorted(np.random.default_rng(11).choice(np.arange(1, 8), 3, replace=False))
    for kill in kills:
        run = tmp_path / f"killed{kill}"

        def stop(done, total, kill=kill):
            if done == kill:
                raise _Killed

        with pytest.raises(_Killed):
            train(data, run, cfg, resume=False, log=lambda m: None, progress=stop)
        train(data, run, cfg, resume=True, log=lambda m: None)  # as the train stage does
        log, state, summary = _artifacts(run)
        assert log == whole[0], f"killed at {kill}"
        assert summary == whole[2]
        _same_tensors(state, whole[1], f"killed at {kill}")
        assert evaluate(run, rollouts=2) == evaluate(tmp_path / "whole", rollouts=2)
