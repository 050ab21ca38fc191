"""The first stage's training data: frames with known faces and two crop groups, training seeds only."""

from __future__ import annotations

import numpy as np

from markerless.first_stage_training import first_stage_training_data


def test_first_stage_training_data_small():
    frames, groups = first_stage_training_data(n_scenes=2, n_backgrounds=2, n_rooms=0, n_takes=0, n_candide=3)
    assert len(frames) == 4
    with_faces = [f for f in frames if isinstance(f, tuple)]
    assert len(with_faces) == 2 and all(np.asarray(b).shape == (1, 4) for _, b in with_faces)
    real, rendered = groups
    assert real.shape == (70 * 2 * 11, 25, 25)  # lfw_subset 0-69, mirrored, plus ten jittered copies each
    assert rendered.shape == (6, 25, 25) and np.all(np.isfinite(rendered))
    # the real group's first 70 are lfw_subset faces 0-69 as they are (never 70-99, the evaluation split)
    from tracking.face.detection.training_data import lfw_training_faces

    np.testing.assert_array_equal(real[:70], lfw_training_faces())
