"""A procedural, skinned, clothed human mesh for the default skeleton.

:func:`body_model` builds, around the rest pose of a
:func:`tracking.body.skeleton.default_skeleton` (T-pose, Y up, facing +Z, left = +X):

- a torso swept along the spine (super-elliptic cross-sections: hips, waist, chest, shoulders),
  closed at the crotch and the neck;
- a neck, and a head ellipsoid (hair on the top and back, eyes and mouth marks in front so the
  facing direction reads);
- arms as tapered tubes from the shoulder through elbow and wrist into a flattened hand;
- legs as tapered tubes from the hip through the knee to the ankle;
- feet swept from heel to toe tip with a flat-ish sole at the floor (y = 0 at rest).

Every part is a closed tube (triangles counter-clockwise seen from outside). Joint centres lie
inside the mesh where an anatomist would put them (hip joints inside the pelvis, the knee inside the
knee, ...). About 2,800 vertices and 5,500 triangles at the default resolution.

Skinning weights (V, J) are smooth: along each limb a vertex belongs to the bone it lies on, and
within a blend zone around each joint (about the limb radius) it blends the two bones with a
smoothstep, so rows sum to 1 and the mesh bends smoothly; the torso blends pelvis/spine/chest/neck
by height, hands it to the clavicles near the shoulders and to the hip joints at the buttocks.
:func:`posed_body_mesh` poses it by linear blend skinning
(:func:`retarget.skinning.linear_blend_skinning`).

Texture: one atlas with a cell per part; colours per limb group (shirt on torso and sleeves,
trousers on the lower torso and legs, skin on hands, neck, head and - with short sleeves - the
forearms, shoes on the feet, hair), seeded, with faint fabric noise and seams.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import cv2
import numpy as np

from capture.errors import InputError, ShapeError
from markerless.synthetic.mesh import Mesh
from retarget.skinning import linear_blend_skinning
from tracking.body.kinematics import global_transforms
from tracking.body.skeleton import DEFAULT_JOINTS, Skeleton, default_skeleton

__all__ = [
    "BodyModel",
    "body_model",
    "posed_body_mesh",
    "posed_body_meshes",
    "face_pose_on_body",
    "face_track_on_body",
    "body_colours",
    "PART_NAMES",
    "LIMB_GROUPS",
]

#: Mesh parts, in vertex order.
PART_NAMES: tuple[str, ...] = (
    "torso", "neck", "head", "l_arm", "r_arm", "l_leg", "r_leg", "l_foot", "r_foot",
)  # fmt: skip

#: Clothing/colour group of each part ("arm" parts carry sleeve and skin, "torso" shirt and trousers).
LIMB_GROUPS: Mapping[str, str] = {
    "torso": "shirt", "neck": "skin", "head": "skin", "l_arm": "shirt", "r_arm": "shirt",
    "l_leg": "trousers", "r_leg": "trousers", "l_foot": "shoes", "r_foot": "shoes",
}  # fmt: skip

_SHIRTS = ((0.60, 0.32, 0.12), (0.15, 0.50, 0.20), (0.18, 0.18, 0.62), (0.15, 0.60, 0.75), (0.55, 0.20, 0.50), (0.75, 0.75, 0.72))
_TROUSERS = ((0.35, 0.20, 0.12), (0.18, 0.18, 0.18), (0.20, 0.35, 0.45), (0.50, 0.45, 0.40), (0.12, 0.22, 0.15))
_SHOES = ((0.08, 0.08, 0.08), (0.12, 0.20, 0.35), (0.70, 0.70, 0.70), (0.10, 0.10, 0.40))
_SKINS = ((0.66, 0.76, 0.93), (0.50, 0.62, 0.82), (0.34, 0.46, 0.66), (0.20, 0.28, 0.42))
_HAIRS = ((0.05, 0.06, 0.08), (0.08, 0.14, 0.24), (0.12, 0.22, 0.36), (0.30, 0.52, 0.70))

# Atlas cells (column, row) in a 4 x 3 grid.
_CELLS = {"torso": (0, 0), "neck": (1, 0), "head": (2, 0), "l_arm": (3, 0), "r_arm": (0, 1), "l_leg": (1, 1),
          "r_leg": (2, 1), "l_foot": (3, 1), "r_foot": (0, 2)}  # fmt: skip
_GRID = (4, 3)

# Reference heights of the default skeleton at 1.75 m (tracking.body.skeleton) used to place
# the torso cross-sections; mapped piecewise-linearly onto the actual skeleton.
_REF_H = {"hip": 0.90, "pelvis": 0.95, "spine": 1.05, "chest": 1.25, "shoulder": 1.43, "neck": 1.49}
# torso stations at 1.75 m: height, half-width (x), half-depth (z), centre z offset
_TORSO = np.array(
    [
        [0.80, 0.085, 0.070, 0.000],
        [0.85, 0.150, 0.100, 0.005],
        [0.91, 0.175, 0.115, 0.010],
        [0.98, 0.165, 0.110, 0.012],
        [1.05, 0.148, 0.100, 0.015],
        [1.12, 0.148, 0.102, 0.020],
        [1.20, 0.157, 0.110, 0.025],
        [1.28, 0.167, 0.118, 0.028],
        [1.35, 0.177, 0.118, 0.024],
        [1.40, 0.185, 0.110, 0.014],
        [1.44, 0.172, 0.094, 0.002],
        [1.47, 0.125, 0.075, -0.004],
        [1.50, 0.062, 0.055, 0.000],
    ]
)


def _smoothstep(e0: float, e1: float, x: np.ndarray) -> np.ndarray:
    """0 below e0, 1 above e1 (or reversed if e0 > e1), C1-smooth in between."""
    t = np.clip((np.asarray(x, dtype=np.float64) - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


@dataclass
class _Part:
    name: str
    verts: np.ndarray  # (V, 3)
    faces: np.ndarray  # (T, 3) local indices
    uv: np.ndarray  # (T, 3, 2) local uv in [0, 1]^2 within the part's cell
    weights: np.ndarray  # (V, J)


def _tube(C, T, N, a, b, sv, *, m: int, power: float = 2.0, dome0: float | None = None, dome1: float | None = None,
          dome_rings: int = 3):
    """Sweep cross-sections along stations.

    Parameters
    ----------
    C, T, N : (n, 3) station centres, unit tangents, unit reference normals (perpendicular to T)
    a, b : (n,) half-extents along N and B = T x N
    sv : (n,) station parameter in [0, 1] (texture v)
    m : points around
    power : super-ellipse exponent (2 = ellipse; larger = boxier)
    dome0, dome1 : depth of a dome closing the start / end (None = flat cap to a centre pole)

    Returns
    -------
    verts (V, 3), faces (F, 3), uv (F, 3, 2), station (V,) float (fractional station index, with
    domes beyond the ends) and pos_param (V,) the corresponding sv.
    """
    C, T, N = (np.asarray(x, dtype=np.float64) for x in (C, T, N))
    a, b, sv = (np.asarray(x, dtype=np.float64) for x in (a, b, sv))
    B = np.cross(T, N)
    # domes: extra stations shrinking along -T (start) / +T (end)
    def dome(i, sign, depth):
        ang = np.linspace(0, np.pi / 2, dome_rings + 2)[1:-1]  # exclude the ring itself and the pole
        cs, sn = np.cos(ang), np.sin(ang)
        Cd = C[i] + sign * depth * sn[:, None] * T[i]
        return Cd, np.repeat(T[i][None], len(ang), 0), np.repeat(N[i][None], len(ang), 0), a[i] * cs, b[i] * cs, C[i] + sign * depth * T[i]

    pole0 = pole1 = None
    if dome0 is not None:
        Cd, Td, Nd, ad, bd, pole0 = dome(0, -1.0, dome0)
        C, T, N = np.concatenate([Cd[::-1], C]), np.concatenate([Td, T]), np.concatenate([Nd, N])
        a, b = np.concatenate([ad[::-1], a]), np.concatenate([bd[::-1], b])
        sv = np.concatenate([np.full(len(ad), sv[0]), sv])
    if dome1 is not None:
        Cd, Td, Nd, ad, bd, pole1 = dome(len(C) - 1, 1.0, dome1)
        C, T, N = np.concatenate([C, Cd]), np.concatenate([T, Td]), np.concatenate([N, Nd])
        a, b = np.concatenate([a, ad]), np.concatenate([b, bd])
        sv = np.concatenate([sv, np.full(len(ad), sv[-1])])
    B = np.cross(T, N)
    if pole0 is None:
        pole0 = C[0]
    if pole1 is None:
        pole1 = C[-1]
    n = len(C)
    th = 2 * np.pi * np.arange(m) / m
    cs, sn = np.cos(th), np.sin(th)
    e = 2.0 / power
    cs, sn = np.sign(cs) * np.abs(cs) ** e, np.sign(sn) * np.abs(sn) ** e
    V = C[:, None] + (a[:, None, None] * cs[None, :, None]) * N[:, None] + (b[:, None, None] * sn[None, :, None]) * B[:, None]
    V = V.reshape(-1, 3)
    verts = np.concatenate([V, pole0[None], pole1[None]])
    p0, p1 = n * m, n * m + 1
    i, j = np.meshgrid(np.arange(n - 1), np.arange(m), indexing="ij")
    i, j = i.ravel(), j.ravel()
    jn = (j + 1) % m
    A, Bq, Cq, D = i * m + j, i * m + jn, (i + 1) * m + jn, (i + 1) * m + j
    quads = np.concatenate([np.stack([A, Bq, Cq], 1), np.stack([A, Cq, D], 1)])
    u_j, u_jn = j / m, (j + 1) / m
    v_i, v_in = sv[i], sv[i + 1]
    quv = np.concatenate(
        [np.stack([np.stack([u_j, v_i], 1), np.stack([u_jn, v_i], 1), np.stack([u_jn, v_in], 1)], 1),
         np.stack([np.stack([u_j, v_i], 1), np.stack([u_jn, v_in], 1), np.stack([u_j, v_in], 1)], 1)]
    )
    jj = np.arange(m)
    jjn = (jj + 1) % m
    cap0 = np.stack([np.full(m, p0), jjn, jj], 1)
    cap1 = np.stack([np.full(m, p1), (n - 1) * m + jj, (n - 1) * m + jjn], 1)
    uc = (jj + 0.5) / m
    cap0_uv = np.stack([np.stack([uc, np.full(m, sv[0])], 1), np.stack([(jj + 1) / m, np.full(m, sv[0])], 1),
                        np.stack([jj / m, np.full(m, sv[0])], 1)], 1)
    cap1_uv = np.stack([np.stack([uc, np.full(m, sv[-1])], 1), np.stack([jj / m, np.full(m, sv[-1])], 1),
                        np.stack([(jj + 1) / m, np.full(m, sv[-1])], 1)], 1)
    faces = np.concatenate([quads, cap0, cap1]).astype(np.int64)
    uv = np.concatenate([quv, cap0_uv, cap1_uv])
    station = np.concatenate([np.repeat(np.arange(n, dtype=np.float64), m), [-1.0, float(n)]])
    n_dome0 = dome_rings if dome0 is not None else 0
    return verts, faces, uv, station - n_dome0, n_dome0


def _frames_along(points: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit tangents (averaged at interior points) and reference normals perpendicular to them."""
    d = np.diff(points, axis=0)
    d = _unit(d)
    T = np.concatenate([d[:1], _unit(d[:-1] + d[1:]), d[-1:]]) if len(d) > 1 else np.concatenate([d, d])
    ref = np.broadcast_to(np.asarray(ref, dtype=np.float64), T.shape)
    N = ref - np.sum(ref * T, axis=1, keepdims=True) * T
    return T, _unit(N)


