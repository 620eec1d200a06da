"""Bad input and faults (the third round): each case fails with an error naming what is wrong,
returns nothing wrong and hangs nowhere."""

from __future__ import annotations

import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from dexman import cli, curate
from dexman.errors import DexmanError, InvalidInputError
from dexman.sources import synthetic


@pytest.fixture(scope="module")
def videos(tmp_path_factory):
    root = tmp_path_factory.mktemp("videos")
    spec = synthetic.SynthSpec(name="rest", frames=20, image_size=(48, 64), lift=0.0,
                               move=(0.0, 0.0), turn=0.0)  # fmt: skip
    synthetic.generate(spec, root / "rest", seed=0)
    return root


@pytest.mark.parametrize("flags, says", [
    (["--workers", "0"], "--workers: must be > 0"),
    (["--workers", "-1"], "--workers: must be > 0"),
    (["--workers", "two"], "--workers: not a number"),
    (["--ray-timeout", "0"], "--ray-timeout: must be > 0"),
])  # fmt: skip
def test_the_command_lines_numbers_are_bounded(videos, tmp_path, flags, says, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["curate", "--videos", str(videos), "--out", str(tmp_path / "o"), *flags])
    assert exc.value.code == 2 and says in capsys.readouterr().err


@pytest.mark.parametrize("flags, says", [
    (["--cameras", ""], "--cameras: view names"),
    (["--cameras", "head,,"], "--cameras: view names"),
    (["--image-size", "30000x30000"], "in [16, 4096]"),
    (["--image-size", "4096x4096"], "exceed"),
])  # fmt: skip
def test_views_that_cannot_be_made_are_refused_before_any_work(videos, tmp_path, flags, says,
                                                              capsys):  # fmt: skip
    out = tmp_path / "o"
    assert cli.main(["curate", "--videos", str(videos), "--out", str(out), *flags]) == 2
    assert says in capsys.readouterr().err
    assert not (out / ".work").exists()


def test_workers_are_checked_by_the_api_too(videos, tmp_path):
    for bad in (0, -1, 1.5):
        with pytest.raises(InvalidInputError, match="workers"):
            curate.curate(videos, tmp_path / "o", workers=bad)


def test_a_ray_address_where_nothing_listens_is_named_at_once(videos, tmp_path):
    pytest.importorskip("ray")
    t0 = time.monotonic()
    with pytest.raises(DexmanError, match=r"--address 127\.0\.0\.1:1: no Ray cluster"):
        curate.curate(videos, tmp_path / "o", executor="ray", address="127.0.0.1:1",
                      ray_timeout=5)  # fmt: skip
    assert time.monotonic() - t0 < 5 + 20


