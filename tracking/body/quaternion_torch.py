"""Unit quaternions in torch, ``xyzw`` order: differentiable twins of :mod:`tracking.body.quaternion`.

Same conventions as the numpy module (Hamilton product, ``quat_mul(a, b)`` = rotate by ``b`` then
``a``; intrinsic Euler ``R = R_o0 R_o1 R_o2``). Any float dtype and device; leading batch dimensions
broadcast. Kornia is used where it has the operation (matrix conversions, axis-angle,
normalisation); kornia stores quaternions ``wxyz``, so we convert at the edge with
:func:`xyzw_to_wxyz` / :func:`wxyz_to_xyzw`.
"""

from __future__ import annotations

import torch
from kornia.geometry.conversions import (
    axis_angle_to_quaternion,
    normalize_quaternion,
    quaternion_to_rotation_matrix,
    rotation_matrix_to_quaternion,
)

from capture.errors import ShapeError
from tracking.body.quaternion import check_euler_order

__all__ = [
    "xyzw_to_wxyz",
    "wxyz_to_xyzw",
    "quat_mul",
    "quat_conj",
    "quat_normalize",
    "quat_to_matrix",
    "matrix_to_quat",
    "quat_rotate",
    "quat_from_axis_angle",
    "quat_from_euler",
]

_AXIS = {"X": 0, "Y": 1, "Z": 2}


def _check(t: torch.Tensor, n: int, name: str) -> torch.Tensor:
    if not isinstance(t, torch.Tensor):
        raise ShapeError(f"{name}: expected a torch.Tensor of shape (..., {n}), got {type(t).__name__}")
    if t.ndim < 1 or t.shape[-1] != n:
        raise ShapeError(f"{name}: expected shape (..., {n}), got {tuple(t.shape)}")
    return t


def xyzw_to_wxyz(q: torch.Tensor) -> torch.Tensor:
    """Reorder ``(..., 4)`` xyzw to kornia's wxyz."""
    return torch.cat([q[..., 3:4], q[..., :3]], dim=-1)


def wxyz_to_xyzw(q: torch.Tensor) -> torch.Tensor:
    """Reorder ``(..., 4)`` wxyz to xyzw."""
    return torch.cat([q[..., 1:4], q[..., 0:1]], dim=-1)


def quat_mul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product ``a * b``.

    Parameters
    ----------
    a, b : Tensor (..., 4), xyzw

    Returns
    -------
    Tensor (..., 4), xyzw
    """
    _check(a, 4, "a")
    _check(b, 4, "b")
    ax, ay, az, aw = a.unbind(-1)
    bx, by, bz, bw = b.unbind(-1)
    return torch.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        dim=-1,
    )


def quat_conj(q: torch.Tensor) -> torch.Tensor:
    """Conjugate ``(-x, -y, -z, w)`` of ``(..., 4)`` xyzw quaternions."""
    _check(q, 4, "q")
    return torch.cat([-q[..., :3], q[..., 3:4]], dim=-1)


def quat_normalize(q: torch.Tensor) -> torch.Tensor:
    """Unit quaternions (kornia's ``normalize_quaternion``; a zero quaternion stays zero).

    Parameters
    ----------
    q : Tensor (..., 4), xyzw

    Returns
    -------
    Tensor (..., 4), xyzw
    """
    _check(q, 4, "q")
    return normalize_quaternion(q)


def quat_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """Rotation matrices of (normalised inside) quaternions.

    Parameters
    ----------
    q : Tensor (..., 4), xyzw

    Returns
    -------
    R : Tensor (..., 3, 3), ``v' = R @ v``
    """
    _check(q, 4, "q")
    return quaternion_to_rotation_matrix(xyzw_to_wxyz(q))


def matrix_to_quat(R: torch.Tensor) -> torch.Tensor:
    """Quaternions of rotation matrices, sign chosen with ``w >= 0``.

    Parameters
    ----------
    R : Tensor (..., 3, 3)

    Returns
    -------
    q : Tensor (..., 4), xyzw
    """
    if not isinstance(R, torch.Tensor) or R.ndim < 2 or tuple(R.shape[-2:]) != (3, 3):
        raise ShapeError(f"R: expected a torch.Tensor of shape (..., 3, 3), got {getattr(R, 'shape', type(R))}")
    q = wxyz_to_xyzw(rotation_matrix_to_quaternion(R))
    return torch.where(q[..., 3:4] < 0, -q, q)


def quat_rotate(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Rotate vectors ``R(q) @ v``.

    Parameters
    ----------
    q : Tensor (..., 4), xyzw, unit
    v : Tensor (..., 3)

    Returns
    -------
    Tensor (..., 3)
    """
    _check(q, 4, "q")
    _check(v, 3, "v")
    u = q[..., :3]
    w = q[..., 3:4]
    u, v = torch.broadcast_tensors(u, v)
    t = 2.0 * torch.linalg.cross(u, v, dim=-1)
    return v + w * t + torch.linalg.cross(u, t, dim=-1)


def quat_from_axis_angle(axis: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Rotation by ``angle`` (radians, shape ``(...)``) about ``axis`` (``(..., 3)``, normalised inside).

    Returns
    -------
    Tensor (..., 4), xyzw
    """
    _check(axis, 3, "axis")
    angle = torch.as_tensor(angle, dtype=axis.dtype, device=axis.device)
    u = axis / torch.linalg.vector_norm(axis, dim=-1, keepdim=True)
    return wxyz_to_xyzw(axis_angle_to_quaternion(u * angle[..., None]))


def _elementary(axis: int, angle: torch.Tensor) -> torch.Tensor:
    s = torch.sin(0.5 * angle)
    c = torch.cos(0.5 * angle)
    z = torch.zeros_like(angle)
    comps = [z, z, z]
    comps[axis] = s
    return torch.stack(comps + [c], dim=-1)


def quat_from_euler(angles_rad: torch.Tensor, order: str, intrinsic: bool = True) -> torch.Tensor:
    """Quaternions from Euler angles (see :func:`tracking.body.quaternion.quat_from_euler`).

    Parameters
    ----------
    angles_rad : Tensor (..., len(order)), radians
    order : str
        1 to 3 axis letters, e.g. ``"ZYX"``.
    intrinsic : bool
        True: ``R = R_o0 @ R_o1 @ R_o2``.

    Returns
    -------
    Tensor (..., 4), xyzw
    """
    o = check_euler_order(order)
    _check(angles_rad, len(o), "angles_rad")
    q = _elementary(_AXIS[o[0]], angles_rad[..., 0])
    for i in range(1, len(o)):
        e = _elementary(_AXIS[o[i]], angles_rad[..., i])
        q = quat_mul(q, e) if intrinsic else quat_mul(e, q)
    return q
