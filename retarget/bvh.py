"""BVH (Biovision hierarchy) motion files: read into a Skeleton + Motion, and write.

Conventions of this reader and writer:

- **Rotation channels** may come in any order per joint (``Zrotation Yrotation Xrotation``,
  ``Xrotation Yrotation Zrotation``, ...; one, two or three of them) and are *intrinsic*: each is
  applied in the frame already rotated by the ones before it, so a joint's local rotation is
  ``R = R_c1 @ R_c2 @ R_c3`` in channel order. Angles are degrees in the file.
- **Position channels** may be on any joint, in any order. The joint's local translation is
  ``OFFSET + (Xposition, Yposition, Zposition)`` (a missing axis counts as 0): the channels are
  added to the offset, which is how Character Creator / iClone files (the CMU set in
  ``shared/data-real/motion``) are made and what the usual ``OFFSET 0 0 0`` roots make moot. The
  translation is applied before the rotations, whatever the channel order. The root's goes to
  ``Motion.root_translation_m`` (so the root's OFFSET is its rest position); other joints' go to
  ``Motion.joint_translations_m``, which is None when only the root has position channels.
- **End sites** become extra leaf joints named ``"<parent>_end"`` (with a number appended if that
  name is taken), flagged in ``Skeleton.end_sites``, with identity rotations; the writer writes them
  back as ``End Site`` blocks.
- **Units**: ``units="cm"`` or ``"m"`` (``"mm"`` also accepted); ``"auto"`` picks centimetres when
  the figure's rest-pose height (the largest extent of the rest joint positions along X, Y or Z,
  end sites included) exceeds 10 file units, otherwise metres. A figure with zero rest extent is
  judged by the extent of its root translation instead.
- **Frame time** gives ``fps = 1 / frame_time``, snapped to the nearest integer when the file's
  frame time is that integer's frame time to the printed precision (``0.016667`` -> 60).
- The joint order is the file's depth-first order. :func:`write_bvh` writes depth-first with
  children in index order, so skeletons read from BVH (and any skeleton in depth-first order) come
  back with the same indices.

Writing keeps each joint's channel layout from ``Skeleton.channels`` when the motion came from a
BVH file, else uses ``Xposition Yposition Zposition Zrotation Yrotation Xrotation`` on the root
and ``Zrotation Yrotation Xrotation`` elsewhere (plus position channels on any joint whose
translation is animated). Euler angles are decomposed in each joint's own order by the exact
quaternion method (:func:`tracking.body.quaternion.quat_to_euler`), continuous over time by
default (``unwrap``), and every number is printed with the shortest decimal that reads back to the
same double, so write -> read is exact to rounding of the unit conversion and Euler decomposition
(about 1e-13). Errors in a file raise :class:`~capture.errors.FileFormatError` naming the file and
line.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from capture.errors import FileFormatError, InputError
from capture.jsonfile import atomic_path
from tracking.body import quaternion as qn
from tracking.body.motion import Motion
from tracking.body.skeleton import BVH_CHANNELS, Skeleton

__all__ = ["BvhFile", "UNITS", "read_bvh", "read_bvh_raw", "write_bvh", "bvh_units_per_metre"]

#: File units per metre (exact integers, so that metres -> file units -> metres rounds once each way).
UNITS = {"m": 1.0, "cm": 100.0, "mm": 1000.0}
_CANON = {c.lower(): c for c in BVH_CHANNELS}
_AUTO_CM_ABOVE = 10.0
_DEFAULT_ROOT = ("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation")
_DEFAULT_JOINT = ("Zrotation", "Yrotation", "Xrotation")
_ZERO_TOL = 1e-10  # radians / metres: an extra Euler angle or translation this small is zero


@dataclass(frozen=True)
class BvhFile:
    """A BVH file as written, in file units, before conversion to a Motion.

    Attributes
    ----------
    path : Path
    joint_names : tuple of str
        Depth-first; end sites named ``"<parent>_end"``.
    parents : tuple of int
    offsets : (J, 3) float64, file units
    end_sites : tuple of bool
    channels : tuple of tuple of str
        Canonical channel names per joint (``()`` for end sites).
    frame_time : float, seconds
    frame_time_text : str
        The frame time as printed in the file.
    values : (F, C) float64
        The motion lines; columns in channel order, joint by joint.
    columns : tuple of int
        First column of each joint's channels in ``values``.
    """

    path: Path
    joint_names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: np.ndarray
    end_sites: tuple[bool, ...]
    channels: tuple[tuple[str, ...], ...]
    frame_time: float
    frame_time_text: str
    values: np.ndarray
    columns: tuple[int, ...]


def _err(path, lineno: int, msg: str) -> FileFormatError:
    e = FileFormatError(path, f"line {lineno}: {msg}")
    e.line = lineno
    return e


def _floats(path, lineno: int, toks: list[str], what: str) -> list[float]:
    out = []
    for k, t in enumerate(toks):
        try:
            out.append(float(t))
        except ValueError:
            raise _err(path, lineno, f"{what}: value {k + 1} {t!r} is not a number") from None
    return out


def read_bvh_raw(path: str | os.PathLike) -> BvhFile:
    """Parse a BVH file without converting it (file units, degrees).

    Raises
    ------
    FileFormatError
        Naming the file and line: missing HIERARCHY/ROOT/MOTION, a bad OFFSET or CHANNELS line,
        an unknown channel name, unbalanced braces, a motion line with the wrong number of values,
        a non-number, or a truncated file.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except FileNotFoundError:
        raise FileFormatError(path, "file not found") from None
    except OSError as e:
        raise FileFormatError(path, f"cannot read file ({e})") from None
    lines = text.splitlines()
    n_lines = len(lines)
    i = 0

    def next_line():
        nonlocal i
        while i < n_lines:
            s = lines[i].strip()
            i += 1
            if s:
                return i, s  # 1-based line number
        return None, None

    ln, s = next_line()
    if s is None or s.split()[0].upper() != "HIERARCHY":
        raise _err(path, ln or 1, f"expected 'HIERARCHY' at the start of a BVH file, found {s!r}")

    names: list[str | None] = []
    parents: list[int] = []
    offsets: list[list[float] | None] = []
    ends: list[bool] = []
    chans: list[tuple[str, ...] | None] = []
    where: list[int] = []
    stack: list[int] = []
    pending: int | None = None  # joint waiting for its '{'
    seen: dict[str, int] = {}
    done = False
    while not done:
        ln, s = next_line()
        if s is None:
            inside = f" inside joint {names[stack[-1]] or 'End Site'!r}" if stack else ""
            raise _err(path, n_lines, f"file ends in the HIERARCHY section{inside} (truncated?)")
        toks = s.split()
        kw = toks[0].upper()
        if pending is not None and s != "{" and not s.startswith("{"):
            raise _err(path, ln, f"expected '{{' after the joint declared on line {where[pending]}, found {s!r}")
        if kw in ("ROOT", "JOINT") or (kw == "END" and len(toks) > 1 and toks[1].upper().startswith("SITE")):
            is_end = kw == "END"
            if kw == "ROOT" and names:
                raise _err(path, ln, "a second ROOT; only one hierarchy per file is supported")
            if kw != "ROOT" and not stack:
                raise _err(path, ln, f"{toks[0]} outside the ROOT joint's braces")
            if kw == "JOINT" and not names:
                raise _err(path, ln, "JOINT before ROOT")
            if stack and ends[stack[-1]]:
                raise _err(path, ln, "an End Site cannot have children")
            parts = s.split(None, 2 if is_end else 1)
            rest = parts[-1] if len(parts) == (3 if is_end else 2) else ""
            brace = s.endswith("{")  # "JOINT name {" or "End Site{" opens on the same line
            if brace:
                rest = rest[:-1].strip() if rest.endswith("{") else rest
            if is_end:
                name = None
            else:
                name = rest
                if not name:
                    raise _err(path, ln, f"{toks[0]} without a name")
                if name in seen:
                    raise _err(path, ln, f"joint name {name!r} repeats line {seen[name]}; joint names must be unique")
                seen[name] = ln
            names.append(name)
            parents.append(stack[-1] if stack else -1)
            offsets.append(None)
            ends.append(is_end)
            chans.append(() if is_end else None)
            where.append(ln)
            if brace:
                stack.append(len(names) - 1)
            else:
                pending = len(names) - 1
        elif s.startswith("{"):
            if pending is None:
                raise _err(path, ln, "unexpected '{'")
            stack.append(pending)
            pending = None
            if s != "{":
                raise _err(path, ln, f"put '{{' on its own line, found {s!r}")
        elif s == "}":
            if not stack:
                raise _err(path, ln, "unmatched '}'")
            j = stack.pop()
            if offsets[j] is None:
                raise _err(path, ln, f"joint {names[j] or 'End Site'!r} (line {where[j]}) has no OFFSET")
            if chans[j] is None:
                chans[j] = ()  # a joint without CHANNELS has none
            if not stack:
                done = True
        elif kw == "OFFSET":
            if not stack:
                raise _err(path, ln, "OFFSET outside a joint")
            j = stack[-1]
            if offsets[j] is not None:
                raise _err(path, ln, "a second OFFSET for the same joint")
            if len(toks) != 4:
                raise _err(path, ln, f"OFFSET needs 3 numbers, found {len(toks) - 1}")
            offsets[j] = _floats(path, ln, toks[1:], "OFFSET")
        elif kw == "CHANNELS":
            if not stack:
                raise _err(path, ln, "CHANNELS outside a joint")
            j = stack[-1]
            if ends[j]:
                raise _err(path, ln, "an End Site cannot have CHANNELS")
            if chans[j] is not None:
                raise _err(path, ln, "a second CHANNELS line for the same joint")
            if len(toks) < 2 or not toks[1].isdigit():
                raise _err(path, ln, f"bad CHANNELS line {s!r}: expected 'CHANNELS <count> <names...>'")
            n = int(toks[1])
            got = toks[2:]
            if len(got) != n:
                raise _err(path, ln, f"CHANNELS says {n} channels but names {len(got)}: {s!r}")
            canon = []
            for c in got:
                if c.lower() not in _CANON:
                    raise _err(path, ln, f"unknown channel {c!r}; BVH channels are {', '.join(BVH_CHANNELS)}")
                canon.append(_CANON[c.lower()])
            if len(set(canon)) != len(canon):
                raise _err(path, ln, f"a channel repeats in {s!r}")
            chans[j] = tuple(canon)
        else:
            raise _err(path, ln, f"unexpected {toks[0]!r} in the HIERARCHY section")

    ln, s = next_line()
    if s is None:
        raise _err(path, n_lines, "file ends before the MOTION section (truncated?)")
    if s.upper() != "MOTION":
        raise _err(path, ln, f"expected 'MOTION' after the hierarchy, found {s!r}")
    ln, s = next_line()
    m = re.fullmatch(r"frames\s*:\s*(\d+)", s or "", flags=re.IGNORECASE)
    if not m:
        raise _err(path, ln or n_lines, f"expected 'Frames: <count>', found {s!r}")
    n_frames = int(m.group(1))
    ln, s = next_line()
    m = re.fullmatch(r"frame\s+time\s*:\s*(\S+)", s or "", flags=re.IGNORECASE)
    if not m:
        raise _err(path, ln or n_lines, f"expected 'Frame Time: <seconds>', found {s!r}")
    ft_text = m.group(1)
    (frame_time,) = _floats(path, ln, [ft_text], "Frame Time")
    if not math.isfinite(frame_time) or frame_time <= 0:
        raise _err(path, ln, f"Frame Time must be a positive number of seconds, found {ft_text!r}")

    columns = []
    C = 0
    for cj in chans:
        columns.append(C)
        C += len(cj)
    values = np.empty((n_frames, C))
    for f in range(n_frames):
        ln, s = next_line()
        if s is None:
            raise _err(path, n_lines, f"file ends after {f} of the {n_frames} frames its header announces (truncated?)")
        toks = s.split()
        if len(toks) != C:
            last = all(not ln_.strip() for ln_ in lines[i:])
            hint = f" on the last line of the file, with {n_frames - f - 1} more frame(s) announced (truncated?)" if last and len(toks) < C else ""
            raise _err(path, ln, f"frame {f}: expected {C} values (one per channel), found {len(toks)}{hint}")
        try:
            values[f] = np.array(toks, dtype=np.float64)
        except ValueError:
            _floats(path, ln, toks, f"frame {f}")  # raises with the offending value
    ln, s = next_line()
    if s is not None:
        raise _err(path, ln, f"unexpected text after the {n_frames} frames the header announces: {s[:40]!r}")

    # Name the end sites now that every real name is known.
    taken = set(n for n in names if n is not None)
    final = []
    for j, n in enumerate(names):
        if n is None:
            base = f"{names[parents[j]]}_end"
            n, k = base, 2
            while n in taken:
                n, k = f"{base}{k}", k + 1
            taken.add(n)
        final.append(n)
    off = np.array(offsets, dtype=np.float64).reshape(-1, 3)
    return BvhFile(path, tuple(final), tuple(parents), off, tuple(ends), tuple(chans), frame_time, ft_text, values, tuple(columns))


