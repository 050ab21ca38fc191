"""The shape-free texture of the Candide-3 model: where on the mesh the tracker samples the image.

The texture plane is the frontal orthographic view of the neutral model: a texture sample is a
point ``(x, y)`` of the model's x-y plane (model units, +x the subject's left, +y up), on a
square grid of spacing ``h``. Each sample belongs to the front-most triangle that covers it in
that view (the largest interpolated z; the 12 folded eye-socket triangles, wound clockwise in
the view, are never chosen) and keeps its barycentric coordinates there, so wherever the mesh
moves (pose, shape and animation units) the sample stays on the same point of the face: warping
an image into this texture is looking up the image at the projections of those points. This
is the "shape-free" texture of Ahlberg's active model and the UV layout the synthetic heads are
painted in (:func:`markerless.synthetic.face_texture.face_uv` uses the same frontal projection).

:func:`texture_levels` gives a coarse-to-fine set of grids (spacing doubling), each a
:class:`TextureLevel`. Samples carry a region label (:data:`REGIONS`) so that the parts of the
face that move on their own (the eyeballs, which turn with the gaze) can be weighted down.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from capture.arrays import readonly
from capture.errors import InputError, ShapeError
from tracking.face.candide import CandideModel

__all__ = ["TextureLevel", "texture_levels", "texture_image", "REGIONS", "EYEBALL_VERTICES", "TEXTURE_BOUNDS"]

#: Region labels of texture samples.
REGIONS: tuple[str, ...] = ("skin", "eyeball")
#: Vertices of the eyeballs (iris quads and the eye-socket corners inside the lids): a triangle
#: all of whose vertices are among these and the lid contours is an eyeball triangle.
EYEBALL_VERTICES: tuple[int, ...] = (67, 68, 69, 70, 71, 72, 73, 74)
#: The frontal window the grids cover, model units: (x_min, x_max, y_min, y_max).
TEXTURE_BOUNDS: tuple[float, float, float, float] = (-0.66, 0.66, -0.9, 1.12)


@dataclass(frozen=True)
class TextureLevel:
    """One grid of texture samples.

    Attributes
    ----------
    spacing : float, model units
        Grid step.
    grid_shape : (rows, cols)
        The grid; row 0 is the top (largest y).
    rows, cols : (N,) int32
        Grid cell of each sample.
    xy : (N, 2) float64, model units
        Frontal position of each sample.
    tri : (N,) int32
        Triangle of the model (index into ``model.faces``) each sample lies on.
    bary : (N, 3) float64
        Barycentric coordinates of each sample in its triangle (sum to 1).
    vertex_index : (N, 3) int32
        The triangle's vertices (``model.faces[tri]``).
    region : (N,) int8
        Index into :data:`REGIONS`.
    border_distance : (N,) float64, model units
        Distance of each sample from the outline of the textured area (on the full grid).
    on_grid : (N,) bool
        False for the extra samples of thin triangles (see :func:`texture_levels`).
    """

    spacing: float
    grid_shape: tuple[int, int]
    rows: np.ndarray
    cols: np.ndarray
    xy: np.ndarray
    tri: np.ndarray
    bary: np.ndarray
    vertex_index: np.ndarray
    region: np.ndarray
    border_distance: np.ndarray
    on_grid: np.ndarray

    def __post_init__(self):
        for name, dt in (("rows", np.int32), ("cols", np.int32), ("tri", np.int32), ("vertex_index", np.int32),
                         ("region", np.int8)):
            object.__setattr__(self, name, readonly(getattr(self, name), dt))
        for name in ("xy", "bary", "border_distance"):
            object.__setattr__(self, name, readonly(getattr(self, name), np.float64))
        object.__setattr__(self, "on_grid", readonly(self.on_grid, bool))

    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.tri.shape[0])

    def interpolate(self, vertex_values: np.ndarray) -> np.ndarray:
        """Values at the samples from per-vertex values, barycentrically.

        Parameters
        ----------
        vertex_values : (..., V, K) float64
            A value per model vertex (e.g. vertex positions, ``K = 3``), leading dimensions batched.

        Returns
        -------
        (..., N, K) float64
        """
        v = np.asarray(vertex_values, dtype=np.float64)
        g = v[..., self.vertex_index, :]  # (..., N, 3, K)
        return np.einsum("...nck,nc->...nk", g, self.bary)

    def subset(self, keep: np.ndarray) -> TextureLevel:
        """The samples selected by a boolean mask or an index array (same grid)."""
        k = np.asarray(keep)
        return TextureLevel(self.spacing, self.grid_shape, self.rows[k], self.cols[k], self.xy[k], self.tri[k],
                            self.bary[k], self.vertex_index[k], self.region[k], self.border_distance[k], self.on_grid[k])


def _front_triangles(v: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(T,) bool: triangles wound counter-clockwise in the frontal view (facing +z)."""
    a = v[faces][:, :, :2]
    d1, d2 = a[:, 1] - a[:, 0], a[:, 2] - a[:, 0]
    return d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0] > 1e-12


