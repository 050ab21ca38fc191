"""Synchronised frames of a take: iteration over all cameras by take frame, and random access.

Take frame ``t`` of camera ``c`` is video frame ``t + take.frame_offsets[c]``. Iteration
covers the take frames every selected camera has: ``t`` from ``max_c(-offset_c)`` to
``min_c(n_frames_c - offset_c)`` (exclusive). Each camera is decoded in its own thread
(PyAV releases the GIL while decoding and converting) a few frames ahead of the consumer;
a camera that fails raises :class:`CameraError` naming it.
"""

from __future__ import annotations

import os
import queue
import threading
from collections.abc import Iterable, Iterator, Mapping

import numpy as np

from capture.errors import CameraError, InputError, VideoError
from capture.take import Take, probe_take
from capture.video import VideoReader

__all__ = ["frame_range", "iter_frames", "read_frame", "TakeReader"]


def _select(take: Take, cameras: Iterable[str] | None) -> tuple[str, ...]:
    if cameras is None:
        return take.cameras
    cams = tuple(cameras)
    if isinstance(cameras, str):
        cams = (cameras,)
    unknown = [c for c in cams if c not in take.cameras]
    if unknown:
        raise CameraError(
            f"camera {', '.join(repr(c) for c in unknown)} not in the take (cameras: {', '.join(take.cameras)})"
        )
    if not cams:
        raise InputError("select at least one camera")
    return cams


def _range_from_lengths(take: Take, lengths: Mapping[str, int]) -> tuple[int, int]:
    lo = max(-take.frame_offsets[c] for c in lengths)
    hi = min(n - take.frame_offsets[c] for c, n in lengths.items())
    return lo, max(lo, hi)


def frame_range(take: Take, cameras: Iterable[str] | None = None) -> tuple[int, int]:
    """The take frames ``[t_start, t_stop)`` that every (selected) camera has.

    Raises
    ------
    CameraError
        A video is missing or unreadable (named).
    """
    cams = _select(take, cameras)
    infos = probe_take(take, cams)
    return _range_from_lengths(take, {c: infos[c].n_frames for c in cams})


def _open_reader(
    take: Take, camera: str, backend: str, grey: bool, scale: float, thread_count: int = 0
) -> VideoReader:
    path = take.video(camera)
    try:
        return VideoReader(path, backend=backend, grey=grey, scale=scale, thread_count=thread_count)
    except VideoError as e:
        raise CameraError(f"camera '{camera}': {e}") from None


_END = object()


class _Producer(threading.Thread):
    """Decodes one camera's frames into a bounded queue."""

    def __init__(self, camera: str, frames: Iterator[np.ndarray], depth: int, stop: threading.Event):
        super().__init__(name=f"decode-{camera}", daemon=True)
        self.camera = camera
        self.frames = frames
        self.q: queue.Queue = queue.Queue(maxsize=depth)
        self.stop = stop

    def _put(self, item) -> bool:
        while not self.stop.is_set():
            try:
                self.q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def run(self) -> None:
        try:
            for img in self.frames:
                if not self._put(img):
                    return
            self._put(_END)
        except BaseException as e:  # noqa: BLE001 - handed to the consumer thread
            self._put(e)
        finally:
            self.frames.close()


