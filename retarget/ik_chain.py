"""Joint chains for IK: the :class:`Chain` model, its kinematics and Jacobian, the
:class:`IKResult` every solver returns, and cutting a chain out of a posed skeleton.

A chain has ``n`` ball joints (3 rotational degrees of freedom each) and ends in an end
effector. Joint 0 sits at the base; ``offsets_m[i]`` is the vector from joint ``i`` to joint
``i + 1`` (to the end effector for ``i = n - 1``) in joint ``i``'s frame, exactly like a
:class:`tracking.body.skeleton.Skeleton` rest offset of joint ``i + 1``. With ``R_l[i]`` the
local rotation of joint ``i`` (relative to its parent; the base frame for joint 0)::

    R_w[0] = R_base @ R_l[0],        R_w[i] = R_w[i-1] @ R_l[i]
    p[0]   = p_base,                 p[i+1] = p[i] + R_w[i] @ offsets_m[i]

so ``p[n]`` is the end effector. :func:`chain_from_skeleton` cuts such a chain out of a posed
skeleton (base frame = the world frame of the first joint's parent, placed at the first joint).

Jacobian (world axes, every joint 3-DoF): the end effector moves, for a small world rotation
vector ``w_i`` applied to joint ``i`` about its own position, by ``w_i x (p[n] - p[i])``; column
``3 i + k`` is ``e_k x (p[n] - p[i])`` (:func:`chain_jacobian`, :func:`apply_world_rotations`).

The lower-level matrix helpers (``fk_matrices``, ``rotate_joints_world``, ``align_rotation``, ...)
work on local rotation matrices ``(n, 3, 3)`` and are what the solvers in :mod:`retarget.ik`
iterate with; they are public for those solvers, not part of the stable API.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from capture.arrays import readonly as _readonly
from capture.errors import InputError, ShapeError
from tracking.body import quaternion as qn
from tracking.body.kinematics import forward_kinematics
from tracking.body.skeleton import Skeleton

__all__ = ["Chain", "IKResult", "chain_jacobian", "apply_world_rotations", "chain_from_skeleton"]



# -- small rotation helpers (3x3 matrices) -------------------------------------------------------


def _skew(v: np.ndarray) -> np.ndarray:
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def rotvec_to_matrix(w: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector (Rodrigues; Taylor series below 1e-8 rad).

    Parameters
    ----------
    w : (3,) float64, radians (axis times angle)

    Returns
    -------
    (3, 3) float64
    """
    t2 = float(w @ w)
    K = _skew(w)
    if t2 < 1e-16:
        a, b = 1.0 - t2 / 6.0, 0.5 - t2 / 24.0
    else:
        t = np.sqrt(t2)
        a, b = np.sin(t) / t, (1.0 - np.cos(t)) / t2
    return np.eye(3) + a * K + b * (K @ K)


