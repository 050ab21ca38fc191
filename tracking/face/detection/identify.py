"""Telling faces apart with eigenfaces: enrol people, then identify a face crop or reject it.

:class:`FaceGallery` keeps the contrast-normalised crops of every enrolled name (normalised like
the detector's crops, :func:`tracking.face.detection.eigenfaces.normalise`, by default inside the face
ellipse :func:`tracking.face.detection.train.face_mask` so the background around a head does not count). A
crop to identify is normalised the same way and compared with every identity; the nearest wins
unless it is farther than the rejection threshold, and then the face is unknown (``None``).

Distances (``metric``):

- ``"intrapersonal"`` (default): the Bayesian eigenface distance of Moghaddam, Jebara & Pentland
  (2000). The differences between crops of the *same* person (pose, lighting, expression) span an
  "intrapersonal" eigenspace; the distance of a crop to a person is the Moghaddam-Pentland
  maximum-likelihood distance of its difference vector under that space,
  ``sqrt(sum_i y_i^2 / lambda_i + DFFS^2 / rho)``. Variation that a person's own crops show costs
  little; anything else (another person) costs a lot. The space is learnt from the enrolled
  crops (people with two or more crops) or from other people with :meth:`FaceGallery.learn_variations`.
- ``"mahalanobis"``: whitened coordinates in an ordinary face space (Turk & Pentland's eigenfaces,
  each axis divided by the square root of its eigenvalue);
- ``"euclidean"``: plain coordinates in that face space, what ``cv2.face.EigenFaceRecognizer`` uses.

The ordinary face space is the given model's (:class:`~tracking.face.detection.eigenfaces.EigenfaceModel`)
or else fitted to the enrolled crops. A person is represented by the mean of their crops
(``rule="mean"``) or by their nearest crop (``rule="nearest"``).

A face is unknown when its nearest identity is too far (the distance threshold) or not clearly
nearer than the next one (the ratio threshold, on nearest / second-nearest distance: a stranger
tends to sit about as far from several people, while a known face is much nearer its own). Both
are, unless given, calibrated from the enrolled crops alone: every crop left out in turn (the
space refitted without it) gives a "genuine" distance to its own identity and a genuine ratio of
that to its nearest other identity; each threshold is its factor times the genuine values'
quantile. Where strangers are easy to tell apart, the ratio threshold is loosened up to the ratio
that 95 % of the enrolled crops exceed when their own person is removed (a stand-in for
strangers), so known faces keep the margin. On 12 rendered Candide identities
(bench/bench_faces.py) the distance alone turned away 4 % of strangers and kept every known face
it named rightly; with the ratio, 83 % at the same top-1 (0.99).
Crops must be aligned like the detector's training crops (:func:`tracking.face.detection.crops.crop_face`);
other sizes are resized.
"""

from __future__ import annotations

import math

import numpy as np

from capture.errors import InputError, ShapeError
from tracking.face.detection.crops import face_mask
from tracking.face.detection.eigenfaces import EigenfaceModel
from tracking.face.detection.facespace import FaceSpace
from tracking.face.detection.pixels import as_crops, normalise

__all__ = ["FaceGallery"]

_RULES = ("mean", "nearest")
_METRICS = ("intrapersonal", "mahalanobis", "euclidean")


