"""Training the eigenface detector's first stage: an MB-LBP cascade distilled from the model.

The cascade's job (:mod:`tracking.face.detection.staged`) is to pass, on the upright image, a window within
a pixel of every window the model accepts on a face at any of its rolls, and as few other
windows as it can. So its training windows come from the model itself, on frames whose faces
are known (:func:`first_stage_windows`):

- positives: on each frame, every local-maximum window the model scores at least ``margin``
  under its threshold (every window scored, every roll searched) that lies on a known face
  (centre within a quarter of the face's width, width 0.7-1.4 times), taken upright on the
  cascade's level of that size, with its 8 neighbours (the scan's grid has step 2); plus
  aligned face crops, if given;
- negatives: windows of the same frames' cascade levels that overlap no known face (IoU under
  0.3), mined afresh for every stage among those the cascade so far passes (:class:`WindowPool`).
  The model's own false positives are among them: the cascade may reject what the model would
  wrongly accept.

:func:`fit_first_stage` then boosts the cascade (:func:`tracking.face.detection.boost.fit_cascade`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from capture.errors import InputError
from tracking.face.detection.boost import fit_cascade
from tracking.face.detection.cascade import LBPCascade, base_image, grid, hit_positions, opencv_levels, to_uint8
from tracking.face.detection.detect import DEFAULT_ANGLES, box_iou, candidates
from tracking.face.detection.eigenfaces import EigenfaceModel
from tracking.face.detection.modelfile import fingerprint
from tracking.face.detection.training_data import as_scene

__all__ = ["first_stage_windows", "WindowPool", "fit_first_stage", "FIRST_STAGE_SETTINGS"]

#: The pyramid the first stage scans (the model's detection defaults) and the training margin:
#: windows the model scores down to ``margin`` under its threshold count as positives.
FIRST_STAGE_SETTINGS = {"min_size": 40.0, "scale_step": 1.15, "angles": DEFAULT_ANGLES, "margin": 4.0}


def _level_position(box, shape, levels, window, scale_step):
    """(j, row, col) of the cascade-level window nearest a box (x, y, w, h image pixels), or None."""
    H, W = shape
    h, w = window
    f0, lev0 = levels[0]
    fb = box[2] * lev0.shape[1] / W / w  # the box's width in base pixels, over the window's
    j = int(round(math.log(max(fb, 1e-9)) / math.log(scale_step)))
    if not 0 <= j < len(levels):
        return None
    lh, lw = levels[j][1].shape
    u = box[0] + box[2] / 2 - 0.5
    v = box[1] + box[3] / 2 - 0.5
    c = (u + 0.5) * lw / W - 0.5 - (w - 1) / 2
    r = (v + 0.5) * lh / H - 0.5 - (h - 1) / 2
    return j, int(round(r)), int(round(c))


class WindowPool:
    """Face-free windows of a set of frames' cascade levels, for mining negatives.

    Parameters
    ----------
    frames : list of (image shape (H, W), cascade levels (:func:`~tracking.face.detection.cascade.opencv_levels`
        of the frame's :func:`~tracking.face.detection.cascade.base_image`), face boxes (F, 4))
    window : (h, w)
    scale_step : float
    seed : int
    """

    def __init__(self, frames: list, window: tuple[int, int], scale_step: float, seed: int = 0):
        self.frames = frames
        self.window = tuple(window)
        self.scale_step = float(scale_step)
        self.rng = np.random.default_rng(seed)
        self.last_pass_count = None

    def _face_free(self, k, j, r, c):
        shape, levels, truth = self.frames[k]
        if len(truth) == 0 or len(j) == 0:
            return np.ones(len(j), bool)
        H, W = shape
        h, w = self.window
        lh = np.array([levels[i][1].shape[0] for i in j], float)
        lw = np.array([levels[i][1].shape[1] for i in j], float)
        sx, sy = W / lw, H / lh
        boxes = np.stack([c * sx, r * sy, w * sx, h * sy], axis=1)
        return box_iou(boxes, truth).max(axis=1) < 0.3

    def mine(self, cascade: LBPCascade | None, n: int) -> np.ndarray:
        """Up to ``n`` face-free windows the cascade passes (None: any), drawn at random.

        Returns
        -------
        (Q, h, w) uint8
        """
        h, w = self.window
        idx = []
        for k, (shape, levels, truth) in enumerate(self.frames):
            if cascade is None:
                parts = [(np.full(len(r), j), r, c) for j, (f, lev) in enumerate(levels)
                         for r, c in [grid(lev.shape, self.window, f)]]
            else:
                hits = np.asarray(cascade.opencv().detectMultiScale(
                    levels[0][1], scaleFactor=self.scale_step, minNeighbors=0, minSize=(w, h))).reshape(-1, 4)
                if len(hits) == 0:
                    continue
                parts = [hit_positions(hits, self.window, self.scale_step)]
            j, r, c = (np.concatenate(v) for v in zip(*parts))
            m = self._face_free(k, j, r, c)
            idx.append(np.stack([np.full(int(m.sum()), k), j[m], r[m], c[m]], axis=1))
        idx = np.concatenate(idx) if idx else np.zeros((0, 4), np.intp)
        self.last_pass_count = len(idx)
        if len(idx) > n:
            idx = idx[self.rng.choice(len(idx), int(n), replace=False)]
        out = np.empty((len(idx), h, w), np.uint8)
        for i, (k, j, r, c) in enumerate(idx):
            out[i] = self.frames[k][1][j][1][r : r + h, c : c + w]
        return out


def first_stage_windows(
    model: EigenfaceModel,
    images: Sequence,
    *,
    min_size: float = FIRST_STAGE_SETTINGS["min_size"],
    scale_step: float = FIRST_STAGE_SETTINGS["scale_step"],
    angles: Sequence[float] = FIRST_STAGE_SETTINGS["angles"],
    margin: float = FIRST_STAGE_SETTINGS["margin"],
    seed: int = 0,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[np.ndarray, WindowPool, dict]:
    """The first stage's training windows from frames whose faces are known.

    Parameters
    ----------
    model : EigenfaceModel with a calibrated threshold
    images : sequence of images (no faces) or (image, face_boxes (F, 4)) pairs
    min_size, scale_step, angles : the detection pyramid and rolls
    margin : float, score units under the threshold
    seed : int (the pool's random draws)
    progress : function (done, total), optional

    Returns
    -------
    positives : (P, h, w) uint8
    pool : WindowPool of the frames' face-free windows
    notes : dict: frames, faces, faces with a positive window, positives
    """
    if not math.isfinite(model.threshold):
        raise InputError("first_stage_windows: the model needs a calibrated threshold")
    window = model.patch_shape
    h, w = window
    pos, frames = [], []
    n_faces = n_found = 0
    for i, item in enumerate(images):
        g, truth = as_scene(item, i)
        levels = opencv_levels(base_image(g, window, min_size), window, scale_step, 256)
        frames.append((g.shape, levels, truth))
        if len(truth) and levels:
            boxes, _ = candidates(g, model, model.threshold - margin, min_size=min_size, scale_step=scale_step,
                                  stride=1, angles=angles)
            for t in truth:
                n_faces += 1
                if len(boxes) == 0:
                    continue
                d = np.hypot(*(boxes[:, :2] + boxes[:, 2:] / 2 - t[:2] - t[2:] / 2).T)
                ratio = boxes[:, 2] / t[2]
                on = boxes[(d <= 0.25 * t[2]) & (ratio >= 0.7) & (ratio <= 1.4)]
                n_found += int(len(on) > 0)
                for b in on:
                    lp = _level_position(b, g.shape, levels, window, scale_step)
                    if lp is None:
                        continue
                    j, r, c = lp
                    lev = levels[j][1]
                    for dr in (-1, 0, 1):
                        for dc in (-1, 0, 1):
                            if 0 <= r + dr <= lev.shape[0] - h and 0 <= c + dc <= lev.shape[1] - w:
                                pos.append(lev[r + dr : r + dr + h, c + dc : c + dc + w])
        if progress is not None:
            progress(i + 1, len(images))
    positives = np.array(pos, np.uint8).reshape(-1, h, w)
    notes = {"frames": len(frames), "faces": n_faces, "faces_with_positives": n_found, "positives": len(positives),
             "margin": margin, "min_size": min_size, "scale_step": scale_step, "angles": [float(a) for a in angles]}
    return positives, WindowPool(frames, window, scale_step, seed), notes


def fit_first_stage(
    model: EigenfaceModel,
    images: Sequence,
    *,
    crops: Sequence[np.ndarray] = (),
    n_stages: int = 14,
    n_negatives: int = 20000,
    hit_rate: float = 0.995,
    max_false_alarm: float = 0.4,
    max_weak: int = 60,
    margin: float = FIRST_STAGE_SETTINGS["margin"],
    seed: int = 0,
    progress: Callable[[str], None] | None = None,
) -> tuple[LBPCascade, dict]:
    """Train the model's first-stage cascade (see the module docstring).

    Parameters
    ----------
    model : EigenfaceModel with a calibrated threshold
    images : frames, as :func:`first_stage_windows`
    crops : sequence of (N_i, h, w) float grey face crops aligned as the model's, optional
        More positives, each array a group of its own (:func:`tracking.face.detection.boost.fit_stage`'s
        ``groups``: e.g. real faces apart from rendered ones, so that the cascade keeps the
        real ones though they are few); the frames' windows are group 0.
    n_stages, n_negatives, hit_rate, max_false_alarm, max_weak
        See :func:`tracking.face.detection.boost.fit_cascade`.
    margin, seed
    progress : function (str) -> None, optional

    Returns
    -------
    cascade : LBPCascade (``info``: the notes)
    notes : dict
    """
    say = progress or (lambda s: None)

    def scanned(done, total):
        if done % 100 == 0 or done == total:
            say(f"  the model has scanned {done} of {total} frames")

    positives, pool, notes = first_stage_windows(model, images, margin=margin, seed=seed, progress=scanned)
    parts, groups = [positives], [np.zeros(len(positives), np.intp)]
    for k, c in enumerate(crops):
        c = to_uint8(np.asarray(c, np.float64))
        parts.append(c)
        groups.append(np.full(len(c), k + 1, np.intp))
    positives, groups = np.concatenate(parts), np.concatenate(groups)
    notes["positives_per_group"] = [int(len(p)) for p in parts]
    if len(positives) == 0:
        raise InputError("fit_first_stage: no positive windows (no known face the model accepts)")
    say(f"{len(positives)} positive windows ({notes['faces_with_positives']} of {notes['faces']} faces), "
        f"{len(pool.frames)} frames to mine")

    def mine(cascade, n):
        out = pool.mine(cascade, n)
        say(f"  {pool.last_pass_count} face-free windows pass")
        return out

    cascade, boost_notes = fit_cascade(positives, mine, n_stages=n_stages, n_negatives=n_negatives, hit_rate=hit_rate,
                                       max_false_alarm=max_false_alarm, max_weak=max_weak, groups=groups, seed=seed,
                                       progress=say)
    notes = {**notes, "positives": int(len(positives)), "threshold": float(model.threshold),
             "model": fingerprint(model), **boost_notes}
    return LBPCascade(cascade.window, cascade.rects, cascade.stages, notes), notes
