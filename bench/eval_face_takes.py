"""An eigenface model on the synthetic face takes, by the tests' measure: for trials of
``markerless train-eigenfaces`` and of the follower's settings before they ship.

``python bench/eval_face_takes.py MODEL.npz [--takes DIR] [--dump FILE] [--jobs N]`` renders (once,
into ``--takes``) the four sets of takes that BENCHMARKS.md reports: "validation 2" (ten 1 s takes)
and "validation 3" (twelve 3 s takes, as long as the bar's), the sets trials, ``THRESHOLD_MARGIN``,
``TRACK_MARGIN`` and the follower's frame limits are chosen on; the issue's bar (two 3 s face-mono
takes and one 3 s face-stereo take, 360 camera frames) and the tests' short takes (90 frames).
Each camera frame is scanned once, down to 7 score units under the model's threshold (2,640
frames: 10 min with two processes on a 2-core machine, 2026-12-21); the candidates are kept in
``--dump`` and the table is computed from them: recall and false positives per frame of every
frame on its own (``detect``, margin 0) and followed from frame to frame
(:func:`tracking.face.detection.follow.follow_step`) at several track margins, ``max_tracked_frames`` and
``max_missed_frames``. A detection finds the face as in ``tests/markerless/test_face_takes.py``:
centre within 10 % of the truth box's width, width 0.7-1.4 times the truth's. ``--offsets`` adds
rows at thresholds above or below the model's (within the scan's depth); the last line names the
settings chosen by the rule the shipped ones were (:data:`CHOOSE_ON`, :data:`CHOOSE_MAX_FP`). ``--stride 2``
scans on the grid as ``detect`` does by default (``--coarse-margin``); ``--live`` instead follows the faces of every
take as ``follow_faces`` ships (which scans every window only near the faces it follows, so a dump cannot stand for
it) and prints each set's recall and false positives.

Not run by ``bench/run.py`` (a model evaluation, not a timing); not part of the tests.
"""

from __future__ import annotations

import argparse
import itertools
import multiprocessing as mp
import os
import pickle
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

#: (preset, seed, seconds or None for the preset's 3 s) per set.
TAKES = {
    "validation 2": [("face-mono", s, 1.0) for s in (6, 13, 15, 28, 37)]
    + [("face-stereo", s, 1.0) for s in (8, 14, 20, 35, 38)],
    "validation 3": [("face-mono", s, None) for s in (301, 302, 305, 307, 310, 312)]
    + [("face-stereo", s, None) for s in (303, 304, 306, 308, 309, 311)],
    "issue bar": [("face-mono", 201, None), ("face-mono", 202, None), ("face-stereo", 203, None)],
    "short": [("face-mono", 101, 1.0), ("face-stereo", 102, 1.0)],
}
DEPTH = 7.0  # score units under the threshold the candidates are kept to
MARGINS = (0.0, 1.0, 2.0, 3.0, 4.0, 4.5, 5.0, 5.5, 6.0, 6.5, 7.0)  # track margins (0: every frame alone)
TRACKED = (10, 20, 30)  # max_tracked_frames
MISSED = (0, 1, 2)  # max_missed_frames
#: The settings are chosen on these sets: the best recall over their frames with at most this many
#: false positives per frame, the smallest settings of equals.
CHOOSE_ON = ("validation 2", "validation 3")
CHOOSE_MAX_FP = 0.025


def render(root: Path) -> None:
    """Every take of :data:`TAKES` under ``root`` (those already there are kept)."""
    from markerless.synthetic.presets import SynthOptions, synthesize

    for group in TAKES.values():
        for preset, seed, seconds in group:
            folder = root / f"{preset}-{seed}"
            if not (folder / "take.json").exists():
                print(f"rendering {folder.name}", file=sys.stderr, flush=True)
                synthesize(folder, SynthOptions(preset, seed=seed, seconds=seconds))


def _opened(model_path: Path, folder: Path) -> tuple:
    """A worker's ``(model, truth boxes {camera: (n_frames, 4)}, frames)`` for a take: ``frames()``
    iterates ``(frame index, {camera: image})``."""
    from capture.frames import iter_frames
    from capture.take import Take
    from markerless.face_truth import truth_face_boxes
    from tracking.face.detection.modelfile import load_model

    return load_model(model_path), truth_face_boxes(folder), lambda: iter_frames(Take.open(folder))


def _scan_take(args) -> tuple[int, dict]:
    """One take's ``(seed, {camera: [(boxes, scores, truth box), ...]})`` (a worker of :func:`scan`)."""
    model_path, folder, seed, scan_kw = args
    from tracking.face.detection.detect import DEFAULT_ANGLES, candidates

    model, truth, frames_of = _opened(model_path, folder)
    rows: dict = {}
    for i, frames in frames_of():
        for cam, img in frames.items():
            b, s = candidates(img, model, model.threshold - DEPTH, angles=DEFAULT_ANGLES, **scan_kw)
            rows.setdefault(cam, []).append((b, s, truth[cam][i]))
    print(f"scanned {folder.name}", file=sys.stderr, flush=True)
    return seed, rows


