"""The CANDIDE-3 parameterised face model: loading, geometry, and the metric face frame.

CANDIDE-3.1.6 (J. Ahlberg, Image Coding Group, Linköping University; after Rydfalk 1987) ships
with the package as ``tracking/face/data/candide3_v3.1.6.wfm`` (see ``data/ATTRIBUTION.txt``).
It has 113 vertices, 184 triangles, 65 animation units (11 action-unit vectors "AUV" and 54
MPEG-4 facial animation parameters "FAP") and 14 shape units; no texture coordinates.

Geometry (Ahlberg 2001, eqs. 1-4)::

    g = R @ (scale * (g0 + sum_i sigma_i S_i + sum_j alpha_j A_j)) + t

with ``g0`` the neutral vertices, ``S_i`` shape-unit deltas (static, per person), ``A_j``
animation-unit deltas (dynamic, 0 = at rest, about 1 = full activation), ``scale`` the model
unit in metres, ``R`` the head rotation and ``t`` its translation.

Model frame: right-handed, +x towards the subject's left (MPEG-4 "l" side), +y up, +z out of
the face (the nose tip is the vertex of largest z). Looking at the model from the front (from
+z) you therefore see its left side on your right. The origin lies on the mid-line a little
below the eyes. Model coordinates are unit-less (x in [-0.61, 0.61], y in [-0.852, 1.061]);
:func:`metric_scale` gives the scale that makes the outer eye corners (vertices
:data:`OUTER_EYE_CORNERS` = 20 (left) and 53 (right)) a given distance apart in metres.

Unit naming. Every unit keeps its name as written in the file (comment line, whitespace
collapsed), e.g. ``"AUV11 Jaw drop (AU26/27)"`` or ``"FAP 3 open_jaw"``, and gets a short
``key`` (``"jaw_drop"``, ``"open_jaw"``). Either may be used wherever a unit is looked up.
Two units are defined here because the file lacks them (Ahlberg 2001, App. C lists them as
AUV4 and AUV12 but v3.1.6 does not contain them):

- ``"smile"`` (AU12, lip-corner puller): the outer and inner lip corners (31/64, 88/89) move up
  and out (the directions of FAPs 12/13/59/60 "raise cornerlip" and 53/54 "stretch cornerlip"),
  the lip mid-points follow partly and the cheeks (90/91, 27/60) lift.
- ``"inner_brow_raiser"`` (AU1): the inner eyebrow points 17/50 (FAPs 31/32) rise, the middle
  points 16/18/49/51 (FAPs 33/34) half as much.

FAP units. The file gives a FAP as a direction per unit of the FAP's unit (FAPU: MNS
mouth-nose separation, MW mouth width, ENS eye-nose separation, ES eye separation, IRISD
iris diameter). By default (``fap_scale="fapu"``) each FAP delta is multiplied by its FAPU
measured on the neutral model, so weight 1 moves the vertices by one FAPU (e.g. "open_jaw" 1
lowers the chin by a mouth-nose separation; "close_t_l_eyelid" 1 lowers the upper lid by an
iris diameter). FAPs without a FAPU (eyeball yaw/pitch/thrust, pupil dilation) keep the file's
deltas. ``fap_scale="raw"`` keeps every delta as in the file.

Tracked animation units (:data:`TRACKED_AUS`, keys; the face tracker estimates these and
``face.json`` carries them):

================== ===================================== ===========
key                unit                                  FACS
================== ===================================== ===========
jaw_drop           AUV11 Jaw drop                        AU26/27
inner_brow_raiser  defined here (FAPs 31-34)             AU1
outer_brow_raiser  AUV5 Outer brow raiser                AU2
brow_lowerer       AUV3 Brow lowerer                     AU4
lip_stretcher      AUV2 Lip stretcher                    AU20
smile              defined here (FAPs 12/13/53/54/59/60) AU12
eyes_closed        AUV6 Eyes closed                      AU42-45
upper_lip_raiser   AUV0 Upper lip raiser                 AU10
lip_corner_depressor AUV14 Lip corner depressor          AU13/15
================== ===================================== ===========

The ``face.json`` file (format ``markerless.face`` v1) is read and written by
:func:`read_face_json` / :func:`write_face_json` through :class:`FaceTrack` (defined in
:mod:`tracking.face.facefile`, re-exported here).
"""

