"""The software rasteriser: known patterns at predicted pixels, z-buffer, perspective-correct uv,
mesh ids, depth, exact lens distortion (edge positions vs Camera.project), determinism, speed."""

from __future__ import annotations


import numpy as np
import pytest

from calibration.camera import Camera
from capture.errors import InputError, ShapeError
from markerless.synthetic.mesh import Mesh, solid_texture, textured_quad
from markerless.synthetic.raster import rasterize_pinhole, render

PINHOLE = Camera("c", (160, 120), "pinhole", [100.0, 100.0, 79.5, 59.5])
# strong enough distortion to bend straight lines by several pixels at the edges
DISTORTED = Camera("d", (320, 240), "opencv5", [260.0, 262.0, 160.3, 119.7, -0.1, 0.03, 0.001, -0.0008, 0.0])

BLOCK_COLOURS = np.array(
    [[[0.9, 0.1, 0.1], [0.1, 0.9, 0.1], [0.1, 0.1, 0.9], [0.9, 0.9, 0.1]],
     [[0.1, 0.9, 0.9], [0.9, 0.1, 0.9], [0.5, 0.5, 0.5], [0.2, 0.6, 0.3]]],
    dtype=np.float32,
)  # (2 rows, 4 cols, BGR)


def _block_texture(texels_per_block: int) -> np.ndarray:
    return np.repeat(np.repeat(BLOCK_COLOURS, texels_per_block, axis=0), texels_per_block, axis=1)


def _unlit(**kw):
    """Render options that reproduce the texture exactly (headlight, no ambient)."""
    return dict(light_dir_world=None, ambient=0.0, diffuse=1.0, background_bgr=(0, 0, 0), **kw)


@pytest.mark.parametrize("supersample", [1, 3, 4])
def test_head_on_quad_shows_texture_at_predicted_pixels(supersample):
    # quad at z = 1 spanning x in [-0.4, 0.4], y in [-0.2, 0.2]: 80 x 40 pixels, blocks of 20 px
    corners = np.array([[-0.4, -0.2, 1.0], [0.4, -0.2, 1.0], [0.4, 0.2, 1.0], [-0.4, 0.2, 1.0]])
    quad = textured_quad(corners, _block_texture(64), "blocks")
    r = render([quad], PINHOLE, supersample=supersample, **_unlit())
    for j in range(2):
        for i in range(4):
            # block (i, j) spans x in [-0.4 + 0.2 i, -0.2 + 0.2 i]; test its inner pixels
            lo = PINHOLE.project(np.array([-0.4 + 0.2 * i, -0.2 + 0.2 * j, 1.0]))
            hi = PINHOLE.project(np.array([-0.2 + 0.2 * i, 0.0 + 0.2 * j, 1.0]))
            xs = np.arange(int(np.ceil(lo[0] + 1.5)), int(np.floor(hi[0] - 1.5)) + 1)
            ys = np.arange(int(np.ceil(lo[1] + 1.5)), int(np.floor(hi[1] - 1.5)) + 1)
            patch = r.colour[np.ix_(ys, xs)]
            assert patch.size > 0
            np.testing.assert_allclose(patch, np.broadcast_to(BLOCK_COLOURS[j, i], patch.shape), atol=1e-5)
    # the quad's outline: edges of the quad are at pixel x = 79.5 +- 40 = 39.5, 119.5 (pixel boundaries)
    assert np.all(r.alpha[:, 40:120][40:80] == 1.0)
    assert np.all(r.alpha[:, :39] == 0.0) and np.all(r.alpha[:, 121:] == 0.0)
    assert np.all(r.mesh_id[40:80, 40:120] == 0) and np.all(r.mesh_id[:, :39] == -1)


