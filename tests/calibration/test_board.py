"""Board spec strings, corner positions and printed textures (checked against OpenCV's detectors)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from calibration.board import BOARD_SPEC_EXAMPLES, BoardSpec, parse_board_spec
from capture.errors import InputError


def test_parse_chessboard_and_charuco():
    b = parse_board_spec("chessboard:9x6:0.035")
    assert (b.kind, b.cols, b.rows, b.square_m) == ("chessboard", 9, 6, 0.035)
    assert b.pattern_size == (9, 6) and b.n_corners == 54 and b.squares == (10, 7)
    c = parse_board_spec("charuco:5x7:0.04:0.03:4x4_50:legacy:inverted")
    assert (c.kind, c.cols, c.rows, c.marker_m, c.dictionary) == ("charuco", 5, 7, 0.03, "DICT_4X4_50")
    assert c.legacy and c.inverted
    assert c.pattern_size == (4, 6) and c.n_corners == 24 and c.squares == (5, 7)
    assert c.spec == "charuco:5x7:0.04:0.03:DICT_4X4_50:legacy:inverted"
    assert parse_board_spec(c) is c


@pytest.mark.parametrize(
    "bad",
    [
        "chessboard:9:0.035",
        "chessboard:9x6",
        "chessboard:9x6:abc",
        "chessboard:9x6:-0.03",
        "chessboard:1x6:0.03",
        "chessboard:9x6:0.03:extra",
        "charuco:5x7:0.04:0.05:DICT_4X4_50",
        "charuco:5x7:0.04:0.03:DICT_NOPE",
        "charuco:5x7:0.04:0.03",
        "charuco:5x7:0.04:0.03:DICT_4X4_50:shiny",
        "charuco:20x20:0.04:0.03:DICT_4X4_50",
        "circles:4x11:0.02",
        "",
        None,
    ],
)
def test_invalid_specs_name_a_valid_example(bad):
    with pytest.raises(InputError) as e:
        parse_board_spec(bad)
    assert BOARD_SPEC_EXAMPLES[0] in str(e.value) and BOARD_SPEC_EXAMPLES[1] in str(e.value)


@settings(max_examples=60, deadline=None)
@given(
    kind=st.sampled_from(["chessboard", "charuco"]),
    cols=st.integers(3, 12),
    rows=st.integers(3, 12),
    square=st.floats(0.005, 0.3),
    ratio=st.floats(0.3, 0.9),
    legacy=st.booleans(),
    inverted=st.booleans(),
)
def test_spec_round_trip(kind, cols, rows, square, ratio, legacy, inverted):
    if kind == "chessboard":
        b = BoardSpec("chessboard", cols, rows, square)
    else:
        b = BoardSpec("charuco", cols, rows, square, square * ratio, "DICT_6X6_250", legacy, inverted)
    again = parse_board_spec(b.spec)
    assert again.spec == b.spec
    assert again.kind == b.kind and (again.cols, again.rows) == (b.cols, b.rows)
    assert again.square_m == pytest.approx(b.square_m, rel=1e-5)
    pts = b.object_points()
    assert pts.shape == (b.n_corners, 3)
    # row-major: corner k = j * C + i at (i s, j s, 0)
    C = b.corners_per_row
    k = np.arange(b.n_corners)
    np.testing.assert_allclose(pts[:, 0], (k % C) * b.square_m)
    np.testing.assert_allclose(pts[:, 1], (k // C) * b.square_m)
    assert np.all(pts[:, 2] == 0)


@pytest.mark.parametrize("spec", ["charuco:5x7:0.04:0.03:DICT_4X4_50", "charuco:6x8:0.05:0.035:DICT_5X5_100:legacy"])
def test_charuco_object_points_are_opencv_corners_shifted_to_corner_0(spec):
    b = parse_board_spec(spec)
    cv = b.cv_charuco_board()
    assert cv.getLegacyPattern() == b.legacy
    np.testing.assert_allclose(b.object_points() + [b.square_m, b.square_m, 0.0], cv.getChessboardCorners(), atol=1e-7)


@pytest.mark.parametrize("spec", ["charuco:5x7:0.04:0.03:DICT_4X4_50", "charuco:6x8:0.05:0.035:DICT_5X5_100:legacy",
                                  "charuco:5x4:0.054:0.0405:DICT_4X4_1000:inverted"])
def test_charuco_texture_corners_where_extent_says(spec):
    b = parse_board_spec(spec)
    p = 40
    img = b.texture(p)
    assert img.dtype == np.uint8 and img.shape == ((b.rows + 2) * p, (b.cols + 2) * p)
    det = cv2.aruco.CharucoDetector(b.cv_charuco_board())
    cc, ids, _, _ = det.detectBoard(255 - img if b.inverted else img)
    assert ids is not None and len(ids) == b.n_corners
    x0, y0, _, _ = b.extent_m()
    # corner at board (x, y) lies at texel edge coordinate (x - x0) / s * p, i.e. pixel coordinate - 0.5
    expect = (b.object_points()[ids[:, 0], :2] - [x0, y0]) / b.square_m * p - 0.5
    np.testing.assert_allclose(cc[:, 0], expect, atol=0.05)


def test_chessboard_texture_layout_and_detection_order():
    b = parse_board_spec("chessboard:9x6:0.035")
    p = 16
    img = b.texture(p)
    assert img.shape == (9 * p, 12 * p)
    # white margin of one square, black top-left square, alternating
    assert np.all(img[:p] == 255) and np.all(img[:, :p] == 255) and np.all(img[-p:] == 255)
    assert np.all(img[p:2 * p, p:2 * p] == 0) and np.all(img[p:2 * p, 2 * p:3 * p] == 255)
    assert np.all(img[2 * p:3 * p, p:2 * p] == 255)
    big = cv2.copyMakeBorder(img, 20, 20, 20, 20, cv2.BORDER_CONSTANT, value=255)
    ok, c = cv2.findChessboardCorners(big, b.pattern_size)
    assert ok
    x0, y0, _, _ = b.extent_m()
    expect = (b.object_points()[:, :2] - [x0, y0]) / b.square_m * p - 0.5 + 20
    # the classic detector labels this print in object_points order; SB labels it in reverse
    np.testing.assert_allclose(c[:, 0], expect, atol=0.5)
    ok, c = cv2.findChessboardCornersSB(big, b.pattern_size)
    assert ok
    np.testing.assert_allclose(c[::-1, 0], expect, atol=0.5)


def test_texture_validation_and_inversion():
    b = parse_board_spec("chessboard:4x3:0.05")
    with pytest.raises(InputError):
        b.texture(4)
    c = parse_board_spec("charuco:4x4:0.05:0.04:DICT_4X4_50:inverted")
    img = c.texture(16)
    assert np.all(img[:16] == 0)  # the margin of an inverted print is black
    with pytest.raises(InputError):
        b.cv_charuco_board()