def _chain_weights(s: np.ndarray, knots: list[float], joints: list[int], blends: list[float], J: int) -> np.ndarray:
    """Weights along a limb: segment k (between knots k and k+1) belongs to joints[k]; at knot k
    (k >= 1) the weight passes from joints[k-1] to joints[k] over +-blends[k-1]."""
    w = np.zeros((len(s), J))
    frac = [np.ones(len(s))]
    for k in range(1, len(joints)):
        frac.append(_smoothstep(knots[k] - blends[k - 1], knots[k] + blends[k - 1], s))
    # joint k gets frac_k * (1 - frac_{k+1})
    for k, jt in enumerate(joints):
        nxt = frac[k + 1] if k + 1 < len(joints) else np.zeros(len(s))
        w[:, jt] += frac[k] * (1.0 - nxt)
    return w


def _polyline_stations(knots_pts: np.ndarray, n: int, dense_at=(), width: float = 0.04,
                        gain: float = 2.5) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``n`` points along a polyline, denser (by up to ``1 + gain``) within about ``width`` of the
    knots listed in ``dense_at`` (the joints, where the skin bends and the weights blend); returns
    points, their arc length s, and the knots' arc lengths."""
    seg = np.linalg.norm(np.diff(knots_pts, axis=0), axis=1)
    ks = np.concatenate([[0.0], np.cumsum(seg)])
    fine = np.linspace(0, ks[-1], 2000)
    dens = np.ones_like(fine)
    for i in dense_at:
        dens += gain * np.exp(-(((fine - ks[i]) / width) ** 2))
    cdf = np.concatenate([[0.0], np.cumsum(0.5 * (dens[1:] + dens[:-1]) * np.diff(fine))])
    s = np.interp(np.linspace(0, cdf[-1], n), cdf, fine)
    pts = np.stack([np.interp(s, ks, knots_pts[:, c]) for c in range(3)], axis=1)
    return pts, s, ks


