"""IK solvers compared on the same chains and targets (retarget/ik.py), and whole-clip IK time
(retarget/ik_clip.py).

Per chain size (2, 3, 7 ball joints) the same N random chains (bone lengths 0.1-0.5 m, random
directions, random base pose) get a reachable target each (forward kinematics of a random pose),
seeded; every solver starts from the same initial pose: a random pose ("random start") or the
target pose with 0.1 rad of noise per joint ("near start", the frame-to-frame retargeting case).
Time is wall time of the solve call only, single thread. ``python bench/bench_ik.py [N]``.
"""

from __future__ import annotations

import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from retarget import ik, ik_clip  # noqa: E402
from tracking.body import quaternion as qn  # noqa: E402

TITLE = "IK solvers"
CHAIN_SIZES = (2, 3, 7)


def _rand_quats(rng, n):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _rand_chain(rng, n):
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    T = np.eye(4)
    T[:3, :3] = qn.quat_to_matrix(_rand_quats(rng, 1))[0]
    T[:3, 3] = rng.normal(size=3)
    return ik.Chain(d * rng.uniform(0.1, 0.5, size=(n, 1)), T)


def _cases(n, count, start, seed):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        chain = _rand_chain(rng, n)
        q_goal = _rand_quats(rng, n)
        target = chain.positions(q_goal)[-1]
        if start == "random":
            q0 = _rand_quats(rng, n)
        else:
            noise = rng.normal(size=(n, 3)) * (0.1 / np.sqrt(3))
            ang = np.linalg.norm(noise, axis=1)
            q0 = qn.quat_mul(qn.quat_from_axis_angle(noise, ang), q_goal)
        out.append((chain, q0, target))
    return out


def solver_table(count: int, start: str) -> list[dict]:
    rows = []
    for n in CHAIN_SIZES:
        cases = _cases(n, count, start, seed=n)
        for method in ik.METHODS:
            if method == "two_bone" and n != 2:
                rows.append({"joints": n, "method": method, "targets": count, "success_%": 0.0, "note": "not applicable (2-joint chains only)"})
                continue
            its, times, errs, reasons = [], [], [], Counter()
            for chain, q0, target in cases:
                t0 = time.perf_counter()
                res = ik.solve(chain, q0, target, method=method)
                times.append(time.perf_counter() - t0)
                its.append(res.iterations)
                errs.append(res.error_m)
                if not res.success:
                    reasons[res.status] += 1
            errs = np.array(errs)
            rows.append(
                {
                    "joints": n,
                    "method": method,
                    "targets": count,
                    "success_%": 100.0 * (count - sum(reasons.values())) / count,
                    "mean_iterations": float(np.mean(its)),
                    "max_iterations": int(np.max(its)),
                    "mean_ms": 1e3 * float(np.mean(times)),
                    "median_error_mm": 1e3 * float(np.median(errs)),
                    "max_error_mm": 1e3 * float(np.max(errs)),
                    "note": ", ".join(f"{k}: {v}" for k, v in sorted(reasons.items())),
                }
            )
    return rows


def _swing_clip(F, n):
    leg = np.array([[0.0, -0.42, 0.0], [0.0, -0.41, 0.0], [0.0, -0.05, 0.14]])[:n]
    t = np.arange(F) / 30.0
    z = np.zeros(F)
    rot = np.zeros((F, n, 4))
    rot[:, 0] = qn.quat_from_euler(np.stack([0.4 * np.sin(2 * np.pi * t), 0.1 * np.sin(2 * np.pi * t + 1), z], -1), "XYZ")
    rot[:, 1] = qn.quat_from_euler(np.stack([0.6 + 0.4 * np.sin(2 * np.pi * t + 0.5), z, z], -1), "XYZ")
    if n > 2:
        rot[:, 2] = qn.quat_from_euler(np.stack([0.2 * np.sin(2 * np.pi * t), z, z], -1), "XYZ")
    T = np.tile(np.eye(4), (F, 1, 1))
    T[:, :3, 3] = np.stack([0.05 * t, 0.9 + 0.02 * np.sin(4 * np.pi * t), 0.3 * t], -1)
    return leg, T, rot


def clip_table() -> list[dict]:
    rows = []
    F = 100
    mask = np.zeros(F, dtype=bool)
    for a, b in ((5, 20), (35, 50), (65, 80)):
        mask[a:b] = True
    for n in (2, 3):
        off, T, rot = _swing_clip(F, n)
        for contact in ("equality", "inequality"):
            res = ik_clip.solve_clip(off, T, rot, contact_mask=mask, contact=contact)
            corr = res.offsets_rotvec
            rows.append(
                {
                    "frames": F,
                    "joints": n,
                    "contact_frames": int(mask.sum()),
                    "contact": contact,
                    "status": res.status,
                    "ipopt_iterations": res.iterations,
                    "time_s": res.solve_time_s,
                    "max_contact_error_mm": 1e3 * res.contact_error_m,
                    "max_correction_deg": float(np.degrees(np.linalg.norm(corr, axis=-1).max())),
                    "max_2nd_diff_deg": float(np.degrees(np.abs(np.diff(corr, 2, axis=0)).max())),
                }
            )
    return rows


def run(count: int = 200) -> dict[str, list[dict]]:
    return {
        f"IK solvers, random start ({count} reachable targets per chain size, tol 0.1 mm)": solver_table(count, "random"),
        f"IK solvers, start 0.1 rad from the solution ({count} targets per chain size)": solver_table(count, "near"),
        "Whole-clip IK (CasADi + IPOPT), 100-frame swing clip, 3 contact runs, free contact points": clip_table(),
    }


if __name__ == "__main__":
    sys.path.insert(0, str(REPO / "bench"))
    from run import machine, table

    print(f"Machine: {machine()}\n")
    for title, rows in run(int(sys.argv[1]) if len(sys.argv) > 1 else 200).items():
        print(table(title, rows))
