"""Eigenface model: fitting, normalisation invariances, scores, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from capture.errors import InputError, ShapeError
from tracking.face.detection.crops import face_mask
from tracking.face.detection.eigenfaces import EigenfaceModel
from tracking.face.detection.modelfile import load_model, save_model
from tracking.face.detection.pixels import as_crops, as_grey, ellipse_mask, laplacian, normalise
from tracking.face.detection.train import fit_weights
from tracking.face.detection.training_data import lfw_training_faces, negative_images

H = W = 25


def planted_crops(n=300, k=4, seed=0, noise=0.02):
    """Crops = brightness plane + contrast * (mean + sum a_i u_i + noise), u_i orthonormal and
    orthogonal to the plane. Returns crops and the planted basis (k, D)."""
    rng = np.random.default_rng(seed)
    D = H * W
    yy, xx = np.mgrid[0:H, 0:W].astype(float)
    P = np.stack([np.ones(D), (xx - 12).ravel(), (yy - 12).ravel()], 1)
    A = rng.normal(size=(D, k + 1))
    A -= P @ np.linalg.lstsq(P, A, rcond=None)[0]
    Q, _ = np.linalg.qr(A)
    mean, U = Q[:, 0] * 60.0, Q[:, 1:].T  # mean of norm 60, basis (k, D)
    sig = np.array([6.0, 4.0, 3.0, 2.0])[:k]
    coef = rng.normal(size=(n, k)) * sig
    X = mean + coef @ U + noise * rng.normal(size=(n, D))
    contrast = rng.uniform(0.06, 0.2, (n, 1))
    plane = rng.uniform(0.3, 0.6, (n, 1)) + rng.uniform(-0.01, 0.01, (n, 2)) @ P[:, 1:].T
    return (plane + contrast * X).reshape(n, H, W), U


def subspace_sines(A, B):
    """Sines of the principal angles between the row spaces of A and B (orthonormal rows)."""
    s = np.linalg.svd(A @ B.T, compute_uv=False)
    return np.sqrt(np.clip(1 - s**2, 0, None))


def test_fit_recovers_planted_subspace():
    crops, U = planted_crops()
    m = EigenfaceModel.fit(crops, n_components=4)
    assert m.n_components == 4
    assert np.max(subspace_sines(m.intensity.basis, U)) < 0.03
    ev = m.intensity.eigenvalues
    assert np.all(np.diff(ev) < 0)
    # the basis is orthonormal and orthogonal to the plane the normalisation removes
    assert np.allclose(m.intensity.basis @ m.intensity.basis.T, np.eye(4), atol=1e-10)
    assert np.allclose(m.intensity.basis @ m._Q, 0, atol=1e-10)


def test_explained_variance_picks_the_planted_rank():
    crops, _ = planted_crops(noise=0.005)
    m = EigenfaceModel.fit(crops, explained_variance=0.95)
    assert m.n_components == 4
    assert m.info["intensity"]["explained_variance"] >= 0.95


def test_mean_training_log_likelihood_is_exact():
    """Over the training crops, mean DIFS = K (N-1)/N and mean DFFS^2 / rho = (d_eff - K)(N-1)/N."""
    faces = lfw_training_faces()
    for mask in (None, face_mask()):
        m = EigenfaceModel.fit(faces, n_components=6, mask=mask)
        N = len(faces)
        d_eff = m.n_mask - 3 - 1
        expected = -(N - 1) / N * d_eff / m.n_mask
        assert np.mean(m.log_likelihood(faces)) == pytest.approx(expected, rel=1e-9)


@settings(max_examples=25, deadline=None)
@given(
    gain=st.floats(0.5, 3.0),
    offset=st.floats(-0.3, 0.3),
    gx=st.floats(-0.01, 0.01),
    gy=st.floats(-0.01, 0.01),
    masked=st.booleans(),
)
def test_score_is_invariant_to_brightness_contrast_and_gradient(gain, offset, gx, gy, masked):
    faces = lfw_training_faces()
    m = EigenfaceModel.fit(faces[:60], n_components=5, n_laplacian_components=4, mask=face_mask() if masked else None)
    yy, xx = np.mgrid[0:H, 0:W]
    p = faces[60:65]
    q = gain * p + offset + gx * xx + gy * yy
    assert np.allclose(m.score(q), m.score(p), rtol=1e-9, atol=1e-9)
    assert np.allclose(m.features(q), m.features(p), rtol=1e-7, atol=1e-7)


def test_normalise_rows_have_unit_rms_inside_the_mask():
    faces = lfw_training_faces()[:10]
    mask = ellipse_mask((25, 25), (10.4, 12.0), (9.5, 12.0))
    x, rms = normalise(faces, "plane", 0.0, mask)
    assert np.allclose(np.sum(x**2, axis=1), mask.sum())
    assert np.all(x[:, ~mask.ravel()] == 0)
    assert np.all(rms > 0)


def test_laplacian_matches_a_direct_stencil():
    rng = np.random.default_rng(1)
    p = rng.normal(size=(2, 7, 9))
    L = laplacian(p)
    i, j = 3, 4
    assert L[1, i - 1, j - 1] == pytest.approx(p[1, i - 1, j] + p[1, i + 1, j] + p[1, i, j - 1] + p[1, i, j + 1] - 4 * p[1, i, j])
    # a plane has no Laplacian
    yy, xx = np.mgrid[0:7, 0:9]
    assert np.allclose(laplacian((0.3 * xx - 0.2 * yy + 1.0)[None]), 0)


def test_project_and_reconstruct_round_trip_in_face_space():
    faces = lfw_training_faces()
    m = EigenfaceModel.fit(faces, n_components=8)
    y = m.project(faces[:5])
    x = m.reconstruct(y).reshape(5, -1)
    assert np.allclose(m.intensity.coordinates(x), y, atol=1e-10)


def test_flat_and_nan_patches_have_defined_scores():
    faces = lfw_training_faces()
    m = EigenfaceModel.fit(faces, n_components=5, n_laplacian_components=4)
    flat = np.full((25, 25), 0.5)
    nanp = faces[0].copy()
    nanp[3, 4] = np.nan
    s = m.score(np.stack([faces[1], flat, nanp]))
    assert np.isfinite(s[0])
    assert s[1] == -np.inf
    assert np.isnan(s[2])
    assert np.isnan(m.features(nanp[None])).all()


def test_cross_terms_are_the_products_of_whitened_coordinates():
    faces = lfw_training_faces()
    m = EigenfaceModel.fit(faces, n_components=5, n_laplacian_components=4, mask=face_mask())
    mc = m.replace(cross_components=4)
    F, Fc = m.features(faces[:7]), mc.features(faces[:7])
    assert F.shape == (7, m.n_features) and Fc.shape == (7, mc.n_features)
    assert mc.n_features == m.n_features + 6 + 6  # C(4, 2) products in each space
    K = 5
    z = Fc[:, :K]
    cross = Fc[:, 2 * K + 2 : 2 * K + 2 + 6]
    assert np.allclose(cross, np.stack([z[:, i] * z[:, j] for i in range(4) for j in range(i + 1, 4)], axis=1))
    assert np.allclose(Fc[:, : 2 * K + 2], F[:, : 2 * K + 2])  # the diagonal features are unchanged
    with pytest.raises(InputError, match="cross_components"):
        m.replace(cross_components=6)


def test_as_grey_handles_channels_and_dtypes():
    bgr = np.zeros((4, 5, 3), np.uint8)
    bgr[..., 2] = 255  # red
    g = as_grey(bgr)
    assert g.shape == (4, 5) and g.dtype == np.float32
    assert g[0, 0] == pytest.approx(0.299, abs=2e-3)
    bgra = np.concatenate([bgr, np.full((4, 5, 1), 7, np.uint8)], axis=2)
    assert np.allclose(as_grey(bgra), g)
    assert np.allclose(as_grey(np.full((3, 3), 65535, np.uint16)), 1.0)
    assert as_grey(np.ones((3, 3, 1), np.float64)).shape == (3, 3)
    with pytest.raises(ShapeError, match="empty"):
        as_grey(np.zeros((0, 5), np.uint8))
    with pytest.raises(ShapeError):
        as_grey(np.zeros((4, 5, 2), np.uint8))
    with pytest.raises(InputError):
        as_grey(np.zeros((4, 5), np.complex64))


def test_as_crops_resizes_mixed_sizes_and_rejects_mismatch():
    crops = [np.ones((50, 50)), np.zeros((25, 25, 3), np.uint8)]
    out = as_crops(crops, (25, 25))
    assert out.shape == (2, 25, 25)
    with pytest.raises(ShapeError, match="different sizes"):
        as_crops(crops)


def test_fit_rejects_bad_requests():
    faces = lfw_training_faces()
    with pytest.raises(InputError):
        EigenfaceModel.fit(faces, n_components=500)
    with pytest.raises(InputError):
        EigenfaceModel.fit(faces, n_components=3, explained_variance=0.9)
    with pytest.raises(InputError):
        EigenfaceModel.fit(np.full((10, 25, 25), 0.5))  # all flat
    with pytest.raises(ShapeError):
        EigenfaceModel.fit(faces).score(np.zeros((2, 20, 20)))


def test_log_model_scores_the_log_of_grey_values(tmp_path):
    """A model with a log_offset is the same model fitted on log(grey + offset) crops: a gain on the
    grey values (a dimmer light) is an offset in the log domain, which normalisation removes."""
    faces = lfw_training_faces().astype(np.float64)  # float32 as shipped: take the log in float64 on both sides
    c = 0.03
    m = EigenfaceModel.fit(faces[:60], n_components=5, n_laplacian_components=4, mask=face_mask(), log_offset=c,
                           min_std=0.02)
    ref = EigenfaceModel.fit(np.log(faces[:60] + c), n_components=5, n_laplacian_components=4, mask=face_mask(),
                             min_std=0.02)
    assert m.log_offset == c and ref.log_offset is None
    assert np.allclose(m.intensity.basis, ref.intensity.basis)
    p = faces[60:65]
    # (as_crops keeps crops in float32, so the reference's log values are rounded there)
    assert np.allclose(m.score(p), ref.score(np.log(p + c)), rtol=1e-6, atol=1e-6)
    assert np.allclose(m.features(p), ref.features(np.log(p + c)), rtol=1e-5, atol=1e-5)
    # a gain on (grey + offset) is an offset of the log, which normalisation removes
    assert np.allclose(m.score(0.5 * (p + c) - c), m.score(p), atol=1e-7)
    # uint8 patches are read as /255 before the log; negative grey values clip to black, NaN stays NaN
    u = (p[:2] * 255).round().astype(np.uint8)
    assert np.allclose(m.score(u), m.score(u / 255.0))
    q = p[:2].copy()
    q[0, 0, 0] = -5.0
    assert np.isfinite(m.score(q)).all()
    q[1, 3, 3] = np.nan
    assert np.isnan(m.score(q)[1])
    # the file keeps it; a grey-value model's file reads back as one
    m2 = load_model(save_model(m, tmp_path / "log.npz"))
    assert m2.log_offset == c and np.array_equal(m2.score(p), m.score(p))
    assert load_model(save_model(ref, tmp_path / "lin.npz")).log_offset is None
    for bad in (0.0, -0.1, float("nan"), float("inf")):
        with pytest.raises(InputError, match="log_offset"):
            m.replace(log_offset=bad)


def test_prefilter_must_share_the_log_offset():
    faces = lfw_training_faces()
    m = EigenfaceModel.fit(faces[:60], n_components=5, mask=face_mask(), log_offset=0.03)
    m, _ = fit_weights(m, faces[:60], negative_images()[:2], rounds=1, samples_per_level=50)
    small = faces[:60, :24, :24].reshape(60, 12, 2, 12, 2).mean(axis=(2, 4))
    pf = EigenfaceModel.fit(small, n_components=4, mask=face_mask((12, 12)))
    pf, _ = fit_weights(pf, small, negative_images()[:2], rounds=1, samples_per_level=50)
    with pytest.raises(InputError, match="log_offset"):
        m.with_threshold(0.5).replace(prefilter=pf.with_threshold(-1.0))
    m.with_threshold(0.5).replace(prefilter=pf.replace(log_offset=0.03).with_threshold(-1.0))
