"""Motions for the default skeleton: a procedural walk, and any BVH mapped onto it.

:func:`procedural_walk` walks the 21-joint :func:`tracking.body.skeleton.default_skeleton` along a
circle or a "line" (a racetrack: two straights joined by tight turns), inside a volume of about
3 m diameter centred on the origin, on the floor y = 0. It is built foot-first, so feet do not
slide: each foot is planted at a point on the path (beside it by the hip half-width) for the
stance phase (60-65 % of the gait cycle), the heel rises about the ball of the foot in late
stance, and the foot swings to its next plant on a smooth (zero end-speed) path with a lift. The pelvis
follows the path with a vertical bob, a sideways sway towards the stance foot, pelvic rotation
and obliquity; its height is soft-limited so both legs reach their feet; the legs are solved by
analytic two-bone IK with the knees pointing along the feet; the arms counter-swing with the
elbows flexing more when forward; the chest counter-rotates; the head looks along the path.

:func:`bvh_to_default_skeleton` maps a BVH (CMU / Character Creator ``CC_Base_*`` / Mixamo /
plain CMU ``Hips, LeftUpLeg, ...`` names) onto the default skeleton by name heuristics. It
transfers *world-space bone directions* (not local rotations), so it works whatever the BVH's
rest pose and local axes are: each default bone is swung from its parent's frame to point the way
the corresponding BVH bone points; the pelvis and chest take full frames from the hip and
shoulder lines; the head takes its frame from the eyes when the BVH has them. A Z-up file is
turned Y-up, the clip is scaled by the ratio of leg lengths, put on the floor (its lowest sole
at y = 0) and optionally centred.

Sole heights (:func:`sole_heights`) are measured from the ankle and toe joints minus their rest
heights above the floor, the same convention the body mesh uses (its soles are at y = 0 in the
rest pose of :func:`default_skeleton`).
"""

from __future__ import annotations

import re
from collections.abc import Mapping

import numpy as np

from capture.errors import InputError, RetargetError
from tracking.body.kinematics import forward_kinematics, motion_forward_kinematics
from tracking.body.motion import Motion
from tracking.body.quaternion import matrix_to_quat
from tracking.body.skeleton import DEFAULT_JOINTS, Skeleton, default_skeleton

__all__ = [
    "procedural_walk",
    "bvh_to_default_skeleton",
    "map_joint_names",
    "sole_heights",
    "foot_rest_heights",
    "rotations_from_world",
    "PATHS",
]

#: Walk paths: "circle" (radius 1.0 m) and "line" (two 1.6 m straights joined by 0.4 m-radius turns).
PATHS = ("circle", "line")

# ----------------------------------------------------------------------------------------------
# small rotation helpers (vectorised, float64)


