"""``calibrate()`` end to end on rendered board images and videos: outputs, world frame, takes,
and the bad inputs that must fail with a message and no rig.json."""

from __future__ import annotations

import json

import cv2
import mrcal
import numpy as np
import pytest

from calibration import simulate as sim
from calibration.calibrate import calibrate
from calibration.exchange import read_cameramodel, read_opencv_yaml
from calibration.rig import read_rig
from calibration.rotation import compose_rt, transform_points
from capture.errors import CalibrationError, InputError, MarkerlessError

BOARD = "chessboard:9x6:0.04"
SIZE = (480, 360)


@pytest.fixture(scope="module")
def scene():
    """A stereo rig (truth), 14 board poses both cameras see, and their rendered images."""
    cams = sim.stereo_rig(model="opencv5", image_size=SIZE, focal_px=400.0, baseline_m=0.25)
    rng = np.random.default_rng(11)
    poses = sim.board_poses(BOARD, cams, 14, rng, min_cameras=2, distance_m=(0.45, 0.9), max_tilt_deg=45, margin_px=12)
    images = {c.name: [sim.render_board(BOARD, c, compose_rt(c.rt_cam_world, p), px_per_square=40) for p in poses] for c in cams}
    return cams, poses, images


def _write(folder, name, imgs):
    folder.mkdir(parents=True, exist_ok=True)
    for i, img in enumerate(imgs):
        cv2.imwrite(str(folder / f"{name}{i + 1}.png"), img)
    return str(folder / f"{name}*.png")


def test_stereo_images_end_to_end(scene, tmp_path):
    cams, poses, images = scene
    src = {"left": _write(tmp_path / "in", "left", images["cam0"]), "right": _write(tmp_path / "in", "right", images["cam1"])}
    out = tmp_path / "out" / "rig.json"
    summary = calibrate(BOARD, src, out, model="opencv5", progress=False, report_dir=tmp_path / "report")
    json.dumps(summary, allow_nan=False)  # JSON-ready
    rig = read_rig(out)
    assert rig.names == ("left", "right") and all(c.model == "opencv5" for c in rig)
    for cam, truth, s in zip(rig, cams, summary["cameras"]):
        assert cam.info["views"] == 14 == s["views"]
        assert cam.info["points"] + cam.info["outliers"] == 14 * 54
        assert cam.info["rms_px"] < 0.2 and cam.info["rms_px"] == pytest.approx(s["rms_px"])
        assert abs(cam.intrinsics[0] / truth.intrinsics[0] - 1) < 0.005
        assert np.abs(cam.intrinsics[2:4] - truth.intrinsics[2:4]).max() < 3.0
        assert s["uncertainty_px"]["centre_px"] > 0
    block = rig.info["calibration"]
    assert block["board"] == BOARD and block["model"] == "opencv5" and block["date"]
    assert block["pairs"][0]["cameras"] == ["left", "right"]
    assert block["pairs"][0]["baseline_m"] == pytest.approx(0.25, rel=0.01)
    assert np.allclose(rig[0].rt_cam_world, 0)  # world = camera 0
    # exports: mrcal models with the optimisation inputs, and OpenCV YAML
    for cam in rig:
        m = mrcal.cameramodel(str(out.parent / f"{cam.name}.cameramodel"))
        assert m.optimization_inputs() is not None
        back = read_cameramodel(out.parent / f"{cam.name}.cameramodel")
        assert back.name == cam.name
        np.testing.assert_allclose(back.intrinsics, cam.intrinsics, rtol=1e-8)
        np.testing.assert_allclose(back.rt_cam_world, cam.rt_cam_world, atol=1e-8)
    yrig = read_opencv_yaml(out.parent / "rig.opencv.yaml")
    np.testing.assert_allclose(yrig["right"].intrinsics, rig["right"].intrinsics)
    pngs = sorted(p.name for p in (tmp_path / "report").iterdir())
    assert pngs == sorted(f"{k}_{n}.png" for k in ("coverage", "residuals", "uncertainty") for n in ("left", "right"))
    assert all(cv2.imread(str(tmp_path / "report" / p)) is not None for p in pngs)
    assert sorted(p.name for p in out.parent.iterdir()) == sorted(["left.cameramodel", "right.cameramodel", "rig.json", "rig.opencv.yaml"])


def test_world_on_the_board(scene, tmp_path):
    """world_from_board=F: the board of frame F lies in the world's Y=0 plane, cameras above it."""
    cams, poses, images = scene
    src = {"a": _write(tmp_path, "a", images["cam0"]), "b": _write(tmp_path, "b", images["cam1"])}
    f = 5
    calibrate(BOARD, src, tmp_path / "rig.json", model="opencv5", world_from_board=f, progress=False)
    rig = read_rig(tmp_path / "rig.json")
    from calibration.board import parse_board_spec

    obj = parse_board_spec(BOARD).object_points()
    world = np.stack([obj[:, 0], -obj[:, 2], obj[:, 1]], axis=1)  # (x_b, -z_b, y_b)
    for cam, truth in zip(rig, cams):
        q = cam.project_world(world)
        q_true = truth.project(transform_points(compose_rt(truth.rt_cam_world, poses[f]), obj))
        assert np.abs(q - q_true).max() < 1.0
        assert cam.center_world[1] > 0.2  # in front of the printed face: "up"
    assert "frame 5" in rig.info["calibration"]["world"]
    with pytest.raises(CalibrationError, match="frame 99"):
        calibrate(BOARD, src, tmp_path / "rig2.json", world_from_board=99, progress=False)
    assert not (tmp_path / "rig2.json").exists()


