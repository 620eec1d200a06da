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
        "observation.object_pose": rng.normal(size=(L, 7)),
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
    with pytest.raises(InvalidInputError, match="features are 1-D"):
        w.add_episode({"a": np.zeros((3, 4, 4))}, "t")
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(datasets.DatasetError, match="cannot write"):
        datasets.DatasetWriter(blocker / "ds", 30)
    with pytest.raises(datasets.DatasetError, match="not a dataset"):
        datasets.load(tmp_path / "nothing")
    with pytest.raises(datasets.DatasetError, match="fps"):
        datasets.DatasetWriter(tmp_path / "ds", 25)


def _append_many(root: str, writer_id: int, n: int) -> None:
    w = datasets.DatasetWriter(root, 30, max_file_mb=0.05)
    for k in range(n):
        e = episode(5 + (writer_id * 7 + k) % 11, 1000 * writer_id + k)
        e["writer"] = np.full(len(e["action"]), writer_id, np.int64)
        e["k"] = np.full(len(e["action"]), k, np.int64)
        w.add_episodes([datasets.Episode(e, f"task {writer_id}", {"w": writer_id, "k": k})])


@pytest.mark.parametrize("writers", [2, 4])
def test_writers_side_by_side_lose_and_mix_nothing(tmp_path, writers):
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    for trial in range(3):
        root = tmp_path / f"ds{trial}"
        procs = [ctx.Process(target=_append_many, args=(str(root), i, 6)) for i in range(writers)]
        for p in procs:
            p.start()
        for p in procs:
            p.join(120)
            assert p.exitcode == 0
        assert datasets.check(root) == []
        ds = datasets.load(root)
        assert len(ds) == 6 * writers
        seen = set()
        for k in range(len(ds)):
            got = ds.episode(k)
            w, j = got["meta"]["w"], got["meta"]["k"]
            seen.add((w, j))
            want = episode(5 + (w * 7 + j) % 11, 1000 * w + j)
            assert (got["writer"] == w).all() and (got["k"] == j).all()
            np.testing.assert_allclose(got["action"], want["action"].astype(np.float32))
            assert ds.tasks[int(got["task_index"][0])] == f"task {w}"
        assert seen == {(w, j) for w in range(writers) for j in range(6)}


def test_an_append_key_is_written_once(tmp_path):
    w = datasets.DatasetWriter(tmp_path / "ds", 30)
    eps = [datasets.Episode(episode(4, s), "t") for s in range(3)]
    assert w.add_episodes(eps, key="demo-a") == [0, 1, 2]
    assert w.add_episodes(eps[:1], key="demo-b") == [3]
    other = datasets.DatasetWriter(tmp_path / "ds", 30)  # another writer sees both keys
    assert other.add_episodes(eps, key="demo-a") == [0, 1, 2]
    assert other.keys() == {"demo-a": [0, 1, 2], "demo-b": [3]}
    assert len(datasets.load(tmp_path / "ds")) == 4


def test_appends_write_new_files_only(tmp_path):
    """No append reads or rewrites an earlier episode's files: their bytes and times stay."""
    root = tmp_path / "ds"
    w = datasets.DatasetWriter(root, 30)
    w.add_episode(episode(6, 0), "t")
    before = {p: (p.stat().st_mtime_ns, p.read_bytes()) for p in root.rglob("*.parquet")}
    before = {p: v for p, v in before.items() if "tasks" not in p.name}
    for s in range(1, 4):
        w.add_episode(episode(6, s), "t")
    for p, v in before.items():
        assert (p.stat().st_mtime_ns, p.read_bytes()) == v, p
    assert len(list((root / "data").rglob("*.parquet"))) == 4


def test_files_get_the_usual_permissions(tmp_path):
    import os

    old = os.umask(0o022)
    try:
        w = datasets.DatasetWriter(tmp_path / "ds", 30)
        w.add_episode(episode(3, 0), "t")
    finally:
        os.umask(old)
    modes = {p.name: p.stat().st_mode & 0o777 for p in (tmp_path / "ds").rglob("*") if p.is_file()}
    assert modes and all(m == 0o644 for m in modes.values()), modes


def _damaged(tmp_path, how: str):
    root = tmp_path / how
    w = datasets.DatasetWriter(root, 30)
    for s in range(3):
        w.add_episode(episode(5, s), "t")
    info = root / "meta" / "info.json"
    data = root / "data" / "chunk-000" / "file-001.parquet"
    if how == "truncated info":
        info.write_text(info.read_text()[:40])
    elif how == "no features":
        d = json.loads(info.read_text())
        del d["features"]
        info.write_text(json.dumps(d))
    elif how == "truncated data":
        data.write_bytes(data.read_bytes()[:100])
    elif how == "missing data":
        data.unlink()
    elif how == "missing episodes file":
        (root / "meta" / "episodes" / "chunk-000" / "file-002.parquet").unlink()
    return root


