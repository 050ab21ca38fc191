"""The face's own appearance, learnt on the take: an albedo texture under spherical-harmonic light.

A frame's warped texture is, at the right geometry, ``W_f(s) = albedo(s) * Y(s) . L_f + b_f``
(:mod:`tracking.face.tracker.photometric`): the albedo is the same in every frame and camera,
the nine lighting coefficients ``L_f`` and the offset ``b_f`` are per view and frame, and ``Y(s)``
are the spherical harmonics of the samples' normals, known from the model. Given several
textures seen under different lights (and from different angles, which in the model frame is a
different light too) this is photometric stereo with known normals: :func:`estimate_albedo`
alternates the per-frame lights (linear least squares) and the albedo (a weighted average per
sample), each step lowering the same weighted squared error. A single texture leaves the
albedo and its light confounded (any shading could be painted on), so the first texture is the
albedo with ``L = (1, 0, ..)`` until more lights have been seen; the albedo then converges to the
face's texture without its shading, which is what lets the tracker follow the face when the light
changes.

:class:`TextureMemory` keeps the textures of well-tracked frames (a few dozen, chosen to differ:
each new one replaces the most similar older one once it is full) and refits the albedo from
them; :class:`Appearance` carries the current albedo and the SH basis of every texture level.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from capture.arrays import readonly
from capture.errors import ShapeError
from tracking.face.tracker.photometric import N_LIGHT, appearance_basis

__all__ = ["Appearance", "estimate_albedo", "TextureMemory"]


@dataclass(frozen=True)
class Appearance:
    """Albedo and lighting basis per texture level.

    Attributes
    ----------
    albedo : tuple of (N_l,) float64, grey in [0, 1], NaN where never seen
    sh : tuple of (N_l, 9) float64, spherical harmonics of the samples' normals
    """

    albedo: tuple
    sh: tuple

    def __post_init__(self):
        if len(self.albedo) != len(self.sh):
            raise ShapeError(f"Appearance: {len(self.albedo)} albedo levels for {len(self.sh)} SH levels")
        object.__setattr__(self, "albedo", tuple(readonly(a) for a in self.albedo))
        object.__setattr__(self, "sh", tuple(readonly(s) for s in self.sh))

    def basis(self, level: int) -> np.ndarray:
        """(N_l, 10) float64 appearance basis of a level (:func:`~tracking.face.tracker.photometric.appearance_basis`)."""
        return appearance_basis(self.albedo[level], self.sh[level])

    def bases(self) -> tuple:
        """The basis of every level."""
        return tuple(self.basis(k) for k in range(len(self.albedo)))


def _fit_lights(W: np.ndarray, w: np.ndarray, albedo: np.ndarray, sh: np.ndarray) -> np.ndarray:
    F = W.shape[0]
    out = np.zeros((F, N_LIGHT))
    A = np.concatenate([albedo[:, None] * sh, np.ones((sh.shape[0], 1))], axis=1)
    for f in range(F):
        m = w[f] > 0
        if m.sum() < 3 * N_LIGHT:
            out[f, 0] = 1.0
            continue
        sw = np.sqrt(w[f, m])[:, None]
        sol, *_ = np.linalg.lstsq(A[m] * sw, W[f, m] * sw[:, 0], rcond=None)
        out[f] = sol
    return out


def estimate_albedo(textures: np.ndarray, weights: np.ndarray, sh: np.ndarray, albedo0: np.ndarray, *,
                    prior_frames: float = 1.0, iterations: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Albedo and per-texture lights from several textures of the face (photometric stereo).

    Parameters
    ----------
    textures : (F, N) float64
        Warped textures (grey in [0, 1]); any value where the weight is 0.
    weights : (F, N) float64, >= 0
        Trust in each sample of each texture (0: not seen).
    sh : (N, 9) float64
        Spherical harmonics of the samples' normals.
    albedo0 : (N,) float64
        Starting albedo and prior (NaN where unknown).
    prior_frames : float
        Weight of the prior, in textures' worth.
    iterations : int

    Returns
    -------
    albedo : (N,) float64
        Scaled to the mean of ``albedo0`` over the samples known in both; NaN where no texture and
        no prior has a value.
    lights : (F, 10) float64
        Each texture's 9 SH coefficients and offset.
    """
    W = np.asarray(textures, dtype=np.float64)
    w = np.where(np.isfinite(W), np.asarray(weights, dtype=np.float64), 0.0)
    W = np.where(w > 0, W, 0.0)
    Y = np.asarray(sh, dtype=np.float64)
    a0 = np.asarray(albedo0, dtype=np.float64)
    known0 = np.isfinite(a0)
    rho = np.where(known0, a0, np.nan)
    # fill unknown samples from the textures directly (their shading is refitted below)
    seen = w.sum(axis=0) > 0
    fill = np.divide((w * W).sum(axis=0), w.sum(axis=0), out=np.zeros(W.shape[1]), where=seen)
    rho = np.where(known0, rho, np.where(seen, fill, np.nan))
    lights = np.zeros((W.shape[0], N_LIGHT))
    for _ in range(max(1, int(iterations))):
        ok = np.isfinite(rho)
        lights = _fit_lights(W, w * ok, np.where(ok, rho, 0.0), Y)
        shade = Y @ lights[:, :9].T  # (N, F)
        num = (w * (W - lights[:, 9:10]) * shade.T).sum(axis=0)
        den = (w * shade.T**2).sum(axis=0)
        lam = float(prior_frames) * (np.median(den[den > 0]) / max(1, W.shape[0]) if (den > 0).any() else 1.0)
        prior = np.where(known0, a0, 0.0)
        lam_s = np.where(known0, lam, 0.0)
        tot = den + lam_s
        rho = np.where(tot > 0, (num + lam_s * prior) / np.where(tot > 0, tot, 1.0), np.nan)
        both = known0 & np.isfinite(rho)
        if both.any():
            g = float(np.mean(a0[both]) / max(np.mean(rho[both]), 1e-9))
            rho = rho * g
            lights[:, :9] /= g
    return rho, lights


