"""Camera projection of the model's texture samples, with analytic Jacobians.

For a camera (``X_cam = R_c X_world + t_c``, OpenCV lens model) and a head pose
(``X_world = R (scale P) + t``, :class:`~tracking.face.tracker.geometry.HeadPose`), a sample at
model position ``P`` lands on pixel ``u(P)``. :func:`project_samples` returns the pixels and the
Jacobian of the pixels with respect to

- the pose increment ``(d_rot, d_t)`` (world-frame axis-angle about the model origin, radians,
  and translation, metres: :meth:`HeadPose.updated`), and
- any number of model-frame directions ``D_k (N, 3)`` (model units per unit of the parameter):
  an animation or shape unit's deltas at the samples, or the points themselves for ``log scale``.

The chain is ``du/dX_cam`` (pinhole plus the lens distortion's own 2 x 2 Jacobian,
:func:`calibration.camera.distort_normalized_jacobian`) times ``dX_cam/dparam``:
``R_c (e_k x (X_world - t))`` for rotation, ``R_c e_k`` for translation, ``R_c R scale D_k``
for a direction. Everything is numpy on (N,)-long arrays: a frame's few thousand samples cost a
few tens of microseconds per operation.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from calibration.camera import Camera, distort_normalized, distort_normalized_jacobian
from capture.errors import ShapeError
from tracking.face.tracker.geometry import HeadPose

__all__ = ["CameraArrays", "camera_arrays", "project_samples", "project_points", "Projection", "facing", "intensity_jacobian"]


@dataclass(frozen=True)
class CameraArrays:
    """A camera's projection constants as plain arrays and floats (for the hot loop)."""

    name: str
    R: np.ndarray  # (3, 3) R_cam_world
    t: np.ndarray  # (3,) metres
    fx: float
    fy: float
    cx: float
    cy: float
    dist: tuple  # the 12 OpenCV coefficients as Python floats (zeros skipped by the distortion code)
    has_distortion: bool
    size: tuple[int, int]


@functools.lru_cache(maxsize=64)
def camera_arrays(camera: Camera) -> CameraArrays:
    """The constants of :func:`project_samples` for a camera (cached per camera)."""
    k = [float(x) for x in camera.intrinsics]
    d = tuple(k[4 + i] if 4 + i < len(k) else 0.0 for i in range(12))
    R = np.array(camera.R_cam_world)
    return CameraArrays(camera.name, R, np.array(camera.rt_cam_world[3:]), k[0], k[1], k[2], k[3], d,
                        any(c != 0.0 for c in d), tuple(camera.image_size))


@dataclass(frozen=True)
class Projection:
    """Samples projected into one camera.

    Attributes
    ----------
    px : (N, 2) float64, pixels (NaN behind the camera)
    J : (N, 2, P) float64 or None
        d px / d params: 6 pose columns (d_rot, d_t) when asked for, then one per direction.
    X_cam : (N, 3) float64, metres, camera frame
    """

    px: np.ndarray
    J: np.ndarray | None
    X_cam: np.ndarray


