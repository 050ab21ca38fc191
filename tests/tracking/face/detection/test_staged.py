"""Detection with a first-stage cascade: exact where it must be, and the shipped cascade finds faces."""

from __future__ import annotations

import numpy as np
import pytest
from skimage import data

from capture.errors import FileFormatError, InputError
from markerless.faces_training import render_scene
from tracking.face.detection import staged
from tracking.face.detection.cascade import LBPCascade, Stage, all_features
from tracking.face.detection.cascadefile import load_cascade, load_default_first_stage, save_cascade
from tracking.face.detection.detect import box_iou, candidates, detect, match_detections
from tracking.face.detection.first_stage import fit_first_stage
from tracking.face.detection.modelfile import load_default
from tracking.face.detection.modelfile import fingerprint
from tracking.face.detection.pixels import as_grey
from tracking.face.detection.staged import cascade_hits, staged_candidates


def _pass_all(window=(25, 25)) -> LBPCascade:
    stage = Stage(np.array([0]), np.ones((1, 256), bool), np.array([[1.0, 1.0]]), 0.5)
    return LBPCascade(window, all_features(window)[:1], (stage,))


def _sorted(b, s):
    k = np.lexsort(np.round(b, 6).T[::-1])  # by x, then y, w, h
    return b[k], s[k]


@pytest.mark.parametrize("angles", [(0.0,), (-10.0, 0.0, 10.0)])
def test_pass_all_cascade_gives_the_every_window_scan(angles, monkeypatch):
    # a cascade passing every window makes every level one region: the region is the whole
    # (rotated) level, so the verified windows are exactly those the every-window scan scores.
    # (A radius of 3: the cascade's levels are sized from the shrunk base image, ours from the
    # image, and may differ by a row, which radius 1 does not always reach at the border.)
    monkeypatch.setattr(staged, "VERIFY_RADIUS", 3)
    model = load_default()
    sc = render_scene(11, (160, 120), background="clutter", face_width_px=(50.0, 70.0))
    g = as_grey(sc.image)
    kw = {"min_size": 40.0, "max_size": 100.0, "scale_step": 1.15}
    b1, s1 = staged_candidates(g, model, _pass_all().opencv(), model.threshold - 6, angles=angles, **kw)
    b2, s2 = candidates(g, model, model.threshold - 6, stride=1, angles=angles, **kw)
    assert len(b2) > 3
    b1, s1 = _sorted(b1, s1)
    b2, s2 = _sorted(b2, s2)
    np.testing.assert_allclose(b1, b2, atol=1e-9)
    np.testing.assert_allclose(s1, s2, atol=1e-4)  # float32 block vs FFT correlations


