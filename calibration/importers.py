"""Rigs calibrated by other systems, brought into this project's world (Y up, metres).

:func:`import_rig` reads a Qualisys ``.qca.txt`` (:mod:`calibration.qualisys`), a caliscope,
anipose or Pose2Sim TOML (:mod:`calibration.toml_rigs`) or a rig.json, then

- turns the world so that the file's up axis becomes +Y (:func:`up_rotation`; Qualisys, Pose2Sim
  and caliscope are Z up; ``up="auto"`` takes the axis the cameras' image-up directions agree on),
- scales it to metres (``units="auto"`` for TOML: millimetres when the cameras stand more than
  30 units apart, as no room-sized rig does in metres),
- and describes the result (:func:`describe_rig`): each camera's centre and height, how far its
  image's up direction is from world up, and how far its optical axis passes from the point all
  axes pass closest to (the capture volume); warnings when one looks away from it.

The lens models and image sizes are kept as calibrated: a video cropped or scaled against its
calibration is for the tracker to handle (:func:`compare_video_sizes` says which).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from calibration.camera import Camera
from calibration.qualisys import read_qca
from calibration.rig import RIG_FORMAT, Rig, read_rig
from calibration.rotation import matrix_to_rodrigues
from calibration.toml_rigs import read_rig_toml
from capture.errors import FileFormatError, InputError

__all__ = [
    "import_rig",
    "up_rotation",
    "reorient_rig",
    "describe_rig",
    "volume_centre",
    "compare_video_sizes",
    "R_YUP_FROM_ZUP",
    "UP_AXES",
    "UNITS",
]

R_YUP_FROM_ZUP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
"""(3, 3): Z-up world coordinates -> Y-up ones, ``(x, y, z) -> (x, z, -y)`` (a -90 degree turn about X)."""

_UP = {
    "y": np.eye(3),
    "-y": np.diag([1.0, -1.0, -1.0]),
    "z": R_YUP_FROM_ZUP,
    "-z": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]),
    "x": np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]),
    "-x": np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
}
UP_AXES = tuple(_UP) + ("auto",)
"""Values of ``up``: the source world's up axis, or ``"auto"`` (from the cameras)."""

UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
"""Source length unit -> metres."""

MM_BASELINE = 30.0  # units="auto": cameras further apart than this (median) are in millimetres
LOOKS_AWAY_M = 1.5  # describe_rig: an optical axis passing further than this from the volume warns
TILTED_DEG = 45.0  # describe_rig: an image up direction further than this from world up warns


def up_rotation(up: str) -> np.ndarray:
    """(3, 3) float64 rotation taking a world whose up axis is ``up`` to one with +Y up.

    Parameters
    ----------
    up : {"x", "-x", "y", "-y", "z", "-z"}
    """
    if up not in _UP:
        raise InputError(f"up: expected one of {', '.join(_UP)}, got {up!r}")
    return _UP[up].copy()


def reorient_rig(rig: Rig, R_new_old, scale: float = 1.0) -> Rig:
    """The same cameras in a world rotated by ``R_new_old`` and scaled by ``scale``.

    Parameters
    ----------
    rig : Rig
    R_new_old : (3, 3) float64
        Rotation taking old world coordinates to new ones.
    scale : float
        New length units per old one (0.001 for millimetres to metres).

    Returns
    -------
    Rig
        ``x_cam = R R_new_old^T x_new + scale t`` for each camera.
    """
    A = np.asarray(R_new_old, dtype=np.float64)
    cams = []
    for c in rig:
        R = c.R_cam_world @ A.T
        cams.append(Camera(c.name, c.image_size, c.model, c.intrinsics,
                           np.concatenate([matrix_to_rodrigues(R), scale * c.rt_cam_world[3:]]), c.info))
    return Rig(tuple(cams), rig.info)


def _image_up_world(cam: Camera) -> np.ndarray:
    return -cam.R_cam_world[1]  # the camera's -Y (image up) in world coordinates


