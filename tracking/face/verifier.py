"""A second stage of the eigenface score: a small neural network on the DIFS/DFFS features.

The learned score of :class:`~tracking.face.eigenfaces.EigenfaceModel` is linear in its features
(the whitened face-space coordinates, their squares and leading products, the log residuals): a
single quadratic region of face space. Faces are not one region: a dark-skinned head lit from the
side, dim, against a bright wall lies far from a frontally lit pale one, and a quadratic boundary
wide enough to take both takes in the face-free windows between them. The :class:`Verifier`
re-scores the windows whose first-stage score reaches its ``gate`` with a small perceptron (one
hidden layer by default) on the same features, trained on faces against
the face-free windows that pass the gate (:func:`fit_verifier`):

``score = s1`` where ``s1 < gate``, else ``gate + softplus(v)`` with ``v`` the network's logit,

so a window rejected by the first stage always ranks below any it passes, the score is still
"higher is more face-like", and detection's local maxima, non-maximum suppression and threshold
calibration work on it unchanged. The features of every window still come from correlations
(:func:`tracking.face.windows.window_stats`); the network's output is used for the gated windows
only, computed in float32 blocks of windows (no loop over windows), in numpy
(:meth:`~tracking.face.eigenfaces.EigenfaceModel._score_stats`: a block's gated columns are
gathered when they are a quarter or less of it, else the network runs on every column, which costs
less than the gather). With the shipped model's lenient gate (99.9 % of the training faces) that
is a quarter to a half of a frame's windows (27 % of a 640x480 room frame's, 53 % of the
astronaut's).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from capture.errors import InputError, ShapeError

__all__ = ["Verifier", "fit_verifier"]


@dataclass(frozen=True, eq=False)
class Verifier:
    """A perceptron re-scoring the windows the first stage passes.

    Attributes
    ----------
    gate : float
        First-stage score (the linear learned score) at or above which a window is re-scored.
    layers : tuple of (W, b) pairs
        ``W`` (n_in, n_out) float64, ``b`` (n_out,) float64; ReLU between layers, the last layer
        has one output (the logit). The input is the first stage's standardised features
        ``(clip(phi, lo, hi) - centre) / scale`` (:class:`~tracking.face.eigenfaces.FeatureWeights`).
    """

    gate: float
    layers: tuple

    def __post_init__(self):
        if not math.isfinite(float(self.gate)):
            raise InputError(f"verifier gate: expected a finite score, got {self.gate}")
        object.__setattr__(self, "gate", float(self.gate))
        layers = []
        n = None
        for i, (W, b) in enumerate(self.layers):
            W = np.array(W, dtype=np.float64)
            b = np.array(b, dtype=np.float64)
            if W.ndim != 2 or b.shape != (W.shape[1],) or (n is not None and W.shape[0] != n):
                raise ShapeError(f"verifier layer {i}: W {W.shape} and b {b.shape} do not chain")
            W.setflags(write=False)
            b.setflags(write=False)
            layers.append((W, b))
            n = W.shape[1]
        if not layers or n != 1:
            raise ShapeError("verifier: expected at least one layer, the last with one output")
        object.__setattr__(self, "layers", tuple(layers))

    @property
    def n_inputs(self) -> int:
        """Number of input features."""
        return int(self.layers[0][0].shape[0])

    def logit(self, Z: np.ndarray) -> np.ndarray:
        """The network's output.

        Parameters
        ----------
        Z : (N, F) float, standardised features

        Returns
        -------
        (N,) float64
        """
        Z = np.asarray(Z, dtype=np.float32)
        W0, b0 = self.layers[0]
        return self._logit_t(Z.T, W0.T.astype(np.float32), b0.astype(np.float32))

    def _logit_t(self, Zt: np.ndarray, W0t: np.ndarray, b0: np.ndarray) -> np.ndarray:
        """(n,) float64 logits of (F, n) float32 inputs, the first layer given as (W0t, b0)."""
        h = W0t @ Zt
        h += b0[:, None]
        for W, b in self.layers[1:]:
            np.maximum(h, 0.0, out=h)
            h = W.T.astype(np.float32) @ h
            h += b.astype(np.float32)[:, None]
        return h[0].astype(np.float64)

    def rescore(self, s1: np.ndarray, feats, weights, *, chunk: int = 32768) -> np.ndarray:
        """The two-stage score from first-stage scores and the features they came from.

        The windows that pass the gate are taken ``chunk`` at a time into a float32
        (features, windows) block; the standardisation is folded into the first layer, so the block
        is only clipped before the matrix products.

        Parameters
        ----------
        s1 : (...) float64, first-stage scores (NaN and -inf stay as they are)
        feats : list of F arrays shaped like ``s1``, the unclipped features; or a function
            taking flat indices into ``s1`` ((n,) int) and returning the F features of those
            windows as (n,) arrays (so a caller can compute them for the gated windows only)
        weights : FeatureWeights, the first stage's (clip range and standardisation)
        chunk : int >= 1, windows per block (bounds the memory: F x chunk x 4 bytes)

        Returns
        -------
        (...) float64
        """
        chunk = int(chunk)
        if chunk < 1:
            raise InputError(f"rescore: chunk must be at least 1, got {chunk}")
        out = np.array(s1, dtype=np.float64, copy=True)
        with np.errstate(invalid="ignore"):
            idx = np.flatnonzero(out >= self.gate)
        if idx.size == 0:
            return out
        if callable(feats):
            features_at = feats
        else:
            flat = [np.asarray(f).reshape(-1) for f in feats]

            def features_at(sel):
                return [f[sel] for f in flat]

        W0, b0 = self.layers[0]
        scale = np.asarray(weights.scale, dtype=np.float64)
        W0t = (W0 / scale[:, None]).T.astype(np.float32)
        b0f = (b0 - (np.asarray(weights.centre, dtype=np.float64) / scale) @ W0).astype(np.float32)
        lo = np.asarray(weights.lo, dtype=np.float32)[:, None]
        hi = np.asarray(weights.hi, dtype=np.float32)[:, None]
        flat_out = out.reshape(-1)
        Zt = np.empty((W0.shape[0], min(chunk, idx.size)), dtype=np.float32)
        for a in range(0, idx.size, chunk):
            sel = idx[a : a + chunk]
            Z = Zt[:, : sel.size]
            fs = features_at(sel)
            if len(fs) != len(Z):
                raise ShapeError(f"verifier: expected {len(Z)} features, got {len(fs)}")
            for k, f in enumerate(fs):
                Z[k] = f
            np.clip(Z, lo, hi, out=Z)
            flat_out[sel] = self.gate + np.logaddexp(0.0, self._logit_t(Z, W0t, b0f))
        return out


def standardised(feats: Sequence[np.ndarray], weights) -> np.ndarray:
    """(N, F) float32: features clipped and standardised like the first stage does.

    Parameters
    ----------
    feats : list of F arrays of N values (or an (N, F) array's columns)
    weights : FeatureWeights
    """
    Z = np.stack([np.asarray(f, dtype=np.float64) for f in feats], axis=-1)
    Z = (np.clip(Z, weights.lo, weights.hi) - weights.centre) / weights.scale
    return Z.astype(np.float32)


def _train_mlp(Zp: np.ndarray, Zn: np.ndarray, wn: np.ndarray, hidden: Sequence[int], epochs: int, l2: float,
               seed: int) -> tuple:
    """Class-balanced logistic loss, Adam, torch on the CPU; returns the layers as numpy (W, b)."""
    import torch

    torch.manual_seed(int(seed))
    gen = torch.Generator().manual_seed(int(seed))
    X = torch.from_numpy(np.concatenate([Zp, Zn]).astype(np.float32))
    t = torch.cat([torch.ones(len(Zp)), torch.zeros(len(Zn))])
    w = torch.from_numpy(np.concatenate([np.full(len(Zp), 0.5 / len(Zp)), 0.5 * wn / wn.sum()]).astype(np.float32))
    w = w * len(w)  # mean weight 1
    sizes = [X.shape[1], *[int(h) for h in hidden], 1]
    mods = []
    for i in range(len(sizes) - 1):
        mods.append(torch.nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            mods.append(torch.nn.ReLU())
    net = torch.nn.Sequential(*mods)
    opt = torch.optim.Adam(net.parameters(), lr=2e-3, weight_decay=l2)
    n = len(X)
    batch = max(32, min(2048, n // 16))
    steps = max(1, n // batch) * int(epochs)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
    for _ in range(int(epochs)):
        perm = torch.randperm(n, generator=gen)
        for k in range(0, max(n - batch + 1, 1), batch):
            idx = perm[k : k + batch]
            z = net(X[idx])[:, 0]
            loss = (w[idx] * torch.nn.functional.binary_cross_entropy_with_logits(z, t[idx], reduction="none")).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
    lin = [m for m in net if isinstance(m, torch.nn.Linear)]
    return tuple((m.weight.detach().double().numpy().T.copy(), m.bias.detach().double().numpy().copy()) for m in lin)


def fit_verifier(
    model,
    faces,
    mining_images: Sequence,
    *,
    negative_crops=None,
    negative_share: float = 0.3,
    gate_pass_rate: float = 0.999,
    hidden: Sequence[int] = (32,),
    epochs: int = 8,
    jitter_copies: int = 2,
    top_per_level: int = 150,
    random_per_level: int = 30,
    max_negatives: int = 600_000,
    l2: float = 1e-4,
    seed: int = 0,
):
    """Give a model with learned weights a :class:`Verifier`.

    The gate passes ``gate_pass_rate`` of the (jittered) training faces; the network learns those
    faces against the windows of the mining images that pass the gate (per pyramid level the
    ``top_per_level`` best-scoring ones, the hardest, and ``random_per_level`` others) and the
    near misses (``negative_crops`` that pass, weighing ``negative_share`` of the negatives).

    Parameters
    ----------
    model : EigenfaceModel with :attr:`~tracking.face.eigenfaces.EigenfaceModel.weights`
    faces : (N, h, w) aligned face crops (those the model was trained on)
    mining_images : as for :func:`tracking.face.train.fit_weights`
    negative_crops : (M, h, w) crops, optional
    negative_share, gate_pass_rate : float in (0, 1)
    hidden : sizes of the hidden layers
    epochs, jitter_copies, top_per_level, random_per_level, max_negatives : int
    l2 : float, weight decay
    seed : int

    Returns
    -------
    model : a copy with the verifier set (the threshold is left as it was: recalibrate it)
    notes : dict (JSON-able)
    """
    from tracking.face.detect import pyramid_levels
    from tracking.face.eigenfaces import as_crops
    from tracking.face.train import DETECT_SETTINGS, _scene, _window_features, jitter_crops

    if model.weights is None:
        raise InputError("fit_verifier: the model needs learned weights first (fit_weights)")
    if not 0.0 < gate_pass_rate < 1.0 or not 0.0 <= negative_share < 1.0:
        raise InputError(f"fit_verifier: gate_pass_rate must be in (0, 1) and negative_share in [0, 1), got "
                         f"{gate_pass_rate}, {negative_share}")
    if len(mining_images) == 0:
        raise InputError("fit_verifier: no mining images given")
    rng = np.random.default_rng([int(seed), 0x5E2])
    base = model.replace(verifier=None)
    X = as_crops(faces, model.patch_shape, name="faces")
    X = np.concatenate([X, jitter_crops(X, jitter_copies, seed + 7)])
    Fp = base.features(X)
    Fp = Fp[np.all(np.isfinite(Fp), axis=1)]
    s1p = base._combine(list(Fp.T))
    gate = float(np.quantile(s1p, 1.0 - gate_pass_rate))
    Zp = standardised(list(Fp[s1p >= gate].T), model.weights)
    neg = []
    n_levels = 0
    for i, item in enumerate(mining_images):
        g, truth = _scene(item, i)
        for lv in pyramid_levels(g, model.patch_shape, min_size=DETECT_SETTINGS["min_size"],
                                 scale_step=DETECT_SETTINGS["scale_step"]):
            n_levels += 1
            sx, sy = lv.shape[1] / g.shape[1], lv.shape[0] / g.shape[0]
            feats, ok = _window_features(base, lv, truth * np.array([sx, sy, sx, sy]))
            s = base._combine(feats)
            idx = np.flatnonzero(ok & (s >= gate))
            if len(idx) == 0:
                continue
            order = idx[np.argsort(s.ravel()[idx])[::-1]]
            top, rest = order[:top_per_level], order[top_per_level:]
            if len(rest) > random_per_level:
                rest = rng.choice(rest, random_per_level, replace=False)
            pick = np.concatenate([top, rest])
            neg.append(standardised([f.ravel()[pick] for f in feats], model.weights))
    if not neg:
        raise InputError("fit_verifier: no face-free window of the mining images passes the gate; nothing to learn from")
    Zn = np.concatenate(neg)
    if len(Zn) > max_negatives:
        Zn = Zn[rng.choice(len(Zn), max_negatives, replace=False)]
    wn = np.ones(len(Zn))
    n_near = 0
    if negative_crops is not None:
        Fq = base.features(as_crops(negative_crops, model.patch_shape, name="negative_crops"))
        Fq = Fq[np.all(np.isfinite(Fq), axis=1)]
        Fq = Fq[base._combine(list(Fq.T)) >= gate]
        n_near = len(Fq)
        if n_near:
            wn = np.concatenate([np.full(len(Zn), (1 - negative_share) / len(Zn)), np.full(n_near, negative_share / n_near)])
            Zn = np.concatenate([Zn, standardised(list(Fq.T), model.weights)])
    layers = _train_mlp(Zp, Zn, wn, hidden, epochs, l2, seed)
    ver = Verifier(gate, layers)
    vp, vn = ver.logit(Zp), ver.logit(Zn)
    notes = {
        "gate": round(gate, 5),
        "gate_pass_rate": float(gate_pass_rate),
        "hidden": [int(h) for h in hidden],
        "n_positive": int(len(Zp)),
        "n_negative_windows": int(len(Zn) - n_near),
        "n_near_misses": int(n_near),
        "n_levels": int(n_levels),
        "positive_logit_p5": round(float(np.percentile(vp, 5)), 4),
        "negative_logit_above_0": round(float(np.mean(vn > 0)), 5),
    }
    return model.replace(verifier=ver), notes
