"""Keyframe reduction per animation channel within an error bound.

Each channel (one joint's rotation, one joint's translation, one mesh's morph weights) is reduced
on its own, so every glTF sampler gets its own key times. The reduction is Ramer-Douglas-Peucker
on the interpolation error: start from the first and last keys, evaluate the interpolation the
file will use (LINEAR: slerp for rotations, lerp otherwise; or CUBICSPLINE) at every original
frame, and while some frame is further than the bound from its original value, keep the worst
frame of each offending segment. All segments are refined together (one vectorised pass over
the channel per level), so 10,000 frames take a few milliseconds per channel. When it stops,
*every* original frame is within the bound of the reduced curve, evaluated on the float32 key
times and values that are written.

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


def _interp(kind, interpolation, t, v, m, a, b, tf):
    """Interpolate between keys ``a`` and ``b`` (index arrays) at times ``tf``."""
    dt = t[b] - t[a]
    u = (tf - t[a]) / dt
    if interpolation == "CUBICSPLINE":
        u2, u3 = u * u, u * u * u
        h00 = 2 * u3 - 3 * u2 + 1
        h10 = u3 - 2 * u2 + u
        h01 = -2 * u3 + 3 * u2
        h11 = u3 - u2
        out = h00[:, None] * v[a] + (dt * h10)[:, None] * m[a] + h01[:, None] * v[b] + (dt * h11)[:, None] * m[b]
        return qn.quat_normalize(out) if kind == "rotation" else out
    if kind == "rotation":
        return _slerp(v[a], v[b], u)
    return v[a] + u[:, None] * (v[b] - v[a])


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


def _tangents(t: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Finite-difference derivatives (per second) at every key (central inside, one-sided at the ends)."""
    m = np.zeros_like(v)
    if len(t) > 2:
        m[1:-1] = (v[2:] - v[:-2]) / (t[2:] - t[:-2])[:, None]
    if len(t) > 1:
        m[0] = (v[1] - v[0]) / (t[1] - t[0])
        m[-1] = (v[-1] - v[-2]) / (t[-1] - t[-2])
    return m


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
    m = channel.values[:, 2].astype(np.float64) if cubic else None
    i = np.clip(np.searchsorted(t, tf, side="right") - 1, 0, len(t) - 2)
    if cubic:  # the in-tangent of key i+1 is what glTF uses at the segment's end
        m_end = channel.values[:, 0].astype(np.float64)
        dt = t[i + 1] - t[i]
        u = (tf - t[i]) / dt
        u2, u3 = u * u, u * u * u
        out = ((2 * u3 - 3 * u2 + 1)[:, None] * v[i] + (dt * (u3 - 2 * u2 + u))[:, None] * m[i]
               + (-2 * u3 + 3 * u2)[:, None] * v[i + 1] + (dt * (u3 - u2))[:, None] * m_end[i + 1])
        return qn.quat_normalize(out) if kind == "rotation" else out
    return _interp(kind, "LINEAR", t, v, None, i, i + 1, tf)


def _span_errors(kind, interpolation, t, v, vr, m, a, b):
    """For each pair (a[i], b[i]) of key indices, the largest error over the frames strictly between."""
    n = b - a - 1
    ok = n > 0
    out = np.zeros(len(a))
    if not ok.any():
        return out
    a, b, n = a[ok], b[ok], n[ok]
    starts = np.r_[0, np.cumsum(n)[:-1]]
    fr = np.arange(n.sum()) - np.repeat(starts, n) + np.repeat(a + 1, n)
    aa, bb = np.repeat(a, n), np.repeat(b, n)
    err = channel_error(kind, _interp(kind, interpolation, t, vr, m, aa, bb, t[fr]), v[fr])
    out[ok] = np.maximum.reduceat(err, starts)
    return out


def _prune(kind, interpolation, t, v, vr, m, keep, tol):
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
            e = _span_errors(kind, interpolation, t, v, vr, m, kept[i - 1], kept[i + 1])
            drop = kept[i[e <= tol]]
            if drop.size:
                keep[drop] = False
                removed = True
        if not removed:
            break
    return keep


def _max_error(kind, interpolation, t, v, vr, m, kept):
    e_keys = float(channel_error(kind, vr[kept], v[kept]).max(initial=0.0))
    if len(kept) < 2:
        return e_keys
    return max(e_keys, float(_span_errors(kind, interpolation, t, v, vr, m, kept[:-1], kept[1:]).max(initial=0.0)))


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
    vr = v32.astype(np.float64)  # what is written
    if kind == "rotation":
        vr = qn.quat_normalize(vr)
    t = t32.astype(np.float64)
    K = len(t)
    cubic = interpolation == "CUBICSPLINE"
    m = _tangents(t, vr).astype(np.float32).astype(np.float64) if cubic else None
    keep = np.zeros(K, dtype=bool)
    keep[0] = keep[-1] = True
    tol = float(tolerance)
    if not reduce or K <= 2:
        keep[:] = True
    # Segments whose frames are all within the bound are final ("done"); the others are split at
    # their worst frame (and, when long, at their middle too, which bounds the number of passes by
    # about log2(K) even on curves that need most of their keys).
    done = keep.copy()
    max_err = 0.0
    while not done.all():
        kept = np.flatnonzero(keep)
        free = np.flatnonzero(~done)
        seg = np.searchsorted(kept, free, side="right") - 1
        a, b = kept[seg], kept[seg + 1]
        err = channel_error(kind, _interp(kind, interpolation, t, vr, m, a, b, t[free]), v[free])
        new_group = np.r_[True, seg[1:] != seg[:-1]]
        starts = np.flatnonzero(new_group)
        group = np.cumsum(new_group) - 1
        seg_max = np.maximum.reduceat(err, starts)
        ok = seg_max[group] <= tol
        if ok.any():
            max_err = max(max_err, float(err[ok].max()))
            done[free[ok]] = True
        bad_seg = np.flatnonzero(seg_max > tol)
        if bad_seg.size == 0:
            break
        worst = np.flatnonzero((err == seg_max[group]) & ~ok)
        g = group[worst]
        worst = worst[np.r_[True, g[1:] != g[:-1]]]
        keep[free[worst]] = True
        done[free[worst]] = True
        mid = (a[worst] + b[worst]) // 2
        long = (b[worst] - a[worst]) > 32
        keep[mid[long]] = True
        done[mid[long]] = True
    if reduce and K > 2:
        keep = _prune(kind, interpolation, t, v, vr, m, keep, tol)
    kept = np.flatnonzero(keep)
    max_err = _max_error(kind, interpolation, t, v, vr, m, kept)
    if cubic:
        out = np.stack([m[kept], vr[kept], m[kept]], axis=1).astype(np.float32)
        out[0, 0] = 0.0  # first in-tangent and last out-tangent SHOULD be zero (unused anyway)
        out[-1, 2] = 0.0
        if kind == "rotation":
            out[:, 1] = v32[kept]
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
