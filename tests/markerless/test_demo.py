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


@pytest.mark.slow
def test_bundled_take_regenerates_bit_for_bit(tmp_path, repo_root):
    """`make data-synthetic` reproduces data-synthetic/demo exactly."""
    spec = repo_root / "data-synthetic" / "scenes" / "demo.json"
    r = subprocess.run([sys.executable, "-m", "markerless", "synth", "--spec", str(spec), "-o", str(tmp_path / "d")],
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    a, b = _tree(BUNDLED_TAKE), _tree(tmp_path / "d")
    assert sorted(a) == sorted(b)
    diff = [k for k in a if a[k] != b[k]]
    assert diff == []
