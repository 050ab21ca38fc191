"""Building eigenface models: the data splits, fitting, threshold calibration.

The shipped default model (:func:`tracking.face.eigenfaces.load_default`) is made by
:func:`train_default` from

- scikit-image's ``data.lfw_subset()`` faces 0-69 (:func:`lfw_training_faces`), and
- any extra aligned face crops the caller gives; ``markerless train-eigenfaces`` passes rendered
  Candide-3 faces (:mod:`markerless.faces_training`; rendering lives on the application side
  because ``tracking`` does not import ``markerless``).

``lfw_subset`` faces 70-99 and its 100 non-faces are the *evaluation split*
(:func:`lfw_evaluation_split`): never used to fit a model or set a threshold. The detection
threshold is calibrated on windows of face-free images (:func:`negative_images`: scikit-image
sample images without people, plus whatever face-free images the caller adds).

The crop geometry (:data:`CROP_LANDMARKS`, :func:`crop_face`, :func:`crop_box`, ...) lives in
:mod:`tracking.face.crops` and is re-exported here.
"""

from __future__ import annotations

import functools
import math
import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

import cv2
import numpy as np
from scipy.stats import rankdata

from capture.errors import InputError, ShapeError
from tracking.face.detect import (
    DEFAULT_ANGLES,
    candidates,
    halve,
    match_detections,
    non_max_suppression,
    pyramid_levels,
)
from tracking.face.windows import window_stats
from tracking.face.crops import (  # noqa: F401  (re-exported: the crop geometry's old home)
    CROP_LANDMARKS,
    FACE_MASK_AXES,
    FACE_MASK_CENTRE,
    PATCH_SHAPE,
    box_from_landmarks,
    crop_box,
    crop_face,
    crop_transform,
    face_mask,
    mirror_crops,
)
from tracking.face.eigenfaces import DEFAULT_MODEL_PATH, EigenfaceModel, FeatureWeights, as_crops, as_grey

__all__ = [
    "PATCH_SHAPE",
    "THRESHOLD_MARGIN",
    "CROP_LANDMARKS",
    "FACE_MASK_CENTRE",
    "FACE_MASK_AXES",
    "face_mask",
    "LFW_TRAIN",
    "LFW_EVAL_FACES",
    "LFW_EVAL_NONFACES",
    "NEGATIVE_IMAGE_NAMES",
    "lfw_training_faces",
    "lfw_evaluation_split",
    "crop_transform",
    "crop_face",
    "crop_box",
    "box_from_landmarks",
    "mirror_crops",
    "negative_images",
    "roc_auc",
    "evaluate_lfw",
    "calibrate_threshold",
    "jitter_crops",
    "fit_weights",
    "fit_model",
    "fit_prefilter",
    "train_default",
    "training_faces",
    "DETECT_SETTINGS",
    "MATCH",
]


LFW_TRAIN = range(0, 70)
LFW_EVAL_FACES = range(70, 100)
LFW_EVAL_NONFACES = range(100, 200)

#: scikit-image sample images (shipped in its wheel) that show no human face.
NEGATIVE_IMAGE_NAMES = (
    "brick", "grass", "gravel", "coffee", "coins", "rocket", "motorcycle_left", "hubble_deep_field",
    "page", "text", "moon", "horse", "retina", "cell", "clock", "ihc", "logo", "microaneurysms",
    "chelsea", "color", "chessboard_GRAY", "motorcycle_right",
)

#: Pyramid settings the default model's threshold is calibrated for (and detection defaults to).
DETECT_SETTINGS = {"min_size": 40.0, "scale_step": 1.15, "angles": DEFAULT_ANGLES}
#: When a detection counts as finding a known face during calibration (a false positive
#: otherwise): centre within 25 % of the face width, width 0.7-1.4 times the face's
#: (:func:`tracking.face.detect.match_detections`).
MATCH = {"centre_tol": 0.25, "size_range": (0.7, 1.4)}
#: Score units :func:`train_default` adds to the threshold :func:`calibrate_threshold` gives (at
#: 0.05 false positives per 320 x 240 frame of its calibration images). Chosen with the follower
#: (:data:`tracking.face.follow.TRACK_MARGIN`) on the synthetic "validation 2" and "validation 3"
#: face takes (BENCHMARKS.md, session 13): the calibrated threshold gave 0.10 false positives per
#: frame there (posters whose two dark patches stay face-like for a whole take); 1.75 over it,
#: 0.003 (every frame alone: recall 0.944 -> 0.886), and followed in video the recall is kept
#: (0.990).
THRESHOLD_MARGIN = 1.75


