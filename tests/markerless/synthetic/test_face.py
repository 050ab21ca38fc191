"""The synthetic Candide head: geometry = the model's, a closed head, eyes that close, curves, truth."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.camera import Camera
from markerless.synthetic.face import (
    ANIMATED_AUS,
    HEAD_PIVOT_MODEL,
    au_curves,
    face_identity,
    face_mesh,
    face_performance,
    head_motion,
)
from markerless.synthetic.raster import render
from markerless.synthetic.virtual_rig import look_at
from tracking.body.quaternion import quat_from_euler, quat_to_matrix
from tracking.face.candide import (
    TRACKED_AUS,
    candide_geometry,
    load_candide,
    metric_scale,
    read_face_json,
    write_face_json,
)

IRIS = [67, 68, 69, 70, 71, 72, 73, 74]


@pytest.fixture(scope="module")
def model():
    return load_candide()


def test_face_mesh_is_the_candide_geometry(model):
    ident = face_identity(3)
    R = quat_to_matrix(quat_from_euler(np.radians([30.0, -10.0, 5.0]), "YXZ"))
    t = np.array([0.1, 1.5, 0.2])
    au = {"jaw_drop": 0.4, "smile": 0.7}
    meshes = face_mesh(ident, None, au, R, t)
    assert [m.name for m in meshes] == ["face", "head", "mouth", "neck", "bust"]
    s = metric_scale(model, ident.eye_corner_distance_m, ident.shape_dict)
    g = candide_geometry(model, ident.shape_dict, au, scale=s, R=R, t=t)
    keep = np.setdiff1d(np.arange(113), IRIS)
    np.testing.assert_allclose(meshes[0].vertices[keep], g[keep], atol=1e-12)
    # the iris quads sit only 2.5 mm-equivalent deeper along the model's -z
    d = (meshes[0].vertices[IRIS] - g[IRIS]) @ R
    np.testing.assert_allclose(d[:, :2], 0, atol=1e-12)
    assert np.all((d[:, 2] < 0) & (d[:, 2] > -0.004))
    # outer eye corners are the identity's distance apart (the metric convention of face.json)
    assert np.linalg.norm(g[20] - g[53]) == pytest.approx(ident.eye_corner_distance_m)
    assert meshes[0].faces.shape == (184, 3) and meshes[0].uv.shape == (184, 3, 2)
    assert 0 <= meshes[0].uv.min() and meshes[0].uv.max() <= 1


def _weld(meshes):
    """Vertex ids shared by position across meshes, and the welded triangles."""
    allv = np.concatenate([m.vertices for m in meshes])
    key = np.round(allv / 1e-9).astype(np.int64)
    _, ids = np.unique(key, axis=0, return_inverse=True)
    tris, off = [], 0
    for m in meshes:
        tris.append(ids.ravel()[m.faces + off])
        off += len(m.vertices)
    return allv, ids.ravel(), np.concatenate(tris)


def test_head_is_a_closed_outward_surface():
    # open the jaw so the coincident inner-lip vertex pairs separate before welding by position
    meshes = face_mesh(1, None, {"jaw_drop": 0.5, "smile": 0.3}, None, np.array([0.0, 1.6, 0.0]), neck=False)
    v, ids, tris = _weld(meshes)
    edges = {}
    for a, b, c in tris.tolist():
        for e in ((a, b), (b, c), (c, a)):
            edges[e] = edges.get(e, 0) + 1
    # closed and consistently wound: every directed edge once, and its reverse once
    assert max(edges.values()) == 1
    open_edges = [e for e in edges if (e[1], e[0]) not in edges]
    assert open_edges == []
    # the mouth tube faces inwards (we look into it), so only face + head enclose a positive volume
    pos = np.zeros((ids.max() + 1, 3))
    pos[ids] = v
    p = pos[tris] - pos.mean(axis=0)
    vol = np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6
    assert vol > 0.002  # m^3; a head is about 4 litres
    assert vol < 0.008


def _eye_box(meshes, cam, closed_scale=1.0):
    """Pixel box around the left eye opening (neutral model), in the camera."""
    g = meshes[0].vertices
    pts = cam.project_world(g[[20, 97, 21, 105, 23, 107, 22, 99]])
    lo, hi = np.floor(pts.min(axis=0)).astype(int), np.ceil(pts.max(axis=0)).astype(int)
    return lo, hi


def test_eye_closure_closes_the_eye_in_the_render():
    cam = Camera("c", (320, 240), "pinhole", np.array([900.0, 900.0, 160.0, 120.0]), look_at([0.03, 0.0, 0.35], [0.03, 0.0, 0.0]))
    ident = face_identity(2)
    results = {}
    for w in (0.0, 1.0):
        meshes = face_mesh(ident, None, {"eyes_closed": w}, None, np.zeros(3), neck=False)
        img = render(meshes, cam, light_dir_world=None, ambient=0.3, diffuse=0.7).image.astype(int)
        lo, hi = _eye_box(face_mesh(ident, None, None, None, np.zeros(3), neck=False), cam)
        patch = img[lo[1]:hi[1] + 1, lo[0]:hi[0] + 1]
        bright = patch.min(axis=2) > 150
        unsat = patch.max(axis=2) - patch.min(axis=2) < 45
        results[w] = float(np.mean(bright & unsat))  # sclera pixels
        dark = patch.max(axis=2) < 60  # iris/pupil/lashes
        results[(w, "dark")] = float(np.mean(dark))
    assert results[0.0] > 0.15
    assert results[1.0] < 0.01
    assert results[0.0] > 20 * max(results[1.0], 1e-3)


def test_head_motion_limits_smoothness_and_pivot():
    fps = 30.0
    hm = head_motion(240, fps, seed=4)
    ypr = np.degrees(hm.yaw_pitch_roll_rad)
    assert np.all(np.abs(ypr[:, 0]) <= 40.0 + 1e-9) and np.all(np.abs(ypr[:, 1]) <= 25.0 + 1e-9)
    assert np.abs(ypr[:, 0]).max() > 30.0 and np.abs(ypr[:, 1]).max() > 18.0  # the range is used
    np.testing.assert_allclose(ypr[0], 0.0, atol=1e-9)  # starts frontal
    assert np.abs(np.diff(ypr, axis=0)).max() < 4.0  # degrees per frame at 30 fps: smooth
    R = quat_to_matrix(hm.rotation_xyzw)
    np.testing.assert_allclose(R, quat_to_matrix(quat_from_euler(hm.yaw_pitch_roll_rad, "YXZ")), atol=1e-12)
    s = 0.0096
    t = hm.translation_m(s)
    np.testing.assert_allclose(np.einsum("fij,j->fi", R, s * HEAD_PIVOT_MODEL) + t, hm.pivot_world_m, atol=1e-12)
    # positive yaw turns the face (+z of the model) towards +x
    f = int(np.argmax(ypr[:, 0]))
    assert R[f, 0, 2] > 0.4


def test_au_curves_rest_then_each_unit_in_turn():
    fps = 30.0
    cur, names = au_curves(150, fps, seed=1)
    assert names[: len(TRACKED_AUS)] == TRACKED_AUS
    assert cur.shape == (150, len(names)) and cur.min() >= 0 and cur.max() <= 1
    assert np.all(cur[: int(0.5 * fps)] == 0)  # at rest at the start
    for n in ANIMATED_AUS:
        assert cur[:, names.index(n)].max() > 0.45, n
    for n in set(TRACKED_AUS) - set(ANIMATED_AUS):
        assert np.all(cur[:, names.index(n)] == 0)
    rest = np.all(cur[int(0.5 * fps):] < 1e-9, axis=1)
    assert rest.sum() >= 5  # at rest at times between expressions too
    blink = cur[:, names.index("eyes_closed")]
    others = np.delete(cur, names.index("eyes_closed"), axis=1)
    assert np.abs(np.diff(others, axis=0)).max() < 0.25  # smooth at 30 fps
    assert np.abs(np.diff(blink)).max() < 0.7  # a blink closes in 3 frames or more
    assert blink.max() == pytest.approx(1.0, abs=0.05)


def test_performance_truth_reproduces_the_rendered_face(tmp_path, model):
    perf = face_performance(12, 30.0, seed=7)
    p = write_face_json(tmp_path / "face.json", perf.track())
    tr = read_face_json(p)
    assert tr.au_names == TRACKED_AUS and tr.n_frames == 12
    keep = np.setdiff1d(np.arange(113), IRIS)
    for f in (0, 6, 11):
        s = metric_scale(model, tr.eye_corner_distance_m, tr.shape_units)
        au = dict(zip(tr.au_names, tr.au[f]))
        g = candide_geometry(model, tr.shape_units, au, scale=s, R=quat_to_matrix(tr.rotation_xyzw[f]), t=tr.translation_m[f])
        np.testing.assert_allclose(perf.meshes(f, neck=False)[0].vertices[keep], g[keep], atol=1e-9)
