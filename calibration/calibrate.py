"""``markerless calibrate``: board videos or images of N cameras in, a calibrated rig out.

:func:`calibrate` runs the whole stage:

1. **Detect** the board in every camera's source (:mod:`calibration.detect`): a video file
   (frames numbered after the take's frame offsets) or an image glob (natural order, paired
   across cameras by position). Per-camera counts are printed to stderr.
2. **Time offsets** (videos, two or more cameras, ``sync="auto"``): sub-frame offsets between
   cameras that are not hardware-synchronised (:mod:`calibration.timing`); applied only when they
   clearly lower the joint residual.
3. **Views** worth solving with (:mod:`calibration.views`).
4. **Solve** all cameras jointly (:mod:`calibration.solve`): OpenCV seeds, then mrcal with
   outlier rejection.
5. **World frame**: camera 0's frame, or with ``world_from_board=F`` the board's pose in frame
   ``F`` turned to Y up: world ``(x, y, z) = (x_b, -z_b, y_b)``, i.e. X along the board's
   columns, Y out of its printed face (up, for a board lying face-up on the floor), Z along its
   rows.
6. **Outputs**, written only when everything above succeeded, all or nothing: ``rig.json``
   (:func:`calibration.rig.write_rig`, with per-camera ``rms_px``, ``rms_px_per_axis``, ``views``,
   ``points``, ``outliers`` and a top-level ``calibration`` block), one mrcal ``<name>.cameramodel``
   per camera beside it (with mrcal's ``optimization_inputs``, so ``mrcal-show-*`` tools and
   uncertainty work on it), and ``<stem>.opencv.yaml`` (:func:`calibration.exchange.write_opencv_yaml`).
   ``report_dir`` adds PNG plots (:mod:`calibration.report`).

Errors the user can fix raise :class:`~capture.errors.CalibrationError` or
:class:`~capture.errors.InputError` (exit code 2 in the CLI) naming the camera and what was
expected; no output file is written then.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import shutil
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import mrcal
import numpy as np

from capture.errors import CalibrationError, InputError
from calibration.board import BoardSpec, parse_board_spec
from calibration.camera import LENS_MODELS, Camera, project
from calibration.detect import CameraDetections, check_seen, detect_source, is_video_path
from calibration.rig import Rig, read_rig, write_rig
from calibration.rotation import compose_rt, matrix_to_rodrigues
from calibration.solve import mrcal_lensmodel, solve
from calibration.timing import estimate_time_offsets, retime
from calibration.uncertainty import uncertainty_summary
from calibration.views import select_views

__all__ = ["calibrate", "R_WORLD_BOARD", "rt_ref_world_from_board"]

R_WORLD_BOARD = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
"""Rotation from the board frame (x columns, y rows, z into the board) to a Y-up world."""


def rt_ref_world_from_board(rt_ref_board: np.ndarray) -> np.ndarray:
    """``rt_ref_world`` for a world frame on the board (see the module docstring).

    Parameters
    ----------
    rt_ref_board : (6,) float64
        The board's pose in the reference frame.

    Returns
    -------
    rt_ref_world : (6,) float64
    """
    rt_board_world = np.r_[matrix_to_rodrigues(R_WORLD_BOARD.T), np.zeros(3)]
    return compose_rt(rt_ref_board, rt_board_world)


# -- inputs --------------------------------------------------------------------------------------


def _sources_from(board, sources) -> tuple[BoardSpec, list[tuple[str, Any]], dict[str, int]]:
    """(board, [(camera, source)], frame offsets) from a dict or a Take."""
    offsets: dict[str, int] = {}
    if hasattr(sources, "calib_videos") and hasattr(sources, "cameras"):  # a capture.take.Take
        take = sources
        where = take.root if take.root is not None else "the take"
        if board is None:
            board = take.board
        if board is None:
            raise InputError(f"{where}: take.json has no 'board' and none was given; add e.g. \"board\": \"chessboard:9x6:0.025\"")
        missing = [c for c in take.cameras if c not in take.calib_videos]
        if missing:
            raise CalibrationError(
                f"{where}: camera(s) {', '.join(repr(c) for c in missing)} have no board video; expected calib/<camera>.mp4 "
                "(or .mkv/.avi/.mov) for every camera of the take"
            )
        pairs = [(c, take.calib_videos[c]) for c in take.cameras]
        offsets = {c: int(take.frame_offsets.get(c, 0)) for c in take.cameras}
    elif isinstance(sources, Mapping):
        pairs = [(str(k), v) for k, v in sources.items()]
    else:
        raise InputError(f"sources: expected {{camera: path or glob}} or a Take, got {type(sources).__name__}")
    if board is None:
        raise InputError("board: a board spec is needed, e.g. chessboard:9x6:0.025")
    if not pairs:
        raise InputError("no cameras given; use --camera NAME PATH_OR_GLOB once per camera")
    names = [c for c, _ in pairs]
    dup = sorted({c for c in names if names.count(c) > 1})
    if dup:
        raise InputError(f"camera name(s) {', '.join(dup)} given more than once")
    for c in names:
        if not c or "/" in c or "\\" in c or c in (".", ".."):
            raise InputError(f"camera name {c!r} cannot be used as a file name")
    return parse_board_spec(board), pairs, offsets


def _load_intrinsics(intrinsics, names) -> list:
    if intrinsics is None:
        return [None] * len(names)
    rig = intrinsics
    if not isinstance(rig, Rig):
        p = Path(intrinsics)
        if p.suffix.lower() in (".yaml", ".yml"):
            from calibration.exchange import read_opencv_yaml

            rig = read_opencv_yaml(p)
        else:
            rig = read_rig(p)
    return [(rig[c].model, np.asarray(rig[c].intrinsics), rig[c].image_size) if c in rig else None for c in names]


# -- outputs -------------------------------------------------------------------------------------


def _finite(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def _approximate_opencv(model: mrcal.cameramodel, pixels: np.ndarray, target: str = "opencv8") -> tuple[np.ndarray, float]:
    """Fit an OpenCV lens model to a (splined) mrcal model where it was observed.

    Parameters
    ----------
    model : mrcal.cameramodel
    pixels : (P, 2) float64, pixels
        Where the fit must hold (the corners the camera observed); a 24x18 grid over their
        bounding box is added.
    target : str
        OpenCV model to fit.

    Returns
    -------
    intrinsics : (4+D,) float64
    rms_px : float, RMS difference of the two projections over those pixels
    """
    from scipy.optimize import least_squares

    lens, intr = model.intrinsics()
    lo, hi = pixels.min(axis=0), pixels.max(axis=0)
    grid = np.stack(np.meshgrid(np.linspace(lo[0], hi[0], 24), np.linspace(lo[1], hi[1], 18)), -1).reshape(-1, 2)
    q = np.ascontiguousarray(np.vstack([pixels, grid]))
    v = mrcal.unproject(q, lens, intr)
    ok = np.all(np.isfinite(v), axis=1) & (v[:, 2] > 0)
    q, v = q[ok], v[ok]
    x0 = np.r_[intr[:4], np.zeros(LENS_MODELS[target])]

    def f(x):
        r = project(v, target, x) - q
        return np.where(np.isfinite(r), r, 1e3).ravel()

    r = least_squares(f, x0, x_scale="jac")
    res = f(r.x).reshape(-1, 2)
    return r.x, float(np.sqrt(np.mean(np.sum(res**2, axis=1))))


def _stage_dir(output: Path) -> Path:
    output.parent.mkdir(parents=True, exist_ok=True)
    return Path(tempfile.mkdtemp(prefix=f".{output.name}.", suffix=".staging", dir=output.parent))


def _write_all(output: Path, rig: Rig, models: list[tuple[str, mrcal.cameramodel, str]]) -> list[Path]:
    """Write rig.json, the .cameramodel files and the OpenCV YAML: all, or none."""
    from calibration.exchange import write_opencv_yaml

    stage = _stage_dir(output)
    yaml_path = output.with_name(output.stem + ".opencv.yaml")
    try:
        staged: list[tuple[Path, Path]] = []
        for name, m, note in models:
            p = stage / f"{name}.cameramodel"
            m.write(str(p), note=note)
            staged.append((p, output.parent / f"{name}.cameramodel"))
        write_opencv_yaml(stage / yaml_path.name, rig)
        staged.append((stage / yaml_path.name, yaml_path))
        write_rig(stage / output.name, rig)
        staged.append((stage / output.name, output))  # rig.json last
        for src, dst in staged:
            os.replace(src, dst)
        return [dst for _, dst in staged]
    finally:
        shutil.rmtree(stage, ignore_errors=True)


def _console(progress: bool):
    if not progress:
        return None
    from rich.console import Console

    return Console(stderr=True, highlight=False)


# -- the stage -----------------------------------------------------------------------------------


def _emptied_views(sol) -> list[str]:
    """A warning for each board view whose corners the outlier rejection (nearly) all threw out."""
    out = []
    for o in range(len(sol.obs_camera)):
        found = int(np.count_nonzero(sol.status[o] > 0))
        thrown = int(np.count_nonzero(sol.status[o] == 2))
        if found and thrown >= 0.9 * found:
            out.append(f"camera {sol.names[sol.obs_camera[o]]!r}, frame {sol.frames[sol.obs_frame[o]]}: {thrown} of {found} "
                       "corners rejected as outliers (the board misdetected or blurred there); that view adds nothing")
    return out


def calibrate(
    board: str | BoardSpec | None,
    sources,
    output: str | os.PathLike,
    *,
    model: str = "opencv8",
    world_from_board: int | None = None,
    every: int = 1,
    report_dir: str | os.PathLike | None = None,
    progress: bool = True,
    intrinsics=None,
    fix_intrinsics: bool = True,
    sync: str | Mapping[str, float] = "auto",
    max_views: int = 150,
) -> dict:
    """Calibrate a rig from board videos or images and write rig.json and its exports.

    Parameters
    ----------
    board : str, BoardSpec or None
        ``chessboard:COLSxROWS:SQUARE`` or ``charuco:COLSxROWS:SQUARE:MARKER:DICT[:legacy][:inverted]``;
        None to take it from a Take's take.json.
    sources : dict {camera: path, glob or list of images} or capture.take.Take
        Camera 0 (the reference) first. A Take contributes ``TAKE/calib/<camera>.*`` with its
        frame offsets.
    output : path-like
        rig.json to write; ``<camera>.cameramodel`` and ``<stem>.opencv.yaml`` go beside it.
    model : str
        ``opencv4``, ``opencv5``, ``opencv8`` (default), ``opencv12``, ``pinhole`` or ``splined``
        (mrcal's splined stereographic model in the .cameramodel files; rig.json then holds an
        OPENCV8 fit to it, with ``approximation_rms_px``).
    world_from_board : int, optional
        Put the world frame on the board as seen in this frame (see the module docstring).
    every : int
        Examine every ``every``-th video frame (or image).
    report_dir : path-like, optional
        Write residual, coverage and projection-uncertainty PNGs there.
    progress : bool
        Progress bars and per-camera counts on stderr.
    intrinsics : Rig or path, optional
        Known intrinsics (rig.json or OpenCV YAML) for cameras of the same name: used as seeds,
        and held fixed when ``fix_intrinsics`` (then every camera needs them, in one model, which
        becomes the solve's model).
    fix_intrinsics : bool
        See ``intrinsics``.
    sync : "auto", "none" or {camera: frames}
        Sub-frame time offsets: estimated (videos only), none, or given.
    max_views : int
        At most this many frames go into the solve.

    Returns
    -------
    dict
        The JSON-ready summary (also stored, in part, in rig.json's ``calibration`` block):
        ``rig``, ``files``, ``board``, ``model``, ``lensmodel``, ``world``, ``date``,
        ``rms_px``, ``rms_px_per_axis``, ``cameras`` (per camera: ``name``, ``image_size``,
        ``images``, ``detections``, ``views``, ``points``, ``outliers``, ``outlier_fraction``,
        ``rms_px``, ``rms_px_per_axis``, ``max_px``, ``fx``, ``fy``, ``cx``, ``cy``,
        ``uncertainty_px``, ``time_offset_frames``), ``pairs`` (``cameras``, ``baseline_m``,
        ``shared_views``), ``time_offsets``, ``warnings``.

    Raises
    ------
    InputError, CalibrationError, VideoError
        Bad input (naming the camera and what was expected); nothing is written.
    """
    board, pairs, offsets = _sources_from(board, sources)
    output = Path(output)
    if output.exists() and output.is_dir():
        raise InputError(f"output {output} is a folder; give the rig.json file to write")
    if not isinstance(every, int) or isinstance(every, bool) or every < 1:
        raise InputError(f"every: expected a positive integer, got {every!r}")
    if world_from_board is not None and (isinstance(world_from_board, bool) or not isinstance(world_from_board, (int, np.integer))):
        raise InputError(f"world_from_board: expected a frame index (integer), got {world_from_board!r}")
    names = [c for c, _ in pairs]
    prior = _load_intrinsics(intrinsics, names)
    fix = bool(fix_intrinsics and intrinsics is not None)
    if fix:
        missing = [c for c, p in zip(names, prior) if p is None]
        if missing:
            raise InputError(f"intrinsics: no known intrinsics for camera(s) {', '.join(missing)}; give them all, or fix_intrinsics=False")
        models = {p[0] for p in prior}
        if len(models) != 1:
            raise InputError(f"intrinsics: the known intrinsics mix lens models {sorted(models)}; one model is needed to hold them fixed")
        model = models.pop()
    mrcal_lensmodel(model)  # validates the name early
    con = _console(progress)
    warnings: list[str] = []

    # 1. detection
    cams: list[CameraDetections] = []
    for name, src in pairs:
        det = detect_source(name, src, board, every=every, offset=offsets.get(name, 0), progress=progress)
        cams.append(det)
        if con is not None:
            con.print(f"{name}: board found in {len(det.detections)} of {det.n_images} {'frames' if is_video_path(str(src)) else 'images'}")
    check_seen(cams, board)
    if world_from_board is not None and not any(int(world_from_board) in c.frames for c in cams):
        seen = sorted(set().union(*(set(c.frames) for c in cams)))
        shown = ", ".join(map(str, seen[:20])) + (" ..." if len(seen) > 20 else "")
        raise CalibrationError(f"world_from_board: no camera saw the board in frame {int(world_from_board)}; frames with the board: {shown}")
    for i, (name, _) in enumerate(pairs):
        p = prior[i]
        if p is not None and tuple(p[2]) != tuple(cams[i].image_size):
            raise InputError(
                f"camera {name!r}: known intrinsics are for {p[2][0]}x{p[2][1]} images but the board images are "
                f"{cams[i].image_size[0]}x{cams[i].image_size[1]}"
            )
    counts = {c.n_images for c in cams}
    all_video = all(not isinstance(s, (list, tuple)) and is_video_path(str(s)) for _, s in pairs)
    if not all_video and len(counts) > 1:
        warnings.append("cameras have different numbers of images; images are paired by their position in the sorted lists")

    # 2. time offsets
    time_info = None
    if isinstance(sync, Mapping):
        shifts = {c.name: float(sync.get(c.name, 0.0)) for c in cams}
        cams = [retime(c, shifts[c.name], max_gap=max(2, every), step=every) for c in cams]
        time_info = {"offsets_frames": shifts, "estimated": False}
    elif sync == "auto":
        if all_video and len(cams) > 1:
            kw = {"intrinsics_prior": [p[:2] if p else None for p in prior], "fix_intrinsics": fix}
            est = estimate_time_offsets(
                board, cams, frames=select_views(cams, max_frames=max_views), model=model if model in LENS_MODELS else "opencv5",
                max_gap=max(2, every), step=every, **kw
            )
            time_info = {
                "offsets_frames": est["offsets"],
                "estimated": True,
                "applied": est["applied"],
                "rms_px_without": _finite(est["rms_px_before"]),
                "rms_px_with": _finite(est["rms_px_after"]),
            }
            if est["applied"]:
                cams = [retime(c, est["offsets"][c.name], max_gap=max(2, every), step=every) for c in cams]
                if con is not None:
                    con.print(
                        "sub-frame time offsets (frames): "
                        + ", ".join(f"{k} {v:+.3f}" for k, v in est["offsets"].items())
                        + f" (joint RMS {est['rms_px_before']:.3f} -> {est['rms_px_after']:.3f} px)"
                    )
    elif sync != "none":
        raise InputError(f"sync: expected 'auto', 'none' or {{camera: frames}}, got {sync!r}")

    # 3. views
    required = [int(world_from_board)] if world_from_board is not None else []
    frames = select_views(cams, max_frames=max_views, required=required)
    sel = [c.subset(frames) for c in cams]
    if con is not None:
        con.print("views used: " + ", ".join(f"{c.name} {len(c.detections)}" for c in sel))

    # 4. solve
    lens_requested = model
    sol = solve(board, sel, model=model, intrinsics_prior=[p[:2] if p else None for p in prior], fix_intrinsics=fix)
    warnings.extend(_emptied_views(sol))

    # 5. world frame
    if world_from_board is not None:
        rt_ref_world = rt_ref_world_from_board(sol.frame_pose(int(world_from_board)))
        world = f"board in frame {int(world_from_board)} (X along its columns, Y out of its printed face, Z along its rows)"
    else:
        rt_ref_world = np.zeros(6)
        world = f"camera {names[0]!r}"
    rt_cam_world = [compose_rt(sol.rt_cam_ref[i], rt_ref_world) for i in range(sol.n_cameras)]

    # 6. outputs
    date = _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat()
    cameras_out, cam_objs, models = [], [], []
    for i, name in enumerate(names):
        st = sol.per_camera[i]
        m = sol.cameramodel(i)
        m.extrinsics_rt_fromref(rt_cam_world[i])
        try:
            unc = uncertainty_summary(m)
        except Exception as e:  # noqa: BLE001 - mrcal may fail on degenerate problems; report, do not abort
            unc = {"centre_px": None, "corners_px": None, "median_px": None, "distance_m": None}
            warnings.append(f"camera {name!r}: projection uncertainty unavailable ({e})")
        total = st["points"] + st["outliers"]
        info = {
            "rms_px": float(st["rms_px"]),
            "rms_px_per_axis": float(st["rms_px_per_axis"]),
            "views": int(st["views"]),
            "points": int(st["points"]),
            "outliers": int(st["outliers"]),
            "outlier_fraction": float(st["outliers"] / max(total, 1)),
            "uncertainty_px": {k: _finite(v) for k, v in unc.items()},
        }
        if time_info is not None:
            info["time_offset_frames"] = float(time_info["offsets_frames"].get(name, 0.0))
        intr = sol.intrinsics[i]
        cam_model = sol.model
        if cam_model not in LENS_MODELS:  # splined: rig.json gets an OPENCV8 fit to it
            seen = sol.observed[sol.obs_camera == i][sol.status[sol.obs_camera == i] == 1]
            intr, approx = _approximate_opencv(m, seen, "opencv8")
            cam_model = "opencv8"
            info["lensmodel_mrcal"] = sol.lensmodel
            info["approximation_rms_px"] = approx
        cam = Camera(name, tuple(cams[i].image_size), cam_model, intr, rt_cam_world[i], info)
        cam_objs.append(cam)
        models.append((name, m, f"markerless camera: {json.dumps(name)}\nrt_cam_ref is markerless's rt_cam_world (world -> camera); world = {world}"))
        cameras_out.append(
            {
                "name": name,
                "image_size": list(cams[i].image_size),
                "images": int(cams[i].n_images),
                "detections": len(cams[i].detections),
                **{k: info[k] for k in ("views", "points", "outliers", "outlier_fraction", "rms_px", "rms_px_per_axis")},
                "max_px": _finite(float(st["max_px"])),
                "fx": float(intr[0]),
                "fy": float(intr[1]),
                "cx": float(intr[2]),
                "cy": float(intr[3]),
                "uncertainty_px": info["uncertainty_px"],
                "time_offset_frames": info.get("time_offset_frames", 0.0),
            }
        )
    pairs_out = []
    for a in range(len(names)):
        for b in range(a + 1, len(names)):
            base = float(np.linalg.norm(cam_objs[a].center_world - cam_objs[b].center_world))
            pairs_out.append({"cameras": [names[a], names[b]], "baseline_m": base, "shared_views": sol.shared_frames(a, b)})
    kept = sol.status == 1
    e2 = np.sum(np.where(kept[..., None], sol.residuals, 0.0) ** 2, axis=-1)
    rms_all = float(np.sqrt(e2[kept].mean()))
    calib_block = {
        "board": board.spec,
        "model": cam_objs[0].model,
        "model_requested": lens_requested,
        "lensmodel": sol.lensmodel,
        "date": date,
        "world": world,
        "rms_px": rms_all,
        "rms_px_per_axis": rms_all / math.sqrt(2),
        "pairs": pairs_out,
        "intrinsics_fixed": fix,
    }
    if time_info is not None:
        calib_block["time_offsets"] = time_info
    if sol.relabelled:
        calib_block["relabelled_views"] = int(sol.relabelled)
    if sol.calobject_warp is not None:
        calib_block["calobject_warp_m"] = [float(v) for v in sol.calobject_warp]
    rig = Rig(tuple(cam_objs), {"calibration": calib_block})
    files = _write_all(output, rig, models)
    summary = {
        "rig": str(output),
        "files": [str(p) for p in files],
        **{k: calib_block[k] for k in ("board", "model", "model_requested", "lensmodel", "date", "world", "rms_px", "rms_px_per_axis")},
        "cameras": cameras_out,
        "pairs": pairs_out,
        "time_offsets": time_info,
        "warnings": warnings,
    }
    if report_dir is not None:
        from calibration.report import write_report

        summary["report"] = [str(p) for p in write_report(report_dir, sol, [c.name for c in sel], models=[m for _, m, _ in models])]
    if con is not None:
        for c in cameras_out:
            con.print(
                f"{c['name']}: RMS {c['rms_px']:.3f} px ({c['rms_px_per_axis']:.3f} per axis) over {c['points']} corners in "
                f"{c['views']} views, {c['outliers']} rejected ({100 * c['outlier_fraction']:.1f}%)"
            )
        for p in pairs_out:
            con.print(f"{p['cameras'][0]}-{p['cameras'][1]}: baseline {p['baseline_m']:.4f} m ({p['shared_views']} shared views)")
        for w in warnings:
            con.print(f"warning: {w}")
    return json.loads(json.dumps(summary, allow_nan=False))
