"""capture.video: probing, frame-accurate reading with both backends, H.264 writing."""

from __future__ import annotations

import random
import subprocess
import sys
import textwrap
from pathlib import Path

import av
import numpy as np
import pytest

from capture.errors import InputError, ShapeError, VideoError
from capture.video import VideoReader, VideoWriter, frame_times, output_size, probe

REPO = Path(__file__).resolve().parents[2]


# ----------------------------------------------------------------------------- probe


def test_probe_reports_size_rate_count_codec(gop10_video):
    info = probe(gop10_video)
    assert (info.width, info.height, info.n_frames) == (320, 240, 60)
    assert info.fps == pytest.approx(30.0)
    assert info.codec == "h264" and not info.has_audio and info.backend == "pyav"
    cv = probe(gop10_video, backend="opencv")
    assert (cv.width, cv.height, cv.n_frames, cv.backend) == (320, 240, 60, "opencv")


@pytest.mark.parametrize("ext", [".mkv", ".avi", ".mov"])
def test_other_containers_round_trip(tmp_path, synth, ext):
    p = synth.write_index_video(tmp_path / f"v{ext}", 12)
    info = probe(p)
    assert info.n_frames == 12 and info.fps == pytest.approx(30.0)
    with VideoReader(p) as r:
        assert [synth.decode_index(f) for f in r] == list(range(12))
        assert synth.decode_index(r.read(7)) == 7


def test_probe_missing_and_not_a_video(tmp_path):
    with pytest.raises(VideoError, match="nope.mp4"):
        probe(tmp_path / "nope.mp4")
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"this is not a video" * 100)
    with pytest.raises(VideoError, match="junk.mp4"):
        probe(junk)
    with pytest.raises(VideoError, match="junk.mp4"):
        VideoReader(junk)


def test_frame_times_are_regular_for_cfr(gop10_video):
    t, kf, n_missing, tick = frame_times(gop10_video)
    assert len(t) == 60 and n_missing == 0 and tick > 0
    assert np.allclose(np.diff(t), 1 / 30, atol=tick)
    assert np.flatnonzero(kf).tolist() == [0, 10, 20, 30, 40, 50]  # gop=10 honoured


def test_output_size():
    assert output_size(320, 240, 1.0) == (320, 240)
    assert output_size(320, 240, 0.5) == (160, 120)
    assert output_size(3, 3, 0.01) == (1, 1)


# ----------------------------------------------------------------------------- reading


def test_random_access_matches_sequential_decoding(gop10_video):
    """read(i) in shuffled order gives exactly the pixels of sequential frame i (GOP 10, B-frames)."""
    with VideoReader(gop10_video) as r:
        seq = list(r)
    assert len(seq) == 60
    order = list(range(60))
    random.Random(4).shuffle(order)
    with VideoReader(gop10_video) as r:
        for i in order:
            assert np.array_equal(r.read(i), seq[i]), f"frame {i}"


def test_read_seeks_to_the_keyframe_instead_of_decoding_from_the_start(gop10_video, synth):
    with VideoReader(gop10_video) as r:
        img = r.read(55)
        assert synth.decode_index(img) == 55
        # keyframe 50, B-frame reordering adds a few: far fewer than the 56 of a linear read
        assert r.frames_decoded <= 12
        before = r.frames_decoded
        r.read(56)  # next frame: carries on without seeking
        assert r.frames_decoded - before <= 2


def test_frames_range_and_step(gop10_video, synth):
    with VideoReader(gop10_video) as r:
        got = [synth.decode_index(f) for f in r.frames(13, 41, 5)]
        assert got == list(range(13, 41, 5))
        assert [synth.decode_index(f) for f in r.frames(58)] == [58, 59]
        assert list(r.frames(30, 30)) == []
        with pytest.raises(InputError):
            list(r.frames(-1))
        with pytest.raises(InputError):
            r.read(60)


