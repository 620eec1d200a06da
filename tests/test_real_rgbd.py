"""Perception on real RGB-D recordings: the streams' pairing, the table under the object, the
person out of the object's mask, and the track of ``../shared/assets/real_rgbd/task_3``
(a person lifts a plush toy off a table into a bin; 640×480 JPEG, depth in mm, 10 fps)."""

from __future__ import annotations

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
    assert scales[0] == 1.0 and scales[1] == pytest.approx(1 / 0.9, rel=0.01)
    assert np.isnan(corr[:, 0]).all() and np.isfinite(corr[:, 1]).all()
    assert np.median(np.abs(corr[:, 1])) < 0.01
    err = np.linalg.norm(placed[:, 1] - true[:, 1], axis=-1)
    assert np.median(err) < 0.01, np.median(err)
