"""Frame offsets between a take's cameras, estimated by cross-correlation.

Two signals, both per camera and on the camera's own clock:

- motion energy: ``e[v] = mean |g[v] - g[v-1]|`` over the downscaled grey frames
  ``g`` (``v = 1 .. n-1``). Every camera sees the same events (things start and stop
  moving, lights change), so the energies match up to a shift even though the views do
  not.
- audio envelope (when every video has an audio track): the mean absolute amplitude in
  1 ms blocks (1 kHz), high-passed, placed on the time axis of the camera's video frame 0.

Camera 0 is the reference (offset 0). For every other camera the Pearson correlation
with the reference is computed at every lag within ``max_offset`` (over the overlapping
samples only, so lags with less overlap are not favoured); the best lag is the offset in
the sense of :mod:`capture.take`: take frame ``t`` of camera ``c`` is video frame
``t + offset_c``. The confidence is the peak ratio: the peak's correlation over that of
the best other local maximum outside the main lobe. A camera whose peak is weak, not
clearly above the next, or at the edge of the search range is reported (``ok`` False)
with its name rather than given a wrong offset.

What the peak ratio cannot catch: motion energy matches *the same kind of motion*, not the same
events, so a scene in which each camera sees what another saw a little earlier locks onto that
delay. A person walking a circle inside a ring of cameras is such a scene: each camera gets the
view its neighbour had a quarter lap before (a rendered ``walk4`` take of 8 s, true offsets 0:
cam3 given -31 frames, the quarter lap, at peak ratio 1.63; cam1 and cam2 reported ambiguous).
Sync those takes by audio (a clap) or by an event every camera sees at once (a flash, a jump),
or give :func:`estimate_sync` the calibrated rig's geometry (``markerless sync --rig``): the
cameras' motion triangulated at the true lags agrees in 3D, and at the quarter lap it does not
(:mod:`calibration.geometric_sync`; that take then syncs to 0, 0, 0, 0).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import av
import cv2
import numpy as np
from scipy.signal import correlate, correlation_lags

from capture.errors import CameraError, InputError, VideoError
from capture.jsonfile import read_json, write_json
from capture.take import TAKE_FORMAT, Take, probe_take, write_take_json
from capture.video import VideoReader, frame_times, probe

__all__ = [
    "CameraSync",
    "motion_energy",
    "motion_signals",
    "audio_envelope",
    "normalized_xcorr",
    "estimate_sync",
    "estimate_offsets",
    "sync_take",
]

#: Sample rate of audio envelopes, Hz.
ENVELOPE_RATE = 1000
_METHODS = ("auto", "motion", "audio")
#: Fewer changed pixels than this fraction of a frame give no motion centroid.
MIN_MOVING_FRACTION = 5e-4
#: A rig's triangulation must prefer its lag by this factor (median track disagreement
#: 5 or more frames away over at its best) to override or settle motion energy.
GEO_MIN_MARGIN = 1.2
#: Motion energy's offset is kept when within this many frames of the rig's.
GEO_BASIN = 2
#: The rig's margin compares its best lag with the best one this many frames away or more
#: (:data:`calibration.geometric_sync.MARGIN_FRAMES`).
GEO_MARGIN_FRAMES = 5
#: Standard deviations (of the correlation of unrelated signals) a peak must reach. With
#: 4.5, no pair of unrelated MA(1)/AR(1) noise series (90-300 samples) passed in 12000
#: trials (a bound of 4 / sqrt(k), which ignores autocorrelation, let 2-5 % through);
#: true peaks measured 5.0-7.8 on the synthetic and the real takes.
Z_MIN = 4.5
#: A peak whose parabolic vertex lies further than this from the best integer lag (frames)
#: is reported as falling between two offsets.
_MAX_SUBFRAME = 0.4


@dataclass(frozen=True)
class CameraSync:
    """Sync result of one camera.

    Attributes
    ----------
    camera : str
    offset : int or None
        Frame offset (video frame of take frame 0); None when not estimated.
    method : str
        ``"reference"``, ``"motion"``, ``"audio"`` or ``"none"``.
    peak : float or None
        Pearson correlation at the chosen lag, in [-1, 1].
    confidence : float or None
        Peak ratio (peak / best other local maximum, capped at 100).
    ok : bool
        The offset can be trusted.
    message : str
        What was found, naming the camera; why not when ``ok`` is False.
    offset_exact : float or None
        The offset before rounding to whole frames (parabola through the peak), frames.
    """

    camera: str
    offset: int | None
    method: str
    peak: float | None
    confidence: float | None
    ok: bool
    message: str
    offset_exact: float | None = None

    def to_dict(self) -> dict:
        return asdict(self)


# ----------------------------------------------------------------------------- signals


def motion_energy(
    path: str | os.PathLike, *, width: int = 160, backend: str = "auto", on_frame: Callable[[], None] | None = None
) -> np.ndarray:
    """Mean absolute difference between consecutive grey frames.

    Parameters
    ----------
    path : path-like
        A video.
    width : int
        Frames are downscaled to about this width first (never upscaled).
    on_frame : callable, optional
        Called after each decoded frame (progress reporting).

    Returns
    -------
    energy : (n_frames - 1,) float64, grey levels (0..255)
        ``energy[k]`` is the change from video frame ``k`` to ``k + 1``.
    """
    return motion_signals(path, width=width, backend=backend, on_frame=on_frame)[0]


def motion_signals(
    path: str | os.PathLike, *, width: int = 160, backend: str = "auto", on_frame: Callable[[], None] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Motion energy and where the motion is, from consecutive grey frames.

    Parameters
    ----------
    path, width, backend, on_frame
        As for :func:`motion_energy`.

    Returns
    -------
    energy : (n_frames - 1,) float64, grey levels (0..255)
        As :func:`motion_energy`.
    centroids : (n_frames - 1, 2) float64, pixels of the full-size video
        Mean position of the pixels that changed from frame ``k`` to ``k + 1`` by more than
        ``max(10, 4 x`` the frame's median change``)`` grey levels; NaN where fewer than
        :data:`MIN_MOVING_FRACTION` of the pixels did.
    """
    info = probe(path, backend=backend)
    scale = min(1.0, float(width) / max(1, info.width))
    energy, cents = [], []
    prev = None
    with VideoReader(path, backend=backend, grey=True, scale=scale) as r:
        for g in r:
            if prev is not None:
                d = cv2.absdiff(g, prev)
                energy.append(d.mean())
                moving = d > max(10.0, 4.0 * float(np.median(d)))
                if np.count_nonzero(moving) >= MIN_MOVING_FRACTION * d.size:
                    ys, xs = np.nonzero(moving)
                    sx, sy = info.width / d.shape[1], info.height / d.shape[0]
                    cents.append(((xs.mean() + 0.5) * sx - 0.5, (ys.mean() + 0.5) * sy - 0.5))
                else:
                    cents.append((np.nan, np.nan))
            prev = g
            if on_frame is not None:
                on_frame()
    return np.asarray(energy, dtype=np.float64), np.asarray(cents, dtype=np.float64).reshape(-1, 2)


