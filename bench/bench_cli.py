"""Start-up time of the command line: `markerless --help` must stay under 0.5 s."""

from __future__ import annotations

import statistics
import subprocess
import sys
import time
from pathlib import Path

TITLE = "CLI start-up (`markerless --help`, wall time over 10 runs)"
REPO = Path(__file__).resolve().parents[1]


def _time(args: list[str], n: int = 10) -> list[float]:
    ts = []
    for _ in range(n):
        t0 = time.perf_counter()
        subprocess.run(args, cwd=REPO, capture_output=True, check=True)
        ts.append(time.perf_counter() - t0)
    return ts


def run() -> list[dict]:
    exe = Path(sys.executable).with_name("markerless")
    rows = []
    for label, args in [
        ("python -c pass (floor)", [sys.executable, "-c", "pass"]),
        ("markerless --help", [str(exe), "--help"]),
        ("markerless sync --help", [str(exe), "sync", "--help"]),
    ]:
        ts = _time(args)
        rows.append({"command": label, "median_s": statistics.median(ts), "max_s": max(ts), "goal": "< 0.5 s" if "markerless" in label else ""})
    return rows


if __name__ == "__main__":
    sys.path.insert(0, str(REPO / "bench"))
    from run import table

    print(table(TITLE, run()))
