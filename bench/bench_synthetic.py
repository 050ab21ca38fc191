"""Synthetic renderer: frames per second for 4 cameras, and the walk4 take's wall time (goal < 30 s)."""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _render_rate(size, n_frames=10) -> dict:
    from markerless.synthetic.presets import SynthOptions, _plan, _resolve
    from markerless.synthetic.raster import render

    p, o = _resolve(SynthOptions("walk4", size=size, seconds=n_frames / 30))
    plan = _plan(p, o)
    for cam in plan.rig.cameras:  # distortion maps are built once per camera: not part of the rate
        render(plan.frame_meshes(0)[0], cam, supersample=2)
    t0 = time.perf_counter()
    for f in range(n_frames):
        meshes, kw = plan.frame_meshes(f)
        for cam in plan.rig.cameras:
            render(meshes, cam, supersample=2, **kw)
    dt = time.perf_counter() - t0
    n = n_frames * len(plan.rig.cameras)
    return {"what": f"walk4 scene, 4 cameras {size[0]}x{size[1]}, one process", "camera_frames_per_s": n / dt,
            "take_frames_per_s": n_frames / dt}


def _synth_time(preset: str, **kw) -> dict:
    from markerless.synthetic.presets import SynthOptions, synthesize

    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        s = synthesize(Path(d) / "t", SynthOptions(preset, **kw))
        dt = time.perf_counter() - t0
        mb = sum(f.stat().st_size for f in (Path(d) / "t").rglob("*") if f.is_file()) / 1e6
    return {"what": f"markerless synth --preset {preset} {kw}", "seconds": dt, "frames": s["frames"],
            "board_frames": s["calibration_frames"], "MB": mb, "goal": "< 30 s" if preset == "walk4" else ""}


def run() -> dict:
    return {
        "Renderer rate (supersample 2, lens distortion on)": [_render_rate((320, 240)), _render_rate((640, 480), 5)],
        "Whole takes (render + H.264 + truth, all CPUs)": [
            _synth_time("walk4", size=(320, 240), seconds=2.0, fps=30.0),
            _synth_time("calib-stereo"),
        ],
    }


if __name__ == "__main__":
    from run import table

    for title, rows in run().items():
        print(table(title, rows))
