"""The arms' reach: the test of a wrist target against the arm's geometry, the placement of a
demo where the robot reaches it, and the refusal of a demo that stays out of reach, with its
span named, in the scene stage, the retarget stage and curate's report."""

from __future__ import annotations

import json
import re
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh

from dexman import curate, reach, robot, stages
from dexman.errors import DemoError, InvalidInputError, OutOfReachError
from dexman.neural_ik import NeuralIK, NeuralIKConfig
from dexman.perception.track import HandObjectTrack
from dexman.retarget import retarget
from dexman.sources import load_demo
from dexman.sources.synthetic.hand import grasp

FPS = 30.0
SAMPLES = Path(__file__).parent.parent / "datasets" / "samples"

# The right arm of robots/g1_shadow.xml, by hand: the shoulder pitch joint sits at the sum of
# the pelvis, torso and shoulder-pitch body offsets (its joint at the body's origin), and the
# arm's length is the sum of the lengths of the body offsets down to the wrist site.
SHOULDER = np.sum([(0, 0, 0.793), (-0.0039635, 0, 0.044), (0.0039563, -0.10021, 0.24778)], 0)
LINKS = [(0, -0.038, -0.013831), (0, -0.00624, -0.1032), (0.015783, 0, -0.080518),
         (0.1, -0.00188791, -0.01), (0.038, 0, 0), (0.046, 0, 0), (0.045, 0, 0)]  # fmt: skip
LENGTH = float(sum(np.linalg.norm(v) for v in LINKS))


@pytest.fixture(scope="module")
def g1():
    return robot.load("g1_shadow")


def _smooth(u):
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3 - 2 * u)


def write_demo(path: Path, height, *, shift=(0.0, 0.0), xy=(0.33, -0.15)) -> Path:
    """A mocap npz at 30 Hz: the right hand reaches for a 6 cm box on the table (top at 0.75 m),
    grasps it, carries it ``height (T,)`` metres above its rest, lets go and withdraws; the
    whole demo shifted by ``shift`` (x, y) metres. The left hand is never seen (NaN)."""
    box = trimesh.creation.box(extents=(0.06, 0.06, 0.06))
    v, f = np.asarray(box.vertices), np.asarray(box.faces, np.int64)
    opened, closed = grasp(v, f, "right", 0.0)  # keypoints in the box's frame
    height = np.asarray(height, float)
    n = len(height)
    t = np.arange(n) / FPS
    end = t[-1]
    close = _smooth((t - 1.5) / 0.5) * (1 - _smooth((t - (end - 1.5)) / 0.5))
    near = _smooth(t / 1.5) * (1 - _smooth((t - (end - 1.0)) / 1.0))
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, 3] = [xy[0] + shift[0], xy[1] + shift[1], 0.78]
    poses[:, 2, 3] += height
    hands = np.full((n, 2, 21, 3), np.nan)
    for i in range(n):
        kp = opened + close[i] * (closed - opened) + (1 - near[i]) * np.array([-0.05, 0, 0.14])
        hands[i, 1] = kp + poses[i, :3, 3]
    np.savez(path, hands=hands, object_vertices=v, object_faces=f, object_poses=poses,
             fps=FPS, table_height=0.75)  # fmt: skip
    return path


def lift(n: int = 300, top: float = 0.12, up: float = 3.0, hold: float = 3.0, ramp: float = 1.0):
    """``(n,)`` heights: rise to ``top`` metres over ``ramp`` seconds from ``up`` seconds, hold
    for ``hold`` seconds, come down as it rose."""
    t = np.arange(n) / FPS
    return top * (_smooth((t - up) / ramp) - _smooth((t - (up + ramp + hold)) / ramp))


def track_of(path: Path) -> HandObjectTrack:
    return HandObjectTrack.from_mocap(load_demo(path))


def context(path: Path, tmp: Path, **config) -> stages.Context:
    return stages.Context(load_demo(path), stages.PipelineConfig(**config), tmp)


# ------------------------------------------------------------------------- the reach test


