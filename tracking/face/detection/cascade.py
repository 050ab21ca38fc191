"""A boosted cascade of multi-block LBP features, run by OpenCV's cascade engine: the eigenface
detector's cheap first stage.

The eigenface score needs 47 correlations and 176 features per window; a 640 x 480 frame has
about 1.5 million windows over its pyramid and three rolls. A cascade of multi-block local binary
patterns (MB-LBP: a 3 x 3 grid of ``bw x bh`` blocks, each block's grey-value sum compared with
the centre block's, 8 bits) costs a few integer additions per window from an integral image, and
OpenCV's ``CascadeClassifier`` evaluates one in C++ over a whole pyramid in one call. The
cascade here is trained (:mod:`tracking.face.detection.boost`) to pass the windows the eigenface model
accepts, at any of its rolls, and as few others as it can; :func:`tracking.face.detection.detect.detect`
then scores only the windows near the cascade's hits with the model.

The cascade is stored as OpenCV's own cascade XML (``featureType`` ``LBP``, categorical stumps of
256 codes), so the file is also usable by any OpenCV program. Its semantics, which
:func:`lbp_codes` and :meth:`LBPCascade.stage_sums` reproduce exactly (tested against OpenCV):

- a feature ``(x, y, bw, bh)`` reads the window's blocks ``(x + j bw, y + i bh)``, ``i, j`` in
  0..2; the centre block's sum ``c``; bit 128 is block (0, 0) ``>= c``, then clockwise: 64 (0, 1),
  32 (0, 2), 16 (1, 2), 8 (2, 2), 4 (2, 1), 2 (2, 0), 1 (1, 0);
- a weak classifier adds ``leaves[0]`` when its code's bit is set in its 256-bit subset, else
  ``leaves[1]``; a stage passes when its sum is at least its threshold (less OpenCV's 1e-5);
- ``detectMultiScale`` resizes the image by each scale factor (bilinear, :func:`opencv_levels`),
  scans windows on a grid of step 2 (step 1 once the factor exceeds 2, :func:`grid`), and a
  window rejected by the first stage makes it skip the next column (so in face-free areas it
  reads every fourth column). A face gives hits in several neighbouring windows and levels, so
  the skip costs few faces (measured on the bench's 640 x 480 frames: the same recall with a
  first stage that passes every window, which disables the skip, at 15 % more time).
"""

from __future__ import annotations

import json
import math
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from typing import Any, Mapping

import cv2
import numpy as np

from capture.errors import FileFormatError, InputError, ShapeError

__all__ = ["LBPCascade", "Stage", "lbp_codes", "all_features", "to_uint8", "opencv_levels", "grid", "hit_positions", "base_image",
           "CASCADE_FORMAT"]

#: What the ``<!-- -->`` header comment of a cascade file written here says (informational;
#: OpenCV ignores comments).
CASCADE_FORMAT = "markerless.lbp_cascade 1"


# the block each of the code's bits compares with the centre block, (row, column), bit 7 first
_BITS = ((0, 0), (0, 1), (0, 2), (1, 2), (2, 2), (2, 1), (2, 0), (1, 0))


@dataclass(frozen=True, eq=False)
class Stage:
    """One boosted stage: categorical stumps on MB-LBP codes.

    Attributes
    ----------
    features : (n,) int, indices into :attr:`LBPCascade.rects`
    subsets : (n, 256) bool; ``subsets[k, c]``: code ``c`` gives stump ``k`` its first leaf
    leaves : (n, 2) float64, the stump's value when its code is in the subset, and when not
    threshold : float, the stage passes a window whose sum of stump values is at least this
    """

    features: np.ndarray
    subsets: np.ndarray
    leaves: np.ndarray
    threshold: float

    def __post_init__(self):
        f = np.asarray(self.features, dtype=np.int64).reshape(-1)
        s = np.asarray(self.subsets, dtype=bool)
        lv = np.asarray(self.leaves, dtype=np.float64)
        n = len(f)
        if n == 0 or s.shape != (n, 256) or lv.shape != (n, 2):
            raise ShapeError(f"stage: expected n >= 1 features, (n, 256) subsets and (n, 2) leaves, got {f.shape}, "
                             f"{s.shape}, {lv.shape}")
        if not (np.all(np.isfinite(lv)) and math.isfinite(float(self.threshold))):
            raise InputError("stage: leaves and threshold must be finite")
        for k, v in (("features", f), ("subsets", s), ("leaves", lv)):
            v.setflags(write=False)
            object.__setattr__(self, k, v)
        object.__setattr__(self, "threshold", float(self.threshold))


