"""Face detection: all-window scores, the pyramid, NMS, matching, files, bad input, real photos."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from capture.errors import FileFormatError, InputError, ShapeError
from tracking.face.detection.crops import face_mask
from tracking.face.detection.detect import Detection, box_iou, candidates, detect, halve, match_detections, non_max_suppression
from tracking.face.detection.detect_files import detect_files
from tracking.face.detection.eigenfaces import EigenfaceModel
from tracking.face.detection.modelfile import load_default
from tracking.face.detection.pyramid import pyramid_scales
from tracking.face.detection.train import fit_prefilter, fit_weights
from tracking.face.detection.training_data import lfw_evaluation_split, lfw_training_faces, negative_images
from tracking.face.detection.windows import score_map, window_stats, window_stats_at

#: The astronaut's face in skimage.data.astronaut() (512 x 512), (x, y, w, h) pixels: the
#: lfw_subset-style box (tracking.face.detection.crops.box_from_landmarks) of the eye centres (203, 102) and
#: (247, 103) and the mouth centre (225, 143), read off the photo by hand. (OpenCV's Haar cascade
#: finds (177, 66, 95, 95) there: IoU 0.69 with this box.)
ASTRONAUT_FACE = (175.6, 62.2, 114.7, 114.7)


@pytest.fixture(scope="module")
def small_model():
    """A small weighted model (fast to fit) for consistency tests."""
    faces = lfw_training_faces()
    m = EigenfaceModel.fit(faces, n_components=5, n_laplacian_components=4, mask=face_mask()).replace(cross_components=3)
    m, _ = fit_weights(m, faces, negative_images()[:2], rounds=1, samples_per_level=100)
    return m


def test_score_map_agrees_with_per_window_scores(small_model):
    rng = np.random.default_rng(0)
    img = (0.4 + 0.2 * rng.random((48, 61))).astype(np.float32)
    img[9:34, 17:42] = lfw_training_faces()[3]
    win = np.lib.stride_tricks.sliding_window_view(img, (25, 25))
    direct = small_model.score(win.reshape(-1, 25, 25)).reshape(win.shape[:2])
    fin = np.isfinite(direct)
    for kw in ({}, {"backend": "torch"}):
        sm = score_map(small_model, img, **kw)
        assert sm.shape == direct.shape
        assert np.array_equal(np.isfinite(sm), fin)
        assert np.max(np.abs(sm - direct)[fin]) < 1e-3
    coarse = score_map(small_model, img, stride=2)
    assert np.max(np.abs(coarse - direct[::2, ::2])[np.isfinite(coarse)]) < 1e-3
    # the plain ML score (no weights) too
    ml = EigenfaceModel.fit(lfw_training_faces(), n_components=5)
    assert np.allclose(score_map(ml, img), ml.score(win.reshape(-1, 25, 25)).reshape(win.shape[:2]), atol=1e-5)


def test_score_map_agrees_with_per_window_scores_of_a_log_model():
    """The log is per pixel: taken of the whole image (score_map) or of each window (score), the same."""
    faces = lfw_training_faces()
    m = EigenfaceModel.fit(faces, n_components=5, n_laplacian_components=4, mask=face_mask(), log_offset=0.03,
                           min_std=0.02).replace(cross_components=3)
    m, _ = fit_weights(m, faces, negative_images()[:2], rounds=1, samples_per_level=100)
    rng = np.random.default_rng(2)
    img = 0.05 + 0.6 * rng.random((48, 90))
    img[9:34, 17:42] = 0.3 * lfw_training_faces()[3]  # a dim face
    img[:, 60:] = 0.004  # near-black and flat: too flat to score in log units as well
    win = np.lib.stride_tricks.sliding_window_view(img, (25, 25)).reshape(-1, 25, 25)
    direct = m.score(win).reshape(24, 66)
    fin = np.isfinite(direct)
    assert 0 < fin.sum() < fin.size
    # torch's single-precision sums lose a little on the windows that are nearly all flat black
    # (its stride-2 candidates are re-scored exactly by detect)
    for kw, tol in (({}, 1e-4), ({"backend": "torch"}, 1e-2)):
        sm = score_map(m, img, **kw)
        assert np.array_equal(np.isfinite(sm), fin)
        assert np.max(np.abs(sm[fin] - direct[fin])) < tol


def test_window_stats_at_chosen_windows_are_those_of_the_whole_image(small_model):
    """Gathered windows (the refinement's path) and the FFT correlations of every window give the
    same statistics, and so the same scores, to single-precision rounding; flat windows are
    flagged in both."""
    rng = np.random.default_rng(3)
    img = (0.4 + 0.2 * rng.random((60, 75))).astype(np.float32)
    img[9:34, 17:42] = lfw_training_faces()[3]
    img[30:, 50:] = 0.5  # flat: not ok
    full = window_stats(small_model, img)
    r = rng.integers(0, 36, 300)
    c = rng.integers(0, 51, 300)
    at = window_stats_at(small_model, img, r, c)
    for name, f, a in zip(("y", "r", "yl", "rl", "e"), full[:5], at[:5]):
        f = f[..., r, c]
        ok = full[5][r, c]
        assert a.shape == f.shape, name
        assert np.allclose(a[..., ok], f[..., ok], rtol=1e-4, atol=1e-4), name
    assert np.array_equal(at[5], full[5][r, c])
    assert 0 < at[5].sum() < 300
    for rr, cc in (([36], [0]), ([-1], [0]), ([0], [51])):  # off the image (a negative index would wrap)
        with pytest.raises(InputError, match="must lie in"):
            window_stats_at(small_model, img, rr, cc)


def _no_hits(window):
    """A first stage that passes no window (its one stump's value is under its threshold)."""
    from tracking.face.detection.cascade import LBPCascade, Stage, all_features

    stage = Stage(np.array([0]), np.ones((1, 256), bool), np.array([[0.0, 0.0]]), 0.5)
    return LBPCascade(tuple(window), all_features(tuple(window))[:1], (stage,))


def test_near_windows_are_those_of_the_every_window_scan_near_the_boxes(small_model):
    """``candidates(near=...)``: every window near a followed face scored down to a low threshold,
    whatever the grid: the local maxima there are the every-window scan's, rolls included."""
    from tracking.face.detection.follow import _near

    rng = np.random.default_rng(4)
    img = cv2.GaussianBlur(rng.random((120, 160)).astype(np.float32), (0, 0), 2) * 0.5 + 0.25
    img[31:81, 57:107] = cv2.resize(lfw_training_faces()[10].astype(np.float32), (50, 50), interpolation=cv2.INTER_CUBIC)
    lo = -30.0
    for box, angles in (((58.0, 30.0, 49.0, 49.0), (0.0,)), ((50.0, 38.0, 60.0, 58.0), (-10.0, 0.0, 10.0))):
        B = np.array(box)
        b1, s1 = candidates(img, small_model, lo, min_size=40, stride=1, angles=angles)
        k1 = _near(b1, B, 0.25, 1.25)
        assert k1.sum() >= 3
        o1 = np.lexsort(b1[k1].T)
        # the grid's scan, and the first stage's (its regions made from the integral image)
        for fs in (None, _no_hits(small_model.patch_shape)):
            b2, s2 = candidates(img, small_model, np.inf, min_size=40, stride=2, angles=angles,
                                near=(np.stack([B, B + 1]), lo, 0.25, 1.25), first_stage=fs)
            k2 = _near(b2, B, 0.25, 1.25)
            o2 = np.lexsort(b2[k2].T)
            assert np.allclose(b1[k1][o1], b2[k2][o2])
            assert np.allclose(s1[k1][o1], s2[k2][o2], atol=1e-4)
    # and with the threshold of a grid scan, the near windows come on top of its own
    b3, s3 = candidates(img, small_model, s1.max() - 0.5, min_size=40, stride=2, angles=angles,
                        near=(B[None], lo, 0.25, 1.25))
    assert len(b3) >= k2.sum() and s3.max() == pytest.approx(s1.max(), abs=1e-4)
    with pytest.raises(InputError, match="near"):
        candidates(img, small_model, 0.0, near=(np.array([[0, 0, -1, 5]]), lo, 0.25, 1.25))


def test_stride_two_finds_the_same_best_window(small_model):
    rng = np.random.default_rng(1)
    img = cv2.GaussianBlur(rng.random((120, 160)).astype(np.float32), (0, 0), 3) * 0.5 + 0.25
    face = cv2.resize(lfw_training_faces()[10].astype(np.float32), (50, 50), interpolation=cv2.INTER_CUBIC)
    img[31:81, 57:107] = face
    b1, s1 = candidates(img, small_model, -np.inf, min_size=40, stride=1)
    b2, s2 = candidates(img, small_model, -np.inf, min_size=40, stride=2)
    assert np.allclose(b1[np.argmax(s1)], b2[np.argmax(s2)])
    assert s2.max() == pytest.approx(s1.max(), abs=1e-4)  # s1: single-precision FFTs; s2: exact


def test_pyramid_scales_cover_the_size_range():
    s = pyramid_scales((640, 480), (25, 25), min_size=40, scale_step=1.2)
    sizes = 25 / np.array(s)
    assert sizes[0] == pytest.approx(40)
    assert np.allclose(sizes[1:] / sizes[:-1], 1.2)
    assert sizes[-1] <= 480 and sizes[-1] * 1.2 > 480
    assert pyramid_scales((30, 30), (25, 25), min_size=40) == []
    with pytest.raises(InputError):
        pyramid_scales((640, 480), (25, 25), scale_step=1.0)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.floats(0, 100), st.floats(0, 100), st.floats(1, 50), st.floats(1, 50)), min_size=1, max_size=6))
