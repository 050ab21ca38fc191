"""Joint mapping: name hints, roles by topology, checks, map files."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from capture.errors import FileFormatError, RetargetError
from retarget.mapping import ROLES, build_joint_map, find_roles, name_hint, read_map_file
from tracking.body.kinematics import motion_forward_kinematics
from tracking.body.skeleton import DEFAULT_JOINTS, Skeleton, default_skeleton


@pytest.mark.parametrize(
    "name, side, part",
    [
        ("mixamorig:Hips", None, "pelvis"), ("mixamorig:LeftUpLeg", "l", "thigh"), ("mixamorig:LeftLeg", "l", "leg"),
        ("mixamorig:LeftFoot", "l", "foot"), ("mixamorig:LeftToeBase", "l", "toe"), ("mixamorig:LeftToe_End", "l", "helper"),
        ("mixamorig:LeftShoulder", "l", "clavicle"), ("mixamorig:RightArm", "r", "arm"), ("mixamorig:RightForeArm", "r", "forearm"),
        ("mixamorig:RightHand", "r", "hand"), ("mixamorig:RightHandIndex1", "r", "helper"), ("mixamorig:Spine2", None, "spine"),
        ("mixamorig:HeadTop_End", None, "helper"), ("LHipJoint", "l", "hiproot"), ("LowerBack", None, "spine"),
        ("Neck1", None, "neck"), ("RThumb", "r", "helper"), ("CC_Base_L_Thigh", "l", "thigh"), ("CC_Base_R_Calf", "r", "shin"),
        ("CC_Base_L_ToeBase", "l", "toe"), ("CC_Base_L_UpperarmTwist01", "l", "helper"), ("CC_Base_L_Upperarm", "l", "upperarm"),
        ("CC_Base_Hip", None, "pelvis"), ("Bip01 L Thigh", "l", "thigh"), ("Bip01 R UpperArm", "r", "upperarm"),
        ("thigh.L", "l", "thigh"), ("shin.R", "r", "shin"), ("upper_arm.L", "l", "upperarm"), ("J_Bip_L_LowerLeg", "l", "shin"),
        ("J_Bip_C_Chest", None, "chest"), ("leg_joint_L_1", "l", "leg"), ("Skeleton_arm_joint_R__2_", "r", "arm"),
        ("Skeleton_torso_joint_2", None, "spine"), ("b_LeftUpperArm_09", "l", "upperarm"), ("b_RightFoot02_022", "r", "foot"),
    ],
)  # fmt: skip
def test_name_hints(name, side, part):
    assert name_hint(name) == (side, part)


def _named(sk: Skeleton, names):
    return Skeleton(tuple(names), sk.parents, sk.rest_offsets_m)


MIXAMO = ("Hips", "Spine", "Spine2", "Neck", "Head", "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand",
          "RightShoulder", "RightArm", "RightForeArm", "RightHand", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase",
          "RightUpLeg", "RightLeg", "RightFoot", "RightToeBase")  # fmt: skip


def _with_extras(sk: Skeleton, prefix=""):
    """Add helper joints (head top end, toe ends, a finger, a twist bone) as Mixamo rigs have."""
    names = list(sk.joint_names)
    parents = list(sk.parents)
    off = list(sk.rest_offsets_m)
    for parent, name, o in (("Head", "HeadTop_End", (0, 0.15, 0)), ("LeftToeBase", "LeftToe_End", (0, 0, 0.05)),
                            ("LeftHand", "LeftHandIndex1", (0.08, 0, 0)), ("RightArm", "RightArmTwist", (-0.1, 0, 0))):
        parents.append(names.index(prefix + parent))
        names.append(prefix + name)
        off.append(np.array(o, float))
    return Skeleton(tuple(names), tuple(parents), np.array(off))


def test_default_and_mixamo_roles():
    sk = default_skeleton()
    rm = find_roles(sk)
    assert rm.joints == {r: i for i, r in enumerate(DEFAULT_JOINTS)} and set(rm.how.values()) == {"exact"}
    mix = _with_extras(_named(sk, ["mixamorig:" + n for n in MIXAMO]), "mixamorig:")
    rm = find_roles(mix)
    assert {r: mix.joint_names[j] for r, j in rm.joints.items()} == {r: "mixamorig:" + n for r, n in zip(DEFAULT_JOINTS, MIXAMO)}


def test_cmu_style_names_with_hip_joints():
    """CMU ASF->BVH names: LHipJoint between Hips and LeftUpLeg, LowerBack/Spine/Spine1, Neck/Neck1/Head."""
    names = ["Hips", "LHipJoint", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase", "RHipJoint", "RightUpLeg", "RightLeg",
             "RightFoot", "RightToeBase", "LowerBack", "Spine", "Spine1", "Neck", "Neck1", "Head", "LeftShoulder", "LeftArm",
             "LeftForeArm", "LeftHand", "RightShoulder", "RightArm", "RightForeArm", "RightHand"]
    par = [-1, 0, 1, 2, 3, 4, 0, 6, 7, 8, 9, 0, 11, 12, 13, 14, 15, 13, 17, 18, 19, 13, 21, 22, 23]
    off = np.array([[0, 0.95, 0], [0.05, -0.03, 0], [0.04, -0.05, 0], [0, -0.42, 0], [0, -0.41, 0], [0, -0.05, 0.14],
                    [-0.05, -0.03, 0], [-0.04, -0.05, 0], [0, -0.42, 0], [0, -0.41, 0], [0, -0.05, 0.14],
                    [0, 0.1, 0], [0, 0.1, 0], [0, 0.1, 0], [0, 0.15, 0], [0, 0.05, 0], [0, 0.08, 0],
                    [0.02, 0.12, 0], [0.15, 0, 0], [0.3, 0, 0], [0.25, 0, 0], [-0.02, 0.12, 0], [-0.15, 0, 0], [-0.3, 0, 0], [-0.25, 0, 0]])
    sk = Skeleton(tuple(names), tuple(par), off)
    got = {r: names[j] for r, j in find_roles(sk).joints.items()}
    assert got == {"pelvis": "Hips", "spine": "LowerBack", "chest": "Spine1", "neck": "Neck", "head": "Head",
                   "l_clavicle": "LeftShoulder", "l_shoulder": "LeftArm", "l_elbow": "LeftForeArm", "l_wrist": "LeftHand",
                   "r_clavicle": "RightShoulder", "r_shoulder": "RightArm", "r_elbow": "RightForeArm", "r_wrist": "RightHand",
                   "l_hip": "LeftUpLeg", "l_knee": "LeftLeg", "l_ankle": "LeftFoot", "l_toe": "LeftToeBase",
                   "r_hip": "RightUpLeg", "r_knee": "RightLeg", "r_ankle": "RightFoot", "r_toe": "RightToeBase"}


def test_character_creator_bvh(cmu_walk):
    P, _ = motion_forward_kinematics(cmu_walk)
    sk = cmu_walk.skeleton
    got = {r: sk.joint_names[j] for r, j in find_roles(sk, P[0]).joints.items()}
    assert got["pelvis"] == "CC_Base_Hip" and got["chest"] == "CC_Base_Spine02" and got["neck"] == "CC_Base_NeckTwist01"
    assert got["head"] == "CC_Base_Head" and got["l_hip"] == "CC_Base_L_Thigh" and got["r_knee"] == "CC_Base_R_Calf"
    assert got["l_toe"] == "CC_Base_L_ToeBase" and got["r_clavicle"] == "CC_Base_R_Clavicle" and got["l_wrist"] == "CC_Base_L_Hand"
    assert len(got) == 21


def test_cesiumman_roles(characters):
    from retarget.gltf_read import read_character

    c = read_character(characters / "CesiumMan.glb")
    P, _ = motion_forward_kinematics(c.pose_motion())
    rm = find_roles(c.skeleton, P[0])
    got = {r: c.skeleton.joint_names[j] for r, j in rm.joints.items()}
    assert got == {"pelvis": "Skeleton_torso_joint_1", "spine": "Skeleton_torso_joint_2", "chest": "torso_joint_3",
                   "neck": "Skeleton_neck_joint_1", "head": "Skeleton_neck_joint_2",
                   "l_shoulder": "Skeleton_arm_joint_L__4_", "l_elbow": "Skeleton_arm_joint_L__3_", "l_wrist": "Skeleton_arm_joint_L__2_",
                   "r_shoulder": "Skeleton_arm_joint_R", "r_elbow": "Skeleton_arm_joint_R__2_", "r_wrist": "Skeleton_arm_joint_R__3_",
                   "l_hip": "leg_joint_L_1", "l_knee": "leg_joint_L_2", "l_ankle": "leg_joint_L_3", "l_toe": "leg_joint_L_5",
                   "r_hip": "leg_joint_R_1", "r_knee": "leg_joint_R_2", "r_ankle": "leg_joint_R_3", "r_toe": "leg_joint_R_5"}
    assert set(rm.problems) == {"l_clavicle", "r_clavicle"}


@settings(max_examples=25, deadline=None)
@given(st.floats(0.5, 2.2), st.integers(0, 10**6), st.floats(-np.pi, np.pi))
def test_topology_when_names_say_nothing(height, seed, yaw):
    """Meaningless names, any height and any facing: the structure and the rest geometry decide."""
    sk = default_skeleton(height)
    rng = np.random.default_rng(seed)
    names = [f"bone{k:03d}" for k in rng.permutation(1000)[: sk.n_joints]]
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    off = sk.rest_offsets_m @ R.T
    anon = Skeleton(tuple(names), sk.parents, off)
    rm = find_roles(anon)
    assert rm.joints == {r: i for i, r in enumerate(DEFAULT_JOINTS)}
    assert set(rm.how.values()) == {"topology"}


def test_quadruped_is_refused_with_a_list(characters, cmu_walk):
    from retarget.gltf_read import read_character

    fox = read_character(characters / "Fox.glb")
    Pt, _ = motion_forward_kinematics(fox.pose_motion())
    Ps, _ = motion_forward_kinematics(cmu_walk)
    jm = build_joint_map(cmu_walk.skeleton, fox.skeleton, source_positions=Ps[0], target_positions=Pt[0])
    assert "quadruped" in dict(jm.unmapped)["chest"]
    with pytest.raises(RetargetError) as e:
        jm.check("Fox.glb")
    msg = str(e.value)
    for r in ("spine", "chest", "neck", "head", "l_shoulder", "r_wrist"):
        assert r in msg
    assert "Fox.glb" in msg and "--map" in msg and "b_Hip_01" in msg
    # legs and pelvis were found, but the required set is not met without the trunk... the message says why
    assert jm.pair("l_knee") is not None


def test_user_map_overrides_and_errors(cmu_walk, characters, tmp_path):
    from retarget.gltf_read import read_character

    fox = read_character(characters / "Fox.glb")
    Pt, _ = motion_forward_kinematics(fox.pose_motion())
    Ps, _ = motion_forward_kinematics(cmu_walk)
    um = {"CC_Base_Hip": "b_Hip_01", "spine": "b_Spine01_02", "CC_Base_Spine02": "b_Spine02_03",
          "CC_Base_Head": "b_Head_05", "CC_Base_L_Toe_Base_missing": None}
    with pytest.raises(RetargetError, match="CC_Base_L_Toe_Base_missing") as e:
        build_joint_map(cmu_walk.skeleton, fox.skeleton, source_positions=Ps[0], target_positions=Pt[0], user_map=um, map_label="m.json")
    assert "m.json" in str(e.value) and "did you mean" in str(e.value)
    del um["CC_Base_L_Toe_Base_missing"]
    um["CC_Base_L_Foot"] = "b_LeftFoot_typo"
    with pytest.raises(RetargetError, match="b_LeftFoot_typo"):
        build_joint_map(cmu_walk.skeleton, fox.skeleton, source_positions=Ps[0], target_positions=Pt[0], user_map=um)
    um["CC_Base_L_Foot"] = "b_LeftFoot01_017"
    um["CC_Base_R_ToeBase"] = None  # unpair one
    jm = build_joint_map(cmu_walk.skeleton, fox.skeleton, source_positions=Ps[0], target_positions=Pt[0], user_map=um)
    jm.check("Fox.glb")  # a user map may be partial
    tn = fox.skeleton.joint_names
    got = {jm.source_names[p.source]: tn[p.target] for p in jm.pairs}
    assert got["CC_Base_Hip"] == "b_Hip_01" and got["CC_Base_Waist"] == "b_Spine01_02"  # role key "spine"
    assert got["CC_Base_Spine02"] == "b_Spine02_03" and "CC_Base_R_ToeBase" not in got
    assert jm.pair("chest").how == "map" and jm.pair("l_ankle").target == tn.index("b_LeftFoot01_017")
    # the printed map reads back as a map file giving the same pairs
    doc = jm.to_json(source_label="walk.bvh", target_label="Fox.glb")
    (tmp_path / "map.json").write_text(json.dumps(doc))
    again = build_joint_map(cmu_walk.skeleton, fox.skeleton, source_positions=Ps[0], target_positions=Pt[0],
                            user_map=read_map_file(tmp_path / "map.json"))
    assert {(p.source, p.target) for p in again.pairs} == {(p.source, p.target) for p in jm.pairs}


def test_map_file_errors(tmp_path):
    p = tmp_path / "m.json"
    p.write_text("{not json")
    with pytest.raises(FileFormatError, match="not valid JSON"):
        read_map_file(p)
    p.write_text(json.dumps({"format": "markerless.rig", "version": 1}))
    with pytest.raises(FileFormatError, match="markerless.jointmap"):
        read_map_file(p)
    p.write_text(json.dumps({"format": "markerless.jointmap", "version": 1, "joints": {"a": 3}}))
    with pytest.raises(FileFormatError, match="joints.a"):
        read_map_file(p)
    p.write_text(json.dumps({"Hips": "pelvis", "LeftUpLeg": None}))  # bare object
    assert read_map_file(p) == {"Hips": "pelvis", "LeftUpLeg": None}
    with pytest.raises(FileFormatError, match="not found"):
        read_map_file(tmp_path / "none.json")


def test_roles_cover_default_joints():
    assert ROLES == DEFAULT_JOINTS
