"""``markerless track face`` for the CLI: read the take (or one video, or one still image), track the
face (:func:`tracking.face.tracker.driver.track_face`), write ``face.json`` and an overlay.

Inputs:

- a take folder (``take.json`` or ``videos/``) with ``--rig rig.json``: every camera the rig and
  the take share (or ``--cameras``), head pose in the rig's world frame;
- one video file or one still image: without ``--rig`` a pinhole camera is guessed (focal length
  = image width, principal point at the centre, no distortion) and the world is that camera's
  frame (+Z forward, +Y down); depth is then only as good as that guess and the model's metric
  convention (the outer eye corners ``eye_corner_distance_m`` apart), and the summary says so.
  With ``--rig`` the rig's camera of that name (or its only camera) is used.

Nothing is written unless the whole run succeeds: the overlay video and ``face.json`` are written
to temporary files and renamed at the end, the overlay first. A take in which no face is ever found
is not an error: every frame is written ``"tracked": false`` and the summary says so.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path

__all__ = ["run", "guessed_camera"]


def guessed_camera(name: str, width: int, height: int):
    """A pinhole camera for footage without calibration: focal length = image width, centred.

    Returns
    -------
    calibration.camera.Camera at the world origin (world frame = camera frame)
    """
    import numpy as np

    from calibration.camera import Camera

    return Camera(name, (int(width), int(height)), "pinhole", [float(width), float(width), (width - 1) / 2.0, (height - 1) / 2.0],
                  np.zeros(6), {"guessed": True})


def _read_rig(path):
    from calibration.rig import read_rig

    return read_rig(path)


def _resolve(take_path: Path, rig_path, cameras: Sequence[str] | None):
    """(source, rig, camera names, guessed, kind) for a take folder, a video or an image."""
    from calibration.rig import Rig
    from capture.errors import FileFormatError, InputError
    from capture.take import Take
    from capture.video import media_kind, probe

    if not take_path.exists():
        raise FileFormatError(take_path, "not found; give a take folder, a video file or an image")
    import cv2

    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)  # a broken file is reported once, below
    if take_path.is_dir():
        if rig_path is None:
            raise InputError(f"{take_path}: a take folder needs --rig rig.json (its cameras' calibration)")
        take = Take.open(take_path)
        rig = _read_rig(rig_path)
        names = list(cameras) if cameras else [c for c in take.cameras if c in rig]
        for n in names:
            if n not in take.cameras:
                raise InputError(f"camera {n!r} is not in the take {take_path} (it has {', '.join(take.cameras)})")
            if n not in rig:
                raise InputError(f"camera {n!r} of the take is not in the rig {rig_path} (it has {', '.join(rig.names)})")
        if not names:
            raise InputError(f"the take {take_path} and the rig {rig_path} share no camera "
                             f"(take: {', '.join(take.cameras)}; rig: {', '.join(rig.names)})")
        return take, rig, names, False, "take"
    kind = media_kind(take_path)
    if kind == "video":
        info = probe(take_path)
        size = (info.width, info.height)
    else:
        img = cv2.imread(str(take_path), cv2.IMREAD_COLOR)
        if img is None:
            raise FileFormatError(take_path, "cannot be read as an image")
        size = (img.shape[1], img.shape[0])
    if rig_path is not None:
        rig = _read_rig(rig_path)
        want = cameras[0] if cameras else (take_path.stem if take_path.stem in rig else (rig.names[0] if len(rig) == 1 else None))
        if want is None or want not in rig:
            raise InputError(f"the rig {rig_path} has no camera {want or take_path.stem!r} for {take_path} "
                             f"(it has {', '.join(rig.names)}); name it with --cameras")
        cam = rig[want]
        if tuple(cam.image_size) != tuple(size):
            raise InputError(f"camera {want!r} of {rig_path} is {cam.image_size[0]}x{cam.image_size[1]} but {take_path} is "
                             f"{size[0]}x{size[1]}")
        rig, guessed, name = Rig((cam,)), False, want
    else:
        if cameras and len(cameras) != 1:
            raise InputError(f"{take_path} is one camera's footage; --cameras names {len(cameras)}")
        name = cameras[0] if cameras else (take_path.stem or "camera")
        rig, guessed = Rig((guessed_camera(name, *size),)), True
    if kind == "video":
        return Take.from_videos([take_path], names=[name]), rig, [name], guessed, "video"
    return [(0, {name: img})], rig, [name], guessed, "image"


def _check_range(source, names, start: int, end: int | None, kind: str, take_path: Path) -> tuple[int, int]:
    from capture.errors import InputError

    if kind == "image":
        n = 1
    else:
        from capture.frames import frame_range

        lo, n = frame_range(source, names)
        if start < lo:
            raise InputError(f"--start {start} is before the first frame every camera has ({lo})")
    if start < 0:
        raise InputError(f"--start must be 0 or more, not {start}")
    stop = n if end is None else int(end)
    if start >= n:
        raise InputError(f"--start {start} is past the end of {take_path} ({n} frames)")
    if stop > n:
        raise InputError(f"--end {stop} is past the end of {take_path} ({n} frames)")
    if stop <= start:
        raise InputError(f"--end {stop} must be after --start {start}")
    return start, stop


def run(take: str | os.PathLike, *, rig: str | os.PathLike | None = None, output: str | os.PathLike, cameras: Sequence[str] | None = None,
        start: int = 0, end: int | None = None, vertices_px: bool = False, overlay: str | os.PathLike | None = None,
        progress: bool = False, eye_corner_distance_m: float | None = None) -> dict:
    """Track the face of a take (or a video, or an image) and write ``face.json``.

    Parameters
    ----------
    take : path of a take folder, a video file or a still image
    rig : path of rig.json (needed for a take folder; optional otherwise)
    output : path of the face.json to write
    cameras : camera names to use (default: all the take and rig share)
    start, end : take frames ``[start, end)`` (end default: the last)
    vertices_px : bool
        Add every tracked frame's 113 projected vertices per camera (``"vertices_px"``).
    overlay : path, optional
        A video (or, for a still image, an image) of the fitted mesh drawn on the frames.
    progress : bool
        Show a progress bar.
    eye_corner_distance_m : float, optional
        The one-camera metric convention (default :data:`tracking.face.candide.DEFAULT_EYE_CORNER_DISTANCE_M`).

    Returns
    -------
    dict summary: output, frames, tracked, cameras, warnings

    Raises
    ------
    capture.errors.MarkerlessError
        Bad input (exit code 2); nothing is written.
    """
    from capture.errors import InputError
    from markerless.face_output import face_vertices_px, write_face_output
    from tracking.face.candide import DEFAULT_EYE_CORNER_DISTANCE_M, load_candide
    from tracking.face.tracker.driver import track_face
    from tracking.face.tracker.tracker import TrackerSettings

    take_path = Path(take)
    out_path = Path(output)
    for opt, p in (("-o", out_path), ("--overlay", Path(overlay) if overlay else None)):
        if p is None:
            continue
        if p.is_dir():
            raise InputError(f"{opt} {p} is a folder; give the file to write")
        if not p.absolute().parent.is_dir():
            raise InputError(f"{opt} {p}: the folder {p.absolute().parent} does not exist")
    ecd = DEFAULT_EYE_CORNER_DISTANCE_M if eye_corner_distance_m is None else float(eye_corner_distance_m)
    if not (math.isfinite(ecd) and 0.03 < ecd < 0.2):
        raise InputError(f"--eye-corner-distance must be in metres between 0.03 and 0.2, not {eye_corner_distance_m}")
    source, rig_obj, names, guessed, kind = _resolve(take_path, rig, cameras)
    start, stop = _check_range(source, names, int(start), end, kind, take_path)
    settings = TrackerSettings(world_up=(0.0, -1.0, 0.0) if guessed else (0.0, 1.0, 0.0))
    warnings = []
    if guessed:
        warnings.append(f"no rig: a pinhole camera was guessed for {take_path.name} (focal length = image width); "
                        "depth and position are only as good as that guess and the assumed face size "
                        f"({ecd * 1000:.0f} mm between the outer eye corners)")
    elif len(names) == 1:
        warnings.append(f"one camera: the face's depth comes from its assumed size ({ecd * 1000:.0f} mm between the outer eye corners)")
    fps = getattr(source, "fps", None) or 30.0
    bar = _bar(progress, stop - start, f"tracking the face in {stop - start} frame{'s' if stop - start != 1 else ''}")
    try:
        out = track_face(source, rig_obj, cameras=names, start=start, end=stop, n_frames=stop, fps=fps,
                         progress=(lambda done, total: bar.update(0, completed=done)) if bar else None,
                         eye_corner_distance_m=ecd, settings=settings, details=True)
    finally:
        if bar:
            bar.stop()
    track = out.track
    model = load_candide()
    verts = face_vertices_px(track, rig_obj, names) if (vertices_px or overlay) else None
    n_tracked = int(track.tracked[start:stop].sum())
    if n_tracked == 0:
        warnings.append(f"no face was found in any of the {stop - start} frames: every frame is written untracked")
    written = []
    try:
        if overlay:
            _write_overlay(Path(overlay), source, kind, names, start, stop, verts, track, model, fps)
            written.append(Path(overlay))
        write_face_output(out_path, track, vertices_px=vertices_px, vertices=verts, warnings=warnings,
                          info={"source": str(take_path), "camera_guessed": bool(guessed)})
    except BaseException:
        for p in written:  # the overlay alone would be a partial result
            p.unlink(missing_ok=True)
        raise
    return {"output": str(out_path), "frames": stop - start, "tracked": n_tracked, "cameras": list(names),
            "frame_range": [start, stop], "camera_guessed": guessed, "warnings": list(dict.fromkeys([*track.info.get("warnings", []), *warnings])),
            "overlay": str(overlay) if overlay else None}


def _bar(enabled: bool, total: int, label: str):
    if not enabled:
        return None
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    prog = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(), transient=True)
    prog.start()
    prog.add_task(label, total=total)
    return prog


def _write_overlay(path: Path, source, kind: str, names, start: int, stop: int, verts: dict, track, model, fps: float) -> None:
    import cv2

    from capture.jsonfile import atomic_path
    from capture.video_writer import VideoWriter
    from tracking.face.tracker.overlay import draw_face, mosaic

    def frames():
        if kind == "image":
            yield from source
            return
        from capture.frames import iter_frames

        yield from iter_frames(source, cameras=names, start=start, stop=stop, threads=False)

    def composed(t, images):
        tiles = []
        for n in names:
            img = images[n]
            px = verts.get(t, {}).get(n) if verts else None
            conf = float(track.confidence[t]) if t < track.n_frames else float("nan")
            tiles.append(draw_face(img, px, model.faces, confidence=conf, label=f"{n} {t}") if px is not None
                         else draw_face(img, [], model.faces, label=f"{n} {t}: no face"))
        return mosaic(tiles)

    if kind == "image" and path.suffix.lower() in (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"):
        t, images = next(iter(frames()))
        with atomic_path(path) as tmp:
            if not cv2.imwrite(str(tmp.with_suffix(path.suffix)), composed(t, images)):
                from capture.errors import FileFormatError

                raise FileFormatError(path, "could not be written")
            os.replace(tmp.with_suffix(path.suffix), tmp)
        return
    it = iter(frames())
    t, images = next(it)
    first = composed(t, images)
    with VideoWriter(path, fps, (first.shape[1], first.shape[0]), crf=23, preset="veryfast") as writer:
        writer.write(first)
        for t, images in it:
            writer.write(composed(t, images))
