"""Pluggable estimators of perception, chosen by name: hands, depth and object masks.

Each kind has a registry of factories (:func:`register`, :func:`create`, :func:`names`):

* ``hands`` — ``estimator(frames (T, H, W, 3) uint8, K (3, 3))`` → ``(keypoints (T, 2, 21, 3)
  camera frame metres, valid (T, 2))``. Built in: ``"mediapipe"`` (the offline default).
* ``depth`` — ``estimator(frames)`` → :class:`DepthEstimate`. Built in: ``"depth-anything"``,
  Depth Anything V2 (or any ``transformers`` depth-estimation model).
* ``masks`` — ``estimator(frames, first_mask (H, W) bool)`` → ``(T, H, W)`` bool; one that
  takes a ``depth`` keyword is also given the metric depth ``(T, H, W)`` when the demo has it,
  and one that takes ``person`` the person's masks as they are found
  (:class:`~dexman.perception.person.PersonMasks`, called with the frame and the pixels known
  to be the object's).
  Built in: ``"grabcut"`` (point tracks and GrabCut, offline) and ``"sam2"`` (SAM2 video
  segmentation through ``transformers``).

Plugins: an installed package declares estimators as entry points in the group
``dexman.estimators``, each named ``<kind>.<name>`` and pointing at the factory::

    [project.entry-points."dexman.estimators"]
    "hands.my-hands" = "my_package.estimators:MyHands"

They are found in every process that creates an estimator (curate's spawned workers and Ray
workers included) and loaded when first created; a name registered in code wins over an entry
point of the same name. Estimators registered in code (:func:`register`) are also handed to
curate's workers (:func:`registered`, :func:`restore`), as long as their factories pickle (a
class or function at a module's top level) and, on a Ray cluster, their module imports there.

The ``transformers`` adapters (``pip install 'dexman[estimators]'``) read their weights with
``from_pretrained``: from a local folder (``config.json``, the weights and the preprocessor's
JSON, as ``save_pretrained`` writes them) or from a hub id where the hub can be reached. They
run on the CPU unless ``device`` says otherwise.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dexman.errors import DexmanError

__all__ = [
    "DEFAULT_MODELS",
    "ENTRY_POINTS",
    "KINDS",
    "DepthAnything",
    "DepthEstimate",
    "GrabCutMasks",
    "MediaPipeHands",
    "Sam2Masks",
    "create",
    "names",
    "register",
    "registered",
    "restore",
]

KINDS = ("hands", "depth", "masks")

DEFAULT_MODELS = {
    "depth-anything": "depth-anything/Depth-Anything-V2-Small-hf",
    "sam2": "facebook/sam2.1-hiera-tiny",
}
"""Hub ids the adapters load when no model is named (a local folder can be given instead)."""

_REGISTRY: dict[str, dict[str, Callable[..., Any]]] = {k: {} for k in KINDS}
_BUILTIN: set[tuple[str, str]] = set()
ENTRY_POINTS = "dexman.estimators"
"""The entry-point group of estimator plugins (module docstring)."""


def register(kind: str, name: str, factory: Callable[..., Any]) -> None:
    """Makes ``factory(model=None, device="cpu")`` (returning an estimator of ``kind``, see
    the module docstring) available as ``name``; a name registered again is replaced."""
    if kind not in KINDS:
        raise DexmanError(f"estimator kind: one of {KINDS}, got {kind!r}")
    _REGISTRY[kind][name] = factory


def _entry_points() -> dict[tuple[str, str], Any]:
    """``{(kind, name): entry point}`` of the installed plugins (not loaded)."""
    from importlib.metadata import entry_points

    found = {}
    for ep in entry_points(group=ENTRY_POINTS):
        kind, _, name = ep.name.partition(".")
        if kind not in KINDS or not name:
            raise DexmanError(
                f"estimator plugin {ep.name!r} ({ep.value}): its entry point's name must be "
                f"<kind>.<name> with kind one of {KINDS}"
            )
        found[(kind, name)] = ep
    return found


def names(kind: str) -> list[str]:
    """The estimator names of ``kind``: registered in code, built in, and plugins."""
    if kind not in KINDS:
        raise DexmanError(f"estimator kind: one of {KINDS}, got {kind!r}")
    plugins = {n for k, n in _entry_points() if k == kind}
    return sorted(set(_REGISTRY[kind]) | plugins)


def registered() -> list[tuple[str, str, Callable[..., Any]]]:
    """``[(kind, name, factory)]`` registered in code (not the built-ins), for a worker
    process to :func:`restore`."""
    return [(k, n, f) for k in KINDS for n, f in _REGISTRY[k].items() if (k, n) not in _BUILTIN]


def restore(entries) -> None:
    """Registers what :func:`registered` returned in another process."""
    for kind, name, factory in entries:
        register(kind, name, factory)


def create(kind: str, name: str, model: str | None = None, device: str = "cpu"):
    """The estimator ``name`` of ``kind``, loading ``model`` (a folder or hub id) if it takes
    one.

    Raises:
        DexmanError: no such estimator (naming the registered ones), or its model or library
            cannot be loaded (naming them).
    """
    if kind not in KINDS:
        raise DexmanError(f"estimator kind: one of {KINDS}, got {kind!r}")
    if name not in _REGISTRY[kind]:
        ep = _entry_points().get((kind, name))
        if ep is None:
            raise DexmanError(f"{kind} estimator {name!r}: not one of {names(kind)}")
        try:
            factory = ep.load()
        except Exception as exc:  # an import error of the plugin's own: name the plugin
            raise DexmanError(
                f"{kind} estimator {name!r}: its plugin {ep.value} (entry point of "
                f"{ENTRY_POINTS}) does not load: {type(exc).__name__}: {exc}"
            ) from exc
        register(kind, name, factory)
    return _REGISTRY[kind][name](model=model, device=device)


@dataclass
class DepthEstimate:
    """A depth estimator's output for a video."""

    values: np.ndarray
    """``(T, H, W)`` at the frames' resolution: metres when ``kind == "metric"``, else a
    relative inverse depth (disparity up to an unknown scale and shift, larger is nearer)."""
    kind: str
    """``"metric"`` or ``"disparity"``."""
    source: str
    """What produced it (estimator and model), for the provenance."""


