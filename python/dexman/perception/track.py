"""The perception stage's artifact: hands and object tracked in the camera frame, with the
camera-to-simulator transform (:class:`HandObjectTrack`), and its settings
(:class:`PerceptionConfig`)."""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from dexman import _artifacts
from dexman.errors import InvalidInputError
from dexman.sources import MocapDemo

__all__ = ["HandObjectTrack", "PerceptionConfig"]


@dataclass(frozen=True)
class PerceptionConfig:
    """Settings of :func:`perceive` (lengths in metres)."""

    method: str = "ours"
    """``"ours"`` (tracks then refinement), ``"tracks"`` (Kabsch chain only) or ``"refine"``
    (ICP from the previous pose, the FoundationPose-like baseline)."""
    max_points: int = 200
    """Point tracks kept on the object."""
    min_points: int = 40
    """Re-seed the tracks when fewer survive."""
    kabsch_threshold: float = 0.006
    icp_distance: float = 0.015
    icp_iterations: int = 30
    model_points: int = 1500
    """Surface samples of the mesh used for ICP."""
    scales: tuple[float, ...] = (0.8, 0.9, 1.0, 1.1, 1.25)
    """Mesh scale candidates (relative to the given mesh)."""
    min_fitness: float = 0.5
    """A refined pose counts as valid when this fraction of observed points fits the mesh."""
    min_object_pixels: int = 30
    table_threshold: float = 0.008
    rescale_by_hand: bool | None = None
    """Apply the App. A.2 hand-width rescale (default: when depth comes in chunks)."""
    seed: int = 0
    hands: str = "auto"
    """The hand estimator (:mod:`dexman.perception.estimators`): ``"auto"`` reads
    ``hands.npz`` when the demo has it and runs ``"mediapipe"`` otherwise; ``"sidecar"``
    requires the file; any other name runs that estimator."""
    depth: str = "auto"
    """The depth source: ``"auto"`` (or ``"sidecar"``) reads ``depth/`` or ``depth.npz``;
    an estimator's name (``"depth-anything"``) estimates it from the frames."""
    masks: str = "auto"
    """The object masks: ``"auto"`` reads a full ``masks/`` and otherwise propagates the first
    mask (or ``box.json``'s) with ``"grabcut"``; ``"sidecar"`` requires a full ``masks/``;
    an estimator's name (``"sam2"``) propagates the first mask with it."""
    depth_model: str | None = None
    """The depth estimator's weights: a folder or hub id (default: its own)."""
    mask_model: str | None = None
    """The masks estimator's weights: a folder or hub id (default: its own)."""
    device: str = "cpu"
    """Where the estimators run (a torch device)."""

    def __post_init__(self) -> None:
        if self.method not in ("ours", "tracks", "refine"):
            raise InvalidInputError(f"method: ours, tracks or refine, got {self.method!r}")
        if not (0 < self.kabsch_threshold < 1 and 0 < self.icp_distance < 1):
            raise InvalidInputError("kabsch_threshold and icp_distance: metres in (0, 1)")
        if not self.scales or min(self.scales) <= 0:
            raise InvalidInputError(f"scales: positive, got {self.scales}")
        for k in ("hands", "depth", "masks", "device"):
            if not (isinstance(getattr(self, k), str) and getattr(self, k)):
                raise InvalidInputError(f"{k}: an estimator name, got {getattr(self, k)!r}")


def _unpack_masks(z: dict, meta: dict) -> np.ndarray | None:
    if "masks_packed" not in z:
        return None
    shape = meta["mask_shape"]
    return np.unpackbits(z["masks_packed"], axis=-1, count=shape[-1]).astype(bool).reshape(shape)


