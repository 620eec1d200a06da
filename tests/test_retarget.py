"""Neural finger IK and retargeting: learning, determinism, caching, the human wrist frame,
and a retargeted synthetic motion with its saved Reference."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("torch")

from dexman import robot
from dexman.errors import InvalidInputError
from dexman.neural_ik import NeuralIK, NeuralIKConfig
from dexman.retarget import Reference, human_wrist_frames, retarget

SMALL = NeuralIKConfig(samples=30_000, epochs=8)


@pytest.fixture(scope="module")
def g1():
    return robot.load("g1_shadow")


@pytest.fixture(scope="module")
def nets(g1):
    return {s: NeuralIK.train(g1, s, SMALL) for s in g1.hands}


def test_config_is_validated():
    with pytest.raises(InvalidInputError, match="hidden"):
        NeuralIKConfig(hidden=(64, 64))
    with pytest.raises(InvalidInputError, match="samples"):
        NeuralIKConfig(samples=10)
    with pytest.raises(InvalidInputError, match="lr"):
        NeuralIKConfig(lr=0.0)


def test_network_learns_the_hand(g1, nets):
    rng = np.random.default_rng(7)
    for side, net in nets.items():
        assert len(net.joints) == 22
        tips = NeuralIK._samples(g1, side, 2000, rng)[0]
        err = net.tip_error(tips)
        # Against always answering the mean configuration of the training data.
        q = np.tile(g1.neutral(), (len(tips), 1))
        q[:, net.joints] = net.layout.expand(np.tile(net.stats["y_mean"], (len(tips), 1)))
        base = np.linalg.norm(NeuralIK.tips_in_wrist(g1, side, q) - tips, axis=-1)
        assert err.mean() < 0.35 * base.mean(), (side, err.mean(), base.mean())
        assert net.report["tip_error_mm_mean"] < 8.0
        assert net.report["tip_error_mm_p95"] > net.report["tip_error_mm_mean"]
        # Coupled joints come out equal, and within limits.
        out = net(tips[:50])
        for j1, j2 in net.layout.tied:
            np.testing.assert_array_equal(out[:, j1], out[:, j2])
        lim = g1.limits[net.joints]
        assert np.all(out >= lim[:, 0]) and np.all(out <= lim[:, 1])


def test_each_finger_block_answers_to_its_own_fingertip(g1, nets):
    """The block-diagonal network: moving one fingertip changes only that finger's joints."""
    from dexman.neural_ik import FINGERS

    rng = np.random.default_rng(1)
    for side, net in nets.items():
        tips = NeuralIK._samples(g1, side, 20, rng)[0]
        names = [g1.joint_names[j] for j in net.joints]
        for f, finger in enumerate(FINGERS):
            moved = tips.copy()
            moved[:, f] += 0.01
            changed = np.abs(net(moved) - net(tips)).max(axis=0) > 0
            mine = np.array([f"_{finger}J" in n for n in names])
            assert not changed[~mine].any(), (side, finger)
            assert changed[mine].any(), (side, finger)


def test_the_dense_network_still_trains(g1):
    dense = NeuralIK.train(g1, "right", NeuralIKConfig(samples=4000, epochs=2, per_finger=False))
    assert dense.report["tip_error_mm_mean"] > 0
    assert not hasattr(dense.net, "slot")  # a plain nn.Sequential


def test_training_is_deterministic_and_cached(g1, tmp_path, monkeypatch):
    tiny = NeuralIKConfig(samples=4000, epochs=2, seed=3)
    a = NeuralIK.train(g1, "right", tiny)
    b = NeuralIK.train(g1, "right", tiny)
    for pa, pb in zip(a.net.parameters(), b.net.parameters(), strict=True):
        assert np.array_equal(pa.detach().numpy(), pb.detach().numpy())
    monkeypatch.setenv("DEXMAN_CACHE_DIR", str(tmp_path))
    c = NeuralIK.load_or_train(g1, "right", tiny)
    files = list((tmp_path / "neural_ik").glob("*.pt"))
    assert len(files) == 1
    d = NeuralIK.load_or_train(g1, "right", tiny)  # from the cache this time
    tips = NeuralIK._samples(g1, "right", 10, np.random.default_rng(0))[0]
    np.testing.assert_array_equal(c(tips), d(tips))
    np.testing.assert_array_equal(a(tips), d(tips))
    assert d.report == c.report
    files[0].write_bytes(b"garbage")  # a broken cache entry is retrained, not fatal
    e = NeuralIK.load_or_train(g1, "right", tiny)
    np.testing.assert_array_equal(a(tips), e(tips))


