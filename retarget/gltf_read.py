"""Read glTF 2.0 characters (``.glb`` or ``.gltf``): skins, joint hierarchy, bind pose, inverse
bind matrices, morph targets and their names, and animations.

:func:`read_character` gives a :class:`retarget.character.Character`. The skeleton is made of the
skin's joints plus the nodes between them and their lowest common ancestor, in topological order.
The bind pose comes from the inverse bind matrices (IBMs): skinning maps a bind-space vertex ``v``
to ``T_world_joint @ IBM @ v``; at rest every joint of a consistent rig gives the same matrix
``C = T_world_joint_rest @ IBM`` (CesiumMan: the Z-up to Y-up turn of its ``Z_UP`` node), so the
bind pose in the world is ``C @ inv(IBM)`` per joint, with ``C`` taken from the skin's root-most
joint. Missing IBMs mean identity (glTF), in which case the rest pose is used as the bind pose.

Animations: :func:`read_clips` reads every channel (node, path, key times, values, interpolation);
:func:`sample_channel` evaluates LINEAR (slerp for rotations), STEP and CUBICSPLINE samplers as the
glTF specification defines them (Appendix C); :func:`clip_motion` samples a clip into a Motion on a
character's skeleton (the inverse of :func:`retarget.gltf_write.write_glb`).

Errors (missing file, not glTF, no skin, broken accessors) raise
:class:`~capture.errors.FileFormatError` naming the file and the glTF object.
"""

from __future__ import annotations

import base64
import struct
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pygltflib

from capture.errors import FileFormatError, InputError
from retarget.character import Character, MorphSet
from tracking.body import quaternion as qn
from tracking.body.motion import Motion
from tracking.body.skeleton import Skeleton

__all__ = [
    "load_gltf",
    "read_accessor",
    "buffer_bytes",
    "node_trs",
    "node_local_matrix",
    "node_parents",
    "scene_world_matrices",
    "character_from_gltf",
    "read_character",
    "Channel",
    "Clip",
    "read_clips",
    "sample_channel",
    "clip_motion",
]

_COMPONENT = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_NCOMP = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_SCALE_TOL = 1e-3  # relative spread of a node's scale factors accepted as uniform


def load_gltf(path: str | os.PathLike) -> pygltflib.GLTF2:
    """Load a ``.glb`` or ``.gltf`` file with pygltflib.

    Raises
    ------
    FileFormatError
        File missing, not glTF, or malformed JSON.
    """
    path = Path(path)
    if not path.is_file():
        raise FileFormatError(path, "file not found")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            with open(path, "rb") as f:
                head = f.read(4)
            if head == b"glTF":
                doc = pygltflib.GLTF2.load_binary(path)
            else:
                doc = pygltflib.GLTF2.load_json(path)
    except (OSError, ValueError, KeyError, TypeError, UnicodeDecodeError, AttributeError, struct.error) as e:
        raise FileFormatError(path, f"not a readable glTF 2.0 file ({type(e).__name__}: {e})") from None
    if doc is None:
        raise FileFormatError(path, "not a readable glTF 2.0 file (no JSON chunk)")
    ver = getattr(doc.asset, "version", None) if doc.asset is not None else None
    if ver is not None and not str(ver).startswith("2"):
        raise FileFormatError(path, f"glTF version {ver!r}; only glTF 2.0 is supported", field="asset.version")
    doc._path = path.parent
    return doc


def _where(doc) -> str:
    p = getattr(doc, "_path", None)
    n = getattr(doc, "_name", None)
    if p is not None and n:
        return str(Path(p) / n)
    return n or "<glTF document>"


