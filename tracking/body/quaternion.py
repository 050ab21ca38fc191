"""Unit quaternions in numpy, ``xyzw`` order (w last, as glTF and scipy).

A quaternion ``q = (x, y, z, w)`` with ``|q| = 1`` is the rotation by angle ``a`` about the
unit axis ``n`` when ``(x, y, z) = sin(a/2) n`` and ``w = cos(a/2)``; ``q`` and ``-q`` are the
same rotation. Products follow Hamilton's convention, so ``quat_mul(a, b)`` rotates by ``b``
first, then by ``a`` (like ``R_a @ R_b``). ``quat_rotate(q, v)`` is ``R(q) @ v``.

Every function takes leading batch dimensions and broadcasts them; float64 out; NaN in gives
NaN out (untracked frames stay NaN).

Euler angles: ``order`` is a string of axis letters such as ``"ZYX"``. Intrinsic (the default,
and what BVH channels mean) applies each rotation in the already-rotated frame, so the matrix is
``R = R_{order[0]}(a0) @ R_{order[1]}(a1) @ R_{order[2]}(a2)``; extrinsic applies them about the
fixed axes, ``R = R_{order[2]}(a2) @ R_{order[1]}(a1) @ R_{order[0]}(a0)``. This is scipy's
``Rotation.from_euler`` with upper-case (intrinsic) and lower-case (extrinsic) sequences.
"""

from __future__ import annotations

import numpy as np

from capture.arrays import as_last
from capture.errors import InputError, ShapeError

__all__ = [
    "quat_mul",
    "quat_conj",
    "quat_normalize",
    "quat_to_matrix",
    "matrix_to_quat",
    "quat_rotate",
    "quat_from_axis_angle",
    "quat_to_axis_angle",
    "quat_from_euler",
    "quat_to_euler",
    "quat_canonical",
    "quat_slerp",
    "quat_identity",
    "check_euler_order",
]

_AXIS = {"X": 0, "Y": 1, "Z": 2}
# Half-angle sine (of the middle angle's distance to a lock) below which quat_to_euler treats the
# angles as gimbal-locked.
_GIMBAL_TOL = 1e-12


def quat_identity(shape: tuple[int, ...] = ()) -> np.ndarray:
    """Identity rotations.

    Returns
    -------
    q : (*shape, 4) float64, xyzw
    """
    q = np.zeros(tuple(shape) + (4,))
    q[..., 3] = 1.0
    return q


def quat_mul(a, b) -> np.ndarray:
    """Hamilton product ``a * b`` (rotate by ``b``, then by ``a``).

    Parameters
    ----------
    a, b : (..., 4) float64, xyzw
        Broadcast against each other.

    Returns
    -------
    (..., 4) float64, xyzw
    """
    a = as_last(a, 4, "a")
    b = as_last(b, 4, "b")
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def quat_conj(q) -> np.ndarray:
    """Conjugate ``(-x, -y, -z, w)``: the inverse rotation of a unit quaternion.

    Parameters
    ----------
    q : (..., 4) float64, xyzw

    Returns
    -------
    (..., 4) float64, xyzw
    """
    q = as_last(q, 4, "q")
    return q * np.array([-1.0, -1.0, -1.0, 1.0])


def quat_normalize(q) -> np.ndarray:
    """Scale quaternions to unit norm.

    Parameters
    ----------
    q : (..., 4) float64, xyzw
        A zero quaternion gives NaN (it is no rotation), never a fake identity.

    Returns
    -------
    (..., 4) float64, xyzw, unit norm
    """
    q = as_last(q, 4, "q")
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, q / np.where(n > 0, n, 1.0), np.nan)


