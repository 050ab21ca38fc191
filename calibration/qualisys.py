"""Qualisys Track Manager calibrations (``.qca.txt``, XML) read into a :class:`Rig`.

The layout, one ``<camera>`` per element of ``<calibration><cameras>``::

    <camera active="1" avg-residual="0.40" model="none" serial="cam01" ...>
      <fov_video left="0" top="0" right="1087" bottom="1919"/>
      <transform x=".." y=".." z=".." r11=".." ... r33=".."/>
      <intrinsic focalLengthU=".." focalLengthV=".." centerPointU=".." centerPointV=".."
                 radialDistortion1=".." radialDistortion2=".." radialDistortion3=".."
                 tangentalDistortion1=".." tangentalDistortion2=".." skew=".."/>
    </camera>

How it reads (the reading Pose2Sim's converter uses, ``Pose2Sim/calibration.py``):

- image size: ``fov_video`` (right - left + 1) x (bottom - top + 1) pixels;
- focal lengths and principal point are stored in 1/64 pixel of the full sensor:
  ``fx, fy = focalLengthU / 64, focalLengthV / 64``, ``cx, cy = centerPointU / 64 - left,
  centerPointV / 64 - top`` (the video window's corner moved to the origin);
- distortion ``k1, k2, k3, p1, p2`` = radialDistortion1..3, tangentalDistortion1..2, on normalised
  coordinates as OpenCV's. They are dimensionless, so the 1/64 pixel scale does not apply to them
  (Pose2Sim divides them by 64 too; on the Pose2Sim demo recording body landmarks triangulated
  with either reading reproject a median 17.2 and 17.3 px from their detections: the
  distortion there is too small to tell them apart);
- ``transform``: ``x, y, z`` is the camera centre in the world (millimetres); the matrix
  ``M = [[r11, r12, r13], ...]`` read row by row has the axes of a camera that looks down its -Z
  with +Y up as its rows, in world coordinates, so the world-to-camera rotation of the OpenCV
  camera (down +Z, +Y down) is ``R_cam_world = diag(1, -1, -1) @ M`` and its translation
  ``-R_cam_world @ centre``. Checked on the Pose2Sim demo recording: every optical axis then
  passes within 1 m of the treadmill at 0.2-0.8 m height and each image's up direction points
  within 30 degrees of world up.
- The world is Qualisys's lab frame: Z up, millimetres. :func:`read_qca` returns it as it is
  (units metres); :mod:`calibration.importers` turns it to this project's Y-up world.

Only cameras that record video are kept (``model`` contains "video", or is "none" as in files
exported for video-only rigs, as Pose2Sim does); marker-only cameras are listed in the report.
``skew`` other than 0 is refused (no lens model here has it).
"""

from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from calibration.camera import Camera
from calibration.rig import Rig
from calibration.rotation import matrix_to_rodrigues
from capture.errors import FileFormatError

__all__ = ["read_qca", "QCA_SUBPIXEL"]

QCA_SUBPIXEL = 64.0
"""Qualisys stores focal lengths and principal points in 1/64 pixel."""

_FLIP = np.diag([1.0, -1.0, -1.0])  # Qualisys camera (down -Z, +Y up) -> OpenCV camera (down +Z, +Y down)


def _attr(elem, name: str, path, where: str) -> float:
    v = elem.get(name)
    if v is None:
        raise FileFormatError(path, f"missing attribute {name!r}", field=where)
    try:
        x = float(v)
    except ValueError:
        raise FileFormatError(path, f"attribute {name!r} is not a number: {v!r}", field=where) from None
    if not math.isfinite(x):
        raise FileFormatError(path, f"attribute {name!r} is not finite: {v!r}", field=where)
    return x


def _child(elem, tag: str, path, where: str):
    c = elem.find(tag)
    if c is None:
        raise FileFormatError(path, f"missing <{tag}> element", field=where)
    return c


def _is_video(model: str) -> bool:
    m = model.lower()
    return "video" in m or m == "none"


