"""Retarget a Motion onto a character: rest-pose alignment in world space, root motion scaled by
leg length, foot contacts found on the source and kept on the target by IK.

**Rest-pose alignment.** Source rests are often no pose at all (the Character Creator BVH files
have every bone along +Y at zero rotation) and targets come in T-, A- or other bind poses, so
both skeletons are first brought to one *canonical T-pose* (:func:`canonical_tpose`): starting at
the root, each role joint gets the smallest world rotation that points its bone the canonical way
(trunk and neck up +Y, left arm +X, right arm -X, legs down -Y, feet forward +Z and a little
down; pelvis and chest get a full frame from their hips/shoulders and their up bone), and the
joints below it follow. For a source whose rest pose fails the upright check, the reference is its
most upright frame instead of its rest. With ``S_T``, ``T_T`` the world rotations of a paired
joint in the two canonical poses, the per-joint rotation offset is ``K = S_T^-1 T_T`` and the
target joint's world rotation in frame ``f`` is ``R_t(f) = R_s(f) K``: each bone turns in the
world exactly as the source bone does relative to the common pose, whatever the two rest poses
were. Unpaired target joints keep their bind-pose rotation relative to their parent.

**Root.** ``k = L_target / L_source`` with ``L`` the leg length (hip-knee plus knee-ankle, both
sides averaged). The target's hip centre follows the source's scaled by ``k`` (horizontal and
vertical), shifted vertically so that an ankle in contact on the source sits at the target's bind
ankle height above its floor (the lowest vertex of its mesh).

**Foot contacts** (:func:`detect_contacts`): a source ankle or toe joint is in contact where it is
within ``height_frac * L_source`` of its lowest level (2nd percentile over the clip) and moves
slower than ``speed_frac * L_source`` per second; runs shorter than ``min_frames`` are dropped and
gaps up to ``fill_gap`` frames closed. On the target each run is locked at the mean position of
the retargeted joint over the run; the ankle target is the lock (ankle contact) or the position
that puts the toe on its lock with the foot's orientation kept (toe contact); the correction fades
to zero over ``blend_frames`` around each run (after Kovar et al. 2002). The pelvis is lowered
(smoothly) where a leg could not reach, then a two-bone IK (hip, knee; the knee turns about its
hinge, the hip swings) places the ankle, the foot keeps its world orientation, and with both ankle
and toe in contact the foot turns so the toe meets its lock too. ``ik_method="analytic"`` is a
vectorised two-bone solver (all frames at once); the names of :data:`retarget.ik.METHODS` run
:func:`retarget.ik.solve` frame by frame instead.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from capture.errors import InputError, RetargetError
from retarget import ik
from retarget.character import Character
from retarget.ik_clip import contact_runs
from retarget.mapping import JointMap, build_joint_map, find_roles
from tracking.body import quaternion as qn
from tracking.body.kinematics import global_transforms, motion_global_transforms
from tracking.body.motion import Motion
from tracking.body.skeleton import Skeleton

__all__ = [
    "ContactOptions",
    "RetargetResult",
    "canonical_tpose",
    "fill_untracked",
    "resample",
    "detect_contacts",
    "source_reference",
    "retarget",
    "foot_slide",
]

_X, _Y, _Z = np.eye(3)
_FOOT = np.array([0.0, -0.25, 1.0]) / np.linalg.norm([0.0, -0.25, 1.0])
# role -> (aim roles in order of preference, canonical world direction)
_AIM: dict[str, tuple[tuple[str, ...], np.ndarray]] = {
    "spine": (("chest", "neck", "head"), _Y),
    "neck": (("head",), _Y),
}
for _s, _sgn in (("l", 1.0), ("r", -1.0)):
    _AIM[f"{_s}_clavicle"] = ((f"{_s}_shoulder", f"{_s}_elbow"), _sgn * _X)
    _AIM[f"{_s}_shoulder"] = ((f"{_s}_elbow",), _sgn * _X)
    _AIM[f"{_s}_elbow"] = ((f"{_s}_wrist",), _sgn * _X)
    _AIM[f"{_s}_hip"] = ((f"{_s}_knee",), -_Y)
    _AIM[f"{_s}_knee"] = ((f"{_s}_ankle",), -_Y)
    _AIM[f"{_s}_ankle"] = ((f"{_s}_toe",), _FOOT)


@dataclass(frozen=True)
class ContactOptions:
    """Foot-contact detection and locking (see the module docstring)."""

    height_frac: float = 0.035
    speed_frac: float = 0.25
    min_frames: int = 3
    fill_gap: int = 2
    blend_frames: int = 5
    reach_margin: float = 0.999


@dataclass(frozen=True, eq=False)
class RetargetResult:
    """What :func:`retarget` made.

    Attributes
    ----------
    motion : Motion
        On ``character.skeleton``: rotations local (row 0 in the world), root translation in the
        world, ``joint_translations_m`` when the paired pelvis is not the skeleton's root.
    joint_map : JointMap
    scale : float
        Leg-length ratio ``k`` applied to the root motion.
    contacts : dict
        Target joint name -> tuple of (start, stop) frame runs where it is kept in place.
    reference_frame : int
        The source frame used as its reference pose (-1: its rest pose).
    ik : dict
        ``frames`` adjusted, ``unreachable`` frames left short of their target, ``max_root_drop_m``.
    warnings : tuple of str
    """

    motion: Motion
    joint_map: JointMap
    scale: float
    contacts: dict
    reference_frame: int
    ik: dict = field(default_factory=dict)
    warnings: tuple[str, ...] = ()


# -- small batched rotation helpers --------------------------------------------------------------


def _align(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest rotations turning directions a onto b, (..., 3) -> (..., 3, 3)."""
    a = a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), 1e-300)
    b = b / np.maximum(np.linalg.norm(b, axis=-1, keepdims=True), 1e-300)
    axis = np.cross(a, b)
    s = np.linalg.norm(axis, axis=-1)
    c = np.sum(a * b, axis=-1)
    ang = np.arctan2(s, c)
    # antiparallel: any axis perpendicular to a
    perp = np.cross(a, np.where(np.abs(a[..., :1]) < 0.9, _X, _Y))
    axis = np.where((s < 1e-12)[..., None], perp, axis)
    return qn.quat_to_matrix(qn.quat_from_axis_angle(axis, ang))