def _snap_fps(frame_time: float, text: str) -> float:
    fps = 1.0 / frame_time
    n = round(fps)
    if n >= 1 and "." in text and "e" not in text.lower():
        decimals = len(text.split(".")[1])
        if f"{1.0 / n:.{decimals}f}" == f"{frame_time:.{decimals}f}":
            return float(n)
    return fps


def bvh_units_per_metre(raw: BvhFile, units: str = "auto") -> float:
    """File units per metre for ``units`` (``"auto"`` as described in the module docstring)."""
    if units not in ("auto", *UNITS):
        raise InputError(f"BVH units must be 'auto', 'cm', 'm' or 'mm', got {units!r}")
    if units != "auto":
        return UNITS[units]
    rest = np.zeros_like(raw.offsets)
    for j, p in enumerate(raw.parents):
        rest[j] = raw.offsets[j] + (rest[p] if p >= 0 else 0.0)
    extent = float(np.max(np.ptp(rest, axis=0))) if len(rest) else 0.0
    if extent == 0.0:
        root_ch = raw.channels[0]
        cols = [raw.columns[0] + k for k, c in enumerate(root_ch) if c.endswith("position")]
        if cols and raw.values.shape[0]:
            extent = float(np.max(np.ptp(raw.values[:, cols], axis=0)))
    return UNITS["cm"] if extent > _AUTO_CM_ABOVE else UNITS["m"]