def test_region_pixels_are_the_level_pixels():
    # a region's pixels made by area weights are those cv2.resize(INTER_AREA) gives the whole level
    import cv2

    rng = np.random.default_rng(3)
    img = rng.random((240, 320))
    S = cv2.integral(img.astype(np.float32), sdepth=cv2.CV_64F)
    for lw, lh in ((200, 150), (97, 73), (41, 31), (320, 240)):
        level = cv2.resize(img.astype(np.float32), (lw, lh), interpolation=cv2.INTER_AREA)
        sx, sy = 320 / lw, 240 / lh
        for r0, c0, ph, pw in ((lh // 3, lw // 4, lh // 2, lw // 2), (0, 0, lh, lw), (lh - 9, lw - 7, 9, 7)):
            patch = staged._area_means(S[None], np.zeros(1, np.intp), r0 * sy, np.array([ph]), sy, c0 * sx, pw, sx)
            np.testing.assert_allclose(patch, level[r0 : r0 + ph, c0 : c0 + pw], atol=1e-5)


def test_regions_group_touching_squares():
    r = np.array([0, 2, 3, 10, 30])
    c = np.array([0, 3, 6, 10, 30])
    lab = staged._groups(r, c, 1)
    assert lab[0] == lab[1] == lab[2] and len({lab[2], lab[3], lab[4]}) == 3
    rects, first = staged._regions(r.astype(float), c.astype(float), lab, 1, 29, 50)
    regs = sorted(map(tuple, rects.tolist()))
    assert sorted(lab[first].tolist()) == sorted(set(lab.tolist()))  # a member of each group
    # the far group is clipped to the level (rows 0..29); a group wholly outside would be dropped
    assert regs == [(0, 4, 0, 7), (9, 11, 9, 11), (29, 29, 29, 31)]


def test_climbing_reaches_a_best_window_two_pixels_from_the_hit(monkeypatch):
    # skimage's astronaut: the cascade's hits at the face's best level are two pixels from the
    # model's best window; without climbing the radius-1 regions miss it
    img = np.ascontiguousarray(data.astronaut()[:, :, ::-1])
    model = load_default()
    every = detect(img, model, stride=1)
    monkeypatch.setattr(staged, "CLIMB_STEPS", 0)
    low = [d for d in detect(img, model) if d.score > every[0].score - 1e-3]
    monkeypatch.setattr(staged, "CLIMB_STEPS", 2)
    found = detect(img, model)
    assert not low  # the shipped cascade's hits alone do not reach it ...
    assert np.allclose(found[0].box, every[0].box) and abs(found[0].score - every[0].score) < 1e-3  # ... climbing does


def test_climbing_reaches_a_level_without_hits(monkeypatch):
    # the cascade's hits on the astronaut's face, less those on the level of its best window (our
    # level 8, the cascade's 4; as another draw of the cascade's training gave): the regions
    # around the level below find it under the threshold, and climbing to the level above
    # reaches the best window
    img = np.ascontiguousarray(data.astronaut()[:, :, ::-1])
    model = load_default()
    every = detect(img, model, stride=1)
    real = staged.cascade_hits

    def fewer(*args, **kwargs):
        j, c = real(*args, **kwargs)
        return j[j != 4], c[j != 4]

    monkeypatch.setattr(staged, "cascade_hits", fewer)
    monkeypatch.setattr(staged, "CLIMB_STEPS", 0)
    assert not [d for d in detect(img, model) if d.score > every[0].score - 1e-3]
    monkeypatch.setattr(staged, "CLIMB_STEPS", 2)
    found = detect(img, model)
    assert np.allclose(found[0].box, every[0].box) and abs(found[0].score - every[0].score) < 1e-3


def test_cascade_hits_cover_every_level_window():
    casc = _pass_all()
    g = np.random.default_rng(0).random((120, 160)).astype(np.float32)
    j, centres = cascade_hits(casc.opencv(), g, (25, 25), min_size=40.0, max_size=None, scale_step=1.15)
    assert j.min() == 0 and len(np.unique(j)) >= 4
    assert np.all(centres >= 0) and np.all(centres[:, 0] <= 159) and np.all(centres[:, 1] <= 119)
    # level 0 (40 px faces): a step-2 grid over the 100 x 75 base image's windows
    assert np.sum(j == 0) == len(range(0, 75 - 25 + 1, 2)) * len(range(0, 100 - 25 + 1, 2))


def test_shipped_first_stage_finds_faces():
    model = load_default()
    fs = load_default_first_stage()
    assert fs.info.get("model") == fingerprint(model)  # trained on this very model
    found = 0
    for seed in range(6):
        sc = render_scene(500 + seed, (320, 240), background="room")
        dets = detect(sc.image, model, first_stage=fs)
        hit, fp = match_detections(np.array([d.box for d in dets]).reshape(-1, 4), sc.boxes, centre_tol=0.25,
                                   size_range=(0.7, 1.4))
        found += int(hit[0])
        assert fp.sum() == 0
    assert found >= 5
    img = np.ascontiguousarray(data.astronaut()[:, :, ::-1])
    dets = detect(img, model, first_stage=fs)
    assert dets and box_iou(np.array([dets[0].box]), np.array([[175.6, 62.2, 114.7, 114.7]]))[0, 0] >= 0.5


def test_first_stage_bad_input(tmp_path):
    model = load_default()
    with pytest.raises(InputError, match="window"):
        detect(np.zeros((100, 100), np.uint8), model, first_stage=_pass_all((24, 24)))
    p = save_cascade(_pass_all(), tmp_path / "c.xml")
    p.write_text(p.read_text()[:200])
    with pytest.raises(FileFormatError, match="c.xml"):
        load_cascade(p)
    with pytest.raises(FileFormatError):
        load_cascade(tmp_path / "missing.xml")


def test_fit_first_stage_small():
    model = load_default()
    frames = [(sc.image, sc.boxes) for sc in (render_scene(900 + s, (320, 240), background="room") for s in range(4))]
    said = []
    casc, notes = fit_first_stage(model, frames, n_stages=2, n_negatives=3000, max_weak=10, progress=said.append)
    assert notes["model"] == fingerprint(model) and notes["faces"] == 4 and notes["faces_with_positives"] >= 3
    assert "the model has scanned 4 of 4 frames" in said[0] and any(m.startswith("stage 1:") for m in said)
    assert 1 <= len(casc.stages) <= 2 and casc.info["positives"] == notes["positives"]
    back = LBPCascade.from_xml(casc.to_xml())
    assert back.info["model"] == notes["model"]
    # the trained cascade still passes a window near each face it learned from
    for img, boxes in frames:
        j, c = cascade_hits(casc.opencv(), as_grey(img), (25, 25), min_size=40.0, max_size=None, scale_step=1.15)
        centre = boxes[0, :2] + boxes[0, 2:] / 2 - 0.5
        assert np.min(np.hypot(*(c - centre).T)) < 0.25 * boxes[0, 2]