def test_box_iou_properties(boxes):
    b = np.array(boxes)
    m = box_iou(b, b)
    assert np.allclose(np.diag(m), 1.0)
    assert np.allclose(m, m.T)
    assert np.all((m >= 0) & (m <= 1 + 1e-12))


def test_non_max_suppression_rules():
    boxes = np.array([
        [0, 0, 10, 10],      # best
        [1, 1, 10, 10],      # IoU 0.68 with the best: dropped
        [2, 2, 6, 6],        # inside the best, similar size: dropped (containment)
        [50, 50, 10, 10],    # elsewhere: kept
        [-20, -20, 60, 60],  # much larger, contains the best: kept (size ratio 6)
    ], float)
    scores = np.array([5.0, 4.0, 3.0, 2.0, 1.0])
    keep = non_max_suppression(boxes, scores)
    assert keep.tolist() == [0, 3, 4]
    assert non_max_suppression(np.zeros((0, 4)), np.zeros(0)).tolist() == []
    with pytest.raises(ShapeError):
        non_max_suppression(boxes, scores[:2])


def test_match_detections_counts_hits_and_false_positives():
    truth = np.array([[100, 100, 50, 50], [10, 10, 40, 40]], float)
    dets = np.array([
        [102, 101, 52, 52],  # finds face 0 (centre 4 % off)
        [101, 100, 50, 50],  # a second hit on face 0: false positive
        [120, 100, 50, 50],  # 40 % off: false positive
        [10, 10, 100, 100],  # too big for face 1: false positive
    ], float)
    found, fp = match_detections(dets, truth)
    assert found.tolist() == [True, False]
    assert fp.tolist() == [False, True, True, True]


