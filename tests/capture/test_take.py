"""capture.take: take.json reading/writing, finding videos, per-camera problem reports."""

from __future__ import annotations

import json
import re
import shutil

import pytest

from capture.errors import CameraError, FileFormatError, InputError
from capture.jsonfile import write_json
from capture.take import Take, check_take, probe_take, write_take_json


@pytest.fixture(scope="module")
def take3(tmp_path_factory, synth):
    """Cameras a (30 frames), b (30), c (30), offsets in take.json, extra fields."""
    root = tmp_path_factory.mktemp("take3") / "T"
    return synth.write_take(
        root, {"a": 30, "b": 30, "c": 30}, {"a": 0, "b": 3}, extra={"board": "chessboard:9x6:0.025", "operator": "kim", "notes": [1, 2]}
    )


def _copy(src, dst):
    shutil.copytree(src, dst)
    return dst


def test_open_reads_fields_and_keeps_unknown_ones(take3):
    t = Take.open(take3)
    assert t.cameras == ("a", "b", "c") and t.fps == 30.0 and t.root == take3
    assert dict(t.frame_offsets) == {"a": 0, "b": 3, "c": 0}  # missing offset -> 0
    assert t.board == "chessboard:9x6:0.025"
    assert dict(t.info) == {"operator": "kim", "notes": [1, 2]}
    assert t.videos["b"] == take3 / "videos" / "b.mp4"
    assert dict(t.calib_videos) == {}
    with pytest.raises(TypeError):
        t.frame_offsets["a"] = 5  # read-only mapping
    assert {c: i.n_frames for c, i in probe_take(t).items()} == {"a": 30, "b": 30, "c": 30}


def test_take_pickles(take3):
    import pickle

    t = Take.open(take3)
    assert pickle.loads(pickle.dumps(t)) == t


def test_write_take_json_round_trip(take3, tmp_path):
    dst = _copy(take3, tmp_path / "T")
    t = Take.open(dst).with_offsets({"c": -4})
    write_take_json(dst, t)
    doc = json.loads((dst / "take.json").read_text())
    assert doc["format"] == "markerless.take" and doc["version"] == 1
    assert doc["frame_offsets"] == {"a": 0, "b": 3, "c": -4}
    assert doc["operator"] == "kim" and doc["notes"] == [1, 2] and "videos" not in doc
    t2 = Take.open(dst)
    assert t2 == t


def test_calib_videos_found(take3, tmp_path):
    dst = _copy(take3, tmp_path / "T")
    (dst / "calib").mkdir()
    shutil.copy(dst / "videos" / "a.mp4", dst / "calib" / "a.MP4")
    t = Take.open(dst)
    assert dict(t.calib_videos) == {"a": dst / "calib" / "a.MP4"}


def test_from_videos_and_writing_it_as_a_take(take3, tmp_path):
    paths = [take3 / "videos" / f"{c}.mp4" for c in "abc"]
    t = Take.from_videos(paths)
    assert t.cameras == ("a", "b", "c") and t.fps == pytest.approx(30.0) and t.root is None
    assert set(t.frame_offsets.values()) == {0}
    out = tmp_path / "new"
    write_take_json(out, t)
    doc = json.loads((out / "take.json").read_text())
    assert set(doc["videos"]) == {"a", "b", "c"}  # videos live elsewhere: recorded relative
    t2 = Take.open(out)
    assert {c: p.resolve() for c, p in t2.videos.items()} == {c: p.resolve() for c, p in t.videos.items()}
    with pytest.raises(InputError, match="same camera name"):
        Take.from_videos([paths[0], paths[0]])
    t3 = Take.from_videos(paths[:2], 25.0, names=["left", "right"], frame_offsets={"right": 2})
    assert t3.cameras == ("left", "right") and t3.fps == 25.0 and t3.frame_offsets["right"] == 2


