"""dexman curate end to end on small synthetic demos: the dataset, resume, and faults."""

from __future__ import annotations

import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from dexman import cli, curate, datasets, executors, features, sources
from dexman._faults import FAULT_ENV
from dexman.sources import synthetic
from tests.conftest import CLIP

pytestmark = pytest.mark.slow

# A hand that rests on a box (no lift): a replay can succeed, so short training yields
# successful rollouts and the dataset path is exercised within seconds.
CONFIG = {
    "train": {"num_envs": 4, "updates": 2, "ppo": {"minibatch": 64}},
    "rollouts": 3,
}


@pytest.fixture(scope="module")
def demo_src(tmp_path_factory):
    root = tmp_path_factory.mktemp("demos")
    spec = synthetic.SynthSpec(
        name="rest", frames=30, image_size=(96, 128), lift=0.0, move=(0.0, 0.0), turn=0.0
    )
    synthetic.generate(spec, root / "rest", seed=0)
    return root / "rest"


def videos_with(tmp_path: Path, demo_src: Path, names=("rest",)) -> Path:
    """Copies of the demo, one per name; each but a first ``rest`` carries a file of its own,
    so that their contents (and so their identities) differ."""
    v = tmp_path / "videos"
    for n in names:
        shutil.copytree(demo_src, v / n)
        if n != "rest":
            (v / n / "take.txt").write_text(n)
    return v


def write_config(tmp_path: Path) -> Path:
    p = tmp_path / "config.json"
    p.write_text(json.dumps(CONFIG))
    return p


def run_cli(*args) -> int:
    return cli.main([str(a) for a in args])


def test_curate_writes_a_dataset_and_skips_it_on_a_rerun(tmp_path, demo_src, capsys):
    videos = videos_with(tmp_path, demo_src)
    (videos / "notes.txt").write_text("not a demo")  # ignored
    bad = videos / "broken"
    bad.mkdir()
    (bad / "video.mp4").write_bytes(os.urandom(2000))  # a corrupt video
    wrong = videos / "short_sidecar"
    shutil.copytree(demo_src, wrong)
    with np.load(wrong / "hands.npz") as z:
        np.savez(wrong / "hands.npz", keypoints=z["keypoints"][:5], valid=z["valid"][:5])
    out, cfg = tmp_path / "ds", write_config(tmp_path)
    assert run_cli("curate", "--videos", videos, "--out", out, "--config", cfg) == 0
    text = capsys.readouterr().out
    report = json.loads((out / "report.json").read_text())
    rows = {r["demo"]: r for r in report["rows"]}
    assert set(rows) == {"rest", "broken", "short_sidecar"} and report["processed"] == 1
    assert "broken" in text and "not a readable video" in rows["broken"]["error"]
    assert "hands.npz" in rows["short_sidecar"]["error"]
    good = rows["rest"]
    assert good["error"] is None and good["stage"] == "evaluate" and good["episodes"] >= 1
    assert good["episodes"] == round(good["success_rate"] * CONFIG["rollouts"])

    ds = datasets.load(out)
    assert len(ds) == good["episodes"] == report["episodes"]
    e = ds.episode(0)
    L = len(e["observation.state"])
    assert L == 29  # every step of the 30-frame reference
    assert e["action"].shape == (L, 58) and e["observation.object_pose"].shape == (L, 7)
    assert e["reference.human_keypoints"].shape == (L, 54)
    assert not e["reference.human_valid"][:, 0].any() and e["reference.human_valid"][:, 1].all()
    m = e["meta"]
    assert m["demo"] == "rest" and m["success"] and m["config_hash"] == good["config_hash"]
    assert Path(m["source"]).is_absolute() and m["demo_digest"] == good["digest"]
    assert 0.2 < m["mask_iou"] <= 1.0 and m["E_t"] < 0.03
    assert (out / m["object_mesh"]).exists() and m["dexman_version"]
    assert ds.tasks == ["grasp the box with the right hand"]
    feats = ds.info["features"]
    names = feats["observation.state"]["names"]
    assert len(names) == 58 and names[0] == "left_shoulder_pitch_joint"
    quat = ["object_0.qw", "object_0.qx", "object_0.qy", "object_0.qz"]
    assert feats["observation.object_pose"]["names"][3:7] == quat
    for f in feats.values():  # 1-D, a name per value
        if f["dtype"] != "video":
            assert len(f["shape"]) == 1 and (f["names"] is None or len(f["names"]) == f["shape"][0])
    for cam in ("third_person", "head"):
        assert feats[f"observation.images.{cam}"]["shape"] == [96, 128, 3]
        view = ds.video(0, f"observation.images.{cam}")
        assert view.shape == (L, 96, 128, 3) and view.std() > 5  # not a blank picture
    assert datasets.check(out) == []

    # The rerun finds the episodes and skips the demo; nothing is written twice.
    assert run_cli("curate", "--videos", videos, "--out", out, "--config", cfg) == 0
    assert "already in the dataset" in capsys.readouterr().out
    assert len(datasets.load(out)) == len(ds)

    assert run_cli("inspect", out) == 0
    shown = capsys.readouterr().out
    assert "observation.state" in shown and "rest" in shown
    video = tmp_path / "skill.mp4"
    assert run_cli("render", out, "--episode", "0", "--out", video) == 0
    import cv2

    cap = cv2.VideoCapture(str(video))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == L
    assert int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)) == 2 * 128  # demo beside simulation