# ----------------------------------------------------------------------------------------------
# data


@functools.lru_cache(maxsize=1)
def _lfw() -> np.ndarray:
    from skimage import data

    a = np.asarray(data.lfw_subset(), dtype=np.float64)
    if a.shape != (200, 25, 25):
        raise ShapeError(f"skimage.data.lfw_subset(): expected (200, 25, 25), got {a.shape}")
    if a.max() > 1.5:  # older scikit-image returned uint8
        a = a / 255.0
    a.setflags(write=False)
    return a


def lfw_training_faces() -> np.ndarray:
    """``lfw_subset`` faces 0-69, the only LFW images any model is fitted on.

    Returns
    -------
    faces : (70, 25, 25) float64 grey values in [0, 1]
    """
    return _lfw()[LFW_TRAIN.start : LFW_TRAIN.stop].copy()


def lfw_evaluation_split() -> tuple[np.ndarray, np.ndarray]:
    """The held-out evaluation split of ``lfw_subset``: faces 70-99 and the 100 non-faces.

    Returns
    -------
    faces : (30, 25, 25) float64
    nonfaces : (100, 25, 25) float64
    """
    a = _lfw()
    return a[70:100].copy(), a[100:200].copy()


@functools.lru_cache(maxsize=1)
def _negative_images() -> tuple[np.ndarray, ...]:
    from skimage import data

    out = []
    for name in NEGATIVE_IMAGE_NAMES:
        f = getattr(data, name, None)
        if f is None:
            continue
        try:
            im = np.asarray(f())
        except Exception:  # an image this scikit-image cannot load without a download
            continue
        if im.ndim == 3:
            im = im[:, :, :3][:, :, ::-1]  # RGB -> BGR
        g = as_grey(im if im.dtype != np.bool_ else im.astype(np.uint8) * 255)
        if g.max() > 1.5:
            g = g / g.max()
        g.setflags(write=False)
        out.append(g)
    return tuple(out)


def negative_images() -> list[np.ndarray]:
    """Face-free scikit-image sample images (:data:`NEGATIVE_IMAGE_NAMES`) for calibration.

    Returns
    -------
    images : list of (H, W) float32 grey images in [0, 1]
    """
    return list(_negative_images())



# ----------------------------------------------------------------------------------------------
# evaluation and calibration


def roc_auc(positive_scores, negative_scores) -> float:
    """Area under the ROC curve: P(score of a positive > score of a negative), ties count half.

    Parameters
    ----------
    positive_scores : (P,) float64
    negative_scores : (Q,) float64
        NaN scores count as the lowest possible.

    Returns
    -------
    auc : float in [0, 1]
    """
    p = np.nan_to_num(np.asarray(positive_scores, dtype=np.float64).ravel(), nan=-np.inf)
    n = np.nan_to_num(np.asarray(negative_scores, dtype=np.float64).ravel(), nan=-np.inf)
    if len(p) == 0 or len(n) == 0:
        raise InputError("roc_auc: need at least one positive and one negative score")
    r = rankdata(np.concatenate([p, n]))
    return float((r[: len(p)].sum() - len(p) * (len(p) + 1) / 2) / (len(p) * len(n)))


def evaluate_lfw(model: EigenfaceModel) -> dict:
    """Scores of the held-out ``lfw_subset`` split (faces 70-99 against the 100 non-faces).

    Returns
    -------
    dict
        ``auc``; with a calibrated threshold also ``recall`` (faces at or above it) and
        ``false_positive_rate`` (non-faces at or above it).
    """
    faces, nonfaces = lfw_evaluation_split()
    sp = model.score(faces)
    sn = model.score(nonfaces)
    out = {"auc": roc_auc(sp, sn), "n_faces": len(sp), "n_nonfaces": len(sn)}
    if math.isfinite(model.threshold):
        out["recall"] = float(np.mean(sp >= model.threshold))
        out["false_positive_rate"] = float(np.mean(sn >= model.threshold))
    return out


def _scene(item, i: int) -> tuple[np.ndarray, np.ndarray]:
    """An image, or an (image, face boxes (F, 4)) pair, as (grey, boxes)."""
    if isinstance(item, tuple):
        if len(item) != 2:
            raise InputError(f"images[{i}]: expected an image or an (image, face_boxes) pair")
        boxes = np.asarray(item[1], dtype=np.float64).reshape(-1, 4)
        return as_grey(item[0], name=f"images[{i}]"), boxes
    return as_grey(item, name=f"images[{i}]"), np.zeros((0, 4))


