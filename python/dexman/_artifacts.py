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


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_FILE_MODE = 0o666 & ~_umask()
"""The mode ``open()`` gives a new file. Temporary files are created 0600; the renamed file
gets the usual mode instead, so other users of a shared filesystem can read what is shared."""


def atomic_write(path: str | os.PathLike, write, suffix: str = ".tmp") -> None:
    """Calls ``write(tmp)`` on a temporary path beside ``path`` (parents made), then renames
    it over ``path`` with the mode the umask gives; on any error (a full disk, a kill signal
    raised as an exception) the temporary file is removed and nothing is replaced."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.NamedTemporaryFile(dir=path.parent, suffix=suffix, delete=False) as f:
        tmp = Path(f.name)
    try:
        write(tmp)
        os.chmod(tmp, _FILE_MODE)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def save(directory: str | os.PathLike, stem: str, meta: dict[str, Any],
         arrays: dict[str, np.ndarray]) -> None:  # fmt: skip
    """Writes ``<stem>.npz`` then ``<stem>.json`` into ``directory`` (created if needed)."""
    d = Path(directory)

    def npz(p: Path) -> None:
        with open(p, "wb") as f:
            np.savez(f, **arrays)

    atomic_write(d / f"{stem}.npz", npz, ".npz.tmp")
    atomic_write(d / f"{stem}.json", lambda p: p.write_text(json.dumps(meta, indent=2)))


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
