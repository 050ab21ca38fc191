"""The default skeleton fitted to triangulated 3D keypoints by constrained optimisation (CasADi, IPOPT).

Model. The 21-joint default skeleton with its bone directions fixed and its bone lengths scaled
per group (:data:`BONE_GROUPS`; left and right share a scale, as do bones a keypoint layout cannot
tell apart, such as spine, chest and the clavicles' rise); the keypoints are fixed points of the
posed skeleton (:mod:`tracking.body.keypoint_layouts`). Per frame the unknowns are the root
translation and one rotation per joint: the root's as a small rotation after a per-frame base
orientation (from the hips and the shoulders' midpoint, so the root may face anywhere), every
other joint's relative to its parent; all as Cayley (Gibbs) vectors ``c`` with
``R = I + 2 ([c]x + [c]x^2) / (1 + c.c)``: rational, smooth, exact rotations up to 180 degrees.

Energy (metres^2):

- data: Cauchy-robust squared distances ``s^2 log(1 + d^2 / s^2)`` between each model keypoint
  and its triangulated point, ``d^2 = r^T W r``: W the point's triangulation information matrix,
  normalised (:func:`_point_weights`), so that a point is held where its views measured it and
  free where they did not (two nearly opposite cameras fix little along their common ray); or,
  without it, the identity weighted by the number of views and the detection confidence;
- smoothness: squared second differences (accelerations) over frames of the root's position and
  of every joint's rotation, weighted by (twice) the length of what the joint moves;
- priors: small rotations for joints the keypoints cannot see (clavicles, wrists, toes without
  foot keypoints); spine and chest bending alike, and little together (the pelvis's pitch, barely
  seen by the hips it carries, would otherwise trade with theirs); a weak minimal-rotation prior on
  every joint, which settles the twist a chain of positions leaves free, as a bone-direction
  transfer does.

Constraints (IPOPT bounds): joint limits on the Cayley vectors (``JOINT_LIMITS``: knees flex
backwards, with at most 11 degrees of hyperextension; spine and chest within 55 degrees, clavicles
within 40, the rest within 160), and
bone scales within 0.6-1.5 of the default 1.75 m skeleton's.

Bone lengths are estimated once per take from a subsample of its best-seen frames (poses and scales
solved together, no smoothness), then held fixed while the take is solved in overlapping windows
with smoothness. Frames with too few keypoints stay untracked (NaN) and split the take.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from capture.errors import InputError, ShapeError
from tracking.body.keypoint_layouts import KeypointLayout, layout_terms
from tracking.body.motion import Motion
from tracking.body.quaternion import matrix_to_quat
from tracking.body.skeleton import Skeleton, default_skeleton

__all__ = ["FitOptions", "KeypointFit", "fit_keypoints", "BONE_GROUPS", "JOINT_LIMITS"]

BONE_GROUPS: dict[str, tuple[str, ...]] = {
    "hips": ("l_hip", "r_hip"),
    "torso": ("spine", "chest", "l_clavicle", "r_clavicle"),
    "neck": ("neck", "head"),
    "shoulders": ("l_shoulder", "r_shoulder"),
    "upper_arm": ("l_elbow", "r_elbow"),
    "forearm": ("l_wrist", "r_wrist"),
    "thigh": ("l_knee", "r_knee"),
    "shank": ("l_ankle", "r_ankle"),
    "foot": ("l_toe", "r_toe"),
}
"""Scale groups: the joints whose rest offset (from their parent) one scale multiplies."""

_T160 = float(np.tan(np.radians(80.0)))  # Cayley |c| = tan(angle / 2)
JOINT_LIMITS: dict[str, tuple[tuple[float, float], tuple[float, float], tuple[float, float]]] = {
    "spine": ((-0.52, 0.52),) * 3,
    "chest": ((-0.52, 0.52),) * 3,
    "l_clavicle": ((-0.36, 0.36),) * 3,
    "r_clavicle": ((-0.36, 0.36),) * 3,
    "l_knee": ((-0.1, 3.0), (-0.6, 0.6), (-0.6, 0.6)),
    "r_knee": ((-0.1, 3.0), (-0.6, 0.6), (-0.6, 0.6)),
}
"""Bounds on the Cayley vector (x, y, z) of joints' rotations relative to their parent; others +-tan(80 deg)."""

_SEE_WEIGHT = {2: 0.6, 3: 0.85}
_ANCHOR_FRAMES = 5  # frames without hips or shoulders are fitted this close to one with them


