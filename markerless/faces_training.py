"""Rendered Candide-3 faces for the eigenface model: training crops, detection scenes, identities.

``tracking.face`` fits and calibrates eigenface models from arrays
(:mod:`tracking.face.detection.train`); this application-side module renders the Candide faces those arrays
come from, with :mod:`markerless.synthetic.face` and :mod:`markerless.synthetic.raster`:

- :func:`render_face` renders one textured head (an identity, a pose, an expression, a light)
  in front of a background and returns the image and the face's three alignment landmarks
  (image-left eye, image-right eye, mouth centre, projected from the Candide vertices:
  :func:`markerless.face_truth.face_landmarks`, where the takes' truth boxes come from too);
- :func:`render_training_crops` turns many such renders into 25 x 25 crops aligned like the
  ``lfw_subset`` faces (:func:`tracking.face.detection.crops.crop_face`);
- :func:`render_scene` makes a detection test frame: a head at a random place, size, pose and
  lighting over a cluttered background, with the true face box;
- :func:`clutter_background` makes face-free cluttered backgrounds (calibration negatives and
  scene backgrounds, drawn from disjoint seeds);
- :func:`train_default_model` is what ``markerless train-eigenfaces`` runs: render the Candide
  crops and backgrounds and call :func:`tracking.face.detection.train.train_default`. Its people are spread
  evenly over skin tones (:func:`balanced_identities`), the backgrounds behind them and in the
  weight-learning and threshold frames are relit brighter and darker (:func:`relight_background`),
  and both frame sets include face-free views of the takes' room (:func:`room_frame`: tiled
  floors and posters were the takes' false positives) and frames of synthetic face takes
  (:func:`markerless.face_truth.take_face_frames`, seeds from :data:`TAKE_TRAIN_SEED_BASE`), whose
  heads also join the training faces: lit, placed and seen in their rooms exactly as
  ``markerless synth`` renders them (dark faces in front of pale walls were the takes' misses).

World frame: Y up; the head looks along +Z towards a camera on the +Z axis looking back at the
origin (:func:`markerless.synthetic.virtual_rig.look_at`). Head rotation
``R = R_y(yaw) R_x(pitch) R_z(roll)`` as in :mod:`markerless.synthetic.face`, angles in degrees.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from calibration.camera import Camera
from capture.errors import InputError
from markerless.face_truth import face_landmarks, take_face_frames
from markerless.face_seeds import (  # noqa: F401  (re-exported: the training's own seeds)
    DARK_TAKE_SEED_BASE,
    TRAIN_IDENTITY_BASE,
    TRAIN_SKIN_TONE_BINS,
    balanced_identities,
    dark_take_seeds,
)
from markerless.synthetic.boards import background_image
from markerless.synthetic.face import face_mesh
from markerless.synthetic.raster import render
from markerless.synthetic.virtual_rig import look_at
from tracking.body.quaternion import quat_from_euler, quat_to_matrix
from tracking.face.detection.crops import PATCH_SHAPE, box_from_landmarks, crop_box, crop_face
from tracking.face.detection.train import train_default

__all__ = [
    "head_rotation",
    "clutter_background",
    "RenderedFace",
    "render_face",
    "random_view",
    "render_training_crops",
    "render_training_set",
    "render_identity_set",
    "FaceScene",
    "render_scene",
    "scene_background",
    "training_frames",
    "room_frame",
    "relight_background",
    "balanced_identities",
    "TRAIN_SKIN_TONE_BINS",
    "TRAIN_BACKGROUND_GAIN",
    "train_default_model",
    "default_training_data",
    "TAKE_TRAIN_SEED_BASE",
]

#: Head poses of the rendered training faces and scenes: those of the face-mono / face-stereo
#: presets (:func:`markerless.synthetic.face.head_motion`), so the shipped model finds their heads.
TRAIN_MAX_YAW_DEG = 40.0
TRAIN_MAX_PITCH_DEG = 25.0

_IOD_M = 0.062  # rough interpupillary distance of the synthetic heads, for framing only
#: Interpupillary distance as a fraction of the face box width in the lfw_subset alignment.
CROP_IOD_FRACTION = 8.9 / 25.0


def head_rotation(yaw_deg: float = 0.0, pitch_deg: float = 0.0, roll_deg: float = 0.0) -> np.ndarray:
    """``R = R_y(yaw) R_x(pitch) R_z(roll)`` (3, 3) float64, the convention of the synthetic heads."""
    return quat_to_matrix(quat_from_euler(np.radians([yaw_deg, pitch_deg, roll_deg]), "YXZ"))


def clutter_background(size: tuple[int, int], seed: int = 0) -> np.ndarray:
    """A face-free cluttered background: smooth colour noise, shapes, stripes, texture.

    Parameters
    ----------
    size : (W, H) pixels
    seed : int

    Returns
    -------
    image : (H, W, 3) uint8 BGR
    """
    W, H = (int(v) for v in size)
    rng = np.random.default_rng([int(seed), 0xFACE])
    img = np.zeros((H, W, 3), np.float32)
    for scale, amp in ((4, 70.0), (16, 30.0), (48, 12.0)):
        small = rng.normal(size=(max(2, H * scale // max(W, H)), max(2, scale), 3)).astype(np.float32)
        img += amp * cv2.resize(small, (W, H), interpolation=cv2.INTER_CUBIC)
    img += rng.uniform(60, 180, 3).astype(np.float32)
    n_shapes = int(rng.integers(4, 14))
    for _ in range(n_shapes):
        colour = tuple(float(c) for c in rng.uniform(0, 255, 3))
        kind = rng.integers(4)
        cx, cy = rng.uniform(0, W), rng.uniform(0, H)
        r = rng.uniform(0.03, 0.25) * max(W, H)
        if kind == 0:
            cv2.rectangle(img, (int(cx - r), int(cy - r * rng.uniform(0.3, 1.5))), (int(cx + r), int(cy + r)), colour, -1)
        elif kind == 1:
            cv2.ellipse(img, (int(cx), int(cy)), (int(r), int(r * rng.uniform(0.3, 1.0))), float(rng.uniform(0, 180)), 0, 360, colour, -1)
        elif kind == 2:
            th = int(rng.integers(1, 6))
            cv2.line(img, (int(cx - r), int(cy - r)), (int(cx + r * rng.uniform(-1, 1)), int(cy + r)), colour, th)
        else:  # a stripe pattern patch
            x0, y0 = int(cx), int(cy)
            x1, y1 = min(W, x0 + int(r)), min(H, y0 + int(r))
            if x1 > x0 and y1 > y0:
                period = rng.uniform(3, 14)
                yy, xx = np.mgrid[y0:y1, x0:x1]
                ang = rng.uniform(0, math.pi)
                wave = 0.5 + 0.5 * np.sin((xx * math.cos(ang) + yy * math.sin(ang)) * 2 * math.pi / period)
                img[y0:y1, x0:x1] = img[y0:y1, x0:x1] * (1 - wave[..., None]) + np.array(colour, np.float32) * wave[..., None]
    img = cv2.GaussianBlur(img, (0, 0), rng.uniform(0.6, 1.5))
    img += rng.normal(0, 3.0, img.shape).astype(np.float32)
    return np.clip(img, 0, 255).astype(np.uint8)


@dataclass(frozen=True, eq=False)
class RenderedFace:
    """One rendered head.

    Attributes
    ----------
    image : (H, W, 3) uint8 BGR
    landmarks : (3, 2) float64, pixels: image-left eye, image-right eye, mouth centre
    box : (4,) float64, (x, y, w, h) pixels: the aligned-crop box (:func:`tracking.face.detection.crops.box_from_landmarks`)
    identity : int
    yaw_deg, pitch_deg, roll_deg : float
    """

    image: np.ndarray
    landmarks: np.ndarray
    box: np.ndarray
    identity: int
    yaw_deg: float
    pitch_deg: float
    roll_deg: float


def _camera(size: tuple[int, int], f: float) -> Camera:
    W, H = size
    return Camera(
        name="synthetic",
        image_size=(int(W), int(H)),
        model="pinhole",
        intrinsics=np.array([f, f, (W - 1) / 2.0, (H - 1) / 2.0]),
        rt_cam_world=look_at([0.0, 0.0, 1.0], [0.0, 0.0, 0.0]),
    )


def render_face(
    identity: int,
    *,
    size: tuple[int, int] = (112, 112),
    face_width_px: float = 80.0,
    centre_px: tuple[float, float] | None = None,
    yaw_deg: float = 0.0,
    pitch_deg: float = 0.0,
    roll_deg: float = 0.0,
    au: Mapping[str, float] | None = None,
    light_dir=(0.3, 1.0, 0.45),
    ambient: float = 0.35,
    diffuse: float = 0.65,
    background=None,
    hfov_deg: float = 40.0,
    supersample: int = 2,
    neck: bool = True,
    texture_width: int = 256,
) -> RenderedFace:
    """Render one synthetic head and give its alignment landmarks.

    Parameters
    ----------
    identity : int
        Seed of :func:`markerless.synthetic.face.face_identity` (shape units and textures).
    size : (W, H) pixels
    face_width_px : float, pixels
        About the width of the face box (2.8 interpupillary distances).
    centre_px : (u, v) pixels, optional
        Where the head's model origin (a little below the eyes) projects; default the centre.
    yaw_deg, pitch_deg, roll_deg : float, degrees
    au : mapping {animation unit key: weight}, optional
    light_dir : (3,) world frame, towards the light (None: headlight)
    ambient, diffuse : float
    background : (H, W, 3) uint8 BGR, optional (default flat grey)
    hfov_deg : float
        Camera horizontal field of view.
    supersample : int
    neck : bool
    texture_width : int
        Face texture width in texels (the texture is made once per identity and cached).

    Returns
    -------
    RenderedFace
    """
    W, H = size
    f = (W / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    cam = _camera(size, f)
    iod_px = face_width_px * CROP_IOD_FRACTION
    dist = f * _IOD_M / iod_px
    u, v = ((W - 1) / 2.0, (H - 1) / 2.0) if centre_px is None else centre_px
    # camera at (0, 0, 1) looking at the origin: image u grows with world x, v with -y
    z = 1.0 - dist
    t = np.array([(u - (W - 1) / 2.0) * dist / f, -(v - (H - 1) / 2.0) * dist / f, z])
    R = head_rotation(yaw_deg, pitch_deg, roll_deg)
    meshes = face_mesh(int(identity), au=au, R=R, t=t, neck=neck, texture_width=texture_width)
    res = render(meshes, cam, light_dir_world=light_dir, ambient=ambient, diffuse=diffuse,
                 supersample=supersample, background_image=background)
    lm = face_landmarks(meshes[0].vertices, cam)
    return RenderedFace(res.image, lm, box_from_landmarks(lm), int(identity), float(yaw_deg), float(pitch_deg), float(roll_deg))


def random_view(rng: np.random.Generator, *, max_yaw_deg: float = 25.0, max_pitch_deg: float = 15.0,
                max_roll_deg: float = 10.0, expressions: bool = True, lighting: str = "varied") -> dict:
    """Random pose, expression and lighting keyword arguments for :func:`render_face`.

    ``lighting="varied"`` draws the light direction, ambient and diffuse levels at random;
    ``"mild"`` keeps the renderer's default light with small changes (+-15 % levels, +-0.2 in
    direction).

    Returns
    -------
    dict with ``yaw_deg``, ``pitch_deg``, ``roll_deg``, ``au``, ``light_dir``, ``ambient``, ``diffuse``
    """
    au = {}
    if expressions:
        for key, p, hi in (("jaw_drop", 0.3, 0.5), ("smile", 0.3, 0.8), ("outer_brow_raiser", 0.2, 0.8),
                           ("eyes_closed", 0.1, 0.8), ("lip_stretcher", 0.15, 0.6)):
            if rng.uniform() < p:
                au[key] = float(rng.uniform(0.1, hi))
    pose = {
        "yaw_deg": float(rng.uniform(-max_yaw_deg, max_yaw_deg)),
        "pitch_deg": float(rng.uniform(-max_pitch_deg, max_pitch_deg)),
        "roll_deg": float(rng.uniform(-max_roll_deg, max_roll_deg)),
        "au": au,
    }
    if lighting == "mild":
        d = np.array([0.3, 1.0, 0.45]) + rng.uniform(-0.2, 0.2, 3)
        return pose | {"light_dir": tuple(float(v) for v in d), "ambient": float(0.35 * rng.uniform(0.85, 1.15)),
                       "diffuse": float(0.65 * rng.uniform(0.85, 1.15))}
    if lighting != "varied":
        raise InputError(f"lighting: expected 'varied' or 'mild', got {lighting!r}")
    ambient = float(rng.uniform(0.25, 0.6))
    return pose | {
        "light_dir": (float(rng.uniform(-1, 1)), float(rng.uniform(0.0, 1.2)), float(rng.uniform(0.3, 1.2))),
        "ambient": ambient,
        "diffuse": float(rng.uniform(0.4, 1.0 - ambient + 0.25)),
    }


def render_training_crops(
    n: int,
    seed: int = 0,
    *,
    identities: Sequence[int] | None = None,
    n_identities: int = 40,
    max_yaw_deg: float = 25.0,
    max_pitch_deg: float = 15.0,
    max_roll_deg: float = 10.0,
    expressions: bool = True,
    lighting: str = "varied",
    background: str = "mixed",
    patch_shape: tuple[int, int] = PATCH_SHAPE,
    background_gain: tuple[float, float] | None = None,
) -> np.ndarray:
    """Aligned 25 x 25 grey crops of rendered Candide faces (random identities, poses, lights).

    Parameters
    ----------
    n : int
        Number of crops.
    seed : int
    identities : sequence of int, optional
        Identity seeds, each for an equal run of consecutive crops (default ``TRAIN_IDENTITY_BASE + 100_000 * seed + k``
        for k < ``n_identities``).
    n_identities : int
        Number of identities when ``identities`` is not given (textures are cached per identity,
        so fewer identities render faster).
    max_yaw_deg, max_pitch_deg, max_roll_deg : float, degrees
    expressions : bool
    lighting : {"varied", "mild"}
        See :func:`random_view`.
    background : {"clutter", "room", "mixed"}
        See :func:`scene_background`.
    patch_shape : (h, w)
        Crop size (aligned like the 25 x 25 crops, scaled).
    background_gain : (lo, hi), optional
        Each render's background is made brighter or darker by a gain drawn log-uniformly from
        this range (:func:`relight_background`); None keeps the backgrounds as drawn.

    Returns
    -------
    crops : (n, h, w) float64 grey values in [0, 1]
    """
    return _render_set(n, seed, 0, identities=identities, n_identities=n_identities, max_yaw_deg=max_yaw_deg,
                       max_pitch_deg=max_pitch_deg, max_roll_deg=max_roll_deg, expressions=expressions,
                       lighting=lighting, background=background, patch_shape=patch_shape,
                       background_gain=background_gain)[0]


def render_training_set(n: int, seed: int = 0, *, near_misses_per_face: int = 2, n_identities: int = 40,
                        **kwargs) -> tuple[np.ndarray, np.ndarray]:
    """Face crops as the detector sees them and "near misses": windows on the same renders that
    are off-centre (by 15-50 % of the face width) or of the wrong size (0.45-0.75 or 1.4-2.2 times
    the face box), which the detector must score lower than the window on the face.

    A face crop is the axis-aligned detection window on the true box
    (:func:`tracking.face.detection.crops.crop_box` of :func:`~tracking.face.detection.crops.box_from_landmarks`): the
    head's roll stays in it, as it does in the windows :func:`tracking.face.detection.detect.detect` scores.

    Parameters
    ----------
    n : int, number of renders (aligned crops)
    seed : int
    near_misses_per_face : int
    n_identities : int
    **kwargs
        As for :func:`render_training_crops`.

    Returns
    -------
    faces : (n, 25, 25) float64 grey values in [0, 1]
    near_misses : (n * near_misses_per_face, 25, 25) float64
    """
    return _render_set(n, seed, int(near_misses_per_face), n_identities=n_identities, **kwargs)


def _near_miss(lm: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Landmarks moved so that their aligned crop is a badly placed window on the face."""
    c = lm.mean(axis=0)
    width = np.linalg.norm(lm[1] - lm[0]) / CROP_IOD_FRACTION
    if rng.uniform() < 0.5:  # off-centre, about the right size
        s = rng.uniform(0.85, 1.15)
        ang = rng.uniform(0, 2 * math.pi)
        shift = rng.uniform(0.15, 0.5) * width * np.array([math.cos(ang), math.sin(ang)])
    else:  # the wrong size, roughly centred
        s = rng.uniform(0.45, 0.75) if rng.uniform() < 0.5 else rng.uniform(1.4, 2.2)
        shift = rng.uniform(-0.1, 0.1, 2) * width
    return c + shift + (lm - c) * s