from __future__ import annotations

import importlib.resources
import math
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from capture.arrays import readonly as _readonly
from capture.errors import FileFormatError, InputError, ShapeError
from tracking.face.facefile import (  # face.json lives there; re-exported here
    DEFAULT_EYE_CORNER_DISTANCE_M,
    FACE_FORMAT,
    FaceTrack,
    read_face_json,
    write_face_json,
)

__all__ = [
    "CandideUnit",
    "CandideModel",
    "load_candide",
    "default_candide_path",
    "candide_geometry",
    "candide_geometry_torch",
    "CandideTorch",
    "metric_scale",
    "fapu_values",
    "OUTER_EYE_CORNERS",
    "INNER_EYE_CORNERS",
    "UNUSED_VERTICES",
    "TRACKED_AUS",
    "DEFAULT_EYE_CORNER_DISTANCE_M",
    "FaceTrack",
    "write_face_json",
    "read_face_json",
    "FACE_FORMAT",
]

#: Vertices of the outer eye corners (MPEG-4 FFP 3.12 / 3.11): (subject's left, subject's right).
OUTER_EYE_CORNERS: tuple[int, int] = (20, 53)
#: Vertices of the inner eye corners (MPEG-4 FFP 3.8 / 3.7): (left, right).
INNER_EYE_CORNERS: tuple[int, int] = (23, 56)
#: Vertices no face references (duplicates of mid-line vertices, "Not used" in Ahlberg 2001 App. A).
UNUSED_VERTICES: tuple[int, ...] = (4, 35, 36, 37, 38, 39, 41, 42, 43)

#: Keys of the animation units the face tracker estimates, in ``face.json`` order.
TRACKED_AUS: tuple[str, ...] = (
    "jaw_drop",
    "inner_brow_raiser",
    "outer_brow_raiser",
    "brow_lowerer",
    "lip_stretcher",
    "smile",
    "eyes_closed",
    "upper_lip_raiser",
    "lip_corner_depressor",
)


_FAPU_NAMES = ("MNS", "MW", "ENS", "ES", "IRISD", "AU")

# Units defined here: key -> (name, {vertex: (dx, dy, dz)}) in model units. Left-side (+x)
# vertices are listed; the right-side mirror (x negated) is added by _mirror().
_SMILE_LEFT = {
    31: (0.040, 0.070, -0.030),  # outer lip corner: up, out, back (FAP 59 / 53)
    88: (0.035, 0.060, -0.030),  # inner lip corner (FAP 12 / 6)
    79: (0.015, 0.025, -0.005),  # upper lip, outer part
    81: (0.015, 0.020, -0.005),  # upper lip, inner contour
    83: (0.015, 0.025, -0.005),  # lower lip, inner contour
    85: (0.020, 0.030, -0.010),  # lower lip, outer part
    90: (0.015, 0.030, 0.010),  # cheek beside the mouth corner
    27: (0.000, 0.020, 0.010),  # cheek (FAP 41 lift_l_cheek)
}
_INNER_BROW_LEFT = {
    17: (0.000, 0.160, -0.015),  # inner eyebrow (FAP 31)
    16: (0.000, 0.080, -0.010),  # middle eyebrow, upper (FAP 33)
    18: (0.000, 0.080, -0.010),  # middle eyebrow, lower (FAP 33)
    15: (0.000, 0.020, 0.000),  # outer eyebrow, a little
}
# left vertex -> right vertex (the model is mirror-symmetric about x = 0)
_MIRROR = {31: 64, 88: 89, 79: 80, 81: 82, 83: 84, 85: 86, 90: 91, 27: 60, 17: 50, 16: 49, 18: 51, 15: 48}


