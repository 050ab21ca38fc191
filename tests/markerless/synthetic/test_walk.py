"""Procedural walk (feet on the floor, no sliding, in the volume) and BVH onto the default skeleton."""

from __future__ import annotations

import numpy as np
import pytest

from capture.errors import InputError, RetargetError
from markerless.synthetic.walk import (
    bvh_to_default_skeleton,
    map_joint_names,
    procedural_walk,
    sole_heights,
)
from tracking.body.kinematics import forward_kinematics, motion_forward_kinematics
from tracking.body.motion import Motion
from tracking.body.quaternion import quat_from_axis_angle, quat_mul
from tracking.body.skeleton import Skeleton, default_skeleton


def _fk(m):
    return motion_forward_kinematics(m)[0]


@pytest.mark.parametrize("path,seed,speed", [("circle", 0, 1.2), ("circle", 3, 0.8), ("line", 1, 1.2), ("line", 2, 1.6)])
def test_walk_feet_on_floor_without_sliding_inside_the_volume(path, seed, speed):
    fps = 30.0
    m = procedural_walk(default_skeleton(), 90, fps, speed_m_s=speed, seed=seed, path=path)
    sk = m.skeleton
    p = _fk(m)
    soles = sole_heights(sk, p)
    assert abs(soles.min()) < 0.02  # the lowest foot touches the floor
    for i in range(2):
        assert abs(soles[:, i].min()) < 0.02 and soles[:, i].min() > -0.005  # each foot; never through it
        assert soles[:, i].max() > 0.03  # and each foot lifts to swing
    # at every frame at least one foot is on the floor (walking, not running)
    assert np.all(soles.min(axis=1) < 0.01)
    # stance feet slide little: while a sole stays on the floor its ball does not move
    for i, s in enumerate("lr"):
        on = soles[:, i] < 0.002
        both = on[1:] & on[:-1]
        ball = p[:, sk.index(f"{s}_toe")][:, [0, 2]]
        slide = np.linalg.norm(np.diff(ball, axis=0), axis=1)[both]
        assert both.sum() > 10 and slide.max() < 0.003  # metres per frame at 30 fps
    # a ~3 m diameter volume centred on the origin
    assert np.linalg.norm(p[:, :, [0, 2]], axis=2).max() < 1.6
    # the body moves at about the asked speed and the pelvis bobs at a plausible height
    v = np.linalg.norm(np.diff(m.root_translation_m[:, [0, 2]], axis=0), axis=1) * fps
    assert 0.8 * speed < np.median(v) < 1.25 * speed
    y = m.root_translation_m[:, 1]
    assert 0.75 < y.min() and y.max() < 0.96 and np.ptp(y) > 0.01
    # head above the pelvis, feet below the hips
    assert np.all(p[:, sk.index("head"), 1] > p[:, 0, 1] + 0.5)
    for s in "lr":
        assert np.all(p[:, sk.index(f"{s}_ankle"), 1] < p[:, sk.index(f"{s}_hip"), 1] - 0.5)


def test_walk_arms_counter_swing_and_knees_bend_forward():
    m = procedural_walk(default_skeleton(), 120, 30.0, speed_m_s=1.2, seed=5, path="line")
    sk = m.skeleton
    p, q = motion_forward_kinematics(m)
    from tracking.body.quaternion import quat_rotate

    fwd = quat_rotate(q[:, 0], np.array([0.0, 0.0, 1.0]))
    rel = lambda j: np.einsum("fi,fi->f", p[:, sk.index(j)] - p[:, 0], fwd)  # noqa: E731
    # left wrist forward when the left ankle is back, and vice versa
    assert np.corrcoef(rel("l_wrist"), rel("l_ankle"))[0, 1] < -0.5
    assert np.corrcoef(rel("r_wrist"), rel("r_ankle"))[0, 1] < -0.5
    assert np.corrcoef(rel("l_ankle"), rel("r_ankle"))[0, 1] < -0.5
    # knees point forward: the knee is ahead of the hip-ankle line
    for s in "lr":
        h, k, a = (p[:, sk.index(f"{s}_{n}")] for n in ("hip", "knee", "ankle"))
        mid = 0.5 * (h + a)
        assert np.all(np.einsum("fi,fi->f", k - mid, fwd) > -1e-3)
    # smooth: the swinging foot peaks at 2-5 x the walking speed, nothing jerks
    speed = np.linalg.norm(np.diff(p, axis=0), axis=2) * 30.0
    assert 2.4 < speed[:, sk.index("l_ankle")].max() < 6.0
    assert speed.max() < 6.5
    assert np.linalg.norm(np.diff(p, 2, axis=0), axis=2).max() < 0.1  # metres per frame^2