def body_colours(seed: int = 0) -> dict[str, tuple[float, float, float]]:
    """Seeded clothing and skin colours (BGR in [0, 1]) by group: shirt, trousers, shoes, skin, hair."""
    rng = np.random.default_rng(int(seed) + 4242)

    def pick(pal):
        c = np.asarray(pal[rng.integers(len(pal))]) * rng.uniform(0.9, 1.1, 3)
        return tuple(float(x) for x in np.clip(c, 0, 1))

    return {"shirt": pick(_SHIRTS), "trousers": pick(_TROUSERS), "shoes": pick(_SHOES), "skin": pick(_SKINS), "hair": pick(_HAIRS)}


@dataclass(frozen=True, eq=False)
class BodyModel:
    """A skinned, textured body for a skeleton.

    Attributes
    ----------
    skeleton : Skeleton
    vertices_rest : (V, 3) float64, metres, world, rest pose
    faces : (T, 3) int32, counter-clockwise seen from outside
    uv : (T, 3, 2) float64, per face corner, in [0, 1], v down
    texture : (Ht, Wt, 3) float32, BGR in [0, 1]
    weights : (V, J) float64, rows summing to 1
    T_world_joint_rest : (J, 4, 4) float64, rest (bind) transforms, joint to world
    part : (V,) int16, index into :data:`PART_NAMES`
    colours : dict, group -> BGR
    seed : int
    """

    skeleton: Skeleton
    vertices_rest: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    texture: np.ndarray
    weights: np.ndarray
    T_world_joint_rest: np.ndarray
    part: np.ndarray
    colours: Mapping[str, tuple[float, float, float]]
    seed: int = 0

    def __post_init__(self):
        for name, dt in (("vertices_rest", np.float64), ("faces", np.int32), ("uv", np.float64), ("texture", np.float32),
                         ("weights", np.float64), ("T_world_joint_rest", np.float64), ("part", np.int16)):
            a = np.array(getattr(self, name), dtype=dt, copy=True)
            a.setflags(write=False)
            object.__setattr__(self, name, a)

    @property
    def n_vertices(self) -> int:
        return int(self.vertices_rest.shape[0])

    def rest_mesh(self, name: str = "body") -> Mesh:
        """The body in its rest pose as a :class:`Mesh`."""
        return Mesh(self.vertices_rest, self.faces, self.uv, self.texture, name)

    def part_vertices(self, name: str) -> np.ndarray:
        """(n,) int indices of the vertices of part ``name`` (one of :data:`PART_NAMES`)."""
        if name not in PART_NAMES:
            raise InputError(f"BodyModel.part_vertices: unknown part {name!r}; parts: {', '.join(PART_NAMES)}")
        return np.flatnonzero(self.part == PART_NAMES.index(name))


