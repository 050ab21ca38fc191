"""The data eigenface models are trained and judged on, and the windows training reads.

- scikit-image's ``data.lfw_subset()``: faces 0-69 are training faces (:func:`lfw_training_faces`);
  faces 70-99 and its 100 non-faces are the *evaluation split* (:func:`lfw_evaluation_split`), never
  used to fit a model or set a threshold;
- face-free scikit-image sample images (:func:`negative_images`) for mining and calibration;
- misaligned copies of aligned crops (:func:`jitter_crops`), the residual misalignment of a
  detection window;
- scenes: an image, or an image with its known face boxes (:func:`as_scene`), and the features of
  all the windows of a pyramid level that are not on a known face (:func:`window_features`).
"""

from __future__ import annotations

import functools

import cv2
import numpy as np

from capture.errors import InputError, ShapeError
from tracking.face.detection.crops import PATCH_SHAPE, mirror_crops
from tracking.face.detection.detect import DEFAULT_ANGLES
from tracking.face.detection.eigenfaces import EigenfaceModel
from tracking.face.detection.pixels import as_crops, as_grey
from tracking.face.detection.windows import window_stats

__all__ = [
    "LFW_TRAIN",
    "LFW_EVAL_FACES",
    "LFW_EVAL_NONFACES",
    "NEGATIVE_IMAGE_NAMES",
    "DETECT_SETTINGS",
    "lfw_training_faces",
    "lfw_evaluation_split",
    "negative_images",
    "training_faces",
    "jitter_crops",
    "as_scene",
    "window_features",
]

LFW_TRAIN = range(0, 70)
LFW_EVAL_FACES = range(70, 100)
LFW_EVAL_NONFACES = range(100, 200)

#: scikit-image sample images (shipped in its wheel) that show no human face.
NEGATIVE_IMAGE_NAMES = (
    "brick", "grass", "gravel", "coffee", "coins", "rocket", "motorcycle_left", "hubble_deep_field",
    "page", "text", "moon", "horse", "retina", "cell", "clock", "ihc", "logo", "microaneurysms",
    "chelsea", "color", "chessboard_GRAY", "motorcycle_right",
)

#: Pyramid settings the default model's threshold is calibrated for (and detection defaults to).
DETECT_SETTINGS = {"min_size": 40.0, "scale_step": 1.15, "angles": DEFAULT_ANGLES}


@functools.lru_cache(maxsize=1)
def _lfw() -> np.ndarray:
    from skimage import data

    a = np.asarray(data.lfw_subset(), dtype=np.float64)
    if a.shape != (200, 25, 25):
        raise ShapeError(f"skimage.data.lfw_subset(): expected (200, 25, 25), got {a.shape}")
    if a.max() > 1.5:  # older scikit-image returned uint8
        a = a / 255.0
    a.setflags(write=False)
    return a


def lfw_training_faces() -> np.ndarray:
    """``lfw_subset`` faces 0-69, the only LFW images any model is fitted on.

    Returns
    -------
    faces : (70, 25, 25) float64 grey values in [0, 1]
    """
    return _lfw()[LFW_TRAIN.start : LFW_TRAIN.stop].copy()


def lfw_evaluation_split() -> tuple[np.ndarray, np.ndarray]:
    """The held-out evaluation split of ``lfw_subset``: faces 70-99 and the 100 non-faces.

    Returns
    -------
    faces : (30, 25, 25) float64
    nonfaces : (100, 25, 25) float64
    """
    a = _lfw()
    return a[70:100].copy(), a[100:200].copy()


@functools.lru_cache(maxsize=1)
def _negative_images() -> tuple[np.ndarray, ...]:
    from skimage import data

    out = []
    for name in NEGATIVE_IMAGE_NAMES:
        f = getattr(data, name, None)
        if f is None:
            continue
        try:
            im = np.asarray(f())
        except Exception:  # an image this scikit-image cannot load without a download
            continue
        if im.ndim == 3:
            im = im[:, :, :3][:, :, ::-1]  # RGB -> BGR
        g = as_grey(im if im.dtype != np.bool_ else im.astype(np.uint8) * 255)
        if g.max() > 1.5:
            g = g / g.max()
        g.setflags(write=False)
        out.append(g)
    return tuple(out)


