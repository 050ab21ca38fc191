"""Model building: crop geometry, data splits, AUC, calibration, the shipped model's evaluation."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from capture.errors import InputError, ShapeError
from tracking.face.detect import candidates, match_detections, non_max_suppression
from tracking.face.eigenfaces import EigenfaceModel, load_default
from tracking.face.train import (
    CROP_LANDMARKS,
    box_from_landmarks,
    calibrate_threshold,
    crop_face,
    crop_transform,
    evaluate_lfw,
    face_mask,
    fit_model,
    jitter_crops,
    lfw_evaluation_split,
    lfw_training_faces,
    mirror_crops,
    negative_images,
    roc_auc,
    train_default,
)


def test_lfw_splits_are_disjoint_and_complete():
    from skimage import data

    all_ = np.asarray(data.lfw_subset(), dtype=np.float64)
    tr = lfw_training_faces()
    ev_f, ev_n = lfw_evaluation_split()
    assert tr.shape == (70, 25, 25) and ev_f.shape == (30, 25, 25) and ev_n.shape == (100, 25, 25)
    assert np.array_equal(np.concatenate([tr, ev_f, ev_n]), all_)


@settings(max_examples=30, deadline=None)
@given(
    angle=st.floats(-0.5, 0.5),
    scale=st.floats(0.5, 4.0),
    tx=st.floats(-50, 50),
    ty=st.floats(-50, 50),
)
def test_crop_transform_maps_landmarks_to_the_crop_geometry(angle, scale, tx, ty):
    R = scale * np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    img_pts = CROP_LANDMARKS @ R.T + np.array([tx, ty])
    A = crop_transform(img_pts)
    back = img_pts @ A[:, :2].T + A[:, 2]
    assert np.allclose(back, CROP_LANDMARKS, atol=1e-9)


def test_crop_face_and_box_agree_with_the_detection_window():
    """The aligned crop of some landmarks is the window a detector sees at their box."""
    rng = np.random.default_rng(0)
    img = cv2.GaussianBlur(rng.random((200, 240)).astype(np.float32), (0, 0), 2.0)
    # an upright face 4x the crop size: crop pixel centre u maps to image pixel centre 4 u + 61.5,
    # so the crop covers image pixels 60..159 (edges 60 to 160), level pixels 15..39 at scale 1/4
    lm = CROP_LANDMARKS * 4.0 + np.array([61.5, 41.5])
    box = box_from_landmarks(lm)
    assert np.allclose(box, [60, 40, 100, 100])
    crop = crop_face(img, lm)
    level = cv2.resize(img, (60, 50), interpolation=cv2.INTER_AREA)  # 4x smaller
    win = level[10:35, 15:40]
    assert np.corrcoef(crop.ravel(), win.ravel())[0, 1] > 0.99
    with pytest.raises(ShapeError):
        crop_transform(np.zeros((2, 2)))
    with pytest.raises(InputError):
        crop_transform(np.zeros((3, 2)))


def test_mirror_crops_keeps_the_landmark_geometry():
    yy, xx = np.mgrid[0:25, 0:25].astype(float)
    blobs = sum(np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / 2.0) for u, v in CROP_LANDMARKS)
    mir = mirror_crops(blobs[None])[0]
    for u, v in CROP_LANDMARKS:  # the blobs land on the landmark positions again (eyes swapped)
        near = ((xx - u) ** 2 + (yy - v) ** 2) < 9
        cu, cv_ = np.sum(xx * mir * near) / np.sum(mir * near), np.sum(yy * mir * near) / np.sum(mir * near)
        assert np.hypot(cu - u, cv_ - v) < 0.35
    faces = lfw_training_faces()
    # a mirrored face is still a face to a model trained on unmirrored ones
    m = fit_model(faces[:60], n_components=5, n_laplacian_components=0)
    ll = m.log_likelihood
    assert np.median(ll(mirror_crops(faces[60:]))) > np.median(ll(lfw_evaluation_split()[1]))


def test_jitter_crops_counts_and_stays_close():
    faces = lfw_training_faces()[:5]
    j = jitter_crops(faces, copies=3, seed=1)
    assert j.shape == (15, 25, 25)
    assert np.all([np.corrcoef(j[3 * i].ravel(), faces[i].ravel())[0, 1] > 0.7 for i in range(5)])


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


@pytest.mark.slow
def test_train_default_writes_a_loadable_model(tmp_path):
    rng = np.random.default_rng(0)
    extra = np.clip(lfw_training_faces()[:20] + rng.normal(0, 0.01, (20, 25, 25)), 0, 1)
    summary = train_default(tmp_path / "m.npz", extra_faces=extra, n_components=6, n_laplacian_components=4,
                            mining_images=[], calibration_images=[], rounds=1)
    m = EigenfaceModel.load(tmp_path / "m.npz")
    assert summary["n_training_faces"] == 70 * 2 * 4 + 20  # faces 0-69 and their mirror images, 4 times each
    assert m.cross_components == 6  # asked for 10, capped at the 6 components kept
    assert np.isfinite(m.threshold) and m.weights is not None
    assert m.verifier is not None and m.verifier.n_inputs == m.n_features
    assert np.array_equal(m.mask, face_mask())
    assert 0.5 < summary["lfw_evaluation"]["auc"] <= 1.0
