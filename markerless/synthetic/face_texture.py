"""Identity and procedural face texture of the synthetic Candide head (see :mod:`markerless.synthetic.face`).

:func:`face_identity` draws a reproducible look per seed (skin tone, hair colour, iris colour, lip
colour, shirt, eyebrow thickness, hairline, eye-corner distance, Candide shape units);
:func:`face_texture` paints the face texture in the frontal projection of the neutral Candide
model (:func:`face_uv` gives the matching per-corner UVs): skin with baked shading (face border,
eye sockets, nose sides, under the nose and lower lip), cheek blush, low-frequency blotches and fine
pores, a hairline, eyebrows along the brow vertices, eyes (sclera bounded exactly by the mesh's lid
edges, iris with limbal ring and streaks, pupil, highlight, lash line centred on the upper lid edge
so a closed lid shows lashes and never sclera), nostrils and lips bounded by the lip contours.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from tracking.face.candide import CandideModel, load_candide, metric_scale

__all__ = ["FaceIdentity", "face_identity", "face_texture", "face_uv", "fabric_texture"]

# Candide landmarks used by the texture and the attached meshes (vertex indices)

#: Left eye opening (subject's left, +x): upper lid contour outer corner -> inner corner, then
#: lower lid contour inner -> outer.
_EYE_L_UPPER = (20, 97, 21, 105, 23)
_EYE_L_LOWER = (23, 107, 22, 99, 20)
_EYE_R_UPPER = (53, 98, 54, 106, 56)
_EYE_R_LOWER = (56, 108, 55, 100, 53)
_EYE_L_CREASE = (20, 95, 19, 103, 23)
_EYE_R_CREASE = (53, 96, 52, 104, 56)
_IRIS_L = (67, 68, 71, 72)
_IRIS_R = (69, 70, 73, 74)
# eyebrow: inner end, upper middle, lower middle, outer end
_BROW_L = (17, 16, 18, 15)
_BROW_R = (50, 49, 51, 48)
# lips: outer contours corner->corner and inner contours
_UPPER_LIP_OUTER = (31, 79, 33, 7, 66, 80, 64)
_UPPER_LIP_INNER = (88, 81, 87, 82, 89)
_LOWER_LIP_OUTER = (31, 85, 8, 86, 64)
_LOWER_LIP_INNER = (88, 83, 40, 84, 89)
#: The inner lip loop (the mouth hole in the Candide mesh), in loop order.
_MOUTH_LOOP = (88, 81, 87, 82, 89, 84, 40, 83)

# Frontal-projection texture window (model units) for the face texture.
_TEX_X = (-0.66, 0.66)
_TEX_Y = (-0.90, 1.10)

_EYE_COLOURS_BGR = (
    (0.10, 0.22, 0.38),  # brown
    (0.05, 0.11, 0.20),  # dark brown
    (0.70, 0.50, 0.28),  # blue
    (0.32, 0.55, 0.35),  # green
    (0.16, 0.38, 0.45),  # hazel
    (0.55, 0.55, 0.50),  # grey
)
_SKIN_BGR = np.array([(0.70, 0.80, 0.96), (0.52, 0.64, 0.84), (0.36, 0.48, 0.68), (0.20, 0.28, 0.42)])
_HAIR_BGR = ((0.05, 0.06, 0.08), (0.08, 0.14, 0.24), (0.12, 0.22, 0.36), (0.30, 0.52, 0.70), (0.45, 0.45, 0.48))
_SHIRT_BGR = ((0.55, 0.30, 0.15), (0.20, 0.45, 0.20), (0.25, 0.25, 0.60), (0.60, 0.60, 0.60), (0.20, 0.20, 0.22))


@functools.lru_cache(maxsize=1)
def _model() -> CandideModel:
    return load_candide()

# ----------------------------------------------------------------------------------------------
# identity


@dataclass(frozen=True)
class FaceIdentity:
    """The look of one synthetic person.

    Attributes
    ----------
    seed : int
    skin_bgr, hair_bgr, iris_bgr, lip_bgr, shirt_bgr : (3,) float, BGR in [0, 1]
    brow_thickness : float, model units (about 0.03-0.06)
    hairline : float, model units, y of the hairline at the forehead centre
    eye_corner_distance_m : float, metres (85-95 mm)
    shape_units : tuple of (key, weight) pairs
        Candide shape-unit weights (small, about +-0.15); :attr:`shape_dict` as a dict. (A tuple
        keeps the identity hashable, so textures are cached per identity.)
    """

    seed: int
    skin_bgr: tuple[float, float, float]
    hair_bgr: tuple[float, float, float]
    iris_bgr: tuple[float, float, float]
    lip_bgr: tuple[float, float, float]
    shirt_bgr: tuple[float, float, float]
    brow_thickness: float
    hairline: float
    eye_corner_distance_m: float
    shape_units: tuple[tuple[str, float], ...] = ()

    @property
    def shape_dict(self) -> dict[str, float]:
        return dict(self.shape_units)

    def scale(self, model: CandideModel | None = None) -> float:
        """Metres per Candide model unit for this identity."""
        return metric_scale(model or _model(), self.eye_corner_distance_m, self.shape_dict)


@functools.lru_cache(maxsize=64)
def face_identity(seed: int = 0, *, shape_variation: float = 0.12) -> FaceIdentity:
    """A random but reproducible :class:`FaceIdentity`.

    Parameters
    ----------
    seed : int
    shape_variation : float
        Standard deviation of the Candide shape-unit weights (0 for the neutral shape).
    """
    rng = np.random.default_rng(int(seed) + 7919)
    tone = rng.uniform(0.0, 1.0)
    k = min(int(tone * 3), 2)
    skin = _SKIN_BGR[k] + (tone * 3 - k) * (_SKIN_BGR[k + 1] - _SKIN_BGR[k])
    skin = np.clip(skin * rng.uniform(0.95, 1.05, 3), 0, 1)
    lip = np.clip(skin * np.array([0.78, 0.62, 1.0]) * rng.uniform(0.8, 0.95) + np.array([0.0, 0.0, 0.06]), 0, 1)
    m = _model()
    su = []
    if shape_variation > 0:
        for key in m.su_keys:
            su.append((key, float(np.clip(rng.normal(0.0, shape_variation), -2.5 * shape_variation, 2.5 * shape_variation))))
    return FaceIdentity(
        seed=int(seed),
        skin_bgr=tuple(float(x) for x in skin),
        hair_bgr=tuple(_HAIR_BGR[rng.integers(len(_HAIR_BGR))]),
        iris_bgr=tuple(_EYE_COLOURS_BGR[rng.integers(len(_EYE_COLOURS_BGR))]),
        lip_bgr=tuple(float(x) for x in lip),
        shirt_bgr=tuple(_SHIRT_BGR[rng.integers(len(_SHIRT_BGR))]),
        brow_thickness=float(rng.uniform(0.03, 0.06)),
        hairline=float(rng.uniform(0.86, 0.98)),
        eye_corner_distance_m=float(rng.uniform(0.085, 0.095)),
        shape_units=tuple(su),
    )


# ----------------------------------------------------------------------------------------------
# 2-D drawing helpers in model coordinates


def _catmull(points: np.ndarray, n: int = 8, closed: bool = False) -> np.ndarray:
    """Catmull-Rom spline through ``points (K, 2)``, ``n`` samples per segment."""
    p = np.asarray(points, dtype=np.float64)
    if closed:
        P = np.concatenate([p[-1:], p, p[:2]])
        segs = len(p)
    else:
        P = np.concatenate([2 * p[:1] - p[1:2], p, 2 * p[-1:] - p[-2:-1]])
        segs = len(p) - 1
    t = np.linspace(0, 1, n, endpoint=False)[:, None]
    out = []
    for i in range(segs):
        p0, p1, p2, p3 = P[i], P[i + 1], P[i + 2], P[i + 3]
        out.append(
            0.5 * ((2 * p1) + (-p0 + p2) * t + (2 * p0 - 5 * p1 + 4 * p2 - p3) * t**2 + (-p0 + 3 * p1 - 3 * p2 + p3) * t**3)
        )
    if not closed:
        out.append(p[-1:])
    return np.concatenate(out)


class _Canvas:
    """A float BGR texture addressed in model (x, y) coordinates (frontal projection)."""

    SHIFT = 4

    def __init__(self, width: int):
        self.w = int(width)
        self.h = int(round(width * (_TEX_Y[1] - _TEX_Y[0]) / (_TEX_X[1] - _TEX_X[0])))
        cols = (np.arange(self.w) + 0.5) / self.w
        rows = (np.arange(self.h) + 0.5) / self.h
        self.x = _TEX_X[0] + cols[None, :] * (_TEX_X[1] - _TEX_X[0])
        self.y = _TEX_Y[1] - rows[:, None] * (_TEX_Y[1] - _TEX_Y[0])
        self.img = np.zeros((self.h, self.w, 3), np.float32)

    def px(self, xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=np.float64)
        c = (xy[..., 0] - _TEX_X[0]) / (_TEX_X[1] - _TEX_X[0]) * self.w
        r = (_TEX_Y[1] - xy[..., 1]) / (_TEX_Y[1] - _TEX_Y[0]) * self.h
        return np.stack([c, r], axis=-1)

    def mask_poly(self, polys: Sequence[np.ndarray], blur: float = 0.0) -> np.ndarray:
        m = np.zeros((self.h, self.w), np.uint8)
        pts = [np.round(self.px(p) * (1 << self.SHIFT) - 0.5 * (1 << self.SHIFT)).astype(np.int32) for p in polys]
        cv2.fillPoly(m, pts, 255, lineType=cv2.LINE_AA, shift=self.SHIFT)
        a = m.astype(np.float32) / 255.0
        if blur > 0:
            a = cv2.GaussianBlur(a, (0, 0), blur)
        return a

    def mask_line(self, pts: np.ndarray, thickness: float, blur: float = 0.0) -> np.ndarray:
        m = np.zeros((self.h, self.w), np.uint8)
        q = np.round(self.px(pts) * (1 << self.SHIFT) - 0.5 * (1 << self.SHIFT)).astype(np.int32)
        th = max(1, int(round(thickness / (_TEX_X[1] - _TEX_X[0]) * self.w)))
        cv2.polylines(m, [q], False, 255, thickness=th, lineType=cv2.LINE_AA, shift=self.SHIFT)
        a = m.astype(np.float32) / 255.0
        if blur > 0:
            a = cv2.GaussianBlur(a, (0, 0), blur)
        return a

    def paint(self, alpha: np.ndarray, colour) -> None:
        a = np.clip(alpha, 0, 1)[..., None]
        col = np.asarray(colour, np.float32)
        self.img = self.img * (1 - a) + col * a

    def shade(self, factor: np.ndarray) -> None:
        self.img = self.img * np.asarray(factor, np.float32)[..., None]


def _smooth_noise(rng: np.random.Generator, shape: tuple[int, int], sigma: float) -> np.ndarray:
    n = rng.standard_normal(shape).astype(np.float32)
    n = cv2.GaussianBlur(n, (0, 0), sigma)
    return n / (n.std() + 1e-9)


# ----------------------------------------------------------------------------------------------
# the face texture


def _xy(v: np.ndarray, idx: Sequence[int]) -> np.ndarray:
    return v[list(idx), :2]


@functools.lru_cache(maxsize=8)
def _face_texture_cached(identity: FaceIdentity, width: int) -> np.ndarray:
    m = _model()
    v = m.vertices0
    rng = np.random.default_rng(identity.seed + 104729)
    cv_ = _Canvas(width)
    x, y = cv_.x, cv_.y
    skin = np.asarray(identity.skin_bgr, np.float32)
    cv_.img[:] = skin
    # skin shading: darker towards the face border, eye sockets, nose sides, under the nose and lip
    r2 = (x / 0.62) ** 2 + ((y - 0.1) / 0.98) ** 2
    shade = 1.0 - 0.08 * np.clip(r2, 0, 1.2) ** 2
    for sx in (1, -1):
        shade = shade - 0.10 * np.exp(-(((x - sx * 0.30) / 0.16) ** 2) - ((y - 0.17) / 0.09) ** 2)
        shade = shade - 0.07 * np.exp(-(((x - sx * 0.115) / 0.035) ** 2)) * ((y < 0.12) & (y > -0.22))
    shade = shade - 0.10 * np.exp(-((x / 0.09) ** 2) - ((y + 0.29) / 0.025) ** 2)
    shade = shade - 0.10 * np.exp(-((x / 0.16) ** 2) - ((y + 0.56) / 0.025) ** 2)
    cv_.shade(np.broadcast_to(shade, (cv_.h, cv_.w)))
    # cheek blush
    blush = sum(np.exp(-(((x - sx * 0.34) / 0.11) ** 2) - ((y + 0.17) / 0.10) ** 2) for sx in (1, -1))
    cv_.img += (np.asarray([-0.02, -0.035, 0.04], np.float32) * blush[..., None] * 0.8).astype(np.float32)
    # skin texture: low-frequency blotches and fine pores (gives image alignment something to hold)
    low = _smooth_noise(rng, (cv_.h, cv_.w), width / 40)
    fine = _smooth_noise(rng, (cv_.h, cv_.w), 1.2)
    cv_.shade(1.0 + 0.035 * low + 0.02 * fine)
    # hairline / fringe
    hair = np.asarray(identity.hair_bgr, np.float32)
    hl = identity.hairline - 0.22 * (x / 0.55) ** 2
    a_hair = np.clip((y - hl) / 0.03, 0, 1) * (1 + 0.15 * _smooth_noise(rng, (cv_.h, cv_.w), 2.0))
    cv_.paint(np.broadcast_to(a_hair, (cv_.h, cv_.w)), hair)

    # eyebrows: a band around the curve inner end -> mid -> outer end, thick at the inner end
    for brow in (_BROW_L, _BROW_R):
        p_in, p_up, p_lo, p_out = (v[i, :2] for i in brow)
        mid = 0.5 * (p_up + p_lo)
        centre = _catmull(np.array([p_in + [0, 0.01], mid, p_out + [0, 0.005]]), n=16)
        s = np.linspace(0, 1, len(centre))
        half = identity.brow_thickness * (0.55 - 0.35 * s)
        tang = np.gradient(centre, axis=0)
        nrm = np.stack([-tang[:, 1], tang[:, 0]], axis=1)
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True) + 1e-12
        poly = np.concatenate([centre + nrm * half[:, None], (centre - nrm * half[:, None])[::-1]])
        a = cv_.mask_poly([poly], blur=1.0) * (0.85 + 0.15 * fine.clip(-1, 1))
        cv_.paint(a, hair * 0.9)

    # eyes
    sclera = np.array([0.86, 0.90, 0.93], np.float32)
    iris_col = np.asarray(identity.iris_bgr, np.float32)
    for upper, lower, crease, iris in ((_EYE_L_UPPER, _EYE_L_LOWER, _EYE_L_CREASE, _IRIS_L), (_EYE_R_UPPER, _EYE_R_LOWER, _EYE_R_CREASE, _IRIS_R)):
        # the opening follows the mesh's straight lid edges exactly (a spline would bulge into the
        # lid triangles and show sclera on a closed lid)
        up = _xy(v, upper)
        lo = _xy(v, lower)
        opening = np.concatenate([up, lo[1:-1]])
        a_open = cv_.mask_poly([opening])
        # sclera, a little darker towards the corners
        c = v[list(iris), :2].mean(axis=0)
        corner_dark = 1.0 - 0.18 * np.clip(np.abs(x - c[0]) / 0.17, 0, 1) ** 2
        cv_.paint(a_open, sclera)
        cv_.shade(np.where(a_open > 0, corner_dark, 1.0))
        # iris with a darker limbal ring and radial streaks, then the pupil
        rr = np.hypot(x - c[0], y - c[1])
        R_iris = 0.041
        ang = np.arctan2(y - c[1], x - c[0])
        streak = 1.0 + 0.12 * np.sin(ang * 23 + rng.uniform(0, 6)) * np.clip(rr / R_iris, 0, 1)
        iris_shade = (0.75 + 0.45 * (1 - np.clip(rr / R_iris, 0, 1))) * streak
        iris_shade = np.where(rr > 0.85 * R_iris, iris_shade * 0.55, iris_shade)
        a_iris = np.clip((R_iris - rr) / 0.004, 0, 1) * a_open
        cv_.img = cv_.img * (1 - a_iris[..., None]) + (iris_col * iris_shade[..., None] * a_iris[..., None]).astype(np.float32)
        a_pupil = np.clip((0.016 - rr) / 0.003, 0, 1) * a_open
        cv_.paint(a_pupil, (0.03, 0.03, 0.03))
        a_spec = np.clip((0.006 - np.hypot(x - c[0] + 0.012, y - c[1] - 0.014)) / 0.002, 0, 1) * a_open
        cv_.paint(a_spec, (0.95, 0.95, 0.95))
        # lash line centred on the upper lid edge (dark on both sides, so a closed lid shows a
        # lash line and never sclera), a thin shadow along the lower lid, the crease above
        a_lash = cv_.mask_line(up, 0.014, blur=0.5)
        cv_.paint(a_lash, (0.06, 0.06, 0.07))
        a_low = cv_.mask_line(lo, 0.006, blur=0.5)
        cv_.paint(a_low * 0.6, skin * 0.5)
        a_cr = cv_.mask_line(_catmull(_xy(v, crease), n=10), 0.008, blur=1.5)
        cv_.paint(a_cr * 0.35, skin * 0.6)

    # nostrils
    for sx in (1, -1):
        a = np.clip(1 - (((x - sx * 0.055) / 0.026) ** 2 + ((y + 0.248) / 0.011) ** 2), 0, 1) ** 0.5
        cv_.paint(a * 0.9, skin * 0.25)

    # lips
    lip = np.asarray(identity.lip_bgr, np.float32)
    up_out = _catmull(_xy(v, _UPPER_LIP_OUTER), n=8)
    up_in = _catmull(_xy(v, _UPPER_LIP_INNER), n=8)
    lo_out = _catmull(_xy(v, _LOWER_LIP_OUTER), n=8)
    lo_in = _catmull(_xy(v, _LOWER_LIP_INNER), n=8)
    a_up = cv_.mask_poly([np.concatenate([up_out, up_in[::-1]])], blur=0.8)
    a_lo = cv_.mask_poly([np.concatenate([lo_out, lo_in[::-1]])], blur=0.8)
    cv_.paint(a_up, lip * 0.88)
    lip_hi = 1.0 + 0.12 * np.exp(-((x / 0.08) ** 2) - ((y + 0.49) / 0.015) ** 2)
    cv_.paint(a_lo, lip)
    cv_.shade(np.where(a_lo > 0, lip_hi, 1.0))
    a_mouthline = cv_.mask_line(up_in, 0.006, blur=0.6)
    cv_.paint(a_mouthline * 0.8, lip * 0.35)
    return np.clip(cv_.img, 0, 1).astype(np.float32)


def face_texture(identity: FaceIdentity, width: int = 512) -> np.ndarray:
    """The procedural face texture of an identity (frontal projection of the neutral Candide model).

    Parameters
    ----------
    identity : FaceIdentity
    width : int
        Texture width in texels; the height follows the window's aspect (about 1.5 x width).

    Returns
    -------
    (Ht, Wt, 3) float32, BGR in [0, 1], read-only (cached per identity)
    """
    t = _face_texture_cached(identity, int(width))
    t.setflags(write=False)
    return t


def face_uv() -> np.ndarray:
    """(184, 3, 2) per-corner UVs: frontal projection of the neutral model into the texture window."""
    v = _model().vertices0
    u = (v[:, 0] - _TEX_X[0]) / (_TEX_X[1] - _TEX_X[0])
    w = (_TEX_Y[1] - v[:, 1]) / (_TEX_Y[1] - _TEX_Y[0])
    uv = np.stack([u, w], axis=1)
    return uv[_model().faces]


def fabric_texture(bgr, seed: int, size: int = 64) -> np.ndarray:
    """A small (size, size, 3) float32 BGR texture of one colour with faint fabric noise."""
    rng = np.random.default_rng(seed)
    t = np.empty((size, size, 3), np.float32)
    t[:] = np.asarray(bgr, np.float32)
    t *= (1.0 + 0.05 * _smooth_noise(rng, (size, size), 1.0))[..., None]
    return np.clip(t, 0, 1).astype(np.float32)

