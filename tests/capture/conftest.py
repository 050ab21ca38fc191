"""Small synthetic videos and takes for the capture tests (written with capture.video.VideoWriter)."""

from __future__ import annotations

import functools
from fractions import Fraction
from pathlib import Path

import av
import cv2
import numpy as np
import pytest

from capture.jsonfile import write_json
from capture.video import VideoWriter

W, H = 320, 240
N_BITS = 10


def index_frame(i: int, *, w: int = W, h: int = H, seed: int = 0) -> np.ndarray:
    """A BGR frame whose left part encodes ``i`` in N_BITS black/white bars (robust to H.264),
    with a fixed textured background on the right."""
    img = np.zeros((h, w, 3), np.uint8)
    bar = w // (2 * N_BITS)
    for b in range(N_BITS):
        if (i >> b) & 1:
            img[:, b * bar : (b + 1) * bar] = 255
    rng = np.random.default_rng(seed)
    img[:, w // 2 :] = rng.integers(0, 256, (h, w - w // 2, 3), dtype=np.uint8) // 2 + 60
    cv2.circle(img, (w // 2 + 20 + (3 * i) % (w // 2 - 40), h // 2), 15, (0, 0, 255), -1)
    return img


def decode_index(img: np.ndarray) -> int:
    """Inverse of :func:`index_frame` (works on BGR or grey, any size)."""
    g = img if img.ndim == 2 else img.mean(axis=2)
    w = g.shape[1]
    bar = w / (2 * N_BITS)
    v = 0
    for b in range(N_BITS):
        col = g[:, int(b * bar + bar * 0.3) : int(b * bar + bar * 0.7) + 1]
        if col.mean() > 128:
            v |= 1 << b
    return v


def write_index_video(path: Path, n: int, *, fps=30, gop=None, seed=0, **kw) -> Path:
    with VideoWriter(path, fps, (W, H), gop=gop, preset="veryfast", **kw) as w:
        for i in range(n):
            w.write(index_frame(i, seed=seed))
    return path


def write_take(root: Path, lengths: dict[str, int], offsets: dict[str, int] | None = None, fps=30, extra=None) -> Path:
    """A take folder whose camera c's video frame v shows index v."""
    (root / "videos").mkdir(parents=True, exist_ok=True)
    for k, (c, n) in enumerate(lengths.items()):
        write_index_video(root / "videos" / f"{c}.mp4", n, fps=fps, seed=k)
    doc = {
        "format": "markerless.take",
        "version": 1,
        "fps": fps,
        "cameras": list(lengths),
        "frame_offsets": dict(offsets or {}),
    }
    doc.update(extra or {})
    write_json(root / "take.json", doc)
    return root


# ----------------------------------------------------------------------------- moving shapes


class Scene:
    """A timeline of events: shapes that start and stop moving and change colour.

    ``state(e)`` gives every shape's normalised position (0..1), size and colour index at
    event time ``e`` (integer, any sign). Cameras render it with their own view.
    """

    def __init__(self, seed: int, e_min: int, e_max: int, n_shapes: int = 5):
        rng = np.random.default_rng(seed)
        self.e_min, self.e_max = e_min, e_max
        T = e_max - e_min
        self.pos = np.zeros((T, n_shapes, 2))
        self.col = np.zeros((T, n_shapes), int)
        self.kind = rng.integers(0, 2, n_shapes)
        self.size = rng.uniform(0.06, 0.14, n_shapes)
        for s in range(n_shapes):
            p = rng.uniform(0.2, 0.8, 2)
            v = np.zeros(2)
            c = int(rng.integers(0, 6))
            left = 0
            for t in range(T):
                if left == 0:  # new segment: rest or move, random duration
                    left = int(rng.integers(3, 16))
                    v = 0 * v if rng.random() < 0.45 else rng.uniform(-0.025, 0.025, 2)
                if rng.random() < 0.04:
                    c = (c + int(rng.integers(1, 6))) % 6
                p = p + v
                for k in range(2):  # bounce off the borders
                    if p[k] < 0.1 or p[k] > 0.9:
                        v[k] = -v[k]
                        p[k] = np.clip(p[k], 0.1, 0.9)
                self.pos[t, s] = p
                self.col[t, s] = c
                left -= 1


PALETTES = np.array(
    [[(40, 40, 220), (40, 200, 40), (220, 60, 40), (0, 200, 220), (200, 0, 200), (230, 230, 230)]], np.uint8
)


@functools.lru_cache(maxsize=16)
def _background(view: int, w: int, h: int) -> np.ndarray:
    rng = np.random.default_rng(1000 + view)
    return cv2.GaussianBlur(rng.integers(20, 90, (h, w, 3), dtype=np.uint8), (0, 0), 3)


def render(scene: Scene, e: int, view: int, *, w: int = W, h: int = H) -> np.ndarray:
    """Camera ``view``'s picture of event time ``e``: own mirror/scale/offset, colours and background."""
    img = _background(view, w, h).copy()
    flip = view % 2 == 1
    sx, sy = 0.7 + 0.1 * view, 0.8 - 0.05 * view
    ox, oy = 0.05 * view, 0.1
    perm = np.roll(np.arange(6), view)
    t = e - scene.e_min
    for s in range(scene.pos.shape[1]):
        x, y = scene.pos[t, s]
        if flip:
            x = 1 - x
        px, py = int((ox + sx * x) * w), int((oy + sy * y) * h)
        r = int(scene.size[s] * w * (0.8 + 0.1 * view))
        colour = tuple(int(v) for v in PALETTES[0, perm[scene.col[t, s]]])
        if scene.kind[s]:
            cv2.circle(img, (px, py), r, colour, -1)
        else:
            cv2.rectangle(img, (px - r, py - r // 2), (px + r, py + r // 2), colour, -1)
    noise = np.random.default_rng([e - scene.e_min, view]).integers(-3, 4, img.shape, dtype=np.int16)
    return np.clip(img + noise, 0, 255).astype(np.uint8)


def audio_track(burst_times_s, e_shift_s: float, n_samples: int, rate: int, seed: int) -> np.ndarray:
    """Clicks/noise bursts at event times, seen ``e_shift_s`` later on this camera's clock."""
    rng = np.random.default_rng(seed)
    x = rng.normal(0, 0.005, n_samples)  # this microphone's own hiss
    gain = rng.uniform(0.5, 1.0)
    for k, tb in enumerate(burst_times_s):
        i0 = int(round((tb + e_shift_s) * rate))
        dur = int(0.03 * rate)
        if i0 + dur <= 0 or i0 >= n_samples:
            continue
        brng = np.random.default_rng(10_000 + k)  # the same sound in every microphone
        burst = brng.normal(0, 0.4, dur) * np.exp(-np.arange(dur) / (0.008 * rate))
        a, b = max(0, i0), min(n_samples, i0 + dur)
        x[a:b] += gain * burst[a - i0 : b - i0]
    return np.clip(x, -1, 1).astype(np.float32)


def write_sync_take(
    root: Path,
    offsets: dict[str, int],
    *,
    n: int = 90,
    fps: int = 30,
    seed: int = 3,
    static: bool = False,
    audio_rate: int | None = None,
    take_json: bool = True,
    extra: dict | None = None,
) -> Path:
    """Three (or more) cameras of one moving-shapes scene; camera c's video frame v shows event v - offsets[c].

    With ``static`` the shapes never move (motion energy carries nothing); with
    ``audio_rate`` each video gets a track of noise bursts shifted by its offset.
    """
    e_min = min(-o for o in offsets.values()) - 2
    e_max = max(n - o for o in offsets.values()) + 2
    scene = Scene(seed, e_min, e_max)
    if static:
        scene.pos[:] = scene.pos[0]
        scene.col[:] = scene.col[0]
    (root / "videos").mkdir(parents=True, exist_ok=True)
    bursts = np.sort(np.random.default_rng(seed + 1).uniform(e_min / fps, e_max / fps, 9))
    for view, (c, off) in enumerate(offsets.items()):
        kw = {"audio_rate": audio_rate} if audio_rate else {}
        with VideoWriter(root / "videos" / f"{c}.mp4", fps, (W, H), preset="ultrafast", crf=23, **kw) as w:
            for v in range(n):
                w.write(render(scene, v - off, view))
            if audio_rate:
                w.write_audio(audio_track(bursts, off / fps, int(n / fps * audio_rate), audio_rate, seed=view))
    if take_json:
        doc = {
            "format": "markerless.take",
            "version": 1,
            "fps": fps,
            "cameras": list(offsets),
            "frame_offsets": {c: 0 for c in offsets},
        }
        doc.update(extra or {})
        write_json(root / "take.json", doc)
    return root


def write_vfr_video(path: Path, times_ms: list[int]) -> Path:
    """An H.264 mp4 whose frames carry the given presentation times (ms): variable frame rate."""
    c = av.open(str(path), "w")
    s = c.add_stream("libx264", rate=30)
    s.width, s.height, s.pix_fmt = W, H, "yuv420p"
    s.codec_context.time_base = Fraction(1, 1000)
    s.options = {"preset": "ultrafast"}
    for k, t in enumerate(times_ms):
        f = av.VideoFrame.from_ndarray(index_frame(k), format="bgr24")
        f.pts = int(t)
        f.time_base = Fraction(1, 1000)
        for p in s.encode(f):
            c.mux(p)
    for p in s.encode(None):
        c.mux(p)
    c.close()
    return path


@pytest.fixture(scope="session")
def gop10_video(tmp_path_factory) -> Path:
    """60 frames, keyframe every 10, B-frames on (x264 default): frame i shows index i."""
    return write_index_video(tmp_path_factory.mktemp("gop") / "gop10.mp4", 60, gop=10)


@pytest.fixture(scope="session")
def sync_take_dir(tmp_path_factory) -> Path:
    """A 3-camera moving-shapes take with true offsets a=0, b=7, c=-12 (take.json says 0)."""
    return write_sync_take(
        tmp_path_factory.mktemp("sync") / "take", {"a": 0, "b": 7, "c": -12}, n=120, extra={"note": "keep me", "session": 4}
    )


@pytest.fixture(scope="session")
def synth():
    """The helpers above, for tests (conftest modules cannot be imported under importlib mode)."""
    from types import SimpleNamespace

    return SimpleNamespace(
        W=W, H=H, index_frame=index_frame, decode_index=decode_index, write_index_video=write_index_video,
        write_take=write_take, write_sync_take=write_sync_take, write_vfr_video=write_vfr_video,
        Scene=Scene, render=render, audio_track=audio_track,
    )
