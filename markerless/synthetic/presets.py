"""Synthetic takes by preset: what ``markerless synth --preset NAME -o TAKE`` renders.

Each preset builds a :class:`Scene` (a rig, a frame count and a function giving the meshes
and lighting of a frame, plus the ground truth) and optionally a board plan for calibration
videos. :func:`synthesize` validates every option first, renders into a temporary folder
beside ``TAKE`` and renames it into place only when everything has been written, so a bad
option or a crash leaves nothing behind. Same options and seed, same bytes.

Take layout (DESIGN.md)::

    TAKE/take.json            markerless.take v1 (fps, cameras, frame_offsets, board)
    TAKE/videos/<camera>.mp4  the performance (H.264)
    TAKE/calib/<camera>.mp4   board videos (calibration presets and "full")
    TAKE/truth/rig.json       the rig that rendered it
    TAKE/truth/boards.json    board pose per calibration frame
    TAKE/truth/body.json      skeleton motion (walk4, bvh4, full)
    TAKE/truth/face.json      head pose and animation units (face-mono, face-stereo, full)
    TAKE/keypoints/<camera>/  with keypoints: truth OpenPose BODY_25 JSON per frame (body presets)
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from capture.errors import FileFormatError, InputError

__all__ = ["SynthOptions", "PRESETS", "parse_size", "parse_frames", "synthesize", "preset_help", "ScenePlan", "scene_plan", "render_plan_frame"]

TAKE_FORMAT_NOTE = "rendered by markerless synth"
#: Face presets: the cameras' distance from the head's neck pivot (metres) unless told otherwise.
FACE_DISTANCE_M = 0.7


@dataclass(frozen=True)
class SynthOptions:
    """Options of one synthetic take (None: the preset's default).

    Attributes
    ----------
    preset : str
    seed : int
    cameras : int or None
        Number of cameras (presets with a ring of cameras; the stereo presets need 2, mono 1).
    size : (int, int) or None
        ``(w, h)`` pixels, both even.
    seconds : float or None
        Length of the performance (and of the board videos for the calibration presets).
    fps : float or None
    motion : Path or None
        BVH file driving the body (``bvh4``; ``walk4`` and ``full`` use it instead of the
        procedural walk when given).
    noise : float or None
        Gaussian sensor noise, grey levels (standard deviation).
    calib_frames : int or None
        Number of board poses in the calibration videos.
    keypoints : bool
        Also write each camera's projected truth keypoints as OpenPose BODY_25 JSON per frame
        (:mod:`markerless.synthetic.keypoints`; body presets).
    keypoint_noise : float
        Their pixel noise (standard deviation per coordinate).
    keypoint_dropout : float
        Fraction of the visible keypoints dropped, in [0, 1).
    videos : bool
        False: write no videos (truth and keypoints only; a keypoint take renders in seconds).
    light_change : float or None
        Face takes: the light switches at this time, seconds (:mod:`markerless.synthetic.face_events`).
    cover : (start, count) or None
        Face takes: a card covers the face in every camera for these frames.
    away : (start, count) or None
        Face takes: the head is out of every camera's view for these frames.
    all_units : bool
        Face takes: animate every tracked unit (:data:`tracking.face.candide.TRACKED_AUS`), not
        only :data:`markerless.synthetic.face.ANIMATED_AUS`.
    face_distance : float or None
        Face takes: distance from the cameras to the head's neck pivot along their axis, metres
        (default 0.7: the face 87-115 px wide at 640x480, 5-95 % over the take; 0.55: 113-152 px).
    """

    preset: str
    seed: int = 0
    cameras: int | None = None
    size: tuple[int, int] | None = None
    seconds: float | None = None
    fps: float | None = None
    motion: Path | None = None
    noise: float | None = None
    calib_frames: int | None = None
    keypoints: bool = False
    keypoint_noise: float = 0.0
    keypoint_dropout: float = 0.0
    videos: bool = True
    light_change: float | None = None
    cover: tuple[int, int] | None = None
    away: tuple[int, int] | None = None
    all_units: bool = False
    face_distance: float | None = None


@dataclass(frozen=True)
class _Preset:
    description: str
    cameras: int
    size: tuple[int, int]
    seconds: float
    fps: float
    noise: float
    board: str | None = None  # board spec of the calibration videos
    calib_frames: int = 0
    performance: str | None = None  # "walk", "bvh", "face", "full"
    rig: str = "ring"  # "ring", "stereo", "mono"
    fixed_cameras: int | None = None
    # "ring-pairs": the board poses are drawn for each pair of cameras next to each other on the
    # ring in turn (so every camera shares board frames with both its neighbours and the camera
    # graph is one ring); None: drawn for the whole rig at once
    board_groups: str | None = None
    board_kwargs: tuple[tuple[str, Any], ...] = ()  # extra board_poses keyword arguments


PRESETS: dict[str, _Preset] = {
    "calib-stereo": _Preset("board videos for a stereo pair (chessboard, distortion on)", 2, (640, 480), 0.0, 10.0, 1.0,
                            board="chessboard:9x6:0.04", calib_frames=40, rig="stereo", fixed_cameras=2),
    "calib-ring4": _Preset("board videos for 4 cameras around a volume (ChArUco)", 4, (640, 480), 0.0, 10.0, 1.0,
                           board="charuco:8x6:0.12:0.09:DICT_4X4_50", calib_frames=40, rig="ring",
                           board_groups="ring-pairs"),
    "face-mono": _Preset("one camera, a head 0.5-1 m away turning and making expressions", 1, (320, 240), 3.0, 30.0,
                         1.0, performance="face", rig="mono", fixed_cameras=1),
    "face-stereo": _Preset("a stereo pair watching a head 0.5-1 m away", 2, (320, 240), 3.0, 30.0, 1.0,
                           performance="face", rig="stereo", fixed_cameras=2),
    "walk4": _Preset("a person walking in a 4-camera ring", 4, (320, 240), 2.0, 30.0, 1.0, performance="walk"),
    "bvh4": _Preset("the body driven by a BVH file (--motion) in a 4-camera ring", 4, (320, 240), 2.0, 30.0, 1.0,
                    performance="bvh"),
    "full": _Preset("board videos + a walking body with a Candide face, 4-camera ring", 4, (320, 240), 2.0, 30.0, 1.0,
                    board="charuco:8x6:0.12:0.09:DICT_4X4_50", calib_frames=40, performance="full",
                    board_groups="ring-pairs"),
}


def preset_help() -> str:
    """One line per preset, for ``--help``."""
    return "\n".join(f"{name:13s} {p.description}" for name, p in PRESETS.items())


def parse_frames(text: str, what: str) -> tuple[int, int]:
    """Parse ``"START:COUNT"`` (frames) for ``--cover`` and ``--away``.

    Raises
    ------
    InputError
        With an example.
    """
    m = re.fullmatch(r"\s*(\d+)\s*:\s*(\d+)\s*", str(text))
    if not m or int(m.group(2)) < 1:
        raise InputError(f"--{what} {text!r}: expected START:COUNT frames, e.g. 30:10")
    return int(m.group(1)), int(m.group(2))


def parse_size(text: str) -> tuple[int, int]:
    """Parse ``"WxH"`` into ``(w, h)``; both positive and even (H.264 4:2:0).

    Raises
    ------
    InputError
        With an example of a valid size.
    """
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", str(text))
    if not m:
        raise InputError(f"size {text!r}: expected WIDTHxHEIGHT, e.g. 320x240")
    w, h = int(m.group(1)), int(m.group(2))
    if w < 16 or h < 16 or w > 8192 or h > 8192:
        raise InputError(f"size {text!r}: width and height must be between 16 and 8192 pixels, e.g. 320x240")
    if w % 2 or h % 2:
        raise InputError(f"size {text!r}: width and height must be even (H.264 4:2:0), e.g. 320x240")
    return w, h


# ----------------------------------------------------------------------------- validation


def _resolve(opts: SynthOptions) -> tuple[_Preset, SynthOptions]:
    """Check every option and fill in the preset's defaults; raises before anything is written."""
    if opts.preset not in PRESETS:
        raise InputError(f"unknown preset {opts.preset!r}; choose one of: {', '.join(PRESETS)}")
    p = PRESETS[opts.preset]
    if isinstance(opts.seed, bool) or not isinstance(opts.seed, int) or opts.seed < 0:
        raise InputError(f"seed must be a non-negative whole number, not {opts.seed!r}")
    cams = p.cameras if opts.cameras is None else opts.cameras
    if p.fixed_cameras is not None and cams != p.fixed_cameras:
        raise InputError(f"preset {opts.preset} has exactly {p.fixed_cameras} camera(s); --cameras {cams} does not fit")
    if not 1 <= cams <= 32:
        raise InputError(f"--cameras must be between 1 and 32, not {cams}")
    if p.rig == "ring" and cams < 2:
        raise InputError(f"preset {opts.preset} needs at least 2 cameras, not {cams}")
    size = p.size if opts.size is None else parse_size(f"{opts.size[0]}x{opts.size[1]}")
    fps = p.fps if opts.fps is None else float(opts.fps)
    if not (0 < fps <= 240):
        raise InputError(f"--fps must be in (0, 240], not {opts.fps}")
    seconds = p.seconds if opts.seconds is None else float(opts.seconds)
    if p.performance and not (0 < seconds <= 600):
        raise InputError(f"--seconds must be in (0, 600], not {opts.seconds}")
    calib_frames = p.calib_frames if opts.calib_frames is None else int(opts.calib_frames)
    if p.board and p.performance is None and opts.seconds is not None and opts.calib_frames is None:
        if not (0 < seconds <= 600):
            raise InputError(f"--seconds must be in (0, 600], not {opts.seconds}")
        calib_frames = max(1, round(seconds * fps))  # calibration presets: --seconds sets the board video length
    if p.board and calib_frames < 1:
        raise InputError(f"calibration frames must be at least 1, not {calib_frames}")
    noise = p.noise if opts.noise is None else float(opts.noise)
    if not (0 <= noise <= 64):
        raise InputError(f"--noise must be between 0 and 64 grey levels, not {opts.noise}")
    if opts.keypoints and p.performance not in ("walk", "bvh", "full"):
        raise InputError(f"preset {opts.preset} has no body: --keypoints needs walk4, bvh4 or full")
    if not (0 <= float(opts.keypoint_noise) <= 100):
        raise InputError(f"--keypoint-noise must be between 0 and 100 pixels, not {opts.keypoint_noise}")
    if not (0 <= float(opts.keypoint_dropout) < 1):
        raise InputError(f"--keypoint-dropout must be a fraction in [0, 1), not {opts.keypoint_dropout}")
    if (opts.light_change is not None or opts.cover is not None or opts.away is not None or opts.all_units
            or opts.face_distance is not None) and p.performance != "face":
        raise InputError(f"--light-change, --cover, --away, --all-units and --face-distance are for the face presets, "
                         f"not {opts.preset}")
    if opts.face_distance is not None and not (0.35 <= float(opts.face_distance) <= 3.0):
        raise InputError(f"--face-distance must be between 0.35 and 3 metres, not {opts.face_distance}")
    motion = opts.motion
    if p.performance == "bvh" and motion is None:
        raise InputError("preset bvh4 needs --motion FILE.bvh")
    if motion is not None:
        if p.performance not in ("bvh", "walk", "full"):
            raise InputError(f"preset {opts.preset} has no body to drive with --motion")
        motion = Path(motion)
        if not motion.is_file():
            raise FileFormatError(motion, "BVH file not found")
    return p, replace(opts, cameras=cams, size=size, fps=fps, seconds=seconds, noise=noise, motion=motion,
                      calib_frames=calib_frames)


# ----------------------------------------------------------------------------- scene plans


@dataclass
class _Plan:
    rig: Any
    fps: float
    n_frames: int
    frame_meshes: Callable[[int], tuple[list, dict]] | None  # frame -> (meshes, render kwargs)
    truth: dict[str, Callable[[Path], Any]] = field(default_factory=dict)
    board: str | None = None
    board_poses: Any = None
    info: dict = field(default_factory=dict)
    cull_backfaces: bool = False  # safe (same pixels, ~10 % faster) for closed, outward-wound scenes
    face_track: Any = None  # the face truth (FaceTrack) of face takes
    keypoints: Callable[..., dict] | None = None  # (folder, progress) -> summary: truth keypoints of body takes


def _make_rig(p: _Preset, o: SynthOptions):
    from markerless.synthetic.virtual_rig import ring_rig, stereo_rig

    distance = FACE_DISTANCE_M if o.face_distance is None else float(o.face_distance)
    if p.rig == "stereo":
        if p.performance == "face":
            return stereo_rig(o.size, baseline_m=0.12, seed=o.seed, distance_m=distance, height_m=1.5)
        return stereo_rig(o.size, baseline_m=0.12, seed=o.seed)
    if p.rig == "mono":
        from calibration.rig import Rig

        rig = stereo_rig(o.size, baseline_m=0.02, seed=o.seed, distance_m=distance, height_m=1.5)
        return Rig((rig.cameras[0],), {"synthetic": {"kind": "mono", "seed": o.seed}})
    return ring_rig(o.cameras, radius_m=3.0, height_m=1.6, size=o.size, seed=o.seed)


def _board_plan(rig, p: _Preset, o: SynthOptions):
    """Board pose per calibration frame, (calib_frames, 6) float64, rt_world_board (metres).

    ``board_groups="ring-pairs"`` (rings of 3 or more cameras): the frames go round-robin to the
    pairs of ring neighbours (camera k and k+1, the ring rig's cameras being in order around the
    ring), each pair's poses drawn by ``board_poses`` for that pair alone. Drawn for the whole
    rig, cameras 90 degrees apart (a 4-camera ring) each pick only one neighbour to share
    frames with, which splits the ring into two unconnected pairs.
    """
    import numpy as np

    from calibration.rig import Rig
    from markerless.synthetic.boards import board_poses

    kw = dict(p.board_kwargs)
    n_cam = len(rig)
    if p.board_groups != "ring-pairs" or n_cam < 3:
        return board_poses(rig, p.board, o.calib_frames, o.seed, **kw)
    counts = [len(range(k, o.calib_frames, n_cam)) for k in range(n_cam)]
    out = np.zeros((o.calib_frames, 6))
    for k in range(n_cam):
        if counts[k] == 0:
            continue
        pair = Rig((rig.cameras[k], rig.cameras[(k + 1) % n_cam]))
        out[k::n_cam] = board_poses(pair, p.board, counts[k], o.seed * 64 + k, **kw)
    return out


def _body_motion(p: _Preset, o: SynthOptions, n: int):
    from tracking.body.skeleton import default_skeleton

    from markerless.synthetic.walk import bvh_to_default_skeleton, procedural_walk

    skel = default_skeleton()
    if o.motion is not None:
        from retarget.bvh import read_bvh
        from tracking.body.motion import Motion

        src = read_bvh(o.motion)
        m = bvh_to_default_skeleton(src, skel)
        if m.n_frames < 1:
            raise FileFormatError(o.motion, "the BVH has no frames")
        # resample to the take's frame rate by nearest source frame (exact truth either way)
        import numpy as np

        t = np.arange(n) / o.fps
        idx = np.minimum(np.round(t * m.fps).astype(int), m.n_frames - 1)
        return Motion(m.skeleton, o.fps, m.root_translation_m[idx], m.rotations_xyzw[idx])
    return procedural_walk(skel, n, o.fps, speed_m_s=1.2, seed=o.seed, path="circle")


def _plan(p: _Preset, o: SynthOptions) -> _Plan:
    rig = _make_rig(p, o)
    n = max(1, round(o.seconds * o.fps)) if p.performance else 0
    plan = _Plan(rig=rig, fps=o.fps, n_frames=n, frame_meshes=None)
    if p.board:
        plan.board = p.board
        plan.board_poses = _board_plan(rig, p, o)
    if p.performance in ("walk", "bvh", "full"):
        from markerless.synthetic.body import body_model, face_track_on_body, posed_body_meshes
        from markerless.synthetic.face import au_curves
        from markerless.synthetic.scene import LIGHTING_PRESETS, scene_meshes
        from tracking.body.bodyfile import write_body_json
        from tracking.body.kinematics import motion_global_transforms

        motion = _body_motion(p, o, n)
        body = body_model(motion.skeleton, seed=o.seed)
        T = motion_global_transforms(motion)
        scene = scene_meshes(o.seed)
        light = LIGHTING_PRESETS["studio"].render_kwargs()
        with_face = p.performance == "full"
        if with_face:
            au, au_names = au_curves(n, o.fps, o.seed)

        def frame_meshes(f: int):
            if with_face:
                parts = posed_body_meshes(body, T[f], face=o.seed, au=dict(zip(au_names, au[f])))
            else:
                parts = posed_body_meshes(body, T[f])
            return scene + parts, light

        plan.frame_meshes = frame_meshes
        plan.cull_backfaces = not with_face  # the Candide mesh has folded (inward) eye-socket triangles
        plan.truth["body.json"] = lambda path: write_body_json(path, motion)
        if o.keypoints:
            from markerless.synthetic.keypoints import write_truth_keypoints

            plan.keypoints = lambda folder, tick=None: write_truth_keypoints(
                folder, rig, body, T, seed=o.seed, noise_px=o.keypoint_noise, dropout=o.keypoint_dropout, progress=tick)
        if with_face:
            from tracking.face.facefile import write_face_json

            plan.truth["face.json"] = lambda path: write_face_json(
                path, face_track_on_body(body, T, o.seed, au, au_names, o.fps)
            )
        plan.info["performance"] = "bvh" if o.motion is not None else "procedural walk"
        if o.motion is not None:
            plan.info["motion_source"] = Path(o.motion).name
    elif p.performance == "face":
        from markerless.synthetic.face import ANIMATED_AUS, face_performance
        from markerless.synthetic.face_events import face_events
        from markerless.synthetic.scene import lighting_sequence, scene_meshes
        from tracking.face.candide import TRACKED_AUS
        from tracking.face.facefile import write_face_json

        perf = face_performance(n, o.fps, o.seed, pivot_m=(0.0, 1.45, 0.0), animated=TRACKED_AUS if o.all_units else ANIMATED_AUS)
        events = face_events(n, o.fps, o.light_change, o.cover, o.away, seed=o.seed)
        lights = events.lighting(lighting_sequence(n, o.fps, o.seed))
        scene = scene_meshes(o.seed)
        track = events.truth(perf.track())

        def frame_meshes(f: int):
            return scene + events.head(perf, f, rig), lights[f].render_kwargs()

        plan.frame_meshes = frame_meshes
        plan.face_track = track
        plan.truth["face.json"] = lambda path: write_face_json(path, plan.face_track)
        plan.info["performance"] = "face"
        if o.all_units:
            plan.info["animated_units"] = list(TRACKED_AUS)
        if o.face_distance is not None:
            plan.info["face_distance_m"] = float(o.face_distance)
    return plan


@dataclass(frozen=True)
class ScenePlan:
    """What a take would render, without rendering it (see :func:`scene_plan`).

    Attributes
    ----------
    noise : float, sensor noise in grey levels (standard deviation)
    rig : Rig, the take's true cameras
    n_frames : int
    fps : float
    face_track : FaceTrack or None, the face truth of face takes
    """

    noise: float
    _plan: Any = field(repr=False)

    @property
    def rig(self):
        return self._plan.rig

    @property
    def n_frames(self) -> int:
        return self._plan.n_frames

    @property
    def fps(self) -> float:
        return self._plan.fps

    @property
    def face_track(self):
        return self._plan.face_track


def scene_plan(options: SynthOptions) -> ScenePlan:
    """The scene of a take (cameras, truth, per-frame meshes) for the options, nothing written.

    Raises
    ------
    InputError
        Bad options (as :func:`synthesize`).
    """
    p, o = _resolve(options)
    return ScenePlan(float(o.noise), _plan(p, o))


def render_plan_frame(plan: ScenePlan, frame: int, seed: int) -> list:
    """Frame ``frame`` of a :func:`scene_plan` in every camera, as the take's video would hold it
    before encoding: rendered, with the take's sensor noise (seeded by ``seed``, frame and camera).

    Returns
    -------
    list of (H, W, 3) uint8 BGR images, in the rig's camera order
    """
    if plan._plan.frame_meshes is None:
        raise InputError("render_plan_frame: this preset renders boards, not scenes")
    f = int(frame)
    if not 0 <= f < plan.n_frames:
        raise InputError(f"render_plan_frame: frame {f} is outside 0..{plan.n_frames - 1}")
    return _render_cameras(plan._plan, f, plan.noise, int(seed))


def _render_cameras(plan: _Plan, f: int, noise: float, seed: int) -> list:
    """Frame ``f`` of a plan in every camera, with sensor noise seeded by (seed, frame, camera)."""
    import numpy as np

    from markerless.synthetic.noise import add_sensor_noise
    from markerless.synthetic.raster import render

    meshes, kwargs = plan.frame_meshes(f)
    out = []
    for ci, cam in enumerate(plan.rig.cameras):
        img = render(meshes, cam, supersample=2, cull_backfaces=plan.cull_backfaces, **kwargs).image
        if noise > 0:
            img = add_sensor_noise(img, noise, np.random.default_rng([seed, 7, f, ci]))
        out.append(img)
    return out


# ----------------------------------------------------------------------------- rendering

_WORKER_PLAN: _Plan | None = None
_WORKER_NOISE = 0.0
_WORKER_SEED = 0
_WORKER_TICKS = None  # a multiprocessing queue the board workers put a 1 on per frame rendered


def _init_worker(options: SynthOptions, ticks=None) -> None:
    """Worker-process initialiser: rebuild the (deterministic) plan from the options."""
    global _WORKER_PLAN, _WORKER_NOISE, _WORKER_SEED, _WORKER_TICKS
    p, o = _resolve(options)
    _WORKER_PLAN, _WORKER_NOISE, _WORKER_SEED = _plan(p, o), float(o.noise), int(o.seed)
    _WORKER_TICKS = ticks


def _render_frame(f: int) -> list:
    """Render frame ``f`` in every camera (runs in worker processes; reads the module globals)."""
    return _render_cameras(_WORKER_PLAN, f, _WORKER_NOISE, _WORKER_SEED)


def _progress(enabled: bool, total: int, label: str):
    if not enabled:
        return None
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    prog = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                    transient=True)
    prog.start()
    prog.add_task(label, total=total)
    return prog


