"""Writing animated characters as .glb: validity, round trips, reduction bounds, morph weights."""

from __future__ import annotations

import numpy as np
import pytest

from capture.errors import RetargetError
from retarget.character import MeshData
from retarget.gltf_read import clip_motion, load_gltf, read_accessor, read_character, read_clips, sample_channel
from retarget.gltf_write import MorphCurves, build_character, write_glb
from retarget.keyframes import ReductionBounds
from tracking.body import quaternion as qn
from tracking.body.kinematics import motion_forward_kinematics
from tracking.body.motion import Motion


def _chain_bound(skeleton, rot_tol, trans_tol):
    """First-order bound on each joint's world position error when every local rotation is off by
    at most rot_tol (radians) and the root translation by trans_tol: the error at joint a rotates
    the subtree about a, moving j by at most rot_tol * (bone lengths from a to j)."""
    off = np.linalg.norm(skeleton.rest_offsets_m, axis=1)
    out = np.empty(skeleton.n_joints)
    for j in range(skeleton.n_joints):
        total, length, a = 0.0, 0.0, j
        while skeleton.parents[a] >= 0:
            length += off[a]
            a = skeleton.parents[a]
            total += length  # ancestor a is `length` away along the chain
        out[j] = trans_tol + rot_tol * total
    return out * 1.01


def test_round_trip_before_and_after_reduction(walk, bare_default_character, tmp_path, assert_valid):
    c = bare_default_character
    P0, _ = motion_forward_kinematics(walk)
    rep = write_glb(tmp_path / "full.glb", c, walk, reduce=False)
    assert rep["keys"] == rep["keys_in"] == walk.n_frames * rep["channels"]
    assert_valid(tmp_path / "full.glb")
    m = clip_motion(read_character(tmp_path / "full.glb"))
    assert m.n_frames == walk.n_frames and m.fps == walk.fps
    P1, _ = motion_forward_kinematics(m)
    assert np.abs(P1 - P0).max() < 1e-4  # 0.1 mm (float32 storage: about 1e-7 m)
    assert np.abs(P1 - P0).max() < 2e-6

    rep = write_glb(tmp_path / "red.glb", c, walk)
    assert_valid(tmp_path / "red.glb")
    assert rep["keys"] < rep["keys_in"] and rep["max_error"]["rotation_deg"] <= 0.1
    P2, _ = motion_forward_kinematics(clip_motion(read_character(tmp_path / "red.glb")))
    err = np.linalg.norm(P2 - P0, axis=-1).max(axis=0)
    bound = _chain_bound(walk.skeleton, np.deg2rad(0.1), 1e-4)
    assert np.all(err <= bound), (err / bound).max()


def test_cubicspline_option(walk, bare_default_character, tmp_path, assert_valid, three_load):
    c = bare_default_character
    rep = write_glb(tmp_path / "cubic.glb", c, walk, interpolation="CUBICSPLINE")
    assert_valid(tmp_path / "cubic.glb")
    clips = read_clips(load_gltf(tmp_path / "cubic.glb"))
    assert {ch.interpolation for ch in clips[0].channels} == {"CUBICSPLINE"}
    P0, _ = motion_forward_kinematics(walk)
    P2, _ = motion_forward_kinematics(clip_motion(read_character(tmp_path / "cubic.glb")))
    err = np.linalg.norm(P2 - P0, axis=-1).max(axis=0)
    assert np.all(err <= _chain_bound(walk.skeleton, np.deg2rad(0.1), 1e-4))
    times = [0.25, 0.5, 1.0]
    out = three_load(tmp_path / "cubic.glb", times)
    assert {t["interpolation"] for t in out["clips"][0]["tracks"]} == {"CUBICSPLINE"}
    # three.js's cubic interpolant and ours (retarget.gltf_read) agree on the written keys
    ours, _ = motion_forward_kinematics(clip_motion(read_character(tmp_path / "cubic.glb"), fps=4))
    for s in out["samples"]:
        f = int(round(s["t"] * 4))
        P3 = np.array([s["bones"][out["bones"].index(n)] for n in walk.skeleton.joint_names])
        assert np.abs(P3 - ours[f]).max() < 1e-5
    assert rep["keys"] < rep["keys_in"]


