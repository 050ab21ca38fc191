"""Exact lens distortion for the renderer: a supersampled pinhole image remapped through the lens.

The renderer first draws an undistorted (pinhole) image whose field of view covers every ray
the real camera sees, at about ``supersample`` times the camera's pixel density. Each output
sub-pixel (``supersample x supersample`` per pixel, on a regular grid inside the pixel) is then
mapped to its ray by :func:`calibration.camera.unproject` and the ray to a position in the pinhole
image, sampled bilinearly (``cv2.remap``), and the sub-pixels are box-averaged into pixels. The
only approximation is the resampling (a 1-pinhole-pixel tent, symmetric, so it does not move
edges or corners); the geometry is the camera model's own, to float64 precision.

:func:`lens_plan` builds (and caches per camera) the pinhole camera and the maps.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from calibration.camera import Camera, unproject
from capture.errors import InputError

__all__ = ["LensPlan", "lens_plan", "subpixel_offsets"]

_MARGIN_PX = 3  # pinhole pixels kept around the needed field of view (bilinear support + safety)
_MAX_DENSITY = 1.5  # at most this much finer than supersample x focal where the lens compresses
_MAX_PINHOLE_SIDE = 16000
_UNPROJECT_CHUNK = 1 << 18


def subpixel_offsets(supersample: int) -> np.ndarray:
    """(S,) float64 offsets of the sub-pixel centres from the pixel centre, in pixels.

    Pixel centres are at integer coordinates (OpenCV), pixel edges at +-0.5; the S sub-pixels
    of a pixel sit at ``-0.5 + (k + 0.5) / S``.
    """
    S = int(supersample)
    return -0.5 + (np.arange(S) + 0.5) / S


@dataclass(frozen=True, eq=False)
class LensPlan:
    """How one camera's image is rendered.

    Attributes
    ----------
    supersample : int
        S, sub-pixels per pixel along each axis.
    pinhole : (4,) float64
        ``fx, fy, cx, cy`` of the pinhole render (pixels of the pinhole image), same rotation
        and centre as the camera.
    pinhole_size : (int, int)
        ``(Wp, Hp)`` of the pinhole render.
    map_x, map_y : (H*S, W*S) float32 or None
        Pinhole-image position (pixel centres at integers) of every output sub-pixel; outside
        the valid lens region the position is far outside the pinhole image. None when the
        camera has no distortion: the pinhole render is then the sub-pixel grid itself.
    centre_x, centre_y : (H, W) float32 or None
        Pinhole-image position of each output pixel centre (for depth and mesh id).
    """

    supersample: int
    pinhole: np.ndarray
    pinhole_size: tuple[int, int]
    map_x: np.ndarray | None
    map_y: np.ndarray | None
    centre_x: np.ndarray | None
    centre_y: np.ndarray | None

    @property
    def direct(self) -> bool:
        """True when the pinhole render is the output sub-pixel grid (no distortion)."""
        return self.map_x is None


_CACHE: "OrderedDict[tuple, LensPlan]" = OrderedDict()
_CACHE_SIZE = 8
_LOCK = threading.Lock()


def _unproject_grid(xs: np.ndarray, ys: np.ndarray, model: str, intrinsics: np.ndarray):
    """Normalised undistorted (x, y) for the grid xs (W,) x ys (H,): two (H, W) float64 arrays."""
    H, W = ys.size, xs.size
    xn = np.empty((H, W))
    yn = np.empty((H, W))
    rows = max(1, _UNPROJECT_CHUNK // max(W, 1))
    for r0 in range(0, H, rows):
        r1 = min(H, r0 + rows)
        q = np.empty((r1 - r0, W, 2))
        q[..., 0] = xs[None, :]
        q[..., 1] = ys[r0:r1, None]
        ray = unproject(q, model, intrinsics)
        xn[r0:r1] = ray[..., 0]
        yn[r0:r1] = ray[..., 1]
    return xn, yn


def lens_plan(camera: Camera, supersample: int = 3) -> LensPlan:
    """The pinhole render and remap maps for ``camera`` (cached by lens and size).

    Parameters
    ----------
    camera : calibration.camera.Camera
    supersample : int
        Sub-pixels per pixel along each axis (>= 1).

    Returns
    -------
    LensPlan

    Raises
    ------
    InputError
        The lens model cannot be inverted over part of the image so badly that the needed
        pinhole image would be unreasonably large, or ``supersample`` < 1.
    """
    S = int(supersample)
    if S < 1 or S != supersample:
        raise InputError(f"supersample must be a positive integer, got {supersample!r}")
    W, H = camera.image_size
    k = np.asarray(camera.intrinsics, dtype=np.float64)
    key = (camera.model, k.tobytes(), (W, H), S)
    with _LOCK:
        plan = _CACHE.get(key)
        if plan is not None:
            _CACHE.move_to_end(key)
            return plan
    plan = _build_plan(camera.name, camera.model, k, W, H, S)
    with _LOCK:
        _CACHE[key] = plan
        while len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
    return plan


def _build_plan(name: str, model: str, k: np.ndarray, W: int, H: int, S: int) -> LensPlan:
    fx, fy, cx, cy = k[:4]
    if model == "pinhole" or not np.any(k[4:]):
        pin = np.array([S * fx, S * fy, S * (cx + 0.5) - 0.5, S * (cy + 0.5) - 0.5])
        return LensPlan(S, _ro(pin), (W * S, H * S), None, None, None, None)
    off = subpixel_offsets(S)
    xs = (np.arange(W)[:, None] + off[None, :]).ravel()
    ys = (np.arange(H)[:, None] + off[None, :]).ravel()
    xn, yn = _unproject_grid(xs, ys, model, k)
    valid = np.isfinite(xn) & np.isfinite(yn)
    if valid.mean() < 0.5:
        raise InputError(
            f"camera {name!r}: the {model} distortion cannot be inverted over {100 * (1 - valid.mean()):.0f}% "
            "of the image; use milder distortion coefficients"
        )
    # Pinhole pixels per output sub-pixel step at density 1 (pinhole focal = S * f).
    gx = S * np.hypot(fx * np.diff(xn, axis=1), fy * np.diff(yn, axis=1))
    gy = S * np.hypot(fx * np.diff(xn, axis=0), fy * np.diff(yn, axis=0))
    g_min = min(np.nanmin(gx), np.nanmin(gy))
    density = float(np.clip(1.0 / g_min, 1.0, _MAX_DENSITY)) if np.isfinite(g_min) and g_min > 0 else 1.0
    fpx, fpy = S * fx * density, S * fy * density
    x0, x1 = np.min(xn[valid]), np.max(xn[valid])
    y0, y1 = np.min(yn[valid]), np.max(yn[valid])
    Wp = int(np.ceil((x1 - x0) * fpx)) + 2 * _MARGIN_PX + 1
    Hp = int(np.ceil((y1 - y0) * fpy)) + 2 * _MARGIN_PX + 1
    if max(Wp, Hp) > _MAX_PINHOLE_SIDE:
        raise InputError(
            f"camera {name!r}: its field of view needs a {Wp}x{Hp} pinhole render; the lens is too wide "
            "for this renderer (use a narrower field of view or lower supersample)"
        )
    cpx = _MARGIN_PX - x0 * fpx
    cpy = _MARGIN_PX - y0 * fpy
    far = -1.0e6
    map_x = np.where(valid, fpx * xn + cpx, far).astype(np.float32)
    map_y = np.where(valid, fpy * yn + cpy, far).astype(np.float32)
    cxn, cyn = _unproject_grid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64), model, k)
    cvalid = np.isfinite(cxn) & np.isfinite(cyn)
    centre_x = np.where(cvalid, fpx * cxn + cpx, far).astype(np.float32)
    centre_y = np.where(cvalid, fpy * cyn + cpy, far).astype(np.float32)
    pin = np.array([fpx, fpy, cpx, cpy])
    return LensPlan(S, _ro(pin), (Wp, Hp), _ro(map_x), _ro(map_y), _ro(centre_x), _ro(centre_y))


def _ro(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a
