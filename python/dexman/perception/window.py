"""The manipulation window and the control rate: a long recording cut to the part that matters
(approach → grasp → manipulation → release) and resampled to the simulator's control rate.

A motion-capture take or a long video often holds more than the skill: the person walks up,
reaches from far (a wrist 0.3–0.6 m from the object, behind the person once aligned), handles
the object, puts it down and walks away; and it comes at its own rate (120 Hz mocap, a 10 fps
RGB-D camera), while the learner steps one reference frame per control period
(:attr:`dexman.sim.SimConfig.dt`, 1/30 s). :func:`prepare` does both: it finds the window
(:func:`detect_window`), cuts the track to it (:meth:`HandObjectTrack.cut`) and resamples it
(:meth:`HandObjectTrack.resample`) to :func:`control_fps`.

The events, from the object's poses and the hands (simulator frame, metres, seconds of the
original recording):

* **the object moves** — poses are first smoothed over ``smooth`` seconds (a box mean of
  positions, a chordal mean of rotations, over valid poses only), so mocap noise of a few
  millimetres does not count as motion; where the poses are noisier than that (estimated
  from their second differences) the thresholds are raised to ``NOISE_FACTOR`` times the
  smoothed noise, and the provenance says so. The object *has moved* once it is
  ``move_distance`` or ``move_angle`` from its rest pose (the smoothed first pose); it
  *starts to move* at the frame after the last one before that at which it was within half
  of them;
* **it comes to rest** — the same against the smoothed last pose, backwards: the first frame
  after the last one it was away, at which it is within half the thresholds of where it ends;
* **the grasping hands** — the hands whose nearest keypoint is within ``near_distance`` of the
  posed mesh's surface (:func:`dexman.geom.closest_points_on_mesh`) as the object starts to
  move (from ``smooth`` before to 0.25 s after); the nearest detected hand if none is;
* **the approach** — for each grasping hand, the last frame before the object moves at which
  it was farther than ``far_distance`` from the surface (the latest of the hands');
* **the grasp** — the first frame after the approach at which a grasping hand is within
  ``near_distance`` (the earliest of the hands');
* **the release** — the first frame once the object is at rest at which no grasping hand is
  within ``near_distance`` (a missing hand holds nothing), looked for up to ``release_wait``.

The window starts ``lead`` before the grasp, or before the object moves if that is earlier
(a smooth motion reaches 5 mm well after the hand closed), but not before the approach: a
hand still farther than ``far_distance`` from the object is not in it. It stops ``tail``
after the later of the rest and the release. Both ends stay within the recording;
``start`` / ``stop`` replace either. A recording whose object never moves is kept whole. The
window's first frame is the scene's start: the scene stage places the object from
``track.object_poses[0]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from dexman import _rotations, geom
from dexman.errors import DemoError, InvalidInputError
from dexman.perception.track import HandObjectTrack

__all__ = ["Window", "WindowConfig", "control_fps", "detect_window", "hand_distances", "prepare"]

HANDS = ("left", "right")
GRASP_AFTER = 0.25
"""Seconds after the object starts to move in which the grasping hands are looked for."""
REST = 0.5
"""Fraction of the motion thresholds within which the object is at rest."""
NOISE_FACTOR = 8.0
"""The motion thresholds are at least this many times the smoothed poses' noise per axis."""