def read_bvh(path: str | os.PathLike, *, units: str = "auto") -> Motion:
    """Read a BVH file.

    Parameters
    ----------
    path : path-like
    units : {"auto", "cm", "m", "mm"}
        Length unit of the file (see the module docstring for ``"auto"``).

    Returns
    -------
    Motion
        ``motion.skeleton`` carries the hierarchy (metres), ``end_sites`` and ``channels``;
        rotations are unit quaternions xyzw relative to the parent; ``root_translation_m`` is
        ``(OFFSET + position channels)`` of the root in metres; ``joint_translations_m`` is set when
        a non-root joint has position channels.

    Raises
    ------
    FileFormatError
        Malformed or truncated file (names the file and line).
    """
    raw = read_bvh_raw(path)
    upm = bvh_units_per_metre(raw, units)
    J = len(raw.joint_names)
    F = raw.values.shape[0]
    offsets = raw.offsets / upm
    rot = np.empty((F, J, 4))
    local_t = np.broadcast_to(offsets, (F, J, 3)).copy()
    moving = False
    for j, cj in enumerate(raw.channels):
        c0 = raw.columns[j]
        order = "".join(c[0] for c in cj if c.endswith("rotation"))
        if order:
            cols = [c0 + k for k, c in enumerate(cj) if c.endswith("rotation")]
            rot[:, j] = qn.quat_from_euler(np.deg2rad(raw.values[:, cols]), order)
        else:
            rot[:, j] = qn.quat_identity()
        for k, c in enumerate(cj):
            if c.endswith("position"):
                local_t[:, j, "XYZ".index(c[0])] += raw.values[:, c0 + k] / upm
                moving = moving or j > 0
    skeleton = Skeleton(raw.joint_names, raw.parents, offsets, end_sites=raw.end_sites, channels=raw.channels)
    return Motion(
        skeleton,
        _snap_fps(raw.frame_time, raw.frame_time_text),
        local_t[:, 0],
        rot,
        local_t if moving else None,
    )


