"""The eigenface model file: round trips (with a prefilter, a log model), old files, bad files."""

from __future__ import annotations

import numpy as np
import pytest

from capture.errors import FileFormatError, InputError, ShapeError
from tracking.face.detection.crops import face_mask
from tracking.face.detection.eigenfaces import EigenfaceModel
from tracking.face.detection.modelfile import MODEL_VERSION, load_default, load_model, save_model
from tracking.face.detection.train import fit_weights
from tracking.face.detection.training_data import lfw_training_faces, negative_images


def test_save_load_round_trip(tmp_path):
    faces = lfw_training_faces()
    m = EigenfaceModel.fit(faces[:60], n_components=5, n_laplacian_components=4, mask=face_mask()).replace(cross_components=3)
    m, _ = fit_weights(m, faces[:60], negative_images()[:2], rounds=1, samples_per_level=50)
    m = m.with_threshold(1.25, note="test")
    path = save_model(m, tmp_path / "m.npz")
    m2 = load_model(path)
    assert m2.threshold == 1.25 and m2.info["note"] == "test"
    assert m2.cross_components == 3
    assert np.array_equal(m2.mask, m.mask)
    assert np.array_equal(m2.score(faces[60:]), m.score(faces[60:]))


def test_load_rejects_wrong_version_format_and_garbage(tmp_path):
    faces = lfw_training_faces()
    m = EigenfaceModel.fit(faces, n_components=5)
    good = save_model(m, tmp_path / "m.npz")
    with np.load(good) as z:
        d = {k: z[k] for k in z.files}
    np.savez(tmp_path / "v99.npz", **(d | {"version": np.array(MODEL_VERSION + 98)}))
    with pytest.raises(FileFormatError, match="version 99"):
        load_model(tmp_path / "v99.npz")
    np.savez(tmp_path / "other.npz", **(d | {"format": np.array("markerless.rig")}))
    with pytest.raises(FileFormatError, match="format"):
        load_model(tmp_path / "other.npz")
    missing = {k: v for k, v in d.items() if k != "intensity_basis"}
    np.savez(tmp_path / "missing.npz", **missing)
    with pytest.raises(FileFormatError, match="intensity_basis"):
        load_model(tmp_path / "missing.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip file")
    with pytest.raises(FileFormatError, match="not a readable"):
        load_model(tmp_path / "junk.npz")
    with pytest.raises(FileFormatError, match="no such"):
        load_model(tmp_path / "absent.npz")


def test_default_model_loads():
    m = load_default()
    assert m.patch_shape == (25, 25)
    assert np.isfinite(m.threshold)
    assert m.weights is not None and m.laplacian is not None
    assert m.info["training_data"]["lfw_subset_faces"] == "0-69"


def test_save_load_round_trip_with_a_prefilter(tmp_path):
    faces = lfw_training_faces()
    m = EigenfaceModel.fit(faces[:60], n_components=5, mask=face_mask())
    m, _ = fit_weights(m, faces[:60], negative_images()[:2], rounds=1, samples_per_level=50)
    small = faces[:60, :24, :24].reshape(60, 12, 2, 12, 2).mean(axis=(2, 4))
    pf = EigenfaceModel.fit(small, n_components=4, mask=face_mask((12, 12)))
    pf, _ = fit_weights(pf, small, negative_images()[:2], rounds=1, samples_per_level=50)
    m = m.with_threshold(0.5).replace(prefilter=pf.with_threshold(-1.0))
    m2 = load_model(save_model(m, tmp_path / "m.npz"))
    assert m2.prefilter is not None and m2.prefilter.threshold == -1.0
    assert np.array_equal(m2.prefilter.score(small), pf.score(small))
    assert np.array_equal(m2.score(faces[60:]), m.score(faces[60:]))
    # a prefilter must be half the window, weighted, calibrated, and not nested
    with pytest.raises(ShapeError, match="prefilter"):
        m.replace(prefilter=m.replace(prefilter=None))
    with pytest.raises(InputError, match="prefilter"):
        m.replace(prefilter=pf)  # no threshold
    with pytest.raises(InputError, match="prefilter"):
        m.replace(prefilter=m.prefilter.replace(prefilter=m.prefilter))


def test_model_files_without_log_offset_read_as_grey_value_models(tmp_path):
    faces = lfw_training_faces()
    m = EigenfaceModel.fit(faces[:60], n_components=5)
    path = save_model(m, tmp_path / "m.npz")
    with np.load(path) as z:
        d = {k: z[k] for k in z.files if k != "log_offset"}
    np.savez(tmp_path / "old.npz", **d)
    old = load_model(tmp_path / "old.npz")
    assert old.log_offset is None and np.array_equal(old.score(faces[60:]), m.score(faces[60:]))
