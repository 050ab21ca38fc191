"""Take iteration against a bare PyAV decode loop: 4 cameras, 640x480 H.264, 150 frames each.

The goal: iterating a take (all cameras per take frame, BGR arrays) runs at >= 90 % of the
bare PyAV rate on the same files. "bare, one file after another" is the loop a user would
write first (thread_type AUTO, ``to_ndarray(format="bgr24")``); "bare, 4 threads" decodes
the files concurrently, the upper bound for the same work. Figures are camera-frames per
second, best of ``REPEATS`` round-robin runs, and CPU time per frame (less sensitive to other
load on the machine); the videos are written once into a temporary folder.
"""

from __future__ import annotations

import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import av  # noqa: E402
import cv2  # noqa: E402
import numpy as np  # noqa: E402

from capture.frames import iter_frames  # noqa: E402
from capture.take import Take  # noqa: E402
from capture.video import VideoWriter  # noqa: E402

TITLE = "Capture: take iteration vs bare PyAV decoding (4 cameras, 640x480 H.264, 150 frames each)"
N_CAMERAS, N_FRAMES, W, H, FPS = 4, 150, 640, 480, 30
REPEATS = 7


def _frame(cam: int, i: int, rng: np.random.Generator, bg: np.ndarray) -> np.ndarray:
    img = bg.copy()
    for k in range(6):
        x = int(W * (0.5 + 0.4 * np.sin(0.05 * i * (k + 1) + cam + k)))
        y = int(H * (0.5 + 0.35 * np.cos(0.035 * i * (k + 2) + 2 * k)))
        cv2.circle(img, (x, y), 25 + 6 * k, (40 * k % 255, 255 - 30 * k, 90 + 25 * cam), -1)
    noise = rng.integers(-4, 5, img.shape, dtype=np.int16)
    return np.clip(img + noise, 0, 255).astype(np.uint8)


def write_videos(folder: Path) -> list[Path]:
    """Write the benchmark take into ``folder/videos`` (x264 preset fast, crf 20)."""
    (folder / "videos").mkdir(parents=True, exist_ok=True)
    paths = []
    for cam in range(N_CAMERAS):
        rng = np.random.default_rng(cam)
        bg = cv2.GaussianBlur(rng.integers(0, 255, (H, W, 3), dtype=np.uint8), (0, 0), 4)
        p = folder / "videos" / f"cam{cam}.mp4"
        with VideoWriter(p, FPS, (W, H), crf=20, preset="fast", deterministic=False, threads=0) as w:
            for i in range(N_FRAMES):
                w.write(_frame(cam, i, rng, bg))
        paths.append(p)
    return paths


def _decode_file(path: Path, convert: bool, hold: bool = False) -> int:
    n = 0
    kept = None
    with av.open(str(path)) as c:
        s = c.streams.video[0]
        s.thread_type = "AUTO"
        for frame in c.decode(s):
            if convert:
                if hold:
                    kept = frame.to_ndarray(format="bgr24")  # alive until the next one, as in any consumer
                else:
                    frame.to_ndarray(format="bgr24")
            n += 1
    del kept
    return n


def bare_sequential(paths, convert=True, hold=False) -> int:
    return sum(_decode_file(p, convert, hold) for p in paths)


def bare_threads(paths, convert=True, hold=False) -> int:
    counts = [0] * len(paths)

    def work(k):
        counts[k] = _decode_file(paths[k], convert, hold)

    ts = [threading.Thread(target=work, args=(k,)) for k in range(len(paths))]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    return sum(counts)


def take_iteration(take, **kw) -> int:
    n = 0
    for _, images in iter_frames(take, **kw):
        n += len(images)
    return n


def _timed(fn, *args, **kw) -> tuple[int, float, float]:
    """(camera-frames, wall seconds, process CPU seconds of all threads)."""
    c0, t0 = time.process_time(), time.perf_counter()
    n = fn(*args, **kw)
    return n, time.perf_counter() - t0, time.process_time() - c0


def run() -> list[dict]:
    """Rows: case, camera-frames, best wall seconds, frames/s, best process CPU time per
    frame (all threads), ratio of frames/s to the bare sequential loop and to the bare
    4-thread loop (both keeping each array until the next)."""
    with tempfile.TemporaryDirectory(prefix="bench_capture_") as tmp:
        folder = Path(tmp)
        paths = write_videos(folder)
        take = Take.from_videos(paths)
        cases = [
            ("bare PyAV decode only (no conversion), one file after another", bare_sequential, (paths, False), {}),
            ("bare PyAV decode + bgr24, one file after another", bare_sequential, (paths,), {}),
            ("bare PyAV decode + bgr24 kept until the next, one file after another", bare_sequential, (paths,), {"hold": True}),
            ("bare PyAV decode + bgr24, 4 threads", bare_threads, (paths,), {}),
            ("bare PyAV decode + bgr24 kept until the next, 4 threads", bare_threads, (paths,), {"hold": True}),
            ("Take iteration (iter_frames), BGR", take_iteration, (take,), {}),
            ("Take iteration, FFmpeg's decoder thread count per camera", take_iteration, (take,), {"decoder_threads": 0}),
            ("Take iteration, threads=False", take_iteration, (take,), {"threads": False}),
            ("Take iteration, grey, scale 0.5", take_iteration, (take,), {"grey": True, "scale": 0.5}),
            ("Take iteration, OpenCV backend", take_iteration, (take,), {"backend": "opencv"}),
        ]
        # Round robin, so that a burst of load from elsewhere hits every case alike.
        best = {label: (0, float("inf"), float("inf")) for label, *_ in cases}
        for _ in range(REPEATS):
            for label, fn, args, kw in cases:
                n, wall, cpu = _timed(fn, *args, **kw)
                b = best[label]
                best[label] = (n, min(b[1], wall), min(b[2], cpu))
    measured = [(label, *best[label]) for label, *_ in cases]
    seq = next(n / w for label, n, w, _ in measured if label.startswith("bare PyAV decode + bgr24 kept until the next, one"))
    thr = next(n / w for label, n, w, _ in measured if label.startswith("bare PyAV decode + bgr24 kept until the next, 4"))
    rows = []
    for label, n, wall, cpu in measured:
        fps = n / wall
        rows.append(
            {
                "case": label,
                "frames": n,
                "seconds": round(wall, 3),
                "frames_per_s": round(fps, 1),
                "cpu_us_per_frame": round(cpu / n * 1e6),
                "vs_bare_sequential": round(fps / seq, 3),
                "vs_bare_threads": round(fps / thr, 3),
            }
        )
    return rows


if __name__ == "__main__":
    sys.path.insert(0, str(REPO / "bench"))
    from run import table

    print(table(TITLE, run()))
