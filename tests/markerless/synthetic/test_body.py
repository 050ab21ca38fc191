"""The procedural skinned body: size, closed outward parts, weights, joints inside, skinning."""

from __future__ import annotations

import functools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from markerless.synthetic.body import (
    PART_NAMES,
    body_model,
    face_pose_on_body,
    face_track_on_body,
    posed_body_mesh,
    posed_body_meshes,
)
from markerless.synthetic.walk import procedural_walk
from tracking.body.kinematics import motion_global_transforms
from tracking.body.quaternion import quat_to_matrix
from tracking.face.candide import candide_geometry, load_candide, metric_scale
from tracking.body.kinematics import global_transforms
from tracking.body.quaternion import quat_from_axis_angle
from tracking.body.skeleton import default_skeleton


@functools.lru_cache(maxsize=1)
def _body0():
    return body_model(seed=0)


@pytest.fixture(scope="module")
def body():
    return _body0()


def _ray_hits(origins, dirs, tri):
    """Möller-Trumbore: for each ray (N), the number of triangles (T, 3, 3) it crosses at t > 0."""
    e1 = tri[:, 1] - tri[:, 0]
    e2 = tri[:, 2] - tri[:, 0]
    h = np.cross(dirs[:, None], e2[None])
    a = np.einsum("tj,ntj->nt", e1, h)
    ok = np.abs(a) > 1e-14
    f = np.where(ok, 1.0 / np.where(ok, a, 1.0), 0.0)
    s = origins[:, None] - tri[None, :, 0]
    u = f * np.einsum("ntj,ntj->nt", s, h)
    q = np.cross(s, e1[None])
    v = f * np.einsum("nj,ntj->nt", dirs, q)
    t = f * np.einsum("tj,ntj->nt", e2, q)
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-9)
    return hit.sum(axis=1)


def test_size_and_arrays(body):
    assert 2000 <= body.n_vertices <= 6000
    assert 3000 <= len(body.faces) <= 6000
    assert body.weights.shape == (body.n_vertices, 21)
    assert body.uv.shape == (len(body.faces), 3, 2) and 0 <= body.uv.min() and body.uv.max() <= 1
    assert body.texture.dtype == np.float32 and 0 <= body.texture.min() and body.texture.max() <= 1
    assert not body.vertices_rest.flags.writeable
    assert set(np.unique(body.part)) == set(range(len(PART_NAMES)))


def test_weights_rows_sum_to_one_and_are_smooth(body):
    w = body.weights
    assert np.all(w >= 0)
    np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-12)
    # neighbouring vertices (sharing an edge) never differ much: weights fall off smoothly
    f = body.faces
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    jump = np.abs(w[e[:, 0]] - w[e[:, 1]]).max(axis=1)
    assert jump.max() < 0.5  # each blend spans three or more edges
    # blends exist: many vertices have two joints with weight > 0.2
    assert np.sum(np.sort(w, axis=1)[:, -2] > 0.2) > 100


def test_every_part_is_closed_and_outward(body):
    v = body.vertices_rest
    for k, name in enumerate(PART_NAMES):
        sel = np.all(body.part[body.faces] == k, axis=1)
        f = body.faces[sel]
        edges = {}
        for a, b, c in f.tolist():
            for e in ((a, b), (b, c), (c, a)):
                edges[e] = edges.get(e, 0) + 1
        assert max(edges.values()) == 1, name
        assert all((b, a) in edges for a, b in edges), name
        p = v[f] - v[f].mean(axis=(0, 1))
        vol = np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6
        assert vol > 0, name
    assert np.all(np.all(body.part[body.faces] == body.part[body.faces][:, :1], axis=1))  # no triangle spans parts


def test_joint_centres_are_inside_the_mesh(body):
    P = body.skeleton.rest_positions_m()
    tri = body.vertices_rest[body.faces]
    dirs = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1.0]])
    dirs = dirs + 1e-3 * np.array([0.31, 0.17, 0.23])  # avoid grazing edges exactly
    for j, name in enumerate(body.skeleton.joint_names):
        o = np.repeat(P[j][None], 6, axis=0)
        hits = _ray_hits(o, dirs, tri)
        assert np.all(hits >= 1), (name, hits)
        # inside at least one closed part: an odd number of crossings of that part along all 6 rays
        inside_some = False
        for k in range(len(PART_NAMES)):
            sel = np.all(body.part[body.faces] == k, axis=1)
            h = _ray_hits(o, dirs, tri[sel])
            inside_some |= bool(np.all(h % 2 == 1))
        assert inside_some, name


def test_soles_on_the_floor_at_rest(body):
    for side in ("l_foot", "r_foot"):
        y = body.vertices_rest[body.part_vertices(side), 1]
        assert y.min() == pytest.approx(0.0, abs=1e-12)
        assert np.sum(np.abs(y) < 1e-9) > 10  # a flat-ish sole, not a point
    assert body.vertices_rest[:, 1].max() == pytest.approx(1.75, abs=0.03)


