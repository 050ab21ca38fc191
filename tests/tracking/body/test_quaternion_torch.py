"""Torch quaternion twins equal the numpy ones (float64) and have correct gradients."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from capture.errors import ShapeError
from tracking.body import quaternion as qn
from tracking.body import quaternion_torch as qt


def _q(n, seed):
    return Rotation.random(n, random_state=seed).as_quat()


def test_match_numpy_float64():
    a, b = _q(100, 1), _q(100, 2)
    ta, tb = torch.from_numpy(a), torch.from_numpy(b)
    assert np.allclose(qt.quat_mul(ta, tb).numpy(), qn.quat_mul(a, b), atol=1e-15)
    assert np.allclose(qt.quat_conj(ta).numpy(), qn.quat_conj(a))
    assert np.allclose(qt.quat_normalize(3 * ta).numpy(), a, atol=1e-15)
    assert np.allclose(qt.quat_to_matrix(ta).numpy(), qn.quat_to_matrix(a), atol=1e-15)
    R = qn.quat_to_matrix(a)
    assert np.allclose(qt.matrix_to_quat(torch.from_numpy(R)).numpy(), qn.matrix_to_quat(R), atol=1e-14)
    v = np.random.default_rng(3).normal(size=(100, 3))
    assert np.allclose(qt.quat_rotate(ta, torch.from_numpy(v)).numpy(), qn.quat_rotate(a, v), atol=1e-14)
    axis = np.random.default_rng(4).normal(size=(100, 3))
    ang = np.random.default_rng(5).uniform(-3, 3, 100)
    assert np.allclose(
        qt.quat_from_axis_angle(torch.from_numpy(axis), torch.from_numpy(ang)).numpy(), qn.quat_from_axis_angle(axis, ang), atol=1e-15
    )
    e = np.random.default_rng(6).uniform(-3, 3, (100, 3))
    for order in ("ZYX", "XYZ", "YXZ", "ZXZ"):
        for intrinsic in (True, False):
            assert np.allclose(
                qt.quat_from_euler(torch.from_numpy(e), order, intrinsic).numpy(), qn.quat_from_euler(e, order, intrinsic), atol=1e-15
            )
    assert np.allclose(qt.quat_from_euler(torch.from_numpy(e[:, :2]), "YX").numpy(), qn.quat_from_euler(e[:, :2], "YX"))


def test_gradients_finite_differences():
    q = torch.from_numpy(_q(3, 7) * 1.3).requires_grad_(True)
    assert torch.autograd.gradcheck(qt.quat_to_matrix, (q,))
    b = torch.from_numpy(_q(3, 8)).requires_grad_(True)
    assert torch.autograd.gradcheck(qt.quat_mul, (q, b))
    v = torch.randn(3, 3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(qt.quat_rotate, (q, v))
    e = torch.tensor([[0.3, -1.1, 2.0], [1.0, 0.2, -0.4]], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: qt.quat_from_euler(x, "ZYX"), (e,))
    R = torch.from_numpy(qn.quat_to_matrix(_q(3, 9))).requires_grad_(True)
    assert torch.autograd.gradcheck(qt.matrix_to_quat, (R,))


def test_float32_and_shapes():
    q = torch.from_numpy(_q(5, 10)).float()
    R = qt.quat_to_matrix(q)
    assert R.dtype == torch.float32 and R.shape == (5, 3, 3)
    with pytest.raises(ShapeError):
        qt.quat_to_matrix(torch.zeros(5, 3))
    with pytest.raises(ShapeError):
        qt.quat_mul(np.zeros(4), torch.zeros(4))
