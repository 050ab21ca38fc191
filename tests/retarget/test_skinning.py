"""Skinning: LBS against a brute-force per-vertex loop of v' = sum_i w_i M_i v, and DQS keeping
the cross-section of a twisted joint where LBS collapses it."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from capture.errors import InputError, ShapeError
from retarget.skinning import (
    dual_quaternion_skinning,
    linear_blend_skinning,
    matrices_to_dual_quaternions,
    skinning_matrices,
)
from tracking.body.kinematics import global_transforms
from tracking.body.skeleton import Skeleton


def _random_rig(J, rng, chain):
    parents = [-1] + [j - 1 if chain else int(rng.integers(0, j)) for j in range(1, J)]
    sk = Skeleton(tuple(f"j{j}" for j in range(J)), tuple(parents), rng.normal(size=(J, 3)) * 0.4)
    ident = np.tile([0, 0, 0, 1.0], (J, 1))
    T_rest = global_transforms(sk, sk.rest_offsets_m[0], ident)
    return sk, T_rest


def _random_weights(V, J, rng, max_influences=4):
    w = np.zeros((V, J))
    for v in range(V):
        k = int(rng.integers(1, min(max_influences, J) + 1))
        idx = rng.choice(J, size=k, replace=False)
        w[v, idx] = rng.uniform(0.05, 1.0, k)
    return w / w.sum(axis=1, keepdims=True)


def _brute_force_lbs(vertices, weights, T_rest, T):
    """v' = sum_i w_i M_i v, M_i = T_i inv(T_rest_i), one vertex and one bone at a time."""
    out = np.zeros((T.shape[0], len(vertices), 3))
    for f in range(T.shape[0]):
        for v in range(len(vertices)):
            acc = np.zeros(4)
            vh = np.append(vertices[v], 1.0)
            for i in range(T.shape[1]):
                if weights[v, i] != 0:
                    M = T[f, i] @ np.linalg.inv(T_rest[i])
                    acc += weights[v, i] * (M @ vh)
            out[f, v] = acc[:3]
    return out


@pytest.mark.parametrize("chain", [True, False])
def test_lbs_equals_brute_force(chain):
    rng = np.random.default_rng(10 + chain)
    J, V, F = 7, 60, 3
    sk, T_rest = _random_rig(J, rng, chain)
    q = Rotation.random(F * J, random_state=11).as_quat().reshape(F, J, 4)
    T = global_transforms(sk, rng.normal(size=(F, 3)), q)
    verts = rng.normal(size=(V, 3))
    w = _random_weights(V, J, rng)
    ours = linear_blend_skinning(verts, w, T_rest, T)
    ref = _brute_force_lbs(verts, w, T_rest, T)
    assert ours.shape == (F, V, 3)
    assert np.abs(ours - ref).max() < 1e-9
    # single frame shape
    one = linear_blend_skinning(verts, w, T_rest, T[1])
    assert one.shape == (V, 3) and np.abs(one - ref[1]).max() < 1e-9
    # non-rigid bones (scale) are fine for LBS
    Ts = T.copy()
    Ts[..., :3, :3] *= 1.5
    assert np.abs(linear_blend_skinning(verts, w, T_rest, Ts) - _brute_force_lbs(verts, w, T_rest, Ts)).max() < 1e-9


def test_rest_pose_is_identity_for_both():
    rng = np.random.default_rng(12)
    sk, T_rest = _random_rig(5, rng, False)
    verts = rng.normal(size=(30, 3))
    w = _random_weights(30, 5, rng)
    assert np.abs(linear_blend_skinning(verts, w, T_rest, T_rest) - verts).max() < 1e-12
    assert np.abs(dual_quaternion_skinning(verts, w, T_rest, T_rest) - verts).max() < 1e-12


def test_dqs_rigid_cases_match_lbs():
    rng = np.random.default_rng(13)
    J, V, F = 6, 40, 2
    sk, T_rest = _random_rig(J, rng, False)
    q = Rotation.random(F * J, random_state=14).as_quat().reshape(F, J, 4)
    T = global_transforms(sk, rng.normal(size=(F, 3)), q)
    verts = rng.normal(size=(V, 3))
    # one influence per vertex: both are the bone's rigid motion exactly
    w1 = _random_weights(V, J, rng, max_influences=1)
    assert np.abs(dual_quaternion_skinning(verts, w1, T_rest, T) - linear_blend_skinning(verts, w1, T_rest, T)).max() < 1e-12
    # bones that only translate: blending translations is linear in both
    Tt = np.tile(np.eye(4), (F, J, 1, 1))
    Tt[..., :3, 3] = rng.normal(size=(F, J, 3))
    w = _random_weights(V, J, rng)
    assert np.abs(dual_quaternion_skinning(verts, w, np.tile(np.eye(4), (J, 1, 1)), Tt) - linear_blend_skinning(verts, w, np.tile(np.eye(4), (J, 1, 1)), Tt)).max() < 1e-12


