"""Rig and rig.json: exact round trip, order, extra fields, and errors naming file and field."""

from __future__ import annotations

import copy
import json
import pickle

import numpy as np
import pytest

from capture.errors import CameraError, FileFormatError, InputError
from calibration.camera import LENS_MODELS, Camera
from calibration.rig import Rig, read_rig, write_rig

MODELS = list(LENS_MODELS)


def make_rig(n=12, seed=30) -> Rig:
    """n cameras on a ring with awkward float64 values (full-precision randoms, tiny and huge)."""
    rng = np.random.default_rng(seed)
    cams = []
    for i in range(n):
        model = MODELS[i % len(MODELS)]
        D = LENS_MODELS[model]
        k = np.r_[rng.uniform(500, 1500, 2), rng.uniform(300, 700, 2), rng.normal(scale=0.1, size=D)]
        if D:
            k[4] = 1e-300 * (i + 1) / 3  # subnormal-adjacent, must survive
        rt = np.r_[rng.normal(size=3), rng.normal(scale=3, size=3)]
        rt[5] = 1 / 3 + i * 1e-17
        info = {"rms_px": float(rng.uniform(0.1, 0.5)), "views": int(10 + i), "note": f"cam {i} ü"} if i % 3 == 0 else {}
        cams.append(Camera(f"cam{i}", (1280 + 2 * i, 720), model, k, rt, info))
    return Rig(tuple(cams), {"calibration": {"rms_px": 0.2314159265358979, "board": "chessboard:9x6:0.025"}})


def test_round_trip_is_exact_and_keeps_order(tmp_path):
    rig = make_rig()
    path = write_rig(tmp_path / "sub" / "rig.json", rig)
    assert path == tmp_path / "sub" / "rig.json"
    back = read_rig(path)
    assert back.names == tuple(f"cam{i}" for i in range(12))  # cam10 after cam9, not sorted
    assert back == rig
    for a, b in zip(rig, back):
        assert a.intrinsics.tobytes() == b.intrinsics.tobytes()  # bit-identical float64
        assert a.rt_cam_world.tobytes() == b.rt_cam_world.tobytes()
        assert a.model == b.model and a.image_size == b.image_size and dict(a.info) == dict(b.info)
    assert dict(back.info) == dict(rig.info)
    # the file has the documented shape
    doc = json.loads(path.read_text())
    assert (doc["format"], doc["version"], doc["units"]) == ("markerless.rig", 1, "m")
    c0 = doc["cameras"][0]
    assert list(c0)[:5] == ["name", "image_size", "model", "intrinsics", "rt_cam_world"]
    assert c0["rms_px"] == rig[0].info["rms_px"] and doc["calibration"] == rig.info["calibration"]
    # writing again over it gives the same bytes and leaves no temporary file behind
    text = path.read_text()
    write_rig(path, back)
    assert path.read_text() == text
    assert sorted(p.name for p in path.parent.iterdir()) == ["rig.json"]


def test_reads_the_issue_example(tmp_path):
    path = tmp_path / "rig.json"
    path.write_text(
        '{"format": "markerless.rig", "version": 1, "units": "m", "cameras": [{"name": "cam0", "image_size": [640, 480],'
        ' "model": "opencv8", "intrinsics": [500, 501, 320, 240, 0.1, -0.01, 0.001, 0.002, 0, 0.01, 0, 0],'
        ' "rt_cam_world": [0, 0, 0, 0, 0, 0]}, {"name": "b", "image_size": [640, 480], "model": "pinhole",'
        ' "intrinsics": [500, 500, 319.5, 239.5], "rt_cam_world": [0, 0.1, 0, -0.5, 0, 0], "rms_px": 0.25}]}'
    )
    rig = read_rig(path)
    assert rig.names == ("cam0", "b") and rig["b"].info == {"rms_px": 0.25}
    assert rig[0].intrinsics.dtype == np.float64 and rig[0].intrinsics[1] == 501.0
    assert rig["b"].model == "pinhole" and rig["b"].dist.shape == (0,)


def _doc():
    rig = make_rig(5)
    return json.loads(json.dumps({**{"format": "markerless.rig", "version": 1, "units": "m"},
                                  "cameras": [{"name": c.name, "image_size": list(c.image_size), "model": c.model,
                                               "intrinsics": c.intrinsics.tolist(), "rt_cam_world": c.rt_cam_world.tolist()}
                                              for c in rig]}))


def _write(tmp_path, doc, name="rig.json"):
    p = tmp_path / name
    p.write_text(json.dumps(doc))
    return p


def _expect(path, field, match=None):
    with pytest.raises(FileFormatError) as ei:
        read_rig(path)
    msg = str(ei.value)
    assert str(path) in msg, msg
    assert field is None or f"'{field}'" in msg, msg
    assert ei.value.field == field
    if match:
        assert match in msg, msg
    return msg


@pytest.mark.parametrize("key", ["name", "image_size", "model", "intrinsics", "rt_cam_world"])
def test_missing_camera_field(tmp_path, key):
    doc = _doc()
    del doc["cameras"][3][key]
    _expect(_write(tmp_path, doc), f"cameras[3].{key}", "missing")


@pytest.mark.parametrize("key", ["units", "cameras"])
def test_missing_top_field(tmp_path, key):
    doc = _doc()
    del doc[key]
    _expect(_write(tmp_path, doc), key, "missing")


def test_wrong_version_format_units(tmp_path):
    doc = _doc()
    doc["version"] = 2
    _expect(_write(tmp_path, doc), "version", "unsupported version 2")
    doc = _doc()
    doc["format"] = "markerless.body"
    _expect(_write(tmp_path, doc), "format")
    doc = _doc()
    doc["units"] = "mm"
    _expect(_write(tmp_path, doc), "units", "metres")