def test_file_rules_on_cesiumman(characters, cmu_walk, tmp_path, assert_valid):
    """Asset block kept, old animation and its data gone, skin data intact, unit one-hemisphere
    quaternions, exact float32 time bounds, own times per sampler."""
    from retarget.retarget import retarget

    src = characters / "CesiumMan.glb"
    c = read_character(src)
    res = retarget(cmu_walk, c)
    rep = write_glb(tmp_path / "out.glb", c, res.motion)
    assert_valid(tmp_path / "out.glb", allowed=("NODE_SKINNED_MESH_NON_ROOT",))
    doc, orig = load_gltf(tmp_path / "out.glb"), load_gltf(src)
    assert doc.asset.generator == "COLLADA2GLTF" == orig.asset.generator
    assert len(doc.animations) == 1 and doc.animations[0].extras["frames"] == 171
    # only the data meshes, skins and images use is copied (the old animation's is dropped)
    prim = orig.meshes[0].primitives[0]
    kept_acc = [v for v in vars(prim.attributes).values() if isinstance(v, int)] + [prim.indices, orig.skins[0].inverseBindMatrices]
    kept_views = {orig.accessors[a].bufferView for a in kept_acc} | {im.bufferView for im in orig.images}
    base = sum(orig.bufferViews[v].byteLength for v in kept_views)
    new_anim_bytes = sum(doc.bufferViews[doc.accessors[a].bufferView].byteLength
                         for s in doc.animations[0].samplers for a in {s.input, s.output})
    assert len(doc.binary_blob()) <= base + new_anim_bytes + 4 * len(doc.bufferViews)
    # mesh and skin data copied unchanged
    po, pn = orig.meshes[0].primitives[0], doc.meshes[0].primitives[0]
    for k in ("POSITION", "NORMAL", "TEXCOORD_0", "JOINTS_0", "WEIGHTS_0"):
        assert np.array_equal(read_accessor(orig, getattr(po.attributes, k)), read_accessor(doc, getattr(pn.attributes, k)))
    assert np.array_equal(read_accessor(orig, orig.skins[0].inverseBindMatrices), read_accessor(doc, doc.skins[0].inverseBindMatrices))
    inputs = set()
    for s, ch in zip(doc.animations[0].samplers, doc.animations[0].channels):
        acc = doc.accessors[s.input]
        t = read_accessor(doc, s.input)[:, 0].astype(np.float32)
        assert acc.min == [float(t.min())] and acc.max == [float(t.max())] and np.all(np.diff(t) > 0) and t[0] == 0.0
        assert t[-1] == np.float32(170 / 60)
        assert doc.bufferViews[acc.bufferView].byteStride is None
        inputs.add(s.input)
        if ch.target.path == "rotation":
            q = read_accessor(doc, s.output)
            assert np.abs(np.linalg.norm(q, axis=1) - 1).max() < 1e-6
            assert np.all(np.sum(q[1:] * q[:-1], axis=1) >= 0)
    assert len(inputs) > 1  # channels keep their own key times
    assert rep["max_error"]["rotation_deg"] <= 0.1 and rep["max_error"]["translation_m"] <= 1e-4


def test_matrix_joints_are_written_as_trs(characters, tmp_path, assert_valid):
    c = read_character(characters / "RiggedSimple.glb")
    m = clip_motion(c, 0, fps=24)
    write_glb(tmp_path / "rs.glb", c, m)
    assert_valid(tmp_path / "rs.glb", allowed=("NODE_SKINNED_MESH_NON_ROOT",))
    doc = load_gltf(tmp_path / "rs.glb")
    animated = {ch.target.node for ch in doc.animations[0].channels}
    assert animated and all(doc.nodes[n].matrix is None for n in animated)
    P0, _ = motion_forward_kinematics(m)
    P1, _ = motion_forward_kinematics(clip_motion(read_character(tmp_path / "rs.glb"), fps=24))
    assert np.abs(P1 - P0).max() < 1e-3 * np.abs(P0).max()


