"""Write animated characters as glTF 2.0 binary (``.glb``) with pygltflib.

:func:`write_glb` takes a :class:`retarget.character.Character` (read from a file or built by
:func:`build_character`), a Motion on its skeleton and optional morph-weight curves, and writes:

- the character's document with its animations dropped and its binary data compacted (only the
  buffer views that meshes, skins and images still use; external images embedded), the
  ``asset`` block (generator, copyright) kept as it was;
- one animation: per joint a rotation channel, and translation channels where a joint's
  translation moves (the root), each with its own sampler and key times after keyframe reduction
  (:mod:`retarget.keyframes`, LINEAR by default, CUBICSPLINE as an option); channels that never
  leave the node's rest value (within the bound) are not written; a ``weights`` channel per mesh
  node with morph curves. Times are float32 seconds from 0 with exact ``min``/``max``; quaternions
  unit and in one hemisphere. ``animation.extras`` records ``fps``, ``frames`` and what the caller
  adds (e.g. the foot contacts).

Joints written with a ``matrix`` are converted to TRS (an animated node may not have a matrix).
The file goes through :class:`capture.jsonfile.atomic_path`: no partial file is left behind.

:func:`build_character` makes a new document from a skeleton (T-pose rest, identity rotations)
and skinned meshes (:class:`retarget.character.MeshData`): one node per joint, one skin, a
root-level node per mesh (no transform, as the validator wants), POSITION/NORMAL/TEXCOORD_0/
JOINTS_0/WEIGHTS_0 attributes, PNG textures, morph targets with ``extras.targetNames``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
import pygltflib

from capture.errors import InputError, RetargetError, ShapeError
from capture.jsonfile import atomic_path
from retarget.character import Character, MeshData
from retarget.gltf_read import buffer_bytes, character_from_gltf, node_trs
from retarget.keyframes import ReductionBounds, channel_error, reduce_channel
from tracking.body import quaternion as qn
from tracking.body.motion import Motion
from tracking.body.skeleton import Skeleton

__all__ = ["MorphCurves", "GltfBuilder", "build_character", "write_glb", "glb_bytes"]

_FLOAT, _UBYTE, _USHORT, _UINT = 5126, 5121, 5123, 5125
_ARRAY, _ELEMENT = 34962, 34963
_TYPE = {1: "SCALAR", 2: "VEC2", 3: "VEC3", 4: "VEC4", 16: "MAT4"}
_COMPRESSION = {"KHR_draco_mesh_compression", "EXT_meshopt_compression", "KHR_meshopt_compression"}


@dataclass(frozen=True, eq=False)
class MorphCurves:
    """Morph-target weights over time for one mesh node.

    Attributes
    ----------
    node : int
        glTF node index (a :class:`retarget.character.MorphSet` ``node``).
    times : (T,) float64, seconds, strictly increasing from >= 0
    weights : (T, M) float64
        One column per morph target of the node's mesh, in the mesh's target order.
    """

    node: int
    times: np.ndarray
    weights: np.ndarray


class GltfBuilder:
    """Accumulates binary data and accessors for a pygltflib document (4-byte aligned views)."""

    def __init__(self, doc: pygltflib.GLTF2, blob: bytearray | None = None):
        self.doc = doc
        self.blob = bytearray() if blob is None else blob
        if doc.bufferViews is None:
            doc.bufferViews = []
        if doc.accessors is None:
            doc.accessors = []

    def view(self, data: bytes, target: int | None = None) -> int:
        pad = (-len(self.blob)) % 4
        self.blob.extend(b"\0" * pad)
        self.doc.bufferViews.append(pygltflib.BufferView(buffer=0, byteOffset=len(self.blob), byteLength=len(data), target=target))
        self.blob.extend(data)
        return len(self.doc.bufferViews) - 1

    def accessor(self, array: np.ndarray, *, target: int | None = None, bounds: bool = False, normalized: bool = False,
                 type_: str | None = None) -> int:
        """Add ``array`` ((count, n) or (count,)) as an accessor; float64 is stored as float32."""
        a = np.asarray(array)
        if a.dtype == np.float64:
            a = a.astype(np.float32)
        if a.ndim == 1:
            a = a[:, None]
        comp = {np.dtype(np.float32): _FLOAT, np.dtype(np.uint8): _UBYTE, np.dtype(np.uint16): _USHORT,
                np.dtype(np.uint32): _UINT, np.dtype(np.int8): 5120, np.dtype(np.int16): 5122}.get(a.dtype)
        if comp is None:
            raise InputError(f"GltfBuilder.accessor: unsupported dtype {a.dtype}")
        a = np.ascontiguousarray(a)
        v = self.view(a.tobytes(), target)
        acc = pygltflib.Accessor(bufferView=v, byteOffset=0, componentType=comp, count=int(a.shape[0]),
                                 type=type_ or _TYPE[a.shape[1]], normalized=True if normalized else None)
        if bounds:
            if a.dtype == np.float32:
                acc.min = [float(x) for x in a.min(axis=0)]
                acc.max = [float(x) for x in a.max(axis=0)]
            else:
                acc.min = [int(x) for x in a.min(axis=0)]
                acc.max = [int(x) for x in a.max(axis=0)]
        self.doc.accessors.append(acc)
        return len(self.doc.accessors) - 1

    def finish(self) -> pygltflib.GLTF2:
        pad = (-len(self.blob)) % 4
        self.blob.extend(b"\0" * pad)
        self.doc.buffers = [pygltflib.Buffer(byteLength=len(self.blob))]
        self.doc.set_binary_blob(bytes(self.blob))
        return self.doc


# -- building a character -----------------------------------------------------------------------


def _vertex_normals(p: np.ndarray, idx: np.ndarray) -> np.ndarray:
    n = np.zeros_like(p)
    fn = np.cross(p[idx[:, 1]] - p[idx[:, 0]], p[idx[:, 2]] - p[idx[:, 0]])
    for k in range(3):
        np.add.at(n, idx[:, k], fn)
    ln = np.linalg.norm(n, axis=1)
    bad = ln < 1e-20
    n[bad] = [0.0, 1.0, 0.0]
    ln[bad] = 1.0
    return n / ln[:, None]


def _png(rgb: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", np.ascontiguousarray(rgb[..., ::-1]))
    if not ok:
        raise RetargetError("could not encode a texture as PNG")
    return buf.tobytes()


def _skin_attributes(joints: np.ndarray, weights: np.ndarray, n_joints: int):
    """JOINTS_0 / WEIGHTS_0 as the validator wants: unused slots (weight 0) on joint 0, weights
    summing to 1 in float32, no joint twice with non-zero weights."""
    j = np.asarray(joints, dtype=np.int64).copy()
    w = np.asarray(weights, dtype=np.float64).copy()
    if j.min() < 0 or j.max() >= n_joints:
        raise InputError(f"skin joint indices must be in 0..{n_joints - 1}")
    # merge duplicates
    for a in range(4):
        for b in range(a + 1, 4):
            same = (j[:, a] == j[:, b]) & (w[:, b] > 0) & (w[:, a] > 0)
            w[same, a] += w[same, b]
            w[same, b] = 0.0
    w = w / w.sum(axis=1, keepdims=True)
    j[w <= 0] = 0
    w32 = w.astype(np.float32)
    last = np.argmax(w32, axis=1)
    rows = np.arange(len(w32))
    others = w32.sum(axis=1, dtype=np.float32) - w32[rows, last]
    w32[rows, last] = np.float32(1.0) - others
    jd = np.uint8 if n_joints <= 256 else np.uint16
    return j.astype(jd), w32


def build_character(skeleton: Skeleton, meshes: Sequence[MeshData], *, name: str = "character",
                    generator: str = "markerless", copyright: str | None = None) -> Character:
    """A new glTF character from a skeleton (T-pose rest: identity rotations) and skinned meshes.

    Parameters
    ----------
    skeleton : Skeleton
        Offsets in metres; joint 0's offset is its world position.
    meshes : sequence of MeshData
        Vertex positions in the rest pose's world frame; joint indices into ``skeleton``.
    name, generator, copyright : str
        ``generator`` and ``copyright`` go into the asset block.

    Returns
    -------
    Character
    """
    J = skeleton.n_joints
    doc = pygltflib.GLTF2(asset=pygltflib.Asset(version="2.0", generator=generator, copyright=copyright))
    b = GltfBuilder(doc)
    rest = skeleton.rest_positions_m()
    doc.nodes = []
    for j in range(J):
        t = skeleton.rest_offsets_m[j]
        doc.nodes.append(pygltflib.Node(name=skeleton.joint_names[j], translation=[float(x) for x in t] if np.any(t) else None,
                                        children=[c for c in skeleton.children(j)] or None))
    ibm = np.tile(np.eye(4), (J, 1, 1))
    ibm[:, :3, 3] = -rest
    ibm_acc = b.accessor(ibm.transpose(0, 2, 1).reshape(J, 16), type_="MAT4")
    doc.skins = [pygltflib.Skin(name=f"{name}_skin", joints=list(range(J)), inverseBindMatrices=ibm_acc, skeleton=0)]
    doc.meshes, doc.materials, doc.images, doc.textures, doc.samplers = [], [], [], [], []
    scene_nodes = [0]
    for md in meshes:
        if md.joints.max() >= J:
            raise InputError(f"mesh {md.name!r}: joint index {int(md.joints.max())} but the skeleton has {J} joints")
        normals = md.normals if md.normals is not None else _vertex_normals(md.positions, md.indices)
        jj, ww = _skin_attributes(md.joints, md.weights, J)
        attrs = pygltflib.Attributes(
            POSITION=b.accessor(md.positions, target=_ARRAY, bounds=True),
            NORMAL=b.accessor(normals / np.linalg.norm(normals, axis=1, keepdims=True), target=_ARRAY),
            JOINTS_0=b.accessor(jj, target=_ARRAY),
            WEIGHTS_0=b.accessor(ww, target=_ARRAY),
        )
        if md.uv is not None:
            attrs.TEXCOORD_0 = b.accessor(md.uv, target=_ARRAY)
        V = len(md.positions)
        idx = md.indices.astype(np.uint16 if V < 65535 else np.uint32).reshape(-1)
        mat = pygltflib.Material(name=f"{md.name}_material", doubleSided=False)
        pbr = pygltflib.PbrMetallicRoughness(baseColorFactor=[float(c) for c in md.base_color], metallicFactor=0.0, roughnessFactor=0.9)
        if md.texture_rgb is not None and md.uv is not None:
            iv = b.view(_png(md.texture_rgb))
            doc.images.append(pygltflib.Image(bufferView=iv, mimeType="image/png", name=f"{md.name}_texture"))
            if not doc.samplers:
                doc.samplers.append(pygltflib.Sampler(magFilter=9729, minFilter=9987, wrapS=33071, wrapT=33071))
            doc.textures.append(pygltflib.Texture(source=len(doc.images) - 1, sampler=0))
            pbr.baseColorTexture = pygltflib.TextureInfo(index=len(doc.textures) - 1)
        mat.pbrMetallicRoughness = pbr
        doc.materials.append(mat)
        prim = pygltflib.Primitive(attributes=attrs, indices=b.accessor(idx, target=_ELEMENT), material=len(doc.materials) - 1, mode=4)
        extras = {}
        weights = None
        if md.morph_names:
            prim.targets = [{"POSITION": b.accessor(d, target=_ARRAY, bounds=True)} for d in md.morph_deltas]
            extras["targetNames"] = list(md.morph_names)
            weights = [0.0] * len(md.morph_names)
        doc.meshes.append(pygltflib.Mesh(name=md.name, primitives=[prim], extras=extras or None, weights=weights))
        doc.nodes.append(pygltflib.Node(name=md.name, mesh=len(doc.meshes) - 1, skin=0))
        scene_nodes.append(len(doc.nodes) - 1)
    for k in ("images", "textures", "samplers"):
        if not getattr(doc, k):
            setattr(doc, k, [])
    doc.scenes = [pygltflib.Scene(name=name, nodes=scene_nodes)]
    doc.scene = 0
    b.finish()
    doc._name = name
    return character_from_gltf(doc, name=name, source="")


# -- writing an animation -----------------------------------------------------------------------


def _attr_items(attributes) -> list[tuple[str, int]]:
    return [(k, v) for k, v in vars(attributes).items() if v is not None and not k.startswith("_")]


def _compact_copy(doc: pygltflib.GLTF2, where: str) -> tuple[pygltflib.GLTF2, GltfBuilder]:
    """A copy of the document without animations, with only the buffer data still used."""
    used_ext = set(doc.extensionsRequired or []) | set(doc.extensionsUsed or [])
    if used_ext & _COMPRESSION:
        raise RetargetError(f"{where}: uses {sorted(used_ext & _COMPRESSION)}; decompress it first (e.g. gltf-transform copy)")
    new = pygltflib.GLTF2.from_json(doc.to_json())
    new.animations = []
    acc_used: list[int] = []

    def use(a):
        if a is not None and a not in acc_used:
            acc_used.append(a)

    for m in new.meshes or []:
        for p in m.primitives:
            for _, a in _attr_items(p.attributes):
                use(a)
            use(p.indices)
            for t in p.targets or []:
                for a in t.values():
                    use(a)
    for s in new.skins or []:
        use(s.inverseBindMatrices)
    acc_used.sort()
    amap = {old: k for k, old in enumerate(acc_used)}
    old_accs = new.accessors or []
    new.accessors = [old_accs[i] for i in acc_used]
    b = GltfBuilder(new)
    old_views = doc.bufferViews or []
    new.bufferViews = []
    vmap: dict[int, int] = {}

    def copy_view(i):
        if i in vmap:
            return vmap[i]
        bv = old_views[i]
        data = buffer_bytes(doc, bv.buffer)
        off = bv.byteOffset or 0
        k = b.view(data[off:off + bv.byteLength], bv.target)
        new.bufferViews[k].byteStride = bv.byteStride
        vmap[i] = k
        return k

    for acc in new.accessors:
        if acc.bufferView is not None:
            acc.bufferView = copy_view(acc.bufferView)
        if acc.sparse is not None:
            acc.sparse.indices.bufferView = copy_view(acc.sparse.indices.bufferView)
            acc.sparse.values.bufferView = copy_view(acc.sparse.values.bufferView)
    for img in new.images or []:
        if img.bufferView is not None:
            img.bufferView = copy_view(img.bufferView)
        elif img.uri and not img.uri.startswith("data:"):
            p = Path(getattr(doc, "_path", ".")) / img.uri
            try:
                data = p.read_bytes()
            except OSError:
                raise RetargetError(f"{where}: image {img.uri!r} not found next to the file") from None
            img.bufferView = b.view(data)
            img.mimeType = img.mimeType or ("image/png" if p.suffix.lower() == ".png" else "image/jpeg")
            img.uri = None
    for m in new.meshes or []:
        for p in m.primitives:
            for k, a in _attr_items(p.attributes):
                setattr(p.attributes, k, amap[a])
            if p.indices is not None:
                p.indices = amap[p.indices]
            if p.targets:
                p.targets = [{k: amap[a] for k, a in t.items()} for t in p.targets]
    for s in new.skins or []:
        if s.inverseBindMatrices is not None:
            s.inverseBindMatrices = amap[s.inverseBindMatrices]
    return new, b


def glb_bytes(doc: pygltflib.GLTF2) -> bytes:
    """Serialise a document with a binary blob as GLB bytes (pygltflib's layout, asset kept)."""
    return b"".join(doc.save_to_bytes())


def _node_rest(node) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return node_trs(node)


def write_glb(
    path: str | os.PathLike,
    character: Character,
    motion: Motion | None = None,
    *,
    morph: Sequence[MorphCurves] = (),
    bounds: ReductionBounds | None = None,
    reduce: bool = True,
    interpolation: str = "LINEAR",
    animation_name: str = "markerless",
    extras: Mapping | None = None,
) -> dict:
    """Write the character with one animation as ``.glb`` (see the module docstring).

    Parameters
    ----------
    path : path-like
    character : Character
    motion : Motion, optional
        On ``character.skeleton`` (same joint names and parents): local rotations (row 0 in the
        world), root translation in the world, optional animated joint translations (metres).
        No NaN. None writes the character without a body animation.
    morph : sequence of MorphCurves
    bounds : ReductionBounds, optional
        Default 0.1 degree, 0.1 mm, 0.001 weight.
    reduce : bool
        False writes every frame as a key (and every channel).
    interpolation : {"LINEAR", "CUBICSPLINE"}
    animation_name : str
    extras : mapping, optional
        JSON-serialisable fields added to ``animation.extras``.

    Returns
    -------
    dict
        ``path``, ``frames``, ``fps``, ``channels`` (written), ``channels_skipped`` (constant at
        rest), ``keys`` (kept), ``keys_in`` (frames x written channels), ``key_ratio``,
        ``max_error`` per kind (radians, metres, weight), ``per_channel`` rows.

    Raises
    ------
    RetargetError
        The motion does not belong to the character, has NaN, or a morph curve names a node
        without that many morph targets.
    """
    bounds = ReductionBounds() if bounds is None else bounds
    if interpolation not in ("LINEAR", "CUBICSPLINE"):
        raise InputError(f"write_glb: interpolation must be 'LINEAR' or 'CUBICSPLINE', got {interpolation!r}")
    where = character.source or character.name
    doc, b = _compact_copy(character.gltf, where)
    sk = character.skeleton
    samplers, channels, rows = [], [], []
    max_err = {"rotation": 0.0, "translation": 0.0, "weights": 0.0}
    frames = 0
    fps = None
    time_cache: dict[bytes, int] = {}

    def add(node: int, path_: str, times: np.ndarray, values: np.ndarray, kind: str, label: str, store_scale: float = 1.0):
        red = reduce_channel(times, values, kind, bounds.tolerance(kind), interpolation=interpolation, reduce=reduce)
        key = red.times.tobytes()
        if key not in time_cache:
            time_cache[key] = b.accessor(red.times, bounds=True)
        vals = red.values if store_scale == 1.0 else (red.values.astype(np.float64) * store_scale).astype(np.float32)
        out = vals.reshape(-1, values.shape[1]) if kind != "weights" else vals.reshape(-1)
        o = b.accessor(out)
        samplers.append(pygltflib.AnimationSampler(input=time_cache[key], output=o, interpolation=interpolation))
        channels.append(pygltflib.AnimationChannel(sampler=len(samplers) - 1, target=pygltflib.AnimationChannelTarget(node=node, path=path_)))
        max_err[kind] = max(max_err[kind], red.max_error)
        rows.append({"node": label, "path": path_, "keys": red.n_keys, "frames": len(times), "max_error": red.max_error})

    skipped = 0
    if motion is not None:
        if not isinstance(motion, Motion) or not motion.skeleton.same_structure(sk):
            raise RetargetError(f"{where}: the motion's skeleton is not this character's ({sk.n_joints} joints "
                                f"{sk.joint_names[:3]}...); retarget it first")
        if not motion.tracked().all():
            raise RetargetError(f"{where}: the motion has untracked (NaN) frames; fill them first (retarget.retarget.fill_untracked)")
        F = motion.n_frames
        frames, fps = F, motion.fps
        times = np.arange(F) / motion.fps
        T_wp = character.T_world_root_parent
        R_wp = T_wp[:3, :3] / np.cbrt(np.linalg.det(T_wp[:3, :3]))
        c_wp = float(np.cbrt(np.linalg.det(T_wp[:3, :3])))
        q = motion.rotations_xyzw.copy()
        q[:, 0] = qn.matrix_to_quat(R_wp.T @ qn.quat_to_matrix(q[:, 0]))
        trans = {0: ((motion.root_translation_m - T_wp[:3, 3]) @ R_wp) / c_wp}
        if motion.joint_translations_m is not None:
            for j in range(1, sk.n_joints):
                tj = motion.joint_translations_m[:, j]
                if np.ptp(tj, axis=0).max() > 0 or np.abs(tj[0] - sk.rest_offsets_m[j]).max() > 1e-12:
                    trans[j] = tj / character.world_scales[sk.parents[j]]
        tol_r, tol_t = bounds.tolerance("rotation"), bounds.tolerance("translation")
        for j in range(sk.n_joints):
            n = character.joint_nodes[j]
            node = doc.nodes[n]
            t_rest, q_rest, s_rest = _node_rest(node)
            if node.matrix is not None:  # animated nodes must use TRS
                node.matrix = None
                node.translation = [float(x) for x in t_rest]
                node.rotation = [float(x) for x in q_rest]
                node.scale = [float(x) for x in s_rest] if np.any(np.abs(s_rest - 1) > 1e-7) else None
            label = sk.joint_names[j]
            if not reduce or channel_error("rotation", q[:, j], np.broadcast_to(q_rest, q[:, j].shape)).max() > tol_r:
                add(n, "rotation", times, q[:, j], "rotation", label)
            else:
                skipped += 1
            if j in trans:
                # the bound is in metres: compare and reduce in world units, store node units
                scale = float(character.world_scales[sk.parents[j]]) if j else c_wp
                if not reduce or np.linalg.norm(trans[j] - t_rest, axis=1).max() * scale > tol_t:
                    add(n, "translation", times, trans[j] * scale, "translation", label, store_scale=1.0 / scale)
                else:
                    skipped += 1
    msets = {m.node: m for m in character.morph_sets}
    for mc in morph:
        ms = msets.get(mc.node)
        w = np.asarray(mc.weights, dtype=np.float64)
        if ms is None:
            raise RetargetError(f"{where}: node {mc.node} has no morph targets; cannot animate its weights")
        if w.ndim != 2 or w.shape[1] != len(ms.names) or len(w) != len(mc.times):
            raise ShapeError(f"{where}: morph weights for node {mc.node} must be ({len(mc.times)}, {len(ms.names)}), got {w.shape}")
        if not np.all(np.isfinite(w)):
            raise RetargetError(f"{where}: morph weights for node {mc.node} contain NaN; fill untracked face frames first")
        add(mc.node, "weights", np.asarray(mc.times, dtype=np.float64), w, "weights", doc.nodes[mc.node].name or f"node_{mc.node}")
        frames = max(frames, len(mc.times))
    doc.animations = []
    if channels:
        ext = {"fps": float(fps) if fps else None, "frames": int(frames), "generator": "markerless"}
        ext = {k: v for k, v in ext.items() if v is not None}
        ext.update(dict(extras or {}))
        doc.animations = [pygltflib.Animation(name=animation_name, channels=channels, samplers=samplers, extras=ext)]
    b.finish()
    path = Path(path)
    data = glb_bytes(doc)
    with atomic_path(path) as tmp:
        Path(tmp).write_bytes(data)
    kept = sum(r["keys"] for r in rows)
    total = sum(r["frames"] for r in rows)
    return {
        "path": str(path),
        "frames": int(frames),
        "fps": fps,
        "channels": len(channels),
        "channels_skipped": skipped,
        "keys": kept,
        "keys_in": total,
        "key_ratio": kept / total if total else 0.0,
        "max_error": {"rotation_deg": float(np.degrees(max_err["rotation"])), "translation_m": max_err["translation"],
                      "weight": max_err["weights"]},
        "interpolation": interpolation,
        "bytes": len(data),
        "per_channel": rows,
    }
