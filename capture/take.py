"""Takes: N cameras' videos of one performance, their frame rate and frame offsets.

On disk a take is a folder::

    TAKE/take.json            {"format": "markerless.take", "version": 1, "fps": 30.0,
                               "cameras": ["left", "right"], "frame_offsets": {"left": 0, "right": 7},
                               "board": "chessboard:9x6:0.025"}      (board: when calib/ exists)
    TAKE/videos/<camera>.<ext>     any video FFmpeg decodes (.mp4, .mkv, .wmv, ...), found by its content
    TAKE/calib/<camera>.<ext>      optional board videos

Offsets: take frame ``t`` of camera ``c`` is video frame ``t + frame_offsets[c]``; a
camera has no frames before its video frame 0. Unknown top-level fields of take.json are
kept in :attr:`Take.info` and written back. An optional ``"videos"`` field maps a camera to
a video path (relative to the take folder) where the file is not at the default place;
:func:`write_take_json` writes it only then.

:func:`check_take` lists what is wrong per camera (missing or unreadable file, truncated
file, unequal lengths, variable frame rate, fps different from take.json) without raising.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from capture.errors import CameraError, FileFormatError, InputError, VideoError
from capture.jsonfile import read_json, require, write_json
from capture.video import VideoInfo, frame_times, is_video, media_kind, probe

__all__ = [
    "TAKE_FORMAT",
    "Take",
    "write_take_json",
    "probe_take",
    "CameraProblem",
    "check_take",
    "find_video",
]

TAKE_FORMAT = "markerless.take"
_RESERVED = ("format", "version", "fps", "cameras", "frame_offsets", "board", "videos")


def _frozen_map(d: Mapping | None) -> Mapping:
    return MappingProxyType(dict(d or {}))


def find_video(folder: Path, camera: str) -> Path | None:
    """The video ``folder/<camera>.<ext>`` (any extension: a video is recognised by probing its
    content, :func:`capture.video.media_kind`), or None.

    A still image of that name (a thumbnail) is not the camera's video. When no file of that name
    is a video, the one file that is neither a video nor an image is returned all the same (a
    damaged video: reading it then says what is wrong with it, instead of the camera looking
    absent).

    Raises
    ------
    CameraError
        More than one video matches (e.g. ``left.mp4`` and ``left.mkv``), or no video and several
        unreadable files.
    """
    if not folder.is_dir():
        return None
    kinds = {}
    for p in sorted(folder.iterdir()):
        if p.stem == camera and p.is_file():
            try:
                kinds[p] = media_kind(p)
            except FileFormatError:
                kinds[p] = "unreadable"
    for kind in ("video", "unreadable"):
        hits = [p for p, k in kinds.items() if k == kind]
        if len(hits) > 1:
            raise CameraError(
                f"camera '{camera}': several {'videos' if kind == 'video' else 'files'} in {folder}: "
                f"{', '.join(p.name for p in hits)}; keep one"
            )
        if hits:
            return hits[0]
    return None


@dataclass(frozen=True)
class Take:
    """One performance seen by several cameras.

    Attributes
    ----------
    root : Path or None
        The take folder; None for a take made from loose video files.
    fps : float
        Frame rate of the take, frames per second.
    cameras : tuple of str
        Camera names in order; camera 0 is the sync reference.
    videos : Mapping[str, Path]
        Video file per camera. A camera whose file is missing has no entry (only when
        opened with ``require_videos=False``).
    frame_offsets : Mapping[str, int]
        Per camera: take frame ``t`` is video frame ``t + frame_offsets[camera]``. Every
        camera has an entry.
    board : str or None
        Board spec for the calibration videos.
    calib_videos : Mapping[str, Path]
        Board video per camera, for the cameras that have one.
    info : Mapping[str, Any]
        Other top-level fields of take.json, written back unchanged.
    """

    root: Path | None
    fps: float
    cameras: tuple[str, ...]
    videos: Mapping[str, Path]
    frame_offsets: Mapping[str, int] = field(default_factory=dict)
    board: str | None = None
    calib_videos: Mapping[str, Path] = field(default_factory=dict)
    info: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        cams = tuple(str(c) for c in self.cameras)
        if not cams:
            raise InputError("a take needs at least one camera")
        for c in cams:
            if not c or "/" in c or "\\" in c or c in (".", ".."):
                raise InputError(f"camera name {c!r} is not usable as a file name")
        dup = sorted({c for c in cams if cams.count(c) > 1})
        if dup:
            raise InputError(f"camera names must be unique; repeated: {', '.join(dup)}")
        fps = float(self.fps)
        if not (fps > 0 and np.isfinite(fps)):
            raise InputError(f"take fps must be positive, not {self.fps!r}")
        offs = dict(self.frame_offsets or {})
        unknown = sorted(set(offs) - set(cams))
        if unknown:
            raise InputError(f"frame_offsets names cameras not in the take: {', '.join(unknown)}")
        for c, v in offs.items():
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise InputError(f"frame offset of camera '{c}' must be an integer, not {v!r}")
        offs = {c: int(offs.get(c, 0)) for c in cams}
        for name, m in (("videos", self.videos), ("calib_videos", self.calib_videos)):
            extra = sorted(set(m or {}) - set(cams))
            if extra:
                raise InputError(f"{name} names cameras not in the take: {', '.join(extra)}")
        object.__setattr__(self, "root", None if self.root is None else Path(self.root))
        object.__setattr__(self, "fps", fps)
        object.__setattr__(self, "cameras", cams)
        object.__setattr__(self, "frame_offsets", _frozen_map(offs))
        object.__setattr__(self, "videos", _frozen_map({c: Path(p) for c, p in (self.videos or {}).items()}))
        object.__setattr__(
            self, "calib_videos", _frozen_map({c: Path(p) for c, p in (self.calib_videos or {}).items()})
        )
        object.__setattr__(self, "info", _frozen_map(self.info))

    def __reduce__(self):
        # mappingproxy does not pickle; rebuild from plain dicts (Dask ships takes to workers)
        return (
            type(self),
            (self.root, self.fps, self.cameras, dict(self.videos), dict(self.frame_offsets), self.board,
             dict(self.calib_videos), dict(self.info)),
        )

    # -- construction -----------------------------------------------------------
    @classmethod
    def open(cls, folder: str | os.PathLike, *, require_videos: bool = True) -> Take:
        """Read ``folder/take.json`` and find the videos.

        When take.json is absent but ``folder/videos/`` holds videos, the take is made
        from them: cameras sorted by file name, fps probed from the first, offsets 0.

        Parameters
        ----------
        folder : path-like
        require_videos : bool
            If True (default) a camera without a video raises; if False it is left out
            of :attr:`videos` (for :func:`check_take`).

        Raises
        ------
        FileFormatError
            take.json malformed (the message names the field).
        CameraError
            A camera's video is missing (the message names every such camera).
        """
        root = Path(folder)
        if not root.is_dir():
            raise FileFormatError(root, "take folder not found")
        path = root / "take.json"
        if not path.exists():
            return cls._infer(root)
        doc = read_json(path, format=TAKE_FORMAT, versions=(1,))
        fps = require(doc, "fps", path, types=(int, float))
        if isinstance(fps, bool) or not (fps > 0 and np.isfinite(fps)):
            raise FileFormatError(path, f"must be a positive number, not {fps!r}", field="fps")
        cams = require(doc, "cameras", path, types=list)
        if not cams:
            raise FileFormatError(path, "lists no camera", field="cameras")
        for i, c in enumerate(cams):
            if not isinstance(c, str) or not c:
                raise FileFormatError(path, f"must be a non-empty string, not {c!r}", field=f"cameras[{i}]")
        if len(set(cams)) != len(cams):
            raise FileFormatError(path, "camera names repeat", field="cameras")
        offs = doc.get("frame_offsets", {})
        if not isinstance(offs, dict):
            raise FileFormatError(path, "must be an object {camera: int}", field="frame_offsets")
        for c, v in offs.items():
            if c not in cams:
                raise FileFormatError(path, f"camera '{c}' is not in 'cameras'", field=f"frame_offsets.{c}")
            if isinstance(v, bool) or not isinstance(v, int):
                raise FileFormatError(path, f"must be an integer number of frames, not {v!r}", field=f"frame_offsets.{c}")
        board = doc.get("board")
        if board is not None and not isinstance(board, str):
            raise FileFormatError(path, "must be a board spec string", field="board")
        explicit = doc.get("videos", {})
        if not isinstance(explicit, dict):
            raise FileFormatError(path, "must be an object {camera: path}", field="videos")
        videos: dict[str, Path] = {}
        missing = []
        for c, v in explicit.items():
            if c not in cams:
                raise FileFormatError(path, f"camera '{c}' is not in 'cameras'", field=f"videos.{c}")
            if not isinstance(v, str) or not v:
                raise FileFormatError(path, f"must be a path string, not {v!r}", field=f"videos.{c}")
        for c in cams:
            if c in explicit:
                p = Path(explicit[c])
                p = p if p.is_absolute() else root / p
                if p.is_file():
                    videos[c] = p
                else:
                    missing.append(f"'{c}' ({p})")
                continue
            p = find_video(root / "videos", c)
            if p is None:
                missing.append(f"'{c}' (videos/{c}.<ext>, a video FFmpeg decodes)")
            else:
                videos[c] = p
        if missing and require_videos:
            raise CameraError(
                f"{root}: no video for camera {', '.join(missing)}; add the file or remove the camera from take.json"
            )
        calib = {}
        for c in cams:
            p = find_video(root / "calib", c)
            if p is not None:
                calib[c] = p
        info = {k: v for k, v in doc.items() if k not in _RESERVED}
        return cls(root, float(fps), tuple(cams), videos, offs, board, calib, info)

    @classmethod
    def _infer(cls, root: Path) -> Take:
        vdir = root / "videos"
        files = sorted(p for p in vdir.iterdir() if p.is_file() and is_video(p)) if vdir.is_dir() else []
        if not files:
            raise FileFormatError(
                root / "take.json", "file not found, and no videos in videos/; a take folder needs take.json or videos/<camera>.mp4"
            )
        names = [p.stem for p in files]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise CameraError(f"{vdir}: several videos for camera {', '.join(dup)}; keep one per camera")
        fps = _probe_fps(files[0], names[0])
        calib = {}
        for c in names:
            p = find_video(root / "calib", c)
            if p is not None:
                calib[c] = p
        return cls(root, fps, tuple(names), dict(zip(names, files)), {}, None, calib, {})

    @classmethod
    def from_videos(
        cls,
        paths: Iterable[str | os.PathLike],
        fps: float | None = None,
        *,
        names: Iterable[str] | None = None,
        frame_offsets: Mapping[str, int] | None = None,
    ) -> Take:
        """A take from loose video files; cameras are named by file stem unless ``names``.

        Parameters
        ----------
        paths : iterable of path-like
        fps : float, optional
            Default: probed from the first video.
        names : iterable of str, optional
        frame_offsets : mapping, optional
            Default 0 for every camera.

        Raises
        ------
        FileFormatError
            A path that is missing, a still image, or neither a video nor an image (naming it).
        """
        paths = [Path(p) for p in paths]
        if not paths:
            raise InputError("Take.from_videos needs at least one video")
        for p in paths:  # any container FFmpeg decodes, whatever its name; not a still image
            if media_kind(p) != "video":
                raise FileFormatError(p, "a still image, not a video; give one video file per camera")
        names = [p.stem for p in paths] if names is None else [str(n) for n in names]
        if len(names) != len(paths):
            raise InputError(f"{len(names)} names for {len(paths)} videos")
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise InputError(f"videos give the same camera name {', '.join(dup)}; pass names= to tell them apart")
        if fps is None:
            fps = _probe_fps(paths[0], names[0])
        return cls(None, float(fps), tuple(names), dict(zip(names, paths)), dict(frame_offsets or {}))

    # -- helpers ------------------------------------------------------------------
    def video(self, camera: str) -> Path:
        """The video of ``camera``; CameraError naming it when unknown or missing."""
        if camera not in self.cameras:
            raise CameraError(f"camera '{camera}' is not in this take (cameras: {', '.join(self.cameras)})")
        p = self.videos.get(camera)
        if p is None:
            raise CameraError(f"camera '{camera}': its video file is missing")
        return p

    def with_offsets(self, frame_offsets: Mapping[str, int]) -> Take:
        """A copy with ``frame_offsets`` replacing the given cameras' offsets."""
        offs = dict(self.frame_offsets)
        offs.update({c: int(v) for c, v in frame_offsets.items()})
        return replace(self, frame_offsets=offs)

    @property
    def missing(self) -> tuple[str, ...]:
        """Cameras without a video file."""
        return tuple(c for c in self.cameras if c not in self.videos)


