"""Per-frame IK solvers (retarget/ik.py): reachable targets on 2-, 3- and 7-joint chains to 0.1 mm,
unreachable targets stretched, singular straight chains, poles, hinge preservation of the analytic
two-bone, and the skeleton wrapper solve_limb. Chain kinematics and the Jacobian: test_ik_chain.py."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from capture.errors import InputError, ShapeError
from retarget import ik
from tracking.body import quaternion as qn
from tracking.body.kinematics import forward_kinematics
from tracking.body.skeleton import default_skeleton

ITERATIVE = ("dls", "transpose", "ccd")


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
    return ik.Chain(off, T)


# -- reachable targets ---------------------------------------------------------------------------


@pytest.mark.parametrize("method", ik.METHODS)
@pytest.mark.parametrize("n", [2, 3, 7])
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_reachable_targets_reach_0p1_mm(method, n, seed):
    rng = np.random.default_rng(1000 * n + seed)
    for _ in range(8):
        chain = rand_chain(rng, n)
        target = chain.positions(rand_quats(rng, n))[-1]  # FK of a random pose: reachable
        q0 = rand_quats(rng, n)
        res = ik.solve(chain, q0, target, method=method)
        assert res.rotations_xyzw.shape == (n, 4)
        assert res.method == method
        if method == "two_bone" and n != 2:
            assert not res.success and res.status == "not_applicable"
            assert "not applicable" in res.message
            np.testing.assert_allclose(res.rotations_xyzw, q0)
            continue
        assert res.success, res.message
        assert res.status == "ok"
        assert res.error_m <= 1e-4
        # the reported error is the one of the returned quaternions
        end = chain.positions(res.rotations_xyzw)[-1]
        assert np.linalg.norm(end - target) == pytest.approx(res.error_m, abs=1e-12)
        np.testing.assert_allclose(res.end_effector_world, end, atol=1e-12)
        # hemisphere of the input kept, unit quaternions
        assert np.all(np.sum(res.rotations_xyzw * q0, axis=1) >= 0)
        np.testing.assert_allclose(np.linalg.norm(res.rotations_xyzw, axis=1), 1.0, atol=1e-12)


def test_two_bone_is_exact_and_one_step():
    rng = np.random.default_rng(5)
    for _ in range(50):
        chain = rand_chain(rng, 2)
        target = chain.positions(rand_quats(rng, 2))[-1]
        res = ik.solve_two_bone(chain, rand_quats(rng, 2), target)
        assert res.success and res.iterations == 1
        assert res.error_m < 1e-12


def test_dls_converges_faster_than_transpose_and_ccd():
    rng = np.random.default_rng(11)
    its = {m: [] for m in ITERATIVE}
    for _ in range(20):
        chain = rand_chain(rng, 3)
        target = chain.positions(rand_quats(rng, 3))[-1]
        q0 = rand_quats(rng, 3)
        for m in ITERATIVE:
            its[m].append(ik.solve(chain, q0, target, method=m).iterations)
    assert np.mean(its["dls"]) < np.mean(its["ccd"]) < np.mean(its["transpose"])


# -- unreachable ---------------------------------------------------------------------------------


def assert_stretched_towards(chain, res, target):
    p = chain.positions(res.rotations_xyzw)
    base = chain.T_world_base[:3, 3]
    u = (target - base) / np.linalg.norm(target - base)
    along = np.concatenate([[0.0], np.cumsum(chain.lengths_m)])
    # every joint on the base -> target ray, at its cumulative bone length
    np.testing.assert_allclose(p, base + along[:, None] * u, atol=1e-3)
    assert np.linalg.norm(p[-1] - base) == pytest.approx(chain.reach_m, abs=1e-3)


@pytest.mark.parametrize("method", ik.METHODS)
@pytest.mark.parametrize("n", [2, 3, 7])
def test_unreachable_target_ends_stretched(method, n):
    rng = np.random.default_rng(50 + n)
    for _ in range(5):
        chain = rand_chain(rng, n)
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        target = chain.T_world_base[:3, 3] + direction * chain.reach_m * rng.uniform(1.05, 3.0)
        q0 = rand_quats(rng, n)
        res = ik.solve(chain, q0, target, method=method)
        assert not res.success
        if method == "two_bone" and n != 2:
            assert res.status == "not_applicable"
            continue
        assert res.status == "unreachable"
        assert "unreachable" in res.message
        assert res.error_m == pytest.approx(np.linalg.norm(target - chain.T_world_base[:3, 3]) - chain.reach_m, abs=1e-9)
        assert_stretched_towards(chain, res, target)


@pytest.mark.parametrize("method", ik.METHODS)
def test_target_just_at_full_reach_succeeds_stretched(method):
    chain = ik.Chain([[0.0, -0.42, 0.0], [0.1, -0.4, 0.0]])
    u = np.array([0.3, -1.0, 0.2]) / np.linalg.norm([0.3, -1.0, 0.2])
    target = u * chain.reach_m
    res = ik.solve(chain, qn.quat_identity((2,)), target, method=method)
    assert res.success and res.error_m < 1e-4
    assert_stretched_towards(chain, res, target)


def test_two_bone_too_close_is_unreachable_and_folded():
    chain = ik.Chain([[0.0, -0.5, 0.0], [0.0, -0.3, 0.0]])
    target = np.array([0.0, -0.1, 0.0])  # inside |l1 - l2| = 0.2 m
    res = ik.solve_two_bone(chain, qn.quat_identity((2,)), target, pole_world=[0, -0.3, 1])
    assert not res.success and res.status == "unreachable"
    p = chain.positions(res.rotations_xyzw)
    assert np.linalg.norm(p[2] - p[0]) == pytest.approx(0.2, abs=1e-9)  # fully folded
    assert res.error_m == pytest.approx(0.1, abs=1e-9)  # the closest the chain can get


# -- singular straight chains, poles, hinges --------------------------------------------------------


@pytest.mark.parametrize("method", ik.METHODS)
@pytest.mark.parametrize("n", [2, 3, 7])
def test_straight_chain_target_on_its_line(method, n):
    """A straight chain and a target on its own line: J^T e = 0 and CCD aligns nothing, so the
    iterative solvers must bend the chain out of the singularity."""
    chain = ik.Chain(np.tile([0.0, -0.2, 0.0], (n, 1)))
    target = np.array([0.0, -0.12 * n, 0.0])
    res = ik.solve(chain, qn.quat_identity((n,)), target, method=method)
    if method == "two_bone" and n != 2:
        assert res.status == "not_applicable"
        return
    assert res.success, res.message


@pytest.mark.parametrize("method", ik.METHODS)
def test_pole_sets_the_bend_side(method):
    chain = ik.Chain([[0.0, -0.42, 0.0], [0.0, -0.41, 0.0]], np.eye(4))
    target = np.array([0.05, -0.6, 0.1])
    for pole in ([0.0, -0.4, 1.0], [0.0, -0.4, -1.0], [1.0, -0.4, 0.0]):
        pole = np.array(pole)
        res = ik.solve(chain, qn.quat_identity((2,)), target, method=method, pole_world=pole)
        assert res.success, res.message
        p = chain.positions(res.rotations_xyzw)
        u = target / np.linalg.norm(target)
        knee_perp = p[1] - (p[1] @ u) * u
        pole_perp = pole - (pole @ u) * u
        cos = knee_perp @ pole_perp / np.linalg.norm(knee_perp) / np.linalg.norm(pole_perp)
        assert cos > 1 - 1e-6


def test_two_bone_keeps_a_hinge_knee_a_hinge():
    chain = ik.Chain([[0.0, -0.42, 0.0], [0.0, -0.41, 0.0]])
    rng = np.random.default_rng(3)
    for _ in range(20):
        q0 = np.stack([rand_quats(rng, 1)[0], qn.quat_from_axis_angle([1.0, 0.0, 0.0], rng.uniform(0.1, 2.0))])
        target = chain.positions(np.stack([rand_quats(rng, 1)[0], qn.quat_from_axis_angle([1.0, 0, 0], rng.uniform(0.1, 2.5))]))[-1]
        res = ik.solve_two_bone(chain, q0, target)
        assert res.success
        axis, angle = qn.quat_to_axis_angle(res.rotations_xyzw[1])
        assert angle > 0.05
        np.testing.assert_allclose(np.abs(axis), [1.0, 0.0, 0.0], atol=1e-9)


def test_failures_are_results():
    chain = ik.Chain(np.tile([0.0, -0.2, 0.0], (7, 1)))
    rng = np.random.default_rng(0)
    target = chain.positions(rand_quats(rng, 7))[-1]
    res = ik.solve_transpose(chain, rand_quats(rng, 7), target, max_iterations=2)
    assert not res.success and res.status == "max_iterations" and res.iterations == 2
    assert "max iterations" in res.message


# -- hypothesis: random chains -------------------------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(n=st.integers(1, 7), seed=st.integers(0, 2**31 - 1), method=st.sampled_from(ITERATIVE))
def test_random_chains_iterative_solvers(n, seed, method):
    rng = np.random.default_rng(seed)
    chain = rand_chain(rng, n)
    target = chain.positions(rand_quats(rng, n))[-1]
    res = ik.solve(chain, rand_quats(rng, n), target, method=method)
    assert res.success, res.message
    assert res.success == (res.error_m <= 1e-4)
    # solving again from the answer needs no iteration
    again = ik.solve(chain, res.rotations_xyzw, target, method=method)
    assert again.success and again.iterations == 0


# -- skeleton wrapper ----------------------------------------------------------------------------


@pytest.mark.parametrize("method", ik.METHODS)
def test_solve_limb_moves_only_the_leg(method):
    sk = default_skeleton()
    J = sk.n_joints
    rng = np.random.default_rng(9)
    rot = qn.quat_normalize(qn.quat_identity((J,)) + 0.1 * rng.normal(size=(J, 4)))
    root = np.array([0.1, 0.95, -0.2])
    idx = [sk.index("r_hip"), sk.index("r_knee"), sk.index("r_ankle")]
    pos, _ = forward_kinematics(sk, root[None], rot[None])
    target = pos[0, idx[-1]] + np.array([0.05, 0.15, 0.1])
    pole = pos[0, idx[1]] + np.array([0.0, 0.0, 1.0])
    res = ik.solve_limb(sk, root, rot, idx, target, method=method, pole_world=pole)
    assert res.success, res.message
    assert res.rotations_xyzw.shape == (J, 4)
    changed = np.nonzero(np.any(res.rotations_xyzw != rot, axis=1))[0]
    assert set(changed) <= {idx[0], idx[1]}
    pos2, _ = forward_kinematics(sk, root[None], res.rotations_xyzw[None])
    assert np.linalg.norm(pos2[0, idx[-1]] - target) < 1e-4
    np.testing.assert_allclose(pos2[0, : idx[0]], pos[0, : idx[0]], atol=1e-12)  # rest of the body untouched
    assert (pos2[0, idx[1]] - pos[0, idx[0]])[2] > 0  # knee forward, towards the pole


def test_solve_limb_from_rest_straight_leg_straight_up():
    """The T-pose leg is straight; a foot target straight above the ankle is on the leg's line."""
    sk = default_skeleton()
    rot = qn.quat_identity((sk.n_joints,))
    root = np.array([0.0, 0.95, 0.0])
    idx = [sk.index("l_hip"), sk.index("l_knee"), sk.index("l_ankle")]
    pos, _ = forward_kinematics(sk, root[None], rot[None])
    for method in ik.METHODS:
        res = ik.solve_limb(sk, root, rot, idx, pos[0, idx[-1]] + [0.0, 0.1, 0.0], method=method, pole_world=[0.09, 0.5, 1.0])
        assert res.success, (method, res.message)


def test_input_errors():
    chain = ik.Chain([[0.0, -0.4, 0.0], [0.0, -0.4, 0.0]])
    q = qn.quat_identity((2,))
    with pytest.raises(InputError, match="unknown method"):
        ik.solve(chain, q, [0.0, -0.5, 0.0], method="fabrik")
    with pytest.raises(ShapeError):
        ik.solve(chain, q[:1], [0.0, -0.5, 0.0])
    with pytest.raises(ShapeError):
        ik.solve(chain, q, [0.0, -0.5])
    with pytest.raises(InputError):
        ik.solve(chain, q, [0.0, np.nan, 0.0])
