"""`markerless sync --rig`: a walker circling inside a 4-camera ring, where motion energy alone
gives a camera the quarter lap as a confident offset."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

from markerless.cli import cli
from markerless.synthetic.presets import SynthOptions, synthesize


@pytest.mark.slow
def test_sync_with_the_rig_settles_a_walker_circling_the_ring(tmp_path):
    take = tmp_path / "walk"
    synthesize(take, SynthOptions("walk4", seconds=8.0, size=(160, 120)), workers=2)  # true offsets 0
    alone = json.loads(CliRunner().invoke(cli, ["sync", str(take), "--dry-run", "--json"]).output)
    wrong = [c for c, v in alone["frame_offsets"].items() if v not in (0, None)]
    assert wrong, alone  # motion energy alone: cam3 at -31 frames (a quarter lap), peak ratio 1.61
    r = CliRunner().invoke(cli, ["sync", str(take), "--rig", str(take / "truth" / "rig.json"), "--json"])
    assert r.exit_code == 0, r.output
    res = json.loads(r.output)
    assert res["frame_offsets"] == {"cam0": 0, "cam1": 0, "cam2": 0, "cam3": 0} and res["written"], res
    assert all(res["cameras"][c]["method"] == "motion+rig" for c in ("cam1", "cam2", "cam3"))
    assert json.loads((take / "take.json").read_text())["frame_offsets"]["cam3"] == 0
    r = CliRunner().invoke(cli, ["sync", str(take), "--rig", str(tmp_path / "none.json")])
    assert r.exit_code == 2 and "none.json" in r.output
