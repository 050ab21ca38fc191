"""The verifier: a second stage of the eigenface score (tracking.face.detection.verifier)."""

from __future__ import annotations

import numpy as np
import pytest

from capture.errors import InputError, ShapeError
from tracking.face.detection.crops import face_mask
from tracking.face.detection.eigenfaces import EigenfaceModel
from tracking.face.detection.modelfile import load_model, save_model
from tracking.face.detection.train import fit_weights
from tracking.face.detection.training_data import lfw_training_faces, negative_images
from tracking.face.detection.verifier import Verifier
from tracking.face.detection.verifier_training import _train_mlp, fit_verifier, standardised
from tracking.face.detection.windows import score_map


@pytest.fixture(scope="module")
def verified():
    """A small weighted model with a verifier fitted on two negative images (fast)."""
    faces = lfw_training_faces()
    m = EigenfaceModel.fit(faces, n_components=5, n_laplacian_components=4, mask=face_mask()).replace(cross_components=3)
    m, _ = fit_weights(m, faces, negative_images()[:2], rounds=1, samples_per_level=100)
    mv, notes = fit_verifier(m, faces, negative_images()[:2], hidden=(8,), epochs=3, top_per_level=20, random_per_level=20)
    return m, mv, notes


def test_rescore_keeps_first_stage_scores_below_the_gate():
    rng = np.random.default_rng(0)
    W1, b1 = rng.normal(size=(3, 4)), rng.normal(size=4)
    W2, b2 = rng.normal(size=(4, 1)), rng.normal(size=1)
    v = Verifier(0.5, ((W1, b1), (W2, b2)))

    class Std:  # identity standardisation
        lo, hi, centre, scale = np.full(3, -np.inf), np.full(3, np.inf), np.zeros(3), np.ones(3)

    feats = [rng.normal(size=(6, 5)) for _ in range(3)]
    s1 = rng.normal(size=(6, 5))
    s1[0, 0], s1[0, 1] = np.nan, -np.inf
    out = v.rescore(s1, feats, Std)
    below = ~(s1 >= 0.5)
    assert np.array_equal(out[below], s1[below], equal_nan=True)
    Z = np.stack([f[~below] for f in feats], axis=1)
    h = np.maximum(Z @ W1 + b1, 0) @ W2 + b2
    assert np.allclose(out[~below], 0.5 + np.log1p(np.exp(h[:, 0])))
    assert np.all(out[~below] > np.nanmax(np.where(below & np.isfinite(s1), s1, -np.inf)))  # passed ranks above rejected


def test_rescore_in_blocks_equals_the_network_on_standardised_features():
    """rescore folds the standardisation into the first layer and works in float32 blocks: the same
    scores as the network on standardised, clipped features, whatever the block size."""
    rng = np.random.default_rng(2)
    W1, b1 = rng.normal(size=(4, 6)), rng.normal(size=6)
    W2, b2 = rng.normal(size=(6, 3)), rng.normal(size=3)
    W3, b3 = rng.normal(size=(3, 1)), rng.normal(size=1)
    v = Verifier(-0.2, ((W1, b1), (W2, b2), (W3, b3)))

    class Std:
        lo, hi = np.array([-1.0, -2.0, -np.inf, 0.0]), np.array([1.0, 3.0, 0.5, np.inf])
        centre, scale = np.array([0.1, -0.3, 0.0, 2.0]), np.array([0.5, 2.0, 1.5, 3.0])

    feats = [rng.normal(0, 2, size=(9, 7)) for _ in range(4)]
    s1 = rng.normal(size=(9, 7))
    passed = s1 >= -0.2
    want = -0.2 + np.logaddexp(0.0, v.logit(standardised([f[passed] for f in feats], Std)))
    for chunk in (1, 5, 1000):
        out = v.rescore(s1, feats, Std, chunk=chunk)
        assert np.array_equal(out[~passed], s1[~passed])
        assert np.allclose(out[passed], want, rtol=1e-5, atol=1e-5), chunk
    # features computed on demand for the gated windows only (what the model's score does)
    asked = []

    def at(sel):
        asked.append(sel)
        return [f.reshape(-1)[sel] for f in feats]

    assert np.array_equal(v.rescore(s1, at, Std, chunk=5), v.rescore(s1, feats, Std))
    assert np.array_equal(np.concatenate(asked), np.flatnonzero(passed))
    with pytest.raises(ShapeError):
        v.rescore(s1, lambda sel: [f.reshape(-1)[sel] for f in feats[:3]], Std)
    with pytest.raises(InputError):
        v.rescore(s1, feats, Std, chunk=0)
    # and the float64 network by hand
    Z = (np.clip(np.stack([f[passed] for f in feats], axis=1), Std.lo, Std.hi) - Std.centre) / Std.scale
    h = np.maximum(np.maximum(Z @ W1 + b1, 0) @ W2 + b2, 0) @ W3 + b3
    assert np.allclose(out[passed], -0.2 + np.logaddexp(0.0, h[:, 0]), rtol=1e-5, atol=1e-5)


def test_verifier_rejects_bad_layers():
    with pytest.raises(ShapeError):
        Verifier(0.0, ((np.zeros((3, 4)), np.zeros(4)), (np.zeros((5, 1)), np.zeros(1))))  # 4 -> 5 does not chain
    with pytest.raises(ShapeError):
        Verifier(0.0, ((np.zeros((3, 2)), np.zeros(2)),))  # two outputs
    with pytest.raises(InputError):
        Verifier(float("nan"), ((np.zeros((3, 1)), np.zeros(1)),))


