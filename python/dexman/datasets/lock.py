"""Who may write a skill dataset: the writable check and the exclusive lock every append holds
(``fcntl.lockf`` on ``.dexman.lock``; see :mod:`dexman.datasets`)."""

from __future__ import annotations

import errno
import fcntl
import os
import tempfile
import threading
import time
from contextlib import contextmanager
from pathlib import Path

from dexman.datasets.layout import LOCK_NAME
from dexman.errors import DatasetError

__all__ = ["check_writable", "dataset_lock"]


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
