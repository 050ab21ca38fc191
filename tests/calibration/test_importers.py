"""Rigs from other systems: Qualisys .qca.txt, caliscope / anipose / Pose2Sim TOML, into Y up and metres."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from calibration.camera import Camera
from calibration.importers import (
    R_YUP_FROM_ZUP,
    compare_video_sizes,
    describe_rig,
    import_rig,
    reorient_rig,
    up_rotation,
)
from calibration.rig import Rig, write_rig
from calibration.rotation import matrix_to_rodrigues
from calibration.toml_rigs import model_for_distortion, read_rig_toml, write_rig_toml
from capture.errors import FileFormatError, InputError


def _look_at(name, centre, target, size=(640, 480), model="opencv5", f=500.0, dist=(0.05, -0.02, 0.001, -0.001, 0.003)):
    """A camera at ``centre`` (Y-up world) looking at ``target`` with its image upright."""
    z = np.asarray(target, float) - centre
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 1.0, 0.0])  # +X right when +Y is down in the image and world Y is up
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    rt = np.concatenate([matrix_to_rodrigues(R), -R @ centre])
    k = [f, f * 1.01, size[0] / 2 + 3, size[1] / 2 - 2, *dist][: 4 + {"pinhole": 0, "opencv4": 4, "opencv5": 5}[model]]
    return Camera(name, size, model, k, rt)


def _ring(n=4, radius=3.0, height=2.0):
    a = np.linspace(0, 2 * np.pi, n, endpoint=False) + 0.3
    return Rig(tuple(_look_at(f"cam{i}", np.array([radius * np.cos(t), height, radius * np.sin(t)]), [0.1, 0.9, -0.2])
                     for i, t in enumerate(a)))


def _points(n=50, seed=0):
    return np.random.default_rng(seed).uniform([-1, 0, -1], [1, 2, 1], (n, 3))


def _same_projections(a: Rig, b: Rig, atol=1e-8):
    p = _points()
    for ca, cb in zip(a, b):
        assert ca.name == cb.name and ca.image_size == cb.image_size
        np.testing.assert_allclose(ca.project_world(p), cb.project_world(p), atol=atol)


def test_toml_round_trip_z_up_millimetres(tmp_path):
    """Written as a Z-up file in mm (as anipose would hold it), read back with auto units: same cameras."""
    rig = _ring()
    path = write_rig_toml(tmp_path / "calibration.toml", rig, R_out_world=R_YUP_FROM_ZUP.T, scale=1000.0)
    back, rep = import_rig(path)
    assert rep["format"] == "anipose/pose2sim" and rep["units"] == "mm" and rep["up"] == "z"
    _same_projections(rig, back)
    # in the file itself the cameras stand 2000 mm high along Z
    raw, _ = read_rig_toml(path)
    assert all(abs(c.center_world[2] - 2000.0) < 1e-6 for c in raw)


@settings(max_examples=20, deadline=None)
@given(st.sampled_from(["x", "-x", "y", "-y", "z", "-z"]), st.sampled_from([1.0, 0.01, 0.001]))
def test_up_axis_and_units_undo_any_source_frame(up, scale):
    """A rig expressed in a world whose up axis is ``up`` (and another unit) comes back exactly."""
    rig = _ring(3)
    R = up_rotation(up)
    assert np.allclose(R @ R.T, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)
    e = np.eye(3)[{"x": 0, "y": 1, "z": 2}[up[-1]]] * (-1 if up.startswith("-") else 1)
    assert np.allclose(R @ e, [0, 1, 0])  # the source's up axis becomes +Y
    source = reorient_rig(rig, R.T, 1.0 / scale)
    back = reorient_rig(source, R, scale)
    _same_projections(rig, back)


def test_auto_up_finds_the_axis_the_cameras_agree_on(tmp_path):
    rig = _ring()
    for up in ("x", "-z", "y"):
        path = write_rig_toml(tmp_path / f"{up}.toml", rig, R_out_world=up_rotation(up).T)
        back, rep = import_rig(path, up="auto", units="m")
        assert rep["up"] == up
        _same_projections(rig, back)


def test_describe_rig_finds_where_the_cameras_look():
    rig = _ring()
    d = describe_rig(rig)
    np.testing.assert_allclose(d["volume_centre_m"], [0.1, 0.9, -0.2], atol=1e-3)
    assert all(c["axis_miss_m"] < 1e-3 and abs(c["height_m"] - 2.0) < 1e-6 for c in d["cameras"])
    assert not d["warnings"]
    # a camera turned away, one on its side: named in the warnings
    away = _look_at("away", np.array([3.0, 2.0, 0.0]), [6.0, 2.0, 0.0])
    side = Camera("side", (640, 480), "pinhole", [500, 500, 320, 240],
                  np.concatenate([matrix_to_rodrigues(np.array([[0, 1.0, 0], [-1.0, 0, 0], [0, 0, 1.0]]) @ rig[1].R_cam_world),
                                  rig[1].rt_cam_world[3:]]))
    d = describe_rig(Rig(rig.cameras + (away, side)))
    text = " ".join(d["warnings"])
    assert "'away' looks away" in text and "'side'" in text and "degrees from world up" in text


def _qca_text(cams, lefts=None):
    """A Qualisys calibration written from Z-up, mm cameras (the inverse of the documented reading)."""
    out = ["<?xml version='1.0' encoding='ASCII'?>", '<calibration type="regular">', "  <cameras>"]
    for i, c in enumerate(cams):
        left, top = (lefts or {}).get(c.name, (0, 0))
        w, h = c.image_size
        M = np.diag([1.0, -1.0, -1.0]) @ c.R_cam_world  # rows: the Qualisys camera's axes
        ctr = [float(v) for v in c.center_world]
        fx, fy, cx, cy, k1, k2, p1, p2, k3 = (float(v) for v in c.intrinsics)
        r = " ".join(f'r{a + 1}{b + 1}="{float(M[a, b])!r}"' for a in range(3) for b in range(3))
        out += [
            f'    <camera active="1" avg-residual="0.4" model="Miqus Video" serial="{c.name}">',
            f'      <fov_video left="{left}" top="{top}" right="{left + w - 1}" bottom="{top + h - 1}"/>',
            f'      <transform x="{ctr[0]!r}" y="{ctr[1]!r}" z="{ctr[2]!r}" {r}/>',
            f'      <intrinsic focalLengthU="{64 * fx!r}" focalLengthV="{64 * fy!r}" centerPointU="{64 * (cx + left)!r}" '
            f'centerPointV="{64 * (cy + top)!r}" radialDistortion1="{k1!r}" radialDistortion2="{k2!r}" '
            f'radialDistortion3="{k3!r}" tangentalDistortion1="{p1!r}" tangentalDistortion2="{p2!r}" skew="0"/>',
            "    </camera>",
        ]
    out.append('    <camera active="1" model="Miqus M3" serial="marker1"/>')
    return "\n".join(out + ["  </cameras>", "</calibration>"]) + "\n"


def test_qualisys_reading_recovers_the_cameras(tmp_path):
    """Cameras written the Qualisys way (Z up, mm, 1/64 px, a video window offset) read back exactly."""
    rig = _ring()
    source = reorient_rig(rig, R_YUP_FROM_ZUP.T, 1000.0)  # Z up, millimetres
    path = tmp_path / "Calib.qca.txt"
    path.write_text(_qca_text(source, lefts={"cam1": (8, 4)}))
    back, rep = import_rig(path)
    assert rep["format"] == "qualisys" and rep["up"] == "z" and rep["units"] == "mm"
    assert rep["skipped"] == [{"name": "marker1", "reason": "marker camera (model 'Miqus M3'), no video"}]
    assert back.names == rig.names and back["cam0"].info["avg_residual_mm"] == 0.4
    _same_projections(rig, back, atol=1e-6)


@pytest.mark.parametrize("mangle, needle", [
    (lambda s: s.replace('focalLengthU="', 'focalLengthX="', 1), "'focalLengthU'"),
    (lambda s: s.replace('r11="', 'r11="x', 1), "not a number"),
    (lambda s: s.replace('skew="0"', 'skew="0.5"', 1), "skew"),
    (lambda s: s[: len(s) // 2], "XML"),
    (lambda s: s.replace("<cameras>", "<kameras>").replace("</cameras>", "</kameras>"), "expected <calibration><cameras>"),
])
def test_qualisys_bad_files_name_the_problem(tmp_path, mangle, needle):
    path = tmp_path / "bad.qca.txt"
    path.write_text(mangle(_qca_text(reorient_rig(_ring(2), R_YUP_FROM_ZUP.T, 1000.0))))
    with pytest.raises(FileFormatError) as e:
        import_rig(path)
    assert needle in str(e.value) and str(path) in str(e.value)
    if needle == "'focalLengthU'":
        assert "serial 'cam0'" in str(e.value)


def test_toml_bad_input(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text('[cam_0]\nname = "a"\nsize = [640, 480]\nmatrix = [[500, 0, 320], [0, 500, 240], [0, 0, 1]]\n'
                 'distortions = [0, 0, 0, 0]\nrotation = [0, 0, 0]\ntranslation = [0, 0, 0]\nfisheye = true\n')
    with pytest.raises(FileFormatError, match="fisheye"):
        import_rig(p)
    p.write_text(p.read_text().replace("fisheye = true", "fisheye = false").replace("size = [640, 480]", "size = [640]"))
    with pytest.raises(FileFormatError, match=r"cam_0\.size"):
        import_rig(p)
    p.write_text("[metadata]\nadjusted = false\n")
    with pytest.raises(FileFormatError, match="no calibrated camera"):
        import_rig(p)
    p.write_text("this is = = not toml")
    with pytest.raises(FileFormatError, match="not a TOML file"):
        import_rig(p)
    with pytest.raises(InputError, match="up"):
        import_rig(p, up="w")
    assert [model_for_distortion(n) for n in (0, 1, 4, 5, 6, 8, 12)] == ["pinhole", "opencv4", "opencv4", "opencv5",
                                                                        "opencv8", "opencv8", "opencv12"]


def test_compare_video_sizes_reports_a_crop():
    rig = _ring(3)
    rep = compare_video_sizes(rig, {"cam0": (632, 480), "cam1": (640, 480)})
    assert [r["match"] for r in rep] == [False, True, False]
    assert rep[0]["note"] == "video 632x480 is 8 px narrower than the calibration's 640x480"
    assert rep[2]["note"] == "no video for this camera"


def test_cli_import_writes_rig_json_and_toml_and_refuses_bad_files(tmp_path):
    from click.testing import CliRunner

    from calibration.rig import read_rig
    from markerless.cli import cli

    rig = _ring()
    src = write_rig(tmp_path / "src.json", rig)
    r = CliRunner().invoke(cli, ["calibrate", "--import", str(src), "-o", str(tmp_path / "out.toml")])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(cli, ["calibrate", "--import", str(tmp_path / "out.toml"), "-o", str(tmp_path / "back.json")])
    assert r.exit_code == 0, r.output
    assert "world z up" in r.output and "cam3: 640x480 opencv5" in r.output
    _same_projections(rig, read_rig(tmp_path / "back.json"))
    assert read_rig(tmp_path / "back.json").info["imported"]["format"] == "anipose/pose2sim"
    bad = tmp_path / "bad.toml"
    bad.write_text("[cam_0]\nmatrix = 3\n")
    from markerless.cli import main

    with pytest.raises(SystemExit) as e:
        main(["calibrate", "--import", str(bad), "-o", str(tmp_path / "x.json")])
    assert e.value.code == 2 and not (tmp_path / "x.json").exists()
