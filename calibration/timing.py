"""Sub-frame time offsets between cameras that are not hardware-synchronised.

Webcams and phones started together still expose their frames at slightly different instants,
often by a large fraction of a frame. With the board moving, the corners one camera sees in frame
``f`` then belong to a different board pose than another camera's frame ``f``, and a joint solve
that shares the board pose between them is left with residuals of a pixel or more.

A camera's *time offset* ``s`` (in frames) says that its frame ``f + s`` shows the instant of the
reference camera's frame ``f``. :func:`retime` resamples a camera's detections at the reference
instants by linear interpolation of each corner between the two bracketing detections.

:func:`estimate_time_offsets` alternates, a few times: a joint mrcal solve
(:func:`calibration.solve.solve`) with the current offsets ``s0``; then a bundle adjustment of
the extrinsics, the board poses *and* the offsets together, the intrinsics and the board flex held
at the solve's values, in which camera ``c``'s observation of frame ``f`` is its resampled corners
linearised in the offset, ``q(s) = q(s0) + (s - s0) dq/ds`` (``dq/ds`` the corners' velocity in
pixels per frame, from the bracketing detections). Estimating the offsets jointly with the
extrinsics matters: with the extrinsics held, they absorb part of a time offset and the estimate
creeps towards the truth over many rounds. Camera 0's offset is 0 (a shift common to all
cameras is not observable); a weak prior (0.05 px per frame of offset and corner) keeps an
offset defined when the board hardly moves. The offsets are kept only when the joint RMS
drops by at least ``min_gain``; otherwise all are 0.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import mrcal
import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix

from calibration.board import BoardSpec, parse_board_spec
from calibration.detect import MIN_CORNERS, CameraDetections, Detection
from calibration.camera import project
from calibration.rotation import transform_points
from calibration.solve import Solution, solve

__all__ = ["retime", "estimate_time_offsets"]


def retime(cam: CameraDetections, shift: float, *, max_gap: int = 2, step: int = 1) -> CameraDetections:
    """Resample a camera's detections at ``frame + shift``.

    Parameters
    ----------
    cam : CameraDetections
    shift : float, frames
        Frame ``f`` of the result holds the corners at the camera's own (fractional) frame
        ``f + shift``, interpolated linearly between the detections just before and after it.
    max_gap : int
        Bracketing detections further apart than this many frames are not interpolated.
    step : int
        Only frames that are multiples of ``step`` are produced (the sampling of
        :func:`calibration.detect.detect_video` with ``every=step``).

    Returns
    -------
    CameraDetections
        Only frames whose bracketing detections exist (and share at least
        :data:`calibration.detect.MIN_CORNERS` corners) are kept.
    """
    if abs(shift) < 1e-9:
        return cam
    by = cam.by_frame()
    frames = np.array(sorted(by))
    out = []
    if len(frames):
        lo_f = int(math.floor(frames[0] - shift)) - 1
        hi_f = int(math.ceil(frames[-1] - shift)) + 1
        for f in range(lo_f, hi_f + 1):
            if f % step:
                continue
            t = f + shift
            a = int(math.floor(t))
            frac = t - a
            if frac < 1e-9:
                if a in by:
                    out.append(Detection(f, by[a].corners, by[a].source))
                continue
            # nearest detections at or before t and after t
            i = np.searchsorted(frames, t)
            if i == 0 or i >= len(frames):
                continue
            f0, f1 = int(frames[i - 1]), int(frames[i])
            if f1 - f0 > max_gap:
                continue
            w = (t - f0) / (f1 - f0)
            c = (1.0 - w) * by[f0].corners + w * by[f1].corners  # NaN where either lacks a corner
            if np.count_nonzero(np.isfinite(c[:, 0])) < MIN_CORNERS:
                continue
            out.append(Detection(f, c, f"{by[f0].source}~{by[f1].source}"))
    info = dict(cam.info)
    info["time_offset_frames"] = float(shift)
    return CameraDetections(cam.name, cam.image_size, tuple(out), cam.n_images, cam.source, info)


def _velocity(cam: CameraDetections, shift: float, max_gap: int, step: int, h: float = 1e-3) -> dict[int, np.ndarray]:
    """d corners / d shift (px per frame) of ``retime(cam, shift)``, by central difference."""
    a = retime(cam, shift + h, max_gap=max_gap, step=step).by_frame()
    b = retime(cam, shift - h, max_gap=max_gap, step=step).by_frame()
    return {f: (a[f].corners - b[f].corners) / (2 * h) for f in a if f in b}


def _opencv_model(lensmodel: str) -> str | None:
    m = lensmodel.removeprefix("LENSMODEL_").lower()
    return m if m in ("pinhole", "opencv4", "opencv5", "opencv8", "opencv12") else None


def _adjust_offsets(
    sol: Solution, cams: Sequence[CameraDetections], s0: np.ndarray, prior_px: float = 0.05, max_corners: int = 24, max_gap: int = 2,
    step: int = 1,
) -> np.ndarray:
    """Bundle adjustment of extrinsics, board poses and time offsets (intrinsics held); new offsets."""
    oi = sol.optimization_inputs
    model = _opencv_model(oi["lensmodel"])
    if model is None:
        return s0
    n = sol.n_cameras
    nf = len(sol.frames)
    C, R = sol.board.pattern_size
    pts = mrcal.ref_calibration_object(C, R, sol.board.square_m, calobject_warp=oi.get("calobject_warp")).reshape(-1, 3)
    frame_pos = {f: i for i, f in enumerate(sol.frames)}
    vel = [_velocity(cams[c], float(s0[c]), max_gap, step) for c in range(n)]
    rows = []  # (obs k, camera, frame position, kept mask, q0, v)
    for k in range(len(sol.obs_camera)):
        c, f = int(sol.obs_camera[k]), int(sol.obs_frame[k])
        keep = sol.status[k] == 1
        if np.count_nonzero(keep) > max_corners:  # a spread-out subset is enough for poses and offsets
            idx_kept = np.nonzero(keep)[0]
            sub = np.zeros_like(keep)
            sub[idx_kept[np.linspace(0, len(idx_kept) - 1, max_corners).round().astype(int)]] = True
            keep = sub
        if not np.any(keep):
            continue
        v = vel[c].get(f)
        if v is None:
            v = np.zeros_like(sol.observed[k])
        v = np.where(np.isfinite(v), v, 0.0)
        rows.append((c, frame_pos[f], keep, sol.observed[k][keep], v[keep]))
    n_ext = 6 * (n - 1)
    n_par = n_ext + 6 * nf + (n - 1)
    x0 = np.concatenate([sol.rt_cam_ref[1:].ravel(), sol.rt_ref_board.ravel(), s0[1:]])
    n_res = sum(2 * len(r[3]) for r in rows) + (n - 1)
    sparsity = lil_matrix((n_res, n_par), dtype=np.int8)
    i = 0
    for c, fp, keep, q0, v in rows:
        m = 2 * len(q0)
        if c > 0:
            sparsity[i : i + m, 6 * (c - 1) : 6 * c] = 1
            sparsity[i : i + m, n_ext + 6 * nf + c - 1] = 1
        sparsity[i : i + m, n_ext + 6 * fp : n_ext + 6 * fp + 6] = 1
        i += m
    for c in range(1, n):
        sparsity[i + c - 1, n_ext + 6 * nf + c - 1] = 1

    pc = np.concatenate([np.full(len(r[3]), r[0]) for r in rows])  # camera of each point
    pf = np.concatenate([np.full(len(r[3]), r[1]) for r in rows])  # frame position of each point
    pk = np.concatenate([np.nonzero(r[2])[0] for r in rows])  # corner index of each point
    q0 = np.concatenate([r[3] for r in rows])
    v = np.concatenate([r[4] for r in rows])
    intr = oi["intrinsics"][pc]
    obj = pts[pk]

    def residuals(x):
        ext = np.vstack([np.zeros((1, 6)), x[:n_ext].reshape(n - 1, 6)])
        frm = x[n_ext : n_ext + 6 * nf].reshape(nf, 6)
        s = np.r_[0.0, x[n_ext + 6 * nf :]]
        p = transform_points(ext[pc], transform_points(frm[pf], obj))
        q = project(p, model, intr)
        res = q - (q0 + (s[pc] - s0[pc])[:, None] * v)
        return np.concatenate([res.ravel(), prior_px * s[1:]])

    r = least_squares(residuals, x0, jac_sparsity=sparsity, loss="soft_l1", f_scale=1.0, x_scale="jac", max_nfev=50)
    return np.r_[0.0, r.x[n_ext + 6 * nf :]]


def _joint_rms(sol: Solution) -> float:
    kept = sol.status == 1
    e2 = np.sum(sol.residuals**2, axis=-1)
    return float(np.sqrt(e2[kept].mean())) if np.any(kept) else math.inf


def estimate_time_offsets(
    board: BoardSpec | str,
    cameras: Sequence[CameraDetections],
    *,
    frames: Sequence[int] | None = None,
    model: str = "opencv5",
    max_shift: float = 2.0,
    iterations: int = 4,
    tol: float = 0.01,
    min_gain: float = 0.1,
    max_gap: int = 2,
    step: int = 1,
    **solve_kwargs,
) -> dict:
    """Sub-frame time offset of every camera relative to camera 0.

    Parameters
    ----------
    board : BoardSpec or str
    cameras : sequence of CameraDetections
        Video detections of consecutive frames (all of them: resampling needs the neighbours),
        camera 0 first.
    frames : sequence of int, optional
        Frames to solve with (e.g. from :func:`calibration.views.select_views`); default all.
    model : str
        Lens model of the joint solves used here (an OpenCV model).
    max_shift : float, frames
        Offsets are clipped to ``[-max_shift, max_shift]``.
    iterations : int
        At most this many solve / adjust rounds.
    tol : float, frames
        Stop when no offset moves by more than this.
    min_gain : float
        The offsets are kept only when they lower the joint RMS by at least this fraction.
    max_gap, step : int
        See :func:`retime` (``max(2, every)`` and ``every`` when only every n-th frame was
        examined).
    **solve_kwargs
        Passed to :func:`calibration.solve.solve` (e.g. ``intrinsics_prior``, ``fix_intrinsics``).

    Returns
    -------
    dict
        ``offsets``: {name: float frames} (camera 0: 0.0; all 0.0 when not applied),
        ``estimated``: the offsets found, ``rms_px_before`` and ``rms_px_after`` (joint RMS
        over kept corners, OpenCV's convention, with zero and with the estimated offsets),
        ``applied``: bool.
    """
    board = parse_board_spec(board)
    cams = list(cameras)
    names = [c.name for c in cams]
    zero = {nm: 0.0 for nm in names}
    if len(cams) < 2:
        return {"offsets": zero, "estimated": zero, "rms_px_before": math.nan, "rms_px_after": math.nan, "applied": False}

    def solve_with(s):
        cur = [retime(c, float(s[i]), max_gap=max_gap, step=step) for i, c in enumerate(cams)]
        if frames is not None:
            cur = [c.subset(frames) for c in cur]
        return solve(board, cur, model=model, check=False, **solve_kwargs)

    s = np.zeros(len(cams))
    sol = solve_with(s)
    before = _joint_rms(sol)
    best_rms, best_s = before, s.copy()
    for _ in range(iterations):
        new = np.clip(_adjust_offsets(sol, cams, s, max_gap=max_gap, step=step), -max_shift, max_shift)
        moved = float(np.max(np.abs(new - s)))
        s = new
        sol = solve_with(s)
        rms = _joint_rms(sol)
        if rms < best_rms:
            best_rms, best_s = rms, s.copy()
        if moved < tol:
            break
    applied = bool(np.isfinite(best_rms) and best_rms < (1.0 - min_gain) * before)
    est = {nm: float(v) for nm, v in zip(names, best_s)}
    return {
        "offsets": est if applied else zero,
        "estimated": est,
        "rms_px_before": before,
        "rms_px_after": best_rms,
        "applied": applied,
    }