def test_edge_on_pixel_centre_is_half_covered():
    # block edge exactly on pixel-centre column x = 80 (x_world = 0.005 at z = 1): 4x4 samples split 2/2
    corners = np.array([[-0.395, -0.2, 1.0], [0.405, -0.2, 1.0], [0.405, 0.2, 1.0], [-0.395, 0.2, 1.0]])
    tex = np.zeros((8, 256, 3), np.float32)
    tex[:, :128] = 1.0  # left half white: the edge lies at x_world = 0.005 -> pixel 80.0
    r = render([textured_quad(corners, tex)], PINHOLE, supersample=4, **_unlit())
    np.testing.assert_allclose(r.colour[45:75, 80, 1], 0.5, atol=2e-3)
    np.testing.assert_allclose(r.colour[45:75, 78, 1], 1.0, atol=1e-6)
    np.testing.assert_allclose(r.colour[45:75, 82, 1], 0.0, atol=1e-6)


def _quad(z, x0, x1, y0, y1, colour, name):
    c = np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]])
    return textured_quad(c, solid_texture(colour), name)


def test_zbuffer_keeps_nearer_surface_in_either_order():
    near = _quad(1.0, -0.3, 0.1, -0.2, 0.2, (0.0, 0.0, 1.0), "near")
    far = _quad(2.0, -0.1, 0.5, -0.3, 0.3, (1.0, 0.0, 0.0), "far")
    for meshes, near_id in (([near, far], 0), ([far, near], 1)):
        r = render(meshes, PINHOLE, supersample=1, **_unlit())
        # pixel of a point seen through both quads: near wins
        px = np.rint(PINHOLE.project(np.array([0.0, 0.0, 1.0]))).astype(int)
        assert r.mesh_id[px[1], px[0]] == near_id
        np.testing.assert_allclose(r.colour[px[1], px[0]], (0.0, 0.0, 1.0), atol=1e-6)
        assert r.depth[px[1], px[0]] == pytest.approx(1.0, rel=1e-6)
        # only the far quad: x_world/z = 0.2 (at z = 2: x = 0.4)
        q = np.rint(PINHOLE.project(np.array([0.4, 0.0, 2.0]))).astype(int)
        assert r.mesh_id[q[1], q[0]] == 1 - near_id
        assert r.depth[q[1], q[0]] == pytest.approx(2.0, rel=1e-6)


def test_zbuffer_interpenetrating_triangles():
    # two planes crossing at x = 0: z = 1 + 0.5 x and z = 1 - 0.5 x; the nearer changes at x = 0
    tex_a, tex_b = solid_texture((1, 1, 1)), solid_texture((0, 0, 0))
    xs = np.array([-0.5, 0.5])
    a = np.array([[xs[0], -0.3, 1 + 0.5 * xs[0]], [xs[1], -0.3, 1 + 0.5 * xs[1]], [xs[1], 0.3, 1 + 0.5 * xs[1]], [xs[0], 0.3, 1 + 0.5 * xs[0]]])
    b = a.copy()
    b[:, 2] = 1 - 0.5 * b[:, 0]
    r = render([textured_quad(a, tex_a), textured_quad(b, tex_b)], PINHOLE, supersample=1, **_unlit())
    row = r.mesh_id[60]
    assert np.all(row[50:78] == 0)  # x < 0: plane a (z = 1 + 0.5 x) is nearer
    assert np.all(row[82:110] == 1)


