"""dexman: bimanual dexterous robot skills from human demonstrations.

The geometry tools are in :mod:`dexman.geom`; errors in :mod:`dexman.errors`.
"""

from __future__ import annotations

from dexman import geom
from dexman._core import __version__
from dexman.errors import (
    ConvergenceError,
    DegenerateGeometryError,
    DexmanError,
    InvalidInputError,
)

__all__ = [
    "ConvergenceError",
    "DegenerateGeometryError",
    "DexmanError",
    "InvalidInputError",
    "__version__",
    "geom",
]