def _probe_fps(path: Path, camera: str) -> float:
    try:
        return probe(path).fps
    except VideoError as e:
        raise CameraError(f"camera '{camera}': {e}; cannot read the take's frame rate from it") from None


def probe_take(take: Take, cameras: Iterable[str] | None = None) -> dict[str, VideoInfo]:
    """:func:`capture.video.probe` every (selected) camera's video.

    Raises
    ------
    CameraError
        A video is missing or unreadable; the message names the camera.
    """
    out = {}
    for c in take.cameras if cameras is None else cameras:
        p = take.video(c)
        try:
            out[c] = probe(p)
        except VideoError as e:
            raise CameraError(f"camera '{c}': {e}") from None
    return out


def _take_doc(take: Take, folder: Path) -> dict:
    doc: dict[str, Any] = {
        "format": TAKE_FORMAT,
        "version": 1,
        "fps": take.fps,
        "cameras": list(take.cameras),
        "frame_offsets": {c: int(take.frame_offsets[c]) for c in take.cameras},
    }
    if take.board is not None:
        doc["board"] = take.board
    explicit = {}
    for c, p in take.videos.items():
        default = folder / "videos" / f"{c}{p.suffix}"
        if p.resolve() != default.resolve():
            try:
                explicit[c] = os.path.relpath(p.resolve(), folder.resolve())
            except ValueError:  # other drive on Windows
                explicit[c] = str(p.resolve())
    if explicit:
        doc["videos"] = explicit
    for k, v in take.info.items():
        if k not in _RESERVED:
            doc[k] = v
    return doc


