"""Quaternion helpers against scipy's Rotation (also xyzw), plus invariants under hypothesis."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation, Slerp

from capture.errors import InputError, ShapeError
from tracking.body import quaternion as qn

TAIT_BRYAN = ["".join(p) for p in itertools.permutations("XYZ")]
PROPER = ["XYX", "XZX", "YXY", "YZY", "ZXZ", "ZYZ"]


def _random_quats(n, seed=0):
    return Rotation.random(n, random_state=seed).as_quat()


def _same_rotation(q1, q2, atol=1e-12):
    """|<q1, q2>| = 1 (q and -q are one rotation)."""
    return np.abs(np.abs(np.sum(q1 * q2, axis=-1)) - 1.0).max() <= atol


def test_mul_conj_rotate_match_scipy():
    a, b = _random_quats(200, 1), _random_quats(200, 2)
    ab = qn.quat_mul(a, b)
    ref = (Rotation.from_quat(a) * Rotation.from_quat(b)).as_quat()
    assert _same_rotation(ab, ref)
    assert _same_rotation(qn.quat_conj(a), Rotation.from_quat(a).inv().as_quat())
    assert np.array_equal(qn.quat_conj(a)[:, 3], a[:, 3])
    v = np.random.default_rng(3).normal(size=(200, 3))
    assert np.allclose(qn.quat_rotate(a, v), Rotation.from_quat(a).apply(v), atol=1e-14)
    # broadcasting: one rotation, many vectors
    assert qn.quat_rotate(a[0], v).shape == (200, 3)


def test_matrix_conversions_match_scipy():
    q = _random_quats(500, 4)
    R = qn.quat_to_matrix(q)
    assert np.allclose(R, Rotation.from_quat(q).as_matrix(), atol=1e-15)
    q2 = qn.matrix_to_quat(R)
    assert _same_rotation(q2, q)
    assert np.all(q2[:, 3] >= 0)
    # the branches of Shepperd's method: rotations by ~180 degrees about each axis
    for axis in np.eye(3):
        qq = qn.quat_from_axis_angle(axis, np.pi - 1e-9)
        assert _same_rotation(qn.matrix_to_quat(qn.quat_to_matrix(qq)), qq)


def test_axis_angle_matches_scipy():
    rng = np.random.default_rng(5)
    axis = rng.normal(size=(100, 3))
    angle = rng.uniform(-np.pi, np.pi, 100)
    q = qn.quat_from_axis_angle(axis, angle)
    rv = axis / np.linalg.norm(axis, axis=1, keepdims=True) * angle[:, None]
    assert np.allclose(q, Rotation.from_rotvec(rv).as_quat() * np.sign(q[:, 3:4]), atol=1e-15)
    ax, an = qn.quat_to_axis_angle(q)
    assert np.allclose(ax * an[:, None], Rotation.from_quat(q).as_rotvec(), atol=1e-13)
    assert np.allclose(qn.quat_from_axis_angle([0.0, 0.0, 0.0], 0.0), [0, 0, 0, 1])


@pytest.mark.parametrize("order", TAIT_BRYAN + PROPER)
@pytest.mark.parametrize("intrinsic", [True, False])
def test_euler_matches_scipy(order, intrinsic):
    seq = order if intrinsic else order.lower()
    rng = np.random.default_rng(6)
    ang = rng.uniform(-np.pi, np.pi, (300, 3))
    q = qn.quat_from_euler(ang, order, intrinsic)
    assert _same_rotation(q, Rotation.from_euler(seq, ang).as_quat())
    qr = _random_quats(300, 7)
    e = qn.quat_to_euler(qr, order, intrinsic)
    assert np.allclose(e, Rotation.from_quat(qr).as_euler(seq), atol=1e-12)
    assert _same_rotation(qn.quat_from_euler(e, order, intrinsic), qr, 1e-14)


def test_intrinsic_euler_is_matrix_product_in_channel_order():
    a = np.deg2rad([30.0, -50.0, 110.0])
    R = qn.quat_to_matrix(qn.quat_from_euler(a, "ZXY"))
    Rz = Rotation.from_euler("z", a[0]).as_matrix()
    Rx = Rotation.from_euler("x", a[1]).as_matrix()
    Ry = Rotation.from_euler("y", a[2]).as_matrix()
    assert np.allclose(R, Rz @ Rx @ Ry, atol=1e-15)
    # one and two letters
    assert np.allclose(qn.quat_to_matrix(qn.quat_from_euler(a[:2], "ZX")), Rz @ Rx, atol=1e-15)
    assert np.allclose(qn.quat_to_matrix(qn.quat_from_euler(a[:1], "Z")), Rz, atol=1e-15)


@pytest.mark.parametrize("order", TAIT_BRYAN + PROPER)
@pytest.mark.parametrize("intrinsic", [True, False])
def test_euler_exact_gimbal_lock(order, intrinsic):
    """Exactly locked middle angles (quaternions with exact zeros) still round-trip, with the last
    angle of the convention set to 0; and angles just off the lock round-trip too."""
    elem = {c: (lambda a, c=c: qn.quat_from_euler([a], c)) for c in "XYZ"}
    exact_half_turn = {c: np.eye(4)[i] for i, c in enumerate("XYZ")}  # 180 degrees, exact components
    if order[0] == order[2]:  # proper Euler: middle 0 or pi
        locked = [elem[order[0]](0.7), qn.quat_mul(elem[order[0]](0.4), exact_half_turn[order[1]])]
    else:  # Tait-Bryan: middle +-90 degrees, from an exact rotation matrix
        locked = []
        for sgn in (1.0, -1.0):
            R = np.rint(Rotation.from_euler(order[1], sgn * 90, degrees=True).as_matrix())
            locked.append(qn.matrix_to_quat(R))
    for q in locked:
        e = qn.quat_to_euler(q, order, intrinsic)
        assert e[2] == 0.0
        assert _same_rotation(qn.quat_from_euler(e, order, intrinsic), q, 1e-15)
    near = np.array([0.4, (np.pi / 2 if order[0] != order[2] else 0.0) + 1e-9, -0.3])
    q = qn.quat_from_euler(near, order, intrinsic)
    assert _same_rotation(qn.quat_from_euler(qn.quat_to_euler(q, order, intrinsic), order, intrinsic), q, 1e-15)


def test_slerp_matches_scipy():
    q = _random_quats(2, 8)
    t = np.linspace(0, 1, 11)
    ours = qn.quat_slerp(q[0], q[1], t)
    ref = Slerp([0, 1], Rotation.from_quat(q))(t).as_quat()
    assert _same_rotation(ours, ref, 1e-12)
    assert _same_rotation(qn.quat_slerp(q[0], q[0], 0.3), q[0])


def test_nan_propagates_and_errors():
    q = np.array([[np.nan] * 4, [0, 0, 0, 1.0]])
    assert np.all(np.isnan(qn.quat_to_matrix(q)[0])) and np.allclose(qn.quat_to_matrix(q)[1], np.eye(3))
    assert np.all(np.isnan(qn.matrix_to_quat(qn.quat_to_matrix(q))[0]))
    assert np.all(np.isnan(qn.quat_normalize(np.zeros(4))))
    with pytest.raises(ShapeError):
        qn.quat_mul(np.zeros(3), np.zeros(4))
    with pytest.raises(ShapeError):
        qn.matrix_to_quat(np.eye(4))
    for bad in ("ZZX", "ABC", "", "XYZX"):
        with pytest.raises(InputError):
            qn.quat_from_euler(np.zeros(3), bad)
    with pytest.raises(InputError):
        qn.quat_to_euler(np.array([0, 0, 0, 1.0]), "ZY")


_comp = st.floats(-10, 10, allow_nan=False, width=64)
_quat = arrays(np.float64, (4,), elements=_comp).filter(lambda q: np.linalg.norm(q) > 1e-3)


@settings(max_examples=200, deadline=None)
@given(_quat)
def test_invariants(q):
    u = qn.quat_normalize(q)
    assert abs(np.linalg.norm(u) - 1.0) < 1e-15
    R = qn.quat_to_matrix(q)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-14)
    assert abs(np.linalg.det(R) - 1.0) < 1e-14
    q2 = qn.matrix_to_quat(R)
    assert np.allclose(q2, u, atol=1e-12) or np.allclose(q2, -u, atol=1e-12)
    # products of unit quaternions stay unit
    assert abs(np.linalg.norm(qn.quat_mul(u, qn.quat_conj(u[::-1] / np.linalg.norm(u)))) - 1.0) < 1e-14


@settings(max_examples=200, deadline=None)
@given(_quat, st.sampled_from(TAIT_BRYAN + PROPER), st.booleans())
def test_euler_roundtrip_invariant(q, order, intrinsic):
    u = qn.quat_normalize(q)
    e = qn.quat_to_euler(u, order, intrinsic)
    assert np.all(np.abs(e) <= np.pi + 1e-15)
    assert _same_rotation(qn.quat_from_euler(e, order, intrinsic), u, 1e-13)
