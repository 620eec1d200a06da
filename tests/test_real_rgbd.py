"""Perception on real RGB-D recordings: the streams' pairing, the table under the object, the
person out of the object's mask, and the track of ``../shared/assets/real_rgbd/task_3``
(a person lifts a plush toy off a table into a bin; 640×480 JPEG, depth in mm, 10 fps)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from dexman import geom
from dexman.perception import PerceptionConfig
from dexman.perception.align import table_plane
from dexman.perception.depth import depth_lag
from dexman.sources import load_demo, synthetic
from tests.conftest import REAL_RGBD

cv2 = pytest.importorskip("cv2")
needs_real = pytest.mark.skipif(not REAL_RGBD.is_dir(), reason=f"needs {REAL_RGBD}")


@pytest.fixture(scope="module")
def moving_demo(tmp_path_factory):
    spec = synthetic.SynthSpec(frames=30, image_size=(180, 240), lift=0.12, move=(0.05, 0.03))
    demo = load_demo(synthetic.generate(spec, tmp_path_factory.mktemp("lag") / "d", seed=3))
    gray = np.stack([cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in demo.read_frames()])
    return gray, demo.depth()


@pytest.mark.parametrize("lag", [-2, -1, 1, 2])
def test_the_depth_lag_of_a_shifted_stream_is_found(moving_demo, lag):
    gray, depth = moving_demo
    assert depth_lag(gray, depth)[0] == 0
    # A stream that lags: depth image k + lag shows (synchronised) colour frame k.
    if lag > 0:
        g, d = gray[lag:], depth[:-lag]
    else:
        g, d = gray[:lag], depth[-lag:]
    assert depth_lag(g, d)[0] == lag


def test_a_still_recording_has_no_lag(moving_demo):
    gray, depth = moving_demo
    still_g, still_d = np.repeat(gray[:1], 10, 0), np.repeat(depth[:1], 10, 0)
    assert depth_lag(still_g, still_d) == (0, {})


def test_the_table_is_the_plane_under_the_object_not_the_largest():
    """A camera looking at a table with a wall behind it: the wall holds more points."""
    rng = np.random.default_rng(0)
    K = np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])
    H, W = 240, 320
    # Rays of every pixel; the scene: a wall at z = 2 m, a table y = 0.3 m below the camera
    # from z = 0.6 to 1.4 m, and a box on the table at z = 1 m.
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    ray = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, float)], -1)
    depth = np.full((H, W), 2.0)
    t_table = 0.3 / np.where(ray[..., 1] > 1e-6, ray[..., 1], np.nan)
    on_table = (t_table > 0.6) & (t_table < 1.4)
    depth[on_table] = t_table[on_table]
    box = (np.abs(ray[..., 0] * 0.95) < 0.06) & (ray[..., 1] * 0.95 > 0.3 - 0.12)
    box &= ray[..., 1] * 0.95 < 0.3
    depth[box] = 0.95
    depth += rng.normal(0, 0.001, depth.shape)
    mask = box.copy()
    assert (depth == 2.0).sum() == 0 and (~on_table).sum() > on_table.sum()
    plane = table_plane(depth, mask, None, K, PerceptionConfig(), notes := [])
    assert abs(plane.normal @ [0, -1.0, 0]) > 0.99, plane.normal
    assert abs(plane.offset - 0.3) < 0.01
    assert notes and "under the object" in notes[0]


@needs_real
def test_the_real_recordings_depth_runs_a_frame_behind_its_colour():
    demo = load_demo(REAL_RGBD)
    gray = np.stack([cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in demo.read_frames()])
    lag, scores = depth_lag(gray, demo.depth())
    assert lag == 1 and scores[1] > scores[0] + 0.1


@needs_real
def test_the_real_recordings_table_is_under_the_toy():
    demo = load_demo(REAL_RGBD)
    box = demo.first_box()
    from dexman.perception.masks import box_mask

    mask = box_mask(demo.read_frames()[0], box)
    depth = demo.depth()[0]
    plane = table_plane(depth, mask, None, demo.K, PerceptionConfig())
    obj = geom.unproject_depth(depth, demo.K, mask)
    height = obj @ plane.normal + plane.offset
    assert np.percentile(height, 2) < 0.03 and np.median(height) > 0.03
    # Up is the camera's −y more than its −z: the camera looks down at the table.
    assert -plane.normal[1] > 0.5, plane.normal


def test_a_hand_of_the_wrong_size_is_sized_and_placed_on_the_depth():
    """PnP of a canonical hand 10 % smaller than the person's puts it 10 % nearer; the depth
    gives the size once, and the per-frame correction after it is the detection's own error."""
    from dexman.perception.depth import FINGER_RADIUS, place_hands_on_depth

    rng = np.random.default_rng(1)
    K = np.array([[500.0, 0, 160], [0, 500.0, 120], [0, 0, 1]])
    T, H, W = 12, 240, 320
    shape = rng.normal(0, 0.04, (21, 3))
    true = np.full((T, 2, 21, 3), np.nan)
    valid = np.zeros((T, 2), bool)
    valid[:, 1] = True
    depth = np.full((T, H, W), 2.0)
    jitter = rng.normal(0, 0.004, T)  # the detector's own per-frame error in distance
    for t in range(T):
        true[t, 1] = shape + np.array([0.05 * np.sin(t), 0.02, 1.0 + 0.02 * t])
        uvw = true[t, 1] @ K.T
        u, v = (uvw[:, :2] / uvw[:, 2:]).round().astype(int).T
        for j in range(21):
            depth[t, v[j] - 1 : v[j] + 2, u[j] - 1 : u[j] + 2] = true[t, 1, j, 2] - FINGER_RADIUS
    seen = true * 0.9 * (1 + jitter)[:, None, None, None]  # same image, wrong size and distance
    placed, corr, scales = place_hands_on_depth(seen, valid, depth, K)
    assert np.isnan(scales[0]) and scales[1] == pytest.approx(1 / 0.9, rel=0.01)
    assert np.isnan(corr[:, 0]).all() and np.isfinite(corr[:, 1]).all()
    assert np.median(np.abs(corr[:, 1])) < 0.01
    err = np.linalg.norm(placed[:, 1] - true[:, 1], axis=-1)
    assert np.median(err) < 0.01, np.median(err)
    # A "hand" half a person's (no hand is): placed, not sized.
    placed, corr, scales = place_hands_on_depth(true * 2.0, valid, depth, K)
    assert scales[1] == pytest.approx(0.5, rel=0.01)
    assert np.allclose(placed[:, 1] - placed[:, 1].mean(1, keepdims=True),
                       2.0 * (true[:, 1] - true[:, 1].mean(1, keepdims=True)))  # fmt: skip