@pytest.mark.parametrize("backend", ["pyav", "opencv"])
def test_random_reads_inside_an_iteration_do_not_disturb_it(gop10_video, synth, backend):
    with VideoReader(gop10_video, backend=backend) as r:
        got = []
        for k, f in enumerate(r.frames(0, 60, 7)):
            got.append(synth.decode_index(f))
            assert synth.decode_index(r.read((k * 13) % 60)) == (k * 13) % 60
        assert got == list(range(0, 60, 7))
        # two interleaved iterators over one reader
        a, b = r.frames(0, 20), r.frames(30, 50)
        pairs = [(synth.decode_index(x), synth.decode_index(y)) for x, y in zip(a, b)]
        assert pairs == [(i, 30 + i) for i in range(20)]


def test_grey_and_scale(gop10_video, synth):
    with VideoReader(gop10_video, grey=True, scale=0.5) as r:
        f = r.read(21)
        assert f.shape == (120, 160) and f.dtype == np.uint8 and r.size == (160, 120)
        assert synth.decode_index(f) == 21
    with VideoReader(gop10_video, scale=0.25) as r:
        assert r.read(0).shape == (60, 80, 3)
    with pytest.raises(InputError):
        VideoReader(gop10_video, scale=1.5)
    with pytest.raises(InputError):
        VideoReader(gop10_video, backend="gstreamer")


def test_opencv_backend_reads_the_same_frames(gop10_video):
    with VideoReader(gop10_video, backend="pyav") as a, VideoReader(gop10_video, backend="opencv") as b:
        assert a.backend == "pyav" and b.backend == "opencv"
        fa, fb = list(a), list(b)
        assert len(fa) == len(fb) == 60
        for i, (x, y) in enumerate(zip(fa, fb)):
            # same FFmpeg decoder and BT.601 conversion: identical here; allow codec-level noise
            assert np.abs(x.astype(int) - y).mean() < 0.5, f"frame {i}"
        for i in (37, 3, 59, 10):
            assert np.array_equal(b.read(i), fb[i])
    with VideoReader(gop10_video, grey=True) as a, VideoReader(gop10_video, backend="opencv", grey=True) as b:
        ga, gb = a.read(17), b.read(17)
        assert ga.shape == gb.shape == (240, 320)
        # swscale 'gray' vs cv2 BGR2GRAY differ by the luma range conversion only
        assert np.abs(ga.astype(int) - gb).max() <= 8


def test_auto_backend_falls_back_to_opencv(gop10_video, synth, monkeypatch):
    import capture.video as video

    def pyav_cannot(path):
        raise VideoError(f"cannot open video {path}: pretend PyAV lacks the codec")

    monkeypatch.setattr(video, "_open_container", pyav_cannot)
    assert probe(gop10_video).backend == "opencv"
    with VideoReader(gop10_video) as r:
        assert r.backend == "opencv"
        assert synth.decode_index(r.read(33)) == 33
    with pytest.raises(VideoError, match="pretend"):
        VideoReader(gop10_video, backend="pyav")


def test_truncated_file_without_index_is_a_video_error(tmp_path, synth):
    p = synth.write_index_video(tmp_path / "cut.mp4", 30)
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])  # the moov index sits at the end: gone
    with pytest.raises(VideoError, match="cut.mp4"):
        probe(p)
    with pytest.raises(VideoError, match="cut.mp4"):
        VideoReader(p)


def test_truncated_file_with_index_fails_while_reading(tmp_path, synth):
    p = synth.write_index_video(tmp_path / "fast.mp4", 40, faststart=True)
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])  # header still says 40 frames
    assert probe(p).n_frames == 40
    t, _, _, _ = frame_times(p)
    assert len(t) < 40
    with VideoReader(p) as r, pytest.raises(VideoError, match="fast.mp4.*(ended|decoding)"):
        for _ in r:
            pass


# ----------------------------------------------------------------------------- writing


