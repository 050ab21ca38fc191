"""Fit the face's shape over its first frames: shape units, size, keyframe poses and albedo together.

A single view leaves the head's turn towards the camera and the face's proportions confounded
(a face tilted down looks like one with a longer forehead). Several views of the same face from
different directions (the cameras of a rig, or the head turning in front of one camera) do not:
only the right 3-D shape, posed right in every view, puts the same albedo at the same point of the
face in all of them. :func:`fit_shape` is that bundle adjustment: the unknowns are the shape
units, the face's size (with several calibrated cameras; with one, the metric convention of
:func:`tracking.face.candide.metric_scale` fixes it), every keyframe's head pose and animation
units, the albedo and every view's lighting. It alternates

- the albedo and lights, given the geometry (photometric stereo,
  :func:`~tracking.face.tracker.appearance.estimate_albedo`), and
- the geometry, given the albedo and lights: one robust Gauss-Newton step on every view's
  texture residuals (the same residuals and analytic Jacobians as a frame's fit, plus the shape
  columns), all keyframes in one system (their poses couple only through the shape),

for a few rounds, coarse level first. The result is the take's :class:`ShapedFace`, the albedo,
and the refined keyframe states.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from capture.errors import InputError
from tracking.face.tracker.appearance import Appearance, estimate_albedo
from tracking.face.tracker.features import FeatureLines
from tracking.face.tracker.geometry import eye_corner_gradient
from tracking.face.tracker.photometric import appearance_basis, robust_scale, robust_weights
from tracking.face.tracker.projection import facing, intensity_jacobian, project_points
from tracking.face.tracker.shaped import ShapedFace, shaped_face
from tracking.face.tracker.solver import MIN_FACING, FaceState, ViewInput, image_level_for

__all__ = ["Keyframe", "ShapeFit", "fit_shape"]


@dataclass(frozen=True)
class Keyframe:
    """One frame of the bundle: its views and the tracker's state there.

    Attributes
    ----------
    views : list of ViewInput (their appearance is not used)
    state : FaceState
    """

    views: list
    state: FaceState


@dataclass(frozen=True)
class ShapeFit:
    """Result of :func:`fit_shape`.

    Attributes
    ----------
    face : ShapedFace, the fitted shape and size
    appearance : Appearance, the albedo fitted with it
    states : list of FaceState, the keyframes' refined states (with their lights)
    residual : float, robust noise level of the last round's residuals
    """

    face: ShapedFace
    appearance: Appearance
    states: list
    residual: float


def _warp(view: ViewInput, geo, level: int, state: FaceState, scale: float, img_level: int, jacobian: bool, dirs=None):
    P = geo.points(state.coef)
    px, X = project_points(view.cam, state.pose, scale, P)
    vals, inside = view.frame.sample(img_level, px)
    cosv = facing(view.cam, state.pose, geo.normals, X)
    ok = inside & (cosv > MIN_FACING) & (X[:, 2] > 0)
    if view.masks is not None:
        ok &= view.masks[level]
    w = geo.prior * np.clip((cosv - MIN_FACING) / 0.3, 0.0, 1.0) * ok
    J = None
    if jacobian:
        J = intensity_jacobian(view.cam, state.pose, scale, P, dirs, X, vals[:, 1:3].astype(np.float64))
        J[~ok] = 0.0
    return np.where(ok, vals[:, 0].astype(np.float64), np.nan), w, J, P


def fit_shape(keyframes: Sequence[Keyframe], face: ShapedFace, appearance: Appearance, *, measure_scale: bool,
              shape_sd: float = 0.25, au_sd: float = 0.3, rounds: int = 6,
              levels: Sequence[int] = (1, 0), feature_weight: float = 4.0) -> ShapeFit:
    """Bundle-adjust shape, size, keyframe poses and albedo (see the module docstring).

    Parameters
    ----------
    keyframes : sequence of Keyframe (two or more views in all)
    face : ShapedFace (the starting shape, and the prior's mean for the shape units)
    appearance : Appearance (the starting albedo)
    measure_scale : bool
        Fit the face's size too (several calibrated cameras); otherwise the metric convention
        ``face.eye_corner_distance_m`` holds.
    shape_sd : float
        Prior standard deviation of the shape units.
    au_sd : float
        Prior standard deviation of each keyframe's animation units (around 0).
    rounds : int
        Alternations per level.
    levels : sequence of int
        Texture levels, coarse to fine.
    feature_weight : float
        Weight of each lid, brow and mouth line sample (:class:`~tracking.face.tracker.features.FeatureLines`,
        residuals in units of 2 % of the eye distance) against a texture sample (in its noise units);
        0 for none. The texture pins the face's 3-D shape and its poses relative to each other, the
        lines where on the model the eyes, brows and mouth are.

    Returns
    -------
    ShapeFit
    """
    kfs = list(keyframes)
    if sum(len(k.views) for k in kfs) < 2:
        raise InputError("fit_shape: needs at least two views of the face")
    model = face.model
    S = len(model.su_keys)
    A = len(face.au_keys)
    sigma = np.array(face.sigma, dtype=np.float64)
    sigma0 = sigma.copy()
    ecd = float(face.eye_corner_distance_m)
    states = [k.state for k in kfs]
    albedo = list(appearance.albedo)
    resid = float("nan")
    n_pose = 6 + A
    lines = FeatureLines(face)
    n_rounds = max(1, rounds) * len(levels)
    round_i = 0
    for lv in levels:
        for _ in range(max(1, rounds)):
            round_i += 1
            cur = shaped_face(model, sigma, ecd, au_keys=face.au_keys)
            geo = cur.geometry[lv]
            bases = cur.bases[lv]
            # shape columns: each shape unit's deltas, plus the rescaling the metric convention implies
            d, grad = eye_corner_gradient(model, sigma)
            dlog = -grad / d
            # 1) albedo and lights given the geometry
            textures, weights, lights0, cache = [], [], [], []
            for k, st in zip(kfs, states):
                for v in k.views:
                    il = image_level_for(_spacing(v, st, cur.scale, geo.spacing), len(v.frame.levels))
                    tx, w, _, _ = _warp(v, geo, lv, st, cur.scale, il, jacobian=False)
                    textures.append(tx)
                    weights.append(w)
                    lights0.append(st.light[v.cam.name])
                    cache.append(il)
            rho, lights = estimate_albedo(np.stack(textures), np.stack(weights), geo.normals, albedo[lv],
                                          np.stack(lights0), prior_frames=0.5, iterations=2)
            albedo[lv] = rho
            j = 0
            new_states = []
            for k, st in zip(kfs, states):
                light = dict(st.light)
                for v in k.views:
                    light[v.cam.name] = lights[j]
                    j += 1
                new_states.append(FaceState(st.pose, st.coef, light))
            states = new_states
            # 2) one Gauss-Newton step on the geometry given albedo and lights
            n_par = len(kfs) * n_pose + S + (1 if measure_scale else 0)
            H = np.zeros((n_par, n_par))
            g = np.zeros(n_par)
            j = 0
            res_all = []
            for ki, (k, st) in enumerate(zip(kfs, states)):
                P = geo.points(st.coef)
                dirs = np.concatenate([bases.au, bases.shape + (dlog if not measure_scale else np.zeros(S))[:, None, None] * P[None]]
                                      + ([P[None]] if measure_scale else []))
                for v in k.views:
                    il = cache[j]
                    j += 1
                    tx, w, Jg, _ = _warp(v, geo, lv, st, cur.scale, il, jacobian=True, dirs=dirs)
                    c = st.light[v.cam.name]
                    B = appearance_basis(rho, geo.normals, c)
                    pred = B @ c
                    ok = np.isfinite(tx) & np.isfinite(pred) & (w > 0)
                    r = np.where(ok, tx - pred, 0.0)
                    if ok.sum() < 20:
                        continue
                    sg = robust_scale(r[ok])
                    res_all.append(sg)
                    z = r / sg
                    ww = np.where(ok, w * robust_weights(z, "tukey"), 0.0)
                    idx = np.r_[ki * n_pose:(ki + 1) * n_pose, len(kfs) * n_pose:n_par]
                    Jz = Jg / sg
                    Jw = Jz * ww[:, None]
                    H[np.ix_(idx, idx)] += Jw.T @ Jz
                    g[idx] += Jw.T @ z
            resid = float(np.median(res_all)) if res_all else float("nan")
            if feature_weight > 0:
                V0 = cur.vertices()
                for ki, (k, st) in enumerate(zip(kfs, states)):
                    V = V0 + np.tensordot(st.coef, model.au_deltas[cur.au_indices], axes=(0, 0))
                    Pl = lines.points(V)
                    vdirs = np.concatenate([model.au_deltas[cur.au_indices],
                                            model.su_deltas + (dlog if not measure_scale else np.zeros(S))[:, None, None] * V[None]]
                                           + ([V[None]] if measure_scale else []))
                    ldirs = lines.directions(vdirs)
                    for v in k.views:
                        eye = project_points(v.cam, st.pose, cur.scale, V[[20, 53]])[0]
                        iod = float(np.linalg.norm(eye[0] - eye[1]))
                        if not np.isfinite(iod) or iod < 8:
                            continue
                        frac = (round_i - 1) / max(1, n_rounds - 1)
                        radius = 0.1 * iod * (0.4 ** frac)
                        Jl, rl, wl, _ = lines.residuals(v.frame, v.cam, st.pose, cur.scale, Pl, ldirs, radius, iod)
                        sd = max(1.0, 0.02 * iod)
                        idx = np.r_[ki * n_pose:(ki + 1) * n_pose, len(kfs) * n_pose:n_par]
                        Jn = Jl / sd
                        Jw = Jn * (feature_weight * wl)[:, None]
                        H[np.ix_(idx, idx)] += Jw.T @ Jn
                        g[idx] += Jw.T @ (rl / sd)
            # priors: shape units around the starting shape, animation units around 0, a little damping
            Pd = np.zeros(n_par)
            pg = np.zeros(n_par)
            for ki, st in enumerate(states):
                o = ki * n_pose
                Pd[o:o + 3] = 1.0 / math.radians(10.0) ** 2
                Pd[o + 3:o + 6] = 1.0 / 0.05**2
                Pd[o + 6:o + n_pose] = 1.0 / au_sd**2
                pg[o + 6:o + n_pose] = st.coef / au_sd**2
            o = len(kfs) * n_pose
            Pd[o:o + S] = 1.0 / shape_sd**2
            pg[o:o + S] = (sigma - sigma0) / shape_sd**2
            if measure_scale:
                Pd[o + S] = 1.0 / 0.1**2
            Hs = H + np.diag(Pd) + 1e-3 * np.diag(np.maximum(np.diag(H), 1e-9))
            try:
                delta = -np.linalg.solve(Hs, g + pg)
            except np.linalg.LinAlgError:
                break
            new_states = []
            for ki, st in enumerate(states):
                o = ki * n_pose
                pose = st.pose.updated(delta[o:o + 3], delta[o + 3:o + 6])
                coef = np.clip(st.coef + delta[o + 6:o + n_pose], 0.0, 1.2)
                new_states.append(FaceState(pose, coef, st.light))
            states = new_states
            o = len(kfs) * n_pose
            sigma = np.clip(sigma + delta[o:o + S], -1.5, 1.5)
            if measure_scale:
                ecd = float(np.clip(ecd * math.exp(delta[o + S]), 0.05, 0.14))
    out_face = shaped_face(model, sigma, ecd, au_keys=face.au_keys, spacings=tuple(lv.spacing for lv in face.levels))
    # the albedo of the other levels from the final geometry
    final_albedo = []
    for lv in range(len(out_face.geometry)):
        geo = out_face.geometry[lv]
        textures, weights, lights0 = [], [], []
        for k, st in zip(kfs, states):
            for v in k.views:
                il = image_level_for(_spacing(v, st, out_face.scale, geo.spacing), len(v.frame.levels))
                tx, w, _, _ = _warp(v, geo, lv, st, out_face.scale, il, jacobian=False)
                textures.append(tx)
                weights.append(w)
                lights0.append(st.light[v.cam.name])
        rho, _ = estimate_albedo(np.stack(textures), np.stack(weights), geo.normals,
                                 albedo[lv] if lv < len(albedo) else np.full(geo.n, np.nan), np.stack(lights0),
                                 prior_frames=0.5, iterations=2)
        final_albedo.append(rho)
    return ShapeFit(out_face, Appearance(tuple(final_albedo), tuple(g.normals for g in out_face.geometry)), states, resid)


def _spacing(view: ViewInput, st: FaceState, scale: float, spacing: float) -> float:
    cam = view.cam
    z = float((cam.R @ st.pose.t + cam.t)[2])
    return spacing * scale * 0.5 * (cam.fx + cam.fy) / z if z > 0 else 1.0

