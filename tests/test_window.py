"""The manipulation window and the control rate (dexman.perception.window, HandObjectTrack's
cut and resample): windows of hand-built recordings against hand-computed frames, resampling
against analytic trajectories, the config's validation and the perceive stage of a mocap file."""

from __future__ import annotations

import dataclasses
import json
import math
import re

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from dexman import _rotations, stages
from dexman.errors import InvalidInputError
from dexman.perception import window
from dexman.perception.track import HandObjectTrack
from dexman.perception.window import WindowConfig
from dexman.sources import load_demo

BOX = trimesh.creation.box(extents=(0.06, 0.06, 0.06))
CENTRE = np.array([0.4, 0.0, 0.78])  # the 6 cm box resting on a table at 0.75 m


def recording(fps=120.0, duration=5.0, up=(1.0, 2.0), down=(2.5, 3.5), height=0.09,
              far=0.49, go=0.3, speed=0.8, retreat=3.6):  # fmt: skip
    """A one-hand lift in the simulator frame: the box rests, rises ``height`` between the
    times ``up`` (0.09 m/s by default), stays, comes down between ``down`` and rests. The right
    hand's 21 keypoints lie on a line along +x from 1 cm off the box's +x face, ``far`` metres
    farther until ``go``, approaching at ``speed`` m/s, holding the box as it moves, and
    leaving at 1 m/s from ``retreat``: its distance to the surface is
    ``0.01 + max(0, far - speed (t - go)) + max(0, t - retreat)``. The left hand is missing."""
    n = round(duration * fps) + 1
    t = np.arange(n) / fps
    z = height * (np.clip((t - up[0]) / (up[1] - up[0]), 0, 1)
                  - np.clip((t - down[0]) / (down[1] - down[0]), 0, 1))  # fmt: skip
    P = np.repeat(np.eye(4)[None], n, axis=0)
    P[:, :3, 3] = CENTRE + np.c_[np.zeros(n), np.zeros(n), z]
    extra = np.maximum(0, far - speed * np.maximum(t - go, 0)) + np.maximum(0, t - retreat)
    line = np.c_[0.04 + 0.004 * np.arange(21), np.zeros((21, 2))]
    hands = np.full((n, 2, 21, 3), np.nan)
    hands[:, 1] = line + P[:, None, :3, 3] + extra[:, None, None] * [1.0, 0, 0]
    valid = np.zeros((n, 2), bool)
    valid[:, 1] = True
    return HandObjectTrack(fps, np.eye(3), hands, valid, np.asarray(BOX.vertices),
                           np.asarray(BOX.faces), P, np.ones(n, bool), np.ones(n), np.eye(4),
                           0.75)  # fmt: skip


def first_after(x: float, fps: float) -> int:
    """The first frame at ``fps`` strictly after ``x`` seconds."""
    return math.floor(x * fps) + 1


def test_a_lift_from_afar_is_cut_from_the_hands_approach_to_its_release():
    tr, fps = recording(), 120.0
    d = window.hand_distances(tr)
    assert np.isnan(d[:, 0]).all()
    np.testing.assert_allclose(d[[0, 100, 300], 1], [0.5, 0.5 - 0.8 * (100 / fps - 0.3), 0.01])
    w = window.detect_window(tr)
    # By hand: the box is more than 5 mm (half of move_distance) up once 0.09 (t - 1) > 0.005;
    # the hand is farther than 0.15 m while 0.5 - 0.8 (t - 0.3) > 0.15, within 0.05 m once
    # 0.5 - 0.8 (t - 0.3) <= 0.05; the box is back within 5 mm once 0.09 (3.5 - t) <= 0.005;
    # the hand is 0.05 m off once 0.01 + t - 3.6 > 0.05.
    onset = first_after(1 + 0.005 / 0.09, fps)  # 127
    approach = first_after(0.3 + 0.35 / 0.8, fps) - 1  # 88, the last frame still far
    grasp = math.ceil((0.3 + 0.45 / 0.8) * fps)  # 104
    rest = math.ceil((3.5 - 0.005 / 0.09) * fps)  # 414
    release = first_after(3.64, fps)  # 437
    assert (onset, approach, grasp, rest, release) == (127, 88, 104, 414, 437)
    assert w.events == pytest.approx({
        "move_start": onset / fps, "move_end": rest / fps, "approach": approach / fps,
        "grasp": grasp / fps, "release": release / fps})  # fmt: skip
    assert w.hands == ("right",)
    # The lead would start 0.8 s before the grasp, at frame 8, with the hand still 0.5 m away:
    # the window starts at the approach instead, and stops 0.5 s (60 frames) after the release.
    assert (w.start, w.stop) == (approach, release + 60 + 1)
    assert d[w.start, 1] > 0.15 and d[w.start + 1, 1] <= 0.15
    assert w.text.startswith("0.73–4.14 s of the recording (0.00–5.00 s), frames 88–497 of 601")
    for part in ("starts to move at 1.06 s", "comes to rest at 3.45 s",
                 "the right hand is farther than 0.15 m until 0.73 s", "within 0.05 m from 0.87 s",
                 "let go at 3.64 s", "lead 0.8 s before the grasp (0.87 s)",
                 "not before the approach (0.73 s)", "tail 0.5 s"):  # fmt: skip
        assert part in w.text, part