def _normalised(cam: CameraArrays, X: np.ndarray):
    """Normalised coordinates of camera-frame points, 1/Z (NaN behind the camera), the distorted
    coordinates and the distortion's 2 x 2 Jacobian (identity without distortion)."""
    Z = X[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        iz = np.where(Z > 0, 1.0 / Z, np.nan)
    x = X[:, 0] * iz
    y = X[:, 1] * iz
    if cam.has_distortion:
        xd, yd, j00, j01, j10, j11 = distort_normalized_jacobian(x, y, cam.dist)
        return x, y, iz, xd, yd, j00, j01, j10, j11
    return x, y, iz, x, y, 1.0, 0.0, 0.0, 1.0


def project_samples(cam: CameraArrays, pose: HeadPose, scale: float, points: np.ndarray, directions=None, *,
                    pose_columns: bool = True, jacobian: bool = True) -> Projection:
    """Project model-frame sample points into a camera, with the Jacobian of the pixels.

    Parameters
    ----------
    cam : CameraArrays (:func:`camera_arrays`)
    pose : HeadPose
    scale : float, metres per model unit
    points : (N, 3) float64, model units, model frame
    directions : (K, N, 3) float64, optional
        Model-frame displacement per unit of each extra parameter (model units).
    pose_columns : bool
        Put the 6 pose columns first.
    jacobian : bool
        False: pixels only.

    Returns
    -------
    Projection
    """
    P = np.asarray(points, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3:
        raise ShapeError(f"project_samples: points must be (N, 3), got {P.shape}")
    M = (cam.R @ pose.R) * float(scale)
    c0 = cam.R @ pose.t + cam.t
    Q = P @ M.T  # (N, 3): X_cam - c0
    X = Q + c0
    x, y, iz, xd, yd, j00, j01, j10, j11 = _normalised(cam, X)
    px = np.stack([cam.fx * xd + cam.cx, cam.fy * yd + cam.cy], axis=1)
    if not jacobian:
        return Projection(px, None, X)
    n = P.shape[0]
    Jp = np.empty((n, 2, 3))
    Jp[:, 0, 0] = cam.fx * j00 * iz
    Jp[:, 0, 1] = cam.fx * j01 * iz
    Jp[:, 0, 2] = -cam.fx * (j00 * x + j01 * y) * iz
    Jp[:, 1, 0] = cam.fy * j10 * iz
    Jp[:, 1, 1] = cam.fy * j11 * iz
    Jp[:, 1, 2] = -cam.fy * (j10 * x + j11 * y) * iz
    cols = []
    if pose_columns:
        # rotation about world axis k: R_c (e_k x Q_world) = (R_c e_k) x Q (Q in camera axes)
        for k in range(3):
            cols.append(np.cross(cam.R[:, k], Q))
        for k in range(3):
            cols.append(np.broadcast_to(cam.R[:, k], (n, 3)))
    if directions is not None:
        D = np.asarray(directions, dtype=np.float64)
        if D.ndim != 3 or D.shape[1:] != P.shape:
            raise ShapeError(f"project_samples: directions must be (K, {n}, 3), got {D.shape}")
        Dc = D @ M.T  # (K, N, 3)
        cols.extend(Dc)
    if not cols:
        return Projection(px, np.zeros((n, 2, 0)), X)
    C = np.stack(cols, axis=2)  # (N, 3, P)
    J = np.matmul(Jp, C)
    return Projection(px, J, X)


def project_points(cam: CameraArrays, pose: HeadPose, scale: float, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels and camera-frame positions of model-frame points (the fit's hot path, no checks).

    Parameters
    ----------
    cam, pose, scale, points
        As :func:`project_samples`.

    Returns
    -------
    px : (N, 2) float64, pixels (meaningless where ``X_cam[:, 2] <= 0``: test that)
    X_cam : (N, 3) float64, metres
    """
    M = (cam.R @ pose.R) * float(scale)
    X = points @ M.T
    X += cam.R @ pose.t + cam.t
    iz = 1.0 / np.maximum(X[:, 2], 1e-9)
    x = X[:, 0] * iz
    y = X[:, 1] * iz
    if cam.has_distortion:
        x, y = distort_normalized(x, y, cam.dist)
    px = np.empty((X.shape[0], 2))
    px[:, 0] = cam.fx * x + cam.cx
    px[:, 1] = cam.fy * y + cam.cy
    return px, X


def intensity_jacobian(cam: CameraArrays, pose: HeadPose, scale: float, points: np.ndarray, directions: np.ndarray,
                       X_cam: np.ndarray, grad: np.ndarray) -> np.ndarray:
    """The Jacobian of image intensities at the projected samples, ``grad . d px / d params``.

    The same parameters as :func:`project_samples` (6 pose columns, then one per direction), but
    contracted with the image gradient before the chain is expanded, which is what the fit needs
    and several times cheaper than forming ``d px / d params``: with ``u = dI / dX_cam``, rotation
    about world axis k gives ``(Q x u) . R_c e_k`` (``Q = X_cam - R_c t - t_c``), translation
    ``u . R_c e_k`` and a direction ``(u M) . D_k`` (``M = R_c R scale``).

    Parameters
    ----------
    cam, pose, scale, points, directions
        As :func:`project_samples` (``directions`` (K, N, 3) may have K = 0).
    X_cam : (N, 3) float64, metres: :attr:`Projection.X_cam` of the same call
    grad : (N, 2) float64: the image gradient d I / d (u, v) at the projections

    Returns
    -------
    (N, 6 + K) float64
    """
    M = (cam.R @ pose.R) * float(scale)
    Q = X_cam - (cam.R @ pose.t + cam.t)
    x, y, iz, _, _, j00, j01, j10, j11 = _normalised(cam, X_cam)
    gu = grad[:, 0] * cam.fx * iz
    gv = grad[:, 1] * cam.fy * iz
    u = np.empty_like(X_cam)
    u[:, 0] = gu * j00 + gv * j10
    u[:, 1] = gu * j01 + gv * j11
    u[:, 2] = -(u[:, 0] * x + u[:, 1] * y)
    D = np.asarray(directions, dtype=np.float64)
    out = np.empty((X_cam.shape[0], 6 + D.shape[0]))
    qxu = np.empty_like(Q)  # Q x u, written out (np.cross costs more than the arithmetic here)
    qxu[:, 0] = Q[:, 1] * u[:, 2] - Q[:, 2] * u[:, 1]
    qxu[:, 1] = Q[:, 2] * u[:, 0] - Q[:, 0] * u[:, 2]
    qxu[:, 2] = Q[:, 0] * u[:, 1] - Q[:, 1] * u[:, 0]
    out[:, 0:3] = qxu @ cam.R
    out[:, 3:6] = u @ cam.R
    if D.shape[0]:
        um = u @ M
        out[:, 6:] = np.einsum("knj,nj->nk", D, um)
    return out


def facing(cam: CameraArrays, pose: HeadPose, normals: np.ndarray, X_cam: np.ndarray) -> np.ndarray:
    """Cosine between each sample's outward normal and the direction to the camera.

    Parameters
    ----------
    cam : CameraArrays
    pose : HeadPose
    normals : (N, 3) float64, unit, model frame
    X_cam : (N, 3) float64, metres, the samples in the camera frame

    Returns
    -------
    (N,) float64 in [-1, 1]: positive where the surface faces the camera
    """
    n_c = np.asarray(normals, dtype=np.float64) @ (cam.R @ pose.R).T
    return -np.einsum("ij,ij->i", n_c, X_cam) / np.sqrt(np.einsum("ij,ij->i", X_cam, X_cam))
