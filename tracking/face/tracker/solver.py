"""One frame's fit: head pose, animation units and each view's lighting, by robust Gauss-Newton.

For every view (camera) the texture samples are placed by the current parameters
(:class:`~tracking.face.tracker.geometry.SampleBases`), projected
(:func:`~tracking.face.tracker.projection.project_samples`, with its Jacobian), and the frame is
looked up there (:meth:`~tracking.face.tracker.image.PreparedFrame.sample`). The residual is the
warped intensity minus the predicted texture (:mod:`tracking.face.tracker.photometric`), and the
Jacobian of the warped intensity is the image gradient times the pixel Jacobian (forward-additive
Lucas-Kanade). All views share the pose and the units; each view has its own lighting
coefficients. The normal equations of all views, each view's residuals in units of its own
robust noise level, are summed with Gaussian priors (the units near zero, and the motion
prediction) and solved with Levenberg-Marquardt damping; a step that raises the cost is retried
with more damping.

Coarse to fine (:data:`DEFAULT_SCHEDULE`): the coarse texture grid on a coarse pyramid level
first (wide basin, Huber weights), then finer grids (Tukey weights), each on the pyramid level
whose pixels match its spacing.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from capture.errors import ShapeError
from tracking.face.tracker.geometry import HeadPose, LevelGeometry
from tracking.face.tracker.image import PreparedFrame
from tracking.face.tracker.photometric import robust_cost, robust_scale, robust_weights
from tracking.face.tracker.projection import CameraArrays, facing, intensity_jacobian, project_points

__all__ = [
    "FaceState",
    "ViewInput",
    "ViewStats",
    "FitResult",
    "Priors",
    "fit_frame",
    "view_residuals",
    "image_level_for",
    "DEFAULT_SCHEDULE",
    "MIN_FACING",
]

#: (texture level, iterations, robust weights) from coarse to fine: with a motion prediction a
#: frame needs few steps (measured on the face takes at 640 x 480: more iterations change the
#: pose by under 0.05 degrees).
DEFAULT_SCHEDULE: tuple[tuple[int, int, str], ...] = ((2, 2, "huber"), (1, 2, "tukey"), (0, 1, "tukey"))
#: Samples whose surface is seen more obliquely than this (cosine) are not used.
MIN_FACING = 0.2


@dataclass(frozen=True)
class FaceState:
    """The per-frame unknowns.

    Attributes
    ----------
    pose : HeadPose
    coef : (K,) float64
        Deformation coefficients (:attr:`LevelGeometry.deform`): the animation units when tracking.
    light : dict camera name -> (L,) float64
        Lighting (appearance) coefficients per view.
    """

    pose: HeadPose
    coef: np.ndarray
    light: dict = field(default_factory=dict)


@dataclass(frozen=True)
class ViewInput:
    """One camera's frame and what the face should look like there.

    Attributes
    ----------
    cam : CameraArrays
    frame : PreparedFrame
    appearance : Appearance or FixedBasis
        What the face looks like: ``appearance.basis(level, light)`` gives the (N_l, K) columns of
        the predicted texture at the view's current lighting coefficients (rows of samples never
        seen are NaN) and ``appearance.n_light`` is K
        (:class:`~tracking.face.tracker.appearance.Appearance`,
        :class:`~tracking.face.tracker.photometric.FixedBasis`).
    masks : tuple of (N_l,) bool, optional
        Samples this view may use, per level (False: hidden behind another part of the face).
    """

    cam: CameraArrays
    frame: PreparedFrame
    appearance: object
    masks: tuple | None = None


@dataclass(frozen=True)
class ViewStats:
    """How well one view fitted (at the finest level run).

    Attributes
    ----------
    sigma : float, robust noise level of the residuals (grey levels in [0, 1])
    inliers : float, weighted fraction of the usable samples the robust weights kept
    visible : float, fraction of the level's samples usable in this view (inside, facing)
    ncc : float, normalised correlation of the warped and predicted textures over the inliers
    """

    sigma: float
    inliers: float
    visible: float
    ncc: float


@dataclass(frozen=True)
class FitResult:
    state: FaceState
    stats: dict  # camera name -> ViewStats
    cost: float
    iterations: int


@dataclass(frozen=True)
class Priors:
    """Gaussian priors and bounds of a fit (standard deviations).

    Attributes
    ----------
    coef_sd : float or (K,) float64
        Deformation coefficients around 0 (rest, the mean shape); ``inf`` for none.
    motion_rot_sd, motion_t_sd, motion_coef_sd : float
        Around the prediction: radians, metres, coefficient units (``inf`` for none).
    lower, upper : float or (K,) float64
        Coefficients are clipped to ``[lower, upper]`` (animation units are activations: 0 at
        rest, about 1 at full strength).
    min_gain : float, optional
        Lower bound of each view's first lighting coefficient (the gain of a template, which a
        fit must not turn negative).
    """

    coef_sd: float | np.ndarray = 0.6
    motion_rot_sd: float = math.radians(8.0)
    motion_t_sd: float = 0.02
    motion_coef_sd: float | np.ndarray = 0.5
    lower: float | np.ndarray = 0.0
    upper: float | np.ndarray = 1.2
    min_gain: float | None = None


def image_level_for(spacing_px: float, n_levels: int) -> int:
    """The pyramid level whose pixels best match a texture spacing (in full-resolution pixels)."""
    if not spacing_px > 0:
        return 0
    return int(np.clip(np.floor(np.log2(max(spacing_px, 1e-9) / 1.2)) + 1, 0, n_levels - 1)) if spacing_px >= 1.2 else 0


def _spacing_px(cam: CameraArrays, pose: HeadPose, scale: float, spacing: float) -> float:
    z = float((cam.R @ pose.t + cam.t)[2])
    if not z > 0:
        return 1.0
    return spacing * scale * 0.5 * (cam.fx + cam.fy) / z


@dataclass
class _ViewEval:
    r: np.ndarray
    Jg: np.ndarray | None
    B: np.ndarray
    valid: np.ndarray
    wfix: np.ndarray  # prior x visibility weights (not the robust ones)
    n_level: int


def _eval_view(view: ViewInput, geo: LevelGeometry, level: int, state: FaceState, scale: float, img_level: int,
               *, jacobian: bool) -> _ViewEval:
    P = geo.points(state.coef)
    px, X = project_points(view.cam, state.pose, scale, P)
    vals, inside = view.frame.sample(img_level, px)
    cosv = facing(view.cam, state.pose, geo.normals, X)
    light = state.light[view.cam.name]
    B = view.appearance.basis(level, light)
    pred = B @ light
    valid = inside & (cosv > MIN_FACING) & np.isfinite(pred) & (X[:, 2] > 0)
    if view.masks is not None:
        valid &= view.masks[level]
    r = np.where(valid, vals[:, 0] - pred, 0.0)
    wfix = geo.prior * _facing_weight(cosv) * valid
    Jg = None
    if jacobian:
        Jg = intensity_jacobian(view.cam, state.pose, scale, P, geo.deform, X, vals[:, 1:3].astype(np.float64))
        Jg[~valid] = 0.0
        B = np.where(valid[:, None], B, 0.0)
    return _ViewEval(r, Jg, B, valid, wfix, geo.n)


def view_residuals(view: ViewInput, geo: LevelGeometry, level: int, state: FaceState, scale: float,
                   img_level: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Warped intensity, predicted texture and usable mask of one view at one level.

    Returns
    -------
    warped : (N,) float64 (0 where not usable)
    predicted : (N,) float64
    usable : (N,) bool
    """
    ev = _eval_view(view, geo, level, state, scale, img_level, jacobian=False)
    pred = ev.B @ state.light[view.cam.name]
    return ev.r + pred, pred, ev.valid


