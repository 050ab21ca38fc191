"""An eigenface model on the synthetic face takes, by the tests' measure: for trials of
``markerless train-eigenfaces`` before one ships.

``python bench/eval_face_takes.py MODEL.npz [--takes DIR] [--dump FILE]`` renders (once, into
``--takes``) the three sets of takes that BENCHMARKS.md reports: "validation 2" (ten 1 s takes,
the set trials and ``TRACK_MARGIN`` are chosen on), the issue's bar (two 3 s face-mono takes and
one 3 s face-stereo take, 360 camera frames) and the tests' short takes (90 frames). Each camera
frame is scanned once, down to 5 score units under the model's threshold (about 1 s per 320 x 240
frame, 17 min for the 1,020 frames); the candidates are kept in ``--dump`` and the table is
computed from them: recall and false positives per frame of every frame on its own (``detect``,
margin 0) and followed from frame to frame (:func:`tracking.face.follow.follow_step`) at several
track margins. A detection finds the face as in ``tests/markerless/test_face_takes.py``: centre
within 10 % of the truth box's width, width 0.7-1.4 times the truth's.

Not run by ``bench/run.py`` (a model evaluation, not a timing); not part of the tests.
"""

from __future__ import annotations

import argparse
import pickle
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

#: (preset, seed, seconds or None for the preset's 3 s) per set.
TAKES = {
    "validation 2": [("face-mono", s, 1.0) for s in (6, 13, 15, 28, 37)]
    + [("face-stereo", s, 1.0) for s in (8, 14, 20, 35, 38)],
    "issue bar": [("face-mono", 201, None), ("face-mono", 202, None), ("face-stereo", 203, None)],
    "short": [("face-mono", 101, 1.0), ("face-stereo", 102, 1.0)],
}
DEPTH = 5.0  # score units under the threshold the candidates are kept to
MARGINS = (0.0, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 4.5, 5.0)


def render(root: Path) -> None:
    """Every take of :data:`TAKES` under ``root`` (those already there are kept)."""
    from markerless.synthetic.presets import SynthOptions, synthesize

    for group in TAKES.values():
        for preset, seed, seconds in group:
            folder = root / f"{preset}-{seed}"
            if not (folder / "take.json").exists():
                print(f"rendering {folder.name}", file=sys.stderr, flush=True)
                synthesize(folder, SynthOptions(preset, seed=seed, seconds=seconds))


def scan(model_path: Path, root: Path) -> dict:
    """``{"threshold": t, "takes": {seed: {camera: [(boxes (N, 4), scores (N,), truth box (4,)), ...]}}}``:
    each frame's candidate windows down to ``threshold - DEPTH``."""
    from capture.frames import iter_frames
    from capture.take import Take
    from markerless.face_truth import truth_face_boxes
    from tracking.face.detect import DEFAULT_ANGLES, candidates
    from tracking.face.modelfile import load_model

    model = load_model(model_path)
    thr = model.threshold
    out = {"threshold": thr, "takes": {}}
    for group in TAKES.values():
        for preset, seed, _ in group:
            folder = root / f"{preset}-{seed}"
            truth = truth_face_boxes(folder)
            rows: dict = {}
            for i, frames in iter_frames(Take.open(folder)):
                for cam, img in frames.items():
                    b, s = candidates(img, model, thr - DEPTH, angles=DEFAULT_ANGLES, stride=1)
                    rows.setdefault(cam, []).append((b, s, truth[cam][i]))
            out["takes"][seed] = rows
            print(f"scanned {folder.name}", file=sys.stderr, flush=True)
    return out


def evaluate(dump: dict, margin: float) -> dict:
    """Per set: (frames, found, false positives, {seed: recall}) at one track margin (0: every
    frame on its own)."""
    from tracking.face.detect import match_detections
    from tracking.face.follow import follow_step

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
                    dets, tracks = follow_step(tracks if follow else [], boxes, scores, threshold=thr, track_threshold=lo)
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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("model", type=Path, help="an eigenface model (.npz), e.g. tracking/face/data/eigenfaces_default.npz")
    ap.add_argument("--takes", type=Path, default=Path("out/face-takes"), help="where the takes are rendered (kept)")
    ap.add_argument("--dump", type=Path, help="keep the scanned candidates here; read them back if the file exists")
    args = ap.parse_args(argv)
    if args.dump is not None and args.dump.exists():
        dump = pickle.loads(args.dump.read_bytes())
    else:
        render(args.takes)
        dump = scan(args.model, args.takes)
        if args.dump is not None:
            args.dump.parent.mkdir(parents=True, exist_ok=True)
            args.dump.write_bytes(pickle.dumps(dump))
    print(f"{args.model}: threshold {dump['threshold']:.3f}\n")
    print("| margin | " + " | ".join(f"{k} recall | false pos/frame" for k in TAKES) + " | per take |")
    print("|---" * (2 * len(TAKES) + 2) + "|")
    for m in MARGINS:
        res = evaluate(dump, m)
        cells = [f"{f / n:.3f} | {p / n:.3f}" for n, f, p, _ in res.values()]
        per = " ".join(f"{s}:{r:.3f}" for _, _, _, d in list(res.values())[:2] for s, r in d.items())
        print(f"| {m:g}{' (detect)' if m == 0 else ''} | " + " | ".join(cells) + f" | {per} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