def _render_set(n, seed, near, *, identities=None, n_identities=40, max_yaw_deg=25.0, max_pitch_deg=15.0,
                max_roll_deg=10.0, expressions=True, lighting="varied", background="mixed", patch_shape=PATCH_SHAPE,
                aligned=True, background_gain=None):
    if n < 1:
        raise InputError(f"render_training_crops: n must be >= 1, got {n}")
    rng = np.random.default_rng([int(seed), 0xC40])
    # near misses need room around the face: a bigger canvas, a smaller face
    size, width = ((176, 176), 60.0) if near else ((112, 112), 80.0)
    out, misses = [], []
    for i in range(int(n)):
        # consecutive crops share an identity (its textures stay in the renderer's small cache)
        if identities is not None:
            ident = int(identities[i * len(identities) // int(n)])
        else:
            ident = TRAIN_IDENTITY_BASE + 100_000 * int(seed) + i * int(n_identities) // int(n)
        view = random_view(rng, max_yaw_deg=max_yaw_deg, max_pitch_deg=max_pitch_deg,
                           max_roll_deg=max_roll_deg, expressions=expressions, lighting=lighting)
        bg = scene_background(size, int(rng.integers(1 << 20)), background, rng, offset=3_000_000)
        if background_gain is not None:
            bg = relight_background(bg, _draw_gain(rng, background_gain))
        centre = ((size[0] - 1) / 2 + rng.uniform(-3, 3), size[1] * 0.46 + rng.uniform(-3, 3))
        r = render_face(ident, size=size, face_width_px=width, background=bg, centre_px=centre, **view)
        if aligned:
            out.append(crop_face(r.image, r.landmarks, patch_shape))
        else:  # what the detector's axis-aligned window on the true box sees (roll kept)
            out.append(crop_box(r.image, box_from_landmarks(r.landmarks), patch_shape))
        for _ in range(near):
            misses.append(crop_box(r.image, box_from_landmarks(_near_miss(r.landmarks, rng)), patch_shape))
    return np.stack(out), (np.stack(misses) if misses else np.zeros((0, *patch_shape)))


def render_identity_set(
    identities: Sequence[int],
    per_identity: int,
    seed: int = 0,
    *,
    max_yaw_deg: float = 15.0,
    max_pitch_deg: float = 10.0,
    max_roll_deg: float = 8.0,
    lighting: str = "mild",
    expressions: bool = False,
    background: str = "room",
    patch_shape: tuple[int, int] = PATCH_SHAPE,
) -> tuple[np.ndarray, np.ndarray]:
    """Aligned crops of several synthetic people for identification (poses, lights, expressions vary).

    Parameters
    ----------
    identities : sequence of int, identity seeds (Candide shape units and textures differ)
    per_identity : int, crops per identity
    seed : int, seeds the views (use different seeds for enrolment and test sets)
    max_yaw_deg, max_pitch_deg, max_roll_deg : float, degrees
    lighting, expressions, background
        See :func:`render_training_crops` (defaults: mild lighting, neutral faces, room backgrounds).
    patch_shape : (h, w)

    Returns
    -------
    crops : (len(identities) * per_identity, h, w) float64
    labels : (len(identities) * per_identity,) int64, the identity seed of each crop
    """
    crops = render_training_crops(len(identities) * int(per_identity), seed, identities=list(identities),
                                  max_yaw_deg=max_yaw_deg, max_pitch_deg=max_pitch_deg, max_roll_deg=max_roll_deg,
                                  lighting=lighting, expressions=expressions, background=background,
                                  patch_shape=patch_shape)
    labels = np.repeat(np.asarray(identities, dtype=np.int64), int(per_identity))
    return crops, labels


@dataclass(frozen=True, eq=False)
class FaceScene:
    """A detection test frame.

    Attributes
    ----------
    image : (H, W, 3) uint8 BGR
    boxes : (F, 4) float64, (x, y, w, h) pixels: the true face boxes
    yaw_deg : (F,) float64
    identities : (F,) int
    """

    image: np.ndarray
    boxes: np.ndarray
    yaw_deg: np.ndarray
    identities: np.ndarray


def render_scene(
    seed: int,
    size: tuple[int, int] = (320, 240),
    *,
    face_width_px: tuple[float, float] = (50.0, 120.0),
    max_yaw_deg: float = 25.0,
    max_pitch_deg: float = 15.0,
    max_roll_deg: float = 10.0,
    with_face: bool = True,
    background: str = "mixed",
    supersample: int = 2,
    background_gain: float = 1.0,
) -> FaceScene:
    """A frame with one synthetic head (or none) over a cluttered background, and its truth.

    The head's identity is ``10_000 + seed`` (training crops use identities below 10_000). Seeds
    from 100_000 up are taken by :func:`train_default_model` (mining and calibration scenes), so
    test scenes should use smaller ones.

    Parameters
    ----------
    seed : int
    size : (W, H) pixels
    face_width_px : (lo, hi) pixels, range of the face box width
    max_yaw_deg, max_pitch_deg, max_roll_deg : float, degrees
    with_face : bool
        False gives a face-free frame (the background only).
    background : {"clutter", "room", "mixed"}
        :func:`clutter_background`, the smooth "room" of
        :func:`markerless.synthetic.boards.background_image`, or either at random.
    supersample : int
    background_gain : float
        Brightness gain of the background (:func:`relight_background`; 1 leaves it as drawn).

    Returns
    -------
    FaceScene
    """
    rng = np.random.default_rng([int(seed), 0x5CE])
    W, H = size
    bg = scene_background(size, int(seed), background, rng)
    if background_gain != 1.0:
        bg = relight_background(bg, background_gain)
    if not with_face:
        return FaceScene(bg, np.zeros((0, 4)), np.zeros(0), np.zeros(0, int))
    fw = float(rng.uniform(*face_width_px))
    m = 0.6 * fw
    centre = (float(rng.uniform(m, W - 1 - m)), float(rng.uniform(m, H - 1 - m * 1.1)))
    view = random_view(rng, max_yaw_deg=max_yaw_deg, max_pitch_deg=max_pitch_deg, max_roll_deg=max_roll_deg)
    r = render_face(10_000 + int(seed), size=size, face_width_px=fw, centre_px=centre, background=bg,
                    hfov_deg=60.0, supersample=supersample, **view)
    return FaceScene(r.image, r.box[None], np.array([r.yaw_deg]), np.array([r.identity]))


def scene_background(size: tuple[int, int], seed: int, kind: str = "mixed", rng: np.random.Generator | None = None,
                     *, offset: int = 0) -> np.ndarray:
    """A face-free background: ``"clutter"``, ``"room"`` or (``"mixed"``) either at random.

    ``offset`` separates seed ranges: scenes use 0, :func:`train_default_model` uses 1_000_000
    (weight learning) and 2_000_000 (threshold calibration).

    Returns
    -------
    image : (H, W, 3) uint8 BGR
    """
    if kind not in ("clutter", "room", "mixed"):
        raise InputError(f"background: expected 'clutter', 'room' or 'mixed', got {kind!r}")
    if kind == "mixed":
        rng = np.random.default_rng([int(seed), offset, 0xB6]) if rng is None else rng
        kind = "room" if rng.uniform() < 0.5 else "clutter"
    if kind == "room":
        return background_image(size, seed=int(seed) + offset + 7)
    return clutter_background(size, seed=int(seed) + offset)


#: Range of the gain applied to the backgrounds of training renders and training frames
#: (log-uniform): a bright wall behind a dark face (or a dark one behind a pale face) changes the
#: contrast-normalised window most, so the training set must span it deliberately.
TRAIN_BACKGROUND_GAIN = (0.5, 2.0)


def relight_background(image: np.ndarray, gain: float) -> np.ndarray:
    """A background made brighter (``gain > 1``) or darker (``gain < 1``) by a gamma curve.

    ``v' = 255 (v / 255) ** (1 / gain)``: black and white stay, everything between moves, so a
    bright wall keeps its texture instead of clipping to white.

    Parameters
    ----------
    image : (H, W, 3) uint8 BGR
    gain : float, > 0

    Returns
    -------
    (H, W, 3) uint8 BGR
    """
    if not (np.isfinite(gain) and gain > 0):
        raise InputError(f"background gain must be a positive number, got {gain!r}")
    image = np.asarray(image)
    if image.dtype != np.uint8:
        raise InputError(f"relight_background: expected a uint8 image, got {image.dtype}")
    lut = 255.0 * (np.arange(256) / 255.0) ** (1.0 / float(gain))
    return np.clip(np.rint(lut), 0, 255).astype(np.uint8)[image]


def _draw_gain(rng: np.random.Generator, gain_range) -> float:
    lo, hi = gain_range
    return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))


