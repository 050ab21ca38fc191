"""Retargeting: rest-pose alignment, root scaling, foot contacts kept by IK; CMU walk onto CesiumMan."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from capture.errors import RetargetError
from retarget.gltf_read import read_character
from retarget.gltf_write import build_character, write_glb
from retarget.retarget import _AIM, canonical_tpose, fill_untracked, foot_slide, resample, retarget
from tracking.body import quaternion as qn
from tracking.body.kinematics import motion_forward_kinematics
from tracking.body.motion import Motion
from tracking.body.skeleton import Skeleton, default_skeleton


def _boxes_character(sk, name="boxes"):
    from retarget.character import MeshData

    P = sk.rest_positions_m()
    V = sk.n_joints * 3
    v = np.repeat(P, 3, axis=0) + np.tile([[0, 0, 0], [0.02, 0, 0], [0, 0.02, 0]], (sk.n_joints, 1))
    jj = np.zeros((V, 4), int)
    jj[:, 0] = np.repeat(np.arange(sk.n_joints), 3)
    ww = np.zeros((V, 4))
    ww[:, 0] = 1
    return build_character(sk, [MeshData(name, v, np.arange(V).reshape(-1, 3), jj, ww)], name=name)


def _bone_dirs(P, pairs_parent_child):
    out = []
    for a, b in pairs_parent_child:
        d = P[:, b] - P[:, a]
        out.append(d / np.linalg.norm(d, axis=-1, keepdims=True))
    return np.stack(out, 1)


def test_identity_retarget(walk, bare_default_character):
    r = retarget(walk, bare_default_character, contacts=False)
    assert r.scale == pytest.approx(1.0) and r.reference_frame == -1
    assert len(r.joint_map.pairs) == 21
    dots = np.abs(np.sum(r.motion.rotations_xyzw * walk.rotations_xyzw, axis=-1))
    assert np.abs(dots - 1).max() < 1e-12
    P0, _ = motion_forward_kinematics(walk)
    P1, _ = motion_forward_kinematics(r.motion)
    d = P1 - P0
    assert np.abs(d - d[:, :1]).max() < 1e-9  # same pose; only a constant vertical shift of the root is allowed
    assert np.abs(d[:, 0, [0, 2]]).max() < 1e-9 and np.ptp(d[:, 0, 1]) < 1e-9 and abs(d[0, 0, 1]) < 0.01


def test_canonical_tpose_of_a_tpose_is_itself():
    sk = default_skeleton()
    from retarget.mapping import find_roles

    R = np.broadcast_to(np.eye(3), (21, 3, 3))
    T = canonical_tpose(sk, R, sk.rest_positions_m(), find_roles(sk).joints)
    ang = np.degrees(np.arccos(np.clip((np.trace(T, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    feet = [sk.index(n) for n in ("l_ankle", "l_toe", "r_ankle", "r_toe")]
    assert np.delete(ang, feet).max() < 1e-9  # only the feet get their canonical pitch
    assert ang[feet].max() < 6.0


def _rerest(motion: Motion, rng) -> Motion:
    """The same motion on a skeleton whose rest pose is garbage: each joint's frame turned by a
    random rotation Q_j (offsets re-expressed, rotations compensated), like Character Creator BVHs."""
    sk = motion.skeleton
    J = sk.n_joints
    Q = qn.quat_to_matrix(qn.quat_normalize(rng.normal(size=(J, 4))))
    off = sk.rest_offsets_m.copy()
    for j in range(1, J):
        off[j] = Q[sk.parents[j]].T @ sk.rest_offsets_m[j]
    R = qn.quat_to_matrix(motion.rotations_xyzw)
    Rn = np.empty_like(R)
    Rn[:, 0] = R[:, 0] @ Q[0]
    for j in range(1, J):
        Rn[:, j] = Q[sk.parents[j]].T @ R[:, j] @ Q[j]
    weird = Skeleton(sk.joint_names, sk.parents, off)
    return Motion(weird, motion.fps, motion.root_translation_m, qn.matrix_to_quat(Rn))


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 10**6))
def test_rest_pose_alignment_with_a_garbage_rest(walk, bare_default_character, seed):
    """A source whose rest pose means nothing still drives the target's bones exactly: the
    retargeted joint positions (relative to the root) equal the original walk's."""
    src = _rerest(walk, np.random.default_rng(seed))
    P_src, _ = motion_forward_kinematics(src)
    P0, _ = motion_forward_kinematics(walk)
    assert np.abs(P_src - P0).max() < 1e-9  # same motion, other rest pose
    r = retarget(src, bare_default_character, contacts=False)
    assert r.reference_frame >= 0  # the rest failed the upright check; a frame was used
    P1, _ = motion_forward_kinematics(r.motion)
    rel0, rel1 = P0 - P0[:, :1], P1 - P1[:, :1]
    assert np.abs(rel1 - rel0).max() < 1e-6
    assert np.abs((P1 - P0)[:, 0, [0, 2]]).max() < 1e-6


