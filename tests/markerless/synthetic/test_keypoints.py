"""Truth keypoints of synthetic takes: projection, visibility behind the body, noise and drop-out."""

import numpy as np
import pytest

from markerless.synthetic.keypoints import segment_crossings, visible_keypoints
from markerless.synthetic.presets import SynthOptions, synthesize
from tracking.body.bodyfile import read_body_json
from tracking.body.keypoint_layouts import BODY_25, layout_points
from tracking.body.keypoints_io import read_keypoints_dir
from tracking.body.kinematics import motion_global_transforms


def test_segment_crossings_counts_a_triangle_between_origin_and_target():
    tri = np.array([[[-1.0, -1.0, 1.0], [1.0, -1.0, 1.0], [0.0, 1.0, 1.0]]])
    hit = segment_crossings(np.zeros(3), np.array([[0.0, 0.0, 2.0], [0.0, 0.0, 0.5], [3.0, 0.0, 2.0]]), tri)
    assert hit[:, 0].tolist() == [True, False, False]


def _box(centre, half):
    """A closed box (12 triangles) as vertices and faces."""
    c = np.asarray(centre, float)
    v = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float) * half + c
    f = [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1], [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4],
         [1, 5, 7], [1, 7, 3]]
    return v, np.array(f)


def test_visibility_inside_own_part_but_not_behind_another():
    from markerless.synthetic.virtual_rig import ring_rig

    cam = ring_rig(2, radius_m=3.0, height_m=1.0, size=(640, 480), seed=0)[0]
    c = cam.center_world
    toward = -c / np.linalg.norm(c)
    v1, f1 = _box(c + 2.5 * toward, 0.1)  # near box, in front of the far one
    v2, f2 = _box(c + 3.5 * toward, 0.1)
    vertices = np.concatenate([v1, v2])
    faces = np.concatenate([f1, f2 + 8])
    part = np.repeat([0, 1], 12)
    points = np.array([c + 3.5 * toward, c + 2.5 * toward, c + 3.5 * toward + [0.0, 0.3, 0.0], c - toward])
    vis = visible_keypoints(cam, points, vertices, faces, part)
    # inside the far box but behind the near one: hidden; inside the near one: seen; beside it: seen; behind the camera: not
    assert vis.tolist() == [False, True, True, False]


def test_synth_keypoints_without_videos(tmp_path):
    opts = SynthOptions(preset="walk4", size=(640, 480), seconds=0.5, keypoints=True, videos=False)
    s = synthesize(tmp_path / "take", opts, workers=1)
    assert s["keypoints"]["files"] == 4 * 15 and not (tmp_path / "take" / "videos").exists()
    from calibration.rig import read_rig

    rig = read_rig(tmp_path / "take" / "truth" / "rig.json")
    motion = read_body_json(tmp_path / "take" / "truth" / "body.json")
    truth = layout_points(BODY_25, motion.skeleton, motion_global_transforms(motion))
    kp = read_keypoints_dir(tmp_path / "take" / "keypoints", rig.names)
    assert set(kp) == set(rig.names) and all(k.layout is BODY_25 for k in kp.values())
    seen = []
    for cam in rig:
        for f in range(15):
            obs = kp[cam.name].people[f][0]
            ok = obs[:, 2] > 0
            seen.append(ok)
            np.testing.assert_allclose(obs[ok, :2], cam.project_world(truth[f][ok]), atol=1e-3)  # exact up to rounding
    seen = np.array(seen)
    # a walker in a ring: most keypoints seen, some hidden in every view (the far side of the body)
    assert 0.6 < seen.mean() < 0.95 and (~seen).any(axis=1).mean() > 0.5
    # with noise and drop-out: the kept fraction falls by the drop-out, the pixels scatter by the noise
    opts = SynthOptions(preset="walk4", size=(640, 480), seconds=0.5, keypoints=True, videos=False, keypoint_noise=2.0,
                        keypoint_dropout=0.2)
    s2 = synthesize(tmp_path / "noisy", opts, workers=1)
    assert s2["keypoints"]["kept_fraction"] == pytest.approx(0.8 * s2["keypoints"]["visible_fraction"], abs=0.03)
    kp2 = read_keypoints_dir(tmp_path / "noisy" / "keypoints", rig.names)
    d = []
    for cam in rig:
        for f in range(15):
            obs = kp2[cam.name].people[f][0]
            ok = obs[:, 2] > 0
            d.append(obs[ok, :2] - cam.project_world(truth[f][ok]))
    d = np.concatenate(d)
    assert np.std(d) == pytest.approx(2.0, rel=0.1) and abs(np.mean(d)) < 0.2


def test_synth_keypoints_needs_a_body():
    from capture.errors import InputError

    with pytest.raises(InputError, match="no body"):
        synthesize("unused", SynthOptions(preset="face-mono", keypoints=True))
    with pytest.raises(InputError, match="dropout"):
        synthesize("unused", SynthOptions(preset="walk4", keypoints=True, keypoint_dropout=1.0))
