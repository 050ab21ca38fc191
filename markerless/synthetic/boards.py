"""Calibration-board scenes: board meshes, board pose sequences and rendered board frames.

Board frame (see :mod:`calibration.board`): origin at the first inner corner (ChArUco corner
id 0), +x along the corner rows, +y down the rows, +z into the board; the printed face looks
towards -z. ``rt_world_board`` (6,) maps board-frame points into the world.

Ground truth of a board video is ``truth/boards.json``::

    {"format": "markerless.boards", "version": 1, "board": "<spec>",
     "frames": [{"frame": i, "rt_world_board": [rx, ry, rz, tx, ty, tz]}, ...]}

(:func:`boards_truth_doc`), and the corner pixels in camera ``c`` at frame ``i`` are
``rig[c].project_world(transform_points(rt_world_board[i], spec.object_points()))``.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import cv2
import numpy as np

from calibration.board import BoardSpec, parse_board_spec
from calibration.camera import Camera
from calibration.rig import Rig
from calibration.rotation import compose_rt, matrix_to_rodrigues, rodrigues_to_matrix, transform_points
from capture.errors import InputError
from markerless.synthetic.mesh import Mesh
from markerless.synthetic.noise import add_sensor_noise, motion_blur
from markerless.synthetic.raster import render
from markerless.synthetic.virtual_rig import look_at

__all__ = [
    "board_texture",
    "board_mesh",
    "board_corners_world",
    "board_visibility",
    "board_poses",
    "blur_plan",
    "background_image",
    "render_board_view",
    "iter_board_frames",
    "render_board_frames",
    "boards_truth_doc",
]

BOARDS_FORMAT = "markerless.boards"
BOARDS_VERSION = 1

_TEXTURES: dict[tuple, np.ndarray] = {}


def board_texture(spec: BoardSpec | str, px_per_square: int = 64, *, white: float = 0.94, black: float = 0.06) -> np.ndarray:
    """The board print as a renderer texture (cached; the same array for the same arguments).

    Parameters
    ----------
    spec : BoardSpec or str
    px_per_square : int
        Texels per square side.
    white, black : float
        Reflectance of the paper and of the ink, in [0, 1].

    Returns
    -------
    texture : (Ht, Wt, 3) float32, read-only
        BGR in [0, 1]; see :meth:`calibration.board.BoardSpec.texture` for the layout.
    """
    b = parse_board_spec(spec)
    key = (b.spec, int(px_per_square), float(white), float(black))
    tex = _TEXTURES.get(key)
    if tex is None:
        grey = b.texture(px_per_square).astype(np.float32) / 255.0
        grey = black + (white - black) * grey
        tex = np.ascontiguousarray(np.repeat(grey[:, :, None], 3, axis=2), dtype=np.float32)
        tex.setflags(write=False)
        if len(_TEXTURES) > 16:
            _TEXTURES.clear()
        _TEXTURES[key] = tex
    return tex


def board_mesh(spec: BoardSpec | str, rt_world_board, *, px_per_square: int = 64, thickness_m: float = 0.004,
               name: str = "board") -> Mesh:
    """A board as a two-sided flat mesh placed in the world.

    Parameters
    ----------
    spec : BoardSpec or str
    rt_world_board : (6,) float64
        Board pose (Rodrigues radians, translation metres), board frame -> world.
    px_per_square : int
        Texture resolution.
    thickness_m : float
        Distance of the back face behind the print (so the two never fight in the z-buffer).
    name : str

    Returns
    -------
    Mesh
        Four triangles: the printed face (the board's z = 0 plane, normal -z) textured with the
        print, and the back face (z = thickness_m, normal +z) plain paper (a texel of the white
        margin). The edges are left open.
    """
    b = parse_board_spec(spec)
    tex = board_texture(b, px_per_square)
    x0, y0, x1, y1 = b.extent_m()
    t = float(thickness_m)
    local = np.array([[x0, y0, 0.0], [x1, y0, 0.0], [x1, y1, 0.0], [x0, y1, 0.0],
                      [x0, y0, t], [x1, y0, t], [x1, y1, t], [x0, y1, t]])
    verts = transform_points(np.asarray(rt_world_board, dtype=np.float64), local)
    quad_uv = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    front = np.array([[0, 2, 1], [0, 3, 2]], dtype=np.int32)  # outward normal -z (see textured_quad)
    back = front[:, ::-1] + 4  # the back face, thickness_m behind the print
    th, tw = tex.shape[:2]
    paper = np.array([0.25 * px_per_square / tw, 0.25 * px_per_square / th])  # inside the white margin
    uv = np.concatenate([quad_uv[front], np.broadcast_to(paper, (2, 3, 2))])
    return Mesh(verts, np.concatenate([front, back]), uv, tex, name)


def board_corners_world(spec: BoardSpec | str, rt_world_board) -> np.ndarray:
    """Board corners in the world.

    Parameters
    ----------
    spec : BoardSpec or str
    rt_world_board : (6,) or (F, 6) float64

    Returns
    -------
    corners_world : (N, 3) or (F, N, 3) float64, metres
    """
    b = parse_board_spec(spec)
    rt = np.asarray(rt_world_board, dtype=np.float64)
    return transform_points(rt[..., None, :], b.object_points())


def board_visibility(rig: Rig, spec: BoardSpec | str, rt_world_board, *, margin_px: float = 3.0,
                     max_view_deg: float = 75.0) -> np.ndarray:
    """Fraction of the board's corners each camera sees (0 for a board seen edge-on or from behind).

    Parameters
    ----------
    rig : calibration.rig.Rig
    spec : BoardSpec or str
    rt_world_board : (F, 6) float64
    margin_px : float
        Corners closer than this to the image border count as not seen.
    max_view_deg : float
        Boards seen more obliquely than this (angle between the printed face's normal and the
        direction to the camera) count as not seen.

    Returns
    -------
    fraction : (F, C) float64 in [0, 1]
    """
    rt = np.atleast_2d(np.asarray(rt_world_board, dtype=np.float64))
    pts = board_corners_world(spec, rt)  # (F, N, 3)
    R = rodrigues_to_matrix(rt[:, :3])
    normal = -R[:, :, 2]  # printed face normal, world
    centre = pts.mean(axis=1)
    out = np.zeros((rt.shape[0], len(rig)))
    cos_max = np.cos(np.radians(max_view_deg))
    for j, cam in enumerate(rig):
        to_cam = cam.center_world[None, :] - centre
        cosang = np.einsum("fi,fi->f", to_cam, normal) / np.linalg.norm(to_cam, axis=1)
        z = cam.to_camera(pts)[..., 2]
        q = cam.project_world(pts)
        inside = cam.in_image(q, margin=margin_px) & (z > 0.05)
        out[:, j] = np.where(cosang > cos_max, inside.mean(axis=1), 0.0)
    return out


def _axes_meeting_point(rig: Rig) -> np.ndarray | None:
    """Least-squares point closest to all optical axes, or None if they are near parallel."""
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for cam in rig:
        d = cam.R_cam_world[2]
        M = np.eye(3) - np.outer(d, d)
        A += M
        b += M @ cam.center_world
    w = np.linalg.eigvalsh(A)
    if w[0] < 0.05 * len(rig):
        return None
    return np.linalg.solve(A, b)


def _random_rotation(rng: np.random.Generator, axis_perp_to: np.ndarray | None, angle: float) -> np.ndarray:
    if axis_perp_to is None:
        a = rng.normal(size=3)
    else:
        a = np.cross(axis_perp_to, rng.normal(size=3))
    return rodrigues_to_matrix(a / np.linalg.norm(a) * angle)


def board_poses(
    rig: Rig,
    spec: BoardSpec | str,
    n_frames: int,
    seed: int = 0,
    *,
    max_tilt_deg: float = 50.0,
    max_roll_deg: float = 30.0,
    size_range=(0.25, 0.8),
    partial_fraction: float = 0.15,
    single_fraction: float = 0.3,
    min_distance_m: float = 0.25,
) -> np.ndarray:
    """Board poses for a calibration video: varied, mostly in view of several cameras.

    Each frame is one of three kinds, drawn at random:

    * **shared** (most frames): every corner inside the image of a primary camera and of its
      neighbouring cameras (those whose optical axes are within 60 degrees of the primary's, or
      the nearest one), facing their mean centre, tilted by up to ``max_tilt_deg``; for
      converging cameras (a ring) the board goes between the viewers and the point where the
      optical axes meet, so its size there is set by the rig, not by ``size_range``;
    * **single** (``single_fraction``): every corner inside one camera's image, near or far;
    * **partial** (``partial_fraction``): 30-85 % of the corners inside one camera's image.

    The board's apparent width in the primary camera is ``size_range`` (fractions of the image
    width), which sets near and far. The in-plane rotation stays within ``max_roll_deg`` of
    upright so chessboard detectors keep the printed orientation. Candidates are drawn until
    one meets its kind's visibility rule (at most 300 tries; then the best is kept).

    Parameters
    ----------
    rig : calibration.rig.Rig
    spec : BoardSpec or str
    n_frames : int
    seed : int
    max_tilt_deg, max_roll_deg : float, degrees
    size_range : (float, float)
        Apparent board width (print, including margin) as a fraction of the image width.
    partial_fraction, single_fraction : float
        Probabilities of the partial and single kinds (the rest are shared).
    min_distance_m : float
        No board closer than this to any camera centre.

    Returns
    -------
    rt_world_board : (n_frames, 6) float64
    """
    b = parse_board_spec(spec)
    if not (isinstance(n_frames, (int, np.integer)) and n_frames >= 0):
        raise InputError(f"board_poses: n_frames must be a non-negative integer, got {n_frames!r}")
    if len(rig) == 0:
        raise InputError("board_poses: the rig has no cameras")
    lo_f, hi_f = (float(v) for v in size_range)
    if not (0 < lo_f < hi_f <= 1.5):
        raise InputError(f"board_poses: size_range must satisfy 0 < lo < hi <= 1.5, got {size_range!r}")
    rng = np.random.default_rng([int(seed), 11])
    cams = list(rig)
    n_cam = len(cams)
    axes = np.stack([c.R_cam_world[2] for c in cams])
    centres = np.stack([c.center_world for c in cams])
    meet = _axes_meeting_point(rig)
    x0, y0, x1, y1 = b.extent_m()
    print_w = x1 - x0
    centre_board = np.array([(b.corners_per_row - 1) * b.square_m / 2, (b.corners_per_col - 1) * b.square_m / 2, 0.0])
    neighbours = []
    for i in range(n_cam):
        ang = np.degrees(np.arccos(np.clip(axes @ axes[i], -1, 1)))
        near = [j for j in range(n_cam) if j != i and ang[j] < 60.0]
        if not near and n_cam > 1:
            near = [int(np.argsort(ang)[1])]
        neighbours.append([i] + near)
    order = np.concatenate([rng.permutation(n_cam) for _ in range(n_frames // max(n_cam, 1) + 1)])
    out = np.zeros((n_frames, 6))
    for f in range(n_frames):
        i = int(order[f])
        u = rng.uniform()
        kind = "partial" if u < partial_fraction else ("single" if u < partial_fraction + single_fraction else "shared")
        if n_cam == 1 and kind == "shared":
            kind = "single"
        best, best_score = None, -np.inf
        for _ in range(300):
            rt, score = _candidate(rng, b, cams, i, neighbours[i], kind, centres, meet, print_w, centre_board,
                                   lo_f, hi_f, max_tilt_deg, max_roll_deg, min_distance_m, rig)
            if score > best_score:
                best, best_score = rt, score
            if score >= 1.0:
                break
        out[f] = best
    return out


def _candidate(rng, b, cams, i, group, kind, centres, meet, print_w, centre_board, lo_f, hi_f,
               max_tilt_deg, max_roll_deg, min_distance_m, rig):
    cam = cams[i]
    W, H = cam.image_size
    fx = cam.intrinsics[0]
    frac = rng.uniform(lo_f, hi_f)
    depth = fx * print_w / (frac * W)
    if kind == "partial":
        # board centre near an image edge: 30-85 % of the corners end up inside
        s = rng.uniform(-0.3, 0.3) * frac * W
        x, y = rng.uniform(0.15, 0.85) * W, rng.uniform(0.15, 0.85) * H
        q = [np.array([s, y]), np.array([W - 1 - s, y]), np.array([x, s]), np.array([x, H - 1 - s])][rng.integers(4)]
    else:
        half = max(0.0, 0.5 - 0.5 * frac)
        q = np.array([W / 2 + rng.uniform(-half, half) * W, H / 2 + rng.uniform(-half, half) * H * 0.9])
    # direction through q (pinhole approximation: q only sets where the board goes)
    ray = np.concatenate([(q - cam.intrinsics[2:4]) / cam.intrinsics[:2], [1.0]])
    P = cam.center_world + depth * (cam.R_cam_world.T @ ray)
    viewers = group if kind == "shared" else [i]
    V = centres[viewers].mean(axis=0)
    if kind == "shared" and meet is not None:
        # converging cameras (rings): between the viewers and the point their axes meet, as near
        # to the viewers as the shared field of view allows (the visibility test decides)
        d = meet - V
        jitter = rng.normal(size=3) * 0.12 * np.linalg.norm(d)
        P = V + rng.uniform(0.2, 1.05) * d + (jitter - (jitter @ d) / (d @ d) * d)
    # board axes = axes of a camera at V looking at P (x right, y down, z into the board)
    R_base = rodrigues_to_matrix(look_at(V, P)[:3]).T  # columns: board axes in the world
    tilt = np.radians(max_tilt_deg) * np.sqrt(rng.uniform())
    R_tilt = _random_rotation(rng, np.array([0.0, 0.0, 1.0]), tilt)
    R_roll = rodrigues_to_matrix(np.array([0.0, 0.0, np.radians(rng.uniform(-max_roll_deg, max_roll_deg))]))
    R = R_base @ R_tilt @ R_roll
    t = P - R @ centre_board
    rt = np.concatenate([matrix_to_rodrigues(R), t])
    corners = transform_points(rt, b.object_points())
    dist = np.linalg.norm(corners[None, :, :] - centres[:, None, :], axis=2).min()
    if dist < min_distance_m:
        return rt, -1.0
    vis = board_visibility(rig, b, rt[None], max_view_deg=70.0)[0]
    if kind == "partial":
        v = vis[i]
        score = 1.0 if 0.3 <= v <= 0.85 else 0.5 - abs(v - 0.6)
    elif kind == "single":
        score = vis[i]
    else:
        need = vis[viewers]
        score = float(need.min()) if len(viewers) > 1 else float(need[0])
        if (vis >= 1.0).sum() < min(2, len(cams)):
            score = min(score, 0.99)
    return rt, score


def blur_plan(n_frames: int, seed: int = 0, fraction: float = 0.15) -> np.ndarray:
    """Which frames of a board video are motion-blurred.

    Returns
    -------
    blurred : (n_frames,) bool
    """
    rng = np.random.default_rng([int(seed), 13])
    return rng.uniform(size=int(n_frames)) < fraction


def background_image(size, seed: int = 0) -> np.ndarray:
    """A static, cluttered but smooth background (a "room") for board frames.

    Parameters
    ----------
    size : (W, H) pixels
    seed : int

    Returns
    -------
    image : (H, W, 3) uint8 BGR
    """
    W, H = size
    rng = np.random.default_rng([int(seed), 17])
    grey = np.zeros((H, W), np.float32)
    for frac, amp in ((0.12, 40.0), (0.04, 20.0), (0.012, 8.0)):  # blob sizes as fractions of the width
        sigma = frac * max(W, H)
        blobs = cv2.GaussianBlur(rng.normal(size=(H, W)).astype(np.float32), (0, 0), sigma, borderType=cv2.BORDER_REFLECT)
        grey += amp * blobs / max(float(blobs.std()), 1e-6)
    tint = rng.normal(size=(3, 3, 3)).astype(np.float32) * 12.0  # a faint, slowly varying colour cast
    img = grey[:, :, None] + cv2.resize(tint, (W, H), interpolation=cv2.INTER_CUBIC)
    img += rng.uniform(80.0, 130.0)
    return np.clip(img, 0, 255).astype(np.uint8)


def _blur_offsets(seed: int, frame: int, n_sub: int, max_shift_m: float, max_rot_deg: float) -> list[np.ndarray]:
    """Small motions (rt, board frame) spread symmetrically around the frame's pose."""
    rng = np.random.default_rng([int(seed), 19, int(frame)])
    d = rng.normal(size=3)
    d /= np.linalg.norm(d)
    a = rng.normal(size=3)
    a /= np.linalg.norm(a)
    shift = d * rng.uniform(0.3, 1.0) * max_shift_m
    rot = a * np.radians(rng.uniform(0.3, 1.0) * max_rot_deg)
    return [np.concatenate([rot * s, shift * s]) for s in np.linspace(-0.5, 0.5, n_sub)]