def room_frame(size: tuple[int, int], seed: int, *, hfov_deg: float = 55.0) -> np.ndarray:
    """A face-free render of the takes' room (:func:`markerless.synthetic.scene.scene_meshes`:
    tiled floor, painted walls, posters) from a random eye-height viewpoint, with a random light.

    Parameters
    ----------
    size : (W, H) pixels
    seed : int
        Room (floor, paint, posters), viewpoint and light. The takes use their own seed for the
        room, so training frames take seeds far from any take's (``train_default_model`` uses
        3_000_000 and up).
    hfov_deg : float, degrees

    Returns
    -------
    image : (H, W, 3) uint8 BGR
    """
    from markerless.synthetic.scene import lighting_sequence, scene_meshes

    rng = np.random.default_rng([int(seed), 0x800])
    W, H = size
    f = 0.5 * W / math.tan(math.radians(hfov_deg) / 2)
    eye = np.array([rng.uniform(-3.3, 3.3), rng.uniform(1.0, 1.9), rng.uniform(-3.3, 3.3)])
    ang = rng.uniform(0, 2 * math.pi)
    target = eye + np.array([math.sin(ang), rng.uniform(-0.6, 0.15), math.cos(ang)])
    cam = Camera(name="room", image_size=(int(W), int(H)), model="pinhole",
                 intrinsics=np.array([f, f, (W - 1) / 2.0, (H - 1) / 2.0]), rt_cam_world=look_at(eye, target))
    light = lighting_sequence(1, 30.0, int(seed))[0].render_kwargs()
    return render(scene_meshes(int(seed)), cam, supersample=2, **light).image


