"""Building eigenface models: fitting the face spaces, learning the score, the shipped default.

The shipped default model (:func:`tracking.face.detection.modelfile.load_default`) is made by
:func:`train_default` from

- scikit-image's ``data.lfw_subset()`` faces 0-69 (:func:`~tracking.face.detection.training_data.lfw_training_faces`), and
- any extra aligned face crops the caller gives; ``markerless train-eigenfaces`` passes rendered
  Candide-3 faces (:mod:`markerless.faces_training`; rendering lives on the application side
  because ``tracking`` does not import ``markerless``).

``lfw_subset`` faces 70-99 and its 100 non-faces are the *evaluation split*
(:func:`~tracking.face.detection.training_data.lfw_evaluation_split`): never used to fit a model or
set a threshold. The detection threshold is calibrated
(:func:`~tracking.face.detection.evaluate.calibrate_threshold`) on windows of face-free images
(:func:`~tracking.face.detection.training_data.negative_images`: scikit-image sample images without
people, plus whatever face-free images the caller adds). The verifier stage is trained by
:mod:`tracking.face.detection.verifier_training`.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from capture.errors import InputError
from tracking.face.detection.crops import CROP_LANDMARKS, face_mask, mirror_crops
from tracking.face.detection.detect import halve
from tracking.face.detection.eigenfaces import EigenfaceModel
from tracking.face.detection.evaluate import calibrate_threshold, evaluate_lfw
from tracking.face.detection.facespace import FeatureWeights
from tracking.face.detection.modelfile import DEFAULT_MODEL_PATH, save_model
from tracking.face.detection.pixels import as_crops
from tracking.face.detection.pyramid import pyramid_levels
from tracking.face.detection.training_data import (
    DETECT_SETTINGS,
    LFW_TRAIN,
    as_scene,
    jitter_crops,
    lfw_training_faces,
    negative_images,
    training_faces,
    window_features,
)
from tracking.face.detection.verifier_training import fit_verifier

__all__ = ["THRESHOLD_MARGIN", "fit_weights", "fit_model", "fit_prefilter", "train_default"]

#: Score units :func:`train_default` adds to the threshold :func:`calibrate_threshold` gives (at
#: 0.05 false positives per 320 x 240 frame of its calibration images). Chosen with the follower
#: (:data:`tracking.face.detection.follow.TRACK_MARGIN`) on the synthetic "validation 2" and "validation 3"
#: face takes (BENCHMARKS.md, 2026-12-21, dee040a): the calibrated threshold gave 0.10 false positives per
#: frame there (posters whose two dark patches stay face-like for a whole take); 1.75 over it,
#: 0.003 (every frame alone: recall 0.944 -> 0.886), and followed in video the recall is kept
#: (0.990).
THRESHOLD_MARGIN = 1.75


# ----------------------------------------------------------------------------------------------
# training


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
        g, truth = as_scene(item, i)
        for lv in pyramid_levels(g, model.patch_shape, min_size=min_size, scale_step=scale_step):
            sx, sy = lv.shape[1] / g.shape[1], lv.shape[0] / g.shape[0]
            levels.append((lv, truth * np.array([sx, sy, sx, sy])))
    neg = []
    for lv, tl in levels:
        feats, ok = window_features(model, lv, tl)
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
            feats, ok = window_features(model, lv, tl)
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
    astronaut photo, and it is not faster (see :func:`tracking.face.detection.detect.candidates`).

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
        :data:`~tracking.face.detection.modelfile.DEFAULT_MODEL_PATH`.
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
        See :attr:`~tracking.face.detection.eigenfaces.EigenfaceModel.cross_components`.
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
        Give the score a second stage (:func:`tracking.face.detection.verifier_training.fit_verifier`, with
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
        # margin: in video, faces are followed below the threshold (tracking.face.detection.follow)
        model, summary["prefilter"] = fit_prefilter(model.with_threshold(thr - margin), faces, negs[0::2] + list(mining_images),
                                                    n_components=prefilter_components,
                                                    cross_components=prefilter_cross_components,
                                                    pass_rate=prefilter_pass_rate, seed=seed)
    model = model.with_threshold(thr, calibration=notes, learned_weights=weight_notes,
                                 summary={k: v for k, v in summary.items() if k not in ("calibration", "learned_weights")})
    path = Path(output_path) if output_path is not None else DEFAULT_MODEL_PATH
    save_model(model, path)
    summary["path"] = str(path)
    summary["seconds"] = round(time.perf_counter() - t0, 2)
    return summary