def _mirror(left: Mapping[int, tuple[float, float, float]]) -> dict[int, tuple[float, float, float]]:
    out = dict(left)
    for v, (dx, dy, dz) in left.items():
        out[_MIRROR[v]] = (-dx, dy, dz)
    return out


_DEFINED_UNITS = {
    "smile": ("smile (AU12, defined by markerless from FAPs 12/13/53/54/59/60)", _mirror(_SMILE_LEFT)),
    "inner_brow_raiser": ("inner brow raiser (AU1, defined by markerless from FAPs 31-34)", _mirror(_INNER_BROW_LEFT)),
}



@dataclass(frozen=True)
class CandideUnit:
    """One shape or animation unit: a sparse set of vertex displacements.

    Attributes
    ----------
    name : str
        The unit's name as in the file (comment line, whitespace collapsed).
    key : str
        Short snake-case identifier (``"jaw_drop"``, ``"open_jaw"``, ``"head_height"``).
    vertex_indices : (n,) int64
        Vertices the unit moves.
    displacements : (n, 3) float64, model units
        Displacement of each vertex per unit weight, as used in the geometry (FAPs scaled by their
        FAPU unless loaded with ``fap_scale="raw"``).
    fapu : str or None
        The FAP unit named in the file (``"MNS"``, ``"MW"``, ``"ENS"``, ``"ES"``, ``"IRISD"``), None
        for AUVs, shape units, FAPs without one and the units defined here.
    fapu_value : float
        Factor applied to the file's displacements (1.0 unless a FAPU scaled them).
    source_line : int
        1-based line of the unit's vertex count in the file (0 for units defined here).
    """

    name: str
    key: str
    vertex_indices: np.ndarray
    displacements: np.ndarray
    fapu: str | None = None
    fapu_value: float = 1.0
    source_line: int = 0

    def __post_init__(self):
        object.__setattr__(self, "vertex_indices", _readonly(self.vertex_indices, np.int64))
        object.__setattr__(self, "displacements", _readonly(self.displacements, np.float64))

    def dense(self, n_vertices: int) -> np.ndarray:
        """The displacement field, ``(n_vertices, 3) float64`` model units (repeated vertices add)."""
        d = np.zeros((n_vertices, 3))
        np.add.at(d, self.vertex_indices, self.displacements)
        return d


