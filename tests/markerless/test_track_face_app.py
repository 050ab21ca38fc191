"""``markerless track face``: a small synthetic take end to end, the covered frames, stills, bad input."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from markerless.synthetic.presets import SynthOptions, synthesize


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "markerless", *map(str, args)], capture_output=True, text=True, timeout=600, cwd=cwd)


def _main(capsys, *args) -> tuple[int, str]:
    """The console script's entry point in this process (exit status, stderr): cheaper than a subprocess."""
    from markerless.cli import main

    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        main([str(a) for a in args])
    return e.value.code, capsys.readouterr().err


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    """A 1.5 s face-mono take at 320 x 240 whose face a card covers for frames 15-22."""
    out = tmp_path_factory.mktemp("face") / "take"
    synthesize(out, SynthOptions("face-mono", seed=5, seconds=1.5, cover=(15, 8)), workers=2)
    return out


@pytest.fixture(scope="module")
def tracked(take, tmp_path_factory):
    out = tmp_path_factory.mktemp("faceout")
    r = _cli("track", "face", take, "--rig", take / "truth" / "rig.json", "-o", out / "face.json", "--vertices-px",
             "--overlay", out / "overlay.mp4")
    assert r.returncode == 0, r.stderr
    return out, r


def test_tracks_the_take_and_loses_it_only_while_covered(take, tracked):
    from tracking.body.quaternion import quat_to_matrix
    from tracking.face.facefile import read_face_json

    out, _ = tracked
    doc = json.loads((out / "face.json").read_text())
    truth = read_face_json(take / "truth" / "face.json")
    assert doc["au_names"] == list(truth.au_names) and len(doc["frames"]) == truth.n_frames
    flags = [f["tracked"] for f in doc["frames"]]
    covered = truth.info["covered_frames"]
    assert not any(flags[f] for f in covered)
    assert all(flags[:15])
    back = next(f for f in range(23, len(flags)) if flags[f])
    assert back - 23 < 5  # tracking is back within 5 frames of the face returning
    track = read_face_json(out / "face.json")
    ok = track.tracked & truth.tracked
    R1, R2 = quat_to_matrix(track.rotation_xyzw[ok]), quat_to_matrix(truth.rotation_xyzw[ok])
    err = np.degrees(np.arccos(np.clip((np.einsum("fij,fij->f", R1, R2) - 1) / 2, -1, 1)))
    assert np.median(err) < 8.0  # a 45-px face in one camera: the pose is found, not yet its last degree
    f0 = next(f for f in doc["frames"] if f["tracked"])
    px = np.array(f0["vertices_px"]["cam0"])
    assert px.shape == (113, 2) and np.all(np.isfinite(px))
    assert 0.0 <= f0["confidence"] <= 1.0


def test_overlay_video_shows_every_frame(take, tracked):
    from capture.video import probe

    out, _ = tracked
    info = probe(out / "overlay.mp4")
    assert info.n_frames == 45 and info.width == 320


@pytest.mark.parametrize("case", ["no_camera", "rig_lacks_camera", "past_end", "start_past_end", "nan_rig", "unreadable",
                                  "no_overlay_folder"])
def test_bad_input_exits_2_and_writes_nothing(take, tmp_path, capsys, case):
    out = tmp_path / "face.json"
    rig = take / "truth" / "rig.json"
    if case == "no_camera":
        args = [take, "--rig", rig, "--cameras", "cam9"]
        expect = "cam9"
    elif case == "rig_lacks_camera":
        doc = json.loads(rig.read_text())
        doc["cameras"][0]["name"] = "left"
        bad = tmp_path / "rig.json"
        bad.write_text(json.dumps(doc))
        args = [take, "--rig", bad, "--cameras", "cam0"]
        expect = "'cam0' of the take is not in the rig"
    elif case == "past_end":
        args = [take, "--rig", rig, "--end", "1000"]
        expect = "--end 1000 is past the end"
    elif case == "start_past_end":
        args = [take, "--rig", rig, "--start", "45"]
        expect = "--start 45 is past the end"
    elif case == "nan_rig":
        doc = json.loads(rig.read_text())
        doc["cameras"][0]["intrinsics"][0] = float("nan")
        bad = tmp_path / "rig.json"
        bad.write_text(json.dumps(doc))
        args = [take, "--rig", bad]
        expect = "rig.json"
    elif case == "no_overlay_folder":
        rc, err = _main(capsys, "track", "face", take, "--rig", rig, "-o", out, "--overlay", tmp_path / "nowhere" / "ov.mp4")
        assert rc == 2 and "nowhere" in err and len(err.strip().splitlines()) == 1
        assert not out.exists()
        return
    else:
        bad = tmp_path / "photo.png"
        bad.write_bytes(b"\x89PNG\r\n\x1a\n" + b"not really" * 10)
        args = [bad]
        expect = "photo.png"
    rc, err = _main(capsys, "track", "face", *args, "-o", out, "--overlay", tmp_path / "ov.mp4")
    assert rc == 2, err
    assert expect in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert not out.exists() and not (tmp_path / "ov.mp4").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".face.json")]


