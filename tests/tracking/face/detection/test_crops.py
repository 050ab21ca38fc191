"""The crop geometry: landmarks to crops, the detection window, mirror images."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from capture.errors import InputError, ShapeError
from tracking.face.detection.crops import CROP_LANDMARKS, box_from_landmarks, crop_face, crop_transform, mirror_crops
from tracking.face.detection.train import fit_model
from tracking.face.detection.training_data import lfw_evaluation_split, lfw_training_faces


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
