"""Synthetic calibration data with exact ground truth: virtual rigs, board poses, corners, images.

Used by the calibration tests and benchmarks to check the detector and the solver against known
answers: :func:`stereo_rig` and :func:`ring_rig` build cameras in a Y-up world,
:func:`board_poses` places a board where cameras see it from the front, :func:`observe` projects
its corners through the true cameras with Gaussian pixel noise (the solver's exact round trip),
and :func:`render_board` draws the board into an image through the camera's lens model
(antialiased), for the detector and end-to-end tests.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numpy as np

from calibration.board import BoardSpec, parse_board_spec
from calibration.camera import Camera, project, unproject
from calibration.detect import MIN_CORNERS, CameraDetections, Detection
from calibration.rotation import compose_rt, invert_rt, matrix_to_rodrigues, rodrigues_to_matrix, transform_points

__all__ = ["look_at", "stereo_rig", "ring_rig", "board_poses", "observe", "render_board", "DEFAULT_DIST"]

DEFAULT_DIST = np.array([-0.12, 0.05, 0.0008, -0.0005, -0.01, 0.0, 0.0, 0.0])
"""A mild barrel distortion (k1, k2, p1, p2, k3, k4, k5, k6) for synthetic cameras."""


def look_at(position, target, up=(0.0, 1.0, 0.0)) -> np.ndarray:
    """``rt_cam_world`` of a camera at ``position`` looking at ``target`` (world Y up).

    Parameters
    ----------
    position, target : (3,) float64, metres, world frame
    up : (3,) world up direction

    Returns
    -------
    rt_cam_world : (6,) float64
        Camera +Z towards the target, +X to the right, +Y down (image rows).
    """
    pos = np.asarray(position, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - pos
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=np.float64))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return np.r_[matrix_to_rodrigues(R), -R @ pos]


def _intrinsics(image_size, focal, model, dist) -> np.ndarray:
    from calibration.camera import LENS_MODELS

    w, h = image_size
    D = LENS_MODELS[model]
    d = np.zeros(D)
    if dist is None:
        dist = DEFAULT_DIST
    k = min(D, len(dist))
    d[:k] = np.asarray(dist)[:k]
    return np.r_[focal, focal * 1.001, (w - 1) / 2.0 + 3.7, (h - 1) / 2.0 - 2.3, d]


def stereo_rig(
    *, baseline_m: float = 0.3, image_size=(640, 480), focal_px: float = 600.0, model: str = "opencv8", dist=None, toe_in_deg: float = 3.0
) -> list[Camera]:
    """Two cameras ``baseline_m`` apart at 1.5 m height, looking towards a point 2 m ahead.

    Returns
    -------
    list of Camera
        ``cam0`` (left) and ``cam1`` (right), world Y up, cameras looking along world -Z.
    """
    cams = []
    for i, x in enumerate((-baseline_m / 2, baseline_m / 2)):
        pos = np.array([x, 1.5, 0.0])
        target = np.array([x - math.copysign(2.0 * math.tan(math.radians(toe_in_deg)), x), 1.4, -2.0])  # toed in
        cams.append(Camera(f"cam{i}", tuple(image_size), model, _intrinsics(image_size, focal_px * (1 + 0.02 * i), model, dist), look_at(pos, target)))
    return cams


def ring_rig(
    n: int = 4, *, radius_m: float = 2.5, height_m: float = 1.6, image_size=(640, 480), focal_px: float = 520.0, model: str = "opencv8", dist=None
) -> list[Camera]:
    """``n`` cameras evenly on a circle, all looking at a point 0.6 m lower at its centre.

    Adjacent cameras share views of a board near the centre; opposite ones (n = 4) only through
    their neighbours (a chain-linked rig).
    """
    cams = []
    for i in range(n):
        a = 2 * math.pi * i / n
        pos = np.array([radius_m * math.sin(a), height_m, radius_m * math.cos(a)])
        cams.append(
            Camera(f"cam{i}", tuple(image_size), model, _intrinsics(image_size, focal_px * (1 + 0.015 * i), model, dist), look_at(pos, (0.0, height_m - 0.6, 0.0)))
        )
    return cams


def _board_size(board: BoardSpec) -> tuple[float, float]:
    C, R = board.pattern_size
    return (C - 1) * board.square_m, (R - 1) * board.square_m


def _sees(board, cam, rt_world_board, margin, partial) -> bool:
    obj = board.object_points()
    p = transform_points(compose_rt(cam.rt_cam_world, rt_world_board), obj)
    if np.any(p[:, 2] <= 0.1):
        return False
    rt_cam_board = compose_rt(cam.rt_cam_world, rt_world_board)
    # front side: the camera centre must lie on the -z side of the board
    c_board = transform_points(invert_rt(rt_cam_board), np.zeros(3))
    if c_board[2] >= 0:
        return False
    normal_cam = rodrigues_to_matrix(rt_cam_board[:3])[:, 2]
    centre = p.mean(axis=0)
    cosang = abs(float(normal_cam @ centre) / np.linalg.norm(centre))
    if cosang < math.cos(math.radians(70)):
        return False
    q = project(p, cam.model, cam.intrinsics)
    inside = cam.in_image(q, margin)
    return bool(np.count_nonzero(inside) >= MIN_CORNERS) if partial else bool(np.all(inside))


def board_poses(
    board: BoardSpec | str,
    cameras: Sequence[Camera],
    n_frames: int,
    rng: np.random.Generator,
    *,
    distance_m: tuple[float, float] = (1.0, 2.5),
    max_tilt_deg: float = 40.0,
    partial: bool = False,
    margin_px: float = 4.0,
    min_cameras: int = 1,
    max_tries: int = 20000,
) -> list[np.ndarray]:
    """Random board poses seen from the front by at least ``min_cameras`` cameras.

    Each try picks a camera, a pixel uniformly over its image and a distance in ``distance_m``;
    the board centre is put there, facing that camera (or, half the time, the midpoint of it and
    the next camera), tilted by up to ``max_tilt_deg`` and turned randomly in its plane. Poses
    that fewer than ``min_cameras`` cameras see from the front (fully, unless ``partial``) are
    drawn again.

    Returns
    -------
    list of (6,) float64
        ``rt_world_board`` per frame.
    """
    board = parse_board_spec(board)
    bw, bh = _board_size(board)
    centres = [c.center_world for c in cameras]
    poses = []
    n = len(cameras)
    for _ in range(max_tries):
        if len(poses) >= n_frames:
            break
        i = int(rng.integers(n))
        cam = cameras[i]
        w, h = cam.image_size
        q = np.array([rng.uniform(0.1 * w, 0.9 * w), rng.uniform(0.1 * h, 0.9 * h)])
        ray_cam = unproject(q, cam.model, cam.intrinsics)
        ray = cam.R_cam_world.T @ (ray_cam / np.linalg.norm(ray_cam))
        c = centres[i] + rng.uniform(*distance_m) * ray
        toward = centres[i]
        if n > 1 and rng.random() < 0.5:
            toward = 0.5 * (centres[i] + centres[(i + 1) % n])
        zb = c - toward  # board +z points away from the viewer
        zb /= np.linalg.norm(zb)
        tilt = math.radians(max_tilt_deg) * math.sqrt(rng.random())
        axis = np.cross(zb, rng.normal(size=3))
        axis /= np.linalg.norm(axis)
        zb = rodrigues_to_matrix(axis * tilt) @ zb
        up = np.array([0.0, 1.0, 0.0])
        xb = np.cross(up, zb)
        xb /= np.linalg.norm(xb)
        yb = np.cross(zb, xb)
        Rs = rodrigues_to_matrix(zb * rng.uniform(-0.5, 0.5))
        R_world_board = Rs @ np.stack([xb, yb, zb], axis=1)
        t = c - R_world_board @ np.array([bw / 2, bh / 2, 0.0])
        rt = np.r_[matrix_to_rodrigues(R_world_board), t]
        if sum(_sees(board, cam_, rt, margin_px, partial) for cam_ in cameras) >= min_cameras:
            poses.append(rt)
    return poses


def observe(
    board: BoardSpec | str,
    cameras: Sequence[Camera],
    rt_world_board: Sequence[np.ndarray],
    rng: np.random.Generator,
    *,
    noise_px: float = 0.2,
    partial: bool = False,
    margin_px: float = 4.0,
) -> list[CameraDetections]:
    """Noisy corner observations of the board poses by each camera.

    Parameters
    ----------
    board : BoardSpec or str
    cameras : sequence of Camera (truth)
    rt_world_board : sequence of (6,) float64, one per frame (frame index = position)
    rng : numpy Generator
    noise_px : float
        Standard deviation of the Gaussian noise added to each corner coordinate (px).
    partial : bool
        Keep views with some corners outside the image (those corners NaN); otherwise such
        views are dropped (a chessboard must be fully visible).

    Returns
    -------
    list of CameraDetections, one per camera, frames where the camera sees the board's front.
    """
    board = parse_board_spec(board)
    obj = board.object_points()
    out = []
    for cam in cameras:
        dets = []
        for f, rt in enumerate(rt_world_board):
            if not _sees(board, cam, rt, margin_px, partial):
                continue
            q = project(transform_points(compose_rt(cam.rt_cam_world, rt), obj), cam.model, cam.intrinsics)
            q = q + rng.normal(0.0, noise_px, q.shape)
            q[~cam.in_image(q, margin_px)] = np.nan
            dets.append(Detection(f, q, f"synthetic#{f}"))
        out.append(CameraDetections(cam.name, cam.image_size, tuple(dets), len(rt_world_board), "synthetic"))
    return out


def render_board(
    board: BoardSpec | str,
    camera: Camera,
    rt_cam_board: np.ndarray,
    *,
    px_per_square: int = 48,
    supersample: int = 3,
    background: int = 128,
) -> np.ndarray:
    """Draw the board into a grey image through the camera's lens model.

    Parameters
    ----------
    board : BoardSpec or str
    camera : Camera
    rt_cam_board : (6,) float64
        Board pose in the camera frame.
    px_per_square : int
        Texture resolution.
    supersample : int
        Samples per pixel along each axis (box-filtered): antialiased edges.
    background : int
        Grey level where the board is not.

    Returns
    -------
    image : (H, W) uint8
    """
    board = parse_board_spec(board)
    tex = board.texture(px_per_square).astype(np.float32)
    w, h = camera.image_size
    x0, y0, _, _ = board.extent_m()
    R = rodrigues_to_matrix(rt_cam_board[:3])
    t = rt_cam_board[3:]
    n = R[:, 2]
    acc = np.zeros((h, w), np.float64)
    ss = int(supersample)
    offs = (np.arange(ss) + 0.5) / ss - 0.5
    # rays at every pixel centre (and one pixel beyond the border), interpolated bilinearly at
    # the sub-pixel sample positions: the ray field is smooth, so this is exact to ~1e-6 px
    gu, gv = np.meshgrid(np.arange(-1, w + 1, dtype=np.float64), np.arange(-1, h + 1, dtype=np.float64))
    rays = unproject(np.stack([gu, gv], -1), camera.model, camera.intrinsics)
    rx = rays[..., 0].astype(np.float32)
    ry = rays[..., 1].astype(np.float32)
    for oy in offs:
        for ox in offs:
            u, v = np.meshgrid(np.arange(w) + 1.0 + ox, np.arange(h) + 1.0 + oy)
            u, v = u.astype(np.float32), v.astype(np.float32)
            x = cv2.remap(rx, u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(np.float64)
            y = cv2.remap(ry, u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(np.float64)
            ray = np.stack([x, y, np.ones_like(x)], -1)
            denom = ray @ n
            with np.errstate(invalid="ignore", divide="ignore"):
                lam = (t @ n) / denom
                p = ray * lam[..., None]
                pb = (p - t) @ R  # board frame: R^T (p - t)
            mx = ((pb[..., 0] - x0) * px_per_square / board.square_m - 0.5).astype(np.float32)
            my = ((pb[..., 1] - y0) * px_per_square / board.square_m - 0.5).astype(np.float32)
            bad = ~(np.isfinite(mx) & np.isfinite(my) & (lam > 0))
            mx[bad] = -1e6
            my[bad] = -1e6
            acc += cv2.remap(tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=float(background))
    return np.clip(acc / (ss * ss) + 0.5, 0, 255).astype(np.uint8)