def test_the_lead_runs_from_the_grasp_when_the_hand_is_near_and_the_tail_ends_it():
    fps = 120.0
    # The hand is never 0.15 m away: 0.11 m until 0.9 s, then closing in at 1 m/s; within
    # 0.05 m once 0.01 + 0.1 - (t - 0.9) <= 0.05.
    tr = recording(far=0.1, go=0.9, speed=1.0)
    onset, grasp = first_after(1 + 0.005 / 0.09, fps), math.ceil(0.96 * fps)
    w = window.detect_window(tr)
    assert w.events["approach"] is None and w.events["grasp"] == pytest.approx(grasp / fps)
    assert w.start == grasp - round(0.8 * fps) and "before the grasp (0.97 s)" in w.text
    w = window.detect_window(tr, WindowConfig(lead=0.2, tail=0.0))
    assert w.start == grasp - round(0.2 * fps) and w.stop == first_after(3.64, fps) + 1
    # Without a hand near the object as it starts to move, the lead runs from the motion.
    far = recording(far=0.1, go=9.0)
    w = window.detect_window(far)
    assert w.events["grasp"] is None and w.start == onset - round(0.8 * fps)
    assert "no hand is within 0.05 m" in w.text and "the nearest is the right (0.11 m)" in w.text
    # A hand that never lets go: the window ends a tail after the box comes to rest.
    w = window.detect_window(recording(retreat=9.0), WindowConfig(tail=0.25))
    assert w.events["release"] is None and "still holds" in w.text
    assert w.stop == math.ceil((3.5 - 0.005 / 0.09) * fps) + 30 + 1


def test_a_rotation_alone_is_motion_and_noise_of_a_few_millimetres_is_not():
    fps = 120.0
    tr = recording(height=0.0)
    w = window.detect_window(tr)
    assert (w.start, w.stop) == (0, tr.num_frames) and "never moves" in w.text
    # Tilted about x at 0.45 rad/s from 1.0 s: 0.05 rad (half of move_angle) at 1.111 s.
    t = tr.times
    P = tr.T_cam_obj.copy()
    P[:, :3, :3] = _rotations.exp(np.c_[0.45 * np.clip(t - 1.0, 0, 1.0), np.zeros((len(t), 2))])
    w = window.detect_window(dataclasses.replace(tr, T_cam_obj=P))
    assert w.events["move_start"] == pytest.approx(first_after(1 + 0.05 / 0.45, fps) / fps)
    # Mocap noise: 3 mm per axis and 0.01 rad per axis on every pose.
    rng = np.random.default_rng(0)
    for height in (0.0, 0.09):
        clean = recording(height=height)
        P = clean.T_cam_obj.copy()
        P[:, :3, 3] += rng.normal(0, 0.003, (len(P), 3))
        P[:, :3, :3] = _rotations.exp(rng.normal(0, 0.01, (len(P), 3))) @ P[:, :3, :3]
        noisy = window.detect_window(dataclasses.replace(clean, T_cam_obj=P))
        exact = window.detect_window(clean)
        assert abs(noisy.start - exact.start) <= 3 and abs(noisy.stop - exact.stop) <= 3
    # Noise well beyond that raises the thresholds rather than seeing motion everywhere.
    P = tr.T_cam_obj.copy()
    P[:, :3, 3] += rng.normal(0, 0.012, (len(P), 3))
    w = window.detect_window(dataclasses.replace(tr, T_cam_obj=P))
    assert "never moves" in w.text and "noise" in w.text


def test_explicit_ends_and_a_disabled_window():
    tr = recording()
    w = window.detect_window(tr, WindowConfig(start=0.5, stop=2.0))
    assert (w.start, w.stop) == (60, 241) and "window.start" in w.text
    w = window.detect_window(tr, WindowConfig(stop=2.0))
    assert (w.start, w.stop) == (88, 241)
    w = window.detect_window(tr, WindowConfig(enabled=False))
    assert (w.start, w.stop) == (0, tr.num_frames) and "window.enabled false" in w.text
    with pytest.raises(InvalidInputError, match=r"window\.start"):
        window.detect_window(tr, WindowConfig(start=6.0))
    with pytest.raises(InvalidInputError, match=r"window\.stop"):
        window.detect_window(tr, WindowConfig(stop=0.5))  # before the detected start


