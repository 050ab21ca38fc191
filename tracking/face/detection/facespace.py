"""Face spaces (a mean, an orthonormal basis and its variances, fitted by SVD) and the learned
feature weights of an eigenface model's score (:mod:`tracking.face.detection.eigenfaces`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from capture.arrays import readonly
from capture.errors import InputError, ShapeError

__all__ = ["FaceSpace", "FeatureWeights"]


@dataclass(frozen=True, eq=False)
class FaceSpace:
    """A linear subspace model of vectors: mean, orthonormal basis, variances, residual variance.

    Attributes
    ----------
    mean : (D,) float64
    basis : (K, D) float64, orthonormal rows in order of decreasing variance
    eigenvalues : (K,) float64, variance along each basis vector
    rho : float, mean variance per dimension outside the subspace
    """

    mean: np.ndarray
    basis: np.ndarray
    eigenvalues: np.ndarray
    rho: float

    def __post_init__(self):
        mean, basis, ev = readonly(self.mean), readonly(self.basis), readonly(self.eigenvalues)
        if mean.ndim != 1:
            raise ShapeError(f"FaceSpace.mean: expected (D,), got {mean.shape}")
        if basis.ndim != 2 or basis.shape[1] != mean.shape[0] or basis.shape[0] < 1:
            raise ShapeError(f"FaceSpace.basis: expected (K, {mean.shape[0]}) with K >= 1, got {basis.shape}")
        if ev.shape != (basis.shape[0],):
            raise ShapeError(f"FaceSpace.eigenvalues: expected ({basis.shape[0]},), got {ev.shape}")
        if not (np.all(np.isfinite(ev)) and np.all(ev > 0)):
            raise InputError("FaceSpace.eigenvalues: must be finite and positive")
        if not (np.isfinite(self.rho) and self.rho > 0):
            raise InputError(f"FaceSpace.rho: must be finite and positive, got {self.rho}")
        object.__setattr__(self, "mean", mean)
        object.__setattr__(self, "basis", basis)
        object.__setattr__(self, "eigenvalues", ev)
        object.__setattr__(self, "rho", float(self.rho))

    @property
    def n_components(self) -> int:
        return int(self.basis.shape[0])

    @classmethod
    def fit(cls, X, *, n_components: int | None, explained_variance: float | None, d_eff: int, what: str) -> tuple["FaceSpace", dict]:
        """SVD of centred rows ``X`` (N, D); ``d_eff`` dimensions share the left-out variance."""
        mu = X.mean(axis=0)
        Xc = X - mu
        if len(X) < X.shape[1]:  # fewer samples than dimensions: eigenvectors of the Gram matrix
            g, U = np.linalg.eigh(Xc @ Xc.T)
            order = np.argsort(g)[::-1]
            g, U = np.maximum(g[order], 0.0), U[:, order]
            S = np.sqrt(g)
            good = S > S[0] * 1e-9
            S, Vt = S[good], (U[:, good].T @ Xc) / S[good, None]
        else:
            _, S, Vt = np.linalg.svd(Xc, full_matrices=False)
        lam = S**2 / (len(X) - 1)
        total = float(lam.sum())
        rank = int(np.sum(lam > lam[0] * 1e-10))
        if explained_variance is not None:
            if not (0.0 < explained_variance <= 1.0):
                raise InputError(f"explained_variance: expected a fraction in (0, 1], got {explained_variance}")
            K = int(np.searchsorted(np.cumsum(lam) / total, explained_variance - 1e-12) + 1)
        else:
            K = int(n_components)
        if K < 1 or K >= min(rank, d_eff):
            raise InputError(f"{what}: need 1 <= n_components < {min(rank, d_eff)} (rank of the {len(X)} training crops), got {K}")
        rho = float(lam[K:].sum() / (d_eff - K))
        notes = {"explained_variance": float(lam[:K].sum() / total), "spectrum": [float(v) for v in lam[: min(len(lam), 40)]]}
        return cls(mu, Vt[:K], lam[:K], rho), notes

    def coordinates(self, v: np.ndarray) -> np.ndarray:
        """``y = basis @ (v - mean)``: (N, D) -> (N, K)."""
        return (v - self.mean) @ self.basis.T

    def residual(self, v: np.ndarray, y: np.ndarray) -> np.ndarray:
        """``DFFS^2 = ||v - mean||^2 - ||y||^2``: (N,) float64, clamped at a tiny positive value."""
        d = v - self.mean
        return np.maximum(np.einsum("nd,nd->n", d, d) - np.einsum("nk,nk->n", y, y), 1e-12)


@dataclass(frozen=True, eq=False)
class FeatureWeights:
    """A learned linear score over the model's DIFS/DFFS features.

    ``score = sum_f weights[f] * (clip(phi_f, lo[f], hi[f]) - centre[f]) / scale[f] + bias``

    Attributes
    ----------
    lo, hi : (F,) float64, clip range (the range of the feature on training faces, widened)
    centre, scale : (F,) float64, standardisation
    weights : (F,) float64
    bias : float
    """

    lo: np.ndarray
    hi: np.ndarray
    centre: np.ndarray
    scale: np.ndarray
    weights: np.ndarray
    bias: float

    def __post_init__(self):
        arrs = [readonly(getattr(self, k)) for k in ("lo", "hi", "centre", "scale", "weights")]
        F = arrs[0].shape
        if len(F) != 1 or any(a.shape != F for a in arrs):
            raise ShapeError(f"FeatureWeights: lo, hi, centre, scale, weights must all be (F,), got {[a.shape for a in arrs]}")
        if not all(np.all(np.isfinite(a)) for a in arrs) or not np.all(arrs[3] > 0) or not np.isfinite(self.bias):
            raise InputError("FeatureWeights: values must be finite and scales positive")
        for k, a in zip(("lo", "hi", "centre", "scale", "weights"), arrs):
            object.__setattr__(self, k, a)
        object.__setattr__(self, "bias", float(self.bias))

    @property
    def n_features(self) -> int:
        return int(self.weights.shape[0])
