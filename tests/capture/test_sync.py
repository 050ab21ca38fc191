"""capture.sync: frame offsets from motion energy and audio, per-camera verdicts, take.json update."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import capture.jsonfile
from capture.errors import CameraError, InputError
from capture.sync import (
    GEO_BASIN,
    _motion_one,
    _pick_peak,
    audio_envelope,
    estimate_offsets,
    estimate_sync,
    motion_energy,
    motion_signals,
    normalized_xcorr,
    sync_take,
)
from capture.take import Take

TRUE = {"a": 0, "b": 7, "c": -12}


# ----------------------------------------------------------------------------- correlation


def _brute(a, b, max_lag, min_overlap):
    out = []
    for d in range(-max_lag, max_lag + 1):
        pairs = [(a[u], b[u - d]) for u in range(len(a)) if 0 <= u - d < len(b)]
        if len(pairs) < max(2, min_overlap):
            out.append(np.nan)
            continue
        x, y = np.array(pairs).T
        if x.std() < 1e-9 or y.std() < 1e-9:
            out.append(np.nan)
            continue
        out.append(np.corrcoef(x, y)[0, 1])
    return np.array(out)


@settings(max_examples=60, deadline=None)
@given(
    st.integers(5, 60), st.integers(5, 60), st.integers(0, 30), st.integers(2, 10), st.integers(0, 2**31 - 1)
)
def test_normalized_xcorr_is_pearson_per_lag(n, m, max_lag, min_overlap, seed):
    rng = np.random.default_rng(seed)
    a, b = rng.normal(size=n) * 5 + 3, rng.normal(size=m)
    lags, r = normalized_xcorr(a, b, max_lag, min_overlap=min_overlap)
    ref = _brute(a, b, max_lag, min_overlap)
    sel = (lags >= -max_lag) & (lags <= max_lag)
    assert lags.tolist() == [d for d in range(-max_lag, max_lag + 1) if -m < d < n]
    ref = ref[[d + max_lag for d in lags[sel]]]
    assert np.array_equal(np.isnan(r), np.isnan(ref))
    assert np.allclose(r[~np.isnan(r)], ref[~np.isnan(ref)], atol=1e-9)


def test_normalized_xcorr_finds_a_known_shift():
    rng = np.random.default_rng(0)
    base = rng.normal(size=300)
    a = base[20:220]  # a[u] = base[u + 20]
    b = base[33:233]  # b[u] = base[u + 33]  -> a[u] = b[u - 13]
    lags, r = normalized_xcorr(a, b, 40)
    lag, peak, ratio, edge, vertex = _pick_peak(lags, r)
    assert lag == 13 and peak == pytest.approx(1.0) and ratio > 3 and not edge and abs(vertex) < 0.1
    with pytest.raises(InputError):
        normalized_xcorr(a[:1], b, 3)


def test_pick_peak_flags_periodic_and_edge_peaks():
    lags = np.arange(-20, 21)
    periodic = np.cos(2 * np.pi * lags / 10)
    _, _, ratio, _, _ = _pick_peak(lags, periodic)
    assert ratio < 1.05
    rising = lags / 20.0
    assert _pick_peak(lags, rising)[3]  # at the edge


def test_unrelated_signals_are_never_reported_as_synced():
    """Chance peaks of autocorrelated noise do not pass as offsets (the Bartlett bound)."""
    rng = np.random.default_rng(11)
    passed = 0
    for k in range(300):
        n = int(rng.integers(80, 300))
        w = rng.normal(size=(2, n + 1))
        a, b = w[0, 1:] + w[0, :-1], w[1, 1:] + w[1, :-1]  # like frame-difference noise
        passed += _motion_one("x", a, b, 30.0, n // 4, 0.3, 1.3)[0].ok
    assert passed == 0


def test_related_signals_sync_with_noise():
    rng = np.random.default_rng(12)
    events = np.convolve(rng.exponential(size=400) * (rng.random(400) < 0.2), np.ones(4), "same")
    ref = events[50:250] + rng.normal(0, 0.3, 200)
    cam = 0.5 * events[41:241] + rng.normal(0, 0.3, 200)  # cam[u] = ref[u - 9] in events
    res, _ = _motion_one("x", ref, cam, 30.0, 40, 0.3, 1.3)
    assert res.ok and res.offset == 9


# ----------------------------------------------------------------------------- motion


def test_motion_energy_shape_and_scale(sync_take_dir):
    e = motion_energy(sync_take_dir / "videos" / "a.mp4")
    assert e.shape == (119,) and e.dtype == np.float64
    assert np.all(e >= 0) and e.max() > 1.0  # shapes move


def test_motion_sync_recovers_the_offsets_exactly(sync_take_dir):
    take = Take.open(sync_take_dir)
    assert estimate_offsets(take) == TRUE
    res = estimate_sync(take, method="motion")
    assert {c: r.offset for c, r in res.items()} == TRUE
    assert res["a"].method == "reference"
    for c in "bc":
        assert res[c].method == "motion" and res[c].ok
        assert res[c].peak > 0.45 and res[c].confidence > 1.3
        assert abs(res[c].offset_exact - TRUE[c]) < 0.3


def test_motion_signals_centroids_follow_the_moving_shapes(sync_take_dir):
    e, c = motion_signals(sync_take_dir / "videos" / "a.mp4")
    assert np.array_equal(e, motion_energy(sync_take_dir / "videos" / "a.mp4"))
    assert c.shape == (119, 2)
    ok = np.isfinite(c[:, 0])
    assert ok.mean() > 0.9 and np.all(c[ok] >= -0.5) and np.all(c[ok, 0] < 320) and np.all(c[ok, 1] < 240)
    assert np.nanstd(c[:, 0]) > 5.0  # it moves with the shapes


def test_a_clear_rig_geometry_settles_the_offsets(sync_take_dir):
    """With a rig that clearly prefers lags (a stub here), the offset is the motion-energy peak
    within GEO_BASIN frames of the rig's lag (tests/markerless/test_sync_with_rig.py has it
    override what motion energy chose alone); where no such peak stands out, the camera is not
    synced; an unclear rig leaves motion energy's verdicts as they were."""
    take = Take.open(sync_take_dir)
    seen = {}

    def clear(cents, ref, max_offset, shift=0):
        seen.update(ref=ref, cams=sorted(cents), n=len(cents["a"]), max_offset=max_offset)
        return {c: {"offset": TRUE[c] + shift, "margin": 2.0, "cost_m": 0.01} for c in cents if c != ref}

    res = estimate_sync(take, method="motion", geometry=clear)
    assert seen == {"ref": "a", "cams": ["a", "b", "c"], "n": 119, "max_offset": 30}
    assert {c: r.offset for c, r in res.items()} == TRUE
    assert all(res[c].ok and res[c].method == "motion+rig" and "motion energy alone" not in res[c].message for c in "bc")
    res = estimate_sync(take, method="motion", geometry=lambda *a: clear(*a, shift=GEO_BASIN))
    assert {c: r.offset for c, r in res.items()} == TRUE  # motion energy's exact frame within the basin
    res = estimate_sync(take, method="motion", geometry=lambda *a: clear(*a, shift=10))
    for c in "bc":  # a clear rig lag where motion energy has no peak: not settled, never a guess
        assert not res[c].ok and res[c].offset is None and "no clear peak within 2 frames" in res[c].message
    unclear = estimate_sync(take, method="motion", geometry=lambda cents, ref, m: {c: {"offset": 3, "margin": 1.05, "cost_m": 0.2} for c in cents if c != ref})
    assert {c: r.offset for c, r in unclear.items()} == TRUE
    assert all(unclear[c].method == "motion" and "does not settle it" in unclear[c].message for c in "bc")
    unused = estimate_sync(take, method="motion", geometry=lambda *a: {})  # e.g. two cameras
    assert {c: r.offset for c, r in unused.items()} == TRUE and all("rig was not used" in unused[c].message for c in "bc")


