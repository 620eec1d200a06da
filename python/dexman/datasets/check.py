"""Checking a dataset against itself (:func:`check`, ``dexman inspect --check``)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from dexman.datasets.layout import (
    DATA_PATH,
    EPISODES_PATH,
    INDEX_COLUMNS,
    VIDEO_PATH,
    _listed,
    _next_file,
    _read_episodes,
    _read_info,
    _read_rows,
    _video_keys,
)
from dexman.errors import DatasetError


def episode_problems(info: dict, episodes: list[dict]) -> list[str]:
    """What is wrong with the committed episodes' metadata rows against ``info.json``:
    episode indices not 0..N-1, frame ranges not contiguous or not summing to
    ``total_frames``. Reads no file: :func:`dexman.datasets.load` runs it on every open."""
    n, frames = info["total_episodes"], info["total_frames"]
    problems = []
    if [e["episode_index"] for e in episodes] != list(range(n)):
        have = sorted(e["episode_index"] for e in episodes)
        shown = have if len(have) <= 12 else [*have[:6], "...", *have[-6:]]
        problems.append(
            f"meta/episodes: episode indices {shown}, not 0..{n - 1} as info.json's "
            f"total_episodes {n} says"
        )
    at = 0
    for e in episodes:
        if e["dataset_from_index"] != at or e["dataset_to_index"] - at != e["length"]:
            problems.append(
                f"episode {e['episode_index']}: frames [{e['dataset_from_index']}, "
                f"{e['dataset_to_index']}) of length {e['length']}, expected to start at {at}"
            )
        at = e["dataset_to_index"]
    if episodes and at != frames:
        problems.append(f"meta/episodes: {at} frames, info.json's total_frames says {frames}")
    return problems


def leftovers(path: str | os.PathLike) -> list[str]:
    """The files an append that did not finish left (relative paths): those at and after
    the next file index ``info.json`` names. They are not damage: the next append removes
    them (:class:`dexman.datasets.DatasetWriter`), and :func:`check` leaves them out."""
    root = Path(path)
    try:
        info = _read_info(root)
    except DatasetError:
        return []
    nxt = _next_file(root, info)
    templates = [DATA_PATH, EPISODES_PATH]
    templates += [VIDEO_PATH.replace("{video_key}", k) for k in _video_keys(info)]
    return [
        template.format(chunk_index=c, file_index=f)
        for template in templates
        for c, f in _listed(root, template)
        if (c, f) >= nxt
    ]


def check(path: str | os.PathLike, deep: bool = True) -> list[str]:
    """Checks a dataset against itself; returns the problems found (empty when it is sound).

    Checked: ``info.json`` (readable, v3.0, features and totals), the tasks and every
    episodes file (readable; :func:`episode_problems`; tasks known), ``stats.json``
    (readable; every non-video feature's stats over ``total_frames`` frames), every data file
    (present; a readable footer; its row count and columns as its episodes and the features
    say) and assets the episodes name. Files an interrupted append left are not problems
    (:func:`leftovers`). With ``deep``, every data file is also read whole and its ``index``,
    ``episode_index`` and ``frame_index`` columns are checked row by row.
    """
    import pyarrow.parquet as pq

    root = Path(path)
    try:
        if not (root / "meta" / "info.json").exists():
            return [f"{root}: not a dataset (no meta/info.json)"]
        info = _read_info(root)
        episodes = _read_episodes(root, info)
    except DatasetError as exc:
        return [str(exc)]
    problems: list[str] = []
    try:
        tasks = {r["task"] for r in _read_rows(root / "meta" / "tasks.parquet")}
    except DatasetError as exc:
        problems.append(str(exc))
        tasks = None
    problems += episode_problems(info, episodes)
    problems += _check_stats(root, info)
    by_file: dict[tuple[int, int], list[dict]] = {}
    for e in episodes:
        k = e["episode_index"]
        if tasks is not None and not set(e["tasks"]) <= tasks:
            problems.append(f"episode {k}: task {e['tasks']} not in meta/tasks.parquet")
        asset = json.loads(e.get("meta") or "{}").get("object_mesh")
        if asset and not (root / asset).resolve().is_relative_to(root.resolve()):
            problems.append(f"episode {k}: its object mesh {asset} is outside the dataset")
        elif asset and not (root / asset).exists():
            problems.append(f"episode {k}: its object mesh {asset} is missing")
        by_file.setdefault((e["data/chunk_index"], e["data/file_index"]), []).append(e)
    want = {k for k, f in info["features"].items() if f.get("dtype") != "video"}
    problems += _check_videos(root, info, episodes, deep)
    for (c, f), eps in sorted(by_file.items()):
        rel = info.get("data_path", DATA_PATH).format(chunk_index=c, file_index=f)
        p = root / rel
        if not p.exists():
            problems.append(f"{rel}: missing (episodes {eps[0]['episode_index']}..)")
            continue
        try:
            meta = pq.read_metadata(p)
            names = set(pq.read_schema(p).names)
        except (OSError, ValueError) as exc:
            problems.append(f"{rel}: unreadable ({exc})")
            continue
        expect = sum(e["length"] for e in eps)
        if meta.num_rows != expect:
            problems.append(f"{rel}: {meta.num_rows} rows, its episodes have {expect} frames")
        if want - names:
            problems.append(f"{rel}: lacks the columns {sorted(want - names)}")
        if not deep or want - names:
            continue
        try:
            t = pq.read_table(p)
        except (OSError, ValueError) as exc:
            problems.append(f"{rel}: unreadable ({exc})")
            continue
        index, epi = np.asarray(t["index"]), np.asarray(t["episode_index"])
        fi = np.asarray(t["frame_index"])
        for e in eps:
            rows = epi == e["episode_index"]
            lo, L = e["dataset_from_index"], e["length"]
            if not (
                rows.sum() == L
                and np.array_equal(index[rows], np.arange(lo, lo + L))
                and np.array_equal(fi[rows], np.arange(L))
            ):
                problems.append(
                    f"{rel}: the rows of episode {e['episode_index']} are not its frames "
                    f"{lo}..{lo + L - 1} in order"
                )
    return problems


def _check_stats(root: Path, info: dict) -> list[str]:
    """``meta/stats.json`` is readable and holds every non-video feature's stats over all
    ``total_frames`` frames (LeRobot normalises by it)."""
    rel = "meta/stats.json"
    try:
        stats = json.loads((root / rel).read_text())
    except FileNotFoundError:
        return [f"{rel}: missing"] if info["total_episodes"] else []
    except (OSError, ValueError) as exc:
        return [f"{rel}: unreadable ({exc})"]
    if not isinstance(stats, dict):
        return [f"{rel}: not a JSON object of features"]
    problems = []
    for name, feat in info["features"].items():
        if name in INDEX_COLUMNS or feat.get("dtype") == "video":
            continue
        got = stats.get(name)
        if not isinstance(got, dict):
            problems.append(f"{rel}: no stats of {name}")
        elif got.get("count") != [info["total_frames"]]:
            problems.append(
                f"{rel}: the stats of {name} count {got.get('count')} frames, the dataset has "
                f"{info['total_frames']}"
            )
    return problems


def _check_videos(root: Path, info: dict, episodes: list[dict], deep: bool) -> list[str]:
    """Every episode's video files exist and, read (with ``deep``: decoded), hold its
    frames."""
    keys = _video_keys(info)
    if not keys:
        return []
    if not info.get("video_path"):
        return [f"meta/info.json: video features {keys} but no video_path"]
    import av

    problems, frames = [], {}
    for e in episodes:
        for k in keys:
            try:
                c, f = e[f"videos/{k}/chunk_index"], e[f"videos/{k}/file_index"]
                end = round(e[f"videos/{k}/to_timestamp"] * info["fps"])
            except (KeyError, TypeError):
                problems.append(f"episode {e['episode_index']}: no video file of {k} listed")
                continue
            rel = info["video_path"].format(video_key=k, chunk_index=c, file_index=f)
            if rel not in frames:
                try:
                    with av.open(str(root / rel)) as v:
                        n = v.streams.video[0].frames
                        if deep or not n:
                            n = sum(1 for _ in v.decode(video=0))
                    frames[rel] = n
                except FileNotFoundError:
                    frames[rel] = None
                    problems.append(f"{rel}: missing")
                except (OSError, av.FFmpegError, IndexError) as exc:
                    frames[rel] = None
                    problems.append(f"{rel}: unreadable ({exc})")
            if frames[rel] is not None and frames[rel] < end:
                problems.append(
                    f"{rel}: {frames[rel]} frames, episode {e['episode_index']} needs {end}"
                )
    return problems