def _rx(a):
    a = np.asarray(a, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    R[..., 0, 0] = 1
    R[..., 1, 1], R[..., 1, 2], R[..., 2, 1], R[..., 2, 2] = c, -s, s, c
    return R


def _ry(a):
    a = np.asarray(a, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    R[..., 1, 1] = 1
    R[..., 0, 0], R[..., 0, 2], R[..., 2, 0], R[..., 2, 2] = c, s, -s, c
    return R


def _rz(a):
    a = np.asarray(a, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    R[..., 2, 2] = 1
    R[..., 0, 0], R[..., 0, 1], R[..., 1, 0], R[..., 1, 1] = c, -s, s, c
    return R


def _unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _frame(p, s):
    """Orthonormal frames (..., 3, 3) with columns (p, s orthogonalised, p x s)."""
    e1 = _unit(p)
    s = np.asarray(s, dtype=np.float64)
    e2 = _unit(s - np.sum(s * e1, axis=-1, keepdims=True) * e1)
    e3 = np.cross(e1, e2)
    return np.stack([e1, e2, e3], axis=-1)


def _align(p_rest, s_rest, p_des, s_des):
    """Rotation mapping ``p_rest`` exactly onto ``p_des`` and ``s_rest`` into the (p_des, s_des) half-plane."""
    return _frame(p_des, s_des) @ np.swapaxes(_frame(np.broadcast_to(p_rest, np.shape(p_des)), np.broadcast_to(s_rest, np.shape(s_des))), -1, -2)


def _swing(a, b):
    """Minimal rotations (..., 3, 3) taking unit vectors ``a`` onto ``b`` (180 deg: about a perpendicular)."""
    a, b = _unit(a), _unit(b)
    a, b = np.broadcast_arrays(a, b)
    v = np.cross(a, b)
    c = np.sum(a * b, axis=-1)
    K = np.zeros(v.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 0] = -v[..., 2], v[..., 1], v[..., 2]
    K[..., 1, 2], K[..., 2, 0], K[..., 2, 1] = -v[..., 0], -v[..., 1], v[..., 0]
    R = np.eye(3) + K + K @ K / np.maximum(1.0 + c, 1e-9)[..., None, None]
    anti = c < -1.0 + 1e-9
    if np.any(anti):
        ax = np.cross(a[anti], [1.0, 0.0, 0.0])
        bad = np.linalg.norm(ax, axis=-1) < 1e-6
        ax[bad] = np.cross(a[anti][bad], [0.0, 1.0, 0.0])
        ax = _unit(ax)
        R[anti] = 2.0 * ax[..., :, None] * ax[..., None, :] - np.eye(3)
    return R


def rotations_from_world(skeleton: Skeleton, R_world: np.ndarray) -> np.ndarray:
    """Local joint quaternions from world rotations: ``R_l[j] = R_w[p]^T R_w[j]``.

    Parameters
    ----------
    skeleton : Skeleton
    R_world : (F, J, 3, 3) float64

    Returns
    -------
    rotations_xyzw : (F, J, 4) float64
    """
    R_world = np.asarray(R_world, dtype=np.float64)
    local = np.empty_like(R_world)
    for j, p in enumerate(skeleton.parents):
        local[:, j] = R_world[:, j] if p < 0 else np.swapaxes(R_world[:, p], -1, -2) @ R_world[:, j]
    return matrix_to_quat(local)


# ----------------------------------------------------------------------------------------------
# feet on the floor


def foot_rest_heights(skeleton: Skeleton) -> tuple[float, float]:
    """Rest heights of the ankle and toe (ball) joints above the sole, metres.

    The rest pose of :func:`default_skeleton` stands on y = 0, so these are the rest joint heights
    (0.07 m and 0.02 m at 1.75 m); for a skeleton whose rest ankle is not above the floor, 7 cm
    and 2 cm scaled by the leg length are assumed.
    """
    P = skeleton.rest_positions_m()
    ia, it = skeleton.index("l_ankle"), skeleton.index("l_toe")
    if P[ia, 1] > 0.02 and P[it, 1] >= 0.0:
        return float(P[ia, 1]), float(P[it, 1])
    leg = np.linalg.norm(P[skeleton.index("l_knee")] - P[skeleton.index("l_hip")]) + np.linalg.norm(P[ia] - P[skeleton.index("l_knee")])
    return 0.07 * leg / 0.83, 0.02 * leg / 0.83


def sole_heights(skeleton: Skeleton, positions_world: np.ndarray) -> np.ndarray:
    """Height of each foot's sole above y = 0 per frame.

    Parameters
    ----------
    skeleton : Skeleton with the default joint names
    positions_world : (F, J, 3) float64, metres (forward kinematics)

    Returns
    -------
    (F, 2) float64, metres
        Left and right: ``min(ankle_y - ankle_rest_height, toe_y - toe_rest_height)``.
    """
    ha, ht = foot_rest_heights(skeleton)
    p = np.asarray(positions_world, dtype=np.float64)
    out = []
    for s in ("l", "r"):
        a = p[:, skeleton.index(f"{s}_ankle"), 1] - ha
        t = p[:, skeleton.index(f"{s}_toe"), 1] - ht
        out.append(np.minimum(a, t))
    return np.stack(out, axis=1)


# ----------------------------------------------------------------------------------------------
# paths


def _path(kind: str, s: np.ndarray, *, radius: float, straight: float, turn: float, direction: float):
    """Points (N, 3) on the floor and unit tangents (N, 3) at arc lengths ``s``."""
    s = np.asarray(s, dtype=np.float64)
    if kind == "circle":
        a = direction * s / radius
        p = np.stack([radius * np.cos(a), np.zeros_like(a), radius * np.sin(a)], axis=-1)
        t = direction * np.stack([-np.sin(a), np.zeros_like(a), np.cos(a)], axis=-1)
        return p, t
    # racetrack: straight along +x at z = -turn, half turn, straight along -x at z = +turn, half turn
    per = 2 * straight + 2 * np.pi * turn
    u = np.mod(direction * s, per)
    p = np.zeros(s.shape + (3,))
    t = np.zeros(s.shape + (3,))
    h = straight / 2
    seg1 = u < straight
    p[seg1] = np.stack([-h + u[seg1], 0 * u[seg1], -turn + 0 * u[seg1]], axis=-1)
    t[seg1] = [1.0, 0.0, 0.0]
    seg2 = (u >= straight) & (u < straight + np.pi * turn)
    a = (u[seg2] - straight) / turn - np.pi / 2
    p[seg2] = np.stack([h + turn * np.cos(a), 0 * a, turn * np.sin(a)], axis=-1)
    t[seg2] = np.stack([-np.sin(a), 0 * a, np.cos(a)], axis=-1)
    seg3 = (u >= straight + np.pi * turn) & (u < 2 * straight + np.pi * turn)
    w = u[seg3] - straight - np.pi * turn
    p[seg3] = np.stack([h - w, 0 * w, turn + 0 * w], axis=-1)
    t[seg3] = [-1.0, 0.0, 0.0]
    seg4 = u >= 2 * straight + np.pi * turn
    a = (u[seg4] - 2 * straight - np.pi * turn) / turn + np.pi / 2
    p[seg4] = np.stack([-h + turn * np.cos(a), 0 * a, turn * np.sin(a)], axis=-1)
    t[seg4] = np.stack([-np.sin(a), 0 * a, np.cos(a)], axis=-1)
    return p, direction * t


def _yaw_of(t):
    """Heading angle about +y that turns +z onto the tangent ``t``."""
    return np.arctan2(t[..., 0], t[..., 2])


def _smoothstep(e0, e1, x):
    t = np.clip((np.asarray(x, dtype=np.float64) - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3 - 2 * t)


def _min_jerk(x):
    x = np.clip(x, 0.0, 1.0)
    return x**3 * (10 - 15 * x + 6 * x * x)


def _unwrap_to(a, ref):
    """Angle ``a`` shifted by multiples of 2 pi to be within pi of ``ref``."""
    return ref + np.mod(a - ref + np.pi, 2 * np.pi) - np.pi


def procedural_walk(
    skeleton: Skeleton | None = None,
    n_frames: int = 60,
    fps: float = 30.0,
    *,
    speed_m_s: float = 1.2,
    seed: int = 0,
    path: str = "circle",
    radius_m: float = 1.0,
) -> Motion:
    """A procedural walk of the default skeleton inside a ~3 m volume on the floor y = 0.

    Parameters
    ----------
    skeleton : Skeleton, optional
        With the 21 default joint names and a T-pose rest standing on y = 0 (any proportions);
        default ``default_skeleton()``.
    n_frames : int
    fps : float
    speed_m_s : float, metres per second (0.3 .. 2.0)
        Walking speed; the stride grows with the square root of the speed.
    seed : int
        Start point, direction (clockwise or not) and small style variations.
    path : {"circle", "line"}
        "circle": radius ``radius_m`` about the origin; "line": a racetrack of two 1.6 m straights
        joined by 0.4 m-radius half turns (extent 2.4 m x 0.8 m).
    radius_m : float, metres
        Circle radius (0.5 .. 1.3).

    Returns
    -------
    Motion
        ``root_translation_m`` is the pelvis position; ``rotations_xyzw`` local per joint.
    """
    sk = default_skeleton() if skeleton is None else skeleton
    missing = [n for n in DEFAULT_JOINTS if n not in sk.joint_names]
    if missing:
        raise InputError(f"procedural_walk: the skeleton lacks the default joints {missing}")
    if path not in PATHS:
        raise InputError(f"procedural_walk: path must be one of {PATHS}, got {path!r}")
    if not 0.3 <= speed_m_s <= 2.0:
        raise InputError(f"procedural_walk: speed_m_s must be within 0.3..2.0 m/s, got {speed_m_s}")
    if not 0.5 <= radius_m <= 1.3:
        raise InputError(f"procedural_walk: radius_m must be within 0.5..1.3 m, got {radius_m}")
    if n_frames < 1 or not fps > 0:
        raise InputError(f"procedural_walk: need n_frames >= 1 and fps > 0, got {n_frames}, {fps}")
    rng = np.random.default_rng(int(seed) + 8675309)
    J = sk.n_joints
    ix = {n: sk.index(n) for n in DEFAULT_JOINTS}
    P = sk.rest_positions_m()
    l1 = float(np.linalg.norm(P[ix["l_knee"]] - P[ix["l_hip"]]))
    l2 = float(np.linalg.norm(P[ix["l_ankle"]] - P[ix["l_knee"]]))
    L = l1 + l2
    kh = L / 0.83  # size factor
    h_ankle, h_toe = foot_rest_heights(sk)
    H0 = P[ix["pelvis"], 1] - (P[ix["l_ankle"], 1] - h_ankle)  # pelvis height above the floor at rest
    d_toe = {s: P[ix[f"{s}_toe"]] - P[ix[f"{s}_ankle"]] for s in "lr"}
    off_hip = {s: P[ix[f"{s}_hip"]] - P[ix["pelvis"]] for s in "lr"}

    v = float(speed_m_s)
    stride = 1.25 * kh * np.sqrt(v / 1.2) * rng.uniform(0.95, 1.05)
    duty = float(np.clip(0.62 - 0.05 * (v - 1.2), 0.57, 0.68))
    T_stride = stride / v
    direction = float(rng.choice([-1.0, 1.0]))
    kw = dict(radius=float(radius_m), straight=1.6, turn=0.4, direction=direction)
    per = 2 * np.pi * radius_m if path == "circle" else 2 * 1.6 + 2 * np.pi * 0.4
    s0 = rng.uniform(0, per)
    phi0 = rng.uniform(0, 1)
    t = np.arange(int(n_frames)) / float(fps)
    phi = phi0 + t / T_stride  # gait phase of the left foot (0 = left heel strike)

    def s_at(ph):  # body arc length at a gait phase
        return s0 + v * T_stride * (ph - phi0)

    # ---- body path, heading, pelvis orientation
    pb, tb = _path(path, s_at(phi), **kw)
    psi = np.unwrap(_yaw_of(tb))
    a_rot = np.radians(5.0) * np.sqrt(v / 1.2)
    rot = -a_rot * np.cos(2 * np.pi * phi)
    obl = np.radians(3.0) * np.sin(2 * np.pi * phi)
    lean = np.radians(3.0 + 2.0 * (v - 1.2))
    R_pel = _ry(psi + rot) @ _rx(np.full_like(psi, np.radians(3.0))) @ _rz(obl)
    left = np.stack([np.cos(psi), np.zeros_like(psi), -np.sin(psi)], axis=-1)  # character's +x in the world
    sway = 0.022 * kh * np.sin(2 * np.pi * phi)
    horiz = pb + sway[:, None] * left

    # ---- feet
    beta_max = np.radians(28.0)
    lift = 0.055 * kh
    w_foot = np.linalg.norm(off_hip["l"][[0, 2]]) * 1.0

    def plant(k, side):
        """Ankle position (F, 3) and heading of plant k of a foot (k may be fractional arrays)."""
        ph_mid = k + 0.4 * duty + (0.0 if side == "l" else 0.5)
        p, tg = _path(path, s_at(ph_mid), **kw)
        yaw = _yaw_of(tg)
        lat = np.stack([np.cos(yaw), np.zeros_like(yaw), -np.sin(yaw)], axis=-1)
        sign = 1.0 if side == "l" else -1.0
        ank = p + sign * w_foot * lat
        ank[..., 1] = h_ankle
        return ank, yaw

    feet = {}
    for side in "lr":
        ph = phi - (0.0 if side == "l" else 0.5)
        k = np.floor(ph)
        frac = ph - k
        A0, y0 = plant(k, side)
        A1, y1 = plant(k + 1, side)
        y1 = _unwrap_to(y1, y0)
        stance = frac < duty
        sig = np.clip(frac / duty, 0, 1)
        beta_st = beta_max * _smoothstep(0.55, 1.0, sig)
        sw = np.clip((frac - duty) / (1 - duty), 0, 1)
        beta_sw = beta_max * (1 - sw) ** 2 - np.radians(10.0) * np.sin(np.pi * sw) * sw
        beta = np.where(stance, beta_st, beta_sw)
        yaw = np.where(stance, y0, y0 + (y1 - y0) * _min_jerk(sw))
        Rf = _ry(yaw) @ _rx(beta)
        dt_world0 = np.einsum("fij,j->fi", _ry(y0), d_toe[side])
        toe0 = A0 + dt_world0  # planted ball of the foot
        # stance: toe fixed, ankle pivots about it; swing: from the toe-off ankle to the next plant
        ank_st = toe0 - np.einsum("fij,j->fi", Rf, d_toe[side])
        R_off = _ry(y0) @ _rx(np.full_like(y0, beta_max))
        ank_off = toe0 - np.einsum("fij,j->fi", R_off, d_toe[side])
        m = _smoothstep(0.0, 1.0, sw)[:, None]  # zero speed at lift-off and touch-down, peak 1.5 x mean
        ank_sw = ank_off + (A1 - ank_off) * m
        ank_sw[:, 1] += lift * np.sin(np.pi * sw) ** 1.2
        ank = np.where(stance[:, None], ank_st, ank_sw)
        # toe bend: flat on the floor while the heel rises, straightening early in the swing
        toe_bend = np.where(stance, beta_st, beta_sw * (1 - _smoothstep(0.0, 0.45, sw)))
        feet[side] = dict(ankle=ank, R_foot=Rf, R_toe=Rf @ _rx(-toe_bend), yaw=yaw)

    # ---- pelvis height: a bob, soft-limited so both legs reach their ankles
    bob = 0.012 * kh * np.cos(4 * np.pi * (phi - 0.4 * duty))
    H_nom = H0 - 0.012 * kh + bob
    limits = [H_nom]
    reach = 0.996 * L
    for side in "lr":
        o = np.einsum("fij,j->fi", R_pel, off_hip[side])
        dh = np.linalg.norm((horiz + o - feet[side]["ankle"])[:, [0, 2]], axis=1)
        limits.append(feet[side]["ankle"][:, 1] - o[:, 1] + np.sqrt(np.maximum(reach**2 - dh**2, 1e-6)))
    tau = 0.006 * kh
    lim = np.stack(limits)
    m0 = lim.min(axis=0)
    y_pel = m0 - tau * np.log(np.sum(np.exp(-(lim - m0) / tau), axis=0))
    pelvis = horiz.copy()
    pelvis[:, 1] = y_pel + (P[ix["l_ankle"], 1] - h_ankle)  # the skeleton's floor level

    # ---- world rotations of every joint
    Rw = np.zeros((len(t), J, 3, 3))
    Rw[:, ix["pelvis"]] = R_pel
    Rw[:, ix["spine"]] = _ry(psi + 0.1 * rot) @ _rx(np.full_like(psi, lean * 0.5))
    R_chest = _ry(psi - 0.8 * rot) @ _rx(np.full_like(psi, lean)) @ _rz(-0.6 * obl)
    Rw[:, ix["chest"]] = R_chest
    Rw[:, ix["neck"]] = _ry(psi - 0.3 * rot) @ _rx(np.full_like(psi, -0.5 * lean))
    Rw[:, ix["head"]] = _ry(psi) @ _rx(np.full_like(psi, np.radians(4.0)))
    a_arm = np.radians(18.0) * np.clip(v / 1.2, 0.4, 1.6) * rng.uniform(0.85, 1.15)
    abd = np.radians(8.0)
    for side, sgn in (("l", 1.0), ("r", -1.0)):
        Rw[:, ix[f"{side}_clavicle"]] = R_chest
        swing = -sgn * a_arm * np.cos(2 * np.pi * phi)  # left arm back at left heel strike
        down = _rz(np.full_like(psi, -sgn * np.pi / 2))  # T-pose arm -> hanging, palm medial
        R_up = R_chest @ _rx(-swing) @ _rz(np.full_like(psi, sgn * abd)) @ down
        Rw[:, ix[f"{side}_shoulder"]] = R_up
        flex = np.radians(12.0) + np.radians(20.0) * np.clip(swing / a_arm, 0, 1)
        R_el = R_up @ _ry(-sgn * flex)
        Rw[:, ix[f"{side}_elbow"]] = R_el
        Rw[:, ix[f"{side}_wrist"]] = R_el
    for side in "lr":
        H = pelvis + np.einsum("fij,j->fi", R_pel, off_hip[side])
        A = feet[side]["ankle"]
        fwd = np.stack([np.sin(feet[side]["yaw"]), np.zeros(len(t)), np.cos(feet[side]["yaw"])], axis=-1)
        d = np.linalg.norm(A - H, axis=1)
        d = np.clip(d, abs(l1 - l2) + 1e-6, L - 1e-6)
        u = _unit(A - H)
        vpole = _unit(fwd - np.sum(fwd * u, axis=1, keepdims=True) * u)
        cos_a = np.clip((l1**2 + d**2 - l2**2) / (2 * l1 * d), -1, 1)
        K = H + l1 * (cos_a[:, None] * u + np.sqrt(1 - cos_a**2)[:, None] * vpole)
        rest_thigh = _unit(P[ix[f"{side}_knee"]] - P[ix[f"{side}_hip"]])
        rest_shin = _unit(P[ix[f"{side}_ankle"]] - P[ix[f"{side}_knee"]])
        zf = np.array([0.0, 0.0, 1.0])
        Rw[:, ix[f"{side}_hip"]] = _align(rest_thigh, zf, _unit(K - H), fwd)
        Rw[:, ix[f"{side}_knee"]] = _align(rest_shin, zf, _unit(A - K), fwd)
        Rw[:, ix[f"{side}_ankle"]] = feet[side]["R_foot"]
        Rw[:, ix[f"{side}_toe"]] = feet[side]["R_toe"]
    # any extra joints of a custom skeleton keep their parent's orientation
    for j in range(J):
        if sk.joint_names[j] not in ix.keys() and j > 0:
            Rw[:, j] = Rw[:, sk.parents[j]]
    return Motion(sk, float(fps), pelvis, rotations_from_world(sk, Rw))


# ----------------------------------------------------------------------------------------------
# BVH onto the default skeleton

_GENERIC = {"cc", "base", "mixamorig", "bip", "bip01", "bip001", "def", "jnt", "joint", "bone", "rl", "b", "ctrl", "sk", "rig"}

# default joint -> side-less part keys, in priority order
_PARTS: dict[str, tuple[str, ...]] = {
    "pelvis": ("hips", "hip", "pelvis", "root"),
    "neck": ("neck", "neck1", "neck01", "neck0", "necktwist01", "necktwist1"),
    "head": ("head",),
    "shoulder": ("upperarm", "arm", "humerus", "shoulder"),
    "clavicle": ("clavicle", "collar", "collarbone", "shoulder"),
    "elbow": ("forearm", "lowerarm", "elbow", "radius"),
    "wrist": ("hand", "wrist"),
    "hip": ("thigh", "upleg", "upperleg", "femur", "hip"),
    "knee": ("calf", "leg", "lowerleg", "shin", "knee", "tibia"),
    "ankle": ("foot", "ankle"),
    "toe": ("toebase", "toe", "toes", "ball"),
    "finger": ("mid1", "middle1", "handmiddle1", "fingerbase", "index1", "handindex1"),
    "eye": ("eye",),
}


def _tokens(name: str) -> list[str]:
    parts = re.split(r"[^0-9A-Za-z]+", name)
    toks: list[str] = []
    for p in parts:
        toks += re.findall(r"[A-Z]+(?=[A-Z][a-z])|[A-Z]?[a-z]+|[A-Z]+|\d+", p)
    return [t.lower() for t in toks if t]


def _side_and_key(name: str) -> tuple[str | None, str]:
    toks = [t for t in _tokens(name) if t not in _GENERIC]
    side = None
    rest = []
    for t in toks:
        if t in ("l", "left") and side is None:
            side = "l"
        elif t in ("r", "right") and side is None:
            side = "r"
        else:
            rest.append(t)
    return side, "".join(rest)


def map_joint_names(skeleton: Skeleton) -> dict[str, str]:
    """Map default joint names (plus ``"l_finger"``, ``"l_eye"``, ... helpers) to a BVH skeleton's joints.

    Parameters
    ----------
    skeleton : Skeleton
        The BVH hierarchy (e.g. ``read_bvh(path).skeleton``).

    Returns
    -------
    dict
        ``{default name: bvh joint name}`` for every joint found; spine and chest are not mapped
        (they are placed along the BVH spine chain by :func:`bvh_to_default_skeleton`).
    """
    names = skeleton.joint_names
    depth = np.zeros(len(names), int)
    for j, p in enumerate(skeleton.parents):
        depth[j] = 0 if p < 0 else depth[p] + 1
    info = [_side_and_key(n) for n in names]
    ends = skeleton.end_sites
    used: set[int] = set()
    out: dict[str, str] = {}

    def find(side, keys, prefix_ok=False):
        for key in keys:
            cands = [j for j, (s, k) in enumerate(info) if s == side and k == key and j not in used and not ends[j]]
            if cands:
                return min(cands, key=lambda j: depth[j])
        if prefix_ok:
            for key in keys:
                cands = [j for j, (s, k) in enumerate(info) if s == side and k.startswith(key) and j not in used and not ends[j]]
                if cands:
                    return min(cands, key=lambda j: depth[j])
        return None

    j = find(None, _PARTS["pelvis"])
    if j is None:
        j = 0 if skeleton.children(0) else None
    if j is not None:
        out["pelvis"] = names[j]
        used.add(j)
    for dn, keys, pre in (("head", _PARTS["head"], True), ("neck", _PARTS["neck"], True)):
        j = find(None, keys, pre)
        if j is not None:
            out[dn] = names[j]
            used.add(j)
    for side in "lr":
        for part in ("shoulder", "elbow", "wrist", "hip", "knee", "ankle", "toe", "clavicle", "finger", "eye"):
            keys = _PARTS[part]
            if part == "shoulder":
                keys = keys[:-1]  # "shoulder" alone is a clavicle in CMU naming; tried below
            j = find(side, keys, prefix_ok=part in ("finger", "eye"))
            if j is None and part == "shoulder":
                j = find(side, ("shoulder",))
            if j is not None:
                out[f"{side}_{part}"] = names[j]
                used.add(j)
    return out


_REQUIRED = ("pelvis", "l_hip", "l_knee", "l_ankle", "r_hip", "r_knee", "r_ankle", "l_shoulder", "l_elbow", "l_wrist",
             "r_shoulder", "r_elbow", "r_wrist")


def _chain(skeleton: Skeleton, top: int, bottom: int) -> list[int]:
    """Joint indices from ``bottom`` up to ``top`` (inclusive), reversed to run bottom -> top; top
    must be a descendant of bottom, else just [bottom, top]."""
    path = [top]
    j = top
    while j != bottom and j >= 0:
        j = skeleton.parents[j]
        path.append(j)
    if j != bottom:
        return [bottom, top]
    return path[::-1]


def _along(points: np.ndarray, fracs) -> np.ndarray:
    """Points at arc-length fractions along per-frame polylines ``points (F, n, 3)``."""
    seg = np.linalg.norm(np.diff(points, axis=1), axis=-1)  # (F, n-1)
    cum = np.concatenate([np.zeros((points.shape[0], 1)), np.cumsum(seg, axis=1)], axis=1)
    total = np.maximum(cum[:, -1:], 1e-9)
    out = []
    for f in fracs:
        target = f * total[:, 0]
        k = np.clip(np.sum(cum[:, 1:] < target[:, None], axis=1), 0, points.shape[1] - 2)
        a = cum[np.arange(len(k)), k]
        b = cum[np.arange(len(k)), k + 1]
        lam = np.clip((target - a) / np.maximum(b - a, 1e-12), 0, 1)[:, None]
        out.append(points[np.arange(len(k)), k] * (1 - lam) + points[np.arange(len(k)), k + 1] * lam)
    return out


def _up_axis_rotation(up: np.ndarray) -> np.ndarray:
    """Rotation taking the signed world axis nearest to ``up`` onto +Y."""
    i = int(np.argmax(np.abs(up)))
    axis = np.zeros(3)
    axis[i] = np.sign(up[i])
    return _swing(axis, np.array([0.0, 1.0, 0.0]))


def bvh_to_default_skeleton(
    motion_bvh: Motion,
    skeleton: Skeleton | None = None,
    *,
    mapping: Mapping[str, str] | None = None,
    centre: bool = True,
    on_floor: bool = True,
) -> Motion:
    """Map a BVH motion onto the default skeleton by transferring world-space bone directions.

    Parameters
    ----------
    motion_bvh : Motion
        As read by :func:`retarget.bvh.read_bvh` (metres).
    skeleton : Skeleton, optional
        Target with the default joint names; default ``default_skeleton()``.
    mapping : dict, optional
        ``{default joint name: bvh joint name}`` overriding the name heuristics
        (:func:`map_joint_names`); keys may also be ``l_finger``/``l_eye`` etc.
    centre : bool
        Move the clip so the midpoint of the pelvis's horizontal range is at the origin.
    on_floor : bool
        Shift vertically so the lowest sole over the clip (its 1st percentile) is at y = 0.

    Returns
    -------
    Motion
        Same frames and fps, on the target skeleton.

    Raises
    ------
    RetargetError
        A required joint (pelvis, hips, knees, ankles, shoulders, elbows, wrists) is not found;
        the message lists what was found and suggests a mapping.
    """
    sk = default_skeleton() if skeleton is None else skeleton
    bsk = motion_bvh.skeleton
    names = dict(map_joint_names(bsk))
    if mapping:
        for k, v in mapping.items():
            if v not in bsk.joint_names:
                raise RetargetError(f"bvh_to_default_skeleton: mapping {k!r} -> {v!r}: no such BVH joint")
            names[k] = v
    missing = [n for n in _REQUIRED if n not in names]
    if missing:
        raise RetargetError(
            f"bvh_to_default_skeleton: could not find BVH joints for {missing} (found {names}); pass "
            "mapping={'l_hip': 'YourLeftThigh', ...}"
        )
    if "neck" not in names and "head" not in names:
        raise RetargetError("bvh_to_default_skeleton: found neither a neck nor a head joint; pass mapping={'neck': ...}")
    pos_b, _ = motion_forward_kinematics(motion_bvh)
    F = pos_b.shape[0]
    bi = {k: bsk.index(v) for k, v in names.items()}
    # Y-up
    feet_mid = 0.5 * (pos_b[:, bi["l_ankle"]] + pos_b[:, bi["r_ankle"]])
    top = pos_b[:, bi.get("head", bi.get("neck"))]
    A = _up_axis_rotation(np.nanmean(top - feet_mid, axis=0))
    pb = np.einsum("ij,fkj->fki", A, pos_b)

    def bp(name):
        return pb[:, bi[name]]

    neck_b = bp("neck") if "neck" in bi else bp("pelvis") + 0.83 * (bp("head") - bp("pelvis"))
    head_b = bp("head") if "head" in bi else neck_b + 0.2 * (neck_b - bp("pelvis"))
    # spine and chest points along the BVH chain pelvis -> neck at the default skeleton's fractions
    P = sk.rest_positions_m()
    ix = {n: sk.index(n) for n in DEFAULT_JOINTS}
    y_p, y_s, y_c, y_n = (P[ix[n], 1] for n in ("pelvis", "spine", "chest", "neck"))
    chain = _chain(bsk, bi["neck"], bi["pelvis"]) if "neck" in bi else [bi["pelvis"]]
    pts = np.concatenate([pb[:, chain], neck_b[:, None]], axis=1) if "neck" not in bi else pb[:, chain]
    if pts.shape[1] < 2:
        pts = np.stack([bp("pelvis"), neck_b], axis=1)
    spine_b, chest_b = _along(pts, [(y_s - y_p) / (y_n - y_p), (y_c - y_p) / (y_n - y_p)])
    tgt = {
        "pelvis": bp("pelvis"), "spine": spine_b, "chest": chest_b, "neck": neck_b, "head": head_b,
    }  # fmt: skip
    for s in "lr":
        for part in ("shoulder", "elbow", "wrist", "hip", "knee", "ankle"):
            tgt[f"{s}_{part}"] = bp(f"{s}_{part}")
        tgt[f"{s}_clavicle"] = bp(f"{s}_clavicle") if f"{s}_clavicle" in bi else None
        tgt[f"{s}_toe"] = bp(f"{s}_toe") if f"{s}_toe" in bi else None
        tgt[f"{s}_finger"] = bp(f"{s}_finger") if f"{s}_finger" in bi else None
        tgt[f"{s}_eye"] = bp(f"{s}_eye") if f"{s}_eye" in bi else None

    def rest_dir(a, b):
        return _unit(P[ix[b]] - P[ix[a]])

    J = sk.n_joints
    Rw = np.zeros((F, J, 3, 3))
    ex, ey = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    hips_left = _unit(tgt["l_hip"] - tgt["r_hip"])
    sh_left = _unit(tgt["l_shoulder"] - tgt["r_shoulder"])
    mid_hips = 0.5 * (tgt["l_hip"] + tgt["r_hip"])
    # pelvis: left from the hip line, up towards the spine point
    Rw[:, ix["pelvis"]] = _align(ex, ey, hips_left, spine_b - mid_hips)
    Rw[:, ix["spine"]] = _align(rest_dir("spine", "chest"), ex, chest_b - spine_b, hips_left + sh_left)
    Rw[:, ix["chest"]] = _align(rest_dir("chest", "neck"), ex, neck_b - chest_b, sh_left)
    Rw[:, ix["neck"]] = _align(rest_dir("neck", "head"), ex, head_b - neck_b, sh_left)
    if tgt["l_eye"] is not None and tgt["r_eye"] is not None:
        Rw[:, ix["head"]] = _align(ex, ey, tgt["l_eye"] - tgt["r_eye"], head_b - neck_b)
    else:
        Rw[:, ix["head"]] = Rw[:, ix["neck"]]

    def swing_from(parent, j, rest_primary, target_dir):
        base = Rw[:, ix[parent]]
        cur = np.einsum("fij,j->fi", base, rest_primary)
        Rw[:, ix[j]] = _swing(cur, target_dir) @ base

    for s in "lr":
        if tgt[f"{s}_clavicle"] is not None:
            swing_from("chest", f"{s}_clavicle", rest_dir(f"{s}_clavicle", f"{s}_shoulder"), tgt[f"{s}_shoulder"] - tgt[f"{s}_clavicle"])
        else:
            Rw[:, ix[f"{s}_clavicle"]] = Rw[:, ix["chest"]]
        swing_from(f"{s}_clavicle", f"{s}_shoulder", rest_dir(f"{s}_shoulder", f"{s}_elbow"), tgt[f"{s}_elbow"] - tgt[f"{s}_shoulder"])
        swing_from(f"{s}_shoulder", f"{s}_elbow", rest_dir(f"{s}_elbow", f"{s}_wrist"), tgt[f"{s}_wrist"] - tgt[f"{s}_elbow"])
        if tgt[f"{s}_finger"] is not None:
            swing_from(f"{s}_elbow", f"{s}_wrist", rest_dir(f"{s}_elbow", f"{s}_wrist"), tgt[f"{s}_finger"] - tgt[f"{s}_wrist"])
        else:
            Rw[:, ix[f"{s}_wrist"]] = Rw[:, ix[f"{s}_elbow"]]
        swing_from("pelvis", f"{s}_hip", rest_dir(f"{s}_hip", f"{s}_knee"), tgt[f"{s}_knee"] - tgt[f"{s}_hip"])
        swing_from(f"{s}_hip", f"{s}_knee", rest_dir(f"{s}_knee", f"{s}_ankle"), tgt[f"{s}_ankle"] - tgt[f"{s}_knee"])
        if tgt[f"{s}_toe"] is not None:
            # the foot: aim ankle -> ball, keeping the sole's roll from the world up
            d = tgt[f"{s}_toe"] - tgt[f"{s}_ankle"]
            rest_d = rest_dir(f"{s}_ankle", f"{s}_toe")
            Rw[:, ix[f"{s}_ankle"]] = _align(rest_d, ey, d, np.broadcast_to(ey, d.shape))
            toe_j = bsk.index(names[f"{s}_toe"])
            kids = [c for c in bsk.children(toe_j)]
            if kids:
                end = np.mean([pb[:, c] for c in kids], axis=0)
                dd = end - tgt[f"{s}_toe"]
                ok = np.linalg.norm(dd, axis=-1) > 1e-4
                base = Rw[:, ix[f"{s}_ankle"]]
                R_t = base.copy()
                cur = np.einsum("fij,j->fi", base, np.array([0.0, 0.0, 1.0]))
                R_t[ok] = _swing(cur[ok], dd[ok]) @ base[ok]
                Rw[:, ix[f"{s}_toe"]] = R_t
            else:
                Rw[:, ix[f"{s}_toe"]] = Rw[:, ix[f"{s}_ankle"]]
        else:
            Rw[:, ix[f"{s}_ankle"]] = Rw[:, ix[f"{s}_knee"]]
            Rw[:, ix[f"{s}_toe"]] = Rw[:, ix[f"{s}_ankle"]]
    for j in range(J):
        if sk.joint_names[j] not in ix and j > 0:
            Rw[:, j] = Rw[:, sk.parents[j]]
    rot = rotations_from_world(sk, Rw)
    # root: the BVH pelvis scaled by the ratio of leg lengths
    leg_b = np.nanmedian(
        np.linalg.norm(tgt["l_knee"] - tgt["l_hip"], axis=-1) + np.linalg.norm(tgt["l_ankle"] - tgt["l_knee"], axis=-1)
    )
    leg_d = np.linalg.norm(P[ix["l_knee"]] - P[ix["l_hip"]]) + np.linalg.norm(P[ix["l_ankle"]] - P[ix["l_knee"]])
    if not leg_b > 1e-6:
        raise RetargetError("bvh_to_default_skeleton: the BVH's legs have zero length; check the joint mapping")
    root = tgt["pelvis"] * (leg_d / leg_b)
    if centre:
        lo, hi = np.nanmin(root[:, [0, 2]], axis=0), np.nanmax(root[:, [0, 2]], axis=0)
        root[:, [0, 2]] -= 0.5 * (lo + hi)
    if on_floor:
        pos, _ = forward_kinematics(sk, root, rot)
        soles = sole_heights(sk, pos).min(axis=1)
        root[:, 1] -= np.nanpercentile(soles, 1.0)
    return Motion(sk, motion_bvh.fps, root, rot)
