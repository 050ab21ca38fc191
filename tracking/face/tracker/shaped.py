"""One person's Candide model: the shape units and metric scale fixed for a take, ready to track.

The tracker fits the shape units once (:mod:`tracking.face.tracker.shape_fit`) and then only the
head pose and the animation units move. :class:`ShapedFace` holds what stays fixed: the model,
the shape weights, the metric convention (the outer eye corners ``eye_corner_distance_m`` apart,
:func:`tracking.face.candide.metric_scale`), the texture levels and, per level, the geometry the
per-frame fit deforms (:class:`~tracking.face.tracker.geometry.LevelGeometry`, animation units).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from capture.arrays import readonly
from capture.errors import InputError
from tracking.face.candide import DEFAULT_EYE_CORNER_DISTANCE_M, TRACKED_AUS, CandideModel, metric_scale
from tracking.face.tracker.geometry import LevelGeometry, SampleBases, level_geometry, sample_bases
from tracking.face.tracker.texture import TextureLevel, texture_levels

__all__ = ["ShapedFace", "shaped_face", "DEFAULT_SPACINGS", "DEFAULT_THINNING"]

#: Texture grid steps of the tracker's levels, model units (finest first): at 640 x 480 with the
#: face 120-150 px wide, about 3, 6 and 12 pixels.
DEFAULT_SPACINGS: tuple[float, ...] = (0.025, 0.05, 0.1)
#: Per level, keep the grid samples whose row + column is a multiple of this (2: a checkerboard,
#: half the samples; the finest level has plenty and neighbours there are strongly correlated).
DEFAULT_THINNING: tuple[int, ...] = (2, 1, 1)
#: Per level, the samples each thin triangle (lids, lips) gets at least (see
#: :func:`~tracking.face.tracker.texture.texture_levels`).
DEFAULT_MIN_PER_TRIANGLE: tuple[int, ...] = (3, 2, 1)


@dataclass(frozen=True)
class ShapedFace:
    """A Candide model with one person's shape, at the metric scale of the take.

    Attributes
    ----------
    model : CandideModel
    sigma : (S,) float64
        Shape-unit weights (``model.su_keys`` order).
    eye_corner_distance_m : float, metres
        Outer-eye-corner distance the scale is set from.
    au_keys : tuple of str
        The animation units tracked (default :data:`tracking.face.candide.TRACKED_AUS`).
    levels : tuple of TextureLevel
    bases : tuple of SampleBases, one per level
    geometry : tuple of LevelGeometry, one per level (deformed by the animation units)
    scale : float, metres per model unit
    """

    model: CandideModel
    sigma: np.ndarray
    eye_corner_distance_m: float
    au_keys: tuple[str, ...]
    levels: tuple[TextureLevel, ...]
    bases: tuple[SampleBases, ...]
    geometry: tuple[LevelGeometry, ...]
    scale: float

    def __post_init__(self):
        object.__setattr__(self, "sigma", readonly(self.sigma))

    @property
    def au_indices(self) -> list[int]:
        """Indices of :attr:`au_keys` among the model's animation units."""
        return [self.model.au_index(k) for k in self.au_keys]

    def vertices(self, au=None) -> np.ndarray:
        """All 113 vertices with the animation weights ``au`` (over :attr:`au_keys`), (V, 3) model units."""
        v = self.model.vertices0 + np.tensordot(self.sigma, self.model.su_deltas, axes=(0, 0))
        if au is not None:
            v = v + np.tensordot(np.asarray(au, dtype=np.float64), self.model.au_deltas[self.au_indices], axes=(0, 0))
        return v

    def shape_units(self) -> dict[str, float]:
        """The shape weights by unit key (as ``face.json`` stores them)."""
        return {k: float(v) for k, v in zip(self.model.su_keys, self.sigma)}


def shaped_face(model: CandideModel, sigma=None, eye_corner_distance_m: float = DEFAULT_EYE_CORNER_DISTANCE_M, *,
                au_keys: Sequence[str] = TRACKED_AUS, spacings: Sequence[float] = DEFAULT_SPACINGS,
                thinning: Sequence[int] = DEFAULT_THINNING) -> ShapedFace:
    """Build a :class:`ShapedFace`.

    Parameters
    ----------
    model : CandideModel
    sigma : (S,) float64 or dict {key: weight}, optional
        Shape weights (default the mean shape).
    eye_corner_distance_m : float, metres
    au_keys : sequence of str
    spacings : sequence of float, model units (finest first)
    thinning : sequence of int, one per level (see :data:`DEFAULT_THINNING`; 1 keeps every sample)
    """
    sig = model.su_vector(sigma)
    if not (eye_corner_distance_m > 0 and np.isfinite(eye_corner_distance_m)):
        raise InputError(f"shaped_face: eye_corner_distance_m must be positive, got {eye_corner_distance_m}")
    levels = tuple(lv if t <= 1 else lv.subset(((lv.rows + lv.cols) % int(t) == 0) | ~lv.on_grid)
                   for lv, t in zip(texture_levels(model, spacings, min_per_triangle=DEFAULT_MIN_PER_TRIANGLE[:len(spacings)]
                                                   + (1,) * max(0, len(spacings) - len(DEFAULT_MIN_PER_TRIANGLE))),
                                    tuple(thinning) + (1,) * len(spacings)))
    bases = tuple(sample_bases(model, lv, au_keys) for lv in levels)
    geometry = tuple(level_geometry(b, model, sig) for b in bases)
    scale = metric_scale(model, float(eye_corner_distance_m), sig)
    return ShapedFace(model, sig, float(eye_corner_distance_m), tuple(au_keys), levels, bases, geometry, scale)
