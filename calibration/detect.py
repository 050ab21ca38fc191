"""Board corner detection on images, image globs and videos.

Chessboards are found with ``cv2.findChessboardCornersSB`` (``CALIB_CB_ACCURACY``) and, when
it fails, with the classic ``cv2.findChessboardCorners``; either way the corners are then refined
by ``cv2.cornerSubPix`` with a window of 0.4 times the smallest corner spacing (at most 11 px).
On OpenCV's stereo samples this lowers mrcal's OPENCV8 residual (per axis) from 0.144 px (SB
alone) to 0.131 px. ChArUco boards are found with ``cv2.aruco.CharucoDetector`` and may be
partly visible; an ``inverted`` (white on black) print is inverted (``255 - g``) before
detection. ChArUco corners are then re-refined by ``cv2.cornerSubPix`` with a half-window of
0.13 times the median corner spacing (4 to 11 px): OpenCV's own refinement leaves a tail of
corners 1-3 px off on small or tilted boards (rendered 640x480 ring takes: RMS 0.44 -> 0.20 px).

Every detection is returned as an ``(N, 2)`` float64 array of pixel positions in the order of
:meth:`calibration.board.BoardSpec.object_points` (chessboard row-major order, ChArUco corner id),
NaN where a corner was not found. Pixel centres are at integer coordinates (OpenCV's convention).

Chessboard labelling is made consistent across views and cameras: OpenCV may return the grid
in any of the four orders that fit ``patternSize`` (and the two of a square grid's transpose).
:func:`canonical_chessboard` first makes the labelling right-handed as seen from the printed
face (board +x then +y turn clockwise in the image, as a board seen from the front does), then,
when the board is not 180-degree symmetric (``cols + rows`` odd), turns it so that the square
diagonally inside corner 0 is darker than the one diagonally inside the last corner (in
:meth:`BoardSpec.texture` the top-left square is black). A symmetric board (``cols + rows`` even) keeps OpenCV's order; the solver resolves its 180-degree
ambiguity between cameras (:func:`calibration.solve.solve`).

Video frames and images are numbered by *frame index*: for an image glob, the position in the
natural sort order (``img2`` before ``img10``); for a video, the video frame index minus the
camera's frame offset (the take's frame ``t`` is video frame ``t + offset``), so that the same
index means the same instant in every camera.
"""

from __future__ import annotations

import glob as globlib
import math
import os
import re
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from capture.errors import CalibrationError, FileFormatError, InputError, VideoError
from capture.video import VideoReader, is_video, media_kind, probe
from calibration.board import BoardSpec, parse_board_spec

__all__ = [
    "check_seen",
    "Detection",
    "CameraDetections",
    "detect_corners",
    "canonical_chessboard",
    "detect_images",
    "detect_video",
    "detect_source",
    "list_images",
    "natural_key",
    "is_video_path",
    "MIN_CORNERS",
]


MIN_CORNERS = 6
"""A partial (ChArUco) view with fewer corners, or with all corners on one grid line, is dropped."""


@dataclass(frozen=True, eq=False)
class Detection:
    """The board corners found in one image.

    Parameters
    ----------
    frame : int
        Frame index (image position in natural order, or video frame minus the offset).
    corners : (N, 2) float64, pixels
        In :meth:`BoardSpec.object_points` order; NaN rows for corners not found.
    source : str
        The file (and ``#frame`` for a video) the corners came from, for messages.
    """

    frame: int
    corners: np.ndarray
    source: str = ""

    def __post_init__(self):
        c = np.array(self.corners, dtype=np.float64, copy=True)
        if c.ndim != 2 or c.shape[1] != 2:
            raise InputError(f"Detection {self.source or self.frame}: corners must be (N, 2), got {c.shape}")
        c.setflags(write=False)
        object.__setattr__(self, "corners", c)

    @property
    def found(self) -> np.ndarray:
        """(N,) bool: corners that were found."""
        return np.isfinite(self.corners[:, 0])

    @property
    def n_found(self) -> int:
        """Number of corners found."""
        return int(np.count_nonzero(self.found))


