"""Multi-view triangulation: exact on exact data, robust to a wrong view, gated, undistorted."""

import numpy as np
import pytest

from capture.errors import ShapeError
from markerless.synthetic.virtual_rig import ring_rig
from tracking.body.triangulate import default_threshold_px, triangulate


@pytest.fixture(scope="module")
def rig():
    return ring_rig(4, radius_m=3.0, height_m=1.6, size=(640, 480), seed=3)  # lenses with distortion


def _points(n=200, seed=0):
    return np.random.default_rng(seed).uniform([-0.6, 0.1, -0.6], [0.6, 1.9, 0.6], (n, 3))


def _observe(rig, X):
    return np.stack([cam.project_world(X) for cam in rig])


def test_exact_observations_give_exact_points(rig):
    X = _points()
    assert any(np.any(c.dist != 0) for c in rig)
    tr = triangulate(rig, _observe(rig, X))
    np.testing.assert_allclose(tr.points_world, X, atol=1e-9)
    assert (tr.n_views == 4).all() and np.nanmax(tr.residual_px) < 1e-6 and tr.inliers.all()


def test_noise_averages_and_a_wrong_view_is_voted_out(rig):
    X = _points(400, seed=1)
    rng = np.random.default_rng(2)
    q = _observe(rig, X) + rng.normal(0, 2.0, (4, 400, 2))
    q[1, :100] += rng.normal(0, 60.0, (100, 2))  # camera 1 mislabels the first 100 points
    tr = triangulate(rig, q)
    e = np.linalg.norm(tr.points_world - X, axis=1)
    assert np.median(e) < 0.012 and e.max() < 0.05
    assert not tr.inliers[1, :100][np.linalg.norm(q[1, :100] - _observe(rig, X)[1, :100], axis=1) > 3 * default_threshold_px(rig)].any()
    # without RANSAC the mislabelled points fall apart (or lose the view only by the final gate)
    plain = triangulate(rig, q, ransac=False)
    e_plain = np.linalg.norm(plain.points_world[:100] - X[:100], axis=1)
    assert np.nanmedian(e_plain) > np.median(e[:100])


def test_missing_views_and_gating(rig):
    X = _points(50, seed=4)
    q = _observe(rig, X)
    q[2:, :10] = np.nan  # first 10 points seen by cameras 0 and 1 only
    q[1:, 10:20] = np.nan  # next 10 by camera 0 only: not triangulated
    conf = np.where(np.isfinite(q[..., 0]), 0.9, 0.0)
    tr = triangulate(rig, q, conf)
    assert (tr.n_views[:10] == 2).all() and np.isnan(tr.points_world[10:20]).all() and (tr.n_views[10:20] == 0).all()
    np.testing.assert_allclose(tr.points_world[:10], X[:10], atol=1e-8)
    # two views that disagree by far more than the threshold: rejected, not averaged
    q2 = q.copy()
    q2[1, :10] += 80.0
    tr2 = triangulate(rig, q2, threshold_px=10.0)
    assert np.isnan(tr2.points_world[:10]).all()
    with pytest.raises(ShapeError):
        triangulate(rig, q[:3])


def test_information_is_thin_along_the_ray_two_opposite_cameras_share(rig):
    """Cameras 0 and 2 face each other across the ring: depth along their common ray is barely measured."""
    X = np.array([[0.0, 1.0, 0.0]])
    q = _observe(rig, X)
    q[[1, 3]] = np.nan
    tr = triangulate(rig, q)
    w, v = np.linalg.eigh(tr.information[0])
    axis = rig[0].center_world - rig[2].center_world
    axis /= np.linalg.norm(axis)
    assert abs(v[:, 0] @ axis) > 0.9 and w[0] < 0.05 * w[2]
    full = triangulate(rig, _observe(rig, X))
    assert np.linalg.eigvalsh(full.information[0])[0] > 10 * w[0]  # four views: well measured every way
    # the information is the inverse covariance: 1 px of noise moves the point by about sqrt(diag(inv))
    rng = np.random.default_rng(5)
    many = np.repeat(_observe(rig, X), 400, axis=1) + rng.normal(0, 1.0, (4, 400, 2))
    spread = triangulate(rig, many).points_world
    np.testing.assert_allclose(np.cov(spread.T), np.linalg.inv(full.information[0]), rtol=0.35,
                               atol=0.1 * np.abs(np.linalg.inv(full.information[0])).max())
