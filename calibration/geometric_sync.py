"""Frame offsets from a calibrated rig: the lags at which the cameras' motion agrees in 3D.

Motion energy (:mod:`capture.sync`) matches the same kind of motion, not the same events, and
a subject circling inside a ring of cameras shows each camera what its neighbour saw a fraction
of a lap before. The rig tells those apart. Each camera's motion centroid per frame
(:func:`capture.sync.motion_signals`) is a ray; for camera ``c`` at a candidate lag ``L``, the
rays of the reference at frame ``t`` and of ``c`` at ``t + L`` are triangulated (the midpoint
of their closest approach), giving a 3D track ``X_c,L(t)``. At the true lags every camera's
track is the same motion; elsewhere they part. With two cameras of a ring at one height the
triangulation always succeeds (their rays nearly meet somewhere), so the tracks of at least
two cameras besides the reference are compared: the lags minimise the sum over pairs of
cameras ``c, d`` of the median distance between ``X_c,L_c(t)`` and ``X_d,L_d(t)``.

The motion centroid is not the projection of one 3D point (each view sees other moving parts),
so the tracks disagree by some centimetres even at the true lags and the minimum is good to a
frame or two; :mod:`capture.sync` takes the exact frame from the motion-energy correlation
within that basin, where it must show a clear peak. On a rendered ``walk4`` take (8 s, true
offsets 0) the sum is 0.31 m at the optimum, 0.40-0.43 m with one camera 5-6 frames off and
1.45 m at the quarter lap motion energy chose for cam3. On the 2 s demo take, with the rig
calibrated from its board videos, the minimum lies 2 frames off for two cameras (30 samples
per lag) and motion energy has no clear peak there: those cameras stay unsynced.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from calibration.rig import Rig
from capture.errors import InputError

__all__ = ["triangulation_lags", "MARGIN_FRAMES"]

#: The margin compares the best lag with the best one at least this many frames away.
MARGIN_FRAMES = 5
_MIN_FRAMES = 20
#: The search's bounds: lags within +-MAX_LAG frames (a wider true offset then has no clear
#: minimum, so nothing is settled) and at most MAX_SAMPLES reference frames, evenly spread.
MAX_LAG = 300
MAX_SAMPLES = 200
_NO_MOTION_M = 1.0e3  # the disagreement given to a sample where a camera saw no motion, metres


def _rays(rig: Rig, name: str, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    cam = rig[name]
    o, d = cam.rays_world(np.asarray(pixels, dtype=np.float64))
    return np.asarray(o, dtype=np.float64), d


def _midpoints(o0, d0, o1, d1) -> np.ndarray:
    """Midpoints of closest approach of rays (o0 + s d0) and (o1 + t d1), rows of (..., 3); NaN
    where the rays are parallel or missing."""
    w = o0 - o1
    b = np.sum(d0 * d1, axis=-1)
    d = np.sum(d0 * w, axis=-1)
    e = np.sum(d1 * w, axis=-1)
    den = 1.0 - b * b  # unit directions
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(den > 1e-9, (b * e - d) / den, np.nan)
        t = np.where(den > 1e-9, (e - b * d) / den, np.nan)
    return 0.5 * (o0 + s[..., None] * d0 + o1 + t[..., None] * d1)


def triangulation_lags(rig: Rig, centroids: Mapping[str, np.ndarray], reference: str, max_offset: int) -> dict[str, dict]:
    """Per camera, the lag at which its motion, triangulated with the reference's, agrees with
    the other cameras'.

    Parameters
    ----------
    rig : calibration.rig.Rig
        Has every camera of ``centroids``.
    centroids : mapping camera -> (n_c, 2) float64, pixels
        Motion centroid per motion sample (:func:`capture.sync.motion_signals`), NaN where
        nothing moved; sample ``k`` of camera ``c`` at lag ``L`` is the reference's ``k - L``.
    reference : str
        The camera the lags are relative to.
    max_offset : int
        Largest |lag| searched, frames (at most :data:`MAX_LAG`; less when the take is too
        short to leave 20 samples at every lag).

    Returns
    -------
    dict camera -> dict
        For every camera but the reference: ``offset`` (int, frames), ``margin`` (the summed
        disagreement at the best lag with this camera ``MARGIN_FRAMES`` or more frames away,
        over that at the best; 1 or less: not settled) and ``cost_m`` (the summed median
        disagreement at the best, metres). Empty with fewer than three cameras, or fewer
        than 20 samples that every lag can use.

    Raises
    ------
    InputError
        A camera of ``centroids`` is not in the rig.
    """
    names = list(centroids)
    missing = [c for c in names if c not in rig.names]
    if missing:
        raise InputError(f"rig has no camera {', '.join(repr(c) for c in missing)}; it has {', '.join(rig.names)}")
    others = [c for c in names if c != reference]
    if reference not in names or len(others) < 2:
        return {}
    M = min(int(max_offset), MAX_LAG)
    n = min(len(centroids[c]) for c in names)
    t = np.arange(M, n - M)
    if t.size < _MIN_FRAMES:
        M = max(0, (n - _MIN_FRAMES) // 2)
        t = np.arange(M, n - M)
        if t.size < _MIN_FRAMES:
            return {}
    if t.size > MAX_SAMPLES:
        t = t[np.linspace(0, t.size - 1, MAX_SAMPLES).round().astype(int)]
    lags = np.arange(-M, M + 1)
    o0, d0 = _rays(rig, reference, centroids[reference][t])
    tracks = {}
    for c in others:
        oc, dc = _rays(rig, c, centroids[c])
        idx = t[None, :] + lags[:, None]  # (L, T) samples of camera c
        tracks[c] = _midpoints(o0, d0[None], oc, dc[idx]).astype(np.float32)  # (L, T, 3)
    pair_cost = {}
    for i, a in enumerate(others):
        for b in others[i + 1 :]:
            C = np.empty((lags.size, lags.size), dtype=np.float32)
            for k in range(lags.size):
                diff = tracks[a][k][None] - tracks[b]  # (L_b, T, 3), NaN where either camera saw no motion
                dist = np.sqrt(np.einsum("ltj,ltj->lt", diff, diff))
                # a sample without motion counts as a disagreement (plain median: no NaN sorting)
                C[k] = np.median(np.where(np.isfinite(dist), dist, _NO_MOTION_M), axis=1)
            pair_cost[(a, b)] = C
            pair_cost[(b, a)] = C.T

    def profile(c, lag_of):
        return sum(pair_cost[(c, d)][:, lag_of[d]] for d in others if d != c)

    # coordinate descent from each camera's best lag against the others' best responses
    best = {c: int(np.argmin(sum(pair_cost[(c, d)].min(axis=1) for d in others if d != c))) for c in others}
    for _ in range(20):
        moved = False
        for c in others:
            k = int(np.argmin(profile(c, best)))
            moved |= k != best[c]
            best[c] = k
        if not moved:
            break
    total = sum(pair_cost[(a, b)][best[a], best[b]] for i, a in enumerate(others) for b in others[i + 1 :])
    out = {}
    for c in others:
        p = profile(c, best)
        far = np.abs(lags - lags[best[c]]) >= MARGIN_FRAMES
        here = float(p[best[c]])
        away = float(p[far].min()) if np.any(far) else np.inf
        margin = away / here if here > 0 and np.isfinite(here) else (np.inf if np.isfinite(here) else np.nan)
        out[c] = {"offset": int(lags[best[c]]), "margin": float(margin), "cost_m": float(total)}
    return out
