"""Keyframe reduction per animation channel within an error bound.

Each channel (one joint's rotation, one joint's translation, one mesh's morph weights) is reduced
on its own, so every glTF sampler gets its own key times. Keys are always original frames, and
when the reduction stops *every* original frame is within the bound of the reduced curve,
evaluated on the float32 key times, values and tangents that are written.

- LINEAR (slerp for rotations, lerp otherwise), the default: Ramer-Douglas-Peucker on the
  interpolation error. Start from the first and last keys, evaluate the interpolation at every
  original frame, and while some frame is further than the bound from its original value, keep
  the worst frame of each offending segment. All segments are refined together (one vectorised
  pass over the channel per level), so 10,000 frames take a few milliseconds per channel. A
  pruning pass then drops keys whose neighbours cover their span.
- CUBICSPLINE: each segment's two tangents (glTF keeps an in- and an out-tangent per key, so
  segments are independent cubics that share their end values) are fitted by least squares to
  the frames it spans (segments without interior frames, as with ``reduce=False``, take the
  finite-difference slopes), and keys are chosen front to back, each segment as long as the
  bound allows. A cubic follows a joint's curve much further than a line: on the CMU walks at 0.1
  degree, 13-16 % of the keys against 37-45 % for LINEAR (whose floor, over *any* LINEAR curve,
  is 16-21 %: :func:`linear_key_floor`). It costs about half a millisecond per key (10,000 curvy
  frames: ~1 s per channel) and three values per key in the file.

Error measures (:class:`ReductionBounds`, defaults after gltfpack):

- rotation: the angle of ``q_interp^-1 q_orig``, ``0.1`` degree;
- translation: Euclidean distance, ``0.1`` mm;
- scale: Euclidean distance of the scale vector, ``0.001``;
- weights: largest absolute difference over the morph targets of the channel, ``0.001``.

Quaternions are brought into one hemisphere first (each key's sign chosen so its dot product with
the previous key is non-negative) and normalised, as glTF's LINEAR slerp and the validator want.
A channel always keeps its first and last key (so the clip's duration is explicit).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from capture.errors import InputError, ShapeError
from tracking.body import quaternion as qn

__all__ = ["ReductionBounds", "ReducedChannel", "KINDS", "hemisphere_continuous", "reduce_channel", "channel_error", "evaluate",
           "linear_key_floor"]

KINDS = ("rotation", "translation", "scale", "weights")


@dataclass(frozen=True)
class ReductionBounds:
    """Largest error allowed per channel kind (see the module docstring)."""

    rotation_deg: float = 0.1
    translation_m: float = 1e-4
    scale: float = 1e-3
    weight: float = 1e-3

    def __post_init__(self) -> None:
        for k in ("rotation_deg", "translation_m", "scale", "weight"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
                raise InputError(f"ReductionBounds.{k} must be a non-negative number, got {v!r}")

    def tolerance(self, kind: str) -> float:
        """The bound of a channel kind in its own unit (radians for rotations)."""
        if kind == "rotation":
            return float(np.deg2rad(self.rotation_deg))
        if kind == "translation":
            return float(self.translation_m)
        if kind == "scale":
            return float(self.scale)
        if kind == "weights":
            return float(self.weight)
        raise InputError(f"unknown channel kind {kind!r}; one of {KINDS}")


@dataclass(frozen=True, eq=False)
class ReducedChannel:
    """The keys kept for one channel, ready to write.

    Attributes
    ----------
    times : (k,) float32, seconds, strictly increasing
    values : (k, n) float32 for LINEAR, (k, 3, n) float32 for CUBICSPLINE (in-tangent, value,
        out-tangent, tangents in units per second)
    interpolation : str
        ``"LINEAR"`` or ``"CUBICSPLINE"``.
    kept : (k,) int64
        Indices of the kept keys among the original ones.
    max_error : float
        Largest error over the original frames (radians, metres or weight units).
    """

    times: np.ndarray
    values: np.ndarray
    interpolation: str
    kept: np.ndarray
    max_error: float

    @property
    def n_keys(self) -> int:
        return int(len(self.times))


def hemisphere_continuous(q) -> np.ndarray:
    """Flip quaternion signs so consecutive keys have a non-negative dot product, and normalise.

    Parameters
    ----------
    q : (K, 4) float64, xyzw

    Returns
    -------
    (K, 4) float64, unit, same rotations
    """
    q = qn.quat_normalize(np.asarray(q, dtype=np.float64))
    if len(q) < 2:
        return q
    d = np.sum(q[1:] * q[:-1], axis=1)
    s = np.cumprod(np.where(d < 0, -1.0, 1.0))
    out = q.copy()
    out[1:] *= s[:, None]
    return out


def channel_error(kind: str, a, b) -> np.ndarray:
    """Per-key error between two value arrays of a channel kind.

    Parameters
    ----------
    kind : str
    a, b : (K, n) float64

    Returns
    -------
    (K,) float64: rotation angle (radians), distance (metres / scale units) or max abs weight.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if kind == "rotation":
        dot = np.einsum("...i,...i->...", a, b)
        bb = b * np.where(dot < 0, -1.0, 1.0)[..., None]
        dm, dp = a - bb, a + bb
        return 4.0 * np.arctan2(np.sqrt(np.einsum("...i,...i->...", dm, dm)), np.sqrt(np.einsum("...i,...i->...", dp, dp)))
    if kind in ("translation", "scale"):
        return np.linalg.norm(a - b, axis=-1)
    if kind == "weights":
        return np.max(np.abs(a - b), axis=-1) if a.shape[-1] else np.zeros(a.shape[:-1])
    raise InputError(f"unknown channel kind {kind!r}; one of {KINDS}")


