"""Skill datasets in the LeRobot v3.0 layout, written with pyarrow.

::

    meta/info.json                                  codebase_version "v3.0", fps, features,
                                                    totals; written last by every append
    meta/tasks.parquet                              task (string) -> task_index
    meta/episodes/chunk-XXX/file-XXX.parquet        one row per episode: its length, where its
                                                    frames are, its task, dexman's metadata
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

import errno
import fcntl
import json
import os
import tempfile
import threading
import time
from collections.abc import Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dexman._artifacts import atomic_write
from dexman.errors import DatasetError, InvalidInputError
from dexman.robot import DEFAULT_ROBOT

__all__ = [
    "DatasetError",
    "DatasetWriter",
    "Episode",
    "SkillDataset",
    "check",
    "check_writable",
    "load",
]

CODEBASE_VERSION = "v3.0"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
LAYOUT = 2
"""dexman's layout version (``info.json``'s ``dexman.layout``). Layout 1 stored poses as 4×4
matrices and features of several dimensions, and had no camera views."""
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
INDEX_COLUMNS = ("timestamp", "frame_index", "episode_index", "index", "task_index")
LOCK_NAME = ".dexman.lock"
KEY_COLUMN = "dexman/key"
"""An episode metadata column: the key an append was given (e.g. a demo's digest and
config), so that one append is never written twice."""
REQUIRED_INFO = ("codebase_version", "fps", "features", "total_episodes", "total_frames")


def _write_table(table, path: Path) -> None:
    import pyarrow.parquet as pq

    atomic_write(path, lambda p: pq.write_table(table, p))


def _write_json(obj: Any, path: Path, compact: bool = False) -> None:
    # Indented JSON goes through json's Python encoder, ten times slower than its C one:
    # the stats, rewritten by every append, are written compact.
    text = json.dumps(obj) if compact else json.dumps(obj, indent=2)
    atomic_write(path, lambda p: p.write_text(text))


def check_writable(root: str | os.PathLike) -> None:
    """Raises :class:`DatasetError` unless files can be created in ``root`` (made if needed)."""
    root = Path(root)
    try:
        root.mkdir(parents=True, exist_ok=True)
        # A name of its own: other writers may probe the same folder at the same time.
        with tempfile.NamedTemporaryFile(dir=root, prefix=".write_probe", delete=True):
            pass
    except OSError as exc:
        raise DatasetError(f"{root}: cannot write the dataset here ({exc})") from exc


# A POSIX lock belongs to its process, so threads of one process also take this one.
_THREAD_LOCKS: dict[str, threading.Lock] = {}
_THREAD_LOCKS_GUARD = threading.Lock()


@contextmanager
def dataset_lock(root: str | os.PathLike, timeout: float = 600.0):
    """Holds the exclusive lock of the dataset ``root`` (see the module docstring); raises
    :class:`DatasetError` naming the lock file when it is not free within ``timeout`` s."""
    path = Path(root) / LOCK_NAME
    with _THREAD_LOCKS_GUARD:
        local = _THREAD_LOCKS.setdefault(str(path.resolve()), threading.Lock())
    deadline = time.monotonic() + timeout
    if not local.acquire(timeout=max(timeout, 0.0)):
        raise DatasetError(f"{path}: another writer in this process held the lock {timeout:g} s")
    try:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        except OSError as exc:
            raise DatasetError(f"{path}: cannot open the dataset's lock ({exc})") from exc
        try:
            wait = 0.01
            while True:
                try:
                    fcntl.lockf(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    break
                except OSError as exc:
                    if exc.errno not in (errno.EACCES, errno.EAGAIN):
                        raise DatasetError(f"{path}: cannot lock the dataset ({exc})") from exc
                if time.monotonic() > deadline:
                    raise DatasetError(
                        f"{path}: another writer has held the dataset's lock for more than "
                        f"{timeout:g} s; is a run still appending to it?"
                    )
                time.sleep(wait)
                wait = min(2 * wait, 0.5)
            try:
                yield
            finally:
                fcntl.lockf(fd, fcntl.LOCK_UN)
        finally:
            os.close(fd)
    finally:
        local.release()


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


def _read_json(path: Path, what: str) -> Any:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError as exc:
        raise DatasetError(f"{path}: missing ({what})") from exc
    except OSError as exc:
        raise DatasetError(f"{path}: unreadable ({exc})") from exc
    except ValueError as exc:
        raise DatasetError(f"{path}: truncated or not JSON ({exc})") from exc


def _read_info(root: Path) -> dict:
    path = root / "meta" / "info.json"
    info = _read_json(path, "the dataset's info")
    if not isinstance(info, dict):
        raise DatasetError(f"{path}: not a JSON object")
    version = info.get("codebase_version")
    if version != CODEBASE_VERSION:
        raise DatasetError(
            f"{path}: codebase_version {version!r}; dexman reads and appends to "
            f"{CODEBASE_VERSION!r} datasets only"
        )
    missing = [k for k in REQUIRED_INFO if k not in info]
    if missing:
        raise DatasetError(f"{path}: lacks {', '.join(missing)}")
    if not isinstance(info["features"], dict):
        raise DatasetError(f"{path}: features is not an object")
    return info


def _next_index(chunk: int, file: int, chunks_size: int) -> tuple[int, int]:
    return (chunk + 1, 0) if file + 1 >= chunks_size else (chunk, file + 1)


def _listed(root: Path, template: str) -> list[tuple[int, int]]:
    """The ``(chunk, file)`` indices of the files matching a path template, in order."""
    out = []
    base = template.split("/chunk-")[0]
    for p in (root / base).glob("chunk-*/file-*" + Path(template).suffix):
        try:
            out.append((int(p.parent.name[6:]), int(p.stem[5:])))
        except ValueError:
            continue
    return sorted(out)


def _next_file(root: Path, info: dict) -> tuple[int, int]:
    """The first ``(chunk, file)`` index no committed episode uses."""
    got = info.get("dexman", {}).get("next_file")
    if got is not None:
        return int(got[0]), int(got[1])
    # A dataset written without the marker (another writer, an earlier layout): after the
    # highest file there is.
    used = _listed(root, DATA_PATH) + _listed(root, EPISODES_PATH)
    if not used:
        return 0, 0
    c, f = max(used)
    return _next_index(c, f, int(info.get("chunks_size", 1000)))


class DatasetWriter:
    """Appends episodes to a dataset folder (created, or opened to append).

    Args:
        root: the dataset folder.
        fps: frames per second of every episode.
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
        fps: float,
        *,
        robot_type: str = DEFAULT_ROBOT,
        max_file_mb: float = 100.0,
        chunks_size: int = 1000,
        lock_timeout: float = 600.0,
    ) -> None:
        self.root = Path(root)
        check_writable(self.root)
        self.fps, self.robot_type = float(fps), robot_type
        self.max_bytes, self.chunks_size = max_file_mb * 2**20, int(chunks_size)
        self.lock_timeout = float(lock_timeout)
        self._keys: dict[str, list[int]] | None = None
        self._keys_until = (0, 0)  # the episodes files read into _keys end before this one
        self.info: dict | None = None
        if (self.root / "meta" / "info.json").exists():
            self._check_info(_read_info(self.root))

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

        from dexman.cameras import encode_mp4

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
                rows.append(row)
                _update_stats(stats, arrays)
                _update_image_stats(stats, e.videos)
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
            _write_table(_episodes_table(rows, video_keys), self.root / EPISODES_PATH.format(**fmt))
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
            "dexman": {"layout": LAYOUT, "next_file": list(idx)},
        }
        # info.json last: the commit. A reader that finds it finds the rest consistent.
        _write_json(self.info, self.root / "meta" / "info.json")
        return written

    def _tasks(self) -> dict[str, int]:
        """The dataset's tasks; reread only when another writer added one."""
        cached = getattr(self, "_task_cache", None)
        if cached is None or len(cached) != self.info.get("total_tasks"):
            path = self.root / "meta" / "tasks.parquet"
            cached = {r["task"]: r["task_index"] for r in _read_rows(path)}
        self._task_cache = cached
        return dict(cached)


