"""A textured synthetic head built on the CANDIDE-3 face, with head-motion and expression curves.

The head is a list of :class:`~markerless.synthetic.mesh.Mesh` objects:

- ``face``: the Candide-3 mesh itself (113 vertices, 184 triangles), UVs by frontal projection of
  the neutral model into a procedural face texture (skin with baked shading, eyebrows, eyes with
  sclera, iris and pupil, lash lines, nostrils, lips, hairline);
- ``head``: a skull shell glued to the face's outer boundary and closing behind it (hair on top and
  at the back, ears painted on the sides), so the head looks like a head from +-40 deg of yaw;
- ``mouth``: a dark mouth cavity with teeth, a tube extruded backwards from the inner lip contour,
  which is what one sees when the jaw drops;
- ``neck`` and ``bust`` (optional): a neck that bends between the head and a shirt-coloured
  shoulder blob that does not turn with the head.

Identities and the face texture are in :mod:`markerless.synthetic.face_texture` (re-exported here).
Everything is built in Candide model units (see :mod:`tracking.face.candide`: +x the subject's
left, +y up, +z out of the face), scaled by :func:`tracking.face.candide.metric_scale` (the outer
eye corners 85-95 mm apart per identity) and placed with the head rotation ``R`` and translation
``t`` of the model origin, exactly the pose ``face.json`` records.

Eye closure (``eyes_closed``, Candide AUV6) moves the lid vertices together, so the lid skin
covers the sclera and iris (which sit behind the lids): the eye really closes in the render.

Head motion: :func:`head_motion` gives smooth yaw within +-40 deg, pitch within +-25 deg and a
little roll, rotating about a neck pivot behind and below the face. Sign conventions, for
``R = R_y(yaw) @ R_x(pitch) @ R_z(roll)`` applied to the model frame: positive yaw turns the face
towards the subject's left (+x), positive pitch tips the nose down, positive roll tilts the head
towards the subject's right shoulder (+z axis rotation, +y towards -x).

Expressions: :func:`au_curves` gives smooth 0..1 animation-unit activations, at rest (all zero)
at the start and at times in between. :class:`FacePerformance` bundles an identity, head motion
and curves and gives per-frame meshes and the ground-truth :class:`~tracking.face.candide.FaceTrack`.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from capture.errors import InputError, ShapeError
from markerless.synthetic.face_texture import (
    _IRIS_L,
    _IRIS_R,
    _MOUTH_LOOP,
    FaceIdentity,
    _model,
    _smooth_noise,
    fabric_texture,
    face_identity,
    face_texture,
    face_uv,
)
from markerless.synthetic.mesh import Mesh
from tracking.body.quaternion import quat_from_euler, quat_to_matrix
from tracking.face.candide import TRACKED_AUS, FaceTrack, candide_geometry, metric_scale

__all__ = [
    "FaceIdentity",
    "face_identity",
    "face_mesh",
    "face_texture",
    "HeadMotion",
    "head_motion",
    "au_curves",
    "ANIMATED_AUS",
    "FacePerformance",
    "face_performance",
    "HEAD_PIVOT_MODEL",
]


#: Neck pivot of the head in model units (about the atlas joint: behind and below the face).
HEAD_PIVOT_MODEL = np.array([0.0, -0.75, -1.0])
HEAD_PIVOT_MODEL.setflags(write=False)
#: Render-only extra depth of the iris quads, model units (see :func:`face_mesh`).
_IRIS_DEPTH = 0.025

# Skull ellipsoid in model units (1 unit is about 9.6 mm x 10 at 90 mm eye-corner distance):
# top of the head at y ~ 1.4, back at z ~ -1.9, half-width 0.78.
_SKULL_CENTRE = np.array([0.0, 0.35, -0.95])
_SKULL_AXES = np.array([0.78, 1.05, 0.95])


#: Animation units :func:`au_curves` animates by default (keys of the Candide model).
ANIMATED_AUS: tuple[str, ...] = (
    "jaw_drop",
    "outer_brow_raiser",
    "inner_brow_raiser",
    "lip_stretcher",
    "smile",
    "eyes_closed",
)


# ----------------------------------------------------------------------------------------------
# skull shell glued to the face boundary


@functools.lru_cache(maxsize=1)
def _rim() -> tuple[tuple[int, ...], np.ndarray, np.ndarray, np.ndarray]:
    """The face's outer boundary loop and its subdivision for the shell.

    Returns (loop vertex indices (K0,), sample edge endpoints (K, 2) int, sample lambda (K,),
    index in the ring-1 samples of each loop vertex (K0,)).
    """
    m = _model()
    edges: dict[tuple[int, int], int] = {}
    for t in m.faces:
        for a, b in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0])):
            k = (min(a, b), max(a, b))
            edges[k] = edges.get(k, 0) + 1
    bnd = [k for k, c in edges.items() if c == 1 and not (set(k) <= set(_MOUTH_LOOP))]
    nbr: dict[int, list[int]] = {}
    for a, b in bnd:
        nbr.setdefault(int(a), []).append(int(b))
        nbr.setdefault(int(b), []).append(int(a))
    start = 0
    loop = [start]
    prev = None
    cur = start
    while True:
        nxt = [n for n in nbr[cur] if n != prev]
        # go first towards +x (the subject's left) so the loop runs one fixed way
        n = max(nxt, key=lambda k: m.vertices0[k, 0]) if prev is None else nxt[0]
        if n == start:
            break
        loop.append(n)
        prev, cur = cur, n
    v = m.vertices0
    lens = [np.linalg.norm(v[loop[(i + 1) % len(loop)]] - v[loop[i]]) for i in range(len(loop))]
    total = sum(lens)
    ends, lams, first = [], [], []
    for i, L in enumerate(lens):
        n = max(2, int(round(64 * L / total)))
        first.append(len(ends))
        for k in range(n):
            ends.append((loop[i], loop[(i + 1) % len(loop)]))
            lams.append(k / n)
    return tuple(loop), np.array(ends), np.array(lams), np.array(first)


_SHELL_RINGS = 14
_SHELL_U_SPAN = 1.0625


def _shell_positions(g: np.ndarray) -> np.ndarray:
    """Shell vertices (model units) for face vertices ``g (113, 3)``: ring 0 = the loop vertices,
    rings 1.._SHELL_RINGS-1 = subdivided samples, then the back pole."""
    loop, ends, lams, _ = _rim()
    b = g[ends[:, 0]] * (1 - lams[:, None]) + g[ends[:, 1]] * lams[:, None]  # (K, 3)
    n = (b - _SKULL_CENTRE) / _SKULL_AXES
    rho = np.linalg.norm(n, axis=1)
    theta = np.arccos(np.clip(-n[:, 2] / rho, -1, 1))  # angle from the back pole (-z)
    phi = np.arctan2(n[:, 1], n[:, 0])
    rings = [g[list(loop)]]
    for i in range(1, _SHELL_RINGS):
        a = i / _SHELL_RINGS
        th = theta * (1 - a)
        w = 1 - (1 - a) ** 2.5
        r = rho * (1 - w) + 1.0 * w
        d = np.stack([np.sin(th) * np.cos(phi), np.sin(th) * np.sin(phi), -np.cos(th)], axis=1)
        rings.append(_SKULL_CENTRE + _SKULL_AXES * r[:, None] * d)
    pole = _SKULL_CENTRE + _SKULL_AXES * np.array([0.0, 0.0, -1.0])
    return np.concatenate(rings + [pole[None]])


@functools.lru_cache(maxsize=1)
def _shell_topology() -> tuple[np.ndarray, np.ndarray]:
    """Faces (T, 3) int32 and per-corner UVs (T, 3, 2) of the shell (u along the loop, v to the pole)."""
    loop, ends, lams, first = _rim()
    K0, K = len(loop), len(ends)
    s_samples = (np.arange(K)) / K  # loop parameter of each sample
    s_loop = s_samples[first]
    faces, uvs = [], []

    def vid(ring, k):
        if ring == 0:
            return k % K0
        return K0 + (ring - 1) * K + (k % K)

    def uvof(ring, k, wrap_ref=None):
        u = s_loop[k % K0] if ring == 0 else s_samples[k % K]
        if k % (K0 if ring == 0 else K) != k:  # wrapped past the seam
            u += 1.0
        return (u, ring / _SHELL_RINGS)

    # ring 0 (K0 loop vertices) -> ring 1 (K samples): fans
    for i in range(K0):
        j0, j1 = first[i], first[i + 1] if i + 1 < K0 else K
        mid = (j0 + j1 + 1) // 2
        # wound like the quads below: (ring r, ring r + 1 at j + 1, ring r + 1 at j)
        for j in range(j0, mid):
            faces.append((vid(0, i), vid(1, j + 1), vid(1, j)))
            uvs.append((uvof(0, i), uvof(1, j + 1), uvof(1, j)))
        faces.append((vid(0, i), vid(0, i + 1), vid(1, mid)))
        uvs.append((uvof(0, i), uvof(0, i + 1), uvof(1, mid)))
        for j in range(mid, j1):
            faces.append((vid(0, i + 1), vid(1, j + 1), vid(1, j)))
            uvs.append((uvof(0, i + 1), uvof(1, j + 1), uvof(1, j)))
    for r in range(1, _SHELL_RINGS - 1):
        for j in range(K):
            a, b, c, d = vid(r, j), vid(r, j + 1), vid(r + 1, j + 1), vid(r + 1, j)
            faces += [(a, b, c), (a, c, d)]
            uvs += [(uvof(r, j), uvof(r, j + 1), uvof(r + 1, j + 1)), (uvof(r, j), uvof(r + 1, j + 1), uvof(r + 1, j))]
    pole = K0 + (_SHELL_RINGS - 1) * K
    r = _SHELL_RINGS - 1
    for j in range(K):
        faces.append((vid(r, j), vid(r, j + 1), pole))
        u0, u1 = uvof(r, j)[0], uvof(r, j + 1)[0]
        uvs.append((uvof(r, j), uvof(r, j + 1), (0.5 * (u0 + u1), 1.0)))
    faces = np.array(faces, dtype=np.int32)
    uvs = np.array(uvs, dtype=np.float64)
    uvs[..., 0] /= _SHELL_U_SPAN  # the texture covers the loop parameter in [0, span): seam triangles reach past 1
    # outward winding: normals away from the skull centre
    p = _shell_positions(_model().vertices0)
    tri = p[faces]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    if np.sum(np.einsum("ij,ij->i", nrm, tri.mean(axis=1) - _SKULL_CENTRE)) < 0:
        faces = faces[:, ::-1].copy()
        uvs = uvs[:, ::-1].copy()
    return faces, uvs


@functools.lru_cache(maxsize=16)
def _shell_texture(identity: FaceIdentity, size: int = 256) -> np.ndarray:
    """Shell texture in (u = loop parameter / span, v = ring / rings) space, coloured by the 3-D neutral
    position of each texel: hair on top and at the back, ears on the sides, skin elsewhere."""
    loop, ends, lams, _ = _rim()
    W, H = size, size // 2
    u = (np.arange(W) + 0.5) / W * _SHELL_U_SPAN  # loop parameter
    vv = (np.arange(H) + 0.5) / H
    K = len(ends)
    g = _model().vertices0
    b = g[ends[:, 0]] * (1 - lams[:, None]) + g[ends[:, 1]] * lams[:, None]
    b = np.concatenate([b, b[:1]])
    s = (u % 1.0) * K
    k0 = np.floor(s).astype(int)
    f = (s - k0)[:, None]
    bb = b[k0] * (1 - f) + b[k0 + 1] * f  # (W, 3) rim points
    n = (bb - _SKULL_CENTRE) / _SKULL_AXES
    rho = np.linalg.norm(n, axis=1)
    theta = np.arccos(np.clip(-n[:, 2] / rho, -1, 1))
    phi = np.arctan2(n[:, 1], n[:, 0])
    a = vv[:, None]
    th = theta[None] * (1 - a)
    w = 1 - (1 - a) ** 2.5
    r = rho[None] * (1 - w) + w
    X = _SKULL_CENTRE[0] + _SKULL_AXES[0] * r * np.sin(th) * np.cos(phi)[None]
    Y = _SKULL_CENTRE[1] + _SKULL_AXES[1] * r * np.sin(th) * np.sin(phi)[None]
    Z = _SKULL_CENTRE[2] - _SKULL_AXES[2] * r * np.cos(th)
    rng = np.random.default_rng(identity.seed + 1299709)
    skin = np.asarray(identity.skin_bgr, np.float32) * 0.93
    hair = np.asarray(identity.hair_bgr, np.float32)
    img = np.empty((H, W, 3), np.float32)
    img[:] = skin
    # hair boundary: high at the front (the face's hairline), low at the back of the head
    h_front = identity.hairline - 0.1
    y_hair = np.interp(Z, [-1.95, -1.6, -1.1, -0.6, 0.0], [-0.35, -0.2, 0.35, h_front - 0.15, h_front])
    y_hair = np.where((np.abs(X) > 0.5) & (Z > -1.25) & (Z < -0.55), np.maximum(y_hair, 0.45), y_hair)
    noise = _smooth_noise(rng, (H, W), 1.5)
    a_hair = np.clip((Y - y_hair) / 0.06 + 0.3 * noise, 0, 1)
    strands = 1.0 + 0.08 * _smooth_noise(rng, (H, W), 0.8)
    img = img * (1 - a_hair[..., None]) + (hair * strands[..., None] * a_hair[..., None]).astype(np.float32)
    # ears: an outer ring and a darker bowl, on the sides
    ez, ey = -1.0, -0.02
    e = ((Z - ez) / 0.17) ** 2 + ((Y - ey) / 0.30) ** 2
    side = np.abs(X) > 0.45
    ring = side & (e < 1.0) & (e > 0.55)
    bowl = side & (e <= 0.55)
    img[ring] = skin * 0.85
    img[bowl] = skin * 0.62
    # shading towards the underside of the jaw
    img *= np.clip(1.0 - 0.25 * np.clip((-0.6 - Y) / 0.5, 0, 1), 0.7, 1.0)[..., None]
    return np.clip(img, 0, 1).astype(np.float32)


# ----------------------------------------------------------------------------------------------
# mouth cavity, neck, bust

_MOUTH_RINGS = ((1.0, 0.0), (0.92, -0.06), (0.80, -0.16), (0.6, -0.26), (0.3, -0.32))


def _mouth_positions(g: np.ndarray) -> np.ndarray:
    ring0 = g[list(_MOUTH_LOOP)]
    c = ring0.mean(axis=0)
    rings = [c + k * (ring0 - c) + np.array([0.0, 0.0, dz]) for k, dz in _MOUTH_RINGS]
    back = c + np.array([0.0, 0.0, _MOUTH_RINGS[-1][1] - 0.03])
    return np.concatenate(rings + [back[None]])


@functools.lru_cache(maxsize=1)
def _mouth_topology() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    K, R = len(_MOUTH_LOOP), len(_MOUTH_RINGS)
    faces, uvs = [], []
    for r in range(R - 1):
        for j in range(K):
            a, b = r * K + j, r * K + (j + 1) % K
            c, d = (r + 1) * K + (j + 1) % K, (r + 1) * K + j
            uj, uk = j / K, (j + 1) / K
            v0, v1 = r / R, (r + 1) / R
            faces += [(a, b, c), (a, c, d)]
            uvs += [((uj, v0), (uk, v0), (uk, v1)), ((uj, v0), (uk, v1), (uj, v1))]
    back = R * K
    for j in range(K):
        a, b = (R - 1) * K + j, (R - 1) * K + (j + 1) % K
        faces.append((a, b, back))
        uvs.append((((j) / K, (R - 1) / R), ((j + 1) / K, (R - 1) / R), ((j + 0.5) / K, 1.0)))
    faces = np.array(faces, np.int32)
    uvs = np.array(uvs, np.float64)
    # inward winding (seen from inside the mouth, i.e. from the front): check with an open jaw
    m = _model()
    g = candide_geometry(m, None, {"jaw_drop": 1.0})
    p = _mouth_positions(g)
    tri = p[faces]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    axis_pt = p[:K].mean(axis=0) + np.array([0, 0, -0.15])
    score = np.einsum("ij,ij->i", nrm, axis_pt - tri.mean(axis=1)).sum()
    if score < 0:
        faces = faces[:, ::-1].copy()
        uvs = uvs[:, ::-1].copy()
    # texture: dark red, teeth on the first rings of the upper (j 0..4) and lower halves
    H, W = 64, 64
    tex = np.empty((H, W, 3), np.float32)
    vv = (np.arange(H) + 0.5)[:, None] / H
    uu = (np.arange(W) + 0.5)[None, :] / W
    tex[:] = np.array([0.10, 0.10, 0.32], np.float32) * (1.0 - 0.7 * vv)[..., None]
    upper = (uu < 4.0 / K) | (uu > 7.5 / K)
    teeth_up = upper & (vv > 0.06) & (vv < 0.32)
    teeth_lo = ~upper & (vv > 0.08) & (vv < 0.28)
    gaps = (np.abs(((uu * K * 3) % 1.0) - 0.5) < 0.06)
    tex[teeth_up & ~gaps] = (0.80, 0.86, 0.88)
    tex[teeth_lo & ~gaps] = (0.68, 0.74, 0.76)
    tongue = ~upper & (vv >= 0.45)
    tex[tongue] = (0.30, 0.30, 0.62)
    return faces, uvs, tex


_NECK_Y = (-0.4, -0.75, -1.1, -1.45, -1.8, -2.2)
_NECK_AROUND = 20


@functools.lru_cache(maxsize=1)
def _neck_rest() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    ang = np.linspace(0, 2 * np.pi, _NECK_AROUND, endpoint=False)
    ring = np.stack([0.52 * np.cos(ang), np.zeros_like(ang), 0.48 * np.sin(ang)], axis=1) + [0, 0, -0.95]
    verts = np.concatenate([ring + [0, y, 0] for y in _NECK_Y])
    faces, uvs = [], []
    K = _NECK_AROUND
    for r in range(len(_NECK_Y) - 1):
        for j in range(K):
            a, b = r * K + j, r * K + (j + 1) % K
            c, d = (r + 1) * K + (j + 1) % K, (r + 1) * K + j
            faces += [(a, c, b), (a, d, c)]
            u0, u1 = j / K, (j + 1) / K
            v0, v1 = r / (len(_NECK_Y) - 1), (r + 1) / (len(_NECK_Y) - 1)
            uvs += [((u0, v0), (u1, v1), (u1, v0)), ((u0, v0), (u0, v1), (u1, v1))]
    faces = np.array(faces, np.int32)
    uvs = np.array(uvs)
    tri = verts[faces]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    out = tri.mean(axis=1) - np.array([0, 0, -0.95])
    out[:, 1] = 0
    if np.einsum("ij,ij->i", nrm, out).sum() < 0:
        faces, uvs = faces[:, ::-1].copy(), uvs[:, ::-1].copy()
    y = verts[:, 1]
    w_head = np.clip((y + 1.9) / 1.1, 0, 1)
    w_head = w_head * w_head * (3 - 2 * w_head)
    return verts, faces, uvs, w_head


@functools.lru_cache(maxsize=1)
def _bust_rest() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n_lat, n_lon = 12, 28
    centre, axes = np.array([0.0, -2.95, -1.0]), np.array([2.2, 1.2, 1.15])
    lat = np.linspace(0, np.pi, n_lat + 1)[1:-1]
    lon = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    d = np.stack(
        [np.sin(lat)[:, None] * np.cos(lon)[None], np.cos(lat)[:, None] * np.ones_like(lon)[None], np.sin(lat)[:, None] * np.sin(lon)[None]],
        axis=-1,
    ).reshape(-1, 3)
    verts = np.concatenate([d, [[0, 1, 0]], [[0, -1, 0]]]) * axes + centre
    top, bot = len(d), len(d) + 1
    faces = []
    for i in range(n_lat - 2):
        for j in range(n_lon):
            a, b = i * n_lon + j, i * n_lon + (j + 1) % n_lon
            c, e = (i + 1) * n_lon + (j + 1) % n_lon, (i + 1) * n_lon + j
            faces += [(a, b, c), (a, c, e)]
    for j in range(n_lon):
        faces.append((top, (j + 1) % n_lon, j))
        base = (n_lat - 2) * n_lon
        faces.append((bot, base + j, base + (j + 1) % n_lon))
    faces = np.array(faces, np.int32)
    tri = verts[faces]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    if np.einsum("ij,ij->i", nrm, tri.mean(axis=1) - centre).sum() < 0:
        faces = faces[:, ::-1].copy()
    # uv: cylindrical about y, v by height
    pu = (np.arctan2(verts[:, 2] - centre[2], verts[:, 0] - centre[0]) / (2 * np.pi)) % 1.0
    pv = np.clip((centre[1] + axes[1] - verts[:, 1]) / (2 * axes[1]), 0, 1)
    uv = np.stack([pu, pv], axis=1)[faces]
    # fix the seam: corners far from the triangle's first corner wrap
    d_u = uv[..., 0] - uv[:, :1, 0]
    uv[..., 0] = np.where(d_u > 0.5, uv[..., 0] - 1, np.where(d_u < -0.5, uv[..., 0] + 1, uv[..., 0]))
    uv[..., 0] = (uv[..., 0] + 1.0) / 3.0  # texture spans u in [-1, 2) -> [0, 1)
    return verts, faces, uv



# ----------------------------------------------------------------------------------------------
# the head


def _as_rotation(R) -> np.ndarray:
    if R is None:
        return np.eye(3)
    a = np.asarray(R, dtype=np.float64)
    if a.shape == (4,):
        return quat_to_matrix(a)
    if a.shape != (3, 3):
        raise ShapeError(f"face_mesh: R must be a (3, 3) rotation matrix or an xyzw quaternion (4,), got {a.shape}")
    return a


def face_mesh(
    identity: int | FaceIdentity = 0,
    shape_units: Mapping[str, float] | np.ndarray | None = None,
    au: Mapping[str, float] | np.ndarray | None = None,
    R=None,
    t=None,
    *,
    neck: bool = True,
    body_R=None,
    texture_width: int = 512,
) -> list[Mesh]:
    """The textured synthetic head at one pose and expression.

    Parameters
    ----------
    identity : int or FaceIdentity
        A seed (see :func:`face_identity`) or an identity.
    shape_units : (S,) float64 or dict {key: weight}, optional
        Candide shape-unit weights; default the identity's.
    au : (A,) float64 over the model's animation units, or dict {key or name: weight}, optional
        Animation-unit weights (0 = at rest); default all at rest.
    R : (3, 3) float64 or (4,) xyzw quaternion, optional
        Rotation of the Candide model frame in the world; default identity (face looking along +z).
    t : (3,) float64, metres, optional
        World position of the Candide model origin; default 0.
    neck : bool
        Add the ``neck`` and ``bust`` meshes.
    body_R : (3, 3) float64, optional
        World rotation of the bust (default identity); the bust is placed so the neck pivot
        (:data:`HEAD_PIVOT_MODEL`) stays joined to the head.
    texture_width : int
        Face texture width in texels.

    Returns
    -------
    list of Mesh
        ``face`` (the Candide mesh, world frame, metres: exactly
        ``candide_geometry(model, shape, au, scale=metric_scale(...), R=R, t=t)`` except that the 8
        iris vertices 67-74 sit 0.025 model units (about 2.3 mm) deeper along the model's -z, so a
        closed lid covers them cleanly), ``head``, ``mouth`` and, with ``neck``, ``neck`` and ``bust``.
    """
    ident = face_identity(int(identity)) if not isinstance(identity, FaceIdentity) else identity
    m = _model()
    su = ident.shape_dict if shape_units is None else shape_units
    s = metric_scale(m, ident.eye_corner_distance_m, su)
    Rm = _as_rotation(R)
    tv = np.zeros(3) if t is None else np.asarray(t, dtype=np.float64).reshape(3)
    g = candide_geometry(m, su, au)  # model units, model frame
    # Render-only: the iris quads sit 2.5 mm (0.025 units at 90 mm eye corners) deeper than in the
    # model, so a closed upper lid covers them without z-fighting. They are hidden behind the lids
    # near their edges anyway; the tracked surface (skin, lids, lips) is exactly the model's.
    g = g.copy()
    g[list(_IRIS_L + _IRIS_R), 2] -= _IRIS_DEPTH

    def place(p):
        return (s * p) @ Rm.T + tv

    meshes = [Mesh(place(g), m.faces, face_uv(), face_texture(ident, texture_width), "face")]
    sf, suv = _shell_topology()
    meshes.append(Mesh(place(_shell_positions(g)), sf, suv, _shell_texture(ident), "head"))
    mf, muv, mtex = _mouth_topology()
    mtex.setflags(write=False)
    meshes.append(Mesh(place(_mouth_positions(g)), mf, muv, mtex, "mouth"))
    if neck:
        Rb = np.eye(3) if body_R is None else np.asarray(body_R, dtype=np.float64)
        pivot_w = place(HEAD_PIVOT_MODEL)
        nv, nf, nuv, w_head = _neck_rest()
        head_p = place(nv)
        body_p = (s * (nv - HEAD_PIVOT_MODEL)) @ Rb.T + pivot_w
        skin_tex = fabric_texture(np.asarray(ident.skin_bgr) * 0.9, ident.seed + 11, 16)
        skin_tex.setflags(write=False)
        meshes.append(Mesh(w_head[:, None] * head_p + (1 - w_head[:, None]) * body_p, nf, nuv, skin_tex, "neck"))
        bv, bf, buv = _bust_rest()
        shirt = fabric_texture(ident.shirt_bgr, ident.seed + 13)
        shirt.setflags(write=False)
        meshes.append(Mesh((s * (bv - HEAD_PIVOT_MODEL)) @ Rb.T + pivot_w, bf, buv, shirt, "bust"))
    return meshes


# ----------------------------------------------------------------------------------------------
# motion and expression curves


def _smooth_curve(rng: np.random.Generator, n: int, period: float):
    """A smooth zero-start curve ``c(t)`` with ``|c| <= 1``: a sum of sines with phase 0 at t = 0."""
    amps = rng.uniform(0.3, 1.0, n)
    amps /= amps.sum()
    freqs = np.array([(k + 1) / period * rng.uniform(0.8, 1.25) for k in range(n)])
    signs = rng.choice([-1.0, 1.0], n)

    def c(t):
        t = np.asarray(t, dtype=np.float64)[..., None]
        return np.sum(amps * signs * np.sin(2 * np.pi * freqs * t), axis=-1)

    return c


@dataclass(frozen=True)
class HeadMotion:
    """Head rotation over frames, about a fixed neck pivot.

    Attributes
    ----------
    fps : float
    yaw_pitch_roll_rad : (F, 3) float64, radians
        ``R = R_y(yaw) @ R_x(pitch) @ R_z(roll)`` (signs in the module docstring).
    rotation_xyzw : (F, 4) float64
        The same rotations as quaternions (Candide model frame -> world).
    pivot_world_m : (F, 3) float64, metres
        World position of the neck pivot (:data:`HEAD_PIVOT_MODEL`), with a small sway.
    """

    fps: float
    yaw_pitch_roll_rad: np.ndarray
    rotation_xyzw: np.ndarray
    pivot_world_m: np.ndarray

    @property
    def n_frames(self) -> int:
        return int(self.rotation_xyzw.shape[0])

    def translation_m(self, scale: float) -> np.ndarray:
        """(F, 3) float64 metres: world position of the Candide origin for a head of ``scale``
        metres per model unit (the pivot stays where :attr:`pivot_world_m` says)."""
        R = quat_to_matrix(self.rotation_xyzw)
        return self.pivot_world_m - np.einsum("fij,j->fi", R, scale * HEAD_PIVOT_MODEL)


def head_motion(
    n_frames: int,
    fps: float,
    seed: int = 0,
    *,
    max_yaw_deg: float = 40.0,
    max_pitch_deg: float = 25.0,
    max_roll_deg: float = 8.0,
    period_s: float | None = None,
    pivot_m=(0.0, 1.5, 0.0),
    sway_m: float = 0.01,
) -> HeadMotion:
    """Smooth head rotations within the yaw/pitch/roll limits, starting frontal.

    Parameters
    ----------
    n_frames : int
    fps : float
    seed : int
    max_yaw_deg, max_pitch_deg, max_roll_deg : float, degrees
        Limits; each curve reaches 85-100 % of its limit once the clip is long enough (one period).
    period_s : float, optional
        Main period of the yaw curve; default ``clip(duration, 2.5, 8)`` seconds so even a short
        clip sweeps much of the range. Pitch runs at a different, seeded rate.
    pivot_m : (3,) float64, metres
        World position of the neck pivot at rest.
    sway_m : float, metres
        Amplitude of a slow translation of the pivot.

    Returns
    -------
    HeadMotion
        Frame 0 is frontal (yaw = pitch = roll = 0).
    """
    if n_frames < 1 or not fps > 0:
        raise InputError(f"head_motion: need n_frames >= 1 and fps > 0, got {n_frames}, {fps}")
    rng = np.random.default_rng(int(seed) + 31337)
    t = np.arange(n_frames) / float(fps)
    dur = max(n_frames / float(fps), 1e-6)
    P = float(np.clip(dur, 2.5, 8.0)) if period_s is None else float(period_s)
    lims = np.radians([max_yaw_deg, max_pitch_deg, max_roll_deg])
    angles = np.zeros((n_frames, 3))
    for k, (per, n) in enumerate(((P, 2), (P * rng.uniform(0.55, 0.8), 2), (P * 1.3, 1))):
        c = _smooth_curve(rng, n, per)
        # scale so the curve's peak over its first two periods is 85-100 % of the limit
        peak = max(np.abs(c(np.linspace(0, 2 * per, 2048))).max(), 1e-9)
        angles[:, k] = np.clip(c(t) / peak * lims[k] * rng.uniform(0.85, 1.0), -lims[k], lims[k])
    q = quat_from_euler(angles, "YXZ")
    sway = np.stack(
        [_smooth_curve(rng, 1, P * 1.7)(t), 0.3 * _smooth_curve(rng, 1, P * 1.1)(t), _smooth_curve(rng, 1, P * 2.1)(t)], axis=1
    )
    pivot = np.asarray(pivot_m, dtype=np.float64) + sway_m * sway
    return HeadMotion(float(fps), angles, q, pivot)


def _pulse(t: np.ndarray, start: float, length: float) -> np.ndarray:
    """Raised-cosine on/hold/off pulse in [0, 1] over [start, start + length]."""
    x = np.clip((t - start) / max(length, 1e-9), 0, 1)
    ramp = 0.4
    up = np.clip(x / ramp, 0, 1)
    down = np.clip((1 - x) / ramp, 0, 1)
    w = np.minimum(up, down)
    return 0.5 - 0.5 * np.cos(np.pi * w)


def au_curves(
    n_frames: int,
    fps: float,
    seed: int = 0,
    names: Sequence[str] = ANIMATED_AUS,
    *,
    rest_s: float = 0.5,
    slot_s: float = 1.0,
    all_names: Sequence[str] = TRACKED_AUS,
) -> tuple[np.ndarray, tuple[str, ...]]:
    """Smooth animation-unit activations in [0, 1], one unit at a time with gaps at rest.

    The first ``rest_s`` seconds are at rest (all zero: a neutral reference for the tracker). After
    that the units in ``names`` take turns (seeded order, repeating): each gets a slot of about
    ``slot_s`` seconds in which it rises smoothly to a seeded peak (0.5-1.0; eye closure to 1.0
    as a blink of 0.3-0.45 s) and falls back to zero, with rest between slots.

    Parameters
    ----------
    n_frames : int
    fps : float
    seed : int
    names : sequence of str
        Animated unit keys (default :data:`ANIMATED_AUS`).
    rest_s : float, seconds
    slot_s : float, seconds
        Slot length; shortened (down to 0.4 s) when the clip is too short for every unit to get one.
    all_names : sequence of str
        Columns of the result (default :data:`TRACKED_AUS`); units not in ``names`` stay zero.

    Returns
    -------
    curves : (F, A) float64 in [0, 1]
    names : tuple of A str
        The column keys (``all_names`` plus any of ``names`` not in it).
    """
    cols = list(all_names) + [n for n in names if n not in all_names]
    F = int(n_frames)
    if F < 1 or not fps > 0:
        raise InputError(f"au_curves: need n_frames >= 1 and fps > 0, got {n_frames}, {fps}")
    m = _model()
    for n in cols:
        m.au_index(n)  # raises InputError naming the unknown unit
    rng = np.random.default_rng(int(seed) + 271828)
    t = np.arange(F) / float(fps)
    out = np.zeros((F, len(cols)))
    dur = F / float(fps)
    active = dur - rest_s
    if active <= 0 or not names:
        return out, tuple(cols)
    slot = float(np.clip(active / len(names), 0.4, slot_s)) if active / len(names) < slot_s else slot_s
    n_slots = max(1, int(active // slot))
    order: list[str] = []
    while len(order) < n_slots:
        order += list(rng.permutation(list(names)))
    for k in range(n_slots):
        name = order[k]
        j = cols.index(name)
        start = rest_s + k * slot
        if name == "eyes_closed":
            length = rng.uniform(0.3, 0.45)
            peak = 1.0
        else:
            length = slot * rng.uniform(0.75, 0.95)
            peak = rng.uniform(0.5, 1.0)
        s0 = start + rng.uniform(0, max(slot - length, 0) * 0.5)
        out[:, j] = np.maximum(out[:, j], peak * _pulse(t, s0, length))
    return out, tuple(cols)


# ----------------------------------------------------------------------------------------------
# a whole performance


@dataclass(frozen=True)
class FacePerformance:
    """A synthetic face take: identity, head motion and expression curves, with exact truth.

    Attributes
    ----------
    identity : FaceIdentity
    head : HeadMotion
    au : (F, A) float64
        Animation-unit weights per frame over :attr:`au_names`.
    au_names : tuple of str
    """

    identity: FaceIdentity
    head: HeadMotion
    au: np.ndarray
    au_names: tuple[str, ...]

    @property
    def n_frames(self) -> int:
        return self.head.n_frames

    @property
    def fps(self) -> float:
        return self.head.fps

    @property
    def scale(self) -> float:
        """Metres per Candide model unit."""
        return self.identity.scale()

    def translation_m(self) -> np.ndarray:
        """(F, 3) float64 metres: world position of the Candide model origin per frame."""
        return self.head.translation_m(self.scale)

    def meshes(self, frame: int, *, neck: bool = True, texture_width: int = 512) -> list[Mesh]:
        """The head meshes of one frame (world frame, metres)."""
        f = int(frame)
        au = {n: float(self.au[f, k]) for k, n in enumerate(self.au_names)}
        return face_mesh(
            self.identity, None, au, self.head.rotation_xyzw[f], self.translation_m()[f], neck=neck, texture_width=texture_width
        )

    def track(self) -> FaceTrack:
        """The ground truth as a :class:`~tracking.face.candide.FaceTrack` (``truth/face.json``)."""
        cols = [self.au_names.index(n) if n in self.au_names else -1 for n in TRACKED_AUS]
        au = np.stack([self.au[:, c] if c >= 0 else np.zeros(self.n_frames) for c in cols], axis=1)
        return FaceTrack(
            fps=self.fps,
            shape_units=self.identity.shape_dict,
            rotation_xyzw=self.head.rotation_xyzw,
            translation_m=self.translation_m(),
            au=au,
            au_names=TRACKED_AUS,
            confidence=np.ones(self.n_frames),
            eye_corner_distance_m=self.identity.eye_corner_distance_m,
            info={"identity_seed": self.identity.seed, "scale_m_per_unit": self.scale},
        )


def face_performance(
    n_frames: int,
    fps: float,
    seed: int = 0,
    *,
    pivot_m=(0.0, 1.5, 0.0),
    max_yaw_deg: float = 40.0,
    max_pitch_deg: float = 25.0,
    animated: Sequence[str] = ANIMATED_AUS,
) -> FacePerformance:
    """A seeded :class:`FacePerformance`: :func:`face_identity`, :func:`head_motion` and
    :func:`au_curves` with the same seed.

    Parameters
    ----------
    n_frames : int
    fps : float
    seed : int
    pivot_m : (3,) float64, metres
        Where the neck pivot sits in the world (the face is about 0.1 m in front of it, along +z
        when frontal).
    max_yaw_deg, max_pitch_deg : float, degrees
    animated : sequence of str
        Animation units to animate.
    """
    ident = face_identity(seed)
    head = head_motion(n_frames, fps, seed, max_yaw_deg=max_yaw_deg, max_pitch_deg=max_pitch_deg, pivot_m=pivot_m)
    au, names = au_curves(n_frames, fps, seed, animated)
    return FacePerformance(ident, head, au, names)

