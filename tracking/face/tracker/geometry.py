"""The Candide model at the texture samples: neutral points, shape and animation bases, normals.

A texture sample's model-frame position is the barycentric combination of its triangle's
vertices, and Candide's geometry is linear in the shape weights sigma and the animation weights
alpha, so the samples' positions are too::

    P(sigma, alpha) = P0 + sum_i sigma_i S_i + sum_j alpha_j A_j        (N, 3) model units

with ``P0``, ``S_i`` and ``A_j`` the neutral vertices and the unit deltas interpolated at the
samples (:class:`SampleBases`). The head pose then places them in the world::

    X_world = R @ (scale * P) + t

(:class:`HeadPose`, ``scale`` in metres per model unit, see
:func:`tracking.face.candide.metric_scale`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from capture.arrays import readonly
from capture.errors import ShapeError
from tracking.face.candide import TRACKED_AUS, CandideModel
from tracking.face.tracker.texture import TextureLevel

__all__ = ["SampleBases", "sample_bases", "HeadPose", "LevelGeometry", "level_geometry", "vertex_normals", "EYEBALL_TRUST", "BORDER_RAMP", "sample_trust"]


@dataclass(frozen=True)
class HeadPose:
    """Where the Candide model frame sits in the world.

    Attributes
    ----------
    R : (3, 3) float64
        Rotation of the model frame into the world.
    t : (3,) float64, metres
        World position of the model origin.
    """

    R: np.ndarray
    t: np.ndarray

    def __post_init__(self):
        R = np.asarray(self.R, dtype=np.float64)
        t = np.asarray(self.t, dtype=np.float64)
        if R.shape != (3, 3) or t.shape != (3,):
            raise ShapeError(f"HeadPose: expected R (3, 3) and t (3,), got {R.shape} and {t.shape}")
        object.__setattr__(self, "R", readonly(R))
        object.__setattr__(self, "t", readonly(t))

    def updated(self, d_rot: np.ndarray, d_t: np.ndarray) -> HeadPose:
        """The pose after a world-frame rotation increment (axis-angle, radians, about the model
        origin: ``R <- exp([d_rot]x) R``) and a translation increment (metres)."""
        return HeadPose(_expm(np.asarray(d_rot, dtype=np.float64)) @ self.R, self.t + np.asarray(d_t, dtype=np.float64))


def _expm(w: np.ndarray) -> np.ndarray:
    """Rotation matrix of an axis-angle vector (Rodrigues)."""
    th = float(np.linalg.norm(w))
    K = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if th < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + np.sin(th) / th * K + (1 - np.cos(th)) / th**2 * (K @ K)


@dataclass(frozen=True)
class SampleBases:
    """The model's bases interpolated at one level's texture samples (model units, model frame).

    Attributes
    ----------
    level : TextureLevel
    mean : (N, 3) float64
        Neutral positions ``P0``.
    shape : (S, N, 3) float64
        Shape-unit deltas at the samples, in ``model.su_keys`` order.
    au : (A, N, 3) float64
        Deltas of the animation units ``au_keys``.
    au_keys : tuple of str
    """

    level: TextureLevel
    mean: np.ndarray
    shape: np.ndarray
    au: np.ndarray
    au_keys: tuple[str, ...]

    def __post_init__(self):
        for name in ("mean", "shape", "au"):
            object.__setattr__(self, name, readonly(getattr(self, name)))

    def points(self, sigma=None, alpha=None) -> np.ndarray:
        """Sample positions ``P0 + S sigma + A alpha``, (N, 3) float64 model units.

        Parameters
        ----------
        sigma : (S,) float64, optional (default 0)
        alpha : (A,) float64, optional (default 0), over :attr:`au_keys`
        """
        p = self.mean
        if sigma is not None:
            p = p + np.tensordot(np.asarray(sigma, dtype=np.float64), self.shape, axes=(0, 0))
        if alpha is not None:
            p = p + np.tensordot(np.asarray(alpha, dtype=np.float64), self.au, axes=(0, 0))
        return p

    def subset(self, keep) -> SampleBases:
        """The bases of a subset of the samples (boolean mask or indices)."""
        k = np.asarray(keep)
        return SampleBases(self.level.subset(k), self.mean[k], self.shape[:, k], self.au[:, k], self.au_keys)


def sample_bases(model: CandideModel, level: TextureLevel, au_keys: Sequence[str] = TRACKED_AUS) -> SampleBases:
    """Interpolate the model's neutral vertices and unit deltas at a level's samples.

    Parameters
    ----------
    model : CandideModel
    level : TextureLevel
    au_keys : sequence of str
        Animation units to carry (default :data:`tracking.face.candide.TRACKED_AUS`).

    Returns
    -------
    SampleBases
    """
    keys = tuple(au_keys)
    au = np.stack([model.au_deltas[model.au_index(k)] for k in keys]) if keys else np.zeros((0, model.n_vertices, 3))
    return SampleBases(level, level.interpolate(model.vertices0), level.interpolate(model.su_deltas),
                       level.interpolate(au), keys)


@dataclass(frozen=True)
class LevelGeometry:
    """The model at one texture level as a fit sees it: base points, deformation bases, normals.

    Attributes
    ----------
    spacing : float, model units
        The level's texture grid step.
    points0 : (N, 3) float64, model units
        Sample positions with every coefficient at 0 (the take's shape, at rest, for tracking).
    deform : (K, N, 3) float64, model units
        Displacement of the samples per unit of each coefficient (animation units when
        tracking; shape units too when fitting a face's shape).
    normals : (N, 3) float64
        Unit normals of the base surface at the samples, model frame.
    prior : (N,) float64
        Per-sample trust in [0, 1] (the eyeballs, which turn with the gaze, none).
    """

    spacing: float
    points0: np.ndarray
    deform: np.ndarray
    normals: np.ndarray
    prior: np.ndarray

    def __post_init__(self):
        for name in ("points0", "deform", "normals", "prior"):
            object.__setattr__(self, name, readonly(getattr(self, name)))
        object.__setattr__(self, "_deform_flat", self.deform.reshape(self.deform.shape[0], -1))

    @property
    def n(self) -> int:
        return int(self.points0.shape[0])

    def points(self, coef: np.ndarray) -> np.ndarray:
        """(N, 3) model units with deformation coefficients ``coef``."""
        if self.deform.shape[0] == 0:
            return self.points0
        return self.points0 + (np.asarray(coef, dtype=np.float64) @ self._deform_flat).reshape(-1, 3)


#: Per-sample trust of the eyeball samples (iris and sclera): they move with the gaze, which the
#: model does not follow, and the rendered or real eyeball sits behind the lids, so it shifts
#: against them as the head turns.
EYEBALL_TRUST = 0.0


def level_geometry(bases: SampleBases, model: CandideModel, sigma=None) -> LevelGeometry:
    """The :class:`LevelGeometry` of a level for a face of shape ``sigma``, deformed by the animation
    units of ``bases``.

    Parameters
    ----------
    bases : SampleBases
    model : CandideModel (the shaped neutral mesh's vertex normals are interpolated at the samples)
    sigma : (S,) float64, optional
        Shape weights (default the mean shape).

    Returns
    -------
    LevelGeometry
    """
    lv = bases.level
    sig = np.zeros(bases.shape.shape[0]) if sigma is None else np.asarray(sigma, dtype=np.float64)
    p0 = bases.points(sig)
    vn = vertex_normals(model.vertices0 + np.tensordot(sig, model.su_deltas, axes=(0, 0)), model.faces)
    n = lv.interpolate(vn)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    return LevelGeometry(lv.spacing, p0, bases.au, n, sample_trust(lv))


def sample_trust(level: TextureLevel) -> np.ndarray:
    """Per-sample trust in [0, 1]: the eyeballs none (:data:`EYEBALL_TRUST`), and a ramp from 0 at
    the face's outline to 1 at :data:`BORDER_RAMP` model units inside it (the outline's pixels mix the
    face with hair, ears or the background behind, differently from every viewpoint).

    Parameters
    ----------
    level : TextureLevel

    Returns
    -------
    (N,) float64
    """
    ramp = np.clip((level.border_distance - 0.5 * level.spacing) / BORDER_RAMP, 0.0, 1.0)
    return np.where(level.region == 1, EYEBALL_TRUST, ramp)


#: Width of the trust ramp at the face's outline, model units (about 8 mm on an adult face).
BORDER_RAMP = 0.08


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals of a mesh (unit length; zero for unused vertices).

    Parameters
    ----------
    vertices : (V, 3) float64
    faces : (T, 3) int, counter-clockwise seen from outside

    Returns
    -------
    (V, 3) float64
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    out = np.zeros_like(v)
    for k in range(3):
        np.add.at(out, f[:, k], n)
    norm = np.linalg.norm(out, axis=1, keepdims=True)
    return np.divide(out, norm, out=np.zeros_like(out), where=norm > 0)
