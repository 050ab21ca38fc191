"""The one exception hierarchy of markerless.

Every error a user can cause (bad input file, missing camera, wrong board, ...) is a
:class:`MarkerlessError` or one of its children. The CLI maps them to exit code 2 and
prints the message on one line, never a traceback. Messages name the file, camera,
frame or field involved and say what to do about it.

The hierarchy lives in ``capture`` because it is the first stage: every later stage
may import it (``markerless.errors`` re-exports it for users).
"""

from __future__ import annotations

__all__ = [
    "MarkerlessError",
    "InputError",
    "FileFormatError",
    "VideoError",
    "CameraError",
    "CalibrationError",
    "TrackingError",
    "RetargetError",
    "ShapeError",
]


class MarkerlessError(Exception):
    """Base of every error the user can cause or fix. Exit code 2 in the CLI."""

    exit_code = 2


class InputError(MarkerlessError, ValueError):
    """An argument, option or value is out of range or malformed."""


class ShapeError(InputError):
    """An array has the wrong shape or dtype."""


class FileFormatError(MarkerlessError):
    """A file is missing, truncated, of the wrong format/version, or lacks a field.

    Parameters
    ----------
    path : str or path-like
        The file concerned.
    message : str
        What is wrong and what to do.
    field : str, optional
        The dotted field path within the file (``cameras[2].intrinsics``).
    """

    def __init__(self, path, message: str, *, field: str | None = None):
        self.path = str(path)
        self.field = field
        where = f"{self.path}" + (f": field '{field}'" if field else "")
        super().__init__(f"{where}: {message}")


class VideoError(MarkerlessError):
    """A video cannot be opened or decoded."""


class CameraError(MarkerlessError):
    """A named camera is missing, unreadable or inconsistent with the others."""


class CalibrationError(MarkerlessError):
    """Calibration could not be carried out with the given boards/images."""


class TrackingError(MarkerlessError):
    """Face or body tracking could not run on the given input."""


class RetargetError(MarkerlessError):
    """Retargeting or export could not be carried out."""
