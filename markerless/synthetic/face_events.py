"""Events in a synthetic face take: the light switching, the face covered, the face leaving the view.

What a face tracker must survive beyond smooth motion and light (:func:`markerless synth`'s
``--light-change``, ``--cover`` and ``--away``):

- :func:`switch_lighting`: from a given frame on, the light comes from the other side (its
  direction mirrored left-right about the vertical plane facing the cameras) with two thirds of
  the diffuse strength and the ambient level dropped by a third, as when a lamp is switched and
  another one lights the room: a step, not a drift.
- :func:`occluder`: a card (matte, mid-grey with a faint pattern) held 12 cm in front of the face,
  towards the middle of the cameras, that covers the face in every camera for the frames given.
- the face out of view: the whole head (and its neck and shoulders) moved 2 m sideways for the
  frames given, out of every camera's field of view (:data:`AWAY_OFFSET_M`).

The take's truth records them: ``truth/face.json`` gets ``"covered_frames"`` and
``"away_frames"`` (lists of frame indices) and ``"light_change_frame"``; frames away are
untracked in the truth (there is no face to see), covered frames keep the head's pose.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from capture.errors import InputError
from markerless.synthetic.face_texture import fabric_texture
from markerless.synthetic.mesh import Mesh, textured_quad
from markerless.synthetic.scene import Lighting

__all__ = ["FaceEvents", "face_events", "switch_lighting", "occluder", "frame_set", "AWAY_OFFSET_M"]

#: How far the head moves (world +x, metres) while it is out of view.
AWAY_OFFSET_M = np.array([2.0, 0.0, 0.0])
AWAY_OFFSET_M.setflags(write=False)


def frame_set(spec: tuple[int, int] | None, n_frames: int, what: str) -> frozenset[int]:
    """The frames ``start .. start + count - 1`` of a ``(start, count)`` event, checked against the take.

    Raises
    ------
    InputError
        The range does not fit in the take's ``n_frames`` frames.
    """
    if spec is None:
        return frozenset()
    start, count = int(spec[0]), int(spec[1])
    if start < 0 or count < 1 or start + count > n_frames:
        raise InputError(f"--{what} {start}:{count}: the frames must lie within the take's 0..{n_frames - 1} "
                         "(START:COUNT, e.g. 30:10)")
    return frozenset(range(start, start + count))


def switch_lighting(lights: Sequence[Lighting], frame: int) -> list[Lighting]:
    """The lighting sequence with a switch at ``frame`` (see the module docstring).

    Parameters
    ----------
    lights : sequence of Lighting, one per frame
    frame : int, the first frame in the new light

    Returns
    -------
    list of Lighting
    """
    out = list(lights)
    if not 0 <= frame < len(out):
        raise InputError(f"switch_lighting: frame {frame} is outside the take's 0..{len(out) - 1}")
    for f in range(frame, len(out)):
        L = out[f]
        d = L.light_dir_world
        d = (-d[0], d[1], d[2]) if d is not None else None
        out[f] = Lighting(d, L.ambient * 2.0 / 3.0, L.diffuse * 2.0 / 3.0)
    return out


def occluder(face_position_world: np.ndarray, towards_world: np.ndarray, *, seed: int = 0,
             size_m: tuple[float, float] = (0.32, 0.36), distance_m: float = 0.12) -> Mesh:
    """A card held in front of the face.

    Parameters
    ----------
    face_position_world : (3,) float64, metres (the Candide model origin)
    towards_world : (3,) float64, metres: the point the card faces (the cameras' middle)
    seed : int, texture seed
    size_m : (width, height), metres
    distance_m : float, metres from the face towards that point

    Returns
    -------
    Mesh named ``occluder``, its textured side towards the cameras
    """
    p = np.asarray(face_position_world, dtype=np.float64)
    d = np.asarray(towards_world, dtype=np.float64) - p
    n = np.linalg.norm(d)
    if not n > 0:
        raise InputError("occluder: the face and the point it faces coincide")
    d /= n
    up = np.array([0.0, 1.0, 0.0])
    right = np.cross(up, d)
    right /= np.linalg.norm(right)
    up = np.cross(d, right)
    c = p + distance_m * d
    w, h = size_m[0] / 2, size_m[1] / 2
    # seen from the cameras (looking along -d): image-right is -right... corners top-left, top-right, bottom-right, bottom-left
    corners = np.stack([c + up * h - right * w, c + up * h + right * w, c - up * h + right * w, c - up * h - right * w])
    quad = textured_quad(corners, fabric_texture((0.42, 0.45, 0.5), int(seed) + 4242, 64), name="occluder")
    return quad


@dataclass(frozen=True)
class FaceEvents:
    """The events of one face take.

    Attributes
    ----------
    covered, away : frozenset of int, frame indices
    light_change : int or None, the first frame in the switched light
    seed : int
    """

    covered: frozenset
    away: frozenset
    light_change: int | None
    seed: int = 0

    def lighting(self, lights: Sequence[Lighting]) -> list[Lighting]:
        """The take's lighting with the switch, if any."""
        return list(lights) if self.light_change is None else switch_lighting(lights, self.light_change)

    def head(self, performance, frame: int, rig) -> list[Mesh]:
        """The head meshes of a frame: moved out of view, or with the card in front, as the events say."""
        meshes = performance.meshes(frame)
        if frame in self.away:
            T = np.eye(4)
            T[:3, 3] = AWAY_OFFSET_M
            return [m.transformed(T) for m in meshes]
        if frame in self.covered:
            middle = np.mean([c.center_world for c in rig.cameras], axis=0)
            meshes = meshes + [occluder(performance.translation_m()[frame], middle, seed=self.seed)]
        return meshes

    def truth(self, track):
        """The FaceTrack of the truth with the frames away untracked and the events in its info."""
        if not (self.covered or self.away or self.light_change is not None):
            return track
        keep = np.array([f not in self.away for f in range(track.n_frames)])
        info = {**track.info, "covered_frames": sorted(self.covered), "away_frames": sorted(self.away),
                "light_change_frame": self.light_change}
        return replace(track, rotation_xyzw=np.where(keep[:, None], track.rotation_xyzw, np.nan),
                       translation_m=np.where(keep[:, None], track.translation_m, np.nan),
                       au=np.where(keep[:, None], track.au, np.nan), confidence=np.where(keep, track.confidence, np.nan),
                       info=info)


def face_events(n_frames: int, fps: float, light_change_s: float | None = None, cover: tuple[int, int] | None = None,
                away: tuple[int, int] | None = None, *, seed: int = 0) -> FaceEvents:
    """The :class:`FaceEvents` of a take from ``synth``'s options (checked against its length).

    Parameters
    ----------
    n_frames : int
    fps : float
    light_change_s : float, seconds, optional
    cover, away : (start frame, count), optional
    seed : int

    Raises
    ------
    InputError
        An event outside the take, or the face both covered and away in a frame.
    """
    covered, gone = frame_set(cover, n_frames, "cover"), frame_set(away, n_frames, "away")
    if covered & gone:
        raise InputError("--cover and --away overlap; a face cannot be both covered and out of view")
    change = None
    if light_change_s is not None:
        change = int(round(float(light_change_s) * fps))
        if not 0 <= change < n_frames:
            raise InputError(f"--light-change {light_change_s}: must be a time within the take ({n_frames / fps:.2f} s)")
    return FaceEvents(covered, gone, change, int(seed))
