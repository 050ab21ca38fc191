"""Eigenfaces: face spaces from the SVD of contrast-normalised face crops, and a face score.

A face crop of ``h x w`` pixels is a vector of ``D = h * w`` grey values. Before anything else it
is *contrast-normalised*: the best-fitting brightness plane (``detrend="plane"``; the mean alone
with ``detrend="mean"``) is removed and the rest is scaled to unit RMS, so the crop becomes a point
``x_n`` with ``||x_n||^2 = D`` that does not depend on brightness, contrast or a linear lighting
gradient across the crop (Turk & Pentland 1991; Sung & Poggio 1998 for the plane).

Two face spaces are fitted by SVD to the normalised training crops:

- the **intensity** face space: mean ``mu``, ``K`` eigenfaces (rows of ``basis``) and their
  variances ``eigenvalues``;
- optionally a **Laplacian** face space of the same kind on ``lap(x_n)``, the 5-point Laplacian of
  the normalised crop on its ``(h-2) x (w-2)`` interior (the "edge" content: eyes, brows, nostrils,
  lips), which no brightness plane changes.

For each space a crop has coordinates ``y = basis @ (v - mean)``, a distance *in* face space
``DIFS = sum_i y_i^2 / eigenvalues_i`` and a residual energy ``DFFS^2 = ||v - mean||^2 - ||y||^2``
(distance *from* face space). The Moghaddam & Pentland (1997) maximum-likelihood score
:meth:`EigenfaceModel.log_likelihood` combines them as ``-(DIFS + DFFS^2 / rho) / D`` with ``rho``
the mean variance left outside the space.

:meth:`EigenfaceModel.score` is that log-likelihood until the model is given **feature weights**
(:class:`FeatureWeights`, fitted by :func:`tracking.face.detection.train.fit_weights` on faces against
face-free windows): then the score is a learned linear combination of the same DIFS and DFFS terms
per component -- ``y_i / sqrt(lambda_i)``, its square, ``log(DFFS^2 / rho)`` and its square, for
both spaces, and the Laplacian energy ``log(||lap(x_n)||^2 / D_L)`` and its square -- each clipped to
the range seen on training faces. The ML score is the special case with weights
``-1 / D`` on the squared intensity terms and ``-exp(.) / D`` on the residual; the learned weights
keep its form and only re-balance it (they learn, for instance, that a window that is *too smooth*
-- a small residual and little Laplacian energy -- is not a face, which the ML score gets backwards).
A model may add a **verifier** (:mod:`tracking.face.detection.verifier`): a small network on the same
features that re-scores the windows whose linear score reaches its gate (a face space holds more
than one kind of face, and one quadratic region cannot take them all without the face-free windows
between them). Higher is more face-like. Crops whose detrended RMS is below ``min_std`` score
``-inf``; crops with NaN score NaN.

Because normalisation is a projection and a scale, and the Laplacian is linear, every feature of
*every* window of an image follows from correlations of the image (and of its Laplacian) with fixed
kernels -- the eigenfaces, the mean faces, two ramps -- and three box sums:
:func:`tracking.face.detection.windows.score_map` computes them all at once (FFTs, or direct convolutions on a
coarse grid), no loop over windows, and agrees with :meth:`EigenfaceModel.score` on every window;
:func:`tracking.face.detection.detect.detect` scans a pyramid of such maps. The learned score may also use
products of the leading whitened coordinates (:attr:`EigenfaceModel.cross_components`), which
follow from the same maps.

Grey values: images and crops are converted by :func:`as_grey` (uint8 / 255, uint16 / 65535,
float as given; colour is BGR or BGRA as OpenCV reads it). A model with a ``log_offset`` ``c``
works on ``log(max(g, 0) + c)`` instead of the grey values ``g`` (:func:`tone`), before anything
else: lighting multiplies the skin's reflectance, so in the log domain a light from the side adds
a smooth shading term (mostly removed with the brightness plane) instead of scaling the contrast of
the shadowed half of the face down to nothing. The transform is per pixel, so detection applies it
to each pyramid level and every window still follows from correlations.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from capture.errors import InputError, ShapeError
from tracking.face.detection.facespace import FaceSpace, FeatureWeights
from tracking.face.detection.pixels import DETRENDS, _as_log_offset, _as_mask, _laplacian_mask, _nuisance, as_crops, laplacian, normalise, tone
from tracking.face.detection.verifier import Verifier

__all__ = ["EigenfaceModel"]


# ----------------------------------------------------------------------------------------------
# the model


@dataclass(frozen=True, eq=False)
class EigenfaceModel:
    """A face model: intensity (and Laplacian) face spaces on contrast-normalised crops, a score.

    Attributes
    ----------
    patch_shape : (h, w) int
        Crop size in pixels.
    intensity : FaceSpace
        On normalised crops (vectors of D = h * w, zero outside the mask).
    laplacian : FaceSpace or None
        On the Laplacian of normalised crops ((h - 2) * (w - 2), zero outside the interior of
        the mask).
    weights : FeatureWeights or None
        Learned feature weights of :meth:`score` (None: the ML score of the intensity space).
    detrend : {"plane", "mean"}
        What normalisation removes before scaling.
    min_std : float, grey-value units (0..1 for uint8 images / 255)
        Windows whose detrended RMS is lower are too flat to tell and score ``-inf``. The
        default 0.01 (2.5 of 255 grey levels) keeps a dark face in dim light in front of a wall
        of about its own luminance (RMS 0.02-0.04), which 0.035 threw away.
    threshold : float
        Detection threshold on :meth:`score`; NaN when not calibrated.
    info : mapping
        Training notes (sources, counts, spectra, calibration); JSON-able.
    mask : (h, w) bool or None
        The pixels of a window the model looks at (None: all); e.g. an ellipse on the face, so
        that the background around a head does not count.
    cross_components : int
        The learned score also sees the products ``z_i z_j`` (i < j) of the first this many
        whitened coordinates of each face space: a full quadratic there instead of a diagonal one,
        so it can model how face-free windows are spread inside the face space (0: none).
    verifier : tracking.face.detection.verifier.Verifier or None
        A second stage of the learned score (needs :attr:`weights`): windows whose linear score
        reaches the verifier's gate are re-scored by a small network on the same features (see
        :mod:`tracking.face.detection.verifier`). :meth:`score` and detection both use it.
    log_offset : float or None
        None: the model works on grey values. A number ``c > 0``: on ``log(max(g, 0) + c)``
        (:func:`tone`), applied to crops and to every pyramid level before normalisation (then
        :attr:`min_std` is in those log units). A prefilter has the same.
    prefilter : EigenfaceModel or None
        A cheap first stage for detection (a cascade): a small model on windows of half the size
        (``(h // 2, w // 2)``, the window's top-left ``2 h' x 2 w'`` pixels averaged over 2 x 2
        blocks) with its own weights and a threshold set to pass nearly every face this model
        finds. :func:`tracking.face.detection.detect.detect` scans each pyramid level at half resolution
        with it and scores only its local maxima with this model. :meth:`score` ignores it.
    """

    patch_shape: tuple[int, int]
    intensity: FaceSpace
    laplacian: FaceSpace | None = None
    weights: FeatureWeights | None = None
    detrend: str = "plane"
    min_std: float = 0.01
    threshold: float = float("nan")
    info: Mapping[str, Any] = field(default_factory=dict)
    mask: np.ndarray | None = None
    cross_components: int = 0
    prefilter: "EigenfaceModel | None" = None
    log_offset: float | None = None
    verifier: Verifier | None = None

    def __post_init__(self):
        h, w = (int(v) for v in self.patch_shape)
        if h < 5 or w < 5:
            raise ShapeError(f"patch_shape: expected at least 5 x 5, got {self.patch_shape}")
        if self.intensity.mean.shape != (h * w,):
            raise ShapeError(f"intensity: expected vectors of {h * w} = {h} x {w}, got {self.intensity.mean.shape}")
        if self.laplacian is not None and self.laplacian.mean.shape != ((h - 2) * (w - 2),):
            raise ShapeError(f"laplacian: expected vectors of {(h - 2) * (w - 2)}, got {self.laplacian.mean.shape}")
        if self.detrend not in DETRENDS:
            raise InputError(f"detrend: expected one of {DETRENDS}, got {self.detrend!r}")
        if not (np.isfinite(self.min_std) and self.min_std >= 0):
            raise InputError(f"min_std: expected a finite number >= 0, got {self.min_std}")
        object.__setattr__(self, "patch_shape", (h, w))
        mask = _as_mask(self.mask, (h, w)).copy()
        mask.setflags(write=False)
        object.__setattr__(self, "mask", mask)
        object.__setattr__(self, "_Q", _nuisance(mask, self.detrend))
        object.__setattr__(self, "_lap_mask", _laplacian_mask(mask))
        object.__setattr__(self, "min_std", float(self.min_std))
        object.__setattr__(self, "log_offset", _as_log_offset(self.log_offset))
        if self.verifier is not None:
            if not isinstance(self.verifier, Verifier) or self.weights is None:
                raise InputError("verifier: expected a tracking.face.detection.verifier.Verifier, on a model with learned weights")
        nc = int(self.cross_components)
        if nc < 0 or nc > self.intensity.n_components:
            raise InputError(f"cross_components: expected 0..{self.intensity.n_components}, got {self.cross_components}")
        object.__setattr__(self, "cross_components", nc)
        object.__setattr__(self, "threshold", float(self.threshold))
        object.__setattr__(self, "info", dict(self.info))
        if self.weights is not None and self.weights.n_features != self.n_features:
            raise ShapeError(f"weights: expected {self.n_features} features for this model, got {self.weights.n_features}")
        if self.verifier is not None and self.verifier.n_inputs != self.n_features:
            raise ShapeError(f"verifier: expected {self.n_features} inputs for this model, got {self.verifier.n_inputs}")
        if self.prefilter is not None:
            pf = self.prefilter
            if not isinstance(pf, EigenfaceModel) or pf.prefilter is not None or pf.weights is None or math.isnan(pf.threshold):
                raise InputError("prefilter: expected an EigenfaceModel with weights and a threshold, and no prefilter of its own")
            if pf.log_offset != self.log_offset:
                raise InputError(f"prefilter: its log_offset {pf.log_offset} differs from the model's {self.log_offset}")
            if pf.patch_shape != (h // 2, w // 2):
                raise ShapeError(f"prefilter: its window must be {(h // 2, w // 2)} (half of {self.patch_shape}), got {pf.patch_shape}")
        object.__setattr__(self, "_fft_cache", {})
        inv = [1.0 / np.sqrt(sp.eigenvalues) for sp in (self.intensity, self.laplacian) if sp is not None]
        object.__setattr__(self, "_inv_sqrt_ev", tuple(v.astype(np.float32) for v in inv))

    # ------------------------------------------------------------------ properties

    @property
    def n_components(self) -> int:
        """K, the number of intensity eigenfaces."""
        return self.intensity.n_components

    @property
    def n_laplacian_components(self) -> int:
        """K_L, the number of Laplacian eigenfaces (0 without a Laplacian space)."""
        return 0 if self.laplacian is None else self.laplacian.n_components

    @property
    def dim(self) -> int:
        """D = h * w, the length of a crop vector."""
        return int(self.patch_shape[0] * self.patch_shape[1])

    @property
    def n_mask(self) -> int:
        """Pixels inside the mask: the squared norm of a normalised crop."""
        return int(self.mask.sum())

    @property
    def n_features(self) -> int:
        """Number of features of :meth:`features`."""
        f = 2 * self.n_components + 2 + self._n_cross(self.n_components)
        if self.laplacian is not None:
            f += 2 * self.n_laplacian_components + 4 + self._n_cross(self.n_laplacian_components)
        return f

    def _n_cross(self, k: int) -> int:
        c = min(self.cross_components, k)
        return c * (c - 1) // 2

    @property
    def eigenfaces(self) -> np.ndarray:
        """(K, h, w) float64: the intensity eigenfaces as images."""
        return self.intensity.basis.reshape(self.n_components, *self.patch_shape)

    @property
    def mean_face(self) -> np.ndarray:
        """(h, w) float64: the mean normalised face."""
        return self.intensity.mean.reshape(self.patch_shape)

    # ------------------------------------------------------------------ fitting

    @classmethod
    def fit(
        cls,
        crops,
        *,
        n_components: int | None = None,
        explained_variance: float | None = None,
        n_laplacian_components: int = 0,
        detrend: str = "plane",
        min_std: float = 0.01,
        mask=None,
        info: Mapping[str, Any] | None = None,
        log_offset: float | None = None,
    ) -> "EigenfaceModel":
        """Fit the face spaces to aligned face crops by SVD (no feature weights, no threshold).

        Parameters
        ----------
        crops : (N, h, w) grey or (N, h, w, 3) BGR crops (see :func:`as_crops`), N >= 3, all
            aligned the same way.
        n_components : int, optional
            Intensity eigenfaces kept.
        explained_variance : float in (0, 1], optional
            Or keep the fewest intensity eigenfaces that explain this fraction of the variance.
            Default (neither given): 5 components.
        n_laplacian_components : int
            Laplacian eigenfaces kept (0: no Laplacian space).
        detrend : {"plane", "mean"}
        min_std : float, grey-value units (log units with ``log_offset``)
            Training crops flatter than this are dropped; stored for scoring.
        mask : (h, w) bool, optional
            The pixels of a crop the model uses (default all).
        info : mapping, optional
            Extra notes stored in the model.
        log_offset : float > 0, optional
            Work on ``log(max(g, 0) + log_offset)`` (see :attr:`log_offset`); default grey values.

        Returns
        -------
        EigenfaceModel
        """
        X0 = as_crops(crops, name="crops")
        N, h, w = X0.shape
        if h < 5 or w < 5:
            raise ShapeError(f"crops: expected crops of at least 5 x 5 pixels, got {h} x {w}")
        if n_components is not None and explained_variance is not None:
            raise InputError("give n_components or explained_variance, not both")
        m = _as_mask(mask, (h, w))
        log_offset = _as_log_offset(log_offset)
        X, rms = normalise(tone(X0, log_offset), detrend, min_std, m)
        keep = np.all(np.isfinite(X), axis=1)
        X = X[keep]
        if len(X) < 3:
            raise InputError(f"crops: need at least 3 crops with contrast above min_std={min_std}, got {len(X)} of {N}")
        q = 3 if detrend == "plane" else 1
        # normalised crops lie on a sphere in the (n_mask - q)-dimensional complement of the
        # nuisance space: n_mask - q - 1 dimensions share the variance
        d_eff = int(m.sum()) - q - 1
        inten, notes_i = FaceSpace.fit(X, n_components=5 if (n_components is None and explained_variance is None) else n_components,
                                       explained_variance=explained_variance, d_eff=d_eff, what="n_components")
        lap, notes_l = None, {}
        if n_laplacian_components:
            L = (laplacian(X.reshape(-1, h, w)) * _laplacian_mask(m)).reshape(len(X), -1)
            lap, notes_l = FaceSpace.fit(L, n_components=int(n_laplacian_components), explained_variance=None,
                                         d_eff=min(int(_laplacian_mask(m).sum()), d_eff), what="n_laplacian_components")
        notes = {
            "n_training_crops": int(len(X)),
            "n_dropped_flat": int(N - len(X)),
            "intensity": notes_i,
        }
        if lap is not None:
            notes["laplacian"] = notes_l
        notes.update(dict(info or {}))
        return cls((h, w), inten, lap, None, detrend, min_std, float("nan"), notes, None if mask is None else m,
                   log_offset=log_offset)

    def replace(self, **changes) -> "EigenfaceModel":
        """A copy with some fields changed (``weights``, ``threshold``, ``info``, ...)."""
        fields = {k: getattr(self, k) for k in ("patch_shape", "intensity", "laplacian", "weights", "detrend", "min_std", "threshold", "info", "mask", "cross_components", "prefilter", "log_offset", "verifier")}
        fields.update(changes)
        return EigenfaceModel(**fields)

    def with_threshold(self, threshold: float, **info) -> "EigenfaceModel":
        """A copy with the detection threshold set and notes added to :attr:`info`."""
        notes = dict(self.info)
        notes.update(info)
        return self.replace(threshold=float(threshold), info=notes)

    # ------------------------------------------------------------------ per-patch

    def _patches(self, patches) -> np.ndarray:
        """(N, h, w) float64 patches in the model's units (grey values, or their :func:`tone`)."""
        return tone(self._grey_patches(patches), self.log_offset)

    def _grey_patches(self, patches) -> np.ndarray:
        p = np.asarray(patches)
        if p.ndim == 2 and p.shape == self.patch_shape:
            p = p[None]
        if p.ndim != 3 or p.shape[1:] != self.patch_shape:
            raise ShapeError(f"patches: expected (N, {self.patch_shape[0]}, {self.patch_shape[1]}), got shape {p.shape}")
        if p.dtype == np.uint8:
            return p.astype(np.float64) / 255.0
        if p.dtype == np.uint16:
            return p.astype(np.float64) / 65535.0
        if not (np.issubdtype(p.dtype, np.floating) or np.issubdtype(p.dtype, np.integer)):
            raise InputError(f"patches: unsupported dtype {p.dtype}")
        return p.astype(np.float64)

    def normalise(self, patches) -> np.ndarray:
        """Contrast-normalised patches.

        Parameters
        ----------
        patches : (N, h, w) grey values (uint8 / 255, uint16 / 65535, float as is)

        Returns
        -------
        x : (N, D) float64, rows of squared norm :attr:`n_mask` (0 outside the mask); NaN rows for
            flat (RMS < min_std) or NaN patches
        """
        return self._normalised(self._patches(patches))

    def _normalised(self, p: np.ndarray) -> np.ndarray:
        """:meth:`normalise` of patches already in the model's units (:meth:`_patches`)."""
        x, _ = normalise(p, self.detrend, self.min_std, self.mask)
        return x

    def project(self, patches) -> np.ndarray:
        """Intensity face-space coordinates ``y = basis @ (x_n - mean)``.

        Parameters
        ----------
        patches : (N, h, w) grey values

        Returns
        -------
        y : (N, K) float64 (NaN rows for flat or NaN patches)
        """
        return self.intensity.coordinates(self.normalise(patches))

    def reconstruct(self, coefficients) -> np.ndarray:
        """Normalised patches from intensity face-space coordinates.

        Parameters
        ----------
        coefficients : (N, K) float64

        Returns
        -------
        x : (N, h, w) float64, normalised units
        """
        y = np.asarray(coefficients, dtype=np.float64)
        if y.ndim != 2 or y.shape[1] != self.n_components:
            raise ShapeError(f"coefficients: expected (N, {self.n_components}), got {y.shape}")
        return (self.intensity.mean + y @ self.intensity.basis).reshape(len(y), *self.patch_shape)

    def distances(self, patches) -> tuple[np.ndarray, np.ndarray]:
        """Distance in and distance from the intensity face space.

        Parameters
        ----------
        patches : (N, h, w) grey values

        Returns
        -------
        difs : (N,) float64, ``sum_i y_i^2 / eigenvalues_i`` (squared Mahalanobis distance)
        dffs : (N,) float64, residual norm ``||x_n - mean - basis.T y||`` (normalised units)
        """
        return self._distances(self.normalise(patches))

    def _distances(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        y = self.intensity.coordinates(x)
        difs = np.sum(y**2 / self.intensity.eigenvalues, axis=1)
        return difs, np.sqrt(self.intensity.residual(x, y))

    def log_likelihood(self, patches) -> np.ndarray:
        """The Moghaddam-Pentland ML score ``-(DIFS + DFFS^2 / rho) / D`` of the intensity space.

        Parameters
        ----------
        patches : (N, h, w) grey values

        Returns
        -------
        score : (N,) float64 (about -1 for a typical training face; -inf flat, NaN for NaN patches)
        """
        p = self._patches(patches)
        difs, dffs = self._distances(self._normalised(p))
        return self._finish(-(difs + dffs**2 / self.intensity.rho) / self.n_mask, p)

    def _stats(self, x: np.ndarray) -> tuple:
        """Per-patch statistics (y, r, yL, rL, e) of normalised rows x (N, D)."""
        y = self.intensity.coordinates(x)
        r = self.intensity.residual(x, y)
        if self.laplacian is None:
            return y.T, r, None, None, None
        h, w = self.patch_shape
        L = (laplacian(x.reshape(-1, h, w)) * self._lap_mask).reshape(len(x), -1)
        yl = self.laplacian.coordinates(L)
        rl = self.laplacian.residual(L, yl)
        e = np.maximum(np.einsum("nd,nd->n", L, L), 1e-12)
        return y.T, r, yl.T, rl, e

    def _features(self, y, r, yl, rl, e) -> list[np.ndarray]:
        """The feature list; y (K, ...) etc. with any trailing shape."""
        return list(self._iter_features(y, r, yl, rl, e))

    def _iter_features(self, y, r, yl, rl, e):
        """The features one at a time, in :meth:`features`' order (the maps of a whole frame need
        not all be held at once)."""
        sh = (-1,) + (1,) * (y.ndim - 1)
        z = y / np.sqrt(self.intensity.eigenvalues).reshape(sh)
        yield from z
        for zi in z:
            yield zi * zi
        lr = np.log(r / self.intensity.rho)
        yield lr
        yield lr * lr
        yield from _iter_cross(z, self.cross_components)
        if self.laplacian is not None:
            zl = yl / np.sqrt(self.laplacian.eigenvalues).reshape(sh)
            lrl = np.log(rl / self.laplacian.rho)
            le = np.log(e / max(int(self._lap_mask.sum()), 1))
            yield from zl
            for zi in zl:
                yield zi * zi
            yield from (lrl, lrl * lrl, le, le * le)
            yield from _iter_cross(zl, self.cross_components)

    def features(self, patches) -> np.ndarray:
        """The DIFS/DFFS features the learned score combines (before clipping).

        Parameters
        ----------
        patches : (N, h, w) grey values

        Returns
        -------
        phi : (N, F) float64: ``z_i = y_i / sqrt(lambda_i)`` (K), ``z_i^2`` (K),
            ``log(DFFS^2 / rho)`` and its square, the products ``z_i z_j`` (i < j < C, in row
            order) for C = :attr:`cross_components`; with a Laplacian space the same for it, with
            ``log(||lap(x_n)||^2 / D_L)`` and its square before its products. NaN rows for flat or
            NaN patches.
        """
        x = self.normalise(patches)
        return np.stack(self._features(*self._stats(x)), axis=1)

    def _combine(self, feats, shape: tuple | None = None) -> np.ndarray:
        """The linear learned score of features: a list, or any iterable with ``shape`` given."""
        wts = self.weights
        a = wts.weights / wts.scale
        out = np.full(np.shape(feats[0]) if shape is None else shape, wts.bias - float(a @ wts.centre))
        tmp = np.empty(out.shape)
        for f, lo, hi, ak in zip(feats, wts.lo, wts.hi, a):
            np.clip(f, lo, hi, out=tmp)
            tmp *= ak
            out += tmp
        return out

    def _score_stats(self, y, r, yl, rl, e, *, chunk: int = 8192) -> np.ndarray:
        """The learned score from window statistics (:meth:`_stats`, or a frame's from
        :func:`tracking.face.detection.windows.window_stats`; any common trailing shape).

        The same score as :meth:`_combine` of the :meth:`_features` then the verifier's
        ``rescore`` (to float32 rounding, about 1e-5 score units), computed ``chunk`` windows at
        a time in one float32 (features, windows) block (:meth:`_feature_block`): clipped once,
        one matrix-vector product for the linear score, and the verifier's network on the block's
        columns that pass its gate, so no feature is computed twice and a frame's feature maps are
        never all held at once.
        """
        shape = np.shape(r)
        n = int(np.prod(shape, dtype=np.int64))
        flat = [None if a is None else np.reshape(a, (a.shape[0], n) if a.ndim > len(shape) else (n,))
                for a in (y, r, yl, rl, e)]
        wts = self.weights
        a = wts.weights / wts.scale
        a32 = a.astype(np.float32)
        bias = wts.bias - float(a @ wts.centre)
        lo = wts.lo.astype(np.float32)[:, None]
        hi = wts.hi.astype(np.float32)[:, None]
        ver = self.verifier
        if ver is not None:
            W0, b0 = ver.layers[0]
            W0t = (W0 / wts.scale[:, None]).T.astype(np.float32)
            b0f = (b0 - (wts.centre / wts.scale) @ W0).astype(np.float32)
        out = np.empty(n)
        block = np.empty((self.n_features, min(int(chunk), max(n, 1))), dtype=np.float32)
        for i in range(0, n, int(chunk)):
            sl = slice(i, min(i + int(chunk), n))
            phi = block[:, : sl.stop - sl.start]
            self._feature_block(*(None if f is None else f[..., sl] for f in flat), out=phi)
            np.clip(phi, lo, hi, out=phi)
            s = (a32 @ phi).astype(np.float64) + bias
            if ver is not None:
                with np.errstate(invalid="ignore"):
                    g = np.flatnonzero(s >= ver.gate)
                if g.size > phi.shape[1] // 4:  # the network on every column costs less than a gather of many
                    s[g] = ver.gate + np.logaddexp(0.0, ver._logit_t(phi, W0t, b0f)[g])
                elif g.size:
                    s[g] = ver.gate + np.logaddexp(0.0, ver._logit_t(phi[:, g], W0t, b0f))
            out[sl] = s
        return out.reshape(shape)

    def _feature_block(self, y, r, yl, rl, e, *, out: np.ndarray) -> np.ndarray:
        """The features of n windows, in :meth:`features`' order, written into ``out``.

        Parameters
        ----------
        y : (K, n), r : (n,), yl : (K_L, n) or None, rl, e : (n,) or None; window statistics
        out : (F, n) float32, overwritten

        Returns
        -------
        out (unclipped features; NaN columns where a statistic is NaN)
        """
        def logs(v, d):  # log(v / d) in float32; NaN stays NaN
            with np.errstate(divide="ignore", invalid="ignore"):
                return np.log(np.asarray(v, dtype=np.float64) / d).astype(np.float32)

        k = self._space_block(out, 0, y, self._inv_sqrt_ev[0], [logs(r, self.intensity.rho)])
        if self.laplacian is not None:
            k = self._space_block(out, k, yl, self._inv_sqrt_ev[1],
                                  [logs(rl, self.laplacian.rho), logs(e, max(int(self._lap_mask.sum()), 1))])
        if k != out.shape[0]:
            raise ShapeError(f"feature block: wrote {k} features, expected {out.shape[0]}")
        return out

    def _space_block(self, out: np.ndarray, k: int, y, inv_sqrt_ev: np.ndarray, log_terms) -> int:
        """One face space's rows of :meth:`_feature_block` from row ``k`` on: the whitened
        coordinates ``z``, their squares, each log term and its square, the products ``z_i z_j``.
        Returns the next row."""
        n = y.shape[0]
        z = out[k : k + n]
        z[:] = y
        z *= inv_sqrt_ev[:, None]
        np.multiply(z, z, out=out[k + n : k + 2 * n])
        k += 2 * n
        for lv in log_terms:
            out[k] = lv
            np.multiply(lv, lv, out=out[k + 1])
            k += 2
        I, J = self._cross_pairs(n)
        if len(I):
            np.multiply(z[I], z[J], out=out[k : k + len(I)])
            k += len(I)
        return k

    def _cross_pairs(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Index pairs (i, j), i < j < min(C, k), in :func:`_iter_cross`'s order."""
        c = min(int(self.cross_components), int(k))
        I, J = np.triu_indices(c, 1)
        return I, J

    def _finish(self, s: np.ndarray, p: np.ndarray) -> np.ndarray:
        nan = np.isnan(p).reshape(len(p), -1).any(axis=1)
        s = np.where(np.isnan(s) & ~nan, -np.inf, s)
        s[nan] = np.nan
        return s

    def score(self, patches) -> np.ndarray:
        """How face-like each patch is; higher is more face-like.

        The learned combination of DIFS and DFFS features when the model has :attr:`weights`
        (re-scored by the :attr:`verifier` where it passes the gate), else :meth:`log_likelihood`.

        Parameters
        ----------
        patches : (N, h, w) grey values (a single (h, w) patch is accepted too)

        Returns
        -------
        score : (N,) float64; ``-inf`` for patches too flat to normalise, NaN for patches with NaN
        """
        if self.weights is None:
            return self.log_likelihood(patches)
        p = self._patches(patches)
        x = self._normalised(p)
        return self._finish(self._score_stats(*self._stats(x)), p)


def _iter_cross(z, c: int):
    """Products z[i] * z[j] for i < j < c (row order), one at a time."""
    c = min(int(c), len(z))
    for i in range(c):
        for j in range(i + 1, c):
            yield z[i] * z[j]
