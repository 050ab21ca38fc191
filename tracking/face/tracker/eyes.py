"""Eye centres from image gradients (Timm and Barth), to place the model's pupils on a new face.

Timm and Barth ("Accurate eye centre localisation by means of gradients", VISAPP 2011): the
centre of a dark circular iris is the point ``c`` where most image gradients, normalised, point
radially outwards, i.e. the maximum of ``mean_i max(0, d_i(c) . g_i)^2`` over the strong
gradients ``g_i`` of an eye region (``d_i(c)`` the unit vector from ``c`` to gradient ``i``),
weighted by the darkness of the smoothed image at ``c``. It needs no training and works on
any face whose iris shows (on BioID it puts 82 % of eye centres within 5 % of the inter-pupil
distance, the paper reports); here it refines the eye positions the face detector's box implies.
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["eye_centre"]


def _peak_offset(a: np.ndarray, i: int) -> float:
    if 0 < i < len(a) - 1:
        d = a[i - 1] - 2 * a[i] + a[i + 1]
        if d < 0:
            return float(0.5 * (a[i - 1] - a[i + 1]) / d)
    return 0.0


def eye_centre(grey: np.ndarray, region, *, work_width: int = 40) -> tuple[np.ndarray, float]:
    """The eye centre in a region of a grey image.

    Parameters
    ----------
    grey : (H, W) float32 or uint8 grey image
    region : (x0, y0, x1, y1) pixels
        Where to look (about twice the eye's width wide); clipped to the image.
    work_width : int
        The region is shrunk to at most this many pixels wide first (the method is quadratic in
        the pixel count).

    Returns
    -------
    centre : (2,) float64, pixels (pixel-centre coordinates of ``grey``); NaN if the region is empty
    strength : float
        The objective at the centre, in [0, 1] (about 0.3 and more for a clear iris).
    """
    g = np.asarray(grey, dtype=np.float32)
    H, W = g.shape[:2]
    x0, y0 = max(0, int(np.floor(region[0]))), max(0, int(np.floor(region[1])))
    x1, y1 = min(W, int(np.ceil(region[2]))), min(H, int(np.ceil(region[3])))
    if x1 - x0 < 5 or y1 - y0 < 5:
        return np.full(2, np.nan), 0.0
    roi = g[y0:y1, x0:x1]
    f = min(1.0, work_width / roi.shape[1])
    r = cv2.resize(roi, None, fx=f, fy=f, interpolation=cv2.INTER_AREA) if f < 1 else roi.copy()
    fx, fy = r.shape[1] / roi.shape[1], r.shape[0] / roi.shape[0]
    r = cv2.GaussianBlur(r, (0, 0), 0.8)
    gx = cv2.Sobel(r, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(r, cv2.CV_32F, 0, 1, ksize=3)
    mag = np.hypot(gx, gy)
    thr = mag.mean() + 0.3 * mag.std()
    ys, xs = np.nonzero(mag > thr)
    if len(xs) < 5:
        return np.full(2, np.nan), 0.0
    gxn, gyn = gx[ys, xs] / mag[ys, xs], gy[ys, xs] / mag[ys, xs]
    h, w = r.shape
    cy, cx = np.mgrid[0:h, 0:w]
    dx = xs[None, :] - cx.reshape(-1, 1)
    dy = ys[None, :] - cy.reshape(-1, 1)
    dot = (dx * gxn[None] + dy * gyn[None]) / (np.hypot(dx, dy) + 1e-6)
    obj = (np.maximum(dot, 0.0) ** 2).mean(axis=1).reshape(h, w)
    dark = cv2.GaussianBlur(r, (0, 0), 2.0)
    lo, hi = float(dark.min()), float(dark.max())
    obj = obj * (1.0 - (dark - lo) / max(hi - lo, 1e-6) * 0.7)
    b = 2
    obj[:b], obj[-b:], obj[:, :b], obj[:, -b:] = 0, 0, 0, 0
    iy, ix = np.unravel_index(int(np.argmax(obj)), obj.shape)
    sx = ix + _peak_offset(obj[iy], ix)
    sy = iy + _peak_offset(obj[:, ix], iy)
    centre = np.array([x0 + (sx + 0.5) / fx - 0.5, y0 + (sy + 0.5) / fy - 0.5])
    return centre, float(obj[iy, ix])
