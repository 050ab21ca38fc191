"""Forward kinematics: numpy against a per-joint 4x4 matrix chain, torch against numpy, and
torch gradients against finite differences."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from capture.errors import ShapeError
from tracking.body.kinematics import (
    forward_kinematics,
    forward_kinematics_torch,
    global_transforms,
    global_transforms_torch,
    motion_forward_kinematics,
)
from tracking.body.motion import Motion
from tracking.body.skeleton import Skeleton, default_skeleton


def random_skeleton(J, rng, chain=False):
    parents = [-1] + [j - 1 if chain else int(rng.integers(0, j)) for j in range(1, J)]
    return Skeleton(tuple(f"j{j}" for j in range(J)), tuple(parents), rng.normal(size=(J, 3)) * 0.3)


def chain_reference(sk, root, quats, local_t=None):
    """Straightforward per-frame, per-joint product of 4x4 local matrices (Python loops)."""
    F, J = quats.shape[:2]
    out = np.zeros((F, J, 4, 4))
    for f in range(F):
        for j in range(J):
            L = np.eye(4)
            L[:3, :3] = Rotation.from_quat(quats[f, j]).as_matrix()
            if j == 0:
                L[:3, 3] = root[f]
                out[f, j] = L
            else:
                L[:3, 3] = sk.rest_offsets_m[j] if local_t is None else local_t[f, j]
                out[f, j] = out[f, sk.parents[j]] @ L
    return out


@pytest.mark.parametrize("chain", [True, False])
def test_fk_matches_matrix_chain(chain):
    rng = np.random.default_rng(1 + chain)
    sk = random_skeleton(12, rng, chain)
    F = 7
    q = Rotation.random(F * 12, random_state=3).as_quat().reshape(F, 12, 4)
    root = rng.normal(size=(F, 3))
    ref = chain_reference(sk, root, q)
    pos, rotw = forward_kinematics(sk, root, q)
    assert np.abs(pos - ref[..., :3, 3]).max() < 1e-12
    assert np.abs(Rotation.from_quat(rotw.reshape(-1, 4)).as_matrix().reshape(F, 12, 3, 3) - ref[..., :3, :3]).max() < 1e-12
    T = global_transforms(sk, root, q)
    assert np.abs(T - ref).max() < 1e-12
    # animated local translations
    lt = rng.normal(size=(F, 12, 3))
    ref2 = chain_reference(sk, root, q, lt)
    pos2, _ = forward_kinematics(sk, root, q, joint_translations_m=lt)
    assert np.abs(pos2 - ref2[..., :3, 3]).max() < 1e-12
    # other offsets (fitted bone lengths)
    sk3 = sk.scaled(1.3)
    pos3, _ = forward_kinematics(sk, root, q, rest_offsets_m=sk3.rest_offsets_m)
    assert np.allclose(pos3, forward_kinematics(sk3, root, q)[0], atol=1e-14)


def test_rest_pose_unbatched_and_nan():
    sk = default_skeleton()
    J = sk.n_joints
    ident = np.tile([0, 0, 0, 1.0], (J, 1))
    pos, rot = forward_kinematics(sk, sk.rest_offsets_m[0], ident)  # no frame axis
    assert pos.shape == (J, 3) and np.allclose(pos, sk.rest_positions_m(), atol=1e-15)
    q = np.tile(ident, (3, 1, 1))
    q[1] = np.nan
    pos, _ = forward_kinematics(sk, np.zeros((3, 3)), q)
    assert np.isnan(pos[1, 1:]).all() and np.isfinite(pos[[0, 2]]).all()  # the root keeps its given translation
    m = Motion(sk, 30, np.zeros((3, 3)), q)
    assert np.array_equal(motion_forward_kinematics(m)[0], pos, equal_nan=True)
    with pytest.raises(ShapeError):
        forward_kinematics(sk, np.zeros((3, 3)), q[:, :4])
    with pytest.raises(ShapeError):
        forward_kinematics(sk, np.zeros((2, 3)), q)


def test_root_orientation_is_world():
    sk = default_skeleton()
    q = np.tile([0, 0, 0, 1.0], (1, sk.n_joints, 1))
    q[0, 0] = Rotation.from_euler("y", 90, degrees=True).as_quat()  # turn to face +X
    pos, _ = forward_kinematics(sk, np.array([[1.0, 0.95, 0]]), q)
    rest = sk.rest_positions_m()
    # the left shoulder (+X at rest) goes to -Z after 90 degrees about +Y
    d = pos[0, sk.index("l_shoulder")] - pos[0, 0]
    assert np.allclose(d, [0.0, rest[6, 1] - rest[0, 1], -rest[6, 0]], atol=1e-12)


def test_torch_equals_numpy_float64():
    rng = np.random.default_rng(4)
    sk = random_skeleton(15, rng)
    F = 6
    q = Rotation.random(F * 15, random_state=5).as_quat().reshape(F, 15, 4)
    root = rng.normal(size=(F, 3))
    pos, rot = forward_kinematics(sk, root, q)
    tp, tr = forward_kinematics_torch(sk, torch.from_numpy(root), torch.from_numpy(q))
    assert tp.dtype == torch.float64
    assert np.abs(tp.numpy() - pos).max() < 1e-13
    assert np.abs(tr.numpy() - rot).max() < 1e-13  # both w >= 0
    T = global_transforms_torch(sk, torch.from_numpy(root), torch.from_numpy(q))
    assert np.abs(T.numpy() - global_transforms(sk, root, q)).max() < 1e-13
    lt = rng.normal(size=(F, 15, 3))
    tp2, _ = forward_kinematics_torch(sk, torch.from_numpy(root), torch.from_numpy(q), joint_translations=torch.from_numpy(lt))
    assert np.abs(tp2.numpy() - forward_kinematics(sk, root, q, joint_translations_m=lt)[0]).max() < 1e-13
    tp32, _ = forward_kinematics_torch(sk, torch.from_numpy(root).float(), torch.from_numpy(q).float())
    assert tp32.dtype == torch.float32 and np.abs(tp32.numpy() - pos).max() < 1e-5


def test_torch_gradient_matches_finite_differences():
    rng = np.random.default_rng(6)
    sk = random_skeleton(5, rng)
    q = torch.from_numpy(Rotation.random(5, random_state=7).as_quat().reshape(1, 5, 4) * 1.2).requires_grad_(True)
    root = torch.from_numpy(rng.normal(size=(1, 3))).requires_grad_(True)
    off = torch.from_numpy(sk.rest_offsets_m.copy()).requires_grad_(True)

    def f(root, q, off):
        return forward_kinematics_torch(sk, root, q, rest_offsets=off)[0]

    assert torch.autograd.gradcheck(f, (root, q, off), eps=1e-6, atol=1e-6)
    # and an explicit central difference on one rotation component against backward()
    loss = lambda qq: (f(root, qq, off) ** 2).sum()  # noqa: E731
    g = torch.autograd.grad(loss(q), q)[0]
    h = 1e-6
    for idx in [(0, 0, 0), (0, 3, 2), (0, 4, 3)]:
        e = torch.zeros_like(q)
        e[idx] = h
        fd = (loss(q + e) - loss(q - e)) / (2 * h)
        assert abs(fd.item() - g[idx].item()) < 1e-6 * max(1.0, abs(fd.item()))
