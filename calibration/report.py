"""Calibration report images (PNG, drawn with OpenCV; no plotting library needed).

Per camera:

- ``residuals_<camera>.png``: left, every corner's residual (projected - observed, px) as a
  point, kept ones green, rejected ones red, with circles at 1x and 3x the RMS; right, the
  residuals as arrows (magnified) at their corners over the image frame.
- ``coverage_<camera>.png``: where in the image the board's corners were observed (a heat map of
  corner counts on a 32x18 grid, corners as dots).
- ``uncertainty_<camera>.png``: mrcal's worst-direction 1-sigma projection uncertainty over the
  image, at the median board distance, with its scale.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from capture.jsonfile import atomic_write_bytes
from calibration.solve import Solution

__all__ = ["write_report", "residual_image", "coverage_image", "uncertainty_image"]

_GREEN = (60, 180, 60)
_RED = (40, 40, 220)
_GREY = (150, 150, 150)
_WHITE = (255, 255, 255)
_FONT = cv2.FONT_HERSHEY_SIMPLEX


def _text(img, s, org, scale=0.5, color=(20, 20, 20), thick=1):
    cv2.putText(img, s, (int(org[0]), int(org[1])), _FONT, scale, color, thick, cv2.LINE_AA)


def _canvas_for(size, max_w=800):
    w, h = size
    s = min(1.0, max_w / w)
    return s, (int(round(w * s)), int(round(h * s)))


def residual_image(sol: Solution, i: int, *, panel: int = 480) -> np.ndarray:
    """The residual figure of camera ``i`` (BGR uint8)."""
    m = sol.obs_camera == i
    res = sol.residuals[m].reshape(-1, 2)
    obs = sol.observed[m].reshape(-1, 2)
    st = sol.status[m].reshape(-1)
    rms = sol.per_camera[i]["rms_px"]
    s, (cw, ch) = _canvas_for(sol.image_sizes[i])
    H = max(panel, ch) + 60
    img = np.full((H, panel + cw + 30, 3), 255, np.uint8)
    # scatter
    det = st > 0
    lim = max(3.0 * rms, float(np.nanpercentile(np.abs(res[det]), 99.5)) if np.any(det) else 1.0, 1e-3) * 1.1
    c0 = np.array([panel / 2, 40 + panel / 2])
    scale = (panel / 2 - 10) / lim
    cv2.rectangle(img, (0, 40), (panel - 1, 40 + panel - 1), _GREY, 1)
    cv2.line(img, (0, int(c0[1])), (panel, int(c0[1])), _GREY, 1)
    cv2.line(img, (int(c0[0]), 40), (int(c0[0]), 40 + panel), _GREY, 1)
    for k, color in ((1, _GREEN), (2, _RED)):
        pts = res[st == k]
        for p in pts:
            q = c0 + p * scale
            cv2.circle(img, (int(q[0]), int(q[1])), 1, color, -1, cv2.LINE_AA)
    for f in (1, 3):
        cv2.circle(img, (int(c0[0]), int(c0[1])), int(f * rms * scale), (200, 120, 0), 1, cv2.LINE_AA)
    _text(img, f"{sol.names[i]}: residuals (px), RMS {rms:.3f}, {int(np.sum(st == 2))} rejected (red)", (8, 25), 0.5)
    _text(img, f"+-{lim:.2f} px; circles 1x, 3x RMS", (8, 40 + panel + 20), 0.45)
    # arrows over the image
    x0, y0 = panel + 20, 40
    cv2.rectangle(img, (x0, y0), (x0 + cw - 1, y0 + ch - 1), _GREY, 1)
    mag = 0.1 * min(cw, ch) / max(3 * rms, 1e-6)
    for p, r, k in zip(obs, res, st):
        if k == 0 or not np.all(np.isfinite(p)):
            continue
        a = np.array([x0, y0]) + p * s
        b = a + r * mag
        cv2.line(img, (int(a[0]), int(a[1])), (int(b[0]), int(b[1])), _GREEN if k == 1 else _RED, 1, cv2.LINE_AA)
    _text(img, f"residual arrows x{mag / s:.0f}", (x0, y0 + ch + 20), 0.45)
    return img


def coverage_image(sol: Solution, i: int, *, grid: tuple[int, int] = (32, 18)) -> np.ndarray:
    """The coverage figure of camera ``i`` (BGR uint8)."""
    m = sol.obs_camera == i
    obs = sol.observed[m].reshape(-1, 2)
    obs = obs[np.all(np.isfinite(obs), axis=1)]
    w, h = sol.image_sizes[i]
    counts = np.zeros((grid[1], grid[0]), np.float64)
    if len(obs):
        gx = np.clip((obs[:, 0] + 0.5) / w * grid[0], 0, grid[0] - 1).astype(int)
        gy = np.clip((obs[:, 1] + 0.5) / h * grid[1], 0, grid[1] - 1).astype(int)
        np.add.at(counts, (gy, gx), 1)
    s, (cw, ch) = _canvas_for((w, h))
    norm = np.sqrt(counts / max(counts.max(), 1.0))  # sqrt: sparse cells stay visible
    heat = cv2.applyColorMap((norm * 255).astype(np.uint8), cv2.COLORMAP_INFERNO)
    heat = cv2.resize(heat, (cw, ch), interpolation=cv2.INTER_NEAREST)
    empty = cv2.resize((counts == 0).astype(np.uint8), (cw, ch), interpolation=cv2.INTER_NEAREST) > 0
    heat[empty] = (40, 40, 40)
    for p in obs:
        q = p * s
        cv2.circle(heat, (int(q[0]), int(q[1])), 1, _WHITE, -1)
    out = np.full((ch + 50, cw, 3), 255, np.uint8)
    out[40 : 40 + ch] = heat[: ch]
    covered = float(np.mean(counts > 0))
    _text(out, f"{sol.names[i]}: {len(obs)} corners in {int(np.sum(m))} views; {100 * covered:.0f}% of {grid[0]}x{grid[1]} cells", (8, 25), 0.5)
    return out


def uncertainty_image(model, name: str) -> np.ndarray:
    """The projection-uncertainty figure of one mrcal model with optimization_inputs (BGR uint8)."""
    from calibration.uncertainty import uncertainty_grid

    q, sigma, dist = uncertainty_grid(model, gridn=(32, 18))
    w, h = model.imagersize()
    s, (cw, ch) = _canvas_for((w, h))
    fin = np.isfinite(sigma)
    lo = float(np.nanmin(sigma)) if np.any(fin) else 0.0
    hi = float(np.nanpercentile(sigma, 98)) if np.any(fin) else 1.0
    hi = max(hi, lo * 1.01 + 1e-9)
    # log scale: the uncertainty spans decades between the observed centre and the corners
    val = np.where(fin, (np.log(np.maximum(sigma, 1e-12)) - math.log(max(lo, 1e-12))) / (math.log(hi) - math.log(max(lo, 1e-12)) + 1e-12), 1.0)
    img8 = (np.clip(val, 0, 1) * 255).astype(np.uint8)
    heat = cv2.applyColorMap(cv2.resize(img8, (cw, ch), interpolation=cv2.INTER_LINEAR), cv2.COLORMAP_VIRIDIS)
    gh, gw = sigma.shape
    for yy in range(0, gh, 3):
        for xx in range(0, gw, 4):
            if fin[yy, xx]:
                p = q[yy, xx] * s
                _text(heat, f"{sigma[yy, xx]:.2g}", (min(p[0], cw - 40), max(p[1], 12)), 0.35, _WHITE)
    out = np.full((ch + 80, cw, 3), 255, np.uint8)
    out[40 : 40 + ch] = heat
    _text(out, f"{name}: projection uncertainty (1-sigma, worst direction, px) at {dist:.2f} m", (8, 25), 0.5)
    bar = cv2.applyColorMap(np.linspace(0, 255, cw).astype(np.uint8)[None].repeat(12, 0), cv2.COLORMAP_VIRIDIS)
    out[ch + 45 : ch + 57] = bar
    _text(out, f"{lo:.3g} px", (4, ch + 75), 0.45)
    _text(out, f"{hi:.3g} px (log scale)", (cw - 170, ch + 75), 0.45)
    return out


def _write_png(path: Path, img: np.ndarray) -> Path:
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise OSError(f"cannot encode {path}")
    return atomic_write_bytes(path, buf.tobytes())


def write_report(report_dir: str | os.PathLike, sol: Solution, names: Sequence[str] | None = None, *, models=None) -> list[Path]:
    """Write the report PNGs of every camera into ``report_dir``.

    Parameters
    ----------
    report_dir : path-like
        Created if needed.
    sol : Solution
    names : sequence of str, optional
        Camera names (default ``sol.names``).
    models : sequence of mrcal.cameramodel, optional
        Models with optimization_inputs for the uncertainty maps (default from ``sol``).

    Returns
    -------
    list of Path
        The files written.
    """
    d = Path(report_dir)
    d.mkdir(parents=True, exist_ok=True)
    names = list(names or sol.names)
    out = []
    for i, name in enumerate(names):
        out.append(_write_png(d / f"residuals_{name}.png", residual_image(sol, i)))
        out.append(_write_png(d / f"coverage_{name}.png", coverage_image(sol, i)))
        m = models[i] if models is not None else sol.cameramodel(i)
        out.append(_write_png(d / f"uncertainty_{name}.png", uncertainty_image(m, name)))
    return out
