"""Inverse kinematics of one joint chain on one frame: analytic two-bone, damped least squares
(Jacobian pseudo-inverse), Jacobian transpose and cyclic coordinate descent (CCD).

Chains, their kinematics, the Jacobian and :class:`IKResult` live in :mod:`retarget.ik_chain`
(re-exported here: ``from retarget.ik import Chain, IKResult, solve, solve_limb`` is all a caller
needs). Every solver takes the chain, the current local rotations (the initial guess) and a world
target and returns an :class:`IKResult`. Failures are results, not exceptions: ``success`` is
False and ``status`` / ``message`` say why:

- ``"ok"``: the end effector is within ``tol_m`` (0.1 mm by default) of the target.
- ``"unreachable"``: the target is farther from the base than the chain's length (the chain is
  returned fully stretched towards it: every bone on the line from the base to the target, which
  is the least-squares optimum), or closer than the chain can fold (the solver's best is returned).
- ``"max_iterations"``: the iteration limit was hit before the tolerance.
- ``"singular"``: the solver stopped making progress (singular Jacobian or a stationary point it
  could not leave).
- ``"not_applicable"``: ``two_bone`` on a chain that does not have exactly two joints.

Unreachable-by-distance targets (``|target - base| >= length - tol/2``) are detected before any
iteration, for every method, and answered with the exact stretched pose (``iterations == 0``);
iterating towards a target that only a singular pose can approach would waste the budget.
A straight chain with its target on its own line is singular for every iterative method
(``J^T e = 0``, CCD has nothing to align): the solvers then bend it by 0.1 rad (towards the pole
if any) and go on, at most 4 times.

Pole vector: with ``pole_world`` every method finishes by turning the whole chain about the line
from the base to the end effector (which leaves the end effector where it is) so that the joint
farthest from that line points towards the pole (for a leg: the knee towards a point in front).

For retargeting, :func:`solve_limb` solves a chain inside a full skeleton pose and returns the
full ``(J, 4)`` rotations with only the chain's joints changed. Quaternions are ``xyzw``; output
quaternions keep the hemisphere of the input ones (``dot(q_out, q_in) >= 0``).
"""

from __future__ import annotations

import numpy as np

from capture.errors import InputError, ShapeError
from retarget.ik_chain import Chain, IKResult, apply_world_rotations, chain_from_skeleton, chain_jacobian
from retarget.ik_chain import align_rotation as _align
from retarget.ik_chain import fk_matrices as _fk
from retarget.ik_chain import jacobian_from_positions as _jacobian
from retarget.ik_chain import matrices_to_quats as _to_quats
from retarget.ik_chain import parent_rotations as _parent_rotations
from retarget.ik_chain import perpendicular as _any_perpendicular
from retarget.ik_chain import rotate_joints_world as _rotate_world
from retarget.ik_chain import rotvec_to_matrix as _exp
from tracking.body import quaternion as qn
from tracking.body.skeleton import Skeleton

__all__ = [
    "METHODS",
    "DEFAULT_TOL_M",
    "DEFAULT_MAX_ITERATIONS",
    "Chain",
    "IKResult",
    "chain_from_skeleton",
    "chain_jacobian",
    "apply_world_rotations",
    "solve",
    "solve_two_bone",
    "solve_dls",
    "solve_transpose",
    "solve_ccd",
    "solve_limb",
]

#: The solver names accepted by :func:`solve` and :func:`solve_limb`.
METHODS: tuple[str, ...] = ("two_bone", "dls", "transpose", "ccd")
#: Default end-effector tolerance: 0.1 mm.
DEFAULT_TOL_M = 1e-4
#: Default iteration limits per method (one CCD iteration is one sweep over the joints).
DEFAULT_MAX_ITERATIONS: dict[str, int] = {"two_bone": 1, "dls": 100, "transpose": 5000, "ccd": 2000}

_MAX_STEP_RAD = 0.5  # largest rotation one iterative step may give a joint
_KICK_RAD = 0.1  # bend used to leave a straight-chain singularity
_MAX_KICKS = 4


