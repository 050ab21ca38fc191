"""Calibration on real recordings (../shared/data-real/calibration).

- OpenCV's stereo samples (chessboard 9x6, 13 pairs, 640x480): both cameras and the pair.
- caliscope's 4-camera ChArUco recording (inverted 4x5 board, 12 corners, 1280x720, 6 fps,
  webcams that are not synchronised): all four cameras in one rig, compared with the recording
  tool's own result ``camera_array.toml``.

``camera_array.toml`` convention (caliscope ``CameraData``: ``projection_matrix = K [R | t]``):
``rotation`` and ``translation`` map world points into the camera, ``x_cam = R x_world + t``,
i.e. they are our ``rt_cam_world`` (checked below: the other reading puts the cameras metres
apart from ours). Its world is the board at sync index 102. Relative poses are compared, which
do not depend on the world frame.
"""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

from calibration.calibrate import calibrate
from calibration.camera import Camera
from calibration.rig import Rig, read_rig
from calibration.rotation import compose_rt, invert_rt, matrix_to_rodrigues

pytestmark = pytest.mark.realdata

CHARUCO = "charuco:4x5:0.054:0.0405:DICT_4X4_1000:inverted"


def test_opencv_stereo_chessboard(data_real, tmp_path, capsys):
    d = data_real / "calibration" / "opencv_stereo_9x6"
    s = calibrate("chessboard:9x6:1", {"left": str(d / "left*.jpg"), "right": str(d / "right*.jpg")}, tmp_path / "rig.json", progress=False)
    with capsys.disabled():
        for c in s["cameras"]:
            print(
                f"\n{c['name']}: RMS {c['rms_px_per_axis']:.3f} px per axis ({c['rms_px']:.3f} px per corner) over "
                f"{c['points']} corners, {c['outliers']} rejected ({100 * c['outlier_fraction']:.1f}%), fx {c['fx']:.1f}"
            )
        print(f"baseline {s['pairs'][0]['baseline_m']:.4f} squares")
    for c in s["cameras"]:
        assert c["detections"] == 13 and c["views"] == 13
        # mrcal's convention (per axis), the one its 0.127 px figure on these images uses
        assert c["rms_px_per_axis"] <= 0.15
        assert c["outlier_fraction"] <= 0.05
        assert 520 < c["fx"] < 550
    assert s["pairs"][0]["baseline_m"] == pytest.approx(3.33, abs=0.03)  # OpenCV 3.345, mrcal 3.327 (squares)
    rig = read_rig(tmp_path / "rig.json")
    assert rig.names == ("left", "right") and rig.info["calibration"]["pairs"][0]["shared_views"] == 13


def _caliscope_rig(root) -> Rig:
    """camera_array.toml as a Rig (rt_cam_world = (R, t) as stored)."""
    doc = tomllib.loads((root / "camera_array.toml").read_text())
    cams = []
    for key in sorted(doc["cameras"], key=int):
        c = doc["cameras"][key]
        K = np.array(c["matrix"])
        rt = np.r_[matrix_to_rodrigues(np.array(c["rotation"])), c["translation"]]
        cams.append(Camera(f"cam_{key}", tuple(c["size"]), "opencv5", [K[0, 0], K[1, 1], K[0, 2], K[1, 2], *c["distortions"]], rt))
    return Rig(tuple(cams))


def _pose_differences(rt_cam_world_ours, rt_cam_world_theirs):
    """Per camera i >= 1: (rotation difference deg, centre difference m) of rt_i_0."""
    out = []
    for i in range(1, len(rt_cam_world_ours)):
        ours = compose_rt(rt_cam_world_ours[i], invert_rt(rt_cam_world_ours[0]))
        theirs = compose_rt(rt_cam_world_theirs[i], invert_rt(rt_cam_world_theirs[0]))
        d = compose_rt(ours, invert_rt(theirs))
        c_ours = compose_rt(invert_rt(ours), np.zeros(6))[3:]
        c_theirs = compose_rt(invert_rt(theirs), np.zeros(6))[3:]
        out.append((math.degrees(float(np.linalg.norm(d[:3]))), float(np.linalg.norm(c_ours - c_theirs))))
    return out


