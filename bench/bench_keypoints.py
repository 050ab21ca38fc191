"""The body tracker's keypoint path on synthetic takes with exact truth, and triangulation beside aniposelib.

Takes: ``markerless synth --preset walk4|bvh4 --size 640x480 --keypoints --keypoint-noise 2
--keypoint-dropout 0.05 --no-videos`` (truth OpenPose BODY_25 files: 2 px noise, 5 % of the visible
keypoints dropped, hidden ones at confidence 0), 2 s at 30 fps; walk4 with seeds 0-2 (the tests use
seed 3), bvh4 driven by each BVH of ../shared/data-real/motion/, and walk4 with 2 and 8 cameras.
They are made once into bench/results/keypoints/ (delete it to remake them).

Tables:

- accuracy: MPJPE against truth/body.json over the 21 joints (median, 95th percentile), the
  median over the joints a BODY_25 keypoint sits on (limbs, hips, head) and over the trunk's inner
  joints no keypoint sees (spine, chest, neck, clavicles: set by the fit's priors), tracked frames,
  and frames per second of the whole path (reading, triangulation, bone lengths, windowed fit).
- triangulation: our RANSAC-over-views triangulation against aniposelib 0.8.0's
  ``CameraGroup.triangulate`` (DLT on undistorted points, every view) and ``triangulate_ransac``
  on the same pixels and the same rig (written by ``calibration.toml_rigs.write_rig_toml``):
  3D error against the truth keypoints, wall time. aniposelib runs in its own environment: set
  ``ANIPOSE_PYTHON`` to its interpreter (BENCHMARKS.md says how it was made); its
  ``triangulate_ransac`` is a Python loop over points, so it is timed on the first 400 points.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from calibration.rig import read_rig  # noqa: E402
from calibration.toml_rigs import write_rig_toml  # noqa: E402
from capture.take import Take  # noqa: E402
from markerless.synthetic.presets import SynthOptions, synthesize  # noqa: E402
from tracking.body.bodyfile import read_body_json  # noqa: E402
from tracking.body.keypoint_layouts import BODY_25, layout_points  # noqa: E402
from tracking.body.keypoints_io import read_keypoints_dir  # noqa: E402
from tracking.body.kinematics import motion_forward_kinematics, motion_global_transforms  # noqa: E402
from tracking.body.track_keypoints import keypoint_observations, track_keypoints  # noqa: E402
from tracking.body.triangulate import triangulate  # noqa: E402

TITLE = "Body keypoint path"
OUT = REPO / "bench" / "results" / "keypoints"
MOTION = REPO / ".." / "shared" / "data-real" / "motion"
TRUNK = ("spine", "chest", "neck", "l_clavicle", "r_clavicle")
SEEN = ("pelvis", "head", "l_shoulder", "l_elbow", "l_wrist", "r_shoulder", "r_elbow", "r_wrist", "l_hip", "l_knee",
        "l_ankle", "l_toe", "r_hip", "r_knee", "r_ankle", "r_toe")
PEER = REPO / "bench" / "peers" / "anipose_triangulate.py"


def _cases():
    cases = [(f"walk4 seed {s}", "walk4", None, 4, s) for s in (0, 1, 2)]
    cases += [(f"bvh4 {p.stem.removeprefix('cmu_iclone_')}", "bvh4", p, 4, 0) for p in sorted(MOTION.glob("*.bvh"))]
    cases += [(f"bvh4 {p.stem.removeprefix('cmu_iclone_')} seed 1", "bvh4", p, 4, 1) for p in sorted(MOTION.glob("*.bvh"))[:1]]
    cases += [("walk4 2 cameras", "walk4", None, 2, 0), ("walk4 8 cameras", "walk4", None, 8, 0)]
    return cases


def _take(name, preset, motion, cameras, seed) -> Path:
    folder = OUT / name.replace(" ", "_")
    if not (folder / "take.json").is_file():
        synthesize(folder, SynthOptions(preset=preset, seed=seed, cameras=cameras, size=(640, 480), motion=motion,
                                        keypoints=True, keypoint_noise=2.0, keypoint_dropout=0.05, videos=False),
                   overwrite=True, workers=1)
    return folder


def _errors(motion, truth):
    a, _ = motion_forward_kinematics(motion)
    b, _ = motion_forward_kinematics(truth)
    return np.linalg.norm(a - b, axis=-1) * 1000.0


def _accuracy(case) -> tuple[dict, Path]:
    name, preset, motion, cams, seed = case
    folder = _take(*case)
    take = Take.open(folder, require_videos=False)
    rig = read_rig(folder / "truth" / "rig.json")
    truth = read_body_json(folder / "truth" / "body.json")
    t0 = time.perf_counter()
    m, tracked, _, info = track_keypoints(take, rig, folder / "keypoints")
    dt = time.perf_counter() - t0
    e = _errors(m, truth)
    sk = truth.skeleton
    seen = [sk.index(n) for n in SEEN]
    trunk = [sk.index(n) for n in TRUNK]
    return {
        "take": name, "cameras": cams, "frames": m.n_frames, "tracked %": round(100 * tracked.mean(), 1),
        "MPJPE median mm": round(float(np.nanmedian(e)), 1), "p95 mm": round(float(np.nanpercentile(e, 95)), 1),
        "seen joints mm": round(float(np.nanmedian(e[:, seen])), 1),
        "trunk inner mm": round(float(np.nanmedian(e[:, trunk])), 1),
        "fps": round(m.n_frames / dt, 1),
    }, folder


def _triangulation(folder: Path, label: str) -> list[dict]:
    take = Take.open(folder, require_videos=False)
    rig = read_rig(folder / "truth" / "rig.json")
    truth = read_body_json(folder / "truth" / "body.json")
    truth_kp = layout_points(BODY_25, truth.skeleton, motion_global_transforms(truth)).reshape(-1, 3)
    kp = read_keypoints_dir(folder / "keypoints", rig.names)
    frames = np.arange(truth.n_frames)
    pix, conf, _ = keypoint_observations(rig, kp, frames, take.frame_offsets)
    pix = pix.reshape(len(rig), -1, 2)
    conf = conf.reshape(len(rig), -1)
    best = np.inf
    for _ in range(3):
        t0 = time.perf_counter()
        tr = triangulate(rig, pix, conf)
        best = min(best, time.perf_counter() - t0)
    rows = []
    seen2 = np.isfinite(pix[..., 0]).sum(axis=0) >= 2

    def row(who, X, seconds, n=None):
        sel = seen2 if n is None else seen2 & (np.arange(len(seen2)) < n)
        e = np.linalg.norm(X[sel] - truth_kp[sel], axis=1) * 1000.0
        ok = np.isfinite(e)
        return {"take": label, "triangulation": who, "points": int(sel.sum()), "triangulated %": round(100 * ok.mean(), 1),
                "error median mm": round(float(np.median(e[ok])), 1), "p95 mm": round(float(np.percentile(e[ok], 95)), 1),
                "max mm": round(float(e[ok].max()), 0), "ms per 1000 points": round(1000 * seconds / sel.sum() * 1000, 2)}

    rows.append(row("ours (RANSAC over views, gated)", tr.points_world, best))
    peer = os.environ.get("ANIPOSE_PYTHON")
    if not peer:
        rows.append({"take": label, "triangulation": "aniposelib: set ANIPOSE_PYTHON to run it"})
        return rows
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        write_rig_toml(tmp / "rig.toml", rig)
        np.savez(tmp / "points.npz", pixels=pix, names=np.array(rig.names))
        few = np.flatnonzero(seen2)[:400]  # its RANSAC fails on a point nobody saw: only seen ones
        np.savez(tmp / "few.npz", pixels=pix[:, few], names=np.array(rig.names))
        subprocess.run([peer, str(PEER), str(tmp / "rig.toml"), str(tmp / "points.npz"), str(tmp / "out.npz")], check=True)
        d = np.load(tmp / "out.npz")
        rows.append(row("aniposelib CameraGroup.triangulate", d["dlt"], float(d["dlt_seconds"])))
        subprocess.run([peer, str(PEER), str(tmp / "rig.toml"), str(tmp / "few.npz"), str(tmp / "few_out.npz"), "ransac"],
                       check=True)
        f = np.load(tmp / "few_out.npz")
        full = np.full((pix.shape[1], 3), np.nan)
        full[few] = f["ransac"]
        rows.append(row(f"aniposelib triangulate_ransac ({len(few)} points)", full, float(f["ransac_seconds"]), n=few[-1] + 1))
    return rows


def run() -> dict[str, list[dict]]:
    acc, folders = [], {}
    for case in _cases():
        r, folder = _accuracy(case)
        acc.append(r)
        folders[case[0]] = folder
        print(r, flush=True)
    tri = []
    for label in ("walk4 seed 0", "bvh4 002_01", "walk4 8 cameras"):
        if label in folders:
            tri += _triangulation(folders[label], label)
    return {"Keypoint path: accuracy against truth (640x480, 2 px noise, 5 % dropped)": acc,
            "Triangulation beside aniposelib (same pixels, same rig)": tri}
