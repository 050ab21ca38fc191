"""Face candidates by a cascade first stage, verified by the eigenface model.

:func:`staged_candidates` runs an MB-LBP cascade (:mod:`tracking.face.cascade`) over the upright
image in one call of OpenCV's ``detectMultiScale`` (its pyramid on the image shrunk so that its
window is the smallest face searched, at ``scale_step ** LEVEL_STRIDE``, so that its levels are
every :data:`LEVEL_STRIDE`-th of ours), then, for each roll searched, scores with the eigenface
model only the windows within :data:`VERIFY_RADIUS` pixels of a hit on the hit's level and the
levels next to it. The hits of a level
whose squares touch form one group (found once, upright), and each group is one small region
per roll: its level pixels are made from the image rotated by the roll exactly as
:func:`tracking.face.pyramid.pyramid_levels` makes the whole rotated level (area averaging,
:func:`_area_mean`), so a window's score is the one the every-window scan gives it (tested:
with a cascade that passes every window the candidates are the every-window scan's). All the
regions' windows are scored in one batch; the local maxima at or above the threshold are the
candidates. A region whose best window lies on its edge, near the threshold, is followed beyond
it (:data:`CLIMB_MARGIN`, :data:`CLIMB_STEPS`).

The cascade is trained to be roll-tolerant (its positives are the windows the model accepts at
every roll it searches, seen upright; :mod:`tracking.face.first_stage`), so one scan serves all
rolls.
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Sequence

import cv2
import numpy as np

from capture.errors import FileFormatError, InputError
from tracking.face.cascade import LBPCascade, base_image, hit_positions, load_default_first_stage
from tracking.face.pyramid import _local_maxima, boxes_moved, pyramid_scales
from tracking.face.eigenfaces import EigenfaceModel
from tracking.face.modelfile import fingerprint
from tracking.face.windows import _prepared, _scores_of_windows

__all__ = ["staged_candidates", "cascade_hits", "resolve_first_stage", "trained_for", "VERIFY_RADIUS", "CLIMB_MARGIN", "CLIMB_STEPS",
           "LEVEL_STRIDE"]

#: Windows within this many level pixels of a cascade hit (rows and columns) are scored by the
#: model: the scan's grid has step 2, so every window is within a pixel of one the cascade reads;
#: and a face gives hits in several neighbouring windows and levels (on the bench's 640 x 480
#: frames 2 found the same faces as 1, at 10 % more time).
VERIFY_RADIUS = 1

#: A region whose best window lies on its edge and scores at least this far under the threshold is
#: followed beyond it, the windows within a pixel of that best one scored in turn, up to
#: :data:`CLIMB_STEPS` times: the cascade's hits can be two pixels from the model's best window
#: (skimage's astronaut: its face's best window, 1.04 over the threshold, is two level pixels from
#: the nearest hit).
CLIMB_MARGIN = 4.0

#: The cascade scans every ``LEVEL_STRIDE``-th level of the pyramid (OpenCV's ``scaleFactor``
#: ``scale_step ** LEVEL_STRIDE``: its levels are ours, every other one), and each hit stands for
#: the levels around it too (a face hits several neighbouring levels). On the bench's 640 x 480
#: frames (session 15, one run): 2 found the same faces as 1 (and skimage's astronaut, the same
#: window) in 75 % of its time, 37 / 45 ms per frame against Haar's 45 / 53.
LEVEL_STRIDE = 2
CLIMB_STEPS = 2


_FINGERPRINTS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def trained_for(cascade: LBPCascade, model: EigenfaceModel) -> bool:
    """Whether ``cascade`` was trained on ``model`` (the :func:`~tracking.face.modelfile.fingerprint`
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
    min_size, max_size, scale_step : as :func:`tracking.face.detect.pyramid_scales`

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


def _score_regions(model: EigenfaceModel, specs: list, rolled: dict, level: dict) -> list:
    """The model's score of every window of each region (roll, level, r0, r1, c0, c1): the
    region's level pixels made from the rotated image (:func:`_area_mean`), its windows
    gathered and scored all at once. Returns one (r1 - r0 + 1, c1 - c0 + 1) array per region."""
    h, w = model.patch_shape
    wins, lwins, shapes = [], [], []
    for a, k, r0, r1, c0, c1 in specs:
        S = rolled[a][2]  # the rotated image's integral image
        lw, lh, sx, sy = level[k]
        # level pixels rows r0 .. r1 + h - 1, columns c0 .. c1 + w - 1: the rotated image's mean
        # over each one's area, as cv2.resize(INTER_AREA) makes the whole level
        patch = _area_mean(S, r0 * sy, r1 + h - r0, sy, c0 * sx, c1 + w - c0, sx)
        I, L = _prepared(model, patch)
        nr, nc = r1 - r0 + 1, c1 - c0 + 1
        wins.append(np.lib.stride_tricks.sliding_window_view(I, (h, w)).reshape(nr * nc, h * w))
        if L is not None:
            lwins.append(np.lib.stride_tricks.sliding_window_view(L, (h - 2, w - 2)).reshape(nr * nc, -1))
        shapes.append((nr, nc))
    scores = _scores_of_windows(model, np.concatenate(wins), np.concatenate(lwins) if lwins else None)
    out, at = [], 0
    for nr, nc in shapes:
        out.append(scores[at : at + nr * nc].reshape(nr, nc))
        at += nr * nc
    return out


def _area_mean(S: np.ndarray, y0: float, ny: int, sy: float, x0: float, nx: int, sx: float) -> np.ndarray:
    """(ny, nx) float64: the image's mean over ``[x0 + j sx, x0 + (j + 1) sx) x [y0 + i sy, ...)``
    from its integral image ``S`` ((H + 1, W + 1) float64, ``cv2.integral``). The integral of a
    piecewise-constant image is bilinear inside each pixel, so interpolating ``S`` bilinearly at
    the edges is exact: what area averaging by ``sx, sy`` gives."""
    H, W = S.shape[0] - 1, S.shape[1] - 1
    ey = y0 + sy * np.arange(ny + 1)
    ex = x0 + sx * np.arange(nx + 1)
    iy = np.minimum(ey.astype(np.intp), H - 1)
    ix = np.minimum(ex.astype(np.intp), W - 1)
    fy, fx = (ey - iy)[:, None], ex - ix
    lo, hi = int(ix[0]), int(ix[-1]) + 2
    rows = S[iy, lo:hi] * (1 - fy) + S[iy + 1, lo:hi] * fy  # (ny + 1, hi - lo)
    F = rows[:, ix - lo] * (1 - fx) + rows[:, ix + 1 - lo] * fx  # (ny + 1, nx + 1)
    return (F[1:, 1:] - F[:-1, 1:] - F[1:, :-1] + F[:-1, :-1]) / (sx * sy)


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


def _regions(r: np.ndarray, c: np.ndarray, labels: np.ndarray, rad: int, rmax: int, cmax: int) -> list:
    """The bounding rectangles (r0, r1, c0, c1) of each group's squares of half-side ``rad``
    around window positions (float, rounded), clipped to 0..rmax, 0..cmax; groups wholly
    outside are left out."""
    r, c = np.rint(r), np.rint(c)
    out = []
    for g in np.unique(labels):
        k = labels == g
        r0, r1 = max(int(r[k].min()) - rad, 0), min(int(r[k].max()) + rad, rmax)
        c0, c1 = max(int(c[k].min()) - rad, 0), min(int(c[k].max()) + rad, cmax)
        if r0 <= r1 and c0 <= c1:
            out.append((r0, r1, c0, c1))
    return out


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
) -> tuple[np.ndarray, np.ndarray]:
    """Local-maximum windows at or above ``threshold`` near the cascade's hits (before NMS).

    Parameters
    ----------
    grey : (H, W) float grey image, finite
    model : EigenfaceModel
    clf : cv2.CascadeClassifier, the first stage (window = the model's ``patch_shape``)
    threshold : float
    min_size, max_size, scale_step : see :func:`tracking.face.detect.pyramid_scales`
    angles : sequence of float, degrees; rolls the model verifies (counter-clockwise)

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
    if len(j) == 0:
        return np.zeros((0, 4)), np.zeros(0)
    g32 = np.ascontiguousarray(grey, dtype=np.float32)
    centre = ((W - 1) / 2.0, (H - 1) / 2.0)
    rolled = {}  # roll -> (rotated image, matrix back to the image)
    level = {}  # pyramid level -> (columns, rows, image pixels per level pixel x, y)
    for k in np.unique(j):
        s = scales[k]
        lw, lh = max(int(round(W * s)), w), max(int(round(H * s)), h)
        level[k] = (lw, lh, W / lw, H / lh)
    # the hits' windows on our levels, upright: grouped once, each group a region at every roll
    def on_level(cen, k):
        lw, lh, sx, sy = level[k]
        return (cen[:, 1] + 0.5) / sy - 0.5 - (h - 1) / 2, (cen[:, 0] + 0.5) / sx - 0.5 - (w - 1) / 2

    labels = {}
    for k in level:
        rr, cc = on_level(centres[j == k], k)
        labels[k] = _groups(np.rint(rr), np.rint(cc), VERIFY_RADIUS)
    specs = []  # regions to score: (roll, level, r0, r1, c0, c1), inclusive window top-left ranges
    for a in angles:
        a = float(a)
        M = cv2.getRotationMatrix2D(centre, a, 1.0)
        if a != 0.0:
            img = cv2.warpAffine(g32, M, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            cr = centres @ M[:, :2].T + M[:, 2]  # the hit centres in the rotated image
        else:
            img, cr = g32, centres
        rolled[a] = (img, cv2.getRotationMatrix2D(centre, -a, 1.0), cv2.integral(img, sdepth=cv2.CV_64F))
        for k, (lw, lh, sx, sy) in level.items():
            rr, cc = on_level(cr[j == k], k)
            specs += [(a, k, *reg) for reg in _regions(rr, cc, labels[k], VERIFY_RADIUS, lh - h, lw - w)]
    out_b, out_s = [], []
    for step in range(CLIMB_STEPS + 1):
        if not specs:
            break
        climb = []
        for (a, k, r0, r1, c0, c1), sc in zip(specs, _score_regions(model, specs, rolled, level)):
            lw, lh, sx, sy = level[k]
            lr, lc = _local_maxima(sc, threshold)
            if len(lr):
                bx = np.stack([(c0 + lc) * sx, (r0 + lr) * sy, np.full(len(lr), w * sx), np.full(len(lr), h * sy)],
                              axis=1)
                if a != 0.0:  # box centres back to the image
                    bx = boxes_moved(bx, rolled[a][1])
                out_b.append(bx)
                out_s.append(sc[lr, lc])
            # the region's best window on its edge, near the threshold: the best may lie beyond
            i, q = np.unravel_index(int(np.argmax(sc)), sc.shape)
            R, C = r0 + i, c0 + q
            edge = (i == 0 and R > 0) or (i == sc.shape[0] - 1 and R < lh - h) or (q == 0 and C > 0) \
                or (q == sc.shape[1] - 1 and C < lw - w)
            if edge and sc[i, q] >= threshold - CLIMB_MARGIN:
                climb.append((a, k, max(R - 1, 0), min(R + 1, lh - h), max(C - 1, 0), min(C + 1, lw - w)))
        specs = climb
    if not out_b:
        return np.zeros((0, 4)), np.zeros(0)
    return np.concatenate(out_b), np.concatenate(out_s)
