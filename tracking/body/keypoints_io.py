"""Reading and writing 2D body keypoints of detectors: OpenPose JSON per frame, COCO-17 JSON.

A keypoint folder (``track body --keypoints DIR``) holds, for each camera of the rig, either

- ``DIR/<camera>/``: OpenPose's ``--write_json`` output for that camera's video, one file per
  frame, its frame number the last number in its name (OpenPose names them after the video,
  ``cam0_000000000000_keypoints.json``; Pose2Sim keeps ``cam01.0000.json``; files named unlike
  the folder's frames are left out and listed), each::

      {"version": 1.3, "people": [{"person_id": [-1], "pose_keypoints_2d": [x, y, c] * K,
                                   "face_keypoints_2d": [], "hand_left_keypoints_2d": [], ...}]}

  with K = 25 (BODY_25, or BODY_25B: told apart by where keypoint 1 lies, or given) or 18
  (COCO-18), pixels of the video frame, ``x = y = c = 0`` for a keypoint not found; or
- ``DIR/<camera>.json``: COCO-17 keypoints, either a results list ``[{"image_id", "category_id",
  "keypoints": [x, y, s] * 17, "score"}]`` or an annotations document ``{"images": [...],
  "annotations": [{"image_id", "keypoints": [x, y, v] * 17, ...}]}`` (``v``: 0 not labelled,
  1 labelled but hidden, 2 visible; read as confidence 0, 0.5, 1). ``image_id`` is the video
  frame number.

Frame numbers are the video's; a take's frame t of camera c is video frame t + its offset. A
frame without a file, or a keypoint with confidence 0, is simply missing (NaN). A file that does
not parse, or has another number of keypoints than its folder's first file, is an error naming
it: a half-written folder should be noticed, not tracked around.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from capture.errors import CameraError, FileFormatError, InputError
from capture.jsonfile import atomic_write_bytes
from tracking.body.keypoint_layouts import BODY_25, BODY_25B, COCO_17, COCO_18, KeypointLayout

__all__ = [
    "CameraKeypoints",
    "openpose_filename",
    "write_openpose_frame",
    "read_openpose_dir",
    "read_coco_keypoints",
    "read_keypoints_dir",
]

OPENPOSE_VERSION = 1.3
_LAST_NUMBER = re.compile(r"^(.*?)(\d+)(\D*)$")
_BY_COUNT = {25: BODY_25, 18: COCO_18}
_EMPTY_FIELDS = ("face_keypoints_2d", "hand_left_keypoints_2d", "hand_right_keypoints_2d", "pose_keypoints_3d",
                 "face_keypoints_3d", "hand_left_keypoints_3d", "hand_right_keypoints_3d")


@dataclass(frozen=True, eq=False)
class CameraKeypoints:
    """One camera's detections.

    Attributes
    ----------
    camera : str
    layout : KeypointLayout
    people : dict int -> (P, K, 3) float64
        Video frame -> each detected person's ``x, y`` (pixels; NaN where missing) and confidence
        (0 where missing). Frames without a file are absent.
    source : str
        The folder or file read.
    ignored : tuple of str
        Files of the folder left out: named unlike its frames (stray files).
    """

    camera: str
    layout: KeypointLayout
    people: Mapping[int, np.ndarray]
    source: str
    ignored: tuple[str, ...] = ()

    @property
    def frames(self) -> list[int]:
        return sorted(self.people)


def openpose_filename(stem: str, frame: int) -> str:
    """OpenPose's name for frame ``frame`` of the video ``stem``: ``<stem>_<frame:012d>_keypoints.json``."""
    return f"{stem}_{int(frame):012d}_keypoints.json"


def write_openpose_frame(path: str | os.PathLike, people) -> Path:
    """Write one frame's people as OpenPose writes them (atomically).

    Parameters
    ----------
    path : path-like
    people : (P, K, 3) float64
        ``x, y`` pixels and confidence per keypoint; NaN coordinates or confidence 0 are written
        as ``0, 0, 0`` (OpenPose's "not found").
    """
    a = np.asarray(people, dtype=np.float64)
    if a.ndim != 3 or a.shape[-1] != 3:
        raise InputError(f"write_openpose_frame: people must be (P, K, 3), got {a.shape}")
    out = []
    for p in a:
        missing = ~np.isfinite(p).all(axis=1) | (p[:, 2] <= 0)
        q = np.where(missing[:, None], 0.0, p)
        person = {"person_id": [-1], "pose_keypoints_2d": [round(float(v), 4) for v in q.ravel()]}
        person.update({k: [] for k in _EMPTY_FIELDS})
        out.append(person)
    text = json.dumps({"version": OPENPOSE_VERSION, "people": out}, separators=(",", ":"))
    return atomic_write_bytes(path, text.encode("utf-8"))


