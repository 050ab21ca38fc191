"""H.264 writing: :class:`VideoWriter` (re-exported by :mod:`capture.video`).

:class:`VideoWriter` writes H.264 (libx264, yuv420p) through a temporary file renamed into
place on :meth:`VideoWriter.close`. With ``deterministic=True`` (default) the output is byte
for byte the same for the same frames on the same FFmpeg/x264 build: one encoder thread and
x264's macroblock tree off. Measured here (x264 core 164, FFmpeg 9.0.2 in PyAV 19): with
``mbtree=1`` the same yuv420p frames at 320x240 encoded to different bytes from one run to
the next depending on what the process had allocated before (``asm=0`` also cured it,
which points at uninitialised memory read by x264's assembly); with several threads the
bitstream depends on the thread count, hence on the machine.
"""

from __future__ import annotations

import os
from fractions import Fraction
from pathlib import Path

import av
import numpy as np

from capture.errors import InputError, ShapeError, VideoError
from capture.jsonfile import atomic_path

__all__ = ["WRITABLE_EXTENSIONS", "VideoWriter"]

#: File extensions :class:`VideoWriter` writes (the container follows the extension). Reading takes any
#: container FFmpeg decodes, whatever its name (:func:`capture.video.media_kind`).
WRITABLE_EXTENSIONS = (".mp4", ".mkv", ".avi", ".mov")

_CONTAINER_FORMATS = {".mp4": "mp4", ".mkv": "matroska", ".avi": "avi", ".mov": "mov"}


def _ffmpeg_message(e: BaseException) -> str:
    msg = getattr(e, "strerror", None) or str(e)
    return str(msg).strip() or type(e).__name__


def _as_fraction(fps) -> Fraction:
    if isinstance(fps, Fraction):
        return fps
    try:
        f = float(fps)
    except (TypeError, ValueError):
        raise InputError(f"fps must be a number, not {fps!r}") from None
    if not (f > 0 and np.isfinite(f)):
        raise InputError(f"fps must be positive and finite, not {fps!r}")
    return Fraction(f).limit_denominator(1001)


