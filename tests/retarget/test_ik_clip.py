"""Whole-clip IK in CasADi (retarget/ik_clip.py): contacts held to 0.1 mm, smooth corrections
(compared with naive per-frame IK), soft targets, inequality contacts, infeasible contacts as
results, and the skeleton wrapper."""

from __future__ import annotations

import numpy as np
import pytest

from retarget import ik, ik_clip
from tracking.body import quaternion as qn
from tracking.body.kinematics import forward_kinematics
from tracking.body.skeleton import default_skeleton

LEG = np.array([[0.0, -0.42, 0.0], [0.0, -0.41, 0.0], [0.0, -0.05, 0.14]])


def swing_clip(F=40, n=2, fps=30.0):
    """A leg swinging forward and back under a hip that drifts forward: (offsets, T_base, rotations)."""
    t = np.arange(F) / fps
    z = np.zeros(F)
    rot = np.zeros((F, n, 4))
    rot[:, 0] = qn.quat_from_euler(np.stack([0.4 * np.sin(2 * np.pi * t), 0.1 * np.sin(2 * np.pi * t + 1), z], -1), "XYZ")
    rot[:, 1] = qn.quat_from_euler(np.stack([0.6 + 0.4 * np.sin(2 * np.pi * t + 0.5), z, z], -1), "XYZ")
    if n > 2:
        rot[:, 2] = qn.quat_from_euler(np.stack([0.2 * np.sin(2 * np.pi * t), z, z], -1), "XYZ")
    T = np.tile(np.eye(4), (F, 1, 1))
    T[:, :3, 3] = np.stack([0.05 * t, 0.9 + 0.02 * np.sin(4 * np.pi * t), 0.3 * t], -1)
    return LEG[:n], T, rot


def naive_per_frame(off, T, rot, mask, point):
    """Per-frame DLS on contact frames only, the rest left as it was: the popping baseline."""
    out = rot.copy()
    for f in np.nonzero(mask)[0]:
        res = ik.solve_dls(ik.Chain(off, T[f]), rot[f], point)
        assert res.success
        out[f] = res.rotations_xyzw
    return out


def correction(q_out, q_in):
    """Rotation vectors of q_out * q_in^-1 (F, n, 3)."""
    d = qn.quat_mul(q_out, qn.quat_conj(q_in))
    axis, angle = qn.quat_to_axis_angle(d)
    return axis * angle[..., None]


@pytest.mark.parametrize("n", [2, 3])
def test_contact_held_and_smooth(n):
    off, T, rot = swing_clip(40, n)
    mask = np.zeros(40, dtype=bool)
    mask[10:21] = True
    res = ik_clip.solve_clip(off, T, rot, contact_mask=mask)
    assert res.success, res.message
    assert res.contact_runs == ((10, 21),)
    point = res.contact_points_world[0]
    # end effector, from the returned quaternions, within 0.1 mm of the contact point
    p = np.array([ik.Chain(off, T[f]).positions(res.rotations_xyzw[f])[-1] for f in range(40)])
    np.testing.assert_allclose(p, res.end_effector_world, atol=1e-12)
    assert np.max(np.linalg.norm(p[10:21] - point, axis=1)) < 1e-4
    # the input itself slides by centimetres over the run, so the solver did work
    p_in = np.array([ik.Chain(off, T[f]).positions(rot[f])[-1] for f in range(40)])
    assert np.max(np.linalg.norm(p_in[10:21] - point, axis=1)) > 0.02
    # smooth: the correction's second differences are far smaller than naive per-frame IK's
    corr = correction(res.rotations_xyzw, rot)
    np.testing.assert_allclose(corr, res.offsets_rotvec, atol=1e-9)
    naive = correction(naive_per_frame(off, T, rot, mask, point), rot)
    jerk = np.abs(np.diff(corr, 2, axis=0)).max()
    jerk_naive = np.abs(np.diff(naive, 2, axis=0)).max()
    assert jerk < 0.2 * jerk_naive
    # and it fades out away from the contact
    size = np.linalg.norm(corr, axis=-1).max(axis=1)
    assert size[[0, 39]].max() < 0.25 * size.max()
    assert res.solve_time_s < 10