def _apply(state: FaceState, delta: np.ndarray, names: Sequence[str], n_au: int, K: dict, priors: Priors) -> FaceState:
    pose = state.pose.updated(delta[:3], delta[3:6])
    au = np.clip(state.coef + delta[6:6 + n_au], priors.lower, priors.upper)
    light = {}
    o = 6 + n_au
    for nm in names:
        k = K[nm]
        c = state.light[nm] + delta[o:o + k]
        if priors.min_gain is not None and c[0] < priors.min_gain:
            c = c.copy()
            c[0] = priors.min_gain
        light[nm] = c
        o += k
    return FaceState(pose, au, light)


def _rotvec(R: np.ndarray) -> np.ndarray:
    c = np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)
    th = math.acos(c)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if th < 1e-9:
        return 0.5 * w
    return th / (2 * math.sin(th)) * w


def fit_frame(views: Sequence[ViewInput], geometry: Sequence[LevelGeometry], scale: float, init: FaceState, *,
              prediction: FaceState | None = None, priors: Priors = Priors(),
              schedule: Sequence[tuple[int, int, str]] = DEFAULT_SCHEDULE) -> FitResult:
    """Fit one frame's pose, animation units and lighting to all views.

    Parameters
    ----------
    views : sequence of ViewInput
    geometry : sequence of LevelGeometry, one per texture level (finest first)
    scale : float, metres per model unit
    init : FaceState
        Starting point (its ``light`` must have every view's coefficients).
    prediction : FaceState, optional
        The motion prediction the priors pull towards (default ``init``).
    priors : Priors
    schedule : sequence of (texture level, iterations, weights)

    Returns
    -------
    FitResult
        The fitted state and each view's statistics at the last level of the schedule.
    """
    if not views:
        raise ShapeError("fit_frame: no views")
    pred = init if prediction is None else prediction
    names = [v.cam.name for v in views]
    A = int(init.coef.shape[0])
    K = {v.cam.name: int(v.appearance.n_light) for v in views}
    n_par = 6 + A + sum(K.values())
    lo = np.broadcast_to(np.asarray(priors.lower, dtype=np.float64), (A,))
    hi = np.broadcast_to(np.asarray(priors.upper, dtype=np.float64), (A,))
    state = init
    lam = 1e-3
    it_total = 0
    best = None
    for li, (level, iters, kind) in enumerate(schedule):
        geo = geometry[level]
        img_levels = [image_level_for(_spacing_px(v.cam, state.pose, scale, geo.spacing), len(v.frame.levels))
                      for v in views]
        sigmas = None
        best = None  # (state, evaluations, cost) of the best point of this level
        last_level = li == len(schedule) - 1
        for it in range(iters + 1):
            if it == iters and not last_level:
                # a coarser level's last step is taken on trust: the next level's first evaluation checks it
                best = (state, best[1], best[2]) if best is not None else None
                break
            evs = [_eval_view(v, geo, level, state, scale, il, jacobian=it < iters) for v, il in zip(views, img_levels)]
            if sigmas is None:  # fixed within a level, so that its costs compare
                sigmas = [robust_scale(ev.r[ev.valid]) if ev.valid.any() else 1.0 for ev in evs]
            cost = sum(float(np.sum(ev.wfix * robust_cost(ev.r / sg, kind))) for ev, sg in zip(evs, sigmas))
            cost += _prior_cost(state, pred, priors)
            if best is not None and not cost <= best[2]:
                state, evs, cost = best  # the step raised the cost: back, with more damping
                lam *= 8
                if it == iters or lam > 1e4:
                    break
            else:
                lam = max(lam / 3, 1e-6)
                best = (state, evs, cost)
                if it == iters:
                    break
            if evs[0].Jg is None:  # the evaluation at the last accepted point had no Jacobian
                break
            it_total += 1
            H = np.zeros((n_par, n_par))
            g = np.zeros(n_par)
            o = 6 + A
            for ev, sg, nm in zip(evs, sigmas, names):
                z = ev.r / sg
                w = ev.wfix * robust_weights(z, kind)
                k = K[nm]
                J = np.concatenate([ev.Jg, -ev.B], axis=1) / sg  # (N, 6 + A + k), residuals in noise units
                Jw = J * w[:, None]
                if len(views) == 1:
                    H += Jw.T @ J
                    g += Jw.T @ z
                else:
                    idx = np.r_[0:6 + A, o:o + k]
                    H[np.ix_(idx, idx)] += Jw.T @ J
                    g[idx] += Jw.T @ z
                o += k
            Pd = np.zeros(n_par)
            pg = np.zeros(n_par)
            Pd[0:3] = 1.0 / priors.motion_rot_sd**2
            pg[0:3] = _rotvec(state.pose.R @ pred.pose.R.T) * Pd[0:3]
            Pd[3:6] = 1.0 / priors.motion_t_sd**2
            pg[3:6] = (state.pose.t - pred.pose.t) * Pd[3:6]
            pa = 1.0 / np.square(priors.coef_sd)
            pm = 1.0 / np.square(priors.motion_coef_sd)
            Pd[6:6 + A] = pa + pm
            pg[6:6 + A] = pa * state.coef + pm * (state.coef - pred.coef)
            Hs = H + np.diag(Pd)
            gs = g + pg
            # coefficients held at a bound the gradient pushes them past take no part in the step
            held = ((state.coef <= lo + 1e-9) & (gs[6:6 + A] > 0)) | ((state.coef >= hi - 1e-9) & (gs[6:6 + A] < 0))
            free = np.ones(n_par, dtype=bool)
            free[6:6 + A] = ~held
            D = np.maximum(np.diag(Hs), 1e-9)
            delta = np.zeros(n_par)
            try:
                delta[free] = -np.linalg.solve(Hs[np.ix_(free, free)] + lam * np.diag(D[free]), gs[free])
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            state = _apply(state, delta, names, A, K, priors)
        if best is not None:
            state = best[0]
    stats = _stats(views, best[1], state, kind)
    return FitResult(state, stats, best[2], it_total)


