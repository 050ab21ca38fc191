"""Visual hull by voxel carving, and its skeleton's extremities: where the tracker starts.

A voxel is kept when it projects onto foreground in every camera that sees it (at least two must
see it); one camera may miss it when four or more see it, so a hole in one mask does not cut a
limb off. The grid is aligned with the rig's up direction (the mean of the cameras' image "up"
axes: cameras are mounted upright) and centred on the subject, found first as the point nearest
to every camera's ray through its mask's centroid.

The hull's largest component is skeletonised (scikit-image, Lee et al. 1994 medial axis
thinning); the skeleton's endpoints far (along the skeleton) from the torso are the head, hands
and feet candidates that :mod:`tracking.body.initial_pose` builds its hypotheses from.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage

__all__ = ["Hull", "up_direction", "locate_subject", "carve", "Extremities", "hull_extremities"]


def up_direction(cameras) -> np.ndarray:
    """World up as the rig sees it: minus the mean of the cameras' image-down (+y) axes, unit.

    Parameters
    ----------
    cameras : sequence of calibration.camera.Camera

    Returns
    -------
    (3,) float64, unit, world
    """
    downs = np.stack([c.R_cam_world[1] for c in cameras])  # row 1 of R_cam_world = camera +y in world
    u = -downs.mean(0)
    return u / np.linalg.norm(u)


def _mask_centroid(mask: np.ndarray):
    n, lab, stats, cents = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 1:
        return None
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    if stats[k, cv2.CC_STAT_AREA] < 10:
        return None
    return cents[k]


def locate_subject(cameras, masks) -> np.ndarray | None:
    """The point nearest (least squares) to every camera's ray through its largest blob's centroid.

    Parameters
    ----------
    cameras : sequence of Camera (at the masks' resolution)
    masks : sequence of (H, W) uint8 0/1

    Returns
    -------
    (3,) float64, metres, world; None when fewer than two cameras see foreground
    """
    A = np.zeros((3, 3))
    b = np.zeros(3)
    n = 0
    for cam, m in zip(cameras, masks):
        c = _mask_centroid(m)
        if c is None:
            continue
        o, d = cam.rays_world(np.asarray(c, dtype=np.float64)[None])
        o, d = np.asarray(o).reshape(3), np.asarray(d).reshape(3)
        d = d / np.linalg.norm(d)
        P = np.eye(3) - np.outer(d, d)
        A += P
        b += P @ o
        n += 1
    if n < 2:
        return None
    return np.linalg.solve(A, b)


@dataclass(frozen=True)
class Hull:
    """A carved voxel grid.

    Attributes
    ----------
    occupied : (nx, ny, nz) bool; grid axis 1 is ``up``
    origin : (3,) float64, world position of voxel (0, 0, 0)'s centre, metres
    axes : (3, 3) float64, columns: the grid axes in the world (column 1 = up)
    voxel : float, edge length, metres
    """

    occupied: np.ndarray
    origin: np.ndarray
    axes: np.ndarray
    voxel: float

    def centres(self, idx: np.ndarray) -> np.ndarray:
        """World positions of voxel indices (N, 3) -> (N, 3) metres."""
        return self.origin + (np.asarray(idx, dtype=np.float64) * self.voxel) @ self.axes.T

    @property
    def n_voxels(self) -> int:
        return int(self.occupied.sum())

    @property
    def volume_m3(self) -> float:
        return self.n_voxels * self.voxel**3


def _frame_from_up(up: np.ndarray) -> np.ndarray:
    up = up / np.linalg.norm(up)
    ref = np.array([0.0, 0.0, 1.0]) if abs(up[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(up, ref)
    x /= np.linalg.norm(x)
    z = np.cross(x, up)
    return np.stack([x, up, z], axis=1)


def carve(cameras, masks, centre, up, *, half_extent_m: float = 1.3, voxel_m: float = 0.04,
          min_views: int = 2) -> Hull:
    """Carve the visual hull around ``centre``.

    Parameters
    ----------
    cameras : sequence of Camera (at the masks' resolution)
    masks : sequence of (H, W) uint8 0/1
    centre : (3,) float64, metres, world
    up : (3,) float64, unit, world
    half_extent_m : float: half the grid's edge
    voxel_m : float
    min_views : int: cameras that must see a voxel

    Returns
    -------
    Hull (largest 26-connected component only)
    """
    axes = _frame_from_up(np.asarray(up, dtype=np.float64))
    n = int(np.ceil(2 * half_extent_m / voxel_m)) + 1
    origin = np.asarray(centre, dtype=np.float64) - axes @ np.full(3, (n - 1) / 2 * voxel_m)
    g = np.arange(n) * voxel_m
    I, Jg, Kg = np.meshgrid(g, g, g, indexing="ij")
    pts = origin + np.stack([I, Jg, Kg], -1).reshape(-1, 3) @ axes.T
    views = np.zeros(len(pts), np.int16)
    hits = np.zeros(len(pts), np.int16)
    for cam, m in zip(cameras, masks):
        w, h = m.shape[1], m.shape[0]
        uv = cam.project_world(pts)
        ok = np.isfinite(uv).all(-1)
        ui = np.full(len(pts), -1, np.int64)
        vi = np.full(len(pts), -1, np.int64)
        ui[ok] = np.round(uv[ok, 0]).astype(np.int64)
        vi[ok] = np.round(uv[ok, 1]).astype(np.int64)
        inside = ok & (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
        views += inside
        hit = np.zeros(len(pts), bool)
        hit[inside] = m[vi[inside], ui[inside]] > 0
        hits += hit
    misses = views - hits
    allowed = np.where(views >= 4, 1, 0)
    occ = (views >= min_views) & (misses <= allowed)
    occ = occ.reshape(n, n, n)
    lab, nl = ndimage.label(occ, structure=np.ones((3, 3, 3)))
    if nl > 1:
        sizes = ndimage.sum(occ, lab, index=np.arange(1, nl + 1))
        occ = lab == (1 + int(np.argmax(sizes)))
    return Hull(occ, origin, axes, float(voxel_m))


@dataclass(frozen=True)
class Extremities:
    """What the hull's skeleton says about the body.

    Attributes
    ----------
    centroid : (3,) world, metres: the hull's centre of mass
    top, bottom : float, metres: the hull's extent along up, relative to the centroid
    lateral : (3,) world, unit: the horizontal direction the torso is widest in (shoulder line, up to sign)
    ends : (E, 3) world, metres: skeleton endpoints at least ``min_branch_m`` from the torso along the skeleton
    ends_height : (E,) metres above the centroid
    """

    centroid: np.ndarray
    top: float
    bottom: float
    lateral: np.ndarray
    ends: np.ndarray
    ends_height: np.ndarray


def _skeleton_graph_ends(skel: np.ndarray, start: tuple[int, int, int]):
    """Endpoints of a 3D skeleton and their geodesic (voxel-step) distances from ``start``."""
    pts = np.argwhere(skel)
    index = {tuple(p): i for i, p in enumerate(pts)}
    offs = [(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1) if (a, b, c) != (0, 0, 0)]
    nbrs = [[index[q] for q in ((p[0] + a, p[1] + b, p[2] + c) for a, b, c in offs) if q in index] for p in pts]
    dist = np.full(len(pts), np.inf)
    s = index[start]
    dist[s] = 0
    dq = deque([s])
    while dq:
        i = dq.popleft()
        for j in nbrs[i]:
            step = np.linalg.norm(pts[j] - pts[i])
            if dist[i] + step < dist[j]:
                dist[j] = dist[i] + step
                dq.append(j)
    deg = np.array([len(n) for n in nbrs])
    ends = np.flatnonzero(deg == 1)
    return pts, ends, dist


def hull_extremities(hull: Hull, *, min_branch_m: float = 0.3) -> Extremities | None:
    """Centroid, extent, shoulder-line direction and skeleton endpoints of a hull.

    Returns
    -------
    Extremities, or None for an empty hull
    """
    from skimage.morphology import skeletonize

    occ = hull.occupied
    idx = np.argwhere(occ)
    if len(idx) < 10:
        return None
    P = hull.centres(idx)
    centroid = P.mean(0)
    up = hull.axes[:, 1]
    h = (P - centroid) @ up
    # torso slice: between 10 % and 35 % of the height above the centroid
    span = h.max() - h.min()
    sl = (h > 0.1 * span) & (h < 0.3 * span)
    if sl.sum() < 5:
        sl = np.abs(h) < 0.2 * span
    Q = P[sl] - P[sl].mean(0)
    Q = Q - np.outer(Q @ up, up)
    _, _, Vt = np.linalg.svd(Q, full_matrices=False)
    lateral = Vt[0] - up * (Vt[0] @ up)
    lateral /= np.linalg.norm(lateral)
    skel = skeletonize(occ)
    if skel.sum() < 2:
        return Extremities(centroid, float(h.max()), float(h.min()), lateral, np.zeros((0, 3)), np.zeros(0))
    sk_idx = np.argwhere(skel)
    sk_P = hull.centres(sk_idx)
    start = tuple(sk_idx[int(np.argmin(np.linalg.norm(sk_P - centroid, axis=1)))])
    pts, ends, dist = _skeleton_graph_ends(skel, start)
    geo = dist[ends] * hull.voxel
    keep = np.isfinite(geo) & (geo >= min_branch_m)
    E = hull.centres(pts[ends[keep]])
    return Extremities(centroid, float(h.max()), float(h.min()), lateral, E, (E - centroid) @ up)
