"""Face detection in video: :func:`~tracking.face.detection.detect.detect` on every frame, with hysteresis.

A face found in one frame is looked for again in the next one near where it was, at a lower
threshold (:data:`TRACK_MARGIN` below the model's): a head that turns away or into shadow for a
few frames scores below the detection threshold but still well above the face-free windows around
it. A face is only ever *started* at the full threshold, so the false positives of face-free
frames are those of :func:`~tracking.face.detection.detect.detect`; a false positive can be kept longer,
for at most ``max_tracked_frames`` frames after the last frame that detected it outright
(:func:`follow_step`). A face not seen at all in a frame (no window near it reaches the track
threshold, or the best one overlaps another detection) is not forgotten at once: it is looked for
again, near where it was last seen, for ``max_missed_frames`` more frames (a head turning away
dips under the track threshold for a frame or two on its way; a window beside it that reaches the
detection threshold for a frame does not end it).

Every frame is still scanned whole (the score maps cost the same at either threshold), so a
face entering the picture is found as in :func:`~tracking.face.detection.detect.detect`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, replace
import numpy as np

from capture.errors import InputError
from tracking.face.detection.cascade import LBPCascade
from tracking.face.detection.detect import DEFAULT_ANGLES, Detection, box_iou, candidates, non_max_suppression
from tracking.face.detection.eigenfaces import EigenfaceModel
from tracking.face.detection.modelfile import load_default
from tracking.face.detection.pixels import as_grey
from tracking.face.detection.staged import resolve_first_stage

__all__ = ["TRACK_MARGIN", "MAX_MISSED_FRAMES", "MAX_TRACKED_FRAMES", "Track", "follow_faces", "follow_step"]

#: How far below the model's detection threshold a face found in the previous frames is kept, in
#: score units. Chosen with :data:`MAX_TRACKED_FRAMES`, :data:`MAX_MISSED_FRAMES` and the
#: shipped threshold's margin (:data:`tracking.face.detection.train.THRESHOLD_MARGIN`) on the synthetic
#: "validation 2" and "validation 3" face takes of BENCHMARKS.md (2,070 camera frames; not the
#: issue's bar takes nor the tests' short takes): of margins 1.0-6.0 (6: as deep as the scan
#: went), 10-30 frames kept, 0-2 frames missed and threshold margins 0-2, the settings with the
#: best recall there while the false positives stay under 0.025 per frame, the smallest of equals
#: (2026-12-21, dee040a: recall 0.990, 0.003 false positives per frame; every frame alone at that
#: threshold 0.886 / 0.003; recall is flat from margin 4.5 on). A face is started only at the
#: threshold, then followed down to this far below it.
TRACK_MARGIN = 6.0

#: A face is kept below the detection threshold for at most this many frames after the last one
#: in which it reached it (two thirds of a second at 30 frames/s; chosen with :data:`TRACK_MARGIN`).
MAX_TRACKED_FRAMES = 20

#: A face not seen in a frame is looked for again in this many more frames (see
#: :func:`follow_step`; chosen with :data:`TRACK_MARGIN`).
MAX_MISSED_FRAMES = 1


def _near(boxes: np.ndarray, box: np.ndarray, centre_tol: float, size_tol: float) -> np.ndarray:
    """(N,) bool: boxes whose centre is within ``centre_tol`` widths of ``box``'s and whose width
    is within a factor ``size_tol`` of its width."""
    c = boxes[:, :2] + boxes[:, 2:] / 2
    d = np.hypot(*(c - (box[:2] + box[2:] / 2)).T) / box[2]
    r = boxes[:, 2] / box[2]
    return (d <= centre_tol) & (r <= size_tol) & (r >= 1.0 / size_tol)


@dataclass(frozen=True)
class Track:
    """A face of the previous frame, as :func:`follow_step` hands it on.

    Attributes
    ----------
    box : (x, y, w, h) float, pixels
    age : int
        Frames since the face last reached the detection threshold (0: in this frame).
    hits : int
        Frames in which it reached the detection threshold (a face is only kept below it once
        it has done so in ``min_hits`` frames).
    missed : int
        Frames in a row in which it was not seen at all (0: it gave a detection in this frame);
        from 1 on, ``box`` is where it was last seen.
    """

    box: tuple[float, float, float, float]
    age: int = 0
    hits: int = 1
    missed: int = 0


def follow_step(
    tracks: Sequence[Track],
    boxes: np.ndarray,
    scores: np.ndarray,
    *,
    threshold: float,
    track_threshold: float,
    max_tracked_frames: int = MAX_TRACKED_FRAMES,
    max_missed_frames: int = MAX_MISSED_FRAMES,
    min_hits: int = 2,
    centre_tol: float = 0.25,
    size_tol: float = 1.25,
    nms_iou: float = 0.3,
) -> tuple[list[Detection], list[Track]]:
    """One frame of :func:`follow_faces`, on the frame's candidate windows.

    Parameters
    ----------
    tracks : sequence of Track
        The faces of the previous frame (what the previous call returned; empty at the start).
    boxes : (N, 4) float64, (x, y, w, h) pixels
        The frame's candidate windows (:func:`~tracking.face.detection.detect.candidates`), all those
        scoring at least ``track_threshold``.
    scores : (N,) float64
    threshold, track_threshold : float, score units
    max_tracked_frames : int
        A face is kept below ``threshold`` for at most this many frames after the last one in
        which it reached it (frames in which it was not seen count too).
    max_missed_frames : int
        A face not seen in a frame is looked for again in at most this many frames in a row
        (0: a face not seen is gone).
    min_hits : int
        ... and only once it has reached ``threshold`` in this many frames (a face stays in
        view, a false positive of one frame is gone in the next: with 1, such a false positive
        is kept as long as the windows near it score above ``track_threshold``).
    centre_tol, size_tol : float
        "Near" a face: a window whose centre is within ``centre_tol`` of its widths of the
        face's box centre and whose width is within a factor ``size_tol`` of the box's.
    nms_iou : float
        See :func:`~tracking.face.detection.detect.non_max_suppression`.

    Returns
    -------
    detections : list of Detection
        Those reaching ``threshold`` after non-maximum suppression, best first (what
        :func:`~tracking.face.detection.detect.detect` gives), then for each previous face that none of
        them is near, the best window near it that reaches ``track_threshold`` and overlaps
        none of them (``tracked`` True), unless the face has been kept below the threshold
        ``max_tracked_frames`` times since it last reached it or has reached it in fewer than
        ``min_hits`` frames.
    tracks : list of Track
        The faces of this frame, one per detection (in their order), then the previous faces
        not seen in this frame that are looked for again in the next (``missed`` >= 1, their
        last box, no detection): those with fewer than ``max_missed_frames`` misses in a row
        and no detection near their box.
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    strong = np.flatnonzero(scores >= threshold)
    keep = strong[non_max_suppression(boxes[strong], scores[strong], iou=nms_iou)]
    found_boxes = boxes[keep]
    prev = [(np.asarray(t.box, dtype=np.float64), t) for t in tracks]
    out: list[tuple[Detection, Track]] = []
    for k in keep:
        hits = max((t.hits for b, t in prev if _near(boxes[k][None], b, centre_tol, size_tol)[0]), default=0) + 1
        box = tuple(float(v) for v in boxes[k])
        out.append((Detection(box, float(scores[k])), Track(box, 0, hits)))
    kept, unseen = [], []
    for b, t in prev:
        if t.age >= max_tracked_frames or t.hits < min_hits or _near(found_boxes, b, centre_tol, size_tol).any():
            continue
        m = _near(boxes, b, centre_tol, size_tol) & (scores >= track_threshold)
        if m.any():
            j = np.flatnonzero(m)[np.argmax(scores[m])]
            box = tuple(float(v) for v in boxes[j])
            kept.append((Detection(box, float(scores[j]), tracked=True), Track(box, t.age + 1, t.hits), t))
        else:
            unseen.append(t)
    if kept:  # two kept faces may have drifted onto one window
        kb = np.array([d.box for d, _, _ in kept])
        kept = [kept[i] for i in non_max_suppression(kb, np.array([d.score for d, _, _ in kept]), iou=nms_iou)]
        if len(found_boxes):  # and none may cover a detection: that face is not seen in this frame
            covers = [_overlaps(np.array(d.box), found_boxes, nms_iou) for d, _, _ in kept]
            unseen += [t for (_, _, t), c in zip(kept, covers) if c]
            kept = [k for k, c in zip(kept, covers) if not c]
    out += [(d, t) for d, t, _ in kept]
    seen = np.array([d.box for d, _ in out]).reshape(-1, 4)
    later = [replace(t, age=t.age + 1, missed=t.missed + 1) for t in unseen
             if t.missed < max_missed_frames and not _near(seen, np.asarray(t.box), centre_tol, size_tol).any()]
    return [d for d, _ in out], [t for _, t in out] + later