@dataclass(frozen=True)
class FitOptions:
    """Settings of :func:`fit_keypoints` (defaults tuned on synthetic walks at 30 fps, 2 px noise).

    Attributes
    ----------
    robust_m : float
        Scale of the Cauchy data term (metres): residuals much larger count little.
    smooth : float
        Weight of the joint accelerations (per frame^2, against the data term).
    twist_prior, hidden_prior, spine_prior, bend_prior : float
        Weights of the minimal-rotation prior on every joint, of the rest prior on unseen joints,
        of spine and chest bending alike, and of the trunk's bend (spine and chest together) being
        small: the pelvis's pitch is barely seen by the hips it carries, and would otherwise trade
        with the spine's.
    window, overlap : int
        Frames per optimisation window and frames shared by consecutive windows.
    scale_frames : int
        Frames used to estimate the bone lengths.
    min_keypoints : int
        Fewest triangulated keypoints a frame needs to be fitted; both hips or both shoulders among
        them, or in a frame at most 5 frames away.
    max_residual_m : float
        A frame whose median keypoint residual after the fit exceeds this is untracked.
    max_iter : int
        IPOPT iterations per problem.
    """

    robust_m: float = 0.04
    smooth: float = 0.1
    smooth_order: int = 2
    twist_prior: float = 2e-4
    hidden_prior: float = 2e-2
    spine_prior: float = 1e-2
    bend_prior: float = 2e-3
    window: int = 80
    overlap: int = 16
    scale_frames: int = 16
    min_keypoints: int = 6
    max_residual_m: float = 0.06
    max_iter: int = 200


@dataclass(frozen=True, eq=False)
class KeypointFit:
    """Result of :func:`fit_keypoints`.

    Attributes
    ----------
    motion : Motion
        On the fitted skeleton (the default skeleton's joints with estimated bone lengths); NaN in
        untracked frames.
    tracked : (F,) bool
    confidence : (F,) float64 in [0, 1]
        Fraction of the layout's keypoints used, times ``exp(-median residual / 3 cm)``.
    residual_m : (F, K) float64, metres
        Distance from each triangulated keypoint to the fitted model's (NaN where none).
    scales : dict group -> float or None
        Bone-length scales (1 = the default 1.75 m skeleton); None when no frame could be fitted.
    info : dict
        Timings, iterations, per-keypoint mean residual vectors in the body frame (the layout's
        bias against this skeleton), solver status per window.
    """

    motion: Motion
    tracked: np.ndarray
    confidence: np.ndarray
    residual_m: np.ndarray
    scales: dict
    info: dict


# ----------------------------------------------------------------------------- model (CasADi)


def _cayley(ca, c):
    x, y, z = c[0], c[1], c[2]
    K = ca.vertcat(ca.horzcat(0, -z, y), ca.horzcat(z, 0, -x), ca.horzcat(-y, x, 0))
    return ca.SX.eye(3) + 2.0 * (K + K @ K) / (1.0 + x * x + y * y + z * z)


def _cayley_np(c):
    c = np.asarray(c, dtype=np.float64)
    x, y, z = c[..., 0], c[..., 1], c[..., 2]
    zero = np.zeros_like(x)
    K = np.stack([np.stack([zero, -z, y], -1), np.stack([z, zero, -x], -1), np.stack([-y, x, zero], -1)], -2)
    n = 1.0 + x * x + y * y + z * z
    return np.eye(3) + 2.0 * (K + K @ K) / n[..., None, None]


