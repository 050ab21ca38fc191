"""Mesh: validation, read-only storage, shared textures, transforms and winding."""

from __future__ import annotations

import numpy as np
import pytest

from capture.errors import InputError, ShapeError
from markerless.synthetic.mesh import Mesh, solid_texture, textured_quad


def _tri():
    v = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    f = np.array([[0, 1, 2]])
    uv = np.array([[[0.0, 0], [1, 0], [0, 1]]])
    return Mesh(v, f, uv, solid_texture((0.1, 0.2, 0.3)), "tri")


def test_arrays_are_read_only_typed_copies():
    v = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    m = Mesh(v, [[0, 1, 2]], np.zeros((1, 3, 2)), np.zeros((2, 2, 3)), "m")
    assert m.vertices.dtype == np.float64 and m.faces.dtype == np.int32
    assert m.uv.dtype == np.float64 and m.texture.dtype == np.float32
    for a in (m.vertices, m.faces, m.uv, m.texture):
        assert not a.flags.writeable
    v[0, 0] = 5.0
    assert m.vertices[0, 0] == 0.0  # copied
    with pytest.raises(ValueError):
        m.vertices[0, 0] = 1.0


def test_texture_is_shared_not_copied_by_transformed_and_with_vertices():
    m = _tri()
    T = np.eye(4)
    T[:3, 3] = [1, 2, 3]
    m2 = m.transformed(T)
    assert m2.texture is m.texture and m2.uv is m.uv and m2.faces is m.faces
    np.testing.assert_allclose(m2.vertices, m.vertices + [1, 2, 3])
    m3 = m.with_vertices(m.vertices * 2)
    assert m3.texture is m.texture


def test_reflection_keeps_faces_outward():
    m = _tri()
    n0 = m.face_normals()[0]
    mirror = np.diag([-1.0, 1.0, 1.0, 1.0])
    mm = m.transformed(mirror)
    n1 = mm.face_normals()[0]
    np.testing.assert_allclose(n1, n0 * [-1, 1, 1])  # the mirrored normal, not its opposite
    np.testing.assert_allclose(mm.uv[0], m.uv[0, ::-1])  # uv follows its corner


def test_textured_quad_faces_the_viewer_of_an_upright_texture():
    # camera-like frame: +x right, +y down, the quad at z = 2 seen from the origin
    c = np.array([[-1.0, -1, 2], [1, -1, 2], [1, 1, 2], [-1, 1, 2]])
    q = textured_quad(c, np.zeros((4, 4), np.uint8))
    assert q.texture.shape == (4, 4, 3) and q.n_faces == 2
    assert np.all(q.face_normals() @ np.array([0, 0, -1.0]) > 0.999)
    # uv of corner positions: top-left (0, 0), bottom-right (1, 1)
    for f in range(2):
        for k in range(3):
            p = q.vertices[q.faces[f, k]]
            np.testing.assert_allclose(q.uv[f, k], [(p[0] + 1) / 2, (p[1] + 1) / 2])


@pytest.mark.parametrize(
    "kwargs, err",
    [
        (dict(vertices=np.zeros((3, 2))), ShapeError),
        (dict(faces=np.zeros((1, 4), int)), ShapeError),
        (dict(uv=np.zeros((2, 3, 2))), ShapeError),
        (dict(texture=np.zeros((4, 4))), ShapeError),
        (dict(faces=np.array([[0, 1, 3]])), InputError),
        (dict(vertices=np.array([[0.0, 0, 0], [1, 0, 0], [np.nan, 1, 0]])), InputError),
    ],
)
def test_validation(kwargs, err):
    base = dict(vertices=np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]), faces=np.array([[0, 1, 2]]),
                uv=np.zeros((1, 3, 2)), texture=np.zeros((2, 2, 3)), name="bad")
    base.update(kwargs)
    with pytest.raises(err):
        Mesh(**base)
    with pytest.raises(ShapeError):
        _tri().transformed(np.eye(3))