def buffer_bytes(doc: pygltflib.GLTF2, index: int) -> bytes:
    """The bytes of buffer ``index``: the GLB binary chunk, a data URI or an external file."""
    try:
        buf = doc.buffers[index]
    except (IndexError, TypeError):
        raise FileFormatError(_where(doc), f"buffer {index} does not exist", field=f"buffers[{index}]") from None
    cache = doc.__dict__.setdefault("_markerless_buffers", {})
    if index in cache:
        return cache[index]
    if buf.uri is None:
        data = doc.binary_blob()
        if data is None:
            raise FileFormatError(_where(doc), "buffer without uri but the file has no binary chunk", field=f"buffers[{index}]")
    elif buf.uri.startswith("data:"):
        try:
            data = base64.b64decode(buf.uri.split(",", 1)[1])
        except (IndexError, ValueError):
            raise FileFormatError(_where(doc), "malformed data URI", field=f"buffers[{index}].uri") from None
    else:
        p = Path(getattr(doc, "_path", ".")) / buf.uri
        try:
            data = p.read_bytes()
        except OSError:
            raise FileFormatError(_where(doc), f"external buffer {buf.uri!r} not found next to the file", field=f"buffers[{index}].uri") from None
    data = bytes(data)
    if buf.byteLength is not None and len(data) < buf.byteLength:
        raise FileFormatError(_where(doc), f"buffer holds {len(data)} bytes, byteLength says {buf.byteLength} (truncated?)", field=f"buffers[{index}]")
    cache[index] = data
    return data


def _view_array(doc, view_index: int, offset: int, dtype, count: int, ncomp: int, field: str) -> np.ndarray:
    try:
        bv = doc.bufferViews[view_index]
    except (IndexError, TypeError):
        raise FileFormatError(_where(doc), f"bufferView {view_index} does not exist", field=field) from None
    data = buffer_bytes(doc, bv.buffer)
    itemsize = np.dtype(dtype).itemsize
    elem = itemsize * ncomp
    stride = bv.byteStride or elem
    start = (bv.byteOffset or 0) + offset
    need = stride * (count - 1) + elem if count else 0
    if start + need > (bv.byteOffset or 0) + bv.byteLength or start + need > len(data):
        raise FileFormatError(_where(doc), "accessor reads past the end of its bufferView", field=field)
    if stride == elem:
        return np.frombuffer(data, dtype=dtype, count=count * ncomp, offset=start).reshape(count, ncomp)
    raw = np.frombuffer(data, dtype=np.uint8, count=need, offset=start)
    rows = np.lib.stride_tricks.as_strided(raw, shape=(count, elem), strides=(stride, 1))
    return np.ascontiguousarray(rows).view(dtype).reshape(count, ncomp)


def read_accessor(doc: pygltflib.GLTF2, index: int, *, normalized_to_float: bool = True) -> np.ndarray:
    """The data of accessor ``index``.

    Returns
    -------
    (count, n) array
        float64 for float and normalized integer accessors (converted with the glTF formulas, e.g.
        ``max(c / 32767, -1)``), the integer dtype otherwise; ``n`` components per element (16 for
        MAT4, column-major as stored). Sparse accessors are applied.
    """
    field = f"accessors[{index}]"
    try:
        acc = doc.accessors[index]
    except (IndexError, TypeError):
        raise FileFormatError(_where(doc), f"accessor {index} does not exist", field=field) from None
    dtype = _COMPONENT.get(acc.componentType)
    ncomp = _NCOMP.get(acc.type)
    if dtype is None or ncomp is None:
        raise FileFormatError(_where(doc), f"unsupported componentType {acc.componentType} / type {acc.type!r}", field=field)
    count = int(acc.count)
    if acc.bufferView is None:
        out = np.zeros((count, ncomp), dtype=dtype)
    else:
        out = _view_array(doc, acc.bufferView, acc.byteOffset or 0, dtype, count, ncomp, field).copy()
    sp = acc.sparse
    if sp is not None and sp.count:
        idt = _COMPONENT.get(sp.indices.componentType)
        idx = _view_array(doc, sp.indices.bufferView, sp.indices.byteOffset or 0, idt, sp.count, 1, field + ".sparse.indices")[:, 0]
        val = _view_array(doc, sp.values.bufferView, sp.values.byteOffset or 0, dtype, sp.count, ncomp, field + ".sparse.values")
        if idx.size and idx.max() >= count:
            raise FileFormatError(_where(doc), "sparse index out of range", field=field + ".sparse.indices")
        out[idx.astype(np.int64)] = val
    if dtype == np.float32:
        return out.astype(np.float64)
    if acc.normalized and normalized_to_float:
        info = np.iinfo(dtype)
        f = out.astype(np.float64) / info.max
        return np.maximum(f, -1.0) if info.min < 0 else f
    return out