def _render_videos(plan: _Plan, folder: Path, o: SynthOptions, workers: int, progress: bool) -> dict:
    from capture.video_writer import VideoWriter

    global _WORKER_PLAN, _WORKER_NOISE, _WORKER_SEED
    folder.mkdir(parents=True, exist_ok=True)
    paths = {c.name: folder / f"{c.name}.mp4" for c in plan.rig.cameras}
    writers = {c.name: VideoWriter(paths[c.name], plan.fps, c.image_size) for c in plan.rig.cameras}
    _WORKER_PLAN, _WORKER_NOISE, _WORKER_SEED = plan, float(o.noise), int(o.seed)
    bar = _progress(progress, plan.n_frames, f"rendering {plan.n_frames} frames x {len(paths)} cameras")
    try:
        frames = range(plan.n_frames)
        if workers > 1 and plan.n_frames > 1:
            import multiprocessing as mp

            # spawn, not fork: the parent may run threads (decoders, BLAS); workers rebuild the plan
            with mp.get_context("spawn").Pool(workers, initializer=_init_worker, initargs=(o,)) as pool:
                results = pool.imap(_render_frame, frames, chunksize=1)
                for imgs in results:
                    for c, img in zip(plan.rig.cameras, imgs):
                        writers[c.name].write(img)
                    if bar:
                        bar.advance(0)
        else:
            for f in frames:
                for c, img in zip(plan.rig.cameras, _render_frame(f)):
                    writers[c.name].write(img)
                if bar:
                    bar.advance(0)
        for w in writers.values():
            w.close()
    finally:
        _WORKER_PLAN = None
        if bar:
            bar.stop()
    return paths


