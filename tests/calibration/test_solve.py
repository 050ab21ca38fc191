"""Joint solve: exact-truth round trips on synthetic corners, chained rigs, symmetric boards,
time offsets, view selection and the errors a user can cause."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from calibration import simulate as sim
from calibration.board import parse_board_spec
from calibration.detect import CameraDetections, Detection
from calibration.rotation import compose_rt, invert_rt, rodrigues_to_matrix
from calibration.solve import board_symmetries, camera_graph, solve
from calibration.timing import estimate_time_offsets, retime
from calibration.views import board_motion, select_views
from capture.errors import CalibrationError

BOARD = "chessboard:11x8:0.06"


def _errors(sol, cams):
    """Per camera: (focal error fraction, principal point error px, rotation deg, translation mm/m)."""
    out = []
    for i, c in enumerate(cams):
        k, kt = sol.intrinsics[i], c.intrinsics
        rel = compose_rt(c.rt_cam_world, invert_rt(cams[0].rt_cam_world))  # truth rt_i_0
        d = compose_rt(sol.rt_cam_ref[i], invert_rt(rel))
        base = np.linalg.norm(c.center_world - cams[0].center_world)
        out.append(
            (
                float(np.abs(k[:2] / kt[:2] - 1).max()),
                float(np.abs(k[2:4] - kt[2:4]).max()),
                math.degrees(float(np.linalg.norm(d[:3]))),
                1000 * float(np.linalg.norm(d[3:])) / base if i else 0.0,
            )
        )
    return np.array(out)


def test_stereo_round_trip_meets_the_issue_tolerances():
    """1280x720 stereo, OPENCV8 with distortion, 0.2 px noise, 160 views: focal 0.1 %, principal
    point 0.5 px, relative pose 0.02 deg and 0.5 mm per metre of baseline."""
    cams = sim.stereo_rig(model="opencv8", image_size=(1280, 720), focal_px=1000.0)
    rng = np.random.default_rng(3)
    poses = sim.board_poses(BOARD, cams, 160, rng, min_cameras=2, distance_m=(0.6, 1.5), max_tilt_deg=60)
    dets = sim.observe(BOARD, cams, poses, rng, noise_px=0.2)
    sol = solve(BOARD, dets, model="opencv8")
    e = _errors(sol, cams)
    assert e[:, 0].max() < 1e-3, e
    assert e[:, 1].max() < 0.5, e
    assert e[1, 2] < 0.02 and e[1, 3] < 0.5, e
    for cs in sol.per_camera:  # residuals match the noise (0.2 px per axis)
        assert 0.17 < cs["rms_px_per_axis"] < 0.23
        assert cs["outliers"] < 0.01 * (cs["points"] + cs["outliers"])


def test_ring_of_four_cameras_chained_through_neighbours():
    """Opposite cameras never see the board together: linked through the others, still solved."""
    cams = sim.ring_rig(4, model="opencv8", image_size=(1280, 720), focal_px=900.0)
    rng = np.random.default_rng(0)
    poses = sim.board_poses(BOARD, cams, 200, rng, distance_m=(1.0, 2.4), max_tilt_deg=60)
    dets = sim.observe(BOARD, cams, poses, rng, noise_px=0.2)
    for a, b in ((0, 2), (1, 3)):  # the few grazing views opposite cameras share: dropped
        both = set(dets[a].frames) & set(dets[b].frames)
        dets[b] = dets[b].subset(set(dets[b].frames) - both)
    _, _, shared = camera_graph(dets)
    assert shared[0, 2] == 0 and shared[1, 3] == 0 and shared[0, 1] > 10
    sol = solve(BOARD, dets, model="opencv8")
    assert {c for c, _, _ in sol.tree} == {1, 2, 3}
    e = _errors(sol, cams)
    # a chain of three links accumulates error: looser than the stereo bounds
    assert e[:, 0].max() < 1e-3 and e[:, 1].max() < 1.0, e
    assert e[1:, 2].max() < 0.1 and e[1:, 3].max() < 1.5, e


def test_noise_free_observations_are_recovered_exactly():
    cams = sim.stereo_rig(model="opencv5")
    rng = np.random.default_rng(1)
    poses = sim.board_poses(BOARD, cams, 25, rng, min_cameras=2, distance_m=(0.6, 1.5), max_tilt_deg=50)
    dets = sim.observe(BOARD, cams, poses, rng, noise_px=0.0)
    sol = solve(BOARD, dets, model="opencv5", regularization=False, outlier_rejection=False)
    e = _errors(sol, cams)
    assert e[:, 0].max() < 1e-8 and e[:, 1].max() < 1e-5 and e[1, 2] < 1e-6 and e[1, 3] < 1e-4, e
    np.testing.assert_allclose(sol.intrinsics, [c.intrinsics for c in cams], rtol=1e-7, atol=1e-7)


def test_camera_without_shared_frames_is_an_error_naming_it():
    cams = sim.stereo_rig(model="opencv5")
    rng = np.random.default_rng(2)
    poses = sim.board_poses(BOARD, cams, 20, rng, min_cameras=2, distance_m=(0.6, 1.5))
    dets = sim.observe(BOARD, cams, poses, rng)
    moved = CameraDetections("late", dets[1].image_size, tuple(Detection(d.frame + 1000, d.corners) for d in dets[1].detections), 20)
    with pytest.raises(CalibrationError, match=r"'late'.*share no frame.*'cam0'"):
        solve(BOARD, [dets[0], moved])


def test_camera_with_too_few_views_is_an_error_naming_it():
    cams = sim.stereo_rig(model="opencv5")
    rng = np.random.default_rng(2)
    poses = sim.board_poses(BOARD, cams, 20, rng, min_cameras=2, distance_m=(0.6, 1.5))
    dets = sim.observe(BOARD, cams, poses, rng)
    few = CameraDetections("cam1", dets[1].image_size, dets[1].detections[:2], 20, "cam1.mp4")
    with pytest.raises(CalibrationError, match=r"camera 'cam1'.*only 2 of 20.*cam1\.mp4"):
        solve(BOARD, [dets[0], few])


def test_inconsistent_observations_are_rejected_as_a_board_mismatch():
    """Corners that fit no board geometry (a spec that does not match the print): a clear error."""
    cams = sim.stereo_rig(model="opencv5")
    rng = np.random.default_rng(4)
    poses = sim.board_poses(BOARD, cams, 20, rng, min_cameras=2, distance_m=(0.6, 1.5))
    dets = sim.observe(BOARD, cams, poses, rng, noise_px=6.0)
    with pytest.raises(CalibrationError, match="does not match the printed board"):
        solve(BOARD, dets, model="opencv5")


def test_symmetric_chessboard_relabelled_consistently_between_cameras():
    """An 8x6 board flips by 180 degrees between detections; the solver relabels to agree."""
    board = parse_board_spec("chessboard:8x6:0.06")
    perms = board_symmetries(board)
    assert len(perms) == 2 and (perms[1] == np.arange(48)[::-1]).all()
    cams = sim.stereo_rig(model="opencv5")
    rng = np.random.default_rng(5)
    poses = sim.board_poses(board, cams, 30, rng, min_cameras=2, distance_m=(0.6, 1.5))
    dets = sim.observe(board, cams, poses, rng, noise_px=0.2)
    flipped = tuple(Detection(d.frame, d.corners[::-1] if d.frame % 3 == 0 else d.corners) for d in dets[1].detections)
    n_flipped = sum(1 for d in dets[1].detections if d.frame % 3 == 0)
    dets[1] = CameraDetections("cam1", dets[1].image_size, flipped, 30)
    sol = solve(board, dets, model="opencv5")
    assert sol.relabelled == n_flipped
    e = _errors(sol, cams)
    assert e[1, 2] < 0.1 and max(st["rms_px_per_axis"] for st in sol.per_camera) < 0.25
    assert len(board_symmetries(parse_board_spec("chessboard:9x6:0.06"))) == 1
    assert len(board_symmetries(parse_board_spec("chessboard:7x7:0.06"))) == 4


def _moving_board(t):
    """A board pose (rt_world_board) moving smoothly in front of a stereo rig, t in frames."""
    a = 2 * math.pi * t / 90.0
    centre = np.array([0.25 * math.sin(a), 1.4 + 0.15 * math.sin(1.7 * a), -1.1 + 0.2 * math.cos(0.6 * a)])
    r = np.array([math.pi + 0.35 * math.sin(1.3 * a), 0.4 * math.sin(a + 1.0), 0.2 * math.cos(0.8 * a)])
    R = rodrigues_to_matrix(r)
    b = parse_board_spec(BOARD)
    C, Rr = b.pattern_size
    off = np.array([(C - 1) / 2, (Rr - 1) / 2, 0.0]) * b.square_m
    return np.r_[r, centre - R @ off]


def test_time_offsets_are_estimated_and_undone():
    """Camera 1 exposes 0.4 frames after camera 0: the offset is found to 0.02 frames."""
    cams = sim.stereo_rig(model="opencv5")
    rng = np.random.default_rng(6)
    shift = 0.4  # camera 1's frame f + 0.4 shows camera 0's instant f
    d0 = sim.observe(BOARD, cams[:1], [_moving_board(f) for f in range(90)], rng, noise_px=0.15)[0]
    d1 = sim.observe(BOARD, cams[1:], [_moving_board(f - shift) for f in range(90)], rng, noise_px=0.15)[0]
    assert len(d0.detections) > 60 and len(d1.detections) > 60
    motion = np.median(list(board_motion(d0).values()))
    assert motion > 4.0  # px per frame: the offset matters
    est = estimate_time_offsets(BOARD, [d0, d1], frames=select_views([d0, d1]))
    assert est["applied"] and abs(est["offsets"]["cam1"] - shift) < 0.02, est
    assert est["rms_px_after"] < 0.5 * est["rms_px_before"]


def test_still_cameras_get_no_time_offset():
    cams = sim.stereo_rig(model="opencv5")
    rng = np.random.default_rng(7)
    d = sim.observe(BOARD, cams, [_moving_board(f) for f in range(60)], rng, noise_px=0.15)
    est = estimate_time_offsets(BOARD, d, frames=select_views(d))
    assert not est["applied"] and est["offsets"]["cam1"] == 0.0
    assert abs(est["estimated"]["cam1"]) < 0.03


def test_retime_interpolates_linearly_between_detections():
    c = np.arange(12, dtype=float).reshape(6, 2)
    cam = CameraDetections("c", (10, 10), (Detection(0, c), Detection(1, c + 10), Detection(3, c + 40)), 4)
    r = retime(cam, 0.25).by_frame()
    np.testing.assert_allclose(r[0].corners, c + 2.5)
    np.testing.assert_allclose(r[1].corners, c + 10 + 0.25 * 15)  # between frames 1 and 3 (gap 2)
    assert 3 not in r and -1 not in r
    assert retime(cam, 0.25, max_gap=1).frames == [0]
    assert retime(cam, 1.0).frames == [-1, 0, 2] and retime(cam, 0.0) is cam


def test_view_selection_drops_repeats_and_keeps_required_frames():
    cams = sim.stereo_rig(model="opencv5")
    rng = np.random.default_rng(8)
    poses = sim.board_poses(BOARD, cams, 12, rng, min_cameras=2, distance_m=(0.6, 1.5))
    repeated = [p for p in poses for _ in range(4)]  # each pose held still for 4 frames
    dets = sim.observe(BOARD, cams, repeated, rng, noise_px=0.1)
    frames = select_views(dets)
    assert len(frames) == 12 and len({f // 4 for f in frames}) == 12
    assert 1 in select_views(dets, required=[1])
    assert len(select_views(dets, max_frames=5)) == 5


@settings(max_examples=40, deadline=None)
@given(cols=st.integers(2, 9), rows=st.integers(2, 9))
def test_board_symmetries_are_rigid_relabellings(cols, rows):
    """Every relabelling the solver may try maps the corner grid onto itself rigidly."""
    board = parse_board_spec(f"chessboard:{cols}x{rows}:0.05")
    obj = board.object_points()
    perms = board_symmetries(board)
    assert (perms[0] == np.arange(board.n_corners)).all()
    if (cols + rows) % 2 == 1 and cols != rows:
        assert len(perms) == 1  # the detector fixes these boards' labelling from the square colours
    for perm in perms:
        assert sorted(perm.tolist()) == list(range(board.n_corners))
        moved = np.empty_like(obj)
        moved[perm] = obj  # corner k relabelled perm[k]
        d0 = np.linalg.norm(obj[:, None] - obj[None], axis=-1)
        d1 = np.linalg.norm(moved[:, None] - moved[None], axis=-1)
        np.testing.assert_allclose(d0, d1, atol=1e-12)


def test_a_view_thrown_out_is_named_and_mrcal_chatter_held_back(capfd):
    """One camera's view of one frame scrambled (every corner 5-15 px off): the outlier rejection
    throws it out, calibrate's warning names the camera and the frame, and mrcal's own lines
    about its passes (written by its C code to file descriptor 2) do not reach stderr."""
    import os

    from calibration.calibrate import _emptied_views
    from calibration.solve import _quiet_mrcal

    cams = sim.stereo_rig(model="opencv5")
    rng = np.random.default_rng(5)
    poses = sim.board_poses(BOARD, cams, 24, rng, min_cameras=2, distance_m=(0.6, 1.5))
    dets = sim.observe(BOARD, cams, poses, rng, noise_px=0.2)
    shared = sorted({d.frame for d in dets[0].detections} & {d.frame for d in dets[1].detections})
    bad = shared[len(shared) // 2]
    views = []
    for d in dets[1].detections:
        if d.frame == bad:
            off = rng.uniform(5, 15, d.corners.shape) * rng.choice([-1, 1], d.corners.shape)
            d = Detection(d.frame, d.corners + off, d.source)
        views.append(d)
    dets[1] = CameraDetections("cam1", dets[1].image_size, tuple(views), dets[1].n_images, dets[1].source)
    capfd.readouterr()
    sol = solve(BOARD, dets, model="opencv5", check=False)
    err = capfd.readouterr().err
    assert "Threw out" not in err and "mrcal.c" not in err, err
    w = _emptied_views(sol)
    assert len(w) == 1 and w[0].startswith(f"camera 'cam1', frame {bad}:"), w
    with _quiet_mrcal():  # anything else mrcal (or C code) says still comes through
        os.write(2, b"mrcal.c(6674): Threw out some outliers. New count = 1/2 (50%). Going again\nsomething else\n")
    assert capfd.readouterr().err == "something else\n"