def render_board_view(camera: Camera, spec: BoardSpec | str, rt_world_board, *, background=None,
                      supersample: int = 3, px_per_square: int = 64, ambient: float = 0.45,
                      diffuse: float = 0.55, light_dir_world=None, extra_meshes: Sequence[Mesh] = ()):
    """Render one board view (no noise, no blur).

    Parameters
    ----------
    camera : calibration.camera.Camera
    spec : BoardSpec or str
    rt_world_board : (6,) float64
    background : (H, W, 3) uint8 or None (grey)
    supersample, px_per_square, ambient, diffuse, light_dir_world
        See :func:`markerless.synthetic.raster.render` (None lights from the camera).
    extra_meshes : sequence of Mesh
        Other objects in the scene (occluders).

    Returns
    -------
    markerless.synthetic.raster.RenderResult
    """
    mesh = board_mesh(spec, rt_world_board, px_per_square=px_per_square)
    return render(
        [mesh, *extra_meshes],
        camera,
        light_dir_world=light_dir_world,
        ambient=ambient,
        diffuse=diffuse,
        supersample=supersample,
        background_image=background,
        shading="flat",
    )


def iter_board_frames(
    rig: Rig,
    spec: BoardSpec | str,
    rt_world_board,
    *,
    seed: int = 0,
    noise_sigma: float = 1.5,
    blurred=None,
    blur_shift_m: float = 0.03,
    blur_rot_deg: float = 3.0,
    n_sub: int = 5,
    supersample: int = 3,
    px_per_square: int = 64,
    backgrounds: bool = True,
    cameras: Sequence[str] | None = None,
) -> Iterator[tuple[int, dict[str, np.ndarray]]]:
    """Render a board video frame by frame, every camera.

    Parameters
    ----------
    rig : calibration.rig.Rig
    spec : BoardSpec or str
    rt_world_board : (F, 6) float64
        Board pose per frame (the pose at mid-exposure for blurred frames).
    seed : int
        Seeds the noise, the blur motions and the backgrounds; same seed, same bytes.
    noise_sigma : float
        Gaussian sensor noise, grey levels (0 for none).
    blurred : (F,) bool or None
        Frames rendered with motion blur (see :func:`blur_plan`); None for none.
    blur_shift_m, blur_rot_deg : float
        Largest board motion during one exposure (translation, rotation), drawn per frame;
        ``n_sub`` sub-frames spread symmetrically about the frame's pose are averaged.
    supersample, px_per_square : int
    backgrounds : bool
        Static random background per camera (else flat grey).
    cameras : sequence of str or None
        Render only these cameras (default all).

    Yields
    ------
    (frame, images) : int, dict camera name -> (H, W, 3) uint8 BGR
    """
    b = parse_board_spec(spec)
    rt = np.atleast_2d(np.asarray(rt_world_board, dtype=np.float64))
    n = rt.shape[0]
    blurred = np.zeros(n, bool) if blurred is None else np.asarray(blurred, dtype=bool)
    if blurred.shape != (n,):
        raise InputError(f"iter_board_frames: blurred must have shape ({n},), got {blurred.shape}")
    names = list(rig.names) if cameras is None else list(cameras)
    bgs = {
        name: (background_image(rig[name].image_size, seed * 1000 + rig.index(name)) if backgrounds else None)
        for name in names
    }
    for f in range(n):
        images = {}
        poses = [rt[f]]
        if blurred[f]:
            poses = [compose_rt(rt[f], d) for d in _blur_offsets(seed, f, n_sub, blur_shift_m, blur_rot_deg)]
        for name in names:
            cam = rig[name]
            if len(poses) == 1:
                img = render_board_view(cam, b, poses[0], background=bgs[name], supersample=supersample,
                                        px_per_square=px_per_square).image
            else:
                img = motion_blur([
                    render_board_view(cam, b, p, background=bgs[name], supersample=supersample,
                                      px_per_square=px_per_square).colour
                    for p in poses
                ])
            if noise_sigma > 0:
                img = add_sensor_noise(img, noise_sigma, np.random.default_rng([int(seed), 23, f, rig.index(name)]))
            images[name] = img
        yield f, images


