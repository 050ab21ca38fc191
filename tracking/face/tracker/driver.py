"""Track the face through a take: frames in, a :class:`~tracking.face.facefile.FaceTrack` out.

:func:`track_face` runs a :class:`~tracking.face.tracker.tracker.FaceTracker` over the frames
of a take (a :class:`capture.take.Take`, decoded by :func:`capture.frames.iter_frames`, or any
iterable of ``(frame index, {camera: image})``) and assembles the per-frame results into a
``FaceTrack``: head pose in the rig's world frame (one camera: that camera's calibrated place in
it, with depth from the model's metric convention), the tracked animation units, a confidence per
frame, and the shape units and metric scale the take was tracked with. Frame ``i`` of the track
is frame ``i`` of the take; frames outside ``[start, end)`` and frames where the face was not
found are untracked (NaN).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence

import numpy as np
from threadpoolctl import threadpool_limits

from calibration.rig import Rig
from capture.errors import InputError
from capture.take import Take
from tracking.body.quaternion import matrix_to_quat, quat_to_matrix
from tracking.face.candide import DEFAULT_EYE_CORNER_DISTANCE_M, CandideModel, load_candide
from tracking.face.facefile import FaceTrack
from tracking.face.tracker.geometry import HeadPose
from tracking.face.tracker.projection import camera_arrays, project_points
from tracking.face.tracker.shaped import ShapedFace, shaped_face
from tracking.face.tracker.tracker import FaceTracker, FrameResult, TrackerSettings

__all__ = ["track_face", "TrackOutput", "vertices_px"]


class TrackOutput:
    """What :func:`track_face` found, beyond the FaceTrack: per-frame reasons and the final face.

    Attributes
    ----------
    track : FaceTrack
    reasons : dict frame -> str, why each untracked frame in the range is untracked
    face : ShapedFace, the model the take was tracked with
    cameras : tuple of str
    """

    def __init__(self, track: FaceTrack, reasons: dict, face: ShapedFace, cameras: tuple[str, ...]):
        self.track, self.reasons, self.face, self.cameras = track, reasons, face, cameras


def _frames(source, rig: Rig, cameras: Sequence[str], start: int, end: int | None):
    if isinstance(source, Take):
        from capture.frames import iter_frames

        # decoded in this thread: decoder threads would contend for the interpreter lock with the fit's many
        # short OpenCV calls (measured: a fifth of the speed)
        yield from iter_frames(source, cameras=cameras, start=start, stop=end, threads=False)
        return
    for t, images in source:
        t = int(t)
        if t < start or (end is not None and t >= end):
            continue
        yield t, {k: v for k, v in images.items() if k in cameras}


def track_face(source: Take | Iterable, rig: Rig, *, cameras: Sequence[str] | None = None, start: int = 0,
               end: int | None = None, n_frames: int | None = None, fps: float | None = None,
               progress: Callable[[int, int | None], None] | None = None, model: CandideModel | None = None,
               eye_corner_distance_m: float = DEFAULT_EYE_CORNER_DISTANCE_M,
               settings: TrackerSettings = TrackerSettings(), detector: Callable | None = None,
               details: bool = False) -> FaceTrack | TrackOutput:
    """Track the head pose and animation units of the face in a take.

    Parameters
    ----------
    source : Take, or iterable of (frame index, {camera name: (H, W, 3) BGR uint8 image})
    rig : Rig
        The calibrated cameras (every camera tracked must be in it).
    cameras : sequence of str, optional
        Cameras to use (default: every camera of the rig that the take has).
    start, end : int
        Take frames ``[start, end)`` (end default: the take's last frame).
    n_frames : int, optional
        Length of the take, when ``source`` is an iterable (default: the last frame seen + 1).
    fps : float, optional
        Frame rate written to the track (default the take's, else 30).
    progress : callable (frames done, frames in all or None), optional
    model : CandideModel, optional (default the shipped Candide-3)
    eye_corner_distance_m : float, metres
        The metric convention of one camera (the face's size cannot be seen): the model's outer
        eye corners this far apart. With several cameras it is measured when the face is first found.
    settings : TrackerSettings
    detector : callable (image, min_size) -> list of Detection, optional
    details : bool
        Return a :class:`TrackOutput` (track, reasons, face) instead of the FaceTrack alone.

    Returns
    -------
    FaceTrack (or TrackOutput)
        Frame ``i`` is take frame ``i``; ``info`` holds ``cameras``, ``frame_range`` ([start, end)),
        ``frame_of_reference`` ("world" of the rig) and ``tracked_frames``.
    """
    model = load_candide() if model is None else model
    if isinstance(source, Take):
        names = tuple(cameras) if cameras else tuple(n for n in source.cameras if n in rig)
        fps = source.fps if fps is None else fps
    else:
        names = tuple(cameras) if cameras else tuple(rig.names)
    if not names:
        raise InputError("track_face: no camera to track with (the rig and the take share none)")
    missing = [n for n in names if n not in rig]
    if missing:
        raise InputError(f"track_face: the rig has no camera {', '.join(map(repr, missing))}; it has {', '.join(rig.names)}")
    if start < 0 or (end is not None and end <= start):
        raise InputError(f"track_face: bad frame range [{start}, {end})")
    face = shaped_face(model, None, eye_corner_distance_m)
    tracker = FaceTracker([rig[n] for n in names], face, settings, detector=detector)
    results: dict[int, FrameResult] = {}
    last = start - 1
    total = None if end is None else end - start
    # the per-frame algebra is many small matrix products: BLAS threads only fight over the cores
    with threadpool_limits(1, user_api="blas"):
        for t, images in _frames(source, rig, names, start, end):
            results[t] = tracker.step(images)
            last = max(last, t)
            if progress is not None:
                progress(len(results), total)
    stop = end if end is not None else last + 1
    F = max(stop, n_frames or 0, last + 1, 1)
    A = len(face.au_keys)
    q = np.full((F, 4), np.nan)
    tr = np.full((F, 3), np.nan)
    au = np.full((F, A), np.nan)
    conf = np.full(F, np.nan)
    reasons = {}
    for t, r in results.items():
        if r.tracked:
            q[t] = matrix_to_quat(r.pose.R)
            tr[t] = r.pose.t
            au[t] = r.au
            conf[t] = r.confidence
        else:
            reasons[t] = r.reason
    face = tracker.face
    info = {
        "cameras": list(names),
        "frame_range": [int(start), int(stop)],
        "frame_of_reference": "world",
        "tracked_frames": int(sum(r.tracked for r in results.values())),
        "scale_m_per_unit": float(face.scale),
    }
    track = FaceTrack(float(fps or 30.0), face.shape_units(), q, tr, au, tuple(face.au_keys), conf,
                      float(face.eye_corner_distance_m), info)
    return TrackOutput(track, reasons, face, names) if details else track


def vertices_px(track: FaceTrack, rig: Rig, cameras: Sequence[str], model: CandideModel | None = None) -> dict:
    """All 113 Candide vertices of every tracked frame projected into each camera.

    Parameters
    ----------
    track : FaceTrack
    rig : Rig
    cameras : sequence of str
    model : CandideModel, optional

    Returns
    -------
    dict frame -> {camera: (113, 2) float64 pixels}, tracked frames only
    """
    model = load_candide() if model is None else model
    face = shaped_face(model, track.shape_units, track.eye_corner_distance_m, au_keys=track.au_names)
    out = {}
    arrays = {n: camera_arrays(rig[n]) for n in cameras}
    for f in np.nonzero(track.tracked)[0]:
        pose = HeadPose(quat_to_matrix(track.rotation_xyzw[f]), track.translation_m[f])
        V = face.vertices(np.nan_to_num(track.au[f]))
        out[int(f)] = {n: project_points(a, pose, face.scale, V)[0] for n, a in arrays.items()}
    return out