# ---------------------------------------------------------------------------------------------
# writing


def _fmt(x: float) -> str:
    r = repr(x)
    if "e" in r or "n" in r:  # tiny/huge numbers: positional, still the shortest exact digits
        r = np.format_float_positional(x, unique=True, trim="-")
    return r


def _joint_layout(motion: Motion, j: int, local_t: np.ndarray, unwrap: bool) -> tuple[tuple[str, ...], np.ndarray]:
    """Channels of joint j and their values (F, n) in file units (metres here) and degrees."""
    sk = motion.skeleton
    F = motion.n_frames
    if sk.end_sites[j]:
        dev = np.abs(local_t[:, j] - sk.rest_offsets_m[j]).max(initial=0.0)
        if dev > _ZERO_TOL:
            raise InputError(
                f"write_bvh: end site {sk.joint_names[j]!r} has an animated translation ({dev:.3g} m); "
                "BVH end sites cannot move"
            )
        return (), np.zeros((F, 0))
    if sk.channels is not None:
        chans = list(sk.channels[j])
    else:
        chans = list(_DEFAULT_ROOT if j == 0 else _DEFAULT_JOINT)
    pos_axes = [c[0] for c in chans if c.endswith("position")]
    rot_axes = "".join(c[0] for c in chans if c.endswith("rotation"))

    dev = local_t[:, j] - sk.rest_offsets_m[j]  # (F, 3) translation added to OFFSET
    missing = [a for a in "XYZ" if a not in pos_axes]
    if any(np.abs(dev[:, "XYZ".index(a)]).max(initial=0.0) > _ZERO_TOL for a in missing):
        # The translation moves along an axis without a channel: give the joint all three.
        chans = [c for c in chans if not c.endswith("position")]
        chans = ["Xposition", "Yposition", "Zposition"] + chans
        pos_axes = ["X", "Y", "Z"]

    q = motion.rotations_xyzw[:, j]
    full = rot_axes + "".join(a for a in "ZYX" if a not in rot_axes) if len(rot_axes) < 3 else rot_axes
    ang = qn.quat_to_euler(q, full)  # (F, 3) radians in the order `full`
    if len(rot_axes) < 3 and np.abs(ang[:, len(rot_axes):]).max(initial=0.0) > _ZERO_TOL:
        # The rotation needs axes the joint has no channel for: write all three.
        chans = [c for c in chans if not c.endswith("rotation")] + [f"{a}rotation" for a in full]
        rot_axes = full
    ang = ang[:, : len(rot_axes)]
    if unwrap and F > 1:
        ang = np.unwrap(ang, axis=0)
    out = np.empty((F, len(chans)))
    r = 0
    for k, c in enumerate(chans):
        if c.endswith("position"):
            out[:, k] = dev[:, "XYZ".index(c[0])]
        else:
            out[:, k] = np.rad2deg(ang[:, r])
            r += 1
    return tuple(chans), out


