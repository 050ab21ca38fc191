"""A face track as ``face.json``: what ``markerless track face`` and ``markerless run`` both write.

:func:`write_face_output` adds to the tracker's :class:`~tracking.face.facefile.FaceTrack` what
the file says about how it was made (the warnings, where the frames came from, whether the
camera was guessed) and, when asked, every tracked frame's 113 Candide vertices projected into
each camera (``"vertices_px": {"<camera>": [[u, v], ...]}``, pixels, the model's vertex order),
then writes ``face.json`` v1 atomically (:func:`tracking.face.facefile.write_face_json`).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from calibration.rig import Rig
from tracking.face.facefile import FaceTrack, write_face_json
from tracking.face.tracker.driver import vertices_px as project_vertices

__all__ = ["face_vertices_px", "write_face_output"]

#: Decimals of the vertex pixel coordinates written (a thousandth of a pixel).
VERTEX_DECIMALS = 3


def face_vertices_px(track: FaceTrack, rig: Rig, cameras: Sequence[str] | None = None) -> dict[int, dict[str, np.ndarray]]:
    """Every tracked frame's Candide vertices projected into each camera.

    Parameters
    ----------
    track : FaceTrack
        Pose in the rig's world frame (metres).
    rig : Rig
    cameras : sequence of str, optional
        Default: the track's ``info["cameras"]``, else every camera of the rig.

    Returns
    -------
    {frame: {camera: (113, 2) float64, pixels}}, tracked frames only
    """
    names = list(cameras) if cameras is not None else list(track.info.get("cameras") or rig.names)
    return project_vertices(track, rig, names)


def write_face_output(path: str | os.PathLike, track: FaceTrack, *, rig: Rig | None = None,
                      cameras: Sequence[str] | None = None, vertices_px: bool = False,
                      vertices: Mapping[int, Mapping[str, np.ndarray]] | None = None,
                      warnings: Sequence[str] = (), info: Mapping[str, Any] | None = None) -> Path:
    """Write ``face.json`` v1 for a tracked take.

    Parameters
    ----------
    path : path-like
        The face.json to write (atomically: an existing file is replaced only once it is complete).
    track : FaceTrack
        As :func:`tracking.face.tracker.driver.track_face` returns it.
    rig : Rig, optional
        The rig it was tracked with (needed for ``vertices_px`` unless ``vertices`` is given).
    cameras : sequence of str, optional
        The cameras of ``vertices_px`` (default: those the track was made with).
    vertices_px : bool
        Add each tracked frame's ``"vertices_px"``.
    vertices : {frame: {camera: (113, 2) float64 pixels}}, optional
        Already projected vertices (:func:`face_vertices_px`), so they are not projected twice.
    warnings : sequence of str
        Added to the track's ``info["warnings"]`` (written as the file's ``"warnings"``).
    info : mapping, optional
        More top-level fields (``"source"``, ``"camera_guessed"``...).

    Returns
    -------
    Path written
    """
    extra = None
    if vertices_px:
        if vertices is None:
            if rig is None:
                raise ValueError("write_face_output: vertices_px needs the rig (or the projected vertices)")
            vertices = face_vertices_px(track, rig, cameras)
        extra = {int(f): {"vertices_px": {n: np.round(np.asarray(v, dtype=np.float64), VERTEX_DECIMALS).tolist()
                                          for n, v in per.items()}}
                 for f, per in vertices.items()}
    merged = dict(track.info)
    merged.update(info or {})
    said = list(dict.fromkeys(str(w) for w in [*merged.get("warnings", []), *warnings]))
    if said:
        merged["warnings"] = said
    return write_face_json(path, replace(track, info=merged), frame_extra=extra)
