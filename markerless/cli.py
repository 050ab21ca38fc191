"""The ``markerless`` command line.

One subcommand per stage, as DESIGN.md lists them. ``--help`` is fast: this module imports
only click and the standard library; each command imports the stage it runs inside its body.
User errors (:class:`capture.errors.MarkerlessError`) print one line and exit with code 2;
a command that is not built yet says so and exits with code 2 too.
"""

from __future__ import annotations

import json
import logging
import sys

import click

from markerless import __version__

log = logging.getLogger("markerless")

#: Which issue builds each command that does not exist yet.
_PLANNED = {
    "calibrate": "calibration (issue 4)",
    "retarget": "retargeting and glTF (issue 6)",
    "run": "the pipeline",
    "batch": "the batch runner",
    "synth": "the synthetic capture rig (issue 3)",
    "eval": "evaluation",
}


class NotBuiltError(click.ClickException):
    """A subcommand of the design that this version does not implement yet (exit code 2)."""

    exit_code = 2

    def __init__(self, command: str):
        what = _PLANNED.get(command, "a later version")
        super().__init__(f"'markerless {command}' is not built yet; it comes with {what}.")


def _not_built(command: str):
    raise NotBuiltError(command)


def _setup_logging(verbose: int, quiet: int) -> None:
    level = logging.WARNING - 10 * verbose + 10 * quiet
    level = max(logging.DEBUG, min(logging.CRITICAL, level))
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("markerless: %(levelname)s: %(message)s"))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(level)


CONTEXT = {"help_option_names": ["-h", "--help"], "max_content_width": 100}


@click.group(context_settings=CONTEXT)
@click.version_option(__version__, "--version", prog_name="markerless")
@click.option("-v", "--verbose", count=True, help="More log output (repeat for debug).")
@click.option("-q", "--quiet", count=True, help="Less log output (errors only with -q).")
@click.pass_context
def cli(ctx: click.Context, verbose: int, quiet: int) -> None:
    """Offline markerless face and body motion capture.

    Video from calibrated cameras in; a glTF 2.0 file with a character's skeleton
    keyframes and facial morph-target keyframes out. Typical session:

    \b
      markerless calibrate --board chessboard:9x6:0.025 --camera left 'calib/left*.jpg' \\
                           --camera right 'calib/right*.jpg' -o rig.json
      markerless sync TAKE
      markerless run TAKE -o OUT          # OUT/take.glb and OUT/report.html

    Exit codes: 0 success, 1 internal error (a bug: please report it), 2 bad input or a
    command not built yet, 130 interrupted.
    """
    ctx.ensure_object(dict)
    ctx.obj["quiet"] = quiet
    _setup_logging(verbose, quiet)


# --------------------------------------------------------------------------- calibration


@cli.command()
@click.option("--board", metavar="SPEC", help="chessboard:COLSxROWS:SQUARE (inner corners) or charuco:COLSxROWS:SQUARE:MARKER:DICT[:legacy][:inverted] (squares); sizes in metres (or any unit: the rig is then in that unit).")
@click.option("--camera", "cameras", nargs=2, multiple=True, metavar="NAME PATH", help="A camera and its board video or image glob (quote globs); repeat per camera, the first is the reference.")
@click.option("--take", "take", type=click.Path(exists=True, file_okay=False), help="Calibrate from TAKE/calib/<camera>.* with the board of TAKE/take.json.")
@click.option("--import", "import_path", type=click.Path(exists=True, dir_okay=False), metavar="FILE",
              help="Convert a rig calibrated elsewhere instead: a Qualisys .qca.txt, a caliscope camera_array.toml "
                   "(or config.toml), an anipose or Pose2Sim calibration TOML, or a rig.json. The world is turned "
                   "Y up and scaled to metres; -o OUT.toml writes the anipose / Pose2Sim TOML (Z up, metres) instead "
                   "of rig.json.")
@click.option("--up", type=click.Choice(["x", "-x", "y", "-y", "z", "-z", "auto"]),
              help="--import: the source world's up axis (default: the format's, Z for Qualisys, caliscope and "
                   "Pose2Sim, Y for rig.json; auto: where the cameras' image-up directions agree).")
@click.option("--units", type=click.Choice(["m", "cm", "mm", "auto"]),
              help="--import of a TOML: its length unit (default auto: mm when the cameras stand over 30 units "
                   "apart, else m; anipose writes its board's unit).")