def _auto_up(rig: Rig, path) -> str:
    m = np.mean([_image_up_world(c) for c in rig], axis=0)
    if np.linalg.norm(m) < 0.5:
        raise InputError(f"{path}: the cameras' image-up directions do not agree (mean length {np.linalg.norm(m):.2f}); "
                         "give the world's up axis with --up x|-x|y|-y|z|-z")
    i = int(np.argmax(np.abs(m)))
    return ("-" if m[i] < 0 else "") + "xyz"[i]


def _auto_scale(rig: Rig) -> tuple[float, str]:
    c = np.array([cam.center_world for cam in rig])
    if len(c) >= 2:
        d = np.linalg.norm(c[:, None] - c[None], axis=-1)[np.triu_indices(len(c), 1)]
        spread = float(np.median(d))
    else:
        spread = float(np.linalg.norm(c[0]))
    return (0.001, "mm") if spread > MM_BASELINE else (1.0, "m")


def _detect_format(path: Path) -> str:
    try:
        head = path.read_bytes()[:512].lstrip()
    except FileNotFoundError:
        raise FileFormatError(path, "no such file") from None
    except IsADirectoryError:
        raise FileFormatError(path, "is a folder; give the calibration file") from None
    if head.startswith(b"<"):
        return "qualisys"
    if head.startswith(b"{"):
        return "markerless"
    return "toml"


def volume_centre(rig: Rig) -> np.ndarray:
    """(3,) float64, metres, world: the point with the least summed squared distance to every optical axis."""
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for c in rig:
        d = c.R_cam_world[2]
        P = np.eye(3) - np.outer(d, d)
        A += P
        b += P @ c.center_world
    if len(rig) < 2 or np.linalg.cond(A) > 1e8:
        c0 = rig[0]
        return c0.center_world + c0.R_cam_world[2] * 2.0  # one camera (or parallel axes): 2 m ahead
    return np.linalg.solve(A, b)


def describe_rig(rig: Rig) -> dict:
    """Where each camera is and where it looks, in a Y-up world (metres).

    Parameters
    ----------
    rig : Rig

    Returns
    -------
    dict
        ``{"volume_centre_m": [x, y, z], "cameras": [{"name", "image_size", "model", "centre_m",
        "height_m", "up_tilt_deg", "axis_miss_m", "distance_m"}], "warnings": [str]}``:
        ``up_tilt_deg`` is the angle between the camera's image-up direction and world +Y,
        ``axis_miss_m`` how far its optical axis passes from ``volume_centre_m`` (negative
        distance along the axis: the volume is behind it), ``distance_m`` from the centre.
    """
    centre = volume_centre(rig)
    cams, warnings = [], []
    for c in rig:
        o = c.center_world
        d = c.R_cam_world[2]
        v = centre - o
        along = float(v @ d)
        miss = float(np.linalg.norm(v - along * d))
        tilt = float(np.degrees(np.arccos(np.clip(_image_up_world(c)[1], -1.0, 1.0))))
        cams.append({"name": c.name, "image_size": list(c.image_size), "model": c.model,
                     "centre_m": [round(float(x), 4) for x in o], "height_m": round(float(o[1]), 4),
                     "up_tilt_deg": round(tilt, 2), "axis_miss_m": round(miss, 4), "distance_m": round(float(np.linalg.norm(v)), 4)})
        if along <= 0:
            warnings.append(f"camera {c.name!r} looks away from the volume the other cameras look at")
        elif miss > LOOKS_AWAY_M:
            warnings.append(f"camera {c.name!r}'s optical axis passes {miss:.2f} m from the volume the cameras look at")
        if tilt > TILTED_DEG:
            warnings.append(f"camera {c.name!r}: its image's up direction is {tilt:.0f} degrees from world up "
                            "(a camera on its side, or the wrong --up)")
    return {"volume_centre_m": [round(float(x), 4) for x in centre], "cameras": cams, "warnings": warnings}


