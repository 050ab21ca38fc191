"""Motion: a skeleton animated over frames.

``rotations_xyzw[f, j]`` is joint ``j``'s rotation relative to its parent's frame, applied to the
rest offsets of its children (the rest pose is all identities); joint 0's rotation is the root's
orientation in the world. ``root_translation_m[f]`` is the root's position in the world (the root's
rest offset is *not* added to it). See :mod:`tracking.body.kinematics` for the formula.

``joint_translations_m`` (optional, ``(F, J, 3)``) animates the local translation of joints: when
given, row ``[f, j]`` replaces ``skeleton.rest_offsets_m[j]`` for frame ``f`` and every ``j >= 1``
(joints that do not move carry their rest offset; column 0 is ignored, the root uses
``root_translation_m``). BVH files with position channels on non-root joints read into it.

Untracked frames hold NaN in every array; they stay NaN through forward kinematics.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from capture.arrays import readonly as _readonly
from capture.errors import InputError, ShapeError
from tracking.body.skeleton import Skeleton

__all__ = ["Motion"]

# Quaternions further than this from unit norm are normalised on construction; closer ones are
# kept bit for bit (so file round trips stay exact).
_UNIT_TOL = 1e-12



@dataclass(frozen=True, eq=False)
class Motion:
    """Per-frame root translation and joint rotations of a :class:`Skeleton`.

    Parameters
    ----------
    skeleton : Skeleton
    fps : float
        Frames per second (> 0).
    root_translation_m : (F, 3) float64, metres, world
    rotations_xyzw : (F, J, 4) float64, unit quaternions xyzw, each joint relative to its parent
        Normalised on construction where the norm is off by more than 1e-12; a zero quaternion is
        an error, NaN (untracked) is kept.
    joint_translations_m : (F, J, 3) float64, metres, parent frame, optional
        Animated local joint translations (see the module docstring), or None.
    """

    skeleton: Skeleton
    fps: float
    root_translation_m: np.ndarray
    rotations_xyzw: np.ndarray
    joint_translations_m: np.ndarray | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.skeleton, Skeleton):
            raise InputError(f"Motion: skeleton must be a Skeleton, got {type(self.skeleton).__name__}")
        try:
            fps = float(self.fps)
        except (TypeError, ValueError):
            raise InputError(f"Motion: fps must be a number, got {self.fps!r}") from None
        if not np.isfinite(fps) or fps <= 0:
            raise InputError(f"Motion: fps must be positive, got {self.fps!r}")
        J = self.skeleton.n_joints
        rot = np.asarray(self.rotations_xyzw, dtype=np.float64)
        if rot.ndim != 3 or rot.shape[1:] != (J, 4):
            raise ShapeError(f"Motion: rotations_xyzw must have shape (F, {J}, 4), got {rot.shape}")
        F = rot.shape[0]
        root = np.asarray(self.root_translation_m, dtype=np.float64)
        if root.shape != (F, 3):
            raise ShapeError(f"Motion: root_translation_m must have shape ({F}, 3), got {root.shape}")
        n = np.linalg.norm(rot, axis=-1)
        finite = np.isfinite(n)
        if np.any(finite & (n < 1e-9)):
            f, j = np.argwhere(finite & (n < 1e-9))[0]
            raise InputError(
                f"Motion: rotations_xyzw[{f}, {j}] (joint {self.skeleton.joint_names[j]!r}) is a zero quaternion; "
                "use NaN for an untracked frame"
            )
        fix = finite & (np.abs(n - 1.0) > _UNIT_TOL)
        if np.any(fix):
            rot = rot.copy()
            rot[fix] /= n[fix][:, None]
        jt = self.joint_translations_m
        if jt is not None:
            jt = np.asarray(jt, dtype=np.float64)
            if jt.shape != (F, J, 3):
                raise ShapeError(f"Motion: joint_translations_m must have shape ({F}, {J}, 3), got {jt.shape}")
            jt = _readonly(jt)
        object.__setattr__(self, "fps", fps)
        object.__setattr__(self, "rotations_xyzw", _readonly(rot))
        object.__setattr__(self, "root_translation_m", _readonly(root))
        object.__setattr__(self, "joint_translations_m", jt)

    @property
    def n_frames(self) -> int:
        """Number of frames ``F``."""
        return int(self.rotations_xyzw.shape[0])

    @property
    def n_joints(self) -> int:
        """Number of joints ``J``."""
        return self.skeleton.n_joints

    @property
    def duration_s(self) -> float:
        """``n_frames / fps`` seconds."""
        return self.n_frames / self.fps

    def times_s(self) -> np.ndarray:
        """Frame times ``f / fps``.

        Returns
        -------
        (F,) float64, seconds
        """
        return np.arange(self.n_frames) / self.fps

    def tracked(self) -> np.ndarray:
        """Frames whose root translation and every rotation are finite.

        Returns
        -------
        (F,) bool
        """
        ok = np.all(np.isfinite(self.root_translation_m), axis=-1)
        ok &= np.all(np.isfinite(self.rotations_xyzw), axis=(-1, -2))
        if self.joint_translations_m is not None:
            ok &= np.all(np.isfinite(self.joint_translations_m[:, 1:]), axis=(-1, -2))
        return ok

    def local_translations_m(self) -> np.ndarray:
        """Per-frame local joint translations: ``joint_translations_m`` or the rest offsets repeated.

        Returns
        -------
        (F, J, 3) float64, metres, parent frame; column 0 is the root translation in the world.
        """
        if self.joint_translations_m is not None:
            t = np.array(self.joint_translations_m, copy=True)
        else:
            t = np.broadcast_to(self.skeleton.rest_offsets_m, (self.n_frames, self.n_joints, 3)).copy()
        t[:, 0] = self.root_translation_m
        return t

    def frames(self, start: int = 0, stop: int | None = None, step: int = 1) -> Motion:
        """The frames ``start:stop:step`` as a new Motion (fps divided by ``step``)."""
        sl = slice(start, stop, step)
        jt = None if self.joint_translations_m is None else self.joint_translations_m[sl]
        return Motion(self.skeleton, self.fps / step, self.root_translation_m[sl], self.rotations_xyzw[sl], jt)

    def replace(self, **changes) -> Motion:
        """A copy with some fields changed."""
        fields = dict(
            skeleton=self.skeleton,
            fps=self.fps,
            root_translation_m=self.root_translation_m,
            rotations_xyzw=self.rotations_xyzw,
            joint_translations_m=self.joint_translations_m,
        )
        fields.update(changes)
        return Motion(**fields)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Motion):
            return NotImplemented

        def same(a, b):
            if a is None or b is None:
                return a is None and b is None
            return np.array_equal(a, b, equal_nan=True)

        return (
            self.skeleton == other.skeleton
            and self.fps == other.fps
            and same(self.root_translation_m, other.root_translation_m)
            and same(self.rotations_xyzw, other.rotations_xyzw)
            and same(self.joint_translations_m, other.joint_translations_m)
        )

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return f"Motion({self.n_frames} frames at {self.fps:g} fps, {self.n_joints} joints)"