class VideoWriter:
    """Write ``(H, W, 3) uint8`` BGR (or ``(H, W)`` grey) frames to an H.264 video.

    Parameters
    ----------
    path : path-like
        Output; the container follows the extension (.mp4, .mkv, .avi, .mov). Written to a
        temporary file beside it and renamed on :meth:`close`.
    fps : float or Fraction
        Frame rate (29.97 and 30000/1001 both give 30000/1001 ... 2997/100 exactly as given).
    size : (int, int)
        ``(w, h)`` in pixels; both even (yuv420p halves the chroma).
    crf : int
        x264 constant rate factor, 0 (lossless) to 51.
    codec : str
        Encoder name; ``"libx264"``.
    preset : str
        x264 preset (``"ultrafast"`` ... ``"veryslow"``).
    gop : int, optional
        Largest distance between keyframes (x264 ``keyint``).
    threads : int
        Encoder threads; 0 = as many as FFmpeg chooses. Ignored when ``deterministic``.
    deterministic : bool
        Same bytes for the same frames: one thread and x264's ``mbtree`` off (see the
        module notes).
    audio_rate : int, optional
        Sample rate (Hz) of an audio track added with :meth:`write_audio`.
    audio_codec : str
        ``"aac"`` (default) or ``"pcm_s16le"`` (not in .mp4).
    faststart : bool
        For .mp4/.mov: put the index at the front of the file.

    Raises
    ------
    InputError
        Odd or non-positive size, bad fps or crf.
    VideoError
        The encoder is not available.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        fps,
        size: tuple[int, int],
        *,
        crf: int = 18,
        codec: str = "libx264",
        preset: str = "medium",
        gop: int | None = None,
        threads: int = 1,
        deterministic: bool = True,
        audio_rate: int | None = None,
        audio_codec: str = "aac",
        faststart: bool = False,
    ):
        self.path = Path(path)
        ext = self.path.suffix.lower()
        if ext not in _CONTAINER_FORMATS:
            raise InputError(f"{self.path}: video extension must be one of {', '.join(WRITABLE_EXTENSIONS)}")
        try:
            w, h = (int(size[0]), int(size[1]))
        except (TypeError, ValueError, IndexError):
            raise InputError(f"size must be (width, height), not {size!r}") from None
        if w <= 0 or h <= 0 or w % 2 or h % 2:
            raise InputError(
                f"{self.path}: frame size {w}x{h} must be positive and even in both dimensions for H.264 "
                "yuv420p; crop or pad by one pixel"
            )
        if not (0 <= int(crf) <= 51):
            raise InputError(f"crf must be in 0..51, not {crf}")
        self.size = (w, h)
        self.fps = _as_fraction(fps)
        self.n_frames = 0
        self._atomic = atomic_path(self.path)
        tmp = self._atomic.__enter__()
        try:
            opts = {"movflags": "+faststart"} if faststart and ext in (".mp4", ".mov") else {}
            self._container = av.open(str(tmp), mode="w", format=_CONTAINER_FORMATS[ext], options=opts)
            try:
                stream = self._container.add_stream(codec, rate=self.fps)
            except (av.FFmpegError, ValueError) as e:
                raise VideoError(f"encoder {codec!r} is not available in this FFmpeg build: {_ffmpeg_message(e)}") from None
            stream.width, stream.height = w, h
            stream.pix_fmt = "yuv420p"
            if gop is not None:
                stream.codec_context.gop_size = int(gop)
            options = {}
            if codec.startswith("libx264"):
                options = {"crf": str(int(crf)), "preset": str(preset)}
                if deterministic:
                    options["x264-params"] = "mbtree=0"
            stream.codec_context.thread_count = 1 if deterministic else int(threads)
            stream.options = options
            self._stream = stream
            self._audio = None
            self._audio_buf = np.zeros(0, np.float32)
            self._audio_pts = 0
            if audio_rate is not None:
                a = self._container.add_stream(audio_codec, rate=int(audio_rate))
                a.layout = "mono"
                self._audio = a
        except BaseException:
            self._abort()
            raise

    def write(self, frame: np.ndarray) -> None:
        """Append one frame.

        Parameters
        ----------
        frame : (H, W, 3) uint8 BGR or (H, W) uint8 grey
            ``(W, H)`` must equal ``size``.
        """
        frame = np.asarray(frame)
        w, h = self.size
        if frame.dtype != np.uint8 or frame.shape not in ((h, w, 3), (h, w)):
            raise ShapeError(
                f"{self.path}: frame {self.n_frames} is {frame.shape} {frame.dtype}; expected ({h}, {w}, 3) or "
                f"({h}, {w}) uint8"
            )
        vf = av.VideoFrame.from_ndarray(np.ascontiguousarray(frame), format="bgr24" if frame.ndim == 3 else "gray")
        vf.pts = self.n_frames
        vf.time_base = 1 / self.fps
        try:
            for packet in self._stream.encode(vf):
                self._container.mux(packet)
        except av.FFmpegError as e:
            raise VideoError(f"{self.path}: encoding frame {self.n_frames} failed: {_ffmpeg_message(e)}") from None
        self.n_frames += 1
        if self._audio is not None and len(self._audio_buf):
            self._pump_audio(self.n_frames / self.fps)

    def write_audio(self, samples: np.ndarray) -> None:
        """Append mono audio samples.

        Parameters
        ----------
        samples : (N,) float, in [-1, 1]
            At ``audio_rate`` Hz; sample 0 plays at the time of video frame 0. Samples are
            encoded as the video catches up with them (and the rest on :meth:`close`).
        """
        if self._audio is None:
            raise InputError(f"{self.path}: this writer has no audio track; pass audio_rate= when creating it")
        s = np.asarray(samples, dtype=np.float32)
        if s.ndim != 1:
            raise ShapeError(f"audio samples must be (N,), not {s.shape}")
        self._audio_buf = np.concatenate([self._audio_buf, np.clip(s, -1.0, 1.0)])
        self._pump_audio(self.n_frames / self.fps)

    def _pump_audio(self, until_s, final: bool = False) -> None:
        """Encode whole audio frames that end before ``until_s`` seconds (all when ``final``)."""
        a = self._audio
        if a is None:
            return
        cc = a.codec_context
        chunk = cc.frame_size or 1024
        rate = cc.sample_rate
        s16 = cc.format.name.startswith("s16")
        buf = self._audio_buf
        k = 0
        while len(buf) - k >= chunk or (final and k < len(buf)):
            if not final and (self._audio_pts + chunk) / rate > until_s:
                break
            block = buf[k : k + chunk]
            if s16:
                af = av.AudioFrame.from_ndarray(np.round(block * 32767).astype(np.int16)[None, :], format="s16", layout="mono")
            else:
                af = av.AudioFrame.from_ndarray(np.ascontiguousarray(block[None, :]), format="fltp", layout="mono")
            af.sample_rate = rate
            af.pts = self._audio_pts
            af.time_base = Fraction(1, rate)
            self._audio_pts += len(block)
            k += len(block)
            for packet in a.encode(af):
                self._container.mux(packet)
        self._audio_buf = buf[k:]
        if final:
            for packet in a.encode(None):
                self._container.mux(packet)

    def close(self) -> Path:
        """Flush the encoder, close the file and rename it into place.

        Returns
        -------
        Path
            The video written.

        Raises
        ------
        InputError
            No frame was written (nothing is left on disk).
        """
        if self._container is None:
            return self.path
        if self.n_frames == 0:
            self._abort()
            raise InputError(f"{self.path}: no frames were written; nothing saved")
        try:
            for packet in self._stream.encode(None):
                self._container.mux(packet)
            self._pump_audio(None, final=True)
            self._container.close()
            self._container = None
        except BaseException as e:
            self._abort()
            if isinstance(e, av.FFmpegError):
                raise VideoError(f"{self.path}: finishing the video failed: {_ffmpeg_message(e)}") from None
            raise
        self._atomic.__exit__(None, None, None)
        return self.path

    def _abort(self) -> None:
        if getattr(self, "_container", None) is not None:
            try:
                self._container.close()
            except Exception:  # noqa: BLE001 - the file is discarded anyway
                pass
            self._container = None
        self._atomic.__exit__(RuntimeError, None, None)

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        elif self._container is not None:
            self._abort()