# -- nodes --------------------------------------------------------------------------------------


def node_trs(node) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A node's translation (3,), rotation xyzw (4,) and scale (3,) (a ``matrix`` is decomposed).

    Raises
    ------
    InputError
        A matrix with a reflection or shear that TRS cannot represent.
    """
    if node.matrix is not None:
        M = np.asarray(node.matrix, dtype=np.float64).reshape(4, 4).T
        t = M[:3, 3].copy()
        A = M[:3, :3]
        s = np.linalg.norm(A, axis=0)
        if np.any(s < 1e-12) or np.linalg.det(A) <= 0:
            raise InputError(f"node {node.name!r}: its matrix is singular or mirrored; cannot split it into TRS")
        R = A / s
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-4):
            raise InputError(f"node {node.name!r}: its matrix has shear; cannot split it into TRS")
        U, _, Vt = np.linalg.svd(R)
        return t, qn.matrix_to_quat(U @ Vt), s
    t = np.zeros(3) if node.translation is None else np.asarray(node.translation, dtype=np.float64)
    q = np.array([0.0, 0.0, 0.0, 1.0]) if node.rotation is None else np.asarray(node.rotation, dtype=np.float64)
    s = np.ones(3) if node.scale is None else np.asarray(node.scale, dtype=np.float64)
    return t, qn.quat_normalize(q), s


def node_local_matrix(node) -> np.ndarray:
    """The node's local transform ``T @ R @ S`` (or its ``matrix``), (4, 4) float64."""
    if node.matrix is not None:
        return np.asarray(node.matrix, dtype=np.float64).reshape(4, 4).T.copy()
    t, q, s = node_trs(node)
    M = np.eye(4)
    M[:3, :3] = qn.quat_to_matrix(q) * s
    M[:3, 3] = t
    return M


def node_parents(doc: pygltflib.GLTF2) -> dict[int, int]:
    """``{child: parent}`` over every node (roots are absent)."""
    par: dict[int, int] = {}
    for i, n in enumerate(doc.nodes or []):
        for c in n.children or []:
            if c in par or not 0 <= c < len(doc.nodes):
                raise FileFormatError(_where(doc), f"node {c} has two parents or does not exist", field=f"nodes[{i}].children")
            par[c] = i
    return par


def scene_world_matrices(doc: pygltflib.GLTF2, local: dict[int, np.ndarray] | None = None) -> dict[int, np.ndarray]:
    """World transforms (4, 4) of every node, from their local transforms (``local`` overrides some)."""
    par = node_parents(doc)
    world: dict[int, np.ndarray] = {}

    def get(i: int, depth: int = 0) -> np.ndarray:
        if i in world:
            return world[i]
        if depth > len(doc.nodes):
            raise FileFormatError(_where(doc), "the node hierarchy has a cycle", field="nodes")
        L = local[i] if local is not None and i in local else node_local_matrix(doc.nodes[i])
        W = get(par[i], depth + 1) @ L if i in par else L
        world[i] = W
        return W

    for i in range(len(doc.nodes or [])):
        get(i)
    return world


def _rotation_part(M: np.ndarray) -> tuple[np.ndarray, float]:
    """Closest rotation and the mean scale of a similarity transform's 3x3 block."""
    A = M[:3, :3]
    U, s, Vt = np.linalg.svd(A)
    R = U @ Vt
    if np.linalg.det(R) < 0:
        U[:, -1] *= -1
        R = U @ Vt
    return R, float(np.mean(s))


def _uniform_scale(s: np.ndarray, what: str, where: str) -> float:
    s = np.asarray(s, dtype=np.float64)
    m = float(np.mean(s))
    if m <= 0 or np.ptp(s) > _SCALE_TOL * m:
        raise FileFormatError(where, f"{what} has a non-uniform or negative scale {np.round(s, 6).tolist()}; "
                              "retargeting needs uniform joint scales (apply the scale in your modelling tool)")
    return m