def _write_board_videos(plan: _Plan, paths: dict, noise: float, seed: int, tick: Callable[[], None]) -> None:
    """Render the board video of each camera in ``paths`` (name -> .mp4) and write it.

    A camera's frames depend only on the seed, the frame and the camera (its background, noise
    and blur are seeded by them), so rendering cameras apart gives the same bytes as together.
    ``tick`` is called once per frame per camera.
    """
    from capture.video_writer import VideoWriter
    from markerless.synthetic.boards import blur_plan, iter_board_frames

    n = len(plan.board_poses)
    fps = plan.fps if plan.n_frames == 0 else 10.0
    writers = {name: VideoWriter(path, fps, plan.rig[name].image_size) for name, path in paths.items()}
    for _, images in iter_board_frames(plan.rig, plan.board, plan.board_poses, seed=seed, noise_sigma=noise,
                                       blurred=blur_plan(n, seed), cameras=list(paths)):
        for name, img in images.items():
            writers[name].write(img)
            tick()
    for w in writers.values():
        w.close()


def _render_board_camera(job: tuple[str, str]) -> str:
    """One camera's board video (runs in worker processes; reads the module globals)."""
    name, path = job
    ticks = _WORKER_TICKS
    _write_board_videos(_WORKER_PLAN, {name: Path(path)}, _WORKER_NOISE, _WORKER_SEED,
                        (lambda: ticks.put(1)) if ticks is not None else (lambda: None))
    return path


