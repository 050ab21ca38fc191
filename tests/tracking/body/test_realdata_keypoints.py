"""The keypoint path on real footage: OpenPose BODY_25B detections of the Pose2Sim demo, its Qualisys rig imported.

The detections come as Pose2Sim keeps them (files ``camNN.FFFF.json``, two stray files in two of
the folders, people in the background of cam01 and cam02); cam01 and cam02's videos are 8 px
narrower than their calibration (their keypoints are used as they are, as for a crop at the
right: 0-8 px of offset move the median reprojection by about 1 px). The data's own check: MediaPipe landmarks triangulated with this rig reproject a
median 17 px from their detections on these 1920 px images; the fitted skeleton must do as well.
"""

import numpy as np
import pytest

from calibration.importers import import_rig
from tracking.body.keypoint_layouts import BODY_25B, layout_points
from tracking.body.keypoints_io import read_keypoints_dir
from tracking.body.kinematics import motion_global_transforms
from tracking.body.track_keypoints import keypoint_observations, track_keypoints

pytestmark = pytest.mark.realdata


def test_pose2sim_demo_from_openpose_keypoints(data_real):
    root = data_real / "body"
    kp_dir = root / "pose2sim_single_4cam_openpose"
    if not kp_dir.is_dir():
        pytest.skip(f"{kp_dir} not found")
    rig, _ = import_rig(root / "pose2sim_single_4cam" / "Calib.qca.txt")
    motion, tracked, conf, info = track_keypoints(None, rig, kp_dir, fps=60.0, end=30)
    assert info["layout"] == "BODY_25B"  # told from BODY_25 by the geometry, not the count
    assert info["ignored_files"] == {"cam03": ["del_000000_0.json", "del_000001_0.json"],
                                     "cam04": ["del_000000_0.json", "del_000001_0.json"]}
    assert info["counts"]["cam01"]["crowded"] == 30 and tracked.mean() >= 0.9
    kp = read_keypoints_dir(kp_dir, rig.names)
    pix, c, _ = keypoint_observations(rig, kp, np.arange(30), {n: 0 for n in rig.names})
    P = layout_points(BODY_25B, motion.skeleton, motion_global_transforms(motion))
    err = np.stack([np.linalg.norm(cam.project_world(P) - pix[i], axis=-1) for i, cam in enumerate(rig)])
    per_camera = np.nanmedian(err.reshape(4, -1), axis=1)
    assert np.nanmedian(err) <= 17.0 and per_camera.max() <= 25.0, per_camera
    # the person stands on the treadmill (floor at Y = 0): feet low, head about 1.5 m up
    from tracking.body.kinematics import motion_forward_kinematics

    pos, _ = motion_forward_kinematics(motion)
    sk = motion.skeleton
    assert 1.3 < np.nanmedian(pos[:, sk.index("head"), 1]) < 1.8
    assert np.nanmedian(pos[:, sk.index("l_ankle"), 1]) < 0.3