class TextureMemory:
    """Textures of well-tracked frames, per texture level, to learn the albedo from.

    Parameters
    ----------
    n_levels : int
    capacity : int
        Textures kept; once full, a new texture replaces the kept one it is most similar to
        (normalised correlation of the lighting coefficients), so the memory keeps different lights.
    """

    def __init__(self, n_levels: int, capacity: int = 24):
        self.capacity = int(capacity)
        self.textures: list[list[np.ndarray]] = [[] for _ in range(n_levels)]
        self.weights: list[list[np.ndarray]] = [[] for _ in range(n_levels)]
        self.keys: list[np.ndarray] = []

    def __len__(self) -> int:
        return len(self.keys)

    def add(self, textures: Sequence[np.ndarray], weights: Sequence[np.ndarray], key: np.ndarray) -> None:
        """Keep one view's textures (one per level) with their weights; ``key`` describes its light."""
        k = np.asarray(key, dtype=np.float64)
        if len(self.keys) >= self.capacity:
            K = np.stack(self.keys)
            kn = k / max(np.linalg.norm(k), 1e-12)
            Kn = K / np.maximum(np.linalg.norm(K, axis=1, keepdims=True), 1e-12)
            j = int(np.argmax(Kn[1:] @ kn)) + 1  # never replace the first texture
            for lv in range(len(self.textures)):
                self.textures[lv][j] = np.asarray(textures[lv], dtype=np.float64)
                self.weights[lv][j] = np.asarray(weights[lv], dtype=np.float64)
            self.keys[j] = k
            return
        for lv in range(len(self.textures)):
            self.textures[lv].append(np.asarray(textures[lv], dtype=np.float64))
            self.weights[lv].append(np.asarray(weights[lv], dtype=np.float64))
        self.keys.append(k)

    def refit(self, appearance: Appearance, *, prior_frames: float = 1.0) -> Appearance:
        """A new :class:`Appearance` whose albedo is fitted to the kept textures."""
        if not self.keys:
            return appearance
        albedo = []
        for lv in range(len(self.textures)):
            rho, _ = estimate_albedo(np.stack(self.textures[lv]), np.stack(self.weights[lv]), appearance.sh[lv],
                                     appearance.albedo[lv], prior_frames=prior_frames)
            albedo.append(rho)
        return Appearance(tuple(albedo), appearance.sh)