@dataclass
class HandObjectTrack:
    """Perceived hands and object: camera frame, plus the camera-to-simulator transform.

    ``T`` frames; hands ordered (left, right), 21 MediaPipe keypoints.
    """

    fps: float
    K: np.ndarray
    hands_cam: np.ndarray
    """``(T, 2, 21, 3)`` metres, NaN where not detected."""
    hand_valid: np.ndarray
    """``(T, 2)`` bool."""
    vertices: np.ndarray
    """``(V, 3)`` object mesh (object frame, metres, the found scale applied)."""
    faces: np.ndarray
    T_cam_obj: np.ndarray
    """``(T, 4, 4)`` object-to-camera."""
    pose_valid: np.ndarray
    """``(T,)`` bool: the pose fits the observation (``confidence >= min_fitness``)."""
    confidence: np.ndarray
    """``(T,)`` fraction of the observed object points the posed mesh explains."""
    T_sim_cam: np.ndarray
    """``(4, 4)`` camera-to-simulator."""
    table_height: float
    scale: float = 1.0
    notes: list[str] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)
    masks: np.ndarray | None = None
    """``(T, height, width)`` bool object masks the poses were fitted to (None for mocap)."""
    provenance: dict[str, str] = field(default_factory=dict)
    """What produced each quantity: ``intrinsics``, ``hands``, ``masks``, ``hand_masks``,
    ``depth``, ``mesh``, ``object_poses`` and ``body``, each a sidecar's file name or an
    estimator (with its model)."""

    @property
    def num_frames(self) -> int:
        return len(self.T_cam_obj)

    @property
    def hands(self) -> np.ndarray:
        """``(T, 2, 21, 3)`` simulator frame, NaN where not detected."""
        R, t = self.T_sim_cam[:3, :3], self.T_sim_cam[:3, 3]
        out = self.hands_cam @ R.T + t
        out[~self.hand_valid] = np.nan
        return out

    @property
    def object_poses(self) -> np.ndarray:
        """``(T, 4, 4)`` object-to-simulator."""
        return self.T_sim_cam @ self.T_cam_obj

    def save(self, directory: str | os.PathLike) -> None:
        meta = {
            "fps": self.fps,
            "table_height": self.table_height,
            "scale": self.scale,
            "notes": self.notes,
            "timings": self.timings,
            "provenance": self.provenance,
        }
        arrays = {
            k: getattr(self, k)
            for k in (
                "K",
                "hands_cam",
                "hand_valid",
                "vertices",
                "faces",
                "T_cam_obj",
                "pose_valid",
                "confidence",
                "T_sim_cam",
            )
        }
        if self.masks is not None:
            meta["mask_shape"] = list(self.masks.shape)
            arrays["masks_packed"] = np.packbits(self.masks, axis=-1)
        _artifacts.save(directory, "track", meta, arrays)

    @classmethod
    def load(cls, directory: str | os.PathLike) -> HandObjectTrack:
        meta, z = _artifacts.load(directory, "track", "HandObjectTrack")
        try:
            return cls(
                meta["fps"],
                z["K"],
                z["hands_cam"],
                z["hand_valid"],
                z["vertices"],
                z["faces"],
                z["T_cam_obj"],
                z["pose_valid"],
                z["confidence"],
                z["T_sim_cam"],
                meta["table_height"],
                meta["scale"],
                meta["notes"],
                meta["timings"],
                _unpack_masks(z, meta),
                meta.get("provenance", {}),
            )
        except KeyError as exc:
            raise InvalidInputError(f"{directory}: not a saved HandObjectTrack (no {exc})") from exc

    @classmethod
    def from_mocap(cls, demo: MocapDemo) -> HandObjectTrack:
        """A track of a mocap demo: the simulator frame is the camera frame."""
        valid = np.isfinite(demo.hands).all(axis=(2, 3))
        th = demo.table_height
        if th is None:
            low = [
                (demo.vertices @ P[:3, :3].T + P[:3, 3])[:, 2].min() for P in demo.object_poses[:1]
            ]
            th = float(low[0])
        n = demo.num_frames
        return cls(
            demo.fps,
            np.eye(3),
            np.nan_to_num(demo.hands, nan=0.0),
            valid,
            demo.vertices,
            demo.faces,
            demo.object_poses,
            np.ones(n, bool),
            np.ones(n),
            np.eye(4),
            th,
            1.0,
            ["mocap: no perception"],
            provenance={"all": f"mocap: {demo.path}"},
        )
