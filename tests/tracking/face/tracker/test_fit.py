"""The frame fit on rendered heads (exact truth), and the first pose from a detection box."""

from __future__ import annotations

import math

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from calibration.camera import Camera
from markerless.synthetic.face import face_identity, face_mesh
from markerless.synthetic.raster import render
from markerless.synthetic.scene import LIGHTING_PRESETS
from markerless.synthetic.virtual_rig import look_at
from tracking.body.quaternion import quat_from_euler, quat_to_matrix
from tracking.face.candide import load_candide
from tracking.face.detection.crops import box_from_landmarks
from tracking.face.tracker.geometry import HeadPose
from tracking.face.tracker.initialise import box_landmarks, model_landmarks, pose_from_landmarks, pose_from_views
from tracking.face.tracker.projection import camera_arrays, project_points
from tracking.face.tracker.shaped import shaped_face
from tracking.face.tracker.solver import FaceState, Priors, fit_frame
from tracking.face.tracker.tracker import FaceTracker


def _camera(name="cam", x=0.0):
    rt = look_at([x, 1.5, 0.5], [0.0, 1.5, 0.0])
    return Camera(name, (320, 240), "pinhole", [330.0, 330.0, 159.5, 119.5], rt)


def _head(ident, ypr_deg, au=None):
    q = quat_from_euler(np.radians(ypr_deg), "YXZ")
    t = np.array([0.0, 1.5, 0.0])
    return q, t, face_mesh(ident, None, au, q, t, neck=False)


@pytest.fixture(scope="module")
def scene():
    ident = face_identity(3)
    model = load_candide()
    face = shaped_face(model, ident.shape_dict, ident.eye_corner_distance_m)
    cam = _camera()
    light = LIGHTING_PRESETS["soft"].render_kwargs()
    frames = {}
    for key, ypr, au in (("a", (0, 0, 0), None), ("b", (6, 4, 2), None), ("c", (6, 4, 2), {"jaw_drop": 0.6, "smile": 0.5})):
        q, t, meshes = _head(ident, ypr, au)
        img = render(meshes, cam, supersample=2, background_bgr=(90, 110, 130), **light).image
        frames[key] = (img, HeadPose(quat_to_matrix(q), t))
    return face, cam, frames


def _angle(Ra, Rb):
    return math.degrees(math.acos(np.clip((np.trace(Ra @ Rb.T) - 1) / 2, -1, 1)))


def test_fit_follows_a_rendered_head_and_its_units(scene):
    face, cam, frames = scene
    tk = FaceTracker([cam], face)
    img_a, pose_a = frames["a"]
    start = FaceState(pose_a, np.zeros(len(face.au_keys)), {})
    tk.appearance, lights = tk._new_appearance(tk._views({cam.name: img_a}, start, tk._ones), start)
    au_idx = {k: i for i, k in enumerate(face.au_keys)}
    with threadpool_limits(1, user_api="blas"):
        for key, expect in (("b", {}), ("c", {"jaw_drop": 0.6, "smile": 0.5})):
            img, truth = frames[key]
            init = FaceState(pose_a, np.zeros(len(face.au_keys)), lights)
            views = tk._views({cam.name: img}, init, tk.appearance)
            res = fit_frame(views, face.geometry, face.scale, init, priors=Priors(motion_rot_sd=math.radians(20)),
                            schedule=((2, 6, "huber"), (1, 4, "tukey"), (0, 3, "tukey")))
            assert _angle(res.state.pose.R, truth.R) < 0.7, key
            assert np.linalg.norm(res.state.pose.t - truth.t) < 0.003, key
            c = dict(zip(face.au_keys, res.state.coef))
            # the jaw exactly; the smile, at 80 px a face, shares the mouth corners with its neighbours
            assert abs(c["jaw_drop"] - expect.get("jaw_drop", 0.0)) < 0.15, (key, c)
            if "smile" in expect:
                assert c["smile"] > 0.2, (key, c)
            quiet = ("inner_brow_raiser", "outer_brow_raiser", "brow_lowerer", "eyes_closed", "lip_corner_depressor")
            assert all(c[k] < 0.15 for k in quiet), (key, c)
            if not expect:
                assert max(c.values()) < 0.15, (key, c)


def test_box_landmarks_invert_the_detectors_box():
    lm = np.array([[100.0, 120.0], [140.0, 118.0], [121.0, 160.0]])
    box = box_from_landmarks(lm)
    back = box_landmarks(box)
    # the box keeps the eyes' centre and spacing (it is a window: rotation and fine layout are lost)
    assert np.allclose(back[:2].mean(0), lm[:2].mean(0), atol=1.5)
    assert abs(np.linalg.norm(back[1] - back[0]) - np.linalg.norm(lm[1] - lm[0])) < 2.0


def test_pose_from_landmarks_puts_the_model_on_them():
    model = load_candide()
    face = shaped_face(model)
    cam = _camera()
    ca = camera_arrays(cam)
    for up in (None, (0.0, 1.0, 0.0)):
        q = quat_from_euler(np.radians([0, 0, 8]), "YXZ")
        truth = HeadPose(quat_to_matrix(q), np.array([0.01, 1.51, 0.0]))
        px = project_points(ca, truth, face.scale, model_landmarks(face))[0]
        lm = px[[1, 0, 2]]  # image-left eye is the subject's right
        pose = pose_from_landmarks(lm, cam, face, up)
        back = project_points(ca, pose, face.scale, model_landmarks(face))[0][[1, 0, 2]]
        assert np.abs(back[:2] - lm[:2]).max() < 1.0  # the eyes land on the eyes
        if up is not None:  # upright and level: the truth up to the small roll's effect on the mouth
            assert _angle(pose.R, truth.R) < 1.5


def test_several_cameras_measure_the_faces_size_and_depth():
    model = load_candide()
    face = shaped_face(model)
    cams = {"l": _camera("l", -0.06), "r": _camera("r", 0.06)}
    truth = HeadPose(np.eye(3), np.array([0.0, 1.5, 0.0]))
    true_scale = face.scale * 0.95
    lms = {}
    for n, c in cams.items():
        px = project_points(camera_arrays(c), truth, true_scale, model_landmarks(face))[0]
        lms[n] = px[[1, 0, 2]]
    pose, scale = pose_from_views(lms, cams, face, up_world=(0.0, 1.0, 0.0))
    assert scale == pytest.approx(true_scale, rel=1e-6)
    assert _angle(pose.R, truth.R) < 0.5
    mid = 0.5 * (model_landmarks(face)[0] + model_landmarks(face)[1])
    assert np.linalg.norm((pose.R @ (scale * mid) + pose.t) - (truth.R @ (true_scale * mid) + truth.t)) < 1e-6