@pytest.fixture(scope="module")
def caliscope(data_real):
    root = data_real / "calibration" / "caliscope_charuco_4cam"
    vids = {f"cam_{i}": root / "calibration" / "extrinsic" / f"cam_{i}.mp4" for i in range(4)}
    return root, vids


def test_caliscope_four_cameras_self_calibrated(caliscope, tmp_path, capsys):
    """The full pipeline (detection, time offsets, views, joint solve) on the 4 webcams."""
    root, vids = caliscope
    s = calibrate(CHARUCO, {k: str(v) for k, v in vids.items()}, tmp_path / "rig.json", model="opencv5", progress=False)
    rig = read_rig(tmp_path / "rig.json")
    theirs = _caliscope_rig(root)
    diffs = _pose_differences([c.rt_cam_world for c in rig], [c.rt_cam_world for c in theirs])
    with capsys.disabled():
        t = s["time_offsets"]
        print(f"\ntime offsets (frames): {t['offsets_frames']}; joint RMS {t['rms_px_without']:.3f} -> {t['rms_px_with']:.3f} px")
        for c in s["cameras"]:
            print(f"{c['name']}: RMS {c['rms_px']:.3f} px over {c['points']} corners in {c['views']} views, {c['outliers']} rejected")
        for i, (dr, dc) in enumerate(diffs, 1):
            print(f"cam_{i} vs camera_array.toml (self-calibrated intrinsics): rotation {dr:.2f} deg, position {100 * dc:.1f} cm")
    assert rig.names == ("cam_0", "cam_1", "cam_2", "cam_3")
    assert all(c["rms_px"] <= 0.5 for c in s["cameras"])
    assert s["time_offsets"]["applied"]
    # The board covers 10-20 % of each image, so the intrinsics (principal point, focal length)
    # are weakly determined from these videos alone (caliscope took its intrinsics from separate
    # recordings) and the relative rotations follow them: a principal point 40 px off turns a
    # camera by 3 degrees. With caliscope's intrinsics held the agreement is within 5 cm and
    # 3 degrees (next test). Self-calibrated (ChArUco corners re-refined, calibration.detect) the
    # rotations agree within 3 degrees (2.5, 0.7, 1.9) but cam_1's position is 5.7 cm off
    # (2.6 and 1.0 cm for the others); lens model (opencv4/5/8), view selection, warp and
    # regularisation move these by about +-0.5 degree and +-0.5 cm, none below 5 cm for cam_1.
    assert all(dc < 0.06 for _, dc in diffs), diffs
    assert all(dr < 3.0 for dr, _ in diffs), diffs


def test_caliscope_extrinsics_with_its_intrinsics(caliscope, tmp_path, capsys):
    """Holding caliscope's own intrinsics (from its separate intrinsic recordings), our extrinsics
    agree with camera_array.toml within 5 cm and 3 degrees."""
    root, vids = caliscope
    theirs = _caliscope_rig(root)
    s = calibrate(CHARUCO, {k: str(v) for k, v in vids.items()}, tmp_path / "rig.json", intrinsics=theirs, progress=False)
    rig = read_rig(tmp_path / "rig.json")
    assert rig.info["calibration"]["intrinsics_fixed"] and all(c.model == "opencv5" for c in rig)
    for ours, th in zip(rig, theirs):
        np.testing.assert_allclose(ours.intrinsics, th.intrinsics)
    diffs = _pose_differences([c.rt_cam_world for c in rig], [c.rt_cam_world for c in theirs])
    # the other reading of camera_array.toml (camera -> world) is far off: the convention is right
    wrong = _pose_differences([c.rt_cam_world for c in rig], [invert_rt(c.rt_cam_world) for c in theirs])
    with capsys.disabled():
        for c in s["cameras"]:
            print(f"\n{c['name']}: RMS {c['rms_px']:.3f} px (intrinsics held), time offset {c['time_offset_frames']:+.3f} frames", end="")
        print()
        for i, (dr, dc) in enumerate(diffs, 1):
            print(f"cam_{i} vs camera_array.toml (its intrinsics held): rotation {dr:.2f} deg, position {100 * dc:.1f} cm")
    assert all(dr < 3.0 and dc < 0.05 for dr, dc in diffs), diffs
    assert all(dc > 0.2 for _, dc in wrong), wrong
    assert all(c["rms_px"] <= 0.6 for c in s["cameras"])
