"""Fitting the capsule body to silhouettes: the energy, its Jacobian and a Levenberg-Marquardt solver.

For every camera the capsules are projected (the rig's lens model, distortion included): each
becomes a 2D capsule between its projected ends with radii ``f r / z``. Two data terms compare
that with the camera's foreground mask, both distances in pixels, both cheap:

- *model inside silhouette*: points on each projected capsule (along its axis and along both
  outlines at 70 % of the radius) should lie on foreground; the residual is the mask's outside
  distance transform sampled there (bilinear), zero on foreground.
- *silhouette covered by model*: sampled foreground pixels should be covered by some capsule;
  the residual is the pixel's distance to the nearest projected capsule's outline, zero inside.

Together they are a symmetric chamfer distance between the silhouette and the model's outline,
with a wide basin (unlike an overlap score, it pulls a limb back from wherever it strayed). Both
are robustified by iteratively reweighted least squares (Geman-McClure weights), so foreground
that no body part can explain (a person in the background, a bad mask) stops pulling once it is
far from the model. Priors: a constant-velocity prediction, joint limits and a weak pull of the
spine, neck, clavicles, wrists and head towards rest.

Everything is batched over a leading dimension ``B`` (frames, or hypotheses of one frame) and the
45 x 45 normal equations are solved batched. The pose Jacobian is analytic: the kinematic part
from the joints' world axes (:meth:`TorchBody.capsule_ends_jacobian`), the lens by forward
differences of the projection of each capsule end, then the chain rule through the capsules'
2D ends and radii (the inside term through the distance map's gradient, the cover term through
the nearest capsule only). The shape Jacobian, needed on a few frames only, is computed by
forward-mode automatic differentiation; so is a reference pose Jacobian the tests compare with.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from torch.func import jacfwd

from calibration.camera import LENS_MODELS
from calibration.camera_torch import project_torch
from tracking.body.body_model import LAYOUT, N_POSE
from tracking.body.body_model_torch import TorchBody

__all__ = ["CameraTensors", "Observations", "FitWeights", "robust_cost", "fit_pose", "fit_shape", "capsules_2d", "data_residuals"]

# points sampled on each projected capsule: fractions along it, and offsets across it (of the radius)
_T = torch.tensor([0.0, 0.25, 0.5, 0.75, 1.0])
_S = torch.tensor([-0.7, 0.0, 0.7])


@dataclass(frozen=True)
class CameraTensors:
    """The cameras, at the resolution the masks are processed at, as tensors.

    Attributes
    ----------
    R : Tensor (C, 3, 3), t : Tensor (C, 3)
        World to camera.
    intrinsics : Tensor (C, 4 + D), every camera in one lens model (``model``; lower models padded with zeros)
    model : str
    sizes : Tensor (C, 2), (width, height) pixels
    focal : Tensor (C,), mean focal length, pixels
    """

    R: torch.Tensor
    t: torch.Tensor
    intrinsics: torch.Tensor
    model: str
    sizes: torch.Tensor
    focal: torch.Tensor

    @classmethod
    def from_cameras(cls, cameras, dtype=torch.float32) -> "CameraTensors":
        """Build from :class:`calibration.camera.Camera` objects (already at processing resolution)."""
        from calibration.rotation import rodrigues_to_matrix

        D = max(LENS_MODELS[c.model] for c in cameras)
        model = {v: k for k, v in LENS_MODELS.items()}[D]
        K = np.zeros((len(cameras), 4 + D))
        for i, c in enumerate(cameras):
            K[i, : len(c.intrinsics)] = c.intrinsics
        R = np.stack([rodrigues_to_matrix(c.rt_cam_world[:3]) for c in cameras])
        t = np.stack([c.rt_cam_world[3:] for c in cameras])
        sizes = np.array([c.image_size for c in cameras], dtype=np.float64)
        kw = dict(dtype=dtype)
        return cls(torch.as_tensor(R, **kw), torch.as_tensor(t, **kw), torch.as_tensor(K, **kw), model,
                   torch.as_tensor(sizes, **kw), torch.as_tensor(0.5 * (K[:, 0] + K[:, 1]), **kw))

    def subset(self, idx) -> "CameraTensors":
        idx = torch.as_tensor(idx, dtype=torch.long)
        return CameraTensors(self.R[idx], self.t[idx], self.intrinsics[idx], self.model, self.sizes[idx], self.focal[idx])

    @property
    def n(self) -> int:
        return int(self.R.shape[0])


@dataclass(frozen=True)
class Observations:
    """What the cameras see in a batch of ``B`` frames (or hypotheses).

    Attributes
    ----------
    dt : Tensor (B, C, 3, H, W)
        Distance (pixels) from each pixel to the nearest foreground pixel (0 on foreground),
        then its x and y derivatives; padded to the largest camera.
    fg : Tensor (B, C, N, 2)
        Foreground pixel samples (x, y), pixels.
    fg_w : Tensor (B, C, N)
        Their weights (0 for padding).
    cam_w : Tensor (B, C)
        Per-camera weight (0: ignore this camera in this frame).
    """

    dt: torch.Tensor
    fg: torch.Tensor
    fg_w: torch.Tensor
    cam_w: torch.Tensor

    def expand(self, B: int) -> "Observations":
        """The same single-frame observations for ``B`` hypotheses."""
        return Observations(*(x.expand((B,) + tuple(x.shape[1:])) for x in (self.dt, self.fg, self.fg_w, self.cam_w)))


@dataclass(frozen=True)
class FitWeights:
    """Weights and scales of the energy's terms (see the module docstring).

    Attributes
    ----------
    inside, cover : float
        Weights of the two data terms (per residual, pixels).
    robust_px : float
        Geman-McClure scale of the data residuals, pixels at processing resolution.
    sigma_pred : (N_POSE,) array
        Standard deviation of each parameter about its prediction (metres, radians); None: no
        prediction term.
    limit_rad : float
        Joint-limit excess that costs as much as one pixel of data residual.
    rest_sigma : float
        Standard deviation of the weakly constrained joints about rest, radians.
    """

    inside: float = 1.0
    cover: float = 1.0
    robust_px: float = 6.0
    sigma_pred: np.ndarray | None = None
    limit_rad: float = 0.02
    rest_sigma: float = 0.6
    cover_scale: float = field(default=1.0)


# joints pulled weakly towards rest
_REST_JOINTS = ("spine", "chest", "neck", "head", "l_clavicle", "r_clavicle", "l_wrist", "r_wrist", "l_ankle",
                "r_ankle")
_REST_MASK = np.zeros(N_POSE)
for _n in _REST_JOINTS:
    _REST_MASK[LAYOUT.slices[_n]] = 1.0


def capsules_2d(ends: torch.Tensor, radii: torch.Tensor, cams: CameraTensors):
    """Project capsules into every camera.

    Parameters
    ----------
    ends : Tensor (B, K, 2, 3), metres, world
    radii : Tensor (K, 2), metres
    cams : CameraTensors (C cameras)

    Returns
    -------
    ends_px : Tensor (B, C, K, 2, 2), pixels (NaN-free: points behind a camera are moved to 0)
    radii_px : Tensor (B, C, K, 2), pixels
    ok : Tensor (B, C, K), bool, both ends in front of the camera
    """
    X = torch.einsum("cij,bkej->bckei", cams.R, ends) + cams.t[None, :, None, None, :]
    z = X[..., 2]
    ok = (z > 0.05).all(-1)
    Xs = torch.where((z > 0.05)[..., None], X, torch.tensor([0.0, 0.0, 1.0], dtype=X.dtype))
    K = cams.intrinsics[None, :, None, None, :]
    px = project_torch(Xs, cams.model, K)
    zs = torch.where(z > 0.05, z, torch.ones_like(z))
    rpx = cams.focal[None, :, None, None] * radii[None, None] / zs
    return px, rpx, ok


def _sample_dt(dt: torch.Tensor, pts: torch.Tensor, sizes_pad: torch.Tensor, channels: int = 1) -> torch.Tensor:
    """Bilinear samples of the first ``channels`` of dt (B, C, 3, H, W) at pts (B, C, M, 2):
    (B, C, M) for one channel, (B, C, channels, M) otherwise."""
    B, C = dt.shape[:2]
    H, W = dt.shape[-2:]
    gx = (pts[..., 0] + 0.5) / W * 2 - 1
    gy = (pts[..., 1] + 0.5) / H * 2 - 1
    grid = torch.stack([gx, gy], -1).reshape(B * C, 1, -1, 2)
    src = dt[:, :, :channels].reshape(B * C, channels, H, W)
    out = torch.nn.functional.grid_sample(src, grid.to(src.dtype), mode="bilinear", padding_mode="border",
                                          align_corners=False).to(pts.dtype)
    return out.reshape(B, C, -1) if channels == 1 else out.reshape(B, C, channels, -1)


def _caps_2d(theta, phi, body: TorchBody, cams: CameraTensors):
    """Projected capsules: a, b (B, C, K, 2), ra, rb (B, C, K) pixels, ok (B, C, K)."""
    ends, radii, _ = body.capsules(theta, phi)
    px, rpx, ok = capsules_2d(ends, radii, cams)
    return px[..., 0, :], px[..., 1, :], rpx[..., 0], rpx[..., 1], ok


def _inside_points(a, b, ra, rb):
    """Points on each projected capsule (axis and outlines at 70 % of the radius): (B, C, K * 15, 2)."""
    ab = b - a
    n = torch.stack([-ab[..., 1], ab[..., 0]], -1) / torch.sqrt((ab * ab).sum(-1, keepdim=True) + 1e-6)
    T = _T.to(a.dtype)
    S = _S.to(a.dtype)
    c = a[..., None, :] + T[:, None] * ab[..., None, :]  # (B, C, K, 5, 2)
    r = ra[..., None] + T * (rb - ra)[..., None]  # (B, C, K, 5)
    pts = c[..., None, :] + (S[:, None] * r[..., None, None]) * n[..., None, None, :]  # (B, C, K, 5, 3, 2)
    B, C, K = pts.shape[:3]
    return pts.reshape(B, C, K * 15, 2)


def _inside_mask(pts, ok, cams: CameraTensors, obs: Observations):
    W = cams.sizes[None, :, None, 0]
    H = cams.sizes[None, :, None, 1]
    inside_img = (pts[..., 0] >= 0) & (pts[..., 0] <= W - 1) & (pts[..., 1] >= 0) & (pts[..., 1] <= H - 1)
    return (inside_img & ok.repeat_interleave(15, dim=-1)).to(pts.dtype) * obs.cam_w[..., None]


def _cover(a, b, ra, rb, ok, obs: Observations, partials: bool):
    """Cover residuals (B, C, N) (distance outside the nearest projected capsule, >= 0) and, on
    request, their partial derivatives with respect to that capsule's (a, b, ra, rb): (B, C, N, 6),
    with the capsule index (B, C, N)."""
    qx, qy = obs.fg[..., 0, None].to(a.dtype), obs.fg[..., 1, None].to(a.dtype)  # (B, C, N, 1)
    ax, ay = a[..., None, :, 0], a[..., None, :, 1]  # (B, C, 1, K)
    abx, aby = (b[..., 0] - a[..., 0])[..., None, :], (b[..., 1] - a[..., 1])[..., None, :]
    L2 = abx * abx + aby * aby + 1e-6
    aqx, aqy = qx - ax, qy - ay  # (B, C, N, K)
    t = ((aqx * abx + aqy * aby) / L2).clamp(0.0, 1.0)
    dx, dy = aqx - t * abx, aqy - t * aby
    dist = torch.sqrt(dx * dx + dy * dy + 1e-6)
    d = dist - (ra[..., None, :] + t * (rb - ra)[..., None, :])
    d = torch.where(ok[..., None, :], d, torch.full_like(d, 1e4))
    dmin, k = d.min(-1)
    r = torch.relu(dmin)
    if not partials:
        return r, None, None
    kk = k[..., None]
    ts = t.gather(-1, kk)[..., 0]
    ds = dist.gather(-1, kk)[..., 0]
    ux, uy = dx.gather(-1, kk)[..., 0] / ds, dy.gather(-1, kk)[..., 0] / ds
    on = (dmin > 0).to(r.dtype)
    s0, s1 = (1 - ts) * on, ts * on
    part = torch.stack([-ux * s0, -uy * s0, -ux * s1, -uy * s1, -s0, -s1], -1)
    return r, part, k


def data_residuals(theta: torch.Tensor, phi: torch.Tensor, body: TorchBody, cams: CameraTensors, obs: Observations,
                   w: FitWeights):
    """The two data terms (not reweighted), pixels, and their masks.

    Returns
    -------
    r_in, m_in : Tensor (B, C, K * 15)
    r_cov, m_cov : Tensor (B, C, N)
    """
    a, b, ra, rb, ok = _caps_2d(theta, phi, body, cams)
    pts = _inside_points(a, b, ra, rb)
    r_in = _sample_dt(obs.dt, pts, cams.sizes)
    m_in = _inside_mask(pts, ok, cams, obs)
    r_cov, _, _ = _cover(a, b, ra, rb, ok, obs, partials=False)
    return r_in, m_in, r_cov, obs.fg_w * obs.cam_w[..., None]


def _cauchy_sqrt_weight(r: torch.Tensor, s: float) -> torch.Tensor:
    """Square roots of the IRLS weights of the Cauchy loss s^2 log(1 + r^2 / s^2)."""
    return torch.rsqrt(1.0 + (r / s) ** 2)


def _cauchy(r: torch.Tensor, s: float) -> torch.Tensor:
    return s * s * torch.log1p((r / s) ** 2)


def prior_residuals(theta: torch.Tensor, body: TorchBody, w: FitWeights, pred: torch.Tensor | None):
    """Prior residuals (B, P'): prediction, joint limits, rest."""
    out = []
    if pred is not None and w.sigma_pred is not None:
        sig = torch.as_tensor(w.sigma_pred, dtype=theta.dtype)
        out.append((theta - pred) / sig)
    excess = torch.relu(theta @ body.limit_rows.T - body.limit_bounds)
    out.append(excess / w.limit_rad)
    rest = torch.as_tensor(_REST_MASK / w.rest_sigma, dtype=theta.dtype)
    out.append(theta * rest)
    return torch.cat(out, -1)


def _term_scales(obs: Observations, w: FitWeights, K: int) -> tuple[float, float]:
    """Per-residual weights of the two data terms: each camera's inside term counts as much as
    its cover term whatever the number of foreground samples."""
    n_cov = max(1, obs.fg.shape[-2])
    return w.inside / np.sqrt(15.0), w.cover * w.cover_scale * np.sqrt(K / n_cov)


def robust_cost(theta, phi, body, cams, obs, w, pred) -> torch.Tensor:
    """The energy the solver minimises, per batch element: Tensor (B,)."""
    with torch.no_grad():
        r_in, m_in, r_cov, m_cov = data_residuals(theta, phi, body, cams, obs, w)
        s_in, s_cov = _term_scales(obs, w, r_in.shape[-1] // 15)
        e = (s_in**2 * m_in * _cauchy(r_in, w.robust_px)).flatten(1).sum(-1)
        e = e + (s_cov**2 * m_cov * _cauchy(r_cov, w.robust_px)).flatten(1).sum(-1)
        pri = prior_residuals(theta, body, w, pred)
        return e + (pri * pri).sum(-1)


def _linearize_autograd(theta, phi, body, cams, obs, w, pred, free, wrt: str = "pose", shape_prior=None):
    """Weighted residuals (B, M) and their Jacobian (B, M, P) at ``theta`` (IRLS weights from here).

    ``wrt="pose"``: the Jacobian with respect to each element's own pose (P = N_POSE);
    ``wrt="shape"``: with respect to the shared shape ``phi`` (P = N_SHAPE; the prior rows are then
    those of ``shape_prior = (phi_mean, sigma)``, pose priors are constant and left out).
    """
    B = theta.shape[0]
    P = theta.shape[1] if wrt == "pose" else phi.shape[0]

    def small(delta):
        if wrt == "pose":
            th, ph = theta + delta * free, phi
            pri = prior_residuals(th, body, w, pred)
        else:
            th, ph = theta, phi + delta * free
            mean, sig = shape_prior
            pri = ((ph - mean) / sig).expand(B, -1)
        a, b, ra, rb, ok = _caps_2d(th, ph, body, cams)
        pts = _inside_points(a, b, ra, rb)
        r_in = _sample_dt(obs.dt, pts, cams.sizes)
        caps = torch.cat([a, b, ra[..., None], rb[..., None]], -1)
        return (r_in, caps, pri), (r_in, caps, pri, ok, pts)

    zero = torch.zeros(P, dtype=theta.dtype)
    (J_in, J_caps, J_pri), (r_in, caps, pri, ok, pts) = jacfwd(small, has_aux=True)(zero)
    a, b, ra, rb = caps[..., 0:2], caps[..., 2:4], caps[..., 4], caps[..., 5]
    r_cov, part, k = _cover(a, b, ra, rb, ok, obs, partials=True)
    # cover Jacobian: chain rule through the nearest capsule's (a, b, ra, rb)
    Bc, C, N = k.shape
    Jsel = J_caps.gather(2, k[..., None, None].expand(Bc, C, N, 6, P))  # (B, C, N, 6, P)
    J_cov = (part[..., None] * Jsel).sum(-2)
    m_in = _inside_mask(pts, ok, cams, obs)
    m_cov = obs.fg_w * obs.cam_w[..., None]
    s_in, s_cov = _term_scales(obs, w, r_in.shape[-1] // 15)
    w_in = (m_in * _cauchy_sqrt_weight(r_in, w.robust_px) * s_in)
    w_cov = (m_cov * _cauchy_sqrt_weight(r_cov, w.robust_px) * s_cov)
    r = torch.cat([(r_in * w_in).reshape(B, -1), (r_cov * w_cov).reshape(B, -1), pri], -1)
    J = torch.cat([(J_in * w_in[..., None]).reshape(B, -1, P), (J_cov * w_cov[..., None]).reshape(B, -1, P), J_pri], 1)
    return r, J


def _project_with_jacobian(ends: torch.Tensor, d_ends: torch.Tensor, radii: torch.Tensor, cams: CameraTensors):
    """Capsule ends in every camera with their pose derivatives.

    ends (B, E, 3), d_ends (B, E, 3, P), radii (E,) -> px (B, C, E, 2), d_px (B, C, E, 2, P),
    rho (B, C, E), d_rho (B, C, E, P), ok (B, C, E)
    """
    X = torch.einsum("cij,bej->bcei", cams.R, ends) + cams.t[None, :, None, :]
    dX = torch.einsum("cij,bejp->bceip", cams.R, d_ends)
    z = X[..., 2]
    ok = z > 0.05
    Xs = torch.where(ok[..., None], X, torch.tensor([0.0, 0.0, 1.0], dtype=X.dtype))
    h = 1e-6
    probe = Xs[..., None, :] + torch.cat([torch.zeros(1, 3, dtype=X.dtype), h * torch.eye(3, dtype=X.dtype)])
    K = cams.intrinsics.to(X.dtype)[None, :, None, None, :]
    q = project_torch(probe, cams.model, K)  # (B, C, E, 4, 2)
    px = q[..., 0, :]
    dq = ((q[..., 1:, :] - px[..., None, :]) / h).transpose(-1, -2)  # (B, C, E, 2, 3)
    d_px = dq @ dX
    zs = torch.where(ok, z, torch.ones_like(z))
    f = cams.focal.to(X.dtype)[None, :, None]
    rho = f * radii[None, None, :] / zs
    d_rho = (-rho / zs)[..., None] * dX[..., 2, :]
    d_px = d_px * ok[..., None, None]
    d_rho = d_rho * ok[..., None]
    return px, d_px, rho, d_rho, ok


def _inside_points_jacobian(a, b, ra, rb):
    """d(points)/d(a, b, ra, rb) for :func:`_inside_points`: (B, C, K, 15, 2, 6)."""
    dt = a.dtype
    T = _T.to(dt)[:, None].expand(5, 3).reshape(15)
    S = _S.to(dt)[None, :].expand(5, 3).reshape(15)
    ab = b - a
    L = torch.sqrt((ab * ab).sum(-1) + 1e-6)  # (B, C, K)
    u = ab / L[..., None]
    n = torch.stack([-u[..., 1], u[..., 0]], -1)
    Q = torch.tensor([[0.0, -1.0], [1.0, 0.0]], dtype=dt)
    eye = torch.eye(2, dtype=dt)
    dn = (Q @ (eye - u[..., :, None] * u[..., None, :])) / L[..., None, None]  # (B, C, K, 2, 2) dn/dab
    r = ra[..., None] + T * (rb - ra)[..., None]  # (B, C, K, 15)
    sr = (S * r)[..., None, None]  # (B, C, K, 15, 1, 1)
    Tt = T[:, None, None]
    da = (1 - Tt) * eye - sr * dn[..., None, :, :]
    db = Tt * eye + sr * dn[..., None, :, :]
    dra = (S * (1 - T))[:, None] * n[..., None, :]  # (B, C, K, 15, 2)
    drb = (S * T)[:, None] * n[..., None, :]
    return torch.cat([da, db, dra[..., None], drb[..., None]], -1)


def _linearize(theta, phi, body, cams, obs, w, pred, free):
    """Weighted residuals (B, M) and their analytic pose Jacobian (B, M, P) at ``theta``."""
    B, P = theta.shape
    dt = torch.float64
    th = theta.to(dt)
    ends, d_ends, radii = body.capsule_ends_jacobian(th, phi.to(dt))
    px, d_px, rho, d_rho, ok_e = _project_with_jacobian(ends, d_ends, radii, cams)
    Bc, C, E = px.shape[:3]
    K = E // 2
    pxk = px.reshape(B, C, K, 2, 2)
    a, b = pxk[..., 0, :], pxk[..., 1, :]
    rk = rho.reshape(B, C, K, 2)
    ra, rb = rk[..., 0], rk[..., 1]
    ok = ok_e.reshape(B, C, K, 2).all(-1)
    dpk = d_px.reshape(B, C, K, 2, 2, P)  # end, xy
    drk = d_rho.reshape(B, C, K, 2, P)
    J_caps = torch.cat([dpk[:, :, :, 0], dpk[:, :, :, 1], drk[:, :, :, 0:1], drk[:, :, :, 1:2]], 3)  # (B,C,K,6,P)
    # inside term
    pts = _inside_points(a, b, ra, rb)
    samp = _sample_dt(obs.dt, pts, cams.sizes, channels=3)  # (B, C, 3, M)
    r_in = samp[:, :, 0]
    grad = samp[:, :, 1:].transpose(-1, -2).reshape(B, C, K, 15, 1, 2)
    dpts = _inside_points_jacobian(a, b, ra, rb)  # (B, C, K, 15, 2, 6)
    g6 = (grad @ dpts)[..., 0, :]  # (B, C, K, 15, 6)
    J_in = (g6 @ J_caps).reshape(B, C, K * 15, P)
    m_in = _inside_mask(pts, ok, cams, obs)
    # cover term
    r_cov, part, k = _cover(a, b, ra, rb, ok, obs, partials=True)
    N = k.shape[-1]
    S = torch.zeros(B, C, N, K, 6, dtype=dt)
    S.scatter_(3, k[..., None, None].expand(B, C, N, 1, 6), part[..., None, :])
    J_cov = S.reshape(B * C, N, K * 6) @ J_caps.reshape(B * C, K * 6, P)
    J_cov = J_cov.reshape(B, C, N, P)
    m_cov = obs.fg_w.to(dt) * obs.cam_w.to(dt)[..., None]
    s_in, s_cov = _term_scales(obs, w, K)
    w_in = m_in * _cauchy_sqrt_weight(r_in, w.robust_px) * s_in
    w_cov = m_cov * _cauchy_sqrt_weight(r_cov, w.robust_px) * s_cov
    # priors
    pr, J_pr = _prior_jacobian(th, body, w, None if pred is None else pred.to(dt))
    r = torch.cat([(r_in * w_in).reshape(B, -1), (r_cov * w_cov).reshape(B, -1), pr], -1)
    J = torch.cat([(J_in * w_in[..., None]).reshape(B, -1, P), (J_cov * w_cov[..., None]).reshape(B, -1, P), J_pr], 1)
    cost = ((s_in**2 * m_in * _cauchy(r_in, w.robust_px)).flatten(1).sum(-1)
            + (s_cov**2 * m_cov * _cauchy(r_cov, w.robust_px)).flatten(1).sum(-1) + (pr * pr).sum(-1))
    return r, J * free.to(dt), cost


def _prior_jacobian(theta, body: TorchBody, w: FitWeights, pred):
    """Prior residuals (as :func:`prior_residuals`) and their Jacobian (B, P', P)."""
    B, P = theta.shape
    dt = theta.dtype
    rs, Js = [], []
    if pred is not None and w.sigma_pred is not None:
        sig = torch.as_tensor(w.sigma_pred, dtype=dt)
        rs.append((theta - pred) / sig)
        Js.append(torch.diag(1.0 / sig).expand(B, P, P))
    A = body.limit_rows.to(dt)
    viol = theta @ A.T - body.limit_bounds.to(dt)
    act = (viol > 0).to(dt)
    rs.append(torch.relu(viol) / w.limit_rad)
    Js.append(act[..., None] * A[None] / w.limit_rad)
    rest = torch.as_tensor(_REST_MASK / w.rest_sigma, dtype=dt)
    rs.append(theta * rest)
    Js.append(torch.diag(rest).expand(B, P, P))
    return torch.cat(rs, -1), torch.cat(Js, 1)


def _lm_step(JtJ, g, lam, free):
    diag = torch.diagonal(JtJ, dim1=-2, dim2=-1)
    A = JtJ + torch.diag_embed(lam[..., None] * (diag + 1e-6) + (1.0 - free) * 1e9)
    return -torch.linalg.solve(A, g[..., None])[..., 0]


def fit_shape(theta: torch.Tensor, phi0: torch.Tensor, body: TorchBody, cams: CameraTensors, obs: Observations,
              w: FitWeights, phi_mean: torch.Tensor, phi_sigma: torch.Tensor, *, iterations: int = 5,
              free: torch.Tensor | None = None) -> torch.Tensor:
    """Levenberg-Marquardt on the body shape shared by ``B`` frames whose poses are held.

    Parameters
    ----------
    theta : Tensor (B, N_POSE), the frames' poses
    phi0 : Tensor (N_SHAPE,), starting shape
    phi_mean, phi_sigma : Tensor (N_SHAPE,), Gaussian prior on the shape (log factors)
    free : Tensor (N_SHAPE,) of 0/1, optional

    Returns
    -------
    phi : Tensor (N_SHAPE,)
    """
    phi = phi0.detach().clone()
    S = phi.shape[0]
    freem = torch.ones(S, dtype=phi.dtype) if free is None else free.to(phi.dtype)
    B = theta.shape[0]

    def cost(ph):
        c = robust_cost(theta, ph, body, cams, obs, w, None).sum()  # its pose priors are constant here
        return c + B * (((ph - phi_mean) / phi_sigma) ** 2).sum()

    lam = torch.tensor(1e-2, dtype=torch.float64)
    cur = cost(phi)
    for _ in range(iterations):
        r, J = _linearize_autograd(theta, phi, body, cams, obs, w, None, freem, wrt="shape",
                                  shape_prior=(phi_mean, phi_sigma))
        Jd, rd = J.double(), r.double()
        JtJ = (Jd.transpose(1, 2) @ Jd).sum(0)
        g = (Jd.transpose(1, 2) @ rd[..., None])[..., 0].sum(0)
        for _try in range(4):
            step = _lm_step(JtJ, g, lam, freem.double()).to(phi.dtype)
            cand = phi + step * freem
            c_new = cost(cand)
            if c_new < cur:
                phi, cur, lam = cand, c_new, lam * 0.3
                break
            lam = lam * 8.0
    return phi


def fit_pose(theta0: torch.Tensor, phi: torch.Tensor, body: TorchBody, cams: CameraTensors, obs: Observations,
             w: FitWeights, pred: torch.Tensor | None = None, *, iterations: int = 6, lam0: float = 1e-2,
             free: torch.Tensor | None = None, tol: float = 1e-4):
    """Levenberg-Marquardt (iteratively reweighted) on the pose of every batch element.

    One linearisation per iteration: a step that raises the robust cost is undone at the next
    iteration (and the damping raised) instead of being tested by an extra evaluation.

    Parameters
    ----------
    theta0 : Tensor (B, N_POSE), starting poses
    phi : Tensor (N_SHAPE,), the body shape (held fixed)
    body, cams, obs, w : the model, cameras, observations and weights
    pred : Tensor (B, N_POSE), predicted poses for the prediction prior (None: none)
    iterations : int, linearisations (the last one only scores the last step)
    free : Tensor (N_POSE,) of 0/1, optional
        Parameters allowed to change (default all).
    tol : float, stop when every element's step is smaller (max norm, metres / radians)

    Returns
    -------
    theta : Tensor (B, N_POSE), the best pose found for each element (float64)
    cost : Tensor (B,), its robust cost
    """
    dt = torch.float64
    theta = theta0.detach().to(dt).clone()
    B, P = theta.shape
    lam = torch.full((B,), lam0, dtype=dt)
    freem = torch.ones(P, dtype=dt) if free is None else free.to(dt)
    best = theta.clone()
    best_cost = torch.full((B,), float("inf"), dtype=dt)
    JtJ = g = None
    for it in range(iterations):
        r, J, cost = _linearize(theta, phi, body, cams, obs, w, pred, freem)
        better = cost < best_cost
        if it == iterations - 1:
            best = torch.where(better[:, None], theta, best)
            best_cost = torch.where(better, cost, best_cost)
            break
        nJtJ = J.transpose(1, 2) @ J
        ng = (J.transpose(1, 2) @ r[..., None])[..., 0]
        if JtJ is None:
            JtJ, g = nJtJ, ng
        else:
            JtJ = torch.where(better[:, None, None], nJtJ, JtJ)
            g = torch.where(better[:, None], ng, g)
        best = torch.where(better[:, None], theta, best)
        best_cost = torch.where(better, cost, best_cost)
        lam = torch.where(better, lam * 0.3, lam * 8.0)
        step = _lm_step(JtJ, g, lam, freem)
        if bool((step.abs().amax(-1) < tol).all()):
            break
        theta = best + step * freem
    return best, best_cost
