"""The pipeline, one stage a module: perceive → scene → retarget → train → evaluate.

A stage is a :class:`Stage`: a function of the demo and the artifacts of earlier stages that
returns one typed artifact. Every artifact saves itself into a folder and loads from it in one
format (a JSON file of metadata beside an npz of arrays, written atomically; see
:mod:`dexman._artifacts`), so a stage's output can be cached, resumed, inspected, or brought
from elsewhere (a track perceived on a GPU machine, say) in place of running the stage.

=========  =========================  ======================================  ========
stage      inputs                     artifact                                paper
=========  =========================  ======================================  ========
perceive   the demo                   :class:`~dexman.perception.HandObjectTrack`  §3.2
scene      track                      :class:`~dexman.stages.scene.PlacedScene`    §3.3
retarget   track, scene               :class:`~dexman.retarget.Reference`          §3.3
train      track, scene, reference    :class:`~dexman.stages.train.TrainedRun`     §3.4
evaluate   track, scene, ref., run    :class:`~dexman.stages.evaluate.Evaluation`  §4.2
=========  =========================  ======================================  ========

:func:`dexman.curate.curate` runs them per demo with a cache; each is also usable alone, e.g.
``stages.scene.place(track)`` or ``stages.train.task_data(track)``.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, Self

from dexman.stages import evaluate, perceive, retarget, scene, train
from dexman.stages.config import PipelineConfig

__all__ = ["STAGES", "Artifact", "Context", "PipelineConfig", "Stage", "stage_names"]


class Artifact(Protocol):
    """What a stage returns: saved into a folder and loaded back from it."""

    def save(self, directory: str | os.PathLike) -> None: ...

    @classmethod
    def load(cls, directory: str | os.PathLike) -> Self: ...


@dataclass
class Context:
    """What every stage of one demo sees besides its input artifacts."""

    demo: Any
    """The :class:`~dexman.sources.Demo` or :class:`~dexman.sources.MocapDemo`."""
    config: PipelineConfig
    directory: Path
    """The folder this stage's artifact is saved in (training writes its run there as it goes,
    so a killed run resumes from its last checkpoint)."""
    log: Callable[[str], None] = field(default=lambda message: None)
    progress: Callable[[int, int], None] = field(default=lambda done, total: None)
    """Called as a long stage goes (training: after every update) with its units done and
    their total."""


@dataclass(frozen=True)
class Stage:
    """One step of the pipeline: ``run(context, *artifacts of inputs) -> artifact``."""

    name: str
    inputs: tuple[str, ...]
    """Names of the earlier stages whose artifacts ``run`` takes, in order."""
    artifact: type
    """The class of what ``run`` returns; it has ``save(directory)`` and ``load(directory)``."""
    folder: str
    """The artifact's folder under a demo's work dir."""
    run: Callable[..., Any]


STAGES: tuple[Stage, ...] = (
    Stage("perceive", (), perceive.ARTIFACT, "track", perceive.run),
    Stage("scene", ("perceive",), scene.PlacedScene, "scene", scene.run),
    Stage("retarget", ("perceive", "scene"), retarget.ARTIFACT, "reference", retarget.run),
    Stage("train", ("perceive", "scene", "retarget"), train.TrainedRun, "run", train.run),
    Stage("evaluate", ("perceive", "scene", "retarget", "train"), evaluate.Evaluation,
          "evaluation", evaluate.run),
)  # fmt: skip


def stage_names() -> tuple[str, ...]:
    """The stages' names in pipeline order."""
    return tuple(s.name for s in STAGES)
