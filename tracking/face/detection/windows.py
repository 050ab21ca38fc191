"""The eigenface statistics and scores of the windows of an image, all at once.

Every ``h x w`` window of an image (or of a grid of step 2): correlations of the image and of its
Laplacian with the eigenfaces, the mean faces, the nuisance basis and the mask give each window's
face-space coordinates, residuals and contrast (:func:`window_stats`; by FFT for every window, by
direct convolutions with torch on a grid; :mod:`tracking.face.detection.eigenfaces` explains why that is
exact), and so its score (:func:`score_map`). Chosen windows only (:func:`window_stats_at`): the
windows gathered and their correlations computed as matrix products, the same numbers to float32
rounding. :mod:`tracking.face.detection.detect` builds the pyramid, the refinement and the detections on these.
"""

from __future__ import annotations

import contextlib

import numpy as np
import scipy.fft as sfft

from capture.errors import InputError, ShapeError
from tracking.face.detection.eigenfaces import EigenfaceModel
from tracking.face.detection.pixels import as_grey, laplacian, tone

__all__ = ["window_stats", "window_stats_at", "score_map"]


def _kernel_fft(model: EigenfaceModel, shape: tuple[int, int]):
    """Conjugate FFTs of the correlation kernels at a padded image size (cached on the model).

    Single precision, zero-sum: the eigenfaces and the mean face, the Laplacian eigenfaces and
    mean. Double precision: the nuisance basis and the masks (they see the window's mean, where
    single precision FFTs would lose the contrast of flat windows).
    """
    cache = model._fft_cache  # a per-model dict made by EigenfaceModel.__post_init__
    key = ("fft", shape)
    if key not in cache:
        if len(cache) > 64:
            cache.clear()
        h, w = model.patch_shape
        sp = model.intensity
        k32 = np.concatenate([sp.basis, sp.mean[None]]).reshape(-1, h, w)
        k64 = np.concatenate([model._Q.T, model.mask.reshape(1, -1).astype(np.float64)]).reshape(-1, h, w)
        f32 = np.conj(sfft.rfft2(k32.astype(np.float32), s=shape, axes=(1, 2)))
        f64 = np.conj(sfft.rfft2(k64, s=shape, axes=(1, 2)))
        fl32 = fl64 = None
        if model.laplacian is not None:
            lp = model.laplacian
            kl = np.concatenate([lp.basis, lp.mean[None]]).reshape(-1, h - 2, w - 2)
            fl32 = np.conj(sfft.rfft2(kl.astype(np.float32), s=shape, axes=(1, 2)))
            fl64 = np.conj(sfft.rfft2(model._lap_mask.astype(np.float64), s=shape))
        cache[key] = (f32, f64, fl32, fl64)
    return cache[key]


def _raw_fft(model: EigenfaceModel, I: np.ndarray) -> tuple:
    """Window correlations by FFT at every position (exact up to rounding)."""
    h, w = model.patch_shape
    H, W = I.shape
    shape = (sfft.next_fast_len(H, real=True), sfft.next_fast_len(W, real=True))
    f32, f64, fl32, fl64 = _kernel_fft(model, shape)
    Ho, Wo = H - h + 1, W - w + 1

    def corr(spec, kf):
        return sfft.irfft2(spec * kf, s=shape, axes=(-2, -1))[..., :Ho, :Wo]  # float32 or float64 as the kernels

    c = corr(sfft.rfft2(I.astype(np.float32), s=shape)[None], f32)  # (K + 1, Ho, Wo)
    b = corr(sfft.rfft2(I, s=shape)[None], f64[:-1])  # nuisance projections (q, Ho, Wo)
    s2 = corr(sfft.rfft2(I * I, s=shape), f64[-1])  # sum of I^2 over the mask
    if model.laplacian is None:
        return c, b, s2, None, None
    Lw = laplacian(I[None])[0]  # (H-2, W-2); window (r, c) covers Lw[r:r+h-2, c:c+w-2]
    cl = corr(sfft.rfft2(Lw.astype(np.float32), s=shape)[None], fl32)
    el = corr(sfft.rfft2(Lw * Lw, s=shape), fl64)
    return c, b, s2, cl, el


