"""The pipeline's stages: their artifacts round-trip, the placement is applied in one place,
the config hash is stable, and the robot choice reaches every stage."""

from __future__ import annotations

import re

import numpy as np
import pytest

from dexman import perception, robot, stages
from dexman.errors import InvalidInputError
from dexman.sources import load_demo, synthetic
from dexman.stages.evaluate import Evaluation
from dexman.stages.scene import PlacedScene
from dexman.stages.train import TrainedRun

SMALL = dict(frames=30, image_size=(120, 160))


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory):
    return synthetic.generate(synthetic.SynthSpec(**SMALL), tmp_path_factory.mktemp("d") / "box")


@pytest.fixture(scope="module")
def track(demo_dir):
    return perception.perceive(load_demo(demo_dir))


def test_the_stages_form_the_pipeline_in_order():
    assert stages.stage_names() == ("perceive", "scene", "retarget", "train", "evaluate")
    seen = set()
    for s in stages.STAGES:
        assert set(s.inputs) <= seen, f"{s.name} takes a later stage's artifact"
        assert callable(s.artifact.save) and callable(s.artifact.load)
        seen.add(s.name)
    assert len({s.folder for s in stages.STAGES}) == len(stages.STAGES)


def test_the_placed_scene_carries_its_correction_and_round_trips(track, tmp_path):
    placed = stages.scene.place(track, seed=3)
    C = placed.correction
    assert np.allclose(C[:3, :3].T @ C[:3, :3], np.eye(3), atol=1e-12)
    # The object starts at the placed pose, and the whole demo moves with it.
    assert np.allclose(placed.object_poses(track)[0], placed.scene.objects[0].pose, atol=1e-12)
    hands = placed.hands(track)
    ok = track.hand_valid
    assert np.allclose(hands[ok], track.hands[ok] @ C[:3, :3].T + C[:3, 3], atol=1e-12)
    assert np.isnan(hands[~ok]).all()
    assert np.allclose(placed.camera(track), C @ track.T_sim_cam)
    placed.save(tmp_path / "scene")
    back = PlacedScene.load(tmp_path / "scene")
    np.testing.assert_array_equal(back.correction, C)
    assert back.scene.robot == placed.scene.robot
    np.testing.assert_array_equal(back.scene.objects[0].pose, placed.scene.objects[0].pose)
    # The collision shape as simulated is recorded (a synthetic box: its own hull).
    assert placed.collision["kind"] == "hull" and placed.collision["parts"] == 1
    assert "convex hull" in placed.collision["note"] and back.collision == placed.collision
    # A scene cached before the placement file (correction.npy beside it) still loads.
    (tmp_path / "scene" / "placement.json").unlink()
    np.save(tmp_path / "scene" / "correction.npy", C)
    np.testing.assert_array_equal(PlacedScene.load(tmp_path / "scene").correction, C)
    (tmp_path / "scene" / "correction.npy").unlink()
    with pytest.raises(InvalidInputError, match="PlacedScene"):
        PlacedScene.load(tmp_path / "scene")


def test_an_evaluation_round_trips_with_its_columns_in_order(tmp_path):
    rng = np.random.default_rng(0)
    eps = [
        {"observation.state": rng.normal(size=(5, 58)), "action": rng.normal(size=(5, 58)),
         "next.done": np.arange(5) == 4, "reference.human_valid": rng.random((5, 2)) > 0.5},
        {"observation.state": rng.normal(size=(3, 58)), "action": rng.normal(size=(3, 58)),
         "next.done": np.arange(3) == 2, "reference.human_valid": np.ones((3, 2), bool)},
    ]  # fmt: skip
    meta = [{"success": True, "E_t": 0.01, "E_r": 0.1, "mask_iou": None}] * 2
    info = {"task": "lift", "fps": 30.0, "camera": None, "joint_names": ["a"] * 58}
    ev = Evaluation({"success_rate": 2 / 3, "E_t": 0.01}, eps, meta, info, rng.normal(size=(8, 3)),
                    np.array([[0, 1, 2]]))  # fmt: skip
    ev.save(tmp_path / "evaluation")
    back = Evaluation.load(tmp_path / "evaluation")
    assert back.metrics == ev.metrics and back.episode_meta == meta and back.info == info
    for a, b in zip(ev.episodes, back.episodes, strict=True):
        assert list(a) == list(b)
        for k in a:
            assert a[k].dtype == b[k].dtype
            np.testing.assert_array_equal(a[k], b[k])
    np.testing.assert_array_equal(back.vertices, ev.vertices)
    with pytest.raises(InvalidInputError, match="Evaluation"):
        Evaluation.load(tmp_path / "nothing")


