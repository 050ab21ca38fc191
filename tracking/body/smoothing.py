"""Zero-phase low-pass filtering of tracked poses, run by run, and the root-orientation chart.

Pose vectors are filtered per parameter with a Butterworth filter run forwards and backwards
(no lag), within each run of consecutive tracked frames (untracked frames split runs; runs too
short to filter are left as they are). The root orientation is filtered as unit quaternions made
sign-continuous, so a subject turning round and round (whose rotation vector would wrap at pi)
is filtered correctly.
"""

from __future__ import annotations

import numpy as np

from tracking.body.quaternion import matrix_to_quat, quat_to_axis_angle, quat_to_matrix

__all__ = ["smooth_poses", "canonical_rotvec", "tracked_runs"]


def tracked_runs(tracked: np.ndarray) -> list[tuple[int, int]]:
    """``[(start, stop), ...]`` of the runs of True in a (F,) bool array."""
    t = np.asarray(tracked, dtype=bool)
    edges = np.diff(np.concatenate([[0], t.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)))


def canonical_rotvec(rv: np.ndarray) -> np.ndarray:
    """The same rotations as rotation vectors of angle at most pi: (..., 3) -> (..., 3)."""
    from tracking.body.quaternion import quat_from_axis_angle

    rv = np.asarray(rv, dtype=np.float64)
    ang = np.linalg.norm(rv, axis=-1)
    axis = np.where(ang[..., None] > 1e-12, rv / np.maximum(ang, 1e-300)[..., None], np.array([1.0, 0.0, 0.0]))
    q = quat_from_axis_angle(axis, ang)
    q = np.where(q[..., 3:4] < 0, -q, q)
    ax, an = quat_to_axis_angle(q)
    return ax * an[..., None]


def _rotvec_to_quat(rv: np.ndarray) -> np.ndarray:
    from tracking.body.quaternion import quat_from_axis_angle

    ang = np.linalg.norm(rv, axis=-1)
    axis = np.where(ang[..., None] > 1e-12, rv / np.maximum(ang, 1e-300)[..., None], np.array([1.0, 0.0, 0.0]))
    return quat_from_axis_angle(axis, ang)


def smooth_poses(theta: np.ndarray, tracked: np.ndarray, fps: float, cutoff_hz: float = 6.0,
                 order: int = 2) -> np.ndarray:
    """Low-pass every pose parameter over each tracked run.

    Parameters
    ----------
    theta : (F, N_POSE) float64 (root rotation at indices 3:6)
    tracked : (F,) bool
    fps : float
    cutoff_hz : float, the filter's -3 dB frequency (at or above the Nyquist rate: no filtering)
    order : int

    Returns
    -------
    (F, N_POSE) float64 (untracked frames as given)
    """
    from scipy.signal import butter, filtfilt

    out = np.array(theta, dtype=np.float64, copy=True)
    wn = cutoff_hz / (0.5 * float(fps))
    if not 0 < wn < 1:
        return out
    b, a = butter(order, wn)
    pad = 3 * max(len(a), len(b))
    for s, e in tracked_runs(tracked):
        if e - s <= pad:
            continue
        seg = out[s:e]
        q = _rotvec_to_quat(seg[:, 3:6])
        for i in range(1, len(q)):
            if q[i] @ q[i - 1] < 0:
                q[i] = -q[i]
        rest = np.concatenate([seg[:, :3], seg[:, 6:]], axis=1)
        rest = filtfilt(b, a, rest, axis=0)
        q = filtfilt(b, a, q, axis=0)
        q /= np.linalg.norm(q, axis=-1, keepdims=True)
        rv = quat_to_axis_angle(q)
        seg[:, :3] = rest[:, :3]
        seg[:, 6:] = rest[:, 3:]
        seg[:, 3:6] = rv[0] * rv[1][:, None]
        out[s:e] = seg
    return out


def predict_root_rotation(cur: np.ndarray, prev: np.ndarray, damping: float) -> np.ndarray:
    """Root rotation vector extrapolated by the last frame's angular step times ``damping``."""
    Rc = quat_to_matrix(_rotvec_to_quat(cur))
    Rp = quat_to_matrix(_rotvec_to_quat(prev))
    step = matrix_to_quat(Rc @ Rp.T)
    ax, an = quat_to_axis_angle(step)
    from tracking.body.quaternion import quat_from_axis_angle

    Rs = quat_to_matrix(quat_from_axis_angle(ax, an * damping))
    ax2, an2 = quat_to_axis_angle(matrix_to_quat(Rs @ Rc))
    return canonical_rotvec(ax2 * an2)