def calibrate_threshold(
    model: EigenfaceModel,
    images: Sequence,
    *,
    false_positives_per_frame: float = 0.05,
    frame_pixels: int = 320 * 240,
    min_size: float = DETECT_SETTINGS["min_size"],
    scale_step: float = DETECT_SETTINGS["scale_step"],
    angles: Sequence[float] = DETECT_SETTINGS["angles"],
    margin: float = 0.0,
) -> tuple[float, dict]:
    """A detection threshold from images whose faces (if any) are known.

    Every image is scanned like :func:`tracking.face.detect.detect` does (same pyramid, same
    non-maximum suppression, but every window scored) with no threshold; detections that do not
    find a known face (:data:`MATCH`) are false positives. The threshold is set just
    above the ``n + 1``-th best false positive over all images, where ``n`` is the number allowed:
    ``false_positives_per_frame`` times the number of ``frame_pixels``-sized frames the images add
    up to (rounded down; 0 means "none at all on these images").

    Parameters
    ----------
    model : EigenfaceModel
    images : sequence of images (no faces) or (image, face_boxes (F, 4)) pairs
    false_positives_per_frame : float
    frame_pixels : int
    min_size, scale_step : pyramid settings (see :func:`tracking.face.detect.pyramid_scales`)
    angles : in-plane rotations searched, degrees (see :func:`tracking.face.detect.candidates`)
    margin : float
        Added to the threshold (score units).

    Returns
    -------
    threshold : float
    notes : dict (JSON-able): images, pixels, allowed false positives, the top false-positive
        scores, and the recall of the known faces at the threshold
    """
    if len(images) == 0:
        raise InputError("calibrate_threshold: no images given")
    fps, face_best = [], []
    pixels = 0
    for i, item in enumerate(images):
        g, truth = _scene(item, i)
        pixels += g.size
        # every window (stride 1): a superset of what detect()'s coarse-to-fine search can return
        boxes, scores = candidates(g, model, -np.inf, min_size=min_size, scale_step=scale_step, stride=1, angles=angles)
        keep = non_max_suppression(boxes, scores)
        _, fp = match_detections(boxes[keep], truth, **MATCH)
        fps.append(scores[keep][fp])
        for k in range(len(truth)):
            hit = np.flatnonzero(~match_detections(boxes[keep], truth[k : k + 1], **MATCH)[1])
            face_best.append(float(scores[keep][hit[0]]) if len(hit) else -np.inf)
    allt = np.sort(np.concatenate(fps))[::-1] if fps else np.zeros(0)
    n_allowed = int(math.floor(false_positives_per_frame * pixels / frame_pixels))
    if len(allt) == 0:
        thr = -np.inf
    else:
        thr = float(np.nextafter(allt[min(n_allowed, len(allt) - 1)], np.inf)) + margin
    notes = {
        "n_images": len(images),
        "n_faces": len(face_best),
        "megapixels": round(pixels / 1e6, 3),
        "false_positives_per_frame": false_positives_per_frame,
        "frame_pixels": frame_pixels,
        "allowed_false_positives": n_allowed,
        "top_false_positive_scores": [round(float(v), 5) for v in allt[:10]],
        "face_recall_at_threshold": round(float(np.mean(np.array(face_best) >= thr)), 4) if face_best else None,
        "min_size": min_size,
        "scale_step": scale_step,
        "angles": [float(a) for a in angles],
        "margin": margin,
    }
    return thr, notes


# ----------------------------------------------------------------------------------------------
# training


def jitter_crops(crops, copies: int = 2, seed: int = 0, *, shift_px: float = 1.0, scale: float = 0.08,
                 rotation_deg: float = 10.0) -> np.ndarray:
    """Randomly misaligned copies of aligned crops (the residual misalignment of a detection window).

    The defaults are what :func:`tracking.face.detect.detect` leaves: the nearest pyramid level is
    up to half a ``scale_step`` of 1.15 off (7.5 %), the nearest window up to half a pixel plus the
    landmarks' own spread, and the head may be rolled by 10 degrees.

    Parameters
    ----------
    crops : (N, h, w) float64
    copies : int, copies per crop
    seed : int
    shift_px, scale, rotation_deg : float, maximum shift (pixels), relative scale change and
        rotation (degrees), uniform

    Returns
    -------
    jittered : (N * copies, h, w) float64
    """
    c = as_crops(crops)
    N, h, w = c.shape
    rng = np.random.default_rng([int(seed), 0x717])
    out = []
    centre = ((w - 1) / 2.0, (h - 1) / 2.0)
    for p in c:
        for _ in range(int(copies)):
            M = cv2.getRotationMatrix2D(centre, float(rng.uniform(-rotation_deg, rotation_deg)), float(1 + rng.uniform(-scale, scale)))
            M[:, 2] += rng.uniform(-shift_px, shift_px, 2)
            out.append(cv2.warpAffine(p, M, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE))
    return np.stack(out) if out else np.zeros((0, h, w))


