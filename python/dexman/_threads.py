"""Scoped torch thread counts."""

from __future__ import annotations

import contextlib


@contextlib.contextmanager
def torch_threads(n: int):
    """Runs the block with ``n`` torch intra-op threads, restoring the previous count after
    (torch is imported here, not by importing this module)."""
    import torch

    prev = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(prev)