@dataclass(frozen=True, eq=False)
class LBPCascade:
    """A cascade of boosted stages on MB-LBP features of a ``window`` (h, w).

    Attributes
    ----------
    window : (h, w) int, pixels
    rects : (F, 4) int, each feature's ``(x, y, bw, bh)``: top-left and block size, pixels of the
        window (``x + 3 bw <= w``, ``y + 3 bh <= h``)
    stages : tuple of Stage
    info : mapping, JSON-able notes (how it was trained); written into the XML as a comment
    """

    window: tuple[int, int]
    rects: np.ndarray
    stages: tuple
    info: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        h, w = (int(v) for v in self.window)
        r = np.asarray(self.rects, dtype=np.int64)
        if r.ndim != 2 or r.shape[1] != 4 or len(r) == 0:
            raise ShapeError(f"rects: expected (F, 4) x, y, bw, bh, got {r.shape}")
        if not (np.all(r[:, :2] >= 0) and np.all(r[:, 2:] >= 1) and np.all(r[:, 0] + 3 * r[:, 2] <= w)
                and np.all(r[:, 1] + 3 * r[:, 3] <= h)):
            raise InputError(f"rects: every feature's 3 x 3 blocks must lie in the {w} x {h} window")
        stages = tuple(self.stages)
        if not stages or not all(isinstance(s, Stage) for s in stages):
            raise InputError("stages: expected at least one Stage")
        for i, s in enumerate(stages):
            if s.features.max() >= len(r):
                raise InputError(f"stage {i}: feature index {int(s.features.max())} out of range ({len(r)} features)")
        r.setflags(write=False)
        object.__setattr__(self, "window", (h, w))
        object.__setattr__(self, "rects", r)
        object.__setattr__(self, "stages", stages)
        object.__setattr__(self, "info", dict(self.info))

    # ------------------------------------------------------------------------------------------
    # evaluation (what OpenCV computes, for training and tests)

    def stage_sums(self, codes: np.ndarray) -> np.ndarray:
        """Each stage's sum of stump values.

        Parameters
        ----------
        codes : (N, F) uint8, :func:`lbp_codes` of the windows with this cascade's :attr:`rects`

        Returns
        -------
        sums : (N, S) float64
        """
        codes = np.asarray(codes)
        if codes.ndim != 2 or codes.shape[1] != len(self.rects):
            raise ShapeError(f"codes: expected (N, {len(self.rects)}), got {codes.shape}")
        out = np.zeros((len(codes), len(self.stages)))
        for i, s in enumerate(self.stages):
            for f, sub, lv in zip(s.features, s.subsets, s.leaves):
                out[:, i] += np.where(sub[codes[:, f]], lv[0], lv[1])
        return out

    def passes(self, codes: np.ndarray) -> np.ndarray:
        """(N,) bool: the windows every stage passes (OpenCV's rule, its 1e-5 slack included)."""
        th = np.array([s.threshold for s in self.stages]) - 1e-5
        return np.all(self.stage_sums(codes) >= th, axis=1)

    # ------------------------------------------------------------------------------------------
    # OpenCV's XML

    def to_xml(self) -> str:
        """The cascade in OpenCV's cascade XML (``cv2.CascadeClassifier`` reads it)."""
        h, w = self.window
        out = ['<?xml version="1.0"?>', "<opencv_storage>",
               f"<!-- {CASCADE_FORMAT}: {_comment(self.info)} -->",
               '<cascade type_id="opencv-cascade-classifier">', "<stageType>BOOST</stageType>",
               "<featureType>LBP</featureType>", f"<height>{h}</height>", f"<width>{w}</width>",
               f"<stageParams><maxWeakCount>{max(len(s.features) for s in self.stages)}</maxWeakCount></stageParams>",
               "<featureParams><maxCatCount>256</maxCatCount><featSize>1</featSize></featureParams>",
               f"<stageNum>{len(self.stages)}</stageNum>", "<stages>"]
        for s in self.stages:
            out.append(f"<_><maxWeakCount>{len(s.features)}</maxWeakCount>"
                       f"<stageThreshold>{s.threshold!r}</stageThreshold><weakClassifiers>")
            for f, sub, lv in zip(s.features, s.subsets, s.leaves):
                words = " ".join(str(v) for v in _subset_words(sub))
                out.append(f"<_><internalNodes>0 -1 {int(f)} {words}</internalNodes>"
                           f"<leafValues>{float(lv[0])!r} {float(lv[1])!r}</leafValues></_>")
            out.append("</weakClassifiers></_>")
        out.append("</stages><features>")
        for x, y, bw, bh in self.rects:
            out.append(f"<_><rect>{int(x)} {int(y)} {int(bw)} {int(bh)}</rect></_>")
        out.append("</features></cascade></opencv_storage>")
        return "\n".join(out) + "\n"

    @classmethod
    def from_xml(cls, text: str, *, source: str = "cascade") -> "LBPCascade":
        """Read a cascade written by :meth:`to_xml` (or any OpenCV LBP cascade of stumps).

        Raises
        ------
        FileFormatError
            Not an OpenCV LBP cascade XML of categorical stumps, or truncated.
        """
        try:
            root = ET.fromstring(text)
        except ET.ParseError as e:
            raise FileFormatError(source, f"not a readable cascade XML ({e}); rebuild it with "
                                  "`markerless train-eigenfaces`") from None
        c = root.find("cascade")
        try:
            if c is None or c.findtext("featureType", "").strip() != "LBP":
                raise ValueError("not an LBP cascade")
            h, w = int(c.findtext("height")), int(c.findtext("width"))
            rects = [[int(v) for v in r.text.split()] for r in c.find("features").iter("rect")]
            stages = []
            for st in c.find("stages").findall("_"):
                feats, subs, leaves = [], [], []
                for wc in st.find("weakClassifiers").findall("_"):
                    nodes = [int(v) for v in wc.findtext("internalNodes").split()]
                    if len(nodes) != 11 or nodes[:2] != [0, -1]:
                        raise ValueError("only stumps (one node, 8 subset words) are supported")
                    feats.append(nodes[2])
                    subs.append(_subset_bits(nodes[3:]))
                    leaves.append([float(v) for v in wc.findtext("leafValues").split()])
                stages.append(Stage(np.array(feats), np.array(subs), np.array(leaves),
                                    float(st.findtext("stageThreshold"))))
        except (AttributeError, TypeError, ValueError, ShapeError, InputError) as e:
            raise FileFormatError(source, f"not an LBP cascade of stumps as written here ({e})") from None
        m = re.search(re.escape(CASCADE_FORMAT) + r": (.*?) -->", text, re.S)
        info = {}
        if m:
            try:
                info = json.loads(m.group(1).replace("- -", "--"))
            except ValueError:
                info = {"notes": m.group(1).strip()}
        return cls((h, w), np.array(rects), tuple(stages), info)

    def opencv(self) -> cv2.CascadeClassifier:
        """A ``cv2.CascadeClassifier`` running this cascade (read from memory, no file; made once
        per cascade object and kept)."""
        clf = self.__dict__.get("_clf")
        if clf is not None:
            return clf
        fs = cv2.FileStorage(self.to_xml(), cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)
        clf = cv2.CascadeClassifier()
        ok = clf.read(fs.getFirstTopLevelNode())
        fs.release()
        if not ok or clf.empty():
            raise FileFormatError("cascade", "OpenCV could not read it")
        object.__setattr__(self, "_clf", clf)
        return clf


