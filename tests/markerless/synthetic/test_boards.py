"""Board scenes: ground truth agrees with OpenCV's detectors (distortion included), pose variety,
determinism, truth file."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from calibration.board import parse_board_spec
from capture.jsonfile import read_json, write_json
from markerless.synthetic.boards import (
    blur_plan,
    board_corners_world,
    board_mesh,
    board_poses,
    board_visibility,
    boards_truth_doc,
    render_board_frames,
)
from markerless.synthetic.raster import render
from markerless.synthetic.virtual_rig import ring_rig, stereo_rig

CHESS = parse_board_spec("chessboard:9x6:0.035")
CHARUCO = parse_board_spec("charuco:7x5:0.04:0.03:DICT_4X4_50")


@pytest.fixture(scope="module")
def stereo():
    """calib-stereo-like rig: 640x480 + 320x240, opencv8 with distortion."""
    return stereo_rig(sizes=((640, 480), (320, 240)), seed=1, distortion=True)


def _truth_px(cam, spec, rt):
    return cam.project_world(board_corners_world(spec, rt))


def _sb_errors(rig, spec, poses, frames, flags):
    """Per camera: distances (px) between SB corners (reversed, see calibration.board) and truth."""
    out = {}
    for name in rig.names:
        errs, found = [], 0
        for f in range(len(poses)):
            g = cv2.cvtColor(frames[name][f], cv2.COLOR_BGR2GRAY)
            ok, c = cv2.findChessboardCornersSB(g, spec.pattern_size, flags=flags)
            if not ok:
                continue
            found += 1
            errs.append(np.linalg.norm(c[::-1, 0] - _truth_px(rig[name], spec, poses[f]), axis=1))
        out[name] = (found, np.concatenate(errs) if errs else np.zeros(0))
    return out


def _check_chessboard_truth(rig, n_frames, seed):
    poses = board_poses(rig, CHESS, n_frames, seed=seed, partial_fraction=0.0)
    vis = board_visibility(rig, CHESS, poses)
    frames = render_board_frames(rig, CHESS, poses, seed=seed, noise_sigma=0.0)
    acc = _sb_errors(rig, CHESS, poses, frames, cv2.CALIB_CB_ACCURACY)
    plain = _sb_errors(rig, CHESS, poses, frames, 0)
    for j, name in enumerate(rig.names):
        found, e = acc[name]
        assert found >= 0.7 * (vis[:, j] >= 1).sum(), f"{name}: SB found {found} boards"
        # every detection is labelled like the truth (no mis-ordering) ...
        assert e.max() < 1.0, f"{name}: worst corner {e.max():.3f} px"
        # ... and agrees to the required accuracy, distortion included
        assert np.median(e) < 0.1, f"{name}: median {np.median(e):.3f} px"
        assert np.percentile(e, 95) < 0.25, f"{name}: p95 {np.percentile(e, 95):.3f} px"
        fp, ep = plain[name]
        assert fp >= 0.7 * found and np.median(ep) < 0.15
    # tightest check of the truth: SB refined by cornerSubPix (3x3) lands within 0.15 px of it
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
    for name in rig.names:
        errs = []
        for f in range(len(poses)):
            g = cv2.cvtColor(frames[name][f], cv2.COLOR_BGR2GRAY)
            ok, c = cv2.findChessboardCornersSB(g, CHESS.pattern_size)
            if ok:
                c = cv2.cornerSubPix(g, c[::-1].copy(), (3, 3), (-1, -1), crit)
                errs.append(np.linalg.norm(c[:, 0] - _truth_px(rig[name], CHESS, poses[f]), axis=1))
        e = np.concatenate(errs)
        assert np.percentile(e, 95) < 0.15 and e.max() < 0.25, (name, np.percentile(e, 95), e.max())
    return acc, plain


def test_chessboard_truth_matches_findChessboardCornersSB(stereo):
    _check_chessboard_truth(stereo, 8, seed=3)


@pytest.mark.slow
def test_chessboard_truth_matches_findChessboardCornersSB_full(stereo):
    _check_chessboard_truth(stereo, 30, seed=11)


def _charuco_errors(rig, spec, poses, frames):
    """Per camera: distances (px) between detected ChArUco corners and truth, and the same as a
    fraction of the local corner spacing (a wrong id would be off by about one spacing or more)."""
    det = cv2.aruco.CharucoDetector(spec.cv_charuco_board())
    C = spec.corners_per_row
    out = {}
    for name in rig.names:
        errs, rel = [], []
        for f in range(len(poses)):
            g = cv2.cvtColor(frames[name][f], cv2.COLOR_BGR2GRAY)
            cc, ids, _, _ = det.detectBoard(255 - g if spec.inverted else g)
            if ids is None:
                continue
            truth = _truth_px(rig[name], spec, poses[f])
            grid = truth.reshape(-1, C, 2)
            spacing = np.median(np.linalg.norm(np.diff(grid, axis=1), axis=2))
            e = np.linalg.norm(cc[:, 0] - truth[ids[:, 0]], axis=1)
            errs.append(e)
            rel.append(e / spacing)
        out[name] = (np.concatenate(errs), np.concatenate(rel)) if errs else (np.zeros(0), np.zeros(0))
    return out


def test_charuco_truth_matches_CharucoDetector(stereo):
    poses = board_poses(stereo, CHARUCO, 6, seed=4, partial_fraction=0.0)
    frames = render_board_frames(stereo, CHARUCO, poses, seed=4, noise_sigma=0.0)
    for name, (e, rel) in _charuco_errors(stereo, CHARUCO, poses, frames).items():
        assert e.size >= 40, f"{name}: only {e.size} ChArUco corners found"
        assert rel.max() < 0.2  # ids are right: no corner lands near a neighbour's truth
        assert np.median(e) < 0.15 and np.percentile(e, 95) < 0.5, (name, np.median(e), np.percentile(e, 95))


@pytest.mark.slow
def test_charuco_ring_inverted_legacy_truth():
    rig = ring_rig(4, radius_m=2.5, size=(640, 480), seed=0)
    spec = parse_board_spec("charuco:6x8:0.1:0.075:DICT_5X5_100:legacy:inverted")
    poses = board_poses(rig, spec, 12, seed=5)
    frames = render_board_frames(rig, spec, poses, seed=5, noise_sigma=0.0)
    for name, (e, rel) in _charuco_errors(rig, spec, poses, frames).items():
        assert e.size >= 30, f"{name}: only {e.size} ChArUco corners found"
        assert rel.max() < 0.2 and np.median(e) < 0.15 and np.percentile(e, 95) < 0.6, (name, rel.max(), np.median(e))


@pytest.mark.parametrize("rig_kind", ["stereo", "ring"])
def test_board_poses_are_varied_and_mostly_in_view(rig_kind):
    if rig_kind == "stereo":
        rig, spec = stereo_rig(size=(320, 240), seed=2), CHESS
    else:
        rig, spec = ring_rig(4, radius_m=2.5, size=(320, 240), seed=2), parse_board_spec("charuco:5x7:0.1:0.075:DICT_4X4_50")
    n = 60
    poses = board_poses(rig, spec, n, seed=9)
    assert poses.shape == (n, 6) and np.all(np.isfinite(poses))
    vis = board_visibility(rig, spec, poses)
    full = vis >= 1.0
    # most frames fully in view of >= 2 cameras; every camera gets full views; some partial views
    assert (full.sum(axis=1) >= 2).mean() >= 0.4
    assert np.all(full.sum(axis=0) >= 5)
    partial = (vis > 0.25) & (vis < 0.9)
    assert partial.any(axis=1).mean() >= 0.05
    # tilt towards the seeing cameras and apparent size (near and far)
    R = np.stack([cv2.Rodrigues(p[:3])[0] for p in poses])
    normal = -R[:, :, 2]
    centres = board_corners_world(spec, poses).mean(axis=1)
    tilts, widths = [], []
    for f in range(n):
        for j, cam in enumerate(rig):
            if not full[f, j]:
                continue
            d = cam.center_world - centres[f]
            tilts.append(np.degrees(np.arccos(normal[f] @ d / np.linalg.norm(d))))
            q = _truth_px(cam, spec, poses[f])
            widths.append(np.ptp(q[:, 0]) / cam.image_size[0])
    tilts, widths = np.array(tilts), np.array(widths)
    assert tilts.max() > 35 and tilts.max() <= 75 and np.median(tilts) > 10
    assert widths.max() / widths.min() > 2.0
    # reproducible
    assert np.array_equal(poses, board_poses(rig, spec, n, seed=9))
    assert not np.array_equal(poses, board_poses(rig, spec, n, seed=10))


def test_frames_are_byte_identical_for_the_same_seed():
    rig = stereo_rig(size=(160, 120), seed=0)
    poses = board_poses(rig, CHESS, 3, seed=1)
    blurred = np.array([False, True, False])
    a = render_board_frames(rig, CHESS, poses, seed=7, blurred=blurred, noise_sigma=2.0)
    b = render_board_frames(rig, CHESS, poses, seed=7, blurred=blurred, noise_sigma=2.0)
    c = render_board_frames(rig, CHESS, poses, seed=8, blurred=blurred, noise_sigma=2.0)
    for name in rig.names:
        assert a[name].shape == (3, 120, 160, 3) and a[name].dtype == np.uint8
        assert a[name].tobytes() == b[name].tobytes()
        assert a[name].tobytes() != c[name].tobytes()
    sharp = render_board_frames(rig, CHESS, poses, seed=7, noise_sigma=0.0, backgrounds=False)["cam0"]
    blur = render_board_frames(rig, CHESS, poses, seed=7, blurred=blurred, noise_sigma=0.0, backgrounds=False)["cam0"]
    assert np.array_equal(sharp[0], blur[0]) and not np.array_equal(sharp[1], blur[1])

    def grad_energy(img):
        g = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(float)
        return (np.diff(g, axis=1) ** 2).sum() + (np.diff(g, axis=0) ** 2).sum()

    assert grad_energy(blur[1]) < 0.8 * grad_energy(sharp[1])
    plan = blur_plan(200, seed=3, fraction=0.2)
    assert plan.dtype == bool and 0.1 < plan.mean() < 0.3


def test_board_mesh_front_is_printed_back_is_paper(stereo):
    cam = stereo[1]
    rt = board_poses(stereo, CHESS, 1, seed=2, partial_fraction=0.0, single_fraction=1.0)[0]
    front = render([board_mesh(CHESS, rt)], cam, light_dir_world=None, shading="flat")
    seen = front.mesh_id == 0
    assert seen.mean() > 0.05
    g = front.image[seen].mean(axis=1)
    assert (g < 60).mean() > 0.15 and (g > 180).mean() > 0.3  # black squares and white paper
    # turn the board around its centre (180 deg about its y axis): the camera sees the plain back
    R = cv2.Rodrigues(rt[:3])[0]
    centre = board_corners_world(CHESS, rt).mean(axis=0)
    R2 = R @ cv2.Rodrigues(np.array([0.0, np.pi, 0.0]))[0]
    c_board = np.array([(CHESS.corners_per_row - 1) * CHESS.square_m / 2, (CHESS.corners_per_col - 1) * CHESS.square_m / 2, 0.0])
    rt2 = np.concatenate([cv2.Rodrigues(R2)[0][:, 0], centre - R2 @ c_board])
    back = render([board_mesh(CHESS, rt2)], cam, light_dir_world=None, shading="flat")
    g2 = back.image[back.mesh_id == 0].mean(axis=1)
    assert g2.size > 0 and (g2 < 60).mean() < 0.01


def test_truth_document_round_trip(tmp_path, stereo):
    poses = board_poses(stereo, CHESS, 4, seed=1)
    doc = boards_truth_doc(CHESS, poses, frames=[10, 11, 12, 13])
    path = write_json(tmp_path / "truth" / "boards.json", doc)
    back = read_json(path, format="markerless.boards")
    assert back["board"] == "chessboard:9x6:0.035"
    assert [f["frame"] for f in back["frames"]] == [10, 11, 12, 13]
    rt = np.array([f["rt_world_board"] for f in back["frames"]])
    np.testing.assert_array_equal(rt, poses)
    # corners = object points through rt_world_board; origin at corner 0, x along the rows
    corners = board_corners_world(CHESS, rt[0])
    R = cv2.Rodrigues(rt[0, :3])[0]
    np.testing.assert_allclose(corners[0], rt[0, 3:])
    np.testing.assert_allclose(corners[1] - corners[0], R[:, 0] * CHESS.square_m, atol=1e-12)
    np.testing.assert_allclose(corners[CHESS.corners_per_row] - corners[0], R[:, 1] * CHESS.square_m, atol=1e-12)
