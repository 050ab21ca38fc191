"""Video files: probing, frame-accurate reading (PyAV, OpenCV fallback) and H.264 writing.

Frame ``i`` of a video is the ``i``-th frame in presentation order that the decoder
returns when the file is decoded from the start. :meth:`VideoReader.read` gives the same
pixels for ``i`` as sequential decoding: it seeks to the keyframe before ``i`` (found from
the packet timestamps, read once without decoding) and decodes forward.

Decoding uses PyAV with ``thread_type="AUTO"`` (frame and slice threads); PyAV releases
the GIL while decoding and converting, so one reader per camera in its own thread decodes
cameras concurrently (:mod:`capture.frames` does that). Each frame is converted once, by
swscale, straight to the output format (``bgr24`` or ``gray``) and size.

:class:`VideoWriter` (H.264 writing) lives in :mod:`capture.video_writer` and is
re-exported here.
"""

from __future__ import annotations

import os
import threading
from bisect import bisect_right
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import av
import cv2
import numpy as np

from capture.errors import FileFormatError, InputError, VideoError
from capture.video_writer import WRITABLE_EXTENSIONS, VideoWriter, _ffmpeg_message

__all__ = [
    "WRITABLE_EXTENSIONS",
    "media_kind",
    "is_video",
    "VideoInfo",
    "probe",
    "frame_times",
    "VideoReader",
    "VideoWriter",
    "output_size",
]

_BACKENDS = ("auto", "pyav", "opencv")


@dataclass(frozen=True)
class VideoInfo:
    """What a video file holds, from its headers.

    Attributes
    ----------
    width, height : int
        Frame size in pixels.
    fps : float
        Nominal frame rate (the stream's average rate), frames per second.
    n_frames : int
        Number of video frames (from the container; counted from packets when the
        container does not say).
    has_audio : bool
        Whether the file has an audio stream.
    codec : str
        Video codec name, e.g. ``"h264"``.
    path : str
        The file.
    backend : str
        ``"pyav"`` or ``"opencv"``: which library read the headers.
    start_s : float
        Presentation time of the first video frame, seconds.
    duration_s : float or None
        Duration of the video stream, seconds, when known.
    audio_rate : int or None
        Audio sample rate in Hz, when there is audio.
    """

    width: int
    height: int
    fps: float
    n_frames: int
    has_audio: bool
    codec: str
    path: str = ""
    backend: str = "pyav"
    start_s: float = 0.0
    duration_s: float | None = None
    audio_rate: int | None = None


def _open_container(path: Path):
    if not path.exists():
        raise VideoError(f"video {path} not found; check the file name (takes expect videos/<camera>.<ext>, any video FFmpeg decodes)")
    if path.is_dir():
        raise VideoError(f"{path} is a folder, not a video file")
    try:
        container = av.open(str(path), mode="r")
    except (av.FFmpegError, OSError, ValueError) as e:
        raise VideoError(
            f"cannot open video {path}: {_ffmpeg_message(e)} (file truncated, damaged or not a video?)"
        ) from None
    if not container.streams.video:
        container.close()
        raise VideoError(f"{path} has no video stream")
    return container


def _still_image_format(name: str) -> bool:
    """Whether an FFmpeg demuxer name (comma-separated aliases) is one that reads still images:
    ``image2`` (a numbered sequence or one file) or one of the single-image ``*_pipe`` demuxers
    (``png_pipe``, ``jpeg_pipe``, ``tiff_pipe``, ...)."""
    return any(n == "image2" or n.endswith("_pipe") for n in name.split(","))


def media_kind(path: str | os.PathLike) -> str:
    """What a file holds, found by probing its content with FFmpeg (PyAV), not from its name.

    A container FFmpeg opens with a video stream is a video (``.mp4``, ``.wmv``, ``.webm``, a
    camera's ``.dat``, ...), unless FFmpeg reads it with a still-image demuxer; anything else is an
    image when OpenCV decodes it.

    Parameters
    ----------
    path : path-like

    Returns
    -------
    kind : {"video", "image"}

    Raises
    ------
    FileFormatError
        The file is missing, a folder, or neither a video FFmpeg decodes nor an image OpenCV reads
        (the message names it).
    """
    path = Path(path)
    if not path.exists():
        raise FileFormatError(path, "no such file")
    if path.is_dir():
        raise FileFormatError(path, "a folder, not an image or video file")
    try:
        with av.open(str(path), mode="r") as container:
            if not container.streams.video:
                reason = "FFmpeg finds no video stream in it"
            elif _still_image_format(container.format.name):
                reason = "FFmpeg reads it as a still image"
            else:
                return "video"
    except (av.FFmpegError, OSError, ValueError) as e:
        reason = f"FFmpeg cannot open it: {_ffmpeg_message(e)}"
    # an image OpenCV decodes (at an eighth of its size: enough to know it is one)
    if cv2.imread(str(path), cv2.IMREAD_REDUCED_GRAYSCALE_8) is not None:
        return "image"
    raise FileFormatError(path, f"neither a video FFmpeg decodes nor an image OpenCV reads ({reason}); "
                                "give a video or an image file")


