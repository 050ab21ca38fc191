"""Lighting model, robust weights, the albedo learnt from several lights, occlusion, the lost test."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tracking.face.candide import load_candide
from tracking.face.tracker.appearance import Appearance, blend_albedo
from tracking.face.tracker.lost import LOST_CONFIDENCE, ResidualHistory, assess
from tracking.face.tracker.photometric import (appearance_basis, fit_light, initial_light, robust_cost, robust_weights,
                                               shading)
from tracking.face.tracker.shaped import shaped_face
from tracking.face.tracker.solver import ViewStats
from tracking.face.tracker.visibility import occluded


@pytest.fixture(scope="module")
def normals():
    return shaped_face(load_candide()).geometry[1].normals


def test_basis_reproduces_the_model_and_its_derivative(normals):
    rng = np.random.default_rng(0)
    alb = rng.uniform(0.3, 0.8, len(normals))
    L = np.array([0.2, 0.05, -0.1, 0.1, 0.4, 0.3, 0.2, 0.03])
    B = appearance_basis(alb, normals, L)
    assert np.allclose(B @ L, alb * shading(normals, L) + L[7])
    # piecewise linear: the columns are the derivative away from the key light's shadow line
    eps = 1e-7
    num = np.stack([((appearance_basis(alb, normals, L + eps * e) @ (L + eps * e)) - B @ L) / eps for e in np.eye(8)], 1)
    lit = normals @ L[4:7]
    far = np.abs(lit) > 1e-3
    assert np.allclose(num[far], B[far], atol=1e-5)
    assert np.allclose(appearance_basis(alb, normals, initial_light()) @ initial_light(), alb)


def test_fit_light_recovers_a_light_from_any_side(normals):
    rng = np.random.default_rng(1)
    alb = rng.uniform(0.3, 0.8, len(normals))
    for key in ([0.5, 0.2, 0.3], [-0.6, 0.1, 0.2], [0.0, 0.6, 0.3]):
        L = np.r_[0.25, 0.02, 0.03, -0.02, key, 0.02]
        W = alb * shading(normals, L) + L[7] + rng.normal(0, 0.002, len(alb))
        c, sigma = fit_light(W, alb, normals)
        assert sigma < 0.004
        assert np.abs(alb * shading(normals, c) + c[7] - (W)).max() < 0.02


def test_blend_albedo_moves_part_of_the_way(normals):
    app = Appearance((np.full(len(normals), 0.5),), (normals,))
    L = initial_light()
    out = blend_albedo(app, [[np.full(len(normals), 0.7)]], [[np.ones(len(normals))]], [L], 0.25)
    assert np.allclose(out.albedo[0], 0.55)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-50, 50), min_size=2, max_size=20), st.sampled_from(["tukey", "huber", "l2"]))
def test_robust_weights_and_costs_are_bounded_and_monotone(z, kind):
    z = np.sort(np.abs(np.array(z)))
    w = robust_weights(z, kind)
    c = robust_cost(z, kind)
    assert np.all((w >= 0) & (w <= 1))
    assert np.all(np.diff(c) >= -1e-12)  # more residual never costs less
    assert np.allclose(robust_cost(np.zeros(1), kind), 0.0)
    if kind == "tukey":
        assert np.all(w[z > 4.685] == 0)


def test_a_near_triangle_hides_what_is_behind_it():
    # two triangles seen from a camera: a far big one and a near small one in front of its middle
    verts = np.array([[0, 0], [100, 0], [0, 100], [40, 40], [60, 40], [40, 60]], dtype=float)
    depth = np.array([1.0, 1.0, 1.0, 0.5, 0.5, 0.5])
    faces = np.array([[0, 2, 1], [3, 5, 4]])  # clockwise in the image = facing the camera
    samples = np.array([[45.0, 45.0], [10.0, 10.0], [70.0, 20.0]])
    hidden = occluded(verts, depth, faces, samples, np.array([1.0, 1.0, 1.0]), cell_px=1.0)
    assert hidden.tolist() == [True, False, False]
    # the near triangle's own points are not hidden by it
    assert not occluded(verts, depth, faces, samples[:1], np.array([0.5]), cell_px=1.0)[0]


def test_lost_test_tells_a_fitted_face_from_a_covered_one():
    hist = ResidualHistory()
    for _ in range(5):
        hist.add("c", 0.01)
    good = assess({"c": ViewStats(0.012, 0.95, 0.9, 0.98)}, hist)
    covered = assess({"c": ViewStats(0.08, 0.35, 0.9, 0.4)}, hist)
    gone = assess({"c": ViewStats(0.01, 0.95, 0.05, 0.98)}, hist)
    assert not good.lost and good.confidence > 0.9
    assert covered.lost and covered.confidence < LOST_CONFIDENCE and "as expected" in covered.reason
    assert gone.lost and "in view" in gone.reason