@dataclass(frozen=True)
class CandideModel:
    """The CANDIDE-3 model as loaded from a ``.wfm`` file.

    Attributes
    ----------
    vertices0 : (113, 3) float64, model units
        Neutral vertices in the model frame (+x subject's left, +y up, +z out of the face).
    faces : (184, 3) int32
        Triangles, vertex indices. The file's triangles are not consistently wound; the loader
        re-orients them (same vertex triples) so every one is counter-clockwise seen from outside
        (in front of the face), as :class:`markerless.synthetic.mesh.Mesh` expects.
    animation_units : tuple of CandideUnit
        The file's 65 units in file order, then ``smile`` and ``inner_brow_raiser``.
    shape_units : tuple of CandideUnit
        The file's 14 shape units.
    source : str
        Path of the file it was read from.
    au_deltas : (A, 113, 3) float64
        Dense animation-unit deltas (A = len(animation_units)), derived.
    su_deltas : (S, 113, 3) float64
        Dense shape-unit deltas, derived.
    """

    vertices0: np.ndarray
    faces: np.ndarray
    animation_units: tuple[CandideUnit, ...]
    shape_units: tuple[CandideUnit, ...]
    source: str = ""
    au_deltas: np.ndarray = field(init=False, repr=False)
    su_deltas: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        object.__setattr__(self, "vertices0", _readonly(self.vertices0, np.float64))
        object.__setattr__(self, "faces", _readonly(self.faces, np.int32))
        object.__setattr__(self, "animation_units", tuple(self.animation_units))
        object.__setattr__(self, "shape_units", tuple(self.shape_units))
        n = self.vertices0.shape[0]
        au = np.stack([u.dense(n) for u in self.animation_units]) if self.animation_units else np.zeros((0, n, 3))
        su = np.stack([u.dense(n) for u in self.shape_units]) if self.shape_units else np.zeros((0, n, 3))
        object.__setattr__(self, "au_deltas", _readonly(au))
        object.__setattr__(self, "su_deltas", _readonly(su))

    @property
    def n_vertices(self) -> int:
        return int(self.vertices0.shape[0])

    @property
    def au_names(self) -> tuple[str, ...]:
        return tuple(u.name for u in self.animation_units)

    @property
    def au_keys(self) -> tuple[str, ...]:
        return tuple(u.key for u in self.animation_units)

    @property
    def su_names(self) -> tuple[str, ...]:
        return tuple(u.name for u in self.shape_units)

    @property
    def su_keys(self) -> tuple[str, ...]:
        return tuple(u.key for u in self.shape_units)

    def au_index(self, name: str) -> int:
        """Index of an animation unit by key or file name."""
        return _unit_index(self.animation_units, name, "animation unit")

    def su_index(self, name: str) -> int:
        """Index of a shape unit by key or file name."""
        return _unit_index(self.shape_units, name, "shape unit")

    def au_vector(self, au: Mapping[str, float] | Sequence[float] | np.ndarray | None) -> np.ndarray:
        """Animation weights as a dense ``(..., A) float64`` vector (dict keys: unit key or name)."""
        return _weights(au, self.animation_units, "animation unit")

    def su_vector(self, shape: Mapping[str, float] | Sequence[float] | np.ndarray | None) -> np.ndarray:
        """Shape weights as a dense ``(..., S) float64`` vector (dict keys: unit key or name)."""
        return _weights(shape, self.shape_units, "shape unit")


def _unit_index(units: Sequence[CandideUnit], name: str, what: str) -> int:
    for i, u in enumerate(units):
        if u.key == name or u.name == name:
            return i
    known = ", ".join(u.key for u in units)
    raise InputError(f"unknown Candide {what} {name!r}; known keys: {known}")


def _weights(w, units: Sequence[CandideUnit], what: str) -> np.ndarray:
    n = len(units)
    if w is None:
        return np.zeros(n)
    if isinstance(w, Mapping):
        out = np.zeros(n)
        for k, v in w.items():
            out[_unit_index(units, k, what)] += float(v)
        return out
    a = np.asarray(w, dtype=np.float64)
    if a.ndim == 0 or a.shape[-1] != n:
        raise ShapeError(f"{what} weights: expected shape (..., {n}), got {a.shape}")
    return a


# ----------------------------------------------------------------------------------------------
# .wfm parsing


def default_candide_path() -> Path:
    """Path of the shipped ``candide3_v3.1.6.wfm``."""
    return Path(str(importlib.resources.files("tracking.face").joinpath("data/candide3_v3.1.6.wfm")))