def audio_envelope(path: str | os.PathLike, *, rate: int = ENVELOPE_RATE) -> tuple[np.ndarray, float]:
    """Audio envelope of a video's first audio track.

    Parameters
    ----------
    path : path-like
    rate : int
        Envelope sample rate, Hz.

    Returns
    -------
    envelope : (M,) float64
        Mean absolute amplitude (mono mix, full scale 1) per ``1/rate`` s block.
    start_s : float
        Time of ``envelope[0]`` relative to the video's first frame, seconds.

    Raises
    ------
    VideoError
        No audio track, or it cannot be decoded.
    """
    path = Path(path)
    sub = 8  # resample to 8 * rate, then average blocks of 8
    try:
        container = av.open(str(path))
    except av.FFmpegError as e:
        raise VideoError(f"cannot open {path}: {e}") from None
    with container:
        if not container.streams.audio:
            raise VideoError(f"{path} has no audio track")
        a = container.streams.audio[0]
        resampler = av.AudioResampler(format="flt", layout="mono", rate=rate * sub)
        chunks = []
        t0 = None
        try:
            for frame in container.decode(a):
                if t0 is None and frame.pts is not None:
                    t0 = float(frame.pts * frame.time_base)
                for rf in resampler.resample(frame):
                    chunks.append(rf.to_ndarray().reshape(-1))
            for rf in resampler.resample(None):
                chunks.append(rf.to_ndarray().reshape(-1))
        except av.FFmpegError as e:
            raise VideoError(f"{path}: decoding the audio failed: {e}") from None
    if not chunks:
        raise VideoError(f"{path}: the audio track holds no samples")
    x = np.abs(np.concatenate(chunks).astype(np.float64))
    n = len(x) // sub
    env = x[: n * sub].reshape(n, sub).mean(axis=1)
    times, _, _, _ = frame_times(path)
    v0 = float(times[0]) if len(times) else 0.0
    return env, (t0 or 0.0) - v0