def _scene_nodes(doc) -> set[int]:
    roots: list[int]
    if doc.scenes:
        si = doc.scene if doc.scene is not None else 0
        roots = list(doc.scenes[si].nodes or [])
    else:
        par = node_parents(doc)
        roots = [i for i in range(len(doc.nodes)) if i not in par]
    out: set[int] = set()
    stack = list(roots)
    while stack:
        i = stack.pop()
        if i in out:
            continue
        out.add(i)
        stack.extend(doc.nodes[i].children or [])
    return out


def _unique_names(doc, nodes: list[int]) -> list[str]:
    names, seen = [], set()
    for i in nodes:
        n = doc.nodes[i].name or f"node_{i}"
        if n in seen:
            n = f"{n}_{i}"
        seen.add(n)
        names.append(n)
    return names


def character_from_gltf(doc: pygltflib.GLTF2, *, name: str | None = None, source: str = "", skin: int | None = None) -> Character:
    """Build a :class:`Character` from a loaded document.

    Parameters
    ----------
    doc : pygltflib.GLTF2
    name : str, optional
        For messages; default the file name.
    source : str
        The path it came from.
    skin : int, optional
        Which skin; default the one with the most joints.

    Raises
    ------
    FileFormatError
        No skin, a skin without joints, joints without a common root, non-uniform joint scales.
    """
    where = source or _where(doc)
    name = name or (Path(source).name if source else _where(doc))
    if not doc.skins:
        raise FileFormatError(where, "has no skin: retargeting needs a rigged character (a mesh skinned to a joint "
                              "hierarchy); export it with its armature/skeleton")
    if skin is None:
        skin = int(np.argmax([len(s.joints or []) for s in doc.skins]))
    if not 0 <= skin < len(doc.skins):
        raise InputError(f"{where}: skin {skin} does not exist (the file has {len(doc.skins)})")
    sk = doc.skins[skin]
    joints = list(sk.joints or [])
    if not joints:
        raise FileFormatError(where, "the skin lists no joints", field=f"skins[{skin}].joints")
    if len(set(joints)) != len(joints) or any(not 0 <= j < len(doc.nodes) for j in joints):
        raise FileFormatError(where, "joints repeat or refer to missing nodes", field=f"skins[{skin}].joints")
    par = node_parents(doc)

    def chain(i):
        out = [i]
        while out[-1] in par:
            out.append(par[out[-1]])
        return out[::-1]  # root .. i

    chains = [chain(j) for j in joints]
    common = 0
    while all(len(c) > common for c in chains) and len({c[common] for c in chains}) == 1:
        common += 1
    if common == 0:
        raise FileFormatError(where, "the skin's joints have no common root node", field=f"skins[{skin}].joints")
    root = chains[0][common - 1]
    members = {n for c in chains for n in c[common - 1:]}
    order: list[int] = []
    stack = [root]
    while stack:  # depth-first, children in file order
        i = stack.pop()
        order.append(i)
        stack.extend(c for c in reversed(doc.nodes[i].children or []) if c in members)
    index = {n: k for k, n in enumerate(order)}
    parents = tuple(-1 if k == 0 else index[par[n]] for k, n in enumerate(order))
    J = len(order)

    world_rest = scene_world_matrices(doc)
    T_wp = world_rest[par[root]] if root in par else np.eye(4)
    R_wp, c_wp = _rotation_part(T_wp)
    sv = np.linalg.svd(T_wp[:3, :3], compute_uv=False)
    if np.ptp(sv) > _SCALE_TOL * c_wp or np.linalg.det(T_wp[:3, :3]) <= 0:
        raise FileFormatError(where, f"the nodes above the skeleton root {doc.nodes[root].name!r} scale it non-uniformly "
                              "or mirror it; retargeting needs a rigid or uniformly scaled parent")
    trs = []
    for n in order:
        try:
            trs.append(node_trs(doc.nodes[n]))
        except InputError as e:
            raise FileFormatError(where, str(e), field=f"nodes[{n}]") from None
    scales = np.array([_uniform_scale(s, f"joint node {doc.nodes[n].name!r}", where) for n, (_, _, s) in zip(order, trs)])
    wscale = np.empty(J)
    offsets = np.empty((J, 3))
    rest_q = np.empty((J, 4))
    for k, n in enumerate(order):
        t, q, _ = trs[k]
        if k == 0:
            wscale[k] = c_wp * scales[k]
            offsets[k] = world_rest[n][:3, 3]
            rest_q[k] = qn.matrix_to_quat(R_wp @ qn.quat_to_matrix(q))
        else:
            wscale[k] = wscale[parents[k]] * scales[k]
            offsets[k] = wscale[parents[k]] * t
            rest_q[k] = q
    names = _unique_names(doc, order)
    skeleton = Skeleton(tuple(names), parents, offsets)

    # bind pose from the inverse bind matrices
    if sk.inverseBindMatrices is not None:
        ibm = read_accessor(doc, sk.inverseBindMatrices)
        if ibm.shape[1] != 16 or len(ibm) < len(joints):
            raise FileFormatError(where, f"inverseBindMatrices must be MAT4 with at least {len(joints)} elements",
                                  field=f"skins[{skin}].inverseBindMatrices")
        ibm = ibm[: len(joints)].reshape(-1, 4, 4).transpose(0, 2, 1)
        if not np.allclose(ibm[:, 3], [0, 0, 0, 1], atol=1e-6):
            raise FileFormatError(where, "an inverse bind matrix has a fourth row other than [0, 0, 0, 1]",
                                  field=f"skins[{skin}].inverseBindMatrices")
        k0 = min(range(len(joints)), key=lambda i: len(chains[i]))
        try:
            C = world_rest[joints[k0]] @ ibm[k0]
            bind_world_skin = {n: C @ np.linalg.inv(m) for n, m in zip(joints, ibm)}
        except np.linalg.LinAlgError:
            raise FileFormatError(where, "an inverse bind matrix is singular", field=f"skins[{skin}].inverseBindMatrices") from None
    else:
        C = np.eye(4)
        bind_world_skin = {n: world_rest[n] for n in joints}
    Rb = np.empty((J, 3, 3))
    for k, n in enumerate(order):
        if n in bind_world_skin:
            Rb[k] = _rotation_part(bind_world_skin[n])[0]
        else:
            Rb[k] = (Rb[parents[k]] if k else R_wp) @ qn.quat_to_matrix(trs[k][1])
    bind_q = np.empty((J, 4))
    bind_q[0] = qn.matrix_to_quat(Rb[0])
    for k in range(1, J):
        bind_q[k] = qn.matrix_to_quat(Rb[parents[k]].T @ Rb[k])

    # ground: the lowest vertex of the meshes skinned by this skin, in the bind pose
    ground = None
    for i in _scene_nodes(doc):
        nd = doc.nodes[i]
        if nd.mesh is None or nd.skin != skin:
            continue
        for prim in doc.meshes[nd.mesh].primitives:
            pa = getattr(prim.attributes, "POSITION", None)
            if pa is None:
                continue
            v = read_accessor(doc, pa)
            y = float((v @ C[:3, :3].T + C[:3, 3])[:, 1].min())
            ground = y if ground is None else min(ground, float(y))
    if ground is None:
        from tracking.body.kinematics import forward_kinematics

        p, _ = forward_kinematics(skeleton, offsets[0], bind_q)
        ground = float(p[:, 1].min())

    morph = []
    for i in sorted(_scene_nodes(doc)):
        nd = doc.nodes[i]
        if nd.mesh is None:
            continue
        mesh = doc.meshes[nd.mesh]
        nt = len(mesh.primitives[0].targets or []) if mesh.primitives else 0
        if nt == 0:
            continue
        tn = (mesh.extras or {}).get("targetNames") if isinstance(mesh.extras, dict) else None
        names_t = tuple(str(x) for x in tn) if isinstance(tn, list) and len(tn) == nt else tuple(f"target_{k}" for k in range(nt))
        nw = getattr(nd, "weights", None)  # pygltflib 1.16 drops node.weights on load
        dflt = nw if nw else (mesh.weights if mesh.weights else [0.0] * nt)
        morph.append(MorphSet(i, nd.mesh, names_t, tuple(float(x) for x in dflt)))

    return Character(
        name=name,
        skeleton=skeleton,
        joint_nodes=tuple(order),
        skin=skin,
        skin_joints=tuple(index[j] for j in joints),
        rest_rotations_xyzw=rest_q,
        rest_scales=scales,
        world_scales=wscale,
        bind_rotations_xyzw=bind_q,
        T_world_root_parent=T_wp,
        ground_y=float(ground),
        morph_sets=tuple(morph),
        gltf=doc,
        source=str(source),
    )


