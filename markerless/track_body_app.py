"""``markerless track body`` for the CLI: open the take and rig, track, write body.json (and overlays).

The tracking itself is :func:`tracking.body.track.track_body`; this module owns the files and the
progress display.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["run"]


def _bar(enabled: bool):
    """A rich progress bar and a ``progress(done, total)`` callback for it (None, None when disabled)."""
    if not enabled:
        return None, None
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    bar = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                   transient=True)
    bar.start()
    task = bar.add_task("tracking the body", total=None)

    def cb(done: int, total: int, label: str | None = None) -> None:
        bar.update(task, completed=done, total=total, **({"description": label} if label else {}))

    return bar, cb


def parse_clean_plates(items) -> dict:
    """``["cam0=plate0.mp4", ...]`` -> ``{"cam0": "plate0.mp4"}``; InputError on a malformed item."""
    from capture.errors import InputError

    out = {}
    for it in items or ():
        name, sep, path = str(it).partition("=")
        if not sep or not name or not path:
            raise InputError(f"--clean-plate {it!r}: expected CAMERA=PATH, e.g. cam0=empty_room_cam0.mp4")
        if not Path(path).exists():
            raise InputError(f"--clean-plate {it!r}: {path} does not exist")
        out[name] = path
    return out


def run(take_dir, rig_path, output, *, keypoints=None, start: int = 0, end: int | None = None, overlay=None,
        masks=None, foreground: str = "mode", clean_plates=None, progress: bool = False) -> dict:
    """Track the body of ``take_dir`` with the rig at ``rig_path`` and write ``output`` (body.json).

    Parameters
    ----------
    take_dir, rig_path, output : paths
    keypoints : path of a folder of 2D keypoints per camera (the keypoint path), optional
    start, end : take frames ``[start, end)``
    overlay : folder for per-camera overlay videos, optional
    masks : folder for per-camera mask videos, optional
    foreground : "mode" or "mog2"
    clean_plates : dict camera -> video or image of the empty scene, optional
    progress : show a progress bar

    Returns
    -------
    dict, a summary (frames, tracked, confidence, height, files written, warnings)

    Raises
    ------
    capture.errors.MarkerlessError
        Bad input (exit code 2); nothing is written then.
    """
    from calibration.rig import read_rig
    from capture.errors import InputError
    from capture.take import Take
    from tracking.body.bodyfile import write_body_json
    from tracking.body.track import BodyTrackOptions, cameras_for_take, track_body

    take = Take.open(take_dir)
    rig = read_rig(rig_path)
    out = Path(output)
    if out.exists() and out.is_dir():
        raise InputError(f"-o {out}: is a folder; give the body.json file to write")
    if clean_plates:
        unknown = [c for c in clean_plates if c not in take.cameras]
        if unknown:
            raise InputError(f"--clean-plate for camera {unknown[0]!r}, which is not in the take ({', '.join(take.cameras)})")
    opts = BodyTrackOptions(foreground=foreground, clean_plate=clean_plates or None, mask_dir=masks)
    bar, cb = _bar(progress)
    try:
        res = track_body(take, rig, keypoints=keypoints, start=start, end=end, progress=cb, options=opts)
        first = int(res.info.get("start", start))
        extra = {"tracker": res.info, "confidence": [round(float(c), 4) for c in res.confidence],
                 "source": {"take": str(Path(take_dir)), "rig": str(Path(rig_path))}}
        write_body_json(out, res.motion, tracked=res.tracked, extra=extra, first_frame=first)
        files = [str(out)]
        if overlay is not None:
            from tracking.body.overlay import write_overlays

            cams, _, _ = cameras_for_take(take, rig)
            if cb is not None:
                cb(0, res.motion.n_frames, "writing overlays")
            files += [str(p) for p in write_overlays(overlay, take, cams, res.motion, res.tracked, first, progress=cb)]
        if masks is not None:
            files += sorted(str(p) for p in Path(masks).glob("*_mask.mp4"))
    finally:
        if bar is not None:
            bar.stop()
    n = int(res.motion.n_frames)
    k = int(res.tracked.sum())
    return {
        "output": str(out),
        "frames": n,
        "first_frame": first,
        "tracked": k,
        "tracked_fraction": round(k / n, 4) if n else 0.0,
        "mean_confidence": round(float(res.confidence[res.tracked].mean()), 4) if k else 0.0,
        "height_m": res.info.get("height_m"),
        "method": res.info.get("method"),
        "files": files,
        "warnings": list(res.info.get("warnings", [])),
    }