DAMAGE = {
    "truncated info": "truncated or not JSON",
    "no features": "lacks features",
    "truncated data": "file-001.parquet: unreadable",
    "missing data": "file-001.parquet: missing",
    "missing episodes file": "episode indices [0, 1], not 0..2",
}


@pytest.mark.parametrize("how", sorted(DAMAGE))
def test_the_check_names_the_damage(tmp_path, how, capsys):
    from dexman import cli

    root = _damaged(tmp_path, how)
    problems = datasets.check(root)
    assert problems and any(DAMAGE[how] in p for p in problems), problems
    assert cli.main(["inspect", "--check", str(root)]) == 1
    assert DAMAGE[how] in capsys.readouterr().err
    if how in ("truncated info", "no features"):
        # The writer reads only the metadata (so appends cost the same at any size); damage
        # to it is an error naming the file, not a traceback. Curate runs the whole check.
        with pytest.raises(datasets.DatasetError, match=DAMAGE[how]):
            datasets.DatasetWriter(root, 30)


def test_a_sound_dataset_checks_clean(tmp_path, capsys):
    from dexman import cli

    root = tmp_path / "ds"
    w = datasets.DatasetWriter(root, 30, max_file_mb=0.01)
    w.add_episodes([datasets.Episode(episode(20, s), "t") for s in range(5)])
    assert len(list((root / "data").rglob("*.parquet"))) > 1  # one append, split by size
    assert datasets.check(root) == []
    assert cli.main(["inspect", "--check", str(root)]) == 0


def _three(root):
    w = datasets.DatasetWriter(root, 30)
    for s in range(3):
        w.add_episode(episode(4 + s, s), "t", {"demo": f"d{s}"})
    return root


def test_episodes_are_found_by_their_index_and_a_copied_metadata_file_is_refused(tmp_path):
    import shutil

    root = _three(tmp_path / "ds")
    ds = datasets.load(root)
    for k in range(3):
        got = ds.episode(k)
        assert got["meta"] == {"demo": f"d{k}"} and (got["episode_index"] == k).all()
    # One episodes file copied over another: episode 2's metadata is gone, episode 1's twice.
    eps = root / "meta" / "episodes" / "chunk-000"
    shutil.copy(eps / "file-001.parquet", eps / "file-002.parquet")
    with pytest.raises(datasets.DatasetError, match="episode indices"):
        datasets.load(root)
    # A data file that does not hold the frames its episode's metadata points at.
    root = _three(tmp_path / "ds2")
    data = root / "data" / "chunk-000"
    shutil.copy(data / "file-000.parquet", data / "file-001.parquet")
    ds = datasets.load(root)
    with pytest.raises(datasets.DatasetError, match="episode 1"):
        ds.episode(1)
    with pytest.raises(datasets.DatasetError, match="frames"):
        ds.to_arrow()


def test_a_missing_or_stale_stats_file_is_damage(tmp_path):
    root = _three(tmp_path / "ds")
    stats = root / "meta" / "stats.json"
    stats.unlink()
    assert any("meta/stats.json: missing" in p for p in datasets.check(root))
    root = _three(tmp_path / "ds2")
    stats = root / "meta" / "stats.json"
    d = json.loads(stats.read_text())
    d["action"]["count"] = [3]
    stats.write_text(json.dumps(d))
    assert any("meta/stats.json" in p and "action" in p for p in datasets.check(root))
    del d["action"]
    stats.write_text(json.dumps(d))
    assert any("meta/stats.json" in p and "action" in p for p in datasets.check(root))


def test_what_an_interrupted_append_leaves_is_not_damage(tmp_path, monkeypatch, capsys):
    """One rule: the files the next append removes are reported as such, never as damage."""
    from dexman import cli

    root = _three(tmp_path / "ds")

    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(datasets, "_write_json", boom)  # killed before info.json is written
    with pytest.raises(KeyboardInterrupt):
        datasets.DatasetWriter(root, 30).add_episode(episode(5, 7), "t")
    monkeypatch.undo()
    left = datasets.leftovers(root)
    assert left and all("file-003" in p for p in left)
    assert datasets.check(root) == []
    assert cli.main(["inspect", "--check", str(root)]) == 0
    assert "the next append removes" in capsys.readouterr().out
    datasets.DatasetWriter(root, 30).add_episode(episode(5, 7), "t")
    assert datasets.leftovers(root) == [] and len(datasets.load(root)) == 4
