"""face.json as ``track face`` and ``run`` write it: the projected vertices against the renderer's own mesh."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from markerless.face_output import face_vertices_px, write_face_output
from markerless.synthetic.face import face_performance
from markerless.synthetic.virtual_rig import stereo_rig
from tracking.face.facefile import read_face_json

#: The iris vertices, which the renderer sets back behind the lids (render only): left out of the comparison.
IRIS = (67, 68, 69, 70, 71, 72, 73, 74)


def test_vertices_px_are_the_rendered_face_mesh_seen_by_each_camera(tmp_path):
    perf = face_performance(40, 30.0, 3, pivot_m=(0.0, 1.45, 0.0))
    rig = stereo_rig((320, 240), baseline_m=0.12, seed=3, distance_m=0.7, height_m=1.5)
    track = perf.track()
    track = replace(track, rotation_xyzw=np.where(np.arange(40)[:, None] == 7, np.nan, track.rotation_xyzw),
                    info={**track.info, "warnings": ["from the tracker"]})
    keep = np.setdiff1d(np.arange(113), IRIS)
    path = write_face_output(tmp_path / "face.json", track, rig=rig, vertices_px=True,
                             warnings=["one camera", "from the tracker"], info={"source": "take"})
    doc = json.loads(path.read_text())
    assert doc["warnings"] == ["from the tracker", "one camera"] and doc["source"] == "take"
    assert "vertices_px" not in doc["frames"][7] and not doc["frames"][7]["tracked"]
    for f in (0, 20, 39):  # at rest, and with the head turned and units active
        face = [m for m in perf.meshes(f) if m.name == "face"][0]
        for cam in rig.cameras:
            px = np.array(doc["frames"][f]["vertices_px"][cam.name])
            assert px.shape == (113, 2)
            assert np.abs(px - cam.project_world(face.vertices))[keep].max() < 2e-3  # written to 1/1000 px
    again = read_face_json(path)
    assert np.array_equal(again.tracked, track.tracked)
    projected = face_vertices_px(track, rig, ["cam1"])
    assert sorted(projected) == [f for f in range(40) if f != 7] and list(projected[0]) == ["cam1"]
    with pytest.raises(ValueError, match="rig"):
        write_face_output(tmp_path / "x.json", track, vertices_px=True)