def _result(chain, Rl, q0, target, tol, method, iterations, status=None, message=None) -> IKResult:
    q = _to_quats(Rl, q0)
    p_end = chain.positions(q)[-1]  # measured on the returned quaternions
    err = float(np.linalg.norm(target - p_end))
    if status is None:
        status = "ok" if err <= tol else "max_iterations"
    if status == "ok" and err > tol:
        status = "max_iterations"
    if message is None:
        message = {
            "ok": f"converged: end effector {err * 1e3:.3g} mm from the target",
            "max_iterations": f"max iterations ({iterations}) reached {err * 1e3:.3g} mm from the target "
            f"(tolerance {tol * 1e3:.3g} mm); raise max_iterations or try method='dls'",
        }.get(status, status)
    return IKResult(q, status == "ok", status, message, int(iterations), err, p_end, method)


def _check_target(target_world, name: str = "target_world") -> np.ndarray:
    t = np.asarray(target_world, dtype=np.float64)
    if t.shape != (3,):
        raise ShapeError(f"{name}: expected shape (3,), got {t.shape}")
    if not np.all(np.isfinite(t)):
        raise InputError(f"{name}: must be finite, got {t}")
    return t


def _prepare(chain, rotations_xyzw, target_world, pole_world, tol_m):
    if not isinstance(chain, Chain):
        raise InputError(f"IK: chain must be a Chain, got {type(chain).__name__}")
    q0 = chain.checked_rotations(rotations_xyzw)
    target = _check_target(target_world)
    pole = None if pole_world is None else _check_target(pole_world, "pole_world")
    tol = float(tol_m)
    if not np.isfinite(tol) or tol <= 0:
        raise InputError(f"IK: tol_m must be a positive number of metres, got {tol_m!r}")
    return q0, qn.quat_to_matrix(q0), target, pole, tol


def _max_iterations(method: str, max_iterations) -> int:
    m = DEFAULT_MAX_ITERATIONS[method] if max_iterations is None else int(max_iterations)
    if m < 1:
        raise InputError(f"IK: max_iterations must be >= 1, got {max_iterations!r}")
    return m


