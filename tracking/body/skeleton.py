"""Skeleton: joint names, hierarchy and rest offsets.

A :class:`Skeleton` is a tree of ``J`` joints stored in topological order: ``parents[0] == -1``
(the single root) and ``0 <= parents[j] < j`` for every other joint. ``rest_offsets_m[j]`` is the
position of joint ``j`` in its parent's frame at rest (metres); the rest pose has every joint
rotation equal to the identity, so rest world positions are sums of offsets along the chain. The
root's offset is its rest position in the world.

Two optional fields carry what a BVH file needs to be written back as it was read:

- ``end_sites``: per joint, True for a BVH ``End Site`` (a leaf with no channels, named
  ``"<parent>_end"`` by :func:`retarget.bvh.read_bvh`). ``None`` is normalised to all False.
- ``channels``: per joint, the BVH channel names in file order, e.g.
  ``("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation")``; ``()`` for
  end sites. ``None`` when the skeleton did not come from a BVH file (the writer then uses its
  defaults). :attr:`Skeleton.channel_orders` gives each joint's rotation order (``"ZYX"``).

World frame of :func:`default_skeleton`: Y up, the character faces +Z, its left is +X.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass

import numpy as np

from capture.arrays import readonly as _readonly
from capture.errors import InputError, ShapeError

__all__ = ["Skeleton", "default_skeleton", "DEFAULT_JOINTS", "BVH_CHANNELS"]

DEFAULT_JOINTS: tuple[str, ...] = (
    "pelvis", "spine", "chest", "neck", "head",
    "l_clavicle", "l_shoulder", "l_elbow", "l_wrist",
    "r_clavicle", "r_shoulder", "r_elbow", "r_wrist",
    "l_hip", "l_knee", "l_ankle", "l_toe",
    "r_hip", "r_knee", "r_ankle", "r_toe",
)  # fmt: skip

#: The six BVH channel names, in their canonical spelling.
BVH_CHANNELS: tuple[str, ...] = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")



@dataclass(frozen=True, eq=False)
class Skeleton:
    """A joint hierarchy with rest offsets.

    Parameters
    ----------
    joint_names : tuple of str
        ``J`` unique names.
    parents : tuple of int
        ``parents[0] == -1``; ``0 <= parents[j] < j`` for ``j >= 1``.
    rest_offsets_m : (J, 3) float64, metres
        Offset of joint ``j`` from its parent, in the parent's frame at rest; row 0 is the root's
        rest position in the world. Stored read-only.
    end_sites : tuple of bool, optional
        True for BVH end sites (leaves without channels). Default all False.
    channels : tuple of tuple of str, optional
        BVH channel names per joint in file order (see the module docstring), or None.
    """

    joint_names: tuple[str, ...]
    parents: tuple[int, ...]
    rest_offsets_m: np.ndarray
    end_sites: tuple[bool, ...] | None = None
    channels: tuple[tuple[str, ...], ...] | None = None

    def __post_init__(self) -> None:
        names = tuple(str(n) for n in self.joint_names)
        J = len(names)
        if J == 0:
            raise InputError("Skeleton: needs at least one joint")
        if len(set(names)) != J:
            dup = sorted({n for n in names if names.count(n) > 1})
            raise InputError(f"Skeleton: joint names must be unique; repeated: {dup}")
        if any(not n for n in names):
            raise InputError("Skeleton: joint names must not be empty")
        try:
            parents = tuple(int(p) for p in self.parents)
        except (TypeError, ValueError):
            raise InputError(f"Skeleton: parents must be integers, got {self.parents!r}") from None
        if len(parents) != J:
            raise ShapeError(f"Skeleton: {J} joint names but {len(parents)} parents")
        if parents[0] != -1:
            raise InputError(f"Skeleton: joint 0 ({names[0]!r}) must be the root (parent -1), got parent {parents[0]}")
        for j in range(1, J):
            if not 0 <= parents[j] < j:
                raise InputError(
                    f"Skeleton: joint {j} ({names[j]!r}) has parent {parents[j]}; joints must be in topological "
                    "order with one root: 0 <= parents[j] < j"
                )
        off = np.asarray(self.rest_offsets_m, dtype=np.float64)
        if off.shape != (J, 3):
            raise ShapeError(f"Skeleton: rest_offsets_m must have shape ({J}, 3), got {off.shape}")
        if not np.all(np.isfinite(off)):
            raise InputError("Skeleton: rest_offsets_m must be finite")
        ends = (False,) * J if self.end_sites is None else tuple(bool(e) for e in self.end_sites)
        if len(ends) != J:
            raise ShapeError(f"Skeleton: end_sites has {len(ends)} entries for {J} joints")
        if ends[0]:
            raise InputError("Skeleton: the root cannot be an end site")
        has_child = [False] * J
        for j in range(1, J):
            has_child[parents[j]] = True
        for j in range(J):
            if ends[j] and has_child[j]:
                raise InputError(f"Skeleton: end site {names[j]!r} has children; end sites must be leaves")
        chans = None
        if self.channels is not None:
            chans = tuple(tuple(str(c) for c in cj) for cj in self.channels)
            if len(chans) != J:
                raise ShapeError(f"Skeleton: channels has {len(chans)} entries for {J} joints")
            for j, cj in enumerate(chans):
                bad = [c for c in cj if c not in BVH_CHANNELS]
                if bad or len(set(cj)) != len(cj):
                    raise InputError(
                        f"Skeleton: joint {names[j]!r} channels {cj}: each must be one of {BVH_CHANNELS}, at most once"
                    )
                if ends[j] and cj:
                    raise InputError(f"Skeleton: end site {names[j]!r} cannot have channels {cj}")
        object.__setattr__(self, "joint_names", names)
        object.__setattr__(self, "parents", parents)
        object.__setattr__(self, "rest_offsets_m", _readonly(off))
        object.__setattr__(self, "end_sites", ends)
        object.__setattr__(self, "channels", chans)

    # -- queries -------------------------------------------------------------------------------

    @property
    def n_joints(self) -> int:
        """Number of joints ``J`` (end sites included)."""
        return len(self.joint_names)

    def index(self, name: str) -> int:
        """Index of the joint called ``name``; InputError naming close matches if there is none."""
        try:
            return self.joint_names.index(name)
        except ValueError:
            close = difflib.get_close_matches(str(name), self.joint_names, n=3)
            hint = f"; did you mean {', '.join(map(repr, close))}?" if close else ""
            raise InputError(f"Skeleton: no joint named {name!r}{hint}") from None

    def children(self, j: int) -> tuple[int, ...]:
        """Indices of the joints whose parent is ``j``, ascending."""
        return tuple(i for i, p in enumerate(self.parents) if p == j)

    @property
    def channel_orders(self) -> tuple[str | None, ...]:
        """Per joint, the BVH rotation order as axis letters in channel order (``"ZYX"``), ``""`` for a
        joint without rotation channels, None for every joint when :attr:`channels` is None."""
        if self.channels is None:
            return (None,) * self.n_joints
        return tuple("".join(c[0] for c in cj if c.endswith("rotation")) for cj in self.channels)

    def rest_positions_m(self) -> np.ndarray:
        """Rest-pose joint positions in the world.

        Returns
        -------
        (J, 3) float64, metres
        """
        p = np.zeros((self.n_joints, 3))
        p[0] = self.rest_offsets_m[0]
        for j in range(1, self.n_joints):
            p[j] = p[self.parents[j]] + self.rest_offsets_m[j]
        return p

    def replace(self, **changes) -> Skeleton:
        """A copy with some fields changed (``joint_names``, ``parents``, ``rest_offsets_m``, ...)."""
        fields = dict(
            joint_names=self.joint_names,
            parents=self.parents,
            rest_offsets_m=self.rest_offsets_m,
            end_sites=self.end_sites,
            channels=self.channels,
        )
        fields.update(changes)
        return Skeleton(**fields)

    def scaled(self, factor: float) -> Skeleton:
        """A copy with every rest offset multiplied by ``factor``."""
        return self.replace(rest_offsets_m=self.rest_offsets_m * float(factor))

    # -- equality (exact; arrays compared element-wise) ----------------------------------------

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Skeleton):
            return NotImplemented
        return (
            self.joint_names == other.joint_names
            and self.parents == other.parents
            and self.end_sites == other.end_sites
            and self.channels == other.channels
            and np.array_equal(self.rest_offsets_m, other.rest_offsets_m)
        )

    __hash__ = None  # type: ignore[assignment]

    def same_structure(self, other: Skeleton) -> bool:
        """True when names, parents and end sites match (offsets and channels may differ)."""
        return (
            self.joint_names == other.joint_names
            and self.parents == other.parents
            and self.end_sites == other.end_sites
        )

    def __repr__(self) -> str:
        return f"Skeleton({self.n_joints} joints, root {self.joint_names[0]!r})"


# Offsets at 1.75 m (Y up, faces +Z, left +X), in the parent's frame; T-pose (arms along +-X).
# Proportions after Winter's segment lengths as fractions of height (Biomechanics and Motor Control
# of Human Movement, 4th ed., fig. 4.1): pelvis 0.95 m, shoulders 1.43 m, hip joints 0.90 m, knees
# 0.48 m, ankles 0.07 m; upper arm 0.30 m, forearm 0.25 m, thigh 0.42 m, shank 0.41 m.
_DEFAULT_OFFSETS_175 = np.array(
    [
        [0.0, 0.95, 0.0],  # pelvis (rest position in the world)
        [0.0, 0.10, 0.0],  # spine
        [0.0, 0.20, 0.0],  # chest      (1.25)
        [0.0, 0.24, 0.0],  # neck       (1.49)
        [0.0, 0.12, 0.0],  # head       (1.61, base of the skull)
        [0.02, 0.18, 0.0],  # l_clavicle (sternoclavicular, 1.43)
        [0.17, 0.0, 0.0],  # l_shoulder (x 0.19)
        [0.30, 0.0, 0.0],  # l_elbow
        [0.25, 0.0, 0.0],  # l_wrist
        [-0.02, 0.18, 0.0],  # r_clavicle
        [-0.17, 0.0, 0.0],  # r_shoulder
        [-0.30, 0.0, 0.0],  # r_elbow
        [-0.25, 0.0, 0.0],  # r_wrist
        [0.09, -0.05, 0.0],  # l_hip      (0.90)
        [0.0, -0.42, 0.0],  # l_knee     (0.48)
        [0.0, -0.41, 0.0],  # l_ankle    (0.07)
        [0.0, -0.05, 0.14],  # l_toe      (ball of the foot)
        [-0.09, -0.05, 0.0],  # r_hip
        [0.0, -0.42, 0.0],  # r_knee
        [0.0, -0.41, 0.0],  # r_ankle
        [0.0, -0.05, 0.14],  # r_toe
    ]
)
_DEFAULT_PARENTS = (-1, 0, 1, 2, 3, 2, 5, 6, 7, 2, 9, 10, 11, 0, 13, 14, 15, 0, 17, 18, 19)


def default_skeleton(height_m: float = 1.75) -> Skeleton:
    """The 21-joint body skeleton, scaled to a standing height.

    Parameters
    ----------
    height_m : float, metres
        Standing height; every offset scales by ``height_m / 1.75`` (pelvis 0.95 m high at 1.75 m).

    Returns
    -------
    Skeleton
        Joints in :data:`DEFAULT_JOINTS` order, T-pose rest, Y up, facing +Z, left = +X.
    """
    h = float(height_m)
    if not np.isfinite(h) or h <= 0:
        raise InputError(f"default_skeleton: height_m must be a positive number of metres, got {height_m!r}")
    return Skeleton(DEFAULT_JOINTS, _DEFAULT_PARENTS, _DEFAULT_OFFSETS_175 * (h / 1.75))