def iter_frames(
    take: Take,
    *,
    cameras: Iterable[str] | None = None,
    start: int | None = None,
    stop: int | None = None,
    step: int = 1,
    scale: float = 1.0,
    grey: bool = False,
    backend: str = "auto",
    progress: bool = False,
    prefetch: int = 4,
    threads: bool = True,
    decoder_threads: int | None = None,
) -> Iterator[tuple[int, dict[str, np.ndarray]]]:
    """Iterate a take by take frame, all (selected) cameras together.

    Parameters
    ----------
    take : Take
    cameras : iterable of str, optional
        Default: every camera, in take order.
    start, stop : int, optional
        Take frames ``[start, stop)``, clipped to :func:`frame_range` (``start`` keeps
        its phase: the first frame is ``start + k * step``). Default: the whole range.
    step : int
        Every ``step``-th take frame (the others are decoded but not converted).
    scale : float
        Downscale factor in (0, 1].
    grey : bool
        ``(H, W) uint8`` grey instead of ``(H, W, 3) uint8`` BGR.
    backend : {"auto", "pyav", "opencv"}
    progress : bool
        Show a rich progress bar.
    prefetch : int
        Frames each camera's decoding thread may run ahead.
    threads : bool
        Decode cameras concurrently (default); False decodes them in turn in the
        calling thread.
    decoder_threads : int, optional
        FFmpeg threads per camera's decoder; 0 lets FFmpeg choose (about one per core,
        for each camera). Default: the cores shared out between the cameras when they
        are decoded concurrently (``max(1, cores // cameras)``), else 0. Measured on 2
        cores with 4 cameras: 1 thread each is ~15 % faster than FFmpeg's choice, which
        oversubscribes the cores.

    Yields
    ------
    t : int
        Take frame index.
    images : dict[str, ndarray]
        Per camera, ``(H, W, 3) uint8`` BGR or ``(H, W) uint8`` grey (sizes may differ
        between cameras).

    Raises
    ------
    CameraError
        A camera's video is missing, unreadable, or ends early; the message names it.
    """
    cams = _select(take, cameras)
    step = int(step)
    if step < 1:
        raise InputError(f"step must be >= 1, not {step}")
    readers: dict[str, VideoReader] = {}
    try:
        if decoder_threads is None:
            concurrent = threads and len(cams) > 1
            decoder_threads = max(1, (os.cpu_count() or 1) // len(cams)) if concurrent else 0
        for c in cams:
            readers[c] = _open_reader(take, c, backend, grey, scale, int(decoder_threads))
        lo, hi = _range_from_lengths(take, {c: r.info.n_frames for c, r in readers.items()})
        t0 = lo if start is None else int(start)
        if t0 < lo:
            t0 += -(-(lo - t0) // step) * step
        t1 = hi if stop is None else min(int(stop), hi)
        ts = range(t0, t1, step)
        if len(ts) == 0:
            return
        off = take.frame_offsets
        gens = {
            c: r.frames(ts.start + off[c], ts.start + off[c] + (len(ts) - 1) * step + 1, step)
            for c, r in readers.items()
        }
        bar = _Bar(len(ts), f"{len(cams)} cameras") if progress else None
        try:
            if threads and len(cams) > 1:
                yield from _threaded(ts, gens, prefetch, bar)
            else:
                yield from _inline(ts, gens, bar)
        finally:
            if bar is not None:
                bar.stop()
    finally:
        for r in readers.values():
            r.close()


def _camera_error(camera: str, e: BaseException) -> CameraError:
    if isinstance(e, CameraError):
        return e
    return CameraError(f"camera '{camera}': {e}")


def _inline(ts: range, gens: dict[str, Iterator[np.ndarray]], bar):
    for t in ts:
        images = {}
        for c, g in gens.items():
            try:
                images[c] = next(g)
            except StopIteration:
                raise CameraError(f"camera '{c}': video ended before take frame {t}") from None
            except (VideoError, OSError) as e:
                raise _camera_error(c, e) from None
        if bar is not None:
            bar.advance()
        yield t, images


def _threaded(ts: range, gens: dict[str, Iterator[np.ndarray]], prefetch: int, bar):
    stop = threading.Event()
    workers = [_Producer(c, g, max(1, int(prefetch)), stop) for c, g in gens.items()]
    for w in workers:
        w.start()
    try:
        for t in ts:
            images = {}
            for w in workers:
                item = w.q.get()
                if item is _END:
                    raise CameraError(f"camera '{w.camera}': video ended before take frame {t}")
                if isinstance(item, BaseException):
                    if isinstance(item, (VideoError, OSError)):
                        raise _camera_error(w.camera, item) from None
                    raise item
                images[w.camera] = item
            if bar is not None:
                bar.advance()
            yield t, images
    finally:
        stop.set()
        for w in workers:
            while w.is_alive():
                try:  # unblock a producer waiting on a full queue
                    w.q.get_nowait()
                except queue.Empty:
                    pass
                w.join(timeout=0.05)


class _Bar:
    """A rich progress bar (rich imported only when one is asked for)."""

    def __init__(self, total: int, label: str):
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

        self.p = Progress("[progress.description]{task.description}", BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(), transient=True)
        self.task = self.p.add_task(label, total=total)
        self.p.start()

    def advance(self) -> None:
        self.p.advance(self.task)

    def stop(self) -> None:
        self.p.stop()


class TakeReader:
    """Random access to a take's frames, keeping one open reader per camera.

    Parameters
    ----------
    take : Take
    scale, grey, backend
        As for :func:`iter_frames`.

    Examples
    --------
    >>> with TakeReader(take, grey=True) as tr:          # doctest: +SKIP
    ...     img = tr.read("left", 42); both = tr.read_all(42)
    """

    def __init__(self, take: Take, *, scale: float = 1.0, grey: bool = False, backend: str = "auto"):
        self.take = take
        self.scale, self.grey, self.backend = scale, grey, backend
        self._readers: dict[str, VideoReader] = {}

    def _reader(self, camera: str) -> VideoReader:
        r = self._readers.get(camera)
        if r is None:
            _select(self.take, [camera])
            r = self._readers[camera] = _open_reader(self.take, camera, self.backend, self.grey, self.scale)
        return r

    def read(self, camera: str, t: int) -> np.ndarray:
        """Take frame ``t`` of ``camera``.

        Returns
        -------
        image : (H, W, 3) uint8 BGR or (H, W) uint8 grey

        Raises
        ------
        CameraError
            The camera has no frame ``t`` (before its video's frame 0 or past its end),
            or its video cannot be read.
        """
        r = self._reader(camera)
        v = int(t) + self.take.frame_offsets[camera]
        n = r.info.n_frames
        if not (0 <= v < n):
            raise CameraError(
                f"camera '{camera}' has no take frame {t}: that is video frame {v} and the video has "
                f"frames 0..{n - 1} (offset {self.take.frame_offsets[camera]})"
            )
        try:
            return r.read(v)
        except VideoError as e:
            raise _camera_error(camera, e) from None

    def read_all(self, t: int, cameras: Iterable[str] | None = None) -> dict[str, np.ndarray]:
        """Take frame ``t`` of every (selected) camera, ``{camera: image}``."""
        return {c: self.read(c, t) for c in _select(self.take, cameras)}

    def close(self) -> None:
        for r in self._readers.values():
            r.close()
        self._readers.clear()

    def __enter__(self) -> TakeReader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_frame(
    take: Take, camera: str, t: int, *, scale: float = 1.0, grey: bool = False, backend: str = "auto"
) -> np.ndarray:
    """Take frame ``t`` of ``camera`` (opens the video each call; use :class:`TakeReader`
    for many frames).

    Returns
    -------
    image : (H, W, 3) uint8 BGR or (H, W) uint8 grey
    """
    with TakeReader(take, scale=scale, grey=grey, backend=backend) as tr:
        return tr.read(camera, t)
