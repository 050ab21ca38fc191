"""The MB-LBP cascade: our evaluation is OpenCV's, the XML reads back, boosting learns."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from capture.errors import FileFormatError, InputError, ShapeError
from tracking.face.detection.boost import fit_cascade, fit_stage
from tracking.face.detection.cascade import LBPCascade, Stage, all_features, grid, hit_positions, lbp_codes, opencv_levels

WIN = (25, 25)


def pass_all_stage() -> Stage:
    """A stage passing every window (both leaves over its threshold): OpenCV then skips no column."""
    return Stage(np.array([0]), np.ones((1, 256), bool), np.array([[1.0, 1.0]]), 0.5)


def _random_cascade(rng, n_rects=300, stages=((5, -0.5), (8, -1.0), (4, -0.8))):
    rects = all_features(WIN)[rng.choice(len(all_features(WIN)), n_rects, replace=False)]
    st_ = [pass_all_stage()]
    for n, thr in stages:
        st_.append(Stage(rng.integers(0, n_rects, n), rng.random((n, 256)) < 0.5, rng.normal(size=(n, 2)), thr))
    return LBPCascade(WIN, rects, tuple(st_))


def _smooth_image(rng, shape=(300, 400)):
    img = cv2.GaussianBlur((rng.random(shape) * 255).astype(np.uint8), (0, 0), 2)
    return cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX)


def test_all_features_count_and_bounds():
    r = all_features(WIN)
    # (sum over block sides b of the 26 - 3 b positions)^2
    assert len(r) == sum(26 - 3 * b for b in range(1, 9)) ** 2
    assert np.all(r[:, 0] + 3 * r[:, 2] <= 25) and np.all(r[:, 1] + 3 * r[:, 3] <= 25)
    assert len(np.unique(r, axis=0)) == len(r)


def test_lbp_code_by_hand():
    # a 3 x 3 grid of 2 x 3 blocks (bw 2, bh 3) at (1, 2), block values chosen around the centre's 5
    vals = np.array([[9, 1, 5], [4, 5, 6], [5, 7, 2]])
    win = np.zeros((1, 25, 25), np.uint8)
    for i in range(3):
        for j in range(3):
            win[0, 2 + 3 * i : 2 + 3 * (i + 1), 1 + 2 * j : 1 + 2 * (j + 1)] = vals[i, j]
    # bits clockwise from the top-left: 128 (0,0) 64 (0,1) 32 (0,2) 16 (1,2) 8 (2,2) 4 (2,1) 2 (2,0) 1 (1,0)
    expect = 128 * (9 >= 5) + 64 * (1 >= 5) + 32 * (5 >= 5) + 16 * (6 >= 5) + 8 * (2 >= 5) + 4 * (7 >= 5) \
        + 2 * (5 >= 5) + 1 * (4 >= 5)
    assert lbp_codes(win, np.array([[1, 2, 2, 3]]))[0, 0] == expect


def test_evaluation_matches_opencv_on_every_level():
    rng = np.random.default_rng(1)
    casc = _random_cascade(rng)
    img = _smooth_image(rng)
    clf = casc.opencv()
    hits = np.asarray(clf.detectMultiScale(img, scaleFactor=1.15, minNeighbors=0, minSize=WIN)).reshape(-1, 4)
    levels = opencv_levels(img, WIN, 1.15, 64)
    got = set(zip(*(v.tolist() for v in hit_positions(hits, WIN, 1.15))))
    mine = set()
    for j, (f, lev) in enumerate(levels):
        r, c = grid(lev.shape, WIN, f)
        wins = np.lib.stride_tricks.sliding_window_view(lev, WIN)[r, c]
        p = casc.passes(lbp_codes(np.ascontiguousarray(wins), casc.rects))
        mine |= {(j, int(a), int(b)) for a, b in zip(r[p], c[p])}
    assert len(mine) > 500  # the random cascade passes a fair share: the comparison means something
    assert got == mine


def test_xml_round_trip_and_bad_files():
    rng = np.random.default_rng(2)
    casc = _random_cascade(rng)
    casc = LBPCascade(casc.window, casc.rects, casc.stages, {"note": "x -- y"})
    back = LBPCascade.from_xml(casc.to_xml())
    assert back.window == casc.window and np.array_equal(back.rects, casc.rects)
    for a, b in zip(back.stages, casc.stages):
        assert np.array_equal(a.features, b.features) and np.array_equal(a.subsets, b.subsets)
        assert np.array_equal(a.leaves, b.leaves) and a.threshold == b.threshold
    xml = casc.to_xml()
    with pytest.raises(FileFormatError, match="cascade.xml"):
        LBPCascade.from_xml(xml[: len(xml) // 2], source="cascade.xml")
    with pytest.raises(FileFormatError):
        LBPCascade.from_xml(xml.replace("<featureType>LBP", "<featureType>HAAR"))


def test_bad_cascades_and_windows():
    with pytest.raises(InputError):
        LBPCascade(WIN, np.array([[20, 0, 3, 3]]), (pass_all_stage(),))  # blocks past the window
    with pytest.raises(ShapeError):
        Stage(np.array([0, 1]), np.ones((1, 256), bool), np.ones((2, 2)), 0.0)
    with pytest.raises(InputError):
        Stage(np.array([0]), np.ones((1, 256), bool), np.array([[np.nan, 1.0]]), 0.0)
    with pytest.raises(ShapeError):
        lbp_codes(np.zeros((2, 25, 25)), all_features(WIN)[:3])  # float, not uint8


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_codes_invariant_under_monotone_grey_changes(seed):
    # MB-LBP compares block sums: adding a constant to every pixel changes no code
    rng = np.random.default_rng(seed)
    win = rng.integers(0, 200, (3, 25, 25)).astype(np.uint8)
    rects = all_features(WIN)[rng.choice(10000, 50, replace=False)]
    assert np.array_equal(lbp_codes(win, rects), lbp_codes(win + np.uint8(rng.integers(0, 55)), rects))


def _blobs(rng, n, face):
    """25 x 25 windows: noise, plus (face=True) two dark 'eyes' over a brighter band."""
    w = rng.normal(128, 20, (n, 25, 25))
    if face:
        w[:, 7:11, 5:10] -= 60
        w[:, 7:11, 15:20] -= 60
        w[:, 12:16, 6:19] += 30
    return np.clip(w, 0, 255).astype(np.uint8)


def test_fit_stage_learns_a_separable_pattern():
    rng = np.random.default_rng(3)
    rects = all_features(WIN)[::7]
    cp, cn = lbp_codes(_blobs(rng, 400, True), rects), lbp_codes(_blobs(rng, 400, False), rects)
    stage, notes = fit_stage(cp, cn, hit_rate=0.99, max_false_alarm=0.05, max_weak=30)
    assert notes["hit_rate"] >= 0.99 and notes["false_alarm"] <= 0.05
    casc = LBPCascade(WIN, rects, (stage,))
    # held-out windows: the stage generalises (not just memorised)
    tp = casc.passes(lbp_codes(_blobs(rng, 400, True), rects)).mean()
    fp = casc.passes(lbp_codes(_blobs(rng, 400, False), rects)).mean()
    assert tp >= 0.97 and fp <= 0.1
    with pytest.raises(InputError):
        fit_stage(cp, cn[:0])


def test_fit_cascade_bootstraps_and_opencv_agrees():
    rng = np.random.default_rng(4)
    rects = all_features(WIN)[::11]
    pool = _blobs(rng, 4000, False)
    mined = []

    def mine(cascade, n):  # the cascade passed holds only the features its stages use
        keep = np.ones(len(pool), bool) if cascade is None else cascade.passes(lbp_codes(pool, cascade.rects))
        mined.append(int(keep.sum()))
        return pool[keep][:n]

    pos = _blobs(rng, 500, True)
    casc, notes = fit_cascade(pos, mine, n_stages=3, n_negatives=1500, max_false_alarm=0.3, max_weak=20,
                              rects=rects, min_negatives=20)
    assert mined[0] == len(pool) and all(b < a for a, b in zip(mined, mined[1:]))  # each stage rejects more
    codes = lbp_codes(pos, casc.rects)
    assert casc.passes(codes).mean() >= 0.97
    # OpenCV, reading the XML, passes exactly the windows our evaluation passes
    clf = casc.opencv()
    for k in range(40):
        img = np.pad(pos[k] if k % 2 else pool[k], ((0, 1), (0, 1)), mode="edge")  # OpenCV needs win + 1
        hit = len(clf.detectMultiScale(img, scaleFactor=1.5, minNeighbors=0, minSize=WIN, maxSize=WIN)) > 0
        assert hit == bool(casc.passes(lbp_codes((pos[k] if k % 2 else pool[k])[None], casc.rects))[0])
