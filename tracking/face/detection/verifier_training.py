"""Training the verifier (:mod:`tracking.face.detection.verifier`): a small network on the
DIFS/DFFS features, faces against the face-free windows of mining images that pass its gate.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from capture.errors import InputError
from tracking.face.detection.pixels import as_crops
from tracking.face.detection.pyramid import pyramid_levels
from tracking.face.detection.training_data import DETECT_SETTINGS, as_scene, jitter_crops, window_features
from tracking.face.detection.verifier import Verifier

__all__ = ["fit_verifier", "standardised"]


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
    model : EigenfaceModel with :attr:`~tracking.face.detection.eigenfaces.EigenfaceModel.weights`
    faces : (N, h, w) aligned face crops (those the model was trained on)
    mining_images : as for :func:`tracking.face.detection.train.fit_weights`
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
        g, truth = as_scene(item, i)
        for lv in pyramid_levels(g, model.patch_shape, min_size=DETECT_SETTINGS["min_size"],
                                 scale_step=DETECT_SETTINGS["scale_step"]):
            n_levels += 1
            sx, sy = lv.shape[1] / g.shape[1], lv.shape[0] / g.shape[0]
            feats, ok = window_features(base, lv, truth * np.array([sx, sy, sx, sy]))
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
