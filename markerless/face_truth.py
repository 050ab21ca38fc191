"""The true face of a synthetic take: alignment landmarks and the box the detector should find.

The three alignment landmarks of a Candide-3 head (image-left eye, image-right eye, mouth centre,
projected from the mean of a few vertices each) place the 25 x 25 training crops
(:mod:`markerless.faces_training`) and, for a take made by ``markerless synth``, give the true face
box of every frame and camera (:func:`truth_face_boxes`, from ``truth/face.json`` and
``truth/rig.json``) that detection is scored against; :func:`take_face_frames` renders frames of
such takes with their heads' landmarks, as the detector's training data.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np

from calibration.camera import Camera
from capture.errors import InputError
from tracking.body.quaternion import quat_to_matrix
from tracking.face.detection.crops import box_from_landmarks

__all__ = ["MOUTH", "PUPIL_LEFT", "PUPIL_RIGHT", "face_landmarks", "take_face_frames", "track_landmarks", "truth_face_boxes"]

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

    The box the detector should find (:func:`tracking.face.detection.crops.box_from_landmarks` of the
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


def _take_frames(job: tuple) -> list:
    """One take's frames for :func:`take_face_frames` (module level: pool workers run it)."""
    from markerless.synthetic.presets import SynthOptions, render_plan_frame, scene_plan

    k, take_seed, frames_per_take, seconds = job
    preset = ("face-mono", "face-stereo")[k % 2]
    plan = scene_plan(SynthOptions(preset, seed=take_seed, seconds=float(seconds)))
    lm = track_landmarks(plan.rig.cameras, plan.face_track)
    rng = np.random.default_rng([take_seed, 0xFACE])
    out = []
    for f in sorted(rng.choice(plan.n_frames, min(int(frames_per_take), plan.n_frames), replace=False)):
        for cam, img in zip(plan.rig.cameras, render_plan_frame(plan, int(f), take_seed)):
            if np.all(np.isfinite(lm[cam.name][f])):
                out.append((img, lm[cam.name][f]))
    return out


def take_face_frames(take_seeds: Sequence[int], frames_per_take: int = 3, *, seconds: float = 3.0,
                     workers: int | None = None) -> list:
    """Frames of synthetic face takes as ``markerless synth`` renders them, with their heads' landmarks.

    Take ``k`` is a face-mono take for even ``k`` and a face-stereo one for odd ``k``, with seed
    ``take_seeds[k]`` (its head, room, motion and light), and shows ``frames_per_take`` frames
    drawn at random from its ``seconds`` (every camera of each). The frames are the take's renders
    with its sensor noise, before video encoding. Training uses seeds from
    :data:`markerless.faces_training.TAKE_TRAIN_SEED_BASE` up.

    Parameters
    ----------
    take_seeds : sequence of int
    frames_per_take : int, >= 1
    seconds : float, the takes' length
    workers : int, optional
        Processes rendering takes in parallel (default: up to 4, one per CPU; 1 renders here).
        The result does not depend on it.

    Returns
    -------
    list of (image (H, W, 3) uint8 BGR, landmarks (3, 2) float64 pixels) pairs, take by take
    """
    import multiprocessing as mp

    if frames_per_take < 1:
        raise InputError(f"take_face_frames: need frames_per_take >= 1, got {frames_per_take}")
    jobs = [(k, int(s), int(frames_per_take), float(seconds)) for k, s in enumerate(take_seeds)]
    workers = min(4, os.cpu_count() or 1) if workers is None else max(1, int(workers))
    if workers == 1 or len(jobs) < 2:
        parts = [_take_frames(j) for j in jobs]
    else:
        # spawn, not fork: the caller may run threads (BLAS, torch)
        with mp.get_context("spawn").Pool(workers) as pool:
            parts = pool.map(_take_frames, jobs, chunksize=1)
    return [item for part in parts for item in part]
