"""Face candidates by a cascade first stage, verified by the eigenface model.

:func:`staged_candidates` runs an MB-LBP cascade (:mod:`tracking.face.detection.cascade`) over the upright
image in one call of OpenCV's ``detectMultiScale`` (its pyramid on the image shrunk so that its
window is the smallest face searched, at ``scale_step ** LEVEL_STRIDE``, so that its levels are
every :data:`LEVEL_STRIDE`-th of ours), then, for each roll searched, scores with the eigenface
model only the windows within :data:`VERIFY_RADIUS` pixels of a hit on the hit's level and the
levels next to it. The hits of a level
whose squares touch form one group (found once, upright), and each group is one small region
per roll: its level pixels are made from the image rotated by the roll exactly as
:func:`tracking.face.detection.pyramid.pyramid_levels` makes the whole rotated level (area averaging,
:func:`_area_means`), so a window's score is the one the every-window scan gives it (tested:
with a cascade that passes every window the candidates are the every-window scan's). All the
regions are made, scored and searched for local maxima together (stacked one under the other,
:func:`_score_regions`, :func:`_region_maxima`: no Python loop per region); the local maxima at or
above the threshold are the candidates. A region whose best window scores near the threshold is
followed beyond it where that window lies on its edge, and onto the levels above and below where
no region holds the same place (:data:`CLIMB_MARGIN`, :data:`CLIMB_STEPS`, :func:`_climbing`).

The cascade is trained to be roll-tolerant (its positives are the windows the model accepts at
every roll it searches, seen upright; :mod:`tracking.face.detection.first_stage`), so one scan serves all
rolls.
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Sequence

import cv2
import numpy as np

from capture.errors import FileFormatError, InputError
from tracking.face.detection.cascade import LBPCascade, base_image, hit_positions
from tracking.face.detection.cascadefile import load_default_first_stage
from tracking.face.detection.eigenfaces import EigenfaceModel
from tracking.face.detection.modelfile import fingerprint
from tracking.face.detection.pixels import laplacian, tone
from tracking.face.detection.pyramid import _local_maxima, boxes_moved, pyramid_scales
from tracking.face.detection.windows import _scores_of_windows

__all__ = ["staged_candidates", "cascade_hits", "resolve_first_stage", "trained_for", "VERIFY_RADIUS", "CLIMB_MARGIN", "CLIMB_STEPS",
           "LEVEL_STRIDE"]

#: Windows within this many level pixels of a cascade hit (rows and columns) are scored by the
#: model: the scan's grid has step 2, so every window is within a pixel of one the cascade reads;
#: and a face gives hits in several neighbouring windows and levels (on the bench's 640 x 480
#: frames 2 found the same faces as 1, at 10 % more time).
VERIFY_RADIUS = 1

#: A region whose best window scores at least this far under the threshold is followed beyond it,
#: up to :data:`CLIMB_STEPS` times: the windows within a pixel of that best one where it lies on
#: the region's edge, and of the same place on the levels above and below where no region holds
#: it. The cascade's hits can be two pixels from the model's best window (skimage's astronaut: its
#: face's best window, 1.04 over the threshold, is two level pixels from the nearest hit), or a
#: level away from it (another draw of the shipped cascade's training, 2026-12-22: hits on the
#: astronaut's face at our levels 4 and 6, its best window on level 8). On the bench's frames the
#: climbing scores 3 windows per frame, against 1,528 in the regions around the hits.
CLIMB_MARGIN = 4.0

#: The cascade scans every ``LEVEL_STRIDE``-th level of the pyramid (OpenCV's ``scaleFactor``
#: ``scale_step ** LEVEL_STRIDE``: its levels are ours, every other one), and each hit stands for
#: the levels around it too (a face hits several neighbouring levels). On the bench's 640 x 480
#: frames (2026-12-21, 16ebb93, one run): 2 found the same faces as 1 (and skimage's astronaut, the same
#: window) in 75 % of its time, 37 / 45 ms per frame against Haar's 45 / 53.
LEVEL_STRIDE = 2
CLIMB_STEPS = 2


_FINGERPRINTS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def trained_for(cascade: LBPCascade, model: EigenfaceModel) -> bool:
    """Whether ``cascade`` was trained on ``model`` (the :func:`~tracking.face.detection.modelfile.fingerprint`
    it records; the model's is computed once per model object)."""
    fp = _FINGERPRINTS.get(model)
    if fp is None:
        fp = _FINGERPRINTS[model] = fingerprint(model)
    return cascade.info.get("model") == fp


def resolve_first_stage(first_stage, model: EigenfaceModel, *, scan_named: bool = False) -> LBPCascade | None:
    """The cascade a detector scans with: ``"auto"`` is the shipped first stage when ``model`` is
    the model it was trained on (:func:`trained_for`) and no other scan was asked for by name
    (``scan_named``), else none; an :class:`LBPCascade` or None as given.

    Raises
    ------
    InputError
        Anything else.
    """
    if first_stage is None or isinstance(first_stage, LBPCascade):
        return first_stage
    if not (isinstance(first_stage, str) and first_stage == "auto"):
        raise InputError(f"first_stage: expected 'auto', None or an LBPCascade, got {first_stage!r}")
    if scan_named:
        return None
    try:
        fs = load_default_first_stage()
    except FileFormatError:
        return None
    return fs if trained_for(fs, model) else None


def cascade_hits(clf: cv2.CascadeClassifier, grey: np.ndarray, window: tuple[int, int], *, min_size: float,
                 max_size: float | None, scale_step: float) -> tuple[np.ndarray, np.ndarray]:
    """The cascade's hits on an image, in image pixels.

    Parameters
    ----------
    clf : cv2.CascadeClassifier of an (h, w) ``window`` cascade
    grey : (H, W) float grey values
    min_size, max_size, scale_step : as :func:`tracking.face.detection.detect.pyramid_scales`

    Returns
    -------
    level : (n,) int, the pyramid level of each hit (the :func:`pyramid_scales` index)
    centre : (n, 2) float64, each hit window's centre (u, v), pixel-centre coordinates
    """
    H, W = grey.shape
    h, w = window
    base = base_image(grey, window, min_size)
    Hb, Wb = base.shape
    top = float(min(W, H * w / h)) if max_size is None else float(max_size)
    max_win = int(math.floor(w * top / min_size * (1 + 1e-9))) + 1
    hits = np.asarray(clf.detectMultiScale(base, scaleFactor=scale_step, minNeighbors=0, minSize=(w, h),
                                           maxSize=(max_win, max_win))).reshape(-1, 4)
    if len(hits) == 0:
        return np.zeros(0, np.intp), np.zeros((0, 2))
    j, r, c = hit_positions(hits, window, scale_step)
    f = scale_step ** j.astype(np.float64)
    lw = np.rint(Wb / f)
    lh = np.rint(Hb / f)
    # the window's centre on its level, then in image pixels (pixel-centre coordinates)
    u = (c + (w - 1) / 2 + 0.5) * W / lw - 0.5
    v = (r + (h - 1) / 2 + 0.5) * H / lh - 0.5
    return j, np.stack([u, v], axis=1)


def _score_regions(model: EigenfaceModel, regions: np.ndarray, S: np.ndarray, spacing: np.ndarray) -> tuple:
    """The model's score of every window of each region, all regions at once.

    Parameters
    ----------
    regions : (G, 6) int, (roll index, level, r0, r1, c0, c1): inclusive ranges of the windows'
        top-left level pixels
    S : (n_rolls, H + 1, W + 1) float64, the rotated images' integral images (``cv2.integral``)
    spacing : (n_levels, 2) float64, image pixels per level pixel (x, y) of each level

    Returns
    -------
    scores : (N,) float64, every region's windows in turn, row by row
    g, i, j : (N,) int, each window's region and its row and column in it
    """
    h, w = model.patch_shape
    a, k, r0, r1, c0, c1 = regions.T
    sx, sy = spacing[k].T
    nr, nc = r1 - r0 + 1, c1 - c0 + 1
    ny = nr + h - 1
    # each region's level pixels (rows r0 .. r1 + h - 1, columns c0 .. c1 + w - 1: the rotated
    # image's mean over each one's area, as cv2.resize(INTER_AREA) makes the whole level), the
    # regions stacked one under the other, as wide as the widest
    P = _area_means(S, a, r0 * sy, ny, sy, c0 * sx, int(np.max(nc)) + w - 1, sx)
    I = tone(P, model.log_offset)
    row_g = np.repeat(np.arange(len(a)), ny)
    own = np.arange(I.shape[1])[None] < (nc + w - 1)[row_g][:, None]  # a region's own columns
    I = np.where(own, I, 0.0)
    # less each region's mean (as a level less its own: conditioning for the float32 products)
    top = np.cumsum(ny) - ny
    I -= (np.add.reduceat(I.sum(axis=1), top) / (ny * (nc + w - 1)))[row_g][:, None]
    n = nr * nc
    g = np.repeat(np.arange(len(a)), n)
    t = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
    i, j = t // nc[g], t % nc[g]
    rows = top[g] + i
    win = np.lib.stride_tricks.sliding_window_view(I, (h, w))[rows, j].reshape(len(rows), h * w)
    lwin = None
    if model.laplacian is not None:  # a window's Laplacian lies within its own region's rows
        L = laplacian(I[None])[0]
        lwin = np.lib.stride_tricks.sliding_window_view(L, (h - 2, w - 2))[rows, j].reshape(len(rows), -1)
    return _scores_of_windows(model, win, lwin), g, i, j


def _area_means(S: np.ndarray, a: np.ndarray, y0: np.ndarray, ny: np.ndarray, sy: np.ndarray, x0: np.ndarray,
                nx: int, sx: np.ndarray) -> np.ndarray:
    """Area means of several regions of rotated images, stacked.

    Region ``g`` is the mean of image ``a[g]`` over ``[x0 + q sx, x0 + (q + 1) sx) x [y0 + p sy,
    ...)`` for ``p < ny[g]``, ``q < nx`` (image pixels; columns past the image are 0). The
    integral of a piecewise-constant image is bilinear inside each pixel, so interpolating the
    integral image bilinearly at the cell edges is exact: what area averaging by ``sx, sy`` gives.

    Parameters
    ----------
    S : (n, H + 1, W + 1) float64 integral images (``cv2.integral``)
    a : (G,) int image of each region
    y0, sy, x0, sx : (G,) float, image pixels
    ny : (G,) int rows; nx : int columns (all regions)

    Returns
    -------
    (sum(ny), nx) float64, region 0's rows first
    """
    H, W = S.shape[1] - 1, S.shape[2] - 1
    a, y0, sy, x0, sx = (np.asarray(v).reshape(-1) for v in (a, y0, sy, x0, sx))
    ne = np.asarray(ny).reshape(-1) + 1
    ge = np.repeat(np.arange(len(a)), ne)  # each edge row's region
    ey = y0[ge] + sy[ge] * (np.arange(int(ne.sum())) - np.repeat(np.cumsum(ne) - ne, ne))
    ex = np.minimum(x0[:, None] + sx[:, None] * np.arange(nx + 1), W)[ge]  # (E, nx + 1)
    iy = np.minimum(ey.astype(np.intp), H - 1)
    ix = np.minimum(ex.astype(np.intp), W - 1)
    fy, fx = (ey - iy)[:, None], ex - ix
    Sf, ar = S.reshape(len(S), -1), a[ge][:, None]
    at_up, at_dn = iy[:, None] * (W + 1) + ix, (iy[:, None] + 1) * (W + 1) + ix
    up = Sf[ar, at_up] * (1 - fx) + Sf[ar, at_up + 1] * fx
    dn = Sf[ar, at_dn] * (1 - fx) + Sf[ar, at_dn + 1] * fx
    F = up * (1 - fy) + dn * fy
    same = ge[1:] == ge[:-1]  # differences within a region, not across two
    D = (F[1:, 1:] - F[:-1, 1:] - F[1:, :-1] + F[:-1, :-1])[same]
    return D / (sx * sy)[ge[1:][same]][:, None]


def _groups(r: np.ndarray, c: np.ndarray, rad: int) -> np.ndarray:
    """(n,) int group labels of window positions whose squares of half-side ``rad`` overlap or
    touch, directly or through others (centres within ``2 rad + 1`` each way)."""
    n = len(r)
    if n > 400:  # many: connected components of a mask of the squares
        r0, c0 = r.min() - rad, c.min() - rad
        m = np.zeros((int(r.max() - r0) + rad + 1, int(c.max() - c0) + rad + 1), np.uint8)
        m[(r - r0).astype(np.intp), (c - c0).astype(np.intp)] = 1
        _, lab = cv2.connectedComponents(cv2.dilate(m, np.ones((2 * rad + 1, 2 * rad + 1), np.uint8)), connectivity=8)
        return lab[(r - r0).astype(np.intp), (c - c0).astype(np.intp)]
    near = (np.abs(r[:, None] - r[None]) <= 2 * rad + 1) & (np.abs(c[:, None] - c[None]) <= 2 * rad + 1)
    lab = np.arange(n)
    while True:  # label propagation over that graph
        new = np.where(near, lab[None], n).min(axis=1)
        if np.array_equal(new, lab):
            return lab
        lab = new


def _regions(r: np.ndarray, c: np.ndarray, labels: np.ndarray, rad: int, rmax, cmax) -> tuple[np.ndarray, np.ndarray]:
    """The bounding rectangles of each group's squares of half-side ``rad`` around window
    positions (float, rounded), clipped to 0..rmax, 0..cmax (scalars, or (n,) arrays the same
    within a group); groups wholly outside are left out.

    Returns
    -------
    rects : (G, 4) int, (r0, r1, c0, c1) inclusive
    first : (G,) int, the index of a member of each group
    """
    n = len(labels)
    if n == 0:
        return np.zeros((0, 4), np.intp), np.zeros(0, np.intp)
    o = np.argsort(labels, kind="stable")
    r, c, lab = np.rint(r[o]).astype(np.intp), np.rint(c[o]).astype(np.intp), labels[o]
    at = np.flatnonzero(np.r_[True, lab[1:] != lab[:-1]])
    rmax, cmax = np.broadcast_to(rmax, (n,))[o][at], np.broadcast_to(cmax, (n,))[o][at]
    out = np.stack([np.maximum(np.minimum.reduceat(r, at) - rad, 0), np.minimum(np.maximum.reduceat(r, at) + rad, rmax),
                    np.maximum(np.minimum.reduceat(c, at) - rad, 0), np.minimum(np.maximum.reduceat(c, at) + rad, cmax)],
                   axis=1)
    keep = (out[:, 0] <= out[:, 1]) & (out[:, 2] <= out[:, 3])
    return out[keep], o[at][keep]


def _region_maxima(regions: np.ndarray, sc: np.ndarray, g: np.ndarray, i: np.ndarray, q: np.ndarray,
                   threshold: float) -> tuple:
    """The 3 x 3 local maxima at or above ``threshold`` of each region's scores (as
    :func:`_score_regions` gives them): their regions, rows and columns in them, and scores."""
    nr, nc = regions[:, 3] - regions[:, 2] + 1, regions[:, 5] - regions[:, 4] + 1
    top = np.cumsum(nr + 1) - (nr + 1)  # the regions one under the other, a row of -inf between
    canvas = np.full((int(np.sum(nr + 1)), int(np.max(nc))), -np.inf)
    canvas[top[g] + i, q] = sc
    lr, lc = _local_maxima(canvas, threshold)
    mg = np.searchsorted(top, lr, side="right") - 1
    return mg, lr - top[mg], lc, canvas[lr, lc]


def _climbing(regions: np.ndarray, sc: np.ndarray, g: np.ndarray, i: np.ndarray, q: np.ndarray, threshold: float,
              spacing: np.ndarray, rmax: np.ndarray, cmax: np.ndarray, scored: np.ndarray, patch_shape) -> np.ndarray:
    """The next regions to score (:func:`_score_regions`'s ``regions``), around each region's best
    window (the first, row by row) where it scores at least ``threshold - CLIMB_MARGIN``: the
    windows within a pixel of it where it lies on the region's edge (not the level's); and the
    windows within a pixel of the same place on the levels above and below where no region
    scored so far (``scored``) holds it. ``spacing``, ``rmax``, ``cmax``: (n_levels, ...) image
    pixels per level pixel and the last top-left row and column of each level."""
    h, w = patch_shape
    nr, nc = regions[:, 3] - regions[:, 2] + 1, regions[:, 5] - regions[:, 4] + 1
    best = np.maximum.reduceat(sc, np.cumsum(nr * nc) - nr * nc)
    first = np.full(len(regions), -1)
    at = np.flatnonzero(sc == best[g])  # g is sorted: np.unique's first index is a region's first best
    has, k1 = np.unique(g[at], return_index=True)
    first[has] = at[k1]
    ok = np.flatnonzero((first >= 0) & (best >= threshold - CLIMB_MARGIN))
    bi, bq = i[first[ok]], q[first[ok]]
    a, k = regions[ok, 0], regions[ok, 1]
    R, C = regions[ok, 2] + bi, regions[ok, 4] + bq
    up = ((bi == 0) & (R > 0)) | ((bi == nr[ok] - 1) & (R < rmax[k])) | ((bq == 0) & (C > 0)) \
        | ((bq == nc[ok] - 1) & (C < cmax[k]))
    at = [np.column_stack([a[up], k[up], R[up], C[up]])]  # (roll, level, row, column) to climb around
    # the same window centre on the levels above and below, where nothing has scored it
    u = (C + (w - 1) / 2 + 0.5) * spacing[k, 0]
    v = (R + (h - 1) / 2 + 0.5) * spacing[k, 1]
    for dk in (-1, 1):
        k2 = k + dk
        m = (k2 >= 0) & (k2 < len(spacing))
        k2 = k2[m]
        R2 = np.clip(np.rint(v[m] / spacing[k2, 1] - (h - 1) / 2 - 0.5), 0, rmax[k2]).astype(np.intp)
        C2 = np.clip(np.rint(u[m] / spacing[k2, 0] - (w - 1) / 2 - 0.5), 0, cmax[k2]).astype(np.intp)
        held = ((a[m][:, None] == scored[None, :, 0]) & (k2[:, None] == scored[None, :, 1])
                & (R2[:, None] >= scored[None, :, 2]) & (R2[:, None] <= scored[None, :, 3])
                & (C2[:, None] >= scored[None, :, 4]) & (C2[:, None] <= scored[None, :, 5])).any(axis=1)
        at.append(np.column_stack([a[m], k2, R2, C2])[~held])
    at = np.unique(np.concatenate(at), axis=0)
    a, k, R, C = at.T
    return np.column_stack([a, k, np.maximum(R - 1, 0), np.minimum(R + 1, rmax[k]), np.maximum(C - 1, 0),
                            np.minimum(C + 1, cmax[k])])


def _near_regions(centres: np.ndarray, widths: np.ndarray, centre_tol: float, size_tol: float, spacing: np.ndarray,
                  rmax: np.ndarray, cmax: np.ndarray, patch_shape: tuple[int, int]) -> np.ndarray:
    """(n, 5) int (level, r0, r1, c0, c1): on each level whose window is within a factor
    ``size_tol`` of a box's width, the windows whose box centre may be within ``centre_tol`` of
    that width of the box's centre, one window more each side (so that every window within reach
    has all its neighbours scored; :func:`tracking.face.detection.detect._near_level` scores them too, one
    level at a time). Window (r, c) has its box centre at (c sx + w sx / 2, r sy + h sy / 2).
    ``centres``: (M, 2) box-convention x, y of the boxes in the scanned (rotated) image;
    ``widths``: (M,); ``spacing``, ``rmax``, ``cmax``: per level, as in :func:`staged_candidates`."""
    h, w = patch_shape
    sx, sy = spacing[:, 0][None], spacing[:, 1][None]  # (1, L)
    bw = w * sx
    X, Y, wid = centres[:, :1], centres[:, 1:2], widths[:, None]  # (M, 1)
    rad = centre_tol * wid
    c0 = np.maximum(np.floor((X - rad) / sx - w / 2).astype(np.intp) - 1, 0)
    c1 = np.minimum(np.ceil((X + rad) / sx - w / 2).astype(np.intp) + 1, cmax[None])
    r0 = np.maximum(np.floor((Y - rad) / sy - h / 2).astype(np.intp) - 1, 0)
    r1 = np.minimum(np.ceil((Y + rad) / sy - h / 2).astype(np.intp) + 1, rmax[None])
    ok = (bw >= wid / size_tol * (1 - 1e-9)) & (bw <= wid * size_tol * (1 + 1e-9)) & (c0 <= c1) & (r0 <= r1)
    m, k = np.nonzero(ok)
    return np.column_stack([k, r0[m, k], r1[m, k], c0[m, k], c1[m, k]])


def staged_candidates(
    grey: np.ndarray,
    model: EigenfaceModel,
    clf: cv2.CascadeClassifier,
    threshold: float,
    *,
    min_size: float = 40.0,
    max_size: float | None = None,
    scale_step: float = 1.15,
    angles: Sequence[float] = (0.0,),
    near: tuple | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Local-maximum windows at or above ``threshold`` near the cascade's hits (before NMS).

    Parameters
    ----------
    grey : (H, W) float grey image, finite
    model : EigenfaceModel
    clf : cv2.CascadeClassifier, the first stage (window = the model's ``patch_shape``)
    threshold : float
    min_size, max_size, scale_step : see :func:`tracking.face.detection.detect.pyramid_scales`
    angles : sequence of float, degrees; rolls the model verifies (counter-clockwise)
    near : (boxes, near_threshold, centre_tol, size_tol), optional
        Also every window near one of ``boxes`` ((M, 4) float, x, y, w, h pixels, finite, of
        positive width) at every roll, whatever the cascade: the local maxima at or above
        ``near_threshold`` as :func:`tracking.face.detection.detect.candidates` takes them (a window found
        both ways is given twice).

    Returns
    -------
    boxes : (N, 4) float64, (x, y, w, h) pixels
    scores : (N,) float64
    """
    H, W = grey.shape
    h, w = model.patch_shape
    scales = pyramid_scales((W, H), model.patch_shape, min_size=min_size, max_size=max_size, scale_step=scale_step)
    n = int(LEVEL_STRIDE)
    j, centres = cascade_hits(clf, grey, model.patch_shape, min_size=min_size, max_size=max_size,
                              scale_step=scale_step**n)
    if n > 1:  # the cascade scanned every n-th level: its hits stand for the levels around them too
        j = np.concatenate([n * j + d for d in range(-(n - 1), n)])
        centres = np.tile(centres, (2 * n - 1, 1))
    keep = (j >= 0) & (j < len(scales))
    j, centres = j[keep], centres[keep]
    if near is not None:
        near_b = np.asarray(near[0], dtype=np.float64).reshape(-1, 4)
        near_c = near_b[:, :2] + near_b[:, 2:] / 2 - 0.5  # pixel-centre coordinates of the box centres
    if len(j) == 0 and (near is None or len(near_b) == 0):
        return np.zeros((0, 4)), np.zeros(0)
    g32 = np.ascontiguousarray(grey, dtype=np.float32)
    centre = ((W - 1) / 2.0, (H - 1) / 2.0)
    # every level's size and image pixels per level pixel (x, y)
    lw = np.maximum(np.rint(W * np.asarray(scales)), w).astype(np.intp)
    lh = np.maximum(np.rint(H * np.asarray(scales)), h).astype(np.intp)
    spacing = np.stack([W / lw, H / lh], axis=1)
    sx, sy = spacing[j].T  # at each hit

    def on_level(cen):  # hit centres -> their windows' top-left level pixels (rows, columns)
        return (cen[:, 1] + 0.5) / sy - 0.5 - (h - 1) / 2, (cen[:, 0] + 0.5) / sx - 0.5 - (w - 1) / 2

    # the hits' windows on their levels, upright: grouped once (each level on its own), each group
    # a region at every roll
    rr, cc = on_level(centres)
    labels, offset = np.empty(len(j), np.intp), 0
    for k in np.unique(j):
        at = np.flatnonzero(j == k)
        labels[at] = _groups(np.rint(rr[at]), np.rint(cc[at]), VERIFY_RADIUS) + offset
        offset += len(at) + 1  # labels of a level lie in 0..len(at)
    angles = [float(a) for a in angles]
    S = np.empty((len(angles), H + 1, W + 1))  # each roll's rotated image's integral image
    back = []  # each roll's matrix from the rotated image back to the image
    specs = []  # regions to score: (roll index, level, r0, r1, c0, c1), inclusive window top-left ranges
    near_specs = []  # the same, near the boxes
    for ai, a in enumerate(angles):
        M = cv2.getRotationMatrix2D(centre, a, 1.0)
        if a != 0.0:
            img = cv2.warpAffine(g32, M, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            cr = centres @ M[:, :2].T + M[:, 2]  # the hit centres in the rotated image
        else:
            img, cr = g32, centres
        S[ai] = cv2.integral(img, sdepth=cv2.CV_64F)
        back.append(cv2.getRotationMatrix2D(centre, -a, 1.0))
        reg, first = _regions(*on_level(cr), labels, VERIFY_RADIUS, lh[j] - h, lw[j] - w)
        specs.append(np.column_stack([np.full(len(reg), ai), j[first], reg]))
        if near is not None and len(near_b):
            c = near_c @ M[:, :2].T + M[:, 2] if a != 0.0 else near_c  # the boxes in the rotated image
            reg = _near_regions(c + 0.5, near_b[:, 2], float(near[2]), float(near[3]), spacing, lh - h, lw - w, (h, w))
            near_specs.append(np.column_stack([np.full(len(reg), ai), reg]))
    regions = np.concatenate(specs)
    out_b, out_s = [], []

    def found(regions, mg, lr, lc, ms):  # local maxima of regions -> boxes in the image, scores
        mx, my = spacing[regions[mg, 1]].T
        bx = np.stack([(regions[mg, 4] + lc) * mx, (regions[mg, 2] + lr) * my, w * mx, h * my], axis=1)
        for ai, a in enumerate(angles):  # box centres back to the image
            m = regions[mg, 0] == ai
            if a != 0.0 and m.any():
                bx[m] = boxes_moved(bx[m], back[ai])
        out_b.append(bx)
        out_s.append(ms)

    if near_specs and sum(map(len, near_specs)):
        reg = np.concatenate(near_specs)
        mg, lr, lc, ms = _region_maxima(reg, *_score_regions(model, reg, S, spacing), float(near[1]))
        # a window that is a maximum in two boxes' regions once
        key = np.column_stack([reg[mg, 0], reg[mg, 1], reg[mg, 2] + lr, reg[mg, 4] + lc])
        _, once = np.unique(key, axis=0, return_index=True)
        once = np.sort(once)
        found(reg, mg[once], lr[once], lc[once], ms[once])
    scored = regions
    for _ in range(CLIMB_STEPS + 1):
        if not len(regions):
            break
        sc, g, i, q = _score_regions(model, regions, S, spacing)
        found(regions, *_region_maxima(regions, sc, g, i, q, threshold))
        regions = _climbing(regions, sc, g, i, q, threshold, spacing, lh - h, lw - w, scored, (h, w))
        scored = np.concatenate([scored, regions])
    if not out_b:
        return np.zeros((0, 4)), np.zeros(0)
    return np.concatenate(out_b), np.concatenate(out_s)