def _frame(left: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Columns (left, up, forward) of an orthonormal frame from a left and an up vector."""
    u = up / np.linalg.norm(up)
    l = left - (left @ u) * u
    l = l / np.linalg.norm(l)
    return np.stack([l, u, np.cross(l, u)], axis=1)


def canonical_tpose(skeleton: Skeleton, rotations_world, positions, roles: dict[str, int]) -> np.ndarray:
    """World rotations of a posed skeleton turned into the canonical T-pose.

    Parameters
    ----------
    skeleton : Skeleton
    rotations_world : (J, 3, 3) float64
        World rotations of the pose.
    positions : (J, 3) float64, metres, world
        Joint positions of the pose.
    roles : dict role -> joint index

    Returns
    -------
    (J, 3, 3) float64
        World rotations in the canonical T-pose (facing +Z, Y up, left +X).
    """
    R = np.asarray(rotations_world, dtype=np.float64)
    P = np.asarray(positions, dtype=np.float64)
    J = skeleton.n_joints
    role_of = {j: r for r, j in roles.items()}
    C = np.empty((J, 3, 3))

    def first(names):
        return next((roles[n] for n in names if n in roles), None)

    for j in range(J):
        p = skeleton.parents[j]
        Cp = C[p] if p >= 0 else np.eye(3)
        r = role_of.get(j)
        E = np.eye(3)
        if r in ("pelvis", "chest"):
            if r == "pelvis":
                lj, rj, uj = first(("l_hip",)), first(("r_hip",)), first(("spine", "chest", "neck", "head"))
            else:
                lj, rj, uj = first(("l_clavicle", "l_shoulder")), first(("r_clavicle", "r_shoulder")), first(("neck", "head"))
            up = Cp @ (P[uj] - P[j]) if uj is not None and np.linalg.norm(P[uj] - P[j]) > 1e-9 else None
            left = Cp @ (P[lj] - P[rj]) if lj is not None and rj is not None else None
            if up is not None and left is not None and np.linalg.norm(np.cross(left, up)) > 1e-9:
                E = _frame(left, up).T
            elif up is not None:
                E = _align(up, _Y)
            elif left is not None:
                lh = left - (left @ _Y) * _Y
                E = _align(lh, _X) if np.linalg.norm(lh) > 1e-9 else np.eye(3)
        elif r in _AIM:
            aims, canon = _AIM[r]
            c = first(aims)
            if c is not None and np.linalg.norm(P[c] - P[j]) > 1e-9:
                E = _align(Cp @ (P[c] - P[j]), canon)
        C[j] = E @ Cp
    return C @ R


# -- motion preparation --------------------------------------------------------------------------


def fill_untracked(motion: Motion) -> Motion:
    """Fill untracked (NaN) frames by interpolating between the nearest tracked ones.

    Rotations are slerped, translations interpolated linearly; frames before the first and after
    the last tracked frame hold those. Raises RetargetError when no frame is tracked.
    """
    ok = motion.tracked()
    if ok.all():
        return motion
    if not ok.any():
        raise RetargetError("the body motion has no tracked frame; nothing to retarget")
    F = motion.n_frames
    good = np.flatnonzero(ok)
    f = np.arange(F)
    i1 = np.clip(np.searchsorted(good, f), 0, len(good) - 1)
    i0 = np.clip(i1 - 1, 0, len(good) - 1)
    i0 = np.where(good[i1] == f, i1, i0)
    a, b = good[i0], good[i1]
    u = np.where(b > a, (f - a) / np.maximum(b - a, 1), 0.0)
    rot = qn.quat_slerp(motion.rotations_xyzw[a], motion.rotations_xyzw[b], u[:, None])
    root = motion.root_translation_m[a] + u[:, None] * (motion.root_translation_m[b] - motion.root_translation_m[a])
    jt = motion.joint_translations_m
    if jt is not None:
        jt = jt[a] + u[:, None, None] * (jt[b] - jt[a])
    return motion.replace(rotations_xyzw=rot, root_translation_m=root, joint_translations_m=jt)


def resample(motion: Motion, fps: float) -> Motion:
    """The motion sampled at another frame rate (slerp for rotations, linear for translations).

    Frames ``0 .. floor((F - 1) * fps / motion.fps)`` at ``fps``.
    """
    fps = float(fps)
    if not np.isfinite(fps) or fps <= 0:
        raise InputError(f"resample: fps must be positive, got {fps!r}")
    if fps == motion.fps:
        return motion
    F = motion.n_frames
    n = int(np.floor((F - 1) * fps / motion.fps + 1e-9)) + 1
    x = np.arange(n) * motion.fps / fps
    a = np.clip(np.floor(x).astype(int), 0, F - 1)
    b = np.clip(a + 1, 0, F - 1)
    u = x - a
    rot = qn.quat_slerp(motion.rotations_xyzw[a], motion.rotations_xyzw[b], u[:, None])
    root = motion.root_translation_m[a] + u[:, None] * (motion.root_translation_m[b] - motion.root_translation_m[a])
    jt = motion.joint_translations_m
    if jt is not None:
        jt = jt[a] + u[:, None, None] * (jt[b] - jt[a])
    return Motion(motion.skeleton, fps, root, rot, jt)


def _pose_score(P: np.ndarray, roles: dict[str, int]) -> np.ndarray:
    """Degrees away from upright (trunk) plus hanging legs, per frame (P: (F, J, 3))."""
    score = np.zeros(P.shape[0])
    top = next((roles[r] for r in ("neck", "head", "chest") if r in roles), None)
    if "pelvis" in roles and top is not None:
        v = P[:, top] - P[:, roles["pelvis"]]
        score += np.degrees(np.arccos(np.clip(v[:, 1] / (np.linalg.norm(v, axis=1) + 1e-12), -1, 1)))
    for s in "lr":
        if f"{s}_hip" in roles and f"{s}_ankle" in roles:
            v = P[:, roles[f"{s}_ankle"]] - P[:, roles[f"{s}_hip"]]
            score += np.degrees(np.arccos(np.clip(-v[:, 1] / (np.linalg.norm(v, axis=1) + 1e-12), -1, 1)))
    return score


def source_reference(motion: Motion, T_world_joint=None) -> tuple[int, np.ndarray, np.ndarray]:
    """The source's reference pose: its rest pose if upright, else its most upright frame.

    Returns
    -------
    frame : int
        -1 for the rest pose.
    rotations_world : (J, 3, 3) float64
    positions : (J, 3) float64, metres
    """
    sk = motion.skeleton
    rest_P = sk.rest_positions_m()
    roles = find_roles(sk, rest_P, check=False).joints
    if _pose_score(rest_P[None], roles)[0] < 30.0:
        return -1, np.broadcast_to(np.eye(3), (sk.n_joints, 3, 3)).copy(), rest_P
    T = motion_global_transforms(motion) if T_world_joint is None else T_world_joint
    f = int(np.argmin(_pose_score(T[:, :, :3, 3], roles)))
    return f, T[f, :, :3, :3].copy(), T[f, :, :3, 3].copy()


# -- contacts ------------------------------------------------------------------------------------


def _clean_mask(m: np.ndarray, min_frames: int, fill_gap: int) -> np.ndarray:
    m = m.copy()
    runs = contact_runs(m)
    for (a0, b0), (a1, _) in zip(runs[:-1], runs[1:]):
        if a1 - b0 <= fill_gap:
            m[b0:a1] = True
    for a, b in contact_runs(m):
        if b - a < min_frames:
            m[a:b] = False
    return m


def detect_contacts(positions, fps: float, leg_length_m: float, options: ContactOptions = ContactOptions()) -> np.ndarray:
    """Contact frames of joints from their world trajectories (height and speed).

    Parameters
    ----------
    positions : (F, N, 3) float64, metres, world (Y up)
        Trajectories of N foot joints.
    fps : float
    leg_length_m : float, metres
        Scales the thresholds.
    options : ContactOptions

    Returns
    -------
    (F, N) bool
    """
    P = np.asarray(positions, dtype=np.float64)
    F = P.shape[0]
    if F < 2:
        return np.zeros(P.shape[:2], dtype=bool)
    y = P[..., 1]
    base = np.percentile(y, 2, axis=0)
    speed = np.linalg.norm(np.gradient(P, axis=0), axis=-1) * fps
    m = ((y - base) < options.height_frac * leg_length_m) & (speed < options.speed_frac * leg_length_m)
    return np.stack([_clean_mask(m[:, n], options.min_frames, options.fill_gap) for n in range(P.shape[1])], axis=1)


def foot_slide(positions, mask) -> float:
    """Largest distance (metres) of a joint from where it stood at the start of each contact run.

    Parameters
    ----------
    positions : (F, 3) float64, metres
    mask : (F,) bool
    """
    P = np.asarray(positions, dtype=np.float64)
    worst = 0.0
    for a, b in contact_runs(mask):
        worst = max(worst, float(np.linalg.norm(P[a:b] - P[a], axis=1).max()))
    return worst


# -- IK ------------------------------------------------------------------------------------------


def _two_bone(H, K, A, T, hinge):
    """Batched analytic two-bone IK: world rotations to apply at the hip and at the knee.

    H, K, A, T, hinge : (F, 3). Returns (E_hip, R_knee, reached) with E_hip, R_knee (F, 3, 3):
    the knee turns by R_knee about the knee point (about the bend normal, a hinge), then the whole
    leg by E_hip about the hip.
    """
    u1, u2 = K - H, A - K
    l1 = np.linalg.norm(u1, axis=1)
    l2 = np.linalg.norm(u2, axis=1)
    d = np.linalg.norm(T - H, axis=1)
    dc = np.clip(d, np.abs(l1 - l2), l1 + l2)
    n = np.cross(u1, u2)
    nn = np.linalg.norm(n, axis=1)
    n = np.where((nn > 1e-6 * l1 * l2)[:, None], n, hinge)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    g0 = np.arctan2(np.sum(np.cross(u1, u2) * n, axis=1), np.sum(u1 * u2, axis=1))
    g1 = np.pi - np.arccos(np.clip((l1 * l1 + l2 * l2 - dc * dc) / (2 * l1 * l2), -1.0, 1.0))
    Rk = qn.quat_to_matrix(qn.quat_from_axis_angle(n, g1 - g0))
    A1 = K + np.einsum("fij,fj->fi", Rk, u2)
    E = _align(A1 - H, T - H)
    E = np.where((d > 1e-12)[:, None, None], E, np.eye(3))
    reached = d <= l1 + l2 + 1e-9
    return E, Rk, reached


def _ik_per_frame(method, H, K, A, T, Rp, Rh, Rk_w, hinge):
    """The same with retarget.ik.solve on each frame (for comparison and other methods)."""
    F = len(H)
    E = np.empty((F, 3, 3))
    Rk = np.empty((F, 3, 3))
    reached = np.empty(F, dtype=bool)
    for f in range(F):
        Tb = np.eye(4)
        Tb[:3, :3] = Rp[f]
        Tb[:3, 3] = H[f]
        chain = ik.Chain(np.stack([Rh[f].T @ (K[f] - H[f]), Rk_w[f].T @ (A[f] - K[f])]), Tb)
        q = qn.matrix_to_quat(np.stack([Rp[f].T @ Rh[f], Rh[f].T @ Rk_w[f]]))
        # the knee keeps its bend plane, as in the vectorised solver; a straight leg bends about its hinge
        bent = np.linalg.norm(np.cross(K[f] - H[f], A[f] - K[f])) > 1e-6 * np.linalg.norm(K[f] - H[f]) * np.linalg.norm(A[f] - K[f])
        pole = None if bent else K[f] + np.cross(hinge[f], H[f] - A[f])
        res = ik.solve(chain, q, T[f], method=method, pole_world=pole)
        Rl = qn.quat_to_matrix(res.rotations_xyzw)
        Rh_new = Rp[f] @ Rl[0]
        Rk_new = Rh_new @ Rl[1]
        E[f] = Rh_new @ Rh[f].T
        Rk[f] = E[f].T @ Rk_new @ Rk_w[f].T
        reached[f] = res.status != "unreachable"
    return E, Rk, reached


def _subtree(parents, j) -> list[int]:
    out = [j]
    for k in range(j + 1, len(parents)):
        if parents[k] in out:
            out.append(k)
    return out


def _smooth_max(x: np.ndarray, w: int) -> np.ndarray:
    """A smooth curve >= x: running max over 2w+1 frames, then a running mean over w+1."""
    if w <= 0 or not np.any(x > 0):
        return x
    F = len(x)
    pad = np.pad(x, w, mode="edge")
    mx = np.max(np.lib.stride_tricks.sliding_window_view(pad, 2 * w + 1), axis=1)
    h = w // 2
    pad2 = np.pad(mx, (h, w - h), mode="edge")
    return np.mean(np.lib.stride_tricks.sliding_window_view(pad2, w + 1), axis=1)[:F]


def _blend_weights(mask: np.ndarray, n: int) -> np.ndarray:
    """1 on contact frames, fading to 0 over n frames outside them (cosine)."""
    F = len(mask)
    if not mask.any():
        return np.zeros(F)
    idx = np.flatnonzero(mask)
    f = np.arange(F)
    k = np.clip(np.searchsorted(idx, f), 0, len(idx) - 1)
    dist = np.minimum(np.abs(idx[k] - f), np.abs(idx[np.clip(k - 1, 0, len(idx) - 1)] - f))
    if n <= 0:
        return (dist == 0).astype(float)
    return np.where(dist > n, 0.0, 0.5 * (1 + np.cos(np.pi * np.minimum(dist, n + 1) / (n + 1))))


def _interp_deltas(mask: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """Per-frame deltas: given on contact frames, interpolated linearly in between, held at the ends."""
    idx = np.flatnonzero(mask)
    f = np.arange(len(mask))
    return np.stack([np.interp(f, idx, delta[idx, i]) for i in range(delta.shape[1])], axis=1)


# -- retarget ------------------------------------------------------------------------------------


def _leg_length(P, roles) -> float | None:
    Ls = []
    for s in "lr":
        h, k, a = (roles.get(f"{s}_{r}") for r in ("hip", "knee", "ankle"))
        if None not in (h, k, a):
            Ls.append(np.linalg.norm(P[k] - P[h]) + np.linalg.norm(P[a] - P[k]))
    return float(np.mean(Ls)) if Ls else None


def _locals(parents, Rw: np.ndarray) -> np.ndarray:
    Rl = np.empty_like(Rw)
    Rl[:, 0] = Rw[:, 0]
    for j in range(1, len(parents)):
        Rl[:, j] = np.swapaxes(Rw[:, parents[j]], -1, -2) @ Rw[:, j]
    return Rl


def retarget(
    source: Motion,
    character: Character,
    *,
    user_map=None,
    map_label: str = "map",
    contacts: bool = True,
    ik_method: str = "analytic",
    contact_options: ContactOptions = ContactOptions(),
    joint_map: JointMap | None = None,
) -> RetargetResult:
    """Retarget a motion onto a character (see the module docstring).

    Parameters
    ----------
    source : Motion
        Any skeleton; untracked frames are filled first (:func:`fill_untracked`).
    character : Character
    user_map : mapping, optional
        ``{source joint or role: target joint or None}`` (see :mod:`retarget.mapping`).
    map_label : str
        Name of the map file for messages.
    contacts : bool
        Detect foot contacts and keep them with IK.
    ik_method : str
        ``"analytic"`` (vectorised two-bone) or one of :data:`retarget.ik.METHODS`.
    contact_options : ContactOptions
    joint_map : JointMap, optional
        Use this pairing instead of building one.

    Returns
    -------
    RetargetResult

    Raises
    ------
    RetargetError
        Nothing could be paired, or an automatic map lacks the pelvis or a leg (the message lists
        what could not be mapped and why).
    """
    if ik_method != "analytic" and ik_method not in ik.METHODS:
        raise InputError(f"retarget: ik_method must be 'analytic' or one of {ik.METHODS}, got {ik_method!r}")
    src = fill_untracked(source)
    Ts = motion_global_transforms(src)
    Rs, Ps = Ts[..., :3, :3], Ts[..., :3, 3]
    ref_f, Rs_ref, Ps_ref = source_reference(src, Ts)
    tsk = character.skeleton
    bind = global_transforms(tsk, tsk.rest_offsets_m[0], character.bind_rotations_xyzw)
    Rb, Pb = bind[:, :3, :3], bind[:, :3, 3]
    if joint_map is None:
        joint_map = build_joint_map(src.skeleton, tsk, source_positions=Ps_ref, target_positions=Pb,
                                    user_map=user_map, map_label=map_label)
    joint_map.check(character.name)
    warnings: list[str] = []
    s_roles, t_roles = joint_map.source_roles.joints, joint_map.target_roles.joints
    S_T = canonical_tpose(src.skeleton, Rs_ref, Ps_ref, s_roles)
    T_T = canonical_tpose(tsk, Rb, Pb, t_roles)
    F, J = src.n_frames, tsk.n_joints
    par = tsk.parents
    src_of = {p.target: p.source for p in joint_map.pairs}
    Rw = np.empty((F, J, 3, 3))
    for j in range(J):
        if j in src_of:
            Rw[:, j] = Rs[:, src_of[j]] @ (S_T[src_of[j]].T @ T_T[j])
        elif par[j] >= 0:
            Rw[:, j] = Rw[:, par[j]] @ (T_T[par[j]].T @ T_T[j])
        else:
            Rw[:, j] = T_T[j]

    # root motion
    Ls = _leg_length(Ps_ref, s_roles)
    Lt = _leg_length(Pb, t_roles)
    pel = joint_map.pair("pelvis")
    hips = [joint_map.pair(f"{s}_hip") for s in "lr"]
    ankles = [joint_map.pair(f"{s}_ankle") for s in "lr"]
    toes = [joint_map.pair(f"{s}_toe") for s in "lr"]
    foot_pairs = [p for p in ankles + toes if p is not None]
    if Ls and Lt:
        k = Lt / Ls
    else:
        hs = Ps_ref[:, 1].max() - Ps_ref[:, 1].min()
        ht = Pb[:, 1].max() - Pb[:, 1].min()
        k = float(ht / hs) if hs > 0 else 1.0
        warnings.append("no leg paired on both sides: root motion scaled by overall height")
    masks = {}
    if foot_pairs and (Ls or 0) > 0:
        m = detect_contacts(Ps[:, [p.source for p in foot_pairs]], src.fps, Ls, contact_options)
        masks = {p.target: m[:, i] for i, p in enumerate(foot_pairs)}
    jt = None
    root = np.broadcast_to(tsk.rest_offsets_m[0], (F, 3)).copy()
    if pel is not None:
        tp = pel.target
        if all(h is not None for h in hips):
            hc_s = 0.5 * (Ps[:, hips[0].source] + Ps[:, hips[1].source])
            hc_b = 0.5 * (Pb[hips[0].target] + Pb[hips[1].target])
        else:
            hc_s, hc_b = Ps[:, pel.source], Pb[tp]
        v_loc = Rb[tp].T @ (hc_b - Pb[tp])
        dy = 0.0
        ank = [a for a in ankles if a is not None]
        if ank:
            ys = [Ps[masks[a.target], a.source, 1] for a in ank if masks.get(a.target) is not None and masks[a.target].any()]
            ys = np.concatenate(ys) if ys else np.concatenate([np.percentile(Ps[:, a.source, 1], [5]) for a in ank])
            a_t = float(np.mean([Pb[a.target, 1] for a in ank]))
            dy = a_t - k * float(np.median(ys))
        hc_t = k * hc_s + np.array([0.0, dy, 0.0])
        p_tp = hc_t - np.einsum("fij,j->fi", Rw[:, tp], v_loc)
        if tp == 0:
            root = p_tp
        else:
            # the joints above the paired pelvis are unpaired: static at their bind pose
            Rpar, ppar = Rb[par[tp]], Pb[par[tp]]
            jt = np.broadcast_to(tsk.rest_offsets_m, (F, J, 3)).copy()
            jt[:, tp] = (p_tp - ppar) @ Rpar
            jt[:, 0] = root
    rot = qn.matrix_to_quat(_locals(par, Rw))
    motion = Motion(tsk, src.fps, root, rot, jt)

    ik_info = {"frames": 0, "unreachable": 0, "max_root_drop_m": 0.0, "method": ik_method}
    contact_runs_out: dict[str, tuple] = {}
    if contacts and masks:
        motion, ik_info = _keep_contacts(motion, joint_map, masks, T_T, contact_options, ik_method)
        contact_runs_out = {tsk.joint_names[t]: contact_runs(m) for t, m in masks.items()}
    return RetargetResult(motion, joint_map, float(k), contact_runs_out, ref_f, ik_info, tuple(warnings))


def _keep_contacts(motion: Motion, jm: JointMap, masks: dict, T_T: np.ndarray, opt: ContactOptions, method: str):
    tsk = motion.skeleton
    par = tsk.parents
    F, J = motion.n_frames, tsk.n_joints
    root = motion.root_translation_m.copy()
    jt = None if motion.joint_translations_m is None else motion.joint_translations_m.copy()
    Rl = qn.quat_to_matrix(motion.rotations_xyzw)
    pel = jm.pair("pelvis")
    legs = []
    for s in "lr":
        h, k, a, t = (jm.pair(f"{s}_{r}") for r in ("hip", "knee", "ankle", "toe"))
        if h is None or k is None or a is None:
            continue
        ma = masks.get(a.target, np.zeros(F, bool))
        mt = masks.get(t.target, np.zeros(F, bool)) if t is not None else np.zeros(F, bool)
        if not (ma.any() or mt.any()):
            continue
        legs.append((h.target, k.target, a.target, None if t is None else t.target, ma, mt))
    info = {"frames": 0, "unreachable": 0, "max_root_drop_m": 0.0, "method": method}
    if not legs:
        return motion, info

    local_t = np.broadcast_to(tsk.rest_offsets_m, (F, J, 3)) if jt is None else jt

    def fk():
        return _fk_matrices(par, root, Rl, local_t if jt is None else jt)

    Rw, P = fk()
    # lock positions are fixed from the retargeted motion before any change
    locks = []
    for h, k, a, t, ma, mt in legs:
        la = np.full((F, 3), np.nan)
        for run in contact_runs(ma):
            la[slice(*run)] = P[slice(*run), a].mean(axis=0)
        lt = np.full((F, 3), np.nan)
        if t is not None:
            for run in contact_runs(mt):
                lt[slice(*run)] = P[slice(*run), t].mean(axis=0)
        locks.append((la, lt))

    def targets_locked(Rw, P):
        out = []
        for (h, k, a, t, ma, mt), (la, lt) in zip(legs, locks):
            m_any = ma | mt
            delta = np.zeros((F, 3))
            delta[ma] = la[ma] - P[ma, a]
            ot = mt & ~ma
            if t is not None:
                delta[ot] = lt[ot] - P[ot, t]
            full = _interp_deltas(m_any, delta) * _blend_weights(m_any, opt.blend_frames)[:, None]
            full[m_any] = delta[m_any]
            out.append(P[:, a] + full)
        return out

    # lower the pelvis where a leg cannot reach
    Tgt = targets_locked(Rw, P)
    need = np.zeros(F)
    for (h, k, a, t, ma, mt), Ta in zip(legs, Tgt):
        R = opt.reach_margin * (np.linalg.norm(P[:, k] - P[:, h], axis=1) + np.linalg.norm(P[:, a] - P[:, k], axis=1))
        w = Ta - P[:, h]
        wh2 = w[:, 0] ** 2 + w[:, 2] ** 2
        s = np.sqrt(np.maximum(R * R - wh2, 0.0))
        need = np.maximum(need, np.maximum(0.0, -w[:, 1] - s))
    drop = _smooth_max(need, opt.blend_frames)
    if np.any(drop > 0) and pel is not None:
        tp = pel.target
        if tp == 0:
            root[:, 1] -= drop
        else:
            Rpar = Rw[:, par[tp]]
            jt[:, tp] -= np.einsum("fji,j->fi", Rpar, _Y) * drop[:, None]
        Rw, P = fk()
        Tgt = targets_locked(Rw, P)
        info["max_root_drop_m"] = float(drop.max())
    adjusted = np.zeros(F, dtype=bool)
    for (h, k, a, t, ma, mt), (la, lt), Ta in zip(legs, locks, Tgt):
        sel = np.flatnonzero(np.linalg.norm(Ta - P[:, a], axis=1) > 1e-9)
        if sel.size == 0:
            continue
        adjusted[sel] = True
        hinge_local = T_T[k].T @ _X  # knee hinge: the T-pose left axis, carried by the knee
        hinge = np.einsum("fij,j->fi", Rw[sel, k], hinge_local)
        if method == "analytic":
            E, Rk, reached = _two_bone(P[sel, h], P[sel, k], P[sel, a], Ta[sel], hinge)
        else:
            Rp = Rw[sel, par[h]] if par[h] >= 0 else np.broadcast_to(np.eye(3), (len(sel), 3, 3))
            E, Rk, reached = _ik_per_frame(method, P[sel, h], P[sel, k], P[sel, a], Ta[sel], Rp, Rw[sel, h], Rw[sel, k], hinge)
        info["unreachable"] += int(np.sum(~reached))
        Ra_keep = Rw[sel, a].copy()
        Rh_new = E @ Rw[sel, h]
        Rk_new = E @ Rk @ Rw[sel, k]
        # set the hip, then the knee, then the ankle world rotations; intermediate joints keep their locals
        Rwp = Rw[sel, par[h]] if par[h] >= 0 else np.broadcast_to(np.eye(3), (len(sel), 3, 3))
        Rl[sel, h] = np.swapaxes(Rwp, -1, -2) @ Rh_new
        _update_world(par, Rl, Rw, sel, _subtree(par, h))
        Rl[sel, k] = np.swapaxes(Rw[sel, par[k]], -1, -2) @ Rk_new
        _update_world(par, Rl, Rw, sel, _subtree(par, k))
        Ra_new = Ra_keep
        if t is not None:
            both = np.flatnonzero(ma[sel] & mt[sel])
            if both.size:
                f = sel[both]
                cur = P[f, t] - P[f, a]  # toe offset with the foot's orientation kept
                want = lt[f] - la[f]
                Ra_new = Ra_keep.copy()
                Ra_new[both] = _align(cur, want) @ Ra_keep[both]
        Rl[sel, a] = np.swapaxes(Rw[sel, par[a]], -1, -2) @ Ra_new
        _update_world(par, Rl, Rw, sel, _subtree(par, a))
    info["frames"] = int(adjusted.sum())
    rot = qn.matrix_to_quat(Rl)
    # keep each joint's quaternions in the hemisphere of the motion's
    flip = np.sum(rot * motion.rotations_xyzw, axis=-1) < 0
    rot[flip] *= -1
    return Motion(tsk, motion.fps, root, rot, jt), info


def _fk_matrices(parents, root, Rl, local_t):
    """Forward kinematics on rotation matrices: (F, J, 3, 3) world rotations and (F, J, 3) positions."""
    F, J = Rl.shape[:2]
    Rw = np.empty_like(Rl)
    P = np.empty((F, J, 3))
    Rw[:, 0] = Rl[:, 0]
    P[:, 0] = root
    for j in range(1, J):
        p = parents[j]
        Rw[:, j] = Rw[:, p] @ Rl[:, j]
        P[:, j] = P[:, p] + np.einsum("fij,fj->fi", Rw[:, p], local_t[:, j])
    return Rw, P


def _update_world(parents, Rl, Rw, sel, joints) -> None:
    for j in joints:
        p = parents[j]
        Rw[sel, j] = (Rw[sel, p] @ Rl[sel, j]) if p >= 0 else Rl[sel, j]
