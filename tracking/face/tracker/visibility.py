"""Which texture samples a camera sees: back-facing and self-occluded parts of the face.

A sample on a triangle facing away from the camera is hidden (the facing test of
:func:`tracking.face.tracker.projection.facing`); so is one behind another part of the face, as
the far cheek is behind the nose when the head turns by 30 degrees or more. :func:`occluded`
finds those: the model's front-facing triangles are painted into a small label image far to near
(``cv2.fillConvexPoly``, sorted by depth: the painter's algorithm, exact enough for a surface as
simple as a face), and a sample is occluded when the triangle painted at its pixel is nearer to
the camera there (its depth interpolated across it) than the sample by more than a tolerance.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["occluded", "depth_labels", "DepthLabels"]


@dataclass(frozen=True)
class DepthLabels:
    """The mesh painted into a small label image (see :func:`depth_labels`).

    Attributes
    ----------
    labels : (h, w) int32, the nearest front-facing triangle per cell (-1: none)
    planes : (T, 3) float64, each triangle's depth as ``a u + b v + c`` over cell coordinates
    origin : (2,) float64, pixels of cell (0, 0)
    cell_px : float
    """

    labels: np.ndarray
    planes: np.ndarray
    origin: np.ndarray
    cell_px: float

    def hidden(self, sample_px: np.ndarray, sample_depth: np.ndarray, tolerance_m: float = 0.008) -> np.ndarray:
        """(N,) bool: samples a nearer triangle covers (by more than ``tolerance_m`` metres)."""
        s = (np.asarray(sample_px, dtype=np.float64) - self.origin) / self.cell_px
        fin = np.isfinite(s).all(axis=1)
        col = np.clip(np.where(fin, np.round(s[:, 0]), 0).astype(int), 0, self.labels.shape[1] - 1)
        row = np.clip(np.where(fin, np.round(s[:, 1]), 0).astype(int), 0, self.labels.shape[0] - 1)
        lab = self.labels[row, col]
        hit = lab >= 0
        pl = self.planes[np.maximum(lab, 0)]
        front_depth = np.where(hit, pl[:, 0] * s[:, 0] + pl[:, 1] * s[:, 1] + pl[:, 2], np.inf)
        return fin & hit & (front_depth < np.asarray(sample_depth, dtype=np.float64) - tolerance_m)


def depth_labels(vertex_px: np.ndarray, vertex_depth: np.ndarray, faces: np.ndarray, *, cell_px: float = 2.0) -> DepthLabels | None:
    """Paint the front-facing triangles far to near into a label image (None if nothing to paint).

    Parameters
    ----------
    vertex_px : (V, 2) float64, pixels
    vertex_depth : (V,) float64, metres along the camera's z
    faces : (T, 3) int, counter-clockwise seen from outside (clockwise in the image, y down)
    cell_px : float, pixel size of a cell
    """
    vp = np.asarray(vertex_px, dtype=np.float64)
    ok = np.isfinite(vp).all(axis=1)
    f = np.asarray(faces)
    fok = ok[f].all(axis=1)
    if not fok.any():
        return None
    used = f[fok]
    lo = vp[used.ravel()].min(axis=0) - 2 * cell_px
    hi = vp[used.ravel()].max(axis=0) + 2 * cell_px
    size = np.ceil((hi - lo) / cell_px).astype(int) + 1
    if size[0] * size[1] > 4_000_000:  # a degenerate pose: nothing sensible to test
        return None
    tri = ((vp - lo) / cell_px)[used]  # (T, 3, 2)
    d1, d2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    area = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    front = area < 0
    vz = np.asarray(vertex_depth, dtype=np.float64)[used]
    depth = vz.mean(axis=1)
    M = np.concatenate([tri, np.ones(tri.shape[:2] + (1,))], axis=2)
    good = np.abs(area) > 1e-6
    planes = np.zeros((len(used), 3))
    planes[:, 2] = depth
    if good.any():
        planes[good] = np.linalg.solve(M[good], vz[good][..., None])[..., 0]
    labels = np.full((int(size[1]), int(size[0])), -1, dtype=np.int32)
    pts = np.round(tri * 16).astype(np.int32)
    for k in np.argsort(-depth):
        if front[k]:
            cv2.fillConvexPoly(labels, pts[k], int(k), lineType=cv2.LINE_8, shift=4)
    return DepthLabels(labels, planes, lo, float(cell_px))


def occluded(vertex_px: np.ndarray, vertex_depth: np.ndarray, faces: np.ndarray, sample_px: np.ndarray,
             sample_depth: np.ndarray, *, tolerance_m: float = 0.008, cell_px: float = 2.0) -> np.ndarray:
    """Samples hidden behind another part of the mesh.

    Parameters
    ----------
    vertex_px : (V, 2) float64, pixels
        The mesh's vertices projected into the camera.
    vertex_depth : (V,) float64, metres
        Their depth along the camera's z.
    faces : (T, 3) int
        Triangles, counter-clockwise seen from outside (front-facing ones are clockwise in the
        image, whose y axis points down: negative signed area there).
    sample_px : (N, 2) float64, pixels
    sample_depth : (N,) float64, metres
    tolerance_m : float, metres
        A triangle must be this much nearer than the sample to hide it.
    cell_px : float
        Pixel size of the label image.

    Returns
    -------
    (N,) bool, True where a nearer triangle covers the sample
    """
    dl = depth_labels(vertex_px, vertex_depth, faces, cell_px=cell_px)
    if dl is None or len(sample_px) == 0:
        return np.zeros(len(sample_px), dtype=bool)
    return dl.hidden(sample_px, sample_depth, tolerance_m)