def _apose(sk: Skeleton, deg=40.0) -> Skeleton:
    off = sk.rest_offsets_m.copy()
    for side, sgn in (("l", 1), ("r", -1)):
        R = qn.quat_to_matrix(qn.quat_from_axis_angle([0, 0, 1], np.deg2rad(-sgn * deg)))
        for n in ("elbow", "wrist"):
            j = sk.index(f"{side}_{n}")
            off[j] = R @ off[j]
    return Skeleton(sk.joint_names, sk.parents, off)


def test_tpose_source_onto_apose_target():
    """Rest poses differ (T vs A): a source standing in its T-pose puts the A-pose target in a T-pose."""
    sk = default_skeleton()
    target = _boxes_character(_apose(sk))
    F = 3
    src = Motion(sk, 30.0, np.tile(sk.rest_offsets_m[0], (F, 1)), np.tile(qn.quat_identity(), (F, 21, 1)))
    r = retarget(src, target, contacts=False)
    P, _ = motion_forward_kinematics(r.motion)
    for side, sgn in (("l", 1), ("r", -1)):
        d = P[:, sk.index(f"{side}_wrist")] - P[:, sk.index(f"{side}_shoulder")]
        assert np.allclose(d / np.linalg.norm(d, axis=1, keepdims=True), [sgn, 0, 0], atol=1e-9)


def test_root_scaled_by_leg_length(walk):
    small = _boxes_character(default_skeleton(1.4), "small")
    r = retarget(walk, small, contacts=False)
    assert r.scale == pytest.approx(1.4 / 1.75)
    P0, _ = motion_forward_kinematics(walk)
    P1, _ = motion_forward_kinematics(r.motion)
    assert np.allclose(P1[:, 0, [0, 2]], r.scale * P0[:, 0, [0, 2]], atol=1e-9)  # horizontal path scaled
    assert np.allclose(np.ptp(P1[:, 0, 1]), r.scale * np.ptp(P0[:, 0, 1]), rtol=1e-9)  # bob scaled
    assert np.allclose(P1 - P1[:, :1], r.scale * (P0 - P0[:, :1]), atol=1e-9)  # same pose, scaled


def _planted_motion(F=150, fps=60.0):
    """A source with exact foot contacts (made with retarget.ik): the pelvis sways and bobs while
    both feet stay planted, the left foot steps forward 0.25 m over frames 60-90."""
    from retarget.ik import solve_limb

    sk = default_skeleton()
    t = np.arange(F) / fps
    root = np.stack([0.04 * np.sin(2 * np.pi * 0.8 * t), 0.92 + 0.015 * np.sin(2 * np.pi * 1.6 * t), 0.12 * t], 1)
    rot = np.tile(qn.quat_identity(), (F, sk.n_joints, 1))
    rot[:, 0] = qn.quat_from_axis_angle([0, 1, 0], 0.1 * np.sin(2 * np.pi * 0.8 * t))
    P_rest = sk.rest_positions_m()
    feet = {"l": P_rest[sk.index("l_ankle")] + [0, 0, 0.05], "r": P_rest[sk.index("r_ankle")] + [0, 0, 0.1]}
    for f in range(F):
        for side, base in feet.items():
            target = base.copy()
            if side == "l" and f >= 60:
                u = min((f - 60) / 30, 1.0)
                target = base + [0, 0.08 * np.sin(np.pi * u), 0.25 * (0.5 - 0.5 * np.cos(np.pi * u))]
            chain = [sk.index(f"{side}_{n}") for n in ("hip", "knee", "ankle")]
            pole = root[f] + [0, -0.5, 1.0]
            res = solve_limb(sk, root[f], rot[f], chain, target, method="two_bone", pole_world=pole)
            rot[f] = res.rotations_xyzw
            # keep the foot level (world orientation identity) so the toe is planted too
            _, Rw = motion_forward_kinematics(Motion(sk, fps, root[f:f + 1], rot[f:f + 1]))
            rot[f, chain[2]] = qn.quat_conj(Rw[0, chain[1]])
    return Motion(sk, fps, root, rot)


