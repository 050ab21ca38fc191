"""Virtual camera rigs with realistic intrinsics and mild distortion.

World frame: right-handed, metres, Y up. Cameras are OpenCV cameras (+Z forward, +X right,
+Y down); a camera set up by :func:`look_at` has its image +Y along the world's downward
direction (projected), so the world's vertical appears vertical.

Intrinsics: focal length from the horizontal field of view (default 60 degrees, jittered a
little per camera), ``fy`` within 0.2 % of ``fx``, principal point within 1.5 % of the image size
from the centre, and (``distortion=True``) mild distortion drawn per camera: ``k1`` in
[-0.1, 0.1], ``k2`` in [-0.05, 0.05], ``p1, p2`` in [-1e-3, 1e-3], ``k3`` in [-0.01, 0.01] and, for
the rational models, ``k4..k6`` small; each draw is checked to be invertible (``unproject``
converges and ``project(unproject(q)) == q``) over the whole image with a margin, and redrawn
otherwise. The same seed gives the same rig.
"""

from __future__ import annotations

import numpy as np

from calibration.camera import LENS_MODELS, Camera, project, unproject
from calibration.rig import Rig
from calibration.rotation import matrix_to_rodrigues, rodrigues_to_matrix
from capture.errors import InputError

__all__ = ["look_at", "intrinsics_for", "stereo_rig", "ring_rig", "random_distortion", "lens_is_invertible"]

_UP = np.array([0.0, 1.0, 0.0])


def look_at(center_world, target_world, up_world=_UP) -> np.ndarray:
    """``rt_cam_world`` of a camera at ``center_world`` looking at ``target_world``.

    Parameters
    ----------
    center_world, target_world : (3,) float64, metres, world frame
    up_world : (3,) float64
        World "up"; the camera's image +Y (down) is along ``-up`` projected onto the image plane.

    Returns
    -------
    rt_cam_world : (6,) float64
        Rodrigues vector (radians) then translation (metres).
    """
    c = np.asarray(center_world, dtype=np.float64)
    z = np.asarray(target_world, dtype=np.float64) - c
    if np.linalg.norm(z) == 0:
        raise InputError("look_at: the camera centre and the target coincide")
    z = z / np.linalg.norm(z)
    x = np.cross(z, np.asarray(up_world, dtype=np.float64))
    if np.linalg.norm(x) < 1e-9:
        raise InputError("look_at: the viewing direction is parallel to 'up'; give another up vector")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])  # rows: camera axes in world coordinates (R_cam_world)
    return np.concatenate([matrix_to_rodrigues(R), -R @ c])


def random_distortion(model: str, rng: np.random.Generator, scale: float = 1.0) -> np.ndarray:
    """Mild distortion terms for ``model`` (OpenCV order), scaled by ``scale``.

    Returns
    -------
    dist : (D,) float64
    """
    D = LENS_MODELS[model]
    full = np.zeros(12)
    full[0] = rng.uniform(-0.1, 0.1)  # k1
    full[1] = rng.uniform(-0.05, 0.05)  # k2
    full[2:4] = rng.uniform(-1e-3, 1e-3, 2)  # p1, p2
    full[4] = rng.uniform(-0.01, 0.01)  # k3
    full[5] = rng.uniform(-0.02, 0.02)  # k4 (denominator)
    full[6:8] = rng.uniform(-0.005, 0.005, 2)  # k5, k6
    full[8:12] = rng.uniform(-5e-4, 5e-4, 4)  # s1..s4 (thin prism)
    return full[:D] * scale


def lens_is_invertible(size: tuple[int, int], model: str, intrinsics, margin_px: float = 2.0, n: int = 41) -> bool:
    """True when ``unproject`` converges and round-trips on a grid over the image (+ margin).

    Parameters
    ----------
    size : (W, H) pixels
    model : str
    intrinsics : (4+D,) float64
    margin_px : float
        The grid extends this far beyond the image edges.
    n : int
        Grid points per side.
    """
    W, H = size
    gx, gy = np.meshgrid(np.linspace(-0.5 - margin_px, W - 0.5 + margin_px, n),
                         np.linspace(-0.5 - margin_px, H - 0.5 + margin_px, n))
    q = np.stack([gx, gy], axis=-1).reshape(-1, 2)
    ray = unproject(q, model, intrinsics)
    if not np.all(np.isfinite(ray)):
        return False
    back = project(ray, model, intrinsics)
    return bool(np.max(np.abs(back - q)) < 1e-6)