@dataclass(frozen=True, eq=False)
class CameraDetections:
    """All detections of one camera.

    Parameters
    ----------
    name : str
        Camera name.
    image_size : tuple of int
        ``(width, height)``, pixels.
    detections : tuple of Detection
        Sorted by frame index, at most one per frame.
    n_images : int
        Images or video frames examined.
    source : str
        The path or glob given.
    """

    name: str
    image_size: tuple[int, int]
    detections: tuple[Detection, ...]
    n_images: int
    source: str = ""
    info: dict = field(default_factory=dict)

    @property
    def frames(self) -> list[int]:
        """Frame indices with a detection, ascending."""
        return [d.frame for d in self.detections]

    def by_frame(self) -> dict[int, Detection]:
        """``{frame: Detection}``."""
        return {d.frame: d for d in self.detections}

    def subset(self, frames: Iterable[int]) -> CameraDetections:
        """The same camera with only the detections of ``frames``."""
        keep = set(frames)
        return CameraDetections(
            self.name, self.image_size, tuple(d for d in self.detections if d.frame in keep), self.n_images, self.source, dict(self.info)
        )


# -- single images ------------------------------------------------------------------------------


def _grey(image: np.ndarray) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    elif img.ndim == 3 and img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY)
    elif img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim != 2:
        raise InputError(f"expected an (H, W) or (H, W, 3) image, got shape {img.shape}")
    if img.dtype != np.uint8:
        if np.issubdtype(img.dtype, np.floating) and np.nanmax(img) <= 1.0:
            img = img * 255.0
        img = np.clip(img, 0, 255).astype(np.uint8)
    return np.ascontiguousarray(img)


def _patch_mean(grey: np.ndarray, pts: np.ndarray, radius: int) -> np.ndarray:
    """Mean grey level in a (2 radius + 1)^2 patch around each (x, y) point (NaN off the image)."""
    h, w = grey.shape
    out = np.full(len(pts), np.nan)
    for i, (x, y) in enumerate(pts):
        xi, yi = int(round(x)), int(round(y))
        if radius <= xi < w - radius and radius <= yi < h - radius:
            out[i] = float(grey[yi - radius : yi + radius + 1, xi - radius : xi + radius + 1].mean())
    return out


def canonical_chessboard(corners: np.ndarray, board: BoardSpec, grey: np.ndarray | None = None) -> np.ndarray:
    """Relabel chessboard corners into the canonical order (see the module docstring).

    Parameters
    ----------
    corners : (N, 2) float64, pixels
        A complete chessboard detection in any of OpenCV's row-major orders.
    board : BoardSpec
        A chessboard.
    grey : (H, W) uint8, optional
        The image; without it only the handedness is fixed.

    Returns
    -------
    corners : (N, 2) float64, pixels, canonical order.
    """
    C, R = board.pattern_size
    g = np.asarray(corners, dtype=np.float64).reshape(R, C, 2)
    # Handedness: d/dx (along a row) and d/dy (down the rows) in the image; seen from the front
    # their 2-D cross product (image y down) is positive.
    dx = g[:, -1] - g[:, 0]
    dy = g[-1, :] - g[0, :]
    cross = float(np.sum(dx, axis=0)[0] * np.sum(dy, axis=0)[1] - np.sum(dx, axis=0)[1] * np.sum(dy, axis=0)[0])
    if cross < 0:
        g = g[::-1]  # flip the rows: a proper (right-handed) labelling
    if grey is not None and (C + R) % 2 == 1:
        # the squares diagonally inside corner 0 and corner N-1 (centres of their 4 corners)
        probe = np.array([g[:2, :2].reshape(-1, 2).mean(0), g[-2:, -2:].reshape(-1, 2).mean(0)])
        radius = max(1, int(0.15 * np.linalg.norm(g[0, 1] - g[0, 0])))
        lum = _patch_mean(grey, probe, radius)
        if np.all(np.isfinite(lum)) and lum[0] > lum[1]:
            g = g[::-1, ::-1]  # corner 0 beside a light square: turn by 180 degrees
    return g.reshape(-1, 2).copy()


def _subpix_window(corners: np.ndarray, C: int, R: int) -> int:
    g = corners.reshape(R, C, 2)
    d = []
    if C > 1:
        d.append(np.linalg.norm(np.diff(g, axis=1), axis=-1).min())
    if R > 1:
        d.append(np.linalg.norm(np.diff(g, axis=0), axis=-1).min())
    spacing = min(d) if d else 10.0
    return int(np.clip(spacing * 0.4, 2, 11))


_SB_FLAGS = cv2.CALIB_CB_ACCURACY
_CLASSIC_FLAGS = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)


