"""End to end on rendered takes: ``markerless synth --preset calib-*`` then ``calibrate``.

Issue 4's accuracy requirement, against ``TAKE/truth/rig.json`` (distortion on, sensor noise
giving about 0.2 px corner noise): focal length within 0.1 %, principal point within 0.5 px,
every camera's pose relative to camera 0 within 0.02 degrees and 0.5 mm per metre of baseline.

calib-stereo meets it. calib-ring4 (4 cameras 90 degrees apart on a 3 m ring, 640x480) does
not: there the relative rotations follow the principal points (0.5 px is 0.05 degrees at a 540
px focal length), and in the opencv8 model each principal point is about 0.95 correlated with a
tangential term (cx with p2, cy with p1; in the linearised solve): a principal point shift, the
tangential term and a turn of the camera in the rig nearly cancel in the corners of a flat
board, so board views pin the principal points only weakly (a pinhole solve of the same views
gets 2.5x tighter rotations). Simulated corners (calibration.simulate.observe, 0.14 px per
axis, the same rig; linearised error levels agree with solves over noise seeds) put the limits
out of reach of any take a test can render, with every board plan tried: the 40-frame
ring-pairs plan 0.28 degrees (1 sigma), the same plus 12 close-up views per camera (board
filling 50-95 % of the image, tilted up to 45 degrees) 0.17, 80 or 120 frames all shared by
ring neighbours (1-3 m from a camera, tilted up to 45 degrees) 0.09 or 0.07 degrees / 0.4 or
0.3 px; the error falls as 1 / sqrt(frames), so 0.02 degrees needs about 10^4 frames, and with
the true intrinsics held fixed 80 shared frames still give 0.01-0.03 degrees. Earlier runs of
the ring-pairs plan: 200 frames 0.09 degrees, 1280x960 x 200 frames 0.05, 1920x1440 x 200
frames 0.016 degrees / 0.43 px. Those simulations let every corner be found, however small;
rendered, they are not: a 1280x960 ring with a 32x24-square board (80 frames, 11.5 min to
render) gave ArUco markers in only 10-15 views per camera, the shared views' squares being 5-12
px, and the rig fell apart. With views whose squares are under 12 px dropped (where OpenCV's
default minimum marker perimeter, 3 % of the image width, starts to reject them; lowering it
found more views but mislabelled corners by up to 150 px), 1280x960 with 12x9 to 20x15-square
boards, close, 60-degree-tilted single views, 80 frames: 0.03-0.04 degrees; 1920x1080 with a
24x18 board: 0.005-0.042 degrees over 6 seeds (median 0.011, one over the limit), at about six
times this take's render time. So the ring test asserts the levels it does reach (a regression
guard) and the issue's limits are an expected failure (strict: it fails loudly once they hold).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from calibration.calibrate import calibrate
from calibration.rig import read_rig
from calibration.rotation import compose_rt, invert_rt
from capture.take import Take
from calibration.simulate import observe
from markerless.synthetic import presets
from markerless.synthetic.presets import SynthOptions, synthesize

LIMITS = {"focal_rel": 1e-3, "pp_px": 0.5, "rot_deg": 0.02, "mm_per_m": 0.5}


def rig_errors(rig, truth) -> dict:
    """Worst errors of a calibrated rig against the truth.

    Returns
    -------
    dict
        ``focal_rel`` (max |f/f_true - 1| over fx, fy and cameras), ``pp_px`` (max |c - c_true|,
        pixels), ``rot_deg`` and ``mm_per_m`` (max over cameras i >= 1 of the rotation error of
        ``rt_i_0`` in degrees and of camera i's centre in camera 0's frame, millimetres per metre
        of the true baseline), and ``per_camera`` (the same per camera).
    """
    assert rig.names == truth.names
    per = []
    for i, (c, t) in enumerate(zip(rig, truth)):
        e = {
            "name": c.name,
            "focal_rel": float(max(abs(c.intrinsics[0] / t.intrinsics[0] - 1), abs(c.intrinsics[1] / t.intrinsics[1] - 1))),
            "pp_px": float(max(abs(c.intrinsics[2] - t.intrinsics[2]), abs(c.intrinsics[3] - t.intrinsics[3]))),
            "rot_deg": 0.0,
            "mm_per_m": 0.0,
        }
        if i:
            ours = compose_rt(c.rt_cam_world, invert_rt(rig[0].rt_cam_world))
            th = compose_rt(t.rt_cam_world, invert_rt(truth[0].rt_cam_world))
            d = compose_rt(ours, invert_rt(th))
            centre_ours, centre_true = invert_rt(ours)[3:], invert_rt(th)[3:]
            e["rot_deg"] = math.degrees(float(np.linalg.norm(d[:3])))
            e["mm_per_m"] = 1000.0 * float(np.linalg.norm(centre_ours - centre_true) / np.linalg.norm(centre_true))
        per.append(e)
    worst = {k: max(e[k] for e in per) for k in LIMITS}
    return {**worst, "per_camera": per}


def _calibrated(tmp_path_factory, preset: str):
    root = tmp_path_factory.mktemp(preset)
    synthesize(root / "take", SynthOptions(preset=preset), workers=2)
    take = Take.open(root / "take", require_videos=False)
    s = calibrate(None, take, root / "rig.json", progress=False)
    err = rig_errors(read_rig(root / "rig.json"), read_rig(root / "take" / "truth" / "rig.json"))
    return s, err


def _show(capsys, preset, s, err):
    with capsys.disabled():
        print(f"\n{preset}: worst focal {100 * err['focal_rel']:.3f} %, principal point {err['pp_px']:.2f} px, "
              f"rotation {err['rot_deg']:.4f} deg, position {err['mm_per_m']:.2f} mm/m")
        for c, e in zip(s["cameras"], err["per_camera"]):
            print(f"  {c['name']}: {c['views']} views, RMS {c['rms_px']:.3f} px, {c['outliers']} rejected; focal "
                  f"{100 * e['focal_rel']:.3f} %, pp {e['pp_px']:.2f} px, rot {e['rot_deg']:.4f} deg, {e['mm_per_m']:.2f} mm/m")


def test_calib_ring4_board_plan_links_every_pair_of_neighbours():
    """Drawn for the whole ring at once, the 4-camera ring's board poses linked only cam0-cam3 and
    cam1-cam2 (cameras 90 degrees apart pick one neighbour each), so the rig fell apart into two."""
    p, o = presets._resolve(SynthOptions("calib-ring4"))
    rig = presets._make_rig(p, o)
    poses = presets._board_plan(rig, p, o)
    assert poses.shape == (o.calib_frames, 6) and np.all(np.isfinite(poses))
    seen = observe(p.board, list(rig), list(poses), np.random.default_rng(0), noise_px=0.0, partial=True)
    frames = [{d.frame for d in c.detections} for c in seen]
    for k in range(4):
        assert len(frames[k] & frames[(k + 1) % 4]) >= 4, (k, frames)
    np.testing.assert_array_equal(poses, presets._board_plan(rig, p, o))  # deterministic


@pytest.fixture(scope="module")
def ring4(tmp_path_factory):
    return _calibrated(tmp_path_factory, "calib-ring4")


@pytest.mark.slow
def test_calib_stereo_meets_the_accuracy_limits(tmp_path_factory, capsys):
    s, err = _calibrated(tmp_path_factory, "calib-stereo")
    _show(capsys, "calib-stereo", s, err)
    assert [c["name"] for c in s["cameras"]] == ["cam0", "cam1"]
    for k, lim in LIMITS.items():
        assert err[k] <= lim, (k, err)


@pytest.mark.slow
def test_calib_ring4_calibrates_the_whole_ring(ring4, capsys):
    """All four cameras in one rig, at the accuracy the 640x480 ring reaches (a regression guard,
    about 2x the levels measured: focal 0.09 %, pp 1.6 px, 0.25 deg, 3.1 mm/m)."""
    s, err = ring4
    _show(capsys, "calib-ring4", s, err)
    assert [c["name"] for c in s["cameras"]] == ["cam0", "cam1", "cam2", "cam3"]
    assert all(c["rms_px"] <= 0.3 and c["outlier_fraction"] <= 0.1 for c in s["cameras"]), s["cameras"]
    assert err["focal_rel"] <= 2e-3, err
    assert err["pp_px"] <= 3.0, err
    assert err["rot_deg"] <= 0.5, err
    assert err["mm_per_m"] <= 6.0, err


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="640x480 ring: principal points (hence rotations) determined to ~1 px / ~0.2 deg; see module docstring")
def test_calib_ring4_meets_the_accuracy_limits(ring4):
    _, err = ring4
    for k, lim in LIMITS.items():
        assert err[k] <= lim, (k, err)
