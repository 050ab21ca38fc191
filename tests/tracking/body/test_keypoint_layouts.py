"""Detector keypoint layouts on the default skeleton."""

import numpy as np
import pytest

from capture.errors import InputError, ShapeError
from tracking.body.keypoint_layouts import BODY_25, BODY_25B, COCO_17, COCO_18, LAYOUTS, layout_points, layout_terms, skeleton_scale
from tracking.body.kinematics import global_transforms
from tracking.body.quaternion import quat_from_axis_angle
from tracking.body.skeleton import default_skeleton


def _rest(sk, root=(0.0, 0.95, 0.0)):
    return global_transforms(sk, np.array([root]), np.tile([0.0, 0.0, 0.0, 1.0], (1, sk.n_joints, 1)))[0]


def test_rest_pose_keypoints_sit_where_the_table_says():
    sk = default_skeleton()
    P = layout_points(BODY_25, sk, _rest(sk))
    rest = sk.rest_positions_m()
    at = {n: P[BODY_25.index(n)] for n in BODY_25.names}
    np.testing.assert_allclose(at["RShoulder"], rest[sk.index("r_shoulder")])
    np.testing.assert_allclose(at["MidHip"], 0.5 * (rest[sk.index("l_hip")] + rest[sk.index("r_hip")]))
    np.testing.assert_allclose(at["Neck"], [0.0, 1.43, 0.0], atol=1e-12)
    np.testing.assert_allclose(at["Nose"], rest[sk.index("head")] + [0.0, -0.02, 0.115])
    # left is +X, the face looks along +Z
    assert at["LEye"][0] > 0 > at["REye"][0] and at["Nose"][2] > at["LEar"][2]
    assert at["LHeel"][2] < at["LAnkle"][2] < at["LBigToe"][2]


def test_layouts_agree_on_shared_keypoints_and_scale_with_the_skeleton():
    sk = default_skeleton(1.5)
    assert skeleton_scale(sk) == pytest.approx(1.5 / 1.75)
    T = _rest(sk)
    b25 = dict(zip(BODY_25.names, layout_points(BODY_25, sk, T)))
    for n, p in zip(COCO_18.names, layout_points(COCO_18, sk, T)):
        np.testing.assert_array_equal(p, b25[n])
    c17 = layout_points(COCO_17, sk, T)
    np.testing.assert_array_equal(layout_points(BODY_25B, sk, T)[:17], c17)  # BODY_25B starts with COCO-17
    np.testing.assert_array_equal(c17[COCO_17.index("left_hip")], b25["LHip"])
    assert (BODY_25.n_keypoints, COCO_18.n_keypoints, COCO_17.n_keypoints) == (25, 18, 17) and set(LAYOUTS) == {"BODY_25", "BODY_25B", "COCO_18", "COCO_17"}
    _, w, off = layout_terms(BODY_25, sk)
    np.testing.assert_allclose(w.sum(axis=1), 1.0)
    np.testing.assert_allclose(off[BODY_25.index("Nose"), 0], np.array([0.0, -0.02, 0.115]) * 1.5 / 1.75)


def test_offsets_turn_with_their_joint():
    sk = default_skeleton()
    rot = np.tile([0.0, 0.0, 0.0, 1.0], (1, sk.n_joints, 1))
    rot[0, sk.index("head")] = quat_from_axis_angle([0.0, 1.0, 0.0], np.pi)  # head turned backwards
    T = global_transforms(sk, np.array([[0.0, 0.95, 0.0]]), rot)[0]
    P = layout_points(BODY_25, sk, T)
    head = T[sk.index("head"), :3, 3]
    np.testing.assert_allclose(P[BODY_25.index("Nose")] - head, [0.0, -0.02, -0.115], atol=1e-12)
    nan = layout_points(BODY_25, sk, np.full((2, sk.n_joints, 4, 4), np.nan))
    assert nan.shape == (2, 25, 3) and np.isnan(nan).all()
    with pytest.raises(ShapeError):
        layout_points(BODY_25, sk, np.zeros((3, 4, 4)))
    with pytest.raises(InputError, match="no keypoint"):
        BODY_25.index("LPinky")