@click.option("--videos", type=click.Path(exists=True, file_okay=False), metavar="DIR",
              help="--import: compare each camera's calibrated image size with DIR/<camera>.* (reported, not changed).")
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), help="rig.json to write (.cameramodel files and an OpenCV YAML go beside it).")
@click.option("--model", default="opencv8", show_default=True, type=click.Choice(["opencv4", "opencv5", "opencv8", "opencv12", "splined"]), help="Lens model.")
@click.option("--world-from-board", type=click.IntRange(min=0), metavar="FRAME", help="Put the world frame on the board of this frame (e.g. lying on the floor) instead of camera 0.")
@click.option("--every", type=click.IntRange(min=1), default=1, show_default=True, help="Examine every Nth video frame or image.")
@click.option("--intrinsics", type=click.Path(exists=True, dir_okay=False), help="Known intrinsics (rig.json or OpenCV YAML) to hold fixed for cameras of the same name.")
@click.option("--report", type=click.Path(file_okay=False), metavar="DIR", help="Write residual, coverage and uncertainty plots (PNG) here.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON on stdout.")
def calibrate(board, cameras, take, import_path, up, units, videos, output, model, world_from_board, every, intrinsics,
              report, as_json) -> None:
    """Calibrate one or more cameras from board images or videos.

    Corners are detected with OpenCV, each camera is seeded with cv2.calibrateCamera and all
    cameras are then solved jointly with mrcal (intrinsics, extrinsics and shared board poses)
    with outlier rejection. Writes rig.json only when the whole solve succeeds.

    \b
    Examples:
      markerless calibrate --board chessboard:9x6:0.025 \\
          --camera left 'calib/left*.jpg' --camera right 'calib/right*.jpg' -o rig.json
      markerless calibrate --take TAKE -o rig.json --report report/
      markerless calibrate --import Calib.qca.txt -o rig.json --videos videos/
      markerless calibrate --import rig.json -o calibration.toml    # for anipose / Pose2Sim
    """
    from capture.errors import InputError

    if import_path:
        if take or cameras or board:
            raise InputError("--import converts a finished calibration: leave out --take, --camera and --board")
        from markerless.calibrate_import_app import run as run_import

        summary = run_import(import_path, output, up=up, units=units, videos=videos)
        if as_json:
            _print_result(summary, True)
            return
        click.echo(f"{summary['source']}: {summary['format']}, world {summary['up']} up, {summary['units']}")
        for cam in summary["cameras"]:
            click.echo(f"{cam['name']}: {cam['image_size'][0]}x{cam['image_size'][1]} {cam['model']}, centre "
                       f"{', '.join(f'{v:.3f}' for v in cam['centre_m'])} m, {cam['distance_m']:.2f} m from the volume, "
                       f"axis passes {cam['axis_miss_m']:.2f} m from it, image up {cam['up_tilt_deg']:.0f} deg from world up")
        for s in summary["skipped"]:
            click.echo(f"left out {s['name']}: {s['reason']}")
        for v in summary.get("video_sizes", []):
            click.echo(f"{v['name']}: {v['note']}" + ("" if v["match"] else " (the tracker must account for it)"))
        for w in summary["warnings"]:
            click.echo(f"warning: {w}", err=True)
        click.echo(f"wrote {summary['output']} ({summary['output_world']})")
        return
    if up or units or videos:
        raise InputError("--up, --units and --videos go with --import")
    if take and cameras:
        raise InputError("give either --take or --camera NAME PATH ..., not both")
    if take:
        from capture.take import Take

        sources = Take.open(take, require_videos=False)
    elif cameras:
        names = [n for n, _ in cameras]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise InputError(f"camera name(s) given twice: {', '.join(dup)}")
        sources = {n: p for n, p in cameras}
        if not board:
            raise InputError("--board SPEC is required with --camera (e.g. --board chessboard:9x6:0.025)")
    else:
        raise InputError("nothing to calibrate: give --camera NAME PATH (repeat per camera) or --take TAKE")
    from calibration.calibrate import calibrate as run_calibration

    summary = run_calibration(board, sources, output, model=model, world_from_board=world_from_board, every=every,
                              report_dir=report, progress=not as_json and sys.stderr.isatty(), intrinsics=intrinsics)
    if as_json:
        _print_result(summary, True)
    else:
        for cam in summary.get("cameras", []):
            click.echo(f"{cam.get('name')}: rms {cam.get('rms_px', float('nan')):.3f} px per corner "
                       f"({cam.get('rms_px_per_axis', float('nan')):.3f} px per axis, mrcal's figure) over {cam.get('points')} points, "
                       f"{cam.get('outliers')} outliers, {cam.get('views')} views")
        click.echo(f"wrote {output}")


# --------------------------------------------------------------------------- capture


@cli.command()
@click.argument("take", type=click.Path(exists=True, file_okay=False))
@click.option("--method", type=click.Choice(["auto", "motion", "audio"]), default="auto", show_default=True, help="Signal to cross-correlate: motion energy, audio (needs a track in every video), or audio when available.")
@click.option("--max-offset", type=int, default=None, help="Largest offset to search, in frames (default: a quarter of the shortest video).")
@click.option("--rig", "rig_path", type=click.Path(exists=True, dir_okay=False), default=None,
              help="A calibrated rig.json with every camera of the take: motion-energy offsets are then checked, "
                   "and settled, by where the cameras' motion agrees in 3D (needs 3 or more cameras).")
