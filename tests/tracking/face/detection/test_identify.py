"""Identification with eigenfaces: enrol, identify, reject unknowns, bad input.

The people here are synthetic arrays (a shared face-like pattern plus a smooth per-person
pattern, seen with random shifts, lighting gradients, contrast and noise), so the test needs
nothing but numpy; the rendered Candide identities are tested in
tests/markerless/test_faces_training.py.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from capture.errors import InputError, ShapeError
from tracking.face.detection.identify import FaceGallery
from tracking.face.detection.training_data import lfw_training_faces


def people(n_people, n_views, seed, *, start=0):
    """Crops (n_people * n_views, 25, 25) and integer labels."""
    base = lfw_training_faces().mean(axis=0)
    crops, labels = [], []
    for p in range(start, start + n_people):
        rp = np.random.default_rng([p, 99])
        own = cv2.GaussianBlur(rp.normal(size=(25, 25)), (0, 0), 1.5) * 0.6
        rv = np.random.default_rng([p, seed])
        for _ in range(n_views):
            M = np.float32([[1, 0, rv.uniform(-0.7, 0.7)], [0, 1, rv.uniform(-0.7, 0.7)]])
            img = cv2.warpAffine((base + 0.25 * own).astype(np.float32), M, (25, 25), borderMode=cv2.BORDER_REFLECT)
            yy, xx = np.mgrid[0:25, 0:25]
            img = rv.uniform(0.6, 1.4) * img + rv.uniform(-0.1, 0.1) + rv.uniform(-0.004, 0.004) * (xx + yy)
            crops.append(img + rv.normal(0, 0.01, (25, 25)))
            labels.append(p)
    return np.array(crops), np.array(labels)


@pytest.fixture(scope="module")
def sets():
    enrol = people(12, 6, seed=1)
    test = people(12, 8, seed=2)
    unknown = people(6, 4, seed=3, start=100)
    return enrol, test, unknown


@pytest.mark.parametrize("metric", ["intrapersonal", "mahalanobis"])
def test_identifies_enrolled_people_and_rejects_strangers(sets, metric):
    (ce, le), (ct, lt), (cu, _) = sets
    g = FaceGallery(metric=metric)
    for p in np.unique(le):
        assert g.enroll(f"p{p}", ce[le == p]) == 6
    assert len(g) == 12 and g.names[0] == "p0"
    res = g.identify_many(ct)
    top1 = np.mean([name == f"p{lab}" for (name, _), lab in zip(res, lt)])
    assert top1 >= 0.95
    rejected = np.mean([name is None for name, _ in g.identify_many(cu)])
    if metric == "intrapersonal":  # whitened eigenface distances do not separate strangers here
        assert rejected >= 0.8
    name, dist = g.identify(ct[0])
    assert name == f"p{lt[0]}" and 0 < dist <= g.threshold


def test_the_ratio_threshold_turns_away_strangers_on_its_own(sets):
    """With the distance threshold out of the way, the nearest / second-nearest ratio alone
    still turns strangers away and keeps the known faces; ratio_threshold=1 switches it off."""
    (ce, le), (ct, lt), (cu, _) = sets
    found = {}
    for ratio in (None, 1.0):
        g = FaceGallery(threshold=1e9, ratio_threshold=ratio)
        for p in np.unique(le):
            g.enroll(f"p{p}", ce[le == p])
        top1 = np.mean([name == f"p{lab}" for (name, _), lab in zip(g.identify_many(ct), lt)])
        rejected = np.mean([name is None for name, _ in g.identify_many(cu)])
        found[ratio] = (g.ratio_threshold, top1, rejected)
    (r, top1, rejected), (r1, top1_off, rejected_off) = found[None], found[1.0]
    assert 0.5 < r < 1.0 and r1 == 1.0
    assert top1 >= 0.95 and top1_off >= top1
    assert rejected >= 0.5 and rejected_off == 0.0  # 16 of 24 (ratio threshold 0.92)


def test_no_ratio_threshold_from_in_sample_ratios():
    """Two crops per person: leaving one out leaves too few to refit the intrapersonal space, so
    the calibration falls back to the in-sample space, whose ratios run far too low; no ratio
    threshold is set from them (the distance threshold still is)."""
    ce, le = people(2, 2, seed=1)
    g = FaceGallery()
    for p in range(2):
        g.enroll(str(p), ce[le == p])
    assert g.ratio_threshold == 1.0 and math.isfinite(g.threshold)


def test_top_k_and_distances_are_consistent(sets):
    (ce, le), (ct, lt), _ = sets
    g = FaceGallery()
    for p in np.unique(le):
        g.enroll(str(p), ce[le == p])
    d = g.distances(ct[:5])
    assert d.shape == (5, 12)
    top = g.identify_top(ct[0], k=3)
    assert [n for n, _ in top] == [g.names[j] for j in np.argsort(d[0])[:3]]
    assert top[0][1] == pytest.approx(d[0].min())


def test_enrolling_more_crops_extends_a_person(sets):
    (ce, le), _, _ = sets
    g = FaceGallery()
    g.enroll("a", ce[le == 0][:3])
    assert g.enroll("a", ce[le == 0][3:]) == 6
    assert len(g) == 1


def test_learned_variations_from_other_people(sets):
    (ce, le), (ct, lt), _ = sets
    other, lo = people(10, 6, seed=4, start=200)
    g = FaceGallery()
    for p in np.unique(le):
        g.enroll(str(p), ce[le == p][:1])  # one crop each: the variation must come from others
    g.learn_variations(other, lo)
    res = g.identify_many(ct)
    assert np.mean([n == str(lab) for (n, _), lab in zip(res, lt)]) >= 0.9


def test_bad_input():
    g = FaceGallery()
    with pytest.raises(InputError, match="nobody"):
        g.identify(np.zeros((25, 25)))
    with pytest.raises(InputError, match="name"):
        g.enroll("", np.zeros((2, 25, 25)))
    with pytest.raises(InputError, match="no usable"):
        g.enroll("flat", np.full((3, 25, 25), 0.5))
    crops, labels = people(2, 1, seed=1)
    g.enroll("a", crops[:1])
    g.enroll("b", crops[1:])
    with pytest.raises(InputError, match="two or more"):
        g.identify(crops[0])  # intrapersonal needs a person with two crops
    g2 = FaceGallery()
    c2, l2 = people(3, 3, seed=1)
    for p in range(3):
        g2.enroll(str(p), c2[l2 == p])
    nan = c2[0].copy()
    nan[4, 4] = np.nan
    name, dist = g2.identify(nan)
    assert name is None and np.isnan(dist)
    assert g2.identify(np.full((25, 25), 0.3))[0] is None
    # other sizes and colour are converted
    big = cv2.cvtColor(cv2.resize(c2[0].astype(np.float32), (50, 50)), cv2.COLOR_GRAY2BGR)
    assert g2.identify(big)[0] == "0"
    with pytest.raises(ShapeError):
        g2.identify(np.zeros((2, 25, 25, 3)))
    with pytest.raises(InputError):
        FaceGallery(metric="cosine")
    for bad in (0.0, 1.5, float("nan")):
        with pytest.raises(InputError, match="ratio_threshold"):
            FaceGallery(ratio_threshold=bad)