def _joint(sk: Skeleton, name: str) -> int:
    return sk.index(name)


def body_model(skeleton: Skeleton | None = None, seed: int = 0, *, short_sleeves: bool | None = None,
               distinct_sides: bool = False, texture_size: int = 512, resolution: float = 1.0) -> BodyModel:
    """Build the skinned body for a skeleton with the default joint names.

    Parameters
    ----------
    skeleton : Skeleton, optional
        Must have the 21 :data:`tracking.body.skeleton.DEFAULT_JOINTS` (any proportions, T-pose rest
        like :func:`default_skeleton`); default ``default_skeleton()``.
    seed : int
        Clothing colours and details.
    short_sleeves : bool, optional
        Default seeded.
    distinct_sides : bool
        Tint the left sleeve/trouser leg warmer and the right cooler (helps tell left from right).
    texture_size : int
        Atlas width in texels.
    resolution : float
        Multiplies the number of points around and along each part (1.0: about 5,500 triangles).

    Returns
    -------
    BodyModel
    """
    sk = default_skeleton() if skeleton is None else skeleton
    missing = [n for n in DEFAULT_JOINTS if n not in sk.joint_names]
    if missing:
        raise InputError(f"body_model: the skeleton lacks joints {missing}; map the motion onto default_skeleton() first "
                         "(markerless.synthetic.walk.bvh_to_default_skeleton)")
    J = sk.n_joints
    P = sk.rest_positions_m()
    jx = {n: _joint(sk, n) for n in DEFAULT_JOINTS}
    k = (P[jx["head"], 1] - P[jx["l_ankle"], 1]) / 1.54  # size factor vs the 1.75 m default
    # the rest pose stands on the floor y = 0 (default_skeleton); otherwise put the sole 7 cm (at
    # 1.75 m) below the ankle
    floor_y = 0.0 if P[jx["l_ankle"], 1] > 0.02 * k else P[jx["l_ankle"], 1] - 0.07 * k
    rng = np.random.default_rng(int(seed) + 99991)
    if short_sleeves is None:
        short_sleeves = bool(rng.random() < 0.4)
    res = float(resolution)

    def R(n):  # scaled resolution
        return max(4, int(round(n * res)))

    parts: list[_Part] = []

    # ---- torso
    ref_y = np.array([_REF_H["hip"], _REF_H["pelvis"], _REF_H["spine"], _REF_H["chest"], _REF_H["shoulder"], _REF_H["neck"]])
    act_y = np.array([P[jx["l_hip"], 1], P[jx["pelvis"], 1], P[jx["spine"], 1], P[jx["chest"], 1], P[jx["l_shoulder"], 1],
                      P[jx["neck"], 1]])
    tab = _TORSO
    ys = np.interp(tab[:, 0], ref_y, act_y, left=None, right=None)
    lo = tab[:, 0] < ref_y[0]
    ys[lo] = act_y[0] + (tab[lo, 0] - ref_y[0]) * k
    hi = tab[:, 0] > ref_y[-1]
    ys[hi] = act_y[-1] + (tab[hi, 0] - ref_y[-1]) * k
    # densify the stations
    n_t = R(20)
    fine = np.linspace(ys[0], ys[-1], 2000)
    dens = 1.0 + sum(2.0 * np.exp(-(((fine - P[jx[n], 1]) / (0.05 * k)) ** 2)) for n in ("spine", "chest", "neck"))
    cdf = np.concatenate([[0.0], np.cumsum(0.5 * (dens[1:] + dens[:-1]) * np.diff(fine))])
    yy = np.interp(np.linspace(0, cdf[-1], n_t), cdf, fine)
    aa = np.interp(yy, ys, tab[:, 1]) * k
    bb = np.interp(yy, ys, tab[:, 2]) * k
    zc = np.interp(yy, ys, tab[:, 3]) * k
    x0 = P[jx["pelvis"], 0]
    z0 = P[jx["pelvis"], 2]
    C = np.stack([np.full(n_t, x0), yy, z0 + zc], 1)
    T = np.tile([0.0, 1.0, 0.0], (n_t, 1))
    N = np.tile([0.0, 0.0, 1.0], (n_t, 1))  # theta = 0 in front; B = T x N = +x (left)
    sv = (yy - yy[0]) / (yy[-1] - yy[0])
    v, f, uv, st, _ = _tube(C, T, N, aa, bb, sv, m=R(20), power=2.6, dome0=0.6 * bb[0], dome1=0.5 * bb[-1])
    y = v[:, 1]
    ys_ = P[jx["spine"], 1]
    yc_ = P[jx["chest"], 1]
    yn_ = P[jx["neck"], 1]
    w = _chain_weights(y, [y.min() - 1, ys_, yc_, yn_], [jx["pelvis"], jx["spine"], jx["chest"], jx["neck"]],
                       [0.06 * k, 0.08 * k, 0.045 * k], J)
    ax = np.abs(v[:, 0] - x0)
    for side in ("l", "r"):
        sel = (v[:, 0] - x0) * (1 if side == "l" else -1) > 0
        f_cl = _smoothstep(0.07 * k, 0.16 * k, ax) * _smoothstep(yc_ + 0.04 * k, yc_ + 0.14 * k, y) * sel
        moved = w[:, jx["chest"]] * f_cl
        w[:, jx["chest"]] -= moved
        w[:, jx[f"{side}_clavicle"]] += moved
        yh = P[jx[f"{side}_hip"], 1]
        f_hip = 0.6 * _smoothstep(yh + 0.03 * k, yh - 0.08 * k, y) * _smoothstep(0.02 * k, 0.09 * k, ax) * sel
        moved = w[:, jx["pelvis"]] * f_hip
        w[:, jx["pelvis"]] -= moved
        w[:, jx[f"{side}_hip"]] += moved
    parts.append(_Part("torso", v, f, uv, w))

    # ---- neck: from inside the chest top to inside the head
    pn, ph = P[jx["neck"]], P[jx["head"]]
    up = _unit(ph - pn)
    knots = np.stack([pn - up * 0.06 * k, pn, ph, ph + up * 0.05 * k])
    pts, s, ks = _polyline_stations(knots, R(10), dense_at=(1, 2), width=0.03 * k)
    Tn, Nn = _frames_along(pts, [0.0, 0.0, 1.0])
    rad = np.interp(s, ks, np.array([0.058, 0.055, 0.05, 0.048]) * k)
    v, f, uv, st, nd = _tube(pts + np.array([0, 0, 0.005 * k]), Tn, Nn, rad, rad * 0.95, s / s[-1], m=R(14), dome0=None, dome1=None)
    sv_ = np.interp(np.clip(st, 0, len(s) - 1), np.arange(len(s)), s)
    w = _chain_weights(sv_, [0.0, ks[1], ks[2]], [jx["chest"], jx["neck"], jx["head"]], [0.045 * k, 0.04 * k], J)
    parts.append(_Part("neck", v, f, uv, w))

    # ---- head ellipsoid (lat-long), slightly forward of the skull base joint
    hc = ph + np.array([0.0, 0.035, 0.018]) * k
    ha = np.array([0.078, 0.115, 0.100]) * k
    n_lat = R(12)
    lat = np.linspace(-np.pi / 2, np.pi / 2, n_lat + 2)[1:-1]
    C = np.stack([np.full(n_lat, hc[0]), hc[1] + ha[1] * np.sin(lat), np.full(n_lat, hc[2])], 1)
    T = np.tile([0.0, 1.0, 0.0], (n_lat, 1))
    N = np.tile([0.0, 0.0, 1.0], (n_lat, 1))
    sv = (lat - lat[0]) / (lat[-1] - lat[0])
    v, f, uv, st, _ = _tube(C, T, N, ha[2] * np.cos(lat), ha[0] * np.cos(lat), sv, m=R(18))
    # the tube builder's poles sit at the end stations; move them to the ellipsoid's poles
    v[-2] = hc - np.array([0, ha[1], 0])
    v[-1] = hc + np.array([0, ha[1], 0])
    w = np.zeros((len(v), J))
    w[:, jx["head"]] = 1.0
    parts.append(_Part("head", v, f, uv, w))

    # ---- arms: shoulder -> elbow -> wrist -> hand tip
    for side in ("l", "r"):
        ps, pe, pw = P[jx[f"{side}_shoulder"]], P[jx[f"{side}_elbow"]], P[jx[f"{side}_wrist"]]
        d = _unit(pw - pe)
        knots = np.stack([ps - _unit(pe - ps) * 0.03 * k, ps, ps + 0.45 * (pe - ps), pe, pe + 0.35 * (pw - pe), pw,
                          pw + d * 0.09 * k, pw + d * 0.17 * k])
        pts, s, ks = _polyline_stations(knots, R(22), dense_at=(1, 3, 5), width=0.04 * k)
        T, N = _frames_along(pts, [0.0, 0.0, 1.0])
        ra = np.interp(s, ks, np.array([0.052, 0.056, 0.049, 0.041, 0.043, 0.030, 0.046, 0.036]) * k)  # along N
        rb = np.interp(s, ks, np.array([0.052, 0.056, 0.047, 0.039, 0.039, 0.025, 0.016, 0.012]) * k)  # along B
        v, f, uv, st, nd = _tube(pts, T, N, ra, rb, s / s[-1], m=R(12), power=2.2, dome0=0.04 * k, dome1=0.02 * k)
        sv_ = _station_s(v, pts, T, s)
        w = _chain_weights(sv_, [0.0, ks[1], ks[3], ks[5]],
                           [jx[f"{side}_clavicle"], jx[f"{side}_shoulder"], jx[f"{side}_elbow"], jx[f"{side}_wrist"]],
                           [0.045 * k, 0.045 * k, 0.03 * k], J)
        parts.append(_Part(f"{side}_arm", v, f, uv, w))

    # ---- legs: (inside the pelvis) -> hip -> knee -> ankle
    for side in ("l", "r"):
        ph_, pk, pa = P[jx[f"{side}_hip"]], P[jx[f"{side}_knee"]], P[jx[f"{side}_ankle"]]
        knots = np.stack([ph_ + _unit(ph_ - pk) * 0.05 * k, ph_, ph_ + (pk - ph_) * 0.5, pk, pa + (pk - pa) * 0.55, pa])
        pts, s, ks = _polyline_stations(knots, R(22), dense_at=(1, 3, 5), width=0.05 * k)
        T, N = _frames_along(pts, [0.0, 0.0, 1.0])
        r = np.interp(s, ks, np.array([0.082, 0.088, 0.074, 0.058, 0.062, 0.040]) * k)
        v, f, uv, st, nd = _tube(pts, T, N, r, r * 0.96, s / s[-1], m=R(14), dome0=0.05 * k, dome1=0.03 * k)
        sv_ = _station_s(v, pts, T, s)
        w = _chain_weights(sv_, [-1.0, ks[1], ks[3], ks[5]],
                           [jx["pelvis"], jx[f"{side}_hip"], jx[f"{side}_knee"], jx[f"{side}_ankle"]],
                           [0.05 * k, 0.055 * k, 0.03 * k], J)
        parts.append(_Part(f"{side}_leg", v, f, uv, w))

    # ---- feet: heel -> toe tip along the foot's forward direction, sole on the floor
    for side in ("l", "r"):
        pa, pt = P[jx[f"{side}_ankle"]], P[jx[f"{side}_toe"]]
        fwd = pt - pa
        fwd[1] = 0.0
        fwd = _unit(fwd)
        L_at = float(np.dot(pt - pa, fwd))  # ankle-to-ball distance (0.14 m at 1.75 m)
        zf = np.linspace(-0.055 * k, L_at + 0.065 * k, 2000)
        dens = 1.0 + 2.0 * np.exp(-(((zf - L_at) / (0.03 * k)) ** 2))
        cdf = np.concatenate([[0.0], np.cumsum(0.5 * (dens[1:] + dens[:-1]) * np.diff(zf))])
        zs = np.interp(np.linspace(0, cdf[-1], R(13)), cdf, zf)
        knots_z = np.array([-0.055, -0.02, 0.03, 0.10, 0.14, 0.205]) * k
        knots_z[4] = L_at
        knots_z[5] = L_at + 0.065 * k
        knots_z[3] = 0.7 * L_at
        top = np.interp(zs, knots_z, np.array([0.070, 0.105, 0.095, 0.062, 0.046, 0.030]) * k) + floor_y
        half_w = np.interp(zs, knots_z, np.array([0.030, 0.034, 0.038, 0.046, 0.048, 0.036]) * k)
        sole = np.full_like(zs, floor_y)
        C = pa[None] + zs[:, None] * fwd[None]
        C[:, 1] = 0.5 * (top + sole)
        T = np.tile(fwd, (len(zs), 1))
        N = np.tile([0.0, 1.0, 0.0], (len(zs), 1))  # theta = 0 on top of the foot
        v, f, uv, st, nd = _tube(C, T, N, 0.5 * (top - sole), half_w, (zs - zs[0]) / (zs[-1] - zs[0]), m=R(12),
                                 power=3.0, dome0=0.02 * k, dome1=0.025 * k, dome_rings=2)
        v[:, 1] = np.maximum(v[:, 1], floor_y)
        zz = (v - pa) @ fwd
        w = _chain_weights(zz, [-1.0, L_at], [jx[f"{side}_ankle"], jx[f"{side}_toe"]], [0.03 * k], J)
        parts.append(_Part(f"{side}_foot", v, f, uv, w))

    # ---- assemble
    colours = body_colours(seed)
    tex, cell_of = _atlas(colours, seed, texture_size, short_sleeves, distinct_sides, parts, P, jx, k)
    verts, faces, uvs, weights, part_id = [], [], [], [], []
    off = 0
    for p in parts:
        c0, r0, cw, ch = cell_of[p.name]
        verts.append(p.verts)
        faces.append(p.faces + off)
        puv = p.uv.copy()
        puv[..., 0] = c0 + puv[..., 0] * cw
        puv[..., 1] = r0 + puv[..., 1] * ch
        uvs.append(puv)
        wt = np.clip(p.weights, 0, None)
        weights.append(wt / wt.sum(axis=1, keepdims=True))
        part_id.append(np.full(len(p.verts), PART_NAMES.index(p.name), np.int16))
        off += len(p.verts)
    rest_T = global_transforms(sk, sk.rest_offsets_m[0], np.tile([0.0, 0.0, 0.0, 1.0], (J, 1)))
    return BodyModel(
        skeleton=sk,
        vertices_rest=np.concatenate(verts),
        faces=np.concatenate(faces),
        uv=np.concatenate(uvs),
        texture=tex,
        weights=np.concatenate(weights),
        T_world_joint_rest=rest_T,
        part=np.concatenate(part_id),
        colours=colours,
        seed=int(seed),
    )


