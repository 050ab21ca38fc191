"""From masks to what the fit compares the model with: distance maps and foreground samples, as tensors.

Also the cameras at the processing resolution: a frame decoded at a fraction of its size is
seen by a camera whose focal lengths and principal point are scaled the same way (area
downscaling maps input pixel ``u`` to output ``(u + 0.5) s - 0.5``).
"""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import torch

from calibration.camera import Camera
from tracking.body.silhouette_fit import Observations

__all__ = ["scaled_camera", "mask_features", "stack_observations"]


def scaled_camera(camera: Camera, size: tuple[int, int]) -> Camera:
    """The camera seeing its images resized to ``size`` = (w, h) pixels (lens terms unchanged)."""
    w0, h0 = camera.image_size
    sx, sy = size[0] / w0, size[1] / h0
    k = np.array(camera.intrinsics, dtype=np.float64)
    k[0] *= sx
    k[1] *= sy
    k[2] = (k[2] + 0.5) * sx - 0.5
    k[3] = (k[3] + 0.5) * sy - 0.5
    return replace(camera, image_size=(int(size[0]), int(size[1])), intrinsics=k)


def mask_features(mask: np.ndarray, n_samples: int) -> tuple[np.ndarray, np.ndarray]:
    """Distance map and evenly spread foreground samples of one mask.

    Parameters
    ----------
    mask : (H, W) uint8 0/1
    n_samples : int, most foreground samples returned

    Returns
    -------
    dt : (H, W) float32, pixels to the nearest foreground pixel (0 on foreground; a large
        constant when the mask is empty)
    samples : (n, 2) float32, (x, y) pixels, n <= n_samples
    """
    m = (np.asarray(mask) > 0).astype(np.uint8)
    count = int(m.sum())
    if count == 0:
        return np.full(m.shape, 1e3, np.float32), np.zeros((0, 2), np.float32)
    dt = cv2.distanceTransform(1 - m, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    stride = max(1, int(np.ceil(np.sqrt(count / max(1, n_samples)))))
    off = stride // 2
    sub = m[off::stride, off::stride]
    ys, xs = np.nonzero(sub)
    pts = np.stack([xs * stride + off, ys * stride + off], 1).astype(np.float32)
    if len(pts) > n_samples:
        pts = pts[np.linspace(0, len(pts) - 1, n_samples).round().astype(int)]
    return dt.astype(np.float32), pts


def stack_observations(features: list, n_samples: int, camera_weights=None) -> Observations:
    """One frame's Observations (B = 1) from every camera's :func:`mask_features`.

    Parameters
    ----------
    features : list of (dt (H_c, W_c), samples (n_c, 2)), one per camera
    n_samples : int, the padded sample count N
    camera_weights : (C,) float, optional (default 1)

    Returns
    -------
    Observations
    """
    C = len(features)
    H = max(f[0].shape[0] for f in features)
    W = max(f[0].shape[1] for f in features)
    dt = np.full((C, 3, H, W), 1e3, np.float32)
    dt[:, 1:] = 0.0
    fg = np.zeros((C, n_samples, 2), np.float32)
    fw = np.zeros((C, n_samples), np.float32)
    for i, (d, s) in enumerate(features):
        dt[i, 0, : d.shape[0], : d.shape[1]] = d
        gx = cv2.Sobel(d, cv2.CV_32F, 1, 0, ksize=1, scale=0.5, borderType=cv2.BORDER_REPLICATE)
        gy = cv2.Sobel(d, cv2.CV_32F, 0, 1, ksize=1, scale=0.5, borderType=cv2.BORDER_REPLICATE)
        dt[i, 1, : d.shape[0], : d.shape[1]] = gx
        dt[i, 2, : d.shape[0], : d.shape[1]] = gy
        n = min(len(s), n_samples)
        fg[i, :n] = s[:n]
        fw[i, :n] = 1.0
    cw = np.ones(C, np.float32) if camera_weights is None else np.asarray(camera_weights, np.float32)
    return Observations(torch.from_numpy(dt)[None], torch.from_numpy(fg)[None], torch.from_numpy(fw)[None],
                        torch.from_numpy(cw)[None])
