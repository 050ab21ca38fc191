"""Differentiable twins of :func:`calibration.camera.project` / :func:`~calibration.camera.unproject` in torch.

Same lens models and formulae as :mod:`calibration.camera` (the distortion polynomial is the
very same array-generic code). Both functions work in any floating dtype and on any device,
and are differentiable with respect to the points/pixels and to the intrinsics.

:func:`unproject_torch` runs Newton's method without building a graph, then takes one Newton
step from the (detached) solution with autograd on. Its value is the solution and its
gradient is the implicit-function gradient ``d x / d theta = -J^-1 d f / d theta``,
``d x / d q = J^-1 d(normalised target)/d q``, exact at convergence.
"""

from __future__ import annotations

import torch

from capture.errors import ShapeError
from calibration.camera import (
    DIST_NAMES,
    NEWTON_ACCEPT_EPS,
    NEWTON_MAX_ITER,
    NEWTON_STOP_EPS,
    check_model,
    distort_normalized,
    distort_normalized_jacobian,
    in_valid_region,
)

__all__ = ["project_torch", "unproject_torch"]


def _prepare(arr, name: str, last: int, like: torch.Tensor | None = None) -> torch.Tensor:
    if not isinstance(arr, torch.Tensor):
        try:
            arr = torch.as_tensor(
                arr,
                dtype=like.dtype if like is not None else torch.get_default_dtype(),
                device=like.device if like is not None else None,
            )
        except (TypeError, ValueError, RuntimeError) as e:
            raise ShapeError(f"{name}: expected a numeric tensor of shape (..., {last}) ({e})") from None
    if arr.ndim < 1 or arr.shape[-1] != last:
        raise ShapeError(f"{name}: expected shape (..., {last}), got {tuple(arr.shape)}")
    if not arr.is_floating_point():
        arr = arr.to(like.dtype if like is not None and like.is_floating_point() else torch.get_default_dtype())
    return arr


def _intrinsics(intrinsics, model: str, like: torch.Tensor) -> tuple[torch.Tensor, int]:
    D = check_model(model)
    n = 4 + D
    try:
        k = _prepare(intrinsics, "intrinsics", n, like)
    except ShapeError as e:
        raise ShapeError(
            f"{e}; model {model!r} needs fx, fy, cx, cy" + (", " + ", ".join(DIST_NAMES[:D]) if D else "")
        ) from None
    if k.device != like.device:
        raise ShapeError(f"intrinsics: on {k.device}, points on {like.device}; put both on one device")
    return k, D


def _coeffs(k: torch.Tensor, D: int) -> list:
    return [k[..., 4 + i] if i < D else 0.0 for i in range(12)]


def project_torch(points_cam: torch.Tensor, model: str, intrinsics) -> torch.Tensor:
    """Project camera-frame points to pixels (differentiable).

    Parameters
    ----------
    points_cam : (..., 3) Tensor, floating, metres, camera frame
    model : str
        One of :data:`calibration.camera.LENS_MODELS`.
    intrinsics : (4+D,) or (..., 4+D) Tensor (or array-like, converted to the points' dtype)
        ``fx, fy, cx, cy`` then the distortion terms; leading dimensions broadcast against
        those of ``points_cam``.

    Returns
    -------
    pixels : (..., 2) Tensor, pixels
        NaN for points with ``Z <= 0`` (their gradient is zero, not NaN) or NaN input.
    """
    p = _prepare(points_cam, "points_cam", 3)
    k, D = _intrinsics(intrinsics, model, p)
    good = (p[..., 2] > 0) & torch.isfinite(p).all(dim=-1)
    # Points that fail are replaced by (0, 0, 1) before any arithmetic, so that no inf/NaN enters
    # the graph: their pixels are NaN, their gradients zero, and the intrinsics' gradients clean.
    safe = torch.tensor([0.0, 0.0, 1.0], dtype=p.dtype, device=p.device)
    p = torch.where(good.unsqueeze(-1), p, safe)
    x = p[..., 0] / p[..., 2]
    y = p[..., 1] / p[..., 2]
    if D:
        x, y = distort_normalized(x, y, _coeffs(k, D))
    u = k[..., 0] * x + k[..., 2]
    v = k[..., 1] * y + k[..., 3]
    q = torch.stack(torch.broadcast_tensors(u, v), dim=-1)
    nan = torch.tensor(float("nan"), dtype=q.dtype, device=q.device)
    return torch.where(good.unsqueeze(-1), q, nan)