def training_frames(purpose: str, seed: int = 0, *, n_backgrounds: int = 16, n_scenes: int = 60,
                    max_yaw_deg: float = 25.0, max_pitch_deg: float = 15.0,
                    background_gain: tuple[float, float] | None = None, n_rooms: int = 0) -> list:
    """The frames :func:`train_default_model` learns the weights on (``"mining"``) or sets the
    threshold with (``"calibration"``): disjoint seed ranges, none shared with test scenes.

    Returns
    -------
    list of images (640 x 480 face-free backgrounds, half room, half clutter) and
    (image, face_boxes (1, 4)) pairs (320 x 240 frames with a head, :func:`render_scene`); with
    ``background_gain`` (lo, hi), every background and scene is made brighter or darker by a gain
    drawn log-uniformly from the range (seeded by ``purpose`` and ``seed``); plus ``n_rooms``
    face-free 640 x 480 renders of the takes' room (:func:`room_frame`, seeds from 3_000_000 for
    mining and 4_000_000 for calibration)
    """
    if purpose not in ("mining", "calibration"):
        raise InputError(f"purpose: expected 'mining' or 'calibration', got {purpose!r}")
    base, offset = (100_000, 1_000_000) if purpose == "mining" else (200_000, 2_000_000)
    base += 1000 * int(seed)
    kinds = ("clutter", "room")
    rng = np.random.default_rng([int(seed), offset, 0x6A1])

    def gain() -> float:
        return 1.0 if background_gain is None else _draw_gain(rng, background_gain)

    out: list = []
    for k in range(n_backgrounds):
        bg = scene_background((640, 480), k, kinds[k % 2], offset=offset + 10_000 * int(seed))
        g = gain()
        out.append(bg if g == 1.0 else relight_background(bg, g))
    for k in range(n_scenes):
        sc = render_scene(base + k, background=kinds[k % 2], max_yaw_deg=max_yaw_deg, max_pitch_deg=max_pitch_deg,
                          background_gain=gain())
        out.append((sc.image, sc.boxes))
    room_base = (3_000_000 if purpose == "mining" else 4_000_000) + 10_000 * int(seed)
    out += [room_frame((640, 480), room_base + k) for k in range(int(n_rooms))]
    return out


