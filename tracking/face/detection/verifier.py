"""A second stage of the eigenface score: a small neural network on the DIFS/DFFS features.

The learned score of :class:`~tracking.face.detection.eigenfaces.EigenfaceModel` is linear in its features
(the whitened face-space coordinates, their squares and leading products, the log residuals): a
single quadratic region of face space. Faces are not one region: a dark-skinned head lit from the
side, dim, against a bright wall lies far from a frontally lit pale one, and a quadratic boundary
wide enough to take both takes in the face-free windows between them. The :class:`Verifier`
re-scores the windows whose first-stage score reaches its ``gate`` with a small perceptron (one
hidden layer by default) on the same features, trained on faces against
the face-free windows that pass the gate
(:func:`tracking.face.detection.verifier_training.fit_verifier`):

``score = s1`` where ``s1 < gate``, else ``gate + softplus(v)`` with ``v`` the network's logit,

so a window rejected by the first stage always ranks below any it passes, the score is still
"higher is more face-like", and detection's local maxima, non-maximum suppression and threshold
calibration work on it unchanged. The features of every window still come from correlations
(:func:`tracking.face.detection.windows.window_stats`); the network's output is used for the gated windows
only, computed in float32 blocks of windows (no loop over windows), in numpy
(:meth:`~tracking.face.detection.eigenfaces.EigenfaceModel._score_stats`: a block's gated columns are
gathered when they are a quarter or less of it, else the network runs on every column, which costs
less than the gather). With the shipped model's lenient gate (99.9 % of the training faces) that
is a quarter to a half of a frame's windows (27 % of a 640x480 room frame's, 53 % of the
astronaut's).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from capture.errors import InputError, ShapeError

__all__ = ["Verifier"]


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
        ``(clip(phi, lo, hi) - centre) / scale`` (:class:`~tracking.face.detection.eigenfaces.FeatureWeights`).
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
