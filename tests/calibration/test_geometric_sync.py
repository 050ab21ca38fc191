"""Frame offsets from a rig: the lags at which the cameras' motion agrees in 3D."""

from __future__ import annotations

import math

import numpy as np
import pytest

from calibration import simulate as sim
from calibration.geometric_sync import triangulation_lags
from calibration.rig import Rig
from capture.errors import InputError

TRUE = {"cam0": 0, "cam1": 7, "cam2": -12, "cam3": 20}


def _circling(n=240, fps=30.0):
    """A point walking a 1 m circle at 1.2 m/s (a lap in 5.2 s) with a 3 cm bob at each step:
    every camera of a ring sees the same motion a quarter lap after its neighbour."""
    t = np.arange(n) / fps
    a = 1.2 * t / 1.0
    return np.stack([np.sin(a), 1.0 + 0.03 * np.sin(2 * math.pi * 1.8 * t), np.cos(a)], axis=1)


def _centroids(rig, X, offsets, noise_px, seed):
    """Projections of X with each camera's video starting ``offset`` frames late (NaN-padded)."""
    rng = np.random.default_rng(seed)
    out = {}
    for cam in rig:
        q = cam.project_world(X) + rng.normal(0.0, noise_px, (len(X), 2))
        k = offsets[cam.name]
        pad = np.full((abs(k), 2), np.nan)
        out[cam.name] = np.concatenate([pad, q])[: len(q)] if k > 0 else np.concatenate([q[-k:], pad]) if k else q
    return out


@pytest.fixture(scope="module")
def ring():
    return Rig(tuple(sim.ring_rig(4, radius_m=3.0, model="opencv5")))


def test_offsets_of_a_subject_circling_inside_the_ring(ring):
    """The scene motion energy cannot settle (each camera sees its neighbour's motion a quarter
    lap later) gives the rig's lags to the frame, with a clear margin."""
    got = triangulation_lags(ring, _centroids(ring, _circling(), TRUE, 1.0, 1), "cam0", 40)
    assert {c: g["offset"] for c, g in got.items()} == {c: v for c, v in TRUE.items() if c != "cam0"}
    assert all(g["margin"] > 2.0 for g in got.values()), got
    assert all(g["cost_m"] < 0.05 for g in got.values()), got


def test_no_motion_settles_nothing(ring):
    """A subject standing still: every lag triangulates the same, so no margin."""
    X = np.repeat(_circling()[:1], 240, axis=0)
    got = triangulation_lags(ring, _centroids(ring, X, TRUE, 1.0, 2), "cam0", 40)
    assert all(g["margin"] < 1.2 for g in got.values()), got


def test_needs_three_cameras_and_a_rig_that_has_them(ring):
    two = _centroids(ring, _circling(), TRUE, 0.5, 3)
    assert triangulation_lags(ring, {c: two[c] for c in ("cam0", "cam1")}, "cam0", 40) == {}
    assert triangulation_lags(ring, {c: v[:15] for c, v in two.items()}, "cam0", 40) == {}  # < 20 samples
    short = triangulation_lags(ring, {c: v[:60] for c, v in two.items()}, "cam0", 40)  # the search narrows to +-20
    assert {c: g["offset"] for c, g in short.items()} == {"cam1": 7, "cam2": -12, "cam3": 20}
    with pytest.raises(InputError, match="no camera 'cam9'"):
        triangulation_lags(ring, {**two, "cam9": two["cam0"]}, "cam0", 40)