def test_the_network_learns_what_a_linear_score_cannot():
    """Faces in two opposite quadrants (XOR): no linear boundary separates them; the network does."""
    rng = np.random.default_rng(1)
    P = np.concatenate([rng.normal([2, 2], 0.5, (400, 2)), rng.normal([-2, -2], 0.5, (400, 2))])
    N = np.concatenate([rng.normal([2, -2], 0.5, (400, 2)), rng.normal([-2, 2], 0.5, (400, 2))])
    layers = _train_mlp(P.astype(np.float32), N.astype(np.float32), np.ones(len(N)), (16,), 60, 1e-5, 0)
    v = Verifier(0.0, layers)
    acc = (np.mean(v.logit(P) > 0) + np.mean(v.logit(N) < 0)) / 2
    assert acc > 0.97, acc


def test_score_map_agrees_with_score_with_a_verifier(verified):
    _, mv, _ = verified
    rng = np.random.default_rng(3)
    img = 0.4 + 0.2 * rng.random((48, 61))
    img[9:34, 17:42] = lfw_training_faces()[3]
    win = np.lib.stride_tricks.sliding_window_view(img, (25, 25)).reshape(-1, 25, 25)
    direct = mv.score(win).reshape(24, 37)
    assert np.sum(direct >= mv.verifier.gate) > 0  # some windows go through the network
    for kw in ({}, {"backend": "torch"}):
        sm = score_map(mv, img, **kw)
        fin = np.isfinite(direct)
        assert np.array_equal(np.isfinite(sm), fin)
        # windows at the gate may land on either side of it in single precision: compare the others
        near = np.abs(mv._combine(list(mv.features(win).T)).reshape(24, 37) - mv.verifier.gate) < 1e-2
        assert np.max(np.abs(sm - direct)[fin & ~near]) < 1e-3


def test_fit_verifier_gate_and_notes(verified):
    m, mv, notes = verified
    faces = lfw_training_faces()
    s1 = m.score(faces)
    assert mv.verifier.gate == pytest.approx(notes["gate"], abs=1e-4)
    assert 0.97 <= np.mean(s1 >= mv.verifier.gate) <= 1.0  # jittered copies set it at 0.995
    assert notes["n_negative_windows"] > 0 and notes["n_positive"] > len(faces)
    # below the gate nothing changes; above it the network decides
    sv = mv.score(faces)
    assert np.array_equal(sv[s1 < mv.verifier.gate], s1[s1 < mv.verifier.gate])
    assert np.all(sv[s1 >= mv.verifier.gate] >= mv.verifier.gate)
    with pytest.raises(InputError, match="weights"):
        fit_verifier(m.replace(weights=None), faces, negative_images()[:1])
    with pytest.raises(InputError, match="verifier"):
        m.replace(weights=None, verifier=mv.verifier)
    with pytest.raises(ShapeError, match="verifier"):
        m.replace(verifier=Verifier(0.0, ((np.zeros((3, 1)), np.zeros(1)),)))


def test_save_load_round_trip_with_a_verifier(verified, tmp_path):
    _, mv, _ = verified
    m2 = load_model(save_model(mv.with_threshold(1.0), tmp_path / "v.npz"))
    faces = lfw_training_faces()
    assert m2.verifier is not None and m2.verifier.gate == mv.verifier.gate
    assert np.array_equal(m2.score(faces), mv.score(faces))


def test_standardised_clips_then_scales():
    class W:
        lo, hi, centre, scale = np.array([0.0, -1.0]), np.array([1.0, 1.0]), np.array([0.5, 0.0]), np.array([2.0, 1.0])

    Z = standardised([np.array([-3.0, 0.5, 9.0]), np.array([2.0, 0.0, -0.5])], W)
    assert np.allclose(Z, [[-0.25, 1.0], [0.0, 0.0], [0.25, -0.5]])


def test_score_from_window_statistics_equals_the_score_of_the_feature_list(verified):
    """The model's score builds the features in float32 blocks, a chunk of windows at a time,
    and runs the network on the block's gated columns (gathered when few, every column when
    many): the same numbers as combining the whole float64 feature list, to float32 rounding."""
    _, mv, _ = verified
    rng = np.random.default_rng(5)
    faces = np.clip(lfw_training_faces()[:40] + rng.normal(0, 0.05, (40, 25, 25)), 0, 1)
    noise = rng.random((60, 25, 25))
    win = np.concatenate([faces, noise])[rng.permutation(100)]
    stats = mv._stats(mv.normalise(win))
    feats = mv._features(*stats)
    block = mv._feature_block(*stats, out=np.empty((mv.n_features, 100), np.float32))
    assert np.allclose(block, np.stack(feats), rtol=1e-6, atol=1e-6)
    want = mv.verifier.rescore(mv._combine(feats), feats, mv.weights)
    gated = want >= mv.verifier.gate
    assert 0 < np.sum(gated) < 100
    for chunk in (3, 8, 100, 1000):  # blocks of mostly gated and of mostly ungated windows
        got = mv._score_stats(*stats, chunk=chunk)
        assert np.allclose(got, want, rtol=0, atol=1e-4), chunk
        assert np.array_equal(got >= mv.verifier.gate, gated)