def _torch_kernels(model: EigenfaceModel):
    """Correlation kernels for :func:`_raw_torch` (cached on the model): (kernels, mask) for the
    image and, with a Laplacian space, for its Laplacian."""
    cache = model._fft_cache
    if "torch" not in cache:
        import torch

        h, w = model.patch_shape
        sp = model.intensity
        ki = np.concatenate([sp.basis, sp.mean[None], model._Q.T]).reshape(-1, 1, h, w).astype(np.float32)
        out = [torch.from_numpy(ki), torch.from_numpy(model.mask.astype(np.float32)[None, None])]
        if model.laplacian is not None:
            lp = model.laplacian
            kl = np.concatenate([lp.basis, lp.mean[None]]).reshape(-1, 1, h - 2, w - 2).astype(np.float32)
            out += [torch.from_numpy(kl), torch.from_numpy(model._lap_mask.astype(np.float32)[None, None])]
        cache["torch"] = tuple(out)
    return cache["torch"]


@contextlib.contextmanager
def _torch_threads(n: int):
    """torch's intra-op threads set to ``n`` for a block, then back. One for the detector's small
    convolutions: torch's thread pool and numpy's around them fight over the cores otherwise
    (measured on a 2-core machine, 2026-12-21: a 320 x 240 frame's stride-2 scan 0.5-0.6 s with
    torch's default two threads, 0.09 s with one)."""
    import torch

    before = torch.get_num_threads()
    if before != n:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        if before != n:
            torch.set_num_threads(before)


def _raw_torch(model: EigenfaceModel, I: np.ndarray, stride: int) -> tuple:
    """Window correlations by direct convolution (torch), on a grid of step ``stride``.

    One convolution of the image with all kernels (eigenfaces, mean, nuisance basis) and one of
    its square with the mask; the same for its Laplacian. Single precision is enough because a
    direct convolution sums only the window's own pixels (and ``I`` has its mean removed).
    """
    import torch

    kernels = _torch_kernels(model)
    K = model.n_components
    conv = torch.nn.functional.conv2d
    with torch.no_grad(), _torch_threads(1):
        t = torch.from_numpy(np.ascontiguousarray(I, dtype=np.float32))[None, None]
        out = conv(t, kernels[0], stride=stride)[0].double().numpy()
        s2 = conv(t * t, kernels[1], stride=stride)[0, 0].double().numpy()
        c, b = out[: K + 1], out[K + 1 :]
        if model.laplacian is None:
            return c, b, s2, None, None
        L = torch.from_numpy(np.ascontiguousarray(laplacian(I[None])[0], dtype=np.float32))[None, None]
        cl = conv(L, kernels[2], stride=stride)[0].double().numpy()
        el = conv(L * L, kernels[3], stride=stride)[0, 0].double().numpy()
    return c, b, s2, cl, el


def window_stats(model: EigenfaceModel, image, *, stride: int = 1, backend: str = "auto") -> tuple:
    """The face-space statistics of every ``h x w`` window of a grey image, all at once.

    Parameters
    ----------
    model : EigenfaceModel
    image : (H, W) float grey values, H >= h, W >= w, finite (a model with a
        :attr:`~tracking.face.detection.eigenfaces.EigenfaceModel.log_offset` takes their :func:`tone` here)
    stride : int
        Statistics of the windows whose top-left corner is on a grid of this step.
    backend : {"auto", "fft", "torch"}
        FFT correlations (every window) or direct convolutions with torch (fast with a stride);
        "auto" takes FFTs for stride 1 and torch otherwise.

    Returns
    -------
    y : (K, H', W') float32 (float64 with the torch backend), intensity face-space coordinates;
        window ``[i, j]`` has its top-left pixel at (row ``stride * i``, column ``stride * j``)
        (single precision as the correlations it comes from: the score uses it in float32)
    r : (H', W') float64, intensity residual energy DFFS^2
    yl, rl, e : Laplacian coordinates (K_L, H', W', float32 as ``y``), residual (H', W') and
        energy ``||lap(x_n)||^2`` (H', W'), float64; None without a Laplacian space
    ok : (H', W') bool, False where the window is too flat (its statistics are then meaningless)
    """
    I = _centred(model, image)
    stride = int(stride)
    if stride < 1:
        raise InputError(f"stride: expected a positive integer, got {stride}")
    use_fft = backend == "fft" or (backend == "auto" and stride == 1)
    if backend not in ("auto", "fft", "torch"):
        raise InputError(f"backend: expected 'auto', 'fft' or 'torch', got {backend!r}")
    if use_fft:
        c, b, s2, cl, el = _raw_fft(model, I)
        if stride > 1:
            c, b, s2 = c[:, ::stride, ::stride], b[:, ::stride, ::stride], s2[::stride, ::stride]
            if cl is not None:
                cl, el = cl[:, ::stride, ::stride], el[::stride, ::stride]
    else:
        c, b, s2, cl, el = _raw_torch(model, I, stride)
    return _stats_from_raw(model, c, b, s2, cl, el)