def is_video(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a video file (:func:`media_kind`); False for anything else, including
    images, missing files and files that are neither."""
    try:
        return media_kind(path) == "video"
    except FileFormatError:
        return False


def _info_from_container(path: Path, container) -> VideoInfo:
    s = container.streams.video[0]
    cc = s.codec_context
    rate = s.average_rate or s.guessed_rate or s.base_rate
    if not rate:
        container.close()
        raise VideoError(f"{path}: the video stream states no frame rate; re-mux it with a constant frame rate")
    fps = float(rate)
    tb = s.time_base
    start_s = float(s.start_time * tb) if (s.start_time is not None and tb) else 0.0
    duration_s = float(s.duration * tb) if (s.duration is not None and tb) else None
    n = int(s.frames or 0)
    if n <= 0:
        n = _count_packets(container, s)
    audio = container.streams.audio
    return VideoInfo(
        width=int(cc.width),
        height=int(cc.height),
        fps=fps,
        n_frames=n,
        has_audio=bool(audio),
        codec=str(cc.name),
        path=str(path),
        backend="pyav",
        start_s=start_s,
        duration_s=duration_s,
        audio_rate=int(audio[0].rate) if audio else None,
    )


def _count_packets(container, stream) -> int:
    n = 0
    try:
        for p in container.demux(stream):
            if p.size and not p.is_discard:
                n += 1
    except av.FFmpegError:
        pass
    return n


def _probe_opencv(path: Path) -> VideoInfo:
    cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    try:
        if not cap.isOpened():
            raise VideoError(f"OpenCV cannot open video {path} (file truncated, damaged or not a video?)")
        fourcc = int(cap.get(cv2.CAP_PROP_FOURCC))
        codec = "".join(chr((fourcc >> (8 * k)) & 0xFF) for k in range(4)).strip("\x00 ") or "unknown"
        fps = float(cap.get(cv2.CAP_PROP_FPS))
        if not fps > 0:
            raise VideoError(f"{path}: OpenCV finds no frame rate in this video")
        return VideoInfo(
            width=int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)),
            height=int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)),
            fps=fps,
            n_frames=int(cap.get(cv2.CAP_PROP_FRAME_COUNT)),
            has_audio=False,
            codec=codec.lower(),
            path=str(path),
            backend="opencv",
        )
    finally:
        cap.release()


def probe(path: str | os.PathLike, *, backend: str = "auto") -> VideoInfo:
    """Read a video's headers (no decoding).

    Parameters
    ----------
    path : path-like
    backend : {"auto", "pyav", "opencv"}
        ``"auto"`` tries PyAV, then OpenCV.

    Raises
    ------
    VideoError
        Missing, truncated or unreadable file; the message names it.
    """
    path = Path(path)
    if backend not in _BACKENDS:
        raise InputError(f"backend must be one of {', '.join(_BACKENDS)}, not {backend!r}")
    if backend == "opencv":
        if not path.is_file():
            raise VideoError(f"video {path} not found")
        return _probe_opencv(path)
    try:
        container = _open_container(path)
    except VideoError:
        if backend == "pyav" or not path.is_file():
            raise
        try:
            return _probe_opencv(path)
        except VideoError:
            pass
        raise
    with container:
        return _info_from_container(path, container)


def frame_times(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray, int, float]:
    """Presentation times of every video packet, read by demuxing (no decoding).

    Returns
    -------
    times_s : (N,) float64, seconds
        Sorted presentation times of the frames (packets without a time are left out).
    keyframe : (N,) bool
        Whether the frame at ``times_s[k]`` is a keyframe.
    n_missing_pts : int
        Number of packets that had no presentation time.
    time_base_s : float
        The stream's time base (one timestamp tick), seconds.

    Raises
    ------
    VideoError
        The file cannot be opened.  A demuxing error part-way (truncated file) ends the
        list there without raising; compare ``N`` with :attr:`VideoInfo.n_frames`.
    """
    path = Path(path)
    with _open_container(path) as container:
        s = container.streams.video[0]
        pts, kf, n_missing = _demux_index(container, s)
        tb = float(s.time_base)
    order = np.argsort(pts, kind="stable")
    return np.asarray(pts, dtype=np.float64)[order] * tb, np.asarray(kf, dtype=bool)[order], n_missing, tb


def _demux_index(container, stream) -> tuple[list[int], list[bool], int]:
    pts: list[int] = []
    kf: list[bool] = []
    n_missing = 0
    try:
        for p in container.demux(stream):
            if not p.size or p.is_discard:
                continue
            t = p.pts if p.pts is not None else p.dts
            if t is None:
                n_missing += 1
                continue
            pts.append(int(t))
            kf.append(bool(p.is_keyframe))
    except av.FFmpegError:
        pass
    return pts, kf, n_missing


def output_size(width: int, height: int, scale: float) -> tuple[int, int]:
    """Frame size ``(w, h)`` after downscaling by ``scale`` (rounded, at least 1 pixel)."""
    if scale == 1.0:
        return int(width), int(height)
    return max(1, int(round(width * scale))), max(1, int(round(height * scale)))


class _PyAVSource:
    """Frame-accurate PyAV decoding of one file (not thread-safe: one thread per reader)."""

    def __init__(
        self, path: Path, info: VideoInfo, fmt: str, size: tuple[int, int] | None, thread_type: str, thread_count: int
    ):
        self.path = path
        self.info = info
        self.thread_count = int(thread_count)
        self.fmt = fmt
        self.size = size  # None = native
        self.thread_type = thread_type
        self.container = None
        self.stream = None
        self._open()
        self._index: tuple[list[int], list[int]] | None = None  # sorted pts, keyframe indices
        self._pts_to_index: dict[int, int] | None = None
        self._gen: Iterator[tuple[int, object]] | None = None
        self._next = 0  # index the current generator yields next
        self._fresh = True
        self.n_decoded = 0  # frames decoded so far (all seeks and passes)

    def _open(self) -> None:
        if self.container is not None:
            self.container.close()
        self.container = _open_container(self.path)
        self.stream = self.container.streams.video[0]
        self.stream.thread_type = self.thread_type
        if self.thread_count > 0:
            self.stream.codec_context.thread_count = self.thread_count
        self._fresh = True

    def close(self) -> None:
        if self._gen is not None:
            self._gen.close()
            self._gen = None
        if self.container is not None:
            self.container.close()
            self.container = None

    def convert(self, frame) -> np.ndarray:
        if self.size is None:
            return frame.to_ndarray(format=self.fmt)
        return frame.to_ndarray(format=self.fmt, width=self.size[0], height=self.size[1], interpolation="AREA")

    # -- decoding -----------------------------------------------------------------
    def _decode(self):
        try:
            for packet in self.container.demux(self.stream):
                if packet.is_discard:
                    continue
                for frame in packet.decode():
                    self.n_decoded += 1
                    yield frame
        except av.FFmpegError as e:
            raise VideoError(f"{self.path}: decoding failed: {_ffmpeg_message(e)} (file truncated or damaged?)") from None

    def _counting(self, start: int):
        """Decode from the start of the file, yielding (index, frame) from ``start`` on."""
        i = 0
        for frame in self._decode():
            if i >= start:
                yield i, frame
            i += 1

    def _by_pts(self, gen):
        p2i = self._pts_to_index
        for frame in gen:
            t = frame.pts
            if t is None or t not in p2i:
                raise _LostTrack()
            yield p2i[t], frame

    def _build_index(self) -> None:
        if self._index is not None:
            return
        with _open_container(self.path) as c:
            pts, kf, n_missing = _demux_index(c, c.streams.video[0])
        order = sorted(range(len(pts)), key=lambda k: pts[k])
        spts = [pts[k] for k in order]
        keys = [i for i, k in enumerate(order) if kf[k]]
        if n_missing or len(set(spts)) != len(spts) or not keys:
            self._index = ([], [])
            self._pts_to_index = None  # no usable timestamps: decode from the start
        else:
            self._index = (spts, keys)
            self._pts_to_index = {t: i for i, t in enumerate(spts)}

    def _position(self, i: int) -> None:
        """Make the current generator's next yield frame ``i``."""
        if self._gen is not None and self._next == i:
            return
        if self._gen is not None and self._index is None and self._next < i <= self._next + _SKIP_WINDOW:
            self._skip_to(i)  # a short way forward: decoding on is cheaper than reading the index
            return
        if i == 0 or (self._gen is None and self._fresh and i < _SKIP_WINDOW):
            self._restart_counting(i)
            return
        self._build_index()
        if self._pts_to_index is None:
            self._restart_counting(i)
            return
        spts, keys = self._index
        if i >= len(spts):
            raise IndexError(i)
        k = bisect_right(keys, i) - 1
        key = keys[max(k, 0)]
        # Carry on decoding when no keyframe lies between the current position and i.
        if self._gen is not None and key <= self._next <= i:
            self._skip_to(i)
            return
        for attempt in range(3):
            key = keys[max(k - attempt, 0)]
            try:
                self._gen = None
                self.container.seek(spts[key], stream=self.stream, backward=True, any_frame=False)
                self._fresh = False
                gen = self._by_pts(self._decode())
                first_i, first_f = next(gen)
            except (av.FFmpegError, StopIteration, _LostTrack):
                continue
            if first_i > i:  # landed after the target: seek further back
                continue
            self._gen = _chain_first((first_i, first_f), gen)
            self._next = first_i
            self._skip_to(i)
            return
        self._restart_counting(i)

    def _restart_counting(self, i: int) -> None:
        if not self._fresh:
            self._open()
        self._fresh = False
        self._gen = self._counting(0)
        self._next = 0
        self._skip_to(i)

    def _skip_to(self, i: int) -> None:
        gen = self._gen
        while self._next < i:
            try:
                j, frame = next(gen)
            except StopIteration:
                self._gen = None
                raise IndexError(i) from None
            except _LostTrack:
                self._restart_counting(i)
                return
            self._next = j + 1
            if self._next > i:  # overshot (timestamps skipped i): fall back to counting
                self._restart_counting(i)
                return

    def next_frame(self):
        """The next (index, av frame) of the current generator, or None at the end."""
        try:
            j, frame = next(self._gen)
        except StopIteration:
            self._gen = None
            return None
        except _LostTrack:
            i = self._next
            self._restart_counting(i)
            return self.next_frame()
        self._next = j + 1
        return j, frame


#: Before the packet index is read, a jump forward of up to this many frames decodes on.
_SKIP_WINDOW = 16


class _LostTrack(Exception):
    """Decoded timestamps do not match the packet index; decode from the start instead."""


def _chain_first(first, gen):
    yield first
    yield from gen


class _OpenCVSource:
    """OpenCV (FFmpeg) decoding; random access by reading forward (exact, slower)."""

    def __init__(self, path: Path, grey: bool, size: tuple[int, int] | None):
        self.path = path
        self.grey = grey
        self.size = size
        if not path.is_file():
            raise VideoError(f"video {path} not found; check the file name")
        self.info = _probe_opencv(path)
        self.cap = None
        self._next = 0
        self.n_decoded = 0
        self._reopen()

    def _reopen(self) -> None:
        if self.cap is not None:
            self.cap.release()
        self.cap = cv2.VideoCapture(str(self.path), cv2.CAP_FFMPEG)
        if not self.cap.isOpened():
            raise VideoError(f"OpenCV cannot open video {self.path}")
        self._next = 0

    def close(self) -> None:
        if self.cap is not None:
            self.cap.release()
            self.cap = None

    def _position(self, i: int) -> None:
        if i < self._next:
            self._reopen()
        while self._next < i:
            if not self.cap.grab():
                raise IndexError(i)
            self._next += 1
            self.n_decoded += 1

    def convert(self, img: np.ndarray) -> np.ndarray:
        if self.size is not None:
            img = cv2.resize(img, self.size, interpolation=cv2.INTER_AREA)
        if self.grey:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        return img

    def next_frame(self):
        ok, img = self.cap.read()
        if not ok:
            return None
        self.n_decoded += 1
        j = self._next
        self._next += 1
        return j, img


class VideoReader:
    """Frames of one video as ``(H, W, 3) uint8`` BGR arrays, or ``(H, W) uint8`` grey.

    Parameters
    ----------
    path : path-like
    backend : {"auto", "pyav", "opencv"}
        ``"auto"`` uses PyAV and falls back to OpenCV when PyAV cannot open the file.
    grey : bool
        Return single-channel frames. PyAV gives swscale's ``gray`` (luma, full range);
        OpenCV gives ``cv2.cvtColor(BGR2GRAY)``: the two differ by a few grey levels.
    scale : float
        Downscale factor in (0, 1]; the output size is :func:`output_size`. Area
        interpolation.
    thread_type : str
        PyAV decoder threading: ``"AUTO"`` (frame and slice threads), ``"FRAME"``,
        ``"SLICE"`` or ``"NONE"``.
    thread_count : int
        Decoder threads; 0 lets FFmpeg choose (about one per core).

    Notes
    -----
    Iterating yields every frame from 0; :meth:`frames` gives a range; :meth:`read`
    random access. A reader is used from one thread at a time. A video that ends before
    the frame count its header states raises :class:`VideoError` (truncated file).

    Examples
    --------
    >>> with VideoReader("cam0.mp4", grey=True, scale=0.5) as r:  # doctest: +SKIP
    ...     first = r.read(0); tenth = r.read(10)
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        backend: str = "auto",
        grey: bool = False,
        scale: float = 1.0,
        thread_type: str = "AUTO",
        thread_count: int = 0,
    ):
        self.path = Path(path)
        if backend not in _BACKENDS:
            raise InputError(f"backend must be one of {', '.join(_BACKENDS)}, not {backend!r}")
        scale = float(scale)
        if not (0.0 < scale <= 1.0):
            raise InputError(f"scale must be in (0, 1], not {scale}; it downscales frames")
        self.grey = bool(grey)
        self.scale = scale
        self._lock = threading.Lock()
        if backend == "opencv":
            src = "opencv"
        else:
            try:
                info = probe(self.path, backend="pyav")
                src = "pyav"
            except VideoError as e:
                if backend == "pyav" or not self.path.is_file():
                    raise
                try:
                    _probe_opencv(self.path)
                except VideoError:
                    raise e from None
                src = "opencv"
        if src == "pyav":
            size = None if scale == 1.0 else output_size(info.width, info.height, scale)
            self._src = _PyAVSource(self.path, info, "gray" if self.grey else "bgr24", size, thread_type, thread_count)
        else:
            info = _probe_opencv(self.path)
            size = None if scale == 1.0 else output_size(info.width, info.height, scale)
            self._src = _OpenCVSource(self.path, self.grey, size)
        self.backend = src

    # -- properties -------------------------------------------------------------
    @property
    def info(self) -> VideoInfo:
        """The file's :class:`VideoInfo` (native size, before ``scale``)."""
        return self._src.info

    @property
    def size(self) -> tuple[int, int]:
        """Output frame size ``(w, h)`` in pixels, after ``scale``."""
        return output_size(self.info.width, self.info.height, self.scale)

    @property
    def frames_decoded(self) -> int:
        """How many frames the decoder has produced so far (a measure of seeking cost)."""
        return self._src.n_decoded

    def __len__(self) -> int:
        return self.info.n_frames

    # -- reading ----------------------------------------------------------------
    def frames(self, start: int = 0, stop: int | None = None, step: int = 1) -> Iterator[np.ndarray]:
        """Frames ``start, start+step, ...`` below ``stop`` (default: the frame count).

        Frames in between are decoded (they have to be) but not converted.

        Yields
        ------
        image : (H, W, 3) uint8 BGR, or (H, W) uint8 grey
        """
        n = self.info.n_frames
        stop = n if stop is None else min(int(stop), n)
        start, step = int(start), int(step)
        if start < 0:
            raise InputError(f"{self.path}: frame {start} does not exist (frames start at 0)")
        if step < 1:
            raise InputError(f"step must be >= 1, not {step}")
        if start >= stop:
            return
        want = start
        while want < stop:
            # The lock is held per frame, not across the yield: read() or another frames()
            # may run in between (the next _position() call puts the decoder back).
            with self._lock:
                img = self._read_locked(want)
            yield img
            want += step

    def _read_locked(self, i: int) -> np.ndarray:
        src = self._src
        try:
            src._position(i)
        except IndexError:
            raise self._short(i) from None
        got = src.next_frame()
        if got is None:
            raise self._short(i)
        if got[0] != i:
            raise VideoError(f"{self.path}: the decoder skipped frame {i} (damaged file?)")
        return src.convert(got[1])

    def _short(self, i: int) -> VideoError:
        return VideoError(
            f"{self.path}: video ended before frame {i}; its header states {self.info.n_frames} frames "
            "(file truncated or damaged?)"
        )

    def __iter__(self) -> Iterator[np.ndarray]:
        return self.frames()

    def read(self, i: int) -> np.ndarray:
        """Frame ``i`` (0-based, presentation order); the same pixels as sequential decoding.

        Returns
        -------
        image : (H, W, 3) uint8 BGR, or (H, W) uint8 grey

        Raises
        ------
        InputError
            ``i`` outside ``[0, n_frames)``.
        VideoError
            The file ends before frame ``i`` or cannot be decoded there.
        """
        i = int(i)
        n = self.info.n_frames
        if not (0 <= i < n):
            raise InputError(f"{self.path}: frame {i} does not exist; the video has frames 0..{n - 1}")
        with self._lock:
            return self._read_locked(i)

    def close(self) -> None:
        """Release the file."""
        self._src.close()

    def __enter__(self) -> VideoReader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