def _highpass(x: np.ndarray, width: int) -> np.ndarray:
    """``x`` minus its centred moving average over ``width`` samples (shorter at the ends)."""
    x = np.asarray(x, dtype=np.float64)
    if width < 3 or len(x) < width:
        return x - x.mean()
    c = np.concatenate([[0.0], np.cumsum(x)])
    idx = np.arange(len(x))
    h = width // 2
    lo, hi = np.maximum(0, idx - h), np.minimum(len(x), idx + h + 1)
    return x - (c[hi] - c[lo]) / (hi - lo)


# ----------------------------------------------------------------------------- correlation


def normalized_xcorr(
    a: np.ndarray, b: np.ndarray, max_lag: int, *, min_overlap: int = 2
) -> tuple[np.ndarray, np.ndarray]:
    """Pearson correlation of ``a[u]`` with ``b[u - lag]`` over their overlap, per lag.

    Parameters
    ----------
    a : (n,) float
    b : (m,) float
    max_lag : int
        Lags ``-max_lag .. max_lag``.
    min_overlap : int
        Lags with fewer overlapping samples get NaN.

    Returns
    -------
    lags : (L,) int64
    r : (L,) float64
        NaN where the overlap is too short or a side is constant.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.ndim != 1 or b.ndim != 1 or len(a) < 2 or len(b) < 2:
        raise InputError("normalized_xcorr needs two 1-D signals of at least 2 samples")
    # Standardise first: the per-lag sums below subtract means, which loses digits otherwise.
    a = (a - a.mean()) / (a.std() or 1.0)
    b = (b - b.mean()) / (b.std() or 1.0)
    n, m = len(a), len(b)
    full = correlate(a, b, mode="full", method="fft" if n * m > 1 << 16 else "direct")
    lags_all = correlation_lags(n, m, mode="full")
    keep = np.abs(lags_all) <= int(max_lag)
    lags = lags_all[keep].astype(np.int64)
    sab = full[keep]
    lo = np.maximum(0, lags)
    hi = np.minimum(n, m + lags)
    k = (hi - lo).astype(np.float64)
    A = np.concatenate([[0.0], np.cumsum(a)])
    A2 = np.concatenate([[0.0], np.cumsum(a * a)])
    B = np.concatenate([[0.0], np.cumsum(b)])
    B2 = np.concatenate([[0.0], np.cumsum(b * b)])
    valid = k >= max(2, min_overlap)
    lo_c, hi_c = np.where(valid, lo, 0), np.where(valid, hi, 0)
    sa = A[hi_c] - A[lo_c]
    saa = A2[hi_c] - A2[lo_c]
    sb = B[hi_c - np.where(valid, lags, 0)] - B[lo_c - np.where(valid, lags, 0)]
    sbb = B2[hi_c - np.where(valid, lags, 0)] - B2[lo_c - np.where(valid, lags, 0)]
    with np.errstate(invalid="ignore", divide="ignore"):
        kk = np.where(valid, k, 1.0)
        cov = sab - sa * sb / kk
        va = saa - sa * sa / kk
        vb = sbb - sb * sb / kk
        r = cov / np.sqrt(va * vb)
    tiny = 1e-9 * kk
    r[~valid | (va <= tiny) | (vb <= tiny)] = np.nan
    return lags, np.clip(r, -1.0, 1.0)


def _pick_peak(lags: np.ndarray, r: np.ndarray) -> tuple[int, float, float, bool, float]:
    """(best lag, peak r, peak ratio, peak at the edge of the searched range, sub-lag vertex).

    The vertex is the parabola through the peak and its two neighbours' maximum, relative
    to the best lag (in [-0.5, 0.5]; 0 at the edge).

    The peak ratio compares the peak with the best other local maximum outside the main
    lobe (where r stays above half the peak, at least 2 lags each side); the ends of the
    range count as maxima when r rises towards them. Capped at 100.
    """
    fin = np.flatnonzero(np.isfinite(r))
    if len(fin) == 0:
        return 0, float("nan"), 0.0, False, 0.0
    lags, rr = lags[fin[0] : fin[-1] + 1], np.where(np.isfinite(r), r, -np.inf)[fin[0] : fin[-1] + 1]
    i = int(np.argmax(rr))
    peak = float(rr[i])
    left = i
    while left > 0 and rr[left - 1] > 0.5 * peak:
        left -= 1
    right = i
    while right < len(rr) - 1 and rr[right + 1] > 0.5 * peak:
        right += 1
    left, right = min(left, i - 2), max(right, i + 2)
    cand = []
    if len(rr) >= 3:
        inner = rr[1:-1]
        cand = list(np.flatnonzero((inner >= rr[:-2]) & (inner >= rr[2:])) + 1)
    if len(rr) >= 2:
        if rr[0] >= rr[1]:
            cand.append(0)
        if rr[-1] >= rr[-2]:
            cand.append(len(rr) - 1)
    cand = [j for j in cand if j < left or j > right]
    second = max((float(rr[j]) for j in cand), default=-np.inf)
    if peak <= 0:
        ratio = 0.0
    elif not np.isfinite(second) or second <= peak / 100.0:
        ratio = 100.0
    else:
        ratio = peak / second
    edge = i == 0 or i == len(rr) - 1
    vertex = 0.0
    if not edge and np.isfinite(rr[i - 1]) and np.isfinite(rr[i + 1]):
        y0, y1, y2 = rr[i - 1], rr[i], rr[i + 1]
        den = y0 - 2 * y1 + y2
        if den < 0:
            vertex = float(np.clip(0.5 * (y0 - y2) / den, -0.5, 0.5))
    return int(lags[i]), peak, float(ratio), edge, vertex


# ----------------------------------------------------------------------------- estimation


def _acf(x: np.ndarray, max_lag: int) -> np.ndarray:
    """Sample autocorrelation of ``x`` at lags 0..max_lag (FFT)."""
    x = x - x.mean()
    n = len(x)
    f = np.fft.rfft(x, 2 * n)
    ac = np.fft.irfft(f * np.conj(f))[: max_lag + 1]
    return ac / ac[0] if ac[0] > 0 else np.zeros(max_lag + 1)


def _significant_peak(min_peak: float, a: np.ndarray, b: np.ndarray, lag: int, acf_lags: int) -> float:
    """The correlation peak needed to tell a real match from chance.

    Under no relation, the correlation of two autocorrelated series over ``k`` samples has
    variance ``B / k`` with Bartlett's ``B = 1 + 2 sum_tau rho_a(tau) rho_b(tau)``; the peak
    must reach ``Z_MIN`` such standard deviations (a bound over all lags searched) and
    ``min_peak``.
    """
    k = max(2, min(len(a), len(b) + lag) - max(0, lag))
    t = int(max(1, min(acf_lags, k // 4, len(a) - 1, len(b) - 1)))
    bart = 1.0 + 2.0 * float(np.sum(_acf(a, t)[1:] * _acf(b, t)[1:]))
    return max(min_peak, Z_MIN * np.sqrt(max(bart, 1.0) / k))


def _judge(camera, method, lag, peak, ratio, edge, min_peak, min_ratio, extra="", exact=None) -> tuple[bool, str]:
    if not np.isfinite(peak):
        return False, f"camera '{camera}': no usable {method} signal (constant or too short); sync it by hand"
    if edge:
        return False, (
            f"camera '{camera}': {method} correlation is largest at the edge of the searched range (offset {lag}); "
            "if the offset can be that large, raise --max-offset (at most half the shortest video overlaps)"
        )
    if peak < min_peak or ratio < min_ratio:
        return False, (
            f"camera '{camera}': {method} correlation is ambiguous (peak {peak:.2f} at offset {lag}{extra}, "
            f"peak ratio {ratio:.2f}; need peak >= {min_peak:.2f} and ratio >= {min_ratio:.2f}); check the camera "
            "or sync it by hand"
        )
    if exact is not None and abs(exact - lag) > _MAX_SUBFRAME:
        lo = int(np.floor(exact))
        return False, (
            f"camera '{camera}': {method} correlation peaks between offsets {lo} and {lo + 1} ({exact:+.2f} frames); "
            "the cameras may not be frame-locked: sync it by hand"
        )
    return True, f"camera '{camera}': offset {lag}{extra} from {method} (peak {peak:.2f}, ratio {ratio:.2f})"


def _motion_signals(
    take: Take, cams, backend: str, width: int, infos: dict, progress: bool
) -> dict[str, np.ndarray | Exception]:
    bar = None
    if progress:
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

        bar = Progress("[progress.description]{task.description}", BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(), transient=True)
        tasks = {c: bar.add_task(f"motion energy {c}", total=infos[c].n_frames) for c in cams}
        bar.start()

    def one(c):
        cb = (lambda: bar.advance(tasks[c])) if bar is not None else None
        try:
            return motion_signals(take.video(c), width=width, backend=backend, on_frame=cb)
        except (VideoError, CameraError) as e:
            return CameraError(f"camera '{c}': {e}") if not isinstance(e, CameraError) else e

    try:
        with ThreadPoolExecutor(max_workers=min(len(cams), os.cpu_count() or 2)) as ex:
            return dict(zip(cams, ex.map(one, cams)))
    finally:
        if bar is not None:
            bar.stop()


def _audio_signals(take: Take, cams) -> dict[str, tuple[np.ndarray, float] | Exception]:
    def one(c):
        try:
            return audio_envelope(take.video(c))
        except (VideoError, CameraError) as e:
            return CameraError(f"camera '{c}': {e}") if not isinstance(e, CameraError) else e

    with ThreadPoolExecutor(max_workers=min(len(cams), os.cpu_count() or 2)) as ex:
        return dict(zip(cams, ex.map(one, cams)))


def estimate_sync(
    take: Take,
    *,
    max_offset: int | None = None,
    method: str = "auto",
    min_peak: float = 0.3,
    min_ratio: float = 1.3,
    width: int = 160,
    backend: str = "auto",
    progress: bool = False,
    geometry: Callable[[dict, str, int], dict] | None = None,
) -> dict[str, CameraSync]:
    """Estimate every camera's frame offset against camera 0, with a verdict per camera.

    Parameters
    ----------
    take : Take
    max_offset : int, optional
        Largest |offset| searched, frames. Default: a quarter of the shortest video.
    method : {"auto", "motion", "audio"}
        ``"auto"``: audio when every video has a track (motion for the cameras where audio
        is inconclusive), motion otherwise.
    min_peak, min_ratio : float
        A camera is ``ok`` only if its correlation peak and peak ratio reach these; the
        peak must also reach ``Z_MIN`` standard deviations of the correlation of unrelated
        signals with the same autocorrelation (Bartlett), and its parabolic vertex must
        lie within 0.4 frames of the integer offset.
    width : int
        Motion energy is computed on frames downscaled to about this width.
    progress : bool
        Show a rich progress bar per camera while computing motion energy.
    geometry : callable, optional
        ``geometry(centroids, reference, max_offset) -> {camera: {"offset", "margin",
        "cost_m"}}`` with ``centroids`` ``{camera: (n, 2) pixels}`` (:func:`motion_signals`):
        where the cameras' motion agrees in 3D, from a calibrated rig
        (:func:`calibration.geometric_sync.triangulation_lags`). Where it is clear it settles
        the motion-energy offsets (method ``"motion+rig"``; see :func:`_with_geometry`).

    Returns
    -------
    dict[str, CameraSync]
        In camera order. Missing or unreadable cameras are reported, not raised.
    """
    if method not in _METHODS:
        raise InputError(f"method must be one of {', '.join(_METHODS)}, not {method!r}")
    cams = take.cameras
    ref = cams[0]
    infos, broken = {}, {}
    for c in cams:
        try:
            infos[c] = probe_take(take, [c])[c]
        except CameraError as e:
            broken[c] = str(e)
    results: dict[str, CameraSync] = {}
    if ref in broken:
        for c in cams:
            msg = broken.get(c) if c == ref or c in broken else f"camera '{c}': reference camera '{ref}' is unreadable"
            results[c] = CameraSync(c, None, "none", None, None, False, msg)
        return results
    for c, msg in broken.items():
        results[c] = CameraSync(c, None, "none", None, None, False, msg)
    good = [c for c in cams if c not in broken]
    n_min = min(infos[c].n_frames for c in good)
    if max_offset is None:
        max_offset = max(1, n_min // 4)
    max_offset = int(max_offset)
    if max_offset < 1:
        raise InputError(f"max_offset must be >= 1 frame, not {max_offset}")
    fps = take.fps
    use_audio = method == "audio" or (method == "auto" and all(infos[c].has_audio for c in good))
    results[ref] = CameraSync(ref, 0, "reference", 1.0, None, True, f"camera '{ref}': reference (offset 0)")
    todo = [c for c in good if c != ref]
    if use_audio:
        no_audio = [c for c in good if not infos[c].has_audio]
        if method == "audio" and ref in no_audio:
            raise CameraError(f"camera '{ref}' (the reference) has no audio track; use method='motion'")
        sig = _audio_signals(take, [ref] + [c for c in todo if c not in no_audio])
        ref_sig = sig[ref]
        for c in todo:
            if c in no_audio:
                results[c] = CameraSync(c, None, "audio", None, None, False, f"camera '{c}': no audio track")
                continue
            s = sig[c]
            if isinstance(ref_sig, Exception) or isinstance(s, Exception):
                e = s if isinstance(s, Exception) else ref_sig
                results[c] = CameraSync(c, None, "audio", None, None, False, str(e))
                continue
            results[c] = _audio_one(c, ref_sig, s, fps, max_offset, min_peak, min_ratio)
        todo = [c for c in todo if not results[c].ok] if method == "auto" else []
    if todo:
        sig = _motion_signals(take, [ref] + todo, backend, width, infos, progress)
        ref_sig = sig[ref]
        curves = {}
        for c in todo:
            s = sig[c]
            prior = results.get(c)
            if isinstance(ref_sig, Exception) or isinstance(s, Exception):
                e = s if isinstance(s, Exception) else ref_sig
                res = CameraSync(c, None, "motion", None, None, False, str(e))
            else:
                res, curves[c] = _motion_one(c, ref_sig[0], s[0], fps, max_offset, min_peak, min_ratio)
            if prior is not None and not res.ok:
                res = CameraSync(c, None, res.method, res.peak, res.confidence, False, f"{prior.message}; {res.message}")
            results[c] = res
        if geometry is not None and curves:
            cents = {c: sig[c][1] for c in [ref, *curves]}
            geo = geometry(cents, ref, max_offset)
            for c in curves:
                if not geo:
                    results[c] = replace(results[c], message=results[c].message + " (the rig was not used: it needs 3 or more "
                                         "cameras with motion and at least 20 frames at every lag searched)")
                    continue
                results[c] = _with_geometry(results[c], *curves[c], geo.get(c))
    return {c: results[c] for c in cams}


def _with_geometry(me: CameraSync, lags: np.ndarray, r: np.ndarray, sigma: float, g: dict | None) -> CameraSync:
    """Motion energy's verdict for one camera, settled by the rig's triangulation ``g``.

    ``g``: ``offset`` (the lag at which the camera's and the others' motion, triangulated with
    the reference, agrees best), ``margin`` (how much worse the best lag 5 or more frames away
    is) and ``cost_m`` (their median disagreement there, metres). The triangulation finds the
    basin, good to a frame or two; the frame is the motion-energy correlation's peak within
    :data:`GEO_BASIN` frames of it, which must stand at least ``sigma`` (the correlation's
    noise level) above both neighbouring lags. Then that is the offset, whatever motion energy
    chose alone. An unclear ``g`` leaves the verdict as it was; a clear one without such a
    peak makes the camera not ``ok`` (its message gives the rig's lag).
    """
    c = me.camera
    if g is None or not (np.isfinite(g.get("margin", np.nan)) and g["margin"] >= GEO_MIN_MARGIN):
        note = "" if g is None else f" (the rig's triangulation does not settle it: margin {g.get('margin', float('nan')):.2f})"
        return replace(me, message=me.message + note)
    go = int(g["offset"])
    rig = (f"the cameras' motion, triangulated, agrees best at {go}: {g['cost_m']:.3f} m apart, the best lag "
           f"{GEO_MARGIN_FRAMES} or more frames away {g['margin']:.2f}x that")
    rr = np.where(np.isfinite(r), r, -np.inf)
    win = np.flatnonzero((lags >= go - GEO_BASIN) & (lags <= go + GEO_BASIN))
    k = int(win[np.argmax(rr[win])]) if win.size else -1
    prominence = rr[k] - max(rr[k - 1], rr[k + 1]) if 0 < k < len(rr) - 1 and np.isfinite(rr[[k - 1, k + 1]]).all() else -np.inf
    if not (prominence >= sigma):
        return CameraSync(c, None, "motion+rig", me.peak, me.confidence, False,
                          f"camera '{c}': {rig}, but motion energy has no clear peak within {GEO_BASIN} frames of it; "
                          "sync it by hand (or by audio)", None)
    off = int(lags[k])
    msg = f"camera '{c}': offset {off} from motion energy (peak {rr[k]:.2f}, {prominence / sigma:.1f} noise levels over its neighbours) and the rig ({rig})"
    if me.ok and me.offset != off:
        msg += f"; motion energy alone gave {me.offset}, where the triangulated motion does not agree"
    return CameraSync(c, off, "motion+rig", float(rr[k]), me.confidence, True, msg, None)


def _finite(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def _motion_one(c, ref_sig, sig, fps, max_offset, min_peak, min_ratio) -> tuple[CameraSync, tuple]:
    """Verdict for camera ``c`` from motion energies ``sig`` (its own) and ``ref_sig`` (camera 0),
    and the correlation per lag it came from with its noise level, ``(lags, r, sigma)`` (the
    standard deviation of the correlation of unrelated signals like these, Bartlett)."""
    if len(sig) < 3 or len(ref_sig) < 3:
        return CameraSync(c, None, "motion", None, None, False, f"camera '{c}': too few frames to sync"), (np.zeros(0, int), np.zeros(0), np.inf)
    lag_cap = min(max_offset, len(sig) + len(ref_sig) - 3)
    min_ov = max(3, min(len(sig), len(ref_sig)) // 2)
    hp = max(5, int(round(0.3 * fps)) | 1)  # removes drifts slower than ~1/3 s
    hs, hr = _highpass(sig, hp), _highpass(ref_sig, hp)
    lags, r = normalized_xcorr(hs, hr, lag_cap, min_overlap=min_ov)
    lag, peak, ratio, edge, vertex = _pick_peak(lags, r)
    exact = lag + vertex
    bound = _significant_peak(0.0, hs, hr, lag, acf_lags=max(10, int(2 * fps)))  # Z_MIN noise levels
    ok, msg = _judge(c, "motion", lag, peak, ratio, edge, max(min_peak, bound), min_ratio, exact=exact)
    sigma = bound / Z_MIN
    return CameraSync(c, lag if ok else None, "motion", _finite(peak), _finite(ratio), ok, msg, float(exact)), (lags, r, sigma)


def _audio_one(c, ref_sig, sig, fps, max_offset, min_peak, min_ratio) -> CameraSync:
    (e0, s0), (e1, s1) = ref_sig, sig
    rate = ENVELOPE_RATE
    hp = int(0.25 * rate)
    e0, e1 = _highpass(e0, hp), _highpass(e1, hp)
    max_lag = int(np.ceil((max_offset / fps + abs(s1 - s0)) * rate)) + 1
    min_ov = max(10, min(len(e0), len(e1)) // 2)
    lags, r = normalized_xcorr(e1, e0, min(max_lag, len(e0) + len(e1) - 11), min_overlap=min_ov)
    lag, peak, ratio, edge, vertex = _pick_peak(lags, r)
    exact = fps * ((lag + vertex) / rate + s1 - s0)
    off = int(round(exact))
    edge = edge and np.isfinite(peak)
    need = _significant_peak(min_peak, e1, e0, lag, acf_lags=rate)
    ok, msg = _judge(c, "audio", off, peak, ratio, edge, need, min_ratio, extra=f" ({exact:+.2f} frames)", exact=exact)
    return CameraSync(c, off if ok else None, "audio", _finite(peak), _finite(ratio), ok, msg, float(exact))


def estimate_offsets(take: Take, *, max_offset: int | None = None, method: str = "auto") -> dict[str, int]:
    """Frame offsets of every camera relative to camera 0 (which gets 0).

    See :func:`estimate_sync` for the method. Returns ``{camera: offset}`` in camera
    order.

    Raises
    ------
    CameraError
        Some camera's offset could not be estimated reliably (missing, unreadable or
        ambiguous); the message names each one.
    """
    res = estimate_sync(take, max_offset=max_offset, method=method)
    bad = [r.message for r in res.values() if not r.ok]
    if bad:
        raise CameraError("; ".join(bad))
    return {c: int(r.offset) for c, r in res.items()}


def sync_take(
    folder: str | os.PathLike,
    *,
    method: str = "auto",
    max_offset: int | None = None,
    write: bool = True,
    force: bool = False,
    progress: bool = False,
    geometry: Callable[[dict, str, int], dict] | None = None,
) -> dict:
    """Estimate a take's frame offsets and write them into ``folder/take.json``.

    take.json is rewritten atomically with only ``frame_offsets`` changed (every other
    field kept as it was); a folder with videos but no take.json gets a new one.

    Parameters
    ----------
    folder : path-like
        The take folder.
    method, max_offset, geometry
        As for :func:`estimate_sync`.
    write : bool
        False: estimate only (``--dry-run``).
    force : bool
        Write even when some cameras are not ``ok``: those keep their old offsets.
    progress : bool
        Show progress bars while decoding.

    Returns
    -------
    dict
        JSON-ready: ``take``, ``method``, ``reference``, ``frame_offsets`` ({camera: int or
        None}), ``cameras`` ({camera: CameraSync fields}), ``ok`` (every camera synced),
        ``written`` (take.json changed), ``take_json`` (its path), ``message``.
    """
    folder = Path(folder)
    take = Take.open(folder, require_videos=False)
    res = estimate_sync(take, max_offset=max_offset, method=method, progress=progress, geometry=geometry)
    ok = all(r.ok for r in res.values())
    bad = [c for c, r in res.items() if not r.ok]
    path = folder / "take.json"
    written = False
    if write and (ok or force):
        new = {c: r.offset for c, r in res.items() if r.ok}
        if path.exists():
            doc = read_json(path, format=TAKE_FORMAT, versions=(1,))
            offs = dict(doc.get("frame_offsets") or {})
            offs.update(new)
            doc["frame_offsets"] = {c: int(offs.get(c, 0)) for c in take.cameras}
            write_json(path, doc)
        else:
            write_take_json(folder, take.with_offsets(new))
        written = True
    if ok:
        message = f"{len(res)} cameras synced" + (f"; offsets written to {path}" if written else " (not written)")
    else:
        message = f"not synced: {', '.join(bad)} (see cameras.*.message)" + (
            f"; offsets of the others written to {path}" if written else "; take.json left unchanged"
        )
    return {
        "take": str(folder),
        "method": method,
        "reference": take.cameras[0],
        "frame_offsets": {c: r.offset for c, r in res.items()},
        "cameras": {c: r.to_dict() for c, r in res.items()},
        "ok": ok,
        "written": written,
        "take_json": str(path),
        "message": message,
    }