def test_perspective_correct_uv_on_tilted_plane():
    # plane through (0, 0, 2) tilted 60 degrees about the y axis, a 1 m square textured 0..1
    ang = np.radians(60.0)
    ex = np.array([np.cos(ang), 0.0, np.sin(ang)])  # texture u direction on the plane
    ey = np.array([0.0, 1.0, 0.0])  # texture v direction
    o = np.array([0.0, 0.0, 2.0]) - 0.5 * ex - 0.5 * ey  # texture (0, 0)
    corners = np.stack([o, o + ex, o + ex + ey, o + ey])
    checker = ((np.add.outer(np.arange(8), np.arange(8)) % 2)[:, :, None] * np.ones(3)).astype(np.float32)
    quad = textured_quad(corners, np.repeat(np.repeat(checker, 16, 0), 16, 1))
    fx = fy = 150.0
    cx, cy = 99.5, 79.5
    pr = rasterize_pinhole([quad], np.eye(3), np.zeros(3), (fx, fy, cx, cy), (200, 160), ambient=1.0, diffuse=0.0, texture_filter="bilinear", return_uv=True)
    yy, xx = np.nonzero(pr.alpha > 0)
    assert xx.size > 3000
    # ray through the pixel centre, intersected with the plane: exact uv
    d = np.stack([(xx - cx) / fx, (yy - cy) / fy, np.ones_like(xx, dtype=float)], axis=1)
    n = np.cross(ex, ey)
    s = (o @ n) / (d @ n)
    p = d * s[:, None]
    uv_true = np.stack([(p - o) @ ex, (p - o) @ ey], axis=1)
    uv = pr.uv[yy, xx]
    np.testing.assert_allclose(uv, uv_true, atol=1e-9)
    np.testing.assert_allclose(pr.depth[yy, xx], p[:, 2], rtol=1e-6)
    # affine (screen-space) interpolation would be off by far more than a texel here
    affine_err = np.abs(uv_true[:, 0] - (xx - xx.min()) / (xx.max() - xx.min())).max()
    assert affine_err > 0.05
    # texel colour = checker cell of the true uv (away from cell edges)
    cell = np.floor(uv_true * 8).astype(int)
    frac = uv_true * 8 - cell
    inner = np.all((frac > 0.1) & (frac < 0.9), axis=1)
    expect = (cell[:, 0] + cell[:, 1]) % 2
    got = pr.rgba[yy, xx, 1]
    assert inner.sum() > 1000
    np.testing.assert_allclose(got[inner], expect[inner], atol=1e-5)


def test_mesh_id_matches_ray_triangle_visibility():
    rng = np.random.default_rng(5)
    meshes = []
    for k in range(5):
        z = 1.0 + 0.3 * k
        x0, y0 = rng.uniform(-0.5, 0.2, 2) * z
        meshes.append(_quad(z, x0, x0 + 0.4 * z, y0, y0 + 0.3 * z, (0.2 * k, 0.5, 0.5), f"q{k}"))
    r = render(meshes, PINHOLE, supersample=1, **_unlit())
    W, H = PINHOLE.image_size
    ys, xs = np.mgrid[0:H, 0:W]
    ray = PINHOLE.unproject(np.stack([xs, ys], -1).astype(float))
    expect = np.full((H, W), -1)
    best = np.full((H, W), np.inf)
    for k, m in enumerate(meshes):
        z = m.vertices[0, 2]
        p = ray * z  # intersection with plane Z = z
        lo, hi = m.vertices.min(axis=0), m.vertices.max(axis=0)
        inside = (p[..., 0] >= lo[0]) & (p[..., 0] <= hi[0]) & (p[..., 1] >= lo[1]) & (p[..., 1] <= hi[1])
        take = inside & (z < best)
        expect[take] = k
        best[take] = z
    # pixel centres exactly on an outline may go either way; everything else must agree
    disagree = r.mesh_id != expect
    assert disagree.mean() < 0.002
    np.testing.assert_allclose(r.depth[~disagree & (expect >= 0)], best[~disagree & (expect >= 0)], rtol=1e-6)
    assert np.all(np.isinf(r.depth[r.mesh_id == -1]))


def test_lambert_and_ambient():
    quad = _quad(1.0, -0.3, 0.3, -0.2, 0.2, (1.0, 1.0, 1.0), "white")  # outward normal -z (towards camera)
    for light, expect in (((0, 0, -1), 1.0), ((0, 0, 1), 0.3), ((1, 0, -1), 0.3 + 0.7 / np.sqrt(2))):
        r = render([quad], PINHOLE, light_dir_world=light, ambient=0.3, diffuse=0.7, supersample=1)
        assert r.colour[60, 80, 0] == pytest.approx(expect, abs=1e-5)


