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
    "detect faces": "eigenfaces (issue 5)",
    "train-eigenfaces": "eigenfaces (issue 5)",
    "track face": "the face tracker",
    "track body": "the body tracker",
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


@cli.command(context_settings={"ignore_unknown_options": True})
@click.option("--board", metavar="SPEC", help="chessboard:COLSxROWS:SQUARE or charuco:COLSxROWS:SQUARE:MARKER:DICT[:legacy][:inverted].")
@click.option("--camera", "cameras", nargs=2, multiple=True, metavar="NAME PATH", help="A camera and its video file or image glob (repeat per camera).")
@click.option("--take", "take", type=click.Path(), help="Calibrate from TAKE/calib/<camera>.* with the board of TAKE/take.json.")
@click.option("-o", "--output", type=click.Path(), help="rig.json to write.")
@click.option("--model", default="opencv8", show_default=True, type=click.Choice(["opencv4", "opencv5", "opencv8", "opencv12", "splined"]), help="Lens model.")
@click.option("--world-from-board", type=int, metavar="FRAME", help="Put the world frame on the board of this frame (e.g. the floor) instead of camera 0.")
@click.option("--every", type=int, default=1, show_default=True, help="Use every Nth video frame.")
@click.option("--report", type=click.Path(), metavar="DIR", help="Write residual, coverage and uncertainty plots here.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
def calibrate(**kwargs) -> None:
    """Calibrate one or more cameras from board images or videos (mrcal joint solve)."""
    _not_built("calibrate")


# --------------------------------------------------------------------------- capture


@cli.command()
@click.argument("take", type=click.Path(exists=True, file_okay=False))
@click.option("--method", type=click.Choice(["auto", "motion", "audio"]), default="auto", show_default=True, help="Signal to cross-correlate: motion energy, audio (needs a track in every video), or audio when available.")
@click.option("--max-offset", type=int, default=None, help="Largest offset to search, in frames (default: a quarter of the shortest video).")
@click.option("--dry-run", is_flag=True, help="Estimate and print, but do not write take.json.")
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")
def sync(take: str, method: str, max_offset: int | None, dry_run: bool, as_json: bool) -> None:
    """Estimate frame offsets between the cameras of TAKE and write them into take.json.

    Offsets are relative to the first camera: take frame t of camera c is video frame
    t + offset[c]. Cameras whose correlation peak is ambiguous are reported by name.
    """
    from capture.sync import sync_take

    result = sync_take(take, method=method, max_offset=max_offset, write=not dry_run)
    _print_result(result, as_json)


# --------------------------------------------------------------------------- tracking


@cli.group(context_settings=CONTEXT)
def detect() -> None:
    """Detectors that run on images or videos."""


@detect.command("faces", context_settings={"ignore_unknown_options": True})
@click.argument("sources", nargs=-1, type=click.UNPROCESSED)
@click.option("--json", "as_json", is_flag=True, help="Print detections as JSON.")
def detect_faces(sources, as_json) -> None:
    """Find faces with the eigenface detector (distance from face space) in images or videos."""
    _not_built("detect faces")


@cli.command("train-eigenfaces", context_settings={"ignore_unknown_options": True})
@click.argument("args", nargs=-1, type=click.UNPROCESSED)
def train_eigenfaces(args) -> None:
    """Rebuild the shipped eigenface model from its training data."""
    _not_built("train-eigenfaces")


@cli.group(context_settings=CONTEXT)
def track() -> None:
    """Trackers: head pose and action units, or the body skeleton."""


@track.command("face", context_settings={"ignore_unknown_options": True})
@click.argument("args", nargs=-1, type=click.UNPROCESSED)
def track_face(args) -> None:
    """Track head pose and animation units with the Candide-3 model: TAKE --rig rig.json -o face.json."""
    _not_built("track face")


@track.command("body", context_settings={"ignore_unknown_options": True})
@click.argument("args", nargs=-1, type=click.UNPROCESSED)
def track_body(args) -> None:
    """Fit the skeleton to all cameras' silhouettes: TAKE --rig rig.json -o body.json."""
    _not_built("track body")


# --------------------------------------------------------------------------- output


@cli.command(context_settings={"ignore_unknown_options": True})
@click.argument("args", nargs=-1, type=click.UNPROCESSED)
def retarget(args) -> None:
    """Put body.json / a BVH and face.json onto a glTF character: --body B --face F --target C.glb -o out.glb."""
    _not_built("retarget")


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


@cli.command(context_settings={"ignore_unknown_options": True})
@click.argument("args", nargs=-1, type=click.UNPROCESSED)
def synth(args) -> None:
    """Render a synthetic take with exact ground truth: --preset NAME -o TAKE."""
    _not_built("synth")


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
