"""Lens models and Camera: against cv2.projectPoints and mrcal.project, unprojection, validation."""

from __future__ import annotations

import dataclasses
import tomllib

import cv2
import mrcal
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from capture.errors import InputError, ShapeError
from calibration.camera import LENS_MODELS, Camera, distort_normalized, project, unproject
from calibration.rotation import matrix_to_rodrigues, rodrigues_to_matrix, transform_points

W, H = 1280, 720
CORE = [905.3, 910.7, 641.2, 357.9]
# Realistic lenses: a barrel-distorting webcam (opencv4/5), a rational wide-angle lens (opencv8)
# and the same with thin-prism terms (opencv12). Each is one-to-one over the whole image.
DIST = {
    "pinhole": [],
    "opencv4": [-0.28, 0.09, 1.2e-3, -5e-4],
    "opencv5": [-0.31, 0.12, 1.2e-3, -5e-4, -0.02],
    "opencv8": [0.52, -0.11, 1.2e-3, -5e-4, 0.012, 0.81, -0.05, 0.021],
    "opencv12": [0.52, -0.11, 1.2e-3, -5e-4, 0.012, 0.81, -0.05, 0.021, 1.1e-3, -2e-4, 6e-4, 1e-4],
}
MODELS = list(LENS_MODELS)


def intrinsics(model):
    return np.array(CORE + DIST[model])


def K_of(k):
    return np.array([[k[0], 0, k[2]], [0, k[1], k[3]], [0, 0, 1.0]])


def points_in_view(rng, n, margin=0.95):
    """Camera-frame points in front, spread over the field of view (normalised |x|<0.67, |y|<0.38)."""
    x = rng.uniform(-margin, margin, n) * (W / 2) / CORE[0]
    y = rng.uniform(-margin, margin, n) * (H / 2) / CORE[1]
    z = rng.uniform(0.3, 20.0, n)
    return np.stack([x * z, y * z, z], axis=-1)


def pixel_grid(step=20):
    u, v = np.meshgrid(np.arange(0, W, step, dtype=float), np.arange(0, H, step, dtype=float))
    return np.stack([u.ravel(), v.ravel()], -1)


def unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


@pytest.mark.parametrize("model", MODELS)
def test_project_matches_opencv(model):
    rng = np.random.default_rng(10)
    p = points_in_view(rng, 3000)
    k = intrinsics(model)
    q = project(p, model, k)
    dist = np.array(DIST[model]) if DIST[model] else None
    q_cv, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), K_of(k), dist)
    err = np.abs(q - q_cv[:, 0]).max()
    assert err < 1e-6, f"{model}: max |ours - cv2| = {err} px"


@pytest.mark.parametrize("model", MODELS)
def test_project_matches_mrcal(model):
    rng = np.random.default_rng(11)
    p = points_in_view(rng, 3000)
    k = intrinsics(model)
    q_m = mrcal.project(p, f"LENSMODEL_{model.upper()}", k)
    err = np.abs(project(p, model, k) - q_m).max()
    assert err < 1e-6, f"{model}: max |ours - mrcal| = {err} px"


@pytest.mark.parametrize("model", MODELS)
def test_unproject_recovers_ray(model):
    rng = np.random.default_rng(12)
    p = points_in_view(rng, 3000)
    k = intrinsics(model)
    v = unproject(project(p, model, k), model, k)
    assert v.shape == p.shape
    assert np.isfinite(v).all()
    np.testing.assert_array_equal(v[:, 2], 1.0)
    err = np.linalg.norm(unit(v) - unit(p), axis=-1).max()
    assert err < 1e-9, f"{model}: ray error {err}"


