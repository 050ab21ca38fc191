"""Board corner detection: accuracy on rendered boards, labelling, partial ChArUco, files, videos."""

from __future__ import annotations

import numpy as np
import pytest

import cv2

from calibration.board import parse_board_spec
from calibration.camera import Camera
from calibration.detect import (
    canonical_chessboard,
    check_seen,
    detect_corners,
    detect_images,
    detect_source,
    detect_video,
    list_images,
    natural_key,
)
from calibration.rotation import rodrigues_to_matrix, transform_points
from calibration.simulate import render_board
from capture.errors import CalibrationError, InputError

CAM = Camera("c", (480, 360), "opencv5", [420.0, 421.0, 241.3, 178.6, -0.08, 0.02, 0.0005, -0.0003, 0.0])


def _pose(board, r, dist=0.55, shift=(0.0, 0.0)):
    """rt_cam_board with the board centre ``dist`` ahead (plus ``shift``) and rotation ``r``."""
    C, R = board.pattern_size
    centre = np.array([(C - 1) / 2, (R - 1) / 2, 0.0]) * board.square_m
    Rm = rodrigues_to_matrix(np.asarray(r, dtype=float))
    t = np.array([shift[0], shift[1], dist]) - Rm @ centre
    return np.r_[r, t]


def _truth(board, rt):
    return CAM.project(transform_points(rt, board.object_points()))


@pytest.mark.parametrize("r", [(0.25, -0.3, 0.1), (-0.35, 0.2, 3.1), (0.1, 0.45, 1.4)])
def test_chessboard_corners_match_truth_in_canonical_order(r):
    """Rendered through a distorting lens, turned by ~0, 180 and 80 degrees: same labelling, within 0.15 px."""
    board = parse_board_spec("chessboard:9x6:0.03")
    rt = _pose(board, r)
    img = render_board(board, CAM, rt, px_per_square=40)
    c = detect_corners(img, board)
    assert c is not None
    err = np.linalg.norm(c - _truth(board, rt), axis=1)
    assert err.max() < 0.15 and err.mean() < 0.08, (err.max(), err.mean())


def test_canonical_chessboard_undoes_every_opencv_order():
    """The four row-major orders OpenCV may return map back to one labelling."""
    board = parse_board_spec("chessboard:9x6:0.03")
    rt = _pose(board, (0.2, -0.25, 0.3))
    img = render_board(board, CAM, rt, px_per_square=40)
    truth = _truth(board, rt)
    g = truth.reshape(6, 9, 2)
    for variant in (g, g[::-1], g[:, ::-1], g[::-1, ::-1]):
        out = canonical_chessboard(variant.reshape(-1, 2), board, img)
        np.testing.assert_allclose(out, truth, atol=1e-9)


def test_symmetric_chessboard_keeps_a_proper_labelling():
    """cols + rows even: 180-degree ambiguity remains, but the labelling is never mirrored."""
    board = parse_board_spec("chessboard:8x6:0.03")
    rt = _pose(board, (0.2, -0.25, 0.3))
    img = render_board(board, CAM, rt, px_per_square=40)
    truth = _truth(board, rt)
    c = detect_corners(img, board)
    ok = np.allclose(c, truth, atol=0.1) or np.allclose(c, truth[::-1], atol=0.1)
    assert ok


@pytest.mark.parametrize("inverted", [False, True])
def test_charuco_partial_view_gives_ids_in_place(inverted):
    """A ChArUco board half out of the image: the visible corners at their ids, the rest NaN."""
    spec = "charuco:6x5:0.04:0.03:DICT_4X4_50" + (":inverted" if inverted else "")
    board = parse_board_spec(spec)
    rt = _pose(board, (0.15, -0.2, 0.05), dist=0.45, shift=(0.2, 0.0))
    img = render_board(board, CAM, rt, px_per_square=48)
    c = detect_corners(img, board)
    assert c is not None
    truth = _truth(board, rt)
    found = np.isfinite(c[:, 0])
    assert 6 <= found.sum() < board.n_corners  # partial
    assert CAM.in_image(truth[found]).all()
    assert np.linalg.norm(c[found] - truth[found], axis=1).max() < 0.25


def test_inverted_print_needs_the_inverted_option():
    board_inv = parse_board_spec("charuco:6x5:0.04:0.03:DICT_4X4_50:inverted")
    rt = _pose(board_inv, (0.15, -0.2, 0.05), dist=0.6)
    img = render_board(board_inv, CAM, rt, px_per_square=48)
    assert detect_corners(img, "charuco:6x5:0.04:0.03:DICT_4X4_50") is None
    assert detect_corners(img, board_inv) is not None


def test_wrong_chessboard_size_is_not_found():
    board = parse_board_spec("chessboard:9x6:0.03")
    img = render_board(board, CAM, _pose(board, (0.2, -0.2, 0.1)), px_per_square=40)
    assert detect_corners(img, "chessboard:10x6:0.03") is None