@dataclass(frozen=True)
class WindowConfig:
    """Settings of the manipulation window (seconds, metres, radians); see the module
    docstring. ``PipelineConfig.window``."""

    enabled: bool = True
    """Cut to the detected window; False keeps the whole recording (it is still resampled)."""
    lead: float = 0.8
    """Seconds kept before the grasp or the object's motion, whichever is first (unless a
    hand is still far then)."""
    tail: float = 0.5
    """Seconds kept after the object comes to rest and the hands let go."""
    start: float | None = None
    """The window's start, seconds of the recording, instead of the detected one."""
    stop: float | None = None
    """The window's stop, seconds of the recording, instead of the detected one."""
    move_distance: float = 0.01
    """Metres from its rest pose at which the object has moved."""
    move_angle: float = 0.1
    """Radians from its rest pose at which the object has moved."""
    near_distance: float = 0.05
    """A hand's nearest keypoint this close to the object's surface holds it (metres)."""
    far_distance: float = 0.15
    """A hand farther than this from the object's surface is still on its way (metres)."""
    release_wait: float = 1.0
    """Seconds after the object comes to rest within which the hands' release is looked for."""
    smooth: float = 0.1
    """Seconds over which the object's poses are averaged before the motion tests."""

    def __post_init__(self) -> None:
        if not isinstance(self.enabled, bool):
            raise InvalidInputError(f"window.enabled: true or false, got {self.enabled!r}")
        for k in ("lead", "tail", "release_wait", "smooth"):
            if not _number(getattr(self, k), 0.0):
                raise InvalidInputError(f"window.{k}: seconds >= 0, got {getattr(self, k)!r}")
        for k in ("move_distance", "move_angle", "near_distance", "far_distance"):
            v = getattr(self, k)
            if not (_number(v, 0.0) and v > 0):
                raise InvalidInputError(f"window.{k}: a positive number, got {v!r}")
        if self.far_distance <= self.near_distance:
            raise InvalidInputError(
                f"window.far_distance: above window.near_distance ({self.near_distance}), "
                f"got {self.far_distance!r}"
            )
        for k in ("start", "stop"):
            v = getattr(self, k)
            if v is not None and not _number(v, 0.0):
                raise InvalidInputError(f"window.{k}: seconds >= 0 or null, got {v!r}")
            if v is not None and not self.enabled:
                raise InvalidInputError(f"window.{k}: given ({v!r}) with window.enabled false")
        if self.start is not None and self.stop is not None and self.stop <= self.start:
            raise InvalidInputError(
                f"window.stop: after window.start ({self.start} s), got {self.stop!r}"
            )


def _number(v, lower: float) -> bool:
    return (
        isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v >= lower
    )


@dataclass(frozen=True)
class Window:
    """A window of a track: frames ``start`` to ``stop`` (exclusive) of the track it was found
    in, the events it was found from (seconds of the original recording, None when not
    found) and why, in words."""

    start: int
    stop: int
    events: dict[str, float | None] = field(default_factory=dict)
    """``move_start``, ``move_end``, ``approach``, ``grasp``, ``release``."""
    hands: tuple[str, ...] = ()
    """The grasping hands (``"left"``, ``"right"``)."""
    text: str = ""
    """What the window is and why (the track's ``provenance["window"]``)."""
    summary: str = ""
    """What the window is, without the why."""


def control_fps() -> float:
    """The simulator's control rate, frames per second (``1 / dexman.sim.SimConfig().dt``)."""
    from dexman import sim

    return 1.0 / sim.SimConfig().dt


def hand_distances(track: HandObjectTrack) -> np.ndarray:
    """``(T, 2)`` metres from each hand's nearest keypoint to the surface of the object at its
    pose in that frame (hands (left, right)); NaN where the hand is missing."""
    hands, P = track.hands, track.object_poses
    out = np.full(hands.shape[:2], np.nan)
    ok = track.hand_valid & np.isfinite(hands).all(axis=(2, 3))
    if ok.any():
        # Keypoints into the object frame: R^T (p - t), one mesh query for every frame.
        rel = hands - P[:, None, None, :3, 3]
        local = np.einsum("tji,thkj->thki", P[:, :3, :3], rel)
        d = geom.closest_points_on_mesh(local[ok].reshape(-1, 3), track.vertices, track.faces)
        out[ok] = d.distance.reshape(-1, hands.shape[2]).min(axis=1)
    return out


