"""The summary of a curation run: one row per demo, a table of them, and a progress bar."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from dexman._artifacts import atomic_write

__all__ = ["LiveLines", "progress", "row", "summary_table", "write"]


def row(res, metrics: dict, episodes: int) -> dict:
    """A demo's report row: ``demo``, ``source``, ``digest`` (of its content), ``stage``
    reached, ``success_rate``, ``E_r`` (rad), ``E_t`` (m), ``baseline_success_rate``,
    ``mask_iou``, ``training`` (the updates trained, the kept policy's update and why
    training stopped: :func:`dexman.rl.runs.evaluate`), ``episodes`` (its episodes in the
    dataset), ``seconds`` (wall), ``stage_seconds``, ``error`` (None when it got through),
    ``note`` (why a demo was skipped, or that it was run again), ``retries`` (runs after a
    lost Ray worker or node), ``provenance`` (what produced each perceived quantity:
    :attr:`~dexman.perception.HandObjectTrack.provenance`) and ``placement`` (the placement
    for reach and the object's collision shape: :class:`dexman.stages.scene.PlacedScene`)."""
    return {
        "demo": res.demo,
        "source": res.source,
        "digest": res.digest,
        "stage": res.stage,
        "success_rate": metrics.get("success_rate"),
        "E_r": metrics.get("E_r"),
        "E_t": metrics.get("E_t"),
        "baseline_success_rate": metrics.get("baseline_success_rate"),
        "mask_iou": metrics.get("mask_iou"),
        "training": metrics.get("training"),
        "episodes": episodes,
        "seconds": res.seconds,
        "stage_seconds": res.times,
        "error": res.error,
        "note": res.note,
        "retries": getattr(res, "retries", 0),
        "provenance": metrics.get("provenance"),
        "placement": metrics.get("placement"),
    }


def _fmt(v, pct=False) -> str:
    if v is None:
        return "-"
    return f"{v:.0%}" if pct else f"{v:.3f}"


def summary_table(rows: list[dict]) -> str:
    """The rows as an aligned text table, one line per demo."""
    head = ["demo", "stage", "success", "E_r", "E_t", "mask IoU", "episodes", "time", "error"]
    body = [
        [
            r["demo"],
            r["stage"] or "-",
            _fmt(r["success_rate"], pct=True),
            _fmt(r["E_r"]),
            _fmt(r["E_t"]),
            _fmt(r["mask_iou"]),
            str(r["episodes"]),
            f"{r['seconds']:.0f} s",
            (r["error"] or "")[:60],
        ]
        for r in rows
    ]
    widths = [max(len(x) for x in col) for col in zip(head, *body, strict=True)]
    lines = [
        "  ".join(x.ljust(w) for x, w in zip(row, widths, strict=True)) for row in [head, *body]
    ]
    return "\n".join(lines)


def progress(total: int, initial: int):
    """A tqdm bar of demos on stderr, disabled when stderr is not a terminal."""
    from tqdm import tqdm

    return tqdm(
        total=total, initial=initial, unit="demo", file=sys.stderr, disable=not sys.stderr.isatty()
    )


def run_id() -> str:
    """A name for this run, unique across the hosts and processes sharing a dataset."""
    import os
    import socket

    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    return f"{stamp}-{socket.gethostname()}-{os.getpid()}"


class LiveLines:
    """One live line per running demo in a terminal (below the bar of demos): its stage and,
    while it trains, the updates done. Disabled (a log) it draws nothing: the plain lines of
    each stage are the record there."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self.bars: dict[str, object] = {}
        self.slots: dict[str, int] = {}

    def update(self, name: str, stage: str, done: int, total: int) -> None:
        """``name``'s ``stage`` has ``done`` of ``total`` units (0 of 0: just started)."""
        if not self.enabled:
            return
        from tqdm import tqdm

        desc = f"{name}: {stage}"
        # A stage without a count (perception, retargeting) shows its name and its time.
        fmt = "{desc}: {n}/{total} updates |{bar}| {elapsed}<{remaining}" if total else (
            "{desc} ({elapsed})"
        )  # fmt: skip
        bar = self.bars.get(name)
        if bar is None:
            slot = min(set(range(1, len(self.slots) + 2)) - set(self.slots.values()))
            self.slots[name] = slot
            bar = self.bars[name] = tqdm(desc=desc, bar_format=fmt, total=total or None,
                                         file=sys.stderr, position=slot, leave=False,
                                         dynamic_ncols=True)  # fmt: skip
        bar.set_description_str(desc, refresh=False)
        bar.bar_format = fmt
        bar.total = total or None
        bar.n = done
        bar.refresh()

    def close(self, name: str) -> None:
        bar = self.bars.pop(name, None)
        self.slots.pop(name, None)
        if bar is not None:
            bar.close()

    def close_all(self) -> None:
        for name in list(self.bars):
            self.close(name)


def write(out: Path, videos: Path, cfg_hash: str, names: list[str], rows: list[dict],
          interrupted: bool, started: float, log=print) -> dict:  # fmt: skip
    """The run's report: ``rows`` put in the order of the demos ``names``, totals
    (``demos``, ``processed``: through every stage, ``episodes``, ``seconds`` since the
    ``started`` perf-counter time) and ``run`` (:func:`run_id`); logged as a table.

    It is written to ``out/reports/<run>.json``. ``out/report.json`` is the dataset's report:
    every demo's latest row (by content digest) over all the runs that wrote to it, with
    ``runs`` listing their reports. It is updated under the dataset's lock, so runs side by
    side never overwrite each other's rows."""
    from dexman.datasets import dataset_lock
    from dexman.stages import stage_names

    last = stage_names()[-1]
    order = {n: k for k, n in enumerate(names)}
    rows.sort(key=lambda r: order[r["demo"]])
    run = run_id()
    for r in rows:
        r["run"], r["config_hash"] = run, cfg_hash
    report = {
        "run": run,
        "videos": str(videos),
        "dataset": str(out),
        "config_hash": cfg_hash,
        "demos": len(names),
        "processed": sum(1 for r in rows if r["error"] is None and r["stage"] == last),
        "episodes": sum(r["episodes"] for r in rows),
        "interrupted": interrupted,
        "retried": [r["demo"] for r in rows if r.get("retries")],
        "seconds": time.perf_counter() - started,
        "rows": rows,
    }
    try:
        atomic_write(out / "reports" / f"{run}.json",
                     lambda p: p.write_text(json.dumps(report, indent=2)))  # fmt: skip
        with dataset_lock(out):
            merged = _merged(out / "report.json", report, last)
            atomic_write(out / "report.json", lambda p: p.write_text(json.dumps(merged, indent=2)))
            if (out / "meta" / "info.json").exists():
                card = dataset_card(out, merged)
                atomic_write(out / "README.md", lambda p: p.write_text(card))
    except Exception as exc:  # the report is a summary: its loss must not hide the run
        log(f"could not write the report in {out}: {exc}")
    log(summary_table(rows))
    return report


def _merged(path: Path, report: dict, last: str) -> dict:
    """The dataset's report at ``path`` with the run's rows in place of earlier rows of the
    same demo content."""
    try:
        old = json.loads(path.read_text())
        rows, runs = list(old["rows"]), list(old.get("runs", []))
    except (OSError, ValueError, KeyError, TypeError):
        rows, runs = [], []
    mine = {r["digest"] or r["demo"] for r in report["rows"]}
    rows = [r for r in rows if (r.get("digest") or r.get("demo")) not in mine] + report["rows"]
    return {
        "dataset": report["dataset"],
        "runs": [*runs, f"reports/{report['run']}.json"],
        "demos": len(rows),
        "processed": sum(1 for r in rows if r.get("error") is None and r.get("stage") == last),
        "episodes": sum(r.get("episodes", 0) for r in rows),
        "rows": rows,
    }


FEATURE_TEXT = {
    "observation.state": "joint positions, rad",
    "observation.velocity": "joint velocities, rad/s",
    "action": "PD joint targets, rad",
    "observation.object_pose": "object pose, world frame: x, y, z (m), qw, qx, qy, qz",
    "observation.wrist_pose": "wrist poses, world frame: x, y, z (m), qw, qx, qy, qz",
    "observation.keypoints": "robot hand keypoints, world frame, m",
    "reference.q": "retargeted joint positions at the episode's frames, rad",
    "reference.object_pose": "the demo's object pose, as observation.object_pose",
    "reference.human_keypoints": "the human's hand keypoints, world frame, m",
    "reference.human_valid": "whether each hand was seen",
    "next.reward": "step reward",
    "next.done": "true at the episode's last frame",
    "observation.images.third_person": "the demo's camera, rendered",
    "observation.images.head": "the robot's head camera, rendered",
}


def dataset_card(out: Path, merged: dict) -> str:
    """The dataset's ``README.md``: what it holds (the summary table of every demo), the robot,
    the features and how to load it."""
    info = json.loads((out / "meta" / "info.json").read_text())
    feats = info["features"]
    rows = []
    for name, f in feats.items():
        if name in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
            continue
        text = FEATURE_TEXT.get(name, "reward term" if name.startswith("reward.") else "")
        rows.append(f"| `{name}` | {f['dtype']} | {tuple(f['shape'])} | {text} |")
    cams = [k for k, f in feats.items() if f["dtype"] == "video"]
    fps = f"{info['fps']:g}"
    delta = "{'action': [t / " + fps + " for t in range(16)]}"
    return f"""---
tags: [LeRobot, robotics, dexterous-manipulation, bimanual, dexman]
---
# {out.name}

Bimanual dexterous skills of a {info.get("robot_type")} robot (Unitree G1 with two Shadow
hands) in simulation, learnt from human demonstrations and curated by dexman: every episode
is a successful rollout of a policy that tracks its demo.

- **{info["total_episodes"]} episodes**, {info["total_frames"]} frames at {info["fps"]:g} fps,
  {info["total_tasks"]} task(s); LeRobot dataset format {info["codebase_version"]}.
- Camera views: {", ".join(f"`{c}`" for c in cams) or "none"}.

## Demos

```
{summary_table(merged["rows"])}
```

## Features

Every feature is 1-D, with a name per value in `meta/info.json`. Poses are position and
quaternion (scalar first, kept on one hemisphere within an episode). `meta/stats.json` has
per-feature count, mean, std, min, max and the 1/10/50/90/99 % quantiles (images per channel,
in [0, 1]). Each episode's metadata (`meta/episodes/`, column `meta`, JSON) holds its demo,
the object mesh under `assets/`, the tracking errors E_t (m) and E_r (rad), the camera, the
config hash and the seed.

| feature | dtype | shape | what |
|---|---|---|---|
{chr(10).join(rows)}

## Loading

```python
from lerobot.datasets.lerobot_dataset import LeRobotDataset  # or ledataset.datasets...
ds = LeRobotDataset("local/{out.name}", root="{out.resolve()}",
                    delta_timestamps={delta})

from dexman import datasets                                 # numpy, Arrow, torch views
ds = datasets.load("{out.resolve()}")

import datasets as hf                                       # the frames, without videos
hf.load_dataset("parquet", data_files="{out.resolve()}/data/*/*.parquet", split="train")
```
"""