@click.option("--dry-run", is_flag=True, help="Estimate and print, but do not write take.json.")
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")
def sync(take: str, method: str, max_offset: int | None, rig_path: str | None, dry_run: bool, as_json: bool) -> None:
    """Estimate frame offsets between the cameras of TAKE and write them into take.json.

    Offsets are relative to the first camera: take frame t of camera c is video frame
    t + offset[c]. Cameras whose correlation peak is ambiguous are reported by name.

    Motion energy matches the same kind of motion, not the same events: a person
    circling inside a ring of cameras shows each camera its neighbour's view a
    fraction of a lap later, and that delay can come out as a confident offset.
    For such takes use audio (a clap) or an event all cameras see at once, or
    give the calibrated rig (--rig): the offsets are then the lags at which the
    cameras' motion, triangulated, agrees.
    """
    from capture.sync import sync_take

    geometry = None
    if rig_path is not None:
        from functools import partial

        from calibration.geometric_sync import triangulation_lags
        from calibration.rig import read_rig

        from capture.errors import InputError
        from capture.take import Take

        rig = read_rig(rig_path)
        missing = [c for c in Take.open(take, require_videos=False).cameras if c not in rig.names]
        if missing:
            raise InputError(f"{rig_path}: no camera {', '.join(repr(c) for c in missing)} of the take (it has "
                             f"{', '.join(rig.names)}); calibrate the take's cameras, or name them alike")
        geometry = partial(triangulation_lags, rig)
    result = sync_take(take, method=method, max_offset=max_offset, write=not dry_run, geometry=geometry)
    _print_result(result, as_json)
    if not result.get("ok", False):
        from capture.errors import CameraError

        raise CameraError(result.get("message") or "some cameras could not be synchronised; take.json left unchanged")


# --------------------------------------------------------------------------- tracking


@cli.group(context_settings=CONTEXT)
def detect() -> None:
    """Detectors that run on images or videos."""


@detect.command("faces", context_settings=CONTEXT)
@click.argument("sources", nargs=-1, required=True, type=click.Path(dir_okay=False, path_type=str))
@click.option("--json", "as_json", is_flag=True,
              help='Print [{"source", "frame", "detections": [{"box": [x, y, w, h], "score"}]}], best first.')
@click.option("--model", "model_path", type=click.Path(dir_okay=False, path_type=str),
              help="An eigenface model .npz (default: the shipped one).")
@click.option("--min-size", type=click.FloatRange(min=1.0), default=40.0, show_default=True,
              help="Smallest face box width searched, pixels.")
@click.option("--max-size", type=click.FloatRange(min=1.0), help="Largest face box width searched, pixels.")
@click.option("--threshold", type=float,
              help="Score threshold (default: the model's, calibrated on face-free images plus a margin for "
                   "faces followed in video).")
@click.option("--every", "frame_step", type=click.IntRange(min=1), default=1, show_default=True,
              help="Videos: use every N-th frame.")
@click.option("--max-frames", type=click.IntRange(min=1), help="Videos: stop after this many frames each.")
@click.option("--scan", type=click.Choice(["first-stage", "grid", "every-window"]), default="first-stage",
              show_default=True,
              help="How windows are found: first-stage: the model's shipped MB-LBP cascade scans the image "
                   "(OpenCV) and the eigenface score checks only the windows near its hits, at each roll (the "
                   "fastest; falls back to grid for a model without one); grid: the score on a stride-2 grid "
                   "whose maxima are refined; every-window: every window scored (FFT correlations), what the "
                   "threshold is calibrated on, about 10x slower than first-stage.")
@click.option("--every-window", is_flag=True, help="Short for --scan every-window.")
@click.option("--no-track", is_flag=True,
              help="Videos: every frame on its own. By default a face found in two frames is kept in the next "
                   "ones (up to 20 frames after it last reached the threshold, and through a frame where it is "
                   "not seen) while a window near it scores above a lower threshold "
                   "(tracking.face.detection.follow.TRACK_MARGIN under it); such detections are marked tracked.")
def detect_faces(sources, as_json, model_path, min_size, max_size, threshold, frame_step, max_frames, scan,
                 every_window, no_track) -> None:
    """Find faces in images or videos with the eigenface detector.

    The windows of a scale pyramid are scored by their distance from and in the face space (those
    near the hits of a cheap first-stage cascade, or on a stride-2 grid refined to the best
    window within a pixel, or every window by correlations), overlapping boxes are suppressed and the
    rest are kept when they reach the model's threshold (calibrated on face-free images when the
    model was built, plus a margin: a face is only started where it is clear). Boxes are x, y,
    width, height in pixels; a score is higher for more face-like windows. SOURCES are image
    files or videos (every frame, or every N-th); in a video a face is followed from frame to
    frame through frames where it scores low (turned away, in shadow) unless --no-track.
    """
    from tracking.face.detection.detect_files import iter_detect_files
    from tracking.face.detection.modelfile import load_default, load_model

    model = load_model(model_path) if model_path else load_default()
    if every_window:
        scan = "every-window"
    kwargs = {"min_size": min_size, "max_size": max_size, "threshold": threshold}
    kwargs.update({"first-stage": {}, "grid": {"stride": 2}, "every-window": {"stride": 1}}[scan])
    if scan == "first-stage" and model_path:
        from tracking.face.detection.cascadefile import first_stage_path, load_cascade
        from tracking.face.detection.staged import trained_for

        fs_path = first_stage_path(model_path)
        if fs_path.is_file():
            fs = load_cascade(fs_path)
            if trained_for(fs, model):
                kwargs["first_stage"] = fs
            else:
                click.echo(f"warning: {fs_path} was trained for another model; scanning the grid instead (rebuild it "
                           "with `markerless train-eigenfaces --first-stage-only -o MODEL`)", err=True)
    results = []
    for res in iter_detect_files(sources, model, frame_step=frame_step, max_frames=max_frames, track=not no_track,
                                 progress=not as_json and sys.stderr.isatty(), **kwargs):
        if as_json:
            results.append(res)
            continue
        where = res["source"] if res["frame"] == 0 and not res.get("video") else f"{res['source']} frame {res['frame']}"
        dets = res["detections"]
        click.echo(f"{where}: {len(dets)} face{'s' if len(dets) != 1 else ''}")
        for d in dets:
            x, y, w, h = d["box"]
            click.echo(f"  box {x:.1f} {y:.1f} {w:.1f} {h:.1f}  score {d['score']:.3f}" + ("  (tracked)" if d.get("tracked") else ""))
    if as_json:
        for r in results:
            r.pop("video", None)
        click.echo(json.dumps(results, indent=1))