def _odd_proportions() -> Skeleton:
    sk = _apose(default_skeleton(1.5))
    off = sk.rest_offsets_m.copy()
    for side in "lr":
        off[sk.index(f"{side}_hip")][0] *= 1.6  # wide hips
        off[sk.index(f"{side}_ankle")] *= 0.8  # short shins
    return Skeleton(sk.joint_names, sk.parents, off)


def test_contacts_kept_on_a_differently_proportioned_target():
    """Planted source feet, a target with other proportions: without IK its feet slide; with the
    contact IK they stand still during every detected contact."""
    src = _planted_motion()
    Ps = motion_forward_kinematics(src)[0]
    tgt = _boxes_character(_odd_proportions())
    off = retarget(src, tgt, contacts=False)
    on = retarget(src, tgt)
    names = tgt.skeleton.joint_names
    assert on.ik["frames"] > 0
    runs_l = on.contacts["l_ankle"]
    assert len(runs_l) == 2 and runs_l[0][0] == 0 and runs_l[0][1] <= 62 and runs_l[1][1] == 150  # the step
    assert on.contacts["r_ankle"] == ((0, 150),)
    P_off = motion_forward_kinematics(off.motion)[0]
    P_on = motion_forward_kinematics(on.motion)[0]
    for jn, runs in on.contacts.items():
        m = np.zeros(src.n_frames, bool)
        for a, b in runs:
            m[a:b] = True
        j = names.index(jn)
        assert foot_slide(Ps[:, j], m) < 1e-9  # the source really is planted there
        assert foot_slide(P_on[:, j], m) < 1e-6
        if jn.endswith("ankle"):
            assert foot_slide(P_off[:, j], m) > 0.01
    for j in range(1, 21):  # bones keep their lengths
        L = np.linalg.norm(P_on[:, j] - P_on[:, tgt.skeleton.parents[j]], axis=1)
        assert np.ptp(L) < 1e-9
    upper = [names.index(n) for n in ("neck", "head", "l_wrist", "r_wrist")]  # upper body untouched
    assert np.abs((P_on - P_on[:, :1])[:, upper] - (P_off - P_off[:, :1])[:, upper]).max() < 1e-9


def test_per_frame_ik_agrees_with_the_vectorised_solver():
    src = _planted_motion(90)
    tgt = _boxes_character(_odd_proportions())
    a = retarget(src, tgt, ik_method="analytic")
    b = retarget(src, tgt, ik_method="two_bone")
    Pa, _ = motion_forward_kinematics(a.motion)
    Pb, _ = motion_forward_kinematics(b.motion)
    assert np.abs(Pa - Pb).max() < 1e-6


def test_fill_untracked_and_resample(walk):
    rot = walk.rotations_xyzw.copy()
    root = walk.root_translation_m.copy()
    rot[10:14] = np.nan
    root[10:14] = np.nan
    rot[:2] = np.nan
    root[:2] = np.nan
    filled = fill_untracked(walk.replace(rotations_xyzw=rot, root_translation_m=root))
    assert filled.tracked().all()
    u = (12 - 9) / 5
    assert np.allclose(filled.root_translation_m[12], (1 - u) * root[9] + u * root[14])
    assert np.allclose(filled.rotations_xyzw[0], walk.rotations_xyzw[2])
    half = resample(walk, 30.0)
    assert half.n_frames == 60 and np.allclose(half.rotations_xyzw, walk.rotations_xyzw[::2])
    up = resample(walk, 120.0)
    assert up.n_frames == 239 and np.allclose(up.root_translation_m[1], walk.root_translation_m[:2].mean(0))
    with pytest.raises(RetargetError, match="no tracked frame"):
        fill_untracked(walk.replace(rotations_xyzw=np.full_like(rot, np.nan)))


