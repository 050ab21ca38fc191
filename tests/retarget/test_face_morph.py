"""Face: animation-unit curves to morph weights (Candide morph mesh, ARKit names)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from capture.errors import InputError
from retarget.character import MeshData
from retarget.face_morph import (
    ARKIT_BLENDSHAPES,
    candide_morph_targets,
    face_weights,
    fill_curves,
    morph_name_map,
    normalize_morph_name,
)
from retarget.gltf_read import load_gltf, read_clips, sample_channel
from retarget.gltf_write import MorphCurves, build_character, write_glb
from tracking.face.candide import TRACKED_AUS, FaceTrack, candide_geometry, load_candide


def _track(F=60, fps=30.0, seed=0, names=TRACKED_AUS):
    rng = np.random.default_rng(seed)
    t = np.arange(F) / fps
    au = np.clip(0.5 + 0.5 * np.sin(np.outer(t, rng.uniform(0.5, 3, len(names))) + rng.uniform(0, 6, len(names))), 0, 1)
    q = np.tile([0, 0, 0, 1.0], (F, 1))
    return FaceTrack(fps, {}, q, np.zeros((F, 3)), au, tuple(names), np.ones(F))


def test_arkit_and_direct_names():
    assert len(ARKIT_BLENDSHAPES) == 52 and len(set(ARKIT_BLENDSHAPES)) == 52
    names = ["jawOpen", "blendShape.eyeBlinkLeft", "EyeBlink_R", "mouthSmileLeft", "mouthSmileRight", "Smile", "noseSneerLeft",
             "browInnerUp"]
    assert normalize_morph_name("EyeBlink_R") == "eyeblinkr"
    d = morph_name_map(TRACKED_AUS, names)
    assert d["jawOpen"] == [("jaw_drop", 1.0)]
    assert d["blendShape.eyeBlinkLeft"] == [("eyes_closed", 1.0)]
    assert d["Smile"] == [("smile", 1.0)]  # direct match on the unit key
    assert d["mouthSmileLeft"] == [("smile", 1.0)] and d["browInnerUp"] == [("inner_brow_raiser", 1.0)]
    assert "noseSneerLeft" not in d and "EyeBlink_R" not in d  # no unit for those spellings
    d = morph_name_map(TRACKED_AUS, names, user={"EyeBlink_R": "eyes_closed", "jawOpen": [["jaw_drop", 0.5], ["smile", 0.1]],
                                                 "Smile": None})
    assert d["EyeBlink_R"] == [("eyes_closed", 1.0)] and d["jawOpen"] == [("jaw_drop", 0.5), ("smile", 0.1)] and "Smile" not in d
    with pytest.raises(InputError, match="mouthKiss"):
        morph_name_map(TRACKED_AUS, names, user={"mouthKiss": "smile"})
    with pytest.raises(InputError, match="frown"):
        morph_name_map(TRACKED_AUS, names, user={"jawOpen": "frown"})


def test_face_weights_fill_and_defaults():
    tr = _track()
    au = tr.au.copy()
    au[10:15, 0] = np.nan
    au[:, 1] = np.nan  # never tracked: 0
    tr = FaceTrack(tr.fps, {}, tr.rotation_xyzw, tr.translation_m, au, tr.au_names, tr.confidence)
    fw = face_weights(tr, ["jawOpen", "browInnerUp", "cheekPuff"], defaults=[0.0, 0.0, 0.25])
    assert np.allclose(fw.times, np.arange(60) / 30)
    assert np.allclose(fw.weights[12, 0], np.interp(12, [9, 15], [au[9, 0], au[15, 0]]))
    assert np.all(fw.weights[:, 1] == 0) and np.all(fw.weights[:, 2] == 0.25)
    assert set(fw.unused_units) == set(TRACKED_AUS) - {"jaw_drop", "inner_brow_raiser"}
    assert np.isfinite(fill_curves(np.full((4, 2), np.nan))).all()


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 10**6))
def test_candide_morph_mesh_is_exactly_linear(seed):
    model = load_candide()
    rng = np.random.default_rng(seed)
    units = list(rng.choice(model.au_keys, 6, replace=False))
    w = rng.uniform(-0.5, 1.5, 6)
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    R *= np.sign(np.linalg.det(R))
    t, s = rng.normal(size=3), 0.09
    shape = rng.uniform(-0.5, 0.5, len(model.su_keys))
    base, deltas = candide_morph_targets(model, units, shape=shape, scale=s, R=R, t=t)
    ref = candide_geometry(model, shape, dict(zip(units, w)), scale=s, R=R, t=t)
    assert np.abs(base + np.tensordot(w, deltas, axes=1) - ref).max() < 1e-12


def test_face_curves_onto_arkit_targets(bare_default_character, tmp_path, assert_valid, three_load):
    """A character with its own ARKit-named morph targets gets the face.json curves by name."""
    sk = bare_default_character.skeleton
    v = np.array([[0, 1.5, 0.1], [0.1, 1.5, 0.1], [0, 1.6, 0.1]], float)
    jj = np.zeros((3, 4), int)
    jj[:, 0] = sk.index("head")
    ww = np.zeros((3, 4))
    ww[:, 0] = 1
    names = ("jawOpen", "eyeBlinkLeft", "eyeBlinkRight", "cheekPuff")
    d = np.random.default_rng(1).normal(0, 0.005, (4, 3, 3))
    c = build_character(sk, [MeshData("head", v, [[0, 1, 2]], jj, ww, morph_names=names, morph_deltas=d)])
    tr = _track()
    ms = c.morph_sets[0]
    fw = face_weights(tr, ms.names, defaults=ms.defaults)
    write_glb(tmp_path / "f.glb", c, morph=[MorphCurves(ms.node, fw.times, fw.weights)])
    assert_valid(tmp_path / "f.glb")
    ch = read_clips(load_gltf(tmp_path / "f.glb"))[0].channels[0]
    got = sample_channel(ch, fw.times.astype(np.float32))
    k = {u: i for i, u in enumerate(tr.au_names)}
    assert np.abs(got[:, 0] - tr.au[:, k["jaw_drop"]]).max() <= 1e-3 + 1e-7
    assert np.abs(got[:, 1] - tr.au[:, k["eyes_closed"]]).max() <= 1e-3 + 1e-7
    assert np.abs(got[:, 2] - got[:, 1]).max() <= 2e-3 + 1e-7 and np.abs(got[:, 3]).max() == 0
    out = three_load(tmp_path / "f.glb", [1.0])
    assert out["meshes"][0]["dictionary"] == {n: i for i, n in enumerate(names)}
    assert np.allclose(out["samples"][0]["influences"][0], fw.weights[30], atol=1.2e-3)
