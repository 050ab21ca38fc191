"""Identities and the procedural face texture."""

from __future__ import annotations

import numpy as np

from markerless.synthetic.face_texture import face_identity, face_texture, face_uv


def test_texture_varies_by_identity_and_is_deterministic():
    a, b = face_identity(0), face_identity(5)
    ta, tb = face_texture(a), face_texture(b)
    assert ta.dtype == np.float32 and ta.ndim == 3 and ta.shape[2] == 3
    assert 0.0 <= ta.min() and ta.max() <= 1.0 and not ta.flags.writeable
    assert np.array_equal(ta, face_texture(face_identity(0)))
    assert np.abs(ta.mean(axis=(0, 1)) - tb.mean(axis=(0, 1))).max() > 0.01 or a.iris_bgr != b.iris_bgr
    skins = np.array([face_identity(s).skin_bgr for s in range(12)])
    assert np.ptp(skins.mean(axis=1)) > 0.15  # light to dark skin tones
    assert len({face_identity(s).iris_bgr for s in range(12)}) >= 3
    assert np.ptp([face_identity(s).brow_thickness for s in range(12)]) > 0.01


def test_face_uv_is_the_frontal_projection_inside_the_texture():
    uv = face_uv()
    assert uv.shape == (184, 3, 2) and 0 < uv.min() and uv.max() < 1
    # left of the subject (+x) is on the right of the texture, up is towards v = 0
    from tracking.face.candide import load_candide

    m = load_candide()
    f = int(np.flatnonzero((m.faces == 20).any(axis=1))[0])
    k = int(np.flatnonzero(m.faces[f] == 20)[0])
    assert uv[f, k, 0] > 0.8
    f0 = int(np.flatnonzero((m.faces == 0).any(axis=1))[0])
    assert uv[f0, int(np.flatnonzero(m.faces[f0] == 0)[0]), 1] < 0.05