def read_character(path: str | os.PathLike, *, skin: int | None = None) -> Character:
    """Read a rigged character from a ``.glb``/``.gltf`` file (see :func:`character_from_gltf`)."""
    doc = load_gltf(path)
    return character_from_gltf(doc, name=Path(path).name, source=str(path), skin=skin)


# -- animations ---------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Channel:
    """One animation channel.

    Attributes
    ----------
    node : int
    path : str
        ``"translation"``, ``"rotation"``, ``"scale"`` or ``"weights"``.
    times : (K,) float64, seconds
    values : (K, n) float64, or (K, 3, n) for CUBICSPLINE (in-tangent, value, out-tangent)
        ``n`` = 3, 4 (xyzw) or the number of morph targets.
    interpolation : str
    """

    node: int
    path: str
    times: np.ndarray
    values: np.ndarray
    interpolation: str


@dataclass(frozen=True, eq=False)
class Clip:
    """An animation: its name, channels, duration (last key time) and extras."""

    name: str
    channels: tuple[Channel, ...]
    duration: float
    extras: dict


def read_clips(doc: pygltflib.GLTF2) -> list[Clip]:
    """Every animation of the document as a :class:`Clip`."""
    where = _where(doc)
    clips = []
    for a_i, anim in enumerate(doc.animations or []):
        chans = []
        for c_i, ch in enumerate(anim.channels):
            fld = f"animations[{a_i}].channels[{c_i}]"
            if ch.target.node is None:
                continue  # e.g. KHR_animation_pointer
            s = anim.samplers[ch.sampler]
            t = read_accessor(doc, s.input)[:, 0]
            v = read_accessor(doc, s.output)
            interp = s.interpolation or "LINEAR"
            K = len(t)
            if ch.target.path == "weights":
                if v.size % (K * (3 if interp == "CUBICSPLINE" else 1)):
                    raise FileFormatError(where, "weights output count is not a multiple of the key count", field=fld)
                v = v.reshape(K * (3 if interp == "CUBICSPLINE" else 1), -1)
            if interp == "CUBICSPLINE":
                if len(v) != 3 * K:
                    raise FileFormatError(where, f"CUBICSPLINE output has {len(v)} elements for {K} keys (needs 3x)", field=fld)
                v = v.reshape(K, 3, -1)
            elif len(v) != K:
                raise FileFormatError(where, f"output has {len(v)} elements for {K} keys", field=fld)
            chans.append(Channel(int(ch.target.node), ch.target.path, t, v, interp))
        dur = max((float(c.times[-1]) for c in chans if len(c.times)), default=0.0)
        clips.append(Clip(anim.name or f"animation_{a_i}", tuple(chans), dur, dict(anim.extras or {})))
    return clips


