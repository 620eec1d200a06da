"""The perceive stage (§3.2): a demo → :class:`~dexman.perception.HandObjectTrack`, hands and
object in the camera frame with the camera-to-simulator transform, cut to the manipulation
window and at the simulator's control rate (:mod:`dexman.perception.window`)."""

from __future__ import annotations

from dexman import perception
from dexman.perception import window
from dexman.perception.track import HandObjectTrack

__all__ = ["ARTIFACT", "run"]

ARTIFACT = HandObjectTrack


def run(ctx) -> HandObjectTrack:
    """Perceives ``ctx.demo`` with ``ctx.config.perception``, aligned to ``ctx.config.robot``;
    then cuts the track to ``ctx.config.window`` and resamples it to the control rate
    (:func:`dexman.perception.window.prepare`), mocap and video alike."""
    track = perception.perceive(ctx.demo, ctx.config.perception, robot=ctx.config.robot)
    out = window.prepare(track, ctx.config.window)
    ctx.log(f"window: {out.provenance['window']}")
    return out