def test_writer_rejects_odd_sizes_and_wrong_frames(tmp_path):
    with pytest.raises(InputError, match="even"):
        VideoWriter(tmp_path / "odd.mp4", 30, (321, 240))
    with pytest.raises(InputError, match="extension"):
        VideoWriter(tmp_path / "x.webm", 30, (320, 240))
    with pytest.raises(InputError):
        VideoWriter(tmp_path / "x.mp4", 0, (320, 240))
    w = VideoWriter(tmp_path / "x.mp4", 30, (320, 240))
    with pytest.raises(ShapeError, match="240, 320"):
        w.write(np.zeros((240, 321, 3), np.uint8))
    with pytest.raises(ShapeError):
        w.write(np.zeros((240, 320, 3), np.float32))
    with pytest.raises(InputError, match="no frames"):
        w.close()
    assert not (tmp_path / "x.mp4").exists()
    assert not list(tmp_path.glob(".*tmp*")), "temporary file left behind"


def test_writer_is_atomic(tmp_path, synth):
    out = tmp_path / "v.mp4"
    w = VideoWriter(out, 30, (320, 240))
    w.write(synth.index_frame(0))
    assert not out.exists(), "the final name must appear only on close"
    temps = list(tmp_path.glob(".v.mp4.*"))
    assert len(temps) == 1
    w.write(synth.index_frame(1))
    assert w.close() == out and out.exists() and not temps[0].exists()
    assert probe(out).n_frames == 2
    # an exception inside the with-block leaves nothing, and keeps an existing file intact
    before = out.read_bytes()
    with pytest.raises(RuntimeError), VideoWriter(out, 30, (320, 240)) as w2:
        w2.write(synth.index_frame(5))
        raise RuntimeError("boom")
    assert out.read_bytes() == before
    assert not list(tmp_path.glob(".v.mp4.*"))


def _frames_for_determinism():
    rng = np.random.default_rng(7)
    frames = []
    for i in range(30):
        img = (rng.random((240, 320, 3)) * 60).astype(np.uint8)
        img[50:100, 10 + 5 * i : 60 + 5 * i] = 255
        frames.append(img)
    return frames


def _write(path, frames, **kw):
    with VideoWriter(path, 30, (320, 240), gop=10, **kw) as w:
        for f in frames:
            w.write(f)
    return Path(path).read_bytes()


def test_writer_output_is_byte_identical_for_identical_frames(tmp_path):
    frames = _frames_for_determinism()
    a = _write(tmp_path / "a.mp4", frames)
    # Disturb the allocator between the runs (with x264's mbtree on, output was seen to depend on it).
    keep = [np.random.default_rng(k).integers(0, 255, (240, 320, 3), dtype=np.uint8) for k in range(20)]
    keep += [av.VideoFrame.from_ndarray(k, format="bgr24").reformat(format="yuv420p") for k in keep[:10]]
    b = _write(tmp_path / "b.mp4", frames)
    c = _write(tmp_path / "c.mp4", list(reversed(frames)))
    assert a == b
    assert a != c  # the comparison can fail: other frames, other bytes
    del keep


def test_writer_output_is_identical_in_a_fresh_process(tmp_path):
    frames = _frames_for_determinism()
    np.save(tmp_path / "frames.npy", np.stack(frames))
    a = _write(tmp_path / "a.mp4", frames)
    code = textwrap.dedent(
        f"""
        import numpy as np
        from capture.video import VideoWriter
        frames = np.load({str(tmp_path / 'frames.npy')!r})
        with VideoWriter({str(tmp_path / 'b.mp4')!r}, 30, (320, 240), gop=10) as w:
            for f in frames:
                w.write(f)
        """
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO, timeout=120)
    assert (tmp_path / "b.mp4").read_bytes() == a


