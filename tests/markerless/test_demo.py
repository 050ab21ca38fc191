"""The bundled synthetic take and `markerless demo` on it."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from markerless.demo import BUNDLED_TAKE


def _tree(root: Path) -> dict:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_bundled_take_is_small_and_complete():
    files = _tree(BUNDLED_TAKE)
    assert sum(len(v) for v in files.values()) < 20e6
    for name in ["take.json", "truth/rig.json", "truth/boards.json", "truth/body.json", "truth/face.json"]:
        assert name in files, name
    assert sum(k.startswith("videos/") for k in files) == 4 and sum(k.startswith("calib/") for k in files) == 4


def test_demo_runs_and_writes_summary(tmp_path):
    r = subprocess.run([sys.executable, "-m", "markerless", "demo", "-o", str(tmp_path)], capture_output=True,
                       text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["format"] == "markerless.demo"
    assert summary["steps"]["take"]["problems"] == []


def _close(a, b, path: str = "") -> list[str]:
    """Paths where two parsed JSON values differ beyond float rounding (relative 1e-9)."""
    if isinstance(a, dict) and isinstance(b, dict):
        if sorted(a) != sorted(b):
            return [path or "/"]
        return [d for k in a for d in _close(a[k], b[k], f"{path}/{k}")]
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [path or "/"]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in _close(x, y, f"{path}/{i}")]
    if isinstance(a, float) or isinstance(b, float):
        ok = isinstance(a, (int, float)) and isinstance(b, (int, float)) and abs(a - b) <= 1e-9 * max(abs(a), abs(b), 1.0)
        return [] if ok else [path]
    return [] if a == b else [path]


def _frames(path: Path) -> list:
    import numpy as np

    from capture.video import VideoReader

    with VideoReader(path) as r:
        return [np.asarray(f, dtype=np.int16) for f in r]


@pytest.mark.slow
def test_bundled_take_regenerates(tmp_path, repo_root):
    """`make data-synthetic` reproduces data-synthetic/demo: byte for byte on the machine that made
    it; elsewhere its numbers to float rounding and its videos to a fraction of a grey level.

    Floating-point results differ in the last bits between CPUs (numpy's and OpenCV's SIMD paths
    for sin, exp and friends): seen on a 2-core AMD EPYC against the Xeon that wrote the take,
    where truth/rig.json, boards.json, face.json and one video differed in bytes only.
    """
    import numpy as np

    spec = repo_root / "data-synthetic" / "scenes" / "demo.json"
    r = subprocess.run([sys.executable, "-m", "markerless", "synth", "--spec", str(spec), "-o", str(tmp_path / "d")],
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    a, b = _tree(BUNDLED_TAKE), _tree(tmp_path / "d")
    assert sorted(a) == sorted(b)
    for k in (k for k in a if a[k] != b[k]):
        if k.endswith(".json"):
            assert _close(json.loads(a[k]), json.loads(b[k])) == [], k
        elif k.endswith(".mp4"):
            fa, fb = _frames(BUNDLED_TAKE / k), _frames(tmp_path / "d" / k)
            assert len(fa) == len(fb) > 0, k
            worst = max(float(np.mean(np.abs(x - y))) for x, y in zip(fa, fb))
            assert worst < 0.5, (k, worst)
        else:
            raise AssertionError(f"{k} differs")
