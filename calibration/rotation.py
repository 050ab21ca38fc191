"""Rotations and rigid transforms as Rodrigues vectors (numpy, float64, vectorised).

A rigid transform ``rt_a_b`` is a ``(6,)`` array: the Rodrigues (axis times angle, radians)
vector ``r`` then the translation ``t`` (metres). It maps a point in frame ``b`` into frame ``a``:
``p_a = R(r) @ p_b + t``. This is OpenCV's ``rvec, tvec`` and mrcal's ``rt`` layout.
``T_a_b`` is the same transform as a ``(4, 4)`` homogeneous matrix.

All functions accept leading batch dimensions (``(..., 3)``, ``(..., 6)``) and broadcast them.
NaN inputs give NaN outputs.
"""

from __future__ import annotations

import numpy as np

from capture.arrays import as_last, as_matrix
from capture.errors import ShapeError

__all__ = [
    "rodrigues_to_matrix",
    "matrix_to_rodrigues",
    "rt_to_T",
    "T_to_rt",
    "compose_rt",
    "invert_rt",
    "transform_points",
    "rt_to_R_t",
]

# Below this angle (radians) sin(x)/x and (1-cos x)/x^2 use their Taylor series; the
# truncation error there is ~x^6/5040 < 1e-30, far below float64 resolution.
_SMALL_ANGLE = 1e-4


def rodrigues_to_matrix(r) -> np.ndarray:
    """Rotation matrices from Rodrigues vectors.

    Parameters
    ----------
    r : (..., 3) float64, radians
        Axis times angle.

    Returns
    -------
    R : (..., 3, 3) float64
        ``R = I + sin(a)/a [r]x + (1 - cos a)/a^2 [r]x^2`` with ``a = |r|`` (equals ``cv2.Rodrigues``).
    """
    r = as_last(r, 3, "r")
    theta2 = np.sum(r * r, axis=-1)
    theta = np.sqrt(theta2)
    small = theta < _SMALL_ANGLE
    safe = np.where(small, 1.0, theta)
    with np.errstate(invalid="ignore", divide="ignore"):
        a = np.where(small, 1.0 - theta2 / 6.0 + theta2 * theta2 / 120.0, np.sin(safe) / safe)
        b = np.where(small, 0.5 - theta2 / 24.0 + theta2 * theta2 / 720.0, (1.0 - np.cos(safe)) / (safe * safe))
    x, y, z = r[..., 0], r[..., 1], r[..., 2]
    zero = np.zeros_like(x)
    K = np.stack(
        [np.stack([zero, -z, y], -1), np.stack([z, zero, -x], -1), np.stack([-y, x, zero], -1)],
        axis=-2,
    )
    eye = np.broadcast_to(np.eye(3), K.shape)
    return eye + a[..., None, None] * K + b[..., None, None] * (K @ K)


def matrix_to_rodrigues(R) -> np.ndarray:
    """Rodrigues vectors from rotation matrices (robust at 0 and near pi).

    Parameters
    ----------
    R : (..., 3, 3) float64
        Rotation matrices (orthonormal, det +1; small deviations are tolerated, the
        nearest rotation through the quaternion is used).

    Returns
    -------
    r : (..., 3) float64, radians
        Axis times angle with angle in [0, pi].
    """
    R = as_matrix(R, "R")
    # Shepperd's method: pick the largest of 4 candidate quaternion components for stability.
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    tr = m00 + m11 + m22
    cand = np.stack([tr, m00, m11, m22], axis=-1)
    with np.errstate(invalid="ignore"):
        pick = np.argmax(np.where(np.isnan(cand), -np.inf, cand), axis=-1)
    q = np.empty(R.shape[:-2] + (4,))  # w, x, y, z
    # case 0: w largest
    s0 = np.sqrt(np.maximum(1.0 + tr, 0.0)) * 2.0
    s1 = np.sqrt(np.maximum(1.0 + m00 - m11 - m22, 0.0)) * 2.0
    s2 = np.sqrt(np.maximum(1.0 + m11 - m00 - m22, 0.0)) * 2.0
    s3 = np.sqrt(np.maximum(1.0 + m22 - m00 - m11, 0.0)) * 2.0
    with np.errstate(invalid="ignore", divide="ignore"):
        q0 = np.stack(
            [0.25 * s0, (R[..., 2, 1] - R[..., 1, 2]) / s0, (R[..., 0, 2] - R[..., 2, 0]) / s0, (R[..., 1, 0] - R[..., 0, 1]) / s0],
            -1,
        )
        q1 = np.stack(
            [(R[..., 2, 1] - R[..., 1, 2]) / s1, 0.25 * s1, (R[..., 0, 1] + R[..., 1, 0]) / s1, (R[..., 0, 2] + R[..., 2, 0]) / s1],
            -1,
        )
        q2 = np.stack(
            [(R[..., 0, 2] - R[..., 2, 0]) / s2, (R[..., 0, 1] + R[..., 1, 0]) / s2, 0.25 * s2, (R[..., 1, 2] + R[..., 2, 1]) / s2],
            -1,
        )
        q3 = np.stack(
            [(R[..., 1, 0] - R[..., 0, 1]) / s3, (R[..., 0, 2] + R[..., 2, 0]) / s3, (R[..., 1, 2] + R[..., 2, 1]) / s3, 0.25 * s3],
            -1,
        )
    q = np.where((pick == 0)[..., None], q0, np.where((pick == 1)[..., None], q1, np.where((pick == 2)[..., None], q2, q3)))
    # canonical sign: w >= 0 so that the angle is in [0, pi]
    q = np.where((q[..., :1] < 0), -q, q)
    w = q[..., 0]
    v = q[..., 1:]
    vn = np.sqrt(np.sum(v * v, axis=-1))
    angle = 2.0 * np.arctan2(vn, w)
    small = vn < 1e-12
    with np.errstate(invalid="ignore", divide="ignore"):
        # angle/vn -> 2/w as vn -> 0 (w -> 1)
        scale = np.where(small, 2.0 / np.where(small, w, 1.0), angle / np.where(small, 1.0, vn))
    out = scale[..., None] * v
    nan = np.isnan(R).any(axis=(-1, -2))
    return np.where(nan[..., None], np.nan, out)