def test_network_rejects_bad_tips(nets):
    with pytest.raises(InvalidInputError, match="tips"):
        nets["right"](np.zeros((3, 4, 3)))
    with pytest.raises(InvalidInputError, match="tips"):
        nets["right"](np.full((1, 5, 3), np.nan))


def canonical_hand(side: str) -> np.ndarray:
    """21 keypoints of a flat hand: wrist at 0, fingers along +z, back of the hand +y, index
    on +x for the right hand (-x for the left)."""
    sx = 1.0 if side == "right" else -1.0
    kp = np.zeros((21, 3))
    for f, x in enumerate((0.04, 0.02, 0.0, -0.02, -0.04)):  # thumb .. little
        for k in range(4):
            kp[1 + 4 * f + k] = [sx * x, 0.0, 0.09 + 0.02 * k if f else 0.03 + 0.02 * k]
    return kp


def test_human_wrist_frame_by_hand():
    kp = np.stack([canonical_hand("left"), canonical_hand("right")])[None]
    T = human_wrist_frames(kp, ("left", "right"))
    np.testing.assert_allclose(T[0, 0], np.eye(4), atol=1e-12)
    np.testing.assert_allclose(T[0, 1], np.eye(4), atol=1e-12)
    bad = kp.copy()
    bad[0, 1, 9] = bad[0, 1, 0]
    with pytest.raises(InvalidInputError, match="middle MCP"):
        human_wrist_frames(bad, ("left", "right"))


def synthetic_human(g1, T=45):
    """A robot motion turned into 'human' keypoints (the robot's own hand points)."""
    s = np.linspace(0, 1, T)[:, None]
    q = np.tile(g1.neutral(), (T, 1))
    arm = np.r_[g1.arm_joints("left"), g1.arm_joints("right")]
    q[:, arm] = s * np.tile([-0.5, 0.3, 0.2, 0.8, 0.1, -0.2, 0.1], 2)
    for side in g1.hands:
        fj = g1.finger_joints(side)
        q[:, fj] = s * 0.4 * (g1.limits[fj, 0] + g1.limits[fj, 1])
    W, K = g1.wrist_poses(q), g1.keypoints(q).positions
    hands = np.repeat(W[:, :, None, :3, 3], 21, axis=2)
    for i, k in enumerate((4, 8, 12, 16, 20, 5, 9, 13, 17)):
        hands[:, :, k] = K[:, :, i]
    return hands, q


