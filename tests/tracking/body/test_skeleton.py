"""Skeleton validation, queries and the default 21-joint body."""

from __future__ import annotations

import numpy as np
import pytest

from capture.errors import InputError, ShapeError
from tracking.body.skeleton import DEFAULT_JOINTS, Skeleton, default_skeleton


def test_default_skeleton_layout_and_proportions():
    sk = default_skeleton()
    assert sk.joint_names == (
        "pelvis", "spine", "chest", "neck", "head",
        "l_clavicle", "l_shoulder", "l_elbow", "l_wrist",
        "r_clavicle", "r_shoulder", "r_elbow", "r_wrist",
        "l_hip", "l_knee", "l_ankle", "l_toe",
        "r_hip", "r_knee", "r_ankle", "r_toe",
    )  # fmt: skip
    assert sk.n_joints == 21 == len(DEFAULT_JOINTS)
    p = sk.rest_positions_m()
    n = sk.index
    assert abs(p[n("pelvis"), 1] - 0.95) < 1e-12
    # Y up: head above chest above pelvis above knees above ankles, all feet joints above the floor
    assert p[n("head"), 1] > p[n("neck"), 1] > p[n("chest"), 1] > p[n("pelvis"), 1] > p[n("l_knee"), 1] > p[n("l_ankle"), 1]
    assert 0.0 <= p[n("l_toe"), 1] < 0.05 and p[n("head"), 1] < 1.75
    assert 1.35 < p[n("l_shoulder"), 1] < 1.5
    # left is +X, faces +Z (toes in front of the ankles)
    assert p[n("l_shoulder"), 0] > 0 and p[n("l_hip"), 0] > 0 and p[n("l_wrist"), 0] > 0.6
    assert p[n("l_toe"), 2] > p[n("l_ankle"), 2]
    # mirror symmetry about X = 0
    for j, name in enumerate(sk.joint_names):
        if name.startswith("l_"):
            r = n("r_" + name[2:])
            assert np.allclose(p[r], p[j] * [-1, 1, 1])
    # limb lengths plausible at 1.75 m (metres)
    L = lambda a, b: np.linalg.norm(p[n(a)] - p[n(b)])  # noqa: E731
    assert 0.25 < L("l_shoulder", "l_elbow") < 0.35 and 0.2 < L("l_elbow", "l_wrist") < 0.3
    assert 0.38 < L("l_hip", "l_knee") < 0.48 and 0.36 < L("l_knee", "l_ankle") < 0.46
    # scaling
    assert np.allclose(default_skeleton(1.5).rest_positions_m(), p * 1.5 / 1.75)
    with pytest.raises(InputError):
        default_skeleton(-1)


def test_queries():
    sk = default_skeleton()
    assert sk.children(2) == (3, 5, 9)
    assert sk.children(4) == ()
    assert sk.index("l_knee") == 14
    with pytest.raises(InputError, match="l_knee"):
        sk.index("l_kne")
    assert sk.channel_orders == (None,) * 21
    assert sk.end_sites == (False,) * 21
    assert sk == default_skeleton() and sk != default_skeleton(1.8)
    assert sk.same_structure(default_skeleton(1.8))
    with pytest.raises(ValueError):
        sk.rest_offsets_m[0, 0] = 1.0  # read-only
    s2 = Skeleton(("a", "b", "c"), (-1, 0, 1), np.zeros((3, 3)), end_sites=(False, False, True),
                  channels=(("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"), ("Yrotation",), ()))  # fmt: skip
    assert s2.channel_orders == ("ZXY", "Y", "")
    assert s2.scaled(2.0).end_sites == s2.end_sites


@pytest.mark.parametrize(
    "kwargs, exc, match",
    [
        (dict(joint_names=("a", "a"), parents=(-1, 0), rest_offsets_m=np.zeros((2, 3))), InputError, "unique"),
        (dict(joint_names=("a", "b"), parents=(0, -1), rest_offsets_m=np.zeros((2, 3))), InputError, "root"),
        (dict(joint_names=("a", "b", "c"), parents=(-1, 2, 0), rest_offsets_m=np.zeros((3, 3))), InputError, "topological"),
        (dict(joint_names=("a", "b"), parents=(-1, -1), rest_offsets_m=np.zeros((2, 3))), InputError, "topological"),
        (dict(joint_names=("a", "b"), parents=(-1, 0), rest_offsets_m=np.zeros((3, 3))), ShapeError, "rest_offsets_m"),
        (dict(joint_names=("a", "b"), parents=(-1,), rest_offsets_m=np.zeros((2, 3))), ShapeError, "parents"),
        (dict(joint_names=("a", "b"), parents=(-1, 0), rest_offsets_m=np.full((2, 3), np.nan)), InputError, "finite"),
        (dict(joint_names=("a", "b", "c"), parents=(-1, 0, 1), rest_offsets_m=np.zeros((3, 3)), end_sites=(False, True, False)), InputError, "leaves"),
        (dict(joint_names=("a", "b"), parents=(-1, 0), rest_offsets_m=np.zeros((2, 3)), channels=(("Wrotation",), ())), InputError, "channels"),
        (dict(joint_names=("a", "b"), parents=(-1, 0), rest_offsets_m=np.zeros((2, 3)), end_sites=(False, True), channels=((), ("Xrotation",))), InputError, "end site"),
    ],
)
def test_validation(kwargs, exc, match):
    with pytest.raises(exc, match=match):
        Skeleton(**kwargs)
