"""markerless synth: presets, option checking, determinism and the exactness of the truth files."""

import subprocess
import sys
from pathlib import Path

import pytest

from calibration.rig import read_rig
from capture.errors import FileFormatError, InputError
from capture.take import Take
from markerless.synthetic.presets import PRESETS, SynthOptions, _plan, _resolve, parse_size, synthesize
from tracking.body.bodyfile import read_body


def _run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "markerless", *args], capture_output=True, text=True, timeout=300, cwd=cwd)


def test_parse_size():
    assert parse_size("320x240") == (320, 240)
    assert parse_size(" 64X48 ") == (64, 48)
    for bad in ["0x0", "320", "321x240", "-2x4", "axb", "100000x2"]:
        with pytest.raises(InputError, match="e.g. 320x240"):
            parse_size(bad)


@pytest.mark.parametrize(
    "opts, message",
    [
        (SynthOptions("nope"), "unknown preset 'nope'; choose one of: calib-stereo"),
        (SynthOptions("bvh4"), "needs --motion"),
        (SynthOptions("face-mono", cameras=3), "exactly 1 camera"),
        (SynthOptions("walk4", seconds=0), "--seconds"),
        (SynthOptions("walk4", noise=-1), "--noise"),
        (SynthOptions("walk4", seed=-3), "seed"),
        (SynthOptions("face-mono", motion=Path("x.bvh")), "no body"),
    ],
)
def test_bad_options_write_nothing(tmp_path, opts, message):
    out = tmp_path / "take"
    with pytest.raises(InputError, match=message):
        synthesize(out, opts)
    assert list(tmp_path.iterdir()) == []


def test_unreadable_bvh_writes_nothing(tmp_path):
    bad = tmp_path / "bad.bvh"
    bad.write_text("HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 2 Xposition Wobble\n")
    with pytest.raises(FileFormatError, match="bad.bvh"):
        synthesize(tmp_path / "take", SynthOptions("bvh4", motion=bad, seconds=0.1))
    with pytest.raises(FileFormatError, match="not found"):
        synthesize(tmp_path / "take", SynthOptions("bvh4", motion=tmp_path / "missing.bvh", seconds=0.1))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.bvh"]


def test_cli_errors_exit_2_and_write_nothing(tmp_path):
    for args, msg in [
        (["--preset", "walk4", "--size", "0x0"], "320x240"),
        (["--preset", "walk4", "--seed", "abc"], "abc"),
        (["--preset", "nope"], "nope"),
        (["--preset", "bvh4", "--motion", str(tmp_path / "none.bvh")], "none.bvh"),
    ]:
        r = _run("synth", *args, "-o", str(tmp_path / "t"))
        assert r.returncode == 2, (args, r.stderr)
        assert msg in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "t").exists()


def test_existing_take_not_overwritten(tmp_path):
    out = tmp_path / "take"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    with pytest.raises(InputError, match="not empty"):
        synthesize(out, SynthOptions("walk4", cameras=2, size=(64, 48), seconds=0.1))
    assert (out / "keep.txt").read_text() == "mine"


def _tree_bytes(root: Path) -> dict:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_same_seed_same_bytes_and_take_layout(tmp_path):
    opts = SynthOptions("walk4", seed=3, cameras=2, size=(96, 64), seconds=0.1, fps=30)
    a = synthesize(tmp_path / "a", opts, workers=2)
    synthesize(tmp_path / "b", opts, workers=1)
    assert a["frames"] == 3
    ta, tb = _tree_bytes(tmp_path / "a"), _tree_bytes(tmp_path / "b")
    assert set(ta) == {"take.json", "videos/cam0.mp4", "videos/cam1.mp4", "truth/rig.json", "truth/body.json"}
    assert ta == tb
    c = _tree_bytes(Path(synthesize(tmp_path / "c", SynthOptions("walk4", seed=4, cameras=2, size=(96, 64), seconds=0.1))["take"]))
    assert c["videos/cam0.mp4"] != ta["videos/cam0.mp4"]
    take = Take.open(tmp_path / "a")
    assert take.cameras == ("cam0", "cam1") and take.fps == 30
    assert read_rig(tmp_path / "a" / "truth" / "rig.json").names == ("cam0", "cam1")


def test_board_videos_rendered_one_camera_per_worker_are_the_same_bytes(tmp_path, monkeypatch):
    """Board videos go one camera per worker process; the bytes match the one-process render,
    and the progress bar (fed by the workers through a queue) counts every camera's frames."""
    from markerless.synthetic import presets

    class Bar:
        def __init__(self, enabled, total, label):
            self.total, self.label, self.done, self.stopped = total, label, 0, False

        def advance(self, task):
            self.done += 1

        def stop(self):
            self.stopped = True

    bars = []
    monkeypatch.setattr(presets, "_progress", lambda *a: bars.append(Bar(*a)) or bars[-1])
    opts = SynthOptions("calib-ring4", seed=2, cameras=3, size=(160, 120), calib_frames=4)
    synthesize(tmp_path / "a", opts, workers=2, progress=True)
    assert [(b.total, b.done, b.stopped) for b in bars] == [(12, 12, True)]
    assert bars[0].label == "rendering 4 board frames x 3 cameras"
    synthesize(tmp_path / "b", opts, workers=1)
    ta, tb = _tree_bytes(tmp_path / "a"), _tree_bytes(tmp_path / "b")
    assert {k for k in ta if k.startswith("calib/")} == {"calib/cam0.mp4", "calib/cam1.mp4", "calib/cam2.mp4"}
    assert ta == tb
    assert len({ta[f"calib/cam{i}.mp4"] for i in range(3)}) == 3


def test_walk4_truth_joints_land_on_body_pixels(tmp_path):
    """Every projected truth joint inside the image falls on the rendered body (joints are inside it)."""
    from markerless.synthetic.raster import render

    opts = SynthOptions("walk4", seed=1, size=(320, 240), seconds=0.3, fps=30)
    synthesize(tmp_path / "w", opts, workers=2)
    truth = read_body(tmp_path / "w" / "truth" / "body.json")
    rig = read_rig(tmp_path / "w" / "truth" / "rig.json")
    p, o = _resolve(opts)
    plan = _plan(p, o)
    checked = 0
    for f in (0, 4, 8):
        meshes, kw = plan.frame_meshes(f)
        body_ids = {i for i, m in enumerate(meshes) if not m.name.startswith(("floor", "wall"))}
        for cam in rig.cameras:
            res = render(meshes, cam, supersample=1, **kw)
            px = cam.project_world(truth.joints_world_m[f])
            W, H = cam.image_size
            for j, (u, v) in enumerate(px):
                if not (2 <= u < W - 2 and 2 <= v < H - 2):
                    continue
                ids = res.mesh_id[int(v) - 1 : int(v) + 2, int(u) - 1 : int(u) + 2]
                assert set(ids.ravel().tolist()) & body_ids, (f, cam.name, truth.motion.skeleton.joint_names[j])
                checked += 1
    assert checked > 150


@pytest.mark.slow
def test_face_and_calib_presets_render(tmp_path):
    for name in ("face-mono", "calib-stereo"):
        s = synthesize(tmp_path / name, SynthOptions(name, size=(160, 120), seconds=0.2, calib_frames=3), workers=2)
        assert (tmp_path / name / "take.json").is_file()
        if PRESETS[name].board:
            assert s["calibration_frames"] == 3
            assert (tmp_path / name / "truth" / "boards.json").is_file()
        else:
            assert (tmp_path / name / "truth" / "face.json").is_file()