def test_given_contact_points_are_used():
    off, T, rot = swing_clip(40, 2)
    mask = np.zeros(40, dtype=bool)
    mask[5:12] = True
    mask[25:33] = True
    pts = np.full((40, 3), np.nan)
    pts[5:12] = [0.0, 0.12, 0.05]
    pts[25:33] = [0.02, 0.12, 0.3]
    res = ik_clip.solve_clip(off, T, rot, contact_mask=mask, contact_points_world=pts)
    assert res.success, res.message
    assert res.contact_runs == ((5, 12), (25, 33))
    np.testing.assert_allclose(res.contact_points_world, [[0.0, 0.12, 0.05], [0.02, 0.12, 0.3]])
    assert res.contact_error_m < 1e-4
    assert np.max(np.linalg.norm(res.end_effector_world[25:33] - [0.02, 0.12, 0.3], axis=1)) < 1e-4


def test_inequality_contacts():
    off, T, rot = swing_clip(30, 2)
    mask = np.zeros(30, dtype=bool)
    mask[8:16] = True
    res = ik_clip.solve_clip(off, T, rot, contact_mask=mask, contact="inequality", contact_tol_m=1e-3)
    assert res.success, res.message
    assert res.contact_error_m <= 1e-3 * (1 + 1e-6)
    assert res.contact_error_m > 1e-5  # a radius really, not an equality


def test_soft_targets_are_followed():
    off, T, rot = swing_clip(30, 3)
    p_in = ik_clip._fk_numpy(np.broadcast_to(off, (30, 3, 3)), T, qn.quat_to_matrix(rot))
    targets = p_in + [0.0, 0.02, 0.01]
    targets[::3] = np.nan  # frames without a goal
    res = ik_clip.solve_clip(off, T, rot, targets_world=targets, target_weight=1e5)
    assert res.success, res.message
    has = np.all(np.isfinite(targets), axis=1)
    before = np.sqrt(np.mean(np.sum((p_in[has] - targets[has]) ** 2, axis=1)))
    assert res.target_rms_m < 0.1 * before
    assert res.contact_runs == () and res.contact_points_world.shape == (0, 3)


def test_unreachable_contact_is_a_result():
    off, T, rot = swing_clip(20, 2)
    mask = np.zeros(20, dtype=bool)
    mask[5:10] = True
    pts = np.zeros((20, 3))
    pts[:] = [0.0, -2.0, 0.0]  # 2.9 m below a 0.83 m leg
    res = ik_clip.solve_clip(off, T, rot, contact_mask=mask, contact_points_world=pts, max_iterations=50)
    assert not res.success
    assert res.status != "Solve_Succeeded"
    assert res.contact_error_m > 1.0


def test_no_contacts_no_targets_keeps_the_input():
    off, T, rot = swing_clip(15, 2)
    res = ik_clip.solve_clip(off, T, rot)
    assert res.success
    np.testing.assert_allclose(np.abs(np.sum(res.rotations_xyzw * rot, axis=-1)), 1.0, atol=1e-12)


def test_contact_runs():
    assert ik_clip.contact_runs([0, 1, 1, 0, 1]) == ((1, 3), (4, 5))
    assert ik_clip.contact_runs(np.zeros(4, bool)) == ()
    assert ik_clip.contact_runs(np.ones(3, bool)) == ((0, 3),)


def test_solve_clip_limb_on_the_default_skeleton():
    sk = default_skeleton()
    F, J = 30, sk.n_joints
    t = np.arange(F) / 30.0
    rot = np.tile(qn.quat_identity((J,)), (F, 1, 1))
    hip, knee, ankle = sk.index("l_hip"), sk.index("l_knee"), sk.index("l_ankle")
    rot[:, hip] = qn.quat_from_axis_angle([1.0, 0.0, 0.0], -0.3 * np.sin(2 * np.pi * t))
    rot[:, knee] = qn.quat_from_axis_angle([1.0, 0.0, 0.0], 0.3 + 0.2 * np.sin(2 * np.pi * t))
    root = np.stack([np.zeros(F), 0.93 + 0.01 * np.sin(4 * np.pi * t), 0.4 * t], -1)
    mask = np.zeros(F, dtype=bool)
    mask[8:18] = True
    res = ik_clip.solve_clip_limb(sk, root, rot, [hip, knee, ankle], contact_mask=mask)
    assert res.success, res.message
    assert res.rotations_xyzw.shape == (F, J, 4)
    changed = np.nonzero(np.any(res.rotations_xyzw != rot, axis=(0, 2)))[0]
    assert set(changed) <= {hip, knee}
    pos, _ = forward_kinematics(sk, root, res.rotations_xyzw)
    np.testing.assert_allclose(pos[:, ankle], res.end_effector_world, atol=1e-12)
    assert np.max(np.linalg.norm(pos[8:18, ankle] - res.contact_points_world[0], axis=1)) < 1e-4
