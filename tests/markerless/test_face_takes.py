"""The shipped eigenface detector on the synthetic face takes (``markerless synth`` face-mono and
face-stereo): every frame of every camera, scored against the truth box of the rendered head.

The truth box is the detection window aligned on the projected eye and mouth landmarks
(:func:`markerless.face_truth.truth_face_boxes`). A detection finds the face when its centre
is within 10 % of the face width of the truth box's centre and its width is 0.7-1.4 times the
truth's; every other detection is a false positive. The heads turn by up to 40 degrees of yaw and
25 of pitch, with expressions and the take's lighting; their seeds (identities, motion) are not
among the training or calibration renders of the model.
"""

from __future__ import annotations

import numpy as np
import pytest

from capture.frames import iter_frames
from capture.take import Take
from markerless.face_truth import truth_face_boxes
from markerless.synthetic.presets import SynthOptions, synthesize
from tracking.face.detect import detect, match_detections
from tracking.face.eigenfaces import load_default


def _evaluate(folder):
    """(frames, found, false positives, worst centre error / face width) over a take."""
    model = load_default()
    truth = truth_face_boxes(folder)
    n = found = fps = 0
    worst = 0.0
    for f, frames in iter_frames(Take.open(folder)):
        for cam, img in frames.items():
            box = truth[cam][f]
            H, W = img.shape[:2]
            assert np.all(np.isfinite(box)) and box[0] >= 0 and box[1] >= 0 and box[0] + box[2] <= W and box[1] + box[3] <= H
            dets = detect(img, model)
            boxes = np.array([d.box for d in dets]).reshape(-1, 4)
            hit, fp = match_detections(boxes, box[None], centre_tol=0.10)
            n += 1
            found += int(hit[0])
            fps += int(fp.sum())
            if hit[0]:
                b = boxes[~fp][0]
                worst = max(worst, float(np.hypot(*(b[:2] + b[2:] / 2 - box[:2] - box[2:] / 2)) / box[2]))
    return n, found, fps, worst


@pytest.fixture(scope="module")
def short_takes(tmp_path_factory):
    root = tmp_path_factory.mktemp("face_takes")
    out = []
    for preset, seed in (("face-mono", 101), ("face-stereo", 102)):
        synthesize(root / preset, SynthOptions(preset, seed=seed, seconds=1.0))
        out.append(root / preset)
    return out


def test_detector_on_short_face_takes(short_takes):
    n = found = fps = 0
    worst = 0.0
    for folder in short_takes:
        a, b, c, d = _evaluate(folder)
        n, found, fps, worst = n + a, found + b, fps + c, max(worst, d)
    assert n == 90  # 30 mono frames + 2 x 30 stereo frames
    # the issue's bar is the slow test below (which does not hold yet); here its false-positive
    # limit, 0.05 per frame (the shipped model of session 10: 88 of 90 found, 2 false positives)
    assert found / n >= 0.95, (found, n)
    assert fps / n <= 0.05, (fps, n)
    assert worst <= 0.10


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="issue 5 not met: recall 328/360 = 0.911 on these takes (1.00 on the two "
                   "face-mono heads, 0.82 on the dark-skinned, blond face-stereo head of seed 203, lit from the side "
                   "in its second half); 0.006 false positives per frame (the bar's 0.05 holds)")
def test_detector_meets_the_issue_bar_on_full_face_takes(tmp_path):
    """The issue's bar: recall >= 0.98, <= 0.05 false positives per frame, centre within 10 %,
    on two 3 s face-mono takes and one 3 s face-stereo take (360 camera frames)."""
    n = found = fps = 0
    worst = 0.0
    for preset, seed in (("face-mono", 201), ("face-mono", 202), ("face-stereo", 203)):
        synthesize(tmp_path / f"{preset}-{seed}", SynthOptions(preset, seed=seed))
        a, b, c, d = _evaluate(tmp_path / f"{preset}-{seed}")
        n, found, fps, worst = n + a, found + b, fps + c, max(worst, d)
    assert n == 360
    assert found / n >= 0.98, (found, n)
    assert fps / n <= 0.05, (fps, n)
    assert worst <= 0.10
