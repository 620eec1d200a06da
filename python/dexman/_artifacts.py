"""Saving and loading artifacts: a JSON file of metadata and an npz of arrays per artifact,
each written to a temporary name and renamed, so a killed run never leaves half a file."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from dexman.errors import InvalidInputError


def atomic_write(path: str | os.PathLike, write) -> None:
    """Calls ``write(tmp)`` on a temporary path beside ``path`` (parents made), then renames
    it over ``path``; on any error the temporary file is removed and nothing is replaced."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.NamedTemporaryFile(dir=path.parent, suffix=".tmp", delete=False) as f:
        tmp = Path(f.name)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def save(directory: str | os.PathLike, stem: str, meta: dict[str, Any],
         arrays: dict[str, np.ndarray]) -> None:  # fmt: skip
    """Writes ``<stem>.npz`` then ``<stem>.json`` into ``directory`` (created if needed)."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    with tempfile.NamedTemporaryFile(dir=d, suffix=".npz.tmp", delete=False) as f:
        np.savez(f, **arrays)
    os.replace(f.name, d / f"{stem}.npz")
    with tempfile.NamedTemporaryFile("w", dir=d, suffix=".json.tmp", delete=False) as f:
        json.dump(meta, f, indent=2)
    os.replace(f.name, d / f"{stem}.json")


def load(directory: str | os.PathLike, stem: str, kind: str) -> tuple[dict[str, Any], dict]:
    """Reads what :func:`save` wrote; raises :class:`InvalidInputError` naming ``kind``."""
    d = Path(directory)
    try:
        meta = json.loads((d / f"{stem}.json").read_text())
        with np.load(d / f"{stem}.npz") as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, KeyError, ValueError) as exc:
        raise InvalidInputError(f"{d}: not a saved {kind} ({exc})") from exc
    return meta, arrays
