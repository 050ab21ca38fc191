"""The first-stage cascade's file: OpenCV's cascade XML (:meth:`~tracking.face.detection.cascade.LBPCascade.to_xml`),
kept beside the eigenface model it was trained on (:func:`first_stage_path`).
"""

from __future__ import annotations

import functools
import os
from pathlib import Path

from capture.errors import FileFormatError
from capture.jsonfile import atomic_write_bytes
from tracking.face.detection.cascade import LBPCascade
from tracking.face.detection.modelfile import DEFAULT_MODEL_PATH

__all__ = ["save_cascade", "load_cascade", "first_stage_path", "load_default_first_stage", "DEFAULT_FIRST_STAGE_PATH"]


def first_stage_path(model_path: str | os.PathLike) -> Path:
    """Where the first-stage cascade of the eigenface model file ``model_path`` lives: beside it,
    ``<stem>_first_stage.xml``."""
    p = Path(model_path)
    return p.with_name(p.stem + "_first_stage.xml")


#: The shipped first stage of the default eigenface model (``markerless train-eigenfaces`` rebuilds
#: both; ``--first-stage-only`` this one alone).
DEFAULT_FIRST_STAGE_PATH = first_stage_path(DEFAULT_MODEL_PATH)


def save_cascade(cascade: LBPCascade, path: str | os.PathLike) -> Path:
    """Write a cascade as OpenCV cascade XML, atomically."""
    return atomic_write_bytes(path, cascade.to_xml().encode("utf-8"))


def load_cascade(path: str | os.PathLike) -> LBPCascade:
    """Read a cascade XML written by :func:`save_cascade`.

    Raises
    ------
    FileFormatError
        Missing, unreadable, truncated, or not an LBP cascade of stumps.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise FileFormatError(path, f"cannot read the cascade ({e.__class__.__name__}: {e})") from None
    return LBPCascade.from_xml(text, source=str(path))


@functools.lru_cache(maxsize=4)
def _default_cached(path: str, mtime: float) -> LBPCascade:
    return load_cascade(path)


def load_default_first_stage() -> LBPCascade:
    """The shipped first stage of the default eigenface model (:data:`DEFAULT_FIRST_STAGE_PATH`).

    Raises
    ------
    FileFormatError
        The file is missing or unreadable (rebuild with ``markerless train-eigenfaces``).
    """
    p = DEFAULT_FIRST_STAGE_PATH
    if not p.is_file():
        raise FileFormatError(p, "the default first-stage cascade is missing; build it with `markerless train-eigenfaces`")
    return _default_cached(str(p), p.stat().st_mtime)
