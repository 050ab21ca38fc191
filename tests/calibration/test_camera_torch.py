"""Torch projection: agreement with numpy, gradients vs finite differences, NaN handling."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from capture.errors import InputError, ShapeError
from calibration.camera import LENS_MODELS, project, unproject
from calibration.camera_torch import project_torch, unproject_torch

W, H = 1280, 720
CORE = [905.3, 910.7, 641.2, 357.9]
DIST = {
    "pinhole": [],
    "opencv4": [-0.28, 0.09, 1.2e-3, -5e-4],
    "opencv5": [-0.31, 0.12, 1.2e-3, -5e-4, -0.02],
    "opencv8": [0.52, -0.11, 1.2e-3, -5e-4, 0.012, 0.81, -0.05, 0.021],
    "opencv12": [0.52, -0.11, 1.2e-3, -5e-4, 0.012, 0.81, -0.05, 0.021, 1.1e-3, -2e-4, 6e-4, 1e-4],
}
MODELS = list(LENS_MODELS)


def intrinsics(model):
    return np.array(CORE + DIST[model])


def points_in_view(rng, n):
    x = rng.uniform(-0.95, 0.95, n) * (W / 2) / CORE[0]
    y = rng.uniform(-0.95, 0.95, n) * (H / 2) / CORE[1]
    z = rng.uniform(0.3, 20.0, n)
    return np.stack([x * z, y * z, z], axis=-1)


@pytest.mark.parametrize("model", MODELS)
def test_torch_matches_numpy(model):
    rng = np.random.default_rng(20)
    p = points_in_view(rng, 2000).reshape(4, 500, 3)
    k = intrinsics(model)
    q_np = project(p, model, k)
    q_t = project_torch(torch.from_numpy(p), model, torch.from_numpy(k))
    assert q_t.dtype == torch.float64 and q_t.shape == (4, 500, 2)
    np.testing.assert_allclose(q_t.numpy(), q_np, rtol=0, atol=1e-10)
    v_np = unproject(q_np, model, k)
    v_t = unproject_torch(torch.from_numpy(q_np), model, torch.from_numpy(k))
    np.testing.assert_allclose(v_t.numpy(), v_np, rtol=0, atol=1e-13)
    # numpy intrinsics are accepted too
    np.testing.assert_array_equal(project_torch(torch.from_numpy(p), model, k).numpy(), q_t.numpy())


@pytest.mark.parametrize("model", MODELS)
def test_project_gradcheck(model):
    rng = np.random.default_rng(21)
    p = torch.from_numpy(points_in_view(rng, 6)).requires_grad_(True)
    k = torch.from_numpy(intrinsics(model)).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda a, b: project_torch(a, model, b), (p, k), eps=1e-6, atol=1e-5, rtol=1e-4)
    assert torch.autograd.gradgradcheck(lambda a, b: project_torch(a, model, b), (p, k), eps=1e-6, atol=1e-4, rtol=1e-3)


@pytest.mark.parametrize("model", MODELS)
def test_unproject_gradcheck(model):
    rng = np.random.default_rng(22)
    k_np = intrinsics(model)
    q = torch.from_numpy(project(points_in_view(rng, 6), model, k_np)).requires_grad_(True)
    k = torch.from_numpy(k_np).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda a, b: unproject_torch(a, model, b), (q, k), eps=1e-6, atol=1e-7, rtol=1e-5)


def test_unproject_gradient_inverts_projection_jacobian():
    """d(ray)/d(pixel) is the inverse of d(pixel)/d(normalised point) at Z = 1."""
    model = "opencv8"
    k = torch.from_numpy(intrinsics(model))
    p = torch.tensor([[0.3, -0.2, 1.0]], dtype=torch.float64)
    q = project_torch(p, model, k)[0]
    Jp = torch.autograd.functional.jacobian(lambda xy: project_torch(torch.cat([xy, torch.ones(1, dtype=xy.dtype)]), model, k), p[0, :2])
    Ju = torch.autograd.functional.jacobian(lambda qq: unproject_torch(qq, model, k)[:2], q)
    np.testing.assert_allclose((Ju @ Jp).numpy(), np.eye(2), atol=1e-10)


def test_failures_are_nan_with_clean_gradients():
    model = "opencv8"
    k = torch.from_numpy(intrinsics(model)).requires_grad_(True)
    p = torch.tensor(
        [[0.1, 0.2, 1.0], [0.1, 0.2, 0.0], [0.1, 0.2, -1.0], [float("nan"), 0.2, 1.0], [0.0, 0.0, float("inf")], [0.2, 0.1, 2.0]],
        dtype=torch.float64,
        requires_grad=True,
    )
    q = project_torch(p, model, k)
    assert torch.isfinite(q[[0, 5]]).all() and torch.isnan(q[1:5]).all()
    q[torch.isfinite(q)].sum().backward()
    assert torch.isfinite(k.grad).all() and torch.isfinite(p.grad).all()
    assert (p.grad[1:5] == 0).all() and (p.grad[[0, 5]] != 0).any()
    # unproject: NaN pixel and pixel beyond the fold of a strong barrel lens -> NaN, clean gradients
    kb = torch.tensor([500.0, 500.0, 320.0, 240.0, -0.5, 0.0, 0.0, 0.0], dtype=torch.float64, requires_grad=True)
    qq = torch.tensor([[370.0, 250.0], [float("nan"), 240.0], [320 + 500 * 0.8, 240.0], [320 + 500 * 2.0, 240.0]],
                      dtype=torch.float64, requires_grad=True)
    v = unproject_torch(qq, "opencv4", kb)
    assert torch.isfinite(v[0]).all() and torch.isnan(v[1:]).all()
    v[0].sum().backward()
    assert torch.isfinite(kb.grad).all() and torch.isfinite(qq.grad).all()
    np.testing.assert_allclose(v.detach().numpy(), unproject(qq.detach().numpy(), "opencv4", kb.detach().numpy()), atol=1e-15)


def test_float32_and_shapes():
    rng = np.random.default_rng(23)
    model = "opencv5"
    p64 = points_in_view(rng, 100)
    k64 = intrinsics(model)
    q32 = project_torch(torch.from_numpy(p64).float(), model, torch.from_numpy(k64).float())
    assert q32.dtype == torch.float32
    np.testing.assert_allclose(q32.numpy(), project(p64, model, k64), atol=2e-3)
    v32 = unproject_torch(q32, model, torch.from_numpy(k64).float())
    assert v32.dtype == torch.float32 and torch.isfinite(v32).all()
    np.testing.assert_allclose(v32[:, :2].numpy(), (p64 / p64[:, 2:])[:, :2], atol=1e-5)
    # batched intrinsics (one per camera) broadcast against the points
    ks = torch.from_numpy(np.stack([k64, k64 * 1.05]))[:, None]  # (2, 1, 9)
    q = project_torch(torch.from_numpy(p64)[None], model, ks)
    assert q.shape == (2, 100, 2)
    np.testing.assert_allclose(q[1].numpy(), project(p64, model, k64 * 1.05), atol=1e-10)
    with pytest.raises(ShapeError, match="points_cam"):
        project_torch(torch.zeros(4, 2), model, ks)
    with pytest.raises(ShapeError, match="intrinsics.*opencv5"):
        project_torch(torch.zeros(4, 3), model, torch.zeros(8))
    with pytest.raises(ShapeError, match="pixels"):
        unproject_torch(torch.zeros(4, 3), model, torch.from_numpy(k64))
    with pytest.raises(InputError, match="model"):
        project_torch(torch.zeros(4, 3), "bogus", torch.zeros(8))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device on this machine")
def test_cuda_matches_cpu():
    rng = np.random.default_rng(24)
    model = "opencv8"
    p = torch.from_numpy(points_in_view(rng, 1000))
    k = torch.from_numpy(intrinsics(model))
    q = project_torch(p.cuda(), model, k.cuda())
    assert q.device.type == "cuda"
    np.testing.assert_allclose(q.cpu().numpy(), project_torch(p, model, k).numpy(), atol=1e-9)
    v = unproject_torch(q, model, k.cuda())
    np.testing.assert_allclose(v.cpu().numpy(), unproject_torch(q.cpu(), model, k).numpy(), atol=1e-12)