@cli.command("train-eigenfaces", context_settings=CONTEXT)
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=str),
              help="Where to write the model (default: the shipped tracking/face/detection/data/eigenfaces_default.npz).")
@click.option("--candide", "n_candide", type=click.IntRange(min=0), default=1200, show_default=True,
              help="Rendered Candide-3 training faces.")
@click.option("--identities", "n_identities", type=click.IntRange(min=1), default=1200, show_default=True,
              help="Synthetic people among the rendered faces.")
@click.option("--takes", "n_takes", type=click.IntRange(min=0), default=200, show_default=True,
              help="Synthetic face takes whose heads (two frames each) join the training faces.")
@click.option("--dark-takes", "n_dark_takes", type=click.IntRange(min=0, max=1000), default=120, show_default=True,
              help="More synthetic face takes, all with dark-skinned heads, whose heads (two frames each) join the "
                   "training faces.")
@click.option("--calibration-takes", "n_calibration_takes", type=click.IntRange(min=0, max=1000), default=360,
              show_default=True,
              help="Synthetic face takes (one frame each, seeds of their own) whose frames join the images the "
                   "threshold is set on.")
@click.option("--false-positives", "false_positives_per_frame", type=click.FloatRange(min=0.0, max=10.0), default=0.05,
              show_default=True,
              help="False positives allowed per 320 x 240 pixels of the threshold's images: the threshold sits just above "
                   "that many of their best-scoring face-free windows.")
@click.option("--components", "n_components", type=click.IntRange(min=1), default=24, show_default=True,
              help="Intensity eigenfaces kept.")
@click.option("--laplacian-components", type=click.IntRange(min=0), default=16, show_default=True,
              help="Laplacian (edge) eigenfaces kept; 0 for none.")
@click.option("--no-verifier", is_flag=True,
              help="Leave out the score's second stage (a small network re-scoring the windows the linear score "
                   "passes; see tracking/face/detection/verifier.py).")
@click.option("--first-stage/--no-first-stage", "first_stage", default=True, show_default=True,
              help="Also train the model's first-stage cascade (an MB-LBP cascade distilled from the model, which "
                   "detection scans with first), written beside the model as <name>_first_stage.xml (about 20 "
                   "more minutes).")
@click.option("--first-stage-only", is_flag=True,
              help="Train only the first-stage cascade of the model already at --output (default: the shipped one).")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True, help="Seed of the rendered data.")
