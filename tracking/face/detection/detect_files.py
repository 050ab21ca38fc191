"""Face detection on files: images and the frames of videos, one result per image or frame.

What ``markerless detect faces`` runs: :func:`iter_detect_files` reads each path (an image OpenCV
decodes, or a video read frame by frame with a progress bar) and runs
:func:`tracking.face.detection.detect.detect` on each image and
:func:`tracking.face.detection.follow.follow_faces` on each video (its frames in order, faces kept through
weak frames; or every frame on its own); :func:`detect_files` collects the results.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from pathlib import Path

import cv2
import numpy as np

from capture.errors import FileFormatError
from tracking.face.detection.detect import detect
from tracking.face.detection.eigenfaces import EigenfaceModel
from tracking.face.detection.follow import follow_faces
from tracking.face.detection.modelfile import load_default

__all__ = ["detect_files", "iter_detect_files"]


def _read_image(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise FileFormatError(path, "cannot read this image (missing, empty or not an image OpenCV can decode)")
    if img.size == 0:
        raise FileFormatError(path, "the image is empty")
    return img


def iter_detect_files(
    paths: Iterable[str | os.PathLike],
    model: EigenfaceModel | None = None,
    *,
    frame_step: int = 1,
    max_frames: int | None = None,
    progress: bool = False,
    track: bool = True,
    **detect_kwargs,
) -> Iterator[dict]:
    """Detect faces in image files and the frames of video files, one result at a time.

    Parameters
    ----------
    paths : iterable of paths; a video is any container FFmpeg decodes, recognised by probing the
        file whatever its name (:func:`capture.video.media_kind`), a still image is read as one.
    model : EigenfaceModel, optional
    frame_step : int
        Use every ``frame_step``-th frame of videos.
    max_frames : int, optional
        Stop each video after this many frames used.
    progress : bool
        A progress bar on stderr per video.
    track : bool
        Videos: keep a face found in one frame (of those used) through the next frames where it
        scores below the threshold (:func:`~tracking.face.detection.follow.follow_faces`); False: every
        frame on its own.
    **detect_kwargs
        Passed to :func:`detect` (``threshold``, ``min_size``, ``max_size``, ``scale_step``,
        ``stride``, ``angles``; with ``track``, what :func:`~tracking.face.detection.follow.follow_faces`
        takes).

    Yields
    ------
    result : dict
        ``{"source": str(path), "frame": i, "video": bool, "detections": [{"box": [x, y, w, h],
        "score": s}, ...]}`` per image (frame 0) or video frame, detections best first (with
        ``track``, those kept from the frame before after them, marked ``"tracked": true``).

    Raises
    ------
    FileFormatError
        A missing file, or one that is neither a video FFmpeg decodes nor an image OpenCV reads
        (naming it); results already yielded stand.
    """
    from capture.video import VideoReader, media_kind

    model = load_default() if model is None else model
    step = max(int(frame_step), 1)
    for p in paths:
        path = Path(p)
        if media_kind(path) == "image":
            dets = detect(_read_image(path), model, **detect_kwargs)
            yield {"source": str(path), "frame": 0, "video": False, "detections": [d.to_dict() for d in dets]}
            continue
        with VideoReader(path) as reader:
            bar = _progress_bar(progress, reader, path, step, max_frames)
            index: list[int] = []

            def frames():
                for i, frame in enumerate(reader):
                    if i % step:
                        continue
                    if max_frames is not None and len(index) >= max_frames:
                        return
                    index.append(i)
                    yield frame

            per_frame = (follow_faces(frames(), model, **detect_kwargs) if track
                         else (detect(f, model, **detect_kwargs) for f in frames()))
            try:
                for dets in per_frame:
                    yield {"source": str(path), "frame": index[-1], "video": True, "detections": [d.to_dict() for d in dets]}
                    if bar is not None:
                        bar.advance(bar.task_ids[0])
            finally:
                if bar is not None:
                    bar.stop()


def _progress_bar(enabled: bool, reader, path: Path, step: int, max_frames: int | None):
    if not enabled:
        return None
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    n = reader.info.n_frames
    total = None if not n else -(-int(n) // step)
    if total is not None and max_frames is not None:
        total = min(total, int(max_frames))
    bar = Progress(TextColumn(f"faces in {path.name}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                   transient=True)
    bar.start()
    bar.add_task("detect", total=total)
    return bar


def detect_files(
    paths: Iterable[str | os.PathLike],
    model: EigenfaceModel | None = None,
    *,
    frame_step: int = 1,
    max_frames: int | None = None,
    track: bool = True,
    **detect_kwargs,
) -> list[dict]:
    """Detect faces in image files and every frame of video files (see :func:`iter_detect_files`,
    whose ``track`` and ``detect_kwargs`` this takes).

    Returns
    -------
    results : list of dict
        ``{"source": str(path), "frame": i, "detections": [{"box": [x, y, w, h], "score": s}, ...]}``
        per image (frame 0) or video frame, detections best first: the JSON of
        ``markerless detect faces --json``.
    """
    out = []
    for r in iter_detect_files(paths, model, frame_step=frame_step, max_frames=max_frames, track=track, **detect_kwargs):
        r.pop("video")
        out.append(r)
    return out