def _window_features(model: EigenfaceModel, level: np.ndarray, truth_level: np.ndarray | None = None):
    """Feature list over all windows of a level, and the mask of usable negative windows (not
    too flat, and not on a known face: centre within 10 % of its width, width within 0.8-1.25)."""
    y, r, yl, rl, e, ok = window_stats(model, level)
    if truth_level is not None and len(truth_level):
        h, w = model.patch_shape
        rr, cc = np.mgrid[0 : ok.shape[0], 0 : ok.shape[1]]
        for tx, ty, tw, th in truth_level:
            if 0.8 <= w / tw <= 1.25:
                d = np.hypot(cc + w / 2 - (tx + tw / 2), rr + h / 2 - (ty + th / 2)) / tw
                ok &= d > 0.10
    return model._features(y, r, yl, rl, e), ok


def _logistic_fit(Fp: np.ndarray, Fn: np.ndarray, l2: float, w0=None, Fq: np.ndarray | None = None,
                  q_share: float = 0.0) -> np.ndarray:
    """Class-balanced L2-regularised logistic regression on standardised features; returns (F + 1,).

    Positives weigh 1/2 in all, negatives ``Fn`` (1 - q_share) / 2 and negatives ``Fq`` q_share / 2."""
    from scipy.optimize import minimize

    if Fq is None or len(Fq) == 0:
        Fq, q_share = np.zeros((0, Fp.shape[1])), 0.0
    X = np.concatenate([Fp, Fn, Fq])
    t = np.concatenate([np.ones(len(Fp)), np.zeros(len(Fn) + len(Fq))])
    cw = np.concatenate([np.full(len(Fp), 0.5 / len(Fp)), np.full(len(Fn), 0.5 * (1 - q_share) / max(len(Fn), 1)),
                         np.full(len(Fq), 0.5 * q_share / max(len(Fq), 1))])
    Xb = np.concatenate([X, np.ones((len(X), 1))], axis=1)

    def f(wv):
        z = Xb @ wv
        loss = np.sum(cw * (np.logaddexp(0, -z) * t + np.logaddexp(0, z) * (1 - t)))
        p = 0.5 * (1 + np.tanh(0.5 * z))
        g = Xb.T @ (cw * (p - t))
        g[:-1] += l2 * wv[:-1]
        return loss + 0.5 * l2 * float(wv[:-1] @ wv[:-1]), g

    x0 = np.zeros(Xb.shape[1]) if w0 is None else w0
    return minimize(f, x0, jac=True, method="L-BFGS-B", options={"maxiter": 2000}).x