class _Model:
    """Symbolic forward kinematics and keypoints of one frame, and the index bookkeeping."""

    def __init__(self, skeleton: Skeleton, layout: KeypointLayout):
        import casadi as ca

        self.ca = ca
        self.sk = skeleton
        self.layout = layout
        J = skeleton.n_joints
        self.J, self.K = J, layout.n_keypoints
        self.groups = list(BONE_GROUPS)
        self.group_of = np.full(J, -1)
        for g, names in enumerate(BONE_GROUPS.values()):
            for n in names:
                self.group_of[skeleton.index(n)] = g
        self.nx = 3 + 3 * J  # root translation, Cayley vectors (root's relative to its base)
        x = ca.SX.sym("x", self.nx)
        base = ca.SX.sym("base", 9)  # root base rotation, row-major
        s = ca.SX.sym("s", len(self.groups))
        Rl = [_cayley(ca, x[3 + 3 * j: 6 + 3 * j]) for j in range(J)]
        Rb = ca.reshape(base, 3, 3).T
        Rw, pw = [None] * J, [None] * J
        rest = skeleton.rest_offsets_m
        for j in range(J):
            p = skeleton.parents[j]
            if p < 0:
                Rw[j] = Rb @ Rl[j]
                pw[j] = x[0:3]
            else:
                off = ca.DM(rest[j]) * s[self.group_of[j]]
                Rw[j] = Rw[p] @ Rl[j]
                pw[j] = pw[p] + Rw[p] @ off
        jt, wt, offsets = layout_terms(layout, skeleton)
        leg = [skeleton.index(n) for n in ("l_knee", "l_ankle")]
        lk, la = (float(np.linalg.norm(rest[i])) for i in leg)
        s_all = (lk * s[self.group_of[leg[0]]] + la * s[self.group_of[leg[1]]]) / (lk + la)
        kps = []
        for k in range(self.K):
            acc = 0
            for i in range(2):
                if wt[k, i] == 0:
                    continue
                j = int(jt[k, i])
                acc = acc + wt[k, i] * (pw[j] + Rw[j] @ (ca.DM(offsets[k, i]) * s_all))
            kps.append(acc)
        self.f = ca.Function("frame", [x, base, s], [ca.horzcat(*kps), ca.horzcat(*pw)], ["x", "base", "s"], ["kp", "joints"])
        lo = np.full(self.nx, -_T160)
        hi = np.full(self.nx, _T160)
        lo[:3], hi[:3] = -1e3, 1e3
        for name, lim in JOINT_LIMITS.items():
            j = skeleton.index(name)
            for a in range(3):
                lo[3 + 3 * j + a], hi[3 + 3 * j + a] = lim[a]
        self.lo, self.hi = lo, hi
        # a joint's rotation is seen when a keypoint rides on a joint below it, or on an offset from it;
        # the clavicles' is not told apart from the chest's by any layout
        below = [set() for _ in range(J)]
        for j in range(J - 1, 0, -1):
            below[skeleton.parents[j]] |= below[j] | {j}
        terms = [(int(j), bool(np.any(o != 0))) for k in range(self.K) for j, w, o in zip(jt[k], wt[k], offsets[k]) if w > 0]
        seen = [any(i in below[j] or (i == j and off) for i, off in terms) for j in range(J)]
        self.hidden = np.array([not seen[j] or skeleton.joint_names[j] in ("l_clavicle", "r_clavicle") for j in range(J)])
        self.hidden[0] = False

    def numeric(self, X, base, scales):
        """(F, nx), (F, 3, 3), (G,) -> keypoints (F, K, 3), joints (F, J, 3)."""
        F = X.shape[0]
        fm = self.f.map(F)
        kp, jp = fm(X.T, base.reshape(F, 9).T, np.repeat(np.asarray(scales)[:, None], F, axis=1))
        kp = np.asarray(kp).reshape(3, F, self.K)  # columns are frame-major blocks of K
        jp = np.asarray(jp).reshape(3, F, self.J)
        return np.moveaxis(kp, 0, -1), np.moveaxis(jp, 0, -1)


# ----------------------------------------------------------------------------- initialisation


def _unit(v):
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return v / n


def _base_orientations(points, layout: KeypointLayout, usable):
    """Per-frame body orientation (F, 3, 3) from hips (left-right) and hips-to-shoulders (up);
    frames without them take their nearest neighbour's. Columns: body X (left), Y (up), Z (front)."""
    def get(name):
        return points[:, layout.index(name)] if name in layout.names else np.full(points.shape[::2], np.nan)

    def first(*names):
        return get(next(n for n in names if n in layout.names))

    lh, rh = first("LHip", "left_hip"), first("RHip", "right_hip")
    ls, rs = first("LShoulder", "left_shoulder"), first("RShoulder", "right_shoulder")
    xh, xs = _unit(lh - rh), _unit(ls - rs)
    x = np.where(np.isfinite(xh).all(-1, keepdims=True), xh, xs)
    up = _unit(0.5 * (ls + rs) - 0.5 * (lh + rh))
    up = np.where(np.isfinite(up).all(-1, keepdims=True), up, np.array([0.0, 1.0, 0.0]))
    y = _unit(up - np.sum(up * x, -1, keepdims=True) * x)
    z = np.cross(x, y)
    R = np.stack([x, y, z], axis=-1)
    ok = np.isfinite(R).all(axis=(1, 2)) & usable
    F = len(R)
    if not ok.any():
        return None
    idx = np.flatnonzero(ok)
    near = idx[np.abs(np.arange(F)[:, None] - idx[None]).argmin(axis=1)]
    return R[near]


