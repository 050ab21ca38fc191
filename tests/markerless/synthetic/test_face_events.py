"""Face take events: the light switching, the card covering the face, the head leaving the view."""

from __future__ import annotations

import numpy as np
import pytest

from capture.errors import InputError
from markerless.synthetic.face import face_performance
from markerless.synthetic.face_events import AWAY_OFFSET_M, face_events, frame_set, occluder, switch_lighting
from markerless.synthetic.presets import parse_frames
from markerless.synthetic.scene import lighting_sequence
from markerless.synthetic.virtual_rig import stereo_rig


def test_frames_are_checked_against_the_take():
    assert frame_set((3, 4), 10, "cover") == frozenset({3, 4, 5, 6})
    assert frame_set(None, 10, "cover") == frozenset()
    for bad in ((8, 4), (-1, 2), (2, 0)):
        with pytest.raises(InputError, match="--cover"):
            frame_set(bad, 10, "cover")
    assert parse_frames("30:10", "cover") == (30, 10)
    with pytest.raises(InputError, match="START:COUNT"):
        parse_frames("30-10", "away")
    with pytest.raises(InputError, match="overlap"):
        face_events(30, 30.0, cover=(5, 5), away=(8, 3))
    with pytest.raises(InputError, match="light-change"):
        face_events(30, 30.0, light_change_s=2.0)


def test_the_light_switches_sides_and_dims_from_its_frame():
    lights = lighting_sequence(20, 30.0, 1)
    out = switch_lighting(lights, 8)
    assert out[:8] == lights[:8]
    for a, b in zip(lights[8:], out[8:]):
        assert b.light_dir_world == (-a.light_dir_world[0], a.light_dir_world[1], a.light_dir_world[2])
        assert b.ambient == pytest.approx(a.ambient * 2 / 3) and b.diffuse == pytest.approx(a.diffuse * 2 / 3)


def test_the_card_covers_the_face_in_both_cameras_and_the_truth_says_what_happened():
    rig = stereo_rig((320, 240), baseline_m=0.12, seed=0, distance_m=0.7, height_m=1.5)
    perf = face_performance(12, 30.0, 0, pivot_m=(0.0, 1.45, 0.0))
    ev = face_events(12, 30.0, 0.2, cover=(2, 3), away=(7, 2))
    meshes = ev.head(perf, 3, rig)
    card = [m for m in meshes if m.name == "occluder"]
    assert len(card) == 1
    face = [m for m in meshes if m.name == "face"][0]
    for cam in rig.cameras:
        quad = cam.project_world(card[0].vertices)
        pts = cam.project_world(face.vertices)
        lo, hi = quad.min(axis=0), quad.max(axis=0)
        assert np.all((pts >= lo) & (pts <= hi))  # every face vertex is behind the card's outline
        assert np.all(cam.to_camera(card[0].vertices)[:, 2] < cam.to_camera(face.vertices)[:, 2].min())
    away = [m for m in ev.head(perf, 7, rig) if m.name == "face"][0]
    assert np.allclose(away.vertices, perf.meshes(7)[0].vertices + AWAY_OFFSET_M)
    assert not any(np.all(cam.in_image(cam.project_world(away.vertices))) for cam in rig.cameras)
    truth = ev.truth(perf.track())
    assert truth.info["covered_frames"] == [2, 3, 4] and truth.info["away_frames"] == [7, 8]
    assert truth.info["light_change_frame"] == 6
    assert truth.tracked.tolist() == [f not in (7, 8) for f in range(12)]
    with pytest.raises(InputError):
        occluder(np.zeros(3), np.zeros(3))


def test_all_units_animates_every_tracked_unit_and_face_distance_brings_the_head_closer():
    from markerless.synthetic.face import ANIMATED_AUS
    from markerless.synthetic.presets import SynthOptions, scene_plan
    from tracking.face.candide import TRACKED_AUS

    def moving(track):
        return {n for k, n in enumerate(track.au_names) if np.ptp(track.au[:, k]) >= 0.05}

    base = scene_plan(SynthOptions("face-stereo", seed=4, seconds=5.0))
    assert moving(base.face_track) == set(ANIMATED_AUS) < set(TRACKED_AUS)
    every = scene_plan(SynthOptions("face-stereo", seed=4, seconds=5.0, all_units=True))
    assert moving(every.face_track) == set(TRACKED_AUS)
    near = scene_plan(SynthOptions("face-mono", seed=4, face_distance=0.55))
    far = scene_plan(SynthOptions("face-mono", seed=4))
    # the head's pose in the camera is the same; only the camera moved 0.15 m nearer along its axis
    d_near = np.linalg.norm(near.face_track.translation_m[0] - near.rig.cameras[0].center_world)
    d_far = np.linalg.norm(far.face_track.translation_m[0] - far.rig.cameras[0].center_world)
    assert d_far - d_near == pytest.approx(0.15, abs=0.01)
    for bad in (SynthOptions("face-mono", face_distance=0.1), SynthOptions("walk4", all_units=True)):
        with pytest.raises(InputError, match="face-distance|face presets"):
            scene_plan(bad)