def test_the_arm_is_read_from_the_description(g1):
    left, right = reach.arms(g1)
    assert (left.side, right.side) == ("left", "right")
    np.testing.assert_allclose(right.shoulder, SHOULDER, atol=1e-9)
    assert right.length == pytest.approx(LENGTH, abs=1e-9)
    assert left.length == pytest.approx(LENGTH, abs=1e-9)  # the mirror image
    lo, hi = reach.trunk_footprint(g1)
    assert lo[0] < 0 < hi[0] and lo[1] < 0 < hi[1] and hi[0] < 0.2


def test_a_target_inside_and_one_outside_the_reach(g1):
    q = g1.neutral()
    arm = g1.arm_joints("right")
    q[arm[[0, 3]]] = [-0.6, 0.8]  # shoulder pitch forward, elbow bent
    inside = g1.wrist_poses(q)  # (2, 4, 4): a pose the right arm takes
    u = np.array([0.8, -0.3, -0.4]) / np.linalg.norm([0.8, -0.3, -0.4])
    outside = inside.copy()
    outside[1, :3, 3] = SHOULDER + (LENGTH + 0.1) * u  # 10 cm beyond the arm's length
    targets = np.stack([inside, outside])
    res = reach.reach(targets, g1, used=[False, True])
    assert res.reached.tolist() == [[True, True], [True, False]]
    assert res.miss[0, 1] < 1e-3 and res.miss[:, 0].tolist() == [0, 0]
    assert 0.1 - 1e-9 <= res.miss[1, 1] < 0.15
    # Positions alone: the bound of the arm's length, exactly.
    pos = reach.reach(targets[..., :3, 3], g1, used=[False, True])
    assert pos.q is None and pos.reached[:, 1].tolist() == [True, False]
    assert pos.miss[1, 1] == pytest.approx(0.1, abs=1e-9) and pos.miss[0, 1] == 0
    with pytest.raises(InvalidInputError, match="targets"):
        reach.reach(targets[:, :1], g1)
    with pytest.raises(InvalidInputError, match="targets"):
        reach.reach(np.full_like(targets, np.nan), g1)


def test_the_reach_config_is_validated_and_read_back():
    for bad, match in (({"grid": 4}, "reach.grid"), ({"tolerance": 0}, "reach.tolerance"),
                       ({"max_span": -1.0}, "reach.max_span"), ({"place": 1}, "reach.place"),
                       ({"yaw": 4.0}, "reach.yaw")):  # fmt: skip
        with pytest.raises(InvalidInputError, match=match):
            reach.ReachConfig(**bad)
    cfg = stages.PipelineConfig(reach=reach.ReachConfig(max_span=None, shift=0.3))
    again = stages.PipelineConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert again == cfg and isinstance(again.reach, reach.ReachConfig)
    assert again.hash() == cfg.hash() != stages.PipelineConfig().hash()
    with pytest.raises(InvalidInputError, match="config"):
        stages.PipelineConfig.from_dict({"reach": {"reach_far": 1}})


# ------------------------------------------------------------------------- placement