def _detect_chessboard(grey: np.ndarray, board: BoardSpec, quick: bool) -> np.ndarray | None:
    """SB detector (classic one as fallback), then cornerSubPix with a window of 0.4 square."""
    size = board.pattern_size
    if quick:  # cheap presence test (a few ms) before the slow accurate detector
        ok, _ = cv2.findChessboardCorners(grey, size, flags=_CLASSIC_FLAGS | cv2.CALIB_CB_FAST_CHECK)
        if not ok:
            return None
    ok, corners = cv2.findChessboardCornersSB(grey, size, flags=_SB_FLAGS)
    if not ok:
        ok, corners = cv2.findChessboardCorners(grey, size, flags=_CLASSIC_FLAGS)
        if not ok:
            return None
    c = corners.reshape(-1, 2).astype(np.float32)
    if c.shape[0] != board.n_corners or not np.all(np.isfinite(c)):
        return None
    win = _subpix_window(c, *size)
    c = cv2.cornerSubPix(grey, c, (win, win), (-1, -1), _SUBPIX_CRITERIA).astype(np.float64)
    return canonical_chessboard(c, board, grey)


_CHARUCO_CACHE: dict[str, object] = {}


def _charuco_detector(board: BoardSpec):
    det = _CHARUCO_CACHE.get(board.spec)
    if det is None:
        params = cv2.aruco.CharucoParameters()
        params.minMarkers = 1
        det = cv2.aruco.CharucoDetector(board.cv_charuco_board(), params)
        _CHARUCO_CACHE[board.spec] = det
    return det


def _detect_charuco(grey: np.ndarray, board: BoardSpec) -> np.ndarray | None:
    img = 255 - grey if board.inverted else grey
    corners, ids, _, _ = _charuco_detector(board).detectBoard(img)
    if corners is None or ids is None or len(ids) == 0:
        return None
    out = np.full((board.n_corners, 2), np.nan)
    ids = ids.reshape(-1)
    ok = (ids >= 0) & (ids < board.n_corners)
    out[ids[ok]] = corners.reshape(-1, 2)[ok].astype(np.float64)
    return _refine_charuco(img, out, board)


def _charuco_grid_spacing(corners: np.ndarray, board: BoardSpec) -> float:
    """Median distance (px) between detected corners next to each other on the board; NaN if none."""
    C, R = board.pattern_size
    g = corners.reshape(R, C, 2)
    d = np.concatenate([np.linalg.norm(np.diff(g, axis=1), axis=-1).ravel(), np.linalg.norm(np.diff(g, axis=0), axis=-1).ravel()])
    d = d[np.isfinite(d)]
    return float(np.median(d)) if d.size else math.nan


def _refine_charuco(grey: np.ndarray, corners: np.ndarray, board: BoardSpec) -> np.ndarray:
    """Re-refine ChArUco corners with a window scaled to the board's square size in the image.

    OpenCV's ChArUco refinement leaves a tail of corners 1-3 px off on small or tilted
    boards (synthetic 640x480 ring takes: RMS 0.44 px, 5 % over 1 px); a ``cornerSubPix``
    half-window of 0.13 of the median corner spacing (at least 4 px) brings that to RMS 0.2 px,
    0.2 % over 1 px.
    Corners that move more than half the window are dropped (NaN).
    """
    m = np.isfinite(corners[:, 0])
    if not np.any(m):
        return corners
    spacing = _charuco_grid_spacing(corners, board)
    if not math.isfinite(spacing):
        return corners
    half = int(np.clip(round(0.13 * spacing), 4, 11))
    pts = np.ascontiguousarray(corners[m].astype(np.float32).reshape(-1, 1, 2))
    ref = cv2.cornerSubPix(grey, pts.copy(), (half, half), (-1, -1), _SUBPIX_CRITERIA).reshape(-1, 2).astype(np.float64)
    moved = np.linalg.norm(ref - corners[m], axis=1) > 0.5 * half
    ref[moved] = np.nan
    out = corners.copy()
    out[m] = ref
    return out