def test_folder_without_take_json_is_inferred(take3, tmp_path):
    dst = _copy(take3, tmp_path / "T")
    (dst / "take.json").unlink()
    t = Take.open(dst)
    assert t.cameras == ("a", "b", "c") and t.fps == pytest.approx(30.0)
    assert set(t.frame_offsets.values()) == {0}
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(FileFormatError, match="take.json"):
        Take.open(empty)


def test_missing_video_names_the_camera(take3, tmp_path):
    dst = _copy(take3, tmp_path / "T")
    (dst / "videos" / "b.mp4").unlink()
    with pytest.raises(CameraError, match="'b'"):
        Take.open(dst)
    t = Take.open(dst, require_videos=False)
    assert t.missing == ("b",) and "b" not in t.videos
    with pytest.raises(CameraError, match="'b'"):
        t.video("b")
    with pytest.raises(CameraError, match="'b'"):
        probe_take(t)


def test_two_videos_for_one_camera_is_an_error(take3, tmp_path):
    dst = _copy(take3, tmp_path / "T")
    shutil.copy(dst / "videos" / "a.mp4", dst / "videos" / "a.mkv")
    with pytest.raises(CameraError, match="'a'.*a.mkv"):
        Take.open(dst)


@pytest.mark.parametrize(
    "change, field",
    [
        ({"fps": -1}, "fps"),
        ({"fps": "30"}, "fps"),
        ({"cameras": []}, "cameras"),
        ({"cameras": ["a", "a"]}, "cameras"),
        ({"cameras": ["a", 3]}, "cameras[1]"),
        ({"frame_offsets": {"zz": 1}}, "frame_offsets.zz"),
        ({"frame_offsets": {"a": 1.5}}, "frame_offsets.a"),
        ({"frame_offsets": [0]}, "frame_offsets"),
        ({"board": 5}, "board"),
        ({"videos": {"a": 3}}, "videos.a"),
        ({"videos": {"q": "x.mp4"}}, "videos.q"),
        ({"version": 2}, "version"),
        ({"format": "markerless.rig"}, "format"),
    ],
)
def test_malformed_take_json_names_the_field(take3, tmp_path, change, field):
    dst = _copy(take3, tmp_path / "T")
    doc = json.loads((dst / "take.json").read_text())
    doc.update(change)
    (dst / "take.json").write_text(json.dumps(doc))
    with pytest.raises(FileFormatError, match=re.escape(f"field '{field}'")):
        Take.open(dst)