def train_default_model(
    output_path: str | os.PathLike | None = None,
    *,
    n_candide: int = 1200,
    n_identities: int = 1200,
    n_backgrounds: int = 24,
    n_scenes: int = 100,
    max_yaw_deg: float = TRAIN_MAX_YAW_DEG,
    max_pitch_deg: float = TRAIN_MAX_PITCH_DEG,
    background_gain: tuple[float, float] | None = TRAIN_BACKGROUND_GAIN,
    n_rooms: int = 40,
    n_takes: int = 200,
    n_calibration_takes: int = 360,
    n_dark_takes: int = 120,
    seed: int = 0,
    **train_kwargs,
) -> dict:
    """Rebuild the default eigenface model (what ``markerless train-eigenfaces`` runs):
    :func:`default_training_data` with these settings, then :func:`tracking.face.detection.train.train_default`.

    Parameters
    ----------
    output_path : path, optional
        Default: the shipped ``tracking/face/detection/data/eigenfaces_default.npz``.
    n_candide, n_identities, n_backgrounds, n_scenes, max_yaw_deg, max_pitch_deg, background_gain, n_rooms, n_takes, n_calibration_takes, n_dark_takes, seed
        See :func:`default_training_data`.
    **train_kwargs
        Passed to :func:`tracking.face.detection.train.train_default`.

    Returns
    -------
    summary : dict (see :func:`tracking.face.detection.train.train_default`)
    """
    data = default_training_data(n_candide=n_candide, n_identities=n_identities, n_backgrounds=n_backgrounds,
                                 n_scenes=n_scenes, max_yaw_deg=max_yaw_deg, max_pitch_deg=max_pitch_deg,
                                 background_gain=background_gain, n_rooms=n_rooms, n_takes=n_takes,
                                 n_calibration_takes=n_calibration_takes, n_dark_takes=n_dark_takes, seed=seed)
    return train_default(output_path, **data, **train_kwargs)


