"""Judging eigenface models: ROC AUC on the held-out ``lfw_subset`` split, and the detection
threshold calibrated on images whose faces (if any) are known.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy.stats import rankdata

from capture.errors import InputError
from tracking.face.detection.detect import candidates, match_detections, non_max_suppression
from tracking.face.detection.eigenfaces import EigenfaceModel
from tracking.face.detection.training_data import DETECT_SETTINGS, as_scene, lfw_evaluation_split

__all__ = ["MATCH", "roc_auc", "evaluate_lfw", "calibrate_threshold"]

#: When a detection counts as finding a known face during calibration (a false positive
#: otherwise): centre within 25 % of the face width, width 0.7-1.4 times the face's
#: (:func:`tracking.face.detection.detect.match_detections`).
MATCH = {"centre_tol": 0.25, "size_range": (0.7, 1.4)}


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

    Every image is scanned like :func:`tracking.face.detection.detect.detect` does (same pyramid, same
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
    min_size, scale_step : pyramid settings (see :func:`tracking.face.detection.detect.pyramid_scales`)
    angles : in-plane rotations searched, degrees (see :func:`tracking.face.detection.detect.candidates`)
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
        g, truth = as_scene(item, i)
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
