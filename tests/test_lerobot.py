"""The skill dataset in LeRobot's own dataset code: opened, indexed with delta_timestamps
(action chunks), camera frames decoded, batched in a torch DataLoader."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from dexman import cli, curate, datasets
from dexman.sources import synthetic

pytestmark = pytest.mark.slow

CONFIG = {"train": {"num_envs": 4, "updates": 2, "ppo": {"minibatch": 64}}, "rollouts": 3}
CAMS = ("observation.images.third_person", "observation.images.head")


def _lerobot():
    try:
        from ledataset.datasets.lerobot_dataset import LeRobotDataset
    except ImportError:
        try:
            from lerobot.datasets.lerobot_dataset import LeRobotDataset
        except ImportError:
            pytest.skip("LeRobot's dataset code is not installed (pip install 'dexman[dev]')")
    return LeRobotDataset


@pytest.fixture(scope="module")
def skills(tmp_path_factory):
    root = tmp_path_factory.mktemp("lerobot")
    spec = synthetic.SynthSpec(
        name="rest", frames=30, image_size=(96, 128), lift=0.0, move=(0.0, 0.0), turn=0.0
    )
    synthetic.generate(spec, root / "videos" / "rest", seed=0)
    cams = curate.CameraConfig(height=64, width=96)
    curate.curate(root / "videos", root / "ds", curate.CurateConfig.from_dict(CONFIG),
                  cameras=cams, log=lambda m: None)  # fmt: skip
    assert len(datasets.load(root / "ds")) >= 2
    return root / "ds"


def test_lerobot_opens_indexes_decodes_and_batches(skills):
    import torch

    LeRobotDataset = _lerobot()
    ours = datasets.load(skills)
    chunk = [k / 30 for k in range(8)]
    ds = LeRobotDataset("local/skills", root=skills, delta_timestamps={"action": chunk})
    assert ds.num_episodes == len(ours) and len(ds) == ours.info["total_frames"]
    assert sorted(ds.meta.camera_keys) == sorted(CAMS)
    L = ours.episodes[0]["length"]
    item = ds[L - 3]  # three frames before the end of episode 0: the chunk is padded
    assert item["action"].shape == (8, 58)
    assert item["action_is_pad"].tolist() == [False] * 3 + [True] * 5
    want = torch.as_tensor(ours.episode(0)["action"][L - 3 :])
    torch.testing.assert_close(item["action"][:3], want)
    assert item["task"] == ours.tasks[0]
    try:
        # torchcodec imports without FFmpeg and loads its libraries at the first decode.
        from torchcodec._internally_replaced_utils import load_core_libraries

        load_core_libraries()
    except (ImportError, OSError, RuntimeError) as exc:
        pytest.skip(f"LeRobot decodes videos with torchcodec, which needs FFmpeg's libs: {exc}")
    second = ours.episodes[1]["dataset_from_index"] + 4  # episode 1, frame 4
    item = ds[second]
    for cam in CAMS:
        img = item[cam]
        assert img.shape == (3, 64, 96) and img.dtype == torch.float32
        assert 0.0 <= img.min() and img.max() <= 1.0
        mine = ours.video(1, cam)[4].astype(np.float32) / 255  # the same frame, decoded by us
        assert np.abs(img.permute(1, 2, 0).numpy() - mine).mean() < 0.01
    loader = torch.utils.data.DataLoader(ds, batch_size=4, shuffle=True, num_workers=0)
    batch = next(iter(loader))
    assert batch["action"].shape == (4, 8, 58) and batch["observation.state"].shape == (4, 58)
    for cam in CAMS:
        assert batch[cam].shape == (4, 3, 64, 96)
    stats = ds.meta.stats
    assert np.shape(stats[CAMS[0]]["mean"]) == (3, 1, 1)
    assert np.shape(stats["observation.state"]["q99"]) == (58,)


def test_features_are_1d_named_and_nothing_constant_by_construction(skills):
    info = datasets.load(skills).info
    stats = json.loads((skills / "meta" / "stats.json").read_text())
    for name, f in info["features"].items():
        if f["dtype"] == "video":
            assert f["shape"] == [64, 96, 3] and f["info"]["video.codec"] == "h264"
            continue
        assert len(f["shape"]) == 1, name
        if f["names"] is not None:
            assert len(f["names"]) == f["shape"][0], name
    # The pose features move in every dimension of a lifted, turned object (a 4×4 matrix would
    # carry four dimensions of zero std).
    rng = np.random.default_rng(0)
    from scipy.spatial.transform import Rotation

    from dexman import features

    T = np.tile(np.eye(4), (50, 1, 1))
    T[:, :3, :3] = Rotation.from_rotvec(rng.normal(size=(50, 3)) * 0.5).as_matrix()
    T[:, :3, 3] = rng.normal(size=(50, 3))
    p = features.pose7(T[:, None])
    assert p.shape == (50, 1, 7) and (p.reshape(50, 7).std(0) > 1e-3).all()
    np.testing.assert_allclose(features.poses4x4(p), T[:, None], atol=1e-12)
    assert (np.sum(p[1:, 0, 3:] * p[:-1, 0, 3:], axis=-1) >= 0).all()  # one hemisphere
    assert stats["observation.state"]["count"] == [info["total_frames"]]


def test_an_earlier_layout_is_refused_with_its_version(tmp_path, skills):
    old = tmp_path / "old"
    shutil.copytree(skills, old)
    info = json.loads((old / "meta" / "info.json").read_text())
    del info["dexman"]
    info["features"]["observation.object_pose"]["shape"] = [1, 4, 4]
    (old / "meta" / "info.json").write_text(json.dumps(info))
    with pytest.raises(datasets.DatasetError, match="layout 1"):
        datasets.DatasetWriter(old, 30)


def test_render_and_inspect_work_from_any_directory(tmp_path, skills, monkeypatch, capsys):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    assert cli.main(["render", str(skills), "--episode", "0", "--out", "skill.mp4"]) == 0
    assert "not available" not in capsys.readouterr().out  # the demo's frames were found
    assert cli.main(["inspect", "--check", str(skills)]) == 0
    card = (skills / "README.md").read_text()
    assert "LeRobotDataset" in card and "observation.images.head" in card and "rest" in card


def test_the_environment_state_is_the_object_and_its_target(skills):
    """LeRobot's state policies read ``observation.environment_state`` (ACT and diffusion
    refuse a state input without it or an image): the object's pose, then the demo's target."""
    ours = datasets.load(skills)
    feat = ours.info["features"]["observation.environment_state"]
    assert feat["shape"] == [14] and feat["names"][:3] == ["object_0.x", "object_0.y", "object_0.z"]
    assert feat["names"][7] == "target_0.x"
    ep = ours.episode(0)
    env = ep["observation.environment_state"]
    assert np.array_equal(env[:, :7], ep["observation.object_pose"])
    assert np.array_equal(env[:, 7:], ep["reference.object_pose"])
    ds = _lerobot()("local/skills", root=skills)
    assert tuple(ds[0]["observation.environment_state"].shape) == (14,)


def test_per_episode_stats_let_lerobot_delete_an_episode_and_keep_valid_stats(
    tmp_path, skills, monkeypatch
):
    """``meta/episodes`` holds each episode's stats (``stats/<feature>/<stat>``) as LeRobot
    v3.0 writes them; its ``delete_episodes`` aggregates the remaining episodes' into the new
    dataset's ``stats.json``, which must match the frames that remain."""
    _lerobot()
    tools = pytest.importorskip("ledataset.datasets.dataset_tools")
    import importlib
    import sys

    from ledataset.datasets.lerobot_dataset import LeRobotDataset

    # The standalone package's dataset_tools still imports lerobot.datasets.utils by the
    # original package's name: point that name at its own module.
    for name in ("lerobot", "lerobot.datasets", "lerobot.datasets.utils"):
        if name not in sys.modules:
            monkeypatch.setitem(sys.modules, name, importlib.import_module("ledataset" + name[7:]))

    ours = datasets.load(skills)
    assert ours.info["dexman"]["episode_stats"] is True
    src = LeRobotDataset("local/skills", root=skills)
    out = tmp_path / "edited"
    edited = tools.delete_episodes(src, [0], output_dir=out, repo_id="local/edited")
    stats = edited.meta.stats
    kept = [k for k in range(len(ours)) if k != 0]
    state = np.concatenate([ours.episode(k)["observation.state"] for k in kept])
    got = stats["observation.state"]
    assert int(np.ravel(got["count"])[0]) == len(state) == edited.meta.total_frames
    assert np.allclose(np.ravel(got["mean"]), state.mean(0), atol=1e-6)
    assert np.allclose(np.ravel(got["min"]), state.min(0)) and np.allclose(
        np.ravel(got["max"]), state.max(0)
    )
    assert np.allclose(np.ravel(got["std"]), state.std(0), atol=1e-5)
    img = stats["observation.images.head"]["mean"]
    assert np.asarray(img).size == 3 and np.isfinite(np.asarray(img)).all()