@pytest.mark.parametrize("model", MODELS)
def test_unproject_every_pixel_reprojects(model):
    """Pixels over the whole image (corners included) unproject, converge and reproject exactly."""
    k = intrinsics(model)
    q = pixel_grid()
    v = unproject(q, model, k)
    assert np.isfinite(v).all(), f"{model}: {np.isnan(v[:, 0]).sum()} pixels failed"
    # converged to ~1e-14 in normalised coordinates
    xd, yd = distort_normalized(v[:, 0], v[:, 1], list(k[4:]) + [0.0] * (16 - len(k)))
    res = np.hypot(xd - (q[:, 0] - k[2]) / k[0], yd - (q[:, 1] - k[3]) / k[1])
    assert res.max() < 1e-13, f"{model}: residual {res.max()}"
    np.testing.assert_allclose(project(v, model, k), q, rtol=0, atol=1e-9)
    # and agrees with mrcal's unproject (mrcal's own solver stops near 1e-11 px)
    v_m = mrcal.unproject(q, f"LENSMODEL_{model.upper()}", k)
    np.testing.assert_allclose(unit(v), unit(v_m), atol=1e-10)


def test_unproject_agrees_with_opencv_undistort():
    k = intrinsics("opencv8")
    q = pixel_grid(40)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-15)
    und = cv2.undistortPointsIter(q.reshape(-1, 1, 2), K_of(k), np.array(DIST["opencv8"]), None, None, crit)[:, 0]
    np.testing.assert_allclose(unproject(q, "opencv8", k)[:, :2], und, atol=1e-8)


def test_unproject_beyond_fold_is_nan():
    """Strong barrel distortion: r_d = r (1 - 0.5 r^2) peaks at r_d = 0.544; farther pixels have no ray."""
    k = np.array([500.0, 500.0, 320.0, 240.0, -0.5, 0.0, 0.0, 0.0])
    r_d = np.array([0.1, 0.3, 0.5, 0.54, 0.6, 0.8, 2.0])
    q = np.stack([320 + 500 * r_d, np.full_like(r_d, 240.0)], -1)
    v = unproject(q, "opencv4", k)
    ok = r_d < 0.5443
    assert np.isfinite(v[ok]).all()
    assert np.isnan(v[~ok]).all()
    # the solved rays are the ones inside the fold (r < sqrt(2/3))
    assert (np.hypot(v[ok, 0], v[ok, 1]) < np.sqrt(2 / 3)).all()
    np.testing.assert_allclose(project(v[ok], "opencv4", k), q[ok], atol=1e-9)


def test_behind_camera_and_nan_inputs():
    k = intrinsics("opencv8")
    p = np.array([[0.1, 0.2, 1.0], [0.1, 0.2, 0.0], [0.1, 0.2, -1.0], [np.nan, 0.2, 1.0], [0.1, 0.2, np.nan], [0.0, 0.0, 2.0]])
    with np.errstate(all="raise"):  # and no floating-point warnings
        q = project(p, "opencv8", k)
    assert np.isfinite(q[[0, 5]]).all()
    assert np.isnan(q[1:5]).all()
    np.testing.assert_allclose(q[5], CORE[2:4])
    v = unproject(np.array([[np.nan, 100.0], [100.0, np.inf], [640.0, 360.0]]), "opencv8", k)
    assert np.isnan(v[:2]).all() and np.isfinite(v[2]).all()
    assert np.isnan(unproject(np.array([[np.nan, 1.0]]), "pinhole", intrinsics("pinhole"))).all()


def test_shapes_broadcasting_and_errors():
    rng = np.random.default_rng(13)
    k = intrinsics("opencv5")
    p = points_in_view(rng, 24).reshape(2, 3, 4, 3)
    q = project(p, "opencv5", k)
    assert q.shape == (2, 3, 4, 2)
    assert unproject(q, "opencv5", k).shape == (2, 3, 4, 3)
    np.testing.assert_array_equal(q.reshape(-1, 2), project(p.reshape(-1, 3), "opencv5", k))
    assert project(np.zeros((0, 3)), "opencv5", k).shape == (0, 2)
    assert unproject(np.zeros((0, 2)), "opencv5", k).shape == (0, 3)
    # one set of intrinsics per camera, broadcast against the points
    ks = np.stack([k, k * np.array([1.1, 1.1, 1, 1, 0.5, 0.5, 1, 1, 0.5])])  # (2, 9)
    pts = points_in_view(rng, 10)
    qs = project(pts[None], "opencv5", ks[:, None])  # (2, 10, 2)
    for c in range(2):
        np.testing.assert_array_equal(qs[c], project(pts, "opencv5", ks[c]))
    vs = unproject(qs, "opencv5", ks[:, None])
    np.testing.assert_allclose(unit(vs), np.broadcast_to(unit(pts), vs.shape), atol=1e-9)

    with pytest.raises(ShapeError, match="points_cam"):
        project(np.zeros((5, 2)), "opencv5", k)
    with pytest.raises(ShapeError, match="pixels"):
        unproject(np.zeros((5, 3)), "opencv5", k)
    with pytest.raises(ShapeError, match="intrinsics.*opencv5.*9"):
        project(np.zeros((5, 3)), "opencv5", k[:8])
    with pytest.raises(ShapeError, match="points_cam"):
        project([["a", "b", "c"]], "opencv5", k)
    with pytest.raises(InputError, match="model.*fisheye"):
        project(np.zeros((5, 3)), "fisheye", k)


