"""The crop geometry of eigenface models: where a face sits in a 25 x 25 crop, and how to cut one.

``lfw_subset`` crops are 25 x 25 with the eyes at about (5.9, 8.2) and (14.8, 8.2) and the mouth
centre at about (10.4, 17.6) (pixel-centre coordinates, measured on the mean of faces 0-69):
:data:`CROP_LANDMARKS`. :func:`crop_transform` maps three image landmarks to these positions by a
similarity, which is how other face crops (rendered ones, or crops for identification) are
aligned like the training data, and :func:`box_from_landmarks` gives the detection box that the
same alignment corresponds to; :func:`crop_box` cuts the detector's axis-aligned window.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from capture.errors import InputError, ShapeError
from tracking.face.detection.pixels import as_crops, as_grey, ellipse_mask

__all__ = [
    "PATCH_SHAPE",
    "CROP_LANDMARKS",
    "FACE_MASK_CENTRE",
    "FACE_MASK_AXES",
    "face_mask",
    "crop_transform",
    "crop_face",
    "crop_box",
    "box_from_landmarks",
    "mirror_crops",
]

PATCH_SHAPE = (25, 25)
#: Image-left eye, image-right eye, mouth centre in an lfw_subset crop, (u, v) pixel-centre coords.
CROP_LANDMARKS = np.array([[5.9, 8.2], [14.8, 8.2], [10.4, 17.6]])
CROP_LANDMARKS.setflags(write=False)
#: The face ellipse of the default model's mask in a 25 x 25 crop: centre (u, v) and half-axes,
#: pixels. It covers brows to chin and cheek to cheek and leaves out the background and hair at
#: the corners of the crop. (A narrower ellipse, half-axes (7.5, 11), which leaves out the face
#: outline where a turned head shows the background, found a few more dark faces turned against
#: pale walls in the synthetic takes but halved the score of the face in the astronaut photo.)
FACE_MASK_CENTRE = (10.4, 12.0)
FACE_MASK_AXES = (9.5, 12.0)


def face_mask(patch_shape: tuple[int, int] = PATCH_SHAPE) -> np.ndarray:
    """The face ellipse (:data:`FACE_MASK_CENTRE`, :data:`FACE_MASK_AXES`) scaled to a crop size.

    Returns
    -------
    mask : (h, w) bool
    """
    h, w = patch_shape
    sx, sy = w / 25.0, h / 25.0
    c = ((FACE_MASK_CENTRE[0] + 0.5) * sx - 0.5, (FACE_MASK_CENTRE[1] + 0.5) * sy - 0.5)
    return ellipse_mask((h, w), c, (FACE_MASK_AXES[0] * sx, FACE_MASK_AXES[1] * sy))


def crop_transform(landmarks_px, patch_shape: tuple[int, int] = PATCH_SHAPE) -> np.ndarray:
    """The similarity that maps three face landmarks in an image to :data:`CROP_LANDMARKS`.

    Parameters
    ----------
    landmarks_px : (3, 2) float64, pixels (pixel-centre coordinates)
        Image-left eye centre, image-right eye centre, mouth centre.
    patch_shape : (h, w)
        Crop size; :data:`CROP_LANDMARKS` is scaled from 25 x 25 to it.

    Returns
    -------
    A : (2, 3) float64, crop = A @ [u, v, 1] (for ``cv2.warpAffine``)
    """
    src = np.asarray(landmarks_px, dtype=np.float64)
    if src.shape != (3, 2) or not np.all(np.isfinite(src)):
        raise ShapeError(f"landmarks_px: expected finite (3, 2) pixels, got {src.shape}")
    h, w = patch_shape
    dst = (CROP_LANDMARKS + 0.5) * np.array([w / 25.0, h / 25.0]) - 0.5
    ms, md = src.mean(0), dst.mean(0)
    a, b = src - ms, dst - md
    # least-squares similarity (no reflection): dst = s R src + t
    num_c = np.sum(a * b)
    num_s = np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])
    den = np.sum(a * a)
    if den < 1e-12:
        raise InputError("landmarks_px: the three landmarks coincide")
    c, s = num_c / den, num_s / den
    M = np.array([[c, -s], [s, c]])
    return np.concatenate([M, (md - M @ ms)[:, None]], axis=1)


def crop_face(image, landmarks_px, patch_shape: tuple[int, int] = PATCH_SHAPE) -> np.ndarray:
    """An aligned grey face crop (anti-aliased), like the ``lfw_subset`` faces.

    Parameters
    ----------
    image : (H, W) grey or (H, W, 3|4) BGR(A) image
    landmarks_px : (3, 2) float64, pixels: image-left eye, image-right eye, mouth centre
    patch_shape : (h, w)

    Returns
    -------
    crop : (h, w) float64 grey values
    """
    g = as_grey(image)
    A = crop_transform(landmarks_px, patch_shape)
    h, w = patch_shape
    scale = math.hypot(A[0, 0], A[1, 0])  # crop pixels per image pixel
    up = max(1, int(math.ceil(1.0 / scale / 1.5))) if scale < 1 else 1
    Au = A.copy()
    Au[:, :2] *= up
    Au[:, 2] = (A[:, 2] + 0.5) * up - 0.5
    big = cv2.warpAffine(g, Au, (w * up, h * up), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    crop = cv2.resize(big, (w, h), interpolation=cv2.INTER_AREA) if up > 1 else big
    return crop.astype(np.float64)


def crop_box(image, box, patch_shape: tuple[int, int] = PATCH_SHAPE) -> np.ndarray:
    """The window a detector sees at a box: the image shrunk by area averaging so the box is
    ``patch_shape``, then the nearest whole-pixel window (like a pyramid level of
    :func:`tracking.face.detection.detect.detect`, whose windows are axis-aligned: a rolled head stays rolled).

    Parameters
    ----------
    image : (H, W) grey or (H, W, 3|4) BGR(A) image
    box : (4,) float64, (x, y, w, h) pixels (OpenCV ``Rect`` convention)
    patch_shape : (h, w)

    Returns
    -------
    crop : (h, w) float64 grey values (edges replicated where the box leaves the image)
    """
    g = as_grey(image)
    b = np.asarray(box, dtype=np.float64).reshape(-1)
    if b.shape != (4,) or not np.all(np.isfinite(b)) or b[2] <= 0 or b[3] <= 0:
        raise ShapeError(f"box: expected finite (x, y, w, h) with w, h > 0, got {np.asarray(box).tolist()}")
    h, w = patch_shape
    H, W = g.shape
    s = w / b[2]
    lw, lh = max(int(round(W * s)), 1), max(int(round(H * s)), 1)
    level = g if (lw, lh) == (W, H) else cv2.resize(g, (lw, lh), interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
    c0, r0 = int(round(b[0] * lw / W)), int(round(b[1] * lh / H))
    pad = max(0, -r0, -c0, r0 + h - lh, c0 + w - lw)
    if pad:
        level = cv2.copyMakeBorder(level, pad, pad, pad, pad, cv2.BORDER_REPLICATE)
    return level[r0 + pad : r0 + pad + h, c0 + pad : c0 + pad + w].astype(np.float64)


def box_from_landmarks(landmarks_px, patch_shape: tuple[int, int] = PATCH_SHAPE) -> np.ndarray:
    """The detection box whose window is the aligned crop of these landmarks (rotation ignored).

    Parameters
    ----------
    landmarks_px : (3, 2) float64, pixels (pixel-centre coordinates)

    Returns
    -------
    box : (4,) float64, (x, y, w, h) pixels, OpenCV ``Rect`` convention (see :mod:`tracking.face.detection.detect`)
    """
    A = crop_transform(landmarks_px, patch_shape)
    h, w = patch_shape
    s = math.hypot(A[0, 0], A[1, 0])
    centre_crop = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
    centre = np.linalg.solve(A[:, :2], centre_crop - A[:, 2])  # pixel-centre coordinates
    bw, bh = w / s, h / s
    return np.array([centre[0] + 0.5 - bw / 2, centre[1] + 0.5 - bh / 2, bw, bh])


def mirror_crops(crops) -> np.ndarray:
    """Left-right mirrored crops, re-aligned so the landmarks land on :data:`CROP_LANDMARKS` again.

    Parameters
    ----------
    crops : (N, h, w) float64

    Returns
    -------
    mirrored : (N, h, w) float64
    """
    c = as_crops(crops)
    N, h, w = c.shape
    # mirroring maps u -> (w - 1) - u; the landmarks' centre column moves, shift it back
    cx = (float(CROP_LANDMARKS[:, 0].mean()) + 0.5) * w / 25.0 - 0.5
    d = (w - 1) - 2 * cx
    M = np.array([[1.0, 0.0, -d], [0.0, 1.0, 0.0]])
    return np.stack(
        [cv2.warpAffine(np.ascontiguousarray(p[:, ::-1]), M, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE) for p in c]
    )