def render_board_frames(rig: Rig, spec: BoardSpec | str, rt_world_board, **kwargs) -> dict[str, np.ndarray]:
    """All frames of :func:`iter_board_frames` in memory (for short videos and tests).

    Returns
    -------
    frames : dict camera name -> (F, H, W, 3) uint8
    """
    acc: dict[str, list[np.ndarray]] = {}
    for _, images in iter_board_frames(rig, spec, rt_world_board, **kwargs):
        for k, v in images.items():
            acc.setdefault(k, []).append(v)
    return {k: np.stack(v) for k, v in acc.items()}


def boards_truth_doc(spec: BoardSpec | str, rt_world_board, frames=None) -> dict:
    """The ``truth/boards.json`` document (write it with ``capture.jsonfile.write_json``).

    Parameters
    ----------
    spec : BoardSpec or str
    rt_world_board : (F, 6) float64
    frames : (F,) int or None
        Take frame index of each pose (default 0..F-1).

    Returns
    -------
    dict
        ``{"format": "markerless.boards", "version": 1, "board": spec,
        "frames": [{"frame": i, "rt_world_board": [6 floats]}, ...]}``.
    """
    b = parse_board_spec(spec)
    rt = np.atleast_2d(np.asarray(rt_world_board, dtype=np.float64))
    idx = np.arange(rt.shape[0]) if frames is None else np.asarray(frames, dtype=np.int64)
    if idx.shape != (rt.shape[0],):
        raise InputError(f"boards_truth_doc: {idx.size} frame indices for {rt.shape[0]} poses")
    return {
        "format": BOARDS_FORMAT,
        "version": BOARDS_VERSION,
        "board": b.spec,
        "frames": [{"frame": int(i), "rt_world_board": [float(v) for v in r]} for i, r in zip(idx, rt)],
    }
