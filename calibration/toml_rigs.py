"""Camera rigs in the TOML files of caliscope, anipose (aniposelib) and Pose2Sim.

All three store one table per camera with the same fields (OpenCV conventions)::

    [cam_0]                         # anipose: cam_0, cam_1, ...; Pose2Sim: the camera's name
    name = "cam_0"                  # anipose / Pose2Sim (caliscope: cam_id = 0 instead)
    size = [1280, 720]              # width, height (pixels; Pose2Sim writes floats)
    matrix = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]
    distortions = [k1, k2, p1, p2, k3]   # OpenCV distCoeffs order, any of its lengths
    rotation = [rx, ry, rz]         # Rodrigues vector, world -> camera (caliscope: also a 3x3 matrix)
    translation = [tx, ty, tz]      # world -> camera, in the file's units
    fisheye = false

    [metadata]                      # anipose / Pose2Sim; ignored

caliscope's ``camera_array.toml`` nests the tables under ``[cameras.<id>]`` (with ``cam_id``,
``error``, ``ignore`` and workspace fields); its older ``config.toml`` has them at the top level
as ``[cam_<id>]``. Both are read; cameras marked ``ignore = true`` or with no pose are left out
(and named in the report). Tables without ``matrix`` (``metadata``, ``charuco``,
``capture_volume``, ...) are skipped. ``x_cam = R x_world + t`` in every one of them
(aniposelib's ``Camera.get_extrinsics_mat``, caliscope's projection matrix ``K [R | t]``,
Pose2Sim's ``computeP``).

World frames: Pose2Sim's is Z up (its Qualisys conversion and its scene calibration), caliscope's
is Z up once its origin is set (``coordinate_frame.py``: "a canonical Z-up world"); anipose's is
whatever its calibration left (camera 0, or the board it was aligned to). Units: Pose2Sim and
caliscope write metres; anipose writes the unit of its board's square length (often mm).
:mod:`calibration.importers` settles both.

A fisheye camera is refused: no lens model here is OpenCV's fisheye model.

:func:`write_rig_toml` writes the layout both aniposelib's ``CameraGroup.load`` and Pose2Sim read
(one ``[<name>]`` table per camera in rig order, then ``[metadata]``). aniposelib orders the
cameras by the table names (sorted), so match them by ``name``, not by position.
"""

from __future__ import annotations

import json
import math
import os
import re
import tomllib
from pathlib import Path

import numpy as np

from calibration.camera import LENS_MODELS, Camera
from calibration.rig import Rig
from calibration.rotation import matrix_to_rodrigues, rodrigues_to_matrix
from capture.errors import FileFormatError, InputError
from capture.jsonfile import atomic_path

__all__ = ["read_rig_toml", "write_rig_toml", "model_for_distortion"]

_NON_CAMERA = {"metadata", "capture_volume", "charuco", "checkerboard"}
_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def model_for_distortion(n: int) -> str:
    """The smallest lens model with at least ``n`` OpenCV distortion terms (missing ones are 0).

    Parameters
    ----------
    n : int
        Number of distortion coefficients (0-14).
    """
    for model, d in sorted(LENS_MODELS.items(), key=lambda kv: kv[1]):
        if d >= n:
            return model
    raise InputError(f"{n} distortion coefficients: at most 12 are supported (k1..k6, p1, p2, s1..s4)")


def _matrix(val, shape, path, field):
    try:
        a = np.asarray(val, dtype=np.float64)
    except (TypeError, ValueError):
        raise FileFormatError(path, f"expected numbers of shape {shape}, got {str(val)[:60]}", field=field) from None
    if a.shape != shape:
        raise FileFormatError(path, f"expected shape {shape}, got {a.shape}", field=field)
    if not np.all(np.isfinite(a)):
        raise FileFormatError(path, "non-finite value", field=field)
    return a