def quat_canonical(q) -> np.ndarray:
    """The sign of ``q`` with ``w >= 0`` (ties broken by the first non-zero of x, y, z).

    Parameters
    ----------
    q : (..., 4) float64, xyzw

    Returns
    -------
    (..., 4) float64, xyzw; the same rotation
    """
    q = as_last(q, 4, "q")
    key = q[..., 3].copy()
    for i in (0, 1, 2):
        key = np.where(key == 0, q[..., i], key)
    return np.where((key < 0)[..., None], -q, q)


def quat_to_matrix(q) -> np.ndarray:
    """Rotation matrices of unit quaternions.

    Parameters
    ----------
    q : (..., 4) float64, xyzw
        Normalised inside (so slightly non-unit input still gives an orthonormal matrix).

    Returns
    -------
    R : (..., 3, 3) float64, ``v' = R @ v``
    """
    q = quat_normalize(q)
    x, y, z, w = np.moveaxis(q, -1, 0)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    return np.stack(
        [
            np.stack([1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy)], -1),
            np.stack([2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx)], -1),
            np.stack([2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy)], -1),
        ],
        axis=-2,
    )


def matrix_to_quat(R) -> np.ndarray:
    """Unit quaternions of rotation matrices (Shepperd's method: stable for every angle).

    Parameters
    ----------
    R : (..., 3, 3) float64
        Rotation matrices (orthonormal, det +1).

    Returns
    -------
    q : (..., 4) float64, xyzw, unit norm, ``w >= 0``
    """
    try:
        R = np.asarray(R, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ShapeError(f"R: expected a numeric array of shape (..., 3, 3) ({e})") from None
    if R.ndim < 2 or R.shape[-2:] != (3, 3):
        raise ShapeError(f"R: expected shape (..., 3, 3), got {R.shape}")
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    tr = m00 + m11 + m22
    # Four candidate formulas; each is exact, pick the one with the largest divisor.
    cand = np.stack(
        [
            np.stack([1 + m00 - m11 - m22, R[..., 0, 1] + R[..., 1, 0], R[..., 0, 2] + R[..., 2, 0], R[..., 2, 1] - R[..., 1, 2]], -1),
            np.stack([R[..., 0, 1] + R[..., 1, 0], 1 - m00 + m11 - m22, R[..., 1, 2] + R[..., 2, 1], R[..., 0, 2] - R[..., 2, 0]], -1),
            np.stack([R[..., 0, 2] + R[..., 2, 0], R[..., 1, 2] + R[..., 2, 1], 1 - m00 - m11 + m22, R[..., 1, 0] - R[..., 0, 1]], -1),
            np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1], 1 + tr], -1),
        ],
        axis=-2,
    )  # (..., 4 candidates, 4 components); candidate k has 4 q_k^2 at component k
    diag = np.stack([m00, m11, m22, tr], -1)
    best = np.argmax(diag, axis=-1)
    # NaN input: argmax gives 0 and the NaNs propagate through the candidate.
    q = np.take_along_axis(cand, best[..., None, None], axis=-2)[..., 0, :]
    q = quat_normalize(q)
    return quat_canonical(q)


def quat_rotate(q, v) -> np.ndarray:
    """Rotate vectors: ``R(q) @ v``.

    Parameters
    ----------
    q : (..., 4) float64, xyzw, unit
    v : (..., 3) float64
        Broadcast against ``q``'s batch dimensions.

    Returns
    -------
    (..., 3) float64
    """
    q = as_last(q, 4, "q")
    v = as_last(v, 3, "v")
    u = q[..., :3]
    w = q[..., 3:4]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def quat_from_axis_angle(axis, angle) -> np.ndarray:
    """Rotation by ``angle`` about ``axis``.

    Parameters
    ----------
    axis : (..., 3) float64
        Normalised inside; a zero axis gives NaN unless the angle is zero (then identity).
    angle : (...) float64, radians
        Broadcast against ``axis[..., 0]``.

    Returns
    -------
    (..., 4) float64, xyzw
    """
    axis = as_last(axis, 3, "axis")
    angle = np.asarray(angle, dtype=np.float64)
    n = np.linalg.norm(axis, axis=-1, keepdims=True)
    half = 0.5 * angle[..., None]
    with np.errstate(invalid="ignore", divide="ignore"):
        u = axis / n
    s = np.sin(half)
    u = np.where(s == 0, 0.0, u)  # zero angle: any axis, identity
    xyz = u * s
    w = np.broadcast_to(np.cos(half), xyz[..., :1].shape)
    return np.concatenate([xyz, w], axis=-1)


