"""Training an MB-LBP cascade (:class:`~tracking.face.detection.cascade.LBPCascade`) by Gentle AdaBoost.

Each weak classifier is a stump on one feature's 8-bit code: the 256 codes split into two sets,
each with its own value. For squared loss the best split of categories is found by sorting
them by their weighted mean response and trying every cut of that order (Breiman's rule for a
binary response), so a round costs two weighted histograms per feature. A stage adds stumps
until, at the threshold that keeps ``hit_rate`` of its positives, it passes at most
``max_false_alarm`` of its negatives. Every stage after the first is trained on the positives
the cascade so far passes and on fresh negatives it passes (bootstrapping: ``mine``).

"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np

from capture.errors import InputError, ShapeError
from tracking.face.detection.cascade import LBPCascade, Stage, all_features, lbp_codes

__all__ = ["fit_stage", "fit_cascade"]


def _best_stumps(codes_t: np.ndarray, feats: np.ndarray, wy: np.ndarray, w: np.ndarray):
    """The best categorical stump of each feature in ``feats``: (gain, subset (256,) bool, vL, vR)
    of the best feature. ``codes_t``: (F, N) uint8 codes, feature-major; ``wy`` the signed and ``w``
    the plain weights (N,)."""
    S = np.empty((len(feats), 256))
    Wt = np.empty((len(feats), 256))
    for k, f in enumerate(feats):
        c = codes_t[f]
        S[k] = np.bincount(c, weights=wy, minlength=256)
        Wt[k] = np.bincount(c, weights=w, minlength=256)
    m = np.where(Wt > 0, S / np.where(Wt > 0, Wt, 1.0), 0.0)
    order = np.argsort(-m, axis=1, kind="stable")
    Ss = np.take_along_axis(S, order, axis=1).cumsum(axis=1)
    Ws = np.take_along_axis(Wt, order, axis=1).cumsum(axis=1)
    St, Wtot = Ss[:, -1:], Ws[:, -1:]
    SL, WL = Ss[:, :-1], Ws[:, :-1]
    SR, WR = St - SL, Wtot - WL
    eps = 1e-12
    gain = np.where((WL > eps) & (WR > eps), SL**2 / np.maximum(WL, eps) + SR**2 / np.maximum(WR, eps), -np.inf)
    cut = np.argmax(gain, axis=1)
    g = gain[np.arange(len(feats)), cut]
    best = int(np.argmax(g))
    k = int(cut[best])
    subset = np.zeros(256, bool)
    subset[order[best, : k + 1]] = True
    vL = float(SL[best, k] / WL[best, k])
    vR = float(SR[best, k] / WR[best, k])
    return float(g[best]), int(feats[best]), subset, vL, vR


def fit_stage(
    codes_pos: np.ndarray,
    codes_neg: np.ndarray,
    *,
    hit_rate: float = 0.995,
    max_false_alarm: float = 0.5,
    max_weak: int = 60,
    features_per_round: int | None = 2000,
    groups: np.ndarray | None = None,
    seed: int = 0,
) -> tuple[Stage, dict]:
    """One boosted stage (Gentle AdaBoost of categorical stumps).

    Parameters
    ----------
    codes_pos : (P, F) uint8, :func:`~tracking.face.detection.cascade.lbp_codes` of the positive windows
    codes_neg : (Q, F) uint8, of the negative windows
    hit_rate : float in (0, 1]
        Fraction of the positives the stage's threshold keeps.
    max_false_alarm : float in (0, 1)
        The stage stops adding stumps once it passes at most this fraction of the negatives.
    max_weak : int, most stumps
    features_per_round : int, optional
        Features tried per stump (a random subset; None: all).
    groups : (P,) int, optional
        A group label per positive (e.g. rendered scenes and real face crops): each group starts
        with the same total weight, and the threshold keeps ``hit_rate`` of every group, so a
        small group is not traded away for a large one.
    seed : int

    Returns
    -------
    stage : Stage
    notes : dict: stumps, hit rate (of every group) and false-alarm rate on its training windows
    """
    P, Q = len(codes_pos), len(codes_neg)
    if P == 0 or Q == 0:
        raise InputError(f"fit_stage: need positives and negatives, got {P} and {Q}")
    if codes_pos.shape[1] != codes_neg.shape[1]:
        raise ShapeError(f"fit_stage: codes of {codes_pos.shape[1]} and {codes_neg.shape[1]} features")
    if not (0 < hit_rate <= 1 and 0 < max_false_alarm < 1):
        raise InputError(f"fit_stage: hit_rate in (0, 1] and max_false_alarm in (0, 1), got {hit_rate}, {max_false_alarm}")
    rng = np.random.default_rng(seed)
    F = codes_pos.shape[1]
    codes_t = np.ascontiguousarray(np.concatenate([codes_pos, codes_neg]).T)
    y = np.concatenate([np.ones(P), -np.ones(Q)])
    groups = np.zeros(P, np.intp) if groups is None else np.asarray(groups).reshape(-1)
    if groups.shape != (P,):
        raise ShapeError(f"groups: expected one label per positive ({P}), got {groups.shape}")
    labels, counts = np.unique(groups, return_counts=True)
    wp = np.empty(P)
    for g, n in zip(labels, counts):
        wp[groups == g] = 0.5 / len(labels) / n
    w = np.concatenate([wp, np.full(Q, 0.5 / Q)])
    fsum = np.zeros(P + Q)
    feats, subs, leaves = [], [], []
    thr, fa = -np.inf, 1.0
    members = [np.flatnonzero(groups == g) for g in labels]
    keeps = [int(math.floor((1.0 - hit_rate) * len(m))) for m in members]
    for _ in range(int(max_weak)):
        cand = np.arange(F) if features_per_round is None or features_per_round >= F else \
            rng.choice(F, int(features_per_round), replace=False)
        _, f, sub, vL, vR = _best_stumps(codes_t, cand, w * y, w)
        h = np.where(sub[codes_t[f]], vL, vR)
        fsum += h
        w = w * np.exp(-y * h)
        w /= w.sum()
        feats.append(f)
        subs.append(sub)
        leaves.append((vL, vR))
        thr = min(float(np.sort(fsum[m])[min(k, len(m) - 1)]) for m, k in zip(members, keeps))
        fa = float(np.mean(fsum[P:] >= thr))
        if fa <= max_false_alarm:
            break
    # a hair under the kept positive with the lowest sum: OpenCV sums in single precision
    thr -= 1e-4 * max(1.0, abs(thr))
    stage = Stage(np.array(feats), np.array(subs), np.array(leaves), thr)
    notes = {"stumps": len(feats), "hit_rate": float(np.mean(fsum[:P] >= thr)), "false_alarm": fa,
             "positives": P, "negatives": Q}
    if len(labels) > 1:
        notes["group_hit_rates"] = {str(g): float(np.mean(fsum[m] >= thr)) for g, m in zip(labels, members)}
    return stage, notes


def fit_cascade(
    positives: np.ndarray,
    mine: Callable[[LBPCascade | None, int], np.ndarray],
    *,
    n_stages: int = 12,
    n_negatives: int = 20000,
    hit_rate: float = 0.995,
    max_false_alarm: float = 0.5,
    max_weak: int = 60,
    features_per_round: int | None = 2000,
    rects: np.ndarray | None = None,
    groups: np.ndarray | None = None,
    min_negatives: int = 200,
    seed: int = 0,
    progress: Callable[[str], None] | None = None,
) -> tuple[LBPCascade, dict]:
    """A cascade trained stage by stage with bootstrapped negatives.

    Parameters
    ----------
    positives : (P, h, w) uint8 windows the cascade must pass
    mine : function (cascade or None, n) -> (Q, h, w) uint8
        Up to ``n`` negative windows the given cascade passes (None: any negative windows);
        fewer (or none) when there are no more. Training stops when fewer than
        ``min_negatives`` come back.
    n_stages : int, most boosted stages (after the pass-all first stage)
    n_negatives : int, negatives per stage
    hit_rate, max_false_alarm, max_weak, features_per_round, groups
        See :func:`fit_stage` (``groups``: one label per positive).
    rects : (F, 4) int, optional; the features (default :func:`~tracking.face.detection.cascade.all_features`)
    seed : int
    progress : function (str) -> None, optional; called with a line per stage

    Returns
    -------
    cascade : LBPCascade (its ``info`` holds the notes)
    notes : dict: per stage its stumps, hit rate, false alarm, and the negatives mined
    """
    pos = np.asarray(positives)
    if pos.ndim != 3 or pos.dtype != np.uint8 or len(pos) == 0:
        raise ShapeError(f"positives: expected (P, h, w) uint8 windows, got {pos.shape} {pos.dtype}")
    window = pos.shape[1:]
    rects = all_features(window) if rects is None else np.asarray(rects, np.int64)
    codes_pos = lbp_codes(pos, rects)
    groups = np.zeros(len(pos), np.intp) if groups is None else np.asarray(groups).reshape(-1)
    if groups.shape != (len(pos),):
        raise ShapeError(f"groups: expected one label per positive ({len(pos)}), got {groups.shape}")
    stages: list = []
    per_stage = []
    cascade = None
    for s in range(int(n_stages)):
        t0 = time.perf_counter()
        neg = np.asarray(mine(cascade, int(n_negatives)))
        if len(neg) < min_negatives:
            per_stage.append({"stopped": f"only {len(neg)} negatives pass the cascade"})
            break
        codes_neg = lbp_codes(neg.astype(np.uint8), rects)
        if cascade is not None:  # the positives the cascade so far keeps
            kept = LBPCascade(window, rects, tuple(stages)).passes(codes_pos)
            codes_pos, groups = codes_pos[kept], groups[kept]
        stage, notes = fit_stage(codes_pos, codes_neg, hit_rate=hit_rate, max_false_alarm=max_false_alarm,
                                 max_weak=max_weak, features_per_round=features_per_round, groups=groups, seed=seed + s)
        stages.append(stage)
        cascade = _compact(window, rects, stages)
        notes["seconds"] = round(time.perf_counter() - t0, 1)
        per_stage.append(notes)
        if progress is not None:
            progress(f"stage {s + 1}: {notes['stumps']} stumps, hit rate {notes['hit_rate']:.4f}, false alarm "
                     f"{notes['false_alarm']:.3f} on {notes['negatives']} negatives ({notes['seconds']} s); "
                     f"{len(cascade.rects)} features")
    if cascade is None:
        raise InputError("fit_cascade: no negatives to train on")
    info = {"stages": per_stage, "positives": int(len(pos)), "hit_rate": hit_rate, "max_false_alarm": max_false_alarm}
    return LBPCascade(cascade.window, cascade.rects, cascade.stages, info), info


def _compact(window, rects: np.ndarray, stages: list) -> LBPCascade:
    """A cascade holding only the features its stages use (indices remapped)."""
    used = sorted({int(f) for st in stages for f in st.features})
    remap = {f: i for i, f in enumerate(used)}
    out = [Stage(np.array([remap[int(f)] for f in st.features]), st.subsets, st.leaves, st.threshold) for st in stages]
    return LBPCascade(window, rects[used], tuple(out))
