"""Reading a dataset: :func:`load` and :class:`SkillDataset` (see :mod:`dexman.datasets`)."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dexman.datasets.check import episode_problems
from dexman.datasets.layout import (
    _numpy,
    _read_data,
    _read_episodes,
    _read_info,
    _read_rows,
    _read_tables,
    _video_keys,
)
from dexman.errors import DatasetError, InvalidInputError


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
        """All frames as one Arrow table, in ``index`` order. Raises :class:`DatasetError`
        unless the data files hold exactly the frames ``0..total_frames-1``."""
        import pyarrow as pa

        t = _read_tables(self.data_files())
        n = self.info["total_frames"]
        t = t.filter(pa.array(np.asarray(t["index"]) < n))
        index = np.asarray(t["index"])
        order = np.argsort(index, kind="stable")
        if len(index) != n or not np.array_equal(index[order], np.arange(n)):
            raise DatasetError(
                f"{self.root}: the data files hold {len(index)} frames "
                f"({len(np.unique(index))} distinct indices), info.json says {n} "
                "(dexman inspect --check lists the damage)"
            )
        return t if np.array_equal(order, np.arange(n)) else t.take(pa.array(order))

    def _entry(self, k: int) -> dict:
        """Episode ``k``'s metadata row, by its ``episode_index``."""
        if not (isinstance(k, int | np.integer) and 0 <= k < len(self.episodes)):
            raise InvalidInputError(f"episode: {k!r} not in [0, {len(self.episodes)})")
        e = self.episodes[int(k)]
        if e["episode_index"] != k:  # load() refuses such metadata; a caller may edit it
            raise DatasetError(f"{self.root}: episode {k}'s metadata row holds episode "
                               f"{e['episode_index']}")  # fmt: skip
        return e

    def episode(self, k: int) -> dict[str, np.ndarray]:
        """Episode ``k`` (its ``episode_index``): its frames as numpy arrays ``(L, ...)`` by
        feature, plus ``"meta"``. Raises :class:`DatasetError` unless its data file holds
        exactly its frames ``dataset_from_index..dataset_to_index-1`` in order."""
        e = self._entry(k)
        path = self.root / self.info["data_path"].format(
            chunk_index=e["data/chunk_index"], file_index=e["data/file_index"]
        )
        t = _read_data(path)
        mask = np.asarray(t["episode_index"]) == e["episode_index"]
        lo, L = e["dataset_from_index"], e["length"]
        if mask.sum() != L or not np.array_equal(np.asarray(t["index"])[mask],
                                                 np.arange(lo, lo + L)):  # fmt: skip
            raise DatasetError(
                f"{path}: does not hold the {L} frames {lo}..{lo + L - 1} of episode {k} "
                f"({mask.sum()} rows of it) that its metadata says (dexman inspect --check "
                "lists what else is wrong)"
            )
        out: dict[str, Any] = {
            name: _numpy(t[name], feat["shape"])[mask]
            for name, feat in self.info["features"].items()
            if feat["dtype"] != "video"
        }
        out["meta"] = json.loads(e["meta"])
        return out

    def object_mesh(self, meta: dict) -> tuple[np.ndarray, np.ndarray]:
        """``(vertices (V, 3), faces (F, 3))`` of an episode's object mesh (its ``meta``'s
        ``object_mesh``, under ``assets/``), object frame, metres.

        Raises:
            InvalidInputError: the path leads outside the dataset (assets are read only from
                inside it), or the mesh is unreadable.
        """
        import trimesh

        path = self.root / meta["object_mesh"]
        if not path.resolve().is_relative_to(self.root.resolve()):
            raise InvalidInputError(
                f"{meta['object_mesh']}: the episode's object mesh is outside the dataset "
                f"{self.root}; assets are read only from inside it"
            )
        try:
            obj = trimesh.load(path, force="mesh", process=False)
        except (OSError, ValueError) as exc:
            raise InvalidInputError(f"{path}: the episode's object mesh is unreadable") from exc
        return np.asarray(obj.vertices, np.float64), np.asarray(obj.faces, np.int64)

    def video(self, k: int, key: str) -> np.ndarray:
        """Episode ``k``'s camera view ``key`` (e.g. ``observation.images.head``), decoded:
        ``(L, H, W, 3)`` uint8 RGB."""
        from dexman.video import read_mp4

        if key not in _video_keys(self.info):
            raise InvalidInputError(f"key: {key!r} is not one of {_video_keys(self.info)}")
        e = self._entry(k)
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


def load(path: str | os.PathLike) -> SkillDataset:
    """Opens a dataset folder written by :class:`DatasetWriter` (or any LeRobot v3.0 dataset
    with the same metadata files). Raises :class:`DatasetError` naming the file that is
    missing or unreadable, or what is wrong with the episodes' metadata
    (:func:`dexman.datasets.check.episode_problems`): an episode is never returned in the
    place of another."""
    root = Path(path)
    if not (root / "meta" / "info.json").exists():
        raise DatasetError(f"{root}: not a dataset (no meta/info.json)")
    info = _read_info(root)
    episodes = _read_episodes(root, info)
    problems = episode_problems(info, episodes)
    if problems:
        raise DatasetError(
            f"{root}: damaged (dexman inspect --check lists it all): " + "; ".join(problems[:3])
        )
    tasks = [
        r["task"]
        for r in sorted(_read_rows(root / "meta" / "tasks.parquet"), key=lambda r: r["task_index"])
    ]
    return SkillDataset(root, info, episodes, tasks)
