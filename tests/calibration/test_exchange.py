"""mrcal .cameramodel and OpenCV FileStorage YAML: round trips, foreign files, errors."""

from __future__ import annotations

import cv2
import mrcal
import numpy as np
import pytest

from capture.errors import FileFormatError, InputError
from calibration.camera import LENS_MODELS, Camera
from calibration.exchange import (
    read_cameramodel,
    read_opencv_yaml,
    write_cameramodel,
    write_cameramodels,
    write_opencv_yaml,
)
from calibration.rig import Rig

MODELS = list(LENS_MODELS)


def make_camera(model, i=0, info=None, name=None):
    rng = np.random.default_rng(40 + i)
    D = LENS_MODELS[model]
    k = np.r_[rng.uniform(500, 1500, 2), rng.uniform(300, 700, 2), rng.normal(scale=0.05, size=D)]
    rt = np.r_[rng.normal(size=3), rng.normal(scale=3, size=3)]
    return Camera(name or f"cam{i}", (1280, 720 + i), model, k, rt, info or {})


def make_rig(n=12):
    cams = [make_camera(MODELS[i % 5], i, {"rms_px": 0.1 + i / 97, "views": [i, i + 1]} if i % 4 == 0 else None) for i in range(n)]
    return Rig(tuple(cams), {"calibration": {"rms_px": 0.27, "note": "a \"quoted\" word"}})


def assert_camera_close(a: Camera, b: Camera, tol=1e-12):
    assert (a.name, a.model, a.image_size) == (b.name, b.model, b.image_size)
    np.testing.assert_allclose(b.intrinsics, a.intrinsics, rtol=tol, atol=0)
    np.testing.assert_allclose(b.rt_cam_world, a.rt_cam_world, rtol=tol, atol=tol)
    assert dict(a.info) == dict(b.info)


# -- mrcal ------------------------------------------------------------------------------------


@pytest.mark.parametrize("model", MODELS)
def test_cameramodel_round_trip(tmp_path, model):
    cam = make_camera(model, 3, {"rms_px": 0.31})
    path = write_cameramodel(tmp_path / "x.cameramodel", cam)
    back = read_cameramodel(path)
    assert_camera_close(cam, back)
    assert back == cam  # in fact exact
    # mrcal itself reads the file as the same camera
    m = mrcal.cameramodel(str(path))
    lensmodel, k = m.intrinsics()
    assert lensmodel == ("LENSMODEL_PINHOLE" if model == "pinhole" else f"LENSMODEL_OPENCV{LENS_MODELS[model]}")
    np.testing.assert_array_equal(k, cam.intrinsics)
    np.testing.assert_array_equal(m.rt_cam_ref(), cam.rt_cam_world)
    np.testing.assert_array_equal(m.imagersize(), cam.image_size)
    # and projects the same: mrcal's reference frame is our world
    rng = np.random.default_rng(1)
    pc = np.c_[rng.uniform(-0.3, 0.3, (20, 2)), np.ones(20)] * rng.uniform(1, 5, (20, 1))
    pw = mrcal.transform_point_rt(mrcal.invert_rt(m.rt_cam_ref()), pc)
    np.testing.assert_allclose(cam.project_world(pw), mrcal.project(mrcal.transform_point_rt(m.rt_cam_ref(), pw), *m.intrinsics()), atol=1e-9)
    # the name comes from the file unless given
    assert read_cameramodel(path, name="left").name == "left"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.cameramodel"]


def test_reads_models_written_by_mrcal(tmp_path):
    k = np.array([901.5, 902.25, 640.125, 360.5, -0.25, 0.0625, 0.001, -0.002, 0.0])
    m = mrcal.cameramodel(intrinsics=("LENSMODEL_OPENCV5", k), imagersize=(1280, 720), rt_cam_ref=np.array([0.1, 0.2, 0.3, 1.0, 2.0, 3.0]))
    m.write(str(tmp_path / "left.cameramodel"))
    cam = read_cameramodel(tmp_path / "left.cameramodel")
    assert cam.name == "left" and cam.model == "opencv5" and cam.image_size == (1280, 720)
    np.testing.assert_array_equal(cam.intrinsics, k)  # these values are exact in 10 digits
    np.testing.assert_array_equal(cam.rt_cam_world, [0.1, 0.2, 0.3, 1.0, 2.0, 3.0])
    # a model mrcal has but we do not
    s = mrcal.cameramodel(intrinsics=("LENSMODEL_STEREOGRAPHIC", np.array([500.0, 500.0, 320.0, 240.0])), imagersize=(640, 480))
    s.write(str(tmp_path / "stereo.cameramodel"))
    with pytest.raises(FileFormatError, match="lensmodel.*LENSMODEL_STEREOGRAPHIC") as ei:
        read_cameramodel(tmp_path / "stereo.cameramodel")
    assert ei.value.field == "lensmodel" and "stereo.cameramodel" in str(ei.value)


