"""Sensor noise and motion blur."""

from __future__ import annotations

import numpy as np
import pytest

from capture.errors import InputError, ShapeError
from markerless.synthetic.noise import add_sensor_noise, directional_blur, motion_blur


def test_sensor_noise_statistics_seeding_and_clipping():
    img = np.full((200, 200, 3), 128, np.uint8)
    a = add_sensor_noise(img, 4.0, 1)
    b = add_sensor_noise(img, 4.0, np.random.default_rng(1))
    c = add_sensor_noise(img, 4.0, 2)
    assert a.dtype == np.uint8 and a.shape == img.shape
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    d = a.astype(float) - 128
    assert abs(d.mean()) < 0.1 and d.std() == pytest.approx(4.0, rel=0.03)
    dark = add_sensor_noise(np.zeros((50, 50), np.uint8), 10.0, 0)
    assert dark.min() == 0 and dark.max() > 0  # clipped, not wrapped
    assert np.array_equal(add_sensor_noise(img, 0.0, 0), img)
    with pytest.raises(ShapeError):
        add_sensor_noise(img.astype(np.float32), 1.0, 0)
    with pytest.raises(InputError):
        add_sensor_noise(img, -1.0, 0)
    with pytest.raises(InputError):
        add_sensor_noise(img, 1.0, None)


def test_motion_blur_is_the_mean_of_the_sub_frames():
    frames = [np.full((4, 4, 3), v, np.uint8) for v in (0, 100, 200)]
    assert np.all(motion_blur(frames) == 100)
    f32 = [np.full((4, 4, 3), v, np.float32) for v in (0.0, 0.5)]
    assert np.all(motion_blur(f32) == 64)  # 0.25 * 255 = 63.75 -> 64
    with pytest.raises(InputError):
        motion_blur([])
    with pytest.raises(ShapeError):
        motion_blur([np.zeros((4, 4, 3)), np.zeros((5, 4, 3))])


def test_directional_blur_smears_along_the_direction_only():
    img = np.zeros((41, 41), np.uint8)
    img[20, 20] = 255
    h = directional_blur(img, 9, 0.0).astype(float)
    assert h[20].sum() == pytest.approx(255, rel=0.05)  # along x, mass conserved in the row
    assert np.count_nonzero(h[20]) >= 8 and np.count_nonzero(h[:, 20]) <= 2
    v = directional_blur(img, 9, np.pi / 2).astype(float)
    assert np.count_nonzero(v[:, 20]) >= 8 and np.count_nonzero(v[20]) <= 2
    assert np.array_equal(directional_blur(img, 0.5, 0.0), img)