def fit_weights(
    model: EigenfaceModel,
    faces,
    mining_images: Sequence[np.ndarray],
    *,
    negative_crops=None,
    negative_share: float = 0.3,
    rounds: int = 4,
    jitter_copies: int = 2,
    samples_per_level: int = 150,
    mined_per_level: int = 300,
    max_negatives: int = 500_000,
    l2: float = 1e-4,
    min_size: float = DETECT_SETTINGS["min_size"],
    scale_step: float = DETECT_SETTINGS["scale_step"],
    seed: int = 0,
) -> tuple[EigenfaceModel, dict]:
    """Learn the feature weights of the score: faces against windows of face-free images.

    Logistic regression on the model's DIFS/DFFS features (:meth:`EigenfaceModel.features`,
    clipped to the range of the training faces and standardised), with bootstrapping (Sung &
    Poggio): it starts from random windows of the mining images, then ``rounds`` times adds the
    windows the current weights score above 0 (false positives) and refits.

    Parameters
    ----------
    model : EigenfaceModel (face spaces fitted)
    faces : (N, h, w) aligned face crops (jittered copies are added)
    mining_images : sequence of images without faces, or (image, face_boxes (F, 4)) pairs: windows
        on the known faces are not used, windows next to them (shifted, too big, too small) are
    negative_crops : (M, h, w) crops, optional
        Fixed negatives, e.g. windows on faces that are off-centre or of the wrong size ("near
        misses"), which teach the score where a face's window is; they weigh ``negative_share``
        of the negative class.
    negative_share : float in [0, 1)
    rounds, jitter_copies, samples_per_level, mined_per_level : int
    max_negatives : int
        Cap on the negatives kept (older ones are dropped at random; the newest round is kept).
    l2 : float, weight decay on the standardised weights
    min_size, scale_step : pyramid settings for the windows
    seed : int

    Returns
    -------
    model : EigenfaceModel with :attr:`~EigenfaceModel.weights` set (threshold still unset)
    notes : dict (JSON-able): counts per round
    """
    if len(mining_images) == 0:
        raise InputError("fit_weights: no mining images given")
    rng = np.random.default_rng([int(seed), 0xB007])
    X = as_crops(faces, model.patch_shape, name="faces")
    X = np.concatenate([X, jitter_crops(X, jitter_copies, seed)])
    Fp = model.features(X)
    Fp = Fp[np.all(np.isfinite(Fp), axis=1)]
    lo, hi = np.percentile(Fp, 0.5, axis=0), np.percentile(Fp, 99.5, axis=0)
    span = np.maximum(hi - lo, 1e-9)
    lo, hi = lo - 0.1 * span, hi + 0.1 * span

    levels = []
    for i, item in enumerate(mining_images):
        g, truth = _scene(item, i)
        for lv in pyramid_levels(g, model.patch_shape, min_size=min_size, scale_step=scale_step):
            sx, sy = lv.shape[1] / g.shape[1], lv.shape[0] / g.shape[0]
            levels.append((lv, truth * np.array([sx, sy, sx, sy])))
    neg = []
    for lv, tl in levels:
        feats, ok = _window_features(model, lv, tl)
        idx = np.flatnonzero(ok)
        idx = rng.choice(idx, min(len(idx), samples_per_level), replace=False) if len(idx) else idx
        neg.append(np.stack([f.ravel()[idx] for f in feats], axis=1).astype(np.float32))
    Fn = np.concatenate(neg)
    if len(Fn) > max_negatives:
        Fn = Fn[rng.choice(len(Fn), max_negatives, replace=False)]

    def clip(F):
        return np.clip(F, lo, hi)

    Fq = None
    if negative_crops is not None:
        Fq = model.features(as_crops(negative_crops, model.patch_shape, name="negative_crops"))
        Fq = clip(Fq[np.all(np.isfinite(Fq), axis=1)])

    notes = {"n_positive": int(len(Fp)), "n_mining_images": len(mining_images), "n_levels": len(levels), "rounds": []}
    w = None
    for rnd in range(int(rounds) + 1):
        Cp, Cn = clip(Fp), clip(Fn.astype(np.float64))
        allc = np.concatenate([Cp, Cn])
        centre, scale = allc.mean(axis=0), np.maximum(allc.std(axis=0), 1e-9)
        wv = _logistic_fit((Cp - centre) / scale, (Cn - centre) / scale, l2, None,
                           None if Fq is None else (Fq - centre) / scale, negative_share)
        w = FeatureWeights(lo, hi, centre, scale, wv[:-1], float(wv[-1]))
        scored = model.replace(weights=w)
        sp = scored._combine(list(Fp.T))
        round_notes = {"negatives": int(len(Fn)), "positive_score_p5": float(np.percentile(sp, 5)),
                       "positive_score_median": float(np.median(sp))}
        if Fq is not None:
            sq = scored._combine(list(Fq.T))
            round_notes["near_miss_above_0"] = float(np.mean(sq > 0))
        if rnd == rounds:
            notes["rounds"].append(round_notes)
            break
        new = []
        for lv, tl in levels:
            feats, ok = _window_features(model, lv, tl)
            s = scored._combine(feats)
            idx = np.flatnonzero(ok & (s > 0))
            if len(idx) > mined_per_level:
                idx = rng.choice(idx, mined_per_level, replace=False)
            if len(idx):
                new.append(np.stack([f.ravel()[idx] for f in feats], axis=1).astype(np.float32))
        n_new = int(sum(len(a) for a in new))
        round_notes["mined"] = n_new
        notes["rounds"].append(round_notes)
        if n_new == 0:
            break
        new = np.concatenate(new)
        if len(new) > max_negatives:
            new = new[rng.choice(len(new), max_negatives, replace=False)]
        room = max_negatives - len(new)
        if len(Fn) > room:
            Fn = Fn[rng.choice(len(Fn), room, replace=False)]
        Fn = np.concatenate([Fn, new])
    return model.replace(weights=w), notes