def read_qca(path: str | os.PathLike) -> tuple[Rig, dict]:
    """Read a Qualisys ``.qca.txt`` calibration.

    Parameters
    ----------
    path : path-like

    Returns
    -------
    rig : Rig
        The video cameras in file order, named by their ``serial``, lens model ``opencv5``
        (k1, k2, p1, p2, k3), ``rt_cam_world`` in Qualisys's world frame (Z up) with metres.
        ``Camera.info`` carries ``qualisys_model`` and ``avg_residual_mm`` (Qualisys's own 3D
        residual of the calibration).
    report : dict
        ``{"format": "qualisys", "world_up": "z", "source_units": "mm", "skipped": [...]}``:
        ``skipped`` names the marker-only and inactive cameras left out, with the reason.

    Raises
    ------
    FileFormatError
        Not XML, no ``<cameras>``, a missing or non-numeric attribute (the message names the
        camera and the element), a non-zero skew, no video camera.
    """
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except FileNotFoundError:
        raise FileFormatError(path, "no such file") from None
    except (ET.ParseError, UnicodeDecodeError) as e:
        raise FileFormatError(path, f"not a Qualisys calibration (XML): {e}") from None
    cams_elem = root.find("cameras")
    if root.tag != "calibration" or cams_elem is None:
        raise FileFormatError(path, f"not a Qualisys calibration: expected <calibration><cameras>, found <{root.tag}>")
    cameras, skipped = [], []
    for i, ce in enumerate(cams_elem.findall("camera")):
        name = ce.get("serial") or f"camera{i + 1}"
        where = f"cameras/camera[{i}] (serial {name!r})"
        model = ce.get("model", "none")
        if ce.get("active", "1") != "1":
            skipped.append({"name": name, "reason": "inactive"})
            continue
        if not _is_video(model):
            skipped.append({"name": name, "reason": f"marker camera (model {model!r}), no video"})
            continue
        fov = _child(ce, "fov_video", path, where)
        left, top = _attr(fov, "left", path, where + "/fov_video"), _attr(fov, "top", path, where + "/fov_video")
        w = int(round(_attr(fov, "right", path, where + "/fov_video") - left + 1))
        h = int(round(_attr(fov, "bottom", path, where + "/fov_video") - top + 1))
        if w <= 0 or h <= 0:
            raise FileFormatError(path, f"empty video window {w} x {h}", field=where + "/fov_video")
        ie = _child(ce, "intrinsic", path, where)
        iw = where + "/intrinsic"
        if abs(float(ie.get("skew", "0") or 0)) > 0:
            raise FileFormatError(path, f"skew {ie.get('skew')} is not supported (no lens model here has skew)", field=iw)
        fx = _attr(ie, "focalLengthU", path, iw) / QCA_SUBPIXEL
        fy = _attr(ie, "focalLengthV", path, iw) / QCA_SUBPIXEL
        cx = _attr(ie, "centerPointU", path, iw) / QCA_SUBPIXEL - left
        cy = _attr(ie, "centerPointV", path, iw) / QCA_SUBPIXEL - top
        k1, k2 = _attr(ie, "radialDistortion1", path, iw), _attr(ie, "radialDistortion2", path, iw)
        k3 = float(ie.get("radialDistortion3", "0") or 0)
        p1, p2 = _attr(ie, "tangentalDistortion1", path, iw), _attr(ie, "tangentalDistortion2", path, iw)
        te = _child(ce, "transform", path, where)
        tw = where + "/transform"
        centre_m = np.array([_attr(te, k, path, tw) for k in "xyz"]) / 1000.0
        M = np.array([[_attr(te, f"r{r}{c}", path, tw) for c in (1, 2, 3)] for r in (1, 2, 3)])
        if not np.allclose(M @ M.T, np.eye(3), atol=1e-4) or np.linalg.det(M) < 0:
            raise FileFormatError(path, "r11..r33 is not a rotation matrix", field=tw)
        R = _FLIP @ M
        t = -R @ centre_m
        rt = np.concatenate([matrix_to_rodrigues(R), t])
        info = {"qualisys_model": model}
        res = ce.get("avg-residual")
        if res is not None:
            try:
                info["avg_residual_mm"] = float(res)
            except ValueError:
                pass
        cameras.append(Camera(name, (w, h), "opencv5", [fx, fy, cx, cy, k1, k2, p1, p2, k3], rt, info))
    if not cameras:
        raise FileFormatError(path, "no video camera in the calibration" + (f" (left out: {skipped})" if skipped else ""))
    return Rig(tuple(cameras)), {"format": "qualisys", "world_up": "z", "source_units": "mm", "skipped": skipped}
