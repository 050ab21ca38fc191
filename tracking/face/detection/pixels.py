"""Grey values, crops, masks and contrast normalisation: what an eigenface model sees of an image.

:func:`as_grey` and :func:`as_crops` convert images and crops (uint8 / 255, uint16 / 65535, float
as given; colour is BGR or BGRA as OpenCV reads it); :func:`tone` is the optional log of the grey
values; :func:`normalise` removes the brightness plane (or the mean) and scales to unit RMS inside
a mask; :func:`laplacian` is the 5-point edge operator the Laplacian face space uses.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from capture.errors import InputError, ShapeError

__all__ = ["as_grey", "as_crops", "ellipse_mask", "tone", "normalise", "laplacian", "DETRENDS"]

DETRENDS = ("mean", "plane")
_DETRENDS = DETRENDS

# ----------------------------------------------------------------------------------------------
# input conversion


def as_grey(image, *, name: str = "image") -> np.ndarray:
    """Convert an image to one grey channel of float32 values (about 0..1).

    Parameters
    ----------
    image : (H, W), (H, W, 1), (H, W, 3) BGR or (H, W, 4) BGRA array
        uint8 (divided by 255), uint16 (by 65535), bool, or float (kept as is).
    name : str
        What to call the image in error messages.

    Returns
    -------
    grey : (H, W) float32

    Raises
    ------
    ShapeError
        Wrong number of dimensions or channels, or an empty image.
    InputError
        An unsupported dtype.
    """
    a = np.asarray(image)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[:, :, 0]
    if a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] not in (3, 4)):
        raise ShapeError(f"{name}: expected (H, W), (H, W, 3) BGR or (H, W, 4) BGRA, got shape {a.shape}")
    if a.shape[0] == 0 or a.shape[1] == 0:
        raise ShapeError(f"{name}: the image is empty (shape {a.shape})")
    if a.dtype == np.uint8:
        f = a.astype(np.float32) / 255.0
    elif a.dtype == np.uint16:
        f = a.astype(np.float32) / 65535.0
    elif a.dtype == np.bool_:
        f = a.astype(np.float32)
    elif np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer):
        f = a.astype(np.float32)
    else:
        raise InputError(f"{name}: unsupported dtype {a.dtype}; give uint8, uint16 or float grey values")
    if f.ndim == 3:
        f = np.ascontiguousarray(f[:, :, :3])
        f = cv2.cvtColor(f, cv2.COLOR_BGR2GRAY)
    return np.ascontiguousarray(f)


def as_crops(crops, patch_shape: tuple[int, int] | None = None, *, name: str = "crops") -> np.ndarray:
    """Bring face crops to an (N, h, w) float64 stack of grey values.

    Parameters
    ----------
    crops : (N, h, w) grey or (N, h, w, 3|4) colour array, a single (h, w) grey crop, or a
        sequence of crops (grey or colour) of any sizes.
    patch_shape : (h, w), optional
        Resize every crop to this size (cv2.INTER_AREA when shrinking, linear when enlarging).
        Without it all crops must have the same size.
    name : str
        What to call the crops in error messages.

    Returns
    -------
    stack : (N, h, w) float64
    """
    if isinstance(crops, np.ndarray):
        if crops.ndim == 2:
            items = [crops]
        elif crops.ndim in (3, 4):
            items = list(crops)
        else:
            raise ShapeError(f"{name}: expected (N, h, w) or (N, h, w, 3) crops, got shape {crops.shape}")
    else:
        items = list(crops)
    if not items:
        raise ShapeError(f"{name}: no crops given")
    out = []
    for i, c in enumerate(items):
        g = as_grey(c, name=f"{name}[{i}]")
        if patch_shape is not None and g.shape != tuple(patch_shape):
            h, w = patch_shape
            interp = cv2.INTER_AREA if g.shape[0] >= h and g.shape[1] >= w else cv2.INTER_LINEAR
            g = cv2.resize(g, (w, h), interpolation=interp)
        out.append(g)
    shapes = {g.shape for g in out}
    if len(shapes) != 1:
        raise ShapeError(f"{name}: crops have different sizes {sorted(shapes)}; give patch_shape to resize them")
    return np.stack(out).astype(np.float64)


# ----------------------------------------------------------------------------------------------
# normalisation


def ellipse_mask(patch_shape: tuple[int, int], centre: tuple[float, float], axes: tuple[float, float]) -> np.ndarray:
    """A filled ellipse of pixels, the part of a window a model looks at.

    Parameters
    ----------
    patch_shape : (h, w)
    centre : (u, v) pixels (pixel-centre coordinates)
    axes : (a_u, a_v) half-axes in pixels

    Returns
    -------
    mask : (h, w) bool
    """
    h, w = patch_shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    return ((xx - centre[0]) / axes[0]) ** 2 + ((yy - centre[1]) / axes[1]) ** 2 <= 1.0


def tone(grey, log_offset: float | None) -> np.ndarray:
    """The grey values a model works on: as they are, or ``log(max(g, 0) + log_offset)``.

    Parameters
    ----------
    grey : (...) float grey values (0..1 for images read as uint8 / 255)
    log_offset : float > 0 or None
        None returns ``grey`` unchanged (as float64).

    Returns
    -------
    (...) float64; NaN stays NaN
    """
    g = np.asarray(grey, dtype=np.float64)
    if log_offset is None:
        return g
    return np.log(np.maximum(g, 0.0) + log_offset)


def _as_log_offset(v) -> float | None:
    if v is None:
        return None
    v = float(v)
    if not (math.isfinite(v) and v > 0):
        raise InputError(f"log_offset: expected a positive number or None, got {v}")
    return v


def _as_mask(mask, patch_shape: tuple[int, int]) -> np.ndarray:
    if mask is None:
        return np.ones(patch_shape, bool)
    m = np.asarray(mask, dtype=bool)
    if m.shape != tuple(patch_shape):
        raise ShapeError(f"mask: expected shape {tuple(patch_shape)}, got {m.shape}")
    if m.sum() < 9:
        raise InputError("mask: fewer than 9 pixels selected")
    return m


def _nuisance(mask: np.ndarray, detrend: str) -> np.ndarray:
    """Orthonormal basis (D, q) of what normalisation removes (the constant, and the two ramps),
    zero outside the mask."""
    h, w = mask.shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    cols = [np.ones(h * w)]
    if detrend == "plane":
        cols += [(xx - (w - 1) / 2).ravel(), (yy - (h - 1) / 2).ravel()]
    B = np.stack(cols, axis=1) * mask.ravel()[:, None]
    Q, R = np.linalg.qr(B)
    return Q * np.sign(np.diag(R)) * mask.reshape(-1, 1)  # exactly 0 outside the mask


def _laplacian_mask(mask: np.ndarray) -> np.ndarray:
    """Interior pixels (h-2, w-2) whose 5-point stencil lies inside the mask."""
    m = mask
    return m[1:-1, 1:-1] & m[:-2, 1:-1] & m[2:, 1:-1] & m[1:-1, :-2] & m[1:-1, 2:]


def normalise(patches, detrend: str = "plane", min_std: float = 0.0, mask=None) -> tuple[np.ndarray, np.ndarray]:
    """Contrast-normalise patches: remove the mean (and brightness plane), scale to unit RMS.

    Parameters
    ----------
    patches : (N, h, w) float64 grey values
    detrend : {"plane", "mean"}
    min_std : float, grey-value units
        Patches whose detrended RMS is below this are marked invalid.
    mask : (h, w) bool, optional
        Pixels taken into account (default all); the others are set to 0.

    Returns
    -------
    x : (N, D) float64, rows of squared norm ``mask.sum()`` (NaN rows for invalid / NaN patches)
    rms : (N,) float64, RMS over the mask of the detrended patch before scaling (NaN for NaN patches)
    """
    p = np.asarray(patches, dtype=np.float64)
    if p.ndim != 3:
        raise ShapeError(f"patches: expected (N, h, w), got shape {p.shape}")
    if detrend not in _DETRENDS:
        raise InputError(f"detrend: expected one of {_DETRENDS}, got {detrend!r}")
    N, h, w = p.shape
    m = _as_mask(mask, (h, w))
    Q = _nuisance(m, detrend)
    X = p.reshape(N, h * w) * m.ravel()
    X = X - (X @ Q) @ Q.T
    rms = np.sqrt(np.einsum("nd,nd->n", X, X) / m.sum())
    ok = rms > max(min_std, 1e-12)
    with np.errstate(invalid="ignore", divide="ignore"):
        Xn = X / rms[:, None]
    Xn[~ok] = np.nan
    return Xn, rms


def laplacian(patches) -> np.ndarray:
    """5-point Laplacian of patches on their interior.

    Parameters
    ----------
    patches : (N, h, w) float64

    Returns
    -------
    lap : (N, h - 2, w - 2) float64, ``p[i-1,j] + p[i+1,j] + p[i,j-1] + p[i,j+1] - 4 p[i,j]``
    """
    p = np.asarray(patches, dtype=np.float64)
    return p[:, :-2, 1:-1] + p[:, 2:, 1:-1] + p[:, 1:-1, :-2] + p[:, 1:-1, 2:] - 4.0 * p[:, 1:-1, 1:-1]