def fit_model(
    faces,
    *,
    n_components: int | None = 10,
    explained_variance: float | None = None,
    n_laplacian_components: int = 10,
    mirror: bool = False,
    detrend: str = "plane",
    min_std: float = 0.01,
    mask: bool = True,
    cross_components: int = 0,
    info: Mapping | None = None,
    log_offset: float | None = None,
) -> EigenfaceModel:
    """Fit the face spaces to aligned face crops (optionally with their mirror images).

    Parameters
    ----------
    faces : (N, h, w) grey crops aligned like :data:`CROP_LANDMARKS`
    n_components, explained_variance, n_laplacian_components, detrend, min_std, log_offset
        See :meth:`EigenfaceModel.fit`.
    mask : bool
        Look only at the face ellipse (:func:`face_mask`), not at the whole crop.
    mirror : bool
        Add :func:`mirror_crops` of every crop.
    cross_components : int
        See :attr:`EigenfaceModel.cross_components` (at most the number of components kept).
    info : mapping, optional

    Returns
    -------
    EigenfaceModel (no feature weights, no threshold)
    """
    X = as_crops(faces, name="faces")
    if mirror:
        X = np.concatenate([X, mirror_crops(X)])
    if explained_variance is not None:
        n_components = None
    model = EigenfaceModel.fit(X, n_components=n_components, explained_variance=explained_variance,
                              n_laplacian_components=n_laplacian_components, detrend=detrend, min_std=min_std,
                              mask=face_mask(X.shape[1:]) if mask else None, info=info, log_offset=log_offset)
    return model.replace(cross_components=min(int(cross_components), model.n_components))


def fit_prefilter(
    model: EigenfaceModel,
    faces,
    mining_images: Sequence[np.ndarray],
    *,
    n_components: int = 8,
    cross_components: int = 0,
    pass_rate: float = 0.995,
    rounds: int = 3,
    jitter_copies: int = 2,
    seed: int = 0,
) -> tuple[EigenfaceModel, dict]:
    """Give a calibrated model a detection prefilter (a two-stage cascade).

    The prefilter is a small eigenface model on the faces at half resolution (:func:`halve` of
    the crops: ``h // 2 x w // 2`` pixels, no Laplacian space, the same mask scaled), with
    feature weights learned like :func:`fit_weights` against the same mining images. Its threshold
    passes ``pass_rate`` of the (jittered) training faces that the full model accepts; the full
    features are then computed only near the prefilter's local maxima. Faces unlike the training
    faces can score lower there: with the shipped model the cascade misses the face in skimage's
    astronaut photo, and it is not faster (see :func:`tracking.face.detect.candidates`).

    Parameters
    ----------
    model : EigenfaceModel with weights and a threshold
    faces : (N, h, w) aligned face crops (those the model was trained on)
    mining_images : as for :func:`fit_weights`
    n_components, cross_components : int, eigenfaces of the prefilter, and see
        :attr:`~EigenfaceModel.cross_components`
    pass_rate : float in (0, 1)
    rounds, jitter_copies, seed : as for :func:`fit_weights`

    Returns
    -------
    model : the model with :attr:`~EigenfaceModel.prefilter` set
    notes : dict (JSON-able)
    """
    if math.isnan(model.threshold) or model.weights is None:
        raise InputError("fit_prefilter: the model needs learned weights and a calibrated threshold first")
    if not 0.0 < pass_rate < 1.0:
        raise InputError(f"fit_prefilter: pass_rate must be in (0, 1), got {pass_rate}")
    X = as_crops(faces, model.patch_shape, name="faces")
    pf = fit_model(halve(X), n_components=n_components, n_laplacian_components=0, detrend=model.detrend,
                   min_std=model.min_std, mask=model.mask is not None and not model.mask.all(),
                   cross_components=cross_components, log_offset=model.log_offset)
    pf, notes = fit_weights(pf, halve(X), mining_images, rounds=rounds, jitter_copies=jitter_copies, seed=seed)
    J = np.concatenate([X, jitter_crops(X, jitter_copies, seed + 1)])
    accepted = J[model.score(J) >= model.threshold]
    if len(accepted) == 0:
        raise InputError("fit_prefilter: the model accepts none of the training faces; nothing to set the threshold on")
    sp = pf.score(halve(accepted))
    thr = float(np.quantile(sp[np.isfinite(sp)], 1.0 - pass_rate))
    notes = {"n_components": pf.n_components, "pass_rate": float(pass_rate), "threshold": round(thr, 5),
             "n_faces_accepted": int(len(accepted)), "learned_weights": notes}
    return model.replace(prefilter=pf.with_threshold(thr)), notes


