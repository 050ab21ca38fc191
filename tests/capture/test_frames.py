"""capture.frames: synchronised iteration by take frame, offsets, random access, failures named per camera."""

from __future__ import annotations

import shutil
import threading

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from capture.errors import CameraError
from capture.frames import TakeReader, _range_from_lengths, frame_range, iter_frames, read_frame
from capture.take import Take

LENGTHS = {"a": 30, "b": 25, "c": 28}
OFFSETS = {"a": 0, "b": 3, "c": -2}


@pytest.fixture(scope="module")
def take_dir(tmp_path_factory, synth):
    """Video frame v of every camera shows the number v."""
    return synth.write_take(tmp_path_factory.mktemp("frames") / "T", LENGTHS, OFFSETS)


@pytest.fixture(scope="module")
def take(take_dir):
    return Take.open(take_dir)


def test_range_covers_frames_all_cameras_have(take):
    # t valid for c iff 0 <= t + off_c < n_c: a [0,30), b [-3,22), c [2,30)
    assert frame_range(take) == (2, 22)
    assert frame_range(take, ["a", "b"]) == (0, 22)
    assert frame_range(take, ["c"]) == (2, 30)


def test_iteration_applies_the_offsets(take, synth):
    seen = []
    for t, images in iter_frames(take):
        assert list(images) == ["a", "b", "c"]
        for c, img in images.items():
            assert img.shape == (240, 320, 3) and img.dtype == np.uint8
            assert synth.decode_index(img) == t + OFFSETS[c], (t, c)
        seen.append(t)
    assert seen == list(range(2, 22))


def test_start_stop_step_and_camera_selection(take, synth):
    got = [(t, {c: synth.decode_index(i) for c, i in im.items()}) for t, im in iter_frames(take, start=5, stop=15, step=4)]
    assert [t for t, _ in got] == [5, 9, 13]
    assert all(v == {c: t + OFFSETS[c] for c in "abc"} for t, v in got)
    # start before the common range keeps its phase: 0, 3, 6 ... -> first is 3
    assert [t for t, _ in iter_frames(take, start=0, step=3, cameras=["c", "a"])][:2] == [3, 6]
    ts = [(t, list(im)) for t, im in iter_frames(take, cameras=["c", "a"], stop=5)]
    assert ts == [(2, ["c", "a"]), (3, ["c", "a"]), (4, ["c", "a"])]
    assert list(iter_frames(take, start=40)) == []
    with pytest.raises(CameraError, match="'zz'"):
        list(iter_frames(take, cameras=["zz"]))


def test_threaded_and_inline_iteration_agree(take):
    a = list(iter_frames(take, threads=True, grey=True, scale=0.5))
    b = list(iter_frames(take, threads=False, grey=True, scale=0.5))
    assert [t for t, _ in a] == [t for t, _ in b]
    for (_, x), (_, y) in zip(a, b):
        for c in x:
            assert x[c].shape == (120, 160)
            assert np.array_equal(x[c], y[c])


def test_breaking_out_early_stops_the_decoding_threads(take):
    before = threading.active_count()
    for t, _ in iter_frames(take, prefetch=2):
        if t == 4:
            break
    it = iter_frames(take)
    next(it)
    it.close()
    for _ in range(50):
        if threading.active_count() <= before:
            break
        threading.Event().wait(0.05)
    assert threading.active_count() <= before


def test_random_access_equals_iteration(take, synth):
    frames = dict(iter_frames(take))
    with TakeReader(take) as tr:
        for t in (21, 2, 11, 12, 7):
            all_ = tr.read_all(t)
            for c in "abc":
                assert np.array_equal(all_[c], frames[t][c])
        # frames outside the common range exist for single cameras
        assert synth.decode_index(tr.read("a", 29)) == 29
        assert synth.decode_index(tr.read("b", -3)) == 0
        with pytest.raises(CameraError, match="'b' has no take frame -4"):
            tr.read("b", -4)
        with pytest.raises(CameraError, match="'c' has no take frame 30"):
            tr.read("c", 30)
    assert np.array_equal(read_frame(take, "c", 9), frames[9]["c"])
    g = read_frame(take, "c", 9, grey=True, scale=0.5)
    assert g.shape == (120, 160) and synth.decode_index(g) == 7


def test_progress_bar_runs(take):
    assert len(list(iter_frames(take, progress=True, stop=6))) == 4


def test_opencv_backend_iteration(take, synth):
    for t, images in iter_frames(take, backend="opencv", stop=6):
        assert {c: synth.decode_index(i) for c, i in images.items()} == {c: t + OFFSETS[c] for c in "abc"}


@pytest.mark.parametrize("threads", [True, False])
def test_truncated_camera_is_named_when_iterating(take_dir, tmp_path, threads):
    dst = tmp_path / "T"
    shutil.copytree(take_dir, dst)
    p = dst / "videos" / "b.mp4"
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    t = Take.open(dst)  # opening only looks for files
    with pytest.raises(CameraError, match="camera 'b'.*b.mp4"):
        list(iter_frames(t, threads=threads))
    with pytest.raises(CameraError, match="camera 'b'"):
        frame_range(t)
    with pytest.raises(CameraError, match="camera 'b'"):
        read_frame(t, "b", 3)


@pytest.mark.parametrize("threads", [True, False])
def test_video_ending_early_is_named(take_dir, tmp_path, synth, threads):
    dst = tmp_path / "T"
    shutil.copytree(take_dir, dst)
    p = dst / "videos" / "c.mp4"
    synth.write_index_video(p, 28, faststart=True, seed=2)
    data = p.read_bytes()
    p.write_bytes(data[: int(len(data) * 0.6)])  # index intact, frames missing
    t = Take.open(dst)
    with pytest.raises(CameraError, match="camera 'c'.*c.mp4"):
        list(iter_frames(t, threads=threads))


def test_missing_camera_is_named_when_iterating(take_dir, tmp_path):
    dst = tmp_path / "T"
    shutil.copytree(take_dir, dst)
    (dst / "videos" / "a.mp4").unlink()
    t = Take.open(dst, require_videos=False)
    with pytest.raises(CameraError, match="camera 'a'"):
        list(iter_frames(t))
    # the other cameras still iterate
    assert len(list(iter_frames(t, cameras=["b", "c"]))) == 20


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.tuples(st.integers(1, 50), st.integers(-20, 20)), min_size=1, max_size=5),
)
def test_range_invariant(cams):
    """Every t in the range is a real frame of every camera; the frames just outside are not."""
    names = [f"c{i}" for i in range(len(cams))]
    take = Take(None, 30, tuple(names), {}, {n: off for n, (_, off) in zip(names, cams)})
    lengths = {n: length for n, (length, _) in zip(names, cams)}
    lo, hi = _range_from_lengths(take, lengths)
    assert lo <= hi
    for t in range(lo, hi):
        assert all(0 <= t + take.frame_offsets[n] < lengths[n] for n in names)
    if hi > lo:
        for t in (lo - 1, hi):
            assert not all(0 <= t + take.frame_offsets[n] < lengths[n] for n in names)
