"""Multi-view triangulation of 2D keypoints with a calibrated rig: undistorted, robust over views.

For each point (a keypoint in one frame) seen in two or more cameras:

1. every observation is undistorted with its camera's lens model (:meth:`Camera.unproject`) to
   normalised coordinates, so the geometry below is exact pinhole geometry;
2. RANSAC over views (exhaustive: with a handful of cameras every pair is a hypothesis): each
   pair of views gives a point by the linear (DLT) method, every view within ``threshold_px`` of
   its reprojection is an inlier, and the hypothesis with the most inliers (then the lowest summed
   error) wins;
3. the winner is refitted on its inliers: confidence-weighted DLT, then Gauss-Newton on the
   reprojection error in pixels (normalised coordinates times the focal length);
4. gating: views the final point reprojects further than ``threshold_px`` from are dropped;
   a point left with fewer than ``min_views`` views, or behind a camera, is NaN.

Vectorised over all points of a take at once (a few thousand points x C(C-1)/2 pairs).
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations

import numpy as np

from calibration.rig import Rig
from capture.errors import InputError, ShapeError

__all__ = ["Triangulation", "triangulate", "default_threshold_px", "THRESHOLD_FRACTION"]

THRESHOLD_FRACTION = 0.015
"""Default inlier threshold: this fraction of the image diagonal (12 px at 640x480, 33 px at 1088x1920)."""

_GN_ITERATIONS = 2


@dataclass(frozen=True, eq=False)
class Triangulation:
    """Triangulated points and how well each was seen.

    Attributes
    ----------
    points_world : (..., 3) float64, metres, world; NaN where not triangulated
    residual_px : (...) float64, RMS reprojection error over the inlier views, pixels (NaN if none)
    n_views : (...) int64, inlier views used
    inliers : (C, ...) bool, per camera whether its observation was used
    information : (..., 3, 3) float64, pixels^2 per metre^2
        ``J^T W J`` of the reprojection errors at the point over its inlier views (each view's
        rows scaled by its confidence, so W holds their squares): the inverse of its covariance
        for 1 px noise (with confidences 1). Long and thin for two views
        that look at the point from nearly opposite sides (depth along their common ray is barely
        measured); zero where not triangulated.
    """

    points_world: np.ndarray
    residual_px: np.ndarray
    n_views: np.ndarray
    inliers: np.ndarray
    information: np.ndarray


def default_threshold_px(rig: Rig) -> float:
    """The default inlier threshold for ``rig``: :data:`THRESHOLD_FRACTION` of its largest image diagonal."""
    return THRESHOLD_FRACTION * max(float(np.hypot(*c.image_size)) for c in rig)


def _dlt(P, xy, w):
    """Weighted linear triangulation. P (C, 3, 4); xy (C, N, 2) normalised; w (C, N) (0 = unused) -> (N, 3).

    The DLT rows ``x P3 - P1``, ``y P3 - P2`` with the point's last coordinate 1, solved by the
    3 x 3 normal equations (points are at finite distance: no need for the homogeneous SVD).
    """
    xy = np.nan_to_num(xy)
    rows = np.concatenate([xy[..., :1] * P[:, None, 2] - P[:, None, 0], xy[..., 1:] * P[:, None, 2] - P[:, None, 1]], axis=0)
    ww = np.concatenate([w, w], axis=0)[..., None] ** 2  # (2C, N, 1)
    A, b = rows[..., :3], -rows[..., 3]
    M = np.einsum("rni,rnj->nij", A * ww, A)
    v = np.einsum("rni,rn->ni", A * ww, b)
    X = np.full(v.shape, np.nan)
    ok = np.abs(np.linalg.det(M)) > 1e-18
    X[ok] = np.linalg.solve(M[ok], v[ok][..., None])[..., 0]
    return X


def _reproject(R, t, f, X, xy):
    """Pixel-scaled error of X (N, 3) in every camera. -> err (C, N), depth (C, N)."""
    Xc = R @ X.T + t[:, :, None]  # (C, 3, N)
    z = Xc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        ex = (Xc[:, 0] / z - xy[..., 0]) * f[:, :1]
        ey = (Xc[:, 1] / z - xy[..., 1]) * f[:, 1:]
    return np.hypot(ex, ey), z


def _normal_equations(R, t, f, X, xy, w):
    """Gauss-Newton normal equations of the weighted pixel-scaled reprojection error at X (N, 3):
    H (N, 3, 3) (pixels^2 per metre^2: the point's information) and g (N, 3)."""
    xy = np.nan_to_num(xy)
    Xc = R @ X.T + t[:, :, None]  # (C, 3, N)
    z = Xc[:, 2]
    ok = (w > 0) & (z > 1e-6)
    ww = np.where(ok, w, 0.0)
    iz = 1.0 / np.where(ok, z, 1.0)
    u, v = Xc[:, 0] * iz, Xc[:, 1] * iz
    # d(u, v)/dX = (1/z) ([R0; R1] - (u, v) R2), scaled by the focal lengths and the weight
    Ju = (R[:, None, 0, :] - u[..., None] * R[:, None, 2, :]) * (iz * f[:, :1] * ww)[..., None]  # (C, N, 3)
    Jv = (R[:, None, 1, :] - v[..., None] * R[:, None, 2, :]) * (iz * f[:, 1:] * ww)[..., None]
    ru = (u - xy[..., 0]) * f[:, :1] * ww
    rv = (v - xy[..., 1]) * f[:, 1:] * ww
    H = (Ju[..., :, None] * Ju[..., None, :] + Jv[..., :, None] * Jv[..., None, :]).sum(axis=0)
    g = (Ju * ru[..., None] + Jv * rv[..., None]).sum(axis=0)
    return H, g


def _gauss_newton(R, t, f, X, xy, w):
    """A few Gauss-Newton steps on the weighted pixel-scaled reprojection error. X (N, 3)."""
    for _ in range(_GN_ITERATIONS):
        H, g = _normal_equations(R, t, f, X, xy, w)
        good = np.isfinite(H).all(axis=(1, 2)) & np.isfinite(g).all(axis=1) & np.isfinite(X).all(axis=1)
        H = H[good] + (1e-9 * np.trace(H[good], axis1=1, axis2=2) + 1e-12)[:, None, None] * np.eye(3)
        step = np.zeros_like(X)
        step[good] = np.linalg.solve(H, g[good][..., None])[..., 0]
        X = X - np.where(np.isfinite(step), step, 0.0)
    return X


def triangulate(rig: Rig, pixels, confidence=None, *, threshold_px: float | None = None, min_views: int = 2,
                ransac: bool = True) -> Triangulation:
    """Triangulate points observed by the cameras of ``rig``.

    Parameters
    ----------
    rig : Rig
    pixels : (C, ..., 2) float64, pixels
        Camera c's observation of each point in its (distorted) image; NaN where not seen.
    confidence : (C, ...) float64, optional
        Detector confidence in [0, 1] (weights of the refit; 0 = not seen). Default 1 where seen.
    threshold_px : float, optional
        Inlier threshold on the reprojection error (default :func:`default_threshold_px`).
    min_views : int
        Fewest inlier views a point needs (>= 2).
    ransac : bool
        False: no view selection, every observation is used (then gated by ``threshold_px``).

    Returns
    -------
    Triangulation
    """
    q = np.asarray(pixels, dtype=np.float64)
    C = len(rig)
    if q.ndim < 2 or q.shape[0] != C or q.shape[-1] != 2:
        raise ShapeError(f"triangulate: pixels must be ({C}, ..., 2) for a rig of {C} cameras, got {q.shape}")
    shape = q.shape[1:-1]
    q = q.reshape(C, -1, 2)
    N = q.shape[1]
    if confidence is None:
        w = np.isfinite(q).all(axis=-1).astype(np.float64)
    else:
        w = np.asarray(confidence, dtype=np.float64).reshape(C, -1)
        if w.shape != (C, N):
            raise ShapeError(f"triangulate: confidence must be ({C}, ...) like pixels, got {np.shape(confidence)}")
        w = np.where(np.isfinite(w) & (w > 0), w, 0.0)
    if min_views < 2:
        raise InputError(f"triangulate: min_views must be at least 2, not {min_views}")
    thr = default_threshold_px(rig) if threshold_px is None else float(threshold_px)
    xy = np.stack([cam.unproject(q[i])[..., :2] for i, cam in enumerate(rig)])  # (C, N, 2) normalised
    seen = (w > 0) & np.isfinite(xy).all(axis=-1)
    w = np.where(seen, w, 0.0)
    R = np.stack([cam.R_cam_world for cam in rig])
    t = np.stack([cam.rt_cam_world[3:] for cam in rig])
    f = np.stack([cam.intrinsics[:2] for cam in rig])
    P = np.concatenate([R, t[..., None]], axis=2)
    nseen = seen.sum(axis=0)
    cand = np.flatnonzero(nseen >= 2)
    X = np.full((N, 3), np.nan)
    inl = np.zeros((C, N), bool)
    if cand.size:
        xs, ws, ss = xy[:, cand], w[:, cand], seen[:, cand]
        use = ss
        if ransac and C > 2:
            # points every view of which agrees with the all-view fit need no hypotheses
            X0 = _dlt(P, xs, ws)
            err0, z0 = _reproject(R, t, f, X0, xs)
            doubt = np.flatnonzero(((ss & ~((err0 < thr) & (z0 > 0))).any(axis=0)) & (ss.sum(axis=0) >= 3))
            if doubt.size:
                sd, xd = ss[:, doubt], xs[:, doubt]
                best_n = np.zeros(doubt.size, np.int64)
                best_e = np.full(doubt.size, np.inf)
                best_in = sd.copy()
                for a, b in combinations(range(C), 2):
                    both = sd[a] & sd[b]
                    if not both.any():
                        continue
                    Xh = _dlt(P[[a, b]], xd[[a, b]], np.where(both, 1.0, 0.0)[None].repeat(2, 0))
                    err, z = _reproject(R, t, f, Xh, xd)
                    ok = sd & (err < thr) & (z > 0)
                    n = ok.sum(axis=0)
                    e = np.where(ok, err, 0.0).sum(axis=0)
                    better = both & ((n > best_n) | ((n == best_n) & (e < best_e)))
                    best_n = np.where(better, n, best_n)
                    best_e = np.where(better, e, best_e)
                    best_in[:, better] = ok[:, better]
                use = ss.copy()
                use[:, doubt] = best_in
        for _ in range(2):  # refit on the inliers, gate, refit on what is left
            Xr = _dlt(P, xs, np.where(use, ws, 0.0))
            Xr = _gauss_newton(R, t, f, Xr, xs, np.where(use, ws, 0.0))
            err, z = _reproject(R, t, f, Xr, xs)
            use = ss & (err < thr) & (z > 0)
        X[cand] = Xr
        inl[:, cand] = use
    n_views = inl.sum(axis=0)
    good = n_views >= min_views
    err, _ = _reproject(R, t, f, np.nan_to_num(X), xy)
    with np.errstate(invalid="ignore"):
        res = np.sqrt(np.where(inl, err**2, 0.0).sum(axis=0) / np.maximum(n_views, 1))
    X[~good] = np.nan
    res = np.where(good, res, np.nan)
    inl[:, ~good] = False
    n_views = np.where(good, n_views, 0)
    info, _ = _normal_equations(R, t, f, np.nan_to_num(X), xy, np.where(inl, w, 0.0))
    info[~good] = 0.0
    return Triangulation(X.reshape(*shape, 3), res.reshape(shape), n_views.reshape(shape), inl.reshape(C, *shape),
                         info.reshape(*shape, 3, 3))