def test_retarget_a_synthetic_motion(g1, nets, tmp_path):
    hands, q_src = synthetic_human(g1)
    hands[10:14, 0] = np.nan  # the left hand lost for four frames
    ref = retarget(hands, fps=30, robot=g1, neural_ik=nets)
    assert len(ref) == 45 and ref.q.shape == (45, g1.dof)
    assert ref.detected[:, 1].all() and not ref.detected[10:14, 0].any()
    assert ref.ik_success.shape == (45, 2) and ref.ik_success.all()
    assert ref.wrist_pos_error.max() < 5e-3 and ref.wrist_rot_error.max() < 0.03
    # A robot motion given as the human's comes back with the same wrists.
    src = g1.wrist_poses(q_src)
    assert np.linalg.norm(ref.wrist_poses[..., :3, 3] - src[..., :3, 3], axis=-1).max() < 5e-3
    rel = np.einsum("thji,thjk->thik", src[..., :3, :3], ref.wrist_poses[..., :3, :3])
    ang = np.arccos(np.clip((np.trace(rel, axis1=-2, axis2=-1) - 1) / 2, -1, 1))
    assert ang.max() < np.deg2rad(3)
    assert np.median(ref.tip_error) < 0.02
    np.testing.assert_allclose(ref.hand_scale, 1.0, rtol=0.05)
    assert np.all(ref.q >= g1.limits[:, 0]) and np.all(ref.q <= g1.limits[:, 1])
    # The stored robot poses are the FK of the stored joints.
    np.testing.assert_allclose(ref.wrist_poses, g1.wrist_poses(ref.q), atol=1e-12)
    ref.save(tmp_path / "ref")
    back = Reference.load(tmp_path / "ref")
    for name in Reference._ARRAYS:
        np.testing.assert_array_equal(getattr(back, name), getattr(ref, name))
    assert back.joint_names == ref.joint_names and back.hands == ref.hands
    assert back.fps == 30
    # The robot's own hand needs no refit; a reference saved without one loads as unrefitted.
    assert np.linalg.norm(ref.wrist_fit[..., :3, 3], axis=-1).max() < 5e-3
    with np.load(tmp_path / "ref" / "reference.npz") as z:
        arrays = {k: z[k] for k in z.files if k != "wrist_fit"}
    np.savez(tmp_path / "ref" / "reference.npz", **arrays)
    old = Reference.load(tmp_path / "ref")
    np.testing.assert_array_equal(old.wrist_fit, np.broadcast_to(np.eye(4), (45, 2, 4, 4)))


def test_the_wrist_moves_to_reach_tips_beyond_the_fingers(g1, nets):
    hands, q = synthetic_human(g1, T=10)
    W = g1.wrist_poses(q)
    far = hands.copy()
    ahead = 0.03 * W[:, :, :3, 2]  # 3 cm further along the fingers than they reach
    far[:, :, [4, 8, 12, 16, 20]] += ahead[:, :, None]
    fixed = retarget(far, fps=30, robot=g1, neural_ik=nets, wrist_fit_iterations=0)
    ref = retarget(far, fps=30, robot=g1, neural_ik=nets)
    assert ref.tip_error.mean() < 0.5 * fixed.tip_error.mean()
    moved = ref.wrist_poses[..., :3, 3] - fixed.wrist_poses[..., :3, 3]
    assert np.einsum("thi,thi->th", moved, ahead / 0.03).mean() > 0.01  # forward, > 1 cm
    np.testing.assert_allclose(fixed.wrist_fit, np.broadcast_to(np.eye(4), fixed.wrist_fit.shape))
    # The targets are the fixed ones carried by the stored refit.
    np.testing.assert_allclose(ref.wrist_targets, fixed.wrist_targets @ ref.wrist_fit, atol=1e-12)
    with pytest.raises(InvalidInputError, match="palm_weight"):
        retarget(far, robot=g1, neural_ik=nets, palm_weight=0.0)
    with pytest.raises(InvalidInputError, match="wrist_fit_iterations"):
        retarget(far, robot=g1, neural_ik=nets, wrist_fit_iterations=-1)


def test_a_failed_frame_does_not_spoil_its_neighbours(g1, nets):
    hands, _ = synthetic_human(g1, T=40)
    hands[20, 0] += [1.5, 0.0, 0.0]  # the left hand jumps out of reach for one frame
    ref = retarget(hands, fps=30, robot=g1, neural_ik=nets, smoothing=2, target_smoothing=0)
    assert ref.ik_success[:, 1].all()
    assert not ref.ik_success[20, 0] and ref.ik_success[np.arange(40) != 20, 0].all()
    near = [17, 18, 19, 21, 22, 23]
    assert ref.wrist_pos_error[near, 0].max() < 5e-3
    assert ref.wrist_rot_error[near, 0].max() < 0.03


