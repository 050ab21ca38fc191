"""``markerless retarget``: body.json or BVH (+ face.json) onto a glTF character, written as .glb
(+ .bvh).

:func:`retarget_command` does the whole job and returns a JSON-serialisable summary; the CLI
(through :func:`markerless.retarget_app.run`, which supplies the default character) prints it.
Everything is read and computed before anything is written, and each file is written atomically,
so bad input (a glb without a skin, a BVH with a bad CHANNELS line, a body.json of another
version, a map naming joints that do not exist) raises a
:class:`~capture.errors.MarkerlessError` (exit code 2) naming the problem and leaves no output.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from capture.errors import FileFormatError, InputError, RetargetError
from retarget.bvh import read_bvh, write_bvh
from retarget.character import Character
from retarget.face_morph import face_weights
from retarget.gltf_read import read_character
from retarget.gltf_write import MorphCurves, write_glb
from retarget.keyframes import ReductionBounds
from retarget.mapping import find_roles, read_map_file
from retarget.retarget import ContactOptions, foot_slide, resample, retarget, source_reference
from tracking.body.bodyfile import read_body_json
from tracking.body.motion import Motion
from tracking.body.skeleton import DEFAULT_JOINTS, Skeleton, default_skeleton
from tracking.body.kinematics import motion_global_transforms

__all__ = ["read_source", "default_skeleton_for", "retarget_command"]

#: Leg length (hip-knee-ankle) of default_skeleton(1.75), metres.
_DEFAULT_LEG_175 = 0.83


def read_source(path: str | os.PathLike) -> Motion:
    """Read a body motion: ``body.json`` (markerless.body v1) or a BVH file (by content)."""
    p = Path(path)
    if not p.is_file():
        raise FileFormatError(p, "file not found")
    with open(p, "rb") as f:
        head = f.read(64).lstrip()
    if head[:9].upper() == b"HIERARCHY" or p.suffix.lower() == ".bvh":
        return read_bvh(p)
    if head[:1] == b"{" or p.suffix.lower() == ".json":
        return read_body_json(p)
    raise FileFormatError(p, "neither a body.json (markerless.body) nor a BVH file (starts with HIERARCHY)")


def default_skeleton_for(motion: Motion) -> Skeleton:
    """The skeleton of the default character for a source motion.

    Our own 21-joint skeleton is used as it is (so the retarget is exact); any other source gets
    :func:`tracking.body.skeleton.default_skeleton` scaled to its leg length.
    """
    sk = motion.skeleton
    if sk.joint_names == DEFAULT_JOINTS:
        return sk
    _, _, P = source_reference(motion)
    roles = find_roles(sk, P).joints
    L = []
    for s in "lr":
        h, k, a = (roles.get(f"{s}_{r}") for r in ("hip", "knee", "ankle"))
        if None not in (h, k, a):
            L.append(np.linalg.norm(P[k] - P[h]) + np.linalg.norm(P[a] - P[k]))
    height = 1.75 * float(np.mean(L)) / _DEFAULT_LEG_175 if L else 1.75
    return default_skeleton(float(np.clip(height, 0.5, 2.5)))


def _contacts_json(contacts: dict) -> dict:
    return {k: [[int(a), int(b)] for a, b in v] for k, v in contacts.items()}


def retarget_command(
    body,
    face=None,
    target=None,
    map_path=None,
    output=None,
    bvh=None,
    fps: float | None = None,
    print_map: bool = False,
    *,
    default_character: Callable[[Skeleton, Sequence[str]], Character] | Character | None = None,
    face_map: dict | None = None,
    interpolation: str = "LINEAR",
    bounds: ReductionBounds | None = None,
    reduce: bool = True,
    contacts: bool = True,
    ik_method: str = "analytic",
    contact_options: ContactOptions = ContactOptions(),
) -> dict:
    """Retarget a body motion (and face curves) onto a character and write ``output`` (.glb).

    Parameters
    ----------
    body : path
        ``body.json`` or ``motion.bvh``.
    face : path, optional
        ``face.json``: its animation units become morph-target weights.
    target : path, optional
        ``CHARACTER.glb``/``.gltf``; default the ``default_character``.
    map_path : path, optional
        Joint map file overriding the automatic pairing (see :mod:`retarget.mapping`).
    output : path
        The ``.glb`` to write (may be None with ``print_map``: nothing is written then).
    bvh : path, optional
        Also write the retargeted motion as BVH (centimetres).
    fps : float, optional
        Output frame rate (resampled); default the source's.
    print_map : bool
        Put the joint map (a map-file document) into the summary under ``"map"``.
    default_character : callable or Character, optional
        ``f(skeleton, face_units) -> Character`` used without ``target`` (markerless supplies
        the synthetic body with the Candide face).
    face_map : dict, optional
        ``{morph target: unit | [[unit, factor]]}`` for a target's own morph targets.
    interpolation, bounds, reduce : keyframe options (LINEAR, 0.1 deg / 0.1 mm / 0.001, True).
    contacts, ik_method, contact_options : foot-contact options (see :func:`retarget.retarget.retarget`).

    Returns
    -------
    dict
        ``output``, ``bvh``, ``target``, ``frames``, ``fps``, ``duration_s``, ``scale``,
        ``joints_paired``, ``unmapped``, ``contacts`` (target joint -> [[start, stop], ...]),
        ``foot_slide_mm`` (per contact joint, before keyframe reduction), ``keys`` (written,
        total, ratio, max errors), ``morph`` (node -> targets driven), ``warnings`` and, with
        ``print_map``, ``map``.
    """
    if output is None and not print_map:
        raise InputError("retarget: give an output file (-o out.glb)")
    if output is not None and Path(output).suffix.lower() != ".glb":
        raise InputError(f"retarget: the output must be a .glb file, got {output!r}")
    motion = read_source(body)
    track = None
    if face is not None:
        from tracking.face.candide import read_face_json

        track = read_face_json(face)
    user_map = read_map_file(map_path) if map_path is not None else None
    if fps is not None:
        motion = resample(motion, fps)
    warnings: list[str] = []
    if target is not None:
        character = read_character(target)
        label = Path(target).name
    else:
        if default_character is None:
            raise RetargetError("retarget: no --target character given and no default character available")
        if isinstance(default_character, Character):
            character = default_character
        else:
            units = list(track.au_names) if track is not None else None
            if units is not None:
                from tracking.face.candide import load_candide

                model = load_candide()
                known = set(model.au_keys) | set(model.au_names)
                dropped = [u for u in units if u not in known]
                units = [u for u in units if u in known]
                if dropped:
                    warnings.append(f"face units not in the Candide model, not exported: {dropped}")
            character = default_character(default_skeleton_for(motion), units)
        label = character.name
    result = retarget(motion, character, user_map=user_map, map_label=str(map_path or "map"), contacts=contacts,
                      ik_method=ik_method, contact_options=contact_options)
    warnings.extend(result.warnings)
    jm = result.joint_map
    summary: dict = {
        "output": None if output is None else str(output),
        "bvh": None if bvh is None else str(bvh),
        "source": str(body),
        "target": label,
        "frames": result.motion.n_frames,
        "fps": result.motion.fps,
        "duration_s": (result.motion.n_frames - 1) / result.motion.fps,
        "scale": result.scale,
        "reference_frame": result.reference_frame,
        "joints_paired": len(jm.pairs),
        "unmapped": {r: why for r, why in jm.unmapped},
        "contacts": _contacts_json(result.contacts),
        "ik": result.ik,
    }
    if print_map:
        summary["map"] = jm.to_json(source_label=str(body), target_label=label)
    P = motion_global_transforms(result.motion)[..., :3, 3]
    names = result.motion.skeleton.joint_names
    slide = {}
    for jn, runs in result.contacts.items():
        m = np.zeros(result.motion.n_frames, dtype=bool)
        for a, b in runs:
            m[a:b] = True
        slide[jn] = 1e3 * foot_slide(P[:, names.index(jn)], m)
    summary["foot_slide_mm"] = slide

    morph: list[MorphCurves] = []
    morph_info = {}
    if track is not None:
        if not character.morph_sets:
            warnings.append(f"{label} has no morph targets: the face curves were not written")
        for ms in character.morph_sets:
            fw = face_weights(track, ms.names, defaults=ms.defaults, user=face_map)
            if not fw.drive:
                continue
            times, w = fw.times, fw.weights
            if fps is not None:
                tn = np.arange(int(np.floor(times[-1] * fps + 1e-9)) + 1) / fps
                w = np.stack([np.interp(tn, times, w[:, m]) for m in range(w.shape[1])], axis=1)
                times = tn
            morph.append(MorphCurves(ms.node, times, w))
            morph_info[str(ms.node)] = {"targets": {k: [[u, f] for u, f in v] for k, v in fw.drive.items()},
                                        "unused_units": list(fw.unused_units)}
        if track is not None and not morph and character.morph_sets:
            warnings.append(f"no morph target of {label} matches the face units {list(track.au_names)}; "
                            "pass a face name map")
    summary["morph"] = morph_info
    if output is not None:
        extras = {"source": Path(str(body)).name, "contacts": _contacts_json(result.contacts),
                  "scale": result.scale}
        rep = write_glb(output, character, result.motion, morph=morph, bounds=bounds, reduce=reduce,
                        interpolation=interpolation, extras=extras)
        summary["keys"] = {k: rep[k] for k in ("keys", "keys_in", "key_ratio", "channels", "channels_skipped", "max_error", "bytes")}
        if bvh is not None:
            write_bvh(bvh, result.motion)
    summary["warnings"] = warnings
    return summary
