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
    summary["steps"]["sync"] = {"estimated": est, "truth": truth_offsets, "exact": exact, "ok": res["ok"],
                                "seconds": time.perf_counter() - t0}

    write_json(out / "summary.json", summary)
    click.echo(f"wrote {out / 'summary.json'}")
    return summary