@pytest.mark.parametrize("interpolation", ["LINEAR", "CUBICSPLINE"])
def test_cmu_walk_onto_cesiumman(cmu_walk, characters, tmp_path, assert_valid, three_load, own_fk, interpolation):
    """The issue's acceptance case, checked on the written file (with either sampler)."""
    c = read_character(characters / "CesiumMan.glb")
    r = retarget(cmu_walk, c)
    out = tmp_path / "walk.glb"
    contacts = {k: [list(x) for x in v] for k, v in r.contacts.items()}
    rep = write_glb(out, c, r.motion, extras={"contacts": contacts}, interpolation=interpolation)
    print(f"{interpolation}: {rep['key_ratio']:.1%} of the keys kept")
    assert_valid(out, allowed=("NODE_SKINNED_MESH_NON_ROOT",))  # CesiumMan has that warning itself
    # the clip: 171 frames at 60 fps
    clip_s = 170 / 60
    three = three_load(out, [0.0, 0.5, 1.0, 2.0, clip_s])
    assert len(three["clips"]) == 1 and three["clips"][0]["duration"] == pytest.approx(clip_s, abs=1e-6)
    assert {t["type"] for t in three["clips"][0]["tracks"]} <= {"quaternion", "vector"}
    # three.js plays it: its bones match our own FK of the written file
    ref = own_fk(out, [s["t"] for s in three["samples"]])
    for k, s in enumerate(three["samples"]):
        for name, p in zip(three["bones"], s["bones"]):
            if name in ref:
                assert np.allclose(p, ref[name][k], atol=1e-5), (name, s["t"])
    moved = np.linalg.norm(np.array(three["samples"][-1]["bones"]) - np.array(three["samples"][0]["bones"]), axis=1)
    assert moved.max() > 1.5  # it walks
    # feet during the detected contacts: slide at most 10 mm, from the test's own FK of the file
    times = np.arange(171) / 60
    P = own_fk(out, times)
    worst = 0.0
    assert set(contacts) == {"leg_joint_L_3", "leg_joint_R_3", "leg_joint_L_5", "leg_joint_R_5"}
    for name, runs in contacts.items():
        assert len(runs) >= 2
        m = np.zeros(171, bool)
        for a, b in runs:
            m[a:b] = True
        worst = max(worst, foot_slide(P[name], m))
    print(f"CMU walk on CesiumMan: worst foot slide during contacts {worst * 1e3:.2f} mm")
    assert worst <= 0.010
    if interpolation == "CUBICSPLINE":
        assert {t["interpolation"] for t in three["clips"][0]["tracks"]} == {"CUBICSPLINE"}
        return
    # and the retarget did something: without IK the feet slide more
    r0 = retarget(cmu_walk, c, contacts=False)
    P0 = motion_forward_kinematics(r0.motion)[0]
    j = c.skeleton.index("leg_joint_L_3")
    m = np.zeros(171, bool)
    for a, b in contacts["leg_joint_L_3"]:
        m[a:b] = True
    assert foot_slide(P0[:, j], m) > 0.010


def test_limb_directions_follow_the_source(cmu_walk, characters):
    c = read_character(characters / "CesiumMan.glb")
    r = retarget(cmu_walk, c, contacts=False)
    Ps = motion_forward_kinematics(cmu_walk)[0]
    Pt = motion_forward_kinematics(r.motion)[0]
    jm = r.joint_map
    checked = 0
    for role, (aims, _) in _AIM.items():
        p = jm.pair(role)
        ch = next((jm.pair(a) for a in aims if jm.pair(a) is not None), None)
        if p is None or ch is None or role in ("spine", "neck"):  # source has extra spine/neck joints
            continue
        ds = _bone_dirs(Ps, [(p.source, ch.source)])
        dt = _bone_dirs(Pt, [(p.target, ch.target)])
        assert np.abs(ds - dt).max() < 1e-9  # unit directions equal
        checked += 1
    assert checked == 10


def test_fox_refused_then_partial_with_a_user_map(cmu_walk, characters, tmp_path, assert_valid):
    fox = read_character(characters / "Fox.glb")
    with pytest.raises(RetargetError, match="Fox.glb.*could not map.*chest"):
        retarget(cmu_walk, fox)
    um = {"CC_Base_Hip": "b_Hip_01", "CC_Base_Waist": "b_Spine01_02", "CC_Base_Spine02": "b_Spine02_03",
          "CC_Base_Head": "b_Head_05", "CC_Base_L_Upperarm": "b_LeftUpperArm_09", "CC_Base_R_Upperarm": "b_RightUpperArm_06"}
    r = retarget(cmu_walk, fox, user_map=um)
    assert len(r.joint_map.pairs) >= len(um)
    rep = write_glb(tmp_path / "fox.glb", fox, r.motion)
    assert_valid(tmp_path / "fox.glb")
    assert rep["channels"] >= len(um)
    assert r.scale == pytest.approx(36.9 / 0.976, rel=0.05)  # the fox is in centimetre-ish units
