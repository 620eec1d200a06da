"""The dataset layout on disk: paths, ``info.json``, the episodes and tasks tables, and
reading them back (see :mod:`dexman.datasets`)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from dexman.errors import DatasetError

CODEBASE_VERSION = "v3.0"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
LAYOUT = 2
"""dexman's layout version (``info.json``'s ``dexman.layout``). Layout 1 stored poses as 4×4
matrices and features of several dimensions, and had no camera views."""
INDEX_COLUMNS = ("timestamp", "frame_index", "episode_index", "index", "task_index")
LOCK_NAME = ".dexman.lock"
KEY_COLUMN = "dexman/key"
"""An episode metadata column: the key an append was given (e.g. a demo's digest and
config), so that one append is never written twice."""
REQUIRED_INFO = ("codebase_version", "fps", "features", "total_episodes", "total_frames")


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


def _episodes_table(rows: list[dict], video_keys=(), stats_keys=()):
    """The episodes' metadata rows as a table; ``stats_keys``: the per-episode stats columns
    (``stats/<feature>/<stat>``, LeRobot v3.0's), lists of floats (``count``: of ints)."""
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
    fields += [
        (k, pa.list_(pa.int64() if k.endswith("/count") else pa.float64())) for k in stats_keys
    ]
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


def _read_data(path: Path):
    import pyarrow.parquet as pq

    try:
        return pq.read_table(path)
    except FileNotFoundError as exc:
        raise DatasetError(f"{path}: missing (dexman inspect --check lists the damage)") from exc
    except (OSError, ValueError) as exc:
        raise DatasetError(f"{path}: unreadable ({exc})") from exc