def _to_people(flat, K: int, path, field: str, *, annotation: bool = False) -> np.ndarray:
    try:
        a = np.asarray(flat, dtype=np.float64)
    except (TypeError, ValueError):
        raise FileFormatError(path, "expected a list of numbers", field=field) from None
    if a.ndim != 1 or a.size != 3 * K:
        raise FileFormatError(path, f"expected {3 * K} numbers ({K} keypoints x, y, c), got {a.size}", field=field)
    a = a.reshape(K, 3).copy()
    if annotation:
        a[:, 2] = np.where(a[:, 2] >= 2, 1.0, np.where(a[:, 2] >= 1, 0.5, 0.0))
    bad = ~np.isfinite(a).all(axis=1) | (a[:, 2] <= 0)
    a[bad, :2] = np.nan
    a[bad, 2] = 0.0
    return a


def _load(path: Path):
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise FileFormatError(path, f"not valid JSON ({e}); re-run the detector or remove the file") from None


def _frame_files(folder: Path) -> tuple[dict[int, Path], list[str]]:
    """The folder's per-frame JSON files by frame, and the names of the others.

    A file's frame is the last run of digits in its name (``cam0_000000000012_keypoints.json``,
    ``cam01.0012.json``); the files named alike (same text around that number) that are most numerous
    are the frames, others (stray files of another naming) are left out and listed.
    """
    groups: dict[tuple[str, str], dict[int, Path]] = {}
    for p in sorted(folder.iterdir()) if folder.is_dir() else []:
        if not p.is_file() or p.suffix.lower() != ".json":
            continue
        m = _LAST_NUMBER.match(p.name)
        if not m:
            continue
        g = groups.setdefault((m.group(1), m.group(3)), {})
        f = int(m.group(2))
        if f in g:
            raise FileFormatError(p, f"a second file for frame {f} (also {g[f].name}); keep one per frame")
        g[f] = p
    if not groups:
        return {}, []
    key = max(groups, key=lambda k: (len(groups[k]), k[1].endswith("_keypoints.json")))
    others = sorted(p.name for k, g in groups.items() if k != key for p in g.values())
    return groups[key], others


def _detect_25(people: list[np.ndarray]) -> KeypointLayout:
    """BODY_25 or BODY_25B for 25-keypoint detections (pooled over frames, or cameras).

    BODY_25's keypoint 1 (Neck) is the midpoint of 2 and 5 (the shoulders) and 8 (MidHip) that of 9
    and 12 (the hips); in BODY_25B those are eyes, a shoulder, an elbow, a wrist and a hip, which
    are not midpoints of each other. BODY_25 when the median offset from the midpoint is under a
    quarter of the pair's spacing for either relation that could be measured.
    """
    found = []
    for mid, a, b in ((1, 2, 5), (8, 9, 12)):
        ratios = []
        for arr in people:
            ok = (arr[:, [mid, a, b], 2] > 0).all(axis=1)
            for p in arr[ok]:
                width = np.linalg.norm(p[a, :2] - p[b, :2])
                if width > 1.0:
                    ratios.append(np.linalg.norm(p[mid, :2] - 0.5 * (p[a, :2] + p[b, :2])) / width)
        if ratios:
            found.append(float(np.median(ratios)))
    return BODY_25B if found and min(found) > 0.25 else BODY_25


def read_openpose_dir(folder: str | os.PathLike, camera: str | None = None, *,
                      layout: KeypointLayout | None = None) -> CameraKeypoints:
    """Read a folder of OpenPose JSON files, one per frame (one camera).

    Parameters
    ----------
    folder : path-like
    camera : str, optional
        The camera's name (default: the folder's name).
    layout : KeypointLayout, optional
        What the keypoints are. Default: by their count, 18 COCO-18, 25 BODY_25 or BODY_25B (told
        apart by where keypoint 1 lies: between the shoulders, BODY_25's neck, or not).

    Raises
    ------
    FileFormatError
        No keypoint file, a file that does not parse, a person with another keypoint count than
        the folder's (or the layout's), two files for one frame.
    """
    folder = Path(folder)
    files, others = _frame_files(folder)
    if not files:
        raise FileFormatError(folder, "no keypoint files (<name>_<frame>_keypoints.json, one per frame) in this folder")
    K = None if layout is None else layout.n_keypoints
    people = {}
    for f, p in sorted(files.items()):
        doc = _load(p)
        if not isinstance(doc, dict) or not isinstance(doc.get("people"), list):
            raise FileFormatError(p, "expected an object with a \"people\" list (OpenPose --write_json output)", field="people")
        frame_people = []
        for i, person in enumerate(doc["people"]):
            flat = person.get("pose_keypoints_2d") if isinstance(person, dict) else None
            if flat is None:
                raise FileFormatError(p, "missing", field=f"people[{i}].pose_keypoints_2d")
            if K is None:
                if not isinstance(flat, list) or len(flat) % 3 or len(flat) // 3 not in _BY_COUNT:
                    raise FileFormatError(p, f"{len(flat) if isinstance(flat, list) else flat!r} values: expected 75 "
                                          "(BODY_25, BODY_25B) or 54 (COCO-18)", field=f"people[{i}].pose_keypoints_2d")
                K = len(flat) // 3
            frame_people.append(_to_people(flat, K, p, f"people[{i}].pose_keypoints_2d"))
        people[f] = frame_people
    K = 25 if K is None else K  # nobody was ever detected: keep the frames (all empty)
    arrays = {f: np.array(v).reshape(len(v), K, 3) for f, v in people.items()}
    if layout is None:
        layout = COCO_18 if K == 18 else _detect_25(list(arrays.values()))
    return CameraKeypoints(camera or folder.name, layout, arrays, str(folder), tuple(others))