def test_near_plane_clipping_keeps_the_visible_part():
    # a floor-like quad running from behind the camera to z = 5 at y = 0.5 (below the camera)
    c = np.array([[-1.0, 0.5, -2.0], [1.0, 0.5, -2.0], [1.0, 0.5, 5.0], [-1.0, 0.5, 5.0]])
    r = render([textured_quad(c, solid_texture((1, 1, 1)))], PINHOLE, supersample=1, **_unlit())
    # rows below the horizon (y > cy) see the floor; rows above do not
    assert np.all(r.mesh_id[70:, 75:85] == 0)
    assert np.all(r.mesh_id[:59, :] == -1)
    y = 100
    z_expect = 0.5 / ((y - 59.5) / 100.0)
    assert r.depth[y, 80] == pytest.approx(z_expect, rel=1e-5)


def test_backface_culling_and_two_sided_lighting():
    quad = _quad(1.0, -0.3, 0.3, -0.2, 0.2, (1.0, 1.0, 1.0), "w")
    flipped = Mesh(quad.vertices, quad.faces[:, ::-1], quad.uv[:, ::-1], quad.texture, "back")
    r = render([flipped], PINHOLE, supersample=1, **_unlit())
    assert r.colour[60, 80, 0] == pytest.approx(1.0)  # lit from the viewer's side
    r = render([flipped], PINHOLE, supersample=1, cull_backfaces=True, **_unlit())
    assert np.all(r.mesh_id == -1)


@pytest.mark.parametrize("edge_x", [0.2345, -0.3, 0.45])
def test_lens_distortion_edge_positions_match_camera_project(edge_x):
    """Under distortion, a straight 3D edge lands where Camera.project puts it, to 0.03 px."""
    cam = DISTORTED
    tex = np.zeros((8, 1024, 3), np.float32)
    tex[:, :512] = 1.0
    half = 1.5
    corners = np.array([[edge_x - half, -1.2, 1], [edge_x + half, -1.2, 1], [edge_x + half, 1.2, 1], [edge_x - half, 1.2, 1]])
    r = render([textured_quad(corners, tex)], cam, supersample=3, **_unlit())
    Y = np.linspace(-1.2, 1.2, 40001)
    curve = cam.project(np.stack([np.full_like(Y, edge_x), Y, np.ones_like(Y)], 1))
    errs, bend = [], []
    for y in range(10, 230):
        row = r.colour[y, :, 1].astype(np.float64)
        mixed = np.flatnonzero((row > 1e-6) & (row < 1 - 1e-6))
        if mixed.size == 0:
            continue
        a, b = mixed[0] - 2, mixed[-1] + 3
        x_edge = (a - 0.5) + row[a:b].sum()  # white fraction integrated from a pure-white pixel
        truth = np.interp(y, curve[:, 1], curve[:, 0])
        errs.append(x_edge - truth)
        bend.append(truth)
    errs = np.asarray(errs)
    assert errs.size > 200
    assert np.abs(errs).max() < 0.03
    # the distortion really moves the edge (by pixels) away from where a pinhole would put it
    assert np.max(np.abs(np.asarray(bend) - (cam.intrinsics[0] * edge_x + cam.intrinsics[2]))) > 1.0


def test_render_is_deterministic_and_validates_input():
    quad = _quad(1.0, -0.3, 0.3, -0.2, 0.2, (0.3, 0.6, 0.9), "q")
    a = render([quad], DISTORTED)
    b = render([quad], DISTORTED)
    assert a.image.tobytes() == b.image.tobytes() and a.depth.tobytes() == b.depth.tobytes()
    assert a.image.dtype == np.uint8 and a.image.shape == (240, 320, 3)
    assert a.depth.dtype == np.float32 and a.mesh_id.dtype == np.int16
    with pytest.raises(InputError):
        render([quad], DISTORTED, shading="phong")
    with pytest.raises(InputError):
        render(["not a mesh"], DISTORTED)
    with pytest.raises(ShapeError):
        render([quad], DISTORTED, background_image=np.zeros((10, 10, 3), np.uint8))
    with pytest.raises(InputError):
        render([quad], DISTORTED, supersample=0)


