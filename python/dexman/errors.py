"""The exceptions dexman raises.

Every error dexman raises on purpose is a :class:`DexmanError`. Errors about bad arguments are
also :class:`ValueError` s, so code that already catches ``ValueError`` keeps working. The
compiled core raises these same classes (the mapping lives in ``crates/dexman-py/src/error.rs``).
"""

from __future__ import annotations

__all__ = [
    "ConvergenceError",
    "DatasetError",
    "DegenerateGeometryError",
    "DemoError",
    "DexmanError",
    "InvalidInputError",
    "OutOfReachError",
    "RobotModelError",
]


class DexmanError(Exception):
    """Base class of every error dexman raises on purpose."""


class InvalidInputError(DexmanError, ValueError):
    """An argument is malformed: wrong shape or dtype, NaN/inf, out-of-range index, empty.

    The message starts with the argument's name.
    """


class DegenerateGeometryError(InvalidInputError):
    """The input is well formed but geometrically degenerate, so the result is undefined.

    For example collinear points given to a rigid registration or a plane fit, or a mesh with
    no face of non-zero area.
    """


class ConvergenceError(DexmanError, RuntimeError):
    """An iterative method had nothing to work with (e.g. ICP found no correspondences)."""


class RobotModelError(DexmanError, ValueError):
    """A robot description (MJCF) could not be read; the message names the file and element."""


class DemoError(DexmanError):
    """A demo could not be read, or lacks what a stage needs: the file and, where it applies,
    the frame or the missing sidecar."""


class OutOfReachError(DemoError):
    """A demo's motion stays beyond the robot's reach: the message names the wrist, by how
    much it misses (metres) and when (seconds from the start of the track), e.g. "the right
    wrist is 0.31 m out of reach from 2.10 s to 3.40 s"."""


class DatasetError(DexmanError):
    """A dataset folder could not be read or written: the path and why."""