def test_dual_quaternion_of_rigid_transform():
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec([0.3, -0.2, 0.9]).as_matrix()
    T[:3, 3] = [1.0, 2.0, -3.0]
    r, d = matrices_to_dual_quaternions(T)
    assert abs(np.linalg.norm(r) - 1) < 1e-15 and abs(np.dot(r, d)) < 1e-15
    with pytest.raises(InputError, match="rigid"):
        matrices_to_dual_quaternions(np.diag([2.0, 1, 1, 1]))


def _twisted_cylinder(twist_deg, n_around=64, radius=0.1):
    """Two bones along +X (joint 0 at the origin, joint 1 at x = 1); bone 1 twisted about X.
    Rings of vertices at x = 0.5 (bone 0), 1.0 (the joint, weights 0.5 / 0.5) and 1.5 (bone 1)."""
    a = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
    rings = []
    weights = []
    for x, w in [(0.5, (1.0, 0.0)), (1.0, (0.5, 0.5)), (1.5, (0.0, 1.0))]:
        rings.append(np.c_[np.full(n_around, x), radius * np.cos(a), radius * np.sin(a)])
        weights.append(np.tile(w, (n_around, 1)))
    verts = np.concatenate(rings)
    w = np.concatenate(weights)
    T_rest = np.tile(np.eye(4), (2, 1, 1))
    T_rest[1, 0, 3] = 1.0
    T = T_rest.copy()
    T[1, :3, :3] = Rotation.from_euler("x", twist_deg, degrees=True).as_matrix()
    return verts, w, T_rest, T, n_around


def _polygon_area_yz(ring):
    y, z = ring[:, 1], ring[:, 2]
    return 0.5 * abs(np.dot(y, np.roll(z, -1)) - np.dot(z, np.roll(y, -1)))


def test_dqs_keeps_twisted_cross_section_lbs_collapses():
    verts, w, T_rest, T, n = _twisted_cylinder(90.0)
    rest_area = _polygon_area_yz(verts[n : 2 * n])
    lbs = linear_blend_skinning(verts, w, T_rest, T)
    dqs = dual_quaternion_skinning(verts, w, T_rest, T)
    lbs_ratio = _polygon_area_yz(lbs[n : 2 * n]) / rest_area
    dqs_ratio = _polygon_area_yz(dqs[n : 2 * n]) / rest_area
    # LBS averages v and its 90-degree turn: radius * cos(45 deg), area * 0.5
    assert abs(lbs_ratio - 0.5) < 0.01, lbs_ratio
    assert abs(dqs_ratio - 1.0) < 0.05, dqs_ratio
    # the joint ring stays on the bone axis' plane x = 1, and DQS turns it by half the twist
    assert np.allclose(dqs[n : 2 * n, 0], 1.0, atol=1e-12)
    ang = np.arctan2(dqs[n, 2], dqs[n, 1])
    assert abs(np.degrees(ang) - 45.0) < 1e-9
    # the rings on one bone are moved rigidly by both
    assert np.allclose(lbs[2 * n :], dqs[2 * n :], atol=1e-12) and np.allclose(lbs[:n], verts[:n])


def test_dqs_antipodal_quaternions_blend_the_short_way():
    """Bones turned +170 and -170 degrees about X are 20 degrees apart through 180: the 50/50 blend
    must be the 180-degree turn (LBS, blending matrices, gives a near-collapse)."""
    T_rest = np.tile(np.eye(4), (2, 1, 1))
    T = T_rest.copy()
    T[0, :3, :3] = Rotation.from_euler("x", 170, degrees=True).as_matrix()
    T[1, :3, :3] = Rotation.from_euler("x", -170, degrees=True).as_matrix()
    r, _ = matrices_to_dual_quaternions(T)
    assert np.dot(r[0], r[1]) < 0  # the two lie in opposite hemispheres as given
    v = np.array([[0.0, 1.0, 0.0]])
    out = dual_quaternion_skinning(v, [[0.5, 0.5]], T_rest, T)
    assert np.allclose(out, [[0.0, -1.0, 0.0]], atol=1e-12)


def test_input_checks():
    verts, w, T_rest, T, _ = _twisted_cylinder(30.0)
    with pytest.raises(InputError, match="row sums"):
        linear_blend_skinning(verts, w * 0.5, T_rest, T)
    with pytest.raises(InputError, match="non-negative"):
        linear_blend_skinning(verts, w - 0.6, T_rest, T)
    with pytest.raises(ShapeError, match="weights"):
        linear_blend_skinning(verts, w[:, :1], T_rest, T)
    with pytest.raises(ShapeError, match="vertices_rest"):
        linear_blend_skinning(verts[:, :2], w, T_rest, T)
    with pytest.raises(ShapeError, match="joints"):
        skinning_matrices(T_rest, T[:1])
    Ts = T.copy()
    Ts[1, :3, :3] *= 2
    with pytest.raises(InputError, match="rigid"):
        dual_quaternion_skinning(verts, w, T_rest, Ts)