def negative_images() -> list[np.ndarray]:
    """Face-free scikit-image sample images (:data:`NEGATIVE_IMAGE_NAMES`) for calibration.

    Returns
    -------
    images : list of (H, W) float32 grey images in [0, 1]
    """
    return list(_negative_images())


def training_faces(extra_faces=None, *, lfw_weight: int = 4, lfw_mirror: bool = True) -> np.ndarray:
    """The face crops :func:`tracking.face.detection.train.train_default` fits on: ``lfw_subset`` faces 0-69 (and their mirror
    images), each ``lfw_weight`` times, then ``extra_faces``.

    Returns
    -------
    faces : (N, 25, 25) float grey crops (float32, as :func:`as_crops` gives)
    """
    lfw = lfw_training_faces()
    real = np.concatenate([lfw, mirror_crops(lfw)]) if lfw_mirror else lfw
    parts = [np.repeat(real, max(int(lfw_weight), 1), axis=0)]
    if extra_faces is not None:
        parts.append(as_crops(extra_faces, PATCH_SHAPE, name="extra_faces"))
    return np.concatenate(parts)


def jitter_crops(crops, copies: int = 2, seed: int = 0, *, shift_px: float = 1.0, scale: float = 0.08,
                 rotation_deg: float = 10.0) -> np.ndarray:
    """Randomly misaligned copies of aligned crops (the residual misalignment of a detection window).

    The defaults are what :func:`tracking.face.detection.detect.detect` leaves: the nearest pyramid level is
    up to half a ``scale_step`` of 1.15 off (7.5 %), the nearest window up to half a pixel plus the
    landmarks' own spread, and the head may be rolled by 10 degrees.

    Parameters
    ----------
    crops : (N, h, w) float64
    copies : int, copies per crop
    seed : int
    shift_px, scale, rotation_deg : float, maximum shift (pixels), relative scale change and
        rotation (degrees), uniform

    Returns
    -------
    jittered : (N * copies, h, w) float64
    """
    c = as_crops(crops)
    N, h, w = c.shape
    rng = np.random.default_rng([int(seed), 0x717])
    out = []
    centre = ((w - 1) / 2.0, (h - 1) / 2.0)
    for p in c:
        for _ in range(int(copies)):
            M = cv2.getRotationMatrix2D(centre, float(rng.uniform(-rotation_deg, rotation_deg)), float(1 + rng.uniform(-scale, scale)))
            M[:, 2] += rng.uniform(-shift_px, shift_px, 2)
            out.append(cv2.warpAffine(p, M, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE))
    return np.stack(out) if out else np.zeros((0, h, w))


def as_scene(item, i: int) -> tuple[np.ndarray, np.ndarray]:
    """An image, or an (image, face boxes (F, 4)) pair, as (grey, boxes)."""
    if isinstance(item, tuple):
        if len(item) != 2:
            raise InputError(f"images[{i}]: expected an image or an (image, face_boxes) pair")
        boxes = np.asarray(item[1], dtype=np.float64).reshape(-1, 4)
        return as_grey(item[0], name=f"images[{i}]"), boxes
    return as_grey(item, name=f"images[{i}]"), np.zeros((0, 4))


def window_features(model: EigenfaceModel, level: np.ndarray, truth_level: np.ndarray | None = None):
    """Feature list over all windows of a level, and the mask of usable negative windows (not
    too flat, and not on a known face: centre within 10 % of its width, width within 0.8-1.25)."""
    y, r, yl, rl, e, ok = window_stats(model, level)
    if truth_level is not None and len(truth_level):
        h, w = model.patch_shape
        rr, cc = np.mgrid[0 : ok.shape[0], 0 : ok.shape[1]]
        for tx, ty, tw, th in truth_level:
            if 0.8 <= w / tw <= 1.25:
                d = np.hypot(cc + w / 2 - (tx + tw / 2), rr + h / 2 - (ty + th / 2)) / tw
                ok &= d > 0.10
    return model._features(y, r, yl, rl, e), ok
