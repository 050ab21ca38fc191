"""The face's own appearance: its albedo texture, the reference the lighting model is relative to.

A frame's warped texture is, at the right geometry, ``W_f(s) = albedo(s) * shade_f(s) + b_f``
with ``shade_f = a + f . n + max(0, k . n)`` (:mod:`tracking.face.tracker.photometric`): the
albedo is the same in every frame and camera, the lighting coefficients are per view and frame,
and the normals ``n(s)`` are known from the model. The first albedo is the first frame's texture
(averaged over the cameras), so the first frame's own shading is in it and every later frame's
light is relative to that one. The reference is then refined online (:func:`blend_albedo`): each
confident frame, its fitted lighting divided out, pulls the albedo a little towards what it
shows, so the reference follows what the lighting model does not capture (a light moving across
the face, the view-dependent blur and shading of a turned head) without any one frame replacing
it.
"""


from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from capture.arrays import readonly
from capture.errors import ShapeError
from tracking.face.tracker.photometric import N_LIGHT, appearance_basis, shading

__all__ = ["Appearance", "blend_albedo"]


@dataclass(frozen=True)
class Appearance:
    """Albedo and normals per texture level.

    Attributes
    ----------
    albedo : tuple of (N_l,) float64, NaN where never seen
    normals : tuple of (N_l, 3) float64, unit, model frame
    """

    albedo: tuple
    normals: tuple

    def __post_init__(self):
        if len(self.albedo) != len(self.normals):
            raise ShapeError(f"Appearance: {len(self.albedo)} albedo levels for {len(self.normals)} normal levels")
        object.__setattr__(self, "albedo", tuple(readonly(a) for a in self.albedo))
        object.__setattr__(self, "normals", tuple(readonly(n) for n in self.normals))
        # the columns that do not depend on the lighting, once per appearance: albedo, albedo n, 1
        fixed = []
        for a, n in zip(self.albedo, self.normals):
            b = np.empty((a.shape[0], N_LIGHT))
            b[:, 0] = a
            b[:, 1:4] = a[:, None] * n
            b[:, 7] = 1.0
            fixed.append(b)
        object.__setattr__(self, "_fixed", tuple(fixed))

    n_light = N_LIGHT

    def basis(self, level: int, light: np.ndarray) -> np.ndarray:
        """(N_l, 8) float64 appearance columns of a level at the given lighting coefficients
        (:func:`~tracking.face.tracker.photometric.appearance_basis`)."""
        b = self._fixed[level].copy()
        lit = self.normals[level] @ np.asarray(light[4:7], dtype=np.float64) >= 0
        b[:, 4:7] = np.where(lit[:, None], b[:, 1:4], 0.0)
        return b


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
    return Appearance(tuple(albedo), appearance.normals)
