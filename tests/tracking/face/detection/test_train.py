"""Model building: train_default end to end."""

from __future__ import annotations

import numpy as np
import pytest

from tracking.face.detection.crops import face_mask
from tracking.face.detection.modelfile import load_model
from tracking.face.detection.train import train_default
from tracking.face.detection.training_data import lfw_training_faces


@pytest.mark.slow
def test_train_default_writes_a_loadable_model(tmp_path):
    rng = np.random.default_rng(0)
    extra = np.clip(lfw_training_faces()[:20] + rng.normal(0, 0.01, (20, 25, 25)), 0, 1)
    summary = train_default(tmp_path / "m.npz", extra_faces=extra, n_components=6, n_laplacian_components=4,
                            mining_images=[], calibration_images=[], rounds=1)
    m = load_model(tmp_path / "m.npz")
    assert summary["n_training_faces"] == 70 * 2 * 4 + 20  # faces 0-69 and their mirror images, 4 times each
    assert m.cross_components == 6  # asked for 10, capped at the 6 components kept
    assert np.isfinite(m.threshold) and m.weights is not None
    assert m.verifier is not None and m.verifier.n_inputs == m.n_features
    assert np.array_equal(m.mask, face_mask())
    assert 0.5 < summary["lfw_evaluation"]["auc"] <= 1.0
