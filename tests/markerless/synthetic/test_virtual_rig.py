"""Virtual rigs: geometry (baseline, ring, look-at, Y up), realistic intrinsics, invertible lenses,
reproducibility."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.camera import LENS_MODELS
from calibration.rig import Rig
from capture.errors import InputError
from markerless.synthetic.virtual_rig import lens_is_invertible, look_at, ring_rig, stereo_rig
from calibration.rotation import rodrigues_to_matrix


def _hfov_deg(cam) -> float:
    W = cam.image_size[0]
    left = cam.unproject(np.array([-0.5, cam.intrinsics[3]]))
    right = cam.unproject(np.array([W - 0.5, cam.intrinsics[3]]))
    return float(np.degrees(np.arctan(-left[0]) + np.arctan(right[0])))


def test_look_at_points_the_optical_axis_and_keeps_world_up():
    c = np.array([1.0, 2.0, 3.0])
    target = np.array([0.0, 1.0, 0.0])
    rt = look_at(c, target)
    R = rodrigues_to_matrix(rt[:3])
    p = R @ target + rt[3:]
    assert p[0] == pytest.approx(0.0, abs=1e-12) and p[1] == pytest.approx(0.0, abs=1e-12) and p[2] > 0
    assert R[1] @ np.array([0.0, -1.0, 0.0]) > 0.9  # image +y is world down
    assert np.linalg.det(R) == pytest.approx(1.0)
    with pytest.raises(InputError):
        look_at(c, c)
    with pytest.raises(InputError):
        look_at([0, 0, 0], [0, 5, 0])


def test_stereo_rig_geometry_and_intrinsics():
    rig = stereo_rig(size=(640, 480), baseline_m=0.12, seed=3)
    assert isinstance(rig, Rig) and rig.names == ("cam0", "cam1")
    c0, c1 = rig[0].center_world, rig[1].center_world
    assert np.linalg.norm(c1 - c0) == pytest.approx(0.12, abs=1e-9)
    assert c1[0] > c0[0]  # cam1 to the right (+x of both cameras)
    for cam in rig:
        R = cam.R_cam_world
        assert R[1] @ np.array([0.0, -1.0, 0.0]) > 0.95  # world Y up, image +y down
        assert R[2] @ np.array([0.0, 0.0, -1.0]) > 0.95  # looking along world -Z
        assert cam.model == "opencv8" and cam.intrinsics.shape == (12,)
        assert 55 < _hfov_deg(cam) < 65
        assert abs(cam.intrinsics[0] / cam.intrinsics[1] - 1) < 0.003
        assert abs(cam.intrinsics[2] - 319.5) < 0.02 * 640 and abs(cam.intrinsics[3] - 239.5) < 0.02 * 480
        k1 = cam.intrinsics[4]
        assert -0.1 <= k1 <= 0.1
        assert lens_is_invertible(cam.image_size, cam.model, cam.intrinsics, margin_px=0.0, n=61)
    axes = [cam.R_cam_world[2] for cam in rig]
    assert np.degrees(np.arccos(np.clip(axes[0] @ axes[1], -1, 1))) < 1.5  # near-parallel pair


def test_stereo_rig_mixed_sizes_and_no_distortion():
    rig = stereo_rig(sizes=((640, 480), (320, 240)), distortion=False, model="opencv5", seed=1)
    assert rig[0].image_size == (640, 480) and rig[1].image_size == (320, 240)
    assert np.all(rig[0].intrinsics[4:] == 0) and rig[1].intrinsics.shape == (9,)


@pytest.mark.parametrize("model", list(LENS_MODELS))
def test_every_model_draws_an_invertible_lens(model):
    rig = ring_rig(3, radius_m=2.0, height_m=1.5, size=(160, 120), model=model, seed=7)
    for cam in rig:
        assert cam.intrinsics.shape == (4 + LENS_MODELS[model],)
        assert lens_is_invertible(cam.image_size, cam.model, cam.intrinsics, margin_px=0.0, n=41)


def test_ring_rig_looks_at_target_from_around():
    target = np.array([0.0, 1.0, 0.0])
    rig = ring_rig(4, radius_m=3.0, height_m=1.6, size=(320, 240), seed=2, target=target)
    assert len(rig) == 4
    az = []
    for cam in rig:
        c = cam.center_world
        assert np.hypot(c[0], c[2]) == pytest.approx(3.0, rel=0.035)
        assert c[1] == pytest.approx(1.6, rel=0.035)
        q = cam.project_world(target)
        # the target is near the image centre (up to the ~1 degree extra rotation)
        assert np.linalg.norm(q - np.array([159.5, 119.5])) < 15
        assert cam.R_cam_world[1] @ np.array([0.0, -1.0, 0.0]) > 0.95
        az.append(np.mod(np.round(np.degrees(np.arctan2(c[0], c[2])), 6), 360.0))
    np.testing.assert_allclose(np.sort(az), [0, 90, 180, 270], atol=0.5)


def test_rigs_are_reproducible_and_seed_dependent():
    a, b, c = ring_rig(4, seed=5), ring_rig(4, seed=5), ring_rig(4, seed=6)
    assert a == b
    assert a != c
    assert stereo_rig(seed=1) == stereo_rig(seed=1)


def test_rig_input_errors():
    with pytest.raises(InputError):
        ring_rig(1)
    with pytest.raises(InputError):
        ring_rig(4, radius_m=0)
    with pytest.raises(InputError):
        stereo_rig(size=(8, 8))
    with pytest.raises(InputError):
        stereo_rig(baseline_m=-1)
    with pytest.raises(InputError):
        ring_rig(3, model="fisheye")