def test_bad_images_give_clear_errors_or_nothing():
    m = load_default()
    with pytest.raises(ShapeError, match="empty"):
        detect(np.zeros((0, 0, 3), np.uint8), m)
    with pytest.raises(ShapeError):
        detect(np.zeros((40, 40, 2), np.uint8), m)
    nan = np.zeros((60, 60), np.float32)
    nan[5, 5] = np.nan
    with pytest.raises(InputError, match="NaN"):
        detect(nan, m)
    assert detect(np.zeros((30, 30), np.uint8), m) == []  # smaller than the smallest face
    assert detect(np.full((120, 160), 128, np.uint8), m) == []  # flat: nothing to see
    grey = (np.random.default_rng(0).random((80, 90)) * 255).astype(np.uint8)
    bgra = cv2.cvtColor(grey, cv2.COLOR_GRAY2BGRA)
    assert [d.to_dict() for d in detect(grey, m)] == [d.to_dict() for d in detect(bgra, m)]
    no_thr = m.with_threshold(float("nan"))
    with pytest.raises(InputError, match="threshold"):
        detect(grey, no_thr)


def test_detection_to_dict_is_json():
    d = Detection((1.0, 2.0, 30.0, 30.0), 1.5)
    assert json.loads(json.dumps(d.to_dict())) == {"box": [1.0, 2.0, 30.0, 30.0], "score": 1.5}
    assert d.centre == (15.5, 16.5)