# ------------------------------------------------------------------------------ built-ins


class MediaPipeHands:
    """MediaPipe hand landmarks lifted to the camera frame (:func:`detect_hands`)."""

    source = "mediapipe"

    def __init__(self, model: str | None = None, device: str = "cpu") -> None:
        if model is not None:
            raise DexmanError("hands estimator mediapipe: its models ship in its wheel; no model")

    def __call__(self, frames: np.ndarray, K: np.ndarray):
        from dexman.perception.hands import detect_hands

        return detect_hands(frames, K)


class GrabCutMasks:
    """The first mask propagated by point tracks and refined by GrabCut
    (:func:`~dexman.perception.masks.propagate_mask`)."""

    source = "grabcut"

    def __init__(self, model: str | None = None, device: str = "cpu") -> None:
        if model is not None:
            raise DexmanError("masks estimator grabcut: takes no model")

    def __call__(
        self,
        frames: np.ndarray,
        first_mask: np.ndarray,
        depth: np.ndarray | None = None,
        person=None,
    ) -> np.ndarray:
        import cv2

        from dexman.perception.masks import propagate_mask

        gray = np.stack([cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in frames])
        return propagate_mask(gray, first_mask, frames, depth, person)


def _transformers(what: str):
    try:
        import transformers
    except ImportError as exc:
        raise DexmanError(f"{what}: needs transformers (pip install 'dexman[estimators]')") from exc
    return transformers