def quat_to_axis_angle(q) -> tuple[np.ndarray, np.ndarray]:
    """Axis and angle of unit quaternions.

    Parameters
    ----------
    q : (..., 4) float64, xyzw

    Returns
    -------
    axis : (..., 3) float64, unit (``(1, 0, 0)`` for the identity)
    angle : (...) float64, radians in [0, pi]
    """
    q = quat_canonical(quat_normalize(q))
    s = np.linalg.norm(q[..., :3], axis=-1)
    angle = 2.0 * np.arctan2(s, q[..., 3])
    with np.errstate(invalid="ignore", divide="ignore"):
        axis = np.where((s > 0)[..., None], q[..., :3] / np.where(s > 0, s, 1.0)[..., None], [1.0, 0.0, 0.0])
    return axis, angle


def check_euler_order(order: str) -> str:
    """Return ``order`` upper-cased after checking it is 1 to 3 letters of X, Y, Z with no
    letter repeated back to back (``"ZYX"``, ``"ZXZ"``, ``"Y"`` are fine; ``"ZZX"`` is not)."""
    if not isinstance(order, str):
        raise InputError(f"Euler order must be a string such as 'ZYX', got {order!r}")
    o = order.upper()
    if not 1 <= len(o) <= 3 or any(c not in _AXIS for c in o) or any(o[i] == o[i + 1] for i in range(len(o) - 1)):
        raise InputError(
            f"Euler order {order!r}: use 1 to 3 of the letters X, Y, Z with no axis twice in a row (e.g. 'ZYX', 'XYZ', 'ZXZ')"
        )
    return o


def _elementary(axis: int, angle: np.ndarray) -> np.ndarray:
    q = np.zeros(angle.shape + (4,))
    q[..., axis] = np.sin(0.5 * angle)
    q[..., 3] = np.cos(0.5 * angle)
    return q


def quat_from_euler(angles_rad, order: str, intrinsic: bool = True) -> np.ndarray:
    """Quaternions from Euler angles.

    Parameters
    ----------
    angles_rad : (..., len(order)) float64, radians
        One angle per letter of ``order``, in that order.
    order : str
        1 to 3 axis letters, e.g. ``"ZYX"`` (see the module docstring for the convention).
    intrinsic : bool
        True (default, BVH's meaning): ``R = R_o0 @ R_o1 @ R_o2``; False: ``R = R_o2 @ R_o1 @ R_o0``.

    Returns
    -------
    q : (..., 4) float64, xyzw
    """
    o = check_euler_order(order)
    a = as_last(angles_rad, len(o), "angles_rad")
    q = _elementary(_AXIS[o[0]], a[..., 0])
    for i in range(1, len(o)):
        e = _elementary(_AXIS[o[i]], a[..., i])
        q = quat_mul(q, e) if intrinsic else quat_mul(e, q)
    return q


