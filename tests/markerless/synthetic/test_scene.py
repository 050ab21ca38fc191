"""Room meshes and lighting."""

from __future__ import annotations

import numpy as np
import pytest

from capture.errors import InputError
from markerless.synthetic.raster import render
from markerless.synthetic.scene import LIGHTING_PRESETS, floor_texture, lighting_sequence, scene_meshes, wall_texture
from markerless.synthetic.virtual_rig import ring_rig


def test_floor_and_walls_face_the_room():
    meshes = scene_meshes(0)
    assert [m.name for m in meshes] == ["floor", "wall_back", "wall_left", "wall_front", "wall_right"]
    floor = meshes[0]
    np.testing.assert_allclose(floor.vertices[:, 1], 0.0)
    np.testing.assert_allclose(floor.face_normals(), [[0, 1, 0]] * 2, atol=1e-12)
    assert np.abs(floor.vertices[:, [0, 2]]).max() == pytest.approx(4.0)
    for w in meshes[1:]:
        n = w.face_normals()
        c = w.vertices.mean(axis=0)
        to_centre = np.array([-c[0], 0.0, -c[2]]) / np.linalg.norm([c[0], c[2]])
        np.testing.assert_allclose(n, [to_centre] * 2, atol=1e-12)
        assert w.vertices[:, 1].min() == 0.0 and w.vertices[:, 1].max() == pytest.approx(3.0)
    assert [m.name for m in scene_meshes(1, walls=("back",))] == ["floor", "wall_back"]
    with pytest.raises(InputError):
        scene_meshes(0, walls=("ceiling",))


def test_textures_have_structure_and_vary_by_seed():
    f0, f1 = floor_texture(0, 256), floor_texture(1, 256)
    assert f0.dtype == np.float32 and 0 <= f0.min() and f0.max() <= 1 and not f0.flags.writeable
    assert f0.std() > 0.03 and not np.array_equal(f0, f1)
    w = wall_texture(0, 256, 96)
    assert w.shape == (96, 256, 3) and w.std() > 0.02
    # the skirting board at the bottom is darker than the paint above
    assert w[-3:].mean() < 0.7 * w[40:50].mean()


def test_ring_cameras_see_the_room_behind_the_subject():
    rig = ring_rig(4, size=(80, 60), seed=0, distortion=False)
    meshes = scene_meshes(0)
    for cam in rig.cameras:
        r = render(meshes, cam, supersample=1)
        covered = r.mesh_id >= 0
        assert covered.mean() > 0.9
        assert np.all(covered[r.mesh_id.shape[0] // 2:])  # the lower half is all floor and walls
        assert np.any(r.mesh_id == 0) and np.any(r.mesh_id >= 1)  # both floor and a wall are seen


def test_lighting_presets_and_varying_sequence():
    seq = lighting_sequence(90, 30.0, seed=2)
    assert len(seq) == 90
    d = np.array([s.light_dir_world for s in seq])
    amb = np.array([s.ambient for s in seq])
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    assert np.all(d[:, 1] > 0.2) and np.all(d[:, 2] > 0)  # above, from the front half
    assert np.ptp(np.degrees(np.arctan2(d[:, 0], d[:, 2]))) > 20  # the light moves
    assert np.ptp(amb) > 0.05 and 0.2 <= amb.min() and amb.max() <= 0.5
    assert np.abs(np.diff(d, axis=0)).max() < 0.08  # smoothly (under 5 degrees per frame at 30 fps)
    const = lighting_sequence(5, 30.0, preset="key_left")
    assert all(c == LIGHTING_PRESETS["key_left"] for c in const)
    kw = seq[0].render_kwargs()
    assert set(kw) == {"light_dir_world", "ambient", "diffuse"}
    rig = ring_rig(2, size=(40, 30), distortion=False)
    img_a = render(scene_meshes(0, walls=()), rig.cameras[0], supersample=1, **LIGHTING_PRESETS["dim"].render_kwargs()).image
    img_b = render(scene_meshes(0, walls=()), rig.cameras[0], supersample=1, **LIGHTING_PRESETS["soft"].render_kwargs()).image
    assert img_b.mean() > img_a.mean() + 10
    with pytest.raises(InputError):
        lighting_sequence(5, 30.0, preset="disco")