def test_a_glitch_is_left_out_of_the_wrist_filter(g1, nets):
    hands, _ = synthetic_human(g1, T=40)
    clean = retarget(hands, fps=30, robot=g1, neural_ik=nets)
    glitch = hands.copy()
    glitch[20, 0] += [0.3, 0.0, 0.0]  # one frame of a wrong detection, 30 cm off
    ref = retarget(glitch, fps=30, robot=g1, neural_ik=nets)
    # The filtered targets, the glitch frame included, stay where the clean ones are.
    off = np.linalg.norm(ref.wrist_targets[..., :3, 3] - clean.wrist_targets[..., :3, 3], axis=-1)
    assert off.max() < 2e-3, off.max()
    assert ref.ik_success.all()


def test_the_wrist_filter_removes_frame_to_frame_rotation_noise(g1, nets):
    hands, _ = synthetic_human(g1, T=40)
    noisy = hands + np.random.default_rng(0).normal(scale=0.004, size=hands.shape)
    # The filter alone, without the wrist refit (which steadies the raw frames too).
    raw = retarget(noisy, fps=30, robot=g1, neural_ik=nets, target_smoothing=0,
                   wrist_fit_iterations=0)  # fmt: skip
    ref = retarget(noisy, fps=30, robot=g1, neural_ik=nets, wrist_fit_iterations=0)
    step = lambda q: np.abs(np.diff(q, axis=0)).max()  # noqa: E731
    arms = np.concatenate([g1.arm_joints("left"), g1.arm_joints("right")])
    assert step(ref.q[:, arms]) < 0.5 * step(raw.q[:, arms])
    # The refit, filtered as the targets are, adds no frame-to-frame noise of its own.
    fitted = retarget(noisy, fps=30, robot=g1, neural_ik=nets)
    assert step(fitted.q[:, arms]) < 1.1 * step(ref.q[:, arms])


def test_retarget_rescales_a_larger_human_hand(g1, nets):
    hands, _ = synthetic_human(g1, T=5)
    big = hands.copy()
    big = hands[:, :, :1] + 1.3 * (hands - hands[:, :, :1])  # the same hand, 30% larger
    ref = retarget(big, fps=30, robot=g1, neural_ik=nets, smoothing=0)
    np.testing.assert_allclose(ref.hand_scale, 1 / 1.3, rtol=1e-6)
    small = retarget(hands, fps=30, robot=g1, neural_ik=nets, smoothing=0)
    np.testing.assert_allclose(ref.q, small.q, atol=1e-6)


def test_a_hand_never_seen_holds_the_neutral_pose(g1, nets):
    hands, _ = synthetic_human(g1, T=5)
    one = hands.copy()
    one[:, 1] = np.nan
    ref = retarget(one, fps=30, robot=g1, neural_ik=nets, smoothing=0)
    assert ref.detected[:, 0].all() and not ref.detected[:, 1].any()
    idle = np.r_[g1.arm_joints("right"), g1.finger_joints("right")]
    np.testing.assert_allclose(ref.q[:, idle], np.broadcast_to(g1.neutral()[idle], (5, len(idle))),
                               atol=1e-6)  # fmt: skip
    both = retarget(hands, fps=30, robot=g1, neural_ik=nets, smoothing=0)
    left = g1.arm_joints("left")
    np.testing.assert_allclose(ref.q[:, left], both.q[:, left], atol=1e-6)


def test_retarget_rejects_bad_tracks(g1, nets, tmp_path):
    hands, _ = synthetic_human(g1, T=5)
    with pytest.raises(InvalidInputError, match="shape"):
        retarget(hands[:, :1], robot=g1, neural_ik=nets)
    gone = hands.copy()
    gone[:] = np.nan
    with pytest.raises(InvalidInputError, match="no hand"):
        retarget(gone, robot=g1, neural_ik=nets)
    inf = hands.copy()
    inf[0, 0, 0, 0] = np.inf
    with pytest.raises(InvalidInputError, match="inf"):
        retarget(inf, robot=g1, neural_ik=nets)
    with pytest.raises(InvalidInputError, match="fps"):
        retarget(hands, fps=0, robot=g1, neural_ik=nets)
    with pytest.raises(InvalidInputError, match="Reference"):
        Reference.load(tmp_path)
