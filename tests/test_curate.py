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

from dexman import cli, curate, datasets, executors
from dexman.sources import synthetic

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
    v = tmp_path / "videos"
    for n in names:
        shutil.copytree(demo_src, v / n)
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
    assert e["action"].shape == (L, 58) and e["observation.object_pose"].shape == (L, 1, 4, 4)
    assert e["reference.human_keypoints"].shape == (L, 2, 9, 3)
    assert not e["reference.human_valid"][:, 0].any() and e["reference.human_valid"][:, 1].all()
    m = e["meta"]
    assert m["demo"] == "rest" and m["success"] and m["config_hash"] == report["config_hash"]
    assert 0.2 < m["mask_iou"] <= 1.0 and m["E_t"] < 0.03
    assert (out / m["object_mesh"]).exists() and m["dexman_version"]
    assert ds.tasks == ["grasp the box with the right hand"]
    names = ds.info["features"]["observation.state"]["names"]
    assert len(names) == 58 and names[0] == "left_shoulder_pitch_joint"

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
    monkeypatch.setenv(curate.FAULT_ENV, "rest_kill:train:kill")
    report = curate.curate(videos, out, cfg, workers=2, log=lambda m: None)
    rows = {r["demo"]: r for r in report["rows"]}
    assert "killed by SIGKILL" in rows["rest_kill"]["error"]
    assert rows["rest_kill"]["stage"] == "retarget"  # the stages before it are kept
    assert rows["rest"]["error"] is None and rows["rest_raise"]["error"] is None
    monkeypatch.setenv(curate.FAULT_ENV, "rest:evaluate:raise")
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

    monkeypatch.setattr(datasets.DatasetWriter, "add_episode", full)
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


def test_a_run_stopped_between_two_episodes_of_a_demo_completes_it(tmp_path, demo_src):
    videos = videos_with(tmp_path, demo_src)
    out, cfg = tmp_path / "ds", curate.CurateConfig.from_dict(CONFIG)
    real = datasets.DatasetWriter.add_episode
    calls = []

    def stop_at_second(self, *a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(self, *a, **k)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(datasets.DatasetWriter, "add_episode", stop_at_second)
        with pytest.raises(KeyboardInterrupt):
            curate.curate(videos, out, cfg, log=lambda m: None)
    assert len(datasets.load(out)) == 1
    report = curate.curate(videos, out, cfg, log=lambda m: None)
    ds = datasets.load(out)
    rollouts = [json.loads(e["meta"])["rollout"] for e in ds.episodes]
    assert sorted(rollouts) == list(range(report["rows"][0]["episodes"] + 1))
    assert len(ds) == round(report["rows"][0]["success_rate"] * CONFIG["rollouts"]) >= 2


def test_a_cached_stage_that_does_not_load_is_recomputed_with_what_follows(tmp_path, demo_src):
    videos = videos_with(tmp_path, demo_src)
    cfg, work = curate.CurateConfig.from_dict(CONFIG), tmp_path / "work"
    curate.curate(videos, tmp_path / "ds", cfg, work=work, log=lambda m: None)
    wd = work / cfg.hash() / "rest"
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
