"""Fit the model's eyes, brows and mouth to a face's image structure (a training-free active shape search).

On a face the tracker has never seen there is no texture to compare with yet, only what every
face has: dark upper-lid lines (lashes and the lid's shadow), dark brows above them and a dark
line between the lips. :data:`CONTOURS` lists these lines on the Candide mesh (chains of
vertices, or of means of vertices for the brows' centre lines). :func:`fit_features` is an active
shape search in the manner of Cootes and Taylor, with the Candide shape and animation units as
the shape model and a valley detector as the profile model: each line is sampled every few
pixels, each sample looks along the line's image normal for the darkest point of the smoothed
image within a search radius (a valley, subpixel by a parabola, weighted by its depth), and the
head pose, the shape units and a few animation units are fitted so that the lines pass through
those points (Gauss-Newton on the point-to-line distances along the normals, with Gaussian
priors), with the radius shrinking from a fifth of the eye distance to a few pixels.

The ends of each line (the eye corners, the mouth corners) are searched along the line too:
beyond the corner the valley fades, so the corner is where the valley depth along the line's
continuation falls below half its depth inside.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from calibration.camera import Camera
from tracking.face.tracker.geometry import HeadPose, eye_corner_gradient
from tracking.face.tracker.image import PreparedFrame, prepare_frame
from tracking.face.tracker.projection import camera_arrays, project_samples
from tracking.face.tracker.shaped import ShapedFace

__all__ = ["CONTOURS", "FeatureLines", "FeatureFit", "fit_features", "FIT_SHAPE_UNITS", "FIT_ANIMATION_UNITS"]

#: The lines searched: name -> (chain of points, each a tuple of vertices averaged, relative weight).
#: Image-left and image-right are the subject's right and left.
CONTOURS: dict[str, tuple[tuple[tuple[int, ...], ...], float]] = {
    "upper_lid_right": (((53,), (98,), (54,), (106,), (56,)), 1.0),
    "upper_lid_left": (((20,), (97,), (21,), (105,), (23,)), 1.0),
    "brow_right": (((48,), (49, 51), (50,)), 0.6),
    "brow_left": (((15,), (16, 18), (17,)), 0.6),
    "mouth": (((64,), (89,), (84,), (87,), (83,), (88,), (31,)), 1.0),
}
#: Lines whose two ends are searched along the line (eye and mouth corners).
_CORNER_LINES = ("upper_lid_right", "upper_lid_left", "mouth")

#: Shape units :func:`fit_features` adjusts.
FIT_SHAPE_UNITS: tuple[str, ...] = (
    "eyebrows_vertical_position",
    "eyes_vertical_position",
    "eyes_width",
    "eye_separation_distance",
    "mouth_vertical_position",
    "mouth_width",
    "nose_vertical_position",
)
#: Animation units :func:`fit_features` adjusts (a smile or an open mouth changes the mouth line).
FIT_ANIMATION_UNITS: tuple[str, ...] = ("smile", "jaw_drop", "lip_stretcher")


@dataclass(frozen=True)
class FeatureFit:
    """Result of :func:`fit_features`.

    Attributes
    ----------
    pose : HeadPose, world frame
    sigma : (S,) float64, shape weights (model order; units not fitted keep the face's)
    au : dict key -> weight of the animation units fitted
    residual_px : float, median distance of the lines to their found points, pixels
    found : float, share of the line samples that found a valley
    """

    pose: HeadPose
    sigma: np.ndarray
    au: dict
    residual_px: float
    found: float


def _chain_samples(face: ShapedFace, step_model: float = 0.03):
    """Per contour, the sample points as vertex weights (M, V), their contour id and corner flags."""
    V = face.model.n_vertices
    rows, ids, ends = [], [], []
    v0 = face.model.vertices0
    for ci, (name, (chain, _w)) in enumerate(CONTOURS.items()):
        nodes = []
        for group in chain:
            w = np.zeros(V)
            w[list(group)] = 1.0 / len(group)
            nodes.append(w)
        pos = [w @ v0 for w in nodes]
        for k in range(len(nodes) - 1):
            L = float(np.linalg.norm(pos[k + 1] - pos[k]))
            n = max(1, int(np.ceil(L / step_model)))
            for j in range(n + (1 if k == len(nodes) - 2 else 0)):
                lam = j / n
                rows.append((1 - lam) * nodes[k] + lam * nodes[k + 1])
                ids.append(ci)
                ends.append(0)
        # the first and last sample of the chain are its ends
        first = len(rows) - sum(1 for i in ids if i == ci)
        ends[first] = -1
        ends[-1] = 1
    return np.array(rows), np.array(ids), np.array(ends)


def _profiles(frame: PreparedFrame, level: int, px: np.ndarray, dirs: np.ndarray, radius: float,
              step: float) -> tuple[np.ndarray, np.ndarray]:
    """Intensity profiles along ``dirs`` through ``px`` (full-resolution pixels): offsets (T,) and values (M, T)."""
    t = np.arange(-radius, radius + 1e-9, step)
    pts = px[:, None, :] + t[None, :, None] * dirs[:, None, :]
    vals, _ = frame.sample(level, pts.reshape(-1, 2))
    return t, vals[:, 0].reshape(len(px), len(t)).astype(np.float64)


def _valley(t: np.ndarray, prof: np.ndarray, prior_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Offset of the darkest point of each profile (subpixel) and its depth below the profile's ends."""
    M, T = prof.shape
    # a mild preference for small moves: darker by the depth is needed to move by the prior distance
    rng = prof.max(axis=1, keepdims=True) - prof.min(axis=1, keepdims=True)
    cost = prof + 0.15 * rng * (t[None, :] / max(prior_px, 1e-6)) ** 2
    i = np.argmin(cost, axis=1)
    i = np.clip(i, 1, T - 2)
    a, b, c = cost[np.arange(M), i - 1], cost[np.arange(M), i], cost[np.arange(M), i + 1]
    den = a - 2 * b + c
    off = np.where(den > 1e-12, 0.5 * (a - c) / np.where(den > 1e-12, den, 1.0), 0.0)
    off = np.clip(off, -1.0, 1.0)
    dt = t[1] - t[0]
    at = t[i] + off * dt
    k = max(1, T // 6)
    ends = 0.5 * (prof[:, :k].mean(axis=1) + prof[:, -k:].mean(axis=1))
    depth = ends - prof[np.arange(M), i]
    interior = (i > 1) & (i < T - 2)
    return at, np.where(interior, depth, 0.0)


class FeatureLines:
    """The lines of :data:`CONTOURS` sampled on a model: each sample a weighted mean of vertices.

    Parameters
    ----------
    face : ShapedFace
    step_model : float, model units between samples
    """

    def __init__(self, face: ShapedFace, step_model: float = 0.03):
        self.weights, self.ids, self.ends = _chain_samples(face, step_model)
        self.line_weight = np.array([CONTOURS[n][1] for n in CONTOURS])[self.ids]
        self.names = tuple(CONTOURS)

    def points(self, vertices: np.ndarray) -> np.ndarray:
        """(M, 3) sample positions from the (V, 3) vertices."""
        return self.weights @ vertices

    def directions(self, vertex_dirs: np.ndarray) -> np.ndarray:
        """(K, M, 3) sample displacements from (K, V, 3) vertex displacements."""
        return np.einsum("mv,kvj->kmj", self.weights, vertex_dirs)

    def residuals(self, frame: PreparedFrame, cam, pose: HeadPose, scale: float, P: np.ndarray, dirs: np.ndarray,
                  radius: float, iod: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """Point-to-line residuals of the lines against the valleys found near them in one view.

        Parameters
        ----------
        frame : PreparedFrame of the view
        cam : CameraArrays
        pose : HeadPose
        scale : float, metres per model unit
        P : (M, 3) float64, the samples in model units
        dirs : (K, M, 3) float64, their displacement per unit of each non-pose parameter
        radius : float, pixels searched each side of a line
        iod : float, pixels between the outer eye corners (sets smoothing and corner search)

        Returns
        -------
        J : (R, 6 + K) float64, d residual / d (pose increment, parameters), pixels
        r : (R,) float64, pixels
        w : (R,) float64, weights (valley depth relative to the view's typical depth)
        found : float, share of samples with a valley
        """
        proj = project_samples(cam, pose, scale, P, dirs)
        px = proj.px
        level = int(np.clip(np.floor(np.log2(max(iod, 1.0) / 40.0)), 0, len(frame.levels) - 1))
        tang = np.zeros_like(px)
        for ci in range(len(self.names)):
            m = np.nonzero(self.ids == ci)[0]
            tang[m] = np.gradient(px[m], axis=0)
        tang /= np.maximum(np.linalg.norm(tang, axis=1, keepdims=True), 1e-9)
        nrm = np.stack([-tang[:, 1], tang[:, 0]], axis=1)
        step = max(0.5, radius / 12)
        t, prof = _profiles(frame, level, px, nrm, radius, step)
        off, depth = _valley(t, prof, radius)
        typical = max(float(np.percentile(depth, 75)), 1e-6)
        w = self.line_weight * np.clip(depth / typical, 0.0, 1.0)
        rows_J = [np.einsum("mi,mik->mk", nrm, proj.J)]
        r = [-off]
        wts = [w]
        for ci, name in enumerate(self.names):
            if name not in _CORNER_LINES:
                continue
            m = np.nonzero(self.ids == ci)[0]
            inside = float(np.median(depth[m])) if len(m) else 0.0
            if inside <= 0:
                continue
            for k_end, k_in in ((m[0], m[1]), (m[-1], m[-2])):
                out_dir = px[k_end] - px[k_in]
                out_dir /= max(np.linalg.norm(out_dir), 1e-9)
                side = np.array([-out_dir[1], out_dir[0]])
                steps = np.arange(-radius, radius + 1e-9, step)
                centres = px[k_end][None] + steps[:, None] * out_dir[None]
                _, pr = _profiles(frame, level, centres, np.repeat(side[None], len(steps), 0), 0.12 * iod, 0.5)
                _, dep = _valley(np.arange(pr.shape[1], dtype=np.float64), pr, 1e9)
                j = np.nonzero((dep < 0.5 * inside) & (steps > -0.5 * radius))[0]
                if not len(j):
                    continue
                rows_J.append((out_dir @ proj.J[k_end])[None])
                r.append(np.array([-steps[j[0]]]))
                wts.append(np.array([2.0 * CONTOURS[name][1]]))
        return np.concatenate(rows_J), np.concatenate(r), np.concatenate(wts), float(np.mean(depth > 0))


def fit_features(image: np.ndarray, camera: Camera, face: ShapedFace, pose: HeadPose, *,
                 shape_units: Sequence[str] = FIT_SHAPE_UNITS, animation_units: Sequence[str] = FIT_ANIMATION_UNITS,
                 iterations: int = 12, su_sd: float = 0.6, rot_sd_deg: float = 12.0) -> FeatureFit:
    """Fit pose, shape units and a few animation units to the face's lid, brow and mouth lines.

    Parameters
    ----------
    image : (H, W, 3) BGR or (H, W) grey frame
    camera : Camera
    face : ShapedFace (its shape is the starting point and the prior's mean)
    pose : HeadPose, world frame (e.g. from :func:`~tracking.face.tracker.initialise.pose_from_landmarks`)
    shape_units, animation_units : sequence of str
        The units adjusted.
    iterations : int
    su_sd : float
        Prior standard deviation of the shape units' change.
    rot_sd_deg : float, degrees
        Prior standard deviation of the rotation's change per step.

    Returns
    -------
    FeatureFit
    """
    model = face.model
    cam = camera_arrays(camera)
    lines = FeatureLines(face)
    su_idx = [model.su_index(k) for k in shape_units]
    au_idx = [model.au_index(k) for k in animation_units]
    S, A = len(su_idx), len(au_idx)
    sigma = np.array(face.sigma, dtype=np.float64)
    sig_fit = np.zeros(S)
    au = np.zeros(A)
    base = face.vertices()
    dirs = lines.directions(np.concatenate([model.su_deltas[su_idx], model.au_deltas[au_idx]]))
    st = pose
    eye = project_samples(cam, pose, face.scale, base[[20, 53]], jacobian=False).px
    iod = float(np.linalg.norm(eye[0] - eye[1]))
    if not np.isfinite(iod) or iod < 4:
        return FeatureFit(pose, sigma, dict(zip(animation_units, au)), float("nan"), 0.0)
    px_all = project_samples(cam, pose, face.scale, base, jacobian=False).px
    lo, hi = px_all.min(axis=0), px_all.max(axis=0)
    pad = 0.5 * (hi - lo).max()
    frame = prepare_frame(image, 3, roi=(lo[0] - pad, lo[1] - pad, hi[0] + pad, hi[1] + pad),
                          smooth=max(0.6, 0.02 * iod))
    radius0, radius1 = 0.2 * iod, max(2.0, 0.05 * iod)
    prior_rot = 1.0 / np.radians(rot_sd_deg) ** 2
    resid, found = float("nan"), 0.0
    for it in range(iterations):
        radius = radius0 * (radius1 / radius0) ** (it / max(1, iterations - 1))
        V = base + np.tensordot(sig_fit, model.su_deltas[su_idx], axes=(0, 0)) + np.tensordot(au, model.au_deltas[au_idx], axes=(0, 0))
        P = lines.points(V)
        sig_now = sigma.copy()
        sig_now[su_idx] += sig_fit
        d, grad = eye_corner_gradient(model, sig_now)
        scale = face.eye_corner_distance_m / d
        dirs_now = dirs.copy()
        dirs_now[:S] += (-grad[su_idx] / d)[:, None, None] * P[None]  # the metric convention rescales the face
        J, rr, ww, found = lines.residuals(frame, cam, st, scale, P, dirs_now, radius, iod)
        resid = float(np.median(np.abs(rr[: len(P)][ww[: len(P)] > 0]))) if (ww[: len(P)] > 0).any() else float("nan")
        sd_px = max(1.0, 0.02 * iod)
        Jw = J * (ww / sd_px**2)[:, None]
        H = Jw.T @ J
        g = Jw.T @ rr
        n_par = 6 + S + A
        Pd = np.zeros(n_par)
        pg = np.zeros(n_par)
        Pd[:3] = prior_rot
        Pd[3:6] = 1.0 / 0.05**2
        Pd[6:6 + S] = 1.0 / su_sd**2
        pg[6:6 + S] = sig_fit / su_sd**2
        Pd[6 + S:] = 1.0 / 0.5**2
        pg[6 + S:] = au / 0.5**2
        delta = -np.linalg.solve(H + np.diag(Pd) + 1e-3 * np.diag(np.maximum(np.diag(H), 1e-9)), g + pg)
        move = np.abs(J[: len(P)] @ delta).max() if len(P) else 0.0
        if move > radius:  # a step moves no line by more than the search radius
            delta *= radius / move
        st = st.updated(delta[:3], delta[3:6])
        sig_fit = np.clip(sig_fit + delta[6:6 + S], -2.0, 2.0)
        au = np.clip(au + delta[6 + S:], 0.0, 1.0)
    sigma[su_idx] = sigma[su_idx] + sig_fit
    return FeatureFit(st, sigma, dict(zip(animation_units, au)), resid, found)