def test_a_demo_shifted_out_of_reach_is_placed_back(tmp_path, g1, capsys):
    path = write_demo(tmp_path / "far.npz", lift(), shift=(0.4, 0.0))
    track = track_of(path)
    t0 = time.perf_counter()
    placed = stages.scene.run(context(path, tmp_path / "scene"), track)
    seconds = time.perf_counter() - t0
    with capsys.disabled():
        print(f"\nscene stage, {track.num_frames} frames placed for reach: {seconds:.2f} s")
    info = placed.reach
    assert info["moved"] and info["reached_before"] < 0.3 and info["reached_after"] > 0.99
    # The correction is a yaw about the vertical and a translation.
    C = placed.correction
    np.testing.assert_allclose(C[2, :3], [0, 0, 1], atol=1e-3)
    np.testing.assert_allclose(C[:3, 2], [0, 0, 1], atol=1e-3)
    assert np.arctan2(C[1, 0], C[0, 0]) == pytest.approx(info["yaw"], abs=1e-3)
    assert np.hypot(*info["shift"]) > 0.3 and abs(C[2, 3]) < 0.01
    # The object stays on the table top and in front of the robot.
    table = placed.scene.table
    xy = (track.vertices @ placed.scene.objects[0].pose[:3, :3].T)[:, :2]
    xy = xy + placed.scene.objects[0].pose[:2, 3]
    assert (np.abs(xy - table.center) <= np.array(table.size) / 2 - 0.03 + 1e-6).all()
    assert xy[:, 0].min() > reach.trunk_footprint(g1)[1][0]
    # The robot reaches the placed wrists by its own IK.
    moved = stages.scene.PlacedScene(placed.scene, C).hands(track)
    targets = reach.DemoReach(moved, placed.object_poses(track), track.vertices, track.faces,
                              FPS, g1, reach.ReachConfig()).reach()  # fmt: skip
    assert targets.reached.all()
    # The placement is recorded.
    placed.save(tmp_path / "scene")
    meta = json.loads((tmp_path / "scene" / "placement.json").read_text())
    assert meta["reach"]["shift"] == info["shift"] and meta["reach"]["yaw"] == info["yaw"]
    assert stages.scene.PlacedScene.load(tmp_path / "scene").reach == info
    # Placed as given, it is refused; without the refusal it stays where it is.
    with pytest.raises(OutOfReachError, match="the right wrist is"):
        stages.scene.place(track, reach=reach.ReachConfig(place=False))
    kept = stages.scene.place(track, reach=reach.ReachConfig(place=False, max_span=None))
    np.testing.assert_array_equal(kept.correction, stages.scene.place(track).correction)


def test_the_bundled_samples_stay_where_they_are(tmp_path):
    for name in ("box_lift", "cylinder_lift", "two_hand_lift"):
        ctx = stages.Context(load_demo(SAMPLES / name), stages.PipelineConfig(), tmp_path / name)
        track = stages.perceive.run(ctx)
        placed = stages.scene.run(ctx, track)
        np.testing.assert_array_equal(placed.correction, stages.scene.place(track).correction)
        assert not placed.reach["moved"] and placed.reach["reached_after"] == 1.0, name


# ------------------------------------------------------------------------- refusal


def _span(message: str) -> tuple[float, float, float]:
    m = re.search(r"the right wrist is ([\d.]+) m out of reach from ([\d.]+) s to ([\d.]+) s",
                  message)  # fmt: skip
    assert m, message
    return float(m[1]), float(m[2]), float(m[3])


def test_a_demo_raised_beyond_reach_is_refused_naming_the_span(tmp_path, g1):
    # Raised 0.9 m over the table in 0.1 s, held there 1.5 s: out of reach wherever it stands.
    height = lift(top=0.9, up=3.0, hold=1.5, ramp=0.1)
    path = write_demo(tmp_path / "high.npz", height)
    track = track_of(path)
    t0 = time.perf_counter()
    with pytest.raises(OutOfReachError) as err:
        stages.scene.run(context(path, tmp_path / "scene"), track)
    assert time.perf_counter() - t0 < 30
    assert isinstance(err.value, DemoError) and str(path) in str(err.value)
    miss, start, stop = _span(str(err.value))
    # Where it would stand: the same placement with the refusal off.
    free = stages.scene.place(track, reach=reach.ReachConfig(max_span=None))
    wrist = free.hands(track)[:, 1, 0]
    out = np.flatnonzero(np.linalg.norm(wrist - SHOULDER, axis=-1) > LENGTH + 0.03)
    assert abs(start - out[0] / FPS) <= 1 / FPS + 1e-9
    assert abs(stop - out[-1] / FPS) <= 1 / FPS + 1e-9
    assert stop - start == pytest.approx(1.5 + 0.1, abs=0.15)
    beyond = np.linalg.norm(wrist - SHOULDER, axis=-1).max() - LENGTH
    assert beyond - 0.01 <= miss <= beyond + 0.1
    # A tolerated span longer than it lets it through.
    stages.scene.place(track, reach=reach.ReachConfig(max_span=2.0))


