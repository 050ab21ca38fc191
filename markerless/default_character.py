"""The default character for ``markerless retarget`` without ``--target``: the synthetic rig's
skinned body (:mod:`markerless.synthetic.body`) with the textured Candide-3 face
(:mod:`markerless.synthetic.face`) as a morph mesh, one morph target per animation unit.

The body is built for the given skeleton (our 21 default joints, any proportions), so a
``body.json`` from our tracker retargets onto it without change. The face is a mask on the front
of the body's head ellipsoid (eyes at its centre height, its rim on its surface), skinned rigidly
to the ``head`` joint; its morph targets are exact Candide animation-unit deltas
(:func:`retarget.face_morph.candide_morph_targets`), so weight ``w`` on target ``u`` is the
Candide geometry with ``au[u] = w``.

Textures are resized to powers of two (for old viewers) and embedded as PNG.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from capture.errors import InputError
from retarget.character import Character, MeshData
from retarget.face_morph import candide_morph_targets
from retarget.gltf_write import build_character
from tracking.body.skeleton import DEFAULT_JOINTS, Skeleton, default_skeleton
from tracking.face.candide import TRACKED_AUS, load_candide

__all__ = ["default_character", "split_corners", "DEFAULT_NAME"]

DEFAULT_NAME = "markerless default character"


def split_corners(faces: np.ndarray, uv_corners: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Turn per-corner texture coordinates into per-vertex ones by splitting vertices at seams.

    Parameters
    ----------
    faces : (T, 3) int
    uv_corners : (T, 3, 2) float64

    Returns
    -------
    source_vertex : (V', ) int64
        Original vertex of each new vertex.
    faces_new : (T, 3) int64
    uv : (V', 2) float64
    """
    f = np.asarray(faces, dtype=np.int64).reshape(-1)
    uv = np.asarray(uv_corners, dtype=np.float64).reshape(-1, 2)
    key = np.stack([f, np.round(uv[:, 0] * 2**20).astype(np.int64), np.round(uv[:, 1] * 2**20).astype(np.int64)], axis=1)
    uniq, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    return uniq[:, 0], inverse.reshape(-1, 3), uv[first]


def _top4(weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    w = np.asarray(weights, dtype=np.float64)
    idx = np.argsort(-w, axis=1)[:, :4]
    ww = np.take_along_axis(w, idx, axis=1)
    if w.shape[1] < 4:
        pad = 4 - w.shape[1]
        idx = np.pad(idx, ((0, 0), (0, pad)))
        ww = np.pad(ww, ((0, 0), (0, pad)))
    ww = np.where(ww > 1e-6, ww, 0.0)
    ww /= ww.sum(axis=1, keepdims=True)
    idx = np.where(ww > 0, idx, 0)
    return idx, ww


def _vertex_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    n = np.zeros_like(v)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    for k in range(3):
        np.add.at(n, f[:, k], fn)
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    return np.where(ln > 1e-20, n / np.maximum(ln, 1e-300), [0.0, 1.0, 0.0])


def _rgb_pot(texture_bgr: np.ndarray, max_size: int) -> np.ndarray:
    t = np.clip(np.asarray(texture_bgr, dtype=np.float32), 0, 1)
    h, w = t.shape[:2]

    def pot(x):
        return int(min(max_size, 2 ** int(np.round(np.log2(max(x, 1))))))

    t = cv2.resize(t, (pot(w), pot(h)), interpolation=cv2.INTER_AREA)
    return (t[..., ::-1] * 255.0 + 0.5).astype(np.uint8)


def default_character(skeleton: Skeleton | None = None, *, face_units: Sequence[str] | None = None, seed: int = 0,
                      face: bool = True, texture_size: int = 512) -> Character:
    """Build the default character.

    Parameters
    ----------
    skeleton : Skeleton, optional
        With the 21 default joint names (T-pose rest, Y up, facing +Z); default ``default_skeleton()``.
    face_units : sequence of str, optional
        Candide animation units to export as morph targets (keys or names); default
        :data:`tracking.face.candide.TRACKED_AUS`.
    seed : int
        Clothing colours and face identity.
    face : bool
        Add the Candide face.
    texture_size : int
        Largest texture side (a power of two is used).

    Returns
    -------
    Character
        Built in memory (``character.source == ""``).
    """
    from markerless.synthetic.body import body_model
    from markerless.synthetic.face import face_identity, face_mesh

    sk = default_skeleton() if skeleton is None else skeleton
    missing = [n for n in DEFAULT_JOINTS if n not in sk.joint_names]
    if missing:
        raise InputError(f"default_character: the skeleton lacks joints {missing}")
    body = body_model(sk, seed, texture_size=max(64, int(texture_size)))
    src, faces, uv = split_corners(body.faces, body.uv)
    normals = _vertex_normals(body.vertices_rest, body.faces)
    jj, ww = _top4(body.weights)
    meshes = [MeshData("body", body.vertices_rest[src], faces, jj[src], ww[src], normals=normals[src], uv=uv,
                       texture_rgb=_rgb_pot(body.texture, texture_size))]
    if face:
        P = sk.rest_positions_m()
        head, ankle = sk.index("head"), sk.index("l_ankle")
        k = (P[head, 1] - P[ankle, 1]) / 1.54
        # body.py's head ellipsoid: centre head + (0, 0.035, 0.018) k, semi-axes (0.078, 0.115, 0.100) k
        hc = P[head] + np.array([0.0, 0.035, 0.018]) * k
        t = np.array([hc[0], hc[1] - 0.01 * k, hc[2] + 0.100 * k + 0.005 * k])
        ident = face_identity(int(seed))
        if hasattr(ident, "skin_bgr") and "skin" in body.colours:  # match the body's skin tone
            import dataclasses

            ident = dataclasses.replace(ident, skin_bgr=tuple(body.colours["skin"]))
        model = load_candide()
        s = ident.scale(model) * k
        units = tuple(TRACKED_AUS if face_units is None else face_units)
        fm = face_mesh(ident, neck=False)[0]  # Candide mesh with the identity's shape, texture and UVs
        base = (fm.vertices / ident.scale(model)) * s + t  # same shape, scaled to this head
        _, deltas = candide_morph_targets(model, units, scale=s)
        fsrc, ffaces, fuv = split_corners(fm.faces, fm.uv)
        hj = np.zeros((len(fsrc), 4), dtype=np.int64)
        hj[:, 0] = head
        hw = np.zeros((len(fsrc), 4))
        hw[:, 0] = 1.0
        fn = _vertex_normals(base, np.asarray(fm.faces))
        names = tuple(model.animation_units[model.au_index(u)].key for u in units)
        meshes.append(MeshData("face", base[fsrc], ffaces, hj, hw, normals=fn[fsrc], uv=fuv,
                               texture_rgb=_rgb_pot(fm.texture, texture_size), morph_names=names,
                               morph_deltas=deltas[:, fsrc] if len(units) else None))
    from markerless import __version__

    return build_character(sk, meshes, name=DEFAULT_NAME, generator=f"markerless {__version__}")
