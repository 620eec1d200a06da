"""Keeping libraries' messages that a user cannot act on off the terminal.

MediaPipe's native code (TensorFlow Lite, absl) writes to the process's standard error
directly, past Python's ``sys.stderr``; trimesh logs a warning when its even sampling yields
fewer points than asked, which :func:`dexman.geom.sample_surface` already handles. Both go to
the ``dexman`` logger at debug level instead.
"""

from __future__ import annotations

import contextlib
import logging
import os
import tempfile
import threading

__all__ = ["native_stderr_to_log", "quiet_trimesh_sampling"]

log = logging.getLogger("dexman")
_lock = threading.Lock()


@contextlib.contextmanager
def native_stderr_to_log(what: str):
    """Within the block, file descriptor 2 (native code's standard error) goes to a temporary
    file, logged at debug level under ``what`` afterwards. Python's own ``sys.stderr`` is
    flushed first, so nothing written before is lost or reordered."""
    import sys

    with _lock, tempfile.TemporaryFile(mode="w+b") as tmp:
        sys.stderr.flush()
        saved = os.dup(2)
        try:
            os.dup2(tmp.fileno(), 2)
            yield
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            text = tmp.read().decode(errors="replace").strip()
            if text:
                log.debug("%s wrote to stderr:\n%s", what, text)


class _ShortSampleFilter(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        if record.getMessage().startswith("only got "):
            log.debug("trimesh: %s", record.getMessage())
            return False
        return True


_filter = _ShortSampleFilter()


def quiet_trimesh_sampling() -> None:
    """Moves trimesh's "only got N/M samples!" warning to the debug log (once per process)."""
    lg = logging.getLogger("trimesh.sample")
    if _filter not in lg.filters:
        lg.addFilter(_filter)
