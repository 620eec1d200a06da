"""dexman: bimanual dexterous robot skills from human demonstrations.

The geometry tools are in :mod:`dexman.geom`, the robot model and its kinematics in
:mod:`dexman.robot`, errors in :mod:`dexman.errors`.
"""

from __future__ import annotations

from dexman import geom, robot, sim
from dexman._core import __version__
from dexman.errors import (
    ConvergenceError,
    DegenerateGeometryError,
    DexmanError,
    InvalidInputError,
    RobotModelError,
)

__all__ = [
    "ConvergenceError",
    "DegenerateGeometryError",
    "DexmanError",
    "InvalidInputError",
    "RobotModelError",
    "__version__",
    "geom",
    "robot",
    "sim",
]