def _camera(key: str, doc: dict, path, prefix: str) -> Camera | str:
    """One camera from its table, or the reason it is left out (a string)."""
    if doc.get("ignore", False) is True:
        return "marked ignore"
    if doc.get("rotation") is None or doc.get("translation") is None:
        return "no pose (not calibrated)"
    if doc.get("fisheye", False) is True:
        raise FileFormatError(path, "fisheye cameras are not supported (no lens model here is OpenCV's fisheye model)",
                              field=f"{prefix}.fisheye")
    if "name" in doc:
        name = str(doc["name"])
    elif "cam_id" in doc:
        name = f"cam_{doc['cam_id']}"
    else:
        name = key
    for req in ("size", "matrix"):
        if req not in doc:
            raise FileFormatError(path, "missing", field=f"{prefix}.{req}")
    size = _matrix(doc["size"], (2,), path, f"{prefix}.size")
    if np.any(size <= 0) or np.any(size != np.round(size)):
        raise FileFormatError(path, f"expected [width, height] positive integers, got {doc['size']}", field=f"{prefix}.size")
    K = _matrix(doc["matrix"], (3, 3), path, f"{prefix}.matrix")
    if abs(K[0, 1]) > 1e-9 * abs(K[0, 0]):
        raise FileFormatError(path, f"skew {K[0, 1]} is not supported (no lens model here has skew)", field=f"{prefix}.matrix")
    dist = np.asarray(doc.get("distortions", []), dtype=np.float64).ravel()
    if not np.all(np.isfinite(dist)):
        raise FileFormatError(path, "non-finite value", field=f"{prefix}.distortions")
    if dist.size == 14:  # OpenCV's tilted-sensor terms: only when they are zero
        if np.any(dist[12:] != 0):
            raise FileFormatError(path, "tilted-sensor terms tauX, tauY are not supported", field=f"{prefix}.distortions")
        dist = dist[:12]
    try:
        model = model_for_distortion(dist.size)
    except InputError as e:
        raise FileFormatError(path, str(e), field=f"{prefix}.distortions") from None
    dist = np.concatenate([dist, np.zeros(LENS_MODELS[model] - dist.size)])
    rot = np.asarray(doc["rotation"], dtype=np.float64)
    if rot.shape == (3, 3):
        if not np.allclose(rot @ rot.T, np.eye(3), atol=1e-5) or np.linalg.det(rot) < 0:
            raise FileFormatError(path, "the 3x3 rotation is not a rotation matrix", field=f"{prefix}.rotation")
        r = matrix_to_rodrigues(rot)
    else:
        r = _matrix(doc["rotation"], (3,), path, f"{prefix}.rotation")
    t = _matrix(doc["translation"], (3,), path, f"{prefix}.translation")
    info = {}
    for k in ("error", "grid_count"):
        v = doc.get(k)
        if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
            info["rms_px" if k == "error" else "views"] = v
    intr = [K[0, 0], K[1, 1], K[0, 2], K[1, 2], *dist]
    try:
        return Camera(name, (int(size[0]), int(size[1])), model, intr, np.concatenate([r, t]), info)
    except InputError as e:
        raise FileFormatError(path, str(e), field=prefix) from None


