"""The settings of the whole pipeline, shared by every stage of a demo."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field

from dexman import robot as robot_mod
from dexman._config import build
from dexman.errors import InvalidInputError
from dexman.perception.track import PerceptionConfig
from dexman.perception.window import WindowConfig
from dexman.reach import ReachConfig
from dexman.rl.runs import TrainConfig

__all__ = ["PRESETS", "PipelineConfig"]


@dataclass(frozen=True)
class PipelineConfig:
    """Settings of every stage; its :meth:`hash` names a curation's work dir and tags every
    episode it writes."""

    train: TrainConfig = field(default_factory=TrainConfig)
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    rollouts: int = 10
    """Evaluation rollouts per demo; the successful ones become episodes."""
    seed: int = 0
    place: bool = True
    """Replace the perceived first pose by a stable one nearby (§3.3)."""
    robot: str = robot_mod.DEFAULT_ROBOT
    """The robot of every stage: a built-in name or a description's path
    (:func:`dexman.robot.load`)."""
    reach: ReachConfig = field(default_factory=ReachConfig)
    """The reach test, the placement for reach and the refusal (:mod:`dexman.reach`)."""
    window: WindowConfig = field(default_factory=WindowConfig)
    """The manipulation window the perceived track is cut to (:mod:`dexman.perception.window`)."""

    def __post_init__(self) -> None:
        if not (isinstance(self.rollouts, int) and self.rollouts >= 1):
            raise InvalidInputError(f"rollouts: a positive integer, got {self.rollouts!r}")
        if not (isinstance(self.robot, str) and self.robot):
            raise InvalidInputError(f"robot: a robot name or path, got {self.robot!r}")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> PipelineConfig:
        """A config from a dict of its settings (``to_dict``'s, or a part of it), each checked
        against its type (:func:`dexman._config.build`)."""
        return build(cls, d)

    def hash(self) -> str:
        """12 hex digits of the SHA-256 of the sorted JSON of :meth:`to_dict`."""
        text = json.dumps(self.to_dict(), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:12]


PRESETS = {
    "default": PipelineConfig(),
    # The bundled samples in minutes on two cores (``make demo``).
    "demo": PipelineConfig(train=TrainConfig(num_envs=64, updates=48)),
}
"""Named configs (``dexman curate --preset``)."""
