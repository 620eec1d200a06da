"""Video files: camera views encoded to H.264 mp4 as LeRobot reads them, and read back (PyAV).
Below both the dataset code and the renderer, which use it."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from dexman.errors import InvalidInputError

__all__ = ["encode_mp4", "read_mp4"]


def encode_mp4(frames: np.ndarray, path: str | os.PathLike, fps: float, crf: int = 23) -> dict:
    """Encodes ``frames (N, H, W, 3)`` uint8 RGB to an H.264 (yuv420p) mp4 at ``fps`` with
    PyAV; returns the stream's ``video.*`` info as LeRobot records it."""
    import fractions

    import av

    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise InvalidInputError(f"frames: expected (N, H, W, 3) uint8, got {frames.shape}")
    H, W = frames.shape[1:3]
    if H % 2 or W % 2:
        raise InvalidInputError(f"frames: yuv420p needs an even height and width, got {H}×{W}")
    rate = fractions.Fraction(fps).limit_denominator(1001)
    with av.open(str(path), "w", format="mp4") as out:
        stream = out.add_stream("libx264", rate=rate)
        stream.width, stream.height, stream.pix_fmt = W, H, "yuv420p"
        stream.options = {"crf": str(crf), "g": "2", "preset": "veryfast"}
        for img in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)
    return {
        "video.height": H,
        "video.width": W,
        "video.codec": "h264",
        "video.pix_fmt": "yuv420p",
        "video.is_depth_map": False,
        "video.fps": float(fps),
        "video.channels": 3,
        "has_audio": False,
    }


def read_mp4(path: str | os.PathLike) -> np.ndarray:
    """Every frame of an mp4 as ``(N, H, W, 3)`` uint8 RGB (PyAV)."""
    import av

    try:
        with av.open(str(Path(path))) as f:
            return np.stack([fr.to_ndarray(format="rgb24") for fr in f.decode(video=0)])
    except (OSError, av.FFmpegError) as exc:
        raise InvalidInputError(f"{path}: not a readable video ({exc})") from exc