def test_writer_crf_and_grey_frames(tmp_path, synth):
    frames = [synth.index_frame(i) for i in range(10)]
    hi = _write_sized(tmp_path / "hi.mp4", frames, crf=10)
    lo = _write_sized(tmp_path / "lo.mp4", frames, crf=40)
    assert len(lo) < len(hi)
    with VideoReader(tmp_path / "hi.mp4") as r, VideoReader(tmp_path / "lo.mp4") as q:
        # the bars (left half) carry no colour detail that 4:2:0 chroma would lose
        err_hi = np.abs(r.read(3)[:, :160].astype(int) - frames[3][:, :160]).mean()
        err_lo = np.abs(q.read(3)[:, :160].astype(int) - frames[3][:, :160]).mean()
    assert err_hi < 1.5 and err_hi < err_lo
    with VideoWriter(tmp_path / "g.mp4", 25, (320, 240)) as w:
        for i in range(4):
            w.write(synth.index_frame(i).mean(axis=2).astype(np.uint8))
    assert probe(tmp_path / "g.mp4").fps == pytest.approx(25.0)


def _write_sized(path, frames, **kw):
    with VideoWriter(path, 30, (320, 240), **kw) as w:
        for f in frames:
            w.write(f)
    return Path(path).read_bytes()


def test_writer_audio_track(tmp_path, synth):
    p = tmp_path / "a.mp4"
    rate = 16000
    with VideoWriter(p, 30, (320, 240), audio_rate=rate) as w:
        for i in range(15):
            w.write(synth.index_frame(i))
        w.write_audio(np.sin(np.arange(rate // 2) * 0.1).astype(np.float32) * 0.3)
    info = probe(p)
    assert info.has_audio and info.audio_rate == rate and info.n_frames == 15
    with av.open(str(p)) as c:
        n = sum(f.samples for f in c.decode(audio=0))
    assert abs(n - rate // 2) <= 1024  # AAC frames of 1024 samples
    with pytest.raises(InputError, match="audio"):
        with VideoWriter(tmp_path / "b.mp4", 30, (320, 240)) as w:
            w.write(synth.index_frame(0))
            w.write_audio(np.zeros(10))


# ----------------------------------------------------------------------------- what a file is


def test_media_kind_probes_the_content_not_the_name(tmp_path, write_wmv):
    import cv2

    from capture.errors import FileFormatError
    from capture.video import is_video, media_kind

    yy, xx = np.mgrid[0:48, 0:64]
    frames = [np.stack([(xx * 4 + 20 * k) % 256, yy * 5, np.full_like(xx, 60 * k)], axis=2).astype(np.uint8)
              for k in range(5)]
    wmv = write_wmv(tmp_path / "cam.wmv", frames)
    assert media_kind(wmv) == "video" and is_video(wmv)
    with VideoReader(wmv) as r:  # read like any other video
        got = list(r)
    assert len(got) == 5 and got[0].shape == (48, 64, 3)
    assert np.abs(got[2].astype(float) - frames[2]).mean() < 8  # lossy, but this frame
    renamed = tmp_path / "cam.dat"
    renamed.write_bytes(wmv.read_bytes())
    assert media_kind(renamed) == "video"
    for name in ("still.png", "still.jpg", "still.mp4"):  # a still image, whatever its name
        cv2.imwrite(str(tmp_path / "x.png" if name.endswith("mp4") else tmp_path / name), frames[0])
        if name.endswith("mp4"):
            (tmp_path / name).write_bytes((tmp_path / "x.png").read_bytes())
        assert media_kind(tmp_path / name) == "image", name
        assert not is_video(tmp_path / name)
    junk = tmp_path / "junk.avi"
    junk.write_bytes(b"this is not a video" * 100)
    with pytest.raises(FileFormatError, match="junk.avi.*neither a video"):
        media_kind(junk)
    with pytest.raises(FileFormatError, match="absent.mp4.*no such file"):
        media_kind(tmp_path / "absent.mp4")
    assert not is_video(junk) and not is_video(tmp_path / "absent.mp4") and not is_video(tmp_path)