def import_rig(path: str | os.PathLike, *, up: str | None = None, units: str | None = None) -> tuple[Rig, dict]:
    """Read a rig calibrated by another system into this project's world (Y up, metres).

    Parameters
    ----------
    path : path-like
        A Qualisys ``.qca.txt``, a caliscope ``camera_array.toml`` / ``config.toml``, an
        anipose or Pose2Sim calibration TOML, or a rig.json (taken as it is).
    up : str, optional
        The source world's up axis (see :data:`UP_AXES`); default: the format's (Z for Qualisys,
        caliscope and Pose2Sim; Y for rig.json). ``"auto"``: the axis the cameras' image-up
        directions point along on average.
    units : {"m", "cm", "mm", "auto"}, optional
        Length unit of a TOML file's translations (default ``"auto"``: millimetres when the
        cameras' median distance apart exceeds 30, else metres). Qualisys files are always
        millimetres and rig.json metres.

    Returns
    -------
    rig : Rig
        Cameras in file order; ``Rig.info["imported"]`` records the source and the conversion.
    report : dict
        ``{"source", "format", "up", "units", "skipped", ...}`` and :func:`describe_rig`'s fields.

    Raises
    ------
    FileFormatError
        Unreadable or malformed file (naming the file and field).
    InputError
        Unknown ``up`` or ``units``; cameras whose up directions disagree with ``up="auto"``.
    """
    path = Path(path)
    if up is not None and up not in UP_AXES:
        raise InputError(f"up: expected one of {', '.join(UP_AXES)}, got {up!r}")
    if units is not None and units not in (*UNITS, "auto"):
        raise InputError(f"units: expected one of {', '.join(UNITS)}, auto; got {units!r}")
    fmt = _detect_format(path)
    if fmt == "qualisys":
        rig, rep = read_qca(path)
        if units not in (None, "mm"):
            raise InputError(f"{path}: a Qualisys calibration is in millimetres; leave out --units")
        scale, unit = 1.0, "mm"  # read_qca already gives metres
    elif fmt == "markerless":
        rig = read_rig(path)
        rep = {"format": RIG_FORMAT, "world_up": "y", "skipped": []}
        scale, unit = 1.0, "m"
    else:
        rig, rep = read_rig_toml(path)
        if units in (None, "auto"):
            scale, unit = _auto_scale(rig)
        else:
            scale, unit = UNITS[units], units
    axis = rep["world_up"] if up is None else (_auto_up(rig, path) if up == "auto" else up)
    rig = reorient_rig(rig, up_rotation(axis), scale)
    imported = {"source": str(path), "format": rep["format"], "up": axis, "units": unit}
    rig = Rig(rig.cameras, {**dict(rig.info), "imported": imported})
    report = {**imported, "skipped": rep["skipped"], **describe_rig(rig)}
    return rig, report


def compare_video_sizes(rig: Rig, sizes: Mapping[str, tuple[int, int]]) -> list[dict]:
    """How each camera's video frames compare with the size it was calibrated at.

    Parameters
    ----------
    rig : Rig
    sizes : mapping camera name -> (width, height) pixels
        The videos' frame sizes (cameras missing here are reported as such).

    Returns
    -------
    list of dict
        One per rig camera: ``{"name", "calibrated": [w, h], "video": [w, h] or None,
        "match": bool, "note": str}`` (e.g. "video 8 px narrower than the calibration").
    """
    out = []
    for c in rig:
        cw, ch = c.image_size
        if c.name not in sizes:
            out.append({"name": c.name, "calibrated": [cw, ch], "video": None, "match": False, "note": "no video for this camera"})
            continue
        vw, vh = (int(s) for s in sizes[c.name])
        parts = []
        if vw != cw:
            parts.append(f"{abs(cw - vw)} px {'narrower' if vw < cw else 'wider'}")
        if vh != ch:
            parts.append(f"{abs(ch - vh)} px {'shorter' if vh < ch else 'taller'}")
        note = "same size" if not parts else f"video {vw}x{vh} is {' and '.join(parts)} than the calibration's {cw}x{ch}"
        out.append({"name": c.name, "calibrated": [cw, ch], "video": [vw, vh], "match": not parts, "note": note})
    return out