@click.option("--json", "as_json", is_flag=True, help="Print the training summary as JSON.")
def train_eigenfaces(output, n_candide, n_identities, n_takes, n_dark_takes, n_calibration_takes,
                     false_positives_per_frame, n_components, laplacian_components, no_verifier, first_stage,
                     first_stage_only, seed, as_json) -> None:
    """Rebuild the eigenface model from its training data.

    Face spaces (SVD of contrast-normalised crops) from scikit-image's lfw_subset faces 0-69 and
    rendered Candide-3 faces (alone and in synthetic face takes); score weights learned against
    windows of face-free images, then a small network re-scoring the windows they pass; the
    detection threshold set on other face-free images for 0.05 false positives per 320 x 240
    frame (--false-positives). lfw_subset faces 70-99 and its 100 non-faces are never used:
    they are the evaluation split, scored at the end (ROC AUC). Takes about 50 minutes on two
    cores and up to 20 GB of memory. Then the first-stage cascade: MB-LBP features boosted
    (stage by stage, negatives bootstrapped) to pass the windows the model accepts on the faces
    of rendered frames at every roll it searches, and few others.
    """
    from markerless.faces_training import train_default_model
    from markerless.first_stage_training import train_first_stage
    from tracking.face.detection.cascadefile import first_stage_path
    from tracking.face.detection.modelfile import DEFAULT_MODEL_PATH, load_model

    model_path = DEFAULT_MODEL_PATH if output is None else output
    say = (lambda m: None) if as_json else (lambda m: click.echo(m, err=True))
    if first_stage_only:
        say(f"training the first stage of {model_path} (about 20 minutes) ...")
        fs = train_first_stage(first_stage_path(model_path), load_model(model_path), seed=seed, progress=say)
        if as_json:
            click.echo(json.dumps(fs, indent=1))
        else:
            click.echo(f"wrote {fs['path']}: {len(fs['stages'])} stages from {fs['positives']} positive windows")
        return
    say("rendering training faces and scenes, fitting the face spaces and weights (about 50 minutes) ...")
    summary = train_default_model(output, n_candide=n_candide, n_identities=n_identities, n_takes=n_takes,
                                  n_dark_takes=n_dark_takes, n_calibration_takes=n_calibration_takes,
                                  false_positives_per_frame=false_positives_per_frame, seed=seed,
                                  n_components=n_components, n_laplacian_components=laplacian_components,
                                  verifier=not no_verifier)
    if first_stage:
        say("training the first-stage cascade (about 20 minutes) ...")
        summary["first_stage"] = train_first_stage(first_stage_path(summary["path"]), load_model(summary["path"]),
                                                   seed=seed, progress=say)
    if as_json:
        click.echo(json.dumps(summary, indent=1))
        return
    ev = summary["lfw_evaluation"]
    click.echo(f"wrote {summary['path']}: {summary['n_components']} + {summary['n_laplacian_components']} eigenfaces "
               f"from {summary['n_training_faces']} crops, threshold {summary['threshold']:.3f}")
    click.echo(f"held-out lfw_subset (faces 70-99 vs 100 non-faces): ROC AUC {ev['auc']:.4f}")
    if first_stage:
        fs = summary["first_stage"]
        click.echo(f"wrote {fs['path']}: {len(fs['stages'])} stages from {fs['positives']} positive windows")


@cli.group(context_settings=CONTEXT)
def track() -> None:
    """Trackers: head pose and action units, or the body skeleton."""


@track.command("face", context_settings=CONTEXT)
@click.argument("take", type=click.Path())
@click.option("--rig", "rig", type=click.Path(dir_okay=False), help="rig.json of the take's cameras (needed for a take folder).")
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), help="face.json to write.")
@click.option("--cameras", help="Comma-separated camera names to use (default: every camera the take and the rig share).")
@click.option("--start", type=click.IntRange(min=0), default=0, show_default=True, help="First take frame.")
@click.option("--end", type=click.IntRange(min=1), help="Take frame to stop before (default: the last frame).")
@click.option("--vertices-px", is_flag=True, help='Add to each tracked frame "vertices_px": {"<camera>": [[u, v], ...]}: the 113 Candide '
                   'vertices projected into every camera, pixels, in the model file\'s order.')
@click.option("--overlay", type=click.Path(dir_okay=False),
              help="Write a video (MP4, H.264) of the fitted mesh drawn on the frames, the cameras side by side in one "
                   "picture, each labelled with its name and the frame, with a confidence bar; for a still image, an "
                   "image (.png/.jpg) or a one-frame video.")
@click.option("--eye-corner-distance", "ecd", type=float, metavar="METRES",
              help="With one camera, the face's assumed size: its outer eye corners this far apart (default 0.09).")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
@click.pass_context
def track_face(ctx, take, rig, output, cameras, start, end, vertices_px, overlay, ecd, as_json) -> None:
    """Track head pose and animation units with the Candide-3 model: TAKE --rig rig.json -o face.json.

    TAKE is a take folder (with --rig), one video file or one still image.
    Without a rig a pinhole camera is guessed (focal length = image width,
    principal point at the centre) and the pose is in that camera's frame (+Z
    forward, +Y down); its depth is then only as good as that guess and the
    assumed face size (--eye-corner-distance), and a warning says so. With
    several cameras the model is fitted to all views at once and the pose is
    metric in the rig's world.

    The face is found by the eigenface detector; its pose and animation units
    are followed frame by frame by fitting the Candide-3 model's texture
    (analysis by synthesis), and it is found again when lost (covered, out of
    view). face.json (markerless.face v1) has every frame of the take: tracked
    ones with rotation, translation (metres), the animation units and a
    confidence in [0, 1]; the others, and frames outside --start/--end,
    "tracked": false. A take in which no face is ever found is not an error:
    every frame is written untracked and a warning says so.

    Bad input (a camera the rig or take lacks, a frame range past the end, a
    rig with NaN, an unreadable file) exits with status 2 and one line naming
    it; nothing is written unless the whole run succeeds.

    \b
    Examples:
      markerless track face TAKE --rig TAKE/truth/rig.json -o face.json --overlay face.mp4
      markerless track face clip.mp4 -o face.json --vertices-px
      markerless track face photo.jpg -o face.json --overlay photo-mesh.png
    """
    from markerless.track_face_app import run

    quiet = ctx.obj.get("quiet", 0) if ctx.obj else 0
    names = [c.strip() for c in cameras.split(",") if c.strip()] if cameras else None
    summary = run(take, rig=rig, output=output, cameras=names, start=start, end=end, vertices_px=vertices_px,
                  overlay=overlay, progress=not quiet and not as_json and sys.stderr.isatty(), eye_corner_distance_m=ecd)
    if as_json:
        _print_result(summary, True)
        return
    for w in summary["warnings"]:
        click.echo(f"warning: {w}", err=True)
    if not quiet:
        click.echo(f"wrote {summary['output']}: face tracked in {summary['tracked']} of {summary['frames']} frames "
                   f"({', '.join(summary['cameras'])})" + (f"; overlay {summary['overlay']}" if summary["overlay"] else ""))


