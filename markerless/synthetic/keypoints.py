"""Truth 2D keypoints of a synthetic take, as a detector would report them: OpenPose BODY_25 JSON.

For each frame and camera the layout's keypoints (:mod:`tracking.body.keypoint_layouts`) on the true
pose are projected with the camera's lens model. A keypoint gets confidence 0 (written ``0, 0, 0``,
OpenPose's "not found") when

- it projects outside the image, or lies behind the camera;
- it is hidden behind the body: the segment from the camera to it crosses some part of the posed
  body mesh (torso, head, an arm, a leg, ...) twice, i.e. goes in and out of that part in front of
  the keypoint. A keypoint inside its own limb (a joint centre) crosses that limb's surface once
  and stays visible; the far shoulder seen across the chest, or the left ear seen from the right,
  does not;
- it is dropped at random (``dropout``: the fraction of the visible keypoints, as detectors miss
  keypoints).

Visible keypoints get Gaussian pixel noise of ``noise_px`` per coordinate and confidence 0.9.
Everything is seeded by (seed, frame, camera): same take, same files.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from capture.errors import InputError
from markerless.synthetic.body import PART_NAMES, BodyModel, posed_body_mesh
from tracking.body.keypoint_layouts import BODY_25, KeypointLayout, layout_points
from tracking.body.keypoints_io import openpose_filename, write_openpose_frame

__all__ = ["segment_crossings", "visible_keypoints", "write_truth_keypoints", "TRUTH_CONFIDENCE"]

TRUTH_CONFIDENCE = 0.9
_EPS = 1e-9


def segment_crossings(origin, targets, triangles) -> np.ndarray:
    """Which triangles each segment from ``origin`` to a target crosses (Moller-Trumbore).

    Parameters
    ----------
    origin : (3,) float64, metres
    targets : (K, 3) float64, metres
    triangles : (T, 3, 3) float64, metres (corner positions)

    Returns
    -------
    hit : (K, T) bool
        True where the open segment crosses the triangle strictly between origin and target.
    """
    o = np.asarray(origin, dtype=np.float64)
    d = np.asarray(targets, dtype=np.float64) - o  # (K, 3); t = 1 at the target
    v0, e1, e2 = triangles[:, 0], triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0]
    pvec = np.cross(d[:, None, :], e2[None])  # (K, T, 3)
    det = np.einsum("ktc,tc->kt", pvec, e1)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / det
        tvec = o - v0  # (T, 3)
        u = np.einsum("ktc,tc->kt", pvec, tvec) * inv
        qvec = np.cross(tvec, e1)  # (T, 3)
        v = np.einsum("kc,tc->kt", d, qvec) * inv
        t = np.einsum("tc,tc->t", e2, qvec)[None] * inv
    ok = (np.abs(det) > _EPS) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-9) & (t < 1 - 1e-9)
    return ok


def visible_keypoints(camera, points_world, vertices, faces, face_part) -> np.ndarray:
    """(K,) bool: keypoints in the image and not hidden behind the body (see the module docstring).

    Parameters
    ----------
    camera : calibration.camera.Camera
    points_world : (K, 3) float64, metres
    vertices : (V, 3) float64, metres, the posed body mesh
    faces : (T, 3) int
    face_part : (T,) int, the body part of each triangle
    """
    px = camera.project_world(points_world)
    inside = camera.in_image(px) & np.isfinite(px).all(axis=1)
    hits = segment_crossings(camera.center_world, points_world, vertices[faces])
    per_part = np.stack([hits[:, face_part == p].sum(axis=1) for p in np.unique(face_part)], axis=1)
    return inside & ~(per_part >= 2).any(axis=1)


def write_truth_keypoints(folder, rig, body: BodyModel, T_world_joint, *, seed: int = 0, noise_px: float = 0.0,
                          dropout: float = 0.0, layout: KeypointLayout = BODY_25, progress=None) -> dict:
    """Write ``folder/<camera>/<camera>_<frame>_keypoints.json`` for every frame and camera.

    Parameters
    ----------
    folder : path-like
        The take's ``keypoints/`` folder.
    rig : Rig
    body : BodyModel
        The rendered body (its mesh decides what is hidden).
    T_world_joint : (F, J, 4, 4) float64, metres
        The true pose per frame.
    seed : int
    noise_px : float
        Standard deviation of the pixel noise per coordinate (>= 0).
    dropout : float
        Fraction of the visible keypoints dropped at random, in [0, 1).
    layout : KeypointLayout
    progress : callable, optional
        Called once per frame written.

    Returns
    -------
    dict
        ``{"layout", "noise_px", "dropout", "visible_fraction", "files"}``.
    """
    if not (np.isfinite(noise_px) and noise_px >= 0):
        raise InputError(f"keypoint noise must be >= 0 pixels, not {noise_px}")
    if not (0 <= dropout < 1):
        raise InputError(f"keypoint drop-out must be a fraction in [0, 1), not {dropout}")
    folder = Path(folder)
    T = np.asarray(T_world_joint, dtype=np.float64)
    points = layout_points(layout, body.skeleton, T)  # (F, K, 3)
    face_part = body.part[body.faces[:, 0]].astype(np.int64)
    assert face_part.max() < len(PART_NAMES)
    shown = total = files = 0
    for f in range(T.shape[0]):
        vertices = posed_body_mesh(body, T[f]).vertices
        for ci, cam in enumerate(rig):
            rng = np.random.default_rng([int(seed), 11, f, ci])
            vis = visible_keypoints(cam, points[f], vertices, body.faces, face_part)
            total += int(vis.sum())
            vis &= rng.random(vis.shape) >= dropout
            shown += int(vis.sum())
            px = cam.project_world(points[f]) + rng.normal(0.0, noise_px, (len(vis), 2)) if noise_px > 0 else cam.project_world(points[f])
            kp = np.concatenate([px, np.full((len(vis), 1), TRUTH_CONFIDENCE)], axis=1)
            kp[~vis] = 0.0
            write_openpose_frame(folder / cam.name / openpose_filename(cam.name, f), kp[None])
            files += 1
        if progress is not None:
            progress()
    n = T.shape[0] * len(rig) * layout.n_keypoints
    return {"layout": layout.name, "noise_px": float(noise_px), "dropout": float(dropout),
            "visible_fraction": round(total / n, 4) if n else 0.0, "kept_fraction": round(shown / n, 4) if n else 0.0,
            "files": files}