def _episodes_table(rows: list[dict], video_keys=()):
    import pyarrow as pa

    fields = [
        ("episode_index", pa.int64()), ("tasks", pa.list_(pa.string())), ("length", pa.int64()),
        ("data/chunk_index", pa.int64()), ("data/file_index", pa.int64()),
        ("dataset_from_index", pa.int64()), ("dataset_to_index", pa.int64()),
        ("meta/episodes/chunk_index", pa.int64()), ("meta/episodes/file_index", pa.int64()),
    ]  # fmt: skip
    for k in video_keys:
        fields += [(f"videos/{k}/chunk_index", pa.int64()), (f"videos/{k}/file_index", pa.int64()),
                   (f"videos/{k}/from_timestamp", pa.float64()),
                   (f"videos/{k}/to_timestamp", pa.float64())]  # fmt: skip
    fields += [(KEY_COLUMN, pa.string()), ("meta", pa.string())]
    return pa.Table.from_pylist(rows, schema=pa.schema(fields))


def _tasks_table(tasks: dict[str, int]):
    """``meta/tasks.parquet`` as LeRobot writes it (with pandas): ``task_index`` by the task
    string, which is the table's pandas index, so LeRobot's ``tasks.iloc[i].name`` is the
    task."""
    import pyarrow as pa

    order = sorted(tasks.items(), key=lambda t: t[1])
    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
             "numpy_type": "int64", "metadata": None},
            {"name": "task", "field_name": "task", "pandas_type": "unicode",
             "numpy_type": "object", "metadata": None},
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.0",
    }  # fmt: skip
    table = pa.table({"task_index": [i for _, i in order], "task": [t for t, _ in order]})
    return table.replace_schema_metadata({"pandas": json.dumps(pandas_meta)})


