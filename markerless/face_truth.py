"""The true face of a synthetic take: alignment landmarks and the box the detector should find.

The three alignment landmarks of a Candide-3 head (image-left eye, image-right eye, mouth centre,
projected from the mean of a few vertices each) place the 25 x 25 training crops
(:mod:`markerless.faces_training`) and, for a take made by ``markerless synth``, give the true face
box of every frame and camera (:func:`truth_face_boxes`, from ``truth/face.json`` and
``truth/rig.json``) that detection is scored against.
"""

from __future__ import annotations

import os

import numpy as np

from calibration.camera import Camera
from tracking.body.quaternion import quat_to_matrix
from tracking.face.train import box_from_landmarks

__all__ = ["MOUTH", "PUPIL_LEFT", "PUPIL_RIGHT", "face_landmarks", "track_landmarks", "truth_face_boxes"]

#: Candide vertices whose mean is the subject's left pupil / right pupil / mouth centre.
PUPIL_LEFT = (67, 68, 71, 72)
PUPIL_RIGHT = (69, 70, 73, 74)
MOUTH = (7, 8)


def face_landmarks(face_vertices_world: np.ndarray, camera: Camera) -> np.ndarray:
    """The three alignment landmarks of a rendered Candide face, in pixels.

    Parameters
    ----------
    face_vertices_world : (113, 3) float64, metres: the ``face`` mesh's vertices
    camera : Camera

    Returns
    -------
    landmarks : (3, 2) float64, pixel-centre coordinates: image-left eye, image-right eye, mouth
    """
    v = np.asarray(face_vertices_world, dtype=np.float64)
    pts = np.stack([v[list(PUPIL_LEFT)].mean(0), v[list(PUPIL_RIGHT)].mean(0), v[list(MOUTH)].mean(0)])
    px = camera.project_world(pts)
    if px[0, 0] > px[1, 0]:
        px[[0, 1]] = px[[1, 0]]
    return px


def track_landmarks(cameras, face_track) -> dict[str, np.ndarray]:
    """The three alignment landmarks of a face track's head in every frame and camera.

    Parameters
    ----------
    cameras : sequence of Camera
    face_track : FaceTrack (metric Candide pose, shape and animation units per frame)

    Returns
    -------
    landmarks : {camera: (F, 3, 2) float64 pixels}: image-left eye, image-right eye, mouth centre
        (:func:`face_landmarks`); NaN where the face is not tracked
    """
    from tracking.face.candide import candide_geometry, load_candide, metric_scale

    ft = face_track
    m = load_candide()
    s = metric_scale(m, ft.eye_corner_distance_m, ft.shape_units)
    out = {cam.name: np.full((ft.n_frames, 3, 2), np.nan) for cam in cameras}
    for f in range(ft.n_frames):
        if not np.all(np.isfinite(ft.rotation_xyzw[f])):
            continue
        R = quat_to_matrix(ft.rotation_xyzw[f])
        g = candide_geometry(m, ft.shape_units, dict(zip(ft.au_names, ft.au[f])), scale=s, R=R, t=ft.translation_m[f])
        for cam in cameras:
            out[cam.name][f] = face_landmarks(g, cam)
    return out


def truth_face_boxes(take_folder: str | os.PathLike) -> dict[str, np.ndarray]:
    """The true face box of every frame in every camera of a synthetic take with a face.

    The box the detector should find (:func:`tracking.face.train.box_from_landmarks` of the
    projected eye and mouth landmarks), from ``TAKE/truth/face.json`` and ``TAKE/truth/rig.json``.

    Parameters
    ----------
    take_folder : path of a take made by ``markerless synth`` (face-mono, face-stereo, full)

    Returns
    -------
    boxes : {camera: (F, 4) float64 (x, y, w, h) pixels}; frame ``f`` of the take (before frame
        offsets) is row ``f``; NaN rows where the face is not tracked in the truth.
    """
    from pathlib import Path

    from calibration.rig import read_rig
    from tracking.face.facefile import read_face_json

    folder = Path(take_folder)
    rig = read_rig(folder / "truth" / "rig.json")
    lm = track_landmarks(rig.cameras, read_face_json(folder / "truth" / "face.json"))
    return {name: np.stack([box_from_landmarks(l) if np.all(np.isfinite(l)) else np.full(4, np.nan) for l in v])
            for name, v in lm.items()}
