"""Rendered Candide faces and the eigenface model: alignment, detection in frames, identification.

These live on the application side because they render with markerless.synthetic; the model is
the shipped default (tracking/face/detection/data/eigenfaces_default.npz, built by
markerless.faces_training.train_default_model). Scene seeds are below 100_000, so none of these
frames, heads or backgrounds was used to train or calibrate the model.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from capture.errors import InputError
from markerless.faces_training import (
    clutter_background,
    TRAIN_SKIN_TONE_BINS,
    balanced_identities,
    dark_take_seeds,
    relight_background,
    render_face,
    room_frame,
    render_identity_set,
    render_scene,
    render_training_crops,
    train_default_model,
)
from tracking.face.detection.crops import CROP_LANDMARKS, crop_face
from tracking.face.detection.detect import detect, match_detections
from tracking.face.detection.identify import FaceGallery
from tracking.face.detection.modelfile import load_default, load_model


def test_rendered_landmarks_align_crops_like_lfw():
    r = render_face(3, size=(160, 160), face_width_px=100.0, background=clutter_background((160, 160), 4))
    assert r.image.shape == (160, 160, 3)
    assert r.landmarks[0, 0] < r.landmarks[1, 0] and r.landmarks[2, 1] > r.landmarks[0, 1]
    assert r.box[2] == pytest.approx(100.0, rel=0.15)
    crop = crop_face(r.image, r.landmarks)
    # the pupils are dark, and the crop looks like the mean LFW face
    u, v = np.rint(CROP_LANDMARKS[:2]).astype(int).T
    assert np.all(crop[v, u] < np.median(crop))
    # over many heads, the darkest spots of the mean crop (the eyes) sit where lfw_subset's are
    mean = render_training_crops(16, seed=11, n_identities=8, max_yaw_deg=10, max_pitch_deg=8, lighting="mild").mean(0)
    for eye in CROP_LANDMARKS[:2]:
        u0, v0 = np.rint(eye).astype(int)
        win = mean[v0 - 3 : v0 + 4, u0 - 3 : u0 + 4]
        dv, du = np.unravel_index(np.argmin(win), win.shape)
        assert np.hypot(u0 - 3 + du - eye[0], v0 - 3 + dv - eye[1]) <= 1.5


def test_training_crops_are_reproducible_and_varied():
    a = render_training_crops(4, seed=7, n_identities=2)
    b = render_training_crops(4, seed=7, n_identities=2)
    assert a.shape == (4, 25, 25) and np.array_equal(a, b)
    assert not np.allclose(a[0], a[1])
    # background gain: the same faces, other backgrounds (brighter or darker walls behind them)
    g = render_training_crops(4, seed=7, n_identities=2, background_gain=(0.5, 2.0))
    assert g.shape == a.shape and not np.allclose(g, a)


def test_balanced_identities_spread_over_skin_tones():
    from markerless.synthetic.face_texture import face_identity

    ids = balanced_identities(40, base=123_000)
    assert len(ids) == len(set(ids)) == 40 and min(ids) >= 123_000 and ids == sorted(ids)
    tones = [float(np.mean(face_identity(i).skin_bgr)) for i in ids]
    counts = np.histogram(tones, bins=TRAIN_SKIN_TONE_BINS)[0]
    assert np.all(counts == 10), counts  # drawn at random, the darkest bin holds about one face in six
    with pytest.raises(InputError):
        balanced_identities(0)


def test_dark_take_seeds_are_the_first_dark_heads():
    from markerless.synthetic.face_texture import face_identity

    seeds = dark_take_seeds(12, base=5_000)
    tone = {s: float(np.mean(face_identity(s).skin_bgr)) for s in range(5_000, seeds[-1] + 1)}
    assert seeds == [s for s, t in tone.items() if t < TRAIN_SKIN_TONE_BINS[1]]  # every dark one, in order, none skipped
    assert 12 * 2 < len(tone) < 12 * 20  # dark heads are a minority of the seeds, not a rarity
    assert dark_take_seeds(0) == []
    with pytest.raises(InputError):
        dark_take_seeds(-1)
    from markerless.faces_training import default_training_data

    with pytest.raises(InputError, match="n_dark_takes"):  # checked before anything is rendered
        default_training_data(n_dark_takes=1001)


def test_room_frame_is_a_face_free_view_of_the_take_room():
    a = room_frame((160, 120), 3_000_001)
    assert a.shape == (120, 160, 3) and a.dtype == np.uint8 and a.std() > 5
    assert np.array_equal(a, room_frame((160, 120), 3_000_001))
    assert not np.array_equal(a, room_frame((160, 120), 3_000_002))


def test_relight_background_brightens_and_darkens_without_flattening():
    bg = clutter_background((64, 48), 3)
    assert np.array_equal(relight_background(bg, 1.0), bg)
    dark, bright = relight_background(bg, 0.5), relight_background(bg, 2.0)
    assert dark.dtype == bright.dtype == np.uint8 and dark.shape == bright.shape == bg.shape
    assert dark.mean() < 0.7 * bg.mean() and bright.mean() > bg.mean() + 0.2 * (255 - bg.mean())
    # texture survives: a bright wall is not clipped to white
    assert bright.std() > 0.3 * bg.std() and (bright == 255).mean() < 0.05
    with pytest.raises(InputError):
        relight_background(bg, 0.0)
    with pytest.raises(InputError):
        relight_background(bg, float("nan"))


def _evaluate(scenes, empty, model):
    found, fps, centre = [], 0, []
    for sc in scenes:
        dets = detect(sc.image, model)
        boxes = np.array([d.box for d in dets]).reshape(-1, 4)
        f, fp = match_detections(boxes, sc.boxes, centre_tol=0.10)
        found.append(bool(f[0]))
        fps += int(fp.sum())
        if f[0]:
            b = boxes[~fp][0]
            centre.append(np.hypot(*(b[:2] + b[2:] / 2 - sc.boxes[0, :2] - sc.boxes[0, 2:] / 2)) / sc.boxes[0, 2])
    fps += sum(len(detect(sc.image, model)) for sc in empty)
    return np.mean(found), fps / (len(scenes) + len(empty)), (max(centre) if centre else np.nan)


@pytest.mark.parametrize("background", ["room", "clutter"])
def test_detects_rendered_heads(background):
    """Varied heads (identities, poses within 20 deg yaw, expressions) and lighting."""
    model = load_default()
    scenes = [render_scene(s, background=background, max_yaw_deg=20.0) for s in range(12)]
    empty = [render_scene(500 + s, background=background, with_face=False) for s in range(4)]
    recall, fp_per_frame, worst_centre = _evaluate(scenes, empty, model)
    assert recall >= 0.9
    assert fp_per_frame <= 0.15
    assert worst_centre <= 0.10


def test_identifies_synthetic_people_better_than_opencv():
    """12 Candide identities (shape units and textures differ), poses within 15 degrees, and
    strangers turned away."""
    ids = list(range(20000, 20012))
    enrol, le = render_identity_set(ids, 6, seed=1)
    test, lt = render_identity_set(ids, 8, seed=2)
    g = FaceGallery()
    for i in ids:
        g.enroll(str(i), enrol[le == i])
    res = g.identify_many(test)
    ours = np.mean([name == str(lab) for (name, _), lab in zip(res, lt)])
    rec = cv2.face.EigenFaceRecognizer_create()
    u8 = [np.clip(c * 255, 0, 255).astype(np.uint8) for c in enrol]
    rec.train(u8, le.astype(np.int32))
    theirs = np.mean([rec.predict(np.clip(c * 255, 0, 255).astype(np.uint8))[0] == lab for c, lab in zip(test, lt)])
    assert ours >= 0.95, (ours, theirs)
    assert ours > theirs
    # strangers: 6 identities never enrolled; the distance alone turned away 1 of 24 (session
    # 16), the nearest / second-nearest ratio 20 of 24
    unknown, _ = render_identity_set(list(range(20100, 20106)), 4, seed=3)
    rejected = np.mean([name is None for name, _ in g.identify_many(unknown)])
    assert rejected >= 0.75, (rejected, g.threshold, g.ratio_threshold)


@pytest.mark.slow
def test_train_default_model_small(tmp_path):
    summary = train_default_model(tmp_path / "m.npz", n_candide=40, n_identities=8, n_backgrounds=2, n_scenes=4,
                                  n_rooms=1, n_takes=2, n_calibration_takes=1, n_dark_takes=1, n_components=6,
                                  n_laplacian_components=4, prefilter_components=4, prefilter_cross_components=2)
    m = load_model(tmp_path / "m.npz")
    # a mono and a stereo take, two frames each, and a mono take with a dark-skinned head
    assert summary["n_extra_faces"] == 40 + 2 * 3 + 2
    assert "2 heads of 1 takes with dark-skinned heads" in m.info["training_data"]["extra_faces_source"]
    assert m.prefilter is not None and m.prefilter.n_components == 4
    assert m.verifier is not None and m.prefilter.verifier is None
    assert summary["verifier"]["n_positive"] > 0 and summary["verifier"]["n_negative_windows"] > 0
    assert np.isfinite(m.threshold)
    assert m.info["training_data"]["lfw_subset_faces"] == "0-69"


def test_take_face_frames_are_the_takes_renders(tmp_path):
    """take_face_frames renders exactly what ``markerless synth`` writes (before encoding), and
    its landmarks give the take's truth boxes."""
    from capture.frames import iter_frames
    from capture.take import Take
    from markerless.face_truth import take_face_frames, truth_face_boxes
    from markerless.faces_training import TAKE_TRAIN_SEED_BASE
    from markerless.synthetic.presets import SynthOptions, scene_plan, synthesize
    from tracking.face.detection.crops import box_from_landmarks

    seed = TAKE_TRAIN_SEED_BASE + 1
    frames = take_face_frames([seed - 1, seed], 1, seconds=0.2)
    assert len(frames) == 1 + 2  # a mono take, then a stereo one
    serial = take_face_frames([seed - 1, seed], 1, seconds=0.2, workers=1)  # the pool changes nothing
    assert all(np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1]) for a, b in zip(frames, serial, strict=True))
    plan = scene_plan(SynthOptions("face-stereo", seed=seed, seconds=0.2))
    assert plan.n_frames == 6 and len(plan.rig.cameras) == 2
    synthesize(tmp_path / "take", SynthOptions("face-stereo", seed=seed, seconds=0.2))
    truth = truth_face_boxes(tmp_path / "take")
    img, lm = frames[1]
    # which frame was drawn: the one whose truth box matches
    f = int(np.argmin([np.abs(truth["cam0"][k] - box_from_landmarks(lm)).max() for k in range(6)]))
    assert np.allclose(truth["cam0"][f], box_from_landmarks(lm), atol=1e-9)
    video = dict(iter_frames(Take.open(tmp_path / "take")))[f]["cam0"]
    # the video is the same render after H.264 at crf 18: close, not equal
    assert np.mean(np.abs(video.astype(float) - img.astype(float))) < 3.0
    with pytest.raises(InputError):
        take_face_frames([seed], 0)
