"""The keypoint path of the body tracker: 2D keypoints of any detector -> the default skeleton's motion.

:func:`track_keypoints` reads each camera's keypoints (:mod:`tracking.body.keypoints_io`), lines
them up on the take's frames (take frame t of camera c is video frame t + its offset), moves them
into the rig's pixel frame where a video is a crop of what was calibrated (``pixel_offsets``),
triangulates them (:mod:`tracking.body.triangulate`) and fits the skeleton to the 3D points
(:mod:`tracking.body.fit_keypoints`).

One person: where a camera's frame holds several, the one nearest (in pixels, over the keypoints
both have) to the reprojection of the previous frame's triangulated person is taken, and before
any 3D exists the one with the highest summed confidence.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Mapping

import numpy as np

from calibration.rig import Rig
from capture.errors import CameraError, InputError
from tracking.body.fit_keypoints import FitOptions, fit_keypoints
from tracking.body.keypoint_layouts import KeypointLayout, skeleton_scale
from tracking.body.keypoints_io import CameraKeypoints, read_keypoints_dir
from tracking.body.motion import Motion
from tracking.body.triangulate import triangulate

__all__ = ["track_keypoints", "keypoint_observations"]


def _pick_person(cands: np.ndarray, predicted: np.ndarray | None) -> np.ndarray:
    """(P, K, 3) candidates -> (K, 3) the chosen person."""
    if len(cands) == 1:
        return cands[0]
    if predicted is not None and np.isfinite(predicted).any():
        d = np.linalg.norm(cands[..., :2] - predicted[None], axis=-1)  # (P, K)
        with np.errstate(invalid="ignore"):
            score = np.nanmedian(np.where(np.isfinite(d), d, np.nan), axis=1)
        if np.isfinite(score).any():
            return cands[int(np.nanargmin(score))]
    return cands[int(np.argmax(cands[..., 2].sum(axis=1)))]


def keypoint_observations(rig: Rig, keypoints: Mapping[str, CameraKeypoints], frames: np.ndarray,
                          offsets: Mapping[str, int], pixel_offsets: Mapping[str, tuple[float, float]] | None = None,
                          predicted=None) -> tuple[np.ndarray, np.ndarray, dict]:
    """Each rig camera's keypoints on the take's frames.

    Parameters
    ----------
    rig : Rig
    keypoints : dict camera -> CameraKeypoints (a subset of the rig's cameras)
    frames : (F,) int, take frames
    offsets : dict camera -> int, video frame = take frame + offset
    pixel_offsets : dict camera -> (dx, dy) pixels, optional
        Added to that camera's keypoints: where its video is a window of the calibrated image
        starting at (dx, dy).
    predicted : (C, F, K, 2) float64, optional
        Where each camera should see the person (to choose among several).

    Returns
    -------
    pixels : (C, F, K, 2) float64, pixels of the rig's images (NaN where missing)
    confidence : (C, F, K) float64
    counts : dict camera -> {"files": frames with a file, "missing": frames without one,
        "crowded": frames with several people}
    """
    K = next(iter(keypoints.values())).layout.n_keypoints
    C, F = len(rig), len(frames)
    pix = np.full((C, F, K, 2), np.nan)
    conf = np.zeros((C, F, K))
    counts = {}
    for c, cam in enumerate(rig):
        ck = keypoints.get(cam.name)
        if ck is None:
            continue
        off = int(offsets.get(cam.name, 0))
        dx, dy = (pixel_offsets or {}).get(cam.name, (0.0, 0.0))
        n_files = n_crowded = 0
        for i, t in enumerate(frames):
            cands = ck.people.get(int(t) + off)
            if cands is None:
                continue
            n_files += 1
            if len(cands) == 0:
                continue
            n_crowded += len(cands) > 1
            pred = None if predicted is None else predicted[c, i]
            person = _pick_person(cands, pred)
            pix[c, i] = person[:, :2] + (dx, dy)
            conf[c, i] = person[:, 2]
        counts[cam.name] = {"files": n_files, "missing": F - n_files, "crowded": n_crowded}
    return pix, conf, counts


def track_keypoints(take, rig: Rig, keypoints_dir: str | os.PathLike, *, start: int = 0, end: int | None = None,
                    progress: Callable[[int, int], None] | None = None, fps: float | None = None,
                    pixel_offsets: Mapping[str, tuple[float, float]] | None = None, threshold_px: float | None = None,
                    layout: KeypointLayout | None = None, options: FitOptions | None = None
                    ) -> tuple[Motion, np.ndarray, np.ndarray, dict]:
    """Track the body from 2D keypoints of several calibrated cameras.

    Parameters
    ----------
    take : capture.take.Take or None
        Gives the cameras, frame rate and frame offsets; None: every rig camera, offsets 0,
        ``fps`` required.
    rig : Rig
        Calibrated cameras (every camera of the take among them).
    keypoints_dir : path-like
        ``<camera>/`` folders of OpenPose JSON or ``<camera>.json`` COCO-17 files
        (:mod:`tracking.body.keypoints_io`).
    start, end : int
        Take frames ``start <= t < end`` (default: to the last frame any camera has keypoints for).
    progress : callable, optional
        ``progress(done, total)`` frames fitted.
    fps : float, optional
        Frame rate when ``take`` is None.
    pixel_offsets : dict camera -> (dx, dy), optional
        Where a camera's video is a crop of its calibrated image (see :func:`keypoint_observations`).
    threshold_px : float, optional
        Triangulation inlier threshold (default :func:`tracking.body.triangulate.default_threshold_px`).
    layout : KeypointLayout, optional
        What the OpenPose files hold (default: detected; BODY_25 and BODY_25B have the same count).
    options : FitOptions, optional

    Returns
    -------
    motion : Motion
        On the default skeleton with estimated bone lengths, one frame per take frame in
        ``[start, end)``; NaN where untracked.
    tracked : (F,) bool
    confidence : (F,) float64 in [0, 1]
    info : dict
        ``layout``, ``frames`` (first, end), per-camera ``counts``, ``triangulation`` (points
        triangulated, median residual px, views), ``fit`` (bone scales, solver statistics,
        per-keypoint bias), ``scales``, ``height_m`` (standing height of the fitted skeleton),
        ``untracked_frames``, ``seconds``.

    Raises
    ------
    CameraError
        A take camera missing from the rig, keypoints for a camera the rig lacks, fewer than two
        cameras with keypoints.
    FileFormatError
        A malformed keypoint file (named).
    InputError
        Bad frame range or fps.
    """
    t0 = time.perf_counter()
    if take is not None:
        missing = [c for c in take.cameras if c not in rig]
        if missing:
            raise CameraError(f"the rig has no camera {', '.join(repr(c) for c in missing)} of the take (it has "
                              f"{', '.join(rig.names)}); calibrate them or name them alike")
        rig = rig.subset(take.cameras)
        fps, offsets = float(take.fps), dict(take.frame_offsets)
    else:
        if fps is None or not np.isfinite(fps) or fps <= 0:
            raise InputError("track_keypoints: give the frame rate (fps) when there is no take")
        offsets = {c: 0 for c in rig.names}
    kp = read_keypoints_dir(keypoints_dir, rig.names, layout=layout)
    if len(kp) < 2:
        raise CameraError(f"{keypoints_dir}: keypoints for only {', '.join(kp)}; triangulation needs two or more cameras "
                          f"of the rig ({', '.join(rig.names)})")
    layout = next(iter(kp.values())).layout
    last = max((max(ck.people) - offsets[c]) if ck.people else -1 for c, ck in kp.items())
    stop = last + 1 if end is None else int(end)
    if start < 0 or stop <= start:
        raise InputError(f"frames {start}..{stop}: nothing to track (the keypoints cover take frames up to {last})")
    frames = np.arange(int(start), stop)
    pix, conf, counts = keypoint_observations(rig, kp, frames, offsets, pixel_offsets)
    crowded = any(v["crowded"] for v in counts.values())
    tri = triangulate(rig, pix, conf, threshold_px=threshold_px)
    if crowded:  # several people somewhere: choose again by where the first pass put the person
        pts = tri.points_world
        filled = _fill_gaps(pts)
        pred = np.stack([cam.project_world(filled) for cam in rig])
        pix, conf, counts = keypoint_observations(rig, kp, frames, offsets, pixel_offsets, predicted=pred)
        tri = triangulate(rig, pix, conf, threshold_px=threshold_px)
    mean_conf = np.where(tri.inliers, conf, 0.0).sum(axis=0) / np.maximum(tri.n_views, 1)
    t_tri = time.perf_counter() - t0
    fit = fit_keypoints(tri.points_world, tri.n_views, mean_conf, layout, fps=fps, information=tri.information,
                        options=options, progress=progress)
    ok = np.isfinite(tri.residual_px)
    info = {
        "layout": layout.name,
        "frames": [int(start), int(stop)],
        "cameras_with_keypoints": list(kp),
        "ignored_files": {c: list(k.ignored) for c, k in kp.items() if k.ignored},
        "counts": counts,
        "triangulation": {
            "points": int(ok.sum()), "of": int(ok.size),
            "median_residual_px": float(np.median(tri.residual_px[ok])) if ok.any() else None,
            "views_histogram": np.bincount(tri.n_views.ravel(), minlength=len(rig) + 1).tolist(),
            "seconds": round(t_tri, 3),
        },
        "fit": {k: v for k, v in fit.info.items()},
        "scales": fit.scales,
        "height_m": _standing_height(fit.motion.skeleton) if fit.tracked.any() else None,
        "untracked_frames": [int(t) for t in frames[~fit.tracked]],
        "seconds": round(time.perf_counter() - t0, 3),
    }
    return fit.motion, fit.tracked, fit.confidence, info


def _standing_height(skeleton) -> float:
    """Standing height of a default-structure skeleton, metres: ankle to skull base at rest, plus the
    default skeleton's ankle height (0.07 m) and skull base to vertex (0.14 m) at its size."""
    P = skeleton.rest_positions_m()
    s = skeleton_scale(skeleton)
    ankle = 0.5 * (P[skeleton.index("l_ankle"), 1] + P[skeleton.index("r_ankle"), 1])
    return round(float(P[skeleton.index("head"), 1] - ankle + (0.07 + 0.14) * s), 4)


def _fill_gaps(points):
    """(F, K, 3) with NaN -> each keypoint's nearest finite frame (NaN when never seen)."""
    out = points.copy()
    F = points.shape[0]
    for k in range(points.shape[1]):
        ok = np.flatnonzero(np.isfinite(points[:, k]).all(axis=1))
        if ok.size:
            out[:, k] = points[ok[np.abs(np.arange(F)[:, None] - ok[None]).argmin(axis=1)], k]
    return out
