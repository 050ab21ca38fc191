"""Calibration speed and accuracy: corner detection on real 1280x720 video, the joint solve on
synthetic corners, side by side with OpenCV's calibrateCamera + stereoCalibrate on the same corners.

Tables:

- detection: per caliscope video (1280x720 ChArUco, inverted print), decode-only frames/s (the
  floor), decode + detection frames/s, boards found.
- solve: 2 cameras x 40 views and 4 cameras x 40 views (OPENCV8 truth with distortion, 0.2 px
  corner noise): our solve (OpenCV seeds + staged mrcal with outlier rejection) against
  ``cv2.calibrateCamera`` per camera (RATIONAL model, 8 terms) + ``cv2.stereoCalibrate`` with
  intrinsics fixed per pair to camera 0: wall time, RMS per corner, and errors against the truth
  (focal length, worst relative rotation).
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from calibration import simulate as sim  # noqa: E402
from calibration.board import parse_board_spec  # noqa: E402
from calibration.camera import Camera  # noqa: E402
from calibration.detect import detect_video  # noqa: E402
from calibration.rotation import compose_rt, invert_rt, matrix_to_rodrigues  # noqa: E402
from calibration.solve import solve  # noqa: E402

TITLE = "Calibration"
DATA = REPO / ".." / "shared" / "data-real" / "calibration" / "caliscope_charuco_4cam" / "calibration" / "extrinsic"
CHARUCO = "charuco:4x5:0.054:0.0405:DICT_4X4_1000:inverted"
BOARD = "chessboard:9x6:0.06"


def _detection_rows() -> list[dict]:
    from capture.video import VideoReader

    rows = []
    for i in range(4):
        path = DATA / f"cam_{i}.mp4"
        if not path.is_file():
            return [{"video": str(path), "note": "real data not found"}]
        t0 = time.perf_counter()
        with VideoReader(path, grey=True) as r:
            n = sum(1 for _ in r)
        t_dec = time.perf_counter() - t0
        t0 = time.perf_counter()
        det = detect_video(f"cam_{i}", path, CHARUCO)
        t_det = time.perf_counter() - t0
        rows.append(
            {
                "video": path.name,
                "frames": n,
                "decode_fps": n / t_dec,
                "decode+detect_fps": n / t_det,
                "boards_found": len(det.detections),
            }
        )
    return rows


def _line_rig(n: int) -> list[Camera]:
    """n cameras 0.3 m apart on a line, toed in on a point 2 m ahead (all see the same boards)."""
    cams = []
    for i in range(n):
        x = 0.3 * (i - (n - 1) / 2)
        rt = sim.look_at((x, 1.5, 0.0), (0.0, 1.4, -2.0))
        k = sim._intrinsics((1280, 720), 1000.0 * (1 + 0.02 * i), "opencv8", None)
        cams.append(Camera(f"cam{i}", (1280, 720), "opencv8", k, rt))
    return cams


def _rot_err_deg(rt_est_i0, cams, i) -> float:
    truth = compose_rt(cams[i].rt_cam_world, invert_rt(cams[0].rt_cam_world))
    d = compose_rt(rt_est_i0, invert_rt(truth))
    return math.degrees(float(np.linalg.norm(d[:3])))


def _opencv(board, dets, cams):
    """calibrateCamera per camera + stereoCalibrate (intrinsics fixed) to camera 0 on shared views."""
    obj = board.object_points().astype(np.float32)
    t0 = time.perf_counter()
    Ks, ds, rms = [], [], []
    for d, c in zip(dets, cams):
        ops = [obj for _ in d.detections]
        ips = [x.corners.astype(np.float32) for x in d.detections]
        r, K, dist, _, _ = cv2.calibrateCamera(ops, ips, c.image_size, None, None, flags=cv2.CALIB_RATIONAL_MODEL)
        Ks.append(K)
        ds.append(dist)
        rms.append(r)
    rels, srms = [np.zeros(6)], []
    b0 = dets[0].by_frame()
    for i in range(1, len(dets)):
        bi = dets[i].by_frame()
        common = sorted(set(b0) & set(bi))
        r, *_rest, R, T, _E, _F = cv2.stereoCalibrate(
            [obj] * len(common),
            [b0[f].corners.astype(np.float32) for f in common],
            [bi[f].corners.astype(np.float32) for f in common],
            Ks[0], ds[0], Ks[i], ds[i], cams[0].image_size, flags=cv2.CALIB_FIX_INTRINSIC | cv2.CALIB_RATIONAL_MODEL,
        )
        rels.append(np.r_[matrix_to_rodrigues(R), T.ravel()])
        srms.append(r)
    dt = time.perf_counter() - t0
    f_err = max(abs(K[0, 0] / c.intrinsics[0] - 1) for K, c in zip(Ks, cams))
    rot = max(_rot_err_deg(rels[i], cams, i) for i in range(1, len(cams)))
    return dt, max(rms), max(srms), f_err, rot


def _solve_rows() -> list[dict]:
    board = parse_board_spec(BOARD)
    rows = []
    for n in (2, 4):
        cams = _line_rig(n)
        rng = np.random.default_rng(n)
        poses = sim.board_poses(board, cams, 40, rng, min_cameras=n, distance_m=(0.8, 1.8), max_tilt_deg=50)
        dets = sim.observe(board, cams, poses, rng, noise_px=0.2)
        t0 = time.perf_counter()
        sol = solve(board, dets, model="opencv8")
        dt = time.perf_counter() - t0
        f_err = max(abs(sol.intrinsics[i, 0] / c.intrinsics[0] - 1) for i, c in enumerate(cams))
        rot = max(_rot_err_deg(sol.rt_cam_ref[i], cams, i) for i in range(1, n))
        rows.append(
            {
                "cameras x views": f"{n} x 40",
                "method": "markerless (OpenCV seeds + mrcal OPENCV8, joint)",
                "time_s": dt,
                "rms_px": max(st["rms_px"] for st in sol.per_camera),
                "focal_err_%": 100 * f_err,
                "rot_err_deg": rot,
            }
        )
        dt, r_mono, r_stereo, f_err, rot = _opencv(board, dets, cams)
        rows.append(
            {
                "cameras x views": f"{n} x 40",
                "method": "cv2.calibrateCamera (8 terms) + stereoCalibrate to camera 0",
                "time_s": dt,
                "rms_px": max(r_mono, r_stereo),
                "focal_err_%": 100 * f_err,
                "rot_err_deg": rot,
            }
        )
    return rows


def run() -> dict[str, list[dict]]:
    return {
        "Corner detection, caliscope 1280x720 ChArUco videos (frames/s)": _detection_rows(),
        "Joint solve on synthetic corners (0.2 px noise), same corners for both": _solve_rows(),
    }


if __name__ == "__main__":
    sys.path.insert(0, str(REPO / "bench"))
    from run import table

    for title, rows in run().items():
        print(table(title, rows))
