"""Keyframe reduction: every original frame within the bound, few keys where the curve allows."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from capture.errors import InputError
from retarget.keyframes import (
    ReductionBounds,
    channel_error,
    evaluate,
    hemisphere_continuous,
    linear_key_floor,
    reduce_channel,
)
from tracking.body import quaternion as qn


def _curve(kind, seed, F, noise):
    rng = np.random.default_rng(seed)
    t = np.arange(F) / 60.0
    freq = rng.uniform(0.2, 3.0, 3)
    amp = rng.uniform(0.05, 1.0, 3)
    base = amp * np.sin(np.outer(t, freq) * 2 * np.pi + rng.uniform(0, 6, 3)) + rng.normal(0, noise, (F, 3))
    if kind == "rotation":
        q = qn.quat_from_euler(base, "ZYX")
        q[rng.random(F) < 0.3] *= -1  # random signs: same rotations
        return t, q
    if kind == "translation":
        return t, 0.2 * base
    return t, np.clip(base, 0, 1)  # weights


@settings(max_examples=40, deadline=None)
@given(st.sampled_from(["rotation", "translation", "weights"]), st.sampled_from(["LINEAR", "CUBICSPLINE"]),
       st.integers(0, 10**6), st.integers(2, 400), st.sampled_from([0.0, 1e-4, 3e-3]))
def test_every_frame_within_the_bound(kind, interp, seed, F, noise):
    t, v = _curve(kind, seed, F, noise)
    tol = ReductionBounds().tolerance(kind)
    r = reduce_channel(t, v, kind, tol, interpolation=interp)
    err = channel_error(kind, evaluate(r, kind, t.astype(np.float32)), v)
    assert err.max() <= tol * (1 + 1e-9) + 1e-12
    assert r.kept[0] == 0 and r.kept[-1] == F - 1 and np.all(np.diff(r.kept) > 0)
    assert np.all(np.diff(r.times) > 0) and r.times.dtype == np.float32 and r.values.dtype == np.float32
    assert r.max_error == pytest.approx(err.max(), rel=1e-4, abs=1e-9)
    if kind == "rotation":
        vals = r.values[:, 1] if interp == "CUBICSPLINE" else r.values
        assert np.abs(np.linalg.norm(vals, axis=1) - 1).max() < 1e-6
        assert np.all(np.sum(vals[1:] * vals[:-1], axis=1) >= 0)  # one hemisphere
    if interp == "CUBICSPLINE":
        assert r.values.shape == (r.n_keys, 3, v.shape[1]) and np.all(r.values[0, 0] == 0) and np.all(r.values[-1, 2] == 0)


def test_piecewise_linear_curves_keep_their_corners():
    t = np.arange(301) / 30.0
    knots = [0, 40, 120, 200, 300]
    vals = np.array([[0, 0, 0], [1, 0, 0], [1, 2, 0], [0, 2, 1], [0, 0, 0]], float)
    v = np.stack([np.interp(np.arange(301), knots, vals[:, k]) for k in range(3)], 1)
    r = reduce_channel(t, v, "translation", 1e-6)
    assert r.kept.tolist() == knots
    # a rotation at constant angular speed needs its two end keys only
    q = qn.quat_from_axis_angle([0, 0, 1], np.linspace(0, 2.5, 200))
    assert reduce_channel(np.arange(200) / 60, q, "rotation", np.deg2rad(0.1)).n_keys == 2
    # a constant channel keeps first and last
    assert reduce_channel(t, np.ones((301, 2)), "weights", 1e-3).kept.tolist() == [0, 300]


def test_cubic_curves_need_only_their_knots():
    """CUBICSPLINE fits the tangents: a cubic polynomial needs its two end keys, and a curve of cubic
    pieces that meet with a kink (in- and out-tangents differ) needs its knots and no more."""
    t = np.arange(241) / 60.0
    poly = np.stack([0.3 * t**3 - 0.8 * t**2 + 0.1 * t + 0.2, -0.05 * t**3 + 0.4 * t, 0.0 * t + 1.0], 1)
    r = reduce_channel(t, poly, "translation", 1e-6, interpolation="CUBICSPLINE")
    assert r.kept.tolist() == [0, 240]
    assert np.allclose(r.values[0, 2], [0.1, 0.4, 0.0], atol=1e-4)  # the polynomial's own slope at t = 0
    assert reduce_channel(t, poly, "translation", 1e-6).n_keys > 20  # LINEAR needs many
    knots = [0, 70, 150, 240]
    rng = np.random.default_rng(3)
    y = np.zeros((241, 2))
    for k0, k1 in zip(knots[:-1], knots[1:]):  # C0 pieces: each its own cubic through the shared knot value
        s = t[k0 : k1 + 1] - t[k0]
        y[k0 : k1 + 1] = y[k0] + np.outer(s, rng.normal(0, 1, 2)) + np.outer(s**2, rng.normal(0, 1, 2)) + np.outer(s**3, rng.normal(0, 0.5, 2))
    r = reduce_channel(t, y, "translation", 1e-6, interpolation="CUBICSPLINE")
    assert r.kept.tolist() == knots
    assert channel_error("translation", evaluate(r, "translation", t.astype(np.float32)), y).max() <= 1e-6
    # a rotation about a fixed axis at an angle cubic in time: two keys (quaternion components are
    # not cubic in time, but within 0.1 degree over 4 s of gentle motion they are close enough)
    ang = 0.2 * t - 0.05 * t**2 + 0.01 * t**3
    q = qn.quat_from_axis_angle([0.6, 0.0, 0.8], ang)
    assert reduce_channel(t, q, "rotation", np.deg2rad(0.1), interpolation="CUBICSPLINE").n_keys <= 3


def test_fitted_tangents_are_the_least_squares_solution():
    """The closed-form 2x2 solve per segment equals numpy's lstsq on the segment's frames; a
    segment without interior frames takes the finite-difference slopes (as ``reduce=False``)."""
    from retarget.keyframes import _Curve, _segments, _slopes

    rng = np.random.default_rng(7)
    t = np.sort(rng.uniform(0, 3, 60))
    v = rng.normal(0, 1, (60, 3))
    c = _Curve("translation", "CUBICSPLINE", t, v, v, _slopes(t, v))
    a, b = np.array([0, 10, 25, 26]), np.array([10, 25, 26, 59])
    fr, seg, err, (m_out, m_in) = _segments(c, a, b)
    assert np.allclose(m_out[2], c.slopes[25], rtol=1e-6) and np.allclose(m_in[2], c.slopes[26], rtol=1e-6)
    assert np.allclose(c.slopes[1:-1], (v[2:] - v[:-2]) / (t[2:] - t[:-2])[:, None])
    for s in (0, 1, 3):
        i = np.arange(a[s] + 1, b[s])
        dt = t[b[s]] - t[a[s]]
        u = (t[i] - t[a[s]]) / dt
        A = np.stack([dt * (u**3 - 2 * u**2 + u), dt * (u**3 - u**2)], 1)
        R = v[i] - (2 * u**3 - 3 * u**2 + 1)[:, None] * v[a[s]] - (-2 * u**3 + 3 * u**2)[:, None] * v[b[s]]
        X = np.linalg.lstsq(A, R, rcond=None)[0]
        assert np.allclose(m_out[s], X[0], rtol=1e-4, atol=1e-5) and np.allclose(m_in[s], X[1], rtol=1e-4, atol=1e-5)
        assert np.allclose(err[seg == s], np.linalg.norm(A @ np.stack([m_out[s], m_in[s]]) - R, axis=1), atol=1e-6)
    # every key kept: the finite-difference slopes as tangents, and still exact at the keys
    r = reduce_channel(t, v, "translation", 1e-4, interpolation="CUBICSPLINE", reduce=False)
    m = _slopes(r.times.astype(np.float64), r.values[:, 1].astype(np.float64))  # of the float32 keys written
    assert r.n_keys == 60 and np.allclose(r.values[:-1, 2], m[:-1], rtol=1e-5) and np.allclose(r.values[1:, 0], m[1:], rtol=1e-5)


def test_hemisphere_and_input_checks():
    q = qn.quat_from_axis_angle([0, 1, 0], np.linspace(0, 6, 50))  # passes through w < 0
    h = hemisphere_continuous(q * np.where(np.arange(50) % 3 == 0, -1, 1)[:, None])
    assert np.all(np.sum(h[1:] * h[:-1], axis=1) > 0)
    assert np.allclose(np.abs(np.sum(h * q, axis=1)), 1)
    with pytest.raises(InputError, match="strictly increasing"):
        reduce_channel(np.array([0.0, 1.0, 1.0]), np.zeros((3, 3)), "translation", 1e-4)
    with pytest.raises(InputError, match="finite"):
        reduce_channel(np.arange(3.0), np.array([[0.0], [np.nan], [1.0]]), "weights", 1e-3)
    with pytest.raises(InputError, match="kind"):
        reduce_channel(np.arange(3.0), np.zeros((3, 3)), "color", 1e-3)


def test_reduction_on_the_cmu_files(data_real):
    """Reduction on real mocap at the default bounds: every frame of every channel within the bound.

    LINEAR: the CMU curves bend by more than 0.1 degree within a few frames, so the moving joints
    keep many keys; the ratio over the whole file (142 joints, fingers and face bones mostly
    still) is printed and checked to stay below a half. Beside it, the floor no LINEAR curve
    within the bound can go under (:func:`linear_key_floor`, keys anywhere with any values):
    19.0 %, 20.9 % and 16.0 % of the keys, so issue 6's "at most 20 %" cannot hold with LINEAR
    samplers on 02_03 at 0.1 degree. CUBICSPLINE with fitted tangents holds it on every file
    (measured 14.9 %, 15.9 %, 12.5 %).
    """
    from retarget.bvh import read_bvh

    tol = np.deg2rad(0.1)
    for name in ("cmu_iclone_002_01.bvh", "cmu_iclone_002_03.bvh", "cmu_iclone_002_04.bvh"):
        p = data_real / "motion" / name
        if not p.is_file():
            pytest.skip(f"{p} missing")
        m = read_bvh(p)
        t = m.times_s()
        kept = kept_c = total = floor = 0
        for j in range(m.n_joints):
            if m.skeleton.end_sites[j]:
                continue
            q = m.rotations_xyzw[:, j]
            r = reduce_channel(t, q, "rotation", tol)
            c = reduce_channel(t, q, "rotation", tol, interpolation="CUBICSPLINE")
            for red in (r, c):
                assert channel_error("rotation", evaluate(red, "rotation", t.astype(np.float32)), q).max() <= tol * (1 + 1e-9)
            f = linear_key_floor(t, q, tol, "rotation")
            assert f <= r.n_keys
            kept += r.n_keys
            kept_c += c.n_keys
            floor += f
            total += m.n_frames
        print(f"{name}: {kept}/{total} rotation keys kept with LINEAR ({kept / total:.1%}; floor for any LINEAR curve "
              f"{floor / total:.1%}), {kept_c}/{total} with CUBICSPLINE ({kept_c / total:.1%})")
        assert kept / total < 0.5
        assert 0.1 < floor / total < kept / total
        assert kept_c / total <= 0.20  # issue 6, at the default bound
        if name == "cmu_iclone_002_03.bvh":
            assert floor / total > 0.20


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10**6), st.integers(2, 300), st.sampled_from([0.0, 1e-4, 3e-3]))
def test_key_floor_never_exceeds_a_valid_reduction(seed, F, noise):
    """The floor is a lower bound: every reduction within the bound keeps at least that many keys."""
    t, v = _curve("translation", seed, F, noise)
    tol = ReductionBounds().tolerance("translation")
    for c in range(3):  # one component: the reduction's error is then exactly the component's
        r = reduce_channel(t, v[:, c : c + 1], "translation", tol)
        assert 2 <= linear_key_floor(t, v[:, c], tol) <= r.n_keys


def test_key_floor_on_known_curves():
    t = np.arange(301) / 60.0
    knots = [0, 40, 120, 200, 300]
    y = np.interp(np.arange(301), knots, [0.0, 1.0, -0.5, 0.25, 2.0])
    assert linear_key_floor(t, y, 1e-6) == 5  # exact: one run per piece
    assert linear_key_floor(t, 3.0 * t + 1.0, 1e-9) == 2
    # white noise of 10x the tolerance: almost every sample needs its own key
    noise = np.random.default_rng(0).normal(0, 1.0, 301)
    assert linear_key_floor(t, noise, 0.1) > 0.45 * 301
    # a slow rotation (slerp is straight in rotation vectors): two keys
    q = qn.quat_from_axis_angle([0, 0, 1], np.linspace(0, 1.0, 301))
    assert linear_key_floor(t, q, np.deg2rad(0.01), "rotation") == 2
    assert linear_key_floor(t[:1], y[:1], 0.1) == 1
    with pytest.raises(InputError):
        linear_key_floor(t[::-1], y, 0.1)
    with pytest.raises(InputError):
        linear_key_floor(t, y, -1.0)