def write_bvh(path: str | os.PathLike, motion: Motion, *, units: str = "cm", unwrap: bool = True) -> Path:
    """Write a Motion as a BVH file (atomically).

    Parameters
    ----------
    path : path-like
    motion : Motion
        Every frame must be tracked (finite); fill or drop untracked frames first.
    units : {"cm", "m", "mm"}
        Length unit written (offsets and position channels).
    unwrap : bool
        Make each Euler angle curve continuous over frames (no jumps of 360 degrees), as animation
        tools like; False writes every angle in [-180, 180].

    Returns
    -------
    Path

    Notes
    -----
    Leaf joints that are not end sites get an ``End Site`` with a zero offset (BVH needs one under
    every leaf); reading the file back adds those as ``"<leaf>_end"`` joints.
    """
    if not isinstance(motion, Motion):
        raise InputError(f"write_bvh: expected a Motion, got {type(motion).__name__}")
    if units not in UNITS:
        raise InputError(f"write_bvh: units must be 'cm', 'm' or 'mm', got {units!r}")
    bad = np.flatnonzero(~motion.tracked())
    if bad.size:
        raise InputError(
            f"write_bvh: {bad.size} untracked (NaN) frames, first {bad[:5].tolist()}; BVH has no missing values, "
            "interpolate or drop them first"
        )
    upm = UNITS[units]
    sk = motion.skeleton
    J = sk.n_joints
    local_t = motion.local_translations_m()
    layouts = [_joint_layout(motion, j, local_t, unwrap) for j in range(J)]
    children = [[] for _ in range(J)]
    for j in range(1, J):
        children[sk.parents[j]].append(j)

    def fmt_vec(v):
        return " ".join(_fmt(float(x)) for x in v)

    out: list[str] = ["HIERARCHY"]
    order: list[int] = []

    # Depth-first, children in index order; iterative so deep chains need no recursion.
    todo: list[tuple[int, int, bool]] = [(0, 0, False)]
    while todo:
        j, depth, closing = todo.pop()
        ind = "\t" * depth
        if closing:
            if not children[j]:
                out.extend([f"{ind}\tEnd Site", f"{ind}\t{{", f"{ind}\t\tOFFSET 0 0 0", f"{ind}\t}}"])
            out.append(f"{ind}}}")
            continue
        off = sk.rest_offsets_m[j] * upm
        if sk.end_sites[j]:
            out.extend([f"{ind}End Site", f"{ind}{{", f"{ind}\tOFFSET {fmt_vec(off)}", f"{ind}}}"])
            continue
        chans = layouts[j][0]
        out.append(f"{ind}{'ROOT' if j == 0 else 'JOINT'} {sk.joint_names[j]}")
        out.append(f"{ind}{{")
        out.append(f"{ind}\tOFFSET {fmt_vec(off)}")
        out.append(f"{ind}\tCHANNELS {len(chans)}" + "".join(f" {c}" for c in chans))
        order.append(j)
        todo.append((j, depth, True))
        todo.extend((c, depth + 1, False) for c in reversed(children[j]))

    F = motion.n_frames
    blocks = []
    for j in order:
        chans, vals = layouts[j]
        vals = vals.copy()
        for k, c in enumerate(chans):
            if c.endswith("position"):
                vals[:, k] *= upm
        blocks.append(vals)
    table = np.concatenate(blocks, axis=1) if blocks else np.zeros((F, 0))
    out += ["MOTION", f"Frames: {F}", f"Frame Time: {_fmt(1.0 / motion.fps)}"]
    out += [" ".join(map(_fmt, row)) for row in table.tolist()]
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(out) + "\n", encoding="utf-8")
    return path
