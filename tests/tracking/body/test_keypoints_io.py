"""OpenPose and COCO keypoint files: round trips and the errors bad folders get."""

import json

import numpy as np
import pytest

from capture.errors import CameraError, FileFormatError
from tracking.body.keypoints_io import (
    openpose_filename,
    read_coco_keypoints,
    read_keypoints_dir,
    read_openpose_dir,
    write_openpose_frame,
)


def _people(K=25, P=1, seed=0, layout=None):
    """P people standing side by side, the layout's keypoints seen from the front (pixels), keypoint 3 not found."""
    from tracking.body.keypoint_layouts import BODY_25, COCO_17, COCO_18, layout_points
    from tracking.body.kinematics import global_transforms
    from tracking.body.skeleton import default_skeleton

    lay = layout or {25: BODY_25, 18: COCO_18, 17: COCO_17}[K]
    sk = default_skeleton()
    rot = np.tile([0.0, 0.0, 0.0, 1.0], (1, sk.n_joints, 1))
    pts = layout_points(lay, sk, global_transforms(sk, np.array([[0.0, 0.95, 0.0]]), rot))[0]
    rng = np.random.default_rng(seed)
    a = np.stack([np.concatenate([np.stack([320 - 200 * pts[:, 0] + 150 * i, 420 - 200 * pts[:, 1]], axis=1)
                                  + rng.normal(0, 1.0, (lay.n_keypoints, 2)),
                                  rng.uniform(0.1, 1, (lay.n_keypoints, 1))], axis=1) for i in range(P)])
    a[:, 3] = [0.0, 0.0, 0.0]
    return a


def test_openpose_round_trip_and_layout_detection(tmp_path):
    d = tmp_path / "cam0"
    frames = {0: _people(), 1: _people(P=2, seed=1), 7: np.zeros((0, 25, 3))}
    for f, p in frames.items():
        write_openpose_frame(d / openpose_filename("cam0", f), p)
    assert openpose_filename("cam0", 7) == "cam0_000000000007_keypoints.json"
    doc = json.loads((d / "cam0_000000000000_keypoints.json").read_text())
    assert doc["version"] == 1.3 and doc["people"][0]["person_id"] == [-1] and len(doc["people"][0]["pose_keypoints_2d"]) == 75
    assert doc["people"][0]["pose_keypoints_2d"][9:12] == [0.0, 0.0, 0.0] and doc["people"][0]["face_keypoints_2d"] == []
    ck = read_openpose_dir(d)
    assert ck.camera == "cam0" and ck.layout.name == "BODY_25" and ck.frames == [0, 1, 7]
    got = ck.people[1]
    assert got.shape == (2, 25, 3) and ck.people[7].shape == (0, 25, 3)
    ok = frames[1][..., 2] > 0
    np.testing.assert_allclose(got[ok], frames[1][ok], atol=1e-4)
    assert np.isnan(got[:, 3, :2]).all() and (got[:, 3, 2] == 0).all()
    # COCO-18 files are told apart by their count
    write_openpose_frame(tmp_path / "c18" / openpose_filename("x", 0), _people(K=18))
    assert read_openpose_dir(tmp_path / "c18").layout.name == "COCO_18"
    # BODY_25B has as many keypoints as BODY_25: told apart by where keypoint 1 lies, or given
    from tracking.body.keypoint_layouts import BODY_25, BODY_25B

    for i in range(3):  # Pose2Sim's names, and a stray file of another naming
        write_openpose_frame(tmp_path / "b" / f"cam01.{i:04d}.json", _people(layout=BODY_25B, seed=i))
    write_openpose_frame(tmp_path / "b" / "del_000000_0.json", _people(layout=BODY_25B))
    ck = read_openpose_dir(tmp_path / "b")
    assert ck.layout is BODY_25B and ck.frames == [0, 1, 2] and ck.ignored == ("del_000000_0.json",)
    assert read_openpose_dir(tmp_path / "b", layout=BODY_25).layout is BODY_25


def test_coco_results_and_annotations(tmp_path):
    kp = _people(K=17)[0]
    res = [{"image_id": 3, "category_id": 1, "keypoints": kp.ravel().tolist(), "score": 0.9}]
    (tmp_path / "camA.json").write_text(json.dumps(res))
    ck = read_coco_keypoints(tmp_path / "camA.json")
    assert ck.camera == "camA" and ck.layout.name == "COCO_17" and ck.frames == [3]
    ann = kp.copy()
    ann[:, 2] = 2
    ann[5, 2] = 1
    ann[6] = 0
    doc = {"images": [{"id": 0}, {"id": 1}], "annotations": [{"image_id": 1, "category_id": 1, "keypoints": ann.ravel().tolist()}]}
    (tmp_path / "camB.json").write_text(json.dumps(doc))
    ck = read_coco_keypoints(tmp_path / "camB.json")
    assert ck.frames == [0, 1] and ck.people[0].shape == (0, 17, 3)
    c = ck.people[1][0, :, 2]
    assert c[0] == 1.0 and c[5] == 0.5 and c[6] == 0.0 and np.isnan(ck.people[1][0, 6, 0])


def test_keypoint_folder_errors_name_the_file_or_camera(tmp_path):
    for cam in ("cam0", "cam1"):
        write_openpose_frame(tmp_path / cam / openpose_filename(cam, 0), _people())
    got = read_keypoints_dir(tmp_path, ["cam0", "cam1", "cam2"])
    assert list(got) == ["cam0", "cam1"]
    with pytest.raises(CameraError, match=r"no camera 'cam1' in the rig \(it has cam0\)"):
        read_keypoints_dir(tmp_path, ["cam0"])
    empty = tmp_path.parent / f"{tmp_path.name}-empty"
    empty.mkdir()
    with pytest.raises(CameraError, match="no keypoints for any camera"):
        read_keypoints_dir(empty, ["cam0"])
    bad = tmp_path / "cam1" / openpose_filename("cam1", 1)
    bad.write_text('{"people": [{"pose_keypoints_2d": [1, 2')
    with pytest.raises(FileFormatError, match="cam1_000000000001_keypoints.json: not valid JSON"):
        read_keypoints_dir(tmp_path, ["cam0", "cam1"])
    bad.write_text(json.dumps({"version": 1.3, "people": [{"pose_keypoints_2d": [0.0] * 54}]}))
    with pytest.raises(FileFormatError, match=r"cam1_000000000001_keypoints.json: field 'people\[0\].pose_keypoints_2d': expected 75"):
        read_keypoints_dir(tmp_path, ["cam0", "cam1"])
    bad.unlink()
    (tmp_path / "cam1.json").write_text("[]")
    with pytest.raises(CameraError, match="both a folder and a .json"):
        read_keypoints_dir(tmp_path, ["cam0", "cam1"])
    with pytest.raises(FileFormatError, match="keypoint folder not found"):
        read_keypoints_dir(tmp_path / "nope", ["cam0"])