def scan(model_path: Path, root: Path, jobs: int = 1, **scan_kw) -> dict:
    """``{"threshold": t, "takes": {seed: {camera: [(boxes (N, 4), scores (N,), truth box (4,)), ...]}}}``:
    each frame's candidate windows down to ``threshold - DEPTH``, ``jobs`` takes at a time; ``scan_kw``
    (``stride``, ``coarse_margin``) as :func:`~tracking.face.detection.detect.candidates` takes them."""
    from tracking.face.detection.modelfile import load_model

    return {"threshold": load_model(model_path).threshold, "takes": _every_take(_scan_take, model_path, root, scan_kw, jobs)}


def _every_take(worker, model_path: Path, root: Path, arg, jobs: int) -> dict:
    """``{seed: worker((model_path, take folder, seed, arg))}`` over every take, the longest
    first, ``jobs`` at a time (one core each)."""
    work = [(model_path, root / f"{preset}-{seed}", seed, arg) for group in TAKES.values() for preset, seed, _ in group]
    work.sort(key=lambda w: -sum(f.stat().st_size for f in (w[1] / "videos").glob("*")))
    if jobs <= 1:
        return dict(map(worker, work))
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    with mp.get_context("spawn").Pool(jobs) as pool:
        return dict(pool.imap_unordered(worker, work))


def _live_take(args) -> tuple[int, tuple[int, int, int]]:
    """One take's ``(seed, (frames, found, false positives))`` with ``follow_faces`` as it ships
    (a worker of :func:`live`)."""
    model_path, folder, seed, first_stage = args
    from tracking.face.detection.detect import match_detections
    from tracking.face.detection.follow import follow_faces

    model, truth, frames_of = _opened(model_path, folder)
    kw = {}
    if first_stage is not None:
        from tracking.face.detection.cascadefile import load_cascade

        kw["first_stage"] = None if first_stage == "none" else load_cascade(first_stage)
    per_cam: dict = {}
    for _, frames in frames_of():
        for cam, img in frames.items():
            per_cam.setdefault(cam, []).append(img)
    n = found = fps = 0
    for cam, imgs in per_cam.items():
        for i, dets in enumerate(follow_faces(imgs, model, **kw)):
            hit, fp = match_detections(np.array([d.box for d in dets]).reshape(-1, 4), truth[cam][i][None], centre_tol=0.10)
            n, found, fps = n + 1, found + int(hit[0]), fps + int(fp.sum())
    print(f"followed {folder.name}", file=sys.stderr, flush=True)
    return seed, (n, found, fps)


def live(model_path: Path, root: Path, jobs: int = 1, first_stage: str | None = None) -> None:
    """Print each set's recall and false positives per frame with the faces followed as
    ``markerless detect faces VIDEO`` follows them (:func:`~tracking.face.detection.follow.follow_faces`
    with its defaults, every frame), ``jobs`` takes at a time; ``first_stage``: a cascade file
    to scan with (``"none"``: no first stage), default as ``follow_faces`` ships."""
    done = _every_take(_live_take, model_path, root, first_stage, jobs)
    for name, group in TAKES.items():
        n, f, p = (sum(done[s][k] for _, s, _ in group) for k in range(3))
        per = " ".join(f"{s}:{done[s][1]}/{done[s][0]}" for _, s, _ in group)
        print(f"{name}: {n} frames, recall {f / n:.3f}, {p / n:.3f} false positives per frame ({per})", flush=True)


def evaluate(dump: dict, margin: float, max_tracked: int = 10, max_missed: int = 0) -> dict:
    """Per set: (frames, found, false positives, {seed: recall}) at one track margin (0: every
    frame on its own) and the follower's frame limits."""
    from tracking.face.detection.detect import match_detections
    from tracking.face.detection.follow import follow_step

    thr = dump["threshold"]
    follow, lo = margin > 0, dump["threshold"] - margin
    res = {}
    for name, group in TAKES.items():
        n = found = fps = 0
        per = {}
        for _, seed, _ in group:
            tn = tf = 0
            for rows in dump["takes"][seed].values():
                tracks: list = []
                for boxes, scores, truth in rows:
                    dets, tracks = follow_step(tracks if follow else [], boxes, scores, threshold=thr, track_threshold=lo,
                                               max_tracked_frames=max_tracked, max_missed_frames=max_missed)
                    got = np.array([d.box for d in dets]).reshape(-1, 4)
                    hit, fp = match_detections(got, truth[None], centre_tol=0.10)
                    tn += 1
                    tf += int(hit[0])
                    fps += int(fp.sum())
            n += tn
            found += tf
            per[seed] = tf / tn
        res[name] = (n, found, fps, per)
    return res