def sample_channel(channel: Channel, times) -> np.ndarray:
    """Evaluate a channel at ``times`` (clamped to its key range) per the glTF spec.

    Parameters
    ----------
    channel : Channel
    times : (T,) float64, seconds

    Returns
    -------
    (T, n) float64
        Rotations are unit xyzw (LINEAR: slerp along the shorter arc; CUBICSPLINE: normalised).
    """
    t = np.asarray(times, dtype=np.float64)
    kt = channel.times
    K = len(kt)
    cubic = channel.interpolation == "CUBICSPLINE"
    vals = channel.values[:, 1] if cubic else channel.values
    if K == 1:
        return np.repeat(vals[:1], len(t), axis=0)
    i = np.clip(np.searchsorted(kt, t, side="right") - 1, 0, K - 2)
    dt = kt[i + 1] - kt[i]
    u = np.clip((t - kt[i]) / dt, 0.0, 1.0)
    rot = channel.path == "rotation"
    if channel.interpolation == "STEP":
        out = np.where((t >= kt[i + 1])[:, None], vals[i + 1], vals[i])
    elif cubic:
        a_in = channel.values[:, 0]
        b_out = channel.values[:, 2]
        u2, u3 = u * u, u * u * u
        h00 = 2 * u3 - 3 * u2 + 1
        h10 = u3 - 2 * u2 + u
        h01 = -2 * u3 + 3 * u2
        h11 = u3 - u2
        out = (h00[:, None] * vals[i] + (dt * h10)[:, None] * b_out[i] + h01[:, None] * vals[i + 1]
               + (dt * h11)[:, None] * a_in[i + 1])
        if rot:
            out = qn.quat_normalize(out)
    elif rot:
        out = qn.quat_slerp(vals[i], vals[i + 1], u)
    else:
        out = vals[i] + u[:, None] * (vals[i + 1] - vals[i])
    return out