def test_a_still_without_a_face_is_written_untracked(tmp_path):
    import cv2

    img = np.full((240, 320, 3), 128, np.uint8)
    cv2.rectangle(img, (40, 40), (120, 200), (30, 90, 160), -1)
    cv2.imwrite(str(tmp_path / "wall.png"), img)
    r = _cli("track", "face", tmp_path / "wall.png", "-o", tmp_path / "face.json")
    assert r.returncode == 0, r.stderr
    doc = json.loads((tmp_path / "face.json").read_text())
    assert [f["tracked"] for f in doc["frames"]] == [False]
    assert "no face was found" in r.stderr and "guessed" in r.stderr


def test_the_astronaut_photo_is_tracked_with_a_guessed_camera(tmp_path):
    import cv2
    import skimage.data

    cv2.imwrite(str(tmp_path / "astronaut.png"), skimage.data.astronaut()[:, :, ::-1])
    r = _cli("track", "face", tmp_path / "astronaut.png", "-o", tmp_path / "face.json", "--overlay", tmp_path / "ov.png",
             "--vertices-px", "--json")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["tracked"] == 1 and summary["camera_guessed"]
    doc = json.loads((tmp_path / "face.json").read_text())
    px = np.array(doc["frames"][0]["vertices_px"]["astronaut"])
    # the pupils' midpoint lands between her eyes (hand-placed: the eye corners at x 192-259, y 101-103)
    mid = px[[67, 68, 71, 72, 69, 70, 73, 74]].mean(axis=0)
    assert 215 < mid[0] < 236 and 95 < mid[1] < 110
    assert doc["camera_guessed"] is True and math.isfinite(doc["frames"][0]["translation_m"][2])
    assert cv2.imread(str(tmp_path / "ov.png")).shape == (512, 512, 3)


def test_one_video_without_a_rig_gets_a_guessed_camera_and_the_range_asked(take, tmp_path):
    """A bare video: the camera is guessed and said so; frames outside --start/--end are untracked."""
    r = _cli("track", "face", take / "videos" / "cam0.mp4", "--start", "2", "--end", "8", "-o", tmp_path / "face.json",
             "--vertices-px", "--json")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["camera_guessed"] and summary["frame_range"] == [2, 8] and summary["cameras"] == ["cam0"]
    assert any("guessed" in w for w in summary["warnings"])
    doc = json.loads((tmp_path / "face.json").read_text())
    assert len(doc["frames"]) == 8 and doc["camera_guessed"] is True
    assert any("guessed" in w for w in doc["warnings"])
    flags = [f["tracked"] for f in doc["frames"]]
    assert flags[:2] == [False, False] and sum(flags[2:]) >= 5
    # the guessed camera sits at the world origin looking down +Z: the face is in front of it
    f = next(f for f in doc["frames"] if f["tracked"])
    assert 0.3 < f["translation_m"][2] < 1.5
    px = np.array(f["vertices_px"]["cam0"])
    assert px.shape == (113, 2) and np.all((px > 0) & (px < [320, 240]))


def test_stereo_overlay_puts_the_cameras_side_by_side(tmp_path):
    """A tiny two-camera take (the face too small to find is fine here): one overlay picture of both views."""
    from capture.video import probe

    stereo = tmp_path / "stereo"
    synthesize(stereo, SynthOptions("face-stereo", seed=9, size=(160, 120), seconds=0.2), workers=1)
    r = _cli("track", "face", stereo, "--rig", stereo / "truth" / "rig.json", "-o", tmp_path / "face.json",
             "--overlay", tmp_path / "ov.mp4", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["cameras"] == ["cam0", "cam1"]
    info = probe(tmp_path / "ov.mp4")
    assert (info.width, info.height, info.n_frames) == (320, 120, 6)
    doc = json.loads((tmp_path / "face.json").read_text())
    assert doc["cameras"] == ["cam0", "cam1"] and len(doc["frames"]) == 6
