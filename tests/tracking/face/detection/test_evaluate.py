"""Judging models: ROC AUC, threshold calibration, the shipped model on the held-out LFW split."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tracking.face.detection.detect import candidates, match_detections, non_max_suppression
from tracking.face.detection.eigenfaces import EigenfaceModel
from tracking.face.detection.evaluate import calibrate_threshold, evaluate_lfw, roc_auc
from tracking.face.detection.modelfile import load_default
from tracking.face.detection.train import fit_model
from tracking.face.detection.training_data import lfw_evaluation_split, lfw_training_faces, negative_images


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(-5, 5), min_size=1, max_size=12), st.lists(st.floats(-5, 5), min_size=1, max_size=12))
def test_roc_auc_matches_pair_counting(pos, neg):
    p, n = np.array(pos), np.array(neg)
    brute = np.mean([(a > b) + 0.5 * (a == b) for a in p for b in n])
    assert roc_auc(p, n) == pytest.approx(brute)


def test_calibrated_threshold_allows_the_stated_false_positives():
    faces = lfw_training_faces()
    m = fit_model(faces, n_components=5, n_laplacian_components=0)
    imgs = negative_images()[:4]
    for rate in (0.0, 1.0):
        thr, notes = calibrate_threshold(m, imgs, false_positives_per_frame=rate)
        n_fp = 0
        for g in imgs:
            b, s = candidates(g, m, -np.inf, stride=1)
            k = non_max_suppression(b, s)
            n_fp += int(np.sum(s[k] >= thr))
        assert n_fp <= notes["allowed_false_positives"]
        assert notes["allowed_false_positives"] == int(rate * notes["megapixels"] * 1e6 / (320 * 240))


def test_calibration_counts_detections_of_known_faces_as_hits():
    faces = lfw_training_faces()
    m = fit_model(faces, n_components=5, n_laplacian_components=0)
    img = np.full((100, 100), 0.5, np.float32)
    big = cv2.resize(lfw_evaluation_split()[0][3].astype(np.float32), (50, 50), interpolation=cv2.INTER_CUBIC)
    img[20:70, 30:80] = big
    b, s = candidates(img, m, -np.inf)
    k = non_max_suppression(b, s)
    found, fp = match_detections(b[k], [[30, 20, 50, 50]])
    thr_none, _ = calibrate_threshold(m, [img])
    thr_known, notes = calibrate_threshold(m, [(img, [[30, 20, 50, 50]])])
    if found.any():  # the face's own window is not a false positive once its box is known
        assert thr_known <= thr_none
        assert notes["n_faces"] == 1


def test_default_model_meets_the_lfw_evaluation_bar():
    """Held-out lfw_subset split (faces 70-99 vs the 100 non-faces): ROC AUC >= 0.97."""
    res = evaluate_lfw(load_default())
    assert res["auc"] >= 0.97, res


def test_default_model_beats_the_plain_dffs_baseline():
    """The plain 5-component DFFS on faces 0-69 (the issue's 0.960 baseline) for comparison."""
    base = EigenfaceModel.fit(lfw_training_faces(), n_components=5, detrend="mean", min_std=0.0)
    faces, nonfaces = lfw_evaluation_split()
    _, dffs_f = base.distances(faces)
    _, dffs_n = base.distances(nonfaces)
    baseline = roc_auc(-dffs_f, -dffs_n)
    assert baseline == pytest.approx(0.96, abs=0.02)
    assert evaluate_lfw(load_default())["auc"] > baseline
