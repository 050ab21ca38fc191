import json
import os

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from capture.errors import FileFormatError, MarkerlessError
from capture.jsonfile import atomic_path, read_json, require, write_json


def test_round_trip(tmp_path):
    doc = {"format": "markerless.test", "version": 1, "x": [0.1, 1e-300, -2.5], "name": "cam0"}
    p = write_json(tmp_path / "a" / "t.json", doc)
    assert read_json(p, format="markerless.test") == doc


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(allow_nan=False, allow_infinity=False), max_size=20))
def test_floats_round_trip_exactly(tmp_path_factory, xs):
    p = tmp_path_factory.mktemp("j") / "f.json"
    write_json(p, {"format": "markerless.test", "version": 1, "xs": xs})
    assert read_json(p, format="markerless.test")["xs"] == xs


def test_truncated_names_file(tmp_path):
    p = tmp_path / "rig.json"
    write_json(p, {"format": "markerless.test", "version": 1, "x": list(range(100))})
    text = p.read_text()
    p.write_text(text[: len(text) // 2])
    with pytest.raises(FileFormatError, match="rig.json.*not valid JSON"):
        read_json(p, format="markerless.test")


def test_wrong_format_and_version_name_the_field(tmp_path):
    p = tmp_path / "x.json"
    p.write_text(json.dumps({"format": "markerless.other", "version": 1}))
    with pytest.raises(FileFormatError, match="field 'format'"):
        read_json(p, format="markerless.test")
    p.write_text(json.dumps({"format": "markerless.test", "version": 7}))
    with pytest.raises(FileFormatError, match="field 'version'.*unsupported version 7"):
        read_json(p, format="markerless.test")


def test_missing_file(tmp_path):
    with pytest.raises(FileFormatError, match="nope.json: file not found"):
        read_json(tmp_path / "nope.json", format="markerless.test")


def test_require_names_field(tmp_path):
    with pytest.raises(FileFormatError, match=r"field 'cameras\[2\].name': missing"):
        require({}, "name", tmp_path / "r.json", prefix="cameras[2]")
    with pytest.raises(FileFormatError, match="wrong type"):
        require({"name": 3}, "name", "r.json", types=str)
    assert require({"name": "a"}, "name", "r.json", types=str) == "a"


def test_nan_refused_and_nothing_written(tmp_path):
    p = tmp_path / "t.json"
    write_json(p, {"format": "markerless.test", "version": 1, "v": 1.0})
    before = p.read_bytes()
    with pytest.raises(FileFormatError, match=r"non-finite number at v\[1\]"):
        write_json(p, {"format": "markerless.test", "version": 1, "v": [1.0, float(np.nan)]})
    assert p.read_bytes() == before
    assert os.listdir(tmp_path) == ["t.json"]  # no temp file left behind


def test_atomic_path_keeps_old_file_on_failure(tmp_path):
    p = tmp_path / "out.bin"
    p.write_bytes(b"old")
    with pytest.raises(RuntimeError):
        with atomic_path(p) as tmp:
            tmp.write_bytes(b"half")
            raise RuntimeError("crash while writing")
    assert p.read_bytes() == b"old"
    assert os.listdir(tmp_path) == ["out.bin"]
    with atomic_path(p) as tmp:
        tmp.write_bytes(b"new")
    assert p.read_bytes() == b"new"


def test_errors_are_one_hierarchy():
    e = FileFormatError("a.json", "bad", field="x")
    assert isinstance(e, MarkerlessError) and e.exit_code == 2
    assert str(e) == "a.json: field 'x': bad"