def default_training_data(
    *,
    n_candide: int = 1200,
    n_identities: int = 1200,
    n_backgrounds: int = 24,
    n_scenes: int = 100,
    max_yaw_deg: float = TRAIN_MAX_YAW_DEG,
    max_pitch_deg: float = TRAIN_MAX_PITCH_DEG,
    background_gain: tuple[float, float] | None = TRAIN_BACKGROUND_GAIN,
    n_rooms: int = 40,
    n_takes: int = 200,
    n_calibration_takes: int = 360,
    n_dark_takes: int = 120,
    seed: int = 0,
) -> dict:
    """The rendered training data of the default eigenface model.

    Renders ``n_candide`` Candide training crops of ``n_identities`` people (drawn evenly over skin
    tones, :func:`balanced_identities`; backgrounds relit by ``background_gain``) and two near misses
    each (:func:`render_training_set`), and two disjoint sets of frames, each ``n_backgrounds``
    face-free 640 x 480 backgrounds (:func:`scene_background`, half clutter, half room) plus
    ``n_scenes`` 320 x 240 frames with a head and its true box (:func:`render_scene`, seeds from
    100_000 and 200_000): one set to learn the feature weights (the windows next to the heads are
    the hardest negatives), one to calibrate the threshold.

    Parameters
    ----------
    n_candide, n_backgrounds, seed : int
    background_gain : (lo, hi) or None
        Brightness gain range of the backgrounds behind the training heads and of the mining and
        calibration frames (:data:`TRAIN_BACKGROUND_GAIN`; None: as drawn).
    n_rooms : int
        Face-free renders of the takes' room (:func:`room_frame`) in each of the two frame sets.
    n_takes, n_calibration_takes : int
        Synthetic face takes (:func:`take_face_frames`, two frames of each, every camera) whose
        heads become training crops and whose frames join the weight-learning frames; and takes
        (one frame each, other seeds) whose frames join the threshold frames. Their heads are lit,
        placed and seen in their rooms exactly as in ``markerless synth`` takes; their seeds
        (consecutive from :data:`TAKE_TRAIN_SEED_BASE` ``+ 2000 seed``, the threshold's 1000 higher;
        at most 1000 of each) are far from any a test gives. (Their heads follow the seeds' own
        mix of skin tones, about one dark-skinned head in five, not :func:`balanced_identities`.)
    n_dark_takes : int
        More synthetic face takes, all with dark-skinned heads (:func:`dark_take_seeds`, from
        :data:`DARK_TAKE_SEED_BASE` ``+ 2000 seed``), whose heads (two frames each, every camera)
        join the training faces only (their frames are not mined). Dark heads, turned and lit from
        the side, are where the detector misses most (the shipped model's 120: on the issue's bar
        takes recall 0.875 -> 0.911, on the lfw_subset split AUC 0.999 -> 0.994).

    Returns
    -------
    data : dict with the keyword arguments of :func:`tracking.face.detection.train.train_default`
        ``extra_faces``, ``negative_crops``, ``mining_images``, ``calibration_images``,
        ``extra_faces_source``
    """
    if not (0 <= n_takes <= 1000 and 0 <= n_calibration_takes <= 1000 and 0 <= n_dark_takes <= 1000):
        raise InputError(f"n_takes, n_calibration_takes and n_dark_takes must be 0..1000, got {n_takes}, "
                         f"{n_calibration_takes}, {n_dark_takes}")
    pose = {"max_yaw_deg": max_yaw_deg, "max_pitch_deg": max_pitch_deg}
    people = balanced_identities(n_identities, TRAIN_IDENTITY_BASE + 100_000 * int(seed))
    crops, near_misses = render_training_set(n_candide, seed, identities=people, near_misses_per_face=2,
                                             background_gain=background_gain, **pose)
    frames = {"n_backgrounds": n_backgrounds, "n_scenes": n_scenes, "background_gain": background_gain,
              "n_rooms": n_rooms, **pose}
    mining = training_frames("mining", seed, **frames)
    calib = training_frames("calibration", seed, **frames)
    base = TAKE_TRAIN_SEED_BASE + 2000 * int(seed)  # takes: base + k; threshold takes: base + 1000 + k
    takes = take_face_frames(range(base, base + n_takes), 2)
    calib_takes = take_face_frames(range(base + 1000, base + 1000 + n_calibration_takes), 1)
    dark = take_face_frames(dark_take_seeds(n_dark_takes, DARK_TAKE_SEED_BASE + 2000 * int(seed)), 2) if n_dark_takes else []
    if takes or dark:
        crops = np.concatenate([crops, np.stack([crop_face(img, lm) for img, lm in takes + dark])])
    mining += [(img, box_from_landmarks(lm)[None]) for img, lm in takes]
    calib += [(img, box_from_landmarks(lm)[None]) for img, lm in calib_takes]
    source = (f"{n_candide} rendered Candide-3 faces and {len(takes)} heads of {n_takes} synthetic face takes "
              + (f"and {len(dark)} heads of {n_dark_takes} takes with dark-skinned heads " if n_dark_takes else "")
              + f"(markerless.faces_training, seed {seed})")
    return {"extra_faces": crops, "negative_crops": near_misses, "mining_images": mining, "calibration_images": calib,
            "extra_faces_source": source}


#: Seeds of the synthetic face takes :func:`train_default_model` learns from start here (those for
#: the threshold 1000 higher): far from the seeds tests and users give ``markerless synth`` (a
#: take's head, room, motion and light all follow its seed).
TAKE_TRAIN_SEED_BASE = 6_000_000
