"""``body.json``: a Motion on disk (``"format": "markerless.body"``, version 1).

::

    {"format": "markerless.body", "version": 1, "fps": 60.0,
     "skeleton": {"joints": [names], "parents": [ints], "rest_offsets_m": [[x, y, z], ...],
                  "end_sites": [bools] (optional), "bvh_channels": [[names], ...] (optional)},
     "frames": [{"frame": i, "tracked": true,
                 "root_translation_m": [x, y, z], "rotations_xyzw": [[x, y, z, w], ...],
                 "joints_world_m": [[x, y, z], ...],
                 "joint_translations_m": [[x, y, z], ...] (optional)}, ...],
     ...extra top-level fields...}

``rotations_xyzw[j]`` is joint ``j``'s rotation relative to its parent (see
:mod:`tracking.body.motion`); ``joints_world_m`` is their forward kinematics, written for readers
that want positions only and checked on reading. An untracked frame has ``"tracked": false`` and
``null`` in place of every value; it reads back as NaN. Frame numbers are consecutive; the first
may be non-zero (a take's start frame). Numbers are written with Python's ``repr`` so a round trip
is exact.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from capture.errors import FileFormatError, InputError, ShapeError
from capture.jsonfile import read_json, require, write_json
from tracking.body.kinematics import motion_forward_kinematics
from tracking.body.motion import Motion
from tracking.body.skeleton import Skeleton

__all__ = ["FORMAT", "VERSION", "BodyFile", "write_body_json", "read_body_json", "read_body"]

FORMAT = "markerless.body"
VERSION = 1
_RESERVED = {"format", "version", "fps", "skeleton", "frames"}
#: Largest difference (metres) between stored joints_world_m and the FK of the stored rotations.
FK_TOLERANCE_M = 1e-4


@dataclass(frozen=True)
class BodyFile:
    """Everything in a body.json.

    Attributes
    ----------
    motion : Motion
        Untracked frames are NaN.
    tracked : (F,) bool
    joints_world_m : (F, J, 3) float64, metres, world, as stored (NaN where untracked)
    first_frame : int
        Frame number of the first frame.
    extra : Mapping
        Top-level fields other than format, version, fps, skeleton and frames.
    """

    motion: Motion
    tracked: np.ndarray
    joints_world_m: np.ndarray
    first_frame: int = 0
    extra: Mapping[str, Any] = field(default_factory=dict)


def _vec(a: np.ndarray) -> list:
    return [float(x) for x in a]


def write_body_json(
    path: str | os.PathLike,
    motion: Motion,
    *,
    tracked=None,
    extra: Mapping[str, Any] | None = None,
    first_frame: int = 0,
) -> Path:
    """Write a Motion as body.json (atomically).

    Parameters
    ----------
    path : path-like
    motion : Motion
    tracked : (F,) bool, optional
        Frames to write as tracked; default: frames whose values are all finite. A frame marked
        tracked must be finite.
    extra : mapping, optional
        Extra top-level JSON fields (e.g. ``{"source": "synthetic"}``); may not override the
        reserved keys.
    first_frame : int
        Frame number of the first frame.

    Returns
    -------
    Path
    """
    if not isinstance(motion, Motion):
        raise InputError(f"write_body_json: expected a Motion, got {type(motion).__name__}")
    F = motion.n_frames
    finite = motion.tracked()
    if tracked is None:
        tracked = finite
    else:
        tracked = np.asarray(tracked, dtype=bool)
        if tracked.shape != (F,):
            raise ShapeError(f"write_body_json: tracked must have shape ({F},), got {tracked.shape}")
        bad = np.flatnonzero(tracked & ~finite)
        if bad.size:
            raise InputError(f"write_body_json: frames {bad[:5].tolist()} are marked tracked but hold NaN values")
    extra = dict(extra or {})
    clash = _RESERVED & set(extra)
    if clash:
        raise InputError(f"write_body_json: extra may not set reserved fields {sorted(clash)}")
    sk = motion.skeleton
    skel: dict[str, Any] = {
        "joints": list(sk.joint_names),
        "parents": list(sk.parents),
        "rest_offsets_m": [_vec(o) for o in sk.rest_offsets_m],
    }
    if any(sk.end_sites):
        skel["end_sites"] = list(sk.end_sites)
    if sk.channels is not None:
        skel["bvh_channels"] = [list(c) for c in sk.channels]
    pos, _ = motion_forward_kinematics(motion)
    frames = []
    jt = motion.joint_translations_m
    for f in range(F):
        if tracked[f]:
            fr = {
                "frame": int(first_frame) + f,
                "tracked": True,
                "root_translation_m": _vec(motion.root_translation_m[f]),
                "rotations_xyzw": [_vec(q) for q in motion.rotations_xyzw[f]],
                "joints_world_m": [_vec(p) for p in pos[f]],
            }
            if jt is not None:
                fr["joint_translations_m"] = [_vec(t) for t in jt[f]]
        else:
            fr = {
                "frame": int(first_frame) + f,
                "tracked": False,
                "root_translation_m": None,
                "rotations_xyzw": None,
                "joints_world_m": None,
            }
            if jt is not None:
                fr["joint_translations_m"] = None
        frames.append(fr)
    doc = {"format": FORMAT, "version": VERSION, "fps": float(motion.fps), "skeleton": skel, "frames": frames}
    doc.update(extra)
    return write_json(path, doc)


def _array(val, shape: tuple[int, ...], path, field: str) -> np.ndarray:
    try:
        a = np.asarray(val, dtype=np.float64)
    except (TypeError, ValueError):
        raise FileFormatError(path, f"expected numbers of shape {shape}", field=field) from None
    if a.shape != shape:
        raise FileFormatError(path, f"expected shape {shape}, got {a.shape}", field=field)
    if not np.all(np.isfinite(a)):
        raise FileFormatError(path, "contains non-finite values", field=field)
    return a


def _read_skeleton(doc: dict, path) -> Skeleton:
    sk = require(doc, "skeleton", path, types=dict)
    names = require(sk, "joints", path, prefix="skeleton", types=list)
    J = len(names)
    if not all(isinstance(n, str) for n in names):
        raise FileFormatError(path, "joint names must be strings", field="skeleton.joints")
    parents = require(sk, "parents", path, prefix="skeleton", types=list)
    if len(parents) != J or not all(isinstance(p, int) and not isinstance(p, bool) for p in parents):
        raise FileFormatError(path, f"expected {J} integers", field="skeleton.parents")
    offsets = _array(require(sk, "rest_offsets_m", path, prefix="skeleton", types=list), (J, 3), path, "skeleton.rest_offsets_m")
    end_sites = sk.get("end_sites")
    if end_sites is not None and (
        not isinstance(end_sites, list) or len(end_sites) != J or not all(isinstance(e, bool) for e in end_sites)
    ):
        raise FileFormatError(path, f"expected {J} booleans", field="skeleton.end_sites")
    channels = sk.get("bvh_channels")
    if channels is not None:
        if not isinstance(channels, list) or len(channels) != J or not all(isinstance(c, list) for c in channels):
            raise FileFormatError(path, f"expected {J} lists of channel names", field="skeleton.bvh_channels")
        channels = tuple(tuple(c) for c in channels)
    try:
        return Skeleton(tuple(names), tuple(parents), offsets, end_sites=end_sites, channels=channels)
    except InputError as e:
        raise FileFormatError(path, str(e), field="skeleton") from None


def read_body(path: str | os.PathLike, *, check_fk: bool = True) -> BodyFile:
    """Read a body.json with everything in it.

    Parameters
    ----------
    path : path-like
    check_fk : bool
        Check that stored ``joints_world_m`` equal the forward kinematics of the stored rotations
        within :data:`FK_TOLERANCE_M` (catches files written with another rotation convention).

    Returns
    -------
    BodyFile

    Raises
    ------
    FileFormatError
        Missing file, truncated JSON, wrong format or version, or a missing/malformed field
        (the message names it, e.g. ``frames[3].rotations_xyzw``).
    """
    path = Path(path)
    doc = read_json(path, format=FORMAT, versions=(VERSION,))
    fps = require(doc, "fps", path, types=(int, float))
    if isinstance(fps, bool) or not np.isfinite(fps) or fps <= 0:
        raise FileFormatError(path, f"must be a positive number, got {fps!r}", field="fps")
    skeleton = _read_skeleton(doc, path)
    J = skeleton.n_joints
    frames = require(doc, "frames", path, types=list)
    F = len(frames)
    root = np.full((F, 3), np.nan)
    rot = np.full((F, J, 4), np.nan)
    joints = np.full((F, J, 3), np.nan)
    tracked = np.zeros(F, dtype=bool)
    has_jt = any(isinstance(fr, dict) and "joint_translations_m" in fr for fr in frames)
    jt = np.full((F, J, 3), np.nan) if has_jt else None
    first = 0
    for i, fr in enumerate(frames):
        pre = f"frames[{i}]"
        if not isinstance(fr, dict):
            raise FileFormatError(path, "expected an object", field=pre)
        num = require(fr, "frame", path, prefix=pre, types=int)
        if i == 0:
            first = num
        elif num != first + i:
            raise FileFormatError(path, f"frame numbers must be consecutive: expected {first + i}, got {num}", field=f"{pre}.frame")
        tr = require(fr, "tracked", path, prefix=pre, types=bool)
        tracked[i] = tr
        keys = ["root_translation_m", "rotations_xyzw", "joints_world_m"] + (["joint_translations_m"] if has_jt else [])
        vals = {k: require(fr, k, path, prefix=pre) for k in keys}
        if not tr:
            for k, v in vals.items():
                if v is not None:
                    raise FileFormatError(path, "must be null in an untracked frame", field=f"{pre}.{k}")
            continue
        root[i] = _array(vals["root_translation_m"], (3,), path, f"{pre}.root_translation_m")
        rot[i] = _array(vals["rotations_xyzw"], (J, 4), path, f"{pre}.rotations_xyzw")
        n = np.linalg.norm(rot[i], axis=-1)
        if np.any(np.abs(n - 1.0) > 1e-6):
            j = int(np.argmax(np.abs(n - 1.0)))
            raise FileFormatError(path, f"quaternion {j} has norm {n[j]:.6g}; expected unit quaternions", field=f"{pre}.rotations_xyzw")
        joints[i] = _array(vals["joints_world_m"], (J, 3), path, f"{pre}.joints_world_m")
        if has_jt:
            jt[i] = _array(vals["joint_translations_m"], (J, 3), path, f"{pre}.joint_translations_m")
    motion = Motion(skeleton, float(fps), root, rot, jt)
    if check_fk and F:
        pos, _ = motion_forward_kinematics(motion)
        err = np.abs(pos - joints).max(axis=(1, 2), initial=0.0, where=np.isfinite(pos - joints))
        if np.any(err > FK_TOLERANCE_M):
            i = int(np.argmax(err))
            raise FileFormatError(
                path,
                f"differs from the forward kinematics of rotations_xyzw by {err[i]:.3g} m; rotations must be relative to "
                "the parent joint and applied to rest_offsets_m (joint 0's is the root orientation in the world)",
                field=f"frames[{i}].joints_world_m",
            )
    extra = {k: v for k, v in doc.items() if k not in _RESERVED}
    return BodyFile(motion, tracked, joints, int(first), extra)


def read_body_json(path: str | os.PathLike) -> Motion:
    """Read a body.json into a Motion (untracked frames are NaN). See :func:`read_body` for the rest."""
    return read_body(path).motion
