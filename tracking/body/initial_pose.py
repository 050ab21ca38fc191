"""Starting poses from the visual hull: several hypotheses, so that the fit cannot lock onto a mirror image.

From the hull's extremities (:func:`tracking.body.visual_hull.hull_extremities`) every
hypothesis stands the skeleton upright at the hull's centroid and turns it to one of
``n_yaw`` headings about the up axis, starting from the torso's widest direction (the shoulder
line, whose sign is unknown). Limbs start straight, pointing at the skeleton's endpoints where
one lies on the limb's side: the highest near the axis is the head, the two lowest the feet
(left for the one on the hypothesis' left), the others hands. Front and back are the classic
ambiguity of silhouettes (a capsule body seen from behind looks like itself seen from the front,
left and right swapped); only knees and elbows that bend the one way they can, feet that point
forwards and how the body moves over the next frames tell them apart, so the tracker keeps the
best hypotheses for a few frames before it commits (see :mod:`tracking.body.tracker`).
"""

from __future__ import annotations

import numpy as np

from tracking.body.body_model import N_POSE, pose_from_joints, shape_offsets
from tracking.body.skeleton import DEFAULT_JOINTS
from tracking.body.visual_hull import Extremities

__all__ = ["pose_hypotheses", "yaw_rotation"]

_J = {n: i for i, n in enumerate(DEFAULT_JOINTS)}


def yaw_rotation(up: np.ndarray, lateral: np.ndarray) -> np.ndarray:
    """World rotation taking the skeleton's rest frame (Y up, left +X, facing +Z) to one whose
    up is ``up`` and whose left is ``lateral`` (made perpendicular to up): (3, 3)."""
    up = up / np.linalg.norm(up)
    x = lateral - up * (lateral @ up)
    x /= np.linalg.norm(x)
    z = np.cross(x, up)
    return np.stack([x, up, z], axis=1)


def _rest_joints(phi: np.ndarray, R: np.ndarray, pelvis: np.ndarray) -> np.ndarray:
    off = shape_offsets(phi)
    from tracking.body.skeleton import default_skeleton

    sk = default_skeleton().replace(rest_offsets_m=off)
    P = sk.rest_positions_m()
    P = P - P[0]
    return pelvis + P @ R.T


def _point_limb(P: np.ndarray, chain: tuple[str, ...], target: np.ndarray | None, lengths: np.ndarray,
                default_dir: np.ndarray) -> None:
    """Straighten a limb (joint names root..tip) from its root towards ``target`` (or ``default_dir``)."""
    root = P[_J[chain[0]]]
    d = default_dir if target is None else target - root
    n = np.linalg.norm(d)
    d = default_dir if n < 1e-6 else d / n
    pos = root.copy()
    for name, L in zip(chain[1:], lengths):
        pos = pos + d * L
        P[_J[name]] = pos


def pose_hypotheses(ex: Extremities, up: np.ndarray, phi: np.ndarray, *, n_yaw: int = 8,
                    pelvis_drop_frac: float = 0.03) -> np.ndarray:
    """Starting pose vectors for the body of shape ``phi`` standing in the hull.

    Parameters
    ----------
    ex : Extremities of the hull
    up : (3,) float64, unit, world
    phi : (N_SHAPE,) float64, the body shape (bone lengths)
    n_yaw : int, number of headings (evenly spaced, starting along the torso's widest direction)
    pelvis_drop_frac : float: the pelvis sits this fraction of the height below the hull's centroid

    Returns
    -------
    (n_yaw, N_POSE) float64
    """
    up = np.asarray(up, dtype=np.float64)
    up = up / np.linalg.norm(up)
    off = shape_offsets(phi)
    height = 1.75 * float(np.exp(phi[0]))
    pelvis = ex.centroid - up * pelvis_drop_frac * height
    out = np.zeros((n_yaw, N_POSE))
    lat0 = ex.lateral
    fwd0 = np.cross(lat0, up)
    Lp = lambda names: np.array([np.linalg.norm(off[_J[n]]) for n in names])  # noqa: E731
    arm = ("shoulder", "elbow", "wrist")
    leg = ("hip", "knee", "ankle")
    for k in range(n_yaw):
        a = 2 * np.pi * k / n_yaw
        lateral = np.cos(a) * lat0 + np.sin(a) * fwd0
        R = yaw_rotation(up, lateral)
        P = _rest_joints(phi, R, pelvis)
        ends = ex.ends
        h = ex.ends_height
        rel = ends - pelvis
        side = rel @ R[:, 0]  # + left
        used = np.zeros(len(ends), bool)
        # feet: the two lowest endpoints well below the pelvis, one per side
        low = np.flatnonzero(h < -0.35 * height)
        feet = {}
        for s, sign in (("l", 1.0), ("r", -1.0)):
            cand = [i for i in low if not used[i] and side[i] * sign > -0.05]
            if cand:
                i = min(cand, key=lambda i: h[i])
                feet[s] = ends[i]
                used[i] = True
        hands = {}
        for s, sign in (("l", 1.0), ("r", -1.0)):
            cand = [i for i in range(len(ends)) if not used[i] and side[i] * sign > 0.12 and h[i] > -0.4 * height]
            if cand:
                i = max(cand, key=lambda i: np.linalg.norm(rel[i] - up * (rel[i] @ up)))
                hands[s] = ends[i]
                used[i] = True
        down = -up
        for s, sign in (("l", 1.0), ("r", -1.0)):
            names = tuple(f"{s}_{n}" for n in arm)
            arm_default = down * np.cos(0.35) + R[:, 0] * sign * np.sin(0.35)
            _point_limb(P, names, hands.get(s), Lp(names[1:]), arm_default)
            names = tuple(f"{s}_{n}" for n in leg)
            _point_limb(P, names, feet.get(s), Lp(names[1:]), down)
            # toes forward of the ankle
            P[_J[f"{s}_toe"]] = P[_J[f"{s}_ankle"]] + R @ off[_J[f"{s}_toe"]]
        theta = pose_from_joints(P, off)
        out[k] = theta
    return out

