"""Skinning: deform a rest mesh by animated joints.

Linear blend skinning (LBS), exactly ``v' = sum_i w_i M_i v`` with the skinning matrix of bone ``i``
``M_i = T_world_joint[i] @ inv(T_world_joint_rest[i])`` (the bone's animated world transform times
the inverse of its rest, or bind, transform). ``M`` is computed once per bone per frame; per vertex
the weighted sum of the bones' ``M`` is formed and applied (vectorised, no per-vertex loops).

Dual-quaternion skinning (DQS, Kavan et al. 2008) blends the bones' rigid motions as unit dual
quaternions instead, which keeps volume where LBS collapses it (the "candy-wrapper" under twist,
the collapsing elbow under bending). Each vertex's dual quaternions are first brought into the
hemisphere of its most-weighted bone (antipodality), then summed with the weights, normalised,
and applied with Kavan's closed form. DQS needs rigid skinning matrices (no scale or shear).

Dual quaternions here are pairs ``(real, dual)`` of xyzw quaternions with ``dual = 0.5 * t * real``
(``t`` the translation as a pure quaternion).
"""

from __future__ import annotations

import numpy as np

from capture.errors import InputError, ShapeError
from tracking.body import quaternion as qn

__all__ = [
    "skinning_matrices",
    "linear_blend_skinning",
    "linear_blend_skinning_from_matrices",
    "dual_quaternion_skinning",
    "dual_quaternion_skinning_from_matrices",
    "matrices_to_dual_quaternions",
]

#: Row sums of the weights may differ from 1 by this much (glTF's 8-bit weights are rounded).
WEIGHT_SUM_TOL = 0.02
_RIGID_TOL = 1e-6


def _check_transforms(T, name: str) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.ndim not in (3, 4) or T.shape[-2:] != (4, 4):
        raise ShapeError(f"{name}: expected shape (J, 4, 4) or (F, J, 4, 4), got {T.shape}")
    return T


def skinning_matrices(T_world_joint_rest, T_world_joint) -> np.ndarray:
    """Per-bone skinning matrices ``M = T_world_joint @ inv(T_world_joint_rest)``.

    Parameters
    ----------
    T_world_joint_rest : (J, 4, 4) float64
        Each bone's rest (bind) transform, joint frame to world.
    T_world_joint : (F, J, 4, 4) or (J, 4, 4) float64
        Each bone's animated transform, joint frame to world.

    Returns
    -------
    M : same shape as ``T_world_joint``, float64
        Maps rest-pose world points to animated world points, per bone.
    """
    rest = _check_transforms(T_world_joint_rest, "T_world_joint_rest")
    anim = _check_transforms(T_world_joint, "T_world_joint")
    if rest.ndim != 3:
        raise ShapeError(f"T_world_joint_rest: expected shape (J, 4, 4), got {rest.shape}")
    if anim.shape[-3] != rest.shape[0]:
        raise ShapeError(f"T_world_joint has {anim.shape[-3]} joints, T_world_joint_rest has {rest.shape[0]}")
    try:
        inv_rest = np.linalg.inv(rest)
    except np.linalg.LinAlgError:
        raise InputError("T_world_joint_rest: a rest transform is singular") from None
    return anim @ inv_rest