class FaceGallery:
    """Enrolled identities and nearest-identity recognition with eigenfaces.

    Parameters
    ----------
    model : EigenfaceModel, optional
        Gives the crop size, normalisation and mask, and (metrics ``"mahalanobis"`` /
        ``"euclidean"``) a fixed face space. Default: 25 x 25 crops, the face ellipse, and a face
        space fitted to the enrolled crops.
    metric : {"intrapersonal", "mahalanobis", "euclidean"}
    n_components : int, optional
        Eigenvectors of the fitted intrapersonal or face space (default ``min(40, available)``).
    patch_shape : (h, w)
        Crop size when no model is given.
    mask : "face", None or (h, w) bool
        Pixels compared when no model is given: the face ellipse, all, or a given mask.
    rule : {"mean", "nearest"}
    threshold : float, optional
        Distance above which a face is unknown; default calibrated from the enrolled crops
        (needs a person with two crops; otherwise nothing is rejected).
    threshold_quantile, threshold_factor : float
        Calibration of the default threshold.
    ratio_threshold : float, optional
        Nearest / second-nearest identity distance above which a face is unknown (in (0, 1];
        1 rejects nothing this way); default calibrated from the enrolled crops (needs two
        identities, one of them with two crops).
    ratio_quantile, ratio_factor : float
        Calibration of the default ratio threshold: ``ratio_factor`` times the genuine ratios'
        ``ratio_quantile`` quantile, or, if looser, the ratio that the enrolled crops left out
        as strangers (their person removed) exceed with probability ``ratio_quantile``; capped at 1.
    detrend : {"plane", "mean"}
        Normalisation when no model is given.
    """

    def __init__(
        self,
        model: EigenfaceModel | None = None,
        *,
        metric: str = "intrapersonal",
        n_components: int | None = None,
        patch_shape: tuple[int, int] = (25, 25),
        mask="face",
        rule: str = "mean",
        threshold: float | None = None,
        threshold_quantile: float = 0.95,
        threshold_factor: float = 1.25,
        ratio_threshold: float | None = None,
        ratio_quantile: float = 0.95,
        ratio_factor: float = 1.05,
        detrend: str = "plane",
    ):
        if rule not in _RULES:
            raise InputError(f"rule: expected one of {_RULES}, got {rule!r}")
        if metric not in _METRICS:
            raise InputError(f"metric: expected one of {_METRICS}, got {metric!r}")
        if threshold is not None and not (threshold > 0):
            raise InputError(f"threshold: expected a positive distance, got {threshold}")
        if ratio_threshold is not None and not (0 < ratio_threshold <= 1):
            raise InputError(f"ratio_threshold: expected a ratio in (0, 1], got {ratio_threshold}")
        self.model = model
        if model is not None:
            self.patch_shape = tuple(model.patch_shape)
            self.detrend, self.min_std, self.mask = model.detrend, model.min_std, model.mask
        else:
            self.patch_shape = tuple(int(v) for v in patch_shape)
            self.detrend, self.min_std = detrend, 1e-3
            if isinstance(mask, str):
                if mask != "face":
                    raise InputError(f"mask: expected 'face', None or an (h, w) bool array, got {mask!r}")
                self.mask = face_mask(self.patch_shape)
            else:
                self.mask = None if mask is None else np.asarray(mask, bool)
        self.metric = metric
        self.n_components = n_components
        self.rule = rule
        self.fixed_threshold = threshold
        self.threshold_quantile = float(threshold_quantile)
        self.threshold_factor = float(threshold_factor)
        self.fixed_ratio_threshold = ratio_threshold
        self.ratio_quantile = float(ratio_quantile)
        self.ratio_factor = float(ratio_factor)
        self._names: list[str] = []
        self._vectors: list[np.ndarray] = []  # normalised crops (n_i, D) per name
        self._variations: np.ndarray | None = None  # intrapersonal differences from other people
        self._variations_rank = 0
        self._space: FaceSpace | None = None
        self._threshold: float | None = None
        self._ratio_threshold: float | None = None

    # ------------------------------------------------------------------ enrolment

    @property
    def names(self) -> tuple[str, ...]:
        """Enrolled names, in order of enrolment."""
        return tuple(self._names)

    def __len__(self) -> int:
        return len(self._names)

    def _normalised(self, crops, what: str) -> np.ndarray:
        X = as_crops(crops, self.patch_shape, name=what)
        if self.model is not None:  # the model's own units (grey values or their log)
            return self.model.normalise(X)
        x, _ = normalise(X, self.detrend, self.min_std, self.mask)
        return x

    def enroll(self, name: str, crops) -> int:
        """Add crops of a person (to a new or an already enrolled name).

        Parameters
        ----------
        name : str
        crops : (N, h, w) grey or (N, h, w, 3) BGR crops, or a sequence of crops of any size,
            aligned like the detector's training crops

        Returns
        -------
        n : int, the number of crops now enrolled for ``name``

        Raises
        ------
        InputError
            An empty name, or no crop with enough contrast.
        """
        if not isinstance(name, str) or not name:
            raise InputError(f"enroll: name must be a non-empty string, got {name!r}")
        x = self._normalised(crops, f"enroll({name!r}) crops")
        x = x[np.all(np.isfinite(x), axis=1)]
        if len(x) == 0:
            raise InputError(f"enroll({name!r}): no usable crop (all flat or NaN)")
        if name in self._names:
            i = self._names.index(name)
            self._vectors[i] = np.concatenate([self._vectors[i], x])
        else:
            self._names.append(name)
            self._vectors.append(x)
        self._space = None
        return int(len(self._vectors[self._names.index(name)]))

    def learn_variations(self, crops, labels) -> int:
        """Learn the intrapersonal space from crops of other people (not enrolled).

        Parameters
        ----------
        crops : (N, h, w) crops
        labels : (N,) person labels (any hashable values); people with one crop are ignored

        Returns
        -------
        n : int, the number of difference vectors (crop minus its person's mean) kept
        """
        x = self._normalised(crops, "learn_variations crops")
        lab = np.asarray(labels)
        if lab.shape != (len(x),):
            raise ShapeError(f"learn_variations: {len(x)} crops but labels of shape {lab.shape}")
        ok = np.all(np.isfinite(x), axis=1)
        devs = []
        for v in np.unique(lab[ok]):
            g = x[ok & (lab == v)]
            if len(g) >= 2:
                devs.append((g - g.mean(axis=0)) * math.sqrt(len(g) / (len(g) - 1)))
        if not devs:
            raise InputError("learn_variations: no person with at least two usable crops")
        self._variations = np.concatenate(devs)
        self._variations_rank = int(len(self._variations) - len(devs))
        self._space = None
        return int(len(self._variations))

    # ------------------------------------------------------------------ the space

    def _d_eff(self) -> int:
        h, w = self.patch_shape
        n_mask = int(np.sum(self.mask)) if self.mask is not None else h * w
        return n_mask - (3 if self.detrend == "plane" else 1) - 1

    def _fit_space(self, vectors: list[np.ndarray]) -> FaceSpace:
        """The intrapersonal or face space from per-person normalised crops."""
        d_eff = self._d_eff()
        if self.metric == "intrapersonal":
            if self._variations is not None:
                dev, rank = self._variations, self._variations_rank
            else:
                groups = [v for v in vectors if len(v) >= 2]
                if not groups:
                    raise InputError(
                        "identify: the intrapersonal metric needs a person enrolled with two or more crops, "
                        "or learn_variations(crops, labels) from other people"
                    )
                dev = np.concatenate([(g - g.mean(axis=0)) * math.sqrt(len(g) / (len(g) - 1)) for g in groups])
                rank = len(dev) - len(groups)  # each person's deviations sum to zero
            if rank < 2:
                raise InputError("identify: too few crops to learn the intrapersonal variation; enrol more crops per person")
            K = self.n_components or min(40, rank - 1)
            K = max(1, min(int(K), rank - 1, d_eff - 1))
            # +-dev: the differences are centred by construction, keep the mean at 0
            space, _ = FaceSpace.fit(np.concatenate([dev, -dev]), n_components=K, explained_variance=None,
                                     d_eff=d_eff, what="n_components")
            return FaceSpace(np.zeros_like(space.mean), space.basis, space.eigenvalues, space.rho)
        if self.model is not None:
            return self.model.intensity
        X = np.concatenate(vectors)
        if len(X) < 4:
            raise InputError(f"identify: need at least 4 enrolled crops to fit a face space, have {len(X)}")
        K = self.n_components or min(40, len(X) - 3)
        K = max(1, min(int(K), len(X) - 3, d_eff - 1))
        space, _ = FaceSpace.fit(X, n_components=K, explained_variance=None, d_eff=d_eff, what="n_components")
        return space

    def _fit(self) -> None:
        if not self._names:
            raise InputError("identify: nobody is enrolled yet; call enroll(name, crops) first")
        self._space = self._fit_space(self._vectors)
        self._threshold, self._ratio_threshold = self._calibrate()

    def _embed(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Coordinates used for distances, and (intrapersonal) the vectors themselves."""
        sp = self._space
        if self.metric == "intrapersonal":
            return x @ sp.basis.T / np.sqrt(sp.eigenvalues), x
        y = sp.coordinates(x)
        return (y / np.sqrt(sp.eigenvalues) if self.metric == "mahalanobis" else y), None

    def _distance_to(self, x: np.ndarray, members: np.ndarray) -> np.ndarray:
        """Distances (N,) of normalised crops x (N, D) to one person's crops (n, D)."""
        sp = self._space
        targets = members.mean(axis=0, keepdims=True) if self.rule == "mean" else members
        if self.metric == "intrapersonal":
            d = x[:, None, :] - targets[None, :, :]  # (N, n, D)
            y = d @ sp.basis.T
            res = np.maximum(np.einsum("nmd,nmd->nm", d, d) - np.einsum("nmk,nmk->nm", y, y), 0.0)
            dist = np.sqrt(np.sum(y**2 / sp.eigenvalues, axis=2) + res / sp.rho)
        else:
            z, _ = self._embed(x)
            zt, _ = self._embed(targets)
            dist = np.linalg.norm(z[:, None, :] - zt[None, :, :], axis=2)
        return dist.min(axis=1)

    def _calibrate(self, max_crops: int = 200) -> tuple[float, float]:
        """Distance and ratio thresholds from leave-one-out genuine distances and ratios (the
        space refitted without the crop left out, unless it is fixed)."""
        if self.fixed_threshold is not None and self.fixed_ratio_threshold is not None:
            return float(self.fixed_threshold), float(self.fixed_ratio_threshold)
        pairs = [(j, k) for j, v in enumerate(self._vectors) if len(v) >= 2 for k in range(len(v))]
        if len(pairs) > max_crops:
            rng = np.random.default_rng(0)
            pairs = [pairs[i] for i in rng.choice(len(pairs), max_crops, replace=False)]
        refit = self.metric == "intrapersonal" and self._variations is None or (self.metric != "intrapersonal" and self.model is None)
        full = self._space

        def left_out(j, k):
            """Genuine distance and ratio of crop k of person j, and its ratio as a stranger
            (nearest / second-nearest of the others; NaN with fewer than two others)."""
            x, rest = self._vectors[j][k : k + 1], np.delete(self._vectors[j], k, axis=0)
            own = self._distance_to(x, rest)[0]
            other = np.sort([self._distance_to(x, v)[0] for i, v in enumerate(self._vectors) if i != j])
            ratio = own / other[0] if len(other) and other[0] > 0 else math.inf
            stranger = other[0] / other[1] if len(other) >= 2 and other[1] > 0 else math.nan
            return own, ratio, stranger

        genuine, in_sample = [], False
        try:
            for j, k in pairs:
                if refit:
                    rest = np.delete(self._vectors[j], k, axis=0)
                    self._space = self._fit_space([rest if i == j else v for i, v in enumerate(self._vectors)])
                genuine.append(left_out(j, k))
        except InputError:  # too few crops left to refit: use the in-sample space
            self._space, in_sample = full, True
            genuine = [left_out(j, k) for j, k in pairs]
        finally:
            self._space = full
        g = np.asarray(genuine, dtype=np.float64).reshape(-1, 3)
        thr = math.inf if not len(g) else float(np.quantile(g[:, 0], self.threshold_quantile) * self.threshold_factor)
        ratio = 1.0
        # in-sample ratios run far below held-out ones (0.33 against 0.75 median on the Candide
        # set): from them the threshold would turn away known faces, so none is set
        if len(self._vectors) >= 2 and len(g) and not in_sample:
            ratio = float(np.quantile(g[:, 1], self.ratio_quantile) * self.ratio_factor)
            if np.any(np.isfinite(g[:, 2])):  # no tighter than needed to turn away most strangers
                ratio = max(ratio, float(np.nanquantile(g[:, 2], 1.0 - self.ratio_quantile)))
            ratio = min(ratio, 1.0)
        if self.fixed_threshold is not None:
            thr = float(self.fixed_threshold)
        if self.fixed_ratio_threshold is not None:
            ratio = float(self.fixed_ratio_threshold)
        return thr, ratio

    @property
    def threshold(self) -> float:
        """The rejection distance in use (calibrated on first use after enrolment)."""
        if self._space is None:
            self._fit()
        return float(self._threshold)

    @property
    def ratio_threshold(self) -> float:
        """The nearest / second-nearest distance ratio above which a face is unknown (1: none)."""
        if self._space is None:
            self._fit()
        return float(self._ratio_threshold)

    # ------------------------------------------------------------------ identification

    def distances(self, crops) -> np.ndarray:
        """Distance of each crop to each enrolled identity.

        Parameters
        ----------
        crops : (N, h, w) or a sequence of crops (any size; resized)

        Returns
        -------
        d : (N, n_identities) float64, columns in the order of :attr:`names`; NaN rows for flat
            or NaN crops
        """
        if self._space is None:
            self._fit()
        x = self._normalised(crops, "crops")
        bad = ~np.all(np.isfinite(x), axis=1)
        x = np.nan_to_num(x)
        d = np.stack([self._distance_to(x, v) for v in self._vectors], axis=1)
        d[bad] = np.nan
        return d

    def identify_many(self, crops) -> list[tuple[str | None, float]]:
        """:meth:`identify` for several crops.

        Returns
        -------
        list of (name or None, distance)
        """
        d = self.distances(crops)
        out = []
        for row in d:
            if not np.all(np.isfinite(row)):
                out.append((None, math.nan))
                continue
            order = np.argsort(row)
            j = int(order[0])
            dist = float(row[j])
            clear = len(row) < 2 or dist <= self._ratio_threshold * float(row[order[1]])
            out.append((self._names[j] if dist <= self._threshold and clear else None, dist))
        return out

    def identify(self, crop) -> tuple[str | None, float]:
        """Who is this face?

        Parameters
        ----------
        crop : (h, w) grey or (h, w, 3|4) BGR(A) aligned face crop (any size; resized)

        Returns
        -------
        name : str or None
            The nearest enrolled identity, or None for an unknown face (its distance exceeds
            :attr:`threshold`, or :attr:`ratio_threshold` times the second-nearest identity's)
            or a crop that cannot be normalised (flat or NaN; distance NaN).
        distance : float
            Distance to the nearest identity.
        """
        a = np.asarray(crop)
        if a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] not in (1, 3, 4)):
            raise ShapeError(f"identify: expected one (h, w) or (h, w, 3) crop, got shape {a.shape}")
        return self.identify_many([a])[0]

    def identify_top(self, crop, k: int = 3) -> list[tuple[str, float]]:
        """The ``k`` nearest identities of a crop, nearest first (no rejection).

        Returns
        -------
        list of (name, distance)
        """
        d = self.distances([np.asarray(crop)])[0]
        order = np.argsort(d)[: int(k)]
        return [(self._names[j], float(d[j])) for j in order]