def write_take_json(folder: str | os.PathLike, take: Take) -> Path:
    """Write ``folder/take.json`` for ``take`` (atomically), keeping ``take.info`` fields.

    Videos not at ``folder/videos/<camera>.<ext>`` are recorded in a ``"videos"`` field
    with paths relative to ``folder``.

    Returns
    -------
    Path
        The take.json written.
    """
    folder = Path(folder)
    return write_json(folder / "take.json", _take_doc(take, folder))


@dataclass(frozen=True)
class CameraProblem:
    """One thing wrong with one camera of a take.

    Attributes
    ----------
    camera : str
    kind : str
        ``missing``, ``unreadable``, ``truncated``, ``unequal_length``,
        ``variable_frame_rate``, ``fps_mismatch``, ``no_timestamps`` or ``unlisted``.
    severity : str
        ``"error"`` (the camera cannot be used) or ``"warning"``.
    message : str
        Names the camera and says what to do.
    """

    camera: str
    kind: str
    severity: str
    message: str

    def to_dict(self) -> dict[str, str]:
        return {"camera": self.camera, "kind": self.kind, "severity": self.severity, "message": self.message}

    def __str__(self) -> str:
        return f"{self.severity}: {self.message}"


def check_take(take: Take | str | os.PathLike, *, fps_tolerance: float = 0.01) -> list[CameraProblem]:
    """List per-camera problems of a take without raising for them.

    Parameters
    ----------
    take : Take or path-like
        A folder is opened with ``require_videos=False`` (a malformed take.json still
        raises FileFormatError: there is no per-camera answer then).
    fps_tolerance : float
        Relative difference between a video's frame rate and the take's that counts as
        a mismatch.

    Returns
    -------
    list of CameraProblem
        In camera order; empty when every camera is fine. Reads packet timestamps
        (demuxing, no decoding): truncation, dropped frames and variable frame rate show
        there.
    """
    if not isinstance(take, Take):
        take = Take.open(take, require_videos=False)
    problems: list[CameraProblem] = []
    lengths: dict[str, int] = {}
    for c in take.cameras:
        p = take.videos.get(c)
        if p is None or not Path(p).is_file():
            where = p if p is not None else (take.root / "videos" / f"{c}.mp4" if take.root else "?")
            problems.append(CameraProblem(c, "missing", "error", f"camera '{c}': video file missing ({where})"))
            continue
        try:
            info = probe(p)
        except VideoError as e:
            problems.append(CameraProblem(c, "unreadable", "error", f"camera '{c}': {e}"))
            continue
        times, _, n_missing, tick = frame_times(p)
        n = info.n_frames
        if len(times) + n_missing < n:
            problems.append(
                CameraProblem(
                    c, "truncated", "error",
                    f"camera '{c}': {p} holds {len(times) + n_missing} of the {n} frames its header states "
                    "(truncated copy?); re-copy the file",
                )
            )
            n = len(times) + n_missing
        lengths[c] = n
        if abs(info.fps - take.fps) > fps_tolerance * take.fps:
            problems.append(
                CameraProblem(
                    c, "fps_mismatch", "warning",
                    f"camera '{c}': video is {info.fps:.3f} fps, take.json says {take.fps:.3f}; fix take.json or "
                    "re-encode the video",
                )
            )
        if n_missing:
            problems.append(
                CameraProblem(c, "no_timestamps", "warning", f"camera '{c}': {n_missing} frames have no timestamp")
            )
        vfr = _vfr_message(times, tick)
        if vfr:
            problems.append(CameraProblem(c, "variable_frame_rate", "warning", f"camera '{c}': {vfr}"))
    if len(set(lengths.values())) > 1:
        longest = max(lengths.values())
        for c, n in lengths.items():
            if n != longest:
                problems.append(
                    CameraProblem(
                        c, "unequal_length", "warning",
                        f"camera '{c}': {n} frames, the longest camera has {longest}; iteration covers only "
                        "the frames all cameras have",
                    )
                )
    if take.root is not None:
        listed = set(take.cameras)
        vdir = take.root / "videos"
        if vdir.is_dir():
            for f in sorted(vdir.iterdir()):
                if f.stem not in listed and f.is_file() and is_video(f):
                    problems.append(
                        CameraProblem(
                            f.stem, "unlisted", "warning",
                            f"camera '{f.stem}': {f} is not listed in take.json 'cameras' and is ignored",
                        )
                    )
    order = {c: i for i, c in enumerate(take.cameras)}
    problems.sort(key=lambda q: order.get(q.camera, len(order)))
    return problems