def _overlaps(box: np.ndarray, boxes: np.ndarray, iou: float) -> bool:
    return bool((box_iou(box[None], boxes) > iou).any())


def follow_faces(
    frames: Iterable,
    model: EigenfaceModel | None = None,
    *,
    threshold: float | None = None,
    track_threshold: float | None = None,
    max_tracked_frames: int = MAX_TRACKED_FRAMES,
    max_missed_frames: int = MAX_MISSED_FRAMES,
    min_hits: int = 2,
    centre_tol: float = 0.25,
    size_tol: float = 1.25,
    min_size: float = 40.0,
    max_size: float | None = None,
    scale_step: float = 1.15,
    nms_iou: float = 0.3,
    stride: int | None = None,
    angles: Sequence[float] = DEFAULT_ANGLES,
    first_stage: LBPCascade | str | None = "auto",
) -> Iterator[list[Detection]]:
    """The faces of each frame of one video, kept through frames where they score low.

    Parameters
    ----------
    frames : iterable of (H, W) grey, (H, W, 3) BGR or (H, W, 4) BGRA frames, in order, of one camera
    model : EigenfaceModel, optional
        Default :func:`~tracking.face.detection.modelfile.load_default`.
    threshold : float, optional
        Detection threshold; default the model's (:attr:`~tracking.face.detection.eigenfaces.EigenfaceModel.threshold`).
    track_threshold : float, optional
        Threshold for a face near one of the previous frame; default ``threshold -``
        :data:`TRACK_MARGIN`. Equal to ``threshold``: every frame on its own, as
        :func:`~tracking.face.detection.detect.detect` gives it.
    max_tracked_frames, max_missed_frames, min_hits, centre_tol, size_tol
        See :func:`follow_step`.
    min_size, max_size, scale_step, nms_iou, angles
        As :func:`~tracking.face.detection.detect.detect`.
    stride : {1, 2}, optional
        As :func:`~tracking.face.detection.detect.detect` (default 2). With 2, a frame with faces
        followed is scanned on the grid at the threshold and, near each of them, every window
        down to the track threshold (:func:`~tracking.face.detection.detect.candidates`' ``near``); with 1
        every window of the frame down to the track threshold. The windows near a face are the
        same either way.
    first_stage : LBPCascade, "auto" or None
        Scan each frame with this cascade first, as :func:`~tracking.face.detection.detect.detect` does
        (``"auto"``, the default: the shipped one for the model it was trained on, unless
        ``stride`` is given); near the faces followed every window is scored as with stride 2.

    Yields
    ------
    detections : list of Detection per frame (see :func:`follow_step`)

    Raises
    ------
    InputError
        A model without a calibrated threshold and none given; a track threshold above the
        threshold; and as :func:`~tracking.face.detection.detect.detect` for a bad frame.
    """
    model = load_default() if model is None else model
    thr = model.threshold if threshold is None else float(threshold)
    if math.isnan(thr):
        raise InputError("follow_faces: the model has no calibrated threshold; pass threshold= or calibrate the model")
    lo = thr - TRACK_MARGIN if track_threshold is None else float(track_threshold)
    if not (math.isfinite(lo) and lo <= thr):
        raise InputError(f"track_threshold: expected a finite score at most the threshold {thr:.3f}, got {lo}")
    if int(max_tracked_frames) < 0 or int(max_missed_frames) < 0 or int(min_hits) < 1:
        raise InputError(f"max_tracked_frames, max_missed_frames, min_hits: expected 0 or more, 0 or more and 1 or "
                         f"more, got {max_tracked_frames}, {max_missed_frames}, {min_hits}")
    if not (centre_tol > 0 and size_tol >= 1):
        raise InputError(f"centre_tol, size_tol: expected > 0 and >= 1, got {centre_tol}, {size_tol}")
    first_stage = resolve_first_stage(first_stage, model, scan_named=stride is not None)
    if stride is None:
        stride = 2  # as detect's default
    scan = dict(min_size=min_size, max_size=max_size, scale_step=scale_step, stride=stride, angles=angles,
                first_stage=first_stage)
    tracks: list = []
    for frame in frames:
        live = [t.box for t in tracks if t.age < max_tracked_frames and t.hits >= min_hits]
        grey = as_grey(frame, name="frame")
        if not live:
            boxes, scores = candidates(grey, model, thr, **scan)
        elif stride == 1 and first_stage is None:  # every window anyway: all those down to the track threshold
            boxes, scores = candidates(grey, model, lo, **scan)
        else:  # the grid at the threshold, and every window near the faces followed down to the track threshold
            boxes, scores = candidates(grey, model, thr, near=(np.array(live), lo, centre_tol, size_tol), **scan)
        dets, tracks = follow_step(tracks, boxes, scores, threshold=thr, track_threshold=lo,
                                   max_tracked_frames=int(max_tracked_frames), max_missed_frames=int(max_missed_frames),
                                   min_hits=int(min_hits), centre_tol=centre_tol,
                                   size_tol=size_tol, nms_iou=nms_iou)
        yield dets
