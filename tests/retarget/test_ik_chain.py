"""Chains for IK (retarget/ik_chain.py): forward kinematics against tracking.body.kinematics, the
analytic Jacobian against finite differences, world-rotation updates, cutting chains out of
skeletons, and input checks."""

from __future__ import annotations

import numpy as np
import pytest

from capture.errors import InputError, ShapeError
from retarget import ik_chain
from retarget.ik_chain import Chain
from tracking.body import quaternion as qn
from tracking.body.kinematics import forward_kinematics
from tracking.body.skeleton import Skeleton, default_skeleton


def rand_quats(rng, n):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def rand_chain(rng, n):
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    off = d * rng.uniform(0.1, 0.5, size=(n, 1))
    T = np.eye(4)
    T[:3, :3] = qn.quat_to_matrix(rand_quats(rng, 1))[0]
    T[:3, 3] = rng.normal(size=3)
    return Chain(off, T)


def chain_skeleton(chain: Chain) -> Skeleton:
    """The chain as a skeleton: a fixed root at the base, then n joints and the end effector."""
    n = chain.n_joints
    names = ("base",) + tuple(f"j{i}" for i in range(n)) + ("end",)
    offsets = np.zeros((n + 2, 3))
    offsets[2:] = chain.offsets_m
    return Skeleton(names, tuple(range(-1, n + 1)), offsets)


def fk_reference(chain: Chain, q):
    """Positions (n + 1, 3) and world rotations xyzw (n, 4) through tracking.body.kinematics."""
    sk = chain_skeleton(chain)
    rot = np.concatenate([qn.matrix_to_quat(chain.T_world_base[:3, :3])[None], q, qn.quat_identity((1,))])
    pos, rw = forward_kinematics(sk, chain.T_world_base[None, :3, 3], rot[None])
    return pos[0, 1:], rw[0, 1:-1]


@pytest.mark.parametrize("n", [1, 2, 3, 7])
def test_chain_positions_match_skeleton_fk(n):
    rng = np.random.default_rng(n)
    chain = rand_chain(rng, n)
    q = rand_quats(rng, n)
    ref, _ = fk_reference(chain, q)
    np.testing.assert_allclose(chain.positions(q), ref, atol=1e-12)


@pytest.mark.parametrize("n", [2, 3, 7])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_jacobian_matches_finite_differences(n, seed):
    rng = np.random.default_rng(100 + seed)
    chain = rand_chain(rng, n)
    q = rand_quats(rng, n)
    J = ik_chain.chain_jacobian(chain, q)
    assert J.shape == (3, 3 * n)
    _, q_w = fk_reference(chain, q)
    q_parent = np.concatenate([qn.matrix_to_quat(chain.T_world_base[:3, :3])[None], q_w[:-1]])
    eps = 1e-6
    J_fd = np.zeros_like(J)
    for i in range(n):
        for k in range(3):
            ends = []
            for s in (eps, -eps):
                # turn joint i's world frame by s about world axis k, independently of retarget.ik
                turn = qn.quat_from_axis_angle(np.eye(3)[k], s)
                qi = qn.quat_mul(qn.quat_conj(q_parent[i]), qn.quat_mul(turn, q_w[i]))
                q2 = q.copy()
                q2[i] = qi
                ends.append(fk_reference(chain, q2)[0][-1])
            J_fd[:, 3 * i + k] = (ends[0] - ends[1]) / (2 * eps)
    np.testing.assert_allclose(J, J_fd, atol=1e-8)


def test_apply_world_rotations_first_order():
    rng = np.random.default_rng(7)
    chain = rand_chain(rng, 4)
    q = rand_quats(rng, 4)
    W = rng.normal(size=(4, 3)) * 1e-5
    p0 = chain.positions(q)[-1]
    p1 = chain.positions(ik_chain.apply_world_rotations(chain, q, W))[-1]
    dp = ik_chain.chain_jacobian(chain, q) @ W.ravel()
    assert np.linalg.norm(p1 - p0 - dp) < 1e-3 * np.linalg.norm(dp)


def test_chain_from_skeleton_checks_links():
    sk = default_skeleton()
    rot = qn.quat_identity((sk.n_joints,))
    with pytest.raises(InputError, match="not a child"):
        ik_chain.chain_from_skeleton(sk, np.zeros(3), rot, [sk.index("l_hip"), sk.index("l_ankle")])
    with pytest.raises(ShapeError):
        ik_chain.chain_from_skeleton(sk, np.zeros(3), rot[:5], [13, 14, 15])


def test_chain_from_skeleton_matches_skeleton_fk():
    sk = default_skeleton()
    rng = np.random.default_rng(4)
    rot = qn.quat_normalize(qn.quat_identity((sk.n_joints,)) + 0.3 * rng.normal(size=(sk.n_joints, 4)))
    root = np.array([0.2, 0.9, -0.1])
    idx = [sk.index(n) for n in ("chest", "l_clavicle", "l_shoulder", "l_elbow", "l_wrist")]
    chain, q = ik_chain.chain_from_skeleton(sk, root, rot, idx)
    assert chain.n_joints == 4 and q.shape == (4, 4)
    pos, _ = forward_kinematics(sk, root[None], rot[None])
    np.testing.assert_allclose(chain.positions(q), pos[0, idx], atol=1e-12)
    np.testing.assert_allclose(chain.lengths_m, np.linalg.norm(sk.rest_offsets_m[idx[1:]], axis=1))


def test_chain_and_result_are_read_only():
    chain = Chain([[0.0, -0.4, 0.0], [0.0, -0.4, 0.0]])
    with pytest.raises(ValueError):
        chain.offsets_m[0, 0] = 1.0
    assert chain.reach_m == pytest.approx(0.8) and chain.min_reach_m == 0.0
    res = ik_chain.IKResult(qn.quat_identity((2,)), True, "ok", "converged", 1, 0.0, np.zeros(3), "dls")
    with pytest.raises(ValueError):
        res.rotations_xyzw[0, 0] = 1.0


def test_chain_input_errors():
    with pytest.raises(InputError, match="zero length"):
        Chain([[0.0, 0.0, 0.0], [0.0, -0.4, 0.0]])
    with pytest.raises(InputError, match="rigid"):
        Chain([[0.0, -0.4, 0.0]], np.diag([2.0, 1.0, 1.0, 1.0]))
    with pytest.raises(ShapeError):
        Chain(np.zeros((2, 2)))
    chain = Chain([[0.0, -0.4, 0.0]])
    with pytest.raises(ShapeError):
        chain.positions(np.zeros((2, 4)))
    with pytest.raises(InputError):
        chain.positions(np.zeros((1, 4)))
