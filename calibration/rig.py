"""The camera rig (ordered cameras) and its ``rig.json`` file.

``rig.json`` (format ``markerless.rig``, version 1)::

    {"format": "markerless.rig", "version": 1, "units": "m",
     "cameras": [{"name": "cam0", "image_size": [w, h], "model": "opencv8",
                  "intrinsics": [fx, fy, cx, cy, k1, k2, p1, p2, k3, k4, k5, k6],
                  "rt_cam_world": [rx, ry, rz, tx, ty, tz]}, ...]}

``rt_cam_world`` is the Rodrigues vector (radians) then the translation (metres) mapping world
points into the camera. The order of ``cameras`` is the rig's order and is kept. Per-camera
fields other than the five above are kept in :attr:`Camera.info`, top-level fields other than
``format``/``version``/``units``/``cameras`` in :attr:`Rig.info`; both are written back. Floats
are written with ``repr`` so float64 values survive a write/read exactly.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

from capture.errors import CameraError, FileFormatError, InputError
from capture.jsonfile import read_json, write_json
from calibration.camera import CAMERA_FIELDS, DIST_NAMES, LENS_MODELS, Camera

__all__ = ["Rig", "read_rig", "write_rig", "rig_to_doc", "rig_from_doc", "RIG_FORMAT", "RIG_VERSION"]

RIG_FORMAT = "markerless.rig"
RIG_VERSION = 1
_TOP_FIELDS = ("format", "version", "units", "cameras")


@dataclass(frozen=True, eq=False)
class Rig:
    """An ordered tuple of cameras with unique names.

    Parameters
    ----------
    cameras : tuple of Camera
        In rig order (the order of rig.json and of every per-camera list in the pipeline).
    info : Mapping
        Extra top-level fields of rig.json (e.g. ``"calibration"`` statistics).

    Examples
    --------
    >>> rig["cam0"], rig[0], len(rig), rig.names   # doctest: +SKIP
    """

    cameras: tuple[Camera, ...]
    info: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        cams = tuple(self.cameras)
        for i, c in enumerate(cams):
            if not isinstance(c, Camera):
                raise InputError(f"Rig: cameras[{i}] is a {type(c).__name__}, expected a Camera")
        seen: dict[str, int] = {}
        for i, c in enumerate(cams):
            if c.name in seen:
                raise InputError(f"Rig: cameras[{i}] and cameras[{seen[c.name]}] are both named {c.name!r}; names must be unique")
            seen[c.name] = i
        if not isinstance(self.info, Mapping):
            raise InputError(f"Rig: info must be a mapping, got {type(self.info).__name__}")
        clash = [k for k in self.info if k in _TOP_FIELDS]
        if clash:
            raise InputError(f"Rig: info may not contain the reserved field(s) {clash}")
        object.__setattr__(self, "cameras", cams)
        object.__setattr__(self, "info", MappingProxyType(dict(self.info)))
        object.__setattr__(self, "_index", MappingProxyType(seen))

    @property
    def names(self) -> tuple[str, ...]:
        """Camera names in rig order."""
        return tuple(c.name for c in self.cameras)

    def index(self, name: str) -> int:
        """Position of the camera called ``name``; CameraError if there is none."""
        try:
            return self._index[name]
        except KeyError:
            raise CameraError(f"no camera named {name!r} in the rig; cameras are {', '.join(self.names)}") from None

    def __getitem__(self, key: int | str) -> Camera:
        if isinstance(key, str):
            return self.cameras[self.index(key)]
        if isinstance(key, bool) or not isinstance(key, int):
            raise InputError(f"Rig index must be a camera name or an int, got {type(key).__name__}")
        try:
            return self.cameras[key]
        except IndexError:
            raise CameraError(f"camera index {key} out of range; the rig has {len(self.cameras)} cameras") from None

    def __contains__(self, name: object) -> bool:
        return name in self._index

    def __len__(self) -> int:
        return len(self.cameras)

    def __iter__(self) -> Iterator[Camera]:
        return iter(self.cameras)

    def __eq__(self, other) -> bool:
        if not isinstance(other, Rig):
            return NotImplemented
        return self.cameras == other.cameras and dict(self.info) == dict(other.info)

    def __hash__(self) -> int:
        return hash(self.cameras)

    def __reduce__(self):  # pickling and deepcopy: rebuild through __init__
        return (Rig, (self.cameras, dict(self.info)))

    def subset(self, names) -> Rig:
        """A rig with only the named cameras, in the order given."""
        return Rig(tuple(self[n] for n in names), self.info)


# -- rig.json --------------------------------------------------------------------------------


def camera_to_doc(camera: Camera) -> dict:
    """The rig.json entry of one camera (standard fields, then ``info``)."""
    doc = {
        "name": camera.name,
        "image_size": [int(camera.image_size[0]), int(camera.image_size[1])],
        "model": camera.model,
        "intrinsics": [float(v) for v in camera.intrinsics],
        "rt_cam_world": [float(v) for v in camera.rt_cam_world],
    }
    doc.update(camera.info)
    return doc


def rig_to_doc(rig: Rig) -> dict:
    """The rig.json document of ``rig`` (a JSON-ready dict)."""
    doc: dict[str, Any] = {"format": RIG_FORMAT, "version": RIG_VERSION, "units": "m"}
    doc["cameras"] = [camera_to_doc(c) for c in rig.cameras]
    doc.update(rig.info)
    return doc


def write_rig(path: str | os.PathLike, rig: Rig) -> Path:
    """Write ``rig`` to ``path`` as rig.json (atomically).

    Parameters
    ----------
    path : path-like
        Destination file; its folder is created.
    rig : Rig

    Returns
    -------
    Path
        The path written.
    """
    if not isinstance(rig, Rig):
        raise InputError(f"write_rig: expected a Rig, got {type(rig).__name__}")
    try:
        return write_json(path, rig_to_doc(rig))
    except TypeError as e:  # an info value that JSON cannot hold
        raise InputError(f"{path}: cannot write the rig's info fields as JSON ({e}); use numbers, strings, lists, dicts") from None


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _numbers(doc: dict, key: str, path, prefix: str, n: int | None = None, what: str = "") -> list[float]:
    field_ = f"{prefix}.{key}"
    if key not in doc:
        raise FileFormatError(path, "missing", field=field_)
    v = doc[key]
    if not isinstance(v, list) or not all(_is_number(x) for x in v):
        raise FileFormatError(path, f"expected a list of numbers, got {_short(v)}", field=field_)
    if n is not None and len(v) != n:
        raise FileFormatError(path, f"expected {n} values{what}, got {len(v)}", field=field_)
    bad = [i for i, x in enumerate(v) if not math.isfinite(x)]
    if bad:
        raise FileFormatError(path, f"non-finite value at index {bad[0]}: {v[bad[0]]}", field=field_)
    return [float(x) for x in v]


def _short(v) -> str:
    s = repr(v)
    return s if len(s) <= 60 else s[:57] + "..."


def camera_from_doc(doc: Any, path, prefix: str) -> Camera:
    """One camera from its rig.json entry; FileFormatError naming ``prefix.<field>`` on any problem."""
    if not isinstance(doc, dict):
        raise FileFormatError(path, f"expected an object, got {_short(doc)}", field=prefix)
    if "name" not in doc:
        raise FileFormatError(path, "missing", field=f"{prefix}.name")
    name = doc["name"]
    if not isinstance(name, str) or not name:
        raise FileFormatError(path, f"expected a non-empty string, got {_short(name)}", field=f"{prefix}.name")
    if "image_size" not in doc:
        raise FileFormatError(path, "missing", field=f"{prefix}.image_size")
    size = doc["image_size"]
    if not (
        isinstance(size, list)
        and len(size) == 2
        and all(_is_number(s) and math.isfinite(s) and s == int(s) and s > 0 for s in size)
    ):
        raise FileFormatError(path, f"expected [width, height] positive integers, got {_short(size)}", field=f"{prefix}.image_size")
    if "model" not in doc:
        raise FileFormatError(path, "missing", field=f"{prefix}.model")
    model = doc["model"]
    if not isinstance(model, str) or model not in LENS_MODELS:
        raise FileFormatError(path, f"unknown lens model {_short(model)}; use one of {', '.join(LENS_MODELS)}", field=f"{prefix}.model")
    D = LENS_MODELS[model]
    names = "fx, fy, cx, cy" + (", " + ", ".join(DIST_NAMES[:D]) if D else "")
    k = _numbers(doc, "intrinsics", path, prefix, 4 + D, f" for model {model!r} ({names})")
    if not (k[0] > 0 and k[1] > 0):
        raise FileFormatError(path, f"focal lengths fx, fy must be > 0, got {k[0]}, {k[1]}", field=f"{prefix}.intrinsics")
    rt = _numbers(doc, "rt_cam_world", path, prefix, 6, " (rx, ry, rz, tx, ty, tz)")
    info = {key: val for key, val in doc.items() if key not in CAMERA_FIELDS}
    return Camera(name, (int(size[0]), int(size[1])), model, k, rt, info)


def rig_from_doc(doc: dict, path: str | os.PathLike = "<rig>") -> Rig:
    """A Rig from a parsed rig.json document (format and version already checked).

    Raises
    ------
    FileFormatError
        Naming ``path`` and the field (``units``, ``cameras``, ``cameras[3].intrinsics``, ...).
    """
    if "units" not in doc:
        raise FileFormatError(path, "missing (must be \"m\")", field="units")
    if doc["units"] != "m":
        raise FileFormatError(path, f"unsupported units {_short(doc['units'])}; rig files are in metres (\"m\")", field="units")
    if "cameras" not in doc:
        raise FileFormatError(path, "missing", field="cameras")
    cams_doc = doc["cameras"]
    if not isinstance(cams_doc, list) or not cams_doc:
        raise FileFormatError(path, f"expected a non-empty list of cameras, got {_short(cams_doc)}", field="cameras")
    cams = []
    seen: dict[str, int] = {}
    for i, cd in enumerate(cams_doc):
        cam = camera_from_doc(cd, path, f"cameras[{i}]")
        if cam.name in seen:
            raise FileFormatError(
                path, f"duplicate camera name {cam.name!r} (also cameras[{seen[cam.name]}]); names must be unique", field=f"cameras[{i}].name"
            )
        seen[cam.name] = i
        cams.append(cam)
    info = {key: val for key, val in doc.items() if key not in _TOP_FIELDS}
    return Rig(tuple(cams), info)


def read_rig(path: str | os.PathLike) -> Rig:
    """Read a rig.json file.

    Parameters
    ----------
    path : path-like

    Returns
    -------
    Rig
        Cameras in file order.

    Raises
    ------
    FileFormatError
        Missing, truncated or malformed file, wrong format or version, missing or invalid field
        (the message names the file and the field, e.g. ``cameras[3].intrinsics``).
    """
    doc = read_json(path, format=RIG_FORMAT, versions=(RIG_VERSION,))
    return rig_from_doc(doc, path)