def clip_motion(character: Character, clip: Clip | int = 0, *, fps: float | None = None) -> Motion:
    """Sample an animation of a character's document into a Motion on its skeleton.

    Parameters
    ----------
    character : Character
    clip : Clip or int
        A clip (from :func:`read_clips`) or the index of one in ``character.gltf``.
    fps : float, optional
        Sampling rate; default the clip's ``extras["fps"]`` (written by
        :func:`retarget.gltf_write.write_glb`), else the smallest key step.

    Returns
    -------
    Motion
        Frames ``0 .. round(duration * fps)``; rotations local (row 0: world), root translation in
        the world; ``joint_translations_m`` when a non-root joint's translation is animated.
    """
    if isinstance(clip, int):
        clips = read_clips(character.gltf)
        if not 0 <= clip < len(clips):
            raise InputError(f"{character.name}: animation {clip} does not exist ({len(clips)} in the file)")
        clip = clips[clip]
    if fps is None:
        fps = clip.extras.get("fps") if isinstance(clip.extras.get("fps"), (int, float)) else None
    if fps is None:
        steps = [np.min(np.diff(c.times)) for c in clip.channels if len(c.times) > 1]
        fps = 1.0 / min(steps) if steps else 30.0
    F = int(round(clip.duration * fps)) + 1
    times = np.arange(F) / fps
    sk = character.skeleton
    J = sk.n_joints
    node_index = {n: k for k, n in enumerate(character.joint_nodes)}
    doc = character.gltf
    R_wp = _rotation_part(character.T_world_root_parent)[0]
    rot = np.empty((F, J, 4))
    trans = np.empty((F, J, 3))
    for k, n in enumerate(character.joint_nodes):
        t, q, _ = node_trs(doc.nodes[n])
        rot[:, k] = q
        trans[:, k] = t
    moving = False
    for ch in clip.channels:
        k = node_index.get(ch.node)
        if k is None:
            continue
        if ch.path == "rotation":
            rot[:, k] = sample_channel(ch, times)
        elif ch.path == "translation":
            trans[:, k] = sample_channel(ch, times)
            moving = moving or k > 0
    root_world = trans[:, 0] @ character.T_world_root_parent[:3, :3].T + character.T_world_root_parent[:3, 3]
    rot[:, 0] = qn.matrix_to_quat(R_wp @ qn.quat_to_matrix(rot[:, 0]))
    jt = None
    if moving:
        pscale = np.array([1.0] + [character.world_scales[sk.parents[k]] for k in range(1, J)])
        jt = trans * pscale[None, :, None]
        jt[:, 0] = root_world
    return Motion(sk, float(fps), root_world, rot, jt)
