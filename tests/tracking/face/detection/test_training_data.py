"""The training data: the lfw_subset splits, jittered crops."""

from __future__ import annotations

import numpy as np

from tracking.face.detection.training_data import jitter_crops, lfw_evaluation_split, lfw_training_faces


def test_lfw_splits_are_disjoint_and_complete():
    from skimage import data

    all_ = np.asarray(data.lfw_subset(), dtype=np.float64)
    tr = lfw_training_faces()
    ev_f, ev_n = lfw_evaluation_split()
    assert tr.shape == (70, 25, 25) and ev_f.shape == (30, 25, 25) and ev_n.shape == (100, 25, 25)
    assert np.array_equal(np.concatenate([tr, ev_f, ev_n]), all_)


def test_jitter_crops_counts_and_stays_close():
    faces = lfw_training_faces()[:5]
    j = jitter_crops(faces, copies=3, seed=1)
    assert j.shape == (15, 25, 25)
    assert np.all([np.corrcoef(j[3 * i].ravel(), faces[i].ravel())[0, 1] > 0.7 for i in range(5)])