def _comment(info: Mapping[str, Any]) -> str:
    return json.dumps(dict(info), sort_keys=True).replace("--", "- -")


def _subset_words(bits: np.ndarray) -> list[int]:
    """256 bools as OpenCV's eight signed 32-bit words (word ``c >> 5``, bit ``c & 31``)."""
    b = np.asarray(bits, bool).reshape(8, 32).astype(np.int64)
    words = (b << np.arange(32)).sum(axis=1)
    return [int(v - (1 << 32)) if v >= (1 << 31) else int(v) for v in words]


def _subset_bits(words) -> np.ndarray:
    u = np.array([int(v) & 0xFFFFFFFF for v in words], np.int64)
    return ((u[:, None] >> np.arange(32)) & 1).astype(bool).reshape(256)


# ----------------------------------------------------------------------------------------------
# features


def all_features(window: tuple[int, int], max_block: int | None = None) -> np.ndarray:
    """Every MB-LBP feature of a window: (F, 4) int64 ``(x, y, bw, bh)``, grouped by block size.

    Parameters
    ----------
    window : (h, w) pixels
    max_block : int, optional; the largest block side (default: a third of the window)
    """
    h, w = window
    out = []
    for bh in range(1, h // 3 + 1):
        for bw in range(1, w // 3 + 1):
            if max_block is not None and max(bw, bh) > max_block:
                continue
            ys, xs = np.mgrid[0 : h - 3 * bh + 1, 0 : w - 3 * bw + 1]
            out.append(np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, bw), np.full(xs.size, bh)], axis=1))
    return np.concatenate(out).astype(np.int64)


