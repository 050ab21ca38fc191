"""Texture samples, model bases at the samples, projection Jacobians (against finite differences)."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.camera import Camera
from tracking.face.candide import TRACKED_AUS, candide_geometry, load_candide
from tracking.face.tracker.geometry import HeadPose, sample_bases
from tracking.face.tracker.projection import camera_arrays, intensity_jacobian, project_points, project_samples
from tracking.face.tracker.shaped import shaped_face
from tracking.face.tracker.texture import texture_image, texture_levels


@pytest.fixture(scope="module")
def model():
    return load_candide()


def test_levels_cover_the_face_and_sit_on_their_triangles(model):
    levels = texture_levels(model, (0.04, 0.08))
    grid = [int(lv.on_grid.sum()) for lv in levels]
    assert grid[0] > 3 * grid[1] > 0
    for lv in levels:
        assert np.allclose(lv.bary.sum(axis=1), 1.0) and lv.bary.min() >= 0.0
        # a grid sample's frontal position is its triangle's barycentric point
        xy = lv.interpolate(model.vertices0)[:, :2]
        assert np.allclose(xy[lv.on_grid], lv.xy[lv.on_grid], atol=1e-9)
        assert np.allclose(xy, lv.xy, atol=1e-9)
        img = texture_image(lv, np.ones(lv.n), 0.0)
        assert img.shape == lv.grid_shape and img.sum() == np.unique(np.stack([lv.rows, lv.cols], 1), axis=0).shape[0]


def test_thin_triangles_get_samples_of_their_own(model):
    lv = texture_levels(model, (0.05,), min_per_triangle=2)[0]
    counts = np.bincount(lv.tri, minlength=len(model.faces))
    a = model.vertices0[model.faces][:, :, :2]
    d1, d2 = a[:, 1] - a[:, 0], a[:, 2] - a[:, 0]
    front = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0] > 1e-12
    assert counts[front].min() >= 2
    assert (~lv.on_grid).sum() > 0


def test_sample_points_follow_the_model(model):
    lv = texture_levels(model, (0.05,))[0]
    b = sample_bases(model, lv)
    rng = np.random.default_rng(0)
    sig = rng.normal(0, 0.3, len(model.su_keys))
    alpha = rng.uniform(0, 1, len(TRACKED_AUS))
    V = candide_geometry(model, sig, dict(zip(TRACKED_AUS, alpha)))
    assert np.allclose(b.points(sig, alpha), lv.interpolate(V), atol=1e-12)


def _camera(distorted: bool) -> Camera:
    k = [520.0, 522.0, 318.0, 241.0] + ([-0.08, 0.03, 1e-3, -5e-4, 0.004] if distorted else [])
    return Camera("c", (640, 480), "opencv5" if distorted else "pinhole", k, [0.05, -0.2, 0.03, 0.02, -1.4, 0.3])


@pytest.mark.parametrize("distorted", [False, True])
def test_pixel_jacobian_matches_finite_differences(model, distorted):
    cam = camera_arrays(_camera(distorted))
    face = shaped_face(model)
    g = face.geometry[1]
    R = candide_geometry(model)  # noqa: F841  (model loads)
    rc = _camera(distorted).R_cam_world
    pose = HeadPose(rc.T @ np.diag([1.0, -1.0, -1.0]) @ _rot([0.2, -0.3, 0.1]), rc.T @ (np.array([0.03, -0.02, 0.65]) - rc @ np.zeros(3)) + _camera(distorted).center_world)
    coef = np.full(g.deform.shape[0], 0.3)
    P = g.points(coef)
    pr = project_samples(cam, pose, face.scale, P, g.deform)
    eps = 1e-6
    cols = []
    for k in range(6):
        d = np.zeros(6)
        d[k] = eps
        p1 = project_samples(cam, pose.updated(d[:3], d[3:]), face.scale, P, jacobian=False).px
        p0 = project_samples(cam, pose.updated(-d[:3], -d[3:]), face.scale, P, jacobian=False).px
        cols.append((p1 - p0) / (2 * eps))
    for j in range(g.deform.shape[0]):
        c1, c0 = coef.copy(), coef.copy()
        c1[j] += eps
        c0[j] -= eps
        p1 = project_samples(cam, pose, face.scale, g.points(c1), jacobian=False).px
        p0 = project_samples(cam, pose, face.scale, g.points(c0), jacobian=False).px
        cols.append((p1 - p0) / (2 * eps))
    num = np.stack(cols, axis=2)
    scale = np.abs(num).max(axis=(0, 1)) + 1e-9
    assert np.all(np.abs(num - pr.J).max(axis=(0, 1)) / scale < 1e-5)
    # the fast path: the same pixels, and the Jacobian contracted with an image gradient
    px, X = project_points(cam, pose, face.scale, P)
    assert np.allclose(px, pr.px) and np.allclose(X, pr.X_cam)
    grad = np.random.default_rng(1).normal(size=(len(P), 2))
    Jg = intensity_jacobian(cam, pose, face.scale, P, g.deform, X, grad)
    assert np.allclose(Jg, np.einsum("ni,nik->nk", grad, pr.J), rtol=1e-9, atol=1e-9)


def _rot(w):
    from tracking.face.tracker.geometry import _expm

    return _expm(np.asarray(w, dtype=np.float64))
