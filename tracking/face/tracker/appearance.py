"""The face's own appearance, learnt on the take: an albedo texture under a key, fill and ambient light.

A frame's warped texture is, at the right geometry, ``W_f(s) = albedo(s) * shade_f(s) + b_f``
with ``shade_f = a + f . n + max(0, k . n)`` (:mod:`tracking.face.tracker.photometric`): the
albedo is the same in every frame and camera, the lighting coefficients are per view and frame,
and the normals ``n(s)`` are known from the model. The first frame's texture alone leaves albedo
and shading confounded; :func:`first_albedo` takes the face's albedo to be smooth at the scale of
the shading (skin is) and divides the shading out: the light that best explains the texture with
a uniform albedo is found (:func:`~tracking.face.tracker.photometric.fit_light`) and the texture
divided by its shading. Textures seen later under other lights (and from other angles, which in
the model frame is another light too) then refine the albedo: :func:`estimate_albedo` is
photometric stereo with known normals, alternating the per-texture lights and the albedo (a
weighted average per sample), each step lowering the same weighted squared error. The albedo
converges to the face's texture without its shading, which is what lets the tracker follow the
face when the light changes.

:class:`TextureMemory` keeps the textures of well-tracked frames (a few dozen, chosen to differ:
each new one replaces the most similar older one once it is full) and refits the albedo from
them; :class:`Appearance` carries the current albedo and the normals of every texture level.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from capture.arrays import readonly
from capture.errors import ShapeError
from tracking.face.tracker.photometric import N_LIGHT, appearance_basis, fit_light, initial_light, shading

__all__ = ["Appearance", "first_albedo", "estimate_albedo", "blend_albedo", "TextureMemory"]


@dataclass(frozen=True)
class Appearance:
    """Albedo and normals per texture level.

    Attributes
    ----------
    albedo : tuple of (N_l,) float64, NaN where never seen
    normals : tuple of (N_l, 3) float64, unit, model frame
    eigen : tuple of (K, N_l) float64, optional
        Eigen-textures of what the lighting model leaves unexplained in the take's textures so far
        (attached shadows of a hard light, highlights, the eyes' appearance as they close), the
        same K per level; their coefficients follow the 8 lighting coefficients.
    """

    albedo: tuple
    normals: tuple
    eigen: tuple = ()

    def __post_init__(self):
        if len(self.albedo) != len(self.normals):
            raise ShapeError(f"Appearance: {len(self.albedo)} albedo levels for {len(self.normals)} normal levels")
        object.__setattr__(self, "albedo", tuple(readonly(a) for a in self.albedo))
        object.__setattr__(self, "normals", tuple(readonly(n) for n in self.normals))
        object.__setattr__(self, "eigen", tuple(readonly(e) for e in self.eigen))

    @property
    def n_light(self) -> int:
        """Coefficients per view: the 8 lighting ones and one per eigen-texture."""
        return N_LIGHT + (int(self.eigen[0].shape[0]) if self.eigen else 0)

    def basis(self, level: int, light: np.ndarray) -> np.ndarray:
        """(N_l, n_light) float64 appearance columns of a level at the given coefficients
        (:func:`~tracking.face.tracker.photometric.appearance_basis`, then the eigen-textures)."""
        B = appearance_basis(self.albedo[level], self.normals[level], light[:N_LIGHT])
        if not self.eigen:
            return B
        return np.concatenate([B, self.eigen[level].T], axis=1)

    def fit_coefficients(self, light: np.ndarray) -> np.ndarray:
        """A view's coefficients resized to :attr:`n_light` (new eigen-texture terms start at 0)."""
        c = np.zeros(self.n_light)
        k = min(len(light), self.n_light)
        c[:k] = np.asarray(light, dtype=np.float64)[:k]
        return c


def first_albedo(texture: np.ndarray, weights: np.ndarray, normals: np.ndarray, *,
                 min_shade: float = 0.15) -> tuple[np.ndarray, np.ndarray]:
    """Albedo from one texture, taking the face's albedo to be uniform at the scale of its shading.

    Parameters
    ----------
    texture : (N,) float64 (NaN where not seen)
    weights : (N,) float64
    normals : (N, 3) float64
    min_shade : float
        Samples whose fitted shading is below this fraction of the median (deep attached shadow,
        where the albedo is poorly seen) take the shading at that floor.

    Returns
    -------
    albedo : (N,) float64 (NaN where not seen), about 1 on average
    light : (8,) float64, the texture's lighting with this albedo
    """
    W = np.asarray(texture, dtype=np.float64)
    light, _ = fit_light(W, np.ones_like(W), normals, weights)
    sh = shading(normals, light)
    med = float(np.median(sh[np.isfinite(W)])) if np.isfinite(W).any() else 1.0
    sh = np.maximum(sh, min_shade * max(med, 1e-6))
    return (W - light[7]) / sh, light


def _fit_lights(W: np.ndarray, w: np.ndarray, albedo: np.ndarray, normals: np.ndarray, starts: np.ndarray) -> np.ndarray:
    out = np.array(starts, dtype=np.float64, copy=True)
    for f in range(W.shape[0]):
        out[f], _ = fit_light(W[f], albedo, normals, w[f], start=starts[f], iterations=3)
    return out


def estimate_albedo(textures: np.ndarray, weights: np.ndarray, normals: np.ndarray, albedo0: np.ndarray,
                    lights0: np.ndarray, *, prior_frames: float = 1.0, iterations: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Albedo and per-texture lights from several textures of the face (photometric stereo).

    Parameters
    ----------
    textures : (F, N) float64
        Warped textures (grey in [0, 1]); any value where the weight is 0.
    weights : (F, N) float64, >= 0
        Trust in each sample of each texture (0: not seen).
    normals : (N, 3) float64
    albedo0 : (N,) float64
        Starting albedo and prior (NaN where unknown).
    lights0 : (F, 8) float64
        Starting lights (those the tracker fitted).
    prior_frames : float
        Weight of the prior, in textures' worth.
    iterations : int

    Returns
    -------
    albedo : (N,) float64
        Scaled to the mean of ``albedo0`` over the samples known in both; NaN where no texture and
        no prior has a value.
    lights : (F, 8) float64
    """
    W = np.asarray(textures, dtype=np.float64)
    w = np.where(np.isfinite(W), np.asarray(weights, dtype=np.float64), 0.0)
    W = np.where(w > 0, W, 0.0)
    a0 = np.asarray(albedo0, dtype=np.float64)
    known0 = np.isfinite(a0)
    rho = a0.copy()
    lights = np.array(lights0, dtype=np.float64, copy=True)
    for _ in range(max(1, int(iterations))):
        ok = np.isfinite(rho)
        lights = _fit_lights(W, w * ok, np.where(ok, rho, 0.0), normals, lights)
        shade = np.stack([shading(normals, c) for c in lights])  # (F, N)
        num = (w * (W - lights[:, 7:8]) * shade).sum(axis=0)
        den = (w * shade**2).sum(axis=0)
        lam = float(prior_frames) * (np.median(den[den > 0]) / max(1, W.shape[0]) if (den > 0).any() else 1.0)
        lam_s = np.where(known0, lam, 0.0)
        tot = den + lam_s
        rho = np.where(tot > 0, (num + lam_s * np.where(known0, a0, 0.0)) / np.where(tot > 0, tot, 1.0), np.nan)
        both = known0 & np.isfinite(rho)
        if both.any():
            g = float(np.mean(a0[both]) / max(np.mean(rho[both]), 1e-9))
            rho = rho * g
            lights[:, :7] /= g
    return rho, lights


def blend_albedo(appearance: Appearance, textures: Sequence[Sequence[np.ndarray]], weights: Sequence[Sequence[np.ndarray]],
                 lights: Sequence[np.ndarray], rate: float, *, min_shade: float = 0.15) -> Appearance:
    """The albedo moved part of the way towards what the current frame shows.

    Each view's texture, with its fitted lighting divided out (``(W - b) / shade``), is what the
    albedo would be if this frame alone were the reference; the albedo moves a fraction ``rate`` of
    the way to it, sample by sample, as far as the sample is trusted (its weight). So the
    reference follows slow changes the lighting model does not capture (the view's own blur and
    shading as the head turns, a light moving across the face) while one frame cannot replace it.

    Parameters
    ----------
    appearance : Appearance
    textures : per view, per level (N_l,) float64 (NaN where not seen)
    weights : per view, per level (N_l,) float64 in [0, 1]
    lights : per view (8 or more,) float64
    rate : float in [0, 1]
    min_shade : float
        Samples whose shading is below this fraction of the view's median (deep shadow) are left alone.

    Returns
    -------
    Appearance
    """
    albedo = [np.array(a, dtype=np.float64) for a in appearance.albedo]
    for tx_v, w_v, c in zip(textures, weights, lights):
        for lv in range(len(albedo)):
            W = np.asarray(tx_v[lv], dtype=np.float64)
            sh = shading(appearance.normals[lv], c[:N_LIGHT])
            if appearance.eigen:
                W = W - np.asarray(appearance.eigen[lv]).T @ np.asarray(c[N_LIGHT:], dtype=np.float64)
            ok = np.isfinite(W) & (np.asarray(w_v[lv]) > 0)
            if not ok.any():
                continue
            med = float(np.median(sh[ok]))
            ok &= sh > min_shade * max(med, 1e-6)
            implied = (W - c[7]) / np.where(ok, sh, 1.0)
            a = albedo[lv]
            new = np.isnan(a) & ok
            a[new] = implied[new]
            upd = ok & ~new
            k = float(rate) * np.asarray(w_v[lv])[upd]
            a[upd] += k * (implied[upd] - a[upd])
    return Appearance(tuple(albedo), appearance.normals, appearance.eigen)


class TextureMemory:
    """Textures of well-tracked frames, per texture level, to learn the albedo from.

    Parameters
    ----------
    n_levels : int
    capacity : int
        Textures kept; once full, a new texture replaces the kept one whose light is most like
        its own (so the memory keeps different lights), never the first.
    """

    def __init__(self, n_levels: int, capacity: int = 16, n_eigen: int = 4, policy: str = "diverse"):
        self.n_eigen = int(n_eigen)
        self.policy = policy
        self.capacity = int(capacity)
        self.textures: list[list[np.ndarray]] = [[] for _ in range(n_levels)]
        self.weights: list[list[np.ndarray]] = [[] for _ in range(n_levels)]
        self.lights: list[np.ndarray] = []
        self._next = 0

    def __len__(self) -> int:
        return len(self.lights)

    def add(self, textures: Sequence[np.ndarray], weights: Sequence[np.ndarray], light: np.ndarray) -> None:
        """Keep one view's textures (one per level) with their weights and fitted light (8,)."""
        k = np.asarray(light, dtype=np.float64)[:N_LIGHT]
        if len(self.lights) >= self.capacity:
            if self.policy == "recent":
                j = 1 + (self._next % (self.capacity - 1))
                self._next += 1
            else:
                K = np.stack(self.lights)[:, :7]
                kn = k[:7] / max(np.linalg.norm(k[:7]), 1e-12)
                Kn = K / np.maximum(np.linalg.norm(K, axis=1, keepdims=True), 1e-12)
                j = int(np.argmax(Kn[1:] @ kn)) + 1
            for lv in range(len(self.textures)):
                self.textures[lv][j] = np.asarray(textures[lv], dtype=np.float64)
                self.weights[lv][j] = np.asarray(weights[lv], dtype=np.float64)
            self.lights[j] = k
            return
        for lv in range(len(self.textures)):
            self.textures[lv].append(np.asarray(textures[lv], dtype=np.float64))
            self.weights[lv].append(np.asarray(weights[lv], dtype=np.float64))
        self.lights.append(k)

    def refit(self, appearance: Appearance, *, prior_frames: float = 1.0) -> Appearance:
        """A new :class:`Appearance` whose albedo is fitted to the kept textures."""
        if len(self.lights) < 2:
            return appearance
        albedo, eigen = [], []
        L = np.stack(self.lights)
        k = min(self.n_eigen, len(self.lights) - 1)
        for lv in range(len(self.textures)):
            W, w = np.stack(self.textures[lv]), np.stack(self.weights[lv])
            rho, lights = estimate_albedo(W, w, appearance.normals[lv], appearance.albedo[lv], L, prior_frames=prior_frames)
            albedo.append(rho)
            if lv == 0:
                self.lights = list(lights)
            if k > 0:
                eigen.append(_residual_modes(W, w, rho, appearance.normals[lv], lights, k))
        return Appearance(tuple(albedo), appearance.normals, tuple(eigen) if k > 0 else ())


def _residual_modes(W: np.ndarray, w: np.ndarray, albedo: np.ndarray, normals: np.ndarray, lights: np.ndarray,
                    k: int) -> np.ndarray:
    """The k leading eigen-textures of the textures' residuals from the lighting model, (k, N)."""
    R = np.zeros_like(W)
    for f in range(W.shape[0]):
        pred = appearance_basis(albedo, normals, lights[f]) @ lights[f]
        ok = (w[f] > 0) & np.isfinite(W[f]) & np.isfinite(pred)
        R[f] = np.where(ok, W[f] - pred, 0.0)
    R -= R.mean(axis=0)
    _, sv, Vt = np.linalg.svd(R, full_matrices=False)
    # unit-norm modes scaled to a typical texture's grey levels (well-conditioned next to the albedo columns)
    return Vt[:k] * np.sqrt(W.shape[1])