def test_the_dataset_opens_in_other_readers(tmp_path, demo_src):
    videos = videos_with(tmp_path, demo_src)
    out = tmp_path / "ds"
    curate.curate(videos, out, curate.CurateConfig.from_dict(CONFIG), log=lambda m: None)
    n = datasets.load(out).info["total_frames"]
    files = str(out / "data" / "*" / "*.parquet")
    pl = pytest.importorskip("polars")
    assert pl.read_parquet(files).height == n
    duckdb = pytest.importorskip("duckdb")
    assert duckdb.sql(f"select count(*) from '{files}'").fetchall()[0][0] == n
    hf = pytest.importorskip("datasets")
    d = hf.load_dataset("parquet", data_files=files, split="train", cache_dir=str(tmp_path / "hf"))
    assert len(d) == n and len(d[0]["observation.state"]) == 58


def test_faults_stay_with_their_demo(tmp_path, demo_src, monkeypatch):
    videos = videos_with(tmp_path, demo_src, ("rest", "rest_raise", "rest_kill"))
    out, cfg = tmp_path / "ds", curate.CurateConfig.from_dict(CONFIG)
    monkeypatch.setenv(FAULT_ENV, "rest_kill:train:kill")
    report = curate.curate(videos, out, cfg, workers=2, log=lambda m: None)
    rows = {r["demo"]: r for r in report["rows"]}
    assert "killed by SIGKILL" in rows["rest_kill"]["error"]
    assert rows["rest_kill"]["stage"] == "retarget"  # the stages before it are kept
    assert rows["rest"]["error"] is None and rows["rest_raise"]["error"] is None
    monkeypatch.setenv(FAULT_ENV, "rest:evaluate:raise")
    # A stage that raises; the killed demo now goes through from its cached stages.
    shutil.rmtree(tmp_path / "ds")
    report = curate.curate(videos, out, cfg, log=lambda m: None)
    rows = {r["demo"]: r for r in report["rows"]}
    assert rows["rest"]["error"] == "evaluate: RuntimeError: injected fault in evaluate"
    assert rows["rest_kill"]["error"] is None and rows["rest_kill"]["episodes"] >= 1
    assert len(datasets.load(out)) == report["episodes"]