class _Lines:
    """Cursor over a .wfm file's lines that gathers the comments met since the last data line."""

    def __init__(self, path: str, text: str):
        self.path = path
        self.lines = text.splitlines()
        self.i = 0  # next line to look at (0-based)
        self.comments: list[str] = []
        self.last = 0  # 1-based number of the last data line returned

    def error(self, msg: str, line: int | None = None) -> FileFormatError:
        ln = self.last if line is None else line
        return FileFormatError(
            self.path, f"line {ln}: {msg}; the file looks truncated or corrupt - use the shipped "
            "candide3_v3.1.6.wfm or a complete CANDIDE-3 .wfm file"
        )

    def data(self, what: str) -> tuple[list[str], int]:
        """Next non-blank, non-comment line split in tokens, and its 1-based number."""
        while self.i < len(self.lines):
            raw = self.lines[self.i]
            self.i += 1
            s = raw.strip()
            if not s:
                continue
            if s.startswith("#"):
                self.comments.append(s.lstrip("#").strip())
                continue
            self.last = self.i
            return s.split(), self.i
        raise self.error(f"unexpected end of file while reading {what}", line=len(self.lines))

    def take_comments(self) -> list[str]:
        c = [x for x in self.comments if x]
        self.comments = []
        return c

    def seek_section(self, title: str) -> None:
        """Skip to the line after the comment ``# <title>``."""
        while self.i < len(self.lines):
            s = self.lines[self.i].strip()
            self.i += 1
            if s.startswith("#") and s.lstrip("#").strip().upper().startswith(title):
                self.comments = []
                return
        raise self.error(f"section '# {title}' not found", line=len(self.lines))

    def count(self, what: str) -> int:
        tok, ln = self.data(what)
        if len(tok) != 1:
            raise self.error(f"expected one integer (the number of {what}), found {' '.join(tok)!r}", ln)
        try:
            n = int(tok[0])
        except ValueError:
            raise self.error(f"expected the number of {what}, found {tok[0]!r}", ln) from None
        if n < 0:
            raise self.error(f"negative number of {what}: {n}", ln)
        return n

    def numbers(self, what: str, n: int) -> tuple[list[float], int]:
        tok, ln = self.data(what)
        if len(tok) != n:
            raise self.error(f"expected {n} numbers for {what}, found {len(tok)}: {' '.join(tok)!r}", ln)
        try:
            return [float(t) for t in tok], ln
        except ValueError:
            raise self.error(f"expected numbers for {what}, found {' '.join(tok)!r}", ln) from None


def _slug(s: str) -> str:
    s = re.sub(r"\(.*?\)", " ", s)
    s = re.sub(r"[^0-9a-zA-Z]+", "_", s).strip("_").lower()
    return s or "unit"


def _unit_key(name: str) -> str:
    m = re.match(r"^AUV\s*\d+\s+(.*)$", name, flags=re.I)
    if m:
        return _slug(m.group(1))
    m = re.match(r"^FAP\s*\d+\s+(.*)$", name, flags=re.I)
    if m:
        return _slug(m.group(1))
    return _slug(name)


def _read_units(cur: _Lines, what: str, n_vertices: int) -> list[tuple[str, str | None, np.ndarray, np.ndarray, int]]:
    n_units = cur.count(f"{what}s")
    cur.take_comments()
    units = []
    for k in range(n_units):
        label = f"{what} {k + 1} of {n_units}"
        n, ln_count = cur.count(f"displaced vertices of {label}"), cur.last
        comments = cur.take_comments()
        name = " ".join(comments[0].split()) if comments else f"{what} {k}"
        fapu = comments[1].strip().upper() if len(comments) > 1 and comments[1].strip().upper() in _FAPU_NAMES else None
        idx = np.zeros(n, dtype=np.int64)
        disp = np.zeros((n, 3))
        for r in range(n):
            vals, ln = cur.numbers(f"{label} '{name}' (vertex dx dy dz)", 4)
            v = vals[0]
            if v != int(v) or not 0 <= int(v) < n_vertices:
                raise cur.error(f"{label} '{name}': vertex index {vals[0]!r} is not in 0..{n_vertices - 1}", ln)
            idx[r] = int(v)
            disp[r] = vals[1:]
        units.append((name, fapu, idx, disp, ln_count))
    return units