def test_truncated_take_json(take3, tmp_path):
    dst = _copy(take3, tmp_path / "T")
    text = (dst / "take.json").read_text()
    (dst / "take.json").write_text(text[: len(text) // 2])
    with pytest.raises(FileFormatError, match="take.json.*truncated"):
        Take.open(dst)


def test_direct_construction_is_checked(take3):
    v = {"a": take3 / "videos" / "a.mp4"}
    with pytest.raises(InputError, match="unique"):
        Take(None, 30, ("a", "a"), v)
    with pytest.raises(InputError, match="not in the take"):
        Take(None, 30, ("a",), v, {"b": 1})
    with pytest.raises(InputError, match="integer"):
        Take(None, 30, ("a",), v, {"a": 1.0})
    with pytest.raises(InputError, match="fps"):
        Take(None, 0, ("a",), v)
    with pytest.raises(InputError, match="file name"):
        Take(None, 30, ("x/y",), {})


# ----------------------------------------------------------------------------- check_take


def test_check_take_clean(take3):
    assert check_take(take3) == []
    assert check_take(Take.open(take3)) == []


def test_check_take_lists_every_problem_per_camera(tmp_path, synth):
    root = tmp_path / "T"
    synth.write_take(root, {"ok": 40, "short": 30, "gone": 40, "cut": 40, "fast": 40, "slow": 40, "vfr": 1})
    (root / "videos" / "gone.mp4").unlink()
    data = (root / "videos" / "cut.mp4").read_bytes()
    (root / "videos" / "cut.mp4").write_bytes(data[: len(data) // 2])
    (root / "videos" / "fast.mp4").unlink()
    synth.write_index_video(root / "videos" / "fast.mp4", 40, faststart=True)
    data = (root / "videos" / "fast.mp4").read_bytes()
    (root / "videos" / "fast.mp4").write_bytes(data[: len(data) // 2])
    (root / "videos" / "slow.mp4").unlink()
    synth.write_index_video(root / "videos" / "slow.mp4", 40, fps=25)
    (root / "videos" / "vfr.mp4").unlink()
    times = [round(k * 1000 / 30) for k in range(40)]
    times = times[:10] + [t + 100 for t in times[12:]]  # two dropped frames and a pause
    synth.write_vfr_video(root / "videos" / "vfr.mp4", times)
    synth.write_index_video(root / "videos" / "stray.mp4", 5)

    problems = check_take(root)  # does not raise
    got = {(p.camera, p.kind, p.severity) for p in problems}
    assert ("gone", "missing", "error") in got
    assert ("cut", "unreadable", "error") in got
    assert ("fast", "truncated", "error") in got
    assert ("slow", "fps_mismatch", "warning") in got
    assert ("vfr", "variable_frame_rate", "warning") in got
    assert ("short", "unequal_length", "warning") in got
    assert ("stray", "unlisted", "warning") in got
    assert not [p for p in problems if p.camera == "ok"]
    assert not [p for p in problems if p.camera == "slow" and p.kind == "variable_frame_rate"]
    for p in problems:
        assert f"'{p.camera}'" in p.message
        assert p.to_dict()["camera"] == p.camera
    vfr = next(p for p in problems if p.kind == "variable_frame_rate")
    assert "dropped" in vfr.message
    # problems come in camera order
    order = [p.camera for p in problems]
    cams = ["ok", "short", "gone", "cut", "fast", "slow", "vfr", "stray"]
    assert order == sorted(order, key=cams.index)


def test_check_take_vfr_tolerates_timestamp_rounding(tmp_path, synth):
    # 29.97 fps in a 1 ms time base: intervals alternate 33/34 ms, which is still constant rate
    p = synth.write_vfr_video(tmp_path / "ntsc.mp4", [round(k * 1001 / 30) for k in range(60)])
    t = Take.from_videos([p], 29.97)
    assert [q.kind for q in check_take(t)] == []


def test_check_take_json_written_by_lead_helpers(tmp_path, synth):
    root = tmp_path / "T"
    synth.write_take(root, {"a": 10})
    write_json(root / "take.json", {"format": "markerless.take", "version": 1, "fps": 30, "cameras": ["a", "b"]})
    assert [(p.camera, p.kind) for p in check_take(root)] == [("b", "missing")]


def test_videos_are_found_by_content_whatever_their_extension(tmp_path, write_wmv):
    """A take folder of .wmv files (any container FFmpeg decodes) is a take; a still image or a
    note beside them is not a camera; Take.from_videos refuses a still image, naming it."""
    import cv2
    import numpy as np

    frames = [np.full((32, 48, 3), 40 * i, np.uint8) for i in range(4)]
    root = tmp_path / "T"
    (root / "videos").mkdir(parents=True)
    write_wmv(root / "videos" / "left.wmv", frames)
    write_wmv(root / "videos" / "right.WMV", frames)
    cv2.imwrite(str(root / "videos" / "thumb.png"), frames[1])
    (root / "videos" / "notes.txt").write_text("lens caps off")
    t = Take.open(root)
    assert t.cameras == ("left", "right") and t.fps == 10.0
    assert t.videos["left"].name == "left.wmv"
    assert Take.from_videos([root / "videos" / "left.wmv"]).cameras == ("left",)
    with pytest.raises(FileFormatError, match="thumb.png.*still image"):
        Take.from_videos([root / "videos" / "left.wmv", root / "videos" / "thumb.png"])
    with pytest.raises(FileFormatError, match="notes.txt.*neither a video"):
        Take.from_videos([root / "videos" / "notes.txt"])
