"""Skill datasets: the LeRobot v3.0 layout, appends, size-capped shards, atomic writes."""

from __future__ import annotations

import json

import numpy as np
import pytest

pa = pytest.importorskip("pyarrow")
import pyarrow.dataset as pads  # noqa: E402

from dexman import datasets  # noqa: E402
from dexman.errors import InvalidInputError  # noqa: E402


def episode(L, seed):
    rng = np.random.default_rng(seed)
    return {
        "observation.state": rng.normal(size=(L, 58)),
        "action": rng.normal(size=(L, 58)),
        "observation.object_pose": rng.normal(size=(L, 4, 4)),
        "reward": rng.normal(size=L),
    }


def test_episodes_round_trip_across_appends_and_shards(tmp_path):
    root = tmp_path / "ds"
    w = datasets.DatasetWriter(root, 30, max_file_mb=0.02)
    eps = [episode(L, i) for i, L in enumerate((20, 35, 12))]
    for i, e in enumerate(eps):
        assert w.add_episode(e, "lift the box", {"demo": f"d{i}", "success": True}) == i
    w2 = datasets.DatasetWriter(root, 30, max_file_mb=0.02)  # reopen to append
    eps.append(episode(7, 9))
    w2.add_episode(eps[-1], "lift the cylinder", {"demo": "d3"})
    ds = datasets.load(root)
    info = ds.info
    assert info["codebase_version"] == "v3.0" and info["total_episodes"] == 4
    assert info["total_frames"] == 74 and info["total_tasks"] == 2
    assert ds.tasks == ["lift the box", "lift the cylinder"]
    assert len(list((root / "data").glob("chunk-*/file-*.parquet"))) >= 2  # size cap hit
    for k, e in enumerate(eps):
        got = ds.episode(k)
        for name, a in e.items():
            np.testing.assert_allclose(got[name], a.astype(np.float32))
        assert got["frame_index"].tolist() == list(range(len(e["action"])))
        assert (got["episode_index"] == k).all()
    assert ds.episode(3)["meta"] == {"demo": "d3"}
    t = ds.to_arrow()
    assert t.num_rows == 74 and t["index"].to_pylist() == list(range(74))
    # The same files read by pyarrow's dataset API and through the torch view.
    assert pads.dataset(root / "data", format="parquet").count_rows() == 74
    frames = ds.torch()
    assert len(frames) == 74 and frames[20]["observation.state"].shape == (58,)
    stats = json.loads((root / "meta" / "stats.json").read_text())
    assert stats["action"]["count"] == [74]
    all_actions = np.concatenate([e["action"] for e in eps])
    np.testing.assert_allclose(stats["action"]["mean"], all_actions.mean(0), atol=1e-5)


def test_a_write_killed_midway_leaves_the_finished_episodes(tmp_path, monkeypatch):
    root = tmp_path / "ds"
    w = datasets.DatasetWriter(root, 30)
    w.add_episode(episode(10, 0), "t")

    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(datasets, "_write_json", boom)
    with pytest.raises(KeyboardInterrupt):
        w.add_episode(episode(10, 1), "t")
    ds = datasets.load(root)
    assert len(ds) == 1 and ds.info["total_frames"] == 10 and ds.to_arrow().num_rows == 10
    assert not list(root.rglob("*.tmp"))
    monkeypatch.undo()
    w2 = datasets.DatasetWriter(root, 30)  # resume: the interrupted episode is written again
    assert w2.add_episode(episode(10, 1), "t") == 1
    ds = datasets.load(root)
    assert len(ds) == 2 and ds.to_arrow()["index"].to_pylist() == list(range(20))


def test_bad_episodes_and_paths_fail_clearly(tmp_path):
    w = datasets.DatasetWriter(tmp_path / "ds", 30)
    with pytest.raises(InvalidInputError, match="same positive length"):
        w.add_episode({"a": np.zeros((3, 2)), "b": np.zeros((4, 2))}, "t")
    with pytest.raises(InvalidInputError, match="NaN"):
        w.add_episode({"a": np.full((3, 2), np.nan)}, "t")
    w.add_episode({"a": np.zeros((3, 2))}, "t")
    with pytest.raises(InvalidInputError, match="do not match"):
        w.add_episode({"a": np.zeros((3, 5))}, "t")
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(datasets.DatasetError, match="cannot write"):
        datasets.DatasetWriter(blocker / "ds", 30)
    with pytest.raises(datasets.DatasetError, match="not a dataset"):
        datasets.load(tmp_path / "nothing")
    with pytest.raises(datasets.DatasetError, match="fps"):
        datasets.DatasetWriter(tmp_path / "ds", 25)