_DUMP: dict = {}


def _init_rows(dump: dict) -> None:
    _DUMP.update(dump)


def _row(settings) -> dict:
    """:func:`evaluate` of the dump :func:`_init_rows` set, at (threshold offset, margin, max tracked, max missed)."""
    off, m, tracked, missed = settings
    return evaluate(dict(_DUMP, threshold=_DUMP["threshold"] + off), m, tracked, missed)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("model", type=Path, help="an eigenface model (.npz), e.g. tracking/face/detection/data/eigenfaces_default.npz")
    ap.add_argument("--takes", type=Path, default=Path("out/face-takes"), help="where the takes are rendered (kept)")
    ap.add_argument("--dump", type=Path, help="keep the scanned candidates here; read them back if the file exists")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                    help="processes: takes scanned and table rows computed at once (default: one per core)")
    ap.add_argument("--offsets", default="0", help="comma-separated offsets added to the model's threshold, score units "
                    "(each a set of the table's rows; write --offsets=-1.75,0 when the first is negative)")
    ap.add_argument("--stride", type=int, default=1, help="the scan's first pass: 1 every window (default), 2 the grid")
    ap.add_argument("--coarse-margin", type=float, default=None,
                    help="with --stride 2: how far under the threshold grid maxima are refined (default "
                         "tracking.face.detection.detect.COARSE_MARGIN)")
    ap.add_argument("--live", action="store_true",
                    help="follow the faces of every take with follow_faces as it ships and print each set's figures "
                         "(no dump, no table)")
    ap.add_argument("--first-stage", help="with --live: the first-stage cascade (.xml) follow_faces scans with, or "
                    "'none' for none (default: as it ships)")
    args = ap.parse_args(argv)
    if args.live:
        render(args.takes)
        live(args.model, args.takes, max(int(args.jobs), 1), args.first_stage)
        return 0
    scan_kw = {k: v for k, v in (("stride", args.stride), ("coarse_margin", args.coarse_margin)) if v is not None}
    if args.dump is not None and args.dump.exists():
        dump = pickle.loads(args.dump.read_bytes())
    else:
        render(args.takes)
        dump = scan(args.model, args.takes, max(int(args.jobs), 1), **scan_kw)
        if args.dump is not None:
            args.dump.parent.mkdir(parents=True, exist_ok=True)
            args.dump.write_bytes(pickle.dumps(dump))
    offsets = [float(v) for v in args.offsets.split(",")]
    print(f"{args.model}: threshold {dump['threshold']:.3f}\n")
    print("| threshold offset | margin | max tracked | max missed | "
          + " | ".join(f"{k} recall | false pos/frame" for k in TAKES) + " | bar per take |")
    print("|---" * (2 * len(TAKES) + 5) + "|")
    grid = [(off, m, tracked, missed) for off, m, tracked, missed in itertools.product(offsets, MARGINS, TRACKED, MISSED)
            if not (m == 0 and (tracked, missed) != (TRACKED[0], MISSED[0])) and off - m >= -DEPTH - 1e-9]
    # (every frame alone has no follower settings; rows below the scan's depth are left out)
    if args.jobs > 1 and len(grid) > 1:
        with mp.get_context("spawn").Pool(args.jobs, initializer=_init_rows, initargs=(dump,)) as pool:
            results = pool.map(_row, grid)
    else:
        _init_rows(dump)
        results = list(map(_row, grid))
    rows = []
    for (off, m, tracked, missed), res in zip(grid, results):
        cells = [f"{f / n:.3f} | {p / n:.3f}" for n, f, p, _ in res.values()]
        per = " ".join(f"{s}:{r:.3f}" for s, r in res["issue bar"][3].items())
        label = f"{off:+g} | {m:g} (detect) | - | -" if m == 0 else f"{off:+g} | {m:g} | {tracked} | {missed}"
        print(f"| {label} | " + " | ".join(cells) + f" | {per} |", flush=True)
        n = sum(res[k][0] for k in CHOOSE_ON)
        if m > 0:
            rows.append((sum(res[k][1] for k in CHOOSE_ON) / n, sum(res[k][2] for k in CHOOSE_ON) / n, off, m, tracked, missed))
    ok = [r for r in rows if r[1] <= CHOOSE_MAX_FP]
    if ok:
        best = max(ok, key=lambda r: (r[0], -r[2], -r[3], -r[4], -r[5]))
        print(f"\nchosen on {' + '.join(CHOOSE_ON)} (best recall with <= {CHOOSE_MAX_FP} false positives per frame, "
              f"smallest settings of equals): threshold offset {best[2]:+g}, margin {best[3]:g}, max tracked {best[4]}, "
              f"max missed {best[5]} (recall {best[0]:.4f}, {best[1]:.4f} false positives per frame)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