def rotvecs_to_matrices(W: np.ndarray) -> np.ndarray:
    """Rotation matrices of many rotation vectors.

    Parameters
    ----------
    W : (m, 3) float64, radians

    Returns
    -------
    (m, 3, 3) float64
    """
    t2 = np.einsum("ij,ij->i", W, W)
    small = t2 < 1e-16
    t = np.sqrt(np.where(small, 1.0, t2))
    a = np.where(small, 1.0 - t2 / 6.0, np.sin(t) / t)
    b = np.where(small, 0.5 - t2 / 24.0, (1.0 - np.cos(t)) / np.where(small, 1.0, t2))
    K = np.zeros((len(W), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -W[:, 2], W[:, 1], -W[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = W[:, 2], -W[:, 1], W[:, 0]
    return np.eye(3) + a[:, None, None] * K + b[:, None, None] * (K @ K)


def perpendicular(u: np.ndarray) -> np.ndarray:
    """A unit vector perpendicular to the unit vector ``u`` (3,), chosen deterministically; (3,)."""
    a = np.array([1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    p = np.cross(u, a)
    return p / np.linalg.norm(p)


def align_rotation(v1: np.ndarray, v2: np.ndarray) -> np.ndarray:
    """The smallest rotation turning direction ``v1`` onto direction ``v2``.

    Parameters
    ----------
    v1, v2 : (3,) float64, any length (a zero vector gives the identity)

    Returns
    -------
    (3, 3) float64; opposite directions give a half turn about :func:`perpendicular`.
    """
    n1, n2 = np.linalg.norm(v1), np.linalg.norm(v2)
    if n1 < 1e-15 or n2 < 1e-15:
        return np.eye(3)
    a, b = v1 / n1, v2 / n2
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(a @ b)
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        return rotvec_to_matrix(np.pi * perpendicular(a))
    return rotvec_to_matrix(axis / s * np.arctan2(s, c))


# -- chain ---------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Chain:
    """A serial chain of ``n`` ball joints ending in an end effector.

    Parameters
    ----------
    offsets_m : (n, 3) float64, metres
        ``offsets_m[i]`` is the vector from joint ``i`` to joint ``i + 1`` (the end effector for
        the last row) in joint ``i``'s frame. No row may be zero.
    T_world_base : (4, 4) float64, optional
        Pose of the base frame in the world (maps base-frame points into the world): joint 0 sits
        at its origin and its local rotation is relative to its axes. Default identity.
    """

    offsets_m: np.ndarray
    T_world_base: np.ndarray = None  # type: ignore[assignment]

    def __post_init__(self) -> None:
        off = np.asarray(self.offsets_m, dtype=np.float64)
        if off.ndim != 2 or off.shape[1] != 3 or off.shape[0] < 1:
            raise ShapeError(f"Chain: offsets_m must have shape (n, 3) with n >= 1, got {off.shape}")
        if not np.all(np.isfinite(off)):
            raise InputError("Chain: offsets_m must be finite")
        lengths = np.linalg.norm(off, axis=1)
        if np.any(lengths < 1e-9):
            raise InputError(f"Chain: bone {int(np.argmin(lengths))} has zero length; drop that joint from the chain")
        T = np.eye(4) if self.T_world_base is None else np.asarray(self.T_world_base, dtype=np.float64)
        if T.shape != (4, 4):
            raise ShapeError(f"Chain: T_world_base must have shape (4, 4), got {T.shape}")
        R = T[:3, :3]
        if not np.all(np.isfinite(T)) or not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise InputError("Chain: T_world_base must be a finite rigid transform (orthonormal rotation, det +1)")
        object.__setattr__(self, "offsets_m", _readonly(off))
        object.__setattr__(self, "T_world_base", _readonly(T))

    @property
    def n_joints(self) -> int:
        """Number of rotating joints ``n`` (the end effector is not counted)."""
        return int(self.offsets_m.shape[0])

    @property
    def lengths_m(self) -> np.ndarray:
        """Bone lengths, (n,) float64, metres."""
        return np.linalg.norm(self.offsets_m, axis=1)

    @property
    def reach_m(self) -> float:
        """Largest base-to-end-effector distance (all bones in a line), metres."""
        return float(self.lengths_m.sum())

    @property
    def min_reach_m(self) -> float:
        """Smallest base-to-end-effector distance (folded): ``max(0, 2 max(l) - sum(l))``, metres."""
        lengths = self.lengths_m
        return float(max(0.0, 2.0 * lengths.max() - lengths.sum()))

    def positions(self, rotations_xyzw) -> np.ndarray:
        """Forward kinematics.

        Parameters
        ----------
        rotations_xyzw : (n, 4) float64, xyzw, local rotation of each joint

        Returns
        -------
        (n + 1, 3) float64, metres, world: the joints, then the end effector.
        """
        Rl = qn.quat_to_matrix(self.checked_rotations(rotations_xyzw))
        return fk_matrices(self, Rl)[1]

    def checked_rotations(self, rotations_xyzw) -> np.ndarray:
        """``rotations_xyzw`` as a (n, 4) float64 array; ShapeError / InputError if it is not (n, 4)
        finite non-zero quaternions."""
        q = np.asarray(rotations_xyzw, dtype=np.float64)
        if q.shape != (self.n_joints, 4):
            raise ShapeError(f"rotations_xyzw: expected shape ({self.n_joints}, 4) for this chain, got {q.shape}")
        if not np.all(np.isfinite(q)) or np.any(np.linalg.norm(q, axis=1) < 1e-9):
            raise InputError("rotations_xyzw: the chain's rotations must be finite, non-zero quaternions")
        return q


def fk_matrices(chain: Chain, Rl: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Forward kinematics on rotation matrices.

    Parameters
    ----------
    chain : Chain
    Rl : (n, 3, 3) float64, local rotations

    Returns
    -------
    Rw : (n, 3, 3) float64, world rotations of the joints
    p : (n + 1, 3) float64, metres, world: joints then end effector
    """
    n = chain.n_joints
    off = chain.offsets_m
    Rw = np.empty((n, 3, 3))
    p = np.empty((n + 1, 3))
    R = chain.T_world_base[:3, :3]
    p[0] = chain.T_world_base[:3, 3]
    for i in range(n):
        R = R @ Rl[i]
        Rw[i] = R
        p[i + 1] = p[i] + R @ off[i]
    return Rw, p


def parent_rotations(chain: Chain, Rw: np.ndarray) -> np.ndarray:
    """World rotation of each joint's parent frame (the base for joint 0).

    Parameters
    ----------
    chain : Chain
    Rw : (n, 3, 3) float64, world rotations of the joints (from :func:`fk_matrices`)

    Returns
    -------
    (n, 3, 3) float64
    """
    return np.concatenate([chain.T_world_base[None, :3, :3], Rw[:-1]], axis=0)


def jacobian_from_positions(p: np.ndarray) -> np.ndarray:
    """Jacobian of the end effector from the chain's world positions.

    Parameters
    ----------
    p : (n + 1, 3) float64, metres, world: joints then end effector

    Returns
    -------
    (3, 3 n) float64, metres per radian: column ``3 i + k`` is ``e_k x (p[n] - p[i])``.
    """
    n = len(p) - 1
    J = np.empty((3, 3 * n))
    for i in range(n):
        J[:, 3 * i : 3 * i + 3] = -_skew(p[n] - p[i])
    return J


def rotate_joints_world(Rl: np.ndarray, Rp: np.ndarray, W: np.ndarray) -> np.ndarray:
    """Turn every joint by a world rotation vector about its own position (all at once).

    Parameters
    ----------
    Rl : (n, 3, 3) float64, local rotations
    Rp : (n, 3, 3) float64, world rotations of the parents (:func:`parent_rotations`)
    W : (n, 3) float64, radians, world axes

    Returns
    -------
    (n, 3, 3) float64: ``exp(Rp[i]^T W[i]) @ Rl[i]`` (the vector is taken into the parent's frame,
    so errors in ``Rp`` do not compound into ``Rl``).
    """
    local = np.einsum("nji,nj->ni", Rp, W)  # Rp^T w: the rotation vector in the parent's frame
    return rotvecs_to_matrices(local) @ Rl


def chain_jacobian(chain: Chain, rotations_xyzw) -> np.ndarray:
    """Analytic Jacobian of the end-effector position w.r.t. world rotation vectors of the joints.

    Parameters
    ----------
    chain : Chain
    rotations_xyzw : (n, 4) float64, xyzw, local rotations

    Returns
    -------
    (3, 3 n) float64, metres per radian: column ``3 i + k`` is ``e_k x (p_end - p_i)``, the
    end-effector velocity for a unit world angular velocity about world axis ``k`` at joint ``i``
    (see :func:`apply_world_rotations` for the matching update).
    """
    return jacobian_from_positions(chain.positions(rotations_xyzw))


def apply_world_rotations(chain: Chain, rotations_xyzw, rotvecs_world) -> np.ndarray:
    """Turn each joint by a world rotation vector about its own position.

    Joint ``i``'s world orientation ``R_w[i]`` (as posed before the update) is pre-multiplied by
    ``exp(rotvecs_world[i])``: its local rotation becomes ``exp(R_p^T w_i) R_l[i]`` with ``R_p``
    the parent's world rotation. To first order the end effector moves by
    ``chain_jacobian(...) @ rotvecs_world.ravel()``.

    Parameters
    ----------
    chain : Chain
    rotations_xyzw : (n, 4) float64, xyzw, local rotations
    rotvecs_world : (n, 3) float64, radians, world axes

    Returns
    -------
    (n, 4) float64, xyzw: the new local rotations.
    """
    q = chain.checked_rotations(rotations_xyzw)
    W = np.asarray(rotvecs_world, dtype=np.float64)
    if W.shape != (chain.n_joints, 3):
        raise ShapeError(f"rotvecs_world: expected shape ({chain.n_joints}, 3), got {W.shape}")
    Rl = qn.quat_to_matrix(q)
    Rw, _ = fk_matrices(chain, Rl)
    return matrices_to_quats(rotate_joints_world(Rl, parent_rotations(chain, Rw), W), q)


def matrices_to_quats(Rl: np.ndarray, like: np.ndarray) -> np.ndarray:
    """Quaternions of rotation matrices ``(..., 3, 3)``, each sign chosen on the hemisphere of the
    matching quaternion in ``like`` ``(..., 4)`` (xyzw); returns ``(..., 4)`` float64 xyzw."""
    q = qn.matrix_to_quat(Rl)
    flip = np.sum(q * like, axis=-1) < 0
    q[flip] *= -1.0
    return q


# -- result --------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class IKResult:
    """Outcome of one IK solve.

    Attributes
    ----------
    rotations_xyzw : (n, 4) float64, xyzw
        Local rotations of the chain's joints (``(J, 4)`` for the whole skeleton from
        :func:`solve_limb`). Read-only.
    success : bool
        True when ``error_m <= tol``.
    status : str
        ``"ok"``, ``"unreachable"``, ``"max_iterations"``, ``"singular"`` or ``"not_applicable"``.
    message : str
        A sentence saying what happened (why it failed).
    iterations : int
        Iterations used (CCD: sweeps; two-bone: 1; stretched unreachable answer: 0).
    error_m : float, metres
        Final distance from the end effector to the target.
    end_effector_world : (3,) float64, metres
        Final end-effector position. Read-only.
    method : str
        The solver that produced it.
    """

    rotations_xyzw: np.ndarray
    success: bool
    status: str
    message: str
    iterations: int
    error_m: float
    end_effector_world: np.ndarray
    method: str

    def __post_init__(self) -> None:
        object.__setattr__(self, "rotations_xyzw", _readonly(self.rotations_xyzw))
        object.__setattr__(self, "end_effector_world", _readonly(self.end_effector_world))

    def __repr__(self) -> str:
        return f"IKResult({self.method}: {self.status}, error {self.error_m * 1e3:.3g} mm, {self.iterations} iterations)"



# -- skeletons -----------------------------------------------------------------------------------


def check_chain_indices(skeleton: Skeleton, chain_joint_indices) -> tuple[int, ...]:
    """The indices as a tuple of int; InputError unless each is the parent of the next (>= 2 of them)."""
    idx = tuple(int(i) for i in chain_joint_indices)
    if len(idx) < 2:
        raise InputError(f"IK: chain_joint_indices needs at least 2 joints (root to end effector), got {idx}")
    J = skeleton.n_joints
    for i in idx:
        if not 0 <= i < J:
            raise InputError(f"IK: chain joint index {i} out of range for a skeleton of {J} joints")
    for a, b in zip(idx[:-1], idx[1:]):
        if skeleton.parents[b] != a:
            raise InputError(
                f"IK: chain_joint_indices must follow parent -> child links; {skeleton.joint_names[b]!r} (index {b}) "
                f"is not a child of {skeleton.joint_names[a]!r} (index {a})"
            )
    return idx


def chain_from_skeleton(skeleton: Skeleton, root_translation_m, rotations_xyzw, chain_joint_indices, *, joint_translations_m=None) -> tuple[Chain, np.ndarray]:
    """Cut the chain ``chain_joint_indices`` out of a posed skeleton.

    Parameters
    ----------
    skeleton : Skeleton
    root_translation_m : (3,) float64, metres, world
    rotations_xyzw : (J, 4) float64, xyzw, local rotations of every joint
    chain_joint_indices : sequence of int
        Joint indices from the chain's first rotating joint to its end effector, each the parent of
        the next (e.g. hip, knee, ankle: 2 rotating joints, the ankle is the end effector).
    joint_translations_m : (J, 3) float64, metres, optional
        Animated local translations (as in :class:`tracking.body.motion.Motion`); default the rest offsets.

    Returns
    -------
    chain : Chain
        Base frame = world frame of the first joint's parent (the world for the root), placed at
        the first joint; offsets = the local translations of joints ``idx[1:]``.
    rotations_xyzw : (n, 4) float64, xyzw
        The chain joints' current local rotations (``n = len(chain_joint_indices) - 1``).
    """
    idx = check_chain_indices(skeleton, chain_joint_indices)
    root = np.asarray(root_translation_m, dtype=np.float64)
    rot = np.asarray(rotations_xyzw, dtype=np.float64)
    J = skeleton.n_joints
    if root.shape != (3,):
        raise ShapeError(f"root_translation_m: expected shape (3,), got {root.shape}")
    if rot.shape != (J, 4):
        raise ShapeError(f"rotations_xyzw: expected shape ({J}, 4), got {rot.shape}")
    jt = None
    if joint_translations_m is not None:
        jt = np.asarray(joint_translations_m, dtype=np.float64)
        if jt.shape != (J, 3):
            raise ShapeError(f"joint_translations_m: expected shape ({J}, 3), got {jt.shape}")
    pos, rw = forward_kinematics(skeleton, root[None], rot[None], joint_translations_m=None if jt is None else jt[None])
    parent = skeleton.parents[idx[0]]
    T = np.eye(4)
    T[:3, :3] = np.eye(3) if parent < 0 else qn.quat_to_matrix(rw[0, parent])
    T[:3, 3] = pos[0, idx[0]]
    local_t = skeleton.rest_offsets_m if jt is None else jt
    return Chain(local_t[list(idx[1:])], T), rot[list(idx[:-1])].copy()

