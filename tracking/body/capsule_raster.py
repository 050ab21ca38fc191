"""The body model's silhouette in an image: projected capsules filled with OpenCV.

Used for what needs the model's silhouette as pixels rather than as distances: intersection over
union with a mask (the tracker's confidence), the pixels to leave out when the background is
re-estimated, overlays.
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["capsule_mask", "mask_iou"]


def capsule_mask(ends_px: np.ndarray, radii_px: np.ndarray, size: tuple[int, int], *, ok=None, dilate_px: float = 0.0,
                 scale: float = 1.0) -> np.ndarray:
    """Fill projected capsules.

    Parameters
    ----------
    ends_px : (K, 2, 2) float, pixels: both ends of every capsule
    radii_px : (K, 2) float, pixels
    size : (w, h) of the mask
    ok : (K,) bool, optional: capsules to draw (default all finite ones)
    dilate_px : float: added to every radius
    scale : float: the mask's resolution relative to the pixel coordinates (0.5: half size)

    Returns
    -------
    (h, w) uint8, 0/1
    """
    w, h = int(size[0]), int(size[1])
    out = np.zeros((h, w), np.uint8)
    sh = 4  # fixed-point bits for sub-pixel drawing
    f = float(1 << sh)
    e = np.asarray(ends_px, dtype=np.float64) * scale
    r = (np.asarray(radii_px, dtype=np.float64) + dilate_px) * scale
    for k in range(e.shape[0]):
        if ok is not None and not ok[k]:
            continue
        a, b = e[k, 0], e[k, 1]
        ra, rb = r[k]
        if not (np.all(np.isfinite(e[k])) and np.isfinite(ra) and np.isfinite(rb)):
            continue
        if max(abs(a).max(), abs(b).max()) > 1e5:
            continue
        cv2.circle(out, (int(round(a[0] * f)), int(round(a[1] * f))), max(1, int(round(ra * f))), 1, -1, cv2.LINE_8, sh)
        cv2.circle(out, (int(round(b[0] * f)), int(round(b[1] * f))), max(1, int(round(rb * f))), 1, -1, cv2.LINE_8, sh)
        d = b - a
        L = np.hypot(d[0], d[1])
        if L < 1e-6:
            continue
        n = np.array([-d[1], d[0]]) / L
        poly = np.array([a + n * ra, b + n * rb, b - n * rb, a - n * ra])
        cv2.fillConvexPoly(out, np.round(poly * f).astype(np.int32), 1, cv2.LINE_8, sh)
    return out


def mask_iou(a: np.ndarray, b: np.ndarray, valid: np.ndarray | None = None) -> float:
    """Intersection over union of two 0/1 masks (NaN when both are empty), within ``valid``."""
    a = np.asarray(a) > 0
    b = np.asarray(b) > 0
    if valid is not None:
        a = a & valid
        b = b & valid
    union = np.count_nonzero(a | b)
    if union == 0:
        return float("nan")
    return np.count_nonzero(a & b) / union