# ----------------------------------------------------------------------------- problems


_UPPER = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


def _point_weights(have, n_views, confidence, information):
    """(F, K, 6) upper triangles of each point's 3 x 3 weight in the data term.

    With the triangulation's information matrices: each divided by the median isotropic
    information of the points seen three or more times, so a typical well-seen point weighs about
    the identity and a point two nearly opposite cameras saw barely counts along their common ray.
    Without: the identity times a weight for the number of views (2: 0.6, 3: 0.85, 4+: 1) and the
    detection confidence.
    """
    F, K = have.shape
    if information is None:
        n = np.asarray(n_views)
        w = np.select([n >= 4, n == 3, n == 2], [1.0, _SEE_WEIGHT[3], _SEE_WEIGHT[2]], 0.0)
        w = np.where(have, w * np.clip(np.nan_to_num(confidence), 0.0, 1.0), 0.0)
        M = w[..., None, None] * np.eye(3)
    else:
        M = np.nan_to_num(np.asarray(information, dtype=np.float64).reshape(F, K, 3, 3))
        iso = np.trace(M, axis1=-2, axis2=-1) / 3.0
        ref = iso[have & (np.asarray(n_views) >= 3)]
        ref = ref if ref.size else iso[have]
        M = np.where(have[..., None, None], M / max(float(np.median(ref)) if ref.size else 1.0, 1e-12), 0.0)
    return np.stack([M[..., a, b] for a, b in _UPPER], axis=-1)


_SOLVERS: dict = {}
_MODELS: dict = {}
_CACHE_SIZE = 16  # solvers kept (a take needs two: bone lengths and windows)


def _model(skeleton: Skeleton, layout: KeypointLayout) -> _Model:
    """The symbolic model of a skeleton and layout, built once per process."""
    key = (layout.name, layout.names, skeleton.joint_names, skeleton.parents, skeleton.rest_offsets_m.tobytes())
    if key not in _MODELS:
        if len(_MODELS) >= _CACHE_SIZE:
            _MODELS.clear()
            _SOLVERS.clear()
        _MODELS[key] = _Model(skeleton, layout)
    return _MODELS[key]
_IPOPT_EXTRA: dict = {}
# AMD ordering: on the block-banded KKT systems of a window (a dense block per frame, frames coupled
# by the smoothness band) it runs 3-4x faster than MUMPS's automatic choice; a small initial barrier
# suits a start near the solution, and the adaptive barrier update takes fewer iterations on
# bone-direction-transferred motions (2026-12-22: walk4 30, bvh4 02_01 34 instead of 53; results
# as with tol 1e-8)
_IPOPT = {"print_level": 0, "sb": "yes", "tol": 1e-5, "acceptable_tol": 1e-4, "mu_init": 1e-4, "mu_strategy": "adaptive",
          "mumps_pivot_order": 0}


def _frame_functions(model: _Model, opts: FitOptions, free_scales: bool):
    """SX functions of one frame: its data and prior energy, and that energy's Hessian with respect
    to the frame's pose, and the bone scales when they are free (``y = [x; s]``, dense)."""
    ca = model.ca
    K, G = model.K, len(model.groups)
    x = ca.SX.sym("x", model.nx)
    base = ca.SX.sym("base", 9)
    s = ca.SX.sym("s", G)
    P = ca.SX.sym("P", 3, K)
    W = ca.SX.sym("W", 6, K)  # per keypoint the upper triangle of its 3 x 3 weight: xx xy xz yy yz zz
    kp, _ = model.f(x, base, s)
    r = kp - P
    d2 = (W[0, :] * r[0, :] ** 2 + W[3, :] * r[1, :] ** 2 + W[5, :] * r[2, :] ** 2
          + 2 * (W[1, :] * r[0, :] * r[1, :] + W[2, :] * r[0, :] * r[2, :] + W[4, :] * r[1, :] * r[2, :]))
    r2 = opts.robust_m ** 2
    cost = ca.sum2(r2 * ca.log(1 + d2 / r2))
    rot = x[3:]
    cost += opts.twist_prior * ca.sumsqr(rot)
    hid = [3 * j + a for j in np.flatnonzero(model.hidden) for a in range(3)]
    if hid:
        cost += opts.hidden_prior * ca.sumsqr(rot[hid])
    sp, ch = model.sk.index("spine"), model.sk.index("chest")
    a, b = rot[3 * sp: 3 * sp + 3], rot[3 * ch: 3 * ch + 3]
    cost += opts.spine_prior * ca.sumsqr(a - b) + opts.bend_prior * ca.sumsqr(a + b)
    y = ca.vertcat(x, s) if free_scales else x
    H = ca.densify(ca.hessian(cost, y)[0])
    args = [x, base, s, P, W]
    return ca.Function("frame_cost", args, [cost]), ca.Function("frame_hess", args, [H])