def _station_s(v: np.ndarray, pts: np.ndarray, T: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Arc-length parameter of each vertex: of the nearest station plane, refined along its tangent."""
    d = np.linalg.norm(v[:, None, :] - pts[None], axis=2)
    i = np.argmin(d, axis=1)
    return s[i] + np.einsum("ij,ij->i", v - pts[i], T[i])


def _atlas(colours, seed, size, short_sleeves, distinct_sides, parts, P, jx, k):
    """The texture atlas and each part's cell (u0, v0, du, dv)."""
    gw, gh = _GRID
    W = int(size)
    Hh = int(round(W * gh / gw))
    cw, ch = W // gw, Hh // gh
    tex = np.zeros((ch * gh, cw * gw, 3), np.float32)
    rng = np.random.default_rng(int(seed) + 5)
    col = {g: np.asarray(c, np.float32) for g, c in colours.items()}
    uu = (np.arange(cw) + 0.5)[None, :] / cw  # around (0 = front for torso/legs/head; top for feet)
    vv = (np.arange(ch) + 0.5)[:, None] / ch  # along the part

    def noise(sig=1.0):
        n = cv2.GaussianBlur(rng.standard_normal((ch, cw)).astype(np.float32), (0, 0), sig)
        return n / (n.std() + 1e-9)

    def tint(c, side):
        if not distinct_sides:
            return c
        return np.clip(c * (np.array([0.85, 0.95, 1.15], np.float32) if side == "l" else np.array([1.15, 1.0, 0.85], np.float32)), 0, 1)

    cells = {}
    by_name = {p.name: p for p in parts}
    for name, (cx, cy) in _CELLS.items():
        img = np.empty((ch, cw, 3), np.float32)
        fabric = 1.0 + 0.05 * noise(1.0) + 0.03 * noise(6.0)
        if name == "torso":
            # v along the torso from the crotch (0) to the neck (1); trousers below the waist
            p = by_name["torso"]
            y_lo, y_hi = p.verts[:, 1].min(), p.verts[:, 1].max()
            y = y_lo + vv * (y_hi - y_lo)
            waist = P[jx["pelvis"], 1] + 0.035 * k
            img[:] = col["shirt"]
            img[np.broadcast_to(y < waist, (ch, cw))] = col["trousers"]
            belt = np.broadcast_to((y >= waist - 0.02 * k) & (y < waist + 0.005 * k), (ch, cw))
            img[belt] = col["trousers"] * 0.45
            # a placket / button line down the front and a collar shadow
            front = np.broadcast_to((np.abs(uu - 0.0) < 0.012) | (np.abs(uu - 1.0) < 0.012), (ch, cw)) & np.broadcast_to(y > waist, (ch, cw))
            img[front] *= 0.8
            collar = np.broadcast_to(y > P[jx["neck"], 1] - 0.03 * k, (ch, cw))
            img[collar] *= 0.85
        elif name in ("neck", "head"):
            img[:] = col["skin"]
            if name == "head":
                # v from chin (0) to crown (1); u around from the front (0) via the left (0.25)
                lat = (vv - 0.5) * np.pi
                ang = uu * 2 * np.pi
                front = np.cos(ang)
                hair = (lat > 0.25 + 0.35 * np.clip(front, 0, 1)) | ((front < -0.2) & (lat > -0.35))
                img[np.broadcast_to(hair, (ch, cw))] = col["hair"]
                for sx in (1, -1):  # eyes (u = +-0.06 around the front), 0.23 of the way up
                    e = ((np.minimum(np.abs(uu - sx * 0.055), np.abs(uu - 1 - sx * 0.055)) / 0.018) ** 2 + ((vv - 0.6) / 0.025) ** 2) < 1
                    img[e] = (0.15, 0.12, 0.1)
                mouth = ((np.minimum(uu, 1 - uu) / 0.05) ** 2 + ((vv - 0.33) / 0.012) ** 2) < 1
                img[mouth] = col["skin"] * np.array([0.6, 0.55, 0.95], np.float32)
                ear = (np.minimum(np.abs(uu - 0.25), np.abs(uu - 0.75)) < 0.03) & (np.abs(vv - 0.52) < 0.08)
                img[ear] = col["skin"] * 0.8
        elif name.endswith("_arm"):
            side = name[0]
            p = by_name[name]
            img[:] = tint(col["shirt"], side)
            # the arm's v runs shoulder (0) -> hand tip (1); knots of the polyline
            ps, pe, pw = P[jx[f"{side}_shoulder"]], P[jx[f"{side}_elbow"]], P[jx[f"{side}_wrist"]]
            L = 0.03 * k + np.linalg.norm(pe - ps) + np.linalg.norm(pw - pe) + 0.17 * k
            v_elbow = (0.03 * k + np.linalg.norm(pe - ps)) / L
            v_wrist = v_elbow + np.linalg.norm(pw - pe) / L
            cuff = v_elbow * 0.55 if short_sleeves else v_wrist - 0.012
            skin = np.broadcast_to(vv > cuff, (ch, cw))
            img[skin] = col["skin"]
            band = np.broadcast_to((vv > cuff - 0.02) & (vv <= cuff), (ch, cw))
            img[band] *= 0.8
        elif name.endswith("_leg"):
            side = name[0]
            img[:] = tint(col["trousers"], side)
            seam = np.broadcast_to((np.abs(uu - 0.25) < 0.01) | (np.abs(uu - 0.75) < 0.01), (ch, cw))
            img[seam] *= 0.8
            hem = np.broadcast_to(vv > 0.97, (ch, cw))
            img[hem] *= 0.75
        else:  # feet: u = 0 on top of the foot, 0.5 under it
            img[:] = col["shoes"]
            sole = np.broadcast_to(np.abs(uu - 0.5) < 0.18, (ch, cw))
            img[sole] = col["shoes"] * 0.5 + 0.25
            lace = np.broadcast_to((np.minimum(uu, 1 - uu) < 0.04) & (vv > 0.3) & (vv < 0.6), (ch, cw))
            img[lace] = 0.85
        img *= fabric[..., None]
        tex[cy * ch:(cy + 1) * ch, cx * cw:(cx + 1) * cw] = np.clip(img, 0, 1)
        # keep uv half a texel inside the cell so bilinear filtering does not bleed from neighbours
        H_, W_ = tex.shape[:2]
        cells[name] = ((cx * cw + 1.0) / W_, (cy * ch + 1.0) / H_, (cw - 2.0) / W_, (ch - 2.0) / H_)
    return tex, cells


def posed_body_mesh(body: BodyModel, T_world_joint, *, name: str = "body", head: bool = True) -> Mesh:
    """The body posed by linear blend skinning.

    Parameters
    ----------
    body : BodyModel
    T_world_joint : (J, 4, 4) float64
        Joint-to-world transforms of one frame (e.g. a frame of
        :func:`tracking.body.kinematics.motion_global_transforms`).
    name : str
    head : bool
        False leaves out the head ellipsoid (to put a Candide head there, see :func:`posed_body_meshes`).

    Returns
    -------
    Mesh
        World-frame vertices (metres), sharing the body's faces, uv and texture.
    """
    T = np.asarray(T_world_joint, dtype=np.float64)
    if T.shape != (body.skeleton.n_joints, 4, 4):
        raise ShapeError(f"posed_body_mesh: T_world_joint must be ({body.skeleton.n_joints}, 4, 4), got {T.shape}")
    v = linear_blend_skinning(body.vertices_rest, body.weights, body.T_world_joint_rest, T)
    if head:
        return Mesh(v, body.faces, body.uv, body.texture, name)
    keep = ~np.all(body.part[body.faces] == PART_NAMES.index("head"), axis=1)
    return Mesh(v, body.faces[keep], body.uv[keep], body.texture, name)


def _head_candide_offset(body: BodyModel) -> np.ndarray:
    """Position of the Candide model origin in the head joint's frame (metres): about 1.5 cm above
    the skull-base joint and 9.5 cm in front of it at 1.75 m (between the eyes, on the eye surface)."""
    P = body.skeleton.rest_positions_m()
    sk = body.skeleton
    k = (P[sk.index("head"), 1] - P[sk.index("l_ankle"), 1]) / 1.54
    return np.array([0.0, 0.015, 0.095]) * k


def face_pose_on_body(body: BodyModel, T_world_joint) -> tuple[np.ndarray, np.ndarray]:
    """Pose of the Candide model frame carried by the body's head joint.

    Parameters
    ----------
    body : BodyModel
    T_world_joint : (..., J, 4, 4) float64

    Returns
    -------
    R : (..., 3, 3) float64
        Candide model frame -> world (the head joint's rotation: the rest head faces +Z like Candide).
    t : (..., 3) float64, metres
        World position of the Candide model origin.
    """
    T = np.asarray(T_world_joint, dtype=np.float64)
    Th = T[..., body.skeleton.index("head"), :, :]
    R = Th[..., :3, :3]
    t = Th[..., :3, 3] + np.einsum("...ij,j->...i", R, _head_candide_offset(body))
    return R, t


def posed_body_meshes(body: BodyModel, T_world_joint, *, face=None, au=None) -> list[Mesh]:
    """The posed body, optionally with the textured Candide head of :mod:`markerless.synthetic.face`.

    Parameters
    ----------
    body : BodyModel
    T_world_joint : (J, 4, 4) float64
    face : int or markerless.synthetic.face.FaceIdentity, optional
        If given, the body's head ellipsoid is replaced by this Candide head (face, head shell and
        mouth, no separate neck) posed by :func:`face_pose_on_body`.
    au : dict or (A,) array, optional
        Animation-unit weights of the face.

    Returns
    -------
    list of Mesh
        ``[body]`` or ``[body, face, head, mouth]``.
    """
    if face is None:
        return [posed_body_mesh(body, T_world_joint)]
    from markerless.synthetic.face import face_mesh

    R, t = face_pose_on_body(body, T_world_joint)
    return [posed_body_mesh(body, T_world_joint, head=False)] + face_mesh(face, None, au, R, t, neck=False)


def face_track_on_body(body: BodyModel, T_world_joint, face, au, au_names, fps: float):
    """Ground truth ``face.json`` track of a Candide head carried by the body (the "full" scene).

    Parameters
    ----------
    body : BodyModel
    T_world_joint : (F, J, 4, 4) float64
        Per-frame joint transforms (:func:`tracking.body.kinematics.motion_global_transforms`).
    face : int or markerless.synthetic.face.FaceIdentity
    au : (F, A) float64
        Animation-unit weights per frame (e.g. from :func:`markerless.synthetic.face.au_curves`).
    au_names : sequence of A str
    fps : float

    Returns
    -------
    tracking.face.candide.FaceTrack
        Over :data:`tracking.face.candide.TRACKED_AUS` (units not in ``au_names`` are 0).
    """
    from markerless.synthetic.face import face_identity
    from tracking.body.quaternion import matrix_to_quat
    from tracking.face.candide import TRACKED_AUS, FaceTrack

    ident = face if not isinstance(face, (int, np.integer)) else face_identity(int(face))
    R, t = face_pose_on_body(body, T_world_joint)
    au = np.asarray(au, dtype=np.float64)
    names = list(au_names)
    cols = np.stack([au[:, names.index(n)] if n in names else np.zeros(len(au)) for n in TRACKED_AUS], axis=1)
    return FaceTrack(float(fps), ident.shape_dict, matrix_to_quat(R), t, cols, TRACKED_AUS, np.ones(len(au)),
                     ident.eye_corner_distance_m, {"identity_seed": ident.seed, "scale_m_per_unit": ident.scale()})
