"""``face.json``: per-frame head pose and animation units (format ``markerless.face``, version 1).

::

    {"format": "markerless.face", "version": 1, "fps": F,
     "shape_units": {"<key>": value, ...},
     "eye_corner_distance_m": 0.09,
     "au_names": ["jaw_drop", ...],
     "frames": [{"frame": i, "tracked": true, "rotation_xyzw": [4], "translation_m": [3],
                 "au": {"<key>": weight, ...}, "confidence": c}, ...]}

``rotation_xyzw`` and ``translation_m`` place the Candide model frame in the world (metres): the
model scaled by :func:`tracking.face.candide.metric_scale` so its outer eye corners are
``eye_corner_distance_m`` apart. ``au`` holds every animation unit the tracker estimates (zero at
rest). Untracked frames are ``"tracked": false`` with null rotation, translation, au and
confidence. Extra top-level fields are carried in :attr:`FaceTrack.info`.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from capture.errors import FileFormatError, InputError, ShapeError
from capture.jsonfile import read_json, require, write_json

__all__ = ["FaceTrack", "write_face_json", "read_face_json", "FACE_FORMAT", "DEFAULT_EYE_CORNER_DISTANCE_M"]

FACE_FORMAT = "markerless.face"
#: Typical adult outer-eye-corner distance, metres (biocular width about 85-95 mm).
DEFAULT_EYE_CORNER_DISTANCE_M = 0.09


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.float64, copy=True)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class FaceTrack:
    """A per-frame head pose and animation-unit track (``face.json``).

    Attributes
    ----------
    fps : float
    shape_units : Mapping[str, float]
        Candide shape-unit weights by key (fixed for the take).
    rotation_xyzw : (F, 4) float64
        Unit quaternion (w last) rotating the Candide model frame into the world; NaN where untracked.
    translation_m : (F, 3) float64, metres
        Position of the model origin in the world; NaN where untracked.
    au : (F, A) float64
        Animation-unit weights (0 = at rest); NaN where untracked.
    au_names : tuple of str
        The A unit keys (usually :data:`tracking.face.candide.TRACKED_AUS`).
    confidence : (F,) float64
        In [0, 1]; NaN where unknown.
    eye_corner_distance_m : float
        The metric convention of the model frame: the Candide model scaled (:func:`metric_scale`) so
        its outer eye corners are this far apart.
    info : Mapping[str, Any]
        Extra top-level fields carried through the file.
    """

    fps: float
    shape_units: Mapping[str, float]
    rotation_xyzw: np.ndarray
    translation_m: np.ndarray
    au: np.ndarray
    au_names: tuple[str, ...]
    confidence: np.ndarray
    eye_corner_distance_m: float = DEFAULT_EYE_CORNER_DISTANCE_M
    info: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        q = np.asarray(self.rotation_xyzw, dtype=np.float64)
        n = q.shape[0] if q.ndim == 2 else -1
        if q.ndim != 2 or q.shape[1] != 4:
            raise ShapeError(f"FaceTrack.rotation_xyzw must be (F, 4), got {q.shape}")
        tr = np.asarray(self.translation_m, dtype=np.float64)
        if tr.shape != (n, 3):
            raise ShapeError(f"FaceTrack.translation_m must be ({n}, 3), got {tr.shape}")
        names = tuple(str(a) for a in self.au_names)
        au = np.asarray(self.au, dtype=np.float64).reshape(n, len(names)) if np.size(self.au) == n * len(names) else None
        if au is None:
            raise ShapeError(f"FaceTrack.au must be ({n}, {len(names)}), got {np.shape(self.au)}")
        c = np.asarray(self.confidence, dtype=np.float64)
        if c.shape != (n,):
            raise ShapeError(f"FaceTrack.confidence must be ({n},), got {c.shape}")
        if not self.fps > 0:
            raise InputError(f"FaceTrack.fps must be positive, got {self.fps}")
        object.__setattr__(self, "rotation_xyzw", _readonly(q))
        object.__setattr__(self, "translation_m", _readonly(tr))
        object.__setattr__(self, "au", _readonly(au))
        object.__setattr__(self, "au_names", names)
        object.__setattr__(self, "confidence", _readonly(c))
        object.__setattr__(self, "shape_units", dict((str(k), float(v)) for k, v in dict(self.shape_units).items()))
        object.__setattr__(self, "info", dict(self.info))

    @property
    def n_frames(self) -> int:
        return int(self.rotation_xyzw.shape[0])

    @property
    def tracked(self) -> np.ndarray:
        """(F,) bool: frames with a finite pose."""
        return np.isfinite(self.rotation_xyzw).all(axis=1) & np.isfinite(self.translation_m).all(axis=1)


_FRAME_FIELDS = ("frame", "tracked", "rotation_xyzw", "translation_m", "au", "confidence")


def _num(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def write_face_json(path: str | os.PathLike, track: FaceTrack, *, frame_extra: Mapping[int, Mapping[str, Any]] | None = None) -> Path:
    """Write ``face.json`` (format ``markerless.face`` version 1) atomically.

    Frames whose pose is not finite are written as ``"tracked": false`` with null rotation,
    translation, au and confidence; NaN entries elsewhere become null.

    Parameters
    ----------
    path : path-like
    track : FaceTrack
    frame_extra : {frame index: {field: JSON-able value}}, optional
        Extra fields of tracked frames (e.g. ``"vertices_px"``); readers keep only the fields
        they know.

    Returns
    -------
    Path
    """
    frames = []
    for i, ok in enumerate(track.tracked):
        if ok:
            q = track.rotation_xyzw[i]
            q = q / np.linalg.norm(q)
            frames.append(
                {
                    "frame": i,
                    "tracked": True,
                    "rotation_xyzw": [float(x) for x in q],
                    "translation_m": [float(x) for x in track.translation_m[i]],
                    "au": {n: _num(track.au[i, k]) for k, n in enumerate(track.au_names)},
                    "confidence": _num(track.confidence[i]),
                    **({k: v for k, v in frame_extra.get(i, {}).items() if k not in _FRAME_FIELDS} if frame_extra else {}),
                }
            )
        else:
            frames.append(
                {"frame": i, "tracked": False, "rotation_xyzw": None, "translation_m": None, "au": None, "confidence": None}
            )
    doc = {
        "format": FACE_FORMAT,
        "version": 1,
        "fps": float(track.fps),
        "shape_units": {k: float(v) for k, v in track.shape_units.items()},
        "eye_corner_distance_m": float(track.eye_corner_distance_m),
        "au_names": list(track.au_names),
    }
    for k, v in track.info.items():
        if k not in doc and k != "frames":
            doc[k] = v
    doc["frames"] = frames
    return write_json(path, doc)


def _vec(val, n: int, path, fld: str) -> np.ndarray:
    if val is None:
        return np.full(n, np.nan)
    if not isinstance(val, list) or len(val) != n:
        raise FileFormatError(path, f"expected a list of {n} numbers or null", field=fld)
    try:
        return np.array([np.nan if x is None else float(x) for x in val])
    except (TypeError, ValueError):
        raise FileFormatError(path, f"expected numbers, found {val!r}", field=fld) from None


def read_face_json(path: str | os.PathLike) -> FaceTrack:
    """Read ``face.json`` (format ``markerless.face`` version 1).

    Untracked frames (``"tracked": false``) and frames missing from the list read as NaN.

    Raises
    ------
    FileFormatError
        Missing file, wrong format/version, missing or malformed field (the message names it).
    """
    doc = read_json(path, format=FACE_FORMAT, versions=(1,))
    fps = require(doc, "fps", path, types=(int, float))
    if not fps > 0:
        raise FileFormatError(path, f"must be positive, got {fps}", field="fps")
    su = require(doc, "shape_units", path, types=dict)
    for k, v in su.items():
        if not isinstance(v, (int, float)):
            raise FileFormatError(path, f"expected a number, got {v!r}", field=f"shape_units.{k}")
    frames = require(doc, "frames", path, types=list)
    names: list[str] = list(doc.get("au_names") or [])
    for i, fr in enumerate(frames):
        a = fr.get("au") if isinstance(fr, dict) else None
        if isinstance(a, dict):
            names.extend(k for k in a if k not in names)
    idx = []
    for i, fr in enumerate(frames):
        if not isinstance(fr, dict):
            raise FileFormatError(path, "expected an object", field=f"frames[{i}]")
        f = require(fr, "frame", path, prefix=f"frames[{i}]", types=int)
        if f < 0:
            raise FileFormatError(path, f"negative frame index {f}", field=f"frames[{i}].frame")
        idx.append(f)
    if len(set(idx)) != len(idx):
        raise FileFormatError(path, "a frame index appears twice", field="frames")
    n = max(idx) + 1 if idx else 0
    q = np.full((n, 4), np.nan)
    tr = np.full((n, 3), np.nan)
    au = np.full((n, len(names)), np.nan)
    conf = np.full(n, np.nan)
    for i, (f, fr) in enumerate(zip(idx, frames)):
        pre = f"frames[{i}]"
        tracked = require(fr, "tracked", path, prefix=pre, types=bool)
        if not tracked:
            continue
        q[f] = _vec(require(fr, "rotation_xyzw", path, prefix=pre), 4, path, f"{pre}.rotation_xyzw")
        tr[f] = _vec(require(fr, "translation_m", path, prefix=pre), 3, path, f"{pre}.translation_m")
        a = fr.get("au") or {}
        if not isinstance(a, dict):
            raise FileFormatError(path, "expected an object {name: weight}", field=f"{pre}.au")
        for k, name in enumerate(names):
            v = a.get(name, 0.0)
            if v is not None and not isinstance(v, (int, float)):
                raise FileFormatError(path, f"expected a number, got {v!r}", field=f"{pre}.au.{name}")
            au[f, k] = np.nan if v is None else float(v)
        c = fr.get("confidence")
        if c is not None and not isinstance(c, (int, float)):
            raise FileFormatError(path, f"expected a number, got {c!r}", field=f"{pre}.confidence")
        conf[f] = np.nan if c is None else float(c)
    info = {k: v for k, v in doc.items() if k not in ("format", "version", "fps", "shape_units", "frames", "au_names", "eye_corner_distance_m")}
    ecd = doc.get("eye_corner_distance_m", DEFAULT_EYE_CORNER_DISTANCE_M)
    if not isinstance(ecd, (int, float)) or not ecd > 0:
        raise FileFormatError(path, f"must be a positive number, got {ecd!r}", field="eye_corner_distance_m")
    return FaceTrack(float(fps), su, q, tr, au, tuple(names), conf, float(ecd), info)
