"""Import and export of cameras to mrcal ``.cameramodel`` and OpenCV FileStorage YAML.

mrcal ``.cameramodel``
    One camera per file, in mrcal's native format (a Python-literal dict) with keys
    ``lensmodel`` (``LENSMODEL_PINHOLE`` / ``LENSMODEL_OPENCVn``), ``intrinsics`` (same order
    as ours), ``rt_cam_ref`` (= our ``rt_cam_world``; the legacy ``extrinsics`` copy too) and
    ``imagersize``. mrcal's own writer rounds to 10 significant digits, so the file is written
    here with ``repr`` floats (exact) and checked by loading it back with
    ``mrcal.cameramodel``. The camera name and a non-empty :attr:`Camera.info` go in
    comment lines (``# markerless camera: "cam0"``, ``# markerless info: {...}``, JSON), which
    mrcal ignores. Reading goes through ``mrcal.cameramodel``; the name is the one given, else
    the comment's, else the file stem.

OpenCV YAML (``cv2.FileStorage``), the layout written by :func:`write_opencv_yaml`::

    %YAML:1.0
    ---
    format: "markerless.rig"
    version: 1
    units: m
    camera_count: 2
    cameras:
       -
          name: cam0
          model: opencv8                 # our lens model name
          image_width: 1280
          image_height: 720
          camera_matrix: !!opencv-matrix  # 3x3 K
          distortion_coefficients: !!opencv-matrix   # 1xD, OpenCV order (1x4 zeros for pinhole)
          rvec: !!opencv-matrix           # 3x1 Rodrigues, world -> camera (rt_cam_world[:3])
          tvec: !!opencv-matrix           # 3x1 metres (rt_cam_world[3:])
          info: "{\\"rms_px\\": 0.2}"     # only if Camera.info is not empty: JSON text
       - ...
    info: "{...}"                         # only if Rig.info is not empty: JSON text

Doubles are written by OpenCV with 17 significant digits (exact). :func:`read_opencv_yaml`
also reads a plain single-camera OpenCV calibration file (top-level ``camera_matrix``,
``distortion_coefficients``, ``image_width``, ``image_height``, optional ``rvec``/``tvec``, as
written by OpenCV's calibration sample): one camera named after the file stem. Without a
``model`` field the model follows from the number of distortion terms (0, 4, 5, 8, 12; 14
with zero ``tauX, tauY``).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import cv2
import mrcal
import numpy as np

from capture.errors import FileFormatError, InputError
from capture.jsonfile import atomic_path
from calibration.camera import LENS_MODELS, Camera
from calibration.rig import RIG_FORMAT, RIG_VERSION, Rig

__all__ = [
    "write_cameramodel",
    "read_cameramodel",
    "write_cameramodels",
    "write_opencv_yaml",
    "read_opencv_yaml",
    "MRCAL_MODELS",
]

MRCAL_MODELS: dict[str, str] = {m: f"LENSMODEL_{m.upper()}" for m in LENS_MODELS}
"""Our lens model -> mrcal's lens model name."""
_FROM_MRCAL = {v: k for k, v in MRCAL_MODELS.items()}
_NAME_TAG = "# markerless camera: "
_INFO_TAG = "# markerless info: "


# -- mrcal ------------------------------------------------------------------------------------


def _floats(values) -> str:
    return "[ " + " ".join(f"{float(v)!r}," for v in values) + " ]"