def test_morph_weights_channel(bare_default_character, tmp_path, assert_valid, three_load):
    sk = bare_default_character.skeleton
    v = np.array([[0, 1.5, 0.1], [0.1, 1.5, 0.1], [0, 1.6, 0.1], [0.1, 1.6, 0.1]], float)
    jj = np.zeros((4, 4), int)
    jj[:, 0] = sk.index("head")
    ww = np.zeros((4, 4))
    ww[:, 0] = 1
    d = np.zeros((2, 4, 3))
    d[0, 2:, 1] = 0.01
    d[1, :2, 2] = 0.02
    c = build_character(sk, [MeshData("face", v, [[0, 1, 2], [1, 3, 2]], jj, ww, morph_names=("jawOpen", "smile"), morph_deltas=d)])
    ms = c.morph_sets[0]
    t = np.arange(90) / 30.0
    w = np.stack([0.5 + 0.5 * np.sin(2 * t), np.clip(np.cos(t), 0, 1)], axis=1)
    rep = write_glb(tmp_path / "w.glb", c, morph=[MorphCurves(ms.node, t, w)], extras={"note": "test"})
    assert_valid(tmp_path / "w.glb")
    doc = load_gltf(tmp_path / "w.glb")
    ch = [x for x in read_clips(doc)[0].channels if x.path == "weights"]
    assert len(ch) == 1 and ch[0].node == ms.node
    assert np.abs(sample_channel(ch[0], t.astype(np.float32)) - w).max() <= 1e-3 + 1e-7
    assert doc.meshes[ms.mesh].extras["targetNames"] == ["jawOpen", "smile"]
    assert rep["max_error"]["weight"] <= 1e-3 and doc.animations[0].extras["note"] == "test"
    out = three_load(tmp_path / "w.glb", [0.0, 1.0, 2.0])
    face = next(m for m in out["meshes"] if m["name"] == "face")
    assert face["dictionary"] == {"jawOpen": 0, "smile": 1}
    k = out["meshes"].index(face)
    for s in out["samples"]:
        i = int(round(s["t"] * 30))
        assert np.allclose(s["influences"][k], w[i], atol=1.2e-3)


def test_constant_channels_are_not_written(bare_default_character, tmp_path, assert_valid):
    sk = bare_default_character.skeleton
    F = 30
    rot = np.tile(qn.quat_identity(), (F, sk.n_joints, 1))
    rot[:, sk.index("l_elbow")] = qn.quat_from_axis_angle([0, 1, 0], np.linspace(0, 1, F))
    root = np.tile(sk.rest_offsets_m[0], (F, 1))
    rep = write_glb(tmp_path / "c.glb", bare_default_character, Motion(sk, 30.0, root, rot))
    assert_valid(tmp_path / "c.glb")
    assert rep["channels"] == 1 and rep["channels_skipped"] == sk.n_joints
    assert rep["per_channel"][0]["node"] == "l_elbow" and rep["per_channel"][0]["keys"] == 2  # a uniform turn


def test_bad_motion_leaves_no_file(bare_default_character, walk, tmp_path, characters):
    rot = walk.rotations_xyzw.copy()
    rot[5] = np.nan
    bad = walk.replace(rotations_xyzw=rot)
    with pytest.raises(RetargetError, match="NaN"):
        write_glb(tmp_path / "x.glb", bare_default_character, bad)
    other = read_character(characters / "CesiumMan.glb")
    with pytest.raises(RetargetError, match="not this character"):
        write_glb(tmp_path / "x.glb", other, walk)
    assert list(tmp_path.iterdir()) == []


def test_bounds_are_configurable(walk, bare_default_character, tmp_path, assert_valid):
    coarse = write_glb(tmp_path / "a.glb", bare_default_character, walk, bounds=ReductionBounds(rotation_deg=1.0, translation_m=1e-3))
    fine = write_glb(tmp_path / "b.glb", bare_default_character, walk)
    assert coarse["keys"] < fine["keys"]
    assert coarse["max_error"]["rotation_deg"] <= 1.0
    assert_valid(tmp_path / "a.glb")
    assert_valid(tmp_path / "b.glb")
