"""Whole-clip IK of one joint chain with foot contacts and smoothness, solved with CasADi / IPOPT.

Per-frame IK (:mod:`retarget.ik`) fixes each frame on its own, so corrections pop where contacts
start and stop. Here every frame of the clip is solved at once (a small spacetime problem in the
spirit of Gleicher 1998 and Kovar et al. 2002): the unknowns are rotation-vector offsets
``r[f, i]`` (radians, in joint ``i``'s parent frame) applied to the input local rotations,
``R_l[f, i] = exp(r[f, i]) @ R_in[f, i]``, so no quaternion norm constraint is needed. With
``p[f]`` the end effector of frame ``f`` (chain kinematics as in :mod:`retarget.ik`)::

    minimise   w_dev    * sum_f,i |r[f, i]|^2                              (stay close to the input)
             + w_smooth * sum_f,i |r[f+1, i] - 2 r[f, i] + r[f-1, i]|^2    (smooth correction)
             + w_target * sum_{f with a target} |p[f] - target[f]|^2       (soft goals)
    subject to p[f] = c_k for every frame f of contact run k               (hard contacts)

A contact run is a maximal run of consecutive True frames in ``contact_mask``; its point ``c_k``
is the mean of ``contact_points_world`` over the run, or, when no points are given, a free
variable (the end effector must stay *somewhere* fixed, the optimiser picks where, starting from
the mean input position). ``contact="inequality"`` replaces the equality by
``|p[f] - c_k|^2 <= contact_tol_m^2``.

Smoothing the *correction* (not the result) keeps the input's own detail, and spreads each
contact correction over a few times ``(w_smooth / w_dev) ** 0.25`` frames on either side (that
length is about 3 frames with the defaults; raise ``smoothness_weight`` for slower blends).
Free contact points carry a tiny pull (1e-3 / m^2) towards their starting point, which makes the
inequality problem well posed. IPOPT runs with exact Hessians (CasADi automatic differentiation),
print level 0.
The returned rotations are recomputed exactly in numpy from ``r`` and every reported error is
measured on them.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from capture.arrays import readonly as _readonly
from capture.errors import InputError, ShapeError
from retarget.ik_chain import chain_from_skeleton
from tracking.body import quaternion as qn
from tracking.body.skeleton import Skeleton

__all__ = ["ClipIKResult", "contact_runs", "solve_clip", "solve_clip_limb"]

_POINT_PULL = 1e-3  # 1 / m^2: weight holding free contact points near their start (removes a degeneracy)
_SERIES_T2 = 1e-4  # below this squared angle exp() uses its Taylor series (smooth derivatives at 0)



@dataclass(frozen=True, eq=False)
class ClipIKResult:
    """Outcome of a whole-clip IK solve.

    Attributes
    ----------
    rotations_xyzw : (F, n, 4) float64, xyzw
        Local rotations of the chain's joints per frame (``(F, J, 4)`` for the whole skeleton from
        :func:`solve_clip_limb`). Read-only; hemispheres follow the input.
    offsets_rotvec : (F, n, 3) float64, radians
        The solved corrections ``r`` (parent frame of each joint). Read-only.
    end_effector_world : (F, 3) float64, metres
        End effector per frame, from the returned rotations. Read-only.
    contact_points_world : (K, 3) float64, metres
        The point of each contact run (given or solved). Read-only.
    contact_runs : tuple of (start, stop)
        Frame ranges ``start:stop`` of the contact runs.
    contact_error_m : float, metres
        Largest end-effector distance from its contact point over all contact frames (0 if none).
    target_rms_m : float, metres
        RMS end-effector distance from the targets over frames with a target (NaN if none).
    success : bool
        IPOPT converged and ``contact_error_m <= contact_tol_m``.
    status : str
        IPOPT's return status (``"Solve_Succeeded"``, ...).
    message : str
    iterations : int
        IPOPT iterations.
    solve_time_s : float
        Wall time of building and solving the problem.
    objective : float
        Final objective value.
    """

    rotations_xyzw: np.ndarray
    offsets_rotvec: np.ndarray
    end_effector_world: np.ndarray
    contact_points_world: np.ndarray
    contact_runs: tuple[tuple[int, int], ...]
    contact_error_m: float
    target_rms_m: float
    success: bool
    status: str
    message: str
    iterations: int
    solve_time_s: float
    objective: float

    def __post_init__(self) -> None:
        for name in ("rotations_xyzw", "offsets_rotvec", "end_effector_world", "contact_points_world"):
            object.__setattr__(self, name, _readonly(getattr(self, name)))

    def __repr__(self) -> str:
        return (
            f"ClipIKResult({self.status}, {len(self.contact_runs)} contact runs, contact error "
            f"{self.contact_error_m * 1e3:.3g} mm, {self.iterations} iterations, {self.solve_time_s:.2f} s)"
        )


def contact_runs(contact_mask) -> tuple[tuple[int, int], ...]:
    """Maximal runs of True in a per-frame mask.

    Parameters
    ----------
    contact_mask : (F,) bool

    Returns
    -------
    tuple of (start, stop)
        Frames ``start:stop`` of each run, in order.
    """
    m = np.asarray(contact_mask, dtype=bool)
    if m.ndim != 1:
        raise ShapeError(f"contact_mask: expected shape (F,), got {m.shape}")
    d = np.diff(np.concatenate([[0], m.astype(np.int8), [0]]))
    starts, stops = np.nonzero(d == 1)[0], np.nonzero(d == -1)[0]
    return tuple((int(a), int(b)) for a, b in zip(starts, stops))


def _exp_sx(r):
    """Rotation matrix of a rotation vector (3x1 SX), smooth at zero."""
    t2 = ca.dot(r, r)
    small = t2 < _SERIES_T2
    t2s = ca.if_else(small, 1.0, t2)
    t = ca.sqrt(t2s)
    a = ca.if_else(small, 1 - t2 / 6 + t2**2 / 120 - t2**3 / 5040, ca.sin(t) / t)
    b = ca.if_else(small, 0.5 - t2 / 24 + t2**2 / 720 - t2**3 / 40320, 2 * ca.sin(t / 2) ** 2 / t2s)
    K = ca.skew(r)
    return ca.SX.eye(3) + a * K + b * (K @ K)


def _fk_numpy(offsets: np.ndarray, T_base: np.ndarray, Rl: np.ndarray) -> np.ndarray:
    """End effector per frame: offsets (F, n, 3), T_base (F, 4, 4), Rl (F, n, 3, 3) -> (F, 3)."""
    R = T_base[:, :3, :3]
    p = T_base[:, :3, 3].copy()
    for i in range(offsets.shape[1]):
        R = R @ Rl[:, i]
        p = p + np.einsum("fab,fb->fa", R, offsets[:, i])
    return p


def solve_clip(
    offsets_m,
    T_world_base,
    rotations_xyzw,
    *,
    contact_mask=None,
    contact_points_world=None,
    targets_world=None,
    deviation_weight: float = 1.0,
    smoothness_weight: float = 1e2,
    target_weight: float = 1e4,
    contact: str = "equality",
    contact_tol_m: float = 1e-4,
    max_iterations: int = 200,
) -> ClipIKResult:
    """Solve IK over a whole clip of one chain (see the module docstring for the problem).

    Parameters
    ----------
    offsets_m : (n, 3) or (F, n, 3) float64, metres
        Bone vectors of the chain (as :class:`retarget.ik.Chain`), constant or per frame.
    T_world_base : (F, 4, 4) float64
        Base frame of the chain per frame (maps base-frame points into the world).
    rotations_xyzw : (F, n, 4) float64, xyzw
        Input local rotations of the chain's joints (finite).
    contact_mask : (F,) bool, optional
        Frames where the end effector must stay at its run's fixed world point.
    contact_points_world : (F, 3) float64, metres, optional
        Where the contacts are (averaged over each run; only contact frames are read). Default:
        each run's point is solved for.
    targets_world : (F, 3) float64, metres, optional
        Soft end-effector goals; rows of NaN are frames without a goal.
    deviation_weight : float, 1 / rad^2
    smoothness_weight : float, 1 / rad^2
        Weight of the squared second differences of the corrections.
    target_weight : float, 1 / m^2
    contact : {"equality", "inequality"}
    contact_tol_m : float, metres
        Inequality radius, and the contact error counted as success.
    max_iterations : int
        IPOPT iteration limit.

    Returns
    -------
    ClipIKResult
        Never raises for an infeasible or unconverged problem: ``success`` is False and
        ``status`` / ``message`` say why.
    """
    t_start = time.perf_counter()
    q_in = np.asarray(rotations_xyzw, dtype=np.float64)
    if q_in.ndim != 3 or q_in.shape[2] != 4 or q_in.shape[0] < 1 or q_in.shape[1] < 1:
        raise ShapeError(f"rotations_xyzw: expected shape (F, n, 4), got {q_in.shape}")
    F, n = q_in.shape[:2]
    if not np.all(np.isfinite(q_in)):
        f = int(np.argwhere(~np.all(np.isfinite(q_in), axis=(1, 2)))[0, 0])
        raise InputError(f"solve_clip: rotations_xyzw has non-finite values at frame {f}; fill untracked frames first")
    q_in = qn.quat_normalize(q_in)
    off = np.asarray(offsets_m, dtype=np.float64)
    if off.shape == (n, 3):
        off = np.broadcast_to(off, (F, n, 3))
    if off.shape != (F, n, 3) or not np.all(np.isfinite(off)):
        raise ShapeError(f"offsets_m: expected finite values of shape ({n}, 3) or ({F}, {n}, 3), got {np.shape(offsets_m)}")
    T = np.asarray(T_world_base, dtype=np.float64)
    if T.shape != (F, 4, 4) or not np.all(np.isfinite(T)):
        raise ShapeError(f"T_world_base: expected finite values of shape ({F}, 4, 4), got {T.shape}")
    mask = np.zeros(F, dtype=bool) if contact_mask is None else np.asarray(contact_mask, dtype=bool)
    if mask.shape != (F,):
        raise ShapeError(f"contact_mask: expected shape ({F},), got {mask.shape}")
    runs = contact_runs(mask)
    if contact_points_world is not None:
        cpts = np.asarray(contact_points_world, dtype=np.float64)
        if cpts.shape != (F, 3):
            raise ShapeError(f"contact_points_world: expected shape ({F}, 3), got {cpts.shape}")
        if not np.all(np.isfinite(cpts[mask])):
            raise InputError("contact_points_world: must be finite on every contact frame")
    tgt = None
    if targets_world is not None:
        tgt = np.asarray(targets_world, dtype=np.float64)
        if tgt.shape != (F, 3):
            raise ShapeError(f"targets_world: expected shape ({F}, 3), got {tgt.shape}")
    if contact not in ("equality", "inequality"):
        raise InputError(f"solve_clip: contact must be 'equality' or 'inequality', got {contact!r}")
    for name, w in (("deviation_weight", deviation_weight), ("smoothness_weight", smoothness_weight), ("target_weight", target_weight)):
        if not np.isfinite(w) or w < 0:
            raise InputError(f"solve_clip: {name} must be a non-negative number, got {w!r}")
    if not contact_tol_m > 0:
        raise InputError(f"solve_clip: contact_tol_m must be positive, got {contact_tol_m!r}")

    R_in = qn.quat_to_matrix(q_in)  # (F, n, 3, 3)
    p_in = _fk_numpy(off, T, R_in)

    # -- symbolic problem (SX: a few thousand nodes per frame at most) --
    x = ca.SX.sym("r", 3 * n * F)
    r = ca.reshape(x, 3 * n, F)  # column f holds frame f's n rotation vectors
    free_points = contact_points_world is None and len(runs) > 0
    c = ca.SX.sym("c", 3 * len(runs)) if free_points else ca.SX(0, 1)
    J = 0
    g, lbg, ubg = [], [], []
    run_of = np.full(F, -1)
    for k, (a, b) in enumerate(runs):
        run_of[a:b] = k
    if contact_points_world is not None:
        fixed_pts = np.array([cpts[a:b].mean(axis=0) for a, b in runs]).reshape(-1, 3)
    for f in range(F):
        R = ca.DM(T[f, :3, :3])
        p = ca.DM(T[f, :3, 3])
        for i in range(n):
            R = R @ _exp_sx(r[3 * i : 3 * i + 3, f]) @ ca.DM(R_in[f, i])
            p = p + R @ ca.DM(off[f, i])
        if tgt is not None and np.all(np.isfinite(tgt[f])) and target_weight > 0:
            J += target_weight * ca.sumsqr(p - ca.DM(tgt[f]))
        k = run_of[f]
        if k >= 0:
            ck = c[3 * k : 3 * k + 3] if free_points else ca.DM(fixed_pts[k])
            if contact == "equality":
                g.append(p - ck)
                lbg += [0.0] * 3
                ubg += [0.0] * 3
            else:
                g.append(ca.sumsqr(p - ck) / contact_tol_m**2)  # scaled so IPOPT's tolerance is relative
                lbg.append(-np.inf)
                ubg.append(1.0 - 1e-6)
    J += deviation_weight * ca.sumsqr(x)
    if F >= 3 and smoothness_weight > 0:
        J += smoothness_weight * ca.sumsqr(r[:, 2:] - 2 * r[:, 1:-1] + r[:, :-2])
    z0 = np.zeros(3 * n * F + c.shape[0])
    if free_points:
        z0[3 * n * F :] = np.concatenate([p_in[a:b].mean(axis=0) for a, b in runs])
        J += _POINT_PULL * ca.sumsqr(c - ca.DM(z0[3 * n * F :]))
    z = ca.vertcat(x, c)
    nlp = {"x": z, "f": J, "g": ca.vertcat(*g) if g else ca.SX(0, 1)}
    opts = {
        "print_time": False,
        "ipopt.print_level": 0,
        "ipopt.sb": "yes",
        "ipopt.max_iter": int(max_iterations),
        "ipopt.tol": 1e-10,
        "ipopt.constr_viol_tol": 1e-9,
    }
    solver = ca.nlpsol("clip_ik", "ipopt", nlp, opts)
    sol = solver(x0=z0, lbg=lbg, ubg=ubg)
    stats = solver.stats()
    zs = np.asarray(sol["x"]).ravel()

    # -- exact result in numpy --
    rv = zs[: 3 * n * F].reshape(F, n, 3)  # column-major reshape of x: frame f, joint i, axis
    angle = np.linalg.norm(rv, axis=-1)
    q_off = qn.quat_from_axis_angle(np.where(angle[..., None] > 0, rv, [1.0, 0.0, 0.0]), angle)
    q_out = qn.quat_mul(q_off, q_in)
    q_out = np.where((np.sum(q_out * q_in, axis=-1) < 0)[..., None], -q_out, q_out)
    p_out = _fk_numpy(off, T, qn.quat_to_matrix(q_out))
    if free_points:
        pts = zs[3 * n * F :].reshape(-1, 3)
    elif runs:
        pts = fixed_pts
    else:
        pts = np.zeros((0, 3))
    cerr = 0.0
    for k, (a, b) in enumerate(runs):
        cerr = max(cerr, float(np.max(np.linalg.norm(p_out[a:b] - pts[k], axis=1))))
    trms = float("nan")
    if tgt is not None:
        has = np.all(np.isfinite(tgt), axis=1)
        if has.any():
            trms = float(np.sqrt(np.mean(np.sum((p_out[has] - tgt[has]) ** 2, axis=1))))
    status = str(stats.get("return_status", "unknown"))
    converged = status in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    ok = converged and cerr <= contact_tol_m * (1 + 1e-9)
    if ok:
        msg = f"solved: {len(runs)} contact runs held within {cerr * 1e3:.3g} mm"
    elif not converged:
        msg = f"IPOPT stopped with {status}; contact error {cerr * 1e3:.3g} mm (contacts out of reach? raise max_iterations?)"
    else:
        msg = f"contact error {cerr * 1e3:.3g} mm exceeds contact_tol_m {contact_tol_m * 1e3:.3g} mm"
    return ClipIKResult(
        q_out,
        rv,
        p_out,
        pts,
        runs,
        cerr,
        trms,
        ok,
        status,
        msg,
        int(stats.get("iter_count", -1)),
        time.perf_counter() - t_start,
        float(sol["f"]),
    )


def solve_clip_limb(skeleton: Skeleton, root_translation_m, rotations_xyzw, chain_joint_indices, *, joint_translations_m=None, **options) -> ClipIKResult:
    """:func:`solve_clip` on a limb of an animated skeleton (e.g. hip, knee, ankle).

    Parameters
    ----------
    skeleton : Skeleton
    root_translation_m : (F, 3) float64, metres, world
    rotations_xyzw : (F, J, 4) float64, xyzw, local rotations of every joint
    chain_joint_indices : sequence of int
        First rotating joint to end effector, parent -> child.
    joint_translations_m : (F, J, 3) float64, metres, optional
        Animated local translations (as in :class:`tracking.body.motion.Motion`).
    **options
        ``contact_mask``, ``contact_points_world``, ``targets_world``, weights, ... of :func:`solve_clip`.

    Returns
    -------
    ClipIKResult
        ``rotations_xyzw`` is the full (F, J, 4) array; only the chain's rotating joints
        (``chain_joint_indices[:-1]``) differ from the input.
    """
    root = np.asarray(root_translation_m, dtype=np.float64)
    rot = np.asarray(rotations_xyzw, dtype=np.float64)
    J = skeleton.n_joints
    if rot.ndim != 3 or rot.shape[1:] != (J, 4):
        raise ShapeError(f"rotations_xyzw: expected shape (F, {J}, 4), got {rot.shape}")
    F = rot.shape[0]
    if root.shape != (F, 3):
        raise ShapeError(f"root_translation_m: expected shape ({F}, 3), got {root.shape}")
    jt = None if joint_translations_m is None else np.asarray(joint_translations_m, dtype=np.float64)
    idx = [int(i) for i in chain_joint_indices]
    Ts, offs = [], []
    for f in range(F):
        chain, _ = chain_from_skeleton(skeleton, root[f], rot[f], idx, joint_translations_m=None if jt is None else jt[f])
        Ts.append(chain.T_world_base)
        offs.append(chain.offsets_m)
    res = solve_clip(np.stack(offs), np.stack(Ts), rot[:, idx[:-1]], **options)
    full = rot.copy()
    full[:, idx[:-1]] = res.rotations_xyzw
    return ClipIKResult(
        full,
        res.offsets_rotvec,
        res.end_effector_world,
        res.contact_points_world,
        res.contact_runs,
        res.contact_error_m,
        res.target_rms_m,
        res.success,
        res.status,
        res.message,
        res.iterations,
        res.solve_time_s,
        res.objective,
    )
