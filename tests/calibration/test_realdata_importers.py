"""Rig import on real files: Pose2Sim's Qualisys demo calibration and caliscope's camera arrays.

The Qualisys reading is checked on the recording itself: the subject's cap (a saturated teal,
found by colour in every camera) triangulated from the four views lands at head height above the
treadmill and reprojects within a few centimetres' worth of pixels, where a wrong reading of the
transform throws the views hundreds of pixels apart.
"""

from __future__ import annotations

import numpy as np
import pytest

from calibration.importers import compare_video_sizes, import_rig
from calibration.rotation import compose_rt, invert_rt

pytestmark = pytest.mark.realdata


@pytest.fixture(scope="module")
def pose2sim(data_real):
    root = data_real / "body" / "pose2sim_single_4cam"
    if not (root / "Calib.qca.txt").is_file():
        pytest.skip(f"{root}/Calib.qca.txt not found")
    return root


def test_qualisys_demo_rig_stands_around_the_treadmill(pose2sim):
    rig, rep = import_rig(pose2sim / "Calib.qca.txt")
    assert rig.names == ("cam01", "cam02", "cam03", "cam04") and rep["up"] == "z" and rep["units"] == "mm"
    assert all(c.image_size == (1088, 1920) and c.model == "opencv5" for c in rig)
    assert not rep["warnings"] and not rep["skipped"]
    for c in rep["cameras"]:
        assert 1.6 < c["height_m"] < 2.2  # mounted high, as the videos show
        assert 3.0 < c["distance_m"] < 4.0 and c["axis_miss_m"] < 0.15  # all look at one spot ...
        assert c["up_tilt_deg"] < 40  # ... tilted down, upright
    assert 0.3 < rep["volume_centre_m"][1] < 1.0  # the spot is the subject's body, above the floor (Y = 0)
    # Z up -> Y up keeps the same cameras: automatic detection of up agrees with the file's
    rig_auto, rep_auto = import_rig(pose2sim / "Calib.qca.txt", up="auto")
    assert rep_auto["up"] == "z" and rig_auto.cameras == rig.cameras


def test_qualisys_demo_cap_triangulates_consistently(pose2sim):
    cv2 = pytest.importorskip("cv2")
    rig, _ = import_rig(pose2sim / "Calib.qca.txt")
    errors, heights = [], []
    for frame in (0, 50):
        obs = {}
        for cam in rig:
            cap = cv2.VideoCapture(str(pose2sim / "videos" / f"{cam.name}.mp4"))
            cap.set(cv2.CAP_PROP_POS_FRAMES, frame)
            ok, img = cap.read()
            cap.release()
            assert ok
            mask = cv2.inRange(cv2.cvtColor(img, cv2.COLOR_BGR2HSV), (80, 120, 60), (100, 255, 255))
            n, _, stats, centres = cv2.connectedComponentsWithStats(mask)
            assert n > 1
            obs[cam.name] = centres[1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))]
        rows = []
        for cam in rig:
            x, y, _ = cam.unproject(obs[cam.name])
            P = np.hstack([cam.R_cam_world, cam.rt_cam_world[3:, None]])
            rows += [x * P[2] - P[0], y * P[2] - P[1]]
        X = np.linalg.svd(np.array(rows))[2][-1]
        X = X[:3] / X[3]
        heights.append(X[1])
        errors += [float(np.linalg.norm(cam.project_world(X) - obs[cam.name])) for cam in rig]
    # the cap's visible part differs between views by a few cm (about 10 px at 3.5 m)
    assert np.median(errors) < 15 and max(errors) < 30, errors
    assert all(1.3 < h < 1.9 for h in heights), heights  # a standing person's head, on a 0.1 m treadmill


def test_qualisys_demo_videos_narrower_than_calibration_are_reported(pose2sim):
    from capture.video import probe

    rig, _ = import_rig(pose2sim / "Calib.qca.txt")
    sizes = {c.name: (probe(pose2sim / "videos" / f"{c.name}.mp4").width, probe(pose2sim / "videos" / f"{c.name}.mp4").height) for c in rig}
    rep = compare_video_sizes(rig, sizes)
    assert [r["match"] for r in rep] == [False, False, True, True]
    assert rep[0]["note"] == "video 1080x1920 is 8 px narrower than the calibration's 1088x1920"


def test_caliscope_camera_array_and_config_agree(data_real):
    root = data_real / "calibration" / "caliscope_charuco_4cam"
    a, rep = import_rig(root / "camera_array.toml")
    b, _ = import_rig(root / "config.toml")
    assert rep["format"] == "caliscope" and rep["units"] == "m" and a.names == ("cam_0", "cam_1", "cam_2", "cam_3")
    assert a[0].info["rms_px"] == 0.541 and a[0].info["views"] == 39
    for ca, cb in zip(a, b):
        np.testing.assert_allclose(ca.intrinsics, cb.intrinsics)
        np.testing.assert_allclose(ca.rt_cam_world, cb.rt_cam_world, atol=1e-9)
    # its world is Z up (the image-up directions say so: the automatic choice is z, tilts < 30 deg)
    _, rep_auto = import_rig(root / "camera_array.toml", up="auto")
    assert rep_auto["up"] == "z" and all(c["up_tilt_deg"] < 30 for c in rep_auto["cameras"])
    # relative poses do not depend on the world's orientation: rt_1_0 as in the file
    import tomllib

    doc = tomllib.loads((root / "camera_array.toml").read_text())["cameras"]
    from calibration.rotation import matrix_to_rodrigues

    raw = [np.r_[matrix_to_rodrigues(np.array(doc[k]["rotation"])), doc[k]["translation"]] for k in ("0", "1")]
    np.testing.assert_allclose(compose_rt(a[1].rt_cam_world, invert_rt(a[0].rt_cam_world)),
                               compose_rt(raw[1], invert_rt(raw[0])), atol=1e-9)
