"""Skill datasets in the LeRobot v3.0 layout, written with pyarrow.

::

    meta/info.json                          codebase_version "v3.0", fps, features, totals
    meta/tasks.parquet                      task (string) -> task_index
    meta/episodes/chunk-000/file-000.parquet  one row per episode: length, where its frames
                                            are, the task, and dexman's episode metadata
    meta/stats.json                         per-feature mean/std/min/max/count
    data/chunk-XXX/file-XXX.parquet         the frames of many episodes, capped by size
    assets/                                 object meshes referred to by the episodes

Every file is written to a temporary name and renamed, and the metadata is rewritten after
each episode, so a run killed at any moment leaves a valid dataset holding every episode that
was finished; appending to an existing dataset keeps it valid.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dexman._artifacts import atomic_write
from dexman.errors import DatasetError, InvalidInputError
from dexman.robot import DEFAULT_ROBOT

__all__ = ["DatasetError", "DatasetWriter", "SkillDataset", "check_writable", "load"]

CODEBASE_VERSION = "v3.0"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-000/file-000.parquet"
INDEX_COLUMNS = ("timestamp", "frame_index", "episode_index", "index", "task_index")


def _write_table(table, path: Path) -> None:
    import pyarrow.parquet as pq

    atomic_write(path, lambda p: pq.write_table(table, p))


def _write_json(obj: Any, path: Path) -> None:
    atomic_write(path, lambda p: p.write_text(json.dumps(obj, indent=2)))


def check_writable(root: str | os.PathLike) -> None:
    """Raises :class:`DatasetError` unless files can be created in ``root`` (made if needed)."""
    root = Path(root)
    try:
        root.mkdir(parents=True, exist_ok=True)
        probe = root / ".write_probe"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise DatasetError(f"{root}: cannot write the dataset here ({exc})") from exc


class DatasetWriter:
    """Appends episodes to a dataset folder (created, or opened to append).

    Args:
        root: the dataset folder.
        fps: frames per second of every episode.
        robot_type: recorded in ``info.json``.
        max_file_mb: start a new data file once the current one is this large.
    """

    def __init__(
        self,
        root: str | os.PathLike,
        fps: float,
        *,
        robot_type: str = DEFAULT_ROBOT,
        max_file_mb: float = 100.0,
        chunks_size: int = 1000,
    ) -> None:
        self.root = Path(root)
        check_writable(self.root)
        self.fps, self.robot_type = float(fps), robot_type
        self.max_bytes, self.chunks_size = max_file_mb * 2**20, int(chunks_size)
        info = self.root / "meta" / "info.json"
        if info.exists():
            self.info = json.loads(info.read_text())
            if self.info.get("codebase_version") != CODEBASE_VERSION:
                raise DatasetError(f"{info}: not a {CODEBASE_VERSION} dataset")
            if abs(self.info["fps"] - self.fps) > 1e-9:
                raise DatasetError(f"{info}: fps {self.info['fps']}, appending {self.fps}")
            # info.json is written last: rows past its totals belong to an episode whose
            # write was interrupted, and are dropped.
            self.episodes = _read_rows(self.root / EPISODES_PATH)[: self.info["total_episodes"]]
            self.tasks = {
                r["task"]: r["task_index"] for r in _read_rows(self.root / "meta" / "tasks.parquet")
            }
            self.stats = json.loads((self.root / "meta" / "stats.json").read_text())
        else:
            self.info, self.episodes, self.tasks, self.stats = None, [], {}, {}

    # ------------------------------------------------------------------ episodes

    def add_episode(
        self,
        frames: dict[str, np.ndarray],
        task: str,
        metadata: dict[str, Any] | None = None,
        names: dict[str, list[str]] | None = None,
    ) -> int:
        """Appends one episode; returns its index.

        Args:
            frames: per-frame arrays ``(L, ...)`` by feature name (e.g. ``observation.state``,
                ``action``); all of length ``L``. Float arrays are stored as float32.
            task: the task string (one ``task_index`` per distinct string).
            metadata: JSON-able episode metadata (demo id, metrics, seed, ...).
            names: per feature, the names of its last axis (e.g. joint names), recorded in
                ``info.json`` as LeRobot does.
        """
        import pyarrow as pa
        import pyarrow.parquet as pq

        if not frames:
            raise InvalidInputError("frames: an episode needs at least one feature")
        lengths = {k: len(v) for k, v in frames.items()}
        L = next(iter(lengths.values()))
        if L == 0 or any(n != L for n in lengths.values()):
            raise InvalidInputError(
                f"frames: all features need the same positive length, got {lengths}"
            )
        arrays = {}
        for k, v in frames.items():
            a = np.asarray(v)
            if a.dtype.kind == "f":
                a = a.astype(np.float32)
                if not np.isfinite(a).all():
                    raise InvalidInputError(f"frames[{k!r}]: contains NaN or inf")
            arrays[k] = a
        names = names or {}
        features = {
            k: {"dtype": str(a.dtype), "shape": list(a.shape[1:]) or [1], "names": names.get(k)}
            for k, a in arrays.items()
        }
        if self.info is not None:
            known = {k: v for k, v in self.info["features"].items() if k not in INDEX_COLUMNS}
            if {k: (v["dtype"], v["shape"]) for k, v in known.items()} != {
                k: (v["dtype"], v["shape"]) for k, v in features.items()
            }:
                raise InvalidInputError(
                    f"frames: features {sorted(features)} do not match the "
                    f"dataset's {sorted(known)}"
                )
        ep = len(self.episodes)
        start = sum(e["length"] for e in self.episodes)
        task_index = self.tasks.setdefault(task, len(self.tasks))
        cols = {k: _column(a) for k, a in arrays.items()}
        cols["timestamp"] = pa.array(np.arange(L, dtype=np.float32) / self.fps)
        cols["frame_index"] = pa.array(np.arange(L, dtype=np.int64))
        cols["episode_index"] = pa.array(np.full(L, ep, np.int64))
        cols["index"] = pa.array(np.arange(start, start + L, dtype=np.int64))
        cols["task_index"] = pa.array(np.full(L, task_index, np.int64))
        table = pa.table(cols)
        chunk, file = self._target_file()
        path = self.root / DATA_PATH.format(chunk_index=chunk, file_index=file)
        if path.exists():
            old = pq.read_table(path)
            keep = np.asarray(old["episode_index"]) < ep  # drop an interrupted episode's rows
            table = pa.concat_tables([old.filter(pa.array(keep)), table])
        _write_table(table, path)
        row = {
            "episode_index": ep,
            "tasks": [task],
            "length": L,
            "data/chunk_index": chunk,
            "data/file_index": file,
            "dataset_from_index": start,
            "dataset_to_index": start + L,
            "meta": json.dumps(metadata or {}),
        }
        self.episodes.append(row)
        self._update_stats(arrays)
        features |= {
            "timestamp": {"dtype": "float32", "shape": [1], "names": None},
            **{k: {"dtype": "int64", "shape": [1], "names": None} for k in INDEX_COLUMNS[1:]},
        }
        self._write_meta(features)
        return ep

    def _target_file(self) -> tuple[int, int]:
        if not self.episodes:
            return 0, 0
        last = self.episodes[-1]
        chunk, file = last["data/chunk_index"], last["data/file_index"]
        path = self.root / DATA_PATH.format(chunk_index=chunk, file_index=file)
        if path.exists() and path.stat().st_size >= self.max_bytes:
            file += 1
            if file >= self.chunks_size:
                chunk, file = chunk + 1, 0
        return chunk, file

    def _update_stats(self, arrays: dict[str, np.ndarray]) -> None:
        for k, a in arrays.items():
            if a.dtype.kind not in "fiub":
                continue
            x = a.reshape(len(a), -1).astype(np.float64)
            s = self.stats.get(k)
            n, m, sq = len(x), x.mean(0), (x**2).mean(0)
            if s is None:
                s = {"count": [0], "mean": m * 0, "sq": m * 0, "min": x.min(0), "max": x.max(0)}
            else:
                s = {
                    "count": s["count"],
                    "mean": np.array(s["mean"]),
                    "sq": np.array(s["sq"]),
                    "min": np.minimum(np.array(s["min"]), x.min(0)),
                    "max": np.maximum(np.array(s["max"]), x.max(0)),
                }
            c0 = s["count"][0]
            tot = c0 + n
            s["mean"] = (s["mean"] * c0 + m * n) / tot
            s["sq"] = (s["sq"] * c0 + sq * n) / tot
            s["count"] = [tot]
            self.stats[k] = {key: (np.asarray(v).tolist()) for key, v in s.items()}
            self.stats[k]["std"] = np.sqrt(np.maximum(s["sq"] - s["mean"] ** 2, 0)).tolist()

    def _write_meta(self, features: dict) -> None:
        import pyarrow as pa

        total = sum(e["length"] for e in self.episodes)
        self.info = {
            "codebase_version": CODEBASE_VERSION,
            "robot_type": self.robot_type,
            "fps": self.fps,
            "total_episodes": len(self.episodes),
            "total_frames": total,
            "total_tasks": len(self.tasks),
            "chunks_size": self.chunks_size,
            "data_files_size_in_mb": self.max_bytes / 2**20,
            "data_path": DATA_PATH,
            "video_path": None,
            "splits": {"train": f"0:{len(self.episodes)}"},
            "features": features,
        }
        cols = {k: [e[k] for e in self.episodes] for k in self.episodes[0]}
        _write_table(pa.table(cols), self.root / EPISODES_PATH)
        tasks = sorted(self.tasks.items(), key=lambda t: t[1])
        _write_table(
            pa.table({"task": [t for t, _ in tasks], "task_index": [i for _, i in tasks]}),
            self.root / "meta" / "tasks.parquet",
        )
        _write_json(self.stats, self.root / "meta" / "stats.json")
        # info.json last: a reader that finds it finds the rest consistent.
        _write_json(self.info, self.root / "meta" / "info.json")


def _column(a: np.ndarray):
    import pyarrow as pa

    if a.ndim == 1:
        return pa.array(a)
    flat = a.reshape(len(a), -1)
    return pa.FixedSizeListArray.from_arrays(pa.array(flat.ravel()), flat.shape[1])


def _numpy(column, shape: list[int]) -> np.ndarray:
    """A (chunked) Arrow column as ``(L, *shape)``; scalar columns stay ``(L,)``."""
    import pyarrow as pa

    col = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    if pa.types.is_fixed_size_list(col.type):
        return np.asarray(col.flatten()).reshape(len(col), *shape)
    return np.asarray(col)


def _read_rows(path: Path) -> list[dict]:
    import pyarrow.parquet as pq

    try:
        return pq.read_table(path).to_pylist()
    except (OSError, ValueError) as exc:
        raise DatasetError(f"{path}: unreadable ({exc})") from exc


@dataclass
class SkillDataset:
    """A dataset opened by :func:`load`: ``info``, ``episodes`` (metadata rows), ``tasks``."""

    root: Path
    info: dict
    episodes: list[dict]
    tasks: list[str]

    def __len__(self) -> int:
        return len(self.episodes)

    def to_arrow(self):
        """All frames as one Arrow table."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        files = sorted((self.root / "data").glob("chunk-*/file-*.parquet"))
        t = pa.concat_tables([pq.read_table(f) for f in files])
        return t.filter(pa.array(np.asarray(t["index"]) < self.info["total_frames"]))

    def episode(self, k: int) -> dict[str, np.ndarray]:
        """Episode ``k``'s frames as numpy arrays ``(L, ...)`` by feature, plus ``"meta"``."""
        import pyarrow.parquet as pq

        if not 0 <= k < len(self.episodes):
            raise InvalidInputError(f"episode: {k} not in [0, {len(self.episodes)})")
        e = self.episodes[k]
        path = self.root / self.info["data_path"].format(
            chunk_index=e["data/chunk_index"], file_index=e["data/file_index"]
        )
        t = pq.read_table(path)
        mask = np.asarray(t["episode_index"]) == k
        out: dict[str, Any] = {
            name: _numpy(t[name], feat["shape"])[mask]
            for name, feat in self.info["features"].items()
        }
        out["meta"] = json.loads(e["meta"])
        return out

    def torch(self):
        """A ``torch.utils.data.Dataset`` of frames: dicts of tensors by feature."""
        import torch

        table = self.to_arrow()
        feats = self.info["features"]
        cols = {name: _numpy(table[name], feat["shape"]) for name, feat in feats.items()}

        class _Frames(torch.utils.data.Dataset):
            def __len__(self):
                return len(table)

            def __getitem__(self, i):
                return {k: torch.tensor(v[i]) for k, v in cols.items()}

        return _Frames()


def load(path: str | os.PathLike) -> SkillDataset:
    """Opens a dataset folder written by :class:`DatasetWriter` (or any LeRobot v3.0 dataset
    with the same metadata files)."""
    root = Path(path)
    info_path = root / "meta" / "info.json"
    try:
        info = json.loads(info_path.read_text())
    except (OSError, ValueError) as exc:
        raise DatasetError(f"{root}: not a dataset (meta/info.json: {exc})") from exc
    if info.get("codebase_version") != CODEBASE_VERSION:
        raise DatasetError(
            f"{info_path}: codebase_version {info.get('codebase_version')!r}, "
            f"expected {CODEBASE_VERSION!r}"
        )
    episodes = _read_rows(root / EPISODES_PATH)[: info["total_episodes"]]
    tasks = [
        r["task"]
        for r in sorted(_read_rows(root / "meta" / "tasks.parquet"), key=lambda r: r["task_index"])
    ]
    return SkillDataset(root, info, episodes, tasks)