def _smoothed(track: HandObjectTrack, half: int) -> tuple[np.ndarray, np.ndarray]:
    """Positions ``(T, 3)`` and rotations ``(T, 3, 3)`` of the object, averaged over the valid
    poses within ``half`` frames either side (NaN where there is none)."""
    P, w = track.object_poses, np.asarray(track.pose_valid, np.float64)
    n = len(P)
    lo = np.clip(np.arange(n) - half, 0, n)
    hi = np.clip(np.arange(n) + half + 1, 0, n)

    def box(x):
        c = np.concatenate([np.zeros((1, *x.shape[1:])), np.cumsum(x, axis=0)])
        return c[hi] - c[lo]

    count = box(w)
    with np.errstate(invalid="ignore", divide="ignore"):
        p = box(P[:, :3, 3] * w[:, None]) / count[:, None]
    U, _, Vt = np.linalg.svd(box(P[:, :3, :3] * w[:, None, None]))
    D = np.ones((n, 3))
    D[:, 2] = np.sign(np.linalg.det(U @ Vt))
    R = (U * D[:, None, :]) @ Vt
    p[count == 0], R[count == 0] = np.nan, np.nan
    return p, R


def _thresholds(track: HandObjectTrack, half: int, cfg: WindowConfig):
    """``(metres, radians, sentence or None)``: the motion thresholds, raised where the poses'
    own noise would cross them. The noise per frame is estimated from second differences
    (their median, robust to the motion itself), reduced by the smoothing's ``2 half + 1``
    frames; a threshold is at least ``NOISE_FACTOR`` times it."""
    P, ok = track.object_poses, np.asarray(track.pose_valid, bool)
    triple = ok[:-2] & ok[1:-1] & ok[2:]
    if triple.sum() < 10:
        return cfg.move_distance, cfg.move_angle, None
    p = P[:, :3, 3]
    d2 = (p[2:] - 2 * p[1:-1] + p[:-2])[triple]
    step = _rotations.log(np.swapaxes(P[:-1, :3, :3], 1, 2) @ P[1:, :3, :3])
    r2 = (step[1:] - step[:-1])[triple]
    # A white noise of σ per axis gives second differences of σ√6; the median of |x| of a
    # normal is 0.674 σ.
    sig_p, sig_r = (
        float(np.max(np.median(np.abs(x), axis=0))) / (0.674 * 6**0.5) for x in (d2, r2)
    )
    shrink = (2 * half + 1) ** 0.5
    dist = max(cfg.move_distance, NOISE_FACTOR * sig_p / shrink)
    angle = max(cfg.move_angle, NOISE_FACTOR * sig_r / shrink)
    if dist == cfg.move_distance and angle == cfg.move_angle:
        return dist, angle, None
    why = (
        f"the poses' noise ({sig_p * 1000:.1f} mm, {sig_r:.3f} rad per frame and axis) raises "
        f"the motion thresholds to {dist:.3g} m and {angle:.3g} rad"
    )
    return dist, angle, why


def _departure(p, R, k: int, dist: float, angle: float) -> np.ndarray:
    """``(T,)`` how far the object is from its smoothed pose in frame ``k``, in units of the
    thresholds (1 = ``dist`` metres or ``angle`` radians); NaN where unknown."""
    d = np.linalg.norm(p - p[k], axis=1) / dist
    cos = (np.einsum("ji,tji->t", R[k], R) - 1) / 2
    a = np.arccos(np.clip(cos, -1.0, 1.0)) / angle
    return np.fmax(d, a)


