"""The frame-by-frame tracker: find the face, follow it, notice when it is lost, find it again.

:class:`FaceTracker` is a small state machine over the frames of one take (all its cameras at
once):

- *searching*: the eigenface detector looks at every camera's frame (every
  ``TrackerSettings.detect_every`` frames); a face found starts a track
  (:mod:`tracking.face.tracker.initialise`: eyes and mouth from the box, refined eyes, a frontal
  pose, or triangulated with several cameras). The first start builds the face's appearance
  from that frame; a later one (after a loss) fits the new frame against the appearance learnt so
  far, from the detector's pose, and accepts it only if the fit is confident.
- *tracking*: the pose is predicted from the last two frames (constant velocity), the regions of
  interest and the occluded samples are taken at the prediction, and the frame is fitted
  (:func:`~tracking.face.tracker.solver.fit_frame`). Its statistics give the confidence and the
  lost-track test (:mod:`tracking.face.tracker.lost`); a lost frame is reported untracked and the
  tracker goes back to searching.

Confident frames refine the appearance (:func:`~tracking.face.tracker.appearance.blend_albedo`),
so the reference follows the face under the take's changing light.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from calibration.camera import Camera
from capture.errors import InputError
from tracking.face.detection.detect import detect  # the eigenface detector's public entry point
from tracking.face.tracker.appearance import Appearance, blend_albedo
from tracking.face.tracker.geometry import HeadPose
from tracking.face.tracker.image import PreparedFrame, as_grey01, prepare_crop, prepare_frame
from tracking.face.tracker.initialise import box_landmarks, pose_from_views, refine_eyes
from tracking.face.tracker.lost import Assessment, ResidualHistory, assess
from tracking.face.tracker.photometric import FixedBasis, initial_light
from tracking.face.tracker.projection import camera_arrays, facing, project_points, project_samples
from tracking.face.tracker.shaped import ShapedFace, shaped_face
from tracking.face.tracker.solver import FaceState, FitResult, Priors, ViewInput, fit_frame, image_level_for, view_residuals
from tracking.face.tracker.visibility import depth_labels

__all__ = ["TrackerSettings", "FrameResult", "FaceTracker", "OCCLUSION_FREE_DEG"]

#: A face turned less than this from a camera (its forward axis against the line of sight, degrees)
#: hides none of its own surface there: the nose starts covering the far cheek near 25 degrees.
OCCLUSION_FREE_DEG = 18.0


@dataclass(frozen=True)
class TrackerSettings:
    """Settings of :class:`FaceTracker`.

    Attributes
    ----------
    detect_every : int
        While searching, run the detector on every n-th frame.
    min_face_px : float
        Smallest face box the detector looks for, pixels.
    pyramid_levels : int
        Image pyramid levels prepared per frame.
    smooth : float, pixels
        Gaussian smoothing of each pyramid level before it is sampled.
    adapt_confidence : float
        Confidence a frame (and a view) needs to refine the albedo and the usual noise level.
    restart_confidence : float
        Confidence a re-found face's first fit needs to resume tracking.
    restart_residual : float
        ... and the most its residual may be, in units of the take's usual noise level (the fit is
        started from several poses; the one with the lowest residual is taken).
    relearn_after : int
        After this many frames in a row with a face detected that does not fit, the appearance is
        learnt again from the next detection (as for the first).
    priors : Priors
        The per-frame fit's priors.
    measure_scale : bool
        With two or more cameras, set the face's metric size from its triangulated eyes when it is
        first found (otherwise the model's metric convention, ``eye_corner_distance_m``, holds).
    adapt_rate : float in [0, 1]
        A confident frame moves the albedo this fraction of the way to what the frame shows
        (:func:`~tracking.face.tracker.appearance.blend_albedo`); 0: the reference stays.
    adapt_every : int
        ... every this many frames.
    world_up : (3,) float or None
        The world's up direction: a face first found is taken to be upright and to look level
        (perpendicular to it) towards the camera, turned only as its eye line shows (the rig's
        world has +Y up; with a guessed camera the world is the camera's frame, up -Y). None: the
        face is taken to look straight at the camera.
    """

    detect_every: int = 1
    min_face_px: float = 40.0
    pyramid_levels: int = 3
    smooth: float = 0.8
    adapt_confidence: float = 0.7
    restart_confidence: float = 0.5
    restart_residual: float = 2.5
    relearn_after: int = 3
    priors: Priors = Priors()
    measure_scale: bool = True
    adapt_rate: float = 0.25
    adapt_every: int = 3
    world_up: tuple[float, float, float] | None = (0.0, 1.0, 0.0)


@dataclass(frozen=True)
class FrameResult:
    """One frame's outcome.

    Attributes
    ----------
    tracked : bool
    pose : HeadPose or None (world frame)
    au : (A,) float64 or None, over the face's ``au_keys``
    confidence : float in [0, 1] (0 when untracked)
    reason : str
        Why the frame is untracked (empty when tracked).
    """

    tracked: bool
    pose: HeadPose | None
    au: np.ndarray | None
    confidence: float
    reason: str = ""


def _pinhole(camera: Camera) -> Camera:
    """The camera without its lens distortion (same focal lengths, centre and pose)."""
    k = camera.intrinsics
    return Camera(camera.name, camera.image_size, "pinhole", k[:4], camera.rt_cam_world)


def _undistort_maps(camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Full-frame maps from the pinhole twin's pixels to the camera's own (for ``cv2.remap``)."""
    K = camera.K
    w, h = camera.image_size
    return cv2.initUndistortRectifyMap(K, camera.dist, None, K, (w, h), cv2.CV_32FC1)


def _rotvec(R: np.ndarray) -> np.ndarray:
    c = np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)
    th = math.acos(c)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return 0.5 * w if th < 1e-9 else th / (2 * math.sin(th)) * w


class FaceTracker:
    """Track one face through the frames of a take (see the module docstring).

    Parameters
    ----------
    cameras : sequence of Camera
        The take's cameras (calibrated; one camera gives pose in its own metric convention).
    face : ShapedFace
        The model with the take's shape and scale.
    settings : TrackerSettings
    detector : callable (image, min_size) -> list of Detection, optional
        Default :func:`tracking.face.detect.detect`.
    """

    def __init__(self, cameras: Sequence[Camera], face: ShapedFace, settings: TrackerSettings = TrackerSettings(),
                 detector: Callable | None = None):
        if not cameras:
            raise InputError("FaceTracker: no cameras")
        self.cameras = {c.name: c for c in cameras}
        # the fit works on undistorted regions of each frame with the camera's pinhole twin: the lens
        # is undone once per frame (one remap of the face's region) instead of in every projection
        self.arrays = {c.name: camera_arrays(_pinhole(c)) for c in cameras}
        self._undistort = {c.name: _undistort_maps(c) for c in cameras if c.n_dist and np.any(c.dist != 0)}
        self.face = face
        self.settings = settings
        self.detector = detector or (lambda img, min_size: detect(img, min_size=min_size))
        self.appearance: Appearance | None = None
        self.history = ResidualHistory()
        self.state: FaceState | None = None
        self.prev: FaceState | None = None
        self.frames_seen = 0
        self.frames_since_search = 0
        self._ones = FixedBasis(tuple(np.ones((g.n, 1)) for g in face.geometry))
        self.state_light: dict = {}
        self.last_pose: HeadPose | None = None
        self.unfit = 0  # detections in a row that did not fit the learnt appearance

    # ------------------------------------------------------------------ helpers
    def _roi(self, cam, state: FaceState, margin: float = 0.3):
        px = project_samples(cam, state.pose, self.face.scale, self.face.vertices(state.coef), jacobian=False).px
        if not np.all(np.isfinite(px)):
            return None
        lo, hi = px.min(axis=0), px.max(axis=0)
        pad = margin * (hi - lo).max() + 8
        return (lo[0] - pad, lo[1] - pad, hi[0] + pad, hi[1] + pad)

    def _masks(self, cam, state: FaceState) -> tuple | None:
        """Per level, the samples not hidden behind another part of the face (None: all visible).

        A face turned less than :data:`OCCLUSION_FREE_DEG` from the camera hides nothing of itself."""
        c_world = -cam.R.T @ cam.t
        to_cam = c_world - state.pose.t
        cosang = float(state.pose.R[:, 2] @ to_cam / max(np.linalg.norm(to_cam), 1e-12))
        if cosang > math.cos(math.radians(OCCLUSION_FREE_DEG)):
            return None
        V = self.face.vertices(state.coef)
        px, X = project_points(cam, state.pose, self.face.scale, V)
        dl = depth_labels(px, X[:, 2], self.face.model.faces)
        if dl is None:
            return None
        out = []
        for g in self.face.geometry:
            ps, Xs = project_points(cam, state.pose, self.face.scale, g.points(state.coef))
            out.append(~dl.hidden(ps, Xs[:, 2]))
        return tuple(out)

    def _views(self, images: Mapping[str, np.ndarray], state: FaceState, appearance) -> list[ViewInput]:
        views = []
        for name, img in images.items():
            if name not in self.arrays:
                continue
            cam = self.arrays[name]
            roi = self._roi(cam, state)
            if roi is None:
                continue
            w, h = cam.size
            if roi[2] < 0 or roi[3] < 0 or roi[0] > w or roi[1] > h:
                continue
            frame = self._prepare(name, img, roi)
            views.append(ViewInput(cam, frame, appearance, self._masks(cam, state)))
        return views

    def _prepare(self, name: str, img: np.ndarray, roi) -> PreparedFrame:
        if name not in self._undistort:
            return prepare_frame(img, self.settings.pyramid_levels, roi=roi, smooth=self.settings.smooth)
        mx, my = self._undistort[name]
        H, W = mx.shape
        m = 2 ** (self.settings.pyramid_levels - 1)
        x0, y0 = max(0, int(np.floor(roi[0]))) // m * m, max(0, int(np.floor(roi[1]))) // m * m
        x1, y1 = min(W, int(np.ceil(roi[2]))), min(H, int(np.ceil(roi[3])))
        if x1 - x0 < 4 or y1 - y0 < 4:
            return prepare_frame(img, self.settings.pyramid_levels, roi=roi, smooth=self.settings.smooth)
        crop = cv2.remap(as_grey01(img), mx[y0:y1, x0:x1], my[y0:y1, x0:x1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return prepare_crop(crop, (x0, y0), (W, H), self.settings.pyramid_levels, smooth=self.settings.smooth)

    def _spacing_px(self, cam, pose: HeadPose, spacing: float) -> float:
        z = float((cam.R @ pose.t + cam.t)[2])
        return spacing * self.face.scale * 0.5 * (cam.fx + cam.fy) / z if z > 0 else 1.0

    def _textures(self, view: ViewInput, state: FaceState, fit_basis: bool):
        """Warped textures of one view per level, with weights for refining the albedo."""
        tx, ws = [], []
        cam = view.cam
        for li, g in enumerate(self.face.geometry):
            il = image_level_for(self._spacing_px(cam, state.pose, g.spacing), len(view.frame.levels))
            if fit_basis:
                warped, pred, ok = view_residuals(view, g, li, state, self.face.scale, il)
                r = warped - pred
                sg = max(1.4826 * float(np.median(np.abs(r[ok]))) if ok.any() else 1.0, 1e-3)
                inl = np.abs(r) < 2.5 * sg
            else:
                dummy = ViewInput(cam, view.frame, self._ones, view.masks)
                warped, _, ok = view_residuals(dummy, g, li, FaceState(state.pose, state.coef, {cam.name: np.zeros(1)}),
                                               self.face.scale, il)
                inl = np.ones_like(ok)
            P = g.points(state.coef)
            X = project_samples(cam, state.pose, self.face.scale, P, jacobian=False).X_cam
            cosv = facing(cam, state.pose, g.normals, X)
            w = np.clip((cosv - 0.2) / 0.5, 0.0, 1.0) * ok * inl
            tx.append(np.where(ok, warped, np.nan))
            ws.append(w)
        return tx, ws

    def _new_appearance(self, views: list[ViewInput], state: FaceState) -> tuple[Appearance, dict]:
        """The first appearance: this frame's textures, averaged over the cameras (each brought to the
        first camera's gain), as the reference the later frames' lighting is relative to.

        Returns the appearance and each camera's lighting coefficients with it.
        """
        normals = tuple(g.normals for g in self.face.geometry)
        per_view = [self._textures(v, state, fit_basis=False) for v in views]
        albedo = []
        gains = [1.0] * len(per_view)
        for li in range(len(self.face.geometry)):
            num = np.zeros(self.face.geometry[li].n)
            den = np.zeros_like(num)
            ref = None
            for vi, (tx, ws) in enumerate(per_view):
                t, w = np.nan_to_num(tx[li]), ws[li]
                if ref is None:
                    ref = (t, w)
                else:
                    m = (w > 0) & (ref[1] > 0)
                    if m.sum() > 10:
                        gains[vi] = float(np.sum(ref[0][m] * t[m]) / max(np.sum(t[m] ** 2), 1e-12)) if li == 0 else gains[vi]
                    t = t * gains[vi]
                num += w * t
                den += w
            albedo.append(np.where(den > 0.05, num / np.maximum(den, 1e-12), np.nan))
        lights = {}
        for v, g in zip(views, gains):
            c = initial_light()
            c[0] = 1.0 / g
            lights[v.cam.name] = c
        return Appearance(tuple(albedo), normals), lights

    def _prediction(self) -> FaceState:
        s, p = self.state, self.prev
        if p is None:
            return s
        dR = s.pose.R @ p.pose.R.T
        w = _rotvec(dR)
        ang = float(np.linalg.norm(w))
        if ang > math.radians(20):  # a jump, not a motion: do not extrapolate it
            return s
        pose = s.pose.updated(w, s.pose.t - p.pose.t)
        return FaceState(pose, s.coef, s.light)

    # ------------------------------------------------------------------ the step
    def step(self, images: Mapping[str, np.ndarray]) -> FrameResult:
        """Process one frame of every camera.

        Parameters
        ----------
        images : {camera name: (H, W, 3) BGR or (H, W) grey uint8 frame}
            The frame of each camera (cameras may be missing from a frame).

        Returns
        -------
        FrameResult
        """
        self.frames_seen += 1
        if self.state is None:
            return self._search(images)
        pred = self._prediction()
        views = self._views(images, pred, self.appearance)
        if not views:
            return self._lose("the face left every camera's view")
        res = fit_frame(views, self.face.geometry, self.face.scale, pred, prediction=pred, priors=self.settings.priors)
        verdict = assess(res.stats, self.history)
        if verdict.lost:
            return self._lose(verdict.reason)
        self._accept(res, verdict, views)
        return FrameResult(True, res.state.pose, res.state.coef.copy(), verdict.confidence)

    def _relative_residual(self, res: FitResult) -> float:
        """The fit's residual noise level over each camera's usual one (best camera; inf when unknown)."""
        out = []
        for k, st in res.stats.items():
            ref = self.history.reference(k)
            if math.isfinite(st.sigma) and math.isfinite(ref) and ref > 0 and st.visible > 0.3:
                out.append(st.sigma / ref)
        return min(out) if out else float("inf")

    def _lose(self, reason: str) -> FrameResult:
        if self.state is not None:
            self.state_light = dict(self.state.light)  # the light when last seen: where a restart begins
            self.last_pose = self.state.pose
        self.state = None
        self.prev = None
        self.frames_since_search = 0
        return FrameResult(False, None, None, 0.0, reason)

    def _accept(self, res: FitResult, verdict: Assessment, views: list[ViewInput]) -> None:
        self.prev, self.state = self.state, res.state
        for k, st in res.stats.items():
            if verdict.per_view.get(k, 0.0) >= self.settings.adapt_confidence:
                self.history.add(k, st.sigma)
        if (self.settings.adapt_rate > 0 and verdict.confidence >= self.settings.adapt_confidence
                and self.frames_seen % self.settings.adapt_every == 0):
            txs, wss, lts = [], [], []
            for v in views:
                if verdict.per_view.get(v.cam.name, 0.0) < self.settings.adapt_confidence:
                    continue
                vv = ViewInput(v.cam, v.frame, self.appearance, v.masks)
                tx, ws = self._textures(vv, res.state, fit_basis=True)
                txs.append(tx)
                wss.append(ws)
                lts.append(res.state.light[v.cam.name])
            self.appearance = blend_albedo(self.appearance, txs, wss, lts, self.settings.adapt_rate)

    def _search(self, images: Mapping[str, np.ndarray]) -> FrameResult:
        self.frames_since_search += 1
        if (self.frames_since_search - 1) % max(1, self.settings.detect_every):
            return FrameResult(False, None, None, 0.0, "looking for the face (detector skipped this frame)")
        landmarks = {}
        for name, img in images.items():
            if name not in self.cameras:
                continue
            dets = self.detector(img, self.settings.min_face_px)
            if not dets:
                continue
            d = dets[0]
            lm = box_landmarks(d.box)
            landmarks[name] = refine_eyes(as_grey01(img), lm, d.box[2])
        if not landmarks:
            return FrameResult(False, None, None, 0.0, "no face found")
        pose, scale = pose_from_views(landmarks, self.cameras, self.face, up_world=self.settings.world_up)
        if self.appearance is None and scale is not None and self.settings.measure_scale:
            # several cameras see the face: its size is measured, not assumed
            ecd = scale * self.face.eye_corner_distance_m / self.face.scale
            if 0.05 < ecd < 0.14:
                self.face = shaped_face(self.face.model, self.face.sigma, ecd, au_keys=self.face.au_keys)
        light = {n: initial_light() for n in self.cameras}
        start = FaceState(pose, np.zeros(len(self.face.au_keys)), light)
        if self.appearance is not None and self.unfit >= self.settings.relearn_after:
            # the face is seen but does not fit what was learnt (a new light, a new person): learn it again
            self.appearance = None
            self.history = ResidualHistory()
        if self.appearance is None:
            self.unfit = 0
            views = self._views(images, start, self._ones)
            if not views:
                return FrameResult(False, None, None, 0.0, "the face found is outside the cameras' views")
            self.appearance, lights = self._new_appearance(views, start)
            start = FaceState(start.pose, start.coef, {**start.light, **lights})
            self.state, self.prev = start, None
            return FrameResult(True, start.pose, start.coef.copy(), 1.0)
        wide = Priors(coef_sd=self.settings.priors.coef_sd, motion_rot_sd=math.radians(20), motion_t_sd=0.05,
                      motion_coef_sd=np.inf, lower=self.settings.priors.lower, upper=self.settings.priors.upper)
        if self.state_light:
            start = FaceState(start.pose, start.coef, {**start.light, **self.state_light})
        # two starts: the detector's (upright, facing the cameras) and the head's last pose moved to where
        # the detector now sees it (a face that was covered or left the view usually comes back as it went)
        starts = [start]
        if self.last_pose is not None:
            starts.append(FaceState(HeadPose(self.last_pose.R, start.pose.t), start.coef, start.light))
        up = start.pose.R[:, 1]
        for yaw in (-25.0, 25.0):  # and turned either way: the detector's box does not say how far
            starts.append(FaceState(start.pose.updated(math.radians(yaw) * up, np.zeros(3)), start.coef, start.light))
        best = None
        for st0 in starts:
            views = self._views(images, st0, self.appearance)
            if not views:
                continue
            res = fit_frame(views, self.face.geometry, self.face.scale, st0, prediction=st0, priors=wide,
                            schedule=((2, 8, "huber"), (1, 4, "tukey"), (0, 3, "tukey")))
            verdict = assess(res.stats, self.history)
            # the fit whose residual is lowest against the face's usual noise level
            score = self._relative_residual(res)
            if best is None or score < best[2]:
                best = (res, verdict, score)
        if best is None:
            return FrameResult(False, None, None, 0.0, "the face found is outside the cameras' views")
        res, verdict, score = best
        if score > self.settings.restart_residual:
            self.unfit += 1
            return FrameResult(False, None, None, 0.0, f"a face was found but does not fit the tracked one "
                                                       f"(residual {score:.1f}x the usual)")
        if verdict.lost or verdict.confidence < self.settings.restart_confidence:
            self.unfit += 1
            return FrameResult(False, None, None, 0.0, f"a face was found but does not fit the tracked one ({verdict.reason or 'low confidence'})")
        self.state, self.prev = res.state, None
        return FrameResult(True, res.state.pose, res.state.coef.copy(), verdict.confidence)