def test_take_with_board_videos_and_frame_offsets(scene, tmp_path):
    """Board videos of a take: camera b's video starts 2 frames later (offset 2)."""
    from capture.take import Take
    from capture.video import VideoWriter

    cams, poses, images = scene
    calib = tmp_path / "calib"
    calib.mkdir()
    blank = np.full(SIZE[::-1] + (3,), 128, np.uint8)
    for name, imgs, lead in (("a", images["cam0"], 0), ("b", images["cam1"], 2)):
        w = VideoWriter(calib / f"{name}.mp4", 10, size=SIZE, crf=10)
        for _ in range(lead):
            w.write(blank)
        for img in imgs:
            w.write(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
        w.close()
    take = Take(tmp_path, 10.0, ("a", "b"), {}, {"a": 0, "b": 2}, BOARD, {"a": calib / "a.mp4", "b": calib / "b.mp4"})
    s = calibrate(None, take, tmp_path / "rig.json", model="opencv5", progress=False)
    assert [c["views"] for c in s["cameras"]] == [14, 14]
    assert max(c["rms_px"] for c in s["cameras"]) < 0.35  # H.264 at crf 10
    assert s["pairs"][0]["baseline_m"] == pytest.approx(0.25, rel=0.02)
    bad = Take(tmp_path, 10.0, ("a", "b"), {}, {"a": 0, "b": 0}, BOARD, {"a": calib / "a.mp4"})
    with pytest.raises(CalibrationError, match="'b'.*no board video"):
        calibrate(None, bad, tmp_path / "rig3.json", progress=False)


def _fails(tmp_path, board, src, match, exc=MarkerlessError):
    out = tmp_path / "out" / "rig.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text("previous")
    with pytest.raises(exc, match=match) as e:
        calibrate(board, src, out, progress=False)
    assert e.value.exit_code == 2
    assert out.read_text() == "previous"  # untouched
    assert sorted(p.name for p in out.parent.iterdir()) == ["rig.json"]  # nothing else written
    return e.value


def test_wrong_board_size_names_the_cameras(scene, tmp_path):
    _, _, images = scene
    src = {"left": _write(tmp_path, "left", images["cam0"][:4]), "right": _write(tmp_path, "right", images["cam1"][:4])}
    _fails(tmp_path, "chessboard:10x7:0.04", src, r"never found in camera 'left'.*camera 'right'.*check the board size", CalibrationError)


def test_unreadable_image_names_camera_and_file(scene, tmp_path):
    _, _, images = scene
    src = {"left": _write(tmp_path, "left", images["cam0"][:4]), "right": _write(tmp_path, "right", images["cam1"][:4])}
    (tmp_path / "right5.png").write_bytes(b"\x89PNG broken")
    _fails(tmp_path, BOARD, src, r"camera 'right'.*right5\.png", InputError)


def test_mismatched_image_sizes_name_camera_and_sizes(scene, tmp_path):
    _, _, images = scene
    src = {"left": _write(tmp_path, "left", images["cam0"][:4]), "right": _write(tmp_path, "right", images["cam1"][:4])}
    cv2.imwrite(str(tmp_path / "right5.png"), cv2.resize(images["cam1"][4], (320, 240)))
    _fails(tmp_path, BOARD, src, r"camera 'right'.*right5\.png is 320x240.*480x360", InputError)


def test_camera_with_no_shared_views_is_named(scene, tmp_path):
    _, _, images = scene
    blank = np.full(SIZE[::-1], 128, np.uint8)
    left = images["cam0"][:7] + [blank] * 7
    right = [blank] * 7 + images["cam1"][7:]
    src = {"left": _write(tmp_path, "left", left), "right": _write(tmp_path, "right", right)}
    _fails(tmp_path, BOARD, src, r"'right'.*share no frame.*'left'", CalibrationError)


def test_bad_arguments(tmp_path):
    with pytest.raises(InputError, match="no cameras"):
        calibrate(BOARD, {}, tmp_path / "rig.json", progress=False)
    with pytest.raises(InputError, match="board spec"):
        calibrate("chessboard:9", {"a": "x*.png"}, tmp_path / "rig.json", progress=False)
    with pytest.raises(InputError, match="camera 'a'.*no images match"):
        calibrate(BOARD, {"a": str(tmp_path / "x*.png")}, tmp_path / "rig.json", progress=False)
    with pytest.raises(InputError, match="unknown lens model"):
        calibrate(BOARD, {"a": "x*.png"}, tmp_path / "rig.json", model="fisheye9", progress=False)
    assert not (tmp_path / "rig.json").exists()