def rt_to_R_t(rt) -> tuple[np.ndarray, np.ndarray]:
    """Split ``rt`` into rotation matrix and translation.

    Parameters
    ----------
    rt : (..., 6) float64
        Rodrigues vector (radians) then translation (metres).

    Returns
    -------
    R : (..., 3, 3) float64
    t : (..., 3) float64, metres
    """
    rt = as_last(rt, 6, "rt")
    return rodrigues_to_matrix(rt[..., :3]), rt[..., 3:].copy()


def rt_to_T(rt) -> np.ndarray:
    """Homogeneous matrices from ``rt`` transforms.

    Parameters
    ----------
    rt : (..., 6) float64
        ``rt_a_b``: Rodrigues vector (radians) then translation (metres).

    Returns
    -------
    T : (..., 4, 4) float64
        ``T_a_b`` with ``T[..., :3, :3] = R``, ``T[..., :3, 3] = t``, last row ``0 0 0 1``.
    """
    R, t = rt_to_R_t(rt)
    T = np.zeros(R.shape[:-2] + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def T_to_rt(T) -> np.ndarray:
    """``rt`` transforms from homogeneous matrices.

    Parameters
    ----------
    T : (..., 4, 4) float64
        ``T_a_b``; the last row is ignored.

    Returns
    -------
    rt : (..., 6) float64
        ``rt_a_b``: Rodrigues vector (radians) then translation (metres).
    """
    try:
        T = np.asarray(T, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ShapeError(f"T: expected a numeric array of shape (..., 4, 4) ({e})") from None
    if T.ndim < 2 or T.shape[-2:] != (4, 4):
        raise ShapeError(f"T: expected shape (..., 4, 4), got {T.shape}")
    return np.concatenate([matrix_to_rodrigues(T[..., :3, :3]), T[..., :3, 3]], axis=-1)


def compose_rt(rt_a_b, rt_b_c) -> np.ndarray:
    """Compose two transforms: ``rt_a_c = rt_a_b o rt_b_c``.

    Parameters
    ----------
    rt_a_b : (..., 6) float64
        Maps frame b into frame a.
    rt_b_c : (..., 6) float64
        Maps frame c into frame b. Leading dimensions broadcast.

    Returns
    -------
    rt_a_c : (..., 6) float64
        Maps frame c into frame a: ``R_ac = R_ab R_bc``, ``t_ac = R_ab t_bc + t_ab``.
    """
    R_ab, t_ab = rt_to_R_t(as_last(rt_a_b, 6, "rt_a_b"))
    R_bc, t_bc = rt_to_R_t(as_last(rt_b_c, 6, "rt_b_c"))
    R_ac = R_ab @ R_bc
    t_ac = (R_ab @ t_bc[..., None])[..., 0] + t_ab
    return np.concatenate([matrix_to_rodrigues(R_ac), t_ac], axis=-1)


def invert_rt(rt_a_b) -> np.ndarray:
    """Inverse transform.

    Parameters
    ----------
    rt_a_b : (..., 6) float64
        Maps frame b into frame a.

    Returns
    -------
    rt_b_a : (..., 6) float64
        ``r_ba = -r_ab``, ``t_ba = -R_ab^T t_ab``.
    """
    R, t = rt_to_R_t(as_last(rt_a_b, 6, "rt_a_b"))
    rt_a_b = np.asarray(rt_a_b, dtype=np.float64)
    t_ba = -(np.swapaxes(R, -1, -2) @ t[..., None])[..., 0]
    return np.concatenate([-rt_a_b[..., :3], t_ba], axis=-1)


def transform_points(rt_a_b, points_b) -> np.ndarray:
    """Map points from frame b into frame a.

    Parameters
    ----------
    rt_a_b : (6,) or (..., 6) float64
        Rodrigues vector (radians) then translation (metres); leading dimensions broadcast
        against those of ``points_b``.
    points_b : (..., 3) float64, metres, frame b

    Returns
    -------
    points_a : (..., 3) float64, metres, frame a
        ``R @ p + t``.
    """
    R, t = rt_to_R_t(as_last(rt_a_b, 6, "rt_a_b"))
    p = as_last(points_b, 3, "points_b")
    return (R @ p[..., None])[..., 0] + t
