"""What the face should look like in a view, and how much to trust each sample.

The tracker compares the warped image (the shape-free texture of the current frame) with a
prediction that is linear in a few coefficients per view::

    predicted(s) = albedo(s) * sum_k L_k Y_k(n(s)) + b   (+ sum_j c_j Phi_j(s))

``Y`` are the nine real spherical harmonics up to order 2 of the sample's model-frame normal
(:func:`sh_basis`): a convex Lambertian surface under any distant lighting, attached shadows
included, reflects within a few per cent of such a combination (Basri and Jacobs, "Lambertian
reflectance and linear subspaces", 2003), so a light that moves, dims or changes colour, and the
head turning under a fixed light, are nine numbers per view and frame, and a camera's gain and
offset are ``L_0`` and ``b``. The albedo is the face's own texture, learnt on the take
(:mod:`tracking.face.tracker.appearance`); ``Phi_j`` are optional eigen-textures.

Robust weights (:func:`robust_weights`): residuals are scaled by a robust noise level (the
median absolute deviation) and weighted by Huber's function in the coarse levels (convex: it
cannot lose a face that starts far off) and Tukey's biweight in the fine ones (samples more than
4.685 noise levels off, where a hand or hair covers the face or a highlight moves, get no weight
at all).
"""

from __future__ import annotations

import numpy as np

from capture.errors import InputError

__all__ = ["sh_basis", "appearance_basis", "initial_light", "robust_scale", "robust_weights", "robust_cost", "N_LIGHT", "N_SH"]

#: Spherical-harmonic lighting terms per view.
N_SH = 9
#: Lighting coefficients of :func:`appearance_basis` before any eigen-textures: 9 SH terms and a bias.
N_LIGHT = N_SH + 1

_TUKEY_C = 4.685
_HUBER_K = 1.345


def sh_basis(normals: np.ndarray) -> np.ndarray:
    """The nine real spherical harmonics (orders 0-2, unnormalised) of unit normals.

    Parameters
    ----------
    normals : (N, 3) float64, unit

    Returns
    -------
    (N, 9) float64: ``1, nx, ny, nz, nx ny, nx nz, ny nz, nx^2 - ny^2, 3 nz^2 - 1``
    """
    n = np.asarray(normals, dtype=np.float64)
    x, y, z = n[:, 0], n[:, 1], n[:, 2]
    return np.stack([np.ones_like(x), x, y, z, x * y, x * z, y * z, x * x - y * y, 3 * z * z - 1], axis=1)


def appearance_basis(albedo: np.ndarray, sh: np.ndarray, eigen: np.ndarray | None = None) -> np.ndarray:
    """The columns the predicted texture is a combination of.

    Parameters
    ----------
    albedo : (N,) float64
        The face's texture (grey in [0, 1]; NaN where unknown).
    sh : (N, 9) float64
        :func:`sh_basis` of the samples' normals.
    eigen : (K, N) float64, optional
        Eigen-textures.

    Returns
    -------
    (N, 10 + K) float64: ``albedo * Y_0 .. albedo * Y_8, 1, Phi_1 .. Phi_K``
    """
    a = np.asarray(albedo, dtype=np.float64)
    cols = [a[:, None] * np.asarray(sh, dtype=np.float64), np.ones((a.shape[0], 1))]
    if eigen is not None and len(eigen):
        cols.append(np.asarray(eigen, dtype=np.float64).T)
    return np.concatenate(cols, axis=1)


def initial_light(n_extra: int = 0) -> np.ndarray:
    """Coefficients that predict the albedo itself: ``(N_LIGHT + n_extra,)``, ``L_0 = 1``."""
    c = np.zeros(N_LIGHT + int(n_extra))
    c[0] = 1.0
    return c


def robust_scale(residuals: np.ndarray, floor: float = 2e-3) -> float:
    """Noise level of residuals: 1.4826 x the median absolute deviation from the median (at least ``floor``)."""
    r = np.asarray(residuals, dtype=np.float64)
    if r.size == 0:
        return floor
    med = np.median(r)
    return max(float(1.4826 * np.median(np.abs(r - med))), floor)


def robust_weights(z: np.ndarray, kind: str = "tukey") -> np.ndarray:
    """IRLS weights of residuals in noise units.

    Parameters
    ----------
    z : (N,) float64, residual / noise level
    kind : {"tukey", "huber", "l2"}

    Returns
    -------
    (N,) float64 in [0, 1]
    """
    a = np.abs(np.asarray(z, dtype=np.float64))
    if kind == "tukey":
        u = a / _TUKEY_C
        return np.where(u < 1.0, (1.0 - u * u) ** 2, 0.0)
    if kind == "huber":
        return np.where(a <= _HUBER_K, 1.0, _HUBER_K / np.maximum(a, 1e-12))
    if kind == "l2":
        return np.ones_like(a)
    raise InputError(f"robust_weights: kind must be 'tukey', 'huber' or 'l2', got {kind!r}")


def robust_cost(z: np.ndarray, kind: str = "tukey") -> np.ndarray:
    """Twice the robust loss of residuals in noise units (``z**2`` near zero, like the weights).

    Parameters
    ----------
    z : (N,) float64, residual / noise level
    kind : {"tukey", "huber", "l2"}

    Returns
    -------
    (N,) float64: Tukey ``c**2 / 3 (1 - (1 - (z / c)**2)**3)``, capped at ``c**2 / 3``; Huber
    ``z**2`` within ``k`` and ``2 k |z| - k**2`` beyond; ``z**2``.
    """
    a = np.abs(np.asarray(z, dtype=np.float64))
    if kind == "tukey":
        u = np.minimum(a / _TUKEY_C, 1.0)
        return _TUKEY_C**2 / 3.0 * (1.0 - (1.0 - u * u) ** 3)
    if kind == "huber":
        return np.where(a <= _HUBER_K, a * a, 2.0 * _HUBER_K * a - _HUBER_K**2)
    if kind == "l2":
        return a * a
    raise InputError(f"robust_cost: kind must be 'tukey', 'huber' or 'l2', got {kind!r}")
