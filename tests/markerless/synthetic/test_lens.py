"""The lens plan: the remap maps send every output sub-pixel to its ray's pinhole position."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.camera import Camera
from capture.errors import InputError
from markerless.synthetic.lens import lens_plan, subpixel_offsets


def test_subpixel_offsets_are_centred_in_the_pixel():
    np.testing.assert_allclose(subpixel_offsets(1), [0.0])
    np.testing.assert_allclose(subpixel_offsets(3), [-1 / 3, 0, 1 / 3])
    np.testing.assert_allclose(subpixel_offsets(4), [-0.375, -0.125, 0.125, 0.375])


def test_pinhole_camera_renders_the_subpixel_grid_directly():
    cam = Camera("p", (64, 48), "pinhole", [50.0, 51.0, 31.5, 23.5])
    plan = lens_plan(cam, 3)
    assert plan.direct and plan.pinhole_size == (192, 144)
    # pinhole pixel i is output sub-pixel (i + 0.5) / 3 - 0.5
    fx, fy, cx, cy = plan.pinhole
    x_sub = (np.arange(192) + 0.5) / 3 - 0.5
    xn = (x_sub - 31.5) / 50.0
    np.testing.assert_allclose(fx * xn + cx, np.arange(192), atol=1e-9)
    zero_dist = Camera("z", (64, 48), "opencv5", [50.0, 51.0, 31.5, 23.5, 0, 0, 0, 0, 0])
    assert lens_plan(zero_dist, 3).direct


def test_distorted_maps_follow_project():
    cam = Camera("d", (80, 60), "opencv8", [60.0, 60.5, 40.2, 29.7, -0.09, 0.02, 5e-4, -3e-4, 0.003, 0.01, 0.0, 0.0])
    S = 2
    plan = lens_plan(cam, S)
    assert not plan.direct
    fx, fy, cx, cy = plan.pinhole
    Wp, Hp = plan.pinhole_size
    assert plan.map_x.shape == (60 * S, 80 * S)
    # every map entry lies inside the pinhole image with room for bilinear sampling
    assert plan.map_x.min() >= 1 and plan.map_x.max() <= Wp - 2
    assert plan.map_y.min() >= 1 and plan.map_y.max() <= Hp - 2
    # a map entry, taken back to a ray and projected through the lens, is the sub-pixel itself
    off = subpixel_offsets(S)
    rng = np.random.default_rng(0)
    iy, ix = rng.integers(0, 60 * S, 200), rng.integers(0, 80 * S, 200)
    ray = np.stack([(plan.map_x[iy, ix] - cx) / fx, (plan.map_y[iy, ix] - cy) / fy, np.ones(200)], 1)
    q = cam.project(ray)
    expect = np.stack([ix // S + off[ix % S], iy // S + off[iy % S]], 1)
    np.testing.assert_allclose(q, expect, atol=2e-4)  # float32 map storage
    # pixel-centre maps likewise
    q = cam.project(np.stack([(plan.centre_x - cx) / fx, (plan.centre_y - cy) / fy, np.ones((60, 80))], -1))
    gy, gx = np.mgrid[0:60, 0:80]
    np.testing.assert_allclose(q, np.stack([gx, gy], -1), atol=2e-4)
    assert lens_plan(cam, S) is plan  # cached


def test_plan_rejects_bad_supersample():
    cam = Camera("p", (64, 48), "pinhole", [50.0, 51.0, 31.5, 23.5])
    with pytest.raises(InputError):
        lens_plan(cam, 0)
    with pytest.raises(InputError):
        lens_plan(cam, 1.5)