def intrinsics_for(size, model: str, rng: np.random.Generator, *, hfov_deg: float = 60.0,
                   distortion: bool = True, jitter: bool = True) -> np.ndarray:
    """Realistic intrinsics ``(fx, fy, cx, cy, dist...)`` for an image of ``size`` = (W, H).

    Parameters
    ----------
    size : (int, int) pixels
    model : str
        One of ``calibration.camera.LENS_MODELS``.
    rng : numpy.random.Generator
    hfov_deg : float
        Nominal horizontal field of view, degrees (jittered by +-3 % when ``jitter``).
    distortion : bool
        Draw mild distortion (else all distortion terms are 0).
    jitter : bool
        Perturb focal length, aspect and principal point.

    Returns
    -------
    intrinsics : (4+D,) float64
    """
    if model not in LENS_MODELS:
        raise InputError(f"model: unknown lens model {model!r}; use one of {', '.join(LENS_MODELS)}")
    W, H = size
    if not (0 < hfov_deg < 150):
        raise InputError(f"hfov_deg must be in (0, 150) degrees, got {hfov_deg}")
    for _ in range(100):
        f = (W / 2.0) / np.tan(np.radians(hfov_deg) / 2.0)
        fx = f * (1.0 + (rng.uniform(-0.03, 0.03) if jitter else 0.0))
        fy = fx * (1.0 + (rng.uniform(-0.002, 0.002) if jitter else 0.0))
        cx = (W - 1) / 2.0 + (rng.uniform(-0.015, 0.015) * W if jitter else 0.0)
        cy = (H - 1) / 2.0 + (rng.uniform(-0.015, 0.015) * H if jitter else 0.0)
        dist = random_distortion(model, rng) if distortion else np.zeros(LENS_MODELS[model])
        k = np.concatenate([[fx, fy, cx, cy], dist])
        if LENS_MODELS[model] == 0 or not distortion or lens_is_invertible((W, H), model, k, margin_px=0.1 * W):
            return k
    raise InputError(f"could not draw an invertible {model} lens for {W}x{H}")  # pragma: no cover


def _check_size(size) -> tuple[int, int]:
    try:
        W, H = (int(s) for s in size)
    except (TypeError, ValueError):
        raise InputError(f"size must be (width, height) in pixels, got {size!r}") from None
    if W < 16 or H < 16:
        raise InputError(f"size must be at least 16x16 pixels, got {size!r}")
    return W, H


def _small_rotation(rng: np.random.Generator, max_deg: float) -> np.ndarray:
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    return rodrigues_to_matrix(axis * np.radians(rng.uniform(0, max_deg)))


def _perturb(rt: np.ndarray, R_delta: np.ndarray) -> np.ndarray:
    """Rotate a camera about its own centre: R' = R_delta @ R."""
    R = rodrigues_to_matrix(rt[:3])
    c = -R.T @ rt[3:]
    R2 = R_delta @ R
    return np.concatenate([matrix_to_rodrigues(R2), -R2 @ c])