def _render_board_videos(plan: _Plan, folder: Path, o: SynthOptions, workers: int, progress: bool) -> dict:
    """Board videos of every camera, one camera per worker process when ``workers`` > 1."""
    import queue

    folder.mkdir(parents=True, exist_ok=True)
    n = len(plan.board_poses)
    paths = {c.name: folder / f"{c.name}.mp4" for c in plan.rig.cameras}
    bar = _progress(progress, n * len(paths), f"rendering {n} board frames x {len(paths)} cameras")

    def tick():
        if bar:
            bar.advance(0)

    try:
        if workers > 1 and len(paths) > 1:
            import multiprocessing as mp

            ctx = mp.get_context("spawn")  # as in _render_videos: workers rebuild the plan
            ticks = ctx.Queue() if bar else None
            with ctx.Pool(min(workers, len(paths)), initializer=_init_worker, initargs=(o, ticks)) as pool:
                job = pool.map_async(_render_board_camera, [(k, str(v)) for k, v in paths.items()], chunksize=1)
                left, idle = (n * len(paths) if ticks is not None else 0), 0
                while left:  # every tick, even those still in a worker's queue buffer when its job ends
                    try:
                        ticks.get(timeout=0.2)
                        left, idle = left - 1, 0
                        tick()
                    except queue.Empty:
                        idle += 1
                        if job.ready() and (not job.successful() or idle > 25):
                            break
                job.get()  # waits; re-raises a worker's error
        else:
            _write_board_videos(plan, paths, float(o.noise), int(o.seed), tick)
    finally:
        if bar:
            bar.stop()
    return paths