def test_a_trained_run_is_saved_in_its_run_folder_only(tmp_path):
    run = TrainedRun(tmp_path / "run", {"update": 3})
    (tmp_path / "run").mkdir()
    with pytest.raises(InvalidInputError, match="run folder"):
        run.save(tmp_path / "elsewhere")
    run.save(tmp_path / "run")
    with pytest.raises(InvalidInputError, match="checkpoint"):
        TrainedRun.load(tmp_path / "run")
    (tmp_path / "run" / "checkpoint.pt").write_bytes(b"")
    assert TrainedRun.load(tmp_path / "run").last == {"update": 3}


def test_the_config_hash_is_stable_and_follows_every_setting():
    cfg = stages.PipelineConfig()
    # The hash names existing stage caches and tags written episodes: it changes only when a
    # setting is added or changed (update it then), never by itself.
    assert cfg.hash() == "b612718063e9"
    assert stages.config.PRESETS["demo"].hash() == "d290f50462d1"  # 48 updates
    again = stages.PipelineConfig.from_dict(cfg.to_dict())
    assert again == cfg and again.hash() == cfg.hash()
    for change in ({"seed": 1}, {"rollouts": 3}, {"place": False}, {"robot": "x.xml"},
                   {"perception": {"icp_iterations": 5}}, {"perception": {"depth": "x"}},
                   {"train": {"updates": 2}}):  # fmt: skip
        assert stages.PipelineConfig.from_dict(cfg.to_dict() | change).hash() != cfg.hash()
    with pytest.raises(InvalidInputError, match="robot"):
        stages.PipelineConfig(robot="")


def test_the_robot_choice_reaches_every_stage(demo_dir, track, tmp_path, monkeypatch):
    # The same robot with its pelvis 10 cm higher, given by path.
    src = robot.load(robot.DEFAULT_ROBOT).mjcf_path.read_text()
    text, n = re.subn('<body name="pelvis" pos="0 0 0.793"', '<body name="pelvis" pos="0 0 0.893"',
                      src)  # fmt: skip
    assert n == 1
    path = tmp_path / "tall.xml"
    path.write_text(text)
    assert robot.load(path).pelvis() == pytest.approx([0, 0, 0.893])
    cfg = stages.PipelineConfig(robot=str(path))
    demo = load_demo(demo_dir)
    # Perception puts the person's pelvis at the robot's: the whole scene 10 cm higher.
    tall = stages.perceive.run(stages.Context(demo, cfg, tmp_path / "track"))
    ok = track.hand_valid
    np.testing.assert_allclose(tall.hands[ok], track.hands[ok] + [0, 0, 0.1], atol=1e-9)
    assert tall.table_height == pytest.approx(track.table_height + 0.1, abs=1e-9)
    placed = stages.scene.run(stages.Context(demo, cfg, tmp_path / "scene"), tall)
    assert placed.scene.robot == str(path)
    seen = {}

    def retarget(hands, **kw):
        seen.update(kw)
        raise RuntimeError("stop here")  # the neural IK of another description would train

    monkeypatch.setattr(stages.retarget.retarget_mod, "retarget", retarget)
    with pytest.raises(RuntimeError, match="stop here"):
        stages.retarget.run(stages.Context(demo, cfg, tmp_path / "ref"), tall, placed)
    assert seen["robot"] == str(path)


def test_an_episode_step_shows_the_recording_frame_at_its_time():
    from dexman.render import recording_frame

    # A window from 2 s of a 30 Hz recording, resampled to 30 Hz: step 0 is frame 60.
    times = [2.0 + k / 30 for k in range(10)]
    assert [recording_frame(k, times, 30.0, 300) for k in (0, 1, 9)] == [60, 61, 69]
    # A 120 Hz recording's step at 2.5 s is its frame 300; clipped to the recording.
    assert recording_frame(0, [2.5], 120.0, 1000) == 300
    assert recording_frame(0, [2.5], 120.0, 100) == 99
    # Without the times (episodes written before they were recorded): the step itself.
    assert recording_frame(4, None, 30.0, 300) == 4
    assert recording_frame(4, times[:2], 30.0, 300) == 4
