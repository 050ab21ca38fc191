"""body.json: exact round trip, NaN frames, and clear errors naming the field."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from capture.errors import FileFormatError, InputError
from tracking.body.bodyfile import read_body, read_body_json, write_body_json
from tracking.body.kinematics import motion_forward_kinematics
from tracking.body.motion import Motion
from tracking.body.skeleton import Skeleton, default_skeleton


def _motion(F=4, seed=0, nan_frame=None):
    sk = default_skeleton(1.8)
    q = Rotation.random(F * sk.n_joints, random_state=seed).as_quat().reshape(F, sk.n_joints, 4)
    root = np.random.default_rng(seed).normal(size=(F, 3))
    if nan_frame is not None:
        q[nan_frame] = np.nan
        root[nan_frame] = np.nan
    return Motion(sk, 59.94, root, q)


def test_round_trip_exact(tmp_path):
    m = _motion()
    p = write_body_json(tmp_path / "body.json", m, extra={"source": "test"}, first_frame=10)
    back = read_body(p)
    assert back.motion == m  # exact: skeleton, fps, every number bit for bit
    assert back.tracked.all() and back.first_frame == 10 and back.extra == {"source": "test"}
    pos, _ = motion_forward_kinematics(m)
    assert np.array_equal(back.joints_world_m, pos)
    doc = json.loads(p.read_text())
    assert doc["format"] == "markerless.body" and doc["version"] == 1
    assert doc["skeleton"]["joints"][0] == "pelvis" and doc["frames"][0]["frame"] == 10
    assert read_body_json(p) == m


def test_untracked_frame_round_trips_as_nan(tmp_path):
    m = _motion(nan_frame=2)
    p = write_body_json(tmp_path / "b.json", m)
    doc = json.loads(p.read_text())
    fr = doc["frames"][2]
    assert fr["tracked"] is False and fr["rotations_xyzw"] is None and fr["root_translation_m"] is None
    back = read_body(p)
    assert back.tracked.tolist() == [True, True, False, True]
    assert np.isnan(back.motion.rotations_xyzw[2]).all() and np.isnan(back.motion.root_translation_m[2]).all()
    assert np.isnan(back.joints_world_m[2]).all()
    assert back.motion == m
    # an explicit mask can drop finite frames too
    p2 = write_body_json(tmp_path / "c.json", _motion(), tracked=[True, False, True, True])
    assert np.isnan(read_body_json(p2).rotations_xyzw[1]).all()


def test_bvh_fields_and_joint_translations_round_trip(tmp_path):
    sk = Skeleton(
        ("root", "a", "a_end"), (-1, 0, 1), [[0, 1, 0], [0, 0.5, 0], [0, 0.2, 0]], end_sites=(False, False, True),
        channels=(("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"), ("Yposition", "Xrotation"), ()),
    )  # fmt: skip
    q = Rotation.random(6, random_state=1).as_quat().reshape(2, 3, 4)
    jt = np.random.default_rng(2).normal(size=(2, 3, 3))
    m = Motion(sk, 24.0, np.zeros((2, 3)), q, jt)
    back = read_body_json(write_body_json(tmp_path / "b.json", m))
    assert back == m and back.skeleton.end_sites == (False, False, True) and back.skeleton.channels == sk.channels


def test_write_refuses_bad_input(tmp_path):
    with pytest.raises(InputError, match="reserved"):
        write_body_json(tmp_path / "x.json", _motion(), extra={"fps": 3})
    with pytest.raises(InputError, match="tracked"):
        write_body_json(tmp_path / "x.json", _motion(nan_frame=1), tracked=[True] * 4)
    assert not (tmp_path / "x.json").exists()


def _good(tmp_path):
    p = write_body_json(tmp_path / "good.json", _motion(F=3))
    return p, json.loads(p.read_text())


def _bad(tmp_path, doc, name="bad.json"):
    p = tmp_path / name
    p.write_text(json.dumps(doc))
    return p


@pytest.mark.parametrize(
    "edit, field",
    [
        (lambda d: d.update(version=2), "version"),
        (lambda d: d.update(format="markerless.face"), "format"),
        (lambda d: d.pop("fps"), "fps"),
        (lambda d: d.update(fps=-1), "fps"),
        (lambda d: d.pop("skeleton"), "skeleton"),
        (lambda d: d["skeleton"].pop("parents"), "skeleton.parents"),
        (lambda d: d["skeleton"].update(rest_offsets_m=[[0, 0]] * 21), "skeleton.rest_offsets_m"),
        (lambda d: d["skeleton"].update(parents=[0] * 21), "skeleton"),
        (lambda d: d.pop("frames"), "frames"),
        (lambda d: d["frames"][1].pop("rotations_xyzw"), "frames[1].rotations_xyzw"),
        (lambda d: d["frames"][1].pop("tracked"), "frames[1].tracked"),
        (lambda d: d["frames"][2].update(frame=7), "frames[2].frame"),
        (lambda d: d["frames"][1]["rotations_xyzw"].pop(), "frames[1].rotations_xyzw"),
        (lambda d: d["frames"][1].update(rotations_xyzw=[[0, 0, 0, 2]] * 21), "frames[1].rotations_xyzw"),
        (lambda d: d["frames"][0].update(root_translation_m=[0, None, 0]), "frames[0].root_translation_m"),
        (lambda d: d["frames"][0].update(tracked=False), "frames[0].root_translation_m"),  # values not null
        (lambda d: d["frames"][1].update(joints_world_m=[[0, 0, 0]] * 21), "frames[1].joints_world_m"),  # FK mismatch
    ],
)
def test_bad_files_name_the_field(tmp_path, edit, field):
    _, doc = _good(tmp_path)
    edit(doc)
    p = _bad(tmp_path, doc)
    with pytest.raises(FileFormatError) as ei:
        read_body_json(p)
    assert ei.value.field == field, str(ei.value)
    assert str(p) in str(ei.value)


def test_truncated_and_missing_files(tmp_path):
    p, _ = _good(tmp_path)
    text = p.read_text()
    t = tmp_path / "trunc.json"
    t.write_text(text[: len(text) // 2])
    with pytest.raises(FileFormatError, match="truncated"):
        read_body_json(t)
    with pytest.raises(FileFormatError, match="not found"):
        read_body_json(tmp_path / "nope.json")
