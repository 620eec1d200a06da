"""Demo sources, the synthetic generator and perception, measured against ground truth."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from dexman import cli, geom, perception
from dexman.errors import DexmanError, InvalidInputError
from dexman.sources import DemoError, MocapDemo, find_demos, load_demo, synthetic
from tests.conftest import CLIP

cv2 = pytest.importorskip("cv2")
SMALL = dict(frames=30, image_size=(180, 240))


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    root = tmp_path_factory.mktemp("demos")
    specs = {
        "box": synthetic.SynthSpec(**SMALL),
        "chunks": synthetic.SynthSpec(**SMALL, object="cylinder", size=(0.06, 0.06, 0.1),
                                      depth_chunks=(12, 4)),
        "first_mask": synthetic.SynthSpec(**SMALL, masks=False, hand_jitter=0.0),
    }  # fmt: skip
    return {k: synthetic.generate(s, root / k, seed=i) for i, (k, s) in enumerate(specs.items())}


def truth(path):
    return dict(np.load(Path(path) / "truth.npz"))


def rot_angle(R):
    return float(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))


def test_the_generator_writes_a_consistent_demo_and_is_deterministic(demos, tmp_path):
    d = load_demo(demos["box"])
    assert d.num_frames == 30 and (d.height, d.width) == (180, 240) and d.intrinsics_given
    assert {"depth", "masks", "hand_masks", "hands.npz", "body.npz", "mesh"} <= set(d.sidecars)
    t = truth(demos["box"])
    masks = np.unpackbits(t["masks"], axis=-1)[..., :240].astype(bool)
    # The object's centre projects into its mask while nothing hides it.
    c = t["T_cam_obj"][0, :3, 3]
    u, v = (t["K"] @ c)[:2] / c[2]
    assert masks[0, round(float(v)), round(float(u))]
    # Depth is metric: the table plane is 0.75 m high in the simulator frame.
    pts = geom.unproject_depth(d.depth()[0], d.K, ~masks[0])
    sim = pts @ t["T_sim_cam"][:3, :3].T + t["T_sim_cam"][:3, 3]
    assert np.median(sim[:, 2]) == pytest.approx(0.75, abs=3e-3)
    # Fingertips are on the object's surface while it is held.
    mid = 15
    tips = t["hands_sim"][mid, 1, [4, 8, 12, 16, 20]]
    Tso = t["T_sim_obj"][mid]
    local = (tips - Tso[:3, 3]) @ Tso[:3, :3]
    dist = geom.closest_points_on_mesh(local, t["vertices"], t["faces"]).distance
    assert dist.max() < 2e-3
    again = synthetic.generate(synthetic.SynthSpec(**SMALL), tmp_path / "again", seed=0)
    a, b = np.load(again / "hands.npz"), np.load(demos["box"] / "hands.npz")
    np.testing.assert_array_equal(a["keypoints"], b["keypoints"])


def test_perception_recovers_the_object_and_the_scene(demos):
    d = load_demo(demos["box"])
    tr = perception.perceive(d)
    t = truth(demos["box"])
    err = geom.add_s(tr.T_cam_obj, t["T_cam_obj"], t["vertices"], align=False)
    assert geom.auc(err, 0.10) > 0.95 and tr.pose_valid.mean() > 0.9
    assert tr.scale == 1.0
    assert rot_angle(tr.T_sim_cam[:3, :3].T @ t["T_sim_cam"][:3, :3]) < 0.02
    assert np.linalg.norm(tr.T_sim_cam[:3, 3] - t["T_sim_cam"][:3, 3]) < 0.01
    assert tr.table_height == pytest.approx(0.75, abs=5e-3)
    sim_err = np.linalg.norm(tr.object_poses[:, :3, 3] - t["T_sim_obj"][:, :3, 3], axis=1)
    assert np.median(sim_err) < 5e-3
    hands = tr.hands
    ok = ~np.isnan(hands).any(axis=(2, 3))
    assert ok[:, 1].all() and not ok[:, 0].any()  # one right hand
    assert np.linalg.norm(hands[:, 1] - t["hands_sim"][:, 1], axis=-1).mean() < 0.01


@pytest.mark.parametrize("method", ["tracks", "refine"])
def test_the_baselines_run_and_are_not_better_than_ours_here(demos, method):
    d = load_demo(demos["box"])
    t = truth(demos["box"])
    auc = {}
    for m in (method, "ours"):
        tr = perception.perceive(d, perception.PerceptionConfig(method=m))
        auc[m] = geom.auc(geom.add_s(tr.T_cam_obj, t["T_cam_obj"], t["vertices"], align=False))
    assert auc["ours"] >= auc[method] - 1e-3


def test_chunked_depth_is_aligned_and_rescaled_by_the_hand(demos):
    d = load_demo(demos["chunks"])
    assert d.depth() is None and len(d.depth_chunks()) >= 3
    tr = perception.perceive(d)
    t = truth(demos["chunks"])
    assert any("chunks aligned" in n for n in tr.notes)
    assert tr.table_height == pytest.approx(0.75, abs=0.02)
    sim_err = np.linalg.norm(tr.object_poses[:, :3, 3] - t["T_sim_obj"][:, :3, 3], axis=1)
    assert np.median(sim_err) < 0.02


def test_align_depth_chunks_undoes_known_affine_errors():
    rng = np.random.default_rng(0)
    truth_d = rng.uniform(0.5, 1.5, (20, 8, 10))
    chunks, start = [], 0
    for a, b in [(1.0, 0.0), (1.1, -0.05), (0.9, 0.08)]:
        chunks.append((start, (truth_d[start : start + 8] - b) / a))
        start += 6
    region = np.ones(truth_d.shape, bool)
    out, maps = perception.align_depth_chunks(chunks, region, 20)
    np.testing.assert_allclose(out, truth_d, atol=1e-9)
    np.testing.assert_allclose(maps, [(1.0, 0.0), (1.1, -0.05), (0.9, 0.08)], atol=1e-9)
    with pytest.raises(InvalidInputError):
        perception.align_depth_chunks([(0, truth_d[:4]), (10, truth_d[10:14])], region, 20)


def test_a_first_frame_mask_is_propagated(demos):
    d = load_demo(demos["first_mask"])
    assert len(d.masks()) == 1
    tr = perception.perceive(d)
    assert any("propagated" in n for n in tr.notes)
    t = truth(demos["first_mask"])
    err = geom.add_s(tr.T_cam_obj, t["T_cam_obj"], t["vertices"], align=False)
    assert geom.auc(err, 0.10) > 0.85


def test_frames_where_the_object_is_lost_are_marked_invalid(demos, tmp_path):
    p = tmp_path / "lost"
    shutil.copytree(demos["box"], p)
    for i in range(12, 20):
        cv2.imwrite(str(p / "masks" / f"{i:06d}.png"), np.zeros((180, 240), np.uint8))
    tr = perception.perceive(load_demo(p))
    assert not tr.pose_valid[12:20].any() and tr.pose_valid[:10].all()
    assert np.isfinite(tr.T_cam_obj).all()


def test_tracks_and_mocap_demos_round_trip(demos, tmp_path):
    tr = perception.perceive(load_demo(demos["box"]))
    tr.save(tmp_path / "track")
    back = perception.HandObjectTrack.load(tmp_path / "track")
    np.testing.assert_array_equal(back.T_cam_obj, tr.T_cam_obj)
    np.testing.assert_array_equal(back.hands, tr.hands)
    assert back.notes == tr.notes
    t = truth(demos["box"])
    mocap = tmp_path / "take.npz"
    np.savez(mocap, hands=t["hands_sim"], object_vertices=t["vertices"],
             object_faces=t["faces"], object_poses=t["T_sim_obj"], fps=30.0)  # fmt: skip
    m = load_demo(mocap)
    assert isinstance(m, MocapDemo) and m.num_frames == 30
    mt = perception.perceive(m)
    np.testing.assert_array_equal(mt.object_poses, t["T_sim_obj"])
    assert mt.table_height == pytest.approx(0.75, abs=1e-6)
    assert find_demos(tmp_path) == [mocap]


def test_a_bare_video_is_a_demo(demos, tmp_path):
    frames = sorted((demos["box"] / "frames").iterdir())
    out = tmp_path / "clip.avi"
    w = cv2.VideoWriter(str(out), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (240, 180))
    for f in frames:
        w.write(cv2.imread(str(f)))
    w.release()
    d = load_demo(out)
    assert d.num_frames == 30 and not d.intrinsics_given and d.fps == pytest.approx(30.0)
    assert d.read_frames().shape == (30, 180, 240, 3)
    assert find_demos(tmp_path) == [out]


def _broken(tmp_path, demos, what):
    p = tmp_path / what
    shutil.copytree(demos["box"], p)
    if what == "short_hands":
        z = dict(np.load(p / "hands.npz"))
        np.savez(p / "hands.npz", keypoints=z["keypoints"][:10], valid=z["valid"][:10])
    elif what == "bad_intrinsics":
        (p / "intrinsics.json").write_text(json.dumps({"K": [[0, 0, 0]]}))
    elif what == "bad_fps":
        d = json.loads((p / "intrinsics.json").read_text())
        (p / "intrinsics.json").write_text(json.dumps({**d, "fps": "abc"}))
    elif what == "no_video":
        shutil.rmtree(p / "frames")
    elif what == "no_hand":
        z = dict(np.load(p / "hands.npz"))
        np.savez(p / "hands.npz", keypoints=z["keypoints"], valid=np.zeros_like(z["valid"]))
    elif what == "no_depth":
        shutil.rmtree(p / "depth")
    elif what == "mask_size":
        cv2.imwrite(str(p / "masks" / "000003.png"), np.zeros((10, 10), np.uint8))
    elif what == "corrupt_video":
        shutil.rmtree(p / "frames")
        (p / "video.mp4").write_bytes(b"\x00\x00\x00\x18ftypmp42" + bytes(500))
    return p


@pytest.mark.parametrize(
    "what, says",
    [
        ("short_hands", "hands.npz: 10 frames"),
        ("bad_intrinsics", "intrinsics.json"),
        ("bad_fps", "intrinsics.json: fps must be a positive number, got 'abc'"),
        ("no_video", "no video file"),
        ("no_hand", "no hand found"),
        ("no_depth", "no depth"),
        ("mask_size", "masks"),
        ("corrupt_video", "video.mp4"),
    ],
)
def test_bad_demos_fail_clearly(demos, tmp_path, what, says):
    p = _broken(tmp_path, demos, what)
    with pytest.raises(DexmanError, match=says.replace(".", r"\.")):
        perception.perceive(load_demo(p))
    assert cli.main(["perceive", str(p), "--out", str(tmp_path / "out")]) == 2


def test_the_command_line_writes_a_demo_and_its_track(tmp_path, capsys):
    assert cli.main(["synth", "box", "--out", str(tmp_path / "d"), "--frames", "24"]) == 0
    assert cli.main(["perceive", str(tmp_path / "d"), "--out", str(tmp_path / "t")]) == 0
    report = json.loads((tmp_path / "t" / "report.json").read_text())
    assert report["frames"] == 24 and report["pose_valid"] > 0.9
    assert perception.HandObjectTrack.load(tmp_path / "t").num_frames == 24
    assert cli.main(["perceive", str(tmp_path / "missing"), "--out", str(tmp_path / "x")]) == 2
    assert "no such file" in capsys.readouterr().err
    (tmp_path / "spec.json").write_text('{"hands": 3}')
    assert cli.main(["synth", str(tmp_path / "spec.json"), "--out", str(tmp_path / "y")]) == 2


@pytest.mark.parametrize("hands, size", [(1, (0.06, 0.06, 0.06)), (2, (0.08, 0.26, 0.08))])
def test_the_generated_hands_close_around_the_box_not_through_it(tmp_path, hands, size):
    spec = synthetic.SynthSpec(frames=30, image_size=(48, 64), hands=hands, size=size)
    t = truth(synthetic.generate(spec, tmp_path / "d", seed=0))
    half = np.asarray(size) / 2
    for side in range(2)[-hands:]:
        kp = t["hands_sim"][:, side]  # (T, 21, 3), the true hand
        local = np.einsum("tji,tkj->tki", t["T_sim_obj"][:, :3, :3],
                          kp - t["T_sim_obj"][:, None, :3, 3])  # fmt: skip
        depth_inside = np.min(half - np.abs(local), axis=-1)  # > 0 inside the box
        assert depth_inside.max() < 2e-3, (side, depth_inside.max())


def test_hand_drift_moves_each_whole_hand_mostly_in_depth(tmp_path):
    spec = synthetic.SynthSpec(frames=60, image_size=(48, 64), hand_jitter=0.0, hand_drift=0.02)
    p = synthetic.generate(spec, tmp_path / "d", seed=3)
    t = truth(p)
    err = np.load(p / "hands.npz")["keypoints"][:, 1] - t["hands_cam"][:, 1]  # the right hand
    assert np.allclose(err, err[:, :1], atol=1e-9)  # every keypoint moved alike
    e = err[:, 0]
    assert 0.005 < np.abs(e[:, 2]).max() < 0.08  # centimetres along the viewing axis
    assert np.abs(e[:, :2]).std() < np.abs(e[:, 2]).std()
    assert np.abs(np.diff(e, axis=0)).max() < 0.01  # smooth, not jitter


def test_hand_depth_bias_shifts_every_hand_along_the_viewing_axis(tmp_path):
    spec = synthetic.SynthSpec(
        frames=20, image_size=(48, 64), hand_jitter=0.0, hand_depth_bias=-0.025, hands=2
    )
    p = synthetic.generate(spec, tmp_path / "d", seed=1)
    t = truth(p)
    valid = np.load(p / "hands.npz")["valid"]
    err = (np.load(p / "hands.npz")["keypoints"] - t["hands_cam"])[valid]
    assert np.allclose(err, [0.0, 0.0, -0.025], atol=1e-9)  # nearer the camera, by 2.5 cm


def test_hand_grip_error_opens_only_the_estimated_fingers(tmp_path):
    def tips_off_surface(p, spec):
        t = truth(p)
        kp = np.load(p / "hands.npz")["keypoints"][:, 1]  # the right hand, camera frame
        vs, fs = synthetic._object_mesh(spec)
        grasped = slice(int(0.32 * spec.frames), int(0.8 * spec.frames))
        d = []
        for i in range(spec.frames)[grasped]:
            T = t["T_cam_obj"][i]
            tips = (kp[i, [4, 8, 12, 16, 20]] - T[:3, 3]) @ T[:3, :3]  # object frame
            d.append(geom.closest_points_on_mesh(tips, vs, fs).distance)
        return np.mean(d), kp, t["hands_cam"][:, 1]

    base = dict(frames=30, image_size=(48, 64), hand_jitter=0.0)
    spec0 = synthetic.SynthSpec(**base)
    spec = synthetic.SynthSpec(**base, hand_grip_error=0.5)
    d0, kp0, true0 = tips_off_surface(synthetic.generate(spec0, tmp_path / "a", seed=2), spec0)
    d1, kp1, true1 = tips_off_surface(synthetic.generate(spec, tmp_path / "b", seed=2), spec)
    assert d0 < 0.003 < 0.01 < d1  # the seen fingertips stand off the object
    assert np.allclose(true0, true1)  # the hand that is rendered grasps as before
    palm = [0, 1, 5, 9, 13, 17]  # wrist, thumb base, MCPs
    assert np.allclose(kp1[:, palm], kp0[:, palm], atol=1e-9)
    assert np.allclose(kp1[:3], kp0[:3], atol=1e-9)  # no error before the hand closes


def test_bad_specs_are_refused():
    for bad in [
        dict(hands=3),
        dict(size=(0, 1, 1)),
        dict(frames=5),
        dict(depth_chunks=(4, 4)),
        dict(hand_drift=-0.01),
        dict(hand_depth_bias=float("nan")),
        dict(hand_grip_error=1.5),
    ]:
        with pytest.raises(InvalidInputError):
            synthetic.SynthSpec(**bad)
    with pytest.raises(DemoError):
        load_demo("/nonexistent/demo")


@pytest.mark.skipif(not CLIP.exists(), reason="needs ../shared/assets/hand_video")
def test_mediapipe_finds_the_hand_in_the_real_clip():
    pytest.importorskip("mediapipe")
    d = load_demo(CLIP)
    frames = np.stack(list(d.frames(0, 40)))
    kp, valid = perception.detect_hands(frames, d.K)
    assert valid.any(axis=1).mean() > 0.9
    side = int(np.argmax(valid.sum(axis=0)))
    pts = kp[valid[:, side], side]
    assert np.isfinite(pts).all() and (pts[..., 2] > 0).all()
    # A hand is about 15-25 cm from wrist to middle fingertip.
    length = np.linalg.norm(pts[:, 12] - pts[:, 0], axis=-1)
    assert 0.08 < np.median(length) < 0.3


def test_a_first_frame_box_and_no_body_sidecar_still_perceive(demos, tmp_path):
    p = tmp_path / "boxed"
    shutil.copytree(demos["first_mask"], p)
    m = cv2.imread(str(p / "masks" / "000000.png"), cv2.IMREAD_GRAYSCALE) > 0
    ys, xs = np.nonzero(m)
    box = [int(xs.min()) - 3, int(ys.min()) - 3, int(xs.max()) + 4, int(ys.max()) + 4]
    (p / "box.json").write_text(json.dumps({"box": box}))
    shutil.rmtree(p / "masks")
    (p / "body.npz").unlink()
    tr = perception.perceive(load_demo(p))
    assert any("box.json" in n for n in tr.notes)
    assert any("no hips" in n for n in tr.notes) and any("no pelvis" in n for n in tr.notes)
    t = truth(p)
    err = geom.add_s(tr.T_cam_obj, t["T_cam_obj"], t["vertices"], align=False)
    assert geom.auc(err, 0.10) > 0.8
    # Gravity is still found; the object lands at the default workspace point on a 0.75 m table.
    assert tr.table_height == pytest.approx(0.75, abs=1e-6)
    assert np.allclose(tr.object_poses[0, :2, 3], [0.33, -0.15], atol=0.02)
    (p / "box.json").write_text(json.dumps({"box": [0, 0, 999, 5]}))
    with pytest.raises(DemoError, match=r"box\.json"):
        perception.perceive(load_demo(p))
