"""Projection uncertainty of a solved camera (mrcal).

mrcal propagates the pixel noise of the corner observations (estimated from the solve's
residuals) through the optimum to the projection of any point given in the camera frame
(``mrcal.projection_uncertainty``, method ``mean-pcam``: the point is tied to the board frames, so
the uncertainty includes the camera's pose relative to them). The figures here are 1-sigma, in
pixels, at a stated distance from the camera (by default the median distance of the boards in
the calibration: the uncertainty grows away from where the boards were).
"""

from __future__ import annotations

import math

import mrcal
import numpy as np

from capture.errors import CalibrationError

__all__ = [
    "projection_covariance",
    "uncertainty_grid",
    "uncertainty_summary",
    "board_distance",
]


def projection_covariance(model: mrcal.cameramodel, points_cam: np.ndarray, *, atinfinity: bool = False) -> np.ndarray:
    """Covariance of the projection of camera-frame points.

    Parameters
    ----------
    model : mrcal.cameramodel
        A model with ``optimization_inputs`` (from :meth:`calibration.solve.Solution.cameramodel`
        or a ``.cameramodel`` file written by :func:`calibration.calibrate.calibrate`).
    points_cam : (..., 3) float64, board units (metres), camera frame
    atinfinity : bool
        Ignore the distance (directions only).

    Returns
    -------
    cov : (..., 2, 2) float64, pixels^2
    """
    p = np.ascontiguousarray(np.asarray(points_cam, dtype=np.float64))
    if model.optimization_inputs() is None:
        raise CalibrationError("projection uncertainty needs a camera model with optimization_inputs (from the solve)")
    return mrcal.projection_uncertainty(p, model, atinfinity=atinfinity, what="covariance")


def board_distance(model: mrcal.cameramodel) -> float:
    """Median distance (board units, metres) from the camera to the board centres it observed."""
    oi = model.optimization_inputs()
    icam = model.icam_intrinsics()
    idx = oi["indices_frame_camintrinsics_camextrinsics"]
    obs = oi["observations_board"]
    H, W = obs.shape[1:3]
    centre = np.array([(W - 1) / 2.0, (H - 1) / 2.0, 0.0]) * oi["calibration_object_spacing"]
    d = []
    for fi, ci, ce in idx:
        if ci != icam:
            continue
        p = mrcal.transform_point_rt(oi["rt_ref_frame"][fi], centre)
        if ce >= 0:
            p = mrcal.transform_point_rt(oi["rt_cam_ref"][ce], p)
        d.append(float(np.linalg.norm(p)))
    return float(np.median(d)) if d else 1.0


def uncertainty_grid(
    model: mrcal.cameramodel, *, distance_m: float | None = None, gridn: tuple[int, int] = (16, 9)
) -> tuple[np.ndarray, np.ndarray, float]:
    """Worst-direction 1-sigma projection uncertainty on a grid over the image.

    Parameters
    ----------
    model : mrcal.cameramodel with optimization_inputs
    distance_m : float, optional
        Distance of the points from the camera along their rays (board units, metres);
        default :func:`board_distance`.
    gridn : (int, int)
        Grid points across and down (including the image corners).

    Returns
    -------
    q : (gh, gw, 2) float64, pixels
        Grid pixel positions.
    sigma : (gh, gw) float64, pixels
        Worst-direction standard deviation; NaN where the pixel cannot be unprojected.
    distance_m : float
    """
    if distance_m is None:
        distance_m = board_distance(model)
    w, h = model.imagersize()
    xs = np.linspace(0, w - 1, gridn[0])
    ys = np.linspace(0, h - 1, gridn[1])
    q = np.stack(np.meshgrid(xs, ys), axis=-1)
    lens, intr = model.intrinsics()
    v = mrcal.unproject(np.ascontiguousarray(q), lens, intr, normalize=True)
    ok = np.all(np.isfinite(v), axis=-1)
    sigma = np.full(q.shape[:2], np.nan)
    if np.any(ok):
        sigma[ok] = mrcal.projection_uncertainty(
            np.ascontiguousarray(v[ok] * distance_m), model, what="worstdirection-stdev"
        )
    return q, sigma, float(distance_m)


def uncertainty_summary(model: mrcal.cameramodel, *, distance_m: float | None = None) -> dict:
    """Projection uncertainty at the image centre and corners.

    Parameters
    ----------
    model : mrcal.cameramodel with optimization_inputs
    distance_m : float, optional
        Default :func:`board_distance`.

    Returns
    -------
    dict
        ``centre_px`` (1-sigma, worst direction, at the image centre), ``corners_px`` (the
        largest of the four image corners), ``median_px`` (median over a 16x9 grid),
        ``distance_m``.
    """
    q, sigma, dist = uncertainty_grid(model, distance_m=distance_m, gridn=(17, 9))
    gh, gw = sigma.shape
    corners = [sigma[0, 0], sigma[0, -1], sigma[-1, 0], sigma[-1, -1]]

    def clean(v):
        v = float(v)
        return v if math.isfinite(v) else None

    fin = [c for c in corners if np.isfinite(c)]
    return {
        "centre_px": clean(sigma[gh // 2, gw // 2]),
        "corners_px": clean(max(fin)) if fin else None,
        "median_px": clean(np.nanmedian(sigma)) if np.any(np.isfinite(sigma)) else None,
        "distance_m": dist,
    }
