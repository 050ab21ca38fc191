"""A z-buffered, perspective-correct, textured triangle rasteriser (numpy, vectorised).

:func:`render` draws meshes as seen by a :class:`calibration.camera.Camera`, lens distortion
included exactly (see :mod:`markerless.synthetic.lens`). The pinhole core,
:func:`rasterize_pinhole`, works in two passes over the triangles, with no per-pixel Python loop:

1. **Coverage and depth.** Triangles are clipped against the near plane and projected; for every
   (triangle, pixel row) pair the covered span of pixel centres is computed exactly from the
   three edge functions, and every covered pixel gets a 64-bit key ``(inverse-depth rank << 32) |
   triangle`` reduced with ``np.minimum.at`` into the z-buffer, so the nearest triangle wins.
2. **Shading**, once per covered pixel: perspective-correct barycentrics from the winning
   triangle (screen-space barycentrics are affine in the pixel position, and ``uv / z`` and
   ``1 / z`` are affine too), texture lookup (bilinear, or trilinear mip-mapping with the level of
   detail from the analytic uv derivatives), Lambert + ambient lighting with the interpolated
   vertex normal (``shading="smooth"``) or the face normal (``"flat"``).

Anti-aliasing is by supersampling: ``supersample x supersample`` samples per output pixel on a
regular grid, box-filtered.

Conventions: pixel centres at integer coordinates; a sample at a pixel centre exactly on a
triangle edge belongs to both triangles (the z-buffer then picks one). Depth is the camera-frame Z
in metres. Triangles are lit from both sides (the normal is flipped towards the camera on back
faces) unless ``cull_backfaces`` drops those faces.
"""

from __future__ import annotations

import threading
import weakref
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from calibration.camera import Camera
from calibration.rotation import rodrigues_to_matrix
from capture.errors import InputError, ShapeError
from markerless.synthetic.lens import lens_plan
from markerless.synthetic.mesh import Mesh

__all__ = ["RenderResult", "PinholeRender", "render", "rasterize_pinhole", "DEFAULT_LIGHT_DIR"]

DEFAULT_LIGHT_DIR = (0.3, 1.0, 0.45)
"""Default direction towards the light (world frame, Y up): above, a little right and in front."""

_EMPTY = np.iinfo(np.int64).max
_TRI_MASK = np.int64(0xFFFFFFFF)
_MAX_F32_BITS = np.int64(0x7F7FFFFF)
_EDGE_EPS = 1e-9  # barycentric tolerance: samples this close outside an edge still count as inside
_FRAGMENT_CHUNK = 1 << 21
_MAX_WINDOW_SCALE = 2.0  # bound on pinhole pixels per output sub-pixel step (lens.py caps density at 1.5)


@dataclass(frozen=True, eq=False)
class RenderResult:
    """One rendered camera image.

    Attributes
    ----------
    image : (H, W, 3) uint8
        BGR.
    depth : (H, W) float32, metres
        Camera-frame Z of the surface seen at each pixel centre; inf where no mesh.
    mesh_id : (H, W) int16
        Index into the ``meshes`` argument of the mesh seen at each pixel centre; -1 where none.
    alpha : (H, W) float32
        Fraction of the pixel covered by meshes (anti-aliased coverage), in [0, 1].
    colour : (H, W, 3) float32
        BGR in [0, 1] before rounding to ``image`` (for averaging renders into motion blur).
    """

    image: np.ndarray
    depth: np.ndarray
    mesh_id: np.ndarray
    alpha: np.ndarray
    colour: np.ndarray


@dataclass(frozen=True, eq=False)
class PinholeRender:
    """A pinhole (undistorted) render, one sample per pixel (no filtering).

    Attributes
    ----------
    rgba : (Hp, Wp, 4) float32
        BGR in [0, 1] premultiplied by coverage (0 where no mesh), then alpha (1 where a mesh
        covers the pixel centre, else 0).
    depth : (Hp, Wp) float32, metres (inf where empty)
    mesh_id : (Hp, Wp) int16 (-1 where empty)
    uv : (Hp, Wp, 2) float64 or None
        Texture coordinates of the sample (NaN where empty) when asked for (tests, debugging).
    bbox : (x0, y0, x1, y1) ints or None
        Inclusive pixel bounds of the covered pixels (None when nothing is covered).
    """

    rgba: np.ndarray
    depth: np.ndarray
    mesh_id: np.ndarray
    uv: np.ndarray | None
    bbox: tuple[int, int, int, int] | None = None

    @property
    def colour(self) -> np.ndarray:
        """(Hp, Wp, 3) float32 view of the colour channels."""
        return self.rgba[:, :, :3]

    @property
    def alpha(self) -> np.ndarray:
        """(Hp, Wp) float32 view of the coverage channel."""
        return self.rgba[:, :, 3]