def quat_to_euler(q, order: str, intrinsic: bool = True) -> np.ndarray:
    """Euler angles of unit quaternions for a 3-axis ``order`` (inverse of :func:`quat_from_euler`).

    Uses the direct quaternion method of Bernardes and Viollet (PLoS ONE 2022), accurate for every
    angle including the gimbal neighbourhood: there the split between the first and third angles is
    ill-conditioned but the rotation they make is reproduced to rounding error. At gimbal lock
    (the middle angle within about 1e-12 rad of it) the third returned angle is set to 0 and the
    rotation is reproduced within 3e-12 rad.

    Parameters
    ----------
    q : (..., 4) float64, xyzw
    order : str
        Three letters, Tait-Bryan (``"ZYX"``) or proper Euler (``"ZXZ"``).
    intrinsic : bool
        As in :func:`quat_from_euler`.

    Returns
    -------
    angles_rad : (..., 3) float64, radians; first and third in [-pi, pi], the middle in
        [-pi/2, pi/2] (Tait-Bryan) or [0, pi] (proper Euler).
    """
    o = check_euler_order(order)
    if len(o) != 3:
        raise InputError(f"quat_to_euler needs a 3-axis order, got {order!r}")
    q = quat_normalize(q)
    seq = o if not intrinsic else o[::-1]  # work in the extrinsic sequence
    i, j, k = (_AXIS[c] for c in seq)
    proper = i == k
    if proper:
        k = 3 - i - j
    sign = (i - j) * (j - k) * (k - i) // 2  # +1 even permutation, -1 odd
    qw, qi, qj, qk = q[..., 3], q[..., i], q[..., j], q[..., k] * sign
    if proper:
        a, b, c, d = qw, qi, qj, qk
    else:
        a, b, c, d = qw - qj, qi + qk, qj + qw, qk - qi
    cd = np.hypot(c, d)
    ab = np.hypot(a, b)
    mid = 2.0 * np.arctan2(cd, ab)
    half_sum = np.arctan2(b, a)
    half_diff = np.arctan2(d, c)
    first = half_sum - half_diff
    third = half_sum + half_diff
    # Gimbal lock: only first + third (middle 0) or third - first (middle pi) is defined. The
    # returned third angle is set to 0 (for intrinsic angles that is the first extrinsic one, as
    # they are reversed below). Within _GIMBAL_TOL of the lock the split is pure rounding noise,
    # so it is treated as locked too (a rotation error below 3e-12 rad), which makes
    # angles -> quaternion -> angles stable there (e.g. BVH files with a middle channel of 90.0).
    lock0 = cd <= _GIMBAL_TOL
    lockpi = ab <= _GIMBAL_TOL
    lock = lock0 | lockpi
    if intrinsic:
        third = np.where(lock0, 2.0 * half_sum, np.where(lockpi, 2.0 * half_diff, third))
        first = np.where(lock, 0.0, first)
    else:
        first = np.where(lock0, 2.0 * half_sum, np.where(lockpi, -2.0 * half_diff, first))
        third = np.where(lock, 0.0, third)
    if not proper:
        third = third * sign
        mid = mid - np.pi / 2
    if intrinsic:
        first, third = third, first
    out = np.stack([first, mid, third], axis=-1)
    out = np.where(out > np.pi, out - 2 * np.pi, out)
    out = np.where(out < -np.pi, out + 2 * np.pi, out)
    return out


def quat_slerp(q0, q1, t) -> np.ndarray:
    """Spherical linear interpolation along the shorter arc.

    Parameters
    ----------
    q0, q1 : (..., 4) float64, xyzw, unit
    t : (...) float64
        0 gives ``q0``, 1 gives ``q1`` (or ``-q1``).

    Returns
    -------
    (..., 4) float64, xyzw, unit
    """
    q0 = quat_normalize(q0)
    q1 = quat_normalize(q1)
    t = np.asarray(t, dtype=np.float64)[..., None]
    d = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(d < 0, -q1, q1)
    d = np.abs(d)
    theta = np.arccos(np.clip(d, -1.0, 1.0))
    s = np.sin(theta)
    near = s < 1e-8
    with np.errstate(invalid="ignore", divide="ignore"):
        w0 = np.where(near, 1.0 - t, np.sin((1.0 - t) * theta) / np.where(near, 1.0, s))
        w1 = np.where(near, t, np.sin(t * theta) / np.where(near, 1.0, s))
    return quat_normalize(w0 * q0 + w1 * q1)
