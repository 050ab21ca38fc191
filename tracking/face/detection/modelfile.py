"""The eigenface model file: ``.npz``, format ``markerless.eigenfaces``, version 1.

One flat ``.npz`` (no pickles): ``format``, ``version``, ``patch_shape``, ``detrend``, ``min_std``,
``threshold``, ``info`` (JSON text), ``mask``, ``cross_components``, ``log_offset`` (NaN: none;
files without it read as none); per face space
(``intensity``, optionally ``laplacian``) ``<space>_mean``, ``_basis``, ``_eigenvalues``, ``_rho``;
with learned weights ``weights_lo``, ``_hi``, ``_centre``, ``_scale``, ``_weights``, ``_bias``;
with a verifier (:mod:`tracking.face.detection.verifier`) ``verifier_gate``, ``verifier_n_layers`` and per
layer ``verifier_W<i>``, ``verifier_b<i>``.
A detection prefilter (:attr:`~tracking.face.detection.eigenfaces.EigenfaceModel.prefilter`) is stored the
same way under the prefix ``prefilter/`` (files without one read as before).
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
from pathlib import Path

import numpy as np

from capture.errors import FileFormatError, InputError, ShapeError
from capture.jsonfile import atomic_path
from tracking.face.detection.eigenfaces import EigenfaceModel
from tracking.face.detection.facespace import FaceSpace, FeatureWeights
from tracking.face.detection.verifier import Verifier

__all__ = ["MODEL_FORMAT", "MODEL_VERSION", "DEFAULT_MODEL_PATH", "PREFILTER_PREFIX", "save_model", "load_model",
           "load_default", "fingerprint"]

MODEL_FORMAT = "markerless.eigenfaces"
MODEL_VERSION = 1
#: The shipped default model (built by :func:`tracking.face.detection.train.train_default`).
DEFAULT_MODEL_PATH = Path(__file__).resolve().parent / "data" / "eigenfaces_default.npz"

PREFILTER_PREFIX = "prefilter/"
_REQUIRED = ("patch_shape", "detrend", "min_std", "threshold", "info", "intensity_mean", "intensity_basis",
             "intensity_eigenvalues", "intensity_rho")


def _arrays(model: EigenfaceModel, prefix: str = "") -> dict[str, np.ndarray]:
    a = {
        "patch_shape": np.array(model.patch_shape, np.int64),
        "detrend": np.array(model.detrend),
        "min_std": np.array(model.min_std),
        "threshold": np.array(model.threshold),
        "info": np.array(json.dumps(model.info, sort_keys=True)),
        "mask": model.mask,
        "cross_components": np.array(model.cross_components, np.int64),
        "log_offset": np.array(np.nan if model.log_offset is None else model.log_offset),
    }
    for name, sp in (("intensity", model.intensity), ("laplacian", model.laplacian)):
        if sp is not None:
            for k in ("mean", "basis", "eigenvalues"):
                a[f"{name}_{k}"] = getattr(sp, k)
            a[f"{name}_rho"] = np.array(sp.rho)
    if model.weights is not None:
        for k in ("lo", "hi", "centre", "scale", "weights"):
            a[f"weights_{k}"] = getattr(model.weights, k)
        a["weights_bias"] = np.array(model.weights.bias)
    if model.verifier is not None:
        a["verifier_gate"] = np.array(model.verifier.gate)
        a["verifier_n_layers"] = np.array(len(model.verifier.layers), np.int64)
        for i, (W, b) in enumerate(model.verifier.layers):
            a[f"verifier_W{i}"], a[f"verifier_b{i}"] = W, b
    out = {prefix + k: v for k, v in a.items()}
    if model.prefilter is not None:
        out.update(_arrays(model.prefilter, prefix + PREFILTER_PREFIX))
    return out


def save_model(model: EigenfaceModel, path: str | os.PathLike) -> Path:
    """Write an eigenface model (and its prefilter) as ``.npz``, atomically.

    Returns
    -------
    Path
    """
    path = Path(path)
    arrays = {"format": np.array(MODEL_FORMAT), "version": np.array(MODEL_VERSION), **_arrays(model)}
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)
    return path


def _model(d: dict, path: Path, prefix: str) -> EigenfaceModel:
    for k in _REQUIRED:
        if prefix + k not in d:
            raise FileFormatError(path, "missing field", field=prefix + k)

    def g(k):
        return d[prefix + k]

    def space(name):
        if f"{prefix}{name}_mean" not in d:
            return None
        return FaceSpace(g(f"{name}_mean"), g(f"{name}_basis"), g(f"{name}_eigenvalues"), float(g(f"{name}_rho")))

    weights = None
    if prefix + "weights_weights" in d:
        weights = FeatureWeights(*(g(f"weights_{k}") for k in ("lo", "hi", "centre", "scale", "weights")), float(g("weights_bias")))
    verifier = None
    if prefix + "verifier_gate" in d:
        n = int(g("verifier_n_layers"))
        for i in range(n):
            for k in (f"verifier_W{i}", f"verifier_b{i}"):
                if prefix + k not in d:
                    raise FileFormatError(path, "missing field", field=prefix + k)
        verifier = Verifier(float(g("verifier_gate")), tuple((g(f"verifier_W{i}"), g(f"verifier_b{i}")) for i in range(n)))
    has_prefilter = any(k.startswith(prefix + PREFILTER_PREFIX) for k in d)
    return EigenfaceModel(
        patch_shape=tuple(int(v) for v in g("patch_shape")),
        intensity=space("intensity"),
        laplacian=space("laplacian"),
        weights=weights,
        detrend=str(g("detrend")),
        min_std=float(g("min_std")),
        threshold=float(g("threshold")),
        info=json.loads(str(g("info"))),
        mask=g("mask").astype(bool) if prefix + "mask" in d else None,
        cross_components=int(g("cross_components")) if prefix + "cross_components" in d else 0,
        prefilter=_model(d, path, prefix + PREFILTER_PREFIX) if has_prefilter else None,
        log_offset=_log_offset(g("log_offset")) if prefix + "log_offset" in d else None,
        verifier=verifier,
    )


def _log_offset(v) -> float | None:
    v = float(v)
    return None if np.isnan(v) else v


def load_model(path: str | os.PathLike) -> EigenfaceModel:
    """Read a model written by :func:`save_model`.

    Raises
    ------
    FileFormatError
        Missing file, not an ``.npz`` of this format, another version, a missing field, or
        inconsistent arrays.
    """
    path = Path(path)
    if not path.is_file():
        raise FileFormatError(path, "no such eigenface model file; build one with `markerless train-eigenfaces`")
    try:
        with np.load(path, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
    except Exception as e:  # zipfile / pickle / value errors all mean "not our file"
        raise FileFormatError(path, f"not a readable .npz eigenface model ({type(e).__name__}: {e})") from None
    fmt = str(d["format"]) if "format" in d else ""
    if fmt != MODEL_FORMAT:
        raise FileFormatError(path, f"expected format {MODEL_FORMAT!r}, got {fmt or 'none'!r}", field="format")
    try:
        version = int(d["version"]) if "version" in d else None
    except (TypeError, ValueError):
        version = None
    if version != MODEL_VERSION:
        raise FileFormatError(
            path,
            f"model version {version} is not supported (this program reads version {MODEL_VERSION}); "
            "rebuild it with `markerless train-eigenfaces`",
            field="version",
        )
    try:
        return _model(d, path, "")
    except FileFormatError:
        raise
    except (InputError, ShapeError, ValueError, KeyError, TypeError) as e:
        raise FileFormatError(path, f"inconsistent model: {e}") from None


def fingerprint(model: EigenfaceModel) -> str:
    """16 hex digits identifying a model by its arrays and threshold (what a first-stage cascade
    trained on it records, so that it is used with that model only)."""
    h = hashlib.sha256()
    for k, v in sorted(_arrays(model).items()):
        if k != "info":
            h.update(k.encode())
            h.update(np.ascontiguousarray(v).tobytes())
    return h.hexdigest()[:16]


@functools.lru_cache(maxsize=2)
def _load_default_cached(path: str, mtime: float) -> EigenfaceModel:
    return load_model(path)


def load_default() -> EigenfaceModel:
    """The shipped default model (:data:`DEFAULT_MODEL_PATH`), read once and kept.

    What it was trained on is in its ``info["summary"]`` and ``info["training_data"]`` (see
    :func:`tracking.face.detection.train.train_default`).

    Raises
    ------
    FileFormatError
        The file is missing or of another version (rebuild with ``markerless train-eigenfaces``).
    """
    if not DEFAULT_MODEL_PATH.is_file():
        raise FileFormatError(DEFAULT_MODEL_PATH, "the default eigenface model is missing; build it with `markerless train-eigenfaces`")
    return _load_default_cached(str(DEFAULT_MODEL_PATH), DEFAULT_MODEL_PATH.stat().st_mtime)