def _smooth_weights(model: _Model) -> np.ndarray:
    """(nx,) weight of each pose variable's acceleration: 1 for the root's translation (metres) and
    (2 x the rest extent of what a rotation moves)^2 for the Cayley vectors -- a Cayley step dc
    turns a bone of length L by about 2 L |dc|."""
    sk = model.sk
    P = sk.rest_positions_m()
    ext = np.zeros(sk.n_joints)
    for j in range(sk.n_joints - 1, 0, -1):
        p = sk.parents[j]
        ext[p] = max(ext[p], np.linalg.norm(P[j] - P[p]) + ext[j])
    return np.concatenate([np.ones(3), np.repeat((2.0 * np.minimum(ext, 0.6)) ** 2, 3)])


def _difference_matrix(F: int, order: int) -> np.ndarray:
    """(F - order, F) finite differences of the given order (2: accelerations, 3: jerks)."""
    coef = {1: (-1.0, 1.0), 2: (1.0, -2.0, 1.0), 3: (-1.0, 3.0, -3.0, 1.0)}[order]
    D = np.zeros((max(F - order, 0), F))
    for i in range(F - order):
        D[i, i: i + order + 1] = coef
    return D


def _smooth_hessian(ca, weights: np.ndarray, D: np.ndarray, n_extra: int):
    """Sparse Hessian (DM) of sum_v w_v |D x[v, :]|^2 over z = (vec(X), extras), X (nx, F)."""
    nx = len(weights)
    F = D.shape[1]
    A = 2.0 * D.T @ D  # (F, F), banded
    fi, gi = np.nonzero(A)
    rows = (fi[:, None] * nx + np.arange(nx)[None]).ravel()
    cols = (gi[:, None] * nx + np.arange(nx)[None]).ravel()
    vals = (A[fi, gi][:, None] * weights[None]).ravel()
    n = nx * F + n_extra
    return ca.DM.triplet(rows.tolist(), cols.tolist(), ca.DM(vals.tolist()), n, n)


def _solver(model: _Model, opts: FitOptions, F: int, free_scales: bool, smooth: bool):
    """An IPOPT solver for F frames (points, weights, bases and fixed scales as parameters), cached.

    The energy is a sum of per-frame terms plus quadratic smoothness, so its Hessian is assembled
    from the per-frame Hessians (block diagonal, with the bone scales' rows and columns when they
    are free) and a constant banded matrix: far cheaper to build and evaluate than differentiating
    the whole window's graph.
    """
    key = (id(model), opts, F, free_scales, smooth)
    if key in _SOLVERS:
        return _SOLVERS[key]
    if len(_SOLVERS) >= _CACHE_SIZE:
        _SOLVERS.clear()
    ca = model.ca
    K, G, nx = model.K, len(model.groups), model.nx
    nz = nx * F + (G if free_scales else 0)
    z = ca.MX.sym("z", nz)
    X = ca.reshape(z[: nx * F], nx, F)
    Pp = ca.MX.sym("P", 3, K * F)
    Wp = ca.MX.sym("W", 6, K * F)
    Bp = ca.MX.sym("base", 9, F)
    Sp = ca.MX.sym("s", G)
    S = z[nx * F:] if free_scales else Sp
    fcost, fhess = _frame_functions(model, opts, free_scales)
    args = (X, Bp, ca.repmat(S, 1, F), Pp, Wp)  # map() takes frames side by side
    cost = ca.sum2(fcost.map(F)(*args))
    Hs = None
    if smooth and F > opts.smooth_order:
        w = opts.smooth * _smooth_weights(model)
        D = _difference_matrix(F, opts.smooth_order)
        dX = X @ ca.DM(D.T)  # (nx, F - order): finite differences of every pose variable over frames
        cost += ca.sum1(ca.sum2(dX ** 2 * ca.repmat(ca.DM(w), 1, D.shape[0])))
        Hs = _smooth_hessian(ca, w, D, nz - nx * F)
    if free_scales:
        # groups no keypoint pair measures follow the measured ones (anthropometric proportions)
        M = np.eye(G) - 1.0 / G
        cost += 1e-3 * ca.sumsqr(ca.DM(M) @ S)
    p = ca.vertcat(ca.vec(Pp), ca.vec(Wp), ca.vec(Bp), Sp)
    # the Hessian of the Lagrangian, assembled
    Hf = ca.horzsplit(fhess.map(F)(*args), nx + (G if free_scales else 0))  # F blocks, (nx [+ G])^2
    xx = ca.diagcat(*[h[:nx, :nx] for h in Hf])
    if free_scales:
        xs = ca.vertcat(*[h[:nx, nx:] for h in Hf])
        ss = sum(h[nx:, nx:] for h in Hf) + 2e-3 * ca.DM(M.T @ M)
        H = ca.blockcat([[xx, xs], [xs.T, ss]])
    else:
        H = xx
    if Hs is not None:
        H = H + Hs
    lam_f = ca.MX.sym("lam_f")
    lam_g = ca.MX.sym("lam_g", 0, 1)
    hess = ca.Function("fit_hess_lag", [z, p, lam_f, lam_g], [ca.triu(lam_f * H)], ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])
    solver = ca.nlpsol("fit", "ipopt", {"x": z, "f": cost, "p": p},
                       {"ipopt": {**_IPOPT, "max_iter": opts.max_iter, **_IPOPT_EXTRA}, "print_time": False,
                        "hess_lag": hess})
    _SOLVERS[key] = solver
    return solver