_c = st.floats(-1.0, 1.0, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(x=_c, y=_c, z=st.floats(0.2, 5.0), s=st.floats(1e-3, 1e3), model=st.sampled_from(MODELS))
def test_project_invariant_along_ray(x, y, z, s, model):
    """Points scaled along a ray project to the same pixel."""
    p = np.array([x * 0.6, y * 0.35, 1.0]) * z
    k = intrinsics(model)
    q1 = project(p, model, k)
    q2 = project(p * s, model, k)
    np.testing.assert_allclose(q2, q1, rtol=0, atol=1e-9)


# -- Camera -----------------------------------------------------------------------------------


def make_camera(model="opencv8", name="cam0", rt=(0.1, -0.3, 0.05, 0.2, -1.1, 3.5), info=None):
    return Camera(name, (W, H), model, intrinsics(model), np.array(rt), info or {})


@pytest.mark.parametrize("model", MODELS)
def test_camera_project_world_matches_opencv(model):
    rng = np.random.default_rng(14)
    cam = make_camera(model)
    p_cam = points_in_view(rng, 500)
    # build world points whose camera coordinates are p_cam
    R = rodrigues_to_matrix(cam.rt_cam_world[:3])
    p_world = (p_cam - cam.rt_cam_world[3:]) @ R
    np.testing.assert_allclose(cam.to_camera(p_world), p_cam, atol=1e-12)
    dist = cam.dist if cam.n_dist else None
    q_cv, _ = cv2.projectPoints(p_world, cam.rt_cam_world[:3], cam.rt_cam_world[3:], cam.K, dist)
    np.testing.assert_allclose(cam.project_world(p_world), q_cv[:, 0], rtol=0, atol=1e-6)
    np.testing.assert_array_equal(cam.project(p_cam), project(p_cam, model, cam.intrinsics))


def test_camera_properties():
    cam = make_camera("opencv8")
    np.testing.assert_array_equal(cam.K, K_of(intrinsics("opencv8")))
    np.testing.assert_array_equal(cam.dist, DIST["opencv8"])
    assert cam.n_dist == 8
    assert make_camera("pinhole").dist.shape == (0,)
    c = cam.center_world
    assert c.shape == (3,)
    np.testing.assert_allclose(cam.to_camera(c), np.zeros(3), atol=1e-14)
    np.testing.assert_allclose(transform_points(cam.rt_world_cam, np.zeros(3)), c, atol=1e-14)
    np.testing.assert_allclose(cam.R_cam_world, cv2.Rodrigues(cam.rt_cam_world[:3])[0], atol=1e-15)
    # world rays through pixels pass through the points they came from
    rng = np.random.default_rng(15)
    pw = transform_points(cam.rt_world_cam, points_in_view(rng, 50))
    origin, d = cam.rays_world(cam.project_world(pw))
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 1.0, atol=1e-14)
    np.testing.assert_allclose(unit(pw - origin), d, atol=1e-9)
    inside = cam.in_image(np.array([[0, 0], [W - 1, H - 1], [-1, 5], [5, H + 0.1], [np.nan, 3]]))
    np.testing.assert_array_equal(inside, [True, True, False, False, False])


