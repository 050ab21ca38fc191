"""Forward kinematics, batched over frames, in numpy and torch.

For joint ``j`` with parent ``p`` (``R_l`` the local rotation, ``o[j]`` the local translation,
which is the rest offset unless animated translations are given)::

    R_w[j] = R_w[p] @ R_l[j]
    p_w[j] = p_w[p] + R_w[p] @ o[j]

and for the root ``R_w[0] = R_l[0]``, ``p_w[0] = root_translation`` (its rest offset is not
added). The world transform of joint ``j`` is ``T_world_joint[j] = [[R_w[j], p_w[j]], [0, 1]]``:
it maps points in the joint's frame into the world.

Joints are visited in index order (``parents[j] < j``), one vectorised step per joint over all
leading batch dimensions (frames, ...). NaN rotations (untracked frames) give NaN outputs.
torch (and kornia) are imported by the torch functions only, so numpy users do not pay for them.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from capture.errors import ShapeError
from tracking.body import quaternion as qn
from tracking.body.skeleton import Skeleton

if TYPE_CHECKING:
    import torch

__all__ = [
    "forward_kinematics",
    "global_transforms",
    "motion_forward_kinematics",
    "motion_global_transforms",
    "forward_kinematics_torch",
    "global_transforms_torch",
]


def _check_inputs(skeleton: Skeleton, root, rot, jt, offsets):
    J = skeleton.n_joints
    root = np.asarray(root, dtype=np.float64)
    rot = np.asarray(rot, dtype=np.float64)
    if rot.ndim < 2 or rot.shape[-2:] != (J, 4):
        raise ShapeError(f"rotations_xyzw: expected shape (..., {J}, 4) for this skeleton, got {rot.shape}")
    batch = rot.shape[:-2]
    if root.shape != batch + (3,):
        raise ShapeError(f"root_translation_m: expected shape {batch + (3,)}, got {root.shape}")
    if offsets is None:
        offsets = skeleton.rest_offsets_m
    offsets = np.asarray(offsets, dtype=np.float64)
    if offsets.shape[-2:] != (J, 3):
        raise ShapeError(f"rest_offsets_m: expected shape (..., {J}, 3), got {offsets.shape}")
    if jt is None:
        local_t = np.broadcast_to(offsets, batch + (J, 3))
    else:
        local_t = np.asarray(jt, dtype=np.float64)
        if local_t.shape != batch + (J, 3):
            raise ShapeError(f"joint_translations_m: expected shape {batch + (J, 3)}, got {local_t.shape}")
    return root, rot, local_t


def _fk_numpy(skeleton, root, rot, local_t):
    J = skeleton.n_joints
    R_l = qn.quat_to_matrix(rot)  # (..., J, 3, 3)
    R_w = [None] * J
    p_w = [None] * J
    R_w[0] = R_l[..., 0, :, :]
    p_w[0] = root
    for j in range(1, J):
        p = skeleton.parents[j]
        R_w[j] = R_w[p] @ R_l[..., j, :, :]
        p_w[j] = p_w[p] + np.einsum("...ab,...b->...a", R_w[p], local_t[..., j, :])
    return np.stack(p_w, axis=-2), np.stack(R_w, axis=-3)


def global_transforms(skeleton: Skeleton, root_translation_m, rotations_xyzw, *, joint_translations_m=None, rest_offsets_m=None) -> np.ndarray:
    """World transforms of every joint.

    Parameters
    ----------
    skeleton : Skeleton
    root_translation_m : (..., 3) float64, metres, world
    rotations_xyzw : (..., J, 4) float64, xyzw, each joint relative to its parent
    joint_translations_m : (..., J, 3) float64, metres, optional
        Animated local translations replacing the rest offsets (column 0 ignored).
    rest_offsets_m : (J, 3) float64, metres, optional
        Offsets to use instead of ``skeleton.rest_offsets_m`` (e.g. fitted bone lengths).

    Returns
    -------
    T_world_joint : (..., J, 4, 4) float64
        Maps points in each joint's frame into the world.
    """
    root, rot, local_t = _check_inputs(skeleton, root_translation_m, rotations_xyzw, joint_translations_m, rest_offsets_m)
    p, R = _fk_numpy(skeleton, root, rot, local_t)
    T = np.zeros(R.shape[:-2] + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = p
    T[..., 3, 3] = 1.0
    return T


def forward_kinematics(skeleton: Skeleton, root_translation_m, rotations_xyzw, *, joint_translations_m=None, rest_offsets_m=None) -> tuple[np.ndarray, np.ndarray]:
    """Joint positions and world rotations.

    Parameters
    ----------
    skeleton : Skeleton
    root_translation_m : (..., 3) float64, metres, world (typically ``(F, 3)``)
    rotations_xyzw : (..., J, 4) float64, xyzw, local (typically ``(F, J, 4)``)
    joint_translations_m : (..., J, 3) float64, metres, optional
        Animated local translations replacing the rest offsets (column 0 ignored).
    rest_offsets_m : (J, 3) float64, metres, optional
        Offsets to use instead of the skeleton's.

    Returns
    -------
    positions_world : (..., J, 3) float64, metres
    rotations_world_xyzw : (..., J, 4) float64, xyzw, ``w >= 0``
    """
    root, rot, local_t = _check_inputs(skeleton, root_translation_m, rotations_xyzw, joint_translations_m, rest_offsets_m)
    p, R = _fk_numpy(skeleton, root, rot, local_t)
    return p, qn.matrix_to_quat(R)


def motion_forward_kinematics(motion) -> tuple[np.ndarray, np.ndarray]:
    """:func:`forward_kinematics` of a :class:`~tracking.body.motion.Motion`.

    Returns
    -------
    positions_world : (F, J, 3) float64, metres
    rotations_world_xyzw : (F, J, 4) float64, xyzw
    """
    return forward_kinematics(
        motion.skeleton, motion.root_translation_m, motion.rotations_xyzw, joint_translations_m=motion.joint_translations_m
    )


def motion_global_transforms(motion) -> np.ndarray:
    """:func:`global_transforms` of a Motion: ``(F, J, 4, 4)`` float64, joint to world."""
    return global_transforms(
        motion.skeleton, motion.root_translation_m, motion.rotations_xyzw, joint_translations_m=motion.joint_translations_m
    )


# ---------------------------------------------------------------------------------------------
# torch


def _fk_torch(skeleton, root, rot, joint_translations, rest_offsets):
    import torch

    from tracking.body import quaternion_torch as qt

    J = skeleton.n_joints
    if not isinstance(rot, torch.Tensor) or rot.ndim < 2 or tuple(rot.shape[-2:]) != (J, 4):
        raise ShapeError(f"rotations_xyzw: expected a Tensor of shape (..., {J}, 4), got {getattr(rot, 'shape', type(rot))}")
    batch = tuple(rot.shape[:-2])
    if not isinstance(root, torch.Tensor) or tuple(root.shape) != batch + (3,):
        raise ShapeError(f"root_translation: expected a Tensor of shape {batch + (3,)}, got {getattr(root, 'shape', type(root))}")
    if joint_translations is not None:
        if tuple(joint_translations.shape) != batch + (J, 3):
            raise ShapeError(f"joint_translations: expected shape {batch + (J, 3)}, got {tuple(joint_translations.shape)}")
        local_t = joint_translations
    else:
        if rest_offsets is None:
            rest_offsets = torch.as_tensor(skeleton.rest_offsets_m.copy(), dtype=rot.dtype, device=rot.device)
        if tuple(rest_offsets.shape[-2:]) != (J, 3):
            raise ShapeError(f"rest_offsets: expected shape (..., {J}, 3), got {tuple(rest_offsets.shape)}")
        local_t = rest_offsets.expand(batch + (J, 3)) if rest_offsets.ndim == 2 else rest_offsets
    R_l = qt.quat_to_matrix(rot)
    R_w = [None] * J
    p_w = [None] * J
    R_w[0] = R_l[..., 0, :, :]
    p_w[0] = root
    for j in range(1, J):
        p = skeleton.parents[j]
        R_w[j] = R_w[p] @ R_l[..., j, :, :]
        p_w[j] = p_w[p] + (R_w[p] @ local_t[..., j, :, None])[..., 0]
    return torch.stack(p_w, dim=-2), torch.stack(R_w, dim=-3)


def forward_kinematics_torch(
    skeleton: Skeleton,
    root_translation: torch.Tensor,
    rotations_xyzw: torch.Tensor,
    *,
    joint_translations: torch.Tensor | None = None,
    rest_offsets: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Differentiable forward kinematics (same formula as :func:`forward_kinematics`).

    Parameters
    ----------
    skeleton : Skeleton
        Supplies the hierarchy (and the offsets unless ``rest_offsets`` is given).
    root_translation : Tensor (..., 3), metres, world
    rotations_xyzw : Tensor (..., J, 4), xyzw, local (normalised inside, so unconstrained
        parameters may be optimised directly)
    joint_translations : Tensor (..., J, 3), metres, optional
        Animated local translations (column 0 ignored).
    rest_offsets : Tensor (J, 3) or (..., J, 3), metres, optional
        Offsets to use instead of the skeleton's, e.g. bone lengths being fitted (differentiable).

    Returns
    -------
    positions_world : Tensor (..., J, 3), metres
    rotations_world_xyzw : Tensor (..., J, 4), xyzw, ``w >= 0``
    """
    from tracking.body import quaternion_torch as qt

    p, R = _fk_torch(skeleton, root_translation, rotations_xyzw, joint_translations, rest_offsets)
    return p, qt.matrix_to_quat(R)


def global_transforms_torch(
    skeleton: Skeleton,
    root_translation: torch.Tensor,
    rotations_xyzw: torch.Tensor,
    *,
    joint_translations: torch.Tensor | None = None,
    rest_offsets: torch.Tensor | None = None,
) -> torch.Tensor:
    """Differentiable world transforms: Tensor ``(..., J, 4, 4)``, joint to world (see
    :func:`forward_kinematics_torch` for the parameters)."""
    import torch

    p, R = _fk_torch(skeleton, root_translation, rotations_xyzw, joint_translations, rest_offsets)
    top = torch.cat([R, p[..., None]], dim=-1)
    bottom = torch.zeros(top.shape[:-2] + (1, 4), dtype=top.dtype, device=top.device)
    bottom[..., 0, 3] = 1.0
    return torch.cat([top, bottom], dim=-2)