def cameramodel_text(camera: Camera) -> str:
    """The ``.cameramodel`` text of ``camera`` (exact ``repr`` floats)."""
    lines = [_NAME_TAG + json.dumps(camera.name)]
    if camera.info:
        try:
            lines.append(_INFO_TAG + json.dumps(dict(camera.info), allow_nan=False))
        except (TypeError, ValueError) as e:
            raise InputError(f"camera {camera.name!r}: info cannot be written as JSON ({e})") from None
    lines.append("# rt_cam_ref is markerless's rt_cam_world (world -> camera)")
    lines += [
        "{",
        f"    'lensmodel':  '{MRCAL_MODELS[camera.model]}',",
        "",
        "    # intrinsics are fx,fy,cx,cy,distortion0,distortion1,....",
        f"    'intrinsics': {_floats(camera.intrinsics)},",
        "",
        f"    'rt_cam_ref': {_floats(camera.rt_cam_world)},",
        f"    'extrinsics': {_floats(camera.rt_cam_world)}, # for compatibility with mrcal < 2.5",
        "",
        f"    'imagersize': [ {int(camera.image_size[0])}, {int(camera.image_size[1])}, ],",
        "}",
    ]
    return "\n".join(lines) + "\n"


def write_cameramodel(path: str | os.PathLike, camera: Camera) -> Path:
    """Write one camera as an mrcal ``.cameramodel`` file (atomically, exact floats).

    Parameters
    ----------
    path : path-like
        Destination (conventionally ``<name>.cameramodel``).
    camera : Camera

    Returns
    -------
    Path
        The path written.
    """
    if not isinstance(camera, Camera):
        raise InputError(f"write_cameramodel: expected a Camera, got {type(camera).__name__}")
    path = Path(path)
    text = cameramodel_text(camera)
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
        try:  # the file must be one mrcal reads
            mrcal.cameramodel(str(tmp))
        except Exception as e:  # noqa: BLE001 - any mrcal failure means we wrote something wrong
            raise FileFormatError(path, f"mrcal cannot read the written model ({e})") from None
    return path


def write_cameramodels(folder: str | os.PathLike, rig: Rig) -> list[Path]:
    """Write every camera of ``rig`` to ``folder/<name>.cameramodel``; returns the paths in rig order."""
    folder = Path(folder)
    out = []
    for cam in rig:
        if "/" in cam.name or "\\" in cam.name or cam.name in (".", ".."):
            raise InputError(f"camera {cam.name!r}: name cannot be used as a file name; rename it")
        out.append(write_cameramodel(folder / f"{cam.name}.cameramodel", cam))
    return out


def _comment_json(text: str, tag: str, path: Path, what: str):
    for line in text.splitlines():
        if line.startswith(tag):
            try:
                return json.loads(line[len(tag) :])
            except json.JSONDecodeError as e:
                raise FileFormatError(path, f"malformed markerless {what} comment ({e.msg})", field=what) from None
        if line.strip() and not line.lstrip().startswith("#"):
            break  # only the leading comment block
    return None


def read_cameramodel(path: str | os.PathLike, name: str | None = None) -> Camera:
    """Read an mrcal ``.cameramodel`` file.

    Parameters
    ----------
    path : path-like
    name : str, optional
        Camera name; default the one stored by :func:`write_cameramodel`, else the file stem.

    Returns
    -------
    Camera
        ``rt_cam_world`` = the model's ``rt_cam_ref``.

    Raises
    ------
    FileFormatError
        Missing or unparseable file, or a lens model other than pinhole/OPENCV4/5/8/12
        (field ``lensmodel``).
    """
    path = Path(path)
    if not path.is_file():
        raise FileFormatError(path, "file not found")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise FileFormatError(path, f"cannot read file ({e})") from None
    try:
        m = mrcal.cameramodel(str(path))
    except Exception as e:  # noqa: BLE001 - mrcal raises plain Exception for many problems
        raise FileFormatError(path, f"not a valid mrcal .cameramodel ({e})") from None
    lensmodel, intrinsics = m.intrinsics()
    if lensmodel not in _FROM_MRCAL:
        raise FileFormatError(
            path,
            f"lens model {lensmodel} has no markerless equivalent; use one of {', '.join(_FROM_MRCAL)}",
            field="lensmodel",
        )
    if name is None:
        stored = _comment_json(text, _NAME_TAG, path, "name")
        name = stored if isinstance(stored, str) and stored else path.stem
    info = _comment_json(text, _INFO_TAG, path, "info") or {}
    if not isinstance(info, dict):
        raise FileFormatError(path, "markerless info comment is not a JSON object", field="info")
    try:
        return Camera(
            name,
            tuple(int(s) for s in m.imagersize()),
            _FROM_MRCAL[lensmodel],
            np.asarray(intrinsics, dtype=np.float64),
            np.asarray(m.rt_cam_ref(), dtype=np.float64),
            info,
        )
    except InputError as e:
        raise FileFormatError(path, str(e)) from None