def _usable(corners: np.ndarray, board: BoardSpec) -> bool:
    found = np.isfinite(corners[:, 0])
    if np.count_nonzero(found) < MIN_CORNERS:
        return False
    C, R = board.pattern_size
    k = np.nonzero(found)[0]
    return len(set(k % C)) >= 2 and len(set(k // C)) >= 2


def detect_corners(image: np.ndarray, board: BoardSpec | str, *, quick: bool = False) -> np.ndarray | None:
    """Find the board in one image.

    Parameters
    ----------
    image : (H, W) or (H, W, 3) uint8
        Grey or BGR image.
    board : BoardSpec or str
        The board (a spec string is parsed).
    quick : bool
        Chessboard only: skip the accurate (slow) detector when OpenCV's fast check finds no
        board; for video frames, most of which may not show the board.

    Returns
    -------
    corners : (N, 2) float64, pixels, or None
        In ``board.object_points()`` order, NaN for corners not found (ChArUco); None when the
        board was not found, or when fewer than :data:`MIN_CORNERS` corners (or only one grid
        line of them) were found.
    """
    board = parse_board_spec(board)
    grey = _grey(image)
    c = _detect_chessboard(grey, board, quick) if board.kind == "chessboard" else _detect_charuco(grey, board)
    if c is None or not _usable(c, board):
        return None
    return c


# -- files -------------------------------------------------------------------------------------


def natural_key(path: str | os.PathLike) -> list:
    """Sort key comparing digit runs as numbers (``img2`` before ``img10``)."""
    s = str(path)
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", s)]


def is_video_path(path: str | os.PathLike) -> bool:
    """True when ``path`` names a video file (any container FFmpeg decodes, found by probing the
    file, :func:`capture.video.is_video`; globs are never videos)."""
    s = str(path)
    return not globlib.has_magic(s) and is_video(s)


def _is_image(path: Path) -> bool:
    """Whether a file in a folder of images is one (probed, :func:`capture.video.media_kind`; other
    files there, notes or videos, are left out)."""
    try:
        return media_kind(path) == "image"
    except FileFormatError:
        return False


def list_images(pattern: str | os.PathLike, *, camera: str = "") -> list[Path]:
    """Image files of a glob, a folder or a single image, in natural order.

    Raises
    ------
    InputError
        Nothing matches (the message names the camera and the pattern).
    """
    s = str(pattern)
    who = f"camera {camera!r}: " if camera else ""
    if globlib.has_magic(s):
        paths = [Path(p) for p in globlib.glob(os.path.expanduser(s)) if Path(p).is_file()]
    elif Path(s).is_dir():
        paths = [p for p in Path(s).iterdir() if p.is_file() and _is_image(p)]
    elif Path(s).is_file():
        paths = [Path(s)]
    else:
        paths = []
    if not paths:
        raise InputError(f"{who}no images match {s!r}; give a video file, an image glob such as 'calib/left*.jpg', or a folder of images")
    return sorted(paths, key=natural_key)


def _progress(progress: bool, total: int | None, label: str):
    """A rich progress bar on stderr (or a no-op) as a context manager with ``advance()``."""

    class _Null:
        def __enter__(self):
            return self

        def __exit__(self, *a):
            return False

        def advance(self, n: int = 1):
            pass

    if not progress:
        return _Null()
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    class _Bar:
        def __enter__(self):
            self.p = Progress(
                TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                console=Console(stderr=True), transient=True,
            )
            self.p.__enter__()
            self.task = self.p.add_task(label, total=total)
            return self

        def __exit__(self, *a):
            return self.p.__exit__(*a)

        def advance(self, n: int = 1):
            self.p.advance(self.task, n)

    return _Bar()


def detect_images(
    name: str,
    pattern: str | os.PathLike | list,
    board: BoardSpec | str,
    *,
    every: int = 1,
    progress: bool = False,
) -> CameraDetections:
    """Detect the board in each image of a glob (or folder, or list of files).

    Parameters
    ----------
    name : str
        Camera name (for messages).
    pattern : str, path or list of paths
        Image glob, folder, single image, or an explicit list (taken in the order given).
    board : BoardSpec or str
    every : int
        Use images ``0, every, 2*every, ...`` of the sorted list (the others are not read).
    progress : bool
        Show a progress bar on stderr.

    Returns
    -------
    CameraDetections
        Frame index = position of the image in the sorted list.

    Raises
    ------
    InputError
        No images, an unreadable image, or images of different sizes (naming camera and file).
    """
    board = parse_board_spec(board)
    if not isinstance(every, int) or every < 1:
        raise InputError(f"every: expected a positive integer, got {every!r}")
    listed = isinstance(pattern, (list, tuple))
    paths = [Path(p) for p in pattern] if listed else list_images(pattern, camera=name)
    if not paths:
        raise InputError(f"camera {name!r}: no images given")
    size = None
    first = None
    dets = []
    todo = list(range(0, len(paths), every))
    with _progress(progress, len(todo), f"{name}: detecting") as bar:
        for i in todo:
            p = paths[i]
            img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
            if img is None:
                raise InputError(f"camera {name!r}: cannot read image {p} (missing, unreadable or not an image); remove it or fix the glob")
            s = (int(img.shape[1]), int(img.shape[0]))
            if size is None:
                size, first = s, p
            elif s != size:
                raise InputError(
                    f"camera {name!r}: image {p} is {s[0]}x{s[1]} but {first} is {size[0]}x{size[1]}; "
                    "all images of one camera must have the same size"
                )
            c = detect_corners(img, board)
            if c is not None:
                dets.append(Detection(i, c, str(p)))
            bar.advance()
    source = f"{len(paths)} files" if listed else str(pattern)
    return CameraDetections(name, size, tuple(dets), len(todo), source)


def _iter_video(path: Path, step: int, name: str, start: int = 0) -> tuple[tuple[int, int], int, Iterator[tuple[int, np.ndarray]]]:
    """(size, n_frames, iterator of (video frame index, grey frame)) for frames start, start+step, ..."""
    try:
        info = probe(path)
    except VideoError as e:
        raise VideoError(f"camera {name!r}: {e}") from None

    def gen():
        with VideoReader(path, grey=True) as r:
            for k, frame in enumerate(r.frames(start, None, step)):
                yield start + k * step, frame

    return (int(info.width), int(info.height)), int(info.n_frames), gen()


def detect_video(
    name: str,
    path: str | os.PathLike,
    board: BoardSpec | str,
    *,
    every: int = 1,
    offset: int = 0,
    progress: bool = False,
    frame_filter: Callable[[int], bool] | None = None,
) -> CameraDetections:
    """Detect the board in every ``every``-th frame of a video.

    Parameters
    ----------
    name : str
        Camera name (for messages).
    path : path-like
        Video file.
    board : BoardSpec or str
    every : int
        Examine the video frames whose frame index ``v - offset`` is a multiple of ``every``.
    offset : int
        The camera's frame offset: video frame ``v`` is frame index ``v - offset``.
    progress : bool
        Progress bar on stderr.
    frame_filter : callable, optional
        ``frame_filter(frame_index) -> bool``; frames for which it is False are skipped.

    Returns
    -------
    CameraDetections

    Raises
    ------
    VideoError
        The video cannot be opened or yields no frames.
    """
    board = parse_board_spec(board)
    if not isinstance(every, int) or every < 1:
        raise InputError(f"every: expected a positive integer, got {every!r}")
    path = Path(path)
    if not path.is_file():
        raise InputError(f"camera {name!r}: video {path} not found")
    # sample the video frames whose frame index (v - offset) is a multiple of ``every``, so that
    # cameras with different offsets still sample the same instants
    start = int(offset) % every
    size, n, frames = _iter_video(path, every, name, start)
    dets = []
    count = 0
    total = (n - start + every - 1) // every if n else None
    with _progress(progress, total, f"{name}: detecting") as bar:
        for v, frame in frames:
            count += 1
            t = v - int(offset)
            if frame_filter is None or frame_filter(t):
                g = _grey(frame)
                if (g.shape[1], g.shape[0]) != size:
                    raise InputError(f"camera {name!r}: frame {v} of {path} is {g.shape[1]}x{g.shape[0]}, expected {size[0]}x{size[1]}")
                c = detect_corners(g, board, quick=True)
                if c is not None:
                    dets.append(Detection(t, c, f"{path}#{v}"))
            bar.advance()
    if count == 0:
        raise VideoError(f"camera {name!r}: video {path} has no readable frames")
    return CameraDetections(name, size, tuple(dets), count, str(path))


def detect_source(
    name: str,
    source: str | os.PathLike | list,
    board: BoardSpec | str,
    *,
    every: int = 1,
    offset: int = 0,
    progress: bool = False,
) -> CameraDetections:
    """Detect the board in a camera's source: a video file, an image glob, a folder or a list.

    A video file (probed, :func:`is_video_path`) is a video (:func:`detect_video`, with
    ``offset``); anything else is images (:func:`detect_images`).
    """
    if not isinstance(source, (list, tuple)) and is_video_path(source):
        return detect_video(name, source, board, every=every, offset=offset, progress=progress)
    return detect_images(name, source, board, every=every, progress=progress)


def check_seen(cams: list[CameraDetections], board: BoardSpec) -> None:
    """Raise CalibrationError naming every camera that never saw the board."""
    missing = [c for c in cams if not c.detections]
    if not missing:
        return
    parts = []
    for c in missing:
        parts.append(f"camera {c.name!r} ({c.source}, {c.n_images} images/frames examined)")
    hint = ""
    if board.kind == "charuco" and not board.inverted:
        hint = "; if the board is printed white on black add ':inverted' to the spec"
    elif board.kind == "charuco":
        hint = "; if the board is printed black on white remove ':inverted' from the spec"
    if board.kind == "charuco":
        hint += "; an old or calib.io board may need ':legacy'"
    raise CalibrationError(
        f"board {board.spec} ({board.pattern_size[0]}x{board.pattern_size[1]} inner corners) was never found in "
        + ", ".join(parts)
        + f"; check the board size, square count and dictionary{hint}"
    )
