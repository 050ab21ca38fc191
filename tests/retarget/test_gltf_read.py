"""Reading glTF characters: skins, hierarchy, bind pose, IBMs, morph targets, animations."""

from __future__ import annotations

import numpy as np
import pygltflib
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from capture.errors import FileFormatError
from retarget.gltf_read import (
    Channel,
    character_from_gltf,
    clip_motion,
    load_gltf,
    read_accessor,
    read_character,
    read_clips,
    sample_channel,
)
from retarget.gltf_write import GltfBuilder
from tracking.body import quaternion as qn
from tracking.body.kinematics import global_transforms, motion_global_transforms

CESIUM_JOINTS = (
    "Skeleton_torso_joint_1", "Skeleton_torso_joint_2", "torso_joint_3", "Skeleton_neck_joint_1", "Skeleton_neck_joint_2",
    "Skeleton_arm_joint_L__4_", "Skeleton_arm_joint_L__3_", "Skeleton_arm_joint_L__2_", "Skeleton_arm_joint_R",
    "Skeleton_arm_joint_R__2_", "Skeleton_arm_joint_R__3_", "leg_joint_L_1", "leg_joint_L_2", "leg_joint_L_3",
    "leg_joint_L_5", "leg_joint_R_1", "leg_joint_R_2", "leg_joint_R_3", "leg_joint_R_5",
)  # fmt: skip


def test_cesiumman_skeleton_and_bind_pose(characters):
    c = read_character(characters / "CesiumMan.glb")
    sk = c.skeleton
    assert sk.n_joints == 19 and set(sk.joint_names) == set(CESIUM_JOINTS)
    assert sk.joint_names[0] == "Skeleton_torso_joint_1" and sk.parents[0] == -1
    assert all(0 <= p < j for j, p in enumerate(sk.parents) if j)
    doc = c.gltf
    # every skin joint is in the skeleton, parent links follow the node tree
    assert sorted(c.joint_nodes) == sorted(doc.skins[0].joints)
    for j in range(1, sk.n_joints):
        assert c.joint_nodes[j] in doc.nodes[c.joint_nodes[sk.parents[j]]].children
    # the bind pose from the IBMs: T_world_joint_bind @ IBM is the same matrix for every joint
    T = global_transforms(sk, sk.rest_offsets_m[0], c.bind_rotations_xyzw)
    ibm = read_accessor(doc, doc.skins[0].inverseBindMatrices).reshape(-1, 4, 4).transpose(0, 2, 1)
    k = {n: i for i, n in enumerate(c.joint_nodes)}
    M = np.stack([T[k[n]] @ ibm[i] for i, n in enumerate(doc.skins[0].joints)])
    assert np.abs(M - M[0]).max() < 1e-5
    # ... and it turns CesiumMan's Z-up mesh Y-up; the feet stand on the floor
    assert np.allclose(M[0][:3, :3] @ [0, 0, 1], [0, 1, 0], atol=1e-6)
    assert abs(c.ground_y) < 1e-4
    P = T[:, :3, 3]
    assert P[sk.index("Skeleton_neck_joint_2"), 1] > P[0, 1] > P[sk.index("leg_joint_L_3"), 1]
    assert P[sk.index("leg_joint_L_1"), 0] > 0 > P[sk.index("leg_joint_R_1"), 0]  # left is +X


def test_clip_motion_matches_independent_fk(characters, own_fk):
    """Our reader + FK against a pygltflib/scipy-only FK of CesiumMan's own walk."""
    c = read_character(characters / "CesiumMan.glb")
    clip = read_clips(c.gltf)[0]
    assert len(clip.channels) == 57 and clip.duration == pytest.approx(2.0, abs=1e-4)
    m = clip_motion(c, clip, fps=24)
    P = motion_global_transforms(m)[..., :3, 3]
    ref = own_fk(characters / "CesiumMan.glb", m.times_s())
    err = max(np.abs(P[:, j] - ref[n]).max() for j, n in enumerate(c.skeleton.joint_names))
    assert err < 1e-5


def test_fox_and_riggedsimple(characters):
    fox = read_character(characters / "Fox.glb")
    assert fox.skeleton.n_joints == 24 and fox.skeleton.joint_names[0] == "_rootJoint"
    assert [cl.name for cl in read_clips(fox.gltf)] == ["Survey", "Walk", "Run"]
    rs = read_character(characters / "RiggedSimple.glb")  # joints stored as matrices
    assert rs.skeleton.joint_names == ("Bone", "Bone.001")
    T = global_transforms(rs.skeleton, rs.skeleton.rest_offsets_m[0], rs.rest_rotations_xyzw)
    ref = load_gltf(characters / "RiggedSimple.glb")
    from retarget.gltf_read import scene_world_matrices

    W = scene_world_matrices(ref)
    assert np.allclose(T[0], W[rs.joint_nodes[0]], atol=1e-6) and np.allclose(T[1], W[rs.joint_nodes[1]], atol=1e-6)


