"""``markerless calibrate --import FILE -o OUT``: a rig from another system, converted.

OUT ending in ``.toml`` writes the anipose / Pose2Sim TOML (Z-up world, metres, as Pose2Sim and
caliscope have it); anything else writes rig.json (Y up, metres). With ``videos`` (a folder of
``<camera>.*`` videos) each camera's video size is compared with its calibration: a mismatch is
reported, never corrected here (the tracker handles a crop it can explain, and refuses others).
"""

from __future__ import annotations

from pathlib import Path

from calibration.importers import R_YUP_FROM_ZUP, compare_video_sizes, import_rig
from calibration.rig import write_rig
from calibration.toml_rigs import write_rig_toml
from capture.errors import InputError
from capture.video import probe

_VIDEO_SUFFIXES = (".mp4", ".mov", ".avi", ".mkv", ".m4v", ".webm")


def _video_sizes(folder: Path, names) -> dict[str, tuple[int, int]]:
    if not folder.is_dir():
        raise InputError(f"--videos {folder}: not a folder")
    sizes = {}
    for name in names:
        found = sorted(p for p in folder.glob(f"{name}.*") if p.suffix.lower() in _VIDEO_SUFFIXES)
        if found:
            info = probe(found[0])
            sizes[name] = (info.width, info.height)
    return sizes


def run(import_path: str, output: str, *, up: str | None = None, units: str | None = None,
        videos: str | None = None) -> dict:
    """Import ``import_path``, write ``output`` and return the summary (see :func:`import_rig`).

    The summary adds ``"output"`` and, with ``videos``, ``"video_sizes"``
    (:func:`calibration.importers.compare_video_sizes`).
    """
    rig, report = import_rig(import_path, up=up, units=units)
    if videos is not None:
        report["video_sizes"] = compare_video_sizes(rig, _video_sizes(Path(videos), rig.names))
    out = Path(output)
    if out.suffix.lower() == ".toml":
        write_rig_toml(out, rig, R_out_world=R_YUP_FROM_ZUP.T)
        report["output_world"] = "z-up, metres (anipose / Pose2Sim TOML)"
    else:
        write_rig(out, rig)
        report["output_world"] = "y-up, metres (rig.json)"
    report["output"] = str(out)
    return report
