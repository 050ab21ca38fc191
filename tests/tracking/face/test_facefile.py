"""face.json (markerless.face v1): round trip, untracked frames, errors naming the field."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from capture.errors import FileFormatError
from tracking.face.candide import TRACKED_AUS
from tracking.face.facefile import FaceTrack, read_face_json, write_face_json


def _track(n=5):
    rng = np.random.default_rng(0)
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    tr = rng.normal(size=(n, 3))
    au = rng.uniform(0, 1, (n, len(TRACKED_AUS)))
    q[2] = np.nan
    tr[2] = np.nan
    au[2] = np.nan
    au[3, 1] = np.nan
    conf = np.linspace(0.5, 1.0, n)
    return FaceTrack(30.0, {"head_height": 0.1, "mouth_width": -0.05}, q, tr, au, TRACKED_AUS, conf, 0.088)


def test_face_json_round_trip_with_untracked_frames(tmp_path):
    tr = _track()
    p = write_face_json(tmp_path / "face.json", tr)
    doc = json.loads(p.read_text())
    assert doc["format"] == "markerless.face" and doc["version"] == 1 and doc["fps"] == 30.0
    f2 = doc["frames"][2]
    assert f2 == {"frame": 2, "tracked": False, "rotation_xyzw": None, "translation_m": None, "au": None, "confidence": None}
    assert doc["frames"][3]["au"][TRACKED_AUS[1]] is None and doc["frames"][0]["tracked"] is True
    assert set(doc["frames"][0]["au"]) == set(TRACKED_AUS)
    back = read_face_json(p)
    assert back.au_names == TRACKED_AUS and back.shape_units == tr.shape_units
    assert back.eye_corner_distance_m == 0.088
    np.testing.assert_array_equal(back.tracked, [True, True, False, True, True])
    np.testing.assert_allclose(back.rotation_xyzw, tr.rotation_xyzw, equal_nan=True)
    np.testing.assert_allclose(back.translation_m, tr.translation_m, equal_nan=True)
    np.testing.assert_allclose(back.au, tr.au, equal_nan=True)
    np.testing.assert_allclose(back.confidence[[0, 1, 3, 4]], tr.confidence[[0, 1, 3, 4]])
    assert math.isnan(back.confidence[2])


def test_face_json_errors_name_the_field(tmp_path):
    p = write_face_json(tmp_path / "face.json", _track())
    doc = json.loads(p.read_text())
    del doc["frames"][1]["translation_m"]
    p.write_text(json.dumps(doc))
    with pytest.raises(FileFormatError, match=r"frames\[1\]\.translation_m"):
        read_face_json(p)
    doc["frames"][1]["translation_m"] = [1, 2]
    p.write_text(json.dumps(doc))
    with pytest.raises(FileFormatError, match=r"frames\[1\]\.translation_m"):
        read_face_json(p)
    p.write_text(json.dumps({"format": "markerless.body", "version": 1}))
    with pytest.raises(FileFormatError, match="format"):
        read_face_json(p)
    p.write_text('{"format": "markerless.face", "version": 1, "fps": 30, "shape_units": {}, "frames": [')
    with pytest.raises(FileFormatError, match="truncated"):
        read_face_json(p)
