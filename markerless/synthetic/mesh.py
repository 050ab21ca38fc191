"""Textured triangle meshes for the synthetic renderer.

A :class:`Mesh` holds world-frame (once placed) vertex positions, triangles wound
counter-clockwise seen from outside, one ``uv`` per triangle corner and a BGR texture.
Texture convention: ``u`` runs left to right and ``v`` top to bottom over the whole texture,
both in [0, 1]; texel column ``u * Wt`` and row ``v * Ht`` with texel edges at integers (the
centre of texel ``(i, j)`` is at ``u = (i + 0.5) / Wt``, ``v = (j + 0.5) / Ht``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from capture.errors import InputError, ShapeError

__all__ = ["Mesh", "textured_quad", "solid_texture"]


def _readonly(a, dtype) -> np.ndarray:
    """Read-only array of ``dtype``; an already read-only array of that dtype is kept as is."""
    if isinstance(a, np.ndarray) and a.dtype == dtype and not a.flags.writeable and a.flags.c_contiguous:
        return a
    out = np.array(a, dtype=dtype, copy=True, order="C")
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class Mesh:
    """A textured triangle mesh.

    Parameters
    ----------
    vertices : (V, 3) float64, metres, world frame (once placed)
    faces : (T, 3) int32
        Vertex indices, counter-clockwise seen from outside (right-hand normal points out).
    uv : (T, 3, 2) float64
        Texture coordinates of each triangle corner, in [0, 1], v down.
    texture : (Ht, Wt, 3) float32
        BGR in [0, 1].
    name : str

    Arrays are stored read-only (already read-only arrays of the right dtype are shared, not
    copied, so a texture is not duplicated by :meth:`transformed` or by meshes built per frame
    from the same texture array).
    """

    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    texture: np.ndarray
    name: str = "mesh"

    def __post_init__(self):
        v = _readonly(self.vertices, np.float64)
        f = _readonly(self.faces, np.int32)
        uv = _readonly(self.uv, np.float64)
        tex = _readonly(self.texture, np.float32)
        who = f"mesh {self.name!r}"
        if v.ndim != 2 or v.shape[1] != 3:
            raise ShapeError(f"{who}: vertices must have shape (V, 3), got {v.shape}")
        if f.ndim != 2 or f.shape[1] != 3:
            raise ShapeError(f"{who}: faces must have shape (T, 3), got {f.shape}")
        if uv.shape != (f.shape[0], 3, 2):
            raise ShapeError(f"{who}: uv must have shape (T, 3, 2) = ({f.shape[0]}, 3, 2), got {uv.shape}")
        if tex.ndim != 3 or tex.shape[2] != 3 or tex.shape[0] < 1 or tex.shape[1] < 1:
            raise ShapeError(f"{who}: texture must have shape (Ht, Wt, 3), got {tex.shape}")
        if f.size and (f.min() < 0 or f.max() >= v.shape[0]):
            raise InputError(f"{who}: faces index vertices outside 0..{v.shape[0] - 1}")
        if not np.all(np.isfinite(v)):
            raise InputError(f"{who}: vertices contain non-finite values")
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)
        object.__setattr__(self, "uv", uv)
        object.__setattr__(self, "texture", tex)

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    def transformed(self, T_world_local) -> "Mesh":
        """The mesh with its vertices mapped by a rigid (or any affine) transform.

        Parameters
        ----------
        T_world_local : (4, 4) float64
            Maps the current vertex frame ("local") into the new one ("world").
        """
        T = np.asarray(T_world_local, dtype=np.float64)
        if T.shape != (4, 4):
            raise ShapeError(f"mesh {self.name!r}: T_world_local must be (4, 4), got {T.shape}")
        v = self.vertices @ T[:3, :3].T + T[:3, 3]
        if np.linalg.det(T[:3, :3]) < 0:  # a reflection flips the winding; keep faces outward
            return Mesh(v, self.faces[:, ::-1], self.uv[:, ::-1], self.texture, self.name)
        return Mesh(v, self.faces, self.uv, self.texture, self.name)

    def with_vertices(self, vertices) -> "Mesh":
        """Same faces, uv and texture (shared), new ``(V, 3)`` vertex positions."""
        return Mesh(vertices, self.faces, self.uv, self.texture, self.name)

    def face_normals(self) -> np.ndarray:
        """(T, 3) float64 unit outward normals (NaN for degenerate triangles)."""
        p = self.vertices[self.faces]
        n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
        with np.errstate(invalid="ignore", divide="ignore"):
            return n / np.linalg.norm(n, axis=1, keepdims=True)


def solid_texture(bgr=(0.5, 0.5, 0.5)) -> np.ndarray:
    """A (2, 2, 3) float32 texture of one colour (BGR in [0, 1])."""
    t = np.empty((2, 2, 3), np.float32)
    t[:] = np.asarray(bgr, np.float32)
    return t


def textured_quad(corners, texture, name: str = "quad", uv_rect=(0.0, 0.0, 1.0, 1.0)) -> Mesh:
    """A flat quad made of two triangles carrying (part of) a texture.

    Parameters
    ----------
    corners : (4, 3) float64, metres
        Where the texture's top-left, top-right, bottom-right and bottom-left corners go.
    texture : (Ht, Wt, 3) float32 BGR in [0, 1] (a (Ht, Wt) or uint8 image is converted)
    name : str
    uv_rect : (u0, v0, u1, v1)
        The texture rectangle mapped onto the quad (default the whole texture).

    Returns
    -------
    Mesh
        Two triangles whose outward normal is ``(c3 - c0) x (c1 - c0)`` ("down" x "right"):
        the side from which the texture is seen the right way round by an OpenCV camera
        (+x right, +y down, +z forward). For a board in its own frame (+x right, +y down,
        +z into the board) the normal is -z, the printed face.
    """
    c = np.asarray(corners, dtype=np.float64)
    if c.shape != (4, 3):
        raise ShapeError(f"textured_quad {name!r}: corners must be (4, 3), got {c.shape}")
    tex = np.asarray(texture)
    if tex.dtype == np.uint8:
        tex = tex.astype(np.float32) / 255.0
    if tex.ndim == 2:
        tex = np.repeat(tex[:, :, None], 3, axis=2)
    u0, v0, u1, v1 = uv_rect
    quad_uv = np.array([[u0, v0], [u1, v0], [u1, v1], [u0, v1]], dtype=np.float64)
    # Seen with x right, y down (a y-down image), TL->TR->BR is clockwise on screen, which is
    # counter-clockwise in the right-handed sense about the normal pointing at the viewer.
    faces = np.array([[0, 2, 1], [0, 3, 2]], dtype=np.int32)
    return Mesh(c, faces, quad_uv[faces], tex, name)