def _solve(model: _Model, opts: FitOptions, points, weights, base, x0, *, scales=None, smooth=True):
    """One IPOPT problem over frames (F, K, 3) points; scales fixed (given) or estimated (None).

    Returns X (F, nx), scales (G,), stats dict.
    """
    F, K = points.shape[:2]
    G = len(model.groups)
    free = scales is None
    solver = _solver(model, opts, F, free, smooth)
    P = np.nan_to_num(points).reshape(F * K, 3).T
    Wt = weights.reshape(F * K, 6).T
    B = base.reshape(F, 9).T
    p = np.concatenate([P.ravel(order="F"), Wt.ravel(order="F"), B.ravel(order="F"), np.ones(G) if free else np.asarray(scales)])
    lbx = np.tile(model.lo, F)
    ubx = np.tile(model.hi, F)
    z0 = x0.reshape(-1)
    if free:
        lbx = np.concatenate([lbx, np.full(G, 0.6)])
        ubx = np.concatenate([ubx, np.full(G, 1.5)])
        z0 = np.concatenate([z0, np.ones(G)])
    sol = solver(x0=np.clip(z0, lbx, ubx), lbx=lbx, ubx=ubx, p=p)
    st = solver.stats()
    zs = np.asarray(sol["x"]).ravel()
    timing = {k: round(v, 3) for k, v in st.items() if k.startswith("t_wall") and isinstance(v, float) and v > 0.001}
    return zs[: model.nx * F].reshape(F, model.nx), (zs[model.nx * F:] if free else np.asarray(scales)), {
        "status": st.get("return_status"), "iterations": st.get("iter_count"), **timing}


def _initial_x(model: _Model, points, base, scales):
    """Per-frame start: root at the hips' midpoint minus the pelvis-to-hips offset, T-pose otherwise."""
    F = points.shape[0]
    X0 = np.zeros((F, model.nx))
    lay = model.layout
    names = [n for n in ("MidHip",) if n in lay.names]
    if names:
        mid = points[:, lay.index("MidHip")]
    else:
        lh = points[:, lay.index("LHip" if "LHip" in lay.names else "left_hip")]
        rh = points[:, lay.index("RHip" if "RHip" in lay.names else "right_hip")]
        mid = 0.5 * (lh + rh)
    sk = model.sk
    hip_off = 0.5 * (sk.rest_offsets_m[sk.index("l_hip")] + sk.rest_offsets_m[sk.index("r_hip")]) * scales[model.groups.index("hips")]
    root = mid - np.einsum("fij,j->fi", base, hip_off)
    fallback = np.nanmean(points, axis=1)
    root = np.where(np.isfinite(root), root, fallback)
    finite = np.isfinite(root).all(axis=1)
    if finite.any() and not finite.all():
        idx = np.flatnonzero(finite)
        root = root[idx[np.abs(np.arange(F)[:, None] - idx[None]).argmin(axis=1)]]
    X0[:, :3] = np.nan_to_num(root)
    # arms hanging down rather than in a T: a start nearer to every walking pose
    for side, sign in (("l", -1.0), ("r", 1.0)):
        j = sk.index(f"{side}_shoulder")
        X0[:, 3 + 3 * j + 2] = sign * np.tan(np.radians(75.0) / 2)
    return X0


