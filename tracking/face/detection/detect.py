"""Face detection with an eigenface model: a scale pyramid of score maps, then non-maximum suppression.

For each pyramid level the image is shrunk (area averaging) so that faces of one size fill the
model's ``h x w`` window, the windows of the level are scored at once (:func:`score_map`:
correlations of the image and of its Laplacian with the eigenfaces, the mean faces, the
nuisance basis and the mask give every window's face-space coordinates, residuals and contrast;
:mod:`tracking.face.detection.eigenfaces` explains why that is exact), and the local maxima that reach the
threshold become candidate boxes. By default (:func:`detect`) the model's first-stage cascade
(:mod:`tracking.face.detection.cascade`, an MB-LBP cascade distilled from the model) scans the upright image
in one OpenCV call and the model scores only the windows near its hits, at every roll
(:mod:`tracking.face.detection.staged`); without one (another model, or ``stride`` given) a grid of step 2
is scored (direct convolutions) and its local maxima down to :data:`COARSE_MARGIN` under the
threshold are refined to the best window within a pixel (:func:`window_stats_at`: those windows
gathered); ``stride=1`` scores every window (FFT correlations). Greedy non-maximum suppression
across all levels keeps the best of overlapping boxes.

The threshold is the model's, calibrated when the model was built on face-free images (see
:func:`tracking.face.detection.train.calibrate_threshold`), unless one is given.

Boxes are ``(x, y, w, h)`` in pixels of the input image with OpenCV's ``Rect`` convention: the box
covers ``x <= u < x + w`` where pixel column ``j`` spans ``[j, j + 1)`` (so a box's centre in
pixel-centre coordinates is ``(x + w / 2 - 0.5, y + h / 2 - 0.5)``). A box is the model's window:
for the shipped model, a face crop aligned like scikit-image's ``lfw_subset`` faces (eyes about a
third of the way down, mouth about 70 %, see :data:`tracking.face.detection.train.CROP_LANDMARKS`).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from capture.errors import InputError, ShapeError
from tracking.face.detection.cascade import LBPCascade
from tracking.face.detection.eigenfaces import EigenfaceModel
from tracking.face.detection.modelfile import load_default
from tracking.face.detection.pixels import as_grey
from tracking.face.detection.pyramid import _local_maxima, boxes_moved, pyramid_levels, pyramid_scales
from tracking.face.detection.staged import _near_regions, resolve_first_stage, staged_candidates
from tracking.face.detection.windows import _prepared, _scores_at, score_map

__all__ = [
    "Detection",
    "pyramid_scales",
    "pyramid_levels",
    "candidates",
    "halve",
    "box_iou",
    "match_detections",
    "non_max_suppression",
    "detect",
    "DEFAULT_ANGLES",
    "COARSE_MARGIN",
]

#: How far under the threshold the local maxima of the stride-2 grid are refined (score units),
#: :func:`detect`'s default scan: deep enough that the refined windows are nearly those the
#: every-window scan finds (2026-12-21, ed89c6b, every frame on its own: the issue-bar face takes 298 of
#: 360 against 300, the tests' short takes 81 of 90 as it; 5 found 280 and 79, 9 299 and 81 at
#: twice the time, since under the verifier's gate the grid has many more maxima; the bench's
#: 640 x 480 frames the same heads as every window), at about half its time or less.
COARSE_MARGIN = 7.0

#: In-plane rotations :func:`detect` searches by default, degrees: heads rolled (or seen rolled,
#: as a turned and tilted head is) by up to about 15 degrees either way.
DEFAULT_ANGLES = (-10.0, 0.0, 10.0)



@dataclass(frozen=True)
class Detection:
    """One detected face.

    Attributes
    ----------
    box : (x, y, w, h) float, pixels (OpenCV ``Rect`` convention, see the module docstring)
    score : float
        The model's score of the window (higher is more face-like).
    tracked : bool
        Kept below the detection threshold because a face was found near it in the previous
        frame (:func:`tracking.face.detection.follow.follow_faces`); False for every detection of
        :func:`detect`.
    """

    box: tuple[float, float, float, float]
    score: float
    tracked: bool = False

    @property
    def centre(self) -> tuple[float, float]:
        """Box centre (u, v) in pixel-centre coordinates (pixel (row i, column j) is at (j, i))."""
        x, y, w, h = self.box
        return (x + w / 2 - 0.5, y + h / 2 - 0.5)

    def to_dict(self) -> dict:
        """``{"box": [x, y, w, h], "score": s}`` with plain floats (JSON-able), and
        ``"tracked": true`` for a tracked detection."""
        d = {"box": [round(float(v), 2) for v in self.box], "score": round(float(self.score), 5)}
        if self.tracked:
            d["tracked"] = True
        return d


def _refine(model: EigenfaceModel, level: np.ndarray, r: np.ndarray, c: np.ndarray, step: int, prepared=None):
    """The windows within ``step - 1`` pixels of coarse-grid candidates, scored like
    :func:`score_map` (:func:`window_stats_at`, each window once); the best of each candidate's."""
    h, w = model.patch_shape
    H, W = level.shape
    offs = np.arange(-(step - 1), step)
    dr, dc = np.meshgrid(offs, offs, indexing="ij")
    rr = np.clip(r[:, None] + dr.ravel()[None], 0, H - h)
    cc = np.clip(c[:, None] + dc.ravel()[None], 0, W - w)
    key = rr.ravel() * (W - w + 1) + cc.ravel()
    uniq, inv = np.unique(key, return_inverse=True)  # neighbouring candidates share windows
    prepared = _prepared(model, level) if prepared is None else prepared()
    sc = _scores_at(model, prepared, uniq // (W - w + 1), uniq % (W - w + 1))[inv].reshape(rr.shape)
    best = np.argmax(sc, axis=1)
    k = np.arange(len(r))
    return rr[k, best], cc[k, best], sc[k, best]


def candidates(
    image,
    model: EigenfaceModel,
    threshold: float,
    *,
    min_size: float = 40.0,
    max_size: float | None = None,
    scale_step: float = 1.15,
    stride: int = 2,
    coarse_margin: float = COARSE_MARGIN,
    angles: Sequence[float] = (0.0,),
    cascade: bool = False,
    near: tuple | None = None,
    first_stage: LBPCascade | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """All local-maximum windows of the pyramid that score at least ``threshold`` (before NMS).

    With ``stride`` 2 every level is first scored on a grid of step 2 (direct convolutions);
    local maxima there within ``coarse_margin`` of the threshold are refined to the best window
    within a pixel, scored as :func:`score_map` scores it (:func:`window_stats_at`). A model with a
    :attr:`~EigenfaceModel.prefilter` can be scanned on that grid by the prefilter instead
    (``cascade=True``), at half resolution (:func:`halve`): each of its local maxima above its
    own threshold is refined to the best full-model window within 2 pixels (``coarse_margin``
    is unused).
    With ``stride`` 1 every window is scored by the full model (FFT correlations), prefilter or
    not.

    Parameters
    ----------
    image : (H, W) grey or (H, W, 3|4) BGR(A) image (see :func:`~tracking.face.detection.pixels.as_grey`)
    model : EigenfaceModel
    threshold : float
        Score threshold (``-inf`` keeps every local maximum).
    min_size, max_size, scale_step
        See :func:`pyramid_scales`.
    stride : {1, 2}
    coarse_margin : float, score units (default :data:`COARSE_MARGIN`)
    cascade : bool
        Scan with the model's prefilter (stride 2 only). Measured with the shipped model (see
        BENCHMARKS.md, 2026-12-21, ed89c6b): the bench frames' recall of the full scan at about 60 % of the
        stride-2 scan's time, but it misses the face in skimage's astronaut photo (the prefilter
        scores it under its threshold; only 1.5 units lower, where it is slower than the full
        scan, finds it): off by default.
    angles : sequence of float, degrees
        In-plane rotations searched: the image is also scanned rotated about its centre by each
        angle (counter-clockwise), for heads rolled that way; boxes are mapped back (their
        centre rotated back, their size kept).
    near : (boxes, near_threshold, centre_tol, size_tol), optional
        Also every window near one of ``boxes`` ((M, 4) float, x, y, w, h pixels), scored
        whatever the grid, down to ``near_threshold``: the local maxima among the windows whose
        box centre is within ``centre_tol`` of a box's width of its centre and whose width is
        within a factor ``size_tol`` of its width (what :func:`tracking.face.detection.follow.follow_step`
        looks for near a face it follows; :func:`tracking.face.detection.follow.follow_faces` scans the
        rest of the frame at the threshold only).
    first_stage : LBPCascade, optional
        Scan with this MB-LBP cascade instead (:func:`tracking.face.detection.staged.staged_candidates`:
        one OpenCV scan of the upright image, the model scoring only the windows near its hits,
        at every roll in ``angles``); ``stride``, ``coarse_margin`` and ``cascade`` are then
        unused (``near`` still scores every window near its boxes). Its window must be the
        model's.

    Returns
    -------
    boxes : (N, 4) float64, (x, y, w, h) pixels
    scores : (N,) float64
    """
    if first_stage is not None and tuple(first_stage.window) != tuple(model.patch_shape):
        raise InputError(f"first_stage: its window {first_stage.window} is not the model's {model.patch_shape}")
    if cascade and model.prefilter is None:
        raise InputError("cascade: this eigenface model has no prefilter; rebuild it with `markerless train-eigenfaces`")
    grey = as_grey(image, name="image")
    if not np.all(np.isfinite(grey)):
        raise InputError("image: contains NaN or infinite values; give a finite image")
    H, W = grey.shape
    centre = ((W - 1) / 2.0, (H - 1) / 2.0)
    if near is not None:
        nb, nthr, ctol, stol = near
        nb = np.asarray(nb, dtype=np.float64).reshape(-1, 4)
        if not (np.all(np.isfinite(nb)) and np.all(nb[:, 2] > 0) and math.isfinite(float(nthr)) and ctol > 0
                and stol >= 1):
            raise InputError("near: expected finite boxes of positive width, a finite threshold, centre_tol > 0 "
                             "and size_tol >= 1")
        near_c = nb[:, :2] + nb[:, 2:] / 2 - 0.5  # pixel-centre coordinates of the box centres
    if first_stage is not None:
        for a in angles:
            if not math.isfinite(float(a)):
                raise InputError(f"angles: expected finite degrees, got {a}")
        return staged_candidates(grey, model, first_stage.opencv(), threshold, min_size=min_size, max_size=max_size,
                                 scale_step=scale_step, angles=angles, near=None if near is None else (nb, *near[1:]))
    out_b, out_s = [], []
    for a in angles:
        a = float(a)
        if not math.isfinite(a):
            raise InputError(f"angles: expected finite degrees, got {a}")
        g = grey
        if a != 0.0:
            M = cv2.getRotationMatrix2D(centre, a, 1.0)
            g = cv2.warpAffine(grey, M, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        near_a = None
        if near is not None and len(nb):
            c = near_c if a == 0.0 else near_c @ M[:, :2].T + M[:, 2]  # where the boxes are in the rotated image
            near_a = (c + 0.5, nb[:, 2], float(nthr), float(ctol), float(stol))
        b, sc = _candidates_upright(g, model, threshold, min_size, max_size, scale_step, stride, coarse_margin,
                                    cascade, near_a)
        if a != 0.0 and len(b):
            b = boxes_moved(b, cv2.getRotationMatrix2D(centre, -a, 1.0))
        out_b.append(b)
        out_s.append(sc)
    if not out_b:
        return np.zeros((0, 4)), np.zeros(0)
    return np.concatenate(out_b), np.concatenate(out_s)


def halve(images) -> np.ndarray:
    """Images at half resolution: the means of 2 x 2 pixel blocks (an odd last row or column is dropped).

    Parameters
    ----------
    images : (..., H, W) float grey values

    Returns
    -------
    (..., H // 2, W // 2) float64; pixel (i, j) is the mean of pixels (2i..2i+1, 2j..2j+1)
    """
    a = np.asarray(images, dtype=np.float64)
    H, W = a.shape[-2] // 2, a.shape[-1] // 2
    a = a[..., : 2 * H, : 2 * W]
    return a.reshape(*a.shape[:-2], H, 2, W, 2).mean(axis=(-3, -1))


def _prefiltered(model: EigenfaceModel, level: np.ndarray):
    """Cascade: local maxima of the prefilter's score at half resolution that pass its threshold,
    each refined to the best full-model window within 2 pixels of it; None when the level is too
    small for the prefilter."""
    pf = model.prefilter
    half = halve(level)
    if half.shape[0] < pf.patch_shape[0] or half.shape[1] < pf.patch_shape[1]:
        return None
    rr, cc = _local_maxima(score_map(pf, half, backend="fft"), pf.threshold)
    if len(rr) == 0:
        return rr, cc, np.zeros(0)
    # +-2 pixels, not 1: the prefilter's maximum is often a pixel or two from the full model's
    # (measured on 630 frames of synthetic face takes: +-1 found 0.748 of the faces, +-2 0.792,
    # and the full model's stride-2 scan 0.765)
    return _refine(model, level.astype(np.float64), 2 * rr, 2 * cc, 3)


def _near_level(model: EigenfaceModel, level: np.ndarray, sx: float, sy: float, near: tuple, prepared):
    """The local-maximum windows of a level near the given boxes (see :func:`candidates`' ``near``):
    rows, columns and scores of those at or above its threshold, every window there scored.

    ``near`` is (centres (M, 2) box-convention x, y in the scanned image's pixels, widths (M,),
    threshold, centre_tol, size_tol); ``sx``, ``sy``: image pixels per level pixel; ``prepared``:
    a function giving :func:`~tracking.face.detection.windows._prepared` of the level (computed once per level).
    """
    centres, widths, thr, ctol, stol = near
    h, w = model.patch_shape
    lh, lw = level.shape
    empty = (np.zeros(0, np.intp), np.zeros(0, np.intp), np.zeros(0))
    found = {}
    regions = _near_regions(np.asarray(centres, np.float64), np.asarray(widths, np.float64), ctol, stol,
                            np.array([[sx, sy]]), np.array([lh - h]), np.array([lw - w]), (h, w))
    for _, r0, r1, c0, c1 in regions.tolist():
        rr, cc = np.mgrid[r0 : r1 + 1, c0 : c1 + 1]
        sc = _scores_at(model, prepared(), rr.ravel(), cc.ravel()).reshape(rr.shape)
        lr, lc = _local_maxima(sc, thr)
        for a, b_ in zip(lr, lc):
            found[(r0 + int(a), c0 + int(b_))] = float(sc[a, b_])
    if not found:
        return empty
    keys = list(found)
    return (np.array([k[0] for k in keys], np.intp), np.array([k[1] for k in keys], np.intp),
            np.array([found[k] for k in keys]))


def _candidates_upright(grey, model, threshold, min_size, max_size, scale_step, stride, coarse_margin, cascade,
                        near=None):
    """:func:`candidates` without rotations (``near`` with centres in this image, see :func:`_near_level`)."""
    if int(stride) not in (1, 2):
        raise InputError(f"stride: expected 1 or 2, got {stride}")
    stride = int(stride)
    H, W = grey.shape
    h, w = model.patch_shape
    boxes, scores = [], []
    for level in pyramid_levels(grey, model.patch_shape, min_size=min_size, max_size=max_size, scale_step=scale_step):
        lh, lw = level.shape
        prepared = functools.cache(lambda level=level: _prepared(model, level))  # once per level, when needed
        found = _prefiltered(model, level) if cascade and stride == 2 else None
        if found is not None:
            r, c, sc = found
        elif stride == 1:
            sm = score_map(model, level, stride=1)
            r, c = _local_maxima(sm, threshold)
            sc = sm[r, c]
        else:
            sm = score_map(model, level, stride=stride)
            r, c = _local_maxima(sm, threshold - coarse_margin)
            if len(r):
                r, c, sc = _refine(model, level, r * stride, c * stride, stride, prepared)
            else:
                sc = np.zeros(0)
        keep = sc >= threshold
        r, c, sc = r[keep], c[keep], sc[keep]
        sx, sy = W / lw, H / lh  # image pixels per level pixel
        if near is not None:
            nr, nc, ns = _near_level(model, level, sx, sy, near, prepared)
            if len(nr):  # the windows near the boxes, less those the scan already has
                seen = set(zip(r.tolist(), c.tolist()))
                new = np.array([(a, b_) not in seen for a, b_ in zip(nr.tolist(), nc.tolist())], bool)
                r, c, sc = np.concatenate([r, nr[new]]), np.concatenate([c, nc[new]]), np.concatenate([sc, ns[new]])
        if len(r) == 0:
            continue
        b = np.stack([c * sx, r * sy, np.full(len(r), w * sx), np.full(len(r), h * sy)], axis=1)
        boxes.append(b)
        scores.append(sc)
    if not boxes:
        return np.zeros((0, 4)), np.zeros(0)
    return np.concatenate(boxes), np.concatenate(scores)


def box_iou(a, b) -> np.ndarray:
    """Intersection over union of two sets of boxes.

    Parameters
    ----------
    a : (N, 4) float64, (x, y, w, h)
    b : (M, 4) float64

    Returns
    -------
    iou : (N, M) float64
    """
    a = np.asarray(a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 4)
    ix = np.clip(np.minimum(a[:, None, 0] + a[:, None, 2], b[None, :, 0] + b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0]), 0, None)
    iy = np.clip(np.minimum(a[:, None, 1] + a[:, None, 3], b[None, :, 1] + b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1]), 0, None)
    inter = ix * iy
    union = (a[:, 2] * a[:, 3])[:, None] + (b[:, 2] * b[:, 3])[None, :] - inter
    return inter / np.maximum(union, 1e-12)


def match_detections(
    boxes,
    truth,
    *,
    centre_tol: float = 0.10,
    size_range: tuple[float, float] = (0.7, 1.4),
) -> tuple[np.ndarray, np.ndarray]:
    """Which true faces are found, and which detections are false positives.

    A detection finds a face when its centre is within ``centre_tol`` face widths of the face
    box's centre and its width is within ``size_range`` times the face box's; each face is found
    by at most one detection (the first in order, so pass detections best first). Every detection
    that finds no face is a false positive.

    Parameters
    ----------
    boxes : (N, 4) float64, (x, y, w, h) detections, best first
    truth : (F, 4) float64, (x, y, w, h) true face boxes

    Returns
    -------
    found : (F,) bool
    false_positive : (N,) bool
    """
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    t = np.asarray(truth, dtype=np.float64).reshape(-1, 4)
    found = np.zeros(len(t), bool)
    fp = np.ones(len(b), bool)
    if len(b) == 0 or len(t) == 0:
        return found, fp
    cb = b[:, :2] + b[:, 2:] / 2
    ct = t[:, :2] + t[:, 2:] / 2
    dist = np.linalg.norm(cb[:, None, :] - ct[None, :, :], axis=2) / t[None, :, 2]
    ratio = b[:, None, 2] / t[None, :, 2]
    ok = (dist <= centre_tol) & (ratio >= size_range[0]) & (ratio <= size_range[1])
    for i in range(len(b)):
        cand = np.flatnonzero(ok[i] & ~found)
        if len(cand):
            found[cand[np.argmin(dist[i, cand])]] = True
            fp[i] = False
    return found, fp


def non_max_suppression(boxes, scores, *, iou: float = 0.3, containment: float = 0.6, max_size_ratio: float = 2.5) -> np.ndarray:
    """Greedy non-maximum suppression.

    A box is dropped when a better-scoring kept box overlaps it with IoU above ``iou``, or, if
    their widths differ by at most ``max_size_ratio``, covers more than ``containment`` of the
    smaller of the two (a window on part of a face, or a face inside a slightly larger window;
    a much larger window does not hide the faces inside it).

    Parameters
    ----------
    boxes : (N, 4) float64, (x, y, w, h)
    scores : (N,) float64
    iou, containment : float in [0, 1]
    max_size_ratio : float >= 1

    Returns
    -------
    keep : (M,) int64, indices into ``boxes``, best score first
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    if len(boxes) != len(scores):
        raise ShapeError(f"non_max_suppression: {len(boxes)} boxes but {len(scores)} scores")
    order = np.argsort(-scores, kind="stable")
    order = order[np.isfinite(scores[order])]
    keep: list[int] = []
    alive = np.ones(len(order), bool)
    b = boxes[order]
    area = b[:, 2] * b[:, 3]
    for i in range(len(order)):
        if not alive[i]:
            continue
        keep.append(int(order[i]))
        rest = np.nonzero(alive[i + 1 :])[0] + i + 1
        if len(rest) == 0:
            break
        ix = np.clip(np.minimum(b[i, 0] + b[i, 2], b[rest, 0] + b[rest, 2]) - np.maximum(b[i, 0], b[rest, 0]), 0, None)
        iy = np.clip(np.minimum(b[i, 1] + b[i, 3], b[rest, 1] + b[rest, 3]) - np.maximum(b[i, 1], b[rest, 1]), 0, None)
        inter = ix * iy
        u = inter / (area[i] + area[rest] - inter)
        c = inter / np.minimum(area[i], area[rest])
        ratio = np.maximum(b[i, 2], b[rest, 2]) / np.minimum(b[i, 2], b[rest, 2])
        alive[rest[(u > iou) | ((c > containment) & (ratio <= max_size_ratio))]] = False
    return np.array(keep, dtype=np.int64)


def detect(
    image,
    model: EigenfaceModel | None = None,
    *,
    threshold: float | None = None,
    min_size: float = 40.0,
    max_size: float | None = None,
    scale_step: float = 1.15,
    nms_iou: float = 0.3,
    max_detections: int | None = None,
    stride: int | None = None,
    angles: Sequence[float] = DEFAULT_ANGLES,
    cascade: bool = False,
    first_stage: LBPCascade | str | None = "auto",
) -> list[Detection]:
    """Find faces in an image.

    Parameters
    ----------
    image : (H, W) grey, (H, W, 3) BGR or (H, W, 4) BGRA image; uint8, uint16 or float
    model : EigenfaceModel, optional
        Default :func:`~tracking.face.detection.modelfile.load_default`.
    threshold : float, optional
        Score threshold; default the model's (calibrated on face-free images when it was built, plus
        :data:`tracking.face.detection.train.THRESHOLD_MARGIN` for the shipped one).
    min_size, max_size : float, pixels
        Smallest and largest face box width searched (default largest: the image's shorter side).
    scale_step : float > 1
        Ratio between the face sizes of neighbouring pyramid levels.
    nms_iou : float
        Overlap above which the weaker of two boxes is dropped (see :func:`non_max_suppression`).
    max_detections : int, optional
        Keep at most this many (the best).
    stride : {1, 2}, optional
        Grid of the first pass when there is no first stage (see :func:`candidates`); giving
        it turns the ``"auto"`` first stage off. Default 2: a stride-2 grid scored by
        direct convolutions, its local maxima down to :data:`COARSE_MARGIN` under the threshold
        refined to the best window within a pixel: nearly the windows the every-window scan
        finds (the issue-bar face takes every frame alone: 298 of 360 faces against 300), in
        about half its time on 640 x 480 frames (BENCHMARKS.md, 2026-12-21, ed89c6b). 1: every window (FFT
        correlations, what the threshold is calibrated on).
    angles : sequence of float, degrees
        In-plane rotations searched (see :func:`candidates`); the shipped model's threshold is
        calibrated with the default :data:`DEFAULT_ANGLES`, and ``(0,)`` is three times faster.
    cascade : bool
        Scan with the model's prefilter first (see :func:`candidates`).
    first_stage : LBPCascade, "auto" or None
        Scan with this MB-LBP cascade first (see :func:`candidates` and
        :mod:`tracking.face.detection.staged`). ``"auto"`` (the default): the shipped cascade
        (:func:`tracking.face.detection.cascadefile.load_default_first_stage`) when ``model`` is the one it
        was trained on and neither ``stride`` nor ``cascade`` is given, else none. None: no
        first stage.

    Returns
    -------
    detections : list of Detection, best score first (empty when the image is smaller than the
        smallest face searched, or holds no face)

    Raises
    ------
    ShapeError
        An empty image, or one with an unsupported number of channels.
    InputError
        A non-finite image, or a model without a calibrated threshold and none given.
    """
    model = load_default() if model is None else model
    grey = as_grey(image, name="image")
    thr = model.threshold if threshold is None else float(threshold)
    if math.isnan(thr):
        raise InputError("detect: the model has no calibrated threshold; pass threshold= or calibrate the model")
    first_stage = resolve_first_stage(first_stage, model, scan_named=stride is not None or cascade)
    if stride is None:
        stride = 2
    boxes, scores = candidates(grey, model, thr, min_size=min_size, max_size=max_size, scale_step=scale_step, stride=stride,
                               angles=angles, cascade=cascade, first_stage=first_stage)
    keep = non_max_suppression(boxes, scores, iou=nms_iou)
    if max_detections is not None:
        keep = keep[: int(max_detections)]
    return [Detection(tuple(float(v) for v in boxes[k]), float(scores[k])) for k in keep]