def test_rest_pose_skins_to_the_rest_mesh(body):
    m = posed_body_mesh(body, body.T_world_joint_rest)
    np.testing.assert_allclose(m.vertices, body.vertices_rest, atol=1e-12)
    assert m.name == "body" and m.faces.shape == body.faces.shape


@settings(max_examples=12, deadline=None)
@given(st.floats(-2.5, 2.5), st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1))
def test_forearm_moves_rigidly_with_its_bone(angle, ax, ay, az):
    body = _body0()
    sk = body.skeleton
    axis = np.array([ax, ay, az]) + [0, 0, 1e-3]
    J = sk.n_joints
    q = np.tile([0.0, 0.0, 0.0, 1.0], (J, 1))
    q[sk.index("l_elbow")] = quat_from_axis_angle(axis / np.linalg.norm(axis), angle)
    T = global_transforms(sk, sk.rest_offsets_m[0], q)
    m = posed_body_mesh(body, T)
    w = body.weights[:, sk.index("l_elbow")]
    fore = w > 1 - 1e-12
    assert fore.sum() > 30
    M = T[sk.index("l_elbow")] @ np.linalg.inv(body.T_world_joint_rest[sk.index("l_elbow")])
    expect = body.vertices_rest[fore] @ M[:3, :3].T + M[:3, 3]
    np.testing.assert_allclose(m.vertices[fore], expect, atol=1e-12)
    # nothing that does not depend on the elbow or its children moves
    moving = body.weights[:, [sk.index("l_elbow"), sk.index("l_wrist")]].sum(axis=1) > 0
    np.testing.assert_allclose(m.vertices[~moving], body.vertices_rest[~moving], atol=1e-12)


def test_whole_arm_follows_the_shoulder(body):
    sk = body.skeleton
    q = np.tile([0.0, 0.0, 0.0, 1.0], (sk.n_joints, 1))
    q[sk.index("l_shoulder")] = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), -np.pi / 2)  # arm down
    T = global_transforms(sk, sk.rest_offsets_m[0], q)
    m = posed_body_mesh(body, T)
    arm = body.part_vertices("l_arm")
    far = arm[body.weights[arm][:, [sk.index("l_elbow"), sk.index("l_wrist")]].sum(axis=1) > 0.99]
    # the forearm and hand now hang below the shoulder, beside the body
    sh = T[sk.index("l_shoulder"), :3, 3]
    assert np.all(m.vertices[far, 1] < sh[1] - 0.2)
    assert np.all(np.abs(m.vertices[far, 0] - sh[0]) < 0.08)


def test_colours_vary_with_seed_and_skeleton_scales():
    shirts = {body_model(seed=s).colours["shirt"] for s in range(6)}
    assert len(shirts) >= 3
    small = body_model(default_skeleton(1.5), seed=1)
    assert small.vertices_rest[:, 1].max() == pytest.approx(1.5, abs=0.03)
    assert small.vertices_rest[:, 1].min() == pytest.approx(0.0, abs=1e-9)


def test_candide_head_on_the_body(body):
    meshes = posed_body_meshes(body, body.T_world_joint_rest, face=3, au={"smile": 0.5})
    assert [m.name for m in meshes] == ["body", "face", "head", "mouth"]
    assert len(meshes[0].faces) < len(body.faces)  # the ellipsoid head is left out
    R, t = face_pose_on_body(body, body.T_world_joint_rest)
    np.testing.assert_allclose(R, np.eye(3), atol=1e-12)
    # the Candide face sits where the head is: eyes at about 1.62-1.66 m, in front of the skull base
    eyes = meshes[1].vertices[[20, 53]]
    assert np.all((eyes[:, 1] > 1.60) & (eyes[:, 1] < 1.68)) and np.all(eyes[:, 2] > 0.05)


def test_face_track_on_body_reproduces_the_carried_head(body):
    m = procedural_walk(body.skeleton, 8, 30.0, seed=1)
    T = motion_global_transforms(m)
    au = np.zeros((8, 2))
    au[:, 0] = np.linspace(0, 1, 8)
    tr = face_track_on_body(body, T, 4, au, ("jaw_drop", "bogus_is_ignored"), m.fps)
    assert tr.fps == 30.0 and tr.n_frames == 8 and tr.au[:, tr.au_names.index("jaw_drop")][-1] == 1.0
    model = load_candide()
    keep = np.setdiff1d(np.arange(113), [67, 68, 69, 70, 71, 72, 73, 74])
    for f in (0, 7):
        mesh = posed_body_meshes(body, T[f], face=4, au={"jaw_drop": au[f, 0]})[1]
        s = metric_scale(model, tr.eye_corner_distance_m, tr.shape_units)
        g = candide_geometry(model, tr.shape_units, dict(zip(tr.au_names, tr.au[f])), scale=s,
                             R=quat_to_matrix(tr.rotation_xyzw[f]), t=tr.translation_m[f])
        np.testing.assert_allclose(mesh.vertices[keep], g[keep], atol=1e-9)
