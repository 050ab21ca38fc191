"""Retargeting and glTF writing speed, foot skate and key reduction.

Source: the CMU walk (``shared/data-real/motion/cmu_iclone_002_01.bvh``, 171 frames at 60 fps)
retargeted onto our 21-joint default skeleton and played forwards and backwards (so the motion stays
continuous, with real foot contacts and mocap noise) to 10,000 frames. Each row times
:func:`retarget.retarget.retarget` (rest-pose alignment, root scaling, contact detection and IK)
and :func:`retarget.gltf_write.write_glb` (keyframe reduction at 0.1 deg / 0.1 mm, LINEAR) onto a
target built beforehand (its build time is reported apart); the same motion is also written with
CUBICSPLINE samplers (time, keys and size beside). Without the real data a procedural
walk of the same length is used.

A second table: the rotation keys key reduction keeps on each CMU file's own skeleton at the
default 0.1 degree, LINEAR beside the floor no LINEAR curve within that bound can go under
(:func:`retarget.keyframes.linear_key_floor`), and CUBICSPLINE with fitted tangents.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

TITLE = "Retarget + write .glb"
KEYS_TITLE = "Rotation keys at 0.1 deg on the CMU files, own skeleton"
DATA = ROOT / ".." / "shared" / "data-real"
N_FRAMES = 10_000


def _pingpong(motion, n):
    from tracking.body.motion import Motion

    F = motion.n_frames
    idx = np.concatenate([np.arange(F), np.arange(F - 2, 0, -1)])
    idx = np.resize(idx, n)
    return Motion(motion.skeleton, motion.fps, motion.root_translation_m[idx], motion.rotations_xyzw[idx])


def _procedural(n, fps=60.0):
    from tracking.body import quaternion as qn
    from tracking.body.motion import Motion
    from tracking.body.skeleton import default_skeleton

    sk = default_skeleton()
    t = np.arange(n) / fps
    w = 2 * np.pi
    ang = np.zeros((n, sk.n_joints, 3))
    ang[:, 13, 0], ang[:, 17, 0] = 0.5 * np.sin(w * t), -0.5 * np.sin(w * t)
    ang[:, 14, 0], ang[:, 18, 0] = 0.6 * np.clip(np.sin(w * t + 1), 0, None), 0.6 * np.clip(-np.sin(w * t + 1), 0, None)
    ang[:, 6, 2], ang[:, 10, 2] = -1.2 + 0.2 * np.sin(w * t), 1.2 + 0.2 * np.sin(w * t)
    root = np.stack([0 * t, 0.95 + 0.02 * np.sin(2 * w * t), 1.2 * t], 1)
    return Motion(sk, fps, root, qn.quat_from_euler(ang, "XYZ"))


def run() -> dict:
    from markerless.default_character import default_character
    from retarget.bvh import read_bvh
    from retarget.gltf_read import read_character
    from retarget.gltf_write import write_glb
    from retarget.retarget import retarget

    rows = []
    t0 = time.perf_counter()
    target = default_character()
    build_s = time.perf_counter() - t0
    bvh = DATA / "motion" / "cmu_iclone_002_01.bvh"
    if bvh.is_file():
        walk = retarget(read_bvh(bvh), target).motion
        src, name = _pingpong(walk, N_FRAMES), "CMU walk ping-pong"
    else:
        src, name = _procedural(N_FRAMES), "procedural walk"
    targets = [("default character", target, build_s)]
    cm = DATA / "characters" / "CesiumMan.glb"
    if cm.is_file():
        t0 = time.perf_counter()
        targets.append(("CesiumMan.glb", read_character(cm), time.perf_counter() - t0))
    with tempfile.TemporaryDirectory() as tmp:
        for label, char, b_s in targets:
            best = None
            for _ in range(3):
                t0 = time.perf_counter()
                res = retarget(src, char)
                t1 = time.perf_counter()
                rep = write_glb(Path(tmp) / "out.glb", char, res.motion)
                t2 = time.perf_counter()
                if best is None or t2 - t0 < best[0]:
                    best = (t2 - t0, t1 - t0, t2 - t1, res, rep)
            total, r_s, w_s, res, rep = best
            t0 = time.perf_counter()
            rep_c = write_glb(Path(tmp) / "out.glb", char, res.motion, interpolation="CUBICSPLINE")
            c_s = time.perf_counter() - t0
            rows.append({
                "source": name, "target": label, "frames": src.n_frames, "source joints": src.n_joints,
                "target joints": char.skeleton.n_joints, "retarget s": r_s, "write s": w_s, "total s": total,
                "target build s": b_s, "IK frames": res.ik["frames"], "key ratio": rep["key_ratio"],
                "MB": rep["bytes"] / 1e6, "CUBICSPLINE write s": c_s, "CUBICSPLINE key ratio": rep_c["key_ratio"],
                "CUBICSPLINE MB": rep_c["bytes"] / 1e6,
            })
    return {TITLE: rows, KEYS_TITLE: key_rows()}


def key_rows() -> list[dict]:
    from retarget.bvh import read_bvh
    from retarget.keyframes import ReductionBounds, linear_key_floor, reduce_channel

    tol = ReductionBounds().tolerance("rotation")
    rows = []
    for path in sorted((DATA / "motion").glob("cmu_*.bvh")):
        m = read_bvh(path)
        t = m.times_s()
        kept = kept_c = floor = total = 0
        for j in range(m.n_joints):
            if m.skeleton.end_sites[j]:
                continue
            kept += reduce_channel(t, m.rotations_xyzw[:, j], "rotation", tol).n_keys
            kept_c += reduce_channel(t, m.rotations_xyzw[:, j], "rotation", tol, interpolation="CUBICSPLINE").n_keys
            floor += linear_key_floor(t, m.rotations_xyzw[:, j], tol, "rotation")
            total += m.n_frames
        rows.append({"file": path.name, "frames": m.n_frames, "channels": total // max(m.n_frames, 1),
                     "LINEAR kept %": 100.0 * kept / total, "LINEAR floor %": 100.0 * floor / total,
                     "CUBICSPLINE kept %": 100.0 * kept_c / total})
    return rows


if __name__ == "__main__":
    from bench.run import table  # noqa: E402

    for title, rows in run().items():
        print(table(title, rows))