def synthesize(output: str | os.PathLike, options: SynthOptions, *, overwrite: bool = False, progress: bool = False,
               workers: int | None = None) -> dict:
    """Render a synthetic take with exact ground truth into ``output``.

    Parameters
    ----------
    output : path-like
        The take folder to create. It must not exist (or be empty) unless ``overwrite``.
    options : SynthOptions
    overwrite : bool
        Replace an existing take folder (only once the new one is complete).
    progress : bool
        Show progress bars.
    workers : int or None
        Processes rendering frames in parallel (default: the number of CPUs, at most 4).
        The output does not depend on it.

    Returns
    -------
    dict
        Summary: preset, take folder, cameras, frames, fps, files written.

    Raises
    ------
    InputError, FileFormatError
        Bad options or an unreadable BVH; nothing is written.
    """
    p, o = _resolve(options)
    out = Path(output)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out} exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise InputError(f"{out} exists and is not empty; choose another folder or pass --overwrite")
    plan = _plan(p, o)  # reads the BVH: raises before anything is written
    workers = min(4, os.cpu_count() or 1) if workers is None else max(1, int(workers))

    from calibration.rig import write_rig
    from capture.jsonfile import default_mode, write_json
    from capture.take import Take, write_take_json

    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    os.chmod(tmp, default_mode(directory=True))
    try:
        videos, calib = {}, {}
        if plan.frame_meshes is not None and o.videos:
            videos = _render_videos(plan, tmp / "videos", o, workers, progress)
        if plan.board is not None and o.videos:
            calib = _render_board_videos(plan, tmp / "calib", o, workers, progress)
        keypoints = None
        if plan.keypoints is not None:
            bar = _progress(progress, plan.n_frames, f"truth keypoints: {plan.n_frames} frames x {len(plan.rig)} cameras")
            try:
                keypoints = plan.keypoints(tmp / "keypoints", (lambda: bar.advance(0)) if bar else None)
            finally:
                if bar:
                    bar.stop()
        truth = tmp / "truth"
        write_rig(truth / "rig.json", plan.rig)
        if plan.board is not None:
            from markerless.synthetic.boards import boards_truth_doc

            write_json(truth / "boards.json", boards_truth_doc(plan.board, plan.board_poses))
        for name, writer in plan.truth.items():
            writer(truth / name)
        info = {
            "synthetic": {
                "preset": o.preset,
                "seed": o.seed,
                "size": list(o.size),
                "noise": o.noise,
                "note": TAKE_FORMAT_NOTE,
                **plan.info,
            }
        }
        if keypoints is not None:
            info["synthetic"]["keypoints"] = {k: v for k, v in keypoints.items() if k != "files"}
        if plan.board is not None:
            info["calib_fps"] = plan.fps if plan.n_frames == 0 else 10.0
        take = Take(root=tmp, fps=plan.fps, cameras=plan.rig.names, videos=videos,
                    frame_offsets={c: 0 for c in plan.rig.names}, board=plan.board, calib_videos=calib, info=info)
        write_take_json(tmp, take)
        _swap_into_place(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    files = sorted(str(q.relative_to(out)) for q in out.rglob("*") if q.is_file())
    return {
        "preset": o.preset,
        "take": str(out),
        "cameras": list(plan.rig.names),
        "frames": plan.n_frames,
        "calibration_frames": 0 if plan.board is None else len(plan.board_poses),
        "fps": plan.fps,
        "size": list(o.size),
        "seed": o.seed,
        "files": files,
        **({"keypoints": keypoints} if keypoints is not None else {}),
    }


def _swap_into_place(tmp: Path, out: Path) -> None:
    """Rename the finished folder onto ``out``; an old ``out`` is removed only afterwards."""
    if out.exists():
        old = out.with_name(f".{out.name}.old-{os.getpid()}")
        os.replace(out, old)
        try:
            os.replace(tmp, out)
        except BaseException:
            os.replace(old, out)
            raise
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, out)


