"""Differentiable twin of :mod:`tracking.body.body_model`: pose and shape vectors to joints and capsules.

:class:`TorchBody` holds the index tensors once; its methods take batched pose vectors
``theta (..., N_POSE)`` and a shape vector ``phi (N_SHAPE,)`` and return world joint positions,
joint frames and capsule ends, differentiable in both (and under ``torch.func`` transforms, which
the tracker's Jacobians use). Rotation vectors become matrices by Rodrigues' formula written with
``sinc`` so it is smooth at zero; forward kinematics run one tree level at a time.
"""

from __future__ import annotations

import numpy as np
import torch

from tracking.body.body_model import (
    _BASE,
    _LENGTH_INDEX,
    CAPSULES,
    LAYOUT,
    LENGTH_GROUPS,
    N_CAPSULES,
    N_POSE,
)
from tracking.body.skeleton import DEFAULT_JOINTS

__all__ = ["TorchBody", "rotvec_to_matrix", "left_jacobian"]


def rotvec_to_matrix(rv: torch.Tensor) -> torch.Tensor:
    """Rotation matrices of rotation vectors.

    Parameters
    ----------
    rv : Tensor (..., 3), radians

    Returns
    -------
    Tensor (..., 3, 3)
    """
    theta2 = (rv * rv).sum(-1, keepdim=True)
    theta = torch.sqrt(theta2 + 1e-12)
    a = torch.sinc(theta / np.pi)  # sin(t) / t
    b = 0.5 * torch.sinc(theta / (2 * np.pi)) ** 2  # (1 - cos t) / t^2
    x, y, z = rv.unbind(-1)
    zero = torch.zeros_like(x)
    K = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], dim=-1).reshape(rv.shape[:-1] + (3, 3))
    eye = torch.eye(3, dtype=rv.dtype, device=rv.device)
    return eye + a[..., None] * K + b[..., None] * (K @ K)


def left_jacobian(rv: torch.Tensor) -> torch.Tensor:
    """Left Jacobian of SO(3): ``d exp(rv) = [J_l(rv) d rv]x exp(rv)``.

    Parameters
    ----------
    rv : Tensor (..., 3), radians

    Returns
    -------
    Tensor (..., 3, 3)
    """
    t2 = (rv * rv).sum(-1, keepdim=True)
    t = torch.sqrt(t2 + 1e-12)
    b = 0.5 * torch.sinc(t / (2 * np.pi)) ** 2  # (1 - cos t) / t^2
    small = t < 1e-2
    c = torch.where(small, 1.0 / 6.0 - t2 / 120.0, (t - torch.sin(t)) / torch.where(small, torch.ones_like(t), t) ** 3)
    x, y, z = rv.unbind(-1)
    zero = torch.zeros_like(x)
    K = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], dim=-1).reshape(rv.shape[:-1] + (3, 3))
    eye = torch.eye(3, dtype=rv.dtype, device=rv.device)
    return eye + b[..., None] * K + c[..., None] * (K @ K)