@track.command("body", context_settings=CONTEXT)
@click.argument("take", type=click.Path(exists=True, file_okay=False))
@click.option("--rig", "rig_path", required=True, type=click.Path(exists=True, dir_okay=False), help="rig.json of the take's cameras (markerless calibrate).")
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), help="body.json to write (markerless.body v1, the default skeleton with the fitted bone lengths).")
@click.option("--keypoints", type=click.Path(exists=True, file_okay=False), metavar="DIR", help="2D keypoints per camera (OpenPose JSON folders or COCO-17 files) to fit instead of silhouettes.")
@click.option("--start", type=click.IntRange(min=0), default=0, show_default=True, help="First take frame.")
@click.option("--end", type=click.IntRange(min=1), help="Take frame to stop before (default: the end).")
@click.option("--overlay", type=click.Path(file_okay=False), metavar="DIR", help="Write DIR/<camera>_overlay.mp4 with the fitted skeleton drawn.")
@click.option("--masks", type=click.Path(file_okay=False), metavar="DIR", help="Write DIR/<camera>_mask.mp4, the foreground masks the fit used.")
@click.option("--foreground", type=click.Choice(["mode", "mog2"]), default="mode", show_default=True, help="Background model: the per-pixel mode of frames over the take (refined without the fitted body), or OpenCV's adaptive MOG2.")
@click.option("--clean-plate", "clean_plates", multiple=True, metavar="CAMERA=PATH", help="A video or image of the empty scene for a camera (repeat per camera).")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
@click.pass_context
def track_body(ctx, take, rig_path, output, keypoints, start, end, overlay, masks, foreground, clean_plates, as_json) -> None:
    """Fit the skeleton to every camera's silhouette: TAKE --rig rig.json -o body.json.

    No learned weights: per camera, a background model from the take separates the person;
    the visual hull of the first frames finds them and a body of capsules is fitted to all
    silhouettes (front/back decided over the first frames), its bone lengths estimated over the
    first frames, then tracked frame by frame. Frames where the fitted body does not explain
    the silhouettes are written with "tracked": false. With --keypoints, 2D keypoints from any
    detector are triangulated and fitted instead.
    """
    from markerless.track_body_app import parse_clean_plates, run as run_track_body

    quiet = ctx.obj.get("quiet", 0) if ctx.obj else 0
    summary = run_track_body(take, rig_path, output, keypoints=keypoints, start=start, end=end, overlay=overlay,
                             masks=masks, foreground=foreground, clean_plates=parse_clean_plates(clean_plates),
                             progress=not quiet and not as_json and sys.stderr.isatty())
    if as_json:
        _print_result(summary, True)
        return
    for w in summary["warnings"]:
        click.echo(f"warning: {w}", err=True)
    if not quiet:
        click.echo(f"wrote {summary['output']}: {summary['tracked']} of {summary['frames']} frames tracked "
                   f"(mean confidence {summary['mean_confidence']:.2f}), height {summary['height_m']} m")


# --------------------------------------------------------------------------- output


