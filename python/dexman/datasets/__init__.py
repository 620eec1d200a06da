"""Skill datasets in the LeRobot v3.0 layout, written with pyarrow.

::

    meta/info.json                                  codebase_version "v3.0", fps, features,
                                                    totals; written last by every append
    meta/tasks.parquet                              task (string) -> task_index
    meta/episodes/chunk-XXX/file-XXX.parquet        one row per episode: its length, where its
                                                    frames are, its task, dexman's metadata
                                                    and its own stats (stats/<feature>/<stat>)
    meta/stats.json                                 per-feature mean/std/min/max/count
    data/chunk-XXX/file-XXX.parquet                 the frames of one or more episodes
    assets/                                         object meshes referred to by the episodes

**Appends cost the same at any size.** An append writes new files only: the frames of its
episodes go to new data files of at most ``data_files_size_in_mb`` each (an append of one
episode writes one), their metadata rows to the episodes file of the same index, and then
``stats.json`` and ``info.json``, whose sizes do not grow with the dataset. No earlier
episode's data or metadata is read or rewritten.

**A kill at any point loses no finished episode.** Every file is written to a temporary name
and renamed; ``info.json`` is renamed last and is the commit: files past the one it names as
the next (``dexman.next_file``) belong to an append that did not finish, and the next append
removes them.

**Concurrent writers cannot corrupt each other.** Each append holds an exclusive lock on the
dataset (``fcntl.lockf`` on ``.dexman.lock``) while it writes, and waits for it at most
``lock_timeout`` seconds. POSIX record locks work on local filesystems and on NFS (v4
natively, v3 through the lock manager), and the kernel releases them when their process dies,
so a writer killed with ``-9`` never leaves a stale lock behind. The alternative, shards per
writer joined by a commit log, would still need an atomic commit on the log; the lock is that
commit, and appends are short (milliseconds), so writers queue rather than contend.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dexman._artifacts import atomic_write
from dexman.datasets.check import check, leftovers
from dexman.datasets.layout import (
    CODEBASE_VERSION,
    DATA_PATH,
    EPISODES_PATH,
    INDEX_COLUMNS,
    KEY_COLUMN,
    LAYOUT,
    VIDEO_PATH,
    _column,
    _episodes_table,
    _next_file,
    _next_index,
    _read_info,
    _read_json,
    _read_rows,
    _tasks_table,
    _video_keys,
)
from dexman.datasets.lock import check_writable, dataset_lock
from dexman.datasets.read import SkillDataset, load
from dexman.datasets.stats import _update_image_stats, _update_stats
from dexman.errors import DatasetError, InvalidInputError
from dexman.robot import DEFAULT_ROBOT

__all__ = [
    "DatasetError",
    "DatasetWriter",
    "Episode",
    "SkillDataset",
    "check",
    "check_writable",
    "leftovers",
    "load",
]


def _write_table(table, path: Path) -> None:
    import pyarrow.parquet as pq

    atomic_write(path, lambda p: pq.write_table(table, p))


def _write_json(obj: Any, path: Path, compact: bool = False) -> None:
    # Indented JSON goes through json's Python encoder, ten times slower than its C one:
    # the stats, rewritten by every append, are written compact.
    text = json.dumps(obj) if compact else json.dumps(obj, indent=2)
    atomic_write(path, lambda p: p.write_text(text))


@dataclass
class Episode:
    """One episode to append.

    Attributes:
        frames: per-frame arrays ``(L, ...)`` by feature name (e.g. ``observation.state``,
            ``action``), all of length ``L``. Float arrays are stored as float32.
        task: the task string (one ``task_index`` per distinct string).
        metadata: JSON-able episode metadata (demo, metrics, seed, ...).
        videos: camera views ``(L, H, W, 3)`` uint8 RGB by feature name (e.g.
            ``observation.images.head``), stored as mp4 video features.
    """

    frames: dict[str, np.ndarray]
    task: str
    metadata: dict[str, Any] = field(default_factory=dict)
    videos: dict[str, np.ndarray] = field(default_factory=dict)


class DatasetWriter:
    """Appends episodes to a dataset folder (created, or opened to append).

    Args:
        root: the dataset folder.
        fps: frames per second of every episode; None for an existing dataset's.
        robot_type: recorded in ``info.json``.
        max_file_mb: the size at which an append starts a new data file.
        chunks_size: files per ``chunk-XXX`` folder.
        lock_timeout: seconds an append waits for another writer's lock.

    Other processes may append to the same folder at the same time; each append sees what
    they committed (see the module docstring).
    """

    def __init__(
        self,
        root: str | os.PathLike,
        fps: float | None,
        *,
        robot_type: str = DEFAULT_ROBOT,
        max_file_mb: float = 100.0,
        chunks_size: int = 1000,
        lock_timeout: float = 600.0,
    ) -> None:
        self.root = Path(root)
        check_writable(self.root)
        exists = (self.root / "meta" / "info.json").exists()
        info = _read_info(self.root) if exists else None
        if fps is None and info is None:
            raise InvalidInputError(f"fps: needed for the new dataset {self.root}")
        self.fps = float(info["fps"] if fps is None else fps)
        self.robot_type = robot_type
        self.max_bytes, self.chunks_size = max_file_mb * 2**20, int(chunks_size)
        self.lock_timeout = float(lock_timeout)
        self._keys: dict[str, list[int]] | None = None
        self._keys_until = (0, 0)  # the episodes files read into _keys end before this one
        self._task_cache: dict[str, int] | None = None
        self.info: dict | None = None
        if info is not None:
            self._check_info(info)

    def _check_info(self, info: dict) -> None:
        path = self.root / "meta" / "info.json"
        layout = info.get("dexman", {}).get("layout", 1 if "dexman" in info else None)
        nd = [k for k, f in info["features"].items() if len(f.get("shape", [1])) > 1
              and f.get("dtype") not in ("video", "image")]  # fmt: skip
        if info.get("total_episodes") and (layout == 1 or (layout is None and nd)):
            raise DatasetError(
                f"{path}: written in dexman's dataset layout 1 (poses as 4×4 matrices, "
                f"features of several dimensions: {', '.join(nd) or 'none'}; no camera views); "
                f"this version appends to layout {LAYOUT} only: curate into a new folder"
            )
        if abs(float(info["fps"]) - self.fps) > 1e-9:
            raise DatasetError(f"{path}: fps {info['fps']}, appending {self.fps}")
        self.info = info
        self.chunks_size = int(info.get("chunks_size", self.chunks_size))

    # ------------------------------------------------------------------ reading state

    def keys(self) -> dict[str, list[int]]:
        """The keys given to earlier appends, each with its episode indices (as committed
        when this writer last held the lock, or now if it never did)."""
        with dataset_lock(self.root, self.lock_timeout):
            self._refresh_keys(self._committed())
        return dict(self._keys or {})

    def _committed(self) -> tuple[int, int]:
        """Reads ``info.json`` (held under the lock); returns the next free file index."""
        if not (self.root / "meta" / "info.json").exists():
            self.info = None
            return 0, 0
        self._check_info(_read_info(self.root))
        return _next_file(self.root, self.info)

    def _refresh_keys(self, until: tuple[int, int]) -> None:
        """Reads the keys of the episodes files from where the last refresh ended up to
        ``until``: the first time all of them, then only what other writers added."""
        import pyarrow.parquet as pq

        if self._keys is None:
            self._keys, self._keys_until = {}, (0, 0)
        total = self.info["total_episodes"] if self.info else 0
        idx = self._keys_until
        while idx < until:
            path = self.root / EPISODES_PATH.format(chunk_index=idx[0], file_index=idx[1])
            idx = _next_index(*idx, self.chunks_size)
            if not path.exists():  # a data file whose episodes are listed elsewhere
                continue
            try:
                names = pq.read_schema(path).names
                cols = ["episode_index"] + ([KEY_COLUMN] if KEY_COLUMN in names else [])
                rows = pq.read_table(path, columns=cols).to_pylist()
            except (OSError, ValueError) as exc:
                raise DatasetError(f"{path}: unreadable ({exc})") from exc
            for r in rows:
                if r.get(KEY_COLUMN) and r["episode_index"] < total:
                    self._keys.setdefault(r[KEY_COLUMN], []).append(r["episode_index"])
        self._keys_until = max(self._keys_until, until)

    def _remove_uncommitted(self, nxt: tuple[int, int]) -> None:
        """Removes the files an interrupted append left at and after ``nxt``."""
        idx = nxt
        keys = _video_keys(self.info) if self.info else []
        while True:
            paths = [
                self.root / t.format(chunk_index=idx[0], file_index=idx[1])
                for t in (DATA_PATH, EPISODES_PATH)
            ] + [
                self.root / VIDEO_PATH.format(video_key=k, chunk_index=idx[0], file_index=idx[1])
                for k in keys
            ]
            if not any(p.exists() for p in paths):
                return
            for p in paths:
                p.unlink(missing_ok=True)
            idx = _next_index(*idx, self.chunks_size)

    # ------------------------------------------------------------------ appending

    def add_episode(
        self,
        frames: dict[str, np.ndarray],
        task: str,
        metadata: dict[str, Any] | None = None,
        names: dict[str, list[str]] | None = None,
    ) -> int:
        """Appends one episode (see :class:`Episode`); returns its index. ``names`` gives,
        per feature, the names of its last axis (e.g. joint names), recorded in
        ``info.json`` as LeRobot does."""
        return self.add_episodes([Episode(frames, task, metadata or {})], names)[0]

    def add_episodes(
        self,
        episodes: Sequence[Episode],
        names: dict[str, list[str]] | None = None,
        key: str | None = None,
    ) -> list[int]:
        """Appends ``episodes`` as one commit: all of them are in the dataset afterwards, or
        (after a kill or an error) none. Returns their episode indices.

        Args:
            episodes: what to append; all with the same features (names, dtypes, shapes),
                and the dataset's when it has episodes.
            names: per feature, the names of its last axis.
            key: when given, an append with this key that is already committed is not
                written again: its episode indices are returned instead.
        """
        if not episodes:
            return []
        prepared = [self._prepare(e) for e in episodes]
        features = self._features(prepared[0][0], names or {}, prepared[0][1].videos)
        for arrays, e in prepared[1:]:
            self._same_features(features, self._features(arrays, names or {}, e.videos), "episodes")
        with dataset_lock(self.root, self.lock_timeout):
            nxt = self._committed()
            self._remove_uncommitted(nxt)
            if key is not None:
                self._refresh_keys(nxt)
                if key in self._keys:
                    return list(self._keys[key])
            if self.info is not None:
                self._same_features(self.info["features"], features, "frames")
            written = self._commit(prepared, features, nxt, key)
            if key is not None:
                self._keys[key] = written
                self._keys_until = _next_file(self.root, self.info)
            return written

    @staticmethod
    def _prepare(e: Episode) -> tuple[dict[str, np.ndarray], Episode]:
        if not e.frames:
            raise InvalidInputError("frames: an episode needs at least one feature")
        lengths = {k: len(v) for k, v in e.frames.items()}
        L = next(iter(lengths.values()))
        if L == 0 or any(n != L for n in lengths.values()):
            raise InvalidInputError(
                f"frames: all features need the same positive length, got {lengths}"
            )
        arrays = {}
        for k, v in e.frames.items():
            if k in INDEX_COLUMNS:
                raise InvalidInputError(f"frames[{k!r}]: the writer fills in {k}")
            a = np.asarray(v)
            if a.ndim > 2:
                # LeRobot reads a feature of shape (a, b) as a 2-D array, which a flat list
                # in the file does not match: features are 1-D, as dexman.features makes them.
                raise InvalidInputError(
                    f"frames[{k!r}]: (L, {', '.join(map(str, a.shape[1:]))}) per frame; "
                    "features are 1-D per frame (flatten it, with a name per value)"
                )
            if a.dtype.kind == "f":
                a = a.astype(np.float32)
                if not np.isfinite(a).all():
                    raise InvalidInputError(f"frames[{k!r}]: contains NaN or inf")
            arrays[k] = a
        for k, v in e.videos.items():
            if v.dtype != np.uint8 or v.ndim != 4 or v.shape[-1] != 3 or len(v) != L:
                raise InvalidInputError(
                    f"videos[{k!r}]: expected ({L}, H, W, 3) uint8, got {v.shape} {v.dtype}"
                )
            if k in arrays:
                raise InvalidInputError(f"videos[{k!r}]: also a frame feature")
        try:
            json.dumps(e.metadata)
        except (TypeError, ValueError) as exc:
            raise InvalidInputError(f"metadata: not JSON-able ({exc})") from exc
        return arrays, e

    @staticmethod
    def _features(arrays: dict[str, np.ndarray], names: dict[str, list[str]],
                  videos: dict[str, np.ndarray] | None = None) -> dict:  # fmt: skip
        out = {
            k: {"dtype": str(a.dtype), "shape": list(a.shape[1:]) or [1], "names": names.get(k)}
            for k, a in arrays.items()
        }
        for k, v in (videos or {}).items():
            out[k] = {"dtype": "video", "shape": list(v.shape[1:]),
                      "names": ["height", "width", "channels"]}  # fmt: skip
        return out

    @staticmethod
    def _same_features(known: dict, new: dict, what: str) -> None:
        def sig(f: dict) -> dict:
            return {
                k: (v["dtype"], list(v["shape"])) for k, v in f.items() if k not in INDEX_COLUMNS
            }

        if sig(known) != sig(new):
            raise InvalidInputError(
                f"{what}: features {sorted(sig(new))} do not match the dataset's "
                f"{sorted(sig(known))}"
            )

    def _commit(self, prepared, features: dict, nxt: tuple[int, int], key: str | None):
        """Writes the episodes' files from file index ``nxt`` on; ``info.json`` last."""
        import pyarrow as pa

        from dexman.video import encode_mp4

        info = self.info or {}
        ep0, start = int(info.get("total_episodes", 0)), int(info.get("total_frames", 0))
        tasks = self._tasks() if info else {}
        n_tasks = len(tasks)
        stats = _read_json(self.root / "meta" / "stats.json", "stats") if info else {}
        video_keys = sorted(prepared[0][1].videos)
        video_info = {}
        groups: list[list] = [[]]
        size = 0
        for arrays, e in prepared:
            nbytes = sum(a.nbytes for a in arrays.values())
            if groups[-1] and size + nbytes > self.max_bytes:
                groups.append([])
                size = 0
            groups[-1].append((arrays, e))
            size += nbytes
        written, idx = [], nxt
        # Per-episode stats in every episodes file or in none: a dataset begun without them
        # (before they were written) goes on without them, so that its files keep one schema.
        with_stats = bool(info.get("dexman", {}).get("episode_stats")) if info else True
        for group in groups:
            tables, rows = [], []
            file_frames = 0  # frames before this episode in the group's video files
            for arrays, e in group:
                ep, L = ep0 + len(written), len(next(iter(arrays.values())))
                task_index = tasks.setdefault(e.task, len(tasks))
                cols = {k: _column(a) for k, a in arrays.items()}
                cols["timestamp"] = pa.array(np.arange(L, dtype=np.float32) / self.fps)
                cols["frame_index"] = pa.array(np.arange(L, dtype=np.int64))
                cols["episode_index"] = pa.array(np.full(L, ep, np.int64))
                cols["index"] = pa.array(np.arange(start, start + L, dtype=np.int64))
                cols["task_index"] = pa.array(np.full(L, task_index, np.int64))
                tables.append(pa.table(cols))
                row = {
                    "episode_index": ep,
                    "tasks": [e.task],
                    "length": L,
                    "data/chunk_index": idx[0],
                    "data/file_index": idx[1],
                    "dataset_from_index": start,
                    "dataset_to_index": start + L,
                    "meta/episodes/chunk_index": idx[0],
                    "meta/episodes/file_index": idx[1],
                    KEY_COLUMN: key,
                    "meta": json.dumps(e.metadata),
                }
                for k in video_keys:
                    row[f"videos/{k}/chunk_index"] = idx[0]
                    row[f"videos/{k}/file_index"] = idx[1]
                    row[f"videos/{k}/from_timestamp"] = file_frames / self.fps
                    row[f"videos/{k}/to_timestamp"] = (file_frames + L) / self.fps
                own: dict | None = {} if with_stats else None
                _update_stats(stats, arrays, own)
                _update_image_stats(stats, e.videos, own=own)
                for k, st in (own or {}).items():  # its own, as LeRobot keeps them for its edits
                    for name, v in st.items():
                        row[f"stats/{k}/{name}"] = np.ravel(v).tolist()
                rows.append(row)
                written.append(ep)
                start += L
                file_frames += L
            fmt = {"chunk_index": idx[0], "file_index": idx[1]}
            for k in video_keys:
                clip = np.concatenate([e.videos[k] for _, e in group])
                path = self.root / VIDEO_PATH.format(video_key=k, **fmt)
                atomic_write(
                    path, lambda p, c=clip, k=k: video_info.__setitem__(
                        k, encode_mp4(c, p, self.fps)), ".mp4.tmp")  # fmt: skip
            _write_table(pa.concat_tables(tables), self.root / DATA_PATH.format(**fmt))
            stats_keys = [k for k in rows[0] if k.startswith("stats/")] if with_stats else []
            _write_table(_episodes_table(rows, video_keys, stats_keys),
                         self.root / EPISODES_PATH.format(**fmt))  # fmt: skip
            idx = _next_index(*idx, self.chunks_size)
        if len(tasks) != n_tasks or not info:
            _write_table(_tasks_table(tasks), self.root / "meta" / "tasks.parquet")
        _write_json(stats, self.root / "meta" / "stats.json", compact=True)
        for k, vi in video_info.items():
            features[k]["info"] = vi
        features = {
            **features,
            "timestamp": {"dtype": "float32", "shape": [1], "names": None},
            **{k: {"dtype": "int64", "shape": [1], "names": None} for k in INDEX_COLUMNS[1:]},
        }
        total = ep0 + len(written)
        self._task_cache = dict(tasks)
        self.info = {
            "codebase_version": CODEBASE_VERSION,
            "robot_type": info.get("robot_type", self.robot_type),
            "fps": self.fps,
            "total_episodes": total,
            "total_frames": start,
            "total_tasks": len(tasks),
            "chunks_size": self.chunks_size,
            "data_files_size_in_mb": self.max_bytes / 2**20,
            "video_files_size_in_mb": info.get("video_files_size_in_mb", 200.0),
            "data_path": DATA_PATH,
            "video_path": VIDEO_PATH if video_keys else None,
            "splits": {"train": f"0:{total}"},
            "features": features,
            "dexman": {"layout": LAYOUT, "next_file": list(idx), "episode_stats": with_stats},
        }
        # info.json last: the commit. A reader that finds it finds the rest consistent.
        _write_json(self.info, self.root / "meta" / "info.json")
        return written

    def _tasks(self) -> dict[str, int]:
        """The dataset's tasks; reread only when another writer added one."""
        cached = self._task_cache
        if cached is None or len(cached) != self.info.get("total_tasks"):
            path = self.root / "meta" / "tasks.parquet"
            cached = {r["task"]: r["task_index"] for r in _read_rows(path)}
        self._task_cache = cached
        return dict(cached)