def test_cameramodel_errors(tmp_path):
    with pytest.raises(FileFormatError, match="not found"):
        read_cameramodel(tmp_path / "none.cameramodel")
    bad = tmp_path / "bad.cameramodel"
    bad.write_text("{ 'lensmodel': 'LENSMODEL_OPENCV4', 'intrinsics': [1, 2, ")
    with pytest.raises(FileFormatError, match="bad.cameramodel.*not a valid mrcal"):
        read_cameramodel(bad)
    good = write_cameramodel(tmp_path / "g.cameramodel", make_camera("opencv8"))
    text = good.read_text()
    cut = tmp_path / "cut.cameramodel"
    cut.write_text(text[: len(text) // 2])
    with pytest.raises(FileFormatError):
        read_cameramodel(cut)


def test_write_cameramodels_for_a_rig(tmp_path):
    rig = make_rig(4)
    paths = write_cameramodels(tmp_path / "models", rig)
    assert [p.name for p in paths] == [f"cam{i}.cameramodel" for i in range(4)]
    assert tuple(read_cameramodel(p) for p in paths) == rig.cameras
    with pytest.raises(InputError, match="file name"):
        write_cameramodels(tmp_path, Rig((make_camera("pinhole", name="a/b"),)))


# -- OpenCV YAML ------------------------------------------------------------------------------


def test_opencv_yaml_round_trip(tmp_path):
    rig = make_rig(12)
    path = write_opencv_yaml(tmp_path / "rig.yaml", rig)
    back = read_opencv_yaml(path)
    assert back.names == tuple(f"cam{i}" for i in range(12))
    for a, b in zip(rig, back):
        assert_camera_close(a, b, 1e-12)
    assert back == rig  # doubles are written with 17 digits: exact
    assert dict(back.info) == dict(rig.info)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rig.yaml"]


def test_opencv_yaml_layout_is_plain_opencv(tmp_path):
    """The documented layout, read with nothing but cv2.FileStorage."""
    rig = make_rig(3)
    path = write_opencv_yaml(tmp_path / "rig.yml", rig)
    assert path.read_text().startswith("%YAML:1.0")
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    assert fs.getNode("format").string() == "markerless.rig" and fs.getNode("camera_count").real() == 3
    cams = fs.getNode("cameras")
    assert cams.isSeq() and cams.size() == 3
    for i, cam in enumerate(rig):
        n = cams.at(i)
        assert n.getNode("name").string() == cam.name
        assert n.getNode("model").string() == cam.model
        assert (n.getNode("image_width").real(), n.getNode("image_height").real()) == cam.image_size
        np.testing.assert_array_equal(n.getNode("camera_matrix").mat(), cam.K)
        d = n.getNode("distortion_coefficients").mat()
        assert d.shape == (1, max(cam.n_dist, 4))
        np.testing.assert_array_equal(d[0, : cam.n_dist], cam.dist)
        np.testing.assert_array_equal(n.getNode("rvec").mat()[:, 0], cam.rt_cam_world[:3])
        np.testing.assert_array_equal(n.getNode("tvec").mat()[:, 0], cam.rt_cam_world[3:])
        # usable as-is by OpenCV
        pw = np.array([[0.1, 0.2, 0.0]]) + cam.center_world + 3 * cam.R_cam_world[2]
        q, _ = cv2.projectPoints(pw, n.getNode("rvec").mat(), n.getNode("tvec").mat(), n.getNode("camera_matrix").mat(), d)
        np.testing.assert_allclose(q[0, 0], cam.project_world(pw)[0], atol=1e-6)
    fs.release()


def test_reads_single_camera_opencv_calibration_file(tmp_path):
    """The shape OpenCV's calibration sample writes (no 'cameras', no model)."""
    path = tmp_path / "logitech.yml"
    K = np.array([[700.5, 0, 320.25], [0, 701.0, 239.75], [0, 0, 1.0]])
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.write("camera_matrix", K)
    fs.write("distortion_coefficients", np.array([[0.1, -0.2, 0.001, 0.002, 0.05]]))
    fs.write("avg_reprojection_error", 0.3)
    fs.release()
    rig = read_opencv_yaml(path)
    assert len(rig) == 1
    cam = rig[0]
    assert cam.name == "logitech" and cam.model == "opencv5" and cam.image_size == (640, 480)
    np.testing.assert_array_equal(cam.K, K)
    np.testing.assert_array_equal(cam.rt_cam_world, np.zeros(6))
    # 14 terms with zero tilt -> opencv12; 8 -> opencv8
    for dist, model in [(np.r_[np.full(12, 0.01), 0, 0], "opencv12"), (np.full(8, 0.01), "opencv8"), (np.full(4, 0.01), "opencv4")]:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
        fs.write("image_width", 640)
        fs.write("image_height", 480)
        fs.write("camera_matrix", K)
        fs.write("distortion_coefficients", dist.reshape(-1, 1))
        fs.release()
        assert read_opencv_yaml(path)[0].model == model


def test_opencv_yaml_names(tmp_path):
    names = ["0", "cam 1", "left:top", "ü", "null", "x\"y", ""]
    cams = tuple(make_camera("opencv4", i, name=n) for i, n in enumerate(names[:-1]))
    back = read_opencv_yaml(write_opencv_yaml(tmp_path / "n.yaml", Rig(cams)))
    assert back.names == tuple(names[:-1])
    with pytest.raises(InputError, match="quotes"):
        write_opencv_yaml(tmp_path / "q.yaml", Rig((make_camera("opencv4", name='"cam"'),)))


def _rewrite(src, dst, old, new):
    text = src.read_text()
    assert old in text, old
    dst.write_text(text.replace(old, new, 1))
    return dst


def test_opencv_yaml_errors(tmp_path):
    rig = make_rig(3)
    path = write_opencv_yaml(tmp_path / "rig.yaml", rig)
    text = path.read_text()
    with pytest.raises(FileFormatError, match="not found"):
        read_opencv_yaml(tmp_path / "none.yaml")
    # truncation anywhere inside the camera list is detected
    start = text.index("cameras:")
    for frac in np.linspace(0.05, 0.97, 15):
        cut = tmp_path / "cut.yaml"
        cut.write_text(text[: start + int(frac * (len(text) - start))])
        with pytest.raises(FileFormatError):
            read_opencv_yaml(cut)
    garbage = tmp_path / "g.yaml"
    garbage.write_text("%YAML:1.0\n---\ncameras: [ {{ ]]\n")
    with pytest.raises(FileFormatError, match="g.yaml"):
        read_opencv_yaml(garbage)
    cases = [
        ("      name: cam1\n", "", "cameras[1].name"),
        ("image_height: 721", "image_height: 0", "cameras[1].image_height"),
        ("model: opencv4", "model: opencv7", "cameras[1].model"),
        ("camera_count: 3", "camera_count: 4", "cameras"),
        ("version: 1", "version: 3", "version"),
        ("name: cam2", "name: cam0", "cameras[2].name"),
    ]
    for old, new, field in cases:
        p = _rewrite(path, tmp_path / "e.yaml", old, new)
        with pytest.raises(FileFormatError) as ei:
            read_opencv_yaml(p)
        assert ei.value.field == field, (old, str(ei.value))
        assert "e.yaml" in str(ei.value)
    # skewed camera matrix, wrong number of distortion terms for the model
    c1 = text.index("name: cam1")
    k_at = text.index("camera_matrix", c1)
    data_at = text.index("data: [", k_at) + len("data: [")
    comma = text.index(",", data_at)
    skew = text[:comma] + ", 3.0" + text[text.index(",", comma + 1):]
    (tmp_path / "s.yaml").write_text(skew)
    with pytest.raises(FileFormatError, match="skew") as ei:
        read_opencv_yaml(tmp_path / "s.yaml")
    assert ei.value.field == "cameras[1].camera_matrix"
    d_at = text.index("distortion_coefficients", text.index("name: cam2"))  # cam2 is opencv5
    cols_at = text.index("cols: 5", d_at)
    data2 = text.index("data: [", cols_at) + len("data: [")
    shorter = text[:cols_at] + "cols: 4" + text[cols_at + 7 : data2] + text[text.index(",", data2) + 1 :]
    (tmp_path / "d.yaml").write_text(shorter)
    with pytest.raises(FileFormatError, match="5 distortion terms") as ei:
        read_opencv_yaml(tmp_path / "d.yaml")
    assert ei.value.field == "cameras[2].distortion_coefficients"