def test_camera_is_immutable_and_validated():
    k = intrinsics("opencv4")
    src = k.copy()
    cam = Camera("c", (W, H), "opencv4", src, np.zeros(6), {"rms_px": 0.3})
    src[0] = 1.0  # the camera holds its own copy
    assert cam.intrinsics[0] == CORE[0]
    with pytest.raises(ValueError):
        cam.intrinsics[0] = 2.0
    with pytest.raises(ValueError):
        cam.rt_cam_world[0] = 2.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        cam.name = "other"
    with pytest.raises(TypeError):
        cam.info["rms_px"] = 1.0
    assert cam.intrinsics.dtype == np.float64 and cam.image_size == (W, H)
    # value equality and replace()
    assert cam == Camera("c", [W, H], "opencv4", list(k), [0] * 6, {"rms_px": 0.3})
    assert cam != dataclasses.replace(cam, name="d")
    assert hash(cam) == hash(Camera("c", (W, H), "opencv4", k, np.zeros(6), {"rms_px": 0.3}))
    # validation
    with pytest.raises(ShapeError, match="intrinsics.*opencv4.*8"):
        Camera("c", (W, H), "opencv4", intrinsics("opencv5"))
    with pytest.raises(InputError, match="unknown lens model"):
        Camera("c", (W, H), "kb4", k)
    with pytest.raises(InputError, match="non-finite"):
        Camera("c", (W, H), "opencv4", np.r_[k[:7], np.nan])
    with pytest.raises(InputError, match="rt_cam_world.*non-finite"):
        Camera("c", (W, H), "opencv4", k, [0, 0, 0, 0, np.inf, 0])
    with pytest.raises(ShapeError, match="rt_cam_world"):
        Camera("c", (W, H), "opencv4", k, np.zeros(7))
    with pytest.raises(InputError, match="focal"):
        Camera("c", (W, H), "opencv4", np.r_[-1.0, k[1:]])
    with pytest.raises(InputError, match="image_size"):
        Camera("c", (W, 0), "opencv4", k)
    with pytest.raises(InputError, match="image_size"):
        Camera("c", (1280.5, 720), "opencv4", k)
    with pytest.raises(InputError, match="name"):
        Camera("", (W, H), "opencv4", k)
    with pytest.raises(InputError, match="reserved"):
        Camera("c", (W, H), "opencv4", k, info={"model": "x"})
    with pytest.raises(ShapeError, match="points_world"):
        cam.project_world(np.zeros((3, 4)))


@pytest.mark.realdata
def test_real_lenses_from_caliscope(data_real):
    """The four calibrated webcams of the caliscope session (opencv5): cv2 agreement and inversion."""
    path = data_real / "calibration" / "caliscope_charuco_4cam" / "camera_array.toml"
    cams = tomllib.loads(path.read_text())["cameras"]
    rng = np.random.default_rng(16)
    for key, c in cams.items():
        w, h = c["size"]
        Kc = np.array(c["matrix"])
        d = np.array(c["distortions"])
        rt = np.concatenate([matrix_to_rodrigues(np.array(c["rotation"])), c["translation"]])
        cam = Camera(f"cam{key}", (w, h), "opencv5", np.r_[Kc[0, 0], Kc[1, 1], Kc[0, 2], Kc[1, 2], d], rt)
        # pixels over the whole image -> rays -> points at random depth -> same pixels
        u, v = np.meshgrid(np.linspace(0, w - 1, 33), np.linspace(0, h - 1, 19))
        q = np.stack([u.ravel(), v.ravel()], -1)
        origin, dirs = cam.rays_world(q)
        assert np.isfinite(dirs).all(), f"cam{key}: unprojection failed somewhere in the image"
        pw = origin + dirs * rng.uniform(0.5, 5.0, (len(q), 1))
        np.testing.assert_allclose(cam.project_world(pw), q, atol=1e-8)
        q_cv, _ = cv2.projectPoints(pw, rt[:3], rt[3:], cam.K, cam.dist)
        np.testing.assert_allclose(cam.project_world(pw), q_cv[:, 0], atol=1e-6)