def fit_keypoints(points_world, n_views, confidence, layout: KeypointLayout, *, fps: float, information=None,
                  skeleton: Skeleton | None = None, options: FitOptions | None = None, progress=None) -> KeypointFit:
    """Fit the default skeleton to triangulated keypoints of a take.

    Parameters
    ----------
    points_world : (F, K, 3) float64, metres, world (Y up); NaN where not triangulated
    n_views : (F, K) int, inlier views behind each point (0 where none)
    confidence : (F, K) float64, mean detection confidence of those views, in [0, 1]
    layout : KeypointLayout
        What the K keypoints are.
    fps : float
        Frames per second of the output motion.
    information : (F, K, 3, 3) float64, optional
        Each point's information matrix from the triangulation (pixels^2 per metre^2,
        :attr:`tracking.body.triangulate.Triangulation.information`): the data term then weighs
        each point's error by it (a Mahalanobis distance, normalised), instead of isotropically.
    skeleton : Skeleton, optional
        Structure and rest proportions (default: ``default_skeleton()``); bone lengths are
        estimated from it by group scales.
    options : FitOptions, optional
    progress : callable, optional
        ``progress(done_frames, total_frames)`` after each window.

    Returns
    -------
    KeypointFit
    """
    t_start = time.perf_counter()
    opts = FitOptions() if options is None else options
    sk = default_skeleton() if skeleton is None else skeleton
    pts = np.asarray(points_world, dtype=np.float64)
    if pts.ndim != 3 or pts.shape[1:] != (layout.n_keypoints, 3):
        raise ShapeError(f"fit_keypoints: points_world must be (F, {layout.n_keypoints}, 3) for {layout.name}, got {pts.shape}")
    F, K = pts.shape[:2]
    nv = np.asarray(n_views).reshape(F, K)
    conf = np.asarray(confidence, dtype=np.float64).reshape(F, K)
    if not np.isfinite(fps) or fps <= 0:
        raise InputError(f"fit_keypoints: fps must be positive, got {fps}")
    model = _model(sk, layout)
    have = np.isfinite(pts).all(-1) & (nv >= 2)
    wts = _point_weights(have, nv, conf, information)
    # a frame is fitted when it has enough keypoints, hips or shoulders among them
    anchors = [layout.index(n) for n in ("LHip", "RHip", "LShoulder", "RShoulder", "left_hip", "right_hip",
                                          "left_shoulder", "right_shoulder") if n in layout.names]
    pairs_ok = (have[:, anchors[0]] & have[:, anchors[1]]) | (have[:, anchors[2]] & have[:, anchors[3]])
    enough = have.sum(axis=1) >= opts.min_keypoints
    anchored = np.flatnonzero(enough & pairs_ok)
    # a frame without both hips or both shoulders is fitted when a frame with them is near: its
    # orientation then starts from that frame's and the smoothness carries it
    near = np.abs(np.arange(F)[:, None] - anchored[None]).min(axis=1) if anchored.size else np.full(F, F)
    usable = enough & (near <= _ANCHOR_FRAMES)
    info: dict = {"frames": F, "usable_frames": int(usable.sum()), "windows": []}
    nan_motion = Motion(sk, fps, np.full((F, 3), np.nan), np.full((F, sk.n_joints, 4), np.nan))
    if usable.sum() == 0:
        info["reason"] = f"no frame has {opts.min_keypoints} triangulated keypoints with both hips or both shoulders"
        return KeypointFit(nan_motion, np.zeros(F, bool), np.zeros(F), np.full((F, K), np.nan),
                           {g: None for g in model.groups}, info)
    base = _base_orientations(pts, layout, enough & pairs_ok)
    # 1. bone lengths from the best-seen frames (spread over the take)
    t0 = time.perf_counter()
    cand = np.flatnonzero(usable)
    order = cand[np.argsort(-have[cand].sum(axis=1), kind="stable")]
    n_s = min(opts.scale_frames, len(cand))
    top = order[: max(n_s * 3, n_s)]
    pick = np.sort(top[np.linspace(0, len(top) - 1, n_s).round().astype(int)]) if len(top) > n_s else np.sort(top)
    ones = np.ones(len(model.groups))
    X0 = _initial_x(model, pts[pick], base[pick], ones)
    Xs, scales, st = _solve(model, opts, pts[pick], wts[pick], base[pick], X0, scales=None, smooth=False)
    info["scale_solve"] = {**st, "frames": pick.tolist(), "seconds": round(time.perf_counter() - t0, 3)}
    # 2. poses, in windows over runs of usable frames, bone lengths fixed
    X = np.full((F, model.nx), np.nan)
    runs = np.split(cand, np.flatnonzero(np.diff(cand) > 1) + 1)
    done = 0
    for run in runs:
        starts = list(range(0, max(1, len(run) - opts.overlap), max(1, opts.window - opts.overlap)))
        for wi, s0 in enumerate(starts):
            fr = run[s0: s0 + opts.window]
            t0 = time.perf_counter()
            x0 = _initial_x(model, pts[fr], base[fr], scales)
            near = pick[np.abs(fr[:, None] - pick[None]).argmin(axis=1)]
            x0[:, 3:] = Xs[np.searchsorted(pick, near), 3:]
            prev = X[fr] if wi else None
            if prev is not None:  # overlap: start from the previous window's solution
                have_prev = np.isfinite(prev).all(axis=1)
                x0[have_prev] = prev[have_prev]
            Xw, _, st = _solve(model, opts, pts[fr], wts[fr], base[fr], x0, scales=scales)
            keep = fr if wi == 0 else fr[opts.overlap // 2:]
            X[keep] = Xw[np.searchsorted(fr, keep)]
            info["windows"].append({**st, "frames": [int(fr[0]), int(fr[-1])], "seconds": round(time.perf_counter() - t0, 3)})
            done += len(keep) if wi else len(fr)
            if progress is not None:
                progress(min(done, len(cand)), len(cand))
    # 3. the motion, residuals, tracked and confidence
    ok = np.isfinite(X).all(axis=1)
    kp, jp = model.numeric(np.nan_to_num(X), base, scales)
    res = np.where(have, np.linalg.norm(kp - np.nan_to_num(pts), axis=-1), np.nan)
    med = np.full(F, np.nan)
    rows = have.any(axis=1)
    med[rows] = np.nanmedian(np.where(have[rows], res[rows], np.nan), axis=1)
    tracked = ok & usable & (np.nan_to_num(med, nan=np.inf) <= opts.max_residual_m)
    confidence_f = np.where(tracked, have.sum(axis=1) / K * np.exp(-np.nan_to_num(med) / 0.03), 0.0)
    Rl = _cayley_np(np.nan_to_num(X[:, 3:]).reshape(F, sk.n_joints, 3))
    Rl[:, 0] = base @ Rl[:, 0]
    quat = matrix_to_quat(Rl)
    root = X[:, :3].copy()
    quat[~tracked] = np.nan
    root[~tracked] = np.nan
    fitted_sk = sk.replace(rest_offsets_m=_scaled_offsets(sk, model, scales))
    motion = Motion(fitted_sk, fps, root, quat)
    # the layout's mean residual per keypoint in the body (base) frame: its bias against this skeleton
    diff = np.einsum("fji,fkj->fki", base, np.nan_to_num(pts) - kp)
    mask = have & tracked[:, None]
    with np.errstate(invalid="ignore"):
        bias = np.array([diff[mask[:, k], k].mean(axis=0) if mask[:, k].any() else np.full(3, np.nan) for k in range(K)])
    # JSON-ready: a keypoint never seen in a tracked frame has no bias (None)
    info["keypoint_bias_m"] = {n: ([round(float(v), 4) for v in b] if np.isfinite(b).all() else None)
                               for n, b in zip(layout.names, bias)}
    info["seconds"] = round(time.perf_counter() - t_start, 3)
    return KeypointFit(motion, tracked, confidence_f, np.where(tracked[:, None], res, np.nan),
                       {g: float(v) for g, v in zip(model.groups, scales)}, info)


def _scaled_offsets(sk: Skeleton, model: _Model, scales) -> np.ndarray:
    off = sk.rest_offsets_m.copy()
    for j in range(1, sk.n_joints):
        off[j] = off[j] * scales[model.group_of[j]]
    return off