def _centred(model: EigenfaceModel, image) -> np.ndarray:
    """The image in the model's units (:func:`tone`) less its mean: what the correlations see."""
    I = tone(image, model.log_offset)  # per pixel, so the same as transforming each window
    return I - I.mean()


def _prepared(model: EigenfaceModel, level: np.ndarray) -> tuple:
    """``(I, Lw)`` for :func:`_scores_at`: the level centred (:func:`_centred`) and its Laplacian
    (None without a Laplacian space)."""
    I = _centred(model, np.asarray(level, dtype=np.float64))
    return I, (None if model.laplacian is None else laplacian(I[None])[0])


def _raw_at(model: EigenfaceModel, I: np.ndarray, rows: np.ndarray, cols: np.ndarray, Lw: np.ndarray | None = None) -> tuple:
    """The correlations of :func:`_raw_fft` at chosen windows only: the windows gathered, then
    :func:`_raw_windows`. ``Lw``: the Laplacian of ``I`` if already computed."""
    h, w = model.patch_shape
    win = np.lib.stride_tricks.sliding_window_view(I, (h, w))[rows, cols].reshape(len(rows), h * w)
    lwin = None
    if model.laplacian is not None:
        Lw = laplacian(I[None])[0] if Lw is None else Lw
        lwin = np.lib.stride_tricks.sliding_window_view(Lw, (h - 2, w - 2))[rows, cols].reshape(len(rows), -1)
    return _raw_windows(model, win, lwin)


def _raw_windows(model: EigenfaceModel, win: np.ndarray, lwin: np.ndarray | None) -> tuple:
    """The correlations of :func:`_raw_fft` of given windows by matrix products (float32 for the
    face spaces, float64 for the nuisance basis and the masks, as there). ``win``: (n, h w)
    windows of a centred level (:func:`_centred`); ``lwin``: (n, (h - 2)(w - 2)) the same windows
    of its Laplacian (None without a Laplacian space). Each output has a trailing axis of length n."""
    sp = model.intensity
    k32 = np.concatenate([sp.basis, sp.mean[None]]).astype(np.float32)
    c = k32 @ win.T.astype(np.float32)  # (K + 1, n)
    b = model._Q.T @ win.T  # (q, n)
    s2 = (win * win) @ model.mask.reshape(-1).astype(np.float64)
    if model.laplacian is None:
        return c, b, s2, None, None
    lp = model.laplacian
    kl = np.concatenate([lp.basis, lp.mean[None]]).astype(np.float32)
    cl = kl @ lwin.T.astype(np.float32)
    el = (lwin * lwin) @ model._lap_mask.reshape(-1).astype(np.float64)
    return c, b, s2, cl, el


def _scores_of_windows(model: EigenfaceModel, win: np.ndarray, lwin: np.ndarray | None) -> np.ndarray:
    """(n,) float64 scores of given windows (as :func:`_raw_windows` takes them), as
    :func:`score_map` gives them; 4096 windows at a time."""
    sc = np.empty(len(win))
    for i in range(0, len(win), 4096):
        lw_ = None if lwin is None else lwin[i : i + 4096]
        sc[i : i + 4096] = _score_from_stats(model, *_stats_from_raw(model, *_raw_windows(model, win[i : i + 4096], lw_)))
    return sc


def window_stats_at(model: EigenfaceModel, image, rows, cols) -> tuple:
    """:func:`window_stats` of chosen windows only (gathered, no correlation over the image).

    Parameters
    ----------
    model : EigenfaceModel
    image : (H, W) float grey values, finite
    rows, cols : (n,) int, top-left pixels of the windows (0 <= row <= H - h, 0 <= col <= W - w)

    Returns
    -------
    y, r, yl, rl, e, ok : as :func:`window_stats` with the window axes replaced by one of length
        n (the same numbers to float32 rounding)
    """
    rows = np.asarray(rows, dtype=np.intp).reshape(-1)
    cols = np.asarray(cols, dtype=np.intp).reshape(-1)
    I = as_grey(image, name="image")
    h, w = model.patch_shape
    if rows.shape != cols.shape:
        raise ShapeError(f"rows, cols: expected the same length, got {rows.shape} and {cols.shape}")
    if rows.size and not (rows.min() >= 0 and cols.min() >= 0 and rows.max() <= I.shape[0] - h
                          and cols.max() <= I.shape[1] - w):
        raise InputError(f"rows, cols: windows must lie in the {I.shape[1]} x {I.shape[0]} image: top-left rows "
                         f"0..{I.shape[0] - h} and columns 0..{I.shape[1] - w}")
    return _stats_from_raw(model, *_raw_at(model, _centred(model, I), rows, cols))


