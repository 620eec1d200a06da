"""The worker threads of the geometry kernels (``dexman_geom::parallel``)."""

from __future__ import annotations

from dexman import _core
from dexman.geom._checks import _positive_int

__all__ = ["get_num_threads", "set_num_threads"]


def set_num_threads(n: int | None) -> None:
    """Sets the number of worker threads of the geometry kernels (``None``: back to
    ``DEXMAN_NUM_THREADS`` or all cores)."""
    _core.set_num_threads(None if n is None else _positive_int(n, "n", 4096))


def get_num_threads() -> int:
    """Number of worker threads the geometry kernels use."""
    return _core.get_num_threads()
