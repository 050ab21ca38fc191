"""CANDIDE-3 loader, geometry (numpy and torch), metric scale, and face.json."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from capture.errors import FileFormatError, InputError
from tracking.body.quaternion import quat_to_matrix
from tracking.face.candide import (
    OUTER_EYE_CORNERS,
    TRACKED_AUS,
    UNUSED_VERTICES,
    CandideTorch,
    candide_geometry,
    candide_geometry_torch,
    default_candide_path,
    fapu_values,
    load_candide,
    metric_scale,
)


@pytest.fixture(scope="module")
def model():
    return load_candide()


@pytest.fixture(scope="module")
def lines():
    return default_candide_path().read_bytes().decode("latin-1").splitlines()


def _block_after(lines, header):
    """Hand-parse the unit block following the comment ``header``: [(v, dx, dy, dz), ...]."""
    i = next(k for k, ln in enumerate(lines) if ln.strip() == header)
    i += 1
    while lines[i].strip().startswith("#") or not lines[i].strip():
        i += 1
    n = int(lines[i])
    rows = [lines[i + 1 + r].split() for r in range(n)]
    return [(int(r[0]), float(r[1]), float(r[2]), float(r[3])) for r in rows]


def test_shipped_file_and_counts(model):
    assert default_candide_path().is_file()
    assert (default_candide_path().parent / "ATTRIBUTION.txt").is_file()
    assert model.vertices0.shape == (113, 3)
    assert model.faces.shape == (184, 3)
    file_units = [u for u in model.animation_units if u.source_line > 0]
    assert len(file_units) == 65
    assert sum(u.name.startswith("AUV") for u in file_units) == 11
    assert sum(u.name.startswith("FAP") for u in file_units) == 54
    assert len(model.shape_units) == 14
    assert {"smile", "inner_brow_raiser"} <= set(model.au_keys)
    for k in TRACKED_AUS:
        model.au_index(k)
    # no face uses the documented unused vertices; the coincident inner-lip pairs coincide
    assert not set(UNUSED_VERTICES) & set(model.faces.ravel().tolist())
    for a, b in ((40, 87), (81, 83), (82, 84)):
        assert np.array_equal(model.vertices0[a], model.vertices0[b])
    assert not model.vertices0.flags.writeable and not model.au_deltas.flags.writeable


def test_faces_are_the_files_triangles_wound_consistently(model, lines):
    i = next(k for k, ln in enumerate(lines) if ln.strip() == "# FACE LIST:")
    raw = [tuple(sorted(map(int, lines[i + 2 + r].split()))) for r in range(184)]
    assert sorted(raw) == sorted(tuple(sorted(f)) for f in model.faces.tolist())
    directed = {}
    for a, b, c in model.faces.tolist():
        for e in ((a, b), (b, c), (c, a)):
            directed[e] = directed.get(e, 0) + 1
    # a consistently wound surface never traverses an edge twice in the same direction
    assert max(directed.values()) == 1
    v = model.vertices0
    n = np.cross(v[model.faces[:, 1]] - v[model.faces[:, 0]], v[model.faces[:, 2]] - v[model.faces[:, 0]])
    assert (n[:, 2] > 0).sum() >= 170  # the rest are the folded eye-socket triangles


def test_unit_deltas_match_hand_parsed_file_lines(model, lines):
    jaw = model.animation_units[model.au_index("jaw_drop")]
    rows = _block_after(lines, "# AUV11 Jaw drop (AU26/27)")
    assert jaw.name == "AUV11 Jaw drop (AU26/27)" and jaw.fapu is None
    assert jaw.vertex_indices.tolist() == [r[0] for r in rows]
    np.testing.assert_array_equal(jaw.displacements, [r[1:] for r in rows])
    # geometry: vertex 8 (lower lip) moves by 0.7 x its delta, vertex 0 (forehead) stays
    g = candide_geometry(model, None, {"jaw_drop": 0.7})
    d8 = dict((r[0], r[1:]) for r in rows)[8]
    np.testing.assert_allclose(g[8] - model.vertices0[8], 0.7 * np.array(d8), atol=1e-15)
    np.testing.assert_array_equal(g[0], model.vertices0[0])
    # an MPEG-4 FAP is scaled by its FAPU (MNS = 6.y - 87.y)
    fap = model.animation_units[model.au_index("raise_l_cornerlip")]
    i = next(k for k, ln in enumerate(lines) if ln.strip() == "# FAP12 raise_l_cornerlip")
    assert lines[i + 1].strip() == "# MNS"
    vi, dx, dy, dz = (float(x) for x in lines[i + 3].split())
    mns = abs(model.vertices0[6, 1] - model.vertices0[87, 1])
    assert fap.fapu == "MNS" and fap.fapu_value == pytest.approx(mns)
    assert fap.vertex_indices.tolist() == [int(vi)]
    np.testing.assert_allclose(fap.displacements[0], np.array([dx, dy, dz]) * mns)
    raw = load_candide(fap_scale="raw")
    np.testing.assert_array_equal(raw.animation_units[raw.au_index("raise_l_cornerlip")].displacements[0], [dx, dy, dz])
    # a shape unit, by name or key, with scale, rotation and translation applied after the deltas
    srows = _block_after(lines, "# Chin width")
    su = model.shape_units[model.su_index("Chin width")]
    assert su.key == "chin_width" and su.vertex_indices.tolist() == [30, 63]
    R = quat_to_matrix(np.array([0.1, -0.2, 0.3, 0.9]) / np.linalg.norm([0.1, -0.2, 0.3, 0.9]))
    t = np.array([0.1, 1.5, -0.3])
    g = candide_geometry(model, {"chin_width": -0.5}, {"jaw_drop": 0.2}, scale=0.01, R=R, t=t)
    expect30 = R @ (0.01 * (model.vertices0[30] - 0.5 * np.array(srows[0][1:]))) + t
    np.testing.assert_allclose(g[30], expect30, atol=1e-14)


def test_fapu_values_follow_the_definitions(model):
    f = fapu_values(model.vertices0)
    assert f["MW"] == pytest.approx(0.492)
    assert f["MNS"] == pytest.approx(0.196)
    assert f["IRISD"] == pytest.approx(0.085)
    assert f["ES"] == pytest.approx(0.613)


def test_smile_raises_and_widens_the_mouth_corners(model):
    g0 = model.vertices0
    g = candide_geometry(model, None, {"smile": 1.0})
    for left, right in ((31, 64), (88, 89)):
        assert g[left, 1] > g0[left, 1] + 0.04 and g[right, 1] > g0[right, 1] + 0.04
        assert g[left, 0] > g0[left, 0] and g[right, 0] < g0[right, 0]
    # the unit is mirror-symmetric: every vertex moves like its mirror image, x negated
    used = sorted(set(model.faces.ravel().tolist()))
    gj = candide_geometry(model, None, {"jaw_drop": 0.5})  # separates the coincident inner-lip pairs
    mirror = [int(np.argmin(np.linalg.norm(gj[used] - gj[i] * [-1, 1, 1], axis=1))) for i in used]
    np.testing.assert_allclose(g[used] * [-1, 1, 1], g[used][mirror], atol=1e-9)


def test_metric_scale_sets_outer_eye_corner_distance(model):
    for dist, shape in ((0.09, None), (0.085, {"eyes_width": 0.3, "eye_separation_distance": -0.2})):
        s = metric_scale(model, dist, shape)
        g = candide_geometry(model, shape, None, scale=s)
        a, b = OUTER_EYE_CORNERS
        assert np.linalg.norm(g[a] - g[b]) == pytest.approx(dist, rel=1e-12)
    assert model.vertices0[OUTER_EYE_CORNERS[0], 0] > 0  # vertex 20 is the subject's left (+x)
    with pytest.raises(InputError):
        metric_scale(model, -1.0)


def test_torch_matches_numpy_and_is_differentiable(model):
    rng = np.random.default_rng(3)
    A, S = len(model.animation_units), len(model.shape_units)
    au = rng.uniform(0, 1, (2, A)) * 0.3
    sh = rng.normal(0, 0.1, (2, S))
    q = rng.normal(size=(2, 4))
    R = quat_to_matrix(q / np.linalg.norm(q, axis=1, keepdims=True))
    t = rng.normal(size=(2, 3))
    g_np = candide_geometry(model, sh, au, scale=np.array([0.01, 0.012]), R=R, t=t)
    ct = CandideTorch(model)
    g_t = candide_geometry_torch(ct, torch.tensor(sh), torch.tensor(au), scale=torch.tensor([0.01, 0.012]),
                                 R=torch.tensor(R), t=torch.tensor(t))
    np.testing.assert_allclose(g_t.numpy(), g_np, atol=1e-13)
    assert g_np.shape == (2, 113, 3)
    # gradients of a scalar loss against finite differences
    au0 = torch.full((8,), 0.1, dtype=torch.float64, requires_grad=True)

    def f(a, s):
        full = torch.nn.functional.pad(a, (0, A - 8))
        g = candide_geometry_torch(ct, None, full, scale=s, R=torch.tensor(R[0]), t=torch.tensor(t[0]))
        return (g**2).sum()

    s0 = torch.tensor(0.01, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(f, (au0, s0))


@settings(max_examples=25, deadline=None)
@given(st.floats(0.005, 0.02), st.lists(st.floats(-1, 1), min_size=4, max_size=4), st.lists(st.floats(-2, 2), min_size=3, max_size=3))
def test_pose_is_rigid(scale, q, t):
    model = load_candide()
    q = np.array(q)
    if np.linalg.norm(q) < 1e-3:
        q = np.array([0, 0, 0, 1.0])
    R = quat_to_matrix(q / np.linalg.norm(q))
    g0 = candide_geometry(model, None, {"smile": 0.5})
    g = candide_geometry(model, None, {"smile": 0.5}, scale=scale, R=R, t=np.array(t))
    d0 = np.linalg.norm(g0[:, None] - g0[None], axis=2)
    d = np.linalg.norm(g[:, None] - g[None], axis=2)
    np.testing.assert_allclose(d, scale * d0, atol=1e-12)


def test_truncated_file_names_file_and_line(tmp_path, lines):
    p = tmp_path / "cut.wfm"
    p.write_bytes("\n".join(lines[:600]).encode("latin-1"))
    with pytest.raises(FileFormatError) as e:
        load_candide(p)
    msg = str(e.value)
    assert str(p) in msg and "line 600" in msg and "end of file" in msg


def test_corrupt_number_names_file_and_line(tmp_path, lines):
    bad = list(lines)
    i = next(k for k, ln in enumerate(lines) if ln.strip() == "# VERTEX LIST:") + 2 + 5  # vertex 5's line
    bad[i] = "0.000000    abc   0.210000"
    p = tmp_path / "bad.wfm"
    p.write_bytes("\n".join(bad).encode("latin-1"))
    with pytest.raises(FileFormatError) as e:
        load_candide(p)
    assert str(p) in str(e.value) and f"line {i + 1}" in str(e.value)
    bad = list(lines)
    j = next(k for k, ln in enumerate(lines) if ln.strip() == "# FACE LIST:") + 2
    bad[j] = "0 11 500"
    p.write_bytes("\n".join(bad).encode("latin-1"))
    with pytest.raises(FileFormatError, match=f"line {j + 1}"):
        load_candide(p)
    with pytest.raises(FileFormatError, match="not found"):
        load_candide(tmp_path / "missing.wfm")