def stereo_rig(
    size=(640, 480),
    baseline_m: float = 0.12,
    model: str = "opencv8",
    distortion: bool = True,
    seed: int = 0,
    *,
    hfov_deg: float = 60.0,
    height_m: float = 1.2,
    distance_m: float = 1.0,
    toe_in_deg: float = 0.0,
    sizes=None,
    names=("cam0", "cam1"),
) -> Rig:
    """Two cameras side by side looking the same way (a stereo pair).

    The cameras sit at ``(-baseline/2, height, distance)`` and ``(+baseline/2, height,
    distance)`` (cam0 on the left as seen from behind the cameras) and look along world -Z,
    pitched down towards the height ``height - 0.1 distance`` at ``z = 0``; each is then turned by
    a random rotation of up to 0.5 degree and by ``toe_in_deg`` inwards.

    Parameters
    ----------
    size : (int, int)
        ``(W, H)`` of both cameras (``sizes`` overrides per camera, e.g. ``((640, 480), (320, 240))``).
    baseline_m : float
        Distance between the optical centres, metres.
    model : str
        Lens model of both cameras.
    distortion : bool
        Mild random distortion (else all terms 0).
    seed : int
    hfov_deg, height_m, distance_m, toe_in_deg : float
    names : (str, str)

    Returns
    -------
    calibration.rig.Rig
    """
    rng = np.random.default_rng([int(seed), 2])
    sizes = [_check_size(size)] * 2 if sizes is None else [_check_size(s) for s in sizes]
    if len(sizes) != 2 or len(names) != 2:
        raise InputError("stereo_rig: sizes and names need exactly two entries")
    if not baseline_m > 0:
        raise InputError(f"stereo_rig: baseline_m must be > 0, got {baseline_m}")
    target = np.array([0.0, height_m - 0.1 * distance_m, 0.0])
    cams = []
    for i, (name, sz) in enumerate(zip(names, sizes)):
        sign = -1.0 if i == 0 else 1.0
        c = np.array([sign * baseline_m / 2.0, height_m, distance_m])
        aim = target + np.array([sign * baseline_m / 2.0, 0.0, 0.0])
        rt = look_at(c, aim)
        toe = np.radians(toe_in_deg) * -sign
        rt = _perturb(rt, rodrigues_to_matrix(np.array([0.0, toe, 0.0])) @ _small_rotation(rng, 0.5))
        k = intrinsics_for(sz, model, rng, hfov_deg=hfov_deg, distortion=distortion)
        cams.append(Camera(name, sz, model, k, rt))
    return Rig(tuple(cams), {"synthetic": {"kind": "stereo", "seed": int(seed), "baseline_m": float(baseline_m)}})


def ring_rig(
    n: int = 4,
    radius_m: float = 3.0,
    height_m: float = 1.6,
    size=(320, 240),
    model: str = "opencv8",
    seed: int = 0,
    *,
    target=(0.0, 1.0, 0.0),
    distortion: bool = True,
    hfov_deg: float = 60.0,
    start_deg: float = 0.0,
    names=None,
) -> Rig:
    """``n`` cameras evenly spaced on a horizontal circle, all looking at ``target``.

    Camera ``i`` sits at azimuth ``start_deg + 360 i / n`` (0 degrees is on the +Z axis, 90 on +X),
    at ``radius_m`` from the vertical axis through the origin and ``height_m`` above the floor,
    with a random ~1 degree extra rotation and +-3 % radius/height jitter.

    Parameters
    ----------
    n : int (>= 2)
    radius_m, height_m : float, metres
    size : (int, int) pixels
    model : str
    seed : int
    target : (3,) float64, metres, world frame
    distortion : bool
    hfov_deg : float
    start_deg : float
    names : sequence of str or None (default cam0..cam{n-1})

    Returns
    -------
    calibration.rig.Rig
    """
    if not (isinstance(n, (int, np.integer)) and n >= 2):
        raise InputError(f"ring_rig: n must be an integer >= 2, got {n!r}")
    if not radius_m > 0:
        raise InputError(f"ring_rig: radius_m must be > 0, got {radius_m}")
    sz = _check_size(size)
    names = [f"cam{i}" for i in range(n)] if names is None else list(names)
    if len(names) != n:
        raise InputError(f"ring_rig: {len(names)} names for {n} cameras")
    rng = np.random.default_rng([int(seed), 4, int(n)])
    target = np.asarray(target, dtype=np.float64)
    cams = []
    for i in range(n):
        az = np.radians(start_deg + 360.0 * i / n)
        r = radius_m * (1.0 + rng.uniform(-0.03, 0.03))
        h = height_m * (1.0 + rng.uniform(-0.03, 0.03))
        c = np.array([r * np.sin(az), h, r * np.cos(az)])
        rt = _perturb(look_at(c, target), _small_rotation(rng, 1.0))
        k = intrinsics_for(sz, model, rng, hfov_deg=hfov_deg, distortion=distortion)
        cams.append(Camera(names[i], sz, model, k, rt))
    return Rig(
        tuple(cams),
        {"synthetic": {"kind": "ring", "seed": int(seed), "radius_m": float(radius_m), "height_m": float(height_m)}},
    )