def _vfr_message(times: np.ndarray, tick: float) -> str | None:
    """A description of irregular frame intervals, or None for a constant rate.

    ``times`` are sorted presentation times (s); ``tick`` the time base (s). Intervals
    may differ from the median by the rounding to the time base (1.5 ticks), to whole
    milliseconds somewhere upstream (1.05 ms: a 29.97 fps file in a 1 ms time base
    alternates 33 and 34 ms) or 1 %.
    """
    if len(times) < 3:
        return None
    dt = np.diff(times)
    med = float(np.median(dt))
    if not med > 0:
        return "frames share timestamps; the frame times are unusable"
    tol = max(0.01 * med, 1.5 * tick, 1.05e-3)
    off = np.abs(dt - med) > tol
    if not np.any(off):
        return None
    gaps = int(np.sum(dt > 1.5 * med))
    msg = (
        f"variable frame rate: frame intervals range {dt.min() * 1e3:.2f}-{dt.max() * 1e3:.2f} ms "
        f"(median {med * 1e3:.2f} ms, {int(off.sum())} of {len(dt)} irregular"
    )
    if gaps:
        msg += f", {gaps} gaps longer than 1.5 intervals: dropped frames?"
    msg += "); frame indices are not times here, re-encode at a constant rate (ffmpeg -fps_mode cfr)"
    return msg
