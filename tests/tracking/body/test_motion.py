"""Motion construction, normalisation, NaN frames and slicing."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from capture.errors import InputError, ShapeError
from tracking.body.motion import Motion
from tracking.body.skeleton import default_skeleton


def _motion(F=5, seed=0):
    sk = default_skeleton()
    q = Rotation.random(F * sk.n_joints, random_state=seed).as_quat().reshape(F, sk.n_joints, 4)
    root = np.random.default_rng(seed).normal(size=(F, 3))
    return Motion(sk, 30.0, root, q)


def test_basic_properties_and_readonly():
    m = _motion()
    assert (m.n_frames, m.n_joints, m.fps, m.duration_s) == (5, 21, 30.0, 5 / 30)
    assert np.allclose(m.times_s(), np.arange(5) / 30)
    assert m.tracked().all()
    with pytest.raises(ValueError):
        m.rotations_xyzw[0, 0, 0] = 0.0
    lt = m.local_translations_m()
    assert np.array_equal(lt[:, 0], m.root_translation_m) and np.array_equal(lt[:, 1], np.broadcast_to(m.skeleton.rest_offsets_m[1], (5, 3)))
    sub = m.frames(1, 5, 2)
    assert sub.n_frames == 2 and sub.fps == 15.0 and np.array_equal(sub.rotations_xyzw, m.rotations_xyzw[1:5:2])
    assert m == _motion() and m != _motion(seed=1)


def test_normalisation_keeps_unit_quaternions_bit_exact():
    m = _motion()
    again = Motion(m.skeleton, m.fps, m.root_translation_m, m.rotations_xyzw)
    assert np.array_equal(again.rotations_xyzw, m.rotations_xyzw)
    scaled = Motion(m.skeleton, m.fps, m.root_translation_m, 2.5 * m.rotations_xyzw)
    assert np.allclose(scaled.rotations_xyzw, m.rotations_xyzw, atol=1e-15)
    assert np.allclose(np.linalg.norm(scaled.rotations_xyzw, axis=-1), 1.0, atol=1e-15)


def test_nan_frames_are_untracked():
    m = _motion()
    q = np.array(m.rotations_xyzw)
    q[2] = np.nan
    r = np.array(m.root_translation_m)
    r[2] = np.nan
    m2 = m.replace(rotations_xyzw=q, root_translation_m=r)
    assert m2.tracked().tolist() == [True, True, False, True, True]
    assert np.all(np.isnan(m2.rotations_xyzw[2]))


def test_validation():
    m = _motion()
    sk = m.skeleton
    with pytest.raises(ShapeError, match="rotations_xyzw"):
        Motion(sk, 30, m.root_translation_m, m.rotations_xyzw[:, :5])
    with pytest.raises(ShapeError, match="root_translation_m"):
        Motion(sk, 30, m.root_translation_m[:3], m.rotations_xyzw)
    with pytest.raises(InputError, match="fps"):
        Motion(sk, 0, m.root_translation_m, m.rotations_xyzw)
    q = np.array(m.rotations_xyzw)
    q[1, 3] = 0
    with pytest.raises(InputError, match=r"rotations_xyzw\[1, 3\].*neck"):
        Motion(sk, 30, m.root_translation_m, q)
    with pytest.raises(ShapeError, match="joint_translations_m"):
        Motion(sk, 30, m.root_translation_m, m.rotations_xyzw, np.zeros((5, 3, 3)))
