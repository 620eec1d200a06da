"""Argument checking and conversion for the geometry façade: the one layer that validates.

Each helper returns its argument in the form the compiled core takes (C-contiguous float64,
int64 face indices, bool masks, Python ints and floats) or raises
:class:`~dexman.errors.InvalidInputError` whose message starts with the argument's name.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dexman.errors import InvalidInputError

Shape = tuple[int | str, ...]

_INT_MAX = 2**63 - 1


def _fmt(shape: Shape) -> str:
    return "(" + ", ".join(str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"


def _array(x: Any, name: str, shape: Shape, kinds: str, dtype: Any) -> np.ndarray:
    """``x`` as a C-contiguous array of ``dtype``; ``shape`` has ints for fixed sizes and
    names for free ones; ``kinds`` are the accepted numpy dtype kinds."""
    try:
        a = np.asarray(x)
    except Exception as exc:  # ragged lists, objects that are not arrays
        raise InvalidInputError(f"{name}: cannot be read as an array ({exc})") from exc
    if a.dtype.kind not in kinds:
        raise InvalidInputError(f"{name}: unsupported dtype {a.dtype}")
    if a.ndim != len(shape) or any(
        isinstance(s, int) and s != d for s, d in zip(shape, a.shape, strict=False)
    ):
        raise InvalidInputError(f"{name}: expected shape {_fmt(shape)}, got {a.shape}")
    return np.ascontiguousarray(a, dtype=dtype)


def _floats(x: Any, name: str, shape: Shape) -> np.ndarray:
    return _array(x, name, shape, "fiu", np.float64)


def _faces(x: Any, name: str = "faces") -> np.ndarray:
    return _array(x, name, ("F", 3), "iu", np.int64)


def _masks(x: Any, name: str, shape: Shape) -> np.ndarray:
    a = _array(x, name, shape, "biu", None)
    return np.ascontiguousarray(a != 0) if a.dtype != np.bool_ else a


def _poses(x: Any, name: str) -> np.ndarray:
    return _floats(x, name, ("L", 4, 4))


def _int(x: Any, name: str, lower: int, upper: int = _INT_MAX) -> int:
    if isinstance(x, bool) or not isinstance(x, int | np.integer) or not lower <= x <= upper:
        raise InvalidInputError(f"{name}: expected an integer in [{lower}, {upper}], got {x!r}")
    return int(x)


def _positive_int(x: Any, name: str, upper: int = _INT_MAX) -> int:
    return _int(x, name, 1, upper)


def _nonneg_int(x: Any, name: str, upper: int = _INT_MAX) -> int:
    return _int(x, name, 0, upper)


def _float(x: Any, name: str) -> float:
    """A finite real number; range checks are the kernel's."""
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise InvalidInputError(f"{name}: expected a real number, got {x!r}") from None
    if not np.isfinite(v):
        raise InvalidInputError(f"{name}: must be finite, got {v}")
    return v