def _video_keys(info: dict) -> list[str]:
    return sorted(k for k, f in info["features"].items() if f.get("dtype") == "video")


def _merge_stats(stats: dict, key: str, x: np.ndarray, shape=None, count=None) -> None:
    """Merges the samples ``x (n, d)`` of feature ``key`` into ``stats`` (in place), as
    LeRobot writes them: ``count``, ``mean``, ``std``, ``min``, ``max`` and the quantiles
    ``q01``..``q99``, each of ``shape`` (default ``(d,)``). Counts, means, variances, minima
    and maxima merge exactly; quantiles merge as count-weighted means of each append's (as
    LeRobot aggregates its per-episode stats). ``count``: what the samples stand for (e.g.
    images, for their pixels); it weighs the merge."""
    n = len(x) if count is None else count
    new = {"mean": x.mean(0), "sq": (x**2).mean(0), "min": x.min(0), "max": x.max(0)}
    new |= {f"q{round(100 * q):02d}": np.quantile(x, q, axis=0) for q in QUANTILES}
    s = stats.get(key)
    if s is not None:
        c0 = s["count"][0]
        old = {k: np.ravel(v) for k, v in s.items() if k != "count"}
        old["sq"] = old["std"] ** 2 + old["mean"] ** 2
        tot = c0 + n
        for k in new:
            if k == "min":
                new[k] = np.minimum(old[k], new[k])
            elif k == "max":
                new[k] = np.maximum(old[k], new[k])
            elif k in old:
                new[k] = (old[k] * c0 + new[k] * n) / tot
        n = tot
    std = np.sqrt(np.maximum(new.pop("sq") - new["mean"] ** 2, 0))
    shape = shape or (x.shape[1],)
    stats[key] = {"count": [int(n)]} | {
        k: np.reshape(v, shape).tolist() for k, v in (new | {"std": std}).items()
    }


def _update_stats(stats: dict, arrays: dict[str, np.ndarray]) -> None:
    """Merges an episode's numeric frames into ``stats`` (in place)."""
    for k, a in arrays.items():
        if a.dtype.kind in "fiub":
            _merge_stats(stats, k, a.reshape(len(a), -1).astype(np.float64))


def _update_image_stats(stats: dict, videos: dict[str, np.ndarray], samples: int = 32) -> None:
    """Merges per-channel stats of up to ``samples`` evenly spaced frames of each video, in
    [0, 1] and of shape ``(3, 1, 1)``, as LeRobot computes them for images."""
    for k, v in videos.items():
        pick = np.unique(np.linspace(0, len(v) - 1, min(samples, len(v))).round().astype(int))
        px = v[pick].reshape(-1, 3).astype(np.float64) / 255.0
        _merge_stats(stats, k, px, shape=(3, 1, 1), count=len(pick))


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
    except FileNotFoundError as exc:
        raise DatasetError(f"{path}: missing") from exc
    except (OSError, ValueError) as exc:
        raise DatasetError(f"{path}: unreadable ({exc})") from exc


