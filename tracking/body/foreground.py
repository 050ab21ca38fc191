"""Foreground silhouettes: a per-pixel background model from the take itself, and the masks it gives.

Background
----------
:func:`estimate_background` takes ``K`` frames sampled over the take and, per pixel, finds the
*mode*: the sample that has the most other samples within ``tau`` grey levels of it (every
channel), then averages that cluster. A person passing through a pixel takes a different colour in
each frame (different body parts, shading, edges), the background the same one, so the background
wins even when the person covers the pixel in more than half of the frames, where a median fails.
It fails only where the person covers the pixel in (nearly) every sample; ``support`` (the winning
cluster's share of the samples) says how sure each pixel is. Samples can be excluded per pixel
(``exclude``): the tracker re-estimates the background without the pixels its fitted body covers,
which recovers the background behind a subject who stays put for most of the take. A clean plate
(frames of the empty scene) is the same call with those frames.

Masks
-----
:func:`foreground_mask` marks a pixel foreground when it differs from the background by more than
``max(threshold, k * spread)`` grey levels in some channel (``spread``: the background cluster's
own spread, i.e. sensor and compression noise per pixel), unless it is a *shadow*: darker than the
background by a factor in ``[shadow_lo, shadow_hi]`` with the same chromaticity (Horprasert et al.,
"A statistical approach for real-time robust background subtraction and shadow detection", 1999).
Masks are then opened (specks) and closed (cracks), small components dropped.

:class:`Mog2` wraps OpenCV's adaptive Gaussian-mixture subtractor (Zivkovic 2004) with its shadow
detection, for scenes whose background changes slowly (lighting drift).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from capture.errors import InputError, ShapeError

__all__ = ["BackgroundModel", "estimate_background", "foreground_mask", "clean_mask", "Mog2"]


@dataclass(frozen=True)
class BackgroundModel:
    """A per-pixel background.

    Attributes
    ----------
    mean : (H, W, 3) float32, grey levels (BGR)
    spread : (H, W) float32, grey levels: RMS deviation of the background cluster, worst channel
    support : (H, W) float32 in [0, 1]: share of the (non-excluded) samples in the cluster
    seen : (H, W) int32: number of non-excluded samples
    """

    mean: np.ndarray
    spread: np.ndarray
    support: np.ndarray
    seen: np.ndarray

    @property
    def size(self) -> tuple[int, int]:
        """``(w, h)`` pixels."""
        return int(self.mean.shape[1]), int(self.mean.shape[0])


def _channel_max(d: np.ndarray) -> np.ndarray:
    return cv2.max(cv2.max(d[..., 0], d[..., 1]), d[..., 2])


def estimate_background(samples: np.ndarray, *, exclude: np.ndarray | None = None, tau: float = 10.0,
                        previous: BackgroundModel | None = None) -> BackgroundModel:
    """The per-pixel mode of sampled frames (see the module docstring).

    Parameters
    ----------
    samples : (K, H, W, 3) uint8, BGR
        Frames spread over the take (K >= 3), or a clean plate.
    exclude : (K, H, W) bool, optional
        Samples to ignore per pixel (True: this sample shows the subject here).
    tau : float, grey levels
        Cluster radius (per channel).
    previous : BackgroundModel, optional
        Where every sample of a pixel is excluded, keep this model's values.

    Returns
    -------
    BackgroundModel
    """
    x = np.asarray(samples)
    if x.ndim != 4 or x.shape[-1] != 3 or x.dtype != np.uint8:
        raise ShapeError(f"estimate_background: samples must be (K, H, W, 3) uint8, got {x.shape} {x.dtype}")
    K, H, W, _ = x.shape
    if K < 1:
        raise InputError("estimate_background: needs at least one sample frame")
    if exclude is not None:
        exclude = np.asarray(exclude, dtype=bool)
        if exclude.shape != (K, H, W):
            raise ShapeError(f"estimate_background: exclude must be ({K}, {H}, {W}), got {exclude.shape}")
    flat = x.reshape(K * H, W, 3)
    keep = None if exclude is None else (~exclude).astype(np.int32)
    best = np.full((H, W), -1, np.int32)
    idx = np.zeros((H, W), np.int64)
    t = int(round(tau))
    for i in range(K):
        d = _channel_max(cv2.absdiff(flat, np.tile(x[i], (K, 1, 1)))).reshape(K, H, W)
        close = d <= t
        if keep is None:
            c = np.count_nonzero(close, axis=0).astype(np.int32)
        else:
            c = (close * keep).sum(0, dtype=np.int32)
            c = np.where(keep[i] > 0, c, -1)
        upd = c > best
        best[upd] = c[upd]
        idx[upd] = i
    ref = np.take_along_axis(x, idx[None, :, :, None].repeat(3, -1), 0)[0].astype(np.float32)
    xf = x.astype(np.float32)
    w = (np.abs(xf - ref).max(-1) <= t).astype(np.float32)
    if keep is not None:
        w *= keep
    n = w.sum(0)
    safe = np.maximum(n, 1.0)
    mean = (xf * w[..., None]).sum(0) / safe[..., None]
    var = (((xf - mean) ** 2) * w[..., None]).sum(0) / safe[..., None]
    spread = np.sqrt(var.max(-1)).astype(np.float32)
    seen = np.full((H, W), K, np.int32) if keep is None else keep.sum(0).astype(np.int32)
    support = (n / np.maximum(seen, 1)).astype(np.float32)
    if previous is not None:
        none = n < 1
        mean[none] = previous.mean[none]
        spread[none] = previous.spread[none]
        support[none] = 0.0
    return BackgroundModel(mean.astype(np.float32), spread, support, seen)


def foreground_mask(image: np.ndarray, bg: BackgroundModel, *, threshold: float = 12.0, k_spread: float = 4.0,
                    shadows: bool = True, shadow_lo: float = 0.6, shadow_hi: float = 0.95,
                    shadow_chroma: float = 0.025) -> np.ndarray:
    """Foreground of one frame.

    Parameters
    ----------
    image : (H, W, 3) uint8, BGR, the background model's size
    bg : BackgroundModel
    threshold : float, grey levels: smallest difference that counts
    k_spread : float: multiple of the background's per-pixel spread that counts
    shadows : bool: classify darker pixels of the same chromaticity as background
    shadow_lo, shadow_hi : float: brightness ratios a shadow may have
    shadow_chroma : float: largest chromaticity distortion of a shadow (fraction of brightness)

    Returns
    -------
    (H, W) uint8, 1 foreground, 0 background (not yet cleaned: see :func:`clean_mask`)
    """
    img = np.asarray(image)
    if img.shape != bg.mean.shape:
        raise ShapeError(f"foreground_mask: image {img.shape} and background {bg.mean.shape} differ in size")
    f = img.astype(np.float32)
    d = np.abs(f - bg.mean).max(-1)
    thr = np.maximum(threshold, k_spread * bg.spread)
    fg = d > thr
    if shadows:
        b2 = (bg.mean * bg.mean).sum(-1) + 1.0
        alpha = (f * bg.mean).sum(-1) / b2
        cd = np.sqrt(((f - alpha[..., None] * bg.mean) ** 2).sum(-1) / b2)
        shadow = (alpha >= shadow_lo) & (alpha <= shadow_hi) & (cd <= shadow_chroma)
        fg &= ~shadow
    return fg.astype(np.uint8)


def clean_mask(mask: np.ndarray, *, min_area: int = 20, open_px: int = 1, close_px: int = 2) -> np.ndarray:
    """Remove specks, close cracks and drop components smaller than ``min_area`` pixels.

    Parameters
    ----------
    mask : (H, W) uint8, 0/1

    Returns
    -------
    (H, W) uint8, 0/1
    """
    m = np.asarray(mask, dtype=np.uint8)
    if open_px > 0:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * open_px + 1, 2 * open_px + 1))
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, k)
    if close_px > 0:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * close_px + 1, 2 * close_px + 1))
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, k)
    if min_area > 1:
        n, lab, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
        small = np.flatnonzero(stats[:, cv2.CC_STAT_AREA] < min_area)
        small = small[small > 0]
        if small.size:
            m = m.copy()
            m[np.isin(lab, small)] = 0
    return m


class Mog2:
    """OpenCV's MOG2 background subtractor with shadow detection, one per camera.

    Parameters
    ----------
    history : int, frames the model remembers
    var_threshold : float, squared Mahalanobis distance that counts as foreground
    warmup : (K, H, W, 3) uint8, optional: frames to learn the background from first
    """

    def __init__(self, history: int = 200, var_threshold: float = 16.0, warmup: np.ndarray | None = None):
        self._sub = cv2.createBackgroundSubtractorMOG2(history=int(history), varThreshold=float(var_threshold),
                                                       detectShadows=True)
        if warmup is not None:
            for img in warmup:
                self._sub.apply(img, learningRate=-1)

    def apply(self, image: np.ndarray, learning_rate: float = -1.0) -> np.ndarray:
        """Foreground of the next frame: (H, W) uint8 0/1 (shadows are background)."""
        out = self._sub.apply(image, learningRate=learning_rate)
        return (out == 255).astype(np.uint8)
