"""Re-export of the one exception hierarchy (defined in :mod:`capture.errors`, the first stage)."""

from capture.errors import (  # noqa: F401
    CalibrationError,
    CameraError,
    FileFormatError,
    InputError,
    MarkerlessError,
    RetargetError,
    ShapeError,
    TrackingError,
    VideoError,
)

__all__ = [
    "MarkerlessError",
    "InputError",
    "ShapeError",
    "FileFormatError",
    "VideoError",
    "CameraError",
    "CalibrationError",
    "TrackingError",
    "RetargetError",
]