def test_walk_rejects_bad_arguments():
    with pytest.raises(InputError):
        procedural_walk(default_skeleton(), 10, 30.0, path="zigzag")
    with pytest.raises(InputError):
        procedural_walk(default_skeleton(), 10, 30.0, speed_m_s=5.0)


def _z_up(m: Motion) -> Motion:
    """The same motion in a Z-up world (as a BVH exported from a Z-up tool would be)."""
    qx = quat_from_axis_angle(np.array([1.0, 0.0, 0.0]), np.pi / 2)  # +Y -> +Z
    rot = np.array(m.rotations_xyzw)
    rot[:, 0] = quat_mul(np.broadcast_to(qx, rot[:, 0].shape), rot[:, 0])
    R = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0.0]])
    return Motion(m.skeleton, m.fps, m.root_translation_m @ R.T, rot)


def test_bvh_mapping_of_the_default_skeleton_is_exact_and_handles_z_up():
    m = procedural_walk(default_skeleton(), 30, 30.0, seed=2)
    p = _fk(m)
    out = bvh_to_default_skeleton(m, centre=False, on_floor=False)
    np.testing.assert_allclose(_fk(out), p, atol=1e-9)
    out_z = bvh_to_default_skeleton(_z_up(m), centre=False, on_floor=False)
    np.testing.assert_allclose(_fk(out_z), p, atol=1e-9)
    # with a different-sized source the directions transfer and the root scales with the legs
    big = Skeleton(m.skeleton.joint_names, m.skeleton.parents, m.skeleton.rest_offsets_m * 1.2)
    mb = Motion(big, m.fps, m.root_translation_m * 1.2, m.rotations_xyzw)
    out_b = bvh_to_default_skeleton(mb, centre=False, on_floor=False)
    np.testing.assert_allclose(_fk(out_b), p, atol=1e-9)


def test_name_heuristics_for_cmu_and_mixamo_names():
    names = ["Hips", "LowerBack", "Spine", "Spine1", "Neck", "Neck1", "Head", "LeftShoulder", "LeftArm",
             "LeftForeArm", "LeftHand", "RightShoulder", "RightArm", "RightForeArm", "RightHand", "LeftUpLeg",
             "LeftLeg", "LeftFoot", "LeftToeBase", "RightUpLeg", "RightLeg", "RightFoot", "RightToeBase"]
    parents = [-1, 0, 1, 2, 3, 4, 5, 3, 7, 8, 9, 3, 11, 12, 13, 0, 15, 16, 17, 0, 19, 20, 21]
    sk = Skeleton(tuple(names), tuple(parents), np.ones((len(names), 3)) * 0.1)
    mp = map_joint_names(sk)
    assert mp["pelvis"] == "Hips" and mp["neck"] == "Neck" and mp["head"] == "Head"
    assert mp["l_clavicle"] == "LeftShoulder" and mp["l_shoulder"] == "LeftArm"  # CMU's "shoulder" is the clavicle
    assert mp["r_elbow"] == "RightForeArm" and mp["r_wrist"] == "RightHand"
    assert mp["l_hip"] == "LeftUpLeg" and mp["l_knee"] == "LeftLeg" and mp["l_ankle"] == "LeftFoot"
    assert mp["r_toe"] == "RightToeBase"
    mixamo = [f"mixamorig:{n}" for n in names]
    mp2 = map_joint_names(Skeleton(tuple(mixamo), tuple(parents), np.ones((len(names), 3)) * 0.1))
    assert mp2["l_shoulder"] == "mixamorig:LeftArm" and mp2["pelvis"] == "mixamorig:Hips"
    bad = Skeleton(("root", "a", "b"), (-1, 0, 1), np.ones((3, 3)))
    with pytest.raises(RetargetError, match="could not find"):
        bvh_to_default_skeleton(Motion(bad, 30.0, np.zeros((2, 3)), np.tile([0, 0, 0, 1.0], (2, 3, 1))))


