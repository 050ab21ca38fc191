"""``markerless retarget`` (markerless.retarget_app.run): the default character, face curves, BVH
output, the printed map, and bad input (exit code 2, no file left behind)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pygltflib
import pytest

from capture.errors import FileFormatError, MarkerlessError, RetargetError
from markerless.retarget_app import run
from retarget.bvh import read_bvh
from retarget.gltf_read import clip_motion, load_gltf, read_character, read_clips, sample_channel
from retarget.gltf_write import write_glb
from tracking.body.bodyfile import write_body_json
from tracking.body.kinematics import motion_forward_kinematics
from tracking.face.candide import TRACKED_AUS, FaceTrack, write_face_json

# the Node tools and the walk live with the retarget tests
_spec = importlib.util.spec_from_file_location("retarget_test_tools", Path(__file__).parents[1] / "retarget" / "conftest.py")
_tools = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_tools)
node_exe, gltf_validate, assert_valid, three_load, characters = (
    _tools.node_exe, _tools.gltf_validate, _tools.assert_valid, _tools.three_load, _tools.characters)


@pytest.fixture(scope="module")
def default_char():
    from markerless.default_character import default_character

    return default_character()


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    d = tmp_path_factory.mktemp("in")
    walk = _tools.walk_motion(90, 60.0)
    write_body_json(d / "body.json", walk)
    F, fps = 45, 30.0
    t = np.arange(F) / fps
    au = np.clip(np.outer(np.sin(2 * t) * 0.5 + 0.5, np.linspace(0.3, 1.0, len(TRACKED_AUS))), 0, 1)
    au[5:8] = np.nan
    q = np.tile([0, 0, 0, 1.0], (F, 1))
    conf = np.ones(F)
    q[5:8] = np.nan  # untracked frames
    write_face_json(d / "face.json", FaceTrack(fps, {}, q, np.zeros((F, 3)), au, TRACKED_AUS, conf))
    return d, walk


def _no_stray_files(folder: Path, allowed=()):
    left = [p.name for p in folder.iterdir() if p.name not in allowed]
    assert not left, left


def test_default_character_with_face(inputs, tmp_path, assert_valid, three_load):
    d, walk = inputs
    out, bvh = tmp_path / "take.glb", tmp_path / "take.bvh"
    s = run(d / "body.json", face=d / "face.json", output=out, bvh=bvh, print_map=True)
    assert_valid(out)  # 0 errors, 0 warnings
    assert s["frames"] == 90 and s["fps"] == 60.0 and s["joints_paired"] == 21 and s["scale"] == pytest.approx(1.0)
    assert s["map"]["format"] == "markerless.jointmap" and s["map"]["joints"]["l_knee"] == "l_knee"
    assert set(s["morph"]) and not s["warnings"]
    json.dumps(s)  # the summary is JSON
    doc = load_gltf(out)
    c = read_character(out)
    assert c.morph_sets and c.morph_sets[0].names == TRACKED_AUS
    assert doc.asset.generator.startswith("markerless")
    w = [ch for ch in read_clips(doc)[0].channels if ch.path == "weights"][0]
    tf = (np.arange(45) / 30.0).astype(np.float32)
    got = sample_channel(w, tf)
    assert np.isfinite(got).all() and got[6, 0] == pytest.approx(0.5 * (got[4, 0] + got[8, 0]), abs=2e-3)  # filled
    m = read_bvh(bvh)
    names = tuple(n for n, e in zip(m.skeleton.joint_names, m.skeleton.end_sites) if not e)  # the writer adds end sites
    assert m.n_frames == 90 and names == walk.skeleton.joint_names
    three = three_load(out, [0.5])
    face = next(x for x in three["meshes"] if x["name"] == "face")
    assert list(face["dictionary"]) == list(TRACKED_AUS)
    assert len(three["bones"]) == 21


def test_round_trip_on_the_default_character(default_char, inputs, tmp_path, assert_valid):
    """Our Motion -> glb -> read back: joint world positions equal to 0.1 mm before reduction, within
    the chain's rotation/translation bound after."""
    _, walk = inputs
    P0, _ = motion_forward_kinematics(walk)
    write_glb(tmp_path / "full.glb", default_char, walk, reduce=False)
    P1, _ = motion_forward_kinematics(clip_motion(read_character(tmp_path / "full.glb")))
    assert np.abs(P1 - P0).max() < 1e-4
    rep = write_glb(tmp_path / "red.glb", default_char, walk)
    P2, _ = motion_forward_kinematics(clip_motion(read_character(tmp_path / "red.glb")))
    sk = walk.skeleton
    tol = np.deg2rad(0.1)
    for j in range(sk.n_joints):  # bound: 0.1 mm + 0.1 deg x the lever arm of every ancestor
        lever, a, L = 0.0, j, 0.0
        while sk.parents[a] >= 0:
            L += np.linalg.norm(sk.rest_offsets_m[a])
            a = sk.parents[a]
            lever += L
        assert np.linalg.norm(P2[:, j] - P0[:, j], axis=1).max() <= 1.01 * (1e-4 + tol * lever)
    assert rep["key_ratio"] < 1.0
    assert_valid(tmp_path / "full.glb")
    assert_valid(tmp_path / "red.glb")


