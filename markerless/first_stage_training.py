"""Training data and training of the eigenface model's first-stage cascade (application side).

:mod:`tracking.face.detection.first_stage` distils a cascade from an eigenface model on frames whose faces
are known; this module renders those frames and crops (:mod:`markerless.faces_training`,
:mod:`markerless.face_truth`, training seeds only) and writes the cascade beside the model:
what ``markerless train-eigenfaces`` runs after the model (``--first-stage-only`` alone).
"""

from __future__ import annotations

import os

import numpy as np

from markerless.face_truth import take_face_frames
from markerless.faces_training import TAKE_TRAIN_SEED_BASE, render_training_crops, training_frames
from tracking.face.detection.crops import box_from_landmarks

__all__ = ["first_stage_training_data", "train_first_stage"]


def first_stage_training_data(*, n_scenes: int = 160, n_backgrounds: int = 16, n_rooms: int = 24, n_takes: int = 200,
                              n_candide: int = 600, seed: int = 0) -> tuple[list, list]:
    """The frames and crops the first-stage cascade learns from (:func:`train_first_stage`).

    The weight-learning frames of :func:`training_frames` (``"mining"``: face-free 640 x 480
    backgrounds and rooms, 320 x 240 scenes with a head), frames of ``n_takes`` synthetic face
    takes (two each, every camera, the training seeds of :data:`TAKE_TRAIN_SEED_BASE`), and two
    groups of crops: ``lfw_subset`` faces 0-69 with their mirror images and ten copies of each
    misaligned (1.5 px, 10 %) and rolled by up to 14 degrees (:func:`tracking.face.detection.train.jitter_crops`),
    the only real faces; and ``n_candide`` rendered Candide crops with one such copy each. No
    evaluation image or test seed is among them.

    Returns
    -------
    frames : list of images and (image, face_boxes (F, 4)) pairs
    crops : list of (N_i, 25, 25) float64 grey crop groups (real, rendered)
    """
    from tracking.face.detection.training_data import jitter_crops, lfw_training_faces

    frames = training_frames("mining", seed, n_backgrounds=n_backgrounds, n_scenes=n_scenes, n_rooms=n_rooms)
    base = TAKE_TRAIN_SEED_BASE + 2000 * int(seed)
    frames += [(img, box_from_landmarks(lm)[None]) for img, lm in take_face_frames(range(base, base + n_takes), 2)]
    lfw = lfw_training_faces()
    lfw = np.concatenate([lfw, lfw[:, :, ::-1]])
    groups = [np.concatenate([lfw, jitter_crops(lfw, 10, 1 + int(seed), shift_px=1.5, scale=0.1, rotation_deg=14.0)])]
    if n_candide:
        cand = render_training_crops(int(n_candide), 7 + int(seed))
        groups.append(np.concatenate([cand, jitter_crops(cand, 1, 2 + int(seed), rotation_deg=14.0)]))
    return frames, groups


def train_first_stage(output_path: str | os.PathLike | None = None, model=None, *, seed: int = 0,
                      progress=None, **data_kwargs) -> dict:
    """Train the first-stage cascade of an eigenface model (the shipped one by default) and write it.

    Parameters
    ----------
    output_path : path, optional
        Default: the shipped ``tracking/face/detection/data/eigenfaces_default_first_stage.xml``.
    model : EigenfaceModel, optional
        Default :func:`tracking.face.detection.modelfile.load_default`.
    seed : int
    progress : function (str) -> None, optional
    **data_kwargs
        Passed to :func:`first_stage_training_data`.

    Returns
    -------
    summary : dict: ``path`` and the training notes (:func:`tracking.face.detection.first_stage.fit_first_stage`)
    """
    from tracking.face.detection.cascadefile import DEFAULT_FIRST_STAGE_PATH, save_cascade
    from tracking.face.detection.first_stage import fit_first_stage
    from tracking.face.detection.modelfile import load_default

    model = load_default() if model is None else model
    if progress is not None:
        progress("rendering the training frames and crops ...")
    frames, crops = first_stage_training_data(seed=seed, **data_kwargs)
    cascade, notes = fit_first_stage(model, frames, crops=crops, seed=seed, progress=progress)
    path = save_cascade(cascade, DEFAULT_FIRST_STAGE_PATH if output_path is None else output_path)
    return {"path": str(path), **notes}
