"""The keypoint path end to end on synthetic takes (truth OpenPose files, no videos), and its bad input."""

import json
import shutil

import numpy as np
import pytest

from calibration.rig import read_rig
from capture.errors import CameraError, FileFormatError
from capture.take import Take
from markerless.synthetic.presets import SynthOptions, synthesize
from tracking.body.bodyfile import read_body_json
from tracking.body.kinematics import motion_forward_kinematics
from tracking.body.track_keypoints import track_keypoints


@pytest.fixture(scope="module")
def take_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("kp") / "walk"
    synthesize(out, SynthOptions(preset="walk4", size=(640, 480), seconds=0.6, seed=3, keypoints=True, videos=False,
                                 keypoint_noise=2.0, keypoint_dropout=0.05), workers=1)
    return out


def _mpjpe(motion, take_dir):
    truth = read_body_json(take_dir / "truth" / "body.json")
    a, _ = motion_forward_kinematics(motion)
    b, _ = motion_forward_kinematics(truth)
    return np.linalg.norm(a - b, axis=-1)


def test_walk_from_noisy_keypoints(take_dir):
    take = Take.open(take_dir, require_videos=False)
    rig = read_rig(take_dir / "truth" / "rig.json")
    motion, tracked, conf, info = track_keypoints(take, rig, take_dir / "keypoints")
    assert motion.n_frames == 18 and tracked.all() and (conf > 0.4).all()
    assert info["height_m"] == pytest.approx(1.75, abs=0.03)  # the synthetic walker is the default 1.75 m
    e = _mpjpe(motion, take_dir)
    assert np.median(e) < 0.015, np.median(e, axis=0)
    assert info["layout"] == "BODY_25" and info["triangulation"]["median_residual_px"] < 3.0
    assert all(v["missing"] == 0 for v in info["counts"].values())
    # two cameras: it runs, and is worse
    m2, t2, _, _ = track_keypoints(None, rig.subset(["cam0", "cam1"]), _only(take_dir, ["cam0", "cam1"]), fps=30.0)
    assert t2.mean() > 0.5 and np.nanmedian(_mpjpe(m2, take_dir)) > np.median(e)


def _only(take_dir, cams):
    dst = take_dir.parent / ("only-" + "-".join(cams))
    if not dst.exists():
        for c in cams:
            shutil.copytree(take_dir / "keypoints" / c, dst / c)
    return dst


def test_bad_keypoint_folders_name_camera_frame_or_file(take_dir, tmp_path):
    rig = read_rig(take_dir / "truth" / "rig.json")
    take = Take.open(take_dir, require_videos=False)
    kp = tmp_path / "kp"
    shutil.copytree(take_dir / "keypoints", kp)
    # keypoints of another, larger rig: a camera the rig does not have
    shutil.copytree(kp / "cam3", kp / "cam4")
    with pytest.raises(CameraError, match=r"cam4: no camera 'cam4' in the rig"):
        track_keypoints(take, rig, kp)
    shutil.rmtree(kp / "cam4")
    # a rig without one of the take's cameras
    with pytest.raises(CameraError, match="no camera 'cam3' of the take"):
        track_keypoints(take, rig.subset(["cam0", "cam1", "cam2"]), kp)
    # a truncated file: named
    bad = kp / "cam2" / "cam2_000000000005_keypoints.json"
    bad.write_text(bad.read_text()[:40])
    with pytest.raises(FileFormatError, match="cam2_000000000005_keypoints.json: not valid JSON"):
        track_keypoints(take, rig, kp)
    # missing files are missing observations, not errors; a frame nobody saw is untracked
    bad.unlink()
    for c in rig.names:
        (kp / c / f"{c}_000000000009_keypoints.json").unlink()
    motion, tracked, _, info = track_keypoints(take, rig, kp)
    assert not tracked[9] and np.isnan(motion.root_translation_m[9]).all() and tracked[[0, 8, 10, 17]].all()
    assert info["counts"]["cam2"]["missing"] == 2 and info["untracked_frames"] == [9]
    # only one camera's keypoints: no triangulation possible
    with pytest.raises(CameraError, match="keypoints for only cam0"):
        track_keypoints(None, rig, _only(take_dir, ["cam0"]), fps=30.0)


def test_several_people_in_a_view_are_told_apart(take_dir, tmp_path):
    """A second person (a copy of the first, shifted 150 px) in two cameras: the tracked one stays."""
    rig = read_rig(take_dir / "truth" / "rig.json")
    take = Take.open(take_dir, require_videos=False)
    kp = tmp_path / "kp"
    shutil.copytree(take_dir / "keypoints", kp)
    for c in ("cam1", "cam2"):
        for p in sorted((kp / c).iterdir()):
            doc = json.loads(p.read_text())
            other = dict(doc["people"][0])
            k = np.array(other["pose_keypoints_2d"]).reshape(-1, 3)
            k[:, 0] = np.where(k[:, 2] > 0, k[:, 0] + 150.0, 0.0)
            k[:, 2] *= 1.05  # more confident than the real one: confidence alone would pick it
            other["pose_keypoints_2d"] = k.ravel().tolist()
            doc["people"] = [other, doc["people"][0]]
            p.write_text(json.dumps(doc))
    motion, tracked, _, info = track_keypoints(take, rig, kp)
    assert info["counts"]["cam1"]["crowded"] == 18 and tracked.all()
    assert np.median(_mpjpe(motion, take_dir)) < 0.015


def test_info_is_json_ready_when_a_keypoint_is_never_seen(take_dir, tmp_path):
    """A keypoint no camera ever reports (here MidHip, dropped everywhere): body.json can still hold the info."""
    from capture.jsonfile import write_json

    rig = read_rig(take_dir / "truth" / "rig.json")
    kp = tmp_path / "kp"
    shutil.copytree(take_dir / "keypoints", kp)
    for p in kp.rglob("*.json"):
        doc = json.loads(p.read_text())
        for person in doc["people"]:
            person["pose_keypoints_2d"][24:27] = [0.0, 0.0, 0.0]  # BODY_25 keypoint 8, MidHip
        p.write_text(json.dumps(doc))
    motion, tracked, _, info = track_keypoints(Take.open(take_dir, require_videos=False), rig, kp)
    assert tracked.all() and info["fit"]["keypoint_bias_m"]["MidHip"] is None
    write_json(tmp_path / "info.json", {"format": "test", "version": 1, **info})  # refuses NaN
