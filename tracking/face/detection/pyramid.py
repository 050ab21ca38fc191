"""The scale pyramid of face detection: which sizes are searched, the shrunk images, and the
local maxima of a level's score map.

A pyramid level is the image shrunk (area averaging) so that faces of one size fill the model's
``h x w`` window; neighbouring levels differ by ``scale_step`` in face size, from ``min_size``
pixels up to the largest box that fits (or ``max_size``).
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import cv2
import numpy as np

from capture.errors import InputError

__all__ = ["pyramid_scales", "pyramid_levels"]


def pyramid_scales(
    image_size: tuple[int, int],
    patch_shape: tuple[int, int],
    *,
    min_size: float = 40.0,
    max_size: float | None = None,
    scale_step: float = 1.15,
) -> list[float]:
    """Shrink factors of the pyramid levels, largest first.

    Parameters
    ----------
    image_size : (W, H) pixels
    patch_shape : (h, w) of the model window
    min_size, max_size : float, pixels
        Smallest and largest face box width searched (default largest: the image's shorter side).
    scale_step : float > 1
        Ratio of face sizes between neighbouring levels.

    Returns
    -------
    scales : list of float
        Level ``k`` is the image resized by ``scales[k]``; a window there is a box of
        ``patch_w / scales[k]`` pixels in the image.
    """
    W, H = (int(v) for v in image_size)
    h, w = patch_shape
    if not (scale_step > 1.0 and math.isfinite(scale_step)):
        raise InputError(f"scale_step: expected a number > 1, got {scale_step}")
    if not (min_size > 0 and math.isfinite(min_size)):
        raise InputError(f"min_size: expected a positive number of pixels, got {min_size}")
    biggest = min(float(W), H * w / h)  # the largest box whose window fits in the image
    top = biggest if max_size is None else min(float(max_size), biggest)
    out = []
    size = float(min_size)
    while size <= top * (1 + 1e-9):
        out.append(w / size)
        size *= scale_step
    return out


def pyramid_levels(grey: np.ndarray, patch_shape: tuple[int, int], *, min_size: float = 40.0,
                   max_size: float | None = None, scale_step: float = 1.15) -> Iterator[np.ndarray]:
    """The pyramid levels of a grey image, largest first (see :func:`pyramid_scales`).

    Parameters
    ----------
    grey : (H, W) float grey image
    patch_shape : (h, w) of the model window

    Yields
    ------
    level : (H', W') float, the image shrunk by area averaging (the image itself at scale 1); a
        window at level pixel (r, c) is the box ``(c W / W', r H / H', w W / W', h H / H')``
    """
    H, W = grey.shape
    h, w = patch_shape
    for s in pyramid_scales((W, H), patch_shape, min_size=min_size, max_size=max_size, scale_step=scale_step):
        lw, lh = max(int(round(W * s)), w), max(int(round(H * s)), h)
        yield grey if (lw, lh) == (W, H) else cv2.resize(grey, (lw, lh), interpolation=cv2.INTER_AREA)


def boxes_moved(boxes: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Boxes whose centres are moved by the 2 x 3 affine ``M`` (pixel-centre coordinates), their
    sizes kept: how a box found in a rotated image goes back to the image.

    Parameters
    ----------
    boxes : (N, 4) float64, (x, y, w, h) pixels
    M : (2, 3) float64, e.g. ``cv2.getRotationMatrix2D``

    Returns
    -------
    (N, 4) float64
    """
    c = boxes[:, :2] + boxes[:, 2:] / 2 - 0.5
    c = c @ M[:, :2].T + M[:, 2]
    return np.concatenate([c + 0.5 - boxes[:, 2:] / 2, boxes[:, 2:]], axis=1)


def _local_maxima(s: np.ndarray, threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """Rows and columns of 3 x 3 local maxima of a score map at or above threshold."""
    f = np.where(np.isfinite(s), s, -np.inf).astype(np.float32)
    dil = cv2.dilate(f, np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=-np.inf)
    r, c = np.nonzero((f >= threshold) & (f >= dil))
    return r, c