def test_offsets_are_take_frame_semantics(sync_take_dir, synth):
    """With the estimated offsets, every camera's take frame t shows the same event."""
    from capture.frames import TakeReader

    take = Take.open(sync_take_dir).with_offsets(estimate_offsets(Take.open(sync_take_dir)))
    scene = synth.Scene(3, min(-o for o in TRUE.values()) - 2, max(120 - o for o in TRUE.values()) + 2)
    with TakeReader(take) as tr:
        for t in (12, 50, 100):
            for view, c in enumerate("abc"):
                want = synth.render(scene, t, view).astype(int)
                assert np.abs(tr.read(c, t).astype(int) - want).mean() < 6.0, (c, t)


def test_sync_take_writes_offsets_keeping_other_fields(sync_take_dir, tmp_path):
    dst = shutil.copytree(sync_take_dir, tmp_path / "T")
    before = json.loads((dst / "take.json").read_text())
    res = sync_take(dst)
    json.dumps(res, allow_nan=False)  # JSON-ready, no NaN
    assert res["ok"] and res["written"] and res["frame_offsets"] == TRUE and res["reference"] == "a"
    after = json.loads((dst / "take.json").read_text())
    assert after["frame_offsets"] == TRUE
    assert {k: v for k, v in after.items() if k != "frame_offsets"} == {k: v for k, v in before.items() if k != "frame_offsets"}
    assert list(after) == list(before)  # field order kept
    assert Take.open(dst).frame_offsets == TRUE