# -- OpenCV FileStorage YAML ------------------------------------------------------------------


def _check_fs_string(s: str, what: str) -> None:
    # cv2.FileStorage strips a pair of matching quotes around a whole string on reading.
    if len(s) >= 2 and s[0] == s[-1] and s[0] in "\"'":
        raise InputError(f"{what} {s!r}: OpenCV FileStorage cannot store a string wrapped in quotes; rename it")


def write_opencv_yaml(path: str | os.PathLike, rig: Rig) -> Path:
    """Write ``rig`` as OpenCV FileStorage YAML (layout in the module docstring), atomically.

    Parameters
    ----------
    path : path-like
        Destination (``.yaml`` / ``.yml``; YAML is written whatever the suffix).
    rig : Rig

    Returns
    -------
    Path
        The path written.
    """
    if not isinstance(rig, Rig):
        raise InputError(f"write_opencv_yaml: expected a Rig, got {type(rig).__name__}")
    path = Path(path)
    for cam in rig:
        _check_fs_string(cam.name, "camera name")

    def info_text(info, who):
        try:
            return json.dumps(dict(info), allow_nan=False)
        except (TypeError, ValueError) as e:
            raise InputError(f"{who}: info cannot be written as JSON ({e})") from None

    with atomic_path(path) as tmp:
        fs = cv2.FileStorage(str(tmp), cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_FORMAT_YAML)
        if not fs.isOpened():
            raise FileFormatError(path, "cannot open for writing")
        try:
            fs.write("format", RIG_FORMAT)
            fs.write("version", RIG_VERSION)
            fs.write("units", "m")
            fs.write("camera_count", len(rig))
            fs.startWriteStruct("cameras", cv2.FileNode_SEQ)
            for cam in rig:
                fs.startWriteStruct("", cv2.FileNode_MAP)
                fs.write("name", cam.name)
                fs.write("model", cam.model)
                fs.write("image_width", int(cam.image_size[0]))
                fs.write("image_height", int(cam.image_size[1]))
                fs.write("camera_matrix", cam.K)
                dist = cam.dist if cam.n_dist else np.zeros(4)
                fs.write("distortion_coefficients", dist.reshape(1, -1))
                fs.write("rvec", cam.rt_cam_world[:3].reshape(3, 1).copy())
                fs.write("tvec", cam.rt_cam_world[3:].reshape(3, 1).copy())
                if cam.info:
                    fs.write("info", info_text(cam.info, f"camera {cam.name!r}"))
                fs.endWriteStruct()
            fs.endWriteStruct()
            if rig.info:
                fs.write("info", info_text(rig.info, "rig"))
        finally:
            fs.release()
    return path


def _node_number(node, path, field: str, *, integer: bool = False, optional: bool = False):
    if node.empty() or node.isNone():
        if optional:
            return None
        raise FileFormatError(path, "missing", field=field)
    if not (node.isInt() or node.isReal()):
        raise FileFormatError(path, "expected a number", field=field)
    v = node.real()
    if integer:
        if not (math.isfinite(v) and v == int(v) and v > 0):
            raise FileFormatError(path, f"expected a positive integer, got {v}", field=field)
        return int(v)
    return v


