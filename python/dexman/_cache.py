"""Where dexman keeps what it computes once per machine (trained networks, collision shapes)."""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["cache_dir"]


def cache_dir() -> Path:
    """``$DEXMAN_CACHE_DIR``, or ``~/.cache/dexman``."""
    return Path(os.environ.get("DEXMAN_CACHE_DIR", Path.home() / ".cache" / "dexman"))