POLYGONS = Path(__file__).parent / "fixtures" / "task_3_masks.json"


def _polygon(points, shape=(480, 640)) -> np.ndarray:
    m = np.zeros(shape, np.uint8)
    cv2.fillPoly(m, [np.array(points, np.int32)], 1)
    return m > 0


@pytest.fixture(scope="module")
def real_track():
    pytest.importorskip("mediapipe")
    if not REAL_RGBD.is_dir():
        pytest.skip(f"needs {REAL_RGBD}")
    from dexman import perception

    return perception.perceive(load_demo(REAL_RGBD))


def _frame(track, k: int) -> int:
    """The track's frame at colour frame ``k`` of the 10 fps recording."""
    i = int(np.argmin(np.abs(track.times - k / 10.0)))
    assert abs(track.times[i] - k / 10.0) < 1e-6
    return i


@needs_real
def test_the_toys_mask_leaves_the_person_out(real_track):
    drawn = json.loads(POLYGONS.read_text())["frames"]
    for k, shapes in drawn.items():
        if "toy" not in shapes:
            continue
        m = real_track.masks[_frame(real_track, int(k))]
        toy = _polygon(shapes["toy"])
        assert (m & toy).sum() / (m | toy).sum() > 0.55, k
        if "person" in shapes:
            assert (m & _polygon(shapes["person"])).sum() < 0.05 * m.sum(), k


@needs_real
def test_the_real_toy_has_its_size_and_its_track_follows_the_lift_into_the_bin(real_track):
    tr = real_track
    assert 0.10 <= np.ptp(tr.vertices, axis=0).max() <= 0.25
    assert tr.pose_valid.mean() >= 0.8
    z = tr.object_poses[:, 2, 3] - tr.object_poses[0, 2, 3]
    assert z.max() > 0.08
    # It ends in the bin: lower than at the top of the lift, its centre seen inside the bin.
    assert z[-1] < z.max() - 0.1
    c = tr.T_cam_obj[-1, :3, 3] @ tr.K.T
    u, v = (c[:2] / c[2]).round().astype(int)
    assert _polygon(json.loads(POLYGONS.read_text())["frames"]["34"]["bin"])[v, u]


@needs_real
def test_the_real_hand_is_on_the_depth_within_3_cm(real_track):
    corr = real_track.hand_correction
    moved = np.isfinite(corr)
    assert moved.sum() > 20
    assert np.median(np.abs(corr[moved])) < 0.03
    assert "sized and placed on the depth" in real_track.provenance["hands"]
    assert "1 frame behind" in real_track.provenance["depth"]


def test_a_hand_is_drawn_only_where_the_depth_shows_it():
    from dexman.perception.person import hand_mask

    rng = np.random.default_rng(2)
    uv = np.c_[rng.uniform(40, 80, 21), rng.uniform(40, 80, 21)]
    z = np.full(21, 1.0)
    depth = np.full((120, 120), 1.0)
    full = hand_mask(uv, 3, (120, 120))
    assert (hand_mask(uv, 3, (120, 120), z, depth) == full).all()
    depth[:, :60] = 0.9  # something in front of the hand's left half
    depth[:60, 60:] = 1.2  # seen past the hand's right top
    m = hand_mask(uv, 3, (120, 120), z, depth)
    assert not m[:, :60].any() and not m[:60, 60:].any()
    assert (m[60:, 60:] == full[60:, 60:]).all()


def test_the_hand_that_holds_the_object_carries_its_pose_where_the_object_is_hidden(tmp_path):
    """Frames where the hand hides the whole object: without the hands the track stays where
    the object was last seen; with them it moves with the holding hand."""
    from dexman.perception.pose import track_poses

    spec = synthetic.SynthSpec(frames=30, image_size=(180, 240), lift=0.12, move=(0.04, 0.02))
    p = synthetic.generate(spec, tmp_path / "d", seed=4)
    demo, t = load_demo(p), np.load(p / "truth.npz")
    gray = np.stack([cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in demo.read_frames()])
    masks = demo.masks().copy()
    masks[12:22] = False  # hidden by the hand
    model = geom.sample_surface(t["vertices"], t["faces"], 1500, 0)
    cfg = PerceptionConfig()
    args = (gray, demo.depth(), masks, demo.K, t["T_cam_obj"][0], model, cfg)
    alone, _ = track_poses(*args)
    held, _ = track_poses(*args, hands=t["hands_cam"], hand_valid=np.ones((30, 2), bool))
    true = t["T_cam_obj"][:, :3, 3]
    moved = np.linalg.norm(true[21] - true[12])
    assert moved > 0.03
    assert np.linalg.norm(alone[21, :3, 3] - true[21]) > 0.5 * moved
    assert np.linalg.norm(held[21, :3, 3] - true[21]) < 0.01