def test_a_ray_address_that_is_not_ray_fails_within_the_timeout(videos, tmp_path):
    """Something listens there but never answers as Ray: ``ray.init`` would wait on."""
    pytest.importorskip("ray")
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen()
    port = server.getsockname()[1]
    t0 = time.monotonic()
    try:
        p = subprocess.run(
            [sys.executable, "-m", "dexman.cli", "curate", "--videos", str(videos), "--out",
             str(tmp_path / "o"), "--executor", "ray", "--address", f"127.0.0.1:{port}",
             "--ray-timeout", "5"],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
    finally:
        server.close()
    assert p.returncode == 2, p.stderr[-2000:]
    assert f"--address 127.0.0.1:{port}: no Ray cluster answered within 5 s" in p.stderr
    assert time.monotonic() - t0 < 120


# ------------------------------------------------------------------ files of a demo, a dataset


@pytest.fixture
def demo_copy(videos, tmp_path):
    import shutil

    d = tmp_path / "demo"
    shutil.copytree(videos / "rest", d)
    return d


@pytest.mark.parametrize("what", ["task.txt", "box.json", "frame", "mask"])
def test_a_demo_file_that_leaves_the_demo_folder_is_refused(demo_copy, tmp_path, what):
    from dexman.sources import load_demo
    from dexman.stages.evaluate import task_text

    outside = tmp_path / "secret.txt"
    outside.write_text("root:x:0:0\n")
    if what == "task.txt":
        (demo_copy / "task.txt").unlink(missing_ok=True)
        (demo_copy / "task.txt").symlink_to(outside)
    elif what == "box.json":
        (demo_copy / "box.json").symlink_to(outside)
    elif what == "frame":
        frame = sorted((demo_copy / "frames").iterdir())[3]
        moved = tmp_path / frame.name
        frame.rename(moved)
        frame.symlink_to(moved)
    else:
        (demo_copy / "masks").mkdir(exist_ok=True)
        mask = demo_copy / "masks" / "000000.png"
        mask.unlink(missing_ok=True)
        mask.symlink_to(outside)
    with pytest.raises(DexmanError, match="leaves the demo folder"):
        demo = load_demo(demo_copy)
        task_text(demo, None)


def test_a_link_inside_the_demo_folder_is_read(demo_copy):
    from dexman.sources import load_demo
    from dexman.stages.evaluate import task_text

    (demo_copy / "words.txt").write_text("lift the box gently\n")
    (demo_copy / "task.txt").unlink(missing_ok=True)
    (demo_copy / "task.txt").symlink_to("words.txt")
    assert task_text(load_demo(demo_copy), None) == "lift the box gently"


def test_frames_of_mixed_sizes_are_named(demo_copy):
    import cv2

    from dexman.sources import DemoError, load_demo

    frame = sorted((demo_copy / "frames").iterdir())[5]
    cv2.imwrite(str(frame), np.zeros((30, 40, 3), np.uint8))
    demo = load_demo(demo_copy)
    with pytest.raises(DemoError, match=rf"{frame.name}: .*\(30, 40\).*frame 5"):
        demo.read_frames()


def test_a_mocap_mesh_without_faces_is_refused_at_load(tmp_path):
    from dexman.sources import DemoError, load_demo

    T = 20
    hands = np.zeros((T, 2, 21, 3))
    poses = np.tile(np.eye(4), (T, 1, 1))
    v = np.random.default_rng(0).normal(size=(8, 3))
    for faces, says in ((np.zeros((0, 3), np.int64), "faces"),
                        (np.array([[0, 1, 99]]), "faces index vertices"),
                        (np.zeros((4, 2), np.int64), "faces")):  # fmt: skip
        p = tmp_path / "m.npz"
        np.savez(p, hands=hands, object_vertices=v, object_faces=faces, object_poses=poses)
        with pytest.raises(DemoError, match=says):
            load_demo(p)


@pytest.mark.parametrize("kind", ["video", "mocap"])
def test_a_specs_mesh_path_is_found_beside_the_spec(tmp_path, monkeypatch, kind):
    import json

    import trimesh

    from dexman import cli

    specs = tmp_path / "specs"
    specs.mkdir()
    trimesh.creation.box(extents=(0.05, 0.06, 0.08)).export(specs / "thing.obj")
    spec = {"name": "thing", "object": "thing.obj"}
    if kind == "mocap":
        spec |= {"kind": "lift", "size": [0.05, 0.06, 0.08]}
    else:
        spec |= {"frames": 20, "image_size": [48, 64], "size": [0.05, 0.06, 0.08]}
    (specs / "s.json").write_text(json.dumps(spec))
    elsewhere = tmp_path / "cwd"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    assert cli.main(["synth", str(specs / "s.json"), "--out", str(tmp_path / "out")]) == 0
    # A path beside the working directory but not beside the spec is not taken from there.
    (specs / "thing.obj").rename(elsewhere / "thing.obj")
    assert cli.main(["synth", str(specs / "s.json"), "--out", str(tmp_path / "out2")]) == 2


def test_render_reads_no_asset_outside_the_dataset(tmp_path):
    from dexman import datasets, render

    root = tmp_path / "ds"
    w = datasets.DatasetWriter(root, 30)
    frames = {"observation.state": np.zeros((3, 4)), "observation.object_pose": np.zeros((3, 7))}
    w.add_episode(frames, "t", {"object_mesh": "../outside.obj"})
    (tmp_path / "outside.obj").write_text("v 0 0 0\n")
    with pytest.raises(DexmanError, match="outside the dataset"):
        render.render_episode(datasets.load(root), 0, tmp_path / "x.mp4")
    assert any("outside the dataset" in p for p in datasets.check(root))


# ------------------------------------------------------------------ settings


@pytest.mark.parametrize("config, says", [
    ([1, 2], "config: a JSON object of settings, got list"),
    (None, "config: a JSON object of settings, got null"),
    ({"place": "no"}, "place: true or false, got str 'no'"),
    ({"seed": "zero"}, "seed: an integer, got str 'zero'"),
    ({"seed": True}, "seed: an integer, got bool"),
    ({"rollouts": 2.5}, "rollouts: an integer"),
    ({"train": {"task": {"lookahead": "10"}}}, "train.task.lookahead: an integer"),
    ({"train": {"ppo": {"hidden": [256, "x"]}}}, r"train.ppo.hidden\[1\]: an integer"),
    ({"train": {"budget": None}}, "train.budget: a JSON object of settings, got null"),
    ({"train": {"budget": {"eval_every": -1}}}, "budget.eval_every: an integer >= 0"),
    ({"perception": {"rescale_by_hand": "yes"}}, "rescale_by_hand: true or false or null"),
    ({"perception": {"scales": 1.0}}, "perception.scales: a list"),
    ({"train": {"task": {"rewards": {"w_c1": "big"}}}}, "train.task.rewards.w_c1: a number"),
    ({"trian": {}}, r"unknown setting\(s\) \['trian'\]"),
])  # fmt: skip
def test_every_setting_is_checked_where_it_is_read(config, says):
    from dexman.stages import PipelineConfig

    with pytest.raises(InvalidInputError, match=says):
        PipelineConfig.from_dict(config)


@pytest.mark.parametrize("text", ["[1,2]", "null", '{"place": "no"}', '{"seed": "zero"}'])
def test_a_bad_config_file_is_named_before_any_work(videos, tmp_path, text, capsys):
    cfg = tmp_path / "cfg.json"
    cfg.write_text(text)
    out = tmp_path / "o"
    assert cli.main(["curate", "--videos", str(videos), "--out", str(out), "--config",
                     str(cfg)]) == 2  # fmt: skip
    err = capsys.readouterr().err
    assert "config" in err and "Traceback" not in err and not (out / ".work").exists()


def test_numbers_from_json_keep_the_config_and_its_hash():
    from dexman.stages import PipelineConfig

    cfg = PipelineConfig()
    again = PipelineConfig.from_dict(cfg.to_dict() | {"perception": {"icp_distance": 0.015}})
    assert again == cfg and again.hash() == cfg.hash()
    ints = PipelineConfig.from_dict({"train": {"task": {"action_pos": 1}}})
    assert ints.train.task.action_pos == 1.0 and isinstance(ints.train.task.action_pos, float)


# ------------------------------------------------------------------ robots

NOT_ROBOTS = {
    "a box on a hinge": '<mujoco model="box"><worldbody><body name="b"><joint name="j" '
    'type="hinge"/><geom type="box" size="0.1 0.1 0.1"/></body></worldbody></mujoco>',
    "no bodies": '<mujoco model="nothing"><worldbody/></mujoco>',
    "a ball joint": '<mujoco model="ball"><worldbody><body name="b"><joint type="ball"/><geom '
    'type="sphere" size="0.1"/></body></worldbody></mujoco>',
    "a wrist without fingers": '<mujoco model="w"><worldbody><body name="b"><joint name="j" '
    'type="hinge"/><geom type="sphere" size="0.1"/><site name="right_wrist"/><site '
    'name="left_wrist"/></body></worldbody></mujoco>',
}


@pytest.mark.parametrize("what", sorted(NOT_ROBOTS))
def test_a_description_that_is_not_a_robot_fails_the_demo_by_name(what, videos, tmp_path):
    from dexman.curate import process_demo
    from dexman.stages import PipelineConfig

    xml = tmp_path / "robot.xml"
    xml.write_text(NOT_ROBOTS[what])
    cfg = PipelineConfig(robot=str(xml))
    res = process_demo(str(videos / "rest"), "rest", str(tmp_path / "work"), cfg.to_dict(),
                       threads=1, say=lambda m: None)  # fmt: skip
    assert res.error and res.traceback is None, res.traceback  # a named error, no traceback
    assert any(w in res.error for w in ("robot", "hands", "joint", "bodies", "keypoint"))