@pytest.mark.parametrize(
    ("change", "key"),
    [({"lead": -0.1}, "window.lead"), ({"tail": math.inf}, "window.tail"),
     ({"move_distance": 0}, "window.move_distance"), ({"smooth": "0.1"}, "window.smooth"),
     ({"far_distance": 0.04}, "window.far_distance"), ({"enabled": 1}, "window.enabled"),
     ({"start": -1.0}, "window.start"), ({"start": 2.0, "stop": 1.0}, "window.stop"),
     ({"enabled": False, "stop": 1.0}, "window.stop")],
)  # fmt: skip
def test_config_errors_name_the_key(change, key):
    with pytest.raises(InvalidInputError, match=re.escape(key)):
        WindowConfig(**change)
    with pytest.raises(InvalidInputError, match=re.escape(key)):
        stages.PipelineConfig.from_dict({"window": change})


def test_the_window_config_round_trips_through_json_and_the_hash():
    cfg = stages.PipelineConfig(window=WindowConfig(start=1.0, stop=3.5, lead=0.5))
    back = stages.PipelineConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert back == cfg and back.window.start == 1.0 and back.hash() == cfg.hash()
    assert back.hash() != stages.PipelineConfig().hash()
    with pytest.raises(InvalidInputError, match="leed"):
        stages.PipelineConfig.from_dict({"window": {"leed": 1.0}})


def spin(fps: float, duration: float, w=(0.3, -0.5, 1.1), v=(0.2, 0.0, -0.1)) -> HandObjectTrack:
    """The box turning at the constant rate ``w`` (rad/s, a rotation vector per second) and
    moving at ``v`` (m/s) from the identity at the origin; both hands held 5 cm off it."""
    n = round(duration * fps) + 1
    t = np.arange(n) / fps
    P = np.repeat(np.eye(4)[None], n, axis=0)
    P[:, :3, :3] = _rotations.exp(t[:, None] * w)
    P[:, :3, 3] = t[:, None] * v
    hands = np.stack([P[:, None, :3, 3] + np.arange(21)[:, None] * [0.0, 0.01, 0.05]] * 2, 1)
    return HandObjectTrack(fps, np.eye(3), hands, np.ones((n, 2), bool), np.asarray(BOX.vertices),
                           np.asarray(BOX.faces), P, np.ones(n, bool), np.linspace(0, 1, n),
                           np.eye(4), 0.75)  # fmt: skip


@pytest.mark.parametrize(("src", "dst"), [(120.0, 30.0), (10.0, 30.0), (120.0, 50.0), (25.0, 30.0)])
def test_a_constant_rate_rotation_resamples_to_the_analytic_one(src, dst):
    w, v = np.array([0.3, -0.5, 1.1]), np.array([0.2, 0.0, -0.1])
    out = spin(src, 2.0).resample(dst)
    m = math.floor(2.0 * dst + 1e-9) + 1
    t = np.arange(m) / dst
    assert out.fps == dst and out.num_frames == m
    np.testing.assert_allclose(out.times, t, atol=1e-12)
    np.testing.assert_allclose(out.T_cam_obj[:, :3, :3], _rotations.exp(t[:, None] * w), atol=1e-9)
    np.testing.assert_allclose(out.T_cam_obj[:, :3, 3], t[:, None] * v, atol=1e-12)
    np.testing.assert_allclose(out.hands[:, :, 0], np.stack([t[:, None] * v] * 2, 1), atol=1e-12)
    assert "rate" in out.provenance and f"{src:g} Hz resampled to {dst:g} Hz" in out.notes[-1]


def test_slerp_takes_the_shorter_arc_as_quaternions_do():
    # 170° apart about z, given as 190° the other way: the slerp halfway is at 85°, as
    # scipy's (x, y, z, w) Slerp of the same two rotations.
    from scipy.spatial.transform import Slerp

    tr = spin(1.0, 1.0, w=(0.0, 0.0, 0.0), v=(0, 0, 0))
    tr.T_cam_obj[1, :3, :3] = _rotations.exp(np.array([0.0, 0.0, -math.radians(190)]))
    out = tr.resample(2.0)
    key = Rotation.from_matrix(tr.T_cam_obj[:, :3, :3])
    ref = Slerp([0.0, 1.0], key)([0.5]).as_matrix()[0]
    np.testing.assert_allclose(out.T_cam_obj[1, :3, :3], ref, atol=1e-12)
    q = Rotation.from_matrix(out.T_cam_obj[1, :3, :3]).as_quat()
    assert abs(q[3]) == pytest.approx(math.cos(math.radians(85) / 2))