def options_from_spec(path: str | os.PathLike) -> SynthOptions:
    """Read a scene spec (``data-synthetic/scenes/*.json``) into :class:`SynthOptions`.

    Format: ``{"format": "markerless.scene", "version": 1, "preset": ..., "seed": ..., "cameras": ...,
    "size": [w, h], "seconds": ..., "fps": ..., "noise": ..., "calib_frames": ..., "motion": path,
    "light_change": seconds, "cover": [start, count], "away": [start, count], "all_units": bool,
    "face_distance": metres}``;
    a relative ``motion`` is relative to the spec file.
    """
    from capture.jsonfile import read_json, require

    doc = read_json(path, format="markerless.scene")
    preset = require(doc, "preset", path, types=str)
    kw: dict[str, Any] = {}
    for key, types in (("seed", int), ("cameras", int), ("seconds", (int, float)), ("fps", (int, float)),
                       ("noise", (int, float)), ("calib_frames", int)):
        if key in doc:
            kw[key] = require(doc, key, path, types=types)
    if "size" in doc:
        size = require(doc, "size", path, types=list)
        if len(size) != 2 or not all(isinstance(v, int) for v in size):
            raise FileFormatError(path, "expected [width, height]", field="size")
        kw["size"] = (size[0], size[1])
    if "motion" in doc:
        kw["motion"] = (Path(path).parent / require(doc, "motion", path, types=str)).resolve()
    if "light_change" in doc:
        kw["light_change"] = float(require(doc, "light_change", path, types=(int, float)))
    if "all_units" in doc:
        kw["all_units"] = bool(require(doc, "all_units", path, types=bool))
    if "face_distance" in doc:
        kw["face_distance"] = float(require(doc, "face_distance", path, types=(int, float)))
    for key in ("cover", "away"):
        if key in doc:
            v = require(doc, key, path, types=list)
            if len(v) != 2 or not all(isinstance(x, int) for x in v):
                raise FileFormatError(path, "expected [start frame, count]", field=key)
            kw[key] = (v[0], v[1])
    return SynthOptions(preset=preset, **kw)

