"""Face detection in video with hysteresis: the step rules on given windows, then on frames of a face
that fades into noise."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from capture.errors import InputError
from tracking.face.detection.detect import Detection, box_iou, candidates, detect, non_max_suppression
from tracking.face.detection.follow import MAX_MISSED_FRAMES, TRACK_MARGIN, Track, follow_faces, follow_step
from tracking.face.detection.modelfile import load_default

FACE = np.array([100.0, 50.0, 60.0, 60.0])


def step(tracks, boxes, scores, **kw):
    kw = {"threshold": 0.0, "track_threshold": -2.0, **kw}
    return follow_step(tracks, np.array(boxes, dtype=float).reshape(-1, 4), np.array(scores, dtype=float), **kw)


def test_a_weak_window_is_kept_only_near_a_previous_face():
    t = Track(tuple(FACE), 0, 2)
    # no previous face: the weak window is not a detection
    dets, tracks = step([], [FACE + [2, 0, 0, 0]], [-1.0])
    assert dets == [] and tracks == []
    # near the previous face: kept, marked tracked, one frame older
    dets, tracks = step([t], [FACE + [2, 0, 0, 0], FACE + [200, 0, 0, 0]], [-1.0, -0.5])
    assert [(d.box, d.score, d.tracked) for d in dets] == [(tuple(FACE + [2, 0, 0, 0]), -1.0, True)]
    assert tracks == [Track(tuple(FACE + [2, 0, 0, 0]), 1, 2)]
    # too far (centre off by more than a quarter of the width), too big, or too weak: not kept
    assert step([t], [FACE + [16, 0, 0, 0]], [-1.0])[0] == []
    assert step([t], [FACE * [1, 1, 1.3, 1.3]], [-1.0])[0] == []
    assert step([t], [FACE], [-2.5])[0] == []
    # kept for at most max_tracked_frames frames in a row
    assert step([replace(t, age=2)], [FACE], [-1.0], max_tracked_frames=3)[1][0].age == 3
    assert step([replace(t, age=3)], [FACE], [-1.0], max_tracked_frames=3)[0] == []
    # and only once detected at the threshold in min_hits frames
    assert step([replace(t, hits=1)], [FACE], [-1.0])[0] == []
    assert len(step([replace(t, hits=1)], [FACE], [-1.0], min_hits=1)[0]) == 1


def test_a_detection_at_the_threshold_continues_the_face():
    dets, tracks = step([Track(tuple(FACE), 5, 3)], [FACE + [3, 0, 0, 0], FACE + [1, 0, 0, 0]], [0.5, -0.5])
    assert [(d.score, d.tracked) for d in dets] == [(0.5, False)]
    assert tracks == [Track(tuple(FACE + [3, 0, 0, 0]), 0, 4)]
    # a face seen at the threshold in two frames is then kept
    _, tracks = step(step([], [FACE], [1.0])[1], [FACE], [1.0])
    assert step(tracks, [FACE], [-1.0])[0][0].tracked
    # two previous faces drifting onto one window give one detection
    dets, _ = step([Track(tuple(FACE), 0, 2), Track(tuple(FACE + [4, 0, 0, 0]), 1, 2)], [FACE + [2, 0, 0, 0]], [-1.0])
    assert len(dets) == 1 and dets[0].tracked
    # a kept window may not overlap a detection: the face is then not seen in this frame
    dets, tracks = step([Track(tuple(FACE), 0, 2)], [FACE + [2, 0, 0, 0], FACE + [16, 0, 0, 0]], [-1.0, 1.0])
    assert dets == [Detection(tuple(FACE + [16, 0, 0, 0]), 1.0)]
    assert tracks == [Track(tuple(FACE + [16, 0, 0, 0]), 0, 1), Track(tuple(FACE), 1, 2, 1)]


def test_a_face_not_seen_is_looked_for_again_for_max_missed_frames():
    t = Track(tuple(FACE), 0, 3)
    # not seen: no detection, but looked for again at its last box
    dets, tracks = step([t], [FACE + [30, 0, 0, 0]], [-1.0], max_missed_frames=2)
    assert dets == [] and tracks == [Track(tuple(FACE), 1, 3, 1)]
    # found again near it the frame after: a tracked detection, misses reset
    dets, again = step(tracks, [FACE + [3, 0, 0, 0]], [-1.5], max_missed_frames=2)
    assert [(d.box, d.tracked) for d in dets] == [(tuple(FACE + [3, 0, 0, 0]), True)]
    assert again == [Track(tuple(FACE + [3, 0, 0, 0]), 2, 3, 0)]
    # or at the threshold: it continues the face's hits
    assert step(tracks, [FACE + [3, 0, 0, 0]], [0.5])[1] == [Track(tuple(FACE + [3, 0, 0, 0]), 0, 4)]
    # at most max_missed_frames in a row
    lost = step(step([t], [], [], max_missed_frames=2)[1], [], [], max_missed_frames=2)[1]
    assert lost == [Track(tuple(FACE), 2, 3, 2)]
    assert step(lost, [], [], max_missed_frames=2)[1] == []
    assert step([t], [], [], max_missed_frames=0)[1] == []
    assert step([t], [], [])[1] == [Track(tuple(FACE), 1, 3, 1)][:MAX_MISSED_FRAMES]
    # the frames missed count towards max_tracked_frames
    assert step([Track(tuple(FACE), 2, 3, 1)], [FACE], [-1.0], max_tracked_frames=3)[1][0].age == 3
    assert step([Track(tuple(FACE), 3, 3, 1)], [FACE], [-1.0], max_tracked_frames=3) == ([], [])
    # two faces drifting onto one window give one track (the other is not looked for again)
    assert step([t, Track(tuple(FACE + [8, 0, 0, 0]), 0, 2)], [FACE + [8, 0, 0, 0]], [-1.0])[1] == [
        Track(tuple(FACE + [8, 0, 0, 0]), 1, 3)]


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(0, 300), st.floats(0, 200), st.floats(20, 80), st.floats(-4, 3)), max_size=12),
       st.lists(st.tuples(st.floats(0, 300), st.floats(0, 200), st.floats(20, 80), st.integers(0, 40), st.integers(1, 3)),
                max_size=4))
def test_step_keeps_every_detection_and_only_weak_windows_near_tracks(windows, previous):
    boxes = np.array([[x, y, w, w] for x, y, w, _ in windows]).reshape(-1, 4)
    scores = np.array([s for *_, s in windows])
    tracks = [Track((x, y, w, w), a, h) for x, y, w, a, h in previous]
    dets, new_tracks = step(tracks, boxes, scores, max_tracked_frames=30)
    strong = np.flatnonzero(scores >= 0.0)
    expect = strong[non_max_suppression(boxes[strong], scores[strong], iou=0.3)]
    assert [d.box for d in dets if not d.tracked] == [tuple(boxes[k]) for k in expect]
    # one track per detection, then faces not seen, looked for again at their last box
    seen, unseen = new_tracks[: len(dets)], new_tracks[len(dets) :]
    assert len(seen) == len(dets)

    def near(box, ref):  # centre within a quarter of ref's width, width within 1.25x
        c, cr = np.array(box[:2]) + np.array(box[2:]) / 2, np.array(ref[:2]) + np.array(ref[2:]) / 2
        return np.hypot(*(c - cr)) / ref[2] <= 0.25 and 1 / 1.25 <= box[2] / ref[2] <= 1.25

    for t in unseen:
        assert 1 <= t.missed <= MAX_MISSED_FRAMES
        assert any((p.box, p.age + 1, p.hits, p.missed + 1) == (t.box, t.age, t.hits, t.missed) for p in tracks)
        assert not any(near(d.box, t.box) for d in dets)
    for d, t in zip(dets, seen):
        assert t.box == d.box
        if not d.tracked:
            assert t.age == 0 and t.hits >= 1
            continue
        assert d.score >= -2.0
        close = [p for p in tracks if p.age < 30 and p.hits >= 2 and near(d.box, p.box)]
        assert (t.age, t.hits) in [(p.age + 1, p.hits) for p in close]
        assert all(box_iou(np.array(d.box)[None], np.array(o.box)[None])[0, 0] <= 0.3 for o in dets if not o.tracked)


@pytest.fixture(scope="module")
def fading_face(fade_face):
    """Six 200 x 150 frames of an lfw_subset training face, 60 px wide at FACE, blended more and
    more into a noise texture, and the best score of a window on the face in each."""
    model = load_default()
    frames = fade_face((0.0, 0.3, 0.4, 0.45, 0.5, 0.55))
    best = []
    for img in frames:
        b, s = candidates(img, model, -np.inf, angles=(0.0,))
        on = box_iou(b, FACE[None])[:, 0] >= 0.6
        best.append(float(s[on].max()))
    return model, frames, np.array(best)


def test_a_fading_face_is_followed_down_to_the_track_threshold(fading_face):
    model, fading, best = fading_face
    assert np.all(np.diff(best[:4]) < 0), best  # the blend lowers the face's score
    thr = best[0] - 0.05  # only the unblended face reaches the threshold ...
    lo = best[3] - 0.05  # ... the next three the track threshold
    assert best[1] < thr and best[4:].max() < lo, best
    frames = [fading[0]] + fading  # the face at full strength twice, then fading

    def hits(per_frame):
        return [bool(len(d)) and box_iou(np.array([x.box for x in d]), FACE[None])[:, 0].max() >= 0.6 for d in per_frame]

    kw = {"threshold": thr, "angles": (0.0,)}
    alone = list(follow_faces(frames, model, track_threshold=thr, **kw))
    assert hits(alone) == [True, True, False, False, False, False, False]
    assert [[d.to_dict() for d in x] for x in alone] == [[d.to_dict() for d in detect(f, model, **kw)] for f in frames]
    followed = list(follow_faces(frames, model, track_threshold=lo, **kw))
    assert hits(followed) == [True, True, True, True, True, False, False]
    assert [any(d.tracked for d in x) for x in followed[:5]] == [False, False, True, True, True]
    short = list(follow_faces(frames, model, track_threshold=lo, max_tracked_frames=2, **kw))
    assert hits(short) == [True, True, True, True, False, False, False]
    # a face detected at the threshold in one frame only is not kept (min_hits 2), unless asked
    assert hits(follow_faces(fading, model, track_threshold=lo, **kw)) == [True] + [False] * 5
    assert hits(follow_faces(fading, model, track_threshold=lo, min_hits=1, **kw)) == [True] * 4 + [False] * 2
    # the default track threshold is TRACK_MARGIN below the threshold
    default = list(follow_faces(frames, model, threshold=thr, angles=(0.0,)))
    assert hits(default) == [True, True] + [bool(np.all(best[1 : k + 1] >= thr - TRACK_MARGIN)) for k in range(1, 6)]


def test_bad_arguments_are_clear_errors():
    model = load_default()
    frame = np.zeros((60, 60))
    with pytest.raises(InputError, match="track_threshold"):
        next(follow_faces([frame], model, threshold=0.0, track_threshold=1.0))
    with pytest.raises(InputError, match="max_tracked_frames"):
        next(follow_faces([frame], model, max_tracked_frames=-1))
    with pytest.raises(InputError, match="min_hits"):
        next(follow_faces([frame], model, min_hits=0))
    with pytest.raises(InputError, match="NaN"):
        next(follow_faces([np.full((60, 60), np.nan)], model))
    assert list(follow_faces([], model)) == []
