"""Choosing the board views worth solving with.

Video gives many near-identical views (the board held still, or moving slowly). A frame is
kept when, for at least one camera that saw the board in it, the view either covers image cells
no kept view of that camera covered yet, or differs enough in pose from every kept view of that
camera (mean corner displacement over their common corners of at least ``min_shift`` times the
image diagonal, which changes with position, distance and tilt alike). Frames are considered
stillest first (smallest board motion to the neighbouring frames), so that of several similar
frames the sharpest, least motion-affected one is kept. Frames are kept or dropped for all cameras
together: cameras that saw the board in the same frame share its pose in the solve.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

from calibration.detect import CameraDetections

__all__ = ["select_views", "board_motion", "coverage_cells", "COVERAGE_GRID"]

COVERAGE_GRID = (16, 9)
"""Cells across and down the image for the coverage test."""


def coverage_cells(corners: np.ndarray, image_size: tuple[int, int], grid: tuple[int, int] = COVERAGE_GRID) -> set[int]:
    """Image cells holding a detected corner.

    Parameters
    ----------
    corners : (N, 2) float64, pixels (NaN for corners not found)
    image_size : (w, h), pixels
    grid : (cells across, cells down)

    Returns
    -------
    set of int
        Cell numbers ``row * grid[0] + col``.
    """
    w, h = image_size
    c = corners[np.isfinite(corners[:, 0])]
    gx = np.clip((c[:, 0] + 0.5) / w * grid[0], 0, grid[0] - 1).astype(int)
    gy = np.clip((c[:, 1] + 0.5) / h * grid[1], 0, grid[1] - 1).astype(int)
    return set((gy * grid[0] + gx).tolist())


def board_motion(cam: CameraDetections) -> dict[int, float]:
    """Board motion at each detection: mean corner displacement to the adjacent detections.

    Returns
    -------
    dict frame -> float, pixels per frame (mean over the adjacent detected frames within 2
    frames, divided by the frame gap); 0.0 for an isolated detection (an image, typically).
    """
    by = cam.by_frame()
    frames = sorted(by)
    out = {}
    for i, f in enumerate(frames):
        vals = []
        for j in (i - 1, i + 1):
            if 0 <= j < len(frames) and abs(frames[j] - f) <= 2:
                d = np.linalg.norm(by[f].corners - by[frames[j]].corners, axis=1)
                d = d[np.isfinite(d)]
                if d.size:
                    vals.append(float(d.mean()) / abs(frames[j] - f))
        out[f] = float(np.mean(vals)) if vals else 0.0
    return out


def _diag(size) -> float:
    return float(np.hypot(*size))


def select_views(
    cameras: Sequence[CameraDetections],
    *,
    min_shift: float = 0.01,
    max_frames: int = 150,
    required: Iterable[int] = (),
    grid: tuple[int, int] = COVERAGE_GRID,
) -> list[int]:
    """Frames worth solving with.

    Parameters
    ----------
    cameras : sequence of CameraDetections
        All cameras, frame indices shared.
    min_shift : float
        A view is new in pose when its mean corner displacement to every kept view of the same
        camera (over common corners) is at least ``min_shift`` times the image diagonal.
    max_frames : int
        At most this many frames are kept (the first ones chosen, stillest first).
    required : iterable of int
        Frames kept whatever their novelty (e.g. the ``world_from_board`` frame).
    grid : (int, int)
        Coverage cells across and down.

    Returns
    -------
    frames : list of int, ascending.
    """
    motion = [board_motion(c) for c in cameras]
    by = [c.by_frame() for c in cameras]
    frames = sorted(set().union(*(set(b) for b in by)))
    score = {f: max(m.get(f, 0.0) for m in motion) for f in frames}
    order = sorted(frames, key=lambda f: (score[f], f))
    req = [f for f in required if f in score]
    covered: list[set[int]] = [set() for _ in cameras]
    kept_views: list[list[np.ndarray]] = [[] for _ in cameras]
    kept: list[int] = []

    def take(f):
        kept.append(f)
        for i, b in enumerate(by):
            if f in b:
                covered[i] |= coverage_cells(b[f].corners, cameras[i].image_size, grid)
                kept_views[i].append(b[f].corners)

    for f in req:
        take(f)
    for f in order:
        if f in kept:
            continue
        if len(kept) >= max_frames:
            break
        new = False
        for i, b in enumerate(by):
            if f not in b:
                continue
            c = b[f].corners
            if coverage_cells(c, cameras[i].image_size, grid) - covered[i]:
                new = True
                break
            thr = min_shift * _diag(cameras[i].image_size)
            shifts = []
            for k in kept_views[i]:
                d = np.linalg.norm(c - k, axis=1)
                d = d[np.isfinite(d)]
                shifts.append(d.mean() if d.size >= 4 else np.inf)
            if not shifts or min(shifts) >= thr:
                new = True
                break
        if new:
            take(f)
    return sorted(kept)
