import subprocess
import sys

import pytest

from markerless import __version__
from markerless.cli import cli

SUBCOMMANDS = ["calibrate", "sync", "detect", "track", "retarget", "run", "batch", "synth", "eval", "demo"]


def _run(*args):
    return subprocess.run([sys.executable, "-m", "markerless", *args], capture_output=True, text=True, timeout=120)


def test_help_lists_every_subcommand():
    r = _run("--help")
    assert r.returncode == 0, r.stderr
    for name in SUBCOMMANDS:
        assert f"\n  {name} " in r.stdout, name
    assert "faces" in _run("detect", "--help").stdout
    t = _run("track", "--help").stdout
    assert "face" in t and "body" in t


def test_help_imports_no_heavy_module():
    code = (
        "import sys; from markerless.cli import main\n"
        "try:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
        "heavy = [m for m in ('torch', 'cv2', 'mrcal', 'av', 'kornia', 'casadi', 'scipy', 'numpy') if m in sys.modules]\n"
        "print('HEAVY=' + ','.join(heavy))"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "HEAVY=", r.stdout


def test_version():
    r = _run("--version")
    assert r.returncode == 0 and __version__ in r.stdout


@pytest.mark.parametrize("args", [["batch"], ["run", "TAKE"], ["eval", "A", "B"]])
def test_unbuilt_commands_say_so_and_exit_2(args):
    r = _run(*args)
    assert r.returncode == 2
    assert "not built yet" in r.stderr
    assert "Traceback" not in r.stderr


def test_user_error_is_one_line_exit_2(tmp_path):
    # a take folder without take.json or videos: a MarkerlessError, not a traceback
    r = _run("sync", str(tmp_path))
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert r.stderr.startswith("markerless: error: ")
    assert "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_usage_error_exit_2():
    r = _run("sync")
    assert r.returncode == 2 and "Usage" in r.stderr


def test_verbosity_options_parse():
    from click.testing import CliRunner

    res = CliRunner().invoke(cli, ["-vv", "-q", "--help"])
    assert res.exit_code == 0


def test_detect_faces_prints_boxes_and_json(tmp_path):
    import json

    import cv2
    import numpy as np
    from skimage import data

    img = tmp_path / "astronaut.png"
    cv2.imwrite(str(img), np.ascontiguousarray(data.astronaut()[:, :, ::-1]))
    flat = tmp_path / "flat.png"
    cv2.imwrite(str(flat), np.full((120, 160), 128, np.uint8))
    r = _run("detect", "faces", str(img), str(flat), "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert [o["source"] for o in out] == [str(img), str(flat)]
    assert [o["frame"] for o in out] == [0, 0]
    assert out[1]["detections"] == []
    dets = out[0]["detections"]
    assert dets and all(set(d) == {"box", "score"} and len(d["box"]) == 4 for d in dets)
    assert [d["score"] for d in dets] == sorted((d["score"] for d in dets), reverse=True)
    text = _run("detect", "faces", str(img))
    assert text.returncode == 0 and f"{img}: {len(dets)} face" in text.stdout
    # the default (the first-stage cascade, the windows near its hits verified), --scan grid
    # (stride-2 grid, refined) and --every-window find the astronaut's face (box 175.6, 62.2,
    # 114.7 px); the grid and every window the same window with the same score to float32 rounding
    every = json.loads(_run("detect", "faces", str(img), "--json", "--every-window").stdout)[0]["detections"]
    grid = json.loads(_run("detect", "faces", str(img), "--json", "--scan", "grid").stdout)[0]["detections"]
    for found in (dets, every, grid):
        assert any(np.allclose(d["box"], [175.6, 62.2, 114.7, 114.7], atol=15) for d in found), found
    assert np.allclose(grid[0]["box"], every[0]["box"]) and abs(grid[0]["score"] - every[0]["score"]) < 1e-3
    assert abs(dets[0]["score"] - every[0]["score"]) < 0.5  # the region's resampling phase, under a pixel


def test_detect_faces_follows_faces_in_video_unless_no_track(tmp_path, fade_face):
    """A face that fades into noise after two frames: followed by default (marked tracked) while
    its best window stays within TRACK_MARGIN of the threshold; --no-track gives every frame alone."""
    import json

    import cv2
    import numpy as np
    from click.testing import CliRunner

    from capture.video import VideoReader, VideoWriter
    from tracking.face.detection.detect import DEFAULT_ANGLES, box_iou, candidates
    from tracking.face.detection.follow import TRACK_MARGIN
    from tracking.face.detection.modelfile import load_default

    video = tmp_path / "fade.mp4"
    with VideoWriter(video, 10, (200, 150)) as vw:
        for img in fade_face((0.0, 0.0, 0.3, 0.4, 0.45, 0.5, 0.55, 0.8)):
            vw.write(cv2.cvtColor(np.clip(img * 255, 0, 255).astype(np.uint8), cv2.COLOR_GRAY2BGR))
    truth = np.array([[100.0, 50.0, 60.0, 60.0]])
    model = load_default()
    with VideoReader(video) as reader:  # the face's best score in each decoded frame
        best = []
        for frame in reader:
            b, s = candidates(frame, model, -np.inf, angles=DEFAULT_ANGLES)
            best.append(float(s[box_iou(b, truth)[:, 0] >= 0.6].max()))
    best = np.array(best)
    assert best[2] < best[1] - 0.1, best  # the blend lowers the face's score
    thr = min(best[:2]) - 0.05  # the two unblended frames reach it, the others not
    assert np.all(best[2:] < thr), best

    def found(args):
        r = CliRunner().invoke(cli, ["detect", "faces", str(video), "--json", "--threshold", f"{thr:.6f}", *args])
        assert r.exit_code == 0, r.output
        out = json.loads(r.output)
        assert [o["frame"] for o in out] == list(range(8))
        return [[d for d in o["detections"] if box_iou(np.array([d["box"]]), truth)[0, 0] >= 0.6] for o in out]

    alone, followed = found(["--no-track"]), found([])
    assert [bool(d) for d in alone] == [True, True] + [False] * 6
    assert not any("tracked" in d for f in alone for d in f)
    kept = [True, True] + list(np.cumprod(best[2:] >= thr - TRACK_MARGIN).astype(bool))
    assert [bool(d) for d in followed] == kept
    assert 3 <= sum(kept) < 8, best  # the test follows the face some frames, and loses it
    assert all(d[0].get("tracked") is True for d in followed[2:] if d)


def test_detect_faces_bad_input_exits_2(tmp_path):
    bad = tmp_path / "broken.jpg"
    bad.write_bytes(b"not a jpeg")
    r = _run("detect", "faces", str(bad))
    assert r.returncode == 2 and "broken.jpg" in r.stderr and "Traceback" not in r.stderr
    r = _run("detect", "faces", str(tmp_path / "missing.png"))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    model = tmp_path / "model.npz"
    model.write_bytes(b"junk")
    r = _run("detect", "faces", "--model", str(model), str(bad))
    assert r.returncode == 2 and "model.npz" in r.stderr


def test_train_eigenfaces_help_names_the_evaluation_split():
    r = _run("train-eigenfaces", "--help")
    assert r.returncode == 0 and "70-99" in r.stdout


def test_train_eigenfaces_passes_its_options_to_the_training(monkeypatch, tmp_path):
    from click.testing import CliRunner

    import markerless.faces_training as ft
    import markerless.first_stage_training as fst
    from markerless.cli import cli

    got = {}

    def fake(output, **kw):
        got.update(kw, output=output)
        return {"path": output, "n_components": 3, "n_laplacian_components": 0, "n_training_faces": 9,
                "threshold": 0.5, "lfw_evaluation": {"auc": 0.9}}

    def fake_first_stage(output, model, **kw):
        got.update(first_stage_output=str(output), first_stage_model=model)
        return {"path": str(output), "stages": [{}, {}], "positives": 5}

    monkeypatch.setattr(ft, "train_default_model", fake)
    monkeypatch.setattr(fst, "train_first_stage", fake_first_stage)
    out = str(tmp_path / "m.npz")
    res = CliRunner().invoke(cli, ["train-eigenfaces", "-o", out, "--dark-takes", "3", "--calibration-takes", "7",
                                   "--false-positives", "0.025", "--components", "3", "--laplacian-components", "0",
                                   "--no-first-stage"])
    assert res.exit_code == 0, res.output
    assert got["output"] == out and got["n_dark_takes"] == 3 and got["n_calibration_takes"] == 7
    assert got["false_positives_per_frame"] == 0.025 and got["n_components"] == 3 and got["verifier"] is True
    assert "first_stage_output" not in got
    # --first-stage-only trains the cascade of the model already there, written beside it
    import shutil

    from tracking.face.detection.modelfile import DEFAULT_MODEL_PATH

    shutil.copy(DEFAULT_MODEL_PATH, out)
    res = CliRunner().invoke(cli, ["train-eigenfaces", "-o", out, "--first-stage-only"])
    assert res.exit_code == 0, res.output
    assert got["first_stage_output"] == str(tmp_path / "m_first_stage.xml") and got["first_stage_model"] is not None
    res = CliRunner().invoke(cli, ["train-eigenfaces", "--false-positives", "-1"])
    assert res.exit_code == 2 and "--false-positives" in res.output
    assert got["n_calibration_takes"] == 7  # the bad call trained nothing