def test_sync_take_dry_run_does_not_write(sync_take_dir, tmp_path):
    dst = shutil.copytree(sync_take_dir, tmp_path / "T")
    text = (dst / "take.json").read_text()
    res = sync_take(dst, write=False, method="motion", max_offset=15, progress=True)
    assert res["ok"] and not res["written"] and res["frame_offsets"] == TRUE
    assert (dst / "take.json").read_text() == text


def test_sync_take_is_atomic(sync_take_dir, tmp_path, monkeypatch):
    dst = shutil.copytree(sync_take_dir, tmp_path / "T")
    text = (dst / "take.json").read_text()

    def fail(*a, **k):
        raise OSError("disk full")

    # the write fails after the temporary file got its bytes, before the rename
    monkeypatch.setattr(capture.jsonfile.os, "fsync", fail)
    with pytest.raises(OSError):
        sync_take(dst)
    assert (dst / "take.json").read_text() == text
    assert sorted(p.name for p in dst.iterdir()) == ["take.json", "videos"]  # no temp file left


def test_sync_take_without_take_json_creates_it(sync_take_dir, tmp_path):
    dst = shutil.copytree(sync_take_dir, tmp_path / "T")
    (dst / "take.json").unlink()
    res = sync_take(dst)
    assert res["written"] and Take.open(dst).frame_offsets == TRUE


def test_small_max_offset_is_reported_not_wrong(sync_take_dir):
    res = estimate_sync(Take.open(sync_take_dir), max_offset=8)
    assert res["b"].ok and res["b"].offset == 7
    assert not res["c"].ok and res["c"].offset is None  # true -12 lies outside +-8
    assert "'c'" in res["c"].message


# ----------------------------------------------------------------------------- ambiguity


@pytest.fixture(scope="module")
def ambiguous_take(tmp_path_factory, synth):
    """a and b see the scene; c's view is static (no motion at all); d sees a strictly periodic motion."""
    root = tmp_path_factory.mktemp("amb") / "T"
    synth.write_sync_take(root, {"a": 0, "b": 5}, n=120, seed=5)
    static = tmp_path_factory.mktemp("amb_static")
    synth.write_sync_take(static, {"c": 0}, n=120, seed=5, static=True)
    shutil.copy(static / "videos" / "c.mp4", root / "videos" / "c.mp4")
    periodic = tmp_path_factory.mktemp("amb_periodic")
    _write_periodic(periodic / "d.mp4", synth)
    shutil.copy(periodic / "d.mp4", root / "videos" / "d.mp4")
    doc = json.loads((root / "take.json").read_text())
    doc["cameras"] = ["a", "b", "c", "d"]
    doc["frame_offsets"] = {"a": 0, "b": 0, "c": 0, "d": 0}
    (root / "take.json").write_text(json.dumps(doc))
    return root


def _write_periodic(path: Path, synth):
    from capture.video import VideoWriter

    scene = synth.Scene(5, -40, 160)
    period = 10
    scene.pos[:] = scene.pos[np.arange(len(scene.pos)) % period]
    scene.col[:] = scene.col[0]
    with VideoWriter(path, 30, (320, 240), preset="ultrafast", crf=23) as w:
        for v in range(120):
            w.write(synth.render(scene, v, 3))