def test_natural_order_and_globs(tmp_path):
    names = ["img10.png", "img2.png", "img1.png", "IMG3.png"]
    for n in names:
        cv2.imwrite(str(tmp_path / n), np.zeros((8, 8), np.uint8))
    got = [p.name for p in list_images(str(tmp_path / "*.png"))]
    assert got == ["img1.png", "img2.png", "IMG3.png", "img10.png"]
    assert [p.name for p in list_images(tmp_path)] == got  # a folder
    assert sorted(["a10", "a9", "a1"], key=natural_key) == ["a1", "a9", "a10"]
    with pytest.raises(InputError, match="camera 'left'.*no images match"):
        list_images(str(tmp_path / "nothing*.jpg"), camera="left")


def test_unreadable_and_mismatched_images_name_camera_and_file(tmp_path):
    board = parse_board_spec("chessboard:9x6:0.03")
    cv2.imwrite(str(tmp_path / "a1.png"), np.zeros((40, 50), np.uint8))
    (tmp_path / "a2.png").write_bytes(b"not an image")
    with pytest.raises(InputError, match=r"camera 'cam'.*a2\.png"):
        detect_images("cam", str(tmp_path / "a*.png"), board)
    cv2.imwrite(str(tmp_path / "a2.png"), np.zeros((41, 50), np.uint8))
    with pytest.raises(InputError, match=r"camera 'cam'.*a2\.png is 50x41.*50x40"):
        detect_images("cam", str(tmp_path / "a*.png"), board)


def test_images_every_and_frame_index(tmp_path):
    board = parse_board_spec("chessboard:9x6:0.03")
    blank = np.full((360, 480), 128, np.uint8)
    img = render_board(board, CAM, _pose(board, (0.2, -0.2, 0.1)), px_per_square=40)
    for i in range(5):
        cv2.imwrite(str(tmp_path / f"v{i}.png"), img if i in (0, 2, 3) else blank)
    res = detect_source("cam", str(tmp_path / "v*.png"), board)
    assert res.frames == [0, 2, 3] and res.n_images == 5 and res.image_size == (480, 360)
    res2 = detect_source("cam", str(tmp_path / "v*.png"), board, every=2)
    assert res2.frames == [0, 2] and res2.n_images == 3


def test_video_frames_are_numbered_after_the_offset(tmp_path):
    from capture.video import VideoWriter

    board = parse_board_spec("chessboard:9x6:0.03")
    path = tmp_path / "cam.mp4"
    w = VideoWriter(path, 10, size=(480, 360), crf=12)
    blank = np.full((360, 480, 3), 128, np.uint8)
    truths = {}
    for v in range(6):
        if v in (1, 4):
            rt = _pose(board, (0.2, -0.2 + 0.1 * v, 0.1))
            truths[v] = _truth(board, rt)
            w.write(cv2.cvtColor(render_board(board, CAM, rt, px_per_square=40), cv2.COLOR_GRAY2BGR))
        else:
            w.write(blank)
    w.close()
    res = detect_video("cam", path, board, offset=3)
    assert res.frames == [-2, 1] and res.n_images == 6
    for d in res.detections:
        assert np.linalg.norm(d.corners - truths[d.frame + 3], axis=1).max() < 0.3  # H.264 at crf 12
    assert detect_video("cam", path, board, every=2).frames == [4]


def test_never_seen_board_is_an_error_naming_the_camera(tmp_path):
    board = parse_board_spec("charuco:6x5:0.04:0.03:DICT_4X4_50")
    cv2.imwrite(str(tmp_path / "x.png"), np.full((60, 80), 200, np.uint8))
    res = detect_images("side", str(tmp_path / "x.png"), board)
    with pytest.raises(CalibrationError, match="camera 'side'.*:inverted"):
        check_seen([res], board)


def test_small_tilted_charuco_corners_are_re_refined():
    """A ChArUco board far away and tilted by ~45 degrees (squares of 10-20 px): OpenCV's own
    ChArUco refinement leaves corners 1-2.5 px off (RMS 0.65 px on these views); the re-refinement
    with a window scaled to the square size brings the RMS near 0.2 px."""
    board = parse_board_spec("charuco:8x6:0.12:0.09:DICT_4X4_50")
    rng = np.random.default_rng(3)
    errs = []
    for _ in range(12):
        r = rng.normal(size=3)
        r[:2] *= 0.8 / np.linalg.norm(r[:2])
        r[2] = rng.uniform(-0.4, 0.4)
        rt = _pose(board, r, dist=rng.uniform(2.6, 3.4), shift=rng.uniform(-0.3, 0.3, 2))
        img = render_board(board, CAM, rt, px_per_square=48).astype(float)
        img = np.clip(img + rng.normal(0, 1.0, img.shape), 0, 255).astype(np.uint8)
        c = detect_corners(img, board)
        assert c is not None
        m = np.isfinite(c[:, 0])
        errs.append(np.linalg.norm(c[m] - _truth(board, rt)[m], axis=1))
    e = np.concatenate(errs)
    assert e.size > 300
    assert np.sqrt(np.mean(e**2)) < 0.3 and e.max() < 1.5, (np.sqrt(np.mean(e**2)), e.max())
