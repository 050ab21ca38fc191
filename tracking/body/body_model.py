"""The body model the silhouette tracker fits: pose parameters and capsules on the default skeleton.

Pose
----
A pose is one vector ``theta`` (:data:`N_POSE` float values). The root (pelvis) has a world
translation (metres) and a rotation vector; the spine, chest and neck have 3-DOF rotation
vectors; every limb joint (clavicles, shoulders, elbows, wrists, hips, knees, ankles) and the
head has a 2-DOF *swing*: a rotation vector perpendicular to the rest direction of the bone it
carries, so the bone turns without twisting about itself. Twist about a limb's axis does not move
a silhouette (a capsule is round) and is not observable; the swing of the next joint down the
chain carries the bend plane instead (shoulder swing + elbow swing = 4 DOF, as shoulder 3 + elbow
hinge 1). The toes do not move (identity). Right-side swing axes are the mirror images of the left
ones, so one parameter value gives mirror-image poses and one table of joint limits serves both.

Joint limits are linear inequalities ``a . theta_joint <= b`` per joint (soft: the tracker
penalises the excess), wide enough for sport and dance, e.g. knees bend backwards only, within a
cone of +-27 degrees about the sagittal plane.

Shape
-----
Bone lengths are the default skeleton's (Winter's proportions, :func:`default_skeleton`) times an
overall scale and one factor per symmetric bone group (:data:`LENGTH_GROUPS`); girths are
anthropometric radii times one factor per girth group (:data:`GIRTH_GROUPS`). The shape vector
``phi`` holds their logarithms: ``phi[0]`` = log(height / 1.75 m), then one per length group, then
one per girth group (:data:`N_SHAPE` in all); zero is a 1.75 m person of average build.

Capsules
--------
The surface is :data:`N_CAPSULES` capsules (a segment with a radius at each end, linearly
interpolated): two side by side per torso segment (a stadium cross-section, wider than deep),
neck, head, upper arms, forearms, hands, thighs, shanks and feet. Each end is a point fixed in a
joint's frame: ``p_w[j] + R_w[j] @ (frac * offset[child] + e * girth)``, so the capsules follow the
fitted bone lengths.

Forward kinematics here run level by level over the tree (7 levels instead of 21 joints in turn),
which keeps the torch graph short: the tracker evaluates it hundreds of times a second.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from capture.errors import InputError
from tracking.body.quaternion import quat_from_axis_angle, quat_normalize
from tracking.body.skeleton import DEFAULT_JOINTS, Skeleton, default_skeleton

__all__ = [
    "BodyLayout",
    "LAYOUT",
    "N_POSE",
    "N_SHAPE",
    "N_CAPSULES",
    "LENGTH_GROUPS",
    "GIRTH_GROUPS",
    "shape_skeleton",
    "pose_to_local_rotations",
    "pose_from_motion_frame",
    "pose_from_joints",
]

REFERENCE_HEIGHT_M = 1.75

#: Bone-length groups (both sides share one factor): joint -> group.
LENGTH_GROUPS: tuple[str, ...] = (
    "hip_width", "lower_spine", "upper_spine", "neck", "head", "clavicle", "shoulder", "upper_arm", "forearm",
    "thigh", "shank", "foot",
)  # fmt: skip
_JOINT_LENGTH_GROUP = {
    "spine": "lower_spine", "chest": "upper_spine", "neck": "neck", "head": "head",
    "l_clavicle": "clavicle", "r_clavicle": "clavicle", "l_shoulder": "shoulder", "r_shoulder": "shoulder",
    "l_elbow": "upper_arm", "r_elbow": "upper_arm", "l_wrist": "forearm", "r_wrist": "forearm",
    "l_hip": "hip_width", "r_hip": "hip_width", "l_knee": "thigh", "r_knee": "thigh",
    "l_ankle": "shank", "r_ankle": "shank", "l_toe": "foot", "r_toe": "foot",
}  # fmt: skip

#: Girth groups: one radius factor each.
GIRTH_GROUPS: tuple[str, ...] = ("torso_width", "torso_depth", "arm", "leg", "head")

N_SHAPE = 1 + len(LENGTH_GROUPS) + len(GIRTH_GROUPS)

_J = {n: i for i, n in enumerate(DEFAULT_JOINTS)}


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def _mirror_axial(a: np.ndarray) -> np.ndarray:
    """The axial vector of a rotation mirrored through the x = 0 plane (left <-> right)."""
    return np.array([a[0], -a[1], -a[2]])


# Left-side (and central) swing axes in the joint's own (parent-relative) frame, at rest: two unit
# vectors perpendicular to the bone the joint carries.
_ANKLE_DIR = _unit([0.0, -0.05, 0.14])
_SWING_AXES_LEFT = {
    "head": ((1, 0, 0), (0, 0, 1)),
    "clavicle": ((0, 1, 0), (0, 0, 1)),
    "shoulder": ((0, 1, 0), (0, 0, 1)),
    "elbow": ((0, 1, 0), (0, 0, 1)),
    "wrist": ((0, 1, 0), (0, 0, 1)),
    "hip": ((1, 0, 0), (0, 0, 1)),
    "knee": ((1, 0, 0), (0, 0, 1)),
    "ankle": ((1, 0, 0), tuple(np.cross(_ANKLE_DIR, [1.0, 0.0, 0.0]))),
}

# Joint limits per joint kind (left side; the right side mirrors through the axes): rows of
# (coefficients over the joint's parameters, bound), meaning coeffs . theta <= bound (radians).
def _box(*ranges):
    rows = []
    n = len(ranges)
    for i, (lo, hi) in enumerate(ranges):
        e = [0.0] * n
        e[i] = 1.0
        rows.append((tuple(e), hi))
        rows.append((tuple(-x for x in e), -lo))
    return tuple(rows)


_LIMITS = {
    # spine: x bends forward (+) / back, y twists, z bends sideways
    "spine": _box((-0.45, 0.8), (-0.6, 0.6), (-0.5, 0.5)),
    "chest": _box((-0.45, 0.8), (-0.6, 0.6), (-0.5, 0.5)),
    "neck": _box((-0.7, 0.9), (-1.2, 1.2), (-0.7, 0.7)),
    "head": _box((-0.6, 0.6), (-0.5, 0.5)),
    "clavicle": _box((-0.4, 0.4), (-0.3, 0.5)),
    # left shoulder: about y (arm forward is negative), about z (arm up is positive)
    "shoulder": _box((-2.2, 1.2), (-1.9, 1.9)),
    "elbow": _box((-2.7, 2.7), (-2.7, 2.7)),
    "wrist": _box((-1.3, 1.3), (-0.9, 0.9)),
    # left hip: about x (thigh forward is negative), about z (abduction is positive)
    "hip": _box((-2.3, 0.7), (-0.6, 1.3)),
    # knee: flexion about x (shank backwards) in [-0.05, 2.6], the bend plane within +-27 degrees of
    # the sagittal plane: z - 0.5 x <= 0.08 and -z - 0.5 x <= 0.08
    "knee": (((-0.5, 1.0), 0.08), ((-0.5, -1.0), 0.08), ((1.0, 0.0), 2.6), ((-1.0, 0.0), 0.05)),
    "ankle": _box((-0.9, 0.7), (-0.7, 0.7)),
}

_KIND = {
    "pelvis": "root", "spine": "ball", "chest": "ball", "neck": "ball", "head": "swing",
    "l_clavicle": "swing", "l_shoulder": "swing", "l_elbow": "swing", "l_wrist": "swing",
    "r_clavicle": "swing", "r_shoulder": "swing", "r_elbow": "swing", "r_wrist": "swing",
    "l_hip": "swing", "l_knee": "swing", "l_ankle": "swing", "l_toe": "fixed",
    "r_hip": "swing", "r_knee": "swing", "r_ankle": "swing", "r_toe": "fixed",
}  # fmt: skip


def _base(name: str) -> str:
    return name[2:] if name[:2] in ("l_", "r_") else name


@dataclass(frozen=True)
class BodyLayout:
    """Where each joint's parameters sit in the pose vector, and what they mean.

    Attributes
    ----------
    slices : dict[str, slice]
        Joint name -> its slice of ``theta`` (the root's is 6 long: translation then rotation).
    axes : (N_POSE, 3) float64
        For every rotation parameter, its rotation axis in the joint's parent-relative frame
        (zero rows for the root translation).
    joint_of : (N_POSE,) int
        The joint each parameter belongs to.
    limit_rows : (L, N_POSE) float64, limit_bounds : (L,) float64
        Joint limits ``limit_rows @ theta <= limit_bounds`` (radians).
    """

    slices: dict
    axes: np.ndarray
    joint_of: np.ndarray
    limit_rows: np.ndarray
    limit_bounds: np.ndarray

    @property
    def n(self) -> int:
        return int(self.axes.shape[0])

    def mirror_permutation(self) -> tuple[np.ndarray, np.ndarray]:
        """Parameter index permutation and signs that mirror a pose left <-> right (x -> -x).

        Returns
        -------
        perm : (N_POSE,) int, sign : (N_POSE,) float64
            ``mirrored = sign * theta[perm]``.
        """
        perm = np.arange(self.n)
        sign = np.ones(self.n)
        for name, sl in self.slices.items():
            other = "r_" + name[2:] if name.startswith("l_") else "l_" + name[2:] if name.startswith("r_") else name
            osl = self.slices[other]
            perm[sl] = np.arange(osl.start, osl.stop)
            if name == "pelvis":
                sign[sl] = [-1, 1, 1, 1, -1, -1]  # translation x flips; rotation vector mirrors as an axial vector
            elif _KIND[name] == "ball":
                sign[sl] = [1, -1, -1]
            # swing joints: the right side's axes are already mirrored, so values carry over (sides
            # swap); the head's axes (x, z) mirror to (x, -z)
            elif name == "head":
                sign[sl] = [1, -1]
        return perm, sign


_MAX_PARAMS = 64


def _build_layout() -> BodyLayout:
    slices, axes, joint_of, rows, bounds = {}, [], [], [], []
    k = 0
    for j, name in enumerate(DEFAULT_JOINTS):
        kind = _KIND[name]
        if kind == "root":
            n = 6
            ax = [np.zeros(3)] * 3 + [np.eye(3)[i] for i in range(3)]
        elif kind == "ball":
            n = 3
            ax = [np.eye(3)[i] for i in range(3)]
        elif kind == "swing":
            n = 2
            ax = [np.asarray(a, dtype=np.float64) for a in _SWING_AXES_LEFT[_base(name)]]
            if name.startswith("r_"):
                ax = [_mirror_axial(a) for a in ax]
        else:
            n = 0
            ax = []
        slices[name] = slice(k, k + n)
        axes.extend(ax)
        joint_of.extend([j] * n)
        lim = _LIMITS.get(_base(name), ())
        for coeffs, b in lim:
            row = np.zeros(_MAX_PARAMS)
            row[k : k + n] = coeffs
            rows.append(row)
            bounds.append(b)
        k += n
    rows_arr = np.array([r[:k] for r in rows])
    return BodyLayout(slices, np.array(axes), np.array(joint_of, dtype=np.int64), rows_arr, np.array(bounds, dtype=np.float64))


LAYOUT = _build_layout()
N_POSE = LAYOUT.n


# ----------------------------------------------------------------------------------- shape

# default offsets at 1.75 m, with the length group of each joint (-1: none)
_BASE = default_skeleton(REFERENCE_HEIGHT_M)
_LENGTH_INDEX = np.array([LENGTH_GROUPS.index(_JOINT_LENGTH_GROUP[n]) if n in _JOINT_LENGTH_GROUP else -1
                          for n in DEFAULT_JOINTS])


def shape_offsets(phi) -> np.ndarray:
    """Rest offsets of the shape ``phi``.

    Parameters
    ----------
    phi : (N_SHAPE,) float64
        Log scale factors (see the module docstring).

    Returns
    -------
    (21, 3) float64, metres, parent frame (row 0: the pelvis's rest position)
    """
    phi = np.asarray(phi, dtype=np.float64)
    f = np.exp(phi[0]) * np.ones(len(DEFAULT_JOINTS))
    g = _LENGTH_INDEX >= 0
    f[g] *= np.exp(phi[1 + _LENGTH_INDEX[g]])
    return _BASE.rest_offsets_m * f[:, None]


def shape_skeleton(phi) -> Skeleton:
    """The default skeleton with the bone lengths of shape ``phi`` (see :func:`shape_offsets`)."""
    return _BASE.replace(rest_offsets_m=shape_offsets(phi))


def height_of(phi) -> float:
    """Nominal standing height of shape ``phi``, metres (the overall scale times 1.75 m)."""
    return float(REFERENCE_HEIGHT_M * np.exp(np.asarray(phi, dtype=np.float64)[0]))


# ----------------------------------------------------------------------------------- capsules

# Each capsule: (name, group, joint, end a, end b, radius a, radius b); an end is
# (frac, child joint or None, e (3,) metres at 1.75 m), meaning frac * offset[child] + e * girth.
# Left side and centre; right-side capsules mirror the left ones (x -> -x).
def _end(frac=0.0, child=None, e=(0.0, 0.0, 0.0)):
    return (float(frac), child, tuple(float(v) for v in e))


_CAPSULES_LEFT = (
    # torso: a stadium of two capsules per segment (half-width = lateral offset + radius)
    ("hips", "torso", "pelvis", _end(0, None, (0.07, -0.08, 0.008)), _end(0, None, (0.07, 0.06, 0.012)), 0.105, 0.100),
    ("waist", "torso", "spine", _end(0, None, (0.05, 0.0, 0.015)), _end(1, "chest", (0.06, 0.0, 0.025)), 0.100, 0.105),
    ("chest", "torso", "chest", _end(0, None, (0.065, 0.0, 0.025)), _end(0.5, "neck", (0.075, 0.0, 0.012)), 0.108, 0.100),
    ("neck", "neck", "neck", _end(0, None, (0.0, -0.02, 0.0)), _end(1, "head", (0.0, 0.0, 0.0)), 0.055, 0.05),
    ("head", "head", "head", _end(0, None, (0.0, 0.02, 0.015)), _end(0, None, (0.0, 0.045, 0.015)), 0.09, 0.09),
    ("upper_arm", "arm", "l_shoulder", _end(0, None), _end(1, "l_elbow"), 0.05, 0.04),
    ("forearm", "arm", "l_elbow", _end(0, None), _end(1, "l_wrist"), 0.04, 0.03),
    ("hand", "arm", "l_wrist", _end(0, None, (0.02, 0.0, 0.0)), _end(0, None, (0.09, 0.0, 0.0)), 0.03, 0.025),
    ("thigh", "leg", "l_hip", _end(0, None), _end(1, "l_knee"), 0.08, 0.055),
    ("shank", "leg", "l_knee", _end(0, None), _end(1, "l_ankle"), 0.055, 0.04),
    ("foot", "leg", "l_ankle", _end(0, None, (0.0, -0.02, -0.03)), _end(1, "l_toe", (0.0, 0.0, 0.04)), 0.04, 0.03),
)
_CENTRAL = {"neck", "head"}


def _mirror_name(n):
    if n is None:
        return None
    return "r_" + n[2:] if n.startswith("l_") else n


def _capsule_table():
    caps = []
    for name, group, joint, a, b, ra, rb in _CAPSULES_LEFT:
        if name in _CENTRAL:
            caps.append((name, group, joint, a, b, ra, rb))
            continue
        caps.append((f"l_{name}", group, joint, a, b, ra, rb))
        mj = _mirror_name(joint)
        ma = (a[0], _mirror_name(a[1]), (-a[2][0], a[2][1], a[2][2]))
        mb = (b[0], _mirror_name(b[1]), (-b[2][0], b[2][1], b[2][2]))
        caps.append((f"r_{name}", group, mj, ma, mb, ra, rb))
    return caps


_CAPS = _capsule_table()
N_CAPSULES = len(_CAPS)
CAPSULE_NAMES: tuple[str, ...] = tuple(c[0] for c in _CAPS)


def _girth_index(group: str, which: str) -> int:
    """Girth group of a capsule's radius (which='r') or end offsets (which='e')."""
    if group == "torso":
        return GIRTH_GROUPS.index("torso_width" if which == "e" else "torso_depth")
    if group in ("neck",):
        return GIRTH_GROUPS.index("torso_depth")
    return GIRTH_GROUPS.index(group)


@dataclass(frozen=True)
class CapsuleTable:
    """Index arrays describing every capsule end (2 per capsule: a then b, capsule-major).

    Attributes
    ----------
    joint : (2K,) int, the joint whose frame the end is fixed in
    child : (2K,) int, the joint whose rest offset scales ``frac`` (-1: none)
    frac : (2K,) float64
    e : (2K, 3) float64, metres at 1.75 m and average girth
    e_girth : (2K,) int, girth group scaling ``e``
    radius : (2K,) float64, metres at 1.75 m and average girth
    r_girth : (2K,) int, girth group scaling the radius
    side : (K,) int, -1 right, +1 left, 0 central
    limb : (K,) str, capsule names
    """

    joint: np.ndarray
    child: np.ndarray
    frac: np.ndarray
    e: np.ndarray
    e_girth: np.ndarray
    radius: np.ndarray
    r_girth: np.ndarray
    side: np.ndarray
    names: tuple


def _build_capsules() -> CapsuleTable:
    joint, child, frac, e, eg, rad, rg, side = [], [], [], [], [], [], [], []
    for name, group, jn, a, b, ra, rb in _CAPS:
        for (fr, ch, ev), r in ((a, ra), (b, rb)):
            joint.append(_J[jn])
            child.append(_J[ch] if ch is not None else -1)
            frac.append(fr)
            e.append(ev)
            eg.append(_girth_index(group, "e"))
            rad.append(r)
            rg.append(_girth_index(group, "r"))
        side.append(1 if name.startswith("l_") else -1 if name.startswith("r_") else 0)
    return CapsuleTable(np.array(joint), np.array(child), np.array(frac), np.array(e), np.array(eg), np.array(rad),
                        np.array(rg), np.array(side), CAPSULE_NAMES)


CAPSULES = _build_capsules()


# ----------------------------------------------------------------------------------- numpy side


def pose_to_local_rotations(theta) -> tuple[np.ndarray, np.ndarray]:
    """Root translation and per-joint local rotations of pose vectors.

    Parameters
    ----------
    theta : (..., N_POSE) float64

    Returns
    -------
    root_translation_m : (..., 3) float64, metres, world
    rotations_xyzw : (..., 21, 4) float64, unit quaternions, each joint relative to its parent
    """
    theta = np.asarray(theta, dtype=np.float64)
    if theta.shape[-1] != N_POSE:
        raise InputError(f"pose vector must have {N_POSE} values, got shape {theta.shape}")
    batch = theta.shape[:-1]
    rotvec = np.zeros(batch + (len(DEFAULT_JOINTS), 3))
    for j, name in enumerate(DEFAULT_JOINTS):
        sl = LAYOUT.slices[name]
        if sl.stop == sl.start:
            continue
        if name == "pelvis":
            rotvec[..., j, :] = theta[..., sl.start + 3 : sl.stop]
        else:
            rotvec[..., j, :] = theta[..., sl] @ LAYOUT.axes[sl]
    angle = np.linalg.norm(rotvec, axis=-1)
    axis = np.where(angle[..., None] > 1e-12, rotvec / np.maximum(angle, 1e-300)[..., None], np.array([1.0, 0.0, 0.0]))
    q = quat_normalize(quat_from_axis_angle(axis, angle))
    return theta[..., 0:3].copy(), q


def pose_from_motion_frame(root_translation_m, rotations_xyzw, *, iterations: int = 0) -> np.ndarray:
    """The pose vector closest to a frame of a Motion on the default skeleton.

    Each joint's rotation is converted to a rotation vector and projected on the joint's
    parameter axes (exact for the root and 3-DOF joints and for rotations that are pure swings;
    the twist of a limb joint, which the body model cannot express, is dropped).

    Parameters
    ----------
    root_translation_m : (3,) float64, metres
    rotations_xyzw : (21, 4) float64

    Returns
    -------
    (N_POSE,) float64
    """
    from tracking.body.quaternion import quat_to_axis_angle

    rot = np.asarray(rotations_xyzw, dtype=np.float64)
    axis, angle = quat_to_axis_angle(rot)
    rv = axis * angle[..., None]
    theta = np.zeros(N_POSE)
    for j, name in enumerate(DEFAULT_JOINTS):
        sl = LAYOUT.slices[name]
        if name == "pelvis":
            theta[0:3] = root_translation_m
            theta[3:6] = rv[j]
        elif sl.stop > sl.start:
            theta[sl] = LAYOUT.axes[sl] @ rv[j]
    return theta


def _unit_rows(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _frame(p: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Orthonormal frame (3, 3) with columns p, s orthogonalised to p, p x s."""
    e1 = _unit_rows(p)
    e2 = _unit_rows(s - np.dot(s, e1) * e1)
    return np.stack([e1, e2, np.cross(e1, e2)], axis=-1)


def _align(p_rest, s_rest, p_des, s_des) -> np.ndarray:
    """Rotation taking ``p_rest`` onto ``p_des`` and ``s_rest`` into the (p_des, s_des) half-plane."""
    return _frame(np.asarray(p_des, float), np.asarray(s_des, float)) @ _frame(np.asarray(p_rest, float), np.asarray(s_rest, float)).T


def _swing_rotvec(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation vector of the minimal rotation taking direction ``a`` onto ``b``."""
    a, b = _unit_rows(a), _unit_rows(b)
    v = np.cross(a, b)
    s, c = np.linalg.norm(v), float(np.dot(a, b))
    if s < 1e-12:
        if c > 0:
            return np.zeros(3)
        perp = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(perp) < 1e-6:
            perp = np.cross(a, [0.0, 1.0, 0.0])
        return _unit_rows(perp) * np.pi
    return v / s * np.arctan2(s, c)


def _matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    from tracking.body.quaternion import matrix_to_quat, quat_to_axis_angle

    axis, angle = quat_to_axis_angle(matrix_to_quat(R))
    return axis * angle


def pose_from_joints(joints_world, offsets=None) -> np.ndarray:
    """The pose vector whose joints point where ``joints_world`` are (inverse kinematics by bone direction).

    The pelvis is oriented by its hip line and spine; the spine, chest and neck by their bone and
    the shoulder line; every limb joint swings its bone onto the direction to its child. Bone
    lengths are not changed, so joints land exactly only when ``offsets`` has their lengths. The
    head and wrists (leaves) stay at rest.

    Parameters
    ----------
    joints_world : (21, 3) float64, metres, world, default joint order
    offsets : (21, 3) float64, metres, optional
        Rest offsets of the skeleton to pose (default: the 1.75 m default skeleton).

    Returns
    -------
    (N_POSE,) float64
    """
    P = np.asarray(joints_world, dtype=np.float64)
    off = _BASE.rest_offsets_m if offsets is None else np.asarray(offsets, dtype=np.float64)
    theta = np.zeros(N_POSE)
    theta[0:3] = P[_J["pelvis"]]
    parents = _BASE.parents
    Rw = [None] * len(DEFAULT_JOINTS)
    x = np.array([1.0, 0.0, 0.0])
    hips = P[_J["l_hip"]] - P[_J["r_hip"]]
    shoulders = P[_J["l_shoulder"]] - P[_J["r_shoulder"]]
    Rw[0] = _align(x, off[_J["spine"]], hips, P[_J["spine"]] - 0.5 * (P[_J["l_hip"]] + P[_J["r_hip"]]))
    theta[3:6] = _matrix_to_rotvec(Rw[0])
    lateral = {"spine": hips + shoulders, "chest": shoulders, "neck": shoulders}
    child_of = {"spine": "chest", "chest": "neck", "neck": "head"}
    for j, name in enumerate(DEFAULT_JOINTS):
        if j == 0:
            continue
        p = parents[j]
        kind = _KIND[name]
        sl = LAYOUT.slices[name]
        if kind == "ball":
            c = _J[child_of[name]]
            Rw[j] = _align(off[c], x, P[c] - P[j], lateral[name])
            theta[sl] = _matrix_to_rotvec(Rw[p].T @ Rw[j])
            continue
        kids = _BASE.children(j)
        if kind == "swing" and kids:
            c = kids[0]
            rv = _swing_rotvec(off[c], Rw[p].T @ (P[c] - P[j]))
            theta[sl] = LAYOUT.axes[sl] @ rv
        Rl = _rotvec_matrix(theta[sl] @ LAYOUT.axes[sl]) if sl.stop > sl.start else np.eye(3)
        Rw[j] = Rw[p] @ Rl
    return theta


def _rotvec_matrix(rv: np.ndarray) -> np.ndarray:
    from tracking.body.quaternion import quat_to_matrix

    angle = float(np.linalg.norm(rv))
    axis = rv / angle if angle > 1e-12 else np.array([1.0, 0.0, 0.0])
    return quat_to_matrix(quat_from_axis_angle(axis, angle))