def _check_mesh(vertices_rest, weights, J: int) -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(vertices_rest, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ShapeError(f"vertices_rest: expected shape (V, 3), got {v.shape}")
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != (v.shape[0], J):
        raise ShapeError(f"weights: expected shape ({v.shape[0]}, {J}) (vertices x joints), got {w.shape}")
    if not np.all(np.isfinite(w)) or np.any(w < 0):
        raise InputError("weights: must be finite and non-negative")
    s = w.sum(axis=1)
    bad = np.flatnonzero(np.abs(s - 1.0) > WEIGHT_SUM_TOL)
    if bad.size:
        raise InputError(
            f"weights: row sums must be 1 (within {WEIGHT_SUM_TOL}); vertex {bad[0]} sums to {s[bad[0]]:.6g} "
            f"({bad.size} vertices off). Normalise the weights first"
        )
    return v, w


def linear_blend_skinning_from_matrices(vertices_rest, weights, M) -> np.ndarray:
    """LBS with precomputed skinning matrices: ``v' = (sum_i w_i M_i) v``.

    Parameters
    ----------
    vertices_rest : (V, 3) float64, world, rest pose
    weights : (V, J) float64, rows summing to 1
    M : (F, J, 4, 4) or (J, 4, 4) float64
        Skinning matrices (:func:`skinning_matrices`).

    Returns
    -------
    vertices : (F, V, 3) or (V, 3) float64, world
    """
    M = _check_transforms(M, "M")
    v, w = _check_mesh(vertices_rest, weights, M.shape[-3])
    single = M.ndim == 3
    if single:
        M = M[None]
    A = np.einsum("vj,fjab->fvab", w, M[..., :3, :])  # (F, V, 3, 4) blended per vertex
    out = np.einsum("fvab,vb->fva", A[..., :3], v) + A[..., 3]
    return out[0] if single else out


def linear_blend_skinning(vertices_rest, weights, T_world_joint_rest, T_world_joint) -> np.ndarray:
    """Linear blend skinning.

    Parameters
    ----------
    vertices_rest : (V, 3) float64, world, rest (bind) pose
    weights : (V, J) float64
        Bone weights, non-negative, rows summing to 1.
    T_world_joint_rest : (J, 4, 4) float64
        Rest transforms of the bones (joint to world).
    T_world_joint : (F, J, 4, 4) or (J, 4, 4) float64
        Animated transforms (joint to world).

    Returns
    -------
    vertices : (F, V, 3) or (V, 3) float64, world
        ``v' = sum_i w_i M_i v``, ``M_i = T_world_joint[i] @ inv(T_world_joint_rest[i])``.
    """
    return linear_blend_skinning_from_matrices(vertices_rest, weights, skinning_matrices(T_world_joint_rest, T_world_joint))


def matrices_to_dual_quaternions(M) -> tuple[np.ndarray, np.ndarray]:
    """Unit dual quaternions of rigid transforms.

    Parameters
    ----------
    M : (..., 4, 4) float64
        Rigid transforms (rotation and translation only).

    Returns
    -------
    real : (..., 4) float64, xyzw, unit
    dual : (..., 4) float64, ``0.5 * (t, 0) * real``
    """
    M = np.asarray(M, dtype=np.float64)
    R = M[..., :3, :3]
    err = np.abs(R @ np.swapaxes(R, -1, -2) - np.eye(3)).max(initial=0.0)
    if not err <= _RIGID_TOL or np.any(np.linalg.det(R) <= 0):
        raise InputError(
            f"dual-quaternion skinning needs rigid bone transforms (|R R^T - I| = {err:.3g}); "
            "use linear_blend_skinning for scaled or sheared bones"
        )
    real = qn.matrix_to_quat(R)
    t = np.concatenate([M[..., :3, 3], np.zeros(M.shape[:-2] + (1,))], axis=-1)
    dual = 0.5 * qn.quat_mul(t, real)
    return real, dual


def dual_quaternion_skinning_from_matrices(vertices_rest, weights, M) -> np.ndarray:
    """DQS with precomputed (rigid) skinning matrices.

    Parameters
    ----------
    vertices_rest : (V, 3) float64, world, rest pose
    weights : (V, J) float64, rows summing to 1
    M : (F, J, 4, 4) or (J, 4, 4) float64, rigid

    Returns
    -------
    vertices : (F, V, 3) or (V, 3) float64, world
    """
    M = _check_transforms(M, "M")
    v, w = _check_mesh(vertices_rest, weights, M.shape[-3])
    single = M.ndim == 3
    if single:
        M = M[None]
    real, dual = matrices_to_dual_quaternions(M)  # (F, J, 4) each
    F, V = M.shape[0], v.shape[0]
    b_real = np.zeros((F, V, 4))
    b_dual = np.zeros((F, V, 4))
    pivot = np.argmax(w, axis=1)  # each vertex's most-weighted bone
    # One vectorised pass per pivot bone (over its vertices and all frames), not per vertex.
    for k in np.unique(pivot):
        idx = np.flatnonzero(pivot == k)
        sign = np.where(np.einsum("fjc,fc->fj", real, real[:, k]) < 0, -1.0, 1.0)  # (F, J)
        ws = w[idx][None, :, :] * sign[:, None, :]  # (F, n, J)
        b_real[:, idx] = np.einsum("fnj,fjc->fnc", ws, real)
        b_dual[:, idx] = np.einsum("fnj,fjc->fnc", ws, dual)
    n = np.linalg.norm(b_real, axis=-1, keepdims=True)
    if np.any(n < 1e-12):
        raise InputError("dual-quaternion skinning: blended rotation vanished (weights cancel); check the weights")
    r = b_real / n
    d = b_dual / n
    # Kavan et al.'s closed form; exact for a unit dual quaternion, and it discards the part of
    # d parallel to r that blending introduces.
    r_vec, r_w = r[..., :3], r[..., 3:4]
    d_vec, d_w = d[..., :3], d[..., 3:4]
    vv = np.broadcast_to(v, r_vec.shape)
    out = vv + 2.0 * np.cross(r_vec, np.cross(r_vec, vv) + r_w * vv)
    out = out + 2.0 * (r_w * d_vec - d_w * r_vec + np.cross(r_vec, d_vec))
    return out[0] if single else out


def dual_quaternion_skinning(vertices_rest, weights, T_world_joint_rest, T_world_joint) -> np.ndarray:
    """Dual-quaternion skinning (same signature as :func:`linear_blend_skinning`).

    Parameters
    ----------
    vertices_rest : (V, 3) float64, world, rest pose
    weights : (V, J) float64, rows summing to 1
    T_world_joint_rest : (J, 4, 4) float64, rigid
    T_world_joint : (F, J, 4, 4) or (J, 4, 4) float64, rigid

    Returns
    -------
    vertices : (F, V, 3) or (V, 3) float64, world
    """
    return dual_quaternion_skinning_from_matrices(vertices_rest, weights, skinning_matrices(T_world_joint_rest, T_world_joint))