def _orient_faces(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Wind triangles consistently (flood fill over shared edges), outward = towards +z on the whole."""
    faces = faces.copy()
    nf = len(faces)
    edge_faces: dict[tuple[int, int], list[int]] = {}
    for i, t in enumerate(faces):
        for a, b in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0])):
            edge_faces.setdefault((min(a, b), max(a, b)), []).append(i)
    done = np.zeros(nf, dtype=bool)
    for seed in range(nf):
        if done[seed]:
            continue
        comp = [seed]
        done[seed] = True
        stack = [seed]
        while stack:
            i = stack.pop()
            t = faces[i]
            for a, b in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0])):
                for j in edge_faces[(min(a, b), max(a, b))]:
                    if done[j]:
                        continue
                    u = faces[j]
                    # consistent neighbours traverse the shared edge in opposite directions
                    same = any((u[k], u[(k + 1) % 3]) == (a, b) for k in range(3))
                    if same:
                        faces[j] = u[::-1].copy()
                    done[j] = True
                    comp.append(j)
                    stack.append(j)
        f = faces[comp]
        nz = np.cross(verts[f[:, 1]] - verts[f[:, 0]], verts[f[:, 2]] - verts[f[:, 0]])[:, 2].sum()
        if nz < 0:
            faces[comp] = f[:, ::-1]
    return faces


def fapu_values(vertices0: np.ndarray) -> dict[str, float]:
    """The MPEG-4 FAP units measured on neutral Candide vertices (Ahlberg 2001, Table 2).

    Parameters
    ----------
    vertices0 : (113, 3) float64, model units

    Returns
    -------
    dict
        ``{"MW": 31.x - 64.x, "MNS": 6.y - 87.y, "ENS": pupil.y - 6.y, "ES": lpupil.x - rpupil.x,
        "IRISD": 73.y - 74.y}`` (absolute values, model units); pupils are the means of the iris
        quad vertices 67, 68, 71, 72 (left) and 69, 70, 73, 74 (right).
    """
    v = np.asarray(vertices0, dtype=np.float64)
    lp = v[[67, 68, 71, 72]].mean(axis=0)
    rp = v[[69, 70, 73, 74]].mean(axis=0)
    return {
        "MW": float(abs(v[31, 0] - v[64, 0])),
        "MNS": float(abs(v[6, 1] - v[87, 1])),
        "ENS": float(abs(0.5 * (lp[1] + rp[1]) - v[6, 1])),
        "ES": float(abs(lp[0] - rp[0])),
        "IRISD": float(abs(v[73, 1] - v[74, 1])),
    }


def load_candide(path: str | os.PathLike | None = None, *, fap_scale: str = "fapu") -> CandideModel:
    """Read a CANDIDE-3 ``.wfm`` file.

    Parameters
    ----------
    path : path-like, optional
        The file; default the shipped ``candide3_v3.1.6.wfm`` (:func:`default_candide_path`).
    fap_scale : {"fapu", "raw"}
        "fapu" (default): FAP deltas are multiplied by their FAP unit so weight 1 moves a vertex by
        one FAPU; "raw": all deltas as in the file.

    Returns
    -------
    CandideModel
        The file's vertices, faces, units, plus the ``smile`` and ``inner_brow_raiser`` units.

    Raises
    ------
    FileFormatError
        Missing, truncated or corrupt file; the message names the file and the line.
    """
    if fap_scale not in ("fapu", "raw"):
        raise InputError(f"load_candide: fap_scale must be 'fapu' or 'raw', got {fap_scale!r}")
    p = default_candide_path() if path is None else Path(path)
    try:
        text = p.read_bytes().decode("latin-1")
    except FileNotFoundError:
        raise FileFormatError(p, "Candide model file not found; leave the path out to use the shipped model") from None
    except OSError as e:
        raise FileFormatError(p, f"cannot read Candide model file ({e})") from None
    cur = _Lines(str(p), text)

    cur.seek_section("VERTEX LIST")
    nv = cur.count("vertices")
    if nv == 0:
        raise cur.error("the vertex list is empty")
    verts = np.array([cur.numbers(f"vertex {i}", 3)[0] for i in range(nv)])

    cur.seek_section("FACE LIST")
    nf = cur.count("faces")
    faces = np.zeros((nf, 3), dtype=np.int64)
    for i in range(nf):
        vals, ln = cur.numbers(f"face {i}", 3)
        if any(v != int(v) or not 0 <= int(v) < nv for v in vals):
            raise cur.error(f"face {i} refers to a vertex outside 0..{nv - 1}: {vals}", ln)
        faces[i] = [int(v) for v in vals]

    faces = _orient_faces(verts, faces)

    cur.seek_section("ANIMATION UNITS LIST")
    raw_au = _read_units(cur, "animation unit", nv)
    cur.seek_section("SHAPE UNITS LIST")
    raw_su = _read_units(cur, "shape unit", nv)

    fapu = fapu_values(verts) if nv >= 113 else {}
    used: set[str] = set()

    def make(name, fu, idx, disp, ln) -> CandideUnit:
        key = _unit_key(name)
        base, n = key, 2
        while key in used:
            key, n = f"{base}_{n}", n + 1
        used.add(key)
        factor = fapu.get(fu, 1.0) if (fap_scale == "fapu" and fu is not None) else 1.0
        return CandideUnit(name, key, idx, disp * factor, fu, factor, ln)

    aus = [make(*u) for u in raw_au]
    if nv >= 113:
        for key, (name, deltas) in _DEFINED_UNITS.items():
            if key in used:
                continue
            used.add(key)
            vi = np.array(sorted(deltas), dtype=np.int64)
            aus.append(CandideUnit(name, key, vi, np.array([deltas[v] for v in vi])))
    used = set()
    sus = [make(*u) for u in raw_su]
    return CandideModel(verts, faces, tuple(aus), tuple(sus), source=str(p))


# ----------------------------------------------------------------------------------------------
# geometry


def metric_scale(
    model: CandideModel,
    eye_corner_distance_m: float = DEFAULT_EYE_CORNER_DISTANCE_M,
    shape: Mapping[str, float] | np.ndarray | None = None,
) -> float:
    """Scale (metres per model unit) that puts the outer eye corners a given distance apart.

    Parameters
    ----------
    model : CandideModel
    eye_corner_distance_m : float
        Wanted distance between vertices :data:`OUTER_EYE_CORNERS` (20 and 53), metres.
    shape : (S,) float64 or dict, optional
        Shape-unit weights applied before measuring (the eye-width and eye-separation units move
        the corners); default the neutral shape.

    Returns
    -------
    float
        Metres per model unit.
    """
    if not (eye_corner_distance_m > 0 and math.isfinite(eye_corner_distance_m)):
        raise InputError(f"metric_scale: eye_corner_distance_m must be positive, got {eye_corner_distance_m}")
    g = candide_geometry(model, shape)
    a, b = OUTER_EYE_CORNERS
    return float(eye_corner_distance_m / np.linalg.norm(g[a] - g[b]))


def candide_geometry(
    model: CandideModel,
    shape: Mapping[str, float] | np.ndarray | None = None,
    au: Mapping[str, float] | np.ndarray | None = None,
    *,
    scale: float | np.ndarray = 1.0,
    R: np.ndarray | None = None,
    t: np.ndarray | None = None,
) -> np.ndarray:
    """Candide vertices ``R @ (scale * (g0 + S sigma + A alpha)) + t``.

    Parameters
    ----------
    model : CandideModel
    shape : (..., S) float64 or dict {key or name: weight}, optional
        Shape-unit weights sigma; default 0.
    au : (..., A) float64 or dict {key or name: weight}, optional
        Animation-unit weights alpha (A = len(model.animation_units)); default 0.
    scale : float or (..., 1) or (..., 3) float64
        Metres per model unit (isotropic or per axis, applied in the model frame).
    R : (..., 3, 3) float64, optional
        Rotation of the model frame in the world; default identity.
    t : (..., 3) float64, metres, optional
        Position of the model origin in the world; default 0.

    Returns
    -------
    (..., 113, 3) float64
        Vertices in the world frame (model frame if R and t are left out). Leading batch dimensions
        of the arguments broadcast.
    """
    sig = model.su_vector(shape)
    alp = model.au_vector(au)
    g = model.vertices0 + np.tensordot(sig, model.su_deltas, axes=(-1, 0)) + np.tensordot(alp, model.au_deltas, axes=(-1, 0))
    s = np.asarray(scale, dtype=np.float64)
    if s.ndim >= 1 and s.shape[-1] in (1, 3):
        s = s[..., None, :]
    else:
        s = s[..., None, None]
    g = g * s
    if R is not None:
        Rm = np.asarray(R, dtype=np.float64)
        if Rm.shape[-2:] != (3, 3):
            raise ShapeError(f"candide_geometry: R must be (..., 3, 3), got {Rm.shape}")
        g = np.einsum("...ij,...vj->...vi", Rm, g)
    if t is not None:
        tv = np.asarray(t, dtype=np.float64)
        if tv.shape[-1] != 3:
            raise ShapeError(f"candide_geometry: t must be (..., 3), got {tv.shape}")
        g = g + tv[..., None, :]
    return g


class CandideTorch:
    """The model's arrays as torch tensors, for the differentiable :func:`candide_geometry_torch`.

    Parameters
    ----------
    model : CandideModel
    dtype : torch.dtype, default torch.float64
    device : torch.device or str, default "cpu"

    Attributes
    ----------
    vertices0 : Tensor (113, 3)
    au_deltas : Tensor (A, 113, 3)
    su_deltas : Tensor (S, 113, 3)
    """

    def __init__(self, model: CandideModel, dtype=None, device="cpu"):
        import torch

        dtype = torch.float64 if dtype is None else dtype
        self.model = model
        self.vertices0 = torch.tensor(np.array(model.vertices0), dtype=dtype, device=device)
        self.au_deltas = torch.tensor(np.array(model.au_deltas), dtype=dtype, device=device)
        self.su_deltas = torch.tensor(np.array(model.su_deltas), dtype=dtype, device=device)


def candide_geometry_torch(model, shape=None, au=None, *, scale=1.0, R=None, t=None):
    """Torch twin of :func:`candide_geometry`, differentiable in every argument.

    Parameters
    ----------
    model : CandideModel or CandideTorch
        A :class:`CandideTorch` avoids converting the bases on every call and fixes dtype/device.
    shape : Tensor (..., S), optional
    au : Tensor (..., A), optional
    scale : float or Tensor (...,) / (..., 1) / (..., 3)
    R : Tensor (..., 3, 3), optional
    t : Tensor (..., 3), metres, optional

    Returns
    -------
    Tensor (..., 113, 3)
    """
    import torch

    m = model if isinstance(model, CandideTorch) else CandideTorch(model)
    g = m.vertices0
    if shape is not None:
        shape = torch.as_tensor(shape, dtype=g.dtype, device=g.device)
        g = g + torch.tensordot(shape, m.su_deltas, dims=([-1], [0]))
    if au is not None:
        au = torch.as_tensor(au, dtype=g.dtype, device=g.device)
        g = g + torch.tensordot(au, m.au_deltas, dims=([-1], [0]))
    s = torch.as_tensor(scale, dtype=g.dtype, device=g.device)
    if s.ndim >= 1 and s.shape[-1] in (1, 3):
        s = s[..., None, :]
    else:
        s = s[..., None, None]
    g = g * s
    if R is not None:
        g = torch.einsum("...ij,...vj->...vi", torch.as_tensor(R, dtype=g.dtype, device=g.device), g)
    if t is not None:
        g = g + torch.as_tensor(t, dtype=g.dtype, device=g.device)[..., None, :]
    return g