def detect_window(track: HandObjectTrack, config: WindowConfig | None = None) -> Window:
    """The manipulation window of ``track`` by ``config`` (see the module docstring).

    Raises:
        InvalidInputError: ``config.start`` / ``config.stop`` leave fewer than two frames of
            the recording, naming the key.
    """
    cfg = config or WindowConfig()
    n, fps, t = track.num_frames, float(track.fps), track.times
    span = f"{t[0]:.2f}–{t[-1]:.2f} s"
    if not cfg.enabled:
        summary = f"the whole recording, {span}"
        return Window(0, n, {}, (), f"{summary} (window.enabled false)", summary)
    half = round(cfg.smooth * fps / 2)
    p, R = _smoothed(track, half)
    known = np.isfinite(p).all(axis=1)
    events: dict[str, float | None] = dict.fromkeys(
        ("move_start", "move_end", "approach", "grasp", "release")
    )
    why: list[str] = []
    start, stop, grasping = 0, n - 1, ()
    away = np.zeros(n, bool)
    dist, angle = cfg.move_distance, cfg.move_angle
    if known.any():
        first, last = int(np.argmax(known)), n - 1 - int(np.argmax(known[::-1]))
        # The rest poses: a whole smoothing window's mean at either end, not a half window's.
        ref0, ref1 = min(first + half, last), max(last - half, first)
        dist, angle, noisy = _thresholds(track, half, cfg)
        if noisy:
            why.append(noisy)
        from_start = _departure(p, R, ref0, dist, angle)
        from_end = _departure(p, R, ref1, dist, angle)
        away = from_start > 1
    if not known.any():
        why.append("no valid object pose: the whole recording is kept")
    elif not away.any():
        why.append(
            f"the object never moves ({dist:.3g} m or {angle:.3g} rad from its first pose): "
            "the whole recording is kept"
        )
    else:
        cross = int(np.argmax(away))
        rest = np.flatnonzero(from_start[:cross] <= REST)
        onset = int(rest[-1]) + 1 if len(rest) else first
        # Still moving until the last frame away from where it ends (or, when it ends
        # near every pose it took, until it had moved).
        gone = np.flatnonzero(from_end > 1)
        moving = max(int(gone[-1]) if len(gone) else cross, cross)
        settled = np.flatnonzero(from_end[moving:] <= REST) + moving
        end = int(settled[0]) if len(settled) else None
        events["move_start"] = float(t[onset])
        events["move_end"] = None if end is None else float(t[end])
        grasping, hand_why, approach, grasp, release = _hands(track, onset, end, cfg, events)
        # Motion can show well after the grasp (a slow, smooth start): the lead runs from the
        # earlier of the two, so the grasp is in the window.
        begin = onset if grasp is None else min(onset, grasp)
        start = max(int(np.searchsorted(t, t[begin] - cfg.lead - 1e-9)), approach or 0)
        what = "the object moves" if begin == onset else "the grasp"
        rule = f"start = lead {cfg.lead:g} s before {what} ({t[begin]:.2f} s)"
        if approach is not None:
            rule = f"{rule}, not before the approach ({t[approach]:.2f} s)"
        moved = f"the object starts to move at {t[onset]:.2f} s"
        if end is None:
            why.append(f"{moved} and is still moving when the recording ends")
        else:
            why.append(f"{moved} and comes to rest at {t[end]:.2f} s")
            last_event = end if release is None else max(end, release)
            stop = int(np.searchsorted(t, t[last_event] + cfg.tail + 1e-9, "right")) - 1
            rule += f"; stop = {t[last_event]:.2f} s + tail {cfg.tail:g} s"
        why.extend(hand_why)
        why.append(rule)
    if cfg.start is not None:
        start = int(np.searchsorted(t, cfg.start - 1e-9))
        why.append(f"start {cfg.start:g} s given (window.start)")
    if cfg.stop is not None:
        stop = int(np.searchsorted(t, cfg.stop + 1e-9, "right")) - 1
        why.append(f"stop {cfg.stop:g} s given (window.stop)")
    stop = min(max(stop, 0), n - 1)
    if stop - start < 1:
        key = "window.start" if cfg.start is not None else "window.stop"
        if cfg.start is None and cfg.stop is None:
            raise DemoError(f"the detected window holds one frame ({'; '.join(why)})")
        raise InvalidInputError(
            f"{key}: leaves fewer than two frames of the recording ({span}); "
            f"start {cfg.start}, stop {cfg.stop}"
        )
    summary = (
        f"{t[start]:.2f}–{t[stop]:.2f} s of the recording ({span}), frames {start}–{stop} of "
        f"{n} at {fps:g} Hz"
    )
    return Window(start, stop + 1, events, grasping, f"{summary}: " + "; ".join(why), summary)


