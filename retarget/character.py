"""A rigged character: the skeleton of a glTF skin, its bind pose, morph targets and the document.

A :class:`Character` wraps a glTF document (pygltflib ``GLTF2`` with its binary blob) and what the
retargeter needs from it, in the conventions of :mod:`tracking.body`:

- ``skeleton``: the skin's joints plus any node between them and their common root, parents
  before children (joint 0 is the common root). ``rest_offsets_m[j]`` is joint ``j``'s node
  translation scaled by the uniform world scale of its parent (so :func:`tracking.body.kinematics.
  forward_kinematics` reproduces glTF's node transforms); row 0 is the root's world position.
- ``rest_rotations_xyzw``: the nodes' own rotations (local, relative to the parent node); row 0 is
  the root's *world* rotation (its parents' rotations included), as in a
  :class:`~tracking.body.motion.Motion`.
- ``bind_rotations_xyzw``: the same for the bind pose (the pose of the mesh, from the inverse bind
  matrices), which the retargeter aligns to. Equal to the rest rotations for most files.
- ``T_world_root_parent``: the static world transform of the root joint's parent node (identity
  when the root joint is a scene root); its rotation part turns root world rotations back into
  node rotations when writing.

Everything is in the document's units (glTF says metres). Joint scales must be uniform (a common
factor per node): non-uniform joint scales are refused with a clear message.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from capture.arrays import readonly as _ro
from capture.errors import InputError, ShapeError
from tracking.body.motion import Motion
from tracking.body.skeleton import Skeleton

__all__ = ["Character", "MorphSet", "MeshData"]



@dataclass(frozen=True)
class MorphSet:
    """The morph targets of one mesh node.

    Attributes
    ----------
    node : int
        glTF node index of the mesh instance (the target of a ``weights`` channel).
    mesh : int
        glTF mesh index.
    names : tuple of str
        One name per morph target (``mesh.extras.targetNames``; ``"target_<i>"`` where absent).
    defaults : tuple of float
        Default weights (``node.weights``, else ``mesh.weights``, else zeros).
    """

    node: int
    mesh: int
    names: tuple[str, ...]
    defaults: tuple[float, ...]


@dataclass(frozen=True, eq=False)
class MeshData:
    """A skinned, optionally textured and morphed triangle mesh to build a character from.

    Parameters
    ----------
    name : str
    positions : (V, 3) float64, metres, world frame of the bind pose
    indices : (T, 3) int, counter-clockwise seen from outside
    joints : (V, 4) int, skin joint indices (into the character's skeleton joints)
    weights : (V, 4) float64, rows summing to 1 (unused slots 0 with joint 0)
    normals : (V, 3) float64, unit, optional (computed from the triangles if None)
    uv : (V, 2) float64, optional, glTF convention (origin top-left, v down)
    texture_rgb : (H, W, 3) uint8, optional, RGB
    base_color : (4,) float, RGBA in [0, 1] (multiplies the texture)
    morph_names : tuple of str
        Names of the morph targets (written as ``mesh.extras.targetNames``).
    morph_deltas : (M, V, 3) float64, metres, optional
        Position deltas of each morph target.
    """

    name: str
    positions: np.ndarray
    indices: np.ndarray
    joints: np.ndarray
    weights: np.ndarray
    normals: np.ndarray | None = None
    uv: np.ndarray | None = None
    texture_rgb: np.ndarray | None = None
    base_color: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    morph_names: tuple[str, ...] = ()
    morph_deltas: np.ndarray | None = None

    def __post_init__(self) -> None:
        p = np.asarray(self.positions, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
            raise ShapeError(f"MeshData {self.name!r}: positions must be (V, 3), got {p.shape}")
        V = len(p)
        idx = np.asarray(self.indices)
        if idx.ndim != 2 or idx.shape[1] != 3 or idx.size == 0:
            raise ShapeError(f"MeshData {self.name!r}: indices must be (T, 3), got {idx.shape}")
        if idx.min() < 0 or idx.max() >= V:
            raise InputError(f"MeshData {self.name!r}: indices refer outside 0..{V - 1}")
        jn = np.asarray(self.joints)
        w = np.asarray(self.weights, dtype=np.float64)
        if jn.shape != (V, 4) or w.shape != (V, 4):
            raise ShapeError(f"MeshData {self.name!r}: joints and weights must be ({V}, 4), got {jn.shape} and {w.shape}")
        if np.any(w < 0) or np.any(np.abs(w.sum(1) - 1.0) > 1e-3):
            raise InputError(f"MeshData {self.name!r}: weights must be non-negative with rows summing to 1")
        object.__setattr__(self, "positions", _ro(p))
        object.__setattr__(self, "indices", _ro(idx, np.int64))
        object.__setattr__(self, "joints", _ro(jn, np.int64))
        object.__setattr__(self, "weights", _ro(w))
        for name, shape in (("normals", (V, 3)), ("uv", (V, 2))):
            a = getattr(self, name)
            if a is not None:
                a = np.asarray(a, dtype=np.float64)
                if a.shape != shape:
                    raise ShapeError(f"MeshData {self.name!r}: {name} must be {shape}, got {a.shape}")
                object.__setattr__(self, name, _ro(a))
        if self.texture_rgb is not None:
            t = np.asarray(self.texture_rgb)
            if t.ndim != 3 or t.shape[2] != 3 or t.dtype != np.uint8:
                raise ShapeError(f"MeshData {self.name!r}: texture_rgb must be (H, W, 3) uint8, got {t.shape} {t.dtype}")
            object.__setattr__(self, "texture_rgb", _ro(t, np.uint8))
        names = tuple(str(n) for n in self.morph_names)
        object.__setattr__(self, "morph_names", names)
        if names:
            d = np.asarray(self.morph_deltas, dtype=np.float64)
            if d.shape != (len(names), V, 3):
                raise ShapeError(f"MeshData {self.name!r}: morph_deltas must be ({len(names)}, {V}, 3), got {d.shape}")
            object.__setattr__(self, "morph_deltas", _ro(d))
        elif self.morph_deltas is not None and np.size(self.morph_deltas):
            raise InputError(f"MeshData {self.name!r}: morph_deltas given without morph_names")


@dataclass(frozen=True, eq=False)
class Character:
    """A rigged glTF character (see the module docstring for the conventions).

    Attributes
    ----------
    name : str
        For messages (the file name, or the builder's name).
    skeleton : Skeleton
        Joints in topological order; offsets in world units (see the module docstring).
    joint_nodes : tuple of int
        glTF node index of each skeleton joint.
    skin : int
        Index of the skin in the document.
    skin_joints : tuple of int
        Skeleton joint index of each ``skin.joints`` entry (same order).
    rest_rotations_xyzw : (J, 4) float64, xyzw
        Node rotations (row 0: world rotation of the root).
    rest_scales : (J,) float64
        Uniform scale of each joint node (written back unchanged).
    world_scales : (J,) float64
        Uniform scale of each joint's world frame.
    bind_rotations_xyzw : (J, 4) float64, xyzw
        Bind-pose rotations, same convention.
    T_world_root_parent : (4, 4) float64
        World transform of the root joint's parent node (static).
    ground_y : float, metres
        Lowest point of the skinned meshes in the bind pose (the floor the character stands on);
        the lowest joint when there is no mesh.
    morph_sets : tuple of MorphSet
    gltf : Any
        The pygltflib ``GLTF2`` document with its binary blob (treat as read-only).
    source : str
        Path it came from ('' when built in memory).
    """

    name: str
    skeleton: Skeleton
    joint_nodes: tuple[int, ...]
    skin: int
    skin_joints: tuple[int, ...]
    rest_rotations_xyzw: np.ndarray
    rest_scales: np.ndarray
    world_scales: np.ndarray
    bind_rotations_xyzw: np.ndarray
    T_world_root_parent: np.ndarray
    ground_y: float
    morph_sets: tuple[MorphSet, ...] = ()
    gltf: Any = field(default=None, repr=False)
    source: str = ""

    def __post_init__(self) -> None:
        J = self.skeleton.n_joints
        if len(self.joint_nodes) != J:
            raise ShapeError(f"Character {self.name!r}: {len(self.joint_nodes)} joint nodes for {J} joints")
        for name, shape in (("rest_rotations_xyzw", (J, 4)), ("bind_rotations_xyzw", (J, 4)), ("rest_scales", (J,)),
                            ("world_scales", (J,)), ("T_world_root_parent", (4, 4))):
            a = np.asarray(getattr(self, name), dtype=np.float64)
            if a.shape != shape:
                raise ShapeError(f"Character {self.name!r}: {name} must be {shape}, got {a.shape}")
            object.__setattr__(self, name, _ro(a))
        object.__setattr__(self, "joint_nodes", tuple(int(n) for n in self.joint_nodes))
        object.__setattr__(self, "skin_joints", tuple(int(n) for n in self.skin_joints))
        object.__setattr__(self, "morph_sets", tuple(self.morph_sets))

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self.skeleton.joint_names

    @property
    def morph_target_names(self) -> tuple[str, ...]:
        """Every morph target name of every mesh node, first occurrence order."""
        out: list[str] = []
        for m in self.morph_sets:
            out.extend(n for n in m.names if n not in out)
        return tuple(out)

    def pose_motion(self, which: str = "bind") -> Motion:
        """A one-frame Motion of the bind (``"bind"``) or rest (``"rest"``) pose on :attr:`skeleton`."""
        if which not in ("bind", "rest"):
            raise InputError(f"Character.pose_motion: which must be 'bind' or 'rest', got {which!r}")
        q = self.bind_rotations_xyzw if which == "bind" else self.rest_rotations_xyzw
        return Motion(self.skeleton, 1.0, self.skeleton.rest_offsets_m[:1], q[None])

    def __repr__(self) -> str:
        return f"Character({self.name!r}, {self.skeleton.n_joints} joints, {len(self.morph_target_names)} morph targets)"