class TorchBody:
    """The body model's constant tensors, in one dtype and device.

    Parameters
    ----------
    dtype : torch.dtype
    device : torch.device or str, optional
    """

    def __init__(self, dtype: torch.dtype = torch.float32, device=None):
        self.dtype = dtype
        self.device = device
        kw = dict(dtype=dtype, device=device)
        J = len(DEFAULT_JOINTS)
        parents = _BASE.parents
        depth = [0] * J
        for j in range(1, J):
            depth[j] = depth[parents[j]] + 1
        self.levels = []
        pos_in_level = {}
        for L in range(max(depth) + 1):
            idx = [j for j in range(J) if depth[j] == L]
            for i, j in enumerate(idx):
                pos_in_level[j] = i
            par = [pos_in_level[parents[j]] for j in idx] if L else []
            self.levels.append((torch.tensor(idx), torch.tensor(par, dtype=torch.long)))
        order = torch.cat([lv[0] for lv in self.levels])
        self.inverse_order = torch.argsort(order)
        # pose vector -> per-joint rotation vectors: rv = theta[:, P] @ axes, gathered per joint
        rot_axes = np.zeros((N_POSE, J, 3))
        for k in range(N_POSE):
            j = LAYOUT.joint_of[k]
            if DEFAULT_JOINTS[j] == "pelvis" and k < 3:
                continue
            rot_axes[k, j] = LAYOUT.axes[k]
        self.rot_axes = torch.as_tensor(rot_axes.reshape(N_POSE, J * 3), **kw)
        self.base_offsets = torch.as_tensor(np.array(_BASE.rest_offsets_m), **kw)
        li = _LENGTH_INDEX.copy()
        self.length_index = torch.as_tensor(np.where(li >= 0, li + 1, 0), dtype=torch.long)
        self.has_length = torch.as_tensor(li >= 0, **kw)
        c = CAPSULES
        self.cap_joint = torch.as_tensor(c.joint, dtype=torch.long)
        self.cap_child = torch.as_tensor(np.where(c.child >= 0, c.child, J), dtype=torch.long)
        self.cap_frac = torch.as_tensor(c.frac, **kw)
        self.cap_e = torch.as_tensor(c.e, **kw)
        n_len = 1 + len(LENGTH_GROUPS)
        self.cap_e_girth = torch.as_tensor(c.e_girth + n_len, dtype=torch.long)
        self.cap_radius = torch.as_tensor(c.radius, **kw)
        self.cap_r_girth = torch.as_tensor(c.r_girth + n_len, dtype=torch.long)
        self.limit_rows = torch.as_tensor(LAYOUT.limit_rows, **kw)
        self.limit_bounds = torch.as_tensor(LAYOUT.limit_bounds, **kw)
        # analytic Jacobian: each parameter's joint, whether it is a rotation, its axis, and which
        # capsule ends it moves (those fixed in its joint's frame or below)
        self.param_joint = torch.as_tensor(LAYOUT.joint_of, dtype=torch.long)
        self.param_axis = torch.as_tensor(LAYOUT.axes, **kw)
        is_rot = np.ones(N_POSE, bool)
        is_rot[0:3] = False
        self.param_is_rot = torch.as_tensor(is_rot)
        anc = np.zeros((J, J), bool)  # anc[j, m]: m is j or an ancestor of j
        for j in range(J):
            m = j
            while m >= 0:
                anc[j, m] = True
                m = parents[m]
        self.end_moves = torch.as_tensor(anc[c.joint][:, LAYOUT.joint_of], **kw)  # (2K, P)
        self.parents = torch.as_tensor(np.array(parents), dtype=torch.long)

    # ------------------------------------------------------------------------------ shape

    def offsets(self, phi: torch.Tensor) -> torch.Tensor:
        """Rest offsets of shape ``phi``: Tensor (21, 3), metres (see :func:`body_model.shape_offsets`)."""
        s = torch.exp(phi[0])
        g = torch.exp(phi[self.length_index]) * self.has_length + (1.0 - self.has_length)
        return self.base_offsets * (s * g)[:, None]

    def radii(self, phi: torch.Tensor) -> torch.Tensor:
        """Capsule end radii of shape ``phi``: Tensor (2K,), metres."""
        return self.cap_radius * torch.exp(phi[0] + phi[self.cap_r_girth])

    # ------------------------------------------------------------------------------ pose

    def local_rotations(self, theta: torch.Tensor) -> torch.Tensor:
        """Tensor (..., 21, 3, 3): each joint's rotation relative to its parent."""
        rv = (theta @ self.rot_axes).reshape(theta.shape[:-1] + (len(DEFAULT_JOINTS), 3))
        return rotvec_to_matrix(rv)

    def forward_kinematics(self, theta: torch.Tensor, offsets: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """World joint positions and rotations.

        Parameters
        ----------
        theta : Tensor (..., N_POSE)
        offsets : Tensor (21, 3), metres (from :meth:`offsets`)

        Returns
        -------
        positions_world : Tensor (..., 21, 3), metres
        rotations_world : Tensor (..., 21, 3, 3)
        """
        R_l = self.local_rotations(theta)
        root = theta[..., 0:3]
        Rs, Ps = [], []
        for L, (idx, par) in enumerate(self.levels):
            if L == 0:
                R = R_l[..., idx, :, :]
                P = root[..., None, :]
            else:
                Rp = Rs[-1][..., par, :, :]
                R = Rp @ R_l[..., idx, :, :]
                P = Ps[-1][..., par, :] + (Rp @ offsets[idx][..., None])[..., 0]
            Rs.append(R)
            Ps.append(P)
        R_w = torch.cat(Rs, dim=-3)[..., self.inverse_order, :, :]
        p_w = torch.cat(Ps, dim=-2)[..., self.inverse_order, :]
        return p_w, R_w

    def capsules(self, theta: torch.Tensor, phi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Capsule ends in the world and their radii.

        Parameters
        ----------
        theta : Tensor (..., N_POSE)
        phi : Tensor (N_SHAPE,)

        Returns
        -------
        ends : Tensor (..., K, 2, 3), metres, world (end a, end b of each capsule)
        radii : Tensor (K, 2), metres
        joints : Tensor (..., 21, 3), metres, world joint positions
        """
        off = self.offsets(phi)
        p_w, R_w = self.forward_kinematics(theta, off)
        off_z = torch.cat([off, torch.zeros_like(off[:1])], dim=0)
        gscale = torch.exp(phi[0] + phi[self.cap_e_girth])
        v = self.cap_frac[:, None] * off_z[self.cap_child] + self.cap_e * gscale[:, None]
        ends = p_w[..., self.cap_joint, :] + (R_w[..., self.cap_joint, :, :] @ v[..., None])[..., 0]
        ends = ends.reshape(ends.shape[:-2] + (N_CAPSULES, 2, 3))
        return ends, self.radii(phi).reshape(N_CAPSULES, 2), p_w

    def capsule_ends_jacobian(self, theta: torch.Tensor, phi: torch.Tensor):
        """Capsule ends and their analytic derivatives with respect to the pose.

        A rotation parameter ``k`` of joint ``m`` turns everything below ``m`` about the world axis
        ``w_k = R_w[parent(m)] J_l(omega_m) a_k`` (``J_l``: the left Jacobian of SO(3) at the
        joint's rotation vector ``omega_m``) through ``p_w[m]``, so ``dE/dtheta_k = w_k x (E - p_w[m])``;
        the root translation moves every end rigidly.

        Parameters
        ----------
        theta : Tensor (B, N_POSE)
        phi : Tensor (N_SHAPE,)

        Returns
        -------
        ends : Tensor (B, 2K, 3), metres, world (capsule-major: a then b)
        d_ends : Tensor (B, 2K, 3, N_POSE)
        radii : Tensor (2K,), metres
        """
        off = self.offsets(phi)
        J = len(DEFAULT_JOINTS)
        rv = (theta @ self.rot_axes).reshape(theta.shape[:-1] + (J, 3))
        p_w, R_w = self.forward_kinematics(theta, off)
        off_z = torch.cat([off, torch.zeros_like(off[:1])], dim=0)
        gscale = torch.exp(phi[0] + phi[self.cap_e_girth])
        v = self.cap_frac[:, None] * off_z[self.cap_child] + self.cap_e * gscale[:, None]
        ends = p_w[..., self.cap_joint, :] + (R_w[..., self.cap_joint, :, :] @ v[..., None])[..., 0]
        # world axes of every parameter
        m = self.param_joint
        om = rv[:, m]  # (B, P, 3) rotation vector of each parameter's joint
        Jl = left_jacobian(om)  # (B, P, 3, 3)
        ax_local = (Jl @ self.param_axis[None, :, :, None])[..., 0]  # (B, P, 3)
        par = self.parents[m].clamp(min=0)
        Rpar = torch.where((self.parents[m] >= 0)[None, :, None, None], R_w[:, par],
                           torch.eye(3, dtype=theta.dtype).expand(R_w.shape[0], len(m), 3, 3))
        ax_world = (Rpar @ ax_local[..., None])[..., 0]  # (B, P, 3)
        pivot = p_w[:, m]  # (B, P, 3)
        rel = ends[:, :, None, :] - pivot[:, None, :, :]  # (B, 2K, P, 3)
        d = torch.linalg.cross(ax_world[:, None].expand_as(rel), rel, dim=-1)
        d = d * (self.end_moves * self.param_is_rot.to(theta.dtype))[None, :, :, None]
        d = d.transpose(-1, -2).clone()  # (B, 2K, 3, P)
        d[..., 0:3] = torch.eye(3, dtype=theta.dtype)
        return ends, d, self.radii(phi)
