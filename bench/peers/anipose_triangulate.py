"""Peer: aniposelib's triangulation on the same keypoints (runs in a separate venv with aniposelib).

    python anipose_triangulate.py RIG.toml POINTS.npz OUT.npz [dlt|ransac]

POINTS.npz holds ``pixels`` (C, N, 2) float64 (NaN where not seen) in the cameras' order of
``names``; the rig TOML is the one ``calibration.toml_rigs.write_rig_toml`` writes (aniposelib's
``CameraGroup.load`` orders cameras by table name: they are matched by name here). OUT.npz gets
``dlt`` (N, 3) from ``CameraGroup.triangulate(undistort=True)`` or ``ransac`` (N, 3) from
``triangulate_ransac(min_cams=2)``, and its wall time in seconds (best of ``repeats``).
"""

import sys
import time

import numpy as np
from aniposelib.cameras import CameraGroup


def main(rig_path, points_path, out_path, method="dlt", repeats=None):
    cg = CameraGroup.load(rig_path)
    d = np.load(points_path)
    names = [str(n) for n in d["names"]]
    cg = cg.subset_cameras_names(names)
    assert cg.get_names() == names, (cg.get_names(), names)
    pix = d["pixels"]
    times, out = {}, {}
    methods = {"dlt": lambda: cg.triangulate(pix, undistort=True),
               "ransac": lambda: cg.triangulate_ransac(pix, undistort=True, min_cams=2)[0]}
    repeats = int(repeats) if repeats else (3 if method == "dlt" else 1)  # its RANSAC takes minutes
    for key, fn in ((method, methods[method]),):
        best = np.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            res = fn()
            best = min(best, time.perf_counter() - t0)
        out[key] = np.asarray(res, dtype=np.float64)
        times[key + "_seconds"] = best
    np.savez(out_path, **out, **times)


if __name__ == "__main__":
    main(*sys.argv[1:5])