def test_ambiguous_cameras_are_reported_by_name(ambiguous_take, tmp_path):
    take = Take.open(ambiguous_take)
    res = estimate_sync(take)
    assert res["b"].ok and res["b"].offset == 5
    for c in "cd":
        assert not res[c].ok and res[c].offset is None, res[c]
        assert f"camera '{c}'" in res[c].message
    with pytest.raises(CameraError) as e:
        estimate_offsets(take)
    assert "camera 'c'" in str(e.value) and "camera 'd'" in str(e.value) and "camera 'b'" not in str(e.value)
    # sync_take refuses to write a partial result unless forced
    dst = shutil.copytree(ambiguous_take, tmp_path / "T")
    text = (dst / "take.json").read_text()
    out = sync_take(dst)
    assert not out["ok"] and not out["written"] and "c" in out["message"] and "d" in out["message"]
    assert (dst / "take.json").read_text() == text
    assert out["frame_offsets"] == {"a": 0, "b": 5, "c": None, "d": None}
    json.dumps(out, allow_nan=False)
    forced = sync_take(dst, force=True)
    assert forced["written"]
    assert Take.open(dst).frame_offsets == {"a": 0, "b": 5, "c": 0, "d": 0}  # c, d keep their old offsets


def test_missing_and_unreadable_cameras_are_reported(sync_take_dir, tmp_path):
    dst = shutil.copytree(sync_take_dir, tmp_path / "T")
    (dst / "videos" / "b.mp4").unlink()
    data = (dst / "videos" / "c.mp4").read_bytes()
    (dst / "videos" / "c.mp4").write_bytes(data[: len(data) // 2])
    out = sync_take(dst)
    assert not out["ok"] and not out["written"]
    assert "camera 'b'" in out["cameras"]["b"]["message"] and "camera 'c'" in out["cameras"]["c"]["message"]
    assert out["cameras"]["a"]["ok"]
    # reference broken: everyone is told
    (dst / "videos" / "a.mp4").unlink()
    res = estimate_sync(Take.open(dst, require_videos=False))
    assert not any(r.ok for r in res.values())
    assert "reference camera 'a'" in res["c"].message or "camera 'c'" in res["c"].message


# ----------------------------------------------------------------------------- audio


@pytest.fixture(scope="module")
def audio_take(tmp_path_factory, synth):
    """Static views (motion says nothing) with noise-burst audio shifted by the true offsets."""
    return synth.write_sync_take(tmp_path_factory.mktemp("audio") / "T", TRUE, n=90, static=True, audio_rate=16000)


def test_audio_envelope(audio_take):
    env, start = audio_envelope(audio_take / "videos" / "a.mp4")
    assert env.ndim == 1 and abs(len(env) - 3000) <= 70  # 3 s at 1 kHz (AAC frame padding)
    assert abs(start) < 0.05 and env.max() > 10 * np.median(env)  # bursts stand out


def test_audio_sync_recovers_the_offsets(audio_take):
    take = Take.open(audio_take)
    res = estimate_sync(take)  # auto: every video has audio
    assert {c: r.offset for c, r in res.items()} == TRUE
    assert res["b"].method == res["c"].method == "audio"
    for c in "bc":
        assert abs(res[c].offset_exact - TRUE[c]) < 0.1
    assert estimate_offsets(take, method="audio") == TRUE
    # the same take by motion: static views, so every camera is reported, none guessed
    motion = estimate_sync(take, method="motion")
    assert not motion["b"].ok and not motion["c"].ok


def test_audio_method_needs_audio(sync_take_dir):
    with pytest.raises(CameraError, match="'a'.*no audio"):
        estimate_sync(Take.open(sync_take_dir), method="audio")
    with pytest.raises(InputError):
        estimate_sync(Take.open(sync_take_dir), method="psychic")


# ----------------------------------------------------------------------------- more data


@pytest.mark.parametrize("seed", [0, 1, 2, 4, 6])
def test_motion_sync_other_scenes(tmp_path, synth, seed):
    root = synth.write_sync_take(tmp_path / "T", TRUE, n=120, seed=seed)
    assert estimate_offsets(Take.open(root)) == TRUE


@pytest.mark.realdata
def test_real_four_camera_recording_is_frame_aligned(data_real):
    """caliscope's 4-camera ChArUco recording: timestamps.csv gives frame_index == sync_index
    for every camera, so the true offsets are 0. At 6 fps with a hand-held board the motion
    signal is coarse: cameras may be reported ambiguous, but none may get a wrong offset."""
    d = data_real / "calibration" / "caliscope_charuco_4cam" / "calibration" / "extrinsic"
    take = Take.from_videos([d / f"cam_{i}.mp4" for i in range(4)])
    res = estimate_sync(take)
    ok = [c for c, r in res.items() if r.ok and c != "cam_0"]
    assert len(ok) >= 2, {c: r.message for c, r in res.items()}
    assert all(res[c].offset == 0 for c in ok), {c: r.message for c, r in res.items()}
