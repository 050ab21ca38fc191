"""Frame-by-frame silhouette tracking: initialise from the visual hull, decide between hypotheses,
estimate the bone lengths, then follow the body with a constant-velocity prediction.

States of :class:`SilhouetteTracker`:

- *search*: carve the visual hull of this frame (:mod:`tracking.body.visual_hull`); if it looks
  like a person, fit every starting hypothesis (:func:`tracking.body.initial_pose.pose_hypotheses`)
  to the silhouettes at once and keep the best few that face different ways.
- *decide*: track those hypotheses side by side for ``decide_frames`` frames and keep the one
  with the lowest total energy: a body tracked facing the wrong way has to bend its knees
  forwards and drags its feet heels first, which costs; picking on one frame would be a coin toss
  for a person standing straight.
- *track*: fit each frame from the prediction ``theta_t-1 + damping * (theta_t-1 - theta_t-2)``.
  A frame whose fitted model overlaps the silhouettes badly is refitted from the last good pose
  without velocity; if that fails too it is untracked, and after ``lost_frames`` of those the
  tracker searches again.

Bone lengths and girths (the shape ``phi``) are estimated over the first frames after the
decision (poses and shape alternately, :func:`tracking.body.silhouette_fit.fit_shape`, with an
anthropometric prior), then held; the frames tracked meanwhile are refitted with the final shape.

A camera whose mask is empty (or almost all foreground) while the others see the body is left out
of that frame; so is one whose mask the fitted body does not explain at all when the others agree.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from calibration.camera import Camera
from tracking.body.body_model import LAYOUT, N_POSE, N_SHAPE, REFERENCE_HEIGHT_M
from tracking.body.body_model_torch import TorchBody
from tracking.body.capsule_raster import capsule_mask, mask_iou
from tracking.body.initial_pose import pose_hypotheses
from tracking.body.observations import mask_features, stack_observations
from tracking.body.smoothing import canonical_rotvec, predict_root_rotation
from tracking.body.silhouette_fit import CameraTensors, FitWeights, Observations, capsules_2d, fit_pose, fit_shape
from tracking.body.visual_hull import carve, hull_extremities, locate_subject, up_direction

__all__ = ["TrackerSettings", "SilhouetteTracker", "TrackResult", "default_sigma_pred"]

# Shape prior: adult stature about 1.70 m with a standard deviation of about 0.09 m (log 0.055,
# widened to 0.08); segment lengths within about 6 % of Winter's proportions; girths within 20 %.
PRIOR_HEIGHT_M = 1.70
PRIOR_HEIGHT_SIGMA = 0.08
PRIOR_LENGTH_SIGMA = 0.06
PRIOR_GIRTH_SIGMA = 0.2


def default_sigma_pred(fps: float) -> np.ndarray:
    """How far each parameter may move from its prediction in one frame (1 sigma), at ``fps``.

    Root translation 0.03 m and rotations 0.08 rad at 30 frames/s, limbs 0.25 rad, scaled
    with the frame interval (faster video, smaller steps).
    """
    s = np.full(N_POSE, 0.25)
    s[0:3] = 0.03
    s[3:6] = 0.08
    for name in ("spine", "chest", "neck", "head", "l_clavicle", "r_clavicle"):
        s[LAYOUT.slices[name]] = 0.12
    return s * (30.0 / float(fps))


@dataclass(frozen=True)
class TrackerSettings:
    """Knobs of the tracker (defaults for 4-8 cameras at about 320 x 240 processing resolution).

    Attributes
    ----------
    n_samples : int, foreground samples per camera and frame
    iterations : int, Levenberg-Marquardt iterations per frame
    init_iterations : int, iterations for the starting hypotheses
    n_yaw : int, starting headings
    keep_hypotheses : int, hypotheses tracked while deciding
    decide_frames : int
    shape_frames : int, frames after which the shape is fixed
    min_iou : float, mean IoU of model and silhouettes below which a frame is not tracked
    lost_frames : int, untracked frames in a row before searching again
    velocity_damping : float
    min_fg_fraction, max_fg_fraction : float, a camera's mask outside these fractions of its image is left out
    weights : FitWeights
    """

    n_samples: int = 500
    iterations: int = 5
    init_iterations: int = 25
    n_yaw: int = 8
    keep_hypotheses: int = 2
    decide_frames: int = 8
    shape_frames: int = 24
    min_iou: float = 0.45
    lost_frames: int = 3
    velocity_damping: float = 0.7
    min_fg_fraction: float = 0.0005
    max_fg_fraction: float = 0.6
    weights: FitWeights = field(default_factory=FitWeights)


@dataclass
class _Frame:
    t: int
    obs: Observations
    masks: list
    cam_ok: np.ndarray
    theta: np.ndarray | None = None
    iou: np.ndarray | None = None
    reason: str = ""


@dataclass(frozen=True)
class TrackResult:
    """What the tracker made of a run of frames.

    Attributes
    ----------
    frames : (F,) int, take frame numbers
    theta : (F, N_POSE) float64, pose vectors (NaN where untracked)
    tracked : (F,) bool
    confidence : (F,) float64 in [0, 1]: mean IoU of the fitted model with the silhouettes
    iou : (F, C) float64: per camera (NaN where a camera was left out)
    phi : (N_SHAPE,) float64, the fitted shape
    reasons : tuple of str, why each untracked frame is (empty when tracked)
    """

    frames: np.ndarray
    theta: np.ndarray
    tracked: np.ndarray
    confidence: np.ndarray
    iou: np.ndarray
    phi: np.ndarray
    reasons: tuple


class SilhouetteTracker:
    """Tracks one person through a stream of per-camera masks.

    Parameters
    ----------
    cameras : sequence of Camera, at the masks' resolution, in mask order
    fps : float
    settings : TrackerSettings, optional
    phi : (N_SHAPE,) float64, optional: a known shape (then not estimated)
    guide : mapping of frame number -> (N_POSE,) pose, optional
        Poses from an earlier pass: where one is given the tracker starts from it instead of
        searching or predicting (the prediction still acts as the prior).
    """

    def __init__(self, cameras, fps: float, settings: TrackerSettings | None = None, phi=None, guide=None):
        self.cameras = list(cameras)
        self.fps = float(fps)
        self.settings = settings or TrackerSettings()
        s = self.settings
        if s.weights.sigma_pred is None:
            self.settings = s = TrackerSettings(**{**s.__dict__, "weights": FitWeights(
                **{**s.weights.__dict__, "sigma_pred": default_sigma_pred(self.fps)})})
        self.ct = CameraTensors.from_cameras(self.cameras, torch.float64)
        self.body = TorchBody(torch.float64)
        self.up = up_direction(self.cameras)
        self.phi = np.zeros(N_SHAPE) if phi is None else np.asarray(phi, dtype=np.float64)
        self.shape_state = "fixed" if phi is not None else "none"  # none -> provisional -> fixed
        self.frames: list[_Frame] = []
        self.state = "search"
        self._hyp: np.ndarray | None = None
        self._hyp_prev: np.ndarray | None = None
        self._hyp_cost: np.ndarray | None = None
        self._hyp_frames: list[tuple[_Frame, np.ndarray]] = []
        self._lost = 0
        self._shape_pending: list[_Frame] = []
        self._cur: np.ndarray | None = None
        self._prev: np.ndarray | None = None
        self.guide = dict(guide or {})

    # ------------------------------------------------------------------------------ helpers

    def _tensor(self, a) -> torch.Tensor:
        return torch.as_tensor(np.asarray(a, dtype=np.float64))

    def _phi_t(self) -> torch.Tensor:
        return self._tensor(self.phi)

    def _fit(self, theta0, obs: Observations, pred, iterations: int):
        th0 = self._tensor(np.atleast_2d(theta0))
        B = th0.shape[0]
        o = obs if obs.dt.shape[0] == B else obs.expand(B)
        p = None if pred is None else self._tensor(np.atleast_2d(pred))
        th, cost = fit_pose(th0, self._phi_t(), self.body, self.ct, o, self.settings.weights, p, iterations=iterations)
        th = th.double().numpy()
        th[:, 3:6] = canonical_rotvec(th[:, 3:6])
        return th, cost.double().numpy()

    def model_masks(self, theta) -> list:
        """The fitted body's silhouette in every camera: list of (H, W) uint8 0/1."""
        with torch.no_grad():
            ends, radii, _ = self.body.capsules(self._tensor(theta)[None], self._phi_t())
            px, rpx, ok = capsules_2d(ends, radii, self.ct)
        return [capsule_mask(px[0, c].numpy(), rpx[0, c].numpy(), cam.image_size, ok=ok[0, c].numpy())
                for c, cam in enumerate(self.cameras)]

    def _ious(self, theta, fr: _Frame) -> np.ndarray:
        out = np.full(len(self.cameras), np.nan)
        for c, mm in enumerate(self.model_masks(theta)):
            if fr.cam_ok[c]:
                v = mask_iou(mm, fr.masks[c])
                out[c] = 0.0 if np.isnan(v) else v
        return out

    def _accept(self, fr: _Frame, theta, iou) -> bool:
        good = np.isfinite(iou)
        conf = float(np.nanmean(iou)) if good.any() else 0.0
        return bool(good.sum() >= 2 and conf >= self.settings.min_iou)

    # ------------------------------------------------------------------------------ per frame

    def process(self, t: int, masks) -> None:
        """Take one frame's masks (one per camera, (H, W) uint8 0/1, at the cameras' resolution)."""
        s = self.settings
        feats, ok = [], []
        for cam, m in zip(self.cameras, masks):
            frac = float(np.count_nonzero(m)) / m.size
            good = s.min_fg_fraction <= frac <= s.max_fg_fraction
            ok.append(good)
            feats.append(mask_features(m if good else np.zeros_like(m), s.n_samples))
        ok = np.array(ok)
        obs = stack_observations(feats, s.n_samples, ok.astype(np.float32))
        fr = _Frame(int(t), obs, list(masks), ok)
        self.frames.append(fr)
        if ok.sum() < 2:
            fr.reason = "fewer than two cameras see the subject"
            self._lose()
            return
        g = self.guide.get(fr.t)
        if g is not None and np.all(np.isfinite(g)) and self.state != "decide":
            self._guided_step(fr)
        elif self.state == "search":
            self._search(fr)
        elif self.state == "decide":
            self._decide_step(fr)
        else:
            self._track_step(fr)

    def _lose(self) -> None:
        self._lost += 1
        if self.state == "decide":
            self._commit_decision()
        if self.state == "track" and self._lost >= self.settings.lost_frames:
            self.state = "search"

    def _search(self, fr: _Frame) -> None:
        s = self.settings
        cams = [c for c, k in zip(self.cameras, fr.cam_ok) if k]
        ms = [m for m, k in zip(fr.masks, fr.cam_ok) if k]
        centre = locate_subject(cams, ms)
        if centre is None:
            fr.reason = "no subject found"
            return
        hull = carve(cams, ms, centre, self.up)
        ex = hull_extremities(hull)
        if ex is None or ex.top - ex.bottom < 0.8 or not 0.01 <= hull.volume_m3 <= 1.5:
            fr.reason = "the visual hull does not look like a person"
            return
        if self.shape_state == "none":
            self.phi = np.zeros(N_SHAPE)
            self.phi[0] = np.log(PRIOR_HEIGHT_M / REFERENCE_HEIGHT_M)
        hyps = pose_hypotheses(ex, self.up, self.phi, n_yaw=s.n_yaw)
        th, cost = self._fit(hyps, fr.obs, None, s.init_iterations)
        keep = self._distinct_best(th, cost, s.keep_hypotheses)
        self._hyp = th[keep]
        self._hyp_prev = None
        self._hyp_cost = cost[keep].copy()
        self._hyp_frames = [(fr, th[keep].copy())]
        self.state = "decide"
        if s.decide_frames <= 1 or len(keep) == 1:
            self._commit_decision()

    @staticmethod
    def _facing(theta: np.ndarray) -> np.ndarray:
        from tracking.body.body_model_torch import rotvec_to_matrix

        R = rotvec_to_matrix(torch.as_tensor(theta[:, 3:6])).numpy()
        return R[:, :, 2]  # the body's forward (+Z) axis in the world

    def _distinct_best(self, th: np.ndarray, cost: np.ndarray, k: int) -> np.ndarray:
        order = np.argsort(cost)
        fwd = self._facing(th)
        keep = []
        for i in order:
            if all(float(fwd[i] @ fwd[j]) < 0.0 for j in keep):
                keep.append(int(i))
            if len(keep) >= k:
                break
        return np.array(keep)

    def _predict(self, cur: np.ndarray, prev: np.ndarray | None) -> np.ndarray:
        """Constant-velocity prediction of one pose (N_POSE,) or a batch (B, N_POSE); the root
        rotation is extrapolated as a rotation (its rotation vector may wrap round)."""
        if prev is None:
            return cur.copy()
        d = self.settings.velocity_damping
        out = cur + d * (cur - prev)
        c2, p2, o2 = np.atleast_2d(cur), np.atleast_2d(prev), np.atleast_2d(out)
        for i in range(len(o2)):
            o2[i, 3:6] = predict_root_rotation(c2[i, 3:6], p2[i, 3:6], d)
        return o2.reshape(out.shape)

    def _decide_step(self, fr: _Frame) -> None:
        pred = self._predict(self._hyp, self._hyp_prev)
        th, cost = self._fit(pred, fr.obs, pred, self.settings.iterations)
        self._hyp_prev, self._hyp = self._hyp, th
        self._hyp_cost += cost
        self._hyp_frames.append((fr, th.copy()))
        if len(self._hyp_frames) >= self.settings.decide_frames:
            self._commit_decision()

    def _commit_decision(self) -> None:
        best = int(np.argmin(self._hyp_cost))
        for fr, th in self._hyp_frames:
            fr.theta = th[best]
        if self.shape_state != "fixed":
            self._shape_pending.extend(f for f, _ in self._hyp_frames)
            self._estimate_shape(final=False)
        for fr, _ in self._hyp_frames:
            self._finish_frame(fr)
        self._prev = self._hyp_prev[best] if self._hyp_prev is not None else None
        self._cur = self._hyp[best]
        last = self._hyp_frames[-1][0]
        self._cur = last.theta if last.theta is not None else self._cur
        self._hyp_frames = []
        self.state = "track"
        self._lost = 0

    def _finish_frame(self, fr: _Frame) -> None:
        if fr.theta is None:
            return
        fr.iou = self._ious(fr.theta, fr)
        if not self._accept(fr, fr.theta, fr.iou):
            fr.reason = "the fitted body does not match the silhouettes"

    def _guided_step(self, fr: _Frame) -> None:
        s = self.settings
        pred = self._predict(self._cur, self._prev) if self.state == "track" and self._cur is not None else None
        start = self.guide[fr.t]
        th, _ = self._fit(start, fr.obs, pred, s.iterations)
        th = th[0]
        iou = self._ious(th, fr)
        fr.theta, fr.iou = th, iou
        if self._accept(fr, th, iou):
            self._prev, self._cur = (self._cur if self.state == "track" else None), th
            self.state = "track"
            self._lost = 0
        else:
            fr.reason = "the fitted body does not match the silhouettes"
            self._lost += 1
            if self._lost >= s.lost_frames:
                self.state = "search"

    def _track_step(self, fr: _Frame) -> None:
        s = self.settings
        pred = self._predict(self._cur, self._prev)
        th, _ = self._fit(pred, fr.obs, pred, s.iterations)
        th = th[0]
        iou = self._ious(th, fr)
        if not self._accept(fr, th, iou):
            th2, _ = self._fit(self._cur, fr.obs, self._cur, 2 * s.iterations)
            iou2 = self._ious(th2[0], fr)
            if np.nanmean(iou2) > np.nanmean(iou):
                th, iou = th2[0], iou2
        fr.theta, fr.iou = th, iou
        if self._accept(fr, th, iou):
            self._prev, self._cur = self._cur, th
            self._lost = 0
            if self.shape_state == "provisional":
                self._shape_pending.append(fr)
                if len(self._shape_pending) >= s.shape_frames:
                    self._estimate_shape(final=True)
        else:
            fr.reason = "the fitted body does not match the silhouettes"
            self._lost += 1
            if self._lost >= s.lost_frames:
                self.state = "search"

    # ------------------------------------------------------------------------------ shape

    def _estimate_shape(self, final: bool) -> None:
        frs = [f for f in self._shape_pending if f.theta is not None]
        if not frs:
            return
        pick = frs if len(frs) <= 12 else [frs[i] for i in np.linspace(0, len(frs) - 1, 12).round().astype(int)]
        obs = Observations(*(torch.cat([getattr(f.obs, k) for f in pick]) for k in ("dt", "fg", "fg_w", "cam_w")))
        theta = self._tensor(np.stack([f.theta for f in pick]))
        mean = torch.zeros(N_SHAPE, dtype=torch.float64)
        mean[0] = float(np.log(PRIOR_HEIGHT_M / REFERENCE_HEIGHT_M))
        sigma = torch.full((N_SHAPE,), PRIOR_LENGTH_SIGMA, dtype=torch.float64)
        sigma[0] = PRIOR_HEIGHT_SIGMA
        sigma[-5:] = PRIOR_GIRTH_SIGMA
        phi = self._phi_t()
        for _ in range(3):
            phi = fit_shape(theta, phi, self.body, self.ct, obs, self.settings.weights, mean, sigma, iterations=3)
            theta, _ = fit_pose(theta, phi, self.body, self.ct, obs, self.settings.weights, None, iterations=3)
        self.phi = phi.double().numpy()
        # refit every pending frame with the new shape
        allobs = Observations(*(torch.cat([getattr(f.obs, k) for f in frs]) for k in ("dt", "fg", "fg_w", "cam_w")))
        th, _ = fit_pose(self._tensor(np.stack([f.theta for f in frs])), phi, self.body, self.ct, allobs,
                         self.settings.weights, None, iterations=4)
        for f, t in zip(frs, th.double().numpy()):
            f.theta = t
            self._finish_frame(f)
        if frs[-1] is self.frames[-1] or self.state == "track":
            self._cur = frs[-1].theta
        self.shape_state = "fixed" if final else "provisional"
        if final:
            self._shape_pending = []

    # ------------------------------------------------------------------------------ result

    def finish(self) -> TrackResult:
        """Everything tracked so far (frames still being decided are decided now)."""
        if self.state == "decide" and self._hyp_frames:
            self._commit_decision()
        if self.shape_state == "provisional" and self._shape_pending:
            self._estimate_shape(final=True)
        F, C = len(self.frames), len(self.cameras)
        theta = np.full((F, N_POSE), np.nan)
        iou = np.full((F, C), np.nan)
        tracked = np.zeros(F, bool)
        reasons = []
        for i, fr in enumerate(self.frames):
            if fr.iou is not None:
                iou[i] = fr.iou
            ok = fr.theta is not None and fr.iou is not None and self._accept(fr, fr.theta, fr.iou)
            if ok:
                theta[i] = fr.theta
                tracked[i] = True
            reasons.append("" if ok else (fr.reason or "not tracked"))
        n_ok = np.isfinite(iou).sum(1)
        conf = np.where(n_ok > 0, np.nansum(iou, axis=1) / np.maximum(n_ok, 1), 0.0)
        return TrackResult(np.array([f.t for f in self.frames]), theta, tracked, conf, iou, self.phi.copy(),
                           tuple(reasons))
