"""What the face should look like in a view, and how much to trust each sample.

The tracker compares the warped image (the shape-free texture of the current frame) with what
the face should look like there::

    predicted(s) = albedo(s) * (a + f . n(s) + max(0, k . n(s))) + b

``n(s)`` is the sample's normal in the model frame, ``albedo`` the face's own texture (learnt on
the take, :mod:`tracking.face.tracker.appearance`), and the eight lighting coefficients of a
view and frame (:data:`N_LIGHT`) are an ambient level ``a``, a soft fill ``f`` (linear in the
normal: light from a wide source, which for a Lambertian surface is the first-order spherical
harmonic term), a key light ``k`` (a distant point source: direction times strength, with its
attached shadow, where ``k . n < 0``) and an offset ``b`` (camera black level, flare). A light
moving, dimming or switching, and the head turning in a fixed light (which in the model frame is
the light moving), are changes of these eight numbers. The model is linear in the coefficients
once the key light's lit side is fixed, so :func:`appearance_basis` gives the columns at the
current coefficients and the solver treats them like any linear term, recomputing the lit side
at each iteration. (A second-order spherical-harmonic basis, the usual linear model of Lambertian
lighting, leaves twice the residual along the shadow line of a hard key light, across the nose.)

Robust weights (:func:`robust_weights`): residuals are scaled by a robust noise level (the
median absolute deviation) and weighted by Huber's function in the coarse levels (convex: it
cannot lose a face that starts far off) and Tukey's biweight in the fine ones (samples more than
4.685 noise levels off, where a hand or hair covers the face or a highlight moves, get no weight
at all).
"""

from __future__ import annotations

import numpy as np

from capture.errors import InputError

__all__ = ["N_LIGHT", "shading", "appearance_basis", "initial_light", "fit_light", "FixedBasis", "robust_scale",
           "robust_weights", "robust_cost"]

#: Lighting coefficients per view and frame: ambient, fill (3), key (3), offset.
N_LIGHT = 8

_TUKEY_C = 4.685
_HUBER_K = 1.345


def shading(normals: np.ndarray, light: np.ndarray) -> np.ndarray:
    """``a + f . n + max(0, k . n)`` per sample.

    Parameters
    ----------
    normals : (N, 3) float64, unit, model frame
    light : (8,) float64, the lighting coefficients (offset not used)

    Returns
    -------
    (N,) float64
    """
    n = np.asarray(normals, dtype=np.float64)
    c = np.asarray(light, dtype=np.float64)
    return c[0] + n @ c[1:4] + np.maximum(0.0, n @ c[4:7])


def appearance_basis(albedo: np.ndarray, normals: np.ndarray, light: np.ndarray) -> np.ndarray:
    """The columns of the predicted texture at the current lighting (its lit side).

    Parameters
    ----------
    albedo : (N,) float64 (NaN where unknown)
    normals : (N, 3) float64, unit, model frame
    light : (8,) float64

    Returns
    -------
    (N, 8) float64 ``B`` with ``B @ light`` the predicted texture and ``B`` its derivative in the
    coefficients: ``albedo, albedo n, albedo n [k . n >= 0], 1``
    """
    a = np.asarray(albedo, dtype=np.float64)[:, None]
    n = np.asarray(normals, dtype=np.float64)
    lit = (n @ np.asarray(light, dtype=np.float64)[4:7] >= 0)[:, None]  # with no key light yet, all lit: it can grow
    return np.concatenate([a, a * n, a * n * lit, np.ones_like(a)], axis=1)


def initial_light() -> np.ndarray:
    """Coefficients that predict the albedo itself: ``a = 1``, the rest 0."""
    c = np.zeros(N_LIGHT)
    c[0] = 1.0
    return c


def _key_starts() -> np.ndarray:
    az = np.radians([-75, -40, 0, 40, 75])
    el = np.radians([-20, 25, 60])
    d = [(np.cos(e) * np.sin(a), np.sin(e), np.cos(e) * np.cos(a)) for a in az for e in el]
    return np.array(d)


def fit_light(texture: np.ndarray, albedo: np.ndarray, normals: np.ndarray, weights: np.ndarray | None = None,
              start: np.ndarray | None = None, iterations: int = 6) -> tuple[np.ndarray, float]:
    """Lighting coefficients that best explain a texture, given the albedo (robust least squares).

    The key light's lit side makes the problem piecewise linear: from each start the lit side is
    fixed, the coefficients solved (Huber-weighted), the lit side updated, a few times. Without a
    ``start``, key lights from 15 directions over the front half of the face are tried.

    Parameters
    ----------
    texture : (N,) float64 (NaN where not seen)
    albedo : (N,) float64 (NaN where unknown)
    normals : (N, 3) float64, unit, model frame
    weights : (N,) float64, optional
    start : (8,) float64, optional
    iterations : int

    Returns
    -------
    light : (8,) float64
    sigma : float, robust noise level of the residuals
    """
    W = np.asarray(texture, dtype=np.float64)
    a = np.asarray(albedo, dtype=np.float64)
    w = np.ones_like(W) if weights is None else np.asarray(weights, dtype=np.float64)
    ok = np.isfinite(W) & np.isfinite(a) & (w > 0)
    if ok.sum() < 3 * N_LIGHT:
        return (initial_light() if start is None else np.asarray(start, dtype=np.float64).copy()), float("nan")
    W, a, n, w = W[ok], a[ok], np.asarray(normals, dtype=np.float64)[ok], w[ok]
    if start is not None:
        starts = [np.asarray(start, dtype=np.float64)]
    else:
        level = float(np.median(W / np.maximum(np.abs(a), 1e-6)))
        starts = []
        for d in _key_starts():
            c = np.zeros(N_LIGHT)
            c[0] = 0.5 * level
            c[4:7] = 0.5 * level * d
            starts.append(c)
    best, best_cost, best_sigma = None, np.inf, float("nan")
    for c in starts:
        c = c.copy()
        sigma = 1.0
        for _ in range(max(1, iterations)):
            B = appearance_basis(a, n, c)
            r = W - B @ c
            sigma = robust_scale(r)
            rw = w * robust_weights(r / sigma, "huber")
            sw = np.sqrt(rw)[:, None]
            A = B * sw
            c = np.linalg.lstsq(A.T @ A + 1e-6 * np.eye(N_LIGHT), A.T @ (W * sw[:, 0]), rcond=None)[0]
        r = W - appearance_basis(a, n, c) @ c
        sigma = robust_scale(r)
        cost = float(np.sum(w * robust_cost(r / sigma, "huber")) * sigma**2)
        if cost < best_cost:
            best, best_cost, best_sigma = c, cost, sigma
    return best, best_sigma


class FixedBasis:
    """An appearance whose columns do not depend on the lighting coefficients (a template).

    Parameters
    ----------
    bases : sequence of (N_l, K) float64, one per texture level
    """

    def __init__(self, bases):
        self.bases = tuple(np.asarray(b, dtype=np.float64) for b in bases)

    @property
    def n_light(self) -> int:
        return int(self.bases[0].shape[1])

    def basis(self, level: int, light=None) -> np.ndarray:
        """(N_l, K) float64 columns of a level."""
        return self.bases[level]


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
