"""How well the face tracker's fit lands on real faces: skimage's astronaut and dlib_pascal_faces.

``python bench/eval_face_fit_real.py`` fits each still as ``markerless track face PHOTO`` does
(a guessed pinhole camera, the eigenface detector's box, the first pose, no shape fitting) and
compares the Candide vertices with landmarks:

- the astronaut (``skimage.data.astronaut()``): points placed by hand on the 512 x 512 image
  (outer and inner eye corners, nose tip, mouth corners; listed in :data:`ASTRONAUT`);
- the faces at least 50 px wide of ``../shared/data-real/face/dlib_pascal_faces`` (both files),
  against their 68-point landmarks (iBUG 36, 39, 42, 45, 30, 48, 54), where the detector finds the
  face (a detection overlapping the hand-drawn box by IoU >= 0.3; the others are counted missed).

Errors are in per cent of the inter-ocular distance (between the outer eye corners, the 300-W
normalisation). The issue's bar: the astronaut's points within 5 %, the dlib faces' within 10 %.
"""

from __future__ import annotations

import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

DATA = HERE.parent / ".." / "shared" / "data-real" / "face" / "dlib_pascal_faces"
TITLE = "Face fit on real photographs (per cent of the outer-eye-corner distance)"
#: Candide vertex -> (u, v) pixels on skimage's astronaut, placed by hand (2026-12-22): outer/inner
#: corners of her right (image-left) and left eyes, nose tip, right and left mouth corners.
ASTRONAUT = {53: (192.0, 101.0), 56: (211.0, 102.3), 23: (235.5, 103.3), 20: (259.0, 102.5), 5: (222.5, 126.5),
             64: (204.4, 140.0), 31: (244.4, 140.6)}
#: iBUG 68-point index -> Candide vertex.
IBUG = {36: 53, 39: 56, 42: 23, 45: 20, 30: 5, 48: 64, 54: 31}


def _iou(a, b) -> float:
    x0, y0 = max(a[0], b[0]), max(a[1], b[1])
    x1, y1 = min(a[0] + a[2], b[0] + b[2]), min(a[1] + a[3], b[1] + b[3])
    i = max(0.0, x1 - x0) * max(0.0, y1 - y0)
    return i / (a[2] * a[3] + b[2] * b[3] - i)


def fit_still(image: np.ndarray, box_hint=None):
    """The 113 fitted vertices (pixels) of the face in a photo (the one overlapping ``box_hint``), or None."""
    from calibration.rig import Rig
    from markerless.track_face_app import guessed_camera
    from tracking.face.detection.detect import detect
    from tracking.face.tracker.driver import track_face, vertices_px
    from tracking.face.tracker.tracker import TrackerSettings

    H, W = image.shape[:2]
    rig = Rig((guessed_camera("still", W, H),))
    detector = None
    if box_hint is not None:
        dets = [d for d in detect(image, min_size=30) if _iou(d.box, box_hint) >= 0.3]
        if not dets:
            return None
        best = max(dets, key=lambda d: _iou(d.box, box_hint))
        detector = lambda img, min_size: [best]  # noqa: E731  (the face this landmark set belongs to)
    track = track_face([(0, {"still": image})], rig, settings=TrackerSettings(world_up=(0.0, -1.0, 0.0), min_face_px=30),
                       detector=detector)
    if not track.tracked[0]:
        return None
    return vertices_px(track, rig, ["still"])[0]["still"]


def run() -> list[dict]:
    import cv2
    import skimage.data

    rows = []
    px = fit_still(skimage.data.astronaut()[:, :, ::-1].copy())
    iod = float(np.linalg.norm(np.subtract(ASTRONAUT[20], ASTRONAUT[53])))
    e = [float(np.linalg.norm(px[k] - v) / iod * 100) for k, v in ASTRONAUT.items()] if px is not None else []
    rows.append({"photo": "astronaut", "faces": 1, "found": int(px is not None), "median %": round(float(np.median(e)), 1) if e else None,
                 "worst point %": round(max(e), 1) if e else None, "faces all within bar": int(bool(e) and max(e) <= 5.0), "bar %": 5})
    errs, found, total = [], 0, 0
    for fn in ("training_with_face_landmarks.xml", "testing_with_face_landmarks.xml"):
        path = DATA / fn
        if not path.exists():
            continue
        for im in ET.parse(path).getroot().iter("image"):
            img = cv2.imread(str(DATA / im.get("file")))
            for b in im.iter("box"):
                box = (int(b.get("left")), int(b.get("top")), int(b.get("width")), int(b.get("height")))
                if box[2] < 50:
                    continue
                total += 1
                pts = {int(p.get("name")): (float(p.get("x")), float(p.get("y"))) for p in b.iter("part")}
                px = fit_still(img, box)
                if px is None:
                    continue
                found += 1
                iod = float(np.linalg.norm(np.subtract(pts[45], pts[36])))
                errs.append([float(np.linalg.norm(px[v] - pts[k]) / iod * 100) for k, v in IBUG.items()])
    if total:
        a = np.array(errs) if errs else np.zeros((0, 7))
        rows.append({"photo": "dlib_pascal_faces >= 50 px", "faces": total, "found": found,
                     "median %": round(float(np.median(a)), 1) if len(a) else None,
                     "worst point %": round(float(a.max()), 1) if len(a) else None,
                     "faces all within bar": int((a.max(axis=1) <= 10.0).sum()) if len(a) else 0, "bar %": 10})
    return rows


if __name__ == "__main__":
    from run import table  # noqa: E402  (bench/run.py beside this file)

    print(table(TITLE, run()))