def _linear(kind, va, vb, u):
    """LINEAR interpolation between key values va and vb (n, c) at fractions u (n,): slerp for rotations."""
    if kind == "rotation":
        return _slerp(va, vb, u)
    return va + u[:, None] * (vb - va)


def _hermite(kind, va, vb, m_out, m_in, u, dt):
    """glTF's CUBICSPLINE segment (Appendix C) from va to vb with the out-tangent of a and the
    in-tangent of b (units per second), at fractions u over segments of length dt; rotations
    normalised afterwards, as viewers do."""
    u2, u3 = u * u, u * u * u
    out = ((2 * u3 - 3 * u2 + 1)[:, None] * va + (dt * (u3 - 2 * u2 + u))[:, None] * m_out
           + (-2 * u3 + 3 * u2)[:, None] * vb + (dt * (u3 - u2))[:, None] * m_in)
    return qn.quat_normalize(out) if kind == "rotation" else out


def _slerp(q0: np.ndarray, q1: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Shortest-arc slerp of unit quaternions (n, 4) at fractions u (n,), as glTF's LINEAR."""
    d = np.einsum("ij,ij->i", q0, q1)
    q1 = q1 * np.where(d < 0, -1.0, 1.0)[:, None]
    d = np.minimum(np.abs(d), 1.0)
    theta = np.arccos(d)
    s = np.sqrt(1.0 - d * d)
    near = s < 1e-9
    s_safe = np.where(near, 1.0, s)
    w0 = np.where(near, 1.0 - u, np.sin((1.0 - u) * theta) / s_safe)
    w1 = np.where(near, u, np.sin(u * theta) / s_safe)
    out = w0[:, None] * q0 + w1[:, None] * q1
    return out / np.sqrt(np.einsum("ij,ij->i", out, out))[:, None]


def evaluate(channel: ReducedChannel, kind: str, times) -> np.ndarray:
    """Evaluate a reduced channel at ``times`` (float64), as a glTF viewer would.

    Returns
    -------
    (T, n) float64
    """
    t = channel.times.astype(np.float64)
    tf = np.clip(np.asarray(times, dtype=np.float64), t[0], t[-1])
    cubic = channel.interpolation == "CUBICSPLINE"
    v = (channel.values[:, 1] if cubic else channel.values).astype(np.float64)
    if len(t) == 1:
        return np.repeat(v, len(tf), axis=0)
    i = np.clip(np.searchsorted(t, tf, side="right") - 1, 0, len(t) - 2)
    dt = t[i + 1] - t[i]
    u = (tf - t[i]) / dt
    if cubic:  # the out-tangent of key i and the in-tangent of key i+1
        m_out = channel.values[:, 2].astype(np.float64)
        m_in = channel.values[:, 0].astype(np.float64)
        return _hermite(kind, v[i], v[i + 1], m_out[i], m_in[i + 1], u, dt)
    return _linear(kind, v[i], v[i + 1], u)


class _Curve(NamedTuple):
    """One channel as the reduction sees it."""

    kind: str
    interpolation: str
    t: np.ndarray  # (K,) float64 key times (the float32 ones written)
    v: np.ndarray  # (K, n) float64 original values (rotations hemisphere-continuous)
    vr: np.ndarray  # (K, n) float64 values as written (LINEAR rotations normalised)
    slopes: np.ndarray | None  # (K, n) finite-difference derivatives of vr, CUBICSPLINE only


def _fit_tangents(c: _Curve, a, b, fr, seg, u):
    """Least-squares tangents of CUBICSPLINE segments with their end values fixed.

    Segment s runs from key a[s] to key b[s] with the written values ``c.vr`` there; its interior
    frames are ``fr[seg == s]`` at fractions ``u``. The out-tangent of a and the in-tangent of b
    (two unknowns per component, shared design over the components) minimise the squared distance
    to the original values ``c.v``, with a 1e-9 relative ridge towards the finite-difference slopes
    at a and b (``c.slopes``), which also decides segments with fewer than two interior frames
    (none: those slopes, a Catmull-Rom-like curve). Tangents come back rounded to float32, as
    written.

    Returns
    -------
    m_out, m_in : (S, n) float64, units per second
    """
    S = len(a)
    dt = c.t[b] - c.t[a]
    u2, u3 = u * u, u * u * u
    g1 = dt[seg] * (u3 - 2 * u2 + u)
    g2 = dt[seg] * (u3 - u2)
    base = (2 * u3 - 3 * u2 + 1)[:, None] * c.vr[a[seg]] + (-2 * u3 + 3 * u2)[:, None] * c.vr[b[seg]]
    r = c.v[fr] - base
    n11 = _per_segment(np.add, g1 * g1, seg, S)
    n12 = _per_segment(np.add, g1 * g2, seg, S)
    n22 = _per_segment(np.add, g2 * g2, seg, S)
    r1 = _per_segment(np.add, g1[:, None] * r, seg, S)
    r2 = _per_segment(np.add, g2[:, None] * r, seg, S)
    tr = n11 + n22
    lam = np.where(tr > 0, 1e-9 * tr, 1.0)
    q1 = r1 + lam[:, None] * c.slopes[a]
    q2 = r2 + lam[:, None] * c.slopes[b]
    a11, a22 = n11 + lam, n22 + lam
    det = a11 * a22 - n12 * n12
    m_out = (a22[:, None] * q1 - n12[:, None] * q2) / det[:, None]
    m_in = (a11[:, None] * q2 - n12[:, None] * q1) / det[:, None]
    return m_out.astype(np.float32).astype(np.float64), m_in.astype(np.float32).astype(np.float64)


def _segments(c: _Curve, a, b):
    """Fit the segments from key a[s] to key b[s] (index arrays, a < b) and measure them.

    Returns
    -------
    fr : (N,) int64, the interior frames of all segments, in order
    seg : (N,) int64, each frame's segment
    err : (N,) float64, each frame's error against the original value
    tangents : (m_out, m_in), each (S, n) float64, for CUBICSPLINE; None for LINEAR
    """
    n_in = b - a - 1
    seg = np.repeat(np.arange(len(a)), n_in)
    starts = np.cumsum(n_in) - n_in
    fr = np.arange(len(seg)) - starts[seg] + a[seg] + 1
    dt = c.t[b] - c.t[a]
    u = (c.t[fr] - c.t[a[seg]]) / dt[seg]
    if c.interpolation == "CUBICSPLINE":
        m_out, m_in = _fit_tangents(c, a, b, fr, seg, u)
        out = _hermite(c.kind, c.vr[a[seg]], c.vr[b[seg]], m_out[seg], m_in[seg], u, dt[seg])
        tangents = (m_out, m_in)
    else:
        out = _linear(c.kind, c.vr[a[seg]], c.vr[b[seg]], u)
        tangents = None
    return fr, seg, channel_error(c.kind, out, c.v[fr]), tangents


def _slopes(t: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Finite-difference derivatives (per second) at every key (central inside, one-sided at the ends)."""
    m = np.zeros_like(v)
    if len(t) > 2:
        m[1:-1] = (v[2:] - v[:-2]) / (t[2:] - t[:-2])[:, None]
    if len(t) > 1:
        m[0] = (v[1] - v[0]) / (t[1] - t[0])
        m[-1] = (v[-1] - v[-2]) / (t[-1] - t[-2])
    return m


def _per_segment(ufunc, x, seg, S):
    """``ufunc`` (np.add or np.maximum) of the rows of x (N, ...) per segment, seg (N,) sorted;
    (S, ...) with 0 for segments without rows."""
    out = np.zeros((S,) + x.shape[1:])
    if len(seg):
        first = np.flatnonzero(np.r_[True, seg[1:] != seg[:-1]])
        out[seg[first]] = ufunc.reduceat(x, first, axis=0)
    return out


def _segment_max(err, seg, S):
    """(S,) largest error per segment (0 for segments without interior frames)."""
    return _per_segment(np.maximum, err, seg, S)


def _greedy_keys(c: _Curve, tol: float, window: int = 8, block: int = 256) -> np.ndarray:
    """Keys chosen front to back, each segment reaching as far as the bound allows.

    For a block of ``block`` start frames at once, every end within ``window`` frames of each is
    fitted and the furthest within the bound kept (one vectorised pass per block, so the walk from
    key to key costs no fitting); where all ends of the window are good, longer segments are tried
    at doubling lengths and the last good length refined by bisection. Returns a (K,) bool mask.
    """
    K = len(c.t)
    keep = np.zeros(K, dtype=bool)
    keep[0] = keep[-1] = True
    reach = np.full(K, -1, dtype=np.int64)  # furthest good end within the window, per start
    whole = np.zeros(K, dtype=bool)  # every end of the window good (and the window short of the end)

    def good(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        _, seg, err, _ = _segments(c, a, b)
        return _segment_max(err, seg, len(a)) <= tol

    a = 0
    while a < K - 1:
        if reach[a] < 0:
            starts = np.arange(a, min(K - 1, a + block))
            n_end = np.minimum(K - 1, starts + window) - starts
            first = np.cumsum(n_end) - n_end
            aa = np.repeat(starts, n_end)
            bb = aa + 1 + np.arange(len(aa)) - np.repeat(first, n_end)
            ok = good(aa, bb)
            reach[starts] = np.maximum.reduceat(np.where(ok, bb, -1), first)  # b = a + 1 is always good
            whole[starts] = np.minimum.reduceat(ok, first) & (starts + window < K - 1)
        b = int(reach[a])
        if whole[a]:
            step, bad = 2 * window, None
            while bad is None:
                e = min(K - 1, a + step)
                if good(np.array([a]), np.array([e]))[0]:
                    b = e
                    if e == K - 1:
                        break
                    step *= 2
                else:
                    bad = e
            while bad is not None and bad - b > 1:
                e = (b + bad) // 2
                if good(np.array([a]), np.array([e]))[0]:
                    b = e
                else:
                    bad = e
        keep[b] = True
        a = b
    return keep


def _split_keys(c: _Curve, tol: float) -> np.ndarray:
    """Ramer-Douglas-Peucker from the first and last keys, every segment refined at once per pass.
    Returns a (K,) bool mask."""
    # Segments whose frames are all within the bound are final ("done"); the others are split at
    # their worst frame (and, when long, at their middle too, which bounds the number of passes by
    # about log2(K) even on curves that need most of their keys).
    keep = np.zeros(len(c.t), dtype=bool)
    keep[0] = keep[-1] = True
    done = keep.copy()
    while not done.all():
        kept = np.flatnonzero(keep)
        a, b = kept[:-1], kept[1:]
        open_ = (b - a > 1)
        open_[open_] = ~done[a[open_] + 1]
        a, b = a[open_], b[open_]
        if a.size == 0:
            break
        fr, seg, err, _ = _segments(c, a, b)
        seg_max = _segment_max(err, seg, len(a))
        ok = seg_max[seg] <= tol
        done[fr[ok]] = True
        bad = seg_max > tol
        if not bad.any():
            break
        worst = np.flatnonzero(~ok & (err == seg_max[seg]))
        worst = worst[np.r_[True, seg[worst][1:] != seg[worst][:-1]]]  # the first worst frame of each bad segment
        keep[fr[worst]] = True
        done[fr[worst]] = True
        long = (b - a > 32) & bad
        mid = (a[long] + b[long]) // 2
        keep[mid] = True
        done[mid] = True
    return keep


def _prune(c: _Curve, keep, tol):
    """Drop kept keys whose neighbours interpolate their span within the bound (alternate keys per
    pass, so removals never interact), until no key can go."""
    keep = keep.copy()
    for _ in range(8):
        removed = False
        for parity in (1, 0):
            kept = np.flatnonzero(keep)
            if len(kept) <= 2:
                return keep
            i = np.arange(1, len(kept) - 1)
            i = i[i % 2 == parity]
            if i.size == 0:
                continue
            a, b = kept[i - 1], kept[i + 1]
            _, seg, err, _ = _segments(c, a, b)
            drop = kept[i[_segment_max(err, seg, len(a)) <= tol]]
            if drop.size:
                keep[drop] = False
                removed = True
        if not removed:
            break
    return keep


def reduce_channel(times, values, kind: str, tolerance: float, *, interpolation: str = "LINEAR", reduce: bool = True) -> ReducedChannel:
    """Keep as few keys as the bound allows (see the module docstring).

    Parameters
    ----------
    times : (K,) float64, seconds, strictly increasing, ``times[0] >= 0``
    values : (K, n) float64
        Rotations as xyzw quaternions (any signs), translations in metres, scales, or morph weights.
    kind : {"rotation", "translation", "scale", "weights"}
    tolerance : float
        Bound in the kind's unit (radians, metres, scale units, weight units).
    interpolation : {"LINEAR", "CUBICSPLINE"}
        CUBICSPLINE fits each segment's two tangents to the frames it spans (least squares).
    reduce : bool
        False keeps every key (values still made hemisphere-continuous and float32).

    Returns
    -------
    ReducedChannel
    """
    if kind not in KINDS:
        raise InputError(f"reduce_channel: unknown kind {kind!r}; one of {KINDS}")
    if interpolation not in ("LINEAR", "CUBICSPLINE"):
        raise InputError(f"reduce_channel: interpolation must be 'LINEAR' or 'CUBICSPLINE', got {interpolation!r}")
    t64 = np.asarray(times, dtype=np.float64)
    v = np.asarray(values, dtype=np.float64)
    if t64.ndim != 1 or v.ndim != 2 or len(v) != len(t64) or len(t64) == 0:
        raise ShapeError(f"reduce_channel: times (K,) and values (K, n) needed, got {t64.shape} and {v.shape}")
    if not np.all(np.isfinite(v)) or not np.all(np.isfinite(t64)):
        raise InputError("reduce_channel: times and values must be finite (fill untracked frames first)")
    t32 = t64.astype(np.float32)
    if len(t32) > 1 and np.any(np.diff(t32) <= 0):
        raise InputError("reduce_channel: key times must be strictly increasing (also once rounded to float32)")
    if t32[0] < 0:
        raise InputError("reduce_channel: key times must be >= 0")
    if kind == "rotation":
        v = hemisphere_continuous(v)
    v32 = v.astype(np.float32)
    cubic = interpolation == "CUBICSPLINE"
    vr = v32.astype(np.float64)  # what is written (a viewer normalises a cubic rotation after interpolating)
    if kind == "rotation" and not cubic:
        vr = qn.quat_normalize(vr)
    t = t32.astype(np.float64)
    K = len(t)
    c = _Curve(kind, interpolation, t, v, vr, _slopes(t, vr) if cubic else None)
    tol = float(tolerance)
    if reduce and K > 2:
        # fitted tangents make segments long: front to back is cheap and keeps fewer
        keep = _greedy_keys(c, tol) if cubic else _split_keys(c, tol)
        keep = _prune(c, keep, tol)
    else:
        keep = np.ones(K, dtype=bool)
    kept = np.flatnonzero(keep)
    at_keys = qn.quat_normalize(vr[kept]) if kind == "rotation" else vr[kept]  # as a viewer shows them
    max_err = float(channel_error(kind, at_keys, v[kept]).max(initial=0.0))
    if len(kept) > 1:
        _, _, err, tangents = _segments(c, kept[:-1], kept[1:])
        max_err = max(max_err, float(err.max(initial=0.0)))
    if cubic:
        out = np.zeros((len(kept), 3, v.shape[1]), dtype=np.float32)  # first in- and last out-tangent stay 0 (unused)
        out[:, 1] = v32[kept]
        if len(kept) > 1:
            out[:-1, 2] = tangents[0]
            out[1:, 0] = tangents[1]
    else:
        out = v32[kept]
    return ReducedChannel(t32[kept], out, interpolation, kept.astype(np.int64), max_err)


def _clip_polygon(poly: list, c0: float, c1: float, rhs: float) -> list:
    """Sutherland-Hodgman: the part of a convex polygon [(a, b), ...] with c0 a + c1 b <= rhs."""
    out = []
    n = len(poly)
    for k in range(n):
        p, q = poly[k], poly[(k + 1) % n]
        fp = c0 * p[0] + c1 * p[1] - rhs
        fq = c0 * q[0] + c1 * q[1] - rhs
        if fp <= 0:
            out.append(p)
        if (fp < 0 < fq) or (fq < 0 < fp):
            s = fp / (fp - fq)
            out.append((p[0] + s * (q[0] - p[0]), p[1] + s * (q[1] - p[1])))
    return out


def linear_key_floor(times, values, tolerance: float, kind: str = "translation") -> int:
    """A lower bound on the keys of *any* LINEAR curve within ``tolerance`` of a channel.

    A continuous piecewise-linear curve with k keys (at any times, with any values, not only the
    samples') has k - 1 pieces, so its samples split into at most k - 1 runs of consecutive
    samples that each lie within the tolerance of one straight line. The fewest such runs, g, is
    found greedily (a run grows while, for every component, the lines within the tolerance band
    of its samples form a non-empty convex set in (offset, slope)), and k >= g + 1. For a
    component-wise band this is exact: a vector within ``tolerance`` (Euclidean) is within it in
    each component. Rotations are taken as rotation vectors relative to each run's first sample,
    in which slerp is a straight line and the angle is the Euclidean distance to first order in
    the run's extent (a first-order floor). :func:`reduce_channel` keeps samples as keys, so it
    needs at least as many; the floor says how far any reduction could go on noisy data.

    Parameters
    ----------
    times : (K,) float64, seconds, strictly increasing
    values : (K,) or (K, n) float64; (K, 4) xyzw unit quaternions for ``kind="rotation"``
    tolerance : float, the channel's unit (radians for rotations), >= 0
    kind : str
        ``rotation``, or anything else for plain components.

    Returns
    -------
    int, at least 1 (2 for K >= 2)
    """
    t = np.asarray(times, dtype=np.float64)
    y = np.asarray(values, dtype=np.float64)
    if y.ndim == 1:
        y = y[:, None]
    if t.ndim != 1 or y.ndim != 2 or len(y) != len(t):
        raise ShapeError(f"linear_key_floor: times (K,) and values (K,) or (K, n) of one length, got {t.shape} and {y.shape}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(y))):
        raise InputError("linear_key_floor: times and values must be finite")
    if len(t) > 1 and np.any(np.diff(t) <= 0):
        raise InputError("linear_key_floor: times must be strictly increasing")
    if not (np.isfinite(tolerance) and tolerance >= 0):
        raise InputError(f"linear_key_floor: tolerance must be a non-negative number, got {tolerance!r}")
    rotation = kind == "rotation"
    if rotation:
        if y.shape[1] != 4:
            raise ShapeError(f"linear_key_floor: rotations must be (K, 4) xyzw quaternions, got {y.shape}")
        y = hemisphere_continuous(y)
    n = len(t)
    if n <= 1:
        return n
    span = max(float(t[-1] - t[0]), 1e-12)
    runs, i = 0, 0

    def components(i: int, j: int) -> np.ndarray:
        """Samples i..j-1 as the run starting at i sees them (rotations: relative to sample i)."""
        if not rotation:
            return y[i:j]
        axis, angle = qn.quat_to_axis_angle(qn.quat_mul(qn.quat_conj(np.broadcast_to(y[i], y[i:j].shape)), y[i:j]))
        return axis * angle[:, None]

    big = 1e6 * (float(np.abs(y).max()) + (np.pi if rotation else 0.0) + tolerance + 1.0)
    while i < n:
        t0 = t[i]
        comp = components(i, min(n, i + 64))  # grown on demand: runs are short on noisy data
        polys = [[(-big, -big), (big, -big), (big, big), (-big, big)] for _ in range(comp.shape[1])]
        j = i
        while j < n:
            if j - i == len(comp):
                comp = components(i, min(n, i + 2 * len(comp)))
            dt = (t[j] - t0) / span  # slopes per clip span keep the polygons well scaled
            nxt = []
            for c, poly in enumerate(polys):
                v = comp[j - i, c]
                poly = _clip_polygon(poly, 1.0, dt, v + tolerance)
                poly = _clip_polygon(poly, -1.0, -dt, -(v - tolerance)) if poly else poly
                if not poly:
                    break
                nxt.append(poly)
            if len(nxt) < len(polys):
                break
            polys, j = nxt, j + 1
        runs += 1
        i = j
    return runs + 1