def training_faces(extra_faces=None, *, lfw_weight: int = 4, lfw_mirror: bool = True) -> np.ndarray:
    """The face crops :func:`train_default` fits on: ``lfw_subset`` faces 0-69 (and their mirror
    images), each ``lfw_weight`` times, then ``extra_faces``.

    Returns
    -------
    faces : (N, 25, 25) float grey crops (float32, as :func:`as_crops` gives)
    """
    lfw = lfw_training_faces()
    real = np.concatenate([lfw, mirror_crops(lfw)]) if lfw_mirror else lfw
    parts = [np.repeat(real, max(int(lfw_weight), 1), axis=0)]
    if extra_faces is not None:
        parts.append(as_crops(extra_faces, PATCH_SHAPE, name="extra_faces"))
    return np.concatenate(parts)


def train_default(
    output_path: str | os.PathLike | None = None,
    *,
    extra_faces=None,
    negative_crops=None,
    mining_images: Sequence[np.ndarray] = (),
    calibration_images: Sequence[np.ndarray] = (),
    extra_faces_source: str = "",
    n_components: int = 24,
    n_laplacian_components: int = 16,
    cross_components: int = 10,
    lfw_weight: int = 4,
    lfw_mirror: bool = True,
    learn_weights: bool = True,
    rounds: int = 5,
    false_positives_per_frame: float = 0.05,
    frame_pixels: int = 320 * 240,
    margin: float = THRESHOLD_MARGIN,
    prefilter: bool = True,
    prefilter_components: int = 16,
    prefilter_cross_components: int = 8,
    prefilter_pass_rate: float = 0.99,
    log_offset: float | None = None,
    min_std: float = 0.01,
    verifier: bool = True,
    verifier_kwargs: Mapping | None = None,
    seed: int = 0,
) -> dict:
    """Build the default eigenface model and write it.

    Face spaces from ``lfw_subset`` faces 0-69 (each used ``lfw_weight`` times) plus
    ``extra_faces``; feature weights (:func:`fit_weights`) learned against windows of the
    even-numbered :func:`negative_images` plus ``mining_images``; the threshold
    (:func:`calibrate_threshold`) set on the odd-numbered ones plus ``calibration_images``.
    The ``lfw_subset`` evaluation split is only scored, at the end.

    Parameters
    ----------
    output_path : path, optional
        Where to write the ``.npz``; default the shipped
        :data:`~tracking.face.eigenfaces.DEFAULT_MODEL_PATH`.
    extra_faces : (M, 25, 25) grey crops aligned like :data:`CROP_LANDMARKS`, optional
        More training faces (``markerless train-eigenfaces`` gives rendered Candide faces).
    negative_crops : (M, 25, 25) grey crops, optional
        Fixed negatives for :func:`fit_weights` (``markerless train-eigenfaces`` gives windows on
        rendered faces that are off-centre or of the wrong size).
    mining_images, calibration_images : sequences of face-free images or (image, face_boxes) pairs
        Added to the scikit-image negatives for learning the weights and for the threshold (see
        :func:`fit_weights`, :func:`calibrate_threshold`); keep the two sets disjoint.
    extra_faces_source : str
        A note on where the extra faces come from (stored in the model's info).
    n_components, n_laplacian_components : int
        Intensity and Laplacian eigenfaces kept.
    cross_components : int
        See :attr:`~tracking.face.eigenfaces.EigenfaceModel.cross_components`.
    lfw_weight : int
        Each LFW training face is used this many times.
    lfw_mirror : bool
        Add the mirror image of every LFW training face (:func:`mirror_crops`), as often.
    learn_weights : bool
        False keeps the plain ML score (no feature weights).
    rounds : int
        Bootstrapping rounds of :func:`fit_weights`.
    false_positives_per_frame, frame_pixels, margin
        See :func:`calibrate_threshold` (the margin: default :data:`THRESHOLD_MARGIN`).
    prefilter : bool
        Give the model a detection prefilter (:func:`fit_prefilter`, after the threshold), with
        ``prefilter_components`` eigenfaces, ``prefilter_cross_components`` and
        ``prefilter_pass_rate``.
    log_offset : float or None
        Work on ``log(grey + log_offset)`` (:attr:`~EigenfaceModel.log_offset`); None (the
        default): on grey values.
    min_std : float
        See :attr:`~EigenfaceModel.min_std`, in the units ``log_offset`` gives (0.02 suits the log).
    verifier : bool
        Give the score a second stage (:func:`tracking.face.verifier.fit_verifier`, with
        ``verifier_kwargs``) before the threshold is calibrated.
    seed : int

    Returns
    -------
    summary : dict (JSON-able): path, counts, components, explained variance, threshold,
        calibration notes, training-face recall at the threshold, and the held-out LFW evaluation
        (AUC, recall and false-positive rate at the threshold).
    """
    t0 = time.perf_counter()
    lfw = lfw_training_faces()
    faces = training_faces(extra_faces, lfw_weight=lfw_weight, lfw_mirror=lfw_mirror)
    n_extra = 0 if extra_faces is None else len(extra_faces)
    ex = faces[len(faces) - n_extra:]  # training_faces puts the extra faces last
    info = {
        "training_data": {
            "lfw_subset_faces": f"{LFW_TRAIN.start}-{LFW_TRAIN.stop - 1}",
            "lfw_weight": int(lfw_weight),
            "lfw_mirror": bool(lfw_mirror),
            "extra_faces": int(n_extra),
            "extra_faces_source": extra_faces_source,
        },
        "evaluation_split": "lfw_subset faces 70-99 and non-faces 100-199 (never used for training or thresholds)",
        "crop_landmarks": CROP_LANDMARKS.tolist(),
        "detect_settings": dict(DETECT_SETTINGS),
    }
    model = fit_model(faces, n_components=n_components, n_laplacian_components=n_laplacian_components,
                      cross_components=cross_components, info=info, log_offset=log_offset, min_std=min_std)
    negs = negative_images()
    weight_notes = None
    if learn_weights:
        model, weight_notes = fit_weights(model, faces, negs[0::2] + list(mining_images), negative_crops=negative_crops,
                                          rounds=rounds, seed=seed)
    verifier_notes = None
    if learn_weights and verifier:
        from tracking.face.verifier import fit_verifier

        model, verifier_notes = fit_verifier(model, faces, negs[0::2] + list(mining_images), negative_crops=negative_crops,
                                             seed=seed, **dict(verifier_kwargs or {}))
    thr, notes = calibrate_threshold(model, negs[1::2] + list(calibration_images), frame_pixels=frame_pixels,
                                     false_positives_per_frame=false_positives_per_frame, margin=margin)
    train_scores = model.score(faces)
    summary = {
        "n_components": model.n_components,
        "n_laplacian_components": model.n_laplacian_components,
        "explained_variance": round(float(model.info["intensity"]["explained_variance"]), 4),
        "n_training_faces": int(len(faces)),
        "n_lfw_training_faces": int(len(lfw)),
        "n_extra_faces": int(n_extra),
        "learned_weights": weight_notes,
        "verifier": verifier_notes,
        "threshold": round(float(thr), 5),
        "calibrated_threshold": round(float(thr - margin), 5),
        "threshold_margin": float(margin),
        "calibration": notes,
        "training_recall_at_threshold": round(float(np.mean(train_scores >= thr)), 4),
        "lfw_training_recall_at_threshold": round(float(np.mean(model.score(lfw) >= thr)), 4),
    }
    if n_extra:
        summary["extra_training_recall_at_threshold"] = round(float(np.mean(model.score(ex) >= thr)), 4)
    model = model.with_threshold(thr)
    summary["lfw_evaluation"] = evaluate_lfw(model)
    if prefilter:
        # the prefilter passes the faces the calibrated threshold accepts, not only those over the
        # margin: in video, faces are followed below the threshold (tracking.face.follow)
        model, summary["prefilter"] = fit_prefilter(model.with_threshold(thr - margin), faces, negs[0::2] + list(mining_images),
                                                    n_components=prefilter_components,
                                                    cross_components=prefilter_cross_components,
                                                    pass_rate=prefilter_pass_rate, seed=seed)
    model = model.with_threshold(thr, calibration=notes, learned_weights=weight_notes,
                                 summary={k: v for k, v in summary.items() if k not in ("calibration", "learned_weights")})
    path = Path(output_path) if output_path is not None else DEFAULT_MODEL_PATH
    model.save(path)
    summary["path"] = str(path)
    summary["seconds"] = round(time.perf_counter() - t0, 2)
    return summary