def _newton(xt: torch.Tensor, yt: torch.Tensor, d: list) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Solve distort(x, y) = (xt, yt) without a graph; returns x, y, ok (all broadcast shape)."""
    eps = torch.finfo(xt.dtype).eps
    scale = 1.0 + torch.hypot(xt, yt)
    stop = NEWTON_STOP_EPS * eps * scale
    accept = NEWTON_ACCEPT_EPS * eps * scale
    x, y = xt.clone(), yt.clone()
    active = torch.isfinite(xt) & torch.isfinite(yt)
    res = torch.full_like(xt, float("inf"))
    for it in range(NEWTON_MAX_ITER + 1):
        fx, fy, j00, j01, j10, j11 = distort_normalized_jacobian(x, y, d)
        ex, ey = fx - xt, fy - yt
        r = torch.hypot(ex, ey)
        dt = j00 * j11 - j01 * j10
        res = torch.where(active, r, res)
        if it == NEWTON_MAX_ITER:
            break
        # step every active point, those converging now included (one polishing step)
        step = active & torch.isfinite(r) & (dt != 0)
        sx = (j11 * ex - j01 * ey) / dt
        sy = (-j10 * ex + j00 * ey) / dt
        x = torch.where(step, x - sx, x)
        y = torch.where(step, y - sy, y)
        active = step & (r > stop)
        if not bool(active.any()):
            break
    ok = (res <= accept) & in_valid_region(x, y, d)
    return x, y, ok


def unproject_torch(pixels: torch.Tensor, model: str, intrinsics) -> torch.Tensor:
    """Camera-frame rays (Z = 1) through pixels (differentiable).

    Parameters
    ----------
    pixels : (..., 2) Tensor, floating, pixels
    model : str
        One of :data:`calibration.camera.LENS_MODELS`.
    intrinsics : (4+D,) or (..., 4+D) Tensor (or array-like)
        As for :func:`project_torch`.

    Returns
    -------
    rays_cam : (..., 3) Tensor, camera frame
        ``(x, y, 1)`` with normalised undistorted coordinates; NaN where the distortion cannot be
        inverted (no convergence, or beyond the fold of the model) or the input is NaN.
    """
    q = _prepare(pixels, "pixels", 2)
    k, D = _intrinsics(intrinsics, model, q)
    finite = torch.isfinite(q).all(dim=-1, keepdim=True)
    q = torch.where(finite, q, torch.zeros_like(q))  # no NaN in the graph; masked again below
    xt = (q[..., 0] - k[..., 2]) / k[..., 0]
    yt = (q[..., 1] - k[..., 3]) / k[..., 1]
    xt, yt = torch.broadcast_tensors(xt, yt)
    if D:
        d = _coeffs(k, D)
        with torch.no_grad():
            d0 = [c.detach() if isinstance(c, torch.Tensor) else c for c in d]
            x0, y0, ok = _newton(xt.detach(), yt.detach(), d0)
            _, _, j00, j01, j10, j11 = distort_normalized_jacobian(x0, y0, d0)
            dt = j00 * j11 - j01 * j10
            safe = ok & (dt != 0)
            x0 = torch.where(safe, x0, torch.zeros_like(x0))
            y0 = torch.where(safe, y0, torch.zeros_like(y0))
            dt = torch.where(safe, dt, torch.ones_like(dt))
        # one Newton step with the graph on: value unchanged (residual ~ 0), gradient implicit.
        fx, fy = distort_normalized(x0, y0, d)
        ex, ey = fx - xt, fy - yt
        x = x0 - (j11 * ex - j01 * ey) / dt
        y = y0 - (-j10 * ex + j00 * ey) / dt
        nan = torch.tensor(float("nan"), dtype=x.dtype, device=x.device)
        x = torch.where(safe, x, nan)
        y = torch.where(safe, y, nan)
    else:
        x, y = xt, yt
    x, y = torch.broadcast_tensors(x, y)
    bad = ~(torch.isfinite(x) & torch.isfinite(y) & finite[..., 0])
    v = torch.stack([x, y, torch.ones_like(x)], dim=-1)
    nan = torch.tensor(float("nan"), dtype=v.dtype, device=v.device)
    return torch.where(bad.unsqueeze(-1), nan, v)
