"""The room around a synthetic performance: a tiled floor, textured walls, and lighting.

:func:`scene_meshes` gives a floor (y = 0, tiles with grout and per-tile variation, seen from
above) and up to four inward-facing walls of a square room centred on the origin (default 8 m x 8 m,
3 m high), each a :class:`~markerless.synthetic.mesh.Mesh`. Wall textures carry structure
(panels, a skirting board, a few posters) so backgrounds are not blank.

Lighting: :class:`Lighting` is a directional light plus ambient term, exactly the
``light_dir_world``/``ambient``/``diffuse`` arguments of
:func:`markerless.synthetic.raster.render` (``lighting.render_kwargs()``). :data:`LIGHTING_PRESETS`
names a few; :func:`lighting_sequence` gives per-frame lighting that stays fixed or changes
smoothly over a clip (the light swinging around and the ambient level drifting) for the
"lighting changes" of face takes.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np

from capture.errors import InputError
from markerless.synthetic.mesh import Mesh, textured_quad

__all__ = ["Lighting", "LIGHTING_PRESETS", "lighting_sequence", "scene_meshes", "floor_mesh", "wall_meshes", "floor_texture", "wall_texture"]


@dataclass(frozen=True)
class Lighting:
    """One lighting state.

    Attributes
    ----------
    light_dir_world : (3,) tuple of float or None
        Direction towards the light, world frame (Y up); None lights from the camera.
    ambient, diffuse : float
        ``colour = texture * (ambient + diffuse * max(0, n . l))``.
    """

    light_dir_world: tuple[float, float, float] | None
    ambient: float
    diffuse: float

    def render_kwargs(self) -> dict:
        """Keyword arguments for :func:`markerless.synthetic.raster.render`."""
        return {"light_dir_world": self.light_dir_world, "ambient": float(self.ambient), "diffuse": float(self.diffuse)}


#: Named lighting states.
LIGHTING_PRESETS: dict[str, Lighting] = {
    "studio": Lighting((0.3, 1.0, 0.45), 0.35, 0.65),
    "overhead": Lighting((0.0, 1.0, 0.1), 0.45, 0.55),
    "key_left": Lighting((1.0, 0.5, 0.6), 0.25, 0.75),
    "key_right": Lighting((-1.0, 0.5, 0.6), 0.25, 0.75),
    "soft": Lighting((0.2, 1.0, 0.8), 0.6, 0.4),
    "dim": Lighting((0.3, 1.0, 0.45), 0.22, 0.45),
    "headlight": Lighting(None, 0.3, 0.7),
}


def lighting_sequence(n_frames: int, fps: float, seed: int = 0, preset: str = "varying") -> list[Lighting]:
    """Per-frame lighting.

    Parameters
    ----------
    n_frames : int
    fps : float
    seed : int
    preset : str
        A key of :data:`LIGHTING_PRESETS` (constant lighting), or ``"varying"``: the light's azimuth
        swings smoothly by up to +-60 deg around the front (from the +z side, where cameras facing a
        frontal face are) and its elevation by +-15 deg, the ambient term drifts within 0.22-0.5 and
        the diffuse term within 0.45-0.75 (brightness changes of about +-25 %), over a seeded period
        of 3-6 s.

    Returns
    -------
    list of Lighting, one per frame
    """
    if n_frames < 1 or not fps > 0:
        raise InputError(f"lighting_sequence: need n_frames >= 1 and fps > 0, got {n_frames}, {fps}")
    if preset in LIGHTING_PRESETS:
        return [LIGHTING_PRESETS[preset]] * int(n_frames)
    if preset != "varying":
        raise InputError(f"lighting_sequence: unknown preset {preset!r}; use 'varying' or one of {sorted(LIGHTING_PRESETS)}")
    rng = np.random.default_rng(int(seed) + 1618)
    t = np.arange(int(n_frames)) / float(fps)
    P = rng.uniform(3.0, 6.0)
    ph = rng.uniform(0, 2 * np.pi, 4)
    az = np.radians(60.0) * np.sin(2 * np.pi * t / P + ph[0])
    el = np.radians(35.0) + np.radians(15.0) * np.sin(2 * np.pi * t / (1.3 * P) + ph[1])
    amb = 0.36 + 0.14 * np.sin(2 * np.pi * t / (0.8 * P) + ph[2])
    dif = 0.60 + 0.15 * np.sin(2 * np.pi * t / (1.1 * P) + ph[3])
    d = np.stack([np.cos(el) * np.sin(az), np.sin(el), np.cos(el) * np.cos(az)], axis=1)
    return [Lighting(tuple(float(x) for x in d[i]), float(amb[i]), float(dif[i])) for i in range(len(t))]


def _noise(rng: np.random.Generator, shape, sigma: float) -> np.ndarray:
    n = cv2.GaussianBlur(rng.standard_normal(shape).astype(np.float32), (0, 0), sigma)
    return n / (n.std() + 1e-9)


@functools.lru_cache(maxsize=8)
def floor_texture(seed: int = 0, size: int = 1024, tiles: int = 16) -> np.ndarray:
    """A tiled floor texture: ``tiles x tiles`` tiles of two seeded tones with grout and grain.

    Returns
    -------
    (size, size, 3) float32, BGR in [0, 1], read-only
    """
    rng = np.random.default_rng(int(seed) + 314)
    base = rng.uniform(0.25, 0.65, 3).astype(np.float32)
    alt = np.clip(base * rng.uniform(0.65, 0.85) + rng.uniform(-0.05, 0.05, 3), 0, 1).astype(np.float32)
    n = size // tiles
    ij = (np.arange(size) // n)
    checker = ((ij[:, None] + ij[None, :]) % 2).astype(bool)
    img = np.where(checker[..., None], alt, base).astype(np.float32)
    per_tile = rng.uniform(0.92, 1.08, (tiles, tiles)).astype(np.float32)
    img *= per_tile[ij[:, None], ij[None, :]][..., None]
    img *= (1.0 + 0.04 * _noise(rng, (size, size), 1.0) + 0.05 * _noise(rng, (size, size), 8.0))[..., None]
    g = np.arange(size) % n
    grout = (g < max(1, n // 32))
    mask = grout[:, None] | grout[None, :]
    img[mask] = np.float32(0.18)
    img = np.clip(img, 0, 1).astype(np.float32)
    img.setflags(write=False)
    return img


@functools.lru_cache(maxsize=16)
def wall_texture(seed: int = 0, width: int = 1024, height: int = 384, which: int = 0) -> np.ndarray:
    """A wall texture: painted panels, a dark skirting board and a few posters (seeded).

    Returns
    -------
    (height, width, 3) float32, BGR in [0, 1], read-only; row 0 is the top of the wall.
    """
    rng = np.random.default_rng(int(seed) * 7 + int(which) + 2718)
    paint = rng.uniform(0.45, 0.85, 3).astype(np.float32)
    img = np.empty((height, width, 3), np.float32)
    img[:] = paint
    img *= (1.0 + 0.03 * _noise(rng, (height, width), 2.0) + 0.04 * _noise(rng, (height, width), 30.0))[..., None]
    n_pan = int(rng.integers(3, 7))
    for k in range(1, n_pan):  # panel joints
        x = int(k * width / n_pan)
        img[:, max(0, x - 1):x + 1] *= 0.8
    img[int(0.93 * height):] = paint * 0.35  # skirting board
    img[int(0.93 * height)] *= 0.5
    for _ in range(int(rng.integers(1, 4))):  # posters
        w, h = int(rng.uniform(0.06, 0.14) * width), int(rng.uniform(0.2, 0.4) * height)
        x0, y0 = int(rng.uniform(0.02, 0.9) * width), int(rng.uniform(0.15, 0.45) * height)
        col = rng.uniform(0.05, 0.95, 3).astype(np.float32)
        patch = img[y0:y0 + h, x0:x0 + w]
        patch[:] = col
        hh, ww = patch.shape[:2]
        if hh > 4 and ww > 4:
            for _ in range(3):  # some blocks of "print" on it
                a, b2 = int(rng.uniform(0.1, 0.6) * hh), int(rng.uniform(0.1, 0.6) * ww)
                patch[a:a + max(2, hh // 6), b2:b2 + max(2, ww // 3)] = rng.uniform(0.05, 0.95, 3)
            patch[:2], patch[-2:], patch[:, :2], patch[:, -2:] = 0.1, 0.1, 0.1, 0.1
    img = np.clip(img, 0, 1).astype(np.float32)
    img.setflags(write=False)
    return img


def floor_mesh(seed: int = 0, half_size_m: float = 4.0, *, texture_size: int = 1024) -> Mesh:
    """The floor: a square at y = 0, centred on the origin, normal +Y.

    Parameters
    ----------
    seed : int
    half_size_m : float, metres
        Half the side length (tiles are ``half_size_m / 8`` metres: 0.5 m at the default).
    texture_size : int
    """
    h = float(half_size_m)
    corners = np.array([[-h, 0, -h], [h, 0, -h], [h, 0, h], [-h, 0, h]], dtype=np.float64)  # normal +y
    return textured_quad(corners, floor_texture(int(seed), int(texture_size)), name="floor")


def wall_meshes(seed: int = 0, half_size_m: float = 4.0, height_m: float = 3.0, walls=("back", "left", "right", "front")) -> list[Mesh]:
    """Inward-facing walls of the square room.

    Parameters
    ----------
    seed : int
    half_size_m, height_m : float, metres
    walls : sequence of {"back" (z = -h), "left" (x = +h), "right" (x = -h), "front" (z = +h)}
        "left" and "right" are the character's when it faces +Z.
    """
    h, H = float(half_size_m), float(height_m)
    # top-left, top-right, bottom-right, bottom-left as seen from inside the room
    spec = {
        "back": [[-h, H, -h], [h, H, -h], [h, 0, -h], [-h, 0, -h]],
        "left": [[h, H, -h], [h, H, h], [h, 0, h], [h, 0, -h]],
        "front": [[h, H, h], [-h, H, h], [-h, 0, h], [h, 0, h]],
        "right": [[-h, H, h], [-h, H, -h], [-h, 0, -h], [-h, 0, h]],
    }
    out = []
    for k, name in enumerate(("back", "left", "front", "right")):
        if name not in walls:
            continue
        out.append(textured_quad(np.array(spec[name], dtype=np.float64), wall_texture(int(seed), which=k), name=f"wall_{name}"))
    bad = [w for w in walls if w not in spec]
    if bad:
        raise InputError(f"wall_meshes: unknown walls {bad}; use back, left, right, front")
    return out


def scene_meshes(seed: int = 0, *, half_size_m: float = 4.0, height_m: float = 3.0, floor: bool = True,
                 walls=("back", "left", "right", "front")) -> list[Mesh]:
    """Floor and walls of the room (world frame, metres).

    Parameters
    ----------
    seed : int
        Floor tones, wall paint and posters.
    half_size_m : float
        The room spans ``[-h, h]`` in x and z.
    height_m : float
    floor : bool
    walls : sequence of wall names (see :func:`wall_meshes`); ``()`` for none.

    Returns
    -------
    list of Mesh
        ``floor`` first (if any), then ``wall_back``, ``wall_left``, ``wall_front``, ``wall_right``.
    """
    out = [floor_mesh(seed, half_size_m)] if floor else []
    return out + wall_meshes(seed, half_size_m, height_m, walls)
