"""Dataset scale: what an append costs as the dataset grows, and the time to write and to read
back every episode, for dexman's writer and LeRobot's own (``LeRobotDataset``) side by side.

Also the cost of an episode's two camera views (render and H.264 encode, and the bytes), at
the default 96×128 and at 224×224.

Each episode has 60 frames of 174 float32 values (a 58-D state, velocity and action), as
curated skills do. Episodes are appended one at a time, as ``dexman curate`` appends a demo's
rollouts; the cost of an append at N episodes is the median (and the mean) over the 40 appends
that follow the N-th. Reading back loads every frame into memory.

    python benchmarks/datasets.py --quick --json

``--quick`` stops LeRobot's writer at 1,000 episodes (its appends are much slower); dexman's
always goes to 10,000.
"""

from __future__ import annotations

import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from dexman import datasets

from _common import main

# This file has the name of Hugging Face's `datasets`, which LeRobot imports: its folder leaves
# the module search path once _common is in.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

FRAMES, DIM, FPS = 60, 58, 30
MILESTONES = (10, 1000, 10000)
WINDOW = 40  # appends timed after each milestone


def episode(k: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(k)
    return {
        name: rng.normal(size=(FRAMES, DIM)).astype(np.float32)
        for name in ("observation.state", "observation.velocity", "action")
    }


def _fill(append, total: int) -> tuple[dict[int, float], dict[int, float], float]:
    """Appends ``total`` + WINDOW episodes; returns the median and the mean append time (s)
    after each milestone up to ``total``, and the wall time of the first ``total`` appends."""
    costs: dict[int, list[float]] = {m: [] for m in MILESTONES if m <= total}
    t_all = time.perf_counter()
    for k in range(total + WINDOW):
        if k == total:
            wall = time.perf_counter() - t_all
        t0 = time.perf_counter()
        append(k)
        dt = time.perf_counter() - t0
        for m in costs:
            if m <= k < m + WINDOW:
                costs[m].append(dt)
    median = {m: float(np.median(v)) for m, v in costs.items()}
    return median, {m: float(np.mean(v)) for m, v in costs.items()}, wall


def bench_dexman(root: Path, total: int) -> dict:
    w = datasets.DatasetWriter(root, FPS)

    def append(k):
        w.add_episodes([datasets.Episode(episode(k), "lift the box", {"k": k})], key=f"ep{k}")

    costs, means, wall = _fill(append, total)
    t0 = time.perf_counter()
    ds = datasets.load(root)
    table = ds.to_arrow()
    read = time.perf_counter() - t0
    assert table.num_rows == (total + WINDOW) * FRAMES and len(ds) == total + WINDOW
    return {"costs": costs, "means": means, "write_s": wall, "read_s": read}


def bench_lerobot(root: Path, total: int) -> dict | None:
    try:  # the standalone package of LeRobot's dataset module, or LeRobot itself
        from ledataset.datasets.lerobot_dataset import LeRobotDataset
    except ImportError:
        try:
            from lerobot.datasets.lerobot_dataset import LeRobotDataset
        except ImportError:
            return None
    import datasets as hf  # Hugging Face's: its per-episode progress bars would flood the output

    hf.disable_progress_bars()
    features = {
        name: {"dtype": "float32", "shape": (DIM,), "names": None}
        for name in ("observation.state", "observation.velocity", "action")
    }
    ds = LeRobotDataset.create(
        "local/bench", FPS, features=features, root=root, robot_type="g1", use_videos=False
    )

    def append(k):
        for frame in range(FRAMES):
            ds.add_frame({n: a[frame] for n, a in episode(k).items()} | {"task": "lift the box"})
        ds.save_episode()

    costs, means, wall = _fill(append, total)
    t0 = time.perf_counter()
    ds.finalize()
    wall += time.perf_counter() - t0
    t0 = time.perf_counter()
    back = LeRobotDataset("local/bench", root=root)
    rows = back.hf_dataset.with_format("arrow")[:]
    read = time.perf_counter() - t0
    assert len(rows) == (total + WINDOW) * FRAMES
    return {"costs": costs, "means": means, "write_s": wall, "read_s": read}


def bench_views(size: tuple[int, int], frames: int = FRAMES) -> dict:
    """Renders and encodes one episode's two camera views at ``size`` (H, W): the robot
    moving its arms over a box on the table, as curated episodes show it."""
    import trimesh

    from dexman import cameras, video
    from dexman import robot as robot_mod

    robot = robot_mod.load(robot_mod.DEFAULT_ROBOT)
    box = trimesh.creation.box(extents=(0.06, 0.2, 0.08))
    table = {"size": [0.8, 1.2], "thickness": 0.04, "center": [0.45, 0.0], "height": 0.75}
    scene = cameras.Scene(robot, box.vertices, box.faces, table)
    meta = {"robot_base": np.eye(4).tolist(), "camera": None}
    views = cameras.episode_cameras(meta, robot, *size)
    rng = np.random.default_rng(0)
    q0 = robot.neutral()
    q = q0 + 0.3 * np.sin(np.linspace(0, 3, frames))[:, None] * rng.uniform(-1, 1, robot.dof)
    q = np.clip(q, robot.limits[:, 0], robot.limits[:, 1])
    poses = np.tile(np.eye(4), (frames, 1, 1, 1))
    poses[:, 0, :3, 3] = [0.4, 0.0, 0.79]
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, cam in views.items():
            t0 = time.perf_counter()
            clip = cameras.render(scene, cam, q, poses)
            t1 = time.perf_counter()
            video.encode_mp4(clip, Path(tmp) / f"{name}.mp4", FPS)
            t2 = time.perf_counter()
            out[name] = (t1 - t0, t2 - t1, (Path(tmp) / f"{name}.mp4").stat().st_size)
    h, w = size
    return {
        f"views_{h}x{w}_render_s_per_episode": sum(v[0] for v in out.values()),
        f"views_{h}x{w}_encode_s_per_episode": sum(v[1] for v in out.values()),
        f"views_{h}x{w}_video_bytes_per_episode": sum(v[2] for v in out.values()),
    }


def run(quick: bool) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix="dexman-bench-datasets-"))
    try:
        ours = bench_dexman(tmp / "dexman", MILESTONES[-1])
        theirs = bench_lerobot(tmp / "lerobot", 1000 if quick else MILESTONES[-1])
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    out = {"episode_frames": FRAMES, "floats_per_frame": 3 * DIM}
    for size in ((96, 128), (224, 224)):  # two camera views of one 60-frame episode
        out |= bench_views(size)
    for m, c in ours["costs"].items():
        out[f"dexman_append_ms_at_{m}"] = 1e3 * c
        out[f"dexman_append_mean_ms_at_{m}"] = 1e3 * ours["means"][m]
    first, last = ours["costs"][MILESTONES[0]], ours["costs"][MILESTONES[-1]]
    out["dexman_append_growth_10_to_10000"] = last / first
    out["dexman_write_s_10000"] = ours["write_s"]
    out[f"dexman_read_s_{MILESTONES[-1] + WINDOW}"] = ours["read_s"]
    if theirs is None:
        out["lerobot"] = "not installed (pip install 'dexman[dev]')"
        return out
    n = max(theirs["costs"])
    for m, c in theirs["costs"].items():
        out[f"lerobot_append_ms_at_{m}"] = 1e3 * c
        out[f"lerobot_append_mean_ms_at_{m}"] = 1e3 * theirs["means"][m]
        out[f"append_cost_ratio_lerobot_over_dexman_at_{m}"] = c / ours["costs"][m]
    out[f"lerobot_append_growth_10_to_{n}"] = theirs["costs"][n] / theirs["costs"][MILESTONES[0]]
    out[f"lerobot_write_s_{n}"] = theirs["write_s"]
    out[f"lerobot_read_s_{n + WINDOW}"] = theirs["read_s"]
    return out


if __name__ == "__main__":
    main(run, __doc__)