def _node_matrix(node, path, field: str, sizes: tuple[int, ...] | None, *, optional: bool = False):
    if node.empty() or node.isNone():
        if optional:
            return None
        raise FileFormatError(path, "missing", field=field)
    try:
        m = node.mat()
    except (cv2.error, SystemError):
        raise FileFormatError(path, "malformed !!opencv-matrix (truncated file?)", field=field) from None
    if m is None:
        if node.isSeq():  # a plain YAML list of numbers is accepted too
            try:
                m = np.array([node.at(i).real() for i in range(node.size())], dtype=np.float64)
            except Exception:  # noqa: BLE001
                m = None
        if m is None:
            raise FileFormatError(path, "expected an !!opencv-matrix", field=field)
    m = np.asarray(m, dtype=np.float64).reshape(-1)
    if sizes is not None and m.size not in sizes:
        raise FileFormatError(path, f"expected {' or '.join(map(str, sizes))} values, got {m.size}", field=field)
    if not np.all(np.isfinite(m)):
        raise FileFormatError(path, "contains non-finite values", field=field)
    return m


def _node_string(node, path, field: str, *, optional: bool = False):
    if node.empty() or node.isNone():
        if optional:
            return None
        raise FileFormatError(path, "missing", field=field)
    if not node.isString():
        raise FileFormatError(path, "expected a string", field=field)
    return node.string()


def _node_info(node, path, field: str) -> dict:
    s = _node_string(node, path, field, optional=True)
    if s is None:
        return {}
    try:
        info = json.loads(s)
    except json.JSONDecodeError as e:
        raise FileFormatError(path, f"expected JSON text ({e.msg})", field=field) from None
    if not isinstance(info, dict):
        raise FileFormatError(path, "expected a JSON object", field=field)
    return info


_DIST_SIZES = {0: "pinhole", 4: "opencv4", 5: "opencv5", 8: "opencv8", 12: "opencv12"}


def _camera_from_node(node, path, prefix: str, default_name: str | None, *, ours: bool) -> Camera:
    f = (lambda k: f"{prefix}.{k}") if prefix else (lambda k: k)
    name = _node_string(node.getNode("name"), path, f("name"), optional=not ours)
    if name is None:
        name = default_name or Path(path).stem
    if not name:
        raise FileFormatError(path, "empty camera name", field=f("name"))
    w = _node_number(node.getNode("image_width"), path, f("image_width"), integer=True)
    h = _node_number(node.getNode("image_height"), path, f("image_height"), integer=True)
    K = _node_matrix(node.getNode("camera_matrix"), path, f("camera_matrix"), (9,)).reshape(3, 3)
    if K[0, 1] != 0 or K[1, 0] != 0 or np.any(K[2] != (0.0, 0.0, 1.0)):
        raise FileFormatError(
            path, f"expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (no skew), got {K.tolist()}", field=f("camera_matrix")
        )
    dist = _node_matrix(node.getNode("distortion_coefficients"), path, f("distortion_coefficients"), None, optional=not ours)
    if dist is None:
        dist = np.zeros(0)
    model = _node_string(node.getNode("model"), path, f("model"), optional=not ours)
    if model is None:
        if dist.size == 14 and np.all(dist[12:] == 0):
            dist = dist[:12]
        if dist.size not in _DIST_SIZES:
            raise FileFormatError(
                path, f"{dist.size} distortion terms match no lens model (use 0, 4, 5, 8 or 12)", field=f("distortion_coefficients")
            )
        model = _DIST_SIZES[dist.size]
    if model not in LENS_MODELS:
        raise FileFormatError(path, f"unknown lens model {model!r}; use one of {', '.join(LENS_MODELS)}", field=f("model"))
    D = LENS_MODELS[model]
    if dist.size < D or np.any(dist[D:] != 0):
        raise FileFormatError(
            path, f"model {model!r} needs {D} distortion terms, got {dist.size} ({dist.tolist()})", field=f("distortion_coefficients")
        )
    rvec = _node_matrix(node.getNode("rvec"), path, f("rvec"), (3,), optional=not ours)
    tvec = _node_matrix(node.getNode("tvec"), path, f("tvec"), (3,), optional=not ours)
    rt = np.concatenate([np.zeros(3) if rvec is None else rvec, np.zeros(3) if tvec is None else tvec])
    info = _node_info(node.getNode("info"), path, f("info"))
    intr = np.concatenate([[K[0, 0], K[1, 1], K[0, 2], K[1, 2]], dist[:D]])
    try:
        return Camera(name, (w, h), model, intr, rt, info)
    except InputError as e:
        raise FileFormatError(path, str(e), field=prefix or None) from None