def _stats_from_raw(model: EigenfaceModel, c, b, s2, cl, el) -> tuple:
    """Window statistics from the raw correlations (any common trailing shape)."""
    K, nm = model.n_components, model.n_mask
    r2 = s2 - np.sum(b**2, axis=0)
    rms = np.sqrt(np.maximum(r2, 0.0) / nm)
    ok = rms > max(model.min_std, 1e-12)
    a = np.where(ok, 1.0 / np.where(ok, rms, 1.0), 0.0)
    sp = model.intensity
    # the eigenfaces and the mean face are orthogonal to the nuisance basis and zero outside the
    # mask, so their dot product with the normalised window is the raw one divided by its RMS
    a32 = a.astype(np.float32)  # the face-space coordinates in single precision (as the correlations)
    sh = (-1,) + (1,) * (c.ndim - 1)
    y = c[:K] * a32 - (sp.basis @ sp.mean).astype(np.float32).reshape(sh)
    r = np.maximum(nm - 2.0 * a * c[K] + float(sp.mean @ sp.mean) - np.sum(y**2, axis=0), 1e-12)
    if model.laplacian is None:
        return y, r, None, None, None, ok
    lp = model.laplacian
    KL = lp.n_components
    # the 5-point Laplacian removes the plane, and inside the Laplacian mask its stencil reads
    # only masked pixels: lap(x_n) = lap(I) / rms there
    e = np.maximum(el * a * a, 1e-12)
    yl = cl[:KL] * a32 - (lp.basis @ lp.mean).astype(np.float32).reshape(sh)
    rl = np.maximum(e - 2.0 * a * cl[KL] + float(lp.mean @ lp.mean) - np.sum(yl**2, axis=0), 1e-12)
    return y, r, yl, rl, e, ok


def score_map(model: EigenfaceModel, image, *, stride: int = 1, backend: str = "auto") -> np.ndarray:
    """:meth:`EigenfaceModel.score` of every ``h x w`` window of an image, all at once.

    Correlations (no loop over windows); with ``stride=1`` and the FFT backend it agrees with
    ``model.score`` of each window to rounding.

    Parameters
    ----------
    model : EigenfaceModel
    image : (H, W) grey values (see :func:`as_grey`), H >= h and W >= w, finite
    stride, backend
        See :func:`window_stats`.

    Returns
    -------
    score : (H', W') float64; ``score[i, j]`` is the score of the window whose top-left pixel
        is (row ``stride * i``, column ``stride * j``); ``-inf`` where the window is too flat.
    """
    I = as_grey(image, name="image")
    h, w = model.patch_shape
    if I.shape[0] < h or I.shape[1] < w:
        raise ShapeError(f"image: {I.shape} is smaller than the model's window {model.patch_shape}")
    if not np.all(np.isfinite(I)):
        raise InputError("image: contains NaN or infinite values")
    return _score_from_stats(model, *window_stats(model, I, stride=stride, backend=backend))


def _score_from_stats(model: EigenfaceModel, y, r, yl, rl, e, ok) -> np.ndarray:
    """:meth:`EigenfaceModel.score` from window statistics (:func:`window_stats`); -inf where
    the window is too flat."""
    if model.weights is None:
        difs = np.tensordot(1.0 / model.intensity.eigenvalues, y.astype(np.float64) ** 2, axes=1)
        s = -(difs + r / model.intensity.rho) / model.n_mask
    else:
        s = model._score_stats(y, r, yl, rl, e)
    s[~ok | np.isnan(s)] = -np.inf
    return s


def _scores_at(model: EigenfaceModel, prepared: tuple, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """(n,) float64 scores of chosen windows of a level (``prepared``: :func:`_prepared` of it),
    as :func:`score_map` gives them; 4096 windows at a time (bounded memory)."""
    I, Lw = prepared
    sc = np.empty(len(rows))
    for i in range(0, len(rows), 4096):
        stats = _stats_from_raw(model, *_raw_at(model, I, rows[i : i + 4096], cols[i : i + 4096], Lw))
        sc[i : i + 4096] = _score_from_stats(model, *stats)
    return sc
