"""The perception stage's artifact: hands and object tracked in the camera frame, with the
camera-to-simulator transform (:class:`HandObjectTrack`), and its settings
(:class:`PerceptionConfig`)."""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field

import numpy as np

from dexman import _artifacts, _rotations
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
    person: str = "auto"
    """``"auto"``: find the person (hands and arms, :mod:`dexman.perception.person`) in a
    recording with depth and without ``hand_masks/``, and keep them out of the object's
    masks, the fusion and the table; ``"off"``: do not."""
    depth_lag: int | None = None
    """Frames by which the depth stream lags the colour stream (depth image ``k + lag`` shows
    colour frame ``k``); ``None`` estimates it from the recording
    (:func:`~dexman.perception.depth.depth_lag`). Frames left without a partner are dropped."""

    def __post_init__(self) -> None:
        if self.method not in ("ours", "tracks", "refine"):
            raise InvalidInputError(f"method: ours, tracks or refine, got {self.method!r}")
        if not (0 < self.kabsch_threshold < 1 and 0 < self.icp_distance < 1):
            raise InvalidInputError("kabsch_threshold and icp_distance: metres in (0, 1)")
        if not self.scales or min(self.scales) <= 0:
            raise InvalidInputError(f"scales: positive, got {self.scales}")
        if self.person not in ("auto", "off"):
            raise InvalidInputError(f"person: auto or off, got {self.person!r}")
        if self.depth_lag is not None and not (
            isinstance(self.depth_lag, int) and not isinstance(self.depth_lag, bool)
        ):
            raise InvalidInputError(f"depth_lag: None or whole frames, got {self.depth_lag!r}")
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
    ``depth``, ``person``, ``mesh``, ``object_poses`` and ``body``, each a sidecar's file name or an
    estimator (with its model); ``window`` (:mod:`dexman.perception.window`) and ``rate``
    (:meth:`resample`) say which part of the recording the track holds and at what rate."""
    source_times: np.ndarray | None = None
    """``(T,)`` seconds of the original recording at each frame, once the track was cut or
    resampled (None: frame ``k`` is at ``k / fps``)."""
    hand_correction: np.ndarray | None = None
    """``(T, 2)`` metres along camera z: how far each detected hand was moved onto the depth
    after its size was fitted (:func:`~dexman.perception.depth.place_hands_on_depth`); NaN
    where it was not moved, None when the hands were not placed (a sidecar, or no depth)."""

    @property
    def num_frames(self) -> int:
        return len(self.T_cam_obj)

    @property
    def times(self) -> np.ndarray:
        """``(T,)`` seconds of the original recording at each frame."""
        if self.source_times is not None:
            return self.source_times
        return np.arange(self.num_frames) / self.fps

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
        for k in ("source_times", "hand_correction"):
            if getattr(self, k) is not None:
                arrays[k] = getattr(self, k)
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
                z.get("source_times"),
                z.get("hand_correction"),
            )
        except KeyError as exc:
            raise InvalidInputError(f"{directory}: not a saved HandObjectTrack (no {exc})") from exc

    def cut(self, start: int, stop: int) -> HandObjectTrack:
        """Frames ``start`` to ``stop`` (exclusive) of the track; :attr:`times` keeps the
        seconds of the original recording. Notes and provenance are copied, not extended."""
        n = self.num_frames
        if not (isinstance(start, (int, np.integer)) and isinstance(stop, (int, np.integer))
                and 0 <= start < stop <= n):  # fmt: skip
            raise InvalidInputError(f"start, stop: frames with 0 <= start < stop <= {n}, "
                                    f"got {start!r}, {stop!r}")  # fmt: skip
        sl = slice(int(start), int(stop))
        return dataclasses.replace(
            self,
            hands_cam=self.hands_cam[sl].copy(),
            hand_valid=self.hand_valid[sl].copy(),
            T_cam_obj=self.T_cam_obj[sl].copy(),
            pose_valid=self.pose_valid[sl].copy(),
            confidence=self.confidence[sl].copy(),
            masks=None if self.masks is None else self.masks[sl].copy(),
            source_times=np.array(self.times[sl], np.float64),
            hand_correction=None
            if self.hand_correction is None
            else self.hand_correction[sl].copy(),
            notes=list(self.notes),
            timings=dict(self.timings),
            provenance=dict(self.provenance),
        )

    def resample(self, fps: float) -> HandObjectTrack:
        """The track at ``fps`` frames per second over the same span, from its first frame.

        Frame ``k`` is at ``times[0] + k / fps`` seconds (as many frames as fit before the last
        one). Between the two source frames around it: hand keypoints and object positions
        are linear in time, object rotations are slerped (the shorter arc between the
        (w, x, y, z) quaternions, i.e. ``R0 exp(a log(R0ᵀ R1))``); a hand is missing (NaN,
        invalid) when it is missing in either of the two, so no detection is made up across a
        gap. ``pose_valid``, ``confidence``, ``masks`` and ``hand_correction`` are the nearest
        source frame's. A frame that falls on a source frame is that frame exactly. The same
        rate returns an unchanged copy. ``provenance["rate"]`` and a note say what was done.

        Raises:
            InvalidInputError: ``fps`` is not a positive finite number.
        """
        try:
            fps = float(fps)
        except (TypeError, ValueError):
            fps = math.nan
        if not (math.isfinite(fps) and fps > 0):
            raise InvalidInputError(f"fps: a positive number of frames per second, got {fps!r}")
        n, src = self.num_frames, float(self.fps)
        out = dataclasses.replace(
            self, notes=list(self.notes), timings=dict(self.timings),
            provenance=dict(self.provenance),
        )  # fmt: skip
        if abs(fps - src) <= 1e-9 * src:
            out.provenance["rate"] = f"{src:g} Hz, the recording's own"
            return out
        m = math.floor((n - 1) / src * fps + 1e-9) + 1
        u = np.arange(m) * (src / fps)  # positions in source frames
        whole = np.abs(u - np.round(u)) < 1e-9
        u[whole] = np.round(u[whole])
        i0 = np.minimum(np.floor(u).astype(np.int64), n - 1)
        i1 = np.minimum(i0 + 1, n - 1)
        a = u - i0
        on = a == 0
        near = np.minimum(np.floor(u + 0.5).astype(np.int64), n - 1)
        h0, h1 = self.hands_cam[i0], self.hands_cam[i1]
        w = a[:, None, None, None]
        hands = np.where(on[:, None, None, None], h0, (1 - w) * h0 + w * h1)
        valid = self.hand_valid[i0] & (self.hand_valid[i1] | on[:, None])
        hands[~valid] = np.nan
        P0, P1 = self.T_cam_obj[i0], self.T_cam_obj[i1]
        T = P0.copy()
        mid = ~on
        T[mid, :3, 3] = (1 - a[mid, None]) * P0[mid, :3, 3] + a[mid, None] * P1[mid, :3, 3]
        T[mid, :3, :3] = _rotations.slerp(P0[mid, :3, :3], P1[mid, :3, :3], a[mid])
        out.hands_cam, out.hand_valid, out.T_cam_obj = hands, valid, T
        out.pose_valid = self.pose_valid[near].copy()
        out.confidence = self.confidence[near].copy()
        out.masks = None if self.masks is None else self.masks[near]
        if self.hand_correction is not None:
            out.hand_correction = np.where(valid, self.hand_correction[near], np.nan)
        out.source_times = self.times[0] + np.arange(m) / fps
        out.fps = fps
        how = (
            "positions linear in time, rotations by slerp, a hand missing next to a missing "
            "frame; pose validity, confidence and masks of the nearest frame"
        )
        out.provenance["rate"] = f"{src:g} Hz resampled to {fps:g} Hz ({how})"
        out.notes.append(f"rate: {src:g} Hz resampled to {fps:g} Hz, {n} -> {m} frames")
        return out

    @classmethod
    def from_mocap(cls, demo: MocapDemo) -> HandObjectTrack:
        """A track of a mocap demo at the file's rate, every frame: the simulator frame is the
        camera frame (:func:`dexman.perception.window.prepare` cuts and resamples it)."""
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