def test_truncated_and_not_json(tmp_path):
    rig = make_rig(3)
    path = write_rig(tmp_path / "rig.json", rig)
    text = path.read_text()
    for cut in (1, len(text) // 3, len(text) // 2, len(text) - 3):
        p = tmp_path / f"cut{cut}.json"
        p.write_text(text[:cut])
        msg = _expect(p, None)
        assert "truncated" in msg
    missing = tmp_path / "nope.json"
    assert "not found" in _expect(missing, None)


@pytest.mark.parametrize(
    "mutate, field, match",
    [
        (lambda d: d["cameras"][3].update(name=d["cameras"][1]["name"]), "cameras[3].name", "duplicate"),
        (lambda d: d["cameras"][3].update(name=""), "cameras[3].name", "non-empty"),
        (lambda d: d["cameras"][3].update(name=7), "cameras[3].name", "string"),
        (lambda d: d["cameras"][3]["intrinsics"].pop(), "cameras[3].intrinsics", "expected"),
        (lambda d: d["cameras"][3]["intrinsics"].append(0.0), "cameras[3].intrinsics", "expected"),
        (lambda d: d["cameras"][3].update(model="opencv14"), "cameras[3].model", "unknown lens model"),
        (lambda d: d["cameras"][3].update(model="OPENCV8"), "cameras[3].model", "unknown lens model"),
        (lambda d: d["cameras"][3]["intrinsics"].__setitem__(2, "x"), "cameras[3].intrinsics", "numbers"),
        (lambda d: d["cameras"][3]["intrinsics"].__setitem__(2, True), "cameras[3].intrinsics", "numbers"),
        (lambda d: d["cameras"][3]["intrinsics"].__setitem__(0, -5.0), "cameras[3].intrinsics", "focal"),
        (lambda d: d["cameras"][3].update(rt_cam_world=[0, 0, 0]), "cameras[3].rt_cam_world", "6 values"),
        (lambda d: d["cameras"][3].update(image_size=[640]), "cameras[3].image_size", "width, height"),
        (lambda d: d["cameras"][3].update(image_size=[640.5, 480]), "cameras[3].image_size", "integers"),
        (lambda d: d["cameras"][3].update(image_size=[0, 480]), "cameras[3].image_size", "positive"),
        (lambda d: d.update(cameras=[]), "cameras", "non-empty"),
        (lambda d: d.update(cameras={"cam0": {}}), "cameras", "list"),
        (lambda d: d["cameras"].__setitem__(2, "cam2"), "cameras[2]", "object"),
    ],
)
def test_invalid_fields(tmp_path, mutate, field, match):
    doc = _doc()
    mutate(doc)
    _expect(_write(tmp_path, doc), field, match)


@pytest.mark.parametrize("token", ["NaN", "Infinity", "-Infinity", "1e999"])
def test_non_finite_values(tmp_path, token):
    doc = _doc()
    doc["cameras"][3]["intrinsics"][5] = 12345.678
    doc["cameras"][4]["rt_cam_world"][1] = 987.654
    text = json.dumps(doc)
    p1 = tmp_path / "a.json"
    p1.write_text(text.replace("12345.678", token))
    _expect(p1, "cameras[3].intrinsics", "non-finite")
    p2 = tmp_path / "b.json"
    p2.write_text(text.replace("987.654", token))
    _expect(p2, "cameras[4].rt_cam_world", "non-finite")


def test_failed_write_keeps_old_file(tmp_path):
    path = write_rig(tmp_path / "rig.json", make_rig(2))
    before = path.read_bytes()
    bad = Rig((Camera("c", (10, 10), "pinhole", [1, 1, 5, 5], info={"x": object()}),))
    with pytest.raises(InputError, match="JSON"):
        write_rig(path, bad)
    nan_info = Rig((Camera("c", (10, 10), "pinhole", [1, 1, 5, 5], info={"rms_px": float("nan")}),))
    with pytest.raises(FileFormatError, match="non-finite"):
        write_rig(path, nan_info)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rig.json"]


def test_rig_api():
    rig = make_rig(12)
    assert len(rig) == 12 and rig.names[10] == "cam10"
    assert rig["cam10"] is rig[10] and rig[-1].name == "cam11"
    assert "cam3" in rig and "cam12" not in rig
    assert [c.name for c in rig] == list(rig.names)
    assert rig.index("cam7") == 7
    with pytest.raises(CameraError, match="cam12.*cam0, cam1"):
        rig["cam12"]
    with pytest.raises(CameraError, match="out of range"):
        rig[12]
    with pytest.raises(InputError):
        rig[1.5]
    sub = rig.subset(["cam5", "cam2"])
    assert sub.names == ("cam5", "cam2") and sub["cam2"] == rig["cam2"]
    with pytest.raises(InputError, match="both named 'cam1'"):
        Rig((rig[1], rig[2], rig[1]))
    with pytest.raises(InputError, match="Camera"):
        Rig((rig[0], "cam1"))
    with pytest.raises(InputError, match="reserved"):
        Rig((rig[0],), {"cameras": []})
    assert Rig(list(rig.cameras), dict(rig.info)) == rig  # a list is stored as a tuple
    assert isinstance(Rig(list(rig.cameras)).cameras, tuple)


def test_pickle_and_deepcopy():
    """Rigs travel to dask workers: pickling keeps every value and the read-only arrays."""
    rig = make_rig(4)
    for back in (pickle.loads(pickle.dumps(rig)), copy.deepcopy(rig)):
        assert back == rig and back.names == rig.names and dict(back[0].info) == dict(rig[0].info)
        assert not back[0].intrinsics.flags.writeable
        with pytest.raises(TypeError):
            back[0].info["x"] = 1