@cli.command()
@click.option("--body", required=True, type=click.Path(exists=True, dir_okay=False), help="body.json (ours) or a BVH file.")
@click.option("--face", type=click.Path(exists=True, dir_okay=False), help="face.json: animation units become morph-target weights.")
@click.option("--target", type=click.Path(exists=True, dir_okay=False), help="Character .glb/.gltf with a skin (default: our own body + Candide face).")
@click.option("--map", "map_path", type=click.Path(exists=True, dir_okay=False), help="Joint map JSON overriding the automatic matching (see --print-map).")
@click.option("-o", "--output", type=click.Path(dir_okay=False), help="The .glb to write.")
@click.option("--bvh", type=click.Path(dir_okay=False), help="Also write the retargeted motion as BVH.")
@click.option("--fps", type=float, help="Resample to this frame rate.")
@click.option("--interpolation", type=click.Choice(["LINEAR", "CUBICSPLINE"]), default="LINEAR", show_default=True, help="glTF sampler interpolation. CUBICSPLINE fits each segment's tangents and keeps about a third of LINEAR's keys (CMU walks at 0.1 deg: 13-16 % of the frames against 37-45 %), at more time per key and three values per key.")
@click.option("--no-reduce", is_flag=True, help="Keep every frame's key (no keyframe reduction).")
@click.option("--no-contacts", is_flag=True, help="Do not lock foot contacts with IK.")
@click.option("--print-map", is_flag=True, help="Print the joint map (a valid --map file) and what was not matched.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
def retarget(body, face, target, map_path, output, bvh, fps, interpolation, no_reduce, no_contacts, print_map, as_json) -> None:
    """Put a body motion (and face curves) onto a glTF character and write a .glb.

    Joints are matched by name (our skeleton, CMU, Character Creator CC_Base_*, Mixamo,
    CesiumMan, ...) and by topology; rest poses are aligned in world space, root motion is
    scaled by leg length, foot contacts are kept by IK and keys are reduced within
    0.1 degree / 0.1 mm / 0.001 weight. Nothing is written when something cannot be mapped.
    """
    from capture.errors import InputError
    from markerless.retarget_app import run as run_retarget

    if output is None and not print_map:
        raise InputError("give -o OUT.glb (or --print-map to only show the joint map)")
    summary = run_retarget(body, face=face, target=target, map_path=map_path, output=output, bvh=bvh, fps=fps,
                           print_map=print_map, interpolation=interpolation, reduce=not no_reduce,
                           contacts=not no_contacts)
    if as_json:
        _print_result(summary, True)
        return
    if print_map:
        click.echo(json.dumps(summary.get("map"), indent=1))
    for w in summary.get("warnings", []):
        click.echo(f"warning: {w}", err=True)
    if output:
        keys = summary.get("keys", {})
        click.echo(f"wrote {output}" + (f" ({keys.get('keys')} keys, {100 * keys.get('key_ratio', 0):.1f}% kept)" if keys else ""))


@cli.command(context_settings={"ignore_unknown_options": True})
@click.argument("args", nargs=-1, type=click.UNPROCESSED)
def run(args) -> None:
    """The whole pipeline on one take: TAKE -o OUT writes OUT/take.glb and OUT/report.html."""
    _not_built("run")


@cli.command(context_settings={"ignore_unknown_options": True})
@click.argument("args", nargs=-1, type=click.UNPROCESSED)
def batch(args) -> None:
    """The pipeline over many takes on a Dask cluster: TAKES... -o OUT [--scheduler ADDRESS]."""
    _not_built("batch")


_SYNTH_PRESETS = ["calib-stereo", "calib-ring4", "face-mono", "face-stereo", "walk4", "bvh4", "full"]


@cli.command()
@click.option("--preset", type=click.Choice(_SYNTH_PRESETS), help="What to render (see below).")
@click.option("--spec", type=click.Path(dir_okay=False), help="A scene spec JSON (data-synthetic/scenes/*.json) instead of --preset and the options.")
@click.option("-o", "--output", required=True, type=click.Path(), help="Take folder to create.")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True, help="Random seed: same seed, same bytes.")
@click.option("--cameras", type=click.IntRange(1, 32), help="Number of cameras (ring presets).")
@click.option("--size", metavar="WxH", help="Image size, e.g. 320x240 (even numbers).")
@click.option("--seconds", type=float, help="Length of the performance (calibration presets: of the board video).")
@click.option("--fps", type=float, help="Frames per second.")
@click.option("--motion", type=click.Path(dir_okay=False), help="BVH file driving the body (bvh4; also walk4, full).")
@click.option("--noise", "noise", type=float, metavar="SIGMA", help="Sensor noise, grey levels (standard deviation).")
@click.option("--keypoints", is_flag=True,
              help="Body presets: also write each camera's projected truth joints as OpenPose BODY_25 JSON, one file "
                   "per frame (TAKE/keypoints/<camera>/<camera>_<frame:012d>_keypoints.json); keypoints outside the "
                   "image or hidden behind the body get confidence 0, as a detector's would.")
@click.option("--keypoint-noise", type=click.FloatRange(0, 100), default=0.0, show_default=True, metavar="PX",
              help="--keypoints: Gaussian noise added to each coordinate, pixels (standard deviation).")
@click.option("--keypoint-dropout", type=click.FloatRange(0, 1, max_open=True), default=0.0, show_default=True,
              metavar="FRAC", help="--keypoints: fraction of the visible keypoints dropped at random (confidence 0).")
@click.option("--no-videos", is_flag=True, help="Write no videos: the truth (and --keypoints) only, in seconds.")
@click.option("--light-change", type=float, metavar="SECONDS", help="Face presets: the light switches at this time (see below).")
@click.option("--cover", metavar="START:COUNT", help="Face presets: a card covers the face in every camera for these frames.")
@click.option("--away", metavar="START:COUNT", help="Face presets: the head is out of every camera's view for these frames.")
@click.option("--all-units", is_flag=True, help="Face presets: animate every tracked animation unit (see below).")
@click.option("--face-distance", type=float, metavar="METRES",
              help="Face presets: the cameras' distance from the head (default 0.7; see below).")