def test_a_full_disk_loses_nothing_finished(tmp_path, demo_src, monkeypatch):
    videos = videos_with(tmp_path, demo_src)
    out, cfg = tmp_path / "ds", curate.CurateConfig.from_dict(CONFIG)

    def full(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(datasets.DatasetWriter, "add_episodes", full)
    report = curate.curate(videos, out, cfg, log=lambda m: None)
    assert "No space left on device" in report["rows"][0]["error"]
    assert report["processed"] == 0
    monkeypatch.undo()
    # Space again: the rerun takes the cached rollouts and writes them.
    report = curate.curate(videos, out, cfg, log=lambda m: None)
    assert report["rows"][0]["error"] is None and len(datasets.load(out)) == report["episodes"]


def test_bad_command_lines_fail_clearly(tmp_path, demo_src, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    assert run_cli("curate", "--videos", empty, "--out", tmp_path / "ds") == 2
    assert "no demos found" in capsys.readouterr().err
    assert run_cli("curate", "--videos", tmp_path / "nope", "--out", tmp_path / "ds") == 2
    assert "not a folder" in capsys.readouterr().err
    videos = videos_with(tmp_path, demo_src)
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    assert run_cli("curate", "--videos", videos, "--out", blocker / "ds") == 2
    assert "cannot write the dataset" in capsys.readouterr().err
    assert run_cli("curate", "--videos", videos, "--out", tmp_path / "d", "--config", blocker) == 2
    assert "not a readable JSON config" in capsys.readouterr().err
    assert run_cli("inspect", tmp_path / "empty") == 2
    assert "not a dataset" in capsys.readouterr().err


def _dexman(*args, **kw):
    return subprocess.Popen(
        [sys.executable, "-m", "dexman.cli", *map(str, args)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        **kw,
    )


def test_kill_9_and_ctrl_c_then_resume(tmp_path, demo_src):
    videos = videos_with(tmp_path, demo_src, ("a", "b", "c"))
    out, cfg = tmp_path / "ds", write_config(tmp_path)
    cmd = ("curate", "--videos", videos, "--out", out, "--config", cfg, "--workers", "1")
    # kill -9 of the whole run once the first demo's episodes are in.
    p = _dexman(*cmd)
    info = out / "meta" / "info.json"
    deadline = time.time() + 300
    while not info.exists() and time.time() < deadline and p.poll() is None:
        time.sleep(0.2)
    assert info.exists(), p.communicate()
    os.killpg(p.pid, signal.SIGKILL)
    p.wait()
    first = len(datasets.load(out))
    assert first >= 1
    # Ctrl-C (SIGINT to the process group, as a terminal sends it) during the next run, once
    # a demo the killed run never reached is perceived (its training comes next).
    p = _dexman(*cmd, env=os.environ | {"PYTHONUNBUFFERED": "1"})
    for line in p.stdout:
        if ": perceive done" in line:
            break
    os.killpg(p.pid, signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130 and "interrupted" in err
    assert len(datasets.load(out)) >= first
    # The resumed run completes the rest; nothing is doubled.
    p = _dexman(*cmd)
    _, err = p.communicate(timeout=600)
    assert p.returncode == 0, err
    ds = datasets.load(out)
    report = json.loads((out / "report.json").read_text())
    assert {r["demo"] for r in report["rows"] if r["error"] is None} == {"a", "b", "c"}
    keys = [(json.loads(e["meta"])["demo"], json.loads(e["meta"])["rollout"]) for e in ds.episodes]
    assert len(set(keys)) == len(keys) and {d for d, _ in keys} == {"a", "b", "c"}
    assert ds.to_arrow()["index"].to_pylist() == list(range(ds.info["total_frames"]))


def test_the_ray_executor(tmp_path, demo_src):
    ray = pytest.importorskip("ray")
    videos = videos_with(tmp_path, demo_src)
    out = tmp_path / "ds"
    try:
        report = curate.curate(
            videos,
            out,
            curate.CurateConfig.from_dict(CONFIG),
            executor="ray",
            workers=1,
            log=lambda m: None,
        )
    finally:
        ray.shutdown()
    assert report["rows"][0]["error"] is None and len(datasets.load(out)) == report["episodes"]


def test_the_bundled_samples_regenerate_from_their_specs(tmp_path):
    """The samples regenerate from their specs on any machine of this kind. Floats are
    compared to 1e-12 (another CPU's BLAS kernels round differently, by about 1e-16); the
    depth and mask images quantise those floats, so a value on a rounding edge may land on
    the next millimetre or flip a mask pixel, on at most a few pixels."""
    samples = Path(__file__).parent.parent / "datasets" / "samples"
    spec = samples / "box_lift" / "spec.json"
    assert run_cli("synth", spec, "--out", tmp_path / "again") == 0
    for name in ("hands.npz", "body.npz"):
        with np.load(samples / "box_lift" / name) as a, np.load(tmp_path / "again" / name) as b:
            assert sorted(a.files) == sorted(b.files)
            for k in a.files:
                assert a[k].shape == b[k].shape and a[k].dtype == b[k].dtype
                np.testing.assert_allclose(b[k], a[k], rtol=1e-12, atol=1e-12, err_msg=k)
    assert (tmp_path / "again" / "task.txt").read_text() == "lift the box with the right hand\n"
    import cv2

    for f in ("depth/000030.png", "masks/000030.png"):
        a = cv2.imread(str(samples / "box_lift" / f), cv2.IMREAD_UNCHANGED).astype(np.int64)
        b = cv2.imread(str(tmp_path / "again" / f), cv2.IMREAD_UNCHANGED).astype(np.int64)
        assert a.shape == b.shape
        step = 1 if f.startswith("depth") else 255  # one millimetre; one mask pixel flipped
        diff = np.abs(a - b)
        assert diff.max() <= step, f
        assert np.count_nonzero(diff) <= 1e-3 * a.size, f


def test_a_run_stopped_amid_a_demos_append_writes_it_whole_on_resume(tmp_path, demo_src):
    videos = videos_with(tmp_path, demo_src)
    out, cfg = tmp_path / "ds", curate.CurateConfig.from_dict(CONFIG)
    real = datasets._write_table
    calls = []

    def stop_at_second(*a, **k):  # after the demo's data file, before its episodes file
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*a, **k)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(datasets, "_write_table", stop_at_second)
        with pytest.raises(KeyboardInterrupt):
            curate.curate(videos, out, cfg, log=lambda m: None)
    assert not (out / "meta" / "info.json").exists()  # nothing was committed
    report = curate.curate(videos, out, cfg, log=lambda m: None)
    ds = datasets.load(out)
    rollouts = [json.loads(e["meta"])["rollout"] for e in ds.episodes]
    assert rollouts == list(range(report["rows"][0]["episodes"]))
    assert len(ds) == round(report["rows"][0]["success_rate"] * CONFIG["rollouts"]) >= 2
    assert datasets.check(out) == []


def test_a_cached_stage_that_does_not_load_is_recomputed_with_what_follows(tmp_path, demo_src):
    videos = videos_with(tmp_path, demo_src)
    cfg, work = curate.CurateConfig.from_dict(CONFIG), tmp_path / "work"
    curate.curate(videos, tmp_path / "ds", cfg, work=work, log=lambda m: None)
    wd = work / cfg.hash() / sources.demo_digest(videos / "rest")[:16]
    log = (wd / "run" / "log.jsonl").read_text()
    (wd / "reference" / "reference.npz").write_bytes(b"not an npz")
    lines: list[str] = []
    res = curate.process_demo(videos / "rest", "rest", wd, cfg.to_dict(), say=lines.append)
    assert res.error is None and res.stage == "evaluate"
    assert [m.split()[2] for m in lines] == ["cached", "cached", "done", "done", "done"]
    # The run was trained again from scratch on the new reference, not resumed.
    assert (wd / "run" / "log.jsonl").read_text().count("\n") == log.count("\n")
    assert len(res.evaluation.episodes) == res.evaluation.metrics["episodes"]


def test_a_worker_killed_mid_message_reads_as_the_end_of_its_pipe():
    import multiprocessing as mp

    recv, send = mp.get_context("spawn").Pipe(duplex=False)
    send.send("perceive done")
    # The length header of a 100-byte message, then only 10 bytes of it.
    os.write(send.fileno(), (100).to_bytes(4, "big", signed=True) + b"x" * 10)
    send.close()
    lines: list[str] = []
    assert executors._drain(recv, lines.append) is False
    assert lines == ["perceive done"]


def test_demos_are_known_by_their_content(tmp_path, demo_src, capsys):
    videos = videos_with(tmp_path, demo_src)
    out, cfg = tmp_path / "ds", write_config(tmp_path)
    assert run_cli("curate", "--videos", videos, "--out", out, "--config", cfg) == 0
    n = len(datasets.load(out))
    # A renamed copy is the same demo: recognised in the dataset, not processed again.
    renamed = tmp_path / "renamed"
    shutil.copytree(videos / "rest", renamed / "another_name")
    capsys.readouterr()
    assert run_cli("curate", "--videos", renamed, "--out", out, "--config", cfg) == 0
    assert "another_name: already in the dataset, skipped" in capsys.readouterr().out
    assert len(datasets.load(out)) == n
    # Two copies in one run are processed once.
    shutil.copytree(videos / "rest", renamed / "third_name")
    report = curate.curate(renamed, tmp_path / "ds2", curate.CurateConfig.from_dict(CONFIG),
                           work=out / ".work", log=lambda m: None)  # fmt: skip
    notes = {r["demo"]: r["note"] for r in report["rows"]}
    assert "the same content as another_name" in notes["third_name"]
    # A changed demo under the old name is processed again, with a stage cache of its own.
    with np.load(videos / "rest" / "hands.npz") as z:
        kp, valid = z["keypoints"].copy(), z["valid"]
    kp[..., 2] += 0.002
    np.savez(videos / "rest" / "hands.npz", keypoints=kp, valid=valid)
    report = curate.curate(videos, out, curate.CurateConfig.from_dict(CONFIG), log=lambda m: None)
    row = report["rows"][0]
    assert row["note"] is None and row["stage"] == "evaluate" and row["episodes"] >= 1
    ds = datasets.load(out)
    assert len(ds) == n + row["episodes"]
    digests = {json.loads(e["meta"])["demo_digest"] for e in ds.episodes}
    assert len(digests) == 2 and len(list((out / ".work" / report["config_hash"]).iterdir())) == 2


def test_a_damaged_dataset_is_refused_before_any_work(tmp_path, demo_src, capsys):
    videos = videos_with(tmp_path, demo_src)
    out, cfg = tmp_path / "ds", write_config(tmp_path)
    assert run_cli("curate", "--videos", videos, "--out", out, "--config", cfg) == 0
    data = sorted((out / "data").rglob("*.parquet"))[0]
    data.write_bytes(data.read_bytes()[:200])
    more = videos_with(tmp_path / "more", demo_src, ("other",))
    capsys.readouterr()
    assert run_cli("curate", "--videos", more, "--out", out, "--config", cfg) == 2
    err = capsys.readouterr().err
    assert "damaged" in err and f"{data.relative_to(out)}: unreadable" in err
    # Refused up front: the new demo's stage cache was never made.
    assert (
        not (out / ".work" / curate.CurateConfig.from_dict(CONFIG).hash())
        .joinpath(sources.demo_digest(more / "other")[:16])
        .exists()
    )
    assert run_cli("inspect", "--check", out) == 1
    data.unlink()
    assert run_cli("render", out, "--episode", "0", "--out", tmp_path / "x.mp4") == 2
    assert "missing" in capsys.readouterr().err
    (out / "meta" / "info.json").write_text("{")
    assert run_cli("curate", "--videos", more, "--out", out, "--config", cfg) == 2
    assert "info.json: truncated or not JSON" in capsys.readouterr().err
    assert run_cli("inspect", out) == 2


@pytest.fixture(scope="module")
def four_cached_demos(tmp_path_factory, demo_src):
    """Four distinct demos with every stage cached in one shared work dir, so that curate
    runs on them only load and append."""
    root = tmp_path_factory.mktemp("four")
    names = ("d0", "d1", "d2", "d3")
    videos = videos_with(root, demo_src, names)
    cfg, work = curate.CurateConfig.from_dict(CONFIG), root / "work"
    report = curate.curate(videos, root / "first", cfg, work=work, workers=2, log=lambda m: None)
    assert report["processed"] == 4
    evaluations = {}
    for n in names:
        d = sources.demo_digest(videos / n)
        ev = curate.STAGES[-1].artifact.load(work / cfg.hash() / d[:16] / "evaluation")
        evaluations[d] = ev
    assert all(ev.episodes for ev in evaluations.values())
    single = {}
    for n in names:  # one folder of videos per demo, for one curate run each
        single[n] = root / f"only_{n}"
        shutil.copytree(videos / n, single[n] / n)
    cfg_path = write_config(root)
    return single, work, cfg_path, evaluations


def _check_all_there(out: Path, evaluations: dict, digests: set) -> None:
    assert datasets.check(out) == []
    ds = datasets.load(out)
    seen = {}
    for k in range(len(ds)):
        e = ds.episode(k)
        d, r = e["meta"]["demo_digest"], e["meta"]["rollout"]
        assert (d, r) not in seen
        seen[(d, r)] = k
        want = evaluations[d].episodes[r]
        for name in ("action", "observation.state"):
            np.testing.assert_allclose(e[name], want[name].astype(np.float32), err_msg=name)
        poses = features.poses4x4(e["observation.object_pose"].reshape(len(e["action"]), -1, 7))
        np.testing.assert_allclose(poses, want["observation.object_pose"], atol=1e-5)
    assert set(seen) == {(d, r) for d in digests for r in range(len(evaluations[d].episodes))}
    report = json.loads((out / "report.json").read_text())
    assert {r["digest"] for r in report["rows"]} == digests and len(report["runs"]) == len(digests)
    assert all(r["error"] is None for r in report["rows"])


@pytest.mark.parametrize("runs", [2, 4])
def test_curate_runs_side_by_side_into_one_dataset(tmp_path, four_cached_demos, runs):
    single, work, cfg, evaluations = four_cached_demos
    names = sorted(single)[:runs]
    for trial in range(10):
        out = tmp_path / f"ds{trial}"
        procs = [
            _dexman("curate", "--videos", single[n], "--out", out, "--config", cfg,
                    "--work", work, "--workers", "1")
            for n in names
        ]  # fmt: skip
        for p in procs:
            _, err = p.communicate(timeout=600)
            assert p.returncode == 0, err
        digests = {sources.demo_digest(single[n] / n) for n in names}
        _check_all_there(out, evaluations, digests)


def test_curate_runs_side_by_side_through_ray(tmp_path, four_cached_demos):
    pytest.importorskip("ray")
    single, work, cfg, evaluations = four_cached_demos
    names = sorted(single)[:2]
    for trial in range(10):
        out = tmp_path / f"ds{trial}"
        procs = [
            _dexman("curate", "--videos", single[n], "--out", out, "--config", cfg,
                    "--work", work, "--workers", "1", "--executor", "ray")
            for n in names
        ]  # fmt: skip
        for p in procs:
            _, err = p.communicate(timeout=600)
            assert p.returncode == 0, err
        _check_all_there(out, evaluations, {sources.demo_digest(single[n] / n) for n in names})


def test_a_worker_stops_when_its_run_is_killed(tmp_path, demo_src):
    videos = videos_with(tmp_path, demo_src, ("orphan",))
    out, cfg = tmp_path / "ds", tmp_path / "long.json"
    cfg.write_text(json.dumps({**CONFIG, "train": {**CONFIG["train"], "updates": 2000}}))
    p = _dexman("curate", "--videos", videos, "--out", out, "--config", cfg,
                env=os.environ | {"PYTHONUNBUFFERED": "1"})  # fmt: skip
    for line in p.stdout:  # killed in a long training stage, with no line to send for long
        if ": retarget done" in line:
            break
    time.sleep(1.0)
    children = Path(f"/proc/{p.pid}/task/{p.pid}/children").read_text().split()
    workers = [int(c) for c in children
               if "spawn_main" in Path(f"/proc/{c}/cmdline").read_text()]  # fmt: skip
    assert workers
    os.kill(p.pid, signal.SIGKILL)  # the parent only, not its process group
    p.wait()

    def running(w: int) -> bool:  # a zombie waiting for init to reap it has stopped
        try:
            return Path(f"/proc/{w}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
        except OSError:
            return False

    deadline = time.time() + 10
    while time.time() < deadline and any(running(w) for w in workers):
        time.sleep(0.2)
    assert not any(running(w) for w in workers), "the worker went on after its run was killed"


def test_a_full_stage_cache_is_named(tmp_path, demo_src, monkeypatch):
    videos = videos_with(tmp_path, demo_src, ("rest", "full"))
    out, cfg = tmp_path / "ds", curate.CurateConfig.from_dict(CONFIG)
    monkeypatch.setenv(FAULT_ENV, "full:train:enospc")
    report = curate.curate(videos, out, cfg, log=lambda m: None)
    rows = {r["demo"]: r for r in report["rows"]}
    assert "No space left on device" in rows["full"]["error"]
    assert rows["full"]["error"].startswith("train: ") and rows["rest"]["error"] is None
    assert not list((out / ".work").rglob("*.tmp"))
    # The result itself cannot be saved: it reaches the dataset through the pipe.
    monkeypatch.setenv(FAULT_ENV, "full:result:enospc")
    report = curate.curate(videos, out, cfg, log=lambda m: None)
    rows = {r["demo"]: r for r in report["rows"]}
    assert rows["full"]["error"] is None and rows["full"]["episodes"] >= 1
    assert "could not be saved" in rows["full"]["note"]
    assert datasets.check(out) == []


def test_live_lines_show_each_demos_stage_and_updates(capsys):
    from dexman import report

    live = report.LiveLines(True)
    live.update("box", "perceive", 0, 0)
    live.update("box", "train", 12, 48)
    live.update("cyl", "train", 3, 48)
    live.close("box")
    live.update("two", "retarget", 0, 0)  # takes the freed line
    assert live.slots == {"cyl": 2, "two": 1}
    live.close_all()
    err = capsys.readouterr().err
    assert "box: perceive (" in err and "box: train: 12/48 updates" in err
    assert "cyl: train: 3/48 updates" in err and "two: retarget (" in err
    quiet = report.LiveLines(False)  # a log: nothing drawn
    quiet.update("box", "train", 1, 2)
    assert capsys.readouterr().err == "" and not quiet.bars


def _camera_recording(path: Path, image_size, sidecars) -> Path:
    """A resting-hand demo as a camera records it (JPEG frames, depth with holes and range
    noise, intrinsics) plus ``sidecars``, without the generator's truth files."""
    spec = synthetic.SynthSpec(
        name="camera", frames=30, image_size=image_size, lift=0.0, move=(0.0, 0.0), turn=0.0,
        frame_format="jpeg", depth_holes=0.03, depth_noise_range=0.003, sidecars=sidecars,
    )  # fmt: skip
    p = synthetic.generate(spec, path, seed=0)
    for extra in ("truth.npz", "spec.json", "task.txt"):
        (p / extra).unlink()
    return p


@pytest.mark.xfail(
    strict=True,
    reason="known defect: the reach check at retarget refuses this resting-hand camera "
    "recording (the right wrist 0.12 m out of reach from 0.17 s to 0.90 s after placement); "
    "its alignment or the check is wrong, to be found, not loosened",
)
def test_a_recording_as_a_camera_gives_it_goes_through(tmp_path):
    """Only JPEG frames, depth with holes and range noise, intrinsics and the object's box in
    the first frame (plus hands.npz: MediaPipe finds no hand in the generator's renders) go
    through curate; the same folder without hands names what is missing, per demo."""
    videos = tmp_path / "videos"
    p = _camera_recording(videos / "camera", (96, 128), ("hands.npz", "box.json"))
    assert sorted(q.name for q in p.iterdir()) == [
        "box.json", "depth", "frames", "hands.npz", "intrinsics.json",
    ]  # fmt: skip
    shutil.copytree(p, videos / "no_hands")
    (videos / "no_hands" / "hands.npz").unlink()
    out = tmp_path / "ds"
    assert (
        run_cli("curate", "--videos", videos, "--out", out, "--config", write_config(tmp_path)) == 0
    )
    rows = {r["demo"]: r for r in json.loads((out / "report.json").read_text())["rows"]}
    good = rows["camera"]
    assert good["error"] is None and good["episodes"] >= 1
    prov = good["provenance"]
    assert prov["mesh"].startswith("reconstructed") and "box.json" in prov["masks"]
    assert prov["hands"] == "hands.npz" and prov["depth"] == "depth/"
    assert "hand" in rows["no_hands"]["error"] and rows["no_hands"]["episodes"] == 0
    assert datasets.check(out) == []


def _paste_real_hand(demo: Path) -> None:
    """Pastes the skin pixels of the real clip's open hand over the rendered hand of each frame
    (scaled to its mask's height), so that MediaPipe has a real hand to find."""
    import cv2

    cap = cv2.VideoCapture(str(CLIP))
    clip = [cap.read()[1] for _ in range(170)]
    for i, f in enumerate(sorted((demo / "frames").iterdir())):
        im = cv2.imread(str(f))
        ys, xs = np.nonzero(cv2.imread(str(demo / "hand_masks" / f"{f.stem}.png"), 0))
        crop = clip[110 + i % 60][30:310, 160:350]  # the open hand, 640x360 frames
        h = int(1.2 * np.ptp(ys))
        c = cv2.resize(crop, (h * crop.shape[1] // crop.shape[0], h))
        y0, x0 = max(int(ys.mean()) - h // 2, 0), max(int(xs.mean()) - c.shape[1] // 2, 0)
        region = im[y0 : y0 + h, x0 : x0 + c.shape[1]]
        c = c[: region.shape[0], : region.shape[1]]
        ycc = cv2.cvtColor(c, cv2.COLOR_BGR2YCrCb)
        skin = (ycc[..., 1] > 138) & (ycc[..., 1] < 175) & (ycc[..., 2] > 85) & (ycc[..., 2] < 130)
        skin = cv2.morphologyEx(skin.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
        region[skin > 0] = c[skin > 0]
        cv2.imwrite(str(f), im, [cv2.IMWRITE_JPEG_QUALITY, 90])


@pytest.mark.skipif(not CLIP.exists(), reason="needs ../shared/assets/hand_video")
def test_a_recording_of_frames_depth_intrinsics_and_a_box_goes_through(tmp_path):
    """The four files a camera gives, nothing else: MediaPipe finds the (real, pasted) hand,
    the hand is placed on the depth, the masks grow from the box, the mesh is reconstructed,
    and curate trains and evaluates it."""
    pytest.importorskip("mediapipe")
    videos = tmp_path / "videos"
    p = _camera_recording(videos / "camera", (240, 320), ("box.json", "hand_masks"))
    _paste_real_hand(p)
    shutil.rmtree(p / "hand_masks")
    assert sorted(q.name for q in p.iterdir()) == ["box.json", "depth", "frames", "intrinsics.json"]
    out = tmp_path / "ds"
    cfg = write_config(tmp_path)
    assert run_cli("curate", "--videos", videos, "--out", out, "--config", cfg) == 0
    (row,) = json.loads((out / "report.json").read_text())["rows"]
    assert row["error"] is None and row["stage"] == "evaluate", row
    prov = row["provenance"]
    assert prov["hands"].startswith("mediapipe") and "placed on the depth" in prov["hands"]
    assert prov["mesh"].startswith("reconstructed") and "box.json" in prov["masks"]
    # Evaluated (the clip's open hand is not the rendered grasp, so no success is asked for).
    assert 0.0 <= row["success_rate"] <= 1.0 and row["baseline_success_rate"] is not None


def _worker_raylets() -> list[int]:
    """The pids of this machine's Ray worker-node raylets (those offering CPUs), in start
    order."""
    found = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().decode(errors="replace").split("\0")
        except OSError:
            continue
        if cmd and cmd[0].endswith("raylet/raylet"):
            res = next((c for c in cmd if c.startswith("--static_resource_list=")), "")
            if ",CPU," in f",{res.split('=', 1)[-1]}":
                found.append((d.stat().st_ctime, int(d.name)))
    return [pid for _, pid in sorted(found)]


@pytest.mark.slow
def test_a_ray_cluster_that_loses_a_node_finishes_the_batch(tmp_path, demo_src):
    """A head and two worker nodes (separate ``ray start`` processes, one CPU each); one
    worker node is killed while it runs a demo: the run finishes, every demo is in the
    dataset exactly once, and the report names the demo that ran again."""
    import signal
    import subprocess
    import sys
    import threading

    ray = pytest.importorskip("ray")
    ray_cli = str(Path(sys.executable).parent / "ray")
    from tests._browser import free_port

    port = free_port()
    start = [ray_cli, "start", "--disable-usage-stats"]
    subprocess.run([*start, "--head", f"--port={port}", "--num-cpus=0",
                    "--include-dashboard=false"], check=True, capture_output=True)  # fmt: skip
    try:
        for n in ("a", "b"):
            subprocess.run([*start, f"--address=127.0.0.1:{port}", "--num-cpus=1",
                            f"--node-name=node_{n}"], check=True, capture_output=True)  # fmt: skip
        videos, out = videos_with(tmp_path, demo_src, ("d0", "d1", "d2")), tmp_path / "ds"
        killed = []

        def kill_a_node() -> None:  # once the demos run, end the first worker node
            while not list((out / ".work").glob("*/*/perceive.done.json")):
                time.sleep(0.2)
            pid = _worker_raylets()[0]
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

        threading.Thread(target=kill_a_node, daemon=True).start()
        report = curate.curate(videos, out, curate.CurateConfig.from_dict(CONFIG),
                               executor="ray", address=f"127.0.0.1:{port}", workers=2,
                               log=lambda m: None)  # fmt: skip
    finally:
        ray.shutdown()
        subprocess.run([ray_cli, "stop", "--force"], capture_output=True)
    assert killed
    rows = {r["demo"]: r for r in report["rows"]}
    assert all(r["error"] is None and r["episodes"] >= 1 for r in rows.values()), rows
    assert len(report["retried"]) >= 1 and all(rows[d]["retries"] >= 1 for d in report["retried"])
    assert all("Ray worker or node was lost" in rows[d]["note"] for d in report["retried"])
    ds = datasets.load(out)
    per_demo = [json.loads(e["meta"])["demo"] for e in ds.episodes]
    assert {d: per_demo.count(d) for d in rows} == {d: r["episodes"] for d, r in rows.items()}
    keys = [(json.loads(e["meta"])["demo"], json.loads(e["meta"])["rollout"]) for e in ds.episodes]
    assert len(set(keys)) == len(keys)
