"""Body tracking of a take: videos and a rig in, a Motion on the default skeleton out.

:func:`track_body` runs, for the take frames ``[start, end)``:

1. *Cameras*: every take camera must be in the rig; each video's frame size must be the rig's
   image size, or a known crop of it (:func:`calibration.crop.camera_for_video`).
2. *Background*: per camera, the per-pixel mode of ``background_samples`` frames spread over the
   range (:func:`tracking.body.foreground.estimate_background`), or a clean plate, or MOG2.
3. *Pass 1*: masks at the processing resolution (long side ``processing_long_side`` pixels), then
   :class:`tracking.body.tracker.SilhouetteTracker`.
4. *Pass 2*, when it matters: the background is estimated again from the same samples without
   the pixels the fitted body covered (a subject who stayed in one place long enough to enter
   the mode leaves a ghost in pass 1's background); where that changes the masks noticeably,
   every frame is refitted from its pass-1 pose.
5. *Smoothing*: a zero-phase low-pass of the poses within each tracked run
   (:func:`tracking.body.smoothing.smooth_poses`).

The result's Motion has the default skeleton's joints with the fitted bone lengths, NaN in
untracked frames.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from calibration.crop import camera_for_video
from calibration.rig import Rig
from capture.errors import CameraError, InputError
from capture.frames import frame_range, iter_frames
from capture.take import Take, probe_take
from tracking.body.body_model import N_POSE, height_of, pose_to_local_rotations, shape_skeleton
from tracking.body.capsule_raster import capsule_mask
from tracking.body.foreground import BackgroundModel, Mog2, clean_mask, estimate_background, foreground_mask
from tracking.body.motion import Motion
from tracking.body.observations import scaled_camera
from tracking.body.smoothing import smooth_poses
from tracking.body.tracker import SilhouetteTracker, TrackerSettings

__all__ = ["BodyTrackOptions", "BodyTrack", "track_body", "cameras_for_take", "project_model"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class BodyTrackOptions:
    """Options of :func:`track_body`.

    Attributes
    ----------
    processing_long_side : int, pixels: masks are computed with each image's longer side about this
    background_samples : int, frames the background mode is taken over
    foreground : {"mode", "mog2"}
    clean_plate : dict camera -> path of a video or image of the empty scene, optional
    second_pass : {"auto", "always", "never"}
    smoothing_hz : float or None, low-pass cut-off (None: no smoothing)
    mask_dir : path, optional: write each camera's masks there as a video (``<camera>_mask.mp4``)
    settings : TrackerSettings
    """

    processing_long_side: int = 320
    background_samples: int = 24
    foreground: str = "mode"
    clean_plate: dict | None = None
    second_pass: str = "auto"
    smoothing_hz: float | None = 6.0
    mask_dir: str | Path | None = None
    settings: TrackerSettings = field(default_factory=TrackerSettings)


class BodyTrack(NamedTuple):
    """The result of :func:`track_body` (unpacks as ``motion, tracked, confidence, info``).

    Attributes
    ----------
    motion : Motion, the default skeleton with the fitted bone lengths; NaN where untracked
    tracked : (F,) bool
    confidence : (F,) float64 in [0, 1], mean IoU of the fitted body with the silhouettes
    info : dict, JSON-serialisable details (goes into body.json's extra fields):
        ``start``, ``cameras``, ``processing_size``, ``height_m``, ``passes``, ``iou_per_camera``,
        ``untracked_reasons``, ``warnings``, ``timing_s``
    """

    motion: Motion
    tracked: np.ndarray
    confidence: np.ndarray
    info: dict


def cameras_for_take(take: Take, rig: Rig) -> tuple[list, list, list]:
    """The rig's cameras in take order, adjusted to their videos' frame sizes.

    Returns
    -------
    cameras : list of Camera (full resolution), notes : list of str (crops assumed), infos : list of VideoInfo
    """
    missing = [c for c in take.cameras if c not in rig]
    if missing:
        raise CameraError(f"camera {', '.join(map(repr, missing))} of the take is not in the rig "
                          f"(rig cameras: {', '.join(rig.names)}); calibrate it or pass the matching rig")
    infos = probe_take(take)
    cams, notes = [], []
    for name in take.cameras:
        cam, note = camera_for_video(rig[name], (infos[name].width, infos[name].height))
        cams.append(cam)
        if note:
            notes.append(note)
    return cams, notes, [infos[n] for n in take.cameras]


def _processing_scale(cams, long_side: int) -> float:
    biggest = max(max(c.image_size) for c in cams)
    return min(1.0, float(long_side) / biggest)


def _sample_frames(take: Take, t0: int, t1: int, k: int, scale: float) -> tuple[list[int], dict]:
    n = t1 - t0
    k = max(1, min(int(k), n))
    want = sorted(set(np.linspace(t0, t1 - 1, k).round().astype(int).tolist()))
    step = max(1, (t1 - t0) // max(1, len(want)))
    got: dict[str, list] = {c: [] for c in take.cameras}
    ts: list[int] = []
    # one pass with a step is cheaper than seeking; keep what lands on the wanted grid
    for t, imgs in iter_frames(take, start=t0, stop=t1, step=step, scale=scale):
        ts.append(t)
        for c in take.cameras:
            got[c].append(imgs[c])
    return ts, {c: np.stack(v) for c, v in got.items()}


def _read_clean_plate(path, size) -> np.ndarray:
    import cv2

    p = Path(path)
    if p.suffix.lower() in (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"):
        img = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if img is None:
            raise InputError(f"clean plate {p}: cannot read the image")
        frames = img[None]
    else:
        from capture.video import VideoReader

        with VideoReader(p) as r:
            frames = np.stack(list(r))
    return np.stack([cv2.resize(f, tuple(size), interpolation=cv2.INTER_AREA) for f in frames])


class _Masker:
    """Per-camera foreground masks at the processing resolution."""

    def __init__(self, kind: str, backgrounds: dict[str, BackgroundModel], samples: dict[str, np.ndarray]):
        self.kind = kind
        self.bg = backgrounds
        self.mog = {c: Mog2(warmup=s) for c, s in samples.items()} if kind == "mog2" else None

    def __call__(self, camera: str, image: np.ndarray) -> np.ndarray:
        if self.mog is not None:
            m = self.mog[camera].apply(image)
        else:
            m = foreground_mask(image, self.bg[camera])
        return clean_mask(m, min_area=max(20, image.shape[0] * image.shape[1] // 4000))


def _model_exclusion(tracker: SilhouetteTracker, theta_by_t: dict, ts: list[int], masks_fallback: dict,
                     dilate_px: float) -> dict[str, np.ndarray]:
    """Per camera (K, H, W) bool: pixels the fitted body (dilated) covers in each sample frame; the
    observed mask, dilated, where the sample frame was not tracked."""
    import cv2

    out = {}
    per_frame = []
    for t in ts:
        th = theta_by_t.get(t)
        if th is not None and np.all(np.isfinite(th)):
            per_frame.append(tracker.model_masks(th))
        else:
            per_frame.append(None)
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * int(dilate_px) + 1, 2 * int(dilate_px) + 1))
    for ci, cam in enumerate(tracker.cameras):
        name = cam.name
        ex = []
        for i, pm in enumerate(per_frame):
            m = pm[ci] if pm is not None else masks_fallback[name][i]
            ex.append(cv2.dilate(m, k) > 0)
        out[name] = np.stack(ex)
    return out


def track_body(take: Take, rig: Rig, *, keypoints=None, start: int = 0, end: int | None = None,
               progress: Callable[[int, int], None] | None = None, options: BodyTrackOptions | None = None
               ) -> BodyTrack:
    """Track the body of the person in ``take``.

    Parameters
    ----------
    take : capture.take.Take
    rig : calibration.rig.Rig, with every take camera (names match)
    keypoints : path, optional
        A folder of 2D keypoints per camera: the keypoint path
        (:func:`tracking.body.track_keypoints.track_keypoints`) instead of silhouettes.
    start, end : int, take frames ``[start, end)`` (clipped to what every camera has)
    progress : callable ``progress(done, total)``, optional, called from this thread once per
        frame of each pass (the total grows when a second pass runs)
    options : BodyTrackOptions

    Returns
    -------
    BodyTrack

    Raises
    ------
    CameraError, InputError, VideoError
        A camera missing from the rig, a video whose size matches neither the rig nor a known crop
        of it, an unreadable video, an empty frame range (the message names the camera or range).
    """
    if keypoints is not None:
        from tracking.body.track_keypoints import track_keypoints

        motion, tracked, conf, info = track_keypoints(take, rig, keypoints, start=start, end=end, progress=progress)
        return BodyTrack(motion, tracked, conf, info)
    opt = options or BodyTrackOptions()
    if opt.foreground not in ("mode", "mog2"):
        raise InputError(f"foreground must be 'mode' or 'mog2', not {opt.foreground!r}")
    if opt.second_pass not in ("auto", "always", "never"):
        raise InputError(f"second_pass must be 'auto', 'always' or 'never', not {opt.second_pass!r}")
    tic = time.perf_counter()
    timing: dict[str, float] = {}
    cams_full, notes, _ = cameras_for_take(take, rig)
    lo, hi = frame_range(take)
    t0 = max(lo, int(start))
    t1 = hi if end is None else min(hi, int(end))
    if t1 <= t0:
        raise InputError(f"no frames to track: take frames {start}..{end} against the {lo}..{hi - 1} every camera has")
    scale = _processing_scale(cams_full, opt.processing_long_side)
    # sizes the decoder produces at this scale
    from capture.video import output_size

    sizes = [output_size(c.image_size[0], c.image_size[1], scale) for c in cams_full]
    cams = [scaled_camera(c, s) for c, s in zip(cams_full, sizes)]
    warnings = list(notes)
    # background
    ts, samples = _sample_frames(take, t0, t1, opt.background_samples, scale)
    backgrounds = {}
    for cam, name in zip(cams, take.cameras):
        if opt.clean_plate and name in opt.clean_plate:
            backgrounds[name] = estimate_background(_read_clean_plate(opt.clean_plate[name], cam.image_size))
        else:
            backgrounds[name] = estimate_background(samples[name])
    timing["background"] = time.perf_counter() - tic
    total = t1 - t0
    done = 0

    def tick():
        nonlocal done
        done += 1
        if progress is not None:
            progress(done, total)

    def run_pass(masker: _Masker, guide=None, phi=None, keep_masks_at=()):
        tr = SilhouetteTracker(cams, take.fps, opt.settings, phi=phi, guide=guide)
        kept = {c: [] for c in take.cameras}
        for t, imgs in iter_frames(take, start=t0, stop=t1, scale=scale):
            masks = [masker(c, imgs[c]) for c in take.cameras]
            tr.process(t, masks)
            if t in keep_masks_at:
                for c, m in zip(take.cameras, masks):
                    kept[c].append(m)
            tick()
        return tr, tr.finish(), kept

    masker = _Masker(opt.foreground, backgrounds, samples)
    tp = time.perf_counter()
    tr1, res, sample_masks = run_pass(masker, keep_masks_at=set(ts))
    timing["pass1"] = time.perf_counter() - tp
    passes = 1
    if opt.foreground == "mode" and opt.second_pass != "never" and res.tracked.any():
        theta_by_t = {int(t): th for t, th, ok in zip(res.frames, res.theta, res.tracked) if ok}
        excl = _model_exclusion(tr1, theta_by_t, ts, sample_masks, dilate_px=max(2.0, 0.02 * max(cams[0].image_size)))
        changed = 0.0
        bg2 = {}
        for name in take.cameras:
            if opt.clean_plate and name in opt.clean_plate:
                bg2[name] = backgrounds[name]
                continue
            bg2[name] = estimate_background(samples[name], exclude=excl[name], previous=backgrounds[name])
            diff = np.abs(bg2[name].mean - backgrounds[name].mean).max(-1) > 20
            changed = max(changed, float(diff.mean()))
        if opt.second_pass == "always" or changed > 0.002:
            tp = time.perf_counter()
            total += t1 - t0
            guide = {int(t): th for t, th in zip(res.frames, res.theta) if np.all(np.isfinite(th))}
            _, res, _ = run_pass(_Masker("mode", bg2, samples), guide=guide, phi=res.phi)
            timing["pass2"] = time.perf_counter() - tp
            passes = 2
            backgrounds = bg2
    theta = res.theta
    if opt.smoothing_hz:
        theta = smooth_poses(theta, res.tracked, take.fps, opt.smoothing_hz)
    theta = np.where(res.tracked[:, None], theta, np.nan)
    skel = shape_skeleton(res.phi)
    root, rot = pose_to_local_rotations(np.nan_to_num(theta))
    root[~res.tracked] = np.nan
    rot[~res.tracked] = np.nan
    motion = Motion(skel, take.fps, root, rot)
    untracked = {int(t): r for t, r, ok in zip(res.frames, res.reasons, res.tracked) if not ok}
    if untracked:
        warnings.append(f"{len(untracked)} of {len(res.frames)} frames not tracked")
    if opt.mask_dir is not None:
        _write_mask_videos(Path(opt.mask_dir), take, t0, t1, scale, _Masker(opt.foreground, backgrounds, samples))
    timing["total"] = time.perf_counter() - tic
    info: dict[str, Any] = {
        "start": t0,
        "method": "silhouettes",
        "cameras": list(take.cameras),
        "processing_size": {n: list(c.image_size) for n, c in zip(take.cameras, cams)},
        "height_m": round(height_of(res.phi), 4),
        "passes": passes,
        "iou_per_camera": [[None if not np.isfinite(v) else round(float(v), 4) for v in row] for row in res.iou],
        "untracked_reasons": {str(k): v for k, v in untracked.items()},
        "warnings": warnings,
        "timing_s": {k: round(v, 3) for k, v in timing.items()},
    }
    return BodyTrack(motion, res.tracked.copy(), res.confidence.copy(), info)


def _write_mask_videos(folder: Path, take: Take, t0: int, t1: int, scale: float, masker: _Masker) -> None:
    from capture.video_writer import VideoWriter

    folder.mkdir(parents=True, exist_ok=True)
    writers = {}
    try:
        for t, imgs in iter_frames(take, start=t0, stop=t1, scale=scale):
            for c in take.cameras:
                m = masker(c, imgs[c]) * 255
                if c not in writers:
                    h, w = m.shape
                    writers[c] = VideoWriter(folder / f"{c}_mask.mp4", take.fps, (w - w % 2, h - h % 2))
                h, w = m.shape
                img = np.repeat(m[: h - h % 2, : w - w % 2, None], 3, axis=2)
                writers[c].write(img)
    finally:
        for wr in writers.values():
            wr.close()


def project_model(theta: np.ndarray, phi: np.ndarray, cameras) -> list:
    """The body model's silhouette for pose ``theta`` (N_POSE,) in each camera: list of (H, W) uint8."""
    import torch

    from tracking.body.body_model_torch import TorchBody
    from tracking.body.silhouette_fit import CameraTensors, capsules_2d

    if np.asarray(theta).shape != (N_POSE,):
        raise InputError(f"project_model: theta must have shape ({N_POSE},)")
    body = TorchBody(torch.float64)
    ct = CameraTensors.from_cameras(list(cameras), torch.float64)
    with torch.no_grad():
        ends, radii, _ = body.capsules(torch.as_tensor(theta, dtype=torch.float64)[None], torch.as_tensor(phi))
        px, rpx, ok = capsules_2d(ends, radii, ct)
    return [capsule_mask(px[0, c].numpy(), rpx[0, c].numpy(), cam.image_size, ok=ok[0, c].numpy())
            for c, cam in enumerate(cameras)]
