"""The synthetic recordings' depth sensor: noise, holes and lost edges, one stream or chunks."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

__all__ = ["write_depth"]


def write_depth(out: Path, spec, depth: np.ndarray, rng) -> None:
    """Writes the rendered ``depth (T, H, W)`` metres as a sensor would give it, to
    ``out/depth/``: 16-bit PNGs in millimetres with the spec's noise (``depth_noise +
    depth_noise_range z²``), holes and lost edges, in one stream or in the chunks of
    ``spec.depth_chunks`` with a random scale and offset each (``chunks.json``)."""
    import cv2

    def png(path: Path, d: np.ndarray) -> None:
        mm = np.clip(np.round(d * 1000.0), 0, 65535).astype(np.uint16)
        cv2.imwrite(str(path), mm)

    n = len(depth)
    H, W = depth.shape[1:]

    def noise(d: np.ndarray) -> np.ndarray:
        sigma = spec.depth_noise + spec.depth_noise_range * d * d
        out = np.where(d > 0, d + rng.normal(size=d.shape) * sigma, 0.0)
        if spec.depth_holes > 0:
            out[_holes(rng, H, W, spec.depth_holes) | _depth_edges(d, 0.02)] = 0.0
        return out

    if spec.depth_chunks is None:
        for i in range(n):
            png(out / "depth" / f"{i:06d}.png", noise(depth[i]))
        return
    length, overlap = spec.depth_chunks
    starts = list(range(0, max(n - overlap, 1), length - overlap))
    chunks = []
    for k, s in enumerate(starts):
        e = min(s + length, n)
        a = 1.0 if k == 0 else float(np.exp(rng.normal(0, spec.chunk_scale_std)))
        b = 0.0 if k == 0 else float(rng.normal(0, spec.chunk_offset_std))
        d = out / "depth" / f"chunk_{k:03d}"
        d.mkdir(exist_ok=True)
        for i in range(s, e):
            png(d / f"{i:06d}.png", np.where(depth[i] > 0, a * noise(depth[i]) + b, 0.0))
        chunks.append({"start": s, "stop": e, "dir": d.name, "scale": a, "offset": b})
    (out / "depth" / "chunks.json").write_text(json.dumps({"chunks": chunks}, indent=1))


def _holes(rng, H: int, W: int, fraction: float) -> np.ndarray:
    """``(H, W)`` bool blobs covering about ``fraction`` of the image: smooth noise (bilinear
    upsampling of a 1/8-resolution grid) thresholded at its ``fraction`` quantile."""
    import cv2

    coarse = rng.normal(size=(max(H // 8, 2), max(W // 8, 2)))
    field = cv2.resize(coarse, (W, H), interpolation=cv2.INTER_LINEAR)
    return field < np.quantile(field, fraction)


def _depth_edges(d: np.ndarray, jump: float) -> np.ndarray:
    """``(H, W)`` bool pixels whose depth differs by more than ``jump`` from a 4-neighbour."""
    e = np.zeros(d.shape, bool)
    dy = np.abs(np.diff(d, axis=0)) > jump
    dx = np.abs(np.diff(d, axis=1)) > jump
    e[1:] |= dy
    e[:-1] |= dy
    e[:, 1:] |= dx
    e[:, :-1] |= dx
    return e