def test_morph_target_names(bare_default_character, tmp_path, assert_valid):
    from retarget.character import MeshData
    from retarget.gltf_write import build_character, write_glb

    sk = bare_default_character.skeleton
    v = np.array([[0, 1.5, 0.1], [0.1, 1.5, 0.1], [0, 1.6, 0.1]], float)
    jj = np.zeros((3, 4), int)
    jj[:, 0] = sk.index("head")
    ww = np.zeros((3, 4))
    ww[:, 0] = 1
    d = np.zeros((2, 3, 3))
    d[0, 2, 1] = 0.01
    d[1, 1, 2] = 0.02
    c = build_character(sk, [MeshData("tri", v, [[0, 1, 2]], jj, ww, morph_names=("jawOpen", "eyeBlinkLeft"), morph_deltas=d)])
    write_glb(tmp_path / "m.glb", c)
    assert_valid(tmp_path / "m.glb")
    back = read_character(tmp_path / "m.glb")
    assert back.morph_target_names == ("jawOpen", "eyeBlinkLeft")
    ms = back.morph_sets[0]
    prim = back.gltf.meshes[ms.mesh].primitives[0]
    assert np.allclose(read_accessor(back.gltf, prim.targets[1]["POSITION"]), d[1], atol=1e-7)


def _doc_with_accessor(array, component, normalized=False, sparse=None):
    doc = pygltflib.GLTF2(asset=pygltflib.Asset(version="2.0"))
    b = GltfBuilder(doc)
    i = b.accessor(array.astype(component), normalized=normalized)
    if sparse is not None:
        idx, vals = sparse
        acc = doc.accessors[i]
        ind = pygltflib.AccessorSparseIndices(bufferView=b.view(np.asarray(idx, np.uint16).tobytes()), componentType=5123)
        val = pygltflib.AccessorSparseValues(bufferView=b.view(np.asarray(vals, component).tobytes()))
        acc.sparse = pygltflib.Sparse(count=len(idx), indices=ind, values=val)
    b.finish()
    return doc, i


def test_read_accessor_normalized_and_sparse():
    doc, i = _doc_with_accessor(np.array([[0, 127], [-127, -128]]), np.int8, normalized=True)
    assert np.allclose(read_accessor(doc, i), [[0, 1], [-1, -1]])  # max(c / 127, -1)
    doc, i = _doc_with_accessor(np.array([[0, 255, 51]]), np.uint8, normalized=True)
    assert np.allclose(read_accessor(doc, i), [[0, 1, 0.2]])
    doc, i = _doc_with_accessor(np.zeros((4, 3)), np.float32, sparse=([1, 3], [[1, 2, 3], [4, 5, 6]]))
    assert np.allclose(read_accessor(doc, i), [[0, 0, 0], [1, 2, 3], [0, 0, 0], [4, 5, 6]])


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(0.0, 1.0), min_size=1, max_size=5), st.integers(0, 10**6))
def test_sample_channel_linear_slerp_step_cubic(us, seed):
    rng = np.random.default_rng(seed)
    kt = np.cumsum(rng.uniform(0.1, 1.0, 4))
    q = qn.quat_normalize(rng.normal(size=(4, 4)))
    t = kt[1] + np.array(us) * (kt[2] - kt[1])
    u = (t - kt[1]) / (kt[2] - kt[1])
    lin = sample_channel(Channel(0, "rotation", kt, q, "LINEAR"), t)
    assert np.allclose(np.abs(np.sum(lin * qn.quat_slerp(q[1], q[2], u), -1)), 1, atol=1e-9)
    v = rng.normal(size=(4, 3))
    assert np.allclose(sample_channel(Channel(0, "translation", kt, v, "LINEAR"), t), v[1] + u[:, None] * (v[2] - v[1]))
    step = sample_channel(Channel(0, "translation", kt, v, "STEP"), t)
    assert np.allclose(step, np.where((t >= kt[2])[:, None], v[2], v[1]))
    # CUBICSPLINE (glTF Appendix C) with tangents a (in), b (out)
    a, b = rng.normal(size=(4, 3)), rng.normal(size=(4, 3))
    cv = np.stack([a, v, b], axis=1)
    dt = kt[2] - kt[1]
    ref = ((2 * u**3 - 3 * u**2 + 1)[:, None] * v[1] + (dt * (u**3 - 2 * u**2 + u))[:, None] * b[1]
           + (-2 * u**3 + 3 * u**2)[:, None] * v[2] + (dt * (u**3 - u**2))[:, None] * a[2])
    assert np.allclose(sample_channel(Channel(0, "translation", kt, cv, "CUBICSPLINE"), t), ref)
    # clamped outside the keys
    assert np.allclose(sample_channel(Channel(0, "translation", kt, v, "LINEAR"), [0.0, kt[-1] + 5]), v[[0, -1]])


def test_errors_name_the_problem(tmp_path, characters):
    with pytest.raises(FileFormatError, match="not found"):
        read_character(tmp_path / "missing.glb")
    (tmp_path / "junk.glb").write_bytes(b"glTF\x02\x00\x00\x00garbage")
    with pytest.raises(FileFormatError, match="junk.glb"):
        read_character(tmp_path / "junk.glb")
    doc = load_gltf(characters / "CesiumMan.glb")
    doc.skins = []
    with pytest.raises(FileFormatError, match="has no skin"):
        character_from_gltf(doc, source="noskin.glb")