def _stretch(chain: Chain, Rl: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Point every bone along base -> target, root first, each by its smallest rotation."""
    Rl = Rl.copy()
    u = target - chain.T_world_base[:3, 3]
    R_parent = chain.T_world_base[:3, :3]
    for i in range(chain.n_joints):
        bone = R_parent @ Rl[i] @ chain.offsets_m[i]
        Rl[i] = _align(R_parent.T @ bone, R_parent.T @ u) @ Rl[i]
        R_parent = R_parent @ Rl[i]
    return Rl


def _reach_check(chain, Rl, q0, target, tol, method):
    """The stretched IKResult when the target is out of reach (or at full reach); else None."""
    d = float(np.linalg.norm(target - chain.T_world_base[:3, 3]))
    if d < chain.reach_m - 0.5 * tol:
        return None
    Rl = _stretch(chain, Rl, target)
    if d - chain.reach_m <= tol:
        return _result(chain, Rl, q0, target, tol, method, 0, "ok", "converged: target at full reach, chain stretched")
    msg = (
        f"unreachable: target {d:.4g} m from the chain's base but the chain is only {chain.reach_m:.4g} m long; "
        "stretched towards the target"
    )
    return _result(chain, Rl, q0, target, tol, method, 0, "unreachable", msg)


def _too_close_message(chain, target, err) -> str:
    d = float(np.linalg.norm(target - chain.T_world_base[:3, 3]))
    return (
        f"unreachable: target {d:.4g} m from the base is inside the chain's folded reach ({chain.min_reach_m:.4g} m); "
        f"closest pose found is {err * 1e3:.3g} mm away"
    )


def _finish(chain, Rl, q0, target, pole, tol, method, iterations, status=None, message=None) -> IKResult:
    if pole is not None:
        Rl = _apply_pole(chain, Rl, pole)
    res = _result(chain, Rl, q0, target, tol, method, iterations, status, message)
    if not res.success and np.linalg.norm(target - chain.T_world_base[:3, 3]) < chain.min_reach_m - tol:
        return _result(chain, Rl, q0, target, tol, method, iterations, "unreachable", _too_close_message(chain, target, res.error_m))
    return res


def _apply_pole(chain: Chain, Rl: np.ndarray, pole: np.ndarray) -> np.ndarray:
    """Turn the chain about base -> end effector so its farthest joint points at the pole."""
    _, p = _fk(chain, Rl)
    u = p[-1] - p[0]
    nu = np.linalg.norm(u)
    if nu < 1e-12 or chain.n_joints < 2:
        return Rl
    u = u / nu
    rel = p[1:-1] - p[0]
    perp = rel - np.outer(rel @ u, u)
    k = int(np.argmax(np.linalg.norm(perp, axis=1)))
    a = perp[k]
    b = (pole - p[0]) - ((pole - p[0]) @ u) * u
    if np.linalg.norm(a) < 1e-9 or np.linalg.norm(b) < 1e-9:
        return Rl
    angle = np.arctan2(np.cross(a, b) @ u, a @ b)
    Rl = Rl.copy()
    R_base = chain.T_world_base[:3, :3]
    Rl[0] = _exp(angle * (R_base.T @ u)) @ Rl[0]
    return Rl


def _kick(chain: Chain, Rl: np.ndarray, pole) -> np.ndarray:
    """Bend a (nearly) straight chain a little, towards the pole when there is one."""
    Rw, p = _fk(chain, Rl)
    u = p[-1] - p[0]
    u = u / max(np.linalg.norm(u), 1e-15)
    axis = None
    if pole is not None:
        axis = np.cross(pole - p[0], u)
        axis = None if np.linalg.norm(axis) < 1e-9 else axis / np.linalg.norm(axis)
    if axis is None:
        axis = _any_perpendicular(u)
    W = np.zeros((chain.n_joints, 3))
    W[0] = _KICK_RAD * axis  # the first joint swings the chain off the line,
    if chain.n_joints > 1:  # the second bends back: the intermediate joints leave the line (CCD needs that)
        W[1] = -2.0 * _KICK_RAD * axis
    return _rotate_world(Rl, _parent_rotations(chain, Rw), W)


def _clamp_step(W: np.ndarray) -> np.ndarray:
    m = float(np.max(np.linalg.norm(W, axis=1)))
    return W * (_MAX_STEP_RAD / m) if m > _MAX_STEP_RAD else W


# -- solvers -------------------------------------------------------------------------------------

_SOLVER_DOC = """
    Parameters
    ----------
    chain : Chain
    rotations_xyzw : (n, 4) float64, xyzw
        Local rotations of the chain's joints: the initial guess (the current pose).
    target_world : (3,) float64, metres, world
        Where the end effector should go.
    pole_world : (3,) float64, metres, world, optional
        Point the chain's bend should face (see the module docstring).
    tol_m : float, metres
        Success tolerance on the end-effector distance (default 1e-4 = 0.1 mm).
    max_iterations : int, optional
        Default :data:`DEFAULT_MAX_ITERATIONS` for the method.

    Returns
    -------
    IKResult
        ``rotations_xyzw`` is (n, 4); never raises for a bad target, only for malformed input.
"""


def solve_two_bone(chain: Chain, rotations_xyzw, target_world, *, pole_world=None, tol_m: float = DEFAULT_TOL_M, max_iterations=None) -> IKResult:
    """Analytic two-bone IK (law of cosines); exact, one step.

    The middle joint (knee) turns about the current bend-plane normal ``(b - a) x (c - b)`` until
    the base-to-end distance is the target's, which keeps a hinge knee a hinge; then the base joint
    swings the end onto the target by its smallest rotation; then the pole (if any) turns the bend
    plane. A straight chain bends in the plane of the target (or the pole). Distances beyond
    ``l1 + l2`` give the stretched pose; below ``|l1 - l2|`` the folded pose (``"unreachable"``).
    """
    q0, Rl, target, pole, tol = _prepare(chain, rotations_xyzw, target_world, pole_world, tol_m)
    if chain.n_joints != 2:
        msg = f"not applicable: two_bone needs a chain of exactly 2 joints, this one has {chain.n_joints}; use 'dls', 'transpose' or 'ccd'"
        return _result(chain, Rl, q0, target, tol, "two_bone", 0, "not_applicable", msg)
    l1, l2 = chain.lengths_m
    Rw, p = _fk(chain, Rl)
    a, b, c = p
    d = float(np.linalg.norm(target - a))
    d_c = float(np.clip(d, abs(l1 - l2), l1 + l2))
    # 1) knee: exterior angle gamma between the bones, from the law of cosines
    n = np.cross(b - a, c - b)
    if np.linalg.norm(n) < 1e-12 * l1 * l2:  # straight (or folded flat): pick the bend plane
        ref = (pole - a) if pole is not None else (target - a)
        n = np.cross(b - a, ref)
        if np.linalg.norm(n) < 1e-12 * l1 * np.linalg.norm(ref) + 1e-300:
            n = _any_perpendicular((b - a) / l1)
    n = n / np.linalg.norm(n)
    gamma0 = np.arctan2(np.linalg.norm(np.cross(b - a, c - b)), (b - a) @ (c - b))
    cos_inner = np.clip((l1 * l1 + l2 * l2 - d_c * d_c) / (2.0 * l1 * l2), -1.0, 1.0)
    gamma1 = np.pi - np.arccos(cos_inner)
    Rl = Rl.copy()
    Rl[1] = _exp((gamma1 - gamma0) * (Rw[0].T @ n)) @ Rl[1]
    # 2) base: swing the end effector onto the target direction
    _, p = _fk(chain, Rl)
    R_base = chain.T_world_base[:3, :3]
    if d > 1e-12:
        Rl[0] = _align(R_base.T @ (p[2] - a), R_base.T @ (target - a)) @ Rl[0]
    if d > l1 + l2 + tol:
        msg = f"unreachable: target {d:.4g} m from the base but the two bones reach {l1 + l2:.4g} m; stretched towards the target"
        return _finish(chain, Rl, q0, target, pole, tol, "two_bone", 1, "unreachable", msg)
    if d < abs(l1 - l2) - tol:
        msg = f"unreachable: target {d:.4g} m from the base is inside the folded reach {abs(l1 - l2):.4g} m; folded towards it"
        return _finish(chain, Rl, q0, target, pole, tol, "two_bone", 1, "unreachable", msg)
    return _finish(chain, Rl, q0, target, pole, tol, "two_bone", 1)


def solve_dls(
    chain: Chain, rotations_xyzw, target_world, *, pole_world=None, tol_m: float = DEFAULT_TOL_M, max_iterations=None, damping: float = 1e-2
) -> IKResult:
    """Damped least squares: ``dtheta = J^T (J J^T + lambda^2 I)^-1 e``, adaptive lambda.

    ``lambda`` starts at ``damping * reach``; a step that lowers the error is kept and halves
    ``lambda`` (down to ``1e-6 * reach``), one that does not is undone and quadruples it (a
    Levenberg-Marquardt schedule). Each try counts as an iteration. ``"singular"`` when ``lambda``
    passes ``1e3 * reach`` without progress or a straight chain cannot be bent out of it.
    """
    q0, Rl, target, pole, tol = _prepare(chain, rotations_xyzw, target_world, pole_world, tol_m)
    max_it = _max_iterations("dls", max_iterations)
    early = _reach_check(chain, Rl, q0, target, tol, "dls")
    if early is not None:
        return _finish(chain, qn.quat_to_matrix(early.rotations_xyzw), q0, target, pole, tol, "dls", 0, early.status, early.message)
    L = chain.reach_m
    lam, lam_min, lam_max = float(damping) * L, 1e-6 * L, 1e3 * L
    Rw, p = _fk(chain, Rl)
    e = target - p[-1]
    err = float(np.linalg.norm(e))
    kicks = 0
    it = 0
    while it < max_it and err > tol:
        it += 1
        J = _jacobian(p)
        g = J.T @ e
        if np.linalg.norm(g) <= 1e-9 * err * L:
            if kicks >= _MAX_KICKS:
                return _finish(chain, Rl, q0, target, pole, tol, "dls", it, "singular", "singular: the Jacobian cannot move the end effector towards the target")
            kicks += 1
            Rl = _kick(chain, Rl, pole)
            Rw, p = _fk(chain, Rl)
            e = target - p[-1]
            err = float(np.linalg.norm(e))
            continue
        y = np.linalg.solve(J @ J.T + lam * lam * np.eye(3), e)
        W = _clamp_step((J.T @ y).reshape(-1, 3))
        Rl_new = _rotate_world(Rl, _parent_rotations(chain, Rw), W)
        Rw_new, p_new = _fk(chain, Rl_new)
        e_new = target - p_new[-1]
        err_new = float(np.linalg.norm(e_new))
        if err_new < err:
            Rl, Rw, p, e, err = Rl_new, Rw_new, p_new, e_new, err_new
            lam = max(0.5 * lam, lam_min)
        else:
            lam *= 4.0
            if lam > lam_max:
                return _finish(chain, Rl, q0, target, pole, tol, "dls", it, "singular", f"singular: no damped step lowers the error ({err * 1e3:.3g} mm)")
    return _finish(chain, Rl, q0, target, pole, tol, "dls", it)


def solve_transpose(chain: Chain, rotations_xyzw, target_world, *, pole_world=None, tol_m: float = DEFAULT_TOL_M, max_iterations=None) -> IKResult:
    """Jacobian transpose: ``dtheta = alpha J^T e`` with ``alpha = <e, J J^T e> / <J J^T e, J J^T e>``.

    ``alpha`` is the exact line minimum of the linearised error along ``J^T e``. If a step raises
    the error it is halved (up to 30 times) before giving up as ``"singular"``; a joint's rotation
    per step is capped at 0.5 rad. Converges linearly (slowly on ill-conditioned chains).
    """
    q0, Rl, target, pole, tol = _prepare(chain, rotations_xyzw, target_world, pole_world, tol_m)
    max_it = _max_iterations("transpose", max_iterations)
    early = _reach_check(chain, Rl, q0, target, tol, "transpose")
    if early is not None:
        return _finish(chain, qn.quat_to_matrix(early.rotations_xyzw), q0, target, pole, tol, "transpose", 0, early.status, early.message)
    L = chain.reach_m
    Rw, p = _fk(chain, Rl)
    e = target - p[-1]
    err = float(np.linalg.norm(e))
    kicks = 0
    it = 0
    while it < max_it and err > tol:
        it += 1
        J = _jacobian(p)
        g = J.T @ e
        Jg = J @ g
        if np.linalg.norm(g) <= 1e-9 * err * L or Jg @ Jg <= 0.0:
            if kicks >= _MAX_KICKS:
                return _finish(chain, Rl, q0, target, pole, tol, "transpose", it, "singular", "singular: J^T e vanishes, the end effector cannot move towards the target")
            kicks += 1
            Rl = _kick(chain, Rl, pole)
            Rw, p = _fk(chain, Rl)
            e = target - p[-1]
            err = float(np.linalg.norm(e))
            continue
        alpha = float(e @ Jg) / float(Jg @ Jg)
        W = _clamp_step(alpha * g.reshape(-1, 3))
        Rp = _parent_rotations(chain, Rw)
        for _ in range(30):
            Rl_new = _rotate_world(Rl, Rp, W)
            Rw_new, p_new = _fk(chain, Rl_new)
            e_new = target - p_new[-1]
            err_new = float(np.linalg.norm(e_new))
            if err_new < err:
                break
            W = 0.5 * W
        else:
            return _finish(chain, Rl, q0, target, pole, tol, "transpose", it, "singular", f"singular: no step along J^T e lowers the error ({err * 1e3:.3g} mm)")
        Rl, Rw, p, e, err = Rl_new, Rw_new, p_new, e_new, err_new
    return _finish(chain, Rl, q0, target, pole, tol, "transpose", it)


def solve_ccd(chain: Chain, rotations_xyzw, target_world, *, pole_world=None, tol_m: float = DEFAULT_TOL_M, max_iterations=None) -> IKResult:
    """Cyclic coordinate descent: from the last joint to the first, turn each joint by the smallest
    rotation that points (end effector - joint) at (target - joint). One iteration is one sweep.

    A sweep that lowers the error by less than 1e-12 relative bends a straight chain (at most 4
    times) and then stops as ``"singular"``.
    """
    q0, Rl, target, pole, tol = _prepare(chain, rotations_xyzw, target_world, pole_world, tol_m)
    max_it = _max_iterations("ccd", max_iterations)
    early = _reach_check(chain, Rl, q0, target, tol, "ccd")
    if early is not None:
        return _finish(chain, qn.quat_to_matrix(early.rotations_xyzw), q0, target, pole, tol, "ccd", 0, early.status, early.message)
    Rl = Rl.copy()
    Rw, p = _fk(chain, Rl)
    err = float(np.linalg.norm(target - p[-1]))
    n = chain.n_joints
    kicks = 0
    it = 0
    while it < max_it and err > tol:
        it += 1
        Rp = _parent_rotations(chain, Rw)
        end = p[-1].copy()
        for i in range(n - 1, -1, -1):
            v_end, v_target = Rp[i].T @ (end - p[i]), Rp[i].T @ (target - p[i])  # in the parent's frame
            R = _align(v_end, v_target)
            Rl[i] = R @ Rl[i]
            end = p[i] + Rp[i] @ (R @ v_end)
        Rw, p = _fk(chain, Rl)
        err_new = float(np.linalg.norm(target - p[-1]))
        if err - err_new <= 1e-12 * max(err, 1e-300):
            if kicks >= _MAX_KICKS:
                return _finish(chain, Rl, q0, target, pole, tol, "ccd", it, "singular", f"singular: CCD stalled {err_new * 1e3:.3g} mm from the target")
            kicks += 1
            Rl = _kick(chain, Rl, pole)
            Rw, p = _fk(chain, Rl)
            err_new = float(np.linalg.norm(target - p[-1]))
        err = err_new
    return _finish(chain, Rl, q0, target, pole, tol, "ccd", it)


for _f in (solve_two_bone, solve_dls, solve_transpose, solve_ccd):
    _f.__doc__ = (_f.__doc__ or "") + _SOLVER_DOC

_SOLVERS = {"two_bone": solve_two_bone, "dls": solve_dls, "transpose": solve_transpose, "ccd": solve_ccd}


def solve(chain: Chain, rotations_xyzw, target_world, *, method: str = "dls", pole_world=None, tol_m: float = DEFAULT_TOL_M, max_iterations=None) -> IKResult:
    """Solve with the named method (one of :data:`METHODS`); see the ``solve_*`` functions.

    Parameters
    ----------
    chain : Chain
    rotations_xyzw : (n, 4) float64, xyzw, initial local rotations
    target_world : (3,) float64, metres, world
    method : str
        ``"two_bone"``, ``"dls"``, ``"transpose"`` or ``"ccd"``.
    pole_world : (3,) float64, metres, world, optional
    tol_m : float, metres
    max_iterations : int, optional

    Returns
    -------
    IKResult with (n, 4) rotations.
    """
    if method not in _SOLVERS:
        raise InputError(f"IK: unknown method {method!r}; choose one of {METHODS}")
    return _SOLVERS[method](chain, rotations_xyzw, target_world, pole_world=pole_world, tol_m=tol_m, max_iterations=max_iterations)


def solve_limb(
    skeleton: Skeleton,
    root_translation_m,
    rotations_xyzw,
    chain_joint_indices,
    target_world,
    *,
    method: str = "two_bone",
    pole_world=None,
    tol_m: float = DEFAULT_TOL_M,
    max_iterations=None,
    joint_translations_m=None,
) -> IKResult:
    """Move a limb's end effector (e.g. an ankle) onto a world target in a full skeleton pose.

    Parameters
    ----------
    skeleton : Skeleton
    root_translation_m : (3,) float64, metres, world
    rotations_xyzw : (J, 4) float64, xyzw, local rotations of every joint (one frame)
    chain_joint_indices : sequence of int
        First rotating joint to end effector, parent -> child (hip, knee, ankle for a leg).
    target_world : (3,) float64, metres, world
    method : str
        One of :data:`METHODS` (``"two_bone"`` needs 3 indices).
    pole_world : (3,) float64, metres, world, optional
        Where the bend should face (e.g. a point in front of the knee).
    tol_m : float, metres
    max_iterations : int, optional
    joint_translations_m : (J, 3) float64, metres, optional
        Animated local translations, if the pose has them.

    Returns
    -------
    IKResult
        ``rotations_xyzw`` is the full (J, 4) array, equal to the input except for the chain's
        rotating joints (``chain_joint_indices[:-1]``); joints below the end effector keep their
        local rotations (so a foot turns with the shank: re-set its world orientation if needed).
    """
    chain, q = chain_from_skeleton(skeleton, root_translation_m, rotations_xyzw, chain_joint_indices, joint_translations_m=joint_translations_m)
    res = solve(chain, q, target_world, method=method, pole_world=pole_world, tol_m=tol_m, max_iterations=max_iterations)
    full = np.array(rotations_xyzw, dtype=np.float64, copy=True)
    full[list(chain_joint_indices[:-1])] = res.rotations_xyzw
    return IKResult(full, res.success, res.status, res.message, res.iterations, res.error_m, res.end_effector_world, res.method)