def astronaut_bgr():
    from skimage import data

    return np.ascontiguousarray(data.astronaut()[:, :, ::-1])


def test_astronaut_face_is_found():
    dets = detect(astronaut_bgr(), load_default())
    assert dets, "no detection on the astronaut photo"
    iou = box_iou(np.array([d.box for d in dets]), np.array([ASTRONAUT_FACE]))[:, 0]
    assert iou.max() >= 0.5, f"best IoU {iou.max():.2f}, detections {[d.to_dict() for d in dets[:3]]}"


def test_detect_files_images_and_video(tmp_path, write_wmv):
    img = astronaut_bgr()
    cv2.imwrite(str(tmp_path / "a.png"), img)
    cv2.imwrite(str(tmp_path / "g.png"), cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
    from capture.video import VideoWriter

    small = cv2.resize(img, (256, 256))
    with VideoWriter(tmp_path / "v.mp4", 10, (256, 256)) as vw:
        for _ in range(3):
            vw.write(small)
    out = detect_files([tmp_path / "a.png", tmp_path / "g.png", tmp_path / "v.mp4"])
    assert [(o["source"].rsplit("/", 1)[-1], o["frame"]) for o in out] == [("a.png", 0), ("g.png", 0), ("v.mp4", 0), ("v.mp4", 1), ("v.mp4", 2)]
    json.dumps(out)
    for o in out:
        s = [d["score"] for d in o["detections"] if not d.get("tracked")]
        assert s == sorted(s, reverse=True)
    # the same frame three times: following adds nothing to what every frame on its own gives
    alone = detect_files([tmp_path / "v.mp4"], track=False)
    assert alone == out[2:]
    # any container FFmpeg decodes is a video whatever its name (a webcam's .wmv); a still image
    # stays an image whatever its name; a file that is neither is named
    write_wmv(tmp_path / "w.wmv", [small] * 2)
    assert [(o["source"].rsplit("/", 1)[-1], o["frame"]) for o in detect_files([tmp_path / "w.wmv"])] == [("w.wmv", 0), ("w.wmv", 1)]
    (tmp_path / "a.mp4").write_bytes((tmp_path / "a.png").read_bytes())
    assert detect_files([tmp_path / "a.mp4"]) == [dict(out[0], source=str(tmp_path / "a.mp4"))]
    (tmp_path / "bad.png").write_bytes(b"nope")
    with pytest.raises(FileFormatError, match="bad.png.*neither a video"):
        detect_files([tmp_path / "bad.png"])


def test_rolled_faces_are_found_with_rotations():
    """A face rolled by 10 degrees: the rotated scans find it where it is, and the box maps back."""
    from tracking.face.detection.crops import crop_box

    m = load_default()
    rng = np.random.default_rng(3)
    img = cv2.GaussianBlur(rng.random((240, 320)).astype(np.float32), (0, 0), 4) * 0.3 + 0.35
    face = cv2.resize(lfw_training_faces()[5].astype(np.float32), (100, 100), interpolation=cv2.INTER_CUBIC)
    img[60:160, 150:250] = face
    M = cv2.getRotationMatrix2D((199.5, 109.5), 10.0, 1.0)  # roll the face about its box centre
    rolled = cv2.warpAffine(img, M, (320, 240), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    truth = np.array([[150.0, 60.0, 100.0, 100.0]])
    upright = candidates(rolled, m, -np.inf, angles=(0.0,))
    both = candidates(rolled, m, -np.inf, angles=(-10.0, 0.0, 10.0))
    near = lambda b: box_iou(b, truth)[:, 0] >= 0.5  # noqa: E731
    assert both[1][near(both[0])].max() > upright[1][near(upright[0])].max() + 0.5
    best = both[0][np.argmax(np.where(near(both[0]), both[1], -np.inf))]
    assert np.hypot(*(best[:2] + best[2:] / 2 - [200.0, 110.0])) < 6.0  # mapped back onto the face
    assert crop_box(img, truth[0]).shape == (25, 25)


def test_halve_averages_two_by_two_blocks():
    a = np.arange(5 * 7, dtype=float).reshape(5, 7)
    h = halve(a)
    assert h.shape == (2, 3)  # the odd last row and column are dropped
    assert h[1, 2] == pytest.approx(a[2:4, 4:6].mean())
    assert halve(np.stack([a, 2 * a])).shape == (2, 2, 3)


@pytest.fixture(scope="module")
def cascade_model(small_model):
    faces = lfw_training_faces()
    m = small_model.with_threshold(float(np.quantile(small_model.score(faces), 0.2)))
    m, notes = fit_prefilter(m, faces, negative_images()[:2], n_components=6, cross_components=3, pass_rate=0.98, rounds=1)
    return m, notes


def test_cascade_finds_what_the_full_scan_finds(cascade_model):
    m, notes = cascade_model
    assert m.prefilter.patch_shape == (12, 12) and np.isfinite(m.prefilter.threshold)
    assert notes["n_faces_accepted"] > 0
    rng = np.random.default_rng(1)
    img = cv2.GaussianBlur(rng.random((120, 160)).astype(np.float32), (0, 0), 3) * 0.5 + 0.25
    face = cv2.resize(lfw_training_faces()[10].astype(np.float32), (50, 50), interpolation=cv2.INTER_AREA)
    img[31:81, 57:107] = face
    full_b, full_s = candidates(img, m, m.threshold, min_size=40, stride=1)
    cas_b, cas_s = candidates(img, m, m.threshold, min_size=40, stride=2, cascade=True)
    assert len(cas_b) and len(cas_b) <= len(full_b)
    # the best window is the same, and every cascade score is the full model's exact score
    assert np.allclose(full_b[np.argmax(full_s)], cas_b[np.argmax(cas_s)])
    assert cas_s.max() == pytest.approx(full_s.max(), abs=1e-4)
    # without the cascade the stride-2 scan is the coarse-grid one; it finds the same face
    b2, s2 = candidates(img, m, m.threshold, min_size=40, stride=2)
    assert np.allclose(b2[np.argmax(s2)], cas_b[np.argmax(cas_s)])
    assert [d.box for d in detect(img, m, cascade=True)][:1] == [tuple(float(v) for v in cas_b[np.argmax(cas_s)])]
    with pytest.raises(InputError, match="prefilter"):
        detect(img, m.replace(prefilter=None), cascade=True)


def test_prefilter_passes_most_held_out_faces_the_model_accepts(cascade_model):
    m, _ = cascade_model
    held = lfw_evaluation_split()[0]
    acc = held[m.score(held) >= m.threshold]
    assert len(acc) >= 10
    assert np.mean(m.prefilter.score(halve(acc)) >= m.prefilter.threshold) >= 0.8
    # it is a filter: it rejects most face-free windows
    neg = lfw_evaluation_split()[1]
    assert np.mean(m.prefilter.score(halve(neg)) >= m.prefilter.threshold) < 0.5
