"""Rodrigues rotations and rt transforms: against cv2.Rodrigues, round trips, invariants."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from capture.errors import ShapeError
from calibration.rotation import (
    T_to_rt,
    compose_rt,
    invert_rt,
    matrix_to_rodrigues,
    rodrigues_to_matrix,
    rt_to_T,
    transform_points,
)


def _random_r(rng, n, max_angle=np.pi):
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    return axis * rng.uniform(0, max_angle, size=(n, 1))


def _special_r():
    """Zero, tiny, around the Taylor switch, near and at pi."""
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    angles = [0.0, 1e-12, 1e-8, 9.99e-5, 1.0001e-4, 1e-3, 1.0, np.pi - 1e-3, np.pi - 1e-7, np.pi]
    return np.array([axis * a for a in angles] + [[np.pi, 0, 0], [0, np.pi, 0], [0, 0, np.pi]])


def test_rodrigues_to_matrix_matches_opencv():
    rng = np.random.default_rng(1)
    r = np.concatenate([_random_r(rng, 200), _special_r()])
    R = rodrigues_to_matrix(r)
    assert R.shape == (len(r), 3, 3)
    R_cv = np.stack([cv2.Rodrigues(v)[0] for v in r])
    np.testing.assert_allclose(R, R_cv, rtol=0, atol=2e-15)
    # orthonormal, det +1
    np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), R.shape), atol=1e-15)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-14)


def test_matrix_to_rodrigues_round_trip():
    rng = np.random.default_rng(2)
    r = _random_r(rng, 500, max_angle=np.pi - 1e-3)
    np.testing.assert_allclose(matrix_to_rodrigues(rodrigues_to_matrix(r)), r, rtol=0, atol=1e-13)
    # special angles: compare the rotations (at pi, r and -r are the same rotation)
    rs = _special_r()
    back = matrix_to_rodrigues(rodrigues_to_matrix(rs))
    np.testing.assert_allclose(rodrigues_to_matrix(back), rodrigues_to_matrix(rs), atol=1e-14)
    np.testing.assert_allclose(np.linalg.norm(back, axis=1), np.linalg.norm(rs, axis=1), atol=1e-7)
    # tiny angles keep their relative precision
    tiny = np.array([[1e-12, -2e-12, 3e-12]])
    np.testing.assert_allclose(matrix_to_rodrigues(rodrigues_to_matrix(tiny)), tiny, rtol=1e-3, atol=0)


def test_matrix_to_rodrigues_matches_opencv():
    rng = np.random.default_rng(3)
    r = _random_r(rng, 100, max_angle=3.0)
    R = rodrigues_to_matrix(r)
    r_cv = np.stack([cv2.Rodrigues(m)[0][:, 0] for m in R])
    np.testing.assert_allclose(matrix_to_rodrigues(R), r_cv, atol=1e-12)


def test_batch_shapes_and_nan():
    rng = np.random.default_rng(4)
    r = _random_r(rng, 24).reshape(2, 3, 4, 3)
    assert rodrigues_to_matrix(r).shape == (2, 3, 4, 3, 3)
    assert matrix_to_rodrigues(rodrigues_to_matrix(r)).shape == (2, 3, 4, 3)
    r[0, 1, 2] = np.nan
    R = rodrigues_to_matrix(r)
    assert np.isnan(R[0, 1, 2]).all() and np.isfinite(R[1]).all()
    back = matrix_to_rodrigues(R)
    assert np.isnan(back[0, 1, 2]).all() and np.isfinite(back[1]).all()


def test_rt_T_round_trip_and_compose():
    rng = np.random.default_rng(5)
    rt_ab = np.concatenate([_random_r(rng, 50, 3.0), rng.normal(size=(50, 3))], axis=1)
    rt_bc = np.concatenate([_random_r(rng, 50, 3.0), rng.normal(size=(50, 3))], axis=1)
    T_ab = rt_to_T(rt_ab)
    assert T_ab.shape == (50, 4, 4)
    np.testing.assert_array_equal(T_ab[:, 3], np.broadcast_to([0, 0, 0, 1.0], (50, 4)))
    np.testing.assert_allclose(T_to_rt(T_ab), rt_ab, atol=1e-12)
    T_ac = T_ab @ rt_to_T(rt_bc)
    np.testing.assert_allclose(rt_to_T(compose_rt(rt_ab, rt_bc)), T_ac, atol=1e-12)
    # inverse
    ident = compose_rt(rt_ab, invert_rt(rt_ab))
    np.testing.assert_allclose(ident, np.zeros((50, 6)), atol=1e-12)
    np.testing.assert_allclose(rt_to_T(invert_rt(rt_ab)), np.linalg.inv(T_ab), atol=1e-12)
    # composition acts on points as the successive maps
    p = rng.normal(size=(50, 3))
    np.testing.assert_allclose(
        transform_points(compose_rt(rt_ab, rt_bc), p), transform_points(rt_ab, transform_points(rt_bc, p)), atol=1e-12
    )


def test_transform_points_matches_opencv_and_broadcasts():
    rng = np.random.default_rng(6)
    rt = np.concatenate([_random_r(rng, 1)[0], [0.1, -0.2, 3.0]])
    p = rng.normal(size=(7, 5, 3))
    out = transform_points(rt, p)
    assert out.shape == (7, 5, 3)
    R = cv2.Rodrigues(rt[:3])[0]
    np.testing.assert_allclose(out, p @ R.T + rt[3:], atol=1e-14)
    # one transform per point
    rts = np.concatenate([_random_r(rng, 5), rng.normal(size=(5, 3))], axis=1)
    q = transform_points(rts, p)  # (5,6) against (7,5,3)
    expect = np.stack([transform_points(rts[j], p[:, j]) for j in range(5)], axis=1)
    np.testing.assert_allclose(q, expect, atol=1e-14)


def test_shape_errors_name_the_argument():
    with pytest.raises(ShapeError, match="points_b"):
        transform_points(np.zeros(6), np.zeros((4, 2)))
    with pytest.raises(ShapeError, match="rt_a_b"):
        transform_points(np.zeros(5), np.zeros((4, 3)))
    with pytest.raises(ShapeError, match=r"\br\b"):
        rodrigues_to_matrix(np.zeros(4))
    with pytest.raises(ShapeError, match="R"):
        matrix_to_rodrigues(np.zeros((3, 4)))
    with pytest.raises(ShapeError, match="T"):
        T_to_rt(np.eye(3))
    with pytest.raises(ShapeError, match="rt_b_c"):
        compose_rt(np.zeros(6), np.zeros(3))
    with pytest.raises(ShapeError, match="points_b"):
        transform_points(np.zeros(6), "abc")


_finite = st.floats(-10, 10, allow_nan=False, allow_infinity=False)


@settings(max_examples=200, deadline=None)
@given(
    r=st.tuples(_finite, _finite, _finite),
    t=st.tuples(_finite, _finite, _finite),
    p=st.lists(st.tuples(_finite, _finite, _finite), min_size=1, max_size=5),
)
def test_transform_invert_round_trip(r, t, p):
    rt = np.array(r + t)
    pts = np.array(p)
    back = transform_points(invert_rt(rt), transform_points(rt, pts))
    np.testing.assert_allclose(back, pts, rtol=0, atol=1e-12 * (1 + np.abs(pts).max() + np.abs(t).max()))


@settings(max_examples=200, deadline=None)
@given(r=st.tuples(_finite, _finite, _finite))
def test_rodrigues_round_trip_is_same_rotation(r):
    R = rodrigues_to_matrix(np.array(r))
    R2 = rodrigues_to_matrix(matrix_to_rodrigues(R))
    np.testing.assert_allclose(R2, R, atol=1e-13)
    assert np.linalg.norm(matrix_to_rodrigues(R)) <= np.pi + 1e-12
