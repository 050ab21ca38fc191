"""Sensor noise and motion blur for synthetic images."""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from capture.errors import InputError, ShapeError

__all__ = ["add_sensor_noise", "motion_blur", "directional_blur"]


def _rng(rng) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None:
        raise InputError("rng: pass a numpy Generator or an integer seed (renders must be reproducible)")
    return np.random.default_rng(rng)


def add_sensor_noise(image, sigma: float, rng) -> np.ndarray:
    """Add zero-mean Gaussian sensor noise and round back to 8 bits.

    Parameters
    ----------
    image : (H, W) or (H, W, C) uint8
    sigma : float
        Standard deviation in grey levels (0..255 units); 0 returns a copy.
    rng : numpy.random.Generator or int
        Noise source (an int seeds a new Generator), so the same seed gives the same image.

    Returns
    -------
    noisy : same shape, uint8, clipped to [0, 255]
    """
    img = np.asarray(image)
    if img.dtype != np.uint8:
        raise ShapeError(f"add_sensor_noise: image must be uint8, got {img.dtype}")
    if not (np.isfinite(sigma) and sigma >= 0):
        raise InputError(f"add_sensor_noise: sigma must be >= 0 grey levels, got {sigma!r}")
    if sigma == 0:
        return img.copy()
    noise = _rng(rng).standard_normal(img.shape, dtype=np.float32) * np.float32(sigma)
    return np.clip(np.floor(img.astype(np.float32) + noise + 0.5), 0, 255).astype(np.uint8)


def motion_blur(images: Sequence[np.ndarray]) -> np.ndarray:
    """Average sub-frame renders into one motion-blurred frame.

    Parameters
    ----------
    images : sequence of (H, W, 3) uint8 or float32 in [0, 1]
        Renders at evenly spaced instants across the exposure (float ``RenderResult.colour``
        avoids double rounding).

    Returns
    -------
    blurred : (H, W, 3) uint8
    """
    imgs = list(images)
    if not imgs:
        raise InputError("motion_blur: need at least one image")
    shape = np.asarray(imgs[0]).shape
    acc = np.zeros(shape, np.float64)
    for i, im in enumerate(imgs):
        a = np.asarray(im)
        if a.shape != shape:
            raise ShapeError(f"motion_blur: image {i} has shape {a.shape}, expected {shape}")
        acc += a.astype(np.float64) / 255.0 if a.dtype == np.uint8 else a.astype(np.float64)
    acc /= len(imgs)
    return np.clip(np.floor(acc * 255.0 + 0.5), 0, 255).astype(np.uint8)


def directional_blur(image, length_px: float, angle_rad: float) -> np.ndarray:
    """Blur an image along a line (a uniform motion of ``length_px`` pixels at ``angle_rad``).

    Parameters
    ----------
    image : (H, W) or (H, W, 3) uint8
    length_px : float
        Length of the motion, pixels (<= 1 returns a copy).
    angle_rad : float
        Direction, radians from the image +x axis towards +y.

    Returns
    -------
    blurred : same shape and dtype
    """
    img = np.asarray(image)
    if length_px <= 1:
        return img.copy()
    n = int(np.ceil(length_px)) | 1
    k = np.zeros((n, n), np.float32)
    c = n // 2
    ts = np.linspace(-length_px / 2, length_px / 2, 4 * n)
    xs, ys = c + ts * np.cos(angle_rad), c + ts * np.sin(angle_rad)
    for x, y in zip(xs, ys):  # splat points of the segment bilinearly (kernel construction only)
        x0, y0 = int(np.floor(x)), int(np.floor(y))
        fx, fy = x - x0, y - y0
        for dx, dy, w in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
            if 0 <= x0 + dx < n and 0 <= y0 + dy < n:
                k[y0 + dy, x0 + dx] += w
    k /= k.sum()
    out = cv2.filter2D(img.astype(np.float32), -1, k, borderType=cv2.BORDER_REPLICATE)
    return np.clip(np.floor(out + 0.5), 0, 255).astype(img.dtype)