# ----------------------------------------------------------------------------------------------
# textures


class _Pyramid:
    """Mip levels of one texture: level 0 is the texture, each next level half the size (area)."""

    def __init__(self, texture: np.ndarray):
        levels = [np.ascontiguousarray(texture, dtype=np.float32)]
        while max(levels[-1].shape[:2]) > 1:
            h, w = levels[-1].shape[:2]
            nxt = cv2.resize(levels[-1], (max(1, w // 2), max(1, h // 2)), interpolation=cv2.INTER_AREA)
            if nxt.ndim == 2:
                nxt = nxt[:, :, None]
            levels.append(np.ascontiguousarray(nxt, dtype=np.float32))
        self.levels = levels


_PYRAMIDS: dict[int, tuple[weakref.ref, _Pyramid]] = {}
_PYR_LOCK = threading.Lock()


def _pyramid(texture: np.ndarray) -> _Pyramid:
    key = id(texture)
    with _PYR_LOCK:
        hit = _PYRAMIDS.get(key)
        if hit is not None and hit[0]() is texture:
            return hit[1]
    pyr = _Pyramid(texture)
    with _PYR_LOCK:
        for k in [k for k, (ref, _) in _PYRAMIDS.items() if ref() is None]:
            del _PYRAMIDS[k]
        try:
            _PYRAMIDS[key] = (weakref.ref(texture), pyr)
        except TypeError:  # not weak-referenceable: do not cache
            pass
    return pyr


_REMAP_COLS = 1024


def _bilinear(level: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Bilinear lookup with clamp-to-edge; u, v (N,) in [0, 1] (texel edges at i / W); (N, 3) float32.

    Uses ``cv2.remap`` (weights quantised to 1/32 texel) on the points laid out as a
    (rows, 1024) map.
    """
    h, w = level.shape[:2]
    n = u.size
    pad = (-n) % _REMAP_COLS
    mx = np.empty(n + pad, np.float32)
    my = np.empty(n + pad, np.float32)
    mx[:n] = u * w - 0.5
    my[:n] = v * h - 0.5
    mx[n:] = 0.0
    my[n:] = 0.0
    out = cv2.remap(
        level,
        mx.reshape(-1, _REMAP_COLS),
        my.reshape(-1, _REMAP_COLS),
        interpolation=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REPLICATE,
    )
    return out.reshape(-1, 3)[:n]


def _sample_texture(pyr: _Pyramid, u, v, lod, filtering: str) -> np.ndarray:
    """Texture lookup; ``lod`` (N,) is log2 of the footprint in level-0 texels (trilinear)."""
    if filtering == "bilinear" or lod is None or len(pyr.levels) == 1:
        return _bilinear(pyr.levels[0], u, v)
    top = len(pyr.levels) - 1
    lod = np.clip(np.nan_to_num(lod, nan=0.0, posinf=top, neginf=0.0), 0.0, top)
    l0 = np.floor(lod).astype(np.int64)
    frac = (lod - l0).astype(np.float32)
    out = np.empty((u.size, 3), np.float32)
    counts = np.bincount(l0, minlength=top + 1)
    for lv in np.flatnonzero(counts):
        sel = np.flatnonzero(l0 == lv) if counts[lv] != u.size else slice(None)
        us, vs = u[sel], v[sel]
        a = _bilinear(pyr.levels[lv], us, vs)
        f = frac[sel]
        blend = np.flatnonzero(f > 0) if lv < top else np.zeros(0, np.int64)
        if blend.size:  # magnified samples (lod clamped to 0) and exact levels need one lookup
            fb = f[blend][:, None]
            a[blend] = a[blend] * (1.0 - fb) + _bilinear(pyr.levels[lv + 1], us[blend], vs[blend]) * fb
        out[sel] = a
    return out


# ----------------------------------------------------------------------------------------------
# geometry


def _lambert(n: np.ndarray, light: np.ndarray, ambient: float, diffuse: float) -> np.ndarray:
    """(N,) float32 ``ambient + diffuse * max(0, n.l / |n|)`` for (N, 3) normals (any length)."""
    n = np.asarray(n, dtype=np.float32)
    nl = np.sqrt(np.einsum("ij,ij->i", n, n))
    lam = (n @ light.astype(np.float32)) / np.maximum(nl, np.float32(1e-30))
    return (np.float32(ambient) + np.float32(diffuse) * np.maximum(lam, np.float32(0.0))).astype(np.float32)


def _vertex_normals(mesh: Mesh) -> np.ndarray:
    """(V, 3) area-weighted vertex normals (unit; zero for unused vertices)."""
    p = mesh.vertices[mesh.faces]
    fn = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    vn = np.zeros_like(mesh.vertices)
    for k in range(3):
        np.add.at(vn, mesh.faces[:, k], fn)
    n = np.linalg.norm(vn, axis=1, keepdims=True)
    return np.divide(vn, n, out=np.zeros_like(vn), where=n > 0)


def _clip_near(P: np.ndarray, A: np.ndarray, near: float):
    """Clip triangles (T,3,3) with corner attributes (T,3,K) against Z > near.

    Returns the clipped triangles, their attributes and the source triangle index of each.
    Winding is preserved.
    """
    inside = P[:, :, 2] > near
    n_in = inside.sum(axis=1)
    keep = np.flatnonzero(n_in == 3)
    Ps, As, src = [P[keep]], [A[keep]], [keep]

    def lerp(pa, pb, aa, ab):
        t = ((near - pa[:, 2]) / (pb[:, 2] - pa[:, 2]))[:, None]
        return pa + t * (pb - pa), aa + t * (ab - aa)

    one = np.flatnonzero(n_in == 1)
    if one.size:
        first = np.argmax(inside[one], axis=1)
        order = (first[:, None] + np.arange(3)[None, :]) % 3
        p = P[one[:, None], order]
        a = A[one[:, None], order]
        q01, b01 = lerp(p[:, 0], p[:, 1], a[:, 0], a[:, 1])
        q02, b02 = lerp(p[:, 0], p[:, 2], a[:, 0], a[:, 2])
        Ps.append(np.stack([p[:, 0], q01, q02], axis=1))
        As.append(np.stack([a[:, 0], b01, b02], axis=1))
        src.append(one)
    two = np.flatnonzero(n_in == 2)
    if two.size:
        out = np.argmin(inside[two], axis=1)
        order = (out[:, None] + np.arange(3)[None, :]) % 3
        p = P[two[:, None], order]
        a = A[two[:, None], order]
        q01, b01 = lerp(p[:, 0], p[:, 1], a[:, 0], a[:, 1])
        q20, b20 = lerp(p[:, 0], p[:, 2], a[:, 0], a[:, 2])
        Ps.append(np.stack([q01, p[:, 1], p[:, 2]], axis=1))
        As.append(np.stack([b01, a[:, 1], a[:, 2]], axis=1))
        Ps.append(np.stack([q01, p[:, 2], q20], axis=1))
        As.append(np.stack([b01, a[:, 2], b20], axis=1))
        src.extend([two, two])
    return np.concatenate(Ps), np.concatenate(As), np.concatenate(src)


def _check_meshes(meshes) -> list[Mesh]:
    if isinstance(meshes, Mesh):
        meshes = [meshes]
    out = list(meshes)
    for i, m in enumerate(out):
        if not isinstance(m, Mesh):
            raise InputError(f"meshes[{i}]: expected a markerless.synthetic.mesh.Mesh, got {type(m).__name__}")
    if len(out) > np.iinfo(np.int16).max:
        raise InputError(f"meshes: at most {np.iinfo(np.int16).max} meshes per render, got {len(out)}")
    return out


def rasterize_pinhole(
    meshes: Sequence[Mesh],
    R_cam_world,
    t_cam_world,
    pinhole,
    size: tuple[int, int],
    *,
    light_dir_cam=None,
    ambient: float = 0.35,
    diffuse: float = 0.65,
    shading: str = "smooth",
    cull_backfaces: bool = False,
    texture_filter: str = "trilinear",
    near_m: float = 1e-3,
    return_uv: bool = False,
) -> PinholeRender:
    """Render meshes through an ideal pinhole camera, one sample per pixel centre.

    Parameters
    ----------
    meshes : sequence of Mesh (world frame)
    R_cam_world : (3, 3) float64
        Rotation taking world directions into the camera frame.
    t_cam_world : (3,) float64, metres
        ``p_cam = R_cam_world @ p_world + t_cam_world``.
    pinhole : (4,) float64
        ``fx, fy, cx, cy`` in pixels (pixel centres at integers).
    size : (int, int)
        ``(W, H)`` of the image.
    light_dir_cam : (3,) float64 or None
        Direction towards a directional light, camera frame; None lights from the camera
        (``(0, 0, -1)``).
    ambient, diffuse : float
        Shading is ``texture * (ambient + diffuse * max(0, n . l))``, clipped to [0, 1].
    shading : {"smooth", "flat"}
        Interpolated area-weighted vertex normals, or the face normal.
    cull_backfaces : bool
        Drop triangles seen from behind (faces are counter-clockwise seen from outside).
    texture_filter : {"trilinear", "bilinear"}
        Mip-mapped (level of detail from the analytic uv derivatives) or plain bilinear.
    near_m : float
        Near clipping plane, metres (> 0).
    return_uv : bool
        Also return the texture coordinates of every sample (else ``uv`` is None).

    Returns
    -------
    PinholeRender
    """
    meshes = _check_meshes(meshes)
    if shading not in ("smooth", "flat"):
        raise InputError(f"shading must be 'smooth' or 'flat', got {shading!r}")
    if texture_filter not in ("trilinear", "bilinear"):
        raise InputError(f"texture_filter must be 'trilinear' or 'bilinear', got {texture_filter!r}")
    if not near_m > 0:
        raise InputError(f"near_m must be > 0, got {near_m!r}")
    W, H = int(size[0]), int(size[1])
    if W < 1 or H < 1:
        raise InputError(f"size must be positive (W, H), got {size!r}")
    R = np.asarray(R_cam_world, dtype=np.float64)
    t = np.asarray(t_cam_world, dtype=np.float64).reshape(3)
    if R.shape != (3, 3):
        raise ShapeError(f"R_cam_world must be (3, 3), got {R.shape}")
    fx, fy, cx, cy = (float(v) for v in np.asarray(pinhole, dtype=np.float64).reshape(4))
    if light_dir_cam is None:
        light = np.array([0.0, 0.0, -1.0])
    else:
        light = np.asarray(light_dir_cam, dtype=np.float64).reshape(3)
        light = light / np.linalg.norm(light)

    rgba = np.zeros((H, W, 4), np.float32)
    depth = np.full((H, W), np.inf, np.float32)
    mesh_id = np.full((H, W), -1, np.int16)
    uv_img = np.full((H, W, 2), np.nan) if return_uv else None

    # -- gather triangles in the camera frame with per-corner attributes (uv, normal) ----------
    Ps, As, mids = [], [], []
    for i, m in enumerate(meshes):
        if m.n_faces == 0:
            continue
        vc = m.vertices @ R.T + t
        P = vc[m.faces]
        if shading == "smooth":
            nc = (_vertex_normals(m) @ R.T)[m.faces]
        else:
            fn = np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0])
            nc = np.repeat(fn[:, None, :], 3, axis=1)
        Ps.append(P)
        As.append(np.concatenate([m.uv, nc], axis=2))
        mids.append(np.full(m.n_faces, i, np.int16))
    if not Ps:
        return PinholeRender(rgba, depth, mesh_id, uv_img)
    P = np.concatenate(Ps)
    A = np.concatenate(As)
    tri_mesh = np.concatenate(mids)
    geo_n = np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0])
    front = np.einsum("ij,ij->i", geo_n, P[:, 0]) < 0
    sel = np.flatnonzero(front) if cull_backfaces else np.arange(P.shape[0])
    # drop triangles entirely behind the near plane before clipping the rest
    sel = sel[np.any(P[sel, :, 2] > near_m, axis=1)]
    P, A, src = _clip_near(P[sel], A[sel], near_m)
    src = sel[src]
    if P.shape[0] == 0:
        return PinholeRender(rgba, depth, mesh_id, uv_img)
    facing = np.where(front[src], 1.0, -1.0)
    tri_mesh = tri_mesh[src]

    # -- project; screen-space barycentric affine forms b_k = a_k x + b_k y + c_k ------------
    iz = 1.0 / P[:, :, 2]
    xs = fx * P[:, :, 0] * iz + cx
    ys = fy * P[:, :, 1] * iz + cy
    x0, x1, x2 = xs[:, 0], xs[:, 1], xs[:, 2]
    y0, y1, y2 = ys[:, 0], ys[:, 1], ys[:, 2]
    det = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
    ok = (np.abs(det) > 1e-12) & np.all(np.isfinite(xs), axis=1) & np.all(np.isfinite(ys), axis=1)
    ok &= (xs.max(axis=1) >= 0) & (xs.min(axis=1) <= W - 1) & (ys.max(axis=1) >= 0) & (ys.min(axis=1) <= H - 1)
    keep = np.flatnonzero(ok)
    if keep.size == 0:
        return PinholeRender(rgba, depth, mesh_id, uv_img)
    x0, x1, x2, y0, y1, y2, det = (a[keep] for a in (x0, x1, x2, y0, y1, y2, det))
    iz, A, facing, tri_mesh, src = iz[keep], A[keep], facing[keep], tri_mesh[keep], src[keep]
    # bary[t, k] = (ax, ay, c) with b_k(x, y) = ax x + ay y + c
    bary = np.empty((keep.size, 3, 3))
    bary[:, 0] = np.stack([y1 - y2, x2 - x1, x1 * y2 - x2 * y1], axis=1)
    bary[:, 1] = np.stack([y2 - y0, x0 - x2, x2 * y0 - x0 * y2], axis=1)
    bary[:, 2] = np.stack([y0 - y1, x1 - x0, x0 * y1 - x1 * y0], axis=1)
    bary /= det[:, None, None]
    # Affine forms of 1/z, u/z, v/z and n/z (perspective-correct interpolation).
    inv = np.einsum("tk,tkc->tc", iz, bary)  # (T, 3)
    wuv = np.einsum("tk,tkj,tkc->tjc", iz, A[:, :, 0:2], bary)  # (T, 2, 3)
    wn = (np.einsum("tk,tkj,tkc->tjc", iz, A[:, :, 2:5], bary) * facing[:, None, None]).astype(np.float32)

    # -- pass 1: coverage and depth --------------------------------------------------------------
    ymin = np.maximum(np.ceil(np.minimum(np.minimum(y0, y1), y2)), 0).astype(np.int64)
    ymax = np.minimum(np.floor(np.maximum(np.maximum(y0, y1), y2)), H - 1).astype(np.int64)
    nrows = np.maximum(ymax - ymin + 1, 0)
    n_pairs = int(nrows.sum())
    # z-buffer over the window covering all triangles (pixel (x, y) at (y - wy0) * ww + x - wx0)
    wx0 = int(max(0.0, np.floor(min(x0.min(), x1.min(), x2.min()))))
    wx1 = int(min(W - 1.0, np.ceil(max(x0.max(), x1.max(), x2.max()))))
    wy0 = int(ymin.min())
    wy1 = int(max(ymax.max(), wy0))
    ww = wx1 - wx0 + 1
    zbuf = np.full((wy1 - wy0 + 1) * ww, _EMPTY, np.int64)
    if n_pairs:
        ptri = np.repeat(np.arange(keep.size), nrows)
        start = np.cumsum(nrows) - nrows
        prow = ymin[ptri] + (np.arange(n_pairs) - start[ptri])
        # span of x where all three barycentrics >= -eps
        a = bary[ptri, :, 0]  # (P, 3)
        c = bary[ptri, :, 1] * prow[:, None] + bary[ptri, :, 2] + _EDGE_EPS
        with np.errstate(divide="ignore", invalid="ignore"):
            bound = -c / a
        lo = np.where(a > 0, bound, -np.inf).max(axis=1)
        hi = np.where(a < 0, bound, np.inf).min(axis=1)
        empty_row = np.any((a == 0) & (c < 0), axis=1)
        xlo = np.ceil(np.maximum(lo, 0.0))
        xhi = np.floor(np.minimum(hi, W - 1.0))
        width = np.where(empty_row | ~(xhi >= xlo), 0, xhi - xlo + 1).astype(np.int64)
        xlo = np.where(width > 0, xlo, 0).astype(np.int64)
        nz = np.flatnonzero(width)
        ptri, prow, xlo, width = ptri[nz], prow[nz], xlo[nz], width[nz]
        # per (triangle, row) pair: 1/z = a x + b along the row; z-buffer index = rowbase + x
        a_pair = inv[ptri, 0]
        b_pair = inv[ptri, 1] * prow + inv[ptri, 2]
        rowbase = (prow - wy0) * ww - wx0
        cum = np.cumsum(width)
        p0 = 0
        while p0 < nz.size:
            base = cum[p0 - 1] if p0 else 0
            p1 = int(np.searchsorted(cum, base + _FRAGMENT_CHUNK, side="right"))
            p1 = max(p1, p0 + 1)
            w = width[p0:p1]
            n_frag = int(w.sum())
            fstart = np.cumsum(w) - w
            fx_ = np.arange(n_frag) + np.repeat(xlo[p0:p1] - fstart, w)
            invz = np.repeat(a_pair[p0:p1], w) * fx_ + np.repeat(b_pair[p0:p1], w)
            bits = np.maximum(invz, 1e-30).astype(np.float32).view(np.int32).astype(np.int64)
            key = ((_MAX_F32_BITS - bits) << 32) | np.repeat(ptri[p0:p1], w)
            np.minimum.at(zbuf, np.repeat(rowbase[p0:p1], w) + fx_, key)
            p0 = p1

    # -- pass 2: shade each covered pixel once ---------------------------------------------------
    wpix = np.flatnonzero(zbuf != _EMPTY)
    if wpix.size == 0:
        return PinholeRender(rgba, depth, mesh_id, uv_img)
    tri = (zbuf[wpix] & _TRI_MASK).astype(np.int64)
    ipy = wpix // ww + wy0
    ipx = wpix % ww + wx0
    pix = ipy * W + ipx
    px = ipx.astype(np.float64)
    py = ipy.astype(np.float64)
    cf = inv[tri]
    D = cf[:, 0] * px + cf[:, 1] * py + cf[:, 2]
    cu = wuv[tri]  # (N, 2, 3)
    Nu = cu[:, 0, 0] * px + cu[:, 0, 1] * py + cu[:, 0, 2]
    Nv = cu[:, 1, 0] * px + cu[:, 1, 1] * py + cu[:, 1, 2]
    u = Nu / D
    v = Nv / D
    px32 = px.astype(np.float32)
    py32 = py.astype(np.float32)
    if shading == "flat":
        # every corner carries the face normal: shade once per triangle
        shade = _lambert(A[:, 0, 2:5] * facing[:, None], light, ambient, diffuse)[tri]
    else:
        cn = wn[tri]  # (N, 3, 3)
        n = cn[:, :, 0] * px32[:, None] + cn[:, :, 1] * py32[:, None] + cn[:, :, 2]
        shade = _lambert(n, light, ambient, diffuse)
    tm = tri_mesh[tri]
    rgb = np.empty((pix.size, 3), np.float32)
    present = np.flatnonzero(np.bincount(tm, minlength=len(meshes)))
    for i in present:
        sel = np.flatnonzero(tm == i) if present.size > 1 else slice(None)
        tex = meshes[i].texture
        th, tw = tex.shape[:2]
        lod = None
        if texture_filter == "trilinear":
            us, vs, Ds = u[sel], v[sel], D[sel]
            # d(u)/d(x) = (dNu/dx - u dD/dx) / D etc., scaled to texels per pixel
            cfs, cus = cf[sel], cu[sel]
            dudx = (cus[:, 0, 0] - us * cfs[:, 0]) * (tw / Ds)
            dudy = (cus[:, 0, 1] - us * cfs[:, 1]) * (tw / Ds)
            dvdx = (cus[:, 1, 0] - vs * cfs[:, 0]) * (th / Ds)
            dvdy = (cus[:, 1, 1] - vs * cfs[:, 1]) * (th / Ds)
            rho2 = np.maximum(dudx * dudx + dvdx * dvdx, dudy * dudy + dvdy * dvdy)
            with np.errstate(divide="ignore", invalid="ignore"):
                lod = 0.5 * np.log2(rho2)
        rgb[sel] = _sample_texture(_pyramid(tex), u[sel], v[sel], lod, texture_filter)
    rgb *= shade[:, None]
    np.clip(rgb, 0.0, 1.0, out=rgb)
    out = np.empty((pix.size, 4), np.float32)
    out[:, :3] = rgb
    out[:, 3] = 1.0
    rgba.reshape(-1, 4)[pix] = out
    depth.reshape(-1)[pix] = (1.0 / D).astype(np.float32)
    mesh_id.reshape(-1)[pix] = tm
    if return_uv:
        uv_img.reshape(-1, 2)[pix] = np.stack([u, v], axis=1)
    bbox = (int(ipx.min()), int(ipy.min()), int(ipx.max()), int(ipy.max()))
    return PinholeRender(rgba, depth, mesh_id, uv_img, bbox)


# ----------------------------------------------------------------------------------------------
# the camera render


def _box_downsample(sub: np.ndarray, S: int, W: int, H: int) -> np.ndarray:
    """Mean over each S x S block: (H*S, W*S, C) float32 -> (H, W, C) float32."""
    if S == 1:
        return sub
    # cv2's area resize is an exact box mean for integer factors (and much faster than numpy)
    out = cv2.resize(sub, (W, H), interpolation=cv2.INTER_AREA)
    return out if out.ndim == 3 else out[:, :, None]


def _output_window(plan, bbox, W: int, H: int):
    """Output pixels ``[x0, x1) x [y0, y1)`` whose footprint can reach the covered pinhole bbox."""
    if bbox is None:
        return None
    S = plan.supersample
    bx0, by0, bx1, by1 = bbox
    if plan.direct:
        x0, y0 = bx0 // S, by0 // S
        x1, y1 = bx1 // S + 1, by1 // S + 1
    else:
        m = 2.0 * S * _MAX_WINDOW_SCALE + 2.0  # pinhole pixels between a pixel centre and its samples
        near = (plan.centre_x >= bx0 - m) & (plan.centre_x <= bx1 + m)
        near &= (plan.centre_y >= by0 - m) & (plan.centre_y <= by1 + m)
        rows = np.flatnonzero(near.any(axis=1))
        cols = np.flatnonzero(near.any(axis=0))
        if rows.size == 0:
            return None
        x0, x1, y0, y1 = cols[0] - 1, cols[-1] + 2, rows[0] - 1, rows[-1] + 2
    x0, y0 = max(0, int(x0)), max(0, int(y0))
    x1, y1 = min(W, int(x1)), min(H, int(y1))
    if x1 <= x0 or y1 <= y0:
        return None
    return x0, y0, x1, y1


def _background(camera: Camera, background_bgr, background_image) -> np.ndarray:
    W, H = camera.image_size
    if background_image is not None:
        bg = np.asarray(background_image)
        if bg.shape != (H, W, 3):
            raise ShapeError(
                f"camera {camera.name!r}: background_image must be ({H}, {W}, 3) uint8 BGR, got {bg.shape}"
            )
        return bg.astype(np.float32) / (255.0 if bg.dtype == np.uint8 else 1.0)
    b = np.asarray(background_bgr, dtype=np.float32).reshape(-1)
    if b.size != 3:
        raise ShapeError(f"background_bgr must be 3 numbers (B, G, R in 0..255), got {background_bgr!r}")
    return np.broadcast_to(b / 255.0, (H, W, 3))


def render(
    meshes: Sequence[Mesh],
    camera: Camera,
    *,
    light_dir_world=DEFAULT_LIGHT_DIR,
    ambient: float = 0.35,
    diffuse: float = 0.65,
    supersample: int = 3,
    background_bgr=(96, 96, 96),
    background_image=None,
    shading: str = "smooth",
    cull_backfaces: bool = False,
    texture_filter: str = "trilinear",
    near_m: float = 1e-3,
) -> RenderResult:
    """Render meshes as seen by a camera, lens distortion included exactly.

    Parameters
    ----------
    meshes : sequence of Mesh
        World-frame meshes; ``mesh_id`` refers to positions in this sequence.
    camera : calibration.camera.Camera
    light_dir_world : (3,) float64 or None
        Direction towards a directional light, world frame (need not be unit); None lights
        from the camera (along its -Z axis, a "headlight").
    ambient, diffuse : float
        Lambert + ambient: ``texture * (ambient + diffuse * max(0, n . l))``, clipped to [0, 1].
    supersample : int
        S x S samples per output pixel, box-filtered (anti-aliasing; 3 gives sub-pixel-accurate
        edges and corners).
    background_bgr : 3 numbers, 0..255
        Background colour where no mesh is seen.
    background_image : (H, W, 3) uint8 or None
        Background image in the output (distorted) image, used instead of ``background_bgr``.
    shading, cull_backfaces, texture_filter, near_m
        See :func:`rasterize_pinhole`.

    Returns
    -------
    RenderResult
        ``image`` (H, W, 3) uint8 BGR, ``depth`` (H, W) float32 metres, ``mesh_id`` (H, W) int16,
        ``alpha`` (H, W) float32, ``colour`` (H, W, 3) float32.
    """
    if not isinstance(camera, Camera):
        raise InputError(f"camera: expected a calibration.camera.Camera, got {type(camera).__name__}")
    plan = lens_plan(camera, supersample)
    W, H = camera.image_size
    S = plan.supersample
    R = rodrigues_to_matrix(camera.rt_cam_world[:3])
    t = camera.rt_cam_world[3:]
    light_cam = None if light_dir_world is None else R @ np.asarray(light_dir_world, dtype=np.float64)
    bg = _background(camera, background_bgr, background_image)
    pr = rasterize_pinhole(
        meshes,
        R,
        t,
        plan.pinhole,
        plan.pinhole_size,
        light_dir_cam=light_cam,
        ambient=ambient,
        diffuse=diffuse,
        shading=shading,
        cull_backfaces=cull_backfaces,
        texture_filter=texture_filter,
        near_m=near_m,
    )
    pix = np.zeros((H, W, 4), np.float32)
    depth = np.full((H, W), np.inf, np.float32)
    mesh_id = np.full((H, W), -1, np.int16)
    win = _output_window(plan, pr.bbox, W, H)
    if win is not None:
        ox0, oy0, ox1, oy1 = win  # output pixels [ox0, ox1) x [oy0, oy1) can see covered samples
        if plan.direct:
            sub = pr.rgba[oy0 * S:oy1 * S, ox0 * S:ox1 * S]
            c = S // 2
            depth[oy0:oy1, ox0:ox1] = pr.depth[oy0 * S + c:oy1 * S:S, ox0 * S + c:ox1 * S:S]
            mesh_id[oy0:oy1, ox0:ox1] = pr.mesh_id[oy0 * S + c:oy1 * S:S, ox0 * S + c:ox1 * S:S]
        else:
            sub = cv2.remap(
                pr.rgba,
                plan.map_x[oy0 * S:oy1 * S, ox0 * S:ox1 * S],
                plan.map_y[oy0 * S:oy1 * S, ox0 * S:ox1 * S],
                interpolation=cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_CONSTANT,
                borderValue=(0.0, 0.0, 0.0, 0.0),
            )
            Wp, Hp = plan.pinhole_size
            ix = np.rint(plan.centre_x[oy0:oy1, ox0:ox1]).astype(np.int64)
            iy = np.rint(plan.centre_y[oy0:oy1, ox0:ox1]).astype(np.int64)
            inside = (ix >= 0) & (ix < Wp) & (iy >= 0) & (iy < Hp)
            flat = np.where(inside, iy * Wp + np.where(inside, ix, 0), 0)
            depth[oy0:oy1, ox0:ox1] = np.where(inside, pr.depth.reshape(-1)[flat], np.inf)
            mesh_id[oy0:oy1, ox0:ox1] = np.where(inside, pr.mesh_id.reshape(-1)[flat], -1)
        pix[oy0:oy1, ox0:ox1] = _box_downsample(np.ascontiguousarray(sub), S, ox1 - ox0, oy1 - oy0)
    a = np.clip(pix[:, :, 3], 0.0, 1.0)
    col = pix[:, :, :3] + (1.0 - a)[:, :, None] * bg
    np.clip(col, 0.0, 1.0, out=col)
    image = np.floor(col * 255.0 + 0.5).astype(np.uint8)
    return RenderResult(image=image, depth=depth, mesh_id=mesh_id, alpha=a.astype(np.float32), colour=col.astype(np.float32))
