"""One camera's frame as the tracker reads it: a grey pyramid with gradients, sampled at pixels.

:func:`prepare_frame` converts a frame to grey in [0, 1], and builds a Gaussian pyramid
(``cv2.pyrDown``) whose levels each hold the intensity, lightly smoothed (so bilinear look-ups at
a spacing of one to two pixels do not alias), and its x and y derivatives, in one 3-channel
float32 image: one ``cv2.remap`` call then gives the intensity and the gradient at every sample
(:meth:`PreparedFrame.sample`). Only a region of interest around where the face is expected is
prepared (``roi``): at 640 x 480 with the face 120-150 px wide that is a fifth of the frame.

Pixel coordinates are those of the full-resolution frame (pixel centres at integers); level
``l`` of the pyramid has pixel ``(u - u0) / 2**l`` for full-resolution pixel ``u`` (``cv2.pyrDown``
keeps the even pixels of the smoothed level above; ``u0`` is the ROI's corner), and gradients are
returned per full-resolution pixel.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from capture.errors import ShapeError

__all__ = ["PreparedFrame", "prepare_frame", "prepare_crop", "as_grey01"]


def as_grey01(image: np.ndarray) -> np.ndarray:
    """A frame as (H, W) float32 grey in [0, 1].

    Parameters
    ----------
    image : (H, W) grey or (H, W, 3) BGR, uint8 or float in [0, 1]
    """
    a = np.asarray(image)
    if a.ndim == 3 and a.shape[2] == 3:
        a = cv2.cvtColor(a, cv2.COLOR_BGR2GRAY)
    elif a.ndim == 3 and a.shape[2] == 4:
        a = cv2.cvtColor(a, cv2.COLOR_BGRA2GRAY)
    elif a.ndim != 2:
        raise ShapeError(f"frame: expected (H, W) grey or (H, W, 3) BGR, got shape {a.shape}")
    if a.dtype == np.uint8:
        return a.astype(np.float32) * np.float32(1.0 / 255.0)
    if a.dtype == np.uint16:
        return a.astype(np.float32) * np.float32(1.0 / 65535.0)
    return a.astype(np.float32)


@dataclass(frozen=True)
class PreparedFrame:
    """A frame's pyramid (intensity + gradients) over a region of interest.

    Attributes
    ----------
    levels : tuple of (h, w, 3) float32
        Per pyramid level: intensity, d/du, d/dv (per pixel of that level).
    origin : (2,) int
        Full-resolution pixel (u, v) of the ROI's top-left pixel.
    size : (width, height)
        Full frame size.
    """

    levels: tuple
    origin: tuple[int, int]
    size: tuple[int, int]

    def sample(self, level: int, px: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Intensity and gradient at full-resolution pixels, from pyramid level ``level``.

        Parameters
        ----------
        level : int
        px : (N, 2) float64, full-resolution pixels

        Returns
        -------
        values : (N, 3) float32
            Intensity, d/du, d/dv (gradients per full-resolution pixel).
        inside : (N,) bool
            The sample lies inside the prepared region with a pixel to spare (and is finite).
        """
        img = self.levels[level]
        f = 1.0 / float(2**level)
        m = ((px - np.asarray(self.origin, dtype=np.float64)) * f).astype(np.float32)
        h, w = img.shape[:2]
        u, v = m[:, 0], m[:, 1]
        inside = (u >= 0.5) & (v >= 0.5) & (u <= w - 1.5) & (v <= h - 1.5)
        # outside points read the constant border (0); non-finite ones too
        out = cv2.remap(img, m.reshape(1, -1, 2), None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
        out = out.reshape(-1, 3)
        if level:
            out = out * np.array([1.0, f, f], dtype=np.float32)
        return out, inside


_SOBEL_X = np.array([[-1, 0, 1], [-2, 0, 2], [-1, 0, 1]], dtype=np.float32) / 8.0


def _with_gradients(g: np.ndarray, smooth: float) -> np.ndarray:
    if smooth > 0:
        g = cv2.GaussianBlur(g, (0, 0), smooth, borderType=cv2.BORDER_REPLICATE)
    gx = cv2.filter2D(g, cv2.CV_32F, _SOBEL_X, borderType=cv2.BORDER_REPLICATE)
    gy = cv2.filter2D(g, cv2.CV_32F, _SOBEL_X.T, borderType=cv2.BORDER_REPLICATE)
    return cv2.merge([g, gx, gy])


def prepare_frame(image: np.ndarray, n_levels: int = 3, *, roi=None, smooth: float = 0.8) -> PreparedFrame:
    """Grey pyramid with gradients of a frame (or of a region of it).

    Parameters
    ----------
    image : (H, W) grey or (H, W, 3) BGR uint8 / float frame
    n_levels : int
        Pyramid levels (level 0 is full resolution).
    roi : (x0, y0, x1, y1) int pixels, optional
        Region to prepare (clipped to the frame; default the whole frame). It is grown to a
        multiple of ``2**(n_levels - 1)`` pixels so the levels stay aligned.
    smooth : float, pixels
        Gaussian smoothing of each level before its gradients are taken.

    Returns
    -------
    PreparedFrame
    """
    g = as_grey01(image)
    H, W = g.shape
    m = 2 ** (n_levels - 1)
    if roi is None:
        x0, y0, x1, y1 = 0, 0, W, H
    else:
        x0, y0, x1, y1 = (int(np.floor(roi[0])), int(np.floor(roi[1])), int(np.ceil(roi[2])), int(np.ceil(roi[3])))
        x0, y0 = max(0, min(W - 1, x0)), max(0, min(H - 1, y0))
        x1, y1 = max(x0 + 1, min(W, x1)), max(y0 + 1, min(H, y1))
    x0, y0 = (x0 // m) * m, (y0 // m) * m
    return prepare_crop(g[y0:y1, x0:x1], (x0, y0), (W, H), n_levels, smooth=smooth)


def prepare_crop(crop: np.ndarray, origin: tuple[int, int], size: tuple[int, int], n_levels: int = 3, *,
                 smooth: float = 0.8) -> PreparedFrame:
    """The pyramid of a region already cut out of a frame (e.g. undistorted on the way).

    Parameters
    ----------
    crop : (h, w) float32 grey in [0, 1] or uint8/BGR (converted)
    origin : (u0, v0) int, the frame pixel of the crop's top-left pixel
    size : (width, height) of the whole frame
    n_levels, smooth : as :func:`prepare_frame`

    Returns
    -------
    PreparedFrame
    """
    cur = crop if (crop.ndim == 2 and crop.dtype == np.float32) else as_grey01(crop)
    levels = []
    for lv in range(n_levels):
        levels.append(_with_gradients(cur, smooth))
        if lv + 1 < n_levels:
            if min(cur.shape) < 4:
                cur = cv2.resize(cur, (max(1, cur.shape[1] // 2), max(1, cur.shape[0] // 2)), interpolation=cv2.INTER_AREA)
            else:
                cur = cv2.pyrDown(cur)
    return PreparedFrame(tuple(levels), (int(origin[0]), int(origin[1])), (int(size[0]), int(size[1])))