def test_resampling_leaves_gaps_missing_and_takes_the_nearest_validity():
    tr = spin(10.0, 3.0)
    tr.hand_valid[5:8, 0] = False  # left hand missing at 0.5–0.7 s
    tr.hand_valid[20, 1] = False
    tr.pose_valid[3] = False
    out = tr.resample(30.0)
    u = np.arange(out.num_frames) / 3  # source frame of each 30 Hz frame
    left_gap = (u > 4) & (u < 8)  # a neighbour in 5..7
    right_gap = (u > 19) & (u < 21)
    np.testing.assert_array_equal(~out.hand_valid[:, 0], left_gap)
    np.testing.assert_array_equal(~out.hand_valid[:, 1], right_gap)
    assert np.isnan(out.hands[left_gap, 0]).all() and np.isfinite(out.hands[~left_gap, 0]).all()
    np.testing.assert_array_equal(np.flatnonzero(~out.pose_valid), [8, 9, 10])  # nearest is 3
    np.testing.assert_allclose(out.confidence, tr.confidence[np.floor(u + 0.5).astype(int)])
    # At 120 -> 30 Hz only every fourth frame counts: a one-frame dropout between is skipped.
    tr = spin(120.0, 1.0)
    tr.hand_valid[41, 0] = tr.hand_valid[40, 1] = False
    out = tr.resample(30.0)
    assert out.hand_valid[:, 0].all() and np.flatnonzero(~out.hand_valid[:, 1]).tolist() == [10]
    with pytest.raises(InvalidInputError, match="fps"):
        tr.resample(0.0)


def test_a_30_hz_track_inside_its_window_comes_out_unchanged(tmp_path):
    # Lifted at 0.4 s (within the lead), down at 1.2 s and held: the tail reaches past the end.
    tr = recording(fps=30.0, duration=1.6, up=(0.4, 0.8), down=(0.8, 1.2), far=0.0, retreat=9.0)
    out = window.prepare(tr)
    assert window.control_fps() == 30.0 and out.fps == 30.0
    for k in ("hands_cam", "hand_valid", "T_cam_obj", "pose_valid", "confidence", "vertices"):
        np.testing.assert_array_equal(getattr(out, k), getattr(tr, k), err_msg=k)
    assert out.provenance["rate"] == "30 Hz, the recording's own"
    assert out.provenance["window"].startswith("0.00–1.60 s of the recording (0.00–1.60 s)")
    # Already windowed: prepared again (a saved track given to `dexman train`), nothing changes.
    out.save(tmp_path / "t")
    back = HandObjectTrack.load(tmp_path / "t")
    again = window.prepare(back)
    np.testing.assert_array_equal(again.T_cam_obj, tr.T_cam_obj)
    np.testing.assert_array_equal(back.times, tr.times)
    assert again.notes == out.notes


def test_the_perceive_stage_cuts_a_mocap_file_and_brings_it_to_30_hz(tmp_path):
    tr = recording(duration=6.0)  # 120 Hz, the hand from 0.5 m away
    hands = np.where(tr.hand_valid[..., None, None], tr.hands, np.nan)
    np.savez(tmp_path / "take.npz", hands=hands, object_vertices=tr.vertices,
             object_faces=tr.faces, object_poses=tr.object_poses, fps=120.0,
             table_height=0.75)  # fmt: skip
    demo = load_demo(tmp_path / "take.npz")
    ctx = stages.Context(demo, stages.PipelineConfig(), tmp_path / "track")
    out = stages.perceive.run(ctx)
    # Frames 88-497 at 120 Hz (0.733-4.142 s) -> 103 frames at 30 Hz from 0.733 s.
    assert out.fps == 30.0 and out.num_frames == 103
    np.testing.assert_allclose(out.times, 88 / 120 + np.arange(103) / 30, atol=1e-12)
    np.testing.assert_allclose(out.object_poses, tr.object_poses[88:498:4], atol=1e-12)
    assert out.object_poses[0, 2, 3] == pytest.approx(0.78)  # the scene's start: on the table
    assert out.provenance["window"].startswith("0.73–4.14 s of the recording (0.00–6.00 s)")
    assert out.provenance["rate"].startswith("120 Hz resampled to 30 Hz")
    assert any(n.startswith("window: 0.73–4.14 s") for n in out.notes)
    assert out.hand_valid[:, 1].all() and not out.hand_valid[:, 0].any()
    # The whole recording when the window is switched off, still at 30 Hz.
    cfg = stages.PipelineConfig(window=WindowConfig(enabled=False))
    whole = stages.perceive.run(stages.Context(demo, cfg, tmp_path / "whole"))
    assert whole.fps == 30.0 and whole.num_frames == 181
    out.save(tmp_path / "track")
    back = HandObjectTrack.load(tmp_path / "track")
    assert back.provenance == out.provenance
    np.testing.assert_array_equal(back.times, out.times)