def lbp_codes(windows: np.ndarray, rects: np.ndarray) -> np.ndarray:
    """The MB-LBP code of each feature of each window, as OpenCV computes it.

    Parameters
    ----------
    windows : (N, h, w) uint8 grey windows
    rects : (F, 4) int, ``(x, y, bw, bh)`` in window pixels

    Returns
    -------
    codes : (N, F) uint8
    """
    win = np.asarray(windows)
    if win.ndim != 3 or win.dtype != np.uint8:
        raise ShapeError(f"windows: expected (N, h, w) uint8, got {win.shape} {win.dtype}")
    rects = np.asarray(rects, dtype=np.int64).reshape(-1, 4)
    N, h, w = win.shape
    ii = np.zeros((N, h + 1, w + 1), np.int32)
    ii[:, 1:, 1:] = win.astype(np.int32).cumsum(1).cumsum(2)
    out = np.empty((N, len(rects)), np.uint8)
    # features of one block size share the block sums of every position
    sizes = rects[:, 2:]
    for bw, bh in np.unique(sizes, axis=0):
        sel = np.flatnonzero((sizes[:, 0] == bw) & (sizes[:, 1] == bh))
        B = ii[:, bh:, bw:] - ii[:, :-bh, bw:] - ii[:, bh:, :-bw] + ii[:, :-bh, :-bw]  # (N, h+1-bh, w+1-bw)
        x, y = rects[sel, 0], rects[sel, 1]
        c = B[:, y + bh, x + bw]
        code = np.zeros((N, len(sel)), np.uint8)
        for k, (i, j) in enumerate(_BITS):
            code |= (B[:, y + i * bh, x + j * bw] >= c).astype(np.uint8) << np.uint8(7 - k)
        out[:, sel] = code
    return out