def read_opencv_yaml(path: str | os.PathLike) -> Rig:
    """Read cameras from OpenCV FileStorage YAML.

    Parameters
    ----------
    path : path-like
        A file in the layout of :func:`write_opencv_yaml`, or a single-camera OpenCV
        calibration file (top-level ``camera_matrix`` etc.).

    Returns
    -------
    Rig
        Cameras in file order.

    Raises
    ------
    FileFormatError
        Missing or unparseable file, missing or malformed field (named, e.g.
        ``cameras[2].camera_matrix``), duplicate names, fewer cameras than ``camera_count``.
    """
    path = Path(path)
    if not path.is_file():
        raise FileFormatError(path, "file not found")
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as e:  # the binding sometimes wraps cv2.error in SystemError
        err = e.__cause__ or e.__context__ or e
        msg = str(err).strip().splitlines()[-1] if str(err).strip() else "parse error"
        raise FileFormatError(path, f"not a readable OpenCV FileStorage file (truncated or corrupt?): {msg}") from None
    if not fs.isOpened():
        raise FileFormatError(path, "cannot open as OpenCV FileStorage")
    try:
        return _rig_from_fs(fs, path)
    except (cv2.error, SystemError) as e:
        err = e.__cause__ or e.__context__ or e
        raise FileFormatError(path, f"malformed OpenCV FileStorage content: {str(err).strip()[:200]}") from None
    finally:
        fs.release()


def _rig_from_fs(fs, path: Path) -> Rig:
    cams_node = fs.getNode("cameras")
    if cams_node.empty() or cams_node.isNone():
        if fs.getNode("camera_matrix").empty():
            raise FileFormatError(path, "neither 'cameras' nor a top-level 'camera_matrix' found", field="cameras")
        return Rig((_camera_from_node(fs.root(), path, "", path.stem, ours=False),))
    fmt = _node_string(fs.getNode("format"), path, "format", optional=True)
    if fmt is not None and fmt != RIG_FORMAT:
        raise FileFormatError(path, f"expected '{RIG_FORMAT}', found {fmt!r}", field="format")
    ver = _node_number(fs.getNode("version"), path, "version", optional=True)
    if fmt is not None and ver != RIG_VERSION:
        raise FileFormatError(path, f"unsupported version {ver!r}; this markerless reads version {RIG_VERSION}", field="version")
    units = _node_string(fs.getNode("units"), path, "units", optional=True)
    if units is not None and units != "m":
        raise FileFormatError(path, f"unsupported units {units!r}; expected 'm'", field="units")
    if not cams_node.isSeq():
        raise FileFormatError(path, "expected a sequence of cameras", field="cameras")
    n = cams_node.size()
    count = _node_number(fs.getNode("camera_count"), path, "camera_count", optional=True)
    if count is not None and count != n:
        raise FileFormatError(path, f"file lists {n} cameras but camera_count is {count} (truncated?)", field="cameras")
    if n == 0:
        raise FileFormatError(path, "no cameras", field="cameras")
    ours = fmt is not None
    cams: list[Camera] = []
    seen: dict[str, int] = {}
    for i in range(n):
        node = cams_node.at(i)
        if not node.isMap():
            raise FileFormatError(path, "expected a map", field=f"cameras[{i}]")
        cam = _camera_from_node(node, path, f"cameras[{i}]", f"cam{i}", ours=ours)
        if cam.name in seen:
            raise FileFormatError(
                path, f"duplicate camera name {cam.name!r} (also cameras[{seen[cam.name]}])", field=f"cameras[{i}].name"
            )
        seen[cam.name] = i
        cams.append(cam)
    info: dict[str, Any] = _node_info(fs.getNode("info"), path, "info")
    return Rig(tuple(cams), info)