def _from_pretrained(what: str, classes, model: str):
    """Loads each of ``classes`` from ``model`` (a folder, else a hub id), naming both and
    the cause when it fails."""
    local = Path(model).expanduser()
    kwargs = {"local_files_only": True} if local.is_dir() else {}
    source = str(local) if local.is_dir() else model
    try:
        return [c.from_pretrained(source, **kwargs) for c in classes]
    except Exception as exc:  # OSError, ValueError, hub errors: all mean "cannot load"
        where = "folder" if local.is_dir() else "hub id (no such folder here)"
        raise DexmanError(
            f"{what}: cannot load the model from {where} {model!r}: {type(exc).__name__}: "
            f"{exc}. Give a folder with the model's config.json, weights and preprocessor "
            "files (as save_pretrained writes them), or a hub id with the hub reachable."
        ) from exc


class DepthAnything:
    """Monocular depth by a ``transformers`` depth-estimation model (Depth Anything V2 by
    default): ``"relative"`` models give a disparity, ``"metric"`` ones metres, as the model's
    ``config.depth_estimation_type`` says."""

    def __init__(self, model: str | None = None, device: str = "cpu", batch: int = 4) -> None:
        tf = _transformers("depth estimator depth-anything")
        model = model or DEFAULT_MODELS["depth-anything"]
        self.processor, self.model = _from_pretrained(
            "depth estimator depth-anything",
            [tf.AutoImageProcessor, tf.AutoModelForDepthEstimation],
            model,
        )
        self.model.eval().to(device)
        self.device, self.batch = device, batch
        metric = getattr(self.model.config, "depth_estimation_type", "relative") == "metric"
        self.kind = "metric" if metric else "disparity"
        self.source = f"depth-anything:{model}"

    def __call__(self, frames: np.ndarray) -> DepthEstimate:
        import torch

        H, W = frames.shape[1:3]
        out = np.empty((len(frames), H, W), np.float32)
        with torch.inference_mode():
            for lo in range(0, len(frames), self.batch):
                chunk = list(frames[lo : lo + self.batch])
                inputs = self.processor(images=chunk, return_tensors="pt").to(self.device)
                pred = self.model(**inputs)
                post = self.processor.post_process_depth_estimation(
                    pred, target_sizes=[(H, W)] * len(chunk)
                )
                for k, p in enumerate(post):
                    out[lo + k] = p["predicted_depth"].float().cpu().numpy()
        return DepthEstimate(out, self.kind, self.source)


class Sam2Masks:
    """SAM2 video segmentation (``transformers``' ``Sam2VideoModel``) prompted with the first
    frame's mask, propagated forward through the video."""

    def __init__(self, model: str | None = None, device: str = "cpu") -> None:
        tf = _transformers("masks estimator sam2")
        model = model or DEFAULT_MODELS["sam2"]
        self.processor, self.model = _from_pretrained(
            "masks estimator sam2", [tf.Sam2VideoProcessor, tf.Sam2VideoModel], model
        )
        self.model.eval().to(device)
        self.device = device
        self.source = f"sam2:{model}"

    def __call__(self, frames: np.ndarray, first_mask: np.ndarray) -> np.ndarray:
        import torch

        T, H, W = frames.shape[:3]
        session = self.processor.init_video_session(
            video=list(frames), inference_device=self.device
        )
        self.processor.add_inputs_to_inference_session(
            inference_session=session, frame_idx=0, obj_ids=1, input_masks=first_mask
        )
        masks = np.zeros((T, H, W), bool)
        with torch.inference_mode():
            for out in self.model.propagate_in_video_iterator(session, start_frame_idx=0):
                m = self.processor.post_process_masks(
                    [out.pred_masks], original_sizes=[[H, W]], binarize=True
                )[0]
                masks[out.frame_idx] = m[0, 0].cpu().numpy().astype(bool)
        masks[0] |= first_mask
        return masks


register("hands", "mediapipe", MediaPipeHands)
register("masks", "grabcut", GrabCutMasks)
register("masks", "sam2", Sam2Masks)
register("depth", "depth-anything", DepthAnything)
_BUILTIN.update((k, n) for k in KINDS for n in _REGISTRY[k])