@pytest.mark.realdata
def test_cmu_character_creator_walk_maps_plausibly(data_real):
    from retarget.bvh import read_bvh

    mb = read_bvh(data_real / "motion" / "cmu_iclone_002_01.bvh")
    mp = map_joint_names(mb.skeleton)
    assert mp["pelvis"] == "CC_Base_Hip" and mp["l_hip"] == "CC_Base_L_Thigh" and mp["l_knee"] == "CC_Base_L_Calf"
    assert mp["l_shoulder"] == "CC_Base_L_Upperarm" and mp["l_clavicle"] == "CC_Base_L_Clavicle"
    assert mp["l_toe"] == "CC_Base_L_ToeBase" and mp["l_eye"] == "CC_Base_L_Eye" and mp["neck"].startswith("CC_Base_Neck")
    m = bvh_to_default_skeleton(mb)
    assert m.n_frames == mb.n_frames == 171 and m.fps == mb.fps
    sk = m.skeleton
    p = _fk(m)
    soles = sole_heights(sk, p)
    assert abs(np.percentile(soles.min(axis=1), 1)) < 1e-9 and abs(soles.min()) < 0.02  # on the floor
    assert np.median(soles.min(axis=1)) < 0.03  # a walk: a foot on the floor most of the time
    for s in "lr":
        assert np.all(p[:, sk.index(f"{s}_ankle"), 1] < p[:, sk.index(f"{s}_hip"), 1] - 0.5)
        assert np.all(p[:, sk.index(f"{s}_knee"), 1] < p[:, sk.index(f"{s}_hip"), 1])
        assert np.all(p[:, sk.index(f"{s}_wrist"), 1] < p[:, sk.index(f"{s}_shoulder"), 1])  # arms down
    assert np.all(p[:, sk.index("head"), 1] > p[:, sk.index("pelvis"), 1] + 0.5)
    # bone directions equal the BVH's (after the same Y-up turn, which is none for this file)
    pb = _fk(mb)
    for a, b in (("l_hip", "l_knee"), ("r_knee", "r_ankle"), ("l_shoulder", "l_elbow"), ("r_elbow", "r_wrist")):
        d = p[:, sk.index(b)] - p[:, sk.index(a)]
        db = pb[:, mb.skeleton.index(mp[b])] - pb[:, mb.skeleton.index(mp[a])]
        cos = np.einsum("fi,fi->f", d, db) / np.linalg.norm(d, axis=1) / np.linalg.norm(db, axis=1)
        assert cos.min() > 1 - 1e-9
    # it walks about 3.8 m along +Z, centred on the origin
    r = m.root_translation_m
    assert 3.0 < np.ptp(r[:, 2]) < 4.5 and abs(r[:, 2].max() + r[:, 2].min()) < 1e-9
    # the face of the character: its head looks roughly the way it walks (+Z)
    _, qw = forward_kinematics(sk, m.root_translation_m, m.rotations_xyzw)
    from tracking.body.quaternion import quat_rotate

    fwd = quat_rotate(qw[:, sk.index("head")], np.array([0.0, 0.0, 1.0]))
    assert np.median(fwd[:, 2]) > 0.8
