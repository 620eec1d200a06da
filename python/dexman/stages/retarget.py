"""The retarget stage (§3.3): the placed human hands → the robot's
:class:`~dexman.retarget.Reference` (wrists by IK, fingers by the neural IK).

The reference's own wrist errors are checked as the scene stage checked the reach: a used
wrist that the retargeted motion leaves more than ``reach.tolerance`` from its target, over
frames that matter for longer than ``reach.max_span``, refuses the demo
(:class:`~dexman.errors.OutOfReachError`, the span named).
"""

from __future__ import annotations

from dexman import reach as reach_mod
from dexman import retarget as retarget_mod
from dexman.perception.track import HandObjectTrack
from dexman.reach import ReachConfig
from dexman.retarget import Reference
from dexman.stages.scene import PlacedScene

__all__ = ["ARTIFACT", "check_reach", "run"]

ARTIFACT = Reference


def check_reach(
    reference: Reference,
    track: HandObjectTrack,
    placed: PlacedScene,
    config: ReachConfig,
    where: str = "",
) -> None:
    """Raises :class:`~dexman.errors.OutOfReachError` when ``reference``'s wrists stay out of
    reach (:func:`dexman.reach.refuse` on ``Reference.wrist_pos_error`` over the frames that
    matter, :func:`dexman.reach.matters` of the placed track, for the detected hands)."""
    relevant = reach_mod.matters(placed.hands(track), placed.object_poses(track), track.vertices,
                                 track.faces, track.fps, near=config.near)  # fmt: skip
    relevant &= reference.detected.any(axis=0)
    reach_mod.refuse(reference.wrist_pos_error, relevant, reference.fps, reference.hands,
                     config, where, times=track.source_times)  # fmt: skip


def run(ctx, track: HandObjectTrack, placed: PlacedScene) -> Reference:
    """Retargets the track's hands, moved with the scene's placement, to ``ctx.config.robot``;
    refuses a reference whose wrists stay out of reach (:func:`check_reach`)."""
    ref = retarget_mod.retarget(placed.hands(track), fps=track.fps, robot=ctx.config.robot)
    path = getattr(ctx.demo, "path", None)
    check_reach(ref, track, placed, ctx.config.reach, f"{path}: " if path else "")
    return ref