def test_fps_option_and_print_map_only(inputs, tmp_path, characters, assert_valid):
    d, _ = inputs
    s = run(d / "body.json", face=d / "face.json", output=tmp_path / "a.glb", fps=30)
    assert s["frames"] == 45 and s["fps"] == 30.0
    assert_valid(tmp_path / "a.glb")
    s = run(d / "body.json", target=characters / "CesiumMan.glb", print_map=True)
    assert s["output"] is None and s["map"]["roles"]["l_knee"]["target"] == "leg_joint_L_2"
    _no_stray_files(tmp_path, {"a.glb"})


def _noskin_glb(path: Path):
    doc = pygltflib.GLTF2(asset=pygltflib.Asset(version="2.0"))
    from retarget.gltf_write import GltfBuilder

    b = GltfBuilder(doc)
    pos = b.accessor(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32), target=34962, bounds=True)
    doc.meshes = [pygltflib.Mesh(primitives=[pygltflib.Primitive(attributes=pygltflib.Attributes(POSITION=pos))])]
    doc.nodes = [pygltflib.Node(mesh=0, name="tri")]
    doc.scenes = [pygltflib.Scene(nodes=[0])]
    doc.scene = 0
    b.finish()
    path.write_bytes(b"".join(doc.save_to_bytes()))


def test_bad_input_exit_code_2_and_no_output(inputs, tmp_path, characters):
    d, walk = inputs
    out = tmp_path / "out" / "x.glb"
    out.parent.mkdir()
    bad = tmp_path / "bad"
    bad.mkdir()
    # a glb with no skin
    _noskin_glb(bad / "static.glb")
    with pytest.raises(FileFormatError, match="static.glb.*no skin") as e:
        run(d / "body.json", target=bad / "static.glb", output=out)
    assert e.value.exit_code == 2
    # a BVH with a bad channel line
    (bad / "m.bvh").write_text("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0 0\n  CHANNELS 3 Xposition Yposition\n}\nMOTION\nFrames: 1\nFrame Time: 0.1\n0 0 0\n")
    with pytest.raises(FileFormatError, match=r"m.bvh.*line 5.*CHANNELS says 3") as e:
        run(bad / "m.bvh", output=out)
    assert e.value.exit_code == 2
    # a body.json of the wrong version
    doc = json.loads((d / "body.json").read_text())
    doc["version"] = 7
    (bad / "body.json").write_text(json.dumps(doc))
    with pytest.raises(FileFormatError, match="unsupported version 7"):
        run(bad / "body.json", output=out)
    # a map naming joints that do not exist
    (bad / "map.json").write_text(json.dumps({"format": "markerless.jointmap", "version": 1,
                                              "joints": {"l_knee": "leg_joint_L_2", "pelvis_typo": "leg_joint_L_1"}}))
    with pytest.raises(RetargetError, match="pelvis_typo") as e:
        run(d / "body.json", target=characters / "CesiumMan.glb", map_path=bad / "map.json", output=out)
    assert e.value.exit_code == 2
    (bad / "map2.json").write_text(json.dumps({"pelvis": "Skeleton_torso_joint_9"}))
    with pytest.raises(RetargetError, match="Skeleton_torso_joint_9.*did you mean"):
        run(d / "body.json", target=characters / "CesiumMan.glb", map_path=bad / "map2.json", output=out)
    # a quadruped without a map: the message lists what could not be mapped
    with pytest.raises(RetargetError, match="Fox.glb.*could not map.*spine.*chest.*neck.*head") as e:
        run(d / "body.json", target=characters / "Fox.glb", output=out)
    assert isinstance(e.value, MarkerlessError) and "quadruped" in str(e.value)
    _no_stray_files(out.parent)
    with pytest.raises(MarkerlessError, match=".glb"):
        run(d / "body.json", output=tmp_path / "x.gltf")


def test_fox_partial_with_a_user_map(inputs, tmp_path, characters, assert_valid):
    d, _ = inputs
    m = {"pelvis": "b_Hip_01", "spine": "b_Spine01_02", "chest": "b_Spine02_03", "neck": "b_Neck_04", "head": "b_Head_05"}
    (tmp_path / "fox_map.json").write_text(json.dumps({"format": "markerless.jointmap", "version": 1, "joints": m}))
    s = run(d / "body.json", target=characters / "Fox.glb", map_path=tmp_path / "fox_map.json", output=tmp_path / "fox.glb")
    assert_valid(tmp_path / "fox.glb")
    assert s["joints_paired"] >= 5 and "l_shoulder" in s["unmapped"]
