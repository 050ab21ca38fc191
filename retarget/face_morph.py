"""Facial animation: animation-unit curves (``face.json``) to morph-target weights.

Two targets:

- **The Candide mesh exported as a morph mesh** (our default character): one morph target per
  animation unit used, named by the unit's key (``jaw_drop``, ``smile``, ...); the weight of a
  target is the unit's weight, so the exported mesh reproduces :func:`tracking.face.candide.
  candide_geometry` exactly (linear in the weights). :func:`candide_morph_targets` gives the base
  vertices and the per-unit deltas in metres.
- **A character's own morph targets** by a name mapping (:func:`morph_name_map`): a target named
  like a unit (any case or separators: ``JawDrop``, ``jaw_drop``) takes it directly; otherwise
  ARKit blendshape names (:data:`ARKIT_BLENDSHAPES`, the 52 of Apple's ARFaceAnchor) take the
  units of :data:`CANDIDE_TO_ARKIT` (e.g. ``jaw_drop`` -> ``jawOpen``, ``eyes_closed`` ->
  ``eyeBlinkLeft`` and ``eyeBlinkRight``); a user mapping ``{target name: unit or [[unit, factor],
  ...]}`` overrides both. Names are compared after dropping case, separators and common prefixes
  (``blendShape.``, ``arkit_``, ``mixamorig:``).

Untracked face frames (NaN) are filled by linear interpolation between tracked frames (held at
the ends); weights are clipped to ``[-1, 2]`` (glTF allows any value; larger ones are tracker
failures, not expressions).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from capture.errors import InputError, RetargetError
from tracking.face.candide import CandideModel, FaceTrack, candide_geometry

__all__ = [
    "ARKIT_BLENDSHAPES",
    "CANDIDE_TO_ARKIT",
    "normalize_morph_name",
    "morph_name_map",
    "fill_curves",
    "FaceWeights",
    "face_weights",
    "candide_morph_targets",
]

#: The 52 ARKit blendshape names (ARFaceAnchor.BlendShapeLocation), as glTF files spell them.
ARKIT_BLENDSHAPES: tuple[str, ...] = (
    "browDownLeft", "browDownRight", "browInnerUp", "browOuterUpLeft", "browOuterUpRight",
    "cheekPuff", "cheekSquintLeft", "cheekSquintRight",
    "eyeBlinkLeft", "eyeBlinkRight", "eyeLookDownLeft", "eyeLookDownRight", "eyeLookInLeft", "eyeLookInRight",
    "eyeLookOutLeft", "eyeLookOutRight", "eyeLookUpLeft", "eyeLookUpRight", "eyeSquintLeft", "eyeSquintRight",
    "eyeWideLeft", "eyeWideRight",
    "jawForward", "jawLeft", "jawOpen", "jawRight",
    "mouthClose", "mouthDimpleLeft", "mouthDimpleRight", "mouthFrownLeft", "mouthFrownRight", "mouthFunnel",
    "mouthLeft", "mouthLowerDownLeft", "mouthLowerDownRight", "mouthPressLeft", "mouthPressRight", "mouthPucker",
    "mouthRight", "mouthRollLower", "mouthRollUpper", "mouthShrugLower", "mouthShrugUpper", "mouthSmileLeft",
    "mouthSmileRight", "mouthStretchLeft", "mouthStretchRight", "mouthUpperUpLeft", "mouthUpperUpRight",
    "noseSneerLeft", "noseSneerRight", "tongueOut",
)  # fmt: skip

#: Candide unit key -> ARKit blendshapes it drives, with a factor (FACS correspondences).
CANDIDE_TO_ARKIT: dict[str, tuple[tuple[str, float], ...]] = {
    "jaw_drop": (("jawOpen", 1.0),),
    "inner_brow_raiser": (("browInnerUp", 1.0),),
    "outer_brow_raiser": (("browOuterUpLeft", 1.0), ("browOuterUpRight", 1.0)),
    "brow_lowerer": (("browDownLeft", 1.0), ("browDownRight", 1.0)),
    "lip_stretcher": (("mouthStretchLeft", 1.0), ("mouthStretchRight", 1.0)),
    "smile": (("mouthSmileLeft", 1.0), ("mouthSmileRight", 1.0)),
    "eyes_closed": (("eyeBlinkLeft", 1.0), ("eyeBlinkRight", 1.0)),
    "upper_lip_raiser": (("mouthUpperUpLeft", 1.0), ("mouthUpperUpRight", 1.0)),
    "lip_corner_depressor": (("mouthFrownLeft", 1.0), ("mouthFrownRight", 1.0)),
}

_PREFIX = re.compile(r"^(blend_?shapes?[._:]|arkit[._:]|mixamorig\d*:|bs[._:]|shape[._:])", re.IGNORECASE)
_CLIP = (-1.0, 2.0)


def normalize_morph_name(name: str) -> str:
    """Lower-case, prefixes (``blendShape.``, ``arkit_`` ...) and non-alphanumerics dropped."""
    n = _PREFIX.sub("", str(name).strip())
    return re.sub(r"[^0-9a-z]", "", n.lower())


def morph_name_map(unit_keys: Sequence[str], target_names: Sequence[str], *,
                   user: Mapping[str, object] | None = None) -> dict[str, list[tuple[str, float]]]:
    """Which animation units drive each morph target.

    Parameters
    ----------
    unit_keys : sequence of str
        The units in the face track (Candide keys).
    target_names : sequence of str
        The character's morph-target names.
    user : mapping, optional
        ``{target name: unit key | [[unit key, factor], ...]}``, overriding the automatic matches.

    Returns
    -------
    dict
        ``{target name: [(unit key, factor), ...]}`` for targets with at least one unit.

    Raises
    ------
    InputError
        A user entry naming a target or unit that does not exist.
    """
    units = list(unit_keys)
    norm_unit = {normalize_morph_name(u): u for u in units}
    arkit_norm = {normalize_morph_name(a): a for a in ARKIT_BLENDSHAPES}
    drive: dict[str, list[tuple[str, float]]] = {}
    for tn in target_names:
        n = normalize_morph_name(tn)
        if n in norm_unit:
            drive[tn] = [(norm_unit[n], 1.0)]
            continue
        a = arkit_norm.get(n)
        if a is None:
            continue
        for u, ups in CANDIDE_TO_ARKIT.items():
            if u in units:
                for ak, fac in ups:
                    if ak == a:
                        drive.setdefault(tn, []).append((u, fac))
    if user:
        for tn, spec in user.items():
            if tn not in target_names:
                raise InputError(f"face name map: morph target {tn!r} is not in the character (it has {list(target_names)[:12]}...)")
            if spec is None:
                drive.pop(tn, None)
                continue
            items = [(spec, 1.0)] if isinstance(spec, str) else [(str(u), float(f)) for u, f in spec]
            for u, _ in items:
                if u not in units:
                    raise InputError(f"face name map: unit {u!r} (for {tn!r}) is not in the face track (units: {units})")
            drive[tn] = items
    return drive


def fill_curves(values) -> np.ndarray:
    """Fill NaN rows of (F, A) curves per column by linear interpolation (held at the ends; all-NaN columns -> 0)."""
    v = np.array(values, dtype=np.float64, copy=True)
    f = np.arange(len(v))
    for a in range(v.shape[1]):
        ok = np.isfinite(v[:, a])
        if not ok.any():
            v[:, a] = 0.0
        elif not ok.all():
            v[:, a] = np.interp(f, f[ok], v[ok, a])
    return v


@dataclass(frozen=True, eq=False)
class FaceWeights:
    """Morph weights for one set of targets.

    Attributes
    ----------
    times : (F,) float64, seconds (frame / fps of the face track)
    weights : (F, M) float64, one column per target name
    target_names : tuple of str
    drive : dict target -> [(unit, factor)]
    unused_units : tuple of str
        Units of the track that drive no target.
    """

    times: np.ndarray
    weights: np.ndarray
    target_names: tuple[str, ...]
    drive: dict
    unused_units: tuple[str, ...]


def face_weights(track: FaceTrack, target_names: Sequence[str], *, defaults: Sequence[float] | None = None,
                 user: Mapping[str, object] | None = None) -> FaceWeights:
    """Morph-target weight curves for a character's targets from a face track.

    Parameters
    ----------
    track : FaceTrack
    target_names : sequence of str
    defaults : sequence of float, optional
        Weights of targets no unit drives (the mesh's defaults; 0 if None).
    user : mapping, optional
        See :func:`morph_name_map`.

    Returns
    -------
    FaceWeights
    """
    names = tuple(target_names)
    if track.n_frames == 0:
        raise RetargetError("the face track has no frames")
    au = fill_curves(track.au)
    drive = morph_name_map(track.au_names, names, user=user)
    col = {u: k for k, u in enumerate(track.au_names)}
    W = np.tile(np.asarray(defaults if defaults is not None else np.zeros(len(names)), dtype=np.float64), (track.n_frames, 1))
    for m, tn in enumerate(names):
        if tn in drive:
            W[:, m] = sum(f * au[:, col[u]] for u, f in drive[tn])
    used = {u for v in drive.values() for u, _ in v}
    return FaceWeights(np.arange(track.n_frames) / track.fps, np.clip(W, *_CLIP), names, drive,
                       tuple(u for u in track.au_names if u not in used))


def candide_morph_targets(model: CandideModel, unit_keys: Sequence[str], *, shape=None, scale: float = 1.0,
                          R=None, t=None) -> tuple[np.ndarray, np.ndarray]:
    """Base vertices and per-unit morph deltas of the Candide mesh.

    Parameters
    ----------
    model : CandideModel
    unit_keys : sequence of str
        Animation units to export (keys or names), one morph target each.
    shape : (S,) float64 or dict, optional
        Shape-unit weights of the identity.
    scale : float
        Metres per model unit.
    R : (3, 3) float64, optional
        Rotation of the model frame into the character's frame.
    t : (3,) float64, metres, optional

    Returns
    -------
    base : (113, 3) float64, metres
        The neutral face, placed.
    deltas : (U, 113, 3) float64, metres
        ``candide_geometry(au = e_u) - base`` for each unit (exactly linear).
    """
    Rm = np.eye(3) if R is None else np.asarray(R, dtype=np.float64)
    base = candide_geometry(model, shape, None, scale=scale, R=Rm, t=t)
    d = []
    for u in unit_keys:
        k = model.au_index(u)
        d.append(scale * model.au_deltas[k] @ Rm.T)
    return base, np.stack(d) if d else np.zeros((0, model.n_vertices, 3))
