"""``meta/stats.json`` as LeRobot writes it, merged append by append."""

from __future__ import annotations

import numpy as np

QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)


def _sample(x: np.ndarray) -> dict[str, np.ndarray]:
    """The moments, extrema and quantiles of samples ``x (n, d)``, per dimension."""
    out = {"mean": x.mean(0), "sq": (x**2).mean(0), "min": x.min(0), "max": x.max(0)}
    return out | {f"q{round(100 * q):02d}": np.quantile(x, q, axis=0) for q in QUANTILES}


def _combine(stats: dict, key: str, new: dict, n: int, shape) -> None:
    """Merges the :func:`_sample` stats ``new`` of ``n`` samples into ``stats[key]``."""
    new = dict(new)
    s = stats.get(key)
    if s is not None:
        c0 = s["count"][0]
        old = {k: np.ravel(v) for k, v in s.items() if k != "count"}
        old["sq"] = old["std"] ** 2 + old["mean"] ** 2
        tot = c0 + n
        for k in new:
            if k == "min":
                new[k] = np.minimum(old[k], new[k])
            elif k == "max":
                new[k] = np.maximum(old[k], new[k])
            elif k in old:
                new[k] = (old[k] * c0 + new[k] * n) / tot
        n = tot
    std = np.sqrt(np.maximum(new.pop("sq") - new["mean"] ** 2, 0))
    stats[key] = {"count": [int(n)]} | {
        k: np.reshape(v, shape).tolist() for k, v in (new | {"std": std}).items()
    }


def _merge_stats(stats: dict, key: str, x: np.ndarray, shape=None, count=None, own=None) -> None:
    """Merges the samples ``x (n, d)`` of feature ``key`` into ``stats`` (in place), as
    LeRobot writes them: ``count``, ``mean``, ``std``, ``min``, ``max`` and the quantiles
    ``q01``..``q99``, each of ``shape`` (default ``(d,)``). Counts, means, variances, minima
    and maxima merge exactly; quantiles merge as count-weighted means of each append's (as
    LeRobot aggregates its per-episode stats). ``count``: what the samples stand for (e.g.
    images, for their pixels); it weighs the merge. ``own``: a dict that also gets the
    samples' stats alone (an episode's own), computed once for both."""
    n = len(x) if count is None else count
    new = _sample(x)
    shape = shape or (x.shape[1],)
    _combine(stats, key, new, n, shape)
    if own is not None:
        _combine(own, key, new, n, shape)


def _update_stats(stats: dict, arrays: dict[str, np.ndarray], own=None) -> None:
    """Merges an episode's numeric frames into ``stats`` (in place), and into ``own`` alone."""
    for k, a in arrays.items():
        if a.dtype.kind in "fiub":
            _merge_stats(stats, k, a.reshape(len(a), -1).astype(np.float64), own=own)


def _update_image_stats(
    stats: dict, videos: dict[str, np.ndarray], samples: int = 32, own=None
) -> None:
    """Merges per-channel stats of up to ``samples`` evenly spaced frames of each video, in
    [0, 1] and of shape ``(3, 1, 1)``, as LeRobot computes them for images (and into ``own``
    alone)."""
    for k, v in videos.items():
        pick = np.unique(np.linspace(0, len(v) - 1, min(samples, len(v))).round().astype(int))
        px = v[pick].reshape(-1, 3).astype(np.float64) / 255.0
        _merge_stats(stats, k, px, shape=(3, 1, 1), count=len(pick), own=own)