def to_uint8(grey: np.ndarray) -> np.ndarray:
    """Grey values (about 0..1) as the uint8 image the cascade sees: ``clip(round(255 g), 0, 255)``.

    Parameters
    ----------
    grey : (H, W) float grey values

    Returns
    -------
    (H, W) uint8
    """
    g = np.asarray(grey, dtype=np.float32)
    return np.clip(g * 255.0 + 0.5, 0, 255).astype(np.uint8)


def base_image(grey: np.ndarray, window: tuple[int, int], min_size: float) -> np.ndarray:
    """The image the first stage scans: :func:`to_uint8` of it shrunk (area averaging) so that the
    cascade's window is a ``min_size``-pixel face (by ``w / min_size``; at least one pixel more
    than the window each way).

    Parameters
    ----------
    grey : (H, W) float grey values
    window : (h, w) of the cascade
    min_size : float, pixels of the image

    Returns
    -------
    (H_b, W_b) uint8, ``H_b = max(round(H w / min_size), h + 1)`` and the same for ``W_b``
    """
    H, W = grey.shape
    h, w = window
    s0 = w / float(min_size)
    size = (max(int(round(W * s0)), w + 1), max(int(round(H * s0)), h + 1))
    return cv2.resize(to_uint8(grey), size, interpolation=cv2.INTER_AREA)


def opencv_levels(image_u8: np.ndarray, window: tuple[int, int], scale_step: float, n_levels: int) -> list:
    """The images ``detectMultiScale`` scans at factors ``scale_step ** j`` (j = 0..n_levels-1):
    the image resized bilinearly (OpenCV's ``INTER_LINEAR_EXACT``, as its cascade engine does) to
    ``round(W / f) x round(H / f)``; levels too small for the window (OpenCV stops there) are left
    out. :func:`grid` gives the windows it scans on each.

    Returns
    -------
    list of (factor, (H_j, W_j) uint8)
    """
    H, W = image_u8.shape
    h, w = window
    out = []
    f = 1.0
    for _ in range(int(n_levels)):
        sz = (int(round(W / f)), int(round(H / f)))
        if sz[0] - w <= 0 or sz[1] - h <= 0:
            break
        lev = image_u8 if sz == (W, H) else cv2.resize(image_u8, sz, interpolation=cv2.INTER_LINEAR_EXACT)
        out.append((f, lev))
        f *= scale_step
    return out


def hit_positions(hits: np.ndarray, window: tuple[int, int], scale_step: float) -> tuple:
    """Where ``detectMultiScale``'s raw hits (``minNeighbors=0``) are on its levels.

    Parameters
    ----------
    hits : (n, 4) int, (x, y, w, h) rectangles in pixels of the image scanned
    window : (h, w) of the cascade
    scale_step : float, the ``scaleFactor`` of the scan

    Returns
    -------
    level, rows, cols : (n,) int; level ``j`` is the image at factor ``scale_step ** j``
        (:func:`opencv_levels`), ``(rows, cols)`` the windows' top-left pixels there
    """
    hits = np.asarray(hits).reshape(-1, 4)
    j = np.rint(np.log(hits[:, 2] / window[1]) / math.log(scale_step)).astype(np.intp)
    f = float(scale_step) ** j.astype(np.float64)
    return j, np.rint(hits[:, 1] / f).astype(np.intp), np.rint(hits[:, 0] / f).astype(np.intp)


def grid(level_shape: tuple[int, int], window: tuple[int, int], factor: float) -> tuple[np.ndarray, np.ndarray]:
    """The top-left pixels of the windows ``detectMultiScale`` scans on a level: every second row
    and column (every one when ``factor > 2``), up to the last that fits.

    Returns
    -------
    rows, cols : (n,) int64
    """
    H, W = level_shape
    h, w = window
    step = 1 if factor > 2 else 2
    r, c = np.mgrid[0 : H - h + 1 : step, 0 : W - w + 1 : step]
    return r.ravel(), c.ravel()
