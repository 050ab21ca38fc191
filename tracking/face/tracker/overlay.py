"""Draw the fitted Candide mesh on a frame, to look at a track.

:func:`draw_face` draws the mesh's edges (the front-facing triangles only, so a turned head
does not show the far side's edges through the face), the eye, brow and mouth lines brighter,
and a small confidence bar; :func:`mosaic` puts several cameras' frames side by side.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

__all__ = ["draw_face", "mosaic"]

# lines drawn brighter: lids, brows, lips (vertex chains)
_FEATURE_CHAINS = (
    (53, 98, 54, 106, 56, 108, 55, 100, 53),
    (20, 97, 21, 105, 23, 107, 22, 99, 20),
    (48, 49, 50, 51, 48),
    (15, 16, 17, 18, 15),
    (64, 80, 7, 79, 31, 85, 8, 86, 64),
    (64, 89, 84, 87, 83, 88, 31),
)


def draw_face(image: np.ndarray, vertices_px: np.ndarray, faces: np.ndarray, *, confidence: float | None = None,
              color=(80, 220, 80), feature_color=(60, 255, 255), label: str | None = None) -> np.ndarray:
    """The frame with the mesh drawn on it (a copy).

    Parameters
    ----------
    image : (H, W, 3) uint8 BGR (grey is converted)
    vertices_px : (113, 2) float64, pixels (NaN: nothing drawn)
    faces : (T, 3) int, counter-clockwise seen from outside
    confidence : float in [0, 1], optional
        Drawn as a bar in the top-left corner.
    color, feature_color : BGR
    label : str, optional

    Returns
    -------
    (H, W, 3) uint8 BGR
    """
    out = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR) if image.ndim == 2 else image.copy()
    px = np.asarray(vertices_px, dtype=np.float64)
    if px.shape[0] and np.all(np.isfinite(px)):
        q = np.round(px * 16).astype(np.int64)
        tri = px[np.asarray(faces)]
        d1, d2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
        front = (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) < 0  # image y down
        edges = set()
        for t in np.asarray(faces)[front]:
            for a, b in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0])):
                edges.add((min(a, b), max(a, b)))
        for a, b in edges:
            cv2.line(out, tuple(int(v) for v in q[a]), tuple(int(v) for v in q[b]), color, 1, cv2.LINE_AA, shift=4)
        for chain in _FEATURE_CHAINS:
            pts = q[list(chain)].astype(np.int32).reshape(-1, 1, 2)
            cv2.polylines(out, [pts], False, feature_color, 1, cv2.LINE_AA, shift=4)
    if confidence is not None and np.isfinite(confidence):
        w = int(round(60 * float(np.clip(confidence, 0, 1))))
        cv2.rectangle(out, (8, 8), (68, 14), (60, 60, 60), -1)
        cv2.rectangle(out, (8, 8), (8 + w, 14), (80, 220, 80) if confidence >= 0.5 else (60, 60, 230), -1)
    if label:
        cv2.putText(out, label, (8, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def mosaic(images: Sequence[np.ndarray], max_width: int = 1920) -> np.ndarray:
    """Frames side by side at the height of the first (scaled down to ``max_width`` in all).

    Parameters
    ----------
    images : sequence of (H, W, 3) uint8 BGR

    Returns
    -------
    (h, w, 3) uint8 BGR, both even (video encoders need that)
    """
    h = images[0].shape[0]
    row = [im if im.shape[0] == h else cv2.resize(im, (int(round(im.shape[1] * h / im.shape[0])), h)) for im in images]
    out = np.hstack(row)
    if out.shape[1] > max_width:
        f = max_width / out.shape[1]
        out = cv2.resize(out, (max_width, int(round(out.shape[0] * f))), interpolation=cv2.INTER_AREA)
    H, W = out.shape[:2]
    return out[: H - H % 2, : W - W % 2]