def read_coco_keypoints(path: str | os.PathLike, camera: str | None = None) -> CameraKeypoints:
    """Read COCO-17 person keypoints (results list or annotations document) of one camera.

    Parameters
    ----------
    path : path-like
    camera : str, optional
        Default: the file's stem.
    """
    path = Path(path)
    doc = _load(path)
    annotation = isinstance(doc, dict)
    if annotation:
        items = doc.get("annotations")
        if not isinstance(items, list):
            raise FileFormatError(path, "expected a COCO results list or a document with \"annotations\"", field="annotations")
        where = "annotations"
    elif isinstance(doc, list):
        items, where = doc, ""
    else:
        raise FileFormatError(path, "expected a COCO results list or annotations document")
    people: dict[int, list] = {}
    for i, it in enumerate(items):
        if not isinstance(it, dict) or "keypoints" not in it or "image_id" not in it:
            raise FileFormatError(path, "expected an object with \"image_id\" and \"keypoints\"", field=f"{where}[{i}]")
        if it.get("category_id", 1) != 1:
            continue
        f = it["image_id"]
        if isinstance(f, bool) or not isinstance(f, int) or f < 0:
            raise FileFormatError(path, f"image_id must be the video frame number (an integer >= 0), got {f!r}",
                                  field=f"{where}[{i}].image_id")
        people.setdefault(f, []).append(_to_people(it["keypoints"], 17, path, f"{where}[{i}].keypoints", annotation=annotation))
    if annotation:
        for img in doc.get("images", []):
            if isinstance(img, dict) and isinstance(img.get("id"), int):
                people.setdefault(img["id"], [])  # an image with nobody in it is a frame with no detection
    if not people:
        raise FileFormatError(path, "no person keypoints (category 1) in this file")
    arrays = {f: np.array(v).reshape(len(v), 17, 3) for f, v in people.items()}
    return CameraKeypoints(camera or path.stem, COCO_17, arrays, str(path))


def read_keypoints_dir(folder: str | os.PathLike, cameras: Sequence[str], *,
                       layout: KeypointLayout | None = None) -> dict[str, CameraKeypoints]:
    """Read every camera's keypoints from ``folder`` (``<camera>/`` or ``<camera>.json``).

    Parameters
    ----------
    folder : path-like
    cameras : sequence of str
        The rig's camera names.
    layout : KeypointLayout, optional
        What OpenPose files hold (default: detected, see :func:`read_openpose_dir`).

    Returns
    -------
    dict camera -> CameraKeypoints
        Only the cameras with keypoints (at least one); all of the same layout.

    Raises
    ------
    CameraError
        An entry names no camera of the rig (keypoints of another rig, or a renamed camera), no
        camera has keypoints, or the cameras use different layouts.
    FileFormatError
        A malformed file (see :func:`read_openpose_dir`, :func:`read_coco_keypoints`).
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise FileFormatError(folder, "keypoint folder not found (expected <camera>/ folders of OpenPose JSON or <camera>.json)")
    names = set(cameras)
    entries = {}
    for p in sorted(folder.iterdir()):
        if p.name.startswith("."):
            continue
        if p.is_dir():
            key = p.name
        elif p.suffix.lower() == ".json":
            key = p.stem
        else:
            continue
        if key not in names:
            raise CameraError(f"{p}: no camera {key!r} in the rig (it has {', '.join(cameras)}); keypoints of another "
                              "rig or camera count? Name each folder or file after its camera")
        if key in entries:
            raise CameraError(f"{folder}: camera {key!r} has both a folder and a .json file of keypoints; keep one")
        entries[key] = p
    if not entries:
        raise CameraError(f"{folder}: no keypoints for any camera of the rig ({', '.join(cameras)}); expected "
                          "<camera>/ folders of OpenPose JSON or <camera>.json COCO keypoints")
    out = {}
    for name in cameras:
        if name in entries:
            p = entries[name]
            out[name] = read_openpose_dir(p, name, layout=layout) if p.is_dir() else read_coco_keypoints(p, name)
    if layout is None and {k.layout.name for k in out.values()} == {"BODY_25", "BODY_25B"}:
        # told apart per camera, a camera that saw little may guess wrong: decide on all of them
        pooled = _detect_25([a for k in out.values() for a in k.people.values()])
        out = {c: replace(k, layout=pooled) for c, k in out.items()}
    layouts = {k.layout.name for k in out.values()}
    if len(layouts) > 1:
        raise CameraError(f"{folder}: the cameras' keypoints use different layouts "
                          f"({', '.join(f'{k}: {v.layout.name}' for k, v in out.items())}); use one detector for all")
    return out
