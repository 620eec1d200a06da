"""The perceive stage (§3.2): a demo → :class:`~dexman.perception.HandObjectTrack`, hands and
object in the camera frame with the camera-to-simulator transform."""

from __future__ import annotations

from dexman import perception
from dexman.perception.track import HandObjectTrack

__all__ = ["ARTIFACT", "run"]

ARTIFACT = HandObjectTrack


def run(ctx) -> HandObjectTrack:
    """Perceives ``ctx.demo`` with ``ctx.config.perception``, aligned to ``ctx.config.robot``."""
    return perception.perceive(ctx.demo, ctx.config.perception, robot=ctx.config.robot)
