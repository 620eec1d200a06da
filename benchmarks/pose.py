"""Object pose tracking against ground truth (the paper's Tab. 1 analogue), and MediaPipe hands
on the real clip.

Synthetic demos (``dexman.sources.synthetic``) with estimator-like noise: depth noise, fast
motion, the hand hiding part of the object, and depth in overlapping chunks with per-chunk
affine drift. Three methods on the same demos: ``tracks`` (Kabsch chain on LK tracks),
``refine`` (ICP from the previous pose, the FoundationPose-like baseline) and ``ours`` (tracks
then refinement). Metrics are App. B's from the geometry core, after aligning the first frame
(``add_s_auc``, ``vsd_auc``, ``failure_rate``, ``stability``); ``add_s_auc_raw`` skips that
alignment (the first-frame alignment turns a symmetric object's equally valid first pose into
an error, and our poses are metric, so the raw figure says more).

MediaPipe on ``../shared/assets/hand_video/test_video.mp4`` (skipped when absent): share of
frames with a hand, median frame-to-frame motion of the landmarks in pixels, ms per frame.

    python benchmarks/pose.py --quick --json
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from dexman import geom, perception
from dexman.sources import load_demo, synthetic

from _common import main

CLIP = Path(__file__).resolve().parents[2] / "shared" / "assets" / "hand_video" / "test_video.mp4"

SEQUENCES = {
    "box_fast": dict(frames=20, turn=1.5, move=(0.06, 0.04), depth_noise=0.002),
    "cylinder_chunks": dict(
        object="cylinder", size=(0.06, 0.06, 0.10), frames=40, turn=0.6, depth_chunks=(16, 6)
    ),
    "box": dict(frames=60, depth_noise=0.002),
    "two_hands": dict(hands=2, size=(0.08, 0.26, 0.08), object_xy=(0.33, 0.0), frames=40, turn=0.4),
}


def metrics(track, truth) -> dict:
    T, G = track.T_cam_obj, truth["T_cam_obj"]
    v, f, K = truth["vertices"], truth["faces"], truth["K"]
    masks = np.unpackbits(truth["masks"], axis=-1)[..., : truth["depth"].shape[-1]].astype(bool)
    depth = truth["depth"].astype(np.float64)
    # Dense surface points: the silhouette of the failure rate is a vertex projection.
    model = geom.sample_surface(v, f, 4000, 0)
    return {
        "add_s_auc": geom.auc(geom.add_s(T, G, model), 0.10),
        "add_s_auc_raw": geom.auc(geom.add_s(T, G, model, align=False), 0.10),
        "vsd_auc": geom.auc(geom.vsd(T, G, v, f, depth, masks, K), 0.5, 0.1, higher_is_better=True),
        "failure_rate": float(
            geom.failure_rate(T, G, model, masks, K, valid=track.pose_valid).rate
        ),
        "stability": float(geom.temporal_stability(T, G).mean),
    }


def mediapipe_figures() -> dict:
    if not CLIP.exists():
        return {"mediapipe": "skipped: no clip"}
    try:
        import mediapipe  # noqa: F401
    except ImportError:
        return {"mediapipe": "skipped: not installed"}
    demo = load_demo(CLIP)
    frames = demo.read_frames()
    t0 = time.perf_counter()
    kp, valid = perception.detect_hands(frames, demo.K)
    ms = (time.perf_counter() - t0) / len(frames) * 1000
    seen = valid.any(axis=1)
    side = int(np.argmax(valid.sum(axis=0)))
    uv = kp[:, side] @ demo.K.T
    uv = uv[..., :2] / uv[..., 2:]
    both = valid[1:, side] & valid[:-1, side]
    motion = np.linalg.norm(uv[1:] - uv[:-1], axis=-1).mean(axis=-1)[both]
    return {
        "mediapipe_frames": len(frames),
        "mediapipe_detection_rate": float(seen.mean()),
        "mediapipe_jitter_px": float(np.median(motion)) if len(motion) else float("nan"),
        "mediapipe_ms_per_frame": ms,
    }


def run(quick: bool) -> dict:
    names = ["box_fast", "cylinder_chunks"] if quick else list(SEQUENCES)
    methods = ("tracks", "refine", "ours")
    per: dict[str, list[dict]] = {m: [] for m in methods}
    seconds: dict[str, float] = dict.fromkeys(methods, 0.0)
    with tempfile.TemporaryDirectory() as tmp:
        for k, name in enumerate(names):
            spec = synthetic.SynthSpec(name=name, **SEQUENCES[name])
            path = synthetic.generate(spec, Path(tmp) / name, seed=k)
            demo = load_demo(path)
            truth = dict(np.load(path / "truth.npz"))
            for m in methods:
                t0 = time.perf_counter()
                track = perception.perceive(demo, perception.PerceptionConfig(method=m))
                seconds[m] += time.perf_counter() - t0
                per[m].append(metrics(track, truth))
    out: dict = {"sequences": names}
    for m in methods:
        for key in per[m][0]:
            out[f"{m}.{key}"] = float(np.mean([r[key] for r in per[m]]))
        out[f"{m}.seconds"] = seconds[m]
    out.update(mediapipe_figures())
    return out


if __name__ == "__main__":
    main(run, __doc__)