@click.option("--overwrite", is_flag=True, help="Replace an existing take folder (once the new one is complete).")
@click.option("--workers", type=click.IntRange(min=1), help="Rendering processes (default: CPUs, at most 4).")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
@click.pass_context
def synth(ctx, preset, spec, output, seed, cameras, size, seconds, fps, motion, noise, keypoints, keypoint_noise,
          keypoint_dropout, no_videos, light_change, cover, away, all_units, face_distance, overwrite, workers,
          as_json) -> None:
    """Render a synthetic take with exact ground truth (TAKE/truth/).

    \b
    Presets:
      calib-stereo  board videos for a stereo pair (chessboard, distortion on)
      calib-ring4   board videos for 4 cameras around a volume (ChArUco)
      face-mono     one camera, a head 0.5-1 m away turning and making expressions
      face-stereo   a stereo pair watching a head 0.5-1 m away
      walk4         a person walking in a 4-camera ring
      bvh4          the body driven by a BVH file (--motion) in a 4-camera ring
      full          board videos + a walking body with a Candide face, 4-camera ring

    Face takes (face-mono, face-stereo) light the head with a light that swings and dims
    smoothly over the take, and can have events: --light-change T switches the light at T
    seconds (it then comes from the other side, a third dimmer); --cover START:COUNT puts a
    matte card 12 cm in front of the face, covering it in every camera, for COUNT frames from
    frame START; --away START:COUNT moves the whole head 2 m sideways, out of every camera's
    view, for those frames. truth/face.json lists the frames (covered_frames, away_frames,
    light_change_frame); frames away are untracked there. The head turns within +-40 deg of
    yaw and +-25 of pitch and makes one expression at a time: by default six of the nine
    tracked animation units (jaw drop, brows raised, lip stretch, smile, blink); --all-units
    adds brow lowerer, upper lip raiser and lip corner depressor (a take of 5 s or more gives
    every unit its turn). --face-distance sets how far the cameras are from the head: at
    640x480 the face (the Candide mesh, cheek to cheek) is 87-115 px wide (5-95 %, median 101)
    at the default 0.7 m, 113-152 px (median 133) at 0.55 m.

    Nothing is written unless the whole take renders: it is built in a temporary folder
    beside OUTPUT and renamed into place at the end.

    \b
    Truth keypoints for the keypoint tracker (track body --keypoints), no videos:
      markerless synth --preset walk4 --size 640x480 --keypoints --keypoint-noise 2 \\
          --keypoint-dropout 0.05 --no-videos -o TAKE
    """
    from capture.errors import InputError
    from markerless.synthetic.presets import SynthOptions, options_from_spec, parse_frames, parse_size, synthesize

    if spec:
        if preset:
            raise InputError("give either --preset or --spec, not both")
        opts = options_from_spec(spec)
    elif not preset:
        raise InputError("choose a preset with --preset NAME (see markerless synth --help)")
    else:
        opts = SynthOptions(preset=preset, seed=seed, cameras=cameras, size=parse_size(size) if size else None,
                            seconds=seconds, fps=fps, motion=motion, noise=noise, light_change=light_change,
                            cover=parse_frames(cover, "cover") if cover else None,
                            away=parse_frames(away, "away") if away else None, all_units=all_units,
                            face_distance=face_distance)
    from dataclasses import replace

    opts = replace(opts, keypoints=keypoints, keypoint_noise=keypoint_noise, keypoint_dropout=keypoint_dropout,
                   videos=not no_videos)
    quiet = ctx.obj.get("quiet", 0) if ctx.obj else 0
    summary = synthesize(output, opts, overwrite=overwrite, progress=not quiet and not as_json and sys.stderr.isatty(),
                         workers=workers)
    if as_json:
        _print_result(summary, True)
    elif not quiet:
        click.echo(f"wrote {summary['take']}: preset {summary['preset']}, {len(summary['cameras'])} cameras, "
                   f"{summary['frames']} frames + {summary['calibration_frames']} board frames, {len(summary['files'])} files")


@cli.command("eval", context_settings={"ignore_unknown_options": True})
@click.argument("args", nargs=-1, type=click.UNPROCESSED)
def eval_(args) -> None:
    """Errors of a pipeline output against a synthetic take's ground truth: TAKE OUT [--json]."""
    _not_built("eval")


@cli.command()
@click.option("-o", "--output", type=click.Path(), default="out/demo", show_default=True, help="Folder for the demo's outputs.")
def demo(output: str) -> None:
    """Run the whole job on the bundled synthetic take (what is built so far)."""
    from markerless.demo import run_demo

    run_demo(output)


# --------------------------------------------------------------------------- helpers


def _print_result(result, as_json: bool) -> None:
    if as_json:
        click.echo(json.dumps(result, indent=1, default=str))
        return
    if isinstance(result, dict):
        for k, v in result.items():
            click.echo(f"{k}: {v}")
    else:
        click.echo(str(result))


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``markerless`` console script."""
    from capture.errors import MarkerlessError

    try:
        rc = cli.main(args=argv, prog_name="markerless", standalone_mode=False)
    except MarkerlessError as e:
        click.echo(f"markerless: error: {e}", err=True)
        sys.exit(e.exit_code)
    except click.UsageError as e:
        e.show()
        sys.exit(e.exit_code)
    except click.ClickException as e:
        click.echo(f"markerless: error: {e.format_message()}", err=True)
        sys.exit(e.exit_code)
    except click.exceptions.Abort:
        click.echo("markerless: interrupted", err=True)
        sys.exit(130)
    except KeyboardInterrupt:
        click.echo("markerless: interrupted", err=True)
        sys.exit(130)
    sys.exit(rc if isinstance(rc, int) else 0)
