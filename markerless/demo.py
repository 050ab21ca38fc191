"""``markerless demo``: the whole job, as far as it is built, on the bundled synthetic take.

The take lives in ``data-synthetic/demo`` (rendered from ``data-synthetic/scenes/demo.json``
by ``make data-synthetic``). Each step prints what it did and, because the take is synthetic,
how far its result is from the exact ground truth in ``TAKE/truth/``. Outputs go to OUT.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import click

from capture.errors import MarkerlessError

log = logging.getLogger(__name__)

REPO = Path(__file__).resolve().parents[1]
BUNDLED_TAKE = REPO / "data-synthetic" / "demo"


def _step(title: str):
    click.echo(click.style(f"== {title}", bold=True))
    return time.perf_counter()


def rig_errors(solved, truth) -> dict:
    """Per-camera errors of a solved rig against the truth, poses relative to camera 0.

    Parameters
    ----------
    solved, truth : calibration.rig.Rig
        Same camera names.

    Returns
    -------
    dict
        camera -> ``rms_px``, ``focal_err_pct``, ``pp_err_px``, ``rot_err_deg``, ``pos_err_mm``
        (relative pose error against camera 0 of each rig).
    """
    import numpy as np

    from calibration.rotation import compose_rt, invert_rt, rodrigues_to_matrix

    ref_s, ref_t = solved[truth.names[0]], truth[truth.names[0]]
    out = {}
    for cam_t in truth.cameras:
        cam_s = solved[cam_t.name]
        ks, kt = cam_s.intrinsics, cam_t.intrinsics
        rel_s = compose_rt(cam_s.rt_cam_world, invert_rt(ref_s.rt_cam_world))
        rel_t = compose_rt(cam_t.rt_cam_world, invert_rt(ref_t.rt_cam_world))
        dR = rodrigues_to_matrix(rel_s[:3]) @ rodrigues_to_matrix(rel_t[:3]).T
        ang = float(np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1))))
        c_s = -rodrigues_to_matrix(rel_s[:3]).T @ rel_s[3:]
        c_t = -rodrigues_to_matrix(rel_t[:3]).T @ rel_t[3:]
        out[cam_t.name] = {
            "rms_px": float(cam_s.info.get("rms_px", float("nan"))),
            "focal_err_pct": float(100 * np.max(np.abs(ks[:2] - kt[:2]) / kt[:2])),
            "pp_err_px": float(np.max(np.abs(ks[2:4] - kt[2:4]))),
            "rot_err_deg": ang,
            "pos_err_mm": float(1000 * np.linalg.norm(c_s - c_t)),
        }
    return out


def run_demo(output: str | Path, take_dir: str | Path | None = None) -> dict:
    """Run every built stage on the bundled take and write ``OUT/summary.json``.

    Parameters
    ----------
    output : path-like
        Folder for the outputs (created).
    take_dir : path-like, optional
        Another synthetic take to run on (default: the bundled one).

    Returns
    -------
    dict
        The summary written to ``OUT/summary.json``.
    """
    from capture.jsonfile import write_json
    from capture.sync import sync_take
    from capture.take import Take, check_take

    take_dir = Path(take_dir) if take_dir else BUNDLED_TAKE
    if not (take_dir / "take.json").is_file():
        raise MarkerlessError(f"{take_dir}: the bundled synthetic take is missing; regenerate it with 'make data-synthetic'")
    out = Path(output)
    out.mkdir(parents=True, exist_ok=True)
    summary: dict = {"format": "markerless.demo", "version": 1, "take": str(take_dir), "steps": {}}

    t0 = _step(f"take {take_dir}")
    take = Take.open(take_dir)
    problems = [p.to_dict() for p in check_take(take)]
    click.echo(f"   {len(take.cameras)} cameras ({', '.join(take.cameras)}) at {take.fps:g} fps; "
               f"{'no problems' if not problems else f'{len(problems)} problem(s)'}")
    for p in problems:
        click.echo(f"   ! {p}")
    summary["steps"]["take"] = {"cameras": list(take.cameras), "problems": problems, "seconds": time.perf_counter() - t0}

    t0 = _step("sync (motion energy, against the take's known offsets)")
    res = sync_take(take_dir, write=False)
    truth_offsets = dict(take.frame_offsets)
    est = res["frame_offsets"]
    found = [c for c in take.cameras if est.get(c) is not None]
    exact = all(est[c] == truth_offsets[c] for c in found)
    unsure = [c for c in take.cameras if est.get(c) is None]
    click.echo(f"   estimated {est}; truth {truth_offsets}: "
               + (f"{len(found)} camera(s) {'exact' if exact else 'WRONG'}" if found else "none estimated")
               + (f"; not determined (signal ambiguous): {', '.join(unsure)}" if unsure else ""))
    if unsure:
        click.echo("   (the walker circles inside the ring, so each camera sees its neighbour's motion later: motion"
                   " energy cannot settle these, see 'markerless sync --help'; the take's own offsets are used from here on)")
    summary["steps"]["sync"] = {"estimated": est, "truth": truth_offsets, "exact": exact, "ok": res["ok"],
                                "seconds": time.perf_counter() - t0}

    t0 = _step("calibrate from the take's board videos (mrcal), against truth/rig.json")
    from calibration.calibrate import calibrate
    from calibration.rig import read_rig

    from capture.errors import CalibrationError

    try:
        calibrate(None, Take.open(take_dir, require_videos=False), out / "rig.json", progress=False)
    except CalibrationError as e:  # reported, not fatal: the later steps do not need the solved rig
        click.echo(f"   ! calibration failed: {e}")
        summary["steps"]["calibrate"] = {"error": str(e), "seconds": time.perf_counter() - t0}
    else:
        errors = rig_errors(read_rig(out / "rig.json"), read_rig(take_dir / "truth" / "rig.json"))
        for name, e in errors.items():
            click.echo(f"   {name}: rms {e['rms_px']:.3f} px; focal {e['focal_err_pct']:.3f} %, principal point "
                       f"{e['pp_err_px']:.2f} px, rotation {e['rot_err_deg']:.3f} deg, position {e['pos_err_mm']:.2f} mm")
        summary["steps"]["calibrate"] = {"rig": str(out / "rig.json"), "errors": errors,
                                         "seconds": time.perf_counter() - t0}

    t0 = _step("retarget onto the default character (truth body and face stand in for the trackers)")
    from markerless.retarget_app import run as retarget

    ret = retarget(take_dir / "truth" / "body.json", face=take_dir / "truth" / "face.json", output=out / "take.glb",
                   bvh=out / "take.bvh")
    keys = ret.get("keys", {})
    click.echo(f"   wrote {out / 'take.glb'} and {out / 'take.bvh'}; {keys.get('keys')} keys "
               f"({100 * keys.get('key_ratio', 0):.1f} % kept)")
    summary["steps"]["retarget"] = {"glb": str(out / "take.glb"), "bvh": str(out / "take.bvh"), "keys": keys,
                                    "seconds": time.perf_counter() - t0}

    write_json(out / "summary.json", summary)
    click.echo(f"wrote {out / 'summary.json'}")
    return summary