def _read_tables(paths: list[Path], schema=None):
    """The Parquet files as one table, read in parallel; a file that cannot be read is a
    :class:`DatasetError` naming it."""
    import pyarrow.dataset as pads

    try:
        return pads.dataset([str(p) for p in paths], format="parquet", schema=schema).to_table()
    except (OSError, ValueError) as exc:
        for p in paths:  # which one
            if not p.exists():
                raise DatasetError(
                    f"{p}: missing (dexman inspect --check lists the damage)"
                ) from exc
            try:
                pads.dataset(str(p), format="parquet", schema=schema).to_table()
            except (OSError, ValueError) as one:
                raise DatasetError(f"{p}: unreadable ({one})") from one
        raise DatasetError(f"{paths[0].parent}: unreadable ({exc})") from exc


def _read_episodes(root: Path, info: dict) -> list[dict]:
    """The committed episodes' metadata rows, in order."""
    nxt = _next_file(root, info)
    paths = [
        root / EPISODES_PATH.format(chunk_index=c, file_index=f)
        for c, f in _listed(root, EPISODES_PATH)
        if (c, f) < nxt
    ]
    if not paths:
        return []
    rows = _read_tables(paths, _episodes_table([], _video_keys(info)).schema).to_pylist()
    rows = [r for r in rows if r["episode_index"] < info["total_episodes"]]
    return sorted(rows, key=lambda r: r["episode_index"])


@dataclass
class SkillDataset:
    """A dataset opened by :func:`load`: ``info``, ``episodes`` (metadata rows), ``tasks``."""

    root: Path
    info: dict
    episodes: list[dict]
    tasks: list[str]

    def __len__(self) -> int:
        return len(self.episodes)

    def data_files(self) -> list[Path]:
        """The data files of the committed episodes, in order."""
        idx = sorted({(e["data/chunk_index"], e["data/file_index"]) for e in self.episodes})
        return [self.root / self.info["data_path"].format(chunk_index=c, file_index=f)
                for c, f in idx]  # fmt: skip

    def to_arrow(self):
        """All frames as one Arrow table."""
        import pyarrow as pa

        t = _read_tables(self.data_files())
        return t.filter(pa.array(np.asarray(t["index"]) < self.info["total_frames"]))

    def episode(self, k: int) -> dict[str, np.ndarray]:
        """Episode ``k``'s frames as numpy arrays ``(L, ...)`` by feature, plus ``"meta"``."""
        if not 0 <= k < len(self.episodes):
            raise InvalidInputError(f"episode: {k} not in [0, {len(self.episodes)})")
        e = self.episodes[k]
        path = self.root / self.info["data_path"].format(
            chunk_index=e["data/chunk_index"], file_index=e["data/file_index"]
        )
        t = _read_data(path)
        mask = np.asarray(t["episode_index"]) == e["episode_index"]
        if mask.sum() != e["length"]:
            raise DatasetError(
                f"{path}: holds {mask.sum()} frames of episode {k}, its metadata says "
                f"{e['length']} (dexman inspect --check lists what else is wrong)"
            )
        out: dict[str, Any] = {
            name: _numpy(t[name], feat["shape"])[mask]
            for name, feat in self.info["features"].items()
            if feat["dtype"] != "video"
        }
        out["meta"] = json.loads(e["meta"])
        return out

    def video(self, k: int, key: str) -> np.ndarray:
        """Episode ``k``'s camera view ``key`` (e.g. ``observation.images.head``), decoded:
        ``(L, H, W, 3)`` uint8 RGB."""
        from dexman.cameras import read_mp4

        if key not in _video_keys(self.info):
            raise InvalidInputError(f"key: {key!r} is not one of {_video_keys(self.info)}")
        if not 0 <= k < len(self.episodes):
            raise InvalidInputError(f"episode: {k} not in [0, {len(self.episodes)})")
        e = self.episodes[k]
        rel = self.info["video_path"].format(
            video_key=key,
            chunk_index=e[f"videos/{key}/chunk_index"],
            file_index=e[f"videos/{key}/file_index"],
        )
        if not (self.root / rel).exists():
            raise DatasetError(f"{self.root / rel}: missing (dexman inspect --check lists more)")
        frames = read_mp4(self.root / rel)
        first = round(e[f"videos/{key}/from_timestamp"] * self.info["fps"])
        out = frames[first : first + e["length"]]
        if len(out) != e["length"]:
            raise DatasetError(f"{rel}: {len(out)} frames of episode {k}, expected {e['length']}")
        return out

    def torch(self):
        """A ``torch.utils.data.Dataset`` of frames: dicts of tensors by feature (the camera
        views are not in it: :meth:`video`, or LeRobot's ``LeRobotDataset``, decode them)."""
        import torch

        table = self.to_arrow()
        feats = {k: f for k, f in self.info["features"].items() if f["dtype"] != "video"}
        cols = {name: _numpy(table[name], feat["shape"]) for name, feat in feats.items()}

        class _Frames(torch.utils.data.Dataset):
            def __len__(self):
                return len(table)

            def __getitem__(self, i):
                return {k: torch.tensor(v[i]) for k, v in cols.items()}

        return _Frames()


