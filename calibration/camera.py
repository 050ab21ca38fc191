"""Camera lens models (pinhole and OpenCV's distortion models) and the Camera type.

Projection, for a point ``(X, Y, Z)`` in the camera frame (+Z forward, +X right, +Y down)::

    x, y   = X / Z, Y / Z                                  (normalised coordinates)
    r2     = x^2 + y^2
    radial = (1 + k1 r2 + k2 r2^2 + k3 r2^3) / (1 + k4 r2 + k5 r2^2 + k6 r2^3)
    x'     = x radial + 2 p1 x y + p2 (r2 + 2 x^2) + s1 r2 + s2 r2^2
    y'     = y radial + p1 (r2 + 2 y^2) + 2 p2 x y + s3 r2 + s4 r2^2
    u, v   = fx x' + cx, fy y' + cy                         (pixels)

This is ``cv2.projectPoints`` and mrcal's ``LENSMODEL_OPENCVn``. The distortion vector uses
OpenCV's ``distCoeffs`` order ``k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4``; a model with D
terms uses the first D of them and the rest are zero (:data:`LENS_MODELS`). Intrinsics are
``(fx, fy, cx, cy, dist...)``, pixel centres at integer coordinates (OpenCV and mrcal convention).

:func:`unproject` inverts the distortion with Newton's method on the analytic 2x2 Jacobian,
started from the distorted point. It iterates until the residual in normalised coordinates is
below ``64 eps (1 + |x'|)`` (about 1.4e-14), takes one more step, and accepts a solution when
the residual was below ``1000 eps (1 + |x'|)`` (about 2.2e-13) and the solution lies in the
model's valid region (:func:`in_valid_region`: the Jacobian determinant is positive there and
the radial profile increases from the axis out to it), so that it is on the inner, one-to-one
sheet of the lens mapping and not on a folded-over branch that a polynomial reaches far out.
Other pixels give NaN rays.

Functions here are written with arithmetic only (no numpy calls) where they are marked
"array-generic": :mod:`calibration.camera_torch` reuses them on torch tensors.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np

from calibration.rotation import invert_rt, rodrigues_to_matrix, transform_points
from capture.arrays import as_float
from capture.arrays import readonly as _readonly
from capture.errors import InputError, ShapeError

__all__ = [
    "LENS_MODELS",
    "DIST_NAMES",
    "project",
    "unproject",
    "n_intrinsics",
    "check_model",
    "distort_normalized",
    "distort_normalized_jacobian",
    "in_valid_region",
    "Camera",
    "CAMERA_FIELDS",
]

LENS_MODELS: dict[str, int] = {"pinhole": 0, "opencv4": 4, "opencv5": 5, "opencv8": 8, "opencv12": 12}
"""Lens model name -> number of distortion terms (OpenCV ``distCoeffs`` order)."""

DIST_NAMES: tuple[str, ...] = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6", "s1", "s2", "s3", "s4")
"""Names of the distortion terms, in storage order."""

CAMERA_FIELDS: tuple[str, ...] = ("name", "image_size", "model", "intrinsics", "rt_cam_world")
"""Per-camera fields of rig.json that are not kept in :attr:`Camera.info`."""

NEWTON_MAX_ITER = 50
NEWTON_STOP_EPS = 64.0  # stop iterating when residual < NEWTON_STOP_EPS * eps * (1 + |target|)
NEWTON_ACCEPT_EPS = 1000.0  # accept when residual < NEWTON_ACCEPT_EPS * eps * (1 + |target|)
VALID_REGION_SAMPLES = 8  # radial-profile checks on the segment axis -> solution


def check_model(model: str) -> int:
    """Return the number of distortion terms of ``model`` or raise InputError.

    Parameters
    ----------
    model : str
        One of :data:`LENS_MODELS`.
    """
    if not isinstance(model, str) or model not in LENS_MODELS:
        raise InputError(f"model: unknown lens model {model!r}; use one of {', '.join(LENS_MODELS)}")
    return LENS_MODELS[model]


def n_intrinsics(model: str) -> int:
    """Number of intrinsics (4 + distortion terms) of ``model``."""
    return 4 + check_model(model)


def _check_intrinsics(intrinsics, model: str) -> np.ndarray:
    n = n_intrinsics(model)
    k = as_float(intrinsics, "intrinsics")
    if k.ndim < 1 or k.shape[-1] != n:
        raise ShapeError(
            f"intrinsics: model {model!r} needs (..., {n}) values (fx, fy, cx, cy"
            + (", " + ", ".join(DIST_NAMES[: n - 4]) if n > 4 else "")
            + f"), got shape {k.shape}"
        )
    return k


def _coeffs(intrinsics, D: int) -> list:
    """The 12 distortion coefficients (``intrinsics[..., 4 + i]`` or 0.0), array-generic."""
    return [intrinsics[..., 4 + i] if i < D else 0.0 for i in range(12)]


def _is_zero(c) -> bool:
    """True for a plain Python/numpy scalar zero, whose terms are skipped (never for tensors)."""
    return isinstance(c, (int, float)) and c == 0


def _horner(r2, cs):
    """``1 + c1 r2 + c2 r2^2 + c3 r2^3`` and its derivative in r2; (None, None) if all c are zero."""
    cs = list(cs)
    while cs and _is_zero(cs[-1]):
        cs.pop()
    if not cs:
        return None, None
    val = cs[-1]
    der = len(cs) * cs[-1]
    for i in range(len(cs) - 2, -1, -1):
        val = cs[i] + r2 * val
        der = (i + 1) * cs[i] + r2 * der
    return 1.0 + r2 * val, der


def _radial(r2, d):
    """Radial factor ``(1 + k1 r2 + k2 r4 + k3 r6) / (1 + k4 r2 + k5 r4 + k6 r6)`` and d/d r2."""
    num, dnum = _horner(r2, (d[0], d[1], d[4]))
    den, dden = _horner(r2, (d[5], d[6], d[7]))
    if den is None:
        return (1.0, 0.0) if num is None else (num, dnum)
    if num is None:
        num, dnum = 1.0, 0.0
    return num / den, (dnum * den - num * dden) / (den * den)


def _distortion(x, y, d, jacobian: bool):
    k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = d
    r2 = x * x + y * y
    radial, drad = _radial(r2, d)
    xd = x * radial
    yd = y * radial
    tangential = not (_is_zero(p1) and _is_zero(p2))
    prism = not all(_is_zero(c) for c in (s1, s2, s3, s4))
    if tangential:
        xy2 = 2.0 * x * y
        xd = xd + p1 * xy2 + p2 * (r2 + 2.0 * x * x)
        yd = yd + p1 * (r2 + 2.0 * y * y) + p2 * xy2
    if prism:
        r4 = r2 * r2
        xd = xd + s1 * r2 + s2 * r4
        yd = yd + s3 * r2 + s4 * r4
    if not jacobian:
        return xd, yd
    dxd_dx = radial + 2.0 * x * x * drad
    dxd_dy = 2.0 * x * y * drad
    dyd_dx = dxd_dy
    dyd_dy = radial + 2.0 * y * y * drad
    if tangential:
        cross = 2.0 * p1 * x + 2.0 * p2 * y
        dxd_dx = dxd_dx + 2.0 * p1 * y + 6.0 * p2 * x
        dxd_dy = dxd_dy + cross
        dyd_dx = dyd_dx + cross
        dyd_dy = dyd_dy + 6.0 * p1 * y + 2.0 * p2 * x
    if prism:
        tx = s1 + 2.0 * s2 * r2  # d(s1 r2 + s2 r4) / d r2
        ty = s3 + 2.0 * s4 * r2
        dxd_dx = dxd_dx + 2.0 * x * tx
        dxd_dy = dxd_dy + 2.0 * y * tx
        dyd_dx = dyd_dx + 2.0 * x * ty
        dyd_dy = dyd_dy + 2.0 * y * ty
    return xd, yd, dxd_dx, dxd_dy, dyd_dx, dyd_dy


def distort_normalized(x, y, d):
    """Apply the OpenCV distortion to normalised coordinates (array-generic).

    Parameters
    ----------
    x, y : (...) arrays (numpy or torch), normalised (unitless)
    d : sequence of 12 scalars or broadcastable arrays
        ``k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4``; terms whose coefficient is a
        plain scalar zero are skipped.

    Returns
    -------
    xd, yd : (...) arrays, distorted normalised coordinates.
    """
    return _distortion(x, y, d, False)


def distort_normalized_jacobian(x, y, d):
    """Distortion and its 2x2 Jacobian with respect to ``(x, y)`` (array-generic).

    Parameters
    ----------
    x, y : (...) arrays, normalised coordinates
    d : sequence of 12 coefficients (see :func:`distort_normalized`)

    Returns
    -------
    xd, yd, dxd_dx, dxd_dy, dyd_dx, dyd_dy : (...) arrays
    """
    return _distortion(x, y, d, True)


def in_valid_region(x, y, d, n_samples: int = VALID_REGION_SAMPLES):
    """Whether normalised points lie on the one-to-one inner sheet of the distortion (array-generic).

    A point is valid when the Jacobian of the full distortion has a positive determinant there
    and the radial profile is increasing and positive from the axis out to it: at radii
    ``s |(x, y)|`` for ``s = 1/n, 2/n, ..., 1``, ``radial > 0`` and
    ``d(r radial)/dr = radial + 2 r^2 d radial/d r^2 > 0``.

    Parameters
    ----------
    x, y : (...) arrays (numpy or torch), normalised undistorted coordinates
    d : sequence of 12 distortion coefficients (see :func:`distort_normalized`)
    n_samples : int

    Returns
    -------
    ok : (...) bool array; False for NaN input.
    """
    _, _, j00, j01, j10, j11 = distort_normalized_jacobian(x, y, d)
    ok = (j00 * j11 - j01 * j10) > 0
    r2 = x * x + y * y
    for i in range(1, n_samples + 1):
        r2s = r2 * (i / n_samples) ** 2
        radial, drad = _radial(r2s, d)
        if isinstance(radial, float):  # no radial terms
            break
        ok = ok & (radial > 0) & ((radial + 2.0 * r2s * drad) > 0)
    return ok


def project(points_cam, model: str, intrinsics) -> np.ndarray:
    """Project camera-frame points to pixels.

    Parameters
    ----------
    points_cam : (..., 3) float64, metres (any unit), camera frame
    model : str
        One of :data:`LENS_MODELS`.
    intrinsics : (4+D,) or (..., 4+D) float64
        ``fx, fy, cx, cy`` (pixels) then the D distortion terms; leading dimensions
        broadcast against those of ``points_cam``.

    Returns
    -------
    pixels : (..., 2) float64, pixels
        NaN for points with ``Z <= 0`` or non-finite coordinates.

    Raises
    ------
    ShapeError
        ``points_cam`` or ``intrinsics`` has the wrong shape.
    InputError
        Unknown ``model``.
    """
    D = check_model(model)
    k = _check_intrinsics(intrinsics, model)
    p = as_float(points_cam, "points_cam")
    if p.ndim < 1 or p.shape[-1] != 3:
        raise ShapeError(f"points_cam: expected shape (..., 3), got {p.shape}")
    z = p[..., 2]
    front = z > 0
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        zs = np.where(front, z, np.nan)
        x = p[..., 0] / zs
        y = p[..., 1] / zs
        if D:
            x, y = distort_normalized(x, y, _coeffs(k, D))
        u = k[..., 0] * x + k[..., 2]
        v = k[..., 1] * y + k[..., 3]
        bad = ~(np.isfinite(u) & np.isfinite(v))
    return np.where(bad[..., None], np.nan, np.stack(np.broadcast_arrays(u, v), axis=-1))


def _undistort_newton(xt: np.ndarray, yt: np.ndarray, d: list) -> tuple[np.ndarray, np.ndarray]:
    """Solve ``distort(x, y) = (xt, yt)`` for (x, y); (N,) arrays, coefficients broadcast to (N,)."""
    eps = np.finfo(np.float64).eps
    scale = 1.0 + np.hypot(xt, yt)
    stop = NEWTON_STOP_EPS * eps * scale
    accept = NEWTON_ACCEPT_EPS * eps * scale
    x = xt.copy()
    y = yt.copy()
    res = np.full(xt.shape, np.inf)
    active = np.nonzero(np.isfinite(xt) & np.isfinite(yt))[0]
    with np.errstate(all="ignore"):
        for it in range(NEWTON_MAX_ITER + 1):
            da = [c[active] if isinstance(c, np.ndarray) else c for c in d]
            xa, ya = x[active], y[active]
            fx, fy, j00, j01, j10, j11 = distort_normalized_jacobian(xa, ya, da)
            ex, ey = fx - xt[active], fy - yt[active]
            r = np.hypot(ex, ey)
            dt = j00 * j11 - j01 * j10
            res[active] = r
            if it == NEWTON_MAX_ITER:
                break
            # Newton step [x y] -= J^-1 e for every finite point, converged ones included (a last
            # polishing step, which takes them from ~1e-14 to rounding level)
            step = np.isfinite(r) & (dt != 0)
            sx = (j11 * ex - j01 * ey) / dt
            sy = (-j10 * ex + j00 * ey) / dt
            x[active[step]] = xa[step] - sx[step]
            y[active[step]] = ya[step] - sy[step]
            keep = step & (r > stop[active])  # NaN residual -> dropped (stays non-accepted)
            active = active[keep]
            if active.size == 0:
                break
    ok = res <= accept
    with np.errstate(all="ignore"):
        ok &= in_valid_region(x, y, d)
    return np.where(ok, x, np.nan), np.where(ok, y, np.nan)


def unproject(pixels, model: str, intrinsics) -> np.ndarray:
    """Rays through pixels, in the camera frame.

    Parameters
    ----------
    pixels : (..., 2) float64, pixels
    model : str
        One of :data:`LENS_MODELS`.
    intrinsics : (4+D,) or (..., 4+D) float64
        As for :func:`project`; leading dimensions broadcast against those of ``pixels``.

    Returns
    -------
    rays_cam : (..., 3) float64, camera frame
        ``(x, y, 1)``: the normalised (undistorted) coordinates with Z = 1, not unit length.
        NaN where the pixel is non-finite or the distortion cannot be inverted there (Newton
        did not converge, or the solution lies beyond the fold of the lens model).
    """
    D = check_model(model)
    k = _check_intrinsics(intrinsics, model)
    q = as_float(pixels, "pixels")
    if q.ndim < 1 or q.shape[-1] != 2:
        raise ShapeError(f"pixels: expected shape (..., 2), got {q.shape}")
    with np.errstate(invalid="ignore", divide="ignore"):
        xt = (q[..., 0] - k[..., 2]) / k[..., 0]
        yt = (q[..., 1] - k[..., 3]) / k[..., 1]
    if D:
        shape = np.broadcast_shapes(xt.shape, k.shape[:-1])
        xt = np.broadcast_to(xt, shape).reshape(-1)
        yt = np.broadcast_to(yt, shape).reshape(-1)
        d = [c if isinstance(c, float) else np.broadcast_to(c, shape).reshape(-1) for c in _coeffs(k, D)]
        x, y = _undistort_newton(xt, yt, d)
        x, y = x.reshape(shape), y.reshape(shape)
    else:
        x, y = xt, yt
    x, y = np.broadcast_arrays(x, y)
    bad = ~(np.isfinite(x) & np.isfinite(y))
    return np.where(bad[..., None], np.nan, np.stack([x, y, np.ones_like(x)], axis=-1))



@dataclass(frozen=True, eq=False)
class Camera:
    """One calibrated camera: lens model, intrinsics and pose.

    Parameters
    ----------
    name : str
        Unique within a rig (non-empty).
    image_size : tuple of int
        ``(width, height)`` in pixels.
    model : str
        One of :data:`LENS_MODELS`.
    intrinsics : (4+D,) float64
        ``fx, fy, cx, cy`` (pixels, fx and fy > 0) then the D distortion terms in OpenCV order.
    rt_cam_world : (6,) float64
        Rodrigues vector (radians) then translation (metres), mapping world points into the
        camera frame.
    info : Mapping
        Extra per-camera fields carried through rig.json (``rms_px``, ``views``, ...).

    Arrays are stored as read-only float64 copies; ``info`` as a read-only mapping.
    Equality compares every field exactly.
    """

    name: str
    image_size: tuple[int, int]
    model: str
    intrinsics: np.ndarray
    rt_cam_world: np.ndarray = field(default_factory=lambda: np.zeros(6))
    info: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise InputError(f"Camera name: expected a non-empty string, got {self.name!r}")
        who = f"camera {self.name!r}"
        try:
            w, h = self.image_size
            ok = all(isinstance(s, (int, np.integer)) and not isinstance(s, bool) and s > 0 for s in (w, h))
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise InputError(f"{who}: image_size must be (width, height) positive integers, got {self.image_size!r}")
        object.__setattr__(self, "image_size", (int(w), int(h)))
        try:
            n = n_intrinsics(self.model)
        except InputError as e:
            raise InputError(f"{who}: {e}") from None
        k = as_float(self.intrinsics, "intrinsics")
        if k.shape != (n,):
            raise ShapeError(f"{who}: intrinsics for model {self.model!r} must have shape ({n},), got {k.shape}")
        if not np.all(np.isfinite(k)):
            raise InputError(f"{who}: intrinsics contain non-finite values: {k.tolist()}")
        if not (k[0] > 0 and k[1] > 0):
            raise InputError(f"{who}: focal lengths fx, fy must be > 0, got {k[0]}, {k[1]}")
        rt = as_float(self.rt_cam_world, "rt_cam_world")
        if rt.shape != (6,):
            raise ShapeError(f"{who}: rt_cam_world must have shape (6,), got {rt.shape}")
        if not np.all(np.isfinite(rt)):
            raise InputError(f"{who}: rt_cam_world contains non-finite values: {rt.tolist()}")
        if not isinstance(self.info, Mapping):
            raise InputError(f"{who}: info must be a mapping, got {type(self.info).__name__}")
        clash = [key for key in self.info if key in CAMERA_FIELDS]
        if clash:
            raise InputError(f"{who}: info may not contain the reserved field(s) {clash}")
        object.__setattr__(self, "intrinsics", _readonly(k))
        object.__setattr__(self, "rt_cam_world", _readonly(rt))
        object.__setattr__(self, "info", MappingProxyType(dict(self.info)))

    # -- value semantics ---------------------------------------------------------------
    def __eq__(self, other) -> bool:
        if not isinstance(other, Camera):
            return NotImplemented
        return (
            self.name == other.name
            and self.image_size == other.image_size
            and self.model == other.model
            and np.array_equal(self.intrinsics, other.intrinsics)
            and np.array_equal(self.rt_cam_world, other.rt_cam_world)
            and dict(self.info) == dict(other.info)
        )

    def __hash__(self) -> int:
        return hash((self.name, self.image_size, self.model, self.intrinsics.tobytes(), self.rt_cam_world.tobytes()))

    def __reduce__(self):  # pickling (dask, multiprocessing) and deepcopy: rebuild through __init__
        return (Camera, (self.name, self.image_size, self.model, self.intrinsics, self.rt_cam_world, dict(self.info)))

    # -- derived quantities --------------------------------------------------------------
    @property
    def n_dist(self) -> int:
        """Number of distortion terms D of the lens model."""
        return LENS_MODELS[self.model]

    @property
    def K(self) -> np.ndarray:
        """(3, 3) float64 camera matrix ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` (pixels)."""
        fx, fy, cx, cy = self.intrinsics[:4]
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])

    @property
    def dist(self) -> np.ndarray:
        """(D,) float64 distortion terms in OpenCV ``distCoeffs`` order (empty for pinhole)."""
        return self.intrinsics[4:].copy()

    @property
    def R_cam_world(self) -> np.ndarray:
        """(3, 3) float64 rotation mapping world directions into the camera frame."""
        return rodrigues_to_matrix(self.rt_cam_world[:3])

    @property
    def rt_world_cam(self) -> np.ndarray:
        """(6,) float64 inverse pose: maps camera-frame points into the world."""
        return invert_rt(self.rt_cam_world)

    @property
    def center_world(self) -> np.ndarray:
        """(3,) float64, metres: the optical centre in the world frame (``-R^T t``)."""
        return self.R_cam_world.T @ (-self.rt_cam_world[3:])

    # -- projection ------------------------------------------------------------------------
    def to_camera(self, points_world) -> np.ndarray:
        """Map world points into the camera frame.

        Parameters
        ----------
        points_world : (..., 3) float64, metres, world frame

        Returns
        -------
        points_cam : (..., 3) float64, metres, camera frame
        """
        p = as_float(points_world, "points_world")
        if p.ndim < 1 or p.shape[-1] != 3:
            raise ShapeError(f"points_world: expected shape (..., 3), got {p.shape}")
        return transform_points(self.rt_cam_world, p)

    def project(self, points_cam) -> np.ndarray:
        """Project camera-frame points: (..., 3) metres -> (..., 2) pixels (see :func:`project`)."""
        return project(points_cam, self.model, self.intrinsics)

    def project_world(self, points_world) -> np.ndarray:
        """Project world points to pixels.

        Parameters
        ----------
        points_world : (..., 3) float64, metres, world frame

        Returns
        -------
        pixels : (..., 2) float64, pixels; NaN behind the camera.
        """
        return project(self.to_camera(points_world), self.model, self.intrinsics)

    def unproject(self, pixels) -> np.ndarray:
        """Camera-frame rays (Z = 1) through pixels: (..., 2) -> (..., 3) (see :func:`unproject`)."""
        return unproject(pixels, self.model, self.intrinsics)

    def rays_world(self, pixels) -> tuple[np.ndarray, np.ndarray]:
        """World-frame rays through pixels.

        Parameters
        ----------
        pixels : (..., 2) float64, pixels

        Returns
        -------
        origin : (3,) float64, metres, world frame (the optical centre)
        directions : (..., 3) float64, unit vectors, world frame (NaN where unproject fails)
        """
        v = self.unproject(pixels)
        v = v / np.linalg.norm(v, axis=-1, keepdims=True)
        return self.center_world, v @ self.R_cam_world  # R^T v for row vectors

    def in_image(self, pixels, margin: float = 0.0) -> np.ndarray:
        """(...,) bool: pixel lies within the image (pixel centres at integers, edges at -0.5).

        Parameters
        ----------
        pixels : (..., 2) float64, pixels
        margin : float, pixels kept clear of the border
        """
        q = as_float(pixels, "pixels")
        if q.ndim < 1 or q.shape[-1] != 2:
            raise ShapeError(f"pixels: expected shape (..., 2), got {q.shape}")
        w, h = self.image_size
        lo = -0.5 + margin
        with np.errstate(invalid="ignore"):
            return (q[..., 0] >= lo) & (q[..., 1] >= lo) & (q[..., 0] <= w - 0.5 - margin) & (q[..., 1] <= h - 0.5 - margin)

    def __repr__(self) -> str:
        k = ", ".join(f"{v:.6g}" for v in self.intrinsics)
        rt = ", ".join(f"{v:.6g}" for v in self.rt_cam_world)
        return f"Camera({self.name!r}, {self.image_size[0]}x{self.image_size[1]}, {self.model}, [{k}], rt_cam_world=[{rt}])"
