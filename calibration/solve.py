"""Joint multi-camera calibration: OpenCV seeds, then one mrcal solve with outlier rejection.

Stationary cameras watch a moving board. Frame index ``f`` means the same instant in every
camera, so all the cameras that saw the board in frame ``f`` share one board pose.

1. **Seeds, per camera.** ``cv2.calibrateCamera`` (k1, k2, p1, p2) on the camera's own views gives
   the intrinsics and each view's board pose ``rt_cam_board``.
2. **Camera graph.** Two cameras are linked by the frames they both saw. For each link, every
   shared frame gives an estimate ``rt_a_b = rt_a_board rt_board_b``; their consensus (the
   estimate with the most others within 5 degrees and 10 % of the distance, then the mean of
   those) is the link's relative pose. A maximum spanning tree (links weighted by the number of
   shared frames) rooted at camera 0 chains every camera to camera 0, so cameras that never see
   the board together with camera 0 are fine as long as a chain of shared frames reaches them. A
   camera outside camera 0's tree is a :class:`~capture.errors.CalibrationError` naming it.
3. **Symmetric chessboards.** A chessboard whose labelling cannot be fixed from the image (see
   :mod:`calibration.detect`: ``cols + rows`` even, or a square grid) may be labelled turned by
   180 (or 90) degrees in one camera and not in another. Every labelling is tried for every
   shared observation; the one consistent with the camera graph is kept.
4. **mrcal.** One ``mrcal.optimize`` over all cameras, staged as in mrcal's own tests: board poses
   and extrinsics only, then with the intrinsics core (fx, fy, cx, cy), then everything (all lens
   terms and the board's flex, ``calobject_warp``) with mrcal's outlier rejection. mrcal's
   reference frame is camera 0.

Residuals are ``projected - observed`` in pixels. Two RMS conventions are reported:
``rms_px`` = sqrt(mean over kept corners of dx^2 + dy^2) (OpenCV's ``calibrateCamera`` figure) and
``rms_px_per_axis`` = sqrt(mean over kept corners and both axes of d^2) = ``rms_px / sqrt(2)``
(mrcal's ``rms_reproj_error__pixels``).
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import mrcal
import numpy as np

from capture.errors import CalibrationError, InputError
from calibration.board import BoardSpec, parse_board_spec
from calibration.camera import LENS_MODELS
from calibration.detect import CameraDetections
from calibration.rotation import compose_rt, invert_rt, matrix_to_rodrigues, rodrigues_to_matrix

__all__ = [
    "Solution",
    "solve",
    "mrcal_lensmodel",
    "seed_camera",
    "camera_graph",
    "board_symmetries",
    "MAX_RMS_PX",
    "MAX_OUTLIER_FRACTION",
    "MIN_VIEWS",
]

MIN_VIEWS = 3
"""A camera needs the board in at least this many frames (its intrinsics come from its own views)."""

MAX_RMS_PX = 5.0
"""Per-camera RMS (px, OpenCV's convention) above which the solve is rejected as a board mismatch."""

MAX_OUTLIER_FRACTION = 0.3
"""Fraction of a camera's corners rejected as outliers above which the solve is rejected."""

SPLINED_DEFAULT = "LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx=16_Ny=12_fov_x_deg={fov:.0f}"


def mrcal_lensmodel(model: str) -> str:
    """mrcal's lens model name for ``model`` (``opencv8`` -> ``LENSMODEL_OPENCV8``).

    ``splined`` and full mrcal names (``LENSMODEL_...``) are accepted too; ``splined`` is returned
    as a template completed by :func:`solve` from the seeded field of view.
    """
    if model in LENS_MODELS:
        return f"LENSMODEL_{model.upper()}"
    if model == "splined":
        return SPLINED_DEFAULT
    if isinstance(model, str) and model.startswith("LENSMODEL_"):
        try:
            mrcal.lensmodel_num_params(model)
        except Exception:  # noqa: BLE001 - mrcal raises a bare Exception for unknown names
            raise InputError(f"model: mrcal does not know the lens model {model!r}") from None
        return model
    raise InputError(f"model: unknown lens model {model!r}; use one of {', '.join(LENS_MODELS)} or splined")


# -- small geometry helpers ----------------------------------------------------------------------


def _rot_angle_deg(rt_a, rt_b) -> float:
    Ra, Rb = rodrigues_to_matrix(rt_a[:3]), rodrigues_to_matrix(rt_b[:3])
    c = (np.trace(Ra @ Rb.T) - 1.0) / 2.0
    return math.degrees(math.acos(float(np.clip(c, -1.0, 1.0))))


def _mean_rt(rts: np.ndarray) -> np.ndarray:
    """Mean of rigid transforms: chordal mean rotation, mean translation."""
    Rs = rodrigues_to_matrix(rts[:, :3])
    U, _, Vt = np.linalg.svd(Rs.sum(axis=0))
    R = U @ Vt
    if np.linalg.det(R) < 0:
        U[:, -1] *= -1
        R = U @ Vt
    return np.r_[matrix_to_rodrigues(R), rts[:, 3:].mean(axis=0)]


def _consensus(cands: np.ndarray, max_deg: float = 5.0, max_rel: float = 0.1, n_expected: int | None = None) -> tuple[np.ndarray, int]:
    """Consensus of candidate transforms (M, 6): (mean of the best-supported cluster, its size).

    Two candidates agree when within ``max_deg`` degrees and ``max_rel`` times the median
    translation length. When the best cluster holds fewer than a third of ``n_expected``
    (default M) candidates, the tolerances are doubled (up to three times): weak seeds scatter.
    """
    M = len(cands)
    scale = max(float(np.median(np.linalg.norm(cands[:, 3:], axis=1))), 1e-9)
    Rs = rodrigues_to_matrix(cands[:, :3])
    cos = (np.einsum("aij,bij->ab", Rs, Rs) - 1.0) / 2.0  # trace(Ra Rb^T)
    ang = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    dt = np.linalg.norm(cands[:, None, 3:] - cands[None, :, 3:], axis=-1) / scale
    want = (n_expected if n_expected is not None else M) / 3.0
    for _ in range(4):
        close = (ang < max_deg) & (dt < max_rel)
        support = close.sum(axis=1)
        if support.max() >= want:
            break
        max_deg, max_rel = 2 * max_deg, 2 * max_rel
    cost = (ang / max_deg + dt / max_rel).sum(axis=1)
    best = max(range(M), key=lambda i: (support[i], -cost[i]))
    members = np.nonzero(close[best])[0]
    return _mean_rt(cands[members]), int(len(members))


def _pose_distance(rt_a, rt_b, scale: float) -> float:
    return _rot_angle_deg(rt_a, rt_b) / 5.0 + float(np.linalg.norm(rt_a[3:] - rt_b[3:])) / max(scale, 1e-9) / 0.1


def board_symmetries(board: BoardSpec) -> list[np.ndarray]:
    """Relabellings of a chessboard that the detector cannot tell apart.

    Returns
    -------
    perms : list of (N,) int arrays
        ``perm[0]`` is the identity. Relabelling corners by symmetry ``s`` is
        ``fixed[perm[k]] = corners[k]``. A board that :func:`calibration.detect.canonical_chessboard`
        orients fully (``cols + rows`` odd, not square) and any ChArUco board has only the identity;
        other chessboards add the 180-degree turn, square ones the 90 and 270-degree turns too.
    """
    N = board.n_corners
    ident = np.arange(N)
    C, R = board.pattern_size
    if board.kind != "chessboard" or ((C + R) % 2 == 1 and C != R):
        return [ident]
    g = ident.reshape(R, C)
    perms = [ident, g[::-1, ::-1].reshape(-1)]
    if C == R:
        perms += [np.rot90(g, 1).reshape(-1), np.rot90(g, -1).reshape(-1)]
    return perms


# -- seeds -------------------------------------------------------------------------------------------


def seed_camera(cam: CameraDetections, board: BoardSpec) -> tuple[np.ndarray, np.ndarray, dict[int, np.ndarray], float]:
    """OpenCV seed of one camera from its own views.

    Parameters
    ----------
    cam : CameraDetections
    board : BoardSpec

    Returns
    -------
    K : (3, 3) float64, pixels
    dist : (4,) float64, k1, k2, p1, p2
    rt_cam_board : dict frame -> (6,) float64 (radians, board units = metres)
    rms_px : float, OpenCV's RMS of the seed (px, per corner)

    Raises
    ------
    CalibrationError
        Too few views, or OpenCV failed.
    """
    if len(cam.detections) < MIN_VIEWS:
        raise CalibrationError(
            f"camera {cam.name!r}: the board was found in only {len(cam.detections)} of {cam.n_images} images/frames "
            f"({cam.source}); at least {MIN_VIEWS} views at different angles are needed to calibrate it"
        )
    obj = board.object_points()
    ops, ips = [], []
    for d in cam.detections:
        m = d.found
        ops.append(obj[m].astype(np.float32))
        ips.append(d.corners[m].astype(np.float32))
    w, h = cam.image_size
    flags = cv2.CALIB_FIX_K3
    try:
        rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(ops, ips, (w, h), None, None, flags=flags)
    except cv2.error as e:
        raise CalibrationError(f"camera {cam.name!r}: OpenCV could not seed the calibration ({str(e).strip().splitlines()[-1]})") from None
    if not (np.all(np.isfinite(K)) and K[0, 0] > 0 and K[1, 1] > 0):
        raise CalibrationError(f"camera {cam.name!r}: OpenCV's seed calibration failed (focal length {K[0, 0]:.3g}); the views may be too similar")
    poses = {d.frame: np.r_[r.ravel(), t.ravel()].astype(np.float64) for d, r, t in zip(cam.detections, rvecs, tvecs)}
    return K, dist.ravel()[:4].astype(np.float64), poses, float(rms)


def _seed_from_prior(cam: CameraDetections, board: BoardSpec, model: str, intrinsics) -> tuple:
    """Seed of one camera from known intrinsics: (K, dist, rt_cam_board per frame, RMS px)."""
    k = np.asarray(intrinsics, dtype=np.float64)
    if k.shape != (4 + LENS_MODELS.get(model, -99),):
        raise InputError(f"camera {cam.name!r}: known intrinsics do not fit model {model!r} (got {k.shape[0]} values)")
    K = np.array([[k[0], 0.0, k[2]], [0.0, k[1], k[3]], [0.0, 0.0, 1.0]])
    dist = k[4:]
    obj = board.object_points()
    poses, err = {}, []
    for d in cam.detections:
        rt = _pnp(d.corners, obj, K, dist)
        if rt is None:
            continue
        poses[d.frame] = rt
        m = d.found
        q, _ = cv2.projectPoints(obj[m], rt[:3], rt[3:], K, dist)
        err.append(np.sum((q.reshape(-1, 2) - d.corners[m]) ** 2, axis=1))
    if len(poses) < len(cam.detections):
        keep = [d for d in cam.detections if d.frame in poses]
        raise CalibrationError(f"camera {cam.name!r}: could not place the board in {len(cam.detections) - len(keep)} views with the known intrinsics")
    rms = float(np.sqrt(np.mean(np.concatenate(err)))) if err else float("nan")
    return K, dist[:4] if dist.size >= 4 else np.r_[dist, np.zeros(4 - dist.size)], poses, rms


def _pnp(corners: np.ndarray, obj: np.ndarray, K: np.ndarray, dist: np.ndarray) -> np.ndarray | None:
    m = np.isfinite(corners[:, 0])
    ok, r, t = cv2.solvePnP(obj[m], corners[m], K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        return None
    return np.r_[r.ravel(), t.ravel()]


# -- the solution --------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Solution:
    """A solved rig in mrcal's reference frame (camera 0).

    Attributes
    ----------
    names : tuple of str
        Camera names, in solve order (camera 0 first).
    image_sizes : tuple of (w, h)
    model : str
        Our lens model name (``opencv8``, ...) or the mrcal name of a splined model.
    lensmodel : str
        mrcal's lens model name.
    intrinsics : (Ncam, Ni) float64
        ``fx, fy, cx, cy, dist...`` per camera.
    rt_cam_ref : (Ncam, 6) float64
        Camera from reference (camera 0); row 0 is zero.
    frames : tuple of int
        Frame index of each solve frame (board pose).
    rt_ref_board : (Nframes, 6) float64
        Board pose of each frame in the reference frame.
    calobject_warp : (2,) float64 or None
        mrcal's board flex (board units).
    obs_camera, obs_frame : (Nobs,) int
        Camera and solve-frame index of each observation (board view).
    observed : (Nobs, N, 2) float64, pixels, NaN where not detected
    residuals : (Nobs, N, 2) float64, pixels, projected - observed (NaN where not detected)
    status : (Nobs, N) int8
        0 not detected, 1 kept, 2 rejected as an outlier.
    per_camera : tuple of dict
        ``rms_px``, ``rms_px_per_axis``, ``views``, ``points``, ``outliers``, ``max_px``,
        ``seed_rms_px``.
    optimization_inputs : dict
        The final mrcal optimisation inputs (for ``mrcal.cameramodel`` and uncertainty).
    relabelled : int
        Chessboard observations relabelled to agree with the other cameras.
    tree : tuple of (int, int, int)
        Spanning-tree links ``(camera, parent, shared frames)`` used for the seed.
    """

    names: tuple[str, ...]
    image_sizes: tuple[tuple[int, int], ...]
    model: str
    lensmodel: str
    intrinsics: np.ndarray
    rt_cam_ref: np.ndarray
    frames: tuple[int, ...]
    rt_ref_board: np.ndarray
    calobject_warp: np.ndarray | None
    obs_camera: np.ndarray
    obs_frame: np.ndarray
    observed: np.ndarray
    residuals: np.ndarray
    status: np.ndarray
    per_camera: tuple[dict, ...]
    optimization_inputs: dict = field(repr=False)
    board: BoardSpec | None = None
    relabelled: int = 0
    tree: tuple[tuple[int, int, int], ...] = ()

    @property
    def n_cameras(self) -> int:
        """Number of cameras."""
        return len(self.names)

    def cameramodel(self, i: int) -> mrcal.cameramodel:
        """The mrcal model of camera ``i`` (extrinsics relative to camera 0, with optimization_inputs)."""
        return mrcal.cameramodel(optimization_inputs=self.optimization_inputs, icam_intrinsics=int(i))

    def frame_pose(self, frame: int) -> np.ndarray:
        """(6,) ``rt_ref_board`` of frame index ``frame``; CalibrationError if it is not in the solve."""
        try:
            return self.rt_ref_board[self.frames.index(int(frame))].copy()
        except ValueError:
            shown = ", ".join(map(str, self.frames[:20])) + (" ..." if len(self.frames) > 20 else "")
            raise CalibrationError(f"frame {frame}: no camera saw the board in that frame; frames with the board: {shown}") from None

    def shared_frames(self, a: int, b: int) -> int:
        """Number of solve frames seen by both cameras ``a`` and ``b``."""
        fa = set(self.obs_frame[self.obs_camera == a].tolist())
        fb = set(self.obs_frame[self.obs_camera == b].tolist())
        return len(fa & fb)


def _residuals(oi: dict, lensmodel: str, board: BoardSpec) -> np.ndarray:
    """(Nobs, N, 2) projected - observed for the mrcal problem ``oi``."""
    C, R = board.pattern_size
    warp = oi.get("calobject_warp")
    pts = mrcal.ref_calibration_object(C, R, board.square_m, calobject_warp=warp).reshape(-1, 3)
    idx = oi["indices_frame_camintrinsics_camextrinsics"]
    obs = oi["observations_board"].reshape(len(idx), -1, 3)
    out = np.empty((len(idx), C * R, 2))
    for k, (fi, ci, ce) in enumerate(idx):
        p = mrcal.transform_point_rt(oi["rt_ref_frame"][fi], pts)
        if ce >= 0:
            p = mrcal.transform_point_rt(oi["rt_cam_ref"][ce], p)
        out[k] = mrcal.project(p, lensmodel, oi["intrinsics"][ci]) - obs[k, :, :2]
    return out


def _stats(res: np.ndarray, status: np.ndarray) -> dict:
    kept = status == 1
    e2 = np.sum(res**2, axis=-1)
    n = int(np.count_nonzero(kept))
    rms = float(np.sqrt(e2[kept].mean())) if n else float("nan")
    return {
        "rms_px": rms,
        "rms_px_per_axis": rms / math.sqrt(2.0),
        "points": n,
        "outliers": int(np.count_nonzero(status == 2)),
        "max_px": float(np.sqrt(e2[kept].max())) if n else float("nan"),
    }


def _spanning_tree(n: int, shared: np.ndarray) -> tuple[list[int | None], list[int]]:
    """Maximum spanning tree from camera 0 (Prim): (parent per camera or None, visiting order)."""
    parent: list[int | None] = [None] * n
    in_tree = [False] * n
    in_tree[0] = True
    order = [0]
    while True:
        best = None
        for a in range(n):
            if not in_tree[a]:
                continue
            for b in range(n):
                if not in_tree[b] and shared[a, b] > 0 and (best is None or shared[a, b] > shared[best[0], best[1]]):
                    best = (a, b)
        if best is None:
            break
        parent[best[1]] = best[0]
        in_tree[best[1]] = True
        order.append(best[1])
    return parent, order


def camera_graph(cameras: Sequence[CameraDetections]) -> tuple[list[int | None], list[int], np.ndarray]:
    """The cameras' link graph and its maximum spanning tree from camera 0.

    Returns
    -------
    parent : list of int or None
        Each camera's parent in the tree (None for camera 0 and for unreached cameras).
    order : list of int
        Cameras reached from camera 0, in the order they joined the tree.
    shared : (Ncam, Ncam) int
        Frames with the board in both cameras.
    """
    sets = [set(c.frames) for c in cameras]
    n = len(sets)
    shared = np.array([[len(sets[a] & sets[b]) if a != b else 0 for b in range(n)] for a in range(n)], dtype=np.int64)
    parent, order = _spanning_tree(n, shared)
    return parent, order, shared.reshape(n, n)


def _disconnected_error(names, cams, unreached, reached) -> CalibrationError:
    parts = []
    for i in unreached:
        fr = cams[i].frames
        span = f"frames {fr[0]}-{fr[-1]}" if fr else "no frames"
        parts.append(f"{names[i]!r} (board in {len(fr)} {span})")
    return CalibrationError(
        "camera(s) " + ", ".join(parts) + " share no frame (the board seen at the same time) with camera(s) "
        + ", ".join(repr(names[i]) for i in reached)
        + ", not even through other cameras; record the board where each camera and at least one other see it together"
    )


# mrcal's C code reports each outlier-rejection pass and each board view it emptied on the
# process's stderr; the Solution holds the same facts (status), which calibrate reports by camera
# and frame name.
_MRCAL_CHATTER = re.compile(r"Threw out some outliers|had almost all of its points thrown out|^CHOLMOD warning")


@contextlib.contextmanager
def _quiet_mrcal():
    """Hold back mrcal's progress chatter on file descriptor 2; pass any other line on to stderr."""
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError, AttributeError):  # no usable stderr: nothing to quieten
        yield
        return
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            text = tmp.read().decode("utf-8", errors="replace")
            other = [line for line in text.splitlines() if line.strip() and not _MRCAL_CHATTER.search(line)]
            if other:
                sys.stderr.write("\n".join(other) + "\n")


def solve(
    board: BoardSpec | str,
    cameras: Sequence[CameraDetections],
    *,
    model: str = "opencv8",
    outlier_rejection: bool = True,
    solve_warp: bool = True,
    check: bool = True,
    regularization: bool = True,
    intrinsics_prior: Sequence | None = None,
    fix_intrinsics: bool = False,
) -> Solution:
    """Calibrate all cameras together.

    Parameters
    ----------
    board : BoardSpec or str
    cameras : sequence of CameraDetections
        One per camera, camera 0 (the reference) first; frame indices shared across cameras mean
        the same instant.
    model : str
        ``pinhole``, ``opencv4``, ``opencv5``, ``opencv8``, ``opencv12``, ``splined`` or an mrcal
        ``LENSMODEL_...`` name.
    outlier_rejection : bool
        mrcal's outlier rejection in the final stage.
    solve_warp : bool
        Also solve the board's flex (``calobject_warp``) in the final stage.
    regularization : bool
        mrcal's regularisation (a light pull of the distortion terms towards 0 and of the
        principal point towards the image centre; it biases well-observed cameras a little).
    intrinsics_prior : sequence of (model, (4+D,) intrinsics) or None, optional
        Known intrinsics per camera (our model names; None for a camera without), used as the
        seed instead of OpenCV's per-camera calibration. Distortion terms beyond the solve's
        model are dropped, missing ones are zero.
    fix_intrinsics : bool
        Hold the intrinsics at ``intrinsics_prior`` (every camera needs one, in the solve's
        model): an extrinsics-only calibration.
    check : bool
        Raise when a camera's RMS exceeds :data:`MAX_RMS_PX` or more than
        :data:`MAX_OUTLIER_FRACTION` of its corners are rejected.

    Returns
    -------
    Solution

    Raises
    ------
    CalibrationError
        A camera with too few views, a camera not linked to camera 0 by shared frames, an OpenCV
        seed failure, or a solve whose residuals show the board spec does not match.
    """
    board = parse_board_spec(board)
    lens = mrcal_lensmodel(model)
    cams = list(cameras)
    if not cams:
        raise InputError("solve: no cameras given")
    names = tuple(c.name for c in cams)
    if len(set(names)) != len(names):
        raise InputError(f"solve: camera names must be unique, got {names}")
    n = len(cams)
    obj = board.object_points()
    perms = board_symmetries(board)

    # 1. per-camera seeds
    prior = list(intrinsics_prior) if intrinsics_prior is not None else [None] * n
    if len(prior) != n:
        raise InputError(f"intrinsics_prior: expected {n} entries (one per camera), got {len(prior)}")
    if fix_intrinsics:
        missing = [names[i] for i in range(n) if prior[i] is None]
        if missing:
            raise InputError(f"fix_intrinsics: camera(s) {', '.join(missing)} have no known intrinsics")
        bad = [names[i] for i in range(n) if mrcal_lensmodel(prior[i][0]) != lens]
        if bad:
            raise InputError(f"fix_intrinsics: the known intrinsics of {', '.join(bad)} are not in the solve's model {model!r}")
    seeds = [seed_camera(c, board) if prior[i] is None else _seed_from_prior(c, board, *prior[i]) for i, c in enumerate(cams)]
    dets = [c.by_frame() for c in cams]
    corners: list[dict[int, np.ndarray]] = [{f: d.corners.copy() for f, d in dd.items()} for dd in dets]
    poses: list[dict[int, list[np.ndarray | None]]] = []  # camera -> frame -> pose per symmetry
    for i, c in enumerate(cams):
        K, dist = seeds[i][0], seeds[i][1]
        per = {}
        for f, d in dets[i].items():
            alts = [seeds[i][2][f]]
            for perm in perms[1:]:
                fixed = np.empty_like(d.corners)
                fixed[perm] = d.corners
                alts.append(_pnp(fixed, obj, K, dist))
            per[f] = alts
        poses.append(per)

    # 2. camera graph and relative poses
    frame_sets = [set(dd) for dd in dets]
    parent, order, shared = camera_graph(cams)
    unreached = [i for i in range(n) if i not in order]
    if unreached:
        raise _disconnected_error(names, cams, unreached, order)
    rt_cam_ref = np.zeros((n, 6))
    depth = [0] * n
    for c in order[1:]:
        p = parent[c]
        depth[c] = depth[p] + 1
        cands = []
        common = sorted(frame_sets[c] & frame_sets[p])
        for f in common:
            rp = poses[p][f][0]
            for alt in poses[c][f]:
                if alt is not None:
                    cands.append(compose_rt(alt, invert_rt(rp)))  # rt_c_p
        rt_c_p, _ = _consensus(np.array(cands), n_expected=len(common))
        rt_cam_ref[c] = compose_rt(rt_c_p, rt_cam_ref[p])

    # 3. board pose per frame; relabel symmetric chessboards consistently
    all_frames = sorted(set().union(*frame_sets))
    scale = max(float(np.median(np.linalg.norm(rt_cam_ref[1:, 3:], axis=1))) if n > 1 else 1.0, 1e-6)
    rt_ref_board = []
    relabelled = 0
    for f in all_frames:
        obs = [i for i in range(n) if f in frame_sets[i]]
        obs.sort(key=lambda i: (depth[i], -int(np.count_nonzero(np.isfinite(corners[i][f][:, 0])))))
        ref = obs[0]
        P_ref = compose_rt(invert_rt(rt_cam_ref[ref]), poses[ref][f][0])
        rt_ref_board.append(P_ref)
        if len(perms) == 1:
            continue
        for i in obs[1:]:
            dists = [
                _pose_distance(compose_rt(invert_rt(rt_cam_ref[i]), alt), P_ref, scale) if alt is not None else np.inf
                for alt in poses[i][f]
            ]
            s = int(np.argmin(dists))
            if s != 0:
                fixed = np.empty_like(corners[i][f])
                fixed[perms[s]] = corners[i][f]
                corners[i][f] = fixed
                relabelled += 1

    # 4. mrcal problem, observations sorted by frame then camera
    C, R = board.pattern_size
    if lens == SPLINED_DEFAULT:
        fx = np.mean([s[0][0, 0] for s in seeds])
        fov = 2 * math.degrees(math.atan(max(c.image_size[0] for c in cams) / 2 / fx)) * 1.15
        lens = lens.format(fov=min(max(fov, 20.0), 170.0))
    n_intr = mrcal.lensmodel_num_params(lens)
    meta = mrcal.lensmodel_metadata_and_config(lens)
    intr = np.zeros((n, n_intr))
    for i, (K, dist, _, _) in enumerate(seeds):
        intr[i, :4] = (K[0, 0], K[1, 1], K[0, 2], K[1, 2])
        if lens.startswith("LENSMODEL_OPENCV"):
            full = np.asarray(prior[i][1], dtype=np.float64)[4:] if prior[i] is not None else dist
            k = min(n_intr - 4, len(full))
            intr[i, 4 : 4 + k] = full[:k]
    obs_board, idx = [], []
    for fi, f in enumerate(all_frames):
        for i in range(n):
            if f in frame_sets[i]:
                cc = corners[i][f]
                o = np.zeros((C * R, 3))
                m = np.isfinite(cc[:, 0])
                o[m, :2] = cc[m]
                o[:, 2] = np.where(m, 1.0, -1.0)
                obs_board.append(o.reshape(R, C, 3))
                idx.append((fi, i, i - 1))
    obs_board = np.ascontiguousarray(np.array(obs_board, dtype=np.float64))
    idx = np.ascontiguousarray(np.array(idx, dtype=np.int32))
    detected = obs_board[..., 2].reshape(len(idx), -1) > 0
    oi = dict(
        intrinsics=intr,
        rt_cam_ref=np.ascontiguousarray(rt_cam_ref[1:].copy()) if n > 1 else np.zeros((0, 6)),
        rt_ref_frame=np.ascontiguousarray(np.array(rt_ref_board, dtype=np.float64)),
        points=None,
        observations_board=obs_board,
        indices_frame_camintrinsics_camextrinsics=idx,
        observations_point=None,
        indices_point_camintrinsics_camextrinsics=None,
        lensmodel=lens,
        imagersizes=np.array([c.image_size for c in cams], dtype=np.int32),
        calibration_object_spacing=float(board.square_m),
        calobject_warp=None,
        do_apply_regularization=regularization,
        verbose=False,
    )
    has_core = bool(meta["has_core"])
    stages = [(False, False, False), (has_core, False, False), (has_core, True, bool(solve_warp))]
    if fix_intrinsics:
        stages = [(False, False, False), (False, False, bool(solve_warp))]
    for k, (core, distort, warp) in enumerate(stages):
        oi.update(
            do_optimize_intrinsics_core=core,
            do_optimize_intrinsics_distortions=distort,
            do_optimize_extrinsics=n > 1,
            do_optimize_frames=True,
            do_optimize_calobject_warp=warp,
        )
        if warp and oi["calobject_warp"] is None:
            oi["calobject_warp"] = np.zeros(2)
        last = k == len(stages) - 1
        try:
            with _quiet_mrcal():
                mrcal.optimize(**oi, do_apply_outlier_rejection=bool(outlier_rejection and last))
        except Exception as e:  # noqa: BLE001 - mrcal raises bare exceptions
            raise CalibrationError(f"the mrcal solve failed at stage {k + 1} of {len(stages)} ({e}); cameras {', '.join(names)}") from None

    # 5. residuals and statistics
    res = _residuals(oi, lens, board)
    weight = oi["observations_board"][..., 2].reshape(len(idx), -1)
    status = np.where(detected, np.where(weight > 0, 1, 2), 0).astype(np.int8)
    observed = np.where(detected[..., None], obs_board[..., :2].reshape(len(idx), -1, 2), np.nan)
    res = np.where(detected[..., None], res, np.nan)
    per_camera = []
    for i in range(n):
        m = idx[:, 1] == i
        st = _stats(res[m], status[m])
        st["views"] = int(np.count_nonzero(m))
        st["seed_rms_px"] = seeds[i][3]
        per_camera.append(st)
    if check:
        for i, st in enumerate(per_camera):
            total = st["points"] + st["outliers"]
            frac = st["outliers"] / max(total, 1)
            if not (st["rms_px"] <= MAX_RMS_PX) or frac > MAX_OUTLIER_FRACTION:
                raise CalibrationError(
                    f"camera {names[i]!r}: reprojection RMS {st['rms_px']:.3g} px with {frac:.0%} of {total} corners rejected "
                    f"after the solve; the board spec {board.spec} (size, square count, dictionary, legacy layout) probably "
                    "does not match the printed board, or the cameras are not synchronised"
                )
    our_model = model if model in LENS_MODELS else lens
    tree = tuple((c, int(parent[c]), int(shared[c, parent[c]])) for c in order[1:])
    return Solution(
        names=names,
        image_sizes=tuple(tuple(c.image_size) for c in cams),
        model=our_model,
        lensmodel=lens,
        intrinsics=oi["intrinsics"].copy(),
        rt_cam_ref=np.vstack([np.zeros((1, 6)), oi["rt_cam_ref"]]),
        frames=tuple(all_frames),
        rt_ref_board=oi["rt_ref_frame"].copy(),
        calobject_warp=None if oi["calobject_warp"] is None else np.asarray(oi["calobject_warp"], dtype=np.float64).copy(),
        obs_camera=idx[:, 1].astype(np.int64),
        obs_frame=np.array([all_frames[fi] for fi in idx[:, 0]], dtype=np.int64),
        observed=observed,
        residuals=res,
        status=status,
        per_camera=tuple(per_camera),
        optimization_inputs=oi,
        board=board,
        relabelled=relabelled,
        tree=tree,
    )
