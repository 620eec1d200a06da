"""The retarget stage (§3.3): the placed human hands → the robot's
:class:`~dexman.retarget.Reference` (wrists by IK, fingers by the neural IK)."""

from __future__ import annotations

from dexman import retarget as retarget_mod
from dexman.perception.track import HandObjectTrack
from dexman.retarget import Reference
from dexman.stages.scene import PlacedScene

__all__ = ["ARTIFACT", "run"]

ARTIFACT = Reference


def run(ctx, track: HandObjectTrack, placed: PlacedScene) -> Reference:
    """Retargets the track's hands, moved with the scene's placement, to ``ctx.config.robot``."""
    return retarget_mod.retarget(placed.hands(track), fps=track.fps, robot=ctx.config.robot)
