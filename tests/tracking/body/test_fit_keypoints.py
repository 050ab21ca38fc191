"""The skeleton fitted to 3D keypoints: exact data recovers the pose, noise is averaged, bad frames are flagged."""

import numpy as np
import pytest

from markerless.synthetic.walk import procedural_walk
from tracking.body.fit_keypoints import FitOptions, _cayley_np, fit_keypoints
from tracking.body.keypoint_layouts import BODY_25, COCO_17, layout_points
from tracking.body.kinematics import motion_forward_kinematics, motion_global_transforms
from tracking.body.skeleton import default_skeleton


@pytest.fixture(scope="module")
def walk():
    return procedural_walk(default_skeleton(1.62), 20, 30.0, speed_m_s=1.2, seed=5, path="circle")


def _mpjpe(a, b):
    pa, _ = motion_forward_kinematics(a)
    pb, _ = motion_forward_kinematics(b)
    return np.linalg.norm(pa - pb, axis=-1)


def test_cayley_is_a_rotation():
    c = np.random.default_rng(0).normal(0, 1.5, (50, 3))
    R = _cayley_np(c)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0)
    angle = np.degrees(np.arccos((np.trace(R, axis1=1, axis2=2) - 1) / 2))
    np.testing.assert_allclose(angle, np.degrees(2 * np.arctan(np.linalg.norm(c, axis=1))), atol=1e-6)


def test_exact_keypoints_recover_the_walk_and_its_bone_lengths(walk):
    pts = layout_points(BODY_25, walk.skeleton, motion_global_transforms(walk))
    F, K = pts.shape[:2]
    fit = fit_keypoints(pts, np.full((F, K), 4), np.ones((F, K)), BODY_25, fps=30.0)
    assert fit.tracked.all() and (fit.confidence > 0.9).all()
    e = _mpjpe(fit.motion, walk)
    # the limbs and head are where the keypoints put them; the trunk's inner joints follow priors
    sk = walk.skeleton
    seen = [sk.index(n) for n in ("l_shoulder", "l_elbow", "l_wrist", "r_knee", "l_ankle", "r_hip", "head")]
    assert np.median(e[:, seen]) < 0.003 and np.median(e) < 0.008, np.median(e, axis=0)
    # a 1.62 m walker: every measured bone scale near 1.62 / 1.75
    for g in ("upper_arm", "forearm", "thigh", "shank", "hips"):
        assert fit.scales[g] == pytest.approx(1.62 / 1.75, rel=0.02), (g, fit.scales)
    # the smoothness costs a little at the swing's peak accelerations (exact data, 30 fps)
    assert np.nanmedian(fit.residual_m) < 0.002 and np.nanmax(fit.residual_m) < 0.03


def test_noise_is_smoothed_and_missing_frames_are_flagged(walk):
    pts = layout_points(COCO_17, walk.skeleton, motion_global_transforms(walk))
    F, K = pts.shape[:2]
    rng = np.random.default_rng(1)
    noisy = pts + rng.normal(0, 0.01, pts.shape)
    nv = np.full((F, K), 3)
    noisy[7] = np.nan  # a frame nobody saw
    nv[7] = 0
    noisy[12, :12] = np.nan  # a frame with only the legs: no shoulders ... but hips: still fitted
    nv[12, :12] = 0
    fit = fit_keypoints(noisy, nv, np.ones((F, K)), COCO_17, fps=30.0, options=FitOptions(min_keypoints=5))
    assert not fit.tracked[7] and np.isnan(fit.motion.root_translation_m[7]).all()
    assert fit.tracked[[0, 6, 8, 12, 19]].all()
    e = _mpjpe(fit.motion, walk)
    raw = np.nanmedian(np.linalg.norm(noisy - pts, axis=-1))
    assert np.nanmedian(e) < raw, (np.nanmedian(e), raw)  # better than the points it was fitted to
    # nothing at all: every frame untracked, with the reason
    none = fit_keypoints(np.full_like(pts, np.nan), np.zeros((F, K)), np.zeros((F, K)), COCO_17, fps=30.0)
    assert not none.tracked.any() and "no frame" in none.info["reason"]
