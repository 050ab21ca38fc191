"""Eigenfaces against OpenCV: detection (time, recall, false positives) and identification.

Detection: the shipped eigenface model (tracking.face.detection.detect.detect as it runs by default: its
shipped MB-LBP first stage scanning the image, the model verifying the windows near its hits at
each of its in-plane rotations, and upright only; the stride-2 grid, its maxima refined,
detect(stride=2); every window scored, detect(stride=1); and with its prefilter,
detect(cascade=True)) and OpenCV's
haarcascade_frontalface_default (scaleFactor 1.1, minNeighbors 5), both with a 40 px minimum
face, on the same 640 x 480 synthetic frames (a rendered Candide head of 60-200 px over a "room"
or a cluttered background, plus frames without a head). A detection finds the head when its
centre is within 25 % of the face width of the true box's centre and its width is 0.6-1.6 times
the true width (loose enough for Haar's differently framed boxes); every other detection is a
false positive. Time is wall time per frame on this machine, single process, the detectors taking turns frame by
frame (so that CPU steal, which comes and goes, weighs on each alike).

Identification: 12 synthetic identities enrolled with 6 crops each, tested on 8 others each
(poses within 15 degrees); ours (tracking.face.detection.identify.FaceGallery, three metrics) and
cv2.face.EigenFaceRecognizer on the same 25 x 25 crops. Unknown rejection: 6 other people.

LFW: ROC AUC on the held-out lfw_subset split (faces 70-99 against the 100 non-faces).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

TITLE = "Faces"
N_FRAMES = 30  # per background, with a head; plus N_FRAMES // 2 without


def _frames():
    from markerless.faces_training import render_scene

    out = {}
    for bg in ("room", "clutter"):
        heads = [render_scene(s, (640, 480), background=bg, face_width_px=(60.0, 200.0), max_yaw_deg=20.0) for s in range(N_FRAMES)]
        empty = [render_scene(700 + s, (640, 480), background=bg, with_face=False) for s in range(N_FRAMES // 2)]
        out[bg] = (heads, empty)
    return out


def _score(boxes_per_frame, scenes):
    from tracking.face.detection.detect import match_detections

    found, fps = 0, 0
    for boxes, sc in zip(boxes_per_frame, scenes):
        f, fp = match_detections(np.asarray(boxes, float).reshape(-1, 4), sc.boxes, centre_tol=0.25, size_range=(0.6, 1.6))
        found += int(f.sum())
        fps += int(fp.sum())
    n_faces = sum(len(sc.boxes) for sc in scenes)
    return found / max(n_faces, 1), fps / len(scenes)


def detection_rows() -> list[dict]:
    from tracking.face.detection.detect import detect
    from tracking.face.detection.modelfile import load_default

    model = load_default()
    casc = cv2.CascadeClassifier(cv2.data.haarcascades + "haarcascade_frontalface_default.xml")
    frames = _frames()

    def ours(img):
        return [d.box for d in detect(img, model, min_size=40)]

    def ours_upright(img):
        return [d.box for d in detect(img, model, min_size=40, angles=(0.0,))]

    def ours_grid(img):
        return [d.box for d in detect(img, model, min_size=40, stride=2)]

    def ours_every_window(img):
        return [d.box for d in detect(img, model, min_size=40, stride=1)]

    def ours_cascade(img):
        return [d.box for d in detect(img, model, min_size=40, cascade=True)]

    def ours_cascade_upright(img):
        return [d.box for d in detect(img, model, min_size=40, angles=(0.0,), cascade=True)]

    def haar(img):
        g = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        return [tuple(map(float, b)) for b in casc.detectMultiScale(g, scaleFactor=1.1, minNeighbors=5, minSize=(40, 40))]

    rows = []
    for bg, (heads, empty) in frames.items():
        detectors = [("eigenfaces (ours: first stage, rolls -10/0/10 deg)", ours),
                     ("eigenfaces (ours: first stage, upright only)", ours_upright),
                     ("eigenfaces, stride-2 grid (rolls)", ours_grid),
                     ("eigenfaces, every window (rolls)", ours_every_window)]
        if model.prefilter is not None:
            detectors += [("eigenfaces, cascade (rolls -10/0/10 deg)", ours_cascade),
                          ("eigenfaces, cascade (upright only)", ours_cascade_upright)]
        detectors = detectors + [("OpenCV Haar frontalface_default", haar)]
        for _, fn in detectors:
            fn(heads[0].image)  # warm-up
        # every detector on a frame before the next frame: CPU steal that comes and goes over
        # minutes then weighs on all of them alike
        boxes = {name: [] for name, _ in detectors}
        times = {name: 0.0 for name, _ in detectors}
        for sc in heads + empty:
            for name, fn in detectors:
                t0 = time.perf_counter()
                boxes[name].append(fn(sc.image))
                times[name] += time.perf_counter() - t0
        for name, _ in detectors:
            recall, fp = _score(boxes[name], heads + empty)
            rows.append({"background": bg, "detector": name, "ms/frame": 1000 * times[name] / len(boxes[name]),
                         "recall": recall, "false pos/frame": fp, "frames": f"{len(heads)} + {len(empty)} empty"})
    return rows


def astronaut_rows() -> list[dict]:
    from skimage import data

    from tracking.face.detection.detect import box_iou, detect
    from tracking.face.detection.modelfile import load_default

    img = np.ascontiguousarray(data.astronaut()[:, :, ::-1])
    truth = np.array([[175.6, 62.2, 114.7, 114.7]])
    casc = cv2.CascadeClassifier(cv2.data.haarcascades + "haarcascade_frontalface_default.xml")
    rows = []
    detect(img, load_default(), min_size=40)  # warm-up (the model, torch, the FFT plans)
    t0 = time.perf_counter()
    ours = [d.box for d in detect(img, load_default(), min_size=40)]
    t1 = time.perf_counter()
    haar = casc.detectMultiScale(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), 1.1, 5, minSize=(40, 40))
    t2 = time.perf_counter()
    for name, boxes, dt in (("eigenfaces (ours)", ours, t1 - t0), ("OpenCV Haar", [tuple(map(float, b)) for b in haar], t2 - t1)):
        b = np.asarray(boxes, float).reshape(-1, 4)
        iou = box_iou(b, truth)[:, 0] if len(b) else np.zeros(0)
        rows.append({"detector": name, "detections": len(b), "best IoU with the face": float(iou.max()) if len(iou) else 0.0,
                     "false positives (IoU < 0.3)": int(np.sum(iou < 0.3)), "ms": 1000 * dt})
    return rows


def identification_rows() -> list[dict]:
    from markerless.faces_training import render_identity_set
    from tracking.face.detection.identify import FaceGallery

    ids = list(range(20000, 20012))
    enrol, le = render_identity_set(ids, 6, seed=1)
    test, lt = render_identity_set(ids, 8, seed=2)
    unknown, _ = render_identity_set(list(range(20100, 20106)), 4, seed=3)
    rows = []
    for metric in ("intrapersonal", "mahalanobis", "euclidean"):
        g = FaceGallery(metric=metric)
        for i in ids:
            g.enroll(str(i), enrol[le == i])
        d = g.distances(test)
        res = g.identify_many(test)
        rows.append({
            "method": f"FaceGallery metric={metric} (ours)",
            "top-1 (with rejection)": float(np.mean([n == str(lab) for (n, _), lab in zip(res, lt)])),
            "top-1 (nearest only)": float(np.mean(np.array(ids)[np.argmin(d, axis=1)] == lt)),
            "unknown rejected": float(np.mean([n is None for n, _ in g.identify_many(unknown)])),
        })
    u8 = lambda c: np.clip(c * 255, 0, 255).astype(np.uint8)  # noqa: E731
    for k in (0, 20):
        rec = cv2.face.EigenFaceRecognizer_create(num_components=k)
        rec.train([u8(c) for c in enrol], le.astype(np.int32))
        pred = np.array([rec.predict(u8(c))[0] for c in test])
        rows.append({"method": f"cv2.face.EigenFaceRecognizer num_components={k or 'all'}",
                     "top-1 (with rejection)": "", "top-1 (nearest only)": float(np.mean(pred == lt)), "unknown rejected": ""})
    return rows


def lfw_rows() -> list[dict]:
    from tracking.face.detection.eigenfaces import EigenfaceModel
    from tracking.face.detection.evaluate import evaluate_lfw, roc_auc
    from tracking.face.detection.modelfile import load_default
    from tracking.face.detection.training_data import lfw_evaluation_split, lfw_training_faces

    faces, nonfaces = lfw_evaluation_split()
    base = EigenfaceModel.fit(lfw_training_faces(), n_components=5, detrend="mean", min_std=0.0)
    rows = [{"model": "plain DFFS, 5 components, faces 0-69 (baseline)", "AUC": roc_auc(-base.distances(faces)[1], -base.distances(nonfaces)[1])}]
    m = load_default()
    rows.append({"model": "default: ML score (DIFS + DFFS) of its face space", "AUC": roc_auc(m.log_likelihood(faces), m.log_likelihood(nonfaces))})
    ev = evaluate_lfw(m)
    rows.append({"model": "default: learned score (shipped)", "AUC": ev["auc"], "recall at threshold": ev.get("recall", ""),
                 "non-faces at threshold": ev.get("false_positive_rate", "")})
    return rows


def run() -> dict[str, list[dict]]:
    return {
        "Face detection, 640x480 synthetic frames, min face 40 px": detection_rows(),
        "Face detection on skimage astronaut (512x512)": astronaut_rows(),
        "Identification, 12 synthetic Candide identities (25x25 crops)": identification_rows(),
        "lfw_subset evaluation split (faces 70-99 vs 100 non-faces), ROC AUC": lfw_rows(),
    }


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from run import table

    for title, rows in run().items():
        print(table(title, rows))