def read_rig_toml(path: str | os.PathLike) -> tuple[Rig, dict]:
    """Read a caliscope, anipose or Pose2Sim camera TOML.

    Parameters
    ----------
    path : path-like

    Returns
    -------
    rig : Rig
        Cameras in file order, poses in the file's world frame and units (unchanged).
    report : dict
        ``{"format": "caliscope" | "anipose/pose2sim", "world_up": "z" or None (unknown),
        "skipped": [{"name", "reason"}]}``.

    Raises
    ------
    FileFormatError
        Not TOML, no camera table, a malformed field (named ``cameras.0.matrix`` / ``cam_1.size``),
        fisheye lenses, duplicate names.
    """
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FileFormatError(path, "no such file") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise FileFormatError(path, f"not a TOML file: {e}") from None
    if isinstance(doc.get("cameras"), dict):
        tables, prefix, fmt = doc["cameras"], "cameras.", "caliscope"
    else:
        tables, prefix = doc, ""
        fmt = "caliscope" if any(isinstance(v, dict) and "cam_id" in v for v in doc.values()) else "anipose/pose2sim"
    cameras, skipped, seen = [], [], {}
    for key, table in tables.items():
        if key in _NON_CAMERA or not isinstance(table, dict) or "matrix" not in table:
            continue
        cam = _camera(str(key), table, path, f"{prefix}{key}")
        if isinstance(cam, str):
            skipped.append({"name": str(table.get("name", key)), "reason": cam})
            continue
        if cam.name in seen:
            raise FileFormatError(path, f"two cameras are named {cam.name!r} ({seen[cam.name]} and {prefix}{key})",
                                  field=f"{prefix}{key}.name")
        seen[cam.name] = f"{prefix}{key}"
        cameras.append(cam)
    if not cameras:
        raise FileFormatError(path, "no calibrated camera table (with matrix, rotation, translation)"
                              + (f"; left out: {skipped}" if skipped else ""))
    # caliscope and Pose2Sim document a Z-up world; anipose's is arbitrary but Pose2Sim writes the
    # same layout, so "anipose/pose2sim" files are also taken as Z up unless told otherwise
    return Rig(tuple(cameras)), {"format": fmt, "world_up": "z", "skipped": skipped}


def _key(name: str) -> str:
    return name if _BARE_KEY.match(name) else json.dumps(name)


def _num(v: float) -> str:
    v = float(v)
    if not math.isfinite(v):
        raise InputError(f"cannot write the non-finite value {v} to TOML")
    return repr(v)


def _vec(values) -> str:
    return "[ " + ", ".join(_num(v) for v in values) + " ]"


def write_rig_toml(path: str | os.PathLike, rig: Rig, *, R_out_world=None, scale: float = 1.0) -> Path:
    """Write ``rig`` as the camera TOML of anipose / Pose2Sim (atomically, exact floats).

    Parameters
    ----------
    path : path-like
    rig : Rig
    R_out_world : (3, 3) float64, optional
        Rotation taking this project's world coordinates to the file's (for a Z-up file,
        :data:`calibration.importers.R_YUP_FROM_ZUP`'s transpose); identity by default.
    scale : float
        File units per metre (1000 for millimetres).

    Returns
    -------
    Path
    """
    if not isinstance(rig, Rig):
        raise InputError(f"write_rig_toml: expected a Rig, got {type(rig).__name__}")
    A = np.eye(3) if R_out_world is None else np.asarray(R_out_world, dtype=np.float64)
    lines = []
    for cam in rig:
        R = rodrigues_to_matrix(cam.rt_cam_world[:3]) @ A.T
        t = cam.rt_cam_world[3:] * scale
        fx, fy, cx, cy = cam.intrinsics[:4]
        dist = cam.dist if cam.dist.size else np.zeros(4)
        lines += [
            f"[{_key(cam.name)}]",
            f"name = {json.dumps(cam.name)}",
            f"size = [ {cam.image_size[0]}, {cam.image_size[1]} ]",
            f"matrix = [ [ {_num(fx)}, 0.0, {_num(cx)} ], [ 0.0, {_num(fy)}, {_num(cy)} ], [ 0.0, 0.0, 1.0 ] ]",
            f"distortions = {_vec(dist)}",
            f"rotation = {_vec(matrix_to_rodrigues(R))}",
            f"translation = {_vec(t)}",
            "fisheye = false",
            "",
        ]
    lines += ["[metadata]", "adjusted = false", "error = 0.0", ""]
    with atomic_path(path) as tmp:
        Path(tmp).write_text("\n".join(lines), encoding="utf-8")
    return Path(path)