def _hands(track, onset: int, end: int | None, cfg: WindowConfig, events: dict):
    """``(grasping hands, sentences, approach, grasp and release frames or None)``; fills
    ``events["approach"]``, ``["grasp"]`` and ``["release"]``."""
    t = track.times
    d = hand_distances(track)
    back, ahead = round(cfg.smooth * track.fps), round(GRASP_AFTER * track.fps)
    near = np.nanmin(d[max(0, onset - back) : onset + ahead + 1], axis=0, initial=np.inf)
    holding = [h for h in range(2) if near[h] <= cfg.near_distance]
    why = []
    if not holding and np.isfinite(near).any():
        h = int(np.argmin(near))
        holding = [h]
        why.append(
            f"no hand is within {cfg.near_distance:g} m of the object as it starts to move; "
            f"the nearest is the {HANDS[h]} ({near[h]:.2f} m)"
        )
    elif not holding:
        why.append("no hand is detected as the object starts to move")
    approach = grasp = release = None
    for h in holding:
        far = np.flatnonzero(d[:onset, h] > cfg.far_distance)
        a = int(far[-1]) if len(far) else None
        after = 0 if a is None else a + 1
        close = np.flatnonzero(d[after : onset + ahead + 1, h] <= cfg.near_distance)
        g = after + int(close[0]) if len(close) else None
        parts = []
        if a is not None:
            parts.append(f"farther than {cfg.far_distance:g} m until {t[a]:.2f} s")
            approach = a if approach is None else max(approach, a)
        if g is not None:
            parts.append(f"within {cfg.near_distance:g} m from {t[g]:.2f} s")
            grasp = g if grasp is None else min(grasp, g)
        if parts:
            why.append(f"the {HANDS[h]} hand is " + ", ".join(parts))
    if end is not None and holding:
        wait = int(np.searchsorted(t, t[end] + cfg.release_wait + 1e-9, "right"))
        held = (d[end:wait][:, holding] <= cfg.near_distance).any(axis=1)
        if not held.all():
            release = end + int(np.argmin(held))
            why.append(f"the hands let go at {t[release]:.2f} s")
        else:
            why.append(
                f"a hand still holds the object {cfg.release_wait:g} s after it comes to rest"
            )
    events["approach"] = None if approach is None else float(t[approach])
    events["grasp"] = None if grasp is None else float(t[grasp])
    events["release"] = None if release is None else float(t[release])
    return tuple(HANDS[h] for h in holding), why, approach, grasp, release


def prepare(
    track: HandObjectTrack, config: WindowConfig | None = None, *, fps: float | None = None
) -> HandObjectTrack:
    """``track`` cut to its manipulation window (:func:`detect_window`) and resampled to
    ``fps`` (default :func:`control_fps`), as the scene stage and the learner take it;
    ``provenance["window"]``, ``provenance["rate"]`` and the notes say what was done. A track
    whose provenance already names a window is not cut again.

    Raises:
        InvalidInputError: a bad ``start`` / ``stop`` (see :func:`detect_window`) or ``fps``.
        DemoError: the window holds fewer than two frames at ``fps``.
    """
    fps = control_fps() if fps is None else fps
    out = track
    if "window" not in track.provenance:
        w = detect_window(track, config)
        out = track.cut(w.start, w.stop)
        out.provenance["window"] = w.text
        out.notes.append(f"window: {w.summary}")
    out = out.resample(fps)
    if out.num_frames < 2:
        raise DemoError(
            f"the window ({out.provenance['window']}) holds {out.num_frames} frame at "
            f"{fps:g} Hz; the learner needs two or more"
        )
    return out