def _locate(points: np.ndarray, v: np.ndarray, faces: np.ndarray, usable: np.ndarray):
    """Front-most usable triangle under each frontal point: (tri (P,), bary (P, 3)); tri -1 where none."""
    tri_xy = v[faces][:, :, :2]  # (T, 3, 2)
    a, b, c = tri_xy[:, 0], tri_xy[:, 1], tri_xy[:, 2]
    d = (b[:, 1] - c[:, 1]) * (a[:, 0] - c[:, 0]) + (c[:, 0] - b[:, 0]) * (a[:, 1] - c[:, 1])  # (T,)
    px = points[:, None, 0] - c[None, :, 0]
    py = points[:, None, 1] - c[None, :, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        l0 = ((b[:, 1] - c[:, 1])[None] * px + (c[:, 0] - b[:, 0])[None] * py) / d[None]
        l1 = ((c[:, 1] - a[:, 1])[None] * px + (a[:, 0] - c[:, 0])[None] * py) / d[None]
    l2 = 1.0 - l0 - l1
    eps = -1e-9
    inside = (l0 >= eps) & (l1 >= eps) & (l2 >= eps) & usable[None, :]
    z = l0 * v[faces[:, 0], 2][None] + l1 * v[faces[:, 1], 2][None] + l2 * v[faces[:, 2], 2][None]
    z = np.where(inside, z, -np.inf)
    best = np.argmax(z, axis=1)
    found = np.isfinite(z[np.arange(len(points)), best])
    rows = np.arange(len(points))
    bary = np.stack([l0[rows, best], l1[rows, best], l2[rows, best]], axis=1)
    bary = np.clip(bary, 0.0, 1.0)
    bary /= bary.sum(axis=1, keepdims=True)
    return np.where(found, best, -1), bary


@functools.lru_cache(maxsize=8)
def _levels_cached(source: str, faces_bytes: bytes, v_bytes: bytes, spacings: tuple[float, ...],
                   min_per_triangle: tuple[int, ...]) -> tuple[TextureLevel, ...]:
    faces = np.frombuffer(faces_bytes, dtype=np.int32).reshape(-1, 3)
    v = np.frombuffer(v_bytes, dtype=np.float64).reshape(-1, 3)
    usable = _front_triangles(v, faces)
    eyeball = np.isin(faces, EYEBALL_VERTICES).any(axis=1)
    x0, x1, y0, y1 = TEXTURE_BOUNDS
    out = []
    for h, min_per in zip(spacings, min_per_triangle):
        cols_n = int(np.floor((x1 - x0) / h)) + 1
        rows_n = int(np.floor((y1 - y0) / h)) + 1
        cc, rr = np.meshgrid(np.arange(cols_n), np.arange(rows_n))
        xy = np.stack([x0 + cc.ravel() * h, y1 - rr.ravel() * h], axis=1)
        tri, bary = _locate(xy, v, faces, usable)
        ok = tri >= 0
        rows, cols, xy, tri, bary = rr.ravel()[ok], cc.ravel()[ok], xy[ok], tri[ok], bary[ok]
        on_grid = np.ones(len(tri), dtype=bool)
        mask = np.zeros((rows_n, cols_n), np.uint8)
        mask[rows, cols] = 1
        dist = cv2.distanceTransform(np.pad(mask, 1), cv2.DIST_L2, 5)[1:-1, 1:-1] * h
        # thin triangles (the lids, the lips) get samples of their own: they carry the eyes'
        # closing and the mouth's line, and a grid that skips them would not see those move
        counts = np.bincount(tri, minlength=len(faces))
        extra_t, extra_b = [], []
        for t in np.nonzero(usable & (counts < min_per))[0]:
            for b in _EXTRA_BARY[: min_per - counts[t]]:
                extra_t.append(t)
                extra_b.append(b)
        if extra_t:
            et = np.array(extra_t)
            eb = np.array(extra_b)
            exy = np.einsum("nck,nc->nk", v[faces[et]][:, :, :2], eb)
            ec = np.clip(np.round((exy[:, 0] - x0) / h), 0, cols_n - 1).astype(int)
            er = np.clip(np.round((y1 - exy[:, 1]) / h), 0, rows_n - 1).astype(int)
            rows, cols = np.concatenate([rows, er]), np.concatenate([cols, ec])
            xy, tri, bary = np.concatenate([xy, exy]), np.concatenate([tri, et]), np.concatenate([bary, eb])
            on_grid = np.concatenate([on_grid, np.zeros(len(et), dtype=bool)])
        out.append(TextureLevel(
            spacing=float(h),
            grid_shape=(rows_n, cols_n),
            rows=rows,
            cols=cols,
            xy=xy,
            tri=tri,
            bary=bary,
            vertex_index=faces[tri],
            region=eyeball[tri].astype(np.int8),
            border_distance=dist[rows, cols],
            on_grid=on_grid,
        ))
    return tuple(out)


#: Barycentric points given to triangles the grid misses: the centroid, then towards each corner.
_EXTRA_BARY = np.array([[1 / 3, 1 / 3, 1 / 3], [2 / 3, 1 / 6, 1 / 6], [1 / 6, 2 / 3, 1 / 6], [1 / 6, 1 / 6, 2 / 3]])


def texture_levels(model: CandideModel, spacings: Sequence[float] = (0.02, 0.04, 0.08), *,
                   min_per_triangle: int | Sequence[int] = 3) -> tuple[TextureLevel, ...]:
    """Texture sample grids of the model, finest first.

    Parameters
    ----------
    model : CandideModel
    spacings : sequence of float, model units
        Grid steps (the default: about 4,800, 1,200 and 300 samples; at 640 x 480 with the face
        120-150 px wide one model unit is 100-125 px).
    min_per_triangle : int or sequence of int (one per level), 0 to 4
        Every front-facing triangle with fewer grid samples gets extra samples (its centroid, then
        points towards its corners) up to this many; they are placed in the grid cell nearest to
        them (the cell may hold another sample too).

    Returns
    -------
    tuple of TextureLevel, in the order of ``spacings``
    """
    sp = tuple(float(s) for s in spacings)
    if not sp or any(not (0.002 <= s <= 0.5) for s in sp):
        raise InputError(f"texture_levels: spacings must be in [0.002, 0.5] model units, got {spacings}")
    v = np.ascontiguousarray(model.vertices0, dtype=np.float64)
    f = np.ascontiguousarray(model.faces, dtype=np.int32)
    mpt = np.broadcast_to(np.asarray(min_per_triangle, dtype=int), (len(sp),))
    return _levels_cached(model.source, f.tobytes(), v.tobytes(), sp, tuple(int(np.clip(k, 0, 4)) for k in mpt))


def texture_image(level: TextureLevel, values: np.ndarray, fill: float = np.nan) -> np.ndarray:
    """Per-sample values laid out on the level's grid (for looking at a texture).

    Parameters
    ----------
    level : TextureLevel
    values : (N,) or (N, C) float
    fill : float
        Value of grid cells without a sample.

    Returns
    -------
    (rows, cols) or (rows, cols, C) float64
    """
    a = np.asarray(values, dtype=np.float64)
    if a.shape[0] != level.n:
        raise ShapeError(f"texture_image: expected {level.n} values, got {a.shape[0]}")
    out = np.full(level.grid_shape + a.shape[1:], fill, dtype=np.float64)
    out[level.rows, level.cols] = a
    return out
