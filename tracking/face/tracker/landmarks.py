"""Eye corners and mouth corners of a face in an image, from its dark lines.

Near a face's eyes and mouth the darkest lines run across: the lashes and the eye opening, the
gap between the lips. :func:`line_response` is a detector of such lines (the smoothed image's
depth below the mean of the rows a few pixels above and below: high on a dark horizontal line,
none on edges or flat skin). :func:`line_extent` returns where the dark stretch through the middle
of a search box ends on either side (for a box around an eye, its corners); :func:`line_ends`
follows a line from the box's middle until it fades or bends away (around the mouth: its corners,
not the creases of a smile). The boxes come from the face's first pose (the eye centres found,
the mouth the detector implies), so the search is local and the result a correction of a few
pixels, checked by :func:`~tracking.face.tracker.initialise` against the model's proportions.
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["line_response", "line_extent", "line_ends"]


def line_response(grey: np.ndarray, sigma: float) -> np.ndarray:
    """Dark-horizontal-line response of a grey image.

    Parameters
    ----------
    grey : (H, W) float32 in [0, 1]
    sigma : float, pixels (smoothing; the rows compared are ``2 sigma`` above and below)

    Returns
    -------
    (H, W) float32 >= 0
    """
    g = cv2.GaussianBlur(np.asarray(grey, dtype=np.float32), (0, 0), max(0.5, float(sigma)))
    k = max(1, int(round(2 * sigma)))
    up = np.empty_like(g)
    dn = np.empty_like(g)
    up[k:] = g[:-k]
    up[:k] = g[:1]
    dn[:-k] = g[k:]
    dn[-k:] = g[-1:]
    return np.maximum(0.0, 0.5 * (up + dn) - g)


def line_extent(response: np.ndarray, box, *, level: float = 0.35) -> tuple[np.ndarray, np.ndarray] | None:
    """The two ends of the dark stretch through the middle of a box (an eye's opening).

    A column is on it when its strongest response in the box reaches ``level`` times the box's
    90th percentile of those; the run of such columns that holds the box's middle (or comes
    nearest to it) is the stretch, and its first and last columns, at the rows of their strongest
    response, its ends.

    Parameters
    ----------
    response : (H, W) float32, :func:`line_response`
    box : (x0, y0, x1, y1) int pixels
    level : float in (0, 1)

    Returns
    -------
    (left (2,), right (2,)) float64 pixels, or None when there is none
    """
    H, W = response.shape
    x0, y0 = max(0, int(box[0])), max(0, int(box[1]))
    x1, y1 = min(W, int(box[2])), min(H, int(box[3]))
    if x1 - x0 < 5 or y1 - y0 < 3:
        return None
    sub = response[y0:y1, x0:x1]
    col = sub.max(axis=0)
    rows = sub.argmax(axis=0)
    peak = float(np.percentile(col, 90))
    if not peak > 0:
        return None
    on = np.nonzero(col > level * peak)[0]
    if len(on) < 3:
        return None
    runs = np.split(on, np.nonzero(np.diff(on) > 2)[0] + 1)
    mid = (x1 - x0 - 1) / 2.0
    run = min(runs, key=lambda r: 0.0 if r[0] <= mid <= r[-1] else min(abs(r[0] - mid), abs(r[-1] - mid)))
    if len(run) < 3:
        return None
    a, b = int(run[0]), int(run[-1])
    return np.array([x0 + a, y0 + rows[a]], dtype=np.float64), np.array([x0 + b, y0 + rows[b]], dtype=np.float64)


def line_ends(response: np.ndarray, box, *, level: float = 0.35, max_slope: int = 1) -> tuple[np.ndarray, np.ndarray] | None:
    """The two ends of the dark line through the middle of a box.

    The line is followed from the box's middle column (at the row of its strongest response) to
    the left and to the right, a column at a time, each time to the strongest of the rows within
    ``max_slope`` of the last one, for as long as the response stays above ``level`` times the
    response where it started: a line that bends away steeply (the crease running from a smiling
    mouth's corner up the cheek) or fades (an eye's corner) ends there.

    Parameters
    ----------
    response : (H, W) float32, :func:`line_response`
    box : (x0, y0, x1, y1) int pixels
    level : float in (0, 1)
    max_slope : int, rows per column the line may climb or fall

    Returns
    -------
    (left (2,), right (2,)) float64 pixels, or None when no line is found
    """
    H, W = response.shape
    x0, y0 = max(0, int(box[0])), max(0, int(box[1]))
    x1, y1 = min(W, int(box[2])), min(H, int(box[3]))
    if x1 - x0 < 5 or y1 - y0 < 3:
        return None
    sub = response[y0:y1, x0:x1]
    mid = (x1 - x0) // 2
    # start on the strongest response of the middle columns
    band = sub[:, max(0, mid - 1):mid + 2]
    r0 = int(np.argmax(band.max(axis=1)))
    start = float(band[r0].max())
    if not start > 0:
        return None
    ends = []
    for step in (-1, 1):
        c, r = mid, r0
        while 0 <= c + step < sub.shape[1]:
            lo, hi = max(0, r - max_slope), min(sub.shape[0], r + max_slope + 1)
            col = sub[lo:hi, c + step]
            k = int(np.argmax(col))
            if col[k] < level * start:
                break
            c, r = c + step, lo + k
        ends.append(np.array([x0 + c, y0 + r], dtype=np.float64))
    if ends[1][0] - ends[0][0] < 3:
        return None
    return ends[0], ends[1]
