"""``dexman view``: an episode as a rerun recording, read back with rerun's own reader."""

from __future__ import annotations

import numpy as np
import pytest

from dexman import cli, datasets, robot
from dexman.features import poses4x4
from tests.test_lerobot import skills  # noqa: F401 (a fixture)

rr = pytest.importorskip("rerun")


def _chunks(path):
    from rerun.chunk import RrdReader

    out: dict[str, dict[str, list]] = {}
    for ch in RrdReader(path).stream():
        rb = ch.to_record_batch()
        kind = "static" if ch.is_static else "frames"
        cols = out.setdefault(ch.entity_path, {}).setdefault(kind, [])
        cols.extend(
            {n: rb.column(i)[r].as_py() for i, n in enumerate(rb.schema.names)}
            for r in range(rb.num_rows)
        )
    return out


def test_an_episode_is_a_recording_of_the_robot_the_object_the_human_and_the_rewards(
    tmp_path,
    skills,  # noqa: F811
):
    out = tmp_path / "ep.rrd"
    assert cli.main(["view", str(skills), "--episode", "1", "--out", str(out)]) == 0
    ent = _chunks(out)
    ds = datasets.load(skills)
    ep = ds.episode(1)
    L = len(ep["observation.state"])
    g1 = robot.load(ds.info["robot_type"])
    bodies = {f"/world/robot/{g1.body_names[g.body]}" for g in g1.geoms()}
    for path in bodies | {"/world/object", "/world/reference/object"}:
        assert "Mesh3D:vertex_positions" in ent[path]["static"][0], path
        assert len(ent[path]["frames"]) == L, path
    for path in ("/world/human/left", "/world/human/right", "/world/robot_keypoints",
                 "/world/contacts", "/reward/total", "/reward/contact", "/reward/object",
                 "/reward/imitation", "/error/position", "/error/rotation"):  # fmt: skip
        assert len(ent[path]["frames"]) == L, path
    # The values are the episode's: the object where the dataset has it, frame by frame.
    got = np.array([r["Transform3D:translation"][0] for r in ent["/world/object"]["frames"]])
    want = poses4x4(ep["observation.object_pose"].reshape(L, -1, 7))[:, 0, :3, 3]
    assert np.allclose(got, want, atol=1e-6)
    total = np.array([r["Scalars:scalars"][0] for r in ent["/reward/total"]["frames"]])
    assert np.allclose(total, ep["next.reward"], atol=1e-5)
    frames = [r["frame"] for r in ent["/world/object"]["frames"]]
    assert frames == list(range(L))
    # The contact prior's pairs appear while the human hand is on the object.
    assert any(r.get("LineStrips3D:strips") for r in ent["/world/contacts"]["frames"])


def test_a_training_runs_rollout_is_a_recording_too(tmp_path, skills):  # noqa: F811
    run = next(p.parent for p in (skills / ".work").rglob("task.npz"))
    out = tmp_path / "run.rrd"
    assert cli.main(["view", str(run), "--out", str(out)]) == 0
    ent = _chunks(out)
    n = len(ent["/world/object"]["frames"])
    assert n > 1 and len(ent["/reward/total"]["frames"]) == n
    assert len(ent["/world/human/left"]["frames"]) == n


def test_view_names_a_missing_episode(tmp_path, skills, capsys):  # noqa: F811
    assert cli.main(["view", str(skills), "--episode", "99", "--out", str(tmp_path / "x")]) == 2
    assert "episode" in capsys.readouterr().err


@pytest.mark.slow
def test_the_served_viewer_shows_the_robot_and_the_object(tmp_path, skills):  # noqa: F811
    import os
    import subprocess
    import sys

    import cv2

    from tests import _browser

    if _browser.chromium() is None:
        pytest.skip("no chromium (make install puts Debian's there)")
    pytest.importorskip("websockets")
    web, grpc = _browser.free_port(), _browser.free_port()
    cmd = [
        sys.executable,
        "-m",
        "dexman.cli",
        "view",
        str(skills),
        "--episode",
        "0",
        "--out",
        str(tmp_path / "ep.rrd"),
        "--serve",
        "--web-port",
        str(web),
        "--grpc-port",
        str(grpc),
    ]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    server = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, env=env)
    try:
        line = ""
        while "web viewer" not in line:
            line = server.stdout.readline()
            assert line, "dexman view --serve ended before serving"
        url = line.split(": ", 1)[1].split()[0]
        png = _browser.screenshot(url, wait=60.0)
    finally:
        server.terminate()
        server.wait(30)
    (tmp_path / "viewer.png").write_bytes(png)
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    h, s, v = cv2.split(cv2.cvtColor(img, cv2.COLOR_BGR2HSV).astype(int))
    # The object is orange, the hands blue, the table brown (dexman.cameras' colours), shaded.
    orange = ((h >= 8) & (h <= 22) & (s > 150) & (v > 150)).sum()
    blue = ((h >= 100) & (h <= 115) & (s > 80) & (v > 120)).sum()
    brown = ((h >= 8) & (h <= 20) & (s > 80) & (s <= 150) & (v > 60) & (v < 170)).sum()
    assert orange > 200 and blue > 1000 and brown > 20_000, (orange, blue, brown)