def _read_data(path: Path):
    import pyarrow.parquet as pq

    try:
        return pq.read_table(path)
    except FileNotFoundError as exc:
        raise DatasetError(f"{path}: missing (dexman inspect --check lists the damage)") from exc
    except (OSError, ValueError) as exc:
        raise DatasetError(f"{path}: unreadable ({exc})") from exc


def load(path: str | os.PathLike) -> SkillDataset:
    """Opens a dataset folder written by :class:`DatasetWriter` (or any LeRobot v3.0 dataset
    with the same metadata files). Raises :class:`DatasetError` naming the file that is
    missing or unreadable."""
    root = Path(path)
    if not (root / "meta" / "info.json").exists():
        raise DatasetError(f"{root}: not a dataset (no meta/info.json)")
    info = _read_info(root)
    episodes = _read_episodes(root, info)
    tasks = [
        r["task"]
        for r in sorted(_read_rows(root / "meta" / "tasks.parquet"), key=lambda r: r["task_index"])
    ]
    return SkillDataset(root, info, episodes, tasks)


def check(path: str | os.PathLike, deep: bool = True) -> list[str]:
    """Checks a dataset against itself; returns the problems found (empty when it is sound).

    Checked: ``info.json`` (readable, v3.0, features and totals), the tasks and every
    episodes file (readable; episode indices 0..N-1; frame ranges contiguous and summing to
    ``total_frames``; tasks known), every data file (present; a readable footer; its row
    count and columns as its episodes and the features say), assets the episodes name, and
    files an interrupted append left. With ``deep``, every data file is also read whole and
    its ``index``, ``episode_index`` and ``frame_index`` columns are checked row by row.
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
    n, frames = info["total_episodes"], info["total_frames"]
    try:
        tasks = {r["task"] for r in _read_rows(root / "meta" / "tasks.parquet")}
    except DatasetError as exc:
        problems.append(str(exc))
        tasks = None
    if [e["episode_index"] for e in episodes] != list(range(n)):
        have = len(episodes)
        problems.append(
            f"meta/episodes: {have} episodes with indices not 0..{n - 1} as info.json's "
            f"total_episodes {n} says"
        )
    at = 0
    by_file: dict[tuple[int, int], list[dict]] = {}
    for e in episodes:
        k = e["episode_index"]
        if e["dataset_from_index"] != at or e["dataset_to_index"] - at != e["length"]:
            problems.append(
                f"episode {k}: frames [{e['dataset_from_index']}, {e['dataset_to_index']}) "
                f"of length {e['length']}, expected to start at {at}"
            )
        at = e["dataset_to_index"]
        if tasks is not None and not set(e["tasks"]) <= tasks:
            problems.append(f"episode {k}: task {e['tasks']} not in meta/tasks.parquet")
        asset = json.loads(e.get("meta") or "{}").get("object_mesh")
        if asset and not (root / asset).exists():
            problems.append(f"episode {k}: its object mesh {asset} is missing")
        by_file.setdefault((e["data/chunk_index"], e["data/file_index"]), []).append(e)
    if episodes and at != frames:
        problems.append(f"meta/episodes: {at} frames, info.json's total_frames says {frames}")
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
    nxt = _next_file(root, info)
    templates = [DATA_PATH, EPISODES_PATH]
    templates += [VIDEO_PATH.replace("{video_key}", k) for k in _video_keys(info)]
    for template in templates:
        for c, f in _listed(root, template):
            if (c, f) >= nxt:
                problems.append(
                    f"{template.format(chunk_index=c, file_index=f)}: left by an append that "
                    "did not finish (the next append removes it)"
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