def test_background_image_is_composited_with_coverage():
    bg = np.full((240, 320, 3), 200, np.uint8)
    quad = _quad(1.0, -0.3, 0.3, -0.2, 0.2, (0.0, 0.0, 0.0), "black")
    r = render([quad], DISTORTED, background_image=bg, **{k: v for k, v in _unlit().items() if k != "background_bgr"})
    assert np.all(r.image[r.alpha == 0] == 200)
    assert np.all(r.image[r.alpha == 1] == 0)
    part = (r.alpha > 0.2) & (r.alpha < 0.8)
    assert part.any()
    np.testing.assert_allclose(r.colour[part][:, 0], (1 - r.alpha[part]) * 200 / 255, atol=1e-5)


def _sphere(n_lat: int, n_lon: int, radius: float, tex: np.ndarray) -> Mesh:
    th = np.linspace(0, np.pi, n_lat + 1)
    ph = np.linspace(0, 2 * np.pi, n_lon + 1)
    T, P = np.meshgrid(th, ph, indexing="ij")
    v = np.stack([np.sin(T) * np.cos(P), np.cos(T), np.sin(T) * np.sin(P)], -1).reshape(-1, 3) * radius
    idx = np.arange((n_lat + 1) * (n_lon + 1)).reshape(n_lat + 1, n_lon + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    f = np.concatenate([np.stack([a, d, c], 1), np.stack([a, c, b], 1)])
    uv = np.stack([P / (2 * np.pi), T / np.pi], -1).reshape(-1, 2)
    return Mesh(v, f, uv[f], tex, "sphere")


def test_closed_mesh_renders_same_with_and_without_culling():
    tex = np.random.default_rng(1).random((64, 64, 3)).astype(np.float32)
    m = _sphere(12, 24, 0.3, tex).transformed(np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 1.5], [0, 0, 0, 1.0]]))
    a = render([m], PINHOLE, supersample=2)
    b = render([m], PINHOLE, supersample=2, cull_backfaces=True)
    assert np.array_equal(a.image, b.image)
    assert (a.mesh_id == 0).mean() > 0.05


@pytest.mark.parametrize("camera", [PINHOLE, DISTORTED], ids=["pinhole", "distorted"])
def test_render_equals_full_frame_remap_of_the_pinhole_render(camera):
    """render() only resamples the window around the meshes; the result must equal resampling it all."""
    import cv2

    from calibration.rotation import rodrigues_to_matrix
    from markerless.synthetic.lens import lens_plan

    tex = np.random.default_rng(3).random((32, 32, 3)).astype(np.float32)
    m = _sphere(10, 20, 0.1, tex).transformed(np.array([[1, 0, 0, 0.25], [0, 1, 0, -0.1], [0, 0, 1, 1.2], [0, 0, 0, 1.0]]))
    S = 3
    r = render([m], camera, supersample=S, background_bgr=(10, 20, 30))
    plan = lens_plan(camera, S)
    pr = rasterize_pinhole([m], rodrigues_to_matrix(camera.rt_cam_world[:3]), camera.rt_cam_world[3:], plan.pinhole,
                           plan.pinhole_size, light_dir_cam=rodrigues_to_matrix(camera.rt_cam_world[:3]) @ np.array([0.3, 1.0, 0.45]))
    W, H = camera.image_size
    if plan.direct:
        sub = pr.rgba
    else:
        sub = cv2.remap(pr.rgba, plan.map_x, plan.map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    full = sub.reshape(H, S, W, S, 4).mean(axis=(1, 3))
    assert 0.005 < (full[:, :, 3] > 0).mean() < 0.5  # a small object: the window matters
    np.testing.assert_allclose(r.alpha, full[:, :, 3], atol=1e-6)
    expect = full[:, :, :3] + (1 - full[:, :, 3:]) * np.array([10, 20, 30], np.float32) / 255
    np.testing.assert_allclose(r.colour, expect, atol=1e-5)
    assert (r.mesh_id == 0).sum() > 0 and np.all(np.isfinite(r.depth[r.mesh_id == 0]))