def test_the_retarget_stage_refuses_what_its_ik_leaves_out_of_reach(tmp_path, g1):
    path = write_demo(tmp_path / "high.npz", lift(top=0.9, up=3.0, hold=1.5, ramp=0.1))
    track = track_of(path)
    cfg = reach.ReachConfig(max_span=None)  # let it through the scene stage
    placed = stages.scene.place(track, reach=cfg)
    tiny = NeuralIKConfig(samples=10_000, epochs=2)
    nets = {s: NeuralIK.train(g1, s, tiny) for s in g1.hands}
    ref = retarget(placed.hands(track), fps=FPS, robot=g1, neural_ik=nets)
    stages.retarget.check_reach(ref, track, placed, cfg)  # nothing refused when told so
    with pytest.raises(OutOfReachError) as err:
        stages.retarget.check_reach(ref, track, placed, reach.ReachConfig(), "high.npz: ")
    miss, start, stop = _span(str(err.value))
    assert str(err.value).startswith("high.npz: the right wrist is")
    assert miss > 0.15 and 2.9 <= start < stop <= 4.8
    # A demo in reach passes the same check.
    low = write_demo(tmp_path / "low.npz", lift())
    track = track_of(low)
    placed = stages.scene.place(track, reach=reach.ReachConfig())
    ref = retarget(placed.hands(track), fps=FPS, robot=g1, neural_ik=nets)
    stages.retarget.check_reach(ref, track, placed, reach.ReachConfig())


def test_curate_reports_the_refusal(tmp_path):
    demos = tmp_path / "demos"
    demos.mkdir()
    write_demo(demos / "high.npz", lift(top=0.9, up=3.0, hold=1.5, ramp=0.1))
    cfg = curate.CurateConfig.from_dict({"train": {"num_envs": 4, "updates": 1}, "rollouts": 1})
    t0 = time.perf_counter()
    report = curate.curate(demos, tmp_path / "out", cfg, log=lambda m: None)
    assert time.perf_counter() - t0 < 60
    saved = json.loads((tmp_path / "out" / "report.json").read_text())
    for rows in (report["rows"], saved["rows"]):
        (row,) = rows
        assert row["error"].startswith("scene: ") and row["stage"] == "perceive"
        assert re.search(r"the right wrist is [\d.]+ m out of reach from [\d.]+ s to", row["error"])


def test_the_helpers_check_their_input(g1):
    with pytest.raises(InvalidInputError, match="used"):
        reach.reach(np.tile(np.eye(4), (3, 2, 1, 1)), g1, used=[True])
    spans = reach.out_of_reach_spans(np.array([[0.1], [0.2], [0.0], [0.3]]),
                                     np.array([[True], [True], [False], [True]]))  # fmt: skip
    assert spans == [(0, 0, 1, 0.2), (0, 3, 3, 0.3)]
    # 10 frames at 10 Hz: the left wrist out from frame 2 to 6 (0.5 s), 1 m at most.
    miss = np.zeros((10, 2))
    miss[2:7, 0] = [0.2, 0.5, 1.0, 0.4, 0.1]
    cfg = reach.ReachConfig(max_span=0.45)
    times = 7.0 + np.arange(10) / 10  # cut from a recording at 7 s
    with pytest.raises(OutOfReachError) as err:
        reach.refuse(miss, np.ones((10, 2), bool), 10.0, ("left", "right"), cfg, "d: ", "", times)
    assert str(err.value).startswith("d: the left wrist is 1.00 m out of reach from 0.20 s to "
                                     "0.60 s (7.20–7.60 s of the recording) (")  # fmt: skip
    reach.refuse(
        miss, np.ones((10, 2), bool), 10.0, ("left", "right"), reach.ReachConfig(max_span=0.5)
    )
    relevant = np.ones((10, 2), bool)
    relevant[4] = False  # the frames that matter split it: neither part is long enough
    reach.refuse(miss, relevant, 10.0, ("left", "right"), cfg)
    M = reach.yaw_shift([1.0, 2.0, 3.0], 0.1, -0.2, np.pi / 2)
    np.testing.assert_allclose(M @ [1.0, 2.0, 3.0, 1.0], [1.1, 1.8, 3.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(M @ [2.0, 2.0, 3.0, 1.0], [1.1, 2.8, 3.0, 1.0], atol=1e-12)