def _prior_cost(state: FaceState, pred: FaceState, priors: Priors) -> float:
    dr = _rotvec(state.pose.R @ pred.pose.R.T)
    dt = state.pose.t - pred.pose.t
    dc = state.coef - pred.coef
    return (float(dr @ dr) / priors.motion_rot_sd**2 + float(dt @ dt) / priors.motion_t_sd**2
            + float(np.dot(state.coef * state.coef, _inv_sq(priors.coef_sd, state.coef.shape)))
            + float(np.dot(dc * dc, _inv_sq(priors.motion_coef_sd, dc.shape))))


def _inv_sq(sd, shape) -> np.ndarray:
    """1 / sd**2 broadcast to ``shape`` (0 for an infinite sd)."""
    return np.broadcast_to(1.0 / np.square(np.asarray(sd, dtype=np.float64)), shape)


def _stats(views, evs, state, kind) -> dict:
    out = {}
    for v, ev in zip(views, evs):
        if not ev.valid.any():
            out[v.cam.name] = ViewStats(float("nan"), 0.0, 0.0, float("nan"))
            continue
        r = ev.r[ev.valid]
        sg = robust_scale(r)
        w = robust_weights(r / sg, kind)
        wf = ev.wfix[ev.valid]
        inl = float(np.sum(wf * (w > 0.5)) / max(np.sum(wf), 1e-9))
        pred = ev.B[ev.valid] @ state.light[v.cam.name]
        obs = r + pred
        m = w > 0.5
        if m.sum() > 10:
            a, b = obs[m] - obs[m].mean(), pred[m] - pred[m].mean()
            ncc = float(a @ b / max(np.sqrt((a @ a) * (b @ b)), 1e-12))
        else:
            ncc = float("nan")
        out[v.cam.name] = ViewStats(sg, inl, float(ev.valid.mean()), ncc)
    return out


def _facing_weight(cosv: np.ndarray) -> np.ndarray:
    """Trust in a sample seen at an angle: a ramp from 0 at :data:`MIN_FACING` to 1 at 0.3 more
    (the surface's foreshortening blurs what its pixels show, and at a grazing angle a small pose
    error moves it far)."""
    return np.clip((cosv - MIN_FACING) * (1.0 / 0.3), 0.0, 1.0)
