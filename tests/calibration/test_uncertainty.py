"""Projection uncertainty is honest: true errors of held-out points against mrcal's reported sigma.

Held-out points: for each camera, a 5x4 grid of image positions at 0.7, 1.5 and 3 m (points the
calibration never saw as corners, some nearer and farther than any board). Their true position
is tied to the boards as mrcal's ``mean-pcam`` method ties it (through the mean of the board
frames), mapped into the solved camera, projected through the solved model and compared with
the true pixel. Honest uncertainty: each error component lies within 2 reported sigma about
95 % of the time (at least 90 % is required) and the normalised errors have unit scale.
"""

from __future__ import annotations

import numpy as np
import pytest

from calibration import simulate as sim
from calibration.camera import project, unproject
from calibration.rotation import compose_rt, invert_rt, transform_points
from calibration.solve import solve
from calibration.uncertainty import projection_covariance, uncertainty_grid, uncertainty_summary

BOARD = "chessboard:9x6:0.06"


def _normalised_errors(seed: int, model: str = "opencv4", n_frames: int = 20):
    cams = sim.stereo_rig(model=model)
    rng = np.random.default_rng(100 + seed)
    poses = sim.board_poses(BOARD, cams, n_frames, rng, min_cameras=2, distance_m=(0.6, 1.6), max_tilt_deg=50)
    dets = sim.observe(BOARD, cams, poses, rng, noise_px=0.3)
    sol = solve(BOARD, dets, model=model)
    rt_ref_true = cams[0].rt_cam_world  # truth: the reference is camera 0
    boards_true = np.array([compose_rt(rt_ref_true, poses[f]) for f in sol.frames])  # rt_ref_board
    zs, d2s = [], []
    for c, cam in enumerate(cams):
        w, h = cam.image_size
        q = np.stack(np.meshgrid(np.linspace(0.1 * w, 0.9 * w, 5), np.linspace(0.1 * h, 0.9 * h, 4)), -1).reshape(-1, 2)
        rays = unproject(q, cam.model, cam.intrinsics)
        p_cam_true = np.concatenate([rays * d for d in (0.7, 1.5, 3.0)])
        q_true = np.tile(q, (3, 1))
        rt_cam_ref_true = compose_rt(cam.rt_cam_world, invert_rt(rt_ref_true))
        p_ref_true = transform_points(invert_rt(rt_cam_ref_true), p_cam_true)
        p_ref = np.mean(
            [transform_points(sol.rt_ref_board[i], transform_points(invert_rt(boards_true[i]), p_ref_true)) for i in range(len(sol.frames))],
            axis=0,
        )
        p_cam = transform_points(sol.rt_cam_ref[c], p_ref)
        err = project(p_cam, model, sol.intrinsics[c]) - q_true
        cov = projection_covariance(sol.cameramodel(c), p_cam)
        zs.append(err / np.sqrt(np.stack([cov[:, 0, 0], cov[:, 1, 1]], -1)))
        d2s.append(np.einsum("ni,nij,nj->n", err, np.linalg.inv(cov), err))
    return np.concatenate(zs), np.concatenate(d2s)


@pytest.mark.slow
def test_uncertainty_is_honest_over_20_seeds():
    z, d2 = zip(*[_normalised_errors(s) for s in range(20)])
    z, d2 = np.concatenate(z), np.concatenate(d2)
    within = float(np.mean(np.abs(z) <= 2.0))  # 95.4 % for an honest Gaussian
    assert within >= 0.90, within
    rms_z = float(np.sqrt(np.mean(z**2)))
    assert 0.7 < rms_z < 1.4, rms_z  # neither over- nor under-confident
    assert 0.6 < float(np.median(d2)) / 1.386 < 1.6  # chi-square(2) median


def test_uncertainty_has_unit_scale_on_a_few_seeds():
    z, _ = zip(*[_normalised_errors(s) for s in range(3)])
    z = np.concatenate(z)
    assert float(np.mean(np.abs(z) <= 2.0)) >= 0.8
    assert 0.5 < float(np.sqrt(np.mean(z**2))) < 2.0


def test_uncertainty_grid_and_summary_grow_away_from_the_boards():
    cams = sim.stereo_rig(model="opencv4")
    rng = np.random.default_rng(1)
    poses = sim.board_poses(BOARD, cams, 15, rng, min_cameras=2, distance_m=(0.6, 1.6))
    sol = solve(BOARD, sim.observe(BOARD, cams, poses, rng, noise_px=0.3), model="opencv4")
    m = sol.cameramodel(0)
    q, sigma, dist = uncertainty_grid(m, gridn=(9, 7))
    assert q.shape == (7, 9, 2) and sigma.shape == (7, 9) and 0.6 < dist < 2.0
    assert np.all(np.isfinite(sigma)) and np.all(sigma > 0)
    s = uncertainty_summary(m)
    assert 0 < s["centre_px"] < s["corners_px"]
    # more noise in, more uncertainty out
    sol2 = solve(BOARD, sim.observe(BOARD, cams, poses, np.random.default_rng(1), noise_px=1.2), model="opencv4")
    assert uncertainty_summary(sol2.cameramodel(0))["centre_px"] > 2 * s["centre_px"]
